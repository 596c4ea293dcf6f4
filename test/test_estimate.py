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
The estimation pipeline.

Correction recovers offsets, F-16 coverage and width order, streaming equals batch, JSON
round trip, outliers, noise.
"""

from conftest import random_input
from modelerr_ros.core.errors import InfeasibleError, ModelError
from modelerr_ros.core.estimate import Estimate
from modelerr_ros.core.records import make_record
from modelerr_ros.core.rmi import alarm_rule, IntervalMonitor, intervals
from modelerr_ros.core.sensitivity import simulate
from modelerr_ros.core.solver import corrected_model, estimate, EstimateOptions, tolerance_estimate
from modelerr_ros.core.stream import StreamingEstimator
from modelerr_ros.demo import width_comparison
from modelerr_ros.examples import f16
import numpy as np
import pytest


def _linear_truth(model, offsets, N=600, seed=11):
    """Simulate the model itself with constant offsets of the uncertain entries."""
    u = random_input(N, model.r, seed)
    truth = model.with_correction(offsets)
    _, y = simulate(truth, truth.discretize(), u)
    return make_record(model, np.arange(N) * model.dt, u, y, name='truth')


def test_correction_recovers_constant_offsets(small_model):
    offsets = 0.03 * np.abs(small_model.nominal_values + (small_model.nominal_values == 0))
    offsets *= np.array([1, -1, 1, -1, 1, 1])
    rec = _linear_truth(small_model, offsets)
    one = estimate(small_model, [rec], EstimateOptions(iterations=1))
    err1 = np.max(np.abs(one.corrections - offsets) * small_model.weights)
    # first order: the error of one Gauss-Newton step is second order in the 3 % offsets
    assert err1 < 0.03 ** 2 * 5
    full = estimate(small_model, [rec], EstimateOptions(iterations=20))
    assert full.correction.converged
    # iterated: converges to the offsets (limited by the tiny regularisation g = 0.01)
    np.testing.assert_allclose(full.corrections, offsets, rtol=1e-4, atol=1e-8)
    steps = np.array(full.correction.steps)
    assert np.all(steps[1:] < steps[:-1]), 'the steps shrink'
    # and the tolerances drop to ~0: less than 1e-4 of nominal for every entry
    assert np.all(full.tolerances * small_model.weights < 1e-4)
    assert full.coverage.outside == 0


def test_f16_training_coverage_and_width_order(f16_flight):
    model, rec, _ = f16_flight
    plain = estimate(model, [rec], EstimateOptions(correction=False))
    corr = estimate(model, [rec])
    for est in (plain, corr):
        assert est.coverage.outside == 0 and est.coverage.rows_outside == 0
        iv = intervals(est, rec)
        # exact coverage: no slack beyond 1e-9 relative of the half-width
        half = (iv.upper - iv.lower) / 2
        assert np.all(np.abs(iv.y - iv.nominal) <= half * (1 + 1e-9))
        assert not iv.alarm.any()
    _, widths = width_comparison(model, rec, plain, corr)
    assert np.all(widths['corrected'] < widths['estimated'])
    assert np.all(widths['estimated'] < widths['nominal'])


def test_reduced_lp_equals_full_lp_on_f16(f16_flight):
    model, rec, _ = f16_flight
    gen = estimate(model, [rec], EstimateOptions(lp_method='generation'))
    full = estimate(model, [rec], EstimateOptions(lp_method='full'))
    np.testing.assert_allclose(gen.lp.objective, full.lp.objective, rtol=1e-7)
    assert gen.coverage == full.coverage
    heur = estimate(model, [rec], EstimateOptions(lp_method='heuristic'))
    # the heuristic is a relaxation: its objective is not above the optimum
    assert heur.lp.objective <= full.lp.objective * (1 + 1e-9)
    assert heur.coverage.rows_outside >= 0  # reported, whatever it is


@pytest.mark.parametrize('correction,variation', [(False, 'slow'), (True, 'slow'),
                                                  (True, 'rapid')],
                         ids=['plain-slow', 'corrected-slow', 'corrected-rapid'])
def test_streaming_equals_batch(f16_flight, correction, variation):
    model, rec, _ = f16_flight
    n = 1500
    part = make_record(model, rec.time[:n], rec.u[:n], rec.y[:n], name='part')
    opts = EstimateOptions(correction=correction, variation=variation,
                           window=150 if variation == 'rapid' else None)
    batch = estimate(model, [part], opts)
    stream = StreamingEstimator(model, opts)
    stream.new_record('part')
    half = n // 2
    for p in range(half):
        stream.ingest(part.time[p], part.u[p], part.y[p])
    stream.ingest_chunk(part.time[half:], part.u[half:], part.y[half:])
    got = stream.estimate()
    # the rtol, on tolerances relative to nominal; atol for entries at 0
    W = model.weights
    np.testing.assert_allclose(got.tolerances * W, batch.tolerances * W, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(got.corrections * W, batch.corrections * W, rtol=1e-6, atol=1e-9)
    assert got.coverage == batch.coverage


def test_solving_does_not_change_ingest_state(small_model, small_record):
    stream = StreamingEstimator(small_model)
    rec = small_record
    for p in range(200):
        stream.ingest(rec.time[p], rec.u[p], rec.y[p])
    snap = stream.snapshot()
    before = [s.sens.coef.copy() for s in snap]
    first = stream.estimate(snap)
    for p in range(200, rec.N):
        stream.ingest(rec.time[p], rec.u[p], rec.y[p])
    again = stream.estimate(snap)
    np.testing.assert_array_equal(first.tolerances, again.tolerances)
    for b, s in zip(before, snap):
        np.testing.assert_array_equal(b, s.sens.coef)
    assert stream.samples == rec.N


def test_streaming_rejects_gap_without_losing_data(small_model, small_record):
    from modelerr_ros.core.errors import DataError
    stream = StreamingEstimator(small_model)
    rec = small_record
    for p in range(10):
        stream.ingest(rec.time[p], rec.u[p], rec.y[p])
    with pytest.raises(DataError, match='expected time'):
        stream.ingest(rec.time[12], rec.u[12], rec.y[12])
    with pytest.raises(DataError, match='not finite|non-finite'):
        stream.ingest(rec.time[10], [np.nan, 0.0], rec.y[10])
    assert stream.samples == 10
    stream.new_record('second')
    for p in range(12, 30):
        stream.ingest(rec.time[p], rec.u[p], rec.y[p])
    snap = stream.snapshot()
    assert [s.record.N for s in snap] == [10, 18]


def test_json_round_trip_gives_identical_intervals(f16_flight, tmp_path):
    model, rec, _ = f16_flight
    est = estimate(model, [rec])
    est.save(tmp_path / 'e.json')
    back = Estimate.load(tmp_path / 'e.json')
    np.testing.assert_array_equal(back.tolerances, est.tolerances)
    np.testing.assert_array_equal(back.model.A, est.model.A)
    a, b = intervals(est, rec), intervals(back, rec)
    np.testing.assert_array_equal(a.lower, b.lower)
    np.testing.assert_array_equal(a.upper, b.upper)


def test_outlier_rejection_reports_the_spike(small_model):
    offsets = 0.02 * np.abs(small_model.nominal_values + (small_model.nominal_values == 0))
    rec = _linear_truth(small_model, offsets)
    y = np.array(rec.y)
    y[300, 0] += 0.5
    spiky = make_record(small_model, rec.time, rec.u, y, name='spiky')
    kept = estimate(small_model, [spiky], EstimateOptions(correction=False))
    dropped = estimate(small_model, [spiky], EstimateOptions(correction=False,
                                                             reject_outliers=True))
    assert any(o.sample == 300 and o.output == 'y1' for o in dropped.outliers)
    assert dropped.lp.objective < 0.5 * kept.lp.objective
    assert dropped.coverage.outside >= 1  # the rejected spike is reported outside


def test_noise_allowance_shrinks_tolerances(small_model, small_dict):
    from modelerr_ros.core.model import model_from_dict
    offsets = 0.02 * np.abs(small_model.nominal_values + (small_model.nominal_values == 0))
    rec = _linear_truth(small_model, offsets)
    rng = np.random.default_rng(4)
    noisy = make_record(small_model, rec.time, rec.u,
                        rec.y + rng.normal(scale=1e-3, size=rec.y.shape), name='noisy')
    small_dict['noise'] = {'y1': 3e-3, 'y2': 3e-3}
    with_nu = model_from_dict(small_dict)
    a = estimate(small_model, [noisy], EstimateOptions(correction=False))
    b = estimate(with_nu, [noisy], EstimateOptions(correction=False))
    assert b.lp.objective < a.lp.objective
    iv = intervals(b, noisy)
    assert not iv.outside.any()
    # the allowance is added to every half-width
    assert np.all((iv.upper - iv.lower) / 2 >= 3e-3)


def test_unexplainable_residual_is_named(small_dict):
    from modelerr_ros.core.model import model_from_dict
    small_dict['uncertain'] = [small_dict['uncertain'][3]]  # only c21: acts on y2 only
    model = model_from_dict(small_dict)
    N = 50
    u = random_input(N, 2, 3)
    _, y = simulate(model, model.discretize(), u)
    y[20, 0] += 1.0  # y1 residual that no entry affects
    rec = make_record(model, np.arange(N) * model.dt, u, y, name='r')
    with pytest.raises(InfeasibleError, match=r"record 'r' sample 20 .*output 'y1'"):
        estimate(model, [rec], EstimateOptions(correction=False))


def test_alarm_rule_persistence():
    out = np.array([0, 1, 1, 0, 1, 1, 1, 1, 0], dtype=bool)
    np.testing.assert_array_equal(alarm_rule(out, 3), [0, 0, 0, 0, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(alarm_rule(out, 1), out)
    two = np.array([[1, 0], [0, 1], [1, 0], [1, 1], [1, 0]], dtype=bool)
    np.testing.assert_array_equal(alarm_rule(two, 2), [0, 0, 0, 1, 1])


def test_streaming_monitor_equals_batch_intervals(f16_flight):
    model, rec, _ = f16_flight
    est = tolerance_estimate(model, 0.01 * np.abs(model.nominal_values))
    iv = intervals(est, rec, k=3)
    mon = IntervalMonitor(est, k=3)
    for p in range(300):
        nominal, lower, upper, out, alarm = mon.step(rec.u[p], rec.y[p])
        np.testing.assert_allclose(lower, iv.lower[p], rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(upper, iv.upper[p], rtol=1e-9, atol=1e-14)
        assert alarm == iv.alarm[p]
    assert iv.alarm.any(), '1 % tolerances are too tight for this flight: alarms expected'


def test_missing_outputs_give_no_rows(f16_flight):
    """Check that NaN outputs in the second half give the first half's estimate (rows, LS)."""
    from dataclasses import replace
    from modelerr_ros.core.solver import estimate
    model, rec, _ = f16_flight
    h = rec.N // 2
    y = np.array(rec.y)
    y[h:] = np.nan
    masked = estimate(model, [replace(rec, y=y)])
    first = estimate(model, [replace(rec, time=rec.time[:h], u=rec.u[:h], y=rec.y[:h])])
    # identical rows and least-squares terms; only solver rounding differs
    np.testing.assert_allclose(masked.tolerances, first.tolerances, rtol=1e-9, atol=1e-14)
    assert masked.coverage.outside == 0


