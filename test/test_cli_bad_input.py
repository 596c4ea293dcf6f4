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
Bad input to the ``modelerr`` command line: a table of cases, each refused the same way.

Every case must exit 2 with exactly one line on stderr, no traceback, a message naming the
thing, and leave its folder exactly as it was (inputs byte-identical with the same mtime, no
output and no temporary file created). The cases run in-process (``cli.main`` returns the exit
code); a few also run through the real entry point in a subprocess. Then: the unusual but valid
inputs work (a BOM before the CSV header, a model with an exact integrator), outputs get the
umask's permissions, and a failed write leaves nothing behind.
"""

import io
import json
import os
from pathlib import Path
import re
import shutil
import stat
import subprocess
import sys
import threading

from modelerr_ros import cli
import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / 'config' / 'f16_longitudinal.yaml'
OBS_MODEL = REPO / 'config' / 'f16_observer.yaml'
PARAMS = REPO / 'config' / 'signals.yaml'


@pytest.fixture(scope='module')
def base(tmp_path_factory):
    """Make a folder with the model, a params file, a training CSV and its estimate."""
    d = tmp_path_factory.mktemp('base')
    shutil.copy(MODEL, d / 'model.yaml')
    shutil.copy(PARAMS, d / 'params.yaml')
    assert cli.main(['simulate', 'f16', '-o', str(d / 'train.csv'), '--duration', '40',
                     '--seed', '1']) == 0
    assert cli.main(['estimate', str(d / 'model.yaml'), str(d / 'train.csv'), '-o',
                     str(d / 'est.json')]) == 0
    # the model with its observer, and its estimate (a record longer than its settling)
    shutil.copy(OBS_MODEL, d / 'obs.yaml')
    assert cli.main(['simulate', 'f16', '-o', str(d / 'ntrain.csv'), '--duration', '300',
                     '--seed', '1', '--noise']) == 0
    assert cli.main(['estimate', str(d / 'obs.yaml'), str(d / 'ntrain.csv'), '-o',
                     str(d / 'est_obs.json')]) == 0
    return d


def _later(path: Path, seconds: float) -> str:
    """Return the CSV text of a record with its time column shifted by ``seconds``."""
    lines = path.read_text().splitlines()
    rows = [line.split(',') for line in lines[1:]]
    shifted = [','.join([repr(float(r[0]) + seconds)] + r[1:]) for r in rows]
    return '\n'.join([lines[0]] + shifted) + '\n'


def model_dict():
    return yaml.safe_load(MODEL.read_text())


def model_with(**changes):
    """Model YAML text with top-level keys changed (None deletes)."""
    d = model_dict()
    for k, v in changes.items():
        if v is None:
            d.pop(k, None)
        else:
            d[k] = v
    return yaml.safe_dump(d)


def model_edit(fn, path=MODEL):
    d = yaml.safe_load(path.read_text())
    fn(d)
    return yaml.safe_dump(d)


def obs_edit(fn):
    """Return the observer model's YAML text after ``fn`` changed its dictionary."""
    return model_edit(fn, OBS_MODEL)


def correction(**kw):
    return model_with(correction={'enabled': True, 'g': 0.01, 'iterations': 5, 'tol': 1e-6,
                                  **kw})


def big_model(n):
    d = model_dict()
    d['states'] = [f'x{i}' for i in range(n)]
    d['A'] = (-np.eye(n)).tolist()
    d['B'] = [[1.0]] * n
    d['C'] = [[1.0] + [0.0] * (n - 1)] * 3
    d['uncertain'] = [{'name': 'a0', 'matrix': 'A', 'row': 0, 'col': 0}]
    return json.dumps(d)   # JSON is YAML, and far faster to write


def alias_bomb():
    lines = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 9):
        prev, cur = chr(96 + i), chr(97 + i)
        lines.append(f'{cur}: &{cur} [' + ', '.join([f'*{prev}'] * 9) + ']')
    lines.append('states: *i')
    return '\n'.join(lines) + '\n'


def csv_text(base, fn):
    lines = (base / 'train.csv').read_text().splitlines()
    return '\n'.join(fn(lines)) + '\n'


def _set_param(d, name, key, value):
    next(p for p in d['parameters'] if p['name'] == name)[key] = value


def _renominal(d, name, nominal):
    """Set a parameter's nominal, its correction moved so that the corrected value stays."""
    p = next(p for p in d['parameters'] if p['name'] == name)
    p['correction'] = p['nominal'] + p['correction'] - nominal
    p['nominal'] = nominal


def est_edit(base, fn, name='est.json'):
    d = json.loads((base / name).read_text())
    fn(d)
    return json.dumps(d)


# a false_alarm block as estimate --cross-validate writes it, for two records
FA = {'per_record': 0.2, 'per_hour': None, 'records': 2, 'method': 'order statistic of '
      'left-out scores', 'extrapolated': False, 'over': 'records'}


def gain_100(d):
    """Set every entry of the stored observer gain to 100 (Ad - L C then diverges)."""
    d['observer']['L'] = [[100.0] * len(row) for row in d['observer']['L']]


def params_edit(fn):
    d = yaml.safe_load(PARAMS.read_text())
    fn(d['/**']['ros__parameters'])   # the shipped params files are keyed /**
    return yaml.safe_dump(d)


def _set(d, path, value):
    keys = path.split('.')
    for k in keys[:-1]:
        d = d[k]
    d[keys[-1]] = value


E = 'estimate model.yaml train.csv -o out.json'
MON = 'monitor model.yaml est.json train.csv -o iv.csv'
OMON = 'monitor obs.yaml est_obs.json ntrain.csv -o iv.csv'
SIM = 'simulate f16 -o sim.csv --duration 5'

