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
False-alarm risk of a margin, from left-out scores.

Every training record left out of the estimate gives a *score*: the margin it needs for no
alarm under the estimate made without it, not clipped at 1 (the largest, over outputs and
windows of k samples, of the smallest exceedance ratio in the window; 0 when every residual is
within the noise allowance). With n exchangeable scores and a new record's score exchangeable
with them, the k-th smallest score bounds the new one with probability at least ``k/(n+1)``
(order statistics, the conformal argument), so a margin set to it carries a false-alarm risk
per record of at most ``(n+1-k)/(n+1)``. For a requested risk ``alpha`` the rule takes
``k = ceil((n+1)(1-alpha))``; when that exceeds n (fewer than ``1/alpha - 1`` records) no
order statistic suffices and the margin comes from a tail model, an extrapolation that is
marked as such:

    P(S > s) = exp(-(s - s_(n)) / beta) / (n + 1),    s >= s_(n)

an exponential tail (peaks over a threshold with the generalised Pareto shape 0) anchored at
the largest score with the probability the order statistics give it, its scale ``beta`` the
maximum-likelihood scale of a shifted exponential fitted to all the scores, unbiased:
``n/(n-1) * (mean - min)``. At ``alpha = 1/(n+1)`` it gives the largest score, the
distribution-free answer; below, it extrapolates. A heavier tail than exponential (scores that
grow like a power) is not covered: the extrapolated risk is a model's statement, not a bound.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

from .errors import DataError

#: the method names stored in ``false_alarm.method``
ORDER_STATISTIC = 'order statistic of left-out scores'
EXPONENTIAL_TAIL = 'exponential tail of left-out scores (extrapolated)'


@dataclass(frozen=True)
class FalseAlarmRisk:
    """
    The false-alarm risk a margin carries.

    Attributes
    ----------
    per_record : float
        Probability that a new record like the training ones raises an alarm with ``margin``:
        a distribution-free bound (order statistics) unless ``extrapolated``.
    per_hour : float
        ``per_record`` divided by the mean record duration in hours (records of unequal
        length; ``nan`` when the durations are unknown).
    records : int
        Left-out scores the statement rests on.
    method : str
        :data:`ORDER_STATISTIC` or :data:`EXPONENTIAL_TAIL`.
    extrapolated : bool
        True when the tail model set the margin (too few records for the risk asked).
    margin : float
        The margin (never below 1: at 1 every training sample lies inside its interval).
    over : str or None
        What was left out: ``'records'`` (one score per training record, ``modelerr
        estimate --cross-validate``) or None (not said: stretches in time, older files).

    """

    per_record: float
    per_hour: float
    records: int
    method: str
    extrapolated: bool
    margin: float
    over: str | None = None

    def to_dict(self) -> dict:
        """JSON form stored in the estimate (``false_alarm``; the margin is stored beside)."""
        return {'per_record': self.per_record,
                'per_hour': self.per_hour if math.isfinite(self.per_hour) else None,
                'records': self.records, 'method': self.method,
                'extrapolated': self.extrapolated,
                **({'over': self.over} if self.over is not None else {})}


def _check_alpha(alpha: float) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) \
            or not 0.0 < float(alpha) < 1.0:
        raise DataError(f'--false-alarm-risk {alpha!r}: give a probability between 0 and 1 '
                        '(exclusive), e.g. 0.05')
    return float(alpha)


def records_needed(alpha: float) -> int:
    """Smallest number of left-out scores whose order statistics reach risk ``alpha``."""
    alpha = _check_alpha(alpha)
    # (n + 1)(1 - alpha) <= n  <=>  n >= 1/alpha - 1 (a tiny slack for 1/alpha in floats)
    return max(1, math.ceil(1.0 / alpha - 1.0 - 1e-9))


def order_statistic_risk(n: int, k: int) -> float:
    """Risk that a new exchangeable score exceeds the k-th smallest of n: ``(n+1-k)/(n+1)``."""
    if not 1 <= k <= n:
        raise ValueError(f'k = {k} must be between 1 and n = {n}')
    return (n + 1 - k) / (n + 1)


def tail_margin(scores: Sequence[float] | np.ndarray, alpha: float) -> float:
    """Score with exceedance probability ``alpha`` under the exponential tail (module doc)."""
    s = np.sort(np.asarray(scores, dtype=float))
    n = s.size
    beta = n / (n - 1) * float(s.mean() - s[0]) if n > 1 else 0.0
    return float(s[-1] + beta * max(0.0, math.log(1.0 / ((n + 1) * alpha))))


