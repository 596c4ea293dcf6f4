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
The nodes' sources over real DDS: two publishers on one topic, a topic that stops, refused sets.

Also: estimators under two namespaces never share a default estimate file. The flights are
published from this test's own node (the test knows every message sent); every wait is on the
graph or on the nodes' /diagnostics reaching what was sent, never on a sleep.
"""

import copy

import pytest

from ros_helpers import (CONFIG, domain_id, EST_CFG, modelerr, node_listener, set_parameters,
                         start_node)
from test_node_faults import assert_clean, Feeder, start_pair, status, wait_received

pytestmark = pytest.mark.ros

SURFACES = '/fcs/surfaces'
MODEL = str(CONFIG / 'f16_longitudinal.yaml')


@pytest.fixture(scope='module')
def domain():
    return domain_id(57)


@pytest.fixture(scope='module')
def listener(domain):
    lis = node_listener(domain, 'estimate', 'alarm', 'intervals')
    yield lis
    lis.close()


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    """Write a healthy flight (a, 150 s) and the RMI node's offline estimate (ab.json)."""
    d = tmp_path_factory.mktemp('source_flights')
    for name, seed in (('a', 31), ('b', 32)):
        modelerr('simulate', 'f16', '-o', str(d / f'{name}.csv'), '--duration', '150',
                 '--seed', str(seed), cwd=d)
    modelerr('estimate', MODEL, str(d / 'a.csv'), str(d / 'b.csv'), '-o', str(d / 'ab.json'),
             cwd=d)
    return d


def second_source(listener, name):
    """Return a publisher on the surfaces topic from a second node of the test's context."""
    import rclpy
    from sensor_msgs.msg import JointState

    from modelerr_ros.nodes.common import stream_qos

    node = rclpy.create_node(name, context=listener.context)
    return node, node.create_publisher(JointState, SURFACES, stream_qos(100000))


def paced(feeder, t_from, t_to, nodes, extra=None, skip=()):
    """
    Publish the messages stamped in [1000 + t_from, 1000 + t_to) s, 100 at a time.

    Each batch once ``nodes`` have accounted for every message sent before it. ``extra(topic,
    msg)`` may publish more after a message (counted by the feeder); ``skip``: topics not sent.
    """
    lo, hi = int((1000 + t_from) * 1e9), int((1000 + t_to) * 1e9)
    msgs = [m for m in feeder.messages if lo <= m[0] < hi and m[1] not in skip]
    for i, (_, topic, msg) in enumerate(msgs):
        if i % 100 == 0:
            for node in nodes:
                wait_received(feeder.listener, node, feeder)
        feeder.pubs[topic].publish(msg)
        feeder.sent += 1
        if extra is not None:
            feeder.sent += extra(topic, msg)
    for node in nodes:
        wait_received(feeder.listener, node, feeder)
    return msgs


