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
The tolerance linear program (paper Eqs. 19-22) with HiGHS.

Rows ``sum_q |coef_rq| t_q >= b_r`` are scaled by ``b_r`` and the unknowns by the cost weights
``F_q`` (``tau_q = F_q t_q``), so every row reads ``a_r . tau >= 1`` and the solver's absolute
feasibility tolerance becomes relative. After solving, ``tau`` is multiplied by
``max(1, 1 / min_r a_r . tau)`` (at most a solver tolerance) so that every row holds exactly.

Reductions:

- ``generation`` (default, exact): solve on a subset of rows, add the rows the solution
  violates, repeat until none is violated. The subset LP is a relaxation of the full LP, so
  when its optimum satisfies every row it is the full-LP optimum.
- ``full``: one solve on every row with ``b > 0`` (the baseline).
- ``heuristic``: the paper's data reduction (skip rows with small residual, keep one
  representative of each group of adjacent samples); not exact, its deviation is reported.
"""

from __future__ import annotations

from dataclasses import dataclass
import time
from typing import Callable

import numpy as np
import numpy.typing as npt
from scipy.optimize import linprog

from .errors import InfeasibleError, SolverError

METHODS = ('generation', 'full', 'heuristic')
_HIGHS_OPTIONS = {'primal_feasibility_tolerance': 1e-9, 'dual_feasibility_tolerance': 1e-9,
                  'presolve': True}


@dataclass(frozen=True)
class LPResult:
    """
    Outcome of the tolerance LP.

    Attributes
    ----------
    tolerances : ndarray (Q,)
        Tolerances ``t`` (half-widths of the parameter intervals).
    status : str
        ``'optimal'`` or ``'trivial'`` (no row needs any tolerance).
    objective : float
        ``sum_q F_q t_q``.
    rows : int
        Rows offered (samples x outputs, outliers excluded).
    rows_positive : int
        Rows with ``b > 0`` (the others hold for any ``t >= 0``).
    rows_used : int
        Rows in the last LP solved.
    rows_active : int
        Rows that hold with equality at the optimum (relative 1e-7).
    iterations : int
        LP solves (constraint generation rounds).
    seconds : float
        Wall time of the LP stage.
    method : str
    bump : float
        Factor applied after solving to close the solver's feasibility tolerance (>= 1).
    outside : int
        Rows violated by the returned tolerances (0 except for ``heuristic``).

    """

    tolerances: np.ndarray
    status: str
    objective: float
    rows: int
    rows_positive: int
    rows_used: int
    rows_active: int
    iterations: int
    seconds: float
    method: str
    bump: float
    outside: int


def _solve(a: np.ndarray, ub: np.ndarray) -> np.ndarray:
    Q = a.shape[1]
    # rows with a tiny residual have huge coefficients; normalise each row by its largest
    # coefficient so the matrix lies in [0, 1] (the bump afterwards restores exactness)
    big = a.max(axis=1)
    res = linprog(np.ones(Q), A_ub=-(a / big[:, None]), b_ub=-1.0 / big,
                  bounds=list(zip(np.zeros(Q), np.where(np.isfinite(ub), ub, None))),
                  method='highs', options=_HIGHS_OPTIONS)
    if res.status == 2:
        raise InfeasibleError('the tolerance LP is infeasible: the upper bounds on the '
                              'tolerances are too small for the data; raise the upper bounds')
    if res.status != 0 or res.x is None:
        raise SolverError(f'HiGHS failed on the tolerance LP (status {res.status}: '
                          f'{res.message})')
    return np.maximum(np.asarray(res.x, dtype=float), 0.0)


def solve_tolerances(coef: npt.ArrayLike, b: npt.ArrayLike, cost: npt.ArrayLike,
                     upper: npt.ArrayLike | None = None, method: str = 'generation',
                     row_label: Callable[[int], str] | None = None,
                     groups: npt.ArrayLike | None = None, skip_fraction: float = 0.05,
                     merge: int = 3, batch: int | None = None) -> LPResult:
    """
    Smallest weighted tolerances with ``coef @ t >= b`` row by row.

    Parameters
    ----------
    coef : array_like (R, Q)
        Nonnegative interval coefficients of each row.
    b : array_like (R,)
        Required half-widths ``max(|e| - nu, 0)``.
    cost : array_like (Q,)
        Cost weights ``F_q > 0``.
    upper : array_like (Q,), optional
        Upper bounds ``G_q`` (``inf`` for none).
    method : {'generation', 'full', 'heuristic'}
        Reduction of the rows (see the module docstring); ``'generation'`` is exact.
    row_label : callable, optional
        Maps a row index to a description (record, sample, time, output) for error messages.
    groups : array_like (R,), optional
        Group key of each row for the heuristic merge (rows with equal keys are merged);
        default: consecutive blocks of ``merge`` rows.
    skip_fraction : float
        Heuristic: rows with ``b < skip_fraction * max(b)`` are skipped.
    merge : int
        Heuristic: rows per group when ``groups`` is not given.
    batch : int, optional
        Constraint generation: rows added per round (default ``max(50, 10 Q)``).

    Raises
    ------
    InfeasibleError
        A row with ``b > 0`` cannot be met by any tolerances within the bounds.

    """
    t0 = time.perf_counter()
    if method not in METHODS:
        raise ValueError(f'LP method {method!r} is unknown: use one of {METHODS}')
    coef = np.asarray(coef, dtype=float)
    b = np.asarray(b, dtype=float)
    F = np.asarray(cost, dtype=float)
    R, Q = coef.shape
    G = np.full(Q, np.inf) if upper is None else np.asarray(upper, dtype=float)
    ub = G * F
    pos = np.flatnonzero(b > 0)
    if pos.size == 0:
        return LPResult(np.zeros(Q), 'trivial', 0.0, R, 0, 0, 0, 0,
                        time.perf_counter() - t0, method, 1.0, 0)
    a = coef[pos] / (b[pos, None] * F[None, :])
    with np.errstate(invalid='ignore'):
        reach = np.where(a > 0, a * ub[None, :], 0.0).sum(axis=1)
    bad = np.flatnonzero(reach < 1.0)
    if bad.size:
        r0 = int(pos[bad[0]])
        where = row_label(r0) if row_label else f'row {r0}'
        if np.all(a[bad[0]] == 0):
            why = ('no uncertain entry has any effect there (all sensitivities are zero), so no '
                   'tolerance can explain it; check the data at that sample, add an uncertain '
                   'entry that affects this output, or give a noise allowance')
        else:
            why = 'the upper bounds on the tolerances are too small to explain it; raise them'
        raise InfeasibleError(f'tolerance LP infeasible at {where} (residual {b[r0]:.6g}; '
                              f'{bad.size} such row(s)): {why}')
    iterations = 0
    if method == 'full':
        used = np.arange(pos.size)
        tau = _solve(a, ub)
        iterations = 1
    elif method == 'heuristic':
        used = _heuristic_rows(a, b[pos], pos, groups, skip_fraction, merge)
        tau = _solve(a[used], ub)
        iterations = 1
    else:
        k = batch or max(50, 10 * Q)
        hardness = a.sum(axis=1)
        n0 = min(pos.size, k)
        used = np.argpartition(hardness, n0 - 1)[:n0] if n0 < pos.size else np.arange(pos.size)
        in_set = np.zeros(pos.size, dtype=bool)
        in_set[used] = True
        while True:
            tau = _solve(a[used], ub)
            iterations += 1
            lhs = a @ tau
            viol = np.flatnonzero((lhs < 1.0 - 1e-9) & ~in_set)
            if viol.size == 0:
                break
            if viol.size > k:
                viol = viol[np.argpartition(lhs[viol], k - 1)[:k]]
            in_set[viol] = True
            used = np.flatnonzero(in_set)
    lhs = a @ tau
    bump = 1.0
    if method != 'heuristic':
        low = float(lhs.min())
        if low < 1.0:
            bump = 1.0 / low
            tau = tau * bump
            lhs = lhs * bump
    t = tau / F
    if method != 'heuristic':
        # close the last rounding gap in the unscaled rows themselves
        worst = float(np.max(b[pos] / (coef[pos] @ t)))
        if worst > 1.0:
            t = t * (worst * (1.0 + 4 * np.finfo(float).eps))
            bump *= worst * (1.0 + 4 * np.finfo(float).eps)
            tau = t * F
    outside = int(np.count_nonzero(lhs < 1.0 - 1e-9))
    active = int(np.count_nonzero(np.abs(lhs - 1.0) <= 1e-7))
    return LPResult(tolerances=t, status='optimal', objective=float(tau.sum()), rows=R,
                    rows_positive=int(pos.size), rows_used=int(len(used)), rows_active=active,
                    iterations=iterations, seconds=time.perf_counter() - t0, method=method,
                    bump=bump, outside=outside)


def _heuristic_rows(a: np.ndarray, b: np.ndarray, pos: np.ndarray, groups: npt.ArrayLike | None,
                    skip_fraction: float, merge: int) -> np.ndarray:
    """Select rows by the paper's reduction: skip small residuals, one per group."""
    keep = np.flatnonzero(b >= skip_fraction * b.max())
    key = (np.asarray(groups)[pos] if groups is not None else pos // max(1, merge))[keep]
    ratio = 1.0 / a[keep].sum(axis=1)  # b / sum |coef| (1/F): the paper's ratio
    order = np.lexsort((-ratio, key))
    first = np.ones(order.size, dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    return np.sort(keep[order[first]])
