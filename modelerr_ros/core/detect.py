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
Detectability: the smallest entry change the intervals detect, and a selection that uses it.

A change of uncertain entry ``q`` by a fraction ``c`` of its value ``p_q`` from sample ``k0``
on moves the record's residual, to first order, by ``c * p_q * S_q(k; k0)``: the entry's slow
sensitivity started from zero at the onset (with an observer, the one-step predictor's: the
innovations it feeds back shrink the signature, the more the higher its gain). On top of the
record's own residual ``e`` (no damaged flight is simulated), sample ``k`` of output ``o`` is
outside its half-width ``h`` for every ``c`` above

    c*(k, o) = max(0, (h - sign(g) e) / |g|),    g = p_q S_q(k; k0)

(``-g`` for a decrease), and an alarm (``k`` consecutive outside samples of one output) within
``W`` samples of the onset needs ``c`` above the smallest, over outputs and windows of ``k``
samples in ``[k0, k0 + W)``, of the largest ``c*`` in the window. That is the onset's
threshold; the entry's detectable change is the larger of the decrease and the increase
thresholds (a change of that size either way is found), and its median over onsets every
``spacing`` samples of every record. Onsets whose window holds an alarm of the healthy record
are not assessed (a false alarm is no detection). The intervals are those of the healthy
record: the change of the coefficients and of the disturbance assessment with the damage is
of second order.

:func:`select_setting` compares candidate settings (observer process-noise scales, noise
allowances in sensor sigmas) each with its margin set for the same false-alarm risk from
left-out scores (:mod:`modelerr_ros.core.risk`), by the detectable change on the left-out
records: interval width alone is the wrong criterion, because a predictor of high gain narrows
the interval and the failure's signature together.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

from .errors import DataError, ModelerrError, ModelError
from .estimate import Estimate
from .records import Record
from .risk import false_alarm_risk, FalseAlarmRisk
from .rmi import DEFAULT_K, intervals_of, is_monitored, record_sensitivities
from .sensitivity import sensitivities
from .solver import estimate, EstimateOptions

#: seconds after an onset within which the change must raise an alarm
DEFAULT_WINDOW_S = 20.0
#: seconds between the hypothetical onsets in each record
DEFAULT_SPACING_S = 10.0
#: how the per-entry figures are summarised into one (the selection's criterion)
SUMMARY = 'median over entries'


@dataclass(frozen=True)
class Detectability:
    """
    Smallest detectable change of every uncertain entry (fractions of its value).

    Attributes
    ----------
    entries : tuple of str
    change : ndarray (Q,)
        Per entry, the median over onsets of the larger of ``decrease`` and ``increase``
        (``inf``: not found within the window at the median onset).
    decrease, increase : ndarray (Q,)
        Medians over onsets of the thresholds of a decrease (``factor 1 - c``) and of an
        increase (``1 + c``).
    onsets : int
        Onsets assessed (over all records).
    skipped : int
        Onsets not assessed: the healthy record alarms within their window.
    window : int
        Samples after an onset within which the alarm must come.

    """

    entries: tuple
    change: np.ndarray
    decrease: np.ndarray
    increase: np.ndarray
    onsets: int
    skipped: int
    window: int

    @property
    def summary(self) -> float:
        """Median over entries of :attr:`change` (``inf`` when no onset was assessed)."""
        return float(np.median(self.change)) if self.onsets else math.inf

    def of(self, name: str) -> float:
        """Return the detectable change of entry ``name``."""
        return float(self.change[self.entries.index(name)])


def _sliding_max(a: np.ndarray, k: int) -> np.ndarray:
    """Largest of every ``k`` consecutive rows of ``a`` (along axis 0)."""
    out = a[:a.shape[0] - k + 1].copy()
    for i in range(1, k):
        np.maximum(out, a[i:a.shape[0] - k + 1 + i], out=out)
    return out


