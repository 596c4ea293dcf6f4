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

"""The numpy matrix exponential against scipy's, closed forms and exact finite sums."""

import decimal
from fractions import Fraction
import math

from modelerr_ros.core.expm import _exp_divided_difference, balanced, expm, pade_structure
from modelerr_ros.core.model import load_model, model_from_dict
from modelerr_ros.examples import f16
import numpy as np
import pytest
import scipy.linalg

RTOL = 1e-13   # the same algorithm as scipy's: the two differ by rounding only


def _rng(seed):
    return np.random.default_rng(seed)


def _f16_blocks():
    """Return the two block matrices ``discretize`` exponentiates for the shipped F-16 model."""
    model = load_model('config/f16_longitudinal.yaml')
    n, r, T = model.n, model.r, model.dt
    zoh = np.zeros((2 * n + r, 2 * n + r))
    zoh[:n, :n] = model.A
    zoh[:n, n:2 * n] = np.eye(n)
    zoh[:n, 2 * n:] = model.B
    dyn = [model.uncertain[q] for q in model.dynamic_index]
    d, k = n + r, len(dyn)
    big = np.zeros(((k + 1) * d, (k + 1) * d))
    for j in range(k + 1):
        big[j * d:j * d + n, j * d:j * d + n] = model.A * T
        big[j * d:j * d + n, j * d + n:(j + 1) * d] = model.B * T
    for j, e in enumerate(dyn, start=1):
        big[e.row, j * d + (e.col if e.matrix == 'A' else n + e.col)] = T
    return zoh * T, big


def _badly_scaled(seed, n, spread):
    D = np.diag(10.0 ** np.linspace(-spread, spread, n))
    return D @ (_rng(seed).standard_normal((n, n)) * 0.5) @ np.linalg.inv(D)


F16_ZOH, F16_FRECHET = _f16_blocks()

# (id, matrix): scipy.linalg.expm is the reference
SCIPY_TABLE = [
    ('f16-zoh', F16_ZOH),
    ('f16-frechet-block', F16_FRECHET),
    ('f16-zoh-10s', F16_ZOH * 50.0),                 # a long sample interval: squarings
    ('pade3', _rng(1).standard_normal((4, 4)) * 1e-3),
    ('pade5', _rng(2).standard_normal((4, 4)) * 0.05),
    ('pade7', _rng(3).standard_normal((4, 4)) * 0.2),
    ('pade9', _rng(4).standard_normal((4, 4)) * 0.45),
    ('pade13', _rng(5).standard_normal((6, 6))),
    ('badly-scaled-1e3', _badly_scaled(6, 6, 3.0)),
    ('badly-scaled-1e6', _badly_scaled(7, 5, 6.0)),
    ('large-norm-stable', -40.0 * np.eye(5) + 10.0 * _rng(8).standard_normal((5, 5))),
    ('nilpotent-small', np.triu(_rng(10).standard_normal((5, 5)), 1)),
    ('upper-triangular', np.triu(_rng(11).standard_normal((6, 6)) * 3.0)),
    ('lower-triangular', np.tril(_rng(12).standard_normal((6, 6)) * 3.0)),
    ('upper-repeated-diag', np.triu(np.ones((4, 4))) * 2.5),
    ('integrator-chain', np.diag([1.0, 1.0, 1.0], 1) * 7.0),
    ('diagonal', np.diag([-3.0, 0.5, 2.0])),
    ('zero', np.zeros((4, 4))),
    ('one-by-one', np.array([[-1.7]])),
    ('rank-one', np.outer([1.0, 2.0, -1.0], [0.5, -0.25, 3.0])),
]


@pytest.mark.parametrize('a', [m for _, m in SCIPY_TABLE], ids=[i for i, _ in SCIPY_TABLE])
def test_expm_equals_scipy(a):
    want = scipy.linalg.expm(a)
    got = expm(a)
    assert got.shape == want.shape
    # relative to the largest entry: tiny entries of a large exponential carry its rounding
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * np.max(np.abs(want)))


def test_table_covers_every_pade_degree_and_scaling():
    """The table exercises each branch of the degree choice, with and without squaring."""
    chosen = {pade_structure(balanced(a)[0])[:2] for _, a in SCIPY_TABLE
              if a.shape[0] > 1 and np.any(a != np.diag(np.diag(a)))}
    assert {m for m, _ in chosen} == {3, 5, 7, 9, 13}
    assert any(s == 0 for m, s in chosen if m == 13) and any(s > 3 for _, s in chosen)