def test_samples_file_round_trip_and_restore_equals_ingest(tmp_path, f16_flight):
    from modelerr_ros.core.errors import EstimateError
    from modelerr_ros.core.stream import (
        StreamingEstimator, load_samples, samples_path, save_samples,
    )
    model, rec, _ = f16_flight
    live = StreamingEstimator(model)
    live.ingest_chunk(rec.time[:300], rec.u[:300], rec.y[:300])
    live.new_record('second')
    live.ingest_chunk(rec.time[:200], rec.u[:200], rec.y[:200])
    path = samples_path(tmp_path / 'est.json')
    assert path.name == 'est.samples.npz'
    save_samples(path, live.snapshot(), model)
    back = StreamingEstimator(model)
    assert back.restore(load_samples(path, model)) == 500
    # batch restore vs per-sample ingest: the same rows up to summation order
    np.testing.assert_allclose(back.estimate().tolerances, live.estimate().tolerances,
                               rtol=1e-9, atol=1e-14)
    path.write_bytes(b'not a zip')
    with pytest.raises(EstimateError, match='unreadable'):
        load_samples(path, model)


def test_initial_state_fit_recovers_the_state_closed_form(f16_flight):
    """Fit x0 to outputs generated by the model itself: the fitted x0 is the true one."""
    from modelerr_ros.core.initial import estimate_x0
    from modelerr_ros.core.sensitivity import simulate as lti_sim
    model, rec, _ = f16_flight
    disc = model.discretize()
    x_true = np.array([3.0, 0.02, -0.01, 0.005, 0.0])   # h unobservable: stays at the prior
    _, y = lti_sim(model, disc, rec.u[:100], x_true)
    y[10, 1] = np.nan                                     # a missing output is skipped
    x0 = estimate_x0(model, rec.u[:100], y)
    # exact data: only the least-squares rounding remains
    np.testing.assert_allclose(x0, x_true, rtol=1e-6, atol=1e-9)


