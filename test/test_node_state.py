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
The estimator's state folder: checked at start, locked, kept, and a lossy stop that says so.

Each case starts the installed estimator as its own process; the waits are on what the node
writes to its log (its start, its refusal), never on a sleep.
"""

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import time

import pytest

from ros_helpers import CONFIG, domain_id, EST_CFG, modelerr, start_node

pytestmark = pytest.mark.ros

MODEL = str(CONFIG / 'f16_longitudinal.yaml')
READY = 'listening on'


@pytest.fixture(scope='module')
def domain():
    return domain_id(53)


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    """Write a 150 s flight, its estimate and its samples (``a.json``, ``a.samples.npz``)."""
    d = tmp_path_factory.mktemp('state_flights')
    modelerr('simulate', 'f16', '-o', str(d / 'a.csv'), '--duration', '150', '--seed', '51',
             cwd=d)
    modelerr('estimate', MODEL, str(d / 'a.csv'), '-o', str(d / 'a.json'), cwd=d)
    return d


def state(flights, folder):
    """Copy the estimate and its samples into ``folder`` as ``e.json``; return its path."""
    from modelerr_ros.core.stream import samples_path

    folder.mkdir(parents=True, exist_ok=True)
    est = folder / 'e.json'
    shutil.copy(flights / 'a.json', est)
    shutil.copy(samples_path(flights / 'a.json'), samples_path(est))
    return est


def wait_log(proc, text, timeout=60.0):
    """Wait until the node's log holds ``text`` (or the process ended); return the log."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        log = proc.log()
        if text in log or proc.p.poll() is not None:
            return log
        time.sleep(0.05)
    raise AssertionError(f'{text!r} not in the log within {timeout:g} s:\n{proc.log()}')


def stopped(proc):
    """Stop with SIGINT; return the exit code and the log."""
    proc.stop()
    return proc.p.returncode, proc.log()


def run_to_exit(tmp_path, domain, overrides):
    """Start an estimator that is to exit by itself; return its exit code and log."""
    proc = start_node('estimator', tmp_path, 'est', domain, list(EST_CFG), overrides)
    try:
        code = proc.wait(60)
    finally:
        proc.stop()
    return code, proc.log()


def no_traceback(log):
    for bad in ('Traceback', 'RCLError', 'internal error'):
        assert bad not in log, f'{bad!r} in the log:\n{log}'


def tamper(path, fn):
    d = json.loads(path.read_text())
    fn(d)
    # 1e999 is how JSON says "infinite" (it reads as inf): what a damaged file can hold
    path.write_text(json.dumps(d).replace('"INF"', '1e999').replace('"-INF"', '-1e999')
                    .replace('"NAN"', 'NaN'))


def set_key(*keys, value):
    def fn(d):
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value
    return fn


@pytest.mark.parametrize('fn, says', [
    (set_key('parameters', 0, 'correction', value='INF'),
     "parameter 'X_V' correction inf is larger than 1e+12"),
    (set_key('parameters', 2, 'correction', value='-INF'),
     "parameter 'Z_alpha' correction -inf is larger than 1e+12"),
    # NaN: no JSON at all (the file cannot be read)
    (set_key('parameters', 0, 'correction', value='NAN'), 'NaN is not a number JSON allows'),
    (set_key('lp', 'objective', value='INF'), 'lp.objective = inf'),
    (set_key('records', 0, 'end', value='INF'), 'records[0].end = inf'),
    # finite, but not what the model block holds (the next solve would start from it)
    (set_key('parameters', 0, 'correction', value=1e12),
     'the parameters and the model do not agree'),
], ids=['correction-inf', 'correction-minus-inf', 'correction-nan', 'lp-objective-inf',
        'record-end-inf', 'correction-huge'])
def test_resume_refuses_an_estimate_with_a_bad_value_and_keeps_the_samples(
        tmp_path, flights, domain, fn, says):
    from modelerr_ros.core.records import read_csv
    from modelerr_ros.examples.f16 import f16_model

    est = state(flights, tmp_path / 'state')
    tamper(est, fn)
    n = read_csv(flights / 'a.csv', f16_model()).N
    proc = start_node('estimator', tmp_path, 'est', domain, list(EST_CFG),
                      {'estimate_file': str(est), 'resume': 'true'})
    try:
        wait_log(proc, READY)
    finally:
        code, log = stopped(proc)
    assert code == 0, log
    no_traceback(log)
    refused = [line for line in log.splitlines() if 'cannot resume the estimate' in line]
    assert len(refused) == 1, log
    assert says in refused[0] and f'learning afresh from the {n} resumed samples' in refused[0]
    # no estimate in force; every resumed sample written back at the stop
    assert f'stopped: {n} samples written' in log and '(no estimate yet)' in log, log


