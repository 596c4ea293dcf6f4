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
Fleet campaigns on Dask (dask.distributed): one estimate from many records, on many machines.

The driver (this process) never loads the data. Every record is read on a worker and stays
there, with its sensitivities and its LP rows, as Dask futures; the driver receives

- per record: its name, length and first/last time (for the progress and the estimate);
- per correction iteration: each record's ``Q x Q`` normal terms, summed in record order;
- per constraint-generation round: each record's few most violated rows (the LP holds them in
  global order, see :func:`modelerr_ros.core.lp.generate`).

Every worker function is pure (its result depends only on its arguments), and every value a
worker holds is the result of a task (the driver's models, estimates and LP vectors too: they go
to the cluster as the argument of a task, never with ``Client.scatter``, whose data Dask cannot
recompute), so a worker that dies mid-run is survived: Dask recomputes the lost results from
their lineage. The estimate is the serial one's loop
(:func:`modelerr_ros.core.solver.run_estimate`) over a record source whose parts are futures,
record by record, so the distributed estimate equals the serial one.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
import glob
import logging
import math
import os
from pathlib import Path
import sys
import time
from typing import Any, Callable, Sequence

import numpy as np

from .bag import is_bag, read_bag
from .core.correction import sum_terms
from .core.errors import DataError, ModelerrError, ModelError
from .core.estimate import Estimate, RecordInfo
from .core.lp import _smallest, RowBlock
from .core.model import LinearModel
from .core.records import read_csv, Record
from .core.sensitivity import Sensitivities, sensitivities
from .core.solver import (
    check_warmups, EstimateOptions, mask_warmup, on_block, record_terms, RecordSource,
    run_estimate, sens_part,
)
from .core.validate import check_folds, fold_margins, margin_needed, score_needed, validate_record
from .examples import f16
from .signals import load_params_file, sampler_settings, shipped_config, signal_specs

_GLOB = set('*?[')
_DATA_SUFFIXES = ('.csv', '.mcap', '.db3')
MERGE_FAN_IN = 16  # candidate-row sets merged per task
MESSAGE_LOG = 10   # batches of messages the driver's Dask client keeps for debugging


def expand_paths(paths: Sequence[str]) -> list[str]:
    """
    Expand data arguments to record files (names only, nothing is read).

    Globs are expanded; a folder that is not a bag gives its CSV files and bags (sorted).
    """
    out: list[str] = []
    for p in paths:
        if not os.path.exists(p) and _GLOB & set(p):
            hits = sorted(glob.glob(p))
            if not hits:
                raise DataError(f'{p}: no file matches this pattern')
            out.extend(expand_paths(hits))
        elif os.path.isdir(p) and not os.path.exists(os.path.join(p, 'metadata.yaml')):
            kids = sorted(str(c) for c in Path(p).iterdir()
                          if (c.is_file() and c.suffix in _DATA_SUFFIXES)
                          or (c.is_dir() and (c / 'metadata.yaml').exists()))
            if not kids:
                raise DataError(f'{p}: a folder with no CSV file or bag in it')
            out.extend(kids)
        else:
            out.append(p)
    return out


# ---------------------------------------------------------------------- worker functions
@dataclass(frozen=True)
class _Read:
    """What a read task returns: the records, or the reason they could not be read."""

    records: tuple[Record, ...] = ()
    error: str = ''
    note: str = ''


def read_path(model: LinearModel, path: str, signals: str | None, skip_bad_stamps: bool,
              simulate: Callable[[str], Record] | None = None) -> _Read:
    """Read one CSV or bag (on a worker); errors come back as text, never raised."""
    try:
        if simulate is not None:
            return _Read((simulate(path),))
        if not is_bag(path):
            return _Read((read_csv(path, model),))

        params = load_params_file(signals or shipped_config('signals.yaml'))
        recs, report = read_bag(model, path, signal_specs(model, params),
                                sampler_settings(model, params),
                                skip_bad_stamps=skip_bad_stamps)
        if not recs:
            return _Read(error='the bag holds no complete sample of every signal')
        note = '; '.join(report.warnings)
        return _Read(tuple(recs), note=note)
    except ModelerrError as exc:
        return _Read(error=str(exc))
    except OSError as exc:
        return _Read(error=f'{exc.strerror or exc}: {exc.filename or path}')
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported, not raised
        return _Read(error=f'{type(exc).__name__}: {exc}')


