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

"""The :class:`Estimate` result (frozen) and its JSON form."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .errors import EstimateError, ModelerrError, ModelError
from .fileio import atomic_file, DuplicateKeyError, read_text, short, unique_pairs
from .model import LinearModel, MAX_ABS, MAX_WINDOW, model_from_dict
from .observer import check_gain, ObserverInfo
from .risk import EXPONENTIAL_TAIL, FalseAlarmRisk, ORDER_STATISTIC

FORMAT = 'modelerr-estimate/1'
MAX_FACTOR = MAX_ABS     # margin, tolerance, restart factor on read: the CLI's --margin cap
MAX_K = 10 ** 6          # alarm persistence, samples (the CLI's -k cap)


def _number(value: Any, where: str) -> float:
    """Return a JSON number as a float; a string ("0.1"), a bool or null is refused."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise EstimateError(f'{where} = {short(value)} is not a number: write it again with '
                            'modelerr estimate (numbers unquoted)')
    return float(value)


def _whole(value: Any, where: str) -> int:
    """Return a JSON whole number; a float, a string or a bool is refused."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise EstimateError(f'{where} = {short(value)} is not a whole number')
    return value


def _false_alarm(raw: Any, margin: float, source: str) -> FalseAlarmRisk:
    """Read ``false_alarm`` strictly: exactly its keys, each of its type and range."""
    where = f'{source}: false_alarm'
    keys = ('per_record', 'per_hour', 'records', 'method', 'extrapolated')
    if not isinstance(raw, Mapping) or set(raw) - {'over'} != set(keys):
        got = sorted(raw) if isinstance(raw, Mapping) else short(raw)
        raise EstimateError(f'{where} must be an object with exactly {list(keys)} (got '
                            f'{short(got)}); write it again with modelerr estimate')
    per_record = _number(raw['per_record'], f'{where}.per_record')
    if not 0.0 < per_record < 1.0:
        raise EstimateError(f'{where}.per_record {per_record!r} must be in (0, 1)')
    per_hour = math.nan
    if raw['per_hour'] is not None:
        per_hour = _number(raw['per_hour'], f'{where}.per_hour')
        if not (math.isfinite(per_hour) and per_hour > 0):
            raise EstimateError(f'{where}.per_hour {per_hour!r} must be > 0 (or null)')
    records = _whole(raw['records'], f'{where}.records')
    if records < 2:
        raise EstimateError(f'{where}.records {records} must be at least 2')
    method, extrapolated = raw['method'], raw['extrapolated']
    if method not in (ORDER_STATISTIC, EXPONENTIAL_TAIL):
        raise EstimateError(f'{where}.method {short(method)} must be {ORDER_STATISTIC!r} or '
                            f'{EXPONENTIAL_TAIL!r}')
    if not isinstance(extrapolated, bool) or extrapolated != (method == EXPONENTIAL_TAIL):
        raise EstimateError(f'{where}.extrapolated {short(extrapolated)} must be '
                            f'{str(method == EXPONENTIAL_TAIL).lower()} for method {method!r}')
    over = raw.get('over')
    if over is not None and over != 'records':
        raise EstimateError(f"{where}.over {short(over)} must be 'records' (or absent)")
    return FalseAlarmRisk(per_record=per_record, per_hour=per_hour, records=records,
                          method=method, extrapolated=extrapolated, margin=margin, over=over)


@dataclass(frozen=True)
class ParameterEstimate:
    """Correction and tolerance of one uncertain entry."""

    name: str
    matrix: str
    row: int
    col: int
    nominal: float
    correction: float
    tolerance: float
    variation: str
    weight: float

    @property
    def corrected(self) -> float:
        """Nominal plus correction."""
        return self.nominal + self.correction


@dataclass(frozen=True)
class LPSummary:
    """What the LP stage did (no raw solver object)."""

    status: str
    objective: float
    rows: int
    rows_positive: int
    rows_used: int
    rows_active: int
    iterations: int
    seconds: float
    method: str
    bump: float


@dataclass(frozen=True)
class Coverage:
    """How many training samples lie outside their intervals (0 by construction)."""

    samples: int
    rows: int
    outside: int
    rows_outside: int


@dataclass(frozen=True)
class CorrectionInfo:
    """What the constant-correction stage did."""

    enabled: bool
    g: float
    iterations: int
    converged: bool
    steps: tuple[float, ...] = ()


@dataclass(frozen=True)
class Outlier:
    """A row rejected by the ratio test before the LP."""

    record: str
    sample: int
    time: float
    output: str
    ratio: float
    reference: float


@dataclass(frozen=True)
class RecordInfo:
    """One training record."""

    name: str
    samples: int
    start: float
    end: float


@dataclass(frozen=True)
class Estimate:
    """
    Constant correction, tolerances and the corrected model, with how they were obtained.

    Attributes
    ----------
    model : LinearModel
        The corrected model (nominal plus correction); its uncertain entries keep the original
        nominal values and weights.
    parameters : tuple of ParameterEstimate
    lp : LPSummary
    coverage : Coverage
    correction : CorrectionInfo
    noise : ndarray (m,)
        Noise allowance per output used by the rows and the intervals (with an observer:
        ``observer.allowance``, which includes the noise passed on through the gain).
    margin : float
        Factor applied to the tolerance part of every interval (1.0 unless calibrated).
    window : int
        Rapid-sensitivity window (samples).
    records : tuple of RecordInfo
    outliers : tuple of Outlier
    timings : dict
        Seconds per stage.
    observer : ObserverInfo or None
        The one-step predictor (gain, noise allowance, settling) the estimate was made with
        and that its intervals use; None: open loop.
    records_skipped : tuple of str
        Records given but left out because they could not be read (``--skip-bad``).
    disturbance : DisturbanceModel or None
        Where the disturbance is and the window test
        (:class:`modelerr_ros.core.disturbance.DisturbanceModel`); None: not learned.
    restart_factor : float
        Extra factor on the margin for a record that starts mid-flight (its state fitted to a
        warm-up, or the observer started from ``x0``): the largest margin any such start
        within the training records needed (:func:`modelerr_ros.core.validate.restart_factor`);
        1.0 when not measured.
    restart_warmup : int
        The warm-up (samples) ``restart_factor`` was measured with (0: observer settling).
    restart_cuts : int
        How many mid-flight starts were tried (0: not measured).
    false_alarm : FalseAlarmRisk or None
        The false-alarm risk the margin carries (:mod:`modelerr_ros.core.risk`, from
        ``--cross-validate``); None: not stated. Dropped by :meth:`with_margin` with another
        margin.
    k : int or None
        The alarm persistence (samples) the estimate's margin and risk were set with
        (``modelerr estimate -k``); the default ``k`` of the monitors. None: not known (an
        estimate written before it was stored).

    """

    model: LinearModel
    parameters: tuple[ParameterEstimate, ...]
    lp: LPSummary
    coverage: Coverage
    correction: CorrectionInfo
    noise: np.ndarray
    margin: float = 1.0
    window: int = 1
    records: tuple[RecordInfo, ...] = ()
    outliers: tuple[Outlier, ...] = ()
    timings: Mapping[str, float] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)
    observer: ObserverInfo | None = None
    records_skipped: tuple[str, ...] = ()
    disturbance: Any = None
    restart_factor: float = 1.0
    restart_warmup: int = 0
    restart_cuts: int = 0
    false_alarm: FalseAlarmRisk | None = None
    k: int | None = None

    @property
    def gain(self) -> np.ndarray | None:
        """Return the observer gain ``L`` (None: open loop)."""
        return None if self.observer is None else self.observer.L

    @property
    def settle(self) -> int:
        """Return the samples at a record's start without rows or alarm test (0 open loop)."""
        return 0 if self.observer is None else self.observer.settle

    @property
    def tolerances(self) -> np.ndarray:
        """Tolerances in entry order."""
        return np.array([p.tolerance for p in self.parameters])

    @property
    def corrections(self) -> np.ndarray:
        """Corrections in entry order."""
        return np.array([p.correction for p in self.parameters])

    def with_margin(self, margin: float) -> 'Estimate':
        """Copy with another margin factor (>= 0)."""
        if not (math.isfinite(margin) and margin >= 0):
            raise EstimateError(f'margin {margin} must be finite and >= 0')
        fa = self.false_alarm
        if fa is not None and float(margin) != fa.margin:
            fa = None           # the stated risk belongs to the margin it was stated for
        return replace(self, margin=float(margin), false_alarm=fa)

    def with_false_alarm(self, risk: FalseAlarmRisk) -> 'Estimate':
        """Copy with the margin ``risk`` sets and the risk it carries."""
        return replace(self.with_margin(risk.margin), false_alarm=risk)

    @property
    def restart_margin(self) -> float:
        """Return the margin for a record that starts mid-flight (``margin`` x factor)."""
        return self.margin * self.restart_factor

    def for_restart(self) -> 'Estimate':
        """Copy whose margin is :attr:`restart_margin` (for a record started mid-flight)."""
        return replace(self, margin=self.restart_margin)

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (the format ``modelerr estimate`` writes)."""
        m = self.model
        return {
            'format': FORMAT,
            'model': {**m.to_dict(), 'corrected': self.correction.enabled},
            'parameters': [
                {'name': p.name, 'matrix': p.matrix, 'row': p.row, 'col': p.col,
                 'nominal': p.nominal, 'correction': p.correction, 'tolerance': p.tolerance,
                 'tolerance_percent': (100.0 * p.tolerance / abs(p.nominal)
                                       if p.nominal else None),
                 'variation': p.variation, 'weight': p.weight}
                for p in self.parameters],
            'lp': {'status': self.lp.status, 'objective': self.lp.objective,
                   'rows': self.lp.rows, 'rows_positive': self.lp.rows_positive,
                   'rows_used': self.lp.rows_used, 'rows_active': self.lp.rows_active,
                   'iterations': self.lp.iterations, 'seconds': self.lp.seconds,
                   'method': self.lp.method, 'bump': self.lp.bump},
            'coverage': {'samples': self.coverage.samples, 'rows': self.coverage.rows,
                         'outside': self.coverage.outside,
                         'rows_outside': self.coverage.rows_outside},
            'correction': {'enabled': self.correction.enabled, 'g': self.correction.g,
                           'iterations': self.correction.iterations,
                           'converged': self.correction.converged,
                           'steps': list(self.correction.steps)},
            'noise': {o: float(v) for o, v in zip(m.outputs, self.noise)},
            'margin': self.margin,
            **({'restart': {'factor': self.restart_factor,
                            'warmup_samples': self.restart_warmup,
                            'cuts': self.restart_cuts}} if self.restart_cuts else {}),
            'window': self.window,
            'records': [{'name': r.name, 'samples': r.samples, 'start': r.start, 'end': r.end}
                        for r in self.records],
            **({'records_skipped': list(self.records_skipped)} if self.records_skipped
               else {}),
            'outliers': [{'record': o.record, 'sample': o.sample, 'time': o.time,
                          'output': o.output, 'ratio': o.ratio, 'reference': o.reference}
                         for o in self.outliers],
            'timings': dict(self.timings),
            **({'extra': dict(self.extra)} if self.extra else {}),
            **({'observer': self.observer.to_dict(m.outputs)} if self.observer is not None
               else {}),
            **({'disturbance': self.disturbance.to_dict(m.outputs, m.entry_names)}
               if self.disturbance is not None else {}),
            **({'false_alarm': self.false_alarm.to_dict()} if self.false_alarm is not None
               else {}),
            **({'k': self.k} if self.k is not None else {}),
        }

    def save(self, path: str | Path) -> None:
        """Write the JSON atomically (temporary file in the same folder, then rename)."""
        text = json.dumps(self.to_dict(), indent=1, allow_nan=False)
        with atomic_file(path) as fh:
            fh.write(text)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = 'estimate') -> 'Estimate':
        """Rebuild from :meth:`to_dict` output."""
        try:
            if d.get('format') != FORMAT:
                raise EstimateError(f'{source}: not a modelerr estimate (format '
                                    f'{d.get("format")!r}, expected {FORMAT!r})')
            md = dict(d['model'])
            md.pop('corrected', None)
            model = model_from_dict(md, source=f'{source}: its model block')
            params = _read_parameters(d['parameters'], model, source)
            lp = LPSummary(**{k: d['lp'][k] for k in LPSummary.__dataclass_fields__})
            cov = Coverage(**{k: d['coverage'][k] for k in Coverage.__dataclass_fields__})
            corr = _read_correction(d['correction'])
            noise = _read_noise(d['noise'], model, source)
            window = _read_window(d.get('window', 1), source)
            recs = tuple(RecordInfo(str(r['name']), int(r['samples']), float(r['start']),
                                    float(r['end'])) for r in d.get('records', ()))
            outl = tuple(Outlier(**o) for o in d.get('outliers', ()))
            margin = _read_margin(d, source)
            rfac, rwarm, rcuts = _read_restart(d.get('restart'), source)
            obs = _read_observer(d.get('observer'), model, source)
            if obs is not None and not np.allclose(noise, obs.allowance, rtol=1e-9, atol=0.0):
                raise EstimateError(f'{source}: noise {short(noise.tolist())} is not the '
                                    "observer's noise_allowance "
                                    f'{short(obs.allowance.tolist())}, which it must be: the '
                                    'file was edited; write it again with modelerr estimate')
            dist = _read_disturbance(d.get('disturbance'), obs, model, source)
            fa = _read_false_alarm(d, margin, recs, source)
            k = _read_k(d.get('k'), source)
            return cls(model=model, parameters=params, lp=lp, coverage=cov, correction=corr,
                       noise=noise, margin=margin, window=window,
                       records=recs, outliers=outl, timings=dict(d.get('timings', {})),
                       extra=dict(d.get('extra', {})), observer=obs,
                       records_skipped=tuple(str(v) for v in d.get('records_skipped', ())),
                       disturbance=dist, false_alarm=fa, restart_factor=rfac,
                       restart_warmup=rwarm, restart_cuts=rcuts, k=k)
        except ModelerrError:
            raise
        except KeyError as exc:
            raise EstimateError(f'{source}: malformed estimate (key {str(exc)[:60]} is '
                                'missing); write it again with modelerr estimate') from None
        except (TypeError, ValueError) as exc:
            raise EstimateError(f'{source}: malformed estimate ({type(exc).__name__}: '
                                f'{str(exc)[:100]}); write it again with modelerr '
                                'estimate') from None

    @classmethod
    def load(cls, path: str | Path) -> 'Estimate':
        """Read an estimate JSON file."""
        p = Path(path)
        text = read_text(p, 'estimate file', EstimateError)

        def constant(name: str) -> None:
            raise ValueError(f'{name} is not a number JSON allows')
        try:
            d = json.loads(text, parse_constant=constant, object_pairs_hook=unique_pairs)
        except DuplicateKeyError as exc:
            raise EstimateError(f'estimate file {short(str(p))}: {exc}') from None
        except (ValueError, RecursionError) as exc:  # JSONDecodeError is a ValueError
            why = 'nested too deeply' if isinstance(exc, RecursionError) else str(exc)[:100]
            raise EstimateError(f'estimate file {short(str(p))} is not valid JSON ({why})') \
                from None
        if not isinstance(d, Mapping):
            raise EstimateError(f'estimate file {str(p)!r} is not a JSON object')
        return cls.from_dict(d, source=str(p))

    def check_model(self, model: LinearModel) -> None:
        """
        Raise :class:`EstimateError` if this estimate was not made for ``model``.

        The two must agree on everything the intervals depend on: name, dt, time domain,
        states, inputs and outputs, the uncertain entries (positions and nominal values), the
        fixed values of A, B, C and D, the initial state ``x0``, and whether there is an
        observer and its settings (kind; the gain of kind ``gain``; the sensor noise and
        per-state process scale of kind ``kalman``; the process-noise scale may differ, since
        ``--tune-observer`` picks it). The message names the key that differs. The noise
        allowances, variations and window are the estimate's own (``--noise``, ``--variation``,
        ``--window``).
        """
        mine = self.model
        if mine.name != model.name:
            raise EstimateError(f'the estimate was made for model {short(mine.name)}, not for '
                                f'{short(model.name)}: use the estimate made from this model')
        for key in ('states', 'inputs', 'outputs'):
            if getattr(mine, key) != getattr(model, key):
                raise EstimateError(f'the estimate was made for {key} {list(getattr(mine, key))}'
                                    f', the model has {list(getattr(model, key))}: use the '
                                    'estimate made from this model')
        if mine.entry_names != model.entry_names:
            raise EstimateError(f'the estimate has entries {list(mine.entry_names)}, the model '
                                f'{list(model.entry_names)}: use the estimate made from this '
                                'model')
        if not math.isclose(mine.dt, model.dt, rel_tol=1e-9):
            raise EstimateError(f'the estimate has dt {mine.dt}, the model {model.dt}')
        if mine.time_domain != model.time_domain:
            raise EstimateError(f'the estimate is for a {mine.time_domain} model, the model is '
                                f'{model.time_domain}')
        for a, b in zip(mine.uncertain, model.uncertain):
            if (a.matrix, a.row, a.col) != (b.matrix, b.row, b.col):
                raise EstimateError(f'entry {a.name!r} is {a.matrix}[{a.row},{a.col}] in the '
                                    f'estimate, {b.matrix}[{b.row},{b.col}] in the model: use '
                                    'the estimate made from this model')
        for key in ('A', 'B', 'C', 'D'):
            fixed = np.ones(getattr(model, key).shape, dtype=bool)
            for e in model.uncertain:
                if e.matrix == key:
                    fixed[e.row, e.col] = False
            if not np.allclose(getattr(mine, key)[fixed], getattr(model, key)[fixed],
                               rtol=1e-9, atol=0.0):
                raise EstimateError(f"the estimate's {key} differs from the model's outside "
                                    'the uncertain entries: use the estimate made from this model')
        for p, e in zip(self.parameters, model.uncertain):
            if not math.isclose(p.nominal, e.nominal, rel_tol=1e-9, abs_tol=0.0):
                raise EstimateError(f'entry {p.name!r} ({e.matrix}[{e.row},{e.col}]) has the '
                                    f'nominal {p.nominal:.10g} in the estimate, '
                                    f'{e.nominal:.10g} in the model: use the estimate made from '
                                    'this model')
        if not np.allclose(mine.x0, model.x0, rtol=1e-9, atol=0.0):
            k = int(np.argmax(~np.isclose(mine.x0, model.x0, rtol=1e-9, atol=0.0)))
            raise EstimateError(f'the estimate has x0 {mine.x0.tolist()}, the model '
                                f'{model.x0.tolist()} (state {model.states[k]!r} differs): use '
                                'the estimate made from this model')
        _check_observer(mine.observer, model.observer, model)
        if (model.observer is not None and model.observer.learn
                and self.disturbance is None):
            raise EstimateError('the model file learns the disturbance (process_noise: learn) '
                                'but the estimate has no disturbance model: make the estimate '
                                'with modelerr estimate from this model file')


def _check_observer(mine, theirs, model: LinearModel) -> None:
    """Raise :class:`EstimateError` when the observer settings of estimate and model differ."""
    fix = 'use the estimate made from this model'
    if (mine is None) != (theirs is None):
        has, lacks = ('estimate', 'model') if theirs is None else ('model', 'estimate')
        raise EstimateError(f'the {has} has an observer, the {lacks} has none (open loop): '
                            f'{fix}')
    if mine is None:
        return
    if mine.kind != theirs.kind:
        raise EstimateError(f'the estimate has an observer of kind {mine.kind}, the model of '
                            f'kind {theirs.kind}: {fix}')
    if mine.kind == 'gain':
        if not np.allclose(mine.L, theirs.L, rtol=1e-9, atol=0.0):
            raise EstimateError(f'the estimate has another observer.L than the model: {fix}')
        return

    def differs(a, b) -> bool:
        if a is None or b is None:
            return (a is None) != (b is None)
        return not np.allclose(a, b, rtol=1e-9, atol=0.0)
    for key, names in (('sensor_noise', model.outputs), ('process_scale', model.states)):
        if key == 'process_scale' and (theirs.learn or mine.learn):
            continue    # process_noise: learn: the estimate holds what was learned
        a, b = getattr(mine, key), getattr(theirs, key)
        if differs(a, b):
            show = (lambda v: 'the default' if v is None
                    else dict(zip(names, (float(x) for x in v))))
            raise EstimateError(f'the estimate has observer.{key} {short(show(a))}, the model '
                                f'{short(show(b))}: {fix}')


def _read_parameters(raw: Any, model: LinearModel, source: str
                     ) -> tuple[ParameterEstimate, ...]:
    """Read an estimate's parameters: one per model entry, in order, at its place."""
    if not isinstance(raw, list):
        raise EstimateError(f'{source}: parameters must be a list')

    def where(k: int, key: str) -> str:
        return f'{source}: parameters[{k}] ({short(raw[k].get("name"))}) {key}'
    params = tuple(ParameterEstimate(
        name=str(p['name']), matrix=str(p['matrix']),
        row=_whole(p['row'], where(k, 'row')), col=_whole(p['col'], where(k, 'col')),
        nominal=_number(p['nominal'], where(k, 'nominal')),
        correction=_number(p['correction'], where(k, 'correction')),
        tolerance=_number(p['tolerance'], where(k, 'tolerance')),
        variation=str(p['variation']), weight=_number(p['weight'], where(k, 'weight')))
        for k, p in enumerate(raw))
    if tuple(p.name for p in params) != model.entry_names:
        raise EstimateError(f'{source}: parameters {short([p.name for p in params])} do '
                            f'not match the model entries {list(model.entry_names)}')
    for p, e in zip(params, model.uncertain):
        if (p.matrix, p.row, p.col) != (e.matrix, e.row, e.col):
            raise EstimateError(f'{source}: parameter {p.name!r} is {p.matrix}[{p.row},'
                                f'{p.col}], its model entry {e.matrix}[{e.row},{e.col}]')
        _check_parameter(p, e, float(getattr(model, e.matrix)[e.row, e.col]), source)
    big = [p.name for p in params if not 0 <= p.tolerance <= MAX_FACTOR]   # NaN: not <=
    if big:
        raise EstimateError(f'{source}: tolerances must be finite, >= 0 and at most '
                            f'{MAX_FACTOR:g} (entry {short(big[:1])}); write it again with '
                            'modelerr estimate')
    return params


