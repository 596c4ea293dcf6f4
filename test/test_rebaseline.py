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
Monitoring after damage: the monitor on the damaged model from an accepted diagnosis on.

The estimate is that of ``test_diagnose`` (the five training flights of the F-16 comparison,
the observer model, leave-one-flight-out margin). The flights (seeds 7301-7303, no other test
uses them) are 600 s with two successive failures: elevator effectiveness M_de -30 % at 200 s,
then pitch damping M_q -40 % at 400 s. Each failure is diagnosed 30 s after its alarm, the
diagnosis accepted, and the monitor re-run from its onset on the damaged model.
"""

from dataclasses import replace
import json
import re

from conftest import cut
from modelerr_ros import cli
from modelerr_ros.core.diagnose import (apply_diagnosis, diagnose, diagnose_after,
                                        diagnosis_from_dict, rebaselined_intervals, replay)
from modelerr_ros.core.errors import DataError
from modelerr_ros.core.records import read_csv, write_record_csv
from modelerr_ros.core.rmi import intervals
from modelerr_ros.examples import f16
import numpy as np
import pytest

FIRST, SECOND = 200.0, 400.0
FACTORS = {'M_de': 0.7, 'M_q': 0.6}
SEEDS = (7301, 7302, 7303)
AFTER_ALARM_S = 30.0
# the size: within 10 points (of |nominal|) of the true change, as for a single failure
SIZE_ATOL = 0.10


@pytest.fixture(scope='module')
def est(f16_observer_estimate):
    return f16_observer_estimate


def two_failures(seed, duration=600.0):
    dmg = [f16.Damage('M_de', FACTORS['M_de'], FIRST), f16.Damage('M_q', FACTORS['M_q'], SECOND)]
    return f16.simulate(duration=duration, seed=seed, noise=True, damage=dmg)[0]


def true_change(est, name):
    p = est.parameters[est.model.entry_names.index(name)]
    return (FACTORS[name] - 1.0) * p.nominal / abs(p.nominal)


@pytest.mark.parametrize('seed', SEEDS, ids=[f'seed{s}' for s in SEEDS])
def test_two_successive_failures_detected_and_named_no_alarm_between(est, seed):
    rec = two_failures(seed)
    first = intervals(est, rec).first_alarm
    assert first is not None and FIRST <= first <= FIRST + 30.0
    d1 = diagnose(est, cut(rec, first + AFTER_ALARM_S))
    assert d1.isolated == ('M_de',), d1.verdict
    assert d1.entry('M_de').change_rel == pytest.approx(true_change(est, 'M_de'), abs=SIZE_ATOL)
    # the damaged model explains the data until the second failure: no alarm in between
    iv1 = rebaselined_intervals(est, rec, [d1])
    between = (iv1.time >= d1.onset_s) & (iv1.time < SECOND)
    assert not iv1.alarm[between].any()
    second = iv1.first_alarm
    assert second is not None and SECOND <= second <= SECOND + 30.0
    d2 = diagnose_after(est, cut(rec, second + AFTER_ALARM_S), [d1])
    assert d2.isolated == ('M_q',), d2.verdict
    assert d2.alarm_s == second and d1.onset_s < d2.onset_s <= second
    assert d2.entry('M_q').change_rel == pytest.approx(true_change(est, 'M_q'), abs=SIZE_ATOL)
    # the second change keeps the first: the healthy values of d2 are the damaged model's
    assert d2.entry('M_de').healthy == pytest.approx(d1.entry('M_de').value, rel=1e-12)
    # both accepted: the record from its start raises no alarm at all
    iv2 = rebaselined_intervals(est, rec, [d1, d2])
    assert iv2.alarm_episodes == 0 and iv2.time.size == rec.N
    # without rebaselining the healthy monitor keeps alarming long after the first failure
    assert intervals(est, rec).alarm[(rec.time > first + 60) & (rec.time < SECOND)].any()


def test_before_the_onset_the_rebaselined_monitor_is_the_healthy_one(est):
    rec = two_failures(7301)
    d1 = diagnose(est, cut(rec, intervals(est, rec).first_alarm + AFTER_ALARM_S))
    a, b = intervals(est, rec), rebaselined_intervals(est, rec, [d1])
    before = rec.time < d1.onset_s
    for f in ('nominal', 'lower', 'upper'):
        # the streaming monitor against the batch intervals: the same arithmetic in another
        # order, rounding only
        np.testing.assert_allclose(getattr(a, f)[before], getattr(b, f)[before], rtol=1e-9,
                                   atol=1e-12, err_msg=f)
    np.testing.assert_array_equal(a.alarm[before], b.alarm[before])
    # after the onset: the predictor carries on from the healthy state (no jump at the onset)
    p = int(np.flatnonzero(~before)[0])
    step = np.abs(b.nominal[p] - b.nominal[p - 1])
    typical = np.median(np.abs(np.diff(a.nominal[:p], axis=0)), axis=0)
    assert np.all(step <= 20 * typical + 1e-9), (step, typical)


def test_apply_diagnosis_shifts_the_isolated_entry_only(est):
    rec = two_failures(7302)
    d1 = diagnose(est, cut(rec, intervals(est, rec).first_alarm + AFTER_ALARM_S))
    new = apply_diagnosis(est, d1)
    names = est.model.entry_names
    for q, (p, n) in enumerate(zip(est.parameters, new.parameters)):
        assert n.nominal == p.nominal and n.tolerance == p.tolerance
        want = d1.entry('M_de').value if names[q] == 'M_de' else p.corrected
        # a correction plus a difference: rounding of the last digit
        assert n.corrected == pytest.approx(want, rel=1e-12, abs=1e-15), names[q]
        e = est.model.uncertain[q]
        assert new.model.matrix(e.matrix)[e.row, e.col] == pytest.approx(want, rel=1e-12)
    assert new.margin == est.margin and np.array_equal(new.noise, est.noise)
    assert new.extra['rebaselined'][0]['onset_s'] == d1.onset_s
    assert set(new.extra['rebaselined'][0]['changes']) == {'M_de'}
    # the estimate still checks against the model file (the nominal values are kept)
    new.check_model(f16.f16_observer_model())


@pytest.fixture(scope='module')
def healthy_diag(est):
    rec = f16.simulate(duration=300.0, seed=7304, noise=True)[0]
    return diagnose(est, rec, onset=200.0)


def test_bad_rebaselines_refused(est, healthy_diag):
    rec = two_failures(7303)
    d1 = diagnose(est, cut(rec, intervals(est, rec).first_alarm + AFTER_ALARM_S))
    with pytest.raises(DataError, match=r'isolates no entry \(.*\): there is no change to apply'):
        apply_diagnosis(est, healthy_diag)
    with pytest.raises(DataError, match=r'was made with another estimate: entry .M_de. is '
                                        r'healthy at'):
        apply_diagnosis(apply_diagnosis(est, d1), d1)
    with pytest.raises(DataError, match=r'not after the one before'):
        replay(est, rec, [d1, d1])
    with pytest.raises(DataError, match=r'outside record'):
        replay(est, cut(rec, 150.0), [d1])
    with pytest.raises(DataError, match=r"is not a diagnosis.*key 'entries' is missing"):
        diagnosis_from_dict({'onset_s': 1.0})
    # a value the damaged model cannot take: too large, or a predictor that diverges
    q = est.model.entry_names.index('M_de')
    entries = list(d1.entries)
    entries[q] = replace(entries[q], value=1e300)
    with pytest.raises(DataError, match=r"entry 'M_de' value 1e\+300 is not a finite number "
                                        r'within 1e\+12'):
        apply_diagnosis(est, replace(d1, entries=tuple(entries)))
    # pitch damping turned into a strong anti-damping: the kept gain cannot hold the predictor
    entries = list(d1.entries)
    m = est.model.entry_names.index('M_q')
    entries[m] = replace(entries[m], value=1e3)
    with pytest.raises(DataError, match=r'the damaged model is unusable \(.*spectral radius'):
        apply_diagnosis(est, replace(d1, isolated=('M_q',), entries=tuple(entries)))


def test_diagnosis_json_round_trip_applies_the_same(est):
    rec = two_failures(7301)
    d1 = diagnose(est, cut(rec, intervals(est, rec).first_alarm + AFTER_ALARM_S))
    back = diagnosis_from_dict(json.loads(json.dumps(d1.to_dict())))
    assert back.isolated == d1.isolated and back.onset_s == d1.onset_s
    a, b = apply_diagnosis(est, d1), apply_diagnosis(est, back)
    assert np.array_equal(a.corrections, b.corrections)


# ---------------------------------------------------------------- command line
@pytest.fixture(scope='module')
def files(est, tmp_path_factory):
    from pathlib import Path
    import shutil

    d = tmp_path_factory.mktemp('rebaseline')
    est.save(d / 'est.json')
    shutil.copy(Path(__file__).resolve().parents[1] / 'config' / 'f16_observer.yaml',
                d / 'model.yaml')
    write_record_csv(d / 'flight.csv', est.model, two_failures(7302, duration=460.0))
    return d


def test_cli_replays_two_failures(files, capsys):
    """diagnose, then diagnose --rebaseline, then monitor --rebaseline twice: no alarm left."""
    model, est_file, data = (str(files / n) for n in ('model.yaml', 'est.json', 'flight.csv'))
    assert cli.main(['diagnose', model, est_file, data, '--span', '40', '-o',
                     str(files / 'd1.json')]) == 0
    d1 = json.loads((files / 'd1.json').read_text())
    assert d1['isolated'] == ['M_de']
    assert cli.main(['monitor', model, est_file, data, '--rebaseline', str(files / 'd1.json'),
                     '-o', str(files / 'iv1.csv')]) == 0
    out = capsys.readouterr().out
    first = float(re.search(r'first alarm: ([0-9.]+) s', out).group(1))
    assert SECOND <= first <= SECOND + 30.0
    assert cli.main(['diagnose', model, est_file, data, '--rebaseline', str(files / 'd1.json'),
                     '-o', str(files / 'd2.json')]) == 0
    d2 = json.loads((files / 'd2.json').read_text())
    assert d2['isolated'] == ['M_q'] and d2['alarm_s'] == first
    capsys.readouterr()
    assert cli.main(['monitor', model, est_file, data, '--rebaseline', str(files / 'd1.json'),
                     '--rebaseline', str(files / 'd2.json'), '-o', str(files / 'iv2.csv')]) == 0
    assert 'in 0 episode(s)' in capsys.readouterr().out
    iv = np.genfromtxt(files / 'iv2.csv', delimiter=',', names=True)
    assert iv['alarm'].sum() == 0


@pytest.mark.parametrize('name,text,match', [
    ('missing.json', None, r"--rebaseline .*missing.json'?: cannot read it"),
    ('bad.json', '{not json', r"--rebaseline .*bad.json'? is not JSON"),
    ('partial.json', '{"onset_s": 3}', r"partial.json'? is not a diagnosis .*key 'entries' is "
     'missing'),
], ids=['missing-file', 'not-json', 'not-a-diagnosis'])
def test_cli_bad_rebaseline_exit_2_one_line(files, capsys, name, text, match):
    path = files / name
    if text is not None:
        path.write_text(text)
    argv = ['monitor', str(files / 'model.yaml'), str(files / 'est.json'),
            str(files / 'flight.csv'), '--rebaseline', str(path), '-o', str(files / 'x.csv')]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err
    assert re.search(match, err), err
    assert not (files / 'x.csv').exists()


@pytest.fixture(scope='module')
def diagnosis_text(files):
    """Return a diagnosis of the flight's first failure, as modelerr diagnose -o writes it."""
    out = files / 'd_edit_base.json'
    assert cli.main(['diagnose', str(files / 'model.yaml'), str(files / 'est.json'),
                     str(files / 'flight.csv'), '--span', '40', '-o', str(out)]) == 0
    return out.read_text()


