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
JSBSim as a realistic testbed: trim, linearise, and fly an aircraft that JSBSim ships.

JSBSim (PyPI ``jsbsim``, the ``jsbsim`` extra) is an independent nonlinear flight dynamics
model. This module

- trims an aircraft in level flight at a speed and altitude (:func:`trim`),
- linearises it there with JSBSim's own ``FGLinearization`` and reduces the result to the
  longitudinal model of the model-file format (:func:`linearize`, :func:`model_dict`): states
  Vt (ft/s), alpha (deg), theta (deg), q (deg/s), h (ft), input elevator (deg of surface
  deflection from trim), outputs theta, q, alpha,
- flies it (:func:`simulate`): JSBSim at 120 Hz, samples every 0.1 s, an elevator of trim plus
  doublets and 3-2-1-1 maneuvers and a small random term, sensor noise, Dryden turbulence,
  and damage from a time on (elevator effectiveness, pitch damping).

All values in records and models are deviations from the trim point. ``jsbsim`` is imported
only inside the functions that need it.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import re
import shutil
import tempfile
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from ..core.errors import DataError, UsageError
from ..core.records import Record

#: speed (kt) and altitude (ft) of each aircraft when none is given
DEFAULT_CONDITIONS = {'c172p': (100.0, 4500.0), '737': (250.0, 5000.0), 'c182': (110.0, 5000.0)}
#: sensor noise standard deviation per output (deg, deg/s, deg)
SENSOR_SIGMA = {'theta': 0.02, 'q': 0.05, 'alpha': 0.05}
#: noise allowance of the written model file, in sensor sigmas
NOISE_SIGMAS = 3.0
# the correction's iterations: the c172p's takes 7 from six 500 s flights (the default 5 stops
# short of converged)
CORRECTION_ITERATIONS = 10
#: turbulence level -> JSBSim milspec severity (MIL-F-8785C probability-of-exceedance index)
#: and wind speed at 20 ft (ft/s; used by the milspec model below 2000 ft only)
TURBULENCE = {'none': (0, 0.0), 'light': (2, 25.0), 'moderate': (4, 50.0)}
#: JSBSim's integration rate (Hz) and the sampling period of records and models (s)
RATE_HZ = 120
DT = 0.1
#: elevator maneuver amplitudes (deg) and the random term's sigma (deg) and time constant (s)
MANEUVER_DEG = (1.0, 2.0)
RANDOM_DEG = 0.1
RANDOM_TAU = 1.0
#: the uncertain entries (as in config/f16_longitudinal.yaml)
UNCERTAIN = (('X_V', 'A', 'Vt', 'Vt'), ('Z_V', 'A', 'alpha', 'Vt'),
             ('Z_alpha', 'A', 'alpha', 'alpha'), ('Z_q', 'A', 'alpha', 'q'),
             ('M_alpha', 'A', 'q', 'alpha'), ('M_q', 'A', 'q', 'q'),
             ('M_de', 'B', 'q', 'elevator'))
STATES = ('Vt', 'alpha', 'theta', 'q', 'h')
OUTPUTS = ('theta', 'q', 'alpha')
INPUTS = ('elevator',)
#: FGLinearization's names of the longitudinal states, in the order of :data:`STATES`
_JSB_STATES = ('Vt', 'Alpha', 'Theta', 'Q', 'Alt')
#: the property that multiplies the pitch-damping coefficient in the private aircraft copy
DAMPING_PROPERTY = 'modelerr/pitch-damping-scale'
_CMQ = 'aero/coefficient/Cmq'
_NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$')


def _jsbsim():
    """Import ``jsbsim`` or say which extra brings it."""
    try:
        import jsbsim
    except ImportError:
        raise UsageError("the JSBSim testbed needs the 'jsbsim' package, which is not "
                         "installed: pip install 'modelerr_ros[jsbsim]'") from None
    return jsbsim


def jsbsim_root() -> Path:
    """Return the folder of JSBSim's shipped data (``aircraft/``, ``engine/``, ``systems/``)."""
    return Path(_jsbsim().get_default_root_dir())


def aircraft_names() -> list[str]:
    """Return the aircraft JSBSim ships (folders ``aircraft/NAME/NAME.xml``)."""
    base = jsbsim_root() / 'aircraft'
    return sorted(p.name for p in base.iterdir() if (p / f'{p.name}.xml').is_file())


def check_aircraft(aircraft: str) -> str:
    """Return ``aircraft`` if JSBSim ships it; else a UsageError listing those it ships."""
    if not isinstance(aircraft, str) or not _NAME.match(aircraft) or \
            not (jsbsim_root() / 'aircraft' / aircraft / f'{aircraft}.xml').is_file():
        names = aircraft_names()
        raise UsageError(f'unknown aircraft {str(aircraft)[:80]!r}: JSBSim ships '
                         f'{", ".join(names)}')
    return aircraft


