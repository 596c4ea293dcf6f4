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
One-step predictor with a fixed gain: settings, gain, noise allowance, settling.

With an observer the nominal model runs as a one-step predictor corrected by the measured
outputs through a fixed gain ``L`` (n x m)::

    xhat(p+1) = Ad xhat(p) + Bd u(p) + L (y(p) - C xhat(p) - D u(p))
    yhat(p)   = C xhat(p) + D u(p)          (measurements up to p-1 only)

``L`` is either given (``kind: gain``) or the steady-state Kalman predictor gain of the model
(``kind: kalman``): with ``P`` the stabilising solution of the discrete Riccati equation for
process-noise covariance ``W`` (per state per sample) and sensor-noise covariance ``V``,
``L = Ad P C^T (C P C^T + V)^-1``. The memory of the residual is that of ``M = Ad - L C``.

Measurement noise enters the prediction through ``L``: a noise ``|n_o(p)| <= nu_o`` moves
``yhat_o(p)`` by at most ``sum_j sum_o' |C M^j L|_oo' nu_o'``, so the allowance of output ``o``
becomes ``nu_o + sum_j sum_o' |C M^j L|_oo' nu_o'``. ``L = 0`` gives ``nu`` (the paper).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
from typing import Any, Mapping

import numpy as np
import numpy.typing as npt

from .errors import ModelError
from .fileio import number_hint

KINDS = ('kalman', 'gain')
#: the ``process_noise`` value that asks for the process noise to be learned from the records
LEARN = 'learn'
OBSERVER_KEYS = {'kind', 'sensor_noise', 'process_noise', 'process_scale', 'L'}
#: time constants of the predictor's output response masked at a record's start
SETTLE_TIME_CONSTANTS = 5.0
#: the masked start ends when the innovation response has decayed to this fraction of its peak
SETTLE_FRACTION = math.exp(-SETTLE_TIME_CONSTANTS)
#: terms of sum_j |C M^j L| summed exactly (at most); the rest is bounded by the eigenvalues
MAX_TERMS = 2_000
#: exact summation stops once a term's largest entry is below this fraction of the sum
TAIL_START = 1e-6


@dataclass(frozen=True)
class ObserverSettings:
    """
    The model file's ``observer`` key, resolved.

    Attributes
    ----------
    kind : str
        ``'kalman'`` or ``'gain'``.
    sensor_noise : tuple of float or None
        Sensor-noise standard deviation per output (kalman; None: the noise allowance / 3).
    process_noise : float
        Process-noise variance per sample (kalman), multiplied by ``process_scale``.
    process_scale : tuple of float
        Per-state factor of ``process_noise`` (kalman).
    L : ndarray or None
        The explicit gain (kind ``gain``), shape (n, m).
    learn : bool
        ``process_noise: learn``: the process noise is to be learned from the training records
        (:func:`modelerr_ros.core.disturbance.learn_process_noise`) before a gain exists.

    """

    kind: str = 'kalman'
    sensor_noise: tuple[float, ...] | None = None
    process_noise: float = 1.0
    process_scale: tuple[float, ...] = ()
    L: np.ndarray | None = None
    learn: bool = False

    def sensor_sigma(self, noise: npt.ArrayLike) -> np.ndarray:
        """Sensor-noise sigma per output: ``sensor_noise``, else the noise allowance / 3."""
        return (np.asarray(noise, dtype=float) / 3.0 if self.sensor_noise is None
                else np.array(self.sensor_noise, dtype=float))

    def with_process_noise(self, value: float) -> 'ObserverSettings':
        """Copy with another process-noise scale (kalman)."""
        return replace(self, process_noise=float(value))

    def to_dict(self, states: tuple[str, ...], outputs: tuple[str, ...]) -> dict[str, Any]:
        """Return the model-file form."""
        if self.kind == 'gain':
            return {'kind': 'gain', 'L': np.asarray(self.L).tolist()}
        d: dict[str, Any]
        if self.learn:
            d = {'kind': 'kalman', 'process_noise': LEARN}
        else:
            d = {'kind': 'kalman', 'process_noise': self.process_noise,
                 'process_scale': dict(zip(states, self.process_scale))}
        if self.sensor_noise is not None:
            d['sensor_noise'] = dict(zip(outputs, self.sensor_noise))
        return d


