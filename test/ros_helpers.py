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
Helpers for multi-process tests over real DDS: node processes, a listener node, services.

Every test module gets its own ROS_DOMAIN_ID (from the pid) and discovery stays on this host.
"""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
from typing import Any, Callable

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'
# the shipped params files of each node: the shared signals, then the node's own (whose
# model_file is the F-16 with its observer)
SHIPPED_EST_CFG = (CONFIG / 'signals.yaml', CONFIG / 'estimator.yaml')
SHIPPED_RMI_CFG = (CONFIG / 'signals.yaml', CONFIG / 'rmi.yaml')
# what most node tests run: the shipped files with the open-loop F-16 model, since the
# observer's predictor masks the first ~86 s of every record (its settling) and their flights
# are 150 s or shorter; a test's own params file after these can name another model
OPEN_LOOP = REPO / 'test' / 'open_loop.yaml'
EST_CFG = (*SHIPPED_EST_CFG, OPEN_LOOP)
RMI_CFG = (*SHIPPED_RMI_CFG, OPEN_LOOP)


def domain_id(offset: int = 0) -> int:
    """Pick this test run's domain: 20..99 (ids above 101 can collide with ephemeral ports)."""
    return 20 + (os.getpid() + offset) % 80


def ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


class Proc:
    """A node or tool started as a separate process (the same venv's python)."""

    def __init__(self, args: list[str], log: Path, domain: int) -> None:
        self.log_path = log
        self._fh = open(log, 'w')
        env = ros_env(domain)
        env['XDG_STATE_HOME'] = str(log.parent / 'state')   # a node's default estimate file
        self.p = subprocess.Popen([sys.executable, *args], stdout=self._fh,
                                  stderr=subprocess.STDOUT, env=env, cwd=str(log.parent))

    def log(self) -> str:
        if not self._fh.closed:
            self._fh.flush()
        return self.log_path.read_text()

    def wait(self, timeout: float) -> int:
        return self.p.wait(timeout=timeout)

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(timeout=10)
        self._fh.close()

    def kill(self) -> None:
        self.p.kill()
        self.p.wait(timeout=10)
        self._fh.close()


def start_node(module: str, tmp: Path, name: str, domain: int, params: list[str],
               overrides: dict[str, Any] | None = None, remaps: list[str] = ()) -> Proc:
    """Start a node process; ``remaps`` e.g. ``['__ns:=/f16', '__node:=other']``."""
    args = ['-m', f'modelerr_ros.nodes.{module}', '--ros-args']
    for p in params:
        args += ['--params-file', str(p)]
    for k, v in (overrides or {}).items():
        args += ['-p', f'{k}:={v}']
    for r in remaps:
        args += ['-r', r]
    return Proc(args, tmp / f'{name}.log', domain)


def play(tmp: Path, csv: Path, domain: int, start: float, rate: float = 50.0, wait: int = 2,
         signals: Path = CONFIG / 'signals.yaml', timeout: float = 120.0,
         model: str | None = None) -> str:
    proc = Proc(['-m', 'modelerr_ros.cli', 'publish', str(csv), '--signals', str(signals),
                 '--rate', str(rate), '--start', str(start), '--wait', str(wait), '--quiet',
                 *(['--model', model] if model else [])],
                tmp / f'play_{csv.stem}_{int(start)}.log', domain)
    rc = proc.wait(timeout)
    out = proc.log()
    proc.stop()
    assert rc == 0, out
    return out


