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
The RMI node's logic in-process, without ROS: :class:`modelerr_ros.nodes.rmi_core.RmiCore`.

Simulated F-16 flights (seeded) are fed to the core sample by sample, with an estimate from
:func:`modelerr_ros.core.solver.estimate` on a healthy flight. Its intervals must be those of
:func:`modelerr_ros.core.rmi.intervals` on the same record, its first alarm on a damaged
flight at the same sample, a diagnosis must follow the alarm, and a sample it does not test (a
warm-up, no sample, a stopped bus, a silent input) is never reported as inside. The wall clock
is passed in, so the staleness is driven by the test.
"""

import subprocess
import sys

from modelerr_ros.core.rmi import intervals
from modelerr_ros.core.sampler import Sample
from modelerr_ros.core.solver import estimate
from modelerr_ros.examples import f16
from modelerr_ros.nodes.rmi_core import (CoreSettings, DIAGNOSIS_PERIOD_S, ERROR, RmiCore,
                                         STALE_S, UNMONITORED_ERROR_S, WARN)
import numpy as np
import pytest

K = 3
TRAIN_S = 120.0
FLIGHT_S = 90.0
ONSET_S = 30.0
#: the core steps the same IntervalMonitor the batch path is compared with in test_rmi_node
#: (rtol 1e-9 there through a CSV): here no CSV, the same sums in another order at most
RTOL, ATOL = 1e-9, 1e-13


@pytest.fixture(scope='module')
def model():
    return f16.f16_model()


@pytest.fixture(scope='module')
def est(model):
    # four healthy flights: tolerances that cover a fifth (one flight alone covers only itself)
    train = [f16.simulate(duration=TRAIN_S, seed=seed, model=model)[0]
             for seed in (11, 21, 31, 41)]
    return estimate(model, train)


@pytest.fixture(scope='module')
def flights(model):
    healthy, _ = f16.simulate(duration=FLIGHT_S, seed=15, model=model)
    damaged, _ = f16.simulate(duration=FLIGHT_S, seed=13, model=model,
                              damage=[f16.Damage('M_de', 0.7, ONSET_S)])
    return {'healthy': healthy, 'damaged': damaged}


def _samples(rec, record=0, start_ns=1_000_000_000_000):
    """Yield the record's samples as the sampler gives them (stamps in ns from ``start_ns``)."""
    for i in range(rec.N):
        yield Sample(stamp_ns=start_ns + round(rec.time[i] * 1e9), u=rec.u[i].copy(),
                     y=rec.y[i].copy(), record=record, index=i, time=float(rec.time[i]))


def _core(model, est=None, warmup=0, mid_flight=False):
    core = RmiCore(model, CoreSettings(k=K), lambda s, fresh: (warmup, mid_flight), warmup)
    if est is not None:
        core.set_estimate(est, 'test')
    return core


def _run(core, rec):
    """Feed ``rec`` to ``core``; return the outcomes (one a sample)."""
    return [core.step(s, wall_s=float(i)) for i, s in enumerate(_samples(rec))]


@pytest.mark.parametrize('flight', ['healthy', 'damaged'], ids=['healthy', 'damaged'])
def test_intervals_equal_the_batch_intervals(model, est, flights, flight):
    rec = flights[flight]
    outs = _run(_core(model, est), rec)
    ref = intervals(est, rec, k=K)
    assert all(o.intervals is not None for o in outs)
    for field in ('lower', 'nominal', 'upper'):
        got = np.array([getattr(o.intervals, field) for o in outs])
        np.testing.assert_allclose(got, getattr(ref, field), rtol=RTOL, atol=ATOL,
                                   err_msg=field)
    alarm = np.zeros(rec.N, dtype=bool)
    state = False
    for i, o in enumerate(outs):
        state = state if o.alarm is None else o.alarm
        alarm[i] = state
    np.testing.assert_array_equal(alarm, ref.alarm)


def test_first_alarm_at_the_batch_sample_then_a_diagnosis(model, est, flights):
    rec = flights['damaged']
    core = _core(model, est)
    outs = _run(core, rec)
    ref = intervals(est, rec, k=K)
    assert ref.first_alarm is not None and ref.first_alarm > ONSET_S
    first = int(np.flatnonzero(ref.alarm)[0])
    raised = [i for i, o in enumerate(outs) if o.alarm]
    assert raised and raised[0] == first
    assert any(line.level == 'error' and line.text.startswith('ALARM at')
               for line in outs[first].logs)
    # a diagnosis is tried every period of stamp time from the alarm on: the first, 5 s after
    # the onset, has too little flight to fit (a warning, counted), the next ones isolate M_de
    tried = [i for i, o in enumerate(outs)
             if any(line.text.startswith('diagnosis at') for line in o.logs)]
    period = round(DIAGNOSIS_PERIOD_S / model.dt)
    assert tried == list(range(first + period, rec.N, period))
    diag = [i for i, o in enumerate(outs) if o.diagnosis is not None]
    assert diag and diag[0] > first
    assert core.diagnoses == len(diag) and core.diagnoses_failed == len(tried) - len(diag)
    d = outs[diag[0]].diagnosis
    assert d['verdict'].startswith('M_de')
    assert any(line.text.endswith(f"): {d['verdict']}") for line in outs[diag[0]].logs)
    assert core.diagnosis_text == outs[diag[-1]].diagnosis['verdict']
    assert core.alarms == ref.alarm_episodes and core.alarm == bool(ref.alarm[-1])