def _edit(text, fn):
    d = json.loads(text)
    fn(d)
    return json.dumps(d)


@pytest.mark.parametrize('edit,match', [
    (lambda t: t[:-2] + ', "onset_s": 10.0\n}', r"key 'onset_s' appears twice in one object"),
    (lambda t: _edit(t, lambda d: d.update(onset_s='5e2')),
     r"onset_s = '5e2' is not a finite number"),
    (lambda t: _edit(t, lambda d: d['entries'][0].update(value='1')),
     r"value = '1' is not a finite number"),
    (lambda t: _edit(t, lambda d: d.update(isolated='M_de')), r'isolated must be a list of names'),
    (lambda t: _edit(t, lambda d: d.update(isolated=['ZZZ'])),
     r"isolated names \['ZZZ'\], which are not among its entries"),
], ids=['duplicate-key', 'onset-text', 'value-text', 'isolated-string', 'isolated-unknown'])
def test_an_edited_diagnosis_is_refused(files, diagnosis_text, capsys, tmp_path, edit, match):
    """A diagnosis changed by hand is refused, never applied with the last key or a guess."""
    path = tmp_path / 'd.json'
    path.write_text(edit(diagnosis_text))
    argv = ['monitor', str(files / 'model.yaml'), str(files / 'est.json'),
            str(files / 'flight.csv'), '--rebaseline', str(path), '-o', str(tmp_path / 'x.csv')]
    capsys.readouterr()
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err, err
    assert re.search(match, err), err
    assert not (tmp_path / 'x.csv').exists()


def test_read_back_record_rebaselines_like_the_core(est, files):
    rec = read_csv(files / 'flight.csv', est.model)
    d1 = diagnosis_from_dict(json.loads((files / 'd1.json').read_text()))
    assert rebaselined_intervals(est, rec, [d1]).first_alarm >= SECOND
