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
The estimator's learning core, driven in-process: no rclpy, no DDS.

Simulated F-16 flights are fed one grid sample at a time, as the node's sampler hands them on;
the core's solves, freeze, reset, accepted diagnoses and ``~/solve_now`` answers are checked
against the batch solver and the node's messages.
"""

import json
import re
import subprocess
import sys

from modelerr_ros.core.estimate import Estimate
from modelerr_ros.core.initial import warmup_samples
from modelerr_ros.core.sampler import Sample
from modelerr_ros.core.solver import estimate, EstimateOptions
from modelerr_ros.examples import f16
from modelerr_ros.nodes.estimator_core import CoreSettings, EstimatorCore, Note, OK, WARN
import numpy as np
import pytest

DURATION = 200.0    # seconds of flight: 1001 samples at 0.2 s, a solve well under a second


@pytest.fixture(scope='module')
def flight():
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=DURATION, seed=3, model=model)
    return model, rec


def make_core(model, tmp_path=None, **settings) -> EstimatorCore:
    """Return a core with the node's default options (estimate file in ``tmp_path`` if given)."""
    if tmp_path is not None:
        settings.setdefault('estimate_file', str(tmp_path / 'est.json'))
    # as the node's record_warmup for an open-loop model: the first record from x0, a later
    # one (after a gap or a reset) with its initial state fitted to 20 s of outputs
    warm = warmup_samples(model.dt, 20.0)
    return EstimatorCore(model, EstimateOptions(), CoreSettings(**settings),
                         record_warmup=lambda s, fresh: 0 if fresh else warm)


def feed(core: EstimatorCore, rec, record: int = 0, lo: int = 0, hi: int | None = None):
    """Feed samples ``lo:hi`` of ``rec`` as record ``record``; return the notes they gave."""
    notes = []
    for k in range(lo, rec.N if hi is None else hi):
        s = Sample(stamp_ns=int(round(rec.time[k] * 1e9)), u=rec.u[k], y=rec.y[k],
                   record=record, index=k - lo, time=float(rec.time[k]))
        got = core.ingest(s)
        notes.extend(got.notes)
    return notes


def solve_once(core: EstimatorCore, stamp_ns: int = 1):
    """Run the solve the core decides on, as the node's worker does; return its estimate."""
    job = core.next_job()
    assert job is not None, 'the core has something to solve on'
    solved = core.solve(job.snap)
    try:
        assert core.finish(job, solved, 0.5, 0, stamp_ns) is None, solved.error
    finally:
        core.end_job()
    return job, solved.est