def _check_parameter(p: 'ParameterEstimate', e: Any, value: float, source: str) -> None:
    """
    Refuse a parameter that does not say what the model block holds (value, variation, weight).

    The model block is what the intervals run; the parameters are what the tables, the
    diagnosis and the next solve read. Two that disagree are an edited or broken file.
    """
    fix = 'write it again with modelerr estimate'
    if not abs(p.correction) <= MAX_ABS:
        raise EstimateError(f'{source}: parameter {p.name!r} correction {p.correction:.6g} is '
                            f'larger than {MAX_ABS:g} in magnitude (or not finite); {fix}')
    corrected = p.nominal + p.correction
    if not math.isclose(corrected, value, rel_tol=1e-9, abs_tol=1e-12 * max(1.0, abs(value))):
        raise EstimateError(f'{source}: parameter {p.name!r}: nominal + correction = '
                            f'{corrected:.10g}, but the model block holds {value:.10g} at '
                            f'{p.matrix}[{p.row},{p.col}]: the parameters and the model do not '
                            f'agree; {fix}')
    if p.variation != e.variation:
        raise EstimateError(f'{source}: parameter {p.name!r} variation {short(p.variation)}, '
                            f'the model block says {e.variation!r}; {fix}')
    if not math.isclose(p.weight, e.weight, rel_tol=1e-12):
        raise EstimateError(f'{source}: parameter {p.name!r} weight {p.weight:g}, the model '
                            f'block says {e.weight:g}; {fix}')