def condition(aircraft: str, speed_kt: float | None, altitude_ft: float | None
              ) -> tuple[float, float]:
    """Return (speed kt, altitude ft), the aircraft's defaults filling what is None."""
    if speed_kt is None or altitude_ft is None:
        if aircraft not in DEFAULT_CONDITIONS:
            raise UsageError(f'{aircraft} has no default flight condition: give --speed-kt '
                             'and --altitude-ft (defaults exist for '
                             f'{", ".join(sorted(DEFAULT_CONDITIONS))})')
        v0, h0 = DEFAULT_CONDITIONS[aircraft]
        speed_kt = v0 if speed_kt is None else speed_kt
        altitude_ft = h0 if altitude_ft is None else altitude_ft
    speed_kt, altitude_ft = float(speed_kt), float(altitude_ft)
    if not (math.isfinite(speed_kt) and 20.0 <= speed_kt <= 1000.0):
        raise UsageError(f'speed {speed_kt!r} kt must be between 20 and 1000 kt')
    if not (math.isfinite(altitude_ft) and 0.0 <= altitude_ft <= 60000.0):
        raise UsageError(f'altitude {altitude_ft!r} ft must be between 0 and 60000 ft')
    return speed_kt, altitude_ft


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence JSBSim's own prints (banner, trim reports) on the C-level stdout and stderr."""
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # pragma: no cover - no file descriptors to redirect
        yield
        return
    import sys
    for s in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            s.flush()
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved + [null]:
            os.close(fd)


# ---------------------------------------------------------------------------- trim
@dataclass(frozen=True)
class TrimPoint:
    """
    The trimmed level-flight condition JSBSim found.

    Attributes
    ----------
    aircraft : str
    speed_kt, altitude_ft : float
        The requested condition (true airspeed, altitude above sea level).
    vt_fps, alpha_deg, theta_deg, h_ft : float
        Trimmed state.
    elevator_deg : float
        Elevator deflection at trim (``fcs/elevator-pos-deg``).
    pitch_trim_norm : float
        ``fcs/pitch-trim-cmd-norm`` (JSBSim's trim moves the pitch trim; the elevator command
        ``fcs/elevator-cmd-norm`` stays 0).
    throttle : float
        ``fcs/throttle-cmd-norm[0]``.
    elevator_gain_deg : float
        Local gain of the aircraft's FCS, degrees of deflection per unit of
        ``fcs/elevator-cmd-norm`` at trim (measured by a central difference of +-1e-4).

    """

    aircraft: str
    speed_kt: float
    altitude_ft: float
    vt_fps: float
    alpha_deg: float
    theta_deg: float
    h_ft: float
    elevator_deg: float
    pitch_trim_norm: float
    throttle: float
    elevator_gain_deg: float


def _new_fdm(aircraft: str) -> tuple[Any, bool]:
    """
    Return an FGFDMExec with the aircraft loaded from a private copy of its folder.

    The copy (:func:`_private_aircraft`) has no sockets or log files and multiplies the
    pitch-damping coefficient by :data:`DAMPING_PROPERTY`; the second value says whether the
    aircraft has that coefficient.
    """
    jsbsim = _jsbsim()
    root = jsbsim_root()
    with tempfile.TemporaryDirectory(prefix='modelerr_jsbsim_') as tmp:
        has_cmq = _private_aircraft(aircraft, Path(tmp))
        with _quiet():
            fdm = jsbsim.FGFDMExec(str(root))
            fdm.set_debug_level(0)
            ok = fdm.load_model_with_paths(aircraft, str(Path(tmp) / 'aircraft'),
                                           str(root / 'engine'), str(root / 'systems'))
    if not ok:
        raise DataError(f'JSBSim could not load aircraft {aircraft!r}')
    fdm.disable_output()
    fdm.set_dt(1.0 / RATE_HZ)
    return fdm, has_cmq


def _fcs_probe(fdm, cmds: np.ndarray) -> np.ndarray:
    """Elevator deflection (deg) for each ``fcs/elevator-cmd-norm`` value, time frozen."""
    out = np.empty(len(cmds))
    fdm.suspend_integration()
    try:
        for i, c in enumerate(cmds):
            fdm['fcs/elevator-cmd-norm'] = float(c)
            fdm.run()
            out[i] = fdm['fcs/elevator-pos-deg']
    finally:
        fdm['fcs/elevator-cmd-norm'] = 0.0
        fdm.run()
        fdm.resume_integration()
    return out


