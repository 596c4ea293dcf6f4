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
Streaming estimator: ingest samples one at a time, estimate on demand.

Ingest stores what a sample is (its time, inputs and outputs, NaN for a missing or masked
output) in preallocated float64 arrays that grow geometrically: 8 (1 + r + m) bytes a sample,
40 for the F-16 model, whatever the number of uncertain entries. Everything else (the nominal
response, the sensitivities, the rows) is recomputed at solve time, under the model the solve
needs. :meth:`StreamingEstimator.snapshot` returns read-only views of the samples so far;
:meth:`StreamingEstimator.estimate` solves on a snapshot without touching the ingest state, so
a worker thread can solve while samples keep arriving.

A solve is the batch estimate on the snapshot's samples (:func:`solve_samples`), with two
differences that leave its result where the batch estimate's is (within the correction's
convergence tolerance; tests): the correction iterations start from the previous solve's
correction (warm start), and the tolerance LP's constraint generation starts from the rows the
previous solve's LP held. It is the estimate loop
(:func:`modelerr_ros.core.solver.run_estimate`) over a :class:`SampleSource`: the nominal
response and the sensitivities are simulated a segment at a time (open loop:
:func:`simulate_segments`; with an observer, the one-step predictor and its sensitivities
with the gain of the current corrected model: :func:`simulate_predictor_segments`), and the
least-squares terms and the LP rows are taken from each segment as it is made, so nothing of
size (samples x outputs x entries) but the LP rows of the last simulation is ever held. The
rows of rapid entries (windowed sums) come from the whole-record simulation instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
import json
import math
from pathlib import Path
import threading
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import numpy.typing as npt

from . import sensitivity as _sens
from .errors import DataError, EstimateError, ModelError
from .estimate import Estimate, RecordInfo
from .fileio import atomic_file
from .initial import estimate_x0
from .model import Discretization, LinearModel
from .records import DT_RTOL, Record
from .sensitivity import Sensitivities, sensitivities
from .solver import (
    _row_labeler, check_warmups, EstimateOptions, mask_warmup, RecordPart, RecordSource,
    run_estimate, sens_part,
)

SEGMENT_SAMPLES = 8192    # samples simulated at once by simulate_segments (in cache)
PREDICTOR_KEY = 'predictor'   # solve_samples' cache: the last corrected model's predictor
GROWTH = 1.5              # capacity factor of the sample arrays when full


class _Grow:
    """Append-only float64 array, grown geometrically; views handed out stay valid."""

    def __init__(self, shape: tuple[int, ...], capacity: int = 64) -> None:
        # small at first: a burst that overflows the queues leaves many short records
        self.data = np.empty((capacity,) + shape)
        self.size = 0

    def append(self, row: np.ndarray | float) -> None:
        if self.size == self.data.shape[0]:
            cap = max(int(self.data.shape[0] * GROWTH), self.data.shape[0] + 1024)
            new = np.empty((cap,) + self.data.shape[1:])
            new[:self.size] = self.data[:self.size]
            self.data = new
        self.data[self.size] = row
        self.size += 1

    def trim(self) -> None:
        """Give back the capacity past the rows held (views handed out stay valid)."""
        if self.data.shape[0] > self.size:
            self.data = self.data[:self.size].copy()

    def assign(self, arr: np.ndarray) -> None:
        self.data = np.array(arr, dtype=float)
        self.size = self.data.shape[0]

    def view(self, n: int) -> np.ndarray:
        v = self.data[:n].view()
        v.setflags(write=False)
        return v

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes)


@dataclass(frozen=True)
class RecordRows:
    """
    Read-only snapshot of one record's samples.

    Attributes
    ----------
    record : Record
        Time, inputs, outputs (NaN: missing, or masked because not learned).
    x0 : ndarray
        The initial state (fitted to the warm-up for a record started mid-flight).
    warmup : int
        Samples at the start that only serve the initial-state fit (no rows).
    key : int
        The record's key in its estimator (never reused, not even after a reset).

    """

    record: Record
    x0: np.ndarray
    warmup: int = 0
    key: int = -1
    model: LinearModel | None = field(default=None, repr=False, compare=False)
    window: int | None = field(default=None, repr=False, compare=False)
    gain: np.ndarray | None = field(default=None, repr=False, compare=False)

    @cached_property
    def sens(self) -> Sensitivities:
        """Nominal response and sensitivities under the nominal model (computed on first use)."""
        if self.model is None:
            raise DataError('these samples carry no model to compute sensitivities with')
        rec = self.record
        if self.gain is None:
            return sensitivities(self.model, rec.u, self.x0, self.window)
        y = np.array(rec.y)
        y[:self.warmup] = np.nan       # warm-up outputs serve the fit only, no innovation
        return sensitivities(self.model, rec.u, self.x0, self.window, y=y, gain=self.gain)


class _RecordStore:
    def __init__(self, model: LinearModel, name: str, x0: np.ndarray, warmup: int = 0,
                 key: int = 0) -> None:
        self.name = name
        self.warmup = int(warmup)
        self.key = int(key)
        self.x0 = np.array(x0, dtype=float)
        self.t = _Grow(())
        self.u = _Grow((model.r,))
        self.y = _Grow((model.m,))
        self.count = 0

    def snapshot(self, model: LinearModel, window: int, gain: np.ndarray | None
                 ) -> RecordRows | None:
        n = self.count
        if n == 0:
            return None
        rec = Record(time=self.t.view(n), u=self.u.view(n), y=self.y.view(n), name=self.name)
        return RecordRows(rec, self.x0, self.warmup, self.key, model, window, gain)

    def close(self) -> None:
        """Trim the arrays to the samples held: a closed record takes no more."""
        for g in (self.t, self.u, self.y):
            g.trim()

    @property
    def nbytes(self) -> int:
        return self.t.nbytes + self.u.nbytes + self.y.nbytes


