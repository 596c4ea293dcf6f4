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

from .errors import (  # noqa: F401
    DataError, EstimateError, InfeasibleError, ModelerrError, ModelError, ShapeError,
    SolverError,
)
from .estimate import Estimate, ParameterEstimate  # noqa: F401
from .lp import LPResult, solve_tolerances  # noqa: F401
from .model import LinearModel, load_model, model_from_dict, UncertainEntry  # noqa: F401
from .observer import ObserverInfo, ObserverSettings  # noqa: F401
from .records import make_record, read_csv, Record, write_record_csv  # noqa: F401
from .rmi import alarm_rule, IntervalMonitor, Intervals, intervals  # noqa: F401
from .sensitivity import Sensitivities, sensitivities, SensitivityFilter, simulate  # noqa: F401
from .solver import estimate, EstimateOptions, tolerance_estimate  # noqa: F401
from .stream import StreamingEstimator  # noqa: F401
