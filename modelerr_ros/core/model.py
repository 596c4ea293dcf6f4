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
Nominal linear model, uncertain entries, YAML loading and zero-order-hold discretisation.

A :class:`LinearModel` is validated once when it is built; everything downstream can rely on
consistent shapes, finite values, a stable nominal system and resolvable uncertain entries.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from pathlib import Path
import re
from typing import Any, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from .errors import ModelError, ShapeError
from .expm import balance, expm
from .fileio import load_yaml, number_hint, read_text, short
from .frechet import entry_codes, zoh_derivatives
from .observer import observer_info, ObserverInfo, ObserverSettings, parse_observer

try:
    # discretize's exponentials in C (setup.py builds them when a compiler is there)
    from . import _matexp
except ImportError:  # pragma: no cover - installed without a compiler: core.expm, core.frechet
    _matexp = None

MATRICES = ('A', 'B', 'C', 'D')
VARIATIONS = ('slow', 'rapid')
TOP_KEYS = {
    'name', 'dt', 'time_domain', 'states', 'inputs', 'outputs', 'A', 'B', 'C', 'D', 'x0',
    'uncertain', 'noise', 'correction', 'rapid_window', 'rapid_window_max', 'description',
    'observer',
}
ENTRY_KEYS = {'name', 'matrix', 'row', 'col', 'variation', 'weight', 'upper'}
CORRECTION_KEYS = {'enabled', 'g', 'iterations', 'tol', 'output_weights'}
DEFAULT_WINDOW_MAX = 1000
# size and value limits (stated in the README): beyond them the work or the numbers blow up
MAX_STATES = 100            # sensitivities and the block expm grow with the square of n
MAX_ENTRIES = 50            # uncertain entries
MAX_BLOCK = 2000            # (A/B entries + 1) * (states + inputs): the one-expm derivatives
MAX_WINDOW = 10000          # rapid_window and rapid_window_max, samples
MAX_ABS = 1e12              # magnitude of any model number (matrices, x0, noise, weights)
MAX_DT = 1e6                # seconds


def _frozen(a: npt.ArrayLike) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class UncertainEntry:
    """
    One uncertain element of A, B, C or D.

    Attributes
    ----------
    name : str
        User's name for the entry, e.g. ``'M_alpha'``.
    matrix : str
        ``'A'``, ``'B'``, ``'C'`` or ``'D'``.
    row, col : int
        0-based position in the matrix.
    nominal : float
        Nominal value of the element.
    variation : str
        ``'slow'`` or ``'rapid'``.
    weight : float
        LP cost coefficient and least-squares regularisation weight (default ``1/|nominal|``).
    upper : float
        Upper bound on the tolerance (``inf`` when unbounded).

    """

    name: str
    matrix: str
    row: int
    col: int
    nominal: float
    variation: str = 'slow'
    weight: float = 1.0
    upper: float = math.inf

    @property
    def dynamic(self) -> bool:
        """Return True for A and B entries, whose effect passes through the state dynamics."""
        return self.matrix in ('A', 'B')


@dataclass(frozen=True)
class CorrectionSettings:
    """Settings of the constant correction (least squares, paper Eqs. 23-24)."""

    enabled: bool = True
    g: float = 0.01
    iterations: int = 5
    tol: float = 1e-6
    output_weights: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Discretization:
    """
    Zero-order-hold equivalents and the exact derivatives of the sampled model.

    Attributes
    ----------
    Ad, Bd : ndarray
        ``e^{AT}`` and ``int_0^T e^{As} ds B``.
    BId : ndarray
        ``int_0^T e^{As} ds`` (the discrete equivalent of an identity input matrix).
    G, H : ndarray
        ``dAd/dtheta_q`` (Q_dyn, n, n) and ``dBd/dtheta_q`` (Q_dyn, n, r) for the dynamic
        (A and B) entries, in the order of :attr:`LinearModel.dynamic_index`.

    """

    Ad: np.ndarray
    Bd: np.ndarray
    BId: np.ndarray
    G: np.ndarray
    H: np.ndarray