# id, argv, files {name: text | bytes | callable(base) -> text | bytes}, match (regex)
CASES = [
    # ---- fleet options (refused before any cluster is started)
    ('fleet-workers-zero', E + ' --workers 0', {}, r'--workers must be >= 1'),
    ('fleet-workers-and-dask', E + ' --workers 2 --dask tcp://127.0.0.1:1', {},
     r'--workers N .* or --dask ADDRESS .*not both'),
    ('fleet-skip-bad-alone', E + ' --skip-bad', {}, r'--skip-bad needs --workers N or --dask'),
    # ---- model files
    ('model-enabled-string', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': correction(enabled='false')}, r"correction\.enabled = 'false' must be true"),
    ('model-tol-negative', E.replace('model.yaml', 'm.yaml'), {'m.yaml': correction(tol=-1)},
     r'correction\.tol = -1'),
    ('model-iterations-float', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': correction(iterations=2.9)}, r'correction\.iterations = 2\.9 must be a whole'),
    ('model-iterations-string', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': correction(iterations='x')}, r'correction\.iterations'),
    ('model-integer-key', E.replace('model.yaml', 'm.yaml'), {'m.yaml': model_with(**{'1': 2})
                                                              .replace("'1'", '1')},
     r"unknown key\(s\) \['1'\]"),
    ('model-rapid-window-1e9', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with(rapid_window=10 ** 9)}, r'rapid_window .* out of range'),
    ('model-rapid-window-bool', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with(rapid_window=True)}, r'rapid_window .* whole number'),
    ('model-rapid-window-max-1e9', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with(rapid_window_max=10 ** 9)}, r'rapid_window_max'),
    ('model-A-1e308', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_edit(lambda d: d['A'][0].__setitem__(0, -1e308))},
     r'A\[0, 0\] = -1e\+308 is larger than'),
    ('model-dt-1e308', E.replace('model.yaml', 'm.yaml'), {'m.yaml': model_with(dt=1e308)},
     r'dt = .* is larger than|dt = .* invalid'),
    ('model-dt-string', E.replace('model.yaml', 'm.yaml'), {'m.yaml': model_with(dt='0.2')},
     r"dt = '0\.2' is not a number"),
    ('model-states-not-a-list', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with(states=5)}, r"'states' must be a list"),
    ('model-state-name-number', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with(states=[1, 2, 3, 4, 5])}, r"'states': 1 is not a name"),
    ('model-weight-bool', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_edit(lambda d: d['uncertain'][0].__setitem__('weight', True))},
     r'weight = True is not a number'),
    ('model-not-utf8', E.replace('model.yaml', 'm.yaml'), {'m.yaml': b'name: \xff\xfe\n'},
     r"model file 'm\.yaml' is not UTF-8"),
    ('model-deep-nesting', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': 'A: ' + '[' * 100000 + ']' * 100000 + '\n'}, r'(?i)nest'),
    ('model-alias-bomb', E.replace('model.yaml', 'm.yaml'), {'m.yaml': alias_bomb()},
     r'aliases .* are not allowed'),
    ('model-huge-field', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with(time_domain='x' * 200000)}, r'time_domain .*chars'),
    ('model-file-over-limit', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': '#' * (17 * 2 ** 20) + '\n'}, r'over the 16 MB limit'),
    # one state over the limit (the refusal does not depend on how far over; 400 states took
    # 4 s of YAML parsing for the same message)
    ('model-101-states', E.replace('model.yaml', 'm.yaml'), {'m.yaml': big_model(101)},
     r'101 states; the limit is 100'),
    ('model-not-a-mapping', E.replace('model.yaml', 'm.yaml'), {'m.yaml': '- 1\n- 2\n'},
     r'must be a YAML mapping'),
    ('model-missing', 'estimate nope.yaml train.csv -o out.json', {},
     r"model file 'nope\.yaml' does not exist"),
    # a key given twice: refused, not the last one winning
    ('model-duplicate-A', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with() + 'A: [[1]]\n'},
     r"model file 'm\.yaml': key 'A' appears twice in one mapping \(lines \d+ and \d+\)"),
    ('model-duplicate-uncertain', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with() + 'uncertain: []\n'}, r"key 'uncertain' appears twice"),
    ('model-duplicate-in-entry', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with(uncertain=[{'name': 'X_V', 'matrix': 'A', 'row': 0, 'col': 0}])
      .replace('row: 0', 'row: 0\n  row: 1')}, r"key 'row' appears twice"),
    ('model-duplicate-flow-style', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with(correction={'enabled': True}).replace(
         'enabled: true', 'enabled: true\n  enabled: false')}, r"key 'enabled' appears twice"),
    # numbers YAML 1.1 reads otherwise than written: refused, as in CSV cells
    ('model-octal-x0', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with() + 'x0: [0, 0, 0, 0, 0100]\n'},
     r"'0100' on line \d+ is not a plain decimal number \(YAML 1\.1 reads leading zeros as "
     r'octal'),
    ('model-underscore', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with().replace('dt: 0.2', 'dt: 0_2')}, r"'0_2' on line \d+ is not a plain"),
    ('model-base-60', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with().replace('dt: 0.2', 'dt: 1:00')}, r"'1:00' on line \d+ is not a"),
    ('params-duplicate', 'simulate f16 --bag b --duration 5 --signals p.yaml',
     {'p.yaml': params_edit(lambda p: None) + '/**:\n  ros__parameters: {}\n'},
     r"params file 'p\.yaml': key '/\*\*' appears twice"),
    ('estimate-duplicate-tolerance', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: (b / 'est.json').read_text().replace(
         '"tolerance":', '"tolerance": 0.5, "tolerance":', 1)},
     r"estimate file 'e\.json': key 'tolerance' appears twice in one object \(the object "
     r"named 'X_V'\)"),
    ('estimate-duplicate-top-level', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: (b / 'est.json').read_text().replace('{', '{"margin": 9, ', 1)},
     r"key 'margin' appears twice in one object; keep one"),
    # strict types: strings, bools or null where numbers belong; names that are not names
    ('model-A-quoted-number', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_edit(lambda d: d['A'][0].__setitem__(0, '-0.02'))},
     r"A\[0, 0\] = '-0\.02' is not a number"),
    ('model-A-bool', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_edit(lambda d: d['A'][1].__setitem__(1, True))},
     r'A\[1, 1\] = True is not a number'),
    ('model-entry-name-space', E.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_edit(lambda d: d['uncertain'][2].__setitem__('name', 'Z alpha'))},
     r"uncertain\[2\]: name 'Z alpha' is not a name"),
    ('model-without-name', E.replace('model.yaml', 'm.yaml'), {'m.yaml': model_with(name=None)},
     r"model file 'm\.yaml': key 'name' is missing"),
    # numbers as a CSV reader takes them, not Python's float()/int() extras
    ('margin-underscore', MON + ' --margin 1_5', {}, r"argument --margin: '1_5' is not a number"),
    ('k-other-script', MON + ' -k \u0663', {}, r"argument -k: '\u0663' is not a whole number"),
    ('duration-fullwidth', SIM.replace('5', '\uff15'), {},
     r"argument --duration: '\uff15' is not a number"),
    ('noise-underscore', E + ' --noise theta=1_0,q=1e-3,alpha=1e-3', {},
     r'--noise .*: write OUTPUT=VALUE pairs'),
    ('faulty-onset-underscore', 'validate model.yaml est.json --faulty train.csv@3_0', {},
     r"--faulty 'train\.csv@3_0': expected FILE or FILE@ONSET_SECONDS"),
    ('damage-not-a-number', SIM + ' --damage M_de=.7e@1', {},
     r"damage 'M_de=\.7e@1': FACTOR and T must be numbers"),
    ('fault-not-a-number', SIM + ' --fault q:bias=1e@1', {},
     r"fault 'q:bias=1e@1': VALUE and T must be numbers"),
    ('damage-twice-at-one-time', SIM + ' --damage M_de=0.7@1 --damage M_de=0.5@1', {},
     r'--damage changes M_de@1 twice at one time'),
    ('fault-twice-at-one-time', SIM + ' --fault q:bias=0.1@1 --fault q:drift=0.1@1', {},
     r'--fault changes q@1 twice at one time'),
    ('fault-overflows', SIM + ' --fault q:bias=1e13@1', {},
     r'the faulty flight diverges \(values overflow\): use a fault value'),
    ('estimate-without-parameters', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d.pop('parameters'))},
     r"e\.json: malformed estimate \(key 'parameters' is missing\)"),
    ('arguments-swapped', 'monitor est.json model.yaml train.csv -o iv.csv', {},
     r"'est\.json' is a modelerr estimate file, not a model file: give the model YAML first"),
    ('estimate-tolerance-string', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['parameters'][1].update(tolerance='0.1'))},
     r"e\.json: parameters\[1\] \('Z_V'\) tolerance = '0\.1' is not a number"),
    ('estimate-correction-bool', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['parameters'][0].update(correction=False))},
     r"parameters\[0\] \('X_V'\) correction = False is not a number"),
    ('estimate-row-float', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['parameters'][0].__setitem__('row', 0.0))},
     r"parameters\[0\] \('X_V'\) row = 0\.0 is not a whole number"),
    ('estimate-margin-string', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d.__setitem__('margin', '2'))},
     r"e\.json: margin = '2' is not a number"),
    ('estimate-noise-string', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['noise'].__setitem__('q', '1e-3'))},
     r"e\.json: noise\[q\] = '1e-3' is not a number"),
    ('estimate-model-matrix-string', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['model']['A'][0].__setitem__(0, '-0.02'))},
     r"A\[0, 0\] = '-0\.02' is not a number"),
    # ---- CSV records
    ('csv-duplicate-column', E.replace('train.csv', 'd.csv'),
     {'d.csv': lambda b: csv_text(b, lambda ls: [ls[0] + ',theta']
                                  + [x + ',1.0' for x in ls[1:]])},
     r"column\(s\) \['theta'\] appear more than once"),
    ('csv-row-longer-than-header', E.replace('train.csv', 'd.csv'),
     {'d.csv': lambda b: csv_text(b, lambda ls: ls[:2] + [ls[2] + ',7'] + ls[3:])},
     r'line 3 has 6 fields, the header has 5'),
    ('csv-not-utf8', E.replace('train.csv', 'd.csv'),
     {'d.csv': lambda b: (b / 'train.csv').read_bytes().replace(b'time', b'ti\xffme', 1)},
     r'd\.csv.*not UTF-8'),
    ('csv-huge-field', E.replace('train.csv', 'd.csv'),
     {'d.csv': lambda b: csv_text(b, lambda ls: ls[:2] + ['1' * 300000 + ls[2]] + ls[3:])},
     r'not a readable CSV \(field larger than field limit'),
    ('csv-1e308-value', E.replace('train.csv', 'd.csv'),
     {'d.csv': lambda b: csv_text(b, lambda ls: ls[:3] + [re.sub(r',[^,]+$', ',1e308', ls[3])]
                                  + ls[4:])},
     r'line 4 has a output value larger than 1e\+12|line 4 has an? \w+ value larger'),
    ('csv-nan-value', E.replace('train.csv', 'd.csv'),
     {'d.csv': lambda b: csv_text(b, lambda ls: ls[:3] + [re.sub(r',[^,]+$', ',nan', ls[3])]
                                  + ls[4:])},
     r"d\.csv': line 4, column 'alpha': the output value nan is not finite"),
    ('csv-empty', E.replace('train.csv', 'd.csv'), {'d.csv': ''}, r'the file is empty'),
    # ---- estimate files
    ('estimate-of-other-entries', MON.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_edit(lambda d: d.__setitem__('uncertain', d['uncertain'][:3]))},
     r'the estimate has entries'),
    ('estimate-of-other-name', MON.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_with(name='another_aircraft')},
     r"made for model 'f16_longitudinal', not for 'another_aircraft'"),
    ('estimate-of-other-fixed-entry', MON.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_edit(lambda d: d['A'][0].__setitem__(2, -32.0))},
     r"estimate's A differs from the model's"),
    ('validate-estimate-of-other-model', 'validate m.yaml est.json train.csv',
     {'m.yaml': model_edit(lambda d: d['A'][0].__setitem__(2, -32.0))},
     r"estimate's A differs"),
    ('estimate-noise-nan', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['noise'].__setitem__('theta', float('nan')))},
     r'not valid JSON \(NaN is not a number JSON allows'),
    ('estimate-noise-negative', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['noise'].__setitem__('theta', -1.0))},
     r'noise allowances must be finite, >= 0 and at most 1e\+12'),
    ('estimate-noise-1e300', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['noise'].update(theta=1e300, q=1e300))},
     r'noise allowances must be finite, >= 0 and at most 1e\+12, got \[1e\+300'),
    ('estimate-window-zero', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d.__setitem__('window', 0))},
     r'window 0 must be a whole number'),
    ('estimate-window-1e9', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d.__setitem__('window', 10 ** 9))},
     r'window 1000000000 must be'),
    ('estimate-parameter-moved', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['parameters'][0].__setitem__('row', 4))},
     r"parameter 'X_V' is A\[4,0\], its model entry A\[0,0\]"),
    # ---- the estimate must agree with the model on all the intervals depend on
    ('estimate-gain-diverges', OMON.replace('est_obs.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, gain_100, 'est_obs.json')},
     r'e\.json: observer\.L gives Ad - L C a spectral radius of [\d.]+ >= 1 \(the predictor '
     r'diverges'),
    ('validate-estimate-gain-diverges', 'validate obs.yaml e.json ntrain.csv',
     {'e.json': lambda b: est_edit(b, gain_100, 'est_obs.json')},
     r'observer\.L gives Ad - L C a spectral radius'),
    ('estimate-gain-nan-allowance', OMON.replace('est_obs.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['observer']['noise_allowance'].__setitem__(
         'q', -1.0), 'est_obs.json')},
     r'observer\.noise_allowance must be finite and >= 0'),
    ('estimate-gain-text', OMON.replace('est_obs.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['observer']['L'][0].__setitem__(0, '0.1'),
                                   'est_obs.json')},
     r"e\.json: observer\.L holds '0\.1', which is not a number"),
    ('estimate-gain-bool', OMON.replace('est_obs.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['observer']['L'][1].__setitem__(0, True),
                                   'est_obs.json')},
     r'observer\.L holds True, which is not a number'),
    ('estimate-gain-edited', OMON.replace('est_obs.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['observer'].__setitem__(
         'L', [[0.5 * v for v in row] for row in d['observer']['L']]), 'est_obs.json')},
     r'e\.json: observer\.L is not the gain its observer settings give \(kind kalman; '
     r'largest difference'),
    ('estimate-allowance-1e300', OMON.replace('est_obs.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['observer']['noise_allowance'].__setitem__(
         'q', 1e300), 'est_obs.json')},
     r'observer\.noise_allowance is not what the observer settings give'),
    ('estimate-settle-edited', OMON.replace('est_obs.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['observer'].__setitem__(
         'settle_samples', 1000), 'est_obs.json')},
     r'observer\.settle_samples 1000 or observer\.noise_allowance is not what the observer '
     r'settings give \(\d+ samples\)'),
    ('estimate-noise-not-the-allowance', OMON.replace('est_obs.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['noise'].__setitem__(
         'theta', 2 * d['noise']['theta']), 'est_obs.json')},
     r"noise \[.*\] is not the observer's noise_allowance"),
    ('estimate-noise-output-missing', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['noise'].pop('alpha'))},
     r"noise must give a value for each of \['theta', 'q', 'alpha'\] and nothing else"),
    ('estimate-allowance-unknown-output', OMON.replace('est_obs.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['observer']['noise_allowance'].__setitem__(
         'beta', 0.1), 'est_obs.json')},
     r"observer\.noise_allowance must give a value for each of \['theta', 'q', 'alpha'\]"),
    ('model-x0-differs', MON.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_edit(lambda d: d.__setitem__('x0', [0.0, 0.01, 0.0, 0.0, 0.0]))},
     r"the estimate has x0 \[0\.0, 0\.0, .*\], the model \[0\.0, 0\.01, .*\] \(state 'alpha' "
     r'differs\)'),
    ('estimate-x0-differs', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['model'].__setitem__(
         'x0', [5.0, 0.0, 0.0, 0.0, 0.0]))},
     r"the estimate has x0 \[5\.0, .*\(state 'Vt' differs\)"),
    ('model-entry-nominal-differs', MON.replace('model.yaml', 'm.yaml'),
     {'m.yaml': model_edit(lambda d: d['A'][0].__setitem__(0, -0.03))},
     r"entry 'X_V' \(A\[0,0\]\) has the nominal -0\.02\d* in the estimate, -0\.03 in the model"),
    # the nominal moved with the correction kept in step (the corrected value unchanged): a
    # consistent estimate of another nominal model
    ('estimate-entry-nominal-differs', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: _renominal(d, 'M_de', -0.2))},
     r"entry 'M_de' \(B\[3,0\]\) has the nominal -0\.2 in the estimate"),
    # a parameter's nominal or correction that the model block does not hold: an edited file
    ('estimate-parameter-disagrees', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: next(
         p for p in d['parameters'] if p['name'] == 'M_de').__setitem__('nominal', -0.2))},
     r"e\.json: parameter 'M_de': nominal \+ correction = -0\.2\d*, but the model block "
     r'holds -0\.18\d* at B\[3,0\]: the parameters and the model do not agree'),
    ('estimate-correction-huge', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: _set_param(d, 'Z_alpha', 'correction', 1e300))},
     r"parameter 'Z_alpha' correction 1e\+300 is larger than 1e\+12"),
    ('estimate-variation-differs', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: _set_param(d, 'Z_alpha', 'variation', 'fast'))},
     r"parameter 'Z_alpha' variation 'fast', the model block says 'slow'"),
    ('model-has-observer-estimate-not', MON.replace('model.yaml', 'm.yaml'),
     {'m.yaml': obs_edit(lambda d: d.__setitem__('name', 'f16_longitudinal'))},
     r'the model has an observer, the estimate has none \(open loop\)'),
    ('estimate-has-observer-model-not', OMON.replace('obs.yaml', 'm.yaml'),
     {'m.yaml': model_edit(lambda d: d.__setitem__('name', 'f16_longitudinal_observer'))},
     r'the estimate has an observer, the model has none'),
    ('observer-kind-differs', OMON.replace('obs.yaml', 'm.yaml'),
     {'m.yaml': obs_edit(lambda d: d.__setitem__('observer', {
         'kind': 'gain', 'L': [[0.0] * 3 for _ in range(5)]}))},
     r'the estimate has an observer of kind kalman, the model of kind gain'),
    ('observer-sensor-noise-differs', 'validate m.yaml est_obs.json ntrain.csv',
     {'m.yaml': obs_edit(lambda d: d['observer']['sensor_noise'].__setitem__('q', 1e-3))},
     r"the estimate has observer\.sensor_noise \{.*'q': 0\.0003.*\}, the model \{.*'q': 0\.001"),
    ('observer-process-scale-differs', OMON.replace('obs.yaml', 'm.yaml'),
     {'m.yaml': obs_edit(lambda d: d['observer'].__setitem__('process_scale', 1e-5))},
     r'the estimate has observer\.process_scale'),
    ('estimate-deep-json', MON.replace('est.json', 'e.json'),
     {'e.json': '[' * 200000 + ']' * 200000}, r'nested too deeply'),
    ('estimate-not-utf8', MON.replace('est.json', 'e.json'), {'e.json': b'{"a": "\xff"}'},
     r'not UTF-8'),
    # ---- numbers on the command line
    ('duration-nan', SIM.replace('5', 'nan'), {}, r'--duration must be > 0 .*\(got nan\)'),
    ('duration-inf', SIM.replace('5', 'inf'), {}, r'--duration must be .*\(got inf\)'),
    ('duration-1e8', SIM.replace('5', '1e8'), {}, r'--duration must be > 0 and <= 36000'),
    ('seed-negative', SIM + ' --seed -1', {}, r'--seed must be >= 0'),
    ('start-nan', SIM + ' --start nan', {}, r'--start must be >= 0'),
    ('window-1e9-text', E + ' --window 1e9', {},
     r"argument --window: '1e9' is not a whole number: write decimal digits"),
    ('window-1e9', E + ' --window 1000000000', {}, r'--window must be >= 1 and <= 10000'),
    ('warmup-inf', E + ' --start-state estimate --warmup inf', {}, r'--warmup must be > 0'),
    ('k-zero', MON + ' -k 0', {}, r'--k must be >= 1'),
    ('faulty-onset-nan', 'validate model.yaml est.json train.csv --faulty train.csv@nan', {},
     r"--faulty 'train\.csv@nan': the onset must be a finite"),
    ('margin-nan', MON + ' --margin nan', {}, r'--margin must be >= 0'),
    ('publish-rate-nan', 'publish train.csv --signals params.yaml --rate nan', {},
     r'--rate must be >= 0'),
    ('replay-rate-inf', 'replay nobag --rate inf', {}, r'--rate must be'),
    ('demo-rate-nan', 'demo mission --out demo --rate nan', {}, r'--rate must be'),
    ('damage-1e308', SIM + ' --damage M_de=1e308@1', {}, r'FACTOR must be finite and at most'),
    ('damage-diverges', 'simulate f16 -o sim.csv --duration 60 --damage M_q=-100@1', {},
     r'the damaged flight diverges'),
    ('warmup-longer-than-record', OMON.replace('ntrain', 'train') + ' --start-state estimate '
     '--warmup 100000', {},
     r"record 'train' has 201 samples, not more than the warm-up"),
    ('cross-validate-one-record', E + ' --cross-validate 3', {},
     r'cross-validation needs at least 2 training records'),
    ('validate-nothing', 'validate model.yaml est.json', {}, r'nothing to validate'),
    ('bag-info-not-a-bag', 'bag-info train.csv', {}, r"bag 'train\.csv' cannot be opened"),
    ('call-node-not-a-name', 'call solve_now --node bad-name! --timeout 1', {},
     r"--node 'bad-name!' is not a ROS node name"),
    ('call-node-digit-first', 'call solve_now --node /f16/1estimator --timeout 1', {},
     r"--node '/f16/1estimator' is not a ROS node name"),
    ('unknown-option', E + ' --bogus', {}, r'unrecognized arguments: --bogus'),
    ('missing-output', 'estimate model.yaml train.csv', {},
     r'the following arguments are required: -o/--output'),
    # ---- outputs that are inputs
    ('output-is-data', 'estimate model.yaml train.csv -o train.csv', {},
     r"-o 'train\.csv' is also an input"),
    ('output-is-model', 'estimate model.yaml train.csv -o model.yaml', {},
     r"-o 'model\.yaml' is also an input"),
    ('output-is-data-other-spelling', 'estimate model.yaml train.csv -o sub/../train.csv',
     {'sub/keep': ''}, r'is also an input'),
    ('output-is-hard-link', 'estimate model.yaml train.csv -o link.csv',
     {'link.csv': lambda b: os.link(b / 'train.csv', b / 'link.csv')}, r'is also an input'),
    ('samples-file-is-input', 'estimate model.yaml out.samples.npz -o out.json',
     {'out.samples.npz': lambda b: (b / 'train.csv').read_text()},
     r"samples file 'out\.samples\.npz' is also an input"),
    ('output-is-folder', 'estimate model.yaml train.csv -o sub', {'sub/keep': ''},
     r"-o 'sub' is an existing folder"),
    ('monitor-output-is-estimate', 'monitor model.yaml est.json train.csv -o est.json', {},
     r"-o 'est\.json' is also an input"),
    ('monitor-output-is-data', 'monitor model.yaml est.json train.csv -o ./train.csv', {},
     r'is also an input'),
    ('simulate-bag-exists', 'simulate f16 -o s.csv --bag sub --duration 5', {'sub/keep': ''},
     r"--bag 'sub' is an existing folder"),
    ('simulate-output-is-bag', 'simulate f16 -o s.csv --bag s.csv --duration 5', {},
     r'-o and --bag are the same path'),
    ('simulate-output-is-params', 'simulate f16 -o params.yaml --duration 5 --bag b '
     '--signals params.yaml', {}, r"-o 'params\.yaml' is also an input"),
    # ---- inputs that would change the result silently
    ('estimate-same-record-twice', 'estimate model.yaml train.csv train.csv -o out.json', {},
     r"DATA 'train\.csv' is the same record as 'train\.csv' \(the same file\): give each "
     r'record once'),
    ('estimate-same-record-other-spelling',
     'estimate model.yaml train.csv sub/../train.csv -o out.json', {'sub/keep': ''},
     r'is the same record as .*\(the same file\)'),
    ('estimate-same-content', 'estimate model.yaml train.csv copy.csv -o out.json',
     {'copy.csv': lambda b: (b / 'train.csv').read_bytes()},
     r"DATA 'copy\.csv' is the same record as 'train\.csv' \(identical content\)"),
    ('estimate-calibrate-on-training-record', E + ' --calibrate ./train.csv', {},
     r"--calibrate '\./train\.csv' is the same record as the training record 'train\.csv'.*"
     r'held-out flights'),
    ('validate-faulty-is-healthy', 'validate model.yaml est.json train.csv --faulty '
     'train.csv@5', {},
     r"--faulty 'train\.csv' is the same record as the healthy record .*either healthy"),
    ('validate-faulty-twice', 'validate model.yaml est.json --faulty train.csv@5 copy.csv@9',
     {'copy.csv': lambda b: (b / 'train.csv').read_bytes()},
     r"--faulty 'copy\.csv' is the same record as 'train\.csv' \(identical content\)"),
    ('noise-key-twice', E + ' --noise theta=1e-3,q=1e-3,theta=2e-3', {},
     r"--noise names 'theta' twice \(theta=0\.001 and theta=0\.002\): give each output once"),
    ('noise-key-twice-across-options', E + ' --noise theta=1e-3 --noise q=1e-3,theta=2e-3', {},
     r"--noise names 'theta' twice"),
    ('faulty-onset-past-end', 'validate model.yaml est.json --faulty train.csv@250', {},
     r"--faulty 'train\.csv@250': the onset 250 s is after the end of record 'train' \(40 s"),
    ('warmup-not-the-restart-one', 'monitor model.yaml est.json train.csv -o iv.csv '
     '--start-state estimate --warmup 10', {},
     r"--warmup 10 s \(50 samples\) is not the warm-up the estimate's restart factor was "
     r'measured with \(100 samples, 20 s\): give --warmup 20, or estimate again with --warmup 10'),
    ('validate-warmup-not-the-restart-one', 'validate model.yaml est.json train.csv '
     '--start-state estimate --warmup 5', {}, r'--warmup 5 s \(25 samples\) is not the warm-up'),
    ('warmup-shorter-than-the-state-fit', 'validate model.yaml est.json train.csv '
     '--start-state estimate --warmup 0.1', {},
     r'--warmup 0\.1 s is 1 sample\(s\) of 0\.2 s: fitting the 5 states from 3 output\(s\) '
     r'needs at least 2 samples'),
    # the same samples in other bytes: compared by value
    ('record-copy-crlf', 'estimate model.yaml train.csv crlf.csv -o e.json',
     {'crlf.csv': lambda d: (d / 'train.csv').read_bytes().replace(b'\n', b'\r\n')},
     r"DATA 'crlf\.csv': record 'crlf' and record 'train' \('train\.csv'\): 'crlf' holds the "
     r"same samples as 'train' \(201 samples; compared by value, not bytes\): give each record "
     r'once'),
    ('record-truncated-copy', 'estimate model.yaml head.csv train.csv -o e.json',
     {'head.csv': lambda d: ''.join((d / 'train.csv').read_text().splitlines(True)[:150])},
     r"'head' holds samples 0-148 of 'train' \(201 samples"),
    ('record-stretch-shifted', 'estimate model.yaml train.csv mid.csv -o e.json',
     {'mid.csv': lambda d: _later(d / 'train.csv', 500.0).split('\n', 1)[0] + '\n'
      + '\n'.join(_later(d / 'train.csv', 500.0).splitlines()[50:120]) + '\n'},
     r"'mid' holds samples 49-118 of 'train'"),
    ('validate-faulty-is-a-healthy-copy', 'validate model.yaml est.json train.csv --faulty '
     'crlf.csv@10',
     {'crlf.csv': lambda d: (d / 'train.csv').read_bytes().replace(b'\n', b'\r\n')},
     r"--faulty 'crlf\.csv': .*'crlf' holds the same samples as 'train' .*: a record is either "
     r'healthy \(DATA\) or faulty \(--faulty\)'),
    ('calibrate-on-a-truncated-copy', 'estimate model.yaml train.csv --calibrate head.csv '
     '-o e.json',
     {'head.csv': lambda d: ''.join((d / 'train.csv').read_text().splitlines(True)[:150])},
     r"--calibrate 'head\.csv': .*'head' holds samples 0-148 of 'train' .*: calibrate on "
     r'held-out flights the estimate is not made from'),
    # hand-edited estimate numbers: the CLI's --margin bound, and blocks that contradict it
    ('estimate-margin-1e200', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d.__setitem__('margin', 1e200))},
     r'e\.json: margin 1e\+200 must be finite, >= 0 and at most 1e\+12'),
    ('estimate-tolerance-1e300', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d['parameters'][0].__setitem__('tolerance',
                                                                               1e300))},
     r"tolerances must be finite, >= 0 and at most 1e\+12 \(entry \['X_V'\]\)"),
    ('estimate-false-alarm-records-contradict', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d.__setitem__('false_alarm', dict(
         FA, records=500)))},
     r'false_alarm\.records 500 contradicts the 1 training record\(s\) the estimate lists'),
    ('estimate-false-alarm-without-cross-validation', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d.__setitem__('false_alarm', FA))},
     r'false_alarm\.records 2 contradicts the 1 training record\(s\)'),
    ('estimate-false-alarm-unknown-key', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d.__setitem__('false_alarm', dict(
         FA, alpha=0.05)))}, r'false_alarm must be an object with exactly'),
    ('estimate-false-alarm-without-margin', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: (d.__setitem__('false_alarm', FA),
                                                 d.pop('margin')))},
     r'a false_alarm block without the margin it was stated for'),
    ('estimate-k-quoted', MON.replace('est.json', 'e.json'),
     {'e.json': lambda b: est_edit(b, lambda d: d.__setitem__('k', '10'))},
     r"e\.json: k = '10' is not a whole number"),
    ('faulty-onset-before-start', 'validate model.yaml est.json --faulty late.csv@100',
     {'late.csv': lambda d: _later(d / 'train.csv', 1000.0)},
     r"--faulty 'late\.csv@100': the onset 100 s is before the start of record 'late' "
     r'\(1000 s; it ends at 1040 s\)'),
    ('plot-end-nan', 'plot iv.csv --end nan', {}, r'--end must be >= -1e\+09 .*\(got nan\)'),
    ('replay-end-nan', 'replay nobag --end nan', {}, r'--end must be >= 0'),
    ('estimate-warmup-without-start-state', E + ' --warmup 5', {},
     r'--warmup 5 has no effect without --start-state estimate'),
    ('monitor-warmup-without-start-state', MON + ' --warmup 5', {},
     r'--warmup 5 has no effect without --start-state estimate'),
    ('validate-warmup-without-start-state', 'validate model.yaml est.json train.csv --warmup 5',
     {}, r'--warmup 5 has no effect'),
    ('validate-start-state-with-workers', 'validate model.yaml est.json train.csv '
     '--start-state estimate --workers 2', {},
     r'--start-state estimate cannot be combined with --workers or --dask in validate yet'),
    ('damage-past-the-flight', 'simulate f16 -o sim.csv --damage M_de=0.7@900', {},
     r"--damage 'M_de=0\.7@900': the damage time 900 s is not before the end of the 500 s "
     r'flight'),
    ('damage-at-the-end', SIM + ' --damage M_de=0.7@5', {}, r'not before the end of the 5 s'),
    ('csv-every-second-row', E.replace('train.csv', 'd.csv'),
     {'d.csv': lambda b: csv_text(b, lambda ls: ls[:1] + ls[1::2])},
     r'time step 0\.4 s is not the model dt 0\.2 s; resample'),
    # ---- params files (signals)
    ('params-scale-nan', 'simulate f16 --bag b --duration 5 --signals p.yaml',
     {'p.yaml': params_edit(lambda p: _set(p, 'signals.theta.scale', float('nan')))},
     r'signals\.theta\.scale = nan must be finite'),
    ('params-scale-bool', 'simulate f16 --bag b --duration 5 --signals p.yaml',
     {'p.yaml': params_edit(lambda p: _set(p, 'signals.theta.scale', True))},
     r'signals\.theta\.scale = True is not a number'),
    ('params-type-not-ros', 'simulate f16 --bag b --duration 5 --signals p.yaml',
     {'p.yaml': params_edit(lambda p: _set(p, 'signals.q.type', 'this/msg/Imu'))},
     r"'this' is not an installed ROS interface package"),
    ('params-alias', 'simulate f16 --bag b --duration 5 --signals p.yaml',
     {'p.yaml': 'x: &a {ros__parameters: {}}\ny: *a\n'}, r'aliases .* are not allowed'),
    ('params-sampling-nan', 'simulate f16 --bag b --duration 5 --signals p.yaml',
     {'p.yaml': params_edit(lambda p: _set(p, 'sampling.max_gap_s', float('nan')))},
     r'sampling\.max_gap_s = nan must be finite'),
]


