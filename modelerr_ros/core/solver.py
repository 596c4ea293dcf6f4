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

One loop, :func:`run_estimate`, over a record source (:class:`RecordSource`): records in
memory (:func:`estimate`, the command line), the estimator node's stored samples
(:mod:`modelerr_ros.core.stream`) and Dask futures (:mod:`modelerr_ros.fleet`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
import math
import time
from typing import Any, Callable, Sequence

import numpy as np
import numpy.typing as npt

from .correction import normal_terms, solve_normal, sum_terms
from .errors import DataError, EstimateError, InfeasibleError, ModelError
from .estimate import (
    CorrectionInfo, Coverage, Estimate, LPSummary, Outlier, ParameterEstimate, RecordInfo,
)
from .initial import estimate_x0
from .lp import generate, METHODS, RowBlock, solve_tolerances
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
    false_alarm_risk : float
        With ``disturbance``: the false-alarm risk per record the window test's margins are
        set for (:func:`modelerr_ros.core.disturbance.calibrate_window_test`).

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
    false_alarm_risk: float = 0.05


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


def _dead_need(part: 'RecordPart', m: int) -> np.ndarray:
    """Per output, the largest ``b`` of the part's rows that no entry affects (NaN: none)."""
    b = part.lp_b
    assert b is not None  # RecordPart.__post_init__ fills it in
    dead = ((b > 0) & ~np.any(part.coef > 0, axis=1)).reshape(-1, m)
    blk = b.reshape(-1, m)
    return np.array([blk[dead[:, o], o].max() if dead[:, o].any() else np.nan
                     for o in range(m)])


def _allowance_hint(needs: Sequence[np.ndarray], noise: np.ndarray,
                    outputs: Sequence[str]) -> str:
    """Say which noise allowance would cover the rows that no entry can explain."""
    worst = np.fmax.reduce(np.array(needs), axis=0) if len(needs) else np.array([])
    need = {outputs[o]: float(noise[o] + v) for o, v in enumerate(worst) if np.isfinite(v)}
    if not need:
        return ''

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
    (checked where it was made). With an observer the model runs as a predictor, and what
    must be stable is the predictor (``Ad - L C``, checked with the gain,
    :func:`checked_observer`): a corrected model with a slowly unstable mode (an unpiloted
    aircraft's phugoid, say) is accepted there, the measurements keep the predictor on track.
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
        if current.observer is None:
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


def check_warmups(names: Sequence[str], lengths: Sequence[int], warmups: Sequence[int]) -> None:
    """Every record with a warm-up must be longer than it (the warm-up gives no rows)."""
    for name, n, w in zip(names, lengths, warmups):
        if w and n <= w:
            raise DataError(f'record {name!r} has {n} samples, not more than its '
                            f'warm-up of {w}')


def mask_warmup(rec: Record, w: int) -> Record:
    """Return ``rec`` with its first ``w`` outputs masked (they only serve the state fit)."""
    if not w:
        return rec
    return replace(rec, y=np.concatenate([np.full((w, rec.y.shape[1]), np.nan), rec.y[w:]]))


# ---------------------------------------------------------------------- a record's rows
@dataclass(frozen=True)
class RecordPart:
    """
    One record's LP rows under the final corrected model, where its source keeps them.

    Attributes
    ----------
    record : Record
        The record as its rows see it (warm-up outputs masked).
    coef : ndarray (N m, Q)
        Interval coefficients, one row per sample and output.
    b : ndarray (N m,)
        Required half-widths ``max(|e| - nu, 0)`` (0: no row; disturbed samples too).
    e : ndarray (N m,)
        Residuals ``y - y_n`` (NaN: missing output, warm-up or settling).
    offset : int
        Global index of the record's first row.
    lp_b : ndarray (N m,) or None
        ``b`` with rejected outliers zeroed (None: ``b``).
    outliers : tuple of Outlier
        The rows the ratio test rejected.
    kept : int
        Samples past the settling that are not disturbed (the disturbance model).
    start : ndarray or None
        Local rows to start the constraint generation from (the previous solve's).
    block : RowBlock or None
        The rows for :func:`modelerr_ros.core.lp.generate` (made before the LP).

    """

    record: Record
    coef: np.ndarray
    b: np.ndarray
    e: np.ndarray
    offset: int
    lp_b: np.ndarray | None = None
    outliers: tuple = ()
    kept: int = 0
    start: np.ndarray | None = None
    block: RowBlock | None = None

    def __post_init__(self) -> None:
        if self.lp_b is None:
            object.__setattr__(self, 'lp_b', self.b)


def rows_part(rec: Record, coef: np.ndarray, e: np.ndarray, noise: np.ndarray, offset: int,
              start: np.ndarray | None = None) -> RecordPart:
    """Return the part of coefficients ``coef`` and residuals ``e`` (N, m): ``b`` per row."""
    # a missing output (NaN, e.g. a sensor message that did not arrive) gives no row: b = 0
    b = np.abs(e)
    b -= np.asarray(noise, dtype=float)[None, :]
    np.maximum(b, 0.0, out=b)
    b[np.isnan(e)] = 0.0
    return RecordPart(rec, coef, b.reshape(-1), e.reshape(-1), int(offset), start=start)


def sens_part(rec: Record, sens: Sensitivities, noise: np.ndarray, settle: int, offset: int,
              start: np.ndarray | None = None) -> RecordPart:
    """Return the rows of ``rec`` from its sensitivities (the first ``settle`` give none)."""
    coef = sens.coef.reshape(-1, sens.coef.shape[2])    # its rows as they are (no copy)
    return rows_part(rec, coef, _residual(rec, sens, settle), noise, offset, start)


def _rows(sens: Sequence[Sensitivities], records: Sequence[Record], noise: np.ndarray,
          settle: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the rows of several records stacked: ``coef``, ``b``, ``e`` (tests, benchmarks)."""
    parts = [sens_part(r, s, noise, settle, 0) for r, s in zip(records, sens)]
    coef, b, e = (np.concatenate([getattr(p, k) for p in parts]) for k in ('coef', 'b', 'e'))
    return coef, b, e


def _part_residuals(part: RecordPart, m: int) -> np.ndarray:
    return part.e.reshape(-1, m)


def _drop_disturbed(part: RecordPart, dm, settle: int, m: int) -> RecordPart:
    """Return ``part`` without the rows of its disturbed samples (``b`` 0 there)."""
    dist = dm.assess(part.e.reshape(-1, m), settle)[1]
    b = part.b.copy()
    b.reshape(-1, m)[dist] = 0.0
    return replace(part, b=b, lp_b=b, kept=int((~dist[settle:]).sum()))


def _part_kept(part: RecordPart) -> int:
    return part.kept


def _reject_outliers(part: RecordPart, scale: np.ndarray, outputs: tuple[str, ...],
                     factor: float, half: int) -> RecordPart:
    reject, found = _outliers(part.coef, part.b, scale, [part.record], outputs, factor, half)
    return replace(part, lp_b=np.where(reject, 0.0, part.b), outliers=tuple(found))


def _part_outliers(part: RecordPart) -> tuple:
    return part.outliers


def _part_block(part: RecordPart, cost: np.ndarray, ub: np.ndarray, outputs: tuple[str, ...]
                ) -> RecordPart:
    label = _row_labeler([part.record], outputs)
    assert part.lp_b is not None  # RecordPart.__post_init__ fills it in
    block = RowBlock(part.coef, part.lp_b, cost, ub, part.offset, label, start=part.start)
    block.check_finite()
    return replace(part, block=block)


def on_block(part: RecordPart, fn: Callable, *args):
    """Call ``fn(part.block, *args)`` (the generation's row passes on a part)."""
    return fn(part.block, *args)


def _part_rows(part: RecordPart) -> tuple[np.ndarray, np.ndarray]:
    assert part.lp_b is not None  # RecordPart.__post_init__ fills it in
    return part.coef, part.lp_b


def _part_coverage(part: RecordPart, t: np.ndarray, m: int) -> tuple[int, int, int, int]:
    """Count samples, rows, samples outside and rows outside the intervals of ``t``."""
    rows_out = part.b > (part.coef @ t) * (1.0 + COVERAGE_RTOL)
    return (part.record.N, int(part.b.size), int(rows_out.reshape(-1, m).any(axis=1).sum()),
            int(rows_out.sum()))


# ---------------------------------------------------------------------- record sources
class RecordSource:
    """
    The records of an estimate, as the estimate loop (:func:`run_estimate`) sees them.

    Given a model, a source yields the records' summed least-squares terms (:meth:`terms`)
    and their LP rows (:meth:`rows`: one :class:`RecordPart` per record, kept where the
    source keeps them); the loop then maps functions over the parts (:meth:`apply`,
    :meth:`update`, :meth:`lp_apply`), as :func:`modelerr_ros.core.lp.generate` does over
    row blocks. The loop does not know where the records are: in memory
    (:class:`MemorySource`, ``modelerr estimate``), stored samples with warm-start state
    (:class:`modelerr_ros.core.stream.SampleSource`, the estimator node) or Dask futures
    (``modelerr_ros.fleet``).

    Attributes
    ----------
    names : list of str
    lengths : list of int
        Samples per record.
    parts : list
        The parts of the last :meth:`rows` (or futures of them).
    lp_batch : int or None
        Rows per constraint-generation round (None: :func:`~modelerr_ros.core.lp.generate`'s).

    """

    @property
    def lp_batch(self) -> int | None:
        """Rows per constraint-generation round (None: the generation's default)."""
        return None

    def __init__(self, names: Sequence[str], lengths: Sequence[int]) -> None:
        self.names = list(names)
        self.lengths = [int(n) for n in lengths]
        self.parts: list = []
        self.model: LinearModel | None = None
        self.window = 0

    def check(self, model: LinearModel) -> None:
        """Refuse records the model cannot take (none at all, wrong sizes)."""
        if not self.names:
            raise DataError('no records given: pass at least one data file')

    def prepare(self, model: LinearModel, window: int) -> None:
        """Take the nominal model (after ``variation``) and the rapid window."""
        self.model, self.window = model, int(window)

    def prepared_model(self) -> LinearModel:
        """Return the model of :meth:`prepare` (an error before it)."""
        if self.model is None:
            raise RuntimeError('the record source is used before prepare()')
        return self.model

    def offsets(self, m: int) -> np.ndarray:
        """Return the global row index of every record's first row, and the total."""
        return np.cumsum([0] + [n * m for n in self.lengths])

    def observer_info(self, current: LinearModel, disc, c: np.ndarray):
        """Return the predictor of ``current`` (None: open loop), unchecked."""
        return current.observer_info(disc)

    def refit(self, current: LinearModel, disc) -> None:
        """Fit the initial states of the records with a warm-up under ``current``."""

    def terms(self, current: LinearModel, disc, info, c: np.ndarray,
              stage: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Return the correction's normal terms summed over the records, in record order."""
        raise NotImplementedError

    def rows(self, current: LinearModel, disc, info, c: np.ndarray, noise: np.ndarray,
             settle: int, correcting: bool, stage: str | None = None) -> None:
        """Make every record's :class:`RecordPart` under ``current`` (in :attr:`parts`)."""
        raise NotImplementedError

    def apply(self, fn: Callable, *args) -> list:
        """Return ``[fn(part, *args) for part in parts]``, run where the parts are."""
        return [fn(p, *args) for p in self.parts]

    def update(self, fn: Callable, *args) -> None:
        """Replace every part by ``fn(part, *args)``."""
        self.parts = [fn(p, *args) for p in self.parts]

    def lp_apply(self, fn: Callable, *args) -> list:
        """``apply`` of :func:`modelerr_ros.core.lp.generate`: ``fn`` on every part's block."""
        return [fn(p.block, *args) for p in self.parts]

    def all_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Return every record's rows stacked (``coef``, ``b``): the one-LP methods."""
        rows = self.apply(_part_rows)
        if len(rows) == 1:
            return rows[0]
        return (np.concatenate([r[0] for r in rows]), np.concatenate([r[1] for r in rows]))

    def row_label(self, outputs: Sequence[str]) -> Callable[[int], str]:
        """Return global row index -> record, sample, time and output."""
        raise NotImplementedError

    def infos(self) -> tuple[RecordInfo, ...]:
        """Return the records' names, lengths and first and last times."""
        raise NotImplementedError


class MemorySource(RecordSource):
    """
    Records in memory, each simulated from its own initial state (the command line).

    ``x0s`` and ``warmups`` as for :func:`estimate`; ``progress`` reports each record
    simulated. ``records`` (after :meth:`prepare`) are the records that give rows
    (warm-up outputs masked); ``fit_records`` keep the warm-up outputs for the state fit.
    """

    def __init__(self, records: Sequence[Record], x0s: Sequence[np.ndarray | None] | None = None,
                 warmups: Sequence[int] | None = None, progress: Progress | None = None
                 ) -> None:
        super().__init__([r.name for r in records], [r.N for r in records])
        self.fit_records = list(records)
        self.records = self.fit_records
        self.progress = progress
        self.x0s: list[np.ndarray | None] = (list(x0s) if x0s is not None
                                             else [None] * len(records))
        self.warm = [int(w) for w in warmups] if warmups is not None else [0] * len(records)

    def check(self, model: LinearModel) -> None:
        check_records(model, self.fit_records)

    def prepare(self, model: LinearModel, window: int) -> None:
        super().prepare(model, window)
        check_warmups(self.names, self.lengths, self.warm)
        self.records = [mask_warmup(r, w) for r, w in zip(self.fit_records, self.warm)]

    def refit(self, current: LinearModel, disc) -> None:
        for i, (r, w) in enumerate(zip(self.fit_records, self.warm)):
            if w:
                self.x0s[i] = estimate_x0(current, r.u[:w], r.y[:w], disc=disc)

    def _done(self, stage: str | None, k: int) -> None:
        if stage is not None and self.progress is not None:
            self.progress(stage, k + 1, len(self.records))

    def terms(self, current: LinearModel, disc, info, c: np.ndarray,
              stage: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Sum every record's terms, :func:`record_terms`, in record order."""
        gain = None if info is None else info.L
        settle = 0 if info is None else int(info.settle)
        model = self.prepared_model()
        out = []
        for k, (r, x0) in enumerate(zip(self.records, self.x0s)):
            out.append(record_terms(r, current, disc, gain, settle, self.window,
                                    model.weights, x0))
            self._done(stage, k)
        return sum_terms(out, model.Q)

    def rows(self, current: LinearModel, disc, info, c: np.ndarray, noise: np.ndarray,
             settle: int, correcting: bool, stage: str | None = None) -> None:
        """
        Simulate every record under ``current`` and keep its rows, not its sensitivities.

        Warm-up outputs (masked in ``records``) correct no predictor, as in ``monitor
        --start-state estimate`` and the RMI node.
        """
        self.parts = []
        offsets = self.offsets(current.m)
        for k, (r, x0) in enumerate(zip(self.records, self.x0s)):
            kw = {} if info is None else {'y': r.y, 'gain': info.L}
            sens = sensitivities(current, r.u, x0, self.window, disc, **kw)
            self.parts.append(sens_part(r, sens, noise, settle, offsets[k]))
            self._done(stage, k)

    def row_label(self, outputs: Sequence[str]) -> Callable[[int], str]:
        return _row_labeler(self.records, outputs)

    def infos(self) -> tuple[RecordInfo, ...]:
        return tuple(RecordInfo(r.name, r.N, float(r.time[0]), float(r.time[-1]))
                     for r in self.records)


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


def _merge_groups(lengths: Sequence[int], m: int) -> np.ndarray:
    """Heuristic merge key of every row: (record, block of HEURISTIC_MERGE samples, output)."""
    starts = np.cumsum([0] + list(lengths))  # no block spans two records
    return np.concatenate([
        (start + np.arange(n) // HEURISTIC_MERGE)[:, None] * m + np.arange(m)[None, :]
        for start, n in zip(starts, lengths)]).reshape(-1)


# ---------------------------------------------------------------------- the estimate loop
@dataclass
class _Fit:
    """Where the correction iterations stand: the correction and what follows from it."""

    c: np.ndarray
    current: LinearModel
    info: Any = None
    steps: list = field(default_factory=list)
    converged: bool = False


class _Loop:
    """One estimate over a record source: the steps of :func:`run_estimate`."""

    def __init__(self, model: LinearModel, source: RecordSource, opts: EstimateOptions,
                 progress: Progress | None, on_round: Callable[[str, int, float], None] | None
                 ) -> None:
        self.model, self.source, self.opts = model, source, opts
        self.progress, self.on_round = progress, on_round
        settings = model.correction
        self.do_corr = settings.enabled if opts.correction is None else bool(opts.correction)
        self.max_it = settings.iterations if opts.iterations is None else int(opts.iterations)
        self.timings: dict[str, float] = {}

    def _tell(self, stage: str, done: int, total: int, value: float) -> None:
        if self.progress is not None:
            self.progress(stage, done, total)
        if self.on_round is not None:
            self.on_round(stage, done, value)

    def _move(self, fit: _Fit, c: np.ndarray):
        """Go to the correction ``c``: the corrected model, its predictor, the refit states."""
        model, src = self.model, self.source
        fit.c = c
        fit.current = model if c is None or not np.any(c) else corrected_model(model, c)
        disc = fit.current.discretize()
        fit.info = checked_observer(model, fit.current, src.lengths,
                                    lambda: src.observer_info(fit.current, disc, fit.c))
        src.refit(fit.current, disc)
        return disc

    def _rows(self, fit: _Fit, disc, stage: str | None = None) -> None:
        info = fit.info
        noise = np.asarray(self.model.noise if info is None else info.allowance, dtype=float)
        self.source.rows(fit.current, disc, info, fit.c, noise,
                         0 if info is None else int(info.settle), self.do_corr, stage)

    def correct(self, start: npt.ArrayLike | None) -> _Fit:
        """
        Iterate the constant correction (paper Eqs. 23-24) from ``start`` (default zero).

        Every re-simulation but the last gives only the least-squares terms; the last one
        (converged, or the iteration limit) gives the LP rows.
        """
        model, settings, W = self.model, self.model.correction, self.model.weights
        t0 = time.perf_counter()
        c = np.zeros(model.Q) if start is None or not self.do_corr else np.array(
            start, dtype=float)
        fit = _Fit(c, model)
        disc = self._move(fit, c)
        if not (self.do_corr and self.max_it > 0):
            self._rows(fit, disc, 'sensitivities')
            self.timings['sensitivities'] = time.perf_counter() - t0
            if self.do_corr and self.progress is not None:
                self.progress('correction', 0, self.max_it)
            self.timings['correction'] = 0.0
            return fit
        # only the correction's least-squares terms: the rows come after its last step
        A, r = self.source.terms(fit.current, disc, fit.info, fit.c, 'sensitivities')
        self.timings['sensitivities'] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if self.progress is not None:
            self.progress('correction', 0, self.max_it)
        for it in range(self.max_it):
            d = solve_normal(A, r, W, settings.g, fit.c)
            fit.steps.append(float(np.max(np.abs(W * d))))
            disc = self._move(fit, fit.c + d)
            done = fit.steps[-1] <= settings.tol
            if done or it == self.max_it - 1:
                self._rows(fit, disc)
            else:
                A, r = self.source.terms(fit.current, disc, fit.info, fit.c)
            self._tell('correction', it + 1, self.max_it, fit.steps[-1])
            if done:
                fit.converged = True
                break
        self.timings['correction'] = time.perf_counter() - t0
        return fit

    def disturbance(self, info):
        """Learn where the disturbance is; its samples' rows go (``b`` 0 there)."""
        from .disturbance import calm_sd, DISTURBED_FACTOR, DisturbanceModel

        model, src = self.model, self.source
        if info is None:
            raise EstimateError('learning the disturbance needs an observer (the innovations '
                                'of a one-step predictor): give the model an observer block')
        sd = calm_sd(src.apply(_part_residuals, model.m), info.settle)
        if not np.all(np.isfinite(sd)):
            bad = [o for o, v in zip(model.outputs, sd) if not np.isfinite(v)]
            raise EstimateError(f'the innovations of {bad} are zero or missing on every '
                                'record: no disturbance level can be learned for them')
        dm = DisturbanceModel.for_dt(model.dt, sd)
        ratio = sd / model.observer.sensor_sigma(model.noise)
        if np.max(ratio) > DISTURBED_FACTOR ** 2:
            o = int(np.argmax(ratio))
            raise EstimateError(
                f"no training record is calm: the calmest one's innovations of "
                f'{model.outputs[o]} are {ratio[o]:.3g} times its sensor sigma (more than '
                f'{DISTURBED_FACTOR ** 2:g}), so the disturbance cannot be told apart from the '
                'modelling error; add flights in calm air (or check observer.sensor_noise)')
        src.update(_drop_disturbed, dm, info.settle, model.m)
        kept = sum(src.apply(_part_kept))
        first = info.settle + dm.lag + dm.min_samples + dm.width  # the first that can be calm
        if kept == 0 and all(n <= first for n in src.lengths):
            raise EstimateError('the training records are too short to learn the disturbance: '
                                f'a sample can count as calm only {first * model.dt:g} s into '
                                "a record (the predictor's settling, the local scale's lag, "
                                'first samples and window); give longer records')
        if kept == 0:
            raise EstimateError('every training sample is disturbed (the innovation scale is '
                                f"more than {dm.factor:g} times the calmest record's "
                                'everywhere): the tolerances cannot be told apart from the '
                                'disturbance; add calm flights')
        return dm

    def tolerances(self, info):
        """Solve the tolerance LP over the parts (constraint generation: part by part)."""
        model, src, opts = self.model, self.source, self.opts
        F = np.asarray(model.weights, dtype=float)
        ub = model.uppers * F

        def report(k: int, used: int) -> None:
            self._tell('LP rounds', k, 0, used)
        try:
            if opts.lp_method == 'generation':
                src.update(_part_block, F, ub, tuple(model.outputs))
                return generate(src.lp_apply, F, ub, batch=src.lp_batch, report=report)
            coef, b = src.all_rows()
            return solve_tolerances(
                coef, b, model.weights, model.uppers, method=opts.lp_method,
                row_label=src.row_label(model.outputs),
                groups=(_merge_groups(src.lengths, model.m)  # heuristic only
                        if opts.lp_method == 'heuristic' else None),
                blocks=src.offsets(model.m), report=report)
        except InfeasibleError as exc:
            hint = '' if info is not None else _allowance_hint(
                src.apply(_dead_need, model.m), model.noise, model.outputs)
            raise InfeasibleError(f'{exc}{hint}') from None


def run_estimate(model: LinearModel, source: RecordSource,
                 options: EstimateOptions | None = None, *, start: npt.ArrayLike | None = None,
                 progress: Progress | None = None,
                 on_round: Callable[[str, int, float], None] | None = None) -> Estimate:
    """
    Estimate over any record source: correction, LP rows, tolerance LP, coverage.

    Parameters
    ----------
    model : LinearModel
        Nominal model with its uncertain entries.
    source : RecordSource
        Where the records are (:class:`MemorySource`, the node's samples, Dask futures).
    options : EstimateOptions, optional
        How to estimate (default: as the model file says).
    start : array_like (Q,), optional
        Correction to start the iterations from (default zero). They stop at the first
        step whose relative size is at most ``correction.tol``.
    progress : callable, optional
        As for :func:`estimate`.
    on_round : callable, optional
        ``on_round(stage, number, value)`` after each correction iteration (``'correction'``,
        its step) and LP solve (``'LP rounds'``, the rows in the LP).

    """
    opts = options or EstimateOptions()
    t_start = time.perf_counter()
    source.check(model)
    model, window = checked_options(model, opts)
    source.prepare(model, window)
    loop = _Loop(model, source, opts, progress, on_round)
    fit = loop.correct(start)
    info = fit.info
    dmodel = loop.disturbance(info) if opts.disturbance else None
    if opts.reject_outliers:
        source.update(_reject_outliers, 1.0 / model.weights, tuple(model.outputs),
                      opts.outlier_ratio, opts.outlier_window)
    res = loop.tolerances(info)
    timings = loop.timings
    timings['lp'] = res.seconds
    cov = source.apply(_part_coverage, res.tolerances, model.m)
    outliers = [o for found in source.apply(_part_outliers) for o in found]
    settings = model.correction
    timings['total'] = time.perf_counter() - t_start
    return Estimate(
        model=fit.current, parameters=_parameters(model, fit.c, res.tolerances),
        lp=LPSummary(**{f.name: getattr(res, f.name) for f in fields(LPSummary)}),
        coverage=Coverage(*(int(sum(v[i] for v in cov)) for i in range(4))),
        correction=CorrectionInfo(enabled=loop.do_corr, g=settings.g,
                                  iterations=len(fit.steps), converged=fit.converged,
                                  steps=tuple(fit.steps)),
        noise=np.array(model.noise if info is None else info.allowance), margin=1.0,
        window=window, records=source.infos(), outliers=tuple(outliers), timings=timings,
        observer=info, disturbance=dmodel)


def estimate(model: LinearModel, records: Sequence[Record], options: EstimateOptions | None = None,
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
    x0s : sequence, optional
        Initial nominal state of each record (default ``model.x0``).
    warmups : sequence of int, optional
        Per record, 0 or a warm-up of ``W`` samples: that record's initial state is fitted to
        its first ``W`` outputs under the current model (refitted after every correction
        step; :func:`modelerr_ros.core.initial.estimate_x0`) and those samples give no rows.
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
    return run_estimate(model, MemorySource(records, x0s, warmups, progress), options,
                        progress=progress)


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
