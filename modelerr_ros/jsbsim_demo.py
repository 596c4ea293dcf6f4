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
``modelerr demo jsbsim``: detection in turbulence on aircraft the project did not write.

Per aircraft (the ones with a shipped model file: c172p, 737):

1. Fly the training set with JSBSim: five calm flights and one in light turbulence, and the
   held-out flights no estimate is made from: healthy in calm air and in light turbulence,
   and damaged from half the flight on (elevator effectiveness -30 % and -15 %, pitch damping
   x0.5, elevator -30 % in light turbulence). Every flight is written as CSV.
2. Estimate from the six training CSVs with the shipped model file (``process_noise: learn``)
   as ``modelerr estimate`` does: the process noise learned from the innovations, the
   disturbed samples left out of the LP, the window test calibrated; the estimate is written
   as JSON. The same from the five calm flights alone, for the tolerance ratio.
3. Validate every held-out flight (alarm, delay from the onset) and draw the pitch rate of the
   damaged flight in turbulence with its intervals.

The flight list is shared with ``benchmarks/bench_jsbsim.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import shutil
import time
from typing import Sequence, TYPE_CHECKING

import numpy as np

from .core.errors import UsageError

if TYPE_CHECKING:   # the core is imported when the demo runs (a fast --help)
    from .core.estimate import Estimate
    from .core.model import LinearModel

#: the aircraft the demo flies, with the shipped model file of each
MODEL_FILES = {'c172p': 'c172p_longitudinal.yaml', '737': '737_longitudinal.yaml'}
DEFAULT_AIRCRAFT = ('c172p', '737')
DURATION = 500.0          # s, each flight
MIN_DURATION = 100.0      # s: the window test's 30 s windows on both sides of the onset
CALM_TRAIN = (1, 2, 3, 4, 5)
TURB_TRAIN = 6
#: delays (s) within which each damage must be found
WITHIN_S = {301: 20.0, 302: 100.0, 303: 30.0, 304: 60.0}


@dataclass(frozen=True)
class Flight:
    """
    One flight of the demo and the benchmark.

    Attributes
    ----------
    label : str
        Short name (a column of the benchmark's table).
    kind : str
        What the flight is, for the demo's table.
    seed : int
        Seeds maneuvers, sensor noise and gusts.
    turbulence : str
        ``'none'`` or ``'light'``.
    damage : str
        ``KIND=FACTOR`` without the time (``''``: healthy); the damage starts at the onset.

    """

    label: str
    kind: str
    seed: int
    turbulence: str = 'none'
    damage: str = ''

    def spec(self, onset: float) -> str:
        """Return the damage as :func:`~modelerr_ros.examples.jsbsim.parse_damage` reads it."""
        return f'{self.damage}@{onset:g}' if self.damage else ''

    @property
    def stem(self) -> str:
        """Return the CSV name without its suffix: the seed, the damage, ``turb``."""
        kind, _, factor = self.damage.partition('=')
        short = {'elevator': 'elev', 'pitch_damping': 'damping'}.get(kind, kind)
        return '_'.join([str(self.seed)] + ([short + factor] if self.damage else [])
                        + ([] if self.turbulence == 'none' else ['turb']))


TRAINING = tuple(Flight(f'train {s}', 'training, calm', s) for s in CALM_TRAIN) + (
    Flight(f'train {TURB_TRAIN}', 'training, light turbulence', TURB_TRAIN, 'light'),)
HEALTHY = tuple(Flight(f'calm {s}', 'healthy', s) for s in (101, 102, 103)) + tuple(
    Flight(f'turb {s}', 'healthy', s, 'light') for s in (201, 202, 203))
DAMAGED = (Flight('elev -30%', 'elevator -30 %', 301, damage='elevator=0.7'),
           Flight('elev -15%', 'elevator -15 %', 302, damage='elevator=0.85'),
           Flight('Mq x0.5', 'pitch damping x0.5', 303, damage='pitch_damping=0.5'),
           Flight('elev -30% turb', 'elevator -30 %', 304, 'light', 'elevator=0.7'))
#: the flight of the figure: damage in turbulence
FIGURE_FLIGHT = DAMAGED[-1]
JSBSIM_UNITS = {'theta': 'deg', 'q': 'deg/s', 'alpha': 'deg'}


def fly(aircraft: str, flight: Flight, duration: float = DURATION):
    """Fly ``flight`` (damage from half the duration); return the Record."""
    from .examples import jsbsim

    dmg = (jsbsim.parse_damage(flight.spec(duration / 2)),) if flight.damage else ()
    rec, _ = jsbsim.simulate(aircraft, duration=duration, seed=flight.seed,
                             turbulence=flight.turbulence, damage=dmg)
    return rec


