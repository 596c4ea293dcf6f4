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
The online estimator node: learn the model's errors from the input and output topics.

Subscriptions feed the grid sampler and the streaming estimator (bounded work per message);
a worker thread solves (correction + LP) on a snapshot of the samples every ``solve_period_s``
of node time, so callbacks never wait for a solve. Each estimate is published on latched topics
and written atomically to ``estimate_file``, after the new samples are appended to the samples
file beside it (``<name>.samples.bin``), so a restart with ``resume`` loses nothing learned
before the last write.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
import fcntl
import os
from pathlib import Path
import tempfile
import threading
import time
from typing import Any, Iterable

from diagnostic_msgs.msg import DiagnosticArray
from msg_adapters import encode
from rclpy.node import Node
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from . import common
from .estimator_core import (  # noqa: F401 - learned_in, solvable, the levels: also here
    CoreSettings, ERROR, EstimatorCore, learned_in, Note, OK, solvable, SolveJob, WARN)
from ..core.errors import UsageError
from ..core.estimate import Estimate
from ..core.lp import METHODS as LP_METHODS
from ..core.samplelog import log_path
from ..core.solver import EstimateOptions
from ..core.stream import samples_path

MODES = ('adaptive', 'learn_then_monitor')
CORRECTIONS = ('model', 'on', 'off')


@dataclass(frozen=True)
class EstimatorConfig:
    """The estimator's parameters, read once at startup."""

    model_file: str
    estimate_file: str
    resume: bool
    solve_period_s: float
    mode: str
    learn_duration_s: float
    min_samples: int
    correction: str
    lp_method: str
    window: int
    pause_on_alarm: bool
    alarm_hold_s: float
    alarm_topic: str
    inputs: common.InputConfig
    time_folds: int = 0
    false_alarm_risk: float = 0.05

    def options(self) -> EstimateOptions:
        corr = {'model': None, 'on': True, 'off': False}[self.correction]
        return EstimateOptions(correction=corr, lp_method=self.lp_method,
                               window=self.window or None,
                               false_alarm_risk=self.false_alarm_risk)


def read_config(params: common.Parameters) -> EstimatorConfig:
    """
    Declare the estimator's parameters and read them once.

    ``solve_period_s``, ``min_samples``, ``pause_on_alarm``, ``alarm_hold_s`` and
    ``diagnostics_period_s`` can change at run time; the others are read-only.
    """
    d = params.declare
    cfg = EstimatorConfig(
        model_file=d('model_file', '', 'model YAML file or package://modelerr_ros/config/'
                     '<name> (empty: the built-in open-loop F-16; the shipped configs name its '
                     'observer model)'),
        estimate_file=d('estimate_file', common.default_estimate_file(getattr(params, 'node',
                                                                              None)),
                        'estimate JSON written after every solve and at a stop (samples beside '
                        'it as .samples.bin, appended); default: <namespace>/<node>.json under '
                        '$XDG_STATE_HOME/modelerr_ros (~/.local/state/modelerr_ros), one file '
                        'per node; empty: no file'),
        resume=d('resume', False, 'start from estimate_file and its samples: publish the '
                 'estimate at once and keep its rows'),
        solve_period_s=d('solve_period_s', 120.0, 'seconds of node time between solves (a '
                         'solve needs new samples)', runtime=True, lo=0.01, hi=1e9),
        mode=d('mode', 'adaptive', 'adaptive (keep learning, solve every solve_period_s) or '
               'learn_then_monitor (learn for learn_duration_s of data, solve once, freeze)',
               choices=MODES),
        learn_duration_s=d('learn_duration_s', 300.0, 'seconds of data to learn from in '
                           'learn_then_monitor mode', lo=0.0, hi=1e9),
        min_samples=d('min_samples', 10, 'learned samples needed before a solve', runtime=True,
                      lo=1, hi=1_000_000_000),
        correction=d('correction', 'model', 'constant correction: model (as the model file '
                     'says), on or off', choices=CORRECTIONS),
        lp_method=d('lp_method', 'generation', 'tolerance LP method', choices=LP_METHODS),
        window=d('window', 0, 'rapid-sensitivity window in samples (0: default)', lo=0,
                 hi=1_000_000),
        pause_on_alarm=d('pause_on_alarm', True, 'stop learning while the RMI node reports an '
                         'alarm', runtime=True),
        alarm_hold_s=d('alarm_hold_s', 30.0, 'seconds of data after an alarm clears before '
                       'learning resumes', runtime=True, lo=0.0, hi=1e9),
        alarm_topic=d('alarm_topic', common.ALARM_TOPIC, 'the RMI alarm (std_msgs/Bool)'),
        inputs=common.read_input_config(params, 'they give no rows'),
        time_folds=d('time_folds', 0, 'stretches in time each solve leaves out in turn to set '
                     "the live estimate's margin for false_alarm_risk (0: off, margin 1 or the "
                     "resumed estimate's; at least 2 otherwise; an observer model only)", lo=0,
                     hi=1000),
        false_alarm_risk=d('false_alarm_risk', 0.05, 'the probability of a false alarm per '
                           'stretch (time_folds) or record the margins are set for: the '
                           "intervals' with time_folds, the window test's with a learned "
                           'disturbance', lo=1e-9, hi=1.0 - 1e-9),
    )
    if cfg.time_folds == 1:
        raise UsageError('time_folds 1: give 0 (off) or at least 2 stretches to leave out')
    if cfg.resume and not cfg.estimate_file:
        raise UsageError('resume is true but estimate_file is empty: name the file to resume')
    return cfg


