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
``modelerr demo mission``: battle-damage monitoring with the live nodes, from a bag.

1. Five earlier healthy flights give a joint estimate with a leave-one-flight-out margin
   (several flights and a calibrated margin), with the model the shipped node configs run
   (the F-16 with its observer); its samples file lets the estimator keep their rows.
2. The mission flight is a bag (MCAP) with a loss of elevator effectiveness mid-flight.
3. The estimator (``learn_then_monitor``: learns the first minutes, then freezes) and the RMI
   node run as separate processes with simulated time and the shipped configs;
   ``modelerr replay --clock`` plays the bag faster than real time; ``modelerr record`` records
   what the nodes publish.
4. From the recorded bag: false alarms before the damage, detection delay; offline, with the
   live estimator's final estimate: the smallest detectable loss against nominal +-5 %
   tolerances; beside it the open-loop model (the paper's method) on the same data, offline.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import time
from typing import Sequence

from msg_adapters.encode import decode_estimate, decode_intervals
from msg_adapters.fields import stamp_ns
import numpy as np

from .bag import write_bag
from .core.estimate import Estimate
from .core.model import LinearModel
from .core.records import make_record, Record, write_record_csv
from .core.risk import false_alarm_risk, max_score_risk, records_needed
from .core.rmi import alarm_rule, DEFAULT_K, Intervals, intervals, is_outside
from .core.solver import estimate, tolerance_estimate
from .core.stream import samples_path, save_samples
from .core.validate import cross_validate, fold_margins, left_out_scores, margin_needed
from .demo import plot_outputs
from .examples import f16
from .player import record_messages
from .report import table
from .signals import load_params_file, shipped_config, signal_specs

ONSET = 400.0
LOSS = 0.4
#: the second failure of the mission flight: pitch damping M_q times DAMPING from ONSET2
ONSET2 = 600.0
DAMPING = 0.6
DURATION = 600.0          # s, the offline flights of the loss table
MISSION_S = 800.0         # s, the mission flight (both failures)
LEARN_S = 180.0
LEVELS = tuple(round(0.05 * k, 2) for k in range(1, 20))   # 5 % .. 95 %
START_S = 1000.0          # the bag's first stamp, s


def _env() -> dict[str, str]:
    e = dict(os.environ)
    e.setdefault('ROS_DOMAIN_ID', str(40 + os.getpid() % 50))
    e.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    e['PYTHONUNBUFFERED'] = '1'
    return e


def _spawn(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], stdout=open(log, 'w'),
                            stderr=subprocess.STDOUT, env=_env())


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(2)
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()


def _read_outputs(bag: Path, model):
    """Intervals (by stamp) and the last estimate from the recorded bag."""
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    ivs: dict[int, dict] = {}
    estimates, diagnoses = [], []
    with Reader(bag) as reader:
        for c, _, raw in reader.messages():
            if c.topic == '/modelerr/intervals':
                m = deserialize_message(bytes(raw), JointState)
                ivs[stamp_ns(m)] = decode_intervals(m)
            elif c.topic == '/modelerr/estimate':
                estimates.append(decode_estimate(deserialize_message(bytes(raw), String)))
            elif c.topic == '/modelerr/diagnosis':
                diagnoses.append(json.loads(deserialize_message(bytes(raw), String).data))
    stamps = sorted(ivs)
    get = {f: np.array([ivs[s][f] for s in stamps]) for f in ('lower', 'nominal', 'upper',
                                                              'measured')}
    return np.array(stamps), get, estimates, diagnoses


def _detect(est, damaged, healthy_alarm: np.ndarray, onset: float,
            k: int = DEFAULT_K) -> float | None:
    """
    Return the delay of the first new alarm after onset, or None.

    New: one the same flight without damage does not have (``healthy_alarm``: its alarm
    samples; an alarm it also raises is not a detection).
    """
    iv_d = intervals(est, damaged, k=k)
    new = np.flatnonzero(iv_d.alarm & ~healthy_alarm & (iv_d.time >= onset))
    return float(iv_d.time[new[0]] - onset) if new.size else None


