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

"""The numerical core imports with rclpy unavailable and pulls in no ROS module."""

import subprocess
import sys

CODE = r"""
import sys

class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('rclpy', 'rosbags', 'std_msgs', 'sensor_msgs', 'matplotlib'):
            raise ImportError('blocked for the test: ' + name)
        return None

sys.meta_path.insert(0, Block())
import modelerr_ros.core as core
import modelerr_ros.core.sampler, modelerr_ros.core.stream, modelerr_ros.core.validate
from modelerr_ros.examples import f16
model = f16.f16_model()
rec, _ = f16.simulate(duration=20.0, seed=3, model=model)
est = core.estimate(model, [rec])
assert est.coverage.outside == 0
third = {m.split('.')[0] for m in sys.modules} - set(sys.stdlib_module_names)
print(sorted(third))
"""


def test_core_imports_without_rclpy():
    out = subprocess.run([sys.executable, '-c', CODE], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    mods = set(eval(out.stdout.strip().splitlines()[-1]))
    assert 'rclpy' not in mods
    # only the package itself, numpy and scipy (and what they load) may appear, and highspy
    # (HiGHS, which the tolerance LP calls directly when it is installed)
    allowed_roots = {'modelerr_ros', 'numpy', 'scipy', 'highspy', '_distutils_hack',
                     'mpl_toolkits', 'cython_runtime', 'ros_wheels_bootstrapper', 'sitecustomize',
                     'usercustomize', '_virtualenv'}
    unexpected = {m for m in mods if m not in allowed_roots and not m.startswith('_')}
    assert unexpected == set(), unexpected
