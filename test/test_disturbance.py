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
Process noise learned from the records (maximum likelihood of the innovations).

Recovery of a known process noise on simulated linear systems, the likelihood against a brute
grid, ``process_noise: learn`` in the model file and on the command line, and bad input.
"""

import copy
import json
import math

from modelerr_ros import cli
from modelerr_ros.core.disturbance import (calibrate_window_test, DisturbanceModel,
                                           learn_process_noise, MAD_TO_SD)
from modelerr_ros.core.errors import DataError, EstimateError, ModelError
from modelerr_ros.core.estimate import Estimate
from modelerr_ros.core.model import model_from_dict
from modelerr_ros.core.records import make_record, write_record_csv
import numpy as np
import pytest
import yaml

SENSOR = {'y1': 0.05, 'y2': 0.1}
TWO = {
    'name': 'two', 'dt': 0.1, 'time_domain': 'discrete', 'states': ['a', 'b'],
    'inputs': ['u'], 'outputs': ['y1', 'y2'],
    'A': [[0.95, 0.1], [-0.05, 0.9]], 'B': [[0.1], [0.05]], 'C': [[1, 0], [0, 1]],
    'uncertain': [{'name': 'k', 'matrix': 'A', 'row': 'a', 'col': 'a'}],
    'noise': {'y1': 0.15, 'y2': 0.3},
    'observer': {'kind': 'kalman', 'sensor_noise': SENSOR, 'process_noise': 'learn'},
}


def _fly(W, seed, N=8000):
    """Simulate a record of TWO with process noise ``W`` (variance per state per sample)."""
    model = model_from_dict(TWO)
    rng = np.random.default_rng(seed)
    A, B = np.array(TWO['A']), np.array(TWO['B'])
    u = np.sign(np.sin(np.arange(N) * 0.05)) + 0.3 * rng.normal(size=N)
    x, Y = np.zeros(2), np.empty((N, 2))
    sig = np.array([SENSOR['y1'], SENSOR['y2']])
    for p in range(N):
        Y[p] = x + sig * rng.normal(size=2)
        x = A @ x + B[:, 0] * u[p] + np.sqrt(W) * rng.normal(size=2)
    return model, make_record(model, np.arange(N) * 0.1, u[:, None], Y, name=f'r{seed}')


@pytest.mark.parametrize('W', [np.array([4e-3, 1e-3]), np.array([1e-4, 2e-3])],
                         ids=['a-dominant', 'b-dominant'])
def test_recovers_a_known_process_noise(W):
    model, r1 = _fly(W, 1)
    _, r2 = _fly(W, 2)
    fit = learn_process_noise(model, [r1, r2])
    # rtol 0.3: 16,000 innovations give each variance a relative standard error of a few
    # per cent; the bound leaves room for the seeds while a wrong likelihood (a factor of 2 or
    # the states swapped) fails it
    np.testing.assert_allclose(fit.W, W, rtol=0.3)
    assert fit.converged and fit.at_bound == ()
    assert fit.samples > 15_000


def test_likelihood_minimum_matches_a_brute_grid():
    W = np.array([2e-3, 2e-3])
    model, rec = _fly(W, 3, N=4000)
    fit = learn_process_noise(model, [rec])
    # a second method: the same likelihood on a 2-D grid of decades around the truth, each
    # point its own predictor; the optimiser must do at least as well as the best grid point
    from modelerr_ros.core import disturbance as d
    disc = model.discretize()
    V = np.diag(np.array([SENSOR['y1'], SENSOR['y2']]) ** 2)

    def nll(w):
        from modelerr_ros.core.sensitivity import sensitivities
        L, S, rho = d._predictor(disc.Ad, np.array(TWO['C'], float), w, V)
        s = sensitivities(model.without_observer(), rec.u, None, 1, disc, y=rec.y, gain=L,
                          rapid=False)
        e = (rec.y - s.yn)[d._skip(rho, rec.N):]
        return (np.einsum('pi,ij,pj->', e, np.linalg.inv(S), e) / len(e)
                + np.linalg.slogdet(S)[1])

    grid = [np.array([a, b]) for a in np.geomspace(2e-4, 2e-2, 9)
            for b in np.geomspace(2e-4, 2e-2, 9)]
    best = min(nll(w) for w in grid)
    # atol 1e-9: the two evaluate the same sum in the same order up to rounding
    assert nll(fit.W) <= best + 1e-9
    assert fit.nll == pytest.approx(nll(fit.W), rel=1e-9)   # rel: the same sum, reordered


def test_no_process_noise_learns_a_small_one():
    model, rec = _fly(np.array([0.0, 0.0]), 4)
    _, big = _fly(np.array([4e-3, 4e-3]), 4)
    small = learn_process_noise(model, [rec]).W
    large = learn_process_noise(model, [big]).W
    assert np.all(small < 0.05 * large)


BAD_MODELS = [
    ({'observer': None}, ModelError, 'kind kalman'),
    ({'observer': {'kind': 'gain', 'L': [[0.1, 0], [0, 0.1]]}}, ModelError, 'kind kalman'),
]


@pytest.mark.parametrize('change, error, match', BAD_MODELS, ids=['open-loop', 'gain'])
def test_bad_models(change, error, match):
    d = {**copy.deepcopy(TWO), **change}
    if d['observer'] is None:
        del d['observer']
    model = model_from_dict(d)
    _, rec = _fly(np.array([1e-3, 1e-3]), 5, N=400)
    with pytest.raises(error, match=match):
        learn_process_noise(model, [rec])


def test_bad_records():
    model, rec = _fly(np.array([1e-3, 1e-3]), 6, N=20)
    with pytest.raises(DataError, match='at least one record'):
        learn_process_noise(model, [])
    with pytest.raises(DataError, match='at least 30 samples'):
        learn_process_noise(model, [rec])


BAD_OBSERVERS = [
    ({'process_noise': 'learn', 'process_scale': 1.0}, 'remove process_scale'),
    ({'process_noise': 'learn', 'sensor_noise': None}, 'needs observer.sensor_noise'),
    ({'process_noise': 'learn', 'sensor_noise': {'y1': 0.0, 'y2': 0.1}}, r"\['y1'\]"),
    ({'process_noise': 'lern'}, "'learn' to learn it"),
    ({'process_noise': 'learn', 'sensor_noise': {'y1': '0.05', 'y2': 0.1}},
     r"sensor_noise\[y1\] = '0.05' is not a number"),
]


@pytest.mark.parametrize('observer, match', BAD_OBSERVERS,
                         ids=['with-scale', 'no-sensor', 'zero-sensor', 'misspelt',
                              'quoted-sensor'])
def test_bad_observer_blocks(observer, match):
    d = copy.deepcopy(TWO)
    d['observer'].update(observer)
    if d['observer'].get('sensor_noise') is None:
        d['observer'].pop('sensor_noise', None)
    with pytest.raises(ModelError, match=match):
        model_from_dict(d)


def test_a_learn_model_has_no_gain_until_learned():
    model = model_from_dict(TWO)
    assert model.observer.learn
    with pytest.raises(ModelError, match="process_noise is 'learn'"):
        model.observer_info()
    _, rec = _fly(np.array([1e-3, 1e-3]), 7, N=2000)
    learned = model.with_observer(learn_process_noise(model, [rec]).settings(model.observer))
    assert not learned.observer.learn and learned.observer_info() is not None


@pytest.fixture
def learn_files(tmp_path):
    (tmp_path / 'm.yaml').write_text(yaml.safe_dump(TWO))
    model = model_from_dict(TWO)
    for s in (11, 12, 13):
        write_record_csv(tmp_path / f'r{s}.csv', model,
                         _fly(np.array([2e-3, 1e-3]), s, N=3000)[1])
    return tmp_path


def test_cli_estimate_learns_and_stores_it(learn_files, monkeypatch, capsys):
    monkeypatch.chdir(learn_files)
    assert cli.main(['estimate', 'm.yaml', 'r11.csv', 'r12.csv', '-o', 'e.json']) == 0
    out = capsys.readouterr().out
    assert 'process noise learned from 2 record(s)' in out
    est = json.loads((learn_files / 'e.json').read_text())
    text = json.dumps(est)
    assert '"learn"' not in text          # the estimate holds the values, not the request
    assert cli.main(['validate', 'm.yaml', 'e.json', 'r11.csv']) == 0


def test_validate_states_the_window_margins_risk(learn_files, monkeypatch, capsys):
    """No --cross-validate: the intervals state no risk, the window test's margins do."""
    monkeypatch.chdir(learn_files)
    assert cli.main(['estimate', 'm.yaml', 'r11.csv', 'r12.csv', 'r13.csv', '-o', 'e.json']) == 0
    dm = Estimate.load(learn_files / 'e.json').disturbance
    assert dm.risk_calm == 0.05
    capsys.readouterr()
    assert cli.main(['validate', 'm.yaml', 'e.json', 'r11.csv']) == 0
    out = capsys.readouterr().out
    assert ("the intervals' margin states no false-alarm risk (estimate with --cross-validate "
            "N to have one); the window test's margins are set for a risk per record of calm "
            f'0.05{" EXTRAPOLATED" if dm.extrapolated_calm else ""}') in out, out


