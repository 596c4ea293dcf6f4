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
Held-out validation, margin calibration and leave-one-record-out cross-validation.

The margin multiplies the tolerance part of every interval (the noise allowance stays). For a
record, the smallest margin with no alarm follows in closed form: a sample-output with
``b = max(|e| - nu, 0)`` and tolerance part ``w`` is outside for every margin below
``rho = b / w``; an alarm needs ``k`` consecutive outside samples of one output, so the record
raises none exactly when the margin is at least the largest, over outputs and windows of ``k``
consecutive samples, of the smallest ``rho`` in the window.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

from .errors import DataError, ModelerrError, ModelError
from .estimate import Estimate
from .records import Record
from .rmi import DEFAULT_K, intervals, intervals_of, record_sensitivities, tolerance_part
from .solver import estimate, EstimateOptions


@dataclass(frozen=True)
class RecordValidation:
    """
    Validation of one record against an estimate.

    Attributes
    ----------
    name : str
    samples : int
    outside : int
        Samples with some output outside its interval.
    alarm_samples : int
    episodes : int
    first_alarm : float or None
    margin_needed : float
        Smallest margin (>= 1) with no alarm on this record (``inf`` when none suffices).
    dominant : dict
        Per output, ``[(entry, share), ...]`` of the tolerance terms at the outside samples,
        largest first.
    onset : float or None
        Known fault onset (faulty records).
    delay : float or None
        Start of the first alarm episode that begins at or after the onset, minus the onset
        (an alarm already in progress at the onset is no detection).
    pre_onset : int
        Alarm samples before the onset (faulty records): false alarms before the fault.
    unmonitored : int
        Samples where some output is not monitored (no finite interval or measurement):
        neither inside nor outside, so no alarm can come from them.

    """

    name: str
    samples: int
    outside: int
    alarm_samples: int
    episodes: int
    first_alarm: float | None
    margin_needed: float
    dominant: dict
    onset: float | None = None
    delay: float | None = None
    unmonitored: int = 0
    pre_onset: int = 0

    @property
    def detected(self) -> bool:
        """Tell whether an alarm episode began at or after the onset (faulty records)."""
        return self.delay is not None


def _ratios(est: Estimate, rec: Record, sens=None, w: np.ndarray | None = None) -> np.ndarray:
    """``rho = b / w`` per sample and output (``w``: the tolerance part ``coef @ t``)."""
    sens = record_sensitivities(est, rec) if sens is None else sens
    w = tolerance_part(est, sens.coef) if w is None else w
    b = np.subtract(rec.y, sens.yn)
    np.abs(b, out=b)
    b -= est.noise
    dm = est.disturbance
    if dm is not None:      # a disturbed sample's interval has the gusts' part too
        scale, dist, unknown = dm.assess(np.subtract(rec.y, sens.yn), est.settle)
        b -= dm.gust_part(scale, dist, unknown)
        b[unknown] = 0.0          # the scale not known yet: no outside test, no margin needed
        b[np.isnan(b)] = 0.0
    np.maximum(b, 0.0, out=b)
    b[:est.settle] = 0.0
    # b / w where b > 0 and w > 0, inf where b > 0 and not w > 0, 0 elsewhere (NaN b too)
    pos = b > 0
    with np.errstate(divide='ignore', invalid='ignore'):
        rho = np.divide(b, w, out=b)
    rho[pos & ~(w > 0)] = np.inf
    rho[~pos] = 0.0
    return rho


def margin_needed(est: Estimate, rec: Record, k: int = DEFAULT_K) -> float:
    """Smallest margin (never below 1) with which ``rec`` raises no alarm."""
    return max(1.0, score_needed(est, rec, k))