def test_two_publishers_disagreeing_on_the_elevator_are_warned_about(tmp_path, flights, domain,
                                                                     listener):
    """
    A second node publishes the elevator command with the same stamps, 0.01 rad off.

    Both nodes name the topic and its two publishers in a log line and on /diagnostics
    (``topics_multiple_publishers``), count the messages that disagree about a stamp
    (``stamp_conflicts``) and are WARN (at least); the first value of each stamp is the one
    used (the others are rejected as duplicates or out of order).
    """
    listener.msgs['/diagnostics'].clear()
    feeder = Feeder(listener, flights / 'a.csv')
    node, pub = second_source(listener, 'second_fcs')
    est, rmi = start_pair(tmp_path, 'two_pubs', domain, flights)
    try:
        feeder.wait_matched(('estimator', 'rmi_monitor'))
        listener.wait_for(lambda: pub.get_subscription_count() >= 2, 30,
                          'both nodes on the second publisher')

        def disagree(topic, msg):
            if topic != SURFACES:
                return 0
            other = copy.deepcopy(msg)
            other.position = [p + 0.01 for p in other.position]
            pub.publish(other)
            return 1

        sent = paced(feeder, 0, 40, ('estimator', 'rmi_monitor'), disagree)
        surfaces = sum(1 for _, t, _ in sent if t == SURFACES)
        for name, proc in (('estimator', est), ('rmi_monitor', rmi)):
            st = listener.wait_for(
                lambda: (s := status(listener, name)).get('topics_multiple_publishers')
                and int(s.get('stamp_conflicts', 0)) > 0 and s, 30,
                f'{name}: two publishers and conflicts on /diagnostics')
            assert st['topics_multiple_publishers'].startswith(SURFACES + '='), st
            assert '/second_fcs' in st['topics_multiple_publishers'], st
            # every surfaces stamp was sent twice with two values: each repeat that reached the
            # sampler before its instant was produced is a conflict, never more than one a stamp
            assert 0 < int(st['stamp_conflicts']) <= surfaces, (st, surfaces)
            assert st['stamp_conflicts_by_topic'].startswith(SURFACES + '='), st
            assert st['_level'] >= 1, st
            assert f'several publishers on {SURFACES}' in st['_message'], st
            log = proc.log()
            assert f'{SURFACES}: 2 publishers' in log and '/second_fcs' in log, log[-3000:]
            assert 'two sources disagree about the same instant' in log, log[-3000:]
    finally:
        est.stop()
        rmi.stop()
        node.destroy_node()
    assert_clean(est)
    assert_clean(rmi)


def silent_s(st):
    """Return how long /diagnostics says the surfaces topic has been silent (0: not silent)."""
    for item in st.get('topics_silent', '').split(','):
        topic, _, secs = item.partition('=')
        if topic == SURFACES:
            return float(secs.rstrip('s'))
    return 0.0


def test_an_input_topic_that_stops_while_the_outputs_go_on_is_warned_about(tmp_path, flights,
                                                                           domain, listener):
    """
    The surfaces topic (the elevator input) stops at 40 s; the outputs go on to 70 s.

    Both nodes log the topic and show it in ``topics_silent`` with a WARN (at least); no sample
    is formed past the last elevator message plus max_gap (1 s); when the elevator is back the
    topic is cleared and logged as back.
    """
    listener.msgs['/diagnostics'].clear()
    feeder = Feeder(listener, flights / 'a.csv')
    est, rmi = start_pair(tmp_path, 'silent', domain, flights)
    nodes = ('estimator', 'rmi_monitor')
    try:
        feeder.wait_matched(('estimator', 'rmi_monitor'))
        paced(feeder, 0, 40, nodes)
        last_elevator = max(s for s, t, _ in feeder.messages
                            if t == SURFACES and s < int(1040e9))
        paced(feeder, 40, 70, nodes, skip=(SURFACES,))
        for name, proc in (('estimator', est), ('rmi_monitor', rmi)):
            # the silence is measured in stamp time: 30 s of outputs past the last elevator
            # (checked once a second: wait for the check after the last message)
            st = listener.wait_for(
                lambda: silent_s(s := status(listener, name)) > 29.0 and s, 30,
                f'{name}: {SURFACES} silent for 29+ s on /diagnostics')
            assert st['_level'] >= 1 and f'no message on {SURFACES}' in st['_message'], st
            if name == 'rmi_monitor':
                # an input missing: no sample is formed, nothing is monitored, and past 10 s
                # of it the monitor says so as an ERROR, never "inside"
                # (an alarm raised before, e.g. by the held elevator, holds and says it)
                assert st['_level'] == 2, st
                assert 'nothing monitored: no sample for' in st['_message'], st
                assert f'input topic {SURFACES} silent' in st['_message'], st
                assert 'inside' not in st['_message'], st
            # no sample with an elevator older than max_gap_s (1 s, config/signals.yaml): the
            # last instant is the one the record ended at, within max_gap + dt of it
            assert int(st['last_sample_ns']) <= last_elevator + int(1.2e9), st
            log = proc.log()
            assert f'{SURFACES}: no message for' in log, log[-3000:]
        paced(feeder, 70, 100, nodes)
        for name, proc in (('estimator', est), ('rmi_monitor', rmi)):
            listener.wait_for(lambda: 'topics_silent' not in status(listener, name), 30,
                              f'{name}: {SURFACES} no longer silent')
            assert f'{SURFACES}: messages again' in proc.log()
    finally:
        est.stop()
        rmi.stop()
    assert_clean(est)
    assert_clean(rmi)


