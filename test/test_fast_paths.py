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
Fast paths against the straightforward implementations kept here as the reference.

Banded recursion, stacked forcing, rapid windows, CSV reader and writer, alarm rule.
"""

from conftest import random_input
from modelerr_ros.core import solver
from modelerr_ros.core.records import _read_rows, read_csv, write_record_csv
from modelerr_ros.core.sensitivity import lti_response, Sensitivities, sensitivities
from modelerr_ros.examples import f16
import numpy as np
import pytest

# the fast filters reorder the arithmetic (orthogonal change of coordinates, one matrix
# product for the forcing): 1e-9 relative, with an absolute floor of 1e-12 of the largest
# value of the same column where a sensitivity crosses zero
RTOL = 1e-9
FLOOR = 1e-12


def _close(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    scale = np.abs(b).reshape(b.shape[0], -1).max(axis=0).reshape(b.shape[1:])
    np.testing.assert_allclose(a, b, rtol=RTOL, atol=0.0 + FLOOR * max(scale.max(), 1e-300),
                               err_msg=what)


def ref_sensitivities(model, u, x0=None, window=None, disc=None, y=None, gain=None,
                      rapid=True):
    """
    Compute the sensitivities the straightforward way (the reference).

    Every recursion sample by sample, the rapid window by a loop over its taps, the forcing
    by einsum over the entries' derivatives.
    """
    U = np.asarray(u, dtype=float)
    disc = model.discretize() if disc is None else disc
    C, D, Ad, Bd = model.C, model.D, disc.Ad, disc.Bd
    N, n, m, Q = U.shape[0], model.n, model.m, model.Q
    L = None if gain is None else np.asarray(gain, dtype=float)
    Y = None if y is None else np.asarray(y, dtype=float)
    fin = np.ones((N, m), dtype=bool) if Y is None else np.isfinite(Y)
    x = np.empty((N, n))
    x[0] = model.x0 if x0 is None else x0
    for p in range(N - 1):
        x[p + 1] = Ad @ x[p] + Bd @ U[p]
        if L is not None:
            e = np.where(fin[p], np.nan_to_num(Y[p]) - C @ x[p] - D @ U[p], 0.0)
            x[p + 1] += L @ e
    yn = x @ C.T + U @ D.T
    F = np.zeros((N, n, Q))
    direct = np.zeros((N, m, Q))
    dyn = model.dynamic_index
    F[:, :, dyn] = np.einsum('kab,pb->pak', disc.G, x)
    if disc.H.size:
        F[:, :, dyn] += np.einsum('kab,pb->pak', disc.H, U)
    for q, e in enumerate(model.uncertain):
        if e.matrix in 'CD':
            w = x[:, e.col] if e.matrix == 'C' else U[:, e.col]
            direct[:, e.row, q] = w
            if L is not None:
                F[:, :, q] = -(w * fin[:, e.row])[:, None] * L[None, :, e.row]
    s = np.zeros((N, n, Q))
    for p in range(N - 1):
        Mp = Ad if L is None else Ad - (L * fin[p][None, :]) @ C
        s[p + 1] = Mp @ s[p] + F[p]
    S = np.einsum('oa,pak->pok', C, s) + direct
    coef = np.abs(S)
    # open loop: C and D entries act directly (no window); the predictor feeds them back
    rapid = [q for q, e in enumerate(model.uncertain) if e.variation == 'rapid'
             and (L is not None or e.matrix in 'AB')]
    if rapid:
        P = model.default_window() if window is None else int(window)
        T = Ad if L is None else Ad - L @ C
        R = np.abs(direct[:, :, rapid]) if L is not None else np.zeros((N, m, len(rapid)))
        K = np.array(C, dtype=float)
        for j in range(min(P, N - 1)):
            R[j + 1:] += np.abs(np.einsum('oa,pak->pok', K, F[:N - 1 - j][:, :, rapid]))
            K = K @ T
        coef[:, :, rapid] = R
    return Sensitivities(x=x, yn=yn, S=S, coef=coef)


@pytest.fixture(scope='module')
def flights():
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=300.0, seed=3, model=model)
    obs = f16.f16_observer_model()
    orec, _ = f16.simulate(duration=300.0, seed=4, noise=True, model=obs)
    return {'open loop': (model, rec), 'observer': (obs, orec)}


@pytest.mark.parametrize('d, c', [(5, 1), (5, 7), (2, 3)], ids=['f16-1', 'f16-7', 'small-3'])
def test_lti_response_equals_plain_recursion(d, c):
    rng = np.random.default_rng(d * 10 + c)
    if d == 5:
        Ad = f16.f16_model().discretize().Ad       # phugoid and altitude poles near 1
    else:
        Ad = np.array([[0.9, 0.3], [-0.2, 0.95]])
    N = 3000
    F = rng.normal(size=(N, d, c))
    z0 = rng.normal(size=(d, c))
    Z = np.empty((N, d, c))
    Z[0] = z0
    for p in range(N - 1):
        Z[p + 1] = Ad @ Z[p] + F[p]
    _close(lti_response(Ad, F, z0), Z, 'states')
    Cout = rng.normal(size=(3, d))
    _close(lti_response(Ad, F, z0, output=Cout), np.einsum('od,pdc->poc', Cout, Z), 'outputs')
    _close(lti_response(Ad, F[:, :, 0], z0[:, 0]), Z[:, :, 0], '2-D forcing')


@pytest.mark.parametrize('case', ['open loop', 'observer'])
@pytest.mark.parametrize('variation', ['slow', 'rapid'])
def test_f16_sensitivities_equal_reference(flights, case, variation):
    model, rec = flights[case]
    model = model.with_variation(variation)
    info = model.observer_info()
    kw = {} if info is None else {'y': rec.y, 'gain': info.L}
    window = 150  # the default 1000 taps make the reference loop slow; same code path
    fast = sensitivities(model, rec.u, window=window, **kw)
    ref = ref_sensitivities(model, rec.u, window=window, **kw)
    for name in ('x', 'yn', 'S', 'coef'):
        _close(getattr(fast, name), getattr(ref, name), f'{case} {variation}: {name}')


@pytest.mark.parametrize('variation', ['slow', 'rapid'])
@pytest.mark.parametrize('observer, missing', [(False, False), (True, False), (True, True)],
                         ids=['open-loop', 'observer', 'observer-missing-outputs'])
def test_small_model_sensitivities_equal_reference(small_model, observer, variation, missing):
    """C and D entries, two inputs, missing outputs (time-varying predictor)."""
    model = small_model.with_variation(variation)
    N = 500
    u = random_input(N, model.r, seed=8)
    rng = np.random.default_rng(9)
    y = rng.normal(scale=0.1, size=(N, model.m))
    if missing:
        y[rng.random((N, model.m)) < 0.05] = np.nan
    x0 = np.array([0.2, -0.1])
    kw = {}
    if observer:
        kw = {'y': y, 'gain': np.array([[0.3, 0.1], [0.05, 0.4]])}
    fast = sensitivities(model, u, x0=x0, window=40, **kw)
    ref = ref_sensitivities(model, u, x0=x0, window=40, **kw)
    for name in ('x', 'yn', 'S', 'coef'):
        _close(getattr(fast, name), getattr(ref, name), name)


@pytest.mark.parametrize('case', ['open loop', 'observer'])
@pytest.mark.parametrize('variation', ['slow', 'rapid'])
def test_estimate_equals_reference_pipeline(flights, monkeypatch, case, variation):
    """The whole estimate (correction iterations, LP) with the reference sensitivities."""
    model, rec = flights[case]
    opts = solver.EstimateOptions(variation=variation, window=120)
    fast = solver.estimate(model, [rec], opts)
    monkeypatch.setattr(solver, 'sensitivities', ref_sensitivities)
    ref = solver.estimate(model, [rec], opts)
    assert fast.correction.iterations == ref.correction.iterations
    np.testing.assert_allclose([p.correction for p in fast.parameters],
                               [p.correction for p in ref.parameters], rtol=RTOL, atol=1e-15)
    # a tolerance solves the active rows' linear system, whose condition (about 1e3 on the
    # observer case) amplifies the 1e-12 differences of the sensitivities: measured up to
    # 2.3e-9 relative on one entry (the objective, a sum, stays within 1e-9)
    np.testing.assert_allclose([p.tolerance for p in fast.parameters],
                               [p.tolerance for p in ref.parameters], rtol=1e-8, atol=1e-15)
    np.testing.assert_allclose(fast.lp.objective, ref.lp.objective, rtol=RTOL)


def test_fast_csv_reader_equals_row_by_row_reader(tmp_path, flights):
    model, rec = flights['open loop']
    path = tmp_path / 'flight.csv'
    write_record_csv(path, model, rec)
    fast = read_csv(path, model)
    rows, _ = _read_rows(path, model)
    arr = np.array(rows)
    np.testing.assert_array_equal(fast.time, arr[:, 0])
    np.testing.assert_array_equal(np.column_stack([fast.u, fast.y]), arr[:, 1:])
    np.testing.assert_array_equal(fast.y, rec.y)


@pytest.mark.parametrize('text', [
    'x,time,elevator,q,theta,alpha\r\n9,0,1,2,3,4\r\n\r\n9,0.2,1,2,3,4\r\n',
    '\ufefftime,elevator,theta,q,alpha\n0,1,3,2,4\n0.2,1,3,2,4\n',
    'time,elevator,theta,q,alpha,note\n0,1,3,2,4,a\n0.2,1,3,2,4,b\n',
    'time,elevator,theta,q,alpha\n0,1,3,2,4\n,,,,\n0.2,1,3,2,4\n',
    'time,elevator,theta,q,alpha\n0,"1",3,2,4\n0.2,1,3,2,4\n',
    'time,elevator,theta,q,alpha\n0,1.0,3,2,4\n0.2, 1 ,3,2,4',
], ids=['crlf-extra-column-blank-line', 'bom', 'text-column', 'blank-cells', 'quoted',
        'spaces-no-final-newline'])
def test_csv_readers_agree_on_unusual_files(tmp_path, text):
    model = f16.f16_model()
    path = tmp_path / 'r.csv'
    path.write_bytes(text.encode('utf-8'))
    rec = read_csv(path, model)
    rows, _ = _read_rows(path, model)
    arr = np.array(rows)
    np.testing.assert_array_equal(np.column_stack([rec.time, rec.u, rec.y]), arr)


@pytest.mark.parametrize('k', [1, 3, 7])
def test_alarm_rule_equals_run_counter(k):
    from modelerr_ros.core.rmi import alarm_rule
    rng = np.random.default_rng(k)
    out = rng.random((5000, 3)) < 0.6
    run = np.zeros(3, dtype=int)
    ref = np.zeros(out.shape[0], dtype=bool)
    for p in range(out.shape[0]):
        run = np.where(out[p], run + 1, 0)
        ref[p] = bool(np.any(run >= k))
    assert ref.any() and not ref.all()
    np.testing.assert_array_equal(alarm_rule(out, k), ref)
    np.testing.assert_array_equal(alarm_rule(out[:k - 1], k), ref[:k - 1])


def test_write_csv_text_equals_row_by_row_writer(tmp_path):
    import csv

    from modelerr_ros.core.records import write_csv
    rng = np.random.default_rng(11)
    data = rng.normal(size=(70000, 4)) * 10.0 ** rng.integers(-30, 30, size=(70000, 4))
    data[:6, 0] = [0.0, -0.0, np.nan, np.inf, 1e16, 0.1]
    path = tmp_path / 'fast.csv'
    write_csv(path, ['a', 'b,c', 'd', 'e'], data)
    ref = tmp_path / 'ref.csv'
    with ref.open('w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['a', 'b,c', 'd', 'e'])
        for row in data:
            w.writerow([repr(float(v)) for v in row])
    assert path.read_bytes() == ref.read_bytes()


@pytest.mark.parametrize('case', ['open loop', 'observer'])
def test_without_coefficients_same_sensitivities(flights, case):
    """rapid=False (the correction iterations) gives S, yn, x unchanged and no coef."""
    model, rec = flights[case]
    model = model.with_variation('rapid')
    info = model.observer_info()
    kw = {} if info is None else {'y': rec.y, 'gain': info.L}
    full = sensitivities(model, rec.u, window=50, **kw)
    bare = sensitivities(model, rec.u, window=50, rapid=False, **kw)
    for name in ('x', 'yn', 'S'):
        np.testing.assert_array_equal(getattr(bare, name), getattr(full, name), err_msg=name)
    assert bare.coef.shape == full.coef.shape and np.isnan(bare.coef).all()
    assert bare.coef.strides == (0, 0, 0) and not bare.coef.flags.writeable


def _noise_terms_loop(Ad, C, L, max_terms, tail, settle_fraction):
    """Return the summed terms, last big index and count the straightforward way."""
    M = Ad - L @ C
    total = np.zeros((C.shape[0], C.shape[0]))
    CM = np.array(C, dtype=float)
    peak, last_big, j = 0.0, 0, 0
    for j in range(max_terms):
        a = np.abs(CM @ L)
        total += a
        big = float(a.max())
        peak = max(peak, big)
        if big > settle_fraction * peak:
            last_big = j
        CM = CM @ M
        if big <= tail * float(total.max()) and j > 10:
            break
    return total, last_big, j + 1, peak


@pytest.mark.parametrize('case', ['f16', 'small-slow'])
def test_noise_terms_equal_term_by_term_sum(case):
    from modelerr_ros.core import observer
    if case == 'f16':
        model = f16.f16_observer_model()
        disc = model.discretize()
        L = model.observer_info(disc).L
        Ad, C = disc.Ad, model.C
    else:   # a slow mode: the sum runs to the term limit
        Ad = np.array([[0.9995, 0.01], [0.0, 0.5]])
        C = np.array([[1.0, 0.0], [0.0, 1.0]])
        L = np.array([[1e-4, 0.0], [0.0, 0.1]])
    total, settle = observer.noise_terms(Ad, C, L)
    ref, last_big, J, peak = _noise_terms_loop(Ad, C, L, observer.MAX_TERMS,
                                               observer.TAIL_START, observer.SETTLE_FRACTION)
    M = Ad - L @ C
    lam, V = np.linalg.eig(M)
    mag = np.abs(lam)
    tail = np.einsum('oi,i,ik->ok', np.abs(C @ V), mag ** J / (1.0 - mag),
                     np.abs(np.linalg.inv(V) @ L))
    # the blocked powers and products round like the one-at-a-time loop (1e-13 covers the
    # product order of the batched matrix product)
    np.testing.assert_allclose(total, ref + tail, rtol=1e-13, atol=0.0)
    level = observer.SETTLE_FRACTION * peak
    share = np.einsum('oi,ik->iok', np.abs(C @ V),
                      np.abs(np.linalg.inv(V) @ L)).reshape(mag.size, -1).max(axis=1)
    ref_settle = last_big + 1
    for i in range(mag.size):
        if share[i] * mag[i] ** J > level and 0 < mag[i] < 1:
            ref_settle = max(ref_settle, int(np.ceil(np.log(level / share[i]) / np.log(mag[i]))))
    assert settle == ref_settle


def test_write_npz_holds_the_csv_columns_exactly(tmp_path):
    """``monitor -o x.npz``: the CSV's columns as float64 arrays, bit for bit."""
    from modelerr_ros.core.records import write_csv, write_npz
    rng = np.random.default_rng(12)
    data = rng.normal(size=(5000, 3)) * 10.0 ** rng.integers(-30, 30, size=(5000, 3))
    data[:4, 1] = [0.0, -0.0, np.inf, 1e16]
    write_npz(tmp_path / 't.npz', ['time', 'q', 'alarm'], data)
    write_csv(tmp_path / 't.csv', ['time', 'q', 'alarm'], data)
    with np.load(tmp_path / 't.npz') as z:
        assert list(z.keys()) == ['time', 'q', 'alarm']
        back = np.column_stack([z[k] for k in z.keys()])
    text = np.loadtxt(tmp_path / 't.csv', delimiter=',', skiprows=1)
    assert back.tobytes() == data.tobytes() == text.tobytes()
    assert not list(tmp_path.glob('.*'))       # written atomically: no temporary left


