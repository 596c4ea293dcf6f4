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
import math
import threading
import time
from typing import Callable

import numpy as np
import numpy.typing as npt

from .errors import DataError, InfeasibleError, ShapeError, SolverError

METHODS = ('generation', 'full', 'heuristic')
_HIGHS_OPTIONS = {'primal_feasibility_tolerance': 1e-9, 'dual_feasibility_tolerance': 1e-9,
                  'presolve': True}
#: how :func:`_solve` calls HiGHS: ``'auto'`` (the ``highspy`` package when it is installed,
#: else ``scipy.optimize.linprog``), ``'highspy'`` or ``'linprog'``; the results are the same
BACKEND = 'auto'
BACKENDS = ('auto', 'highspy', 'linprog')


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
    """
    Solve ``min sum tau`` subject to ``a tau >= 1`` and ``0 <= tau <= ub``; return ``tau``.

    Raises InfeasibleError (HiGHS: infeasible) or SolverError (any other failure, naming the
    status).
    """
    # rows with a tiny residual have huge coefficients; normalise each row by its largest
    # coefficient so the matrix lies in [0, 1] (the bump afterwards restores exactness)
    big = a.max(axis=1)
    A = -(a / big[:, None])
    rhs = -1.0 / big
    # HiGHS's feasibility tolerances are absolute (1e-9): when the tolerances (and so the
    # right-hand sides) are far from 1, solve for tau / s instead, s a power of two near the
    # largest right-hand side (exact), so that the solver sees a problem of unit scale
    s = _unit_scale(float(-rhs.min()))
    if s != 1.0:
        rhs = rhs / s
        ub = ub / s
    if BACKEND not in BACKENDS:
        raise ValueError(f'LP backend {BACKEND!r} is unknown: use one of {BACKENDS}')
    hs = None if BACKEND == 'linprog' else _highspy()
    if hs is None and BACKEND == 'highspy':
        raise SolverError("LP backend 'highspy' was asked for, but the highspy package is not "
                          "installed: pip install highspy, or use the backend 'auto'")
    status, message, x = (_run_linprog(A, rhs, ub) if hs is None
                          else _run_highs(hs, A, rhs, ub))
    if status == 2:
        raise InfeasibleError('the tolerance LP is infeasible: the upper bounds on the '
                              'tolerances are too small for the data; raise the upper bounds')
    if status != 0 or x is None:
        raise SolverError(f'HiGHS failed on the tolerance LP (status {status}: {message})')
    return np.maximum(np.asarray(x, dtype=float), 0.0) * s


# the LP is rescaled when its largest right-hand side lies outside [2^-10, 2^10]: inside, the
# solver's absolute tolerances cost at most 1e-6 of the objective and the answer stays what
# it has always been; outside, the scale is brought to 1
SCALE_BAND = 10


def _unit_scale(top: float) -> float:
    """Return 1, or the power of two nearest ``top`` when it is outside the band."""
    if not (math.isfinite(top) and top > 0.0):
        return 1.0
    e = math.log2(top)
    return 1.0 if abs(e) <= SCALE_BAND else 2.0 ** round(e)


def _bump(low: float) -> float:
    """
    Return ``1 / low``, the factor that lifts the LP's answer onto its tightest row.

    ``low`` is the smallest ``a . tau`` of the rows; 0 (or less) means the solver's answer
    meets no row at all, which only a badly scaled problem gives.
    """
    if not low > 0.0:
        raise SolverError('the tolerance LP is too badly scaled for the solver (its answer '
                          'meets no row): check the cost weights and the residuals for '
                          'values that differ by more than about 1e12')
    return 1.0 / low


def _highspy():
    """Return the ``highspy`` module, or None when it is not installed."""
    try:
        # imported on first use (0.05 s), as scipy.optimize in the fallback (0.5 s): monitor
        # and validate import this module through the solver but never solve an LP
        import highspy
    except ImportError:
        return None
    return highspy


