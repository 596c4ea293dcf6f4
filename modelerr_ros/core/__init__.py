"""ROS-free numerical core of modelerr_ros (imports only numpy and scipy).

The public API::

    from modelerr_ros.core import load_model, read_csv, estimate, intervals
    model = load_model('config/f16_longitudinal.yaml')
    est = estimate(model, [read_csv('flight.csv', model)])
    iv = intervals(est, read_csv('other_flight.csv', model))
"""

from .errors import (  # noqa: F401
    DataError, EstimateError, InfeasibleError, ModelError, ModelerrError, ShapeError,
    SolverError,
)
from .estimate import Estimate, ParameterEstimate  # noqa: F401
from .lp import LPResult, solve_tolerances  # noqa: F401
from .model import LinearModel, UncertainEntry, load_model, model_from_dict  # noqa: F401
from .observer import ObserverInfo, ObserverSettings  # noqa: F401
from .records import Record, make_record, read_csv, write_record_csv  # noqa: F401
from .rmi import IntervalMonitor, Intervals, alarm_rule, intervals  # noqa: F401
from .sensitivity import SensitivityFilter, Sensitivities, sensitivities, simulate  # noqa: F401
from .solver import EstimateOptions, estimate, tolerance_estimate  # noqa: F401
from .stream import StreamingEstimator  # noqa: F401