class EstimatorNode(Node):
    """Learn tolerances and the constant correction online."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('estimator', **kwargs)
        self.params = common.Parameters(self)
        self.cfg = read_config(self.params)
        self.model, self.router = common.model_and_router(self.params, self.cfg.model_file)
        self._check_time_folds()
        inputs = self.cfg.inputs
        self.core = EstimatorCore(
            self.model, self.cfg.options(), core_settings(self.cfg),
            record_warmup=lambda s, fresh: inputs.record_warmup(self.model, s, fresh),
            warmup=inputs.warmup(self.model))
        self.sampler = self.router.sampler
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._create_publishers()

        self._lock_fd: int | None = None
        self.exit_code = 0           # non-zero: the stop could not write what the node held
        self._open_state()
        self._create_interfaces()
        self.params.install(self.apply_parameters)
        topics = ', '.join(f'{t} ({c.__name__})' for t, c in self.router.types.items())
        self.get_logger().info(f'model {self.model.name!r}, mode {self.cfg.mode}, solving every '
                               f'{self.cfg.solve_period_s:g} s; listening on {topics}')
        self._worker = threading.Thread(target=self._work, name='modelerr-solver', daemon=True)
        self._worker.start()

    def _check_time_folds(self) -> None:
        """Refuse ``time_folds`` without an observer model, or with a learned process noise."""
        if self.cfg.time_folds and self.model.observer is None:
            raise UsageError(f'time_folds {self.cfg.time_folds} needs an observer model (a '
                             'stretch cut mid-flight starts from an unknown state): set '
                             'model_file to one with an observer, or time_folds 0')
        if self.cfg.time_folds and self.model.observer.learn:
            raise UsageError(f'time_folds {self.cfg.time_folds} is not available with '
                             'process_noise: learn yet: set time_folds 0')

    def _create_publishers(self) -> None:
        """Create the latched estimate, tolerances and model publishers, and /diagnostics."""
        self.pub_estimate = self.create_publisher(String, common.ESTIMATE_TOPIC,
                                                  common.latched())
        self.pub_tol = self.create_publisher(Float64MultiArray, common.TOLERANCES_TOPIC,
                                             common.latched())
        self.pub_model = {k: self.create_publisher(Float64MultiArray,
                                                   f'{common.MODEL_TOPIC}/{k}', common.latched())
                          for k in 'ABCD'}
        self.pub_diag = self.create_publisher(DiagnosticArray, common.DIAGNOSTICS_TOPIC, 10)

    def _open_state(self) -> None:
        """
        Lock the estimate file, then resume from it or keep the previous files aside.

        A resume that fails leaves no lock behind.
        """
        if self.cfg.estimate_file:
            check_state_files(self.cfg.estimate_file)
            self._lock_fd, stale = lock_state(self.cfg.estimate_file)
            if stale:
                self.get_logger().info(f'took over the lock of a stopped estimator ({stale})')
        if self.cfg.resume:
            try:
                notes, est = self.core.resume()
            except BaseException:
                unlock_state(self.cfg.estimate_file, self._lock_fd)   # no stale lock left
                self._lock_fd = None
                raise
            self._say(notes)
            if est is not None:
                self.publish_estimate(est)
        elif self.cfg.estimate_file:
            for old, new in rotate_state(self.cfg.estimate_file):
                self.get_logger().info(f'resume is false: the previous {old.name} is kept as '
                                       f'{new.name}')

    def _create_interfaces(self) -> None:
        """Subscribe to the signals, the alarm and accepted diagnoses; services and timers."""
        self.subs = common.subscribe_signals(self, self.router, self.cfg.inputs.qos(),
                                             self.on_message)
        # always followed, so pause_on_alarm can be switched on at run time
        self.create_subscription(Bool, self.cfg.alarm_topic, self.on_alarm, common.latched())
        # a diagnosis the RMI node accepted: learn the damaged aircraft afresh from then on
        self.create_subscription(String, common.ACCEPTED_TOPIC, self.on_accepted,
                                 common.latched())
        self.create_service(SetBool, '~/freeze', self.on_freeze)
        self.create_service(Trigger, '~/reset', self.on_reset)
        self.create_service(Trigger, '~/solve_now', self.on_solve_now)
        self._solve_timer = self.create_timer(self.cfg.solve_period_s, self.request_solve)
        self._diag_timer = self.create_timer(self.cfg.inputs.diagnostics_period_s,
                                             self.publish_diagnostics)

    def _say(self, notes: Iterable[Note | None], log: Any = None) -> None:
        """
        Log the core's lines (``log``: the node's logger unless given).

        One call a level: rclpy refuses another severity from the same line.
        """
        log = self.get_logger() if log is None else log
        for note in notes:
            if note is None:
                continue
            if note.level == 'error':
                log.error(note.text)
            elif note.level == 'warning':
                log.warning(note.text)
            else:
                log.info(note.text)

    # ------------------------------------------------------------------ parameters
    def apply_parameters(self, changes: dict[str, Any]) -> str | None:
        """Apply accepted run-time parameters: a new config, timers re-created."""
        old, new = self.cfg, common.replace_config(self.cfg, changes)
        self.cfg = new
        if new.solve_period_s != old.solve_period_s:
            self.destroy_timer(self._solve_timer)
            self._solve_timer = self.create_timer(new.solve_period_s, self.request_solve)
        if new.inputs.diagnostics_period_s != old.inputs.diagnostics_period_s:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = self.create_timer(new.inputs.diagnostics_period_s,
                                                 self.publish_diagnostics)
        # pause_on_alarm switched off: no hold; switched on: an alarm in force pauses at once
        self.core.configure(core_settings(new))
        return None

    # ------------------------------------------------------------------ callbacks
    def on_message(self, topic: str, msg: Any) -> None:
        now = self.get_clock().now().nanoseconds
        samples = self.router.feed(topic, msg, now)
        for s in samples:
            self.ingest(s)

    def ingest(self, s) -> None:
        """Feed one grid sample into the core (see :meth:`EstimatorCore.ingest`)."""
        got = self.core.ingest(s)
        self._say(got.notes)
        if got.rejected:
            self.get_logger().warning(f'sample rejected: {got.rejected}',
                                      throttle_duration_sec=5.0)
        if got.request_solve:
            self.request_solve()

    def on_alarm(self, msg: Bool) -> None:
        self._say([self.core.alarm(bool(msg.data))])

    def on_freeze(self, req: SetBool.Request, resp: SetBool.Response) -> SetBool.Response:
        resp.message = self.core.freeze(bool(req.data))
        resp.success = True
        return resp

    def on_reset(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.message = self.core.reset()
        resp.success = True
        return resp

    def on_accepted(self, msg: String) -> None:
        """Learn afresh after a diagnosis the RMI node accepted (:meth:`EstimatorCore.accept`)."""
        self._say([self.core.accept(msg.data, common.ACCEPTED_TOPIC)])

    def on_solve_now(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        """Queue a solve, or say why none will happen; the outcome goes to /diagnostics."""
        answer = self.core.solve_now()
        if answer.wake:
            self._wake.set()
        resp.success, resp.message = answer.success, answer.message
        return resp

    def request_solve(self) -> None:
        """
        Wake the worker at a timer tick (or the end of learning).

        The worker solves if there is anything new to solve on.
        """
        self._wake.set()

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        while not self._stop.is_set():
            if not self._wake.wait(0.2):
                continue
            self._wake.clear()
            if self._stop.is_set():
                break
            job = self.core.next_job()
            if job is None:
                continue
            try:
                self._solve(job)
            finally:
                self.core.end_job()

    def _solve(self, job: SolveJob) -> None:
        """Solve once on a snapshot: publish, write the files, or report the failure."""
        started = self.get_clock().now().nanoseconds
        t0 = time.perf_counter()
        solved = self.core.solve(job.snap)
        seconds = time.perf_counter() - t0
        log = common.logger(self)
        if solved.restart_warning:
            log.warning(solved.restart_warning, throttle_duration_sec=60.0)
        note = self.core.finish(job, solved, seconds, started,
                                self.get_clock().now().nanoseconds)
        if note is not None:
            self._say([note], log)
            return
        if not self._stop.is_set():
            self.publish_estimate(solved.est)
        self._say([self.core.write_files(job.snap, solved.est)], log)
        release_memory()
        log.info(self.core.solved_line(job, solved.est, seconds))

    def publish_estimate(self, est: Estimate) -> None:
        """Publish the estimate on its latched topics (quietly nothing when the node stops)."""
        try:
            self.pub_estimate.publish(encode.estimate_msg(est))
            self.pub_tol.publish(encode.tolerances_msg(est))
            for k, msg in encode.model_msgs(est).items():
                self.pub_model[k].publish(msg)
        except Exception:  # noqa: BLE001 - the context may go down under Ctrl-C
            if self.context.ok() and not self._stop.is_set():
                raise

    # ------------------------------------------------------------------ status
    def status_values(self) -> dict[str, Any]:
        return self.core.status_values(common.sampler_status(self.sampler, self.router,
                                                             self.params))

    def publish_diagnostics(self) -> None:
        level, text = self.core.summary()
        warnings = common.topic_warnings(self.router)[1]
        if warnings:
            level = max(level, WARN)
            text += '; ' + '; '.join(warnings)
        st = encode.diagnostic_status(common.status_name(self, 'modelerr estimator'), level,
                                      text, self.status_values())
        self.pub_diag.publish(encode.diagnostic_array(self.get_clock().now().nanoseconds, [st]))

    def close(self) -> None:
        """
        Stop the worker and wait for it, then write what the node holds.

        A solve under way finishes and its files are written; nothing is published any more. Then
        every sample received and the last estimate are written, so a restart with ``resume``
        loses nothing.
        """
        self._stop.set()
        self._wake.set()
        if self._worker.is_alive() and self.core.busy:
            common.logger(self).info('stopping: waiting for the solve under way')
        self._worker.join(timeout=120.0)
        if self._worker.is_alive():
            common.logger(self).error('the solve did not end within 120 s: stopping without it '
                                      'and without writing the samples since the last solve')
            self.exit_code = 1
            return
        self.final_write()
        unlock_state(self.cfg.estimate_file, self._lock_fd)
        self._lock_fd = None

    def final_write(self) -> None:
        """
        Write everything at a stop.

        The samples the sampler still holds go into the core, then the samples file and the last
        estimate are written (when ``estimate_file`` is set).
        """
        log = common.logger(self)
        try:
            for s in self.sampler.flush():
                self.ingest(s)
        except Exception as exc:  # noqa: BLE001 - write what there is
            log.error(f'stopping: the last samples were not taken: {type(exc).__name__}: {exc}')
        note = self.core.write_at_stop()
        if note is not None and note.level == 'error':
            self.exit_code = 1
        self._say([note], log)


def core_settings(cfg: EstimatorConfig) -> CoreSettings:
    """Return the settings the learning core reads from the node's config."""
    return CoreSettings(
        mode=cfg.mode, learn_duration_s=cfg.learn_duration_s, min_samples=cfg.min_samples,
        pause_on_alarm=cfg.pause_on_alarm, alarm_hold_s=cfg.alarm_hold_s,
        solve_period_s=cfg.solve_period_s, estimate_file=cfg.estimate_file,
        time_folds=cfg.time_folds, warmup_s=cfg.inputs.warmup_s)


