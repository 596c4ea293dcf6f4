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
The tolerance LP solved through highspy and through scipy's linprog: the same answers.

``lp.BACKEND`` picks the call; ``'auto'`` falls back to linprog when highspy is missing, which
the tests force by hiding the module. The row passes of constraint generation (RowBlock) are
checked against a plain re-computation of what they select.
"""

from dataclasses import replace
import sys

from modelerr_ros.core import lp
from modelerr_ros.core.errors import InfeasibleError, SolverError
from modelerr_ros.core.lp import _smallest, RowBlock, solve_tolerances
from modelerr_ros.core.solver import _rows, estimate, EstimateOptions
from modelerr_ros.examples import f16
import numpy as np
import pytest

pytest.importorskip('highspy', reason='highspy is an install requirement (setup.py)')

# the two backends pass HiGHS the same model and options: the answers agree to rounding
RTOL = 1e-9


def _random(R, Q, seed, zero_frac=0.3, upper=False):
    rng = np.random.default_rng(seed)
    coef = np.abs(rng.normal(size=(R, Q))) ** rng.uniform(0.5, 3.0)
    coef[rng.random(coef.shape) < zero_frac] = 0.0
    coef[~coef.any(axis=1), rng.integers(Q)] = 1.0    # no all-zero row: those are infeasible
    b = coef @ rng.uniform(0.0, 1.0, Q) * rng.uniform(0.0, 1.0, R) ** 2
    b[rng.random(R) < 0.1] = 0.0
    cost = rng.uniform(0.5, 2.0, Q)
    G = np.where(rng.random(Q) < 0.5, 3.0, np.inf) if upper else None
    return coef, b, cost, G


def _degenerate_vertex():
    """Many rows through the one optimal vertex t = (1, 1, 1) (primal degenerate, unique)."""
    rng = np.random.default_rng(7)
    coef = np.abs(rng.normal(size=(60, 3)))
    b = coef.sum(axis=1)                     # every row active at (1, 1, 1)
    b[30:] *= 0.5                            # and half of them slack there
    return coef, b, np.ones(3), None


def _duplicate_rows():
    """Each row three times (duplicates, the same LP)."""
    coef, b, cost, _ = _random(40, 5, 11)
    return np.repeat(coef, 3, axis=0), np.repeat(b, 3), cost, None


def _zero_rows():
    """All-zero rows with b = 0 (no row) among ordinary ones."""
    coef, b, cost, _ = _random(200, 4, 12)
    coef[::7] = 0.0
    b[::7] = 0.0
    return coef, b, cost, None


def _scaled_columns():
    """Columns 10 decades apart (the scaling by F and by the row maxima at work)."""
    coef, b, cost, _ = _random(300, 6, 13)
    s = 10.0 ** np.arange(-5, 1)
    return coef * s, b, cost / s, None


LPS = {
    'random-50x3': lambda: _random(50, 3, 1),
    'random-400x7': lambda: _random(400, 7, 2),
    'random-3000x7': lambda: _random(3000, 7, 3),
    'random-2000x12-dense': lambda: _random(2000, 12, 4, zero_frac=0.0),
    'random-800x7-upper-bounds': lambda: _random(800, 7, 5, upper=True),
    'degenerate-vertex': _degenerate_vertex,
    'duplicate-rows': _duplicate_rows,
    'zero-rows': _zero_rows,
    'scaled-columns': _scaled_columns,
}


@pytest.fixture
def backend(monkeypatch):
    """Set ``lp.BACKEND`` for the test (restored afterwards)."""
    def use(name):
        monkeypatch.setattr(lp, 'BACKEND', name)
    return use


def _solve_both(backend, problem, method):
    coef, b, cost, G = problem
    out = {}
    for name in ('linprog', 'highspy'):
        backend(name)
        out[name] = solve_tolerances(coef, b, cost, G, method=method)
    return out['linprog'], out['highspy']


@pytest.mark.parametrize('method', ['generation', 'full', 'heuristic'])
@pytest.mark.parametrize('name', list(LPS), ids=list(LPS))
def test_backends_give_the_same_tolerances(backend, name, method):
    problem = LPS[name]()
    ref, got = _solve_both(backend, problem, method)
    np.testing.assert_allclose(got.tolerances, ref.tolerances, rtol=RTOL, atol=0)
    np.testing.assert_allclose(got.objective, ref.objective, rtol=RTOL)
    assert (got.rows_used, got.rows_active, got.iterations, got.outside) == \
        (ref.rows_used, ref.rows_active, ref.iterations, ref.outside)
    coef, b, _, G = problem
    if method != 'heuristic':
        assert np.all(coef @ got.tolerances >= b), 'every row holds after the bump'
    if G is not None:
        assert np.all(got.tolerances <= G * (1 + 1e-9))


def test_degenerate_vertex_is_found_by_both(backend):
    """Closed form: every row passes through (1, 1, 1), which is optimal (cost ones)."""
    coef, b, cost, _ = _degenerate_vertex()
    for name in ('linprog', 'highspy'):
        backend(name)
        res = solve_tolerances(coef, b, cost, method='full')
        np.testing.assert_allclose(res.tolerances, 1.0, rtol=1e-9)  # solver tolerance 1e-9


@pytest.mark.parametrize('name', ['linprog', 'highspy'])
def test_infeasible_lp_raises_infeasible_in_both(backend, name):
    """The row tau_1 >= 1 with the bound tau_1 <= 0.75: no tau meets it."""
    backend(name)
    a = np.array([[1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(InfeasibleError, match='raise the upper bounds'):
        lp._solve(a, np.array([0.75, np.inf]))


@pytest.mark.parametrize('name', ['linprog', 'highspy'])
def test_unmeetable_rows_are_named_before_any_solve(backend, name):
    """An all-zero row with b > 0 and a row beyond the upper bounds: the same message."""
    backend(name)
    coef = np.array([[1.0, 1.0], [0.0, 0.0], [1.0, 0.0]])
    b = np.array([1.0, 0.5, 0.0])
    with pytest.raises(InfeasibleError, match=r'row 1 .*all sensitivities are zero'):
        solve_tolerances(coef, b, [1.0, 1.0])
    with pytest.raises(InfeasibleError, match=r'row 0 .*upper bounds .* raise them'):
        solve_tolerances(coef[:1], b[:1], [1.0, 1.0], upper=[0.2, 0.2])


def test_auto_falls_back_to_linprog_without_highspy(backend, monkeypatch):
    coef, b, cost, _ = _random(500, 7, 21)
    backend('highspy')
    want = solve_tolerances(coef, b, cost)
    backend('auto')
    monkeypatch.setitem(sys.modules, 'highspy', None)    # import highspy now fails
    calls = []
    run = lp._run_linprog
    monkeypatch.setattr(lp, '_run_linprog', lambda *a: calls.append(1) or run(*a))

    def no_highs(*args):
        raise AssertionError('highspy was used although it cannot be imported')
    monkeypatch.setattr(lp, '_run_highs', no_highs)
    got = solve_tolerances(coef, b, cost)
    assert len(calls) == got.iterations >= 1
    np.testing.assert_allclose(got.tolerances, want.tolerances, rtol=RTOL, atol=0)


def test_auto_uses_highspy_when_installed(backend, monkeypatch):
    backend('auto')

    def no_linprog(*args):
        raise AssertionError('linprog was used although highspy is installed')
    monkeypatch.setattr(lp, '_run_linprog', no_linprog)
    coef, b, cost, _ = _random(300, 5, 22)
    assert solve_tolerances(coef, b, cost).status == 'optimal'


def test_highspy_backend_without_highspy_names_the_package(backend, monkeypatch):
    backend('highspy')
    monkeypatch.setitem(sys.modules, 'highspy', None)
    with pytest.raises(SolverError, match=r'highspy package is not installed: pip install'):
        lp._solve(np.ones((2, 2)), np.full(2, np.inf))


def test_status_codes_follow_linprog():
    """Every HiGHS model status maps to the code scipy's linprog gives it."""
    import highspy
    from scipy.optimize import _linprog_highs as sl
    from scipy.optimize._highspy import _core as sc

    for member, value in highspy.HighsModelStatus.__members__.items():
        theirs = getattr(sc.HighsModelStatus, member, None)
        if theirs is None:      # a status newer than scipy's HiGHS: scipy's 'unrecognized'
            assert lp._scipy_status(highspy, value) == 4, member
            continue
        want = sl._highs_to_scipy_status_message(theirs, '')[0]
        assert lp._scipy_status(highspy, value) == want, member


