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
Benchmark of the tolerance LP and the F-16 pipeline.

Prints a table: for each problem size, the plain full-LP solve (baseline) and the exact
reduction by constraint generation, measured in the same run: time, speed-up, objective
agreement, peak memory of the reduced solve. Then the F-16 estimate end to end (correction +
LP, 7500 rows; simulation excluded).

Rows come from F-16 flights (sensitivities and residuals of simulated records, tiled with a
fresh seed per flight) so the LP has the structure of the real problem.

Last: the observer's cost, the F-16 estimate on five noisy flights open loop and with the
one-step predictor (median of 5 runs each, measured in the same run).

The F-16 case and --flight run once per LP backend: scipy's linprog (the baseline) and
highspy's HiGHS called directly (when installed), in the same run. With --before DIR (a
checkout of an older modelerr_ros, its extensions built in place: ``python setup.py build_ext
--inplace``) the F-16 case of that version runs too, in turns with this one (two rounds each,
every one a new process), the same measurement.

Usage: python benchmarks/bench_lp.py [--quick] [--observer-only] [--f16-only [--before DIR]]
       [--flight CSV [--model YAML]]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import subprocess
import sys
import time
import tracemalloc

from modelerr_ros.core import lp
from modelerr_ros.core.lp import solve_tolerances
from modelerr_ros.core.sensitivity import sensitivities
from modelerr_ros.core.solver import _rows, estimate, EstimateOptions
from modelerr_ros.examples import f16
import numpy as np


def f16_rows(n_rows: int, Q: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """LP rows from simulated F-16 flights; Q > 7 adds random mixtures of the 7 columns."""
    model = f16.f16_model()
    coefs, bs = [], []
    total, k = 0, 0
    rec, _ = f16.simulate(duration=500.0, seed=seed, model=model)
    sens = sensitivities(model, rec.u)
    coef, b, _ = _rows([sens], [rec], model.noise)
    rng = np.random.default_rng(seed)
    while total < n_rows:
        # each tile: the flight's rows with every entry's effect rescaled by up to +-30 %,
        # as another flight of the same aircraft would give
        scale = rng.uniform(0.7, 1.3, coef.shape[1])
        coefs.append(coef * scale)
        bs.append(b * rng.uniform(0.8, 1.2))
        total += b.size
        k += 1
    C = np.concatenate(coefs)[:n_rows]
    B = np.concatenate(bs)[:n_rows]
    if Q > C.shape[1]:
        mix = np.abs(rng.normal(size=(C.shape[1], Q - C.shape[1])))
        C = np.hstack([C, C @ mix * rng.uniform(0.5, 1.5, Q - C.shape[1])])
    cost = 1.0 / np.abs(np.concatenate([model.nominal_values,
                                        rng.uniform(0.1, 2.0, max(0, Q - 7))]))
    return C, B, cost[:Q]


def timed(fn):
    tracemalloc.start()
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return out, dt, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='skip the 1M-row full LP')
    ap.add_argument('--observer-only', action='store_true',
                    help="only the observer's cost (open loop vs observer)")
    ap.add_argument('--f16-only', action='store_true',
                    help="only the paper's F-16 case (500 s), 50 runs")
    ap.add_argument('--flight', metavar='CSV',
                    help='only the LP stage and row passes of this flight (e.g. a 10 h one '
                         'from bench_pipeline.py), in process')
    ap.add_argument('--model', default='config/f16_longitudinal.yaml',
                    help='model file for --flight (default: %(default)s)')
    ap.add_argument('--before', metavar='DIR',
                    help='with --f16-only: also the F-16 case of the modelerr_ros in DIR, in '
                         'turns with this one')
    ap.add_argument('--label', default='', help=argparse.SUPPRESS)   # the turns' own rows
    args = ap.parse_args()
    if args.flight:
        flight_case(args.flight, args.model)
        return
    if args.observer_only:
        observer_cost()
        return
    if args.f16_only and args.before:
        f16_turns(Path(args.before))
        return
    if args.f16_only:
        f16_case(label=args.label)
        return
    cases = [(7_500, 7), (100_000, 7), (1_000_000, 7), (100_000, 30)]
    print(f'{"rows":>9} {"Q":>3} {"full LP s":>10} {"reduced s":>10} {"speed-up":>9} '
          f'{"obj rel diff":>12} {"rows used":>9} {"full MB":>8} {"reduced MB":>10} '
          f'{"input MB":>8}')
    for rows, Q in cases:
        C, B, cost = f16_rows(rows, Q)
        in_mb = (C.nbytes + B.nbytes) / 1e6
        if args.quick and rows >= 1_000_000:
            full, t_full, peak_full = None, float('nan'), 0
        else:
            full, t_full, peak_full = timed(lambda: solve_tolerances(C, B, cost, method='full'))
        gen, t_gen, peak_gen = timed(lambda: solve_tolerances(C, B, cost, method='generation'))
        diff = abs(gen.objective - full.objective) / full.objective if full else float('nan')
        print(f'{rows:>9} {Q:>3} {t_full:>10.3f} {t_gen:>10.3f} {t_full / t_gen:>8.1f}x '
              f'{diff:>12.2e} {gen.rows_used:>9} {peak_full / 1e6:>8.1f} '
              f'{peak_gen / 1e6:>10.1f} {in_mb:>8.1f}')
    print()
    f16_case()
    records_cost()
    observer_cost()


