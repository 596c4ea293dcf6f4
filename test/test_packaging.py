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
The package as users install it: a wheel in a fresh venv, started the way ``ros2 run`` does.

ros2cli is not on PyPI, so this does what ``ros2 run modelerr_ros <exe>`` does: it executes
``<prefix>/lib/modelerr_ros/<exe>`` directly. The wheel is built from a copy of the source tree
and installed (with its ``ros`` extra) into a new venv; every process runs with its working
directory outside the checkout, no PYTHONPATH, and a PATH without the venv, so neither the
source tree nor the development interpreter can hide a packaging bug.
"""

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import venv

import numpy as np
import pytest

from ros_helpers import domain_id, Listener

REPO = Path(__file__).resolve().parents[1]
SKIP_COPY = {'.git', '.venv', 'build', 'install', 'log', '__pycache__', '.pytest_cache',
             'demo_out', 'out', 'mission_out'}


def clean_env(domain: int, extra: dict[str, str] | None = None) -> dict[str, str]:
    """Return a user shell's environment: no venv on PATH, no PYTHONPATH (plus ``extra``)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ('PYTHONPATH', 'VIRTUAL_ENV', 'PYTHONHOME', 'AMENT_PREFIX_PATH')}
    env['PATH'] = '/usr/local/bin:/usr/bin:/bin'
    env.update(extra or {})
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


def copy_tree(dest: Path) -> Path:
    shutil.copytree(REPO, dest, ignore=lambda d, names: [
        n for n in names if n in SKIP_COPY or n.endswith(('.egg-info', '.so'))])
    return dest


@pytest.fixture(scope='module')
def prefix(tmp_path_factory):
    """Create a fresh venv with the wheel of this tree and its ``ros`` extra installed."""
    tmp = tmp_path_factory.mktemp('wheel')
    src = copy_tree(tmp / 'src')
    r = subprocess.run([sys.executable, '-m', 'pip', 'wheel', '-q', '--no-deps', '-w',
                        str(tmp / 'dist'), str(src)], capture_output=True, text=True,
                       timeout=300, cwd=tmp)
    assert r.returncode == 0, r.stderr
    wheels = list((tmp / 'dist').glob('modelerr_ros-*.whl'))
    assert len(wheels) == 1, wheels
    root = tmp / 'venv'
    venv.EnvBuilder(with_pip=True).create(root)
    r = subprocess.run([str(root / 'bin' / 'python'), '-m', 'pip', 'install', '-q',
                        f'{wheels[0]}[ros]'], capture_output=True, text=True, timeout=600,
                       cwd=tmp)
    assert r.returncode == 0, r.stderr
    return root


@pytest.fixture(scope='module')
def colcon_ws(tmp_path_factory):
    """
    Build a colcon workspace with this tree in src/, without --symlink-install.

    Returns (install prefix of the package, environment after sourcing
    install/local_setup.sh).
    """
    ws = tmp_path_factory.mktemp('colcon_ws')
    copy_tree(ws / 'src' / 'modelerr_ros')
    colcon = str(Path(sys.executable).parent / 'colcon')
    r = subprocess.run([colcon, 'list'], capture_output=True, text=True, timeout=120, cwd=ws)
    assert r.returncode == 0, r.stderr
    # catkin_pkg must accept package.xml, or colcon silently builds plain Python
    assert '(ros.ament_python)' in r.stdout, r.stdout
    r = subprocess.run([colcon, 'build'], capture_output=True, text=True, timeout=300, cwd=ws)
    assert r.returncode == 0, r.stdout + r.stderr
    r = subprocess.run(['sh', '-c', f'. {ws}/install/local_setup.sh && env -0'],
                       capture_output=True, text=True, timeout=60, cwd=ws,
                       env=clean_env(97))
    assert r.returncode == 0, r.stderr
    env = dict(kv.split('=', 1) for kv in r.stdout.split('\0') if '=' in kv)
    keep = ('PATH', 'PYTHONPATH', 'AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH')
    return ws / 'install' / 'modelerr_ros', {k: env[k] for k in keep if k in env}


@pytest.fixture(scope='module', params=['wheel', 'colcon'])
def installed(request):
    """(prefix, extra environment) of the package installed one way or the other."""
    if request.param == 'wheel':
        return request.getfixturevalue('prefix'), {}
    return request.getfixturevalue('colcon_ws')


@pytest.fixture(scope='module')
def outside(tmp_path_factory):
    """Make a working directory outside the checkout."""
    return tmp_path_factory.mktemp('user')


