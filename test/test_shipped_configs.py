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

"""The shipped node configs: which model they run, and ``package://`` model file names."""

from pathlib import Path

from modelerr_ros.core.errors import UsageError
from modelerr_ros.core.model import load_model
from modelerr_ros.nodes.common import load_node_model
from modelerr_ros.signals import load_params_file, resolve_package_path, share_dirs
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize('name', ['estimator.yaml', 'rmi.yaml'], ids=['estimator', 'rmi'])
def test_shipped_node_configs_run_the_observer_model(name):
    value = load_params_file(REPO / 'config' / name)['model_file']
    assert value == 'package://modelerr_ros/config/f16_observer.yaml'
    model = load_node_model(value)
    ref = load_model(REPO / 'config' / 'f16_observer.yaml')
    assert model.observer is not None
    assert (model.name, model.entry_names) == (ref.name, ref.entry_names)


def test_package_names_resolve_in_the_source_tree_and_other_names_pass_through(tmp_path):
    assert share_dirs()[0] == REPO
    assert (resolve_package_path('package://modelerr_ros/config/f16_longitudinal.yaml')
            == str(REPO / 'config' / 'f16_longitudinal.yaml'))
    plain = str(tmp_path / 'model.yaml')
    assert resolve_package_path(plain) == plain
    assert resolve_package_path('config/f16_observer.yaml') == 'config/f16_observer.yaml'
    assert load_node_model('').observer is None      # empty: the built-in open-loop F-16


def test_package_names_from_an_ament_prefix(tmp_path, monkeypatch):
    share = tmp_path / 'share' / 'other_pkg' / 'models'
    share.mkdir(parents=True)
    (share / 'm.yaml').write_text('x')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path))
    assert resolve_package_path('package://other_pkg/models/m.yaml') == str(share / 'm.yaml')


@pytest.mark.parametrize('value, match', [
    ('package://modelerr_ros/config/nope.yaml', r"'package://modelerr_ros/config/nope.yaml' "
     r"was not found \(looked in .+\); give the file's path"),
    ('package://modelerr_ros', 'is not a package file name: use package://<package>/<path>'),
    ('package:///config/x.yaml', 'is not a package file name'),
    ('package://no_such_pkg/x.yaml', "'package://no_such_pkg/x.yaml' was not found"),
], ids=['missing-file', 'no-path', 'no-package', 'unknown-package'])
def test_bad_package_names_are_refused_with_the_fix(value, match, monkeypatch):
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    with pytest.raises(UsageError, match=match):
        load_node_model(value)


@pytest.mark.parametrize('name', ['package://modelerr_ros/../../../etc/passwd',
                                  'package://modelerr_ros/config/../../setup.py',
                                  'package://modelerr_ros//etc/passwd',
                                  'package://../pyvenv.cfg'],
                         ids=['up-three', 'up-from-config', 'absolute', 'package-dotdot'])
def test_a_package_path_never_leaves_the_package(name):
    """package://modelerr_ros/... names a file the package ships, never one outside it."""
    from modelerr_ros.core.errors import UsageError
    from modelerr_ros.signals import resolve_package_path

    with pytest.raises(UsageError, match=r'leaves the package folder \(\.\.\)'):
        resolve_package_path(name)
