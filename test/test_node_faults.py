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
Faults over real DDS: a link drop, a burst, bad values, a rogue estimate, a clean stop.

The flights are published from this test's own node (so the test knows every message sent and
its stamp); the nodes run as separate processes. Every wait is on the graph (subscription
counts) or on the nodes' /diagnostics counts reaching what was sent, never on a sleep.
"""

import json
import math
import re
import signal
import time

import numpy as np
import pytest

from ros_helpers import (CONFIG, domain_id, EST_CFG, modelerr, node_listener, RMI_CFG, start_node,
                         write_params)

pytestmark = pytest.mark.ros

DT = 0.2
MODEL = str(CONFIG / 'f16_longitudinal.yaml')


@pytest.fixture(scope='module')
def domain():
    return domain_id(41)


@pytest.fixture(scope='module')
def listener(domain):
    lis = node_listener(domain, 'estimate', 'alarm', 'intervals')
    yield lis
    lis.close()


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    """
    Write the healthy flights and an offline estimate for the RMI node.

    a, b, c (the flight under test, 240 s) and long (1250 s, for the burst); the offline
    estimate is from all four.
    """
    d = tmp_path_factory.mktemp('flights')
    for name, seed, dur in (('a', 31, 150), ('b', 32, 150), ('c', 33, 240), ('long', 34, 1250)):
        modelerr('simulate', 'f16', '-o', str(d / f'{name}.csv'), '--duration', str(dur),
                 '--seed', str(seed), cwd=d)
    modelerr('estimate', MODEL, str(d / 'a.csv'), str(d / 'b.csv'), '-o', str(d / 'ab.json'),
             cwd=d)
    # an estimate that covers flight c (from x0): on it, any alarm is false
    modelerr('estimate', MODEL, *(str(d / f'{n}.csv') for n in 'abc'), '-o',
             str(d / 'abc.json'), cwd=d)
    # the RMI node's estimate for the burst: it has seen the long flight (from x0)
    modelerr('estimate', MODEL, *(str(d / f'{n}.csv') for n in ('a', 'b', 'long')), '-o',
             str(d / 'abl.json'), cwd=d)
    return d


def drop_estimate(flights, path):
    """
    Estimate offline (the Python API) on flights a, b and flight c as the nodes see it.

    Flight c has every topic silent from 80 s to 85 s: a record from x0 up to 80 s, and one
    from 85 s whose initial state is fitted to its first 20 s. Monitoring c with it, any alarm
    is false.
    """
    from dataclasses import replace

    from modelerr_ros.core.records import read_csv
    from modelerr_ros.core.solver import estimate
    from modelerr_ros.examples.f16 import f16_model

    model = f16_model()
    a, b, c = (read_csv(flights / f'{n}.csv', model) for n in 'abc')
    c1 = replace(c, time=c.time[:400], u=c.u[:400], y=c.y[:400], name='c1')
    c2 = replace(c, time=c.time[425:], u=c.u[425:], y=c.y[425:], name='c2')
    est = estimate(model, [a, b, c1, c2], warmups=[0, 0, 0, int(20 / DT)])
    assert est.lp.status == 'optimal'
    est.save(path)
    return path


class Feeder:
    """A flight's messages published from the test's node, in stamp order."""

    def __init__(self, listener, csv):
        from modelerr_ros.core.records import read_csv
        from modelerr_ros.examples.f16 import f16_model
        from modelerr_ros.ingest import TopicRouter
        from modelerr_ros.nodes.common import stream_qos
        from modelerr_ros.player import record_messages
        from modelerr_ros.signals import load_params_file, sampler_settings, signal_specs

        model = f16_model()
        params = load_params_file(CONFIG / 'signals.yaml')
        specs = signal_specs(model, params)
        router = TopicRouter(model, specs, sampler_settings(model, params))
        self.record = read_csv(csv, model)
        self.messages = list(record_messages(self.record, specs, int(1000e9)))
        self.pubs = {t: listener.node.create_publisher(cls, t, stream_qos(100000))
                     for t, cls in router.types.items()}
        self.types = dict(router.types)
        self.sent = 0
        self.listener = listener

    def wait_matched(self, nodes):
        """
        Wait until every signal topic is matched both ways with each of ``nodes``.

        The publishers' side (a subscriber count per node) and each node's side (its
        ``signal_publishers`` on /diagnostics): a reliable volatile reader that has not yet
        matched the writer can miss the first messages although the writer counts it.
        """
        n = len(nodes)
        self.listener.wait_for(lambda: all(p.get_subscription_count() >= n
                                           for p in self.pubs.values()), 30,
                               f'{n} subscriber(s) on every signal topic')
        for node in nodes:
            self.listener.wait_for(lambda: count(self.listener, node, 'signal_publishers') >= 1,
                                   60, f'{node} matched to every signal publisher')

    def play(self, t_from, t_to, rate=0, pace=(), chunk=100):
        """
        Publish the messages stamped in [1000 + t_from, 1000 + t_to) s; return how many.

        ``rate`` times real time, 0: as fast as possible (a burst). ``pace``: node names; then
        the messages go out ``chunk`` at a time (25 per topic, half the smallest queue here),
        each chunk once those nodes have taken every message sent before it (their
        /diagnostics counts), so no queue can overflow however loaded the machine is: nothing
        is lost, and what the nodes get does not depend on timing.
        """
        lo, hi = int((1000 + t_from) * 1e9), int((1000 + t_to) * 1e9)
        msgs = [m for m in self.messages if lo <= m[0] < hi]
        t0 = time.monotonic()
        for i, (stamp, topic, msg) in enumerate(msgs):
            if pace and i % chunk == 0:
                for node in pace:
                    wait_received(self.listener, node, self)
            if rate > 0:
                delay = t0 + (stamp - lo) * 1e-9 / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            self.pubs[topic].publish(msg)
            self.sent += 1
        return len(msgs)

    def last_stamp(self, t_to):
        return max(m[0] for m in self.messages if m[0] < int((1000 + t_to) * 1e9))


def status(listener, node):
    return listener.status(node) or {}


def count(listener, node, key):
    return int(status(listener, node).get(key, -1))


def wait_count(listener, node, key, n, timeout=120):
    listener.wait_for(lambda: count(listener, node, key) >= n, timeout,
                      f'{node} {key} >= {n} (now {count(listener, node, key)})')


def taken(st):
    """Return the messages a node's status accounts for: received, or dropped before that."""
    return int(st.get('messages_received', 0)) + int(st.get('messages_dropped', 0))


