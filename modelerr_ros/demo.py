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

"""``modelerr demo f16``: the paper's example end to end, with figures."""

from __future__ import annotations

from pathlib import Path
import time
from typing import Sequence

import numpy as np

from .comparison import compare, comparison_table, flight, HELDOUT_SEEDS, ONSET, WITHIN_S
from .core.records import write_record_csv
from .core.rmi import intervals
from .core.solver import estimate, EstimateOptions, tolerance_estimate
from .core.validate import cross_validate, validate_record
from .examples import f16
from .report import estimate_table, table

NOMINAL_FRACTION = 0.05


def width_comparison(model, rec, est_plain, est_corr):
    """Mean interval width per output: nominal +-5 %, estimated, corrected + estimated."""
    nominal = tolerance_estimate(model, NOMINAL_FRACTION * np.abs(model.nominal_values),
                                 window=est_plain.window)
    ivs = {'nominal': intervals(nominal, rec), 'estimated': intervals(est_plain, rec),
           'corrected': intervals(est_corr, rec)}
    widths = {k: iv.width.mean(axis=0) for k, iv in ivs.items()}
    return ivs, widths


UNITS = {'rad': ('deg', 180.0 / np.pi), 'rad/s': ('deg/s', 180.0 / np.pi)}
F16_UNITS = {'theta': 'rad', 'q': 'rad/s', 'alpha': 'rad'}


def _display(name: str) -> tuple[str, float]:
    """Axis label and factor for an output: the F-16's radians are drawn in degrees."""
    unit = F16_UNITS.get(name, '')
    shown, k = UNITS.get(unit, (unit, 1.0))
    return f'{name} ({shown})' if shown else name, k


