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
The streaming estimator's solve: segment simulation, warm starts, memory per sample.

Against the core's batch sensitivities and the batch estimate on the same samples.
"""

from modelerr_ros.core import sensitivity
from modelerr_ros.core.records import make_record
from modelerr_ros.core.sensitivity import sensitivities
from modelerr_ros.core.solver import estimate, EstimateOptions
from modelerr_ros.core.stream import (
    fast_path, lti_scan, PREDICTOR_KEY, SegmentState, simulate_predictor_segments,
    simulate_segments, StreamingEstimator, to_samples,
)
import numpy as np
import pytest


def segments(model, u, x0, segment, split=None):
    """Run simulate_segments, optionally stopped at ``split`` and resumed from its state."""
    disc = model.discretize()
    N = u.shape[0]
    yn, S = np.empty((N, model.m)), np.empty((N, model.m, model.Q))
    parts = [(0, N)] if split is None else [(0, split), (split, N)]
    state = None
    for lo, hi in parts:
        out = SegmentState(0, np.empty(0), np.empty(0))
        for a, b, y_, S_ in simulate_segments(model, disc, u[:hi], x0, state, segment, out):
            yn[a:b], S[a:b] = to_samples(y_, b - a), to_samples(S_, b - a)
        state = out
    return yn, S


@pytest.mark.parametrize('which,segment,split', [
    ('f16', 32768, None), ('f16', 999, None), ('f16', 640, 1777), ('small', 97, 150),
], ids=['f16-one-segment', 'f16-segments', 'f16-resumed', 'small-C-and-D-entries'])
@pytest.mark.parametrize('path', ['compiled', 'numpy'])
def test_segment_simulation_equals_the_batch_sensitivities(
        f16_flight, small_model, small_record, which, segment, split, path, monkeypatch):
    if path == 'numpy':     # an install without a compiler: block scans in NumPy
        monkeypatch.setattr(sensitivity, '_kernels', None)
    if which == 'f16':
        model, rec, _ = f16_flight
        x0 = model.x0 + np.array([1.0, 0.01, -0.01, 0.002, 5.0])
    else:
        model, rec = small_model, small_record
        x0 = np.array([0.3, -0.2])
    ref = sensitivities(model, rec.u, x0)
    yn, S = segments(model, rec.u, x0, segment, split)
    # the same recursion (no change of coordinates), products grouped by blocks: rounding
    scale = np.abs(ref.S).max(axis=0)
    np.testing.assert_allclose(yn, ref.yn, rtol=1e-9, atol=1e-12 * np.abs(ref.yn).max())
    np.testing.assert_allclose(S, ref.S, rtol=1e-9, atol=1e-12 * scale.max())


def test_lti_scan_equals_the_plain_recursion():
    rng = np.random.default_rng(7)
    d, c, G, L = 4, 3, 101, 9
    A = rng.normal(size=(d, d))
    A *= 0.98 / max(abs(np.linalg.eigvals(A)))
    B = -(-G // L)
    f = rng.normal(size=(G, c, d))
    Fs = np.zeros((B * L, c, d))
    Fs[:G] = f
    F = np.ascontiguousarray(Fs.reshape(B, L, c, d).swapaxes(0, 1))   # block layout
    z0 = rng.normal(size=(c, d))
    Z, z_next = lti_scan(A, F, z0, G)
    ref = np.empty((G + 1, c, d))
    ref[0] = z0
    for p in range(G):
        ref[p + 1] = ref[p] @ A.T + f[p]
    # a stable A: the same sums, grouped by blocks (rounding only)
    np.testing.assert_allclose(to_samples(Z, G), ref[:G], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(z_next, ref[G], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize('given_cpt', [True, False], ids=['cpt-given', 'cpt-derived'])
def test_lti_scan_outputs_equal_the_plain_recursion(given_cpt):
    """With ``C`` (and with or without its ``CPT``) the scan returns ``C z`` per sample."""
    rng = np.random.default_rng(11)
    d, c, o, G, L = 4, 2, 3, 57, 8
    A = rng.normal(size=(d, d))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    C = rng.normal(size=(o, d))
    B = -(-G // L)
    f = rng.normal(size=(G, c, d))
    Fs = np.zeros((B * L, c, d))
    Fs[:G] = f
    F = np.ascontiguousarray(Fs.reshape(B, L, c, d).swapaxes(0, 1))   # block layout
    z0 = rng.normal(size=(c, d))
    PT = np.stack([np.linalg.matrix_power(A, i).T for i in range(L)])
    CPT = np.stack([(C @ np.linalg.matrix_power(A, i)).T for i in range(L)]) if given_cpt else None
    Y, z_next = lti_scan(A, F, z0, G, PT=PT, C=C, CPT=CPT)
    ref = np.empty((G + 1, c, d))
    ref[0] = z0
    for p in range(G):
        ref[p + 1] = ref[p] @ A.T + f[p]
    # a stable A: the same sums, grouped by blocks (rounding only)
    np.testing.assert_allclose(to_samples(Y, G), ref[:G] @ C.T, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(z_next, ref[G], rtol=1e-10, atol=1e-12)


def chunks(se, rec, edges):
    for lo, hi in zip(edges[:-1], edges[1:]):
        se.ingest_chunk(rec.time[lo:hi], rec.u[lo:hi], rec.y[lo:hi])
        yield se.estimate()


@pytest.mark.parametrize('correction', [True, False], ids=['corrected', 'plain'])
def test_repeated_solves_equal_the_batch_estimate_on_all_samples(f16_flight, correction):
    """
    Solve after every chunk, as the node does: warm starts, cached terms, the LP's rows.

    The last solve equals the batch estimate on every sample.
    """
    model, rec, _ = f16_flight
    opts = EstimateOptions(correction=correction)
    se = StreamingEstimator(model, opts)
    se.new_record('flight')
    # the last chunk a small part of the whole, as 120 s of a long mission
    ests = list(chunks(se, rec, [0, 600, 1500, 1800, 2400, 2420]))
    snap = se.snapshot()
    batch = estimate(model, [s.record for s in snap], opts)
    got = ests[-1]
    W = model.weights
    # both stop at the first relative correction step <= correction.tol (1e-6), from other
    # starts, so each is within about 1e-8 of the converged correction (the steps shrink by
    # about 100x each); the tolerances follow it through the residuals (measured: 3e-8)
    np.testing.assert_allclose(got.corrections * W, batch.corrections * W, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.tolerances * W, batch.tolerances * W, rtol=1e-6,
                               atol=1e-9)
    assert got.coverage == batch.coverage and got.lp.status == 'optimal'
    if correction:
        # the warm start saves steps: the batch needs 4-5 from zero
        assert got.correction.converged and batch.correction.converged
        assert got.correction.iterations < batch.correction.iterations
        # the LP started from the previous rows: one round
        assert got.lp.iterations == 1


def test_unconverged_and_reset_solves_start_cold_and_equal_the_batch(f16_flight):
    from dataclasses import replace
    model, rec, _ = f16_flight
    se = StreamingEstimator(model)
    se.new_record('first')
    se.ingest_chunk(rec.time[:700], rec.u[:700], rec.y[:700])
    se.estimate()
    se.new_record('after_gap', warmup=100)
    se.ingest_chunk(rec.time[900:1600], rec.u[900:1600], rec.y[900:1600])
    got = se.estimate()
    first = replace(rec, time=rec.time[:700], u=rec.u[:700], y=rec.y[:700])
    cut = replace(rec, time=rec.time[900:1600], u=rec.u[900:1600], y=rec.y[900:1600])
    batch = estimate(model, [first, cut], warmups=[0, 100])
    W = model.weights
    # the correction does not converge within its 5 iterations here (the refitted initial
    # state slows it), so the result depends on the start: the solve is redone from zero, the
    # batch's own iterations (rounding only)
    assert not batch.correction.converged
    assert got.correction.steps == pytest.approx(batch.correction.steps, rel=1e-6)
    np.testing.assert_allclose(got.tolerances * W, batch.tolerances * W, rtol=1e-9, atol=1e-12)
    se.reset()
    se.new_record('fresh')
    se.ingest_chunk(rec.time[:500], rec.u[:500], rec.y[:500])
    fresh = se.estimate()
    ref = estimate(model, [replace(rec, time=rec.time[:500], u=rec.u[:500], y=rec.y[:500])])
    # after a reset nothing of the old solves is used: the batch's own iterations
    assert fresh.correction.steps == pytest.approx(ref.correction.steps, rel=1e-6)
    np.testing.assert_allclose(fresh.tolerances * W, ref.tolerances * W, rtol=1e-9, atol=1e-12)


def test_a_sample_costs_its_numbers_only(f16_flight):
    """Time, inputs, outputs: 8 (1 + r + m) bytes, at most GROWTH times that with the slack."""
    from modelerr_ros.core.stream import GROWTH
    model, rec, _ = f16_flight
    se = StreamingEstimator(model)
    for k in range(6):        # 15,000 samples, in records as after gaps
        se.new_record(f'r{k}')
        se.ingest_chunk(rec.time[:2500], rec.u[:2500], rec.y[:2500])
    per = se.nbytes / se.samples
    assert 8 * (1 + model.r + model.m) <= per <= GROWTH * 8 * (1 + model.r + model.m) + 1
    assert per <= 200


@pytest.fixture(scope='module')
def observer_flight():
    """Return the F-16 with its Kalman predictor and a noisy 600 s flight (3001 samples)."""
    from modelerr_ros.examples.f16 import f16_observer_model, simulate
    model = f16_observer_model()
    rec, _ = simulate(duration=600.0, seed=3, noise=True, model=model)
    return model, rec


def small_observer_model(small_dict):
    """Return the small model (A, B, C and D entries) as a Kalman predictor."""
    from modelerr_ros.core.model import model_from_dict
    small_dict['noise'] = {'y1': 0.03, 'y2': 0.03}
    small_dict['observer'] = {'kind': 'kalman', 'sensor_noise': [0.01, 0.01],
                              'process_noise': 0.01}
    return model_from_dict(small_dict)


def predictor_segments(model, gain, u, y, x0, segment, split=None):
    """Run simulate_predictor_segments, optionally stopped at ``split`` and resumed."""
    disc = model.discretize()
    N = u.shape[0]
    yn, S = np.empty((N, model.m)), np.empty((N, model.m, model.Q))
    parts = [(0, N)] if split is None else [(0, split), (split, N)]
    state = None
    for lo, hi in parts:
        out = SegmentState(0, np.empty(0), np.empty(0))
        for a, b, y_, S_ in simulate_predictor_segments(model, disc, gain, u[:hi], y[:hi], x0,
                                                        state, segment, out):
            yn[a:b], S[a:b] = to_samples(y_, b - a), to_samples(S_, b - a)
        state = out
    return yn, S


@pytest.mark.parametrize('which,segment,split,missing', [
    ('f16', 32768, None, False), ('f16', 999, None, False), ('f16', 640, 1777, False),
    ('f16', 700, 1500, True), ('small', 97, 150, False), ('small', 64, 201, True),
], ids=['f16-one-segment', 'f16-segments', 'f16-resumed', 'f16-missing-outputs',
        'small-C-and-D-entries', 'small-missing-outputs'])
@pytest.mark.parametrize('path', ['compiled', 'numpy'])
def test_predictor_segments_equal_the_core_sensitivities(
        observer_flight, small_dict, small_record, which, segment, split, missing, path,
        monkeypatch):
    if path == 'numpy':
        monkeypatch.setattr(sensitivity, '_kernels', None)
    if which == 'f16':
        model, rec = observer_flight
        x0 = model.x0 + np.array([1.0, 0.01, -0.01, 0.002, 5.0])
    else:
        model, rec = small_observer_model(small_dict), small_record
        x0 = np.array([0.3, -0.2])
    y = np.array(rec.y)
    if missing:
        # a warm-up's masked outputs, a dropout of one output and of all, one sample between
        y[:40] = np.nan
        y[300:305, 1] = np.nan
        y[333] = np.nan
        y[335, 0] = np.nan
    gain = model.observer_info().L
    ref = sensitivities(model, rec.u, x0, y=y, gain=gain)
    yn, S = predictor_segments(model, gain, rec.u, y, x0, segment, split)
    # the same recursions with M = Ad - L C (segments without a missing output: products
    # grouped by blocks; with one: the batch's own loop): rounding
    scale = np.abs(ref.S).max(axis=0)
    np.testing.assert_allclose(yn, ref.yn, rtol=1e-9, atol=1e-12 * np.abs(ref.yn).max())
    np.testing.assert_allclose(S, ref.S, rtol=1e-9, atol=1e-12 * scale.max())


@pytest.mark.parametrize(
    'correction,gap', [(True, False), (False, False), (True, True)],
    ids=['corrected', 'plain', 'corrected-with-a-warm-up-record'])
def test_observer_solves_equal_the_batch_estimate_on_all_samples(
        observer_flight, correction, gap):
    """
    The predictor by segments, warm starts, cached terms and the LP's rows, as the node runs.

    With a dropout (NaN) in the first record (and a second record with a warm-up), the last
    solve equals the batch estimate on every sample; the gain is the corrected model's.
    """
    from dataclasses import replace
    model, rec = observer_flight
    opts = EstimateOptions(correction=correction)
    y = np.array(rec.y)
    y[1200:1203, 2] = np.nan
    flight = replace(rec, y=y)
    se = StreamingEstimator(model, opts)
    se.new_record('flight')
    end = 1820 if gap else 2920
    # the last chunk a small part of the whole, as 120 s of a long mission
    ests = list(chunks(se, flight, [0, 900, 1500, end - 20, end]))
    first = replace(flight, time=flight.time[:end], u=flight.u[:end], y=flight.y[:end])
    records, warmups = [first], [0]
    if gap:
        se.new_record('after_gap', warmup=100)
        ests += list(chunks(se, flight, [2000, 2900, 2920]))
        records.append(replace(flight, time=flight.time[2000:2920], u=flight.u[2000:2920],
                               y=flight.y[2000:2920]))
        warmups.append(100)
    assert [s.record.N for s in se.snapshot()] == [r.N for r in records]
    batch = estimate(model, records, opts, warmups=warmups)
    got = ests[-1]
    W = model.weights
    # both stop at the first relative correction step <= correction.tol (1e-6), from other
    # starts (so within about 1e-8 of the converged correction); the tolerances, the gain and
    # the noise allowance follow it
    np.testing.assert_allclose(got.corrections * W, batch.corrections * W, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.tolerances * W, batch.tolerances * W, rtol=1e-6,
                               atol=1e-9)
    np.testing.assert_allclose(got.observer.L, batch.observer.L, rtol=1e-6,
                               atol=1e-9 * np.abs(batch.observer.L).max())
    np.testing.assert_allclose(got.noise, batch.noise, rtol=1e-6)
    assert got.observer.settle == batch.observer.settle
    assert got.coverage == batch.coverage and got.lp.status == 'optimal'
    if correction:
        # the gain is the corrected model's, not the nominal one
        assert not np.allclose(got.observer.L, model.observer_info().L, rtol=1e-3)
        # the predictor kept for the next solve is the final corrected model's, exactly
        kept = se._cache[PREDICTOR_KEY]
        np.testing.assert_array_equal(kept['c'], got.corrections)
        np.testing.assert_array_equal(kept['info'].L, got.model.observer_info().L)
        np.testing.assert_array_equal(kept['info'].allowance, got.noise)
    if correction and gap:
        # the refitted initial state slows the correction: not converged within 5 iterations,
        # so the solve is redone from zero, the batch's own iterations (rounding only)
        assert not batch.correction.converged
        assert got.correction.steps == pytest.approx(batch.correction.steps, rel=1e-6)
    elif correction:
        # the warm start saves steps, the LP starts from the previous rows: one round
        assert got.correction.converged and batch.correction.converged
        assert got.correction.iterations < batch.correction.iterations
        assert got.lp.iterations == 1


def test_rapid_observer_models_take_the_batch_solver(observer_flight):
    model, rec = observer_flight
    opts = EstimateOptions(variation='rapid')
    assert not fast_path(model.with_variation('rapid'), opts)
    se = StreamingEstimator(model, opts)
    se.new_record('noisy')
    se.ingest_chunk(rec.time, rec.u, rec.y)
    got = se.estimate()
    ref = estimate(model, [make_record(model, rec.time, rec.u, rec.y, name='noisy')], opts)
    # the batch solver itself on the same samples
    np.testing.assert_allclose(got.tolerances, ref.tolerances, rtol=1e-9, atol=1e-14)


def test_a_record_that_is_only_its_warm_up_gives_no_rows_and_no_error(f16_flight):
    """A record cut short by the next gap within its warm-up: left out, as it has no rows."""
    from dataclasses import replace
    model, rec, _ = f16_flight
    se = StreamingEstimator(model)
    se.new_record('first')
    se.ingest_chunk(rec.time[:700], rec.u[:700], rec.y[:700])
    se.new_record('short', warmup=100)
    se.ingest_chunk(rec.time[800:900], rec.u[800:900], rec.y[800:900])
    assert [s.record.N for s in se.snapshot()] == [700, 100]    # kept (and saved)
    got = se.estimate()
    ref = estimate(model, [replace(rec, time=rec.time[:700], u=rec.u[:700], y=rec.y[:700])])
    assert [r.name for r in got.records] == ['first']
    # the same single record: the batch's own iterations (rounding only)
    np.testing.assert_allclose(got.tolerances, ref.tolerances, rtol=1e-9, atol=1e-14)


@pytest.mark.parametrize('length', [3, 13, 200], ids=['3-samples', '13-samples', '200-samples'])
def test_short_records_hold_only_their_samples(length):
    """
    Many short records (a burst that overflowed the queues) cost what they hold.

    A closed record's arrays are trimmed to its samples: time, inputs and outputs, 8 bytes
    each (a fixed preallocation per record had made each one cost tens of kilobytes).
    """
    from modelerr_ros.core.stream import StreamingEstimator
    from modelerr_ros.examples.f16 import f16_model

    model = f16_model()
    core = StreamingEstimator(model)
    rng = np.random.default_rng(7)
    records = 300
    for k in range(records):
        core.new_record(f'r{k}')
        for i in range(length):
            core.ingest(i * model.dt, rng.normal(size=model.r), rng.normal(size=model.m))
    core.new_record()          # closes the last one
    row = 8 * (1 + model.r + model.m)
    assert core.nbytes == records * length * row
    assert core.samples == records * length


@pytest.mark.parametrize('opts', [EstimateOptions(reject_outliers=True, outlier_ratio=3.0),
                                  EstimateOptions(lp_method='full'),
                                  EstimateOptions(lp_method='heuristic')],
                         ids=['outliers', 'full-lp', 'heuristic-lp'])
def test_the_node_solves_with_any_lp_method_and_outlier_rejection_as_the_batch(f16_flight, opts):
    """The same loop, warm-started: a second solve on more samples as the batch estimate."""
    model, rec, _ = f16_flight
    se = StreamingEstimator(model, opts)
    se.new_record('flight')
    se.ingest_chunk(rec.time[:1500], rec.u[:1500], rec.y[:1500])
    se.estimate()
    se.ingest_chunk(rec.time[1500:], rec.u[1500:], rec.y[1500:])
    got = se.estimate()
    ref = estimate(model, [make_record(model, rec.time, rec.u, rec.y, name='flight')], opts)
    W = model.weights
    # both stop at the first correction step <= correction.tol (1e-6 relative), from other
    # starts: within about 1e-8 of each other; the LP of a heuristic follows its rows
    np.testing.assert_allclose(got.corrections * W, ref.corrections * W, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got.tolerances * W, ref.tolerances * W, rtol=1e-6, atol=1e-9)
    assert got.lp.method == ref.lp.method and got.coverage == ref.coverage
    assert [(o.sample, o.output) for o in got.outliers] == [
        (o.sample, o.output) for o in ref.outliers]
    if opts.reject_outliers:
        assert ref.outliers, 'the ratio test rejects rows here (the test means it)'