def run_exe(prefix: Path, exe: str, *args: str, cwd: Path, domain: int = 97,
            timeout: float = 120, env: dict[str, str] | None = None
            ) -> subprocess.CompletedProcess:
    return subprocess.run([str(prefix / 'lib' / 'modelerr_ros' / exe), *args],
                          capture_output=True, text=True, timeout=timeout,
                          env=clean_env(domain, env), cwd=cwd)


@pytest.mark.parametrize('exe', ['estimator', 'rmi_monitor', 'modelerr'])
def test_wrappers_installed_where_ros2_run_looks(installed, exe):
    path = installed[0] / 'lib' / 'modelerr_ros' / exe
    assert path.is_file()
    assert os.access(path, os.X_OK), f'{path} is not executable'


def test_ros2_run_lists_each_executable_once(installed):
    """``ros2 pkg executables`` lists <prefix>/lib/modelerr_ros: one entry per executable."""
    assert sorted(p.name for p in (installed[0] / 'lib' / 'modelerr_ros').iterdir()) == [
        'estimator', 'modelerr', 'rmi_monitor']


def test_share_files_and_ament_index(installed):
    prefix = installed[0]
    share = prefix / 'share' / 'modelerr_ros'
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'modelerr_ros').is_file()
    for name in ('package.xml', 'config/signals.yaml', 'config/estimator.yaml', 'config/rmi.yaml',
                 'config/f16_longitudinal.yaml', 'config/f16_observer.yaml',
                 'launch/modelerr_f16.launch.py'):
        assert (share / name).is_file(), name
    for exe in ('modelerr', 'modelerr-estimator', 'modelerr-rmi-monitor'):
        assert (prefix / 'bin' / exe).is_file(), exe


def test_installed_shipped_configs_name_the_observer_model(installed, outside):
    """
    The installed node configs' ``model_file`` (``package://...``) resolves in the install.

    Both name the F-16 with its observer, found in the install's share directory (not in the
    checkout); the open-loop name the node tests use resolves there too.
    """
    prefix, extra = installed
    python = (prefix / 'bin' / 'modelerr').read_text().splitlines()[0][2:].strip()
    cfg = prefix / 'share' / 'modelerr_ros' / 'config'
    code = ('import sys\n'
            'from modelerr_ros.nodes.common import load_node_model\n'
            'from modelerr_ros.signals import load_params_file, resolve_package_path\n'
            'for f in sys.argv[1:]:\n'
            '    name = load_params_file(f)["model_file"]\n'
            '    m = load_node_model(name)\n'
            '    print(resolve_package_path(name), m.name, m.observer is not None)\n'
            'print(resolve_package_path("package://modelerr_ros/config/f16_longitudinal.yaml"))')
    r = subprocess.run([python, '-c', code, str(cfg / 'estimator.yaml'), str(cfg / 'rmi.yaml')],
                       capture_output=True, text=True, timeout=60, cwd=outside,
                       env=clean_env(97, extra))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split('\n')
    for line in lines[:2]:
        path, name, has_observer = line.split()
        assert Path(path) == cfg / 'f16_observer.yaml', line
        assert (name, has_observer) == ('f16_longitudinal_observer', 'True'), line
    assert Path(lines[2]) == cfg / 'f16_longitudinal.yaml'


def test_installed_package_comes_from_the_install_not_the_checkout(installed, outside):
    prefix, extra = installed
    # the console script's own interpreter (its first line), as the wrappers run it
    python = (prefix / 'bin' / 'modelerr').read_text().splitlines()[0][2:].strip()
    r = subprocess.run([python, '-c',
                        'import modelerr_ros.nodes.estimator, modelerr_ros.nodes.rmi_monitor, '
                        'msg_adapters.fields, modelerr_ros; print(modelerr_ros.__file__)'],
                       capture_output=True, text=True, timeout=60, cwd=outside,
                       env=clean_env(97, extra))
    assert r.returncode == 0, r.stderr
    assert Path(r.stdout.strip()).is_relative_to(prefix), r.stdout