def tolerance_ratio(with_turbulent: np.ndarray, calm_only: np.ndarray) -> np.ndarray:
    """
    Per entry: tolerance with the turbulent training flight over the tolerance without it.

    1 where the tolerance did not grow (0 over 0 too), inf where a tolerance of 0 became
    positive.
    """
    t, c = np.asarray(with_turbulent, float), np.asarray(calm_only, float)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(t <= c * (1 + 1e-6), 1.0, t / c)


def parse_aircraft(text: str | None) -> tuple[str, ...]:
    """Return the aircraft of ``--aircraft A,B`` (default both); UsageError naming the choice."""
    if text is None:
        return DEFAULT_AIRCRAFT
    names = [a.strip() for a in str(text).split(',')]
    choice = ', '.join(MODEL_FILES)
    if not all(names):
        raise UsageError(f'--aircraft {text[:80]!r}: give aircraft names separated by commas '
                         f'(from {choice})')
    for a in names:
        if a not in MODEL_FILES:
            raise UsageError(f'--aircraft: demo jsbsim has no model file for {a[:40]!r}: use '
                             f'{choice} (or for another aircraft: modelerr linearize jsbsim, '
                             'simulate jsbsim, estimate)')
    if len(set(names)) != len(names):
        raise UsageError(f'--aircraft {text[:80]!r} names an aircraft twice')
    return tuple(names)


def check_duration(duration: float) -> None:
    """Refuse flights too short for the window test on both sides of the onset."""
    if not duration >= MIN_DURATION:
        raise UsageError(f'--duration {duration:g}: demo jsbsim needs flights of at least '
                         f'{MIN_DURATION:g} s (the damage starts at half of it; the window test '
                         'needs 30 s windows before and after)')


def _delay(v, onset: float | None) -> str:
    if v.first_alarm is None:
        return '-'
    if onset is None:
        return f'first alarm {v.first_alarm:.1f} s'
    if v.first_alarm < onset:
        return f'before onset: {v.first_alarm:.1f} s'
    return f'{v.delay:.1f}'


def plot_detection(path: Path, iv, ratio: np.ndarray, outputs: Sequence[str], name: str,
                   entries: Sequence[str], title: str, window: tuple[float, float],
                   onset: float) -> None:
    """
    Draw one output's intervals above the window test, the alarm shaded, the onset marked.

    Parameters
    ----------
    path : Path
        PNG to write.
    iv : Intervals
        The record's intervals (their alarm holds the window test's).
    ratio : ndarray (N, Q)
        :func:`~modelerr_ros.core.disturbance.window_test_ratio` of the record.
    outputs : sequence of str
        Output names in model order.
    name : str
        The output drawn (in degrees or deg/s, as the JSBSim models have them).
    entries : sequence of str
        Entry names; the one with the largest ratio after the onset is drawn in colour.
    title : str
        Figure title.
    window : (float, float)
        Time window drawn (s).
    onset : float
        Damage onset (s).

    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    t = iv.time
    sel = (t >= window[0]) & (t <= window[1])
    output = list(outputs).index(name)
    unit = JSBSIM_UNITS.get(name, '')
    after = sel & (t >= onset - 1e-9)
    top = int(np.argmax(np.where(np.isfinite(ratio[after]), ratio[after], 0.0).max(axis=0)))
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 4.6), sharex=True, dpi=90,
                                 gridspec_kw={'height_ratios': [3, 2]})
    ax.fill_between(t[sel], iv.lower[sel, output], iv.upper[sel, output], color='tab:blue',
                    alpha=0.3, lw=0, label='reachable interval')
    ax.plot(t[sel], iv.y[sel, output], 'k.', ms=1.8, label='measurement')
    out = sel & iv.outside[:, output]
    ax.plot(t[out], iv.y[out, output], '.', color='tab:red', ms=4,
            label=f'outside ({int(out.sum())})')
    for q in range(ratio.shape[1]):
        if q != top:
            bx.plot(t[sel], ratio[sel, q], color='0.6', lw=0.6,
                    label='other entries' if q == (1 if top == 0 else 0) else None)
    bx.plot(t[sel], ratio[sel, top], color='tab:orange', lw=1.2, label=entries[top])
    bx.axhline(1.0, color='k', lw=0.8, ls=':', label='limit')
    alarm = iv.alarm & sel
    edges = np.diff(np.concatenate([[0], alarm.astype(int), [0]]))
    dt = t[1] - t[0] if t.size > 1 else 0.0
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        for x in (ax, bx):
            x.axvspan(t[a], t[b - 1] + dt, color='tab:red', alpha=0.12, lw=0)
    for x in (ax, bx):
        x.axvline(onset, color='tab:red', ls='--', lw=1, label='damage onset' if x is ax
                  else None)
        x.grid(alpha=0.3)
    first = t[alarm][0] if alarm.any() else None
    ax.set_ylabel(f'{name} ({unit})' if unit else name)
    ax.legend(loc='lower left', fontsize=7, ncol=4)
    ax.set_title(title + ('' if first is None else f'; alarm (shaded) from {first:.1f} s'),
                 fontsize=9)
    bx.set_ylabel('window score / limit', fontsize=8)
    bx.set_xlabel('time (s)')
    bx.legend(loc='upper left', fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _fly_all(aircraft: str, folder: Path, duration: float) -> dict:
    """Fly the training and the held-out flights; return each flight's CSV path."""
    from .examples import jsbsim

    t0 = time.perf_counter()
    paths = {}
    for role, flights in (('train', TRAINING), ('heldout', HEALTHY + DAMAGED)):
        for f in flights:
            p = folder / f'{role}_{f.stem}.csv'   # e.g. heldout_304_elev0.7_turb.csv
            jsbsim.write_flight_csv(p, fly(aircraft, f, duration))
            paths[f] = p
    print(f'flew {len(TRAINING)} training and {len(HEALTHY) + len(DAMAGED)} held-out flights '
          f'of {duration:g} s in {time.perf_counter() - t0:.1f} s -> {folder}', flush=True)
    return paths


