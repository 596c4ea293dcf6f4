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

"""A model from arrays or from a python-control or scipy state-space system (a library user)."""

import doctest

import control
from modelerr_ros.core import model as model_module
from modelerr_ros.core.errors import ModelError
from modelerr_ros.core.model import LinearModel, load_model
from modelerr_ros.core.rmi import intervals
from modelerr_ros.core.solver import estimate
from modelerr_ros.examples import f16
import numpy as np
import pytest
from scipy import signal

F16 = f16.f16_model()   # the shipped F-16 model, seven uncertain entries
ENTRIES = [{'name': e.name, 'matrix': e.matrix, 'row': F16.states[e.row],
            'col': (F16.states if e.matrix == 'A' else F16.inputs)[e.col]}
           for e in F16.uncertain]


def _same(a: LinearModel, b: LinearModel) -> None:
    for key in 'ABCD':
        np.testing.assert_array_equal(a.matrix(key), b.matrix(key))
    assert (a.dt, a.states, a.inputs, a.outputs) == (b.dt, b.states, b.inputs, b.outputs)
    assert a.entry_names == b.entry_names
    np.testing.assert_array_equal(a.nominal_values, b.nominal_values)


@pytest.mark.parametrize('make', [
    lambda: control.ss(F16.A, F16.B, F16.C, F16.D, states=list(F16.states),
                       inputs=list(F16.inputs), outputs=list(F16.outputs)),
    lambda: signal.StateSpace(F16.A, F16.B, F16.C, F16.D),
], ids=['python-control', 'scipy'])
def test_continuous_system_gives_the_model_file_model(make):
    sys = make()
    names = ({} if isinstance(sys, control.StateSpace) else
             {'states': list(F16.states), 'inputs': list(F16.inputs),
              'outputs': list(F16.outputs)})
    m = LinearModel.from_statespace(sys, dt=F16.dt, **names).with_uncertain(*ENTRIES)
    assert m.time_domain == 'continuous'
    _same(m, F16)
    # the same numbers all the way: an estimate on one flight, intervals included
    rec, _ = f16.simulate(duration=300.0, seed=81, model=F16)
    a, b = estimate(m, [rec]), estimate(F16, [rec])
    np.testing.assert_array_equal(a.tolerances, b.tolerances)
    np.testing.assert_array_equal(intervals(a, rec).upper, intervals(b, rec).upper)


def test_discrete_system_keeps_its_own_sampling_period():
    sys = control.ss(F16.A, F16.B, F16.C, F16.D)
    sd = control.c2d(sys, F16.dt, method='zoh')
    m = LinearModel.from_statespace(sd)
    assert (m.time_domain, m.dt) == ('discrete', F16.dt)
    # python-control's zero-order hold and the package's agree to rounding (two methods)
    np.testing.assert_allclose(m.discretize().Ad, F16.discretize().Ad, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.discretize().Bd, F16.discretize().Bd, rtol=0, atol=1e-12)
    assert m.states == tuple(sd.state_labels)


def test_from_arrays_defaults_and_file_round_trip(tmp_path):
    m = LinearModel.from_arrays([[0.0, 1.0], [-2.0, -0.3]], [[0.0], [1.0]], [[1.0, 0.0]],
                                dt=0.05, uncertain=[{'name': 'k', 'matrix': 'A', 'row': 'x1',
                                                     'col': 'x0'}], noise={'y0': 0.01})
    assert (m.states, m.inputs, m.outputs) == (('x0', 'x1'), ('u0',), ('y0',))
    np.testing.assert_array_equal(m.D, np.zeros((1, 1)))
    import yaml
    p = tmp_path / 'm.yaml'
    p.write_text(yaml.safe_dump(m.to_dict()))
    _same(load_model(p), m)


@pytest.mark.parametrize('sys, kwargs, match', [
    (object(), {'dt': 0.1}, 'object is not a state-space system'),
    ('A B C D', {'dt': 0.1}, 'str is not a state-space system'),
    (signal.StateSpace(F16.A, F16.B, F16.C, F16.D), {}, 'continuous: give dt'),
    (control.c2d(control.ss(F16.A, F16.B, F16.C, F16.D), 0.2), {'dt': 0.1},
     'discrete with dt 0.2, not 0.1'),
    (signal.StateSpace(F16.A, F16.B, F16.C, F16.D, dt=True), {}, 'no sampling period'),
    (signal.StateSpace(F16.A, F16.B, F16.C, F16.D), {'dt': -1.0}, 'dt = -1.0 is invalid'),
    (signal.StateSpace(F16.A, F16.B, F16.C, F16.D), {'dt': 0.2, 'states': ['a']},
     'states'),
], ids=['object', 'text', 'continuous-no-dt', 'dt-mismatch', 'discrete-no-period',
        'negative-dt', 'wrong-names'])
