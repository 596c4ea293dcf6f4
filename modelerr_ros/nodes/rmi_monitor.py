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
The RMI node: reachable measurement intervals for every sample, and the alarm.

Gets its estimate from ``estimate_file`` and/or the estimator's latched estimate topic. Samples
come from the same signal configuration and sampler as the estimator. Each sample's interval is
published stamped with the sample's instant; the alarm (k consecutive samples outside) goes out
as std_msgs/Bool (latched) and on /diagnostics.

When a new estimate arrives mid-record, the current record is run again from its start with
the new corrected model, so the switch carries no transient and raises no spurious alarm; the
intervals from then on are exactly what ``modelerr monitor`` gives on the record with the new
estimate.

After the first alarm of a record, the node diagnoses it (:func:`modelerr_ros.core.diagnose.
diagnose`, the onset found by its change-point search) every ``DIAGNOSIS_PERIOD_S`` of stamp
time for ``DIAGNOSIS_FOR_S``, on the record's samples up to then, and publishes the diagnosis JSON
(the form of ``modelerr diagnose -o``, times in stamp seconds) on ``modelerr/diagnosis``
(std_msgs/String, latched) and its verdict on /diagnostics.

A diagnosis that isolates entries can be *accepted*: by the ``~/accept_diagnosis`` service
(std_srvs/Trigger, the last diagnosis published) or, with ``rebaseline: auto``, once the same
entries have been isolated for ``rebaseline_after_s`` of stamp time. The monitor then runs on
the damaged model (:func:`modelerr_ros.core.diagnose.apply_diagnosis`: the identified change
applied to the corrected nominal, tolerances kept): the record is re-run from the onset with
it (:func:`modelerr_ros.core.diagnose.replay`), which clears the alarm when the damaged model
explains the data, and a later failure is detected and diagnosed on the damaged model. The
damaged model stays in force for the records that follow; a new estimate (file or topic)
replaces it.

An output whose interval or measurement is not finite (a missing measurement, a predictor that
diverged) is *not monitored*, never inside: counted per output, and on /diagnostics a WARN once
an output has been unmonitored for ``UNMONITORED_WARN_S`` of stamp time, an ERROR after
``UNMONITORED_ERROR_S``.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from msg_adapters import encode
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger

from . import common
from ..core.errors import ModelerrError, UsageError
from ..core.estimate import Estimate
from ..core.rmi import IntervalMonitor, SampleHistory

OK, WARN, ERROR = 0, 1, 2
MAX_K = 1000
MAX_MARGIN = 1000.0
#: seconds (stamp time) an output may go unmonitored before /diagnostics says WARN, then ERROR
UNMONITORED_WARN_S = 2.0
UNMONITORED_ERROR_S = 10.0
#: wall seconds without any sample after which /diagnostics says nothing is monitored (every
#: signal topic stopped: a replay that ended, a dead bus)
STALE_S = 30.0
DIAGNOSIS_TOPIC = 'modelerr/diagnosis'
#: after the first alarm of a record: a diagnosis every this many seconds of stamp time ...
DIAGNOSIS_PERIOD_S = 5.0
#: ... for this long
DIAGNOSIS_FOR_S = 60.0


@dataclass(frozen=True)
class RmiConfig:
    """The RMI node's parameters, read once at startup."""

    model_file: str
    estimate_file: str
    estimate_topic: str
    follow_topic: bool
    k: int
    margin: float
    history_max_samples: int
    inputs: common.InputConfig
    rebaseline: str = 'off'
    rebaseline_after_s: float = 15.0