def onset_thresholds(est: Estimate, rec: Record, k: int = DEFAULT_K, window: int | None = None,
                     spacing: int | None = None, x0: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, int]:
    """
    Return the detection thresholds of every entry for onsets along one record.

    Parameters
    ----------
    est : Estimate
        The estimate with its margin (the intervals judged).
    rec : Record
        A healthy record (not one the estimate was made from, for an honest figure).
    k : int
        Consecutive samples outside for an alarm.
    window, spacing : int, optional
        Samples after an onset (default :data:`DEFAULT_WINDOW_S`) and between onsets
        (default :data:`DEFAULT_SPACING_S`).
    x0 : ndarray, optional
        The record's initial state (default the model's).

    Returns
    -------
    onsets : ndarray (P,)
        Onset sample indices assessed.
    thresholds : ndarray (P, 2, Q)
        Per onset, the smallest decrease (``[:, 0]``) and increase (``[:, 1]``) found.
    skipped : int
        Onsets whose window holds an alarm of the healthy record.

    """
    model = est.model
    dt = model.dt
    W = max(k, int(round(DEFAULT_WINDOW_S / dt))) if window is None else int(window)
    P = max(1, int(round(DEFAULT_SPACING_S / dt))) if spacing is None else int(spacing)
    if W < k:
        raise DataError(f'detection window of {W} samples is shorter than k = {k}')
    sens = record_sensitivities(est, rec, x0)
    iv = intervals_of(est, rec, sens, k=k)
    half = 0.5 * (iv.upper - iv.lower)
    e = np.subtract(rec.y, sens.yn)
    testable = (is_monitored(rec.y, iv.lower, iv.upper) if iv.monitored is None
                else iv.monitored.copy())
    testable[:est.settle] = False
    dm = est.disturbance
    if dm is not None:
        _, _, unknown = dm.assess(e, est.settle)     # (N,): per sample, over the outputs
        testable &= ~unknown.reshape((-1,) + (1,) * (testable.ndim - 1))
    p = model.nominal_values
    start = est.settle
    onsets, rows, skipped = [], [], 0
    for k0 in range(start, rec.N - W + 1, P):
        sl = slice(k0, k0 + W)
        if iv.alarm[sl].any():
            skipped += 1
            continue
        s = sensitivities(model, rec.u[sl], sens.x[k0], est.window,
                          y=None if est.gain is None else rec.y[sl], gain=est.gain,
                          rapid=False).S
        g = s * p[None, None, :]                      # (W, m, Q) per unit relative change
        ag = np.abs(g)
        ee = e[sl][:, :, None]
        hh = half[sl][:, :, None]
        ok = testable[sl][:, :, None] & (ag > 0)
        both = []
        for sign in (-1.0, 1.0):                      # decrease, increase
            with np.errstate(divide='ignore', invalid='ignore'):
                cs = np.maximum(0.0, (hh - sign * np.sign(g) * ee) / ag)
            cs = np.where(ok, cs, np.inf)
            both.append(_sliding_max(cs, k).min(axis=(0, 1)))
        onsets.append(k0)
        rows.append(both)
    Q = model.Q
    th = np.array(rows, dtype=float).reshape(-1, 2, Q)
    return np.array(onsets, dtype=int), th, skipped


def detectability(pairs: Sequence[tuple[Estimate, Record]], k: int = DEFAULT_K,
                  window: int | None = None, spacing: int | None = None) -> Detectability:
    """
    Smallest detectable change per entry over records, each judged by its own estimate.

    ``pairs``: (estimate, record), e.g. every left-out record with the estimate made without
    it (cross-validation), each estimate with the margin to judge. The medians run over every
    onset of every record (module doc).
    """
    if not pairs:
        raise DataError('detectability needs at least one record')
    est0 = pairs[0][0]
    Q = est0.model.Q
    ths, skipped, W = [], 0, 0
    for est, rec in pairs:
        _, th, sk = onset_thresholds(est, rec, k, window, spacing)
        ths.append(th)
        skipped += sk
        W = max(k, int(round(DEFAULT_WINDOW_S / est.model.dt))) if window is None else window
    th = np.concatenate(ths) if ths else np.zeros((0, 2, Q))
    if th.shape[0] == 0:
        nan = np.full(Q, np.inf)
        return Detectability(est0.model.entry_names, nan, nan, nan, 0, skipped, int(W))
    dec = np.median(th[:, 0], axis=0)
    inc = np.median(th[:, 1], axis=0)
    change = np.median(th.max(axis=1), axis=0)
    return Detectability(est0.model.entry_names, change, dec, inc, int(th.shape[0]), skipped,
                         int(W))