def _trim_fdm(fdm, aircraft: str, speed_kt: float, altitude_ft: float) -> TrimPoint:
    """Trim ``fdm`` in level flight, engines running, gear up; return the trim point."""
    jsbsim = _jsbsim()
    fdm['ic/h-sl-ft'] = altitude_ft
    fdm['ic/vt-kts'] = speed_kt
    fdm['ic/gamma-deg'] = 0.0
    fdm['ic/psi-true-deg'] = 0.0
    fdm['gear/gear-cmd-norm'] = 0.0       # retractable gear up (fixed gear ignores it)
    fdm['propulsion/magneto_cmd'] = 3
    fdm['propulsion/set-running'] = -1
    fail = getattr(jsbsim, 'TrimFailureError', RuntimeError)
    what = (f'{aircraft} cannot be trimmed in level flight at {speed_kt:g} kt, '
            f'{altitude_ft:g} ft')
    try:
        with _quiet():
            fdm.run_ic()
            fdm['propulsion/set-running'] = -1   # some engines (the c310's) start only now
            fdm['simulation/do_simple_trim'] = 1
    except fail:
        raise UsageError(f'{what} (JSBSim full trim failed): choose another --speed-kt or '
                         '--altitude-ft') from None
    vt = fdm['velocities/vt-fps']
    if not abs(vt / (speed_kt * 1.6878098571) - 1.0) < 0.01 or \
            abs(fdm['accelerations/udot-ft_sec2']) > 0.1 or \
            abs(fdm['accelerations/wdot-ft_sec2']) > 0.1:
        raise UsageError(f'{what} (the trim did not converge): choose another --speed-kt or '
                         '--altitude-ft')
    h = 1e-4
    lo, hi = _fcs_probe(fdm, np.array([-h, h]))
    gain = (hi - lo) / (2 * h)
    if not abs(gain) > 1e-6:
        raise UsageError(f'{aircraft}: fcs/elevator-cmd-norm does not move the elevator at '
                         'trim; this testbed needs an aircraft whose FCS passes it')
    return TrimPoint(aircraft=aircraft, speed_kt=speed_kt, altitude_ft=altitude_ft,
                     vt_fps=vt, alpha_deg=fdm['aero/alpha-deg'],
                     theta_deg=fdm['attitude/theta-deg'], h_ft=fdm['position/h-sl-ft'],
                     elevator_deg=fdm['fcs/elevator-pos-deg'],
                     pitch_trim_norm=fdm['fcs/pitch-trim-cmd-norm'],
                     throttle=fdm['fcs/throttle-cmd-norm[0]'], elevator_gain_deg=gain)


def trim(aircraft: str, speed_kt: float | None = None, altitude_ft: float | None = None
         ) -> tuple[Any, TrimPoint]:
    """
    Trim a shipped aircraft in level flight (gamma 0, engines running, gear up).

    Parameters
    ----------
    aircraft : str
        A folder of JSBSim's ``aircraft/`` (e.g. ``c172p``, ``737``).
    speed_kt, altitude_ft : float, optional
        True airspeed and altitude; default :data:`DEFAULT_CONDITIONS`.

    Returns
    -------
    fdm : jsbsim.FGFDMExec
        Trimmed, time 0.
    point : TrimPoint

    Raises
    ------
    UsageError
        Unknown aircraft, a condition out of range or one JSBSim cannot trim (named), jsbsim
        missing.

    """
    check_aircraft(aircraft)
    speed_kt, altitude_ft = condition(aircraft, speed_kt, altitude_ft)
    fdm, _ = _new_fdm(aircraft)
    return fdm, _trim_fdm(fdm, aircraft, speed_kt, altitude_ft)


# ------------------------------------------------------------------------ linearise
@dataclass(frozen=True)
class Linearization:
    """
    The longitudinal model at a trim point.

    Attributes
    ----------
    point : TrimPoint
    A : ndarray (5, 5)
        States :data:`STATES` in ft/s, deg, deg, deg/s, ft.
    B : ndarray (5, 1)
        Per degree of elevator deflection.
    A_full, B_full : ndarray
        FGLinearization's matrices as JSBSim gives them (rad, per unit command).
    x_names, u_names : tuple of str
        FGLinearization's state and input names.

    """

    point: TrimPoint
    A: np.ndarray
    B: np.ndarray
    A_full: np.ndarray = field(repr=False)
    B_full: np.ndarray = field(repr=False)
    x_names: tuple[str, ...] = ()
    u_names: tuple[str, ...] = ()


def _deg_scaling() -> np.ndarray:
    """Return diag(1, d, d, d, 1), d = 180/pi: FGLinearization's rad states to degrees."""
    d = 180.0 / math.pi
    return np.diag([1.0, d, d, d, 1.0])


