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
End-to-end cost of an estimate on a long flight, against a straightforward pipeline.

    python benchmarks/bench_pipeline.py [--hours 10] [--bag] [--rapid] [--out DIR]
                                        [--before DIR] [--repeat N]
    python benchmarks/bench_pipeline.py --rows-1e7 [--records 1,5,20]

Writes a simulated F-16 flight (the simulator of ``modelerr simulate f16``, 5 Hz, run in
this process: the command itself stops at one hour), then times in the same run:

- ``modelerr estimate`` end to end (a new process: start-up, CSV read, sensitivities,
  correction, LP, JSON write), ``modelerr monitor`` (CSV and ``.npz`` output) and
  ``modelerr validate`` on the flight, and the interpreter start-up alone
  (``modelerr --version``);
- a straightforward script written from the method alone, sharing no code with the package:
  ``numpy.genfromtxt``, zero-order hold and its Frechet derivatives from ``scipy.linalg``,
  sensitivities by ``scipy.signal.lfilter`` of each state-to-output transfer function, the
  same correction iterations by ``numpy.linalg.lstsq`` of the stacked rows, one full HiGHS LP
  (``scipy.optimize.linprog``) on the rows with a positive right-hand side.

Both must reach the same LP objective (rtol 1e-5: the transfer-function form of the
straightforward filters loses a few digits for the poles near 1, the phugoid and altitude); the
table prints the times and the ratio. With ``--bag`` the flight is also written as an MCAP
bag and estimated from it; the bag read is compared with ``rosbags``' own iteration over the
same bag (the floor); ``benchmarks/bench_bag.py`` times that read alone, each side in a new
process, best of N, with a before column. ``--rapid`` adds the rapid-variation estimate.
``--before DIR`` also times the commands with the package found in ``DIR`` (e.g. ``git
archive`` of an older commit), as a before/after column.

``--rows-1e7`` estimates 1, 5 and 20 copies of the ten-hour flight in one estimate (20 copies:
3.6 million samples, 10.8 million LP rows), each in a new process, and prints wall time and
peak resident memory against rows.

``--repeat N`` runs every timing N times (each side in turn, per command) and reports the
best, which is what the code costs when the shared machine lets it run.

Both sides run with one BLAS thread (``OPENBLAS_NUM_THREADS=1``, the ``modelerr`` command's
default): the products are skinny and threads only contend on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import numpy as np  # noqa: E402
from scipy.linalg import expm, expm_frechet  # noqa: E402
from scipy.optimize import linprog  # noqa: E402
from scipy.signal import lfilter, ss2tf  # noqa: E402
import yaml  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / 'config' / 'f16_longitudinal.yaml'
SIGNALS = REPO / 'config' / 'signals.yaml'


REPEAT = 1   # runs of every timing; the best is reported (--repeat)


def cli(*args: str, cwd: Path, package: Path | None = None) -> float:
    """
    Run ``modelerr ARGS`` in a new process; return its best wall time (s) of ``REPEAT`` runs.

    ``package``: a folder holding another version of ``modelerr_ros`` to run instead.
    """
    env = dict(os.environ)
    if package is not None:
        env['PYTHONPATH'] = str(package)
    best = float('inf')
    for _ in range(REPEAT):
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, '-m', 'modelerr_ros.cli', *args], cwd=cwd,
                           capture_output=True, text=True, env=env)
        best = min(best, time.perf_counter() - t0)
        if r.returncode != 0:
            raise SystemExit(f'modelerr {" ".join(args)} failed: {r.stderr.strip()}')
    return best


