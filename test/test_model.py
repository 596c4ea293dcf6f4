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

"""Model validation (a table of bad inputs) and the discretisation."""

import math
import re

from modelerr_ros.core.errors import ModelError, ShapeError
from modelerr_ros.core.model import load_model, model_from_dict
from modelerr_ros.examples import f16
import numpy as np
import pytest
import scipy.linalg


def _mod(d, **changes):
    out = dict(d)
    for k, v in changes.items():
        if v is None:
            out.pop(k, None)
        else:
            out[k] = v
    return out


BAD_MODELS = [
    ('dt-zero', {'dt': 0}, ModelError, r'dt = 0 is invalid'),
    ('dt-negative', {'dt': -0.1}, ModelError, r'dt = -0.1 is invalid'),
    ('dt-missing', {'dt': None}, ModelError, r"'dt' is missing"),
    ('A-shape', {'A': [[1.0, 0.0]]}, ShapeError, r'A has shape \(1, 2\), expected \(2, 2\)'),
    ('B-shape', {'B': [[1.0], [0.0]]}, ShapeError, r'B has shape \(2, 1\), expected \(2, 2\)'),
    ('C-shape', {'C': [[1.0, 0.0, 0.0]]}, ShapeError, r'C has shape \(1, 3\), expected \(2, 2\)'),
    ('A-nan', {'A': [[float('nan'), 1.0], [-2.0, -0.8]]}, ModelError, r'A\[0, 0\] is not finite'),
    ('A-text', {'A': [['x', 1.0], [-2.0, -0.8]]}, ModelError, r"A\[0, 0\] = 'x' is not a number"),
    # strict: a number in quotes, a bool or null is not a number (was read as -0.5, 1, ...)
    ('A-quoted-number', {'A': [[-1.0, 1.0], [-2.0, '-0.8']]}, ModelError,
     r"A\[1, 1\] = '-0\.8' is not a number: write numbers unquoted"),
    ('A-bool', {'A': [[-1.0, True], [-2.0, -0.8]]}, ModelError, r'A\[0, 1\] = True is not a'),
    ('B-null', {'B': [[1.0, None], [0.0, 1.0]]}, ModelError, r'B\[0, 1\] = None is not a'),
    ('x0-quoted', {'x0': ['0', 0.0]}, ModelError, r"x0\[0\] = '0' is not a number"),
    ('unstable', {'A': [[0.5, 1.0], [-0.1, -0.8]]}, ModelError, r'unstable.*real part'),
    ('unknown-key', {'Amatrix': 1}, ModelError, r"unknown key\(s\) \['Amatrix'\]"),
    ('dup-state', {'states': ['x1', 'x1']}, ModelError, r'repeats the name'),
    ('bad-domain', {'time_domain': 'hybrid'}, ModelError, r'time_domain'),
    ('noise-unknown', {'noise': {'zz': 0.1}}, ModelError, r"noise: 'zz' is not an output"),
    ('noise-negative', {'noise': {'y1': -1}}, ModelError, r'noise allowances'),
    ('g-zero', {'correction': {'g': 0}}, ModelError, r'correction.g'),
    ('corr-key', {'correction': {'gain': 1}}, ModelError, r'correction has unknown key'),
    # names that would give two CSV columns one name (a record's, monitor's intervals)
    ('output-is-interval-column', {'outputs': ['y1', 'y1_lower']}, ModelError,
     r"model output 'y1_lower' has the name of the interval column of output 'y1'"),
    ('output-alarm', {'outputs': ['y1', 'alarm']}, ModelError,
     r"model output 'alarm' has the name of the alarm column of monitor's intervals"),
    ('output-time', {'outputs': ['time', 'y2']}, ModelError,
     r"model output 'time' has the name of the time column"),
    ('input-time', {'inputs': ['time', 'u2']}, ModelError,
     r"model input 'time' has the name of the time column of a record"),
    ('input-is-output', {'inputs': ['u1', 'y2']}, ModelError,
     r"model name 'y2' is both an input and an output"),
]