def check_state_files(estimate_file: str) -> None:
    """
    Check at start that the estimate and samples files can be written; raise UsageError if not.

    The folder is made if missing, then a probe file is created in it and removed (write
    permission alone does not tell a read-only file system); an estimate or samples path that
    names a folder or a special file is refused.
    """
    est = Path(estimate_file)
    fix = "make it writable or set estimate_file to another path ('' for no file)"
    for up in (est.parent, *est.parent.parents):
        if up.exists():
            if not up.is_dir():
                raise UsageError(f'estimate_file {estimate_file!r}: {str(up)!r} is a file, not '
                                 "a folder; set estimate_file to another path ('' for no file)")
            break
    try:
        est.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f'estimate_file {estimate_file!r}: cannot make its folder '
                         f'{str(est.parent)!r} ({exc.strerror or exc}); {fix}') from None
    for p in (est, log_path(est)):
        if p.exists() and not p.is_file():
            raise UsageError(f'estimate_file {estimate_file!r}: {str(p)!r} is not a regular '
                             'file (a folder or a special file); set estimate_file to another '
                             "path ('' for no file)")
    try:
        fd, probe = tempfile.mkstemp(prefix=f'.{est.name}.', suffix='.probe', dir=est.parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f'estimate_file {estimate_file!r}: cannot write in its folder '
                         f'{str(est.parent)!r} ({exc.strerror or exc}); {fix}') from None


