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
Stamped values to samples on the model's grid: one implementation for nodes, bags and CLI.

Every signal (each model input, then each model output) delivers ``(stamp, value)`` pairs,
stamps in integer nanoseconds. The sampler turns them into samples at the grid instants
``t_k = origin + k dt`` of the current record, driven only by the stamps (never by arrival
times), so a replay at any speed gives identical samples.

Rules
-----
* **Origin.** A record starts at the first instant at which every input has a value: the
  latest of the inputs' first stamps.
* **Inputs** are held (zero-order hold, as in the discretisation): the value at ``t_k`` is the
  last message stamped at or before ``t_k``. A held value older than ``max_gap`` is *missing*.
* **Outputs** are taken at the instant: ``'nearest'`` message within ``tolerance`` of ``t_k``
  (ties: the earlier one), or ``'linear'`` interpolation between the messages either side when
  both lie within ``tolerance``. An output with no such message is *missing*: the sample is
  still produced with NaN for it (no row for that output; state and sensitivities go on).
* **When.** Sample ``k`` is produced once every signal has a message stamped at or after
  ``t_k`` (messages of one signal arrive in stamp order), or once any signal is ``wait``
  past ``t_k`` (a signal that stopped does not stall the others; a signal that merely lags
  must not lag by more than ``wait`` of stamp time, or its messages count as ``late``).
* **Missing input** at ``t_k`` (no value, a held value older than ``max_gap``, or ``t_k``
  inside a gap longer than ``max_gap`` between two messages of that input): the record ends
  before ``t_k`` (counted ``record_reset``); a new one starts where every input has a message
  after the gap, from the model's initial state.
* **Rejected messages** (dropped, counted by reason): ``non_finite`` value (or one beyond
  ``MAX_VALUE`` in magnitude); ``duplicate`` stamp
  (equal to that signal's previous stamp); ``out_of_order`` (older than that signal's previous
  stamp); ``late`` (at or before an instant already produced).
* **Time going backwards.** A stamp more than ``max_gap`` *before* that signal's previous
  stamp is held aside, not used: one stray message (a stale stamp from a buffer, a clock
  glitch) must not end a flight's record. Time went backwards (a replay restarted, the clock
  was reset) only on sustained evidence: every input has delivered at least two such
  messages, each later than the one before, or one signal's held messages span ``wait`` of
  stamp time. Then every record is closed, the sampler starts afresh (``time_reset``) and
  the held messages are taken in the order they came. A message of that signal back on its
  old time line instead shows the held ones were strays: they are dropped and counted
  ``out_of_order`` (as are any still held at the end of the data).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

from .errors import DataError
from .records import MAX_VALUE   # a larger value is refused as in a record

REASONS = ('non_finite', 'duplicate', 'out_of_order', 'late', 'time_reset', 'record_reset',
           'output_missing', 'field_missing', 'no_stamp', 'internal_error')
OUTPUT_MODES = ('nearest', 'linear')


@dataclass(frozen=True)
class SamplerSettings:
    """
    How stamped values become samples.

    Attributes
    ----------
    dt : float
        The model's sampling period (s).
    tolerance : float
        Largest distance (s) between an output message and the grid instant it is used for
        (default ``dt / 2``).
    mode : str
        ``'nearest'`` or ``'linear'``.
    max_gap : float
        Longest hold of an input (s); a longer gap ends the record. Default ``5 dt``.
    wait : float
        Longest a lagging signal is waited for (s of stamp time); default
        ``max(2 s, max_gap)``.

    """

    dt: float
    tolerance: float | None = None
    mode: str = 'nearest'
    max_gap: float | None = None
    wait: float | None = None

    def resolved(self) -> 'SamplerSettings':
        """Return a copy with defaults filled in and values checked."""
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise DataError(f'sampling period dt = {self.dt} must be a positive number')
        tol = 0.5 * self.dt if self.tolerance in (None, 0) else float(self.tolerance)
        gap = 5.0 * self.dt if self.max_gap in (None, 0) else float(self.max_gap)
        if not (tol > 0 and math.isfinite(tol)):
            raise DataError(f'output tolerance {tol} s must be a positive number')
        if not (gap >= self.dt and math.isfinite(gap)):
            raise DataError(f'max_gap {gap} s must be at least dt = {self.dt} s')
        wait = max(2.0, gap) if self.wait in (None, 0) else float(self.wait)
        if not (wait >= self.dt and math.isfinite(wait)):
            raise DataError(f'wait {wait} s must be at least dt = {self.dt} s')
        if self.mode not in OUTPUT_MODES:
            raise DataError(f'output sampling mode {self.mode!r} is unknown: use one of '
                            f'{OUTPUT_MODES}')
        return SamplerSettings(dt=float(self.dt), tolerance=tol, mode=self.mode, max_gap=gap,
                               wait=wait)