def false_alarm_risk(scores: Sequence[float], alpha: float = 0.05,
                     hours: Sequence[float] | None = None) -> FalseAlarmRisk:
    """
    Margin for a false-alarm risk ``alpha`` from left-out scores, and the risk it carries.

    Parameters
    ----------
    scores : sequence of float
        One per left-out record (:func:`modelerr_ros.core.validate.score_needed` under the
        estimate made without it).
    alpha : float
        The risk asked, in (0, 1).
    hours : sequence of float, optional
        Record durations in hours, for ``per_hour``.

    Raises
    ------
    DataError
        ``alpha`` not in (0, 1), fewer than 2 scores, or a score that is not finite (a
        left-out record no margin covers).

    """
    alpha = _check_alpha(alpha)
    s = np.sort(np.asarray(scores, dtype=float))
    n = int(s.size)
    if n < 2:
        raise DataError('--false-alarm-risk needs at least 2 left-out records: give more '
                        'training records with --cross-validate')
    if not np.all(np.isfinite(s)):
        raise DataError('a left-out record has a residual that no margin covers (all '
                        'tolerance terms are zero there); no false-alarm risk can be stated')
    k = math.ceil((n + 1) * (1.0 - alpha) - 1e-9)
    if k <= n:
        risk, margin, method, extra = order_statistic_risk(n, max(k, 1)), s[max(k, 1) - 1], \
            ORDER_STATISTIC, False
    else:
        risk, margin, method, extra = alpha, tail_margin(s, alpha), EXPONENTIAL_TAIL, True
    per_hour = math.nan
    if hours is not None and len(hours) and float(np.mean(hours)) > 0:
        per_hour = risk / float(np.mean(hours))
    return FalseAlarmRisk(per_record=float(risk), per_hour=float(per_hour), records=n,
                          method=method, extrapolated=extra, margin=max(1.0, float(margin)))


def max_score_risk(n: int) -> float:
    """Risk of the largest of n left-out scores (today's max-over-folds margin): 1/(n+1)."""
    return order_statistic_risk(n, n)


def _binom_cdf(log_coef: np.ndarray, x: int, n: int, p: float) -> float:
    """``P(X <= x)`` for X ~ Binomial(n, p), summed in logs (``log_coef``: log C(n, i))."""
    if p <= 0.0:
        return 1.0
    if p >= 1.0:
        return 1.0 if x >= n else 0.0
    i = np.arange(x + 1)
    terms = log_coef[:x + 1] + i * math.log(p) + (n - i) * math.log1p(-p)
    top = float(terms.max())
    return min(1.0, math.exp(top) * float(np.exp(terms - top).sum()))


def _solve(f, target: float) -> float:
    """Return the p in (0, 1) where the increasing ``f(p)`` reaches ``target`` (bisection)."""
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if f(mid) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def clopper_pearson(alarms: int, flights: int, level: float = 0.95) -> tuple[float, float]:
    """
    Exact (Clopper-Pearson) two-sided interval of a binomial proportion.

    The lower bound is the p with ``P(X >= alarms) = (1 - level)/2``, the upper the p with
    ``P(X <= alarms) = (1 - level)/2`` (the beta quantiles ``B(a/2; x, n-x+1)`` and
    ``B(1-a/2; x+1, n-x)``), found by bisection on the binomial sums: numpy only, so that
    ``validate`` needs no scipy (tested against ``scipy.stats.beta``).

    Parameters
    ----------
    alarms, flights : int
        Successes and trials (``0 <= alarms <= flights``, ``flights >= 1``).
    level : float
        Confidence level.

    Returns
    -------
    lower, upper : float

    """
    if not 0 <= alarms <= flights or flights < 1:
        raise ValueError(f'{alarms} of {flights}: need 0 <= alarms <= flights and flights >= 1')
    n, x, a = int(flights), int(alarms), 1.0 - level
    log_coef = np.array([math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1)
                         for i in range(n + 1)])
    lo = 0.0 if x == 0 else _solve(lambda p: 1.0 - _binom_cdf(log_coef, x - 1, n, p), a / 2)
    hi = 1.0 if x == n else _solve(lambda p: -_binom_cdf(log_coef, x, n, p), -a / 2)
    return lo, hi
