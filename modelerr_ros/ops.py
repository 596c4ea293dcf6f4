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
Operate the running nodes without ros2cli: their status and their services.

``modelerr status`` shows the latest /diagnostics status of every modelerr node (the key/value
pairs the nodes publish) as a table; ``modelerr call`` calls one of the estimator's services
(``solve_now``, ``freeze``, ``unfreeze``, ``reset``). Both use rclpy and the environment's
ROS_DOMAIN_ID, as the nodes do.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Callable, TextIO

from .core.errors import UsageError

HARDWARE_ID = 'modelerr_ros'
LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
SERVICES = {'solve_now': ('Trigger', None), 'reset': ('Trigger', None),
            'freeze': ('SetBool', True), 'unfreeze': ('SetBool', False)}


class _Session:
    """An rclpy context and node of its own, spun in the calling thread."""

    def __init__(self, name: str) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, args=[])
        self.node = rclpy.create_node(name, context=self.context,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(0.1, left))
        return True

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _level(raw: Any) -> int:
    return raw[0] if isinstance(raw, (bytes, bytearray)) else int(raw)


def status_table(statuses: dict[str, Any]) -> str:
    """
    Format the latest status of each node as one table: a row per key, a column per node.

    Parameters
    ----------
    statuses : dict
        Status name -> diagnostic_msgs/DiagnosticStatus.

    Returns
    -------
    str

    """
    names = sorted(statuses)
    rows: list[list[str]] = [['level'] + [LEVELS.get(_level(statuses[n].level), '?')
                                          for n in names],
                             ['message'] + [statuses[n].message for n in names]]
    keys: list[str] = []
    for n in names:
        for kv in statuses[n].values:
            if kv.key not in keys:
                keys.append(kv.key)
    for k in keys:
        row = [k]
        for n in names:
            row.append(next((kv.value for kv in statuses[n].values if kv.key == k), ''))
        rows.append(row)
    head = [''] + [n.split(':')[0] for n in names]
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
    widths = [min(w, 60) for w in widths]

    def line(cells: list[str]) -> str:
        return '  '.join(c[:w].ljust(w) for c, w in zip(cells, widths)).rstrip()
    return '\n'.join([line(head), line(['-' * w for w in widths])] + [line(r) for r in rows])


STABLE_S = 2.0   # the publishers of /diagnostics unchanged this long: discovery is complete


class _GraphSettled:
    """
    Tell when every publisher of a topic is discovered and has been heard from.

    True once the set of publishing nodes has not changed for :data:`STABLE_S` and each of
    them has sent a status whose name starts with its name (``f16/estimator: ...``), as the
    modelerr nodes and diagnostic_updater name theirs. Discovery over DDS is gradual: the
    first status to arrive is one node's, the others' publishers may not be matched yet.
    """

    def __init__(self, node: Any, topic: str, heard: set[str]) -> None:
        self.node, self.topic, self.heard = node, topic, heard
        self.pubs: frozenset[str] = frozenset()
        self.since = time.monotonic()

    def __call__(self) -> bool:
        pubs = frozenset(f'{i.node_namespace.rstrip("/")}/{i.node_name}'.lstrip('/')
                         for i in self.node.get_publishers_info_by_topic(self.topic))
        now = time.monotonic()
        if pubs != self.pubs:
            self.pubs, self.since = pubs, now
            return False
        if now - self.since < STABLE_S:
            return False
        return all(any(h.startswith(f'{p}:') for h in self.heard) for p in pubs)


def status(once: bool = False, timeout: float = 10.0, period: float = 1.0,
           out: TextIO = sys.stdout) -> int:
    """
    Print the modelerr nodes' /diagnostics as a table; refresh until Ctrl-C unless ``once``.

    Parameters
    ----------
    once : bool
        Print one table and return: once every publisher of /diagnostics is discovered and
        heard from (or ``timeout`` is over), not at the first node's status.
    timeout : float
        Seconds to wait for the first status before giving up (exit 2); with ``once`` also
        the longest wait for the other nodes.
    period : float
        Seconds between refreshes.
    out : file
        Where to print.

    Returns
    -------
    int
        0, or 2 when no modelerr node published a status within ``timeout``.

    """
    from diagnostic_msgs.msg import DiagnosticArray

    # local like the ROS messages: nodes.common imports rclpy at its top
    from .nodes.common import DIAGNOSTICS_TOPIC, stream_qos

    latest: dict[str, Any] = {}
    heard: set[str] = set()   # every status name on the topic, modelerr's or not

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            heard.add(st.name)
            if st.hardware_id == HARDWARE_ID:
                latest[st.name] = st
    session = _Session('modelerr_status')
    try:
        start = time.monotonic()
        session.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diag,
                                         stream_qos(100))
        if not session.spin_until(lambda: bool(latest), timeout):
            raise UsageError(f'no modelerr node published on {DIAGNOSTICS_TOPIC} within '
                             f'{timeout:g} s: are the nodes running, with the same '
                             'ROS_DOMAIN_ID as this shell?')
        if once:   # the first status is one node's: wait for the others to be discovered
            session.spin_until(_GraphSettled(session.node, DIAGNOSTICS_TOPIC, heard),
                               max(0.0, timeout - (time.monotonic() - start)))
        tty = out.isatty()
        while True:
            text = status_table(latest)
            if tty and not once:
                out.write('\x1b[2J\x1b[H')  # clear the screen, cursor home
            out.write(text + '\n')
            out.flush()
            if once:
                return 0
            if not tty:
                out.write('\n')
            session.spin_until(lambda: False, period)
    except KeyboardInterrupt:
        return 0
    finally:
        session.close()


def call(service: str, node: str = 'estimator', timeout: float = 10.0,
         out: TextIO = sys.stdout) -> int:
    """
    Call one of the estimator's services and print its answer.

    Parameters
    ----------
    service : {'solve_now', 'freeze', 'unfreeze', 'reset'}
        ``freeze`` and ``unfreeze`` call ``~/freeze`` with true and false.
    node : str
        The node's name, with its namespace if any (``/f16/estimator``).
    timeout : float
        Seconds to wait for the service and for the answer.
    out : file
        Where to print.

    Returns
    -------
    int
        0 when the node answered success, 1 when it answered failure.

    """
    from std_srvs.srv import SetBool, Trigger

    if service not in SERVICES:
        raise UsageError(f'service {service!r} is unknown: use one of {", ".join(SERVICES)}')
    kind, data = SERVICES[service]
    srv = Trigger if kind == 'Trigger' else SetBool
    name = f'{node.rstrip("/")}/{"freeze" if data is not None else service}'
    if not name.startswith('/'):
        name = '/' + name
    session = _Session('modelerr_call')
    try:
        client = session.node.create_client(srv, name)
        if not session.spin_until(client.service_is_ready, timeout):
            raise UsageError(f'service {name} is not available after {timeout:g} s: is the '
                             'estimator running, under that name and namespace, with the same '
                             'ROS_DOMAIN_ID as this shell?')
        req = srv.Request() if data is None else SetBool.Request(data=data)
        fut = client.call_async(req)
        if not session.spin_until(fut.done, timeout):
            raise UsageError(f'{name} did not answer within {timeout:g} s')
        resp = fut.result()
        out.write(f'{name}: {"success" if resp.success else "failed"}: {resp.message}\n')
        return 0 if resp.success else 1
    finally:
        session.close()