def _run_linprog(A: np.ndarray, rhs: np.ndarray, ub: np.ndarray
                 ) -> tuple[int, str, np.ndarray | None]:
    """Solve ``A tau <= rhs`` by scipy's ``linprog(method='highs')``: status, message, x."""
    from scipy.optimize import linprog

    Q = A.shape[1]
    res = linprog(np.ones(Q), A_ub=A, b_ub=rhs,
                  bounds=[(0.0, float(v) if np.isfinite(v) else None) for v in ub],
                  method='highs', options=_HIGHS_OPTIONS)
    return int(res.status), str(res.message), res.x


# HiGHS options as linprog(method='highs', options=_HIGHS_OPTIONS) passes them (scipy 1.11 to
# 1.17, scipy/optimize/_linprog_highs.py): the LP and its solution are the same either way
_HIGHS_DIRECT = {'presolve': 'on', 'highs_debug_level': 0, 'log_to_console': False,
                 'output_flag': False, 'simplex_strategy': 1,   # kSimplexStrategyDual
                 'primal_feasibility_tolerance': _HIGHS_OPTIONS['primal_feasibility_tolerance'],
                 'dual_feasibility_tolerance': _HIGHS_OPTIONS['dual_feasibility_tolerance']}
_CHECK_TOL = np.sqrt(1e-9) * 10   # linprog's check of the returned solution (_check_result)
# below this many rows HiGHS solves without presolve: on the generation's LPs of a few hundred
# rows and a few columns presolve takes half of the solve (0.25 of 0.5 ms) and removes
# nothing; the optimum is the same (tests compare with linprog, which presolves)
PRESOLVE_MIN_ROWS = 5000
_options_cache: dict = {}


def _highs_options(hs, presolve: bool = True):
    """Return the options object for :data:`_HIGHS_DIRECT` (made once per ``highspy``)."""
    key = (id(hs), bool(presolve))
    opts = _options_cache.get(key)
    if opts is None:
        opts = hs.HighsOptions()
        for name, value in _HIGHS_DIRECT.items():
            setattr(opts, name, value)
        if not presolve:
            opts.presolve = 'off'
        _options_cache[key] = opts
    return opts


_local = threading.local()


def _highs_instance(hs, small: bool):
    """
    Return a HiGHS solver for one LP: a new one, or for a small LP this thread's own.

    Creating one costs 0.1 ms, a fifth of a generation round's solve; ``passModel`` resets
    it (model, basis and solution: the same iterations and answer as a new one, tested).
    Large LPs get a new one so that no thread keeps their model in memory. The C++ Highs
    itself: ``highspy.Highs`` adds Python callbacks (0.1 ms per object) that are not used.
    """
    make = getattr(hs, '_Highs', hs.Highs)
    if not small:
        return make()
    cache = getattr(_local, 'highs', None)
    if cache is None or cache[0] is not hs:
        cache = _local.highs = (hs, make())
    return cache[1]


def _scipy_status(hs, model_status) -> int:
    """Return linprog's status code for a HiGHS model status (0 optimal, 2 infeasible...)."""
    st = hs.HighsModelStatus
    if model_status == st.kOptimal:
        return 0
    if model_status in (st.kInfeasible, st.kModelError):
        return 2
    if model_status in (st.kTimeLimit, st.kIterationLimit):
        return 1
    if model_status == st.kUnbounded:
        return 3
    return 4


