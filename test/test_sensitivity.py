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

"""Sensitivities against finite differences, rapid against slow, streaming against batch."""

from conftest import random_input
from modelerr_ros.core.sensitivity import sensitivities, SensitivityFilter, simulate
import numpy as np
import pytest


def _fd(model, u, q, rel=1e-5):
    """Central finite difference of the simulated nominal output w.r.t. entry q."""
    h = rel * max(abs(model.nominal_values[q]), 1.0 / model.weights[q])
    dc = np.zeros(model.Q)
    dc[q] = h
    ys = []
    for sgn in (1.0, -1.0):
        mq = model.with_correction(sgn * dc)
        ys.append(simulate(mq, mq.discretize(), u)[1])
    return (ys[0] - ys[1]) / (2 * h)


def test_slow_sensitivities_equal_finite_differences_f16(f16_flight):
    model, rec, _ = f16_flight
    u = rec.u[:800]
    S = sensitivities(model, u).S
    for q in range(model.Q):
        fd = _fd(model, u, q)
        # rtol 1e-4 as the issue asks; atol 1e-4 of the entry's largest sensitivity guards
        # samples where the sensitivity crosses zero
        np.testing.assert_allclose(S[:, :, q], fd, rtol=1e-4,
                                   atol=1e-4 * np.abs(fd).max(),
                                   err_msg=model.uncertain[q].name)


def test_slow_sensitivities_equal_finite_differences_with_c_and_d(small_model):
    u = random_input(300, small_model.r, seed=5)
    x0 = np.array([0.3, -0.2])
    S = sensitivities(small_model, u, x0=x0).S
    for q, e in enumerate(small_model.uncertain):
        h = 1e-6
        dc = np.zeros(small_model.Q)
        dc[q] = h
        ys = [simulate(m, m.discretize(), u, x0)[1]
              for m in (small_model.with_correction(s * dc) for s in (1, -1))]
        fd = (ys[0] - ys[1]) / (2 * h)
        np.testing.assert_allclose(S[:, :, q], fd, rtol=1e-4, atol=1e-7, err_msg=e.name)
        if e.matrix in 'CD':
            other = [o for o in range(small_model.m) if o != e.row]
            assert np.all(S[:, other, q] == 0.0), 'C/D entries act on their own output only'


def test_index_alignment_first_effect_one_sample_later(small_model):
    """A/B perturbations first show at p = 1; C/D ones at p = 0 (METHOD.md section 2)."""
    u = np.ones((5, small_model.r))
    S = sensitivities(small_model, u).S
    dyn = small_model.dynamic_index
    assert np.all(S[0, :, dyn] == 0.0)
    b = small_model.entry_names.index('b21')
    assert np.any(S[1, :, b] != 0.0)
    d = small_model.entry_names.index('d21')
    assert S[0, 1, d] == 1.0


def test_rapid_not_below_slow_with_full_window(small_model):
    model = small_model.with_variation('rapid')
    u = random_input(250, model.r, seed=7)
    slow = sensitivities(small_model, u, x0=[0.1, 0.2]).S
    rapid = sensitivities(model, u, x0=[0.1, 0.2], window=250).coef
    # triangle inequality: R >= |S| exactly up to rounding
    assert np.all(rapid >= np.abs(slow) - 1e-12 * np.abs(slow).max())
    assert np.any(rapid > np.abs(slow) * 1.01), 'an oscillatory model has R > |S| somewhere'


def test_rapid_brute_force_definition(small_model):
    """R_o(p) = sum_{j<P} |C Ad^j f(p-1-j)| computed directly for a few samples."""
    model = small_model.with_variation('rapid')
    u = random_input(60, model.r, seed=8)
    P = 17
    sens = sensitivities(model, u, window=P)
    disc = model.discretize()
    dyn = model.dynamic_index
    x = sens.x
    for p in (1, 5, 30, 59):
        for k, q in enumerate(dyn):
            total = np.zeros(model.m)
            for j in range(min(P, p)):
                f = disc.G[k] @ x[p - 1 - j] + disc.H[k] @ u[p - 1 - j]
                total += np.abs(model.C @ np.linalg.matrix_power(disc.Ad, j) @ f)
            np.testing.assert_allclose(sens.coef[p, :, q], total, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize('variation', ['slow', 'rapid'], ids=['slow', 'rapid'])
def test_streaming_filter_equals_batch(small_model, variation):
    model = small_model.with_variation(variation)
    u = random_input(200, model.r, seed=9)
    batch = sensitivities(model, u, x0=[0.5, 0.0], window=23)
    filt = SensitivityFilter(model, x0=[0.5, 0.0], window=23)
    rows = [filt.step(u[p]) for p in range(u.shape[0])]
    for i, name in enumerate(('x', 'yn', 'S', 'coef')):
        got = np.array([r[i] for r in rows])
        # same recursion, different summation order: rounding only
        np.testing.assert_allclose(got, getattr(batch, name), rtol=1e-10, atol=1e-13,
                                   err_msg=name)
