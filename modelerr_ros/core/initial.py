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
Initial state of a record that does not start at the model's ``x0`` (mid-flight start).

Sensitivities start at zero, so at a record's first samples no tolerance can explain a state
error: a record started mid-flight from the trim state is infeasible. With a warm-up of ``W``
samples, the initial state is fitted by least squares to the warm-up outputs under the
nominal model, and the warm-up samples give no rows (their outputs were used for the fit):

``y(k) = C Ad^k x0 + y_forced(k)``  for ``k < W`` (finite outputs only).

Directions of ``x0`` that the outputs do not see (truncated singular values) stay at the prior.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.typing as npt

from .errors import DataError
from .model import Discretization, LinearModel
from .records import Record
from .sensitivity import simulate

RCOND = 1e-9
START_MODES = ('model', 'estimate')


def warmup_samples(dt: float, seconds: float) -> int:
    """Return a warm-up of ``seconds`` in samples of ``dt`` (at least 1)."""
    return max(1, int(round(seconds / dt)))


def estimate_x0(model: LinearModel, u: npt.ArrayLike, y: npt.ArrayLike,
                prior: npt.ArrayLike | None = None, disc: Discretization | None = None,
                rcond: float = RCOND) -> np.ndarray:
    """
    Least-squares initial state from the first samples (NaN outputs are skipped).

    Parameters
    ----------
    model : LinearModel
        The model whose initial state is fitted.
    u : array_like (W, r)
        Inputs of the first ``W`` samples.
    y : array_like (W, m)
        Outputs of the same samples; NaN entries are left out of the fit.
    prior : array_like (n,), optional
        Where unobservable directions stay (default ``model.x0``).
    disc : Discretization, optional
        The model's discretisation (default ``model.discretize()``).
    rcond : float
        Cut-off for small singular values of the column-scaled least-squares problem, passed
        to :func:`numpy.linalg.lstsq` (default :data:`RCOND`).

    Raises
    ------
    DataError
        No finite output in the warm-up.

    """
    U = np.asarray(u, dtype=float).reshape(-1, model.r)
    Y = np.asarray(y, dtype=float).reshape(-1, model.m)
    disc = model.discretize() if disc is None else disc
    x_prior = np.array(model.x0 if prior is None else prior, dtype=float)
    _, y_forced = simulate(model, disc, U, np.zeros(model.n))
    W = U.shape[0]
    Phi = np.empty((W, model.m, model.n))
    M = model.C.copy()
    for k in range(W):
        Phi[k] = M
        M = M @ disc.Ad
    ok = np.isfinite(Y)
    if not ok.any():
        raise DataError('initial-state fit: no finite output in the warm-up samples')
    A = Phi[ok]
    b = (Y - y_forced)[ok] - A @ x_prior
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    dz, *_ = np.linalg.lstsq(A / scale, b, rcond=rcond)
    return x_prior + dz / scale


def warm_start(model: LinearModel, rec: Record, warmup: int) -> tuple[Record, np.ndarray]:
    """``rec`` with its first ``warmup`` outputs masked (NaN) and the fitted initial state."""
    if warmup < 1:
        raise DataError(f'warm-up of {warmup} samples: need at least 1')
    if rec.N <= warmup:
        raise DataError(f'record {rec.name!r} has {rec.N} samples, not more than the warm-up '
                        f'of {warmup}')
    x0 = estimate_x0(model, rec.u[:warmup], rec.y[:warmup])
    y = np.array(rec.y, dtype=float)
    y[:warmup] = np.nan
    return replace(rec, y=y), x0