@dataclass(frozen=True)
class ObserverInfo:
    """
    The predictor an estimate was made with (stored in the estimate JSON).

    Attributes
    ----------
    kind : str
    settings : dict
        The model-file form of the settings.
    L : ndarray (n, m)
        The gain used (computed from the corrected model for kind ``kalman``).
    allowance : ndarray (m,)
        Noise allowance per output, ``nu_o + sum_j sum_o' |C M^j L|_oo' nu_o'``.
    settle : int
        Samples at a record's start that give no rows and no alarm test.

    """

    kind: str
    settings: Mapping[str, Any]
    L: np.ndarray
    allowance: np.ndarray
    settle: int

    def to_dict(self, outputs: tuple[str, ...]) -> dict[str, Any]:
        """JSON-ready form."""
        return {'kind': self.kind, 'settings': dict(self.settings), 'L': self.L.tolist(),
                'noise_allowance': {o: float(v) for o, v in zip(outputs, self.allowance)},
                'settle_samples': int(self.settle)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], n: int, m: int, outputs: tuple[str, ...],
                  source: str = 'estimate') -> 'ObserverInfo':
        """Rebuild from :meth:`to_dict` output (the gain is used as stored)."""
        L = np.array(d['L'], dtype=float).reshape(n, m) if np.size(d['L']) == n * m else None
        if L is None:
            raise ModelError(f'{source}: observer.L has {np.size(d["L"])} values, expected '
                             f'{n} x {m}; write the estimate again')
        if not np.all(np.isfinite(L)):
            raise ModelError(f'{source}: observer.L is not finite; write the estimate again')
        allowance = np.array([float(d['noise_allowance'][o]) for o in outputs])
        if not np.all(np.isfinite(allowance)) or np.any(allowance < 0):
            raise ModelError(f'{source}: observer.noise_allowance must be finite and >= 0; '
                             'write the estimate again')
        settle = d['settle_samples']
        if isinstance(settle, bool) or not isinstance(settle, int) or settle < 0:
            raise ModelError(f'{source}: observer.settle_samples {settle!r} must be a whole '
                             'number >= 0; write the estimate again')
        L.setflags(write=False)
        allowance.setflags(write=False)
        return cls(kind=str(d['kind']), settings=dict(d.get('settings', {})), L=L,
                   allowance=allowance, settle=settle)


# --------------------------------------------------------------------- parsing
def _nonneg(value: Any, where: str, bound: str = '>= 0') -> float:
    """Read a finite value >= 0; ``bound`` is what the messages ask for (0 is checked later)."""
    if isinstance(value, (str, bool)):     # "0.02" or yes: a number written as text
        raise ModelError(f'{where} = {value!r} is not a number{number_hint(value)}: give a '
                         f'finite value {bound} (unquoted)')
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ModelError(f'{where} = {value!r} is not a number: give a finite value {bound}') \
            from None
    if not (math.isfinite(v) and v >= 0):
        raise ModelError(f'{where} = {value!r} must be finite and {bound}')
    return v


def _per_name(raw: Any, names: tuple[str, ...], what: str, where: str, default: float,
              bound: str = '>= 0') -> tuple[float, ...]:
    """Read one value per name: a mapping, a list in the names' order, or one for all."""
    if isinstance(raw, Mapping):
        out = [default] * len(names)
        for key, val in raw.items():
            if key not in names:
                raise ModelError(f'{where}: {key!r} is not a{"n" if what[0] in "aeiou" else ""} '
                                 f'{what}; {what}s are {list(names)}')
            out[names.index(key)] = _nonneg(val, f'{where}[{key}]', bound)
        return tuple(out)
    if isinstance(raw, (list, tuple)):
        if len(raw) != len(names):
            raise ModelError(f'{where} has {len(raw)} values, expected one per {what} '
                             f'({len(names)}): or map {what} names to values')
        return tuple(_nonneg(v, f'{where}[{k}]', bound) for k, v in enumerate(raw))
    v = _nonneg(raw, where, bound)
    return (v,) * len(names)