def _run_highs(hs, A: np.ndarray, rhs: np.ndarray, ub: np.ndarray
               ) -> tuple[int, str, np.ndarray | None]:
    """
    Solve ``A tau <= rhs`` by HiGHS through ``highspy``: status, message, x.

    The same model (the column-wise matrix of the nonzeros, as ``scipy.sparse.csc_array``
    makes it), the same options (but no presolve below :data:`PRESOLVE_MIN_ROWS` rows) and
    the same checks of the answer as linprog's HiGHS path, without its input cleaning and
    option validation (most of its time on these small LPs). The model goes in as flat
    arrays (one call; no ``HighsLp`` object whose every field is a converted copy).
    """
    R, Q = A.shape
    At = A.T
    nz = At != 0
    upper = np.where(np.isfinite(ub), ub, np.inf)    # as linprog reads the bounds given it
    inf = hs.kHighsInf
    start = np.zeros(Q, dtype=np.int32)              # column starts (the end is the count)
    np.cumsum(np.count_nonzero(nz[:-1], axis=1), out=start[1:])
    value = At[nz]
    highs = _highs_instance(hs, small=R < PRESOLVE_MIN_ROWS)
    highs.passOptions(_highs_options(hs, presolve=R >= PRESOLVE_MIN_ROWS))
    status = highs.passModel(
        Q, R, int(value.size), int(hs.MatrixFormat.kColwise), int(hs.ObjSense.kMinimize), 0.0,
        np.ones(Q), np.zeros(Q), np.where(np.isfinite(upper), upper, inf), np.full(R, -inf),
        np.ascontiguousarray(rhs, dtype=float), start,
        np.nonzero(nz)[1].astype(np.int32), value, np.zeros(Q, dtype=np.int32))
    if status == hs.HighsStatus.kError:
        return 2, 'HiGHS refused the model (model error)', None
    highs.run()
    model_status = highs.getModelStatus()
    status = _scipy_status(hs, model_status)
    message = f'{highs.modelStatusToString(model_status)} (HiGHS model status {int(model_status)})'
    if status != 0:
        return status, message, None
    sol = highs.getSolution()
    x = np.array(sol.col_value, dtype=float)
    slack = rhs - np.asarray(sol.row_value, dtype=float)
    ok = (not (np.isnan(x).any() or np.isnan(slack).any())
          and bool(np.all((x >= -_CHECK_TOL) & (x <= upper + _CHECK_TOL)))
          and not bool((slack < -_CHECK_TOL).any()))
    if not ok:
        return 4, ('the solution does not satisfy the constraints within the required '
                   f'tolerance of {_CHECK_TOL:.2E}'), None
    return 0, message, x


def solve_tolerances(coef: npt.ArrayLike, b: npt.ArrayLike, cost: npt.ArrayLike,
                     upper: npt.ArrayLike | None = None, method: str = 'generation',
                     row_label: Callable[[int], str] | None = None,
                     groups: npt.ArrayLike | None = None, skip_fraction: float = 0.05,
                     merge: int = 3, batch: int | None = None,
                     blocks: npt.ArrayLike | None = None, *,
                     report: Callable[[int, int], None] | None = None) -> LPResult:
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
        Constraint generation: rows of the first set and added per round (default: the
        first set ``max(100, 20 Q)``, then ``max(50, 10 Q)`` per round).
    blocks : array_like, optional
        Constraint generation: row boundaries ``[0, R_1, ..., R]`` of the sources (e.g. one
        per record); the result does not depend on them (see :func:`generate`).
    report : callable, optional
        ``report(round, rows in the LP)`` after every LP solve (None: nothing is reported).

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
    if coef.ndim != 2:
        raise ShapeError('coef', ('R', 'Q'), coef.shape, 'one row of coefficients per residual')
    R, Q = coef.shape
    G = np.full(Q, np.inf) if upper is None else np.asarray(upper, dtype=float)
    _check_inputs(coef, b, F, G, batch, row_label)
    ub = G * F
    pos = np.flatnonzero(b > 0)
    if pos.size == 0:
        return LPResult(np.zeros(Q), 'trivial', 0.0, R, 0, 0, 0, 0,
                        time.perf_counter() - t0, method, 1.0, 0)
    if method == 'generation':
        res = _generation(coef, b, F, ub, blocks, row_label, batch, report)
        return LPResult(**{**res.__dict__, 'seconds': time.perf_counter() - t0})
    t, tau, bump, used, lhs = _one_lp(coef, b, F, ub, pos, method, row_label, groups,
                                      skip_fraction, merge, report)
    outside = int(np.count_nonzero(lhs < 1.0 - 1e-9))
    active = int(np.count_nonzero(np.abs(lhs - 1.0) <= 1e-7))
    return LPResult(tolerances=t, status='optimal', objective=float(tau.sum()), rows=R,
                    rows_positive=int(pos.size), rows_used=int(len(used)), rows_active=active,
                    iterations=1, seconds=time.perf_counter() - t0, method=method,
                    bump=bump, outside=outside)


