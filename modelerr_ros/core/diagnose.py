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
Failure isolation and identification: which uncertain entry changed at an onset, and by how much.

After the onset the data are fitted by a bank of hypotheses, each a constant change of some
entries from the onset on, with the state at the onset from the healthy (corrected) model run
up to it and the estimate's predictor gain held fixed:

- *no change*: the healthy model;
- *entry q alone*, and *every pair of entries*: the change that minimises the residual sum, by
  Gauss-Newton steps of the least-squares correction
  (:func:`modelerr_ros.core.correction.correction_step` on the output sensitivities of
  :func:`modelerr_ros.core.sensitivity.sensitivities`, restricted to the free columns; a step
  that raises the sum is halved);
- *all entries jointly*.

Residuals are whitened per output by the healthy innovation scale (1.4826 x the median absolute
deviation of the residual before the onset). The 95 % interval of a fitted value is
``value +- t(0.975) sd`` with ``sd`` from the Newey-West covariance of the least-squares change
(the Jacobian and the residuals; the residuals of a flight are correlated in time, which
``s^2 (J^T J)^-1`` ignores). The ratio of the two variances is the time-correlation factor; the
residual rows divided by it (from the joint fit) are the *effective samples* of the tests.

The choice (:func:`diagnose`):

1. *A change at all*: the best single or pair hypothesis has a smaller BIC than no change (with
   the effective samples) and removes at least :data:`DOMINANT` of the healthy model's residual
   sum. Otherwise: "no entry outside its tolerance". (The healthy model is not exact: on healthy
   flights every hypothesis removes some of the residual, significantly so with many samples;
   a failure worth naming dominates the residual.)
2. *The smallest hypothesis that explains it*: the single entries first, then the pairs; the
   best (smallest residual sum) of those that remove at least :data:`EXPLAINED` of what the
   joint fit removes. None does: "not isolable" (more than two entries changed) when an entry of
   the best single or pair hypothesis lies outside its tolerance (as in 4), else "no entry
   outside its tolerance".
3. *Told apart*: another hypothesis of the same size that also qualifies and whose BIC is
   within :data:`BIC_CLOSE`: "not isolable", naming the entries and the cosine of their
   whitened sensitivity columns.
4. *Outside its tolerance*: the isolated entries are those of the chosen hypothesis whose whole
   95 % interval lies outside ``healthy +- margin x tolerance``; none: "no entry outside its
   tolerance".

The onset, when not given, is the change point found by :func:`change_point` within
:data:`LOOKBACK_S` before the first alarm.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
from typing import Any, Mapping, Sequence

import numpy as np

from .correction import correction_step
from .errors import DataError
from .estimate import Estimate
from .records import Record
from .rmi import DEFAULT_K, IntervalMonitor, intervals
from .sensitivity import sensitivities

#: post-onset data the fits need (seconds of flight)
MIN_WINDOW_S = 10.0
#: how far before the first alarm the onset is searched (seconds)
LOOKBACK_S = 120.0
#: confidence of the interval of a fitted value
CONFIDENCE = 0.95
#: level of the F tests (against no change, against the joint fit, forward selection)
TEST_LEVEL = 0.01
#: entries whose whitened sensitivity columns have a |cosine| above this cannot be told apart
COLLINEAR = 0.95
#: candidate onsets whose residual sums are within this (relative) of the smallest tie
CHANGE_POINT_RTOL = 1e-9
#: Gauss-Newton steps per hypothesis, and the relative step that ends them
ITERATIONS = 8
STEP_TOL = 1e-5

VERDICT_NONE = 'no entry outside its tolerance'
VERDICT_NOT_ISOLABLE = 'not isolable with these maneuvers'


@dataclass(frozen=True)
class EntryDiagnosis:
    """
    One uncertain entry under its single-entry hypothesis.

    Attributes
    ----------
    name : str
    healthy : float
        The corrected nominal (the estimate's value).
    value : float
        Fitted after the onset (the entry alone free).
    ci : tuple of float
        95 % interval of ``value``.
    change_rel : float
        ``(value - healthy) / |nominal|``.
    outside_tolerance : bool
        The whole interval lies outside ``healthy +- margin * tolerance``.
    tolerance : float
        ``margin * tolerance``: the healthy half-range.
    fit : float
        Share of the no-change residual sum the hypothesis removes (0 .. 1).
    joint_value : float
        Fitted with every entry free.
    joint_ci : tuple of float
        Its 95 % interval.

    """

    name: str
    healthy: float
    value: float
    ci: tuple[float, float]
    change_rel: float
    outside_tolerance: bool
    tolerance: float = 0.0
    fit: float = 0.0
    joint_value: float = math.nan
    joint_ci: tuple[float, float] = (math.nan, math.nan)


@dataclass(frozen=True)
class FaultDiagnosis:
    """
    A sensor or actuator fault hypothesis fitted after the onset (no model entry changed).

    Attributes
    ----------
    kind : str
        ``'sensor'`` or ``'actuator'``.
    target : str
        The output (sensor) or input (actuator).
    mode : str
        ``'bias'`` (a step added to the output), ``'drift'`` (a ramp added to it: ``value``
        per second), ``'stuck'`` (the input held at ``value`` from the onset) or ``'loss'``
        (the fraction ``value`` of the input's effectiveness lost: its column of B and D).
    value : float
    ci : tuple of float
        95 % interval of ``value``.
    fit : float
        Share of the no-change residual sum the hypothesis removes (0 .. 1).

    """

    kind: str
    target: str
    mode: str
    value: float
    ci: tuple[float, float]
    fit: float = 0.0
    rss: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {'kind': self.kind, 'target': self.target, 'mode': self.mode,
                'value': float(self.value), 'ci': [float(self.ci[0]), float(self.ci[1])]}