def score_needed(est: Estimate, rec: Record, k: int = DEFAULT_K) -> float:
    """
    Smallest margin with which ``rec`` raises no alarm, not clipped at 1 (its score).

    The largest, over outputs and windows of ``k`` samples, of the smallest exceedance ratio
    in the window: 0 when every residual is within the noise allowance, below 1 when the
    record would fit a narrower band; ``inf`` when no margin covers it. The false-alarm risk
    ranks these (:mod:`modelerr_ros.core.risk`).
    """
    return _score_from(_ratios(est, rec), k)


def _score_from(rho: np.ndarray, k: int) -> float:
    N = rho.shape[0]
    if N < k:
        return 0.0
    window_min = rho[:N - k + 1].copy()      # the smallest rho of each window of k samples
    for i in range(1, k):
        np.minimum(window_min, rho[i:N - k + 1 + i], out=window_min)
    return float(window_min.max())


def _margin_from(rho: np.ndarray, k: int) -> float:
    return max(1.0, _score_from(rho, k))


RESTART_SPACING_S = 5.0     # one mid-flight start tried every 5 s of each training record
RESTART_HORIZON_S = 300.0   # each judged over the 300 s after its warm-up


def restart_factor(est: Estimate, records: Sequence[Record], warmup: int,
                   k: int = DEFAULT_K, spacing: int | None = None,
                   horizon: int | None = None) -> Estimate:
    """
    Measure the margin a record started mid-flight needs, on the estimate's training records.

    A record that does not start at the model's ``x0`` (after a gap, dropped messages or a
    restart) has its state fitted to a ``warmup`` of outputs (open loop), or the observer's
    predictor starts from ``x0`` and settles. That fit leaves an error in the directions the
    outputs see badly (on the F-16, the airspeed of the phugoid), and the tolerances, learned
    from records that started at ``x0``, do not cover it: cut out of the middle of a healthy
    training flight, such a start needed up to 8.6 times the tolerance part.

    Every ``spacing`` samples of every record, a start mid-flight is made as the monitors make
    it and judged over ``horizon`` samples after its warm-up; the factor is the largest margin
    (:func:`margin_needed`) any of them needed, never below 1. The monitors apply
    ``margin x factor`` to a record that starts mid-flight.

    Parameters
    ----------
    est : Estimate
        The estimate (its corrected model, tolerances and observer).
    records : sequence of Record
        The records it was made from.
    warmup : int
        Warm-up samples of the initial-state fit (open loop); ignored with an observer, whose
        predictor starts from ``x0`` and settles over ``est.settle`` samples.
    k : int
        Consecutive samples outside for an alarm.
    spacing, horizon : int, optional
        Samples between starts (default 5 s) and judged after each warm-up (default 300 s).

    Returns
    -------
    Estimate
        ``est`` with ``restart_factor``, ``restart_warmup`` and ``restart_cuts`` set
        (``restart_cuts`` 0 when no record is long enough for a start).

    """
    from dataclasses import replace

    from .initial import warm_start

    dt = est.model.dt
    spacing = max(1, int(round(RESTART_SPACING_S / dt))) if spacing is None else spacing
    horizon = max(1, int(round(RESTART_HORIZON_S / dt))) if horizon is None else horizon
    observer = est.gain is not None
    lead = est.settle if observer else warmup
    if not observer and warmup < 1:
        raise DataError(f'restart factor: warm-up of {warmup} samples, need at least 1')
    base = est.with_margin(1.0)
    worst, cuts = 1.0, 0
    for rec in records:
        for c in range(spacing, rec.N - lead - k, spacing):
            e = min(rec.N, c + lead + horizon)
            cut = replace(rec, time=rec.time[c:e], u=rec.u[c:e], y=rec.y[c:e],
                          name=f'{rec.name}@{c}')
            if not np.isfinite(cut.y[:max(lead, 1)]).any():
                continue                  # nothing to fit the state to: no monitor either
            if observer:
                x0 = None
            else:
                try:
                    cut, x0 = warm_start(est.model, cut, warmup)
                except DataError:
                    continue
            rho = _ratios(base, cut, record_sensitivities(base, cut, x0))
            worst = max(worst, _margin_from(rho, k))
            cuts += 1
    if not math.isfinite(worst):
        raise DataError('restart factor: a start mid-flight within the training records '
                        'left an output outside any margin (an interval of width 0); '
                        'give the entries tolerances or the outputs a noise allowance')
    return replace(est, restart_factor=float(worst), restart_warmup=0 if observer else warmup,
                   restart_cuts=cuts)