def test_installed_package_has_its_compiled_kernel(installed, outside):
    # built by the install itself (the copied tree holds no compiled file)
    prefix, extra = installed
    python = (prefix / 'bin' / 'modelerr').read_text().splitlines()[0][2:].strip()
    r = subprocess.run([python, '-c', 'from modelerr_ros.core import _kernels, sensitivity; '
                        'assert sensitivity._kernels is _kernels; print(_kernels.__file__); '
                        'from modelerr_ros.core import _matexp, expm, frechet, model; '
                        'assert expm._matexp is frechet._matexp is model._matexp is _matexp; '
                        'print(_matexp.__file__)'],
                       capture_output=True, text=True, timeout=60, cwd=outside,
                       env=clean_env(97, extra))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split()
    assert len(lines) == 2, r.stdout
    for line in lines:
        assert Path(line).is_relative_to(prefix), r.stdout


def test_cli_wrapper_runs(installed, outside):
    r = run_exe(installed[0], 'modelerr', '--help', cwd=outside, env=installed[1])
    assert r.returncode == 0, r.stderr
    assert 'estimate' in r.stdout


CFG_NAMES = {'estimator': 'estimator.yaml', 'rmi_monitor': 'rmi.yaml'}


@pytest.mark.parametrize('exe, arg, match', [
    ('estimator', 'mode:=sometimes', "mode 'sometimes' is unknown"),
    ('rmi_monitor', 'k:=0', 'k = 0 must be >= 1'),
    ('estimator', 'signals.q.field:=angular_velocty.y',
     "field 'angular_velocty' does not exist in sensor_msgs/msg/Imu"),
    ('estimator', 'signals.q.type:=sensor_msgs/msg/Imus', "'sensor_msgs/msg/Imus' is not "
     'installed'),
    ('rmi_monitor', "signals.q.topic:=''", 'no signal configured for q'),
    ('rmi_monitor', 'signals.q.topic:=', 'invalid ROS arguments'),
    ('estimator', 'model_file:=/nonexistent/model.yaml', 'does not exist'),
    ('rmi_monitor', 'estimate_file:=/nonexistent/est.json', 'est.json'),
    ('estimator', 'sampling.mode:=cubic', "mode 'cubic' is unknown"),
    # a -p of another type than the params file's: rcl drops it when merging, the node
    # refuses it as typed
    ('estimator', 'solve_period_s:=5s', "solve_period_s = '5s' must be a number"),
    ('estimator', 'pause_on_alarm:=no', "pause_on_alarm = 'no' must be true or false"),
    ('rmi_monitor', 'k:=5.5', 'k = 5.5 must be an integer'),
    ('rmi_monitor', 'margin:=two', "margin = 'two' must be a number"),
    # the untyped ones too (a scale is an int or a float, the params file's wins in rcl)
    ('estimator', 'signals.q.scale:=abc', "signals.q.scale = 'abc' is not a number"),
    ('rmi_monitor', 'sampling.tolerance_s:=abc', "sampling.tolerance_s = 'abc' is not a "
     'number'),
    ('estimator', 'signals.q.topic:=/bad topic', "signals.q.topic = '/bad topic' is not a "
     'valid ROS topic name'),
], ids=['estimator-mode', 'rmi-k', 'field-typo', 'type-typo', 'no-topic', 'bad-ros-args',
        'no-model', 'no-estimate', 'sampling-mode', 'period-text', 'pause-yes-no', 'k-float',
        'margin-text', 'scale-text', 'tolerance-text', 'topic-with-space'])
