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
Observer-based (one-step predictor) intervals.

Equality with open loop at L = 0, predictor sensitivities against finite differences, the
noise bound against its worst case, streaming against batch, JSON round trip, masked start and
bad input.
"""

import copy
import json
import subprocess
import sys

from conftest import random_input, SMALL
from modelerr_ros.core.errors import EstimateError, ModelError
from modelerr_ros.core.estimate import Estimate
from modelerr_ros.core.model import model_from_dict
from modelerr_ros.core.observer import noise_terms
from modelerr_ros.core.records import make_record
from modelerr_ros.core.rmi import IntervalMonitor, intervals
from modelerr_ros.core.sensitivity import sensitivities, SensitivityFilter, simulate
from modelerr_ros.core.solver import estimate, EstimateOptions, tolerance_estimate
from modelerr_ros.core.stream import StreamingEstimator
from modelerr_ros.examples import f16
import numpy as np
import pytest

KALMAN = {'kind': 'kalman', 'sensor_noise': {'y1': 0.01, 'y2': 0.02}, 'process_noise': 1e-3}


def _small(observer=None, **extra):
    d = copy.deepcopy(SMALL)
    d['noise'] = {'y1': 0.003, 'y2': 0.006}
    d.update(extra)
    if observer is not None:
        d['observer'] = observer
    return model_from_dict(d)


def _record(model, N=300, seed=3, x0=(0.3, -0.2), noise=0.002):
    """Simulate the model's own response (entries varied by a few %) plus seeded noise."""
    u = random_input(N, model.r, seed=seed)
    rng = np.random.default_rng(seed + 100)
    c = 0.03 * np.abs(model.nominal_values) * rng.choice([-1, 1], model.Q)
    true = model.without_observer().with_correction(c)
    _, y = simulate(true, true.discretize(), u, np.array(x0))
    y = y + rng.normal(scale=noise, size=y.shape)
    return make_record(model, np.arange(N) * model.dt, u, y, name=f'rec{seed}')


