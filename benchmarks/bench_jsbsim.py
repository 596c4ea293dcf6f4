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
Detection on JSBSim flights: open loop, the observer with a fixed process noise, and learned.

An aircraft we did not write (JSBSim, ``pip install 'modelerr_ros[jsbsim]'``), its own
linearisation as the nominal model, 500 s flights with sensor noise. Training: five calm
flights, then the same five with one flight in light turbulence (milspec Dryden severity 2).
Held out (no estimate trained on them): three calm and three turbulent healthy flights, and
damage from 250 s: elevator effectiveness -30 % and -15 %, pitch damping x0.5 (calm), and
elevator -30 % in light turbulence.

Three ways to run the model, each from the same model file:

- ``open loop``: the paper's method (no observer);
- ``observer, fixed``: a Kalman predictor with the F-16 model file's process noise (1e-10 per
  state per sample), the setting that was shipped before the process noise could be learned;
- ``observer, learned``: ``process_noise: learn``, what ``modelerr estimate`` does with the
  shipped JSBSim model files: the process noise learned from the training innovations, the
  disturbed samples (local innovation scale above twice the calmest record's) left out of the
  LP and given an interval of their own, and the window test of each entry's change.

Per way and training set the table gives the largest tolerance (% of |nominal|), the largest
ratio of a tolerance with the turbulent flight to the tolerance without it, the held-out
healthy flights that alarm (calm, turbulent), and per damaged flight the delay from onset to
the first alarm ('-': none in the 250 s after onset; 'pre': an alarm before onset). Margin 1
(no calibration): what the tolerances alone give.

Usage: python benchmarks/bench_jsbsim.py [--aircraft c172p] [--duration 500] (damage from half
the duration; the flights are those of ``modelerr demo jsbsim``)
"""

from __future__ import annotations

import argparse
import copy
import sys
import time

from modelerr_ros.jsbsim_demo import (  # the flights of modelerr demo jsbsim
    CALM_TRAIN, DAMAGED, fly, HEALTHY, tolerance_ratio, TRAINING,
)
import numpy as np

FIXED_PROCESS_NOISE = 1e-10   # per state per sample: config/f16_observer.yaml's 1e-4 x 1e-6


def _ways(base: dict) -> dict:
    from modelerr_ros.core.model import model_from_dict

    open_loop = copy.deepcopy(base)
    del open_loop['observer']
    fixed = copy.deepcopy(base)
    fixed['observer']['process_noise'] = FIXED_PROCESS_NOISE
    return {'open loop': model_from_dict(open_loop, 'open loop'),
            'observer, fixed': model_from_dict(fixed, 'observer, fixed'),
            'observer, learned': model_from_dict(base, 'observer, learned')}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--aircraft', default='c172p')
    ap.add_argument('--duration', type=float, default=500.0)
    args = ap.parse_args(argv)
    from modelerr_ros.core.disturbance import learned_estimate
    from modelerr_ros.core.errors import ModelerrError
    from modelerr_ros.core.records import make_record
    from modelerr_ros.core.solver import estimate
    from modelerr_ros.core.validate import validate_record
    from modelerr_ros.examples import jsbsim as J
    from modelerr_ros.report import table

    t0 = time.perf_counter()
    lin = J.linearize(args.aircraft)
    base = J.model_dict(lin, observer=True)
    ways = _ways(base)

    flights = {f.seed: fly(args.aircraft, f, args.duration) for f in TRAINING}
    healthy = {kind: [fly(args.aircraft, f, args.duration) for f in HEALTHY
                      if (f.turbulence == 'none') == (kind == 'calm')]
               for kind in ('calm', 'turbulent')}
    damaged = [(f.label, fly(args.aircraft, f, args.duration)) for f in DAMAGED]
    t_fly = time.perf_counter() - t0
    onset = args.duration / 2
    rows = []
    tol_calm = {}
    for way, model in ways.items():
        for label, seeds in (('5 calm', CALM_TRAIN), ('5 calm + 1 turbulent',
                                                      tuple(f.seed for f in TRAINING))):
            recs = [make_record(model, r.time, r.u, r.y, name=r.name) for r in
                    (flights[s] for s in seeds)]
            try:
                if model.observer is not None and model.observer.learn:
                    est, _ = learned_estimate(model, recs)
                else:
                    est = estimate(model, recs)
            except ModelerrError as exc:
                rows.append([way, label, f'refused: {str(exc)[:60]}'] + [''] * 7)
                print(f'{way}, {label}: refused: {exc}', file=sys.stderr)
                continue
            t = est.tolerances
            nom = np.abs([p.nominal for p in est.parameters])
            if label == '5 calm':
                tol_calm[way] = t
                ratio = '-'
            elif way not in tol_calm:
                ratio = '- (calm refused)'
            else:
                ratio = f'{np.max(tolerance_ratio(t, tol_calm[way])):.3g}'
            alarms = {k: sum(validate_record(est, h).alarm_samples > 0 for h in v)
                      for k, v in healthy.items()}
            delays = []
            for _, rec in damaged:
                v = validate_record(est, rec, onset=onset)
                pre = v.first_alarm is not None and v.first_alarm < onset
                delays.append('pre' if pre else ('-' if v.delay is None else f'{v.delay:.1f}'))
            rows.append([way, label, f'{100 * np.max(t / nom):.3g}', ratio,
                         f'{alarms["calm"]}/{len(healthy["calm"])}',
                         f'{alarms["turbulent"]}/{len(healthy["turbulent"])}', *delays])
    print(f'JSBSim {args.aircraft}: {len(flights)} training and '
          f'{sum(map(len, healthy.values())) + len(damaged)} held-out flights of '
          f'{args.duration:g} s flown in {t_fly:.1f} s')
    print(table(['model', 'training', 'max tol %', 'max tol ratio', 'calm alarms',
                 'turb alarms', *(f'{d.label} s' for d in DAMAGED)], rows))
    print(f'total {time.perf_counter() - t0:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
