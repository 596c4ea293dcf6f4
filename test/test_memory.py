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

"""Memory a sample costs where the nodes keep samples: the RMI node's record history (no ROS)."""

import tracemalloc

from modelerr_ros.core.rmi import SampleHistory
import numpy as np
import pytest


@pytest.mark.parametrize('r, m', [(1, 3), (2, 5)], ids=['f16', 'wider'])
def test_the_record_history_keeps_every_sample_in_arrays(r, m):
    rng = np.random.default_rng(7)
    n = 5000
    t = np.arange(n, dtype=np.int64) * 200_000_000 + 10**12
    u, y = rng.normal(size=(n, r)), rng.normal(size=(n, m))
    y[::7, 0] = np.nan                     # a missing output stays NaN
    h = SampleHistory(r, m, capacity=16)
    for k in range(n):
        h.append(int(t[k]), u[k], y[k])
    assert len(h) == n
    np.testing.assert_array_equal(h.t, t)
    np.testing.assert_array_equal(h.u, u)   # exact: the numbers are copied, not recomputed
    np.testing.assert_array_equal(h.y, y)
    h.clear()
    assert len(h) == 0 and h.u.shape == (0, r) and h.nbytes == 16 * 8 * (1 + r + m)


def test_a_sample_in_the_record_history_costs_its_numbers_not_objects():
    """
    20,000 samples of the F-16 (1 input, 3 outputs) as the RMI node keeps its record.

    Traced bytes a sample: at most the 32 bytes of numbers times the growth factor 1.5 (spare
    capacity), where a list of each sample's arrays took about 300.
    """
    n, r, m = 20_000, 1, 3
    u, y = np.ones(r), np.ones(m)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        h = SampleHistory(r, m)
        for k in range(n):
            h.append(k, u.copy(), y.copy())
        held = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert held / n <= 8 * (1 + r + m) * SampleHistory.GROWTH, held / n
