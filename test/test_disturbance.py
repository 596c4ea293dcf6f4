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

from modelerr_ros import cli
from modelerr_ros.core.disturbance import learn_process_noise
from modelerr_ros.core.errors import DataError, ModelError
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
]


@pytest.mark.parametrize('observer, match', BAD_OBSERVERS,
                         ids=['with-scale', 'no-sensor', 'zero-sensor', 'misspelt'])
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
    for s in (11, 12):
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


@pytest.mark.parametrize('extra, match', [
    (['--tune-observer'], 'use one or the other'),
    (['--workers', '1'], 'not available with --workers'),
], ids=['tune-observer', 'workers'])
def test_cli_learn_refuses_combinations(learn_files, monkeypatch, capsys, extra, match):
    monkeypatch.chdir(learn_files)
    assert cli.main(['estimate', 'm.yaml', 'r11.csv', 'r12.csv', '-o', 'e.json', *extra]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and match in err, err