def test_a_solve_equals_the_batch_estimate_on_the_same_records(flight, tmp_path):
    model, rec = flight
    core = make_core(model, tmp_path)
    assert feed(core, rec) == []
    assert core.stream.samples == rec.N and core.gate.learned_samples == rec.N
    job, est = solve_once(core)
    assert job.samples == rec.N and not job.final
    batch = estimate(model, [s.record for s in job.snap])
    # same samples, same code, both from a zero correction: only float rounding differs
    # (rtol 1e-6 as the node tests against `modelerr estimate`)
    np.testing.assert_allclose(est.tolerances, batch.tolerances, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(est.corrections, batch.corrections, rtol=1e-6, atol=1e-12)
    assert est.lp.status == 'optimal' and core.latest is est and core.solves == 1
    assert core.last_outcome == f'estimate from {rec.N} samples in 0.500 s'
    # the files the node writes, and the line it logs
    assert core.write_files(job.snap, est) is None
    assert Estimate.load(tmp_path / 'est.json').tolerances.tolist() == est.tolerances.tolist()
    assert core.samples_log.path.exists()
    assert core.solved_line(job, est, 0.5).startswith(
        f'estimate from {rec.N} learned samples ({rec.N} received) in 500 ms, LP optimal')
    assert core.summary() == (OK, f'learning, {rec.N} samples, 1 solves')


def test_solve_now_answers_too_few_samples_and_nothing_new(flight):
    model, rec = flight
    core = make_core(model, min_samples=50)
    feed(core, rec, hi=20)
    answer = core.solve_now()
    assert (answer.success, answer.message, answer.wake) == (
        False, 'only 20 samples, need 50', False)
    assert core.next_job() is None            # the timer's tick does not solve either
    feed(core, rec, lo=20, hi=400)
    answer = core.solve_now()
    assert answer.success and answer.wake
    assert answer.message == 'solve queued on 400 samples; the outcome goes to /diagnostics'
    solve_once(core)
    answer = core.solve_now()
    assert (answer.success, answer.message) == (
        False, 'no new samples since the estimate on 400 samples')
    assert core.next_job() is None


def test_freeze_stops_learning_but_not_ingesting(flight):
    model, rec = flight
    core = make_core(model)
    feed(core, rec, hi=300)
    assert core.freeze(True) == 'learning frozen'
    assert not core.learning and core.summary() == (WARN, 'learning paused: frozen by service')
    feed(core, rec, lo=300, hi=600)
    # every sample is taken (the nominal state goes on), only the first 300 are learned
    assert core.stream.samples == 600 and core.gate.learned_samples == 300
    job, _ = solve_once(core)
    assert job.samples == 300
    assert core.freeze(False) == 'learning unfrozen'
    feed(core, rec, lo=600, hi=700)
    assert core.gate.learned_samples == 400


def test_reset_forgets_and_drops_a_solve_under_way(flight, tmp_path):
    model, rec = flight
    core = make_core(model, tmp_path)
    feed(core, rec, hi=500)
    job = core.next_job()
    solved = core.solve(job.snap)
    msg = core.reset()
    assert msg == ('forgot 500 samples (the estimate file is kept until the next solve; the '
                   'samples file is kept beside it as est.samples.bin.before-reset at the next '
                   'write)')
    assert core.stream.samples == 0 and core.gate.learned_samples == 0
    assert core.last_outcome == 'reset: no solve since'
    # no write before the reset: the 500 samples were written first, then kept at the next
    # write, never lost
    from modelerr_ros.core.samplelog import read_log
    assert core.write_at_stop().level == 'info'
    kept = core.samples_log.path.with_name(core.samples_log.path.name + '.before-reset')
    assert sum(r.N for r, _, _ in read_log(kept, model)[0]) == 500
    # the solve started before the reset does not count
    assert core.finish(job, solved, 0.1, 0, 1) == Note(
        'info', 'a solve started before ~/reset finished: dropped')
    core.end_job()
    assert core.latest is None and core.solves == 0
    # the next record after a reset starts mid-flight, and says so
    notes = feed(core, rec, record=1, lo=500, hi=700)
    assert [n.level for n in notes] == ['info']
    assert notes[0].text == ('record live0 starts mid-flight at 100.000 s (after a gap, dropped '
                             'messages or a time reset): initial state fitted to its first 100 '
                             'samples')
    assert core.solve_now().wake


def test_an_accepted_diagnosis_forgets_once_per_onset(flight):
    model, rec = flight
    core = make_core(model)
    feed(core, rec, hi=300)
    data = json.dumps({'onset_s': 12.5, 'isolated': ['M_de']})
    note = core.accept(data, 'modelerr/accepted_diagnosis')
    assert note.level == 'warning'
    assert note.text == ('the RMI node accepted a diagnosis (M_de changed from 12.500 s): forgot '
                         '300 samples of the healthy aircraft; learning the damaged one afresh')
    assert core.rebased_s == 12.5 and core.rebases == 1 and core.stream.samples == 0
    feed(core, rec, record=1, lo=300, hi=600)
    # the same acceptance again (latched, heard after a restart): nothing forgotten
    again = core.accept(data, 'modelerr/accepted_diagnosis')
    assert again == Note('info', 'accepted diagnosis from 12.500 s: already learning after it')
    assert core.rebases == 1 and core.stream.samples == 300
    _, est = solve_once(core)
    assert est.extra['learned_after_onset_s'] == 12.5
    status = core.status_values({})
    assert status['rebases'] == 1 and status['learned_after_onset_s'] == '12.500'
    bad = core.accept('{"onset_s": "soon"}', 'modelerr/accepted_diagnosis')
    assert bad.level == 'error' and core.rejected_accepted == 1
    assert bad.text.startswith('accepted diagnosis on modelerr/accepted_diagnosis not '
                               'understood (')
    # a later onset forgets again
    assert core.accept(json.dumps({'onset_s': 30.0, 'isolated': ['M_de']}),
                       'x').level == 'warning'
    assert core.rebases == 2 and core.stream.samples == 0


@pytest.mark.parametrize('data, match', [
    ('{"accepted": 1, "onset_s": "1_0", "onset_s": "5e2", "isolated": "M_de"}',
     "key 'onset_s' appears twice"),
    ('{"onset_s": "5e2", "isolated": ["M_de"]}', "onset_s '5e2' is not a finite number"),
    ('{"onset_s": true, "isolated": ["M_de"]}', "onset_s 'True' is not a finite number"),
    ('{"onset_s": 5.0, "isolated": "M_de"}', "isolated 'M_de' is not a list of entry names"),
    ('{"onset_s": 5.0, "isolated": []}', r"isolated '\[\]' is not a list of entry names"),
    ('[5.0]', 'not a JSON object'),
    ('{"onset_s": 5.0, "isolated": ["M_dee"]}', r"isolated \['M_dee'\] are not entries"),
    ('{"onset_s": 5.0, "isolated": ["M_de"], "kind": "sensor"}', 'a sensor fault is no entry'),
    ('{"onset_s": 1e300, "isolated": ["M_de"]}', r'onset_s 1e\+300 is outside'),
], ids=['duplicate-key', 'onset-text', 'onset-bool', 'isolated-string', 'isolated-empty',
        'not-an-object', 'unknown-entry', 'sensor-kind', 'onset-huge'])
def test_a_malformed_accepted_diagnosis_forgets_nothing(flight, data, match):
    """A message the RMI node would not send is counted and logged, the samples are kept."""
    model, rec = flight
    core = make_core(model)
    feed(core, rec, hi=300)
    note = core.accept(data, 'modelerr/accepted_diagnosis')
    assert note.level == 'error' and re.search(match, note.text), note.text
    assert core.rejected_accepted == 1 and core.rebases == 0 and core.stream.samples == 300


def test_learn_then_monitor_solves_once_at_the_end(flight):
    model, rec = flight
    core = make_core(model, mode='learn_then_monitor', learn_duration_s=10.0)
    notes = feed(core, rec, hi=400)
    assert Note('info', 'learned 10 s of data: final solve, then monitoring only') in notes
    assert core.gate.learned_out and core.gate.learned_samples < 60    # 10 s: 50 samples
    job, _ = solve_once(core)
    assert job.final and core.gate.final_done
    assert core.solve_now().message.startswith('learn_then_monitor: learning is over')


def test_an_alarm_pauses_learning_for_the_hold(flight):
    model, rec = flight
    core = make_core(model, alarm_hold_s=2.0)
    feed(core, rec, hi=100)
    note = core.alarm(True)
    assert note.level == 'warning' and note.text.startswith('RMI alarm: learning paused')
    assert core.alarm(True) is None
    feed(core, rec, lo=100, hi=200)
    assert core.gate.learned_samples == 100
    core.alarm(False)
    notes = feed(core, rec, lo=200, hi=400)
    assert Note('info', 'no RMI alarm for 2 s of data: learning again') in notes
    assert 100 < core.gate.learned_samples < 300


BLOCKED = r"""
import sys

class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('rclpy', 'std_msgs', 'std_srvs', 'diagnostic_msgs',
                                  'sensor_msgs', 'rcl_interfaces', 'msg_adapters'):
            raise ImportError('blocked for the test: ' + name)
        return None

sys.meta_path.insert(0, Block())
import modelerr_ros.nodes.estimator_core
print(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'))
"""


def test_the_core_imports_without_rclpy():
    out = subprocess.run([sys.executable, '-c', BLOCKED], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == '[]'


def test_a_newer_offline_npz_is_resumed_and_the_nodes_log_kept(flight, tmp_path):
    """Resume from a .npz newer than the node's log: the log is kept, never written over."""
    import os

    from modelerr_ros.core.samplelog import log_path, read_log
    from modelerr_ros.core.stream import samples_path, save_samples

    model, rec = flight
    core = make_core(model, tmp_path)
    feed(core, rec, hi=300)
    assert core.write_at_stop().level == 'info'          # the node's log: 300 samples
    log = log_path(tmp_path / 'est.json')
    npz = samples_path(tmp_path / 'est.json')
    save_samples(npz, [(rec, None, 0)], model)           # an offline one, 1001 samples
    t = log.stat().st_mtime_ns
    os.utime(npz, ns=(t + 10**9, t + 10**9))
    again = make_core(model, tmp_path)
    notes, est = again.resume()
    assert est is None and again.stream.samples == rec.N
    assert any(n.level == 'warning' and f'{log.name}.before-resume' in n.text for n in notes)
    assert again.write_at_stop().level == 'info'
    kept = log.with_name(log.name + '.before-resume')
    assert sum(r.N for r, _, _ in read_log(kept, model)[0]) == 300
    assert sum(r.N for r, _, _ in read_log(log, model)[0]) == rec.N
