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
The derivatives of a zero-order-hold discretisation, every uncertain entry at once, in numpy.

The derivative of ``expm(X)`` in the direction ``E`` (the Frechet derivative) is the upper
right block of ``expm([[X, E], [0, X]])`` (Van Loan). A model with ``k`` uncertain A and B
entries needs ``k`` of them, one per entry, all of the same matrix ``X = [[A, B], [0, 0]] T``
and so of the same scale: :func:`expm_batch` takes the ``k`` pair matrices as one stack, with
one scaling for all (chosen from ``X``'s norm, each direction ``E_j`` brought to that norm by
a power of two and the result divided by it), so that discretising costs a few batched
products instead of one exponential of the ``(k + 1) (n + r)`` block matrix that holds every
pair (ten times the arithmetic, and tens of small calls per step of a general-purpose
exponential).

:func:`zoh_derivatives` runs the same algorithm in C (``core._matexp.pairs``) when the package
was built with a compiler; the numpy functions here are its fallback and its reference.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import numpy.typing as npt

try:
    # the same algorithm in C (setup.py builds it when a compiler is there)
    from . import _matexp
except ImportError:  # pragma: no cover - installed without a compiler: numpy alone
    _matexp = None

# Higham (2005): the degree-13 Pade approximant meets unit roundoff for 1-norms up to this
THETA_13 = 5.371920351148152
# its coefficients b_0 .. b_13
PADE_13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
           1187353796428800.0, 129060195264000.0, 10559470521600.0, 670442572800.0,
           33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0)


def expm_batch(X: npt.ArrayLike, norm: float | None = None) -> np.ndarray:
    """
    Return ``exp`` of every matrix of a stack ``X`` (k, d, d), all with one scaling.

    Higham's 2005 scaling and squaring: the degree-13 Pade approximant of ``X / 2^s``, ``s``
    the smallest power of two that brings the largest 1-norm in the stack (or ``norm``) to
    at most 5.37, then ``s`` squarings; every step is one batched product for the whole
    stack. For matrices of one scale the common scaling is the one each would get alone.

    Parameters
    ----------
    X : array_like, shape (k, d, d)
        The stack of real matrices.
    norm : float, optional
        The 1-norm that chooses the scaling instead of the stack's largest.
        :func:`zoh_derivatives` gives that of ``X`` in the pairs ``[[X, E], [0, X]]``: the
        error of the Pade approximant's Frechet derivative depends on ``X`` alone (Al-Mohy
        and Higham, SIAM J. Matrix Anal. Appl. 30, 2009), not on the size of ``E``.

    Returns
    -------
    ndarray, shape (k, d, d)
        The exponentials.

    """
    A = np.array(X, dtype=float)
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise ValueError(f'expm_batch: expected a stack of square matrices (k, d, d), got '
                         f'shape {A.shape}')
    k, d, _ = A.shape
    if A.size == 0:
        return np.broadcast_to(np.eye(d), A.shape).copy()
    if not np.all(np.isfinite(A)):
        raise ValueError('expm_batch: every matrix must be finite')
    if norm is None:
        norm = float(np.abs(A).sum(axis=1).max())
    s = max(0, math.ceil(math.log2(norm / THETA_13))) if norm > THETA_13 else 0
    if s:
        A *= 2.0 ** -s
    b = PADE_13
    eye = np.eye(d)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2)
             + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
    V = (A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2)
         + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye)
    R = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        R = R @ R
    return R