def _gain_observer(raw: Mapping[str, Any], n: int, m: int) -> ObserverSettings:
    """Read an observer of kind gain: its L, (n, m)."""
    extra = set(raw) - {'kind', 'L'}
    if extra:
        raise ModelError(f'observer kind gain takes only L; remove {sorted(extra)}')
    if raw.get('L') is None:
        raise ModelError(f'observer kind gain needs L: a nested list of shape ({n}, {m}) '
                         '(states x outputs)')
    try:
        L = np.array(raw['L'], dtype=float)
    except (TypeError, ValueError):
        raise ModelError(f'observer.L must be a numeric nested list of shape ({n}, {m}) '
                         '(states x outputs)') from None
    if L.ndim == 1 and m == 1 and L.size == n:
        L = L.reshape(n, 1)
    if L.shape != (n, m):
        raise ModelError(f'observer.L has shape {L.shape}, expected ({n}, {m}) (one row '
                         'per state, one column per output)')
    if not np.all(np.isfinite(L)):
        raise ModelError('observer.L is not finite: give finite numbers')
    L.setflags(write=False)
    return ObserverSettings(kind='gain', L=L)


def _learned_observer(raw: Mapping[str, Any], sensor: Any, outputs: tuple[str, ...],
                      scale: tuple[float, ...], absent: bool = False) -> ObserverSettings:
    """
    Read a kalman observer whose process noise is learned (sensor sigmas all > 0).

    ``absent``: the model file gives no process_noise (learned by default).
    """
    if raw.get('process_scale') is not None:
        raise ModelError('observer: process_noise: learn learns a variance per state; '
                         'remove process_scale')
    if sensor is None:
        why = ('without observer.process_noise the process noise is learned, and that needs'
               if absent else 'observer: process_noise: learn needs')
        raise ModelError(f'{why} observer.sensor_noise (the sensor sigma of every output, '
                         '> 0): the process noise is learned against it; or give a fixed '
                         'observer.process_noise')
    bad = [o for o, v in zip(outputs, sensor) if not v > 0]
    if bad:
        raise ModelError(f'observer.sensor_noise of {bad} must be > 0 to learn the process '
                         'noise: give each sensor its standard deviation')

    return ObserverSettings(kind='kalman', sensor_noise=sensor, process_noise=math.nan,
                            process_scale=scale, learn=True)


def _process_noise(raw: Mapping[str, Any], pn: Any, states: tuple[str, ...]
                   ) -> tuple[float, Any]:
    """Read a kalman observer's process noise: one variance and its scale per state."""
    scale: Any = (1.0,) * len(states)
    if isinstance(pn, (Mapping, list, tuple)):
        if raw.get('process_scale') is not None:
            raise ModelError('observer: give process_noise per state or process_noise (one '
                             'number) with process_scale, not both per state')
        scale = _per_name(pn, states, 'state', 'observer.process_noise', 0.0)
        pn = 1.0
    else:
        if isinstance(pn, str):
            raise ModelError(f'observer.process_noise = {pn!r} is not a number: give a variance '
                             f'>= 0, one per state, or {LEARN!r} to learn it from the records')
        pn = _nonneg(pn, 'observer.process_noise')
        if raw.get('process_scale') is not None:
            scale = _per_name(raw['process_scale'], states, 'state', 'observer.process_scale',
                              1.0)
    return pn, scale


def parse_observer(raw: Any, states: tuple[str, ...], outputs: tuple[str, ...]
                   ) -> ObserverSettings | None:
    """Resolve the model file's ``observer`` key (None or absent: open loop)."""
    if raw is None:
        return None
    if not isinstance(raw, Mapping):
        raise ModelError("model key 'observer' must be a mapping (kind: kalman with "
                         'sensor_noise and process_noise, or kind: gain with L)')
    unknown = set(raw) - OBSERVER_KEYS
    if unknown:
        raise ModelError(f'observer has unknown key(s) {sorted(unknown)}: allowed are '
                         f'{sorted(OBSERVER_KEYS)}')
    kind = str(raw.get('kind', 'kalman'))
    if kind not in KINDS:
        raise ModelError(f'observer.kind {kind!r} is unknown: use kalman or gain')
    if kind == 'gain':
        return _gain_observer(raw, len(states), len(outputs))
    if 'L' in raw:
        raise ModelError('observer.L is only for kind: gain (kind kalman computes it)')
    sensor = None
    if raw.get('sensor_noise') is not None:
        if not isinstance(raw['sensor_noise'], (Mapping, list, tuple)):
            raise ModelError(f'observer.sensor_noise = {str(raw["sensor_noise"])[:40]} is one '
                             'number; give each output its own sigma, in its units (e.g. '
                             f'{{{", ".join(f"{o}: 0.05" for o in outputs[:3])}}})')
        sensor = _per_name(raw['sensor_noise'], outputs, 'output', 'observer.sensor_noise',
                           math.nan, '> 0 (a standard deviation)')
        missing = [o for o, v in zip(outputs, sensor) if math.isnan(v)]
        if missing:
            raise ModelError(f'observer.sensor_noise has no value for {missing}: give sigma '
                             'for every output')
    # no process_noise (and no process_scale): learned, against the sensor sigmas
    absent = raw.get('process_noise') is None and raw.get('process_scale') is None
    pn = LEARN if absent else raw.get('process_noise', 1.0)
    if isinstance(pn, str) and pn == LEARN:
        return _learned_observer(raw, sensor, outputs, (1.0,) * len(states), absent)
    pn, scale = _process_noise(raw, pn, states)
    return ObserverSettings(kind='kalman', sensor_noise=sensor, process_noise=float(pn),
                            process_scale=tuple(scale))