def modelerr(*args: str, cwd: Path) -> str:
    r = subprocess.run([sys.executable, '-m', 'modelerr_ros.cli', *args], cwd=cwd,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout


class Listener:
    """An rclpy node in the test process collecting messages; spins in a thread."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(f'test_listener_{os.getpid()}', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.lock = threading.Lock()
        self.msgs: dict[str, list] = {}
        self.errors: list[str] = []   # what spinning raised (reported by a timed-out wait)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        # an exception while the context is alive must not end the spinning: a listener that
        # stopped receiving would fail every later wait of the module with a misleading reason
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception as exc:  # noqa: BLE001 - kept and reported, or the shutdown
                if not self.context.ok():
                    break
                self.errors.append(repr(exc))

    def subscribe(self, cls: type, topic: str, qos) -> None:
        self.msgs.setdefault(topic, [])

        def cb(msg, topic=topic):
            with self.lock:
                self.msgs[topic].append((time.monotonic(), msg))
        self.node.create_subscription(cls, topic, cb, qos)

    def get(self, topic: str) -> list:
        with self.lock:
            return [m for _, m in self.msgs.get(topic, [])]

    def wait_for(self, pred: Callable[[], Any], timeout: float, what: str) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            v = pred()
            if v:
                return v
            time.sleep(0.05)
        extra = f" (the listener's spinning raised: {self.errors[-3:]})" if self.errors else ''
        raise AssertionError(f'timed out after {timeout} s waiting for {what}{extra}')

    def status(self, node_name: str) -> dict[str, str] | None:
        """Return the key/values of the last /diagnostics status for ``node_name`` (a prefix)."""
        for msg in reversed(self.get('/diagnostics')):
            for st in msg.status:
                if st.name.startswith(node_name + ':'):
                    return {kv.key: kv.value for kv in st.values} | {
                        '_level': st.level[0] if isinstance(st.level, bytes) else st.level,
                        '_message': st.message}
        return None

    def statuses(self, node_name: str) -> list[dict[str, str]]:
        out = []
        for msg in self.get('/diagnostics'):
            for st in msg.status:
                if st.name.startswith(node_name + ':'):
                    out.append({kv.key: kv.value for kv in st.values} | {
                        '_level': st.level[0] if isinstance(st.level, bytes) else st.level,
                        '_message': st.message})
        return out

    def call_trigger(self, service: str, timeout: float = 10.0, data: bool | None = None):
        """Call a std_srvs/Trigger service (or SetBool with ``data``)."""
        from std_srvs.srv import SetBool, Trigger

        srv = Trigger if data is None else SetBool
        cli = self.node.create_client(srv, service)
        assert cli.wait_for_service(timeout_sec=timeout), f'service {service} not available'
        req = srv.Request() if data is None else SetBool.Request(data=data)
        # Fast DDS can drop a response when the server has not yet matched this client's
        # response reader ("failed to send response (timeout)" in the server's log), although
        # wait_for_service saw the request topic: the request is sent again (these services
        # are idempotent: freeze/unfreeze, reset, solve_now queues a solve)
        deadline = time.monotonic() + timeout
        while True:
            fut = cli.call_async(req)
            retry = min(deadline, time.monotonic() + 3.0)
            while not fut.done() and time.monotonic() < retry:
                time.sleep(0.02)
            if fut.done() or time.monotonic() >= deadline:
                break
            cli.remove_pending_request(fut)
        assert fut.done(), f'no response from {service}'
        return fut.result()

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=5)


def write_params(path: Path, sections: dict[str, dict[str, Any]]) -> Path:
    """Write a params file: ``{'estimator': {...}, '/**': {...}}`` -> YAML (values as given)."""
    import yaml

    path.write_text(yaml.safe_dump({node: {'ros__parameters': vals}
                                    for node, vals in sections.items()}, sort_keys=False))
    return path


def publish_latched(listener: Listener, cls: type, topic: str, msg: Any, subscribers: int = 1,
                    timeout: float = 20.0) -> Any:
    """Publish ``msg`` on a latched topic once ``subscribers`` subscriptions have matched."""
    from modelerr_ros.nodes.common import latched

    pub = listener.node.create_publisher(cls, topic, latched())
    listener.wait_for(lambda: pub.get_subscription_count() >= subscribers, timeout,
                      f'{subscribers} subscriber(s) on {topic}')
    pub.publish(msg)
    return pub


def set_parameters(listener: Listener, node: str, values: dict[str, Any],
                   timeout: float = 10.0) -> list:
    """Call ``/<node>/set_parameters`` through rclpy's AsyncParameterClient; return the results."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(listener.node, node)
    assert client.wait_for_services(timeout_sec=timeout), f'no parameter services of {node}'
    fut = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    listener.wait_for(fut.done, timeout, f'set_parameters on {node}')
    return list(fut.result().results)


def get_parameters(listener: Listener, node: str, names: list[str],
                   timeout: float = 10.0) -> dict[str, Any]:
    """Call ``/<node>/get_parameters``: name -> value."""
    from rclpy.parameter import parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(listener.node, node)
    assert client.wait_for_services(timeout_sec=timeout), f'no parameter services of {node}'
    fut = client.get_parameters(names)
    listener.wait_for(fut.done, timeout, f'get_parameters on {node}')
    return {n: parameter_value_to_python(v) for n, v in zip(names, fut.result().values)}


# the nodes' output topics a test can listen to: name -> (message type, latched)
NODE_TOPICS = {'estimate': ('std_msgs.msg', 'String', True),
               'tolerances': ('std_msgs.msg', 'Float64MultiArray', True),
               'alarm': ('std_msgs.msg', 'Bool', True),
               'diagnosis': ('std_msgs.msg', 'String', True),
               'accepted_diagnosis': ('std_msgs.msg', 'String', True),
               'intervals': ('sensor_msgs.msg', 'JointState', False)}


def node_listener(domain: int, *topics: str, namespaces: tuple[str, ...] = ('',)) -> Listener:
    """
    Start a :class:`Listener` on some of the nodes' ``modelerr/...`` outputs and /diagnostics.

    Latched outputs get the nodes' transient_local QoS, the intervals a deep volatile queue.
    """
    import importlib

    from diagnostic_msgs.msg import DiagnosticArray

    from modelerr_ros.nodes.common import latched, stream_qos

    lis = Listener(domain)
    for ns in namespaces:
        for name in topics:
            module, cls, is_latched = NODE_TOPICS[name]
            lis.subscribe(getattr(importlib.import_module(module), cls),
                          f'{ns}/modelerr/{name}', latched() if is_latched else stream_qos(20000))
    lis.subscribe(DiagnosticArray, '/diagnostics', stream_qos(1000))
    return lis