def _ns(seconds: float | None) -> int:
    """Return a resolved setting (:meth:`SamplerSettings.resolved`) in whole nanoseconds."""
    if seconds is None:
        raise ValueError('sampler settings are used before resolved()')
    return int(round(seconds * 1e9))


@dataclass(frozen=True)
class Sample:
    """
    One grid instant.

    Attributes
    ----------
    stamp_ns : int
        The instant (same clock as the message stamps).
    u : ndarray (r,)
    y : ndarray (m,)
        NaN where an output is missing.
    record : int
        Record counter (increments at every new record, first record 0).
    index : int
        Sample index within the record.
    time : float
        Seconds since the first record's origin (monotonic within a record).

    """

    stamp_ns: int
    u: np.ndarray
    y: np.ndarray
    record: int
    index: int
    time: float


#: accepted (stamp, value) pairs each signal remembers, to tell a repeated stamp that carries
#: another value (two sources disagreeing) from a plain duplicate
RECENT = 32


class _Signal:
    __slots__ = ('buf', 'latest', 'recent')

    def __init__(self) -> None:
        self.buf: deque[tuple[int, float]] = deque()
        self.latest: int | None = None
        self.recent: deque[tuple[int, float]] = deque(maxlen=RECENT)


class Sampler:
    """
    Grid sampler for ``n_inputs`` inputs and ``n_outputs`` outputs.

    Signals are numbered inputs first (0 .. r-1), then outputs (r .. r+m-1).

    Parameters
    ----------
    settings : SamplerSettings
    n_inputs, n_outputs : int
    names : sequence of str, optional
        Signal names for messages.

    """

    def __init__(self, settings: SamplerSettings, n_inputs: int, n_outputs: int,
                 names: Sequence[str] | None = None) -> None:
        self.settings = settings.resolved()
        self.r, self.m = int(n_inputs), int(n_outputs)
        if self.r < 1:
            raise DataError('the sampler needs at least one input signal')
        self.names = list(names) if names is not None else (
            [f'u{j}' for j in range(self.r)] + [f'y{o}' for o in range(self.m)])
        self.dt_ns = _ns(self.settings.dt)
        self.tol_ns = _ns(self.settings.tolerance)
        self.gap_ns = _ns(self.settings.max_gap)
        self.wait_ns = _ns(self.settings.wait)
        self.counts = dict.fromkeys(REASONS, 0)
        # per signal: rejected messages (duplicate or out of order) whose stamp equals one of
        # the signal's last RECENT accepted stamps but whose value differs: two publishers (or
        # a replay and a live source) disagreeing about the same instant
        self.conflicts = [0] * (self.r + self.m)
        self.accepted = 0
        self.produced = 0
        self.records = 0
        self._epoch: int | None = None
        self._reset_all()

    # ------------------------------------------------------------------ state
    def _reset_all(self) -> None:
        self._sig = [_Signal() for _ in range(self.r + self.m)]
        # messages more than max_gap before their signal's latest, per signal, held until
        # they prove a time reset or strays
        self._back: list[list[tuple[int, float, int]]] = [[] for _ in self._sig]
        # messages more than max_gap after every signal's latest, held until a second one
        # near them confirms the jump (a new flight later on) or one on the current time line
        # shows them to be strays (a corrupt stamp in the future)
        self._ahead: list[tuple[int, int, float]] = []
        self._replaying = False
        self._arrivals = 0
        self._origin: int | None = None
        self._k = 0
        self._last_done: int | None = None   # last instant produced (or given up)
        self._epoch = None
        self.first_stamp: int | None = None   # the first accepted stamp on this time line

    def reject(self, reason: str) -> None:
        """Count a message rejected before it reached the sampler (e.g. ``field_missing``)."""
        self.counts[reason] += 1

    @property
    def last_instant(self) -> int | None:
        """Return the last grid instant produced (or given up at a gap); None before the first."""
        return self._last_done

    def latest_stamps(self) -> list[int | None]:
        """Return each signal's latest accepted stamp (None: none yet on this time line)."""
        return [s.latest for s in self._sig]

    @property
    def rejected(self) -> int:
        """Return the messages dropped (every reason except the sample-level ones)."""
        return sum(v for k, v in self.counts.items()
                   if k not in ('record_reset', 'output_missing', 'time_reset'))

    # ------------------------------------------------------------------ input
    def add(self, signal: int, stamp_ns: int, value: float) -> list[Sample]:
        """Add one stamped value; returns the samples that became complete (maybe none)."""
        sig = self._sig[signal]
        stamp = int(stamp_ns)
        v = float(value)
        if not (math.isfinite(v) and abs(v) <= MAX_VALUE):
            self.counts['non_finite'] += 1       # beyond a record's values too
            return []
        if not self._replaying:
            held = self._hold_ahead(signal, stamp, v)
            if held is not None:
                return held
        back = self._back[signal]
        if sig.latest is not None and sig.latest - stamp > self.gap_ns:
            # far back in time: a stray, or the start of a new time line
            if back and stamp <= back[-1][0]:
                self.counts['out_of_order'] += 1     # out of order on the new time line
                return []
            self._arrivals += 1
            back.append((stamp, v, self._arrivals))
            return self._time_reset() if self._went_back() else []
        if back:
            # back on the old time line: the held messages were strays
            self.counts['out_of_order'] += len(back)
            back.clear()
        if sig.latest is not None and stamp <= sig.latest:
            self.counts['duplicate' if stamp == sig.latest else 'out_of_order'] += 1
            for t_seen, v_seen in sig.recent:
                if t_seen == stamp:
                    if v_seen != v:
                        self.conflicts[signal] += 1
                    break
            return []
        if self._last_done is not None and stamp <= self._last_done:
            self.counts['late'] += 1
            return []
        sig.buf.append((stamp, v))
        sig.recent.append((stamp, v))
        sig.latest = stamp
        if self.first_stamp is None:
            self.first_stamp = stamp
        self.accepted += 1
        return self._advance(force_end=False)

    def _hold_ahead(self, signal: int, stamp: int, v: float) -> list[Sample] | None:
        """
        Hold a message far ahead of every signal; return the samples it lets out, or None.

        None: the message is on the current time line (the held ones, if any, were strays:
        counted ``out_of_order`` and dropped) and goes on as usual. Held messages within
        ``max_gap`` of each other from every input (two at least) confirm the jump: all are
        taken, in arrival order.
        """
        known = [s.latest for s in self._sig if s.latest is not None]
        if not known or stamp <= max(known) + self.gap_ns:
            if self._ahead:
                self.counts['out_of_order'] += len(self._ahead)
                self._ahead.clear()
            return None
        if self._ahead and abs(stamp - self._ahead[-1][1]) > self.gap_ns:
            self.counts['out_of_order'] += len(self._ahead)    # another future: a stray
            self._ahead.clear()
        self._ahead.append((signal, stamp, v))
        # confirmed by every input (a new flight's inputs come with it); outputs alone, however
        # many, are a burst of strays
        if len(self._ahead) < 2 or not set(range(self.r)) <= {sig for sig, _, _ in self._ahead}:
            return []
        held, self._ahead = self._ahead, []
        self._replaying = True
        try:
            return [x for sig, t, val in held for x in self.add(sig, t, val)]
        finally:
            self._replaying = False

    def flush(self) -> list[Sample]:
        """Produce, at the end of the data, every instant the data still determines."""
        self.counts['out_of_order'] += len(self._ahead)   # a jump never confirmed: strays
        self._ahead.clear()
        for back in self._back:    # held back to the end without proving a time reset
            self.counts['out_of_order'] += len(back)
            back.clear()
        return self._advance(force_end=True)

    def _went_back(self) -> bool:
        """Tell whether the held messages prove that time went backwards."""
        if all(len(b) >= 2 for b in self._back[:self.r]):
            return True
        return any(b and b[-1][0] - b[0][0] >= self.wait_ns for b in self._back)

    def _time_reset(self) -> list[Sample]:
        """Start afresh and take the held messages in the order they came."""
        held = sorted(((a, i, t, v) for i, b in enumerate(self._back) for t, v, a in b))
        self.counts['time_reset'] += 1
        self._reset_all()
        out: list[Sample] = []
        for _, i, t, v in held:
            out.extend(self.add(i, t, v))
        return out

    # ------------------------------------------------------------------ grid
    def _start(self) -> int | None:
        """Start a record: return its origin (None: an input has no value yet)."""
        inputs = self._sig[:self.r]
        if any(not s.buf for s in inputs):
            # waiting for an input that has not started: keep only the last max_gap of the others
            for s in self._sig:
                latest = s.latest
                while (latest is not None and len(s.buf) > 1
                       and latest - s.buf[0][0] > self.wait_ns + self.tol_ns):
                    s.buf.popleft()
            return None
        origin = max(s.buf[0][0] for s in inputs)
        # an input value stamped more than max_gap before the origin is stale: drop it
        for s in inputs:
            while len(s.buf) > 1 and s.buf[1][0] <= origin:
                s.buf.popleft()
        if any(origin - s.buf[0][0] > self.gap_ns for s in inputs):
            for s in inputs:
                while s.buf and origin - s.buf[0][0] > self.gap_ns:
                    s.buf.popleft()
            return self._start()
        self._origin = origin
        self._k = 0
        if self._epoch is None:
            self._epoch = origin
        self.records += 1
        return origin

    def _advance(self, force_end: bool) -> list[Sample]:
        out: list[Sample] = []
        while True:
            origin = self._origin if self._origin is not None else self._start()
            if origin is None:
                return out
            t = origin + self._k * self.dt_ns
            latest = [s.latest if s.latest is not None else -(1 << 62) for s in self._sig]
            newest = max(latest)
            ready = all(x >= t for x in latest) or newest >= t + self.wait_ns
            if not ready:
                if not force_end or newest < t:
                    return out
            u = self._inputs_at(t, newest)
            if u is None:
                if force_end and not ready:
                    return out
                self._end_record(t)
                continue
            out.append(self._sample_at(t, u))

    def _inputs_at(self, t: int, newest: int) -> np.ndarray | None:
        """
        Return the inputs held at ``t`` (None: one is missing, its hold spans a gap).

        An input with no message after ``t`` yet spans a gap when another signal has a message
        (``newest``) more than ``max_gap`` after the input's last: the input fell silent while
        the others went on (the end of a flight, before the next one's inputs arrive), as its
        next message, when it comes, would show. Without this the samples after a flight's end
        would depend on which topic's message of the next flight arrived first.
        """
        u = np.empty(self.r)
        for j in range(self.r):
            prev = self._prev(self._sig[j], t)
            nxt = self._next(self._sig[j], t + 1)
            if (prev is None or t - prev[0] > self.gap_ns
                    or (nxt is not None and nxt[0] - prev[0] > self.gap_ns)
                    or (nxt is None and newest - prev[0] > self.gap_ns)):
                return None
            u[j] = prev[1]
        return u

    def _end_record(self, t: int) -> None:
        """End the record at the instant ``t`` (an input is missing there)."""
        self._last_done = t
        self._origin = None
        self.counts['record_reset'] += 1
        # the next record starts after the gap: drop every input value up to t
        for s in self._sig[:self.r]:
            while s.buf and s.buf[0][0] <= t:
                s.buf.popleft()
        for s in self._sig[self.r:]:
            self._prune(s, t)

    def _sample_at(self, t: int, u: np.ndarray) -> Sample:
        """Produce the instant ``t`` with the inputs ``u``: the outputs sampled there."""
        y = np.empty(self.m)
        for o in range(self.m):
            y[o] = self._output(self._sig[self.r + o], t)
        nmiss = int(np.count_nonzero(np.isnan(y)))
        if nmiss:
            self.counts['output_missing'] += nmiss
        epoch = self._epoch
        assert epoch is not None  # set by the first _start()
        sample = Sample(stamp_ns=t, u=u, y=y, record=self.records - 1, index=self._k,
                        time=(t - epoch) * 1e-9)
        self.produced += 1
        self._last_done = t
        self._k += 1
        for s in self._sig:
            self._prune(s, t)
        return sample

    @staticmethod
    def _prev(sig: _Signal, t: int) -> tuple[int, float] | None:
        best = None
        for item in sig.buf:
            if item[0] <= t:
                best = item
            else:
                break
        return best

    @staticmethod
    def _next(sig: _Signal, t: int) -> tuple[int, float] | None:
        for item in sig.buf:
            if item[0] >= t:
                return item
        return None

    def _output(self, sig: _Signal, t: int) -> float:
        prev, nxt = self._prev(sig, t), self._next(sig, t)
        tol = self.tol_ns
        if prev is not None and prev[0] == t:
            return prev[1]
        if self.settings.mode == 'linear':
            if prev is None or nxt is None or t - prev[0] > tol or nxt[0] - t > tol:
                return math.nan
            w = (t - prev[0]) / (nxt[0] - prev[0])
            return prev[1] + w * (nxt[1] - prev[1])
        cands = [c for c in (prev, nxt) if c is not None and abs(c[0] - t) <= tol]
        if not cands:
            return math.nan
        return min(cands, key=lambda c: (abs(c[0] - t), c[0]))[1]

    @staticmethod
    def _prune(sig: _Signal, t: int) -> None:
        """Keep the last message at or before ``t`` and everything after it."""
        buf = sig.buf
        while len(buf) > 1 and buf[1][0] <= t:
            buf.popleft()