@dataclass(frozen=True)
class LinearModel:
    """
    A validated nominal LTI model with its uncertain entries.

    Build it with :func:`load_model`, :func:`model_from_dict` or the constructor followed by
    :meth:`validated`. Arrays are read-only.
    """

    name: str
    dt: float
    time_domain: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x0: np.ndarray
    uncertain: tuple[UncertainEntry, ...]
    noise: np.ndarray
    correction: CorrectionSettings = field(default_factory=CorrectionSettings)
    rapid_window: int | None = None
    rapid_window_max: int = DEFAULT_WINDOW_MAX
    observer: ObserverSettings | None = None

    # ----------------------------------------------------------------- building from arrays
    @classmethod
    def from_arrays(cls, A: npt.ArrayLike, B: npt.ArrayLike, C: npt.ArrayLike,
                    D: npt.ArrayLike | None = None, *, dt: float,
                    time_domain: str = 'continuous', states: Sequence[str] | None = None,
                    inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
                    name: str = 'model', x0: npt.ArrayLike | None = None,
                    uncertain: Sequence[Mapping[str, Any]] = (),
                    noise: Mapping[str, float] | None = None) -> 'LinearModel':
        """
        Build a model from its matrices, with the checks of a model file.

        Parameters
        ----------
        A, B, C, D : array_like
            The state-space matrices (``D`` omitted: zero), real numbers of exact shapes
            (n, n), (n, r), (m, n), (m, r): nothing is reshaped. 1-D only where unambiguous:
            B of length n is one input, C of length n one output, D of length r one output
            or of length m one input; D a number only for one output and one input. A
            wrong shape raises :class:`~modelerr_ros.core.errors.ShapeError` naming the
            matrix; complex, ragged or quoted numbers raise ``ModelError``.
        dt : float
            Sampling period of the records, s.
        time_domain : {'continuous', 'discrete'}
            ``continuous``: discretised by zero-order hold at ``dt``; ``discrete``: the matrices
            are already the sampled model.
        states, inputs, outputs : sequence of str, optional
            Names (default ``x0, x1, ...``, ``u0, ...``, ``y0, ...``).
        name : str
            The model's name.
        x0 : array_like, optional
            Initial (trim) state; default zero.
        uncertain : sequence of mapping
            Uncertain entries as in a model file: ``{'name', 'matrix', 'row', 'col'}`` with
            rows and columns given by name or index (see :meth:`with_uncertain`).
        noise : mapping, optional
            Noise allowance per output name.

        Returns
        -------
        LinearModel

        Examples
        --------
        >>> import numpy as np
        >>> from modelerr_ros.core.model import LinearModel
        >>> m = LinearModel.from_arrays([[-1.0]], [[1.0]], [[1.0]], dt=0.1,
        ...                             states=['v'], inputs=['thrust'], outputs=['v'],
        ...                             uncertain=[{'name': 'drag', 'matrix': 'A',
        ...                                         'row': 'v', 'col': 'v'}])
        >>> m.entry_names, float(m.nominal_values[0])
        (('drag',), -1.0)

        """
        a, b, c = _api_abc(A, B, C)
        n, r, m_ = len(a), int(np.shape(b)[1]), int(np.shape(c)[0])
        d: dict[str, Any] = {
            'name': name, 'dt': dt, 'time_domain': time_domain,
            'states': _api_names(states, 'states', [f'x{i}' for i in range(n)]),
            'inputs': _api_names(inputs, 'inputs', [f'u{i}' for i in range(r)]),
            'outputs': _api_names(outputs, 'outputs', [f'y{i}' for i in range(m_)]),
            'A': a, 'B': b, 'C': c,
            'uncertain': [_api_entry(e) for e in _api_sequence(uncertain, 'uncertain')],
        }
        if D is not None:
            d['D'] = _api_d(_api_matrix(D, 'D'), m_, r)
        if x0 is not None:
            d['x0'] = _api_matrix(x0, 'x0')
        if noise is not None:
            if not isinstance(noise, Mapping):
                raise ModelError(f'noise = {short(noise)} must map output names to allowances')
            d['noise'] = dict(noise)
        return model_from_dict(d, source=f'model {name!r}')

    @classmethod
    def from_statespace(cls, sys: Any, dt: float | None = None, **kwargs: Any) -> 'LinearModel':
        """
        Build a model from a ``control.StateSpace`` or a ``scipy.signal.StateSpace``.

        A continuous system is discretised by zero-order hold at ``dt``, which is then
        required; a discrete one keeps its own sampling period (``dt``, if given, must equal
        it). python-control's signal names become the state, input and output names unless
        given.

        Parameters
        ----------
        sys : control.StateSpace or scipy.signal.StateSpace
            The nominal system.
        dt : float, optional
            Sampling period of the records (required for a continuous ``sys``).
        **kwargs
            ``states``, ``inputs``, ``outputs``, ``name``, ``x0``, ``uncertain``, ``noise``
            as for :meth:`from_arrays`.

        Returns
        -------
        LinearModel

        Examples
        --------
        >>> from scipy import signal
        >>> from modelerr_ros.core.model import LinearModel
        >>> sys = signal.StateSpace([[0.0, 1.0], [-4.0, -0.4]], [[0.0], [1.0]], [[1.0, 0.0]],
        ...                         [[0.0]])
        >>> m = LinearModel.from_statespace(sys, dt=0.05, states=['pos', 'vel'],
        ...                                 inputs=['force'], outputs=['pos'])
        >>> m = m.with_uncertain({'name': 'stiffness', 'matrix': 'A', 'row': 'vel',
        ...                       'col': 'pos'})
        >>> m.time_domain, m.entry_names
        ('continuous', ('stiffness',))

        """
        unknown = sorted(set(kwargs) - _STATESPACE_KEYS)
        if unknown:
            raise ModelError(f'from_statespace: unknown keyword(s) {unknown}: allowed are dt and '
                             f'{sorted(_STATESPACE_KEYS)}')
        try:
            A, B, C, D = (np.asarray(getattr(sys, k), dtype=float) for k in 'ABCD')
        except (AttributeError, TypeError, ValueError):
            raise ModelError(f'from_statespace: {type(sys).__name__} is not a state-space '
                             'system: give a control.StateSpace or scipy.signal.StateSpace '
                             '(control.ss(...), scipy.signal.StateSpace(A, B, C, D) or '
                             '.to_ss() of a transfer function)') from None
        own = getattr(sys, 'dt', None)
        # python-control: dt 0 continuous, True discrete with no period, a number discrete;
        # scipy: dt None continuous, a number discrete
        if own is None or (not isinstance(own, bool) and own == 0):
            domain = 'continuous'
            if dt is None:
                raise ModelError('from_statespace: the system is continuous: give dt, the '
                                 'sampling period of the records (s), for its zero-order hold')
        else:
            domain = 'discrete'
            if isinstance(own, bool):
                if dt is None:
                    raise ModelError('from_statespace: the system is discrete with no sampling '
                                     'period (dt=True): give dt')
            else:
                if dt is not None and not math.isclose(float(dt), float(own), rel_tol=1e-9):
                    raise ModelError(f'from_statespace: the system is discrete with dt {own:g}, '
                                     f'not {dt:g}: resample it (control.sample_system) or give '
                                     f'dt={own:g}')
                dt = float(own)
        for key, attr in (('states', 'state_labels'), ('inputs', 'input_labels'),
                          ('outputs', 'output_labels')):
            labels = getattr(sys, attr, None)
            if kwargs.get(key) is None and labels is not None:
                kwargs[key] = [str(v) for v in labels]
        kwargs.setdefault('name', str(getattr(sys, 'name', None) or 'model'))
        return cls.from_arrays(A, B, C, D, dt=float(dt), time_domain=domain, **kwargs)

    def with_uncertain(self, *entries: Mapping[str, Any]) -> 'LinearModel':
        """
        Return a copy with more uncertain entries, each given as in a model file.

        Parameters
        ----------
        *entries : mapping
            ``{'name', 'matrix', 'row', 'col'}`` (rows and columns by state, input or output
            name, or by 0-based index), optionally ``variation``, ``weight``, ``upper``.

        Returns
        -------
        LinearModel

        Examples
        --------
        >>> from modelerr_ros.examples.f16 import f16_model
        >>> m = f16_model().with_uncertain({'name': 'C_theta', 'matrix': 'C', 'row': 'theta',
        ...                                 'col': 'theta'})
        >>> m.entry_names[-1]
        'C_theta'

        """
        d = self.to_dict()
        d['uncertain'] = list(d['uncertain']) + [_api_entry(e) for e in entries]
        return model_from_dict(d, source=f'model {self.name!r}')

    # ----------------------------------------------------------------- sizes and lookups
    @property
    def n(self) -> int:
        """Return the number of states."""
        return len(self.states)

    @property
    def r(self) -> int:
        """Return the number of inputs."""
        return len(self.inputs)

    @property
    def m(self) -> int:
        """Return the number of outputs."""
        return len(self.outputs)

    @property
    def Q(self) -> int:  # noqa: N802 (the paper's symbol)
        """Return the number of uncertain entries."""
        return len(self.uncertain)

    @property
    def entry_names(self) -> tuple[str, ...]:
        """Names of the uncertain entries in order."""
        return tuple(e.name for e in self.uncertain)

    @property
    def dynamic_index(self) -> np.ndarray:
        """Return the indices (into :attr:`uncertain`) of the A and B entries."""
        return np.array([q for q, e in enumerate(self.uncertain) if e.dynamic], dtype=int)

    @property
    def nominal_values(self) -> np.ndarray:
        """Return the current values of the uncertain entries in this model."""
        return np.array([self.matrix(e.matrix)[e.row, e.col] for e in self.uncertain])

    @property
    def weights(self) -> np.ndarray:
        """Weights of the uncertain entries."""
        return np.array([e.weight for e in self.uncertain])

    @property
    def uppers(self) -> np.ndarray:
        """Upper bounds of the tolerances."""
        return np.array([e.upper for e in self.uncertain])

    def matrix(self, key: str) -> np.ndarray:
        """Return matrix ``key`` (``'A'``, ``'B'``, ``'C'`` or ``'D'``)."""
        return {'A': self.A, 'B': self.B, 'C': self.C, 'D': self.D}[key]

    # ----------------------------------------------------------------- derived models
    def with_correction(self, correction: npt.ArrayLike) -> 'LinearModel':
        """
        Return the model with ``correction[q]`` added to uncertain entry ``q``.

        Parameters
        ----------
        correction : array_like, shape (Q,)
            Constant correction of each uncertain entry.

        """
        c = np.asarray(correction, dtype=float)
        if c.shape != (self.Q,):
            raise ShapeError('correction', (self.Q,), c.shape, 'one value per uncertain entry')
        mats = {k: np.array(self.matrix(k)) for k in MATRICES}
        for q, e in enumerate(self.uncertain):
            mats[e.matrix][e.row, e.col] += c[q]
        return replace(self, A=_frozen(mats['A']), B=_frozen(mats['B']), C=_frozen(mats['C']),
                       D=_frozen(mats['D']))

    def with_noise(self, noise: Mapping[str, float]) -> 'LinearModel':
        """
        Return a copy with other noise allowances for some outputs.

        Parameters
        ----------
        noise : mapping
            Output name -> allowance (finite, >= 0, in the output's unit).

        """
        new = np.array(self.noise, dtype=float)
        for key, val in noise.items():
            if key not in self.outputs:
                raise ModelError(f'noise: {key!r} is not an output; outputs are '
                                 f'{", ".join(self.outputs)}')
            v = float(val)
            if not (math.isfinite(v) and 0.0 <= v <= MAX_ABS):
                raise ModelError(f'noise allowance {key}={val!r} must be finite, >= 0 and at '
                                 f'most {MAX_ABS:g}')
            new[self.outputs.index(key)] = v
        return replace(self, noise=_frozen(new))

    def with_variation(self, variation: str) -> 'LinearModel':
        """Return a copy whose every uncertain entry has variation ``variation``."""
        if variation not in VARIATIONS:
            raise ModelError(f'variation {variation!r} is unknown: use slow or rapid')
        return replace(self, uncertain=tuple(replace(e, variation=variation)
                                             for e in self.uncertain))

    # ----------------------------------------------------------------- validation
    def validated(self) -> 'LinearModel':
        """Check shapes, finiteness and stability; return ``self``."""
        n, r, m = self.n, self.r, self.m
        if n == 0:
            raise ModelError('states is empty: list at least one state name')
        if m == 0:
            raise ModelError('outputs is empty: list at least one output name')
        for key, shape in (('A', (n, n)), ('B', (n, r)), ('C', (m, n)), ('D', (m, r)),
                           ('x0', (n,)), ('noise', (m,))):
            arr = getattr(self, key)
            if arr.shape != shape:
                raise ShapeError(key, shape, arr.shape,
                                 f'the model has {n} states, {r} inputs and {m} outputs')
            if not np.all(np.isfinite(arr)):
                bad = np.argwhere(~np.isfinite(arr))[0]
                raise ModelError(f'{key}{bad.tolist()} is not finite: give a finite number')
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ModelError(f'dt = {self.dt} is invalid: give the sampling period in seconds '
                             '(> 0)')
        if np.any(self.noise < 0):
            raise ModelError('noise allowances must be >= 0')
        check_stable(self)
        return self

    def without_observer(self) -> 'LinearModel':
        """Copy that runs open loop (no ``observer``)."""
        return replace(self, observer=None)

    def with_observer(self, settings: ObserverSettings | None) -> 'LinearModel':
        """Copy with other observer settings (checked against this model)."""
        out = replace(self, observer=settings)
        out.observer_info()
        return out

    def observer_info(self, disc: 'Discretization | None' = None) -> ObserverInfo | None:
        """
        Return the predictor of this model (gain, noise allowance, settling), or None.

        Raises
        ------
        ModelError
            The pair (C, A) is not detectable, the given gain does not stabilise
            ``Ad - L C``, or the sensor noise is 0.

        """
        if self.observer is None:
            return None
        disc = self.discretize() if disc is None else disc
        return observer_info(self.observer, disc.Ad, self.C, self.noise, self.states,
                             self.outputs)

    # ----------------------------------------------------------------- discretisation
    def discretize(self) -> Discretization:
        """
        Zero-order-hold discretisation with BId and the exact entry derivatives.

        For a continuous model the block matrix ``[[A, I, B], [0, 0, 0], [0, 0, 0]] T`` gives
        ``Ad``, ``BId`` and ``Bd`` in one ``expm``. The derivative of ``(Ad, Bd)`` with respect
        to an A or B entry is the Frechet derivative of ``expm([[A, B], [0, 0]] T)`` in the
        direction of that entry (Van Loan). For B entries it equals ``BId[:, i] e_l^T``; for A
        entries it also carries the evolution of the state inside the sample interval, which
        the first-order form ``BId[:, i] x_j`` of the paper neglects. All derivatives come
        from one batched exponential of the pairs ``[[X, E_j], [0, X]]``, ``X = [[A, B], [0,
        0]] T`` (:mod:`core.frechet`). Both exponentials are numpy's (:mod:`core.expm`),
        balanced by the same powers of two: no scipy. With the C extension (``core._matexp``)
        the same steps run in one compiled call, the same numbers to rounding; a case it
        does not handle (an upper triangular A, whose block takes the exact diagonal
        fix-ups) runs the numpy functions.
        """
        n, r = self.n, self.r
        dyn = [self.uncertain[q] for q in self.dynamic_index]
        G = np.zeros((len(dyn), n, n))
        H = np.zeros((len(dyn), n, r))
        if self.time_domain == 'discrete':
            Ad, Bd, BId = np.array(self.A), np.array(self.B), np.eye(n)
            for k, e in enumerate(dyn):
                (G if e.matrix == 'A' else H)[k, e.row, e.col] = 1.0
        else:
            T = self.dt
            ent = (entry_codes([(e.matrix, e.row, e.col) for e in dyn], n, r)
                   if _matexp is not None and n else None)
            if ent is not None:
                # the same steps in one compiled call (core._matexp); a case it does not
                # handle (code != 0) runs the numpy functions below
                Ad, BId, Bd = np.empty((n, n)), np.empty((n, n)), np.empty((n, r))
                code = _matexp.zoh(np.ascontiguousarray(self.A, dtype=float),
                                   np.ascontiguousarray(self.B, dtype=float), float(T), n, r,
                                   ent, len(dyn), Ad, BId, Bd, G, H)
                if code == 0:
                    return Discretization(Ad=Ad, Bd=Bd, BId=BId, G=G, H=H)
            big = np.zeros((2 * n + r, 2 * n + r))
            big[:n, :n] = self.A
            big[:n, n:2 * n] = np.eye(n)
            big[:n, 2 * n:] = self.B
            zoh = big * T
            scaling = balance(zoh)
            E = expm(zoh, scaling)
            Ad, BId, Bd = E[:n, :n], E[:n, n:2 * n], E[:n, 2 * n:]
            if dyn:
                # the Frechet derivatives as one stack of [[X, E], [0, X]] pair exponentials
                # (core.frechet), balanced by the states' and inputs' scaling of the first
                G[:], H[:] = zoh_derivatives(
                    self.A, self.B, T, [(e.matrix, e.row, e.col) for e in dyn],
                    np.exp2(np.concatenate([scaling[:n], scaling[2 * n:]])))
        return Discretization(Ad=Ad, Bd=Bd, BId=BId, G=G, H=H)

    def default_window(self) -> int:
        """
        Rapid-sensitivity window: the slowest mode decayed to 1 %, capped.

        Returns ``rapid_window`` when the model sets it.
        """
        if self.rapid_window is not None:
            return int(self.rapid_window)
        eig = np.linalg.eigvals(self.A)
        if self.time_domain == 'discrete':
            rho = float(np.max(np.abs(eig)))
            steps = math.inf if rho >= 1.0 else math.log(0.01) / math.log(max(rho, 1e-300))
        else:
            slow = float(np.min(-eig.real))
            steps = math.inf if slow <= 0 else math.log(100.0) / (slow * self.dt)
        if not math.isfinite(steps):   # an exact integrator never decays: the cap
            return int(self.rapid_window_max)
        return int(max(1, min(self.rapid_window_max, math.ceil(steps))))

    # ----------------------------------------------------------------- export
    def to_dict(self) -> dict[str, Any]:
        """
        Return a plain dictionary in the model-file format.

        It round-trips through :func:`model_from_dict`.
        """
        d: dict[str, Any] = {
            'name': self.name, 'dt': self.dt, 'time_domain': self.time_domain,
            'states': list(self.states), 'inputs': list(self.inputs),
            'outputs': list(self.outputs),
            'A': self.A.tolist(), 'B': self.B.tolist(), 'C': self.C.tolist(),
            'D': self.D.tolist(), 'x0': self.x0.tolist(),
            'uncertain': [
                {'name': e.name, 'matrix': e.matrix, 'row': e.row, 'col': e.col,
                 'variation': e.variation, 'weight': e.weight,
                 **({'upper': e.upper} if math.isfinite(e.upper) else {})}
                for e in self.uncertain],
            'noise': {o: float(v) for o, v in zip(self.outputs, self.noise)},
            'correction': {'enabled': self.correction.enabled, 'g': self.correction.g,
                           'iterations': self.correction.iterations,
                           'tol': self.correction.tol},
            'rapid_window_max': self.rapid_window_max,
        }
        if self.correction.output_weights is not None:
            d['correction']['output_weights'] = dict(zip(self.outputs,
                                                         self.correction.output_weights))
        if self.rapid_window is not None:
            d['rapid_window'] = self.rapid_window
        if self.observer is not None:
            d['observer'] = self.observer.to_dict(self.states, self.outputs)
        return d


