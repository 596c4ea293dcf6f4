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
from dataclasses import dataclass, replace
import fcntl
import json
import math
import os
from pathlib import Path
import tempfile
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from msg_adapters import encode
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from . import common
from ..core.errors import DataError, ModelerrError, UsageError
from ..core.estimate import Estimate
from ..core.gate import LearningGate
from ..core.initial import warmup_samples
from ..core.lp import METHODS as LP_METHODS
from ..core.samplelog import log_path, SampleLog
from ..core.solver import corrected_model, EstimateOptions
from ..core.stream import resume_samples, samples_path, StreamingEstimator
from ..core.validate import restart_factor

MODES = ('adaptive', 'learn_then_monitor')
CORRECTIONS = ('model', 'on', 'off')
OK, WARN, ERROR = 0, 1, 2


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
        self.core = StreamingEstimator(
            self.model, self.cfg.options(),
            warmup=self.cfg.inputs.warmup(self.model))
        self.sampler = self.router.sampler
        # the samples file, appended at every solve and at a stop
        self.samples_log = (SampleLog(log_path(self.cfg.estimate_file), self.model)
                            if self.cfg.estimate_file else None)
        self._init_state()
        self._create_publishers()

        self.rebased_s: float | None = None   # onset (stamp s) of the last accepted diagnosis
        self.rebases = 0
        self.rejected_accepted = 0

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

    def _init_state(self) -> None:
        """Set the learning gate, the solve bookkeeping and the worker's events and lock."""
        self._record_id: int | None = None
        self._was_reset = False
        self._margin = 1.0   # the resumed estimate's margin, kept on every re-solve
        self.time_fold_note = ''   # what the last solve's folds in time gave (time_folds)
        self.rejected_core = 0
        # frozen, alarm, hold, learned: one small state machine (events below, under _state
        # where the worker reads it)
        self.gate = LearningGate(
            pause_on_alarm=self.cfg.pause_on_alarm, alarm_hold_s=self.cfg.alarm_hold_s,
            learn_s=(self.cfg.learn_duration_s if self.cfg.mode == 'learn_then_monitor'
                     else None), dt=self.model.dt)
        self.latest: Estimate | None = None
        self.last_solve: dict[str, Any] = {}
        self.last_outcome = 'no solve yet'
        self.solves = 0
        self.last_error = ''
        self.write_error = ''
        self._info_at_solve = -1     # learned samples of the latest estimate
        self._info_at_fail = -1      # learned samples of the last failed solve
        self._generation = 0         # bumped by reset: a solve started before it is dropped
        self._force = False
        self._state = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._busy = False
        self._info_busy = -1         # learned samples of the solve under way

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
                self._resume()
            except BaseException:
                unlock_state(self.cfg.estimate_file, self._lock_fd)   # no stale lock left
                self._lock_fd = None
                raise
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
        self.gate.configure(pause_on_alarm=new.pause_on_alarm, alarm_hold_s=new.alarm_hold_s)
        return None

    # ------------------------------------------------------------------ learning state
    @property
    def learning(self) -> bool:
        """Tell whether samples are learned now (see :class:`LearningGate`)."""
        return self.gate.learning

    def pause_reason(self) -> str:
        """Return why learning is paused ('' when learning)."""
        return self.gate.reason()

    # ------------------------------------------------------------------ callbacks
    def on_message(self, topic: str, msg: Any) -> None:
        now = self.get_clock().now().nanoseconds
        samples = self.router.feed(topic, msg, now)
        for s in samples:
            self.ingest(s)

    def ingest(self, s) -> None:
        """
        Feed one grid sample into the core.

        While not learning its outputs are masked (NaN), so the nominal state goes on but no row
        is added.
        """
        if s.record != self._record_id:
            fresh = self._record_id is None and not self._was_reset
            self._record_id = s.record
            warm = self.cfg.inputs.record_warmup(self.model, s, fresh)
            self.core.new_record(f'live{self.core.record_count}', warmup=warm)
            if not fresh:
                self.get_logger().info(
                    f'record live{self.core.record_count} starts mid-flight at '
                    f'{s.stamp_ns * 1e-9:.3f} s (after a gap, dropped messages or a time '
                    f'reset): ' + (f'initial state fitted to its first {warm} samples' if warm
                                   else "the observer's settling samples give no rows"))
        verdict = self.gate.sample(s.time)
        if verdict.resumed:
            self.get_logger().info(f'no RMI alarm for {self.cfg.alarm_hold_s:g} s of data: '
                                   'learning again')
        learning = verdict.learn
        y = s.y if learning else np.full(self.model.m, np.nan)
        try:
            self.core.ingest(s.time, s.u, y)
        except ModelerrError as exc:
            self.rejected_core += 1
            self.get_logger().warning(f'sample rejected: {exc}', throttle_duration_sec=5.0)
            return
        with self._state:
            over = self.gate.taken(learning)
        if over:
            self.get_logger().info(f'learned {self.cfg.learn_duration_s:g} s of data: '
                                   'final solve, then monitoring only')
            self.request_solve()

    def on_alarm(self, msg: Bool) -> None:
        # learning resumes alarm_hold_s of data after the alarm clears, counted from the next
        # sample (the Bool carries no stamp)
        if self.gate.alarm(bool(msg.data)):
            self.get_logger().warning(
                'RMI alarm: learning paused until the alarm has been clear for '
                f'{self.cfg.alarm_hold_s:g} s of data (see /diagnostics)')

    def on_freeze(self, req: SetBool.Request, resp: SetBool.Response) -> SetBool.Response:
        self.gate.freeze(bool(req.data))
        resp.success = True
        resp.message = 'learning frozen' if self.gate.frozen else (
            'learning unfrozen' + (f' (still paused: {self.pause_reason()})'
                                   if not self.learning else ''))
        return resp

    def _forget(self, outcome: str) -> int:
        """Forget every sample and learn afresh (a solve under way is dropped); return how many."""
        n = self.core.samples
        with self._state:
            self.core.reset()
            self._generation += 1
            self._record_id = None
            self._was_reset = True
            self._info_at_solve = -1
            self._info_at_fail = -1
            self.last_error = ''
            self.gate.reset()
            self.last_outcome = outcome
        return n

    def on_reset(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        if self.samples_log is not None:     # forgotten by the node, never lost on disk
            self.samples_log.keep_aside('.before-reset')
        n = self._forget('reset: no solve since')
        resp.success = True
        kept = (f'; the samples file is kept beside it as {self.samples_log.path.name}'
                '.before-reset at the next write' if self.samples_log is not None else '')
        resp.message = (f'forgot {n} samples (the estimate file is kept until the next '
                        f'solve{kept})')
        return resp

    def on_accepted(self, msg: String) -> None:
        """
        Learn afresh after a diagnosis the RMI node accepted (it monitors the damaged model).

        The samples learned so far are of the healthy aircraft: mixed with the damaged one's they
        would turn the failure into tolerances. They are forgotten (the samples file is kept as
        ``<file>.before-damage``) and learning starts again, as after ``~/reset``. The onset is
        stored with the estimates that follow (``extra.learned_after_onset_s``), so the same
        acceptance (latched, heard again after a restart with resume) is applied once.
        """
        try:
            d = json.loads(msg.data)
            onset = float(d['onset_s'])
            names = [str(n) for n in d['isolated']]
            if not math.isfinite(onset):
                raise ValueError('onset_s is not finite')
        except (ValueError, KeyError, TypeError) as exc:
            self.rejected_accepted += 1
            self.get_logger().error(f'accepted diagnosis on {common.ACCEPTED_TOPIC} not '
                                    f'understood ({str(exc)[:120]}): ignored')
            return
        if self.rebased_s is not None and onset <= self.rebased_s + 1e-9:
            self.get_logger().info(f'accepted diagnosis from {onset:.3f} s: already learning '
                                   'after it')
            return
        if self.samples_log is not None:
            self.samples_log.keep_aside('.before-damage')
        n = self._forget(f'diagnosis accepted ({", ".join(names)} from {onset:.3f} s): '
                         'learning the damaged aircraft afresh, no solve since')
        self.rebased_s = onset
        self.rebases += 1
        kept = (f' (the samples file is kept beside it, {log_path(self.cfg.estimate_file).name}'
                '.before-damage, at the next write)' if self.samples_log is not None else '')
        self.get_logger().warning(f'the RMI node accepted a diagnosis ({", ".join(names)} '
                                  f'changed from {onset:.3f} s): forgot {n} samples of the '
                                  f'healthy aircraft{kept}; learning the damaged one afresh')

    def on_solve_now(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        """Queue a solve, or say why none will happen; the outcome goes to /diagnostics."""
        info = learned_in(self.core.snapshot())
        if self._busy and info == self._info_busy:
            resp.success = True
            resp.message = (f'a solve on these {info} samples is under way; the outcome goes '
                            'to /diagnostics')
            return resp
        with self._state:
            why = self._skip_reason(info, force=True)
            if why is None:
                self._force = True
        if why is not None:
            resp.success, resp.message = False, why
            return resp
        self._wake.set()
        resp.success = True
        resp.message = (f'solve queued on {info} samples'
                        + (' (after the solve in progress)' if self._busy else '')
                        + '; the outcome goes to /diagnostics')
        return resp

    def request_solve(self) -> None:
        """
        Wake the worker at a timer tick (or the end of learning).

        The worker solves if there is anything new to solve on.
        """
        self._wake.set()

    # ------------------------------------------------------------------ worker
    def _skip_reason(self, info: int, force: bool) -> str | None:
        """Return why no solve on ``info`` learned samples now (state lock held), or None."""
        if self.gate.final_done:
            return ('learn_then_monitor: learning is over and the final estimate is published; '
                    '~/reset to learn again')
        if info < self.cfg.min_samples:
            return f'only {info} samples, need {self.cfg.min_samples}'
        if info == self._info_at_fail:
            return (f'the last solve on these {info} samples failed ({self.last_error}); '
                    'waiting for new samples')
        if self.latest is not None and info == self._info_at_solve:
            return f'no new samples since the estimate on {info} samples'
        if self.cfg.mode == 'learn_then_monitor' and not self.gate.learned_out and not force:
            return 'learning (learn_then_monitor solves when learning is over)'
        return None

    def _work(self) -> None:
        while not self._stop.is_set():
            if not self._wake.wait(0.2):
                continue
            self._wake.clear()
            if self._stop.is_set():
                break
            with self._state:
                # read before the snapshot: learning over means the snapshot has all it learned
                final = self.gate.learned_out
            snap = self.core.snapshot()
            info = learned_in(snap)
            with self._state:
                force, self._force = self._force, False
                gen = self._generation
                if final and self.latest is not None and info == self._info_at_solve:
                    self.gate.solved(final=True)   # the estimate in force is the final one
                if self._skip_reason(info, force) is not None:
                    continue
                self._info_busy = info
                self._busy = True
            try:
                self._solve(snap, info, gen, final)
            finally:
                self._busy = False

    def _solve(self, snap, n: int, gen: int, final: bool) -> None:
        """Solve once on a snapshot: publish, write the files, or report the failure."""
        started = self.get_clock().now().nanoseconds
        t0 = time.perf_counter()
        try:
            est = self.core.estimate(solvable(snap))
            est = self._with_restart(est, snap)
            if self.rebased_s is not None:
                est = replace(est, extra={**est.extra, 'learned_after_onset_s': self.rebased_s})
            if self._margin != 1.0:
                # a margin calibrated offline (the resumed estimate's) is kept: it cannot be
                # re-measured live, where there are no held-out flights
                est = est.with_margin(self._margin)
            elif self.cfg.time_folds:
                est = self._time_fold_margin(est, solvable(snap))
            error = ''
        except Exception as exc:  # noqa: BLE001 - keep the node and its rows alive
            est = None
            error = (str(exc) if isinstance(exc, ModelerrError)
                     else f'internal error: {exc!r}')
        seconds = time.perf_counter() - t0
        with self._state:
            if gen != self._generation:
                common.logger(self).info('a solve started before ~/reset finished: dropped')
                return
            if est is None:
                self._info_at_fail = n
                self.last_error = error
                self.last_outcome = f'failed on {n} samples: {error}'
            else:
                self._info_at_solve = n
                self._info_at_fail = -1
                self.last_error = ''
                self.solves += 1
                self.gate.solved(final)
                self.last_solve = {'samples': n, 'seconds': seconds, 'lp_status': est.lp.status,
                                   'started_ns': started,
                                   'stamp_ns': self.get_clock().now().nanoseconds}
                self.last_outcome = (f'estimate from {n} samples in {seconds:.3f} s' +
                                     (' (final)' if final else ''))
                self.latest = est
        log = common.logger(self)
        if est is None:
            log.error(f'solve on {n} learned samples failed: {error} (the estimate in force '
                      'is kept; not retried until new samples arrive)')
            return
        if not self._stop.is_set():
            self.publish_estimate(est)
        if self.cfg.estimate_file:
            try:
                self.samples_log.write(snap)
                est.save(self.cfg.estimate_file)
                self.write_error = ''
            except OSError as exc:
                self.write_error = f'cannot write {self.cfg.estimate_file}: {exc}'
                common.logger(self).error(self.write_error)
        received = sum(s.record.N for s in snap)
        release_memory()
        common.logger(self).info(f'estimate from {n} learned samples ({received} received) in '
                                 f'{1e3 * seconds:.0f} ms, LP {est.lp.status}'
                                 + (': final, now monitoring' if final else '')
                                 + (f'; {self.time_fold_note}' if self.cfg.time_folds else ''))

    def _time_fold_margin(self, est: Estimate, snaps) -> Estimate:
        """Return ``est`` with the margin for ``false_alarm_risk`` from stretches in time."""
        from ..core.errors import DataError
        from ..core.risk import false_alarm_risk
        from ..core.validate import time_fold_scores

        try:
            scores, hours = time_fold_scores(self.model, [s.record for s in snaps],
                                             self.cfg.options(), folds=self.cfg.time_folds)
            risk = false_alarm_risk(scores, self.cfg.false_alarm_risk, hours)
        except DataError as exc:      # too few samples yet: margin 1, no stated risk
            self.time_fold_note = f'no stated risk yet: {exc}'
            return est
        self.time_fold_note = (f'margin {risk.margin:.4g} from {self.cfg.time_folds} stretches '
                               f'in time: false-alarm risk per stretch <= {risk.per_record:.2g}'
                               + (' (EXTRAPOLATED)' if risk.extrapolated else ''))
        return est.with_false_alarm(risk)

    def _with_restart(self, est: Estimate, snap) -> Estimate:
        """``est`` with the margin a start mid-flight needed in the learned records."""
        ic = self.cfg.inputs
        W = warmup_samples(est.model.dt, ic.warmup_s if ic.warmup_s > 0 else 20.0)
        try:
            return restart_factor(est, [s.record for s in solvable(snap)], W)
        except DataError as exc:
            common.logger(self).warning(f'{exc}; a record that starts mid-flight is '
                                        f'monitored with the margin {est.margin:g}',
                                        throttle_duration_sec=60.0)
            return est

    def publish_estimate(self, est: Estimate) -> None:
        """Publish the estimate on its latched topics (quietly nothing when the node stops)."""
        self.latest = est
        try:
            self.pub_estimate.publish(encode.estimate_msg(est))
            self.pub_tol.publish(encode.tolerances_msg(est))
            for k, msg in encode.model_msgs(est).items():
                self.pub_model[k].publish(msg)
        except Exception:  # noqa: BLE001 - the context may go down under Ctrl-C
            if self.context.ok() and not self._stop.is_set():
                raise

    def _restore(self) -> tuple[int, Path] | None:
        """Take the samples beside ``estimate_file`` (the node's log or an offline .npz)."""
        path = self.cfg.estimate_file
        try:
            saved = resume_samples(path, self.model)
        except ModelerrError as exc:
            raise UsageError(f'cannot resume from {path!r}: {exc}') from None
        if saved is None:
            return None
        n = self.core.restore(saved.records)
        if saved.valid is not None:
            # appended to from here; a torn last write is cut off at the next append, a file
            # with damage before intact blocks is kept aside and written anew
            self.samples_log.adopt(self.core.snapshot(), saved.valid, saved.appendable)
            if saved.note:
                self.get_logger().warning(saved.note)
        return n, saved.path

    def _resume(self) -> None:
        path = self.cfg.estimate_file
        est = None
        if not Path(path).exists():
            # stopped before its first solve: the samples only
            got = self._restore()
            if got is not None:
                self.get_logger().info(f'resumed {got[0]} samples from {got[1]} (no estimate '
                                       'yet)')
                return
        try:
            est = Estimate.load(path)
        except ModelerrError as exc:
            # a file it cannot read (NaN, cut short, edited): learn afresh with the samples
            got = self._restore()
            self.get_logger().error(
                f'cannot resume the estimate in {path}: {str(exc)[:300]}; learning afresh '
                'from ' + (f'the {got[0]} resumed samples' if got is not None else 'no samples')
                + ' (the file is replaced at the next solve)')
            return
        try:
            est.check_model(self.model)
        except ModelerrError as exc:
            raise UsageError(f'cannot resume from {path!r}: {exc}') from None
        why = resume_refusal(est)
        if why is not None:
            # an estimate the node could neither publish nor re-solve from: learn afresh,
            # keeping every sample (the file is replaced at the next solve)
            got = self._restore()
            self.get_logger().error(
                f'cannot resume the estimate in {path}: {why}; learning afresh from '
                + (f'the {got[0]} resumed samples' if got is not None else 'no samples')
                + ' (the file is replaced at the next solve)')
            return
        self._margin = float(est.margin) if est.margin > 0 else 1.0
        after = est.extra.get('learned_after_onset_s')
        if isinstance(after, (int, float)) and not isinstance(after, bool) \
                and math.isfinite(after):
            self.rebased_s = float(after)     # learned after an accepted diagnosis
        got = self._restore()
        if got is not None:
            n = got[0]
            # the estimate covers these samples unless a stop wrote more samples after it
            covered = sum(r.samples for r in est.records) == n
            self._info_at_solve = learned_in(self.core.snapshot()) if covered else -1
            # the next solve's correction starts from the resumed one (same result, fewer steps)
            self.core.warm_start(est)
            self.get_logger().info(f'resumed from {path}: {n} samples in '
                                   f'{self.core.record_count} record(s) ({got[1].name})')
        else:
            self.get_logger().warning(f'resumed from {path} without samples (no '
                                      f'{log_path(path).name} or .samples.npz beside it): '
                                      'earlier rows are not kept')
        self.publish_estimate(est)

    # ------------------------------------------------------------------ status
    def status_values(self) -> dict[str, Any]:
        vals: dict[str, Any] = {
            'mode': self.cfg.mode, 'learning': self.learning, 'paused': self.pause_reason(),
            'samples_ingested': self.core.samples,
            'samples_learned': self.gate.learned_samples, 'learning_state': self.gate.state,
            'records': self.core.record_count, 'solves': self.solves, 'solving': self._busy,
            'last_outcome': self.last_outcome, 'solve_period_s': self.cfg.solve_period_s,
            **common.sampler_status(self.sampler, self.router, self.params),
        }
        vals['rejected_core'] = self.rejected_core
        vals['rebases'] = self.rebases
        vals['rejected_accepted_diagnoses'] = self.rejected_accepted
        if self.rebased_s is not None:
            vals['learned_after_onset_s'] = f'{self.rebased_s:.3f}'

        if self.cfg.mode == 'learn_then_monitor':
            vals['final_estimate'] = self.gate.final_done
        if self.last_solve:
            vals['last_solve_samples'] = self.last_solve['samples']
            vals['last_solve_seconds'] = f'{self.last_solve["seconds"]:.4f}'
            vals['last_solve_started_ns'] = self.last_solve['started_ns']
            vals['last_solve_stamp_ns'] = self.last_solve['stamp_ns']
            vals['lp_status'] = self.last_solve['lp_status']
        if self.last_error:
            vals['last_error'] = self.last_error
        if self.write_error:
            vals['write_error'] = self.write_error
        return vals

    def publish_diagnostics(self) -> None:
        if self.last_error:
            level, text = ERROR, (f'last solve failed: {self.last_error} (not retried until '
                                  'new samples arrive)')
        elif self.write_error:
            level, text = ERROR, f'estimate not written: {self.write_error}'
        elif self.gate.final_done:
            level, text = OK, (f'learning over, final estimate from '
                               f'{self.last_solve.get("samples", 0)} samples, monitoring')
        elif not self.learning:
            level, text = WARN, f'learning paused: {self.pause_reason()}'
        elif self.latest is None:
            level, text = WARN, f'learning, no estimate yet ({self.core.samples} samples)'
        else:
            level, text = OK, f'learning, {self.core.samples} samples, {self.solves} solves'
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
        if self._worker.is_alive() and self._busy:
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
        if not self.cfg.estimate_file:
            return
        snap = self.core.snapshot()
        if not snap and self.latest is None and not self.samples_log.path.exists():
            log.info('stopped: no samples to write')
            return
        try:
            self.samples_log.write(snap)
            if self.latest is not None:
                self.latest.save(self.cfg.estimate_file)
        except OSError as exc:
            log.error(f'stopping: cannot write {self.cfg.estimate_file}: {exc}; the samples '
                      'since the last solve are lost')
            self.exit_code = 1
            return
        n = sum(s.record.N for s in snap)
        kept = self.samples_log.kept
        log.info(f'stopped: {n} samples written to {self.samples_log.path}'
                 + (f' (the file before was kept as {kept.name})' if kept is not None else '')
                 + (f', the estimate from {self.last_solve.get("samples", 0)} samples to '
                    f'{self.cfg.estimate_file}' if self.latest is not None else
                    ' (no estimate yet)'))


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


def first_non_finite(value: Any, where: str = '') -> tuple[str, float] | None:
    """Return the path and value of the first non-finite number in a JSON-like value."""
    if isinstance(value, float):
        return None if math.isfinite(value) else (where, value)
    if isinstance(value, dict):
        items = ((f'{where}.{k}' if where else str(k), v) for k, v in value.items())
    elif isinstance(value, (list, tuple)):
        items = ((f'{where}[{i}]', v) for i, v in enumerate(value))
    else:
        return None
    for key, v in items:
        bad = first_non_finite(v, key)
        if bad is not None:
            return bad
    return None


def resume_refusal(est: Estimate) -> str | None:
    """
    Return why a resumed estimate cannot be the node's estimate in force (None: it can).

    Every number it carries must be finite (the node publishes it as JSON, which has no NaN or
    infinity, and a solve writes none), and its correction must leave the model stable (the
    next solve starts from it).
    """
    bad = first_non_finite(est.to_dict())
    if bad is not None:
        return f'{bad[0]} = {bad[1]} is not a finite number'
    try:
        corrected_model(est.model, np.asarray(est.corrections, dtype=float))
    except ModelerrError as exc:
        return str(exc)
    return None


def learned_in(snap) -> int:
    """Count the samples in a snapshot that give rows: some output measured, past the warm-up."""
    return int(sum(np.isfinite(s.record.y[s.warmup:]).any(axis=1).sum() for s in snap))


def solvable(snap) -> list:
    """
    Return the records of a snapshot that a solve can use: some sample past the warm-up.

    A record that ended (a gap, dropped messages) just as its warm-up was complete holds only
    the samples its initial state was fitted to: no rows, and the solver refuses a record with
    nothing past its warm-up. Left in, it would fail every later solve; its samples stay in the
    samples file.
    """
    return [s for s in snap if s.record.N > s.warmup]


def main(args=None) -> int:
    return common.run(EstimatorNode, args, help_text=lambda: common.usage(
        'modelerr-estimator', __doc__, read_config))


if __name__ == '__main__':
    raise SystemExit(main())
