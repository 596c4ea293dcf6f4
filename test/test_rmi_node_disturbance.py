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
The nodes over real DDS with a learned disturbance model (JSBSim c172p in turbulence).

The estimate is made by ``modelerr estimate`` from the shipped c172p model file
(``process_noise: learn``) on five calm flights and one turbulent one. The estimator node,
given the same six flights over DDS, learns the same estimate (process noise, tolerances,
window test). The RMI node monitors a held-out damaged flight in turbulence played from
another process and publishes exactly the intervals of ``modelerr monitor``, the window test
included, and the alarm.
"""

import numpy as np
import pytest

from ros_helpers import (CONFIG, domain_id, modelerr, node_listener, play, start_node,
                         write_params)

MODEL = str(CONFIG / 'c172p_longitudinal.yaml')
SIGNALS = CONFIG / 'jsbsim_signals.yaml'
DT = 0.1
FLIGHT_S = 500.0
ONSET = 250.0
# queues deep enough for a whole flight played at 50x, so that no message is dropped however
# slowly the node runs beside other work (the tests compare every sample)
QOS_DEPTH = 6000


@pytest.fixture(scope='module')
def domain():
    return domain_id(23)


@pytest.fixture(scope='module')
def listener(domain):
    lis = node_listener(domain, 'alarm', 'intervals', 'estimate')
    yield lis
    lis.close()


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp('jsb')
    names = []
    for s in (1, 2, 3, 4, 5, 6):
        extra = ['--turbulence', 'light'] if s == 6 else []
        modelerr('simulate', 'jsbsim', '--aircraft', 'c172p', '--seed', str(s), *extra,
                 '-o', str(d / f't{s}.csv'), cwd=d)
        names.append(str(d / f't{s}.csv'))
    modelerr('simulate', 'jsbsim', '--aircraft', 'c172p', '--seed', '304', '--turbulence',
             'light', '--damage', f'elevator=0.7@{ONSET:g}', '-o', str(d / 'dmg.csv'), cwd=d)
    out = modelerr('estimate', MODEL, *names, '-o', str(d / 'e.json'), cwd=d)
    assert 'window test over 30 s' in out, out
    return d


def test_the_node_runs_the_window_test_as_monitor_does(tmp_path, flights, domain, listener):
    from msg_adapters.encode import decode_intervals
    from msg_adapters.fields import stamp_ns

    out = tmp_path / 'mon.csv'
    modelerr('monitor', MODEL, str(flights / 'e.json'), str(flights / 'dmg.csv'), '-o',
             str(out), cwd=tmp_path)
    import csv

    with open(out) as fh:
        rows = list(csv.reader(fh))
    ref = {h: np.array([float(r[i]) for r in rows[1:]]) for i, h in enumerate(rows[0])}
    alarm = ref['alarm'].astype(bool)
    assert alarm.any() and not alarm[ref['time'] < ONSET].any()
    params = write_params(tmp_path / 'p.yaml', {'rmi_monitor': {
        'model_file': MODEL, 'estimate_file': str(flights / 'e.json'),
        'diagnostics_period_s': 0.2, 'qos_depth': QOS_DEPTH}})
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_jsb', domain, [SIGNALS, params])
    try:
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get(
            'estimate_switches') is not None, 60, 'the node up')
        start = 3000.0
        play(tmp_path, flights / 'dmg.csv', domain, start=start, rate=50.0, wait=1,
             signals=SIGNALS, timeout=300, model=MODEL)
        N = int(FLIGHT_S / DT) + 1
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get('samples')
                          == str(N), 300, 'every sample')
        listener.wait_for(lambda: listener.get('/modelerr/alarm')
                          and listener.get('/modelerr/alarm')[-1].data, 30, 'alarm True')
    finally:
        rmi.stop()
    assert 'Traceback' not in rmi.log()
    got = {}
    for m in listener.get('/modelerr/intervals'):
        st = stamp_ns(m)
        if int(start * 1e9) <= st <= int((start + FLIGHT_S) * 1e9):
            got[round((st - int(start * 1e9)) * 1e-9, 6)] = decode_intervals(m)
    times = ref['time']
    common = [t for t in times if round(t, 6) in got]
    assert len(common) > 0.9 * len(times)
    idx = {round(t, 6): i for i, t in enumerate(times)}
    for o, name in enumerate(('theta', 'q', 'alpha')):
        for field in ('lower', 'upper'):
            # CSV holds 17 significant digits; the live path reorders a few sums
            np.testing.assert_allclose([got[round(t, 6)][field][o] for t in common],
                                       [ref[f'{name}_{field}'][idx[round(t, 6)]]
                                        for t in common], rtol=1e-9, atol=1e-12,
                                       err_msg=f'{name} {field}')


def test_the_estimator_learns_what_modelerr_estimate_learns(tmp_path, flights, domain,
                                                            listener):
    import json
    import time

    from modelerr_ros.core.estimate import Estimate
    from msg_adapters.encode import decode_estimate

    params = write_params(tmp_path / 'e.yaml', {'estimator': {
        'model_file': MODEL, 'solve_period_s': 1000.0, 'diagnostics_period_s': 0.2,
        'pause_on_alarm': False, 'estimate_file': str(tmp_path / 'node.json'),
        'qos_depth': QOS_DEPTH}})
    est = start_node('estimator', tmp_path, 'est_jsb', domain, [SIGNALS, params])
    try:
        listener.wait_for(lambda: (listener.status('estimator') or {}).get(
            'samples_ingested') is not None, 60, 'the estimator up')
        N = int(FLIGHT_S / DT) + 1
        for s in range(1, 7):   # each flight its own record: an hour apart
            play(tmp_path, flights / f't{s}.csv', domain, start=10000.0 * s, rate=50.0,
                 wait=1, signals=SIGNALS, timeout=300, model=MODEL)
            listener.wait_for(lambda: int((listener.status('estimator') or {}).get(
                'samples_ingested', 0)) >= s * N, 300, f'flight {s} stored')
        n0 = len(listener.get('/modelerr/estimate'))
        resp = listener.call_trigger('/estimator/solve_now')
        assert resp.success, resp.message
        deadline = time.monotonic() + 300
        while len(listener.get('/modelerr/estimate')) <= n0:
            st = listener.status('estimator') or {}
            assert not st.get('last_outcome', '').startswith('failed'), st
            assert time.monotonic() < deadline, st
            time.sleep(0.1)
        node = decode_estimate(listener.get('/modelerr/estimate')[-1])
    finally:
        est.stop()
    assert 'Traceback' not in est.log()
    cli = Estimate.from_dict(json.loads((flights / 'e.json').read_text()))
    assert len(node.records) == 6
    assert node.disturbance is not None and node.disturbance.calibrated
    # the same samples, the same learning: rtol 1e-3 (the process noise is an optimiser's
    # result, which stops within its own tolerance: measured 6e-6 apart, the node's samples
    # decoded from messages, the CLI's read from the CSV); a learning that differed (another
    # process noise, the turbulent rows in the LP) moves the tolerances by 10-100 %
    np.testing.assert_allclose(node.tolerances, cli.tolerances, rtol=1e-3, atol=1e-9)
    np.testing.assert_allclose(node.disturbance.limits_calm, cli.disturbance.limits_calm,
                               rtol=1e-3)
    assert node.disturbance.disturbed_fraction[-1] > 0.9
