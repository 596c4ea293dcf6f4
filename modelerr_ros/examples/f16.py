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
The paper's reference case: longitudinal F-16 model, simulator with slowly varying entries.

The model (docs/method.md, the F-16 reference case) is a linearisation at 502 ft/s, sea
level, x_cg = 0.30:
states [Vt ft/s, alpha rad, theta rad, q rad/s, h ft], input elevator (deg), outputs theta, q,
alpha. Seven aerodynamic entries are uncertain.

The simulator integrates the continuous-time equations with RK4 (ten steps per sample), with
the seven entries varying slowly and randomly within +-5 % of nominal around a random bias, the
elevator held constant over each sample interval, and optional sensor noise and damage.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
import re
from typing import Callable, Sequence

import numpy as np

from ..core.errors import DataError
from ..core.model import LinearModel, model_from_dict
from ..core.records import make_record, Record

#: sensor noise standard deviations (rad, rad/s, rad) used by ``simulate --noise``
NOISE_SIGMA = {'theta': 2e-4, 'q': 3e-4, 'alpha': 5e-4}

F16_MODEL = {
    'name': 'f16_longitudinal',
    'description': 'Longitudinal F-16, 502 ft/s, sea level, x_cg = 0.30 (Stevens & Lewis)',
    'dt': 0.2,
    'time_domain': 'continuous',
    'states': ['Vt', 'alpha', 'theta', 'q', 'h'],
    'inputs': ['elevator'],
    'outputs': ['theta', 'q', 'alpha'],
    'A': [[-2.02456e-2, 7.87686, -32.170, -0.654002, 5.6726e-5],
          [-2.53720e-4, -1.015759, 0.0, 0.904827, 1.8606e-6],
          [0.0, 0.0, 0.0, 1.0, 0.0],
          [0.0, -2.487751, 0.0, -1.386168, 0.0],
          [0.0, -502.0, 502.0, 0.0, 0.0]],
    'B': [[0.170228], [-0.00215075], [0.0], [-0.182432], [0.0]],
    'C': [[0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 1, 0, 0, 0]],
    'uncertain': [
        {'name': 'X_V', 'matrix': 'A', 'row': 'Vt', 'col': 'Vt'},
        {'name': 'Z_V', 'matrix': 'A', 'row': 'alpha', 'col': 'Vt'},
        {'name': 'Z_alpha', 'matrix': 'A', 'row': 'alpha', 'col': 'alpha'},
        {'name': 'Z_q', 'matrix': 'A', 'row': 'alpha', 'col': 'q'},
        {'name': 'M_alpha', 'matrix': 'A', 'row': 'q', 'col': 'alpha'},
        {'name': 'M_q', 'matrix': 'A', 'row': 'q', 'col': 'q'},
        {'name': 'M_de', 'matrix': 'B', 'row': 'q', 'col': 'elevator'},
    ],
}

#: largest deviation of an entry from nominal (fraction), as in the paper
VARIATION = 0.05
SUBSTEPS = 10


def f16_model() -> LinearModel:
    """Return the F-16 reference model."""
    return model_from_dict(F16_MODEL, source='f16')


#: process-noise scale of the F-16 observer (``modelerr estimate --tune-observer`` picks it from
#: a grid by leave-one-record-out); the variance per state per sample is this times
#: :data:`OBSERVER_PROCESS_SCALE`
OBSERVER_PROCESS_NOISE = 1e-4
OBSERVER_PROCESS_SCALE = 1e-6
#: noise allowance in sensor sigmas: 3 with the observer; the open-loop intervals need 4 (with
#: 3 a noise sample above 3 sigma before the first maneuver, where every sensitivity is zero,
#: makes the LP infeasible)
OBSERVER_SIGMAS = 3.0
OPEN_LOOP_SIGMAS = 4.0


def f16_noisy_dict(process_noise: float | None = OBSERVER_PROCESS_NOISE,
                   sigmas: float | None = None) -> dict:
    """
    Return the F-16 model file for the flights of ``simulate --noise``.

    Parameters
    ----------
    process_noise : float or None
        With a number: the steady-state Kalman predictor with the sensor sigma of the
        simulator and ``process_noise * OBSERVER_PROCESS_SCALE`` per state per sample.
        None: open loop (the paper).
    sigmas : float, optional
        Noise allowance in sensor sigmas (default :data:`OBSERVER_SIGMAS` with the observer,
        :data:`OPEN_LOOP_SIGMAS` without).

    """
    d = copy.deepcopy(F16_MODEL)
    if sigmas is None:
        sigmas = OPEN_LOOP_SIGMAS if process_noise is None else OBSERVER_SIGMAS
    d['noise'] = {k: sigmas * v for k, v in NOISE_SIGMA.items()}
    if process_noise is not None:
        d['name'] = 'f16_longitudinal_observer'
        d['observer'] = {'kind': 'kalman', 'sensor_noise': dict(NOISE_SIGMA),
                         'process_noise': float(process_noise),
                         'process_scale': OBSERVER_PROCESS_SCALE}
    return d


