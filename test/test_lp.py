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

from modelerr_ros.core.errors import InfeasibleError
from modelerr_ros.core.lp import solve_tolerances
import numpy as np
import pytest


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
