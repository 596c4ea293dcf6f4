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

"""The ROS 2 nodes: ``estimator`` (learns tolerances) and ``rmi_monitor`` (intervals, alarms)."""

import os

# one BLAS thread unless the user says otherwise, as the modelerr command: the nodes' products
# are skinny (samples x 5 by 5 x 35) and BLAS threads would only spin against the executor's
# and DDS's threads. This package is imported before numpy by the nodes' entry points.
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')
