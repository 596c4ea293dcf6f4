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

"""Grid sampler: stamps, holds, interpolation, rejections and gaps (pure Python, no ROS)."""

from modelerr_ros.core.errors import DataError
from modelerr_ros.core.sampler import Sampler, SamplerSettings
import numpy as np
import pytest

DT = 0.2
NS = 1_000_000_000
BASE = 1000 * NS
STEP = int(DT * NS)


def feed(sampler, events):
    out = []
    for sig, stamp, value in events:
        out += sampler.add(sig, stamp, value)
    return out


def grid_events(N, r=1, m=2, seed=0, order='inputs_first'):
    """Exact grid data: input j value 10*k + j, output o value 100*k + o."""
    events = []
    for k in range(N):
        st = BASE + k * STEP
        ins = [(j, st, 10.0 * k + j) for j in range(r)]
        outs = [(r + o, st, 100.0 * k + o) for o in range(m)]
        events += (ins + outs) if order == 'inputs_first' else (outs + ins)
    return events


@pytest.mark.parametrize('order', ['inputs_first', 'outputs_first'])
def test_exact_grid_gives_every_sample(order):
    s = Sampler(SamplerSettings(dt=DT), 1, 2)
    out = feed(s, grid_events(50, order=order))
    assert len(out) == 50
    assert [x.index for x in out] == list(range(50))
    np.testing.assert_array_equal([x.u[0] for x in out], 10.0 * np.arange(50))
    np.testing.assert_array_equal([x.y[1] for x in out], 100.0 * np.arange(50) + 1)
    # time: seconds from the first origin, exact multiples of dt up to rounding
    np.testing.assert_allclose([x.time for x in out], DT * np.arange(50), rtol=0, atol=1e-12)
    assert s.rejected == 0


@pytest.mark.parametrize('first', ['input', 'output'])
def test_a_flight_ends_where_its_data_end_whichever_topic_of_the_next_comes_first(first):
    """
    Two flights 100 s apart: the first ends at its last instant, nothing held past it.

    The next flight's first message may be an input or an output (DDS delivers topics in any
    order); when it was an output, the first flight's input used to be held for max_gap past
    its end, giving samples without outputs: how many samples a flight gave depended on it.
    """
    s = Sampler(SamplerSettings(dt=DT), 1, 2)
    one = grid_events(50)
    later = [(sig, stamp + 100 * NS, v) for sig, stamp, v in grid_events(50)]
    # the next flight's first instant: one input, then two outputs (or the outputs first)
    head = later[:3] if first == 'input' else later[1:3] + later[:1]
    out = feed(s, one + head + later[3:]) + s.flush()
    assert len(out) == 100
    assert [x.record for x in out] == [0] * 50 + [1] * 50
    assert not any(np.isnan(x.y).any() for x in out)
    assert out[49].stamp_ns == BASE + 49 * STEP and out[50].stamp_ns == BASE + 100 * NS


@pytest.mark.parametrize('ahead_s', [1e5, 30.0, 2.0], ids=['1e5-s', '30-s', '2-s'])
@pytest.mark.parametrize('signal', [0, 2, (1, 2)], ids=['input', 'output', 'output-burst'])
def test_one_message_stamped_in_the_future_is_a_stray_not_a_new_time_line(ahead_s, signal):
    """
    One message stamped ahead of every signal, mid-record: dropped, nothing else changes.

    It used to be taken as the signal's latest, so the next messages looked old and the record
    was reset (the RMI node then settled for 85 s, blind to a failure just begun). A jump
    that a second message confirms is a new time line (the flights test above).
    """
    clean = feed(Sampler(SamplerSettings(dt=DT), 1, 2), grid_events(60))
    s = Sampler(SamplerSettings(dt=DT), 1, 2)
    events = grid_events(60)
    at = 3 * 30                                   # after instant 30's three messages
    strays = [(sig, events[at][1] + int(ahead_s * NS) + k * STEP, 1.0)
              for k, sig in enumerate(signal if isinstance(signal, tuple) else (signal,))]
    events[at:at] = strays          # a burst on the outputs: two near each other, no input
    out = feed(s, events)
    assert [(x.stamp_ns, x.record) for x in out] == [(x.stamp_ns, x.record) for x in clean]
    np.testing.assert_array_equal(np.array([x.y for x in out]), np.array([x.y for x in clean]))
    assert s.counts['out_of_order'] == len(strays) and s.counts['record_reset'] == 0
    assert s.counts['time_reset'] == 0


