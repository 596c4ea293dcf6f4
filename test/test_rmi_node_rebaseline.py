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
The RMI node monitors on the damaged model after a diagnosis is accepted, over real DDS.

The node runs with the shipped configs (the F-16 with its observer) and the estimate of the
five training flights of the F-16 comparison. A player process publishes a flight with two
successive failures: elevator effectiveness M_de -30 % at 120 s, pitch damping M_q -40 % at
240 s (seeds 7341 and 7342, no other test uses them).

- ``rebaseline: auto`` (``rebaseline_after_s`` 10): both failures are detected, diagnosed and
  accepted; after each acceptance the alarm clears, no alarm comes between the two, and the
  accepted diagnoses are those ``replay`` / ``diagnose_after`` give offline on the same samples.
- ``rebaseline: off`` and the ``~/accept_diagnosis`` service called at 200 s (the flight played
  in two parts, the call between them): the alarm clears, no alarm comes until the second
  failure, which alarms again and is named.
"""

from dataclasses import replace
import json
import re

from conftest import cut
from modelerr_ros.core.diagnose import diagnose_after
from modelerr_ros.core.errors import DataError
from modelerr_ros.core.estimate import Estimate
from modelerr_ros.core.records import read_csv, write_record_csv
from modelerr_ros.examples import f16
import numpy as np
import pytest

from ros_helpers import (domain_id, node_listener, play, SHIPPED_RMI_CFG, start_node,
                         write_params)

pytestmark = pytest.mark.ros

FLIGHT_S = 330.0
FAILURES = (('M_de', 0.7, 120.0), ('M_q', 0.6, 240.0))
START = 5000.0
PERIOD_S = 5.0          # the node's diagnosis refresh
AFTER_S = 10.0          # rebaseline_after_s


@pytest.fixture(scope='module')
def files(tmp_path_factory, f16_observer_estimate):
    d = tmp_path_factory.mktemp('rebaseline_node')
    model = f16.f16_observer_model()
    f16_observer_estimate.save(d / 'est.json')
    dmg = [f16.Damage(n, f, t) for n, f, t in FAILURES]
    for seed in (7341, 7342):
        rec = f16.simulate(duration=FLIGHT_S, seed=seed, noise=True, damage=dmg)[0]
        write_record_csv(d / f'f{seed}.csv', model, rec)
    return d


def offline_auto(est, rec):
    """Return the diagnoses the node accepts with rebaseline: auto (record time)."""
    from modelerr_ros.core.diagnose import replay

    accepted = []
    while True:
        alarm = replay(est, rec, accepted).intervals.first_alarm
        if alarm is None or (accepted and alarm <= accepted[-1].onset_s):
            return accepted
        stable = None
        for j in range(1, 13):
            try:
                d = diagnose_after(est, cut(rec, alarm + PERIOD_S * j), accepted)
            except DataError:
                continue
            at = alarm + PERIOD_S * j
            if not d.isolated:
                stable = None
                continue
            if stable is None or stable[0] != d.isolated:
                stable = (d.isolated, at)
            if at - stable[1] >= AFTER_S - 1e-9:
                accepted.append(d)
                break
        else:
            return accepted


def stamp(line, before):
    """Record seconds of the stamp after ``before`` in a log line."""
    return float(re.search(before + r' ([0-9.]+) s', line).group(1)) - START


def run_node(tmp_path, files, seed, domain, params, during=None):
    listener = node_listener(domain, 'diagnosis', 'alarm', 'accepted_diagnosis')
    p = write_params(tmp_path / 'p.yaml', {'rmi_monitor': {'diagnostics_period_s': 0.2,
                                                           **params}})
    rmi = start_node('rmi_monitor', tmp_path, 'rmi_rebase', domain, [*SHIPPED_RMI_CFG, p],
                     overrides={'estimate_file': str(files / 'est.json')})
    N = read_csv(files / f'f{seed}.csv', f16.f16_observer_model()).N
    try:
        listener.wait_for(lambda: listener.status('rmi_monitor'), 30, 'the node up')
        if during is None:
            play(tmp_path, files / f'f{seed}.csv', domain, start=START, rate=10.0, wait=1)
        else:
            during(listener, rmi)
        st = listener.wait_for(
            lambda: (listener.status('rmi_monitor') or {}).get('samples') == str(N)
            and listener.status('rmi_monitor'), 60, 'every sample monitored')
        # every acceptance is published for the estimator (latched: the last one at least)
        n = int(st.get('diagnoses_accepted', 0))
        if n:
            listener.wait_for(lambda: any(json.loads(m.data)['accepted'] == n for m in
                                          listener.get('/modelerr/accepted_diagnosis')),
                              10, f'acceptance {n} on modelerr/accepted_diagnosis')
        assert rmi.p.poll() is None, rmi.log()
    finally:
        rmi.stop()
        listener.close()
    log = rmi.log()
    assert 'Traceback' not in log, log
    return listener, st, log


def test_auto_rebaseline_two_failures_over_dds(tmp_path, files):
    est = Estimate.load(files / 'est.json')
    rec = read_csv(files / 'f7341.csv', est.model)
    want = offline_auto(est, rec)
    assert [d.isolated for d in want] == [('M_de',), ('M_q',)]
    listener, st, log = run_node(tmp_path, files, 7341, domain_id(61),
                                 {'rebaseline': 'auto', 'rebaseline_after_s': AFTER_S})
    # both accepted, the alarm clear at the end
    assert st['diagnoses_accepted'] == '2' and st['_level'] == 0, st
    assert 'M_q' in st['damaged_model'] and st['outputs_in_alarm'] == '', st
    assert listener.get('/modelerr/alarm')[-1].data is False
    accepted = [line for line in log.splitlines()
                if 'diagnosis accepted (rebaseline: auto' in line]
    assert len(accepted) == 2 and all('alarm clear' in line for line in accepted), accepted
    assert 'M_de' in accepted[0] and 'M_q' in accepted[1]
    # every alarm lies between a failure and the acceptance of its diagnosis: none between
    at = [stamp(line, r'accepted \(rebaseline: auto[^)]*\) at') for line in accepted]
    alarms = [stamp(line, 'ALARM at') for line in log.splitlines() if 'ALARM at' in line]
    assert alarms
    for t in alarms:
        assert any(f[2] <= t <= a for f, a in zip(FAILURES, at)), (t, at)
    last = json.loads(listener.get('/modelerr/accepted_diagnosis')[-1].data)
    assert last['isolated'] == ['M_q'] and last['how'].startswith('rebaseline: auto')
    assert abs(last['onset_s'] - START - want[1].onset_s) < 1e-6, last
    # the node's accepted diagnoses are the offline ones (stamp = record time + START)
    live = [json.loads(m.data) for m in listener.get('/modelerr/diagnosis')]
    for d in want:
        match = [m for m in live if abs(m['onset_s'] - START - d.onset_s) < 1e-6
                 and m['isolated'] == list(d.isolated)]
        assert match, (d.onset_s, [(m['onset_s'], m['isolated']) for m in live])
        got = match[-1]['entries']
        for a, b in zip(got, d.entries):
            # the same samples and arithmetic; the CSV holds 17 significant digits
            np.testing.assert_allclose([a['value'], *a['ci']], [b.value, *b.ci], rtol=1e-9,
                                       atol=1e-15, err_msg=b.name)


def test_accept_diagnosis_service_over_dds(tmp_path, files):
    model = f16.f16_observer_model()
    rec = read_csv(files / 'f7342.csv', model)
    # the flight in two parts, the second continuing the first's stamps: the service is
    # called between them, after the node has taken every sample of the first (no race with
    # the player)
    split = 200.0
    first, second = rec.time <= split + 1e-9, rec.time > split + 1e-9
    write_record_csv(tmp_path / 'a.csv', model, replace(rec, time=rec.time[first],
                                                        u=rec.u[first], y=rec.y[first]))
    write_record_csv(tmp_path / 'b.csv', model, replace(rec, time=rec.time[second],
                                                        u=rec.u[second], y=rec.y[second]))
    n1 = int(first.sum())
    responses = []
    domain = domain_id(62)

    def during(listener, rmi):
        play(tmp_path, tmp_path / 'a.csv', domain, start=START, rate=10.0, wait=1)
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get('samples')
                          == str(n1), 60, 'the first part taken')
        msgs = listener.wait_for(lambda: listener.get('/modelerr/diagnosis'), 10,
                                 'a diagnosis')
        assert json.loads(msgs[-1].data)['isolated'] == ['M_de']
        responses.append(listener.call_trigger('/rmi_monitor/accept_diagnosis'))
        play(tmp_path, tmp_path / 'b.csv', domain, start=START + rec.time[second][0],
             rate=10.0, wait=1)

    listener, st, log = run_node(tmp_path, files, 7342, domain, {'rebaseline': 'off'}, during)
    resp = responses[0]
    assert resp.success, resp.message
    assert 'monitoring on the damaged model' in resp.message and 'M_de' in resp.message
    assert 'alarm clear' in resp.message
    # one record throughout (the second part continues the first), accepted once: no alarm
    # from the acceptance to the second failure, which alarms again and is named
    assert 'record starts mid-flight' not in log
    assert st['diagnoses_accepted'] == '1' and 'M_de' in st['damaged_model'], st
    at = stamp(resp.message, r'accepted \(service\) at')
    assert at == pytest.approx(split, abs=1e-6)
    alarms = [stamp(line, 'ALARM at') for line in log.splitlines() if 'ALARM at' in line]
    assert not [t for t in alarms if at < t < FAILURES[1][2]], (at, alarms)
    assert [t for t in alarms if t >= FAILURES[1][2]], alarms
    last = json.loads(listener.get('/modelerr/diagnosis')[-1].data)
    assert last['isolated'] == ['M_q'], last['verdict']
    assert last['onset_s'] - START >= FAILURES[1][2] - 5.0
    assert rec.N == int(st['samples'])
