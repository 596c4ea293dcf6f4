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
Records started mid-flight: monitor, validate and diagnose use the same restart margin.

``--start-state estimate`` fits each record's state to a warm-up: such a start needs
``margin x restart.factor`` (docs/method.md, "The restart margin"). Every command that fits
records mid-flight uses it and says so; an estimate without a measured factor is said to have
none, when it is made and when it is used.
"""

import json
from pathlib import Path
import re

from modelerr_ros import cli
import pytest

MODEL = str(Path(__file__).resolve().parents[1] / 'config' / 'f16_longitudinal.yaml')


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp('start')
    assert cli.main(['simulate', 'f16', '-o', str(d / 'train.csv'), '--duration', '40',
                     '--seed', '1']) == 0
    assert cli.main(['simulate', 'f16', '-o', str(d / 'short.csv'), '--duration', '15',
                     '--seed', '2']) == 0
    assert cli.main(['estimate', MODEL, str(d / 'train.csv'), '-o', str(d / 'est.json')]) == 0
    return d


def _restart_margin(path: Path) -> float:
    d = json.loads(path.read_text())
    assert d['restart']['cuts'] > 0     # the 40 s flight has starts to measure the factor on
    return d['margin'] * d['restart']['factor']


@pytest.mark.parametrize('command', [
    ['validate', MODEL, 'est.json', 'train.csv'],
    ['diagnose', MODEL, 'est.json', 'train.csv', '--onset', '30'],
    ['monitor', MODEL, 'est.json', 'train.csv', '-o', 'iv.csv'],
], ids=['validate', 'diagnose', 'monitor'])
def test_every_command_uses_the_restart_margin_mid_flight(flights, monkeypatch, capsys,
                                                          command):
    monkeypatch.chdir(flights)
    code = cli.main(command + ['--start-state', 'estimate'])
    out, err = capsys.readouterr()
    assert code == 0, err
    m = re.search(r'margin (\S+) for records started mid-flight \(--start-state estimate\): '
                  r'the restart margin, estimate margin 1 x restart factor', out)
    assert m, out
    # printed with 6 significant digits
    assert float(m.group(1)) == pytest.approx(_restart_margin(flights / 'est.json'), rel=1e-5)


def test_validate_alarms_as_monitor_does_mid_flight(flights, monkeypatch, capsys):
    """The same margin: validate's alarm samples are monitor's on the same record."""
    monkeypatch.chdir(flights)
    assert cli.main(['monitor', MODEL, 'est.json', 'train.csv', '-o', 'iv2.csv',
                     '--start-state', 'estimate', '--margin', '0.2']) == 0
    mon = int(re.search(r'(\d+) alarm sample', capsys.readouterr().out).group(1))
    assert cli.main(['validate', MODEL, 'est.json', 'train.csv', '--start-state', 'estimate',
                     '--margin', '0.2']) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith(('train ', 'train* ')))
    assert int(row.split()[3]) == mon, out


def test_an_estimate_without_a_restart_factor_says_so(flights, monkeypatch, capsys):
    monkeypatch.chdir(flights)
    assert cli.main(['estimate', MODEL, 'short.csv', '-o', 'short.json']) == 0
    out = capsys.readouterr().out
    assert 'restart' not in json.loads((flights / 'short.json').read_text())
    lines = [ln for ln in out.splitlines() if ln.startswith('no restart factor')]
    assert len(lines) == 1 and 'monitored with the margin 1 only, measured on no start' in lines[0]
    assert cli.main(['monitor', MODEL, 'short.json', 'short.csv', '-o', 'ivs.csv',
                     '--start-state', 'estimate', '--warmup', '5']) == 0
    err = capsys.readouterr().err
    assert err.count('the estimate has no measured restart factor') == 1, err


def test_validate_does_not_count_the_warm_up_as_not_monitored(flights, monkeypatch, capsys):
    """The warm-up's outputs are masked on purpose: no rows in monitor, no count in validate."""
    monkeypatch.chdir(flights)
    assert cli.main(['validate', MODEL, 'est.json', 'train.csv', '--start-state',
                     'estimate']) == 0
    out, err = capsys.readouterr()
    assert re.search(r'overall: .*, 0 not monitored', out), out
    assert 'the first 100 samples (20 s, warm-up) of each record fit its state' in out
    assert 'not monitored' not in err, err