@pytest.mark.parametrize('bad, match', [
    (np.zeros((3, 2)), r'table has shape \(3, 2\), expected \(3, 3\)'),
    (np.zeros((3, 3)), 'not unique'),
], ids=['columns', 'duplicate'])
def test_write_npz_bad_table(tmp_path, bad, match):
    from modelerr_ros.core.errors import ModelerrError
    from modelerr_ros.core.records import write_npz
    names = ['a', 'b', 'c'] if bad.shape[1] == 2 else ['a', 'a', 'c']
    with pytest.raises((ModelerrError, ValueError), match=match):
        write_npz(tmp_path / 't.npz', names, bad)


@pytest.mark.parametrize('ties', [False, True], ids=['distinct', 'ties'])
def test_smallest_rows_equal_a_full_sort(ties):
    """The LP's k smallest rows by partition: the first k of the sort by (key, id)."""
    from modelerr_ros.core.lp import _smallest
    rng = np.random.default_rng(5)
    for trial in range(50):
        n = int(rng.integers(1, 400))
        key = rng.integers(0, 6, n).astype(float) if ties else rng.random(n)
        ids = rng.permutation(10 * n)[:n]
        k = int(rng.integers(1, n + 3))
        ref = np.sort(np.lexsort((ids, key))[:k])
        np.testing.assert_array_equal(_smallest(key, ids, k), ref)
