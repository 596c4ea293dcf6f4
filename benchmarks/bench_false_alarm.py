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
Benchmark of the stated false-alarm risk: stated against observed on new healthy flights.

The flights are those of ``modelerr simulate f16 --noise`` (the same function, in memory; 500 s,
seeds no test uses): training sets of 5 and 20 flights (``--sets5`` and ``--sets20`` disjoint
sets, seeds from 10001), held-out healthy flights (``--heldout``, seeds from 20001) and three
held-out flights with a 10 % elevator loss from 250 s (seeds 20001-20003). Models:
``config/f16_observer.yaml`` with its 3 sigma noise allowance and the same with 5 sigma.

For every training set, the estimate of all its flights and the leave-one-flight-out scores
(``--cross-validate N``); for each stated risk (``--false-alarm-risk``) the margin the rule
sets, and beside it today's baseline, the largest left-out score (the max-over-folds margin,
whose distribution-free risk is 1/(n+1)). A held-out flight alarms when its score under the
estimate exceeds the margin (exact: the margin a record needs is its alarm threshold; checked
against ``validate_record`` on the first set). Observed: alarmed held-out flights over all sets
and flights, with a 95 % Clopper-Pearson interval (pooled over sets: the flights of one set
share its margin, so the interval is a guide, not exact) and the range of the per-set rates.
Detection: the 10 % loss found within 20 s of its onset, of 3 flights per set (summed).

Live (``--live-sets``, 3 sigma): one training record of 2500 s per set (seeds from 40001), its
margin from 5 stretches in time (``time_fold_scores``, what the estimator node's ``time_folds``
runs) for each stated risk, against the same held-out flights (500 s: the risk per stretch of
500 s is per held-out flight).

Usage: python benchmarks/bench_false_alarm.py [--heldout 200] [--sets5 10] [--sets20 3]
       [--live-sets 10]
