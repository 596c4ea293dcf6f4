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
The RMI node over real DDS when an estimate arrives at an awkward moment.

The node process gets its samples from a player process and its estimate from this test's
node (a latched publisher, published once the node's subscription has matched). The node must
keep running and say the right thing: an estimate whose re-run of the current record ends in
an alarm (the alarm and its start time on /modelerr/alarm and /diagnostics), and an estimate
during a warm-up (the intervals after the warm-up equal ``modelerr monitor``'s).
"""

from dataclasses import replace

import numpy as np
import pytest

from ros_helpers import (CONFIG, domain_id, modelerr, node_listener, play, publish_latched,
                         RMI_CFG, start_node, write_params)

FLIGHT_S = 150.0
ONSET = 75.0
N = int(FLIGHT_S / 0.2) + 1
MODEL = str(CONFIG / 'f16_longitudinal.yaml')


@pytest.fixture(scope='module')
def domain():
    return domain_id(11)


@pytest.fixture(scope='module')
def listener(domain):
    lis = node_listener(domain, 'alarm', 'intervals')
    yield lis
    lis.close()


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    """Write healthy flight a, the same flight damaged from ONSET (d), and the estimate from a."""
    d = tmp_path_factory.mktemp('rmi_flights')
    for name, extra in (('a', []), ('d', ['--damage', f'M_de=0.6@{ONSET}'])):
        modelerr('simulate', 'f16', '-o', str(d / f'{name}.csv'), '--duration', str(FLIGHT_S),
                 '--seed', '21', *extra, cwd=d)
    modelerr('estimate', MODEL, str(d / 'a.csv'), '-o', str(d / 'a.json'), cwd=d)
    return d


def read_monitor_csv(path):
    import csv

    with open(path) as fh:
        rows = list(csv.reader(fh))
    head, data = rows[0], np.array(rows[1:], dtype=float)
    return {h: data[:, i] for i, h in enumerate(head)}


def cut_csv(src, dst, start, stop):
    from modelerr_ros.core.records import read_csv, write_record_csv
    from modelerr_ros.examples.f16 import f16_model

    model = f16_model()
    full = read_csv(src, model)
    part = replace(full, time=full.time[start:stop], u=full.u[start:stop],
                   y=full.y[start:stop])
    write_record_csv(dst, model, part)
    return part


def rmi_status(listener):
    return listener.status('rmi_monitor') or {}


def estimate_msg(path):
    from modelerr_ros.core.estimate import Estimate
    from msg_adapters.encode import estimate_msg

    return estimate_msg(Estimate.load(path))


def test_estimate_whose_rerun_ends_in_alarm(tmp_path, flights, domain, listener):
    """
    Send the estimate after the RMI node has seen the damaged flight up to a sample in alarm.

    The re-run ends in alarm. The node raises the alarm with its start (the first sample of
    that alarm episode in ``modelerr monitor``) and keeps running.
    """
    from std_msgs.msg import String

    out = tmp_path / 'mon_d.csv'
    modelerr('monitor', MODEL, str(flights / 'a.json'), str(flights / 'd.csv'), '-o', str(out),
             cwd=tmp_path)
    alarm = read_monitor_csv(out)['alarm'].astype(bool)
    assert not alarm[:int(ONSET / 0.2)].any()
    p = int(np.flatnonzero(alarm)[0]) + 3    # a few samples into the first alarm episode
    assert alarm[p]
    e = p
    while alarm[e - 1]:
        e -= 1
    cut_csv(flights / 'd.csv', tmp_path / 'd_cut.csv', 0, p + 1)
    params = write_params(tmp_path / 'p.yaml', {'rmi_monitor': {'diagnostics_period_s': 0.1}})
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_alarm', domain, [*RMI_CFG, params])
    pub = None
    try:
        start = 1000.0
        play(tmp_path, tmp_path / 'd_cut.csv', domain, start=start, wait=1)
        listener.wait_for(lambda: rmi_status(listener).get('samples') == str(p + 1), 30,
                          f'{p + 1} samples')
        assert rmi_status(listener)['intervals_published'] == '0'
        listener.msgs['/diagnostics'].clear()
        pub = publish_latched(listener, String, '/modelerr/estimate',
                              estimate_msg(flights / 'a.json'))
        st = listener.wait_for(lambda: (s := rmi_status(listener)).get('estimate_switches')
                               == '1' and s, 30, 'estimate taken')
        since_ns = int(start * 1e9) + e * 200_000_000
        assert st['alarm_since_ns'] == str(since_ns)
        assert st['_level'] == 2 and f'since {since_ns * 1e-9:.3f} s' in st['_message']
        assert st['alarm_episodes'] == '1'
        listener.wait_for(lambda: listener.get('/modelerr/alarm')
                          and listener.get('/modelerr/alarm')[-1].data, 10, 'alarm True')
        # the periodic status goes on (it crashed here before)
        n = len(listener.get('/diagnostics'))
        listener.wait_for(lambda: len(listener.get('/diagnostics')) >= n + 3, 10,
                          'three more status messages')
        assert rmi.p.poll() is None, rmi.log()
    finally:
        if pub is not None:   # no latched estimate left for the next test's node
            listener.node.destroy_publisher(pub)
        rmi.stop()
    assert 'Traceback' not in rmi.log()
    assert rmi.p.returncode == 0, rmi.log()


def test_estimate_during_the_warm_up(tmp_path, flights, domain, listener):
    """
    Send the estimate after 50 of the 100 warm-up samples (``record_start: estimate``).

    The node keeps waiting, fits the state at the end of the warm-up and publishes exactly
    ``modelerr monitor --start-state estimate``'s intervals from there on.
    """
    from std_msgs.msg import String

    W, half = 100, 50
    cut_csv(flights / 'a.csv', tmp_path / 'a1.csv', 0, half)
    cut_csv(flights / 'a.csv', tmp_path / 'a2.csv', half, N)
    params = write_params(tmp_path / 'p.yaml', {'rmi_monitor': {
        'diagnostics_period_s': 0.1, 'record_start': 'estimate', 'warmup_s': 20.0}})
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_warm', domain, [*RMI_CFG, params])
    pub = None
    try:
        start = 2000.0
        play(tmp_path, tmp_path / 'a1.csv', domain, start=start, wait=1)
        listener.wait_for(lambda: rmi_status(listener).get('samples') == str(half), 30,
                          f'{half} samples')
        assert rmi_status(listener)['estimate_switches'] == '0'
        pub = publish_latched(listener, String, '/modelerr/estimate',
                              estimate_msg(flights / 'a.json'))
        listener.wait_for(lambda: rmi_status(listener).get('estimate_switches') == '1', 30,
                          'estimate taken')
        assert rmi.p.poll() is None, rmi.log()
        # the same record goes on: stamps continue at start + 50 dt
        play(tmp_path, tmp_path / 'a2.csv', domain, start=start + half * 0.2, wait=1)
        listener.wait_for(lambda: rmi_status(listener).get('samples') == str(N), 30,
                          'every sample')
        assert rmi_status(listener)['record_reset'] == '0'
    finally:
        if pub is not None:   # no latched estimate left for the next test's node
            listener.node.destroy_publisher(pub)
        rmi.stop()
    assert 'Traceback' not in rmi.log()
    assert rmi.p.returncode == 0, rmi.log()
    from msg_adapters.encode import decode_intervals
    from msg_adapters.fields import stamp_ns

    got = {}
    for m in listener.get('/modelerr/intervals'):
        st = stamp_ns(m)
        if int(start * 1e9) <= st <= int((start + FLIGHT_S) * 1e9):
            got[st] = decode_intervals(m)
    assert len(got) == N - W
    out = tmp_path / 'mon_a.csv'
    modelerr('monitor', MODEL, str(flights / 'a.json'), str(flights / 'a.csv'), '-o', str(out),
             '--start-state', 'estimate', '--warmup', '20', cwd=tmp_path)
    ref = read_monitor_csv(out)
    ivs = [got[k] for k in sorted(got)]
    for o, name in enumerate(('theta', 'q', 'alpha')):
        for field in ('lower', 'upper'):
            # CSV holds 17 significant digits; the live path reorders a few sums
            np.testing.assert_allclose([iv[field][o] for iv in ivs],
                                       ref[f'{name}_{field}'], rtol=1e-9, atol=1e-13,
                                       err_msg=f'{name} {field}')
