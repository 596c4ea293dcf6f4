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
The ``modelerr`` command line: simulate, linearize, estimate, monitor, validate, diagnose, demo.

Exit codes: 0 success, 2 bad input (one line on stderr), 1 internal error (no traceback unless
``MODELERR_DEBUG=1``).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import errno
import math
import os
from pathlib import Path
import re
import sys
from typing import Any, Sequence

# one BLAS thread unless the user says otherwise: the products here are skinny (N x 5 by
# 5 x 35), threads gain nothing on them and, on a machine shared with other work, spin
# against each other (measured 20x slower on a loaded 2-core VM). Effective only when numpy
# is first imported here (the ``modelerr`` command).
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

# Start-up: ``modelerr --help`` and ``--version`` import argparse and the error classes only;
# every command imports, inside its functions, the package modules it uses (numpy with the
# first of them): a CSV estimate never loads the bag stack (msg_adapters, the topic router),
# monitor never loads the solver, no command loads the demos, matplotlib, rclpy or dask
# unless it needs them.
from . import __version__  # noqa: E402
from .core.errors import DataError, ModelerrError, UsageError  # noqa: E402
from .core.fileio import (  # noqa: E402
    DIRECT_KINDS, link_target, parent_not_folder, short, special_kind, temp_sibling,
)


def record_messages(*args, **kwargs):
    """Return :func:`modelerr_ros.player.record_messages` (``simulate --bag``; imported here)."""
    from .player import record_messages as messages

    return messages(*args, **kwargs)


# ---------------------------------------------------------------------- commands
def _load_records(model, paths: Sequence[str], args: argparse.Namespace | None = None,
                  sources: list | None = None):
    """
    CSV files and bags (a bag may hold several records: one per continuous stretch).

    ``sources``: a list to which the path each record came from is appended.
    """
    from .bag import is_bag
    from .core.records import read_csv

    recs = []
    for p in paths:
        if is_bag(p):
            recs.extend(_bag_records(model, p, args))
        else:
            recs.append(read_csv(p, model))
        if sources is not None:
            sources.extend([p] * (len(recs) - len(sources)))
    names = [r.name for r in recs]
    if len(set(names)) != len(names):
        recs = [replace(r, name=f'{r.name}#{k}') for k, r in enumerate(recs)]
    return recs


def _bag_records(model, path: str, args: argparse.Namespace | None):
    signals = getattr(args, 'signals', None)
    if not signals:
        from .signals import needs_signals

        raise UsageError(needs_signals(path))
    specs, settings = _signals(model, signals)
    from .bag import read_bag
    from .progress import Stages

    with Stages(Path(path).name, {'messages read': 'messages'}) as stages:
        recs, report = read_bag(model, path, specs, settings,
                                skip_bad_stamps=getattr(args, 'skip_bad_stamps', False),
                                progress=lambda done, total: stages('messages read', done, total))
    for w in report.warnings:
        print(f'modelerr: warning: {w}', file=sys.stderr)
    print(f'{path}: {report.messages} messages -> {report.samples} samples in '
          f'{report.records} record(s)')
    return recs


def cmd_simulate(args: argparse.Namespace) -> int:
    from .bag import write_bag
    from .core.records import write_record_csv
    from .examples import f16

    jsb = args.case == 'jsbsim'
    _check_case_options(args)
    model = f16.f16_model()   # for jsbsim: the same signal names (elevator; theta, q, alpha)
    damage, faults = _simulate_events(args, model)
    if not args.output and not args.bag:
        raise UsageError('give -o FILE.csv and/or --bag DIR')
    _check_outputs({'-o': args.output, '--bag': args.bag}, [args.signals], direct=('-o',))
    _check_format('-o', args.output, ('.csv',), 'a flight CSV')
    specs = _simulate_specs(args, model) if args.bag else None
    if jsb:
        rec, truth, aircraft = _simulate_jsbsim(args, damage)
    else:
        rec = _simulate_f16(args, model, damage, faults)
    if args.bag:
        n = write_bag(args.bag, record_messages(rec, specs, int(round(args.start * 1e9))),
                      storage=args.storage)
        print(f'wrote {args.bag}: {n} messages on {len({s.topic for s in specs})} topics '
              f'({args.storage})')
    if args.output:
        if jsb:
            from .examples import jsbsim

            jsbsim.write_flight_csv(args.output, rec)
        else:
            write_record_csv(args.output, model, rec)
    if jsb:
        extra, dt = _jsbsim_summary(args, aircraft, truth, damage)
    else:
        extra, dt = _f16_summary(args, damage, faults), model.dt
    print(f'simulated {rec.N} samples at {dt} s, seed {args.seed}{extra}'
          + (f'; wrote {args.output}' if args.output else ''))
    return 0


def _simulate_events(args: argparse.Namespace, model) -> tuple[list, list]:
    """Parse ``--damage`` and ``--fault``; refuse an event that is not before the flight's end."""
    from .examples import f16

    if args.case == 'jsbsim':
        from .examples import jsbsim

        damage = [jsbsim.parse_damage(d) for d in args.damage]
        if args.fault:
            raise UsageError('--fault is for simulate f16: a JSBSim flight takes --damage')
    else:
        damage = [f16.parse_damage(d, model) for d in args.damage]
    faults = [f16.parse_fault(text, model) for text in args.fault]
    for what, events in (('--damage', damage), ('--fault', faults)):
        seen = [(getattr(e, 'name', None) or getattr(e, 'target', None) or e.kind, e.time)
                for e in events]
        twice = sorted({f'{n}@{t:g}' for n, t in seen if seen.count((n, t)) > 1})
        if twice:
            raise UsageError(f'{what} changes {", ".join(twice)} twice at one time: give one '
                             'change per time (later ones at later times)')
    if args.duration <= 0:
        raise UsageError('--duration must be > 0 seconds')
    for opt, texts, events, what in (('--damage', args.damage, damage, 'damage'),
                                     ('--fault', args.fault, faults, 'fault')):
        for text, ev in zip(texts, events):
            if ev.time >= args.duration:
                raise UsageError(f'{opt} {text[:100]!r}: the {what} time {ev.time:g} s is not '
                                 f'before the end of the {args.duration:g} s flight: give a '
                                 'time before it, or a longer --duration')
    return damage, faults


def _simulate_specs(args: argparse.Namespace, model) -> list:
    """Return the bag's signals, checked (types, fields) before anything is simulated."""
    signals = args.signals
    if args.case == 'jsbsim' and signals is None:   # the JSBSim models are in degrees
        from .signals import shipped_config

        signals = str(shipped_config('jsbsim_signals.yaml'))
    specs, _ = _signals(model, signals)
    for s in specs:
        s.bind()
    return specs


def _simulate_jsbsim(args: argparse.Namespace, damage: list):
    """Fly the JSBSim aircraft; return the record, the truth and the aircraft's name."""
    from .examples import jsbsim
    from .progress import Progress

    aircraft = jsbsim.check_aircraft(args.aircraft)
    speed, alt = jsbsim.condition(aircraft, args.speed_kt, args.altitude_ft)
    with Progress('simulate', int(round(args.duration / jsbsim.DT)) + 1, 'samples') as bar:
        rec, truth = jsbsim.simulate(aircraft, speed, alt, duration=args.duration,
                                     seed=args.seed, turbulence=args.turbulence,
                                     damage=damage, noise=not args.clean,
                                     progress=bar.callback())
    return rec, truth, aircraft


def _simulate_f16(args: argparse.Namespace, model, damage: list, faults: list):
    """Fly the F-16 simulator; a damage that makes it diverge is refused as a usage error."""
    import numpy as np

    from .examples import f16
    from .progress import Progress

    with np.errstate(all='ignore'):   # a diverging damaged flight is reported below
        try:
            with Progress('simulate', int(round(args.duration / model.dt)) + 1,
                          'samples') as bar:
                rec, _ = f16.simulate(duration=args.duration, seed=args.seed,
                                      damage=damage, noise=args.noise, model=model,
                                      progress=bar.callback(), faults=faults)
        except DataError as exc:
            if 'is not finite' not in str(exc) and 'larger than' not in str(exc):
                raise
            if faults:
                raise UsageError('the faulty flight diverges (values overflow): use a fault '
                                 'value the flight can take (a bias or drift of the '
                                 "signal's own size)") from None
            raise UsageError('the damaged flight diverges (values overflow): use a '
                             'damage factor that keeps the aircraft flyable') from None
    return rec


def _jsbsim_summary(args: argparse.Namespace, aircraft: str, truth, damage: list
                    ) -> tuple[str, float]:
    """Return what the JSBSim flight was (condition, turbulence, damage, noise) and its dt."""
    from .examples import jsbsim

    p = truth['trim']
    extra = (f', {aircraft} at {p.speed_kt:g} kt, {p.altitude_ft:g} ft, turbulence '
             f'{args.turbulence}')
    if args.turbulence != 'none':
        extra += ' (gust sigma N/E/D ' + '/'.join(f'{v:.2f}' for v in truth['gust_sigma'])
        extra += ' ft/s)'
    if damage:
        extra += ', damage ' + ', '.join(f'{d.kind} x{d.factor:g} from {d.time:g} s'
                                         for d in damage)
    if not args.clean:
        extra += ', sensor noise sigma ' + ', '.join(
            f'{k}={v:g}' for k, v in jsbsim.SENSOR_SIGMA.items())
    return extra, jsbsim.DT


def _f16_summary(args: argparse.Namespace, damage: list, faults: list) -> str:
    """Return what the F-16 flight was (damage, faults, noise)."""
    from .examples import f16

    extra = ''
    if damage:
        extra = ', damage ' + ', '.join(f'{d.name} x{d.factor:g} from {d.time:g} s'
                                        for d in damage)
    if faults:
        extra += ', fault ' + ', '.join(
            f'{f.target} {f.mode}' + ('' if f.mode == 'stuck' else f' {f.value:g}')
            + f' from {f.time:g} s' for f in faults)
    if args.noise:
        extra += ', sensor noise sigma ' + ', '.join(f'{k}={v:g}'
                                                     for k, v in f16.NOISE_SIGMA.items())
    return extra


_JSBSIM_ONLY = {'aircraft': '--aircraft', 'speed_kt': '--speed-kt',
                'altitude_ft': '--altitude-ft', 'turbulence': '--turbulence',
                'clean': '--clean'}


def _check_case_options(args: argparse.Namespace) -> None:
    """Refuse options of the other simulation case (f16: --noise; jsbsim: its own)."""
    if args.case == 'jsbsim':
        if args.noise:
            raise UsageError('--noise is for simulate f16; jsbsim flights carry sensor noise '
                             'unless --clean')
        if not args.aircraft:
            raise UsageError('simulate jsbsim needs --aircraft NAME (e.g. c172p, 737)')
        if args.turbulence is None:
            args.turbulence = 'none'
        return
    used = [opt for key, opt in _JSBSIM_ONLY.items() if getattr(args, key) not in (None, False)]
    if used:
        raise UsageError(f'{", ".join(used)} {"is" if len(used) == 1 else "are"} for '
                         'simulate jsbsim, not f16')


def cmd_linearize(args: argparse.Namespace) -> int:
    from .core.fileio import atomic_file
    from .core.model import model_from_dict
    from .examples import jsbsim

    _check_outputs({'-o': args.output}, [])
    _check_format('-o', args.output, ('.yaml', '.yml'), 'a model YAML')
    aircraft = jsbsim.check_aircraft(args.aircraft)
    speed, alt = jsbsim.condition(aircraft, args.speed_kt, args.altitude_ft)
    lin = jsbsim.linearize(aircraft, speed, alt)
    observer = not args.open_loop
    try:
        model_from_dict(jsbsim.model_dict(lin, observer), source=f'jsbsim:{aircraft}')
    except ModelerrError as exc:
        raise UsageError(f'the FGLinearization of {aircraft} at {speed:g} kt, {alt:g} ft is '
                         f'not a usable model: {exc}') from None
    command = (f'modelerr linearize jsbsim {aircraft} --speed-kt {speed:g} --altitude-ft '
               f'{alt:g}' + (' --open-loop' if args.open_loop else '')
               + f' -o {Path(args.output).name}')
    text = jsbsim.model_yaml(lin, command=command, observer=observer)
    with atomic_file(args.output) as fh:
        fh.write(text)
    p = lin.point
    print(f'{aircraft} trimmed at {p.speed_kt:g} kt, {p.altitude_ft:g} ft (alpha '
          f'{p.alpha_deg:.3f} deg, elevator {p.elevator_deg:.3f} deg, FCS gain '
          f'{p.elevator_gain_deg:.4g} deg per unit command); wrote {args.output}')
    return 0


