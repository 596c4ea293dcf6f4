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
from typing import Sequence

import numpy as np
import numpy.typing as npt

from .errors import DataError, ModelError
from .model import LinearModel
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
    sigma = (np.asarray(model.noise, dtype=float) / 3.0 if obs.sensor_noise is None
             else np.asarray(obs.sensor_noise, dtype=float))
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
    resp = []
    for r, x0 in zip(records, x0s):
        s = sensitivities(bare, r.u, x0, 1, disc, rapid=False)
        resp.append(np.nanvar(s.x, axis=0))
    scale = np.mean(resp, axis=0)
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
    counter = [0]

    def evaluate(logw: np.ndarray) -> float:
        counter[0] += 1
        W = np.exp(logw)
        try:
            L, S, rho = _predictor(Ad, C, W, V)
        except (np.linalg.LinAlgError, ValueError):
            return math.inf
        Si = np.linalg.inv(S)
        logdet = float(np.linalg.slogdet(S)[1])
        tot, cnt = 0.0, 0
        for r, x0 in zip(records, x0s):
            sens = sensitivities(bare, r.u, x0, 1, disc, y=r.y, gain=L, rapid=False)
            e = (r.y - sens.yn)[_skip(rho, r.N):]
            e = e[~np.isnan(e).any(axis=1)]
            tot += float(np.einsum('pi,ij,pj->', e, Si, e)) + logdet * e.shape[0]
            cnt += e.shape[0]
        return tot / cnt if cnt else math.inf

    base = np.log(scale)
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
    W = np.exp(logw)
    L, S, rho = _predictor(Ad, C, W, V)
    edge = AT_BOUND_DECADES * math.log(10.0)
    at_bound = tuple(model.states[i] for i in range(n)
                     if logw[i] - bounds[i][0] < edge or bounds[i][1] - logw[i] < edge)
    used = sum(r.N - _skip(rho, r.N) for r in records)
    return ProcessNoiseFit(W=W, nll=float(min(res.fun, best_val)),
                           innovation_sd=np.sqrt(np.diag(S)), evaluations=counter[0],
                           converged=bool(res.success), at_bound=at_bound, samples=int(used))
