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
The estimator's learning state and decisions, without ROS.

:class:`EstimatorCore` owns what the estimator node learns and decides: the samples it takes
(records, warm-ups, the learning gate), when a solve runs and whether its result still counts,
what ``~/freeze``, ``~/reset``, ``~/solve_now`` and an accepted diagnosis do, and the estimate
and samples files. Its methods take plain values and return plain results (log lines as
:class:`Note`, service answers as strings); the node turns them into messages, logs and
responses, so tests drive the learning in-process without DDS.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import json
import math
from pathlib import Path
import threading
from typing import Any, Callable

import numpy as np

from ..core.errors import DataError, ModelerrError, UsageError
from ..core.estimate import Estimate
from ..core.fileio import unique_pairs
from ..core.gate import LearningGate
from ..core.initial import warmup_samples
from ..core.samplelog import log_path, SampleLog
from ..core.solver import corrected_model, EstimateOptions
from ..core.stream import resume_samples, StreamingEstimator
from ..core.validate import restart_factor

OK, WARN, ERROR = 0, 1, 2


MAX_ONSET_S = 1e10   # an accepted onset (s of stamp time): beyond it, not a time


@dataclass(frozen=True)
class Note:
    """A line for the node's log: its level (``info``, ``warning``, ``error``) and text."""

    level: str
    text: str


@dataclass(frozen=True)
class Ingested:
    """What taking one sample gave: lines to log, whether to wake the solver, a refusal."""

    notes: tuple[Note, ...] = ()
    request_solve: bool = False
    rejected: str = ''     # why the sample was refused (the node logs it at most every 5 s)


@dataclass(frozen=True)
class SolveNow:
    """The answer to ``~/solve_now``: success, its message, and whether to wake the solver."""

    success: bool
    message: str
    wake: bool = False


@dataclass(frozen=True)
class SolveJob:
    """A solve to run: a snapshot, its learned samples, the generation and final flag."""

    snap: list
    samples: int
    generation: int
    final: bool


@dataclass(frozen=True)
class Solved:
    """What a solve gave: the estimate (None: failed), the error, a warning to log."""

    est: Estimate | None
    error: str = ''
    restart_warning: str = ''    # no restart margin measured (logged at most every 60 s)


@dataclass(frozen=True)
class CoreSettings:
    """The node's parameters the learning reads (``min_samples`` and the alarm ones can change)."""

    mode: str = 'adaptive'
    learn_duration_s: float = 300.0
    min_samples: int = 10
    pause_on_alarm: bool = True
    alarm_hold_s: float = 30.0
    solve_period_s: float = 120.0
    estimate_file: str = ''
    time_folds: int = 0
    warmup_s: float = 0.0


def _no_warmup(sample: Any, fresh: bool) -> int:
    """Return 0: every record starts from the model's ``x0`` (the default record warm-up)."""
    return 0