def _options(args: argparse.Namespace):
    from .core.solver import EstimateOptions

    return EstimateOptions(correction=False if args.no_correction else None,
                           variation=args.variation, window=args.window, lp_method=args.lp,
                           reject_outliers=args.reject_outliers,
                           iterations=args.iterations,
                           false_alarm_risk=_alpha(args))


def _alpha(args: argparse.Namespace) -> float:
    """Return ``--false-alarm-risk`` (0.05 where it is not given or the command has none)."""
    alpha = getattr(args, 'false_alarm_risk', None)
    return 0.05 if alpha is None else alpha


def _parse_noise(texts: str | Sequence[str]) -> dict[str, float]:
    """
    Parse ``'theta=6e-4,q=9e-4'`` into {'theta': 6e-4, 'q': 9e-4} (the model checks them).

    ``texts``: one ``--noise`` value or several (the option repeated); an output named twice
    is refused, whichever value would have won.
    """
    out: dict[str, float] = {}
    for text in [texts] if isinstance(texts, str) else texts:
        for part in text.split(','):
            name, sep, value = part.partition('=')
            try:
                if not sep:
                    raise ValueError
                val = _strict_float(value)
            except ValueError:
                raise UsageError(f'--noise {short(text)}: write OUTPUT=VALUE pairs separated '
                                 'by commas, e.g. theta=6e-4,q=9e-4') from None
            key = name.strip()
            if key in out:
                raise UsageError(f'--noise names {key!r} twice ({key}={out[key]:g} and '
                                 f'{key}={val:g}): give each output once')
            out[key] = val
    return out


def _file_digest(path: Path) -> str:
    """SHA-256 of a file, or of a folder's files (names and bytes) in sorted order."""
    import hashlib

    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(q for q in path.rglob('*') if q.is_file())
    for q in files:
        if q != path:
            h.update(str(q.relative_to(path)).encode() + b'\0')
        with open(q, 'rb') as fh:
            for block in iter(lambda: fh.read(1 << 20), b''):
                h.update(block)
    return h.hexdigest()


def _check_distinct_records(groups: Sequence[tuple[str, str, Sequence[str] | None, str]]
                            ) -> None:
    """
    Refuse a record given twice: the same path (resolved, or a hard link) or the same bytes.

    ``groups``: per list of record paths its option (``DATA``, ``--calibrate``,
    ``--faulty``), what its records are (``training record``), the paths, and the fix when a
    later group repeats one of its records. A record counted twice weighs twice in the fit,
    and one held out or called faulty that is also a training or healthy record proves
    nothing. Paths that do not exist (globs, typing errors) are left to the reader.
    """
    seen: list[tuple[str, str, str, Path, tuple]] = []
    digests: dict[Path, str] = {}

    def size_key(p: Path) -> tuple:
        if p.is_file():
            return ('file', p.stat().st_size)
        return ('folder', tuple(sorted((str(q.relative_to(p)), q.stat().st_size)
                                       for q in p.rglob('*') if q.is_file())))

    def digest(p: Path) -> str:
        if p not in digests:
            digests[p] = _file_digest(p)
        return digests[p]
    for role, noun, paths, fix in groups:
        for text in paths or ():
            p = Path(text)
            try:
                if not p.exists():
                    continue
                key = size_key(p)
                for role0, noun0, text0, p0, key0 in seen:
                    if p.resolve() == p0.resolve() or os.path.samefile(p, p0):
                        how = 'the same file'
                    elif key == key0 and digest(p) == digest(p0):
                        how = 'identical content'
                    else:
                        continue
                    if role == role0:
                        raise UsageError(f'{role} {short(text)} is the same record as '
                                         f'{short(text0)} ({how}): give each record once (a '
                                         'repeated record counts twice)')
                    raise UsageError(f'{role} {short(text)} is the same record as the {noun0} '
                                     f'{short(text0)} ({how}): {fix}')
            except OSError:
                continue
            seen.append((role, noun, text, p, key))


def _check_distinct_samples(groups: Sequence[tuple[str, Sequence[Any], Sequence[str], str]]
                            ) -> None:
    """
    Refuse a record whose samples are another record's, or a stretch of another's.

    ``groups``: per option (``DATA``, ``--calibrate``) its records, the path each came from
    and the fix when a later group repeats one. Compared by value (the inputs and outputs,
    sample by sample), so a copy with CRLF line endings, a truncated copy (``head -900``) or
    one shifted in time is found where :func:`_check_distinct_records` (paths and bytes)
    cannot: such a record weighs twice in the fit and, held out, is no unseen flight.
    """
    from .core.records import stretch_within

    flat = [(role, rec, src, fix) for role, recs, srcs, fix in groups
            for rec, src in zip(recs, srcs)]
    for i, (role, a, sa, fix) in enumerate(flat):
        for role0, b, sb, _ in flat[:i]:
            for x, sx, y, sy in ((a, sa, b, sb), (b, sb, a, sa)):
                at = stretch_within(x, y)
                if at is None:
                    continue
                what = ('holds the same samples as' if x.N == y.N else
                        f'holds samples {at}-{at + x.N - 1} of')
                fix_ = (fix if role != role0 and fix else
                        'give each record once (a repeated record counts twice)')
                raise UsageError(f'{role} {short(sa)}: record {a.name!r} and record {b.name!r} '
                                 f'({short(sb)}): {x.name!r} {what} {y.name!r} ({y.N} samples; '
                                 f'compared by value, not bytes): {fix_}')


def _learn_process_noise(model, records, args: argparse.Namespace):
    """Return the model with the process noise learned from ``records`` (``learn``)."""
    from .core.disturbance import learn_process_noise

    if getattr(args, 'tune_observer', False):
        raise UsageError('--tune-observer picks a process-noise scale, but the model file '
                         'says process_noise: learn: use one or the other')
    fit = learn_process_noise(model, records)
    values = ', '.join(f'{s}={w:.3g}' for s, w in zip(model.states, fit.W))
    sd = ', '.join(f'{o}={v:.3g}' for o, v in zip(model.outputs, fit.innovation_sd))
    print(f'process noise learned from {len(records)} record(s) ({fit.samples} samples): '
          f'{values} (variance per state per sample); innovation sd {sd}', flush=True)
    if fit.at_bound:
        print(f'note: the process noise of {list(fit.at_bound)} ended at the edge of its search '
              'range: the records do not pin it down', flush=True)
    return model.with_observer(fit.settings(model.observer))


def _window_risk(risk: float, extrapolated: bool) -> str:
    """Say what a window-test margin's false-alarm risk per record is."""
    if not math.isfinite(risk):
        return '(the largest ratio: too few to state a risk)'
    return f'(risk per record {risk:.2g}{", EXTRAPOLATED" if extrapolated else ""})'


def _with_window_test(est, records, alpha: float):
    """Return ``est`` with its window test calibrated on ``records``, said on the console."""
    from .core.disturbance import with_window_test

    est = with_window_test(est, records, alpha)
    dm = est.disturbance
    frac = ', '.join(f'{r.name} {100 * f:.0f} %' for r, f in zip(records, dm.disturbed_fraction))
    print(f'disturbance: samples disturbed (no LP rows; their intervals add {dm.z:g} local '
          f'scales) per record: {frac}', flush=True)
    folds = ', '.join(f'{f:.3g}' for f in dm.folds) or 'fewer than 3 records: none'
    stretches = ', '.join(f'{f:.3g}' for f in dm.folds_disturbed) or 'fewer than 2: none'
    print(f'window test over {dm.window * est.model.dt:g} s: margin {dm.margin:.4g} in calm air '
          f'{_window_risk(dm.risk_calm, dm.extrapolated_calm)} (leave-one-record-out ratios: '
          f'{folds}), {dm.margin_disturbed:.4g} in disturbance '
          f'{_window_risk(dm.risk_disturbed, dm.extrapolated_disturbed)} (leave-one-stretch-out: '
          f'{stretches})', flush=True)
    return est


def _tuning(args: argparse.Namespace) -> bool:
    """Tell whether ``estimate`` chooses settings (``--tune-observer``, ``--tune-allowance``)."""
    return bool(getattr(args, 'tune_observer', False)) \
        or getattr(args, 'tune_allowance', None) is not None


def _parse_sigmas(text: str) -> tuple[float, ...]:
    """``--tune-allowance 3,4,5``: noise allowances in sensor sigmas, each > 0."""
    try:
        vals = tuple(_strict_float(v) for v in text.split(','))
    except ValueError:
        vals = ()
    if not vals or len(vals) > 50 or not all(math.isfinite(v) and 0 < v <= 100 for v in vals):
        raise UsageError(f'--tune-allowance {short(text)}: give noise allowances in sensor '
                         'sigmas, each > 0 and <= 100, separated by commas, e.g. 3,4,5')
    return vals


def _check_tune_options(args: argparse.Namespace) -> None:
    """Tuning options that do not go together (before any work)."""
    if not _tuning(args):
        if getattr(args, 'detect_window', None) is not None:
            raise UsageError('--detect-window is for --tune-observer or --tune-allowance: add '
                             'one of them or leave it out')
        return
    if args.calibrate:
        raise UsageError('--calibrate sets the margin on held-out records, --tune-observer and '
                         '--tune-allowance set it from the records left out of the estimate: '
                         'use one or the other')
    if args.tune_allowance is not None:
        _parse_sigmas(args.tune_allowance)


def _tune(model, records, opts, args: argparse.Namespace):
    """
    Choose the process-noise scale and/or noise allowance for the smallest detectable change.

    Prints the grid; returns the model with the chosen setting and ``(selection, folds)``.
    """
    from .core.detect import candidate_model, DEFAULT_WINDOW_S, select_setting
    from .core.validate import TUNE_GRID
    from .report import table

    sigmas = None if args.tune_allowance is None else _parse_sigmas(args.tune_allowance)
    scales = TUNE_GRID if args.tune_observer else None
    folds = len(records) if args.cross_validate is None else args.cross_validate
    alpha = _alpha(args)
    seconds = DEFAULT_WINDOW_S if args.detect_window is None else args.detect_window
    window = max(args.k, int(round(seconds / model.dt)))
    sel = select_setting(model, records, opts, args.k, folds, alpha, scales=scales,
                         sigmas=sigmas, window=window)
    head = (['process noise scale'] if scales else []) + (['allowance (sigmas)'] if sigmas
                                                          else [])
    head += ['margin', 'stated risk', 'extrapolated', *[f'{q} %' for q in model.entry_names],
             'median %', 'note']
    rows = []
    for i, r in enumerate(sel.rows):
        row = ([f'{r.scale:.0e}'] if scales else []) + ([f'{r.sigmas:g}'] if sigmas else [])
        if r.error:
            row += ['-'] * (3 + model.Q + 1) + [r.error]
        else:
            row += [f'{r.margin:.4g}', f'{r.risk.per_record:.2g}',
                    'yes' if r.risk.extrapolated else 'no',
                    *[_percent(c) for c in r.detect.change], _percent(r.detect.summary),
                    'chosen' if i == sel.chosen else '']
        rows.append(row)
    print(f'smallest entry change (% of its value, median over onsets every 10 s of the '
          f'left-out records) that raises an alarm within {window * model.dt:g} s, at the '
          f'margin for a false-alarm risk of {alpha:g} per record ({folds} folds):', flush=True)
    print(table(head, rows), flush=True)
    best = sel.best
    return candidate_model(model, best.scale, best.sigmas), (sel, folds)


def _percent(c: float) -> str:
    return f'{100 * c:.3g}' if math.isfinite(c) else 'not found'


def _tune_note(sel, args: argparse.Namespace) -> str:
    """Say what was chosen, and where the choice lies at an edge of a grid."""
    best = sel.best
    what = []
    if best.scale is not None:
        what.append(f'observer process noise scale {best.scale:.0e}')
    if best.sigmas is not None:
        what.append(f'noise allowance {best.sigmas:g} sensor sigmas')
    note = (f'{" and ".join(what)}: the smallest detectable entry change (median over entries '
            f'{100 * best.summary:.3g} %) at the stated false-alarm risk')
    if sel.edges:
        note += (f'; the choice is at {" and ".join(sel.edges)}: a wider grid may do better '
                 '(the grid does not bracket the best setting)')
    return note