def wait_received(listener, node, feeder, timeout=120):
    """
    Wait until every message sent has reached ``node``: received, or counted as dropped.

    Exact: the last message a publisher sent is always delivered (a keep-last queue drops the
    oldest), and every message before it is either received or a gap in the sequence numbers.
    """
    listener.wait_for(lambda: taken(status(listener, node)) >= feeder.sent, timeout,
                      f'{node} to account for {feeder.sent} messages')


def wait_interval(listener, stamp_ns, timeout=120):
    from msg_adapters.fields import stamp_ns as stamp_of

    listener.wait_for(lambda: any(stamp_of(m) >= stamp_ns
                                  for m in listener.get('/modelerr/intervals')[-50:]),
                      timeout, f'the interval stamped {stamp_ns * 1e-9:.1f} s')


def solve_now(listener):
    """
    Ask for a solve and wait for its outcome as the estimator reports it; return the estimate.

    The wait is on the node's own state, not on a guess of how long a solve takes: once its
    /diagnostics count ``solves`` has gone up (the estimate is then published) the estimate is
    taken from the topic; a ``last_outcome`` that says the solve failed fails the test at once
    with the node's reason. The timeout is a safety net only: it fails with the node's last
    status (``solving``, ``last_outcome``), which says whether the solve never started, is
    still under way or never ended.
    """
    from msg_adapters.encode import decode_estimate

    n0 = len(listener.get('/modelerr/estimate'))
    before = status(listener, 'estimator')
    s0, outcome0 = int(before.get('solves', 0)), before.get('last_outcome', '')
    resp = listener.call_trigger('/estimator/solve_now')
    assert resp.success, resp.message

    deadline = time.monotonic() + 600
    while True:
        st = status(listener, 'estimator')
        if int(st.get('solves', 0)) > s0:
            break
        out = st.get('last_outcome', '')
        assert not (out != outcome0 and out.startswith('failed')), \
            f'the solve asked for ({resp.message}) failed: {out}'
        assert time.monotonic() < deadline, \
            f'no outcome 600 s after {resp.message!r}; the estimator reports {st}'
        time.sleep(0.05)
    listener.wait_for(lambda: len(listener.get('/modelerr/estimate')) > n0, 30,
                      'the new estimate on the topic')
    return decode_estimate(listener.get('/modelerr/estimate')[-1])