class StreamingEstimator:
    """
    Samples stored as they come, the estimate solved on demand.

    Parameters
    ----------
    model : LinearModel
    options : EstimateOptions, optional
        As for :func:`modelerr_ros.core.solver.estimate`; ``variation`` and ``window`` are
        applied to the model once.
    warmup : int, optional
        0 (default): a record starts from the model's ``x0`` (or the one given to
        :meth:`new_record`). ``W > 0``: a record without a given ``x0`` (e.g. started
        mid-flight) waits for ``W`` samples, fits its initial state to them
        (:func:`modelerr_ros.core.initial.estimate_x0`) and stores them with their outputs
        masked, so they give no rows.

    """

    def __init__(self, model: LinearModel, options: EstimateOptions | None = None,
                 warmup: int = 0) -> None:
        self.options = options or EstimateOptions()
        if self.options.variation is not None:
            model = model.with_variation(self.options.variation)
        self.model = model
        self.window = (model.default_window() if self.options.window is None
                       else int(self.options.window))
        # the nominal model's predictor (the solver recomputes it after each correction step);
        # with process_noise: learn there is none until a solve has learned the process noise
        self.learn = model.observer is not None and model.observer.learn
        info = None if self.learn else model.observer_info()
        self.gain = None if info is None else info.L
        self._records: list[_RecordStore] = []
        self._current: _RecordStore | None = None
        self._pending: tuple[str | None, npt.ArrayLike | None] = (None, None)
        self._pending_warmup: int | None = None
        self._lock = threading.Lock()
        self.samples = 0
        self.warmup = int(warmup)
        self._warm: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._epoch = 0                       # bumped by reset: warm starts are dropped
        self._keys = 0                        # record keys handed out (never reused)
        self._start: np.ndarray | None = None  # correction to start the next solve from
        self._lp_rows: dict[int, np.ndarray] = {}   # record key -> local LP rows last held
        self._cache: dict[Any, dict[str, Any]] = {}  # record key -> terms of the last solve
        self._last: tuple[Any, Estimate] | None = None   # the last solve's samples and result

    def _new_key(self) -> int:
        """Return a record key never used before, not even before a reset."""
        self._keys += 1
        return self._keys - 1

    # ------------------------------------------------------------------ ingest
    def new_record(self, name: str | None = None, x0: npt.ArrayLike | None = None,
                   warmup: int | None = None) -> None:
        """
        Close the current record; the next sample starts a new one (no continuity).

        ``warmup`` (samples) overrides the estimator's warm-up for this record only, e.g. a
        record that starts mid-flight after a gap gets its initial state fitted although the
        first record started from ``x0`` (``warmup=0``: start from ``x0``).
        """
        if warmup is not None and not (isinstance(warmup, (int, np.integer)) and warmup >= 0):
            raise DataError(f'warm-up of {warmup!r} samples: need a whole number >= 0')
        with self._lock:
            if self._current is not None:
                self._current.close()
            self._current = None
            self._pending = (name, x0)
            self._pending_warmup = None if warmup is None else int(warmup)
            self._warm = []

    def _open(self, warmup: int = 0) -> _RecordStore:
        name, x0 = self._pending
        self._pending = (None, None)
        self._pending_warmup = None
        store = _RecordStore(self.model, name or f'record{len(self._records)}',
                             self.model.x0 if x0 is None else np.asarray(x0, dtype=float),
                             warmup, self._new_key())
        self._records.append(store)
        self._current = store
        return store

    def ingest(self, t: float, u: npt.ArrayLike, y: npt.ArrayLike) -> None:
        """
        Add one sample (time ``t``, inputs ``u``, outputs ``y``).

        An output given as NaN is missing: that output gives no row (no LP constraint, no
        least-squares term); the nominal state goes on.

        Raises
        ------
        DataError
            Non-finite values, wrong sizes, or a time that is not the previous time plus
            ``dt`` (start a new record with :meth:`new_record` after a gap). Nothing is stored
            for a rejected sample.

        """
        uu = np.asarray(u, dtype=float).reshape(-1)
        yy = np.asarray(y, dtype=float).reshape(-1)
        tt = float(t)
        self._check_sample(tt, uu, yy)
        with self._lock:
            store = self._current
            self._check_time(tt, store)
            warmup = self.warmup if self._pending_warmup is None else self._pending_warmup
            if store is None and warmup and self._pending[1] is None:
                self._warm.append((tt, uu, yy))
                if len(self._warm) >= warmup:
                    self._open_warm(warmup)
                return
            if store is None:
                store = self._open()
            self._store(store, tt, uu, yy)

    def _check_sample(self, tt: float, uu: np.ndarray, yy: np.ndarray) -> None:
        """Refuse a sample of the wrong sizes, or with a non-finite time, input or output."""
        model = self.model
        if uu.size != model.r or yy.size != model.m:
            raise DataError(f'sample at time {tt}: {uu.size} inputs and {yy.size} outputs, the '
                            f'model has {model.r} and {model.m}')
        if not (math.isfinite(tt) and np.all(np.isfinite(uu))):
            raise DataError(f'sample at time {tt}: non-finite time or input rejected')
        if np.any(np.isinf(yy)):
            raise DataError(f'sample at time {tt}: infinite output rejected (NaN marks a '
                            'missing output)')

    def _check_time(self, tt: float, store: _RecordStore | None) -> None:
        """Refuse a time that is not the previous sample's plus dt (lock held)."""
        dt = self.model.dt
        last = None
        if store is not None and store.count:
            last = store.t.data[store.count - 1]
        elif store is None and self._warm:
            last = self._warm[-1][0]
        if last is not None and abs((tt - last) - dt) > DT_RTOL * dt:
            raise DataError(f'sample at time {tt}: expected time {last + dt:.9g} '
                            f'(previous + dt); call new_record() after a gap')

    def _open_warm(self, warmup: int) -> None:
        """Open the record after its warm-up: its start state fitted to the warm-up (lock held)."""
        W = self._warm
        x0 = estimate_x0(self.model, np.array([w[1] for w in W]), np.array([w[2] for w in W]))
        self._warm = []
        self._pending = (self._pending[0], x0)
        store = self._open(warmup)
        for t_w, u_w, y_w in W:   # outputs kept: the solver masks and refits
            self._store(store, t_w, u_w, y_w)

    def _store(self, store: _RecordStore, tt: float, uu: np.ndarray, yy: np.ndarray) -> None:
        """Append the sample (lock held)."""
        store.t.append(tt)
        store.u.append(uu)
        store.y.append(yy)
        store.count += 1
        self.samples += 1

    def ingest_chunk(self, t: npt.ArrayLike, u: npt.ArrayLike, y: npt.ArrayLike) -> None:
        """Add several consecutive samples (rows of ``t``, ``u``, ``y``)."""
        T = np.asarray(t, dtype=float).reshape(-1)
        U = np.asarray(u, dtype=float).reshape(T.size, -1)
        Y = np.asarray(y, dtype=float).reshape(T.size, -1)
        for k in range(T.size):
            self.ingest(T[k], U[k], Y[k])

    @property
    def nbytes(self) -> int:
        """Return the bytes held by the sample arrays (capacity, not only the samples)."""
        with self._lock:
            return sum(s.nbytes for s in self._records)

    # ------------------------------------------------------------------ solve
    def snapshot(self) -> list[RecordRows]:
        """Return read-only views of every record's samples so far (cheap, no copy)."""
        with self._lock:
            snaps = [s.snapshot(self.model, self.window, self.gain) for s in self._records]
        return [s for s in snaps if s is not None and s.record.N >= 2]

    def warm_start(self, est: Estimate | None) -> None:
        """
        Start the next solve's correction from ``est``'s (e.g. a resumed estimate).

        Only a starting point: the solve iterates to the same result (within the correction's
        convergence tolerance) from any start that converges.
        """
        if est is None:
            self._start = None
            return
        c = np.asarray(est.corrections, dtype=float)
        ok = (c.size == self.model.Q and np.all(np.isfinite(c)) and est.correction.enabled
              and est.correction.converged)
        self._start = c.copy() if ok else None

    def estimate(self, snapshot: Sequence[RecordRows] | None = None) -> Estimate:
        """Solve on a snapshot (default: now). Does not change the ingest state."""
        snaps = self.snapshot() if snapshot is None else list(snapshot)
        # a record that is only its warm-up (e.g. cut short by the next gap) has no rows
        snaps = [s for s in snaps if s.record.N > s.warmup]
        if not snaps:
            raise DataError('no complete record yet: ingest at least 2 consecutive samples '
                            '(past any warm-up)')
        opts = replace(self.options, variation=None, window=self.window)
        epoch = self._epoch
        sig = (epoch, tuple((s.key, s.record.N, s.warmup) for s in snaps))
        last = self._last
        if last is not None and last[0] == sig:
            return last[1]    # the same samples: the same estimate (a solve is deterministic)
        if self.learn:
            # the disturbance learned afresh from every sample stored (the batch path)
            from .disturbance import learned_estimate

            est, _ = learned_estimate(self.model, [s.record for s in snaps], opts,
                                      x0s=[s.x0 for s in snaps],
                                      warmups=[s.warmup for s in snaps])
            if epoch == self._epoch:
                self._last = (sig, est)
            return est
        est, used, cache = self._solve(snaps, opts)
        if epoch == self._epoch:
            # only a converged correction is a start: one stopped by the iteration limit is
            # where the batch estimate's iterations happen to end
            self._start = (np.asarray(est.corrections, dtype=float)
                           if est.correction.enabled and est.correction.converged else None)
            self._lp_rows, self._cache = used, cache
            self._last = (sig, est)
        return est

    def _solve(self, snaps: list[RecordRows], opts: EstimateOptions
               ) -> tuple[Estimate, dict[int, np.ndarray], dict[Any, dict[str, Any]]]:
        """Solve warm-started (:func:`solve_samples`), from zero where the start matters."""
        start, rows, cache = self._start, self._lp_rows, self._cache
        try:
            got = solve_samples(self.model, snaps, opts, start, rows, cache)
        except ModelError:
            if start is None:
                raise
            # a warm start that fails (e.g. a step to an unstable model) is retried from zero,
            # as the batch estimate starts
            return solve_samples(self.model, snaps, opts, None, rows)
        est = got[0]
        if start is not None and est.correction.enabled and not est.correction.converged:
            # not converged within the iteration limit: the result depends on where the
            # iterations started, so start where the batch estimate does
            return solve_samples(self.model, snaps, opts, None, rows)
        return got

    def restore(self, records: Sequence[tuple[Record, npt.ArrayLike | None]]) -> int:
        """
        Add saved records (e.g. from :func:`load_samples`) as closed records.

        Returns the number of samples restored; the next :meth:`ingest` starts a new record.
        """
        model = self.model
        count = 0
        stores = []
        for item in records:
            rec, x0 = item[0], item[1]
            warm = int(item[2]) if len(item) > 2 else 0
            U = np.asarray(rec.u, dtype=float).reshape(-1, model.r)
            Y = np.asarray(rec.y, dtype=float).reshape(-1, model.m)
            T = np.asarray(rec.time, dtype=float).reshape(-1)
            if not (np.all(np.isfinite(U)) and np.all(np.isfinite(T))
                    and not np.any(np.isinf(Y))):
                raise DataError(f'saved record {rec.name!r}: non-finite time or input')
            if T.size > 1 and np.any(np.abs(np.diff(T) - model.dt) > DT_RTOL * model.dt):
                raise DataError(f'saved record {rec.name!r}: times are not spaced by dt')
            if U.shape[0] != T.size or Y.shape[0] != T.size:
                raise DataError(f'saved record {rec.name!r}: {T.size} times, {U.shape[0]} '
                                f'inputs and {Y.shape[0]} outputs')
            x0v = model.x0 if x0 is None else np.asarray(x0, dtype=float)
            store = _RecordStore(model, rec.name, x0v, warm, -1)
            store.t.assign(T)
            store.u.assign(U)
            store.y.assign(Y)
            store.count = T.size
            stores.append(store)
            count += T.size
        with self._lock:
            for st in stores:
                st.key = self._new_key()
            self._records.extend(stores)
            self._current = None
            self._pending = (None, None)
            self.samples += count
        return count

    @property
    def record_count(self) -> int:
        """Return the number of records held (including the open one)."""
        return len(self._records)

    def reset(self) -> None:
        """Forget every sample (and the warm starts of the solves)."""
        with self._lock:
            self._records = []
            self._current = None
            self.samples = 0
            self._epoch += 1
            self._start = None
            self._lp_rows = {}
            self._cache = {}
            self._last = None