@dataclass(frozen=True)
class Setup:
    """What the demo runs: the shipped configs, the nodes' model, the open-loop model."""

    out: Path
    rate: float
    seed: int
    signals: Path
    est_config: Path
    rmi_config: Path
    model: LinearModel         # what the shipped node configs run (the F-16 with its observer)
    open_loop: LinearModel     # the paper's open-loop F-16, for the comparison
    specs: list


def _setup(out: Path, rate: float, seed: int) -> Setup:
    from .nodes.common import load_node_model  # imports rclpy: only when the demo runs

    signals = shipped_config('signals.yaml')
    est_config = shipped_config('estimator.yaml')
    model = load_node_model(load_params_file(est_config)['model_file'])
    return Setup(out, rate, seed, signals, est_config, shipped_config('rmi.yaml'), model,
                 f16.f16_model(), signal_specs(model, load_params_file(signals)))


def _earlier_flights(su: Setup) -> tuple[list[Record], Estimate, Path]:
    """Estimate on five earlier flights with the nodes' model; write it and its samples."""
    print('== 1. earlier flights: joint estimate, leave-one-flight-out margin '
          f'({su.model.name})')
    train = [f16.simulate(duration=500.0, seed=s, model=su.open_loop)[0] for s in range(1, 6)]
    scores = left_out_scores(su.model, train)
    _, per = fold_margins([r.name for r in train], scores)
    # the largest left-out score, and the risk it carries: 1/(n+1), by order statistics
    risk = false_alarm_risk(scores, max_score_risk(len(train)),
                            hours=[r.N * su.model.dt / 3600 for r in train])
    prior = estimate(su.model, train).with_false_alarm(risk)
    est_file = su.out / 'mission_estimate.json'
    prior.save(su.out / 'prior_estimate.json')
    prior.save(est_file)
    save_samples(samples_path(est_file), [(r, None) for r in train], su.model)
    per_text = ', '.join(f'{m:.3g}' for m in per)
    print(f'5 flights x 500 s, margin {risk.margin:.3g} (per flight {per_text}): a new flight '
          f'like these alarms with probability <= {risk.per_record:.2g} (5 flights; '
          f'{records_needed(0.05)} needed for 0.05)')
    return train, prior, est_file


def _mission_bag(su: Setup) -> tuple[Record, Path]:
    """Simulate the damaged mission flight; write it as CSV and as an MCAP bag."""
    print(f'\n== 2. mission flight: seed {su.seed}, {MISSION_S:g} s, elevator effectiveness '
          f'-{100 * LOSS:.0f} % from {ONSET:g} s, then pitch damping M_q x{DAMPING:g} from '
          f'{ONSET2:g} s')
    rec, _ = f16.simulate(duration=MISSION_S, seed=su.seed, model=su.open_loop,
                          damage=[f16.Damage('M_de', 1.0 - LOSS, ONSET),
                                  f16.Damage('M_q', DAMPING, ONSET2)])
    write_record_csv(su.out / 'mission.csv', su.open_loop, rec)
    bag = su.out / 'mission_bag'
    if bag.exists():
        shutil.rmtree(bag)
    n_msgs = write_bag(bag, record_messages(rec, su.specs, int(START_S * 1e9)), storage='mcap')
    print(f'bag {bag}: {n_msgs} messages on {len({s.topic for s in su.specs})} topics')
    return rec, bag