# ---------------------------------------------------------------------- batch (a whole read)
@dataclass(frozen=True)
class SampledBatch:
    """
    The samples of a whole read (e.g. a bag), as arrays.

    Attributes
    ----------
    stamp_ns : ndarray (N,) of int64
    u : ndarray (N, r)
    y : ndarray (N, m)
    record : ndarray (N,) of int64
    time : ndarray (N,)
        As in :class:`Sample`.
    live : int
        How many of the samples were complete before the end of the data (the rest came from
        :meth:`Sampler.flush`).
    counts : dict
        Rejections and events by reason, as :attr:`Sampler.counts`.

    """

    stamp_ns: np.ndarray
    u: np.ndarray
    y: np.ndarray
    record: np.ndarray
    time: np.ndarray
    live: int
    counts: dict


def sample_all(settings: SamplerSettings, n_inputs: int, n_outputs: int,
               signal: np.ndarray, stamp_ns: np.ndarray, value: np.ndarray) -> SampledBatch:
    """
    Sample a whole read at once: the same samples as :class:`Sampler` fed in that order.

    ``signal``, ``stamp_ns`` and ``value`` are the ``add`` calls in arrival order. The common
    case (every signal's stamps increasing, no input gap longer than ``max_gap`` inside the
    record, no late message, no signal whose next message would still have counted when an
    instant was produced without it) is computed with array operations; anything else is fed
    through a :class:`Sampler` message by message. Both give the same samples and counts, bit
    for bit.
    """
    if isinstance(stamp_ns, np.ndarray) and stamp_ns.dtype == np.int64:
        fast = _sample_fast(settings.resolved(), int(n_inputs), int(n_outputs),
                            np.asarray(signal, dtype=np.int64), stamp_ns,
                            np.asarray(value, dtype=np.float64))
        if fast is not None:
            return fast
    return _sample_stream(settings, n_inputs, n_outputs, signal, stamp_ns, value)