def f16_turns(before: Path, rounds: int = 2) -> None:
    """Run the F-16 case of ``before`` and of this checkout in turns, each a new process."""
    here = Path(__file__).resolve().parents[1]
    for k in range(rounds):
        for name, root in (('before', before.resolve()), ('now', here)):
            env = dict(os.environ, PYTHONPATH=str(root))
            out = subprocess.run([sys.executable, str(here / 'benchmarks' / 'bench_lp.py'),
                                  '--f16-only', '--label', f'{name} ({root.name})'], env=env,
                                 capture_output=True, text=True, check=True, cwd=here).stdout
            lines = out.splitlines()
            print('\n'.join(lines if k == 0 and name == 'before' else lines[2:]))


def f16_case(reps: int = 50, label: str = '') -> None:
    """
    Time the paper's F-16 case (500 s, 7503 rows): median and best of ``reps`` runs.

    Once per LP backend, in the same run: ``linprog`` (scipy.optimize.linprog, the baseline)
    and ``auto`` (HiGHS called through highspy when it is installed). ``label``: said before
    each row (the turns of ``--before``).
    """
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=500.0, seed=0, model=model)
    t0 = time.perf_counter()
    estimate(model, [rec])
    cold = time.perf_counter() - t0
    print(f'{label + ": " if label else ""}F-16 estimate, first (cold) call in this process: '
          f'{1e3 * cold:.1f} ms '
          f'(LP backend {lp.BACKEND!r})')
    print(f'{"F-16 estimate (500 s, 7503 rows)":<34} {"LP backend":>10} {"median ms":>9} '
          f'{"best ms":>7} {"LP stage ms":>11} {"correction ms":>13} {"sens. ms":>8} '
          f'{"objective":>12}')
    backend = lp.BACKEND
    try:
        for what, opts in (('correction + LP', EstimateOptions()),
                           ('LP only', EstimateOptions(correction=False))):
            for name in ('linprog', backend):
                lp.BACKEND = name
                for _ in range(5):  # warm-up: the allocator settles after the first arrays
                    estimate(model, [rec], opts)
                times, stage = [], {'lp': [], 'correction': [], 'sensitivities': []}
                for _ in range(reps):
                    t0 = time.perf_counter()
                    est = estimate(model, [rec], opts)
                    times.append(time.perf_counter() - t0)
                    for k, v in stage.items():
                        v.append(est.timings[k])
                med = {k: 1e3 * float(np.median(v)) for k, v in stage.items()}
                print(f'{(label + " " if label else "") + what:<34} {name:>10} '
                      f'{1e3 * np.median(times):>9.1f} '
                      f'{1e3 * min(times):>7.1f} {med["lp"]:>11.2f} {med["correction"]:>13.1f} '
                      f'{med["sensitivities"]:>8.1f} {est.lp.objective:>12.9g}')
    finally:
        lp.BACKEND = backend


