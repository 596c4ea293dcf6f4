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
Fleet campaigns on Dask.

A LocalCluster of 2 worker processes gives the serial estimate (with and without correction,
with an observer, cross-validated), survives a worker killed mid-run, and stops on (or skips)
an unreadable bag.
"""

from dataclasses import replace
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

# the test extra installs dask.distributed: a missing install fails here, it is not skipped
import distributed
from modelerr_ros.core.errors import DataError
from modelerr_ros.core.model import load_model
from modelerr_ros.core.solver import estimate, EstimateOptions
from modelerr_ros.core.validate import cross_validate, left_out_scores, validate_record
from modelerr_ros.examples import f16
from modelerr_ros.fleet import expand_paths, Fleet, SimulatedF16
import numpy as np
import pytest

CONFIG = Path(__file__).resolve().parents[1] / 'config'
MODEL = str(CONFIG / 'f16_longitudinal.yaml')
SIGNALS = str(CONFIG / 'signals.yaml')
N_RECORDS = 20
DURATION = 80.0
OBSERVER_DURATION = 100.0
# the same arithmetic record by record, in the same order: equal to the last bits; the
# tolerance the task asks for leaves room for a BLAS that splits a product differently
RTOL = 1e-9


def _cluster(n=2):
    cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       dashboard_address=':0', silence_logs=40)
    return cluster, distributed.Client(cluster)


@pytest.fixture(scope='module')
def fleet():
    cluster, client = _cluster()
    lines = []
    fl = Fleet(client=client, log=lines.append)
    fl.lines = lines
    yield fl
    client.close()
    cluster.close()


@pytest.fixture(scope='module', params=['open loop', 'observer'])
def flights(request):
    if request.param == 'open loop':
        model, sim = f16.f16_model(), SimulatedF16(duration=DURATION)
    else:
        # the predictor settles in 430 samples (86 s): longer flights give rows
        model = load_model(CONFIG / 'f16_observer.yaml')
        sim = SimulatedF16(OBSERVER_DURATION, noise=True)
    names = [f'flight-{s}' for s in range(N_RECORDS)]
    return model, sim, names, [sim(n) for n in names]


def _same(dist, ser):
    np.testing.assert_allclose(dist.tolerances, ser.tolerances, rtol=RTOL, atol=0)
    np.testing.assert_allclose(dist.corrections, ser.corrections, rtol=RTOL, atol=1e-300)
    np.testing.assert_allclose(dist.lp.objective, ser.lp.objective, rtol=RTOL)
    assert (dist.lp.rows, dist.lp.rows_positive, dist.lp.rows_used, dist.lp.iterations) == \
        (ser.lp.rows, ser.lp.rows_positive, ser.lp.rows_used, ser.lp.iterations)
    assert dist.coverage == ser.coverage
    assert dist.correction.iterations == ser.correction.iterations
    np.testing.assert_allclose(dist.correction.steps, ser.correction.steps, rtol=RTOL)
    assert dist.records == ser.records
    np.testing.assert_allclose(dist.noise, ser.noise, rtol=RTOL)
    if ser.observer is not None:
        np.testing.assert_allclose(dist.gain, ser.gain, rtol=RTOL)


@pytest.mark.slow   # a Dask LocalCluster of 2 worker processes
@pytest.mark.parametrize('correction', [False, True], ids=['plain', 'corrected'])
def test_distributed_equals_serial(fleet, flights, correction):
    model, sim, names, recs = flights
    opts = EstimateOptions(correction=correction)
    ser = estimate(model, recs, opts)
    fr, skipped = fleet.read(model, names, simulate=sim)
    assert skipped == [] and [r.name for r in fr] == names
    dist = fleet.estimate(model, fr, opts)
    _same(dist, ser)
    assert dist.coverage.outside == 0
    if correction:
        assert ser.correction.iterations >= 2, 'the correction iterates (the test means it)'
    assert any('LP round 1' in line for line in fleet.lines)
    assert any(f'records read {N_RECORDS}/{N_RECORDS}' in line for line in fleet.lines)


@pytest.mark.slow   # a Dask LocalCluster of 2 worker processes
def test_cross_validate_and_validate_equal_serial(fleet, flights):
    model, sim, names, recs = flights
    fr, _ = fleet.read(model, names, simulate=sim)
    opts = EstimateOptions()
    margin, per = fleet.cross_validate(model, fr, opts, 3, 4)
    s_margin, s_per = cross_validate(model, recs, opts, 3, 4)
    np.testing.assert_allclose(per, s_per, rtol=RTOL)
    assert margin == max(per)
    # the left-out scores behind them (the false-alarm risk ranks these), per record
    np.testing.assert_allclose(fleet.left_out_scores(model, fr, opts, 3, 4),
                               left_out_scores(model, recs, opts, 3, 4), rtol=RTOL)
    est = estimate(model, recs[:10], opts)
    vals = fleet.validate(est, fr[10:], 3)
    for v, r in zip(vals, recs[10:]):
        s = validate_record(est, r, 3)
        assert (v.name, v.outside, v.alarm_samples) == (s.name, s.outside, s.alarm_samples)
        np.testing.assert_allclose(v.margin_needed, s.margin_needed, rtol=RTOL)


@pytest.mark.slow   # a Dask LocalCluster of 2 worker processes
def test_worker_killed_mid_run_changes_nothing():
    model, sim = f16.f16_model(), SimulatedF16(duration=DURATION)
    names = [f'flight-{s}' for s in range(8)]
    ser = estimate(model, [sim(n) for n in names], EstimateOptions())
    cluster, client = _cluster()
    killed = []

    def kill_after_first_iteration(what, number):
        if what != 'correction' or number != 1:
            return
        # the driver is between the first and second correction iteration: the records and
        # sensitivities are on the workers; kill the one holding the most of them
        held = client.has_what()
        victim = max(held, key=lambda w: len(held[w]))
        assert held[victim], 'the victim holds results that must be recomputed'
        pid = client.run(os.getpid, workers=[victim])[victim]
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 60
        while victim in client.scheduler_info()['workers']:   # the scheduler saw it die
            assert time.monotonic() < deadline, 'the scheduler did not notice the killed worker'
            time.sleep(0.05)
        killed.append(victim)
    try:
        fl = Fleet(client=client, log=lambda _: None, on_event=kill_after_first_iteration)
        fr, _ = fl.read(model, names, simulate=sim)
        dist = fl.estimate(model, fr, EstimateOptions())
    finally:
        client.close()
        cluster.close()
    assert killed, 'a worker was killed during the run'
    _same(dist, ser)


def _bags(tmp_path, n=3):
    from modelerr_ros.cli import main as cli

    paths = []
    for s in range(n):
        bag = tmp_path / f'good{s}'
        assert cli(['simulate', 'f16', '--bag', str(bag), '--duration', '60', '--seed',
                    str(s)]) == 0
        paths.append(str(next(bag.glob('*.mcap'))))
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(b'\x89MCAP0\r\n' + b'not a bag' * 50)
    return paths, str(bad)


@pytest.mark.slow   # a Dask LocalCluster of 2 worker processes
def test_bad_bag_stops_or_is_skipped(fleet, tmp_path):
    good, bad = _bags(tmp_path)
    model = f16.f16_model()
    with pytest.raises(DataError, match=r'record .*bad\.mcap cannot be read: .*--skip-bad'):
        fleet.read(model, [good[0], bad, good[1]], SIGNALS)
    fr, skipped = fleet.read(model, [good[0], bad, *good[1:]], SIGNALS, skip_bad=True)
    assert skipped == [bad] and len(fr) == len(good)
    assert any('skipping' in line and 'bad.mcap' in line for line in fleet.lines)
    with pytest.raises(DataError, match='is a bag: pass --signals'):
        fleet.read(model, good, None)


def test_expand_paths(tmp_path):
    for name in ('b.csv', 'a.csv', 'c.mcap', 'notes.txt'):
        (tmp_path / name).write_text('x')
    (tmp_path / 'bagdir').mkdir()
    (tmp_path / 'bagdir' / 'metadata.yaml').write_text('x')
    got = expand_paths([str(tmp_path)])
    assert got == [str(tmp_path / n) for n in ('a.csv', 'b.csv', 'bagdir', 'c.mcap')]
    assert expand_paths([str(tmp_path / '*.csv')]) == got[:2]
    with pytest.raises(DataError, match='no file matches'):
        expand_paths([str(tmp_path / 'none*.csv')])


@pytest.mark.slow   # a Dask LocalCluster of 2 worker processes
def test_cli_workers_equals_serial_and_skip_bad(tmp_path):
    good, bad = _bags(tmp_path)

    def run(*args):
        return subprocess.run([sys.executable, '-m', 'modelerr_ros.cli', *map(str, args)],
                              capture_output=True, text=True, timeout=300)
    ser = run('estimate', MODEL, *good, '--signals', SIGNALS, '-o', tmp_path / 'ser.json')
    assert ser.returncode == 0, ser.stderr
    r = run('estimate', MODEL, *good, bad, '--signals', SIGNALS, '-o', tmp_path / 'd.json',
            '--workers', '2')
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert err[-1].startswith('modelerr: error: record ') and 'bad.mcap' in err[-1]
    assert 'Traceback' not in r.stderr and not (tmp_path / 'd.json').exists()
    r = run('estimate', MODEL, str(tmp_path / 'good*') + '/*.mcap', bad, '--signals', SIGNALS,
            '-o', tmp_path / 'd.json', '--workers', '2', '--skip-bad')
    assert r.returncode == 0, r.stderr
    assert 'dashboard http' in r.stderr and 'LP round' in r.stderr
    # the cluster does not measure a restart factor: said, as a serial estimate without one
    assert 'no restart factor: --workers/--dask do not measure it yet' in r.stdout
    d = json.loads((tmp_path / 'd.json').read_text())
    s = json.loads((tmp_path / 'ser.json').read_text())
    assert d['records_skipped'] == [bad]
    np.testing.assert_allclose([p['tolerance'] for p in d['parameters']],
                               [p['tolerance'] for p in s['parameters']], rtol=RTOL)
    assert [r['name'] for r in d['records']] == [r['name'] for r in s['records']]
    v = run('validate', MODEL, tmp_path / 'd.json', *good, '--signals', SIGNALS, '--workers',
            '2')
    vs = run('validate', MODEL, tmp_path / 'd.json', *good, '--signals', SIGNALS)
    assert v.returncode == 0 and vs.returncode == 0, v.stderr + vs.stderr
    # the serial command also prints each bag's message counts; the tables are the same
    assert 'estimate margin' in v.stdout
    # the training bags are marked as such from the cluster's records too
    assert f'*: {len(good)} of the healthy records trained this estimate' in v.stdout, v.stdout
    assert v.stdout[v.stdout.index('estimate margin'):] == \
        vs.stdout[vs.stdout.index('estimate margin'):]


@pytest.mark.slow   # a Dask LocalCluster of 2 worker processes
@pytest.mark.parametrize('method', ['full', 'heuristic'])
def test_full_and_heuristic_lp_equal_serial(fleet, flights, method):
    """The one LP over every record's rows, solved on the driver, as the serial one."""
    model, sim, names, recs = flights
    opts = EstimateOptions(lp_method=method)
    ser = estimate(model, recs, opts)
    fr, _ = fleet.read(model, names, simulate=sim)
    dist = fleet.estimate(model, fr, opts)
    assert ser.lp.method == method
    _same(dist, ser)
    assert dist.lp.method == method
    assert any(f'LP ({method}) on the driver' in line for line in fleet.lines)