def check_stable(model: LinearModel) -> None:
    """
    Raise :class:`ModelError` when the nominal model is unstable.

    Marginally stable modes (integrators) are accepted; the rapid window is then capped.
    """
    eig = np.linalg.eigvals(model.A)
    scale = max(1.0, float(np.linalg.norm(model.A, 1)))
    if model.time_domain == 'discrete':
        worst = float(np.max(np.abs(eig)))
        if worst > 1.0 + 1e-9:
            raise ModelError(
                f'model {model.name!r} is unstable: A has an eigenvalue of magnitude '
                f'{worst:.6g} > 1; the method needs a stable nominal model (use the closed-loop '
                'model, or the model with its stabilising controller)')
    else:
        worst = float(np.max(eig.real))
        if worst > 1e-9 * scale:
            raise ModelError(
                f'model {model.name!r} is unstable: A has an eigenvalue with real part '
                f'{worst:.6g} > 0; the method needs a stable nominal model (use the closed-loop '
                'model, or the model with its stabilising controller)')


# ------------------------------------------------------------- arrays from the API
_STATESPACE_KEYS = frozenset({'states', 'inputs', 'outputs', 'name', 'x0', 'uncertain',
                              'noise'})


def _api_abc(A: Any, B: Any, C: Any) -> tuple[Any, Any, Any]:
    """Return A (n, n), B (n, r) and C (m, n) given to the API as nested lists, unreshaped."""
    a, b, c = (_api_matrix(v, k) for v, k in ((A, 'A'), (B, 'B'), (C, 'C')))
    shape = np.shape(a)
    if len(shape) < 2 and np.size(a) == 1:       # one state: a number, [a]
        a, shape = [[np.ravel(a)[0]]], (1, 1)
    if len(shape) != 2 or shape[0] != shape[1]:
        raise ShapeError('A', ('n', 'n'), shape, 'give A as a square 2-D array')
    n = shape[0]
    return a, _api_shape(b, 'B', n, column=True), _api_shape(c, 'C', n, column=False)