def linearize(aircraft: str, speed_kt: float | None = None, altitude_ft: float | None = None
              ) -> Linearization:
    """
    Trim and linearise with JSBSim's ``FGLinearization``; keep the longitudinal part.

    The 5 x 5 block of Vt, Alpha, Theta, Q, Alt is taken from the full state matrix (engine
    rpm and the lateral states are dropped: their columns in the longitudinal rows are zero
    or negligible at wings-level trim), angles are converted to degrees, and the DeCmd column
    (per unit of normalised command) is divided by the FCS gain at trim
    (:attr:`TrimPoint.elevator_gain_deg`) to be per degree of deflection.
    """
    jsbsim = _jsbsim()
    fdm, point = trim(aircraft, speed_kt, altitude_ft)
    with _quiet():
        lin = jsbsim.FGLinearization(fdm)
    A_full = np.array(lin.system_matrix, dtype=float)
    B_full = np.array(lin.input_matrix, dtype=float)
    x_names = tuple(lin.x_names)
    u_names = tuple(lin.u_names)
    try:
        idx = [x_names.index(n) for n in _JSB_STATES]
        de = u_names.index('DeCmd')
    except ValueError:  # pragma: no cover - another JSBSim version
        raise DataError(f'FGLinearization gave states {x_names} and inputs {u_names}; '
                        f'expected {_JSB_STATES} and DeCmd') from None
    T = _deg_scaling()
    A = T @ A_full[np.ix_(idx, idx)] @ np.linalg.inv(T)
    B = (T @ B_full[idx, de] / point.elevator_gain_deg).reshape(-1, 1)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise DataError(f'FGLinearization of {aircraft} gave non-finite matrices')
    for arr in (A, B, A_full, B_full):
        arr.setflags(write=False)
    return Linearization(point=point, A=A, B=B, A_full=A_full, B_full=B_full,
                         x_names=x_names, u_names=u_names)


def _sig(v: float, digits: int = 7) -> float:
    """Round to ``digits`` significant digits (the file stays readable; exact enough)."""
    return 0.0 if v == 0 or not math.isfinite(v) else float(f'{v:.{digits}g}')


def model_dict(lin: Linearization, observer: bool = True) -> dict:
    """
    Return the model file (a dict in the model-file schema) of a linearisation.

    The noise allowance is :data:`NOISE_SIGMAS` sensor sigmas; with ``observer`` the file
    carries a Kalman observer block with the sensor sigma of :data:`SENSOR_SIGMA` and
    ``process_noise: learn`` (``modelerr estimate`` learns the process noise from the
    training flights' innovations).
    """
    p = lin.point
    d = {
        'name': f'{p.aircraft}_longitudinal',
        'description': (f'JSBSim {p.aircraft}, level trim at {p.speed_kt:g} kt true '
                        f'({p.vt_fps:.2f} ft/s), {p.altitude_ft:g} ft; FGLinearization, '
                        'longitudinal'),
        'dt': DT,
        'time_domain': 'continuous',
        'states': list(STATES),
        'inputs': list(INPUTS),
        'outputs': list(OUTPUTS),
        'A': [[_sig(v) for v in row] for row in lin.A],
        'B': [[_sig(v) for v in row] for row in lin.B],
        'C': [[1 if s == o else 0 for s in STATES] for o in OUTPUTS],
        'uncertain': [{'name': n, 'matrix': m, 'row': r, 'col': c}
                      for n, m, r, c in UNCERTAIN],
        'noise': {o: _sig(NOISE_SIGMAS * SENSOR_SIGMA[o]) for o in OUTPUTS},
        'correction': {'enabled': True, 'g': 0.01, 'iterations': CORRECTION_ITERATIONS},
    }
    if observer:
        d['name'] += '_observer'
        d['observer'] = {'kind': 'kalman', 'sensor_noise': dict(SENSOR_SIGMA),
                         'process_noise': 'learn'}
    return d


def jsbsim_model(aircraft: str, speed_kt: float | None = None,
                 altitude_ft: float | None = None, observer: bool = True):
    """Return the :class:`~modelerr_ros.core.model.LinearModel` of :func:`model_dict`."""
    from ..core.model import model_from_dict

    lin = linearize(aircraft, speed_kt, altitude_ft)
    return model_from_dict(model_dict(lin, observer), source=f'jsbsim:{aircraft}')


def _row(values: Sequence[float]) -> str:
    return '[' + ', '.join(repr(v) if isinstance(v, float) else str(v) for v in values) + ']'