def _exact_nilpotent_exp(a):
    """exp(N) = sum_{k < n} N^k / k! in exact rational arithmetic, rounded once."""
    n = a.shape[0]
    N = [[Fraction(x) for x in row] for row in a.tolist()]
    total = [[Fraction(int(i == j)) for j in range(n)] for i in range(n)]
    power = [row[:] for row in total]
    for k in range(1, n):
        power = [[sum(power[i][q] * N[q][j] for q in range(n)) for j in range(n)]
                 for i in range(n)]
        total = [[total[i][j] + power[i][j] / math.factorial(k) for j in range(n)]
                 for i in range(n)]
    return np.array([[float(x) for x in row] for row in total])


@pytest.mark.parametrize('scale', [0.1, 1.0, 30.0, 300.0], ids=['0.1', '1', '30', '300'])
def test_nilpotent_equals_exact_finite_sum(scale):
    a = np.triu(_rng(20).standard_normal((7, 7)), 1) * scale
    want = _exact_nilpotent_exp(a)
    # the exact sum rounded once: a few units of the largest entry
    np.testing.assert_allclose(expm(a), want, rtol=1e-14, atol=1e-14 * np.max(np.abs(want)))


@pytest.mark.parametrize('w', [0.3, 5.0, 100.0], ids=['0.3', '5', '100'])
def test_rotation_generator_closed_form(w):
    got = expm(np.array([[0.0, w], [-w, 0.0]]))
    want = np.array([[math.cos(w), math.sin(w)], [-math.sin(w), math.cos(w)]])
    # a rotation has norm 1: the squarings of a large angle lose a few ulps per squaring
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * max(1.0, w))


@pytest.mark.parametrize('lam', [-2.0, 0.0, 1.5], ids=['-2', '0', '1.5'])
def test_jordan_block_closed_form(lam):
    n = 5
    a = lam * np.eye(n) + np.diag(np.ones(n - 1), 1)
    want = np.zeros((n, n))
    for k in range(n):
        want += np.diag(np.full(n - k, math.exp(lam) / math.factorial(k)), k)
    np.testing.assert_allclose(expm(a), want, rtol=1e-14, atol=0)


@pytest.mark.parametrize('scale', [3.0, 8.0], ids=['norm-30', 'norm-80'])
def test_symmetric_equals_eigendecomposition(scale):
    M = _rng(30).standard_normal((6, 6))
    a = scale * (M + M.T)
    lam, V = np.linalg.eigh(a)
    want = (V * np.exp(lam)) @ V.T
    # orthogonal eigenvectors: the reference carries rounding times max |eigenvalue| (< 50);
    # at norm 80 scipy.linalg.expm itself is 1.7e-12 off this reference (ours 6e-14)
    np.testing.assert_allclose(expm(a), want, rtol=0, atol=5e-13 * np.max(np.abs(want)))


def test_exp_of_sum_of_commuting_matrices():
    a = _rng(31).standard_normal((5, 5))
    b = 2.0 * a @ a - 0.5 * a     # a polynomial in a: commutes with it
    np.testing.assert_allclose(expm(a + b), expm(a) @ expm(b), rtol=1e-11,
                               atol=1e-11 * np.max(np.abs(expm(a + b))))   # a and b scaled


@pytest.mark.parametrize('spread', [2.0, 5.0, 9.0], ids=['1e2', '1e5', '1e9'])
def test_badly_scaled_entries_to_their_own_precision(spread):
    """exp(D M D^-1) = D exp(M) D^-1: every entry, however small, to its own precision."""
    M = _rng(40).standard_normal((6, 6))
    d = 2.0 ** np.round(np.linspace(-spread, spread, 6) * math.log2(10))   # exact scaling
    a = M * (d[:, None] / d[None, :])
    want = expm(M) * (d[:, None] / d[None, :])
    # balancing undoes D: the entries of exp(a) span 1e18 (at 1e9), yet each is accurate to
    # rounding; without it the small ones would carry the error of the largest
    np.testing.assert_allclose(expm(a), want, rtol=1e-13, atol=0)


def test_balancing_lowers_the_f16_norm():
    b, e = balanced(F16_ZOH)
    assert np.linalg.norm(b, 1) < np.linalg.norm(F16_ZOH, 1) / 100   # 107 -> below 1
    np.testing.assert_array_equal(b, F16_ZOH * np.exp2(e)[None, :] * np.exp2(-e)[:, None])
    assert np.all(e == np.round(e))                                   # powers of two: exact


def test_empty_and_bad_shapes():
    assert expm(np.zeros((0, 0))).shape == (0, 0)
    with pytest.raises(ValueError, match=r'square matrix, got shape \(2, 3\)'):
        expm(np.zeros((2, 3)))