def _api_matrix(value: Any, key: str) -> Any:
    """
    Return a matrix given to the API as nested lists of its elements (checked later).

    A NumPy array becomes lists of Python numbers (so a complex or text array is refused as
    a model file's quoted number is); a ragged array is refused here, naming the matrix.
    """
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in 'iuf':
            raise ModelError(f'{key} is an array of {value.dtype} (kind {value.dtype.kind!r}): '
                             'give real numbers')
        return value.tolist()
    try:
        np.shape(value)
    except ValueError:
        raise ModelError(f'{key} is ragged (rows of unequal length): give a rectangular 2-D '
                         'array') from None
    if isinstance(value, (list, tuple)):
        return [_api_matrix(v, key) if isinstance(v, (list, tuple, np.ndarray)) else
                (v.item() if isinstance(v, np.generic) else v) for v in value]
    return value.item() if isinstance(value, np.generic) else value


def _api_shape(value: Any, key: str, n: int, column: bool) -> Any:
    """
    Return ``value`` (B or C) as a 2-D nested list with ``n`` rows (B) or columns (C).

    1-D only where it is unambiguous: ``column`` (B) a vector of length n is one input
    (n, 1); otherwise (C) a vector of length n is one output (1, n). Nothing is reshaped.
    """
    shape = np.shape(value)
    if np.size(value) == 0:
        return [[] for _ in range(n)] if column else []
    if len(shape) == 1 and shape[0] == n:
        return [[v] for v in value] if column else [list(value)]
    if len(shape) == 2 and shape[0 if column else 1] == n:
        return value
    expected: tuple[int | str, int | str] = (n, 'r') if column else ('m', n)
    raise ShapeError(key, expected, shape, f'give {key} as a 2-D array of shape {expected} '
                     '(a 1-D array only of length n: ' + ('one input)' if column else
                                                          'one output)'))


