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

from modelerr_ros.core.frechet import expm_batch, zoh_derivatives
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