def test_bad_systems_are_refused_by_name(sys, kwargs, match):
    with pytest.raises(ModelError, match=match):
        LinearModel.from_statespace(sys, **kwargs)


@pytest.mark.parametrize('entry, match', [
    ({'name': 'M_q', 'matrix': 'A', 'row': 'q', 'col': 'q'}, 'M_q'),
    ({'name': 'bad', 'matrix': 'A', 'row': 'nope', 'col': 'q'}, 'nope'),
    ({'name': 'bad', 'matrix': 'E', 'row': 'q', 'col': 'q'}, 'E'),
], ids=['repeated-name', 'unknown-state', 'unknown-matrix'])
def test_with_uncertain_checks_as_a_model_file(entry, match):
    with pytest.raises(ModelError, match=match):
        F16.with_uncertain(entry)


_A2 = [[-1.0, 0.5], [0.0, -2.0]]
_B23 = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, 3.0]])     # n = 2 states, r = 3 inputs
_C12 = [[1.0, 0.0]]


@pytest.mark.parametrize('args, kwargs, match', [
    ((_A2, _B23.T, _C12, np.zeros((1, 3))), {},
     r"B has shape \(3, 2\), expected \(2, 'r'\)"),
    ((_A2, _B23, _C12, np.zeros((3, 1))), {}, r'D has shape \(3, 1\), expected \(1, 3\)'),
    ((_A2, _B23, _C12, 0.0), {}, r'D has shape \(\), expected \(1, 3\)'),
    ((_A2, _B23, [[1.0], [0.0]]), {}, r"C has shape \(2, 1\), expected \('m', 2\)"),
    ((_A2, [1.0, 2.0, 3.0], _C12), {}, r"B has shape \(3,\), expected \(2, 'r'\)"),
    (([[1j]], [[1.0]], [[1.0]]), {}, r'A\[0, 0\] = 1j is not a number'),
    ((np.array([[1j]]), [[1.0]], [[1.0]]), {}, r'A is an array of complex128'),
    (([[1.0, 2.0], [3.0]], [[1.0]], [[1.0]]), {}, r'A is ragged'),
    (([['-1']], [[1.0]], [[1.0]]), {}, r"A\[0, 0\] = '-1' is not a number"),
    (([[-1.0]], [[1.0]], [[1.0]]), {'dt': '0.1'}, r"dt = '0.1' is not a number"),
    (([[-1.0]], [[1.0]], [[1.0]]), {'uncertain': [('a', 'A', 0, 0)]},
     r'is a tuple, not a mapping'),
], ids=['B-transposed', 'D-transposed', 'scalar-D-for-MIMO', 'C-transposed', 'B-1d-wrong-length',
        'complex-list', 'complex-array', 'ragged-A', 'quoted-number', 'quoted-dt',
        'uncertain-tuple'])
def test_from_arrays_refuses_bad_matrices_by_name(args, kwargs, match):
    """Nothing is reshaped or converted: the matrix, its shape and the expected one."""
    kwargs = {'dt': 0.1, **kwargs}
    with pytest.raises(ModelError, match=match):
        LinearModel.from_arrays(*args, **kwargs)


def test_from_arrays_takes_the_unambiguous_1d_forms():
    m = LinearModel.from_arrays(_A2, [0.0, 1.0], [1.0, 0.0], [0.0], dt=0.1)
    assert (m.B.shape, m.C.shape, m.D.shape) == ((2, 1), (1, 2), (1, 1))
    np.testing.assert_array_equal(m.B[:, 0], [0.0, 1.0])
    m = LinearModel.from_arrays(_A2, _B23, _C12, np.array([[0.0, 0.5, 0.0]]), dt=0.1)
    np.testing.assert_array_equal(m.B, _B23)


@pytest.mark.parametrize('call, match', [
    (lambda: F16.with_uncertain(('M_x', 'A', 0, 0)), r'is a tuple, not a mapping'),
    (lambda: LinearModel.from_statespace(signal.StateSpace(F16.A, F16.B, F16.C, F16.D),
                                         dt=0.1, state_names=['a']),
     r"unknown keyword\(s\) \['state_names'\]"),
], ids=['with-uncertain-tuple', 'from-statespace-unknown-keyword'])
def test_api_misuse_raises_model_error(call, match):
    with pytest.raises(ModelError, match=match):
        call()


def test_examples_in_the_docstrings_run():
    failed, tried = doctest.testmod(model_module, optionflags=doctest.ELLIPSIS)
    assert tried >= 6 and failed == 0
