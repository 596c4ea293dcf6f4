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
Reachable measurement intervals (RMI) and the persistence alarm rule.

Interval of output ``o`` at sample ``p``:
``y_n,o(p) +- (margin * sum_q coef_oq(p) t_q + nu_o)`` with the corrected model.
An alarm is raised at a sample where some output has been outside its interval for ``k``
consecutive samples (a single exceedance is treated as noise).

With an observer (``estimate.observer``) ``y_n`` is the one-step prediction with the stored gain,
``nu`` the allowance that includes the noise passed on through the gain, and the first
``estimate.settle`` samples of a record get no outside test (the predictor converges there).

A sample-output whose interval or measurement is not finite (a predictor that diverged, a
measurement that is missing) is *not monitored*: it is never counted as inside, never as outside
(it breaks a run of outside samples), and every front end reports how many there were
(:attr:`Intervals.monitored`, :attr:`IntervalMonitor.monitored`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from .errors import DataError, EstimateError
from .estimate import Estimate
from .records import Record
from .sensitivity import sensitivities, SensitivityFilter

DEFAULT_K = 3
INSIDE_RTOL = 1e-9


@dataclass(frozen=True)
class Intervals:
    """
    Intervals of one record.

    Attributes
    ----------
    time : ndarray (N,)
    y, nominal, lower, upper : ndarray (N, m)
    outside : ndarray (N, m) of bool
    alarm : ndarray (N,) of bool
    monitored : ndarray (N, m) of bool
        Whether the sample-output has a finite interval and a finite measurement (default:
        computed from ``y``, ``lower`` and ``upper``). A sample-output that is not monitored is
        neither inside nor outside.

    """

    time: np.ndarray
    y: np.ndarray
    nominal: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    outside: np.ndarray
    alarm: np.ndarray
    monitored: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.monitored is None:
            object.__setattr__(self, 'monitored', is_monitored(self.y, self.lower, self.upper))

    @property
    def unmonitored(self) -> np.ndarray:
        """Count, per output, the samples not monitored (no finite interval or value)."""
        assert self.monitored is not None  # __post_init__ fills it in
        return np.count_nonzero(~self.monitored, axis=0)

    @property
    def unmonitored_samples(self) -> int:
        """Count the samples where some output is not monitored."""
        assert self.monitored is not None  # __post_init__ fills it in
        return int(np.count_nonzero(~self.monitored.all(axis=1)))

    @cached_property
    def width(self) -> np.ndarray:
        """Full interval width per sample and output (computed once: callers ask per output)."""
        return self.upper - self.lower

    @property
    def first_alarm(self) -> float | None:
        """Time of the first alarm sample, or None."""
        idx = np.flatnonzero(self.alarm)
        return float(self.time[idx[0]]) if idx.size else None

    @property
    def alarm_episodes(self) -> int:
        """Count the separate alarm episodes (rising edges)."""
        a = self.alarm.astype(int)
        return int(np.count_nonzero(np.diff(np.concatenate([[0], a])) == 1))


def is_outside(y: npt.ArrayLike, nominal: npt.ArrayLike, half: npt.ArrayLike) -> np.ndarray:
    """
    Outside test with a relative slack of 1e-9 on the half-width (float rounding only).

    False where any of the three is not finite (such a sample-output is not monitored: see
    :func:`is_monitored`).
    """
    y, nominal, half = (np.asarray(v, dtype=float) for v in (y, nominal, half))
    dev = np.subtract(y, nominal)
    np.abs(dev, out=dev)
    return dev > half * (1.0 + INSIDE_RTOL)


def is_monitored(y: npt.ArrayLike, lower: npt.ArrayLike, upper: npt.ArrayLike) -> np.ndarray:
    """
    Tell which sample-outputs are monitored: finite measurement and finite interval bounds.

    The others (a diverged predictor, an overflow, a missing measurement) are never inside.
    """
    ok = np.isfinite(np.asarray(y, dtype=float))
    ok &= np.isfinite(np.asarray(lower, dtype=float))
    ok &= np.isfinite(np.asarray(upper, dtype=float))
    return ok


def alarm_rule(outside: npt.ArrayLike, k: int = DEFAULT_K) -> np.ndarray:
    """
    Alarm where some output has been outside for ``k`` consecutive samples.

    Parameters
    ----------
    outside : array_like (N, m) of bool
        Whether each output is outside its interval at each sample.
    k : int
        Persistence (>= 1).

    """
    if k < 1:
        raise DataError(f'persistence k = {k} must be >= 1')
    out = np.asarray(outside, dtype=bool)
    if out.ndim == 1:
        out = out[:, None]
    N = out.shape[0]
    alarm = np.zeros(N, dtype=bool)
    if N < k:
        return alarm
    # the run at p reaches k exactly when samples p-k+1 .. p are all outside
    if k <= 16:
        # the AND of k shifted flag arrays (bytes: a few passes over N x m bytes)
        run = out[k - 1:].copy()
        for j in range(1, k):
            run &= out[k - 1 - j:N - j]
        alarm[k - 1:] = run.any(axis=1)
        return alarm
    # a window count of the flags (one cumulative sum, for any k)
    c = np.concatenate([np.zeros((1, out.shape[1]), dtype=np.int64),
                        np.cumsum(out, axis=0, dtype=np.int64)])
    alarm[k - 1:] = np.any(c[k:] - c[:N - k + 1] == k, axis=1)
    return alarm


def tolerance_part(estimate: Estimate, coef: np.ndarray) -> np.ndarray:
    """``coef @ t`` for coefficient rows ``coef`` (..., m, Q): one product over all rows."""
    coef = np.asarray(coef)
    t = estimate.tolerances
    if coef.ndim < 2 or not coef.flags.c_contiguous:
        return coef @ t
    # a (rows, Q) @ (Q,) product, not one tiny (m, Q) product per sample (20x faster)
    return (coef.reshape(-1, coef.shape[-1]) @ t).reshape(coef.shape[:-1])


def half_widths(estimate: Estimate, coef: np.ndarray, margin: float | None = None, *,
                part: np.ndarray | None = None) -> np.ndarray:
    """
    ``margin * coef @ t + nu`` for coefficient rows ``coef`` (..., m, Q).

    ``part``: :func:`tolerance_part` of ``coef``, when already computed.
    """
    mg = estimate.margin if margin is None else float(margin)
    half = mg * (tolerance_part(estimate, coef) if part is None else part)
    half += estimate.noise
    return half


def record_sensitivities(estimate: Estimate, record: Record, x0: npt.ArrayLike | None = None):
    """Nominal response (open loop or the estimate's predictor) and coefficients of a record."""
    if estimate.gain is None:
        return sensitivities(estimate.model, record.u, x0, estimate.window)
    return sensitivities(estimate.model, record.u, x0, estimate.window, y=record.y,
                         gain=estimate.gain)


def intervals(estimate: Estimate, record: Record, k: int = DEFAULT_K,
              x0: npt.ArrayLike | None = None, margin: float | None = None) -> Intervals:
    """Reachable measurement intervals of ``record`` with the estimate's corrected model."""
    model = estimate.model
    if record.u.shape[1] != model.r or record.y.shape[1] != model.m:
        raise DataError(f'record {record.name!r} does not fit the model {model.name!r}')
    return intervals_of(estimate, record, record_sensitivities(estimate, record, x0), k,
                        margin)


def intervals_of(estimate: Estimate, record: Record, sens, k: int = DEFAULT_K,
                 margin: float | None = None, *, part: np.ndarray | None = None) -> Intervals:
    """
    :func:`intervals` from the record's sensitivities ``sens`` already computed.

    ``part``: :func:`tolerance_part` of ``sens.coef``, when already computed.
    """
    half = half_widths(estimate, sens.coef, margin, part=part)
    window = None
    dm = estimate.disturbance
    if dm is not None:
        # disturbed samples: the gusts' part of the residual, z local scales. Where the scale
        # is not known yet (a record's first seconds after the settling) the samples have no
        # outside test, like the settling itself: their interval is the calm one
        e = np.subtract(record.y, sens.yn)
        scale, dist, unknown = dm.assess(e, estimate.settle)
        half = half + dm.gust_part(scale, dist, unknown)
        if dm.calibrated:
            window = dm.window_alarm(dm.scores(sens.S, e, scale), dist)
    with np.errstate(invalid='ignore'):
        outside = is_outside(record.y, sens.yn, half)
    outside[:estimate.settle] = False
    if dm is not None:
        outside[unknown] = False
    lower, upper = sens.yn - half, sens.yn + half
    with np.errstate(invalid='ignore'):
        monitored = is_monitored(record.y, lower, upper)
    alarm = alarm_rule(outside, k)
    if window is not None:
        alarm = alarm | window
    return Intervals(time=np.array(record.time), y=np.array(record.y), nominal=sens.yn,
                     lower=lower, upper=upper, outside=outside, alarm=alarm,
                     monitored=monitored)


class IntervalMonitor:
    """
    Streaming RMI: one sample in, its interval and the alarm state out.

    Bounded work per sample; gives the same numbers as :func:`intervals`.

    Attributes
    ----------
    monitored : ndarray (m,) of bool
        Whether each output of the last sample was monitored (finite interval and value).
    unmonitored : ndarray (m,) of int
        Per output, the samples so far that were not monitored.
    unmonitored_run : ndarray (m,) of int
        Per output, the consecutive samples up to the last one that were not monitored.
    tested : bool
        Whether the last sample had an outside test (False during the observer's settling and
        while the disturbance's local scale is not known yet: no alarm can come then).

    """

    def __init__(self, estimate: Estimate, k: int = DEFAULT_K,
                 x0: npt.ArrayLike | None = None) -> None:
        if k < 1:
            raise DataError(f'persistence k = {k} must be >= 1')
        self.estimate = estimate
        self.disturbance = None
        if estimate.disturbance is not None:
            from .disturbance import DisturbanceMonitor

            if not estimate.disturbance.calibrated:
                raise EstimateError('the estimate has a disturbance model without its window '
                                    'test: make it with modelerr estimate')
            self.disturbance = DisturbanceMonitor(estimate.disturbance, estimate.settle)
        self.k = int(k)
        self.filter = SensitivityFilter(estimate.model, x0, estimate.window,
                                        gain=estimate.gain)
        self.run = np.zeros(estimate.model.m, dtype=int)
        self.monitored = np.ones(estimate.model.m, dtype=bool)
        self.unmonitored = np.zeros(estimate.model.m, dtype=int)
        self.unmonitored_run = np.zeros(estimate.model.m, dtype=int)
        self.alarm = False
        self.alarm_since: int | None = None
        self.tested = False

    @property
    def settling_left(self) -> int:
        """Return the samples of the observer's settling still to come (0: past it)."""
        return max(0, int(self.estimate.settle) - int(self.filter.samples))

    def step(self, u: npt.ArrayLike, y: npt.ArrayLike
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
        """
        Advance one sample.

        Returns
        -------
        nominal, lower, upper : ndarray (m,)
        outside : ndarray (m,) of bool
        alarm : bool

        """
        yy = np.asarray(y, dtype=float)
        settling = self.filter.samples < self.estimate.settle
        _, yn, S, coef = self.filter.step(u, yy)
        half = half_widths(self.estimate, coef)
        window = False
        if self.disturbance is not None:
            e = yy - yn
            scale, dist, unknown, window = self.disturbance.step(e, S)
            half = half + self.disturbance.dm.gust_part(scale, dist, unknown)
        with np.errstate(invalid='ignore'):
            out = is_outside(yy, yn, half)
        self.tested = not (settling or (self.disturbance is not None and unknown))
        if not self.tested:
            out = np.zeros_like(out)
        lower, upper = yn - half, yn + half
        with np.errstate(invalid='ignore'):
            self.monitored = is_monitored(yy, lower, upper)
        self.unmonitored += ~self.monitored
        self.unmonitored_run = np.where(self.monitored, 0, self.unmonitored_run + 1)
        self.run = np.where(out, self.run + 1, 0)
        alarm = bool(np.any(self.run >= self.k)) or window
        if alarm and not self.alarm:
            self.alarm_since = self.filter.samples - 1
        if not alarm:
            self.alarm_since = None
        self.alarm = alarm
        return yn, lower, upper, out, alarm


class SampleHistory:
    """
    The samples of the current record kept for a re-run: stamps, inputs and outputs as arrays.

    A live monitor keeps its record so that a new estimate or setting can run it again from
    its start. Kept as a list of each sample's own arrays this costs about 300 bytes a sample
    (two small numpy arrays and an integer, with their object headers); here the numbers go
    into preallocated arrays grown geometrically (factor 1.5), 8 bytes a number: ``8 (1 + r +
    m)`` bytes a sample plus at most half that in spare capacity.

    Parameters
    ----------
    n_inputs, n_outputs : int
    capacity : int, optional
        Rows allocated at first (and again after :meth:`clear`).

    """

    GROWTH = 1.5

    def __init__(self, n_inputs: int, n_outputs: int, capacity: int = 1024) -> None:
        self.r, self.m = int(n_inputs), int(n_outputs)
        self._capacity0 = max(1, int(capacity))
        self.clear()

    def clear(self) -> None:
        """Forget every sample (a new record) and give back the grown capacity."""
        cap = self._capacity0
        self._t = np.empty(cap, dtype=np.int64)
        self._u = np.empty((cap, self.r))
        self._y = np.empty((cap, self.m))
        self.size = 0

    def append(self, stamp_ns: int, u: npt.ArrayLike, y: npt.ArrayLike) -> None:
        """Add one sample (its stamp, inputs and outputs: NaN where missing)."""
        if self.size == self._t.shape[0]:
            cap = max(int(self.size * self.GROWTH), self.size + 1024)
            for name in ('_t', '_u', '_y'):
                old = getattr(self, name)
                new = np.empty((cap,) + old.shape[1:], dtype=old.dtype)
                new[:self.size] = old[:self.size]
                setattr(self, name, new)
        self._t[self.size] = stamp_ns
        self._u[self.size] = u
        self._y[self.size] = y
        self.size += 1

    def __len__(self) -> int:
        return self.size

    @property
    def t(self) -> np.ndarray:
        """Return the stamps (ns), a view of the samples held."""
        return self._t[:self.size]

    @property
    def u(self) -> np.ndarray:
        """Return the inputs (samples x r), a view."""
        return self._u[:self.size]

    @property
    def y(self) -> np.ndarray:
        """Return the outputs (samples x m), a view."""
        return self._y[:self.size]

    @property
    def nbytes(self) -> int:
        """Return the bytes of the arrays (held and spare)."""
        return int(self._t.nbytes + self._u.nbytes + self._y.nbytes)
