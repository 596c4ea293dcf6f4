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

"""The modelerr command line, run as a user runs it: a subprocess, exit codes, files."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest


def run(*args, cwd=None):
    return subprocess.run([sys.executable, '-m', 'modelerr_ros.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=cwd)


@pytest.fixture(scope='module')
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp('cli')
    from pathlib import Path
    model = Path(__file__).parents[1] / 'config' / 'f16_longitudinal.yaml'
    r = run('simulate', 'f16', '-o', d / 'train.csv', '--duration', 200, '--seed', 1)
    assert r.returncode == 0, r.stderr
    r = run('simulate', 'f16', '-o', d / 'damaged.csv', '--duration', 200, '--seed', 1,
            '--damage', 'M_de=0.5@100')
    assert r.returncode == 0, r.stderr
    r = run('estimate', model, d / 'train.csv', '-o', d / 'est.json')
    assert r.returncode == 0, r.stderr
    return {'dir': d, 'model': model, 'stdout': r.stdout}


def test_estimate_json_contract(files):
    est = json.loads((files['dir'] / 'est.json').read_text())
    for key in ('model', 'parameters', 'lp', 'coverage'):
        assert key in est
    for key in ('A', 'B', 'C', 'D', 'dt', 'states', 'inputs', 'outputs'):
        assert key in est['model']
    p = est['parameters'][0]
    assert set(p) >= {'name', 'matrix', 'row', 'col', 'nominal', 'correction', 'tolerance',
                      'variation'}
    assert set(est['lp']) >= {'status', 'objective', 'rows', 'rows_active', 'seconds'}
    assert est['coverage']['samples'] == 1001 and est['coverage']['outside'] == 0
    assert 'M_de' in files['stdout'] and 'tolerance' in files['stdout']
    # the corrected model carries the corrections
    q = [x['name'] for x in est['parameters']].index('M_q')
    nominal, corr = est['parameters'][q]['nominal'], est['parameters'][q]['correction']
    assert est['model']['A'][3][3] == pytest.approx(nominal + corr, rel=1e-12)


def test_monitor_training_flight_inside_and_damage_alarms(files):
    d = files['dir']
    r = run('monitor', files['model'], d / 'est.json', d / 'train.csv', '-o', d / 'iv.csv')
    assert r.returncode == 0, r.stderr
    assert 'first alarm: none' in r.stdout
    with open(d / 'iv.csv') as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert header[:5] == ['time', 'theta', 'theta_nominal', 'theta_lower', 'theta_upper']
    assert header[-1] == 'alarm'
    data = np.array(rows[1:], dtype=float)
    th, lo, hi = data[:, 1], data[:, 3], data[:, 4]
    assert np.all((th >= lo - 1e-12) & (th <= hi + 1e-12))
    r = run('monitor', files['model'], d / 'est.json', d / 'damaged.csv', '-o', d / 'iv2.csv')
    assert r.returncode == 0, r.stderr
    first = float(r.stdout.split('first alarm: ')[1].split(' s')[0])
    assert 100.0 <= first < 130.0, r.stdout


BAD_RUNS = [
    ('missing-model', ['estimate', 'nope.yaml', 'train.csv', '-o', 'x.json'],
     'model file .* does not exist'),
    ('missing-data', ['estimate', '{model}', 'nope.csv', '-o', 'x.json'],
     'data file .* does not exist'),
    ('bad-damage', ['simulate', 'f16', '-o', 'x.csv', '--damage', 'M_zz=0.5@3'],
     "'M_zz' is not an uncertain entry"),
    ('damage-syntax', ['simulate', 'f16', '-o', 'x.csv', '--damage', 'M_de'],
     'must look like NAME=FACTOR@T'),
    ('bad-k', ['monitor', '{model}', 'est.json', 'train.csv', '-o', 'x.csv', '-k', '0'],
     '--k must be >= 1'),
    ('not-an-estimate', ['monitor', '{model}', 'train.csv', 'train.csv', '-o', 'x.csv'],
     'not valid JSON'),
    ('negative-duration', ['simulate', 'f16', '-o', 'x.csv', '--duration', '-5'],
     'duration must be > 0'),
]


@pytest.mark.parametrize('args,match', [b[1:] for b in BAD_RUNS], ids=[b[0] for b in BAD_RUNS])
def test_bad_input_exit_2_one_line(files, args, match):
    import re
    args = [a.format(model=files['model']) for a in args]
    r = run(*args, cwd=files['dir'])
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert 'Traceback' not in r.stderr
    assert re.search(match, lines[0]), lines[0]


def test_estimate_for_another_model_is_refused(files, tmp_path):
    import yaml
    d = yaml.safe_load(open(files['model']))
    d['uncertain'] = d['uncertain'][:3]
    other = tmp_path / 'other.yaml'
    other.write_text(yaml.safe_dump(d))
    r = run('monitor', other, files['dir'] / 'est.json', files['dir'] / 'train.csv',
            '-o', tmp_path / 'x.csv')
    assert r.returncode == 2 and 'estimate has entries' in r.stderr


def test_missing_ros_packages_give_an_install_hint(tmp_path, f16_csv):
    """Without rclpy (a core-only install), ROS commands say what to install, in one line."""
    import subprocess
    import sys
    code = r"""
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('rclpy', 'rosbags'):
            raise ImportError('blocked for the test: ' + name, name=name)
sys.meta_path.insert(0, Block())
from modelerr_ros.cli import main
sys.exit(main(sys.argv[1:]))
"""
    csv = f16_csv(0, 5)   # any record: publish stops at the missing rclpy before it plays
    cfg = str(__import__('pathlib').Path(__file__).resolve().parents[1] / 'config'
              / 'signals.yaml')
    for argv, pkg in ((['publish', str(csv), '--signals', cfg], 'rclpy'),
                      (['bag-info', str(tmp_path)], 'rosbags')):
        r = subprocess.run([sys.executable, '-c', code, *argv], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2, r.stderr
        assert f"needs '{pkg}'" in r.stderr and 'pip install' in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and 'Traceback' not in r.stderr