def snapshot(d: Path) -> dict:
    """Every file under ``d`` (hidden ones too): bytes and mtime."""
    return {str(p.relative_to(d)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(d.rglob('*')) if p.is_file()}


def prepare(base: Path, d: Path, files: dict) -> None:
    for name in ('model.yaml', 'params.yaml', 'train.csv', 'est.json', 'est.samples.npz',
                 'obs.yaml', 'ntrain.csv', 'est_obs.json'):
        shutil.copy2(base / name, d / name)
    for name, content in files.items():
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        if callable(content):
            content = content(d)
            if content is None:
                continue
        if isinstance(content, bytes):
            (d / name).write_bytes(content)
        else:
            (d / name).write_text(content)


def check_refused(code, err, match, before, after):
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err[:2000]
    assert 'Traceback' not in err
    assert lines[0].startswith('modelerr: error: '), lines[0]
    assert len(lines[0]) <= 700, f'{len(lines[0])} characters'
    assert re.search(match, lines[0]), lines[0]
    assert before.keys() == after.keys(), 'files created or removed: ' + str(
        sorted(set(before) ^ set(after)))
    changed = [k for k in before if before[k] != after[k]]
    assert not changed, f'files changed: {changed}'


def test_at_least_40_cases():
    assert len(CASES) >= 40
    assert len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize('argv,files,match', [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_in_process(base, tmp_path, monkeypatch, capsys, argv, files, match):
    prepare(base, tmp_path, files)
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    code = cli.main(argv.split())
    out, err = capsys.readouterr()
    check_refused(code, err, match, before, snapshot(tmp_path))


SUBPROCESS = ('model-alias-bomb', 'csv-duplicate-column', 'duration-nan', 'output-is-data',
              'window-1e9-text', 'estimate-of-other-fixed-entry', 'estimate-gain-diverges')


def entry_point():
    exe = Path(sys.executable).with_name('modelerr')
    return [str(exe)] if exe.exists() else [sys.executable, '-m', 'modelerr_ros.cli']


@pytest.mark.parametrize('case', SUBPROCESS)
def test_bad_input_real_entry_point(base, tmp_path, case):
    """The installed ``modelerr`` script gives the same exit code, line and untouched files."""
    argv, files, match = {c[0]: c[1:] for c in CASES}[case]
    prepare(base, tmp_path, files)
    before = snapshot(tmp_path)
    r = subprocess.run(entry_point() + argv.split(), capture_output=True, text=True,
                       cwd=tmp_path, timeout=120)
    check_refused(r.returncode, r.stderr, match, before, snapshot(tmp_path))


def test_bag_with_a_non_ros_type_imports_nothing(tmp_path):
    """A bag whose type is ``this/msg/Imu`` is refused; the module ``this`` is never run."""
    from rosbags.rosbag2 import Writer

    with Writer(tmp_path / 'bag', version=9) as w:
        c = w.add_connection('/imu', 'this/msg/Imu', msgdef='float64 x',
                             rihs01='RIHS01_' + '0' * 64)
        w.write(c, 1000, bytes(12))
    before = snapshot(tmp_path)
    r = subprocess.run(entry_point() + ['replay', str(tmp_path / 'bag'), '--rate', '0',
                                        '--quiet'],
                       capture_output=True, text=True, timeout=120)
    check_refused(r.returncode, r.stderr, r"'this' is not an installed ROS interface package",
                  before, snapshot(tmp_path))
    assert 'Zen of Python' not in r.stdout   # what importing `this` prints


@pytest.mark.parametrize('fail', [False, True], ids=['complete', 'failed'])
def test_simulated_bag_appears_only_when_complete(tmp_path, monkeypatch, capsys, fail):
    """``simulate --bag`` writes in a hidden folder; the bag's name appears only when closed."""
    monkeypatch.chdir(tmp_path)
    if fail:
        real = cli.record_messages   # the name the command line calls (imported at its top)

        def fail_midway(*a, **kw):
            for i, item in enumerate(real(*a, **kw)):
                if i == 100:
                    raise OSError(28, 'No space left on device')
                yield item
        monkeypatch.setattr(cli, 'record_messages', fail_midway)
    code = cli.main(['simulate', 'f16', '--bag', 'b', '-o', 'b.csv', '--duration', '10'])
    err = capsys.readouterr().err
    if fail:
        assert code == 2 and 'No space left on device' in err
        assert list(tmp_path.iterdir()) == []   # no bag, no CSV, no hidden folder
    else:
        assert code == 0, err
        assert sorted(p.name for p in tmp_path.iterdir()) == ['b', 'b.csv']
        assert cli.main(['bag-info', 'b']) == 0
        # 51 samples on 4 topics, readable under the bag's own name
        assert 'storage: folder, 204 messages' in capsys.readouterr().out


# ---------------------------------------------------------------------- unusual but valid
def test_bom_before_the_header_is_read(base, tmp_path, monkeypatch, capsys):
    """A UTF-8 BOM (as spreadsheet programs write) gives the same estimate as without it."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / 'bom.csv').write_bytes(b'\xef\xbb\xbf' + (base / 'train.csv').read_bytes())
    assert cli.main(['estimate', str(base / 'model.yaml'), 'bom.csv', '-o', 'bom.json']) == 0
    a = json.loads((tmp_path / 'bom.json').read_text())
    b = json.loads((base / 'est.json').read_text())
    # same samples, same solver: equal to rounding of the LP (rtol 1e-9)
    np.testing.assert_allclose([p['tolerance'] for p in a['parameters']],
                               [p['tolerance'] for p in b['parameters']], rtol=1e-9)
    assert a['coverage']['samples'] == b['coverage']['samples']


@pytest.mark.parametrize('variation', ['slow', 'rapid'])
def test_exact_integrator_model_works(base, tmp_path, monkeypatch, capsys, variation):
    """A model with an exact integrator (eigenvalue 0): the rapid window is the cap."""
    monkeypatch.chdir(tmp_path)
    d = model_dict()
    d['A'][0][4] = d['A'][1][4] = 0.0   # altitude no longer feeds back: h is a pure integrator
    d['name'] = 'f16_integrator'
    d['rapid_window_max'] = 300
    (tmp_path / 'int.yaml').write_text(yaml.safe_dump(d))
    from modelerr_ros.core.model import load_model
    model = load_model(tmp_path / 'int.yaml')
    assert np.min(np.abs(np.linalg.eigvals(model.A))) == 0.0
    assert model.default_window() == 300
    assert cli.main(['estimate', 'int.yaml', str(base / 'train.csv'), '-o', 'int.json',
                     '--variation', variation]) == 0
    est = json.loads((tmp_path / 'int.json').read_text())
    assert est['window'] == 300 and est['coverage']['outside'] == 0
    assert cli.main(['monitor', 'int.yaml', 'int.json', str(base / 'train.csv'), '-o',
                     'iv.csv']) == 0
    assert 'first alarm: none' in capsys.readouterr().out


def test_outputs_get_the_umask_permissions(base, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    old = os.umask(0o022)
    try:
        assert cli.main(['estimate', str(base / 'model.yaml'), str(base / 'train.csv'), '-o',
                         'e.json']) == 0
        assert cli.main(['monitor', str(base / 'model.yaml'), 'e.json',
                         str(base / 'train.csv'), '-o', 'iv.csv']) == 0
    finally:
        os.umask(old)
    for name in ('e.json', 'e.samples.npz', 'iv.csv'):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ['e.json', 'e.samples.npz', 'iv.csv']


def test_failed_samples_write_leaves_the_old_pair(base, tmp_path, monkeypatch, capsys):
    """The estimate and its samples file are replaced together or not at all."""
    monkeypatch.chdir(tmp_path)
    for name in ('est.json', 'est.samples.npz'):
        shutil.copy2(base / name, tmp_path / name)
    before = snapshot(tmp_path)
    import modelerr_ros.core.stream as stream

    real = stream.np.savez

    def savez_then_fail(fh, **arrays):
        real(fh, **arrays)
        fh.write(b'partial')
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(stream.np, 'savez', savez_then_fail)
    code = cli.main(['estimate', str(base / 'model.yaml'), str(base / 'train.csv'), '-o',
                     'est.json', '--no-correction'])
    err = capsys.readouterr().err
    assert code == 2 and 'No space left on device' in err and len(err.splitlines()) == 1
    assert snapshot(tmp_path) == before   # the old estimate and samples, no temporary file


def test_failed_csv_write_leaves_no_partial_file(base, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    shutil.copy2(base / 'train.csv', tmp_path / 'old.csv')
    before = snapshot(tmp_path)
    import csv as csv_module
    from types import SimpleNamespace

    import modelerr_ros.core.records as records
    monkeypatch.setattr(records, 'csv', SimpleNamespace(
        writer=_Failing, reader=csv_module.reader, Error=csv_module.Error))
    code = cli.main(['simulate', 'f16', '-o', 'old.csv', '--duration', '20'])
    err = capsys.readouterr().err
    assert code == 2 and 'No space left on device' in err
    assert snapshot(tmp_path) == before   # the old file intact, no temporary file left


class _Failing:
    """A csv writer that fails after 50 rows (a full disk)."""

    def __init__(self, fh):
        import csv as csv_module
        self.w, self.rows = csv_module.writer(fh), 0

    def writerow(self, row):
        self.rows += 1
        if self.rows > 50:
            raise OSError(28, 'No space left on device')
        self.w.writerow(row)


# ---------------------------------------------------------------------- as the usage reads
def test_faulty_takes_several_records_after_one_option(base, tmp_path, monkeypatch, capsys):
    """``--faulty a@T b@T`` and ``--faulty a@T --faulty b@T`` give the same table."""
    monkeypatch.chdir(base)
    assert cli.main(['simulate', 'f16', '-o', str(tmp_path / 'f.csv'), '--duration', '40',
                     '--seed', '2', '--damage', 'M_de=0.3@10']) == 0
    capsys.readouterr()
    f = str(tmp_path / 'f.csv')
    runs = []
    for tail in (['--faulty', 'train.csv@10', f + '@10'],
                 ['--faulty', 'train.csv@10', '--faulty', f + '@10']):
        assert cli.main(['validate', 'model.yaml', 'est.json', *tail]) == 0
        runs.append(capsys.readouterr().out)
    assert runs[0] == runs[1]
    lines = runs[0].splitlines()
    rows = [ln.split()[0] for ln in lines[4:6]]
    assert rows == ['train', 'f'], runs[0]
    # f alarms before its declared onset (margin 1, a 40 s training flight): said after the table
    assert lines[6:] == ['pre-onset alarms: 1 of 2 faulty record(s) (f) alarmed before the '
                         'onset: false alarms, not detections (a detection is an alarm episode '
                         'that begins at or after the onset)'], runs[0]


def test_validate_start_state_estimate_fits_a_record_cut_mid_flight(base, tmp_path,
                                                                    monkeypatch, capsys):
    """``validate --start-state estimate`` starts from the fitted state, as ``monitor`` does."""
    monkeypatch.chdir(tmp_path)
    lines = (base / 'train.csv').read_text().splitlines()
    (tmp_path / 'cut.csv').write_text('\n'.join(lines[:1] + lines[60:]) + '\n')   # from 11.8 s

    def needed(*extra):
        assert cli.main(['validate', str(base / 'model.yaml'), str(base / 'est.json'),
                         'cut.csv', *extra]) == 0
        out = capsys.readouterr().out
        return float(re.search(r'margin needed ([^,\s]+)', out).group(1))
    from_model = needed()
    fitted = needed('--start-state', 'estimate', '--warmup', '20')   # the restart factor's
    # the model's x0 = 0 does not fit the state at 11.8 s (maneuvers already flown): the
    # residuals need a larger margin than from the state fitted to the first 20 s
    assert fitted < from_model
    # the same fitted start as monitor: monitor with that margin raises no alarm
    assert cli.main(['monitor', str(base / 'model.yaml'), str(base / 'est.json'), 'cut.csv',
                     '-o', 'iv.csv', '--start-state', 'estimate', '--warmup', '20',
                     '--margin', str(fitted * 1.0001)]) == 0
    assert 'first alarm: none' in capsys.readouterr().out


def test_monitor_gives_no_rows_for_the_observer_settling(tmp_path, monkeypatch, capsys):
    """The observer's first ``settle_samples`` give no interval rows (and no alarm test)."""
    monkeypatch.chdir(tmp_path)
    obs = REPO / 'config' / 'f16_observer.yaml'
    for seed in (1, 2):
        assert cli.main(['simulate', 'f16', '-o', f'f{seed}.csv', '--duration', '150',
                         '--seed', str(seed), '--noise']) == 0
    assert cli.main(['estimate', str(obs), 'f1.csv', 'f2.csv', '-o', 'e.json']) == 0
    settle = json.loads((tmp_path / 'e.json').read_text())['observer']['settle_samples']
    assert 0 < settle < 751
    capsys.readouterr()
    assert cli.main(['monitor', str(obs), 'e.json', 'f1.csv', '-o', 'iv.csv']) == 0
    out = capsys.readouterr().out
    assert f'the first {settle} samples' in out and f'{751 - settle} samples, ' in out
    rows = (tmp_path / 'iv.csv').read_text().splitlines()[1:]
    assert len(rows) == 751 - settle
    assert float(rows[0].split(',')[0]) == pytest.approx(settle * 0.2, abs=1e-9)   # on dt


def test_a_record_inside_the_settling_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    obs = REPO / 'config' / 'f16_observer.yaml'
    for seed, dur in ((1, '150'), (2, '150'), (3, '20')):
        assert cli.main(['simulate', 'f16', '-o', f'f{seed}.csv', '--duration', dur,
                         '--seed', str(seed), '--noise']) == 0
    assert cli.main(['estimate', str(obs), 'f1.csv', 'f2.csv', '-o', 'e.json']) == 0
    capsys.readouterr()
    assert cli.main(['monitor', str(obs), 'e.json', 'f3.csv', '-o', 'iv.csv']) == 2
    err = capsys.readouterr().err
    assert re.search(r"record 'f3' has 101 samples, all within the first \d+ that give no "
                     r'rows .*give a longer record', err), err
    assert not (tmp_path / 'iv.csv').exists()


@pytest.mark.parametrize('argv,expect', [
    (['--iterations', '1'], r'NOT converged .*raise --iterations \(e\.g\. --iterations 2\)'),
    (['--noise', 'theta=1,q=1,alpha=1'],
     r'every tolerance is 0: the noise allowance covers every residual'),
], ids=['not-converged', 'all-tolerances-zero'])
def test_estimate_explains_its_result(base, tmp_path, capsys, argv, expect):
    assert cli.main(['estimate', str(base / 'model.yaml'), str(base / 'train.csv'), '-o',
                     str(tmp_path / 'e.json'), *argv]) == 0
    assert re.search(expect, capsys.readouterr().out)


def test_estimate_says_nothing_extra_when_all_is_well(base, tmp_path, capsys):
    assert cli.main(['estimate', str(base / 'model.yaml'), str(base / 'train.csv'), '-o',
                     str(tmp_path / 'e.json')]) == 0
    out = capsys.readouterr().out
    assert 'raise --iterations' not in out and 'every tolerance is 0' not in out


@pytest.mark.parametrize('case', ['mission', 'f16', 'jsbsim'])
def test_demo_without_matplotlib_stops_at_once(tmp_path, monkeypatch, capsys, case):
    """No 47 s run before the figure fails: the missing extra is named before anything runs."""
    import time

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, '_installed', lambda name: name != 'matplotlib')
    t0 = time.monotonic()
    code = cli.main(['demo', case, '--out', 'demo'])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "needs 'matplotlib'" in err and "pip install 'modelerr_ros[plot]'" in err
    assert time.monotonic() - t0 < 5.0   # generous: a check, not a run (about 1 ms)
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope='module')
def bag_02(tmp_path_factory):
    """Simulate a bag: every signal every 0.2 s, the elevator changing on that grid."""
    d = tmp_path_factory.mktemp('bag')
    assert cli.main(['simulate', 'f16', '--bag', str(d / 'bg'), '--duration', '60',
                     '--seed', '1']) == 0
    return d / 'bg'


@pytest.mark.parametrize('dt,match', [
    (0.1, r'every signal comes every 0\.2 s or slower, 2 times the model dt 0\.1 s: .*set '
          r"the model dt to the data's 0\.2 s"),
    (0.4, r"input 'elevator' comes every 0\.2 s and changes between the model's 0\.4 s "
          r"samples .*set the model dt to the data's 0\.2 s, or low-pass and resample"),
], ids=['data-slower-than-dt', 'input-decimated'])
def test_bag_spacing_that_does_not_fit_dt_is_refused(bag_02, tmp_path, monkeypatch, capsys,
                                                     dt, match):
    monkeypatch.chdir(tmp_path)
    (tmp_path / 'm.yaml').write_text(model_with(dt=dt))
    before = snapshot(tmp_path)
    code = cli.main(['estimate', 'm.yaml', str(bag_02), '--signals', str(PARAMS), '-o',
                     'e.json'])
    check_refused(code, capsys.readouterr().err, match, before, snapshot(tmp_path))


def test_bag_at_dt_is_read(bag_02, tmp_path, capsys):
    assert cli.main(['estimate', str(MODEL), str(bag_02), '--signals', str(PARAMS), '-o',
                     str(tmp_path / 'e.json')]) == 0
    assert '301 samples in 1 record(s)' in capsys.readouterr().out


# ---- outputs that cannot be written as asked (a FIFO or device is never renamed over)
OUTPUT_CASES = [
    ('estimate-output-empty', ['estimate', 'model.yaml', 'train.csv', '-o', ''],
     r"-o '' is an empty name"),
    ('monitor-output-empty', ['monitor', 'model.yaml', 'est.json', 'train.csv', '-o', ' '],
     r"-o ' ' is an empty name"),
    ('simulate-bag-empty', ['simulate', 'f16', '--duration', '5', '--bag', ''],
     r"give -o FILE\.csv and/or --bag DIR|--bag '' is an empty name"),
    ('simulate-bag-empty-with-csv', ['simulate', 'f16', '--duration', '5', '-o', 's.csv',
                                     '--bag', ''], r"--bag '' is an empty name"),
    ('estimate-output-dot', ['estimate', 'model.yaml', 'train.csv', '-o', '.'],
     r"-o '\.' is an existing folder"),
    ('estimate-output-dotdot', ['estimate', 'model.yaml', 'train.csv', '-o', 'sub/..'],
     r"-o 'sub/\.\.' is an existing folder"),
    ('estimate-parent-is-file', ['estimate', 'model.yaml', 'train.csv', '-o', 'train.csv/e.json'],
     r"'train\.csv' is a file, not a folder"),
    ('monitor-parent-is-file', ['monitor', 'model.yaml', 'est.json', 'train.csv', '-o',
                                'est.json/a/iv.csv'], r"'est\.json' is a file, not a folder"),
    ('simulate-parent-is-file', ['simulate', 'f16', '--duration', '5', '-o', 'model.yaml/s.csv'],
     r"'model\.yaml' is a file, not a folder"),
    ('simulate-bag-parent-is-file', ['simulate', 'f16', '--duration', '5', '--bag',
                                     'model.yaml/b'], r"'model\.yaml' is a file, not a folder"),
    ('plot-parent-is-file', ['plot', 'train.csv', '-o', 'model.yaml/f.png'],
     r"'model\.yaml' is a file, not a folder"),
    # inputs that are not files: named for what they are, not 'does not exist' / 'is a bag'
    ('data-is-folder-named-csv', ['estimate', 'model.yaml', 'd.csv', '-o', 'e.json'],
     r"data file 'd\.csv' is a folder without a bag in it \(no metadata\.yaml"),
    ('data-is-fifo', ['estimate', 'model.yaml', 'ff', '-o', 'e.json'],
     r"data file 'ff' is a FIFO, not a regular file"),
    ('monitor-data-is-folder', ['monitor', 'model.yaml', 'est.json', 'sub', '-o', 'iv.csv'],
     r"data file 'sub' is a folder without a bag"),
    ('model-is-folder', ['estimate', 'sub', 'train.csv', '-o', 'e.json'],
     r"model file 'sub' is a folder, not a file"),
    ('model-is-fifo', ['estimate', 'ff', 'train.csv', '-o', 'e.json'],
     r"model file 'ff' is a FIFO, not a regular file"),
    ('estimate-is-folder', ['monitor', 'model.yaml', 'sub', 'train.csv', '-o', 'iv.csv'],
     r"estimate file 'sub' is a folder, not a file"),
    ('params-is-folder', ['simulate', 'f16', '--duration', '5', '--bag', 'b', '--signals', 'sub'],
     r"params file 'sub' is a folder, not a file"),
    ('data-is-broken-link', ['estimate', 'model.yaml', 'gone.csv', '-o', 'e.json'],
     r"data file 'gone\.csv' is a broken symbolic link"),
    ('record-empty', ['record', '', '--duration', '1'], r"bag '' is an empty name"),
    ('record-exists', ['record', 'sub', '--duration', '1'], r"bag 'sub' exists: choose a new"),
    ('record-parent-is-file', ['record', 'model.yaml/b', '--duration', '1'],
     r"'model\.yaml' is a file, not a folder"),
    ('record-is-fifo', ['record', 'ff', '--duration', '1'], r"bag 'ff' is a FIFO, not a folder"),
    ('demo-out-empty', ['demo', 'f16', '--out', ''], r"--out '' is an empty name"),
    ('demo-out-is-file', ['demo', 'f16', '--out', 'train.csv'],
     r"--out 'train\.csv' is a file, not a folder"),
    ('demo-out-parent-is-file', ['demo', 'mission', '--out', 'train.csv/d'],
     r"'train\.csv' is a file, not a folder"),
    ('estimate-output-fifo', ['estimate', 'model.yaml', 'train.csv', '-o', 'ff'],
     r"-o 'ff' is a FIFO, which -o cannot be written to: give a new name$"),
    # a figure is written with seeks: never to a FIFO (it failed half-written in the FIFO)
    ('plot-to-fifo', ['plot', 'train.csv', '-o', 'ff.png'],
     r"-o 'ff\.png' is a FIFO, which -o cannot be written to: give a new name$"),
    ('simulate-bag-fifo', ['simulate', 'f16', '--duration', '5', '--bag', 'ff'],
     r"--bag 'ff' is a FIFO, which --bag cannot be written to"),
    ('estimate-samples-file-fifo', ['estimate', 'model.yaml', 'train.csv', '-o', 'x.json'],
     r"samples file 'x\.samples\.npz' is a FIFO"),
    # the estimate's samples file is an input of every command that reads the estimate
    ('monitor-over-samples-file', ['monitor', 'model.yaml', 'est.json', 'train.csv', '-o',
                                   'est.samples.npz'],
     r"-o 'est\.samples\.npz' is also an input \('est\.samples\.npz'\)"),
    ('monitor-over-link-to-samples', ['monitor', 'model.yaml', 'est.json', 'train.csv', '-o',
                                      'samples-link.npz'],
     r"-o 'samples-link\.npz' is also an input \('est\.samples\.npz'\)"),
    ('diagnose-over-samples-file', ['diagnose', 'model.yaml', 'est.json', 'train.csv', '-o',
                                    'est.samples.npz'], r'is also an input'),
    # an output named for another format than the one written
    ('simulate-over-model-yaml', ['simulate', 'f16', '--duration', '5', '-o', 'model.yaml'],
     r"-o 'model\.yaml': the name says YAML but a flight CSV is written: give a \.csv"),
    ('simulate-into-npz', ['simulate', 'f16', '--duration', '5', '-o', 's.npz'],
     r'the name says NumPy \.npz but a flight CSV is written'),
    ('monitor-over-estimate', ['monitor', 'model.yaml', 'est_obs.json', 'train.csv', '-o',
                               'est.json'], r'the name says JSON but an interval table'),
    ('diagnose-over-model', ['diagnose', 'model.yaml', 'est.json', 'train.csv', '-o',
                             'obs.yaml'], r'the name says YAML but a diagnosis is written'),
    ('diagnose-over-other-estimate', ['diagnose', 'model.yaml', 'est.json', 'train.csv', '-o',
                                      'est_obs.json'],
     r"-o 'est_obs\.json' is an estimate file: a diagnosis is not written over an estimate"),
    ('simulate-over-estimate-without-extension', ['simulate', 'f16', '--duration', '5', '-o',
                                                  'est_noext'],
     r"-o 'est_noext' is an estimate file: a flight CSV is not written over an estimate"),
    ('monitor-over-model-without-extension', ['monitor', 'model.yaml', 'est.json', 'train.csv',
                                              '-o', 'model_noext'],
     r"-o 'model_noext' is a model YAML file: an interval table is not written over a model"),
    ('estimate-into-csv', ['estimate', 'model.yaml', 'train.csv', '-o', 'e.csv'],
     r'the name says CSV but an estimate is written: give a \.json'),
    ('linearize-into-json', ['linearize', 'jsbsim', 'c172p', '-o', 'm.json'],
     r'the name says JSON but a model YAML is written'),
]


@pytest.mark.parametrize('argv,match', [c[1:] for c in OUTPUT_CASES],
                         ids=[c[0] for c in OUTPUT_CASES])
def test_bad_output_paths(base, tmp_path, monkeypatch, capsys, argv, match):
    prepare(base, tmp_path, {})
    os.mkfifo(tmp_path / 'ff')
    os.mkfifo(tmp_path / 'ff.png')
    os.mkfifo(tmp_path / 'x.samples.npz')
    (tmp_path / 'sub').mkdir()
    (tmp_path / 'd.csv').mkdir()
    (tmp_path / 'gone.csv').symlink_to('nowhere.csv')
    (tmp_path / 'samples-link.npz').symlink_to('est.samples.npz')
    shutil.copy(tmp_path / 'est.json', tmp_path / 'est_noext')
    shutil.copy(tmp_path / 'model.yaml', tmp_path / 'model_noext')
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    code = cli.main(argv)
    _, err = capsys.readouterr()
    check_refused(code, err, match, before, snapshot(tmp_path))
    for fifo in ('ff', 'x.samples.npz'):
        assert (tmp_path / fifo).is_fifo()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith('.')) == []