def cmd_estimate(args: argparse.Namespace) -> int:
    from .core.solver import estimate
    from .core.stream import samples_path, save_samples
    from .progress import Stages
    from .report import estimate_table

    _check_estimate_args(args)
    if _fleet_wanted(args):
        return _estimate_fleet(args)
    if args.skip_bad:
        raise UsageError('--skip-bad needs --workers N or --dask ADDRESS')
    model, records, sources = _estimate_inputs(args)
    opts = _options(args)
    warm = _warmup_samples(model, args)
    tuned = None
    learned = model.observer is not None and model.observer.learn
    if getattr(args, 'false_alarm_risk', None) is not None and args.cross_validate is None \
            and not _tuning(args) and not learned:
        raise UsageError('--false-alarm-risk needs --cross-validate N: the risk is stated from '
                         'the records left out of the estimate (add --cross-validate)')
    if learned:
        model = _learn_process_noise(model, records, args)
        opts = replace(opts, disturbance=True)
    if _tuning(args):
        if warm:
            raise UsageError('--start-state estimate cannot be combined with --tune-observer '
                             'or --tune-allowance yet')
        model, tuned = _tune(model, records, opts, args)
    x0s, warmups = _estimate_start(model, records, warm, args)
    with Stages('estimate', {'sensitivities': 'records', 'correction': 'iterations',
                             'LP rounds': 'rounds'}) as stages:
        est = estimate(model, records, opts, x0s=x0s, warmups=warmups, progress=stages)
    if learned:
        est = _with_window_test(est, records, opts.false_alarm_risk)
    est, note = _estimate_margin(est, model, records, sources, opts, tuned, args)
    est, restart_note = _with_restart(replace(est, k=args.k), records, warm)
    # the samples beside the estimate let the estimator node resume from it (keep earlier rows)
    _save_pair(args.output, est.save, samples_path(args.output),
               lambda p: save_samples(p, [(r, None if x0s is None else x0s[i], warm)
                                          for i, r in enumerate(records)], model))
    print(estimate_table(est))
    print(f'records: {", ".join(f"{r.name} ({r.samples})" for r in est.records)}')
    for line in (note, restart_note):
        if line:
            print(line)
    print(f'wrote {args.output} (samples: {samples_path(args.output)})')
    return 0


def _check_estimate_args(args: argparse.Namespace) -> None:
    """Check estimate's options and output before any record is read."""
    from .core.stream import samples_path

    _check_risk_option(args)
    _check_tune_options(args)
    # an estimate goes with a samples file beside it: regular files only, both renamed in
    _check_outputs({'-o': args.output}, [], direct=())     # before the samples file's name
    _check_outputs({'-o': args.output, 'samples file': samples_path(args.output)},
                   [args.model, *args.data, *(args.calibrate or []), args.signals], direct=())
    _check_format('-o', args.output, ('.json',), 'an estimate')
    _check_distinct_records([
        ('DATA', 'training record', args.data, ''),
        ('--calibrate', 'held-out record', args.calibrate,
         'calibrate on held-out flights the estimate is not made from')])
    _warmup_samples(None, args)   # --warmup without --start-state estimate: before reading


def _estimate_inputs(args: argparse.Namespace):
    """Return the model (with ``--noise``), the training records and their sources."""
    from .core.model import load_model

    model = load_model(args.model)
    if args.noise:
        if getattr(args, 'tune_allowance', None) is not None:
            raise UsageError('--noise sets the noise allowance and --tune-allowance chooses it: '
                             'use one or the other')
        model = model.with_noise(_parse_noise(args.noise))
    sources: list[str] = []
    records = _load_records(model, args.data, args, sources)
    _check_distinct_samples([('DATA', records, sources, '')])
    return model, records, sources


def _estimate_start(model, records, warm: int, args: argparse.Namespace):
    """Return each record's fitted initial state and warm-up (both None: from ``x0``)."""
    if not warm:
        return None, None
    from .core.initial import estimate_x0

    if args.calibrate or args.cross_validate is not None:
        raise UsageError('--start-state estimate cannot be combined with --calibrate or '
                         '--cross-validate yet')
    return ([estimate_x0(model, r.u[:warm], r.y[:warm]) for r in records],
            [warm] * len(records))


def _estimate_margin(est, model, records, sources, opts, tuned, args: argparse.Namespace):
    """Return ``est`` with the margin of the tuning, ``--calibrate`` or ``--cross-validate``."""
    named = [(r.name, r.N, src) for r, src in zip(records, sources)]
    if tuned is not None:
        sel, folds = tuned
        est, note = _with_risk(est, named, sel.best.scores, args, folds=folds)
        return est, _tune_note(sel, args) + '\n' + note
    if args.calibrate:
        from .core.validate import calibrate

        held_sources: list[str] = []
        held = _load_records(model, args.calibrate, args, held_sources)
        _check_distinct_samples([
            ('DATA', records, sources, ''),
            ('--calibrate', held, held_sources,
             'calibrate on held-out flights the estimate is not made from')])
        margin = calibrate(est, held, args.k)
        return est.with_margin(margin), (f'margin {margin:.4g}: the smallest with no alarm '
                                         f'(k={args.k}) on the {len(held)} held-out record(s)')
    if args.cross_validate is not None:
        from .core.validate import left_out_scores

        scores = left_out_scores(model, records, opts, args.k, args.cross_validate)
        return _with_risk(est, named, scores, args)
    return est, ''


def _with_restart(est, records, warm: int):
    """
    Return ``est`` with its restart factor measured on ``records``, and the line saying it.

    ``warm``: the warm-up of the records' own initial-state fit (0: they start at ``x0``); a
    start mid-flight is fitted to the same warm-up (the default one when 0). The line is
    printed after the files are written (a closed stdout must not cost the estimate).
    """
    from .core.initial import warmup_samples
    from .core.validate import restart_factor

    W = warm or warmup_samples(est.model.dt, DEFAULT_WARMUP)
    try:
        est = restart_factor(est, records, W, k=est.k if est.k is not None else DEFAULT_K)
    except DataError as exc:
        print(f'warning: {exc}; a record that starts mid-flight is monitored with the margin '
              f'{est.margin:.4g}', file=sys.stderr)
        return est, ''
    if not est.restart_cuts:
        return est, ('no restart factor: the records are too short for a start mid-flight '
                     f'({W * est.model.dt:g} s warm-up and the time judged after it); a record '
                     f'started mid-flight will be monitored with the margin {est.margin:.4g} '
                     'only, measured on no start')
    how = ('the predictor started from x0' if est.gain is not None
           else f'the state fitted to {W * est.model.dt:g} s of outputs')
    return est, (f'a record that starts mid-flight ({how}) is monitored with margin '
                 f'{est.restart_margin:.4g} (x{est.restart_factor:.3g}: the most that '
                 f'{est.restart_cuts} such starts within these records needed)')


def _check_risk_option(args: argparse.Namespace) -> None:
    """``--false-alarm-risk``: in (0, 1) (before any work)."""
    alpha = getattr(args, 'false_alarm_risk', None)
    if alpha is None:
        return
    if not (math.isfinite(alpha) and MIN_RISK <= alpha < 1.0):
        raise UsageError(f'--false-alarm-risk must be >= {MIN_RISK:g} and < 1, a probability '
                         f'per record such as 0.05 (got {alpha!r:.40})')


def _with_risk(est, records: Sequence[tuple[str, int, str]], scores: Sequence[float],
               args: argparse.Namespace, folds: int | None = None):
    """
    Set the margin for ``--false-alarm-risk`` from the left-out scores; the note to print.

    ``records``: (name, samples, source) per training record, in the order of ``scores``;
    ``folds``: the folds they were left out in (default ``--cross-validate``).
    """
    from .core.risk import false_alarm_risk, max_score_risk, records_needed
    from .core.validate import fold_margins

    alpha = _alpha(args)
    folds = args.cross_validate if folds is None else folds
    names = [r[0] for r in records]
    worst, per = fold_margins(names, scores, folds)
    shared: dict[str, list[str]] = {}
    for name, _, src in records:
        shared.setdefault(src, []).append(name)
    shared = {src: ns for src, ns in shared.items() if len(ns) > 1}
    if shared:
        src, ns = next(iter(shared.items()))
        more = f' (and {len(shared) - 1} more source(s))' if len(shared) > 1 else ''
        print(f'modelerr: warning: records {", ".join(ns[:4])}{" ..." if len(ns) > 4 else ""} '
              f'come from one source, {src}{more}: pieces of one flight are not independent '
              'flights, so the stated false-alarm risk is too optimistic; give one record per '
              'flight', file=sys.stderr)
    dt = est.model.dt
    risk = false_alarm_risk(scores, alpha, hours=[r[1] * dt / 3600.0 for r in records])
    n, need = risk.records, records_needed(alpha)
    per_rec = ', '.join(f'{s:.3g}' for s in scores)
    hour = ''
    if math.isfinite(risk.per_hour):
        hour = (f'; {risk.per_hour:.2g} per flight hour, records of '
                f'{risk.per_record / risk.per_hour:.3g} h on average')
    bound = max_score_risk(n) if risk.extrapolated else risk.per_record
    note = (f'margin {risk.margin:.4g}: a new flight like these alarms with probability <= '
            f'{bound:.2g} ({n} records; {need} needed for {alpha:g})')
    if risk.extrapolated:
        note += (f'\n  EXTRAPOLATED to {alpha:g} per record{hour}: an exponential tail fitted '
                 f"to the {n} left-out scores, a model's statement, not a bound")
    else:
        note += f'\n  order statistics of the left-out scores{hour}'
    note += (f'\n  left-out scores (k={args.k}): {per_rec}; no alarm on any left-out fold of '
             f'{folds} with margin {worst:.4g}')
    return est.with_false_alarm(replace(risk, over='records')), note


def _fleet_wanted(args: argparse.Namespace) -> bool:
    if getattr(args, 'workers', None) is not None and getattr(args, 'dask', None):
        raise UsageError('give --workers N (a local cluster) or --dask ADDRESS (a running '
                         'scheduler), not both')
    return getattr(args, 'workers', None) is not None or bool(getattr(args, 'dask', None))


def _fleet(args: argparse.Namespace):
    from .fleet import Fleet  # local: only --workers / --dask need it (see the imports above)

    return Fleet(workers=args.workers, address=args.dask)


def _estimate_fleet(args: argparse.Namespace) -> int:
    """``estimate`` on a Dask cluster: records read and processed on the workers."""
    from .core.model import load_model
    from .report import estimate_table

    model = load_model(args.model)
    if args.noise:
        model = model.with_noise(_parse_noise(args.noise))
    if model.observer is not None and model.observer.learn:
        raise UsageError('process_noise: learn is not available with --workers or --dask yet: '
                         'estimate without them (the disturbance is learned in this process)')
    warm = _warmup_samples(model, args)
    if warm and (_tuning(args) or args.calibrate or args.cross_validate is not None):
        raise UsageError('--start-state estimate cannot be combined with --tune-observer, '
                         '--calibrate or --cross-validate yet')
    if _tuning(args):
        raise UsageError('--tune-observer and --tune-allowance are not available with '
                         '--workers or --dask yet: tune without them, then estimate with the '
                         'chosen settings in the model file')
    opts = _options(args)
    with _fleet(args) as fleet:
        records, skipped = fleet.read(model, args.data, args.signals, args.skip_bad,
                                      args.skip_bad_stamps)
        note = ''
        est = fleet.estimate(model, records, opts, warmups=[warm] * len(records))
        if args.calibrate:
            held, skipped_held = fleet.read(model, args.calibrate, args.signals, args.skip_bad,
                                            args.skip_bad_stamps)
            skipped += skipped_held
            margin = fleet.calibrate(est, held, args.k)
            est = est.with_margin(margin)
            note = (f'margin {margin:.4g}: the smallest with no alarm (k={args.k}) on the '
                    f'{len(held)} held-out record(s)')
        elif args.cross_validate is not None:
            scores = fleet.left_out_scores(model, records, opts, args.k, args.cross_validate)
            est, note = _with_risk(est, [(r.name, r.samples, r.source) for r in records],
                                   scores, args)

    est = replace(est, records_skipped=tuple(skipped), k=args.k)
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    est.save(args.output)
    print(estimate_table(est))
    print(f'records: {len(est.records)} ({sum(r.samples for r in est.records)} samples)')
    if skipped:
        print(f'records skipped (unreadable): {", ".join(skipped)}')
    if note:
        print(note)
    print('no restart factor: --workers/--dask do not measure it yet; a record started '
          f'mid-flight will be monitored with the margin {est.margin:.4g} only, measured on no '
          'start')
    print(f'wrote {args.output} (no samples file: the records stay where they are)')
    return 0


def _save_pair(path: str, save, path2: Path, save2) -> None:
    """
    Write two files that belong together (estimate and samples): both or neither.

    Each is written to a hidden temporary file beside its target; only when both are complete
    are they renamed over the targets, so a failure leaves the old pair (or nothing).
    """
    for p in (path, path2):       # never renamed over a FIFO or device
        kind = special_kind(p)
        if kind is not None:
            raise OSError(errno.EINVAL, f'is {kind}, not a file to write', str(p))
    path, path2 = str(link_target(path)), link_target(path2)   # a link stays a link
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    tmp, tmp2 = temp_sibling(path), temp_sibling(path2)
    try:
        save(tmp)
        save2(tmp2)
        os.replace(tmp2, path2)
        os.replace(tmp, path)
    finally:
        for t in (tmp, tmp2):
            if os.path.lexists(t):
                os.unlink(t)