def _run_nodes(su: Setup, bag: Path, est_file: Path, margin: float) -> Path | None:
    """Run both nodes, the recorder and the replay; return the recorded bag (None: failed)."""
    print(f'\n== 3. live nodes (separate processes, use_sim_time, the shipped configs: '
          f'{su.model.name}), replay at {su.rate:g}x with /clock')
    out = su.out
    params = out / 'mission_params.yaml'
    params.write_text(
        'estimator:\n  ros__parameters:\n'
        f'    estimate_file: {est_file}\n    resume: true\n    mode: learn_then_monitor\n'
        f'    learn_duration_s: {LEARN_S}\n    solve_period_s: 1000000.0\n'
        '    use_sim_time: true\n'
        'rmi_monitor:\n  ros__parameters:\n'
        f'    margin: {margin!r}\n    use_sim_time: true\n    rebaseline: auto\n')
    outputs = out / 'mission_outputs'
    if outputs.exists():
        shutil.rmtree(outputs)
    stop_file = out / '.record_stop'
    stop_file.unlink(missing_ok=True)
    est_p = _spawn(['-m', 'modelerr_ros.nodes.estimator', '--ros-args', '--params-file',
                    str(su.signals), '--params-file', str(su.est_config), '--params-file',
                    str(params)], out / 'estimator.log')
    rmi_p = _spawn(['-m', 'modelerr_ros.nodes.rmi_monitor', '--ros-args', '--params-file',
                    str(su.signals), '--params-file', str(su.rmi_config), '--params-file',
                    str(params)], out / 'rmi_monitor.log')
    rec_p = _spawn(['-m', 'modelerr_ros.cli', 'record', str(outputs), '--stop-file',
                    str(stop_file), '--quiet'], out / 'record.log')
    try:
        # the replay waits for the nodes' subscriptions; the recorder says when it has matched
        # the nodes' publishers (intervals are volatile: early ones would be lost)
        deadline = time.monotonic() + 60.0
        log = out / 'record.log'
        while time.monotonic() < deadline and not (
                log.exists() and 'a publisher matched on each' in log.read_text()):
            if rec_p.poll() is not None:
                break
            time.sleep(0.1)
        rp = subprocess.run([sys.executable, '-m', 'modelerr_ros.cli', 'replay', str(bag),
                             '--rate', str(su.rate), '--clock', '--wait', '2'], env=_env(),
                            timeout=MISSION_S / max(su.rate, 0.1) + 120)
        if rp.returncode != 0:
            print('replay failed; see the logs in', out)
            return None
        time.sleep(2.0)
    finally:
        stop_file.write_text('')
        try:
            rec_p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            _stop(rec_p)
        _stop(est_p)
        _stop(rmi_p)
    return outputs


@dataclass(frozen=True)
class Live:
    """What the live RMI node published, by sample time."""

    t: np.ndarray
    iv: dict
    alarm: np.ndarray
    false_alarms: int
    delay: float | None
    estimates: list
    delay2: float | None = None
    first: dict | None = None
    second: dict | None = None


def _live_results(outputs: Path, model: LinearModel) -> Live:
    """
    Return the live alarm, both failures' delays and the RMI node's last diagnosis of each.

    The second failure is found when an alarm rises again after ``ONSET2`` (the first alarm
    cleared when its diagnosis was accepted and the monitor ran on the damaged model).
    """
    stamps, iv, estimates, diagnoses = _read_outputs(outputs, model)
    t = (stamps - int(START_S * 1e9)) * 1e-9
    outside = is_outside(iv['measured'], iv['nominal'], iv['upper'] - iv['nominal'])
    alarm = alarm_rule(outside, DEFAULT_K)
    after = np.flatnonzero(alarm & (t >= ONSET))
    rising = np.flatnonzero(alarm[1:] & ~alarm[:-1]) + 1
    again = rising[t[rising] >= ONSET2]
    for d in diagnoses:     # stamp seconds to the record's
        for key in ('onset_s', 'alarm_s'):
            if d.get(key) is not None:
                d[key] = d[key] - START_S
    first = [d for d in diagnoses if d['onset_s'] < ONSET2]
    second = [d for d in diagnoses if d['onset_s'] >= ONSET2 - 30.0]
    return Live(t, iv, alarm, int(alarm[t < ONSET].sum()),
                float(t[after[0]] - ONSET) if after.size else None, estimates,
                float(t[again[0]] - ONSET2) if again.size else None,
                first[-1] if first else None, second[-1] if second else None)


