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

Ingest updates the nominal state and the sensitivities recursively (bounded work per sample)
and appends the sample's rows to a store that only grows. :meth:`StreamingEstimator.snapshot`
returns read-only views of the rows so far; :meth:`StreamingEstimator.estimate` solves on a
snapshot without touching the ingest state, so a worker thread can solve while samples keep
arriving.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import math
from pathlib import Path
import threading
from typing import Any, Sequence
import zipfile

import numpy as np
import numpy.typing as npt

from .errors import DataError, EstimateError
from .estimate import Estimate
from .fileio import atomic_file
from .initial import estimate_x0
from .model import LinearModel
from .records import DT_RTOL, Record
from .sensitivity import Sensitivities, sensitivities, SensitivityFilter
from .solver import estimate, EstimateOptions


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
    warmup: int = 0


class _RecordStore:
    def __init__(self, model: LinearModel, name: str, x0: np.ndarray, window: int,
                 warmup: int = 0, gain: np.ndarray | None = None) -> None:
        self.name = name
        self.warmup = int(warmup)
        self.x0 = np.array(x0, dtype=float)
        n, r, m, Q = model.n, model.r, model.m, model.Q
        self.t = _Grow(())
        self.u = _Grow((r,))
        self.y = _Grow((m,))
        self.x = _Grow((n,))
        self.yn = _Grow((m,))
        self.S = _Grow((m, Q))
        self.coef = _Grow((m, Q))
        self.filter = SensitivityFilter(model, x0, window, gain=gain)
        self.count = 0

    def snapshot(self) -> RecordRows | None:
        n = self.count
        if n == 0:
            return None
        rec = Record(time=self.t.view(n), u=self.u.view(n), y=self.y.view(n), name=self.name)
        sens = Sensitivities(x=self.x.view(n), yn=self.yn.view(n), S=self.S.view(n),
                             coef=self.coef.view(n))
        return RecordRows(rec, sens, self.x0, self.warmup)


class StreamingEstimator:
    """
    Recursive sensitivities per sample, the batch solver on demand.

    Parameters
    ----------
    model : LinearModel
    options : EstimateOptions, optional
        Passed to :func:`modelerr_ros.core.solver.estimate`; ``variation`` and ``window`` are
        applied at ingest.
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
        # the nominal model's predictor (the solver recomputes it after each correction step)
        info = model.observer_info()
        self.gain = None if info is None else info.L
        self._records: list[_RecordStore] = []
        self._current: _RecordStore | None = None
        self._pending: tuple[str | None, npt.ArrayLike | None] = (None, None)
        self._pending_warmup: int | None = None
        self._lock = threading.Lock()
        self.samples = 0
        self.warmup = int(warmup)
        self._warm: list[tuple[float, np.ndarray, np.ndarray]] = []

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
                             self.window, warmup, self.gain)
        self._records.append(store)
        self._current = store
        return store

    def ingest(self, t: float, u: npt.ArrayLike, y: npt.ArrayLike) -> None:
        """
        Add one sample (time ``t``, inputs ``u``, outputs ``y``).

        An output given as NaN is missing: the nominal state and the sensitivities advance,
        but that output gives no row (no LP constraint, no least-squares term).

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
        if not (math.isfinite(tt) and np.all(np.isfinite(uu))):
            raise DataError(f'sample at time {tt}: non-finite time or input rejected')
        if np.any(np.isinf(yy)):
            raise DataError(f'sample at time {tt}: infinite output rejected (NaN marks a '
                            'missing output)')
        with self._lock:
            store = self._current
            last = None
            if store is not None and store.count:
                last = store.t.data[store.count - 1]
            elif store is None and self._warm:
                last = self._warm[-1][0]
            if last is not None and abs((tt - last) - model.dt) > DT_RTOL * model.dt:
                raise DataError(f'sample at time {tt}: expected time {last + model.dt:.9g} '
                                f'(previous + dt); call new_record() after a gap')
            warmup = self.warmup if self._pending_warmup is None else self._pending_warmup
            if store is None and warmup and self._pending[1] is None:
                self._warm.append((tt, uu, yy))
                if len(self._warm) < warmup:
                    return

                W = self._warm
                x0 = estimate_x0(model, np.array([w[1] for w in W]), np.array([w[2] for w in W]))
                self._warm = []
                self._pending = (self._pending[0], x0)
                store = self._open(warmup)
                for t_w, u_w, y_w in W:   # outputs kept: the solver masks and refits
                    self._store(store, t_w, u_w, y_w, warm=True)
                return
            if store is None:
                store = self._open()
            self._store(store, tt, uu, yy)

    def _store(self, store: _RecordStore, tt: float, uu: np.ndarray, yy: np.ndarray,
               warm: bool = False) -> None:
        """
        Advance the record's filter and append the sample's rows (lock held).

        Warm-up outputs are stored (the solver refits the initial state to them) but do not
        correct a predictor: they only serve the fit.
        """
        x, yn, S, coef = store.filter.step(uu, np.full_like(yy, np.nan) if warm else yy)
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
        """Return read-only views of every record's rows so far (cheap, no copy)."""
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
                       base=[s.sens for s in snaps], x0s=[s.x0 for s in snaps],
                       warmups=[s.warmup for s in snaps])
        return est

    def restore(self, records: Sequence[tuple[Record, npt.ArrayLike | None]]) -> int:
        """
        Add saved records (e.g. from :func:`load_samples`) as closed records.

        Their rows are computed in one batch (the same numbers as ingesting them one by one).
        Returns the number of samples restored; the next :meth:`ingest` starts a new record.
        """
        model = self.model
        disc = model.discretize()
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
            x0v = model.x0 if x0 is None else np.asarray(x0, dtype=float)
            Yp = Y
            if warm and self.gain is not None:   # warm-up outputs only serve the fit
                Yp = np.array(Y)
                Yp[:warm] = np.nan
            sens = sensitivities(model, U, x0v, self.window, disc,
                                 **({} if self.gain is None else {'y': Yp, 'gain': self.gain}))
            store = _RecordStore(model, rec.name, x0v, self.window, warm, self.gain)
            for grow, arr in ((store.t, T), (store.u, U), (store.y, Y), (store.x, sens.x),
                              (store.yn, sens.yn), (store.S, sens.S), (store.coef, sens.coef)):
                grow.data = np.array(arr, dtype=float)
                grow.size = arr.shape[0]
            store.count = T.size
            stores.append(store)
            count += T.size
        with self._lock:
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
        """Forget every sample."""
        with self._lock:
            self._records = []
            self._current = None
            self.samples = 0


# ---------------------------------------------------------------------- sample files
SAMPLES_FORMAT = 'modelerr-samples/1'


def samples_path(estimate_path: str | Path) -> Path:
    """Return the samples file beside an estimate file (``est.json`` -> ``est.samples.npz``)."""
    p = Path(estimate_path)
    return p.with_name(p.stem + '.samples.npz')


def save_samples(path: str | Path, rows: Sequence[RecordRows] | Sequence[tuple[Record, Any]],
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
        np.savez(fh, **arrays)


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
    except FileNotFoundError:
        raise EstimateError(f'samples file {str(p)!r} not found') from None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise EstimateError(f'samples file {str(p)!r} is unreadable ({exc}); delete it to '
                            'start learning afresh') from None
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