def _sample_stream(settings: SamplerSettings, n_inputs: int, n_outputs: int,
                   signal, stamp_ns, value) -> SampledBatch:
    """Feed the values one by one through a :class:`Sampler` (the reference)."""
    sampler = Sampler(settings, n_inputs, n_outputs)
    out: list[Sample] = []
    add = sampler.add
    stamps = stamp_ns.tolist() if isinstance(stamp_ns, np.ndarray) else list(stamp_ns)
    for s, t, v in zip(np.asarray(signal).tolist(), stamps,
                       np.asarray(value, dtype=np.float64).tolist()):
        out.extend(add(s, t, v))
    live = len(out)
    out.extend(sampler.flush())
    r, m = sampler.r, sampler.m
    instants = [s.stamp_ns for s in out]
    try:
        stamps = np.array(instants, dtype=np.int64)
    except OverflowError:   # past int64 nanoseconds: kept as Python integers
        stamps = np.array(instants, dtype=object)
    return SampledBatch(
        stamp_ns=stamps,
        u=np.array([s.u for s in out]).reshape(len(out), r),
        y=np.array([s.y for s in out]).reshape(len(out), m),
        record=np.array([s.record for s in out], dtype=np.int64),
        time=np.array([s.time for s in out], dtype=np.float64),
        live=live, counts=dict(sampler.counts))


