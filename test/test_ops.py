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

"""``modelerr status`` and ``modelerr call`` against a running estimator over DDS."""

import subprocess
import sys

import pytest

from ros_helpers import domain_id, EST_CFG, RMI_CFG, ros_env, start_node


@pytest.fixture(scope='module')
def domain():
    return domain_id(57)


@pytest.fixture(scope='module')
def estimator(tmp_path_factory, domain):
    tmp = tmp_path_factory.mktemp('ops')
    params = tmp / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    diagnostics_period_s: 0.2\n'
                      f'    estimate_file: {tmp}/est.json\n')
    proc = start_node('estimator', tmp, 'estimator', domain, [*EST_CFG, params])
    yield proc
    proc.stop()
    assert 'Traceback' not in proc.log(), proc.log()


def modelerr(domain, *args, timeout=60):
    return subprocess.run([sys.executable, '-m', 'modelerr_ros.cli', *args],
                          capture_output=True, text=True, timeout=timeout, env=ros_env(domain))


def test_status_once_shows_the_estimator(estimator, domain):
    r = modelerr(domain, 'status', '--once', '--timeout', '30')
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split() == ['estimator']
    rows = {ln.split()[0]: ln.split()[1:] for ln in lines[2:] if ln.split()}
    assert rows['level'] == ['WARN']           # learning, no estimate yet
    assert rows['samples_ingested'] == ['0']


@pytest.mark.parametrize('service, rc, answer', [
    ('freeze', 0, 'success'),
    ('unfreeze', 0, 'success'),
    ('solve_now', 1, 'failed'),               # no samples yet: the node says why
], ids=['freeze', 'unfreeze', 'solve-without-samples'])
def test_call_prints_the_answer(estimator, domain, service, rc, answer):
    r = modelerr(domain, 'call', service, '--timeout', '30')
    assert r.returncode == rc, r.stdout + r.stderr
    name = 'freeze' if service in ('freeze', 'unfreeze') else service
    assert r.stdout.startswith(f'/estimator/{name}: {answer}: ')


def test_call_to_a_missing_node_is_one_line(domain):
    r = modelerr(domain, 'call', 'reset', '--node', '/f16/estimator', '--timeout', '1')
    assert r.returncode == 2
    assert r.stderr.count('\n') == 1 and 'Traceback' not in r.stderr
    assert 'service /f16/estimator/reset is not available' in r.stderr


def test_status_once_shows_every_node(tmp_path):
    """
    Two nodes, two columns: ``--once`` waits until every /diagnostics publisher is heard.

    The first status to arrive is one node's; the table is printed only when the publishers
    have stayed the same for a while and each has sent its status.
    """
    dom = domain_id(59)
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    diagnostics_period_s: 0.5\n'
                      f'    estimate_file: {tmp_path}/est.json\n')
    rmi_params = tmp_path / 'rmi.yaml'   # no estimate yet: it follows the estimator's topic
    rmi_params.write_text('/**:\n  ros__parameters:\n    diagnostics_period_s: 0.5\n')
    est = start_node('estimator', tmp_path, 'estimator', dom, [*EST_CFG, params])
    rmi = start_node('rmi_monitor', tmp_path, 'rmi', dom, [*RMI_CFG, rmi_params])
    try:
        r = modelerr(dom, 'status', '--once', '--timeout', '30')
        assert r.returncode == 0, r.stderr
        assert sorted(r.stdout.splitlines()[0].split()) == ['estimator', 'rmi_monitor'], \
            r.stdout
    finally:
        est.stop()
        rmi.stop()


def test_status_without_nodes_is_one_line():
    r = modelerr(domain_id(58), 'status', '--once', '--timeout', '1')
    assert r.returncode == 2
    assert r.stderr.count('\n') == 1 and 'no modelerr node published' in r.stderr
