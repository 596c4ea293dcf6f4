"""Streaming estimator: ingest samples one at a time, estimate on demand.

Ingest updates the nominal state and the sensitivities recursively (bounded work per sample)
and appends the sample's rows to a store that only grows. :meth:`StreamingEstimator.snapshot`
returns read-only views of the rows so far; :meth:`StreamingEstimator.estimate` solves on a
snapshot without touching the ingest state, so a worker thread can solve while samples keep
arriving.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import threading
from typing import Sequence

import numpy as np
import numpy.typing as npt

from .errors import DataError
from .estimate import Estimate
from .model import LinearModel
from .records import DT_RTOL, Record
from .sensitivity import Sensitivities, SensitivityFilter
from .solver import EstimateOptions, estimate


class _Grow:
    """Append-only array; views handed out stay valid after growth."""

    def __init__(self, shape: tuple[int, ...], capacity: int = 1024) -> None:
        self.data = np.empty((capacity,) + shape)
        self.size = 0

    def append(self, row: np.ndarray) -> None:
        if self.size == self.data.shape[0]:
            new = np.empty((2 * self.data.shape[0],) + self.data.shape[1:])
            new[:self.size] = self.data[:self.size]
            self.data = new
        self.data[self.size] = row
        self.size += 1

    def view(self, n: int) -> np.ndarray:
        v = self.data[:n]
        v = v.view()
        v.setflags(write=False)
        return v


@dataclass(frozen=True)
class RecordRows:
    """Read-only snapshot of one record's samples and rows."""

    record: Record
    sens: Sensitivities
    x0: np.ndarray


class _RecordStore:
    def __init__(self, model: LinearModel, name: str, x0: np.ndarray, window: int) -> None:
        self.name = name
        self.x0 = np.array(x0, dtype=float)
        n, r, m, Q = model.n, model.r, model.m, model.Q
        self.t = _Grow(())
        self.u = _Grow((r,))
        self.y = _Grow((m,))
        self.x = _Grow((n,))
        self.yn = _Grow((m,))
        self.S = _Grow((m, Q))
        self.coef = _Grow((m, Q))
        self.filter = SensitivityFilter(model, x0, window)
        self.count = 0

    def snapshot(self) -> RecordRows | None:
        n = self.count
        if n == 0:
            return None
        rec = Record(time=self.t.view(n), u=self.u.view(n), y=self.y.view(n), name=self.name)
        sens = Sensitivities(x=self.x.view(n), yn=self.yn.view(n), S=self.S.view(n),
                             coef=self.coef.view(n))
        return RecordRows(rec, sens, self.x0)


class StreamingEstimator:
    """Recursive sensitivities per sample, the batch solver on demand.

    Parameters
    ----------
    model : LinearModel
    options : EstimateOptions, optional
        Passed to :func:`modelerr_ros.core.solver.estimate`; ``variation`` and ``window`` are
        applied at ingest.
    """

    def __init__(self, model: LinearModel, options: EstimateOptions | None = None) -> None:
        self.options = options or EstimateOptions()
        if self.options.variation is not None:
            model = model.with_variation(self.options.variation)
        self.model = model
        self.window = (model.default_window() if self.options.window is None
                       else int(self.options.window))
        self._records: list[_RecordStore] = []
        self._current: _RecordStore | None = None
        self._pending: tuple[str | None, npt.ArrayLike | None] = (None, None)
        self._lock = threading.Lock()
        self.samples = 0

    # ------------------------------------------------------------------ ingest
    def new_record(self, name: str | None = None, x0: npt.ArrayLike | None = None) -> None:
        """Close the current record; the next sample starts a new one (no continuity)."""
        with self._lock:
            self._current = None
            self._pending = (name, x0)

    def _open(self) -> _RecordStore:
        name, x0 = self._pending
        self._pending = (None, None)
        store = _RecordStore(self.model, name or f'record{len(self._records)}',
                             self.model.x0 if x0 is None else np.asarray(x0, dtype=float),
                             self.window)
        self._records.append(store)
        self._current = store
        return store

    def ingest(self, t: float, u: npt.ArrayLike, y: npt.ArrayLike) -> None:
        """Add one sample (time ``t``, inputs ``u``, outputs ``y``).

        Raises
        ------
        DataError
            Non-finite values, wrong sizes, or a time that is not the previous time plus
            ``dt`` (start a new record with :meth:`new_record` after a gap). Nothing is stored
            for a rejected sample.
        """
        model = self.model
        uu = np.asarray(u, dtype=float).reshape(-1)
        yy = np.asarray(y, dtype=float).reshape(-1)
        tt = float(t)
        if uu.size != model.r or yy.size != model.m:
            raise DataError(f'sample at time {tt}: {uu.size} inputs and {yy.size} outputs, the '
                            f'model has {model.r} and {model.m}')
        if not (math.isfinite(tt) and np.all(np.isfinite(uu)) and np.all(np.isfinite(yy))):
            raise DataError(f'sample at time {tt}: non-finite value rejected')
        with self._lock:
            store = self._current
            if store is not None and store.count:
                last = store.t.data[store.count - 1]
                if abs((tt - last) - model.dt) > DT_RTOL * model.dt:
                    raise DataError(f'sample at time {tt}: expected time {last + model.dt:.9g} '
                                    f'(previous + dt); call new_record() after a gap')
            if store is None:
                store = self._open()
            x, yn, S, coef = store.filter.step(uu)
            store.t.append(tt)
            store.u.append(uu)
            store.y.append(yy)
            store.x.append(x)
            store.yn.append(yn)
            store.S.append(S)
            store.coef.append(coef)
            store.count += 1
            self.samples += 1

    def ingest_chunk(self, t: npt.ArrayLike, u: npt.ArrayLike, y: npt.ArrayLike) -> None:
        """Add several consecutive samples (rows of ``t``, ``u``, ``y``)."""
        T = np.asarray(t, dtype=float).reshape(-1)
        U = np.asarray(u, dtype=float).reshape(T.size, -1)
        Y = np.asarray(y, dtype=float).reshape(T.size, -1)
        for k in range(T.size):
            self.ingest(T[k], U[k], Y[k])

    # ------------------------------------------------------------------ solve
    def snapshot(self) -> list[RecordRows]:
        """Read-only views of every record's rows so far (cheap, no copy)."""
        with self._lock:
            snaps = [s.snapshot() for s in self._records]
        return [s for s in snaps if s is not None and s.record.N >= 2]

    def estimate(self, snapshot: Sequence[RecordRows] | None = None) -> Estimate:
        """Solve on a snapshot (default: now). Does not change the ingest state."""
        snaps = self.snapshot() if snapshot is None else list(snapshot)
        if not snaps:
            raise DataError('no complete record yet: ingest at least 2 consecutive samples')
        opts = EstimateOptions(**{**self.options.__dict__, 'variation': None,
                                  'window': self.window})
        est = estimate(self.model, [s.record for s in snaps], opts,
                       base=[s.sens for s in snaps], x0s=[s.x0 for s in snaps])
        return est

    def reset(self) -> None:
        """Forget every sample."""
        with self._lock:
            self._records = []
            self._current = None
            self.samples = 0
