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
Sensor and actuator faults: detected, and named as such by the diagnosis.

The estimate is that of ``test_diagnose`` (the five training flights of the F-16 comparison,
the observer model, leave-one-flight-out margin). The faulty flights (seeds 7411-7418, no other
test uses them) get one fault at 250 s through ``simulate(faults=...)``: the alpha vane
drifting 0.5 deg a minute, an alpha bias of 0.003 rad (6 sigma of its noise), the elevator
stuck. Each must alarm within 60 s of the fault, and its diagnosis 30 s after the alarm (the
onset found by the search) must name the sensor or the actuator. Healthy flights (seeds
7421-7423) with a forced onset name nothing.
"""

import json
import math
import re

from conftest import cut
from modelerr_ros import cli
from modelerr_ros.core.diagnose import apply_diagnosis, diagnose, diagnosis_from_dict
from modelerr_ros.core.errors import DataError
from modelerr_ros.core.records import read_csv
from modelerr_ros.core.rmi import intervals
from modelerr_ros.examples import f16
import numpy as np
import pytest

ONSET = 250.0
DETECT_S = 60.0
AFTER_ALARM_S = 30.0
DRIFT = math.radians(0.5) / 60.0      # rad/s: 0.5 deg a minute
BIAS = 0.003                           # rad: 6 x the alpha noise sigma
# (name, fault text, kind, target, mode, true value or None, rtol of the value)
CASES = [
    ('alpha-drift', f'alpha:drift={DRIFT!r}@{ONSET}', 'sensor', 'alpha', 'drift', DRIFT, 0.1),
    ('alpha-bias', f'alpha:bias={BIAS}@{ONSET}', 'sensor', 'alpha', 'bias', BIAS, 0.1),
    ('elevator-stuck', f'elevator:stuck@{ONSET}', 'actuator', 'elevator', 'stuck', None, 0),
]
SEEDS = {'alpha-drift': (7411, 7412), 'alpha-bias': (7413, 7414),
         'elevator-stuck': (7415, 7416)}
HEALTHY_SEEDS = (7421, 7422, 7423)


@pytest.fixture(scope='module')
def est(f16_observer_estimate):
    return f16_observer_estimate


PARAMS = [(c, s) for c in CASES for s in SEEDS[c[0]]]


@pytest.mark.parametrize('case,seed', PARAMS, ids=[f'{c[0]}-seed{s}' for c, s in PARAMS])
def test_fault_detected_within_60_s_and_named(est, case, seed):
    name, text, kind, target, mode, value, rtol = case
    rec = f16.simulate(duration=400.0, seed=seed, noise=True, faults=[f16.parse_fault(text)])[0]
    alarm = intervals(est, rec).first_alarm
    assert alarm is not None and ONSET <= alarm <= ONSET + DETECT_S, alarm
    d = diagnose(est, cut(rec, alarm + AFTER_ALARM_S))
    assert d.kind == kind and d.isolated == (target,), d.verdict
    assert d.fault.kind == kind and d.fault.mode == mode, d.verdict
    assert d.verdict.startswith(f'{kind} fault: {target}'), d.verdict
    # the onset: from 2 s (10 samples) before the fault to the alarm (a drift starts from
    # nothing, a stuck surface shows only once the command moves)
    assert ONSET - 2.0 <= d.onset_s <= alarm, d.onset_s
    if value is None:       # stuck: at the command of the fault's instant
        held = rec.u[int(round(ONSET / est.model.dt)), 0]
        # within 10 % of the command's range (the healthy model is not exact: the interval,
        # from the noise alone, is narrower than that)
        span = np.ptp(rec.u[:, 0])
        assert d.fault.value == pytest.approx(held, abs=0.1 * span), (held, d.fault)
    else:
        assert d.fault.value == pytest.approx(value, rel=rtol), d.verdict
        assert d.fault.ci[0] <= d.fault.value <= d.fault.ci[1]
    out = json.loads(json.dumps(d.to_dict(), allow_nan=False))
    assert out['kind'] == kind and out['isolated'] == [target]
    assert out['fault']['mode'] == mode and out['fault']['target'] == target
    back = diagnosis_from_dict(out)
    assert back.kind == kind and back.fault.mode == mode
    # not a model change: no damaged model from it
    with pytest.raises(DataError, match=rf'is a {kind} fault \({target}\), no model entry'):
        apply_diagnosis(est, d)


@pytest.mark.parametrize('seed', HEALTHY_SEEDS, ids=[f'seed{s}' for s in HEALTHY_SEEDS])
def test_healthy_flight_with_forced_onset_names_no_fault(est, seed):
    rec = f16.simulate(duration=400.0, seed=seed, noise=True)[0]
    assert intervals(est, rec).first_alarm is None
    d = diagnose(est, rec, onset=ONSET)
    assert d.isolated == () and d.kind is None and d.fault is None, d.verdict
    # every sensor and actuator hypothesis was fitted (bias and drift per output, stuck and
    # loss per input), none named
    assert len(d.faults) == 2 * est.model.m + 2 * est.model.r


def test_simulated_faults_act_where_they_say():
    base, truth = f16.simulate(duration=300.0, seed=7417, noise=True)
    t = base.time
    o = list(f16.f16_model().outputs).index('alpha')
    drift, _ = f16.simulate(duration=300.0, seed=7417, noise=True,
                            faults=[f16.parse_fault(f'alpha:drift={DRIFT!r}@{ONSET}')])
    want = np.where(t >= ONSET, DRIFT * (t - ONSET), 0.0)
    # the same random draws, the ramp added: rounding only
    np.testing.assert_allclose(drift.y[:, o] - base.y[:, o], want, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(np.delete(drift.y, o, axis=1), np.delete(base.y, o, axis=1))
    stuck, tr = f16.simulate(duration=300.0, seed=7417, noise=True,
                             faults=[f16.parse_fault(f'elevator:stuck@{ONSET}')])
    # the record keeps the command; the aircraft flew differently after the onset only
    np.testing.assert_array_equal(stuck.u, base.u)
    before = t < ONSET
    np.testing.assert_array_equal(stuck.y[before], base.y[before])
    assert np.abs(tr['x'][~before] - truth['x'][~before]).max() > 1e-3


@pytest.mark.parametrize('text,match', [
    ('alpha:drift@10', r'drift needs =VALUE'),
    ('elevator:stuck=3@10', r'stuck takes no value'),
    ('beta:bias=0.1@10', r"'beta' is not an output; use one of \['theta', 'q', 'alpha'\]"),
    ('alpha:stuck@10', r"'alpha' is not an input; use one of \['elevator'\]"),
    ('elevator:loss=1.5@10', r'a loss in \(0, 1\]'),
    ('alpha:bias=1e999@10', r'must be finite'),
    ('alpha-bias', r'must look like OUTPUT:bias=VALUE@T'),
], ids=['drift-no-value', 'stuck-with-value', 'unknown-output', 'stuck-output',
        'loss-over-one', 'infinite-value', 'malformed'])
def test_bad_faults_refused(text, match):
    with pytest.raises(DataError, match=match):
        f16.parse_fault(text)


def test_cli_simulate_fault_writes_the_faulty_flight(tmp_path, capsys):
    out = tmp_path / 'f.csv'
    assert cli.main(['simulate', 'f16', '--noise', '--seed', '7418', '--duration', '300',
                     '--fault', f'alpha:bias={BIAS}@{ONSET}', '-o', str(out)]) == 0
    assert f'fault alpha bias {BIAS:g} from {ONSET:g} s' in capsys.readouterr().out
    rec = read_csv(out, f16.f16_model())
    base = f16.simulate(duration=300.0, seed=7418, noise=True)[0]
    on = rec.time >= ONSET
    # the CSV holds 17 significant digits
    np.testing.assert_allclose(rec.y[on, 2] - base.y[on, 2], BIAS, rtol=0, atol=1e-12)


@pytest.mark.parametrize('argv,match', [
    (['--fault', 'alpha:bias=0.1@400'], r'the fault time 400 s is not before the end'),
    (['--fault', 'q:jam@10'], r'must look like OUTPUT:bias=VALUE@T'),
], ids=['after-the-end', 'unknown-mode'])
def test_cli_simulate_bad_fault_exit_2_one_line(tmp_path, capsys, argv, match):
    out = tmp_path / 'f.csv'
    assert cli.main(['simulate', 'f16', '--duration', '300', *argv, '-o', str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err
    assert re.search(match, err), err
    assert not out.exists()


def test_cli_diagnose_and_validate_name_the_sensor(est, tmp_path, capsys):
    from pathlib import Path
    import shutil

    from modelerr_ros.core.records import write_record_csv

    est.save(tmp_path / 'est.json')
    model = tmp_path / 'model.yaml'
    shutil.copy(Path(__file__).resolve().parents[1] / 'config' / 'f16_observer.yaml', model)
    rec = f16.simulate(duration=320.0, seed=7412, noise=True,
                       faults=[f16.parse_fault(f'alpha:drift={DRIFT!r}@{ONSET}')])[0]
    write_record_csv(tmp_path / 'drift.csv', est.model, rec)
    argv = [str(model), str(tmp_path / 'est.json')]
    assert cli.main(['diagnose', *argv, str(tmp_path / 'drift.csv'), '-o',
                     str(tmp_path / 'd.json')]) == 0
    assert 'verdict: sensor fault: alpha drifting +0.00' in capsys.readouterr().out
    out = json.loads((tmp_path / 'd.json').read_text())
    assert out['kind'] == 'sensor' and out['fault']['mode'] == 'drift'
    assert cli.main(['validate', *argv, '--faulty', str(tmp_path / 'drift.csv')]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines()
               if line.startswith('drift '))
    assert 'alpha (sensor drift)' in row and row.split()[-1].endswith('/min'), row
    # a sensor fault is no damaged model: monitor --rebaseline refuses it, one line
    assert cli.main(['monitor', *argv, str(tmp_path / 'drift.csv'), '--rebaseline',
                     str(tmp_path / 'd.json'), '-o', str(tmp_path / 'iv.csv')]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and 'is a sensor fault (alpha)' in err, err
