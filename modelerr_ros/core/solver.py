# Copyright 2026 modelerr_ros developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The estimation pipeline: correction, re-simulation, rows, outliers, LP, coverage.

One function, :func:`estimate`, serves the CLI, the streaming estimator and the nodes.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
import math
import time
from typing import Any, Callable, Sequence

import numpy as np

from .correction import correction_step, normal_terms, solve_normal, sum_terms
from .errors import DataError, EstimateError, InfeasibleError, ModelError
from .estimate import (
    CorrectionInfo, Coverage, Estimate, LPSummary, Outlier, ParameterEstimate, RecordInfo,
)
from .initial import estimate_x0
from .lp import METHODS, solve_tolerances
from .model import check_stable, first_bad_value, LinearModel, MAX_ABS
from .records import Record
from .sensitivity import least_squares_terms, Sensitivities, sensitivities

COVERAGE_RTOL = 1e-9
HEURISTIC_MERGE = 3  # adjacent samples per representative (the paper: 7500 -> 2500)

Progress = Callable[[str, int, int], None]   # progress(stage, done, total)


@dataclass(frozen=True)
class EstimateOptions:
    """
    How to estimate (defaults follow the model file and the paper).

    Attributes
    ----------
    correction : bool or None
        Apply the constant correction first (None: the model file's ``correction.enabled``).
    variation : str or None
        Override every entry's variation (``'slow'`` or ``'rapid'``).
    window : int or None
        Rapid window in samples (None: the model's default).
    lp_method : str
        ``'generation'`` (exact, default), ``'full'`` or ``'heuristic'``.
    reject_outliers : bool
        Apply the ratio test before the LP.
    outlier_ratio : float
        A row is an outlier when its ratio exceeds this many times its neighbours' median.
    outlier_window : int
        Neighbours on each side used for the reference median.
    iterations : int or None
        Maximum correction iterations (None: the model file's value).
    disturbance : bool
        Learn where the disturbance is (with an observer): samples whose local innovation
        scale is well above the calmest record's give no LP rows, so gusts are not turned into
        tolerances (:class:`modelerr_ros.core.disturbance.DisturbanceModel`).

    """

    correction: bool | None = None
    variation: str | None = None
    window: int | None = None
    lp_method: str = 'generation'
    reject_outliers: bool = False
    outlier_ratio: float = 10.0
    outlier_window: int = 5
    iterations: int | None = None
    disturbance: bool = False


def check_records(model: LinearModel, records: Sequence[Record]) -> None:
    """Every record must fit the model's inputs and outputs."""
    if not records:
        raise DataError('no records given: pass at least one data file')
    for rec in records:
        if rec.u.shape[1] != model.r or rec.y.shape[1] != model.m:
            raise DataError(f'record {rec.name!r} has {rec.u.shape[1]} inputs and '
                            f'{rec.y.shape[1]} outputs, the model {model.r} and {model.m}')


def _residual(rec: Record, sens: Sensitivities, settle: int = 0) -> np.ndarray:
    """
    Return the residual ``y - y_n``.

    NaN (no row) where an output is missing and at the first ``settle`` samples (the
    predictor has not converged there).
    """
    e = rec.y - sens.yn     # a new array: the settling samples are masked in place
    if settle:
        e[:settle] = np.nan
    return e