def validate_record(est: Estimate, rec: Record, k: int = DEFAULT_K,
                    onset: float | None = None,
                    x0: np.ndarray | None = None) -> RecordValidation:
    """
    Outside samples, alarms, needed margin and dominant entries for one record.

    ``x0``: the record's initial state (default: the model's), e.g. fitted to a warm-up.
    """
    sens = record_sensitivities(est, rec, x0)      # once: intervals, ratios and margin
    w = tolerance_part(est, sens.coef)             # once: the intervals and the ratios
    iv = intervals_of(est, rec, sens, k=k, part=w)
    rho = _ratios(est, rec, sens, w)
    dominant: dict[str, list[tuple[str, float]]] = {}
    names = est.model.entry_names
    for o, out in enumerate(est.model.outputs):
        sel = iv.outside[:, o]
        if not sel.any():
            continue
        # the tolerance terms coef * t at the outside samples only
        tot = (sens.coef[sel, o, :] * est.tolerances).sum(axis=0)
        if tot.sum() <= 0:
            dominant[out] = []
            continue
        share = tot / tot.sum()
        order = np.argsort(-share)
        dominant[out] = [(names[q], float(share[q])) for q in order[:3] if share[q] > 0]
    delay, pre_onset = None, 0
    if onset is not None:
        at_or_after = iv.time >= onset - 1e-9
        pre_onset = int((iv.alarm & ~at_or_after).sum())
        starts = iv.alarm.copy()                 # the first sample of every alarm episode
        starts[1:] &= ~iv.alarm[:-1]
        after = np.flatnonzero(starts & at_or_after)
        if after.size:
            delay = float(iv.time[after[0]] - onset)
    return RecordValidation(
        name=rec.name, samples=rec.N, outside=int(iv.outside.any(axis=1).sum()),
        alarm_samples=int(iv.alarm.sum()), episodes=iv.alarm_episodes,
        first_alarm=iv.first_alarm, margin_needed=_margin_from(rho, k),
        dominant=dominant, onset=onset, delay=delay, unmonitored=iv.unmonitored_samples,
        pre_onset=pre_onset)


def calibrate(est: Estimate, heldout: Sequence[Record], k: int = DEFAULT_K) -> float:
    """
    Smallest margin with zero alarms on every held-out record.

    Raises
    ------
    DataError
        When a held-out record cannot be covered by any margin (a residual where every
        tolerance term is zero).

    """
    if not heldout:
        raise DataError('calibration needs at least one held-out record')
    margins = [margin_needed(est, r, k) for r in heldout]
    worst = int(np.argmax(margins))
    if not math.isfinite(margins[worst]):
        raise DataError(f'record {heldout[worst].name!r} has a residual that no margin covers '
                        '(all tolerance terms are zero there); add it to the training records')
    return float(margins[worst])


def cross_validate(model, records: Sequence[Record], options: EstimateOptions | None = None,
                   k: int = DEFAULT_K, folds: int | None = None) -> tuple[float, list[float]]:
    """
    Leave-records-out calibration over the training records.

    Records are split into ``folds`` groups (default: one record each, leave-one-record-out);
    each group is held out in turn, the estimate made from the others, and the margin the
    group needs is measured. Returns the largest and the list per fold.
    """
    scores = left_out_scores(model, records, options, k, folds)
    return fold_margins([r.name for r in records], scores, folds)


def check_folds(n: int, folds: int | None) -> int:
    """Return the number of folds for ``n`` records (default ``n``), or raise DataError."""
    folds = n if folds is None else int(folds)
    if n < 2:
        raise DataError('cross-validation needs at least 2 training records (--cross-validate, '
                        '--false-alarm-risk): give more training records')
    if not 2 <= folds <= n:
        raise DataError(f'--cross-validate {folds}: give between 2 and {n} folds')
    return folds