def test_mid_flight_record_needs_a_warm_start(f16_flight):
    """
    Start a cut from the middle of a flight from trim: the LP is infeasible.

    With a warm-up the streaming estimator and the batch estimate (masked warm-up, fitted x0)
    agree.
    """
    from dataclasses import replace
    from modelerr_ros.core.initial import warm_start
    model, rec, _ = f16_flight
    cut = replace(rec, time=rec.time[600:1400] - rec.time[600], u=rec.u[600:1400],
                  y=rec.y[600:1400])
    from modelerr_ros.core.errors import ModelError
    with pytest.raises((InfeasibleError, ModelError)):   # the correction chases the state error
        estimate(model, [cut])
    W = 100
    batch = estimate(model, [cut], warmups=[W])
    live = StreamingEstimator(model, warmup=W)
    live.ingest_chunk(cut.time, cut.u, cut.y)
    assert live.samples == cut.N
    streamed = live.estimate()
    np.testing.assert_allclose(streamed.tolerances, batch.tolerances, rtol=1e-7, atol=1e-13)
    assert streamed.coverage.outside == 0
    # monitoring the training cut with a warm start under the corrected model: every sample
    # inside (the solver refits x0 with the final model, as the monitor does)
    masked, x0 = warm_start(batch.model, cut, W)
    iv = intervals(batch, masked, x0=x0)
    assert int(iv.outside.sum()) == 0