def _meta(read: _Read) -> tuple[str, list[tuple[str, int, float, float, int, int]]]:
    return read.error or read.note and ('note:' + read.note), [
        (r.name, r.N, float(r.time[0]), float(r.time[-1]), r.u.shape[1], r.y.shape[1])
        for r in read.records]


def _pick(read: _Read, j: int, name: str) -> Record:
    rec = read.records[j]
    return rec if rec.name == name else replace(rec, name=name)


def _sens(rec: Record, model: LinearModel, disc, gain, window: int, x0=None) -> Sensitivities:
    if gain is None:
        return sensitivities(model, rec.u, x0, window, disc)
    return sensitivities(model, rec.u, x0, window, disc, y=rec.y, gain=gain)


def _fit_x0(rec: Record, model: LinearModel, disc, w: int) -> np.ndarray:
    from .core.initial import estimate_x0
    return estimate_x0(model, rec.u[:w], rec.y[:w], disc=disc)


def _width_sum(est: Estimate, rec: Record, margin: float, k: int) -> tuple[np.ndarray, int]:
    """Sum and count of the interval widths after the predictor's settling (tuning)."""
    from .core.rmi import intervals
    w = intervals(est.with_margin(margin), rec, k=k).width[est.settle:]
    return w.sum(axis=0), int(w.shape[0])


def _value(value: Any) -> Any:
    """Return ``value``: a task holding a driver's value on the cluster (see :func:`_put`)."""
    return value


def _put(client: Any, value: Any) -> Any:
    """
    Put a driver's value on the cluster as a task's result, a future the tasks share.

    Unlike ``client.scatter``, whose data is lost with its worker (the tasks needing it then
    fail with ``lost dependencies``), the scheduler keeps the task, so it recomputes the value
    on another worker.
    """
    return client.submit(_value, value, pure=False)


