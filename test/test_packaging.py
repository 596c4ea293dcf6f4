"""ros2 run finds the executables: a plain pip install puts wrappers in <prefix>/lib/modelerr_ros.

ros2cli is not on PyPI, so this checks what ``ros2 run modelerr_ros <exe>`` looks at: the files
under ``<prefix>/lib/modelerr_ros`` (executable), the ament index marker, config and launch
files under ``share/modelerr_ros``, and that a wrapper really starts the node's ``main``.
"""

import os
from pathlib import Path
import subprocess
import sys
import venv

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def prefix(tmp_path_factory):
    root = tmp_path_factory.mktemp('pipinstall') / 'venv'
    venv.EnvBuilder(with_pip=True).create(root)
    r = subprocess.run([str(root / 'bin' / 'python'), '-m', 'pip', 'install', '-q', '--no-deps',
                        str(REPO)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return root


@pytest.mark.parametrize('exe', ['estimator', 'rmi_monitor', 'modelerr'])
def test_wrappers_installed_where_ros2_run_looks(prefix, exe):
    path = prefix / 'lib' / 'modelerr_ros' / exe
    assert path.is_file()
    assert os.access(path, os.X_OK), f'{path} is not executable'


def test_share_files_and_ament_index(prefix):
    share = prefix / 'share' / 'modelerr_ros'
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'modelerr_ros').is_file()
    for name in ('package.xml', 'config/estimator.yaml', 'config/rmi.yaml',
                 'config/f16_longitudinal.yaml', 'launch/modelerr_f16.launch.py'):
        assert (share / name).is_file(), name
    for exe in ('modelerr', 'modelerr-estimator', 'modelerr-rmi-monitor'):
        assert (prefix / 'bin' / exe).is_file(), exe


CFG = REPO / 'config'


@pytest.mark.parametrize('exe, arg, match', [
    ('estimator', 'mode:=sometimes', "mode 'sometimes' is unknown"),
    ('rmi_monitor', 'k:=0', 'k = 0 must be >= 1'),
    ('estimator', 'signals.q.field:=angular_velocty.y',
     "field 'angular_velocty' does not exist in sensor_msgs/msg/Imu"),
    ('estimator', 'signals.q.type:=sensor_msgs/msg/Imus', "'sensor_msgs/msg/Imus' is not "
     'installed'),
    ('rmi_monitor', "signals.q.topic:=''", "no signal configured for q"),
    ('rmi_monitor', 'signals.q.topic:=', 'invalid ROS arguments'),
    ('estimator', 'model_file:=/nonexistent/model.yaml', 'does not exist'),
    ('rmi_monitor', 'estimate_file:=/nonexistent/est.json', 'est.json'),
    ('estimator', 'sampling.mode:=cubic', "mode 'cubic' is unknown"),
], ids=['estimator-mode', 'rmi-k', 'field-typo', 'type-typo', 'no-topic', 'bad-ros-args',
        'no-model', 'no-estimate', 'sampling-mode'])
def test_wrapper_runs_the_node_and_reports_bad_parameters(prefix, exe, arg, match):
    """The installed wrapper starts the node (run with this venv's python, which has rclpy)."""
    wrapper = prefix / 'lib' / 'modelerr_ros' / exe
    env = dict(os.environ, ROS_DOMAIN_ID='97', ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    params = CFG / ('estimator.yaml' if exe == 'estimator' else 'rmi.yaml')
    r = subprocess.run([sys.executable, str(wrapper), '--ros-args', '--params-file',
                        str(params), '-p', arg],
                       capture_output=True, text=True, timeout=60, env=env, cwd=REPO)
    assert r.returncode == 2, r.stdout + r.stderr
    assert match in r.stderr
    assert 'Traceback' not in r.stderr
