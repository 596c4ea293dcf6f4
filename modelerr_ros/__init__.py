"""modelerr_ros: experimental estimation of modeling errors and reachable measurement intervals.

The numerical core lives in :mod:`modelerr_ros.core` and imports only numpy and scipy.
"""

__version__ = '0.1.0'
