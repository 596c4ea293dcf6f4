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

"""The batched exponential and the discretisation's derivatives against scipy."""

from modelerr_ros.core import expm as ex, frechet as fr, model as mo
from modelerr_ros.core.frechet import expm_batch, zoh_derivatives
from modelerr_ros.core.model import model_from_dict
from modelerr_ros.examples import f16
import numpy as np
import pytest
import scipy.linalg

# scaling and squaring against scipy's (another degree choice and scaling): rounding, a few
# units in the 14th digit of the largest entry
RTOL = 1e-12


@pytest.mark.parametrize('scale', [0.0, 1e-3, 1.0, 5.0], ids=['zero', 'tiny', 'unit', 'large'])
def test_expm_batch_equals_scipy_per_matrix(scale):
    rng = np.random.default_rng(int(scale * 10) + 1)
    X = rng.normal(size=(5, 6, 6)) * scale
    X[0] = np.triu(X[0], 1)                        # nilpotent: a finite sum
    got = expm_batch(X)
    for x, g in zip(X, got):
        ref = scipy.linalg.expm(x)
        np.testing.assert_allclose(g, ref, rtol=RTOL, atol=RTOL * np.abs(ref).max())


def test_expm_batch_of_a_nilpotent_matrix_is_its_series():
    N = np.array([[0.0, 2.0, 1.5], [0.0, 0.0, -3.0], [0.0, 0.0, 0.0]])
    want = np.eye(3) + N + N @ N / 2.0
    np.testing.assert_allclose(expm_batch(N[None])[0], want, rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize('X, match', [
    (np.zeros((2, 3)), 'expected a stack of square matrices'),
    (np.zeros((2, 3, 4)), 'expected a stack of square matrices'),
    (np.full((1, 2, 2), np.nan), 'must be finite'),
], ids=['two-dimensional', 'not square', 'NaN'])
def test_expm_batch_refuses_bad_stacks(X, match):
    with pytest.raises(ValueError, match=match):
        expm_batch(X)


@pytest.mark.parametrize('balanced', [False, True], ids=['plain', 'balanced'])
def test_zoh_derivatives_equal_scipy_frechet(balanced):
    model = f16.f16_model()
    n, r, dt = model.n, model.r, model.dt
    dyn = [model.uncertain[q] for q in model.dynamic_index]
    entries = [(e.matrix, e.row, e.col) for e in dyn]
    scaling = 2.0 ** np.arange(-2, n + r - 2) if balanced else None
    G, H = zoh_derivatives(model.A, model.B, dt, entries, scaling)
    X = np.zeros((n + r, n + r))
    X[:n, :n], X[:n, n:] = model.A * dt, model.B * dt
    for j, (mat, row, col) in enumerate(entries):
        E = np.zeros_like(X)
        E[row, col if mat == 'A' else n + col] = dt
        _, L = scipy.linalg.expm_frechet(X, E)
        np.testing.assert_allclose(G[j], L[:n, :n], rtol=RTOL, atol=RTOL * np.abs(L).max())
        np.testing.assert_allclose(H[j], L[:n, n:], rtol=RTOL, atol=RTOL * np.abs(L).max())


# ----------------------------------------------------------------- tiny entries, huge directions


def _tiny_entry_model(eps):
    return model_from_dict({
        'name': 'tiny', 'dt': 0.1, 'states': ['x0', 'x1'], 'inputs': ['u'], 'outputs': ['y'],
        'A': [[-1.0, eps], [0.3, -2.0]], 'B': [[1.0], [1.0]], 'C': [[1.0, 1.0]],
        'uncertain': [{'name': 'a01', 'matrix': 'A', 'row': 0, 'col': 1, 'weight': 1.0},
                      {'name': 'b00', 'matrix': 'B', 'row': 0, 'col': 0, 'weight': 1.0}]})


def _scipy_derivatives(model):
    """G, H from scipy.linalg.expm_frechet of the unbalanced, unscaled pair (the reference)."""
    n, r, dt = model.n, model.r, model.dt
    X = np.zeros((n + r, n + r))
    X[:n, :n], X[:n, n:] = model.A * dt, model.B * dt
    G, H = [], []
    for q in model.dynamic_index:
        e = model.uncertain[q]
        E = np.zeros_like(X)
        E[e.row, e.col if e.matrix == 'A' else n + e.col] = dt
        _, L = scipy.linalg.expm_frechet(X, E)
        G.append(L[:n, :n])
        H.append(L[:n, n:])
    return np.array(G), np.array(H)


def _complex_step_derivatives(model, h=1e-30):
    """G, H by the complex step on scipy.linalg.expm (independent of the Frechet code)."""
    n, r, dt = model.n, model.r, model.dt
    X = np.zeros((n + r, n + r), dtype=complex)
    X[:n, :n], X[:n, n:] = model.A * dt, model.B * dt
    G, H = [], []
    for q in model.dynamic_index:
        e = model.uncertain[q]
        Xh = X.copy()
        Xh[e.row, e.col if e.matrix == 'A' else n + e.col] += 1j * h * dt
        L = scipy.linalg.expm(Xh).imag / h
        G.append(L[:n, :n])
        H.append(L[:n, n:])
    return np.array(G), np.array(H)


def _hide_extension(monkeypatch):
    for m in (ex, fr, mo):
        monkeypatch.setattr(m, '_matexp', None)


@pytest.mark.parametrize('path', ['compiled', 'numpy'])
@pytest.mark.parametrize('eps', [0.0, 1e-25, 1e-40, 1e-50, 1e-60, 1e-200],
                         ids=['0', '1e-25', '1e-40', '1e-50', '1e-60', '1e-200'])
def test_tiny_entry_keeps_every_derivative(eps, path, monkeypatch):
    """
    A tiny A entry that the balancing scales by 2^72 (or more) leaves the derivatives exact.

    Its direction in the balanced pair used to be 1e20 against an X of norm 0.2, so the one
    scaling of the stack took 67 squarings and every derivative came out 0 (1e-60).
    """
    model = _tiny_entry_model(eps)
    if path == 'numpy':
        _hide_extension(monkeypatch)
    disc = model.discretize()
    G, H = _scipy_derivatives(model)
    Gc, Hc = _complex_step_derivatives(model)
    # the two references agree to rounding; the derivatives are of norm 0.1 with no squaring:
    # a few units of rounding of the largest entry
    for got, want, name in ((disc.G, G, 'G'), (disc.H, H, 'H'), (disc.G, Gc, 'G cs'),
                            (disc.H, Hc, 'H cs')):
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * np.abs(want).max(),
                                   err_msg=name)
    # and the value of the entry exactly 0 (its derivatives move by eps at most)
    want_h = _scipy_derivatives(_tiny_entry_model(0.0))[1]
    np.testing.assert_allclose(disc.H, want_h, rtol=RTOL, atol=RTOL * np.abs(want_h).max())