_NONE = -(1 << 62)


def _sample_fast(st: SamplerSettings, r: int, m: int, sig: np.ndarray, stamp: np.ndarray,
                 value: np.ndarray) -> SampledBatch | None:
    """
    Sample with array operations; return None when the data leave the case it covers.

    It follows :class:`Sampler` step by step: the values it rejects without a change of state
    (non-finite) are counted and dropped. A value more than ``max_gap`` before its signal's
    latest (a stray or a time reset, told apart only by the values held after it) and late
    values are left to the streaming sampler.
    """
    S = r + m
    gap = _ns(st.max_gap)
    counts = dict.fromkeys(REASONS, 0)
    finite = np.isfinite(value) & (np.abs(value) <= MAX_VALUE)
    counts['non_finite'] = int(np.count_nonzero(~finite))
    if not finite.all():
        sig, stamp, value = sig[finite], stamp[finite], value[finite]
    A = sig.size
    if A == 0 or sig.min() < 0 or sig.max() >= S:
        return None
    if _time_reset(sig, stamp, S, gap) < A:
        # a value far back in time: a stray or a time reset, which only the held messages
        # that follow tell apart (the streaming sampler's rule)
        return None
    grids, us, ys, recs, times = [], [], [], [], []
    live = base = 0
    b = 0
    while b < A:
        e = b + _time_reset(sig[b:], stamp[b:], S, gap)
        piece = _sample_piece(st, r, m, sig[b:e], stamp[b:e], value[b:e])
        if piece is None:
            return None
        grid, u, y, rec, time, n_live, n_records, piece_counts = piece
        if e < A:     # the time reset drops what only the flush would have given
            grid, u, y, rec, time = grid[:n_live], u[:n_live], y[:n_live], rec[:n_live], \
                time[:n_live]
            counts['time_reset'] += 1
        for k, v in piece_counts.items():
            counts[k] += v
        grids.append(grid)
        us.append(u)
        ys.append(y)
        recs.append(rec + base)
        times.append(time)
        live += n_live
        base += n_records
        b = e
    grid = np.concatenate(grids)
    if grid.size == 0:
        return None
    y = np.concatenate(ys)
    counts['output_missing'] = int(np.count_nonzero(np.isnan(y)))
    return SampledBatch(stamp_ns=grid, u=np.concatenate(us), y=y, record=np.concatenate(recs),
                        time=np.concatenate(times), live=live, counts=counts)