def _merge(k: int, *found: tuple[np.ndarray, np.ndarray, np.ndarray]
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keep the ``k`` smallest (key, then id) of several sources' candidate rows."""
    ids, key, a = (np.concatenate([f[i] for f in found]) for i in range(3))
    sel = _smallest(key, ids, k)
    return ids[sel], key[sel], a[sel]


def _margin(est: Estimate, rec: Record, k: int) -> float:
    return margin_needed(est, rec, k)


def _score(est: Estimate, rec: Record, k: int) -> float:
    return score_needed(est, rec, k)


def _validate(est: Estimate, rec: Record, k: int, onset: float | None):
    return validate_record(est, rec, k, onset)


class _DaskSource(RecordSource):
    """
    Records held on the cluster as a record source: every part is a future on a worker.

    The correction's terms come back per record (``Q x Q``, summed in record order), the
    generation's candidate rows merged on the workers (the driver receives ``k`` rows a
    round, not ``k`` per record).
    """

    def __init__(self, fleet: 'Fleet', records: Sequence['FleetRecord'],
                 warmups: Sequence[int] | None, method: str) -> None:
        super().__init__([r.name for r in records], [r.samples for r in records])
        self.fleet = fleet
        self.method = method
        self.client = fleet.client
        self.fleet_records = list(records)
        self.warm = [int(w) for w in warmups] if warmups is not None else [0] * len(records)

    def prepare(self, model: LinearModel, window: int) -> None:
        super().prepare(model, window)
        check_warmups(self.names, self.lengths, self.warm)
        # the warm-up outputs only serve the state fit: masked in the records the rows use
        self.fit_f = [r.future for r in self.fleet_records]
        self.rf = [self.client.submit(mask_warmup, f, w) if w else f
                   for f, w in zip(self.fit_f, self.warm)]

    def _on_cluster(self, current: LinearModel, disc) -> tuple[Any, Any, list]:
        """Return the model and its discretisation as tasks, and the fitted initial states."""
        c_ = self.client
        mf, df = _put(c_, current), _put(c_, disc)
        x0s = [c_.submit(_fit_x0, f, mf, df, w) if w else None
               for f, w in zip(self.fit_f, self.warm)]
        return mf, df, x0s

    def terms(self, current: LinearModel, disc, info, c: np.ndarray,
              stage: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Every record's share of a correction step, as the batch estimate's."""
        c_ = self.client
        mf, df, x0s = self._on_cluster(current, disc)
        gain = None if info is None else info.L
        settle = 0 if info is None else int(info.settle)
        W = self.model.weights
        futs = [c_.submit(record_terms, r, mf, df, gain, settle, self.window, W, x0)
                for r, x0 in zip(self.rf, x0s)]
        return sum_terms(c_.gather(futs), self.model.Q)

    def rows(self, current: LinearModel, disc, info, c: np.ndarray, noise: np.ndarray,
             settle: int, correcting: bool, stage: str | None = None) -> None:
        c_ = self.client
        mf, df, x0s = self._on_cluster(current, disc)
        gain = None if info is None else info.L
        offsets = self.offsets(current.m)
        sens = [c_.submit(_sens, r, mf, df, gain, self.window, x0) for r, x0 in zip(self.rf, x0s)]
        self.parts = [c_.submit(sens_part, r, s, noise, settle, int(off))
                      for r, s, off in zip(self.rf, sens, offsets)]

    def apply(self, fn: Callable, *args) -> list:
        return self.client.gather([self.client.submit(fn, p, *args) for p in self.parts])

    def update(self, fn: Callable, *args) -> None:
        self.parts = [self.client.submit(fn, p, *args) for p in self.parts]

    def lp_apply(self, fn: Callable, *args) -> list:
        c_ = self.client
        big = [_put(c_, a) if isinstance(a, np.ndarray) and a.size > 1000 else a for a in args]
        futs = [c_.submit(on_block, p, fn, *big) for p in self.parts]
        if fn in (RowBlock.easiest, RowBlock.violated):
            # candidate rows: merged on the workers in a tree, keeping the k smallest,
            # so the driver receives k rows, not k per record
            k = int(args[-1])
            while len(futs) > 1:
                futs = [c_.submit(_merge, k, *futs[i:i + MERGE_FAN_IN])
                        for i in range(0, len(futs), MERGE_FAN_IN)]
        return c_.gather(futs)

    def all_rows(self) -> tuple[np.ndarray, np.ndarray]:
        coef, b = super().all_rows()
        self.fleet.log(f'LP ({self.method}) on the driver: {b.size} rows')
        return coef, b

    def row_label(self, outputs: Sequence[str]) -> Callable[[int], str]:
        records, m, dt = self.fleet_records, len(outputs), self.model.dt
        offsets = self.offsets(m)

        def label(row: int) -> str:
            k = int(np.searchsorted(offsets, row, side='right') - 1)
            p, o = divmod(row - int(offsets[k]), m)
            return (f'record {records[k].name!r} sample {p} (time '
                    f'{records[k].start + p * dt:.6g} s), output {outputs[o]!r}')
        return label

    def infos(self) -> tuple[RecordInfo, ...]:
        return tuple(RecordInfo(r.name, r.samples, r.start, r.end) for r in self.fleet_records)


# ---------------------------------------------------------------------- driver
@dataclass(frozen=True)
class FleetRecord:
    """A record held on the cluster: its future and what the driver knows of it."""

    future: Any
    name: str
    samples: int
    start: float
    end: float
    source: str


class Fleet:
    """
    A Dask client for fleet campaigns.

    It runs on a local cluster of ``workers`` processes, or on the scheduler at ``address``.

    Parameters
    ----------
    workers : int, optional
        Start a :class:`distributed.LocalCluster` with this many single-threaded processes.
    address : str, optional
        Connect to a running scheduler (``tcp://host:8786``) instead.
    log : callable, optional
        Receives progress lines (default: stderr).
    on_event : callable, optional
        ``on_event(what, number)`` after every correction iteration (``'correction'``) and LP
        round (``'lp'``), on the driver (tests use it to disturb the cluster at a known point).
    client : distributed.Client, optional
        An existing client (neither ``workers`` nor ``address``).

    """

    def __init__(self, workers: int | None = None, address: str | None = None,
                 log: Callable[[str], None] | None = None,
                 on_event: Callable[[str, int], None] | None = None, client: Any = None):
        import dask
        from distributed import Client, LocalCluster

        self.log = log or (lambda text: print(f'fleet: {text}', file=sys.stderr, flush=True))
        self.on_event = on_event
        self._own = client is None
        self.cluster = None
        # the client keeps its last N batches of messages to the scheduler for debugging
        # (1000 by default: every task specification of a campaign of a few hundred records,
        # 66 kB per record measured): kept short, the driver's memory does not grow with them
        with dask.config.set({'distributed.admin.low-level-log-length': MESSAGE_LOG}):
            if client is not None:
                self.client = client
            elif address:
                try:
                    self.client = Client(address, timeout='20s')
                except (OSError, TimeoutError) as exc:
                    raise DataError(f'--dask {address}: no Dask scheduler answers there '
                                    f'({exc}); start one with `dask scheduler`') from None
            else:
                self.cluster = LocalCluster(n_workers=int(workers or 1), threads_per_worker=1,
                                            processes=True, dashboard_address=':0',
                                            silence_logs=40)
                self.client = Client(self.cluster)
        n = len(self.client.scheduler_info().get('workers', {}))
        self.log(f'Dask scheduler {self.client.scheduler.address}, {n} worker(s), dashboard '
                 f'{self.client.dashboard_link}')

    def close(self) -> None:
        """
        Close the client (and the local cluster this object started), quietly.

        A local cluster's workers and scheduler log their shutdown races (a worker's heartbeat
        meeting a closed scheduler, a comm closed mid-message) as errors with tracebacks, on
        the driver's stderr, after the campaign's own last line: they are silenced, in the
        workers first, then here while the client and the cluster close (client first).
        """
        if not self._own:
            return
        if self.cluster is not None:
            try:
                self.client.run(_silence_logs, on_error='ignore')
            except Exception:  # noqa: BLE001 - a cluster that cannot be told still closes
                pass
        before = logging.root.manager.disable
        logging.disable(logging.ERROR)
        try:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()
        finally:
            logging.disable(before)

    def __enter__(self) -> 'Fleet':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ records
    def read(self, model: LinearModel, paths: Sequence[str], signals: str | None = None,
             skip_bad: bool = False, skip_bad_stamps: bool = False,
             simulate: Callable[[str], Record] | None = None
             ) -> tuple[list[FleetRecord], list[str]]:
        """
        Read every path on the workers; returns the records and the skipped paths.

        ``simulate`` (benchmarks, tests): a pure function ``name -> Record`` run on the
        workers instead of reading files.
        """
        if simulate is None:
            paths = expand_paths(paths)
            if not signals and any(is_bag(p) for p in paths):
                bag = next(p for p in paths if is_bag(p))
                from .signals import needs_signals

                raise DataError(needs_signals(bag))
        if not paths:
            raise DataError('no records given: pass at least one data file')
        t0 = time.perf_counter()
        reads = [self.client.submit(read_path, model, p, signals, skip_bad_stamps, simulate,
                                    key=f'read-{i}-{_token(p)}', pure=False)
                 for i, p in enumerate(paths)]
        metas = [self.client.submit(_meta, r, pure=False) for r in reads]
        got = self._gather_meta(metas, len(paths), t0)
        skipped = self._skipped(paths, got, skip_bad)
        entries = [(p, r, j, meta) for p, r, (err, metas_p) in zip(paths, reads, got)
                   if p not in skipped for j, meta in enumerate(metas_p)]
        names = [meta[0] for *_, meta in entries]
        if len(set(names)) != len(names):
            names = [f'{n}#{k}' for k, n in enumerate(names)]
        recs = []
        for (p, r, j, meta), name in zip(entries, names):
            if meta[4] != model.r or meta[5] != model.m:
                raise DataError(f'record {name!r} has {meta[4]} inputs and {meta[5]} outputs, '
                                f'the model {model.r} and {model.m}')
            recs.append(FleetRecord(self.client.submit(_pick, r, j, name), name, meta[1],
                                    meta[2], meta[3], p))
        if not recs:
            raise DataError('no readable record left (every one was skipped)')
        return recs, skipped

    def _gather_meta(self, metas: list[Any], count: int, t0: float) -> list[Any]:
        """Return each path's (error, record summaries) as they arrive, logging the progress."""
        from distributed import as_completed

        index = {m.key: i for i, m in enumerate(metas)}
        got: list[Any] = [None] * count
        last, done, rows = t0, 0, 0
        for fut in as_completed(metas):
            i = index[fut.key]
            got[i] = fut.result()
            done += 1
            rows += sum(n * mm for _, n, *_rest, mm in got[i][1])
            now = time.perf_counter()
            if now - last > 2.0 or done == count:
                last = now
                self.log(f'records read {done}/{count}, {rows} rows ('
                         f'{done / max(now - t0, 1e-9):.1f} records/s)')
        return got

    def _skipped(self, paths: Sequence[str], got: list[Any], skip_bad: bool) -> list[str]:
        """Return the paths that could not be read (an error without ``skip_bad``); log notes."""
        skipped: list[str] = []
        for p, (err, _) in zip(paths, got):
            if err and not err.startswith('note:'):
                if not skip_bad:
                    raise DataError(f'record {p} cannot be read: {err} (fix or remove it, or '
                                    'pass --skip-bad to leave unreadable records out)')
                self.log(f'warning: skipping {p}: {err}')
                skipped.append(p)
            elif err:
                self.log(f'warning: {p}: {err[5:]}')
        return skipped

    # ------------------------------------------------------------------ estimate
    def estimate(self, model: LinearModel, records: Sequence[FleetRecord],
                 options: EstimateOptions | None = None, label: str = '',
                 warmups: Sequence[int] | None = None) -> Estimate:
        """
        Compute :func:`modelerr_ros.core.solver.estimate` on the cluster.

        The estimate loop (:func:`modelerr_ros.core.solver.run_estimate`) with the records'
        simulations, terms and rows on the workers. ``warmups`` (samples per record,
        ``--start-state estimate``): each record's initial state is fitted on its worker to
        its first samples, which give no rows, and refitted after every correction step, as
        the serial estimate does. With ``--lp full`` or ``heuristic`` the rows are built on
        the workers but the one LP over all of them is solved on the driver, which then holds
        every row (``generation``, the default, holds only the active ones).
        """
        opts = options or EstimateOptions()
        tag = f'{label}: ' if label else ''
        t0 = time.perf_counter()
        rows = sum(r.samples for r in records) * model.m

        def on_round(stage: str, number: int, value: float) -> None:
            took = time.perf_counter() - t0
            if stage == 'correction':
                self.log(f'{tag}correction iteration {number}: step {value:.3g} ({took:.1f} s)')
            else:
                self.log(f'{tag}LP round {number}: {int(value)} rows in the LP of {rows} '
                         f'({took:.1f} s)')
            if self.on_event:
                self.on_event('correction' if stage == 'correction' else 'lp', number)
        source = _DaskSource(self, records, warmups, opts.lp_method)
        return run_estimate(model, source, opts, on_round=on_round)

    # ------------------------------------------------------------------ validation
    def margins(self, est: Estimate, records: Sequence[FleetRecord], k: int) -> list[float]:
        """:func:`modelerr_ros.core.validate.margin_needed` of every record, on the workers."""
        ef = _put(self.client, est)
        return self.client.gather([self.client.submit(_margin, ef, r.future, k)
                                   for r in records])

    def calibrate(self, est: Estimate, heldout: Sequence[FleetRecord], k: int) -> float:
        """:func:`modelerr_ros.core.validate.calibrate` on the workers."""
        if not heldout:
            raise DataError('calibration needs at least one held-out record')
        margins = self.margins(est, heldout, k)
        worst = int(np.argmax(margins))
        if not math.isfinite(margins[worst]):
            raise DataError(f'record {heldout[worst].name!r} has a residual that no margin '
                            'covers (all tolerance terms are zero there); add it to the '
                            'training records')
        return float(margins[worst])

    def cross_validate(self, model: LinearModel, records: Sequence[FleetRecord],
                       options: EstimateOptions | None = None, k: int = 3,
                       folds: int | None = None) -> tuple[float, list[float]]:
        """:func:`modelerr_ros.core.validate.cross_validate` with the folds in parallel."""
        scores = self.left_out_scores(model, records, options, k, folds)
        return fold_margins([r.name for r in records], scores, folds)

    def left_out_scores(self, model: LinearModel, records: Sequence[FleetRecord],
                        options: EstimateOptions | None = None, k: int = 3,
                        folds: int | None = None) -> list[float]:
        """:func:`modelerr_ros.core.validate.left_out_scores` with the folds in parallel."""
        folds = check_folds(len(records), folds)

        def one(f: int) -> list[float]:
            held = [r for i, r in enumerate(records) if i % folds == f]
            train = [r for i, r in enumerate(records) if i % folds != f]
            est = self.estimate(model, train, options, label=f'fold {f + 1}/{folds}')
            ef = _put(self.client, est)
            return self.client.gather([self.client.submit(_score, ef, r.future, k)
                                       for r in held])
        with ThreadPoolExecutor(max_workers=min(folds, 8)) as pool:
            per_fold = list(pool.map(one, range(folds)))
        scores = [0.0] * len(records)
        for f, got in enumerate(per_fold):
            for i, s in zip(range(f, len(records), folds), got):
                scores[i] = s
        return scores

    def tune_observer(self, model: LinearModel, records: Sequence[FleetRecord],
                      options: EstimateOptions | None = None, k: int = 3,
                      grid: Sequence[float] | None = None) -> tuple[float, float, list]:
        """
        :func:`modelerr_ros.core.validate.tune_observer` with the left-out estimates in parallel.

        Every scale's leave-one-record-out estimates run on the cluster at once; the left-out
        margins and interval widths are measured on the workers (the driver receives a sum and a
        count per record).
        """
        from .core.validate import TUNE_GRID, TuneRow

        grid = TUNE_GRID if grid is None else tuple(grid)
        if model.observer is None or model.observer.kind != 'kalman':
            raise ModelError('--tune-observer needs an observer of kind kalman in the model '
                             "file (add 'observer: {kind: kalman}')")
        if len(records) < 2:
            raise DataError('--tune-observer needs at least 2 training records (leave-one-out)')
        nu = np.where(model.noise > 0, model.noise, 1.0)

        def fold(m: LinearModel, i: int, label: str) -> tuple[Estimate, float]:
            others = [r for j, r in enumerate(records) if j != i]
            est = self.estimate(m, others, options, label=label)
            return est, self.margins(est, [records[i]], k)[0]

        def one(scale: float) -> TuneRow:
            try:
                m = model.with_observer(model.observer.with_process_noise(scale))
                with ThreadPoolExecutor(max_workers=min(len(records), 8)) as pool:
                    folds = list(pool.map(
                        lambda i: fold(m, i, f'scale {scale:.0e} left out {records[i].name}'),
                        range(len(records))))
                margin = max(f[1] for f in folds)
                if not math.isfinite(margin):
                    raise DataError('a left-out record has a residual no margin covers')
                sums = self.client.gather([
                    self.client.submit(_width_sum, _put(self.client, est), r.future, margin, k)
                    for (est, _), r in zip(folds, records)])
                width = sum(w for w, _ in sums) / sum(n for _, n in sums)
                return TuneRow(scale, margin, width, float(np.mean(width / nu)))
            except ModelerrError as exc:
                return TuneRow(scale, math.nan, np.full(model.m, math.nan), math.inf,
                               str(exc).split(' (')[0][:70])
        rows = [one(scale) for scale in grid]
        ok = [r for r in rows if not r.error]
        if not ok:
            raise DataError('--tune-observer: no process-noise scale of the grid works ('
                            f'{rows[0].error}); check the observer settings')
        best = min(ok, key=lambda r: r.score)
        return best.scale, best.margin, rows

    def validate(self, est: Estimate, records: Sequence[FleetRecord], k: int,
                 onsets: Sequence[float | None] | None = None) -> list:
        """:func:`modelerr_ros.core.validate.validate_record` of every record, on the workers."""
        ef = _put(self.client, est)
        onsets = list(onsets) if onsets is not None else [None] * len(records)
        return self.client.gather([self.client.submit(_validate, ef, r.future, k, o)
                                   for r, o in zip(records, onsets)])


def _silence_logs() -> None:
    """Drop log records up to errors in this process (a worker of a closing local cluster)."""
    logging.disable(logging.ERROR)


def _token(text: str) -> str:
    from dask.base import tokenize
    return tokenize(text)


@dataclass(frozen=True)
class SimulatedF16:
    """
    A pure ``name -> Record`` for :meth:`Fleet.read` (tests, benchmarks).

    The name ``'...-SEED'`` gives the F-16 flight of that seed, simulated on the worker.
    """

    duration: float = 500.0
    noise: bool = False

    def __call__(self, name: str) -> Record:
        seed = int(str(name).rsplit('-', 1)[-1])
        rec, _ = f16.simulate(duration=self.duration, seed=seed, noise=self.noise)
        return replace(rec, name=str(name))