def _read_correction(cd: Mapping[str, Any]) -> CorrectionInfo:
    """Read an estimate's correction block."""
    return CorrectionInfo(enabled=bool(cd['enabled']), g=float(cd['g']),
                          iterations=int(cd['iterations']),
                          converged=bool(cd['converged']),
                          steps=tuple(float(v) for v in cd.get('steps', ())))


def _read_noise(nd: Mapping[str, Any], model: LinearModel, source: str) -> np.ndarray:
    """Read the noise allowance per output: one for each output, no other key."""
    if not isinstance(nd, Mapping) or set(nd) != set(model.outputs):
        raise EstimateError(f'{source}: noise must give a value for each of '
                            f'{list(model.outputs)} and nothing else; write it again with '
                            'modelerr estimate')
    noise = np.array([_number(nd.get(o, 0.0), f'{source}: noise[{o}]')
                      for o in model.outputs])
    if not np.all(np.isfinite(noise)) or np.any(noise < 0) or np.any(noise > MAX_FACTOR):
        raise EstimateError(f'{source}: noise allowances must be finite, >= 0 and at most '
                            f'{MAX_FACTOR:g}, got {short(noise.tolist())}')
    return noise


def _read_window(window: Any, source: str) -> int:
    """Check the rapid-variation window: whole samples from 1 to ``MAX_WINDOW``."""
    if (isinstance(window, bool) or not isinstance(window, int)
            or not 1 <= window <= MAX_WINDOW):
        raise EstimateError(f'{source}: window {short(window)} must be a whole number '
                            f'of samples from 1 to {MAX_WINDOW}')
    return window


