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

"""The tolerance LP: constraint generation against the full LP, brute force, heuristic."""

import itertools

from modelerr_ros.core.errors import DataError, InfeasibleError, ShapeError
from modelerr_ros.core.lp import solve_tolerances
import numpy as np
import pytest
from scipy.optimize import linprog


def _problem(R, Q, seed):
    rng = np.random.default_rng(seed)
    coef = np.abs(rng.normal(size=(R, Q))) * rng.uniform(0.01, 1.0, Q)
    t_true = rng.uniform(0.0, 1.0, Q)
    b = (coef @ t_true) * rng.uniform(0.0, 1.0, R) ** 3
    b[rng.random(R) < 0.1] = 0.0
    cost = rng.uniform(0.5, 2.0, Q)
    return coef * 1e-3, b * 1e-3, cost


@pytest.mark.parametrize('R,Q,seed', [(500, 3, 0), (5000, 7, 1), (20000, 12, 2)],
                         ids=['500x3', '5000x7', '20000x12'])
def test_generation_equals_full_lp(R, Q, seed):
    coef, b, cost = _problem(R, Q, seed)
    full = solve_tolerances(coef, b, cost, method='full')
    gen = solve_tolerances(coef, b, cost, method='generation')
    np.testing.assert_allclose(gen.objective, full.objective, rtol=1e-7)  # the rtol
    assert gen.outside == full.outside == 0
    for res in (gen, full):
        assert np.all(coef @ res.tolerances >= b), 'every row holds exactly after the bump'
    assert gen.rows_used < R


def test_small_lp_against_vertex_enumeration():
    """With Q = 2 the optimum lies on a vertex formed by two rows or a row and an axis."""
    coef, b, cost = _problem(40, 2, 3)
    res = solve_tolerances(coef, b, cost, method='full')
    best = np.inf
    rows = np.flatnonzero(b > 0)
    cands = []
    for i, j in itertools.combinations(rows, 2):
        M = coef[[i, j]]
        if abs(np.linalg.det(M)) > 1e-18:
            cands.append(np.linalg.solve(M, b[[i, j]]))
    for i in rows:
        for q in range(2):
            if coef[i, q] > 0:
                t = np.zeros(2)
                t[q] = b[i] / coef[i, q]
                cands.append(t)
    for t in cands:
        if np.all(t >= -1e-15) and np.all(coef @ t >= b * (1 - 1e-12)):
            best = min(best, float(cost @ t))
    np.testing.assert_allclose(cost @ res.tolerances, best, rtol=1e-7)


def test_heuristic_reports_its_deviation():
    coef, b, cost = _problem(6000, 7, 4)
    full = solve_tolerances(coef, b, cost, method='full')
    heur = solve_tolerances(coef, b, cost, method='heuristic', merge=3)
    # a relaxation: never above the optimum, and it says how many rows it leaves outside
    assert heur.objective <= full.objective * (1 + 1e-9)
    assert heur.rows_used < full.rows_used
    assert heur.outside == int(np.count_nonzero(coef @ heur.tolerances < b * (1 - 1e-9)))


def test_upper_bounds_respected_and_infeasible_named():
    coef = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    b = np.array([1.0, 1.0, 3.0])
    res = solve_tolerances(coef, b, np.ones(2), upper=np.array([2.0, 5.0]))
    assert res.tolerances[0] <= 2.0 + 1e-9
    np.testing.assert_allclose(res.objective, 3.0, rtol=1e-9)
    with pytest.raises(InfeasibleError, match='upper bounds.*too small'):
        solve_tolerances(coef, b, np.ones(2), upper=np.array([1.0, 1.0]))


def test_row_with_no_sensitivity_is_infeasible_with_label():
    coef = np.array([[1.0, 2.0], [0.0, 0.0]])
    b = np.array([1.0, 0.5])
    with pytest.raises(InfeasibleError, match=r'at sample 7.*no uncertain entry has any effect'):
        solve_tolerances(coef, b, np.ones(2), row_label=lambda r: 'sample 7')


def test_all_rows_satisfied_gives_zero():
    res = solve_tolerances(np.ones((5, 3)), np.zeros(5), np.ones(3))
    assert res.status == 'trivial' and np.all(res.tolerances == 0)


@pytest.mark.parametrize('scale', [1e-20, 1e-13, 1e-10, 3e-10, 1e-9, 1e-6, 1e-3, 1.0, 1e6, 1e12],
                         ids=lambda s: f'residuals x {s:g}')
