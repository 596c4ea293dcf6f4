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
Benchmark of the nodes over DDS: lossless ingest rate with re-solves running, RMI latency.

1. Estimator throughput. The estimator runs as its own process; this process publishes F-16
   samples (one JointState input, three stamped outputs: four messages per sample) at a fixed
   rate for a few seconds, then reads /diagnostics: lossless means every sample was ingested
   and nothing was rejected. Baseline: the same node with no solve running. Loaded: the node
   resumed from a large saved set (so each solve takes about a second) and re-solving every
   0.2 s, so a solve is running nearly all the time.
2. RMI latency. The RMI node runs with an estimate file; this process publishes samples and
   takes the time from publishing a sample's last message to receiving its interval (two DDS
   hops, so an upper bound on the node's own arrival-to-publish time), p50 / p99, at several
   rates; open loop (config/f16_longitudinal.yaml) and with the one-step predictor
   (config/f16_observer.yaml).

3. Long mission (``--long-hours H``). The estimator's memory and solve time against the hours
   of samples it holds. In-process (10 h through DDS would take hours here): a worker process
   makes an estimator node with the shipped configuration and feeds its subscription callback
   (``on_message``: adapters, grid sampler, ingest) the messages of an H-hour F-16 flight,
   then at each mark solves as the node's worker does (the solve, the samples file append, the
   estimate file) 120 s of data after a solve, as the default ``solve_period_s`` gives.
   Reported: resident memory (after a garbage collection) and its growth per sample, the
   sample arrays' bytes per sample, the solve time, the bytes appended to the samples file.
   Baselines in the same run: the batch estimate (:func:`modelerr_ros.core.solver.estimate`)
   on the same samples, and the bytes per sample of the layout the node held before (the
   samples plus their nominal response and sensitivities, measured on the same samples).
   Plus a real-DDS row (``--dds-hours``): the node resumes from a long samples file and takes
   a further stretch of flight over DDS while it re-solves every second; its own RSS (from
   /proc) before and after, its last solve time, lossless or not.

Usage: python benchmarks/bench_nodes.py [--quick] [--rmi-only | --ingest-only | --long-only]
       [--long-hours 10] [--dds-hours 5]
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'
DOMAIN = 90 + os.getpid() % 10
OPEN_LOOP = 'package://modelerr_ros/config/f16_longitudinal.yaml'


def env() -> dict[str, str]:
    e = dict(os.environ)
    e.update(ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
             PYTHONUNBUFFERED='1')
    return e


def start(module: str, params: list[Path], overrides: dict[str, str], log: Path):
    args = [sys.executable, '-m', f'modelerr_ros.nodes.{module}', '--ros-args']
    for p in params:
        args += ['--params-file', str(p)]
    for k, v in overrides.items():
        args += ['-p', f'{k}:={v}']
    return subprocess.Popen(args, stdout=open(log, 'w'), stderr=subprocess.STDOUT, env=env())


def stop(p) -> None:
    p.send_signal(2)
    try:
        p.wait(timeout=15)
    except subprocess.TimeoutExpired:
        p.kill()