def _read_margin(d: Mapping[str, Any], source: str) -> float:
    """Read the margin: finite, >= 0, at most :data:`MAX_FACTOR`; kept with a stated risk."""
    if 'margin' not in d and 'false_alarm' in d:
        raise EstimateError(f'{source}: a false_alarm block without the margin it was '
                            'stated for; write it again with modelerr estimate')
    margin = _number(d.get('margin', 1.0), f'{source}: margin')
    if not (math.isfinite(margin) and 0 <= margin <= MAX_FACTOR):
        raise EstimateError(f'{source}: margin {margin} must be finite, >= 0 and at '
                            f'most {MAX_FACTOR:g}')
    return margin


def _read_false_alarm(d: Mapping[str, Any], margin: float, recs: tuple[RecordInfo, ...],
                      source: str) -> FalseAlarmRisk | None:
    """Read the stated risk (None without one); its records must be the estimate's."""
    if 'false_alarm' not in d:
        return None
    fa = _false_alarm(d['false_alarm'], margin, source)
    if fa.over == 'records' and fa.records != len(recs) or (
            recs and fa.records > sum(r.samples for r in recs)):
        raise EstimateError(f'{source}: false_alarm.records {fa.records} contradicts the '
                            f'{len(recs)} training record(s) the estimate lists (the risk '
                            'rests on one left-out score per record); write it again with '
                            'modelerr estimate')
    return fa