def _comparison_sets(su: Setup, final: Estimate, train: list[Record], rec: Record,
                     healthy: Record) -> tuple[dict[str, Estimate], dict[str, float]]:
    """
    Return the tolerance sets to compare and each nominal set's widening to no false alarm.

    ``observer``: the live estimator's final estimate (with the earlier flights' margin, which
    the node keeps); ``open_loop``: the open-loop model on the same data offline (the five
    flights and the mission's first ``LEARN_S`` s, as the live estimator learned them), with
    its own leave-one-flight-out margin; nominal +-5 % with each, widened on the healthy flight
    itself to no alarm.
    """
    k = DEFAULT_K
    n = int(round(LEARN_S / su.open_loop.dt))
    learned = make_record(su.open_loop, rec.time[:n], rec.u[:n], rec.y[:n],
                          name=f'mission_first_{LEARN_S:g}s')
    ol_margin, _ = cross_validate(su.open_loop, train)
    ol_est = estimate(su.open_loop, [*train, learned])
    widen = {}
    noms = {}
    for key, m, w in (('observer', su.model, final.window),
                      ('open_loop', su.open_loop, ol_est.window)):
        noms[key] = tolerance_estimate(m, 0.05 * np.abs(m.nominal_values), window=w)
        widen[key] = margin_needed(noms[key], healthy, k)
    sets = {'observer': final, 'observer_margin1': final.with_margin(1.0),
            'observer_nominal_valid': noms['observer'].with_margin(widen['observer']),
            'open_loop': ol_est.with_margin(ol_margin), 'open_loop_margin1': ol_est,
            'open_loop_nominal': noms['open_loop'],
            'open_loop_nominal_valid': noms['open_loop'].with_margin(widen['open_loop'])}
    return sets, widen


def _loss_table(su: Setup, sets: dict[str, Estimate], healthy: Record
                ) -> tuple[list[list[str]], dict[str, float | None], list[dict], dict[str, int]]:
    """Measure every set's detection delay at every loss level (5 % steps), same flight."""
    k = DEFAULT_K
    healthy_alarm = {key: intervals(e, healthy, k=k).alarm for key, e in sets.items()}
    false_h = {key: int(a.sum()) for key, a in healthy_alarm.items()}
    rows = []
    smallest: dict[str, float | None] = dict.fromkeys(sets)
    by_loss = []
    for loss in LEVELS:
        r, _ = f16.simulate(duration=DURATION, seed=su.seed, model=su.open_loop,
                            damage=[f16.Damage('M_de', 1.0 - loss, ONSET)])
        row = [f'{100 * loss:.0f} %']
        delays = {}
        for key, e in sets.items():
            d = _detect(e, r, healthy_alarm[key], ONSET, k)
            delays[key] = d
            row.append('-' if d is None else f'{d:.4g}')
            if d is not None and smallest[key] is None:
                smallest[key] = loss
        rows.append(row)
        by_loss.append({'loss': loss, 'detection_delay_s': delays})
    return rows, smallest, by_loss, false_h


def _named(d: dict | None) -> dict | None:
    """Return what a diagnosis named: its entries and their factors of the healthy value."""
    if d is None:
        return None
    by = {e['name']: e for e in d['entries']}
    return {'onset_s': d['onset_s'], 'isolated': list(d['isolated']),
            'factor': {n: by[n]['value'] / by[n]['healthy'] for n in d['isolated'] if n in by},
            'verdict': d['verdict']}


def _diag_text(d: dict | None) -> str:
    n = _named(d)
    if n is None:
        return 'none published'
    if not n['isolated']:
        return f"nothing isolated: {n['verdict'][:60]}"
    return ', '.join(f'{k} x{v:.2f}' for k, v in n['factor'].items()) + \
        f" (onset {n['onset_s']:.1f} s)"


def _say_failures(live: Live) -> None:
    """Print both failures as the live RMI node found and named them."""
    d1 = 'not detected' if live.delay is None else f'found after {live.delay:.3g} s'
    d2 = 'not detected' if live.delay2 is None else f'found after {live.delay2:.3g} s'
    print(f'first failure (elevator -{100 * LOSS:.0f} % at {ONSET:g} s): {d1}, named '
          f'{_diag_text(live.first)}; accepted, the monitor runs on the damaged model')
    print(f'second failure (pitch damping M_q x{DAMPING:g} at {ONSET2:g} s): {d2}, named '
          f'{_diag_text(live.second)}')


def _ratio(se: float | None, sn: float | None) -> float | None:
    """Smallest loss found with nominal / with the estimate (> 1: the estimate is better)."""
    return sn / se if se and sn else None


