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
The launch file's nodes, with stand-ins for launch and launch_ros (not installed here).

Without ``estimate_file`` the estimator gets none, so it derives its own from its namespace
and name (as ``namespace:=`` and ``PushRosNamespace`` set it); a given one is passed as given.
"""

import importlib.util
from pathlib import Path
import sys
import types

import pytest

LAUNCH = Path(__file__).resolve().parents[1] / 'launch' / 'modelerr_f16.launch.py'


class Config:
    """Stand-in for launch.substitutions.LaunchConfiguration."""

    values: dict = {}

    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return self.values[self.name]


class Node:
    """Stand-in for launch_ros.actions.Node: keeps its arguments."""

    def __init__(self, **kwargs):
        self.kwargs = kwargs


@pytest.fixture
def launch_module(monkeypatch):
    stubs = {
        'ament_index_python': types.ModuleType('ament_index_python'),
        'ament_index_python.packages': types.SimpleNamespace(
            get_package_share_directory=lambda pkg: '/share/' + pkg),
        'launch': types.SimpleNamespace(LaunchDescription=list),
        'launch.actions': types.SimpleNamespace(DeclareLaunchArgument=lambda *a, **k: (a, k),
                                                OpaqueFunction=lambda **k: k),
        'launch.substitutions': types.SimpleNamespace(LaunchConfiguration=Config),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.SimpleNamespace(Node=Node),
    }
    for name, mod in stubs.items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location('modelerr_f16_launch', LAUNCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize('given, passed', [
    (None, None),
    ('/data/f16.json', '/data/f16.json'),
    ('', ''),
], ids=['default-left-to-the-node', 'given-path', 'empty-no-file'])
def test_estimate_file_is_passed_only_when_given(launch_module, monkeypatch, given, passed):
    args = {'mode': 'adaptive', 'use_sim_time': 'false', 'namespace': 'f16',
            'estimate_file': launch_module.NODE_DEFAULT if given is None else given}
    monkeypatch.setattr(Config, 'values', args)
    est, rmi = launch_module.nodes(None, config='/share/modelerr_ros/config')
    own = est.kwargs['parameters'][-1]
    assert own.get('estimate_file') == passed
    assert ('estimate_file' in own) == (given is not None)
    assert est.kwargs['namespace'].name == rmi.kwargs['namespace'].name == 'namespace'
    # the default the launch argument shows is the node's own choice, not one shared path
    desc = launch_module.generate_launch_description()
    (default,) = [k['default_value'] for a, k in desc[:-1] if a == ('estimate_file',)]
    assert default == launch_module.NODE_DEFAULT