def read_config(params: common.Parameters) -> RmiConfig:
    """
    Declare the RMI node's parameters and read them once.

    ``k``, ``margin`` and ``diagnostics_period_s`` can change at run time (the current record
    is re-run with them); the others are read-only.
    """
    d = params.declare
    cfg = RmiConfig(
        model_file=d('model_file', '', 'nominal model YAML or package://modelerr_ros/config/'
                     '<name> (names the signals; empty: the built-in open-loop F-16; the '
                     'shipped configs name its observer model)'),
        estimate_file=d('estimate_file', '', 'estimate JSON to load at startup (empty: wait '
                        'for estimate_topic)'),
        estimate_topic=d('estimate_topic', common.ESTIMATE_TOPIC, 'latched estimate topic of '
                         'the estimator (std_msgs/String JSON)'),
        follow_topic=d('follow_topic', True, 'switch to every new estimate published on '
                       'estimate_topic'),
        k=d('k', 3, 'alarm persistence: consecutive samples outside', runtime=True, lo=1,
            hi=MAX_K),
        margin=d('margin', 0.0, "factor on the tolerances (0: the estimate's own margin)",
                 runtime=True, lo=0.0, hi=MAX_MARGIN),
        history_max_samples=d('history_max_samples', 200000, 'samples of the current record '
                              'kept to re-run it when the estimate, k or margin changes', lo=0,
                              hi=1_000_000_000),
        inputs=common.read_input_config(params, 'no intervals during the warm-up'),
        rebaseline=d('rebaseline', 'off', 'off: a diagnosis is accepted only through the '
                     '~/accept_diagnosis service; auto: also once the same entries have been '
                     'isolated for rebaseline_after_s (then the monitor runs on the damaged '
                     'model)', runtime=True, choices=('off', 'auto')),
        rebaseline_after_s=d('rebaseline_after_s', 15.0, 'seconds of stamp time the same '
                             'entries must stay isolated before rebaseline: auto accepts the '
                             'diagnosis', runtime=True, lo=0.0, hi=3600.0),
    )
    if not cfg.estimate_file and not cfg.follow_topic:
        raise UsageError('no estimate source: set estimate_file or follow_topic')
    return cfg