def _one_lp(coef: np.ndarray, b: np.ndarray, F: np.ndarray, ub: np.ndarray, pos: np.ndarray,
            method: str, row_label: Callable[[int], str] | None, groups: npt.ArrayLike | None,
            skip_fraction: float, merge: int, report: Callable[[int, int], None] | None):
    """Solve ``full`` or ``heuristic`` in one LP: ``t``, ``tau``, bump, rows used, ``a tau``."""
    a = coef[pos] / (b[pos, None] * F[None, :])
    _check_reach(a, ub, pos, b, row_label)
    if method == 'full':
        used = np.arange(pos.size)
        tau = _solve(a, ub)
    else:
        used = _heuristic_rows(a, b[pos], pos, groups, skip_fraction, merge)
        tau = _solve(a[used], ub)
    if report is not None:
        report(1, int(len(used)))
    lhs = a @ tau
    if method == 'heuristic':
        return tau / F, tau, 1.0, used, lhs
    tau, bump = _lifted(tau, float(lhs.min()))
    lhs = lhs * bump if bump != 1.0 else lhs
    t = tau / F
    # close the last rounding gap in the unscaled rows themselves
    t, tau, bump = _exact(t, tau, bump, F, float(np.max(b[pos] / (coef[pos] @ t))))
    return t, tau, bump, used, lhs


def _generation(coef: np.ndarray, b: np.ndarray, F: np.ndarray, ub: np.ndarray,
                blocks: npt.ArrayLike | None, row_label: Callable[[int], str] | None,
                batch: int | None, report: Callable[[int, int], None] | None) -> LPResult:
    """Run :func:`generate` over one :class:`RowBlock` per block of rows (in this process)."""
    R = coef.shape[0]
    bounds = [0, R] if blocks is None else [int(v) for v in np.asarray(blocks)]
    if bounds[0] != 0 or bounds[-1] != R or any(y < x for x, y in zip(bounds, bounds[1:])):
        raise ValueError(f'row blocks {bounds[:3]}... must rise from 0 to {R} rows')

    def label_of(off: int):
        return (lambda i: row_label(off + i)) if row_label else (lambda i: f'row {off + i}')
    sources = [RowBlock(coef[lo:hi], b[lo:hi], F, ub, lo, label_of(lo))
               for lo, hi in zip(bounds, bounds[1:])]
    return generate(lambda fn, *args: [fn(src, *args) for src in sources], F, ub,
                    batch=batch, report=report)


def _check_reach(a: np.ndarray, ub: np.ndarray, pos: np.ndarray, b: np.ndarray,
                 row_label: Callable[[int], str] | None) -> None:
    """Refuse rows (scaled: ``a``) that no tolerances within the bounds meet."""
    with np.errstate(invalid='ignore'):
        reach = np.where(a > 0, a * ub[None, :], 0.0).sum(axis=1)
    bad = np.flatnonzero(reach < 1.0)
    if bad.size:
        r0 = int(pos[bad[0]])
        where = row_label(r0) if row_label else f'row {r0}'
        raise InfeasibleError(_infeasible(where, b[r0], bad.size, bool(np.all(a[bad[0]] == 0))))


def _lifted(tau: np.ndarray, low: float) -> tuple[np.ndarray, float]:
    """Return ``tau`` lifted onto its tightest row (``low``: the smallest ``a . tau``)."""
    if low < 1.0:
        bump = _bump(low)
        return tau * bump, bump
    return tau, 1.0