def lock_path(estimate_file: str | Path) -> Path:
    """Return the lock file of an estimate file's state (``est.json`` -> ``est.json.lock``)."""
    p = Path(estimate_file)
    return p.with_name(p.name + '.lock')


def lock_state(estimate_file: str) -> tuple[int, str]:
    """
    Take the state's lock (a file holding the pid, locked while the node runs).

    Returns the lock's file descriptor and, when the file named an estimator that is gone
    (a stale lock, taken over), its pid; raises UsageError while another process holds it.
    """
    path = lock_path(estimate_file)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise UsageError(f'cannot open the lock file {str(path)!r} ({exc.strerror or exc})'
                             ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = _read_pid(fd)
            os.close(fd)
            raise UsageError(f'another estimator{f" (pid {holder})" if holder else ""} uses '
                             f'{estimate_file!r} (its lock {str(path)!r} is held): stop it, or '
                             'give this one another estimate_file') from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except OSError:
            same = False
        if same:
            break
        os.close(fd)   # the holder removed the file as it stopped: lock the new one
    stale = _read_pid(fd)
    os.ftruncate(fd, 0)
    os.pwrite(fd, f'{os.getpid()}\n'.encode(), 0)
    return fd, (f'pid {stale}' if stale and stale != str(os.getpid()) else '')


def _read_pid(fd: int) -> str:
    try:
        text = os.pread(fd, 32, 0).decode('ascii', 'replace').strip()
    except OSError:
        return ''
    return text if text.isdigit() else ''


def unlock_state(estimate_file: str, fd: int | None) -> None:
    """Remove the lock file and release the lock (at a clean stop)."""
    if fd is None:
        return
    with contextlib.suppress(OSError):
        os.unlink(lock_path(estimate_file))
    os.close(fd)


def rotate_state(estimate_file: str) -> list[tuple[Path, Path]]:
    """
    Keep a previous run's files when the node starts afresh (``resume`` false).

    The estimate, its samples file and an offline ``.samples.npz`` beside it are renamed to the
    first free numbered backup, ``<name>~N.json`` with ``<name>~N.samples.bin`` (a pair
    ``resume`` can start from). Returns the (old, new) paths renamed.
    """
    est = Path(estimate_file)
    files = [p for p in (est, log_path(est), samples_path(est)) if p.exists()]
    if not files:
        return []
    n = 1
    while True:
        backup = est.with_name(f'{est.stem}~{n}{est.suffix}')
        targets = (backup, log_path(backup), samples_path(backup))
        if not any(t.exists() for t in targets):
            break
        n += 1
    pairs = []
    for old, new in zip((est, log_path(est), samples_path(est)), targets):
        if old.exists():
            try:
                os.replace(old, new)
            except OSError as exc:
                raise UsageError(f'resume is false but the previous {str(old)!r} cannot be '
                                 f'kept as {new.name!r} ({exc.strerror or exc}); move it away '
                                 'or set resume to true') from None
            pairs.append((old, new))
    return pairs


def _trimmer():
    try:
        import ctypes

        return ctypes.CDLL('libc.so.6').malloc_trim
    except (OSError, AttributeError):   # not glibc: nothing to do
        return None


_TRIM = _trimmer()


def release_memory() -> None:
    """
    Give the heap a solve freed back to the system (glibc's ``malloc_trim``).

    A solve's working arrays grow with the samples held; glibc keeps freed blocks under its
    (adaptive) mmap threshold in the heap, so without this the resident memory would follow
    the largest solve instead of the samples.
    """
    if _TRIM is not None:
        _TRIM(0)


def main(args=None) -> int:
    return common.run(EstimatorNode, args, help_text=lambda: common.usage(
        'modelerr-estimator', __doc__, read_config))


if __name__ == '__main__':
    raise SystemExit(main())