def start_pair(tmp_path, tag, domain, flights, estimator=None, rmi=None):
    params = write_params(tmp_path / f'{tag}.yaml', {
        'estimator': {'solve_period_s': 1000.0, 'diagnostics_period_s': 0.1,
                      'pause_on_alarm': False, 'estimate_file': '', **(estimator or {})},
        'rmi_monitor': {'diagnostics_period_s': 0.1, 'estimate_file': str(flights / 'ab.json'),
                        **(rmi or {})}})
    est = start_node('estimator', tmp_path, f'est_{tag}', domain,
                     [*EST_CFG, params])
    rmi_p = start_node('rmi_monitor', tmp_path, f'rmi_{tag}', domain, [*RMI_CFG, params])
    return est, rmi_p


def assert_clean(proc):
    log = proc.log()
    for bad in ('Traceback', 'not processed', 'internal error'):
        assert bad not in log, f'{bad!r} in the log:\n{log[-3000:]}'


def test_link_drop_mid_flight_learning_goes_on_without_false_alarm(tmp_path, flights, domain,
                                                                   listener):
    """
    Silence every topic for 5 s at 80 s: the new record, started mid-flight, stays feasible.

    The RMI node, with an estimate that has seen such a record, raises no alarm.
    """
    ref = drop_estimate(flights, tmp_path / 'drop_ref.json')
    listener.msgs['/diagnostics'].clear()
    feeder = Feeder(listener, flights / 'c.csv')
    est, rmi = start_pair(tmp_path, 'drop', domain, flights, {}, {'estimate_file': str(ref)})
    try:
        feeder.wait_matched(('estimator', 'rmi_monitor'))
        feeder.play(0, 80, pace=('estimator', 'rmi_monitor'))
        feeder.play(85, 240, pace=('estimator', 'rmi_monitor'))
        wait_received(listener, 'estimator', feeder)
        wait_received(listener, 'rmi_monitor', feeder)
        wait_interval(listener, feeder.last_stamp(240) - int(2 * DT * 1e9))
        st = status(listener, 'estimator')
        assert int(st['record_reset']) == 1 and int(st['records']) == 2, st
        node_est = solve_now(listener)
        assert node_est.lp.status == 'optimal'
        assert [r.name for r in node_est.records] == ['live0', 'live1']
        # the second record: its first 20 s fit the state, the rest gives rows
        learned = int(status(listener, 'estimator')['samples_learned'])
        assert learned >= int((240 - 85 - 20 - 1) / DT) + int(80 / DT), learned
        # the RMI node switched to the node's estimate without alarm, on both records
        wait_count(listener, 'rmi_monitor', 'estimate_switches', 2)
        rst = status(listener, 'rmi_monitor')
        assert rst['alarm_episodes'] == '0', rst
        assert not listener.get('/modelerr/alarm')[-1].data
        assert int(rst['intervals_published']) >= int((80 + 155 - 20) / DT) - 5, rst
    finally:
        est.stop()
        rmi.stop()
    assert_clean(est)
    assert_clean(rmi)
    assert 'starts mid-flight' in est.log()


