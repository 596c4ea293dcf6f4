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
   (several flights and a calibrated margin); its samples file lets the estimator keep their
   rows.
2. The mission flight is a bag (MCAP) with a loss of elevator effectiveness mid-flight.
3. The estimator (``learn_then_monitor``: learns the first minutes, then freezes) and the RMI
   node run as separate processes with simulated time; ``modelerr replay --clock`` plays the
   bag faster than real time; ``modelerr record`` records what the nodes publish.
4. From the recorded bag: false alarms before the damage, detection delay; offline, with the
   same final estimate: the smallest detectable loss against nominal +-5 % tolerances.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import time

from msg_adapters.encode import decode_estimate, decode_intervals
from msg_adapters.fields import stamp_ns
import numpy as np

from .bag import write_bag
from .core.records import write_record_csv
from .core.rmi import alarm_rule, DEFAULT_K, Intervals, intervals, is_outside
from .core.solver import estimate, tolerance_estimate
from .core.stream import samples_path, save_samples
from .core.validate import cross_validate, margin_needed
from .demo import plot_outputs
from .examples import f16
from .player import record_messages
from .report import table
from .signals import load_params_file, shipped_config, signal_specs

ONSET = 400.0
LOSS = 0.4
DURATION = 600.0
LEARN_S = 180.0
LEVELS = tuple(round(0.05 * k, 2) for k in range(1, 20))   # 5 % .. 95 %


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
    estimates = []
    with Reader(bag) as reader:
        for c, _, raw in reader.messages():
            if c.topic == '/modelerr/intervals':
                m = deserialize_message(bytes(raw), JointState)
                ivs[stamp_ns(m)] = decode_intervals(m)
            elif c.topic == '/modelerr/estimate':
                estimates.append(decode_estimate(deserialize_message(bytes(raw), String)))
    stamps = sorted(ivs)
    get = {f: np.array([ivs[s][f] for s in stamps]) for f in ('lower', 'nominal', 'upper',
                                                              'measured')}
    return np.array(stamps), get, estimates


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