@dataclass(frozen=True)
class SettingRow:
    """
    One candidate of :func:`select_setting`.

    Attributes
    ----------
    scale : float or None
        Observer process-noise scale (None: the model's own).
    sigmas : float or None
        Noise allowance in sensor sigmas (None: the model's own allowance).
    risk : FalseAlarmRisk or None
        The margin for the requested risk and what it carries (None when the setting failed).
    detect : Detectability or None
        On the left-out records, each under the estimate made without it, with that margin.
    error : str
        Why the setting failed (empty when it did not).

    """

    scale: float | None
    sigmas: float | None
    risk: FalseAlarmRisk | None
    detect: Detectability | None
    scores: tuple = ()
    error: str = ''

    @property
    def margin(self) -> float:
        """Return the margin at the requested risk (``nan`` when the setting failed)."""
        return math.nan if self.risk is None else self.risk.margin

    @property
    def summary(self) -> float:
        """Return the selection's criterion (``inf`` when the setting failed)."""
        return math.inf if self.detect is None else self.detect.summary


@dataclass(frozen=True)
class Selection:
    """
    Result of :func:`select_setting`.

    Attributes
    ----------
    rows : tuple of SettingRow
        Every candidate, process-noise scales outer, allowances inner, each ascending.
    chosen : int
        Index of the chosen row.
    edges : tuple of str
        Where the choice lies at an edge of a grid of more than one value, e.g.
        ``'the top of the grid of process-noise scales'``.

    """

    rows: tuple
    chosen: int
    edges: tuple

    @property
    def best(self) -> SettingRow:
        """Return the chosen row."""
        return self.rows[self.chosen]


def sensor_sigmas(model) -> np.ndarray:
    """Return the sensor sigmas of the model's observer (for an allowance in sigmas)."""
    obs = model.observer
    if obs is None or obs.sensor_noise is None:
        raise ModelError('--tune-allowance needs the sensor noise sigma of every output: give '
                         "'observer: {kind: kalman, sensor_noise: {OUTPUT: SIGMA, ...}}' in the "
                         'model file')
    s = np.asarray(obs.sensor_noise, dtype=float)
    if not np.all(np.isfinite(s) & (s > 0)):
        bad = [o for o, v in zip(model.outputs, s) if not (math.isfinite(v) and v > 0)]
        raise ModelError(f'observer.sensor_noise of {bad} must be > 0 to tune the noise '
                         'allowance')
    return s


def candidate_model(model, scale: float | None, sigmas: float | None):
    """Return the model with process-noise ``scale`` and an allowance of ``sigmas`` sigmas."""
    if scale is not None:
        model = model.with_observer(model.observer.with_process_noise(scale))
    if sigmas is not None:
        s = sensor_sigmas(model)
        model = model.with_noise({o: float(sigmas * v) for o, v in zip(model.outputs, s)})
    return model


def _check_grid(values, what: str) -> tuple | None:
    if values is None:
        return None
    vals = tuple(float(v) for v in values)
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise DataError(f'{what}: give positive finite values (got {list(values)[:5]})')
    return tuple(sorted(set(vals)))


