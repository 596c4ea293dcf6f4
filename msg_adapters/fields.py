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
Field paths into ROS messages: message -> float, and float -> message (for players, bags).

A signal is ``(topic, type, field, scale)``. The field path is attribute names separated by
dots, each optionally indexed: ``angular_velocity.y``, ``data[0]``, ``position[elevator]`` (by
name: the message's ``name`` sequence gives the index, as in sensor_msgs/JointState),
``pose.orientation.pitch`` (``roll``, ``pitch`` or ``yaw`` of a geometry_msgs/Quaternion,
aerospace Z-Y-X convention). The value is ``scale * field``.

Only attribute access is used, so the same paths work on messages from rclpy subscriptions and
on messages deserialized from bags.
"""

from __future__ import annotations

from dataclasses import dataclass
import importlib
import importlib.util
import math
from operator import attrgetter
from pathlib import Path
import re
from typing import Any, Callable

from modelerr_ros.core.errors import UsageError

NUMERIC = {'double', 'float', 'int8', 'uint8', 'int16', 'uint16', 'int32', 'uint32', 'int64',
           'uint64', 'octet', 'boolean', 'byte', 'char'}
EULER = ('roll', 'pitch', 'yaw')
QUATERNION = 'geometry_msgs/Quaternion'
SUPPORTED = ('std_msgs/msg/Float64', 'std_msgs/msg/Float32', 'std_msgs/msg/Float64MultiArray',
             'geometry_msgs/msg/Vector3Stamped', 'geometry_msgs/msg/TwistStamped',
             'geometry_msgs/msg/PointStamped', 'geometry_msgs/msg/PoseStamped',
             'geometry_msgs/msg/QuaternionStamped', 'sensor_msgs/msg/Imu',
             'sensor_msgs/msg/JointState')
_TYPE = re.compile(r'^[a-z][a-z0-9_]*/msg/[A-Z][A-Za-z0-9]*$')
_PACKAGE = re.compile(r'^[a-z][a-z0-9_]*$')
_TOKEN = re.compile(r'^([A-Za-z_][A-Za-z0-9_]*)(?:\[([^\]]+)\])?$')


def import_type(type_name: str) -> type:
    """Import the rclpy message class for ``'pkg/msg/Type'`` (or ``'pkg/Type'``)."""
    text = str(type_name).strip()
    shown = repr(text if len(text) <= 120 else text[:100] + '...')
    parts = text.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if not _TYPE.match('/'.join(parts)):
        raise UsageError(f'message type {shown} is not of the form pkg/msg/Type, e.g. '
                         'sensor_msgs/msg/Imu')
    if not is_interface_package(parts[0]):
        raise UsageError(f'message type {shown}: {parts[0]!r} is not an installed ROS interface '
                         f'package (no generated msg module); supported types: '
                         f'{", ".join(SUPPORTED)}')
    try:
        module = importlib.import_module(f'{parts[0]}.msg')
        cls = getattr(module, parts[2])
    except (ImportError, AttributeError):
        raise UsageError(f'message type {shown} is not installed; supported types: '
                         f'{", ".join(SUPPORTED)}') from None
    if not (isinstance(cls, type) and hasattr(cls, 'get_fields_and_field_types')):
        raise UsageError(f'message type {shown} is not a ROS message class')
    return cls


def is_interface_package(pkg: str) -> bool:
    """
    Tell whether ``pkg`` is an installed ROS interface package, found without importing it.

    Such a package is a folder with a ``msg`` subpackage and the rosidl type-support libraries
    (``<pkg>_s__rosidl_typesupport_c...``) that rosidl generates beside it; any other module
    named in a bag or a params file is never imported.
    """
    if not _PACKAGE.match(pkg):
        return False
    try:
        spec = importlib.util.find_spec(pkg)
    except (ImportError, ValueError):
        return False
    if spec is None or not spec.submodule_search_locations:
        return False

    for loc in spec.submodule_search_locations:
        base = Path(loc)
        if ((base / 'msg' / '__init__.py').is_file()
                and any(base.glob(f'{pkg}_s__rosidl_typesupport_c*'))):
            return True
    return False


def type_name(cls: type) -> str:
    """Return the ``'pkg/msg/Type'`` of an rclpy message class."""
    return f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'


def has_header(cls: type) -> bool:
    """Tell whether the type has a ``header`` (std_msgs/Header) field."""
    return cls.get_fields_and_field_types().get('header') == 'std_msgs/Header'


QUATERNION_NORM_TOL = 1e-3


def quaternion_euler(q: Any, which: str) -> float:
    """
    Return the roll, pitch or yaw (rad, Z-Y-X) of a quaternion with fields x, y, z, w.

    A quaternion with a non-finite component or whose norm is not 1 within
    ``QUATERNION_NORM_TOL`` (e.g. an all-zero orientation an IMU sends when it has none) gives
    NaN, which the sampler rejects and counts as ``non_finite``: no angle is made up for it.
    """
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOL:   # also False for NaN and inf
        return math.nan
    if which == 'pitch':
        s = 2.0 * (w * y - z * x)
        return math.asin(max(-1.0, min(1.0, s)))
    if which == 'roll':
        return math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def euler_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Return the quaternion (x, y, z, w) of Z-Y-X Euler angles (rad)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _nested_class(field_type: str) -> type | None:
    """Return the class of a nested message field type like ``geometry_msgs/Vector3``."""
    if '/' not in field_type or field_type.startswith('sequence<'):
        return None
    pkg, name = field_type.split('/')[0], field_type.split('/')[-1]
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def _element(field_type: str) -> str | None:
    """Return the element type of ``sequence<T>``, ``sequence<T, N>`` or ``T[N]``, else None."""
    m = re.match(r'^sequence<([^,>]+)(?:,\s*\d+)?>$', field_type)
    if m:
        return m.group(1)
    m = re.match(r'^(.+)\[\d+\]$', field_type)
    return m.group(1) if m else None


@dataclass(frozen=True)
class FieldPath:
    """
    A validated field path: steps of ``(kind, arg)``.

    ``kind`` is ``attr``, ``index``, ``key`` or ``euler``.
    """

    text: str
    steps: tuple[tuple[str, Any], ...]

    @classmethod
    def parse(cls, text: str, msg_type: type, signal: str = '') -> 'FieldPath':
        """
        Parse ``text`` and check it against ``msg_type``'s fields.

        Raises
        ------
        UsageError
            A field that does not exist (names the type and its fields), an index on a
            non-sequence, a by-name index where the message has no ``name`` list, or a path
            that does not end at a number.

        """
        who = f'signal {signal!r}: ' if signal else ''
        tname = type_name(msg_type)
        if not text or not text.strip():
            raise UsageError(f'{who}empty field path for {tname}')
        steps: list[tuple[str, Any]] = []
        current: type | None = msg_type
        ftype = ''
        parts = text.strip().split('.')
        for i, part in enumerate(parts):
            m = _TOKEN.match(part)
            if not m:
                raise UsageError(f'{who}field path {text!r}: {part!r} is not a field name '
                                 'with an optional [index]')
            name, index = m.group(1), m.group(2)
            if current is None:
                raise UsageError(f'{who}field path {text!r}: {".".join(parts[:i])!r} is a '
                                 f'number ({ftype}) in {tname}, it has no field {name!r}')
            if name in EULER and type_name(current) == 'geometry_msgs/msg/Quaternion':
                if index is not None or i != len(parts) - 1:
                    raise UsageError(f'{who}field path {text!r}: {name} must be the last step')
                steps.append(('euler', name))
                ftype = 'double'
                current = None
                break
            fields = current.get_fields_and_field_types()
            if name not in fields:
                extra = (', or roll/pitch/yaw' if type_name(current)
                         == 'geometry_msgs/msg/Quaternion' else '')
                raise UsageError(
                    f'{who}field {name!r} does not exist in {type_name(current)} (path '
                    f'{text!r} on {tname}); its fields are: {", ".join(fields)}{extra}')
            steps.append(('attr', name))
            ftype = fields[name]
            owner = current
            if index is not None:
                elem = _element(ftype)
                if elem is None:
                    raise UsageError(f'{who}field path {text!r}: {name!r} in '
                                     f'{type_name(owner)} is {ftype}, not a sequence; drop '
                                     f'[{index}]')
                if re.fullmatch(r'\d+', index):
                    steps.append(('index', int(index)))
                else:
                    if owner.get_fields_and_field_types().get('name') != 'sequence<string>':
                        raise UsageError(f'{who}field path {text!r}: [{index}] indexes by name '
                                         f'but {type_name(owner)} has no name list; use a '
                                         'number')
                    steps.append(('key', index))
                ftype = elem
            current = _nested_class(ftype)
        if current is not None or ftype not in NUMERIC:
            raise UsageError(f'{who}field path {text!r} on {tname} ends at {ftype}, not a '
                             'number; go on to one of its fields'
                             + (f': {", ".join(current.get_fields_and_field_types())}'
                                if current is not None else ''))
        return cls(text=text.strip(), steps=tuple(steps))

    def extract(self, msg: Any) -> float | None:
        """Return the field's value, or None when an index or name is not in this message."""
        obj = msg
        parent = None
        for kind, arg in self.steps:
            if kind == 'attr':
                parent, obj = obj, getattr(obj, arg)
            elif kind == 'index':
                if arg >= len(obj):
                    return None
                obj = obj[arg]
            elif kind == 'key':
                names = list(parent.name)
                if arg not in names:
                    return None
                i = names.index(arg)
                if i >= len(obj):
                    return None
                obj = obj[i]
            else:
                return quaternion_euler(obj, arg)
        return float(obj)

    def compiled(self) -> Callable[[Any], float | None]:
        """
        Return a function equal to :meth:`extract`, with the steps resolved once.

        Runs of attribute steps become one :func:`operator.attrgetter`; the checks (an index
        past the end, a name not in the message's list) and the values are those of
        :meth:`extract`, so a bag read with it gives the same floats bit for bit.
        """
        ops: list[tuple[str, Any]] = []
        for kind, arg in self.steps:
            if kind == 'attr' and ops and ops[-1][0] == 'attrs':
                ops[-1] = ('attrs', ops[-1][1] + (arg,))
            else:
                ops.append(('attrs', (arg,)) if kind == 'attr' else (kind, arg))
        if len(ops) == 1 and ops[0][0] == 'attrs':
            get = attrgetter('.'.join(ops[0][1]))

            def plain(msg: Any) -> float | None:
                return float(get(msg))
            return plain
        if len(ops) == 2 and ops[0][0] == 'attrs' and ops[1][0] == 'euler':
            get, which = attrgetter('.'.join(ops[0][1])), ops[1][1]

            def euler(msg: Any) -> float | None:
                return quaternion_euler(get(msg), which)
            return euler
        return self.extract

    def assign(self, msg: Any, value: float) -> None:
        """
        Set the field to ``value``.

        Sequences grow, a by-name index appends its name; an Euler angle sets the quaternion
        with the other two angles zero.
        """
        steps = self.steps
        obj = msg
        for depth, (kind, arg) in enumerate(steps):
            last = depth == len(steps) - 1
            nxt = steps[depth + 1] if not last else None
            if kind == 'attr':
                if nxt is not None and nxt[0] in ('index', 'key'):
                    seq = list(getattr(obj, arg))
                    if nxt[0] == 'index':
                        i = nxt[1]
                    else:
                        names = list(obj.name)
                        if nxt[1] not in names:
                            names.append(nxt[1])
                            obj.name = names
                        i = names.index(nxt[1])
                    seq.extend([0.0] * (i + 1 - len(seq)))
                    seq[i] = float(value)
                    setattr(obj, arg, seq)
                    return
                if last:
                    cur = getattr(obj, arg)
                    setattr(obj, arg, type(cur)(value) if isinstance(cur, (int, bool))
                            else float(value))
                    return
                if nxt[0] == 'euler':
                    q = getattr(obj, arg)
                    ang = {'roll': 0.0, 'pitch': 0.0, 'yaw': 0.0, nxt[1]: float(value)}
                    q.x, q.y, q.z, q.w = euler_quaternion(ang['roll'], ang['pitch'], ang['yaw'])
                    return
                obj = getattr(obj, arg)


@dataclass(frozen=True)
class Signal:
    """
    One model input or output read from a topic.

    Attributes
    ----------
    name : str
        The model's input or output name.
    topic : str
    type : str
        ``'pkg/msg/Type'``.
    field : str
        Field path (see the module docstring).
    scale : float
        Multiplies the field (e.g. 57.29577951308232 for rad to deg).

    """

    name: str
    topic: str
    # annotation only: binds no class attribute, so nothing shadows the builtin; the field
    # mirrors the signals.<name>.type parameter that users write
    type: str  # noqa: A003
    field: str
    scale: float = 1.0

    def bind(self) -> 'BoundSignal':
        """Import the type and validate the path (startup errors name type and fields)."""
        if not self.topic:
            raise UsageError(f'signal {self.name!r}: no topic given (signals.{self.name}.topic)')
        if not (math.isfinite(self.scale) and self.scale != 0):
            raise UsageError(f'signal {self.name!r}: scale {self.scale} must be a non-zero '
                             'number')
        cls = import_type(self.type)
        return BoundSignal(self, cls, FieldPath.parse(self.field, cls, self.name),
                           has_header(cls))


@dataclass(frozen=True)
class BoundSignal:
    """A signal with its message class and parsed path."""

    spec: Signal
    cls: type
    path: FieldPath
    stamped: bool

    def value(self, msg: Any) -> float | None:
        """Return ``scale * field`` of ``msg`` (None when the field is absent in this message)."""
        v = self.path.extract(msg)
        return None if v is None else self.spec.scale * v

    def value_function(self) -> Callable[[Any], float | None]:
        """Return a function equal to :meth:`value`, the field path resolved once."""
        get, scale = self.path.compiled(), self.spec.scale

        def value(msg: Any) -> float | None:
            v = get(msg)
            return None if v is None else scale * v
        return value

    def put(self, msg: Any, value: float) -> None:
        """Write ``value`` (in model units) into ``msg``."""
        self.path.assign(msg, value / self.spec.scale)


def stamp_ns(msg: Any) -> int | None:
    """
    Return ``header.stamp`` in nanoseconds, or None for a type without a header.

    A stamp whose ``nanosec`` is 1e9 or more (not a time: it overflows into the next second)
    is returned as -1, which the readers reject as having no valid stamp.
    """
    header = getattr(msg, 'header', None)
    if header is None:
        return None
    return join_stamp(header.stamp.sec, header.stamp.nanosec)


def join_stamp(sec: Any, nanosec: Any) -> int:
    """Return ``sec`` and ``nanosec`` in nanoseconds; -1 for a nanosec outside [0, 1e9)."""
    ns = int(nanosec)
    if not 0 <= ns < 1_000_000_000:
        return -1
    return int(sec) * 1_000_000_000 + ns


def set_stamp(msg: Any, ns: int) -> None:
    """Set ``header.stamp`` (when the type has a header)."""
    header = getattr(msg, 'header', None)
    if header is not None:
        header.stamp.sec, header.stamp.nanosec = divmod(int(ns), 1_000_000_000)
