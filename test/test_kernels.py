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
The compiled recursion kernels against the NumPy path they replace (banded solve, products).

Both paths stay in the package: the NumPy one runs where no compiler was found at install.
"""

from conftest import random_input
from modelerr_ros.core import records, sensitivity as se
from modelerr_ros.core.correction import normal_terms
from modelerr_ros.core.errors import ShapeError
from modelerr_ros.core.model import model_from_dict
from modelerr_ros.core.records import write_record_csv
from modelerr_ros.core.solver import estimate, EstimateOptions
from modelerr_ros.examples import f16
import numpy as np
import pytest

# the kernel sums the same terms in another order than BLAS and the banded solve: rounding
# only, far below the 1e-9 the estimates are held to
RTOL = 1e-12


@pytest.fixture
def numpy_only(monkeypatch):
    """Run the NumPy fallback (as an install without a compiler does)."""
    monkeypatch.setattr(se, '_kernels', None)


def test_kernel_is_built():
    # CI and every install with a compiler build it; the fallback is tested beside it
    assert se._kernels is not None


def _both(fn):
    ref_kernels = se._kernels
    fast = fn()
    se._kernels = None
    try:
        slow = fn()
    finally:
        se._kernels = ref_kernels
    return fast, slow


def _close(a, b, what):
    scale = max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
    np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * scale, err_msg=what)


@pytest.mark.parametrize('d, c, N', [(5, 7, 3000), (1, 1, 10), (3, 2, 2), (9, 4, 500),
                                     (4, 0, 20), (2, 3, 1)],
                         ids=['f16', 'scalar', 'two-samples', 'nine-states', 'no-system',
                              'one-sample'])
def test_recursion_equals_banded_solve_and_plain_loop(d, c, N):
    rng = np.random.default_rng(d * 100 + c * 10 + N)
    Ad = (f16.f16_model().discretize().Ad if d == 5
          else 0.9 * np.linalg.qr(rng.normal(size=(d, d)))[0])
    rhs = rng.normal(size=(c, N, d))
    plain = rhs.copy()
    for p in range(N - 1):
        plain[:, p + 1] += plain[:, p] @ Ad.T
    fast, slow = _both(lambda: se.recursion(Ad, rhs.copy()))
    _close(fast, plain, 'kernel vs plain loop')
    _close(slow, plain, 'banded solve vs plain loop')


def _random_model(seed, n=4, r=2, m=3, with_cd=True, continuous=True):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) * 0.3 - 1.5 * np.eye(n)
    if not continuous:
        A = 0.8 * np.linalg.qr(rng.normal(size=(n, n)))[0]
    ents = [('a01', 'A', 0, 1), ('a22', 'A', 2, 2), ('b10', 'B', 1, 0)]
    if with_cd:
        ents += [('c02', 'C', 0, 2), ('d11', 'D', 1, 1)]
    return model_from_dict({
        'name': 'random', 'dt': 0.1, 'time_domain': 'continuous' if continuous else 'discrete',
        'states': [f'x{i}' for i in range(n)], 'inputs': [f'u{i}' for i in range(r)],
        'outputs': [f'y{i}' for i in range(m)], 'A': A.tolist(),
        'B': rng.normal(size=(n, r)).tolist(), 'C': rng.normal(size=(m, n)).tolist(),
        'D': (0.1 * rng.normal(size=(m, r))).tolist(),
        'uncertain': [{'name': a, 'matrix': b, 'row': i, 'col': j} for a, b, i, j in ents
                      if b != 'D' or j < r]})


CASES = {
    'f16 open loop': lambda: (f16.f16_model(), None),
    'f16 observer': lambda: (f16.f16_observer_model(), 'observer'),
    'random with C and D entries': lambda: (_random_model(1), None),
    'random discrete': lambda: (_random_model(2, n=3, r=1, m=2, continuous=False), None),
    # past the kernel's unrolled sizes (8 states, 8 inputs): its general loop
    'nine states': lambda: (_random_model(4, n=9, r=2, m=3), None),
    'nine inputs': lambda: (_random_model(5, n=4, r=9, m=2), None),
}


@pytest.mark.parametrize('case', list(CASES), ids=list(CASES))
@pytest.mark.parametrize('variation', ['slow', 'rapid'])
def test_sensitivities_equal_numpy_path(case, variation):
    model, kind = CASES[case]()
    model = model.with_variation(variation)
    N = 1500
    U = random_input(N, model.r, 7)
    kw = {}
    if kind == 'observer':
        rec, _ = f16.simulate(duration=N * model.dt, seed=5, noise=True, model=model)
        U = rec.u
        kw = {'y': rec.y, 'gain': model.observer_info().L}
    fast, slow = _both(lambda: se.sensitivities(model, U, window=40, **kw))
    for name in ('x', 'yn', 'S', 'coef'):
        _close(getattr(fast, name), getattr(slow, name), name)


def test_estimate_equals_numpy_path():
    # the estimate the targets are measured on: held to the 1e-9 of every fast path
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=500.0, seed=0, model=model)
    fast, slow = _both(lambda: estimate(model, [rec], EstimateOptions()))
    for name in ('tolerance', 'correction'):
        np.testing.assert_allclose([getattr(p, name) for p in fast.parameters],
                                   [getattr(p, name) for p in slow.parameters], rtol=1e-9,
                                   err_msg=name)
    np.testing.assert_allclose(fast.lp.objective, slow.lp.objective, rtol=1e-9)
    assert fast.lp.rows_used == slow.lp.rows_used
    assert fast.correction.iterations == slow.correction.iterations


def _args(N=4, n=2, r=1, m=1, Q=2, K=2):
    return [np.eye(n), np.zeros((K, n, n)), np.zeros((K, n, r)), np.ones((m, n)),
            np.zeros((N, n)), np.zeros((N, r)), np.arange(K, dtype=np.int64),
            np.zeros((N, m, Q)), np.zeros((K, n)), N, n, r, m, Q, K]


BAD = [
    ('M as float32', lambda a: a.__setitem__(0, np.eye(2, dtype=np.float32)),
     'M: expected float64'),
    ('G too short', lambda a: a.__setitem__(1, np.zeros((1, 2, 2))),
     'G: 8 values needed, 4 given'),
    ('X not contiguous', lambda a: a.__setitem__(4, np.zeros((4, 4))[:, ::2]),
     'X: expected a C-contiguous array'),
    ('cols as float', lambda a: a.__setitem__(6, np.arange(2.0)), 'cols: expected int64'),
    ('cols out of range', lambda a: a.__setitem__(6, np.array([0, 5])), r'cols\[1\] = 5'),
    ('S read-only', lambda a: a.__setitem__(7, np.broadcast_to(0.0, (4, 1, 2))),
     'S: expected a C-contiguous writable array'),
    ('s0 too short', lambda a: a.__setitem__(8, np.zeros(3)), 's0: 4 values needed, 3 given'),
    ('N too large', lambda a: a.__setitem__(9, 40), 'X: 80 values needed'),
    ('negative size', lambda a: a.__setitem__(10, -1), 'sizes must be >= 0'),
]


@pytest.mark.parametrize('what, change, match', BAD, ids=[b[0] for b in BAD])
def test_kernel_refuses_bad_buffers(what, change, match):
    args = _args()
    change(args)
    with pytest.raises(ValueError, match=match):
        se._kernels.sensitivity(*args)


@pytest.mark.parametrize('args, match', [
    ((np.eye(2), np.zeros((3, 5, 2)), 3, 6, 2), 'Z: 36 values needed, 30 given'),
    ((np.eye(3), np.zeros((1, 4, 2)), 1, 4, 2), None),
    ((np.eye(2), np.zeros((1, 4, 2), dtype=np.int64), 1, 4, 2), 'Z: expected float64'),
    # sizes whose product wraps round in 64 bits must not pass a short buffer
    ((np.ones(1), np.zeros(0), 2 ** 32, 2 ** 32, 1), 'Z: the sizes given make more values'),
    ((np.ones(1), np.zeros(4), 1, 4, -1), 'A: -1 values needed'),
], ids=['Z too short', 'A larger than needed', 'Z as integers', 'sizes overflow',
        'negative size'])
def test_recurse_refuses_bad_buffers(args, match):
    if match is None:       # a longer buffer than the loops read is fine (only shorter is not)
        se._kernels.recurse(*args)
        return
    with pytest.raises(ValueError, match=match):
        se._kernels.recurse(*args)


TERM_CASES = {
    'f16 open loop': ('f16', None, 0, False),
    'f16 observer settling': ('observer', None, 87, False),
    'C and D entries, output weights': ('random', [1.0, 0.5, 2.0], 0, False),
    'missing outputs, open loop': ('random', None, 10, True),
    # the predictor's C and D entries have a dynamic part and the direct term
    'C and D entries, predictor, settling': ('random predictor', [2.0, 1.0, 0.5], 300, False),
    # fewer samples than one chunk of the kernel (256), and one sample
    'short record': ('random 5', None, 0, False),
    'one sample': ('random 1', None, 0, False),
}


@pytest.mark.parametrize('case', list(TERM_CASES), ids=list(TERM_CASES))
def test_least_squares_terms_equal_normal_terms_of_the_rows(case):
    which, ow, settle, missing = TERM_CASES[case]
    if which.startswith('random'):
        model = _random_model(3)
        N = int(which.split()[1]) if which.split()[-1].isdigit() else 900
        U = random_input(N, model.r, 4)
        Y = se.sensitivities(model, U).yn + 0.01 * random_input(N, model.m, 5)
        # any gain serves the comparison; a small one keeps the predictor stable
        gain = (0.05 * np.random.default_rng(6).normal(size=(model.n, model.m))
                if which == 'random predictor' else None)
    else:
        model = f16.f16_model() if which == 'f16' else f16.f16_observer_model()
        rec, _ = f16.simulate(duration=300.0, seed=6, noise=which == 'observer', model=model)
        U, Y = rec.u, np.array(rec.y)
        info = model.observer_info()
        gain = None if info is None else info.L
    if missing:
        Y[40:45, 1] = np.nan
        Y[100] = np.nan
    disc = model.discretize()
    kw = {} if gain is None else {'y': Y, 'gain': gain}
    sens = se.sensitivities(model, U, disc=disc, rapid=False, **kw)
    e = Y - sens.yn
    e[:settle] = np.nan
    miss = np.isnan(e)
    W = model.weights
    A0, r0 = normal_terms(np.where(miss[..., None], 0.0, sens.S), np.where(miss, 0.0, e), W,
                          ow)
    A1, r1 = se.least_squares_terms(model, disc, U, Y, gain=gain, settle=settle,
                                    output_weights=ow)
    # sums in another order (chunks of samples, row by row) than the BLAS products
    np.testing.assert_allclose(A1 / np.outer(W, W), A0, rtol=1e-11, atol=1e-13 * abs(A0).max())
    np.testing.assert_allclose(r1 / W, r0, rtol=1e-11, atol=1e-13 * abs(r0).max())


def _terms_args():
    # one C entry (output 0, state 1), 3 states, 1 input, 2 outputs, 2 entries, 4 samples
    n, r, m, N = 3, 1, 2, 4
    direct = np.zeros((2, 3), dtype=np.int64)
    direct[1] = (1, 0, 1)
    return [np.eye(n), np.zeros((n, r)), np.zeros((N, r)), np.zeros(n), np.ones((m, n)),
            np.zeros((m, r)), np.zeros((N, r)), np.zeros((N, m)), np.ones(m),
            np.zeros((1, n, n)), np.zeros((1, n, r)), np.array([0]), direct, np.zeros((2, 2)),
            np.zeros(2), N, n, r, m, 2, 1, r, 0]


TERMS_BAD = [
    ('direct kind unknown', lambda a: a[12].__setitem__((1, 0), 3), r'direct\[1\] = \(3, 0, 1\)'),
    ('direct row outside the outputs', lambda a: a[12].__setitem__((1, 1), 2),
     r'direct\[1\] = \(1, 2, 1\) is not a C or D entry'),
    ('direct state outside the states', lambda a: a[12].__setitem__((1, 2), 3),
     r'direct\[1\] = \(1, 0, 3\)'),
    ('cols out of range', lambda a: a.__setitem__(11, np.array([2])), r'cols\[0\] = 2'),
    ('Y too short', lambda a: a.__setitem__(7, np.zeros((3, 2))), 'Y: 8 values needed, 6 given'),
    ('A read-only', lambda a: a.__setitem__(13, np.broadcast_to(0.0, (2, 2))),
     'A: expected a C-contiguous writable array'),
    ('no states', lambda a: a.__setitem__(16, 0), r'sizes must be >= 0 \(n >= 1\)'),
    # 2**62 samples of 2 values: 2**63, one more than a 64-bit size holds
    ('sizes overflow', lambda a: (a.__setitem__(1, np.zeros(6)), a.__setitem__(21, 2),
                                  a.__setitem__(15, 2 ** 62)),
     'V: the sizes given make more values than an array can hold'),
]


@pytest.mark.parametrize('what, change, match', TERMS_BAD, ids=[b[0] for b in TERMS_BAD])
def test_terms_kernel_refuses_bad_buffers(what, change, match):
    args = _terms_args()
    se._kernels.terms(*_terms_args())       # the unchanged arguments are accepted
    change(args)
    with pytest.raises(ValueError, match=match):
        se._kernels.terms(*args)


def test_least_squares_terms_decline_what_the_kernel_cannot_do(numpy_only):
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=60.0, seed=1, model=model)
    assert se.least_squares_terms(model, model.discretize(), rec.u, rec.y) is None


def test_least_squares_terms_decline_a_predictor_with_a_missing_output():
    model = f16.f16_observer_model()
    rec, _ = f16.simulate(duration=60.0, seed=1, noise=True, model=model)
    Y = np.array(rec.y)
    Y[7, 0] = np.nan
    got = se.least_squares_terms(model, model.discretize(), rec.u, Y,
                                 gain=model.observer_info().L)
    assert got is None


def test_observer_estimate_equals_numpy_path():
    model = f16.f16_observer_model()
    rec, _ = f16.simulate(duration=400.0, seed=2, noise=True, model=model)
    fast, slow = _both(lambda: estimate(model, [rec], EstimateOptions()))
    for name in ('tolerance', 'correction'):
        np.testing.assert_allclose([getattr(p, name) for p in fast.parameters],
                                   [getattr(p, name) for p in slow.parameters], rtol=1e-9,
                                   err_msg=name)
    assert fast.correction.iterations == slow.correction.iterations


def _parse(text: bytes, ncols: int, rows: int | None = None):
    out = np.full((text.count(b'\n') + 1 if rows is None else rows, ncols), -7.0)
    k = se._kernels.parse_csv(text, ncols, out)
    return k, out[:max(k, 0)]


GOOD = {
    'LF': (b'1,2\n3,4\n', [[1, 2], [3, 4]]),
    'CRLF, no final newline': (b'1,2\r\n3,4', [[1, 2], [3, 4]]),
    'spaces around fields': (b' 1 , 2\n', [[1, 2]]),
    'signs, points, exponents': (b'+.5,-5.\n1e3,-2.5E-3\n', [[0.5, -5.0], [1e3, -2.5e-3]]),
    'seventeen digits': (b'0.30000000000000004,-1.2345678901234567e-300\n',
                         [[0.30000000000000004, -1.2345678901234567e-300]]),
    'subnormal and overflow as float()': (b'4.9e-324,1e999\n', [[5e-324, float('inf')]]),
}


@pytest.mark.parametrize('case', list(GOOD), ids=list(GOOD))
def test_parse_csv_reads_plain_decimals_as_float_does(case):
    text, want = GOOD[case]
    k, got = _parse(text, 2)
    assert k == len(want)
    np.testing.assert_array_equal(got, np.array(want, dtype=float))


def test_parse_csv_rounds_as_python_float():
    rng = np.random.default_rng(11)
    vals = rng.normal(size=3000) * 10.0 ** rng.integers(-300, 300, size=3000)
    fields = [repr(float(v)) for v in vals] + [f'{v:.6e}' for v in vals[:500]] + \
        [f'{v:.25f}' for v in vals[:200] if abs(v) < 1e20]
    text = ('\n'.join(fields) + '\n').encode()
    k, got = _parse(text, 1)
    assert k == len(fields)
    assert got[:, 0].tolist() == [float(f) for f in fields]


BAD_LINES = {
    'nan': (b'1,2\nnan,3\n', 1),
    'inf': (b'inf,1\n', 0),
    'hex': (b'1,2\n3,0x1p3\n', 1),
    'underscores': (b'1_000,2\n', 0),
    'empty cell': (b'1,\n', 0),
    'extra field': (b'1,2,3\n', 0),
    'missing field': (b'1,2\n3\n', 1),
    'blank line': (b'1,2\n\n3,4\n', 1),
    'lone CR': (b'1,2\r3,4\n', 0),
    'tab separator': (b'1\t2\n', 0),
    'quoted': (b'"1",2\n', 0),
    'exponent without digits': (b'1e,2\n', 0),
    'a sign alone': (b'-,2\n', 0),
}


@pytest.mark.parametrize('case', list(BAD_LINES), ids=list(BAD_LINES))
def test_parse_csv_names_the_first_line_it_cannot_read(case):
    text, line = BAD_LINES[case]
    assert _parse(text, 2)[0] == -(line + 1)


def test_parse_csv_stops_at_the_capacity_of_out():
    assert _parse(b'1,2\n3,4\n5,6\n', 2, rows=2)[0] == -3


@pytest.mark.parametrize('args, match', [
    ((b'1\n', 0, np.zeros(2)), 'ncols must be >= 1'),
    ((b'1\n', 1, np.zeros(2, dtype=np.int64)), 'out: expected float64'),
    (('1\n', 1, np.zeros(2)), 'bytes-like'),
], ids=['no columns', 'integer output', 'text not bytes'])
def test_parse_csv_refuses_bad_arguments(args, match):
    with pytest.raises((ValueError, TypeError), match=match):
        se._kernels.parse_csv(*args)


def test_csv_reader_takes_the_kernel_and_equals_the_row_reader(tmp_path, monkeypatch):
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=200.0, seed=9, model=model)
    path = tmp_path / 'flight.csv'
    write_record_csv(path, model, rec)
    rows, _ = records._read_rows(path, model)
    ref = np.array(rows)

    def no_numpy_reader(*args, **kwargs):
        raise AssertionError('numpy.loadtxt called: the kernel did not read the file')

    monkeypatch.setattr(records.np, 'loadtxt', no_numpy_reader)
    got = records.read_csv(path, model)
    r = model.r
    np.testing.assert_array_equal(got.time, ref[:, 0])
    np.testing.assert_array_equal(got.u, ref[:, 1:1 + r])
    np.testing.assert_array_equal(got.y, ref[:, 1 + r:])


# (id, keyword changes, message): least_squares_terms refuses shapes the kernel would
# otherwise read as the leading part of a larger array
LST_BAD = [
    ('x0 too long', {'x0': np.zeros(6)}, r'x0 has shape \(6,\), expected \(5,\)'),
    ('output weights too short', {'output_weights': [1.0, 2.0]},
     r'output_weights has shape \(2,\), expected \(3,\)'),
    ('gain of another size', {'gain': np.zeros((5, 2))},
     r'observer gain L has shape \(5, 2\), expected \(5, 3\)'),
    ('discretisation of another model', {'disc': 'other'}, r'Ad has shape \(4, 4\)'),
]


@pytest.mark.parametrize('what, change, match', LST_BAD, ids=[b[0] for b in LST_BAD])
def test_least_squares_terms_refuse_wrong_shapes(what, change, match):
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=20.0, seed=1, model=model)
    kw = {'disc': model.discretize(), **change}
    if kw['disc'] == 'other':
        kw['disc'] = _random_model(3).discretize()
    disc = kw.pop('disc')
    with pytest.raises(ShapeError, match=match):
        se.least_squares_terms(model, disc, rec.u, rec.y, **kw)