def _time_reset(sig: np.ndarray, stamp: np.ndarray, S: int, gap: int) -> int:
    """Return the index of the first value more than ``gap`` before its signal's latest."""
    A = sig.size
    first = A
    order = np.argsort(sig, kind='stable')
    bounds = np.searchsorted(sig[order], np.arange(S + 1))
    for s in range(S):
        p = order[bounds[s]:bounds[s + 1]]
        t = stamp[p]
        if t.size > 1 and not (t[1:] > t[:-1]).all():
            back = np.flatnonzero(np.maximum.accumulate(t)[:-1] - t[1:] > gap)
            if back.size:
                first = min(first, int(p[1 + int(back[0])]))
    return first


class _HandOver(Exception):
    """The values leave the case :func:`_sample_piece` covers: the streaming sampler takes them."""


def _repeats(S: int, gap: int, sig: np.ndarray, stamp: np.ndarray,
             counts: dict[str, int]) -> np.ndarray:
    """
    Return the arrivals to drop: a value stamped at or before its signal's latest.

    Duplicates and values out of order are dropped without a change of state (and counted);
    one more than ``max_gap`` before the latest is a time reset (handed over).
    """
    order = np.argsort(sig, kind='stable')
    bounds = np.searchsorted(sig[order], np.arange(S + 1))
    drop = np.zeros(sig.size, dtype=bool)
    for s in range(S):
        p = order[bounds[s]:bounds[s + 1]]
        t = stamp[p]
        if t.size > 1 and not (t[1:] > t[:-1]).all():
            before = np.maximum.accumulate(t)[:-1]
            dup, back = t[1:] == before, t[1:] < before
            if np.any(before[back] - t[1:][back] > gap):
                raise _HandOver
            counts['duplicate'] += int(np.count_nonzero(dup))
            counts['out_of_order'] += int(np.count_nonzero(back))
            drop[p[1:][dup | back]] = True
    return drop