class EstimatorCore:
    """
    Learn from grid samples and decide the solves, without ROS.

    Parameters
    ----------
    model : LinearModel
    options : EstimateOptions
        The solve's options (the node's ``correction``, ``lp_method``, ``window``,
        ``false_alarm_risk``).
    settings : CoreSettings
    record_warmup : callable, optional
        ``(sample, fresh) -> int``: the warm-up of the record ``sample`` starts (``fresh``: the
        node's very first record, never reset); default 0.
    warmup : int
        The streaming estimator's default warm-up.

    """

    def __init__(self, model: Any, options: EstimateOptions, settings: CoreSettings,
                 record_warmup: Callable[[Any, bool], int] = _no_warmup,
                 warmup: int = 0) -> None:
        self.model = model
        self.options = options
        self.settings = settings
        self._record_warmup = record_warmup
        self.stream = StreamingEstimator(model, options, warmup=warmup)
        # the samples file, appended at every solve and at a stop
        self.samples_log = (SampleLog(log_path(settings.estimate_file), model)
                            if settings.estimate_file else None)
        # frozen, alarm, hold, learned: one small state machine (under ``lock`` where the
        # solver's thread reads it)
        self.gate = LearningGate(
            pause_on_alarm=settings.pause_on_alarm, alarm_hold_s=settings.alarm_hold_s,
            learn_s=(settings.learn_duration_s if settings.mode == 'learn_then_monitor'
                     else None), dt=model.dt)
        self.lock = threading.Lock()
        self._init_solve_state()
        self.rebased_s: float | None = None   # onset (stamp s) of the last accepted diagnosis
        self.rebases = 0
        self.rejected_accepted = 0

    def _init_solve_state(self) -> None:
        """Set the record and solve bookkeeping."""
        self._record_id: int | None = None
        self._was_reset = False
        self._margin = 1.0   # the resumed estimate's margin, kept on every re-solve
        self.time_fold_note = ''   # what the last solve's folds in time gave (time_folds)
        self.rejected_core = 0
        self.latest: Estimate | None = None
        self.last_solve: dict[str, Any] = {}
        self.last_outcome = 'no solve yet'
        self.solves = 0
        self.last_error = ''
        self.write_error = ''
        self._info_at_solve = -1     # learned samples of the latest estimate
        self._info_at_fail = -1      # learned samples of the last failed solve
        self._generation = 0         # bumped by a forget: a solve started before it is dropped
        self._force = False
        self.busy = False
        self._info_busy = -1         # learned samples of the solve under way

    def configure(self, settings: CoreSettings) -> None:
        """Take new run-time settings (an alarm in force pauses at once when switched on)."""
        self.settings = settings
        self.gate.configure(pause_on_alarm=settings.pause_on_alarm,
                            alarm_hold_s=settings.alarm_hold_s)

    # ------------------------------------------------------------------ learning state
    @property
    def learning(self) -> bool:
        """Tell whether samples are learned now (see :class:`LearningGate`)."""
        return self.gate.learning

    def pause_reason(self) -> str:
        """Return why learning is paused ('' when learning)."""
        return self.gate.reason()

    def ingest(self, s: Any) -> Ingested:
        """
        Take one grid sample (a :class:`~modelerr_ros.core.sampler.Sample`).

        While not learning its outputs are masked (NaN), so the nominal state goes on but no row
        is added.
        """
        notes = []
        if s.record != self._record_id:
            fresh = self._record_id is None and not self._was_reset
            self._record_id = s.record
            warm = self._record_warmup(s, fresh)
            self.stream.new_record(f'live{self.stream.record_count}', warmup=warm)
            if not fresh:
                notes.append(Note('info', (
                    f'record live{self.stream.record_count} starts mid-flight at '
                    f'{s.stamp_ns * 1e-9:.3f} s (after a gap, dropped messages or a time '
                    f'reset): ' + (f'initial state fitted to its first {warm} samples' if warm
                                   else "the observer's settling samples give no rows"))))
        verdict = self.gate.sample(s.time)
        if verdict.resumed:
            notes.append(Note('info', f'no RMI alarm for {self.settings.alarm_hold_s:g} s of '
                                      'data: learning again'))
        learning = verdict.learn
        y = s.y if learning else np.full(self.model.m, np.nan)
        try:
            self.stream.ingest(s.time, s.u, y)
        except ModelerrError as exc:
            self.rejected_core += 1
            return Ingested(tuple(notes), rejected=str(exc))
        with self.lock:
            over = self.gate.taken(learning)
        if over:
            notes.append(Note('info', f'learned {self.settings.learn_duration_s:g} s of data: '
                                      'final solve, then monitoring only'))
        return Ingested(tuple(notes), request_solve=over)

    def alarm(self, raised: bool) -> Note | None:
        """
        Take the RMI alarm; return the line to log when it pauses learning.

        Learning resumes ``alarm_hold_s`` of data after the alarm clears, counted from the next
        sample (the alarm carries no stamp).
        """
        if self.gate.alarm(raised):
            return Note('warning', 'RMI alarm: learning paused until the alarm has been clear '
                                   f'for {self.settings.alarm_hold_s:g} s of data (see '
                                   '/diagnostics)')
        return None

    def freeze(self, on: bool) -> str:
        """Freeze or unfreeze learning; return the service's message."""
        self.gate.freeze(on)
        return 'learning frozen' if self.gate.frozen else (
            'learning unfrozen' + (f' (still paused: {self.pause_reason()})'
                                   if not self.learning else ''))

    # ------------------------------------------------------------------ forgetting
    def forget(self, outcome: str) -> int:
        """Forget every sample and learn afresh (a solve under way is dropped); return how many."""
        n = self.stream.samples
        with self.lock:
            self.stream.reset()
            self._generation += 1
            self._record_id = None
            self._was_reset = True
            self._info_at_solve = -1
            self._info_at_fail = -1
            self.last_error = ''
            self.gate.reset()
            self.last_outcome = outcome
        return n

    def _keep_before(self, suffix: str) -> None:
        """
        Put the samples on disk, to be kept as ``<file><suffix>`` at the next rewrite.

        The samples not yet written (all of them before the first solve) are written first,
        so what the node forgets is never lost.
        """
        if self.samples_log is None:
            return
        snap = self.stream.snapshot()
        if snap:
            try:
                self.samples_log.write(snap)
            except OSError:
                pass      # the next write (and its error line) says what could not be kept
        self.samples_log.keep_aside(suffix)

    def reset(self) -> str:
        """Forget every sample (``~/reset``); return the service's message."""
        self._keep_before('.before-reset')   # forgotten by the node, never lost on disk
        n = self.forget('reset: no solve since')
        kept = (f'; the samples file is kept beside it as {self.samples_log.path.name}'
                '.before-reset at the next write' if self.samples_log is not None else '')
        return f'forgot {n} samples (the estimate file is kept until the next solve{kept})'

    def accept(self, data: str, topic: str) -> Note:
        """
        Learn afresh after a diagnosis the RMI node accepted (``data``: its JSON, on ``topic``).

        The samples learned so far are of the healthy aircraft: mixed with the damaged one's they
        would turn the failure into tolerances. They are forgotten (the samples file is kept as
        ``<file>.before-damage``) and learning starts again, as after ``~/reset``. The onset is
        stored with the estimates that follow (``extra.learned_after_onset_s``), so the same
        acceptance (latched, heard again after a restart with resume) is applied once. Returns
        the line to log.
        """
        try:
            d = json.loads(data, object_pairs_hook=unique_pairs)
            if not isinstance(d, dict):
                raise ValueError('not a JSON object')
            onset, names = d['onset_s'], d['isolated']
            if isinstance(onset, bool) or not isinstance(onset, (int, float)) \
                    or not math.isfinite(onset):
                raise ValueError(f'onset_s {str(onset)[:40]!r} is not a finite number')
            if (not isinstance(names, list) or not names
                    or not all(isinstance(n, str) for n in names)):
                raise ValueError(f'isolated {str(names)[:60]!r} is not a list of entry names')
            onset = float(onset)
            unknown = [n for n in names if n not in self.model.entry_names]
            if unknown:
                raise ValueError(f'isolated {unknown} are not entries of the model')
            if d.get('kind', 'entry') not in (None, 'entry'):
                raise ValueError(f'a {str(d["kind"])[:20]} fault is no entry change to learn')
            if not 0.0 <= onset <= MAX_ONSET_S:
                raise ValueError(f'onset_s {onset:.6g} is outside 0-{MAX_ONSET_S:g} s')
        except (ValueError, KeyError, TypeError) as exc:
            self.rejected_accepted += 1
            return Note('error', f'accepted diagnosis on {topic} not understood '
                                 f'({str(exc)[:120]}): ignored')
        if self.rebased_s is not None and onset <= self.rebased_s + 1e-9:
            return Note('info', f'accepted diagnosis from {onset:.3f} s: already learning '
                                'after it')
        self._keep_before('.before-damage')
        n = self.forget(f'diagnosis accepted ({", ".join(names)} from {onset:.3f} s): '
                        'learning the damaged aircraft afresh, no solve since')
        self.rebased_s = onset
        self.rebases += 1
        kept = (' (the samples file is kept beside it, '
                f'{log_path(self.settings.estimate_file).name}.before-damage, at the next '
                'write)' if self.samples_log is not None else '')
        return Note('warning', f'the RMI node accepted a diagnosis ({", ".join(names)} changed '
                               f'from {onset:.3f} s): forgot {n} samples of the healthy '
                               f'aircraft{kept}; learning the damaged one afresh')

    # ------------------------------------------------------------------ solve decisions
    def skip_reason(self, info: int, force: bool) -> str | None:
        """Return why no solve on ``info`` learned samples now (``lock`` held), or None."""
        if self.gate.final_done:
            return ('learn_then_monitor: learning is over and the final estimate is published; '
                    '~/reset to learn again')
        if info < self.settings.min_samples:
            return f'only {info} samples, need {self.settings.min_samples}'
        if info == self._info_at_fail:
            return (f'the last solve on these {info} samples failed ({self.last_error}); '
                    'waiting for new samples')
        if self.latest is not None and info == self._info_at_solve:
            return f'no new samples since the estimate on {info} samples'
        if (self.settings.mode == 'learn_then_monitor' and not self.gate.learned_out
                and not force):
            return 'learning (learn_then_monitor solves when learning is over)'
        return None

    def solve_now(self) -> SolveNow:
        """Queue a solve (``~/solve_now``), or say why none will happen."""
        info = learned_in(self.stream.snapshot())
        if self.busy and info == self._info_busy:
            return SolveNow(True, f'a solve on these {info} samples is under way; the outcome '
                                  'goes to /diagnostics')
        with self.lock:
            why = self.skip_reason(info, force=True)
            if why is None:
                self._force = True
        if why is not None:
            return SolveNow(False, why)
        return SolveNow(True, f'solve queued on {info} samples'
                              + (' (after the solve in progress)' if self.busy else '')
                              + '; the outcome goes to /diagnostics', wake=True)

    def next_job(self) -> SolveJob | None:
        """Return the solve to run now on a snapshot (marked under way), or None."""
        with self.lock:
            # read before the snapshot: learning over means the snapshot has all it learned
            final = self.gate.learned_out
        snap = self.stream.snapshot()
        info = learned_in(snap)
        with self.lock:
            force, self._force = self._force, False
            gen = self._generation
            if final and self.latest is not None and info == self._info_at_solve:
                self.gate.solved(final=True)   # the estimate in force is the final one
            if self.skip_reason(info, force) is not None:
                return None
            self._info_busy = info
            self.busy = True
        return SolveJob(snap, info, gen, final)

    def end_job(self) -> None:
        """Mark the solve under way as over (published and written, or failed)."""
        self.busy = False

    # ------------------------------------------------------------------ solving
    def solve(self, snap: list) -> Solved:
        """Solve on a snapshot: the estimate with its restart margin, onset and margin."""
        notes: list[str] = []
        try:
            est = self.stream.estimate(solvable(snap))
            est = self._with_restart(est, snap, notes)
            if self.rebased_s is not None:
                est = replace(est, extra={**est.extra, 'learned_after_onset_s': self.rebased_s})
            if self._margin != 1.0:
                # a margin calibrated offline (the resumed estimate's) is kept: it cannot be
                # re-measured live, where there are no held-out flights
                est = est.with_margin(self._margin)
            elif self.settings.time_folds:
                est = self._time_fold_margin(est, solvable(snap))
        except Exception as exc:  # noqa: BLE001 - keep the node and its rows alive
            return Solved(None, (str(exc) if isinstance(exc, ModelerrError)
                                 else f'internal error: {exc!r}'), ''.join(notes))
        return Solved(est, '', ''.join(notes))

    def _time_fold_margin(self, est: Estimate, snaps: list) -> Estimate:
        """Return ``est`` with the margin for ``false_alarm_risk`` from stretches in time."""
        from ..core.risk import false_alarm_risk
        from ..core.validate import time_fold_scores

        folds = self.settings.time_folds
        try:
            scores, hours = time_fold_scores(self.model, [s.record for s in snaps],
                                             self.options, folds=folds)
            risk = false_alarm_risk(scores, self.options.false_alarm_risk, hours)
        except DataError as exc:      # too few samples yet: margin 1, no stated risk
            self.time_fold_note = f'no stated risk yet: {exc}'
            return est
        self.time_fold_note = (f'margin {risk.margin:.4g} from {folds} stretches '
                               f'in time: false-alarm risk per stretch <= {risk.per_record:.2g}'
                               + (' (EXTRAPOLATED)' if risk.extrapolated else ''))
        return est.with_false_alarm(risk)

    def _with_restart(self, est: Estimate, snap: list, notes: list[str]) -> Estimate:
        """``est`` with the margin a start mid-flight needed in the learned records."""
        ws = self.settings.warmup_s
        W = warmup_samples(est.model.dt, ws if ws > 0 else 20.0)
        try:
            return restart_factor(est, [s.record for s in solvable(snap)], W)
        except DataError as exc:
            notes.append(f'{exc}; a record that starts mid-flight is monitored with the margin '
                         f'{est.margin:g}')
            return est

    def finish(self, job: SolveJob, solved: Solved, seconds: float, started_ns: int,
               stamp_ns: int) -> Note | None:
        """
        Take a solve's result; return the line to log when it does not count, else None.

        A solve started before a forget is dropped; a failed one is not retried on the same
        samples; a good one is the estimate in force (``latest``).
        """
        n = job.samples
        with self.lock:
            if job.generation != self._generation:
                return Note('info', 'a solve started before ~/reset finished: dropped')
            if solved.est is None:
                self._info_at_fail = n
                self.last_error = solved.error
                self.last_outcome = f'failed on {n} samples: {solved.error}'
            else:
                self._info_at_solve = n
                self._info_at_fail = -1
                self.last_error = ''
                self.solves += 1
                self.gate.solved(job.final)
                self.last_solve = {'samples': n, 'seconds': seconds,
                                   'lp_status': solved.est.lp.status,
                                   'started_ns': started_ns, 'stamp_ns': stamp_ns}
                self.last_outcome = (f'estimate from {n} samples in {seconds:.3f} s' +
                                     (' (final)' if job.final else ''))
                self.latest = solved.est
        if solved.est is None:
            return Note('error', f'solve on {n} learned samples failed: {solved.error} (the '
                                 'estimate in force is kept; not retried until new samples '
                                 'arrive)')
        return None

    def solved_line(self, job: SolveJob, est: Estimate, seconds: float) -> str:
        """Return the log line of a solve that counts."""
        received = sum(s.record.N for s in job.snap)
        return (f'estimate from {job.samples} learned samples ({received} received) in '
                f'{1e3 * seconds:.0f} ms, LP {est.lp.status}'
                + (': final, now monitoring' if job.final else '')
                + (f'; {self.time_fold_note}' if self.settings.time_folds else ''))

    # ------------------------------------------------------------------ files
    def write_files(self, snap: list, est: Estimate) -> Note | None:
        """Append the new samples and write the estimate; return the error line, or None."""
        path = self.settings.estimate_file
        if not path:
            return None
        try:
            self.samples_log.write(snap)
            est.save(path)
            self.write_error = ''
        except OSError as exc:
            self.write_error = f'cannot write {path}: {exc}'
            return Note('error', self.write_error)
        return None

    def write_at_stop(self) -> Note | None:
        """
        Write the samples file and the last estimate at a stop; return the line to log.

        None when there is no ``estimate_file``; an ``error`` line when they could not be
        written (the samples since the last solve are lost).
        """
        path = self.settings.estimate_file
        if not path:
            return None
        snap = self.stream.snapshot()
        if not snap and self.latest is None and not self.samples_log.path.exists():
            return Note('info', 'stopped: no samples to write')
        try:
            self.samples_log.write(snap)
            if self.latest is not None:
                self.latest.save(path)
        except OSError as exc:
            return Note('error', f'stopping: cannot write {path}: {exc}; the samples since the '
                                 'last solve are lost')
        n = sum(s.record.N for s in snap)
        kept = self.samples_log.kept
        return Note('info', f'stopped: {n} samples written to {self.samples_log.path}'
                    + (f' (the file before was kept as {kept.name})' if kept is not None else '')
                    + (f', the estimate from {self.last_solve.get("samples", 0)} samples to '
                       f'{path}' if self.latest is not None else ' (no estimate yet)'))

    def _restore(self, notes: list[Note]) -> tuple[int, Path] | None:
        """Take the samples beside ``estimate_file`` (the node's log or an offline .npz)."""
        path = self.settings.estimate_file
        try:
            saved = resume_samples(path, self.model)
        except ModelerrError as exc:
            raise UsageError(f'cannot resume from {path!r}: {exc}') from None
        if saved is None:
            return None
        n = self.stream.restore(saved.records)
        if saved.valid is not None:
            # appended to from here; a torn last write is cut off at the next append, a file
            # with damage before intact blocks is kept aside and written anew
            self.samples_log.adopt(self.stream.snapshot(), saved.valid, saved.appendable)
            if saved.note:
                notes.append(Note('warning', saved.note))
        elif self.samples_log.path.exists():
            # resumed from a newer offline .npz: the node's own log is kept at the first
            # write, never written over (it may hold other samples)
            self.samples_log.keep_aside('.before-resume')
            notes.append(Note('warning', f'resumed from {saved.path.name}, newer than '
                                         f'{self.samples_log.path.name}: that file is kept as '
                                         f'{self.samples_log.path.name}.before-resume at the '
                                         'next write'))
        return n, saved.path

    def _afresh(self, path: str, why: str, notes: list[Note]) -> None:
        """Learn afresh with the resumed samples: the estimate in ``path`` is not kept."""
        got = self._restore(notes)
        notes.append(Note('error', (
            f'cannot resume the estimate in {path}: {why}; learning afresh from '
            + (f'the {got[0]} resumed samples' if got is not None else 'no samples')
            + ' (the file is replaced at the next solve)')))

    def resume(self) -> tuple[list[Note], Estimate | None]:
        """
        Start from ``estimate_file`` and the samples beside it.

        Returns the lines to log and the estimate to publish (None: learning afresh). Raises
        UsageError when the files belong to another model or cannot be read.
        """
        path = self.settings.estimate_file
        notes: list[Note] = []
        if not Path(path).exists():
            # stopped before its first solve: the samples only
            got = self._restore(notes)
            if got is not None:
                notes.append(Note('info', f'resumed {got[0]} samples from {got[1]} (no '
                                          'estimate yet)'))
                return notes, None
        try:
            est = Estimate.load(path)
        except ModelerrError as exc:
            # a file it cannot read (NaN, cut short, edited): learn afresh with the samples
            self._afresh(path, str(exc)[:300], notes)
            return notes, None
        try:
            est.check_model(self.model)
        except ModelerrError as exc:
            raise UsageError(f'cannot resume from {path!r}: {exc}') from None
        why = resume_refusal(est)
        if why is not None:
            # an estimate the node could neither publish nor re-solve from: learn afresh,
            # keeping every sample (the file is replaced at the next solve)
            self._afresh(path, why, notes)
            return notes, None
        self._resume_estimate(est, path, notes)
        return notes, est

    def _resume_estimate(self, est: Estimate, path: str, notes: list[Note]) -> None:
        """Keep a resumed estimate in force, with its margin, onset and samples."""
        self._margin = float(est.margin) if est.margin > 0 else 1.0
        after = est.extra.get('learned_after_onset_s')
        if isinstance(after, (int, float)) and not isinstance(after, bool) \
                and math.isfinite(after):
            self.rebased_s = float(after)     # learned after an accepted diagnosis
        got = self._restore(notes)
        if got is not None:
            n = got[0]
            # the estimate covers these samples unless a stop wrote more samples after it
            covered = sum(r.samples for r in est.records) == n
            self._info_at_solve = learned_in(self.stream.snapshot()) if covered else -1
            # the next solve's correction starts from the resumed one (same result, fewer steps)
            self.stream.warm_start(est)
            notes.append(Note('info', f'resumed from {path}: {n} samples in '
                                      f'{self.stream.record_count} record(s) ({got[1].name})'))
        else:
            notes.append(Note('warning', f'resumed from {path} without samples (no '
                                         f'{log_path(path).name} or .samples.npz beside it): '
                                         'earlier rows are not kept'))
        self.latest = est

    # ------------------------------------------------------------------ status
    def status_values(self, sampler: dict[str, Any]) -> dict[str, Any]:
        """Return the /diagnostics values (``sampler``: the sampler's, placed among them)."""
        vals: dict[str, Any] = {
            'mode': self.settings.mode, 'learning': self.learning, 'paused': self.pause_reason(),
            'samples_ingested': self.stream.samples,
            'samples_learned': self.gate.learned_samples, 'learning_state': self.gate.state,
            'records': self.stream.record_count, 'solves': self.solves, 'solving': self.busy,
            'last_outcome': self.last_outcome, 'solve_period_s': self.settings.solve_period_s,
            **sampler,
        }
        vals['rejected_core'] = self.rejected_core
        vals['rebases'] = self.rebases
        vals['rejected_accepted_diagnoses'] = self.rejected_accepted
        if self.rebased_s is not None:
            vals['learned_after_onset_s'] = f'{self.rebased_s:.3f}'
        if self.settings.mode == 'learn_then_monitor':
            vals['final_estimate'] = self.gate.final_done
        if self.last_solve:
            vals['last_solve_samples'] = self.last_solve['samples']
            vals['last_solve_seconds'] = f'{self.last_solve["seconds"]:.4f}'
            vals['last_solve_started_ns'] = self.last_solve['started_ns']
            vals['last_solve_stamp_ns'] = self.last_solve['stamp_ns']
            vals['lp_status'] = self.last_solve['lp_status']
        if self.last_error:
            vals['last_error'] = self.last_error
        if self.write_error:
            vals['write_error'] = self.write_error
        return vals

    def summary(self) -> tuple[int, str]:
        """Return the /diagnostics level (OK, WARN, ERROR) and message."""
        if self.last_error:
            return ERROR, (f'last solve failed: {self.last_error} (not retried until new '
                           'samples arrive)')
        if self.write_error:
            return ERROR, f'estimate not written: {self.write_error}'
        if self.gate.final_done:
            return OK, (f'learning over, final estimate from '
                        f'{self.last_solve.get("samples", 0)} samples, monitoring')
        if not self.learning:
            return WARN, f'learning paused: {self.pause_reason()}'
        if self.latest is None:
            return WARN, f'learning, no estimate yet ({self.stream.samples} samples)'
        return OK, f'learning, {self.stream.samples} samples, {self.solves} solves'