def _drain(path: Path, got: list) -> threading.Thread:
    """Read a FIFO to its end in a thread (a writer blocks until a reader opens it)."""
    def run():
        with open(path, 'rb') as fh:
            got.append(fh.read())
    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


@pytest.mark.parametrize('argv,name', [
    (['simulate', 'f16', '--duration', '5', '--seed', '3', '-o'], 'sim.csv'),
    (['monitor', 'model.yaml', 'est.json', 'train.csv', '-o'], 'iv.csv'),
    (['monitor', 'model.yaml', 'est.json', 'train.csv', '-o'], 'iv.npz'),
], ids=['simulate-csv', 'monitor-csv', 'monitor-npz'])
def test_a_fifo_output_is_written_in_place(base, tmp_path, monkeypatch, capsys, argv, name):
    """The FIFO gets exactly the bytes a regular file gets, and stays a FIFO."""
    prepare(base, tmp_path, {})
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv + [f'regular.{name}']) == 0
    os.mkfifo(tmp_path / name)
    got: list = []
    th = _drain(tmp_path / name, got)
    assert cli.main(argv + [name]) == 0, capsys.readouterr().err
    th.join(timeout=60)
    assert (tmp_path / name).is_fifo() and len(got) == 1
    if name.endswith('.npz'):   # a zip streamed (no seeking back): the same arrays
        with np.load(io.BytesIO(got[0])) as a, np.load(tmp_path / f'regular.{name}') as b:
            assert a.files == b.files
            for k in a.files:
                np.testing.assert_array_equal(a[k], b[k])
    else:
        assert got == [(tmp_path / f'regular.{name}').read_bytes()]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith('.')]