def left_out_scores(model, records: Sequence[Record], options: EstimateOptions | None = None,
                    k: int = DEFAULT_K, folds: int | None = None) -> list[float]:
    """
    Each record's score (:func:`score_needed`) under the estimate made without its fold.

    Record ``i`` is in fold ``i % folds``; returned in record order.
    """
    folds = check_folds(len(records), folds)
    scores = [0.0] * len(records)
    for f in range(folds):
        train = [r for i, r in enumerate(records) if i % folds != f]
        est = estimate(model, train, options)
        for i, r in enumerate(records):
            if i % folds == f:
                scores[i] = score_needed(est, r, k)
    return scores


def time_fold_scores(model, records: Sequence[Record], options: EstimateOptions | None = None,
                     k: int = DEFAULT_K, folds: int = 5) -> tuple[list[float], list[float]]:
    """
    Scores of stretches in time: for one record or a few, where no flights can be left out.

    The samples (the records in order, as one timeline) are cut into ``folds`` stretches of
    about equal length; each is left out in turn, the estimate made from the rest (the pieces
    of other stretches as records of their own) and the margin the stretch needs measured (the
    largest score of its pieces, as :func:`score_needed`). Needs an observer: a piece cut
    mid-flight starts from an unknown state, which the predictor forgets in its settling
    samples (those give no rows and no test); every stretch must be at least twice as long.
    Stretches of one flight are not independent flights: a risk stated from them
    (:func:`modelerr_ros.core.risk.false_alarm_risk`) is per stretch of that length, and too
    optimistic where conditions persist across stretches.

    Returns
    -------
    scores : list of float
        One per stretch, in time order.
    hours : list of float
        The stretches' durations in hours.

    Raises
    ------
    ModelError
        The model has no observer.
    DataError
        Fewer than 2 folds, or stretches shorter than twice the predictor's settling.

    """
    if model.observer is None:
        raise ModelError('folds in time need an observer in the model file: a stretch cut '
                         'mid-flight starts from an unknown state the open-loop model keeps')
    folds = int(folds)
    total = sum(r.N for r in records)
    settle = model.observer_info().settle
    if folds < 2:
        raise DataError(f'folds in time: give at least 2 folds (got {folds})')
    if total // folds < 2 * settle:
        raise DataError(f'folds in time: {folds} stretches of {total // folds} samples are '
                        f"shorter than twice the predictor's settling ({settle} samples): give "
                        f'at most {max(1, total // (2 * settle))} folds or more samples')
    edges = [round(f * total / folds) for f in range(folds + 1)]
    pieces: list[tuple[int, Record]] = []     # (stretch, piece)
    start = 0
    for rec in records:
        for f in range(folds):
            a, b = max(edges[f], start), min(edges[f + 1], start + rec.N)
            if b - a > k:                        # a sliver at a record's end: no window
                i, j = a - start, b - start
                pieces.append((f, Record(rec.time[i:j], rec.u[i:j], rec.y[i:j],
                                         f'{rec.name}[{i}:{j}]')))
        start += rec.N
    scores = []
    for f in range(folds):
        train = [r for g, r in pieces if g != f]
        est = estimate(model, train, options)
        scores.append(max(score_needed(est, r, k) for g, r in pieces if g == f))
    hours = [(edges[f + 1] - edges[f]) * model.dt / 3600.0 for f in range(folds)]
    return scores, hours