@pytest.mark.parametrize('make, what', [
    (lambda d: (d / 'file').write_text('x') and d / 'file' / 'e.json', 'is a file, not a folder'),
    (lambda d: (d / 'e.json').mkdir() or d / 'e.json', 'is not a regular file'),
    (lambda d: (d / 'e.samples.bin').mkdir() or d / 'e.json', 'is not a regular file'),
    (lambda d: Path('/proc/modelerr_state/e.json'), 'cannot make its folder'),
], ids=['parent-is-a-file', 'estimate-is-a-folder', 'samples-is-a-folder', 'read-only-fs'])
def test_an_unusable_state_path_is_refused_at_start(tmp_path, domain, make, what):
    est = make(tmp_path)
    code, log = run_to_exit(tmp_path, domain, {'estimate_file': str(est)})
    assert code == 2, log
    lines = [line for line in log.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith('error: estimate_file ') and what in lines[0], \
        log


def test_a_stop_that_cannot_write_exits_non_zero(tmp_path, flights, domain):
    folder = tmp_path / 'state'
    est = state(flights, folder)
    proc = start_node('estimator', tmp_path, 'est', domain, list(EST_CFG),
                      {'estimate_file': str(est), 'resume': 'true'})
    try:
        wait_log(proc, READY)
        # the folder goes away under the node, a file in its place: nothing can be written
        folder.rename(tmp_path / 'moved')
        folder.write_text('not a folder')
    finally:
        code, log = stopped(proc)
    no_traceback(log)
    assert code == 1, log
    assert 'stopping: cannot write' in log and 'are lost' in log, log


def test_a_start_without_resume_keeps_the_previous_files(tmp_path, flights, domain):
    from modelerr_ros.core.stream import samples_path

    est = state(flights, tmp_path / 'state')
    (tmp_path / 'state' / 'e~1.json').write_text('an older backup')
    before = {p.name: p.read_bytes() for p in (est, samples_path(est))}
    proc = start_node('estimator', tmp_path, 'est', domain, list(EST_CFG),
                      {'estimate_file': str(est), 'resume': 'false'})
    try:
        wait_log(proc, READY)
    finally:
        code, log = stopped(proc)
    assert code == 0, log
    assert not est.exists() and not samples_path(est).exists()
    kept = {'e.json': est.with_name('e~2.json'), 'e.samples.npz': est.with_name('e~2.samples.npz')}
    for name, path in kept.items():
        assert path.read_bytes() == before[name]
        assert f'the previous {name} is kept as {path.name}' in log, log
    assert (tmp_path / 'state' / 'e~1.json').read_text() == 'an older backup'
    # the backup is a pair a node can resume from
    proc = start_node('estimator', tmp_path, 'est2', domain, list(EST_CFG),
                      {'estimate_file': str(kept['e.json']), 'resume': 'true'})
    try:
        wait_log(proc, READY)
    finally:
        code, log = stopped(proc)
    assert code == 0 and 'resumed from' in log, log


def test_a_second_estimator_on_one_state_folder_is_refused(tmp_path, domain):
    est = tmp_path / 'state' / 'e.json'
    first = start_node('estimator', tmp_path, 'first', domain, list(EST_CFG),
                       {'estimate_file': str(est)})
    try:
        wait_log(first, READY)
        lock = est.with_name('e.json.lock')
        assert lock.read_text().strip() == str(first.p.pid)
        second = start_node('estimator', tmp_path, 'second', domain, list(EST_CFG),
                            {'estimate_file': str(est)}, remaps=['__node:=other'])
        try:
            code = second.wait(60)
        finally:
            second.stop()
        log = second.log()
        assert code == 2, log
        assert log.strip().splitlines() == [
            f"error: another estimator (pid {first.p.pid}) uses '{est}' (its lock '{lock}' is "
            'held): stop it, or give this one another estimate_file']
    finally:
        code, log = stopped(first)
    assert code == 0, log
    assert not lock.exists()


def test_a_stale_lock_is_taken_over(tmp_path, domain):
    est = tmp_path / 'state' / 'e.json'
    est.parent.mkdir()
    gone = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                          capture_output=True, text=True, check=True)
    pid = int(gone.stdout)          # a process that has ended: its lock is stale
    est.with_name('e.json.lock').write_text(f'{pid}\n')
    proc = start_node('estimator', tmp_path, 'est', domain, list(EST_CFG),
                      {'estimate_file': str(est)})
    try:
        wait_log(proc, READY)
        holder = est.with_name('e.json.lock').read_text().strip()
    finally:
        code, log = stopped(proc)
    assert code == 0, log
    assert f'took over the lock of a stopped estimator (pid {pid})' in log, log
    assert holder == str(proc.p.pid) and os.getpid() != pid


def test_an_estimate_of_another_model_is_refused_and_leaves_no_lock(tmp_path, flights, domain):
    """Resume from an estimate whose entries differ from the model's: exit 2, one line, no lock."""
    from modelerr_ros.nodes.estimator import lock_path

    est = state(flights, tmp_path / 'state')
    d = json.loads(est.read_text())
    d['model']['dt'] = 0.1          # the node's model samples at 0.2 s
    est.write_text(json.dumps(d))
    code, log = run_to_exit(tmp_path, domain, {'estimate_file': str(est), 'resume': 'true'})
    assert code == 2, log
    no_traceback(log)
    assert 'cannot resume from' in log and 'dt' in log, log
    assert not lock_path(est).exists()          # the next start is not told of a stale lock