def _api_d(value: Any, m: int, r: int) -> Any:
    """D of shape (m, r); a number only for one output and one input, 1-D only for one of them."""
    shape = np.shape(value)
    if len(shape) == 0 and m == r == 1:
        return [[value]]
    if len(shape) == 1 and m == 1 and shape[0] == r:
        return [list(value)]
    if len(shape) == 1 and r == 1 and shape[0] == m:
        return [[v] for v in value]
    if len(shape) == 2 and tuple(shape) == (m, r) or (m * r == 0 and np.size(value) == 0):
        return value
    raise ShapeError('D', (m, r), shape, f'give D as a 2-D array of shape {(m, r)} (a number '
                     'only for one output and one input; 1-D only for one of them)')


def _api_names(value: Any, key: str, default: list[str]) -> Any:
    """Return the names given (a list or tuple: checked as a model file's), or the defaults."""
    if value is None:
        return default
    if isinstance(value, (list, tuple)):
        return list(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value      # refused by the model file's check, naming the key


def _api_sequence(value: Any, key: str) -> Sequence[Any]:
    if isinstance(value, Mapping) or isinstance(value, str) or not isinstance(value, Sequence):
        raise ModelError(f'{key} = {short(value)} must be a list of entries (mappings)')
    return value


def _api_entry(entry: Any) -> dict[str, Any]:
    """Return an uncertain entry given to the API as a dict (a mapping, as in a model file)."""
    if not isinstance(entry, Mapping):
        raise ModelError(f'uncertain entry {short(entry)} is a {type(entry).__name__}, not a '
                         "mapping: give {'name': ..., 'matrix': ..., 'row': ..., 'col': ...}")
    return dict(entry)


# --------------------------------------------------------------------- loading
def _names(d: Mapping[str, Any], key: str) -> tuple[str, ...]:
    val = d.get(key)
    if val is None:
        if key == 'inputs':
            return ()
        raise ModelError(f'model key {key!r} is missing: give a list of {key[:-1]} names')
    if isinstance(val, str) or not isinstance(val, Sequence):
        raise ModelError(f'model key {key!r} must be a list of names, got {type(val).__name__}')
    bad = [v for v in val if not isinstance(v, str) or not v]
    if bad:
        raise ModelError(f'model key {key!r}: {short(bad[0])} is not a name: give non-empty '
                         'strings (quote numbers)')
    names = tuple(val)
    dup = {v for v in names if names.count(v) > 1}
    if dup:
        raise ModelError(f'model key {key!r} repeats the name(s) {sorted(dup)}: names must be '
                         'unique')
    return names


INTERVAL_SUFFIXES = ('_nominal', '_lower', '_upper')   # monitor's columns per output


def _check_columns(inputs: tuple[str, ...], outputs: tuple[str, ...]) -> None:
    """
    Refuse signal names that would make two columns of one name in a CSV file.

    A record's CSV has ``time``, the inputs and the outputs; ``monitor``'s has ``time``, per
    output ``<o>``, ``<o>_nominal``, ``<o>_lower``, ``<o>_upper``, then ``alarm``.
    """
    for name in inputs:
        if name == 'time':
            raise ModelError("model input 'time' has the name of the time column of a record: "
                             'rename the input')
        if name in outputs:
            raise ModelError(f'model name {name!r} is both an input and an output: a record '
                             'has one column of a name; rename one of them')
    derived = {f'{o}{sfx}': o for o in outputs for sfx in INTERVAL_SUFFIXES}
    for name in outputs:
        if name in ('time', 'alarm'):
            raise ModelError(f'model output {name!r} has the name of the {name} column of '
                             "monitor's intervals: rename the output")
        if name in derived:
            raise ModelError(f'model output {name!r} has the name of the interval column of '
                             f'output {derived[name]!r} (monitor writes <o>_nominal, '
                             '<o>_lower, <o>_upper): rename the output')


def _check_rows(value: Any, key: str, shape: tuple[int, int]) -> None:
    """Refuse a nested list whose rows differ in length, naming the row."""
    if not isinstance(value, Sequence) or isinstance(value, str):
        return
    lengths = [len(row) if isinstance(row, Sequence) and not isinstance(row, str) else None
               for row in value]
    if any(n is not None for n in lengths) and len(set(lengths)) > 1:
        want = shape[1] if shape[1] in lengths else max(lengths, key=lengths.count)
        i = next(i for i, n in enumerate(lengths) if n != want)
        got = 'a single number' if lengths[i] is None else f'{lengths[i]} values'
        raise ModelError(f'model key {key!r}: row {i} has {got}, the others {want}: give {key} '
                         f'as a nested list of shape {shape}')


def _matrix(d: Mapping[str, Any], key: str, shape: tuple[int, int]) -> np.ndarray:
    if key not in d or d[key] is None:
        if key == 'D' or 0 in shape:
            return np.zeros(shape)
        raise ModelError(f'model key {key!r} is missing: give {key} as a nested list of shape '
                         f'{shape}')
    _numbers_only(d[key], key)
    _check_rows(d[key], key, shape)
    try:
        arr = np.array(d[key], dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ModelError(f'model key {key!r} is not a numeric nested list of shape {shape} '
                         f'(rows of equal length): {str(exc)[:100]}') from None
    if arr.ndim == 1 and shape[1] == 1 and arr.shape[0] == shape[0]:
        arr = arr.reshape(shape)
    if arr.size == 0 and 0 in shape:
        arr = np.zeros(shape)
    if arr.shape != shape:
        raise ShapeError(key, shape, arr.shape, 'its size must agree with the names in states, '
                         'inputs and outputs')
    bad = first_bad_value(arr)
    if bad is not None:
        index, value = bad
        if not math.isfinite(value):
            raise ModelError(f'{key}{index} is not finite: give a finite number')
        raise ModelError(f'{key}{index} = {value:.6g} is larger than {MAX_ABS:g} in '
                         'magnitude: rescale the units')
    return arr


_REAL = (int, float, np.integer, np.floating)


def _numbers_only(value: Any, key: str) -> None:
    """Refuse a matrix element that is not a number: a string ('-0.02'), a bool, null."""
    stack: list[tuple[Any, list[int]]] = [(value, [])]
    while stack:
        item, index = stack.pop()
        if isinstance(item, (list, tuple)):
            stack.extend((v, index + [i]) for i, v in reversed(list(enumerate(item))))
        elif isinstance(item, bool) or not isinstance(item, _REAL):
            where = str(index) if index else ''
            raise ModelError(f'{key}{where} = {short(item)} is not a number{number_hint(item)}'
                             ': write numbers unquoted (true/false and null are not numbers '
                             'either)')


def first_bad_value(arr: np.ndarray) -> tuple[list[int], float] | None:
    """
    Return the index and value of a model number ``arr`` may not hold, or None.

    The first entry that is not finite, else the first larger than :data:`MAX_ABS` in
    magnitude (what a model file may hold; a correction must keep to it too).
    """
    for bad in (~np.isfinite(arr), np.abs(arr) > MAX_ABS):
        if bad.any():
            index = [int(i) for i in np.argwhere(bad)[0]]
            return index, float(arr[tuple(index)])
    return None


def _index(value: Any, names: tuple[str, ...], what: str, where: str) -> int:
    if isinstance(value, bool):
        raise ModelError(f'{where}: {what} {value!r} is not an index or a name')
    if isinstance(value, (int, np.integer)):
        if not 0 <= int(value) < len(names):
            raise ModelError(f'{where}: {what} index {value} is out of range 0..{len(names) - 1}')
        return int(value)
    if isinstance(value, str):
        if value not in names:
            raise ModelError(f'{where}: {what} {value!r} is not one of {list(names)}')
        return names.index(value)
    raise ModelError(f'{where}: {what} {value!r} must be a 0-based index or a name')


def _float(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ModelError(f'{where} = {short(value)} is not a number{number_hint(value)}')
    try:
        out = float(value)
    except OverflowError:
        raise ModelError(f'{where} = {short(value)} is too large') from None
    if math.isnan(out):
        raise ModelError(f'{where} is NaN: give a number')
    if math.isfinite(out) and abs(out) > MAX_ABS:
        raise ModelError(f'{where} = {out:.6g} is larger than {MAX_ABS:g} in magnitude: rescale '
                         'the units')
    return out


def _int(value: Any, where: str, lo: int, hi: int) -> int:
    """Return ``value`` if it is a whole number in ``[lo, hi]`` (not a bool, not a float)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ModelError(f'{where} = {short(value)} must be a whole number from {lo} to {hi}')
    if not lo <= int(value) <= hi:
        raise ModelError(f'{where} = {short(value)} is out of range: give {lo} to {hi}')
    return int(value)


def _bool(value: Any, where: str) -> bool:
    """Return ``value`` if it is ``true`` or ``false`` (a string like ``"false"`` is refused)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ModelError(f'{where} = {short(value)} must be true or false (unquoted)')
    return bool(value)


# per matrix: the names of its rows and of its columns, and what they are (for messages)
_Axes = dict[str, tuple[tuple[str, ...], tuple[str, ...], str, str]]


def _entry_place(item: Any, k: int, axes: _Axes) -> tuple[str, str, str, int, int]:
    """Read an uncertain entry's name and place: where (for messages), name, matrix, row, col."""
    where = f'uncertain[{k}]'
    if not isinstance(item, Mapping):
        raise ModelError(f'{where} must be a mapping with name, matrix, row, col')
    unknown = set(item) - ENTRY_KEYS
    if unknown:
        raise ModelError(f'{where} has unknown key(s) {sorted(unknown)}: allowed are '
                         f'{sorted(ENTRY_KEYS)}')
    name = item.get('name')
    if not (isinstance(name, str) and ENTRY_NAME.fullmatch(name)):
        raise ModelError(f'{where}: name {short(name)} is not a name: give letters, digits '
                         'and _, starting with a letter or _ (e.g. M_de), at most 64')
    where = f'uncertain[{k}] ({name})'
    mat = str(item.get('matrix', '')).upper()
    if mat not in MATRICES:
        raise ModelError(f'{where}: matrix {item.get("matrix")!r} must be one of A, B, C, D')
    for key in ('row', 'col'):
        if key not in item:
            raise ModelError(f'{where}: {key} is missing')
    rn, cn, rw, cw = axes[mat]
    row = _index(item['row'], rn, f'row ({rw})', where)
    col = _index(item['col'], cn, f'col ({cw})', where)
    return where, name, mat, row, col


def _entry_values(item: Mapping[str, Any], where: str, element: str, nominal: float
                  ) -> tuple[str, float, float]:
    """Read an uncertain entry's variation, weight (default 1/|nominal|) and upper bound."""
    variation = str(item.get('variation', 'slow'))
    if variation not in VARIATIONS:
        raise ModelError(f'{where}: variation {variation!r} must be slow or rapid')
    if 'weight' in item and item['weight'] is not None:
        weight = _float(item['weight'], f'{where}: weight')
        if not (math.isfinite(weight) and weight > 0):
            raise ModelError(f'{where}: weight {weight} must be finite and > 0')
    elif nominal == 0.0:
        raise ModelError(f'{where}: the nominal {element} is 0, so the default '
                         'weight 1/|nominal| is undefined: give a weight (> 0)')
    else:
        weight = 1.0 / abs(nominal)
    upper = math.inf
    if item.get('upper') is not None:
        upper = _float(item['upper'], f'{where}: upper')
        if not upper > 0:
            raise ModelError(f'{where}: upper {upper} must be > 0')
    return variation, weight, upper


def _entries(d: Mapping[str, Any], mats: dict[str, np.ndarray], states: tuple[str, ...],
             inputs: tuple[str, ...], outputs: tuple[str, ...]) -> tuple[UncertainEntry, ...]:
    raw = d.get('uncertain') or []
    if not isinstance(raw, Sequence) or isinstance(raw, str):
        raise ModelError("model key 'uncertain' must be a list of entries")
    axes = {'A': (states, states, 'state', 'state'), 'B': (states, inputs, 'state', 'input'),
            'C': (outputs, states, 'output', 'state'), 'D': (outputs, inputs, 'output', 'input')}
    entries: list[UncertainEntry] = []
    seen: dict[tuple[str, int, int], str] = {}
    for k, item in enumerate(raw):
        where, name, mat, row, col = _entry_place(item, k, axes)
        if (mat, row, col) in seen:
            raise ModelError(f'{where}: {mat}[{row},{col}] is already uncertain entry '
                             f'{seen[(mat, row, col)]!r}; list each element once')
        seen[(mat, row, col)] = name
        nominal = float(mats[mat][row, col])
        variation, weight, upper = _entry_values(item, where, f'{mat}[{row},{col}]', nominal)
        entries.append(UncertainEntry(name=name, matrix=mat, row=row, col=col, nominal=nominal,
                                      variation=variation, weight=weight, upper=upper))
    names = [e.name for e in entries]
    dup = {v for v in names if names.count(v) > 1}
    if dup:
        raise ModelError(f'uncertain entry name(s) {sorted(dup)} repeat: names must be unique')
    return tuple(entries)


def _noise(raw_noise: Any, outputs: Sequence[str]) -> np.ndarray:
    """Read the noise allowance per output (0 for an output not given)."""
    noise = np.zeros(len(outputs))
    if not isinstance(raw_noise, Mapping):
        raise ModelError("model key 'noise' must map output names to allowances")
    for key, val in raw_noise.items():
        if key not in outputs:
            raise ModelError(f'noise: {key!r} is not an output; outputs are {list(outputs)}')
        noise[outputs.index(key)] = _float(val, f'noise[{key}]')
    if not np.all(np.isfinite(noise)) or np.any(noise < 0):
        raise ModelError('noise allowances must be finite and >= 0')
    return noise


def _correction(corr: Any, outputs: Sequence[str]) -> CorrectionSettings:
    """Read the correction block (enabled, g, iterations, tol, output_weights)."""
    if not isinstance(corr, Mapping):
        raise ModelError("model key 'correction' must be a mapping (enabled, g, iterations, tol)")
    unknown = set(corr) - CORRECTION_KEYS
    if unknown:
        raise ModelError(f'correction has unknown key(s) {sorted(unknown)}: allowed are '
                         f'{sorted(CORRECTION_KEYS)}')
    g = _float(corr.get('g', 0.01), 'correction.g')
    if not (math.isfinite(g) and g > 0):
        raise ModelError(f'correction.g = {g} must be finite and > 0')
    iterations = _int(corr.get('iterations', 5), 'correction.iterations', 1, 1000)
    tol = _float(corr.get('tol', 1e-6), 'correction.tol')
    if not (math.isfinite(tol) and tol >= 0):
        raise ModelError(f'correction.tol = {tol} must be finite and >= 0 (a relative step)')
    ow = None
    if corr.get('output_weights') is not None:
        raw_ow = corr['output_weights']
        if not isinstance(raw_ow, Mapping):
            raise ModelError('correction.output_weights must map output names to weights')
        w = np.ones(len(outputs))
        for key, val in raw_ow.items():
            if key not in outputs:
                raise ModelError(f'correction.output_weights: {key!r} is not an output')
            w[outputs.index(key)] = _float(val, f'correction.output_weights[{key}]')
        if np.any(w <= 0) or not np.all(np.isfinite(w)):
            raise ModelError('correction.output_weights must be finite and > 0')
        ow = tuple(float(v) for v in w)
    settings = CorrectionSettings(enabled=_bool(corr.get('enabled', True),
                                                'correction.enabled'), g=g,
                                  iterations=iterations, tol=tol, output_weights=ow)
    return settings


def model_from_dict(d: Mapping[str, Any], source: str = 'model',
                    label: str | None = None) -> LinearModel:
    """
    Build and validate a :class:`LinearModel` from a model-file dictionary.

    Parameters
    ----------
    d : mapping
        Parsed YAML (see README, "Model file").
    source : str
        Used in error messages (usually the file name).
    label : str, optional
        What every error message starts with (default ``source``; none for ``'model'``).

    """
    try:
        return _model_from_dict(d, source)
    except ModelError as exc:
        head = source if label is None else label
        msg = str(exc)
        if head != 'model' and head not in msg and source not in msg and len(exc.args) == 1:
            exc.args = (f'{head}: {msg}',)
        raise


def _model_from_dict(d: Mapping[str, Any], source: str) -> LinearModel:
    """Build the model of :func:`model_from_dict` (its errors without the file's name)."""
    if not isinstance(d, Mapping):
        raise ModelError(f'{source}: the model file must be a YAML mapping of keys')
    unknown = set(d) - TOP_KEYS
    if unknown:
        raise ModelError(f'{source}: unknown key(s) {short(sorted(map(str, unknown)))}: '
                         f'allowed are {sorted(TOP_KEYS)}')
    if 'dt' not in d:
        raise ModelError(f"{source}: key 'dt' is missing: give the sampling period in seconds")
    dt = _float(d['dt'], 'dt')
    if not (math.isfinite(dt) and 0 < dt <= MAX_DT):
        raise ModelError(f'dt = {short(d["dt"])} is invalid: give the sampling period in seconds '
                         f'(> 0, <= {MAX_DT:g})')
    domain = d.get('time_domain', 'continuous')
    if domain not in ('continuous', 'discrete'):
        raise ModelError(f'time_domain {short(domain)} must be continuous or discrete')
    states, inputs, outputs = _names(d, 'states'), _names(d, 'inputs'), _names(d, 'outputs')
    _check_columns(inputs, outputs)
    n, r, m = len(states), len(inputs), len(outputs)
    _check_size(d, n, r, m)
    mats = {'A': _matrix(d, 'A', (n, n)), 'B': _matrix(d, 'B', (n, r)),
            'C': _matrix(d, 'C', (m, n)), 'D': _matrix(d, 'D', (m, r))}
    x0 = np.zeros(n)
    if d.get('x0') is not None:
        x0 = np.array(_matrix({'x0': d['x0']}, 'x0', (n, 1))).reshape(n)
    entries = _entries(d, mats, states, inputs, outputs)
    noise = _noise(d.get('noise') or {}, outputs)
    settings = _correction(d.get('correction') or {}, outputs)
    window = d.get('rapid_window')
    if window is not None:
        window = _int(window, 'rapid_window (samples)', 1, MAX_WINDOW)
    wmax = _int(d.get('rapid_window_max', DEFAULT_WINDOW_MAX), 'rapid_window_max (samples)',
                1, MAX_WINDOW)
    obs = parse_observer(d.get('observer'), states, outputs)
    model = LinearModel(
        name=_name(d.get('name', Path(source).stem)), dt=dt, time_domain=domain, states=states,
        inputs=inputs, outputs=outputs, A=_frozen(mats['A']), B=_frozen(mats['B']),
        C=_frozen(mats['C']), D=_frozen(mats['D']), x0=_frozen(x0), uncertain=entries,
        noise=_frozen(noise), correction=settings, rapid_window=window, rapid_window_max=wmax,
        observer=obs)
    model = model.validated()
    if obs is not None and not obs.learn:
        model.observer_info()   # refuse an undetectable pair or a destabilising gain now
    return model


ENTRY_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_]{0,63}')


def load_model(path: str | Path) -> LinearModel:
    """
    Load and validate a model YAML file.

    Raises
    ------
    ModelError
        When the file is missing, is not YAML, or fails validation.

    """
    p = Path(path)
    text = read_text(p, 'model file', ModelError)
    data = load_yaml(text, f'model file {short(str(p))}', ModelError)
    if isinstance(data, Mapping) and str(data.get('format', '')).startswith('modelerr-'):
        kind = str(data['format'])[9:].split('/')[0]
        raise ModelError(f'{short(str(p))} is a modelerr {kind[:40]} file, not a model file: '
                         'give the model YAML first (MODEL, then the estimate or the records)')
    if isinstance(data, Mapping) and 'name' not in data:
        raise ModelError(f"model file {short(str(p))}: key 'name' is missing: give the model a "
                         'name (an estimate is checked against it)')
    return model_from_dict(data, source=str(p), label=f'model file {short(str(p))}')


def _name(value: Any) -> str:
    if not isinstance(value, str) or not value or len(value) > 200:
        raise ModelError(f'model name {short(value)} must be a non-empty string of at most 200 '
                         'characters')
    return value


def _check_size(d: Mapping[str, Any], n: int, r: int, m: int) -> None:
    """Refuse models beyond the stated size limits (before any matrix work)."""
    raw = d.get('uncertain') or []
    q = len(raw) if isinstance(raw, Sequence) and not isinstance(raw, str) else 0
    q_dyn = sum(1 for e in raw if isinstance(e, Mapping)
                and str(e.get('matrix', '')).upper() in ('A', 'B')) if q else 0
    for count, what, limit in ((n, 'states', MAX_STATES), (r, 'inputs', MAX_STATES),
                               (m, 'outputs', MAX_STATES), (q, 'uncertain entries', MAX_ENTRIES)):
        if count > limit:
            raise ModelError(f'the model has {count} {what}; the limit is {limit} (the '
                             'sensitivities and the discretisation grow with the square of the '
                             'size): reduce the model')
    if (q_dyn + 1) * (n + r) > MAX_BLOCK:
        raise ModelError(f'the model has {q_dyn} uncertain A/B entries and {n + r} states plus '
                         f'inputs; ({q_dyn} + 1) x {n + r} = {(q_dyn + 1) * (n + r)} is over the '
                         f'limit {MAX_BLOCK} of the exact discretisation: use fewer entries')
