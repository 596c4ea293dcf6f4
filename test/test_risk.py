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

"""False-alarm risk: order statistics of left-out scores, the tail model, Clopper-Pearson."""

import math

from modelerr_ros.core.errors import DataError
from modelerr_ros.core.risk import (
    clopper_pearson, EXPONENTIAL_TAIL, false_alarm_risk, max_score_risk, ORDER_STATISTIC,
    order_statistic_risk, records_needed, tail_margin,
)
import numpy as np
import pytest


@pytest.mark.parametrize('alpha, n', [(0.05, 19), (0.1, 9), (0.2, 4), (0.5, 1), (0.01, 99),
                                      (0.17, 5)],
                         ids=['0.05', '0.1', '0.2', '0.5', '0.01', '0.17'])
def test_records_needed_is_the_smallest_n_that_reaches_alpha(alpha, n):
    assert records_needed(alpha) == n
    assert order_statistic_risk(n, n) <= alpha
    if n > 1:
        assert order_statistic_risk(n - 1, n - 1) > alpha


@pytest.mark.parametrize('n, k, risk', [(5, 5, 1 / 6), (19, 19, 1 / 20), (20, 19, 2 / 21),
                                        (9, 1, 9 / 10)],
                         ids=['max-of-5', 'max-of-19', '19th-of-20', 'min-of-9'])
def test_order_statistic_risk_closed_form(n, k, risk):
    assert order_statistic_risk(n, k) == pytest.approx(risk, rel=1e-15)  # exact fractions
    if k == n:
        assert max_score_risk(n) == pytest.approx(risk, rel=1e-15)


def test_enough_records_take_the_order_statistic():
    scores = np.arange(1.0, 21.0)[::-1] / 10           # 2.0, 1.9, ..., 0.1: 20 scores
    r = false_alarm_risk(scores, 0.05)
    # k = ceil(21 * 0.95) = 20: the largest; risk 1/21
    assert (r.margin, r.records, r.method, r.extrapolated) == (2.0, 20, ORDER_STATISTIC, False)
    assert r.per_record == pytest.approx(1 / 21, rel=1e-15)   # exact fraction
    r = false_alarm_risk(scores, 0.1)
    # k = ceil(21 * 0.9) = 19: the second largest; risk 2/21
    assert r.margin == 1.9 and r.per_record == pytest.approx(2 / 21, rel=1e-15)


def test_margin_never_below_one():
    r = false_alarm_risk([0.0, 0.2, 0.5, 0.3], 0.2)
    assert r.margin == 1.0 and not r.extrapolated and r.per_record == pytest.approx(0.2, rel=1e-15)


def test_too_few_records_extrapolate_with_the_exponential_tail():
    scores = [1.2, 1.4, 1.1, 1.6, 1.3]
    r = false_alarm_risk(scores, 0.05)
    assert r.extrapolated and r.method == EXPONENTIAL_TAIL and r.per_record == 0.05
    beta = 5 / 4 * (np.mean(scores) - 1.1)          # the unbiased shifted-exponential scale
    assert r.margin == pytest.approx(1.6 + beta * math.log(1 / (6 * 0.05)), rel=1e-12)
    # at alpha = 1/(n+1) the tail model gives the largest score: continuous with the ranks
    assert tail_margin(scores, 1 / 6) == pytest.approx(1.6, rel=1e-12)


def test_per_hour_divides_by_the_mean_duration():
    r = false_alarm_risk(np.linspace(0.5, 2, 20), 0.05, hours=[0.5, 1.5] * 10)
    assert r.per_hour == pytest.approx(r.per_record / 1.0, rel=1e-12)


@pytest.mark.parametrize('scores, alpha, match', [
    ([1.0, 2.0], 0.0, 'between 0 and 1'),
    ([1.0, 2.0], 1.0, 'between 0 and 1'),
    ([1.0, 2.0], -0.1, 'between 0 and 1'),
    ([1.0, 2.0], True, 'between 0 and 1'),
    ([1.0], 0.05, 'at least 2 left-out records'),
    ([1.0, math.inf], 0.05, 'no margin covers'),
], ids=['zero', 'one', 'negative', 'bool', 'one-record', 'inf-score'])
def test_bad_input_refused(scores, alpha, match):
    with pytest.raises(DataError, match=match):
        false_alarm_risk(scores, alpha)


@pytest.mark.parametrize('x, n, lo, hi', [
    # reference values (R binom.test(3, 20); 0 or n of 10: 0.025 ** (1/10))
    (0, 10, 0.0, 0.30849711),
    (10, 10, 0.69150289, 1.0),
    (3, 20, 0.03207094, 0.37892683),
], ids=['0of10', '10of10', '3of20'])
def test_clopper_pearson_known_values(x, n, lo, hi):
    got = clopper_pearson(x, n)
    assert got == pytest.approx((lo, hi), abs=1e-7)    # 8 printed digits of the references


