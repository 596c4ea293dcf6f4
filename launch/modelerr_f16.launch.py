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
Start the estimator and the RMI node with the F-16 configuration.

    ros2 launch modelerr_ros modelerr_f16.launch.py [mode:=learn_then_monitor]
        [estimate_file:=PATH] [use_sim_time:=true] [namespace:=f16]

The params files are keyed ``/**``, so they apply under any namespace: with ``namespace:=f16``
the topics become ``/f16/modelerr/...`` and the services ``/f16/estimator/...``; give each
vehicle its own ``estimate_file``. The default estimate file is
``$XDG_STATE_HOME/modelerr_ros/<namespace>_estimator.json`` (``~/.local/state/...`` when
``XDG_STATE_HOME`` is not set), the user's own state directory.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def default_estimate_file(namespace: str = '') -> str:
    state = os.environ.get('XDG_STATE_HOME') or os.path.join(os.path.expanduser('~'), '.local',
                                                             'state')
    name = (namespace.strip('/').replace('/', '_') + '_' if namespace.strip('/') else '')
    return os.path.join(state, 'modelerr_ros', name + 'estimator.json')


def generate_launch_description():
    config = os.path.join(get_package_share_directory('modelerr_ros'), 'config')
    mode = LaunchConfiguration('mode')
    estimate_file = LaunchConfiguration('estimate_file')
    sim_time = LaunchConfiguration('use_sim_time')
    namespace = LaunchConfiguration('namespace')
    return LaunchDescription([
        DeclareLaunchArgument('mode', default_value='adaptive',
                              description='adaptive or learn_then_monitor'),
        DeclareLaunchArgument('estimate_file', default_value=default_estimate_file(),
                              description='estimate JSON written after every solve and at a '
                              'stop (default under the user state directory)'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='follow /clock (bag replay)'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of both nodes and their topics, e.g. f16'),
        Node(package='modelerr_ros', executable='estimator', name='estimator',
             namespace=namespace, output='screen',
             parameters=[os.path.join(config, 'signals.yaml'),
                         os.path.join(config, 'estimator.yaml'),
                         {'mode': mode, 'estimate_file': estimate_file,
                          'use_sim_time': sim_time}]),
        Node(package='modelerr_ros', executable='rmi_monitor', name='rmi_monitor',
             namespace=namespace, output='screen',
             parameters=[os.path.join(config, 'signals.yaml'), os.path.join(config, 'rmi.yaml'),
                         {'use_sim_time': sim_time}]),
    ])
