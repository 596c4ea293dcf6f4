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

"""``estimate --cross-validate N --false-alarm-risk ALPHA``: the margin set for a stated risk."""

import argparse
import json
import math
from pathlib import Path
import re

from modelerr_ros import cli
from modelerr_ros.core.errors import EstimateError
from modelerr_ros.core.estimate import Estimate
from modelerr_ros.core.model import load_model
from modelerr_ros.core.records import read_csv
from modelerr_ros.core.risk import EXPONENTIAL_TAIL, false_alarm_risk, ORDER_STATISTIC
from modelerr_ros.core.validate import cross_validate, left_out_scores
import pytest

REPO = Path(__file__).resolve().parents[1]
OBS_MODEL = str(REPO / 'config' / 'f16_observer.yaml')
# a 5-sigma allowance, the setting whose left-out scores exceed 1 (a margin above 1 to set)
NOISE5 = 'theta=1e-3,q=1.5e-3,alpha=2.5e-3'
SEEDS = (31, 32, 33, 34, 35)


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp('fa')
    for s in SEEDS:
        assert cli.main(['simulate', 'f16', '--noise', '--seed', str(s), '--duration', '300',
                         '-o', str(d / f'f{s}.csv')]) == 0
    return d, [str(d / f'f{s}.csv') for s in SEEDS]


def run(argv, capsys):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize('alpha, extrapolated', [(None, True), (0.2, False)],
                         ids=['default-0.05-extrapolated', '0.2-order-statistic'])
def test_margin_set_for_the_risk_and_stored(flights, tmp_path, capsys, alpha, extrapolated):
    d, files = flights
    out_file = tmp_path / 'est.json'
    argv = ['estimate', OBS_MODEL, *files, '-o', str(out_file), '--cross-validate', '5',
            '--noise', NOISE5]
    if alpha is not None:
        argv += ['--false-alarm-risk', str(alpha)]
    code, out, err = run(argv, capsys)
    assert code == 0, err
    # the same numbers from the library: the left-out scores and the rule
    model = load_model(OBS_MODEL)
    from modelerr_ros.cli import _parse_noise
    model = model.with_noise(_parse_noise([NOISE5]))
    recs = [read_csv(f, model) for f in files]
    scores = left_out_scores(model, recs, None, 3, 5)
    want = false_alarm_risk(scores, 0.05 if alpha is None else alpha,
                            hours=[r.N * model.dt / 3600 for r in recs])
    worst, _ = cross_validate(model, recs, None, 3, 5)
    d = json.loads(out_file.read_text())
    fa = d['false_alarm']
    assert set(fa) == {'per_record', 'per_hour', 'records', 'method', 'extrapolated', 'over'}
    assert fa['over'] == 'records' and d['k'] == 3     # one left-out score per record, at -k
    assert fa['records'] == 5 and fa['extrapolated'] is extrapolated and d['margin'] > 1.0
    assert fa['method'] == (EXPONENTIAL_TAIL if extrapolated else ORDER_STATISTIC)
    assert d['margin'] == pytest.approx(want.margin, rel=1e-12)   # same arithmetic, same order
    assert fa['per_record'] == pytest.approx(want.per_record, rel=1e-15)
    # per hour: the per-record risk over the mean record duration (300 s records)
    assert fa['per_hour'] == pytest.approx(fa['per_record'] / (1501 * 0.2 / 3600), rel=1e-12)
    assert 'a new flight like these alarms with probability <= 0.17 (5 records; ' in out
    if extrapolated:
        assert '19 needed for 0.05)' in out and 'EXTRAPOLATED to 0.05 per record' in out
        assert d['margin'] >= worst          # the tail model never goes below the largest score
    else:
        assert '4 needed for 0.2)' in out and 'EXTRAPOLATED' not in out
        assert d['margin'] == pytest.approx(worst, rel=1e-12)   # k = 5 of 5: the largest
    est = Estimate.load(out_file)
    assert est.false_alarm is not None and est.false_alarm.margin == est.margin
    assert est.false_alarm.extrapolated is extrapolated
    # another margin drops the stated risk: it belonged to the margin it was stated for
    assert est.with_margin(est.margin * 2).false_alarm is None
    assert est.with_margin(est.margin).false_alarm == est.false_alarm


def test_estimate_without_cross_validation_states_no_risk(flights, tmp_path, capsys):
    d, files = flights
    code, out, err = run(['estimate', OBS_MODEL, *files[:2], '-o', str(tmp_path / 'e.json')],
                         capsys)
    assert code == 0, err
    assert 'false_alarm' not in json.loads((tmp_path / 'e.json').read_text())
    assert 'probability' not in out


