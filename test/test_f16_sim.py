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

"""The F-16 simulator: the batched RK4 transitions equal step-by-step RK4."""

from modelerr_ros.examples import f16
import numpy as np
import pytest


def rk4_reference(model, u, scale, N):
    """Classic RK4 one step at a time, parameters at every half step (the plain loop)."""
    h = model.dt / f16.SUBSTEPS
    A0, B0 = np.array(model.A), np.array(model.B)
    x = np.zeros((N, model.n))
    x[0] = model.x0
    xc = x[0].copy()

    def mats(j):
        A, B = A0.copy(), B0.copy()
        for q, e in enumerate(model.uncertain):
            (A if e.matrix == 'A' else B)[e.row, e.col] = e.nominal * scale[j, q]
        return A, B
    for p in range(N - 1):
        for s in range(f16.SUBSTEPS):
            i = 2 * (p * f16.SUBSTEPS + s)
            (A1, B1), (A2, B2), (A3, B3) = mats(i), mats(i + 1), mats(i + 2)
            k1 = A1 @ xc + B1[:, 0] * u[p]
            k2 = A2 @ (xc + 0.5 * h * k1) + B2[:, 0] * u[p]
            k3 = A2 @ (xc + 0.5 * h * k2) + B2[:, 0] * u[p]
            k4 = A3 @ (xc + h * k3) + B3[:, 0] * u[p]
            xc = xc + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        x[p + 1] = xc
    return x


@pytest.mark.parametrize('damage', [(), (f16.Damage('M_de', 0.6, 20.0),)],
                         ids=['healthy', 'damaged'])
def test_batched_transitions_equal_step_by_step_rk4(damage):
    model = f16.f16_model()
    rec, truth = f16.simulate(duration=60.0, seed=4, damage=damage, model=model)
    # the reference needs the half-step parameter paths: rebuild them as simulate does
    rng = np.random.default_rng(4)
    N = rec.N
    u = f16.elevator_sequence(N, model.dt, rng)
    fine = np.arange(2 * f16.SUBSTEPS * (N - 1) + 1) * (model.dt / f16.SUBSTEPS / 2)
    scale = 1.0 + f16.parameter_paths(fine, model.Q, rng)
    for d in damage:
        scale[fine >= d.time - 1e-12, model.entry_names.index(d.name)] *= d.factor
    np.testing.assert_array_equal(rec.u[:, 0], u)
    x_ref = rk4_reference(model, u, scale, N)
    # the same arithmetic in another association order: rounding only
    np.testing.assert_allclose(truth['x'], x_ref, rtol=1e-12, atol=1e-12 * np.abs(x_ref).max())