def test_speed_independent_result_is_a_function_of_stamps_only():
    """Interleaving across signals (as DDS may deliver topics) does not change the samples."""
    rng = np.random.default_rng(3)
    events = grid_events(80, r=2, m=3)
    ref = feed(Sampler(SamplerSettings(dt=DT), 2, 3), events)
    # shuffle across signals but keep each signal's own order (per-writer order in DDS)
    per = {}
    for e in events:
        per.setdefault(e[0], []).append(e)
    mixed = []
    while any(per.values()):
        # a signal may run ahead of the slowest by a few samples (well inside `wait`)
        low = min(v[0][1] for v in per.values() if v)
        ok = [k for k, v in per.items() if v and v[0][1] <= low + 4 * STEP]
        sig = rng.choice(ok)
        mixed.append(per[sig].pop(0))
    got = feed(Sampler(SamplerSettings(dt=DT), 2, 3), mixed)
    assert len(got) == len(ref)
    for a, b in zip(ref, got):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.y, b.y)


def test_input_held_between_slow_messages_and_output_nearest():
    """Input every 3 dt (held), output at 4x the rate with jitter: nearest within tolerance."""
    s = Sampler(SamplerSettings(dt=DT, tolerance=0.03), 1, 1)
    events = []
    for k in range(0, 30, 3):
        events.append((0, BASE + k * STEP, float(k)))
    for j in range(0, 30 * 4):
        events.append((1, BASE + j * STEP // 4 + 7_000_000, float(j)))   # 7 ms late
    events.sort(key=lambda e: e[1])
    out = feed(s, events)
    assert len(out) >= 25
    for x in out:
        k = x.index
        assert x.u[0] == 3 * (k // 3)                 # zero-order hold
        assert x.y[0] == 4 * k                         # the message 7 ms after the instant


def test_linear_interpolation_matches_closed_form():
    s = Sampler(SamplerSettings(dt=DT, tolerance=0.2, mode='linear'), 1, 1)
    events = []
    for k in range(20):
        events.append((0, BASE + k * STEP, 1.0))
    # output y(t) = 3 t + 1 sampled at instants offset by 50 ms
    for k in range(21):
        t = k * STEP + 50_000_000
        events.append((1, BASE + t, 3.0 * t / NS + 1.0))
    events.sort(key=lambda e: e[1])
    out = feed(s, events)
    for x in out[1:]:
        t = x.index * STEP / NS
        assert x.y[0] == pytest.approx(3.0 * t + 1.0, rel=1e-12)   # exact up to rounding
    assert np.isnan(out[0].y[0])          # no message before the first instant: missing


@pytest.mark.parametrize('case, reason', [
    ('duplicate', 'duplicate'),
    ('out_of_order', 'out_of_order'),
    ('non_finite', 'non_finite'),
    ('huge', 'non_finite'),
], ids=['duplicate', 'out-of-order', 'nan-value', '1e300-value'])
def test_bad_messages_are_counted_and_dropped(case, reason):
    s = Sampler(SamplerSettings(dt=DT), 1, 1)
    events = grid_events(10, m=1)
    if case == 'duplicate':
        events.insert(6, events[4])
    elif case == 'out_of_order':
        events.insert(8, (0, events[2][1] + 1, 99.0))
    elif case == 'huge':            # beyond 1e12, as a record's values: it would poison a fit
        events.insert(5, (1, events[5][1] + 5, 1e300))
    else:
        events.insert(5, (1, events[5][1] + 5, float('nan')))
    out = feed(s, events)
    assert s.counts[reason] == 1
    assert len(out) == 10
    np.testing.assert_array_equal([x.u[0] for x in out], 10.0 * np.arange(10))


def test_late_message_after_the_instant_was_produced():
    s = Sampler(SamplerSettings(dt=DT, max_gap=0.4, wait=0.4), 1, 1)
    feed(s, grid_events(5, m=1))
    # output stops; input goes on: instants are forced once the input is `wait` ahead
    out = feed(s, [(0, BASE + k * STEP, 1.0) for k in range(5, 10)])
    assert out and np.isnan(out[0].y[0])
    s.add(1, BASE + 5 * STEP, 5.0)     # the output's message for an instant already produced
    assert s.counts['late'] == 1


def test_gap_ends_the_record_and_a_new_one_starts():
    s = Sampler(SamplerSettings(dt=DT, max_gap=1.0), 1, 1)
    first = grid_events(10, m=1)
    second = [(sig, st + 60 * NS, v) for sig, st, v in grid_events(10, m=1)]
    out = feed(s, first + second)
    assert len(out) == 20
    assert [x.record for x in out] == [0] * 10 + [1] * 10
    assert out[10].index == 0 and out[10].stamp_ns == BASE + 60 * NS
    assert s.counts['record_reset'] == 1


def test_time_going_backwards_restarts():
    s = Sampler(SamplerSettings(dt=DT, max_gap=1.0), 1, 1)
    out = feed(s, grid_events(20, m=1) + grid_events(20, m=1))   # the same data again
    assert s.counts['time_reset'] == 1
    assert len(out) == 40
    assert out[20].record == 1 and out[20].index == 0


def test_missing_output_is_nan_not_shifted():
    s = Sampler(SamplerSettings(dt=DT, tolerance=0.05), 1, 1)
    events = [e for e in grid_events(10, m=1) if not (e[0] == 1 and e[1] == BASE + 4 * STEP)]
    out = feed(s, events)
    assert len(out) == 10
    assert np.isnan(out[4].y[0])
    assert out[5].y[0] == 500.0
    assert s.counts['output_missing'] == 1


def test_random_streams_terminate_and_stay_on_the_grid():
    """Brute force: random stamps, drops and reorderings never loop, never misalign."""
    rng = np.random.default_rng(11)
    for trial in range(30):
        s = Sampler(SamplerSettings(dt=DT, max_gap=0.6, wait=0.6), 2, 2)
        events = []
        for sig in range(4):
            t = BASE + int(rng.integers(0, STEP))
            for _ in range(int(rng.integers(5, 60))):
                t += int(rng.integers(1, 3 * STEP))
                events.append((sig, t, float(rng.normal())))
        rng.shuffle(events)
        out = feed(s, events) + s.flush()
        for rec in {x.record for x in out}:
            xs = [x for x in out if x.record == rec]
            stamps = np.array([x.stamp_ns for x in xs])
            assert np.all(np.diff(stamps) == STEP)
            assert [x.index for x in xs] == list(range(len(xs)))
            assert all(np.all(np.isfinite(x.u)) for x in xs)


@pytest.mark.parametrize('kwargs, match', [
    ({'dt': 0.0}, 'dt'),
    ({'dt': 0.2, 'mode': 'cubic'}, 'mode'),
    ({'dt': 0.2, 'tolerance': -1.0}, 'tolerance'),
    ({'dt': 0.2, 'max_gap': 0.1}, 'max_gap'),
    ({'dt': 0.2, 'wait': 0.1}, 'wait'),
], ids=['zero-dt', 'bad-mode', 'negative-tolerance', 'gap-below-dt', 'wait-below-dt'])
def test_bad_settings(kwargs, match):
    with pytest.raises(DataError, match=match):
        SamplerSettings(**kwargs).resolved()


def stray(events, at, sig, back_s):
    """Insert, after event ``at``, one message of ``sig`` stamped ``back_s`` before it."""
    stamp = events[at][1] - int(back_s * NS)
    return events[:at + 1] + [(sig, stamp, -1.0)] + events[at + 1:]


@pytest.mark.parametrize('sig, back_s', [
    (0, 30.0),          # the input, 30 s in the past
    (1, 30.0),          # an output
    (0, 1000.0),        # before the first record's origin (the stamp is near 0)
    (0, 2.0),           # just over max_gap
], ids=['input-30s', 'output-30s', 'input-near-zero', 'input-just-over-gap'])
def test_one_stale_message_is_a_counted_rejection_not_a_restart(sig, back_s):
    clean = feed(Sampler(SamplerSettings(dt=DT, max_gap=1.0), 1, 2), grid_events(40))
    s = Sampler(SamplerSettings(dt=DT, max_gap=1.0), 1, 2)
    out = feed(s, stray(grid_events(40), 60, sig, back_s))
    assert s.counts['time_reset'] == 0
    assert s.counts['out_of_order'] == 1
    # the record goes on: the same samples as without the stray, one record
    assert [x.record for x in out] == [0] * 40
    np.testing.assert_array_equal([x.u for x in out], [x.u for x in clean])
    np.testing.assert_array_equal([x.y for x in out], [x.y for x in clean])


def test_stale_messages_each_counted_the_record_kept():
    events = grid_events(60)
    for at in (150, 100, 50):          # three strays, on each signal, far apart
        events = stray(events, at, (at // 50) % 3, 30.0)
    s = Sampler(SamplerSettings(dt=DT, max_gap=1.0), 1, 2)
    out = feed(s, events)
    assert (s.counts['time_reset'], s.counts['out_of_order']) == (0, 3)
    assert len(out) == 60 and {x.record for x in out} == {0}


def test_a_stray_held_to_the_end_is_counted_at_the_flush():
    s = Sampler(SamplerSettings(dt=DT, max_gap=1.0), 1, 2)
    events = grid_events(20)
    out = feed(s, events + [(0, events[-1][1] - 30 * NS, -1.0)])
    out += s.flush()
    assert (s.counts['time_reset'], s.counts['out_of_order']) == (0, 1)
    assert len(out) == 20


@pytest.mark.parametrize('r, order', [(1, 'inputs_first'), (1, 'outputs_first'),
                                      (2, 'inputs_first')],
                         ids=['r1', 'r1-outputs-first', 'r2'])
def test_a_sustained_jump_back_is_a_time_reset_that_loses_no_message(r, order):
    """The same data again (a replay restarted): a fresh start, and its first sample kept."""
    s = Sampler(SamplerSettings(dt=DT, max_gap=1.0), r, 2)
    again = grid_events(20, r=r, order=order)
    out = feed(s, grid_events(20, r=r, order=order) + again)
    out += s.flush()
    assert s.counts['time_reset'] == 1 and s.counts['out_of_order'] == 0
    second = [x for x in out if x.record == 1]
    assert len(second) == 20 and second[0].index == 0 and second[0].stamp_ns == BASE
    np.testing.assert_array_equal([x.u[0] for x in second], 10.0 * np.arange(20))


def test_one_signal_held_back_for_wait_is_a_time_reset():
    """Only an output goes back (its clock was reset): after ``wait`` of its stamps, a reset."""
    s = Sampler(SamplerSettings(dt=DT, max_gap=1.0, wait=2.0), 1, 1)
    feed(s, grid_events(40, m=1))
    back = BASE - 100 * NS
    for k in range(10):                 # 1.8 s of the output's stamps: still held
        s.add(1, back + k * STEP, 0.0)
    assert s.counts['time_reset'] == 0
    s.add(1, back + 10 * STEP, 0.0)     # 2.0 s: sustained
    assert s.counts['time_reset'] == 1


@pytest.mark.parametrize('second, conflicts, why', [
    ('same_values', 0, 'a second source agreeing: duplicates, no conflict'),
    ('other_values', 10, 'every repeated stamp carries another value'),
    ('other_values_late', 10, 'the second source one sample behind: out of order, compared'),
], ids=['agreeing', 'disagreeing', 'disagreeing-late'])
def test_a_second_source_on_one_signal_disagreeing_is_counted(second, conflicts, why):
    """Two publishers of the elevator command with the same stamps: differing values counted."""
    s = Sampler(SamplerSettings(dt=DT), 1, 1)
    events = []
    for k in range(10):
        st = BASE + k * STEP
        events += [(0, st, 10.0 * k), (1, st, 100.0 * k)]
        if second == 'other_values_late' and k:
            events.append((0, st - STEP, 10.0 * (k - 1) + 0.5))
        elif second != 'other_values_late':
            events.append((0, st, 10.0 * k + (0.5 if second == 'other_values' else 0.0)))
    if second == 'other_values_late':
        events.append((0, BASE + 9 * STEP, 90.5))
    out = feed(s, events)
    assert s.conflicts == [conflicts, 0], why
    # the first value for each stamp is the one taken
    np.testing.assert_array_equal([x.u[0] for x in out], 10.0 * np.arange(len(out)))


def test_an_input_that_stops_gives_no_sample_past_max_gap_while_outputs_go_on():
    """
    The input stops at 1 s; the output goes on to 20 s.

    No sample is formed with a held input older than max_gap: the record ends within max_gap
    of the input's last stamp and no later sample comes; the input's latest stamp stays behind.
    """
    s = Sampler(SamplerSettings(dt=DT, max_gap=0.5), 1, 1)
    events = []
    for k in range(101):
        st = BASE + k * STEP
        if k <= 5:
            events.append((0, st, 1.0))
        events.append((1, st, 2.0))
    out = feed(s, events)
    last_input = BASE + 5 * STEP
    assert out and max(x.stamp_ns for x in out) - last_input <= s.gap_ns
    assert s.counts['record_reset'] == 1
    assert s.latest_stamps() == [last_input, BASE + 100 * STEP]
    assert s.first_stamp == BASE
