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
The bag read against ``rosbags``' plain iteration over the same bag (the floor).

    python benchmarks/bench_bag.py [--hours 1] [--out DIR] [--before DIR] [--stream]
                                   [--repeat 3]

Writes a simulated F-16 flight (seed 7, 5 Hz, four topics) as an MCAP bag, as
``modelerr simulate --bag`` does, then times in the same run, each timing in a new process
(the reading alone, imports and model loading excluded):

- the floor: ``rosbags`` iterating over every message and deserialising it with rclpy's
  ``deserialize_message`` (what any reader into rclpy messages must at least do);
- ``read_bag`` (the bag into records, sampled on the model's grid as the nodes sample);
- with ``--stream``, ``read_bag`` with the message-by-message sampler instead of the
  vectorised one (what a bag with a late value costs);
- with ``--before DIR``, ``read_bag`` of the package found in ``DIR`` (e.g. ``git archive`` of
  an older commit), whose records must equal today's bit for bit.

``--repeat N`` runs every timing N times in turn and reports the best (wall and CPU time),
which is what the code costs when the shared machine lets it run, and the ratio to the floor.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / 'config' / 'f16_longitudinal.yaml'
SIGNALS = REPO / 'config' / 'signals.yaml'


def worker(kind: str, bag: Path) -> dict:
    """Time one read in this process: wall and CPU seconds, messages, a digest of the records."""
    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader

    import modelerr_ros
    from modelerr_ros.bag import read_bag
    from modelerr_ros.core.model import load_model
    from modelerr_ros.signals import load_params_file, sampler_settings, signal_specs
    from msg_adapters.fields import import_type

    out: dict = {'package': str(Path(modelerr_ros.__file__).parent)}
    if kind == 'floor':
        t0, c0 = time.perf_counter(), time.process_time()
        count = 0
        with AnyReader([bag]) as reader:
            types = {c.id: import_type(c.msgtype) for c in reader.connections}
            for conn, _, raw in reader.messages():
                deserialize_message(raw, types[conn.id])
                count += 1
        out.update(wall=time.perf_counter() - t0, cpu=time.process_time() - c0, messages=count)
        return out
    if kind == 'stream':   # the message-by-message sampler (what a late value falls back to)
        from modelerr_ros.core import sampler
        sampler._sample_fast = lambda *args: None
    model = load_model(MODEL)
    params = load_params_file(SIGNALS)
    specs, settings = signal_specs(model, params), sampler_settings(model, params)
    t0, c0 = time.perf_counter(), time.process_time()
    records, report = read_bag(model, bag, specs, settings)
    out.update(wall=time.perf_counter() - t0, cpu=time.process_time() - c0,
               messages=report.messages, samples=report.samples)
    digest = hashlib.sha256()
    for r in records:
        for a in (r.time, r.u, r.y):
            digest.update(a.tobytes())
        digest.update(r.name.encode())
    digest.update(json.dumps(report.counts, sort_keys=True).encode())
    out['digest'] = digest.hexdigest()[:16]
    return out


def run(kind: str, bag: Path, package: Path | None = None) -> dict:
    """Run :func:`worker` in a new process (with ``package`` first on the path)."""
    env = dict(os.environ)
    if package is not None:
        env['PYTHONPATH'] = str(package)
    r = subprocess.run([sys.executable, __file__, '--worker', kind, str(bag)], env=env,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f'{kind} read failed: {r.stderr.strip()[-800:]}')
    return json.loads(r.stdout.strip().splitlines()[-1])


def write_flight(bag: Path, hours: float) -> float:
    """Simulate the F-16 flight (seed 7) and write it as an MCAP bag; return seconds."""
    from modelerr_ros.bag import write_bag
    from modelerr_ros.examples import f16
    from modelerr_ros.player import record_messages
    from modelerr_ros.signals import load_params_file, signal_specs

    t0 = time.perf_counter()
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=hours * 3600.0, seed=7, model=model)
    specs = signal_specs(model, load_params_file(SIGNALS))
    write_bag(bag, record_messages(rec, specs, 10**12))
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    ap.add_argument('--hours', type=float, default=1.0, help='flight length (default 1 h)')
    ap.add_argument('--out', help='work folder (default: a temporary one); a bag already '
                    'there is reused')
    ap.add_argument('--before', help='folder with an older modelerr_ros to time as well')
    ap.add_argument('--repeat', type=int, default=3, help='runs of every timing, best reported')
    ap.add_argument('--stream', action='store_true',
                    help='also read_bag with the message-by-message sampler (no vectorised path)')
    ap.add_argument('--worker', nargs=2, metavar=('KIND', 'BAG'), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker[0], Path(args.worker[1]))))
        return 0
    work = Path(args.out or tempfile.mkdtemp(prefix='bench_bag_'))
    work.mkdir(parents=True, exist_ok=True)
    bag = work / f'flight_{args.hours:g}h'
    if not bag.exists():
        t = write_flight(bag, args.hours)
        print(f'bag: {args.hours:g} h flight written in {t:.1f} s', flush=True)
    before = Path(args.before).resolve() if args.before else None
    sides = [('floor', None), ('ours', None)] + ([('stream', None)] if args.stream else []) \
        + ([('before', before)] if before else [])
    runs: dict[str, list[dict]] = {name: [] for name, _ in sides}
    for _ in range(max(1, args.repeat)):
        for name, package in sides:
            runs[name].append(run({'ours': 'read', 'before': 'read'}.get(name, name), bag,
                                  package))
    best = {name: (min(x['wall'] for x in rs), min(x['cpu'] for x in rs))
            for name, rs in runs.items()}
    count = runs['floor'][0]['messages']
    print(f'\n{count:,} messages, best of {max(1, args.repeat)} (wall, CPU)\n')
    print('| read | wall | CPU | messages/s (wall) | / floor (wall) | / floor (CPU) |\n'
          '| --- | --- | --- | --- | --- | --- |')
    labels = {'floor': 'rosbags iteration + rclpy deserialise (floor)',
              'ours': 'read_bag into records (now)',
              'stream': 'read_bag, message-by-message sampler', 'before': f'read_bag ({before})'}
    for name in runs:
        w, c = best[name]
        print(f'| {labels[name]} | {w:.2f} s | {c:.2f} s | {count / w:,.0f} | '
              f'{w / best["floor"][0]:.2f}x | {c / best["floor"][1]:.2f}x |')
    print('\nall runs (wall s): ' + '; '.join(
        f'{name} ' + ', '.join(f'{x["wall"]:.2f}' for x in rs) for name, rs in runs.items()))
    digests = {name: {x['digest'] for x in rs} for name, rs in runs.items() if name != 'floor'}
    same = len(set().union(*digests.values())) == 1
    print(f'records ({", ".join(digests)}): {"identical" if same else "DIFFER"} (digest '
          f'{runs["ours"][0]["digest"]}); packages: '
          + ', '.join(sorted({x['package'] for rs in runs.values() for x in rs})))
    if not same:
        return 1
    print(f'load average at the end: {os.getloadavg()[0]:.1f} (cores: {os.cpu_count()})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
