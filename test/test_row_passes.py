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

"""The passes of monitor and validate over every sample against their plain definitions."""

from dataclasses import replace

from modelerr_ros.core.rmi import alarm_rule, intervals
from modelerr_ros.core.solver import estimate
from modelerr_ros.core.validate import _margin_from, _ratios, margin_needed
from modelerr_ros.examples import f16
import numpy as np
import pytest


@pytest.mark.parametrize('k', [2, 16, 17, 40], ids=['k2', 'k16', 'k17', 'k40'])
def test_alarm_rule_equals_run_counter_both_ways(k):
    """Shifted ANDs up to k = 16, the window count above: both equal a run counter."""
    rng = np.random.default_rng(k)
    out = rng.random((6000, 3)) < 0.93
    run = np.zeros(3, dtype=int)
    ref = np.zeros(out.shape[0], dtype=bool)
    for p in range(out.shape[0]):
        run = np.where(out[p], run + 1, 0)
        ref[p] = bool(np.any(run >= k))
    assert ref.any() and not ref.all()
    np.testing.assert_array_equal(alarm_rule(out, k), ref)
    np.testing.assert_array_equal(alarm_rule(out[:, 1], k), alarm_rule(out[:, 1:2], k))


@pytest.fixture(scope='module')
def flight_and_estimate():
    model = f16.f16_model()
    rec = f16.simulate(duration=120.0, seed=4, model=model)[0]
    est = estimate(model, [rec])
    other = f16.simulate(duration=120.0, seed=5, model=model,
                         damage=[f16.parse_damage('M_de=0.7@60', model)])[0]
    return est, other


def test_ratios_match_their_definition(flight_and_estimate):
    """Ratios rho = b / w where b > 0 and w > 0, inf where only b > 0, else 0 (NaN y too)."""
    est, rec = flight_and_estimate
    y = np.array(rec.y)
    y[10, 1] = np.nan                                       # a missing output
    rec = replace(rec, y=y)
    from modelerr_ros.core.rmi import record_sensitivities, tolerance_part
    sens = record_sensitivities(est, rec)
    w = tolerance_part(est, sens.coef)
    hit = np.flatnonzero(np.abs(y[:, 0] - sens.yn[:, 0]) > est.noise[0])[-5:]
    w[hit, 0] = 0.0                                         # no tolerance term there
    rho = _ratios(est, rec, sens, w)
    N, m = y.shape
    for p in range(N):
        for o in range(m):
            bb = max(abs(y[p, o] - sens.yn[p, o]) - est.noise[o], 0.0) if p >= est.settle else 0
            want = (bb / w[p, o] if w[p, o] > 0 else np.inf) if bb > 0 else 0.0
            assert rho[p, o] == want, (p, o)
    assert hit.size and np.isinf(rho[hit, 0]).all() and rho[10, 1] == 0.0


@pytest.mark.parametrize('k', [1, 3, 9], ids=['k1', 'k3', 'k9'])
def test_margin_is_the_largest_window_minimum(flight_and_estimate, k):
    est, rec = flight_and_estimate
    rho = _ratios(est, rec)
    N = rho.shape[0]
    want = max([1.0] + [float(rho[p:p + k].min(axis=0).max()) for p in range(N - k + 1)])
    assert _margin_from(rho, k) == want
    assert margin_needed(est, rec, k) == want
    assert want > 1.0, 'the damaged flight needs a margin'


def test_width_is_upper_minus_lower(flight_and_estimate):
    est, rec = flight_and_estimate
    iv = intervals(est, rec)
    np.testing.assert_array_equal(iv.width, iv.upper - iv.lower)
    assert iv.width is iv.width      # computed once