def test_burst_of_20k_messages_learning_goes_on_without_false_alarm(tmp_path, flights, domain,
                                                                    listener):
    """
    Publish 1000 s of flight (20,000 messages) as fast as the publisher can, into queues of 50.

    Before and after it, 100 s and 150 s of the flight paced by the nodes' counts (nothing
    lost). The burst overflows the queues: each node counts exactly the messages it did not get
    as dropped (sent = received + dropped), and none in the paced parts. Record resets, then an
    optimal solve that learned from the data after the burst. The RMI node monitors the whole
    flight with an offline estimate that has seen it (each of its records after a loss starts
    mid-flight, its state fitted to its warm-up), then takes the estimator's: no alarm on this
    healthy flight.
    """
    nodes = ('estimator', 'rmi_monitor')
    listener.msgs['/diagnostics'].clear()
    feeder = Feeder(listener, flights / 'long.csv')
    # a lossy link: an input message lost ends the record (max_gap just above the inputs'
    # 0.2 s period) instead of holding a stale input for up to 1 s, which corrupts rows

    def lossy():   # a new dict for each node: the params file must not use YAML aliases
        return {'qos_depth': 50, 'sampling': {'max_gap_s': 0.3}}
    # each of the RMI node's records after a loss starts mid-flight, its state fitted to a
    # warm-up: it is monitored with the estimate's restart margin (the most such a start within
    # the training records needed), with the offline estimate and with the estimator's
    est, rmi = start_pair(tmp_path, 'burst', domain, flights, lossy(),
                          {**lossy(), 'estimate_file': str(flights / 'abl.json')})
    try:
        feeder.wait_matched(('estimator', 'rmi_monitor'))
        feeder.play(0, 100, pace=nodes)
        for node in nodes:
            wait_received(listener, node, feeder)
            assert count(listener, node, 'messages_dropped') == 0, status(listener, node)
        sent = feeder.play(100, 1100, rate=0)
        assert sent == 20000
        dropped = {}
        for node in nodes:
            wait_received(listener, node, feeder)
            st = status(listener, node)
            got, dropped[node] = int(st['messages_received']), int(st['messages_dropped'])
            # what the node did not get is what it counts as dropped, no more, no less
            assert got + dropped[node] == feeder.sent, st
            assert 0 < dropped[node] < sent, st
            assert int(st['record_reset']) > 0, st
            assert st['messages_dropped_by_topic'].count('=') == len(feeder.pubs), st
        feeder.play(1100, 1250, pace=nodes)
        for node in nodes:
            wait_received(listener, node, feeder)
            st = status(listener, node)
            # the paced part: every message received, no drop counted
            assert int(st['messages_dropped']) == dropped[node], st
            assert int(st['messages_received']) + dropped[node] == feeder.sent, st
        # the flight's last samples reached both nodes
        last = feeder.last_stamp(1250)
        for node in nodes:
            listener.wait_for(lambda: int(status(listener, node).get('last_sample_ns', 0))
                              >= last - int(2 * DT * 1e9), 120, f'{node} at the last sample')
        node_est = solve_now(listener)
        assert node_est.lp.status == 'optimal'
        st = status(listener, 'estimator')
        wait_count(listener, 'rmi_monitor', 'estimate_switches', 1)
        rst = status(listener, 'rmi_monitor')
        assert int(rst['samples']) >= int(150 / DT), rst   # it followed the flight to its end
        # learning went on after the burst: the last 150 s gave rows
        assert int(st['samples_learned']) >= int((100 + 150 - 20) / DT), st
        # the RMI node's own record after the burst (re-run with the estimate): no alarm
        assert rst['alarm_episodes'] == '0', rst
        assert not listener.get('/modelerr/alarm')[-1].data
        print('burst: estimator', {k: st[k] for k in (
            'messages_received', 'messages_dropped', 'messages_lost', 'record_reset', 'records',
            'samples_learned')}, 'rmi', {k: rst[k] for k in (
                'messages_received', 'messages_dropped', 'messages_lost', 'record_reset',
                'intervals_published', 'alarm_episodes')})
    finally:
        est.stop()
        rmi.stop()
    for proc, node in ((est, 'estimator'), (rmi, 'rmi_monitor')):
        assert_clean(proc)
        # the burst is logged as a burst (one line, a few if the node stalled in it), not a
        # line per gap; the lines add up to the count on /diagnostics
        lines = [ln.split('took them: ', 1)[1].split(' within ')[0]
                 for ln in proc.log().splitlines() if 'dropped before this node took them' in ln]
        assert 1 <= len(lines) <= 3, lines
        assert sum(int(n) for ln in lines for n in re.findall(r'(\d+) on /', ln)) \
            == dropped[node], (lines, dropped[node])


