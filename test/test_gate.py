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
The learning gate without ROS: event sequences and the state, reason and counts they lead to.

Each case is a sequence of events on a fresh gate (dt 1 s, hold 30 s unless the case says),
then the expected state, learning flag, reason and learned samples. ``('run', t0, t1)``
feeds the samples at t0, t0 + 1, ..., t1 - 1 and ingests each as the estimator does (learned
when the gate says so).
"""

from modelerr_ros.core.gate import LearningGate, STATES
import pytest


def run(gate, t0, t1):
    """Feed samples t0 .. t1 - 1 the way the estimator node does; return the verdicts."""
    out = []
    for t in range(t0, t1):
        v = gate.sample(float(t))
        gate.taken(v.learn)
        out.append(v)
    return out


def play(gate, events):
    for ev in events:
        name, *args = ev
        if name == 'run':
            run(gate, *args)
        elif name == 'freeze':
            gate.freeze(*args)
        elif name == 'alarm':
            gate.alarm(*args)
        elif name == 'configure':
            gate.configure(**args[0])
        elif name == 'solved':
            gate.solved(*args)
        elif name == 'reset':
            gate.reset()
        else:
            raise AssertionError(f'unknown event {name!r}')
    return gate


HOLD = 'RMI alarm cleared less than 30 s ago'
ALARM = 'RMI alarm (damage is not learned)'

# (id, gate settings, events, state, learning, reason, learned samples)
CASES = [
    ('fresh', {}, [], 'learning', True, '', 0),
    ('learns_every_sample', {}, [('run', 0, 10)], 'learning', True, '', 10),
    ('frozen', {}, [('freeze', True), ('run', 0, 10)], 'frozen', False, 'frozen by service', 0),
    ('unfrozen', {}, [('freeze', True), ('run', 0, 5), ('freeze', False), ('run', 5, 10)],
     'learning', True, '', 5),
    ('alarm_pauses', {}, [('run', 0, 5), ('alarm', True), ('run', 5, 10)], 'alarm', False,
     ALARM, 5),
    ('same_alarm_twice_is_one', {}, [('alarm', True), ('alarm', True), ('run', 0, 3)], 'alarm',
     False, ALARM, 0),
    # the hold starts at the first sample after the clearance (t = 10) and lasts 30 s of data
    ('hold_after_clearance', {}, [('alarm', True), ('run', 0, 10), ('alarm', False),
                                  ('run', 10, 39)], 'hold', False, HOLD, 0),
    ('hold_ends_after_30_s_of_data', {}, [('alarm', True), ('run', 0, 10), ('alarm', False),
                                          ('run', 10, 50)], 'learning', True, '', 10),
    ('hold_from_the_clearance_stamp', {}, [('alarm', True), ('alarm', False, 0.0),
                                           ('run', 10, 40)], 'learning', True, '', 10),
    ('alarm_again_during_hold', {}, [('alarm', True), ('alarm', False), ('run', 0, 20),
                                     ('alarm', True), ('run', 20, 60)], 'alarm', False, ALARM,
     0),
    ('zero_hold_learns_next_sample', {'alarm_hold_s': 0.0},
     [('alarm', True), ('run', 0, 5), ('alarm', False), ('run', 5, 10)], 'learning', True, '',
     5),
    ('pause_on_alarm_off_ignores_alarms', {'pause_on_alarm': False},
     [('alarm', True), ('run', 0, 5), ('alarm', False), ('run', 5, 10)], 'learning', True, '',
     10),
    ('pause_switched_on_during_alarm', {'pause_on_alarm': False},
     [('alarm', True), ('configure', {'pause_on_alarm': True}), ('run', 0, 5)], 'alarm', False,
     ALARM, 0),
    ('pause_switched_off_ends_hold', {}, [('alarm', True), ('alarm', False), ('run', 0, 5),
                                          ('configure', {'pause_on_alarm': False}),
                                          ('run', 5, 10)], 'learning', True, '', 5),
    ('hold_shortened_at_run_time', {}, [('alarm', True), ('alarm', False), ('run', 0, 5),
                                        ('configure', {'alarm_hold_s': 2.0}), ('run', 5, 10)],
     'learning', True, '', 5),
    ('frozen_and_alarm', {}, [('freeze', True), ('alarm', True)], 'frozen', False,
     'frozen by service; ' + ALARM, 0),
    ('learn_then_monitor_learns_its_seconds', {'learn_s': 5.0}, [('run', 0, 20)], 'learned',
     False, 'learned 5 s, now monitoring', 5),
    ('learn_then_monitor_final', {'learn_s': 5.0}, [('run', 0, 20), ('solved', True)], 'final',
     False, 'learned 5 s, now monitoring', 5),
    ('learn_then_monitor_counts_learned_only', {'learn_s': 5.0},
     [('run', 0, 3), ('freeze', True), ('run', 3, 10), ('freeze', False), ('run', 10, 20)],
     'learned', False, 'learned 5 s, now monitoring', 5),
    ('adaptive_solve_is_not_final', {}, [('run', 0, 5), ('solved', False)], 'learning', True,
     '', 5),
    ('reset_learns_again', {'learn_s': 5.0}, [('run', 0, 20), ('solved', True), ('reset',),
                                              ('run', 20, 23)], 'learning', True, '', 3),
    ('reset_keeps_freeze_and_alarm', {}, [('freeze', True), ('alarm', True), ('reset',)],
     'frozen', False, 'frozen by service; ' + ALARM, 0),
    ('reset_keeps_the_hold', {}, [('alarm', True), ('alarm', False), ('run', 0, 5), ('reset',),
                                  ('run', 5, 10)], 'hold', False, HOLD, 0),
]


@pytest.mark.parametrize('settings, events, state, learning, reason, learned',
                         [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_event_sequences(settings, events, state, learning, reason, learned):
    gate = play(LearningGate(**{'dt': 1.0, **settings}), events)
    assert gate.state == state
    assert state in STATES
    assert gate.learning is learning
    assert gate.reason() == reason
    assert gate.learned_samples == learned


def test_the_hold_ends_at_exactly_alarm_hold_s_of_data_and_says_so_once():
    gate = LearningGate(alarm_hold_s=3.0, dt=0.5)
    assert gate.alarm(True) is True          # learning was on: this alarm pauses it
    assert gate.alarm(True) is False
    gate.alarm(False)
    times = [10.0 + 0.5 * k for k in range(10)]
    verdicts = [gate.sample(t) for t in times]
    # the hold starts at 10.0 (the first sample after the clearance) and ends at 13.0
    assert [v.learn for v in verdicts] == [t >= 13.0 for t in times]
    assert [v.resumed for v in verdicts] == [t == 13.0 for t in times]


def test_an_alarm_while_paused_does_not_say_it_paused():
    gate = LearningGate()
    gate.freeze(True)
    assert gate.alarm(True) is False


def test_learning_ends_once_with_the_last_learned_sample():
    gate = LearningGate(learn_s=1.0, dt=0.25)
    over = [gate.taken(gate.sample(0.25 * k).learn) for k in range(8)]
    assert over == [False, False, False, True, False, False, False, False]
    assert gate.learned_samples == 4 and gate.learned_out


def test_learn_s_zero_ends_at_the_first_sample_taken():
    gate = LearningGate(learn_s=0.0)
    assert gate.taken(False) is True and gate.state == 'learned'


@pytest.mark.parametrize('dt', [0.0, -1.0, float('nan')], ids=['zero', 'negative', 'nan'])
def test_bad_sample_period(dt):
    with pytest.raises(ValueError, match='dt = .* must be > 0'):
        LearningGate(dt=dt)
