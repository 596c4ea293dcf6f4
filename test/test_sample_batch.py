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
Whole-read sampling (bags): the vectorised sampler against the message-by-message Sampler.

``sample_all`` takes the values of a whole read and must give exactly what a
:class:`Sampler` fed the same values in the same order gives (samples, flush, counts). It
computes the common case with arrays and hands anything else to the streaming sampler; these
tests build streams of every kind (jitter, other rates, lags, drops, gaps, NaN, duplicates,
out-of-order and late values, time resets, signals starting and ending apart), check the
vectorised result bit for bit against the streaming one whenever it gives one, and check that
it does give one for the clean and the merely untidy streams (so the comparison is not empty).
"""

from modelerr_ros.core.sampler import (_sample_fast, _sample_stream, sample_all, Sampler,
                                       SamplerSettings)
import numpy as np
import pytest

NS = 1_000_000_000
BASE = 1_000 * NS
DT = 0.2
STEP = int(DT * NS)


def reference(settings, r, m, events):
    """Feed a Sampler one value at a time: samples (live, then flushed) and counts."""
    s = Sampler(settings, r, m)
    live = []
    for sig, stamp, value in events:
        live += s.add(sig, stamp, value)
    return live, s.flush(), dict(s.counts)


def as_arrays(events):
    sig = np.array([e[0] for e in events], dtype=np.int64)
    stamp = np.array([e[1] for e in events], dtype=np.int64)
    value = np.array([e[2] for e in events], dtype=np.float64)
    return sig, stamp, value


def assert_same(batch, settings, r, m, events, ref=None):
    live, flushed, counts = ref or reference(settings, r, m, events)
    out = live + flushed
    assert batch.live == len(live)
    assert batch.counts == counts
    np.testing.assert_array_equal(batch.stamp_ns, [s.stamp_ns for s in out])
    np.testing.assert_array_equal(batch.record, [s.record for s in out])
    # bit for bit (NaN where the same outputs are missing): compare the bytes
    assert batch.time.tobytes() == np.array([s.time for s in out], dtype=float).tobytes()
    assert batch.u.tobytes() == np.array([s.u for s in out]).reshape(-1, r).tobytes()
    assert batch.y.tobytes() == np.array([s.y for s in out]).reshape(-1, m).tobytes()


def stream(rng, r, m, kind, seconds=60.0):
    """Events (signal, stamp, value) in arrival order for a stream of the given kind."""
    per_signal = []
    for s in range(r + m):
        period = STEP if kind in ('grid', 'lag') else int(STEP * rng.choice([0.5, 0.7, 1, 1.3]))
        start = BASE + (0 if kind == 'grid' else int(rng.integers(0, 3 * STEP)))
        end = BASE + int(seconds * NS) - (0 if kind == 'grid' else int(rng.integers(0, 5 * STEP)))
        stamps = np.arange(start, end, period, dtype=np.int64)
        if kind not in ('grid', 'lag'):
            stamps = stamps + rng.integers(-period // 4, period // 4, stamps.size)
            stamps = np.unique(stamps)
        values = rng.standard_normal(stamps.size)
        latency = int(rng.integers(0, STEP)) if kind != 'grid' else 0
        if kind == 'lag' and s == r + m - 1:
            latency = int(1.5 * NS)        # one output lags (by more than wait for 'wide')
        keep = np.ones(stamps.size, dtype=bool)
        if kind in ('drops', 'gaps', 'nan', 'messy'):
            keep &= rng.random(stamps.size) > 0.1
        if kind in ('gaps', 'messy') or (kind == 'output_gap' and s >= r):
            a = int(rng.integers(0, stamps.size // 2))
            keep[a:a + int(rng.integers(3, 25))] = False
        if kind == 'late_start' and s >= r:
            keep[:int(rng.integers(20, 60))] = False   # outputs start well after the inputs
        if kind == 'early_outputs' and s < r:
            keep[:int(rng.integers(20, 60))] = False   # inputs start well after the outputs
        stamps, values = stamps[keep], values[keep]
        if kind in ('nan', 'messy'):
            values[rng.random(values.size) < 0.05] = np.nan
        # each topic's messages arrive in stamp order (one publisher, one reliable link)
        arrival = np.maximum.accumulate(stamps + latency + rng.integers(0, STEP // 2,
                                                                        stamps.size))
        per_signal.append([(int(a), s, int(t), float(v))
                           for a, t, v in zip(arrival, stamps, values)])
    events = sorted((e for sig in per_signal for e in sig), key=lambda e: (e[0], e[1]))
    events = [(s, t, v) for _, s, t, v in events]
    if kind in ('duplicate', 'messy'):
        i = int(rng.integers(10, len(events) - 10))
        events.insert(i + 1, events[i])
    if kind in ('swapped', 'messy'):
        i = int(rng.integers(10, len(events) - 10))
        j = next(k for k in range(i + 1, len(events)) if events[k][0] == events[i][0])
        events[i], events[j] = events[j], events[i]
    if kind == 'late':
        # one output value arrives 3 s (more than wait) late, its signal silent meanwhile
        i = next(k for k in range(len(events) // 2, len(events)) if events[k][0] == r + m - 1)
        s, t, v = events[i]
        rest = [e for e in events[i + 1:] if not (e[0] == s and e[1] < t + 3 * NS)]
        cut = next(k for k, e in enumerate(rest) if e[1] >= t + 3 * NS)
        events = events[:i] + rest[:cut] + [(s, t, v)] + rest[cut:]
    if kind == 'reset':
        half = len(events) // 2
        events = events[:half] + [(s, t - 30 * NS, v) for s, t, v in events[half:]]
    return events


SETTINGS = {
    'nearest': SamplerSettings(dt=DT, tolerance=0.1, max_gap=1.0, wait=2.0),
    'linear': SamplerSettings(dt=DT, tolerance=0.1, mode='linear', max_gap=1.0, wait=2.0),
    'nearest-wide': SamplerSettings(dt=DT, tolerance=0.25, max_gap=0.6, wait=0.6),
}
# streams the vectorised path must take (not only hand over)
VECTORISED = ('grid', 'jitter', 'drops', 'nan', 'late_start', 'early_outputs', 'lag',
              'output_gap', 'gaps', 'duplicate', 'swapped')
# what the vectorised path hands over to the streaming sampler (a value far back in time: a
# stray or a time reset, told apart by the messages held after it)
HANDED_OVER = ('late', 'time_reset', 'out_of_order')
KINDS = VECTORISED + ('late', 'messy', 'reset')


@pytest.mark.parametrize('mode', list(SETTINGS), ids=list(SETTINGS))
@pytest.mark.parametrize('kind', KINDS, ids=KINDS)
@pytest.mark.parametrize('shape', [(1, 2), (2, 3)], ids=['r1m2', 'r2m3'])
def test_whole_read_equals_the_streaming_sampler(mode, kind, shape):
    r, m = shape
    settings = SETTINGS[mode]
    taken = 0
    for seed in range(6):
        rng = np.random.default_rng([seed, KINDS.index(kind), r, len(mode)])
        events = stream(rng, r, m, kind)
        sig, stamp, value = as_arrays(events)
        fast = _sample_fast(settings.resolved(), r, m, sig, stamp, value)
        ref = reference(settings, r, m, events)
        counts = ref[2]
        if fast is not None:
            taken += 1
            assert_same(fast, settings, r, m, events, ref)
        elif mode != 'nearest-wide' and not any(counts[k] for k in HANDED_OVER):
            # (with a wait of 0.6 s an instant can be produced before an output's value that
            # arrives later and is not late: handed over rightly, and not seen in the counts)
            pytest.fail(f'seed {seed}: a read without late or reordered values was handed '
                        f'over ({counts})')
        assert_same(sample_all(settings, r, m, sig, stamp, value), settings, r, m, events, ref)
    if kind in VECTORISED and not (mode == 'nearest-wide' and kind == 'lag'):
        assert taken >= 3, f'the vectorised path took only {taken} of 6 {kind} streams'
    if kind == 'reset':
        assert counts['time_reset'] > 0
    if kind == 'late':
        assert counts['late'] > 0
        assert taken == 0, 'late values: the vectorised path must hand these over'


@pytest.mark.parametrize('case', ['empty', 'no-input', 'one-value', 'all-nan', 'huge-stamps'],
                         ids=['empty', 'no-input', 'one-value', 'all-nan', 'huge-stamps'])
def test_degenerate_reads_equal_the_streaming_sampler(case):
    settings = SETTINGS['nearest']
    events = {
        'empty': [],
        'no-input': [(1, BASE + k * STEP, 1.0) for k in range(20)],
        'one-value': [(0, BASE, 1.0), (1, BASE, 2.0)],
        'all-nan': [(s, BASE + k * STEP, np.nan) for k in range(20) for s in (0, 1)],
        'huge-stamps': [(s, (1 << 63) + k * STEP, 1.0) for k in range(20) for s in (0, 1)],
    }[case]
    if case == 'huge-stamps':   # past int64: the streaming sampler's own integers
        batch = sample_all(settings, 1, 1, np.array([e[0] for e in events]),
                           [e[1] for e in events], np.array([e[2] for e in events]))
    else:
        batch = sample_all(settings, 1, 1, *as_arrays(events))
    assert_same(batch, settings, 1, 1, events)


def test_clean_grid_gives_the_closed_form_samples():
    """Grid data: every instant, inputs and outputs exactly the values sent at it."""
    N = 500
    events = []
    for k in range(N):
        events += [(0, BASE + k * STEP, 10.0 * k), (1, BASE + k * STEP, 100.0 * k + 1)]
    batch = _sample_fast(SETTINGS['nearest'].resolved(), 1, 1, *as_arrays(events))
    assert batch is not None
    np.testing.assert_array_equal(batch.u[:, 0], 10.0 * np.arange(N))
    np.testing.assert_array_equal(batch.y[:, 0], 100.0 * np.arange(N) + 1)
    np.testing.assert_array_equal(batch.stamp_ns, BASE + STEP * np.arange(N))
    assert batch.live == N   # the last instant is complete once its last value arrives
    # time is seconds from the origin: k * 0.2 up to the rounding of 1e-9 * k * STEP
    np.testing.assert_allclose(batch.time, DT * np.arange(N), rtol=0, atol=1e-12)
    assert _sample_stream(SETTINGS['nearest'], 1, 1, *as_arrays(events)).live == N
    # without the last output value, the last instant comes from the flush
    assert _sample_fast(SETTINGS['nearest'].resolved(), 1, 1,
                        *as_arrays(events[:-1])).live == N - 1
