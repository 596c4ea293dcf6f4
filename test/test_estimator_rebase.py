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
The estimator learns the damaged aircraft afresh once the RMI node accepts a diagnosis (DDS).

A real ``std_msgs/String`` on ``modelerr/accepted_diagnosis`` (what the RMI node publishes when
it accepts a diagnosis) makes the estimator forget the healthy samples, keep the samples file
aside as ``.before-damage`` and learn from then on; the same acceptance heard again is applied
once, a message it cannot read is counted and changes nothing. Flights: the open-loop F-16,
seeds 7351 and 7352 (no other test uses them).
"""

import json

from modelerr_ros.core.records import write_record_csv
from modelerr_ros.core.samplelog import log_path, read_log
from modelerr_ros.examples import f16
import pytest
from ros_helpers import (domain_id, EST_CFG, node_listener, play, publish_latched, start_node,
                         write_params)
from std_msgs.msg import String
from test_node_faults import solve_now, status

pytestmark = pytest.mark.ros

START = 7000.0
ONSET = START + 60.0
TOPIC = '/modelerr/accepted_diagnosis'


def _wait(listener, key, value, what, timeout=60):
    return listener.wait_for(lambda: status(listener, 'estimator').get(key) == value
                             and status(listener, 'estimator'), timeout, what)


def test_estimator_learns_afresh_after_an_accepted_diagnosis(tmp_path):
    model = f16.f16_model()
    healthy = f16.simulate(duration=120.0, seed=7351)[0]
    damaged = f16.simulate(duration=120.0, seed=7352)[0]
    write_record_csv(tmp_path / 'healthy.csv', model, healthy)
    write_record_csv(tmp_path / 'damaged.csv', model, damaged)
    domain = domain_id(61)
    listener = node_listener(domain, 'estimate')
    est_file = tmp_path / 'est.json'
    params = write_params(tmp_path / 'p.yaml', {'estimator': {
        'solve_period_s': 1e6, 'estimate_file': str(est_file), 'pause_on_alarm': False}})
    node = start_node('estimator', tmp_path, 'estimator', domain, [*EST_CFG, params])
    try:
        play(tmp_path, tmp_path / 'healthy.csv', domain, start=START, wait=1)
        _wait(listener, 'samples_ingested', str(healthy.N), 'the healthy flight')
        first = solve_now(listener)
        assert sum(r.samples for r in first.records) == healthy.N
        # a message the node cannot read: counted, nothing forgotten
        pub = publish_latched(listener, String, TOPIC, String(data='not json'))
        st = _wait(listener, 'rejected_accepted_diagnoses', '1', 'the bad message counted')
        assert st['rebases'] == '0' and st['samples_ingested'] == str(healthy.N)
        accepted = String(data=json.dumps({'accepted': 1, 'onset_s': ONSET,
                                           'isolated': ['M_de'], 'how': 'test'}))
        pub.publish(accepted)
        st = _wait(listener, 'rebases', '1', 'the rebase')
        assert st['samples_ingested'] == '0' and st['learned_after_onset_s'] == f'{ONSET:.3f}'
        # heard again (a latched topic after a restart, say): applied once; the bad message
        # after it shows that the node has taken both
        pub.publish(accepted)
        pub.publish(String(data='{"onset_s": "soon"}'))
        st = _wait(listener, 'rejected_accepted_diagnoses', '2', 'the second bad message')
        assert st['rebases'] == '1'
        # the damaged aircraft's samples alone are learned; the healthy ones are kept aside
        play(tmp_path, tmp_path / 'damaged.csv', domain, start=START + 200.0, wait=1)
        _wait(listener, 'samples_ingested', str(damaged.N), 'the damaged flight')
        after = solve_now(listener)
        assert sum(r.samples for r in after.records) == damaged.N
        assert after.extra['learned_after_onset_s'] == ONSET
        assert node.p.poll() is None, node.log()
    finally:
        node.stop()
        listener.close()
    assert 'Traceback' not in node.log()
    kept = log_path(est_file).with_name(log_path(est_file).name + '.before-damage')
    records, _, ignored = read_log(kept, model)
    assert ignored == 0 and sum(r.N for r, _, _ in records) == healthy.N
    now, _, _ = read_log(log_path(est_file), model)
    assert sum(r.N for r, _, _ in now) == damaged.N