@pytest.mark.parametrize('extra, match', [
    (['--cross-validate', '2', '--false-alarm-risk', '0'], r'--false-alarm-risk must be >= '
     r'1e-06 and < 1'),
    (['--cross-validate', '2', '--false-alarm-risk', '1'], r'--false-alarm-risk must be >= '),
    (['--cross-validate', '2', '--false-alarm-risk', '1e-300'],
     r'--false-alarm-risk must be >= 1e-06 and < 1.*\(got 1e-300\)'),
    (['--cross-validate', '2', '--false-alarm-risk', '1.5'], r'--false-alarm-risk must be'),
    (['--cross-validate', '2', '--false-alarm-risk', '-0.1'], r'--false-alarm-risk must be'),
    (['--cross-validate', '2', '--false-alarm-risk', 'nan'], r'--false-alarm-risk must be'),
    (['--false-alarm-risk', '0.05'], r'--false-alarm-risk needs --cross-validate N'),
    (['--calibrate', 'HELD', '--false-alarm-risk', '0.05'],
     r'--false-alarm-risk needs --cross-validate N'),
], ids=['zero', 'one', 'tiny', 'above-one', 'negative', 'nan', 'no-cross-validate',
        'with-calibrate'])
def test_bad_risk_option_exit_2_one_line(flights, tmp_path, capsys, extra, match):
    d, files = flights
    extra = [files[2] if e == 'HELD' else e for e in extra]
    code, out, err = run(['estimate', OBS_MODEL, *files[:2], '-o', str(tmp_path / 'e.json'),
                          *extra], capsys)
    assert code == 2
    assert err.count('\n') == 1 and 'Traceback' not in err
    import re
    assert re.search(match, err), err
    assert not (tmp_path / 'e.json').exists()


def test_one_record_exit_2_naming_the_options(flights, tmp_path, capsys):
    d, files = flights
    code, out, err = run(['estimate', OBS_MODEL, files[0], '-o', str(tmp_path / 'e.json'),
                          '--cross-validate', '2', '--false-alarm-risk', '0.1'], capsys)
    assert code == 2 and err.count('\n') == 1
    assert 'at least 2 training records (--cross-validate, --false-alarm-risk)' in err


def test_records_sharing_a_source_warned(capsys):
    est = argparse.Namespace()      # only what _with_risk reads: the model's dt, with_false_alarm
    est.model = argparse.Namespace(dt=0.2)
    est.with_false_alarm = lambda risk: risk
    args = argparse.Namespace(false_alarm_risk=0.2, cross_validate=4, k=3)
    recs = [('a#0', 100, 'bag1'), ('a#1', 100, 'bag1'), ('b', 100, 'b.csv'), ('c', 100, 'c.csv')]
    cli._with_risk(est, recs, [1.1, 1.2, 1.3, 1.0], args)
    err = capsys.readouterr().err
    assert err.count('\n') == 1
    assert 'records a#0, a#1 come from one source, bag1' in err
    assert 'not independent flights' in err
    cli._with_risk(est, [(n, 100, n) for n, _, _ in recs], [1.1, 1.2, 1.3, 1.0], args)
    assert capsys.readouterr().err == ''


def _edit(src, fn, dst):
    d = json.loads(Path(src).read_text())
    fn(d)
    Path(dst).write_text(json.dumps(d))
    return dst


@pytest.fixture(scope='module')
def stated(flights, tmp_path_factory):
    d, files = flights
    out = tmp_path_factory.mktemp('st') / 'est.json'
    assert cli.main(['estimate', OBS_MODEL, *files, '-o', str(out), '--cross-validate',
                     '5']) == 0
    return out


def _set(key, value):
    def fn(d):
        d['false_alarm'][key] = value
    return fn


def _drop(key):
    def fn(d):
        d['false_alarm'].pop(key)
    return fn


@pytest.mark.parametrize('fn, match', [
    (_set('per_record', '0.05'), r'false_alarm\.per_record = .* is not a number'),
    (_set('per_record', 0.0), r'false_alarm\.per_record 0\.0 must be in \(0, 1\)'),
    (_set('per_record', 1.5), r'must be in \(0, 1\)'),
    (_set('per_hour', -1.0), r'false_alarm\.per_hour -1\.0 must be > 0'),
    (_set('per_hour', True), r'false_alarm\.per_hour = True is not a number'),
    (_set('records', 5.0), r'false_alarm\.records = 5\.0 is not a whole number'),
    (_set('records', 1), r'false_alarm\.records 1 must be at least 2'),
    (_set('method', 'guess'), r"false_alarm\.method 'guess' must be"),
    (_set('extrapolated', False), r'false_alarm\.extrapolated False must be true'),
    (_set('extrapolated', 'true'), r"false_alarm\.extrapolated 'true' must be true"),
    (_set('extra', 1), r'false_alarm must be an object with exactly'),
    (_drop('method'), r'false_alarm must be an object with exactly'),
    (lambda d: d.update(false_alarm=[0.05]), r'false_alarm must be an object'),
], ids=['per-record-text', 'per-record-zero', 'per-record-above-one', 'per-hour-negative',
        'per-hour-bool', 'records-float', 'records-one', 'method-unknown',
        'extrapolated-mismatch', 'extrapolated-text', 'unknown-key', 'missing-key', 'list'])
def test_false_alarm_read_back_strictly(stated, tmp_path, fn, match):
    bad = _edit(stated, fn, tmp_path / 'bad.json')
    with pytest.raises(EstimateError, match=match):
        Estimate.load(bad)