def straightforward(csv_path: Path, model_path: Path, iterations: int) -> dict:
    """Run the method as a short script: return the LP objective, tolerances and timings."""
    timings = {}
    t_all = time.perf_counter()
    spec = yaml.safe_load(model_path.read_text())
    states, inputs, outputs = spec['states'], spec['inputs'], spec['outputs']
    n, r, m = len(states), len(inputs), len(outputs)
    A0 = np.array(spec['A'], dtype=float)
    B0 = np.array(spec['B'], dtype=float)
    C = np.array(spec['C'], dtype=float)
    D = np.array(spec.get('D') or np.zeros((m, r)), dtype=float)
    T = float(spec['dt'])
    g = float(spec['correction']['g'])
    tol = float(spec['correction'].get('tol', 1e-6))
    noise = np.array([float(spec.get('noise', {}).get(o, 0.0)) for o in outputs])
    entries = []
    for e in spec['uncertain']:
        rows = states if e['matrix'] in 'AB' else outputs
        cols = states if e['matrix'] in 'AC' else inputs
        entries.append((e['matrix'], rows.index(e['row']), cols.index(e['col'])))
    Q = len(entries)

    t0 = time.perf_counter()
    data = np.genfromtxt(csv_path, delimiter=',', names=True)
    u = np.column_stack([data[name] for name in inputs])
    y = np.column_stack([data[name] for name in outputs])
    N = u.shape[0]
    timings['read'] = time.perf_counter() - t0

    def matrices(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        A, B = A0.copy(), B0.copy()
        for (mat, i, j), cq in zip(entries, c):
            (A if mat == 'A' else B)[i, j] += cq
        return A, B

    def nominal(c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sensitivities S (N, m, Q) and the nominal output (N, m) under A0 + c."""
        A, B = matrices(c)
        M = np.zeros((n + r, n + r))
        M[:n, :n], M[:n, n:] = A * T, B * T
        E = expm(M)
        Ad, Bd = E[:n, :n], E[:n, n:]
        x = np.zeros((N, n))
        for j in range(n):                       # x_j = sum_l G_jl(z) u_l, x(0) = 0
            for lcol in range(r):
                num, den = ss2tf(Ad, Bd[:, [lcol]], np.eye(n)[[j]], np.zeros((1, 1)))
                x[:, j] += lfilter(num[0], den, u[:, lcol])
        yn = x @ C.T + u @ D.T
        tfs = {}
        for o in range(m):
            for j in range(n):
                num, den = ss2tf(Ad, np.eye(n)[:, [j]], C[[o]], np.zeros((1, 1)))
                tfs[o, j] = (num[0], den)
        S = np.zeros((N, m, Q))
        for q, (mat, i, j) in enumerate(entries):
            dM = np.zeros_like(M)
            if mat == 'A':
                dM[i, j] = T
            elif mat == 'B':
                dM[i, n + j] = T
            if mat in 'AB':
                dE = expm_frechet(M, dM, compute_expm=False)
                f = x @ dE[:n, :n].T + u @ dE[:n, n:].T          # forcing (N, n)
                for o in range(m):
                    for k in range(n):
                        num, den = tfs[o, k]
                        S[:, o, q] += lfilter(num, den, f[:, k])
            elif mat == 'C':
                S[:, i, q] = x[:, j]
            else:
                S[:, i, q] = u[:, j]
        return S, yn

    W = np.array([1.0 / abs((A0 if mat == 'A' else B0)[i, j]) for mat, i, j in entries])
    c = np.zeros(Q)
    t0 = time.perf_counter()
    S, yn = nominal(c)
    timings['sensitivities'] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(iterations):
        M = np.vstack([S.reshape(-1, Q) / W, g * np.eye(Q)])
        rhs = np.concatenate([(y - yn).reshape(-1), -g * W * c])
        z, *_ = np.linalg.lstsq(M, rhs, rcond=None)
        c = c + z / W
        S, yn = nominal(c)
        if np.max(np.abs(z)) <= tol:
            break
    timings['correction'] = time.perf_counter() - t0

    t0 = time.perf_counter()
    a = np.abs(S.reshape(-1, Q))
    b = np.maximum(np.abs(y - yn) - noise, 0.0).reshape(-1)
    pos = b > 0
    a, b = a[pos], b[pos]
    # rows scaled by b: the feasibility tolerance is then relative to each residual
    res = linprog(W, A_ub=-a / b[:, None], b_ub=-np.ones(b.size), bounds=[(0, None)] * Q,
                  method='highs')
    timings['lp'] = time.perf_counter() - t0
    if res.status != 0:
        raise SystemExit(f'straightforward LP failed: {res.message}')
    timings['total'] = time.perf_counter() - t_all
    return {'objective': float(res.fun), 'tolerances': res.x, 'timings': timings,
            'rows': int(N * m)}


def bag_floor(bag: Path) -> tuple[float, int]:
    """
    Iterate with rosbags and deserialise every message: (seconds, messages).

    The messages are deserialised with rclpy's ``deserialize_message``, as the package does:
    rosbags' own CDR reader rejects the trailing alignment padding that rclpy (Fast CDR)
    writes after an empty sequence ("CDR message size mismatch" on JointState).
    """
    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader

    from msg_adapters.fields import import_type

    t0 = time.perf_counter()
    count = 0
    with AnyReader([bag]) as reader:
        types = {c.id: import_type(c.msgtype) for c in reader.connections}
        for conn, _, raw in reader.messages():
            deserialize_message(raw, types[conn.id])
            count += 1
    return time.perf_counter() - t0, count


def bag_read(bag: Path) -> float:
    """Seconds for the package's bag read (sampling included), in this process."""
    from modelerr_ros.bag import read_bag
    from modelerr_ros.core.model import load_model
    from modelerr_ros.signals import load_params_file, sampler_settings, signal_specs

    model = load_model(MODEL)
    params = load_params_file(SIGNALS)
    t0 = time.perf_counter()
    read_bag(model, bag, signal_specs(model, params), sampler_settings(model, params))
    return time.perf_counter() - t0


def write_flight(path: Path, hours: float, bag: Path | None = None) -> float:
    """Simulate the F-16 flight (seed 7) and write it as CSV (and a bag); return seconds."""
    from modelerr_ros.core.records import write_record_csv
    from modelerr_ros.examples import f16

    t0 = time.perf_counter()
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=hours * 3600.0, seed=7, model=model)
    write_record_csv(path, model, rec)
    if bag is not None:
        from modelerr_ros.bag import write_bag
        from modelerr_ros.player import record_messages
        from modelerr_ros.signals import load_params_file, signal_specs

        specs = signal_specs(model, load_params_file(SIGNALS))
        for sp in specs:
            sp.bind()
        write_bag(bag, record_messages(rec, specs, 10**12))
    return time.perf_counter() - t0


def peak(cmd: list[str], cwd: Path) -> tuple[float, float]:
    """Run ``cmd``; return (wall seconds, peak resident memory in MB) of the process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    dt = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f'{" ".join(cmd)} failed: {proc.stderr.read().decode()[-500:]}')
    return dt, usage.ru_maxrss / 1024.0


def rows_table(work: Path, hours: float, counts: list[int]) -> int:
    """Wall time and peak memory of one estimate on 1 .. K copies of the flight."""
    flight = work / 'flight.csv'
    if not flight.exists():
        write_flight(flight, hours)
    N = int(round(hours * 3600.0 / 0.2)) + 1
    print('| records | samples | LP rows | wall time | peak RSS | per million rows |\n'
          '| --- | --- | --- | --- | --- | --- |', flush=True)
    for k in counts:
        files = []
        for i in range(k):
            f = work / f'flight_{i:02d}.csv'
            if not f.exists():
                os.link(flight, f)
            files.append(str(f))
        dt, mb = peak([sys.executable, '-m', 'modelerr_ros.cli', 'estimate', str(MODEL), *files,
                       '-o', str(work / f'rows_{k}.json')], cwd=work)
        rows = 3 * N * k
        print(f'| {k} | {N * k:,} | {rows:,} | {dt:.1f} s | {mb:,.0f} MB | '
              f'{dt / rows * 1e6:.2f} s, {mb / rows * 1e6:,.0f} MB |', flush=True)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--hours', type=float, default=10.0, help='flight length (default 10 h)')
    ap.add_argument('--bag', action='store_true', help='also the bag of the flight')
    ap.add_argument('--rapid', action='store_true', help='also --variation rapid')
    ap.add_argument('--out', help='work folder (default: a temporary one)')
    ap.add_argument('--before', help='folder with an older modelerr_ros to time as well')
    ap.add_argument('--rows-1e7', dest='rows', action='store_true',
                    help='time and peak memory against LP rows (1, 5, 20 flights)')
    ap.add_argument('--records', default='1,5,20', help='flight copies for --rows-1e7')
    ap.add_argument('--repeat', type=int, default=1,
                    help='runs of every timing, the best reported (a shared machine)')
    args = ap.parse_args()
    global REPEAT
    REPEAT = max(1, args.repeat)
    work = Path(args.out or tempfile.mkdtemp(prefix='bench_pipeline_'))
    work.mkdir(parents=True, exist_ok=True)
    if args.rows:
        return rows_table(work, args.hours, [int(k) for k in args.records.split(',')])
    before = Path(args.before).resolve() if args.before else None
    flight = work / 'flight.csv'
    rows: list[tuple[str, ...]] = []
    t_sim = write_flight(flight, args.hours)
    N = int(round(args.hours * 3600.0 / 0.2)) + 1
    print(f'flight: {args.hours:g} h at 5 Hz, {N} samples, {3 * N} LP rows '
          f'(simulated in {t_sim:.1f} s)', flush=True)

    def both(*cmd: str) -> tuple[str, ...]:
        """Wall time of a command now (and with the older package)."""
        now = f'{cli(*cmd, cwd=work):.2f} s'
        if before is None:
            return (now,)
        old = list(cmd)
        if '-o' in old:    # the older version writes its own outputs
            i = old.index('-o') + 1
            old[i] = str(Path(old[i]).with_name('before_' + Path(old[i]).name))
        return (now, f'{cli(*old, cwd=work, package=before):.2f} s')

    est_cmd = ('estimate', str(MODEL), str(flight), '-o', str(work / 'est.json'))
    t_est = cli(*est_cmd, cwd=work)
    est = json.loads((work / 'est.json').read_text())
    ours_obj = est['lp']['objective']
    iterations = est['correction']['iterations']
    ref = min((straightforward(flight, MODEL, iterations) for _ in range(REPEAT)),
              key=lambda res: res['timings']['total'])
    rel = abs(ours_obj - ref['objective']) / abs(ref['objective'])
    agree = rel <= 1e-5
    est_row = (f'{t_est:.2f} s',)
    if before is not None:
        old_cmd = list(est_cmd)
        old_cmd[-1] = str(work / 'before_est.json')
        t_old = cli(*old_cmd, cwd=work, package=before)
        old_obj = json.loads((work / 'before_est.json').read_text())['lp']['objective']
        est_row += (f'{t_old:.2f} s (objective rel. diff. '
                    f'{abs(old_obj - ours_obj) / abs(old_obj):.1e})',)
    rows.append(('estimate, CSV in (end to end)',) + est_row)
    rows.append(('straightforward pipeline', f'{ref["timings"]["total"]:.2f} s ('
                 + ', '.join(f'{k} {v:.2f}' for k, v in ref['timings'].items()
                             if k != 'total') + ')'))
    rows.append(('ratio straightforward / estimate', f'{ref["timings"]["total"] / t_est:.1f}x')
                + ((f'{ref["timings"]["total"] / t_old:.1f}x',) if before is not None else ()))
    rows.append(('objectives (ours, straightforward)',
                 f'{ours_obj:.9g}, {ref["objective"]:.9g}: relative difference {rel:.1e}, '
                 + ('agree (rtol 1e-5)' if agree else 'DIFFER')))
    rows.append(('monitor on the flight (end to end)',)
                + both('monitor', str(MODEL), str(work / 'est.json'), str(flight), '-o',
                       str(work / 'mon.csv')))
    rows.append(('monitor -o intervals.npz (binary)', f'{cli("monitor", str(MODEL), str(work / "est.json"), str(flight), "-o", str(work / "mon.npz"), cwd=work):.2f} s'))  # noqa: E501
    rows.append(('validate on the flight (end to end)',)
                + both('validate', str(MODEL), str(work / 'est.json'), str(flight)))
    rows.append(('start-up alone (modelerr --version)',)
                + both('--version'))
    if args.rapid:
        rows.append(('estimate --variation rapid',
                     f'{cli("estimate", str(MODEL), str(flight), "-o", str(work / "rapid.json"), "--variation", "rapid", cwd=work):.2f} s'))  # noqa: E501
    if args.bag:
        bag = work / 'flight_bag'
        write_flight(work / 'flight_b.csv', args.hours, bag)
        t_bag = cli('estimate', str(MODEL), str(bag), '--signals', str(SIGNALS), '-o',
                    str(work / 'est_bag.json'), cwd=work)
        floor_s, count = bag_floor(bag)
        ours_s = bag_read(bag)
        rows.append(('estimate, bag in (end to end)', f'{t_bag:.2f} s'))
        rows.append(('bag read into records (ours)',
                     f'{ours_s:.2f} s, {count / ours_s:,.0f} messages/s'))
        rows.append(('rosbags iteration of the bag (floor)',
                     f'{floor_s:.2f} s, {count / floor_s:,.0f} messages/s'))
        rows.append(('ours / floor', f'{ours_s / floor_s:.2f}x'))
    width = max(len(r[0]) for r in rows)
    head = ['result'] + (['before'] if before is not None else [])
    print(f'\n| {"what".ljust(width)} | ' + ' | '.join(head) + ' |\n'
          f'| {"-" * width} | ' + ' | '.join('---' for _ in head) + ' |')
    for r in rows:
        print(f'| {r[0].ljust(width)} | ' + ' | '.join(r[1:]) + ' |')
    print(f'\nload average at the end: {os.getloadavg()[0]:.1f} (cores: {os.cpu_count()})')
    return 0 if agree else 1


if __name__ == '__main__':
    sys.exit(main())
