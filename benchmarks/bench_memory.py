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
Memory a sample costs in the nodes over a long mission, in-process (no DDS), with tracemalloc.

Each node's core objects are fed an F-16 flight (shipped configuration: the observer model,
config/signals.yaml) message by message, as the subscription callback does (message adapters,
grid sampler), then:

* **estimator**: the streaming estimator takes every sample; it solves every 120 s of data
  (the default ``solve_period_s``) as the node's worker does;
* **rmi**: the interval monitor steps every sample and the node keeps the current record for
  re-runs: in the record history arrays (:class:`modelerr_ros.core.rmi.SampleHistory`, what the
  node keeps now) and, as the baseline measured in the same run, in three lists of each
  sample's own arrays (what the node kept before).

Reported at each mark: the bytes tracemalloc traces above the first mark, per sample fed since,
and the process's resident memory (after a garbage collection and glibc's ``malloc_trim``).
The last column extrapolates the traced growth to 100 h at 10 Hz (3.6 million samples); the RMI
node keeps at most ``history_max_samples`` (200,000 by default) of a record, so its figure is
capped there.

Each node's core runs in a process of its own (its own resident memory).

Usage: python benchmarks/bench_memory.py [--hours 2] [--quick]
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import os
from pathlib import Path
import platform
import subprocess
import sys
import time
import tracemalloc

import numpy as np

REPO = Path(__file__).resolve().parents[1]
MISSION = 100 * 3600 * 10      # samples of 100 h at 10 Hz
HISTORY_MAX = 200_000          # the RMI node's history_max_samples default


def rss_mb() -> float:
    gc.collect()
    try:
        ctypes.CDLL('libc.so.6').malloc_trim(0)
    except (OSError, AttributeError):
        pass
    with open('/proc/self/statm') as fh:
        return int(fh.read().split()[1]) * os.sysconf('SC_PAGE_SIZE') / 2**20


def flight(hours: float):
    from modelerr_ros.examples.f16 import f16_model, simulate
    from modelerr_ros.nodes.common import load_node_model
    from modelerr_ros.player import record_messages
    from modelerr_ros.signals import load_params_file, sampler_settings, signal_specs

    model = load_node_model('package://modelerr_ros/config/f16_observer.yaml')
    params = load_params_file(REPO / 'config' / 'signals.yaml')
    specs = signal_specs(model, params)
    rec, _ = simulate(duration=hours * 3600.0, seed=11, model=f16_model())
    return model, specs, sampler_settings(model, params), rec, record_messages


class ListHistory:
    """The RMI node's record before: three lists, one entry per sample (the baseline)."""

    def __init__(self) -> None:
        self.t: list[int] = []
        self.u: list[np.ndarray] = []
        self.y: list[np.ndarray] = []

    def append(self, stamp: int, u: np.ndarray, y: np.ndarray) -> None:
        self.t.append(stamp)
        self.u.append(u)
        self.y.append(y)


def run(kind: str, hours: float, marks: list[float]) -> list[tuple]:
    """Feed ``hours`` of flight to one node's core; return (hours, samples, B/sample, RSS)."""
    from modelerr_ros.core.rmi import IntervalMonitor, SampleHistory
    from modelerr_ros.core.solver import estimate
    from modelerr_ros.core.stream import StreamingEstimator
    from modelerr_ros.examples.f16 import f16_model, simulate
    from modelerr_ros.ingest import TopicRouter

    model, specs, settings, rec, record_messages = flight(hours)
    router = TopicRouter(model, specs, settings)
    solve_every = int(round(120.0 / model.dt))
    if kind == 'estimator':
        core = StreamingEstimator(model)
        fed = [0]

        def step(s) -> None:
            core.ingest(s.time, s.u, s.y)
            fed[0] += 1
            if fed[0] % solve_every == 0:
                core.estimate(core.snapshot())
    else:
        calib, _ = simulate(duration=600.0, seed=12, model=f16_model())
        mon = IntervalMonitor(estimate(model, [calib]), 3)
        history = SampleHistory(model.r, model.m) if kind == 'rmi' else ListHistory()

        def step(s) -> None:
            if len(history.t) < HISTORY_MAX:
                history.append(s.stamp_ns, s.u, s.y)
            mon.step(s.u, s.y)
    targets = [int(h * 3600.0 / model.dt) for h in marks]
    rows = []
    tracemalloc.start()
    base = None
    for _, topic, msg in record_messages(rec, specs, int(1000e9)):
        for s in router.feed(topic, msg):
            step(s)
        n = router.sampler.produced
        if targets and n >= targets[0]:
            targets.pop(0)
            gc.collect()
            traced = tracemalloc.get_traced_memory()[0]
            if base is None:
                base = (n, traced)
            per = (traced - base[1]) / (n - base[0]) if n > base[0] else float('nan')
            rows.append((n * model.dt / 3600.0, n, per, rss_mb()))
    tracemalloc.stop()
    return rows


KINDS = (('estimator', 'estimator'), ('rmi', 'rmi (record arrays)'),
         ('rmi_lists', 'rmi before (lists, baseline)'))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--hours', type=float, default=2.0, help='flight hours fed (default 2)')
    ap.add_argument('--quick', action='store_true', help='0.5 h')
    ap.add_argument('--kind', choices=[k for k, _ in KINDS], help=argparse.SUPPRESS)
    args = ap.parse_args()
    hours = 0.5 if args.quick else args.hours
    marks = [hours * f for f in (0.1, 0.25, 0.5, 0.75, 1.0)]
    if args.kind:    # one node's core in this process (its own resident memory)
        for h, n, per, rss in run(args.kind, hours, marks):
            print(f'{h} {n} {per} {rss}', flush=True)
        return 0
    print(f'# {time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}, {platform.node()}, '
          f'{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, python '
          f'{platform.python_version()}, numpy {np.__version__}')
    print('| node | hours | samples | traced B/sample | RSS MB | RSS growth B/sample | '
          '100 h at 10 Hz (traced) |')
    print('| --- | --- | --- | --- | --- | --- | --- |')
    for kind, label in KINDS:
        out = subprocess.run([sys.executable, __file__, '--kind', kind, '--hours', str(hours)],
                             capture_output=True, text=True, check=True).stdout.split('\n')
        first = None
        for line in filter(None, out):
            h, n, per, rss = (float(v) for v in line.split())
            first = first or (n, rss)
            grow = (rss - first[1]) * 2**20 / (n - first[0]) if n > first[0] else float('nan')
            held = MISSION if kind == 'estimator' else min(MISSION, HISTORY_MAX)
            dash = per != per
            print(f'| {label} | {h:.3g} | {int(n):,} | {"-" if dash else f"{per:.0f}"} | '
                  f'{rss:.1f} | {"-" if grow != grow else f"{grow:.0f}"} | '
                  f'{"-" if dash else f"{per * held / 2**20:.0f} MB"} |', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