def test_older_estimate_without_false_alarm_loads(stated, tmp_path):
    old = _edit(stated, lambda d: d.pop('false_alarm'), tmp_path / 'old.json')
    est = Estimate.load(old)
    assert est.false_alarm is None and math.isfinite(est.margin)
    # and round-trips without inventing one
    assert 'false_alarm' not in est.to_dict()
    fresh = Estimate.load(stated)
    assert Estimate.from_dict(fresh.to_dict()).false_alarm == fresh.false_alarm


@pytest.fixture(scope='module')
def damaged(flights):
    d, _ = flights
    path = d / 'damaged.csv'
    assert cli.main(['simulate', 'f16', '--noise', '--seed', '36', '--duration', '300',
                     '--damage', 'M_de=0.5@150', '-o', str(path)]) == 0
    return path


def test_alarm_in_progress_at_the_onset_is_a_pre_onset_alarm_not_delay_0(stated, damaged,
                                                                         capsys):
    from modelerr_ros.core.rmi import intervals
    from modelerr_ros.core.validate import validate_record

    est = Estimate.load(stated)
    rec = read_csv(str(damaged), est.model)
    iv = intervals(est, rec)
    # a declared onset inside an alarm episode that began before it (the damage is earlier)
    inside = [p for p in range(1, rec.N) if iv.alarm[p] and iv.alarm[p - 1] and rec.time[p] > 150]
    assert inside, 'the 50 % loss must raise an alarm on this flight'
    onset = float(rec.time[inside[0]])
    v = validate_record(est, rec, onset=onset)
    assert v.pre_onset > 0
    assert v.delay is None or v.delay > 0      # never "detected, delay 0"
    code = cli.main(['validate', OBS_MODEL, str(stated), '--faulty', f'{damaged}@{onset:g}'])
    out = capsys.readouterr().out
    assert code == 0
    row = next(line for line in out.splitlines() if line.startswith('damaged '))
    assert 'pre-onset alarm' in row and ' 0 ' not in row.split('alarm')[-1][:12]
    assert 'pre-onset alarms: 1 of 1 faulty record(s) (damaged)' in out
    # the real onset: a detection, no pre-onset alarm
    v = validate_record(est, rec, onset=150.0)
    assert v.pre_onset == 0 and v.detected


def test_validate_prints_the_healthy_alarm_rate_beside_the_stated_risk(stated, flights, damaged,
                                                                       tmp_path, capsys):
    from modelerr_ros.core.risk import clopper_pearson

    d, files = flights
    # held-out healthy flights: two new ones, and the damaged one given as healthy (it alarms)
    new = []
    for s in (37, 38):
        path = tmp_path / f'h{s}.csv'
        assert cli.main(['simulate', 'f16', '--noise', '--seed', str(s), '--duration', '300',
                         '-o', str(path)]) == 0
        new.append(str(path))
    capsys.readouterr()
    code = cli.main(['validate', OBS_MODEL, str(stated), *new, str(damaged)])
    out = capsys.readouterr().out
    assert code == 0
    from modelerr_ros.core.validate import validate_record

    est = Estimate.load(stated)
    alarmed = sum(1 for f in (*new, str(damaged))
                  if validate_record(est, read_csv(f, est.model)).alarm_samples > 0)
    assert alarmed >= 1
    lo, hi = clopper_pearson(alarmed, 3)
    assert (f'healthy records that alarmed: {alarmed} of 3 ({alarmed / 3:.2g}; 95 % '
            f'Clopper-Pearson {lo:.2g}-{hi:.2g}); stated risk per record '
            f'{est.false_alarm.per_record:.2g} (EXTRAPOLATED, 5 records)') in out
    # an estimate without a stated risk says so
    old = _edit(stated, lambda e: e.pop('false_alarm'), tmp_path / 'old.json')
    cli.main(['validate', OBS_MODEL, str(old), *new])
    assert 'the estimate states no false-alarm risk' in capsys.readouterr().out


def test_a_training_record_given_as_held_out_is_marked_and_left_out_of_the_rate(
        stated, flights, tmp_path, capsys):
    """Validate on a training flight, a new one and a renamed copy: the rate counts two."""
    d, files = flights
    new = tmp_path / 'h39.csv'
    assert cli.main(['simulate', 'f16', '--noise', '--seed', '39', '--duration', '300',
                     '-o', str(new)]) == 0
    # the same flight under another name is a new record to validate (the estimate keeps only
    # names, lengths and times of its records)
    renamed = tmp_path / 'renamed.csv'
    renamed.write_bytes(Path(files[1]).read_bytes())
    capsys.readouterr()
    assert cli.main(['validate', OBS_MODEL, str(stated), files[0], str(new), str(renamed)]) == 0
    out = capsys.readouterr().out
    assert f'\n{Path(files[0]).stem}* ' in out
    assert 'h39*' not in out and 'renamed*' not in out
    assert (f'*: 1 of the healthy records trained this estimate ({Path(files[0]).stem}: the '
            'same name, samples and times') in out
    assert re.search(r'healthy records that alarmed: \d of 2 ', out), out