@pytest.mark.parametrize('x, n', [(1, 7), (5, 60), (12, 40)], ids=['1of7', '5of60', '12of40'])
def test_clopper_pearson_is_the_binomial_tail_definition(x, n):
    from scipy import stats

    lo, hi = clopper_pearson(x, n)
    # P(X >= x | lo) = 0.025 and P(X <= x | hi) = 0.025: the exact interval's definition
    assert stats.binom.sf(x - 1, n, lo) == pytest.approx(0.025, rel=1e-8)  # ppf precision
    assert stats.binom.cdf(x, n, hi) == pytest.approx(0.025, rel=1e-8)


@pytest.mark.parametrize('x, n', [(1, 3), (2, 60), (139, 4000), (59, 60), (30, 61)],
                         ids=['1of3', '2of60', '139of4000', '59of60', '30of61'])
def test_clopper_pearson_equals_the_beta_quantiles(x, n):
    from scipy import stats

    want = (stats.beta.ppf(0.025, x, n - x + 1), stats.beta.ppf(0.975, x + 1, n - x))
    # bisection to the last bit; the binomial sums in logs lose a few ulps per term
    assert clopper_pearson(x, n) == pytest.approx(want, rel=1e-9, abs=1e-12)


def test_clopper_pearson_zero_alarms_closed_form():
    # 0 of n: the upper bound solves (1 - p)^n = 0.025
    assert clopper_pearson(0, 40)[1] == pytest.approx(1 - 0.025 ** (1 / 40), rel=1e-10)


@pytest.mark.parametrize('n, alpha', [(5, 0.2), (20, 0.1), (19, 0.05)],
                         ids=['5-0.2', '20-0.1', '19-0.05'])
def test_order_statistic_coverage_monte_carlo(n, alpha):
    rng = np.random.default_rng(20261224)
    trials = 20000
    draws = rng.lognormal(0.0, 0.5, size=(trials, n + 1))     # exchangeable, continuous
    alarms = 0
    for row in draws:
        r = false_alarm_risk(row[:n] + 1.0, alpha)          # +1: no margin clipping
        alarms += row[n] + 1.0 > r.margin
    rate = alarms / trials
    stated = false_alarm_risk(draws[0, :n] + 1.0, alpha).per_record
    # continuous scores: the risk is exactly (n+1-k)/(n+1); 20000 trials, 4 binomial sigmas
    sigma = math.sqrt(stated * (1 - stated) / trials)
    assert abs(rate - stated) < 4 * sigma


# ---------------------------------------------------------------------- folds in time
@pytest.fixture(scope='module')
def observer_flights():
    from pathlib import Path

    from modelerr_ros.core.model import load_model
    from modelerr_ros.examples import f16

    model = load_model(Path(__file__).resolve().parents[1] / 'config' / 'f16_observer.yaml')
    return model, [f16.simulate(duration=200.0, seed=s, noise=True)[0] for s in (61, 62, 63)]


def test_time_folds_on_records_one_per_fold_equal_leave_one_record_out(observer_flights):
    from modelerr_ros.core.validate import left_out_scores, time_fold_scores

    model, recs = observer_flights
    scores, hours = time_fold_scores(model, recs, None, 3, 3)
    # three records of equal length, three stretches: each stretch is one record
    np.testing.assert_allclose(scores, left_out_scores(model, recs, None, 3, 3),
                               rtol=1e-12)   # the same estimates, up to summation order
    assert hours == pytest.approx([r.N * model.dt / 3600 for r in recs], rel=1e-12)


def test_time_folds_cut_one_record_into_stretches(observer_flights):
    from modelerr_ros.core.solver import estimate
    from modelerr_ros.core.validate import score_needed, time_fold_scores

    from modelerr_ros.examples import f16

    model, _ = observer_flights
    joined = f16.simulate(duration=400.0, seed=64, noise=True)[0]   # two stretches of 200 s
    scores, hours = time_fold_scores(model, [joined], None, 3, 2)
    assert len(scores) == 2 and all(math.isfinite(s) and s >= 0 for s in scores)
    half = joined.N // 2
    first = type(joined)(joined.time[:half], joined.u[:half], joined.y[:half], 'a')
    second = type(joined)(joined.time[half:], joined.u[half:], joined.y[half:], 'b')
    # by hand: the estimate on the second half scores the first, and the other way round
    assert scores[0] == pytest.approx(score_needed(estimate(model, [second]), first, 3),
                                      rel=1e-12)   # the same arithmetic
    assert scores[1] == pytest.approx(score_needed(estimate(model, [first]), second, 3),
                                      rel=1e-12)


@pytest.mark.parametrize('open_loop, folds, error, match', [
    (True, 2, 'ModelError', 'folds in time need an observer'),
    (False, 1, 'DataError', 'give at least 2 folds'),
    (False, 4, 'DataError', r'shorter than twice the predictor.s settling \(430 samples\): '
     r'give at most 3 folds'),
], ids=['open-loop', 'one-fold', 'too-short'])
def test_time_folds_bad_input(observer_flights, open_loop, folds, error, match):
    from modelerr_ros.core import errors
    from modelerr_ros.core.validate import time_fold_scores
    from modelerr_ros.examples import f16

    model, recs = observer_flights
    if open_loop:
        model = f16.f16_model()
    with pytest.raises(getattr(errors, error), match=match):
        time_fold_scores(model, recs, None, 3, folds)
