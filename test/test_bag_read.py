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
The bag read (values collected, sampled once) against a straightforward reference reader.

The reference is the plain way: rosbags' reader, every message deserialised with rclpy, fed
through the nodes' :class:`TopicRouter` one by one, the samples grouped by record. The records
``read_bag`` gives must equal its records bit for bit, with the same counts, on a clean
simulated flight and on flights spoilt in every way a recording can be.
"""

from pathlib import Path

from modelerr_ros.bag import read_bag, write_bag
from modelerr_ros.core.sampler import SamplerSettings
from modelerr_ros.examples.f16 import f16_model, simulate
from modelerr_ros.ingest import TopicRouter
from modelerr_ros.player import record_messages
from modelerr_ros.signals import load_params_file, sampler_settings, signal_specs
from msg_adapters.fields import set_stamp
import numpy as np
import pytest
from ros_helpers import CONFIG

SIGNALS = str(CONFIG / 'signals.yaml')


def reference_read(model, path, specs, settings):
    """Read records and sampler counts message by message through the router."""
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader

    router = TopicRouter(model, specs, settings)
    samples = []
    with Reader(Path(path)) as reader:
        conns = [c for c in reader.connections if c.topic in router.topics]
        for conn, stamp, raw in reader.messages(connections=conns):
            msg = deserialize_message(bytes(raw), router.types[conn.topic])
            samples += router.feed(conn.topic, msg, receive_ns=int(stamp))
    samples += router.sampler.flush()
    groups = {}
    for s in samples:
        groups.setdefault(s.record, []).append(s)
    records = [(np.array([s.time for s in ss]), np.array([s.u for s in ss]),
                np.array([s.y for s in ss])) for _, ss in sorted(groups.items()) if len(ss) > 1]
    return records, {k: v for k, v in router.sampler.counts.items() if v}


def spoil(msgs, kind, rng):
    """Spoil a flight's messages (stamp, topic, message) in one way."""
    if kind == 'clean':
        return msgs
    out = []
    imu = [i for i, m in enumerate(msgs) if m[1] == '/imu']
    air = next(i for i in range(len(msgs) // 2, len(msgs)) if msgs[i][1] == '/air_data')
    for i, (stamp, topic, msg) in enumerate(msgs):
        if kind == 'drops' and rng.random() < 0.08:
            continue
        if kind == 'input-gap' and topic == '/fcs/surfaces' and 300 <= i < 340:
            continue                               # 2 s without the input: two records
        if kind == 'spoilt-values' and rng.random() < 0.03:
            what = rng.integers(3)
            if what == 0:
                set_stamp(msg, 0)                  # never stamped
            elif what == 1 and topic == '/fcs/surfaces':
                msg.name = ['rudder']              # no elevator in this message
            elif what == 2 and topic == '/air_data':
                msg.vector.y = float('nan')
        if kind == 'reordered' and i in (imu[40], imu[41]):
            a, b = msgs[imu[40]], msgs[imu[41]]
            set_stamp(msg, (b if i == imu[40] else a)[0])
        if kind == 'restart' and i >= len(msgs) // 2:
            set_stamp(msg, stamp - 30 * 10**9)     # the clock restarted 30 s back
        if kind == 'late' and topic == '/air_data':
            if i == air:
                stamp += 3 * 10**9                 # logged 3 s (more than wait) late
            elif air < i < air + 4 * 16:
                continue                           # and the topic silent meanwhile
        out.append((stamp, topic, msg))
    return sorted(out, key=lambda m: m[0]) if kind == 'late' else out


KINDS = ['clean', 'drops', 'input-gap', 'spoilt-values', 'reordered', 'restart', 'late']


@pytest.mark.parametrize('mode', ['nearest', 'linear'], ids=['nearest', 'linear'])
@pytest.mark.parametrize('kind', KINDS, ids=KINDS)
def test_bag_read_equals_the_reference_reader(tmp_path, monkeypatch, kind, mode):
    import modelerr_ros.core.sampler as sampler_module
    streamed = []
    stream = sampler_module._sample_stream
    monkeypatch.setattr(sampler_module, '_sample_stream',
                        lambda *a: streamed.append(1) or stream(*a))
    model = f16_model()
    rec, _ = simulate(duration=60.0, seed=5, model=model)
    params = load_params_file(SIGNALS)
    specs = signal_specs(model, params)
    settings = sampler_settings(model, params)
    if mode == 'linear':
        settings = SamplerSettings(dt=settings.dt, tolerance=settings.tolerance, mode='linear',
                                   max_gap=settings.max_gap, wait=settings.wait)
    rng = np.random.default_rng(11)
    msgs = spoil(list(record_messages(rec, specs, 10**12)), kind, rng)
    bag = tmp_path / kind
    write_bag(bag, iter(msgs))
    records, report = read_bag(model, bag, specs, settings, skip_bad_stamps=True)
    want, counts = reference_read(model, bag, specs, settings)
    assert {k: v for k, v in report.counts.items() if k != 'undecodable'} == counts
    assert len(records) == len(want) == (2 if kind in ('input-gap', 'restart') else 1)
    for got, (t, u, y) in zip(records, want):
        # bit for bit, NaN where the same outputs are missing
        assert got.time.tobytes() == t.tobytes()
        assert got.u.tobytes() == u.tobytes()
        assert got.y.tobytes() == y.tobytes()
    if kind == 'spoilt-values':
        assert counts['no_stamp'] and counts['field_missing'] and counts['non_finite']
    if kind == 'reordered':
        assert counts['out_of_order'] == 1
    if kind == 'restart':
        assert counts['time_reset'] == 1
    if kind == 'late':
        assert counts['late'] == 1
    # a late value, or one far back in time (a restart), is left to the message-by-message
    # sampler, everything else is vectorised
    assert streamed == ([1] if kind in ('late', 'restart') else [])
    assert report.messages == len(msgs)
