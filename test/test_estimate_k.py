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
The estimate stores the alarm persistence ``k`` its margin and risk were set with.

``validate``, ``monitor`` and ``diagnose`` take it as their default ``-k``; another ``-k``, or
another ``--margin``, drops the stated false-alarm risk and says why. An older estimate
without ``k`` keeps the default 3.
"""

import json
from pathlib import Path
import re

from modelerr_ros import cli
import pytest

MODEL = str(Path(__file__).resolve().parents[1] / 'config' / 'f16_longitudinal.yaml')


@pytest.fixture(scope='module')
def cv(tmp_path_factory):
    d = tmp_path_factory.mktemp('k')
    files = []
    for seed in range(1, 6):
        files.append(str(d / f'f{seed}.csv'))
        assert cli.main(['simulate', 'f16', '-o', files[-1], '--duration', '60',
                         '--seed', str(seed)]) == 0
    assert cli.main(['estimate', MODEL, *files, '--cross-validate', '5', '-k', '10', '-o',
                     str(d / 'cv.json')]) == 0
    old = json.loads((d / 'cv.json').read_text())
    old.pop('k')
    (d / 'old.json').write_text(json.dumps(old))
    return d


def _run(argv, capsys):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    return out


def test_the_estimate_stores_its_k(cv):
    d = json.loads((cv / 'cv.json').read_text())
    assert d['k'] == 10 and d['false_alarm']['records'] == 5


@pytest.mark.parametrize('command, pattern', [
    (['validate', MODEL, 'cv.json', 'f3.csv'], r'estimate margin \S+, k=10\n'),
    (['monitor', MODEL, 'cv.json', 'f3.csv', '-o', 'iv.csv'], r'\(k=10, margin'),
    (['validate', MODEL, 'old.json', 'f3.csv'], r'estimate margin \S+, k=3\n'),
], ids=['validate', 'monitor', 'older-file-default-3'])
def test_the_default_k_is_the_estimates(cv, monkeypatch, capsys, command, pattern):
    monkeypatch.chdir(cv)
    assert re.search(pattern, _run(command, capsys))


def test_the_stated_risk_is_said_for_its_own_k_only(cv, monkeypatch, capsys):
    monkeypatch.chdir(cv)
    out = _run(['validate', MODEL, 'cv.json', 'f3.csv'], capsys)
    assert 'stated risk per record' in out and 'note:' not in out
    out = _run(['validate', MODEL, 'cv.json', 'f3.csv', '-k', '4'], capsys)
    assert 'note: -k 4 is not the k=10 the estimate was made with: its stated false-alarm ' \
        'risk does not hold for it and is dropped' in out
    assert 'stated risk per record' not in out and 'states no false-alarm risk' not in out
    out = _run(['validate', MODEL, 'cv.json', 'f3.csv', '-k', '10'], capsys)
    assert 'stated risk per record' in out


def test_a_margin_override_says_it_dropped_the_risk(cv, monkeypatch, capsys):
    monkeypatch.chdir(cv)
    out = _run(['validate', MODEL, 'cv.json', 'f3.csv', '--margin', '0.5'], capsys)
    assert 'no stated false-alarm risk (--margin 0.5 overrides the margin' in out
    assert 'the estimate states no false-alarm risk' not in out