def test_a_record_after_a_gap_can_start_mid_flight_alone(f16_flight):
    """
    Check ``new_record(warmup=W)`` on an estimator without a warm-up.

    The first record from x0, the second (cut mid-flight, as after a link drop) fitted to its
    warm-up; equal to the batch estimate with the same per-record warm-ups, and feasible.
    """
    from dataclasses import replace
    model, rec, _ = f16_flight
    first = replace(rec, time=rec.time[:600], u=rec.u[:600], y=rec.y[:600])
    cut = replace(rec, time=rec.time[620:1400], u=rec.u[620:1400], y=rec.y[620:1400])
    W = 100
    live = StreamingEstimator(model)
    live.new_record('first')
    live.ingest_chunk(first.time, first.u, first.y)
    live.new_record('after_gap', warmup=W)
    live.ingest_chunk(cut.time, cut.u, cut.y)
    snap = live.snapshot()
    assert [s.warmup for s in snap] == [0, W]
    streamed = live.estimate()
    batch = estimate(model, [first, cut], warmups=[0, W])
    np.testing.assert_allclose(streamed.tolerances, batch.tolerances, rtol=1e-7, atol=1e-13)
    assert streamed.lp.status == 'optimal' and streamed.coverage.outside == 0


@pytest.mark.parametrize('bad', [-1, 2.5, '3'], ids=['negative', 'fraction', 'string'])
def test_new_record_warmup_must_be_a_whole_number(bad):
    from modelerr_ros.core.errors import DataError
    from modelerr_ros.examples.f16 import f16_model
    with pytest.raises(DataError, match='warm-up of .* samples: need a whole number >= 0'):
        StreamingEstimator(f16_model()).new_record('r', warmup=bad)


# corrections the model cannot take: (id, entry index, value, message)
BAD_CORRECTIONS = [
    # M_alpha (q row, alpha column) turned positive enough: the short-period mode diverges
    ('unstable', 'M_alpha', 40.0, r'makes the model unstable \(.*real part .* > 0'),
    ('not finite', 'X_V', np.inf, r'makes the model unstable \(A\[0, 0\] = inf, not finite\)'),
    ('nan', 'M_de', np.nan, r'makes the model unstable \(B\[3, 0\] = nan, not finite\)'),
    # finite but past what a model file may hold: its discretisation would be NaN
    ('huge', 'M_de', 1e300, r'\(B\[3, 0\] = 1e\+300, larger than 1e\+12 in magnitude\)'),
    ('huge and stable', 'X_V', -1e300, r'\(A\[0, 0\] = -1e\+300, larger than 1e\+12'),
]


@pytest.mark.parametrize('what, entry, value, match', BAD_CORRECTIONS,
                         ids=[b[0] for b in BAD_CORRECTIONS])
def test_a_correction_the_model_cannot_take_is_refused(what, entry, value, match):
    model = f16.f16_model()
    c = np.zeros(model.Q)
    c[model.entry_names.index(entry)] = value
    with pytest.raises(ModelError, match=match):
        corrected_model(model, c)
    small = np.zeros(model.Q)
    small[model.entry_names.index('M_q')] = -0.01       # more pitch damping: still stable
    ok = corrected_model(model, small)
    np.testing.assert_array_equal(ok.nominal_values, model.nominal_values + small)