def _check_outputs(outputs: dict[str, str | Path | None],
                   inputs: Sequence[str | Path | None], direct: Sequence[str] = ('-o',)
                   ) -> None:
    """
    Refuse, before anything is read or written, an output that is one of the inputs.

    Paths are compared resolved (symbolic links, ``..``) and by inode (hard links). Refused
    too: an empty name, an existing folder, a path under a file, and a special file, except
    a FIFO or character device (``/dev/null``) for the outputs named in ``direct``, which are
    written to in place.
    """
    ins = [Path(p) for p in inputs if p]
    for p in list(ins):         # an estimate's samples file is part of that input (the
        if p.suffix.lower() == '.json':    # name of core.stream.samples_path; stream imports
            ins.append(p.with_name(p.stem + '.samples.npz'))   # the solver, monitor must not)
    outs = {}
    for k, v in outputs.items():
        if v is not None and not str(v).strip():
            raise UsageError(f'{k} {short(str(v))} is an empty name: give a file name')
        if v:
            outs[k] = Path(v)
    for what, out in outs.items():
        _check_output_path(what, out, what in direct)
        for inp in ins:
            if _same_path(out, inp):
                raise UsageError(f'{what} {short(str(out))} is also an input ({short(str(inp))}):'
                                 ' choose another output name (inputs are never overwritten)')
    keys = list(outs)
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            if _same_path(outs[a], outs[b]):
                raise UsageError(f'{a} and {b} are the same path {short(str(outs[a]))}')


def _same_path(a: Path, b: Path) -> bool:
    """Tell whether two paths name one file (resolved, or by inode for hard links)."""
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists()
                                              and os.path.samefile(a, b))
    except (OSError, RuntimeError):   # RuntimeError: a symbolic link loop
        return False


def _check_output_path(what: str, out: Path, direct: bool) -> None:
    """Refuse an output that is a folder, a special file it cannot write, or under a file."""
    kind = special_kind(out)
    if kind == 'a folder' or out.name in ('', '.', '..'):
        raise UsageError(f'{what} {short(str(out))} is an existing folder: give a new name')
    if kind is not None and (not direct or kind not in DIRECT_KINDS):
        raise UsageError(f'{what} {short(str(out))} is {kind}, which {what} cannot be '
                         'written to: give a new name'
                         + (' (or a regular file, FIFO or character device)' if direct else ''))
    bad = parent_not_folder(out)
    if bad is not None:
        raise UsageError(f'{what} {short(str(out))}: {short(str(bad))} is a file, not a '
                         'folder; choose another path')


# the file formats the commands read or write, by extension: an output named for another
# one of them is refused (a CSV in a .npz, a CSV over a model's .yaml)
_FORMATS = {'.csv': 'CSV', '.npz': 'NumPy .npz', '.json': 'JSON', '.yaml': 'YAML',
            '.yml': 'YAML', '.png': 'PNG', '.pdf': 'PDF', '.svg': 'SVG', '.mcap': 'MCAP',
            '.db3': 'SQLite', '.bin': 'samples log'}


def _check_format(what: str, path: str | Path | None, writes: Sequence[str], content: str
                  ) -> None:
    """
    Refuse an output whose extension names another format than the one written to it.

    ``writes``: the extensions the command writes (their format chosen by the extension
    where there are several). A name with no extension or one that names no format of the
    commands (``.txt``) is taken, as is a FIFO or character device (``-o /dev/null``). An
    existing estimate file (JSON of format ``modelerr-estimate/1``) is overwritten by
    ``estimate`` only, an existing model YAML (``dt``, ``states``, ``outputs``, ``A``, ``C``
    keys) by ``linearize`` only, whatever their names: ``content`` names what is written.
    """
    if not path or special_kind(path) is not None:
        return
    p = Path(path)
    ext = p.suffix.lower()
    if ext in _FORMATS and ext not in writes:
        raise UsageError(f'{what} {short(str(p))}: the name says {_FORMATS[ext]} but {content} '
                         f'is written: give a {" or ".join(writes)} file name')
    try:
        with open(p, 'rb') as fh:
            head = fh.read(1 << 16)
    except OSError:
        return
    import re

    from .core.estimate import FORMAT

    kind = None
    if head.lstrip().startswith(b'{') and f'"{FORMAT}"'.encode() in head:
        kind = 'an estimate'
    elif len(set(re.findall(rb'(?m)^(dt|states|outputs|A|C):', head))) >= 4:
        kind = 'a model YAML'
    if kind is not None and kind != content:
        raise UsageError(f'{what} {short(str(p))} is {kind} file: {content} is not written over '
                         f'{kind}; give another name (or delete the file first)')


def _faulty(text: str) -> tuple[str, float | None]:
    path, sep, onset = text.rpartition('@')
    if not sep:
        return text, None
    try:
        value = _strict_float(onset)
    except ValueError:
        raise UsageError(f'--faulty {text[:200]!r}: expected FILE or FILE@ONSET_SECONDS') \
            from None
    if not (math.isfinite(value) and value >= 0):
        raise UsageError(f'--faulty {text[:200]!r}: the onset must be a finite number of seconds '
                         '>= 0')
    return path, value


def _check_onset(text: str, onset: float | None, name: str, start: float, end: float) -> None:
    """Refuse a fault onset outside the faulty record's time (no delay can be measured)."""
    if onset is not None and onset < start:
        raise UsageError(f'--faulty {text[:200]!r}: the onset {onset:g} s is before the start '
                         f'of record {name!r} ({start:g} s; it ends at {end:g} s): give the '
                         "onset in the record's time")
    if onset is not None and onset > end:
        raise UsageError(f'--faulty {text[:200]!r}: the onset {onset:g} s is after the end of '
                         f'record {name!r} ({end:g} s; it starts at {start:g} s): give the '
                         "onset in the record's time")


def _model_and_estimate(args: argparse.Namespace):
    """Load the model file and the estimate made for it, with an optional margin override."""
    from .core.estimate import Estimate
    from .core.model import load_model

    model = load_model(args.model)
    est = Estimate.load(args.estimate)
    est.check_model(model)
    args.risk_dropped = ''      # why the estimate's stated false-alarm risk is not used
    if args.margin is not None:
        stated = est.false_alarm is not None
        est = est.with_margin(args.margin)
        if stated and est.false_alarm is None:
            args.risk_dropped = (f'--margin {args.margin:g} overrides the margin the '
                                 "estimate's false-alarm risk was stated for: the stated risk "
                                 'is dropped')
            print(f'note: {args.risk_dropped}')
    return model, est


def _with_k(est, args: argparse.Namespace):
    """
    Set ``args.k`` to the estimate's ``k`` when not given (older files: 3); return ``est``.

    A ``-k`` other than the one the estimate's false-alarm risk was stated for drops that
    risk (it does not hold for another persistence), with a note.
    """
    if args.k is None:
        args.k = est.k if est.k is not None else DEFAULT_K
    elif est.k is not None and args.k != est.k and est.false_alarm is not None:
        args.risk_dropped = (f'-k {args.k} is not the k={est.k} the estimate was made with: its '
                             'stated false-alarm risk does not hold for it and is dropped')
        print(f'note: {args.risk_dropped}')
        return replace(est, false_alarm=None)
    return est


def cmd_validate(args: argparse.Namespace) -> int:
    if not args.data and not args.faulty:
        raise UsageError('nothing to validate: give healthy DATA record(s) and/or --faulty '
                         'FILE[@ONSET]')
    faulty_args = [_faulty(text) for text in args.faulty]
    _check_distinct_records([
        ('DATA', 'healthy record', args.data, ''),
        ('--faulty', 'faulty record', [path for path, _ in faulty_args],
         'a record is either healthy (DATA) or faulty (--faulty)')])
    _warmup_samples(None, args)
    model, est = _model_and_estimate(args)
    est = _with_k(est, args)
    est, margin_line = _for_start(est, args)
    run = _validate_fleet if _fleet_wanted(args) else _validate_here
    healthy, faulty, diagnoses, trained = run(args, model, est, faulty_args)
    print(f'estimate margin {est.margin:g}, k={args.k}' if not margin_line
          else f'{margin_line}, k={args.k}')
    if healthy:
        _print_healthy(est, healthy, trained, getattr(args, 'risk_dropped', ''))
    if faulty:
        _print_faulty(faulty, diagnoses)
    W = _warmup_samples(est.model, args)
    if W:
        print(f'the first {W} samples ({W * est.model.dt:g} s, warm-up) of each record fit its '
              'state and give no alarm test; not counted as not monitored')
    _warn_unmonitored(sum(v.unmonitored for v in healthy + faulty),
                      sum(v.samples for v in healthy + faulty))
    return 0


def _trained_on(est, recs) -> list[str]:
    """
    Return the names of the records in ``recs`` that trained ``est``.

    A record is taken for a training record when its name, sample count, start and end are
    those of one of the estimate's records (the estimate keeps no more of them).
    """
    seen = {(r.name, r.samples): (r.start, r.end) for r in est.records}
    out = []
    for rec in recs:
        if hasattr(rec, 'time'):        # a record here, or one held on a fleet's workers
            n, start, end = len(rec.time), float(rec.time[0]), float(rec.time[-1])
        else:
            n, start, end = rec.samples, rec.start, rec.end
        times = seen.get((rec.name, n))
        if times is not None and abs(times[0] - start) <= 1e-6 \
                and abs(times[1] - end) <= 1e-6:
            out.append(rec.name)
    return out


def _validate_fleet(args, model, est, faulty_args):
    """Validate on the workers of ``--workers`` / ``--dask``; diagnose here."""
    if args.start_state == 'estimate':
        raise UsageError('--start-state estimate cannot be combined with --workers or '
                         '--dask in validate yet: leave out one of them')
    with _fleet(args) as fleet:
        healthy, trained = [], []
        if args.data:
            recs, _ = fleet.read(model, args.data, args.signals, args.skip_bad,
                                 args.skip_bad_stamps)
            trained = _trained_on(est, recs)
            healthy = fleet.validate(est, recs, args.k)
        faulty = []
        for (path, onset), text in zip(faulty_args, args.faulty):
            recs, _ = fleet.read(model, [path], args.signals, False, args.skip_bad_stamps)
            _check_onset(text, onset, recs[0].name, recs[0].start, recs[0].end)
            faulty.extend(fleet.validate(est, recs[:1], args.k, [onset]))
    # the diagnosis runs here, on the faulty records read once more (a few flights)
    diagnoses = [_diagnosis(est, _load_records(model, [path], args)[0], onset, args.k)
                 for path, onset in faulty_args]
    return healthy, faulty, diagnoses, trained


def _validate_here(args, model, est, faulty_args):
    """Validate in this process, the healthy records, then each faulty one and its diagnosis."""
    if args.skip_bad:
        raise UsageError('--skip-bad needs --workers N or --dask ADDRESS')
    from .core.validate import validate_record
    from .progress import Stages

    warm = _warmup_samples(est.model, args)

    def warm_part(v):
        """Uncount the warm-up's samples: masked on purpose, not 'not monitored'."""
        return replace(v, unmonitored=max(0, v.unmonitored - warm)) if warm else v

    with Stages('validate', {'healthy records': 'records', 'faulty records': 'records'}
                ) as stages:
        sources: list[str] = []
        raw = _load_records(model, args.data, args, sources)
        _check_distinct_samples([('DATA', raw, sources, '')])
        seen = [('DATA', raw, sources, '')]
        recs, x0s = _warm(est.model, raw, args)
        healthy = []
        stages('healthy records', 0, len(recs))
        for i, rec in enumerate(recs):
            healthy.append(warm_part(validate_record(est, rec, args.k,
                                                     x0=None if x0s is None else x0s[i])))
            stages('healthy records', len(healthy), len(recs))
        faulty, diagnoses = [], []
        for (path, onset), text in zip(faulty_args, args.faulty):
            rec = _load_records(model, [path], args)[0]
            _check_distinct_samples(seen + [('--faulty', [rec], [path], 'a record is '
                                             'either healthy (DATA) or faulty (--faulty)')])
            seen.append(('--faulty', [rec], [path], ''))
            _check_onset(text, onset, rec.name, float(rec.time[0]), float(rec.time[-1]))
            (rec,), x0s = _warm(est.model, [rec], args)
            x0 = None if x0s is None else x0s[0]
            faulty.append(warm_part(validate_record(est, rec, args.k, onset, x0=x0)))
            diagnoses.append(_diagnosis(est, rec, onset, args.k, x0))
            stages('faulty records', len(faulty), len(args.faulty))
    return healthy, faulty, diagnoses, _trained_on(est, raw)


