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
Benchmark of fleet campaigns on Dask: serial vs a local cluster of worker processes.

For 10, 100 (and with ``--big`` 1,000) simulated 500 s F-16 flights (2,501 samples, 7,503 rows
each), measured in the same run:

- serial: flights simulated and estimated (correction + exact LP) in this one process;
- fleet: the same flights simulated on the workers (the driver never holds them) and the same
  estimate by :class:`modelerr_ros.fleet.Fleet`;

wall time of each, the driver's peak traced memory (tracemalloc: Python and numpy
allocations) and its resident memory's growth, the growth of the workers' total resident memory
over the run, worker compute seconds per record (Dask task stream) and the number of tasks. From
these the projected time of a 100,000-flight campaign of ten-hour flights on 100 workers.

The fleet runs twice (``--scheduler both``, the default): on a LocalCluster, whose scheduler
lives in the driver process, and against an external scheduler: a ``dask scheduler`` process
and ``dask worker`` processes started by this script on 127.0.0.1 (and stopped at its end), the
driver connecting with ``--dask``; then the driver's memory is the driver's own, and the
scheduler's resident memory growth is shown beside it.

Usage: python benchmarks/bench_fleet.py [--workers 2] [--big] [--no-serial-above N]
       [--scheduler both|local|external] [--sizes 10,100]