def model_yaml(lin: Linearization, command: str = '', observer: bool = True) -> str:
    """Return the model file's text, with a header saying how it was made."""
    d = model_dict(lin, observer)
    p = lin.point
    lines = [
        f'# JSBSim {p.aircraft} (jsbsim {_jsbsim().__version__}), trimmed in level flight at '
        f'{p.speed_kt:g} kt true, {p.altitude_ft:g} ft:',
        f'#   alpha {p.alpha_deg:.4f} deg, elevator {p.elevator_deg:.4f} deg '
        f'(pitch trim {p.pitch_trim_norm:.5f}), throttle {p.throttle:.4f}.',
        "# Linearised by JSBSim's FGLinearization; the longitudinal block, angles in degrees.",
        f'# Elevator: the DeCmd column divided by the FCS gain at trim, '
        f'{p.elevator_gain_deg:.5g} deg per unit fcs/elevator-cmd-norm',
        '# (measured by a +-1e-4 command step through the FCS).',
        '# All values are deviations from the trim point.',
    ]
    if command:
        lines.append(f'# Generated by: {command}')
    lines += [
        f'name: {d["name"]}',
        f'description: {d["description"]}',
        f'dt: {d["dt"]}                      # sampling period, s',
        'time_domain: continuous      # discretised by zero-order hold',
        'states: [Vt, alpha, theta, q, h]   # ft/s, deg, deg, deg/s, ft',
        'inputs: [elevator]                 # deg of deflection',
        'outputs: [theta, q, alpha]         # deg, deg/s, deg',
        'A:']
    lines += [f'- {_row(r)}' for r in d['A']]
    lines.append('B:')
    lines += [f'- {_row(r)}' for r in d['B']]
    lines.append('C:')
    lines += [f'- {_row(r)}' for r in d['C']]
    lines.append('uncertain:')
    lines += [f'- {{name: {u["name"]}, matrix: {u["matrix"]}, row: {u["row"]}, '
              f'col: {u["col"]}}}' for u in d['uncertain']]
    sig = ', '.join(f'{k} {v:g}' for k, v in SENSOR_SIGMA.items())
    lines.append(f'# noise allowance: {NOISE_SIGMAS:g} sigma of the sensor noise ({sig})')
    lines.append('noise: {' + ', '.join(f'{k}: {v!r}' for k, v in d['noise'].items()) + '}')
    lines.append('correction: {enabled: true, g: 0.01, iterations: '
                 f'{CORRECTION_ITERATIONS}}}')
    if observer:
        lines += [
            'observer:',
            '  kind: kalman',
            '  sensor_noise: {' + ', '.join(f'{k}: {v!r}' for k, v in SENSOR_SIGMA.items())
            + '}   # sigma per output',
            '  process_noise: learn   # learned by modelerr estimate from the training flights',
        ]
    return '\n'.join(lines) + '\n'


# ------------------------------------------------------------------------ damage
#: the kinds of damage :func:`simulate` can inject
DAMAGE_KINDS = ('elevator', 'pitch_damping')
MAX_FACTOR = 10.0
_DAMAGE = re.compile(r'^\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*([-+0-9.eE]+)\s*@\s*([-+0-9.eE]+)\s*$')


@dataclass(frozen=True)
class Damage:
    """
    ``kind`` multiplied by ``factor`` from time ``time`` (s) on.

    ``elevator``: the commanded elevator deflection (from trim) is scaled before the FCS (a
    loss of effectiveness: the record keeps the command). ``pitch_damping``: the aircraft's
    pitch-damping coefficient (``aero/coefficient/Cmq``) is multiplied by the factor.
    """

    kind: str
    factor: float
    time: float


def parse_damage(text: str) -> Damage:
    """Parse ``KIND=FACTOR@T`` (e.g. ``elevator=0.7@250``, ``pitch_damping=0.5@250``)."""
    mt = _DAMAGE.match(text)
    if not mt:
        raise UsageError(f'damage {text[:100]!r} must look like KIND=FACTOR@T, e.g. '
                         'elevator=0.7@250 (KIND one of ' + ', '.join(DAMAGE_KINDS) + ')')
    kind = mt.group(1)
    try:
        factor, t = float(mt.group(2)), float(mt.group(3))
    except ValueError:
        raise UsageError(f'damage {text[:100]!r}: FACTOR and T must be numbers, e.g. '
                         'elevator=0.7@250') from None
    if kind not in DAMAGE_KINDS:
        raise UsageError(f'damage {text[:100]!r}: {kind!r} is not a kind of damage; use one '
                         f'of {", ".join(DAMAGE_KINDS)}')
    if not (math.isfinite(factor) and 0.0 <= factor <= MAX_FACTOR) or \
            not (math.isfinite(t) and t >= 0):
        raise UsageError(f'damage {text[:100]!r}: FACTOR must be between 0 and '
                         f'{MAX_FACTOR:g}, T finite and >= 0 seconds')
    return Damage(kind, factor, t)


