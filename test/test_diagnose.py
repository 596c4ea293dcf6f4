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
Failure isolation and identification (``core.diagnose``, ``modelerr diagnose``).

The estimate is made from the five training flights of the F-16 comparison (seeds 1-5,
``simulate f16 --noise``, the observer model, leave-one-flight-out margin). The damaged and
healthy flights are made here with seeds no other test uses (7201-7203 damaged, 7211-7213
healthy), damaged from 250 s: elevator effectiveness M_de -10/-20/-30 %, pitch damping M_q
-40 %, and the lift slope (Z_alpha -20 % with M_alpha -26 %). Each damaged flight is cut 30 s
after its first alarm: the diagnosis is what is known 30 s after the alarm.
"""

import json
import math
from pathlib import Path
import re
import shutil

from conftest import cut
from modelerr_ros import cli
from modelerr_ros.core.diagnose import _Window, diagnose, healthy_run, VERDICT_NONE
from modelerr_ros.core.diagnose import VERDICT_NOT_ISOLABLE
from modelerr_ros.core.errors import DataError
from modelerr_ros.core.model import model_from_dict
from modelerr_ros.core.records import make_record, read_csv, write_record_csv
from modelerr_ros.core.rmi import intervals
from modelerr_ros.core.solver import tolerance_estimate
from modelerr_ros.examples import f16
import numpy as np
import pytest

ONSET = 250.0
AFTER_ALARM_S = 30.0
DAMAGED_SEEDS = (7201, 7202, 7203)
HEALTHY_SEEDS = (7211, 7212, 7213)
# (name, damage factors, isolated entries, entries whose size is checked)
CASES = [
    ('elevator-10', {'M_de': 0.9}, {'M_de'}, ('M_de',)),
    ('elevator-20', {'M_de': 0.8}, {'M_de'}, ('M_de',)),
    ('elevator-30', {'M_de': 0.7}, {'M_de'}, ('M_de',)),
    ('pitch-damping-40', {'M_q': 0.6}, {'M_q'}, ('M_q',)),
    ('lift-slope', {'Z_alpha': 0.8, 'M_alpha': 0.74}, {'Z_alpha', 'M_alpha'}, ()),
]
# the size: within 10 points (of |nominal|) of the true change, as required
SIZE_ATOL = 0.10


@pytest.fixture(scope='module')
def est(f16_observer_estimate):
    return f16_observer_estimate


def damaged(seed, factors):
    dmg = [f16.Damage(name, factor, ONSET) for name, factor in factors.items()]
    return f16.simulate(duration=500.0, seed=seed, noise=True, damage=dmg)[0]


@pytest.mark.parametrize('seed', DAMAGED_SEEDS, ids=[f'seed{s}' for s in DAMAGED_SEEDS])
@pytest.mark.parametrize('name,factors,expected,sized', CASES, ids=[c[0] for c in CASES])
def test_damage_isolated_and_sized_30_s_after_the_alarm(est, seed, name, factors, expected,
                                                        sized):
    rec = damaged(seed, factors)
    alarm = intervals(est, rec).first_alarm
    assert alarm is not None and alarm >= ONSET, (name, seed, alarm)
    d = diagnose(est, cut(rec, alarm + AFTER_ALARM_S))     # the onset found by the search
    assert d.alarm_s == alarm and d.onset_s <= alarm
    assert set(d.isolated) == expected, d.verdict
    for entry in sized:
        p = est.parameters[est.model.entry_names.index(entry)]
        true = (factors[entry] - 1.0) * p.nominal / abs(p.nominal)
        got = d.entry(entry)
        assert got.change_rel == pytest.approx(true, abs=SIZE_ATOL), d.verdict
        assert got.outside_tolerance
        assert got.ci[0] <= got.value <= got.ci[1]


@pytest.mark.parametrize('seed', HEALTHY_SEEDS, ids=[f'seed{s}' for s in HEALTHY_SEEDS])
def test_healthy_flight_with_forced_onset_isolates_nothing(est, seed):
    rec = f16.simulate(duration=500.0, seed=seed, noise=True)[0]
    assert intervals(est, rec).first_alarm is None
    d = diagnose(est, rec, onset=ONSET)
    assert d.isolated == () and d.verdict == VERDICT_NONE
    assert d.alarm_s is None and not d.onset_estimated


def test_gauss_newton_jacobian_equals_finite_differences(est):
    """The sensitivities of the fit (the predictor's, gain fixed) against central differences."""
    rec = damaged(7201, {'M_de': 0.8})
    x, e = healthy_run(est, rec)
    p0 = int(round(ONSET / est.model.dt))
    win = _Window(est, rec, p0, p0 + 200, x[p0], np.ones(est.model.m))
    nominal = np.abs(est.model.nominal_values)
    at = 0.1 * nominal * np.array([1, -1, 1, -1, 1, -1, 1])   # away from the healthy model
    S, e0 = win.run(at)
    for q in range(est.model.Q):
        h = 1e-6 * nominal[q]
        up, down = at.copy(), at.copy()
        up[q] += h
        down[q] -= h
        # the residual is y - yhat: its derivative is -S
        fd = -(win.run(up)[1] - win.run(down)[1]) / (2 * h)
        # central differences of a smooth map: truncation and rounding far below 1e-5 of the
        # largest sensitivity
        scale = np.abs(S[:, :, q]).max()
        np.testing.assert_allclose(S[:, :, q], fd, rtol=0, atol=1e-5 * scale,
                                   err_msg=est.model.entry_names[q])


def collinear_case():
    """One state, y = c x, x+ = a x + b u: from a zero state a change of b and of c look alike."""
    model = model_from_dict({
        'name': 'one_state', 'dt': 0.1, 'time_domain': 'discrete',
        'states': ['x'], 'inputs': ['u'], 'outputs': ['y'],
        'A': [[0.9]], 'B': [[0.5]], 'C': [[2.0]], 'noise': {'y': 0.003},
        'uncertain': [{'name': 'b', 'matrix': 'B', 'row': 'x', 'col': 'u'},
                      {'name': 'c', 'matrix': 'C', 'row': 'y', 'col': 'x'}]})
    rng = np.random.default_rng(7221)
    N = 2000
    u = np.repeat(rng.choice([-1.0, 1.0], N // 20), 20)[:, None]
    u[800:1000] = 0.0       # the state has decayed at the onset (100 s): nothing tells b from c
    x = np.zeros(N)
    for p in range(N - 1):
        x[p + 1] = 0.9 * x[p] + (0.5 if p < 1000 else 0.35) * u[p, 0]
    y = 2.0 * x[:, None] + 0.001 * rng.standard_normal((N, 1))
    rec = make_record(model, np.arange(N) * 0.1, u, y, name='collinear')
    return tolerance_estimate(model, np.array([0.01, 0.02])), rec


def test_collinear_entries_are_not_isolable_and_named():
    est, rec = collinear_case()
    d = diagnose(est, rec, onset=100.0)
    assert d.isolated == ()
    assert d.verdict.startswith(VERDICT_NOT_ISOLABLE), d.verdict
    assert 'b, c' in d.verdict and 'b/c 1.000' in d.verdict
    # each alone explains the change: both single-entry fits move out of their tolerance
    assert d.entry('b').outside_tolerance and d.entry('c').outside_tolerance


def test_to_dict_has_exactly_the_documented_keys(est):
    rec = damaged(7202, {'M_de': 0.8})
    d = diagnose(est, rec, onset=ONSET, span=40.0)
    out = json.loads(json.dumps(d.to_dict(), allow_nan=False))
    assert set(out) == {'onset_s', 'alarm_s', 'isolated', 'kind', 'fault', 'entries',
                        'verdict'}
    assert [e['name'] for e in out['entries']] == list(est.model.entry_names)
    for e in out['entries']:
        assert set(e) == {'name', 'healthy', 'value', 'ci', 'change_rel', 'outside_tolerance'}
        assert len(e['ci']) == 2
    assert out['isolated'] == ['M_de'] and out['onset_s'] == ONSET
    assert out['kind'] == 'entry' and out['fault'] is None
    assert d.end_s == pytest.approx(ONSET + 40.0)


@pytest.mark.parametrize('kw,match', [
    ({'onset': -1.0}, r'before the start of record'),
    ({'onset': 600.0}, r'after the end of record'),
    ({'onset': 40.0}, r'within the settling of the observer'),
    ({'onset': 495.0}, r'has 5.2 s after the onset 495 s to fit, the diagnosis needs 10 s: '
                       r'give 4.8 s more flight'),
    ({'onset': ONSET, 'span': 3.0}, r'give --span 10 or more'),
    ({'onset': math.nan}, r'give a finite time'),
], ids=['before-start', 'after-end', 'in-settling', 'too-little-data', 'span-too-short',
        'nan'])
def test_bad_onsets_refused(est, kw, match):
    rec = f16.simulate(duration=500.0, seed=7211, noise=True)[0]
    with pytest.raises(DataError, match=match):
        diagnose(est, rec, **kw)


def test_no_alarm_and_no_onset_refused(est):
    rec = f16.simulate(duration=500.0, seed=7212, noise=True)[0]
    with pytest.raises(DataError, match=r'raises no alarm with this estimate: give the onset'):
        diagnose(est, rec)


# ---------------------------------------------------------------- command line
@pytest.fixture(scope='module')
def files(est, tmp_path_factory):
    d = tmp_path_factory.mktemp('diagnose')
    est.save(d / 'est.json')
    shutil.copy(f16_config('f16_observer.yaml'), d / 'model.yaml')
    shutil.copy(f16_config('f16_longitudinal.yaml'), d / 'other.yaml')
    model = f16.f16_observer_model()
    rec = damaged(7203, {'M_q': 0.6})
    write_record_csv(d / 'damaged.csv', model, cut(rec, 320.0))
    write_record_csv(d / 'healthy.csv', model,
                     f16.simulate(duration=300.0, seed=7213, noise=True)[0])
    return d


def f16_config(name):
    return Path(__file__).resolve().parents[1] / 'config' / name


def test_cli_writes_the_core_diagnosis(est, files, capsys, tmp_path):
    out = tmp_path / 'diag.json'
    argv = ['diagnose', str(files / 'model.yaml'), str(files / 'est.json'),
            str(files / 'damaged.csv'), '--onset', '250', '-o', str(out)]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert 'verdict: M_q' in text and '* M_q' in text
    rec = read_csv(files / 'damaged.csv', f16.f16_observer_model())
    assert json.loads(out.read_text()) == json.loads(json.dumps(
        diagnose(est, rec, onset=ONSET).to_dict()))


def test_cli_writes_the_diagnosis_even_when_the_pipe_closes(files, tmp_path):
    """`modelerr diagnose ... -o d.json | head -1`: the file is written before any line."""
    import subprocess
    import sys

    out = tmp_path / 'diag.json'
    exe = [sys.executable, '-m', 'modelerr_ros.cli', 'diagnose', str(files / 'model.yaml'),
           str(files / 'est.json'), str(files / 'damaged.csv'), '--onset', '250', '-o',
           str(out)]
    p = subprocess.Popen(exe, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.readline()
    p.stdout.close()                       # as head does after its line
    assert p.wait(timeout=120) in (0, 141)
    assert json.loads(out.read_text())['isolated'] == ['M_q']


@pytest.mark.parametrize('extra,data,match', [
    (['--onset', '-3'], 'damaged.csv', r'onset -3 s is before the start of record'),
    (['--onset', '400'], 'damaged.csv', r'onset 400 s is after the end of record'),
    ([], 'healthy.csv', r'raises no alarm with this estimate: give the onset \(--onset'),
    (['--onset', '312'], 'damaged.csv',
     r'has 8.2 s after the onset 312 s to fit, the diagnosis needs 10 s: give 1.8 s more'),
    (['--onset', '250', '--span', '0'], 'damaged.csv', r'--span 0.0: give a positive number'),
    (['--onset', 'inf'], 'damaged.csv', r'--onset inf: give a finite time'),
    (['--model-of', 'other'], 'damaged.csv',
     r'estimate was made for model .f16_longitudinal_observer., not for'),
], ids=['onset-before-record', 'onset-after-end', 'no-alarm-no-onset', 'too-little-data',
        'zero-span', 'infinite-onset', 'estimate-of-another-model'])
def test_cli_bad_input_exit_2_one_line(files, capsys, tmp_path, extra, data, match):
    model = files / 'model.yaml'
    if extra[:1] == ['--model-of']:
        model, extra = files / f'{extra[1]}.yaml', []
    out = tmp_path / 'diag.json'
    argv = ['diagnose', str(model), str(files / 'est.json'), str(files / data), *extra,
            '-o', str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err
    assert re.search(match, err), err
    assert not out.exists()


def test_validate_faulty_has_the_diagnosis_columns(files, capsys):
    argv = ['validate', str(files / 'model.yaml'), str(files / 'est.json'), '--faulty',
            f'{files / "damaged.csv"}@250', str(files / 'healthy.csv')]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    header = next(line for line in text.splitlines()
                  if line.split()[:3] == ['record', 'onset', 's'])
    assert header.split()[-2:] == ['isolated', 'change']
    row = next(line for line in text.splitlines() if line.startswith('damaged '))
    assert row.split()[-2] == 'M_q' and row.split()[-1].endswith('%')
    # a record without a diagnosis says why, below the table
    assert '  healthy: no diagnosis: record' in text and 'FILE@ONSET' in text
    assert '  damaged:' not in text


# (id, alarmed, pre-onset mean square, rss, removed, expected): 1000 rows after the onset
# and 1000 before, no time correlation (factor 1); F(0.99; 1000, 1000) = 1.159
DOMINANCE = [
    # gusts before and after: the change removes 1100 of 3000, more than half of the 2000
    # in excess of the pre-onset level, less than half of the whole
    ('half-of-excess', True, 1.0, 3000.0, 1100.0, True),
    ('less-than-half-of-excess', True, 1.0, 3000.0, 900.0, False),
    # the residual after the onset no larger than before (within the F test): no change
    ('not-significant', True, 1.0, 1100.0, 600.0, False),
    # no alarm (an onset given on a record the monitor passed): half of the whole residual
    ('no-alarm-whole', False, 1.0, 3000.0, 1100.0, False),
    ('no-alarm-whole-met', False, 1.0, 3000.0, 1600.0, True),
    # no samples before the onset: half of the whole residual
    ('no-reference', True, float('nan'), 3000.0, 1100.0, False),
]


@pytest.mark.parametrize('what, alarmed, ref_ms, rss, removed, expected', DOMINANCE,
                         ids=[c[0] for c in DOMINANCE])
def test_a_change_must_explain_the_residual_beyond_the_pre_onset_level(
        what, alarmed, ref_ms, rss, removed, expected):
    from types import SimpleNamespace

    from modelerr_ros.core.diagnose import _dominates
    from scipy.stats import f as f_dist

    assert f_dist.ppf(0.99, 1000, 1000) == pytest.approx(1.159, abs=1e-3)  # the table's F
    win = SimpleNamespace(ref_ms=ref_ms, ref_rows=1000 if ref_ms == ref_ms else 0)
    assert _dominates(removed, rss, 1000, 1.0, win, alarmed) is expected
