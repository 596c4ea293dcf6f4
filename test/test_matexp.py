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
The compiled discretisation (core._matexp) against the numpy functions it replaces.

Both paths stay in the package: the numpy one runs where no compiler was found at install, and
for the cases the C code returns a code for (triangular blocks, non-finite numbers).
"""

from modelerr_ros.core import _matexp, expm as ex, frechet as fr, model as mo
from modelerr_ros.core.model import load_model, model_from_dict
import numpy as np
import pytest

# the same algorithms step by step: only the order of the sums in the products and the LU
# solves differs from BLAS and LAPACK, so the two agree to a few units of rounding, relative
# to the largest entry (a product's rounding is relative to its terms, not to each result)
RTOL = 1e-13
# s squarings amplify a rounding difference of the Pade approximant about 2^s times (up to the
# decay of the exponential): allowance for the large-norm cases with many squarings
RTOL_SQUARED = 1e-11
MODULES = (ex, fr, mo)


def _rng(seed):
    return np.random.default_rng(seed)


def _badly_scaled(seed, n, spread):
    # as test_expm._badly_scaled: a similarity by powers of ten over 2 * spread decades
    D = np.diag(10.0 ** np.linspace(-spread, spread, n))
    return D @ (_rng(seed).standard_normal((n, n)) * 0.5) @ np.linalg.inv(D)


def _f16_zoh(scale=1.0):
    model = load_model('config/f16_longitudinal.yaml')
    n, r = model.n, model.r
    zoh = np.zeros((2 * n + r, 2 * n + r))
    zoh[:n, :n] = model.A
    zoh[:n, n:2 * n] = np.eye(n)
    zoh[:n, 2 * n:] = model.B
    return zoh * model.dt * scale


def _numpy(fn, *args, **kw):
    """Run fn with the extension hidden (as an install without a compiler does)."""
    saved = [m._matexp for m in MODULES]
    for m in MODULES:
        m._matexp = None
    try:
        return fn(*args, **kw)
    finally:
        for m, s in zip(MODULES, saved):
            m._matexp = s


def _close(a, b, rtol, what):
    scale = max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale, err_msg=what)


def _c_expm(a, scaling=None):
    a = np.ascontiguousarray(a, dtype=float)
    out = np.full(a.shape, np.nan)
    sc = None if scaling is None else np.ascontiguousarray(scaling, dtype=float)
    return _matexp.expm(a, a.shape[0], sc, out), out


def test_extension_is_built_and_used():
    # CI and every install with a compiler build it; the fallback is tested beside it
    assert all(m._matexp is _matexp for m in MODULES)


# (id, matrix, rtol): the numpy expm is the reference
EXPM_TABLE = [
    ('f16-zoh', _f16_zoh(), RTOL),
    ('f16-zoh-10s', _f16_zoh(50.0), RTOL),                      # a long interval: squarings
    ('pade3', _rng(1).standard_normal((4, 4)) * 1e-3, RTOL),
    ('pade5', _rng(2).standard_normal((4, 4)) * 0.05, RTOL),
    ('pade7', _rng(3).standard_normal((4, 4)) * 0.2, RTOL),
    ('pade9', _rng(4).standard_normal((4, 4)) * 0.45, RTOL),
    ('pade13', _rng(5).standard_normal((7, 7)), RTOL),
    ('random-3', _rng(20).standard_normal((3, 3)) * 2.0, RTOL),
    ('random-12', _rng(21).standard_normal((12, 12)), RTOL),
    ('random-40', _rng(22).standard_normal((40, 40)) * 0.3, RTOL),
    ('two-by-two', np.array([[0.3, -1.2], [2.5, -0.7]]), RTOL),
    ('badly-scaled-1e3', _badly_scaled(6, 6, 3.0), RTOL),
    ('badly-scaled-1e6', _badly_scaled(7, 5, 6.0), RTOL),
    ('large-norm-stable', -40.0 * np.eye(5) + 10.0 * _rng(8).standard_normal((5, 5)),
     RTOL_SQUARED),
    ('large-norm-many-squarings', _rng(9).standard_normal((6, 6)) * 300.0, RTOL_SQUARED),
    ('rank-one', np.outer([1.0, 2.0, -1.0], [0.5, -0.25, 3.0]), RTOL),
    ('nilpotent-full', np.array([[2.0, -4.0], [1.0, -2.0]]), RTOL),
]


@pytest.mark.parametrize('a, rtol', [(a, t) for _, a, t in EXPM_TABLE],
                         ids=[i for i, _, _ in EXPM_TABLE])
def test_expm_equals_numpy(a, rtol):
    ref = _numpy(ex.expm, a)
    code, out = _c_expm(a)
    assert code == 0
    _close(out, ref, rtol, 'C expm vs numpy')
    # and expm() itself returns the C result
    np.testing.assert_array_equal(ex.expm(a), out)


@pytest.mark.parametrize('a', [a for _, a, _ in EXPM_TABLE], ids=[i for i, _, _ in EXPM_TABLE])
def test_balance_exponents_equal_numpy(a):
    # integers from rint of log2 of sums that differ by rounding only: equal for these
    np.testing.assert_array_equal(ex.balance(a), ex._balance(a))


def test_expm_with_given_scaling_equals_numpy():
    a = _badly_scaled(11, 6, 4.0)
    for scaling in (ex._balance(a), np.arange(6.0) - 2.0, np.zeros(6)):
        ref = _numpy(ex.expm, a, scaling)
        code, out = _c_expm(a, scaling)
        assert code == 0
        _close(out, ref, RTOL, f'scaling {scaling}')


# the cases the C code leaves to numpy (their closed forms and diagonal fix-ups)
FALLBACK_TABLE = [
    ('zero', np.zeros((4, 4)), 1),
    ('one-by-one', np.array([[-1.7]]), 1),
    ('diagonal', np.diag([-3.0, 0.5, 2.0]), 1),
    ('upper-triangular', np.triu(_rng(11).standard_normal((6, 6)) * 3.0), 1),
    ('lower-triangular', np.tril(_rng(12).standard_normal((6, 6)) * 3.0), 1),
    ('upper-long-interval', np.triu(_rng(13).standard_normal((5, 5))) * 40.0, 1),
]


@pytest.mark.parametrize('a, code', [(a, c) for _, a, c in FALLBACK_TABLE],
                         ids=[i for i, _, _ in FALLBACK_TABLE])
def test_expm_leaves_triangular_to_numpy(a, code):
    got, out = _c_expm(a)
    assert got == code
    assert np.all(np.isnan(out))          # not written
    np.testing.assert_array_equal(ex.expm(a), _numpy(ex.expm, a))


@pytest.mark.parametrize('a', [
    np.array([[1.0, np.nan], [0.5, 2.0]]),
    np.array([[1.0, 2.0], [np.inf, 2.0]]),
    # finite, but its powers overflow (numpy's pade_structure raises on the infinite norm)
    _rng(10).standard_normal((4, 4)) * 1e61,
], ids=['nan', 'inf', 'powers-overflow'])
def test_expm_leaves_nonfinite_to_numpy(a):
    got, out = _c_expm(a)
    assert got == 2
    assert np.all(np.isnan(out))
    with np.errstate(all='ignore'):
        with pytest.raises((ValueError, OverflowError)) as fast:
            ex.expm(a)
        with pytest.raises((ValueError, OverflowError)) as slow:
            _numpy(ex.expm, a)
    assert fast.type is slow.type and str(fast.value) == str(slow.value)


# ----------------------------------------------------------------- discretize


def _model(seed, n=4, r=2, ents=None, dt=0.1, a_scale=0.3, spread=0.0, upper=False,
           time_domain='continuous'):
    rng = _rng(seed)
    A = rng.normal(size=(n, n)) * a_scale - 1.5 * np.eye(n)
    if spread:
        D = np.diag(10.0 ** np.linspace(-spread, spread, n))
        A = D @ A @ np.linalg.inv(D)
    if upper:
        A = np.triu(A)
    if time_domain == 'discrete':
        A = 0.8 * np.linalg.qr(rng.normal(size=(n, n)))[0]
    if ents is None:
        ents = [('A', 0, 1), ('A', n - 1, n - 1), ('B', 1, 0), ('B', n - 1, r - 1),
                ('A', n - 1, 0)]
    return model_from_dict({
        'name': 'random', 'dt': dt, 'time_domain': time_domain,
        'states': [f'x{i}' for i in range(n)], 'inputs': [f'u{i}' for i in range(r)],
        'outputs': ['y0'], 'A': A.tolist(), 'B': rng.normal(size=(n, r)).tolist(),
        'C': rng.normal(size=(1, n)).tolist(),
        'uncertain': [{'name': f'{m}{i}{j}', 'matrix': m, 'row': i, 'col': j, 'weight': 1.0}
                      for m, i, j in ents]})


MODELS = {
    'f16': lambda: load_model('config/f16_longitudinal.yaml'),
    'f16-observer': lambda: load_model('config/f16_observer.yaml'),
    'random': lambda: _model(1),
    'random-one-input': lambda: _model(2, n=6, r=1, ents=[('A', 2, 3), ('B', 0, 0)]),
    'badly-scaled': lambda: _model(3, n=5, r=2, spread=2.0),
    'long-interval': lambda: _model(4, dt=200.0),                 # squarings
    'a-entries-only': lambda: _model(5, ents=[('A', 1, 2), ('A', 3, 0)]),
    'b-entries-only': lambda: _model(6, ents=[('B', 0, 1), ('B', 2, 0)]),
    'no-dynamic-entries': lambda: _model(7, ents=[('C', 0, 1)]),
    'nine-states': lambda: _model(8, n=9, r=3),       # past the unrolled sizes (ZOH 21 x 21)
    # balanced by 2^37 and 2^109: the A entry's direction is 1e20 against an X of norm 0.2
    'tiny-entry': lambda: model_from_dict({
        'name': 'tiny', 'dt': 0.1, 'states': ['x0', 'x1'], 'inputs': ['u'], 'outputs': ['y'],
        'A': [[-1.0, 1e-60], [0.3, -2.0]], 'B': [[1.0], [1.0]], 'C': [[1.0, 1.0]],
        'uncertain': [{'name': 'a01', 'matrix': 'A', 'row': 0, 'col': 1, 'weight': 1.0},
                      {'name': 'b00', 'matrix': 'B', 'row': 0, 'col': 0}]}),
    'no-inputs': lambda: model_from_dict({
        'name': 'no-inputs', 'dt': 0.1, 'states': ['x0', 'x1'], 'inputs': [], 'outputs': ['y'],
        'A': [[-1.0, 0.5], [-0.3, -2.0]], 'B': [[], []], 'C': [[1.0, 0.0]],
        'uncertain': [{'name': 'a01', 'matrix': 'A', 'row': 0, 'col': 1}]}),
}


def _zoh_code(model):
    """Return the C code's return code for the model's discretisation."""
    n, r = model.n, model.r
    dyn = [model.uncertain[q] for q in model.dynamic_index]
    ent = np.array([(0 if e.matrix == 'A' else 1, e.row, e.col) for e in dyn],
                   dtype=np.int64).reshape(len(dyn), 3)
    outs = [np.empty((n, n)), np.empty((n, n)), np.empty((n, r)), np.empty((len(dyn), n, n)),
            np.empty((len(dyn), n, r))]
    return _matexp.zoh(model.A, model.B, model.dt, n, r, ent, len(dyn), *outs)


def _disc_close(fast, slow, rtol):
    for name in ('Ad', 'BId', 'Bd', 'G', 'H'):
        a, b = getattr(fast, name), getattr(slow, name)
        assert a.shape == b.shape, name
        _close(a, b, rtol, name)


@pytest.mark.parametrize('case', list(MODELS), ids=list(MODELS))
def test_discretize_equals_numpy(case):
    model = MODELS[case]()
    assert _zoh_code(model) == 0          # the C code handles it (not a fallback)
    fast = model.discretize()
    slow = _numpy(model.discretize)
    _disc_close(fast, slow, RTOL)


@pytest.mark.parametrize('case', ['zero-a', 'one-state', 'upper-triangular-a', 'discrete'])
def test_discretize_falls_back_to_numpy(case):
    if case == 'zero-a':
        model = model_from_dict({
            'name': 'integrators', 'dt': 0.1, 'states': ['x0', 'x1'], 'inputs': ['u'],
            'outputs': ['y'], 'A': [[0.0, 0.0], [0.0, 0.0]], 'B': [[1.0], [0.5]],
            'C': [[1.0, 0.0]],
            'uncertain': [{'name': 'a', 'matrix': 'A', 'row': 0, 'col': 1, 'weight': 1.0},
                          {'name': 'b', 'matrix': 'B', 'row': 1, 'col': 0}]})
    elif case == 'one-state':
        model = _model(9, n=1, r=1, ents=[('A', 0, 0), ('B', 0, 0)])
    elif case == 'upper-triangular-a':
        model = _model(10, upper=True)
    else:
        model = _model(11, time_domain='discrete')
    if model.time_domain == 'continuous':
        # the ZOH block is upper triangular: the C code returns its code for numpy
        assert _zoh_code(model) == 1
    fast = model.discretize()
    slow = _numpy(model.discretize)
    _disc_close(fast, slow, RTOL)


def test_discretize_without_the_extension(monkeypatch):
    # an install without a compiler: every module on numpy, the same numbers
    model = load_model('config/f16_longitudinal.yaml')
    fast = model.discretize()
    for m in MODULES:
        monkeypatch.setattr(m, '_matexp', None)
    slow = model.discretize()
    _disc_close(fast, slow, RTOL)
    assert not slow.Ad.flags.c_contiguous    # the numpy path's view of its block: it ran


@pytest.mark.parametrize('scaled', [False, True], ids=['plain', 'balanced'])
@pytest.mark.parametrize('dt', [0.2, 30.0], ids=['short', 'many-squarings'])
def test_zoh_derivatives_equal_numpy(scaled, dt):
    model = load_model('config/f16_longitudinal.yaml')
    entries = [('A', 0, 0), ('A', 1, 3), ('B', 3, 0), ('A', 4, 2), ('B', 0, 0)]
    scaling = np.exp2([3.0, -1.0, 0.0, -1.0, 8.0, 0.0]) if scaled else None
    fast = fr.zoh_derivatives(model.A, model.B, dt, entries, scaling)
    slow = _numpy(fr.zoh_derivatives, model.A, model.B, dt, entries, scaling)
    # unbalanced over 30 s (12 squarings of a block whose entries span 1e-6 to 1e4) the
    # problem is ill-conditioned: numpy's and C's results are each ~1e-10 of the largest entry
    # from the balanced one, so they are held to each other at that level; balanced, or over
    # one sample, to rounding
    rtol = RTOL if dt < 1.0 else (RTOL_SQUARED if scaled else 1e-9)
    for a, b, name in zip(fast, slow, 'GH'):
        _close(a, b, rtol, name)


def test_zoh_derivatives_of_indices_outside_take_numpy():
    # a negative index is numpy's own (it counts from the end): not the C code's to guess
    A, B = np.array([[-1.0, 0.5], [-0.3, -2.0]]), np.array([[1.0], [0.0]])
    entries = [('A', -1, 0), ('B', 0, 0)]
    fast = fr.zoh_derivatives(A, B, 0.1, entries)
    slow = _numpy(fr.zoh_derivatives, A, B, 0.1, entries)
    for a, b in zip(fast, slow):
        np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------- argument checks


def _zoh_args(n=2, r=1, k=1):
    A = np.array([[-1.0, 0.5], [-0.3, -2.0]])
    B = np.array([[1.0], [0.0]])
    ent = np.array([[0, 1, 0]], dtype=np.int64)
    return [A, B, 0.1, n, r, ent, k, np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 1)),
            np.empty((1, 2, 2)), np.empty((1, 2, 1))]


def _with(index, value):
    args = _zoh_args()
    args[index] = value
    return args


@pytest.mark.parametrize('args, match', [
    (_with(0, np.zeros((2, 2), dtype=np.float32)), 'A: expected float64'),
    (_with(0, np.zeros((2, 4))[:, ::2]), 'A: expected a C-contiguous array'),
    (_with(0, np.zeros(3)), r'A: 4 values needed, 3 given'),
    (_with(5, np.array([[0, 1, 0]], dtype=np.int32)), 'entries: expected int64'),
    (_with(5, np.array([[2, 1, 0]], dtype=np.int64)), r'entries\[0\]: kind 2 is not 0'),
    (_with(5, np.array([[0, 2, 0]], dtype=np.int64)), r'entries\[0\]: \(2, 0\) is outside A'),
    (_with(5, np.array([[1, 0, 1]], dtype=np.int64)), r'entries\[0\]: \(0, 1\) is outside B'),
    (_with(7, np.empty((2, 2))[::-1]), 'Ad: expected a C-contiguous writable array'),
    (_with(9, np.empty(1)), r'Bd: 2 values needed, 1 given'),
    (_with(10, np.empty((1, 2))), r'G: 4 values needed, 2 given'),
    (_with(3, 0), 'need n >= 1'),
    (_with(6, -1), 'need n >= 1, r >= 0 and k >= 0'),
], ids=['float32', 'strided', 'short-A', 'int32-entries', 'bad-kind', 'row-outside',
        'col-outside', 'reversed-out', 'short-Bd', 'short-G', 'no-states', 'negative-k'])
def test_zoh_refuses_bad_buffers(args, match):
    with pytest.raises(ValueError, match=match):
        _matexp.zoh(*args)


def test_readonly_output_is_refused():
    out = np.empty((2, 2))
    out.setflags(write=False)
    with pytest.raises(ValueError, match='out: expected a C-contiguous writable array'):
        _matexp.expm(np.eye(2), 2, None, out)
    with pytest.raises(ValueError, match=r'scaling: 2 values needed, 1 given'):
        _matexp.expm(np.eye(2), 2, np.zeros(1), np.empty((2, 2)))
    with pytest.raises(ValueError, match='a: every entry must be finite'):
        _matexp.balance(np.array([[1.0, np.nan], [0.0, 1.0]]), 2, np.empty(2))
    with pytest.raises(ValueError, match=r'H: 2 values needed, 1 given'):
        _matexp.pairs(np.eye(2), np.ones((2, 1)), 0.1, 2, 1, None,
                      np.array([[1, 0, 0]], dtype=np.int64), 1, np.empty((1, 2, 2)),
                      np.empty(1))


def test_expm_leaves_out_untouched_when_it_declines():
    """Code 2 after the computation (the result overflows): out keeps what it held."""
    a = np.array([[800.0, 1.0], [2.0, 790.0]])       # exp overflows, finite input
    out = np.full((2, 2), 7.0)
    assert _matexp.expm(a, 2, None, out) == 2
    np.testing.assert_array_equal(out, np.full((2, 2), 7.0))


_ENT = np.array([[0, 1, 0]], dtype=np.int64)
HUGE = 2 ** 32      # its square, or its product with a few more, wraps round in 64 bits


@pytest.mark.parametrize('call, name', [
    (lambda: _matexp.balance(np.ones(4), HUGE, np.zeros(4)), 'a'),
    (lambda: _matexp.expm(np.ones(4), HUGE, None, np.zeros(4)), 'a'),
    (lambda: _matexp.pairs(np.ones(4), np.ones(2), 0.1, 2, 2 ** 62, None, _ENT, 1,
                           np.zeros(4), np.zeros(2)), 'B'),
    (lambda: _matexp.pairs(np.ones(4), np.ones(2), 0.1, 2, 1, None, _ENT, 2 ** 62,
                           np.zeros(4), np.zeros(2)), 'G'),
    (lambda: _matexp.zoh(np.ones(4), np.ones(2), 0.1, HUGE, 1, _ENT, 1, np.zeros(4),
                         np.zeros(4), np.zeros(2), np.zeros(4), np.zeros(2)), 'A'),
    (lambda: _matexp.zoh(np.ones(4), np.ones(2), 0.1, 2, 2 ** 62, _ENT, 1, np.zeros(4),
                         np.zeros(4), np.zeros(2), np.zeros(4), np.zeros(2)), 'B'),
    (lambda: _matexp.zoh(np.ones(4), np.ones(2), 0.1, 2, 1, _ENT, 2 ** 62, np.zeros(4),
                         np.zeros(4), np.zeros(2), np.zeros(4), np.zeros(2)), 'G'),
], ids=['balance-n', 'expm-n', 'pairs-r', 'pairs-k', 'zoh-n', 'zoh-r', 'zoh-k'])
def test_sizes_that_overflow_are_refused(call, name):
    # n * n (or k n n, n r) past 2^63 used to wrap round to a small product that the short
    # buffers passed (expm with n = 2^32: n * n = 2^64 -> 0, then read and wrote past them;
    # k = 2^62 with n = 2: k n n = 2^64 -> 0)
    with pytest.raises(ValueError, match=f'^{name}: the sizes given make more values than an '
                                         'array can hold'):
        call()
