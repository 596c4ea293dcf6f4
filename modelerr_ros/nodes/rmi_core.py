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
The RMI node's monitoring logic, without ROS: samples in, intervals, alarms and diagnoses out.

:class:`RmiCore` owns what the RMI node (:mod:`modelerr_ros.nodes.rmi_monitor`) keeps per
sample: the current record's history and warm-up, the :class:`~modelerr_ros.core.rmi.
IntervalMonitor` over it (re-run when the estimate, ``k`` or ``margin`` changes), the alarm and
its episodes, the outputs not monitored, the diagnoses after an alarm and their acceptance.
Each of its public methods returns an :class:`Outcome`: what to publish and log, in order. The
node turns it into messages; a test drives the core in-process, with the wall clock passed in.

It imports numpy and the package's core only: no rclpy, no ROS message.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Union

import numpy as np

from ..core.diagnose import apply_diagnosis, diagnose_after, replay
from ..core.errors import ModelerrError, UsageError
from ..core.estimate import Estimate
from ..core.initial import estimate_x0
from ..core.model import LinearModel
from ..core.records import Record
from ..core.rmi import IntervalMonitor, SampleHistory

OK, WARN, ERROR = 0, 1, 2
#: seconds (stamp time) an output may go unmonitored before /diagnostics says WARN, then ERROR
UNMONITORED_WARN_S = 2.0
UNMONITORED_ERROR_S = 10.0
#: wall seconds without any sample after which /diagnostics says nothing is monitored (every
#: signal topic stopped: a replay that ended, a dead bus)
STALE_S = 30.0
#: after the first alarm of a record: a diagnosis every this many seconds of stamp time ...
DIAGNOSIS_PERIOD_S = 5.0
#: ... for this long
DIAGNOSIS_FOR_S = 60.0
#: what a diagnosis can fail with (it is logged and counted, the monitor goes on)
_DIAGNOSIS_ERRORS = (ModelerrError, ValueError, ArithmeticError, np.linalg.LinAlgError)


@dataclass(frozen=True)
class CoreSettings:
    """The node's parameters the core uses (the run-time ones can change: :meth:`configure`)."""

    k: int
    margin: float = 0.0
    history_max_samples: int = 200000
    rebaseline: str = 'off'
    rebaseline_after_s: float = 15.0


@dataclass(frozen=True)
class LogLine:
    """A line to log: ``level`` is ``'info'``, ``'warning'`` or ``'error'``."""

    level: str
    text: str
    throttle_s: float | None = None


@dataclass(frozen=True)
class Intervals:
    """One sample's intervals, to publish stamped with the sample's instant."""

    stamp_ns: int
    lower: np.ndarray
    nominal: np.ndarray
    upper: np.ndarray
    y: np.ndarray


@dataclass(frozen=True)
class AlarmChange:
    """The alarm changed to ``alarm``: publish it."""

    alarm: bool


@dataclass(frozen=True)
class StatusDue:
    """Publish the /diagnostics status now."""


@dataclass(frozen=True)
class Publication:
    """A JSON dict to publish: ``topic`` is ``'diagnosis'`` or ``'accepted'``."""

    topic: str
    data: dict


Event = Union[LogLine, Intervals, AlarmChange, StatusDue, Publication]


@dataclass(frozen=True)
class Outcome:
    """What one call of the core asks the node to do, in order."""

    events: tuple[Event, ...] = ()

    @property
    def intervals(self) -> Intervals | None:
        """Return the sample's intervals; None when nothing was monitored at this sample."""
        return next((e for e in self.events if isinstance(e, Intervals)), None)

    @property
    def alarm(self) -> bool | None:
        """Return the alarm's last new value (None: it did not change)."""
        changes = [e.alarm for e in self.events if isinstance(e, AlarmChange)]
        return changes[-1] if changes else None

    @property
    def diagnosis(self) -> dict | None:
        """Return the diagnosis to publish (the last, if several), or None."""
        pubs = [e.data for e in self.events
                if isinstance(e, Publication) and e.topic == 'diagnosis']
        return pubs[-1] if pubs else None

    @property
    def logs(self) -> list[LogLine]:
        """Return the lines to log."""
        return [e for e in self.events if isinstance(e, LogLine)]


class RmiCore:
    """
    Monitor one signal stream: intervals, the alarm, diagnoses, acceptance.

    Parameters
    ----------
    model
        The nominal model the node is configured for.
    settings
        ``k``, ``margin``, history size and the rebaseline settings.
    record_start
        ``(sample, fresh) -> (warm-up samples, started mid-flight)`` of the record ``sample``
        starts; ``fresh`` is true for the node's first record.
    warmup
        The warm-up (samples) before any sample has come.

    """

    def __init__(self, model: LinearModel, settings: CoreSettings,
                 record_start: Callable[[Any, bool], tuple[int, bool]], warmup: int = 0) -> None:
        self.model = model
        self.settings = settings
        self.record_start = record_start
        self.source_estimate: Estimate | None = None   # as received
        self.estimate: Estimate | None = None          # with the margin in force
        self.monitor: IntervalMonitor | None = None
        # the current record, for a re-run (arrays: 8 bytes a number, not a list of arrays)
        self.history = SampleHistory(model.r, model.m)
        self.history_full = False
        self._record_id: int | None = None
        self.samples = 0
        self.last_sample_wall: float | None = None   # wall seconds of the last sample
        self.published = 0
        self.unmonitored = 0
        self.switches = 0
        self.reruns = 0
        self.alarm = False
        self.alarm_since_ns: int | None = None
        self.outside = np.zeros(model.m, dtype=bool)
        self.not_monitored = np.zeros(model.m, dtype=int)   # samples, per output
        self.unmonitored_since: list[int | None] = [None] * model.m   # first stamp
        self.unmonitored_logged = np.zeros(model.m, dtype=bool)
        self.last_stamp_ns = 0
        self.alarms = 0
        self.warmup = warmup        # of the current record
        self.mid_flight = False     # the current record started mid-flight: restart margin
        self.record_starts = 0
        self.diag_alarm_ns: int | None = None    # first alarm of the record: diagnoses from it
        self.diag_next = 1                       # the next diagnosis is at alarm + this x period
        self.diagnoses = 0
        self.diagnoses_failed = 0
        self.diagnosis_text = ''
        self.last_diagnosis: Any = None          # the last published, not yet accepted
        self.accepted: list = []                 # diagnoses accepted in the current record
        self.accepted_text = ''                  # the damaged model's changes, in words
        self.rebaselines = 0
        self._stable: tuple | None = None        # (isolated entries, first stamp ns) for auto
        self._events: list[Event] = []

    # ------------------------------------------------------------------ effects
    def _log(self, level: str, text: str, throttle_s: float | None = None) -> None:
        self._events.append(LogLine(level, text, throttle_s))

    def _outcome(self) -> Outcome:
        """Return the events gathered since the last call and start a new list."""
        out, self._events = Outcome(tuple(self._events)), []
        return out

    # ------------------------------------------------------------------ settings, estimates
    def configure(self, settings: CoreSettings) -> Outcome:
        """
        Take new settings; a new k or margin re-runs the current record.

        So the intervals are those of the new setting throughout, as with a new estimate.
        """
        old, self.settings = self.settings, settings
        self._events = []
        if ((settings.k, settings.margin) != (old.k, old.margin)
                and self.source_estimate is not None):
            self.estimate = self._with_margin(self.source_estimate)
            self.reruns += 1
            self._rerun()
            self._log('info', f'k = {settings.k}, margin {self.estimate.margin:g}: re-ran '
                              f'{len(self.history)} samples')
        return self._outcome()

    def _with_margin(self, est: Estimate) -> Estimate:
        margin = self.settings.margin
        return est.with_margin(margin) if margin > 0 else est

    def set_estimate(self, est: Estimate, source: str) -> Outcome:
        """
        Switch to ``est``: re-run the current record with it (no transient).

        Raises
        ------
        UsageError
            ``est`` is for other inputs or outputs than the model.

        """
        self._events = []
        m = est.model
        if (list(m.inputs) != list(self.model.inputs)
                or list(m.outputs) != list(self.model.outputs)):
            raise UsageError(f'estimate from {source} is for inputs {list(m.inputs)} and outputs '
                             f'{list(m.outputs)}; the node is configured for '
                             f'{list(self.model.inputs)} and {list(self.model.outputs)}')
        est.check_model(self.model)   # another model's shape, entries, dt or fixed values
        if self.accepted or self.accepted_text:
            self._log('warning', f'new estimate from {source}: the damaged model '
                                 f'({self.accepted_text}) is replaced by it')
            self.accepted, self.accepted_text = [], ''
            self.last_diagnosis, self._stable = None, None
        self.source_estimate = est
        self.estimate = self._with_margin(est)
        self._rerun()
        self.switches += 1
        self._log('info', f'estimate from {source} ({len(est.records)} record(s), margin '
                          f'{self.estimate.margin:g}); re-ran {len(self.history)} samples')
        return self._outcome()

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
            self._log('warning', f'initial-state fit: {exc}; waiting')
        if self.monitor is None or self.monitor.alarm == self.alarm:
            return
        alarm = self.monitor.alarm
        since = self.monitor.alarm_since
        self.alarm_since_ns = (int(self.history.t[since]) if alarm and since is not None
                               and since < len(self.history) else None)
        if alarm and self.diag_alarm_ns is None and self.alarm_since_ns is not None:
            self.diag_alarm_ns, self.diag_next = self.alarm_since_ns, 1
        self._set_alarm(alarm, f'ALARM (record re-run with the new setting) since '
                               f'{secs(self.alarm_since_ns)}: {", ".join(self.in_alarm())} '
                               f'outside for {self.settings.k} samples',
                        'alarm cleared (record re-run with the new setting): every output '
                        'inside its interval')

    def _set_alarm(self, alarm: bool, raised: str, cleared: str) -> None:
        """Take the alarm's new value: count an episode, log ``raised`` or ``cleared``."""
        self.alarm = alarm
        if alarm:
            self.alarms += 1
            self._log('error', raised)
        else:
            self._log('info', cleared)
        self._events += [AlarmChange(alarm), StatusDue()]

    def in_alarm(self) -> list[str]:
        """Return the outputs outside for ``k`` samples or more now."""
        if self.monitor is None:
            return []
        return [o for o, b in zip(self.model.outputs, self.monitor.run >= self.settings.k)
                if b]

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
            x0 = estimate_x0(est.model, self.history.u[:self.warmup],
                             self.history.y[:self.warmup])
        est = self.record_estimate()
        if accepted:
            return replay(est, self.history_record(), accepted, self.settings.k, x0,
                          blind=self.warmup).monitor
        mon = IntervalMonitor(est, self.settings.k, x0)
        # (estimate_x0 raises DataError when the warm-up has no finite output: the caller
        # keeps waiting for one)
        nan = np.full(self.model.m, np.nan)
        for i, (u, y) in enumerate(zip(self.history.u, self.history.y)):
            mon.step(u, nan if i < self.warmup else y)   # warm-up outputs: no alarm test
        return mon

    def record_estimate(self) -> Estimate:
        """
        Return the estimate the current record is monitored with.

        A record started mid-flight gets the restart margin: the most such starts needed in
        the training records.
        """
        assert self.estimate is not None
        return self.estimate.for_restart() if self.mid_flight else self.estimate

    def history_record(self) -> Record:
        """Return the current record's kept samples as a Record (stamp seconds)."""
        return Record(time=np.array(self.history.t, dtype=np.int64) * 1e-9,
                      u=np.array(self.history.u, dtype=float),
                      y=np.array(self.history.y, dtype=float), name='live')

    # ------------------------------------------------------------------ samples
    def step(self, s: Any, wall_s: float) -> Outcome:
        """
        Monitor the sample ``s`` (a :class:`~modelerr_ros.core.sampler.Sample`).

        ``wall_s``: the wall clock (monotonic seconds) it came at, for :meth:`blind`. The
        outcome holds its intervals (none during a warm-up or without an estimate).
        """
        self._events = []
        if s.record != self._record_id:
            self._start_record(s)
        self.samples += 1
        self.last_sample_wall = wall_s
        if len(self.history) < self.settings.history_max_samples:
            self.history.append(s.stamp_ns, s.u, s.y)
        elif not self.history_full:
            self.history_full = True
            self._log('warning', 'history_max_samples reached: a new estimate will apply from '
                                 'the start of the kept history')
        if self.monitor is None:
            if self.warmup and len(self.history) >= self.warmup:
                try:
                    self.monitor = self._new_monitor()   # warm-up done: fit x0, catch up
                except ModelerrError as exc:
                    self._log('warning', f'initial-state fit: {exc}; waiting', 5.0)
            self.unmonitored += 1
            return self._outcome()
        self._test(s)
        self._maybe_diagnose(s.stamp_ns)
        return self._outcome()

    def _start_record(self, s: Any) -> None:
        """Start the record the sample ``s`` is the first of."""
        fresh = self._record_id is None
        self._record_id = s.record
        self.warmup, self.mid_flight = self.record_start(s, fresh)
        self.record_starts += 1
        if not fresh:
            self._log('info', f'record starts mid-flight at {s.stamp_ns * 1e-9:.3f} s (after a '
                              'gap, dropped messages or a time reset): '
                              + (f'no intervals for its first {self.warmup} samples '
                                 '(initial-state fit)' if self.warmup else
                                 "the observer's settling samples have no alarm test"))
        self._bake_accepted()
        self.history.clear()
        self.history_full = False
        self.diag_alarm_ns, self.diag_next = None, 1
        self.monitor = None if self.warmup else self._new_monitor()

    def _test(self, s: Any) -> None:
        """Step the monitor with ``s``: its intervals, the outputs outside, the alarm."""
        assert self.monitor is not None
        nominal, lower, upper, outside, alarm = self.monitor.step(s.u, s.y)
        self.outside = outside
        self._track_monitored(s.stamp_ns, self.monitor.monitored)
        self._events.append(Intervals(s.stamp_ns, lower, nominal, upper, s.y))
        self.published += 1
        if alarm != self.alarm:
            since = self.alarm_since_ns
            self.alarm_since_ns = s.stamp_ns if alarm else None
            at = f'{s.stamp_ns * 1e-9:.3f} s'
            self._set_alarm(alarm, f'ALARM at {at}: {", ".join(self.in_alarm())} outside for '
                                   f'{self.settings.k} samples',
                            f'alarm cleared at {at} (raised at {secs(since)}): every output '
                            'inside its interval')
        if alarm and self.diag_alarm_ns is None:
            self.diag_alarm_ns, self.diag_next = s.stamp_ns, 1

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
        rec = self.history_record()
        est = self.record_estimate()   # as the monitor
        x0 = None
        try:
            if self.warmup:     # as the monitor: the state fitted to the warm-up, its outputs
                x0 = estimate_x0(est.model, rec.u[:self.warmup], rec.y[:self.warmup])
                rec.y[:self.warmup] = np.nan
            # after accepted diagnoses: the record from the last onset, on the damaged model
            d = diagnose_after(est, rec, self.accepted, k=self.settings.k, x0=x0)
        except _DIAGNOSIS_ERRORS as exc:
            self.diagnoses_failed += 1
            self._log('warning', f'diagnosis at {stamp_ns * 1e-9:.3f} s: {exc}')
            return
        self.diagnoses += 1
        self.diagnosis_text = d.verdict
        self._events.append(Publication('diagnosis', d.to_dict()))
        self._log('info', f'diagnosis at {stamp_ns * 1e-9:.3f} s (onset {d.onset_s:.3f} s): '
                          f'{d.verdict}')
        self.last_diagnosis = d
        self._maybe_auto_accept(d, stamp_ns)
        self._events.append(StatusDue())

    def _maybe_auto_accept(self, d: Any, stamp_ns: int) -> None:
        """Track how long ``d``'s entries have stayed isolated; accept it when ``auto`` says."""
        if not d.isolated:
            self._stable = None
        elif self._stable is None or self._stable[0] != d.isolated:
            self._stable = (d.isolated, stamp_ns)
        if (self.settings.rebaseline == 'auto' and d.kind == 'entry'
                and self._stable is not None and stamp_ns - self._stable[1]
                >= round(self.settings.rebaseline_after_s * 1e9)):
            self._accept(d, f'rebaseline: auto, the same entries isolated for '
                            f'{(stamp_ns - self._stable[1]) * 1e-9:.3g} s')

    # ------------------------------------------------------------------ after damage
    def accept_last(self) -> tuple[bool, str, Outcome]:
        """
        Accept the last diagnosis: monitor on the damaged model from its onset on.

        Return (success, message, outcome), the service's answer and what to publish.
        """
        self._events = []
        d = self.last_diagnosis
        if d is None:
            ok = bool(self.accepted)
            text = (f'already accepted: monitoring on the damaged model '
                    f'({self.accepted_text})' if self.accepted else
                    'no diagnosis to accept yet (one is made after an alarm)')
        elif not d.isolated:
            ok, text = False, f'the last diagnosis isolates no entry: {d.verdict}'
        else:
            ok, text = self._accept(d, 'service')
        return ok, text, self._outcome()

    def _accept(self, d: Any, how: str) -> tuple[bool, str]:
        """Run the monitor on the damaged model of ``d``; return (success, message)."""
        try:
            monitor = self._new_monitor([*self.accepted, d])
        except _DIAGNOSIS_ERRORS as exc:
            self._log('error', f'diagnosis at onset {d.onset_s:.3f} s not accepted: {exc}')
            return False, f'not accepted: {exc}'
        self.accepted.append(d)
        self.rebaselines += 1
        self._events.append(Publication('accepted', {
            'accepted': self.rebaselines, 'onset_s': d.onset_s, 'isolated': list(d.isolated),
            'how': how, 'diagnosis': d.to_dict()}))
        words = ', '.join(f'{n} {d.entry(n).healthy:.4g} -> {d.entry(n).value:.4g}'
                          for n in d.isolated)
        self.accepted_text = '; '.join(filter(None, [self.accepted_text, words]))
        self.last_diagnosis, self._stable = None, None
        self.diag_alarm_ns, self.diag_next = None, 1
        self._rerun(monitor)
        if self.monitor is not None and self.monitor.alarm and self.alarm_since_ns is not None:
            self.diag_alarm_ns = self.alarm_since_ns    # still alarming: diagnose on
        text = (f'diagnosis accepted ({how}) at {secs(self.last_stamp_ns)}: monitoring on the '
                f'damaged model from the onset '
                f'{d.onset_s:.3f} s ({words}); re-ran {len(self.history)} samples, alarm '
                f'{"still raised" if self.alarm else "clear"}')
        self._log('info', text)
        self._events.append(StatusDue())
        return True, text

    def _bake_accepted(self) -> None:
        """Make the damaged model of the accepted diagnoses the estimate (a new record)."""
        if not self.accepted or self.source_estimate is None:
            self.accepted = []
            return
        est = self.source_estimate
        for d in self.accepted:
            est = apply_diagnosis(est, d)
        self.source_estimate = est
        self.estimate = self._with_margin(est)
        self.accepted, self.last_diagnosis, self._stable = [], None, None

    # ------------------------------------------------------------------ not monitored
    def _track_monitored(self, stamp_ns: int, monitored: np.ndarray) -> None:
        """Count the outputs not monitored at this sample; log a long stretch once."""
        self.last_stamp_ns = stamp_ns
        self.not_monitored += ~monitored
        for o, ok in enumerate(monitored):
            since = self.unmonitored_since[o]
            name = self.model.outputs[o]
            if ok:
                if since is not None and self.unmonitored_logged[o]:
                    self._log('info', f'{name} monitored again at {stamp_ns * 1e-9:.3f} s '
                                      f'(not monitored since {secs(since)})')
                self.unmonitored_since[o] = None
                self.unmonitored_logged[o] = False
                continue
            if since is None:
                self.unmonitored_since[o] = since = stamp_ns
            if not self.unmonitored_logged[o] and self.unmonitored_s(o) >= UNMONITORED_WARN_S:
                self.unmonitored_logged[o] = True
                self._log('warning', f'{name} not monitored since {secs(since)}: no finite '
                                     'interval or measurement (a missing or never-published '
                                     'output, or a diverged predictor), so no alarm can come '
                                     'from it; see /diagnostics')

    def unmonitored_s(self, o: int) -> float:
        """Return the seconds of stamp time output ``o`` has been unmonitored (0: monitored)."""
        since = self.unmonitored_since[o]
        if since is None:
            return 0.0
        # whole nanoseconds, then one division: a stretch of n samples is exactly n dt
        return (self.last_stamp_ns - since + round(self.model.dt * 1e9)) / 1e9

    def unmonitored_now(self) -> list[tuple[str, float]]:
        """Return (output, seconds not monitored) for each output not monitored now."""
        return [(name, self.unmonitored_s(o)) for o, name in enumerate(self.model.outputs)
                if self.unmonitored_since[o] is not None]

    # ------------------------------------------------------------------ status
    def blind(self, wall_s: float, silent_inputs: dict[str, float]) -> tuple[int, str] | None:
        """
        Return (level, text) when no sample is tested now, else None.

        No sample yet; every signal topic stopped (``STALE_S`` of wall time since the last
        sample, ``wall_s`` the clock :meth:`step` was given); an input topic silent
        (``silent_inputs``: topic -> seconds; no sample is formed without it: WARN, ERROR after
        ``UNMONITORED_ERROR_S`` of stamp time); the record's warm-up (no intervals yet) or the
        observer's settling (no outside test yet).
        """
        if self.estimate is None:
            return None       # said already: no estimate yet
        if self.last_sample_wall is None:
            return WARN, 'nothing monitored yet: no sample received'
        idle = wall_s - self.last_sample_wall
        if idle >= STALE_S:
            return WARN, (f'nothing monitored: no sample for {idle:.0f} s (every signal topic '
                          'stopped)')
        if silent_inputs:
            sec = max(silent_inputs.values())
            return (ERROR if sec >= UNMONITORED_ERROR_S else WARN,
                    f'nothing monitored: no sample for {sec:.1f} s (input topic '
                    f'{", ".join(sorted(silent_inputs))} silent: no sample is formed without '
                    'it)')
        mon = self.monitor
        if mon is None:
            return WARN, (f'warm-up: no intervals for the first {self.warmup} samples of the '
                          'record (initial-state fit)')
        if not mon.tested:
            left = mon.settling_left * self.model.dt
            return WARN, ('settling: no alarm test yet in this record (the observer settles, '
                          + (f'{left:.1f} s left)' if left > 0 else
                             'then the disturbance scale is learned)'))
        return None


def secs(stamp_ns: int | None) -> str:
    """Return a stamp in seconds for a log line ('an unknown time' for None)."""
    return 'an unknown time' if stamp_ns is None else f'{stamp_ns * 1e-9:.3f} s'