def _print_healthy(est, healthy, trained: list[str], dropped: str) -> None:
    """Print the healthy records' table, what dominated their exceedances, the alarm rate."""
    from .report import table

    print(table(['record', 'samples', 'outside', 'alarm samples', 'first alarm s',
                 'margin needed', 'not monitored'],
                [[v.name + ('*' if v.name in trained else ''), v.samples, v.outside,
                  v.alarm_samples, '-' if v.first_alarm is None else f'{v.first_alarm:.4g}',
                  f'{v.margin_needed:.4g}', v.unmonitored] for v in healthy]))
    worst = max(v.margin_needed for v in healthy)
    print(f'overall: {sum(v.outside for v in healthy)} outside, '
          f'{sum(v.alarm_samples for v in healthy)} alarm samples, margin needed '
          f'{worst:.4g}, {sum(v.unmonitored for v in healthy)} not monitored')
    for v in healthy:
        for out, dom in v.dominant.items():
            terms = ', '.join(f'{n} {100 * sh:.0f}%' for n, sh in dom)
            print(f'  {v.name} {out}: exceedances dominated by {terms}')
    new = [v for v in healthy if v.name not in trained]
    if trained:
        left = ' and are left out of the rate below' if new else ''
        print(f'*: {len(trained)} of the healthy records trained this estimate '
              f'({", ".join(trained)}: the same name, samples and times as a record of the '
              f'estimate): they say nothing about a new flight{left}')
    if new:
        print(_healthy_rate(est, new, dropped))
    else:   # every record trained the estimate: the rate is theirs, and says so
        print('on the training records only: ' + _healthy_rate(est, healthy, dropped))


def _print_faulty(faulty, diagnoses) -> None:
    """Print the faulty records' detection and diagnosis table and the pre-onset alarms."""
    from .report import table

    def detected(v) -> str:
        if v.onset is None:
            return 'yes' if v.first_alarm is not None else 'no'
        if v.pre_onset:      # a false alarm before the fault, never a detection at delay 0
            return 'yes, after a pre-onset alarm' if v.detected else 'pre-onset alarm'
        return 'yes' if v.detected else 'no'
    print('faulty records (detection with this margin; diagnosis after the onset):')
    print(table(['record', 'onset s', 'detected', 'delay s', 'first alarm s',
                 'not monitored', 'isolated', 'change'],
                [[v.name, '-' if v.onset is None else f'{v.onset:g}', detected(v),
                  '-' if v.delay is None else f'{v.delay:.4g}',
                  '-' if v.first_alarm is None else f'{v.first_alarm:.4g}',
                  v.unmonitored, *d[:2]]
                 for v, d in zip(faulty, diagnoses)]))
    for v, d in zip(faulty, diagnoses):   # why a record has no diagnosis, or no entry
        if d[0] == '-' or d[2].startswith('not isolable'):
            print(f'  {v.name}: {d[2]}')
    pre = [v for v in faulty if v.pre_onset]
    if pre:
        print(f'pre-onset alarms: {len(pre)} of {len(faulty)} faulty record(s) '
              f'({", ".join(v.name for v in pre)}) alarmed before the onset: false alarms, '
              'not detections (a detection is an alarm episode that begins at or after the '
              'onset)')


def cmd_diagnose(args: argparse.Namespace) -> int:
    import json

    from .core.diagnose import diagnose_after
    from .core.fileio import atomic_file
    from .report import diagnosis_table

    _check_outputs({'-o': args.output},
                   [args.model, args.estimate, args.data, args.signals, *args.rebaseline])
    _check_format('-o', args.output, ('.json',), 'a diagnosis')
    if args.onset is not None and not math.isfinite(args.onset):
        raise UsageError(f'--onset {args.onset!r}: give a finite time in seconds')
    if args.span is not None and not (math.isfinite(args.span) and args.span > 0):
        raise UsageError(f'--span {args.span!r}: give a positive number of seconds')
    model, est = _model_and_estimate(args)
    est = _with_k(est, args)
    recs = _load_records(model, [args.data], args)
    if len(recs) != 1:
        raise UsageError(f'{short(args.data)} holds {len(recs)} records (continuous stretches): '
                         'diagnose takes one flight; cut the one to diagnose out of it')
    est, margin_line = _for_start(est, args)
    recs, x0s = _warm(est.model, recs, args)
    diag = diagnose_after(est, recs[0], _load_diagnoses(args.rebaseline), onset=args.onset,
                          span=args.span, k=args.k, x0=None if x0s is None else x0s[0])
    if args.output:     # written before anything is printed: a closed pipe must not cost it
        with atomic_file(args.output) as fh:
            fh.write(json.dumps(diag.to_dict(), indent=1, allow_nan=False))
    if margin_line:
        print(margin_line)
    print(diagnosis_table(diag))
    if args.output:
        print(f'wrote {args.output}')
    return 0


def _load_diagnoses(paths: Sequence[str]) -> list:
    """Read the diagnosis JSON files of ``--rebaseline`` (in the order given)."""
    import json

    from .core.diagnose import diagnosis_from_dict
    from .core.fileio import DuplicateKeyError, unique_pairs

    out = []
    for path in paths:
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise UsageError(f'--rebaseline {short(path)}: cannot read it ({exc.strerror}): '
                             'give a diagnosis JSON written by modelerr diagnose -o') from None
        try:
            d = json.loads(text, object_pairs_hook=unique_pairs)
        except DuplicateKeyError as exc:
            raise UsageError(f'--rebaseline {short(path)}: {exc}') from None
        except (ValueError, RecursionError):
            raise UsageError(f'--rebaseline {short(path)} is not JSON: give a diagnosis JSON '
                             'written by modelerr diagnose -o') from None
        out.append(diagnosis_from_dict(d, f'--rebaseline {short(path)}'))
    return out


def _diagnosis(est, rec, onset: float | None, k: int, x0=None) -> tuple[str, str, str]:
    """
    Return the isolated entries, their change (% of nominal) and the verdict, for validate.

    A record the diagnosis cannot take (no alarm and no onset, too little data after the
    onset) gets ``-`` and the reason instead of a verdict.
    """
    from .core.diagnose import diagnose

    try:
        d = diagnose(est, rec, onset=onset, k=k, x0=x0)
    except DataError as exc:
        return '-', '-', 'no diagnosis: ' + str(exc).replace('--onset SECONDS', 'FILE@ONSET')
    if not d.isolated:
        short_verdict = d.verdict.split(':')[0]
        return short_verdict, '-', d.verdict
    if d.fault is not None:    # a sensor or actuator fault: the target and its size
        f = d.fault
        size = {'bias': f'{f.value:+.3g}', 'drift': f'{60 * f.value:+.3g}/min',
                'stuck': f'at {f.value:.3g}', 'loss': f'-{100 * f.value:.1f}%'}[f.mode]
        return f'{f.target} ({f.kind} {f.mode})', size, d.verdict
    change = ', '.join(f'{100 * d.entry(n).change_rel:+.1f}%' for n in d.isolated)
    return ', '.join(d.isolated), change, d.verdict


def _healthy_rate(est, healthy, dropped: str = '') -> str:
    """Return the fraction of healthy records that alarmed, its 95 % interval, the stated risk."""
    from .core.risk import clopper_pearson

    n = len(healthy)
    x = sum(1 for v in healthy if v.alarm_samples)
    lo, hi = clopper_pearson(x, n)
    fa = est.false_alarm
    if fa is None and dropped:
        stated = f'no stated false-alarm risk ({dropped})'
    elif fa is None:
        stated = ('the estimate states no false-alarm risk (estimate with --cross-validate N '
                  'to have one)')
        window = _window_margins_risk(est)
        if window:
            stated = ("the intervals' margin states no false-alarm risk (estimate with "
                      f'--cross-validate N to have one); {window}')
    else:
        stated = (f'stated risk per record {fa.per_record:.2g} '
                  f'({"EXTRAPOLATED, " if fa.extrapolated else ""}{fa.records} records)')
    return (f'healthy records that alarmed: {x} of {n} ({x / n:.2g}; 95 % Clopper-Pearson '
            f'{lo:.2g}-{hi:.2g}); {stated}')


def _window_margins_risk(est) -> str:
    """Return what risk the window test's margins were set for ('' when none is stated)."""
    dm = est.disturbance
    if dm is None or not dm.calibrated:
        return ''
    parts = [f'{kind} {risk:.2g}{" EXTRAPOLATED" if extra else ""}'
             for kind, risk, extra in (('calm', dm.risk_calm, dm.extrapolated_calm),
                                       ('disturbed', dm.risk_disturbed,
                                        dm.extrapolated_disturbed))
             if math.isfinite(risk)]
    return ("the window test's margins are set for a risk per record of " + ', '.join(parts)
            if parts else '')


def _warn_unmonitored(unmonitored: int, samples: int) -> None:
    """One stderr line when some samples had no finite interval (they are never 'inside')."""
    if unmonitored:
        print(f'modelerr: warning: {unmonitored} of {samples} samples not monitored (an output '
              'without a finite interval or value: no alarm can come from them); check the '
              'estimate and the record', file=sys.stderr)


def cmd_monitor(args: argparse.Namespace) -> int:
    _check_outputs({'-o': args.output},
                   [args.model, args.estimate, args.data, args.signals, *args.rebaseline])
    _check_format('-o', args.output, ('.csv', '.npz'), 'an interval table')
    model, est = _model_and_estimate(args)
    est = _with_k(est, args)
    diagnoses = _load_diagnoses(args.rebaseline)
    recs = _load_records(model, [args.data], args)
    if diagnoses and len(recs) != 1:
        raise UsageError(f'{short(args.data)} holds {len(recs)} records (continuous stretches): '
                         '--rebaseline takes one flight; cut the one its diagnoses are of')
    est, margin_line = _for_start(est, args)   # records cut mid-flight: a start's margin
    recs, x0s = _warm(est.model, recs, args)
    from .progress import Stages

    stages = Stages('monitor', {'intervals': 'records', 'write': 'rows'})
    ivs = _monitor_intervals(est, recs, x0s, diagnoses, args.k, stages)
    ivs, skipped = _unmonitored_start(est, ivs, recs, _warmup_samples(est.model, args))
    _write_intervals(args.output, model, ivs, stages)
    n, unmonitored = _monitor_summary(est, model, ivs, recs, args.k)
    for line in (skipped, margin_line):
        if line:
            print(line)
    print(f'wrote {args.output}')
    _warn_unmonitored(unmonitored, n)
    return 0


def _monitor_intervals(est, recs: list, x0s, diagnoses: list, k: int, stages) -> list:
    """
    Return each record's intervals, each from its own state.

    With ``--rebaseline``, the damaged model from each accepted diagnosis's onset on.
    """
    from .core.rmi import intervals

    ivs = []
    with stages:
        stages('intervals', 0, len(recs))
        for rec, x0 in zip(recs, x0s or [None] * len(recs)):
            if diagnoses:     # the damaged model from each accepted onset on
                from .core.diagnose import rebaselined_intervals

                ivs.append(rebaselined_intervals(est, rec, diagnoses, k=k, x0=x0))
            else:
                ivs.append(intervals(est, rec, k=k, x0=x0))
            stages('intervals', len(ivs), len(recs))
    return ivs


def _write_intervals(output: str, model, ivs: list, stages) -> None:
    """Write the interval table: time, per output its value, nominal and bounds, the alarm."""
    import numpy as np

    from .core.records import write_csv, write_npz

    cols = ['time']
    blocks = [np.concatenate([iv.time for iv in ivs])[:, None]]
    for o, name in enumerate(model.outputs):
        cols += [name, f'{name}_nominal', f'{name}_lower', f'{name}_upper']
        blocks.append(np.column_stack([np.concatenate([getattr(iv, f)[:, o] for iv in ivs])
                                       for f in ('y', 'nominal', 'lower', 'upper')]))
    cols.append('alarm')
    blocks.append(np.concatenate([iv.alarm for iv in ivs])[:, None].astype(float))
    if str(output).lower().endswith('.npz'):   # binary: the same columns, exact
        write_npz(output, cols, np.hstack(blocks))
    else:
        with stages:
            write_csv(output, cols, np.hstack(blocks),
                      progress=lambda done, total: stages('write', done, total))


