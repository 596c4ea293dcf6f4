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
The nodes over real DDS never go blind silently.

* A publisher of another message type on a signal topic: both nodes see it in the graph, log
  it once and WARN on /diagnostics within seconds.
* An output that never arrives is *not monitored*: counted per output on /diagnostics, WARN
  then ERROR as the stretch grows, never "all outputs inside".
* An estimate on the topic whose stored observer gain makes the predictor diverge is rejected,
  counted and logged; the estimate in force stays.

Every wait is on the graph or on the nodes' /diagnostics, never on a sleep.
"""

import json
import re

import pytest
from ros_helpers import (CONFIG, domain_id, EST_CFG, modelerr, node_listener, play,
                         publish_latched, RMI_CFG, start_node, write_params)
import yaml

pytestmark = pytest.mark.ros

MODEL = str(CONFIG / 'f16_longitudinal.yaml')
OBS_MODEL = str(CONFIG / 'f16_observer.yaml')
FLIGHT_S = 40.0


@pytest.fixture(scope='module')
def domain():
    return domain_id(57)


@pytest.fixture(scope='module')
def listener(domain):
    lis = node_listener(domain, 'alarm')
    yield lis
    lis.close()


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    """Write a flight and its open-loop estimate, a noisy flight and its observer estimate."""
    d = tmp_path_factory.mktemp('blind')
    modelerr('simulate', 'f16', '-o', str(d / 'a.csv'), '--duration', str(FLIGHT_S), '--seed',
             '51', cwd=d)
    modelerr('estimate', MODEL, str(d / 'a.csv'), '-o', str(d / 'a.json'), cwd=d)
    modelerr('simulate', 'f16', '-o', str(d / 'n.csv'), '--duration', '300', '--seed', '52',
             '--noise', cwd=d)
    modelerr('estimate', OBS_MODEL, str(d / 'n.csv'), '-o', str(d / 'n.json'), cwd=d)
    return d


def status(listener, name):
    return listener.status(name) or {}


def test_wrong_type_publisher_and_an_output_never_monitored(tmp_path, flights, domain,
                                                            listener):
    """
    A std_msgs/Float64 publisher on /air_data (alpha's topic, Vector3Stamped).

    Both nodes name the topic and the type on /diagnostics (WARN) and log it once. The flight
    is then played with alpha on another topic, so alpha never reaches the RMI node: every
    sample has alpha not monitored, the status is ERROR (far longer than the thresholds), and
    theta and q stay monitored.
    """
    from std_msgs.msg import Float64

    from modelerr_ros.nodes.common import stream_qos
    from modelerr_ros.nodes.rmi_monitor import UNMONITORED_ERROR_S, UNMONITORED_WARN_S

    params = write_params(tmp_path / 'p.yaml', {
        'rmi_monitor': {'diagnostics_period_s': 0.05, 'estimate_file': str(flights / 'a.json'),
                        'follow_topic': False},
        'estimator': {'diagnostics_period_s': 0.2, 'estimate_file': ''}})
    listener.msgs['/diagnostics'].clear()   # no status of an earlier test's node
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_blind', domain, [*RMI_CFG, params])
    est = start_node('estimator', tmp_path, 'est_blind', domain, [*EST_CFG, params])
    pub = listener.node.create_publisher(Float64, '/air_data', stream_qos(10))
    try:
        wrong = '/air_data=std_msgs/msg/Float64'
        for name in ('rmi_monitor', 'estimator'):
            st = listener.wait_for(
                lambda n=name: (s := status(listener, n)).get('topics_wrong_type') == wrong
                and s, 20, f'{name}: topics_wrong_type on /diagnostics')
            assert st['_level'] >= 1, st
            assert 'publisher of the wrong type (/air_data=std_msgs/msg/Float64)' in \
                st['_message'], st
        # alpha on a topic no node listens to: the RMI node never gets it
        sig = yaml.safe_load((CONFIG / 'signals.yaml').read_text())
        sig['/**']['ros__parameters']['signals']['alpha']['topic'] = '/air_data_elsewhere'
        signals = tmp_path / 'signals_elsewhere.yaml'
        signals.write_text(yaml.safe_dump(sig))
        from geometry_msgs.msg import Vector3Stamped

        # the player waits for two subscribers on every topic: both nodes on the others, and
        # two of the listener's on alpha's (with one, the player could start while the RMI
        # node was not yet matched on the elevator: its record then started late, off trim,
        # and theta and q left their intervals)
        for _ in range(2):
            listener.subscribe(Vector3Stamped, '/air_data_elsewhere', stream_qos(10))
        # slow enough (5 x real time, a status every 0.05 s: 0.25 s of stamp time) that the
        # stages of the stretch show on /diagnostics
        play(tmp_path, flights / 'a.csv', domain, start=1000.0, rate=5.0, wait=2,
             signals=signals)

        def all_alpha_unmonitored():
            s = status(listener, 'rmi_monitor')
            n = int(s.get('intervals_published', 0))
            return (n * 0.2 > UNMONITORED_ERROR_S
                    and s.get('samples_not_monitored') == f'theta=0,q=0,alpha={n}' and s)
        st = listener.wait_for(all_alpha_unmonitored, 30, 'alpha not monitored on every sample')
        assert st['_level'] == 2, st
        assert st['_message'].startswith('alpha not monitored for '), st
        assert 'all outputs inside' not in st['_message']
        assert st['outputs_not_monitored'].startswith('alpha='), st
        assert st['topics_wrong_type'] == wrong
        assert pub.get_subscription_count() == 0   # the types never matched
        # each status with samples: the level follows the stretch's length (WARN at least, for
        # the wrong type), never "all outputs inside"
        seen = set()
        for msg in listener.get('/diagnostics'):
            for s in msg.status:
                vals = {kv.key: kv.value for kv in s.values}
                if not s.name.startswith('rmi_monitor:') or vals['intervals_published'] == '0':
                    continue
                level = s.level[0] if isinstance(s.level, bytes) else s.level
                m = re.match(r'alpha not monitored for (\d+\.\d) s \(no finite', s.message)
                assert m, s.message
                sec = float(m.group(1))
                stage = (0 if sec < UNMONITORED_WARN_S else 1 if sec < UNMONITORED_ERROR_S
                         else 2)
                assert level == max(stage, 1), (level, s.message)
                assert ('the others inside their intervals' in s.message) == (stage == 0)
                seen.add(stage)
        # WARN spans 8 s of stamp time (1.6 s here) and ERROR the rest of the flight: both
        # always show; the first 2 s (0.4 s here) usually do, and are checked when they do
        assert {1, 2} <= seen, seen
    finally:
        listener.node.destroy_publisher(pub)
        rmi.stop()
        est.stop()
    for proc in (rmi, est):
        log = proc.log()
        assert 'Traceback' not in log, log
        assert proc.p.returncode == 0, log
        # once per topic, though the graph was checked every second
        assert log.count('/air_data: published as std_msgs/msg/Float64') == 1, log
    assert rmi.log().count('alpha not monitored since') == 1, rmi.log()


def test_estimate_with_a_diverging_gain_from_the_topic(tmp_path, flights, domain, listener):
    """
    The good observer estimate, then the same with every entry of L = 100, on the topic.

    The second is rejected (counted, logged with the spectral radius), the first stays in
    force: one switch, one rejection.
    """
    from std_msgs.msg import String

    from modelerr_ros.core.estimate import Estimate
    from msg_adapters.encode import estimate_msg

    params = write_params(tmp_path / 'p.yaml', {
        'rmi_monitor': {'diagnostics_period_s': 0.2, 'model_file': OBS_MODEL}})
    listener.msgs['/diagnostics'].clear()   # no status of an earlier test's node
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_gain', domain, [*RMI_CFG, params])
    good = estimate_msg(Estimate.load(flights / 'n.json'))
    d = json.loads(good.data)
    d['observer']['L'] = [[100.0] * len(row) for row in d['observer']['L']]
    bad = String(data=json.dumps(d))
    pubs = []
    try:
        pubs.append(publish_latched(listener, String, '/modelerr/estimate', good))
        listener.wait_for(lambda: status(listener, 'rmi_monitor').get('estimate_switches')
                          == '1', 30, 'the good estimate taken')
        listener.node.destroy_publisher(pubs.pop())
        pubs.append(publish_latched(listener, String, '/modelerr/estimate', bad))
        st = listener.wait_for(lambda: (s := status(listener, 'rmi_monitor')).get(
            'estimates_rejected') == '1' and s, 30, 'the diverging estimate rejected')
        assert st['estimate_switches'] == '1', st
        assert st['margin'] == '1.0', st
    finally:
        for p in pubs:
            listener.node.destroy_publisher(p)
        rmi.stop()
    log = rmi.log()
    assert 'Traceback' not in log, log
    assert rmi.p.returncode == 0, log
    assert 'estimate on modelerr/estimate rejected (keeping the estimate in force)' in log, log
    assert 'observer.L gives Ad - L C a spectral radius of' in log, log


def test_no_sample_settling_and_stopped_topics_are_never_inside(tmp_path, flights, domain,
                                                                listener):
    """
    Say WARN, never "inside", before the first sample, while settling and when the topics stop.

    The RMI node tests nothing then, and /diagnostics never says "all outputs inside their
    intervals".

    The observer estimate of the noisy flight settles in more than 40 s of samples (checked
    below), so the 40 s played are all settling; then nothing more comes, and once
    ``STALE_S`` of wall time has passed the status says no sample came for that long.
    """
    from modelerr_ros.core.estimate import Estimate
    from modelerr_ros.nodes.rmi_monitor import STALE_S

    est = Estimate.load(flights / 'n.json')
    assert est.settle * est.model.dt > FLIGHT_S       # the played stretch is all settling
    params = write_params(tmp_path / 'p.yaml', {
        'rmi_monitor': {'diagnostics_period_s': 0.1, 'estimate_file': str(flights / 'n.json'),
                        'follow_topic': False, 'model_file': OBS_MODEL}})
    listener.msgs['/diagnostics'].clear()
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_idle', domain, [*RMI_CFG, params])
    try:
        st = listener.wait_for(lambda: (s := status(listener, 'rmi_monitor')).get('_message')
                               and s, 30, 'the first status')
        assert st['_level'] == 1 and st['_message'] == \
            'nothing monitored yet: no sample received', st
        play(tmp_path, flights / 'n.csv', domain, start=3000.0, rate=20.0, wait=1)
        n = int(round(FLIGHT_S / est.model.dt))
        # (the CSV is 300 s: played whole; the first FLIGHT_S s are settling at the least)
        st = listener.wait_for(
            lambda: int(status(listener, 'rmi_monitor').get('samples', 0)) >= n
            and status(listener, 'rmi_monitor'), 60, f'{n} samples')
        seen = [s['_message'] for s in listener.statuses('rmi_monitor')]
        settling = [m for m in seen if m.startswith('settling: no alarm test yet')]
        assert settling, seen[-5:]
        assert not any('all outputs inside' in m for m in seen[:seen.index(settling[-1])]), \
            'a status before the end of the settling says "inside"'
        st = listener.wait_for(
            lambda: (s := status(listener, 'rmi_monitor')).get('_message', '').startswith(
                'nothing monitored: no sample for') and s, STALE_S + 30,
            f'no sample for {STALE_S:g} s said')
        assert st['_level'] == 1 and 'every signal topic stopped' in st['_message'], st
        assert 'inside' not in st['_message'], st
        assert rmi.p.poll() is None, rmi.log()
    finally:
        rmi.stop()
    assert 'Traceback' not in rmi.log()