class Bench:
    """Publisher + listener node in this process."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from modelerr_ros.core.records import Record
        from modelerr_ros.examples.f16 import f16_model, simulate
        from modelerr_ros.nodes.common import stream_qos
        from modelerr_ros.signals import load_params_file, signal_specs
        from msg_adapters.fields import import_type

        rclpy.init(domain_id=DOMAIN)
        self.rclpy = rclpy
        self.node = rclpy.create_node('bench')
        self.model = f16_model()
        self.specs = signal_specs(self.model, load_params_file(CONFIG / 'signals.yaml'))
        rec, _ = simulate(duration=1500.0, seed=5, model=self.model)
        self.rec = rec
        qos = QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE)
        self.pubs = {}
        for s in self.specs:
            self.pubs.setdefault(s.topic, self.node.create_publisher(
                import_type(s.type), s.topic, qos))
        self.status: dict[str, dict[str, str]] = {}
        self.iv_times: dict[int, float] = {}
        self.lock = threading.Lock()
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._diag,
                                      stream_qos(100))
        self.node.create_subscription(JointState, 'modelerr/intervals', self._iv,
                                      stream_qos(20000))
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.record_cls = Record
        self.stamp0 = 10_000 * 10**9

    def _spin(self) -> None:
        while self.rclpy.ok() and not self._stop:
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001
                break

    def _diag(self, msg) -> None:
        for st in msg.status:
            with self.lock:
                self.status[st.name.split(':')[0]] = {kv.key: kv.value for kv in st.values}

    def _iv(self, msg) -> None:
        t = time.perf_counter()
        ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        with self.lock:
            self.iv_times[ns] = t

    def wait_subscribers(self, n: int, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() >= n for p in self.pubs.values()):
                time.sleep(0.5)
                return
            time.sleep(0.05)
        raise RuntimeError('node did not subscribe')

    def get(self, node: str, key: str, default: int = -1) -> int:
        with self.lock:
            v = self.status.get(node, {}).get(key)
        return default if v is None else int(v == 'True') if v in ('True', 'False') else int(v)

    def publish(self, first: int, count: int, rate: float) -> dict[int, float]:
        """Publish samples first .. first+count-1 at ``rate``/s; return stamp -> send time."""
        from modelerr_ros.player import record_messages

        rec = self.rec
        sl = slice(first, first + count)
        part = self.record_cls(time=rec.time[sl], u=rec.u[sl], y=rec.y[sl])
        start_ns = self.stamp0 + int(round(rec.time[first] * 1e9))
        msgs = list(record_messages(part, self.specs, start_ns))
        per = len(self.pubs)
        sent: dict[int, float] = {}
        t0 = time.perf_counter()
        for i in range(0, len(msgs), per):
            delay = t0 + (i // per) / rate - time.perf_counter()
            if delay > 0:
                time.sleep(delay)       # sleep, not spin: the listener thread needs the GIL
            for stamp, topic, msg in msgs[i:i + per]:
                self.pubs[topic].publish(msg)
            sent[msgs[i][0]] = time.perf_counter()
        return sent

    def close(self) -> None:
        self._stop = True
        self.thread.join(timeout=5)
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def throughput(bench: Bench, rates: list[float], seconds: float, loaded: bool, tmp: Path,
               big_records: int) -> list[tuple]:
    from modelerr_ros.core.stream import samples_path, save_samples
    from modelerr_ros.core.solver import estimate

    # the node's default queue depth (1000 messages per topic): what a user gets
    # open loop (the shipped config runs the observer model, whose estimates bench.model's
    # are not)
    over = {'diagnostics_period_s': '0.2', 'pause_on_alarm': 'false', 'model_file': OPEN_LOOP}
    if loaded:
        est_file = tmp / 'big.json'
        rec = bench.rec
        part = replace(rec, time=rec.time[:2501], u=rec.u[:2501], y=rec.y[:2501])
        estimate(bench.model, [part]).save(est_file)
        save_samples(samples_path(est_file), [(replace(part, name=f'r{k}'), None)
                                              for k in range(big_records)], bench.model)
        over.update(resume='true', estimate_file=str(est_file), solve_period_s='0.2')
    else:
        over.update(solve_period_s='100000.0')
    proc = start('estimator', [CONFIG / 'signals.yaml', CONFIG / 'estimator.yaml'], over,
                 tmp / f'estimator_{"loaded" if loaded else "base"}.log')
    rows = []
    try:
        bench.wait_subscribers(1)
        deadline = time.monotonic() + 120
        while bench.get('estimator', 'samples_ingested') < 0 and time.monotonic() < deadline:
            time.sleep(0.1)
        base0 = bench.get('estimator', 'samples_ingested')
        for rate in rates:
            count = min(int(rate * seconds), bench.rec.N)
            # every block is the flight from its start (trim), as a new record after a gap
            bench.stamp0 += 10**13
            first = 0
            before = bench.get('estimator', 'samples_ingested')
            solves0 = bench.get('estimator', 'solves')
            t0 = time.perf_counter()
            bench.publish(first, count, rate)
            achieved = count / (time.perf_counter() - t0)
            # wait for the node to drain its queue
            deadline = time.monotonic() + 30
            last, stable = -1, 0
            while time.monotonic() < deadline:
                time.sleep(0.3)
                now = bench.get('estimator', 'samples_ingested')
                stable = stable + 1 if now == last else 0
                last = now
                if now - before >= count or stable >= 5:
                    break
            got = bench.get('estimator', 'samples_ingested') - before
            solves = bench.get('estimator', 'solves') - solves0
            rejected = sum(bench.get('estimator', f'rejected_{r}', 0)
                           for r in ('late', 'out_of_order', 'duplicate'))
            failed = bench.status.get('estimator', {}).get('last_error', '')
            lossless = got == count and rejected == 0
            rows.append(('re-solving' if loaded else 'baseline (no solve)', rate, 4 * rate,
                         achieved, count, got, solves, 'yes' if lossless else 'NO'))
            if failed:
                print(f'solve error: {failed}')
            if not lossless:
                break
        _ = base0
    finally:
        stop(proc)
    return rows


def latency(bench: Bench, rates: list[float], count: int, tmp: Path,
            observer: bool = False) -> list[tuple]:
    """
    Measure the RMI latency.

    With ``observer`` the node runs config/f16_observer.yaml (the one-step predictor) with an
    estimate made from it.
    """
    from modelerr_ros.core.solver import estimate
    from modelerr_ros.examples.f16 import f16_observer_model

    rec = bench.rec
    part = replace(rec, time=rec.time[:2501], u=rec.u[:2501], y=rec.y[:2501])
    tag = 'observer' if observer else 'open_loop'
    est_file = tmp / f'rmi_{tag}.json'
    model = f16_observer_model() if observer else bench.model
    estimate(model, [part]).save(est_file)
    over = {'estimate_file': str(est_file), 'follow_topic': 'false', 'qos_depth': '20000'}
    over['model_file'] = str(CONFIG / 'f16_observer.yaml') if observer else OPEN_LOOP
    proc = start('rmi_monitor', [CONFIG / 'signals.yaml', CONFIG / 'rmi.yaml'], over,
                 tmp / f'rmi_{tag}.log')
    rows = []
    try:
        bench.wait_subscribers(1)
        first = 0
        for rate in rates:
            bench.stamp0 += 10**13
            first = 0
            with bench.lock:
                bench.iv_times.clear()
            sent = bench.publish(first, min(count, int(rate * 20)), rate)
            time.sleep(1.0)
            with bench.lock:
                got = dict(bench.iv_times)
            lat = np.array([got[s] - t for s, t in sent.items() if s in got]) * 1e3
            rows.append((tag, rate, len(sent), lat.size, float(np.percentile(lat, 50)),
                         float(np.percentile(lat, 99)), float(lat.max())))
    finally:
        stop(proc)
    return rows


def rss_kb(pid: int | str = 'self') -> int:
    """Return the resident memory of a process in kB (VmRSS)."""
    with open(f'/proc/{pid}/status') as fh:
        for line in fh:
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    return -1


def flight(hours: float):
    """Return the F-16 flight of ``hours`` (simulated once, cached in the temporary folder)."""
    from modelerr_ros.core.records import Record
    from modelerr_ros.examples.f16 import f16_model, simulate

    cache = Path(tempfile.gettempdir()) / f'bench_nodes_flight_{hours:g}h.npz'
    if cache.exists():
        z = np.load(cache)
        return Record(z['t'], z['u'], z['y'], 'long')
    rec, _ = simulate(duration=hours * 3600.0, seed=5, model=f16_model())
    np.savez(cache, t=rec.time, u=rec.u, y=rec.y)
    return rec


def long_worker(hours: float, tmp: str) -> None:
    """In a process of its own: feed an estimator node in-process, print one JSON per mark."""
    import gc
    import json

    import rclpy

    from modelerr_ros.core.sensitivity import sensitivities
    from modelerr_ros.core.solver import estimate
    from modelerr_ros.nodes.estimator import EstimatorNode, learned_in
    from modelerr_ros.player import record_messages
    from modelerr_ros.signals import load_params_file, signal_specs

    rec = flight(hours)
    est_file = Path(tmp) / 'long.json'
    args = ['--ros-args', '--params-file', str(CONFIG / 'signals.yaml'), '--params-file',
            str(CONFIG / 'estimator.yaml'), '-p', f'estimate_file:={est_file}', '-p',
            'pause_on_alarm:=false', '-p', 'solve_period_s:=1e8', '-p',
            'diagnostics_period_s:=3600.0']
    ctx = rclpy.Context()
    rclpy.init(args=args, context=ctx, domain_id=DOMAIN + 20)
    node = EstimatorNode(context=ctx)
    specs = signal_specs(node.model, load_params_file(CONFIG / 'signals.yaml'))
    per_h = int(round(3600.0 / node.model.dt))
    marks = [h for h in (0.5, 1, 2, 3, 5, 7.5, 10, 15, 20) if h <= hours]
    period = int(round(120.0 / node.model.dt))
    stamp0 = 10_000 * 10**9
    fed = 0
    gc.collect()
    rss0 = rss_kb()

    def feed(upto: int) -> None:
        nonlocal fed
        while fed < upto:
            hi = min(upto, fed + 20_000)
            part = replace(rec, time=rec.time[fed:hi], u=rec.u[fed:hi], y=rec.y[fed:hi])
            for _, topic, msg in record_messages(part, specs,
                                                 stamp0 + int(round(rec.time[fed] * 1e9))):
                node.on_message(topic, msg)
            fed = hi

    def solve() -> tuple[float, float]:
        snap = node.core.snapshot()
        c0 = time.thread_time()
        node._solve(snap, learned_in(snap), node._generation, False)
        return float(node.last_solve['seconds']), time.thread_time() - c0

    try:
        import ctypes
        trim = ctypes.CDLL('libc.so.6').malloc_trim
    except (OSError, AttributeError):   # not glibc
        def trim(_pad: int) -> int:
            return 0

    log = node.samples_log
    first = None
    for h in marks:
        n = int(h * per_h)
        feed(n - period)
        solve()                       # the solve 120 s of data before the mark
        size0 = log.path.stat().st_size
        feed(n)
        t, cpu = solve()
        appended = log.path.stat().st_size - size0
        gc.collect()
        trim(0)          # freed heap back to the system, so RSS is what is held
        rss = rss_kb()
        samples = node.core.samples
        if first is None:
            first = (samples, rss)
        snap = node.core.snapshot()
        t0, c0 = time.perf_counter(), time.thread_time()
        batch = estimate(node.model, [s.record for s in snap])
        t_batch, cpu_batch = time.perf_counter() - t0, time.thread_time() - c0
        W = node.model.weights
        diff = float(np.max(np.abs((node.latest.tolerances - batch.tolerances) * W))
                     / np.max(np.abs(batch.tolerances * W)))
        u = snap[0].record.u[:20000]
        sens = sensitivities(node.model, u)
        old = (sum(a.nbytes for a in (sens.x, sens.yn, sens.S, np.abs(sens.S)))
               / u.shape[0] + 8 * (1 + node.model.r + node.model.m))
        del sens, batch, snap
        gc.collect()
        print(json.dumps({'hours': h, 'samples': samples, 'rss_mb': rss / 1024,
                          'growth_b': (1024 * (rss - first[1]) / (samples - first[0])
                                       if samples > first[0] else None),
                          'arrays_b': node.core.nbytes / samples, 'old_b': old,
                          'solve_s': t, 'solve_cpu': cpu,
                          'steps': node.latest.correction.iterations,
                          'batch_s': t_batch, 'batch_cpu': cpu_batch,
                          'load': os.getloadavg()[0], 'appended_kb': appended / 1024,
                          'file_mb': log.path.stat().st_size / 2**20,
                          'rel_diff': diff, 'rss0_mb': rss0 / 1024}), flush=True)
    node.close()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def long_mission(hours: float, tmp: Path) -> list[tuple]:
    import json

    flight(hours)    # simulated before the timed process starts
    env1 = dict(os.environ, OPENBLAS_NUM_THREADS='1', PYTHONUNBUFFERED='1')
    out = subprocess.run([sys.executable, __file__, '--long-worker', str(hours), str(tmp)],
                         capture_output=True, text=True, env=env1, timeout=7200)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    rows = []
    for line in out.stdout.splitlines():
        if line.startswith('{'):
            d = json.loads(line)
            rows.append((d['hours'], d['samples'], d['rss_mb'],
                         '-' if d['growth_b'] is None else f'{d["growth_b"]:.0f}',
                         d['arrays_b'], d['old_b'], d['solve_s'], d['solve_cpu'], d['steps'],
                         d['batch_s'], d['batch_cpu'], d['batch_cpu'] / d['solve_cpu'],
                         d['appended_kb'], d['file_mb'], f'{d["rel_diff"]:.1e}',
                         f'{d["load"]:.1f}'))
    return rows


def dds_long(bench: 'Bench', hours: float, tmp: Path, minutes: float = 30.0,
             rate: float = 600.0) -> list[tuple]:
    """Resume the node from ``hours`` of samples, stream ``minutes`` more over DDS."""
    from modelerr_ros.core.samplelog import log_path, SampleLog
    from modelerr_ros.core.solver import estimate
    from modelerr_ros.core.stream import StreamingEstimator

    rec = flight(max(hours, minutes / 60.0))
    n0 = int(round(hours * 3600.0 / bench.model.dt))
    est_file = tmp / 'dds_long.json'
    head = replace(rec, time=rec.time[:n0], u=rec.u[:n0], y=rec.y[:n0], name='earlier')
    estimate(bench.model, [head]).save(est_file)
    se = StreamingEstimator(bench.model)
    se.restore([(head, None)])
    SampleLog(log_path(est_file), bench.model).write(se.snapshot())
    over = {'diagnostics_period_s': '0.2', 'pause_on_alarm': 'false', 'resume': 'true',
            'estimate_file': str(est_file), 'solve_period_s': '1.0', 'qos_depth': '1000'}
    proc = start('estimator', [CONFIG / 'signals.yaml', CONFIG / 'estimator.yaml'], over,
                 tmp / 'estimator_dds_long.log')
    try:
        bench.wait_subscribers(1)
        deadline = time.monotonic() + 120
        while bench.get('estimator', 'samples_ingested') < n0 and time.monotonic() < deadline:
            time.sleep(0.1)
        solves0 = bench.get('estimator', 'solves')
        count = int(minutes * 60.0 / bench.model.dt)
        first = count // 5
        # the flight again from its start (trim), as a new record: the node's first live
        # record starts from the model's x0 (record_start: model). The first fifth and a solve
        # on it before RSS is read: the solve's one-time allocations are not growth
        saved, bench.rec = bench.rec, rec
        bench.stamp0 += 10**13
        try:
            bench.publish(0, first, rate)
            deadline = time.monotonic() + 60
            while (bench.get('estimator', 'solves') < solves0 + 1
                   and time.monotonic() < deadline):
                time.sleep(0.2)
            rss_before = rss_kb(proc.pid)
            t0 = time.perf_counter()
            bench.publish(first, count - first, rate)
            achieved = (count - first) / (time.perf_counter() - t0)
        finally:
            bench.rec = saved
        deadline = time.monotonic() + 60
        while (bench.get('estimator', 'samples_ingested') < n0 + count
               and time.monotonic() < deadline):
            time.sleep(0.2)
        time.sleep(2.5)     # a last solve on every sample
        got = bench.get('estimator', 'samples_ingested') - n0
        rss_after = rss_kb(proc.pid)
        st = dict(bench.status.get('estimator', {}))
        rejected = sum(bench.get('estimator', f'rejected_{r}', 0)
                       for r in ('late', 'out_of_order', 'duplicate'))
        lossless = got == count and rejected == 0
    finally:
        stop(proc)
    return [(f'{hours:g} h + {minutes:g} min', rate, achieved, count, got,
             bench.get('estimator', 'solves') - solves0, st.get('last_solve_samples', '?'),
             st.get('last_solve_seconds', '?'), rss_before / 1024, rss_after / 1024,
             1024 * (rss_after - rss_before) / max(count - first, 1),
             'yes' if lossless else 'NO')]


def table(headers, rows) -> str:
    def f(v):
        return f'{v:.4g}' if isinstance(v, float) else str(v)
    cells = [[f(v) for v in r] for r in rows]
    w = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(headers)]
    out = ['  '.join(h.rjust(x) for h, x in zip(headers, w)),
           '  '.join('-' * x for x in w)]
    out += ['  '.join(c.rjust(x) for c, x in zip(r, w)) for r in cells]
    return '\n'.join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer rates, shorter runs')
    ap.add_argument('--rmi-only', action='store_true',
                    help='only the RMI latency (open loop and observer)')
    ap.add_argument('--ingest-only', action='store_true',
                    help='only the estimator ingest rates (baseline and re-solving)')
    ap.add_argument('--long-only', action='store_true',
                    help='only the long mission (in-process and over DDS)')
    ap.add_argument('--long-hours', type=float, default=None,
                    help='hours of the in-process long mission (default 10, --quick 1)')
    ap.add_argument('--dds-hours', type=float, default=None,
                    help='hours of samples the DDS long row resumes from (default 5, --quick 1;'
                    ' 0: no DDS row)')
    ap.add_argument('--long-worker', nargs=2, metavar=('HOURS', 'DIR'), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.long_worker:
        long_worker(float(args.long_worker[0]), args.long_worker[1])
        return
    long_hours = (args.long_hours if args.long_hours is not None
                  else 1.0 if args.quick else 10.0)
    dds_hours = args.dds_hours if args.dds_hours is not None else (1.0 if args.quick else 5.0)
    rates = [100.0, 200.0, 400.0] if args.quick else [200.0, 400.0, 800.0, 1200.0, 1600.0,
                                                      2400.0]
    seconds = 3.0 if args.quick else 5.0
    tmp = Path(tempfile.mkdtemp(prefix='bench_nodes_'))
    if long_hours > 0 and not (args.rmi_only or args.ingest_only):
        long_rows = long_mission(long_hours, tmp)
        print('Estimator over a long mission, in-process (the node fed through its subscription '
              'callback; a solve 120 s of data after the previous one)')
        print(table(['hours', 'samples', 'RSS MB', 'growth B/sample', 'arrays B/sample',
                     'before B/sample', 'solve s', 'solve CPU s', 'steps', 'batch s',
                     'batch CPU s', 'batch/solve CPU', 'appended kB', 'file MB', 'rel. diff',
                     'load'], long_rows))
        print('(growth: RSS from the first mark; rel. diff: largest tolerance difference to '
              'the batch estimate, relative to the largest tolerance, both weighted)')
        print()
    bench = Bench()
    try:
        if args.long_only or args.rmi_only:
            if args.long_only and dds_hours > 0:
                print_dds(dds_long(bench, dds_hours, tmp, 5.0 if args.quick else 30.0))
            if args.rmi_only:
                rmi_latency(bench, args, tmp)
            return
        rows = throughput(bench, rates, seconds, False, tmp, 0)
        rows += throughput(bench, rates, seconds, True, tmp, 20 if args.quick else 40)
        print('Estimator ingest over DDS (4 messages per sample: 1 input + 3 outputs)')
        print(table(['condition', 'samples/s', 'msgs/s', 'achieved/s', 'sent', 'ingested',
                     'solves', 'lossless'], rows))
        for cond in ('baseline (no solve)', 're-solving'):
            ok = [r[1] for r in rows if r[0] == cond and r[-1] == 'yes']
            print(f'highest lossless rate, {cond}: '
                  f'{max(ok) if ok else 0:g} samples/s ({4 * max(ok) if ok else 0:g} msgs/s)')
        if args.ingest_only:
            return
        if dds_hours > 0:
            print_dds(dds_long(bench, dds_hours, tmp, 5.0 if args.quick else 30.0))
        rmi_latency(bench, args, tmp)
    finally:
        bench.close()


def print_dds(rows: list[tuple]) -> None:
    print('\nEstimator over DDS after resuming a long samples file (re-solving every 1 s)')
    print(table(['samples held', 'samples/s', 'achieved/s', 'sent', 'ingested', 'solves',
                 'last solve samples', 'last solve s', 'RSS before MB', 'RSS after MB',
                 'growth B/sample', 'lossless'], rows))
    print('(RSS before: after the first fifth and a solve on it; growth over the other four '
          'fifths)')


def rmi_latency(bench: Bench, args, tmp: Path) -> None:
    lat = latency(bench, [5.0, 50.0, 200.0], 300 if args.quick else 1000, tmp)
    lat += latency(bench, [5.0, 50.0, 200.0], 300 if args.quick else 1000, tmp, observer=True)
    print("\nRMI: publish of a sample's last message -> its interval received (2 hops)")
    print(table(['model', 'samples/s', 'sent', 'received', 'p50 ms', 'p99 ms', 'max ms'], lat))
    print(f'(logs in {tmp})')


if __name__ == '__main__':
    main()
