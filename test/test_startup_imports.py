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

"""What the ``modelerr`` commands import: each only what it needs (checked in a fresh process)."""

import json
import subprocess
import sys

from modelerr_ros.core.records import write_record_csv
from modelerr_ros.examples import f16
import pytest

MODEL = 'config/f16_longitudinal.yaml'        # open loop: no observer, no Riccati equation
OBSERVER_MODEL = 'config/f16_observer.yaml'   # a Kalman predictor: scipy's Riccati solver

# run in a fresh interpreter; prints the imported module names as JSON on the last line
RUN = r"""
import json, sys
{code}
print(json.dumps(sorted(sys.modules)))
"""

CLI = r"""
from modelerr_ros.cli import main
try:
    code = main({argv!r})
except SystemExit as exc:   # --help and --version
    code = exc.code
assert code == 0, code
"""

BAG_STACK = ('modelerr_ros.bag', 'msg_adapters.fields', 'modelerr_ros.ingest',
             'modelerr_ros.player', 'rosbags', 'rclpy')
NEVER_FOR_CSV = BAG_STACK[1:] + ('matplotlib', 'dask', 'distributed', 'modelerr_ros.demo',
                                 'modelerr_ros.mission', 'modelerr_ros.fleet',
                                 'modelerr_ros.examples.f16')


def _modules(code, cwd):
    out = subprocess.run([sys.executable, '-c', RUN.format(code=code)], capture_output=True,
                         text=True, timeout=300, cwd=cwd)
    assert out.returncode == 0, out.stderr[-2000:]
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def _scipy(mods):
    return {m for m in mods if m == 'scipy' or m.startswith('scipy.')}


@pytest.fixture(scope='module')
def flight(tmp_path_factory):
    """Return a folder with a 60 s F-16 flight as CSV (simulated in this process)."""
    d = tmp_path_factory.mktemp('startup')
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=60.0, seed=4, model=model)
    write_record_csv(d / 'flight.csv', model, rec)
    return d


@pytest.mark.parametrize('argv', [['--version'], ['--help'], ['estimate', '--help'],
                                  ['monitor', '--help'], ['validate', '--help']],
                         ids=['version', 'help', 'estimate-help', 'monitor-help',
                              'validate-help'])
def test_help_and_version_import_no_numpy(argv, request):
    mods = _modules(CLI.format(argv=argv), request.config.rootpath)
    assert 'numpy' not in mods and not _scipy(mods)
    assert not {m for m in mods if m.startswith('modelerr_ros.core.')} - {
        'modelerr_ros.core.errors', 'modelerr_ros.core.fileio'}


def test_open_loop_model_read_and_discretize_import_no_scipy(flight, request):
    code = (f'from modelerr_ros.core.model import load_model\n'
            f'from modelerr_ros.core.records import read_csv\n'
            f'm = load_model({MODEL!r})\n'
            f'd = m.discretize()\n'
            f'assert d.G.shape[0] == 7 and m.observer_info(d) is None\n'
            f'rec = read_csv({str(flight / "flight.csv")!r}, m)\n'
            f'assert rec.N == 301\n'
            f'm.default_window()\n')
    mods = _modules(code, request.config.rootpath)
    assert 'modelerr_ros.core.expm' in mods
    assert not _scipy(mods), sorted(_scipy(mods))


def test_observer_model_imports_scipy_for_its_riccati_equation(request):
    """The other side: a Kalman predictor does import scipy.linalg (where it is used)."""
    code = (f'from modelerr_ros.core.model import load_model\n'
            f'm = load_model({OBSERVER_MODEL!r})\n'   # the file's gain is checked on loading
            f'assert m.observer_info() is not None\n')
    mods = _modules(code, request.config.rootpath)
    assert 'scipy.linalg' in mods


def _compiled_kernel_and_highspy():
    """Tell whether the sensitivity kernel is compiled, and whether highspy is installed."""
    import importlib.util

    from modelerr_ros.core import sensitivity
    return sensitivity._kernels is not None, importlib.util.find_spec('highspy') is not None


def test_csv_commands_import_no_bag_stack(flight, request):
    """estimate, validate and monitor of CSV records: no bag stack, demos, plots or cluster."""
    csv, est = str(flight / 'flight.csv'), str(flight / 'est.json')
    runs = {'estimate': ['estimate', MODEL, csv, '-o', est],
            'validate': ['validate', MODEL, est, csv],
            'monitor': ['monitor', MODEL, est, csv, '-o', str(flight / 'iv.npz')]}
    for name, argv in runs.items():   # in this order: validate and monitor read the estimate
        mods = _modules(CLI.format(argv=argv), request.config.rootpath)
        assert not set(NEVER_FOR_CSV) & mods, (name, sorted(set(NEVER_FOR_CSV) & mods))
        if name == 'monitor':   # intervals only: neither the solver nor the LP
            assert not {'modelerr_ros.core.solver', 'modelerr_ros.core.lp',
                        'scipy.optimize'} & mods
        if name in ('validate', 'monitor'):   # no LP is solved: scipy.optimize stays out
            assert 'scipy.optimize' not in mods
        # the open-loop model: numpy's expm, the compiled recursion and (estimate) HiGHS
        # through highspy; scipy is the fallback of the last two, imported only when used
        kernel, highs = _compiled_kernel_and_highspy()
        if kernel and (highs or name != 'estimate'):
            assert not _scipy(mods), (name, sorted(_scipy(mods))[:5])
        else:
            assert _scipy(mods), name