def test_a_record_holding_only_its_warm_up_is_left_out_of_the_solve(flights):
    """
    A record cut by a loss just as its warm-up is complete holds no rows (found by the burst).

    The solver refuses such a record; the estimator leaves it out of the solve (it stays in
    the samples), so it cannot fail every later solve. Without DDS: the node's core and its
    snapshot filter on flight c cut at 80 s, 80 + 20 s (exactly the warm-up) and after a gap.
    """
    from modelerr_ros.core.errors import DataError
    from modelerr_ros.core.records import read_csv
    from modelerr_ros.core.solver import estimate
    from modelerr_ros.core.stream import StreamingEstimator
    from modelerr_ros.examples.f16 import f16_model
    from modelerr_ros.nodes.estimator import learned_in, solvable

    model = f16_model()
    rec = read_csv(flights / 'c.csv', model)
    warm = int(20 / DT)
    core = StreamingEstimator(model)
    for lo, hi, w in ((0, 400, 0), (400, 400 + warm, warm), (425 + warm, rec.N, warm)):
        core.new_record(warmup=w)
        for k in range(lo, hi):
            core.ingest(rec.time[k], rec.u[k], rec.y[k])
    snap = core.snapshot()
    assert [s.record.N for s in snap] == [400, warm, rec.N - 425 - warm]
    # the batch solver refuses a record with nothing past its warm-up
    with pytest.raises(DataError, match='not more than its warm-up'):
        estimate(model, [s.record for s in snap], x0s=[s.x0 for s in snap],
                 warmups=[s.warmup for s in snap])
    used = solvable(snap)
    assert [s.record.N for s in used] == [400, rec.N - 425 - warm]
    assert learned_in(used) == learned_in(snap)       # it gave no rows
    filtered = core.estimate(used)
    assert filtered.lp.status == 'optimal'
    # the streaming core leaves such a record out by itself too: the same estimate (rtol 1e-6:
    # the second solve is warm-started from the first, both stop at a 1e-6 correction step)
    whole = StreamingEstimator(model)
    for lo, hi, w in ((0, 400, 0), (400, 400 + warm, warm), (425 + warm, rec.N, warm)):
        whole.new_record(warmup=w)
        for k in range(lo, hi):
            whole.ingest(rec.time[k], rec.u[k], rec.y[k])
    unfiltered = whole.estimate(whole.snapshot())
    assert unfiltered.lp.status == 'optimal'
    np.testing.assert_allclose(unfiltered.tolerances, filtered.tolerances, rtol=1e-6)


def _bad_messages(feeder, stamp_ns):
    """Build one message per field kind per bad value: (topic, msg), each with one bad signal."""
    from msg_adapters.fields import set_stamp

    out = []
    for bad in (math.nan, math.inf, -math.inf):
        for topic, cls in feeder.types.items():
            msg = cls()
            set_stamp(msg, stamp_ns)
            if cls.__name__ == 'JointState':
                msg.name, msg.position = ['elevator'], [bad]
            elif cls.__name__ == 'QuaternionStamped':
                msg.quaternion.x, msg.quaternion.y, msg.quaternion.z, msg.quaternion.w = \
                    0.0, bad, 0.0, 1.0
            elif cls.__name__ == 'Imu':
                msg.angular_velocity.y = bad
            elif cls.__name__ == 'Vector3Stamped':
                msg.vector.y = bad
            else:
                raise AssertionError(f'no bad message for {cls.__name__}')
            out.append((topic, msg))
    for q in ((0.0, 0.0, 0.0, 0.0), (0.0, 0.5, 0.0, 0.5)):   # zero and non-unit quaternions
        topic = next(t for t, c in feeder.types.items() if c.__name__ == 'QuaternionStamped')
        msg = feeder.types[topic]()
        set_stamp(msg, stamp_ns)
        msg.quaternion.x, msg.quaternion.y, msg.quaternion.z, msg.quaternion.w = q
        out.append((topic, msg))
    return out


def test_nan_and_inf_in_every_field_kind_are_rejected_and_counted(tmp_path, flights, domain,
                                                                  listener):
    listener.msgs['/diagnostics'].clear()
    feeder = Feeder(listener, flights / 'c.csv')
    est, rmi = start_pair(tmp_path, 'nan', domain, flights, {},
                          {'estimate_file': str(flights / 'abc.json')})
    try:
        feeder.wait_matched(('estimator', 'rmi_monitor'))
        feeder.play(0, 100, pace=('estimator', 'rmi_monitor'))
        bad = _bad_messages(feeder, feeder.last_stamp(100) + int(DT * 1e9 / 2))
        for topic, msg in bad:
            feeder.pubs[topic].publish(msg)
        feeder.sent += len(bad)
        feeder.play(100, 200, pace=('estimator', 'rmi_monitor'))
        for node in ('estimator', 'rmi_monitor'):
            wait_received(listener, node, feeder)
            st = status(listener, node)
            assert int(st['rejected_non_finite']) == len(bad) == 14, st
            assert int(st['record_reset']) == 0, st
        wait_interval(listener, feeder.last_stamp(200) - int(2 * DT * 1e9))
        node_est = solve_now(listener)
        assert node_est.lp.status == 'optimal'
        assert np.all(np.isfinite(node_est.tolerances))
        assert status(listener, 'rmi_monitor')['alarm_episodes'] == '0'
    finally:
        est.stop()
        rmi.stop()
    assert_clean(est)
    assert_clean(rmi)