def test_a_healthy_flight_raises_no_alarm_and_no_diagnosis(model, est, flights):
    core = _core(model, est)
    outs = _run(core, flights['healthy'])
    assert not any(o.alarm for o in outs) and not any(o.diagnosis for o in outs)
    assert core.alarms == 0 and core.published == flights['healthy'].N
    assert core.blind(wall_s=float(len(outs)), silent_inputs={}) is None


WARMUP = 50


def test_warm_up_is_not_monitored_then_intervals(model, est, flights):
    rec = flights['healthy']
    core = _core(model, est, warmup=WARMUP, mid_flight=True)
    for i, s in enumerate(_samples(rec)):
        out = core.step(s, wall_s=float(i))
        blind = core.blind(wall_s=float(i), silent_inputs={})
        if i < WARMUP - 1:
            assert out.intervals is None, i
            assert blind is not None and blind[0] == WARN
            assert blind[1].startswith('warm-up') and 'inside' not in blind[1]
        elif i >= WARMUP:
            assert out.intervals is not None, i
    assert core.unmonitored == WARMUP
    assert core.published == rec.N - WARMUP


@pytest.mark.parametrize('case, wall_s, silent, level, start', [
    ('no-sample', None, {}, WARN, 'nothing monitored yet'),
    ('stale', STALE_S + 1.0, {}, WARN, 'nothing monitored: no sample for 31 s'),
    ('input-silent', 1.0, {'/fcs': 3.0}, WARN, 'nothing monitored: no sample for 3.0 s'),
    ('input-silent-long', 1.0, {'/fcs': UNMONITORED_ERROR_S}, ERROR,
     'nothing monitored: no sample for 10.0 s'),
], ids=['no-sample', 'stale', 'input-silent', 'input-silent-long'])
def test_blind_never_says_inside(model, est, flights, case, wall_s, silent, level, start):
    core = _core(model, est)
    if wall_s is not None:
        core.step(next(_samples(flights['healthy'])), wall_s=0.0)
    blind = core.blind(wall_s=0.0 if wall_s is None else wall_s, silent_inputs=silent)
    assert blind is not None and blind[0] == level
    assert blind[1].startswith(start) and 'inside' not in blind[1]


def test_no_estimate_no_intervals(model, flights):
    core = _core(model)
    outs = _run(core, flights['healthy'])
    assert all(o.intervals is None for o in outs)
    assert core.unmonitored == flights['healthy'].N and core.blind(0.0, {}) is None


def test_a_new_k_reruns_the_record(model, est, flights):
    rec = flights['damaged']
    core = _core(model, est)
    _run(core, rec)
    assert core.alarm
    out = core.configure(CoreSettings(k=rec.N + 1))
    assert core.reruns == 1 and out.alarm is False and not core.alarm
    assert any(line.text.startswith(f'k = {rec.N + 1}') for line in out.logs)


def test_accepting_the_diagnosis_runs_on_the_damaged_model(model, est, flights):
    core = _core(model, est)
    ok, text, out = core.accept_last()
    assert not ok and text.startswith('no diagnosis to accept yet') and not out.events
    _run(core, flights['damaged'])
    assert core.last_diagnosis is not None and core.last_diagnosis.isolated == ('M_de',)
    ok, text, out = core.accept_last()
    assert ok and text.startswith('diagnosis accepted (service)'), text
    pubs = [e for e in out.events if getattr(e, 'topic', None) == 'accepted']
    assert len(pubs) == 1 and pubs[0].data['isolated'] == ['M_de']
    assert pubs[0].data['how'] == 'service' and core.rebaselines == 1
    assert core.accepted_text.startswith('M_de') and core.last_diagnosis is None
    ok, text, _ = core.accept_last()
    assert ok and text.startswith('already accepted')


def test_the_core_imports_without_ros():
    code = ('import sys\n'
            'class Block:\n'
            '    def find_spec(self, name, path=None, target=None):\n'
            "        if name.split('.')[0] in ('rclpy', 'rosidl_runtime_py', 'std_msgs',\n"
            "                                  'sensor_msgs', 'diagnostic_msgs', 'std_srvs',\n"
            "                                  'msg_adapters'):\n"
            "            raise ImportError('blocked for the test: ' + name)\n"
            'sys.meta_path.insert(0, Block())\n'
            'import modelerr_ros.nodes.rmi_core\n'
            "print('ok')\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
