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
Node parameters through rclpy's parameter services, and nodes under a namespace (real DDS).

This test's own node calls ``/<node>/set_parameters`` and ``get_parameters`` with rclpy's
AsyncParameterClient: a good value is applied (the solves of the estimator come at the new
period, a new k re-runs the RMI node's record), a bad one is rejected with a reason, a
read-only one is rejected, and an unknown name in a params file is warned about by name.
"""

import numpy as np
import pytest

from ros_helpers import (CONFIG, domain_id, EST_CFG, get_parameters, modelerr, node_listener, play,
                         Proc, RMI_CFG, set_parameters, start_node, write_params)

FLIGHT_S = 150.0
ONSET = 75.0
N = int(FLIGHT_S / 0.2) + 1
MODEL = str(CONFIG / 'f16_longitudinal.yaml')


@pytest.fixture(scope='module')
def domain():
    return domain_id(23)


@pytest.fixture(scope='module')
def listener(domain):
    lis = node_listener(domain, 'estimate', 'alarm', 'intervals', namespaces=('', '/f16'))
    yield lis
    lis.close()


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp('cfg_flights')
    for name, extra in (('a', []), ('d', ['--damage', f'M_de=0.6@{ONSET}'])):
        modelerr('simulate', 'f16', '-o', str(d / f'{name}.csv'), '--duration', str(FLIGHT_S),
                 '--seed', '21', *extra, cwd=d)
    modelerr('estimate', MODEL, str(d / 'a.csv'), '-o', str(d / 'a.json'), cwd=d)
    return d


def status(listener, node):
    return listener.status(node) or {}


BAD_ESTIMATOR_SETS = [
    ({'solve_period_s': -1.0}, 'solve_period_s'),
    ({'solve_period_s': 'often'}, 'type'),
    ({'min_samples': 0}, 'min_samples'),
    ({'alarm_hold_s': -5.0}, 'alarm_hold_s'),
    ({'mode': 'sometimes'}, 'read-only'),
    ({'lp_method': 'full'}, 'read-only'),
    ({'signals.q.field': 'angular_velocity.x'}, 'read-only'),
]


def test_estimator_parameters_at_run_time(tmp_path, flights, domain, listener):
    """
    Change solve_period_s 1000 -> 1 (given as an integer) at run time.

    The solves come about 1 s apart while a flight plays; bad values and read-only parameters
    are rejected with a reason; a misspelt parameter in the params file is warned about with
    the right name.
    """
    params = write_params(tmp_path / 'p.yaml', {'/**': {
        'solve_period_s': 1000.0, 'diagnostics_period_s': 0.1, 'pause_on_alarm': False,
        'solve_perod_s': 3.0}})
    est = start_node('estimator', tmp_path, 'estimator_params', domain,
                     [*EST_CFG, params])
    player = None
    try:
        listener.wait_for(lambda: status(listener, 'estimator'), 30, 'estimator status')
        log = est.log()
        assert "unknown parameter 'solve_perod_s'" in log, log
        assert "did you mean 'solve_period_s'" in log, log
        for values, match in BAD_ESTIMATOR_SETS:
            (res,) = set_parameters(listener, '/estimator', values)
            assert not res.successful, values
            assert match in res.reason, (values, res.reason)
        assert get_parameters(listener, '/estimator', ['solve_period_s', 'mode']) == {
            'solve_period_s': 1000.0, 'mode': 'adaptive'}
        # a flight at 20x (7.5 s); no solve at the 1000 s period, then the period changes
        player = Proc(['-m', 'modelerr_ros.cli', 'publish', str(flights / 'a.csv'), '--signals',
                       str(CONFIG / 'signals.yaml'), '--rate', '20', '--start', '1000',
                       '--wait', '1', '--quiet'], tmp_path / 'play_params.log', domain)
        listener.wait_for(lambda: int(status(listener, 'estimator').get('samples_ingested', 0))
                          > N // 5, 60, 'flight under way')
        assert status(listener, 'estimator')['solves'] == '0'
        (res,) = set_parameters(listener, '/estimator', {'solve_period_s': 1})
        assert res.successful, res.reason
        assert get_parameters(listener, '/estimator', ['solve_period_s']) == {
            'solve_period_s': 1.0}
        assert player.wait(120) == 0, player.log()
        listener.wait_for(lambda: status(listener, 'estimator').get('samples_ingested')
                          == str(N), 30, 'every sample')
    finally:
        if player is not None:
            player.stop()
        est.stop()
    assert est.p.returncode == 0 and 'Traceback' not in est.log(), est.log()
    starts = sorted({int(s['last_solve_started_ns']) for s in listener.statuses('estimator')
                     if 'last_solve_started_ns' in s})
    gaps = np.diff(starts) * 1e-9
    # the flight plays for about 6 s after the set: 4 or more solves at the 1 s timer
    assert len(starts) >= 4, starts
    # timer ticks are 1 s apart; the worker starts within a few ms of the tick (2 busy cores:
    # allow 0.3 s either way, on the median)
    assert 0.7 < float(np.median(gaps)) < 1.3, gaps
    assert min(gaps) > 0.5, gaps


def test_rmi_parameters_at_run_time(tmp_path, flights, domain, listener):
    """
    Raise the alarm on the damaged flight with k = 3; k := 1000 re-runs the record and clears it.

    k = 0 and margin -1 are rejected with a reason, follow_topic is read-only.
    """
    params = write_params(tmp_path / 'p.yaml', {'/**': {
        'diagnostics_period_s': 0.1, 'estimate_file': str(flights / 'a.json'),
        'follow_topic': False}})
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_params', domain, [*RMI_CFG, params])
    try:
        play(tmp_path, flights / 'd.csv', domain, start=3000.0, wait=1)
        listener.wait_for(lambda: status(listener, 'rmi_monitor').get('samples') == str(N), 30,
                          'every sample')
        st = status(listener, 'rmi_monitor')
        episodes = int(st['alarm_episodes'])
        assert episodes >= 1 and st['k'] == '3'
        for values, match in (({'k': 0}, 'k'), ({'margin': -1.0}, 'margin'),
                              ({'k': 2.5}, 'type'), ({'follow_topic': True}, 'read-only'),
                              ({'history_max_samples': 10}, 'read-only')):
            (res,) = set_parameters(listener, '/rmi_monitor', values)
            assert not res.successful and match in res.reason, (values, res.reason)
        alarm_now = st['_level'] == 2
        (res,) = set_parameters(listener, '/rmi_monitor', {'k': 1000})
        assert res.successful, res.reason
        st = listener.wait_for(lambda: (s := status(listener, 'rmi_monitor')).get('k') == '1000'
                               and s, 10, 'k = 1000 in force')
        assert st['setting_reruns'] == '1'
        assert st['_level'] != 2 and 'alarm_since_ns' not in st
        if alarm_now:   # the flight ended in alarm: the re-run with k = 1000 clears it
            listener.wait_for(lambda: not listener.get('/modelerr/alarm')[-1].data, 10,
                              'alarm cleared')
        # margin changes the intervals: wider by the ratio of the margins
        (res,) = set_parameters(listener, '/rmi_monitor', {'margin': 50})
        assert res.successful, res.reason
        listener.wait_for(lambda: status(listener, 'rmi_monitor').get('margin') == '50.0', 10,
                          'margin 50 in force')
    finally:
        rmi.stop()
    assert rmi.p.returncode == 0 and 'Traceback' not in rmi.log(), rmi.log()


def test_both_nodes_under_a_namespace(tmp_path, flights, domain, listener):
    """
    Run the shipped params files (keyed /**) under ``-r __ns:=/f16`` and a renamed RMI node.

    The estimate and the intervals come on /f16/modelerr/..., the services are
    /f16/estimator/..., nothing is published on the root topics.
    """
    for topic in ('/modelerr/estimate', '/modelerr/intervals'):
        listener.msgs[topic].clear()
    over = write_params(tmp_path / 'p.yaml', {'/**': {   # two flights from trim (gap_start)
        'solve_period_s': 1000.0, 'diagnostics_period_s': 0.1, 'pause_on_alarm': False,
        'gap_start': 'model'}})
    est = start_node('estimator', tmp_path, 'estimator_ns', domain,
                     [*EST_CFG, over], remaps=['__ns:=/f16'])
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_ns', domain, [*RMI_CFG, over],
                     remaps=['__ns:=/f16', '__node:=rmi_f16'])
    try:
        play(tmp_path, flights / 'a.csv', domain, start=5000.0, wait=2)
        listener.wait_for(lambda: status(listener, 'f16/estimator').get('samples_ingested')
                          == str(N), 30, 'flight learned')
        resp = listener.call_trigger('/f16/estimator/solve_now')
        assert resp.success and f'solve queued on {N} samples' in resp.message, resp.message
        listener.wait_for(lambda: listener.get('/f16/modelerr/estimate'), 30, 'estimate')
        listener.wait_for(lambda: status(listener, 'f16/rmi_f16').get('estimate_switches')
                          == '1', 30, 'RMI took the estimate')
        play(tmp_path, flights / 'a.csv', domain, start=6000.0, wait=2)
        listener.wait_for(lambda: len(listener.get('/f16/modelerr/intervals')) == N, 30,
                          f'{N} intervals on /f16/modelerr/intervals')
    finally:
        est.stop()
        rmi.stop()
    for p in (est, rmi):
        assert p.p.returncode == 0 and 'Traceback' not in p.log(), p.log()
    assert listener.get('/modelerr/estimate') == []
    assert listener.get('/modelerr/intervals') == []