def test_one_stale_or_negative_stamp_neither_resets_nor_blinds(tmp_path, flights, domain,
                                                               listener):
    """
    One message per topic stamped 30 s in the past, and one with a negative stamp, mid-flight.

    Each is a counted rejection; the record goes on in both nodes (no time reset, no new
    record, so no warm-up that would leave the RMI node without intervals).
    """
    import copy

    listener.msgs['/diagnostics'].clear()
    feeder = Feeder(listener, flights / 'c.csv')
    est, rmi = start_pair(tmp_path, 'stale', domain, flights, {},
                          {'estimate_file': str(flights / 'abc.json')})
    try:
        feeder.wait_matched(('estimator', 'rmi_monitor'))
        feeder.play(0, 100, pace=('estimator', 'rmi_monitor'))
        at = int((1000 + 70) * 1e9)
        stale = [(t, m) for stamp, t, m in feeder.messages if stamp == at]
        negative = []
        for topic, msg in stale:
            neg = copy.deepcopy(msg)
            neg.header.stamp.sec, neg.header.stamp.nanosec = -5, 0
            negative.append((topic, neg))
        assert len(stale) == len(feeder.pubs) == 4
        for topic, msg in stale + negative:
            feeder.pubs[topic].publish(msg)
        feeder.sent += len(stale) + len(negative)
        feeder.play(100, 200, pace=('estimator', 'rmi_monitor'))
        for node in ('estimator', 'rmi_monitor'):
            wait_received(listener, node, feeder)
            st = status(listener, node)
            assert int(st['rejected_out_of_order']) == len(stale), st
            assert int(st['rejected_no_stamp']) == len(negative), st
            assert (int(st['time_reset']), int(st['record_reset'])) == (0, 0), st
        # intervals for every sample after the strays (none missing, no new warm-up)
        from msg_adapters.fields import stamp_ns as stamp_of
        wait_interval(listener, feeder.last_stamp(200) - int(2 * DT * 1e9))
        lo, hi = int((1000 + 100) * 1e9), int((1000 + 130) * 1e9)
        after = {stamp_of(m) for m in listener.get('/modelerr/intervals')
                 if lo <= stamp_of(m) < hi}
        assert len(after) == int(round(30 / DT)), len(after)
        assert status(listener, 'rmi_monitor')['alarm_episodes'] == '0'
    finally:
        est.stop()
        rmi.stop()
    assert_clean(est)
    assert_clean(rmi)


def _rogue(d, kind):
    d = json.loads(json.dumps(d))
    if kind == 'nan_noise':
        d['noise'][next(iter(d['noise']))] = math.nan   # json.dumps writes NaN
    elif kind == 'negative_noise':
        d['noise'] = {k: -abs(v) - 1.0 for k, v in d['noise'].items()}
    elif kind == 'window_zero':
        d['window'] = 0
    elif kind == 'window_huge':
        d['window'] = 10 ** 12
    elif kind == 'other_model':
        d['model']['name'] = 'someone else'
    elif kind == 'other_shape':
        d['model']['outputs'] = d['model']['outputs'][:-1]
    elif kind == 'not_json':
        return '{"format": '
    elif kind == 'negative_tolerance':
        d['parameters'][0]['tolerance'] = -1.0
    return json.dumps(d)


ROGUE = ('nan_noise', 'negative_noise', 'window_zero', 'window_huge', 'other_model',
         'other_shape', 'not_json', 'negative_tolerance')