@pytest.mark.parametrize('exponent', [-1010, -300, -60, 60, 300, 1010],
                         ids=['2^-1010', '2^-300', '2^-60', '2^60', '2^300', '2^1010'])
def test_direction_scale_does_not_matter(exponent, monkeypatch):
    """
    A balancing that leaves X alone but scales the inputs' columns scales each B direction.

    The pair's derivative is linear in it: the results are those of no balancing, to rounding,
    on both paths (the scaling is chosen from X's norm, E_j brought to it by a power of two).
    """
    model = f16.f16_model()
    n, r, dt = model.n, model.r, model.dt
    A, B = model.A, np.zeros_like(model.B)     # B = 0: the inputs' scaling changes E_j only
    entries = [('B', 0, 0), ('B', 3, 0), ('A', 1, 3)]
    scaling = np.concatenate([np.ones(n), np.full(r, 2.0 ** exponent)])
    want = fr.zoh_derivatives(A, B, dt, entries)
    fast = fr.zoh_derivatives(A, B, dt, entries, scaling)
    _hide_extension(monkeypatch)
    slow = fr.zoh_derivatives(A, B, dt, entries, scaling)
    for a, b, c, name in zip(fast, slow, want, 'GH'):
        # C and numpy: the same steps, the sums in another order (rounding)
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * np.abs(b).max(), err_msg=name)
        np.testing.assert_allclose(a, c, rtol=RTOL, atol=RTOL * np.abs(c).max(), err_msg=name)


def test_expm_batch_scaling_from_a_given_norm():
    """``norm`` sets the scaling: a larger one squares more, the same exponential to rounding."""
    X = np.random.default_rng(70).normal(size=(3, 5, 5))
    ref = [scipy.linalg.expm(x) for x in X]
    for norm in (None, 100.0, 1e6):
        got = expm_batch(X, norm)
        for g, want in zip(got, ref):
            # up to 18 squarings of a Pade approximant at a tiny norm: ~2^18 u at most
            np.testing.assert_allclose(g, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())