class RmiMonitorNode(Node):
    """Intervals and alarms from the latest estimate."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rmi_monitor', **kwargs)
        self.params = common.Parameters(self)
        self.cfg = read_config(self.params)
        self.model, self.router = common.model_and_router(self.params, self.cfg.model_file)
        self.sampler = self.router.sampler
        self.names = encode.interval_names(self.model.outputs)
        self.source_estimate: Estimate | None = None   # as received
        self.estimate: Estimate | None = None          # with the margin in force
        self.monitor: IntervalMonitor | None = None
        # the current record, for a re-run (arrays: 8 bytes a number, not a list of arrays)
        self.history = SampleHistory(self.model.r, self.model.m)
        self.history_full = False
        self._record_id: int | None = None
        self.samples = 0
        self.last_sample_wall: float | None = None   # time.monotonic() of the last sample
        self.published = 0
        self.unmonitored = 0
        self.switches = 0
        self.reruns = 0
        self.rejected_estimates = 0
        self.alarm = False
        self.alarm_since_ns: int | None = None
        self.outside = np.zeros(self.model.m, dtype=bool)
        self.not_monitored = np.zeros(self.model.m, dtype=int)   # samples, per output
        self.unmonitored_since: list[int | None] = [None] * self.model.m   # first stamp
        self.unmonitored_logged = np.zeros(self.model.m, dtype=bool)
        self.last_stamp_ns = 0
        self.alarms = 0
        self.warmup = self.cfg.inputs.warmup(self.model)   # of the current record
        self.mid_flight = False   # the current record started mid-flight: restart margin
        self.record_starts = 0
        self.warming = 0
        self.diag_alarm_ns: int | None = None    # first alarm of the record: diagnoses from it
        self.diag_next = 1                       # the next diagnosis is at alarm + this x period
        self.diagnoses = 0
        self.diagnoses_failed = 0
        self.diagnosis_text = ''
        self.last_diagnosis = None               # the last published, not yet accepted
        self.accepted: list = []                 # diagnoses accepted in the current record
        self.accepted_text = ''                  # the damaged model's changes, in words
        self.rebaselines = 0
        self._stable: tuple | None = None        # (isolated entries, first stamp ns) for auto

        self.pub_iv = self.create_publisher(JointState, common.INTERVALS_TOPIC,
                                            common.stream_qos(self.cfg.inputs.qos_depth))
        self.pub_alarm = self.create_publisher(Bool, common.ALARM_TOPIC, common.latched())
        self.pub_diag = self.create_publisher(DiagnosticArray, common.DIAGNOSTICS_TOPIC, 10)
        self.pub_diagnosis = self.create_publisher(String, DIAGNOSIS_TOPIC, common.latched())
        self.pub_accepted = self.create_publisher(String, common.ACCEPTED_TOPIC,
                                                  common.latched())
        self.pub_alarm.publish(Bool(data=False))
        self.create_service(Trigger, '~/accept_diagnosis', self.on_accept_diagnosis)
        if self.cfg.estimate_file:
            try:
                self.set_estimate(Estimate.load(self.cfg.estimate_file), 'file')
            except ModelerrError as exc:
                raise UsageError(f'estimate_file {self.cfg.estimate_file!r}: {exc}') from None
        if self.cfg.follow_topic:
            self.create_subscription(String, self.cfg.estimate_topic, self.on_estimate,
                                     common.latched())
        self.subs = common.subscribe_signals(self, self.router, self.cfg.inputs.qos(),
                                             self.on_message)
        self._diag_timer = self.create_timer(self.cfg.inputs.diagnostics_period_s,
                                             self.publish_diagnostics)
        self.params.install(self.apply_parameters)
        self.get_logger().info(
            f'k = {self.cfg.k}; estimate: '
            f'{"from " + self.cfg.estimate_file if self.estimate else "waiting for topic"}')

    # ------------------------------------------------------------------ parameters
    def apply_parameters(self, changes: dict[str, Any]) -> str | None:
        """
        Apply accepted run-time parameters.

        A new k or margin re-runs the current record (as a new estimate does), so the intervals
        are those of the new setting throughout.
        """
        old, new = self.cfg, common.replace_config(self.cfg, changes)
        self.cfg = new
        if new.inputs.diagnostics_period_s != old.inputs.diagnostics_period_s:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = self.create_timer(new.inputs.diagnostics_period_s,
                                                 self.publish_diagnostics)
        if (new.k, new.margin) != (old.k, old.margin) and self.source_estimate is not None:
            self.estimate = self._with_margin(self.source_estimate)
            self.reruns += 1
            self._rerun()
            self.get_logger().info(f'k = {new.k}, margin {self.estimate.margin:g}: re-ran '
                                   f'{len(self.history)} samples')
        return None

    # ------------------------------------------------------------------ estimates
    def _with_margin(self, est: Estimate) -> Estimate:
        return est.with_margin(self.cfg.margin) if self.cfg.margin > 0 else est

    def set_estimate(self, est: Estimate, source: str) -> None:
        """Switch to ``est``: re-run the current record with it (no transient)."""
        m = est.model
        if (list(m.inputs) != list(self.model.inputs)
                or list(m.outputs) != list(self.model.outputs)):
            raise UsageError(f'estimate from {source} is for inputs {list(m.inputs)} and outputs '
                             f'{list(m.outputs)}; the node is configured for '
                             f'{list(self.model.inputs)} and {list(self.model.outputs)}')
        est.check_model(self.model)   # another model's shape, entries, dt or fixed values
        if self.accepted or self.accepted_text:
            self.get_logger().warning(f'new estimate from {source}: the damaged model '
                                      f'({self.accepted_text}) is replaced by it')
            self.accepted, self.accepted_text = [], ''
            self.last_diagnosis, self._stable = None, None
        self.source_estimate = est
        self.estimate = self._with_margin(est)
        self._rerun()
        self.switches += 1
        self.get_logger().info(f'estimate from {source} ({len(est.records)} record(s), margin '
                               f'{self.estimate.margin:g}); re-ran {len(self.history)} '
                               'samples')

    def _rerun(self, monitor: IntervalMonitor | None = None) -> None:
        """
        Build a new monitor over the current record's history; the alarm follows its verdict.

        During a warm-up (or when the initial-state fit fails) there is no monitor yet and the
        alarm state stays as it is. ``monitor``: one already built.
        """
        try:
            self.monitor = self._new_monitor() if monitor is None else monitor
        except ModelerrError as exc:
            self.monitor = None
            self.get_logger().warning(f'initial-state fit: {exc}; waiting')
        if self.monitor is None:
            return
        alarm = self.monitor.alarm
        if alarm != self.alarm:
            self.alarm = alarm
            since = self.monitor.alarm_since
            self.alarm_since_ns = (int(self.history.t[since]) if alarm and since is not None
                                   and since < len(self.history) else None)
            if alarm and self.diag_alarm_ns is None and self.alarm_since_ns is not None:
                self.diag_alarm_ns, self.diag_next = self.alarm_since_ns, 1
            if alarm:
                self.alarms += 1
                self.get_logger().error(
                    f'ALARM (record re-run with the new setting) since '
                    f'{_secs(self.alarm_since_ns)}: {", ".join(self._in_alarm())} outside for '
                    f'{self.cfg.k} samples')
            else:
                self.get_logger().info('alarm cleared (record re-run with the new setting): '
                                       'every output inside its interval')
            self.pub_alarm.publish(Bool(data=self.alarm))
            self.publish_diagnostics()

    def _in_alarm(self) -> list[str]:
        if self.monitor is None:
            return []
        return [o for o, b in zip(self.model.outputs, self.monitor.run >= self.cfg.k) if b]

    def _new_monitor(self, accepted: list | None = None) -> IntervalMonitor | None:
        """
        Build a monitor for the current record, run over its history (no publishing).

        With ``record_start: estimate`` the record's initial state is fitted to its first
        ``warmup`` samples under the estimate's corrected model; before that, no monitor.
        With accepted diagnoses (``accepted``, default those in force) the model switches to
        the damaged one at each onset (:func:`modelerr_ros.core.diagnose.replay`).
        """
        accepted = self.accepted if accepted is None else accepted
        est = self.estimate
        if est is None:
            return None
        x0 = None
        if self.warmup:
            if len(self.history) < self.warmup:
                return None
            from ..core.initial import estimate_x0

            x0 = estimate_x0(est.model, self.history.u[:self.warmup],
                             self.history.y[:self.warmup])
        est = self._record_estimate()
        if accepted:
            from ..core.diagnose import replay

            return replay(est, self._history_record(), accepted, self.cfg.k, x0,
                          blind=self.warmup).monitor
        mon = IntervalMonitor(est, self.cfg.k, x0)
        # (estimate_x0 raises DataError when the warm-up has no finite output: the caller
        # keeps waiting for one)
        nan = np.full(self.model.m, np.nan)
        for i, (u, y) in enumerate(zip(self.history.u, self.history.y)):
            mon.step(u, nan if i < self.warmup else y)   # warm-up outputs: no alarm test
        return mon

    def on_estimate(self, msg: String) -> None:
        """
        Take a new estimate from the topic.

        A rejected one is counted and logged, and the estimate in force (if any) is kept.
        """
        try:
            est = encode.decode_estimate(msg)
            self.set_estimate(est, 'topic')
        except (ModelerrError, ValueError) as exc:
            self.rejected_estimates += 1
            keep = ('keeping the estimate in force' if self.estimate is not None
                    else 'still no estimate')
            self.get_logger().error(f'estimate on {self.cfg.estimate_topic} rejected '
                                    f'({keep}): {str(exc)[:300]}')

    # ------------------------------------------------------------------ samples
    def on_message(self, topic: str, msg: Any) -> None:
        now = self.get_clock().now().nanoseconds
        for s in self.router.feed(topic, msg, now):
            self.step(s)

    def step(self, s) -> None:
        if s.record != self._record_id:
            fresh = self._record_id is None
            self._record_id = s.record
            self.warmup = self.cfg.inputs.record_warmup(self.model, s, fresh)
            self.mid_flight = self.cfg.inputs.starts_mid_flight(s, fresh)
            self.record_starts += 1
            if not fresh:
                self.get_logger().info(
                    f'record starts mid-flight at {s.stamp_ns * 1e-9:.3f} s (after a gap, '
                    'dropped messages or a time reset): '
                    + (f'no intervals for its first {self.warmup} samples (initial-state fit)'
                       if self.warmup else "the observer's settling samples have no alarm "
                       'test'))
            self._bake_accepted()
            self.history.clear()
            self.history_full = False
            self.diag_alarm_ns, self.diag_next = None, 1
            self.monitor = None if self.warmup else self._new_monitor()
        self.samples += 1
        self.last_sample_wall = time.monotonic()
        if len(self.history) < self.cfg.history_max_samples:
            self.history.append(s.stamp_ns, s.u, s.y)
        elif not self.history_full:
            self.history_full = True
            self.get_logger().warning('history_max_samples reached: a new estimate will apply '
                                      'from the start of the kept history')
        if self.monitor is None:
            if self.warmup and len(self.history) >= self.warmup:
                try:
                    self.monitor = self._new_monitor()   # warm-up done: fit x0, catch up
                except ModelerrError as exc:
                    self.get_logger().warning(f'initial-state fit: {exc}; waiting',
                                              throttle_duration_sec=5.0)
            self.unmonitored += 1
            return
        nominal, lower, upper, outside, alarm = self.monitor.step(s.u, s.y)
        self.outside = outside
        self._track_monitored(s.stamp_ns, self.monitor.monitored)
        self.pub_iv.publish(encode.intervals_msg(s.stamp_ns, self.names, lower, nominal, upper,
                                                 s.y))
        self.published += 1
        if alarm != self.alarm:
            self.alarm = alarm
            since = self.alarm_since_ns
            self.alarm_since_ns = s.stamp_ns if alarm else None
            if alarm:
                self.alarms += 1
                self.get_logger().error(f'ALARM at {s.stamp_ns * 1e-9:.3f} s: '
                                        f'{", ".join(self._in_alarm())} outside for '
                                        f'{self.cfg.k} samples')
            else:
                self.get_logger().info(f'alarm cleared at {s.stamp_ns * 1e-9:.3f} s (raised at '
                                       f'{_secs(since)}): every output inside its interval')
            self.pub_alarm.publish(Bool(data=alarm))
            self.publish_diagnostics()
        if alarm and self.diag_alarm_ns is None:
            self.diag_alarm_ns, self.diag_next = s.stamp_ns, 1
        self._maybe_diagnose(s.stamp_ns)

    # ------------------------------------------------------------------ diagnosis
    def _maybe_diagnose(self, stamp_ns: int) -> None:
        """Diagnose the record so far when the next refresh after its first alarm is due."""
        if self.diag_alarm_ns is None or self.estimate is None:
            return
        period = round(DIAGNOSIS_PERIOD_S * 1e9)
        if self.diag_next * period > round(DIAGNOSIS_FOR_S * 1e9):
            return
        if stamp_ns < self.diag_alarm_ns + self.diag_next * period:
            return
        self.diag_next += 1
        from ..core.diagnose import diagnose_after
        from ..core.initial import estimate_x0

        rec = self._history_record()
        est = self._record_estimate()   # as the monitor
        x0 = None
        try:
            if self.warmup:     # as the monitor: the state fitted to the warm-up, its outputs
                x0 = estimate_x0(est.model, rec.u[:self.warmup], rec.y[:self.warmup])
                rec.y[:self.warmup] = np.nan
            # after accepted diagnoses: the record from the last onset, on the damaged model
            d = diagnose_after(est, rec, self.accepted, k=self.cfg.k, x0=x0)
        except (ModelerrError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            self.diagnoses_failed += 1
            self.get_logger().warning(f'diagnosis at {stamp_ns * 1e-9:.3f} s: {exc}')
            return
        self.diagnoses += 1
        self.diagnosis_text = d.verdict
        self.pub_diagnosis.publish(String(data=json.dumps(d.to_dict(), allow_nan=False)))
        self.get_logger().info(f'diagnosis at {stamp_ns * 1e-9:.3f} s (onset '
                               f'{d.onset_s:.3f} s): {d.verdict}')
        self.last_diagnosis = d
        if not d.isolated:
            self._stable = None
        elif self._stable is None or self._stable[0] != d.isolated:
            self._stable = (d.isolated, stamp_ns)
        if (self.cfg.rebaseline == 'auto' and d.kind == 'entry'
                and stamp_ns - self._stable[1]
                >= round(self.cfg.rebaseline_after_s * 1e9)):
            self._accept(d, f'rebaseline: auto, the same entries isolated for '
                            f'{(stamp_ns - self._stable[1]) * 1e-9:.3g} s')
        self.publish_diagnostics()

    def _record_estimate(self) -> Estimate:
        """
        Return the estimate the current record is monitored with.

        A record started mid-flight gets the restart margin: the most such starts needed in
        the training records.
        """
        assert self.estimate is not None
        return self.estimate.for_restart() if self.mid_flight else self.estimate

    def _history_record(self):
        """Return the current record's kept samples as a Record (stamp seconds)."""
        from ..core.records import Record

        return Record(time=np.array(self.history.t, dtype=np.int64) * 1e-9,
                      u=np.array(self.history.u, dtype=float),
                      y=np.array(self.history.y, dtype=float), name='live')

    # ------------------------------------------------------------------ after damage
    def on_accept_diagnosis(self, req: Trigger.Request, resp: Trigger.Response
                            ) -> Trigger.Response:
        """Accept the last diagnosis: monitor on the damaged model from its onset on."""
        d = self.last_diagnosis
        if d is None:
            resp.success = bool(self.accepted)
            resp.message = (f'already accepted: monitoring on the damaged model '
                            f'({self.accepted_text})' if self.accepted else
                            'no diagnosis to accept yet (one is made after an alarm)')
        elif not d.isolated:
            resp.success = False
            resp.message = f'the last diagnosis isolates no entry: {d.verdict}'
        else:
            resp.success, resp.message = self._accept(d, 'service')
        return resp

    def _accept(self, d, how: str) -> tuple[bool, str]:
        """Run the monitor on the damaged model of ``d``; return (success, message)."""
        try:
            monitor = self._new_monitor([*self.accepted, d])
        except (ModelerrError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            self.get_logger().error(f'diagnosis at onset {d.onset_s:.3f} s not accepted: {exc}')
            return False, f'not accepted: {exc}'
        self.accepted.append(d)
        self.rebaselines += 1
        self.pub_accepted.publish(String(data=json.dumps(
            {'accepted': self.rebaselines, 'onset_s': d.onset_s, 'isolated': list(d.isolated),
             'how': how, 'diagnosis': d.to_dict()}, allow_nan=False)))
        words = ', '.join(f'{n} {d.entry(n).healthy:.4g} -> {d.entry(n).value:.4g}'
                          for n in d.isolated)
        self.accepted_text = '; '.join(filter(None, [self.accepted_text, words]))
        self.last_diagnosis, self._stable = None, None
        self.diag_alarm_ns, self.diag_next = None, 1
        self._rerun(monitor)
        if self.monitor is not None and self.monitor.alarm and self.alarm_since_ns is not None:
            self.diag_alarm_ns = self.alarm_since_ns    # still alarming: diagnose on
        text = (f'diagnosis accepted ({how}) at {_secs(self.last_stamp_ns)}: monitoring on the '
                f'damaged model from the onset '
                f'{d.onset_s:.3f} s ({words}); re-ran {len(self.history)} samples, alarm '
                f'{"still raised" if self.alarm else "clear"}')
        self.get_logger().info(text)
        self.publish_diagnostics()
        return True, text

    def _bake_accepted(self) -> None:
        """Make the damaged model of the accepted diagnoses the estimate (a new record)."""
        if not self.accepted or self.source_estimate is None:
            self.accepted = []
            return
        from ..core.diagnose import apply_diagnosis

        est = self.source_estimate
        for d in self.accepted:
            est = apply_diagnosis(est, d)
        self.source_estimate = est
        self.estimate = self._with_margin(est)
        self.accepted, self.last_diagnosis, self._stable = [], None, None

    def _track_monitored(self, stamp_ns: int, monitored: np.ndarray) -> None:
        """Count the outputs not monitored at this sample; log a long stretch once."""
        self.last_stamp_ns = stamp_ns
        self.not_monitored += ~monitored
        for o, ok in enumerate(monitored):
            since = self.unmonitored_since[o]
            name = self.model.outputs[o]
            if ok:
                if since is not None and self.unmonitored_logged[o]:
                    self.get_logger().info(f'{name} monitored again at {stamp_ns * 1e-9:.3f} s '
                                           f'(not monitored since {_secs(since)})')
                self.unmonitored_since[o] = None
                self.unmonitored_logged[o] = False
                continue
            if since is None:
                self.unmonitored_since[o] = since = stamp_ns
            if not self.unmonitored_logged[o] and self._unmonitored_s(o) >= UNMONITORED_WARN_S:
                self.unmonitored_logged[o] = True
                self.get_logger().warning(
                    f'{name} not monitored since {_secs(since)}: no finite interval or '
                    'measurement (a missing or never-published output, or a diverged '
                    'predictor), so no alarm can come from it; see /diagnostics')

    def _unmonitored_s(self, o: int) -> float:
        """Seconds of stamp time output ``o`` has been unmonitored (0 when it is monitored)."""
        since = self.unmonitored_since[o]
        if since is None:
            return 0.0
        # whole nanoseconds, then one division: a stretch of n samples is exactly n dt
        return (self.last_stamp_ns - since + round(self.model.dt * 1e9)) / 1e9

    def _unmonitored_now(self) -> list[tuple[str, float]]:
        return [(name, self._unmonitored_s(o)) for o, name in enumerate(self.model.outputs)
                if self.unmonitored_since[o] is not None]

    # ------------------------------------------------------------------ status
    def publish_diagnostics(self) -> None:
        """Publish the node's /diagnostics status: its counts, the alarm, what it cannot test."""
        vals, outside, unmon = self._status_values()
        level, text = self._status_level(vals, outside, unmon)
        level, text = self._with_blind(level, text)
        warnings = common.topic_warnings(self.router)[1]
        if warnings:
            level = max(level, WARN)
            text += '; ' + '; '.join(warnings)
        st = encode.diagnostic_status(common.status_name(self, 'modelerr rmi'), level, text,
                                      vals)
        self.pub_diag.publish(encode.diagnostic_array(self.get_clock().now().nanoseconds, [st]))

    def _status_values(self) -> tuple[dict[str, Any], list[str], list[tuple[str, float]]]:
        """
        Return the /diagnostics values, the outputs outside and those not monitored.

        The last are (output, seconds not monitored) pairs, as :meth:`_unmonitored_now`.
        """
        vals: dict[str, Any] = {'samples': self.samples, 'intervals_published': self.published,
                                'samples_without_estimate': self.unmonitored,
                                'estimate_switches': self.switches,
                                'setting_reruns': self.reruns,
                                'estimates_rejected': self.rejected_estimates,
                                'alarm_episodes': self.alarms, 'k': self.cfg.k,
                                **common.sampler_status(self.sampler, self.router, self.params)}
        if self.estimate is not None:
            vals['margin'] = self.estimate.margin
            vals['restart_margin'] = self.estimate.restart_margin
            vals['record_mid_flight'] = self.mid_flight
        outside = [o for o, b in zip(self.model.outputs, self.outside) if b]
        vals['outputs_outside'] = ','.join(outside)
        if self.monitor is not None:
            vals['outputs_in_alarm'] = ','.join(self._in_alarm())
        if self.alarm_since_ns is not None:
            vals['alarm_since_ns'] = self.alarm_since_ns
        vals['diagnoses_published'] = self.diagnoses
        vals['diagnoses_failed'] = self.diagnoses_failed
        vals['diagnoses_accepted'] = self.rebaselines
        vals['rebaseline'] = self.cfg.rebaseline
        if self.accepted_text:
            vals['damaged_model'] = self.accepted_text
        if self.diagnosis_text:
            vals['diagnosis'] = self.diagnosis_text
        vals['samples_not_monitored'] = ','.join(
            f'{o}={int(n)}' for o, n in zip(self.model.outputs, self.not_monitored))
        unmon = self._unmonitored_now()
        vals['outputs_not_monitored'] = ','.join(f'{o}={sec:.1f}s' for o, sec in unmon)
        return vals, outside, unmon

    def _status_level(self, vals: dict[str, Any], outside: list[str],
                      unmon: list[tuple[str, float]]) -> tuple[int, str]:
        """Return the status level and text: no estimate, the alarm, outputs not monitored."""
        longest = max((sec for _, sec in unmon), default=0.0)
        unmon_text = (f'{", ".join(o for o, _ in unmon)} not monitored for {longest:.1f} s (no '
                      'finite interval or measurement: no alarm can come from it)')
        if self.estimate is None:
            level, text = WARN, 'no estimate yet: no intervals'
        elif self.alarm:
            level, text = ERROR, (f'ALARM: {vals.get("outputs_in_alarm", "")} outside for '
                                  f'{self.cfg.k}+ samples since {_secs(self.alarm_since_ns)}')
            if unmon:
                text += f'; {unmon_text}'
        elif unmon and longest >= UNMONITORED_WARN_S:
            level = ERROR if longest >= UNMONITORED_ERROR_S else WARN
            text = unmon_text + (f'; {", ".join(outside)} outside' if outside else '')
        elif outside:
            level, text = WARN, f'{", ".join(outside)} outside (not persistent)'
            if unmon:
                text += f'; {unmon_text}'
        elif unmon:
            level, text = OK, f'{unmon_text}; the others inside their intervals'
        else:
            level, text = OK, 'all outputs inside their intervals'
        return level, text

    def _with_blind(self, level: int, text: str) -> tuple[int, str]:
        """Return the status level and text with what the node tests no sample for now."""
        blind = _blind_of(self)
        if blind is not None and self.alarm:
            text += f'; {blind[1]} (the alarm holds)'
        elif blind is not None:
            # nothing is tested now: never "inside", whatever the last tested sample said
            level = max(level, blind[0])
            text = blind[1] + ('' if text == 'all outputs inside their intervals' else
                               f'; {text}')
        return level, text


def _blind_of(node: 'RmiMonitorNode') -> tuple[int, str] | None:
    """
    Return (level, text) when the node tests no sample now, else None.

    No sample yet; every signal topic stopped (``STALE_S`` of wall time); an input topic
    silent (no sample is formed without it: WARN, ERROR after ``UNMONITORED_ERROR_S`` of stamp
    time); the record's warm-up (no intervals yet) or the observer's settling (no outside
    test yet).
    """
    if node.estimate is None:
        return None       # said already: no estimate yet
    if node.last_sample_wall is None:
        return WARN, 'nothing monitored yet: no sample received'
    idle = time.monotonic() - node.last_sample_wall
    if idle >= STALE_S:
        return WARN, (f'nothing monitored: no sample for {idle:.0f} s (every signal topic '
                      'stopped)')
    silent = getattr(node.router, 'silent', None) or {}
    inputs = {t: sec for t, sec in silent.items()
              if any(idx < node.model.r for idx, _ in node.router.topics.get(t, []))}
    if inputs:
        secs = max(inputs.values())
        return (ERROR if secs >= UNMONITORED_ERROR_S else WARN,
                f'nothing monitored: no sample for {secs:.1f} s (input topic '
                f'{", ".join(sorted(inputs))} silent: no sample is formed without it)')
    mon = node.monitor
    if mon is None:
        return WARN, (f'warm-up: no intervals for the first {node.warmup} samples of the '
                      'record (initial-state fit)')
    if not mon.tested:
        left = mon.settling_left * node.model.dt
        return WARN, ('settling: no alarm test yet in this record (the observer settles, '
                      + (f'{left:.1f} s left)' if left > 0 else
                         'then the disturbance scale is learned)'))
    return None


def _secs(stamp_ns: int | None) -> str:
    return 'an unknown time' if stamp_ns is None else f'{stamp_ns * 1e-9:.3f} s'


def main(args=None) -> int:
    return common.run(RmiMonitorNode, args, help_text=lambda: common.usage(
        'modelerr-rmi-monitor', __doc__, read_config))


if __name__ == '__main__':
    raise SystemExit(main())