@pytest.mark.parametrize('argv', [
    ['monitor', 'model.yaml', 'est.json', 'train.csv', '-o', 'link.csv'],
    ['estimate', 'model.yaml', 'train.csv', '-o', 'link.json'],
], ids=['monitor', 'estimate'])
def test_an_output_given_as_a_link_writes_its_target(base, tmp_path, monkeypatch, capsys, argv):
    """The link stays a link (e.g. -o /dev/stdout redirected to a file is never replaced)."""
    prepare(base, tmp_path, {})
    monkeypatch.chdir(tmp_path)
    (tmp_path / 'out').mkdir()
    link = Path(argv[-1])
    real = tmp_path / 'out' / ('real' + link.suffix)
    real.write_text('old\n')
    (tmp_path / link).symlink_to(real)
    assert cli.main(argv) == 0, capsys.readouterr().err
    assert (tmp_path / link).is_symlink()
    assert real.read_text() != 'old\n'
    assert not [p for p in (tmp_path / 'out').iterdir() if p.name.startswith('.')]


@pytest.mark.skipif(os.geteuid() != 0, reason='creating a device node (mknod) needs root')
def test_a_character_device_output_is_written_in_place(base, tmp_path, monkeypatch, capsys):
    """A private null device (not /dev/null itself): written to, not replaced by a file."""
    prepare(base, tmp_path, {})
    monkeypatch.chdir(tmp_path)
    dev = tmp_path / 'null'
    os.mknod(dev, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    assert cli.main(['monitor', 'model.yaml', 'est.json', 'train.csv', '-o', 'null']) == 0
    assert cli.main(['simulate', 'f16', '--duration', '5', '-o', 'null']) == 0
    assert stat.S_ISCHR(dev.stat().st_mode) and dev.stat().st_rdev == os.makedev(1, 3)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith('.')]
    capsys.readouterr()