def f16_observer_model(process_noise: float = OBSERVER_PROCESS_NOISE,
                       sigmas: float | None = None) -> LinearModel:
    """Return the F-16 model with the one-step predictor (see :func:`f16_noisy_dict`)."""
    return model_from_dict(f16_noisy_dict(process_noise, sigmas), source='f16_observer')


def f16_noisy_model(sigmas: float | None = None) -> LinearModel:
    """Return the open-loop F-16 model with a noise allowance for ``simulate --noise`` flights."""
    return model_from_dict(f16_noisy_dict(None, sigmas), source='f16_noisy')


@dataclass(frozen=True)
class Damage:
    """Entry ``name`` multiplied by ``factor`` from time ``time`` on."""

    name: str
    factor: float
    time: float


_DAMAGE = re.compile(r'^\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*([-+0-9.eE]+)\s*@\s*([-+0-9.eE]+)\s*$')


MAX_FACTOR = 100.0


def parse_damage(text: str, model: LinearModel | None = None) -> Damage:
    """Parse ``NAME=FACTOR@T`` (e.g. ``M_de=0.8@250``)."""
    mt = _DAMAGE.match(text)
    if not mt:
        raise DataError(f'damage {text!r} must look like NAME=FACTOR@T, e.g. M_de=0.8@250')
    try:
        name, factor, t = mt.group(1), float(mt.group(2)), float(mt.group(3))
    except ValueError:
        raise DataError(f'damage {text[:100]!r}: FACTOR and T must be numbers, e.g. '
                        'M_de=0.8@250') from None
    names = (model or f16_model()).entry_names
    if name not in names:
        raise DataError(f'damage {text!r}: {name!r} is not an uncertain entry; use one of '
                        f'{list(names)}')
    if not np.isfinite(factor) or not np.isfinite(t) or t < 0 or abs(factor) > MAX_FACTOR:
        raise DataError(f'damage {text[:100]!r}: FACTOR must be finite and at most '
                        f'{MAX_FACTOR:g} in magnitude, T finite and >= 0')
    return Damage(name, factor, t)


@dataclass(frozen=True)
class Fault:
    """
    A sensor or actuator fault from time ``time`` on (no model entry changes).

    ``kind`` ``'sensor'``: output ``target`` is recorded with ``mode`` ``'bias'`` (``value``
    added) or ``'drift'`` (``value`` x seconds since ``time`` added: a rate in the output's unit
    per second). ``kind`` ``'actuator'``: input ``target`` reaches the aircraft ``'stuck'`` at
    its value at ``time`` (``value`` unused), or with ``'loss'`` of the fraction ``value`` of
    its effectiveness; the record keeps the commanded input.
    """

    kind: str
    target: str
    mode: str
    value: float
    time: float


_FAULT = re.compile(r'^\s*([A-Za-z_][A-Za-z0-9_]*)\s*:\s*(bias|drift|stuck|loss)\s*'
                    r'(?:=\s*([-+0-9.eE]+))?\s*@\s*([-+0-9.eE]+)\s*$')
FAULT_FORMS = 'OUTPUT:bias=VALUE@T, OUTPUT:drift=RATE@T, INPUT:stuck@T or INPUT:loss=FRACTION@T'


def parse_fault(text: str, model: LinearModel | None = None) -> Fault:
    """Parse ``alpha:drift=1.5e-4@150``, ``alpha:bias=0.002@150``, ``elevator:stuck@150``."""
    model = model or f16_model()
    mt = _FAULT.match(text)
    if not mt:
        raise DataError(f'fault {text[:100]!r} must look like {FAULT_FORMS}, e.g. '
                        'alpha:drift=1.5e-4@150')
    try:
        name, mode, value, t = mt.group(1), mt.group(2), mt.group(3), float(mt.group(4))
        v = 0.0 if value is None else float(value)
    except ValueError:
        raise DataError(f'fault {text[:100]!r}: VALUE and T must be numbers, e.g. '
                        'alpha:drift=1.5e-4@150') from None
    sensor = mode in ('bias', 'drift')
    names = model.outputs if sensor else model.inputs
    if name not in names:
        raise DataError(f'fault {text[:100]!r}: {name!r} is not an '
                        f'{"output" if sensor else "input"}; use one of {list(names)}')
    if (value is None) != (mode == 'stuck'):
        raise DataError(f'fault {text[:100]!r}: {mode} ' + ('takes no value (the input stays '
                        'at its value at T)' if mode == 'stuck' else 'needs =VALUE'))
    if not (np.isfinite(v) and np.isfinite(t) and t >= 0) or (mode == 'loss'
                                                              and not 0 < v <= 1):
        raise DataError(f'fault {text[:100]!r}: the value must be finite (a loss in (0, 1]), '
                        'T finite and >= 0')
    return Fault('sensor' if sensor else 'actuator', name, mode, v, t)