def zoh_derivatives(A: np.ndarray, B: np.ndarray, dt: float,
                    entries: Sequence[tuple[str, int, int]],
                    scaling: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the derivatives of the sampled ``(Ad, Bd)`` with respect to A and B entries.

    Parameters
    ----------
    A, B : ndarray (n, n), (n, r)
        The continuous-time model.
    dt : float
        The sampling period.
    entries : sequence of (matrix, row, col)
        The entries (``'A'`` or ``'B'``).
    scaling : ndarray (n + r,), optional
        A diagonal balancing of ``[[A, B], [0, 0]]`` (powers of two, so exact): each pair is
        exponentiated as ``D^-1 X D`` and scaled back.

    Returns
    -------
    G : ndarray (k, n, n)
        ``dAd / d theta_k``.
    H : ndarray (k, n, r)
        ``dBd / d theta_k``.

    """
    n, r = B.shape
    d = n + r
    k = len(entries)
    if _matexp is not None and k and n:
        out = _pairs_c(A, B, dt, entries, scaling)
        if out is not None:
            return out
    X = np.zeros((k, 2 * d, 2 * d))
    X[:, :n, :n] = A * dt
    X[:, :n, n:d] = B * dt
    X[:, d:d + n, d:d + n] = A * dt
    X[:, d:d + n, d + n:] = B * dt
    cols = [d + (col if mat == 'A' else n + col) for mat, _, col in entries]
    for j, (_, row, _) in enumerate(entries):
        X[j, row, cols[j]] = dt
    if scaling is not None:
        sc = np.tile(np.asarray(scaling, dtype=float), 2)
        X = X / sc[None, :, None] * sc[None, None, :]
    # the scaling from X's 1-norm alone (the pair's Pade error is X's), and every direction
    # E_j brought by a power of two 2^p_j to between a quarter and a half of that norm: the
    # derivative is linear in E_j, so the result divided by 2^p_j is the same to rounding,
    # whatever the balancing made of the entry (a tiny A entry balanced to a huge E_j set s
    # for the whole stack and left nothing of X)
    norm = float(np.abs(X[0, :d, :d]).sum(axis=0).max()) if k else 0.0
    shift = np.zeros(k, dtype=int)
    for j, (_, row, _) in enumerate(entries):
        value = float(X[j, row, cols[j]])
        shift[j] = _direction_shift(value, norm)
        X[j, row, cols[j]] = math.ldexp(value, int(shift[j]))
    E = expm_batch(X, norm)
    L = E[:, :d, d:]
    if scaling is not None:
        sd = np.asarray(scaling, dtype=float)
        L = L * sd[None, :, None] / sd[None, None, :]
    L = np.ldexp(L, -shift[:, None, None])
    return L[:, :n, :n].copy(), L[:, :n, n:].copy()


def _direction_shift(value: float, norm: float) -> int:
    """
    Return the power p of two that brings ``|value| 2^p`` to a quarter to a half of ``norm``.

    With ``norm`` in ``[2^(e - 1), 2^e)``, ``|value| 2^p`` is in ``[2^(e - 2), 2^(e - 1))``
    (e = 1 when ``norm`` is 0 or not finite); p is 0 for a zero or non-finite value (left to
    :func:`expm_batch`'s own checks). ``_matexp.c`` (direction_shift) computes the same.
    """
    if value == 0.0 or not math.isfinite(value):
        return 0
    target = math.frexp(norm)[1] if norm > 0.0 and math.isfinite(norm) else 1
    return target - math.frexp(value)[1] - 1


def entry_codes(entries: Sequence[tuple[str, int, int]], n: int, r: int) -> np.ndarray | None:
    """
    Return the entries as ``_matexp`` takes them: int64 rows (kind, row, col), kind 0 for A, 1 B.

    None when one lies outside the (n, n) A or the (n, r) B.
    """
    rows = []
    for mat, row, col in entries:
        kind = 0 if mat == 'A' else 1
        if not (0 <= row < n and 0 <= col < (n if kind == 0 else r)):
            return None
        rows.append((kind, row, col))
    return np.array(rows, dtype=np.int64).reshape(len(rows), 3)   # one conversion (2 us)


def _pairs_c(A: np.ndarray, B: np.ndarray, dt: float, entries: Sequence[tuple[str, int, int]],
             scaling: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Return :func:`zoh_derivatives` from ``_matexp.pairs``, or None where it does not apply."""
    n, r = B.shape
    k = len(entries)
    if A.shape != (n, n) or (scaling is not None and np.shape(scaling) != (n + r,)):
        return None
    ent = entry_codes(entries, n, r)
    if ent is None:
        return None    # numpy's own indexing (and its errors)
    G, H = np.empty((k, n, n)), np.empty((k, n, r))
    sc = None if scaling is None else np.ascontiguousarray(scaling, dtype=float)
    code = _matexp.pairs(np.ascontiguousarray(A, dtype=float),
                         np.ascontiguousarray(B, dtype=float), float(dt), n, r, sc, ent, k,
                         G, H)
    return (G, H) if code == 0 else None