# sets rclpy refuses before the node's own check (type, descriptor range, read-only,
# undeclared), and one the node's check refuses
REFUSED = {
    '/estimator': [({'solve_period_s': 'often'}, 'type'),
                   ({'min_samples': 0}, 'min_samples'),
                   ({'mode': 'sometimes'}, 'read-only'),
                   ({'no_such_parameter': 1.0}, 'undeclared'),
                   ({'alarm_hold_s': -5.0}, 'alarm_hold_s')],
    '/rmi_monitor': [({'k': 2.5}, 'type'), ({'follow_topic': True}, 'read-only')],
}


@pytest.mark.parametrize('node', list(REFUSED), ids=['estimator', 'rmi_monitor'])
def test_every_refused_parameter_set_is_counted(tmp_path, flights, domain, listener, node):
    """Wrong-typed, out-of-range, read-only and undeclared sets from another process count."""
    est, rmi = start_pair(tmp_path, f'refused_{node[1:]}', domain, flights)
    name = node[1:]
    try:
        listener.wait_for(lambda: status(listener, name).get('parameter_sets_rejected') == '0',
                          30, f'{name} status')
        for values, match in REFUSED[node]:
            (res,) = set_parameters(listener, node, values)
            assert not res.successful and match in res.reason, (values, res.reason)
        n = len(REFUSED[node])
        listener.wait_for(
            lambda: status(listener, name).get('parameter_sets_rejected') == str(n), 30,
            f'{name}: parameter_sets_rejected == {n} '
            f'(now {status(listener, name).get("parameter_sets_rejected")})')
        log = (est if name == 'estimator' else rmi).log()
        assert log.count('parameter set rejected:') == n, log[-3000:]
        if name == 'estimator':
            assert 'parameter set rejected: no_such_parameter: this node has no such' in log
    finally:
        est.stop()
        rmi.stop()
    assert_clean(est)
    assert_clean(rmi)


@pytest.mark.parametrize('namespaces', [('/a', '/b'), ('/a/b', '/a_b')],
                         ids=['two-vehicles', 'nested-vs-underscore'])
def test_estimators_in_two_namespaces_keep_their_own_default_files(tmp_path, domain,
                                                                   listener, namespaces):
    """
    Two estimators with the default estimate_file, one per namespace, in one state folder.

    Each derives its file from its namespace: both start (the state lock would refuse the
    second one on a shared file) and each writes its own file at the stop.
    """
    procs = [start_node('estimator', tmp_path, f'est{i}', domain, EST_CFG,
                        remaps=[f'__ns:={ns}'])
             for i, ns in enumerate(namespaces)]
    state = tmp_path / 'state' / 'modelerr_ros'
    try:
        for ns in namespaces:
            name = f'{ns.strip("/")}/estimator'
            listener.wait_for(lambda: status(listener, name), 30, f'{name} status')
        # both run, each holding the lock of its own file
        for ns in namespaces:
            own = state.joinpath(*ns.strip('/').split('/'), 'estimator.json.lock')
            assert own.is_file(), sorted(str(p) for p in state.rglob('*'))
    finally:
        for p in procs:
            p.stop()
    for p in procs:
        assert p.p.returncode == 0 and 'Traceback' not in p.log(), p.log()