def flight_case(path: str, model_path: str) -> None:
    """
    Time the LP stage and the row passes of one long flight (a CSV), in this process.

    Per LP backend (the linprog baseline, then ``auto``): the estimate's stages, then the
    interval pass of ``validate`` and ``monitor`` (sensitivities included: they are most of it).
    """
    from modelerr_ros.core.model import load_model
    from modelerr_ros.core.records import read_csv
    from modelerr_ros.core.rmi import intervals
    from modelerr_ros.core.validate import validate_record

    model = load_model(model_path)
    rec = read_csv(path, model)
    print(f'{path}: {rec.N} samples, {rec.N * model.m} LP rows')
    print(f'{"LP backend":>10} {"estimate s":>10} {"sens. s":>8} {"correction s":>12} '
          f'{"LP stage s":>10} {"rounds":>6} {"rows used":>9} {"objective":>13}')
    backend = lp.BACKEND
    try:
        for name in ('linprog', backend):
            lp.BACKEND = name
            estimate(model, [rec])       # warm-up: imports, first solve
            t0 = time.perf_counter()
            est = estimate(model, [rec])
            dt = time.perf_counter() - t0
            st = est.timings
            print(f'{name:>10} {dt:>10.3f} {st["sensitivities"]:>8.3f} '
                  f'{st["correction"]:>12.3f} {st["lp"]:>10.3f} {est.lp.iterations:>6} '
                  f'{est.lp.rows_used:>9} {est.lp.objective:>13.10g}')
    finally:
        lp.BACKEND = backend
    t0 = time.perf_counter()
    validate_record(est, rec, 3)
    t_val = time.perf_counter() - t0
    t0 = time.perf_counter()
    iv = intervals(est, rec, k=3)
    [float(iv.width[:, o].mean()) for o in range(model.m)]
    t_mon = time.perf_counter() - t0
    print(f'validate_record {t_val:.3f} s, intervals (monitor) {t_mon:.3f} s, in process')


def observer_cost() -> None:
    """F-16 estimate end to end on five noisy flights: open loop against the observer."""
    open_loop, observer = f16.f16_noisy_model(), f16.f16_observer_model()
    recs = [f16.simulate(duration=500.0, seed=s, noise=True)[0] for s in range(1, 6)]
    print(f'\n{"F-16, 5 noisy flights":<22} {"estimate ms":>11} {"sensitivities ms":>16} '
          f'{"correction ms":>13} {"LP ms":>7} {"LP rows used":>12} {"ratio to open loop":>18}')
    base = None
    for label, model in (('open loop', open_loop), ('observer', observer)):
        estimate(model, recs)    # warm-up
        times, est = [], None
        for _ in range(5):
            t0 = time.perf_counter()
            est = estimate(model, recs)
            times.append(time.perf_counter() - t0)
        med = float(np.median(times))
        base = med if base is None else base
        st = est.timings
        print(f'{label:<22} {1e3 * med:>11.1f} {1e3 * st["sensitivities"]:>16.1f} '
              f'{1e3 * st["correction"]:>13.1f} {1e3 * st["lp"]:>7.1f} '
              f'{est.lp.rows_used:>12} {med / base:>17.2f}x')
    t0 = time.perf_counter()
    info = observer.observer_info()
    print(f'observer gain, noise allowance and settling (Riccati + sum over j): '
          f'{1e3 * (time.perf_counter() - t0):.1f} ms; {info.settle} samples masked per record')


def records_cost() -> None:
    """Joint estimate over 20 records of 500 s against one record (issue 5)."""
    model = f16.f16_model()
    recs = [f16.simulate(duration=500.0, seed=s, model=model)[0] for s in range(20)]
    for _ in range(3):
        estimate(model, recs[:1])
    print(f'\n{"records":>7} {"rows":>7} {"estimate ms":>11} {"LP ms":>7} {"LP rows used":>12} '
          f'{"ratio to 1":>10}')
    base = None
    for n in (1, 5, 20):
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            est = estimate(model, recs[:n])
            times.append(time.perf_counter() - t0)
        t = float(np.median(times))
        base = base or t
        print(f'{n:>7} {est.lp.rows:>7} {1e3 * t:>11.1f} {1e3 * est.lp.seconds:>7.1f} '
              f'{est.lp.rows_used:>12} {t / base:>9.1f}x')


if __name__ == '__main__':
    main()