def elevator_sequence(N: int, dt: float, rng: np.random.Generator,
                      amplitude: tuple[float, float] = (0.25, 1.0)) -> np.ndarray:
    """
    Flight-test elevator input (deg): doublets and 3-2-1-1 sequences with quiet gaps.

    Both maneuvers have zero net area, as flight-test inputs do, so the slow phugoid is
    excited without a sustained climb or dive. The first starts at 5 s; pulses are 0.6-1.6 s
    wide, gaps 5-15 s, amplitudes drawn from ``amplitude`` (deg) with a random sign.
    """
    u = np.zeros(N)
    p = int(round(5.0 / dt))
    while p < N:
        amp = rng.uniform(*amplitude) * rng.choice([-1.0, 1.0])
        width = max(1, int(round(rng.uniform(0.6, 1.6) / dt)))
        if rng.random() < 0.5:
            pattern = [(1, 1.0), (1, -1.0)]  # doublet
        else:
            pattern = [(3, 1.0), (2, -1.0), (1, 1.0), (1, -1.0)]  # 3-2-1-1
        for mult, sign in pattern:
            u[p:p + mult * width] = sign * amp
            p += mult * width
        p += int(round(rng.uniform(5.0, 15.0) / dt))
    return u


def parameter_paths(t: np.ndarray, Q: int, rng: np.random.Generator) -> np.ndarray:
    """
    Relative deviations ``delta_q(t)``, shape (len(t), Q), ``|delta| <= VARIATION``.

    A random bias (up to 60 % of the range) plus a slow random part: three sinusoids per entry
    with periods of 40-200 s and random phases, scaled to the rest of the range.
    """
    bias = rng.uniform(-0.6, 0.6, Q) * VARIATION
    out = np.empty((t.size, Q))
    for q in range(Q):
        periods = rng.uniform(40.0, 200.0, 3)
        phases = rng.uniform(0, 2 * np.pi, 3)
        amps = rng.uniform(0.3, 1.0, 3)
        v = sum(a * np.sin(2 * np.pi * t / T + ph) for a, T, ph in zip(amps, periods, phases))
        v = v / amps.sum()
        room = VARIATION - abs(bias[q])
        out[:, q] = bias[q] + room * v
    return out