@pytest.mark.parametrize('name', ['linprog', 'highspy'])
def test_other_failure_is_a_solver_error_naming_the_status(backend, monkeypatch, name):
    backend(name)
    fail = (lambda *a: (4, 'numerical trouble', None))
    monkeypatch.setattr(lp, '_run_linprog' if name == 'linprog' else '_run_highs', fail)
    with pytest.raises(SolverError, match=r'status 4: numerical trouble'):
        lp._solve(np.ones((3, 2)), np.full(2, np.inf))


@pytest.mark.parametrize('model_name', ['open-loop', 'observer'])
def test_f16_estimate_equals_the_linprog_path(backend, model_name):
    """The whole estimate (correction, rows, generation, coverage) through both backends."""
    if model_name == 'open-loop':
        model = f16.f16_model()
        recs = [f16.simulate(duration=200.0, seed=0, model=model)[0]]
    else:
        model = f16.f16_observer_model()
        recs = [f16.simulate(duration=150.0, seed=s, noise=True)[0] for s in (1, 2)]
    out = {}
    for name in ('linprog', 'highspy'):
        backend(name)
        out[name] = estimate(model, recs, EstimateOptions())
    ref, got = out['linprog'], out['highspy']
    np.testing.assert_allclose(got.tolerances, ref.tolerances, rtol=RTOL, atol=0)
    np.testing.assert_allclose(got.corrections, ref.corrections, rtol=RTOL, atol=0)
    np.testing.assert_allclose(got.lp.objective, ref.lp.objective, rtol=RTOL)
    assert got.lp.rows_used == ref.lp.rows_used
    assert got.coverage == ref.coverage


