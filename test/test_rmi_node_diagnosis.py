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
The RMI node's diagnosis over real DDS equals ``modelerr diagnose`` on the same samples.

A player process publishes a damaged flight (elevator -40 % from 75 s, seed 7231, open-loop
F-16); the RMI node process, with the estimate of the healthy flight of the same seed, alarms,
then diagnoses every 5 s of stamp time for 60 s and publishes the JSON on modelerr/diagnosis
(latched). Its last diagnosis must be what ``modelerr diagnose`` writes for the flight cut at
that refresh, times shifted by the player's start stamp.
"""

import json

from conftest import cut
import numpy as np
import pytest

from ros_helpers import (CONFIG, domain_id, modelerr, node_listener, play, RMI_CFG, start_node,
                         write_params)

pytestmark = pytest.mark.ros

FLIGHT_S = 150.0
ONSET = 75.0
START = 3000.0
#: live and offline fits agree to this fraction of the entry's 95 % interval (see below)
FIT_ATOL = 1e-3
MODEL = str(CONFIG / 'f16_longitudinal.yaml')


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp('diag_flights')
    for name, extra in (('a', []), ('d', ['--damage', f'M_de=0.6@{ONSET}'])):
        modelerr('simulate', 'f16', '-o', str(d / f'{name}.csv'), '--duration', str(FLIGHT_S),
                 '--seed', '7231', *extra, cwd=d)
    modelerr('estimate', MODEL, str(d / 'a.csv'), '-o', str(d / 'a.json'), cwd=d)
    return d


def test_live_diagnosis_equals_modelerr_diagnose(tmp_path, flights):
    from modelerr_ros.core.estimate import Estimate
    from modelerr_ros.core.records import read_csv, write_record_csv
    from modelerr_ros.core.rmi import intervals
    from modelerr_ros.examples.f16 import f16_model

    model = f16_model()
    rec = read_csv(flights / 'd.csv', model)
    alarm = intervals(Estimate.load(flights / 'a.json'), rec).first_alarm
    assert alarm is not None and alarm > ONSET
    due = [j for j in range(1, 13) if alarm + 5.0 * j <= FLIGHT_S + 1e-9]
    assert len(due) >= 3
    domain = domain_id(57)
    listener = node_listener(domain, 'diagnosis')
    params = write_params(tmp_path / 'p.yaml', {'rmi_monitor': {'diagnostics_period_s': 0.2}})
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_diag', domain, [*RMI_CFG, params],
                     overrides={'estimate_file': str(flights / 'a.json')})
    try:
        play(tmp_path, flights / 'd.csv', domain, start=START, rate=20.0, wait=1)

        def done():
            # the last refresh can come before the flight's last samples: wait for both
            st = listener.status('rmi_monitor') or {}
            n = int(st.get('diagnoses_published', -1)) + int(st.get('diagnoses_failed', 0))
            return n == len(due) and st.get('samples') == str(rec.N) and st
        listener.wait_for(done, 60, f'{len(due)} diagnoses and all {rec.N} samples')
        # the same samples, cut at the last refresh, through the command line
        end = alarm + 5.0 * due[-1]
        write_record_csv(tmp_path / 'cut.csv', model, cut(rec, end))
        modelerr('diagnose', MODEL, str(flights / 'a.json'), str(tmp_path / 'cut.csv'), '-o',
                 str(tmp_path / 'cli.json'), cwd=tmp_path)
        cli = json.loads((tmp_path / 'cli.json').read_text())

        def last_refresh():
            # the latched topic (depth 1) delivers the last diagnosis, perhaps after the
            # status: wait for the one whose onset and alarm the command line found
            msgs = listener.get('/modelerr/diagnosis')
            if not msgs:
                return None
            d = json.loads(msgs[-1].data)
            same = (abs(d['onset_s'] - START - cli['onset_s']) < 1e-6
                    and abs(d['alarm_s'] - START - cli['alarm_s']) < 1e-6
                    and all(abs(a['value'] - b['value']) <= FIT_ATOL * (b['ci'][1] - b['ci'][0])
                            for a, b in zip(d['entries'], cli['entries'])))
            return d if same else None
        try:
            live = listener.wait_for(last_refresh, 10, 'the diagnosis of the last refresh')
        except AssertionError:
            msgs = listener.get('/modelerr/diagnosis')
            live = json.loads(msgs[-1].data) if msgs else {}   # compared below, for the message
        assert rmi.p.poll() is None, rmi.log()
    finally:
        rmi.stop()
        listener.close()
    assert 'Traceback' not in rmi.log()
    assert set(live) == set(cli)
    assert live['isolated'] == cli['isolated'] == ['M_de']
    assert live['verdict'] == cli['verdict']
    # stamp seconds against record seconds: the player's start apart (ns stamps, 1e-9 s)
    assert live['onset_s'] - START == pytest.approx(cli['onset_s'], abs=1e-6)
    assert live['alarm_s'] - START == pytest.approx(cli['alarm_s'], abs=1e-6)
    for a, b in zip(live['entries'], cli['entries']):
        assert a['name'] == b['name'] and a['outside_tolerance'] == b['outside_tolerance']
        # the same healthy model: the estimate's corrected nominal, exactly (17 digits)
        np.testing.assert_allclose(a['healthy'], b['healthy'], rtol=1e-9, err_msg=a['name'])
        # the fits: the same samples up to the rad <-> deg round trip of the messages (a few
        # ulps), which a weakly identified entry's damped Gauss-Newton steps can carry to
        # 1e-4 of its value (X_V, seen once in CI); within a thousandth of the entry's own
        # 95 % interval, far below what the diagnosis can tell apart
        width = b['ci'][1] - b['ci'][0]
        np.testing.assert_allclose([a['value'], *a['ci']], [b['value'], *b['ci']], rtol=0,
                                   atol=FIT_ATOL * width + 1e-15, err_msg=a['name'])