def _scipy_discretize(model):
    """Return the discretisation as written with ``scipy.linalg.expm`` (the reference)."""
    n, r, T = model.n, model.r, model.dt
    zoh, big = np.zeros((2 * n + r, 2 * n + r)), None
    zoh[:n, :n] = model.A
    zoh[:n, n:2 * n] = np.eye(n)
    zoh[:n, 2 * n:] = model.B
    E = scipy.linalg.expm(zoh * T)
    dyn = [model.uncertain[q] for q in model.dynamic_index]
    d, k = n + r, len(dyn)
    big = np.zeros(((k + 1) * d, (k + 1) * d))
    for j in range(k + 1):
        big[j * d:j * d + n, j * d:j * d + n] = model.A * T
        big[j * d:j * d + n, j * d + n:(j + 1) * d] = model.B * T
    for j, e in enumerate(dyn, start=1):
        big[e.row, j * d + (e.col if e.matrix == 'A' else n + e.col)] = T
    F = scipy.linalg.expm(big)
    L = [F[:d, (j + 1) * d:(j + 2) * d] for j in range(k)]
    return (E[:n, :n], E[:n, n:2 * n], E[:n, 2 * n:], np.array([x[:n, :n] for x in L]),
            np.array([x[:n, n:] for x in L]))


def _all_entries_model():
    """Return the F-16 with every non-zero A and B entry uncertain (17 Frechet blocks)."""
    d = f16.f16_model().to_dict()
    d['uncertain'] = [{'name': f'{mat}{i}{j}', 'matrix': mat, 'row': i, 'col': j}
                      for mat in ('A', 'B') for i, row in enumerate(d[mat])
                      for j, v in enumerate(row) if v != 0.0]
    return model_from_dict(d)


@pytest.mark.parametrize('source', ['builtin', 'shipped-file', 'observer-file', 'all-entries'])
def test_discretize_equals_scipy_discretization(source):
    model = {'builtin': f16.f16_model,
             'shipped-file': lambda: load_model('config/f16_longitudinal.yaml'),
             'observer-file': lambda: load_model('config/f16_observer.yaml'),
             'all-entries': _all_entries_model}[source]()
    disc = model.discretize()
    Ad, BId, Bd, G, H = _scipy_discretize(model)
    for got, want in ((disc.Ad, Ad), (disc.BId, BId), (disc.Bd, Bd), (disc.G, G), (disc.H, H)):
        # the same algorithm: rounding only, far inside the project's 1e-9 for results
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * np.max(np.abs(want)))


# ----------------------------------------------------------------- far-apart diagonal entries


def _decimal_divided_difference(x1, x2):
    """(e^x2 - e^x1) / (x2 - x1) in 60-digit decimal arithmetic, rounded once (the reference)."""
    with decimal.localcontext() as ctx:
        ctx.prec = 60
        a, b = decimal.Decimal(x1), decimal.Decimal(x2)
        return float((b.exp() - a.exp()) / (b - a))


# (id, x1, x2): the sinh form overflows (|h| / 2 > 710) or its exp(mid) underflows
FAR_APART = [
    ('fast-pole-and-slow', -2000.0, -1.0),
    ('fast-pole-and-integrator', -1e4, 0.0),
    ('very-fast-pole', -1e6, 0.0),
    ('mid-underflows', -1500.0, -100.0),          # sinh(700) finite, exp(-800) = 0
    ('near-overflow', -1420.0, 709.0),            # sinh inf, exp(mid) finite: was inf
    ('reversed', 0.0, -3000.0),
    ('both-underflow', -5000.0, -2000.0),         # 0 is the nearest double
    ('overflows', 800.0, 2500.0),                 # the quotient itself overflows: inf
]


@pytest.mark.parametrize('x1, x2', [(a, b) for _, a, b in FAR_APART],
                         ids=[i for i, _, _ in FAR_APART])
def test_divided_difference_of_far_apart_entries(x1, x2):
    got = _exp_divided_difference(np.array([x1, x2]), np.array([x2 - x1]))[0]
    want = _decimal_divided_difference(x1, x2)     # inf where it overflows
    # exp, expm1 and a quotient: a few units of rounding (the arguments are exact integers)
    assert got == pytest.approx(want, rel=1e-15, abs=0.0) or got == want


def test_divided_difference_elsewhere_is_the_sinh_form_bit_for_bit():
    """Where the sinh form is a finite normal number it is kept: ordinary results unchanged."""
    rng = _rng(50)
    x = np.concatenate([rng.uniform(-50.0, 50.0, 200), [3.0, 3.0, -700.0, 700.0, 0.0]])
    h = np.diff(x)
    mid, half = 0.5 * (x[:-1] + x[1:]), 0.5 * h
    safe = np.where(half == 0.0, 1.0, half)
    want = np.exp(mid) * np.where(half == 0.0, 1.0, np.sinh(safe) / safe)
    np.testing.assert_array_equal(_exp_divided_difference(x, h), want)