def _exact(t: np.ndarray, tau: np.ndarray, bump: float, F: np.ndarray, worst: float
           ) -> tuple[np.ndarray, np.ndarray, float]:
    """Scale the tolerances up when the worst row's ``b / coef . t`` is still above 1."""
    if worst > 1.0:
        f = worst * (1.0 + 4 * np.finfo(float).eps)
        t = t * f
        bump *= f
        tau = t * F
    return t, tau, bump


def _check_inputs(coef: np.ndarray, b: np.ndarray, F: np.ndarray, G: np.ndarray,
                  batch: int | None, row_label: Callable[[int], str] | None) -> None:
    """
    Refuse inputs the LP cannot take, naming the first bad value.

    The coefficients of the rows with ``b > 0`` must be finite and >= 0 (one pass: their sum
    and minimum; only when those say so are the rows looked at), the cost weights finite and
    > 0, the upper bounds >= 0 (inf: none) and the batch, when given, >= 1.
    """
    R, Q = coef.shape
    for name, arr, shape in (('b', b, (R,)), ('cost', F, (Q,)), ('upper', G, (Q,))):
        if arr.shape != shape:
            raise ShapeError(name, shape, arr.shape, f'the coefficients have {R} rows, {Q} '
                             'columns')
    bad = np.flatnonzero(~(np.isfinite(F) & (F > 0)))
    if bad.size:
        raise ValueError(f'cost weight {bad[0]} is {float(F[bad[0]])!r}: every weight must be '
                         'finite and > 0')
    bad = np.flatnonzero(~(G >= 0))
    if bad.size:
        raise ValueError(f'upper bound {bad[0]} is {float(G[bad[0]])!r}: give a bound >= 0, or '
                         'inf for none')
    if batch is not None and int(batch) < 1:
        raise ValueError(f'batch {batch!r} must be >= 1 rows per round (or None)')
    if not R or (np.isfinite(coef.sum()) and coef.min() >= 0.0):
        return
    rows = np.flatnonzero((~np.isfinite(coef) | (coef < 0)).any(axis=1) & (b > 0))
    if rows.size:
        i = int(rows[0])
        raise DataError(_bad_coefficients(row_label(i) if row_label else f'row {i}', coef[i]))


def _bad_coefficients(where: str, row: np.ndarray) -> str:
    """Say that the coefficients ``row`` at ``where`` cannot go into the LP, and why."""
    return (f'the LP coefficients at {where} are {row.tolist()}: every coefficient must be '
            'finite and >= 0 (non-finite sensitivities come from an unstable or diverging '
            'model, or non-finite data)')


def _infeasible(where: str, residual: float, count: int, all_zero: bool) -> str:
    if all_zero:
        why = ('no uncertain entry has any effect there (all sensitivities are zero), so no '
               'tolerance can explain it; check the data at that sample, add an uncertain '
               'entry that affects this output, or give a noise allowance')
    else:
        why = 'the upper bounds on the tolerances are too small to explain it; raise them'
    return (f'tolerance LP infeasible at {where} (residual {residual:.6g}; '
            f'{count} such row(s)): {why}')