def test_wrapper_runs_the_node_and_reports_bad_parameters(prefix, outside, exe, arg, match):
    """The installed wrapper starts the installed node, which reads the installed config."""
    cfg = prefix / 'share' / 'modelerr_ros' / 'config'
    r = run_exe(prefix, exe, '--ros-args', '--params-file', str(cfg / 'signals.yaml'),
                '--params-file', str(cfg / CFG_NAMES[exe]), '-p', arg, cwd=outside, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert match in r.stderr
    assert 'Traceback' not in r.stderr


def test_installed_nodes_learn_and_publish_intervals_over_dds(installed, tmp_path):
    """
    Start the installed wrappers outside the checkout: they learn and publish over DDS.

    The estimator learns a short flight and answers solve_now with tolerances; the RMI node,
    started from an offline estimate made by the installed CLI, publishes one interval per
    sample, equal to the installed monitor.
    """
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from msg_adapters.encode import decode_intervals, decode_tolerances
    from msg_adapters.fields import stamp_ns
    from modelerr_ros.nodes.common import latched, stream_qos

    prefix, extra = installed
    outside = tmp_path
    domain = domain_id(41)
    cfg = prefix / 'share' / 'modelerr_ros' / 'config'
    duration, n = 60.0, int(60.0 / 0.2) + 1
    for args in (('simulate', 'f16', '-o', 'train.csv', '--duration', '120', '--seed', '3'),
                 ('simulate', 'f16', '-o', 'fly.csv', '--duration', str(duration), '--seed',
                  '4'),
                 ('estimate', str(cfg / 'f16_longitudinal.yaml'), 'train.csv', '-o',
                  'est.json'),
                 ('monitor', str(cfg / 'f16_longitudinal.yaml'), 'est.json', 'fly.csv', '-o',
                  'ref.csv')):
        r = run_exe(prefix, 'modelerr', *args, cwd=outside, env=extra)
        assert r.returncode == 0, r.stderr
    params = outside / 'params.yaml'
    # the open-loop model by its shipped name (the observer masks the first ~86 s of a record,
    # longer than these flights)
    open_loop = '    model_file: package://modelerr_ros/config/f16_longitudinal.yaml\n'
    params.write_text(f'/**:\n  ros__parameters:\n    solve_period_s: 1000.0\n'
                      f'    diagnostics_period_s: 0.2\n    estimate_file: {outside}/node.json\n'
                      f'    pause_on_alarm: false\n{open_loop}')
    rmi_params = outside / 'rmi_params.yaml'
    rmi_params.write_text(f'/**:\n  ros__parameters:\n    estimate_file: {outside}/est.json\n'
                          f'    follow_topic: false\n{open_loop}')
    lis = Listener(domain)
    lis.subscribe(JointState, '/modelerr/intervals', stream_qos(5000))
    lis.subscribe(Float64MultiArray, '/modelerr/tolerances', latched())
    procs = []
    try:
        for exe, files in (('estimator', [cfg / 'signals.yaml', cfg / 'estimator.yaml', params]),
                           ('rmi_monitor', [cfg / 'signals.yaml', cfg / 'rmi.yaml', rmi_params])):
            args = [str(prefix / 'lib' / 'modelerr_ros' / exe), '--ros-args']
            for f in files:
                args += ['--params-file', str(f)]
            log = open(outside / f'{exe}.log', 'w')
            procs.append((subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT,
                                           env=clean_env(domain, extra), cwd=outside), log))
        # the graph first: our subscriptions see the nodes' publishers; then the player waits
        # for two subscribers (estimator and RMI node) on every input topic
        lis.wait_for(lambda: lis.node.count_publishers('/modelerr/intervals') == 1
                     and lis.node.count_publishers('/modelerr/tolerances') == 1, 60,
                     "the nodes' publishers")
        r = run_exe(prefix, 'modelerr', 'publish', 'fly.csv', '--signals',
                    str(cfg / 'signals.yaml'), '--rate', '50', '--wait', '2', '--quiet',
                    cwd=outside, domain=domain, timeout=180, env=extra)
        assert r.returncode == 0, r.stderr
        lis.wait_for(lambda: len(lis.get('/modelerr/intervals')) >= n, 60,
                     f'{n} intervals')
        ivs = sorted(lis.get('/modelerr/intervals'), key=stamp_ns)
        assert len(ivs) == n
        import csv
        with open(outside / 'ref.csv') as fh:
            rows = list(csv.reader(fh))
        head, data = rows[0], np.array(rows[1:], dtype=float)
        for o, name in enumerate(['theta', 'q', 'alpha']):
            for field, col in (('lower', '_lower'), ('upper', '_upper')):
                got = np.array([decode_intervals(m)[field][o] for m in ivs])
                # CSV keeps 17 significant digits; the live path reorders a few sums
                np.testing.assert_allclose(got, data[:, head.index(name + col)], rtol=1e-9,
                                           atol=1e-13, err_msg=f'{name} {field}')
        resp = lis.call_trigger('/estimator/solve_now', timeout=30)
        assert resp.success, resp.message
        lis.wait_for(lambda: lis.get('/modelerr/tolerances'), 60, 'tolerances')
        tol = decode_tolerances(lis.get('/modelerr/tolerances')[-1])
        est = json.loads((outside / 'est.json').read_text())
        assert set(tol) == {p['name'] for p in est['parameters']}
        assert all(np.isfinite(v[2]) and v[2] >= 0 for v in tol.values())
    finally:
        for p, log in procs:
            if p.poll() is None:
                p.send_signal(2)
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            log.close()
        lis.close()
    logs = ''.join((outside / f'{exe}.log').read_text() for exe in CFG_NAMES)
    assert 'Traceback' not in logs, logs
    assert [p.returncode for p, _ in procs] == [0, 0], logs
