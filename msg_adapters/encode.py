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
Estimate, model, intervals and alarm state as standard ROS messages (and back).

The layouts are the topic contract documented in the README:

* tolerances: std_msgs/Float64MultiArray, ``dim[0]`` = entries (label: the entry names,
  comma-separated), ``dim[1]`` = ``nominal,correction,tolerance``; ``data[3 q + j]``.
* model matrices: std_msgs/Float64MultiArray per matrix, ``dim[0]`` rows, ``dim[1]`` columns,
  labels carry the row and column names (``'rows:Vt,alpha,...'``); row-major data.
* estimate: std_msgs/String holding the estimate JSON (the ``modelerr estimate`` file).
* intervals: sensor_msgs/JointState stamped with the sample's instant; ``name`` =
  ``<output>.lower``, ``<output>.nominal``, ``<output>.upper``, ``<output>.measured`` for each
  output in model order, values in ``position`` (NaN for a missing measurement).
"""

from __future__ import annotations

import json
from typing import Sequence

from modelerr_ros.core.errors import EstimateError
from modelerr_ros.core.estimate import Estimate
from modelerr_ros.core.fileio import DuplicateKeyError, MAX_TEXT_BYTES, unique_pairs
import numpy as np
import numpy.typing as npt

from .fields import set_stamp

INTERVAL_FIELDS = ('lower', 'nominal', 'upper', 'measured')
TOLERANCE_FIELDS = ('nominal', 'correction', 'tolerance')


def _array(data: npt.ArrayLike, labels: Sequence[str]):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    a = np.asarray(data, dtype=float)
    msg = Float64MultiArray()
    dims = []
    for k, (size, label) in enumerate(zip(a.shape, labels)):
        dims.append(MultiArrayDimension(label=label, size=int(size),
                                        stride=int(np.prod(a.shape[k:]))))
    msg.layout.dim = dims
    msg.data = a.reshape(-1).tolist()
    return msg


def tolerances_msg(est: Estimate):
    """Encode the per-entry nominal, correction and tolerance as a Float64MultiArray."""
    rows = [[p.nominal, p.correction, p.tolerance] for p in est.parameters]
    names = ','.join(p.name for p in est.parameters)
    return _array(np.array(rows).reshape(len(rows), 3),
                  [f'entries:{names}', 'fields:' + ','.join(TOLERANCE_FIELDS)])


def decode_tolerances(msg) -> dict[str, tuple[float, float, float]]:
    """Invert :func:`tolerances_msg`: name -> (nominal, correction, tolerance)."""
    names = msg.layout.dim[0].label.split(':', 1)[1].split(',')
    data = np.asarray(msg.data, dtype=float).reshape(len(names), 3)
    return {n: tuple(float(v) for v in row) for n, row in zip(names, data)}


def model_msgs(est: Estimate) -> dict[str, object]:
    """Encode the corrected model's A, B, C, D as Float64MultiArray messages with names."""
    m = est.model
    names = {'A': (m.states, m.states), 'B': (m.states, m.inputs), 'C': (m.outputs, m.states),
             'D': (m.outputs, m.inputs)}
    return {k: _array(m.matrix(k), [f'rows:{",".join(rn)}', f'cols:{",".join(cn)}'])
            for k, (rn, cn) in names.items()}


def estimate_msg(est: Estimate):
    """Encode the whole estimate as JSON in a std_msgs/String."""
    from std_msgs.msg import String

    return String(data=json.dumps(est.to_dict(), allow_nan=False))


def decode_estimate(msg, source: str = 'estimate topic') -> Estimate:
    """
    Invert :func:`estimate_msg`, with the checks an estimate file gets.

    Raises
    ------
    EstimateError
        Text over ``MAX_TEXT_BYTES``, not JSON (NaN and Infinity are not JSON), nested too
        deeply, a key twice in one object, not an object, or an estimate
        :meth:`Estimate.from_dict` rejects (NaN or negative noise or tolerances, a window <= 0
        or too large, a malformed model).

    """
    text = msg.data
    if len(text) > MAX_TEXT_BYTES:
        raise EstimateError(f'{source}: {len(text)} characters, more than {MAX_TEXT_BYTES}')

    def constant(name: str) -> None:
        raise ValueError(f'{name} is not a number JSON allows')
    try:
        d = json.loads(text, parse_constant=constant, object_pairs_hook=unique_pairs)
    except DuplicateKeyError as exc:
        raise EstimateError(f'{source}: {exc}') from None
    except (ValueError, RecursionError) as exc:
        why = 'nested too deeply' if isinstance(exc, RecursionError) else str(exc)[:100]
        raise EstimateError(f'{source}: not valid JSON ({why})') from None
    if not isinstance(d, dict):
        raise EstimateError(f'{source}: not a JSON object')
    return Estimate.from_dict(d, source=source)


def interval_names(outputs: Sequence[str]) -> list[str]:
    """Return the ``name`` list of an intervals message."""
    return [f'{o}.{f}' for o in outputs for f in INTERVAL_FIELDS]


def intervals_msg(stamp_ns: int, names: Sequence[str], lower: np.ndarray, nominal: np.ndarray,
                  upper: np.ndarray, measured: np.ndarray):
    """Encode one sample's intervals as a stamped sensor_msgs/JointState."""
    from sensor_msgs.msg import JointState

    msg = JointState()
    set_stamp(msg, stamp_ns)
    msg.name = list(names)
    msg.position = np.column_stack([lower, nominal, upper, measured]).reshape(-1).tolist()
    return msg


def decode_intervals(msg) -> dict[str, np.ndarray]:
    """Invert :func:`intervals_msg`: field -> array (m,) in output order."""
    pos = np.asarray(msg.position, dtype=float).reshape(-1, len(INTERVAL_FIELDS))
    return {f: pos[:, k] for k, f in enumerate(INTERVAL_FIELDS)}


def diagnostic_status(name: str, level: int, message: str, values: dict[str, object],
                      hardware_id: str = 'modelerr_ros'):
    """Build a diagnostic_msgs/DiagnosticStatus with key/value strings."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    st = DiagnosticStatus()
    st.level = bytes([int(level)])
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    return st


def diagnostic_array(stamp_ns: int, statuses: Sequence[object]):
    """Build a stamped diagnostic_msgs/DiagnosticArray of ``statuses``."""
    from diagnostic_msgs.msg import DiagnosticArray

    msg = DiagnosticArray()
    set_stamp(msg, stamp_ns)
    msg.status = list(statuses)
    return msg