def _latest_range(stamp: np.ndarray, pos: list[np.ndarray], ts: list[np.ndarray]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Return the lowest and the highest of the signals' latest stamps after each arrival."""
    A = stamp.size
    hi = np.maximum.accumulate(stamp)
    lo = np.full(A, -_NONE, dtype=np.int64)
    each = np.empty(A, dtype=np.int64)
    for p, t in zip(pos, ts):
        each.fill(_NONE)
        each[p] = t
        np.maximum.accumulate(each, out=each)
        np.minimum(lo, each, out=lo)
    return lo, hi


def _latest(pos: np.ndarray, ts: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Return a signal's latest stamp after the arrivals ``at`` (``_NONE`` before its first)."""
    i = np.searchsorted(pos, at, side='right') - 1
    if ts.size == 0:
        return np.full(np.shape(at), _NONE, dtype=np.int64)
    return np.where(i >= 0, ts[np.maximum(i, 0)], _NONE)


def _after_reset(start: list[int], ts: list[np.ndarray], r: int, t_r: int) -> None:
    """
    Advance ``start`` past a record reset at ``t_r``.

    The reset drops every input value up to ``t_r``, and every output value before the last
    one at or before ``t_r``.
    """
    for j in range(r):
        start[j] = max(start[j], int(np.searchsorted(ts[j], t_r, side='right')))
    for o in range(r, len(ts)):
        start[o] = max(start[o], int(np.searchsorted(ts[o], t_r, side='right')) - 1)


def _record_origin(start: list[int], pos: list[np.ndarray], ts: list[np.ndarray], r: int,
                   a_r: int, keep: int, gap: int, newest: int) -> tuple[int, int, int]:
    """
    Return the arrival that starts a record, its origin and where its first input gap begins.

    The origin is set at the arrival at which the last input has a value; until then every
    buffer keeps only the last ``keep`` (wait + tolerance) of its stamps (``start`` advances).
    """
    S = len(ts)
    p0 = max(a_r, max(int(pos[j][start[j]]) for j in range(r)))
    if p0 > a_r and p0 >= 1:
        for s in range(S):
            last = int(_latest(pos[s], ts[s], np.array(p0 - 1)))
            if last != _NONE:
                start[s] = max(start[s], int(np.searchsorted(ts[s], last - keep, side='left')))
    origin = max(int(ts[j][start[j]]) for j in range(r))
    gap_end = newest
    for j in range(r):
        t = ts[j]
        i = int(np.searchsorted(t, origin, side='right')) - 1
        # the streaming sampler sees the values arrived by then: the last of them at or
        # before the origin must not be stale (a later one may still arrive and be used)
        arrived = int(np.searchsorted(pos[j], p0, side='right'))
        if origin - int(t[min(i, arrived - 1)]) > gap:
            raise _HandOver              # a stale input at the origin
        big = np.flatnonzero(np.diff(t[i:]) > gap)
        if big.size:
            gap_end = min(gap_end, int(t[i + int(big[0])]))
    return p0, origin, gap_end


def _produced(grid: np.ndarray, lo: np.ndarray, hi: np.ndarray, wait: int, p0: int
              ) -> np.ndarray:
    """
    Return the arrival at which each instant is produced (``A``: after the end of the values).

    Every signal has reached the instant then, or one is ``wait`` past it; not before the
    record's first arrival ``p0``.
    """
    when = np.minimum(np.searchsorted(lo, grid, side='left'),
                      np.searchsorted(hi, grid + wait, side='left'))
    np.maximum(when, p0, out=when)
    return when


def _record_grid(origin: int, dt: int, K: int, K_all: int,
                 produced: tuple[np.ndarray, np.ndarray, int, int], pos: list[np.ndarray],
                 ts: list[np.ndarray], vs: list[np.ndarray], r: int, gap: int
                 ) -> tuple[np.ndarray, ...]:
    """
    Return a record's first ``K`` instants (all ``K_all`` when no input is missing in them).

    With, per instant, the arrival that produces it (:func:`_produced` of ``produced``), the
    last arrival seen then, the held inputs and where one is missing (:func:`_held_inputs`).
    """
    lo, hi, wait, p0 = produced
    while True:
        grid = origin + dt * np.arange(K, dtype=np.int64)
        when = _produced(grid, lo, hi, wait, p0)
        at = np.minimum(when, lo.size - 1)
        u, seen = _held_inputs(grid, at, hi[at], pos, ts, vs, r, gap)
        if seen.any() or K == K_all:
            return grid, when, at, u, seen
        K = K_all


def _held_inputs(grid: np.ndarray, at: np.ndarray, newest: np.ndarray, pos: list[np.ndarray],
                 ts: list[np.ndarray], vs: list[np.ndarray], r: int, gap: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the inputs held at the instants and where an input is missing.

    Missing where the hold is longer than max_gap, or where the instant lies in a longer gap
    and the value after it had arrived when the instant was produced (the streaming sampler
    sees only what arrived), or where no value after it had arrived yet and another signal's
    latest (``newest`` then) was more than max_gap past the input's last.
    """
    u = np.empty((grid.size, r))
    seen = np.zeros(grid.size, dtype=bool)
    for j in range(r):
        t = ts[j]
        ip = np.searchsorted(t, grid, side='right') - 1
        inx = np.searchsorted(t, grid + 1, side='left')
        nx = np.minimum(inx, t.size - 1)
        arrived = (inx < t.size) & (pos[j][nx] <= at)
        in_gap = arrived & (t[nx] - t[ip] > gap)
        silent = ~arrived & (newest - t[ip] > gap)
        seen |= (grid - t[ip] > gap) | in_gap | silent
        u[:, j] = vs[j][ip]
    return u, seen


def _output_column(mode: str, tol: int, t: np.ndarray, v: np.ndarray, grid: np.ndarray,
                   ahead: np.ndarray, live: np.ndarray) -> np.ndarray:
    """
    Return one output at the instants ``grid`` from its values ``v`` stamped ``t``.

    ``ahead``: the output's latest stamp had reached the instant when it was produced;
    ``live``: the instant was produced before the end of the values.
    """
    if t.size == 0:
        return np.full(grid.size, np.nan)
    ip = np.searchsorted(t, grid, side='right') - 1
    inx = np.searchsorted(t, grid, side='left')
    has_p, has_n = ip >= 0, inx < t.size
    pt = np.where(has_p, t[np.maximum(ip, 0)], _NONE)
    nt = np.where(has_n, t[np.minimum(inx, t.size - 1)], -_NONE)
    pv, nv = v[np.maximum(ip, 0)], v[np.minimum(inx, t.size - 1)]
    # an instant produced before this output's next value arrived must not need it
    if np.any(live & ~ahead & has_n & (nt - grid <= tol)):
        raise _HandOver
    dp, dn = grid - pt, nt - grid
    exact = has_p & (dp == 0)
    if mode == 'linear':
        ok = has_p & has_n & (dp <= tol) & (dn <= tol) & ~exact
        w = np.where(ok, dp, 0).astype(np.float64) / np.where(
            ok, nt - pt, 1).astype(np.float64)
        lin = pv + w * (nv - pv)
        return np.where(exact, pv, np.where(ok, lin, np.nan))
    use_p = has_p & (dp <= tol) & (~has_n | (dn > tol) | (dp <= dn))
    use_n = ~use_p & has_n & (dn <= tol)
    return np.where(use_p, pv, np.where(use_n, nv, np.nan))


def _check_late(done_t: list[np.ndarray], done_a: list[np.ndarray], stamp: np.ndarray) -> None:
    """Hand over a late value (at or before an instant already produced or given up)."""
    if done_t:
        dts, das = np.concatenate(done_t), np.concatenate(done_a)
        done = np.searchsorted(das, np.arange(stamp.size) - 1, side='right')
        has = done > 0
        if np.any(stamp[has] <= dts[done[has] - 1]):
            raise _HandOver


def _joined(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]], epoch: int | None,
            r: int, m: int, live: int, counts: dict[str, int]) -> tuple:
    """Return the records' instants, u, y, record numbers and times, one after the other."""
    if not parts:
        return (np.zeros(0, dtype=np.int64), np.zeros((0, r)), np.zeros((0, m)),
                np.zeros(0, dtype=np.int64), np.zeros(0), 0, 0, counts)
    grid = np.concatenate([p[0] for p in parts])
    assert epoch is not None  # set by the first part
    return (grid, np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts]),
            np.concatenate([np.full(p[0].size, p[3], dtype=np.int64) for p in parts]),
            (grid - epoch).astype(np.float64) * 1e-9, live, len(parts), counts)


def _sample_piece(st: SamplerSettings, r: int, m: int, sig: np.ndarray, stamp: np.ndarray,
                  value: np.ndarray) -> tuple | None:
    """
    Sample finite values from a fresh sampler on; None when the streaming one must do it.

    Record by record: the grid instants, when each one is produced (the arrival at which
    every signal has reached it, or one is ``wait`` past it), where an input gap ends the
    record, and the checks that the streaming state at each of those arrivals would have given
    the same values. Returns the instants, u, y, record numbers (from 0), times, how many
    instants were produced before the end of the values, how many records started, and the
    counts.
    """
    S = r + m
    dt, tol = _ns(st.dt), _ns(st.tolerance)
    gap, wait = _ns(st.max_gap), _ns(st.wait)
    counts = dict.fromkeys(('duplicate', 'out_of_order', 'record_reset'), 0)
    try:
        drop = _repeats(S, gap, sig, stamp, counts)
        if drop.any():
            keep = ~drop
            sig, stamp, value = sig[keep], stamp[keep], value[keep]
        A = sig.size
        pos = [np.flatnonzero(sig == s) for s in range(S)]   # arrival indices per signal
        ts = [stamp[p] for p in pos]
        vs = [value[p] for p in pos]
        lo, hi = _latest_range(stamp, pos, ts)
        newest = int(hi[-1])
        start = [0] * S          # first value of each signal still buffered
        a_r, t_r = -1, None      # arrival and instant of the last record reset
        epoch: int | None = None
        parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []
        done_t: list[np.ndarray] = []     # instants produced or given up, and the arrival when
        done_a: list[np.ndarray] = []
        live = 0
        while True:
            if t_r is not None:
                _after_reset(start, ts, r, t_r)
            if any(start[j] >= ts[j].size for j in range(r)):
                break                        # an input without a value after the last reset
            p0, origin, gap_end = _record_origin(start, pos, ts, r, a_r, wait + tol, gap,
                                                 newest)
            if epoch is None:
                epoch = origin
            # the instants up to the end of the data, or (first) just past the first input gap
            K_all = (newest - origin) // dt + 1
            K = min(K_all, max(1, (gap_end - origin) // dt + 2))
            grid, when, at, u, seen = _record_grid(origin, dt, K, K_all, (lo, hi, wait, p0),
                                                   pos, ts, vs, r, gap)
            k_end = grid.size
            reset = False
            if seen.any():
                k_end = int(np.argmax(seen))
                reset = bool(when[k_end] < A)
            grid_r, when_r, u, at = grid[:k_end], when[:k_end], u[:k_end], at[:k_end]
            y = np.column_stack([
                _output_column(st.mode, tol, ts[o][start[o]:], vs[o][start[o]:], grid_r,
                               _latest(pos[o], ts[o], at) >= grid_r, when_r < A)
                for o in range(r, S)]) if m else np.empty((k_end, 0))
            parts.append((grid_r, u, y, len(parts)))
            n_live = int(np.count_nonzero(when_r < A))
            live += n_live
            done_t.append(grid_r[:n_live])
            done_a.append(when_r[:n_live])
            if not reset:
                break
            counts['record_reset'] += 1
            a_r, t_r = int(when[k_end]), int(grid[k_end])
            done_t.append(grid[k_end:k_end + 1])
            done_a.append(when[k_end:k_end + 1])
        _check_late(done_t, done_a, stamp)
    except _HandOver:
        return None
    return _joined(parts, epoch, r, m, live, counts)
