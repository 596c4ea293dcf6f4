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
Process noise learned from the training records (maximum likelihood of the innovations).

An unmeasured disturbance (gusts) enters the model as process noise ``w``::

    x(p+1) = Ad x(p) + Bd u(p) + w(p),   w ~ N(0, diag(W)),   y = C x + D u + v,  v ~ N(0, V)

For a candidate ``W`` the steady-state Kalman predictor gives the innovations
``e(p) = y(p) - yhat(p)`` with covariance ``S = C P C^T + V`` (``P`` the Riccati solution).
Their negative log-likelihood per sample,

    l(W) = mean_p [ log det S + e(p)^T S^-1 e(p) ],

is minimised over ``log W_i`` (one variance per state, per sample, in the state's unit squared)
with the sensor noise ``V`` fixed: the one thing the user knows. The samples of a record's start
where the predictor has not converged are left out. Without disturbance, what the learned ``W``
holds is the part of the model error that looks like process noise to the predictor.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from .errors import DataError, ModelError
from .model import Discretization, LinearModel
from .observer import ObserverSettings
from .records import Record
from .sensitivity import sensitivities

#: decades searched for the common scale before the per-state refinement
SCALE_DECADES = tuple(range(-10, 3))
#: per-state bounds around the best common scale, in decades either side
SPAN_DECADES = 8.0
#: a learned variance this close (decades) to its bound is reported as at the bound
AT_BOUND_DECADES = 0.05
#: skipped samples at a record's start: at least this fraction of the predictor's settling
MIN_SKIP = 20


@dataclass(frozen=True)
class ProcessNoiseFit:
    """
    Process noise learned from records.

    Attributes
    ----------
    W : ndarray (n,)
        Variance per state per sample, in the state's unit squared.
    nll : float
        Negative log-likelihood per innovation sample at ``W``.
    innovation_sd : ndarray (m,)
        Standard deviation of the innovations per output predicted at ``W`` (sqrt diag S).
    evaluations : int
        Likelihood evaluations.
    converged : bool
        The optimiser's own verdict.
    at_bound : tuple of str
        States whose variance ended at a bound of the search (the data say only that it is
        at most, or at least, that value).
    samples : int
        Innovation samples used.

    """

    W: np.ndarray
    nll: float
    innovation_sd: np.ndarray
    evaluations: int
    converged: bool
    at_bound: tuple[str, ...]
    samples: int

    def settings(self, base: ObserverSettings) -> ObserverSettings:
        """Observer settings of ``base`` with this process noise (per state)."""
        return ObserverSettings(kind='kalman', sensor_noise=base.sensor_noise,
                                process_noise=1.0,
                                process_scale=tuple(float(w) for w in self.W))


def _sensor_sigma(model: LinearModel) -> np.ndarray:
    obs = model.observer
    if obs is None or obs.kind != 'kalman':
        raise ModelError(f'model {model.name!r}: learning the process noise needs an observer '
                         'of kind kalman (observer: {kind: kalman, sensor_noise: ...})')
    sigma = obs.sensor_sigma(model.noise)
    bad = [o for o, s in zip(model.outputs, sigma) if not (math.isfinite(s) and s > 0)]
    if bad:
        raise ModelError(f'model {model.name!r}: the sensor noise of {bad} is missing or <= 0: '
                         'give observer.sensor_noise (sigma per output, > 0) for every output')
    return sigma


def _predictor(Ad: np.ndarray, C: np.ndarray, W: np.ndarray, V: np.ndarray):
    import scipy.linalg

    P = scipy.linalg.solve_discrete_are(Ad.T, C.T, np.diag(W), V)
    S = C @ P @ C.T + V
    L = Ad @ P @ C.T @ np.linalg.inv(S)
    if not np.all(np.isfinite(L)):
        raise np.linalg.LinAlgError('gain not finite')
    M = Ad - L @ C
    rho = float(np.max(np.abs(np.linalg.eigvals(M))))
    if not rho < 1.0:
        raise np.linalg.LinAlgError('predictor not stable')
    return L, S, rho


def _skip(rho: float, N: int) -> int:
    # samples until the predictor's slowest mode has decayed to e^-5 of its start
    if rho <= 0.0:
        return MIN_SKIP
    k = 5.0 / max(-math.log(rho), 1e-12)
    return int(min(max(MIN_SKIP, math.ceil(k)), N // 2))


def _state_scale(bare: LinearModel, disc: Discretization, records: Sequence[Record],
                 x0s: Sequence[npt.ArrayLike | None]) -> np.ndarray:
    """Return each state's variance in the records' open-loop responses (1 where none)."""
    resp = []
    for r, x0 in zip(records, x0s):
        s = sensitivities(bare, r.u, x0, 1, disc, rapid=False)
        resp.append(np.nanvar(s.x, axis=0))
    scale = np.mean(resp, axis=0)
    return np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)


def _most_likely(evaluate: Callable[[np.ndarray], float], base: np.ndarray
                 ) -> tuple[np.ndarray, float, bool, list[tuple[float, float]]]:
    """
    Return the log process noise of least ``evaluate``, its value, converged, the bounds.

    The best common factor of ``base`` over :data:`SCALE_DECADES`, then L-BFGS-B within
    :data:`SPAN_DECADES` of it (kept only if better).
    """
    grid = [(evaluate(base + d * math.log(10.0)), d) for d in SCALE_DECADES]
    best_val, best_d = min(grid)
    if not math.isfinite(best_val):
        raise DataError('no process noise gives a stable predictor on these records: check '
                        'that the outputs detect every unstable mode of the model')
    from scipy.optimize import minimize

    start = base + best_d * math.log(10.0)
    span = SPAN_DECADES * math.log(10.0)
    bounds = [(s - span, s + span) for s in start]
    res = minimize(evaluate, start, method='L-BFGS-B', bounds=bounds,
                   options={'maxiter': 200})
    logw = np.asarray(res.x) if res.fun <= best_val else start
    return logw, float(min(res.fun, best_val)), bool(res.success), bounds


def _at_bound(states: Sequence[str], logw: np.ndarray, bounds: list[tuple[float, float]]
              ) -> tuple[str, ...]:
    """Return the states whose learned log noise ends near a bound of the search."""
    edge = AT_BOUND_DECADES * math.log(10.0)
    return tuple(states[i] for i in range(len(states))
                 if logw[i] - bounds[i][0] < edge or bounds[i][1] - logw[i] < edge)


class _InnovationLikelihood:
    """The records' innovations' mean negative log-likelihood under a process noise."""

    def __init__(self, bare: LinearModel, disc: Discretization, C: np.ndarray, V: np.ndarray,
                 records: Sequence[Record], x0s: Sequence[npt.ArrayLike | None]) -> None:
        self.bare, self.disc, self.C, self.V = bare, disc, C, V
        self.records, self.x0s = records, x0s
        self.evaluations = 0

    def __call__(self, logw: np.ndarray) -> float:
        """Return the mean over the samples for the process noise ``exp(logw)`` per state."""
        self.evaluations += 1
        W = np.exp(logw)
        try:
            L, S, rho = _predictor(self.disc.Ad, self.C, W, self.V)
        except (np.linalg.LinAlgError, ValueError):
            return math.inf
        Si = np.linalg.inv(S)
        logdet = float(np.linalg.slogdet(S)[1])
        tot, cnt = 0.0, 0
        for r, x0 in zip(self.records, self.x0s):
            sens = sensitivities(self.bare, r.u, x0, 1, self.disc, y=r.y, gain=L, rapid=False)
            e = (r.y - sens.yn)[_skip(rho, r.N):]
            e = e[~np.isnan(e).any(axis=1)]
            tot += float(np.einsum('pi,ij,pj->', e, Si, e)) + logdet * e.shape[0]
            cnt += e.shape[0]
        return tot / cnt if cnt else math.inf


def learn_process_noise(model: LinearModel, records: Sequence[Record],
                        x0s: Sequence[npt.ArrayLike | None] | None = None) -> ProcessNoiseFit:
    """
    Learn the process noise per state from the records' innovations (maximum likelihood).

    Parameters
    ----------
    model : LinearModel
        The model with an observer of kind ``kalman`` whose sensor noise is known (the
        ``observer.sensor_noise`` sigmas, or a third of the noise allowance).
    records : sequence of Record
        Training records.
    x0s : sequence, optional
        Initial state of each record (default ``model.x0``).

    Returns
    -------
    ProcessNoiseFit

    Raises
    ------
    ModelError
        No kalman observer, or a sensor sigma missing or <= 0.
    DataError
        No record, or too few samples to learn from.

    Examples
    --------
    >>> import numpy as np
    >>> from modelerr_ros.core.model import model_from_dict
    >>> from modelerr_ros.core.records import make_record
    >>> m = model_from_dict({'name': 'lag', 'dt': 1.0, 'time_domain': 'discrete',
    ...     'states': ['x'], 'inputs': ['u'], 'outputs': ['y'], 'A': [[0.9]], 'B': [[1.0]],
    ...     'C': [[1.0]], 'observer': {'kind': 'kalman', 'sensor_noise': {'y': 0.1},
    ...     'process_noise': 1.0}})
    >>> rng = np.random.default_rng(0)
    >>> x, ys = 0.0, []
    >>> for p in range(4000):
    ...     ys.append(x + 0.1 * rng.normal())
    ...     x = 0.9 * x + 0.2 * rng.normal()
    >>> rec = make_record(m, np.arange(4000.0), np.zeros((4000, 1)), np.array(ys)[:, None])
    >>> fit = learn_process_noise(m, [rec])
    >>> bool(abs(fit.W[0] / 0.04 - 1) < 0.2)
    True

    """
    if not records:
        raise DataError('learning the process noise needs at least one record')
    sigma = _sensor_sigma(model)
    V = np.diag(sigma ** 2)
    disc = model.discretize()
    Ad, C = disc.Ad, np.asarray(model.C, dtype=float)
    n = model.n
    x0s = [None] * len(records) if x0s is None else list(x0s)
    bare = model.without_observer()
    total = sum(r.N for r in records)
    if total < 10 * (n + 1):
        raise DataError(f'learning the process noise needs at least {10 * (n + 1)} samples; '
                        f'the records have {total}')
    # a scale per state from its open-loop response, so that one common factor is a sensible
    # start whatever the units of the states
    scale = _state_scale(bare, disc, records, x0s)
    evaluate = _InnovationLikelihood(bare, disc, C, V, records, x0s)
    logw, nll, converged, bounds = _most_likely(evaluate, np.log(scale))
    W = np.exp(logw)
    L, S, rho = _predictor(Ad, C, W, V)
    at_bound = _at_bound(model.states, logw, bounds)
    used = sum(r.N - _skip(rho, r.N) for r in records)
    return ProcessNoiseFit(W=W, nll=nll,
                           innovation_sd=np.sqrt(np.diag(S)), evaluations=evaluate.evaluations,
                           converged=converged, at_bound=at_bound, samples=int(used))


# --------------------------------------------------------------------- the disturbance model
#: the local disturbance scale: a trailing window of this many seconds ...
SCALE_WINDOW_S = 20.0
#: ... that ends this many seconds before the sample (so a failure's first seconds do not
#: raise the scale that is to detect them)
SCALE_LAG_S = 3.0
#: the scale is known once this many seconds of innovations are in its window
SCALE_MIN_S = 5.0
#: the window test fits each entry's change over this many seconds
TEST_WINDOW_S = 30.0
#: a sample is disturbed when an output's local scale exceeds this factor times its calm one
DISTURBED_FACTOR = 2.0
#: a disturbed sample's interval adds this many local scales (the gusts' part of the residual)
DISTURBED_Z = 5.0
#: 1 / Phi^-1(3/4): a normal variable's standard deviation from the median of its magnitude
MAD_TO_SD = 1.482602218505602


#: the keys an estimate's disturbance block must have
_REQUIRED = ('calm_sd', 'lag_samples', 'scale_window_samples', 'scale_min_samples',
             'test_window_samples', 'disturbed_factor', 'disturbed_z', 'margin')
#: a window-test limit is never below this (an entry without effect has scores of 0 only)
LIMIT_FLOOR = 1e-12


@dataclass(frozen=True)
class DisturbanceModel:
    """
    Where the disturbance goes: a local scale per output, disturbed samples, the window test.

    Attributes
    ----------
    calm_sd : ndarray (m,)
        Innovation standard deviation per output of the calmest training record (robust: from
        the median magnitude); the local scale never goes below it.
    lag, width, min_samples : int
        The local scale of sample ``p`` is the robust standard deviation of the innovations in
        ``[p - lag - width, p - lag)`` (at least ``min_samples`` of them; unknown before).
    window : int
        Samples of the window test.
    factor : float
        Disturbed: an output's local scale above ``factor * calm_sd`` (or not known yet).
    z : float
        A disturbed sample's interval adds ``z`` local scales.
    limits_calm, limits_disturbed : ndarray (Q,) or None
        Largest window score per entry on the training records, in windows mostly calm and
        mostly disturbed (None until calibrated).
    margin : float
        Factor on the calm limits: the largest leave-one-record-out ratio of the calm windows.
    folds : tuple of float
        That ratio per training record.
    disturbed_fraction : tuple of float
        Fraction of each training record's samples that were disturbed (no LP rows).
    margin_disturbed : float
        Factor on the disturbed limits, from the ratios of a stretch's disturbed windows to
        those of every other stretch (each record's disturbed windows cut into halves in time,
        so that one turbulent record still gives two), at least ``margin``.
    folds_disturbed : tuple of float
        That ratio per stretch.
    risk_calm, risk_disturbed : float
        The false-alarm risk per record each margin is set for (nan: not stated, the largest
        ratio: an estimate made before margins were set for a risk).
    extrapolated_calm, extrapolated_disturbed : bool
        True when the folds were too few for that risk and the margin comes from the
        exponential tail of :mod:`modelerr_ros.core.risk` (a model's statement, not a bound).

    """

    calm_sd: np.ndarray
    lag: int
    width: int
    min_samples: int
    window: int
    factor: float = DISTURBED_FACTOR
    z: float = DISTURBED_Z
    limits_calm: np.ndarray | None = None
    limits_disturbed: np.ndarray | None = None
    margin: float = 1.0
    folds: tuple[float, ...] = ()
    disturbed_fraction: tuple[float, ...] = ()
    margin_disturbed: float = 1.0
    folds_disturbed: tuple[float, ...] = ()
    risk_calm: float = math.nan
    risk_disturbed: float = math.nan
    extrapolated_calm: bool = False
    extrapolated_disturbed: bool = False

    @classmethod
    def for_dt(cls, dt: float, calm_sd: npt.ArrayLike) -> 'DisturbanceModel':
        """Return the default windows for a sampling period ``dt`` (seconds)."""
        def n(s: float) -> int:
            return max(1, int(round(s / dt)))
        return cls(calm_sd=np.asarray(calm_sd, dtype=float), lag=n(SCALE_LAG_S),
                   width=n(SCALE_WINDOW_S), min_samples=n(SCALE_MIN_S), window=n(TEST_WINDOW_S))

    @property
    def calibrated(self) -> bool:
        """Tell whether the window test has its limits."""
        return self.limits_calm is not None

    def _limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the calm and the disturbed limits (both set or both None)."""
        if self.limits_calm is None or self.limits_disturbed is None:
            raise ValueError('the window test is not calibrated')
        return self.limits_calm, self.limits_disturbed

    def to_dict(self, outputs: Sequence[str], entries: Sequence[str]) -> dict:
        """Return the JSON form."""
        d = {'calm_sd': dict(zip(outputs, map(float, self.calm_sd))), 'lag_samples': self.lag,
             'scale_window_samples': self.width, 'scale_min_samples': self.min_samples,
             'test_window_samples': self.window, 'disturbed_factor': self.factor,
             'disturbed_z': self.z, 'margin': self.margin, 'folds': _ratios(self.folds),
             'disturbed_fraction': list(self.disturbed_fraction),
             'margin_disturbed': self.margin_disturbed,
             'folds_disturbed': _ratios(self.folds_disturbed)}
        for kind in ('calm', 'disturbed'):
            risk = getattr(self, f'risk_{kind}')
            if math.isfinite(risk):
                d[f'risk_{kind}'] = risk
                d[f'extrapolated_{kind}'] = getattr(self, f'extrapolated_{kind}')
        if self.calibrated:
            calm, disturbed = self._limits()
            d['limits_calm'] = dict(zip(entries, map(float, calm)))
            d['limits_disturbed'] = dict(zip(entries, map(float, disturbed)))
        return d

    @classmethod
    def from_dict(cls, d: Mapping, outputs: Sequence[str], entries: Sequence[str],
                  source: str = 'estimate') -> 'DisturbanceModel':
        """Rebuild from :meth:`to_dict` (raises ValueError, KeyError or TypeError)."""
        if not isinstance(d, Mapping):
            raise ValueError(f'{source}: disturbance must be a mapping of keys, not '
                             f'{type(d).__name__}')
        missing = sorted(set(_REQUIRED) - set(d))
        if missing:
            raise ValueError(f'{source}: disturbance has no {missing}: write the estimate again '
                             'with modelerr estimate')
        if d.get('limits_calm') is None or d.get('limits_disturbed') is None:
            raise ValueError(f'{source}: disturbance.limits_calm and limits_disturbed are '
                             'needed (the window test): write the estimate again with modelerr '
                             'estimate')

        def num(v, what: str, positive: bool = False) -> float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f'{source}: disturbance.{what} must be a number')
            f = float(v)
            if not math.isfinite(f) or f < 0 or (positive and f <= 0):
                raise ValueError(f'{source}: disturbance.{what} must be finite and '
                                 f'{"> 0" if positive else ">= 0"}')
            return f

        def whole(v, what: str) -> int:
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f'{source}: disturbance.{what} must be a whole number >= 1')
            return int(v)

        def per(key: str, names: Sequence[str], positive: bool = False) -> np.ndarray:
            raw = d[key]
            if not isinstance(raw, Mapping) or set(raw) != set(names):
                raise ValueError(f'{source}: disturbance.{key} must give a value for each of '
                                 f'{list(names)}')
            return np.array([num(raw[k], f'{key}[{k}]', positive) for k in names])
        cal = d.get('limits_calm') is not None
        return cls(calm_sd=per('calm_sd', outputs, True), lag=whole(d['lag_samples'], 'lag'),
                   width=whole(d['scale_window_samples'], 'scale_window_samples'),
                   min_samples=whole(d['scale_min_samples'], 'scale_min_samples'),
                   window=whole(d['test_window_samples'], 'test_window_samples'),
                   factor=num(d['disturbed_factor'], 'disturbed_factor', True),
                   z=num(d['disturbed_z'], 'disturbed_z'),
                   limits_calm=per('limits_calm', entries, True) if cal else None,
                   limits_disturbed=per('limits_disturbed', entries, True) if cal else None,
                   margin=num(d['margin'], 'margin', True),
                   folds=tuple(math.inf if v is None else num(v, 'folds')
                               for v in d.get('folds', ())),
                   disturbed_fraction=tuple(num(v, 'disturbed_fraction')
                                            for v in d.get('disturbed_fraction', ())),
                   margin_disturbed=num(d.get('margin_disturbed', 1.0), 'margin_disturbed',
                                        True),
                   folds_disturbed=tuple(math.inf if v is None else num(v, 'folds_disturbed')
                                         for v in d.get('folds_disturbed', ())),
                   **_read_risks(d, source))

    # ------------------------------------------------------------------ per record
    def scale(self, e: np.ndarray, start: int = 0) -> np.ndarray:
        """
        Return the local disturbance scale per sample and output (NaN: not known yet).

        ``e`` (N, m) innovations; samples before ``start`` (the predictor's settling) are not
        used. The scale is causal: sample ``p`` uses innovations before ``p - lag`` only. The
        median of a window is its middle value (the upper one of an even count), times
        :data:`MAD_TO_SD`.
        """
        from scipy.ndimage import median_filter

        e = np.asarray(e, dtype=float)
        N, m = e.shape
        out = np.full((N, m), np.nan)
        a = np.abs(e[start:])
        a = np.where(np.isnan(a), 0.0, a)
        M = a.shape[0]
        if M == 0:
            return out
        w = self.width
        med = np.empty_like(a)
        for o in range(m):
            med[:, o] = median_filter(a[:, o], size=w, origin=(w - 1) // 2, mode='nearest')
        for k in range(min(w - 1, M)):          # the window still filling: all so far
            med[k] = np.sort(a[:k + 1], axis=0)[(k + 1) // 2]
        known = np.arange(M) >= self.min_samples - 1
        med[~known] = np.nan
        # sample j (relative) takes the window that ends at j - lag - 1
        j = np.arange(M) - self.lag - 1
        ok = j >= 0
        rel = np.full((M, m), np.nan)
        rel[ok] = med[j[ok]] * MAD_TO_SD
        out[start:] = np.maximum(rel, self.calm_sd)     # NaN (not known yet) stays NaN
        return out

    def assess(self, e: np.ndarray, settle: int = 0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Return the local scale (N, m), the disturbed samples (N,) and those with no scale yet.

        ``settle``: the predictor's settling samples, which are neither disturbed nor unknown
        (they have no rows and no outside test anyway); their innovations are not used.
        """
        scale = self.scale(e, settle)
        dist = self.disturbed(scale)
        dist[:settle] = False
        unknown = np.isnan(scale).any(axis=1)
        unknown[:settle] = False
        return scale, dist, unknown

    def gust_part(self, scale: np.ndarray, disturbed: npt.ArrayLike, unknown: npt.ArrayLike
                  ) -> np.ndarray:
        """
        Return what the disturbance adds to the half-widths (..., m): ``z`` local scales.

        On disturbed samples whose scale is known; 0 elsewhere (a sample whose scale is not
        known yet has no outside test). ``scale``, ``disturbed``, ``unknown`` as
        :meth:`assess` gives them, for a record or one sample.
        """
        on = np.asarray(disturbed, dtype=bool) & ~np.asarray(unknown, dtype=bool)
        return np.where(on[..., None], self.z * scale, 0.0)

    def disturbed(self, scale: np.ndarray) -> np.ndarray:
        """
        Return the disturbed samples (N,): a scale above ``factor * calm_sd``, or unknown.

        A sample stays disturbed for ``width`` samples after its scale has come down (a lull
        in turbulence still carries the gusts' memory in its residual). Causal.
        """
        with np.errstate(invalid='ignore'):
            raw = ~np.all(scale <= self.factor * self.calm_sd, axis=1)
        c = np.concatenate([[0], np.cumsum(raw)])
        idx = np.arange(raw.shape[0])
        lo = np.maximum(idx - self.width, 0)
        return (c[idx + 1] - c[lo]) > 0

    def scores(self, S: np.ndarray, e: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """
        Return each entry's change fitted alone over a window, in standard errors (N, Q).

        With ``g = S_q / scale`` and ``z = e / scale`` per sample and output, the score of
        entry ``q`` at ``p`` is ``sum g z / sqrt(sum g^2)`` over the window ending at ``p``
        (a least-squares change of that entry divided by its standard error under white
        innovations of the local scale); 0 where the window holds an unknown scale.
        """
        with np.errstate(invalid='ignore', divide='ignore'):
            G = S / scale[:, :, None]
            z = e / scale
        bad = ~np.isfinite(z).all(axis=1) | ~np.isfinite(G).all(axis=(1, 2))
        G = np.where(bad[:, None, None], 0.0, G)
        z = np.where(bad[:, None], 0.0, z)
        h = np.einsum('pmq,pm->pq', G, z)
        gg = np.einsum('pmq,pmq->pq', G, G)
        W = self.window
        N = h.shape[0]
        out = np.zeros_like(h)
        if N <= W:
            return out
        ch = np.cumsum(h, axis=0)
        cg = np.cumsum(gg, axis=0)
        cb = np.cumsum(bad.astype(float))
        num = ch[W:] - ch[:-W]
        den = cg[W:] - cg[:-W]
        full = (cb[W:] - cb[:-W]) == 0
        with np.errstate(invalid='ignore', divide='ignore'):
            sc = np.where(den > 0, num / np.sqrt(den), 0.0)
        out[W:] = np.where(full[:, None], sc, 0.0)
        return out

    def disturbed_windows(self, disturbed: np.ndarray) -> np.ndarray:
        """Return the windows (N,), by their last sample, more than half disturbed."""
        W = self.window
        c = np.concatenate([[0.0], np.cumsum(disturbed.astype(float))])
        out = np.zeros(disturbed.shape[0], dtype=bool)
        if disturbed.shape[0] > W:
            out[W:] = (c[W + 1:] - c[1:-W]) > W / 2
        return out

    def limits(self, disturbed_window: npt.ArrayLike) -> np.ndarray:
        """
        Return what the window test compares with (..., Q): a calm or disturbed limit x margin.

        ``disturbed_window``: per window (or one), whether it is mostly disturbed
        (:meth:`disturbed_windows`).
        """
        calm, disturbed = self._limits()
        dw = np.asarray(disturbed_window, dtype=bool)[..., None]
        return np.where(dw, disturbed * self.margin_disturbed, calm * self.margin)

    def window_alarm(self, scores: np.ndarray, disturbed: np.ndarray) -> np.ndarray:
        """Return the samples (N,) where an entry's window score exceeds its limit x margin."""
        return np.any(np.abs(scores) > self.limits(self.disturbed_windows(disturbed)), axis=1)


def _read_risks(d: Mapping, source: str) -> dict:
    """Read the optional ``risk_calm`` / ``risk_disturbed`` and their ``extrapolated_``."""
    out: dict = {}
    for kind in ('calm', 'disturbed'):
        risk, extra = d.get(f'risk_{kind}'), d.get(f'extrapolated_{kind}')
        if risk is None and extra is None:
            continue
        if isinstance(risk, bool) or not isinstance(risk, (int, float)) \
                or not 0.0 < float(risk) < 1.0 or not isinstance(extra, bool):
            raise ValueError(f'{source}: disturbance.risk_{kind} must be a probability in '
                             f'(0, 1) and disturbance.extrapolated_{kind} true or false, both '
                             'or neither: write the estimate again with modelerr estimate')
        out[f'risk_{kind}'], out[f'extrapolated_{kind}'] = float(risk), extra
    return out


def calm_sd(residuals: Sequence[np.ndarray], start: int = 0) -> np.ndarray:
    """
    Return the innovation standard deviation per output of the calmest record (robust).

    ``residuals``: one (N, m) array per record; samples before ``start`` are left out.
    """
    per = []
    for e in residuals:
        a = np.abs(np.asarray(e, dtype=float)[start:])
        per.append(np.nanmedian(a, axis=0) * MAD_TO_SD)
    sd = np.nanmin(np.array(per), axis=0)
    return np.where(np.isfinite(sd) & (sd > 0), sd, np.nan)


def calibrate_window_test(dm: DisturbanceModel, parts: Sequence[tuple[np.ndarray, np.ndarray]],
                          settle: int = 0, alpha: float | None = 0.05) -> DisturbanceModel:
    """
    Return the window test's limits from the training records, and its margins.

    ``parts``: per training record its signed sensitivities ``S`` (N, m, Q) and innovations
    ``e`` (N, m) under the estimate; ``settle``: the predictor's settling samples. The limits
    are the largest score magnitudes per entry over the mostly calm and the mostly disturbed
    windows (the disturbed limit at least the calm one). Each record with calm windows has a
    left-out ratio: its calm maxima over the others' limits (the largest over entries); each
    half in time of a record's disturbed windows the same among the halves. The margins are set
    from those ratios for a false-alarm risk ``alpha`` per record, as the intervals' margin is
    (:func:`modelerr_ros.core.risk.false_alarm_risk`: an order statistic where the ratios
    suffice, else the exponential tail, marked extrapolated), at least 1, and the disturbed
    margin at least the calm one. ``alpha=None``, or fewer than two ratios: the largest ratio.
    """
    calm_max, dist_max, stretches, frac, has_calm = [], [], [], [], []
    Q = parts[0][0].shape[2]
    for S, e in parts:
        sc, dist, _ = dm.assess(e, settle)
        frac.append(float(dist.mean()))
        T = np.abs(dm.scores(S, e, sc))
        dw = dm.disturbed_windows(dist)
        has_calm.append(bool((T[~dw] > 0).any()))     # a calm window with a score
        calm_max.append(T[~dw].max(axis=0) if (~dw).any() else np.zeros(Q))
        dist_max.append(T[dw].max(axis=0) if dw.any() else np.zeros(Q))
        at = np.flatnonzero(dw)
        if at.size >= 2 * dm.window:      # two halves in time, each at least a window long
            half = at[at.size // 2]
            for sel in (dw & (np.arange(dw.size) < half), dw & (np.arange(dw.size) >= half)):
                stretches.append(T[sel].max(axis=0))
    cm, dmx = np.array(calm_max), np.array(dist_max)
    lim_c = np.maximum(cm.max(axis=0), LIMIT_FLOOR)
    lim_d = np.maximum(dmx.max(axis=0), lim_c)
    folds = _leave_one_out(cm) if len(parts) >= 3 else []
    scored = [f for f, c in zip(folds, has_calm) if c]
    margin, risk_c, extra_c = _fold_margin(scored, alpha, 1.0)
    folds_d = _leave_one_out(np.array(stretches)) if len(stretches) >= 2 else []
    margin_d, risk_d, extra_d = _fold_margin(folds_d, alpha, margin)
    return DisturbanceModel(calm_sd=dm.calm_sd, lag=dm.lag, width=dm.width,
                            min_samples=dm.min_samples, window=dm.window, factor=dm.factor,
                            z=dm.z, limits_calm=lim_c, limits_disturbed=lim_d, margin=margin,
                            folds=tuple(folds), disturbed_fraction=tuple(frac),
                            margin_disturbed=margin_d, folds_disturbed=tuple(folds_d),
                            risk_calm=risk_c, risk_disturbed=risk_d,
                            extrapolated_calm=extra_c, extrapolated_disturbed=extra_d)


def _ratios(folds: Sequence[float]) -> list[float | None]:
    """Return left-out ratios for JSON: an infinite one (a score met a limit of 0) as null."""
    return [float(f) if math.isfinite(f) else None for f in folds]


def _fold_margin(folds: Sequence[float], alpha: float | None, floor: float
                 ) -> tuple[float, float, bool]:
    """
    Return a margin from left-out ratios for risk ``alpha``, the risk it carries, extrapolated.

    The finite ratios only (an infinite one meets a limit of 0: no margin covers it); fewer
    than two, or ``alpha`` None: the largest ratio, risk nan. Never below ``floor``.
    """
    from .risk import false_alarm_risk

    finite = [f for f in folds if math.isfinite(f)]
    if alpha is None or len(finite) < 2:
        return max([floor, *finite]), math.nan, False
    risk = false_alarm_risk(finite, alpha)
    return max(floor, risk.margin), risk.per_record, risk.extrapolated


def _leave_one_out(maxima: np.ndarray) -> list[float]:
    """Return per row the largest ratio of its maxima to the largest of the other rows."""
    folds = []
    for i in range(maxima.shape[0]):
        other = np.delete(maxima, i, axis=0).max(axis=0)
        with np.errstate(invalid='ignore', divide='ignore'):
            r = np.where(other > 0, maxima[i] / other, np.where(maxima[i] > 0, np.inf, 0.0))
        folds.append(float(np.max(r)))
    return folds


def with_window_test(est, records: Sequence[Record], alpha: float | None = 0.05):
    """
    Return ``est`` with its window test calibrated on its training ``records``.

    ``est`` is an estimate made with ``EstimateOptions(disturbance=True)``; ``alpha``: the
    false-alarm risk per record the margins are set for (:func:`calibrate_window_test`).
    """
    from dataclasses import replace

    from .rmi import record_sensitivities

    if est.disturbance is None:
        raise ValueError('the estimate has no disturbance model: make it with '
                         'EstimateOptions(disturbance=True)')
    parts = []
    for r in records:
        s = record_sensitivities(est, r)
        parts.append((s.S, np.subtract(r.y, s.yn)))
    dm = calibrate_window_test(est.disturbance, parts, est.settle, alpha)
    return replace(est, disturbance=dm)


def window_test_ratio(est, record: Record) -> np.ndarray:
    """
    Return each entry's window score over its limit, per sample (N, Q): the window test's view.

    The score of :meth:`DisturbanceModel.scores` (absolute) divided by the limit the window
    test applies at that sample (the calm or the disturbed limit times its margin, as in
    :meth:`DisturbanceModel.window_alarm`): above 1 the window test alarms. 0 where there is no
    score (the settling, a window with an unknown local scale); inf where a limit of 0 meets a
    score. The record's intervals (:func:`~modelerr_ros.core.rmi.intervals`) fold these alarms
    into theirs; this gives the margin of each entry, e.g. for a figure.

    Parameters
    ----------
    est : Estimate
        With a calibrated window test (``process_noise: learn``).
    record : Record
        Any record of the model.

    """
    from .rmi import record_sensitivities

    dm = est.disturbance
    if dm is None or not dm.calibrated:
        raise ValueError('the estimate has no calibrated window test: make it with '
                         'learned_estimate (model file: process_noise: learn)')
    sens = record_sensitivities(est, record)
    e = np.subtract(record.y, sens.yn)
    scale, dist, _ = dm.assess(e, est.settle)      # as the intervals do
    score = np.abs(dm.scores(sens.S, e, scale))
    lim = dm.limits(dm.disturbed_windows(dist))
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(lim > 0, score / np.where(lim > 0, lim, 1.0),
                        np.where(score > 0, np.inf, 0.0))


def learned_estimate(model: LinearModel, records: Sequence[Record], options=None,
                     x0s: Sequence[npt.ArrayLike | None] | None = None,
                     warmups: Sequence[int] | None = None):
    """
    Estimate with the disturbance learned: the process noise, disturbed samples, window test.

    The process noise is learned from the records' innovations (:func:`learn_process_noise`),
    the estimate is made with the disturbed samples left out of the LP
    (``EstimateOptions(disturbance=True)``), and the window test is calibrated on the records.
    What ``modelerr estimate`` and the estimator node do for a model file with
    ``process_noise: learn``. ``x0s`` and ``warmups`` as for
    :func:`modelerr_ros.core.solver.estimate`.

    Returns
    -------
    estimate : Estimate
    fit : ProcessNoiseFit

    """
    from dataclasses import replace

    from .solver import estimate, EstimateOptions

    fit = learn_process_noise(model, records, x0s)
    assert model.observer is not None  # learn_process_noise refuses a model without one
    learned = model.with_observer(fit.settings(model.observer))
    opts = replace(options or EstimateOptions(), disturbance=True)
    starts = None if x0s is None else [None if x is None else np.asarray(x, dtype=float)
                                       for x in x0s]
    est = estimate(learned, records, opts, x0s=starts, warmups=warmups)
    return with_window_test(est, records, opts.false_alarm_risk), fit


class DisturbanceMonitor:
    """
    The disturbance model sample by sample: local scale, disturbed, window alarm.

    Bounded memory (the scale's lag and window, the test window); the same numbers as
    :meth:`DisturbanceModel.assess`, :meth:`DisturbanceModel.scores` and
    :meth:`DisturbanceModel.window_alarm` on the whole record.
    """

    def __init__(self, dm: DisturbanceModel, settle: int = 0) -> None:
        if not dm.calibrated:
            raise ValueError('the window test is not calibrated')
        self.dm = dm
        self.settle = int(settle)
        self.p = 0                      # samples seen
        self.a: list[np.ndarray] = []  # |e| since the settling, the last lag + width
        self.seen = 0                   # samples since the settling
        self.last_raw = -10 ** 12       # the last raw-disturbed sample
        W = dm.window
        Q = dm._limits()[0].size
        self.h = np.zeros((W, Q))
        self.gg = np.zeros_like(self.h)
        self.bad = np.ones(W, dtype=bool)
        self.dist = np.zeros(W, dtype=bool)
        self.sum_h = np.zeros(Q)
        self.sum_gg = np.zeros_like(self.sum_h)

    def step(self, e: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, bool, bool, bool]:
        """
        Advance by one sample with its innovations ``e`` (m,) and signed sensitivities ``S``.

        Returns
        -------
        scale : ndarray (m,)
        disturbed, unknown, window_alarm : bool

        """
        dm = self.dm
        m = e.shape[0]
        p = self.p
        scale = np.full(m, np.nan)
        if p >= self.settle:
            j = self.seen
            k = j - dm.lag - 1             # the scale window ends at relative sample k
            if k >= dm.min_samples - 1:
                end = len(self.a) - dm.lag  # a holds samples j - len(a) .. j - 1
                lo = max(0, end - min(dm.width, k + 1))
                win = np.sort(np.array(self.a[lo:end]), axis=0)
                scale = np.maximum(win[win.shape[0] // 2] * MAD_TO_SD, dm.calm_sd)
            a = np.abs(np.asarray(e, dtype=float))
            self.a.append(np.where(np.isnan(a), 0.0, a))
            if len(self.a) > dm.lag + dm.width:
                del self.a[0]
            self.seen += 1
        with np.errstate(invalid='ignore'):
            raw = not bool(np.all(scale <= dm.factor * dm.calm_sd))
        if raw:
            self.last_raw = p
        settling = p < self.settle
        disturbed = (p - self.last_raw <= dm.width) and not settling
        unknown = bool(np.isnan(scale).any()) and not settling
        # the window sums
        with np.errstate(invalid='ignore', divide='ignore'):
            G = S / scale[:, None]
            z = e / scale
        bad = not (np.isfinite(z).all() and np.isfinite(G).all())
        if bad:
            h = np.zeros(S.shape[1])
            gg = np.zeros(S.shape[1])
        else:
            h = np.einsum('mq,m->q', G, z)
            gg = np.einsum('mq,mq->q', G, G)
        W = dm.window
        i = p % W
        self.sum_h += h - self.h[i]
        self.sum_gg += gg - self.gg[i]
        self.h[i], self.gg[i], self.bad[i], self.dist[i] = h, gg, bad, disturbed
        alarm = False
        if p >= W and not self.bad.any():
            with np.errstate(invalid='ignore', divide='ignore'):
                sc = np.where(self.sum_gg > 0, self.sum_h / np.sqrt(self.sum_gg), 0.0)
            alarm = bool(np.any(np.abs(sc) > dm.limits(int(self.dist.sum()) > W / 2)))
        self.p += 1
        return scale, disturbed, unknown, alarm