def _read_k(raw: Any, source: str) -> int | None:
    """Read the alarm persistence the estimate was made with (None: not stored)."""
    if raw is None:
        return None
    k = _whole(raw, f'{source}: k')
    if not 1 <= k <= MAX_K:
        raise EstimateError(f'{source}: k {k} must be from 1 to {MAX_K}')
    return k


def _read_restart(rs: Any, source: str) -> tuple[float, int, int]:
    """Read the restart block: factor, warm-up samples, cuts (1, 0, 0 without one)."""
    if rs is None:
        return 1.0, 0, 0
    if not isinstance(rs, Mapping):
        raise EstimateError(f'{source}: restart must be a mapping with factor, '
                            'warmup_samples and cuts; write it again')
    if set(rs) != {'factor', 'warmup_samples', 'cuts'}:
        raise EstimateError(f'{source}: restart must have exactly the keys '
                            "['cuts', 'factor', 'warmup_samples'] (got "
                            f'{short(sorted(map(str, rs)))}); write it again')
    rfac = _number(rs['factor'], f'{source}: restart.factor')
    rwarm = _whole(rs['warmup_samples'], f'{source}: restart.warmup_samples')
    rcuts = _whole(rs['cuts'], f'{source}: restart.cuts')
    if not (math.isfinite(rfac) and 1.0 <= rfac <= MAX_FACTOR) or rwarm < 0 or rcuts < 1:
        raise EstimateError(f'{source}: restart factor {rfac} must be finite, >= 1 and at '
                            f'most {MAX_FACTOR:g}, warmup_samples >= 0 and cuts >= 1')
    return rfac, rwarm, rcuts