# ------------------------------------------------------------------------ simulate
def elevator_sequence(N: int, dt: float, rng: np.random.Generator,
                      amplitude: tuple[float, float] = MANEUVER_DEG) -> np.ndarray:
    """
    Flight-test elevator input (deg from trim): doublets and 3-2-1-1s with quiet gaps.

    The schedule of :func:`modelerr_ros.examples.f16.elevator_sequence` with amplitudes drawn
    from ``amplitude``.
    """
    from . import f16

    return f16.elevator_sequence(N, dt, rng, amplitude)


def random_term(N: int, dt: float, rng: np.random.Generator, sigma: float = RANDOM_DEG,
                tau: float = RANDOM_TAU) -> np.ndarray:
    """First-order low-passed Gaussian noise (deg), stationary with std ``sigma``."""
    a = math.exp(-dt / tau)
    w = rng.standard_normal(N) * sigma * math.sqrt(1.0 - a * a)
    out = np.empty(N)
    v = rng.standard_normal() * sigma
    for k in range(N):
        v = a * v + w[k] if k else v
        out[k] = v
    return out


#: the aircraft files' ``<input port=...>`` (JSBSim listens on a socket) and ``<output
#: type=...>`` (sockets, FlightGear links, CSV logs in the working folder): both with
#: attributes, unlike the FCS components' ``<input>PROPERTY</input>`` and ``<output>``
_IO = re.compile(r'<(input|output)\s[^>]*?/>|<(input|output)\s[^>]*>.*?</\2\s*>', re.S)


def _private_aircraft(aircraft: str, folder: Path) -> bool:
    """
    Copy the aircraft's folder under ``folder/aircraft`` for the testbed.

    In every XML file of the copy the ``<input port=...>`` and ``<output type=...>``
    elements are removed (the testbed opens no socket and writes no log), and the
    ``aero/coefficient/Cmq`` product is multiplied by :data:`DAMPING_PROPERTY` (declared 1.0).
    Returns whether the aircraft has that product.
    """
    src = jsbsim_root() / 'aircraft' / aircraft
    dst = folder / 'aircraft' / aircraft
    shutil.copytree(src, dst)
    for f in dst.rglob('*.xml'):
        raw = f.read_text(encoding='utf-8', errors='surrogateescape')
        clean = _IO.sub('', raw)
        if clean != raw:
            f.write_text(clean, encoding='utf-8', errors='surrogateescape')
    xml = dst / f'{aircraft}.xml'
    text = xml.read_text(encoding='utf-8', errors='surrogateescape')
    mt = re.search(r'<function\s+name="' + re.escape(_CMQ) + r'"\s*>(.*?)</function>', text,
                   re.S)
    if not mt or '<product>' not in mt.group(1):
        return False
    body = mt.group(1).replace('<product>', f'<product>\n<property>{DAMPING_PROPERTY}'
                               '</property>', 1)
    text = text[:mt.start(1)] + body + text[mt.end(1):]
    # declare the property (value 1) at the top of the aerodynamics section
    text, n = re.subn(r'(<aerodynamics[^>]*>)', r'\1\n<property value="1.0">'
                      + DAMPING_PROPERTY + '</property>', text, count=1)
    if n != 1:
        return False
    xml.write_text(text, encoding='utf-8', errors='surrogateescape')
    return True


_PROPS = ('velocities/vt-fps', 'aero/alpha-deg', 'attitude/theta-deg', 'velocities/q-rad_sec',
          'position/h-sl-ft', 'fcs/elevator-pos-deg', 'atmosphere/turb-north-fps',
          'atmosphere/turb-east-fps', 'atmosphere/turb-down-fps')


def _flight_samples(turbulence: str, duration: float, damage: Sequence[Damage]) -> int:
    """Check the turbulence, the duration and the damage; return the flight's samples."""
    if turbulence not in TURBULENCE:
        raise UsageError(f'turbulence {str(turbulence)[:40]!r} is unknown: use '
                         f'{"|".join(TURBULENCE)}')
    if not (math.isfinite(duration) and duration > 0):
        raise UsageError(f'duration {duration!r} must be > 0 seconds')
    N = int(round(duration / DT)) + 1
    end = (N - 1) * DT
    for d in damage:
        if d.kind not in DAMAGE_KINDS:
            raise UsageError(f'damage kind {d.kind!r} is unknown: use one of '
                             f'{", ".join(DAMAGE_KINDS)}')
        if d.time >= end:
            raise UsageError(f'damage {d.kind}={d.factor:g}@{d.time:g}: the time is past the '
                             f"flight's end ({end:g} s); give T below the duration")
    return N