# ---- SIGTERM and a closed stdout
TERM_AT = r"""
import csv, os, signal, sys
from modelerr_ros import cli

def term():
    os.kill(os.getpid(), signal.SIGTERM)   # delivered here, in the middle of the write

real_writer, real_messages = csv.writer, cli.record_messages

def writer(fh):
    w = real_writer(fh)
    class Rows:
        n = 0
        def writerow(self, row):
            Rows.n += 1
            if Rows.n == 1000:
                term()
            return w.writerow(row)
    return Rows()

def messages(*a, **kw):
    for i, item in enumerate(real_messages(*a, **kw)):
        if i == 100:
            term()
        yield item

csv.writer, cli.record_messages = writer, messages
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.parametrize('argv', [
    ['simulate', 'f16', '--duration', '600', '-o', 'big.csv'],
    ['simulate', 'f16', '--duration', '600', '--bag', 'bag'],
], ids=['csv', 'bag'])
def test_sigterm_mid_write_leaves_no_temporary(tmp_path, argv):
    """SIGTERM unwinds as Ctrl-C does: exit 143, one line, no output, no hidden temporary."""
    r = subprocess.run([sys.executable, '-c', TERM_AT] + argv, capture_output=True, text=True,
                       cwd=tmp_path, timeout=300)
    assert r.returncode == 143, r.stderr[-2000:]
    assert r.stderr.splitlines()[-1] == 'modelerr: terminated' and 'Traceback' not in r.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize('argv', [
    ['monitor', 'model.yaml', 'est.json', 'train.csv', '-o', 'iv.csv'],
    ['estimate', 'model.yaml', 'train.csv', '-o', 'e.json'],
    ['--help'],
], ids=['monitor', 'estimate', 'help'])
def test_a_closed_stdout_ends_quietly(base, tmp_path, argv):
    """``modelerr ... | head -1``: no 'Broken pipe' error, exit 141 (or 0 when all was written)."""
    prepare(base, tmp_path, {})
    proc = subprocess.Popen(entry_point() + argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=tmp_path)
    proc.stdout.close()         # the reader is gone before the first line
    err = proc.stderr.read().decode()
    code = proc.wait(timeout=300)
    assert err == '' and code in (0, 141), (code, err)
    if argv[0] != '--help':
        assert code == 141      # a table is printed after the file is written
        assert (tmp_path / argv[-1]).is_file()


def test_closed_stdout_and_stderr_still_write_the_outputs(tmp_path):
    """`modelerr ... >&- 2>&-` (both closed, progress forced on): exit 0 and the file written."""
    import shlex

    cmd = ' '.join(shlex.quote(c) for c in entry_point())
    env = {**os.environ, 'MODELERR_PROGRESS': 'always'}
    r = subprocess.run(['sh', '-c', f'{cmd} simulate f16 -o s.csv --duration 5 >&- 2>&-'],
                       cwd=tmp_path, timeout=120, env=env)
    assert r.returncode == 0
    assert (tmp_path / 's.csv').read_text().startswith('time,')
