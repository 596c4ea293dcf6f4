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

"""``estimate --noise`` and the allowance an infeasible estimate on noisy data suggests."""

import json
import re

from modelerr_ros.cli import main
import numpy as np
import pytest
import yaml

MODEL = 'config/f16_longitudinal.yaml'


@pytest.fixture(scope='module')
def noisy(tmp_path_factory):
    d = tmp_path_factory.mktemp('noise')
    assert main(['simulate', 'f16', '-o', str(d / 'n.csv'), '--noise', '--seed', '1',
                 '--duration', '120']) == 0
    return d


def test_infeasible_noisy_estimate_suggests_a_working_allowance(noisy, capsys):
    assert main(['estimate', MODEL, str(noisy / 'n.csv'), '-o', str(noisy / 'a.json')]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'tolerance LP infeasible' in err
    m = re.search(r'--noise (\S+),? or', err)
    assert m, err
    suggested = m.group(1).rstrip(',')
    assert set(dict(p.split('=') for p in suggested.split(','))) <= {'theta', 'q', 'alpha'}
    assert main(['estimate', MODEL, str(noisy / 'n.csv'), '-o', str(noisy / 'a.json'),
                 '--noise', suggested]) == 0
    est = json.loads((noisy / 'a.json').read_text())
    assert est['coverage']['outside'] == 0


def test_noise_option_equals_the_model_file_key(noisy, tmp_path):
    nu = {'theta': 6e-4, 'q': 9e-4, 'alpha': 1.5e-3}
    spec = yaml.safe_load(open(MODEL).read())
    spec['noise'] = nu
    (tmp_path / 'm.yaml').write_text(yaml.safe_dump(spec))
    assert main(['estimate', str(tmp_path / 'm.yaml'), str(noisy / 'n.csv'), '-o',
                 str(tmp_path / 'file.json')]) == 0
    assert main(['estimate', MODEL, str(noisy / 'n.csv'), '-o', str(tmp_path / 'opt.json'),
                 '--noise', ','.join(f'{k}={v}' for k, v in nu.items())]) == 0
    a, b = (json.loads((tmp_path / f).read_text()) for f in ('file.json', 'opt.json'))
    # the same model numbers reach the same code: identical up to float formatting
    np.testing.assert_allclose([p['tolerance'] for p in a['parameters']],
                               [p['tolerance'] for p in b['parameters']], rtol=1e-12)
    assert b['noise'] == a['noise']


@pytest.mark.parametrize('value, match', [
    ('theta', 'write OUTPUT=VALUE pairs'),
    ('theta=x', 'write OUTPUT=VALUE pairs'),
    ('beta=1', "'beta' is not an output"),
    ('theta=-1', 'must be finite, >= 0'),
    ('theta=nan', 'must be finite, >= 0'),
    ('theta=1e13', 'noise allowance theta=10000000000000.0 must be finite, >= 0 and at most '
     '1e+12'),
], ids=['no-value', 'not-a-number', 'unknown-output', 'negative', 'nan', 'above-the-bound'])
def test_bad_noise_option(noisy, tmp_path, capsys, value, match):
    assert main(['estimate', MODEL, str(noisy / 'n.csv'), '-o', str(tmp_path / 'e.json'),
                 '--noise', value]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count('\n') == 1
    assert not (tmp_path / 'e.json').exists()