BAD_ENTRIES = [
    ('matrix', {'name': 'e', 'matrix': 'E', 'row': 0, 'col': 0}, r'must be one of A, B, C, D'),
    ('row-name', {'name': 'e', 'matrix': 'A', 'row': 'zz', 'col': 0},
     r"row \(state\) 'zz' is not one of \['x1', 'x2'\]"),
    ('col-range', {'name': 'e', 'matrix': 'B', 'row': 0, 'col': 5},
     r'col \(input\) index 5 is out of range 0..1'),
    ('zero-nominal', {'name': 'e', 'matrix': 'B', 'row': 'x1', 'col': 'u1'},
     r'nominal B\[0,0\] is 0.*give a weight'),
    ('weight-neg', {'name': 'e', 'matrix': 'A', 'row': 1, 'col': 1, 'weight': -1},
     r'weight -1.0 must be finite and > 0'),
    ('upper-zero', {'name': 'e', 'matrix': 'A', 'row': 1, 'col': 1, 'upper': 0},
     r'upper 0.0 must be > 0'),
    ('variation', {'name': 'e', 'matrix': 'A', 'row': 1, 'col': 1, 'variation': 'fast'},
     r"variation 'fast' must be slow or rapid"),
    ('missing-col', {'name': 'e', 'matrix': 'A', 'row': 0}, r'col is missing'),
    ('unknown-key', {'name': 'e', 'matrix': 'A', 'row': 0, 'col': 0, 'tol': 1},
     r"unknown key\(s\) \['tol'\]"),
    ('name-space', {'name': 'e 1', 'matrix': 'A', 'row': 1, 'col': 1},
     r"uncertain\[1\]: name 'e 1' is not a name"),
    ('name-digit-first', {'name': '1e', 'matrix': 'A', 'row': 1, 'col': 1},
     r"name '1e' is not a name"),
    ('name-number', {'name': 12, 'matrix': 'A', 'row': 1, 'col': 1}, r'name 12 is not a name'),
    ('name-missing', {'matrix': 'A', 'row': 1, 'col': 1}, r'name None is not a name'),
    ('name-too-long', {'name': 'e' * 65, 'matrix': 'A', 'row': 1, 'col': 1}, r'is not a name'),
    ('duplicate', {'name': 'e', 'matrix': 'A', 'row': 0, 'col': 0},
     r"A\[0,0\] is already uncertain entry 'a11'"),
]


@pytest.mark.parametrize('changes,exc,match', [b[1:] for b in BAD_MODELS],
                         ids=[b[0] for b in BAD_MODELS])
def test_bad_model_names_the_problem(small_dict, changes, exc, match):
    with pytest.raises(exc, match=match):
        model_from_dict(_mod(small_dict, **changes))


@pytest.mark.parametrize('entry,match', [b[1:] for b in BAD_ENTRIES],
                         ids=[b[0] for b in BAD_ENTRIES])
def test_bad_entry_names_the_problem(small_dict, entry, match):
    d = _mod(small_dict)
    d['uncertain'] = [small_dict['uncertain'][0], entry]
    with pytest.raises(ModelError, match=match):
        model_from_dict(d)


def test_shape_error_is_value_error_with_fields(small_dict):
    with pytest.raises(ValueError) as info:
        model_from_dict(_mod(small_dict, B=[[1.0], [0.0]]))
    err = info.value
    assert isinstance(err, ShapeError)
    assert (err.what, err.expected, err.found) == ('B', (2, 2), (2, 1))