def plot_cases(path: Path, cases: list[tuple[str, object]], output: int, name: str,
               window: tuple[float, float], sharey: bool = True,
               onset: float | None = None) -> None:
    """
    Draw one output's interval for several tolerance sets, one panel each, on one figure.

    Each panel title gives the mean interval width over the whole record and its ratio to
    the first case's (the nominal tolerances): the paper's Figs. 1-3 in one picture.

    Parameters
    ----------
    path : Path
        PNG to write.
    cases : list of (label, Intervals)
        The first case is the reference of the width ratios.
    output : int
        Output index.
    name : str
        Output name (for the axis label and units).
    window : (float, float)
        Time window drawn (s).
    sharey : bool
        One vertical scale for every panel.
    onset : float or sequence of float, optional
        Damage onset (or onsets), drawn as a dashed line.
    notes : sequence of (float, str), optional
        Text written at those times on the top panel (e.g. each diagnosis beside its alarm).

    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    label, k = _display(name)
    ref = float(cases[0][1].width[:, output].mean())
    fig, axes = plt.subplots(len(cases), 1, figsize=(9, 2.5 * len(cases) + 0.4), sharex=True,
                             sharey=sharey, dpi=110)
    for ax, (title, iv) in zip(np.atleast_1d(axes), cases):
        t = iv.time
        sel = (t >= window[0]) & (t <= window[1])
        ax.fill_between(t[sel], k * iv.lower[sel, output], k * iv.upper[sel, output],
                        color='tab:blue', alpha=0.3, lw=0, label='reachable interval')
        ax.plot(t[sel], k * iv.nominal[sel, output], color='tab:blue', lw=0.9, ls='--',
                label='nominal model')
        ax.plot(t[sel], k * iv.y[sel, output], 'k.', ms=2.5, label='measurement')
        out = sel & iv.outside[:, output]
        if out.any():
            ax.plot(t[out], k * iv.y[out, output], '.', color='tab:red', ms=3.5,
                    label='outside')
        for i, at in enumerate(np.atleast_1d(onset if onset is not None else [])):
            ax.axvline(float(at), color='tab:red', ls='--', lw=1,
                       label='damage onset' if i == 0 else None)
        w = float(iv.width[:, output].mean())
        ratio = '' if w == ref else f', {ref / w:.2f}x narrower than the top panel'
        ax.set_title(f'{title}: mean width {k * w:.3g} {label.split("(")[-1].rstrip(")")}'
                     f'{ratio}', fontsize=9.5)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(loc='lower left', fontsize=8, ncol=3)
    np.atleast_1d(axes)[-1].set_xlabel('time (s)')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_outputs(path: Path, iv, names: list[str], title: str,
                 window: tuple[float, float] | None = None,
                 onset: float | Sequence[float] | None = None,
                 notes: Sequence[tuple[float, str]] = ()) -> None:
    """
    Draw every output's interval, one panel each, with the samples outside and the alarms.

    Parameters
    ----------
    path : Path
        PNG to write.
    iv : Intervals
        Intervals of one record.
    names : list of str
        Output names in model order.
    title : str
        Figure title.
    window : (float, float), optional
        Time window drawn (s).
    onset : float or sequence of float, optional
        Damage onset (or onsets), drawn as a dashed line.
    notes : sequence of (float, str), optional
        Text written at those times on the top panel (e.g. each diagnosis beside its alarm).

    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    t = iv.time
    sel = np.ones(t.size, dtype=bool) if window is None else (t >= window[0]) & (t <= window[1])
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.2 * len(names) + 0.6), sharex=True,
                             dpi=110)
    alarm = iv.alarm & sel
    edges = np.diff(np.concatenate([[0], alarm.astype(int), [0]]))
    spans = list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))
    for o, (ax, name) in enumerate(zip(np.atleast_1d(axes), names)):
        label, k = _display(name)
        ax.fill_between(t[sel], k * iv.lower[sel, o], k * iv.upper[sel, o], color='tab:blue',
                        alpha=0.3, lw=0, label='reachable interval')
        ax.plot(t[sel], k * iv.y[sel, o], 'k.', ms=2, label='measurement')
        out = sel & iv.outside[:, o]
        if out.any():
            ax.plot(t[out], k * iv.y[out, o], '.', color='tab:red', ms=3.5,
                    label=f'outside ({int(out.sum())})')
        for a, b in spans:
            ax.axvspan(t[a], t[b - 1] + (t[1] - t[0] if t.size > 1 else 0.0), color='tab:red',
                       alpha=0.12, lw=0)
        for i, at in enumerate(np.atleast_1d(onset if onset is not None else [])):
            ax.axvline(float(at), color='tab:red', ls='--', lw=1,
                       label='damage onset' if i == 0 else None)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc='lower left', fontsize=7, ncol=4)
    top = np.atleast_1d(axes)[0]
    for at, text in notes:
        top.annotate(text, xy=(float(at), 1.0), xycoords=('data', 'axes fraction'),
                     xytext=(3, -3), textcoords='offset points', ha='left', va='top',
                     fontsize=7, color='tab:red',
                     bbox={'boxstyle': 'round,pad=0.2', 'fc': 'white', 'ec': 'tab:red',
                           'alpha': 0.85})
    first = t[alarm][0] if alarm.any() else None
    np.atleast_1d(axes)[-1].set_xlabel('time (s)')
    fig.suptitle(title + ('' if first is None else f'; alarm (shaded) from {first:.1f} s'),
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_f16_demo(out: Path, seed: int = 0, duration: float = 500.0) -> int:
    """Simulate, estimate with and without correction, monitor, compare, plot."""
    out.mkdir(parents=True, exist_ok=True)
    model = f16.f16_model()
    print(f'F-16 longitudinal, {model.Q} uncertain entries varying slowly within +-5 % '
          f'(seed {seed}, {duration:g} s at {model.dt} s)')
    t0 = time.perf_counter()
    rec, truth = f16.simulate(duration=duration, seed=seed, model=model)
    write_record_csv(out / 'flight.csv', model, rec)
    print(f'simulated {rec.N} samples in {time.perf_counter() - t0:.2f} s -> '
          f'{out / "flight.csv"}')

    est_plain = estimate(model, [rec], EstimateOptions(correction=False))
    est_corr = estimate(model, [rec], EstimateOptions(correction=True))
    est_plain.save(out / 'estimate_no_correction.json')
    est_corr.save(out / 'estimate.json')
    print('\n== estimated tolerances without correction')
    print(estimate_table(est_plain))
    print('\n== constant correction, then estimated tolerances')
    print(estimate_table(est_corr))
    true_mean = truth['delta'].mean(axis=0)
    print('\n== correction against the simulated mean deviation of each entry')
    print(table(['entry', 'true mean dev %', 'correction %'],
                [[e.name, 100 * true_mean[q] * np.sign(e.nominal),
                  100 * est_corr.parameters[q].correction / abs(e.nominal)]
                 for q, e in enumerate(model.uncertain)]))

    ivs, widths = width_comparison(model, rec, est_plain, est_corr)
    rows = []
    for o, name in enumerate(model.outputs):
        wn, we, wc = widths['nominal'][o], widths['estimated'][o], widths['corrected'][o]
        rows.append([name, F16_UNITS.get(name, ''), wn, we, wc, f'{wn / we:.2f}x',
                     f'{wn / wc:.2f}x'])
    print('\n== mean interval width (upper - lower) on the training flight (paper: ~3x '
          'narrower with estimated tolerances, 5-8x with correction)')
    print(table(['output', 'unit', 'nominal +-5%', 'estimated', 'corr.+estimated',
                 'nominal/est', 'nominal/corr'], rows))
    cov = {k: int(iv.outside.any(axis=1).sum()) for k, iv in ivs.items()}
    print(f'training samples outside their intervals: nominal +-5% {cov["nominal"]}, '
          f'estimated {cov["estimated"]}, corrected+estimated {cov["corrected"]}')
    ordered = all(widths['corrected'][o] < widths['estimated'][o] < widths['nominal'][o]
                  for o in range(model.m))
    print(f'width order corrected < estimated < nominal for every output: '
          f'{"yes" if ordered else "NO"}')
    lo, hi = 30.0, 50.0
    o = model.outputs.index('theta')
    plot_cases(out / 'fig1-3_intervals.png',
               [('Fig. 1: tolerances +-5 % of nominal', ivs['nominal']),
                ('Fig. 2: estimated tolerances', ivs['estimated']),
                ('Fig. 3: constant correction + estimated tolerances', ivs['corrected'])],
               o, 'theta', (lo, hi))
    print(f'figure: {out / "fig1-3_intervals.png"} (pitch angle, {lo:g}-{hi:g} s of the '
          'training flight)')
    if cov['estimated'] or cov['corrected']:
        print('ERROR: a training sample lies outside its interval')
        return 1
    held_out_section(model, est_corr, duration)
    observer_section(out)
    return 0


def observer_section(out: Path) -> dict:
    """Open loop against the one-step predictor on noisy held-out flights, with figures."""
    out.mkdir(parents=True, exist_ok=True)
    losses = (0.05, 0.10, 0.15)
    print('\n== open loop against the observer (one-step predictor, steady-state Kalman gain) '
          f'on noisy flights: train seeds 1-5 (leave-one-flight-out margin), held-out seeds '
          f'{", ".join(map(str, HELDOUT_SEEDS))}, elevator loss from {ONSET:g} s')
    t0 = time.perf_counter()
    arms = compare(losses, nominal=True, search=True)
    headers, rows = comparison_table(arms, losses)
    print(table(headers, rows))
    ol = next(a for a in arms if a.name.startswith('open loop, est'))
    ob = next(a for a in arms if a.name.startswith('observer, est'))
    print(f'mean theta half-width: open loop {ol.mean_half_deg:.3g} deg, observer '
          f'{ob.mean_half_deg:.3g} deg ({ol.mean_half_deg / ob.mean_half_deg:.1f}x narrower); '
          f'"found" = first alarm within {WITHIN_S:g} s of the onset; nominal +-5 % widened by '
          f'the smallest factor with no alarm on the held-out healthy flights; '
          f'{time.perf_counter() - t0:.0f} s')
    seed, loss = HELDOUT_SEEDS[0], 0.10
    rec = flight(seed, loss)
    o = 0
    cases = []
    for a in (ol, ob):
        o = a.estimate.model.outputs.index('theta')
        cases.append((f'{a.name} x{a.margin:.3g}', intervals(a.estimate, rec)))
    plot_cases(out / 'fig4-5_open_loop_vs_observer.png', cases, o, 'theta',
               (ONSET - 50.0, ONSET + 50.0), sharey=False, onset=ONSET)
    plot_outputs(out / 'fig5_observer_outputs.png', cases[1][1], list(ob.estimate.model.outputs),
                 f'Observer x{ob.margin:.3g}, held-out seed {seed}, elevator -{100 * loss:.0f} % '
                 f'at {ONSET:g} s', (ONSET - 50.0, ONSET + 50.0), onset=ONSET)
    print(f'figures: {out / "fig4-5_open_loop_vs_observer.png"} (pitch angle), '
          f'{out / "fig5_observer_outputs.png"} (every output, alarms)')
    return {'arms': arms}


def held_out_section(model, one_flight, duration: float, loss: float = 0.2) -> dict:
    """One-flight tolerances vs five flights + leave-one-out margin, on held-out flights."""
    print('\n== tolerances on new flights (held-out seeds 101-103, healthy and with a '
          f'{100 * loss:.0f} % elevator loss from {duration / 2:g} s)')
    train = [f16.simulate(duration=duration, seed=s, model=model)[0] for s in range(1, 6)]
    margin, per = cross_validate(model, train)
    joint = estimate(model, train).with_margin(margin)
    onset = duration / 2
    rows, result = [], {'one': [], 'joint': []}
    for s in (101, 102, 103):
        healthy = f16.simulate(duration=duration, seed=s, model=model)[0]
        damaged = f16.simulate(duration=duration, seed=s, model=model,
                               damage=[f16.Damage('M_de', 1.0 - loss, onset)])[0]
        for key, est in (('one', one_flight), ('joint', joint)):
            h = validate_record(est, healthy)
            d = validate_record(est, damaged, onset=onset)
            result[key].append((h, d))
            rows.append([f'seed {s}', 'one flight, margin 1' if key == 'one'
                         else f'5 flights, margin {margin:.3g}', h.alarm_samples,
                         '-' if h.first_alarm is None else f'{h.first_alarm:.4g}',
                         '-' if d.delay is None else f'{d.delay:.4g}'])
    print(table(['flight', 'estimate', 'false alarm samples', 'first false alarm s',
                 'damage detected after s'], rows))
    print(f'leave-one-flight-out margins: {", ".join(f"{m:.3g}" for m in per)} -> {margin:.3g}')
    return result