class RowBlock:
    """
    The LP rows of one source (a record, or a partition of records) for constraint generation.

    The rows live where the block was built (e.g. on a Dask worker); the generation loop
    (:func:`generate`) only asks each block for a few rows per round. Rows are named by their
    global index ``offset + local index``.

    Parameters
    ----------
    coef : ndarray (R_k, Q)
    b : ndarray (R_k,)
    cost, ub : ndarray (Q,)
        ``F`` and ``G F``.
    offset : int
        Global index of the block's first row.
    label : callable
        Local row index -> description for error messages.
    start : ndarray, optional
        Local indices of rows to start the generation from (e.g. the rows a previous solve on
        the same record held, which differ little): they make the first set, before any
        search for the easiest rows. The result does not depend on them (the generation is
        exact from any starting set). After a solve, :attr:`held` is the last set the LP
        held (global ids, of every source).

    """

    def __init__(self, coef: np.ndarray, b: np.ndarray, cost: np.ndarray, ub: np.ndarray,
                 offset: int, label: Callable[[int], str], start: np.ndarray | None = None):
        coef = np.asarray(coef, dtype=float)
        b = np.asarray(b, dtype=float)
        self.rows = int(b.size)
        self.offset = int(offset)
        self.pos = np.flatnonzero(b > 0)
        self._all = self.pos.size == b.size
        self._src = coef        # every row as given (the caller's; no copy is kept)
        self.b = b if self._all else b[self.pos]
        self._cost = np.asarray(cost, dtype=float)
        self._inv_cost = 1.0 / self._cost
        self._a: np.ndarray | None = None   # the scaled rows, made only if asked for
        self.label = label
        self.ub = ub
        self._at: tuple[np.ndarray, np.ndarray] | None = None   # (tau, a @ tau) last asked
        self._hard: np.ndarray | None = None                    # sum a per row, once
        self.warm: np.ndarray | None = None     # positions in ``pos`` of the start rows
        if start is not None and np.size(start):
            w = np.unique(np.asarray(start, dtype=np.int64))
            idx = np.searchsorted(self.pos, w)
            ok = idx < self.pos.size
            idx = idx[ok]
            idx = idx[self.pos[idx] == w[ok]]      # rows that still need a tolerance
            self.warm = idx if idx.size else None
        self.held: np.ndarray | None = None

    @property
    def a(self) -> np.ndarray:
        """
        Return the scaled rows ``a = coef / (b F)`` of the rows with ``b > 0``.

        Made on first use: the generation itself needs only the products of the rows
        (:meth:`_products`) and the few rows it puts in the LP (:meth:`_scaled`).
        """
        if self._a is None:
            den = np.multiply(self.b[:, None], self._cost[None, :])
            self._a = np.divide(self.coef, den, out=den)
        return self._a

    @property
    def coef(self) -> np.ndarray:
        """Return the coefficient rows with ``b > 0`` (a copy unless every row has ``b > 0``)."""
        return self._src if self._all else self._src.take(self.pos, axis=0)

    def _scaled(self, sel: np.ndarray) -> np.ndarray:
        """Return the rows ``sel`` of :attr:`a` (the same numbers; only those are divided)."""
        if self._a is not None:
            return self._a[sel]
        rows = self._src[sel] if self._all else self._src[self.pos[sel]]
        return rows / (self.b[sel, None] * self._cost[None, :])

    def _products(self, tau: np.ndarray) -> np.ndarray:
        """Return ``a @ tau`` per row as ``(coef @ (tau / F)) / b`` (one product, no ``a``)."""
        ct = self._src @ (np.asarray(tau, dtype=float) * self._inv_cost)
        return (ct if self._all else ct[self.pos]) / self.b

    def _hardness(self) -> np.ndarray:
        if self._hard is None:
            self._hard = self._products(np.ones(self._cost.size))
        return self._hard

    def _lhs(self, tau: np.ndarray) -> np.ndarray:
        """Return ``a @ tau``, kept for the next call with the same ``tau`` (asked thrice)."""
        at = self._at
        if at is not None and np.array_equal(at[0], tau):
            return at[1]
        lhs = self._products(tau)
        self._at = (np.array(tau, dtype=float), lhs)
        return lhs

    def check(self) -> tuple[int, int, str, float, bool]:
        """
        Check that every row can be met within the bounds.

        Returns rows positive, rows no tolerance within the bounds meets, the first such
        row's description, its residual and whether all its coefficients are zero.
        """
        if np.all(np.isinf(self.ub)):
            # with no upper bound a row is met unless no coefficient is positive (what the
            # sum below gives, without its products); a positive sum a (the hardness, needed
            # next) has one, so only the other rows are looked at
            cand = np.flatnonzero(~(self._hardness() > 0))
            bad = cand[~np.any(self._scaled(cand) > 0, axis=1)]
        else:
            with np.errstate(invalid='ignore'):
                reach = np.where(self.a > 0, self.a * self.ub[None, :], 0.0).sum(axis=1)
            bad = np.flatnonzero(reach < 1.0)
        if not bad.size:
            return int(self.pos.size), 0, '', 0.0, False
        i = int(bad[0])
        return (int(self.pos.size), int(bad.size), self.label(int(self.pos[i])),
                float(self.b[i]), bool(np.all(self._scaled(bad[:1]) == 0)))

    def check_finite(self) -> None:
        """
        Refuse a row with ``b > 0`` and a non-finite or negative coefficient, naming it.

        As :func:`solve_tolerances` refuses its input; from the hardness (needed by the
        generation anyway), so only rows whose hardness is not finite are looked at.
        """
        odd = np.flatnonzero(~np.isfinite(self._hardness()))
        if odd.size:
            rows = self._src[self.pos[odd]]
            bad = odd[(~np.isfinite(rows) | (rows < 0)).any(axis=1)]
            if bad.size:
                i = int(self.pos[bad[0]])
                raise DataError(_bad_coefficients(self.label(i), self._src[i]))

    def _ids(self, sel: np.ndarray) -> np.ndarray:
        return self.offset + self.pos[sel]

    def easiest(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Its ``k`` rows of smallest hardness ``sum a`` (global ids, keys, scaled rows).

        With start rows: those, in id order, with keys below any hardness.
        """
        if self.warm is not None:
            sel = self.warm
            return self._ids(sel), np.full(sel.size, -1.0), self._scaled(sel)
        hard = self._hardness()
        self._hard = None       # asked once per solve
        # ties go by global id, which orders as the local position ``pos``
        sel = _smallest(hard, self.pos, k)
        return self._ids(sel), hard[sel], self._scaled(sel)

    def violated(self, tau: np.ndarray, in_set: np.ndarray, k: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Its ``k`` most violated rows not in ``in_set`` (global ids, lhs, scaled rows)."""
        self.held = in_set
        lhs = self._lhs(tau)
        cand = np.flatnonzero(lhs < 1.0 - 1e-9)
        if cand.size and len(in_set):
            # only the violated rows are looked up in the set (not every row), by bisection
            held = np.sort(np.asarray(in_set))
            ids = self._ids(cand)
            at = np.minimum(np.searchsorted(held, ids), held.size - 1)
            cand = cand[held[at] != ids]
        sel = cand[_smallest(lhs[cand], self.pos[cand], k)]
        return self._ids(sel), lhs[sel], self._scaled(sel)

    def lowest(self, tau: np.ndarray) -> float:
        """Smallest ``a . tau`` (inf for no row)."""
        return float(self._lhs(tau).min()) if self.pos.size else np.inf

    def finish(self, tau: np.ndarray, bump: float, t: np.ndarray) -> tuple[float, int, int]:
        """Worst ``b / coef . t``, rows outside and rows active at ``tau * bump``."""
        if not self.pos.size:
            return -np.inf, 0, 0
        lhs = self._lhs(tau)
        self._at = None     # the last call of a solve: release the products
        if bump != 1.0:
            lhs = lhs * bump
        # coef @ t of the rows as given, as the coverage computes it
        ct = self._src @ t
        worst = float(np.max(self.b / (ct if self._all else ct[self.pos])))
        return (worst, int(np.count_nonzero(lhs < 1.0 - 1e-9)),
                int(np.count_nonzero(np.abs(lhs - 1.0) <= 1e-7)))


def _smallest(key: np.ndarray, ids: np.ndarray, k: int) -> np.ndarray:
    """
    Positions of the ``k`` smallest ``key`` (ties: smaller id first), in position order.

    The same set as the first ``k`` of a sort by (key, id), found by a partition (linear
    time): every key below the ``k``-th smallest, then the ties at it by id.
    """
    if key.size <= k:
        return np.arange(key.size)
    kth = np.partition(key, k - 1)[k - 1]
    if np.isnan(kth):   # pragma: no cover - NaN keys sort last: the plain sort says where
        return np.sort(np.lexsort((ids, key))[:k])
    below = np.flatnonzero(key < kth)
    tie = np.flatnonzero(key == kth)
    need = k - below.size
    if need < tie.size:
        tie = tie[np.argsort(ids[tie], kind='stable')[:need]]
    return np.sort(np.concatenate([below, tie]))


def generate(apply: Callable[..., list], cost: np.ndarray, ub: np.ndarray,
             batch: int | None = None, report: Callable[[int, int], None] | None = None
             ) -> LPResult:
    """
    Exact constraint generation over row sources (:class:`RowBlock`).

    Parameters
    ----------
    apply : callable
        ``apply(fn, *args)`` calls ``fn(block, *args)`` for every source, in source order, and
        returns the results as a list (in this process, or on the workers that hold them).
    cost, ub : ndarray (Q,)
        Cost weights ``F`` and the scaled upper bounds ``G F`` of the tolerances.
    batch : int, optional
        Rows of the first set and added per round, taken globally (default: the first set
        ``max(100, 20 Q)``, then ``max(50, 10 Q)`` per round).
    report : callable, optional
        ``report(round, rows in the LP)`` after every LP solve.

    The LP always holds its rows in global index order, so the matrices solved (and the result)
    do not depend on how the rows are split into sources.

    """
    t0 = time.perf_counter()
    F = np.asarray(cost, dtype=float)
    Q = F.size
    checks = apply(RowBlock.check)
    rows = int(sum(src_rows for src_rows in apply(_rows_of)))
    n_pos = sum(c[0] for c in checks)
    if n_pos == 0:
        return LPResult(np.zeros(Q), 'trivial', 0.0, rows, 0, 0, 0, 0,
                        time.perf_counter() - t0, 'generation', 1.0, 0)
    n_bad = sum(c[1] for c in checks)
    if n_bad:
        first = next(c for c in checks if c[1])
        raise InfeasibleError(_infeasible(first[2], first[3], n_bad, first[4]))
    k = batch or max(50, 10 * Q)
    # the first set twice a round's batch: a solve of a few hundred rows costs about what one
    # of half as many does, and the larger set often leaves no row violated (one round less)
    k0 = batch or 2 * k
    got = apply(RowBlock.easiest, k0)
    ids, key, a = (np.concatenate([g[i] for g in got]) for i in range(3))
    sel = _smallest(key, ids, k0)
    tau, ids, iterations = _rounds(apply, ids[sel], a[sel], ub, k, report)
    tau0 = tau
    tau, bump = _lifted(tau, min(apply(RowBlock.lowest, tau)))
    t = tau / F
    fin = apply(RowBlock.finish, tau0, bump, t)
    t, tau, bump = _exact(t, tau, bump, F, max(f[0] for f in fin))
    return LPResult(tolerances=t, status='optimal', objective=float(tau.sum()), rows=rows,
                    rows_positive=int(n_pos), rows_used=int(ids.size),
                    rows_active=int(sum(f[2] for f in fin)), iterations=iterations,
                    seconds=time.perf_counter() - t0, method='generation', bump=bump,
                    outside=int(sum(f[1] for f in fin)))


def _rounds(apply: Callable[..., list], ids: np.ndarray, a: np.ndarray, ub: np.ndarray, k: int,
            report: Callable[[int, int], None] | None) -> tuple[np.ndarray, np.ndarray, int]:
    """Solve on the set, add the ``k`` most violated rows, until none is: tau, set, solves."""
    iterations = 0
    while True:
        tau = _solve(a, ub)
        iterations += 1
        if report:
            report(iterations, int(ids.size))
        got = apply(RowBlock.violated, tau, ids, k)
        nid, lhs, na = (np.concatenate([g[i] for g in got]) for i in range(3))
        if nid.size == 0:
            return tau, ids, iterations
        sel = _smallest(lhs, nid, k)
        ids = np.concatenate([ids, nid[sel]])
        a = np.concatenate([a, na[sel]])
        order = np.argsort(ids, kind='stable')
        ids, a = ids[order], a[order]


def _rows_of(block: RowBlock) -> int:
    return block.rows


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
