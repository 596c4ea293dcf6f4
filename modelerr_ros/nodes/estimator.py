"""The online estimator node: learn the model's errors from the input and output topics.

Subscriptions feed the grid sampler and the streaming estimator (bounded work per message);
a worker thread solves (correction + LP) on a snapshot of the rows every ``solve_period_s`` of
node time, so callbacks never wait for a solve. Each estimate is published on latched topics
and written atomically to ``estimate_file`` (plus the samples beside it, so a restart with
``resume`` loses nothing learned before the last write).
"""

from __future__ import annotations

from dataclasses import dataclass
import threading
import time
from typing import Any

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger
from diagnostic_msgs.msg import DiagnosticArray

from msg_adapters import encode
from ..core.errors import ModelerrError, UsageError
from ..core.estimate import Estimate
from ..core.solver import EstimateOptions
from ..core.stream import StreamingEstimator, load_samples, samples_path, save_samples
from . import common

MODES = ('adaptive', 'learn_then_monitor')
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

    def options(self) -> EstimateOptions:
        corr = {'model': None, 'on': True, 'off': False}[self.correction]
        return EstimateOptions(correction=corr, lp_method=self.lp_method,
                               window=self.window or None)


def read_config(node: Node) -> EstimatorConfig:
    d = common.declare
    cfg = EstimatorConfig(
        model_file=d(node, 'model_file', '', 'model YAML file (empty: the shipped F-16 model)'),
        estimate_file=d(node, 'estimate_file', '', 'estimate JSON written after every solve '
                        '(samples beside it as .samples.npz); empty: no file'),
        resume=d(node, 'resume', False, 'start from estimate_file and its samples: publish the '
                 'estimate at once and keep its rows'),
        solve_period_s=float(d(node, 'solve_period_s', 120.0, 'seconds of node time between '
                               'solves', dynamic=True)),
        mode=d(node, 'mode', 'adaptive', 'adaptive (keep learning) or learn_then_monitor '
               '(learn for learn_duration_s of data, solve, then freeze)'),
        learn_duration_s=float(d(node, 'learn_duration_s', 300.0, 'seconds of data to learn '
                                 'from in learn_then_monitor mode', dynamic=True)),
        min_samples=int(d(node, 'min_samples', 10, 'samples needed before the first solve')),
        correction=d(node, 'correction', 'model', 'constant correction: model (as the model '
                     'file says), on or off'),
        lp_method=d(node, 'lp_method', 'generation', 'LP: generation, full or heuristic'),
        window=int(d(node, 'window', 0, 'rapid-sensitivity window in samples (0: default)')),
        pause_on_alarm=d(node, 'pause_on_alarm', True, 'stop learning while the RMI node '
                         'reports an alarm'),
        alarm_hold_s=float(d(node, 'alarm_hold_s', 30.0, 'seconds of data after an alarm '
                             'clears before learning resumes', dynamic=True)),
        alarm_topic=d(node, 'alarm_topic', common.ALARM_TOPIC, 'the RMI alarm (std_msgs/Bool)'),
        inputs=common.read_input_config(node, 'they give no rows'),
    )
    if cfg.mode not in MODES:
        raise UsageError(f'mode {cfg.mode!r} is unknown: use one of {MODES}')
    if cfg.correction not in ('model', 'on', 'off'):
        raise UsageError(f'correction {cfg.correction!r} is unknown: use model, on or off')
    if not cfg.solve_period_s > 0:
        raise UsageError(f'solve_period_s = {cfg.solve_period_s} must be > 0')
    if cfg.resume and not cfg.estimate_file:
        raise UsageError('resume is true but estimate_file is empty: name the file to resume')
    return cfg