# --------------------------------------------------------------------- gain and bounds
def observer_gain(settings: ObserverSettings, Ad: np.ndarray, C: np.ndarray,
                  noise: npt.ArrayLike, outputs: tuple[str, ...] = ()) -> np.ndarray:
    """
    Return the predictor gain ``L`` (n x m); check that ``Ad - L C`` is stable.

    Parameters
    ----------
    settings : ObserverSettings
        The model file's ``observer`` settings.
    Ad, C : ndarray
        Sampled model.
    noise : array_like (m,)
        Noise allowance per output (the default sensor sigma is a third of it).
    outputs : tuple of str
        Output names, for the messages.

    Raises
    ------
    ModelError
        Zero or missing sensor noise, a (C, A) pair that is not detectable, or an unstable
        ``Ad - L C``.

    """
    m = C.shape[0]
    outputs = tuple(outputs) or tuple(f'output {o}' for o in range(m))
    if settings.learn:
        raise ModelError("observer.process_noise is 'learn': the gain exists only once the "
                         'process noise is learned from training records (modelerr estimate '
                         'does it and stores the gain in the estimate); here give '
                         'process_noise values, e.g. those an estimate printed')
    if settings.kind == 'gain':
        L = np.array(settings.L, dtype=float)
        check_gain(Ad, C, L, 'observer.L', 'give a stabilising gain, or use kind: kalman')
        return L
    sigma = settings.sensor_sigma(noise)
    if np.any(sigma <= 0):
        bad = [o for o, s in zip(outputs, sigma) if s <= 0]
        src = ('the noise allowance / 3' if settings.sensor_noise is None
               else 'observer.sensor_noise')
        raise ModelError(f'observer: the sensor noise of {bad} is 0 ({src}): give '
                         'observer.sensor_noise > 0 for every output')
    V = np.diag(sigma ** 2)
    W = settings.process_noise * np.diag(np.asarray(settings.process_scale, dtype=float))
    # imported here: only a Kalman predictor needs scipy (the Riccati solver); models without
    # one, and every command that does not design one, start without scipy.linalg
    import scipy.linalg

    try:
        P = scipy.linalg.solve_discrete_are(Ad.T, C.T, W, V)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ModelError(f'observer: the Riccati equation has no stabilising solution ((C, A) '
                         f'is not detectable, or a mode on the unit circle has no process '
                         f'noise): {exc}; measure more states or use kind: gain') from None
    if not np.all(np.isfinite(P)):
        raise ModelError('observer: the Riccati solution is not finite ((C, A) is not '
                         'detectable); measure more states or use kind: gain')
    L = Ad @ P @ C.T @ np.linalg.inv(C @ P @ C.T + V)
    rho = spectral_radius(Ad - L @ C)
    if not rho < 1.0:
        raise ModelError(f'observer: (C, A) is not detectable (Ad - L C has spectral radius '
                         f'{rho:.6g} >= 1); measure more states or use kind: gain')
    return L


def check_gain(Ad: np.ndarray, C: np.ndarray, L: np.ndarray, what: str, fix: str) -> float:
    """
    Raise :class:`ModelError` unless the predictor ``Ad - L C`` is stable; return its radius.

    A gain that fails this makes the one-step prediction, and so every interval, diverge to
    infinity or NaN within a few samples: the monitor would be blind.

    Parameters
    ----------
    Ad, C, L : ndarray
        Sampled state matrix, output matrix and gain (n x m).
    what : str
        Names the gain in the message, e.g. ``'observer.L'``.
    fix : str
        How to fix it (the end of the message).

    """
    try:
        rho = spectral_radius(Ad - L @ C)
    except (np.linalg.LinAlgError, ValueError):
        rho = math.inf
    if not rho < 1.0:
        raise ModelError(f'{what} gives Ad - L C a spectral radius of {rho:.6g} >= 1 (the '
                         f'predictor diverges and the intervals with it): {fix}')
    return rho