"""

from __future__ import annotations

import argparse
from contextlib import contextmanager, ExitStack
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
import tracemalloc

from modelerr_ros.core.solver import estimate, EstimateOptions
from modelerr_ros.examples import f16
from modelerr_ros.fleet import Fleet, SimulatedF16
import numpy as np

DURATION = 500.0


def serial(n: int) -> tuple[float, float, object]:
    model = f16.f16_model()
    sim = SimulatedF16(DURATION)
    tracemalloc.start()
    t0 = time.perf_counter()
    recs = [sim(f'flight-{s}') for s in range(n)]
    est = estimate(model, recs, EstimateOptions())
    wall = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return wall, peak, est


def fleet(fl: Fleet, n: int, scheduler_pid: int | None = None) -> dict:
    import psutil

    model = f16.f16_model()
    sim = SimulatedF16(DURATION)
    client = fl.client
    base = sum(client.run(_rss).values())
    sched = psutil.Process(scheduler_pid) if scheduler_pid else None
    sched0 = sched.memory_info().rss if sched else 0
    me = psutil.Process()
    client.get_task_stream()  # prime the scheduler's task-stream plugin
    start = time.time()
    rss0 = me.memory_info().rss
    tracemalloc.start()
    t0 = time.perf_counter()
    recs, _ = fl.read(model, [f'flight-{s}' for s in range(n)], simulate=sim)
    est = fl.estimate(model, recs, EstimateOptions())
    wall = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    driver_rss = me.memory_info().rss - rss0
    sched_rss = sched.memory_info().rss - sched0 if sched else None
    rss = sum(client.run(_rss).values())
    stream = client.get_task_stream(start=start)
    compute: dict[str, float] = {}
    for task in stream:
        for part in task.get('startstops', ()):
            if part.get('action') == 'compute':
                kind = str(task['key']).split('-')[0].strip("('")
                compute[kind] = compute.get(kind, 0.0) + part['stop'] - part['start']
    del recs
    return {'wall': wall, 'peak': peak, 'rss': rss - base, 'est': est, 'compute': compute,
            'tasks': len(stream), 'driver_rss': driver_rss, 'sched_rss': sched_rss}


@contextmanager
def external_cluster(workers: int):
    """Start ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1; yield address, pid."""
    dask = str(Path(sys.executable).parent / 'dask')
    with tempfile.TemporaryDirectory() as tmp:
        info = Path(tmp) / 'scheduler.json'
        env = dict(os.environ, PYTHONUNBUFFERED='1')
        procs = [subprocess.Popen([dask, 'scheduler', '--host', '127.0.0.1', '--port', '0',
                                   '--dashboard-address', '127.0.0.1:0', '--scheduler-file',
                                   str(info)], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, env=env)]
        try:
            deadline = time.monotonic() + 60
            while not info.exists():
                if time.monotonic() > deadline or procs[0].poll() is not None:
                    raise RuntimeError('dask scheduler did not start')
                time.sleep(0.2)
            address = json.loads(info.read_text())['address']
            procs.append(subprocess.Popen([dask, 'worker', '--scheduler-file', str(info),
                                           '--nworkers', str(workers), '--nthreads', '1',
                                           '--no-dashboard'], stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, env=env))
            from distributed import Client
            with Client(address) as c:
                c.wait_for_workers(workers, timeout=120)
            yield address, procs[0].pid
        finally:
            for p in reversed(procs):
                p.terminate()
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def _rss() -> int:
    import psutil

    return psutil.Process().memory_info().rss


def _table(title: str, rows: list, workers: int) -> None:
    print(f'\n{title}\n')
    hdr = ('flights', 'rows', 'serial s', 'fleet s', 'speed-up', 'serial peak MB',
           'driver peak MB', 'driver +RSS MB', 'scheduler +RSS MB', 'workers +RSS MB',
           'compute s/flight', 'tasks', 'rel. diff')
    print(' | '.join(hdr))
    for n, f, s_wall, s_peak, agree in rows:
        comp = sum(f['compute'].values()) / n
        print(' | '.join([
            str(n), str(n * 7503), '-' if s_wall is None else f'{s_wall:.1f}',
            f'{f["wall"]:.1f}', '-' if s_wall is None else f'{s_wall / f["wall"]:.2f}',
            '-' if s_peak is None else f'{s_peak / 1e6:.0f}', f'{f["peak"] / 1e6:.1f}',
            f'{f["driver_rss"] / 1e6:.0f}',
            'in the driver' if f['sched_rss'] is None else f'{f["sched_rss"] / 1e6:.0f}',
            f'{f["rss"] / 1e6:.0f}', f'{comp:.3f}', str(f['tasks']), agree]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--big', action='store_true', help='also 1,000 flights (7.5 M rows)')
    ap.add_argument('--no-serial-above', type=int, default=100,
                    help='skip the serial run above this many flights (memory)')
    ap.add_argument('--scheduler', choices=('both', 'local', 'external'), default='both',
                    help='LocalCluster (scheduler in the driver), external dask scheduler '
                    'and workers on 127.0.0.1, or both (default)')
    ap.add_argument('--sizes', default='10,100', help='flight counts (comma-separated)')
    args = ap.parse_args()
    sizes = [int(n) for n in args.sizes.split(',')] + ([1000] if args.big else [])
    serial_runs: dict[int, tuple] = {}
    results: dict[str, list] = {}
    kinds = ['local', 'external'] if args.scheduler == 'both' else [args.scheduler]
    for kind in kinds:
        rows = []
        with ExitStack() as stack:
            pid = None
            if kind == 'local':
                fl = stack.enter_context(Fleet(workers=args.workers, log=lambda _: None))
            else:
                address, pid = stack.enter_context(external_cluster(args.workers))
                fl = stack.enter_context(Fleet(address=address, log=lambda _: None))
            for n in sizes:
                f = fleet(fl, n, pid)
                s_wall = s_peak = None
                agree = '-'
                if n <= args.no_serial_above:
                    if n not in serial_runs:
                        serial_runs[n] = serial(n)
                    s_wall, s_peak, s_est = serial_runs[n]
                    agree = f'{np.max(np.abs(f["est"].tolerances / s_est.tolerances - 1)):.1e}'
                rows.append((n, f, s_wall, s_peak, agree))
                print(f'{kind}: {n} flights done', flush=True)
        results[kind] = rows
    for kind, rows in results.items():
        where = ('LocalCluster: the scheduler runs in the driver process' if kind == 'local'
                 else 'external `dask scheduler` and `dask worker` processes on 127.0.0.1, '
                 'the driver connected with --dask')
        _table(f'{DURATION:g} s F-16 flights (2501 samples, 7503 rows each), correction + '
               f'exact LP; {args.workers} single-threaded worker processes; {where}', rows,
               args.workers)
    rows = next(iter(results.values()))
    n, f, *_ = rows[-1]
    kinds_c = sorted(f['compute'].items(), key=lambda kv: -kv[1])
    print('\ncompute seconds by task kind (largest run):',
          ', '.join(f'{k} {v:.1f}' for k, v in kinds_c))
    # projection: compute scales with samples per flight (sensitivities and rows are linear
    # in the record length); the scheduler's cost per task is what is left of the wall time
    comp_flight = sum(f['compute'].values()) / n
    overhead_task = max(0.0, f['wall'] - sum(f['compute'].values()) / args.workers) / f['tasks']
    scale = 36000.0 / DURATION
    flights, workers = 100_000, 100
    tasks_flight = f['tasks'] / n
    proj_compute = flights * comp_flight * scale / workers
    proj_sched = flights * tasks_flight * overhead_task
    print(f'\nprojection (not measured): {flights:,} ten-hour flights ({scale:.0f} x the samples '
          f'of a 500 s flight) on {workers} workers: compute {comp_flight:.3f} s/flight x '
          f'{scale:.0f} x {flights:,} / {workers} = {proj_compute / 3600:.1f} h, plus the '
          f'scheduler: {tasks_flight:.0f} tasks/flight x {overhead_task * 1e3:.2f} ms = '
          f'{proj_sched / 3600:.1f} h (one scheduler, does not shrink with workers); '
          f'total ~{(proj_compute + proj_sched) / 3600:.1f} h; rows on the workers: '
          f'{flights * 7503 * scale / 1e9:.0f} billion')


if __name__ == '__main__':
    main()