"""

from __future__ import annotations

import argparse
import math
import platform
import time

from modelerr_ros.core.model import load_model
from modelerr_ros.core.risk import clopper_pearson, false_alarm_risk, max_score_risk
from modelerr_ros.core.solver import estimate
from modelerr_ros.core.validate import (
    left_out_scores, score_needed, time_fold_scores, validate_record,
)
from modelerr_ros.examples import f16
import numpy as np

DURATION = 500.0
ONSET = 250.0
WITHIN_S = 20.0
MODEL = 'config/f16_observer.yaml'
SIGMA = {'theta': 2.0e-4, 'q': 3.0e-4, 'alpha': 5.0e-4}   # the simulator's sensor noise
RISKS = {5: (0.05, 0.1, 0.2), 20: (0.05, 0.1, 0.2)}


def flight(seed: int, loss: float = 0.0):
    damage = [f16.Damage('M_de', 1.0 - loss, ONSET)] if loss else []
    return f16.simulate(duration=DURATION, seed=seed, noise=True, damage=damage)[0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--heldout', type=int, default=200, help='held-out healthy flights')
    ap.add_argument('--sets5', type=int, default=10, help='training sets of 5 flights')
    ap.add_argument('--sets20', type=int, default=3, help='training sets of 20 flights')
    ap.add_argument('--live-sets', type=int, default=10,
                    help='single 2500 s training records, margins from 5 stretches in time')
    args = ap.parse_args()
    t0 = time.perf_counter()
    t = time.perf_counter()
    held = [flight(20001 + i) for i in range(args.heldout)]
    damaged = [flight(20001 + i, 0.10) for i in range(3)]
    per_flight = (time.perf_counter() - t) / (args.heldout + 3)
    print(f'{platform.node()} {platform.machine()}, {len(held)} held-out healthy flights '
          f'({per_flight:.3f} s to simulate one), 3 damaged')
    base = load_model(MODEL)
    rows = []
    seed = 10001
    for sigmas in (3, 5):
        model = base.with_noise({o: sigmas * v for o, v in SIGMA.items()})
        for n, sets in ((5, args.sets5), (20, args.sets20)):
            stats: dict = {}
            t = time.perf_counter()
            for s in range(sets):
                train = [flight(seed + i) for i in range(n)]
                seed += n
                scores = left_out_scores(model, train, None, 3, n)
                est = estimate(model, train)
                new = np.array([score_needed(est, r) for r in held])
                hours = [r.N * model.dt / 3600 for r in train]
                arms = [(f'{a:g}', false_alarm_risk(scores, a, hours)) for a in RISKS[n]]
                arms.append(('baseline: largest left-out score', None))
                for name, risk in arms:
                    margin = max(1.0, max(scores)) if risk is None else risk.margin
                    stated = max_score_risk(n) if risk is None else risk.per_record
                    alarms = int(np.sum(new > margin))
                    if s == 0 and name == arms[0][0]:    # the closed form is the alarm rule
                        check = sum(validate_record(est.with_margin(margin), r).alarm_samples > 0
                                    for r in held[:20])
                        assert check == int(np.sum(new[:20] > margin)), (check, name)
                    found = sum(1 for r in damaged
                                if (v := validate_record(est.with_margin(margin), r,
                                                         onset=ONSET)).detected
                                and v.delay <= WITHIN_S)
                    st = stats.setdefault(name, {'alarms': 0, 'rates': [], 'margins': [],
                                                 'stated': stated, 'extra': False,
                                                 'found': 0})
                    st['alarms'] += alarms
                    st['rates'].append(alarms / len(held))
                    st['margins'].append(margin)
                    st['found'] += found
                    st['extra'] |= bool(risk is not None and risk.extrapolated)
            secs = time.perf_counter() - t
            for name, st in stats.items():
                total = sets * len(held)
                lo, hi = clopper_pearson(st['alarms'], total)
                rows.append([f'{sigmas} sigma', n, sets, name,
                             f'{st["stated"]:.3g}' + (' (extrapolated)' if st['extra'] else ''),
                             f'{min(st["margins"]):.3g}-{max(st["margins"]):.3g}',
                             f'{st["alarms"]}/{total} = {st["alarms"] / total:.3f}',
                             f'{lo:.3f}-{hi:.3f}',
                             f'{min(st["rates"]):.3f}-{max(st["rates"]):.3f}',
                             f'{st["found"]} of {3 * sets}'])
            print(f'{sigmas} sigma, {sets} set(s) of {n}: {secs:.1f} s', flush=True)
    hdr = ['allowance', 'training flights', 'sets', 'stated risk asked', 'stated per record',
           'margin (range over sets)', 'observed alarmed / held-out', '95 % CP',
           'per-set rate range', f'10 % loss found <= {WITHIN_S:g} s']
    print('| ' + ' | '.join(hdr) + ' |')
    print('| ' + ' | '.join('---' for _ in hdr) + ' |')
    for r in rows:
        print('| ' + ' | '.join(str(c) for c in r) + ' |')
    live(args, held)
    print(f'total {time.perf_counter() - t0:.0f} s')
    return 0


def live(args, held) -> None:
    """One long record per set, margins from stretches in time."""
    if not args.live_sets:
        return
    model = load_model(MODEL).with_noise({o: 3 * v for o, v in SIGMA.items()})
    stats: dict = {}
    t = time.perf_counter()
    for s in range(args.live_sets):
        rec = f16.simulate(duration=5 * DURATION, seed=40001 + s, noise=True)[0]
        scores, hours = time_fold_scores(model, [rec], None, 3, 5)
        est = estimate(model, [rec])
        new = np.array([score_needed(est, r) for r in held])
        for a in (0.1, 0.2):
            risk = false_alarm_risk(scores, a, hours)
            st = stats.setdefault(a, {'alarms': 0, 'rates': [], 'margins': [],
                                      'stated': risk.per_record, 'extra': False})
            st['alarms'] += int(np.sum(new > risk.margin))
            st['rates'].append(float(np.mean(new > risk.margin)))
            st['margins'].append(risk.margin)
            st['extra'] |= risk.extrapolated
        st = stats.setdefault('margin 1 (no stated risk)', {
            'alarms': 0, 'rates': [], 'margins': [], 'stated': math.nan, 'extra': False})
        st['alarms'] += int(np.sum(new > 1.0))
        st['rates'].append(float(np.mean(new > 1.0)))
        st['margins'].append(1.0)
    print(f'live: {args.live_sets} record(s) of {5 * DURATION:g} s, 5 stretches in time: '
          f'{time.perf_counter() - t:.1f} s')
    hdr = ['stated risk asked', 'stated per 500 s stretch', 'margin (range over sets)',
           'observed alarmed / held-out', '95 % CP', 'per-set rate range']
    print('| ' + ' | '.join(hdr) + ' |')
    print('| ' + ' | '.join('---' for _ in hdr) + ' |')
    for name, st in stats.items():
        total = args.live_sets * len(held)
        lo, hi = clopper_pearson(st['alarms'], total)
        stated = '-' if math.isnan(st['stated']) else (
            f'{st["stated"]:.3g}' + (' (extrapolated)' if st['extra'] else ''))
        print(f'| {name} | {stated} | {min(st["margins"]):.3g}-{max(st["margins"]):.3g} | '
              f'{st["alarms"]}/{total} = {st["alarms"] / total:.3f} | {lo:.3f}-{hi:.3f} | '
              f'{min(st["rates"]):.3f}-{max(st["rates"]):.3f} |')


if __name__ == '__main__':
    raise SystemExit(main())
