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
Which topic and field is which model input and output, read from the nodes' params file.

The nodes declare ``signals.<name>.topic``, ``.type``, ``.field`` and ``.scale`` for every
model input and output, and ``sampling.tolerance_s``, ``sampling.mode``, ``sampling.max_gap_s``
and ``sampling.wait_s``.
The CLI and the bag tools read the same file with :func:`load_params_file`, so offline and live
use one configuration.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
import re
import sys
from typing import Any, Mapping

from msg_adapters.fields import Signal

from .core.errors import UsageError
from .core.fileio import load_yaml, number_hint, read_text, short
from .core.model import LinearModel
from .core.sampler import SamplerSettings

SIGNAL_KEYS = ('topic', 'type', 'field', 'scale')


PACKAGE = 'modelerr_ros'
PACKAGE_URL = 'package://'


def share_dirs(package: str = PACKAGE) -> list[Path]:
    """
    Return where a package's shared files may be, most specific first.

    For this package: the source tree (a checkout or an editable install), then the install
    prefix the package itself was installed under (``<prefix>/share/modelerr_ros``: a wheel, a
    ``pip install --user``, a colcon install space), then ``sys.prefix``; for every package the
    ``share/<package>`` of each ``AMENT_PREFIX_PATH`` entry (a sourced ROS 2 workspace).
    """
    dirs: list[Path] = []
    if package == PACKAGE:
        here = Path(__file__).resolve()
        if (here.parents[1] / 'package.xml').is_file():
            dirs.append(here.parents[1])
        if len(here.parents) > 4:   # <prefix>/lib/pythonX.Y/site-packages/modelerr_ros/
            dirs.append(here.parents[4] / 'share' / package)
        dirs.append(Path(sys.prefix) / 'share' / package)
    for entry in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if entry:
            dirs.append(Path(entry) / 'share' / package)
    return list(dict.fromkeys(dirs))


def needs_signals(bag: str) -> str:
    """Return the message for a bag read without ``--signals``, naming the shipped files."""
    return (f'{bag} is a bag: pass --signals PARAMS.yaml to say which topic is which signal '
            '(shipped: config/signals.yaml for the F-16 models, config/jsbsim_signals.yaml '
            'for the JSBSim ones, whose models are in degrees)')


def shipped_config(name: str) -> Path:
    """Find a file of the package's ``config/`` (source tree or ``share/modelerr_ros/config``)."""
    candidates = [d / 'config' / name for d in share_dirs()]
    for c in candidates:
        if c.exists():
            return c
    raise UsageError(f'the shipped {name} was not found (looked in '
                     f'{", ".join(str(c.parent) for c in candidates)}); pass --signals')


def resolve_package_path(value: str) -> str:
    """
    Return a file name with a ``package://<package>/<path>`` prefix resolved.

    ``package://modelerr_ros/config/f16_observer.yaml`` names a file the package ships,
    wherever it is installed (see :func:`share_dirs`); any other value is returned as it is.
    A shipped name that is not found is a :class:`UsageError` saying where it was looked for.
    """
    if not value.startswith(PACKAGE_URL):
        return value
    package, _, rel = value[len(PACKAGE_URL):].partition('/')
    if not package or not rel:
        raise UsageError(f'{value!r} is not a package file name: use '
                         f'{PACKAGE_URL}<package>/<path>, e.g. '
                         f'{PACKAGE_URL}{PACKAGE}/config/f16_observer.yaml')
    if ('..' in Path(rel).parts or Path(rel).is_absolute()
            or not re.fullmatch(r'[A-Za-z0-9_]+', package)):
        raise UsageError(f'{value!r} leaves the package folder (..): name a file under '
                         f'{PACKAGE_URL}{package}/, e.g. {PACKAGE_URL}{PACKAGE}/config/'
                         'f16_observer.yaml, or give the path itself')
    dirs = share_dirs(package)
    for d in dirs:
        if (d / rel).is_file():
            return str(d / rel)
    where = ', '.join(str(d) for d in dirs) or 'nowhere: AMENT_PREFIX_PATH is not set'
    raise UsageError(f"{value!r} was not found (looked in {where}); give the file's path")