def spectral_radius(M: np.ndarray) -> float:
    """Largest eigenvalue magnitude."""
    return float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0


def noise_terms(Ad: np.ndarray, C: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, int]:
    """
    Bound ``sum_j |C (Ad - L C)^j L|`` (m x m) from above; return it and the settling length.

    The first terms are summed exactly, until the largest entry of a term is below
    ``TAIL_START`` of the sum so far (at most ``MAX_TERMS``); the rest is bounded through the
    eigen decomposition ``M = V diag(lambda) V^-1``: ``|C M^j L| <= sum_i |C v_i| |w_i L|
    |lambda_i|^j`` elementwise, a geometric series per mode.

    The settling length is the first ``j`` from which every term's largest entry stays below
    ``SETTLE_FRACTION`` of the largest entry of all terms (the predictor's output response to
    an innovation, e.g. to its initial-state error, has died out); beyond the summed terms the
    eigen bound decides.
    """
    M = Ad - L @ C
    m = C.shape[0]
    total = np.zeros((m, m))
    if not np.any(L):
        return total, 0
    # the terms |C M^j L| in blocks (the powers by the same sequential products as one at a
    # time), the stopping rule and the settling on the running sums of each block
    CM = np.array(C, dtype=float)     # C M^j
    peak, last_big, j = 0.0, 0, 0
    block = 64
    for j0 in range(0, MAX_TERMS, block):
        nb = min(block, MAX_TERMS - j0)
        P = np.empty((nb,) + CM.shape)
        for i in range(nb):
            P[i] = CM
            CM = CM @ M
        a = np.abs(P @ L)                                     # (nb, m, m)
        # total after each term, added in the same order as one at a time
        run = np.cumsum(np.concatenate([total[None], a]), axis=0)[1:]
        big = a.reshape(nb, -1).max(axis=1)
        peaks = np.maximum(peak, np.maximum.accumulate(big))
        idx = np.arange(j0, j0 + nb)
        stop = (big <= TAIL_START * run.reshape(nb, -1).max(axis=1)) & (idx > 10)
        k = int(np.argmax(stop)) if stop.any() else nb - 1
        above = np.flatnonzero(big[:k + 1] > SETTLE_FRACTION * peaks[:k + 1])
        if above.size:
            last_big = int(idx[above[-1]])
        total = run[k]
        peak = float(peaks[k])
        j = int(idx[k])
        if stop.any():
            break
    J = j + 1
    lam, V = np.linalg.eig(M)
    Winv = np.linalg.inv(V)
    mag = np.abs(lam)
    left = np.abs(C @ V)                 # (m, n)
    right = np.abs(Winv @ L)             # (n, m)
    weight = mag ** J / (1.0 - mag)      # sum_{j >= J} |lambda|^j
    total += np.einsum('oi,i,ik->ok', left, weight, right)
    # settling beyond the summed terms: the slowest mode with a visible share above the level
    level = SETTLE_FRACTION * peak
    share = np.einsum('oi,ik->iok', left, right).reshape(mag.size, -1).max(axis=1)
    settle = last_big + 1
    for i in range(mag.size):
        if share[i] * mag[i] ** J > level and 0 < mag[i] < 1:
            settle = max(settle, int(math.ceil(math.log(level / share[i]) / math.log(mag[i]))))
    return total, settle


def observer_info(settings: ObserverSettings, Ad: np.ndarray, C: np.ndarray,
                  noise: npt.ArrayLike, states: tuple[str, ...], outputs: tuple[str, ...]
                  ) -> ObserverInfo:
    """Gain, noise allowance and settling length for a sampled model."""
    L = observer_gain(settings, Ad, C, noise, outputs)
    nu = np.asarray(noise, dtype=float)
    terms, settle = noise_terms(Ad, C, L)
    allowance = nu + terms @ nu
    L = np.array(L)
    L.setflags(write=False)
    allowance.setflags(write=False)
    return ObserverInfo(kind=settings.kind, settings=settings.to_dict(states, outputs), L=L,
                        allowance=allowance, settle=int(settle))
