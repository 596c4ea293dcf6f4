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
The monitor never goes blind silently.

A stored observer gain that makes the predictor diverge is refused wherever an estimate enters
(file, dictionary, the estimate topic's decoder); a sample-output without a finite interval or
measurement is *not monitored*, never inside, in the batch intervals, the streaming monitor and
the validation alike; and an estimate that disagrees with the model file on what the intervals
depend on is refused with the key that differs, while what an estimate may legitimately choose
itself (a tuned process-noise scale) is accepted.
"""

from dataclasses import replace
import json

from modelerr_ros.core.errors import EstimateError
from modelerr_ros.core.estimate import Estimate
from modelerr_ros.core.rmi import IntervalMonitor, intervals, is_monitored
from modelerr_ros.core.solver import estimate
from modelerr_ros.core.validate import validate_record
from modelerr_ros.examples import f16
import numpy as np
import pytest


@pytest.fixture(scope='module')
def observer_case():
    """F-16 with its observer: an estimate from one noisy flight and a flight with 40 % loss."""
    model = f16.f16_observer_model()
    train, _ = f16.simulate(duration=300.0, seed=1, noise=True, model=model)
    damaged, _ = f16.simulate(duration=300.0, seed=2, noise=True, model=model,
                              damage=[f16.Damage('M_de', 0.6, 200.0)])
    return model, estimate(model, [train]), damaged


def with_gain(est, value):
    """Return the estimate with every entry of its gain set to ``value`` (past the load)."""
    L = np.full_like(est.observer.L, value)
    L.setflags(write=False)
    return replace(est, observer=replace(est.observer, L=L))


def test_good_estimate_detects_the_loss(observer_case):
    """The reference: the stored gain monitors every sample and finds the 40 % loss."""
    _, est, damaged = observer_case
    iv = intervals(est, damaged)
    assert iv.monitored.all()
    assert iv.unmonitored.tolist() == [0, 0, 0]
    assert iv.first_alarm is not None and iv.first_alarm >= 200.0


def test_diverging_gain_is_not_monitored_never_inside(observer_case):
    """L = 100: the intervals overflow to inf/NaN; those samples are counted, never inside."""
    _, est, damaged = observer_case
    bad = with_gain(est, 100.0)
    with np.errstate(all='ignore'):
        iv = intervals(bad, damaged)
    lost = ~(np.isfinite(iv.lower) & np.isfinite(iv.upper))
    assert lost[-1].all(), 'the test needs a gain whose intervals diverge'
    np.testing.assert_array_equal(iv.monitored, ~lost)
    assert not iv.outside[lost].any()
    np.testing.assert_array_equal(iv.unmonitored, lost.sum(axis=0))
    assert iv.unmonitored_samples == int(lost.any(axis=1).sum())
    with np.errstate(all='ignore'):
        v = validate_record(bad, damaged, onset=200.0)
    assert v.unmonitored == iv.unmonitored_samples > 0
    # the streaming monitor says the same, sample by sample
    mon = IntervalMonitor(bad)
    with np.errstate(all='ignore'):
        for p in range(damaged.N):
            mon.step(damaged.u[p], damaged.y[p])
            assert (mon.monitored == iv.monitored[p]).all(), p
    np.testing.assert_array_equal(mon.unmonitored, iv.unmonitored)
    assert (mon.unmonitored_run == damaged.N - np.argmax(lost, axis=0)).all()


def test_missing_measurement_is_not_monitored(observer_case):
    """A NaN measurement gives no test for that output: counted, and it breaks a run."""
    _, est, damaged = observer_case
    mon = IntervalMonitor(est)
    y = np.array(damaged.y)
    y[150:160, 1] = np.nan
    for p in range(200):
        mon.step(damaged.u[p], y[p])
        if 150 <= p < 160:
            assert mon.monitored.tolist() == [True, False, True], p
    assert mon.unmonitored.tolist() == [0, 10, 0]
    assert mon.unmonitored_run.tolist() == [0, 0, 0]


@pytest.mark.parametrize('y,lower,upper,expected', [
    (0.0, -1.0, 1.0, True),
    (np.nan, -1.0, 1.0, False),
    (0.0, np.nan, 1.0, False),
    (0.0, -1.0, np.inf, False),
    (0.0, -np.inf, np.inf, False),
], ids=['finite', 'value-nan', 'lower-nan', 'upper-inf', 'both-inf'])
def test_is_monitored(y, lower, upper, expected):
    assert is_monitored([y], [lower], [upper]).tolist() == [expected]


@pytest.mark.parametrize('value', [100.0, -100.0, 1e6],
                         ids=['L=100', 'L=-100', 'L=1e6'])
def test_diverging_gain_refused_at_load(observer_case, tmp_path, value):
    """The file, the dictionary and the topic's decoder all refuse the diverging gain."""
    from msg_adapters.encode import decode_estimate, estimate_msg

    _, est, _ = observer_case
    d = est.to_dict()
    d['observer']['L'] = np.full_like(est.observer.L, value).tolist()
    path = tmp_path / 'bad.json'
    path.write_text(json.dumps(d))
    match = r'observer\.L gives Ad - L C a spectral radius of [\d.e+]+ >= 1'
    with pytest.raises(EstimateError, match=match):
        Estimate.load(path)
    with pytest.raises(EstimateError, match=match):
        Estimate.from_dict(d)
    msg = estimate_msg(est)
    msg.data = json.dumps(d)
    with pytest.raises(EstimateError, match=match):
        decode_estimate(msg)


def test_good_gain_round_trips(observer_case, tmp_path):
    _, est, _ = observer_case
    est.save(tmp_path / 'e.json')
    back = Estimate.load(tmp_path / 'e.json')
    np.testing.assert_array_equal(back.observer.L, est.observer.L)


@pytest.mark.parametrize('edit,match', [
    (lambda m: replace(m, x0=np.array([0.0, 0.02, 0.0, 0.0, 0.0])),
     r"x0 .* \(state 'alpha' differs\)"),
    (lambda m: replace(m, uncertain=tuple(replace(e, nominal=e.nominal * 1.5)
                                          if e.name == 'M_q' else e for e in m.uncertain)),
     r"entry 'M_q' \(A\[3,3\]\) has the nominal"),
    (lambda m: m.without_observer(), r'the estimate has an observer, the model has none'),
    (lambda m: replace(m, observer=replace(m.observer, process_scale=(1.0,) * 5)),
     r'observer\.process_scale'),
    (lambda m: replace(m, observer=replace(m.observer, sensor_noise=None)),
     r"observer\.sensor_noise \{'theta'.*\}, the model 'the default'"),
], ids=['x0', 'entry-nominal', 'observer-missing', 'process-scale', 'sensor-noise-default'])
def test_check_model_names_the_key_that_differs(observer_case, edit, match):
    model, est, _ = observer_case
    est.check_model(model)
    with pytest.raises(EstimateError, match=match):
        est.check_model(edit(model))


def test_check_model_accepts_a_tuned_process_noise(observer_case):
    """``--tune-observer`` stores its own process-noise scale: the model file keeps its own."""
    model, est, _ = observer_case
    est.check_model(model.with_observer(model.observer.with_process_noise(1e-2)))


@pytest.mark.parametrize('command', ['monitor', 'validate'])
def test_cli_reports_samples_not_monitored(observer_case, tmp_path, monkeypatch, capsys,
                                           command):
    """
    ``monitor`` and ``validate`` count the samples not monitored and warn on stderr.

    (An estimate with a diverging gain cannot be loaded any more: it is handed to the command
    past the load, as a corrupted estimate in memory would be.)
    """
    import re

    from modelerr_ros import cli
    from modelerr_ros.core.records import write_record_csv

    model, est, damaged = observer_case
    bad = with_gain(est, 100.0)
    write_record_csv(tmp_path / 'd.csv', model, damaged)
    monkeypatch.setattr(cli, '_model_and_estimate', lambda args: (model, bad))
    argv = (['monitor', 'm.yaml', 'e.json', str(tmp_path / 'd.csv'), '-o',
             str(tmp_path / 'iv.csv')] if command == 'monitor'
            else ['validate', 'm.yaml', 'e.json', str(tmp_path / 'd.csv')])
    with np.errstate(all='ignore'):
        iv = intervals(bad, damaged)
        assert cli.main(argv) == 0
    out, err = capsys.readouterr()
    n = iv.unmonitored_samples
    total = damaged.N
    assert n > 0
    if command == 'monitor':
        # monitor's file and counts leave out the observer's settling samples (no rows there)
        rows = ~iv.monitored[bad.settle:]
        n, total = int(rows.any(axis=1).sum()), damaged.N - bad.settle
        assert n > 0
        for o, name in enumerate(model.outputs):
            assert re.search(rf'^{name}\s+\d+\s+{int(rows[:, o].sum())}\s', out, re.M), out
        assert f', {n} with an output not monitored;' in out
    else:
        assert re.search(rf'^d\s+{damaged.N}\s+\d+\s+\d+\s+\S+\s+\S+\s+{n}$', out, re.M), out
        assert f', {n} not monitored' in out
    assert err.splitlines() == [f'modelerr: warning: {n} of {total} samples not monitored '
                                '(an output without a finite interval or value: no alarm can '
                                'come from them); check the estimate and the record']
