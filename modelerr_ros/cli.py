"""The ``modelerr`` command line: simulate, estimate, monitor, validate, demo.

Exit codes: 0 success, 2 bad input (one line on stderr), 1 internal error (no traceback unless
``MODELERR_DEBUG=1``).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys
from typing import Sequence

import numpy as np

from .core.errors import ModelerrError, UsageError


# ---------------------------------------------------------------------- output helpers
def table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """Plain-text table with right-aligned numeric columns."""
    def fmt(v: object) -> str:
        if isinstance(v, float):
            return f'{v:.4g}'
        return str(v)
    cells = [[fmt(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(headers)]
    line = '  '.join(h.ljust(w) for h, w in zip(headers, widths))
    out = [line, '  '.join('-' * w for w in widths)]
    for r in cells:
        out.append('  '.join(c.rjust(w) if i else c.ljust(w)
                             for i, (c, w) in enumerate(zip(r, widths))))
    return '\n'.join(out)


def estimate_table(est) -> str:
    """The estimate as a readable table."""
    rows = []
    for p in est.parameters:
        pct = (100 * p.tolerance / abs(p.nominal)) if p.nominal else float('nan')
        cpct = (100 * p.correction / abs(p.nominal)) if p.nominal else float('nan')
        rows.append([p.name, f'{p.matrix}[{p.row},{p.col}]', p.nominal, p.correction,
                     f'{cpct:+.2f}%', p.tolerance, f'{pct:.2f}%', p.variation])
    text = table(['entry', 'element', 'nominal', 'correction', 'corr %', 'tolerance', 'tol %',
                  'variation'], rows)
    lp, cov = est.lp, est.coverage
    text += (f'\nLP: {lp.status}, objective {lp.objective:.6g}, {lp.rows} rows '
             f'({lp.rows_positive} with residual, {lp.rows_used} used, {lp.rows_active} '
             f'active), {lp.iterations} solve(s), {lp.method}, {1e3 * lp.seconds:.1f} ms')
    if est.correction.enabled:
        text += (f'\ncorrection: {est.correction.iterations} iteration(s), '
                 f'{"converged" if est.correction.converged else "NOT converged"} '
                 f'(last step {est.correction.steps[-1]:.2e} relative)')
    text += (f'\ncoverage: {cov.samples} samples, {cov.outside} outside their intervals '
             f'({cov.rows_outside} rows)')
    if est.outliers:
        text += f'\noutliers rejected: {len(est.outliers)} row(s)'
        for o in est.outliers[:10]:
            text += (f'\n  {o.record} sample {o.sample} (t={o.time:.6g} s) {o.output}: ratio '
                     f'{o.ratio:.3g} vs neighbours {o.reference:.3g}')
        if len(est.outliers) > 10:
            text += f'\n  ... {len(est.outliers) - 10} more (see the JSON)'
    text += f'\ntotal {1e3 * est.timings.get("total", 0.0):.1f} ms'
    return text


# ---------------------------------------------------------------------- commands
def _load_records(model, paths: Sequence[str]):
    from .core.records import read_csv

    recs = [read_csv(p, model) for p in paths]
    names = [r.name for r in recs]
    if len(set(names)) != len(names):
        from dataclasses import replace
        recs = [replace(r, name=f'{r.name}#{k}') for k, r in enumerate(recs)]
    return recs


def cmd_simulate(args: argparse.Namespace) -> int:
    from .core.records import write_record_csv
    from .examples import f16

    model = f16.f16_model()
    damage = [f16.parse_damage(d, model) for d in args.damage]
    if args.duration <= 0:
        raise UsageError('--duration must be > 0 seconds')
    rec, _ = f16.simulate(duration=args.duration, seed=args.seed, damage=damage,
                          noise=args.noise, model=model)
    write_record_csv(args.output, model, rec)
    extra = ''
    if damage:
        extra = ', damage ' + ', '.join(f'{d.name} x{d.factor:g} from {d.time:g} s'
                                        for d in damage)
    if args.noise:
        extra += ', sensor noise sigma ' + ', '.join(f'{k}={v:g}'
                                                     for k, v in f16.NOISE_SIGMA.items())
    print(f'wrote {args.output}: {rec.N} samples at {model.dt} s, seed {args.seed}{extra}')
    return 0


def _options(args: argparse.Namespace):
    from .core.solver import EstimateOptions

    return EstimateOptions(correction=False if args.no_correction else None,
                           variation=args.variation, window=args.window, lp_method=args.lp,
                           reject_outliers=args.reject_outliers,
                           iterations=args.iterations)


def cmd_estimate(args: argparse.Namespace) -> int:
    from .core.model import load_model
    from .core.solver import estimate

    from .core.validate import calibrate, cross_validate

    model = load_model(args.model)
    records = _load_records(model, args.data)
    opts = _options(args)
    est = estimate(model, records, opts)
    note = ''
    if args.calibrate:
        held = _load_records(model, args.calibrate)
        margin = calibrate(est, held, args.k)
        est = est.with_margin(margin)
        note = (f'margin {margin:.4g}: the smallest with no alarm (k={args.k}) on the '
                f'{len(held)} held-out record(s)')
    elif args.cross_validate is not None:
        margin, per = cross_validate(model, records, opts, args.k, args.cross_validate)
        est = est.with_margin(margin)
        note = (f'margin {margin:.4g}: the smallest with no alarm (k={args.k}) on every '
                f'left-out fold of {args.cross_validate} (per fold: '
                f'{", ".join(f"{m:.3g}" for m in per)})')
    est.save(args.output)
    # the samples beside the estimate let the estimator node resume from it (keep earlier rows)
    from .core.stream import samples_path, save_samples
    save_samples(samples_path(args.output), [(r, None) for r in records], model)
    print(estimate_table(est))
    print(f'records: {", ".join(f"{r.name} ({r.samples})" for r in est.records)}')
    if note:
        print(note)
    print(f'wrote {args.output} (samples: {samples_path(args.output)})')
    return 0


def _faulty(text: str) -> tuple[str, float | None]:
    path, sep, onset = text.rpartition('@')
    if not sep:
        return text, None
    try:
        return path, float(onset)
    except ValueError:
        raise UsageError(f'--faulty {text!r}: expected FILE or FILE@ONSET_SECONDS') from None


def _model_and_estimate(args: argparse.Namespace):
    """The model file and the estimate made for it, with an optional margin override."""
    from .core.estimate import Estimate
    from .core.model import load_model

    model = load_model(args.model)
    est = Estimate.load(args.estimate)
    est.check_model(model)
    if args.margin is not None:
        est = est.with_margin(args.margin)
    return model, est


def cmd_validate(args: argparse.Namespace) -> int:
    from .core.validate import validate_record

    model, est = _model_and_estimate(args)
    healthy = [validate_record(est, r, args.k) for r in _load_records(model, args.data)]
    faulty = []
    for text in args.faulty:
        path, onset = _faulty(text)
        rec = _load_records(model, [path])[0]
        faulty.append(validate_record(est, rec, args.k, onset))

    def rows(vals):
        return [[v.name, v.samples, v.outside, v.alarm_samples,
                 '-' if v.first_alarm is None else f'{v.first_alarm:.4g}',
                 f'{v.margin_needed:.4g}'] for v in vals]
    hdr = ['record', 'samples', 'outside', 'alarm samples', 'first alarm s', 'margin needed']
    print(f'estimate margin {est.margin:g}, k={args.k}')
    if healthy:
        print(table(hdr, rows(healthy)))
        worst = max(v.margin_needed for v in healthy)
        print(f'overall: {sum(v.outside for v in healthy)} outside, '
              f'{sum(v.alarm_samples for v in healthy)} alarm samples, margin needed '
              f'{worst:.4g}')
        for v in healthy:
            for out, dom in v.dominant.items():
                terms = ', '.join(f'{n} {100 * sh:.0f}%' for n, sh in dom)
                print(f'  {v.name} {out}: exceedances dominated by {terms}')
    if faulty:
        print('faulty records (detection with this margin):')
        print(table(['record', 'onset s', 'detected', 'delay s', 'first alarm s'],
                    [[v.name, '-' if v.onset is None else f'{v.onset:g}',
                      'yes' if (v.delay is not None or (v.onset is None and v.first_alarm
                                                        is not None)) else 'no',
                      '-' if v.delay is None else f'{v.delay:.4g}',
                      '-' if v.first_alarm is None else f'{v.first_alarm:.4g}']
                     for v in faulty]))
    return 0


def cmd_monitor(args: argparse.Namespace) -> int:
    from .core.records import read_csv, write_csv
    from .core.rmi import intervals

    model, est = _model_and_estimate(args)
    rec = read_csv(args.data, model)
    iv = intervals(est, rec, k=args.k)
    cols = ['time']
    blocks = [iv.time[:, None]]
    for o, name in enumerate(model.outputs):
        cols += [name, f'{name}_nominal', f'{name}_lower', f'{name}_upper']
        blocks.append(np.column_stack([iv.y[:, o], iv.nominal[:, o], iv.lower[:, o],
                                       iv.upper[:, o]]))
    cols.append('alarm')
    blocks.append(iv.alarm[:, None].astype(float))
    write_csv(args.output, cols, np.hstack(blocks))
    outside = int(iv.outside.any(axis=1).sum())
    first = iv.first_alarm
    rows = [[name, int(iv.outside[:, o].sum()), float(iv.width[:, o].mean())]
            for o, name in enumerate(model.outputs)]
    print(table(['output', 'outside', 'mean width'], rows))
    print(f'{rec.N} samples, {outside} with an output outside its interval; '
          f'{int(iv.alarm.sum())} alarm sample(s) in {iv.alarm_episodes} episode(s) '
          f'(k={args.k}, margin {est.margin:g}); first alarm: '
          f'{"none" if first is None else f"{first:.6g} s"}')
    print(f'wrote {args.output}')
    return 0


def _signals(model, path: str):
    from .signals import load_params_file, sampler_settings, signal_specs

    params = load_params_file(path)
    return signal_specs(model, params), sampler_settings(model, params)


def cmd_publish(args: argparse.Namespace) -> int:
    from .core.model import load_model
    from .core.records import read_csv
    from .nodes.common import default_model
    from .player import play

    model = load_model(args.model) if args.model else default_model()
    rec = read_csv(args.data, model)
    specs, _ = _signals(model, args.signals)
    if args.rate < 0:
        raise UsageError('--rate must be >= 0 (0: as fast as possible)')
    start_ns = int(round(args.start * 1e9))
    n = play(rec, specs, start_ns, args.rate, wait_subscribers=args.wait, clock=args.clock,
             progress=not args.quiet)
    if args.quiet:
        print(f'published {n} messages ({rec.N} samples)')
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_f16_demo

    return run_f16_demo(Path(args.out), seed=args.seed, duration=args.duration)


# ---------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog='modelerr',
        description='Estimate modeling errors of a linear model from flight data (Horak) and '
                    'monitor new data with reachable measurement intervals.')
    sub = ap.add_subparsers(dest='command', required=True, metavar='COMMAND')

    sp = sub.add_parser('simulate', help='simulate the F-16 reference case to CSV')
    sp.add_argument('case', choices=['f16'])
    sp.add_argument('-o', '--output', required=True, help='CSV file to write')
    sp.add_argument('--duration', type=float, default=500.0, help='seconds (default 500)')
    sp.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    sp.add_argument('--damage', action='append', default=[], metavar='NAME=FACTOR@T',
                    help='scale entry NAME by FACTOR from time T (repeatable), e.g. '
                         'M_de=0.8@250')
    sp.add_argument('--noise', action='store_true', help='add Gaussian sensor noise')
    sp.set_defaults(func=cmd_simulate)

    sp = sub.add_parser('estimate', help='estimate correction and tolerances from records')
    sp.add_argument('model', help='model YAML file')
    sp.add_argument('data', nargs='+', help='CSV record(s); several are estimated jointly')
    sp.add_argument('-o', '--output', required=True, help='estimate JSON to write')
    sp.add_argument('--no-correction', action='store_true',
                    help='skip the constant correction')
    sp.add_argument('--variation', choices=['slow', 'rapid'],
                    help='override the variation of every entry')
    sp.add_argument('--window', type=int, help='rapid-sensitivity window (samples)')
    sp.add_argument('--lp', choices=['generation', 'full', 'heuristic'], default='generation',
                    help='LP reduction: generation (exact, default), full, heuristic (paper)')
    sp.add_argument('--reject-outliers', action='store_true',
                    help='drop isolated spikes by the ratio test before the LP')
    sp.add_argument('--iterations', type=int, help='maximum correction iterations')
    cal = sp.add_mutually_exclusive_group()
    cal.add_argument('--calibrate', nargs='+', metavar='HELDOUT',
                     help='held-out healthy records: store the smallest margin with no alarm')
    cal.add_argument('--cross-validate', type=int, metavar='K',
                     help='K-fold leave-records-out margin over the training records '
                          '(K = number of records: leave-one-record-out)')
    sp.add_argument('-k', type=int, default=3, help='alarm persistence for calibration')
    sp.set_defaults(func=cmd_estimate)

    sp = sub.add_parser('validate', help='check records against an estimate')
    sp.add_argument('model', help='model YAML file')
    sp.add_argument('estimate', help='estimate JSON')
    sp.add_argument('data', nargs='*', help='healthy CSV record(s)')
    sp.add_argument('--faulty', action='append', default=[], metavar='FILE[@ONSET]',
                    help='a record with a known fault (onset time in s for the delay)')
    sp.add_argument('-k', type=int, default=3, help='alarm persistence (default 3)')
    sp.add_argument('--margin', type=float, help="override the estimate's margin")
    sp.set_defaults(func=cmd_validate)

    sp = sub.add_parser('monitor', help='reachable intervals and alarms for a record')
    sp.add_argument('model', help='model YAML file')
    sp.add_argument('estimate', help='estimate JSON from modelerr estimate')
    sp.add_argument('data', help='CSV record to check')
    sp.add_argument('-o', '--output', required=True, help='intervals CSV to write')
    sp.add_argument('-k', type=int, default=3,
                    help='alarm after k consecutive samples outside (default 3)')
    sp.add_argument('--margin', type=float, help="override the estimate's margin factor")
    sp.set_defaults(func=cmd_monitor)

    sp = sub.add_parser('demo', help="the paper's F-16 example end to end")
    sp.add_argument('case', choices=['f16'])
    sp.add_argument('--out', default='demo_out', help='folder for data, estimates, figures')
    sp.add_argument('--seed', type=int, default=0)
    sp.add_argument('--duration', type=float, default=500.0)
    sp.set_defaults(func=cmd_demo)

    sp = sub.add_parser('publish', help='play a CSV record on the configured ROS topics, '
                                        'stamped (needs rclpy)')
    sp.add_argument('data', help='CSV record (e.g. from modelerr simulate)')
    sp.add_argument('--signals', required=True,
                    help="the nodes' params file naming topic and field of every signal")
    sp.add_argument('--model', help='model YAML (default: the shipped F-16 model)')
    sp.add_argument('--rate', type=float, default=1.0,
                    help='times real time (default 1; 0: as fast as possible)')
    sp.add_argument('--start', type=float, default=1000.0,
                    help='stamp of the first sample, seconds (default 1000)')
    sp.add_argument('--wait', type=int, default=1,
                    help='wait for this many subscribers on every topic (default 1)')
    sp.add_argument('--clock', action='store_true', help='publish /clock (for use_sim_time)')
    sp.add_argument('--quiet', action='store_true', help='no progress line')
    sp.set_defaults(func=cmd_publish)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``modelerr``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        for key in ('k', 'iterations', 'window', 'cross_validate'):
            val = getattr(args, key, None)
            if val is not None and val < 1:
                raise UsageError(f'--{key} must be >= 1')
        return int(args.func(args) or 0)
    except ModelerrError as exc:
        print(f'modelerr: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'modelerr: error: {exc.strerror or exc}: {exc.filename or ""}'.rstrip(': '),
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('modelerr: interrupted', file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the user never sees a traceback
        if os.environ.get('MODELERR_DEBUG'):
            raise
        print(f'modelerr: internal error: {type(exc).__name__}: {exc} (set MODELERR_DEBUG=1 '
              'for the traceback and report it)', file=sys.stderr)
        return 1


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
