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

"""Several records in one estimate, held-out validation, calibrated margin."""

from modelerr_ros.core.lp import solve_tolerances
from modelerr_ros.core.records import make_record
from modelerr_ros.core.rmi import intervals
from modelerr_ros.core.sensitivity import sensitivities
from modelerr_ros.core.solver import _rows, estimate, EstimateOptions
from modelerr_ros.core.validate import (
    calibrate, cross_validate, margin_needed, validate_record,
)
from modelerr_ros.examples import f16
import numpy as np
import pytest


@pytest.fixture(scope='module')
def flights():
    model = f16.f16_model()
    train = [f16.simulate(duration=500.0, seed=s, model=model)[0] for s in range(1, 6)]
    return model, train


def test_joint_estimate_equals_full_lp_over_concatenated_rows(flights):
    model, train = flights
    est = estimate(model, train[:3], EstimateOptions(correction=False))
    # the union of the records' rows, each record simulated from its own initial state
    sens = [sensitivities(model, r.u) for r in train[:3]]
    coef, b, _ = _rows(sens, train[:3], model.noise)
    full = solve_tolerances(coef, b, model.weights, method='full')
    np.testing.assert_allclose(est.lp.objective, full.objective, rtol=1e-7)
    assert est.lp.rows == sum(r.N for r in train[:3]) * model.m
    corr = estimate(model, train[:3])
    for e in (est, corr):
        assert e.coverage.outside == 0
        for r in train[:3]:
            assert not intervals(e, r).outside.any(), r.name
    assert [r.samples for r in corr.records] == [r.N for r in train[:3]]


def test_no_false_continuity_between_records(flights):
    """Concatenating two records as one differs from estimating them as two records."""
    model, train = flights
    a, b = train[0], train[1]
    joined = make_record(model, np.arange(a.N + b.N) * model.dt, np.vstack([a.u, b.u]),
                         np.vstack([a.y, b.y]), name='joined')
    two = estimate(model, [a, b], EstimateOptions(correction=False))
    one = estimate(model, [joined], EstimateOptions(correction=False))
    assert not np.allclose(two.tolerances, one.tolerances, rtol=1e-3)


def test_validate_on_training_records_reports_zero_outside_margin_one(flights):
    model, train = flights
    est = estimate(model, train[:2])
    for r in train[:2]:
        v = validate_record(est, r)
        assert v.outside == 0 and v.alarm_samples == 0
        assert v.margin_needed == 1.0


def test_margin_needed_is_exactly_the_alarm_threshold(flights):
    model, train = flights
    est = estimate(model, train[:1])
    rec = train[1]
    m = margin_needed(est, rec)
    assert m > 1.0, 'one flight does not cover another'
    assert not intervals(est, rec, margin=m).alarm.any()
    assert intervals(est, rec, margin=m * (1 - 1e-6)).alarm.any()
    assert calibrate(est, [rec, train[2]]) == max(m, margin_needed(est, train[2]))


@pytest.mark.slow   # twelve 500 s held-out flights (three healthy, nine damaged)
def test_leave_one_out_calibration_on_held_out_and_damaged_flights(flights):
    """Issue 5, item 2: the same flight statistics as `modelerr simulate` by default."""
    model, train = flights
    margin, per = cross_validate(model, train)
    assert len(per) == 5 and margin == max(per) >= 1.0
    est = estimate(model, train).with_margin(margin)
    for s in (101, 102, 103):
        healthy = f16.simulate(duration=500.0, seed=s, model=model)[0]
        assert validate_record(est, healthy).alarm_samples == 0, f'false alarm, seed {s}'
    delays = {}
    for loss in (0.1, 0.2, 0.3):
        for s in (101, 102, 103):
            rec = f16.simulate(duration=500.0, seed=s, model=model,
                               damage=[f16.Damage('M_de', 1.0 - loss, 250.0)])[0]
            v = validate_record(est, rec, onset=250.0)
            assert v.first_alarm is None or v.first_alarm >= 250.0, 'no alarm before onset'
            delays[(loss, s)] = v.delay
    # measured in this repository: the 30 % loss is found in all three flights, after
    # 23-30 s (the target of 20 s in two of three is not met; see README)
    assert all(delays[(0.3, s)] is not None for s in (101, 102, 103)), delays


def test_cli_validate_and_calibrate(tmp_path, f16_csv):
    import subprocess
    import sys
    from pathlib import Path
    model = Path(__file__).parents[1] / 'config' / 'f16_longitudinal.yaml'

    def run(*a):
        return subprocess.run([sys.executable, '-m', 'modelerr_ros.cli', *map(str, a)],
                              capture_output=True, text=True, timeout=300, cwd=tmp_path)
    # the flights come from modelerr simulate (in-process, shared); estimate and validate run
    # as processes
    t1, t2, t9 = (f16_csv(s, 150) for s in (1, 2, 9))
    r = run('estimate', model, t1, t2, '-o', 'e.json', '--calibrate', t9)
    assert r.returncode == 0, r.stderr
    import json
    est = json.loads((tmp_path / 'e.json').read_text())
    assert est['margin'] >= 1.0 and len(est['records']) == 2
    r = run('validate', model, 'e.json', t9, t1)
    assert r.returncode == 0, r.stderr
    # calibrated for zero alarms: isolated exceedances may remain, alarms may not
    import re
    assert re.search(r'overall: \d+ outside, 0 alarm samples', r.stdout), r.stdout
