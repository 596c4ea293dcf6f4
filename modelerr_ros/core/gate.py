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
The learning gate: whether a live estimator learns the sample at hand, and why not.

Learning pauses while the user has frozen it, while the failure detector reports an alarm
(damage must not be learned as a modelling error) and for ``alarm_hold_s`` of data after the
alarm clears; in learn-then-monitor mode it ends for good once ``learn_s`` of data has been
learned, and after the final solve nothing more is solved until a reset.

A small state machine driven by explicit events, with no clock of its own: time is the
samples' time, so a replay at any speed gives the same verdicts. It is not thread-safe: the
owner serialises the events (the estimator node calls it under its state lock where its solver
thread reads ``learned_out`` and ``final_done``).

Events: :meth:`freeze`, :meth:`alarm` (raised or cleared, optionally with the clearance's
stamp), :meth:`sample` (a sample's time: is it learned?), :meth:`taken` (the sample was
ingested), :meth:`solved`, :meth:`reset`, :meth:`configure`. Queries: :attr:`learning`,
:attr:`state`, :meth:`reason`.
"""

from __future__ import annotations

from dataclasses import dataclass
import enum


class _Pending(enum.Enum):
    """The sentinel of a hold that starts at the next sample's time."""

    PENDING = 'pending'


PENDING = _Pending.PENDING   # a hold that starts at the next sample's time

STATES = ('learning', 'frozen', 'alarm', 'hold', 'learned', 'final')


@dataclass(frozen=True)
class Verdict:
    """What :meth:`LearningGate.sample` decided for one sample."""

    learn: bool          # the sample's outputs give rows
    resumed: bool        # a hold after an alarm ended with this sample and learning is on again


class LearningGate:
    """
    Decide, sample by sample, whether the estimator learns.

    Parameters
    ----------
    pause_on_alarm : bool
        An alarm pauses learning (and a hold follows its clearance); off: alarms are ignored.
    alarm_hold_s : float
        Seconds of data after an alarm clears before learning resumes (0: at the next sample).
    learn_s : float or None
        Learn-then-monitor: seconds of learned data after which learning is over; None
        (adaptive): learning never ends by itself.
    dt : float
        The sample period, to turn learned samples into seconds.

    """

    def __init__(self, *, pause_on_alarm: bool = True, alarm_hold_s: float = 30.0,
                 learn_s: float | None = None, dt: float = 1.0) -> None:
        if not dt > 0:
            raise ValueError(f'dt = {dt} must be > 0')
        self.pause_on_alarm = bool(pause_on_alarm)
        self.alarm_hold_s = float(alarm_hold_s)
        self.learn_s = None if learn_s is None else float(learn_s)
        self.dt = float(dt)
        self.frozen = False
        self.rmi_alarm = False          # the detector's alarm as last reported
        self._hold_from: float | _Pending | None = None  # None, PENDING or the hold's start
        self.learned_samples = 0
        self.learned_out = False        # learn-then-monitor: learning is over
        self.final_done = False         # ... and the final estimate is out

    # ------------------------------------------------------------------ events
    def configure(self, *, pause_on_alarm: bool | None = None,
                  alarm_hold_s: float | None = None) -> None:
        """
        Change the run-time settings.

        Switching ``pause_on_alarm`` ends a hold under way: off, alarms are ignored; on, an
        alarm in force pauses at once.
        """
        if pause_on_alarm is not None and bool(pause_on_alarm) != self.pause_on_alarm:
            self.pause_on_alarm = bool(pause_on_alarm)
            self._hold_from = None
        if alarm_hold_s is not None:
            self.alarm_hold_s = float(alarm_hold_s)

    def freeze(self, on: bool = True) -> None:
        """Freeze (``on``) or unfreeze learning (the user's switch)."""
        self.frozen = bool(on)

    def alarm(self, raised: bool, stamp: float | None = None) -> bool:
        """
        Take the detector's alarm state; return True when it pauses learning that was on.

        A clearance starts the hold: from ``stamp`` (sample time) when given, else from the
        next sample's time. The same state again changes nothing; with ``pause_on_alarm`` off
        the state is kept but pauses nothing.
        """
        raised = bool(raised)
        if raised == self.rmi_alarm:
            return False
        was = self.learning
        self.rmi_alarm = raised
        if not self.pause_on_alarm:
            return False
        self._hold_from = None if raised else (PENDING if stamp is None else float(stamp))
        return raised and was

    def sample(self, t: float) -> Verdict:
        """
        Take a sample's time ``t``: end a hold that has lasted ``alarm_hold_s``, say if learned.

        The first sample after a clearance (without a stamp) starts the hold.
        """
        resumed = False
        if self._hold_from is not None:
            if self._hold_from is PENDING:
                self._hold_from = float(t)
            if float(t) - self._hold_from >= self.alarm_hold_s:
                self._hold_from = None
                resumed = self.learning
        return Verdict(self.learning, resumed)

    def taken(self, learned: bool) -> bool:
        """
        Count a sample the estimator ingested (``learned``: its outputs gave rows).

        Return True when it ends learning (learn-then-monitor: ``learn_s`` of data learned):
        the final solve is due.
        """
        if learned:
            self.learned_samples += 1
        if self.learn_s is None or self.learned_out:
            return False
        if self.learned_samples * self.dt >= self.learn_s - 1e-9:
            self.learned_out = True
            return True
        return False

    def solved(self, final: bool) -> None:
        """Note a solve done; ``final``: the final estimate (learn-then-monitor) is out."""
        if final:
            self.final_done = True

    def reset(self) -> None:
        """Forget what was learned (the estimator's reset); freeze and alarm stay as they are."""
        self.learned_samples = 0
        self.learned_out = False
        self.final_done = False

    # ------------------------------------------------------------------ queries
    @property
    def alarm_pauses(self) -> bool:
        """Tell whether an alarm in force pauses learning now."""
        return self.rmi_alarm and self.pause_on_alarm

    @property
    def holding(self) -> bool:
        """Tell whether learning waits for ``alarm_hold_s`` of data after a clearance."""
        return self._hold_from is not None and not self.alarm_pauses

    @property
    def learning(self) -> bool:
        """Tell whether the next sample is learned (unless it ends a hold)."""
        return not (self.frozen or self.alarm_pauses or self.learned_out or self.holding)

    @property
    def state(self) -> str:
        """
        Return the main state, one of :data:`STATES`.

        The first that applies of final, learned, frozen, alarm, hold; else learning.
        """
        if self.final_done:
            return 'final'
        if self.learned_out:
            return 'learned'
        if self.frozen:
            return 'frozen'
        if self.alarm_pauses:
            return 'alarm'
        if self.holding:
            return 'hold'
        return 'learning'

    def reason(self) -> str:
        """Return why learning is paused, every reason that applies ('' when learning)."""
        reasons = []
        if self.frozen:
            reasons.append('frozen by service')
        if self.alarm_pauses:
            reasons.append('RMI alarm (damage is not learned)')
        elif self.holding:
            reasons.append(f'RMI alarm cleared less than {self.alarm_hold_s:g} s ago')
        if self.learned_out:
            reasons.append(f'learned {self.learn_s:g} s, now monitoring')
        return '; '.join(reasons)