def _monitor_summary(est, model, ivs: list, recs: list, k: int) -> tuple[int, int]:
    """Print the per-output table and the alarm line; return the samples and those unmonitored."""
    import numpy as np

    from .report import table

    outside = sum(int(iv.outside.any(axis=1).sum()) for iv in ivs)
    firsts = [iv.first_alarm for iv in ivs if iv.first_alarm is not None]
    unmonitored = sum(iv.unmonitored_samples for iv in ivs)
    rows = [[name, sum(int(iv.outside[:, o].sum()) for iv in ivs),
             sum(int(iv.unmonitored[o]) for iv in ivs),
             _mean_finite(np.concatenate([iv.width[:, o] for iv in ivs]))]
            for o, name in enumerate(model.outputs)]
    print(table(['output', 'outside', 'not monitored', 'mean width'], rows))
    n = sum(iv.time.size for iv in ivs)   # the samples with rows
    print(f'{n} samples{f" in {len(recs)} records" if len(recs) > 1 else ""}, {outside} with '
          f'an output outside its interval, {unmonitored} with an output not monitored; '
          f'{sum(int(iv.alarm.sum()) for iv in ivs)} alarm '
          f'sample(s) in {sum(iv.alarm_episodes for iv in ivs)} episode(s) (k={k}, margin '
          f'{est.margin:g}); first alarm: {"none" if not firsts else f"{firsts[0]:.6g} s"}')
    return n, unmonitored


def _unmonitored_start(est, ivs: list, recs: list, warmup: int):
    """
    Drop each record's first samples that have no outside test from its intervals.

    Those are the observer's settling samples (``settle_samples``) and the ``--warmup`` of
    ``--start-state estimate``: they give no rows. Returns the shortened intervals and a line
    saying what was left out ('' when nothing).
    """
    from dataclasses import fields

    from .core.rmi import Intervals

    skip = max(est.settle, warmup)
    if not skip:
        return ivs, ''
    out = [Intervals(*(getattr(iv, f.name)[skip:] for f in fields(Intervals))) for iv in ivs]
    if not any(iv.time.size for iv in out):
        rec = recs[0]
        raise UsageError(f'record {rec.name!r} has {rec.N} samples, all within the first {skip} '
                         f'that give no rows ({skip * est.model.dt:g} s of observer settling '
                         'or warm-up): nothing to monitor; give a longer record')
    why = ' and '.join(w for w, n in (('observer settling', est.settle), ('warm-up', warmup))
                       if n)
    return out, (f'the first {skip} samples ({skip * est.model.dt:g} s, {why}) of each record '
                 'give no rows and no alarm test')


def _mean_finite(values) -> float:
    """Mean of the finite values (nan when there is none): a width only where monitored."""
    import numpy as np

    fin = values[np.isfinite(values)]
    return float(fin.mean()) if fin.size else math.nan


def _signals(model, path: str | None):
    from .signals import load_params_file, sampler_settings, shipped_config, signal_specs

    params = load_params_file(path or shipped_config('signals.yaml'))
    return signal_specs(model, params), sampler_settings(model, params)


def cmd_publish(args: argparse.Namespace) -> int:
    from .core.model import load_model
    from .core.records import read_csv
    from .examples.f16 import f16_model
    from .player import play

    model = load_model(args.model) if args.model else f16_model()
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


def cmd_plot(args: argparse.Namespace) -> int:
    from .plot import plot_intervals_csv

    out = Path(args.output) if args.output else Path(args.intervals).with_suffix('.png')
    if out.resolve() == Path(args.intervals).resolve():
        raise UsageError(f'-o {out} is the input file: choose another name')
    if out.suffix.lower() not in ('.png', '.pdf', '.svg'):
        raise UsageError(f'-o {out}: use a .png, .pdf or .svg file name')
    _check_outputs({'-o': out}, [args.intervals], direct=())   # a figure is seeked: no FIFO
    counts = plot_intervals_csv(args.intervals, out, title=args.title, start=args.start,
                                end=args.end)
    alarms = counts.pop('alarm')
    print(', '.join(f'{k}: {v} outside' for k, v in counts.items()) + f'; {alarms} alarm '
          f'samples\nwrote {out}')
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    if not (args.timeout > 0 and args.period > 0):
        raise UsageError('--timeout and --period must be > 0 seconds')
    from .ops import status

    return status(once=args.once, timeout=args.timeout, period=args.period)


_ROS_NAME = r'[A-Za-z_][A-Za-z0-9_]*'


def cmd_call(args: argparse.Namespace) -> int:
    import re

    if not args.timeout > 0:
        raise UsageError('--timeout must be > 0 seconds')
    if not re.fullmatch(rf'/?(?:{_ROS_NAME}/)*{_ROS_NAME}', args.node):
        raise UsageError(f'--node {short(args.node)} is not a ROS node name: letters, digits '
                         'and _ (not first), namespaces separated by / (e.g. /f16/estimator)')
    from .ops import call

    return call(args.service, node=args.node, timeout=args.timeout)


def _installed(module: str) -> bool:
    """Tell whether ``module`` can be imported (found, not imported)."""
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def cmd_demo(args: argparse.Namespace) -> int:
    _check_folder('--out', args.out, may_exist=True)
    # every demo ends with its figures: say at once what is missing, not after the run
    if not _installed('matplotlib'):
        raise UsageError(f"demo {args.case} draws figures and needs 'matplotlib', which is not "
                         "installed: pip install 'modelerr_ros[plot]'")
    if args.aircraft is not None and args.case != 'jsbsim':
        raise UsageError(f'--aircraft is for demo jsbsim, not demo {args.case}')
    if args.case == 'jsbsim':
        if not _installed('jsbsim'):
            raise UsageError("demo jsbsim flies JSBSim and needs 'jsbsim', which is not "
                             "installed: pip install 'modelerr_ros[jsbsim]'")
        if args.seed is not None:
            raise UsageError('--seed is for demo f16 and mission: demo jsbsim flies its fixed '
                             'seeds (training 1-6, held out 101-103, 201-203, 301-304)')
        from .jsbsim_demo import check_duration, parse_aircraft, run_jsbsim_demo  # local

        aircraft = parse_aircraft(args.aircraft)
        check_duration(args.duration)
        return run_jsbsim_demo(Path(args.out), aircraft, duration=args.duration)
    if args.case == 'mission':
        from .mission import run_mission_demo  # local: only this command (see the imports)

        if args.rate <= 0:
            raise UsageError('--rate must be > 0 for the mission demo')
        return run_mission_demo(Path(args.out), rate=args.rate,
                                seed=301 if args.seed is None else args.seed)
    from .demo import run_f16_demo  # local: only this command (see the imports above)

    return run_f16_demo(Path(args.out), seed=0 if args.seed is None else args.seed,
                        duration=args.duration)


# ---------------------------------------------------------------------- parser
DEFAULT_WARMUP = 20.0   # s, --warmup with --start-state estimate
MIN_RISK = 1e-6         # --false-alarm-risk: smaller needs more records than any fleet flies
DEFAULT_K = 3           # alarm persistence, samples, of an estimate that does not store its k


