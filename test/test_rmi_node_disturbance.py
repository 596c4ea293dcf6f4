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
The RMI node over real DDS with a learned disturbance model (JSBSim c172p in turbulence).

The estimate is made by ``modelerr estimate`` from the shipped c172p model file
(``process_noise: learn``) on five calm flights and one turbulent one; the node monitors a
held-out damaged flight in turbulence played from another process and publishes exactly the
intervals and alarm of ``modelerr monitor``, the window test included.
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


@pytest.fixture(scope='module')
def domain():
    return domain_id(23)


@pytest.fixture(scope='module')
def listener(domain):
    lis = node_listener(domain, 'alarm', 'intervals')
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
        'diagnostics_period_s': 0.2}})
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_jsb', domain, [SIGNALS, params])
    try:
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get(
            'estimate_switches') is not None, 60, 'the node up')
        start = 3000.0
        play(tmp_path, flights / 'dmg.csv', domain, start=start, rate=50.0, wait=1,
             signals=SIGNALS, timeout=300, model=MODEL)
        N = int(FLIGHT_S / DT) + 1
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get('samples')
                          == str(N), 120, 'every sample')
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
