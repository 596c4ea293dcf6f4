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
Nominal simulation and output sensitivities to the uncertain entries, batch and streaming.

Index convention (docs/method.md): a perturbation acting during sample interval ``q``
enters ``x(q + 1)`` and first shows in ``y`` at sample ``q + 1``. For an A or B entry ``k`` the
forcing of the sensitivity state in interval ``q`` is ``f_k(q) = G_k x_n(q) + H_k u(q)`` with the
exact derivatives ``G_k = dAd/dtheta_k``, ``H_k = dBd/dtheta_k`` of the sampled model (for a B
entry this is ``BId[:, i] u_l(q)``).

- slow: ``s_k(p + 1) = Ad s_k(p) + f_k(p)``, ``S_ok(p) = C_o s_k(p)`` (signed)
- rapid: ``R_ok(p) = sum_{j < P} |C_o Ad^j f_k(p - 1 - j)|`` (nonnegative, window ``P``)
- C entry ``(o, i)``: ``x_n,i(p)`` in output ``o``; D entry ``(o, l)``: ``u_l(p)`` in output ``o``.

Batch functions are vectorised over samples; :class:`SensitivityFilter` does the same recursion
one sample at a time with bounded work per sample. Both give the same numbers.

With an observer gain ``L`` (:mod:`modelerr_ros.core.observer`) the nominal response is the
one-step prediction ``yhat`` and the sensitivities are those of ``yhat`` with ``L`` fixed. The
state transition of every sensitivity is ``M = Ad - L C``; A and B entries keep their forcing
(from ``xhat``); a C entry ``(o, i)`` gains the forcing ``-L[:, o] xhat_i(p)`` and a D entry
``(o, l)`` the forcing ``-L[:, o] u_l(p)`` besides their direct term. An output that is missing
(NaN) at sample ``p`` gives no innovation: there ``M`` is ``Ad - L diag(finite) C``. Rapid
coefficients are ``|direct| + sum_{j < P} |C M^j f(p - 1 - j)|`` (with the steady ``M``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .errors import ShapeError
from .model import Discretization, LinearModel

try:
    # the recursions' inner loops in C (setup.py builds them when a compiler is there)
    from . import _kernels
except ImportError:  # pragma: no cover - installed without a compiler: NumPy and LAPACK
    _kernels = None


@dataclass(frozen=True)
class Sensitivities:
    """
    Nominal response and sensitivities of one record under one model.

    Attributes
    ----------
    x : ndarray, shape (N, n)
        Nominal state.
    yn : ndarray, shape (N, m)
        Nominal output.
    S : ndarray, shape (N, m, Q)
        Signed slow sensitivities of every entry (used by the least-squares correction).
    coef : ndarray, shape (N, m, Q)
        Nonnegative interval coefficients: ``|S|`` for slow entries, ``R`` for rapid ones.

    """

    x: np.ndarray
    yn: np.ndarray
    S: np.ndarray
    coef: np.ndarray


def window_kernels(model: LinearModel, disc: Discretization, window: int,
                   transition: np.ndarray | None = None) -> np.ndarray:
    """``C Ad^j`` (or ``C transition^j``) for ``j = 0 .. window-1``, shape (window, m, n)."""
    K = np.empty((window, model.m, model.n))
    P = np.array(model.C, dtype=float)
    T = disc.Ad if transition is None else transition
    for j in range(window):
        K[j] = P
        P = P @ T
    return K


def band_matrix(Ad: np.ndarray, N: int) -> np.ndarray:
    """
    Return the band storage (LAPACK, lower, 2d rows) of the recursion's matrix.

    The matrix is unit lower block-bidiagonal: unknowns ``z(0) .. z(N-1)`` in sample-major
    order, ``-Ad`` below the diagonal blocks (the first block row is ``z(0) = z0``).
    """
    d = Ad.shape[0]
    # column (p, jj) holds 1 on the diagonal and -Ad[i, jj] in row (p + 1, i), at band offset
    # d + i - jj; the last block's entries point past the matrix and are not referenced
    pattern = np.zeros((d, 2 * d))
    pattern[:, 0] = 1.0
    for i in range(d):
        for jj in range(d):
            pattern[jj, d + i - jj] = -Ad[i, jj]
    abT = np.empty((N, d, 2 * d))
    abT[:] = pattern
    return abT.reshape(N * d, 2 * d).T


def solve_recursion(ab: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """
    Overwrite ``rhs`` with the states of the recursion and return it.

    ``rhs`` (c, N, d), C-contiguous, holds ``z0`` in sample 0 and ``Bu(p)`` in sample
    ``p + 1``; ``ab`` comes from :func:`band_matrix`.

    Forward substitution of the banded unit lower-triangular system (LAPACK ``dtbtrs``, no
    pivoting): row by row the arithmetic of the plain recursion, in compiled code.
    """
    c, N, d = rhs.shape
    if c == 0 or d == 0 or N == 1:
        return rhs
    # imported here: scipy.linalg costs 0.3 s of start-up, and the compiled kernel needs none
    from scipy.linalg import lapack

    b = rhs.reshape(c, N * d).T                        # Fortran order: solved in place
    sol, info = lapack.dtbtrs(ab, b, uplo='L', diag='U', overwrite_b=1)
    if info != 0:  # pragma: no cover - unit diagonal: never singular
        raise ValueError(f'dtbtrs failed (info {info})')
    if not np.shares_memory(sol, rhs):  # pragma: no cover - f2py copied
        rhs[...] = sol.T.reshape(c, N, d)
    return rhs


def recursion(Ad: np.ndarray, rhs: np.ndarray, ab: np.ndarray | None = None) -> np.ndarray:
    """
    Overwrite ``rhs`` (c, N, d) with the states of ``z(p+1) = Ad z(p) + rhs[:, p+1]``.

    ``rhs`` is C-contiguous and holds ``z0`` in sample 0 (the layout of :func:`solve_recursion`).
    The compiled kernel runs the plain recursion; without it the banded solve does (``ab`` is
    its :func:`band_matrix`, built here when not given).
    """
    c, N, d = rhs.shape
    if c == 0 or d == 0 or N == 1:
        return rhs
    if _kernels is not None:
        _kernels.recurse(np.ascontiguousarray(Ad, dtype=float), rhs, c, N, d)
        return rhs
    return solve_recursion(band_matrix(Ad, N) if ab is None else ab, rhs)


def _entry_sensitivities(M: np.ndarray, G: np.ndarray, H: np.ndarray, C: np.ndarray,
                         x: np.ndarray, u: np.ndarray, cols: np.ndarray, S: np.ndarray,
                         s0: np.ndarray | None = None) -> np.ndarray:
    """
    Write ``C s_k(p)`` into ``S[:, :, cols[k]]`` for ``s_k(p+1) = M s_k(p) + G_k x + H_k u``.

    ``S`` (N, m, Q) is C-contiguous; ``s0`` (K, n) the initial sensitivity states (default
    zero). Returns ``s_k(N)`` (K, n), where a following segment starts. One pass of the
    compiled kernel, or the forcing products and the banded solve in NumPy.
    """
    N, m, Q = S.shape
    K, n = G.shape[0], M.shape[0]
    r = u.shape[1]
    state = np.zeros((K, n)) if s0 is None else np.array(s0, dtype=float).reshape(K, n)
    if K == 0 or N == 0:
        return state
    f = np.ascontiguousarray
    if _kernels is not None and n:
        _kernels.sensitivity(f(M, dtype=float), f(G, dtype=float), f(H, dtype=float),
                             f(C, dtype=float), f(x, dtype=float), f(u, dtype=float),
                             f(cols, dtype=np.int64), S, state, N, n, r, m, Q, K)
        return state
    s = np.empty((K, N, n))
    s[:, 0] = state
    for k in range(K):
        np.matmul(x[:N - 1], G[k].T, out=s[k, 1:])
        if H.size and np.any(H[k]):
            s[k, 1:] += u[:N - 1] @ H[k].T
    recursion(M, s)
    S[:, :, cols] = (s @ C.T).transpose(1, 2, 0)
    last = s[:, N - 1] @ M.T + np.einsum('kab,b->ka', G, x[N - 1])
    if H.size:
        last += np.einsum('kab,b->ka', H, u[N - 1])
    return last


def lti_columns(Ad: np.ndarray, B: np.ndarray, z0: np.ndarray | None = None,
                ab: np.ndarray | None = None) -> np.ndarray:
    """
    States of ``z(p+1) = Ad z(p) + B[k, p]`` for ``c`` systems stacked on the first axis.

    Parameters
    ----------
    Ad : ndarray (d, d)
        State matrix shared by the systems.
    B : ndarray (c, N, d)
        Forcing of each sample interval (sample ``N-1`` unused).
    z0 : ndarray (c, d), optional
        Initial states (default zero).
    ab : ndarray, optional
        :func:`band_matrix` of ``Ad`` and ``N``, when already built.

    Returns
    -------
    ndarray (c, N, d)

    """
    c, N, d = B.shape
    Z = np.empty((c, N, d))
    Z[:, 0] = 0.0 if z0 is None else z0
    Z[:, 1:] = B[:, :N - 1]
    return recursion(Ad, Z, ab)


def lti_response(Ad: np.ndarray, Bu: np.ndarray, z0: np.ndarray, block: int = 64,
                 output: np.ndarray | None = None) -> np.ndarray:
    """
    States of ``z(p+1) = Ad z(p) + Bu(p)`` for ``p = 0 .. N-1`` given ``z(0) = z0``.

    Several systems with the same ``Ad`` run at once when ``Bu`` has a third axis (see
    :func:`lti_columns`, which takes the systems on the first axis and avoids the copies).

    Parameters
    ----------
    Ad : ndarray (d, d)
        State matrix.
    Bu : ndarray (N, d) or (N, d, c)
        Forcing of each sample interval (the last row is unused).
    z0 : ndarray (d,) or (d, c)
        Initial state.
    block : int
        Unused (kept for callers of the former blocked recursion).
    output : ndarray (o, d), optional
        Return ``output @ z(p)`` instead of the states (shape (N, o) or (N, o, c)).

    """
    squeeze = Bu.ndim == 2
    F = Bu[:, :, None] if squeeze else Bu
    N, d, c = F.shape
    Ad = np.asarray(Ad, dtype=float)
    z = np.broadcast_to(np.asarray(z0, dtype=float).reshape(d, -1), (d, c))
    Z = lti_columns(Ad, F.transpose(2, 0, 1), z.T)              # (c, N, d)
    if output is not None:
        Z = Z @ np.asarray(output, dtype=float).T
    Z = Z.transpose(1, 2, 0)
    return Z[:, :, 0] if squeeze else Z


def simulate(model: LinearModel, disc: Discretization, u: npt.ArrayLike,
             x0: npt.ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    Nominal response ``x(p+1) = Ad x(p) + Bd u(p)``, ``y(p) = C x(p) + D u(p)``.

    Returns
    -------
    x : ndarray, shape (N, n)
    y : ndarray, shape (N, m)

    """
    U = np.asarray(u, dtype=float)
    z0 = np.array(model.x0 if x0 is None else x0, dtype=float)
    x = lti_columns(disc.Ad, (U @ disc.Bd.T)[None], z0[None])[0]
    y = x @ model.C.T + U @ model.D.T
    return x, y


def forcing_columns(disc: Discretization, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """
    Return the forcing with the entries first, shape (Q_dyn, N, n) (a view).

    One product ``x [G_1 .. G_Q]^T + u [H_1 .. H_Q]^T`` for all entries.
    """
    Qd, n = disc.G.shape[0], disc.G.shape[1]
    F = x @ disc.G.reshape(Qd * n, n).T
    if disc.H.size:
        F += u @ disc.H.reshape(Qd * n, -1).T
    return F.reshape(-1, Qd, n).transpose(1, 0, 2)


def _static_columns(model: LinearModel, x: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
    """Fill the C and D entries' coefficients (signed) into ``out`` (N, m, Q)."""
    for q, e in enumerate(model.uncertain):
        if e.matrix == 'C':
            out[:, e.row, q] = x[:, e.col]
        elif e.matrix == 'D':
            out[:, e.row, q] = u[:, e.col]


def _separable(disc: Discretization, k: int) -> tuple[np.ndarray, int] | None:
    """
    Return ``(b, index)`` when dynamic entry ``k`` has the forcing ``b w(q)``, else None.

    That is exactly one nonzero column of ``[G_k H_k]`` (B entries, A entries of discrete-time
    models); ``index`` is the regressor's column in ``[x, u]``.
    """
    Mk = np.concatenate([disc.G[k], disc.H[k]], axis=1) if disc.H.size else disc.G[k]
    cols = np.flatnonzero(np.any(Mk != 0.0, axis=0))
    if cols.size != 1:
        return None
    return Mk[:, cols[0]].copy(), int(cols[0])


CHUNK_SAMPLES = 4096   # outputs per pass of the windowed sums (kept in cache)


def rapid_window_sums(K: np.ndarray, F: np.ndarray, terms: list) -> np.ndarray:
    """
    ``R[p, o, k] = sum_{j < P} |K[j, o] . f_k(p - 1 - j)|`` for every entry ``k``.

    Parameters
    ----------
    K : ndarray (P, m, n)
        Window kernels (``C Ad^j`` or ``C M^j``).
    F : ndarray (c, N, n)
        Forcing of each entry.
    terms : list of length c
        Per entry, None or ``(b, w)`` when ``f_k(q) = b w(q)`` (``w`` of shape (N,)): then
        ``|K_j b| |w|`` is a correlation with nonnegative taps, summed directly by
        :func:`numpy.convolve`. The other entries' terms are summed tap by tap as in the
        definition, all those entries at once and a chunk of samples at a time (one small
        matrix product, absolute value and sum per tap and chunk, in cache).

    Returns
    -------
    ndarray (N, m, c)

    """
    P, m, n = K.shape
    c, N, _ = F.shape
    R = np.zeros((N, m, c))
    P = min(P, N - 1)
    if P < 1:
        return R
    full = []
    for k in range(c):
        sep = terms[k]
        if sep is None:
            full.append(k)
            continue
        b, w = sep
        h = np.abs(K[:P] @ b)                                 # (P, m) nonnegative taps
        aw = np.abs(w[:N - 1])
        for o in range(m):
            R[1:, o, k] = np.convolve(aw, h[:, o])[:N - 1]
    if not full:
        return R
    cf = len(full)
    # forcing rows q (sample-major, then entry): P zero rows before sample 0
    Fp = np.zeros((P + N, cf, n))
    Fp[P:] = F[full].transpose(1, 0, 2)
    Fp = Fp.reshape(-1, n)
    KT = np.ascontiguousarray(K[:P].transpose(0, 2, 1))       # (P, n, m)
    Rf = np.zeros((N, cf, m))
    Z = np.empty((CHUNK_SAMPLES * cf, m))
    for p0 in range(1, N, CHUNK_SAMPLES):
        nb = min(CHUNK_SAMPLES, N - p0)
        acc = Rf[p0:p0 + nb].reshape(nb * cf, m)
        z = Z[:nb * cf]
        for j in range(P):
            q0 = P + p0 - 1 - j                                # Fp row of q = p0 - 1 - j
            np.matmul(Fp[q0 * cf:(q0 + nb) * cf], KT[j], out=z)
            np.abs(z, out=z)
            acc += z
    R[:, :, full] = Rf.transpose(0, 2, 1)
    return R


def _no_coef(shape: tuple[int, ...]) -> np.ndarray:
    """Return a read-only all-NaN array of ``shape`` that takes no memory (a broadcast)."""
    return np.broadcast_to(np.float64(np.nan), shape)


def sensitivities(model: LinearModel, u: npt.ArrayLike, x0: npt.ArrayLike | None = None,
                  window: int | None = None, disc: Discretization | None = None,
                  y: npt.ArrayLike | None = None, gain: npt.ArrayLike | None = None,
                  rapid: bool = True) -> Sensitivities:
    """
    Batch nominal simulation, slow and rapid sensitivities for one record.

    Parameters
    ----------
    model : LinearModel
        Model with its uncertain entries (and observer, if any).
    u : array_like, shape (N, r)
        Measured inputs.
    x0 : array_like, shape (n,), optional
        Initial nominal state (default ``model.x0``).
    window : int, optional
        Rapid window in samples (default :meth:`LinearModel.default_window`).
    disc : Discretization, optional
        Reuse a discretisation of ``model``.
    y : array_like, shape (N, m), optional
        Measured outputs (NaN: missing); needed with ``gain``.
    gain : array_like, shape (n, m), optional
        Observer gain ``L``: the nominal response is the one-step predictor (None: open loop).
    rapid : bool
        Compute the interval coefficients (default). False, for callers that use only ``S``
        and ``yn`` (the correction iterations): ``coef`` is not computed and is a read-only
        all-NaN view of ``S``'s shape that takes no memory.

    """
    U = np.asarray(u, dtype=float)
    if U.ndim != 2 or U.shape[1] != model.r:
        raise ShapeError('u', (U.shape[0] if U.ndim else 0, model.r), U.shape)
    disc = model.discretize() if disc is None else disc
    if gain is not None:
        return _predictor_sensitivities(model, disc, U, y, x0, window, gain, rapid)
    N, Q = U.shape[0], model.Q
    z0 = np.array(model.x0 if x0 is None else x0, dtype=float)
    x = lti_columns(disc.Ad, (U @ disc.Bd.T)[None], z0[None])[0]
    yn = x @ model.C.T + U @ model.D.T
    dyn = model.dynamic_index
    # every column is written below when all entries are A or B entries (no zero fill)
    S = np.empty((N, model.m, Q)) if dyn.size == Q else np.zeros((N, model.m, Q))
    H = disc.H if disc.H.size else np.zeros((dyn.size, model.n, model.r))
    _entry_sensitivities(disc.Ad, disc.G, H, model.C, x, U, dyn, S)
    _static_columns(model, x, U, S)
    if not rapid:
        return Sensitivities(x=x, yn=yn, S=S, coef=_no_coef(S.shape))
    coef = np.abs(S)
    fast = [k for k, q in enumerate(dyn) if model.uncertain[q].variation == 'rapid']
    if fast and rapid:
        P = model.default_window() if window is None else int(window)
        K = window_kernels(model, disc, P)
        F = forcing_columns(disc, x, U)
        v = np.concatenate([x, U], axis=1)
        terms = []
        for k in fast:
            sep = _separable(disc, k)
            terms.append(None if sep is None else (sep[0], v[:, sep[1]]))
        coef[:, :, dyn[fast]] = rapid_window_sums(K, F[fast], terms)
    return Sensitivities(x=x, yn=yn, S=S, coef=coef)


def least_squares_terms(model: LinearModel, disc: Discretization, u: npt.ArrayLike,
                        y: npt.ArrayLike, x0: npt.ArrayLike | None = None,
                        gain: npt.ArrayLike | None = None, settle: int = 0,
                        output_weights: npt.ArrayLike | None = None
                        ) -> tuple[np.ndarray, np.ndarray] | None:
    """
    One record's least-squares sums ``(S^T S, S^T e)`` without keeping its sensitivities.

    The sums of :func:`modelerr_ros.core.correction.normal_terms` before its ``1/W``
    scaling: ``S`` the signed sensitivities of :func:`sensitivities` (the one-step predictor's
    with ``gain``), ``e = y - yn``, every row weighted by its output's weight, rows where
    ``y`` is missing (NaN) or among the first ``settle`` samples left out. One call of the
    compiled kernel (``_kernels.terms``) runs the nominal state (or the predictor), builds
    the rows 256 samples at a time (the states carried from one chunk to the next) and sums
    each chunk while it is in cache, so the (N, m, Q) array is never built: what every
    correction step but the last needs.

    Returns None where the kernel does not apply (not compiled, or a predictor with a
    missing output, whose transition changes at that sample): the caller then takes
    :func:`sensitivities` and ``normal_terms``.
    """
    U = np.ascontiguousarray(u, dtype=float)
    Y = np.ascontiguousarray(y, dtype=float)
    N, n, m, Q = U.shape[0], model.n, model.m, model.Q
    if _kernels is None or n == 0 or U.shape != (N, model.r) or Y.shape != (N, m):
        return None
    z0 = np.array(model.x0 if x0 is None else x0, dtype=float)
    # the kernel reads only as much of each array as the sizes say: wrong shapes must not
    # pass as the leading part of a larger array
    dyn = model.dynamic_index
    for what, arr, shape in (('x0', z0, (n,)), ('Ad', disc.Ad, (n, n)),
                             ('Bd', disc.Bd, (n, model.r)), ('G', disc.G, (dyn.size, n, n))):
        if arr.shape != shape:
            raise ShapeError(what, shape, arr.shape, f'model {model.name!r} has {n} states')
    if output_weights is not None and np.shape(output_weights) != (m,):
        raise ShapeError('output_weights', (m,), np.shape(output_weights), 'one per output')
    C, D = model.C, model.D
    if gain is None:
        M, G, P, V = disc.Ad, disc.G, disc.Bd, U
        cols = dyn
        H = disc.H if disc.H.size else np.zeros((cols.size, n, model.r))
    else:
        if not np.isfinite(Y).all():
            return None
        L = np.asarray(gain, dtype=float)
        if L.shape != (n, m):
            raise ShapeError('observer gain L', (n, m), L.shape)
        M = disc.Ad - L @ C
        # the predictor's state is driven by [u, y]: x(p+1) = M x(p) + (Bd - L D) u + L y
        P = np.concatenate([disc.Bd - L @ D, L], axis=1)
        V = np.concatenate([U, Y], axis=1)
        cols = np.arange(Q)
        G, H = _predictor_matrices(model, disc, L)
    ow = np.ones(m) if output_weights is None else np.asarray(output_weights, dtype=float)
    direct = np.zeros((Q, 3), dtype=np.int64)
    for q, e_ in enumerate(model.uncertain):
        if e_.matrix in ('C', 'D'):
            direct[q] = (1 if e_.matrix == 'C' else 2, e_.row, e_.col)
    A = np.zeros((Q, Q))
    r = np.zeros(Q)
    f = np.ascontiguousarray
    _kernels.terms(f(M, dtype=float), f(P, dtype=float), f(V, dtype=float), z0,
                   f(C, dtype=float), f(D, dtype=float), U, Y, f(ow, dtype=float),
                   f(G, dtype=float), f(H, dtype=float), f(cols, dtype=np.int64), direct, A, r,
                   N, n, model.r, m, Q, int(cols.size), P.shape[1], int(settle))
    return A, r


def _entry_forcing(model: LinearModel, disc: Discretization, L: np.ndarray, x: np.ndarray,
                   u: np.ndarray, fin: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    """
    Return the forcing, direct term and separable form of each predictor sensitivity.

    Shapes (Q, N, n) and (N, m, Q); the separable form is None or ``(b, w)`` per entry.

    ``fin`` (N, m) marks the outputs that give an innovation.
    """
    N, Q = x.shape[0], model.Q
    F = np.zeros((Q, N, model.n))
    Dt = np.zeros((N, model.m, Q))
    terms: list = [None] * Q
    dyn = model.dynamic_index
    if dyn.size:
        F[dyn] = forcing_columns(disc, x, u)
        v = np.concatenate([x, u], axis=1)
        for k, q in enumerate(dyn):
            sep = _separable(disc, k)
            if sep is not None:
                terms[q] = (sep[0], v[:, sep[1]])
    for q, e in enumerate(model.uncertain):
        if e.matrix in ('C', 'D'):
            w = x[:, e.col] if e.matrix == 'C' else u[:, e.col]
            Dt[:, e.row, q] = w
            wf = w * fin[:, e.row]
            F[q] = -wf[:, None] * L[None, :, e.row]
            terms[q] = (-L[:, e.row].copy(), wf)
    return F, Dt, terms


def _predictor_matrices(model: LinearModel, disc: Discretization, L: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """
    Return ``G_q`` (Q, n, n) and ``H_q`` (Q, n, r) of every predictor sensitivity.

    The forcing is ``G_q xhat + H_q u`` when every output gives an innovation (see
    :func:`_entry_forcing`).
    """
    Q, n, r = model.Q, model.n, model.r
    G = np.zeros((Q, n, n))
    H = np.zeros((Q, n, r))
    dyn = model.dynamic_index
    if dyn.size:
        G[dyn] = disc.G
        if disc.H.size:
            H[dyn] = disc.H
    for q, e in enumerate(model.uncertain):
        if e.matrix == 'C':
            G[q][:, e.col] = -L[:, e.row]
        elif e.matrix == 'D':
            H[q][:, e.col] = -L[:, e.row]
    return G, H


def _add_direct(model: LinearModel, x: np.ndarray, u: np.ndarray, S: np.ndarray) -> None:
    """Add the direct term of the C and D entries (``xhat_i`` or ``u_l`` in output ``o``)."""
    for q, e in enumerate(model.uncertain):
        if e.matrix == 'C':
            S[:, e.row, q] += x[:, e.col]
        elif e.matrix == 'D':
            S[:, e.row, q] += u[:, e.col]


def _predictor_sensitivities(model: LinearModel, disc: Discretization, U: np.ndarray,
                             y: npt.ArrayLike | None, x0: npt.ArrayLike | None,
                             window: int | None, gain: npt.ArrayLike,
                             rapid: bool = True) -> Sensitivities:
    """Batch one-step predictor and its sensitivities with the gain held fixed."""
    if y is None:
        raise ValueError('the predictor needs the measured outputs y')
    Y = np.asarray(y, dtype=float)
    N = U.shape[0]
    if Y.shape != (N, model.m):
        raise ShapeError('y', (N, model.m), Y.shape)
    L = np.asarray(gain, dtype=float)
    if L.shape != (model.n, model.m):
        raise ShapeError('observer gain L', (model.n, model.m), L.shape)
    C, D, Ad, Bd = model.C, model.D, disc.Ad, disc.Bd
    fin = np.isfinite(Y)
    M = Ad - L @ C
    z0 = np.array(model.x0 if x0 is None else x0, dtype=float)
    if fin.all():
        x = lti_columns(M, (U @ (Bd - L @ D).T + Y @ L.T)[None], z0[None])[0]
    else:
        x = np.empty((N, model.n))
        x[0] = z0
        Y0 = np.where(fin, Y, 0.0)
        for p in range(N - 1):
            e = np.where(fin[p], Y0[p] - C @ x[p] - D @ U[p], 0.0)
            x[p + 1] = Ad @ x[p] + Bd @ U[p] + L @ e
    yn = x @ C.T + U @ D.T
    fast = [q for q, e in enumerate(model.uncertain) if e.variation == 'rapid']
    Q = model.Q
    F: np.ndarray | None = None
    Dt: np.ndarray | None = None
    terms: list | None = None
    if fin.all():
        # every innovation present: the forcing of each entry is G_q xhat + H_q u
        Gq, Hq = _predictor_matrices(model, disc, L)
        S = np.empty((N, model.m, Q))
        _entry_sensitivities(M, Gq, Hq, C, x, U, np.arange(Q), S)
        _add_direct(model, x, U, S)
    else:
        F, Dt, terms = _entry_forcing(model, disc, L, x, U, fin)
        s = np.zeros((N, model.n, Q))
        Ft = F.transpose(1, 2, 0)
        for p in range(N - 1):
            Mp = Ad - (L * fin[p][None, :]) @ C
            s[p + 1] = Mp @ s[p] + Ft[p]
        S = np.einsum('oa,pak->pok', C, s) + Dt
    if not rapid:
        return Sensitivities(x=x, yn=yn, S=S, coef=_no_coef(S.shape))
    coef = np.abs(S)
    if fast and rapid:
        if F is None or Dt is None or terms is None:
            F, Dt, terms = _entry_forcing(model, disc, L, x, U, fin)
        P = model.default_window() if window is None else int(window)
        K = window_kernels(model, disc, P, M)
        R = rapid_window_sums(K, F[fast], [terms[q] for q in fast])
        coef[:, :, fast] = np.abs(Dt[:, :, fast]) + R
    return Sensitivities(x=x, yn=yn, S=S, coef=coef)


class SensitivityFilter:
    """
    Streaming nominal simulation and sensitivities: one sample in, one row set out.

    Work per sample is bounded: ``O(n^2 Q)`` for slow entries plus ``O(P m n Q_rapid)`` for
    rapid ones, independent of how many samples came before.

    Parameters
    ----------
    model : LinearModel
    x0 : array_like, optional
        Initial nominal state (default ``model.x0``).
    window : int, optional
        Rapid window in samples.
    disc : Discretization, optional
    gain : array_like (n, m), optional
        Observer gain: the nominal response is the one-step predictor, and :meth:`step` needs
        the measured outputs.

    """

    def __init__(self, model: LinearModel, x0: npt.ArrayLike | None = None,
                 window: int | None = None, disc: Discretization | None = None,
                 gain: npt.ArrayLike | None = None) -> None:
        self.model = model
        self.disc = model.discretize() if disc is None else disc
        self.gain = None if gain is None else np.asarray(gain, dtype=float)
        self.window_arg = None if window is None else int(window)
        if self.gain is not None:
            if self.gain.shape != (model.n, model.m):
                raise ShapeError('observer gain L', (model.n, model.m), self.gain.shape)
            self._init_observer(x0)
            return
        self.dyn = model.dynamic_index
        self.rapid = np.array([k for k, q in enumerate(self.dyn)
                               if model.uncertain[q].variation == 'rapid'], dtype=int)
        self.window = model.default_window() if window is None else int(window)
        self.x = np.array(model.x0 if x0 is None else x0, dtype=float)
        self.s = np.zeros((model.n, self.dyn.size))
        if self.rapid.size:
            # kernels in chronological order so a contiguous slice of the doubled ring buffer
            # (oldest .. newest forcing) lines up with C Ad^(P-1) .. C Ad^0
            self._K = window_kernels(model, self.disc, self.window)[::-1].copy()
            self._buf = np.zeros((2 * self.window, model.n, self.rapid.size))
            self._pos = 0
        self.samples = 0

    def _init_observer(self, x0: npt.ArrayLike | None) -> None:
        model = self.model
        self.dyn = model.dynamic_index
        self.window = model.default_window() if self.window_arg is None else self.window_arg
        self.x = np.array(model.x0 if x0 is None else x0, dtype=float)
        self.s = np.zeros((model.n, model.Q))
        self.M = self.disc.Ad - self.gain @ model.C
        cd = [(q, e) for q, e in enumerate(model.uncertain) if e.matrix in ('C', 'D')]
        self._cd = np.array([q for q, _ in cd], dtype=int)
        self._cd_row = np.array([e.row for _, e in cd], dtype=int)
        self._cd_x = np.array([e.col if e.matrix == 'C' else 0 for _, e in cd], dtype=int)
        self._cd_u = np.array([e.col if e.matrix == 'D' else 0 for _, e in cd], dtype=int)
        self._cd_is_c = np.array([e.matrix == 'C' for _, e in cd], dtype=bool)
        self.rapid = np.array([q for q, e in enumerate(model.uncertain)
                               if e.variation == 'rapid'], dtype=int)
        if self.rapid.size:
            self._K = window_kernels(model, self.disc, self.window, self.M)[::-1].copy()
            self._buf = np.zeros((2 * self.window, model.n, self.rapid.size))
            self._pos = 0
        self.samples = 0

    def _step_observer(self, uu: np.ndarray, y: npt.ArrayLike | None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        model, disc, L = self.model, self.disc, self.gain
        if y is None:
            raise ValueError('the predictor needs the measured outputs y at every step')
        assert L is not None, 'an observer step without a gain'  # set with the observer
        yy = np.asarray(y, dtype=float).reshape(model.m)
        fin = np.isfinite(yy)
        x = self.x
        yn = model.C @ x + model.D @ uu
        # one sample of _entry_forcing
        f = np.zeros((model.n, model.Q))
        direct = np.zeros((model.m, model.Q))
        if self.dyn.size:
            fd = np.einsum('kab,b->ak', disc.G, x)
            if disc.H.size:
                fd += np.einsum('kab,b->ak', disc.H, uu)
            f[:, self.dyn] = fd
        if self._cd.size:
            w = np.where(self._cd_is_c, x[self._cd_x],
                         uu[self._cd_u] if uu.size else 0.0)
            direct[self._cd_row, self._cd] = w
            f[:, self._cd] = -L[:, self._cd_row] * (w * fin[self._cd_row])[None, :]
        S = model.C @ self.s + direct
        coef = np.abs(S)
        if self.rapid.size:
            P = self.window
            win = self._buf[self._pos:self._pos + P]
            R = np.abs(np.einsum('joa,jak->jok', self._K, win)).sum(axis=0)
            coef[:, self.rapid] = np.abs(direct[:, self.rapid]) + R
            fr = f[:, self.rapid]
            self._buf[self._pos] = fr
            self._buf[self._pos + P] = fr
            self._pos = (self._pos + 1) % P
        if fin.all():
            self.s = self.M @ self.s + f
            e = yy - yn
        else:
            self.s = (disc.Ad - (L * fin[None, :]) @ model.C) @ self.s + f
            e = np.where(fin, yy - yn, 0.0)
        self.x = disc.Ad @ x + disc.Bd @ uu + L @ e
        self.samples += 1
        return x.copy(), yn, S, coef

    def step(self, u: npt.ArrayLike, y: npt.ArrayLike | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Advance by one sample.

        The input is ``u`` (shape (r,)) and, with an observer, the measured outputs ``y``
        (shape (m,), NaN: missing).

        Returns
        -------
        x : ndarray (n,)
            Nominal state at this sample.
        yn : ndarray (m,)
            Nominal output at this sample.
        S : ndarray (m, Q)
            Signed slow sensitivities at this sample.
        coef : ndarray (m, Q)
            Interval coefficients at this sample.

        """
        model, disc = self.model, self.disc
        uu = np.asarray(u, dtype=float).reshape(model.r)
        if self.gain is not None:
            return self._step_observer(uu, y)
        x = self.x
        yn = model.C @ x + model.D @ uu
        S = np.zeros((model.m, model.Q))
        if self.dyn.size:
            S[:, self.dyn] = model.C @ self.s
        xs, us = x[None, :], uu[None, :]
        _static_columns(model, xs, us, S[None])
        coef = np.abs(S)
        if self.dyn.size:
            f = np.einsum('kab,b->ak', disc.G, x)
            if disc.H.size:
                f += np.einsum('kab,b->ak', disc.H, uu)
        if self.rapid.size:
            P = self.window
            win = self._buf[self._pos:self._pos + P]
            R = np.abs(np.einsum('joa,jak->jok', self._K, win)).sum(axis=0)
            coef[:, self.dyn[self.rapid]] = R
            fr = f[:, self.rapid]
            self._buf[self._pos] = fr
            self._buf[self._pos + P] = fr
            self._pos = (self._pos + 1) % P
            # after the write, slice [pos, pos+P) holds the last P forcings, oldest first
        if self.dyn.size:
            self.s = disc.Ad @ self.s + f
        self.x = disc.Ad @ x + disc.Bd @ uu
        self.samples += 1
        return x.copy(), yn, S, coef
