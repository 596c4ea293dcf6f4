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

Writes a simulated F-16 flight (``modelerr simulate f16``, 5 Hz), then times in the same run:

- ``modelerr estimate`` end to end (a new process: start-up, CSV read, sensitivities,
  correction, LP, JSON write), and ``modelerr monitor`` / ``modelerr validate`` on the flight;
- a straightforward script written from the method alone, sharing no code with the package:
  ``numpy.genfromtxt``, zero-order hold and its Frechet derivatives from ``scipy.linalg``,
  sensitivities by ``scipy.signal.lfilter`` of each state-to-output transfer function, the
  same correction iterations by ``numpy.linalg.lstsq`` of the stacked rows, one full HiGHS LP
  (``scipy.optimize.linprog``) on the rows with a positive right-hand side.

Both must reach the same LP objective (rtol 1e-5: the transfer-function form of the
straightforward filters loses a few digits for the poles near 1, the phugoid and altitude); the
table prints the times and the ratio. With ``--bag`` the flight is also written as an MCAP
bag and estimated from it; the bag read is compared with ``rosbags``' own iteration over the
same bag (the floor). ``--rapid`` adds the rapid-variation estimate.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.linalg import expm, expm_frechet
from scipy.optimize import linprog
from scipy.signal import lfilter, ss2tf
import yaml

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / 'config' / 'f16_longitudinal.yaml'
SIGNALS = REPO / 'config' / 'signals.yaml'


def cli(*args: str, cwd: Path) -> float:
    """Run ``modelerr ARGS`` in a new process; return its wall time (s)."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, '-m', 'modelerr_ros.cli', *args], cwd=cwd,
                       capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f'modelerr {" ".join(args)} failed: {r.stderr.strip()}')
    return dt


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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--hours', type=float, default=10.0, help='flight length (default 10 h)')
    ap.add_argument('--bag', action='store_true', help='also the bag of the flight')
    ap.add_argument('--rapid', action='store_true', help='also --variation rapid')
    ap.add_argument('--out', help='work folder (default: a temporary one)')
    args = ap.parse_args()
    work = Path(args.out or tempfile.mkdtemp(prefix='bench_pipeline_'))
    work.mkdir(parents=True, exist_ok=True)
    duration = args.hours * 3600.0
    flight = work / 'flight.csv'
    rows: list[tuple[str, str]] = []
    t_sim = cli('simulate', 'f16', '-o', str(flight), '--duration', str(duration), '--seed',
                '7', cwd=work)
    N = int(round(duration / 0.2)) + 1
    print(f'flight: {args.hours:g} h at 5 Hz, {N} samples, {3 * N} LP rows '
          f'(simulated in {t_sim:.1f} s)', flush=True)

    t_est = cli('estimate', str(MODEL), str(flight), '-o', str(work / 'est.json'), cwd=work)
    est = json.loads((work / 'est.json').read_text())
    ours_obj = est['lp']['objective']
    iterations = est['correction']['iterations']
    ref = straightforward(flight, MODEL, iterations)
    rel = abs(ours_obj - ref['objective']) / abs(ref['objective'])
    agree = rel <= 1e-5
    rows.append(('estimate, CSV in (end to end)', f'{t_est:.2f} s'))
    rows.append(('straightforward pipeline', f'{ref["timings"]["total"]:.2f} s ('
                 + ', '.join(f'{k} {v:.2f}' for k, v in ref['timings'].items()
                             if k != 'total') + ')'))
    rows.append(('ratio straightforward / estimate', f'{ref["timings"]["total"] / t_est:.1f}x'))
    rows.append(('objectives (ours, straightforward)',
                 f'{ours_obj:.9g}, {ref["objective"]:.9g}: relative difference {rel:.1e}, '
                 + ('agree (rtol 1e-5)' if agree else 'DIFFER')))
    rows.append(('monitor on the flight (end to end)',
                 f'{cli("monitor", str(MODEL), str(work / "est.json"), str(flight), "-o", str(work / "mon.csv"), cwd=work):.2f} s'))  # noqa: E501
    rows.append(('validate on the flight (end to end)',
                 f'{cli("validate", str(MODEL), str(work / "est.json"), str(flight), cwd=work):.2f} s'))  # noqa: E501
    if args.rapid:
        rows.append(('estimate --variation rapid',
                     f'{cli("estimate", str(MODEL), str(flight), "-o", str(work / "rapid.json"), "--variation", "rapid", cwd=work):.2f} s'))  # noqa: E501
    if args.bag:
        bag = work / 'flight_bag'
        cli('simulate', 'f16', '-o', str(work / 'flight_b.csv'), '--duration', str(duration),
            '--seed', '7', '--bag', str(bag), cwd=work)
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
    width = max(len(k) for k, _ in rows)
    print(f'\n| {"what".ljust(width)} | result |\n| {"-" * width} | --- |')
    for k, v in rows:
        print(f'| {k.ljust(width)} | {v} |')
    return 0 if agree else 1


if __name__ == '__main__':
    sys.exit(main())