@pytest.mark.slow   # a Dask LocalCluster of 2 worker processes
def test_start_state_estimate_equals_serial(fleet):
    """
    Initial states fitted on the workers to a 10 s warm-up, refitted after each step.

    Open loop: with the observer the predictor converges from any state (no fit needed).
    """
    model, sim = f16.f16_model(), SimulatedF16(duration=DURATION)
    names = [f'flight-{s}' for s in range(N_RECORDS)]
    recs = [sim(n) for n in names]
    w = 50
    ser = estimate(model, recs, EstimateOptions(), warmups=[w] * len(recs))
    plain = estimate(model, recs, EstimateOptions())
    fr, _ = fleet.read(model, names, simulate=sim)
    dist = fleet.estimate(model, fr, EstimateOptions(), warmups=[w] * len(fr))
    _same(dist, ser)
    # the fitted states and masked warm-ups change the rows: the test compares something
    assert ser.lp.rows_positive != plain.lp.rows_positive
    short = [replace(r, samples=w) for r in fr[:1]] + fr[1:]
    with pytest.raises(DataError, match=f"record 'flight-0' has {w} samples, not more than "
                       f'its warm-up of {w}'):
        fleet.estimate(model, short, EstimateOptions(), warmups=[w] * len(fr))


@pytest.mark.slow   # a Dask LocalCluster of 2 worker processes
def test_tune_observer_equals_serial(fleet):
    """Every scale's leave-one-record-out estimates on the cluster, the serial choice."""
    from modelerr_ros.core.validate import tune_observer

    model = load_model(CONFIG / 'f16_observer.yaml')
    # 200 s: a left-out 100 s record has samples no margin covers at every working scale
    sim = SimulatedF16(200.0, noise=True)
    names = [f'flight-{s}' for s in range(3)]
    recs = [sim(n) for n in names]
    grid = (1e-8, 1e-2, 1.0)
    scale, margin, rows = tune_observer(model, recs, EstimateOptions(), 3, grid)
    fr, _ = fleet.read(model, names, simulate=sim)
    d_scale, d_margin, d_rows = fleet.tune_observer(model, fr, EstimateOptions(), 3, grid)
    assert d_scale == scale
    np.testing.assert_allclose(d_margin, margin, rtol=RTOL)
    assert [r.error for r in d_rows] == [r.error for r in rows]
    assert any(r.error for r in rows) and any(not r.error for r in rows), \
        'the grid has a failing and a working scale (both paths are compared)'
    for d, s in zip(d_rows, rows):
        if not s.error:
            np.testing.assert_allclose(d.width, s.width, rtol=RTOL)
            np.testing.assert_allclose(d.score, s.score, rtol=RTOL)