def _says(r: float | None, se: float | None) -> str:
    if r is None:
        if se:
            return (f'> {LEVELS[-1] / se:.3g}x (nominal finds no loss up to '
                    f'{100 * LEVELS[-1]:.0f} %)')
        return 'n/a (the estimate finds no loss)'
    if r >= 1:
        return f'{r:.3g}x (the estimate finds losses {r:.3g}x smaller)'
    return f'{r:.3g}x (the estimate needs losses {1 / r:.3g}x larger)'


def _pct(x: float | None) -> str:
    return '-' if x is None else f'{100 * x:.0f} %'


def _print_summary(live: Live, mg: dict, widen: dict, smallest: dict, false_h: dict) -> None:
    """Print the mission summary table."""
    so, son = smallest['observer'], smallest['observer_nominal_valid']
    sl, sln = smallest['open_loop'], smallest['open_loop_nominal_valid']
    print('\n== mission summary')
    print(table(['quantity', 'value'], [
        ['false alarms before the damage (live RMI node)', live.false_alarms],
        [f'detection delay after onset ({100 * LOSS:.0f} % loss, live)',
         'not detected' if live.delay is None else f'{live.delay:.4g} s'],
        ['diagnosis of the first failure (live, accepted: rebaseline auto)',
         _diag_text(live.first)],
        [f'second failure (M_q x{DAMPING:g} at {ONSET2:g} s, on the damaged model): delay',
         'not detected' if live.delay2 is None else f'{live.delay2:.4g} s'],
        ['diagnosis of the second failure (live)', _diag_text(live.second)],
        [f'smallest detectable loss, live estimate x{mg["observer"]:.3g} (deployed)', _pct(so)],
        [f'smallest detectable loss, nominal +-5 % x{widen["observer"]:.3g} (no false alarm)',
         _pct(son)],
        ['reduction of the smallest detectable failure (nominal widened / estimate)',
         _says(_ratio(so, son), so)],
        [f'open loop (offline): smallest detectable loss, estimated x{mg["open_loop"]:.3g}',
         _pct(sl)],
        [f'open loop (offline): smallest detectable loss, nominal +-5 % '
         f'x{widen["open_loop"]:.3g}', _pct(sln)],
        ['open loop: reduction of the smallest detectable failure', _says(_ratio(sl, sln), sl)],
        ['alarm samples on the healthy flight with open-loop nominal +-5 % as is',
         false_h['open_loop_nominal']]]))