def select_setting(model, records: Sequence[Record], options: EstimateOptions | None = None,
                   k: int = DEFAULT_K, folds: int | None = None, alpha: float = 0.05,
                   scales: Sequence[float] | None = None,
                   sigmas: Sequence[float] | None = None, window: int | None = None,
                   spacing: int | None = None) -> Selection:
    """
    Choose the setting with the smallest detectable change at the stated false-alarm risk.

    For every candidate (each process-noise scale of ``scales`` times each allowance of
    ``sigmas``; a grid left None keeps the model's value) the records are cross-validated
    (record ``i`` in fold ``i % folds``, default leave-one-record-out), the margin set for
    risk ``alpha`` from the left-out scores (:func:`modelerr_ros.core.risk.false_alarm_risk`)
    and the detectable change measured on the left-out records, each under the estimate made
    without it with that margin (:func:`detectability`). The chosen candidate has the smallest
    :attr:`Detectability.summary` (ties: the smaller margin, then the first).

    Raises
    ------
    ModelError
        Scales without a Kalman observer, or allowances without sensor sigmas.
    DataError
        Fewer than 2 records, a bad grid, or no candidate works.

    """
    from .validate import check_folds

    scales = _check_grid(scales, 'process-noise scales')
    sigmas = _check_grid(sigmas, 'noise allowance (sigmas)')
    if scales is not None and (model.observer is None or model.observer.kind != 'kalman'):
        raise ModelError('--tune-observer needs an observer of kind kalman in the model file '
                         "(add 'observer: {kind: kalman}')")
    if sigmas is not None:
        sensor_sigmas(model)
    if len(records) < 2:
        raise DataError('tuning needs at least 2 training records (the settings are compared '
                        'on records left out of the estimate)')
    folds = check_folds(len(records), folds)
    rows = [_candidate_row(model, records, options, k, folds, alpha, scale, sig, window,
                           spacing)
            for scale in (scales or (None,)) for sig in (sigmas or (None,))]
    ok = [i for i, r in enumerate(rows) if not r.error]
    if not ok:
        raise DataError(f'tuning: no candidate setting works ({rows[0].error}); check the '
                        'observer settings and the noise allowance')
    if not any(math.isfinite(rows[i].summary) for i in ok):
        raise DataError('tuning: no candidate setting finds a change of the entries within '
                        'the detection window on the left-out records; give longer records or '
                        'more excitation')
    chosen = min(ok, key=lambda i: (rows[i].summary, rows[i].margin, i))
    return Selection(tuple(rows), chosen, _edges(rows[chosen], scales, sigmas))


def _candidate_row(model, records: Sequence[Record], options: EstimateOptions | None, k: int,
                   folds: int, alpha: float, scale: float | None, sig: float | None,
                   window: int | None, spacing: int | None) -> 'SettingRow':
    """Cross-validate one candidate setting: its margin at ``alpha`` and what it detects."""
    from .validate import score_needed

    hours = [r.N * model.dt / 3600.0 for r in records]
    try:
        m = candidate_model(model, scale, sig)
        ests: list = [None] * len(records)
        scores = [0.0] * len(records)
        for f in range(folds):
            est = estimate(m, [r for i, r in enumerate(records) if i % folds != f], options)
            for i, r in enumerate(records):
                if i % folds == f:
                    ests[i] = est
                    scores[i] = score_needed(est, r, k)
        risk = false_alarm_risk(scores, alpha, hours)
        det = detectability([(e.with_margin(risk.margin), r) for e, r in zip(ests, records)],
                            k, window, spacing)
        return SettingRow(scale, sig, risk, det, tuple(scores))
    except ModelerrError as exc:
        return SettingRow(scale, sig, None, None, (), str(exc).split(' (')[0][:70])


def _edges(best: 'SettingRow', scales: tuple | None, sigmas: tuple | None) -> tuple[str, ...]:
    """Say when the chosen setting lies at an edge of its grid."""
    edges = []
    for grid, val, what in ((scales, best.scale, 'process-noise scales'),
                            (sigmas, best.sigmas, 'noise allowances')):
        if grid is None or len(grid) < 2:
            continue
        if val == grid[-1]:
            edges.append(f'the top of the grid of {what}')
        elif val == grid[0]:
            edges.append(f'the bottom of the grid of {what}')
    return tuple(edges)