def test_missing_and_invalid_yaml_files(tmp_path):
    with pytest.raises(ModelError, match='does not exist'):
        load_model(tmp_path / 'nope.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('A: [1, 2\nB: :')
    with pytest.raises(ModelError, match='not valid YAML'):
        load_model(bad)


def test_shipped_f16_file_equals_builtin_model():
    import pathlib
    path = pathlib.Path(__file__).parents[1] / 'config' / 'f16_longitudinal.yaml'
    a, b = load_model(path), f16.f16_model()
    for key in ('A', 'B', 'C', 'D'):
        np.testing.assert_array_equal(a.matrix(key), b.matrix(key))
    assert a.uncertain == b.uncertain
    assert a.entry_names == ('X_V', 'Z_V', 'Z_alpha', 'Z_q', 'M_alpha', 'M_q', 'M_de')


def test_f16_eigenvalues_match_method_md():
    eig = np.sort_complex(np.linalg.eigvals(f16.f16_model().A))
    expected = np.sort_complex(np.array([-1.2024 + 1.4889j, -1.2024 - 1.4889j,
                                         -0.00805 + 0.0781j, -0.00805 - 0.0781j, -0.00129]))
    # METHOD.md quotes 4-5 significant digits
    np.testing.assert_allclose(eig, expected, rtol=0, atol=6e-5)


def test_zoh_closed_form_scalar():
    a, b, T = -0.7, 2.0, 0.3
    m = model_from_dict({'dt': T, 'states': ['x'], 'inputs': ['u'], 'outputs': ['y'],
                         'A': [[a]], 'B': [[b]], 'C': [[1.0]],
                         'uncertain': [{'name': 'a', 'matrix': 'A', 'row': 0, 'col': 0}]})
    d = m.discretize()
    # closed forms: e^{aT}, (e^{aT}-1)/a, b (e^{aT}-1)/a; dAd/da = T e^{aT};
    # dBd/da = b d/da[(e^{aT}-1)/a] = b (T e^{aT} a - (e^{aT}-1)) / a^2
    e = math.exp(a * T)
    np.testing.assert_allclose(d.Ad, [[e]], rtol=1e-14)
    np.testing.assert_allclose(d.BId, [[(e - 1) / a]], rtol=1e-13)
    np.testing.assert_allclose(d.Bd, [[b * (e - 1) / a]], rtol=1e-13)
    np.testing.assert_allclose(d.G[0], [[T * e]], rtol=1e-12)
    np.testing.assert_allclose(d.H[0], [[b * (T * e * a - (e - 1)) / a ** 2]], rtol=1e-12)


def test_frechet_derivatives_match_finite_differences(small_model):
    d = small_model.discretize()
    dyn = small_model.dynamic_index
    for k, q in enumerate(dyn):
        e = small_model.uncertain[q]
        h = 1e-6
        dc = np.zeros(small_model.Q)
        dc[q] = h
        plus, minus = (small_model.with_correction(s * dc).discretize() for s in (1, -1))
        # central differences are O(h^2) accurate; 1e-7 leaves room for rounding
        np.testing.assert_allclose(d.G[k], (plus.Ad - minus.Ad) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(d.H[k], (plus.Bd - minus.Bd) / (2 * h), atol=1e-7)
        if e.matrix == 'B':
            expected = np.zeros_like(d.H[k])
            expected[:, e.col] = d.BId[:, e.row]
            np.testing.assert_allclose(d.H[k], expected, rtol=1e-12, atol=1e-15)


def test_discrete_time_domain_uses_matrices_directly(small_dict):
    d = _mod(small_dict, time_domain='discrete', A=[[0.5, 0.1], [-0.2, 0.7]])
    m = model_from_dict(d)
    disc = m.discretize()
    np.testing.assert_array_equal(disc.Ad, m.A)
    np.testing.assert_array_equal(disc.BId, np.eye(2))


def test_discrete_unstable_rejected(small_dict):
    with pytest.raises(ModelError, match='magnitude'):
        model_from_dict(_mod(small_dict, time_domain='discrete', A=[[1.2, 0.1], [0.1, 0.5]]))


def test_default_window_covers_slowest_mode_and_is_capped(small_dict):
    m = model_from_dict(small_dict)
    slow = float(np.min(-np.linalg.eigvals(m.A).real))
    assert m.default_window() == math.ceil(math.log(100) / (slow * m.dt))
    assert f16.f16_model().default_window() == 1000  # altitude mode: capped
    assert model_from_dict(_mod(small_dict, rapid_window=7)).default_window() == 7


def test_scipy_expm_agrees():
    m = f16.f16_model()
    np.testing.assert_allclose(m.discretize().Ad, scipy.linalg.expm(m.A * m.dt), rtol=1e-12)


@pytest.mark.parametrize('text', ['2e-1', '1e400', '-3E2'], ids=['2e-1', '1e400', '-3E2'])
def test_a_yaml_1_1_exponent_without_a_point_is_named_with_the_fix(text):
    """Refuse a YAML 1.1 exponent without a point (PyYAML reads 2e-1 as text), naming the fix."""
    import yaml

    d = yaml.safe_load(f'dt: {text}\n')
    assert isinstance(d['dt'], str)           # the premise: YAML 1.1 text, not a float
    with pytest.raises(ModelError, match=rf"dt = '{re.escape(text)}' is not a number \(YAML "
                       rf'reads {re.escape(text)} as text: write the mantissa with a point'):
        model_from_dict({'name': 'm', 'dt': d['dt'], 'states': ['x'], 'inputs': ['u'],
                         'outputs': ['y'], 'A': [[-1.0]], 'B': [[1.0]], 'C': [[1.0]]})