def _upper_2x2_exp(a, b, c):
    """exp([[a, b], [0, c]]) in closed form (its off-diagonal: b times the divided difference)."""
    return np.array([[math.exp(a), b * _decimal_divided_difference(a, c)],
                     [0.0, math.exp(c)]])


@pytest.mark.parametrize('a, b, c', [(-2000.0, 3.0, -1.0), (-0.5, 2.0, -1600.0),
                                     (-1e4, 1.0, 0.0), (-1500.0, -7.0, -100.0)],
                         ids=['fast-first', 'fast-second', 'integrator', 'mid-underflows'])
def test_triangular_with_a_fast_pole_closed_form(a, b, c):
    got = expm(np.array([[a, b], [0.0, c]]))
    want = _upper_2x2_exp(a, b, c)
    assert np.all(np.isfinite(got))
    # the closed form rounded once; the squarings' fix-ups recompute these entries exactly
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)
    np.testing.assert_allclose(got, scipy.linalg.expm(np.array([[a, b], [0.0, c]])),
                               rtol=1e-13, atol=0)


def _fast_pole_model(A, B, entries, dt=1.0):
    n, r = len(A), len(B[0])
    return model_from_dict({
        'name': 'fast', 'dt': dt, 'states': [f'x{i}' for i in range(n)],
        'inputs': [f'u{i}' for i in range(r)], 'outputs': ['y'], 'A': A, 'B': B,
        'C': [[1.0] * n],
        'uncertain': [{'name': f'{m}{i}{j}', 'matrix': m, 'row': i, 'col': j, 'weight': 1.0}
                      for m, i, j in entries]})


def _first_order_zoh(a, dt):
    """Return (e^(a dt), (e^(a dt) - 1) / a, d/da of both) of x' = a x + u, in decimal."""
    with decimal.localcontext() as ctx:
        ctx.prec = 60
        A, T = decimal.Decimal(a), decimal.Decimal(dt)
        ead = (A * T).exp()
        bd = (ead - 1) / A
        return float(ead), float(bd), float(T * ead), float((T * ead * A - (ead - 1)) / A ** 2)


# G and H come from the pairs, up to 20 squarings of a decaying block without the triangular
# fix-ups: 2.3e-13 of the largest entry at -1e4; at -1e6 2.9e-11, where
# scipy.linalg.expm_frechet is as far off (the pairs' accuracy falls as ||A|| dt grows)
@pytest.mark.parametrize('poles, tol', [((-2000.0, -1.0), 1e-12), ((-1e4,), 1e-12),
                                        ((-1e6,), 1e-10), ((-3000.0, -0.5), 1e-12)],
                         ids=['diagonal-2000', 'one-state-1e4', 'one-state-1e6',
                              'diagonal-3000'])
def test_discretize_fast_pole_closed_form(poles, tol):
    """A diagonal A: every state is a first-order lag, Ad, Bd, BId, G and H in closed form."""
    n = len(poles)
    A = np.diag(poles).tolist()
    B = [[1.0 + i] for i in range(n)]
    entries = [('A', 0, 0), ('B', n - 1, 0)]
    disc = _fast_pole_model(A, B, entries).discretize()
    parts = [_first_order_zoh(p, 1.0) for p in poles]
    Ad = np.diag([q[0] for q in parts])
    BId = np.diag([q[1] for q in parts])
    Bd = BId @ np.array(B)
    G = np.zeros((2, n, n))
    G[0, 0, 0] = parts[0][2]
    H = np.zeros((2, n, 1))
    H[0, 0, 0] = parts[0][3] * B[0][0]
    H[1, n - 1, 0] = parts[n - 1][1]
    for got, want, name in ((disc.Ad, Ad, 'Ad'), (disc.BId, BId, 'BId'), (disc.Bd, Bd, 'Bd')):
        # the exponential's triangular fix-ups: the closed forms to rounding
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=0, err_msg=name)
    for got, want, name in ((disc.G, G, 'G'), (disc.H, H, 'H')):
        np.testing.assert_allclose(got, want, rtol=0, atol=tol * np.abs(want).max(),
                                   err_msg=name)


@pytest.mark.parametrize('order', ['transposed', 'fortran'])
def test_expm_of_a_non_c_ordered_array(order):
    M = _rng(60).standard_normal((5, 5))
    a = M.T if order == 'transposed' else np.asfortranarray(M)
    want = scipy.linalg.expm(np.array(a))
    got = expm(a)
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * np.max(np.abs(want)))
    # the same numbers as the C-ordered copy's (the compiled path took it)
    np.testing.assert_array_equal(got, expm(np.ascontiguousarray(a)))