@pytest.mark.slow   # a Dask LocalCluster of 2 worker processes
def test_cli_workers_with_start_state_and_full_lp_equals_serial(tmp_path):
    """``--start-state estimate`` and ``--lp full`` with ``--workers``: the serial file."""
    good, _ = _bags(tmp_path)
    args = ['estimate', MODEL, *good, '--signals', SIGNALS, '--start-state', 'estimate',
            '--warmup', '10', '--lp', 'full', '--no-correction']
    # (no correction: on these three 60 s bags it makes the model unstable, serially too)
    out = {}
    for tag, extra in (('ser', []), ('dist', ['--workers', '2'])):
        r = subprocess.run([sys.executable, '-m', 'modelerr_ros.cli', *args, '-o',
                            str(tmp_path / f'{tag}.json'), *extra], capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        out[tag] = json.loads((tmp_path / f'{tag}.json').read_text())
    assert 'LP (full) on the driver' in r.stderr
    assert out['dist']['lp']['method'] == out['ser']['lp']['method'] == 'full'
    np.testing.assert_allclose([p['tolerance'] for p in out['dist']['parameters']],
                               [p['tolerance'] for p in out['ser']['parameters']], rtol=RTOL)
    assert out['dist']['coverage'] == out['ser']['coverage']


def test_cli_workers_refuses_start_state_with_margin_choices(tmp_path, capsys):
    """Refused before any cluster starts, with one line (not in one process either)."""
    from modelerr_ros.cli import main as cli

    csv, csv2, held = (tmp_path / f'{n}.csv' for n in 'abc')
    for seed, path in enumerate((csv, csv2, held)):   # three flights: a record is given once
        assert cli(['simulate', 'f16', '-o', str(path), '--duration', '30',
                    '--seed', str(seed)]) == 0
    for extra in (['--cross-validate', '2'], ['--calibrate', str(held)]):
        capsys.readouterr()
        rc = cli(['estimate', MODEL, str(csv), str(csv2), '-o', str(tmp_path / 'e.json'),
                  '--workers', '2', '--start-state', 'estimate', *extra])
        err = capsys.readouterr().err
        assert rc == 2, err
        assert '--start-state estimate cannot be combined with --tune-observer, --calibrate ' \
            'or --cross-validate' in err
        assert 'Dask scheduler' not in err and not (tmp_path / 'e.json').exists()


@pytest.mark.slow   # a Dask LocalCluster of 2 worker processes
def test_disturbance_on_the_cluster_equals_serial(fleet):
    """The disturbance model learned from the workers' residuals, its rows left out, as serial."""
    model = load_model(CONFIG / 'f16_observer.yaml')
    sim = SimulatedF16(300.0, noise=True)          # long enough past the predictor's settling
    names = [f'flight-{s}' for s in range(4)]
    opts = EstimateOptions(disturbance=True)
    ser = estimate(model, [sim(n) for n in names], opts)
    assert ser.lp.rows_positive < estimate(model, [sim(n) for n in names]).lp.rows_positive, \
        'the disturbance model leaves rows out (the test means it)'
    fr, _ = fleet.read(model, names, simulate=sim)
    dist = fleet.estimate(model, fr, opts)
    _same(dist, ser)
    assert dist.disturbance is not None
    np.testing.assert_allclose(dist.disturbance.calm_sd, ser.disturbance.calm_sd, rtol=RTOL)
    assert (dist.disturbance.lag, dist.disturbance.width, dist.disturbance.window) == (
        ser.disturbance.lag, ser.disturbance.width, ser.disturbance.window)
