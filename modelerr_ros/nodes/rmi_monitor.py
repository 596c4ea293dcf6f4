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

The monitoring logic (the record, the monitor, the alarm, diagnoses and their acceptance) is
:class:`modelerr_ros.nodes.rmi_core.RmiCore`, which has no ROS in it; this node holds the
parameters, subscriptions, publishers, service and timers, feeds the core each sample and
publishes what it returns.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from msg_adapters import encode
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger

from . import common
from .rmi_core import (AlarmChange, CoreSettings, DIAGNOSIS_FOR_S, DIAGNOSIS_PERIOD_S, ERROR,
                       Intervals, LogLine, OK, Outcome, Publication, RmiCore, secs, STALE_S,
                       StatusDue, UNMONITORED_ERROR_S, UNMONITORED_WARN_S, WARN)
from ..core.errors import ModelerrError, UsageError
from ..core.estimate import Estimate

MAX_K = 1000
MAX_MARGIN = 1000.0
DIAGNOSIS_TOPIC = 'modelerr/diagnosis'
#: the monitoring constants live with the logic, in rmi_core; named here as before
__all__ = ['DIAGNOSIS_FOR_S', 'DIAGNOSIS_PERIOD_S', 'DIAGNOSIS_TOPIC', 'ERROR', 'MAX_K',
           'MAX_MARGIN', 'OK', 'RmiConfig', 'RmiMonitorNode', 'STALE_S', 'UNMONITORED_ERROR_S',
           'UNMONITORED_WARN_S', 'WARN', 'main', 'read_config']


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


def core_settings(cfg: RmiConfig) -> CoreSettings:
    """Return the settings of the node's :class:`~modelerr_ros.nodes.rmi_core.RmiCore`."""
    return CoreSettings(k=cfg.k, margin=cfg.margin, history_max_samples=cfg.history_max_samples,
                        rebaseline=cfg.rebaseline, rebaseline_after_s=cfg.rebaseline_after_s)