def _warmup_samples(model, args: argparse.Namespace) -> int:
    """
    0, or the warm-up in samples with ``--start-state estimate``.

    ``--warmup`` without ``--start-state estimate`` is refused (it would change nothing);
    ``model`` None: only that check.
    """
    warmup = getattr(args, 'warmup', None)
    if getattr(args, 'start_state', 'model') != 'estimate':
        if warmup is not None:
            raise UsageError(f'--warmup {warmup:g} has no effect without --start-state '
                             "estimate (records start from the model's x0): add "
                             '--start-state estimate, or leave out --warmup')
        return 0
    if warmup is None:
        warmup = DEFAULT_WARMUP
    if not warmup > 0:
        raise UsageError('--warmup must be > 0 seconds')
    if model is None:
        return 0
    from .core.initial import warmup_samples

    W = warmup_samples(model.dt, warmup)
    need = -(-model.n // max(model.m, 1))       # ceil(n / m): samples to fit n states
    if W < need:
        raise UsageError(f'--warmup {warmup:g} s is {W} sample(s) of {model.dt:g} s: fitting '
                         f'the {model.n} states from {model.m} output(s) needs at least {need} '
                         f'samples ({need * model.dt:g} s); give a longer --warmup')
    return W


def _for_start(est, args: argparse.Namespace):
    """
    Return the estimate to monitor with: the restart margin for records started mid-flight.

    With ``--start-state estimate`` the records start from a fitted state, which the margin
    learned on starts at ``x0`` does not cover: the margin is ``margin x restart.factor``
    (docs/method.md, "The restart margin"), the same in monitor, validate and diagnose. The
    warm-up must be the one the factor was measured with. Returns the estimate and the line
    saying which margin is used ('' for records that start at ``x0``).
    """
    if getattr(args, 'start_state', 'model') != 'estimate':
        return est, ''
    W = _warmup_samples(est.model, args)
    if est.restart_cuts and est.restart_warmup and W != est.restart_warmup:
        w0 = est.restart_warmup
        raise UsageError(f'--warmup {W * est.model.dt:g} s ({W} samples) is not the warm-up '
                         f"the estimate's restart factor was measured with ({w0} samples, "
                         f'{w0 * est.model.dt:g} s): give --warmup {w0 * est.model.dt:g}, or '
                         f'estimate again with --warmup {W * est.model.dt:g}')
    if not est.restart_cuts:
        print('modelerr: warning: the estimate has no measured restart factor (its training '
              'records were too short for a start mid-flight, or it was made without one): '
              f'records started mid-flight are monitored with the margin {est.margin:g} only, '
              'measured on no such start', file=sys.stderr)
        return est, (f'margin {est.margin:g} for records started mid-flight (--start-state '
                     'estimate): no restart factor measured')
    out = est.for_restart()
    return out, (f'margin {out.margin:g} for records started mid-flight (--start-state '
                 f'estimate): the restart margin, estimate margin {est.margin:g} x restart '
                 f'factor {est.restart_factor:.3g}')


def _warm(model, records, args: argparse.Namespace):
    """For monitoring with ``--start-state estimate``: masked warm-up, fitted states."""
    W = _warmup_samples(model, args)
    if not W:
        return records, None
    from .core.initial import warm_start

    pairs = [warm_start(model, r, W) for r in records]
    return [p[0] for p in pairs], [p[1] for p in pairs]


def _start_options(sp: argparse.ArgumentParser) -> None:
    sp.add_argument('--start-state', choices=['model', 'estimate'], default='model',
                    help="initial state of each record: the model's x0 (default) or fitted to "
                         'the first --warmup seconds of outputs (records cut mid-flight)')
    sp.add_argument('--warmup', type=_decimal,
                    help='with --start-state estimate: seconds used for the initial-state '
                         f'fit; they give no rows and no alarm test (default {DEFAULT_WARMUP:g})')


def _bag_options(sp: argparse.ArgumentParser) -> None:
    sp.add_argument('--signals', metavar='PARAMS.yaml',
                    help="for bags: the nodes' params file naming topic and field of every "
                         'signal (e.g. config/signals.yaml)')
    sp.add_argument('--skip-bad-stamps', action='store_true',
                    help='for bags: drop messages whose stamps go backwards (with a warning) '
                         'instead of stopping')


def _fleet_options(sp: argparse.ArgumentParser) -> None:
    sp.add_argument('--workers', type=_whole, metavar='N',
                    help='run on a local Dask cluster of N worker processes (records are read '
                         'and processed on the workers)')
    sp.add_argument('--dask', metavar='ADDRESS',
                    help='run on the running Dask scheduler at ADDRESS (e.g. tcp://host:8786); '
                         'the workers must see the data files at the same paths')
    sp.add_argument('--skip-bad', action='store_true',
                    help='with --workers / --dask: leave out records that cannot be read (with '
                         'a warning; listed in the estimate) instead of stopping')


def cmd_bag_info(args: argparse.Namespace) -> int:
    from .bag import bag_info
    from .core.model import load_model
    from .examples.f16 import f16_model

    model = load_model(args.model) if args.model else f16_model()
    specs, _ = _signals(model, args.signals)
    print(bag_info(args.bag, specs=specs))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    if args.rate < 0:
        raise UsageError('--rate must be >= 0 (0: as fast as possible)')
    if not (math.isfinite(args.end) and args.end >= 0):
        raise UsageError(f'--end {args.end} must be a finite number of seconds >= 0')
    if args.end and args.end <= args.start:
        raise UsageError(f'--end {args.end:g} must be after --start {args.start:g}')
    from .bag import replay

    n = replay(args.bag, rate=args.rate, start=args.start, topics=args.topics or None,
               clock=args.clock, wait_subscribers=args.wait, progress=not args.quiet,
               end=args.end)
    print(f'replayed {n} messages from {args.bag}')
    return 0


def _check_folder(what: str, path: str, may_exist: bool) -> None:
    """Refuse an output folder that is an empty name, under a file, or an existing non-folder."""
    if not path.strip():
        raise UsageError(f'{what} {short(path)} is an empty name: give a folder name')
    kind = special_kind(path)
    if os.path.lexists(path) and kind != 'a folder':
        raise UsageError(f'{what} {short(path)} is {kind or "a file"}, not a folder: give a '
                         'new name')
    if kind == 'a folder' and not may_exist:
        raise UsageError(f'{what} {short(path)} exists: choose a new name')
    bad = parent_not_folder(path)
    if bad is not None:
        raise UsageError(f'{what} {short(path)}: {short(str(bad))} is a file, not a folder; '
                         'choose another path')


def cmd_record(args: argparse.Namespace) -> int:
    from .bag import DEFAULT_RECORD_TOPICS, record

    _check_folder('bag', args.output, may_exist=False)

    topics = None
    if args.topics:
        topics = {}
        for t in args.topics:
            name, sep, ty = t.partition(':')
            if not sep:
                ty = DEFAULT_RECORD_TOPICS.get(name)
                if ty is None:
                    raise UsageError(f'topic {name!r}: give its type as TOPIC:pkg/msg/Type')
            topics[name] = ty
    n = record(args.output, topics, duration=args.duration, storage=args.storage,
               idle=args.idle, stop_file=args.stop_file, progress=not args.quiet)
    print(f'recorded {n} messages into {args.output}')
    return 0


class _HelpFormatter(argparse.HelpFormatter):
    """Show every option's default, unless its help already states one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ''
        if ('default' not in text and action.default not in (None, False, argparse.SUPPRESS)
                and action.option_strings and action.nargs != 0):
            text += ' (default: %(default)s)'
        return text


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (a UsageError), not usage + exit."""

    def error(self, message: str):  # noqa: D102
        raise UsageError(f'{message} (see {self.prog} --help)')


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr simulate``: the F-16 reference case or a JSBSim aircraft."""
    sp = sub.add_parser('simulate', help='simulate the F-16 reference case or a JSBSim '
                                         'aircraft to CSV')
    sp.add_argument('case', choices=['f16', 'jsbsim'])
    sp.add_argument('-o', '--output', help='CSV file to write')
    sp.add_argument('--bag', help='also (or instead) write a rosbag2 bag on the topics of '
                                  '--signals')
    sp.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap',
                    help='bag storage (default mcap)')
    sp.add_argument('--signals',
                    help='params file naming topic and field of every signal (default: the '
                         'shipped config/signals.yaml; jsbsim: config/jsbsim_signals.yaml)')
    sp.add_argument('--start', type=_decimal, default=1000.0,
                    help='bag stamp of the first sample, seconds (default 1000)')
    sp.add_argument('--duration', type=_decimal, default=500.0, help='seconds (default 500)')
    sp.add_argument('--seed', type=_whole, default=0, help='random seed (default 0)')
    sp.add_argument('--damage', action='append', default=[], metavar='NAME=FACTOR@T',
                    help='f16: scale entry NAME by FACTOR from time T, e.g. M_de=0.8@250; '
                         'jsbsim: elevator=FACTOR@T (commanded elevator scaled before the '
                         'FCS) or pitch_damping=FACTOR@T (repeatable)')
    sp.add_argument('--fault', action='append', default=[], metavar='TARGET:MODE[=VALUE]@T',
                    help='f16: a sensor or actuator fault from time T: OUTPUT:bias=VALUE@T, '
                         'OUTPUT:drift=RATE@T (per second), INPUT:stuck@T (the aircraft gets '
                         'the input held at its value at T, the record the command) or '
                         'INPUT:loss=FRACTION@T, e.g. alpha:drift=1.45e-4@150 (0.5 deg a '
                         'minute); repeatable')
    sp.add_argument('--noise', action='store_true', help='f16: add Gaussian sensor noise')
    sp.add_argument('--aircraft', help='jsbsim: a shipped aircraft, e.g. c172p or 737')
    sp.add_argument('--speed-kt', type=_decimal,
                    help='jsbsim: trim true airspeed, kt (default: per aircraft, c172p 100, '
                         '737 250)')
    sp.add_argument('--altitude-ft', type=_decimal,
                    help='jsbsim: trim altitude, ft (default: per aircraft, c172p 4500, 737 '
                         '5000)')
    sp.add_argument('--turbulence', choices=['none', 'light', 'moderate'],
                    help='jsbsim: milspec Dryden turbulence, severity 2 (light) or 4 '
                         '(moderate) (default none)')
    sp.add_argument('--clean', action='store_true',
                    help='jsbsim: no sensor noise (default: sigma theta 0.02 deg, q 0.05 '
                         'deg/s, alpha 0.05 deg)')
    sp.set_defaults(func=cmd_simulate)


def _add_linearize(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr linearize``: a JSBSim aircraft's longitudinal model file."""
    sp = sub.add_parser('linearize', help='trim a JSBSim aircraft and write its longitudinal '
                                          'model file (FGLinearization)')
    sp.add_argument('case', choices=['jsbsim'])
    sp.add_argument('aircraft', help='a shipped aircraft, e.g. c172p or 737')
    sp.add_argument('--speed-kt', type=_decimal,
                    help='trim true airspeed, kt (default: per aircraft, c172p 100, 737 250)')
    sp.add_argument('--altitude-ft', type=_decimal,
                    help='trim altitude, ft (default: per aircraft, c172p 4500, 737 5000)')
    sp.add_argument('-o', '--output', required=True, help='model file (YAML) to write')
    sp.add_argument('--open-loop', action='store_true',
                    help="no observer block (the paper's open-loop method)")
    sp.set_defaults(func=cmd_linearize)


def _add_estimate(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr estimate``: correction and tolerances from records."""
    sp = sub.add_parser('estimate', help='estimate correction and tolerances from records')
    _start_options(sp)
    _bag_options(sp)
    _fleet_options(sp)
    sp.add_argument('model', help='model YAML file')
    sp.add_argument('data', nargs='+', help='CSV record(s) or bags; several are estimated '
                    'jointly (with --workers / --dask also folders and quoted globs)')
    sp.add_argument('-o', '--output', required=True, help='estimate JSON to write')
    sp.add_argument('--noise', metavar='OUT=NU,...', action='append',
                    help="noise allowance per output, overriding the model file's `noise` "
                         "(in the output's unit, e.g. 3 sensor sigmas: "
                         'theta=6e-4,q=9e-4,alpha=1.5e-3)')
    sp.add_argument('--no-correction', action='store_true',
                    help='skip the constant correction')
    sp.add_argument('--variation', choices=['slow', 'rapid'],
                    help='override the variation of every entry')
    sp.add_argument('--window', type=_whole,
                    help="rapid-sensitivity window in samples (default: the model file's "
                         'rapid_window, else the slowest mode decayed to 1 %%, capped)')
    sp.add_argument('--lp', choices=['generation', 'full', 'heuristic'], default='generation',
                    help='LP reduction: generation (exact, default), full, heuristic (paper)')
    sp.add_argument('--reject-outliers', action='store_true',
                    help='drop isolated spikes by the ratio test before the LP')
    sp.add_argument('--iterations', type=_whole,
                    help="maximum correction iterations (default: the model file's "
                         'correction.iterations, 5 when absent)')
    cal = sp.add_mutually_exclusive_group()
    cal.add_argument('--calibrate', nargs='+', metavar='HELDOUT',
                     help='held-out healthy records: store the smallest margin with no alarm')
    cal.add_argument('--cross-validate', type=_whole, metavar='K',
                     help='K-fold leave-records-out margin over the training records '
                          '(K = number of records: leave-one-record-out)')
    sp.add_argument('--false-alarm-risk', type=_decimal, metavar='ALPHA',
                    help='with --cross-validate: the margin is set for this probability that a '
                         'new record like the training ones raises an alarm (default 0.05): the '
                         'order statistic of the left-out scores where there are at least '
                         '1/ALPHA - 1 records, else an exponential tail fitted to them (said: '
                         'extrapolated); stored as false_alarm in the estimate. With a model '
                         'that learns the disturbance (process_noise: learn) it also sets the '
                         "window test's margins, from its left-out ratios, without "
                         '--cross-validate')
    sp.add_argument('--tune-observer', action='store_true',
                    help='choose the observer process-noise scale from 1e-8 .. 1 (decades): '
                         'each with its margin for the false-alarm risk from the records left '
                         'out by --cross-validate (default: one at a time), the one whose '
                         'intervals detect the smallest entry change on the left-out records; '
                         'prints the grid')
    sp.add_argument('--tune-allowance', nargs='?', const='3,4,5', metavar='SIGMAS',
                    help='choose the noise allowance among these multiples of the sensor sigma '
                         '(observer.sensor_noise; default 3,4,5) the same way; with '
                         '--tune-observer every pair is tried')
    sp.add_argument('--detect-window', type=_decimal, metavar='SECONDS',
                    help='tuning: an entry change counts as detected when it raises an alarm '
                         'within this time after its onset (default 20)')
    sp.add_argument('-k', type=_whole, default=3, help='alarm persistence for calibration')
    sp.set_defaults(func=cmd_estimate)


def _add_validate(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr validate``: check records against an estimate."""
    sp = sub.add_parser('validate', help='check records against an estimate')
    _start_options(sp)
    _bag_options(sp)
    _fleet_options(sp)
    sp.add_argument('model', help='model YAML file')
    sp.add_argument('estimate', help='estimate JSON')
    sp.add_argument('data', nargs='*', help='healthy CSV record(s)')
    sp.add_argument('--faulty', action='extend', nargs='+', default=[],
                    metavar='FILE[@ONSET]',
                    help='record(s) with a known fault (onset time in s for the delay); '
                         'several after one --faulty, or the option repeated')
    sp.add_argument('-k', type=_whole, help="alarm persistence (default: the estimate's k, "
                                            'the -k it was made with; 3 for older files)')
    sp.add_argument('--margin', type=_decimal, help="override the estimate's margin")
    sp.set_defaults(func=cmd_validate)


def _add_monitor(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr monitor``: intervals and alarms of a record."""
    sp = sub.add_parser('monitor', help='reachable intervals and alarms for a record')
    _start_options(sp)
    _bag_options(sp)
    sp.add_argument('model', help='model YAML file')
    sp.add_argument('estimate', help='estimate JSON from modelerr estimate')
    sp.add_argument('data', help='CSV record to check')
    sp.add_argument('-o', '--output', required=True, help='intervals CSV to write')
    _alarm_options(sp)
    sp.add_argument('--rebaseline', action='append', default=[], metavar='DIAG_JSON',
                    help='monitor on the damaged model from the onset of this diagnosis '
                         '(modelerr diagnose -o) on: the isolated change applied, tolerances '
                         'kept; repeat for successive failures, in time order')
    sp.set_defaults(func=cmd_monitor)


def _alarm_options(sp: argparse.ArgumentParser) -> None:
    """Add ``-k`` and ``--margin`` (monitor, diagnose): the alarm rule of the intervals."""
    sp.add_argument('-k', type=_whole,
                    help="alarm after k consecutive samples outside (default: the estimate's "
                         'k, the -k it was made with; 3 for older files)')
    sp.add_argument('--margin', type=_decimal, help="override the estimate's margin factor")


def _add_diagnose(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr diagnose``: which entry failed after an alarm, and by how much."""
    sp = sub.add_parser('diagnose', help='which uncertain entry changed after the onset of a '
                                         'failure, by how much, outside its tolerance or not')
    _start_options(sp)
    _bag_options(sp)
    sp.add_argument('model', help='model YAML file')
    sp.add_argument('estimate', help='estimate JSON of the healthy aircraft')
    sp.add_argument('data', help='CSV record (or bag) of the flight to diagnose')
    sp.add_argument('--onset', type=_decimal,
                    help='onset of the failure, s in the record time (default: a change-point '
                         'search in the 120 s before the first alarm)')
    sp.add_argument('--span', type=_decimal,
                    help='seconds after the onset to fit (default: to the end of the record)')
    sp.add_argument('-o', '--output', help='diagnosis JSON to write')
    _alarm_options(sp)
    sp.add_argument('--rebaseline', action='append', default=[], metavar='DIAG_JSON',
                    help='an earlier failure accepted: diagnose the next one on the damaged '
                         'model from the onset of this diagnosis on; repeat in time order')
    sp.set_defaults(func=cmd_diagnose)


def _add_demo(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr demo``: the F-16, mission and JSBSim demos."""
    sp = sub.add_parser('demo', help="f16: the paper's example end to end; mission: battle "
                                     'damage monitored by the live nodes from a bag; jsbsim: '
                                     'learning and detection in turbulence on JSBSim aircraft')
    sp.add_argument('case', choices=['f16', 'mission', 'jsbsim'])
    sp.add_argument('--out', default='demo_out', help='folder for data, estimates, figures')
    sp.add_argument('--seed', type=_whole, help='f16, mission: flight seed (default 0 for f16, '
                                                '301 for mission)')
    sp.add_argument('--rate', type=_decimal, default=20.0,
                    help='mission: replay speed, times real time (default 20)')
    sp.add_argument('--duration', type=_decimal, default=500.0,
                    help='f16, jsbsim: length of each simulated flight, s (jsbsim: at least '
                         '100, the damage from half of it)')
    sp.add_argument('--aircraft', help='jsbsim: aircraft separated by commas (default '
                                       'c172p,737: those with a shipped model file)')
    sp.set_defaults(func=cmd_demo)


def _add_publish(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr publish``: play a CSV record on ROS topics."""
    sp = sub.add_parser('publish', help='play a CSV record on the configured ROS topics, '
                                        'stamped (needs rclpy)')
    sp.add_argument('data', help='CSV record (e.g. from modelerr simulate)')
    sp.add_argument('--signals', required=True,
                    help="the nodes' params file naming topic and field of every signal")
    sp.add_argument('--model', help='model YAML (default: the shipped F-16 model)')
    sp.add_argument('--rate', type=_decimal, default=1.0,
                    help='times real time (default 1; 0: as fast as possible)')
    sp.add_argument('--start', type=_decimal, default=1000.0,
                    help='stamp of the first sample, seconds (default 1000)')
    sp.add_argument('--wait', type=_whole, default=1,
                    help='wait for this many subscribers on every topic (default 1)')
    sp.add_argument('--clock', action='store_true', help='publish /clock (for use_sim_time)')
    sp.add_argument('--quiet', action='store_true', help='no progress line')
    sp.set_defaults(func=cmd_publish)


def _add_bag_info(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr bag-info``: what a bag holds."""
    sp = sub.add_parser('bag-info', help='topics, types, counts, duration of a bag and which '
                                         'configured signals it has')
    sp.add_argument('bag', help='rosbag2 folder, or a .mcap / .db3 file')
    sp.add_argument('--signals', help="the nodes' params file (default: the shipped "
                                      'config/signals.yaml)')
    sp.add_argument('--model', help='model YAML (default: the shipped F-16 model)')
    sp.set_defaults(func=cmd_bag_info)


def _add_replay(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr replay``: publish a bag's messages."""
    sp = sub.add_parser('replay', help="publish a bag's messages on their topics (raw bytes), "
                                       'with /clock, at a chosen rate (needs rclpy)')
    sp.add_argument('bag', help='rosbag2 folder, or a .mcap / .db3 file')
    sp.add_argument('--rate', type=_decimal, default=1.0,
                    help='times real time (default 1; 0: as fast as possible)')
    sp.add_argument('--start', type=_decimal, default=0.0, help='seconds into the bag')
    sp.add_argument('--end', type=_decimal, default=0.0,
                    help='stop before this many seconds into the bag (default 0: the end)')
    sp.add_argument('--topics', nargs='+', help='only these topics')
    sp.add_argument('--clock', action='store_true',
                    help='publish /clock from the bag time (for use_sim_time nodes)')
    sp.add_argument('--wait', type=_whole, default=0,
                    help='wait for this many subscribers on every topic first')
    sp.add_argument('--quiet', action='store_true', help='no progress line')
    sp.set_defaults(func=cmd_replay)


def _add_record(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr record``: record topics into a bag."""
    sp = sub.add_parser('record', help="record the nodes' outputs (or any topics) into a bag "
                                       '(needs rclpy)')
    sp.add_argument('output', help='new bag folder')
    sp.add_argument('--topics', nargs='+', metavar='TOPIC[:TYPE]',
                    help='default: /modelerr/estimate, tolerances, intervals, alarm and '
                         '/diagnostics')
    sp.add_argument('--duration', type=_decimal, default=0.0, help='stop after this many seconds')
    sp.add_argument('--idle', type=_decimal, default=0.0,
                    help='stop after this many seconds without a message')
    sp.add_argument('--stop-file', help='stop when this file appears')
    sp.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap',
                    help='bag storage format')
    sp.add_argument('--quiet', action='store_true', help='no progress line')
    sp.set_defaults(func=cmd_record)


def _add_plot(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr plot``: draw an intervals CSV."""
    sp = sub.add_parser('plot', help='a figure of the intervals CSV that monitor wrote: every '
                                     'output, samples outside, alarms (needs matplotlib)')
    sp.add_argument('intervals', help='CSV from modelerr monitor -o')
    sp.add_argument('-o', '--output', help='figure file, .png/.pdf/.svg (default: the CSV '
                                           'name with .png)')
    sp.add_argument('--start', type=_decimal, help='first time to draw, s')
    sp.add_argument('--end', type=_decimal, help='last time to draw, s')
    sp.add_argument('--title', help='figure title (default: the CSV name)')
    sp.set_defaults(func=cmd_plot)


def _add_status(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr status``: the running nodes' /diagnostics."""
    sp = sub.add_parser('status', help="the running nodes' /diagnostics as a table, refreshing "
                                       '(needs rclpy)')
    sp.add_argument('--once', action='store_true', help='print one table and exit')
    sp.add_argument('--timeout', type=_decimal, default=10.0,
                    help='seconds to wait for a first status (default 10)')
    sp.add_argument('--period', type=_decimal, default=1.0,
                    help='seconds between refreshes (default 1)')
    sp.set_defaults(func=cmd_status)


def _add_call(sub: argparse._SubParsersAction) -> None:
    """Add ``modelerr call``: call an estimator service."""
    sp = sub.add_parser('call', help='call an estimator service: solve_now, freeze, unfreeze, '
                                     'reset (needs rclpy)')
    sp.add_argument('service', choices=['solve_now', 'freeze', 'unfreeze', 'reset'])
    sp.add_argument('--node', default='estimator',
                    help='node name with its namespace, e.g. /f16/estimator (default estimator)')
    sp.add_argument('--timeout', type=_decimal, default=10.0,
                    help='seconds to wait for the service and its answer (default 10)')
    sp.set_defaults(func=cmd_call)


def build_parser() -> argparse.ArgumentParser:
    """Return the ``modelerr`` parser; each subcommand's options are in its ``_add_*``."""
    ap = _Parser(
        prog='modelerr', formatter_class=_HelpFormatter,
        description='Estimate modeling errors of a linear model from flight data (Horak) and '
                    'monitor new data with reachable measurement intervals.')
    ap.add_argument('--version', action='version', version=f'modelerr {__version__}')
    sub = ap.add_subparsers(dest='command', required=True, metavar='COMMAND')
    sub_add = sub.add_parser

    def add_parser(name: str, **kw) -> argparse.ArgumentParser:
        return sub_add(name, formatter_class=_HelpFormatter, **kw)
    sub.add_parser = add_parser  # every command's --help shows its defaults

    # in the order of the COMMAND list in --help
    for add in (_add_simulate, _add_linearize, _add_estimate, _add_validate, _add_monitor,
                _add_diagnose, _add_demo, _add_publish, _add_bag_info, _add_replay, _add_record,
                _add_plot, _add_status, _add_call):
        add(sub)
    return ap


# limits of the numeric options: dest -> (low, low included, high, unit); per command where
# the meaning differs. Every number is also refused when it is NaN or infinite.
MAX_SIM_SECONDS = 36000.0   # 10 h at 5 Hz: 180k samples, about 0.6 GB and 8 s to simulate
_LIMITS: dict[str, tuple[float, bool, float, str]] = {
    'k': (1, True, 10 ** 6, ''),
    'iterations': (1, True, 1000, ''),
    'window': (1, True, 10000, ' samples'),
    'cross_validate': (1, True, 1000, ''),
    'detect_window': (0, False, 1e6, ' seconds'),
    'seed': (0, True, 2 ** 63 - 1, ''),
    'duration': (0, False, MAX_SIM_SECONDS, ' seconds'),
    'start': (0, True, 1e9, ' seconds'),
    'rate': (0, True, 1e6, ''),
    'margin': (0, True, 1e12, ''),
    'warmup': (0, False, 1e6, ' seconds'),
    'end': (0, True, 1e9, ' seconds'),
    'idle': (0, True, 1e7, ' seconds'),
    'wait': (0, True, 1000, ''),
    'workers': (1, True, 10000, ''),
}
_COMMAND_LIMITS = {('record', 'duration'): (0, True, 1e7, ' seconds'),
                   # an interval table's times are the record's: they may be negative
                   ('plot', 'start'): (-1e9, True, 1e9, ' seconds'),
                   ('plot', 'end'): (-1e9, True, 1e9, ' seconds')}
MAX_MESSAGE = 600


def _strict_float(text: str) -> float:
    """Return a number written as a CSV reader takes it (not '1_5', not other scripts' digits)."""
    from .core.records import parse_decimal

    return parse_decimal(text)


def _decimal(text: str) -> float:
    """Argparse type of the numeric options: a decimal number (nan and inf, refused later)."""
    try:
        return _strict_float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'{text[:40]!r} is not a number: write decimal digits with an optional sign, point '
            'and exponent, e.g. 2.5 or 1e-3') from None


def _whole(text: str) -> int:
    """Argparse type of the whole-number options: ASCII digits with an optional sign."""
    if not re.fullmatch(r'\s*[+-]?[0-9]+\s*', text) or len(text) > 40:
        raise argparse.ArgumentTypeError(f'{text[:40]!r} is not a whole number: write decimal '
                                         'digits, e.g. 3')
    return int(text)


def _check_numbers(args: argparse.Namespace) -> None:
    """Refuse out-of-range, NaN or infinite numeric options, naming the option and range."""
    for key, default in _LIMITS.items():
        val = getattr(args, key, None)
        if val is None or isinstance(val, bool):
            continue
        lo, incl, hi, unit = _COMMAND_LIMITS.get((args.command, key), default)
        ok = math.isfinite(val) and (val >= lo if incl else val > lo) and val <= hi
        if not ok:
            cond = f'{">=" if incl else ">"} {lo:g} and <= {hi:g}{unit}'
            raise UsageError(f'--{key.replace("_", "-")} must be {cond} (got {val!r:.40})')


def _one_line(text: str) -> str:
    """Return the message on one line, at most :data:`MAX_MESSAGE` characters."""
    text = ' '.join(str(text).split())
    if len(text) > MAX_MESSAGE:
        text = f'{text[:MAX_MESSAGE - 120]} ...({len(text)} chars)... {text[-80:]}'
    return text


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that it unwinds as Ctrl-C does (temporaries go)."""


def _terminate(signum: int, frame: Any) -> None:
    raise Terminated()


def _quiet_stdout() -> None:
    """After a broken pipe: stdout to /dev/null, so the exit's flush has nothing to complain of."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """
    Entry point of ``modelerr``.

    Returns the exit code (0 success, 2 bad input, 1 internal error, 130 interrupted, 143
    terminated by SIGTERM, 141 when the reader of stdout went away, e.g. ``| head``: quietly);
    only ``--help`` and ``--version``-like actions of argparse raise SystemExit(0). SIGTERM
    unwinds as Ctrl-C does: a partial output's temporary file or folder is removed.
    """
    import signal
    import threading

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return _main(argv)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main(argv: Sequence[str] | None) -> int:
    if sys.stdout is None:      # started with stdout closed (`>&-`): the tables go nowhere
        sys.stdout = open(os.devnull, 'w')
    if sys.stderr is None:      # stderr closed (`2>&-`): progress and errors go nowhere
        sys.stderr = open(os.devnull, 'w')
    parser = build_parser()
    args = argparse.Namespace(command=None)
    try:
        args = parser.parse_args(argv)
        _check_numbers(args)
        code = int(args.func(args) or 0)
        sys.stdout.flush()      # a closed pipe is seen here, not at the interpreter's exit
        return code
    except BrokenPipeError:
        _quiet_stdout()         # `modelerr ... | head`: the reader has what it wanted
        return 141
    except ModelerrError as exc:
        print(f'modelerr: error: {_one_line(exc)}', file=sys.stderr)
        return 2
    except OSError as exc:
        what = _one_line(f'{exc.strerror or exc}: {exc.filename or ""}'.rstrip(': '))
        print(f'modelerr: error: {what}', file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        if isinstance(exc, Terminated):
            print('modelerr: terminated', file=sys.stderr)
            return 143
        print('modelerr: interrupted', file=sys.stderr)
        return 130
    except ImportError as exc:
        root = (exc.name or '').split('.')[0]
        extra = {'rosbags': 'bags', 'mcap': 'bags', 'matplotlib': 'plot', 'dask': 'fleet',
                 'distributed': 'fleet', 'jsbsim': 'jsbsim'}.get(root, 'ros')
        if root and root != 'modelerr_ros':
            print(f'modelerr: error: {args.command} needs {root!r}, which is not installed: '
                  f"pip install 'modelerr_ros[{extra}]' (or use a ROS 2 installation)",
                  file=sys.stderr)
            return 2
        raise
    except Exception as exc:  # noqa: BLE001 - the user never sees a traceback
        if os.environ.get('MODELERR_DEBUG'):
            raise
        print(f'modelerr: internal error: {type(exc).__name__}: {_one_line(exc)} (set '
              'MODELERR_DEBUG=1 for the traceback and report it)', file=sys.stderr)
        return 1


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