def _flatten(d: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f'{prefix}{k}'
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + '.'))
        else:
            out[key] = v
    return out


def load_params_file(path: str | Path, node: str | None = None) -> dict[str, Any]:
    """
    Flattened ``ros__parameters`` of a ROS 2 params file.

    Parameters
    ----------
    path : str or Path
        The params file (YAML: ``<node>: ros__parameters: ...``).
    node : str, optional
        Node name to pick (with or without namespace); default: the first node in the file,
        with ``/**`` entries merged underneath.

    """
    p = Path(path)
    if not os.path.lexists(p):
        raise UsageError(f'params file {short(str(p))} not found')
    doc = load_yaml(read_text(p, 'params file', UsageError), f'params file {short(str(p))}',
                    UsageError)
    if not isinstance(doc, Mapping):
        raise UsageError(f'params file {str(p)!r}: expected "<node>: ros__parameters: ..."')
    params: dict[str, Any] = {}
    nodes = {k: v for k, v in doc.items()
             if isinstance(v, Mapping) and 'ros__parameters' in v}
    if not nodes:
        raise UsageError(f'params file {str(p)!r} has no "<node>: ros__parameters:" section')
    if '/**' in nodes:
        params.update(_flatten(nodes['/**']['ros__parameters'] or {}))
    chosen = None
    for k in nodes:
        if k == '/**':
            continue
        if node is None or k.rsplit('/', 1)[-1] == node.rsplit('/', 1)[-1]:
            chosen = k
            break
    if chosen is None and node is not None and '/**' not in nodes:
        raise UsageError(f'params file {str(p)!r} has no section for node {node!r} (found '
                         f'{", ".join(nodes)})')
    if chosen is not None:
        params.update(_flatten(nodes[chosen]['ros__parameters'] or {}))
    return params


def signal_specs(model: LinearModel, params: Mapping[str, Any]):
    """
    Signals of the model's inputs then outputs from flattened parameters.

    Returns
    -------
    list of msg_adapters.fields.Signal

    """
    specs = []
    missing = []
    for name in list(model.inputs) + list(model.outputs):
        vals = {k: params.get(f'signals.{name}.{k}') for k in SIGNAL_KEYS}
        if not vals['topic'] or not vals['type'] or not vals['field']:
            missing.append(name)
            continue
        scale = (1.0 if vals['scale'] in (None, '')
                 else _number(vals['scale'], f'signals.{name}.scale'))
        if scale == 0.0:
            raise UsageError(f'signals.{name}.scale is 0: give the factor from the message '
                             'field to the model unit')
        for key in ('topic', 'type', 'field'):
            if not isinstance(vals[key], str):
                raise UsageError(f'signals.{name}.{key} = {_short(vals[key])} must be a string')
        specs.append(Signal(name=name, topic=str(vals['topic']), type=str(vals['type']),
                            field=str(vals['field']), scale=scale))
    if missing:
        raise UsageError(f'no signal configured for {", ".join(missing)} of model '
                         f'{model.name!r}: set signals.<name>.topic, .type and .field for '
                         'every model input and output (the F-16 signals are in '
                         'config/signals.yaml)')
    return specs


def _short(value: Any) -> str:
    return short(value)


def _number(value: Any, key: str) -> float:
    """Return ``value`` as a float: finite, at most 1e12 in magnitude, not a bool or a string."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UsageError(f'{key} = {_short(value)} is not a number{number_hint(value)}')
    out = float(value)
    if not (math.isfinite(out) and abs(out) <= 1e12):
        raise UsageError(f'{key} = {_short(value)} must be finite and at most 1e12 in '
                         'magnitude')
    return out


def sampler_settings(model: LinearModel, params: Mapping[str, Any]) -> SamplerSettings:
    """Build the sampling settings from flattened parameters (0 or absent: the default)."""
    def num(key: str) -> float | None:
        v = params.get(key)
        if v in (None, ''):
            return None
        return _number(v, key)
    return SamplerSettings(dt=model.dt, tolerance=num('sampling.tolerance_s'),
                           mode=str(params.get('sampling.mode') or 'nearest'),
                           max_gap=num('sampling.max_gap_s'),
                           wait=num('sampling.wait_s')).resolved()