def _damage_factors(damage: Sequence[Damage], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the elevator effectiveness and the pitch damping factor at each time ``t``."""
    elev_fac = np.ones(t.size)
    damp_fac = np.ones(t.size)
    for d in damage:
        fac = elev_fac if d.kind == 'elevator' else damp_fac
        fac[t >= d.time - 1e-9] *= d.factor
    return elev_fac, damp_fac


def _trimmed_fdm(aircraft: str, speed_kt: float, altitude_ft: float, damp_fac: np.ndarray
                 ) -> tuple[Any, bool, TrimPoint]:
    """Return a new FDM trimmed (fuel frozen), whether it has the pitch damping, the trim."""
    fdm, has_cmq = _new_fdm(aircraft)
    if not has_cmq and np.any(damp_fac != 1.0):
        raise UsageError(f'{aircraft} has no {_CMQ} product function: pitch_damping '
                         'damage cannot be injected into it')
    fdm['propulsion/fuel_freeze'] = 1
    return fdm, has_cmq, _trim_fdm(fdm, aircraft, speed_kt, altitude_ft)


def _elevator_map(fdm: Any, aircraft: str, point: TrimPoint) -> tuple[np.ndarray, np.ndarray]:
    """Return the FCS map from command to deflection (to command a deflection in degrees)."""
    grid = np.linspace(-1.0, 1.0, 401) - point.pitch_trim_norm
    pos = _fcs_probe(fdm, grid)
    keep = np.concatenate([[True], np.diff(pos) > 1e-9])
    grid, pos = grid[keep], pos[keep]
    if not np.all(np.diff(pos) > 0):  # pragma: no cover - a decreasing FCS map
        raise DataError(f'{aircraft}: the elevator deflection does not increase with '
                        'fcs/elevator-cmd-norm')
    return grid, pos


def _set_turbulence(fdm: Any, turbulence: str, jsb_seed: int) -> None:
    """Seed JSBSim and set its milspec Dryden turbulence (or none)."""
    sev, w20 = TURBULENCE[turbulence]
    fdm['simulation/randomseed'] = jsb_seed
    if sev:
        fdm['atmosphere/turb-type'] = 3
        fdm['atmosphere/turbulence/milspec/severity'] = sev
        fdm['atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps'] = w20
    else:
        fdm['atmosphere/turb-type'] = 0


def _fly(fdm: Any, commands: tuple[np.ndarray, np.ndarray | None],
         fcs: tuple[np.ndarray, np.ndarray], N: int,
         progress: Callable[[int, int], None] | None) -> np.ndarray:
    """
    Fly ``N`` samples; return the properties :data:`_PROPS` read at each one.

    ``commands``: the elevator deflection (deg) and the pitch damping factor (None: not
    set) per sample; ``fcs``: the deflections and the commands of :func:`_elevator_map`.
    """
    target, damping = commands
    pos, grid = fcs
    steps = int(round(DT * RATE_HZ))
    raw = np.empty((N, len(_PROPS)))
    get = fdm.get_property_value
    set_ = fdm.set_property_value
    for k in range(N):
        raw[k] = [get(p) for p in _PROPS]
        if k == N - 1:
            break
        set_('fcs/elevator-cmd-norm', float(np.interp(target[k], pos, grid)))
        if damping is not None:
            set_(DAMPING_PROPERTY, float(damping[k]))
        for _ in range(steps):
            fdm.run()
        if progress is not None and (k % 500 == 0):
            progress(k + 1, N)
    if progress is not None:
        progress(N, N)
    return raw


def _measured(y_clean: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """Return the outputs measured: with :data:`SENSOR_SIGMA` noise from ``rng`` (None: none)."""
    y = y_clean.copy()
    if rng is not None:
        sigma = np.array([SENSOR_SIGMA[o] for o in OUTPUTS])
        y = y + rng.standard_normal(y.shape) * sigma[None, :]
    return y


def _read_only_record(t: np.ndarray, u: np.ndarray, y: np.ndarray, name: str) -> Record:
    """Return the flight's record, its arrays read-only."""
    for arr in (t, y):
        arr.setflags(write=False)
    U = u.reshape(-1, 1)
    U.setflags(write=False)
    return Record(time=t, u=U, y=y, name=name)


def _trim_states(raw: np.ndarray, point: TrimPoint) -> np.ndarray:
    """Return the states (:data:`STATES`) from trim of the properties read in flight."""
    trim_vals = np.array([point.vt_fps, point.alpha_deg, point.theta_deg, 0.0, point.h_ft,
                          point.elevator_deg])
    x = raw[:, :5] - trim_vals[:5]
    x[:, 3] = np.degrees(raw[:, 3])
    x[:, 1] = raw[:, 1] - point.alpha_deg
    return x


def simulate(aircraft: str = 'c172p', speed_kt: float | None = None,
             altitude_ft: float | None = None, duration: float = 500.0, seed: int = 0,
             turbulence: str = 'none', damage: Sequence[Damage] = (), noise: bool = True,
             progress: Callable[[int, int], None] | None = None
             ) -> tuple[Record, dict[str, Any]]:
    """
    Fly one flight of a JSBSim aircraft from trim.

    Parameters
    ----------
    aircraft : str
        A shipped aircraft (``c172p``, ``737``, ...).
    speed_kt, altitude_ft : float, optional
        Trim condition; default :data:`DEFAULT_CONDITIONS`.
    duration : float
        Seconds; samples every :data:`DT` s from 0 to ``duration``.
    seed : int
        Seeds the maneuvers, the random elevator term, the sensor noise and JSBSim's
        turbulence (``simulation/randomseed``).
    turbulence : {'none', 'light', 'moderate'}
        JSBSim milspec Dryden turbulence (``atmosphere/turb-type`` 3) of severity 2 or 4.
    damage : sequence of Damage
        From :func:`parse_damage`; each time must be before ``duration``.
    noise : bool
        Add Gaussian sensor noise of :data:`SENSOR_SIGMA` to the outputs.
    progress : callable, optional
        Called as ``progress(samples_done, samples)``.

    Returns
    -------
    record : Record
        ``u`` the commanded elevator deflection from trim (deg), ``y`` theta (deg), q (deg/s),
        alpha (deg) from trim, measured (with noise if ``noise``).
    truth : dict
        ``'x'`` (N, 5) states from trim (:data:`STATES`), ``'y_clean'`` (N, 3),
        ``'elevator_deg'`` (N,) the actual deflection from trim, ``'gust'`` (N, 3)
        turbulence velocity north, east, down (ft/s), ``'gust_sigma'`` (3,) its standard
        deviation, ``'trim'`` the TrimPoint, ``'seconds'`` the wall time.

    Raises
    ------
    UsageError
        Bad aircraft, condition, turbulence or damage (e.g. a time past the flight's end),
        an untrimmable condition, jsbsim missing.
    DataError
        The flight left the numbers (the aircraft departed).

    """
    import time as _time

    t_start = _time.perf_counter()
    check_aircraft(aircraft)
    speed_kt, altitude_ft = condition(aircraft, speed_kt, altitude_ft)
    N = _flight_samples(turbulence, duration, damage)
    seeds = np.random.SeedSequence(int(seed)).spawn(3)
    rng_u, rng_n = np.random.default_rng(seeds[0]), np.random.default_rng(seeds[1])
    jsb_seed = int(seeds[2].generate_state(1)[0] % (2 ** 31 - 1))
    u = elevator_sequence(N, DT, rng_u) + random_term(N, DT, rng_u)
    t = np.arange(N) * DT
    elev_fac, damp_fac = _damage_factors(damage, t)
    fdm, has_cmq, point = _trimmed_fdm(aircraft, speed_kt, altitude_ft, damp_fac)
    grid, pos = _elevator_map(fdm, aircraft, point)
    _set_turbulence(fdm, turbulence, jsb_seed)
    commands = (point.elevator_deg + elev_fac * u, damp_fac if has_cmq else None)
    raw = _fly(fdm, commands, (pos, grid), N, progress)
    x = _trim_states(raw, point)
    if not np.all(np.isfinite(raw)) or np.max(np.abs(x[:, 1])) > 30.0:
        raise DataError(f'the {aircraft} flight departed (alpha beyond 30 deg from trim or '
                        'non-finite values): use milder damage or inputs')
    y_clean = x[:, [2, 3, 1]]
    y = _measured(y_clean, rng_n if noise else None)
    gust = raw[:, 6:9]
    rec = _read_only_record(t, u, y, f'jsbsim_{aircraft}_seed{seed}_{turbulence}')
    truth = {'x': x, 'y_clean': y_clean, 'elevator_deg': raw[:, 5] - point.elevator_deg,
             'gust': gust, 'gust_sigma': gust.std(axis=0), 'trim': point,
             'seconds': _time.perf_counter() - t_start}
    return rec, truth


def record_columns() -> tuple[str, ...]:
    """Return the CSV columns of a flight: time, the input, the outputs."""
    return ('time',) + INPUTS + OUTPUTS


def write_flight_csv(path: str | Path, rec: Record) -> None:
    """Write a flight in the CSV format ``modelerr simulate`` writes."""
    from ..core.records import write_csv

    write_csv(path, record_columns(), np.column_stack([rec.time, rec.u, rec.y]))
