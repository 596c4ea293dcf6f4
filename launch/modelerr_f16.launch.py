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
the topics become ``/f16/modelerr/...`` and the services ``/f16/estimator/...``. Without
``estimate_file`` the estimator picks its own file from its fully qualified name, whatever set
the namespace (``namespace:=f16``, a ``PushRosNamespace`` around an include of this file, or
``-r __ns:=``): ``$XDG_STATE_HOME/modelerr_ros/f16/estimator.json`` for ``/f16/estimator``
(``~/.local/state/...`` when ``XDG_STATE_HOME`` is not set), so two vehicles never share one.
``estimate_file:=''`` writes no file.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

#: the estimate_file argument's default: leave the path to the node (per namespace and name)
NODE_DEFAULT = 'default'


def nodes(context, config: str):
    """Build both nodes; ``estimate_file`` is passed only when the user gave one."""
    mode = LaunchConfiguration('mode')
    sim_time = LaunchConfiguration('use_sim_time')
    namespace = LaunchConfiguration('namespace')
    est = {'mode': mode, 'use_sim_time': sim_time}
    estimate_file = LaunchConfiguration('estimate_file').perform(context)
    if estimate_file != NODE_DEFAULT:
        est['estimate_file'] = estimate_file
    return [
        Node(package='modelerr_ros', executable='estimator', name='estimator',
             namespace=namespace, output='screen',
             parameters=[os.path.join(config, 'signals.yaml'),
                         os.path.join(config, 'estimator.yaml'), est]),
        Node(package='modelerr_ros', executable='rmi_monitor', name='rmi_monitor',
             namespace=namespace, output='screen',
             parameters=[os.path.join(config, 'signals.yaml'), os.path.join(config, 'rmi.yaml'),
                         {'use_sim_time': sim_time}]),
    ]


def generate_launch_description():
    config = os.path.join(get_package_share_directory('modelerr_ros'), 'config')
    return LaunchDescription([
        DeclareLaunchArgument('mode', default_value='adaptive',
                              description='adaptive or learn_then_monitor'),
        DeclareLaunchArgument('estimate_file', default_value=NODE_DEFAULT,
                              description='estimate JSON written after every solve and at a '
                              'stop; default: one per node under the user state directory '
                              "($XDG_STATE_HOME/modelerr_ros/<namespace>/estimator.json); '' "
                              'for no file'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='follow /clock (bag replay)'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of both nodes and their topics, e.g. f16'),
        OpaqueFunction(function=nodes, kwargs={'config': config}),
    ])