def _rows(sens: Sequence[Sensitivities], records: Sequence[Record], noise: np.ndarray,
          settle: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    Q = sens[0].coef.shape[2]
    if len(sens) == 1:
        coef = sens[0].coef.reshape(-1, Q)      # one record: its rows as they are (no copy)
        e = _residual(records[0], sens[0], settle)
    else:
        coef = np.concatenate([s.coef.reshape(-1, Q) for s in sens])
        e = np.concatenate([_residual(r, s, settle) for r, s in zip(records, sens)])
    # a missing output (NaN, e.g. a sensor message that did not arrive) gives no row: b = 0
    b = np.abs(e)
    b -= np.asarray(noise, dtype=float)[None, :]
    np.maximum(b, 0.0, out=b)
    b[np.isnan(e)] = 0.0
    return coef, b.reshape(-1), e.reshape(-1)


def _masked(sens: Sequence[Sensitivities], records: Sequence[Record], settle: int = 0
            ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Signed sensitivities and residuals with missing outputs (NaN) zeroed."""
    S_list, e_list = [], []
    for r, s in zip(records, sens):
        e = _residual(r, s, settle)
        miss = np.isnan(e)
        if miss.any():
            e = np.where(miss, 0.0, e)
            S_list.append(np.where(miss[:, :, None], 0.0, s.S))
        else:
            S_list.append(s.S)
        e_list.append(e)
    return S_list, e_list


def _outliers(coef: np.ndarray, b: np.ndarray, scale: np.ndarray, records: Sequence[Record],
              outputs: Sequence[str], factor: float, half: int) -> tuple[np.ndarray, list]:
    """Ratio test (paper): b / sum_q |coef_q| |nominal_q| against the neighbours' median."""
    m = len(outputs)
    denom = coef @ scale
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = np.where(b > 0, np.where(denom > 0, b / denom, np.inf), 0.0)
    reject = np.zeros(b.size, dtype=bool)
    found = []
    start = 0
    for rec in records:
        N = rec.N
        block = ratio[start:start + N * m].reshape(N, m)
        for o in range(m):
            series = block[:, o]
            test = np.flatnonzero(series > 0)
            ref = _neighbour_median(series, test, half)
            hit = series[test] > factor * ref
            reject[start + test[hit] * m + o] = True
            for p, r in zip(test[hit], ref[hit]):
                found.append(Outlier(record=rec.name, sample=int(p), time=float(rec.time[p]),
                                     output=outputs[o], ratio=float(series[p]),
                                     reference=float(r)))
        start += N * m
    return reject, found


def _neighbour_median(series: np.ndarray, at: np.ndarray, half: int,
                      chunk: int = 1 << 16) -> np.ndarray:
    """
    Median of ``series`` over the ``half`` samples on each side of each position ``at``.

    The samples themselves are left out and the window is cut at the ends (0 for no
    neighbour). Interior positions take their neighbours from a sliding window, ``chunk``
    positions at a time; the median of the same values is the same in any order.
    """
    N = series.size
    ref = np.zeros(at.size)
    if half < 1 or not at.size:
        return ref
    inner = (at >= half) & (at < N - half)
    for i in np.flatnonzero(~inner):           # at most 2 half positions near the ends
        p = int(at[i])
        neigh = np.concatenate([series[max(0, p - half):p], series[p + 1:min(N, p + half + 1)]])
        ref[i] = float(np.median(neigh)) if neigh.size else 0.0
    idx = np.flatnonzero(inner)
    if idx.size:
        win = np.lib.stride_tricks.sliding_window_view(series, 2 * half + 1)
        keep = np.r_[0:half, half + 1:2 * half + 1]          # the window without its centre
        for lo in range(0, idx.size, chunk):
            sel = idx[lo:lo + chunk]
            ref[sel] = np.median(win[at[sel] - half][:, keep], axis=1)
    return ref


def _parameters(model: LinearModel, correction: np.ndarray, tolerances: np.ndarray
                ) -> tuple[ParameterEstimate, ...]:
    """Per-entry results; ``nominal`` is read from ``model`` (the uncorrected one)."""
    return tuple(ParameterEstimate(name=e.name, matrix=e.matrix, row=e.row, col=e.col,
                                   nominal=float(model.matrix(e.matrix)[e.row, e.col]),
                                   correction=float(correction[q]),
                                   tolerance=float(tolerances[q]), variation=e.variation,
                                   weight=e.weight)
                 for q, e in enumerate(model.uncertain))


def _allowance_hint(coef: np.ndarray, b: np.ndarray, noise: np.ndarray,
                    outputs: Sequence[str]) -> str:
    """Say which noise allowance would cover the rows that no entry can explain."""
    m = len(outputs)
    dead = (b > 0) & ~np.any(coef > 0, axis=1)
    if not dead.any():
        return ''
    need = {}
    for o in range(m):
        rows = dead[o::m]
        if rows.any():
            need[outputs[o]] = float(noise[o] + b[o::m][rows].max())

    def up3(v: float) -> str:
        """Round ``v`` up to 3 significant digits (the printed value must suffice)."""
        if v <= 0:
            return '0'
        step = 10.0 ** (np.floor(np.log10(v)) - 2)
        return f'{np.ceil(v * (1 + 1e-9) / step) * step:.3g}'
    text = ','.join(f'{k}={up3(v)}' for k, v in need.items())
    return (f'. A noise allowance of at least {text} (--noise {text}, or `noise:` in the '
            'model file) covers the residuals that no entry affects; a noise allowance is '
            'typically 3 sensor sigmas')


def corrected_model(model: LinearModel, c: np.ndarray) -> LinearModel:
    """
    Return ``model`` with the constant correction ``c``; refuse one that makes it unstable.

    Only what the correction changes is checked again: the four matrices (finite, within
    the magnitude a model file may have) and the stability; the rest is the nominal model's
    (checked where it was made).
    """
    current = model.with_correction(c)
    try:
        for key in ('A', 'B', 'C', 'D'):
            bad = first_bad_value(getattr(current, key))
            if bad is not None:
                index, v = bad
                raise ModelError(f'{key}{index} = {v:.6g}, ' + (
                    'not finite' if not math.isfinite(v) else
                    f'larger than {MAX_ABS:g} in magnitude'))
        check_stable(current)
    except ModelError as exc:
        raise ModelError(f'the constant correction makes the model unstable ({exc}); '
                         'disable it (--no-correction) or raise correction.g') from None
    return current


def checked_observer(nominal: LinearModel, current: LinearModel, lengths: Sequence[int],
                     get_info: Callable[[], Any]) -> Any:
    """
    Return the predictor of ``current`` from ``get_info()`` (None: open loop), checked.

    A predictor the corrected model cannot have (no stabilising gain) is refused naming the
    correction; one that settles slower than every record (``lengths``: samples per record)
    is refused, since no sample would give a row.
    """
    try:
        info = get_info()
    except ModelError as exc:
        if current is nominal:
            raise
        raise ModelError(f'with the constant correction applied, {exc}; disable the '
                         'correction (--no-correction) or raise correction.g') from None
    if info is not None and all(n <= info.settle for n in lengths):
        raise DataError(f'observer: the predictor settles in {info.settle} samples (its '
                        'output response to an innovation decays that slowly), every '
                        'record is shorter, so no sample gives a row: raise '
                        'observer.process_noise or give longer records')
    return info


def _row_labeler(records: Sequence[Record], outputs: Sequence[str]):
    m = len(outputs)
    offsets = np.cumsum([0] + [r.N * m for r in records])

    def label(row: int) -> str:
        k = int(np.searchsorted(offsets, row, side='right') - 1)
        rec = records[k]
        p, o = divmod(row - int(offsets[k]), m)
        return (f'record {rec.name!r} sample {p} (time {rec.time[p]:.6g} s), output '
                f'{outputs[o]!r}')
    return label


def record_terms(rec: Record, current: LinearModel, disc, gain: np.ndarray | None,
                 settle: int, window: int, W: np.ndarray, x0: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """
    One record's share of a correction step's normal equations under ``current``.

    :func:`modelerr_ros.core.correction.normal_terms` of the record's signed sensitivities
    (``gain``: the predictor's; its first ``settle`` samples and missing outputs left out,
    ``W`` the nominal model's weights): summed by the compiled kernel without keeping the
    rows where it applies (:func:`~modelerr_ros.core.sensitivity.least_squares_terms`), from
    the rows otherwise. The batch estimate and the Dask driver both call this, so their
    correction steps are the same numbers.
    """
    ow = current.correction.output_weights
    got = least_squares_terms(current, disc, rec.u, rec.y, x0, gain, settle, ow)
    if got is not None:
        return got[0] / np.outer(W, W), got[1] / W
    kw = {} if gain is None else {'y': rec.y, 'gain': gain}
    sens = sensitivities(current, rec.u, x0, window, disc, rapid=False, **kw)
    S, e = _masked([sens], [rec], settle)
    return normal_terms(S[0], e[0], W, ow)


class _Runs:
    """
    The records of one estimate and how each is simulated (initial state, warm-up).

    ``records`` are the records that give rows (warm-up outputs masked); ``fit_records`` keep
    the warm-up outputs, which only serve the initial-state fit.
    """

    def __init__(self, model: LinearModel, records: Sequence[Record], window: int,
                 x0s: Sequence[np.ndarray | None] | None, warmups: Sequence[int] | None,
                 progress: Progress | None) -> None:
        self.model = model          # the model after options.variation (uncorrected)
        self.window = window
        self.progress = progress
        self.x0s = list(x0s) if x0s is not None else [None] * len(records)
        self.warm = [int(w) for w in warmups] if warmups is not None else [0] * len(records)
        self.fit_records = list(records)
        for r, w in zip(self.fit_records, self.warm):
            if w and r.N <= w:
                raise DataError(f'record {r.name!r} has {r.N} samples, not more than its '
                                f'warm-up of {w}')
        self.records = [r if not w else replace(r, y=np.concatenate(
            [np.full((w, r.y.shape[1]), np.nan), r.y[w:]]))
            for r, w in zip(self.fit_records, self.warm)]

    def refit(self, current: LinearModel, disc) -> None:
        """Fit the warm-up records' initial states under ``current``."""
        for i, (r, w) in enumerate(zip(self.fit_records, self.warm)):
            if w:
                self.x0s[i] = estimate_x0(current, r.u[:w], r.y[:w], disc=disc)

    def observer(self, current: LinearModel, disc):
        """Return the predictor of ``current`` (None: open loop), with the estimate's errors."""
        return checked_observer(self.model, current, [r.N for r in self.records],
                                lambda: current.observer_info(disc))

    def terms(self, current: LinearModel, disc, info, W: np.ndarray,
              stage: str | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
        """
        Every record's least-squares terms under ``current`` (:func:`record_terms`).

        ``W``: the nominal model's weights. ``stage``: report each record done under this
        name.
        """
        gain = None if info is None else info.L
        settle = 0 if info is None else int(info.settle)
        out = []
        for k, (r, x0) in enumerate(zip(self.records, self.x0s)):
            out.append(record_terms(r, current, disc, gain, settle, self.window, W, x0))
            if stage is not None and self.progress is not None:
                self.progress(stage, k + 1, len(self.records))
        return out

    def simulate(self, current: LinearModel, disc, info, rapid: bool = True,
                 stage: str | None = None) -> list[Sensitivities]:
        """
        Sensitivities of every record under ``current``.

        Warm-up outputs (masked in ``records``) correct no predictor, as in ``monitor
        --start-state estimate`` and the RMI node. ``rapid=False``: the correction uses only
        ``S``, so its intermediate re-simulations skip the rapid windows (the LP's
        coefficients come from the last one). ``stage``: report each record done under this
        name.
        """
        kw = {} if rapid else {'rapid': False}
        if info is not None:
            kw.update(gain=info.L)
        out = []
        for k, (r, x0) in enumerate(zip(self.records, self.x0s)):
            if info is not None:
                kw['y'] = r.y
            out.append(sensitivities(current, r.u, x0, self.window, disc, **kw))
            if stage is not None and self.progress is not None:
                self.progress(stage, k + 1, len(self.records))
        return out


def _prepared(model: LinearModel, records: Sequence[Record], opts: EstimateOptions
              ) -> tuple[LinearModel, int]:
    """Check the inputs; return the model with ``opts.variation`` and the rapid window."""
    check_records(model, records)
    return checked_options(model, opts)


def checked_options(model: LinearModel, opts: EstimateOptions) -> tuple[LinearModel, int]:
    """Check the model and options; return the model with ``opts.variation``, the window."""
    if model.Q == 0:
        raise ModelError(f'model {model.name!r} has no uncertain entries: list them under '
                         "'uncertain'")
    if opts.lp_method not in METHODS:
        raise ModelError(f'LP method {opts.lp_method!r} is unknown: use one of {METHODS}')
    if opts.variation is not None:
        model = model.with_variation(opts.variation)
    window = model.default_window() if opts.window is None else int(opts.window)
    if window < 1:
        raise ModelError(f'rapid window {window} must be >= 1 sample')
    return model, window


def _correct(model: LinearModel, runs: _Runs, sens: list[Sensitivities], info,
             max_it: int, progress: Progress | None,
             terms: list[tuple[np.ndarray, np.ndarray]] | None = None):
    """
    Iterate the constant correction (paper Eqs. 23-24) from the sensitivities ``sens``.

    ``terms``: the records' least-squares terms instead (:meth:`_Runs.terms`, ``sens``
    empty). Every re-simulation but the last gives only terms (:func:`record_terms`); the
    last one (converged, or the iteration limit) replaces ``sens`` in place (the old rows are
    released before the new ones are built: peak memory). Returns the correction, its steps
    (largest relative change), whether it converged, the corrected model and its predictor.
    """
    settings = model.correction
    W = model.weights
    c = np.zeros(model.Q)
    steps: list[float] = []
    current = model
    if progress is not None:
        progress('correction', 0, max_it)
    for it in range(max_it):
        if terms is None:
            S_list, e_list = _masked(sens, runs.records, 0 if info is None else info.settle)
            d = correction_step(S_list, e_list, W, settings.g, c, settings.output_weights)
            del S_list, e_list
        else:
            d = solve_normal(*sum_terms(terms, model.Q), W, settings.g, c)
        sens.clear()
        terms = None
        c = c + d
        steps.append(float(np.max(np.abs(W * d))))
        current = corrected_model(model, c)
        disc = current.discretize()
        info = runs.observer(current, disc)
        runs.refit(current, disc)
        done = steps[-1] <= settings.tol
        final = done or it == max_it - 1
        if final:
            sens.extend(runs.simulate(current, disc, info))
        else:
            terms = runs.terms(current, disc, info, W)
        if progress is not None:
            progress('correction', it + 1, max_it)
        if done:
            return c, steps, True, current, info
    return c, steps, False, current, info


def _merge_groups(records: Sequence[Record], m: int) -> np.ndarray:
    """Heuristic merge key of every row: (record, block of HEURISTIC_MERGE samples, output)."""
    starts = np.cumsum([0] + [r.N for r in records])  # no block spans two records
    return np.concatenate([
        (start + np.arange(r.N) // HEURISTIC_MERGE)[:, None] * m + np.arange(m)[None, :]
        for start, r in zip(starts, records)]).reshape(-1)


def _coverage(coef: np.ndarray, b: np.ndarray, t: np.ndarray, records: Sequence[Record],
              m: int) -> Coverage:
    """Training rows and samples outside the intervals of the tolerances ``t``."""
    rows_out = b > (coef @ t) * (1.0 + COVERAGE_RTOL)
    per_sample = rows_out.reshape(-1, m).any(axis=1)
    return Coverage(samples=int(sum(r.N for r in records)), rows=int(b.size),
                    outside=int(per_sample.sum()), rows_outside=int(rows_out.sum()))


def estimate(model: LinearModel, records: Sequence[Record], options: EstimateOptions | None = None,
             base: Sequence[Sensitivities] | None = None,
             x0s: Sequence[np.ndarray | None] | None = None,
             warmups: Sequence[int] | None = None, *,
             progress: Progress | None = None) -> Estimate:
    """
    Estimate the constant correction and the tolerances from one or more records.

    Parameters
    ----------
    model : LinearModel
        Nominal model with its uncertain entries.
    records : sequence of Record
        Training records (each simulated from its own initial state).
    options : EstimateOptions, optional
        How to estimate (default: as the model file says).
    base : sequence of Sensitivities, optional
        Sensitivities of ``records`` under ``model`` (after ``options.variation``) with the
        window ``options.window``, already computed by the streaming estimator; computed here
        otherwise.
    x0s : sequence, optional
        Initial nominal state of each record (default ``model.x0``).
    warmups : sequence of int, optional
        Per record, 0 or a warm-up of ``W`` samples: that record's initial state is fitted to
        its first ``W`` outputs under the current model (refitted after every correction
        step; :func:`modelerr_ros.core.initial.estimate_x0`) and those samples give no rows.
        ``x0s`` is then only the state the given ``base`` sensitivities were computed from.
    progress : callable, optional
        ``progress(stage, done, total)`` after each record simulated (stage
        ``'sensitivities'``), each correction iteration (``'correction'``, ``total`` the
        iteration limit) and each LP solve (``'LP rounds'``, ``total`` 0: not known ahead).
        None (default): nothing is reported. The result does not depend on it.

    Returns
    -------
    Estimate

    Raises
    ------
    InfeasibleError
        A residual that no tolerance can explain (names record, sample and output).

    """
    opts = options or EstimateOptions()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    model, window = _prepared(model, records, opts)
    runs = _Runs(model, records, window, x0s, warmups, progress)
    records = runs.records
    settings = model.correction
    do_corr = settings.enabled if opts.correction is None else bool(opts.correction)
    max_it = settings.iterations if opts.iterations is None else int(opts.iterations)

    t0 = time.perf_counter()
    disc = model.discretize()
    info = runs.observer(model, disc)
    terms = None
    if base is None:
        runs.refit(model, disc)
        if do_corr and max_it > 0:
            # only the correction's least-squares terms: the rows come after its last step
            terms = runs.terms(model, disc, info, model.weights, stage='sensitivities')
            sens = []
        else:
            sens = runs.simulate(model, disc, info, stage='sensitivities')
    else:
        sens = list(base)
    timings['sensitivities'] = time.perf_counter() - t0

    t0 = time.perf_counter()
    c, steps, converged, current = np.zeros(model.Q), [], False, model
    if do_corr:
        c, steps, converged, current, info = _correct(model, runs, sens, info, max_it,
                                                      progress, terms)
    timings['correction'] = time.perf_counter() - t0

    noise = model.noise if info is None else info.allowance
    coef, b, e_all = _rows(sens, records, noise, 0 if info is None else info.settle)
    dmodel = None
    if opts.disturbance:
        dmodel, b = _disturbed_rows(model, records, info, e_all, b)
    sens = []   # the stacked rows are all the LP and the coverage need (peak memory)
    outliers: list[Outlier] = []
    lp_b = b
    if opts.reject_outliers:
        reject, outliers = _outliers(coef, b, 1.0 / model.weights, records, model.outputs,
                                     opts.outlier_ratio, opts.outlier_window)
        lp_b = np.where(reject, 0.0, b)
    report = None if progress is None else (lambda k, rows: progress('LP rounds', k, 0))
    try:
        res = solve_tolerances(coef, lp_b, model.weights, model.uppers, method=opts.lp_method,
                               row_label=_row_labeler(records, model.outputs),
                               groups=(_merge_groups(records, model.m)  # heuristic only
                                       if opts.lp_method == 'heuristic' else None),
                               blocks=np.cumsum([0] + [r.N * model.m for r in records]),
                               report=report)
    except InfeasibleError as exc:
        hint = '' if info is not None else _allowance_hint(coef, lp_b, noise, model.outputs)
        raise InfeasibleError(f'{exc}{hint}') from None
    timings['lp'] = res.seconds
    coverage = _coverage(coef, b, res.tolerances, records, model.m)
    lp = LPSummary(**{f.name: getattr(res, f.name) for f in fields(LPSummary)})
    timings['total'] = time.perf_counter() - t_start
    return Estimate(
        model=current, parameters=_parameters(model, c, res.tolerances), lp=lp,
        coverage=coverage,
        correction=CorrectionInfo(enabled=do_corr, g=settings.g, iterations=len(steps),
                                  converged=converged, steps=tuple(steps)),
        noise=np.array(noise), margin=1.0, window=window,
        records=tuple(RecordInfo(r.name, r.N, float(r.time[0]), float(r.time[-1]))
                      for r in records),
        outliers=tuple(outliers), timings=timings, observer=info, disturbance=dmodel)


def _disturbed_rows(model: LinearModel, records: Sequence[Record], info, e_all: np.ndarray,
                    b: np.ndarray):
    """Return the disturbance model of the records and the rows ``b`` without disturbed ones."""
    from .disturbance import calm_sd, DISTURBED_FACTOR, DisturbanceModel

    if info is None:
        raise EstimateError('learning the disturbance needs an observer (the innovations of '
                            'a one-step predictor): give the model an observer block')
    m = model.m
    bounds = np.cumsum([0] + [r.N * m for r in records])
    res = [e_all[lo:hi].reshape(-1, m) for lo, hi in zip(bounds[:-1], bounds[1:])]
    sd = calm_sd(res, info.settle)
    if not np.all(np.isfinite(sd)):
        bad = [o for o, v in zip(model.outputs, sd) if not np.isfinite(v)]
        raise EstimateError(f'the innovations of {bad} are zero or missing on every record: '
                            'no disturbance level can be learned for them')
    dm = DisturbanceModel.for_dt(model.dt, sd)
    ratio = sd / model.observer.sensor_sigma(model.noise)
    if np.max(ratio) > DISTURBED_FACTOR ** 2:
        o = int(np.argmax(ratio))
        raise EstimateError(
            f"no training record is calm: the calmest one's innovations of {model.outputs[o]} "
            f'are {ratio[o]:.3g} times its sensor sigma (more than {DISTURBED_FACTOR ** 2:g}), '
            'so the disturbance cannot be told apart from the modelling error; add flights in '
            'calm air (or check observer.sensor_noise)')
    b = b.copy()
    kept = 0
    for (lo, hi), e in zip(zip(bounds[:-1], bounds[1:]), res):
        dist = dm.assess(e, info.settle)[1]
        blk = b[lo:hi].reshape(-1, m)
        blk[dist] = 0.0
        kept += int((~dist[info.settle:]).sum())
    first = info.settle + dm.lag + dm.min_samples + dm.width   # the first sample that can be calm
    if kept == 0 and all(r.N <= first for r in records):
        need = first * model.dt
        raise EstimateError('the training records are too short to learn the disturbance: a '
                            f'sample can count as calm only {need:g} s into a record (the '
                            "predictor's settling, the local scale's lag, first samples and "
                            'window); give longer records')
    if kept == 0:
        raise EstimateError('every training sample is disturbed (the innovation scale is more '
                            f"than {dm.factor:g} times the calmest record's everywhere): the "
                            'tolerances cannot be told apart from the disturbance; add calm '
                            'flights')
    return dm, b


def tolerance_estimate(model: LinearModel, tolerances: np.ndarray, window: int | None = None
                       ) -> Estimate:
    """Make an :class:`Estimate` with given tolerances, no correction (e.g. nominal +-5 %)."""
    t = np.asarray(tolerances, dtype=float)
    params = _parameters(model, np.zeros(model.Q), t)
    info = model.observer_info()
    return Estimate(model=model, parameters=params,
                    lp=LPSummary('given', float(np.sum(model.weights * t)), 0, 0, 0, 0, 0, 0.0,
                                 'none', 1.0),
                    coverage=Coverage(0, 0, 0, 0),
                    correction=CorrectionInfo(False, model.correction.g, 0, False),
                    noise=np.array(model.noise if info is None else info.allowance),
                    margin=1.0, observer=info,
                    window=model.default_window() if window is None else int(window))