def run_mission_demo(out: Path, rate: float = 20.0, seed: int = 301) -> int:
    """Run the mission demo; returns 0 when there was no false alarm before the damage."""
    out.mkdir(parents=True, exist_ok=True)
    model = f16.f16_model()
    signals = shipped_config('signals.yaml')
    config = shipped_config('estimator.yaml')
    rmi_config = shipped_config('rmi.yaml')
    specs = signal_specs(model, load_params_file(signals))
    t_all = time.perf_counter()

    print('== 1. earlier flights: joint estimate, leave-one-flight-out margin')
    train = [f16.simulate(duration=500.0, seed=s, model=model)[0] for s in range(1, 6)]
    margin, per = cross_validate(model, train)
    prior = estimate(model, train).with_margin(margin)
    est_file = out / 'mission_estimate.json'
    prior.save(out / 'prior_estimate.json')
    prior.save(est_file)
    save_samples(samples_path(est_file), [(r, None) for r in train], model)
    per_text = ', '.join(f'{m:.3g}' for m in per)
    print(f'5 flights x 500 s, margin {margin:.3g} (per flight {per_text})')

    print(f'\n== 2. mission flight: seed {seed}, {DURATION:g} s, elevator effectiveness '
          f'-{100 * LOSS:.0f} % from {ONSET:g} s')
    damage = [f16.Damage('M_de', 1.0 - LOSS, ONSET)]
    rec, _ = f16.simulate(duration=DURATION, seed=seed, model=model, damage=damage)
    write_record_csv(out / 'mission.csv', model, rec)
    bag = out / 'mission_bag'
    if bag.exists():
        shutil.rmtree(bag)
    start_s = 1000.0
    n_msgs = write_bag(bag, record_messages(rec, specs, int(start_s * 1e9)), storage='mcap')
    print(f'bag {bag}: {n_msgs} messages on {len({s.topic for s in specs})} topics')

    print(f'\n== 3. live nodes (separate processes, use_sim_time), replay at {rate:g}x with '
          '/clock')
    params = out / 'mission_params.yaml'
    params.write_text(
        'estimator:\n  ros__parameters:\n'
        f'    estimate_file: {est_file}\n    resume: true\n    mode: learn_then_monitor\n'
        f'    learn_duration_s: {LEARN_S}\n    solve_period_s: 1000000.0\n'
        '    use_sim_time: true\n'
        'rmi_monitor:\n  ros__parameters:\n'
        f'    margin: {margin!r}\n    use_sim_time: true\n')
    outputs = out / 'mission_outputs'
    if outputs.exists():
        shutil.rmtree(outputs)
    stop_file = out / '.record_stop'
    stop_file.unlink(missing_ok=True)
    est_p = _spawn(['-m', 'modelerr_ros.nodes.estimator', '--ros-args', '--params-file',
                    str(signals), '--params-file', str(config), '--params-file', str(params)],
                   out / 'estimator.log')
    rmi_p = _spawn(['-m', 'modelerr_ros.nodes.rmi_monitor', '--ros-args', '--params-file',
                    str(signals), '--params-file', str(rmi_config), '--params-file',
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
                             '--rate', str(rate), '--clock', '--wait', '2'], env=_env(),
                            timeout=DURATION / max(rate, 0.1) + 120)
        if rp.returncode != 0:
            print('replay failed; see the logs in', out)
            return 1
        time.sleep(2.0)
    finally:
        stop_file.write_text('')
        try:
            rec_p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            _stop(rec_p)
        _stop(est_p)
        _stop(rmi_p)
    stamps, iv, estimates = _read_outputs(outputs, model)
    t = (stamps - int(start_s * 1e9)) * 1e-9
    k = DEFAULT_K
    outside = is_outside(iv['measured'], iv['nominal'], iv['upper'] - iv['nominal'])
    alarm = alarm_rule(outside, k)
    false_alarms = int(alarm[t < ONSET].sum())
    after = np.flatnonzero(alarm & (t >= ONSET))
    delay = float(t[after[0]] - ONSET) if after.size else None
    final = estimates[-1]
    print(f'recorded {len(stamps)} intervals of {rec.N} samples, {len(estimates)} estimate(s) '
          f'(resumed prior, then the one after learning {LEARN_S:g} s)')

    print('\n== 4. smallest detectable elevator loss (same flight, offline, same rule k=3)')
    final_m = final.with_margin(margin)
    nominal = tolerance_estimate(model, 0.05 * np.abs(model.nominal_values),
                                 window=final.window)

    healthy, _ = f16.simulate(duration=DURATION, seed=seed, model=model)
    nominal_f = margin_needed(nominal, healthy, k)
    # the same flights with the one-step predictor (offline): the five earlier flights, their
    # leave-one-flight-out margin; nominal +-5 % with the predictor widened like the above
    obs_model = f16.f16_observer_model()
    obs_margin, _ = cross_validate(obs_model, train)
    obs_est = estimate(obs_model, train).with_margin(obs_margin)
    obs_nom = tolerance_estimate(obs_model, 0.05 * np.abs(obs_model.nominal_values),
                                 window=obs_est.window)
    obs_f = margin_needed(obs_nom, healthy, k)
    sets = {'estimated': final_m, 'estimated_margin1': final,
            'nominal': nominal, 'nominal_valid': nominal.with_margin(nominal_f),
            'observer': obs_est, 'observer_nominal_valid': obs_nom.with_margin(obs_f)}
    healthy_alarm = {key: intervals(e, healthy, k=k).alarm for key, e in sets.items()}
    false_h = {key: int(a.sum()) for key, a in healthy_alarm.items()}
    rows = []
    smallest: dict[str, float | None] = dict.fromkeys(sets)
    by_loss = []
    for loss in LEVELS:
        r, _ = f16.simulate(duration=DURATION, seed=seed, model=model,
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
    print(table(['loss', f'estimated x{margin:.3g} (deployed)', 'estimated x1',
                 'nominal +-5 %', f'nominal +-5 % x{nominal_f:.3g}',
                 f'observer, estimated x{obs_margin:.3g}',
                 f'observer, nominal +-5 % x{obs_f:.3g}'], rows))
    print('detection delay (s) of the first alarm after onset that the same flight without '
          'damage does not raise; alarm samples on that healthy flight: '
          + ', '.join(f'{key} {v}' for key, v in false_h.items()))
    print(f'(x{nominal_f:.3g} is the smallest widening of the nominal +-5 % tolerances with no '
          'alarm on the healthy flight, found on that flight itself)')

    def ratio(se: float | None, sn: float | None) -> float | None:
        """Smallest loss found with nominal / with the estimate (> 1: the estimate is better)."""
        return sn / se if se and sn else None

    def says(r: float | None, se: float | None) -> str:
        if r is None:
            if se:
                return (f'> {LEVELS[-1] / se:.3g}x (nominal finds no loss up to '
                        f'{100 * LEVELS[-1]:.0f} %)')
            return 'n/a (the estimate finds no loss)'
        if r >= 1:
            return f'{r:.3g}x (the estimate finds losses {r:.3g}x smaller)'
        return f'{r:.3g}x (the estimate needs losses {1 / r:.3g}x larger)'
    se, sn = smallest['estimated'], smallest['nominal_valid']
    factor = ratio(se, sn)
    so, son = smallest['observer'], smallest['observer_nominal_valid']
    _plot(out / 'mission_intervals.png', t, iv, alarm, list(model.outputs))
    plot_outputs(out / 'mission_intervals_observer.png', intervals(obs_est, rec, k=k),
                 list(model.outputs),
                 f'Mission flight offline with the observer (x{obs_margin:.3g}), elevator '
                 f'-{100 * LOSS:.0f} % at {ONSET:g} s', (ONSET - 120.0, DURATION), onset=ONSET)
    summary = {
        'false_alarms_before_damage': false_alarms, 'onset_s': ONSET, 'loss': LOSS,
        'detection_delay_s': delay, 'learn_s': LEARN_S, 'margin': margin, 'rate': rate,
        'smallest_detectable_loss_estimated': se,
        'smallest_detectable_loss_nominal_widened': sn,
        'reduction_factor': factor, 'intervals_recorded': int(len(stamps)),
        'samples': rec.N, 'seconds': time.perf_counter() - t_all,
        'healthy_alarm_samples': false_h, 'detection_by_loss': by_loss,
        'nominal_widening_for_no_false_alarm': nominal_f,
        'smallest_detectable': smallest,
        'observer_margin': obs_margin, 'observer_nominal_widening': obs_f,
        'observer_reduction_factor': ratio(so, son),
    }
    (out / 'mission_summary.json').write_text(json.dumps(summary, indent=1))
    print('\n== mission summary')
    print(table(['quantity', 'value'], [
        ['false alarms before the damage', false_alarms],
        [f'detection delay after onset ({100 * LOSS:.0f} % loss)',
         'not detected' if delay is None else f'{delay:.4g} s'],
        ['smallest detectable loss, estimated tolerances (deployed)', '-' if se is None
         else f'{100 * se:.0f} %'],
        [f'smallest detectable loss, nominal +-5 % x{nominal_f:.3g} (no false alarm)',
         '-' if sn is None else f'{100 * sn:.0f} %'],
        ['reduction of the smallest detectable failure (nominal widened / estimate)',
         says(factor, se)],
        ['observer (offline): smallest detectable loss, estimated tolerances',
         '-' if so is None else f'{100 * so:.0f} %'],
        [f'observer (offline): smallest detectable loss, nominal +-5 % x{obs_f:.3g}',
         '-' if son is None else f'{100 * son:.0f} %'],
        ['observer: reduction of the smallest detectable failure', says(ratio(so, son), so)],
        ['alarm samples on the healthy flight with nominal +-5 % as is', false_h['nominal']]]))
    print(f'figures: {out / "mission_intervals.png"}, {out / "mission_intervals_observer.png"}; '
          f'recorded outputs: {outputs}; '
          f'{summary["seconds"]:.0f} s in all')
    return 0 if false_alarms == 0 else 1


def _plot(path: Path, t: np.ndarray, iv: dict, alarm: np.ndarray, names: list[str]) -> None:
    """Draw the live RMI node's recorded intervals, every output, with its alarms."""
    y = iv['measured']
    data = Intervals(time=t, y=y, nominal=iv['nominal'], lower=iv['lower'], upper=iv['upper'],
                     outside=is_outside(y, iv['nominal'], iv['upper'] - iv['nominal']),
                     alarm=alarm)
    plot_outputs(path, data, names, f'Mission: live RMI node, elevator -{100 * LOSS:.0f} % at '
                 f'{ONSET:g} s (learned 0-{LEARN_S:g} s)', (ONSET - 120.0, DURATION),
                 onset=ONSET)