def _read_observer(od: Any, model: LinearModel, source: str) -> ObserverInfo | None:
    """Read the observer block: present exactly when the model has observer settings."""
    if od is None:
        if model.observer is not None:
            raise EstimateError(f'{source}: the model has an observer but the estimate '
                                'has no observer block; write it again')
        return None
    if model.observer is None:
        raise EstimateError(f'{source}: an observer block without observer '
                            'settings in the model; write it again')
    _json_numbers(od.get('L') if isinstance(od, Mapping) else None, f'{source}: observer.L')
    allowance = od.get('noise_allowance') if isinstance(od, Mapping) else None
    if not isinstance(allowance, Mapping) or set(allowance) != set(model.outputs):
        raise EstimateError(f'{source}: observer.noise_allowance must give a value for each '
                            f'of {list(model.outputs)}; write it again with modelerr estimate')
    _json_numbers(list(allowance.values()), f'{source}: observer.noise_allowance')
    obs = ObserverInfo.from_dict(od, model.n, model.m, model.outputs, source)
    # the stored gain is used as it is: one that does not stabilise the corrected
    # model's predictor would turn every interval into inf or NaN
    try:
        check_gain(model.discretize().Ad, model.C, obs.L, f'{source}: observer.L',
                   'write the estimate again with modelerr estimate')
        info = model.observer_info()                # what the settings give, recomputed
        own = info.L if info is not None else None
    except ModelError as exc:
        raise EstimateError(str(exc)) from None
    if info is not None and (obs.settle != info.settle
                             or not np.allclose(obs.allowance, info.allowance, rtol=1e-6,
                                                atol=1e-12)):
        raise EstimateError(f'{source}: observer.settle_samples {obs.settle} or '
                            'observer.noise_allowance is not what the observer settings give '
                            f'({info.settle} samples): the file was edited; write it again '
                            'with modelerr estimate')
    if own is None or not np.allclose(obs.L, own, rtol=1e-6, atol=1e-9 * np.abs(own).max()):
        raise EstimateError(f'{source}: observer.L is not the gain its observer settings give '
                            f'(kind {model.observer.kind}; largest difference '
                            f'{float(np.max(np.abs(obs.L - own))) if own is not None else 0:.3g})'
                            ': the file was edited; write it again with modelerr estimate')
    if np.any(obs.allowance > MAX_FACTOR):
        raise EstimateError(f'{source}: observer.noise_allowance above {MAX_FACTOR:g}; write it '
                            'again with modelerr estimate')
    return obs


