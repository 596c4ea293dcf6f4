"""Held-out validation, margin calibration and leave-one-record-out cross-validation.

The margin multiplies the tolerance part of every interval (the noise allowance stays). For a
record, the smallest margin with no alarm follows in closed form: a sample-output with
``b = max(|e| - nu, 0)`` and tolerance part ``w`` is outside for every margin below
``rho = b / w``; an alarm needs ``k`` consecutive outside samples of one output, so the record
raises none exactly when the margin is at least the largest, over outputs and windows of ``k``
consecutive samples, of the smallest ``rho`` in the window.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

from .errors import DataError
from .estimate import Estimate
from .records import Record
from .rmi import DEFAULT_K, intervals, record_sensitivities
from .solver import EstimateOptions, estimate


@dataclass(frozen=True)
class RecordValidation:
    """Validation of one record against an estimate.

    Attributes
    ----------
    name : str
    samples : int
    outside : int
        Samples with some output outside its interval.
    alarm_samples : int
    episodes : int
    first_alarm : float or None
    margin_needed : float
        Smallest margin (>= 1) with no alarm on this record (``inf`` when none suffices).
    dominant : dict
        Per output, ``[(entry, share), ...]`` of the tolerance terms at the outside samples,
        largest first.
    onset : float or None
        Known fault onset (faulty records).
    delay : float or None
        First alarm at or after the onset minus the onset.
    """

    name: str
    samples: int
    outside: int
    alarm_samples: int
    episodes: int
    first_alarm: float | None
    margin_needed: float
    dominant: dict
    onset: float | None = None
    delay: float | None = None

    @property
    def detected(self) -> bool:
        """An alarm at or after the onset (faulty records)."""
        return self.delay is not None


def _ratios(est: Estimate, rec: Record) -> tuple[np.ndarray, np.ndarray]:
    sens = record_sensitivities(est, rec)
    w = sens.coef @ est.tolerances
    b = np.maximum(np.abs(rec.y - sens.yn) - est.noise, 0.0)
    b[:est.settle] = 0.0
    with np.errstate(divide='ignore', invalid='ignore'):
        rho = np.where(b > 0, np.where(w > 0, b / w, np.inf), 0.0)
    return rho, sens.coef * est.tolerances


def margin_needed(est: Estimate, rec: Record, k: int = DEFAULT_K) -> float:
    """Smallest margin (never below 1) with which ``rec`` raises no alarm."""
    rho, _ = _ratios(est, rec)
    N = rho.shape[0]
    if N < k:
        return 1.0
    window_min = np.minimum.reduce([rho[i:N - k + 1 + i] for i in range(k)])
    return max(1.0, float(window_min.max()))


def validate_record(est: Estimate, rec: Record, k: int = DEFAULT_K,
                    onset: float | None = None) -> RecordValidation:
    """Outside samples, alarms, needed margin and dominant entries for one record."""
    iv = intervals(est, rec, k=k)
    _, terms = _ratios(est, rec)
    dominant = {}
    names = est.model.entry_names
    for o, out in enumerate(est.model.outputs):
        sel = iv.outside[:, o]
        if not sel.any():
            continue
        tot = terms[sel, o, :].sum(axis=0)
        if tot.sum() <= 0:
            dominant[out] = []
            continue
        share = tot / tot.sum()
        order = np.argsort(-share)
        dominant[out] = [(names[q], float(share[q])) for q in order[:3] if share[q] > 0]
    delay = None
    if onset is not None:
        after = np.flatnonzero(iv.alarm & (iv.time >= onset - 1e-9))
        if after.size:
            delay = float(iv.time[after[0]] - onset)
    return RecordValidation(
        name=rec.name, samples=rec.N, outside=int(iv.outside.any(axis=1).sum()),
        alarm_samples=int(iv.alarm.sum()), episodes=iv.alarm_episodes,
        first_alarm=iv.first_alarm, margin_needed=margin_needed(est, rec, k),
        dominant=dominant, onset=onset, delay=delay)


def calibrate(est: Estimate, heldout: Sequence[Record], k: int = DEFAULT_K) -> float:
    """Smallest margin with zero alarms on every held-out record.

    Raises
    ------
    DataError
        When a held-out record cannot be covered by any margin (a residual where every
        tolerance term is zero).
    """
    if not heldout:
        raise DataError('calibration needs at least one held-out record')
    margins = [margin_needed(est, r, k) for r in heldout]
    worst = int(np.argmax(margins))
    if not math.isfinite(margins[worst]):
        raise DataError(f'record {heldout[worst].name!r} has a residual that no margin covers '
                        '(all tolerance terms are zero there); add it to the training records')
    return float(margins[worst])


def cross_validate(model, records: Sequence[Record], options: EstimateOptions | None = None,
                   k: int = DEFAULT_K, folds: int | None = None) -> tuple[float, list[float]]:
    """Leave-records-out calibration over the training records.

    Records are split into ``folds`` groups (default: one record each, leave-one-record-out);
    each group is held out in turn, the estimate made from the others, and the margin the
    group needs is measured. Returns the largest and the list per fold.
    """
    n = len(records)
    folds = n if folds is None else int(folds)
    if n < 2:
        raise DataError('cross-validation needs at least 2 training records')
    if not 2 <= folds <= n:
        raise DataError(f'--cross-validate {folds}: give between 2 and {n} folds')
    per_fold = []
    for f in range(folds):
        held = [r for i, r in enumerate(records) if i % folds == f]
        train = [r for i, r in enumerate(records) if i % folds != f]
        est = estimate(model, train, options)
        per_fold.append(calibrate(est, held, k))
    return max(per_fold), per_fold
