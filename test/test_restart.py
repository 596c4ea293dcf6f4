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
The restart margin: a record that starts mid-flight is monitored with the margin such starts need.

A start mid-flight (after a gap, dropped messages, a node restart) has its state fitted to a
warm-up of outputs; the error that fit leaves in the directions the outputs see badly (the
F-16's airspeed) is not what the tolerances, learned from records that started at ``x0``,
cover. Cut out of healthy training flights, such starts alarm at the estimate's own margin;
the estimate measures the margin they need on its training records and the monitors apply it.
"""

from dataclasses import replace
import json

from modelerr_ros.core.errors import EstimateError
from modelerr_ros.core.estimate import Estimate
from modelerr_ros.core.initial import warm_start
from modelerr_ros.core.rmi import intervals
from modelerr_ros.core.solver import estimate
from modelerr_ros.core.validate import margin_needed, restart_factor, validate_record
from modelerr_ros.examples import f16
import numpy as np
import pytest

W = 100          # 20 s warm-up at dt 0.2


@pytest.fixture(scope='module')
def trained():
    """Return an open-loop estimate from two healthy F-16 flights (seeds no other test uses)."""
    model = f16.f16_model()
    recs = [f16.simulate(duration=600.0, seed=seed, model=model)[0] for seed in (71, 72)]
    return model, recs, estimate(model, recs)


def cut(rec, c, name='cut'):
    return replace(rec, time=rec.time[c:], u=rec.u[c:], y=rec.y[c:], name=name)


def test_starts_mid_flight_alarm_at_the_estimates_own_margin(trained):
    """The defect the restart margin answers: healthy cuts of training flights alarm."""
    model, recs, est = trained
    alarms = 0
    for c in range(50, recs[0].N - 3 * W, 25):
        masked, x0 = warm_start(est.model, cut(recs[0], c), W)
        alarms += intervals(est, masked, x0=x0).alarm_episodes > 0
    assert alarms > 0


def test_restart_factor_is_the_most_any_start_needed(trained):
    """The factor equals a second computation: validate_record's margin over the same cuts."""
    model, recs, est = trained
    spacing, horizon = 25, 1500
    r = restart_factor(est, recs, W, spacing=spacing, horizon=horizon)
    needed, cuts = [1.0], 0
    for rec in recs:
        for c in range(spacing, rec.N - W - 3, spacing):
            part = replace(rec, time=rec.time[c:c + W + horizon], u=rec.u[c:c + W + horizon],
                           y=rec.y[c:c + W + horizon])
            masked, x0 = warm_start(est.model, part, W)
            needed.append(validate_record(est, masked, x0=x0).margin_needed)
            cuts += 1
    assert r.restart_cuts == cuts
    assert r.restart_warmup == W
    # the same ratios, computed through another path: equal to rounding
    assert r.restart_factor == pytest.approx(max(needed), rel=1e-12)
    assert r.restart_factor > 1.0
    # every start of the training records is inside at the restart margin
    for rec in recs:
        for c in range(spacing, rec.N - W - 3, spacing):
            part = replace(rec, time=rec.time[c:c + W + horizon], u=rec.u[c:c + W + horizon],
                           y=rec.y[c:c + W + horizon])
            masked, x0 = warm_start(r.model, part, W)
            assert intervals(r.for_restart(), masked, x0=x0).alarm_episodes == 0, c
    # records that start at x0 keep the estimate's margin
    assert r.margin == est.margin
    assert margin_needed(r, recs[0]) == 1.0


def test_restart_margin_on_a_new_flight(trained):
    """
    Starts mid-flight in a healthy flight no estimate saw: far fewer alarm at the restart margin.

    A new flight is not a training record: like its start at ``x0``, its starts mid-flight are
    covered only as far as the training records stand for it (the false-alarm risk of a margin
    learned from few flights); the restart margin removes the part the state fit adds.
    """
    model, recs, est = trained
    r = restart_factor(est, recs, W)
    new = f16.simulate(duration=600.0, seed=73, model=model)[0]
    own = restart = 0
    starts = range(40, new.N - 3 * W, 40)
    for c in starts:
        masked, x0 = warm_start(r.model, cut(new, c), W)
        own += intervals(r, masked, x0=x0).alarm_episodes > 0
        restart += intervals(r.for_restart(), masked, x0=x0).alarm_episodes > 0
    assert own >= len(starts) // 4, (own, len(starts))
    assert restart <= own // 4, (restart, own, len(starts))


def test_restart_factor_round_trips_and_is_checked(trained, tmp_path):
    model, recs, est = trained
    r = restart_factor(est, recs, W)
    p = tmp_path / 'e.json'
    r.save(p)
    back = Estimate.load(p)
    assert (back.restart_factor, back.restart_warmup, back.restart_cuts) == (
        r.restart_factor, r.restart_warmup, r.restart_cuts)
    assert back.restart_margin == pytest.approx(r.margin * r.restart_factor, rel=1e-15)
    # an estimate written before the restart margin existed: factor 1 (not measured)
    d = json.loads(p.read_text())
    d.pop('restart')
    assert Estimate.from_dict(d).restart_factor == 1.0


@pytest.mark.parametrize('restart, match', [
    ({'factor': 0.5, 'warmup_samples': 100, 'cuts': 3}, 'restart factor 0.5 must be'),
    ({'factor': '2', 'warmup_samples': 100, 'cuts': 3}, 'restart.factor'),
    ({'factor': 2.0, 'warmup_samples': 1.5, 'cuts': 3}, 'restart.warmup_samples'),
    ({'factor': 2.0, 'warmup_samples': 100, 'cuts': 0}, 'cuts >= 1'),
    ({'factor': 2.0, 'warmup_samples': 100},
     r"restart must have exactly the keys \['cuts', 'factor', 'warmup_samples'\]"),
    ([2.0], 'restart must be a mapping'),
    ({'factor': 1e300, 'warmup_samples': 100, 'cuts': 3}, r'at most 1e\+12'),
    ({'factor': 2.0, 'warmup_samples': 100, 'cuts': 3, 'horizon': 1500},
     r"exactly the keys .*got \['cuts', 'factor', 'horizon', 'warmup_samples'\]"),
], ids=['below-1', 'text', 'fraction-warmup', 'no-cuts', 'missing-cuts', 'list', 'factor-1e300',
        'unknown-key'])
def test_bad_restart_block_is_refused(trained, restart, match):
    model, recs, est = trained
    d = restart_factor(est, recs, W).to_dict()
    d['restart'] = restart
    with pytest.raises(EstimateError, match=match):
        Estimate.from_dict(d)


def test_observer_estimate_restart_starts_from_x0_and_settles():
    """With an observer a start mid-flight is the predictor from x0: no warm-up fit."""
    model = f16.f16_observer_model()
    recs = [f16.simulate(duration=600.0, seed=seed, model=model)[0] for seed in (74, 75)]
    est = estimate(model, recs)
    r = restart_factor(est, recs, W, spacing=50)
    assert r.restart_warmup == 0 and r.restart_cuts > 0
    assert r.restart_factor >= 1.0
    for c in range(50, recs[0].N - est.settle - 3, 50):
        part = cut(recs[0], c)
        assert intervals(r.for_restart(), part).alarm_episodes == 0, c
    assert np.isfinite(r.restart_margin)