def run_mission_demo(out: Path, rate: float = 20.0, seed: int = 301) -> int:
    """Run the mission demo; returns 0 when there was no false alarm before the damage."""
    out.mkdir(parents=True, exist_ok=True)
    su = _setup(out, rate, seed)
    t_all = time.perf_counter()
    train, prior, est_file = _earlier_flights(su)
    rec, bag = _mission_bag(su)
    outputs = _run_nodes(su, bag, est_file, prior.margin)
    if outputs is None:
        return 1
    live = _live_results(outputs, su.model)
    final = live.estimates[-1]
    print(f'recorded {len(live.t)} intervals of {rec.N} samples, {len(live.estimates)} '
          f'estimate(s) (resumed prior, then the one after learning {LEARN_S:g} s)')
    _say_failures(live)

    print('\n== 4. smallest detectable elevator loss (same flight, offline, same rule k=3)')
    healthy, _ = f16.simulate(duration=DURATION, seed=seed, model=su.open_loop)
    sets, widen = _comparison_sets(su, final, train, rec, healthy)
    rows, smallest, by_loss, false_h = _loss_table(su, sets, healthy)
    mg = {key: e.margin for key, e in sets.items()}
    print(table(['loss', f'observer x{mg["observer"]:.3g} (live, deployed)', 'observer x1',
                 f'observer nominal +-5 % x{widen["observer"]:.3g}',
                 f'open loop x{mg["open_loop"]:.3g}', 'open loop x1',
                 'open loop nominal +-5 %', f'open loop nominal +-5 % x{widen["open_loop"]:.3g}'],
                rows))
    print('detection delay (s) of the first alarm after onset that the same flight without '
          "damage does not raise; observer: the live estimator's final estimate; open loop: "
          f'the same five flights and first {LEARN_S:g} s, offline; alarm samples on that '
          'healthy flight: ' + ', '.join(f'{key} {v}' for key, v in false_h.items()))
    print('(nominal +-5 % x...: the smallest widening with no alarm on the healthy flight, '
          'found on that flight itself)')
    so, son = smallest['observer'], smallest['observer_nominal_valid']
    sl, sln = smallest['open_loop'], smallest['open_loop_nominal_valid']
    _plot(out / 'mission_intervals.png', live.t, live.iv, live.alarm, list(su.model.outputs),
          f'Mission, live RMI node: elevator -{100 * LOSS:.0f} % at {ONSET:g} s, M_q '
          f'x{DAMPING:g} at {ONSET2:g} s (learned 0-{LEARN_S:g} s)',
          _diagnosis_notes(live))
    plot_outputs(out / 'mission_intervals_open_loop.png',
                 intervals(sets['open_loop'], rec, k=DEFAULT_K), list(su.open_loop.outputs),
                 f'Mission flight offline, open loop (x{mg["open_loop"]:.3g}), elevator '
                 f'-{100 * LOSS:.0f} % at {ONSET:g} s, M_q x{DAMPING:g} at {ONSET2:g} s',
                 (ONSET - 120.0, MISSION_S), onset=(ONSET, ONSET2))
    summary = {
        'model': su.model.name, 'observer': su.model.observer is not None,
        'false_alarms_before_damage': live.false_alarms, 'onset_s': ONSET, 'loss': LOSS,
        'detection_delay_s': live.delay, 'learn_s': LEARN_S, 'margin': prior.margin,
        'second_onset_s': ONSET2, 'second_damping': DAMPING,
        'second_detection_delay_s': live.delay2,
        'diagnosis_first': _named(live.first), 'diagnosis_second': _named(live.second),
        'rate': rate, 'smallest_detectable_loss_estimated': so,
        'smallest_detectable_loss_nominal_widened': son,
        'reduction_factor': _ratio(so, son), 'intervals_recorded': int(len(live.t)),
        'samples': rec.N, 'seconds': time.perf_counter() - t_all,
        'healthy_alarm_samples': false_h, 'detection_by_loss': by_loss,
        'nominal_widening_for_no_false_alarm': widen['observer'],
        'smallest_detectable': smallest, 'margins': mg,
        'open_loop_margin': mg['open_loop'], 'open_loop_nominal_widening': widen['open_loop'],
        'open_loop_reduction_factor': _ratio(sl, sln),
    }
    (out / 'mission_summary.json').write_text(json.dumps(summary, indent=1))
    _print_summary(live, mg, widen, smallest, false_h)
    print(f'figures: {out / "mission_intervals.png"} (live), '
          f'{out / "mission_intervals_open_loop.png"} (open loop, offline); '
          f'recorded outputs: {outputs}; {summary["seconds"]:.0f} s in all')
    return 0 if live.false_alarms == 0 else 1


def _diagnosis_notes(live: Live) -> list[tuple[float, str]]:
    """Return each failure's diagnosis as the node published it, placed at its alarm."""
    notes = []
    for d, onset, delay in ((live.first, ONSET, live.delay), (live.second, ONSET2, live.delay2)):
        if d is not None:
            at = onset + (delay or 0.0)
            notes.append((at, f'alarm {at:.1f} s\ndiagnosis: {_diag_text(d)}'))
    return notes


def _plot(path: Path, t: np.ndarray, iv: dict, alarm: np.ndarray, names: list[str],
          title: str, notes: Sequence[tuple[float, str]] = ()) -> None:
    """Draw the live RMI node's recorded intervals, every output, with its alarms."""
    y = iv['measured']
    data = Intervals(time=t, y=y, nominal=iv['nominal'], lower=iv['lower'], upper=iv['upper'],
                     outside=is_outside(y, iv['nominal'], iv['upper'] - iv['nominal']),
                     alarm=alarm)
    plot_outputs(path, data, names, title, (ONSET - 120.0, MISSION_S), onset=(ONSET, ONSET2),
                 notes=notes)