# ---------------------------------------------------------------- the row passes

def _plain_violated(lhs, ids, in_set, k):
    """Return the k most violated rows not in the set, ties by id: a sort of every row."""
    cand = [i for i in range(lhs.size) if lhs[i] < 1.0 - 1e-9 and ids[i] not in set(in_set)]
    cand.sort(key=lambda i: (lhs[i], ids[i]))
    return sorted(cand[:k])


@pytest.mark.parametrize('seed', [0, 1, 2], ids=['seed0', 'seed1', 'seed2'])
def test_violated_rows_match_a_plain_sort(seed):
    rng = np.random.default_rng(seed)
    R, Q = 900, 4
    coef = np.round(np.abs(rng.normal(size=(R, Q))) * 4) / 4     # many equal rows: ties
    b = np.round(rng.uniform(0, 2, R) * 4) / 4
    cost = np.ones(Q)
    blk = RowBlock(coef, b, cost, np.full(Q, np.inf), 1000, str)
    ids = 1000 + blk.pos
    for _ in range(4):
        tau = rng.uniform(0.0, 0.6, Q)
        # the block's products of the rows: a @ tau in another order of the same sums
        lhs = blk._products(tau)
        np.testing.assert_allclose(lhs, blk.a @ tau, rtol=1e-14, atol=0)
        viol = np.flatnonzero(lhs < 1 - 1e-9)
        in_set = np.sort(rng.choice(ids[viol], size=viol.size // 3, replace=False))
        got_ids, got_lhs, got_a = blk.violated(tau, in_set, 25)
        want = _plain_violated(lhs, ids, in_set, 25)
        np.testing.assert_array_equal(got_ids, ids[want])
        np.testing.assert_array_equal(got_lhs, lhs[want])
        np.testing.assert_array_equal(got_a, blk.a[want])
        assert blk.lowest(tau) == lhs.min()


def test_kept_products_follow_tau():
    """After violated, lowest and finish with the same tau and with another one."""
    coef, b, cost, _ = _random(500, 5, 31)
    blk = RowBlock(coef, b, cost, np.full(5, np.inf), 0, str)
    t1, t2 = np.full(5, 0.3), np.full(5, 0.7)
    blk.violated(t1, np.array([], dtype=np.int64), 10)
    assert blk.lowest(t2) == blk._products(t2).min()
    assert blk.lowest(t1) == blk._products(t1).min()
    t = t2 / cost
    worst, outside, active = blk.finish(t2, 1.5, t)
    lhs = blk._products(t2) * 1.5
    assert worst == np.max(blk.b / (blk.coef @ t))
    assert outside == np.count_nonzero(lhs < 1 - 1e-9)
    assert active == np.count_nonzero(np.abs(lhs - 1) <= 1e-7)


@pytest.mark.parametrize('upper', [None, [np.inf, 0.5, np.inf]], ids=['no-bounds', 'bounds'])
def test_check_counts_the_unmeetable_rows(upper):
    """Brute force: a row is unmeetable when sum_q a_q ub_q < 1 (0 * inf counts as 0)."""
    coef = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    b = np.array([1.0, 1.0, 1.0, 0.0])
    ub = np.full(3, np.inf) if upper is None else np.asarray(upper)
    blk = RowBlock(coef, b, np.ones(3), ub, 0, lambda i: f'row {i}')
    bad = [i for i in range(3) if sum(c * u for c, u in zip(coef[i], ub) if c > 0) < 1.0]
    n_pos, n_bad, label, residual, all_zero = blk.check()
    assert (n_pos, n_bad, label, residual, all_zero) == (3, len(bad), 'row 0', 1.0, True)


def test_stream_rows_keep_their_warm_start_and_held_rows():
    """Rows that start from given rows (the streaming solver's): the same answer."""
    coef, b, cost, _ = _random(2000, 7, 41)
    ub = np.full(7, np.inf)
    plain = lp.generate(lambda fn, *a: [fn(RowBlock(coef, b, cost, ub, 0, str), *a)],
                        cost, ub)
    src = RowBlock(coef, b, cost, ub, 0, str, start=np.array([3, 5, 8, 13]))
    res = lp.generate(lambda fn, *a: [getattr(src, fn.__name__)(*a)
                                      if getattr(RowBlock, fn.__name__, None) is fn
                                      else fn(src, *a)], cost, ub)
    np.testing.assert_allclose(res.tolerances, plain.tolerances, rtol=1e-9, atol=0)
    assert src.held is not None and src.held.size == res.rows_used


def test_smallest_orders_ties_by_position_as_by_id():
    """_smallest with positions or with offset ids (both rising) picks the same rows."""
    rng = np.random.default_rng(5)
    key = rng.integers(0, 5, 300).astype(float)
    pos = np.sort(rng.choice(1000, 300, replace=False))
    for k in (1, 7, 60, 299):
        np.testing.assert_array_equal(_smallest(key, pos, k), _smallest(key, 12345 + pos, k))
        order = np.lexsort((pos, key))[:k]
        np.testing.assert_array_equal(_smallest(key, pos, k), np.sort(order))


# ---------------------------------------------------------------- the stacked rows

@pytest.mark.parametrize('settle', [0, 4], ids=['open-loop', 'settle-4'])
def test_rows_match_the_definition(settle):
    """Rows b = max(|y - y_n| - nu, 0) per sample and output, 0 where missing or settling."""
    model = f16.f16_model()
    recs = [f16.simulate(duration=d, seed=s, model=model)[0] for s, d in ((0, 20.0), (1, 8.0))]
    y = np.array(recs[1].y)
    y[3, 1] = np.nan                          # a missing output
    recs[1] = replace(recs[1], y=y)
    from modelerr_ros.core.sensitivity import sensitivities
    sens = [sensitivities(model, r.u) for r in recs]
    noise = np.array([1e-4, 2e-4, 3e-4])
    for n in (1, 2):
        coef, b, e = _rows(sens[:n], recs[:n], noise, settle)
        want_b, want_e = [], []
        for r, s in zip(recs[:n], sens[:n]):
            for p in range(r.N):
                for o in range(model.m):
                    ee = r.y[p, o] - s.yn[p, o] if p >= settle else np.nan
                    want_e.append(ee)
                    want_b.append(0.0 if np.isnan(ee) else max(abs(ee) - noise[o], 0.0))
        np.testing.assert_array_equal(b, want_b)
        np.testing.assert_array_equal(e, want_e)
        np.testing.assert_array_equal(coef, np.concatenate(
            [s.coef.reshape(-1, model.Q) for s in sens[:n]]))


def _plain_outliers(ratio, N, m, factor, half):
    """Run the ratio test sample by sample: each positive ratio against its neighbours."""
    out = []
    block = ratio.reshape(N, m)
    for o in range(m):
        series = block[:, o]
        for p in np.flatnonzero(series > 0):
            neigh = np.concatenate([series[max(0, p - half):p], series[p + 1:p + half + 1]])
            ref = float(np.median(neigh)) if neigh.size else 0.0
            if series[p] > factor * ref:
                out.append((o, int(p), float(series[p]), ref))
    return out


@pytest.mark.parametrize('N,half', [(400, 5), (400, 1), (7, 5), (11, 5), (300, 0)],
                         ids=['long', 'half-1', 'shorter-than-window', 'one-window', 'half-0'])
def test_outlier_test_matches_the_sample_by_sample_rule(N, half):
    from modelerr_ros.core.records import Record
    from modelerr_ros.core.solver import _outliers
    rng = np.random.default_rng(N + half)
    m, Q = 3, 4
    coef = np.abs(rng.normal(size=(N * m, Q)))
    coef[rng.random(N * m) < 0.05] = 0.0                     # ratio inf there
    b = np.round(rng.uniform(0, 1, N * m) ** 4 * 8) / 8      # zeros and ties
    b[rng.random(N * m) < 0.02] *= 50.0                      # spikes
    scale = np.ones(Q)
    rec = Record(name='r', time=np.arange(N) * 0.1, u=np.zeros((N, 1)), y=np.zeros((N, m)))
    reject, found = _outliers(coef, b, scale, [rec], ['a', 'b', 'c'], 10.0, half)
    with np.errstate(divide='ignore', invalid='ignore'):
        d = coef @ scale
        ratio = np.where(b > 0, np.where(d > 0, b / d, np.inf), 0.0)
    want = _plain_outliers(ratio, N, m, 10.0, half)
    assert [(['a', 'b', 'c'].index(f.output), f.sample, f.ratio, f.reference)
            for f in found] == want
    assert sorted(np.flatnonzero(reject)) == sorted(p * m + o for o, p, _, _ in want)
    assert want, 'the table has outliers to find'


def test_check_without_bounds_matches_the_sum_on_odd_rows():
    """NaN, negative and zero coefficients: the shortcut counts what the full sum counts."""
    rng = np.random.default_rng(9)
    coef = rng.normal(size=(400, 4))
    coef[rng.random(coef.shape) < 0.3] = 0.0
    coef[rng.random(coef.shape) < 0.05] = np.nan
    coef[::13] = 0.0
    coef[5] = [-1.0, 2.0, -3.0, 0.0]          # sum below 0, one positive entry: met
    coef[6] = [-1.0, np.nan, 0.0, 0.0]        # none positive: not met
    b = rng.uniform(0.1, 1.0, 400)
    ub = np.full(4, np.inf)
    blk = RowBlock(coef, b, np.ones(4), ub, 0, lambda i: f'row {i}')
    with np.errstate(invalid='ignore'):
        reach = np.where(blk.a > 0, blk.a * ub, 0.0).sum(axis=1)
    bad = np.flatnonzero(reach < 1.0)
    assert 6 in bad and 5 not in bad
    assert blk.check() == (400, bad.size, f'row {bad[0]}', b[bad[0]],
                           bool(np.all(blk.a[bad[0]] == 0)))


def test_unknown_backend_is_named(backend):
    backend('glpk')
    with pytest.raises(ValueError, match=r"LP backend 'glpk' is unknown: use one of"):
        lp._solve(np.ones((2, 2)), np.full(2, np.inf))


@pytest.mark.parametrize('bound', [np.nan, -np.inf], ids=['nan', 'minus-inf'])
def test_non_finite_upper_bounds_read_as_none_by_both(backend, bound):
    """A non-finite upper bound is none for linprog, and for the direct call too."""
    a = np.array([[1.0, 0.5], [0.2, 1.0]])
    out = []
    for name in ('linprog', 'highspy'):
        backend(name)
        out.append(lp._solve(a, np.array([bound, np.inf])))
    np.testing.assert_allclose(out[1], out[0], rtol=RTOL, atol=0)


def test_a_reused_highs_solves_as_a_new_one(monkeypatch):
    """Small LPs share one HiGHS per thread: each answer is a new instance's, bit for bit."""
    hs = lp._highspy()       # an install requirement
    lps = []
    for R, Q, seed, upper in [(140, 7, 1, False), (60, 3, 2, True), (400, 12, 3, False),
                              (140, 7, 1, False)]:
        coef, b, cost, G = _random(R, Q, seed, upper=upper)
        pos = b > 0
        a = coef[pos] / (b[pos, None] * cost[None, :])
        big = a.max(axis=1)
        ub = np.full(Q, np.inf) if G is None else G * cost
        lps.append((-(a / big[:, None]), -1.0 / big, ub))
    reused = [lp._run_highs(hs, *args) for args in lps]
    assert lp._highs_instance(hs, small=True) is lp._highs_instance(hs, small=True)
    monkeypatch.setattr(lp, '_highs_instance',
                        lambda hs, small: getattr(hs, '_Highs', hs.Highs)())
    for args, got in zip(lps, reused):
        new = lp._run_highs(hs, *args)
        assert got[0] == new[0] == 0
        np.testing.assert_array_equal(got[2], new[2])


@pytest.mark.parametrize('all_positive', [True, False], ids=['every b > 0', 'some b = 0'])
def test_rows_put_in_the_lp_are_the_scaled_rows(all_positive):
    """The rows easiest and violated hand out are those of ``a`` bit for bit, made or not."""
    coef, b, cost, _ = _random(600, 6, 41)
    if all_positive:
        b = np.where(b > 0, b, 0.5)
    lazy = RowBlock(coef, b, cost, np.full(6, np.inf), 0, str)
    ready = RowBlock(coef, b, cost, np.full(6, np.inf), 0, str)
    ready.a      # made before any pass
    assert lazy._a is None
    for fn, args in ((RowBlock.easiest, (40,)),
                     (RowBlock.violated, (np.full(6, 0.2), np.array([], dtype=np.int64), 40))):
        got, want = fn(lazy, *args), fn(ready, *args)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)
        # ids are offset (0) + the row's index; its place among the rows with b > 0
        np.testing.assert_array_equal(got[2], ready.a[np.searchsorted(ready.pos, got[0])])
    assert lazy._a is None      # the generation never made the whole scaled matrix
