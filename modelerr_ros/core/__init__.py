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
ROS-free numerical core of modelerr_ros (imports only numpy and scipy).

The public API::

    from modelerr_ros.core import load_model, read_csv, estimate, intervals
    model = load_model('config/f16_longitudinal.yaml')
    est = estimate(model, [read_csv('flight.csv', model)])
    iv = intervals(est, read_csv('other_flight.csv', model))
"""

import importlib
import sys
import types

# The public names and their modules. They are imported on first use (PEP 562), so that
# importing one module of the core (``modelerr_ros.core.errors`` for the command line's error
# classes, ``core.records`` for a CSV) does not import all of them.
_EXPORTS = {
    'errors': ('DataError', 'EstimateError', 'InfeasibleError', 'ModelerrError', 'ModelError',
               'ShapeError', 'SolverError'),
    'estimate': ('Estimate', 'ParameterEstimate'),
    'lp': ('LPResult', 'solve_tolerances'),
    'model': ('LinearModel', 'load_model', 'model_from_dict', 'UncertainEntry'),
    'observer': ('ObserverInfo', 'ObserverSettings'),
    'records': ('make_record', 'read_csv', 'Record', 'write_record_csv'),
    'rmi': ('alarm_rule', 'IntervalMonitor', 'Intervals', 'intervals'),
    'sensitivity': ('Sensitivities', 'sensitivities', 'SensitivityFilter', 'simulate'),
    'solver': ('estimate', 'EstimateOptions', 'tolerance_estimate'),
    'stream': ('StreamingEstimator',),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    """Import a public name from its module on first use."""
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'.{module}', __name__), name)
    if name != 'estimate':
        globals()[name] = value
    return value


def __dir__() -> list[str]:
    """Return the module's names and the public names not yet imported."""
    return sorted(set(globals()) | set(_MODULE_OF))


class _Core(types.ModuleType):
    """
    This package's module type: ``core.estimate`` is the function, not the submodule.

    The submodule ``core.estimate`` (the Estimate class) and the function ``estimate`` (from
    ``core.solver``) share a name. Imported eagerly, the function was bound last and kept the
    name; imported lazily, the import system binds the submodule to the package when it is
    first loaded. This property keeps the function under the name and ignores that binding
    (``from modelerr_ros.core.estimate import Estimate`` reads ``sys.modules``, unaffected).
    """

    @property
    def estimate(self):
        """Return :func:`modelerr_ros.core.solver.estimate`."""
        from .solver import estimate
        return estimate

    @estimate.setter
    def estimate(self, value) -> None:
        pass


sys.modules[__name__].__class__ = _Core