def _heldout_table(est: Estimate, model: LinearModel, paths: dict, onset: float
                   ) -> tuple[list, list]:
    """Validate every held-out flight and print the table; return its rows and the misses."""
    from .core.records import read_csv
    from .core.validate import validate_record
    from .report import table

    rows, missed = [], []
    for f in HEALTHY + DAMAGED:
        rec = read_csv(paths[f], model)
        at = onset if f.damage else None
        v = validate_record(est, rec, onset=at)
        alarm = v.alarm_samples > 0
        if f.damage:
            ok = v.delay is not None and v.first_alarm >= onset and v.delay <= WITHIN_S[f.seed]
        else:
            ok = not alarm
        if not ok:
            missed.append(paths[f].name)
        rows.append([paths[f].name, 'healthy' if not f.damage else f.kind, f.turbulence,
                     f'{at:g}' if at is not None else '-', 'yes' if alarm else 'no',
                     _delay(v, at),
                     f'<= {WITHIN_S[f.seed]:g} s' if f.damage else 'none',
                     _diagnosis(est, rec, v.first_alarm)])
    print('\nheld-out flights (no estimate was made from them), est.json, k=3; delay: s from '
          'the onset to the first alarm (intervals or window test); diagnosis: the entry '
          'isolated after the alarm, times its healthy value (modelerr diagnose)')
    print(table(['held-out flight', 'kind', 'turbulence', 'onset s', 'alarm', 'delay s',
                 'required', 'diagnosis'], rows))
    print("required: the delay the damage must be found within ('none': no alarm on a healthy "
          'flight)')
    return rows, missed


def _diagnosis(est: Estimate, rec, first_alarm: float | None) -> str:
    """Return what ``modelerr diagnose`` isolates on ``rec`` after its alarm ('-': no alarm)."""
    from .core.diagnose import diagnose
    from .core.errors import ModelerrError

    if first_alarm is None:
        return '-'
    try:
        d = diagnose(est, rec, alarm=first_alarm)
    except ModelerrError as exc:
        return f'none ({str(exc)[:40]})'
    if not d.isolated:
        return 'none isolated'
    if d.kind != 'entry':
        return f'{d.kind} fault: {", ".join(d.isolated)}'
    return ', '.join(f'{n} x{d.entry(n).value / d.entry(n).healthy:.2f}' for n in d.isolated)


def _tolerance_table(est: Estimate, calm_only: Estimate) -> np.ndarray:
    """Print the tolerances with and without the turbulent flight; return their ratio."""
    from .report import table

    ratio = tolerance_ratio(est.tolerances, calm_only.tolerances)
    trows = []
    for q, p in enumerate(est.parameters):
        nom = abs(p.nominal)
        trows.append([p.name, f'{p.nominal:.4g}', f'{100 * p.correction / nom:+.2f}',
                      f'{100 * p.tolerance / nom:.3g}',
                      f'{100 * calm_only.tolerances[q] / nom:.3g}', f'{ratio[q]:.3g}'])
    print('\ntolerances (% of |nominal|): trained with the turbulent flight and on the 5 calm '
          'flights only')
    print(table(['entry', 'nominal', 'correction %', 'tol % 5 calm + 1 turb', 'tol % 5 calm',
                 'ratio'], trows))
    print(f'largest tolerance ratio {np.max(ratio):.3g} (required <= 2: the gusts are not '
          'turned into tolerances; 0 over 0 counts as 1)')
    return ratio


