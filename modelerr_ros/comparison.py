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
Open loop against the one-step predictor on held-out F-16 flights (``modelerr demo f16``).

Both use the same flights of ``modelerr simulate f16 --noise`` (default statistics) and the
same alarm rule; the noise allowance is 3 sensor sigmas with the observer and 4 open loop (the
smallest whole number that keeps the open-loop LP feasible): five training flights with a
leave-records-out margin (``--cross-validate 5``), held-out healthy flights for false alarms
and the interval width, the same flights with an elevator loss from ``onset`` for detection.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import functools
import time
from typing import Sequence

import numpy as np

from .core.rmi import DEFAULT_K, intervals
from .core.solver import estimate, tolerance_estimate
from .core.validate import cross_validate, margin_needed, validate_record
from .examples import f16

TRAIN_SEEDS = (1, 2, 3, 4, 5)
HELDOUT_SEEDS = (101, 102, 103)
ONSET = 250.0
DURATION = 500.0
WITHIN_S = 20.0
STEPS = tuple(round(0.05 * k, 2) for k in range(1, 20))   # 5 % .. 95 %


@dataclass(frozen=True)
class Arm:
    """
    One way of making intervals, measured on the held-out flights.

    Attributes
    ----------
    name : str
    margin : float
    theta_half_deg : tuple of float
        Mean theta half-width (deg) per held-out healthy flight.
    false_alarms : tuple of int
        Alarm samples per held-out healthy flight.
    delays : dict
        loss -> per flight, delay of the first alarm after onset (s) or None.
    smallest : tuple of float or None
        Per flight, the smallest loss (5 % steps) found within ``WITHIN_S`` (when searched).
    seconds : float
        Estimate (with cross-validation) wall time.

    """

    name: str
    margin: float
    theta_half_deg: tuple[float, ...]
    false_alarms: tuple[int, ...]
    delays: dict = field(default_factory=dict)
    smallest: tuple[float | None, ...] = ()
    seconds: float = 0.0
    estimate: object = None

    @property
    def mean_half_deg(self) -> float:
        """Mean theta half-width over the held-out flights (deg)."""
        return float(np.mean(self.theta_half_deg))

    def found(self, loss: float, within: float = WITHIN_S) -> int:
        """Held-out flights on which ``loss`` was found within ``within`` seconds."""
        return sum(d is not None and d <= within for d in self.delays.get(loss, ()))


@functools.lru_cache(maxsize=256)
def flight(seed: int, loss: float = 0.0, duration: float = DURATION, onset: float = ONSET):
    """One ``simulate f16 --noise`` flight, with an elevator loss from ``onset`` (cached)."""
    dmg = [f16.Damage('M_de', 1.0 - loss, onset)] if loss else []
    return f16.simulate(duration=duration, seed=seed, noise=True, damage=dmg)[0]


def _flights(seeds: Sequence[int], loss: float = 0.0, duration: float = DURATION,
             onset: float = ONSET):
    return [flight(s, loss, duration, onset) for s in seeds]


def _measure(name: str, est, healthy, damaged: dict, onset: float, search: bool,
             duration: float, seconds: float, k: int = DEFAULT_K) -> Arm:
    o = est.model.outputs.index('theta')
    half, alarms = [], []
    for rec in healthy:
        iv = intervals(est, rec, k=k)
        sel = np.arange(rec.N) >= est.settle
        half.append(float(np.degrees(0.5 * iv.width[sel, o].mean())))
        alarms.append(int(iv.alarm.sum()))
    delays = {loss: tuple(validate_record(est, r, k, onset).delay for r in recs)
              for loss, recs in damaged.items()}
    smallest: list[float | None] = []
    if search:
        for i, seed in enumerate(HELDOUT_SEEDS):
            found = None
            for loss in STEPS:
                if loss in damaged:
                    d = delays[loss][i]
                else:
                    d = validate_record(est, flight(seed, loss, duration, onset), k,
                                        onset).delay
                if d is not None and d <= WITHIN_S:
                    found = loss
                    break
            smallest.append(found)
    return Arm(name=name, margin=est.margin, theta_half_deg=tuple(half),
               false_alarms=tuple(alarms), delays=delays, smallest=tuple(smallest),
               seconds=seconds, estimate=est)


def compare(losses: Sequence[float] = (0.05, 0.10, 0.15), nominal: bool = False,
            search: bool = False, process_noise: float | None = None,
            duration: float = DURATION, onset: float = ONSET, folds: int = 5) -> list[Arm]:
    """
    Compare open loop and observer on the same flights.

    With ``nominal``, also nominal +-5 % widened to no false alarm on the held-out healthy
    flights, for both.
    """
    obs = (f16.f16_observer_model() if process_noise is None
           else f16.f16_observer_model(process_noise))
    arms_models = (('open loop', f16.f16_noisy_model()), ('observer', obs))
    train = _flights(TRAIN_SEEDS, duration=duration)
    healthy = _flights(HELDOUT_SEEDS, duration=duration)
    damaged = {loss: _flights(HELDOUT_SEEDS, loss, duration, onset) for loss in losses}
    arms = []
    for name, model in arms_models:
        t0 = time.perf_counter()
        margin, _ = cross_validate(model, train, folds=folds)
        est = estimate(model, train).with_margin(margin)
        secs = time.perf_counter() - t0
        arms.append(_measure(f'{name}, estimated', est, healthy, damaged, onset, search,
                             duration, secs))
        if nominal:
            nom = tolerance_estimate(model, 0.05 * np.abs(model.nominal_values),
                                     window=est.window)
            widen = max(margin_needed(nom, r) for r in healthy)
            arms.append(_measure(f'{name}, nominal +-5 % x{widen:.3g}', nom.with_margin(widen),
                                 healthy, damaged, onset, search, duration, 0.0))
    return arms


def comparison_table(arms: Sequence[Arm], losses: Sequence[float]) -> tuple[list, list]:
    """Headers and rows: width, false alarms, detections within 20 s, smallest loss."""
    headers = ['intervals', 'margin', 'theta half-width deg', 'false alarm samples']
    headers += [f'{100 * loss:.0f} % found <= {WITHIN_S:g} s (delays s)' for loss in losses]
    if any(a.smallest for a in arms):
        headers.append('smallest loss found <= 20 s per flight')
    rows = []
    for a in arms:
        row = [a.name, f'{a.margin:.3g}',
               ' / '.join(f'{h:.3g}' for h in a.theta_half_deg) + f' (mean {a.mean_half_deg:.3g})',
               ' / '.join(str(v) for v in a.false_alarms)]
        for loss in losses:
            ds = ' / '.join('-' if d is None else f'{d:.3g}' for d in a.delays[loss])
            row.append(f'{a.found(loss)} of {len(a.delays[loss])} ({ds})')
        if a.smallest:
            row.append(' / '.join('none' if s is None else f'{100 * s:.0f} %'
                                  for s in a.smallest))
        rows.append(row)
    return headers, rows