@pytest.mark.parametrize('extra, match', [
    (['--tune-observer'], 'use one or the other'),
    (['--workers', '1'], 'not available with --workers'),
], ids=['tune-observer', 'workers'])
def test_cli_learn_refuses_combinations(learn_files, monkeypatch, capsys, extra, match):
    monkeypatch.chdir(learn_files)
    assert cli.main(['estimate', 'm.yaml', 'r11.csv', 'r12.csv', '-o', 'e.json', *extra]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and match in err, err


# ---------------------------------------------------------------------- the disturbance model


def _dm(m=2, **kw):
    base = {'calm_sd': np.full(m, 0.1), 'lag': 3, 'width': 20, 'min_samples': 5, 'window': 15}
    base.update(kw)
    return DisturbanceModel(**base)


def test_local_scale_is_a_lagged_trailing_median():
    rng = np.random.default_rng(21)
    e = rng.normal(0, 1, (200, 2)) * np.array([0.2, 1.0])
    dm = _dm()
    start = 7
    sc = dm.scale(e, start)
    a = np.abs(e[start:])
    for p in range(200):
        j = p - start - dm.lag - 1           # the window's last innovation (relative)
        if p < start or j < dm.min_samples - 1:
            assert np.isnan(sc[p]).all(), p
            continue
        # brute force: the median of the innovations in the window ending at j
        win = np.sort(a[max(0, j - dm.width + 1):j + 1], axis=0)
        want = win[win.shape[0] // 2] * MAD_TO_SD     # the middle (upper of an even count)
        # rtol 1e-12: the same median, by scipy's filter against numpy's
        np.testing.assert_allclose(sc[p], np.maximum(want, dm.calm_sd), rtol=1e-12)


def test_the_scale_does_not_see_a_step_until_the_lag_has_passed():
    e = np.full((120, 1), 0.1)
    e[60:] = 5.0
    dm = _dm(m=1, lag=10, width=20, min_samples=5)
    sc = dm.scale(e)
    assert np.all(sc[40:71, 0] < 0.2)        # a step at 60 is not seen before 71 ...
    assert sc[119, 0] > 5.0                  # ... and is seen once it fills the window
    assert not dm.disturbed(sc[40:71]).any() and dm.disturbed(sc[119:]).all()


def test_window_scores_equal_single_entry_least_squares():
    rng = np.random.default_rng(22)
    N, m, Q = 120, 2, 3
    S = rng.normal(size=(N, m, Q))
    e = rng.normal(size=(N, m))
    scale = np.abs(rng.normal(1, 0.2, size=(N, m))) + 0.5
    dm = _dm(window=15)
    T = dm.scores(S, e, scale)
    for p in range(dm.window, N, 7):
        sl = slice(p - dm.window + 1, p + 1)
        for q in range(Q):
            # second method: the least-squares fit of the weighted residual on one column
            g = (S[sl, :, q] / scale[sl]).ravel()
            z = (e[sl] / scale[sl]).ravel()
            d, *_ = np.linalg.lstsq(g[:, None], z, rcond=None)
            se = 1.0 / np.sqrt(g @ g)
            assert T[p, q] == pytest.approx(d[0] / se, rel=1e-9)   # rel: sums reordered
    assert np.all(T[:dm.window] == 0)


def test_calibration_limits_and_leave_one_out_margin():
    rng = np.random.default_rng(23)
    parts = [(rng.normal(size=(300, 2, 2)), rng.normal(size=(300, 2)) * 0.1 * (1 + 0.1 * i))
             for i in range(4)]
    dm = calibrate_window_test(_dm(calm_sd=np.array([0.1, 0.1])), parts)
    # brute force: the maxima per record over its calm windows
    maxima = []
    for S, e in parts:
        sc = dm.scale(e)
        dw = dm.disturbed_windows(dm.disturbed(sc))
        maxima.append(np.abs(dm.scores(S, e, sc))[~dw].max(axis=0))
    maxima = np.array(maxima)
    np.testing.assert_allclose(dm.limits_calm, maxima.max(axis=0), rtol=0)
    folds = [np.max(maxima[i] / np.delete(maxima, i, axis=0).max(axis=0)) for i in range(4)]
    assert not dm.disturbed(dm.scale(parts[3][1])).all()     # calm windows in every record
    np.testing.assert_allclose(dm.folds, folds, rtol=1e-12)
    # four ratios cannot state 0.05: the exponential tail of core.risk, written out here
    s = np.sort(folds)
    beta = 4 / 3 * (s.mean() - s[0])
    tail = s[-1] + beta * np.log(1 / (5 * 0.05))
    assert dm.margin == pytest.approx(max(1.0, tail), rel=1e-12)   # rel: the same sums
    assert dm.extrapolated_calm and dm.risk_calm == 0.05
    # without a risk: the largest ratio, no risk stated
    plain = calibrate_window_test(_dm(calm_sd=np.array([0.1, 0.1])), parts, alpha=None)
    assert plain.margin == pytest.approx(max(1.0, *folds), rel=1e-12)
    assert np.isnan(plain.risk_calm) and not plain.extrapolated_calm
    # at the risk four ratios do state (1/5): the largest, an order statistic
    at5 = calibrate_window_test(_dm(calm_sd=np.array([0.1, 0.1])), parts, alpha=0.2)
    assert at5.margin == pytest.approx(max(1.0, *folds), rel=1e-12)
    assert at5.risk_calm == pytest.approx(0.2) and not at5.extrapolated_calm
    assert np.all(dm.limits_disturbed >= dm.limits_calm)
    assert dm.margin_disturbed >= dm.margin
    # a training record never alarms at margin 1 ... (the limits are its own maxima)
    for S, e in parts:
        sc = dm.scale(e)
        one = DisturbanceModel(**{**dm.__dict__, 'margin': 1.0})
        assert not one.window_alarm(one.scores(S, e, sc), one.disturbed(sc)).any()


def test_calibration_order_statistic_and_records_without_calm_windows():
    rng = np.random.default_rng(29)
    calm = [(rng.normal(size=(300, 2, 2)), rng.normal(size=(300, 2)) * 0.1) for _ in range(20)]
    # a record disturbed throughout (innovations 10x the calm scale): no calm window, no ratio
    loud = (rng.normal(size=(300, 2, 2)), rng.normal(size=(300, 2)))
    dm = calibrate_window_test(_dm(calm_sd=np.array([0.1, 0.1])), calm + [loud], alpha=0.1)
    assert len(dm.folds) == 21
    scored = np.sort(dm.folds[:20])
    # 20 ratios, risk 0.1: the ceil(21 * 0.9) = 19th smallest, a risk of 2/21
    assert dm.margin == pytest.approx(max(1.0, scored[18]), rel=1e-12)
    assert dm.risk_calm == pytest.approx(2 / 21) and not dm.extrapolated_calm


def test_disturbance_model_json_round_trip():
    dm = _dm(limits_calm=np.array([1.0, 2.0]), limits_disturbed=np.array([3.0, 4.0]),
             margin=1.3, folds=(1.3, 0.9, 1.1), disturbed_fraction=(0.0, 1.0, 0.5),
             risk_calm=0.05, extrapolated_calm=True)
    d = json.loads(json.dumps(dm.to_dict(['y1', 'y2'], ['k1', 'k2'])))
    back = DisturbanceModel.from_dict(d, ['y1', 'y2'], ['k1', 'k2'])
    for f in ('calm_sd', 'limits_calm', 'limits_disturbed'):
        np.testing.assert_array_equal(getattr(back, f), getattr(dm, f))
    assert (back.lag, back.width, back.min_samples, back.window, back.margin, back.folds) == \
        (dm.lag, dm.width, dm.min_samples, dm.window, dm.margin, dm.folds)
    assert (back.risk_calm, back.extrapolated_calm) == (0.05, True)
    assert np.isnan(back.risk_disturbed) and 'risk_disturbed' not in d


def test_an_infinite_left_out_ratio_is_stored_as_null():
    """One record with calm windows among disturbed ones: its ratio meets limits of 0."""
    dm = _dm(limits_calm=np.array([1.0, 2.0]), limits_disturbed=np.array([3.0, 4.0]),
             margin=1.0, folds=(math.inf, 0.0, 0.0), folds_disturbed=(0.7, math.inf))
    d = dm.to_dict(['y1', 'y2'], ['k1', 'k2'])
    text = json.dumps(d, allow_nan=False)          # the estimate is written this way
    assert d['folds'] == [None, 0.0, 0.0] and d['folds_disturbed'] == [0.7, None]
    back = DisturbanceModel.from_dict(json.loads(text), ['y1', 'y2'], ['k1', 'k2'])
    assert back.folds == dm.folds and back.folds_disturbed == dm.folds_disturbed


@pytest.mark.parametrize('key, value, match', [
    ('calm_sd', {'y1': 0.0, 'y2': 0.1}, r'calm_sd\[y1\] must be finite and > 0'),
    ('calm_sd', {'y1': 0.1}, 'must give a value for each'),
    ('lag_samples', 0, 'lag must be a whole number'),
    ('margin', 'x', 'margin must be a number'),
    ('limits_calm', {'k1': -1.0, 'k2': 1.0}, r'limits_calm\[k1\] must be finite and > 0'),
    ('limits_calm', {'k1': 0.0, 'k2': 1.0}, r'limits_calm\[k1\] must be finite and > 0'),
    ('limits_calm', None, 'limits_calm and limits_disturbed are needed'),
    ('calm_sd', '__delete__', r"disturbance has no \['calm_sd'\]"),
    ('risk_calm', 1.5, r'risk_calm must be a probability in \(0, 1\)'),
    ('risk_calm', 0.05, r'extrapolated_calm true or false, both or neither'),
    ('extrapolated_disturbed', True, r'risk_disturbed must be a probability'),
], ids=['zero-sd', 'missing-output', 'zero-lag', 'text-margin', 'negative-limit', 'zero-limit',
        'no-limits', 'no-calm-sd', 'risk-above-1', 'risk-without-flag', 'flag-without-risk'])
def test_disturbance_model_bad_json(key, value, match):
    dm = _dm(limits_calm=np.ones(2), limits_disturbed=np.ones(2))
    d = dm.to_dict(['y1', 'y2'], ['k1', 'k2'])
    if value == '__delete__':
        del d[key]
    else:
        d[key] = value
    with pytest.raises(ValueError, match=match):
        DisturbanceModel.from_dict(d, ['y1', 'y2'], ['k1', 'k2'])


def test_disturbance_block_not_a_mapping():
    with pytest.raises(ValueError, match='disturbance must be a mapping of keys, not list'):
        DisturbanceModel.from_dict([1, 2], ['y1', 'y2'], ['k1', 'k2'])


# ---------------------------------------------------------------------- on JSBSim flights
@pytest.fixture(scope='module')
def c172p_flights():
    """Fly JSBSim c172p for 500 s: five calm and one turbulent for training, held-out ones."""
    from modelerr_ros.examples import jsbsim as J

    def fly(seed, turbulence='none', damage=''):
        dmg = (J.parse_damage(damage),) if damage else ()
        return J.simulate('c172p', duration=500.0, seed=seed, turbulence=turbulence,
                          damage=dmg)[0]
    train = [fly(s) for s in (1, 2, 3, 4, 5)] + [fly(6, 'light')]
    held = {'calm': fly(101), 'turbulent': fly(201, 'light'),
            'elevator': fly(301, damage='elevator=0.7@250'),
            'elevator 15': fly(302, damage='elevator=0.85@250'),
            'pitch damping': fly(303, damage='pitch_damping=0.5@250'),
            'elevator turbulent': fly(304, 'light', damage='elevator=0.7@250')}
    return J.jsbsim_model('c172p'), train, held


def _learned(model, records):
    from modelerr_ros.core.disturbance import learned_estimate

    return learned_estimate(model, records)[0]


def test_a_turbulent_training_flight_is_not_turned_into_tolerances(c172p_flights):
    from modelerr_ros.core.validate import validate_record

    model, train, held = c172p_flights
    calm = _learned(model, train[:5])
    mixed = _learned(model, train)
    assert mixed.disturbance.disturbed_fraction[-1] > 0.9      # the turbulent flight
    assert max(mixed.disturbance.disturbed_fraction[:5]) < 0.1  # the calm ones
    # the tolerances with the turbulent flight stay within 2x of calm-only training (were
    # 10-100x before the disturbance had a place of its own)
    assert np.all(mixed.tolerances <= 2.0 * calm.tolerances + 1e-12)
    for name in ('calm', 'turbulent'):
        assert validate_record(mixed, held[name]).alarm_samples == 0, name
    # the delays the real-flight requirements ask for (measured 7-15 s on these seeds)
    for name, within in (('elevator', 20.0), ('elevator 15', 100.0), ('pitch damping', 30.0),
                         ('elevator turbulent', 60.0)):
        v = validate_record(mixed, held[name], onset=250.0)
        assert v.first_alarm is not None and v.first_alarm >= 250.0, (name, v.first_alarm)
        assert v.delay <= within, (name, v.delay)


def test_the_streaming_monitor_equals_the_batch_intervals(c172p_flights):
    from modelerr_ros.core.estimate import Estimate
    from modelerr_ros.core.rmi import IntervalMonitor, intervals

    model, train, held = c172p_flights
    est = _learned(model, train)
    back = Estimate.from_dict(json.loads(json.dumps(est.to_dict())))
    assert back.disturbance is not None and back.disturbance.calibrated
    for name in ('turbulent', 'elevator turbulent'):
        rec = held[name]
        iv = intervals(back, rec)
        mon = IntervalMonitor(back)
        rows = [mon.step(u, y) for u, y in zip(rec.u, rec.y)]
        lower = np.array([r[1] for r in rows])
        upper = np.array([r[2] for r in rows])
        # rtol 1e-9: the window sums run (streaming) against cumulative sums (batch)
        np.testing.assert_allclose(lower, iv.lower, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(upper, iv.upper, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(np.array([r[3] for r in rows]), iv.outside)
        np.testing.assert_array_equal(np.array([r[4] for r in rows]), iv.alarm)
    assert iv.alarm.any()           # the damaged flight's alarm came through both


def test_training_that_cannot_separate_the_disturbance_says_so(c172p_flights):
    from modelerr_ros.core.disturbance import learned_estimate
    from modelerr_ros.core.errors import EstimateError

    model, train, held = c172p_flights
    with pytest.raises(EstimateError, match=r'no training record is calm: .* times its sensor '
                                            r'sigma .*add flights in calm air'):
        learned_estimate(model, [train[5]])          # the turbulent flight alone
    short = [type(r)(time=r.time[:150], u=r.u[:150], y=r.y[:150], name=r.name)
             for r in train[:2]]
    with pytest.raises(EstimateError, match='too short to learn the disturbance'):
        learned_estimate(model, short)


def test_an_estimate_without_its_disturbance_model_is_refused(c172p_flights):
    from modelerr_ros.core.errors import EstimateError
    from modelerr_ros.core.estimate import Estimate

    model, train, _ = c172p_flights
    d = _learned(model, train[:3]).to_dict()
    d['disturbance'] = None
    est = Estimate.from_dict(d)
    with pytest.raises(EstimateError, match='the estimate has no disturbance model'):
        est.check_model(model)


def test_all_training_disturbed_says_so(c172p_flights):
    from modelerr_ros.core.errors import EstimateError
    from modelerr_ros.core.solver import estimate, EstimateOptions

    model, train, _ = c172p_flights
    m = model.with_observer(learn_process_noise(model, train[:2]).settings(model.observer))
    with pytest.raises(EstimateError, match='open loop|needs an observer'):
        estimate(m.without_observer(), train[:2], EstimateOptions(disturbance=True))


def test_a_lull_in_turbulence_stays_disturbed_for_a_scale_window():
    dm = _dm(m=1, lag=2, width=10, min_samples=3)
    scale = np.full((60, 1), 1.0)            # disturbed (10 x calm) ...
    scale[30:] = 0.1                          # ... then calm from sample 30
    dist = dm.disturbed(scale)
    assert dist[:30].all() and dist[30:40].all()     # the width after the last disturbed one
    assert not dist[40:].any()


@pytest.mark.parametrize('key, value, match', [
    ('test_window_samples', 10 ** 9, r'disturbance window 1000000000 is not the \d+ its dt gives'),
    ('margin', 1e300, r'disturbance margin above 1e\+12'),
    ('calm_sd', 'big', r'disturbance calm_sd above 1e\+12'),
], ids=['window-1e9', 'margin-1e300', 'calm-sd-1e300'])
def test_an_edited_disturbance_block_is_refused(learn_files, monkeypatch, capsys, key, value,
                                                match):
    """Edits that would silence the window test: windows not of dt, values beyond the caps."""
    monkeypatch.chdir(learn_files)
    assert cli.main(['estimate', 'm.yaml', 'r11.csv', 'r12.csv', 'r13.csv', '-o', 'e.json']) == 0
    d = json.loads((learn_files / 'e.json').read_text())
    if value == 'big':
        d['disturbance'][key] = dict.fromkeys(d['disturbance'][key], 1e300)
    else:
        d['disturbance'][key] = value
    with pytest.raises(EstimateError, match=match):
        Estimate.from_dict(d)