def _detection_figure(aircraft: str, out: Path, est: Estimate, model: LinearModel, paths: dict,
                      onset: float) -> Path:
    """Draw the figure flight's pitch rate intervals and window test; return the PNG path."""
    from .core.disturbance import window_test_ratio
    from .core.records import read_csv
    from .core.rmi import intervals

    figure = out / f'jsbsim_{aircraft}_turbulent_damage.png'
    rec = read_csv(paths[FIGURE_FLIGHT], model)
    iv = intervals(est, rec)
    ratio_w = window_test_ratio(est, rec)
    lo, hi = max(0.0, onset - 100.0), min(float(rec.time[-1]), onset + 100.0)
    outside = int(iv.outside[iv.time >= onset - 1e-9].any(axis=1).sum())
    plot_detection(figure, iv, ratio_w, model.outputs, 'q', model.entry_names,
                   f'JSBSim {aircraft}, held-out flight {FIGURE_FLIGHT.seed}: light turbulence,'
                   f' elevator -30 % from {onset:g} s', (lo, hi), onset)
    print(f'figure: {figure} (pitch rate q and the window test, {lo:g}-{hi:g} s; {outside} '
          'samples outside an interval after the onset)')
    return figure


def run_aircraft(aircraft: str, out: Path, duration: float = DURATION) -> dict:
    """
    Run the demo on one aircraft; print its tables; write CSVs, model, estimates, figure.

    Returns
    -------
    dict
        ``'rows'`` the held-out table's rows, ``'ratio'`` the tolerance ratio per entry,
        ``'estimate'`` and ``'calm_only'`` the estimates, ``'figure'`` the PNG's path,
        ``'missed'`` the held-out flights whose result is not the expected one.

    """
    from .core.disturbance import learned_estimate
    from .core.model import load_model
    from .core.records import read_csv
    from .examples import jsbsim
    from .signals import shipped_config

    folder = out / aircraft
    folder.mkdir(parents=True, exist_ok=True)
    shipped = shipped_config(MODEL_FILES[aircraft])
    model_path = folder / shipped.name
    shutil.copyfile(shipped, model_path)
    model = load_model(model_path)
    onset = duration / 2
    speed, alt = jsbsim.DEFAULT_CONDITIONS[aircraft]
    print(f'\n== JSBSim {aircraft}, trimmed at {speed:g} kt, {alt:g} ft; model file '
          f'{model_path} (process_noise: learn)', flush=True)
    paths = _fly_all(aircraft, folder, duration)

    # as modelerr estimate does: the records read back from the CSVs the user gets
    train = [read_csv(paths[f], model) for f in TRAINING]
    t0 = time.perf_counter()
    est, fit = learned_estimate(model, train)
    calm_only, _ = learned_estimate(model, train[:len(CALM_TRAIN)])
    est.save(folder / 'est.json')
    calm_only.save(folder / 'est_calm_only.json')
    frac = ', '.join(f'{100 * f:.0f} %' for f in est.disturbance.disturbed_fraction)
    print(f'estimated from the 6 training flights and from the 5 calm ones in '
          f'{time.perf_counter() - t0:.1f} s -> {folder / "est.json"}, '
          f'{folder / "est_calm_only.json"}')
    print(f'learned process noise {", ".join(f"{s}={w:.3g}" for s, w in zip(model.states, fit.W))}'
          f' (per state per sample); samples disturbed per training flight: {frac}')
    print(f'the same as: modelerr estimate {model_path} {folder}/train_*.csv -o '
          f'{folder / "est.json"}', flush=True)

    rows, missed = _heldout_table(est, model, paths, onset)
    ratio = _tolerance_table(est, calm_only)
    figure = _detection_figure(aircraft, out, est, model, paths, onset)
    return {'rows': rows, 'ratio': ratio, 'estimate': est, 'calm_only': calm_only,
            'figure': figure, 'missed': missed}


def run_jsbsim_demo(out: Path, aircraft: Sequence[str] = DEFAULT_AIRCRAFT,
                    duration: float = DURATION) -> int:
    """Run the demo on each aircraft; returns 0 (the tables are the result)."""
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    print(f'JSBSim demo: {", ".join(aircraft)}; training {len(CALM_TRAIN)} calm flights + 1 '
          f'in light turbulence (seeds {CALM_TRAIN[0]}-{TURB_TRAIN}), held out '
          f'{len(HEALTHY)} healthy and {len(DAMAGED)} damaged flights, {duration:g} s each, '
          f'damage from {duration / 2:g} s')
    summary = []
    for a in aircraft:
        r = run_aircraft(a, out, duration)
        summary.append(f'{a}: {len(HEALTHY) + len(DAMAGED) - len(r["missed"])} of '
                       f'{len(HEALTHY) + len(DAMAGED)} held-out flights as required, largest '
                       f'tolerance ratio {np.max(r["ratio"]):.3g}')
    print(f'\n{"; ".join(summary)}; {time.perf_counter() - t0:.0f} s')
    return 0