# ---------------------------------------------------------------------- the solve
def _ct(A: np.ndarray) -> np.ndarray:
    """
    Return ``A.T`` as a C-contiguous copy.

    A product with a transposed view of a small matrix takes another BLAS path that, with the
    default BLAS threads on a loaded machine, was measured 50 times slower (23 ms instead of
    0.4 ms for 58,000 x 5 times 5 x 3); the copy costs nothing.
    """
    return np.ascontiguousarray(np.asarray(A, dtype=float).T)


def _powers_t(A: np.ndarray, L: int) -> np.ndarray:
    """Return ``(A^i)^T`` for ``i = 0 .. L-1``, shape (L, d, d)."""
    d = A.shape[0]
    P = np.empty((L, d, d))
    P[0] = np.eye(d)
    AT = _ct(A)
    for i in range(1, L):
        np.matmul(P[i - 1], AT, out=P[i])
    return P


def block_length(G: int) -> int:
    """Return the block length of :func:`lti_scan` for ``G`` samples (about sqrt(G))."""
    return max(2, int(math.ceil(math.sqrt(G))))


def lti_scan(A: np.ndarray, F: np.ndarray, z0: np.ndarray, G: int,
             PT: np.ndarray | None = None, C: np.ndarray | None = None,
             CPT: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    States of ``z(p+1) = A z(p) + f(p)`` from ``z(0) = z0``, blocks of samples at once.

    Parameters
    ----------
    A : ndarray (d, d)
        The state matrix shared by the systems.
    F : ndarray (L, B, c, d)
        Forcing in block layout: ``f(j L + i)`` of system ``k`` at ``F[i, j, k]``, for
        ``c`` systems sharing ``A`` (``B`` blocks of ``L`` samples; zero past ``G``).
    z0 : ndarray (c, d)
        The initial states.
    G : int
        Samples wanted (``<= L B``).
    PT : ndarray (L, d, d), optional
        ``(A^i)^T`` for ``i < L`` (:func:`_powers_t`).
    C, CPT : ndarray (o, d) and (L, d, o), optional
        Return the outputs ``C z`` instead of the states (``CPT[i] = (C A^i)^T``): the free
        responses are then added to the outputs only.

    Returns
    -------
    Z : ndarray (L, B, c, d) or (L, B, c, o)
        ``z(j L + i)`` (or ``C z(j L + i)``) at ``Z[i, j]`` (entries past ``G`` are padding).
    z_next : ndarray (c, d)
        ``z(G)``, the state the next segment starts from.

    The zero-state response of every block is one recursion run over all blocks at once
    (``L`` products), the block start states are the recursion over blocks (``B`` small
    products with ``A^L``), and each block's free response ``A^i z(j L)`` is added in one
    product. No change of coordinates: the powers of ``A`` itself, so poles near 1 lose
    nothing (equal to the plain recursion to rounding, test).

    """
    L, B, c, d = F.shape
    if PT is None:
        PT = _powers_t(A, L)
    AT = _ct(A)
    Z = np.empty((L, B, c, d))
    Z[0] = 0.0
    Z2 = Z.reshape(L, B * c, d)
    F2 = F.reshape(L, B * c, d)
    for i in range(1, L):
        np.matmul(Z2[i - 1], AT, out=Z2[i])
        Z2[i] += F2[i - 1]
    # start of block j: z(jL) = A^L z((j-1)L) + A w_{j-1}(L-1) + f(jL - 1)
    E = (Z2[L - 1] @ AT + F2[L - 1]).reshape(B, c, d)
    ALT = PT[L - 1] @ AT
    starts = np.empty((B, c, d))
    st = np.asarray(z0, dtype=float).reshape(c, d)
    starts[0] = st
    for j in range(1, B):
        st = st @ ALT + E[j - 1]
        starts[j] = st
    jl, il = divmod(G - 1, L)
    z_last = Z[il, jl] + starts[jl] @ PT[il]
    z_next = z_last @ AT + F[il, jl]
    if C is not None:
        if CPT is None:
            CPT = PT @ _ct(C)
        Y = (Z2.reshape(-1, d) @ _ct(C)).reshape(L, B * c, -1)
        Y += np.matmul(starts.reshape(B * c, d), CPT)
        return Y.reshape(L, B, c, -1), z_next
    Z2 += np.matmul(starts.reshape(B * c, d), PT)
    return Z, z_next


def to_samples(X: np.ndarray, G: int) -> np.ndarray:
    """Block layout (L, B, ...) -> sample order (G, ...)."""
    L, B = X.shape[:2]
    return X.swapaxes(0, 1).reshape((B * L,) + X.shape[2:])[:G]


def _blocks(X: np.ndarray, L: int, B: int, fill: float = np.nan) -> np.ndarray:
    """Sample order (G, ...) -> block layout (L, B, ...) padded with ``fill`` (a copy)."""
    out = np.full((B * L,) + X.shape[1:], fill)
    out[:X.shape[0]] = X
    return out.reshape((B, L) + X.shape[1:]).swapaxes(0, 1)


def _kernel_states(A: np.ndarray, AT: np.ndarray, Fx: np.ndarray, x: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """
    States ``z(p+1) = A z(p) + Fx(p)`` of one segment from ``z(0) = x`` (the compiled kernel).

    Returns the states (G, d) in sample order and ``z(G)`` (1, d), where the next segment
    starts.
    """
    X = _sens.lti_columns(A, Fx[None], x.reshape(1, -1))[0]
    return X, (X[-1] @ AT + Fx[-1]).reshape(1, -1)


@dataclass
class SegmentState:
    """Where a record's simulation stands: its next sample and the states there."""

    count: int
    x: np.ndarray       # (1, n)
    s: np.ndarray       # (Q_dyn, n)


def simulate_segments(model: LinearModel, disc: Discretization, u: np.ndarray,
                      x0: np.ndarray, state: SegmentState | None = None,
                      segment: int = SEGMENT_SAMPLES, out: SegmentState | None = None
                      ) -> Iterator[tuple[int, int, np.ndarray, np.ndarray]]:
    """
    Nominal output and signed sensitivities of an open-loop model, a segment at a time.

    The same quantities as :func:`modelerr_ros.core.sensitivity.sensitivities` (``yn`` and
    ``S``; ``|S|`` are the interval coefficients of slow entries), yielded in block layout
    as ``(start, end, yn (L, B, m), S (L, B, m, Q))`` for consecutive segments of at most
    ``segment`` samples (:func:`to_samples` gives sample order); the states carry over from
    one segment to the next. ``state`` resumes from a sample other than 0 (from an earlier
    call's ``out``, which is filled with the state after the last sample).
    """
    n = model.n
    sim = _OpenLoop(model, disc, u)
    if state is None:
        first, x, s = 0, np.array(x0, dtype=float).reshape(1, n), np.zeros((sim.dyn.size, n))
    else:
        first, x, s = state.count, state.x, state.s
    N = u.shape[0]
    for a in range(first, N, segment):
        b = min(N, a + segment)
        yn, S, x, s = (sim.kernel_segment if sim.kernel else sim.block_segment)(a, b, x, s)
        yield a, b, yn, S
    if out is not None:
        out.count, out.x, out.s = N, x, s


class _OpenLoop:
    """The open-loop simulation of :func:`simulate_segments`, one segment at a time."""

    def __init__(self, model: LinearModel, disc: Discretization, u: np.ndarray) -> None:
        n, Q = model.n, model.Q
        self.model, self.disc, self.u = model, disc, u
        self.dyn = dyn = model.dynamic_index
        Qd = dyn.size
        self.GfT = _ct(disc.G.reshape(Qd * n, n)) if Qd else None
        self.HfT = _ct(disc.H.reshape(Qd * n, -1)) if Qd and disc.H.size else None
        self.BdT, self.CT, self.DT = _ct(disc.Bd), _ct(model.C), _ct(model.D)
        self.static = [(q, e) for q, e in enumerate(model.uncertain) if e.matrix in ('C', 'D')]
        self.all_dyn = Qd == Q and np.array_equal(dyn, np.arange(Q))
        self.Ps: dict[int, np.ndarray] = {}
        self.CPs: dict[int, np.ndarray] = {}
        self.kernel = _sens._kernels is not None
        self.AdT = _ct(disc.Ad)
        self.H = disc.H if disc.H.size else np.zeros((Qd, n, model.r))

    def kernel_segment(self, a: int, b: int, x: np.ndarray, s: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One pass of the compiled kernel per segment, in sample order (one block of G)."""
        model, disc, dyn = self.model, self.disc, self.dyn
        G, m, Q = b - a, model.m, model.Q
        Us = np.ascontiguousarray(self.u[a:b], dtype=float)
        X, x = _kernel_states(disc.Ad, self.AdT, Us @ self.BdT, x)
        S = np.empty((G, m, Q)) if self.all_dyn else np.zeros((G, m, Q))
        if dyn.size:
            s = _sens._entry_sensitivities(disc.Ad, disc.G, self.H, model.C, X, Us, dyn, S, s)
        for q, e in self.static:
            S[:, e.row, q] = X[:, e.col] if e.matrix == 'C' else Us[:, e.col]
        return (X @ self.CT + Us @ self.DT)[:, None], S[:, None], x, s

    def block_segment(self, a: int, b: int, x: np.ndarray, s: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Block scans (:func:`lti_scan`) of the segment, in block layout."""
        model, Ad, dyn = self.model, self.disc.Ad, self.dyn
        G, n, m, Q, Qd = b - a, model.n, model.m, model.Q, dyn.size
        L = block_length(G)
        B = -(-G // L)
        if L not in self.Ps:
            self.Ps[L] = _powers_t(Ad, L)
            self.CPs[L] = self.Ps[L] @ self.CT                  # (C A^i)^T
        Ub = _blocks(self.u[a:b], L, B)
        Ub[np.isnan(Ub)] = 0.0
        Xb, x = lti_scan(Ad, (Ub @ self.BdT)[:, :, None, :], x, G, self.Ps[L])
        X = Xb[:, :, 0, :]                                     # (L, B, n)
        yn = X @ self.CT + Ub @ self.DT
        if Qd:
            Fs = X @ self.GfT
            if self.HfT is not None:
                Fs += Ub @ self.HfT
            Sb, s = lti_scan(Ad, Fs.reshape(L, B, Qd, n), s, G, self.Ps[L], model.C,
                             self.CPs[L])
            Sd = np.ascontiguousarray(Sb.swapaxes(2, 3))    # (L, B, m, Qd)
        if self.all_dyn:
            return yn, Sd, x, s
        S = np.zeros((L, B, m, Q))
        if Qd:
            S[..., dyn] = Sd
        for q, e in self.static:
            S[:, :, e.row, q] = X[:, :, e.col] if e.matrix == 'C' else Ub[:, :, e.col]
        return yn, S, x, s


def simulate_predictor_segments(model: LinearModel, disc: Discretization, gain: np.ndarray,
                                u: np.ndarray, y: np.ndarray, x0: np.ndarray,
                                state: SegmentState | None = None,
                                segment: int = SEGMENT_SAMPLES, out: SegmentState | None = None
                                ) -> Iterator[tuple[int, int, np.ndarray, np.ndarray]]:
    """
    One-step prediction and its signed sensitivities (gain held fixed), a segment at a time.

    The same quantities as :func:`modelerr_ros.core.sensitivity.sensitivities` with ``y``
    and ``gain`` (``yn`` the prediction ``C xhat + D u``, ``S`` of every entry), yielded as
    :func:`simulate_segments` yields them. The predictor ``xhat(p+1) = M xhat(p) + (Bd - L D)
    u(p) + L y(p)`` with ``M = Ad - L C`` is a linear system driven by ``[u, y]``, and every
    sensitivity state ``s(p+1) = M s(p) + f(p)`` is driven by a forcing of ``xhat`` and ``u``
    (A and B entries: ``G_k xhat + H_k u``; C and D entries: ``-L[:, o]`` times the regressor),
    so a segment whose outputs are all present is two block scans with ``M``
    (:func:`lti_scan`). At a sample with a missing output (NaN: a dropout, or a record's
    warm-up) the transition is ``Ad - L diag(present) C``: that sample is one step of the
    batch's recursion, the runs between are block scans. ``state`` and ``out`` as for
    :func:`simulate_segments` (``s`` of shape (Q, n)).
    """
    n = model.n
    pred = _Predictor(model, disc, gain, u, y)
    if state is None:
        first, x, s = 0, np.array(x0, dtype=float).reshape(1, n), np.zeros((model.Q, n))
    else:
        first, x, s = state.count, state.x, state.s
    N = u.shape[0]
    for a in range(first, N, segment):
        b = min(N, a + segment)
        fin = np.isfinite(y[a:b])
        if fin.all():
            yn, S, x, s = pred.scan(a, b, x, s)
        else:
            yn, S, x, s = pred.with_dropouts(a, b, fin, x, s)
        yield a, b, yn, S
    if out is not None:
        out.count, out.x, out.s = N, x, s


class _Predictor:
    """The one-step predictor of :func:`simulate_predictor_segments` and its sensitivities."""

    def __init__(self, model: LinearModel, disc: Discretization, gain: np.ndarray,
                 u: np.ndarray, y: np.ndarray) -> None:
        n = model.n
        self.model, self.disc, self.u, self.y = model, disc, u, y
        self.Lg = Lg = np.asarray(gain, dtype=float)
        self.M = M = disc.Ad - Lg @ model.C
        self.BuT, self.LT = _ct(disc.Bd - Lg @ model.D), _ct(Lg)
        self.CT, self.DT = _ct(model.C), _ct(model.D)
        self.dyn = model.dynamic_index
        Qd = self.dyn.size
        self.GfT = _ct(disc.G.reshape(Qd * n, n)) if Qd else None
        self.HfT = _ct(disc.H.reshape(Qd * n, -1)) if Qd and disc.H.size else None
        self.cd = [(q, e) for q, e in enumerate(model.uncertain) if e.matrix in ('C', 'D')]
        self.Ps: dict[int, np.ndarray] = {}
        self.CPs: dict[int, np.ndarray] = {}
        self.kernel = _sens._kernels is not None
        if self.kernel:
            self.MT = _ct(M)
            self.Gq, self.Hq = _sens._predictor_matrices(model, disc, Lg)
            self.every = np.arange(model.Q)

    def entry_forcing(self, X: np.ndarray, U: np.ndarray, fin: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray | None]:
        """Return the forcing (..., Q, n) and direct term (..., m, Q; None: no C, D entry)."""
        model, dyn, Lg = self.model, self.dyn, self.Lg
        n, m, Q, Qd = model.n, model.m, model.Q, dyn.size
        lead = X.shape[:-1]
        if Qd:
            Fd = X @ self.GfT
            if self.HfT is not None:
                Fd += U @ self.HfT
        if not self.cd:                             # A and B entries only (in order)
            return Fd.reshape(lead + (Q, n)), None
        F = np.zeros(lead + (Q, n))
        Dt = np.zeros(lead + (m, Q))
        if Qd:
            F[..., dyn, :] = Fd.reshape(lead + (Qd, n))
        for q, e in self.cd:
            w = X[..., e.col] if e.matrix == 'C' else U[..., e.col]
            Dt[..., e.row, q] = w
            F[..., q, :] = -(w * fin[..., e.row])[..., None] * Lg[:, e.row]
        return F, Dt

    def scan(self, lo: int, hi: int, x: np.ndarray, s: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Block scans over samples ``lo .. hi-1``, every output present (block layout)."""
        model, u, y, M = self.model, self.u, self.y, self.M
        m, Q = model.m, model.Q
        G = hi - lo
        if self.kernel:
            # the compiled kernel: sample order, as one block of G samples
            Us = np.ascontiguousarray(u[lo:hi], dtype=float)
            X, x = _kernel_states(M, self.MT, Us @ self.BuT + y[lo:hi] @ self.LT, x)
            S = np.empty((G, m, Q))
            s = _sens._entry_sensitivities(M, self.Gq, self.Hq, model.C, X, Us, self.every,
                                           S, s)
            _sens._add_direct(model, X, Us, S)
            return (X @ self.CT + Us @ self.DT)[:, None], S[:, None], x, s
        Lb = block_length(G)
        B = -(-G // Lb)
        if Lb not in self.Ps:
            self.Ps[Lb] = _powers_t(M, Lb)
            self.CPs[Lb] = self.Ps[Lb] @ self.CT                  # (C M^i)^T
        Ub = _blocks(u[lo:hi], Lb, B, 0.0)
        Yb = _blocks(y[lo:hi], Lb, B, 0.0)
        Xb, x = lti_scan(M, (Ub @ self.BuT + Yb @ self.LT)[:, :, None, :], x, G, self.Ps[Lb])
        X = Xb[:, :, 0, :]                                     # (Lb, B, n)
        F, Dt = self.entry_forcing(X, Ub, np.ones((Lb, B, m), dtype=bool))
        Sb, s = lti_scan(M, F, s, G, self.Ps[Lb], model.C, self.CPs[Lb])   # (Lb, B, Q, m)
        S = np.ascontiguousarray(Sb.swapaxes(2, 3))
        if Dt is not None:
            S += Dt
        return X @ self.CT + Ub @ self.DT, S, x, s

    def with_dropouts(self, a: int, b: int, fin: np.ndarray, x: np.ndarray, s: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Simulate samples ``a .. b-1``, some with a missing output (``fin``: those present).

        Block scans over the runs of samples with every output present, the batch's recursion
        (transition ``Ad - L diag(present) C``) at the others.
        """
        model, disc, u, y, Lg = self.model, self.disc, self.u, self.y, self.Lg
        n, m, Q = model.n, model.m, model.Q
        C, D = model.C, model.D
        G = b - a
        Lb = block_length(G)
        B = -(-G // Lb)
        yn = np.empty((G, m))
        S = np.empty((G, m, Q))
        lo = 0
        for p in [int(v) for v in np.flatnonzero(~fin.all(axis=1))] + [G]:
            if p > lo:
                yr, Sr, x, s = self.scan(a + lo, a + p, x, s)
                yn[lo:p], S[lo:p] = to_samples(yr, p - lo), to_samples(Sr, p - lo)
            if p == G:
                break
            xv, uv, fp = x.reshape(n), u[a + p], fin[p]
            Fp, Dp = self.entry_forcing(xv[None], uv[None], fp[None])
            yn[p] = C @ xv + D @ uv
            S[p] = (s @ self.CT).T if Dp is None else (s @ self.CT).T + Dp[0]
            e = np.where(fp, np.where(fp, y[a + p], 0.0) - yn[p], 0.0)
            x = (disc.Ad @ xv + disc.Bd @ uv + Lg @ e).reshape(1, n)
            s = s @ _ct(disc.Ad - (Lg * fp[None, :]) @ C) + Fp[0]
            lo = p + 1
        return _blocks(yn, Lb, B, 0.0), _blocks(S, Lb, B, 0.0), x, s


def fast_path(model: LinearModel, options: EstimateOptions | None = None) -> bool:
    """
    Say whether :class:`SampleSource` makes the LP rows by segments.

    Rapid entries need the windowed sums of the whole-record simulation
    (:func:`modelerr_ros.core.sensitivity.sensitivities`), which it then runs per record; the
    correction's least-squares terms, which need only the signed sensitivities, are made by
    segments either way.
    """
    if model.observer is None:
        return not any(model.uncertain[q].variation == 'rapid' for q in model.dynamic_index)
    # a predictor's rapid coefficients of C and D entries are windowed sums too
    return not any(e.variation == 'rapid' for e in model.uncertain)


def _row_b(e: np.ndarray, noise: np.ndarray, out: np.ndarray) -> None:
    """Write ``b = max(|e| - noise, 0)`` of residuals ``e`` into ``out`` (0 where ``e`` is NaN)."""
    np.abs(e, out=out)
    out -= noise[None, :]
    np.maximum(out, 0.0, out=out)
    out[np.isnan(e)] = 0.0


class SampleSource(RecordSource):
    """
    The estimator's stored samples as a record source, with the previous solve's state.

    Parameters
    ----------
    snaps : sequence of RecordRows
        The records with their initial states and warm-ups.
    lp_rows : dict, optional
        Record key -> local LP rows the previous solve held (the generation starts there).
    cache : dict, optional
        What the previous solve left (:meth:`new_cache`): per record, its least-squares terms
        under that solve's final correction and the states after its last sample, so that a
        correction step from that correction only simulates the new samples; with an
        observer (under ``PREDICTOR_KEY``) the final corrected model's predictor.

    Notes
    -----
    The nominal response and the sensitivities are simulated a segment at a time
    (:func:`simulate_segments`, :func:`simulate_predictor_segments`) and the terms and the
    rows taken from each segment as it is made.

    """

    def __init__(self, snaps: Sequence[RecordRows], lp_rows: dict[int, np.ndarray] | None = None,
                 cache: dict[Any, dict[str, Any]] | None = None) -> None:
        super().__init__([s.record.name for s in snaps], [s.record.N for s in snaps])
        self.snaps = list(snaps)
        self.lp_rows = lp_rows or {}
        self.cache = cache or {}
        self._new: dict[Any, dict[str, Any]] = {}
        self._final: tuple[np.ndarray, Any] | None = None

    def prepare(self, model: LinearModel, window: int) -> None:
        super().prepare(model, window)
        self.warm = [int(s.warmup) for s in self.snaps]
        check_warmups(self.names, self.lengths, self.warm)
        self.x0s = [np.asarray(s.x0, dtype=float) for s in self.snaps]
        # warm-up outputs give no rows; they serve the initial-state fit
        self.records = [mask_warmup(s.record, w) for s, w in zip(self.snaps, self.warm)]
        self.segments = fast_path(model)
        ow = model.correction.output_weights
        self.ow = None if ow is None else np.asarray(ow, dtype=float)

    def observer_info(self, current: LinearModel, disc, c: np.ndarray):
        """Return the previous solve's last predictor again when ``c`` is its correction."""
        last = self.cache.get(PREDICTOR_KEY)
        if last is not None and np.array_equal(last['c'], c):
            return last['info']
        return current.observer_info(disc)

    def refit(self, current: LinearModel, disc: Discretization) -> None:
        for i, (s, w) in enumerate(zip(self.snaps, self.warm)):
            if w:
                r = s.record
                self.x0s[i] = estimate_x0(current, r.u[:w], r.y[:w], disc=disc)

    def _cached(self, i: int, c: np.ndarray) -> dict[str, Any] | None:
        """Return the previous solve's terms of record ``i`` when they hold under ``c``."""
        ent = self.cache.get(self.snaps[i].key)
        if ent is not None and ent['count'] <= self.lengths[i] and np.array_equal(
                ent['c'], c) and np.array_equal(ent['x0'], self.x0s[i]):
            return ent
        return None

    def _segments(self, current: LinearModel, disc: Discretization, info, i: int,
                  state: SegmentState | None, out: SegmentState):
        rec = self.records[i]
        if info is None:
            return simulate_segments(current, disc, rec.u, self.x0s[i], state, out=out)
        return simulate_predictor_segments(current, disc, info.L, rec.u, rec.y, self.x0s[i],
                                           state, out=out)

    def _record(self, current: LinearModel, disc: Discretization, info, c: np.ndarray, i: int,
                rows: tuple | None, correcting: bool) -> tuple[np.ndarray, np.ndarray]:
        """
        One record's terms (with ``rows``, ``(coef, b, e, noise)``: fill its rows).

        A record whose terms under this very correction are in the cache only simulates its
        new samples, from the cached states (the predictor follows from the correction).
        """
        model = self.prepared_model()
        Q, m = model.Q, model.m
        W = model.weights
        ent = None if rows is not None else self._cached(i, c)
        if ent is not None:
            Ak, rk = ent['A'].copy(), ent['r'].copy()
            state = SegmentState(ent['count'], ent['x'], ent['s'])
        else:
            Ak, rk, state = np.zeros((Q, Q)), np.zeros(Q), None
        out = SegmentState(0, np.empty(0), np.empty(0))
        y = self.records[i].y
        settle = 0 if info is None else int(info.settle)
        WW = np.outer(W, W)
        for a0, b0, yn, S in self._segments(current, disc, info, i, state, out):
            G = b0 - a0
            L, B = yn.shape[:2]
            yseg = y[a0:b0]
            if settle > a0:
                # the predictor's start gives no rows (as the batch's residual)
                yseg = np.array(yseg)
                yseg[:settle - a0] = np.nan
            e = _blocks(yseg, L, B) - yn      # NaN: missing, masked, settling or padding
            if rows is not None:
                coef, b, es, noise = rows
                np.abs(to_samples(S, G), out=coef[a0 * m:b0 * m].reshape(G, m, Q))
                es[a0:b0] = to_samples(e, G)
                _row_b(es[a0:b0], noise, b[a0:b0])
            if correcting:
                miss = np.isnan(e)
                if miss.any():
                    e = np.where(miss, 0.0, e)
                    S = np.where(miss[..., None], 0.0, S)
                if self.ow is not None:
                    S = S * self.ow[None, None, :, None]
                    e = e * self.ow[None, None, :]
                M = S.reshape(-1, Q)
                # normal_terms' sums with the 1/W scaling taken out of the products
                Ak += (M.T @ M) / WW
                rk += (M.T @ e.reshape(-1)) / W
        if correcting:
            self._new[self.snaps[i].key] = {
                'c': np.array(c), 'x0': np.array(self.x0s[i]), 'count': self.lengths[i],
                'A': Ak.copy(), 'r': rk.copy(), 'x': out.x, 's': out.s}
        return Ak, rk

    def terms(self, current: LinearModel, disc: Discretization, info, c: np.ndarray,
              stage: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        Q = self.prepared_model().Q
        A, r = np.zeros((Q, Q)), np.zeros(Q)
        self._new = {}
        for i in range(len(self.snaps)):
            Ak, rk = self._record(current, disc, info, c, i, None, True)
            A += Ak
            r += rk
        return A, r

    def rows(self, current: LinearModel, disc: Discretization, info, c: np.ndarray,
             noise: np.ndarray, settle: int, correcting: bool, stage: str | None = None
             ) -> None:
        """Make every record's rows; correcting, also its terms for the next solve's cache."""
        model = self.prepared_model()
        m, Q = model.m, model.Q
        self._new = {}
        self._final = (np.array(c), info)
        offsets = self.offsets(m)
        self.parts = []
        for i, rec in enumerate(self.records):
            start = self.lp_rows.get(self.snaps[i].key)
            if not self.segments:
                kw = {} if info is None else {'y': rec.y, 'gain': info.L}
                sens = sensitivities(current, rec.u, self.x0s[i], self.window, disc, **kw)
                self.parts.append(sens_part(rec, sens, noise, settle, offsets[i], start))
                continue
            coef, b, e = np.empty((rec.N * m, Q)), np.empty((rec.N, m)), np.empty((rec.N, m))
            self._record(current, disc, info, c, i, (coef, b, e, noise), correcting)
            self.parts.append(RecordPart(rec, coef, b.reshape(-1), e.reshape(-1),
                                         int(offsets[i]), start=start))

    @property
    def lp_batch(self) -> int:
        """Rows per round: at least the previous solve's rows (they make the first set)."""
        warm = sum(0 if p.block.warm is None else p.block.warm.size for p in self.parts)
        return max(50, 10 * self.prepared_model().Q, warm)

    def row_label(self, outputs: Sequence[str]) -> Callable[[int], str]:
        return _row_labeler(self.records, outputs)

    def infos(self) -> tuple[RecordInfo, ...]:
        return tuple(RecordInfo(r.name, r.N, float(r.time[0]), float(r.time[-1]))
                     for r in self.records)

    def held(self) -> dict[int, np.ndarray]:
        """Return record key -> the local rows the last LP held: the next solve starts there."""
        out = {}
        for s, p in zip(self.snaps, self.parts):
            blk = p.block
            if blk is not None and blk.held is not None:
                loc = blk.held[(blk.held >= blk.offset) & (blk.held < blk.offset + blk.rows)]
                out[s.key] = loc - blk.offset
        return out

    def new_cache(self) -> dict[Any, dict[str, Any]]:
        """Return what the next solve takes (``cache``): this one's terms and predictor."""
        out: dict[Any, dict[str, Any]] = dict(self._new)
        if self._final is not None and self._final[1] is not None:
            out[PREDICTOR_KEY] = {'c': self._final[0], 'info': self._final[1]}
        return out


def solve_samples(model: LinearModel, snaps: Sequence[RecordRows],
                  options: EstimateOptions | None = None, start: npt.ArrayLike | None = None,
                  lp_rows: dict[int, np.ndarray] | None = None,
                  cache: dict[Any, dict[str, Any]] | None = None
                  ) -> tuple[Estimate, dict[int, np.ndarray], dict[Any, dict[str, Any]]]:
    """
    Solve as the batch estimate (:func:`modelerr_ros.core.solver.estimate`) on stored samples.

    The estimate loop (:func:`modelerr_ros.core.solver.run_estimate`) over a
    :class:`SampleSource`.

    Parameters
    ----------
    model : LinearModel
        The nominal model (``options.variation`` already applied).
    snaps : sequence of RecordRows
        The records with their initial states and warm-ups.
    options : EstimateOptions, optional
        How to estimate (``window`` resolved).
    start : array_like (Q,), optional
        Correction to start the iterations from (default zero, as the batch estimate). The
        iterations stop, as the batch's, at the first step whose relative size is at most
        ``correction.tol``, so from a start near the result (the previous solve's) one or two
        steps are taken instead of four or five.
    lp_rows : dict, optional
        Record key -> local LP row indices to start constraint generation from.
    cache : dict, optional
        The third value an earlier call returned (see :class:`SampleSource`).

    Returns
    -------
    Estimate, dict, dict
        The estimate, the LP rows it held (record key -> local row indices) and the cache
        for the next call.

    """
    source = SampleSource(snaps, lp_rows, cache)
    est = run_estimate(model, source, options, start=start)
    return est, source.held(), source.new_cache()


# ---------------------------------------------------------------------- sample files
SAMPLES_FORMAT = 'modelerr-samples/1'


def samples_path(estimate_path: str | Path) -> Path:
    """
    Return the samples file beside an estimate file (``est.json`` -> ``est.samples.npz``).

    Another suffix stays in the name (``est.txt`` -> ``est.txt.samples.npz``), so that two
    estimates that differ only by their suffix never share (and overwrite) one samples file.
    """
    p = Path(estimate_path)
    return p.with_name((p.stem if p.suffix == '.json' else p.name) + '.samples.npz')


@dataclass(frozen=True)
class ResumeSamples:
    """The samples a restarted estimator takes: from which file, and what was ignored."""

    records: list
    path: Path
    valid: int | None = None     # the log's bytes of whole blocks (None: an .npz)
    ignored: int = 0             # the log's bytes of damaged or torn stretches, not used
    appendable: bool = True      # False: damage before intact blocks (kept aside, rewritten)
    note: str = ''               # what was lost, one line ('' when nothing)


def resume_samples(estimate_path: str | Path, model: LinearModel) -> ResumeSamples | None:
    """
    Read the samples beside an estimate file for a restart (None: there are none).

    The node's append-only log (``<name>.samples.bin``, :mod:`modelerr_ros.core.samplelog`)
    unless the ``.samples.npz`` that ``modelerr estimate`` writes is newer (an offline
    estimate written over the node's files) or the only one.
    """
    from .samplelog import log_path, scan_log

    log, npz = log_path(estimate_path), samples_path(estimate_path)
    if log.exists() and (not npz.exists()
                         or log.stat().st_mtime_ns >= npz.stat().st_mtime_ns):
        scan = scan_log(log, model)
        return ResumeSamples(scan.records, log, scan.valid, scan.ignored, scan.appendable,
                             scan.describe(log))
    if npz.exists():
        return ResumeSamples(load_samples(npz, model), npz)
    return None


def save_samples(path: str | Path, rows: Sequence[RecordRows | tuple[Any, ...]],
                 model: LinearModel) -> None:
    """
    Write every record's samples (time, u, y with NaN for missing outputs, x0) atomically.

    With these, a restarted estimator rebuilds exactly the rows it had (sensitivities are
    recomputed from the samples).
    """
    arrays: dict[str, np.ndarray] = {}
    names = []
    for k, item in enumerate(rows):
        if isinstance(item, RecordRows):
            rec, x0, warm = item.record, item.x0, item.warmup
        else:
            rec, x0 = item[0], item[1]
            warm = int(item[2]) if len(item) > 2 else 0
        x0 = model.x0 if x0 is None else np.asarray(x0, dtype=float)
        arrays[f'r{k}_warmup'] = np.array(warm)
        arrays[f'r{k}_t'] = np.asarray(rec.time, dtype=float)
        arrays[f'r{k}_u'] = np.asarray(rec.u, dtype=float)
        arrays[f'r{k}_y'] = np.asarray(rec.y, dtype=float)
        arrays[f'r{k}_x0'] = np.asarray(x0, dtype=float)
        names.append(rec.name)
    meta = {'format': SAMPLES_FORMAT, 'model': model.name, 'inputs': list(model.inputs),
            'outputs': list(model.outputs), 'dt': model.dt, 'names': names}
    arrays['meta'] = np.array(json.dumps(meta))
    with atomic_file(path, binary=True) as fh:
        # numpy's stubs type savez's **kwds against its allow_pickle keyword too
        np.savez(fh, **arrays)  # type: ignore[arg-type]


def load_samples(path: str | Path, model: LinearModel
                 ) -> list[tuple[Record, np.ndarray, int]]:
    """
    Read a samples file written by :func:`save_samples`; checks it fits ``model``.

    Raises
    ------
    EstimateError
        Unreadable file, another format, or samples of another model.

    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            meta = json.loads(str(z['meta']))
            data = {k: np.array(z[k]) for k in z.files if k != 'meta'}
        if not isinstance(meta, dict):
            raise ValueError('its meta is not an object')
    except FileNotFoundError:
        raise EstimateError(f'samples file {str(p)!r} not found') from None
    except Exception as exc:  # noqa: BLE001 - a damaged zip or .npy header fails many ways
        raise EstimateError(f'samples file {str(p)!r} is unreadable ({type(exc).__name__}: '
                            f'{str(exc)[:120]}); delete it to start learning afresh') from None
    try:
        return _samples_of(p, meta, data, model)
    except (KeyError, ValueError, TypeError) as exc:
        raise EstimateError(f'samples file {str(p)!r} is damaged ({type(exc).__name__}: '
                            f'{str(exc)[:120]}); delete it to start learning afresh') from None


def _samples_of(p: Path, meta: dict, data: dict, model: LinearModel
                ) -> list[tuple[Record, np.ndarray, int]]:
    """Return the records of a samples file's arrays, checked against ``model``."""
    if meta.get('format') != SAMPLES_FORMAT:
        raise EstimateError(f'samples file {str(p)!r}: format {meta.get("format")!r}, expected '
                            f'{SAMPLES_FORMAT!r}')
    if (meta.get('inputs') != list(model.inputs) or meta.get('outputs') != list(model.outputs)
            or abs(float(meta.get('dt', 0)) - model.dt) > DT_RTOL * model.dt):
        raise EstimateError(f'samples file {str(p)!r} is for model {meta.get("model")!r} '
                            f'(inputs {meta.get("inputs")}, outputs {meta.get("outputs")}, dt '
                            f'{meta.get("dt")}), not for {model.name!r}')
    out = []
    for k, name in enumerate(meta['names']):
        rec = Record(time=data[f'r{k}_t'], u=data[f'r{k}_u'].reshape(-1, model.r),
                     y=data[f'r{k}_y'].reshape(-1, model.m), name=str(name))
        out.append((rec, data[f'r{k}_x0'], int(data.get(f'r{k}_warmup', 0))))
    return out