def _slow_mode_flight(a_true: float, N: int, dt: float, seed: int):
    """Exact samples of ``x' = a x + u, y = x`` (zero-order hold), sensor noise 1e-3."""
    rng = np.random.default_rng(seed)
    u = random_input(N, 1, seed)[:, 0]
    ad, bd = np.exp(a_true * dt), (np.exp(a_true * dt) - 1.0) / a_true
    x = np.zeros(N)
    for p in range(N - 1):
        x[p + 1] = ad * x[p] + bd * u[p]
    return u[:, None], (x + rng.normal(scale=1e-3, size=N))[:, None]


def test_an_observer_model_may_be_corrected_to_a_slowly_unstable_mode():
    """
    The predictor must be stable, not the corrected model, when the model runs with an observer.

    An unpiloted aircraft's phugoid can be slightly unstable while its linearisation is stable:
    the correction that finds it is kept with the observer (the measurements hold the
    predictor), refused open loop (the paper's method simulates the model itself).
    """
    from modelerr_ros.core.model import model_from_dict

    dt, N, a_true = 0.1, 1500, 0.02
    u, y = _slow_mode_flight(a_true, N, dt, seed=5)
    d = {'name': 'slow', 'dt': dt, 'states': ['x'], 'inputs': ['u'], 'outputs': ['y'],
         'A': [[-0.02]], 'B': [[1.0]], 'C': [[1.0]], 'noise': {'y': 3e-3},
         'uncertain': [{'name': 'a', 'matrix': 'A', 'row': 'x', 'col': 'x'}],
         'correction': {'enabled': True, 'iterations': 20},
         'observer': {'kind': 'kalman', 'sensor_noise': {'y': 1e-3}, 'process_noise': 1e-6}}
    observed = model_from_dict(d)
    rec = make_record(observed, np.arange(N) * dt, u, y, name='slow')
    est = estimate(observed, [rec])
    corrected = observed.nominal_values[0] + est.corrections[0]
    # the least-squares correction finds the unstable mode (atol: 1e-3 sensor noise, 150 s)
    assert corrected == pytest.approx(a_true, abs=5e-3)
    assert est.coverage.outside == 0
    d.pop('observer')
    with pytest.raises(ModelError, match=r'makes the model unstable \(.*real part .* > 0'):
        estimate(model_from_dict(d), [make_record(model_from_dict(d), rec.time, u, y)])


@pytest.mark.parametrize('name, npz, log', [
    ('est.json', 'est.samples.npz', 'est.samples.bin'),
    ('est.txt', 'est.txt.samples.npz', 'est.txt.samples.bin'),
    ('est', 'est.samples.npz', 'est.samples.bin'),
    ('a.b.json', 'a.b.samples.npz', 'a.b.samples.bin'),
], ids=['json', 'other-suffix', 'no-suffix', 'dots'])
def test_samples_files_are_named_so_that_estimates_never_share_one(name, npz, log):
    from modelerr_ros.core.samplelog import log_path
    from modelerr_ros.core.stream import samples_path

    assert samples_path(name).name == npz and log_path(name).name == log


def test_an_estimate_with_another_suffix_keeps_the_json_estimates_samples(tmp_path, f16_flight):
    """``-o A.txt`` after ``-o A.json``: A.json's samples file is not overwritten."""
    from dataclasses import replace
    from pathlib import Path

    from modelerr_ros import cli
    from modelerr_ros.core.records import write_record_csv
    from modelerr_ros.core.stream import load_samples

    model, rec, _ = f16_flight
    for i, n in enumerate((600, 300)):
        write_record_csv(tmp_path / f'r{i}.csv', model, replace(
            rec, time=rec.time[:n], u=rec.u[:n], y=rec.y[:n]))
    cfg = str(Path(cli.__file__).parent.parent / 'config' / 'f16_longitudinal.yaml')
    assert cli.main(['estimate', cfg, str(tmp_path / 'r0.csv'), '-o',
                     str(tmp_path / 'A.json')]) == 0
    assert cli.main(['estimate', cfg, str(tmp_path / 'r1.csv'), '-o',
                     str(tmp_path / 'A.txt')]) == 0
    first = load_samples(tmp_path / 'A.samples.npz', model)
    assert sum(r[0].N for r in first) == 600