@dataclass(frozen=True)
class Diagnosis:
    """
    The diagnosis of one record after an onset.

    Attributes
    ----------
    onset_s : float
        Onset time (given, or estimated).
    alarm_s : float or None
        First alarm of the record (None: none).
    isolated : tuple of str
        The entries isolated (empty: none).
    entries : tuple of EntryDiagnosis
        Every uncertain entry, in the model's order.
    verdict : str
    onset_estimated : bool
        Whether the onset was found by the change-point search.
    end_s : float
        Last sample of the fit window.
    samples : int
        Samples in the fit window.
    rss : dict
        Whitened residual sums: ``'none'``, ``'joint'``, and per entry name.
    effective_samples : float
        Samples the tests count (the residual rows divided by the time-correlation factor).
    collinear : tuple of (str, str, float)
        Entry pairs whose whitened sensitivity columns are nearly collinear, with the cosine.
    kind : str or None
        What is isolated: ``'entry'`` (model entries changed), ``'sensor'`` or ``'actuator'``
        (``isolated`` then names the output or the input, ``fault`` says how); None: nothing.
    fault : FaultDiagnosis or None
        The sensor or actuator fault isolated.
    faults : tuple of FaultDiagnosis
        Every sensor and actuator hypothesis of the bank, fitted.

    """

    onset_s: float
    alarm_s: float | None
    isolated: tuple[str, ...]
    entries: tuple[EntryDiagnosis, ...]
    verdict: str
    onset_estimated: bool = False
    end_s: float = math.nan
    samples: int = 0
    rss: dict | None = None
    effective_samples: float = math.nan
    collinear: tuple = ()
    kind: str | None = None
    fault: FaultDiagnosis | None = None
    faults: tuple = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary: onset, alarm, isolated entries, one row per entry, verdict."""
        return {
            'onset_s': float(self.onset_s),
            'alarm_s': None if self.alarm_s is None else float(self.alarm_s),
            'isolated': list(self.isolated),
            'kind': self.kind,
            'fault': None if self.fault is None else self.fault.to_dict(),
            'entries': [{'name': e.name, 'healthy': float(e.healthy), 'value': float(e.value),
                         'ci': [float(e.ci[0]), float(e.ci[1])],
                         'change_rel': float(e.change_rel),
                         'outside_tolerance': bool(e.outside_tolerance)}
                        for e in self.entries],
            'verdict': self.verdict,
        }

    def entry(self, name: str) -> EntryDiagnosis:
        """Return the row of entry ``name``."""
        for e in self.entries:
            if e.name == name:
                return e
        raise KeyError(name)


@dataclass(frozen=True)
class _Fit:
    """One hypothesis fitted: change per free entry, whitened residual sum, Jacobian."""

    free: np.ndarray
    change: np.ndarray          # (Q,), zero outside ``free``
    rss: float
    J: np.ndarray               # (rows, k) whitened sensitivities at the fit
    r: np.ndarray               # (rows,) whitened residual at the fit
    samples: int                # rows per output-sample block: samples in the window


class _Window:
    """The post-onset data and how to simulate a changed model on it."""

    def __init__(self, est: Estimate, rec: Record, p0: int, p1: int, x0: np.ndarray,
                 scale: np.ndarray, before: np.ndarray | None = None) -> None:
        self.est = est
        self.u = np.ascontiguousarray(rec.u[p0:p1])
        self.y = np.ascontiguousarray(rec.y[p0:p1])
        self.x0 = x0
        self.ow = 1.0 / scale
        self.fin = np.isfinite(self.y)
        # the healthy model's whitened residual before the onset: its mean square per row
        # and rows (what the residual after it would be without a change)
        self.ref_ms, self.ref_rows = math.nan, 0
        if before is not None:
            z = before[np.isfinite(before)]
            if z.size:
                self.ref_ms, self.ref_rows = float(np.mean(z ** 2)), int(z.size)

    def run(self, change: np.ndarray):
        """Sensitivities of the predictor (or open loop) with ``change`` from the onset."""
        est = self.est
        model = est.model if not np.any(change) else est.model.with_correction(change)
        kw: dict[str, Any] = {} if est.gain is None else {'y': self.y, 'gain': est.gain}
        with np.errstate(all='ignore'):
            sens = sensitivities(model, self.u, self.x0, est.window, rapid=False, **kw)
        e = np.where(self.fin, self.y - sens.yn, 0.0)
        S = np.where(self.fin[:, :, None], sens.S, 0.0)
        return S, e

    def residual(self, du: np.ndarray | None = None, dy: np.ndarray | None = None
                 ) -> np.ndarray:
        """Residual of the healthy model with ``du`` added to the inputs, ``dy`` to the data."""
        est = self.est
        u = self.u if du is None else self.u + du
        y = self.y if dy is None else self.y + dy
        kw: dict[str, Any] = {} if est.gain is None else {'y': y, 'gain': est.gain}
        with np.errstate(all='ignore'):
            sens = sensitivities(est.model, u, self.x0, est.window, rapid=False, **kw)
        return np.where(self.fin, y - sens.yn, 0.0)

    def whiten(self, S: np.ndarray, e: np.ndarray, free: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """Whitened Jacobian rows (N m, k) and residual (N m,)."""
        J = (S[:, :, free] * self.ow[None, :, None]).reshape(S.shape[0] * S.shape[1], free.size)
        r = (e * self.ow[None, :]).reshape(-1)
        return J, r

    def fit(self, entries: Sequence[int]) -> _Fit:
        """Gauss-Newton on ``entries`` (damped: a step that raises the sum is halved)."""
        est = self.est
        model = est.model
        free = np.asarray(entries, dtype=int)
        W = model.weights
        g = model.correction.g
        c = np.zeros(model.Q)
        S, e = self.run(c)
        rss = _rss(e, self.ow)
        for _ in range(ITERATIONS if free.size else 0):
            d = correction_step([S[:, :, free]], [e], W[free], g, c[free], self.ow)
            step, accepted = 1.0, False
            while True:
                trial = c.copy()
                trial[free] += step * d
                S2, e2 = self.run(trial)
                rss2 = _rss(e2, self.ow)
                if math.isfinite(rss2) and rss2 <= rss * (1 + 1e-12):
                    accepted = True
                    break
                step *= 0.5
                if step < 1e-3:
                    break
            if not accepted:
                break
            c, S, e, rss = trial, S2, e2, rss2
            if np.max(np.abs(W[free] * step * d)) <= STEP_TOL:
                break
        J, r = self.whiten(S, e, free)
        return _Fit(free=free, change=c, rss=rss, J=J, r=r, samples=self.u.shape[0])


def _rss(e: np.ndarray, ow: np.ndarray) -> float:
    with np.errstate(all='ignore'):
        v = float(np.sum((e * ow[None, :]) ** 2))
    return v if math.isfinite(v) else math.inf


def _robust_scale(e: np.ndarray) -> np.ndarray:
    """Per output: 1.4826 x the median |e - median| of the finite values (NaN: none)."""
    out = np.full(e.shape[1], np.nan)
    for o in range(e.shape[1]):
        v = e[np.isfinite(e[:, o]), o]
        if v.size:
            out[o] = 1.4826 * np.median(np.abs(v - np.median(v)))
    return out


def _hac_cov(J: np.ndarray, r: np.ndarray, m: int, lag: int) -> tuple[np.ndarray, float]:
    """
    Newey-West covariance of the least-squares change and the time-correlation factor.

    ``J`` (N m, k), ``r`` (N m,) in sample-major rows. Returns the covariance (k, k) and the
    factor by which it exceeds ``s^2 (J^T J)^-1`` (averaged over the diagonal, at least 1).
    """
    k = J.shape[1]
    N = J.shape[0] // m
    H = J.T @ J
    Hi = np.linalg.pinv(H)
    g = (J * r[:, None]).reshape(N, m, k).sum(axis=1)       # score per sample
    meat = g.T @ g
    for ell in range(1, min(lag, N - 1) + 1):
        w = 1.0 - ell / (lag + 1.0)
        G = g[ell:].T @ g[:-ell]
        meat += w * (G + G.T)
    cov = Hi @ meat @ Hi
    dof = max(J.shape[0] - k, 1)
    naive = float(r @ r) / dof * Hi
    d0, d1 = np.diag(naive), np.diag(cov)
    ok = d0 > 0
    factor = float(np.mean(d1[ok] / d0[ok])) if ok.any() else 1.0
    return cov, max(1.0, factor)


def _bic(rss: float, rows: int, k: int, factor: float) -> float:
    """BIC with the effective number of samples ``rows / factor``."""
    n = rows / factor
    return n * math.log(max(rss, 1e-300) / rows) + k * math.log(n)


def _cosines(J: np.ndarray) -> np.ndarray:
    """|cosine| between the whitened sensitivity columns (Q, Q)."""
    norm = np.linalg.norm(J, axis=0)
    norm[norm == 0] = 1.0
    Jn = J / norm
    return np.abs(Jn.T @ Jn)


def _interval(value: float, sd: float, dof: float) -> tuple[float, float]:
    from scipy.stats import t as student

    h = float(student.ppf(0.5 + CONFIDENCE / 2, max(dof, 1.0))) * sd
    return value - h, value + h


def healthy_run(est: Estimate, rec: Record, x0: np.ndarray | None = None):
    """Run the healthy (corrected) model over the whole record: state and residual."""
    kw: dict[str, Any] = {} if est.gain is None else {'y': rec.y, 'gain': est.gain}
    sens = sensitivities(est.model, rec.u, x0, est.window, rapid=False, **kw)
    return sens.x, rec.y - sens.yn


def change_point(est: Estimate, rec: Record, alarm: int, end: int, x: np.ndarray,
                 e: np.ndarray, scale: np.ndarray, lookback: float = LOOKBACK_S,
                 family: str = 'any') -> int:
    """
    Sample of the onset: the change point of "healthy, then one entry changed" before ``alarm``.

    For every candidate onset ``p`` from ``alarm - lookback`` (not before the observer's
    settling) to ``alarm``: the residual sum over ``[start, end)`` of the healthy model before
    ``p`` plus, after ``p``, the best single entry's linear least-squares change (the
    sensitivities from ``p`` on, from the healthy state at ``p``) or the best sensor bias or
    drift (one output; the predictor is time-invariant, so its response to a step or ramp
    from ``p`` is that from ``start`` shifted). The smallest wins; of candidates that tie
    (within :data:`CHANGE_POINT_RTOL`), the latest. ``family`` ``'entry'`` or ``'sensor'``:
    only those hypotheses.
    """
    dt = est.model.dt
    start = max(est.settle, alarm - int(round(lookback / dt)))
    ow = 1.0 / scale
    z = np.where(np.isfinite(e), e * ow[None, :], 0.0)
    head = np.concatenate([[0.0], np.cumsum((z ** 2).sum(axis=1))])
    totals = []
    kw: dict[str, Any] = {}
    # the whitened residual responses to a unit step and a unit ramp on each output from start
    win = _Window(est, rec, start, end, x[start], scale)
    base = win.residual()
    tt = np.arange(end - start) * dt
    cols = []
    for o in range(est.model.m):
        for col in (np.ones(end - start), tt):
            dy = np.zeros((end - start, est.model.m))
            dy[:, o] = col
            cols.append((win.residual(dy=dy) - base) * ow[None, :])
    for p in range(start, alarm + 1):
        if est.gain is not None:
            kw = {'y': rec.y[p:end], 'gain': est.gain}
        with np.errstate(all='ignore'):
            sens = sensitivities(est.model, rec.u[p:end], x[p], est.window, rapid=False, **kw)
        fin = np.isfinite(rec.y[p:end])
        S = np.where(fin[:, :, None], sens.S, 0.0) * ow[None, :, None]
        r = z[p:end]
        num = np.einsum('pok,po->k', S, r)
        den = np.einsum('pok,pok->k', S, S)
        ok = den > 0
        red = np.zeros_like(num)
        red[ok] = num[ok] ** 2 / den[ok]
        if family == 'sensor':
            red[:] = 0.0
        for R in (cols if family != 'entry' else []):
            Rp = np.where(fin, R[:end - p], 0.0)
            dd = float((Rp * Rp).sum())
            if dd > 0:
                red = np.append(red, float((Rp * r).sum()) ** 2 / dd)
        totals.append(head[p] - head[start] + float((r ** 2).sum()) - float(red.max()))
    # onsets within a quiet stretch (no input: no entry has any effect yet) tie; the latest of
    # them is taken, so that rounding in the last digits does not choose among them
    t = np.array(totals)
    best = float(np.nanmin(t)) if np.isfinite(t).any() else math.inf
    if not math.isfinite(best):
        return alarm
    near = np.flatnonzero(t <= best + CHANGE_POINT_RTOL * abs(best))
    return start + int(near[-1])


def diagnose(est: Estimate, rec: Record, onset: float | None = None,
             span: float | None = None, k: int = DEFAULT_K,
             x0: np.ndarray | None = None, lookback: float = LOOKBACK_S,
             alarm: float | None | str = 'find') -> Diagnosis:
    """
    Which entry changed after the onset, by how much, and whether it left its tolerance.

    Parameters
    ----------
    est : Estimate
        The healthy estimate (corrected nominal, tolerances, margin, observer).
    rec : Record
        The flight.
    onset : float, optional
        Onset time in the record's time (default: found by :func:`change_point` before the
        first alarm).
    span : float, optional
        Seconds after the onset that are fitted (default: to the end of the record).
    k : int
        Alarm persistence for the first alarm.
    x0 : ndarray, optional
        The record's initial state (default the model's).
    lookback : float
        Seconds before the first alarm in which the onset is searched.
    alarm : float or None, optional
        The record's first alarm when already known (None: none); default: from
        :func:`modelerr_ros.core.rmi.intervals` with ``k`` and ``x0``.

    Raises
    ------
    DataError
        An onset outside the record, no alarm and no onset, too little data after the onset.

    """
    model = est.model
    if rec.u.shape[1] != model.r or rec.y.shape[1] != model.m:
        raise DataError(f'record {rec.name!r} does not fit the model {model.name!r}')
    dt = model.dt
    alarm_s = _first_alarm(est, rec, alarm, k, x0)
    if onset is not None:
        _check_onset(est, rec, onset)
    elif alarm_s is None:
        raise DataError(f'record {rec.name!r} raises no alarm with this estimate: give the '
                        'onset (--onset SECONDS) to diagnose it anyway')
    x, e = healthy_run(est, rec, x0)
    # the healthy innovation scale: before the onset (or the alarm), after the settling
    ref = onset if onset is not None else alarm_s
    assert ref is not None          # (no onset and no alarm was refused above)
    scale = _healthy_scale(est, rec, e, ref)
    estimated = onset is None
    ps = -1
    if estimated:
        assert alarm_s is not None      # (no onset and no alarm was refused above)
        a = int(np.flatnonzero(rec.time >= alarm_s - 1e-9)[0])
        end = _window_end(rec, a, span, dt)
        p0 = change_point(est, rec, a, end, x, e, scale, lookback)
        onset = float(rec.time[p0])
        # a sensor fault has its own onset: the change point of the sensor hypotheses alone;
        # the diagnosis there is taken when it names a sensor fault and the one at the common
        # change point names nothing
        ps = change_point(est, rec, a, end, x, e, scale, lookback, family='sensor')
    else:
        assert onset is not None
        p0 = int(np.searchsorted(rec.time, onset - 1e-9))
    p1 = _window_end(rec, p0, span, dt)
    _check_window(rec, p0, p1, onset, dt)
    z = e / scale[None, :]
    win = _Window(est, rec, p0, p1, x[p0], scale, z[est.settle:p0])
    d = _select(est, win, onset, alarm_s, estimated, float(rec.time[p1 - 1]))
    if estimated and not d.isolated and ps != p0:
        other = _at_sensor_onset(est, rec, ps, span, x, z, scale, alarm_s)
        if other is not None and other.kind == 'sensor':
            return other
    return d


def _first_alarm(est: Estimate, rec: Record, alarm: float | None | str, k: int,
                 x0: np.ndarray | None) -> float | None:
    """Return the record's first alarm: ``alarm`` itself, or (``'find'``) the monitor's."""
    if not isinstance(alarm, str):
        return alarm
    if alarm != 'find':
        raise DataError(f"alarm {alarm!r}: give the first alarm in seconds, None or 'find'")
    return intervals(est, rec, k=k, x0=x0).first_alarm


def _check_onset(est: Estimate, rec: Record, onset: float) -> None:
    """Refuse an onset that is not finite, outside the record or within the settling."""
    t0, t_end = float(rec.time[0]), float(rec.time[-1])
    settle_s = t0 + est.settle * est.model.dt
    if not math.isfinite(onset):
        raise DataError(f'onset {onset!r}: give a finite time in seconds')
    if onset < t0:
        raise DataError(f'onset {onset:g} s is before the start of record {rec.name!r} '
                        f'({t0:g} s): give an onset in the time of the record')
    if onset > t_end:
        raise DataError(f'onset {onset:g} s is after the end of record {rec.name!r} '
                        f'({t_end:g} s): give an onset in the time of the record')
    if onset < settle_s:
        raise DataError(f'onset {onset:g} s is within the settling of the observer (up to '
                        f'{settle_s:g} s) of record {rec.name!r}: the healthy state at the '
                        'onset is not known yet; give a later onset')


def _healthy_scale(est: Estimate, rec: Record, e: np.ndarray, ref: float) -> np.ndarray:
    """
    Return the healthy innovation scale per output: of the residual from the settling to ``ref``.

    Where it is not positive (or there is no residual): a third of the output's noise, or 1.
    """
    before = int(np.searchsorted(rec.time, ref - 1e-9))
    scale = _robust_scale(e[est.settle:before])
    fallback = np.where(est.noise > 0, est.noise / 3.0, 1.0)
    return np.where(np.isfinite(scale) & (scale > 0), scale, fallback)


def _window_end(rec: Record, p0: int, span: float | None, dt: float) -> int:
    """Return the end (exclusive) of the fit window from ``p0``: ``span`` seconds, or the end."""
    return rec.N if span is None else min(rec.N, p0 + int(round(span / dt)) + 1)


def _check_window(rec: Record, p0: int, p1: int, onset: float, dt: float) -> None:
    """Refuse a fit window shorter than :data:`MIN_WINDOW_S`, saying how to make it longer."""
    have = (p1 - p0) * dt
    if have < MIN_WINDOW_S - 1e-9:
        more = MIN_WINDOW_S - have
        how = (f'give --span {MIN_WINDOW_S:g} or more' if p1 < rec.N else
               f'give {more:.3g} s more flight after the onset')
        raise DataError(f'record {rec.name!r} has {have:.3g} s after the onset {onset:g} s to '
                        f'fit, the diagnosis needs {MIN_WINDOW_S:g} s: {how}')


def _at_sensor_onset(est: Estimate, rec: Record, ps: int, span: float | None, x: np.ndarray,
                     z: np.ndarray, scale: np.ndarray, alarm_s: float | None
                     ) -> Diagnosis | None:
    """
    Return the diagnosis from the sensor hypotheses' own onset ``ps`` (an estimated onset).

    ``z`` is the healthy residual whitened by ``scale``. None: too little data after ``ps``.
    """
    dt = est.model.dt
    q1 = _window_end(rec, ps, span, dt)
    if (q1 - ps) * dt < MIN_WINDOW_S - 1e-9:
        return None
    win = _Window(est, rec, ps, q1, x[ps], scale, z[est.settle:ps])
    return _select(est, win, float(rec.time[ps]), alarm_s, True, float(rec.time[q1 - 1]))


#: a hypothesis of the same size whose BIC is within this of the best explains the data about
#: as well (Kass and Raftery: a difference below 6 is not strong evidence)
BIC_CLOSE = 6.0
#: a change must remove at least this share of the healthy model's residual sum after the onset
#: in excess of what the healthy model leaves before it (disturbance and noise)
DOMINANT = 0.5


def _dominates(removed: float, rss: float, rows: int, factor: float, win: _Window,
               alarmed: bool) -> bool:
    """
    Tell whether a change explains the residual after the onset (the part a change can).

    Before the onset the healthy model leaves a residual too: sensor noise, gusts, the
    modelling error its tolerances cover; no entry change removes that part. With an alarm
    (``alarmed``: the data left what the tolerances explain) and the record's pre-onset
    residual (mean square ``win.ref_ms`` per row over ``win.ref_rows`` rows), the post-onset
    residual must be significantly larger (F test at :data:`TEST_LEVEL`, both sides' rows
    divided by the time-correlation ``factor``), and the change must remove at least
    :data:`DOMINANT` of the excess. Without an alarm (an onset given on a record the monitor
    passed) or without pre-onset samples: of the whole residual, so that the healthy
    variation of a record the tolerances explain is not named.
    """
    from scipy.stats import f as f_dist

    if not (alarmed and math.isfinite(win.ref_ms) and win.ref_ms > 0 and win.ref_rows > 0):
        return removed >= DOMINANT * rss
    n1, n0 = max(rows / factor, 1.0), max(win.ref_rows / factor, 1.0)
    ratio = (rss / rows) / win.ref_ms
    if ratio <= f_dist.ppf(1.0 - TEST_LEVEL, n1, n0):
        return False
    return removed >= DOMINANT * (rss - win.ref_ms * rows)


#: the isolated hypothesis must remove this share of the residual sum the joint fit removes
EXPLAINED = 0.9


def _lag(samples: int) -> int:
    """Newey-West bandwidth (Newey and West 1994): ``4 (N / 100)^(2/9)`` samples."""
    return max(1, int(4.0 * (samples / 100.0) ** (2.0 / 9.0)))


def _fault_bank(est: Estimate, win: _Window, lag: int) -> list[FaultDiagnosis]:
    """
    Fit the sensor and actuator hypotheses: each one parameter, linear in the residual.

    A fault of size ``theta`` changes the healthy model's residual by ``theta R`` (with an
    offset for a stuck input): ``R`` is the change of the residual (through the predictor, so
    what the observer makes of it) for a unit bias or unit-per-second ramp added to one output,
    or a unit added to one input; the least-squares ``theta`` and its Newey-West interval.
    """
    model = est.model
    m, N = model.m, win.u.shape[0]
    e0 = win.residual()
    t = np.arange(N) * model.dt
    none = _rss(e0, win.ow)
    out = []

    def fit(base, R, kind, target, mode):
        bw = (base * win.ow[None, :]).reshape(-1)
        Rw = (R * win.ow[None, :]).reshape(-1)
        den = float(Rw @ Rw)
        if not (math.isfinite(den) and den > 0):
            return
        theta = -float(bw @ Rw) / den
        r = bw + theta * Rw
        cov, _ = _hac_cov(Rw[:, None], r, m, lag)
        sd = math.sqrt(max(float(cov[0, 0]), 0.0))
        rss = float(r @ r)
        dof = max(int(win.fin.sum()) - 1, 1)
        out.append(FaultDiagnosis(kind=kind, target=target, mode=mode, value=theta,
                                  ci=_interval(theta, sd, dof),
                                  fit=1.0 - rss / none if none > 0 else 0.0, rss=rss))

    for o, name in enumerate(model.outputs):
        for mode, col in (('bias', np.ones(N)), ('drift', t)):
            dy = np.zeros((N, m))
            dy[:, o] = col
            # the data = truth + theta col: the healthy residual is noise + theta R
            fit(e0, -(win.residual(dy=dy) - e0), 'sensor', name, mode)
    for j, name in enumerate(model.inputs):
        one = np.zeros_like(win.u)
        one[:, j] = 1.0
        A = win.residual(du=one) - e0                  # a unit added to input j
        B = win.residual(du=-win.u * one) - e0         # input j removed
        # the aircraft got c instead of u_j: the residual with it is e0 + B + c A
        fit(e0 + B, A, 'actuator', name, 'stuck')
        # the aircraft got (1 - eta) u_j: e0 + eta B
        fit(e0, B, 'actuator', name, 'loss')
    return out


def _say_fault(f: FaultDiagnosis) -> str:
    """Say the fault in words: ``sensor fault: alpha drifting +0.0087 per minute (...)``."""
    lo, hi = f.ci
    if f.mode == 'bias':
        return (f'sensor fault: {f.target} biased by {f.value:+.4g} (95 %: {lo:+.4g} .. '
                f'{hi:+.4g}) from the onset; no model entry change explains it')
    if f.mode == 'drift':
        return (f'sensor fault: {f.target} drifting {60 * f.value:+.4g} per minute (95 %: '
                f'{60 * lo:+.4g} .. {60 * hi:+.4g}) from the onset; no model entry change '
                'explains it')
    if f.mode == 'stuck':
        return (f'actuator fault: {f.target} stuck at {f.value:.4g} (95 %: {lo:.4g} .. '
                f'{hi:.4g}) from the onset')
    return (f'actuator fault: {f.target} effectiveness down {100 * f.value:.1f} % (95 %: '
            f'{100 * lo:.1f}-{100 * hi:.1f} %) from the onset')


@dataclass(frozen=True)
class _Bank:
    """The entry hypotheses fitted on one window, with what their tests need."""

    fits: dict[tuple[int, ...], _Fit]   # no change, each entry, each pair, every entry
    bic: dict[tuple[int, ...], float]   # per hypothesis, with the effective samples
    full: tuple[int, ...]               # every entry: the joint fit's hypothesis
    rows: int                           # finite residual rows in the window
    factor: float                       # the joint fit's time-correlation factor
    lag: int                            # Newey-West bandwidth (samples)

    @property
    def none(self) -> _Fit:
        """Return the no-change fit (the healthy model)."""
        return self.fits[()]

    @property
    def joint(self) -> _Fit:
        """Return the fit with every entry free."""
        return self.fits[self.full]


def _fit_bank(est: Estimate, win: _Window) -> _Bank:
    """Fit no change, each entry alone, each pair and every entry jointly on ``win``."""
    model = est.model
    Q = model.Q
    fits: dict[tuple[int, ...], _Fit] = {(): win.fit([])}
    for q in range(Q):
        fits[(q,)] = win.fit([q])
    for a in range(Q):
        for b in range(a + 1, Q):
            fits[(a, b)] = win.fit([a, b])
    full = tuple(range(Q))
    if full not in fits:
        fits[full] = win.fit(full)
    rows = int(win.fin.sum())
    lag = _lag(win.u.shape[0])
    joint = fits[full]
    _, factor = _hac_cov(joint.J, joint.r, model.m, lag)
    bic = {h: _bic(f.rss, rows, len(h), factor) for h, f in fits.items()}
    return _Bank(fits=fits, bic=bic, full=full, rows=rows, factor=factor, lag=lag)


def _best_small(bank: _Bank) -> tuple[int, ...]:
    """Return the single or pair hypothesis of smallest residual sum (none: the joint fit)."""
    Q = len(bank.full)
    small = [h for h in bank.fits if 0 < len(h) <= 2 and len(h) < Q]
    return min(small or [bank.full], key=lambda h: bank.fits[h].rss)


def _named_fault(bank: _Bank, faults: Sequence[FaultDiagnosis]) -> FaultDiagnosis | None:
    """
    Return the sensor or actuator fault that explains the residual (None: none does).

    The best fitting fault hypothesis (smallest residual sum), when it dominates the residual
    like a change and explains it clearly better (:data:`BIC_CLOSE`) than any entry hypothesis,
    the joint fit included, and its size (but a stuck input's value) is significantly not zero.
    """
    entry_bic = min(bank.bic[h] for h in bank.fits if h)
    ranked = sorted(faults, key=lambda f: f.rss)
    if not ranked:
        return None
    f = ranked[0]
    fb = _bic(f.rss, bank.rows, 1, bank.factor)
    if (bank.none.rss > 0 and f.fit >= DOMINANT and fb < bank.bic[()]
            and fb < entry_bic - BIC_CLOSE and (f.mode == 'stuck' or f.ci[0] > 0 or f.ci[1] < 0)):
        return f
    return None


def _smallest_explaining(bank: _Bank) -> tuple[tuple[int, ...], list[tuple[int, ...]]]:
    """
    Return the smallest hypothesis that explains the change, and its rivals.

    The single entries first, then the pairs, then every entry: the best (smallest residual
    sum) of those that remove at least :data:`EXPLAINED` of what the joint fit removes. Its
    rivals: the others of its size that do, with a BIC within :data:`BIC_CLOSE` of its own.
    None does: ``()`` and no rivals.
    """
    none, bic = bank.none, bank.bic
    gain = none.rss - bank.joint.rss
    explains = {h: (none.rss - bank.fits[h].rss) / gain if gain > 0 else 0.0 for h in bank.fits}
    for size in (1, 2, len(bank.full)):
        ok = [h for h in bank.fits if len(h) == size and explains[h] >= EXPLAINED]
        if ok:
            chosen = min(ok, key=lambda h: bank.fits[h].rss)
            rivals = [h for h in ok if h != chosen and bic[h] - bic[chosen] < BIC_CLOSE]
            return chosen, rivals
    return (), []


def _entry_row(est: Estimate, bank: _Bank, h: tuple[int, ...], q: int, dof: float,
               change: bool) -> EntryDiagnosis:
    """
    Return entry ``q`` as fitted under hypothesis ``h``, with its value in the joint fit.

    ``dof``: the degrees of freedom of the intervals; ``change``: whether there is a change at
    all (without one no entry is outside its tolerance).
    """
    f, joint, none = bank.fits[h], bank.joint, bank.none
    m, lag = est.model.m, bank.lag
    p = est.parameters[q]
    i = h.index(q)
    cov, _ = _hac_cov(f.J, f.r, m, lag)
    sd = math.sqrt(max(float(cov[i, i]), 0.0))
    healthy = p.corrected
    value = healthy + float(f.change[q])
    lo, hi = _interval(value, sd, dof)
    tol = est.margin * p.tolerance
    outside = change and (lo > healthy + tol or hi < healthy - tol)
    jv = healthy + float(joint.change[q])
    jcov, _ = _hac_cov(joint.J, joint.r, m, lag)
    jsd = math.sqrt(max(float(jcov[q, q]), 0.0))
    return EntryDiagnosis(
        name=est.model.entry_names[q], healthy=healthy, value=value, ci=(lo, hi),
        change_rel=float(f.change[q]) / abs(p.nominal) if p.nominal else math.nan,
        outside_tolerance=bool(outside), tolerance=tol,
        fit=1.0 - bank.fits[(q,)].rss / none.rss if none.rss > 0 else 0.0,
        joint_value=jv, joint_ci=_interval(jv, jsd, dof))


def _collinear(names: Sequence[str], J: np.ndarray) -> tuple[tuple[str, str, float], ...]:
    """Return the entry pairs whose whitened sensitivity columns ``J`` are nearly collinear."""
    cos = _cosines(J)
    Q = len(names)
    return tuple((names[a], names[b], float(cos[a, b])) for a in range(Q)
                 for b in range(a + 1, Q) if cos[a, b] >= COLLINEAR)


def _outside(est: Estimate, bank: _Bank, entries: Sequence[EntryDiagnosis],
             pick: tuple[int, ...], best: tuple[int, ...], dof: float, change: bool
             ) -> list[int]:
    """
    Return the entries that could be named and lie outside their tolerance.

    Those of the chosen hypothesis ``pick`` (their rows in ``entries``), or (none explains the
    change) of the best small one ``best``, fitted as that hypothesis.
    """
    named = {q: entries[q] if pick or len(best) == 1
             else _entry_row(est, bank, best, q, dof, change) for q in (pick or best)}
    return [q for q, e in named.items() if e.outside_tolerance]


def _select(est: Estimate, win: _Window, onset: float, alarm_s: float | None,
            estimated: bool, end_s: float) -> Diagnosis:
    """Fit the bank of hypotheses on ``win`` and choose by BIC; build the diagnosis."""
    model = est.model
    Q = model.Q
    names = model.entry_names
    bank = _fit_bank(est, win)
    none, joint = bank.none, bank.joint
    best = _best_small(bank)
    change = (bank.bic[best] < bank.bic[()] and none.rss > 0
              and _dominates(none.rss - bank.fits[best].rss, none.rss, bank.rows, bank.factor,
                             win, alarm_s is not None))
    faults = _fault_bank(est, win, bank.lag)
    fault = _named_fault(bank, faults)
    chosen: tuple[int, ...] = ()
    rivals: list[tuple[int, ...]] = []
    if change:
        chosen, rivals = _smallest_explaining(bank)
    dof = bank.rows / bank.factor - len(chosen)
    pick = chosen if 0 < len(chosen) <= 2 and len(chosen) < Q else ()
    entries = tuple(_entry_row(est, bank, pick if q in pick else (q,), q, dof, change)
                    for q in range(Q))
    collinear = _collinear(names, joint.J)
    out = _outside(est, bank, entries, pick, best, dof, change)
    isolated: tuple[str, ...] = ()
    kind: str | None = None
    if fault is not None:
        isolated, kind = (fault.target,), fault.kind
        verdict = _say_fault(fault)
    elif not change or not out:
        verdict = VERDICT_NONE
    elif rivals:
        verdict = _say_rivals(names, [chosen, *rivals], collinear)
    elif not pick:
        verdict = (f'{VERDICT_NOT_ISOLABLE}: no single entry and no pair explains the change '
                   f'({100 * EXPLAINED:.0f} % of what all entries together explain); more '
                   'entries changed, or the change is in none of the model entries')
    else:
        isolated, kind = tuple(names[q] for q in out), 'entry'
        verdict = _say_isolated(bank, entries, out, chosen, faults)
    return Diagnosis(onset_s=onset, alarm_s=alarm_s, isolated=isolated, entries=entries,
                     verdict=verdict, onset_estimated=estimated, end_s=end_s,
                     samples=win.u.shape[0],
                     rss={'none': none.rss, 'joint': joint.rss,
                          **{names[q]: bank.fits[(q,)].rss for q in range(Q)}},
                     effective_samples=bank.rows / bank.factor, collinear=collinear, kind=kind,
                     fault=fault, faults=tuple(faults))


def _say_rivals(names: Sequence[str], hypotheses: Sequence[tuple[int, ...]],
                collinear: Sequence[tuple[str, str, float]]) -> str:
    """Say that the entries of ``hypotheses`` cannot be told apart, and why."""
    them = sorted({names[q] for h in hypotheses for q in h})
    pairs = [f'{a}/{b} {c:.3f}' for a, b, c in collinear if a in them and b in them]
    why = (f'cosine of their sensitivities {", ".join(pairs)}' if pairs else
           'their hypotheses explain the data about equally well')
    return (f'{VERDICT_NOT_ISOLABLE}: {", ".join(them)} cannot be told apart on this '
            f'data ({why})')


def _say_isolated(bank: _Bank, entries: Sequence[EntryDiagnosis], out: Sequence[int],
                  chosen: tuple[int, ...], faults: Sequence[FaultDiagnosis]) -> str:
    """
    Say the changes of the isolated entries ``out`` (of hypothesis ``chosen``).

    An input's lost effectiveness (its whole column) that explains the data as well as the
    chosen entries: the data cannot tell the two apart, the verdict says both.
    """
    verdict = ', '.join(_say(entries[q]) for q in out)
    alike = [f for f in faults if f.mode == 'loss' and (f.ci[0] > 0 or f.ci[1] < 0)
             and _bic(f.rss, bank.rows, 1, bank.factor) < bank.bic[chosen] + BIC_CLOSE]
    if alike:
        verdict += '; alike on this data: ' + ', '.join(_say_fault(f) for f in alike)
    return verdict


def _say(e: EntryDiagnosis) -> str:
    """``M_de 31.8 % smaller in magnitude: x0.682 of its healthy value (...)``, in words."""
    pct = f'{100 * e.change_rel:+.1f} % of |nominal|'
    if e.healthy == 0:
        return f'{e.name} changed by {e.value:.4g} ({pct})'
    f, lo, hi = e.value / e.healthy, e.ci[0] / e.healthy, e.ci[1] / e.healthy
    lo, hi = min(lo, hi), max(lo, hi)
    how = 'smaller' if abs(e.value) < abs(e.healthy) else 'larger'
    return (f'{e.name} {100 * abs(1 - f):.1f} % {how} in magnitude: x{f:.3f} of its healthy '
            f'value (95 %: {lo:.3f}-{hi:.3f}), a change of {pct}')


# ---------------------------------------------------------------- monitoring after damage
@dataclass(frozen=True)
class Segment:
    """
    A stretch of a record monitored with one model: the healthy one, or a damaged one.

    Attributes
    ----------
    start : int
        First sample of the stretch (0: the record's start).
    start_s : float
        Its time.
    estimate : Estimate
        The estimate in force from ``start`` on.
    x0 : ndarray or None
        The predictor's state at ``start`` (None: the record's own initial state).

    """

    start: int
    start_s: float
    estimate: Estimate
    x0: np.ndarray | None = None


def diagnosis_from_dict(d: Any, source: str = 'diagnosis') -> Diagnosis:
    """
    Read a diagnosis back from its JSON form (:meth:`Diagnosis.to_dict`).

    Raises
    ------
    DataError
        A key is missing or a value is not a number where one is needed.

    """
    def num(v: Any, what: str) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f'{what} = {str(v)[:40]!r} is not a finite number')
        return float(v)

    def names(v: Any, what: str) -> tuple[str, ...]:
        if not isinstance(v, list) or not all(isinstance(n, str) for n in v):
            raise ValueError(f'{what} must be a list of names')
        return tuple(v)
    try:
        if not isinstance(d, Mapping):
            raise TypeError('not a JSON object')
        entries = tuple(EntryDiagnosis(
            name=str(e['name']), healthy=num(e['healthy'], 'healthy'),
            value=num(e['value'], 'value'),
            ci=(num(e['ci'][0], 'ci'), num(e['ci'][1], 'ci')),
            change_rel=num(e['change_rel'], 'change_rel'),
            outside_tolerance=bool(e['outside_tolerance'])) for e in d['entries'])
        alarm = d['alarm_s']
        f = d.get('fault')
        fault = None if f is None else FaultDiagnosis(
            kind=str(f['kind']), target=str(f['target']), mode=str(f['mode']),
            value=num(f['value'], 'fault.value'),
            ci=(num(f['ci'][0], 'fault.ci'), num(f['ci'][1], 'fault.ci')))
        isolated = names(d['isolated'], 'isolated')
        kind = d.get('kind', 'entry' if isolated else None)
        if kind in (None, 'entry'):
            unknown = [n for n in isolated if n not in {e.name for e in entries}]
            if unknown:
                raise ValueError(f'isolated names {unknown}, which are not among its entries')
        return Diagnosis(onset_s=num(d['onset_s'], 'onset_s'),
                         alarm_s=None if alarm is None else num(alarm, 'alarm_s'),
                         isolated=isolated, entries=entries, verdict=str(d['verdict']),
                         kind=None if kind is None else str(kind), fault=fault)
    except KeyError as exc:
        raise DataError(f'{source} is not a diagnosis (the JSON of modelerr diagnose -o): key '
                        f'{exc} is missing') from None
    except (IndexError, TypeError, ValueError) as exc:
        raise DataError(f'{source} is not a diagnosis (the JSON of modelerr diagnose -o): '
                        f'{str(exc)[:120]}') from None


def apply_diagnosis(est: Estimate, diag: Diagnosis) -> Estimate:
    """
    Return the damaged model: ``est`` with the isolated entries changed as diagnosed.

    Each isolated entry's correction grows by ``value - healthy`` (its fitted value under the
    chosen hypothesis less the corrected nominal), so the corrected nominal becomes the fitted
    value; the nominal values, the tolerances, the margin, the observer gain and the disturbance
    model are kept. The estimate's ``extra['rebaselined']`` lists the changes applied.

    Raises
    ------
    DataError
        The diagnosis isolates nothing, or was made with another estimate (its healthy values
        are not this estimate's corrected nominals).

    """
    names = est.model.entry_names
    if not diag.isolated:
        raise DataError(f'the diagnosis at onset {diag.onset_s:g} s isolates no entry '
                        f'({diag.verdict}): there is no change to apply')
    if diag.kind not in (None, 'entry'):
        raise DataError(f'the diagnosis at onset {diag.onset_s:g} s is a {diag.kind} fault '
                        f'({", ".join(diag.isolated)}), no model entry change: the damaged '
                        'model takes entry changes only; repair or exclude the '
                        f'{"output" if diag.kind == "sensor" else "input"} instead')
    if [e.name for e in diag.entries] != list(names):
        raise DataError(f'the diagnosis has entries {[e.name for e in diag.entries]}, the '
                        f'estimate {list(names)}: diagnose with this estimate')
    for p, e in zip(est.parameters, diag.entries):
        if not math.isclose(e.healthy, p.corrected, rel_tol=1e-9, abs_tol=1e-12):
            raise DataError(f'the diagnosis at onset {diag.onset_s:g} s was made with another '
                            f'estimate: entry {p.name!r} is healthy at {e.healthy:.10g} there, '
                            f'{p.corrected:.10g} here; diagnose with this estimate (after the '
                            'earlier diagnoses applied)')
    delta = np.zeros(est.model.Q)
    for q, name in enumerate(names):
        if name in diag.isolated:
            delta[q] = diag.entries[q].value - diag.entries[q].healthy
    damaged = _damaged_model(est, diag, delta)
    params = tuple(replace(p, correction=p.correction + float(delta[q]))
                   for q, p in enumerate(est.parameters))
    done = list(est.extra.get('rebaselined', []))
    done.append({'onset_s': float(diag.onset_s),
                 'changes': {names[q]: float(delta[q]) for q in np.flatnonzero(delta)}})
    return replace(est, model=damaged, parameters=params,
                   extra={**est.extra, 'rebaselined': done})


def _damaged_model(est: Estimate, diag: Diagnosis, delta: np.ndarray):
    """
    Return the estimate's model with ``delta``; refuse one the monitor could not run.

    Each isolated entry's value must be a number within the magnitude a model file may hold,
    and the damaged model's predictor (``Ad - L C`` with the estimate's gain; open loop, the
    model itself) stable: else every interval would diverge and the monitor be blind.
    """
    from .errors import ModelError
    from .model import check_stable, MAX_ABS
    from .observer import check_gain

    where = f'the diagnosis at onset {diag.onset_s:g} s'
    for e in diag.entries:
        if e.name in diag.isolated and not (math.isfinite(e.value) and abs(e.value) <= MAX_ABS):
            raise DataError(f'{where}: entry {e.name!r} value {e.value:.6g} is not a finite '
                            f'number within {MAX_ABS:g}: the damaged model cannot take it; '
                            'diagnose again')
    damaged = est.model.with_correction(delta)
    try:
        if est.gain is None:
            check_stable(damaged)
        else:
            check_gain(damaged.discretize().Ad, damaged.C, est.gain, 'the observer gain',
                       'the damaged model cannot be monitored with it')
    except ModelError as exc:
        raise DataError(f'{where}: the damaged model is unusable ({exc}); diagnose again or '
                        'monitor without this diagnosis') from None
    return damaged


def _cut(rec: Record, p0: int, p1: int | None = None) -> Record:
    return replace(rec, time=rec.time[p0:p1], u=rec.u[p0:p1], y=rec.y[p0:p1])


def _settled(est: Estimate) -> Estimate:
    """Copy whose observer has no settling: a stretch that starts from the carried-over state."""
    if est.observer is None or est.observer.settle == 0:
        return est
    return replace(est, observer=replace(est.observer, settle=0))


def continue_monitor(mon: IntervalMonitor, est: Estimate) -> IntervalMonitor:
    """
    Return a monitor on ``est`` that carries on from ``mon``'s state: the model switched.

    The predictor's state, its sensitivities (and the rapid window), the sample count (so no
    settling again), the persistence counts and the disturbance monitor are carried over; the
    intervals from the next sample on are those of ``est``.
    """
    new = IntervalMonitor(est, mon.k)
    f, g = mon.filter, new.filter
    g.x, g.s, g.samples = f.x.copy(), f.s.copy(), f.samples
    if hasattr(f, '_buf') and hasattr(g, '_buf'):
        g._buf, g._pos = f._buf.copy(), f._pos
    new.disturbance = mon.disturbance
    new.run, new.monitored = mon.run.copy(), mon.monitored.copy()
    new.unmonitored, new.unmonitored_run = mon.unmonitored.copy(), mon.unmonitored_run.copy()
    new.alarm, new.alarm_since = mon.alarm, mon.alarm_since
    return new


@dataclass(frozen=True)
class Replay:
    """
    A record monitored with the damaged model from each accepted onset on.

    Attributes
    ----------
    segments : tuple of Segment
        The stretches: the healthy estimate from the start, then one per diagnosis.
    intervals : Intervals
        Every sample's interval and the alarm.
    monitor : IntervalMonitor
        The monitor after the last sample (a live monitor carries on with it).

    """

    segments: tuple[Segment, ...]
    intervals: Any
    monitor: Any


def replay(est: Estimate, rec: Record, diagnoses: Sequence[Diagnosis], k: int = DEFAULT_K,
           x0: np.ndarray | None = None, blind: int = 0) -> Replay:
    """
    Monitor ``rec`` with the model switched to the damaged one at each accepted onset.

    Up to the first onset this is the healthy monitor (:class:`IntervalMonitor`, the numbers
    of :func:`modelerr_ros.core.rmi.intervals`); at each onset (in time order, each diagnosis
    made with the estimate in force before it) the monitor carries on with
    :func:`apply_diagnosis` of that estimate (:func:`continue_monitor`): the record re-run
    from the onset with the new model, no transient and no new settling.

    Parameters
    ----------
    est : Estimate
        The healthy estimate.
    rec : Record
        The flight.
    diagnoses : sequence of Diagnosis
        The accepted diagnoses, in time order.
    k : int
        Alarm persistence.
    x0 : ndarray, optional
        The record's initial state (default the model's).
    blind : int
        The first samples' outputs are not tested (a warm-up spent fitting ``x0``).

    Raises
    ------
    DataError
        An onset outside the record, onsets not increasing, or a diagnosis that does not apply.

    """
    from .rmi import Intervals

    if rec.u.shape[1] != est.model.r or rec.y.shape[1] != est.model.m:
        raise DataError(f'record {rec.name!r} does not fit the model {est.model.name!r}')
    starts: list[int] = []
    last = float(rec.time[0])
    for d in diagnoses:
        if not (rec.time[0] <= d.onset_s <= rec.time[-1]):
            raise DataError(f'the diagnosis onset {d.onset_s:g} s is outside record '
                            f'{rec.name!r} ({rec.time[0]:g}-{rec.time[-1]:g} s): give the '
                            'diagnoses of this record')
        if starts and d.onset_s <= last:
            raise DataError(f'the diagnosis onset {d.onset_s:g} s is not after the one before '
                            f'({last:g} s): give the diagnoses in time order')
        last = d.onset_s
        starts.append(int(np.searchsorted(rec.time, d.onset_s - 1e-9)))
    segs = [Segment(0, float(rec.time[0]), est, None if x0 is None else np.asarray(x0, float))]
    mon = IntervalMonitor(est, k, x0)
    N, m = rec.N, est.model.m
    out = {f: np.empty((N, m)) for f in ('nominal', 'lower', 'upper')}
    outside = np.zeros((N, m), dtype=bool)
    monitored = np.zeros((N, m), dtype=bool)
    alarm = np.zeros(N, dtype=bool)
    nan = np.full(m, np.nan)
    j = 0
    for p in range(N):
        while j < len(starts) and starts[j] == p:
            damaged = apply_diagnosis(segs[-1].estimate, diagnoses[j])
            segs.append(Segment(p, float(rec.time[p]), damaged, mon.filter.x.copy()))
            mon = continue_monitor(mon, damaged)
            j += 1
        yn, lo, hi, out_p, al = mon.step(rec.u[p], nan if p < blind else rec.y[p])
        out['nominal'][p], out['lower'][p], out['upper'][p] = yn, lo, hi
        outside[p], alarm[p], monitored[p] = out_p, al, mon.monitored
    iv = Intervals(time=np.array(rec.time), y=np.array(rec.y), outside=outside, alarm=alarm,
                   monitored=monitored, **out)
    return Replay(segments=tuple(segs), intervals=iv, monitor=mon)


def rebaselined_intervals(est: Estimate, rec: Record, diagnoses: Sequence[Diagnosis],
                          k: int = DEFAULT_K, x0: np.ndarray | None = None):
    """Reachable intervals of ``rec`` monitored on the damaged model (:func:`replay`)."""
    return replay(est, rec, diagnoses, k, x0).intervals


def diagnose_after(est: Estimate, rec: Record, diagnoses: Sequence[Diagnosis], **kw: Any
                   ) -> Diagnosis:
    """
    :func:`diagnose` after the accepted diagnoses: the next failure, on the damaged model.

    The record from the last accepted onset is diagnosed with the damaged model in force there
    (:func:`replay`), from the carried-over state and without a new settling; its first alarm
    is that of the replayed monitor. Times stay the record's. ``kw`` as for :func:`diagnose`
    (``x0`` is the record's initial state).
    """
    x0 = kw.pop('x0', None)
    if not diagnoses:
        return diagnose(est, rec, x0=x0, **kw)
    run = replay(est, rec, diagnoses, kw.get('k', DEFAULT_K), x0)
    last = run.segments[-1]
    iv = run.intervals
    alarm = None
    after = np.flatnonzero(iv.alarm[last.start:])
    if after.size:
        alarm = float(rec.time[last.start + after[0]])
    return diagnose(_settled(last.estimate), _cut(rec, last.start), x0=last.x0, alarm=alarm,
                    **kw)
