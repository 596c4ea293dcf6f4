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
Detectability (the smallest entry change the intervals find) and the settings chosen by it.

The seeds 7001-7005 (training), 7021-7022 (held-out healthy), 7031-7033 (held-out damaged)
and 7041-7046 (brute force, CLI) are used by no other test.
"""

from pathlib import Path
import re

from modelerr_ros import cli
from modelerr_ros.core.detect import (candidate_model, detectability, onset_thresholds,
                                      select_setting)
from modelerr_ros.core.errors import DataError, ModelError
from modelerr_ros.core.estimate import Estimate
from modelerr_ros.core.rmi import intervals
from modelerr_ros.core.solver import estimate
from modelerr_ros.core.validate import validate_record
from modelerr_ros.examples import f16
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
OBS_MODEL = str(REPO / 'config' / 'f16_observer.yaml')
OPEN_MODEL = str(REPO / 'config' / 'f16_longitudinal.yaml')
K = 3
WINDOW_S = 20.0


def _flight(seed, damage=(), duration=300.0):
    return f16.simulate(duration, seed=seed, noise=True, damage=damage)[0]


@pytest.mark.parametrize('observer', [False, True], ids=['open-loop', 'observer'])
def test_detectable_change_matches_brute_force_damage(observer):
    """
    The threshold from the signature against bisection on simulated damaged flights.

    The same seed gives the same inputs, entry paths and noise with or without damage, so the
    brute force differs from the first-order prediction only by what the prediction leaves
    out: the simulator applies the factor to the entry's varying value (within +-5 % of a
    random bias, not the estimate's corrected value), the damage changes the observer's
    interval coefficients and the RK4 plant is not the discretised model: rtol 0.1.
    """
    model = f16.f16_observer_model() if observer else f16.f16_noisy_model()
    est = estimate(model, [_flight(s) for s in (7041, 7042, 7043)]).with_margin(1.5)
    seed, dt = 7044, model.dt
    held = _flight(seed)
    W = int(round(WINDOW_S / dt))
    onsets, th, skipped = onset_thresholds(est, held, K, W)
    assert skipped == 0 and onsets.size >= 10
    q = model.entry_names.index('M_de')

    def alarms(c, k0):
        rec = _flight(seed, [f16.Damage('M_de', 1.0 - c, k0 * dt)])
        return bool(intervals(est, rec, K).alarm[k0:k0 + W].any())

    checked = 0
    for j in range(0, onsets.size, 4):
        k0, want = int(onsets[j]), th[j, 0, q]
        lo, hi = 0.0, 1.0
        assert alarms(hi, k0), 'a full elevator loss is found'
        for _ in range(12):          # to 1/4096: far below the rtol
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if alarms(mid, k0) else (mid, hi)
        np.testing.assert_allclose(want, hi, rtol=0.1, err_msg=f'onset {k0 * dt:g} s')
        checked += 1
    assert checked >= 3


def test_a_healthy_alarm_in_the_window_is_no_detection():
    """An onset whose window holds an alarm of the healthy record is not assessed."""
    model = f16.f16_noisy_model()
    est = estimate(model, [_flight(7041)])
    held = _flight(7045)
    on1, _, sk1 = onset_thresholds(est, held, K)
    on0, _, sk0 = onset_thresholds(est.with_margin(0.01), held, K)   # alarms everywhere
    assert sk1 < sk0 and on0.size + sk0 == on1.size + sk1
    det = detectability([(est.with_margin(0.01), held)], K)
    assert det.skipped == sk0 and det.onsets == on0.size


@pytest.fixture(scope='module')
def chosen():
    """Two process-noise scales at 3 sigmas, each with its margin at risk 0.05."""
    model = f16.f16_observer_model()
    train = [_flight(s) for s in range(7001, 7006)]
    sel = select_setting(model, train, k=K, scales=(1e-3, 1e-1), alpha=0.05)
    return model, train, sel


def test_a_choice_at_the_edge_of_the_grid_says_so(chosen):
    _, _, sel = chosen
    assert [r.scale for r in sel.rows] == [1e-3, 1e-1]
    assert not any(r.error for r in sel.rows)
    assert sel.chosen == 0
    assert sel.edges == ('the bottom of the grid of process-noise scales',)


def test_the_choice_finds_a_10_percent_elevator_loss_sooner_than_narrower_intervals(chosen):
    """
    The chosen setting against the other on flights no estimate was made from.

    The other scale's intervals are narrower (mean width over the outputs, each in units of
    its noise allowance, on healthy held-out flights, both with their margins at the stated
    risk): the width criterion would have taken it. It finds a 10 % elevator loss later on
    every damaged held-out flight or not at all.
    """
    model, train, sel = chosen
    healthy = [_flight(s) for s in (7021, 7022)]
    damaged = [_flight(s, [f16.Damage('M_de', 0.9, 200.0)]) for s in (7031, 7032, 7033)]
    width, delays = {}, {}
    for r in sel.rows:
        m = candidate_model(model, r.scale, r.sigmas)
        est = estimate(m, train).with_margin(r.margin)
        width[r.scale] = np.mean([np.nanmean(intervals(est, h, K).width[est.settle:] / m.noise)
                                  for h in healthy])
        delays[r.scale] = []
        for rec in damaged:
            v = validate_record(est, rec, K, onset=200.0)
            assert v.pre_onset == 0
            delays[r.scale].append(np.inf if v.delay is None else v.delay)
    best, other = sel.best.scale, [r.scale for r in sel.rows if r.scale != sel.best.scale][0]
    assert width[other] < width[best]
    assert all(a <= b for a, b in zip(delays[best], delays[other])), delays
    assert sum(delays[best]) < sum(delays[other]), delays
    assert max(delays[best]) < 40.0, delays


def test_allowance_needs_sensor_sigmas():
    model = f16.f16_noisy_model()
    with pytest.raises(ModelError, match='--tune-allowance needs the sensor noise sigma'):
        select_setting(model, [_flight(7041), _flight(7042)], sigmas=(3, 4))


@pytest.mark.parametrize('grid, match', [
    ((), 'give positive finite values'),
    ((3.0, -1.0), 'give positive finite values'),
    ((3.0, float('nan')), 'give positive finite values'),
], ids=['empty', 'negative', 'nan'])
def test_bad_grid_refused(grid, match):
    model = f16.f16_observer_model()
    with pytest.raises(DataError, match=match):
        select_setting(model, [_flight(7041), _flight(7042)], sigmas=grid)


@pytest.fixture(scope='module')
def csvs(tmp_path_factory):
    d = tmp_path_factory.mktemp('tune')
    files = []
    for s in (7041, 7042, 7043):
        f = d / f'f{s}.csv'
        assert cli.main(['simulate', 'f16', '--noise', '--seed', str(s), '--duration', '300',
                         '-o', str(f)]) == 0
        files.append(str(f))
    return files


def test_cli_prints_the_grid_and_stores_the_choice(csvs, tmp_path, capsys):
    out_file = tmp_path / 'e.json'
    code = cli.main(['estimate', OBS_MODEL, *csvs, '-o', str(out_file), '--tune-allowance',
                     '3,5', '--false-alarm-risk', '0.2'])
    out, err = capsys.readouterr()
    assert code == 0, err
    rows = [ln.split() for ln in out.splitlines() if re.match(r'^[35]\s+\d', ln)]
    assert len(rows) == 2
    chosen = [r for r in rows if r[-1] == 'chosen']
    assert len(chosen) == 1
    assert 'stated risk' in out and 'median %' in out and 'M_de %' in out
    est = Estimate.load(out_file)
    sig = float(chosen[0][0])
    np.testing.assert_allclose(est.model.noise, sig * np.array([2e-4, 3e-4, 5e-4]),
                               rtol=1e-12)    # the allowance stored: sigmas x sensor sigma
    assert est.margin == pytest.approx(float(chosen[0][1]), rel=1e-3)   # 4 digits printed
    assert est.false_alarm is not None and est.false_alarm.margin == est.margin
    edge = 'the bottom of the grid' if sig == 3 else 'the top of the grid'
    assert f'{edge} of noise allowances' in out


BAD = [
    ('allowance-text', ['--tune-allowance', 'x'], r'--tune-allowance .x.: give noise '
     r'allowances in sensor sigmas'),
    ('allowance-zero', ['--tune-allowance', '3,0'], r'each > 0 and <= 100'),
    ('allowance-inf', ['--tune-allowance', 'inf'], r'each > 0 and <= 100'),
    ('allowance-with-noise', ['--tune-allowance', '--noise', 'theta=1e-3'],
     r'--noise sets the noise allowance and --tune-allowance chooses it'),
    ('allowance-open-loop', ['--tune-allowance', 'MODEL=open'],
     r'--tune-allowance needs the sensor noise sigma of every output'),
    ('observer-open-loop', ['--tune-observer', 'MODEL=open'],
     r'--tune-observer needs an observer of kind kalman'),
    ('tune-with-calibrate', ['--tune-observer', '--calibrate', 'HELD'],
     r'--calibrate sets the margin on held-out records'),
    ('tune-with-workers', ['--tune-observer', '--workers', '1'],
     r'not available with --workers or --dask yet'),
    ('window-without-tuning', ['--detect-window', '10'], r'--detect-window is for '
     r'--tune-observer or --tune-allowance'),
    ('window-zero', ['--tune-allowance', '--detect-window', '0'], r'--detect-window must be '
     r'> 0'),
    ('window-nan', ['--tune-allowance', '--detect-window', 'nan'], r'--detect-window must be'),
    ('tune-risk-above-one', ['--tune-allowance', '--false-alarm-risk', '1.5'],
     r'--false-alarm-risk must be >= 1e-06 and < 1'),
    ('tune-one-record', ['--tune-allowance', 'ONE'], r'at least 2 training records'),
]


def test_allowance_tuned_with_learned_process_noise(csvs, tmp_path, capsys):
    """
    The model learns its process noise, so the estimates have a window test.

    Its per-sample 'scale unknown' mask (one per sample) and the per-output monitored mask
    (one per sample and output) are combined for each candidate: the choice is made and stored.
    """
    import yaml

    d = yaml.safe_load(Path(OBS_MODEL).read_text())
    d['observer'].pop('process_noise', None)
    d['observer'].pop('process_scale', None)
    learn = tmp_path / 'learn.yaml'
    learn.write_text(yaml.safe_dump(d))
    out_file = tmp_path / 'e.json'
    code = cli.main(['estimate', str(learn), *csvs, '-o', str(out_file), '--tune-allowance',
                     '3,5'])
    out, err = capsys.readouterr()
    assert code == 0, err
    rows = [ln.split() for ln in out.splitlines() if re.match(r'^[35]\s+(\d|-)', ln)]
    assert len(rows) == 2 and sum(r[-1] == 'chosen' for r in rows) == 1, out
    est = Estimate.load(out_file)
    assert est.disturbance is not None and est.disturbance.calibrated
    assert est.false_alarm is not None


@pytest.mark.parametrize('extra, match', [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_tuning_input_exit_2_one_line(csvs, tmp_path, capsys, extra, match):
    model, files = OBS_MODEL, csvs[:2]
    if 'MODEL=open' in extra:
        extra, model = [e for e in extra if e != 'MODEL=open'], OPEN_MODEL
    if 'ONE' in extra:
        extra, files = [e for e in extra if e != 'ONE'], csvs[:1]
    extra = [csvs[2] if e == 'HELD' else e for e in extra]
    out_file = tmp_path / 'e.json'
    code = cli.main(['estimate', model, *files, '-o', str(out_file), *extra])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert err.count('\n') == 1 and 'Traceback' not in err
    assert re.search(match, err), err
    assert not out_file.exists()