def test_rogue_estimates_on_the_topic_are_rejected_and_the_good_one_kept(tmp_path, flights,
                                                                         domain, listener):
    from std_msgs.msg import String

    from modelerr_ros.nodes.common import latched

    listener.msgs['/diagnostics'].clear()
    good = json.loads((flights / 'ab.json').read_text())
    params = write_params(tmp_path / 'rogue.yaml', {'rmi_monitor': {
        'diagnostics_period_s': 0.1, 'estimate_file': str(flights / 'ab.json')}})
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_rogue', domain, [*RMI_CFG, params])
    pub = listener.node.create_publisher(String, '/modelerr/estimate', latched())
    try:
        listener.wait_for(lambda: pub.get_subscription_count() >= 2, 30, 'the RMI node')
        wait_count(listener, 'rmi_monitor', 'estimate_switches', 1)
        for i, kind in enumerate(ROGUE):
            pub.publish(String(data=_rogue(good, kind)))
            wait_count(listener, 'rmi_monitor', 'estimates_rejected', i + 1, 30)
            st = status(listener, 'rmi_monitor')
            assert st['estimate_switches'] == '1', (kind, st)   # the file's estimate in force
        pub.publish(String(data=json.dumps(good)))               # a good one is still taken
        wait_count(listener, 'rmi_monitor', 'estimate_switches', 2, 30)
        assert status(listener, 'rmi_monitor')['estimates_rejected'] == str(len(ROGUE))
    finally:
        listener.node.destroy_publisher(pub)
        rmi.stop()
    assert_clean(rmi)
    log = rmi.log()
    assert log.count('rejected (keeping the estimate in force)') == len(ROGUE), log[-3000:]


def _samples(path):
    from modelerr_ros.core.stream import resume_samples
    from modelerr_ros.examples.f16 import f16_model

    # the node's samples file (the append-only log) as a restart reads it
    return resume_samples(path, f16_model()).records


@pytest.mark.parametrize('when', ['during_ingest', 'after_the_flight'])
def test_sigint_writes_every_sample_received_and_resume_has_them(tmp_path, flights, domain,
                                                                 listener, when):
    from modelerr_ros.core.estimate import Estimate

    listener.msgs['/diagnostics'].clear()
    est_file = tmp_path / 'stop.json'
    feeder = Feeder(listener, flights / 'c.csv')
    base = {'estimate_file': str(est_file), 'solve_period_s': 0.5, 'diagnostics_period_s': 0.05,
            'pause_on_alarm': False}
    p1 = write_params(tmp_path / 'stop.yaml', {'estimator': base})
    est = start_node('estimator', tmp_path, 'est_stop', domain, [*EST_CFG, p1])
    try:
        feeder.wait_matched(('estimator',))
        feeder.play(0, 120, pace=('estimator',))
        wait_count(listener, 'estimator', 'solves', 1)
        if when == 'during_ingest':
            import threading

            th = threading.Thread(target=feeder.play, args=(120, 240, 20), daemon=True)
            th.start()
            wait_count(listener, 'estimator', 'samples_ingested', int(150 / DT))
            seen = count(listener, 'estimator', 'samples_ingested')
            est.p.send_signal(signal.SIGINT)
            assert est.wait(60) == 0
            th.join(timeout=60)
        else:
            feeder.play(120, 241, pace=('estimator',))   # to the flight's last sample, at 240 s
            wait_received(listener, 'estimator', feeder)
            seen = count(listener, 'estimator', 'samples_ingested')
            est.p.send_signal(signal.SIGINT)
            assert est.wait(60) == 0
    finally:
        est.stop()
    assert_clean(est)
    recs = _samples(est_file)
    n_file = sum(r.N for r, *_ in recs)
    assert len(recs) == 1
    assert n_file >= seen, (n_file, seen)
    if when == 'after_the_flight':
        # every grid sample of the flight, the last one too (the stop flushed the sampler)
        assert n_file == feeder.record.N, (n_file, feeder.record.N)
    # the samples are the flight's, unchanged
    rec = recs[0][0]
    np.testing.assert_allclose(rec.u, feeder.record.u[:rec.N], rtol=1e-12, atol=1e-12)
    # (a stop in mid-stream flushes the sampler: the last instant may lack an output message
    # that had not arrived, NaN there; every output received is kept)
    ok = np.isfinite(rec.y)
    assert ok[:-1].all(), np.argwhere(~ok)
    np.testing.assert_allclose(rec.y[ok], feeder.record.y[:rec.N][ok], rtol=1e-9, atol=1e-12)
    if when == 'after_the_flight':
        assert ok.all()
    Estimate.load(est_file)
    # resume: the node starts with every sample of the file
    listener.msgs['/diagnostics'].clear()
    p2 = write_params(tmp_path / 'resume.yaml', {'estimator': {**base, 'resume': True}})
    est2 = start_node('estimator', tmp_path, 'est_resume', domain,
                      [*EST_CFG, p2])
    try:
        wait_count(listener, 'estimator', 'samples_ingested', 0, 60)
        assert count(listener, 'estimator', 'samples_ingested') == n_file
    finally:
        est2.stop()
    assert_clean(est2)
