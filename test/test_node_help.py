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

"""The nodes' ``--help`` (usage and every parameter, no node started) and default file."""

import os
import subprocess
import sys

import pytest


@pytest.mark.parametrize('module, names', [
    ('estimator', ['solve_period_s', 'estimate_file', 'gap_start', 'mode', 'qos_depth',
                   'sampling.max_gap_s', 'signals.<name>.topic']),
    ('rmi_monitor', ['k', 'margin', 'follow_topic', 'gap_start', 'warmup_s',
                     'signals.<name>.topic']),
], ids=['estimator', 'rmi_monitor'])
@pytest.mark.parametrize('flag', ['--help', '-h'])
def test_help_prints_the_parameters_and_exits_0(module, names, flag, tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID='0', XDG_STATE_HOME=str(tmp_path / 'state'))
    r = subprocess.run([sys.executable, '-m', f'modelerr_ros.nodes.{module}', flag],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith('usage: modelerr-')
    for n in names:
        assert f'  {n}' in r.stdout, n
    assert 'listening on' not in r.stdout + r.stderr    # the node did not start
    if module == 'estimator':
        assert f"estimate_file = '{tmp_path / 'state' / 'modelerr_ros' / 'estimator.json'}'" \
            in r.stdout


def test_default_estimate_file_is_per_node_under_the_state_directory(monkeypatch, tmp_path):
    from modelerr_ros.nodes.common import default_estimate_file, state_dir

    monkeypatch.setenv('XDG_STATE_HOME', str(tmp_path))
    assert state_dir() == tmp_path / 'modelerr_ros'
    assert default_estimate_file() == str(tmp_path / 'modelerr_ros' / 'estimator.json')
    monkeypatch.delenv('XDG_STATE_HOME')
    monkeypatch.setenv('HOME', str(tmp_path / 'home'))
    assert state_dir() == tmp_path / 'home' / '.local' / 'state' / 'modelerr_ros'


@pytest.mark.parametrize('argv, expected', [
    (['node', '--ros-args', '-p', 'k:=5'], {'k': 5}),
    (['node', '--ros-args', '--param', 'margin:=1.5', '-p', 'mode:=adaptive'],
     {'margin': 1.5, 'mode': 'adaptive'}),
    # rcl's booleans are true / false; YAML 1.1's no / on stay text
    (['node', '--ros-args', '-p', 'a:=true', '-p', 'b:=no', '-p', 'c:=On'],
     {'a': True, 'b': 'no', 'c': 'On'}),
    (['node', '--ros-args', '-p', 'solve_period_s:=5s'], {'solve_period_s': '5s'}),
    # before --ros-args, after --, or naming a node: not this node's -p rules
    (['node', '-p', 'k:=5', '--ros-args', '-r', '__ns:=/x', '--', '-p', 'j:=1'], {}),
    (['node', '--ros-args', '-p', 'estimator:k:=5'], {}),
    (['node', '--ros-args', '-p', "estimate_file:=''"], {'estimate_file': ''}),
    # YAML 1.1's other numbers (rcl reads them as text or not at all): text, refused later
    (['node', '--ros-args', '-p', 'a:=1_5', '-p', 'b:=1:30', '-p', 'c:=017', '-p', 'd:=0x10',
      '-p', 'e:=-0.5e3'], {'a': '1_5', 'b': '1:30', 'c': '017', 'd': '0x10', 'e': '-0.5e3'}),
], ids=['int', 'float-and-text', 'booleans', 'text', 'outside', 'node-prefix', 'empty',
        'yaml-1.1-numbers'])
def test_command_line_params_as_rcl_reads_them(argv, expected):
    from modelerr_ros.nodes.common import command_line_params

    assert command_line_params(argv) == expected