def _rk4_transitions(model: LinearModel, scale: np.ndarray, h: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """
    Compose the classic RK4 steps of one sample interval into ``x+ = Phi x + Gam u``.

    The parameters vary within the interval (``scale`` holds every half step), the input is
    held. RK4 of a linear system is linear in the state and the input, so each step is a
    matrix pair and the ``SUBSTEPS`` steps of a sample compose into one; all samples of the
    batch at once.

    Parameters
    ----------
    model : LinearModel
        Nominal model (its entries are scaled by ``scale``).
    scale : ndarray (2 SUBSTEPS K + 1, Q)
        Factor on each uncertain entry at every half step of K sample intervals.
    h : float
        RK4 step (s).

    Returns
    -------
    Phi : ndarray (K, n, n)
    Gam : ndarray (K, n)
        For the single input.

    """
    n = model.n
    K = (scale.shape[0] - 1) // (2 * SUBSTEPS)
    As = np.repeat(np.array(model.A)[None], scale.shape[0], axis=0)
    Bs = np.repeat(np.array(model.B)[None, :, 0], scale.shape[0], axis=0)
    for q, e in enumerate(model.uncertain):
        if e.matrix == 'A':
            As[:, e.row, e.col] = e.nominal * scale[:, q]
        else:
            Bs[:, e.row] = e.nominal * scale[:, q]
    eye = np.eye(n)
    Phi = np.repeat(eye[None], K, axis=0)
    Gam = np.zeros((K, n))
    for s in range(SUBSTEPS):
        i = 2 * SUBSTEPS * np.arange(K) + 2 * s
        A1, A2, A3 = As[i], As[i + 1], As[i + 2]
        B1, B2, B3 = Bs[i], Bs[i + 1], Bs[i + 2]
        k1x, k1u = A1, B1
        k2x = A2 @ (eye + 0.5 * h * k1x)
        k2u = np.einsum('kij,kj->ki', A2, 0.5 * h * k1u) + B2
        k3x = A2 @ (eye + 0.5 * h * k2x)
        k3u = np.einsum('kij,kj->ki', A2, 0.5 * h * k2u) + B2
        k4x = A3 @ (eye + h * k3x)
        k4u = np.einsum('kij,kj->ki', A3, h * k3u) + B3
        P = eye + (h / 6.0) * (k1x + 2 * k2x + 2 * k3x + k4x)
        R = (h / 6.0) * (k1u + 2 * k2u + 2 * k3u + k4u)
        Phi = P @ Phi
        Gam = np.einsum('kij,kj->ki', P, Gam) + R
    return Phi, Gam


def _actuator_faults(u: np.ndarray, t: np.ndarray, faults: Sequence[Fault]) -> np.ndarray:
    """Return the input that reaches the aircraft: ``u`` with the actuator faults applied."""
    u_plant = u.copy()
    for f in faults:
        if f.kind == 'actuator':
            on = t >= f.time - 1e-9
            if f.mode == 'stuck' and on.any():
                u_plant[on] = u_plant[np.flatnonzero(on)[0]]
            elif f.mode == 'loss':
                u_plant[on] *= 1.0 - f.value
    return u_plant


def _sensor_faults(model: LinearModel, y: np.ndarray, t: np.ndarray,
                   faults: Sequence[Fault]) -> None:
    """Add the sensor faults (a bias or a drift from their time on) to the outputs ``y``."""
    for f in faults:
        if f.kind == 'sensor':
            o = model.outputs.index(f.target)
            on = t >= f.time - 1e-9
            y[on, o] += f.value if f.mode == 'bias' else f.value * (t[on] - f.time)


def simulate(duration: float = 500.0, seed: int = 0, damage: Sequence[Damage] = (),
             noise: bool = False, model: LinearModel | None = None,
             progress: Callable[[int, int], None] | None = None,
             faults: Sequence[Fault] = ()) -> tuple[Record, dict[str, np.ndarray]]:
    """
    Simulate one F-16 flight.

    Parameters
    ----------
    duration : float
        Seconds (samples at the model's dt from 0 to duration inclusive of 0).
    seed : int
        Seed of the random generator (inputs, parameter paths, noise).
    damage : sequence of Damage
        Uncertain entries multiplied by a factor from a given time on (see :class:`Damage`).
    noise : bool
        Add Gaussian sensor noise with :data:`NOISE_SIGMA`.
    model : LinearModel, optional
        The model to simulate; default: :func:`f16_model`.
    progress : callable, optional
        Called as ``progress(samples_done, samples)`` along the way.
    faults : sequence of Fault
        Sensor and actuator faults (see :class:`Fault`); the random draws are those of the
        flight without them.

    Returns
    -------
    record : Record
    truth : dict
        ``'delta'`` (N, Q) relative deviations at the samples (damage included), ``'x'``
        (N, n) true state, ``'y_clean'`` (N, m) outputs without noise.

    """
    model = model or f16_model()
    dt = model.dt
    N = int(round(duration / dt)) + 1
    if N < 2:
        raise DataError(f'duration {duration} s gives fewer than 2 samples')
    rng = np.random.default_rng(seed)
    u = elevator_sequence(N, dt, rng)
    t = np.arange(N) * dt
    u_plant = _actuator_faults(u, t, faults)   # what reaches the aircraft (the record: u)
    h = dt / SUBSTEPS
    fine = np.arange(2 * SUBSTEPS * (N - 1) + 1) * (h / 2)  # every half step
    delta = parameter_paths(fine, model.Q, rng)
    scale = 1.0 + delta
    for dmg in damage:
        q = model.entry_names.index(dmg.name)
        scale[fine >= dmg.time - 1e-12, q] *= dmg.factor
    x = np.zeros((N, model.n))
    x[0] = model.x0
    xc = x[0].copy()
    chunk = 4096  # samples per batch of step matrices (bounded memory on long flights)
    for p0 in range(0, N - 1, chunk):
        p1 = min(N - 1, p0 + chunk)
        Phi, Gam = _rk4_transitions(model, scale[2 * SUBSTEPS * p0:2 * SUBSTEPS * p1 + 1], h)
        for p in range(p0, p1):
            xc = Phi[p - p0] @ xc + Gam[p - p0] * u_plant[p]
            x[p + 1] = xc
        if progress is not None:
            progress(p1 + 1, N)
    y_clean = x @ model.C.T + u_plant[:, None] @ model.D.T
    y = y_clean.copy()
    if noise:
        sigma = np.array([NOISE_SIGMA.get(o, 0.0) for o in model.outputs])
        y = y + rng.standard_normal(y.shape) * sigma[None, :]
    _sensor_faults(model, y, t, faults)
    rec = make_record(model, t, u[:, None], y, name=f'f16_seed{seed}')
    truth = {'delta': scale[::2 * SUBSTEPS] - 1.0, 'x': x, 'y_clean': y_clean}
    return rec, truth