def first_non_finite(value: Any, where: str = '') -> tuple[str, float] | None:
    """Return the path and value of the first non-finite number in a JSON-like value."""
    if isinstance(value, float):
        return None if math.isfinite(value) else (where, value)
    if isinstance(value, dict):
        items = ((f'{where}.{k}' if where else str(k), v) for k, v in value.items())
    elif isinstance(value, (list, tuple)):
        items = ((f'{where}[{i}]', v) for i, v in enumerate(value))
    else:
        return None
    for key, v in items:
        bad = first_non_finite(v, key)
        if bad is not None:
            return bad
    return None


def resume_refusal(est: Estimate) -> str | None:
    """
    Return why a resumed estimate cannot be the node's estimate in force (None: it can).

    Every number it carries must be finite (the node publishes it as JSON, which has no NaN or
    infinity, and a solve writes none), and its correction must leave the model stable (the
    next solve starts from it).
    """
    bad = first_non_finite(est.to_dict())
    if bad is not None:
        return f'{bad[0]} = {bad[1]} is not a finite number'
    try:
        corrected_model(est.model, np.asarray(est.corrections, dtype=float))
    except ModelerrError as exc:
        return str(exc)
    return None


def learned_in(snap: list) -> int:
    """Count the samples in a snapshot that give rows: some output measured, past the warm-up."""
    return int(sum(np.isfinite(s.record.y[s.warmup:]).any(axis=1).sum() for s in snap))


def solvable(snap: list) -> list:
    """
    Return the records of a snapshot that a solve can use: some sample past the warm-up.

    A record that ended (a gap, dropped messages) just as its warm-up was complete holds only
    the samples its initial state was fitted to: no rows, and the solver refuses a record with
    nothing past its warm-up. Left in, it would fail every later solve; its samples stay in the
    samples file.
    """
    return [s for s in snap if s.record.N > s.warmup]