@pytest.mark.parametrize('method', ['generation', 'full'])
def test_the_optimum_does_not_depend_on_the_scale_of_the_residuals(scale, method):
    """The LP's answer scales with b: the solver's absolute tolerances do not show."""
    rng = np.random.default_rng(11)
    coef = rng.uniform(0, 1, (300, 4))
    b = rng.uniform(0, 1, 300)
    ref = linprog(np.ones(4), A_ub=-coef, b_ub=-b, method='highs').fun   # at scale 1
    got = solve_tolerances(coef, b * scale, np.ones(4), method=method)
    # HiGHS solves each problem at unit scale (exact powers of two): rounding only
    np.testing.assert_allclose(got.objective, ref * scale, rtol=1e-12)
    assert np.all(coef @ got.tolerances >= b * scale)


def test_cost_weights_over_24_orders_of_magnitude():
    rng = np.random.default_rng(11)
    coef = rng.uniform(0, 1, (300, 4))
    b = rng.uniform(0, 1, 300)
    F = np.array([1e-12, 1.0, 1e6, 1e12])
    ref = linprog(F, A_ub=-coef, b_ub=-b, method='highs').fun
    got = solve_tolerances(coef, b, F)
    np.testing.assert_allclose(got.objective, ref, rtol=1e-9)   # the solvers' tolerance


def _bad(change):
    coef, b, F, G = np.ones((5, 3)), np.ones(5), np.ones(3), None
    kw = {}
    return change(coef, b, F, G, kw)


# (id, change of a good problem, error, message)
BAD_LP = [
    ('nan coefficient', lambda c, b, F, G, kw: (_with(c, (1, 1), np.nan), b, F, G, kw),
     DataError, r'coefficients at row 1 are \[1.0, nan, 1.0\]: every coefficient must be finite'),
    ('infinite coefficient', lambda c, b, F, G, kw: (_with(c, (3, 0), np.inf), b, F, G, kw),
     DataError, r'coefficients at row 3 are \[inf, 1.0, 1.0\]'),
    ('negative coefficient', lambda c, b, F, G, kw: (_with(c, (0, 2), -1.0), b, F, G, kw),
     DataError, r'row 0 .* must be finite and >= 0'),
    ('weight 0', lambda c, b, F, G, kw: (c, b, _with(F, 1, 0.0), G, kw), ValueError,
     r'cost weight 1 is 0.0: every weight must be finite and > 0'),
    ('weight nan', lambda c, b, F, G, kw: (c, b, _with(F, 2, np.nan), G, kw), ValueError,
     r'cost weight 2 is nan'),
    ('upper nan', lambda c, b, F, G, kw: (c, b, F, np.array([1.0, np.nan, 1.0]), kw),
     ValueError, r'upper bound 1 is nan: give a bound >= 0, or inf for none'),
    ('upper negative', lambda c, b, F, G, kw: (c, b, F, np.array([1.0, 1.0, -2.0]), kw),
     ValueError, r'upper bound 2 is -2.0'),
    ('batch -3', lambda c, b, F, G, kw: (c, b, F, G, {'batch': -3}), ValueError,
     r'batch -3 must be >= 1'),
    ('b too short', lambda c, b, F, G, kw: (c, b[:3], F, G, kw), ShapeError,
     r'b has shape \(3,\), expected \(5,\)'),
    ('cost too long', lambda c, b, F, G, kw: (c, b, np.ones(4), G, kw), ShapeError,
     r'cost has shape \(4,\), expected \(3,\)'),
    ('coef 1-D', lambda c, b, F, G, kw: (c[0], b, F, G, kw), ShapeError,
     r'coef has shape \(3,\)'),
]


def _with(arr, index, value):
    out = np.array(arr, dtype=float)
    out[index] = value
    return out


@pytest.mark.parametrize('what, change, error, match', BAD_LP, ids=[b[0] for b in BAD_LP])
def test_bad_lp_inputs_are_refused_by_name(what, change, error, match):
    coef, b, F, G, kw = _bad(change)
    with pytest.raises(error, match=match):
        solve_tolerances(coef, b, F, G, **kw)


def test_non_finite_coefficients_of_rows_without_residual_are_not_looked_at():
    coef = np.ones((5, 3))
    coef[2] = np.nan            # a row whose residual is within the allowance (b = 0)
    b = np.array([1.0, 1.0, 0.0, 1.0, 1.0])
    res = solve_tolerances(coef, b, np.ones(3))
    assert res.status == 'optimal'
    np.testing.assert_allclose(res.objective, 1.0, rtol=1e-12)   # one unit row: sum t >= 1