class RmiMonitorNode(Node):
    """
    Intervals and alarms from the latest estimate.

    The monitoring itself is :class:`~modelerr_ros.nodes.rmi_core.RmiCore` (``self.core``);
    the node feeds it samples and estimates and publishes, logs and answers what it returns.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('rmi_monitor', **kwargs)
        self.params = common.Parameters(self)
        self.cfg = read_config(self.params)
        self.model, self.router = common.model_and_router(self.params, self.cfg.model_file)
        self.sampler = self.router.sampler
        self.names = encode.interval_names(self.model.outputs)
        inputs = self.cfg.inputs
        self.core = RmiCore(self.model, core_settings(self.cfg), self._record_start,
                            inputs.warmup(self.model))
        self.rejected_estimates = 0

        self.pub_iv = self.create_publisher(JointState, common.INTERVALS_TOPIC,
                                            common.stream_qos(inputs.qos_depth))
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
        self.subs = common.subscribe_signals(self, self.router, inputs.qos(), self.on_message)
        self._diag_timer = self.create_timer(inputs.diagnostics_period_s,
                                             self.publish_diagnostics)
        self.params.install(self.apply_parameters)
        self.get_logger().info(
            f'k = {self.cfg.k}; estimate: '
            f'{"from " + self.cfg.estimate_file if self.core.estimate else "waiting for topic"}')

    def _record_start(self, sample: Any, fresh: bool) -> tuple[int, bool]:
        """Return the warm-up and whether it starts mid-flight of the record ``sample`` starts."""
        inputs = self.cfg.inputs
        return (inputs.record_warmup(self.model, sample, fresh),
                inputs.starts_mid_flight(sample, fresh))

    # ------------------------------------------------------------------ the core's outcomes
    def _apply(self, out: Outcome) -> None:
        """Publish and log what the core asked for, in its order."""
        for e in out.events:
            if isinstance(e, LogLine):
                self._log(e)
            elif isinstance(e, Intervals):
                self.pub_iv.publish(encode.intervals_msg(e.stamp_ns, self.names, e.lower,
                                                         e.nominal, e.upper, e.y))
            elif isinstance(e, AlarmChange):
                self.pub_alarm.publish(Bool(data=e.alarm))
            elif isinstance(e, StatusDue):
                self.publish_diagnostics()
            elif isinstance(e, Publication):
                pub = self.pub_diagnosis if e.topic == 'diagnosis' else self.pub_accepted
                pub.publish(String(data=json.dumps(e.data, allow_nan=False)))

    def _log(self, line: LogLine) -> None:
        """Log ``line`` (one call site a level: rclpy keys a logging call by its site)."""
        log = self.get_logger()
        if line.throttle_s is not None:
            log.warning(line.text, throttle_duration_sec=line.throttle_s)
        elif line.level == 'error':
            log.error(line.text)
        elif line.level == 'warning':
            log.warning(line.text)
        else:
            log.info(line.text)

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
        self._apply(self.core.configure(core_settings(new)))
        return None

    # ------------------------------------------------------------------ estimates
    def set_estimate(self, est: Estimate, source: str) -> None:
        """Switch to ``est``: re-run the current record with it (no transient)."""
        self._apply(self.core.set_estimate(est, source))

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
            keep = ('keeping the estimate in force' if self.core.estimate is not None
                    else 'still no estimate')
            self.get_logger().error(f'estimate on {self.cfg.estimate_topic} rejected '
                                    f'({keep}): {str(exc)[:300]}')

    # ------------------------------------------------------------------ samples
    def on_message(self, topic: str, msg: Any) -> None:
        now = self.get_clock().now().nanoseconds
        for s in self.router.feed(topic, msg, now):
            self.step(s)

    def step(self, s: Any) -> None:
        """Monitor the sample ``s``: publish its intervals, the alarm and any diagnosis."""
        self._apply(self.core.step(s, time.monotonic()))

    # ------------------------------------------------------------------ after damage
    def on_accept_diagnosis(self, req: Trigger.Request, resp: Trigger.Response
                            ) -> Trigger.Response:
        """Accept the last diagnosis: monitor on the damaged model from its onset on."""
        resp.success, resp.message, out = self.core.accept_last()
        self._apply(out)
        return resp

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

        The last are (output, seconds not monitored) pairs, as
        :meth:`~modelerr_ros.nodes.rmi_core.RmiCore.unmonitored_now`.
        """
        c = self.core
        vals: dict[str, Any] = {'samples': c.samples, 'intervals_published': c.published,
                                'samples_without_estimate': c.unmonitored,
                                'estimate_switches': c.switches,
                                'setting_reruns': c.reruns,
                                'estimates_rejected': self.rejected_estimates,
                                'alarm_episodes': c.alarms, 'k': self.cfg.k,
                                **common.sampler_status(self.sampler, self.router, self.params)}
        if c.estimate is not None:
            vals['margin'] = c.estimate.margin
            vals['restart_margin'] = c.estimate.restart_margin
            vals['record_mid_flight'] = c.mid_flight
        outside = [o for o, b in zip(self.model.outputs, c.outside) if b]
        vals['outputs_outside'] = ','.join(outside)
        if c.monitor is not None:
            vals['outputs_in_alarm'] = ','.join(c.in_alarm())
        if c.alarm_since_ns is not None:
            vals['alarm_since_ns'] = c.alarm_since_ns
        vals['diagnoses_published'] = c.diagnoses
        vals['diagnoses_failed'] = c.diagnoses_failed
        vals['diagnoses_accepted'] = c.rebaselines
        vals['rebaseline'] = self.cfg.rebaseline
        if c.accepted_text:
            vals['damaged_model'] = c.accepted_text
        if c.diagnosis_text:
            vals['diagnosis'] = c.diagnosis_text
        vals['samples_not_monitored'] = ','.join(
            f'{o}={int(n)}' for o, n in zip(self.model.outputs, c.not_monitored))
        unmon = c.unmonitored_now()
        vals['outputs_not_monitored'] = ','.join(f'{o}={sec:.1f}s' for o, sec in unmon)
        return vals, outside, unmon

    def _status_level(self, vals: dict[str, Any], outside: list[str],
                      unmon: list[tuple[str, float]]) -> tuple[int, str]:
        """Return the status level and text: no estimate, the alarm, outputs not monitored."""
        longest = max((sec for _, sec in unmon), default=0.0)
        unmon_text = (f'{", ".join(o for o, _ in unmon)} not monitored for {longest:.1f} s (no '
                      'finite interval or measurement: no alarm can come from it)')
        if self.core.estimate is None:
            level, text = WARN, 'no estimate yet: no intervals'
        elif self.core.alarm:
            level, text = ERROR, (f'ALARM: {vals.get("outputs_in_alarm", "")} outside for '
                                  f'{self.cfg.k}+ samples since {secs(self.core.alarm_since_ns)}')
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
        blind = self.core.blind(time.monotonic(), self._silent_inputs())
        if blind is not None and self.core.alarm:
            text += f'; {blind[1]} (the alarm holds)'
        elif blind is not None:
            # nothing is tested now: never "inside", whatever the last tested sample said
            level = max(level, blind[0])
            text = blind[1] + ('' if text == 'all outputs inside their intervals' else
                               f'; {text}')
        return level, text

    def _silent_inputs(self) -> dict[str, float]:
        """Return the silent topics that carry an input (topic -> seconds silent)."""
        silent = getattr(self.router, 'silent', None) or {}
        return {t: sec for t, sec in silent.items()
                if any(idx < self.model.r for idx, _ in self.router.topics.get(t, []))}


def main(args=None) -> int:
    return common.run(RmiMonitorNode, args, help_text=lambda: common.usage(
        'modelerr-rmi-monitor', __doc__, read_config))


if __name__ == '__main__':
    raise SystemExit(main())
