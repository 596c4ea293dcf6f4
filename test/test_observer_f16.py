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
Acceptance on the F-16: open loop against the one-step predictor on held-out flights.

Five training flights of ``modelerr simulate f16 --noise`` (seeds 1-5, the simulator's default
statistics) with a leave-one-flight-out margin (``--cross-validate 5``); three held-out flights
(seeds 101-103), healthy and with an elevator loss from 250 s; the alarm rule k = 3.
"""

from modelerr_ros.comparison import compare, comparison_table
import pytest

# eight simulated 500 s flights (five training, three held-out), damaged at three losses
pytestmark = pytest.mark.slow
LOSSES = (0.05, 0.10, 0.15)


@pytest.fixture(scope='module')
def arms():
    return {a.name.split(',')[0]: a for a in compare(LOSSES)}


def test_observer_has_no_false_alarm_on_held_out_healthy_flights(arms):
    assert arms['observer'].false_alarms == (0, 0, 0)
    assert arms['open loop'].false_alarms == (0, 0, 0)


def test_observer_finds_a_10_percent_elevator_loss_within_20_s(arms):
    ob, ol = arms['observer'], arms['open loop']
    assert ob.found(0.10) >= 2, ob.delays
    # and never later than open loop on a flight both detect
    for d_ob, d_ol in zip(ob.delays[0.15], ol.delays[0.15]):
        if d_ol is not None:
            assert d_ob is not None and d_ob <= d_ol


def test_observer_theta_interval_at_least_5x_narrower(arms):
    ratio = arms['open loop'].mean_half_deg / arms['observer'].mean_half_deg
    assert ratio >= 5.0, ratio


def test_table_names_every_loss(arms):
    headers, rows = comparison_table(list(arms.values()), LOSSES)
    assert len(rows) == 2 and all(len(r) == len(headers) for r in rows)