# --------------------------------------------------------------------- L = 0 is the paper
@pytest.mark.parametrize('variation', ['slow', 'rapid'], ids=['slow', 'rapid'])
def test_zero_gain_equals_open_loop(variation):
    zero = {'kind': 'gain', 'L': [[0.0, 0.0], [0.0, 0.0]]}
    ol, ob = _small(), _small(zero)
    recs = [_record(ol, seed=s) for s in (3, 4)]
    opts = EstimateOptions(variation=variation, window=40)
    a, b = estimate(ol, recs, opts), estimate(ob, recs, opts)
    # the predictor with L = 0 is the open-loop simulation (rounding only)
    np.testing.assert_allclose(b.tolerances, a.tolerances, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(b.corrections, a.corrections, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(b.noise, a.noise)
    assert b.observer.settle == 0 and a.observer is None
    for rec in recs:
        ia, ib = intervals(a, rec), intervals(b, rec)
        np.testing.assert_allclose(ib.lower, ia.lower, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(ib.upper, ia.upper, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(ib.alarm, ia.alarm)


@pytest.mark.parametrize('kind', ['gain', 'kalman'])
def test_an_edited_stored_gain_is_refused_on_read(kind):
    """The gain monitor uses is the stored one: it must be what the observer settings give."""
    obs = ({'kind': 'gain', 'L': [[0.2, 0.0], [0.0, 0.1]]} if kind == 'gain' else KALMAN)
    model = _small(obs)
    est = estimate(model, [_record(model, seed=s) for s in (3, 4)])
    d = est.to_dict()
    assert Estimate.from_dict(json.loads(json.dumps(d))).observer.L.tolist() == d['observer']['L']
    d['observer']['L'] = [[0.0] * len(row) for row in d['observer']['L']]   # still stable
    with pytest.raises(EstimateError, match=rf'observer\.L is not the gain its observer '
                       rf'settings give \(kind {kind}; largest difference'):
        Estimate.from_dict(d)


# --------------------------------------------------------------------- sensitivities
def _fd_yhat(model, u, y, L, q, x0, h):
    dc = np.zeros(model.Q)
    dc[q] = h
    ys = [sensitivities(m, u, x0, y=y, gain=L).yn
          for m in (model.with_correction(s * dc) for s in (1.0, -1.0))]
    return (ys[0] - ys[1]) / (2 * h)


@pytest.mark.parametrize('missing', [False, True], ids=['all-outputs', 'missing-outputs'])
def test_predictor_sensitivities_equal_finite_differences(missing):
    model = _small(KALMAN)
    rec = _record(model)
    y = np.array(rec.y)
    if missing:
        y[50:60, 1] = np.nan
        y[120, :] = np.nan
    L = model.observer_info().L
    x0 = np.array([0.3, -0.2])
    S = sensitivities(model, rec.u, x0, y=y, gain=L).S
    for q, e in enumerate(model.uncertain):
        fd = _fd_yhat(model, rec.u, y, L, q, x0, 1e-6)
        # rtol 1e-5 as asked; atol 1e-5 of the largest guards zero crossings (the central
        # difference of an exactly linear-in-parameter-to-first-order output: error ~ h^2)
        np.testing.assert_allclose(S[:, :, q], fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max(),
                                   err_msg=f'{e.matrix} entry {e.name}')
        assert np.abs(fd).max() > 0


def test_predictor_sensitivities_f16_equal_finite_differences():
    model = f16_observer()
    rec, _ = f16.simulate(duration=120.0, seed=4, noise=True)
    L = model.observer_info().L
    S = sensitivities(model, rec.u, y=rec.y, gain=L).S
    for q, e in enumerate(model.uncertain):
        h = 1e-6 * abs(e.nominal)
        fd = _fd_yhat(model, rec.u, rec.y, L, q, None, h)
        np.testing.assert_allclose(S[:, :, q], fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max(),
                                   err_msg=e.name)


def test_predictor_rapid_brute_force_definition():
    model = _small(KALMAN).with_variation('rapid')
    rec = _record(model, N=80)
    L = model.observer_info().L
    P = 13
    sens = sensitivities(model, rec.u, y=rec.y, gain=L, window=P)
    disc = model.discretize()
    M = disc.Ad - L @ model.C
    x, u = sens.x, rec.u
    for p in (1, 7, 40, 79):
        for q, e in enumerate(model.uncertain):
            direct = np.zeros(model.m)
            if e.matrix in 'CD':
                w = (x if e.matrix == 'C' else u)[:, e.col]
                direct[e.row] = w[p]
            total = np.abs(direct)
            for j in range(min(P, p)):
                k = p - 1 - j
                if e.matrix in 'AB':   # exact ZOH derivatives: dAd x + dBd u
                    k_dyn = list(model.dynamic_index).index(q)
                    f = disc.G[k_dyn] @ x[k] + disc.H[k_dyn] @ u[k]
                else:
                    f = -L[:, e.row] * (x if e.matrix == 'C' else u)[k, e.col]
                total = total + np.abs(model.C @ np.linalg.matrix_power(M, j) @ f)
            np.testing.assert_allclose(sens.coef[p, :, q], total, rtol=1e-11, atol=1e-15,
                                       err_msg=f'{e.name} p={p}')


@pytest.mark.parametrize('variation', ['slow', 'rapid'], ids=['slow', 'rapid'])
def test_streaming_filter_equals_batch_with_observer(variation):
    model = _small(KALMAN).with_variation(variation)
    rec = _record(model, N=200)
    y = np.array(rec.y)
    y[30:33, 0] = np.nan
    L = model.observer_info().L
    batch = sensitivities(model, rec.u, [0.5, 0.0], 23, y=y, gain=L)
    filt = SensitivityFilter(model, [0.5, 0.0], 23, gain=L)
    rows = [filt.step(rec.u[p], y[p]) for p in range(rec.N)]
    for i, name in enumerate(('x', 'yn', 'S', 'coef')):
        got = np.array([r[i] for r in rows])
        # same recursion, different summation order: rounding only
        np.testing.assert_allclose(got, getattr(batch, name), rtol=1e-10, atol=1e-13,
                                   err_msg=name)


# --------------------------------------------------------------------- noise bound
def test_noise_allowance_bounds_the_worst_noise_sequence():
    """
    Exact model, noise |n| <= nu chosen against one output at one sample.

    The prediction error reaches the allowance (up to the tail beyond the record) and never
    exceeds it.
    """
    model = _small(KALMAN)
    info = model.observer_info()
    disc = model.discretize()
    L, C = info.L, model.C
    M = disc.Ad - L @ C
    nu = model.noise
    N = 400
    u = random_input(N, model.r, seed=11)
    _, y_clean = simulate(model, disc, u, model.x0)
    terms, _ = noise_terms(disc.Ad, C, L)
    for o in range(model.m):
        p = N - 1
        n = np.zeros((N, model.m))
        n[p, o] = nu[o]
        K = np.array(C)
        for j in range(p):
            n[p - 1 - j] = -nu * np.sign((K @ L)[o])
            K = K @ M
        sens = sensitivities(model, u, model.x0, y=y_clean + n, gain=L)
        err = np.abs(y_clean + n - sens.yn)
        assert np.all(err <= info.allowance * (1 + 1e-9))
        # the worst case reaches the bound (the record is long: tail below 1e-6)
        np.testing.assert_allclose(err[p, o], info.allowance[o], rtol=1e-6)
        np.testing.assert_allclose(info.allowance[o], nu[o] + terms[o] @ nu, rtol=1e-14)


# --------------------------------------------------------------------- estimates
def f16_observer(process_noise=None):
    return f16.f16_observer_model() if process_noise is None else \
        f16.f16_observer_model(process_noise=process_noise)


@pytest.fixture(scope='module')
def f16_noisy():
    model = f16_observer()
    recs = [f16.simulate(duration=300.0, seed=s, noise=True)[0] for s in (1, 2)]
    return model, recs, estimate(model, recs)


def test_every_training_sample_inside_with_the_new_allowance(f16_noisy):
    model, recs, est = f16_noisy
    info = est.observer
    assert est.coverage.outside == 0
    np.testing.assert_array_equal(est.noise, info.allowance)
    assert np.all(info.allowance > model.noise)       # the noise passed on through L counts
    for rec in recs:
        iv = intervals(est, rec)
        assert not iv.outside.any()
        assert not iv.alarm.any()
        # and the margin is honest: without the gain's share of the noise, samples leave
        bare = intervals(est.__class__(**{**est.__dict__, 'noise': model.noise}), rec)
        assert bare.outside.any()


def test_gain_computed_from_the_corrected_model(f16_noisy):
    model, recs, est = f16_noisy
    again = est.model.observer_info()
    np.testing.assert_array_equal(est.observer.L, again.L)
    nominal = model.observer_info()
    assert np.abs(est.observer.L - nominal.L).max() > 0, 'the correction changes the gain'


def test_json_round_trip_with_observer(f16_noisy, tmp_path):
    model, recs, est = f16_noisy
    est.save(tmp_path / 'e.json')
    d = json.loads((tmp_path / 'e.json').read_text())
    assert d['observer']['kind'] == 'kalman'
    assert set(d['observer']) >= {'settings', 'L', 'noise_allowance', 'settle_samples'}
    assert set(d['observer']['noise_allowance']) == set(model.outputs)
    back = Estimate.load(tmp_path / 'e.json')
    np.testing.assert_array_equal(back.observer.L, est.observer.L)
    np.testing.assert_array_equal(back.noise, est.noise)
    assert back.settle == est.settle
    a, b = intervals(est, recs[0]), intervals(back, recs[0])
    np.testing.assert_array_equal(a.lower, b.lower)
    np.testing.assert_array_equal(a.upper, b.upper)


def test_streaming_estimator_and_monitor_equal_batch_with_observer(f16_noisy):
    model, recs, est = f16_noisy
    se = StreamingEstimator(model)
    for rec in recs:
        se.new_record(rec.name)
        se.ingest_chunk(rec.time, rec.u, rec.y)
    got = se.estimate()
    np.testing.assert_allclose(got.tolerances, est.tolerances, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(got.corrections, est.corrections, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(got.observer.L, est.observer.L, rtol=1e-7)
    rec = recs[1]
    iv = intervals(est, rec)
    mon = IntervalMonitor(est)
    for p in range(rec.N):
        _, lower, upper, out, alarm = mon.step(rec.u[p], rec.y[p])
        np.testing.assert_allclose(lower, iv.lower[p], rtol=1e-9, atol=1e-13)
        np.testing.assert_allclose(upper, iv.upper[p], rtol=1e-9, atol=1e-13)
        np.testing.assert_array_equal(out, iv.outside[p])
        assert alarm == iv.alarm[p]


def test_start_mid_flight_is_masked_and_converges_with_the_warm_up_fit():
    """
    A record cut out of a flight at 150 s, started from trim, raises no alarm.

    The first ``settle`` samples (far outside) get no outside test; the speed and altitude
    errors are weakly observable and decay with the slow modes, so the state is fitted to a
    warm-up first.
    """
    from dataclasses import replace
    from modelerr_ros.core.initial import warm_start
    model = f16_observer()
    recs = [f16.simulate(duration=300.0, seed=s, noise=True)[0] for s in (1, 2)]
    est = estimate(model, recs)
    full, _ = f16.simulate(duration=400.0, seed=7, noise=True)
    k = int(round(150.0 / model.dt))
    cut = replace(full, time=full.time[k:], u=full.u[k:], y=full.y[k:])
    assert est.settle > 0
    iv = intervals(est, cut)
    half = 0.5 * iv.width
    assert np.any(np.abs(cut.y - iv.nominal)[:est.settle] > half[:est.settle])
    assert not iv.outside[:est.settle].any()
    masked, x0 = warm_start(est.model, cut, 100)
    iv = intervals(est, masked, x0=x0)
    assert not iv.alarm.any()


def test_nominal_tolerances_with_observer_use_the_model_gain():
    model = f16_observer()
    est = tolerance_estimate(model, 0.05 * np.abs(model.nominal_values))
    np.testing.assert_array_equal(est.observer.L, model.observer_info().L)


# --------------------------------------------------------------------- bad input
UNDETECTABLE = {
    'name': 'undetectable', 'dt': 0.1, 'states': ['x1', 'x2'], 'inputs': ['u'],
    'outputs': ['y'], 'A': [[0.0, 0.0], [0.0, -1.0]], 'B': [[1.0], [1.0]], 'C': [[0.0, 1.0]],
    'noise': {'y': 0.01},
    'uncertain': [{'name': 'a22', 'matrix': 'A', 'row': 1, 'col': 1}],
    'observer': {'kind': 'kalman', 'process_noise': 1.0},
}


@pytest.mark.parametrize('observer, match', [
    ({'kind': 'gain', 'L': [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]}, r'observer\.L has shape'),
    ({'kind': 'gain', 'L': [[30.0, 0.0], [0.0, 30.0]]}, r'spectral radius .* >= 1'),
    ({'kind': 'gain'}, r'kind gain needs L'),
    ({'kind': 'gain', 'L': [[float('nan'), 0.0], [0.0, 0.0]]}, r'observer\.L is not finite'),
    ({'kind': 'luenberger'}, r'observer\.kind .* unknown'),
    ({'sensor_noise': {'y1': -0.1, 'y2': 0.1}},
     r'sensor_noise\[y1\] = -0\.1 must be finite and > 0 \(a standard deviation\)'),
    ({'sensor_noise': {'y1': float('inf'), 'y2': 0.1}}, r'finite and > 0'),
    ({'sensor_noise': 0.1}, r'sensor_noise = 0\.1 is one number; give each output its own '
     r'sigma, in its units \(e\.g\. \{y1: 0\.05, y2: 0\.05\}\)'),
    ({'sensor_noise': {'y1': 0.0, 'y2': 0.1}, 'process_noise': 1.0},
     r"sensor noise of \['y1'\] is 0"),
    ({'sensor_noise': {'y1': 0.0, 'y2': 0.1}},
     r"sensor_noise of \['y1'\] must be > 0 to learn the process noise"),
    ({'sensor_noise': {'y3': 0.1}}, r"'y3' is not an output"),
    ({'process_noise': -1.0}, r'process_noise = -1.0 must be finite and >= 0'),
    ({'process_noise': float('nan')}, r'finite and >= 0'),
    ({'process_noise': {'x9': 1.0}}, r"'x9' is not a state"),
    ({'process_scale': {'x1': 'big'}}, r'not a number'),
    ({'gain': 1.0}, r'unknown key'),
    ({'kind': 'kalman', 'L': [[0.0]]}, r'only for kind: gain'),
], ids=['L-shape', 'L-unstable', 'L-missing', 'L-nan', 'kind', 'sensor-negative',
        'sensor-inf', 'sensor-scalar', 'sensor-zero', 'sensor-zero-learned', 'sensor-name',
        'process-negative', 'process-nan', 'process-name', 'scale-text', 'unknown-key',
        'L-with-kalman'])
def test_bad_observer_is_refused(observer, match):
    with pytest.raises(ModelError, match=match):
        _small(observer)


def test_zero_noise_allowance_needs_sensor_noise():
    d = copy.deepcopy(SMALL)
    d['observer'] = {'kind': 'kalman', 'process_noise': 1.0}
    with pytest.raises(ModelError, match=r'noise allowance / 3.*give observer\.sensor_noise'):
        model_from_dict(d)


def test_process_noise_is_learned_when_the_model_file_gives_none():
    d = copy.deepcopy(SMALL)
    d['observer'] = {'kind': 'kalman', 'sensor_noise': {'y1': 0.01, 'y2': 0.02}}
    obs = model_from_dict(d).observer
    assert obs.learn and np.isnan(obs.process_noise)
    # a process_scale alone is a fixed process noise (scale 1), as before
    d['observer'] = {'kind': 'kalman', 'sensor_noise': {'y1': 0.01, 'y2': 0.02},
                     'process_scale': [1.0, 2.0]}
    obs = model_from_dict(d).observer
    assert not obs.learn and obs.process_noise == 1.0
    # learning needs the sensor sigmas: said, with both ways out
    d['observer'] = {'kind': 'kalman'}
    with pytest.raises(ModelError, match=r'without observer\.process_noise the process noise is '
                       r'learned.*sensor_noise.*or give a fixed observer\.process_noise'):
        model_from_dict(d)


def test_undetectable_pair_is_refused():
    with pytest.raises(ModelError, match=r'not detectable'):
        model_from_dict(UNDETECTABLE)


def test_cli_refuses_an_undetectable_model_in_one_line(tmp_path):
    import yaml
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(UNDETECTABLE))
    data = tmp_path / 'd.csv'
    data.write_text('time,u,y\n0,0,0\n0.1,0,0\n')
    r = subprocess.run([sys.executable, '-m', 'modelerr_ros.cli', 'estimate', str(path),
                        str(data), '-o', str(tmp_path / 'e.json')], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and 'not detectable' in lines[0], r.stderr


def test_shipped_observer_config_equals_the_builtin_model():
    from pathlib import Path
    from modelerr_ros.core.model import load_model
    a = load_model(Path(__file__).parents[1] / 'config' / 'f16_observer.yaml')
    b = f16.f16_observer_model()
    for key in ('A', 'B', 'C', 'D'):
        np.testing.assert_array_equal(a.matrix(key), b.matrix(key))
    np.testing.assert_allclose(a.noise, b.noise, rtol=1e-15)
    assert a.observer == b.observer
    np.testing.assert_array_equal(a.observer_info().L, b.observer_info().L)


def test_tune_observer_picks_the_narrowest_scale_without_left_out_alarms():
    from modelerr_ros.core.validate import margin_needed, tune_observer
    model = f16_observer()
    recs = [f16.simulate(duration=200.0, seed=s, noise=True)[0] for s in (1, 2, 3)]
    grid = (1e-6, 1e-4, 1e-2)
    scale, margin, rows = tune_observer(model, recs, grid=grid)
    assert [r.scale for r in rows] == list(grid)
    ok = [r for r in rows if not r.error]
    best = min(ok, key=lambda r: r.score)
    assert scale == best.scale and margin == best.margin
    # second method: the chosen margin is the largest leave-one-out margin_needed
    m = model.with_observer(model.observer.with_process_noise(scale))
    again = max(margin_needed(estimate(m, [r for j, r in enumerate(recs) if j != i]), recs[i])
                for i in range(len(recs)))
    assert margin == pytest.approx(again, rel=1e-12)


def test_tune_observer_needs_a_kalman_observer():
    from modelerr_ros.core.validate import tune_observer
    with pytest.raises(ModelError, match='needs an observer of kind kalman'):
        tune_observer(_small(), [_record(_small())] * 2)


def test_cli_tune_observer_prints_the_grid_and_stores_the_choice(tmp_path, f16_csv):
    from pathlib import Path
    model = Path(__file__).parents[1] / 'config' / 'f16_observer.yaml'
    cli = [sys.executable, '-m', 'modelerr_ros.cli']
    flights = [f16_csv(s, 300, noise=True) for s in (1, 2)]   # modelerr simulate, shared
    r = subprocess.run([*cli, 'estimate', str(model), *map(str, flights),
                        '-o', str(tmp_path / 'e.json'),
                        '--tune-observer'], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln[:5] in ('1e-08', '1e-04', '1e+00')]
    assert len(lines) == 3
    chosen = [ln.split()[0] for ln in r.stdout.splitlines() if ln.rstrip().endswith('chosen')]
    assert len(chosen) == 1
    est = Estimate.load(tmp_path / 'e.json')
    assert est.model.observer.process_noise == float(chosen[0])
    assert est.margin >= 1.0 and est.observer is not None


def test_restarted_estimator_rebuilds_the_same_predictor_rows(tmp_path, f16_noisy):
    from modelerr_ros.core.stream import load_samples, save_samples
    model, recs, est = f16_noisy
    live = StreamingEstimator(model)
    for rec in recs:
        live.new_record(rec.name)
        live.ingest_chunk(rec.time, rec.u, rec.y)
    save_samples(tmp_path / 's.npz', live.snapshot(), model)
    again = StreamingEstimator(model)
    again.restore(load_samples(tmp_path / 's.npz', model))
    for a, b in zip(live.snapshot(), again.snapshot()):
        for name in ('yn', 'S', 'coef'):
            # batch (restore) against recursion (ingest): rounding only
            np.testing.assert_allclose(getattr(b.sens, name), getattr(a.sens, name),
                                       rtol=1e-9, atol=1e-13, err_msg=name)
    e1, e2 = live.estimate(), again.estimate()
    # the rows agree to rounding, so the correction and the gain computed from it do too
    np.testing.assert_allclose(e2.tolerances, e1.tolerances, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(e2.observer.L, e1.observer.L, rtol=1e-7, atol=1e-12)


def test_cli_monitor_and_validate_use_the_stored_predictor(tmp_path, f16_csv):
    from pathlib import Path
    model = Path(__file__).parents[1] / 'config' / 'f16_observer.yaml'
    cli = [sys.executable, '-m', 'modelerr_ros.cli']

    def run(*args):
        r = subprocess.run([*cli, *map(str, args)], capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0, r.stderr
        return r.stdout
    # the flights come from modelerr simulate (in-process, shared); the commands under test run
    # as processes
    train = f16_csv(3, 200, noise=True)
    damaged = f16_csv(3, 200, noise=True, damage='M_de=0.6@150')
    run('estimate', model, train, '-o', tmp_path / 'e.json')
    out = run('monitor', model, tmp_path / 'e.json', train, '-o', tmp_path / 'i.csv')
    assert 'first alarm: none' in out
    est = Estimate.load(tmp_path / 'e.json')
    from modelerr_ros.core.records import read_csv
    rec = read_csv(train, est.model)
    iv = intervals(est, rec)
    data = np.genfromtxt(tmp_path / 'i.csv', delimiter=',', names=True)
    # the predictor's settling samples give no rows; the CSV holds 17 significant digits
    assert est.settle > 0 and data['time'][0] == rec.time[est.settle]
    np.testing.assert_allclose(data['theta_upper'], iv.upper[est.settle:, 0], rtol=1e-12,
                               atol=1e-15)
    out = run('validate', model, tmp_path / 'e.json', train, '--faulty', f'{damaged}@150')
    assert 'yes' in out.split('faulty records')[1]


def test_warm_up_with_observer_streaming_equals_batch_and_restore(tmp_path):
    """
    Mid-flight records with a warm-up fit: the warm-up outputs serve the fit only.

    No innovation from them, in the streaming estimator, its restore and the batch solver
    alike.
    """
    from dataclasses import replace
    from modelerr_ros.core.initial import estimate_x0
    from modelerr_ros.core.stream import load_samples, save_samples
    model = f16_observer()
    W = 100
    cuts = []
    for s in (1, 2):
        full, _ = f16.simulate(duration=400.0, seed=s, noise=True)
        k = int(round(100.0 / model.dt))
        cuts.append(replace(full, time=full.time[k:], u=full.u[k:], y=full.y[k:]))
    se = StreamingEstimator(model, warmup=W)
    for rec in cuts:
        se.new_record(rec.name)
        se.ingest_chunk(rec.time, rec.u, rec.y)
    got = se.estimate()
    ref = estimate(model, cuts, x0s=[estimate_x0(model, r.u[:W], r.y[:W]) for r in cuts],
                   warmups=[W, W])
    np.testing.assert_allclose(got.tolerances, ref.tolerances, rtol=1e-7, atol=1e-12)
    assert ref.coverage.outside == 0
    save_samples(tmp_path / 's.npz', se.snapshot(), model)
    again = StreamingEstimator(model, warmup=W)
    again.restore(load_samples(tmp_path / 's.npz', model))
    for a, b in zip(se.snapshot(), again.snapshot()):
        np.testing.assert_allclose(b.sens.yn, a.sens.yn, rtol=1e-9, atol=1e-13)
