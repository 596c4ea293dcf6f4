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
A record (CSV samples) as stamped messages on the configured topics, and a live player.

:func:`record_messages` is the inverse of the sampler for grid-aligned data: every sample
becomes one message per topic stamped ``start_ns + time``, each signal written into its field
(in the field's units: values are divided by the signal's scale). The bag writer uses it too.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Callable, Iterable, Iterator, Sequence

from msg_adapters.fields import import_type, set_stamp

from .core.errors import UsageError
from .core.records import Record


def record_messages(record: Record, specs: Sequence[Any], start_ns: int
                    ) -> Iterator[tuple[int, str, Any]]:
    """Yield ``(stamp_ns, topic, message)`` in time order, inputs' topics first per sample."""
    bound = [s.bind() for s in specs]
    r = record.u.shape[1]
    topics: dict[str, list[tuple[int, Any]]] = {}
    for idx, b in enumerate(bound):
        topics.setdefault(b.spec.topic, []).append((idx, b))
    order = sorted(topics, key=lambda t: min(i for i, _ in topics[t]))
    if start_ns <= 0:
        raise UsageError('the first stamp must be > 0 (a zero stamp means unstamped)')

    for k in range(record.N):
        stamp = int(start_ns) + int(round(float(record.time[k] - record.time[0]) * 1e9))
        for topic in order:
            sigs = topics[topic]
            msg = sigs[0][1].cls()
            set_stamp(msg, stamp)
            for idx, b in sigs:
                v = record.u[k, idx] if idx < r else record.y[k, idx - r]
                if v == v:  # NaN: a missing measurement, not published
                    b.put(msg, float(v))
            yield stamp, topic, msg


def wait_for_subscribers(pubs: dict[str, Any], n: int, timeout: float) -> None:
    """
    Wait until every publisher has ``n`` subscribers, then let discovery settle both ways.

    There is nothing to wait for when ``n`` is 0.
    """
    if n <= 0:
        return
    deadline = time.monotonic() + timeout
    while True:
        missing = [t for t, p in pubs.items() if p.get_subscription_count() < n]
        if not missing:
            break
        if time.monotonic() > deadline:
            raise UsageError(f'no {n} subscriber(s) on {", ".join(missing)} after '
                             f'{timeout:g} s: are the nodes running?')
        time.sleep(0.05)
    time.sleep(0.3)


def publish_paced(pubs: dict[str, Any], items: Iterable[tuple[int, str, Any]], t0_ns: int,
                  rate: float, clock_pub: Any = None,
                  progress: Callable[[int, int], None] | None = None) -> int:
    """
    Publish ``(stamp_ns, topic, message or raw bytes)`` at ``rate`` times real time.

    Time counts from stamp ``t0_ns``; a ``rate`` of 0 publishes as fast as possible. /clock
    follows the stamps when ``clock_pub`` is given. Waits for every publisher's messages to be
    acknowledged and returns the count.
    """
    import rclpy
    from rosgraph_msgs.msg import Clock

    t_wall0 = time.monotonic()
    n, last = 0, 0.0
    for stamp, topic, msg in items:
        if rate > 0:
            delay = t_wall0 + (stamp - t0_ns) * 1e-9 / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        if clock_pub is not None:
            c = Clock()
            c.clock.sec, c.clock.nanosec = divmod(int(stamp), 1_000_000_000)
            clock_pub.publish(c)
        pubs[topic].publish(msg)
        n += 1
        if progress is not None and time.monotonic() - last > 0.5:
            last = time.monotonic()
            progress(stamp, n)
    for p in pubs.values():
        p.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
    return n


def play(record: Record, specs: Sequence[Any], start_ns: int, rate: float,
         wait_subscribers: int = 1, wait_timeout: float = 20.0, clock: bool = False,
         depth: int = 10000, progress: bool = True) -> int:
    """Publish ``record`` at ``rate`` times real time (0: as fast as possible)."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    progress = progress and sys.stdout.isatty()
    rclpy.init()
    node = rclpy.create_node('modelerr_player')
    try:
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        types: dict[str, type] = {}
        for s in specs:
            types.setdefault(s.topic, import_type(s.type))
        pubs = {t: node.create_publisher(c, t, qos) for t, c in types.items()}
        clock_pub = node.create_publisher(Clock, '/clock', 10) if clock else None
        wait_for_subscribers(pubs, wait_subscribers, wait_timeout)

        def show(stamp: int, n: int) -> None:
            print(f'\rplayed {(stamp - start_ns) * 1e-9:8.1f} s, {n} messages', end='',
                  flush=True)
        n = publish_paced(pubs, record_messages(record, specs, start_ns), start_ns, rate,
                          clock_pub, show if progress else None)
        if progress:
            print(f'\rplayed {record.time[-1] - record.time[0]:8.1f} s, {n} messages: done',
                  flush=True)
        return n
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