class EstimatorNode(Node):
    """Learn tolerances and the constant correction online."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('estimator', **kwargs)
        self.cfg = read_config(self)
        self.model, self.router = common.model_and_router(self, self.cfg.model_file)
        self.core = StreamingEstimator(
            self.model, self.cfg.options(),
            warmup=self.cfg.inputs.warmup(self.model))
        self.sampler = self.router.sampler
        self._record_id: int | None = None
        self.rejected_core = 0
        self.frozen = False
        self.alarm = False
        self.learned_out = False
        self.learned_samples = 0
        self.latest: Estimate | None = None
        self.last_solve: dict[str, Any] = {}
        self.solves = 0
        self.last_error = ''
        self._rows_at_solve = -1
        self._hold_from: float | None = None

        self.pub_estimate = self.create_publisher(String, common.ESTIMATE_TOPIC,
                                                  common.latched())
        self.pub_tol = self.create_publisher(Float64MultiArray, common.TOLERANCES_TOPIC,
                                             common.latched())
        self.pub_model = {k: self.create_publisher(Float64MultiArray,
                                                   f'{common.MODEL_TOPIC}/{k}', common.latched())
                          for k in 'ABCD'}
        self.pub_diag = self.create_publisher(DiagnosticArray, common.DIAGNOSTICS_TOPIC, 10)

        if self.cfg.resume:
            self._resume()
        self.subs = common.subscribe_signals(self, self.router, self.cfg.inputs.qos(),
                                             self.on_message)
        if self.cfg.pause_on_alarm:
            self.create_subscription(Bool, self.cfg.alarm_topic, self.on_alarm, common.latched())
        self.create_service(SetBool, '~/freeze', self.on_freeze)
        self.create_service(Trigger, '~/reset', self.on_reset)
        self.create_service(Trigger, '~/solve_now', self.on_solve_now)
        self.create_timer(self.cfg.solve_period_s, self.request_solve)
        self.create_timer(self.cfg.inputs.diagnostics_period_s, self.publish_diagnostics)

        self._wake = threading.Event()
        self._stop = threading.Event()
        self._busy = False
        self._worker = threading.Thread(target=self._work, name='modelerr-solver', daemon=True)
        self._worker.start()
        topics = ', '.join(f'{t} ({c.__name__})' for t, c in self.router.types.items())
        self.get_logger().info(f'model {self.model.name!r}, mode {self.cfg.mode}, solving every '
                               f'{self.cfg.solve_period_s:g} s; listening on {topics}')

    # ------------------------------------------------------------------ learning state
    @property
    def _holding(self) -> bool:
        return self._hold_from is not None and not self.alarm

    @property
    def learning(self) -> bool:
        return not (self.frozen or self.alarm or self.learned_out or self._holding)

    def pause_reason(self) -> str:
        reasons = []
        if self.frozen:
            reasons.append('frozen by service')
        if self.alarm:
            reasons.append('RMI alarm (damage is not learned)')
        elif self._holding:
            reasons.append(f'RMI alarm cleared less than {self.cfg.alarm_hold_s:g} s ago')
        if self.learned_out:
            reasons.append(f'learned {self.cfg.learn_duration_s:g} s, now monitoring')
        return '; '.join(reasons)

    # ------------------------------------------------------------------ callbacks
    def on_message(self, topic: str, msg: Any) -> None:
        now = self.get_clock().now().nanoseconds
        samples = self.router.feed(topic, msg, now)
        for s in samples:
            self.ingest(s)

    def ingest(self, s) -> None:
        """One grid sample into the core; while not learning its outputs are masked (NaN),
        so the nominal state goes on but no row is added."""
        if s.record != self._record_id:
            self._record_id = s.record
            self.core.new_record(f'live{self.core.record_count}')
        if self._hold_from is not None:
            if self._hold_from < 0:
                self._hold_from = s.time
            if s.time - self._hold_from >= self.cfg.alarm_hold_s:
                self._hold_from = None
                if self.learning:
                    self.get_logger().info(f'no RMI alarm for {self.cfg.alarm_hold_s:g} s of '
                                           'data: learning again')
        learning = self.learning
        y = s.y if learning else np.full(self.model.m, np.nan)
        try:
            self.core.ingest(s.time, s.u, y)
        except ModelerrError as exc:
            self.rejected_core += 1
            self.get_logger().warning(f'sample rejected: {exc}', throttle_duration_sec=5.0)
            return
        if learning:
            self.learned_samples += 1
        if self.cfg.mode == 'learn_then_monitor' and not self.learned_out:
            if self.learned_samples * self.model.dt >= self.cfg.learn_duration_s - 1e-9:
                self.learned_out = True
                self.get_logger().info(f'learned {self.cfg.learn_duration_s:g} s of data: '
                                       'final solve, then monitoring only')
                self.request_solve()

    def on_alarm(self, msg: Bool) -> None:
        if bool(msg.data) != self.alarm:
            was_learning = self.learning
            self.alarm = bool(msg.data)
            # learning resumes alarm_hold_s of data after the alarm clears (-1: from next sample)
            self._hold_from = None if self.alarm else -1.0
            if self.alarm and was_learning:
                self.get_logger().warning(
                    'RMI alarm: learning paused until the alarm has been clear for '
                    f'{self.cfg.alarm_hold_s:g} s of data (see /diagnostics)')

    def on_freeze(self, req: SetBool.Request, resp: SetBool.Response) -> SetBool.Response:
        self.frozen = bool(req.data)
        resp.success = True
        resp.message = 'learning frozen' if self.frozen else (
            'learning unfrozen' + (f' (still paused: {self.pause_reason()})'
                                   if not self.learning else ''))
        return resp

    def on_reset(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        n = self.core.samples
        self.core.reset()
        self._record_id = None
        self._rows_at_solve = -1
        self.learned_samples = 0
        self.learned_out = False
        resp.success = True
        resp.message = f'forgot {n} samples (the estimate file is kept until the next solve)'
        return resp

    def on_solve_now(self, req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        n = self.core.samples
        if n < self.cfg.min_samples:
            resp.success = False
            resp.message = f'only {n} samples, need {self.cfg.min_samples}'
            return resp
        self.request_solve(force=True)
        resp.success = True
        resp.message = f'solving on {n} samples'
        return resp

    def request_solve(self, force: bool = False) -> None:
        if force:
            self._rows_at_solve = -1
        self._wake.set()

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        while not self._stop.is_set():
            if not self._wake.wait(0.2):
                continue
            self._wake.clear()
            if self._stop.is_set():
                break
            snap = self.core.snapshot()
            n = sum(s.record.N for s in snap)
            if n < self.cfg.min_samples or (n == self._rows_at_solve and self.latest):
                continue
            self._busy = True
            try:
                self._solve(snap, n)
            finally:
                self._busy = False

    def _solve(self, snap, n: int) -> None:
        """One solve on a snapshot: publish, write the files, or report the failure."""
        t0 = time.perf_counter()
        try:
            est = self.core.estimate(snap)
        except Exception as exc:  # noqa: BLE001 - keep the node and its rows alive
            self.last_error = (str(exc) if isinstance(exc, ModelerrError)
                               else f'internal error: {exc!r}')
            self.get_logger().error(f'solve on {n} samples failed: {self.last_error}')
            return
        seconds = time.perf_counter() - t0
        self._rows_at_solve = n
        self.last_error = ''
        self.solves += 1
        self.last_solve = {'samples': n, 'seconds': seconds, 'lp_status': est.lp.status,
                           'stamp_ns': self.get_clock().now().nanoseconds}
        self.publish_estimate(est)
        if self.cfg.estimate_file:
            try:
                save_samples(samples_path(self.cfg.estimate_file), snap, self.model)
                est.save(self.cfg.estimate_file)
            except OSError as exc:
                self.last_error = f'cannot write {self.cfg.estimate_file}: {exc}'
                self.get_logger().error(self.last_error)
        self.get_logger().info(f'estimate from {n} samples in {1e3 * seconds:.0f} ms, LP '
                               f'{est.lp.status}')

    def publish_estimate(self, est: Estimate) -> None:
        self.latest = est
        self.pub_estimate.publish(encode.estimate_msg(est))
        self.pub_tol.publish(encode.tolerances_msg(est))
        for k, msg in encode.model_msgs(est).items():
            self.pub_model[k].publish(msg)

    def _resume(self) -> None:
        path = self.cfg.estimate_file
        try:
            est = Estimate.load(path)
            est.check_model(self.model)
        except ModelerrError as exc:
            raise UsageError(f'cannot resume from {path!r}: {exc}') from None
        spath = samples_path(path)
        if spath.exists():
            n = self.core.restore(load_samples(spath, self.model))
            self._rows_at_solve = n
            self.get_logger().info(f'resumed from {path}: {n} samples in '
                                   f'{self.core.record_count} record(s)')
        else:
            self.get_logger().warning(f'resumed from {path} without samples ({spath} missing): '
                                      'earlier rows are not kept')
        self.publish_estimate(est)

    # ------------------------------------------------------------------ status
    def status_values(self) -> dict[str, Any]:
        vals: dict[str, Any] = {
            'mode': self.cfg.mode, 'learning': self.learning, 'paused': self.pause_reason(),
            'samples_ingested': self.core.samples, 'samples_learned': self.learned_samples,
            'records': self.core.record_count, 'solves': self.solves, 'solving': self._busy,
            **common.sampler_status(self.sampler),
        }
        vals['rejected_core'] = self.rejected_core
        if self.last_solve:
            vals['last_solve_samples'] = self.last_solve['samples']
            vals['last_solve_seconds'] = f'{self.last_solve["seconds"]:.4f}'
            vals['last_solve_stamp_ns'] = self.last_solve['stamp_ns']
            vals['lp_status'] = self.last_solve['lp_status']
        if self.last_error:
            vals['last_error'] = self.last_error
        return vals

    def publish_diagnostics(self) -> None:
        if self.last_error:
            level, text = ERROR, f'last solve failed: {self.last_error}'
        elif not self.learning:
            level, text = WARN, f'learning paused: {self.pause_reason()}'
        elif self.latest is None:
            level, text = WARN, f'learning, no estimate yet ({self.core.samples} samples)'
        else:
            level, text = OK, f'learning, {self.core.samples} samples, {self.solves} solves'
        st = encode.diagnostic_status(f'{self.get_name()}: modelerr estimator', level, text,
                                      self.status_values())
        self.pub_diag.publish(encode.diagnostic_array(self.get_clock().now().nanoseconds, [st]))

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._worker.join(timeout=30.0)


def main(args=None) -> int:
    return common.run(EstimatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