def fold_margins(names: Sequence[str], scores: Sequence[float], folds: int | None = None
                 ) -> tuple[float, list[float]]:
    """
    Return the margin each fold needs (its records' largest score, at least 1) and the largest.

    ``names``: the records' names, in the order of ``scores`` (record ``i`` in fold
    ``i % folds``).

    Raises
    ------
    DataError
        A left-out record no margin covers (named).

    """
    folds = check_folds(len(names), folds)
    for name, s in zip(names, scores):
        if not math.isfinite(s):
            raise DataError(f'record {name!r} has a residual that no margin covers (all '
                            'tolerance terms are zero there); add it to the training records')
    per_fold = [max(1.0, max(s for i, s in enumerate(scores) if i % folds == f))
                for f in range(folds)]
    return max(per_fold), per_fold


#: process-noise scales tried by :func:`tune_observer` (decades)
TUNE_GRID = tuple(10.0 ** e for e in range(-8, 1))


@dataclass(frozen=True)
class TuneRow:
    """
    One process-noise scale of :func:`tune_observer`.

    Attributes
    ----------
    scale : float
    margin : float
        Smallest margin with no alarm on any left-out record (``nan`` when the scale failed).
    width : ndarray (m,)
        Mean interval width per output on the left-out records with that margin.
    score : float
        Mean over outputs of ``width / nu`` (the width in units of the noise allowance).
    error : str
        Why the scale failed (empty when it did not).

    """

    scale: float
    margin: float
    width: np.ndarray
    score: float
    error: str = ''


def tune_observer(model, records: Sequence[Record], options: EstimateOptions | None = None,
                  k: int = DEFAULT_K, grid: Sequence[float] = TUNE_GRID
                  ) -> tuple[float, float, list[TuneRow]]:
    """
    Compare the observer's process-noise scales by left-out interval width.

    Width is not what detection needs: a predictor of high gain narrows the interval and the
    failure's signature together. ``modelerr estimate --tune-observer`` compares the scales by
    the smallest detectable entry change at a stated false-alarm risk instead
    (:func:`modelerr_ros.core.detect.select_setting`); this comparison remains for the cluster's
    parallel version, which reproduces it.

    For every scale of ``grid`` each record is left out in turn, the estimate made from the
    others and the margin it needs for no alarm measured; the scale's margin is the largest of
    these and its width the mean interval width on the left-out records with that margin. The
    chosen scale has the smallest width (mean over outputs, each in units of its noise
    allowance) at zero left-out alarms.

    Returns
    -------
    scale, margin : float
    rows : list of TuneRow

    Raises
    ------
    DataError
        Fewer than 2 records, or no scale of the grid works.
    ModelError
        The model has no ``observer`` of kind ``kalman``.

    """
    if model.observer is None or model.observer.kind != 'kalman':
        raise ModelError('--tune-observer needs an observer of kind kalman in the model file '
                         "(add 'observer: {kind: kalman}')")
    if len(records) < 2:
        raise DataError('--tune-observer needs at least 2 training records (leave-one-out)')
    rows = []
    for scale in grid:
        try:
            m = model.with_observer(model.observer.with_process_noise(scale))
            folds = []
            for i, held in enumerate(records):
                est = estimate(m, [r for j, r in enumerate(records) if j != i], options)
                folds.append((est, held, margin_needed(est, held, k)))
            margin = max(f[2] for f in folds)
            if not math.isfinite(margin):
                raise DataError('a left-out record has a residual no margin covers')
            widths = []
            for est, held, _ in folds:
                iv = intervals(est.with_margin(margin), held, k=k)
                widths.append(iv.width[est.settle:])
            width = np.concatenate(widths).mean(axis=0)
            nu = np.where(model.noise > 0, model.noise, 1.0)
            rows.append(TuneRow(scale, margin, width, float(np.mean(width / nu))))
        except ModelerrError as exc:
            rows.append(TuneRow(scale, math.nan, np.full(model.m, math.nan), math.inf,
                                str(exc).split(' (')[0][:70]))
    ok = [r for r in rows if not r.error]
    if not ok:
        raise DataError('--tune-observer: no process-noise scale of the grid works ('
                        f'{rows[0].error}); check the observer settings')
    best = min(ok, key=lambda r: r.score)
    return best.scale, best.margin, rows