def _json_numbers(value: Any, where: str) -> None:
    """Refuse a nested list with anything but JSON numbers in it (a string, a bool, null)."""
    if isinstance(value, list):
        for v in value:
            _json_numbers(v, where)
    elif isinstance(value, bool) or not isinstance(value, (int, float)):
        raise EstimateError(f'{where} holds {short(value)}, which is not a number: write it '
                            'again with modelerr estimate (numbers unquoted)')


def _read_disturbance(dd: Any, obs: ObserverInfo | None, model: LinearModel, source: str
                      ) -> Any:
    """Read the disturbance block (it needs an observer); None without one."""
    if dd is None:
        return None
    if obs is None:
        raise EstimateError(f'{source}: a disturbance block without an observer; '
                            'write it again')
    from .disturbance import DisturbanceModel

    dm = DisturbanceModel.from_dict(dd, model.outputs, model.entry_names, source)
    want = DisturbanceModel.for_dt(model.dt, dm.calm_sd)    # windows and factors of dt
    for key in ('lag', 'width', 'min_samples', 'window', 'factor', 'z'):
        if getattr(dm, key) != getattr(want, key):
            raise EstimateError(f'{source}: disturbance {key} {getattr(dm, key)!r} is not the '
                                f'{getattr(want, key)!r} its dt gives: the file was edited; '
                                'write it again with modelerr estimate')
    big = [k for k in ('margin', 'margin_disturbed') if getattr(dm, k) > MAX_FACTOR]
    for key in ('calm_sd', 'limits_calm', 'limits_disturbed'):
        v = getattr(dm, key)
        if v is not None and np.any(np.asarray(v) > MAX_FACTOR):
            big.append(key)
    if big:
        raise EstimateError(f'{source}: disturbance {", ".join(big)} above {MAX_FACTOR:g}: '
                            'write it again with modelerr estimate')
    return dm
