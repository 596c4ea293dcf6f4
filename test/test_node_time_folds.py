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

"""The estimator's live estimate with a margin and a stated risk from folds in time (DDS)."""

import json

from modelerr_ros.core.model import load_model
from modelerr_ros.core.records import read_csv
from modelerr_ros.core.risk import false_alarm_risk
from modelerr_ros.core.solver import EstimateOptions
from modelerr_ros.core.validate import time_fold_scores
import pytest
from ros_helpers import (CONFIG, domain_id, modelerr, node_listener, play, SHIPPED_EST_CFG,
                         start_node, write_params)

FLIGHT_S = 600.0                 # three stretches of 200 s: each past the observer's settling
N = int(FLIGHT_S / 0.2) + 1


@pytest.fixture(scope='module')
def domain():
    return domain_id(71)


@pytest.fixture(scope='module')
def listener(domain):
    lis = node_listener(domain, 'estimate')
    yield lis
    lis.close()


@pytest.fixture(scope='module')
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp('tf_flight')
    modelerr('simulate', 'f16', '--noise', '-o', str(d / 'f.csv'), '--duration', str(FLIGHT_S),
             '--seed', '71', cwd=d)
    return d / 'f.csv'


def test_live_estimate_carries_a_margin_and_risk_from_folds_in_time(tmp_path, flight, domain,
                                                                    listener):
    from msg_adapters.encode import decode_estimate

    est_file = tmp_path / 'live.json'
    params = write_params(tmp_path / 'tf.yaml', {'/**': {
        'solve_period_s': 1000.0, 'diagnostics_period_s': 0.1, 'pause_on_alarm': False,
        'gap_start': 'model', 'time_folds': 3, 'false_alarm_risk': 0.25,
        'estimate_file': str(est_file)}})
    node = start_node('estimator', tmp_path, 'estimator_tf', domain, [*SHIPPED_EST_CFG, params])
    try:
        listener.wait_for(lambda: listener.status('estimator'), 30, 'estimator status')
        play(tmp_path, flight, domain, start=1000.0, wait=1)     # one subscriber: the node
        listener.wait_for(lambda: (listener.status('estimator') or {}).get('samples_ingested')
                          == str(N), 30, 'every sample')
        n0 = len(listener.get('/modelerr/estimate'))
        resp = listener.call_trigger('/estimator/solve_now')
        assert resp.success, resp.message
        listener.wait_for(lambda: len(listener.get('/modelerr/estimate')) > n0, 60,
                          'new estimate')
        live = decode_estimate(listener.get('/modelerr/estimate')[-1])
    finally:
        node.stop()
    assert node.p.returncode == 0 and 'Traceback' not in node.log(), node.log()
    # the same stretches, scores and rule offline on the same samples
    model = load_model(CONFIG / 'f16_observer.yaml')
    scores, hours = time_fold_scores(model, [read_csv(str(flight), model)], EstimateOptions(),
                                     folds=3)
    want = false_alarm_risk(scores, 0.25, hours)
    fa = live.false_alarm
    assert fa is not None and fa.records == 3 and not fa.extrapolated   # k = 3 of 3: 1/4
    assert fa.per_record == pytest.approx(want.per_record, rel=1e-15)
    # the node's samples are the CSV's (same code, same data: rtol 1e-6 as the CLI checks)
    assert live.margin == pytest.approx(want.margin, rel=1e-6)
    assert 'stretches in time: false-alarm risk per stretch <= 0.25' in node.log()
    assert json.loads(est_file.read_text())['false_alarm']['records'] == 3


@pytest.mark.parametrize('over, match', [
    ({'time_folds': 1}, 'time_folds 1: give 0 (off) or at least 2'),
    ({'time_folds': 3, 'model_file': str(CONFIG / 'f16_longitudinal.yaml')},
     'time_folds 3 needs an observer model'),
    ({'time_folds': 3, 'false_alarm_risk': 1.0}, 'false_alarm_risk'),
], ids=['one-fold', 'open-loop', 'risk-one'])
def test_bad_time_fold_parameters_refused(tmp_path, domain, over, match):
    params = write_params(tmp_path / 'bad.yaml', {'/**': over})
    node = start_node('estimator', tmp_path, 'estimator_bad', domain, [*SHIPPED_EST_CFG, params])
    rc = node.wait(60)
    node.stop()
    assert rc == 2, node.log()
    assert match in node.log(), node.log()
