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
The matrix exponential in numpy alone: scaling and squaring with Pade approximants.

:func:`expm` follows the algorithm of Al-Mohy and Higham, *A new scaling and squaring algorithm
for the matrix exponential* (SIAM J. Matrix Anal. Appl. 31, 2009), which refines Higham's 2005
algorithm and is the one ``scipy.linalg.expm`` uses: the Pade degree m (3, 5, 7, 9 or 13) and the
number of squarings s are chosen from the 1-norms of powers of A, a degree below 13 is taken
without scaling when it is accurate enough, and the exact bound on the truncation error
(through the 1-norm of ``|A|^(2m+1)``) prevents the over-scaling of badly scaled matrices. For a
triangular matrix the diagonal and the first off-diagonal are recomputed exactly at every
squaring.

It exists so that discretising a model (``LinearModel.discretize``) does not import scipy: the
``modelerr`` commands that do not design an observer then start without ``scipy.linalg``
(a quarter of a second of start-up on a 2-core VM).

:func:`expm` and :func:`balance` run the same algorithms in C (``core._matexp``) when the
package was built with a compiler: the numbers are these functions' to rounding, ten times
faster on small matrices. A triangular matrix (its diagonal fix-ups), a non-finite one and an
install without the extension take the numpy functions here.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt

try:
    # the same algorithms in C (setup.py builds them when a compiler is there)
    from . import _matexp
except ImportError:  # pragma: no cover - installed without a compiler: numpy alone
    _matexp = None

UNIT_ROUNDOFF = 2.0 ** -53
# theta_m: the largest 1-norm (of the scaled matrix, through the eta bounds) for which the
# degree-m Pade approximant meets unit roundoff in backward error. theta_13 is 4.25, not the
# 5.37 of the 2005 paper, as in scipy (one more squaring for a better-conditioned Pade solve).
THETA = {3: 1.495585217958292e-2, 5: 2.539398330063230e-1, 7: 9.504178996162932e-1,
         9: 2.097847961257068e0, 13: 4.25}


def _pade_coefficients(m: int) -> list[float]:
    """Return b_0..b_m of the degree-m Pade approximant of exp (b_m = 1)."""
    return [float(math.factorial(2 * m - k) // (math.factorial(k) * math.factorial(m - k)))
            for k in range(m + 1)]


def _error_coefficient(m: int) -> float:
    """Return u / |c_(2m+1)|, c_(2m+1) the leading coefficient of exp(x) - r_m(x)."""
    c = math.factorial(m) ** 2 / (math.factorial(2 * m) * math.factorial(2 * m + 1))
    return UNIT_ROUNDOFF / c


_B = {m: _pade_coefficients(m) for m in THETA}
_LOG2_COEFF = {m: math.log2(_error_coefficient(m)) for m in THETA}
BALANCE_SWEEPS = 4
_TINY = np.finfo(float).tiny    # the smallest normal number


@functools.lru_cache(maxsize=32)
def _off_diagonal(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the flat indices of the entries below and above the diagonal of an n x n."""
    i, j = np.divmod(np.arange(n * n), n)
    return np.flatnonzero(i > j), np.flatnonzero(i < j)


def _norm1(a: np.ndarray) -> float:
    """Return the 1-norm (largest absolute column sum)."""
    return float(np.abs(a).sum(axis=0).max())


class _AbsPowers:
    """
    1-norms of powers of ``|A|`` by products of a row vector (``1^T |A|^k``).

    ``1^T |A|^k`` holds the column sums of the non-negative ``|A|^k``, so its largest entry is
    the exact 1-norm. The vector advances by ``|A|^4`` where it can (the norms asked for are
    of powers 7, 11, 15, 19 and 27) and is renormalised at every product, its logarithm kept,
    so that no power overflows.
    """

    def __init__(self, a: np.ndarray, norm_a: float):
        self.absa = np.abs(a)
        self.abs4 = None if norm_a > 1e60 else False    # False: not computed yet
        self.v = np.ones(a.shape[0])
        self.power = 0
        self.log2 = 0.0        # log2 of the scale factored out of v
        self.shift = 0.0       # log2 of the scaling of A since power 0 (per power)

    def log2_norm(self, power: int) -> float:
        """Return log2 of the 1-norm of ``|2^-s A|^power`` (-inf when it is 0)."""
        while self.power < power and self.log2 > -math.inf:
            if power - self.power >= 4 and self.abs4 is not None:
                if self.abs4 is False:
                    a2 = self.absa @ self.absa
                    self.abs4 = a2 @ a2
                self.v = self.v @ self.abs4
                self.power += 4
            else:
                self.v = self.v @ self.absa
                self.power += 1
            top = float(self.v.max())
            if top == 0.0:
                self.log2 = -math.inf
                break
            self.v /= top
            self.log2 += math.log2(top)
        return self.log2 - self.shift * power

    def scale(self, s: int) -> None:
        """Make later norms those of ``2^-s |A|``."""
        self.shift = float(s)


def _ell(powers: _AbsPowers, m: int, log2_norm_a: float) -> int:
    """Return the extra squarings the error bound of degree m asks for (Al-Mohy & Higham)."""
    log2_alpha = powers.log2_norm(2 * m + 1) - log2_norm_a - _LOG2_COEFF[m]
    if log2_alpha == -math.inf:
        return 0
    return max(math.ceil(log2_alpha / (2 * m)), 0)


def pade_structure(a: np.ndarray) -> tuple[int, int, dict[int, np.ndarray]]:
    """
    Choose the Pade degree m and the number of squarings s for ``expm(a)``.

    Returns m, s and the even powers ``{2: A^2, 4: A^4, 6: A^6 (, 8: A^8)}`` that the
    approximant needs, already scaled by ``2^-s`` when s > 0 (A itself is scaled by the
    caller).
    """
    norm_a = _norm1(a)
    if norm_a == 0.0:
        return 3, 0, {2: np.zeros_like(a)}
    log2_norm_a = math.log2(norm_a)
    powers = _AbsPowers(a, norm_a)
    A2 = a @ a
    A4 = A2 @ A2
    A6 = A4 @ A2
    d4 = _norm1(A4) ** 0.25
    d6 = _norm1(A6) ** (1.0 / 6.0)
    eta1 = max(d4, d6)
    if eta1 < THETA[3] and _ell(powers, 3, log2_norm_a) == 0:
        return 3, 0, {2: A2}
    if eta1 < THETA[5] and _ell(powers, 5, log2_norm_a) == 0:
        return 5, 0, {2: A2, 4: A4}
    A8 = A4 @ A4
    d8 = _norm1(A8) ** 0.125
    eta3 = max(d6, d8)
    if eta3 < THETA[7] and _ell(powers, 7, log2_norm_a) == 0:
        return 7, 0, {2: A2, 4: A4, 6: A6}
    if eta3 < THETA[9] and _ell(powers, 9, log2_norm_a) == 0:
        return 9, 0, {2: A2, 4: A4, 6: A6, 8: A8}
    d10 = _norm1(A6 @ A4) ** 0.1
    eta5 = min(eta3, max(d8, d10))
    s = 0 if eta5 == 0.0 else max(math.ceil(math.log2(eta5 / THETA[13])), 0)
    powers.scale(s)
    s += _ell(powers, 13, log2_norm_a - s)
    if s:
        A2 = A2 * 4.0 ** -s
        A4 = A4 * 16.0 ** -s
        A6 = A6 * 64.0 ** -s
    return 13, s, {2: A2, 4: A4, 6: A6}


def _pade(a: np.ndarray, m: int, p: dict[int, np.ndarray]) -> np.ndarray:
    """Return r_m(a) = (V - U)^-1 (V + U) as I + 2 (V - U)^-1 U."""
    b = _B[m]
    n = a.shape[0]
    eye = np.eye(n)
    if m == 13:
        A2, A4, A6 = p[2], p[4], p[6]
        inner_u = A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2)
        U = a @ (inner_u + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
        V = (A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2)
             + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye)
    else:
        odd = b[1] * eye
        V = b[0] * eye
        for k in range(2, m + 1, 2):
            odd = odd + b[k + 1] * p[k]
            V = V + b[k] * p[k]
        U = a @ odd
    R = 2.0 * np.linalg.solve(V - U, U)
    R[np.diag_indices(n)] += 1.0
    return R


def balance(a: np.ndarray) -> np.ndarray:
    """
    Return exponents e such that ``D^-1 a D``, ``D = diag(2^e)``, has balanced rows and columns.

    Every index is scaled at once towards the power of two that equalises its off-diagonal
    row and column sums (Osborne's balancing, which LAPACK's ``gebal`` does one index at a
    time); the sweeps stop when no index changes, after four at most (the F-16's 1-norm falls
    from 107 to 1.8 in one, 0.72 in four). Powers of two make the similarity exact, so it
    changes only the rounding: small entries of a badly scaled matrix (the F-16's ft and ft/s
    against rad) are then computed to their own precision, not to that of the largest entry.
    """
    n = a.shape[0]
    if _matexp is not None and n and a.shape == (n, n) and np.all(np.isfinite(a)):
        e = np.empty(n)
        _matexp.balance(np.ascontiguousarray(a, dtype=float), n, e)
        return e
    return _balance(a)


def _balance(a: np.ndarray) -> np.ndarray:
    """Return :func:`balance`'s exponents, computed in numpy."""
    n = a.shape[0]
    off = np.abs(a)
    off[np.diag_indices(n)] = 0.0
    e = np.zeros(n)
    with np.errstate(divide='ignore', invalid='ignore'):
        for _ in range(BALANCE_SWEEPS):
            c, r = off.sum(axis=0), off.sum(axis=1)
            # half of the balancing exponent (all indices move at once: a full step
            # oscillates); an index with an empty row or column stays (inf or nan here)
            k = np.rint(0.25 * np.log2(r / c))
            k[~np.isfinite(k)] = 0.0
            f = np.exp2(k)
            # as gebal: an index is rescaled only when that lowers its row + column sum by 5 %
            k[c * f + r / f >= 0.95 * (c + r)] = 0.0
            if not k.any():
                break
            e += k
            f = np.exp2(k)
            off *= f[None, :] / f[:, None]
    return e


def _exp_divided_difference(x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """
    Return ``(exp(x2) - exp(x1)) / (x2 - x1)`` for consecutive entries, exp(x1) where equal.

    ``x`` are the diagonal entries (scaled), ``h`` their consecutive differences; the form
    ``exp((x1 + x2) / 2) sinh(h / 2) / (h / 2)`` has no cancellation when they are close
    (Higham, Functions of Matrices, eq. 10.42). Far apart it overflows or underflows: past
    ``|h| / 2 ~ 710`` sinh is inf (times an exp(mid) of 0: NaN), and an exp(mid) below the
    smallest normal number loses what sinh would restore. There the difference is taken
    directly, as ``exp(max(x1, x2)) (1 - exp(-|h|)) / |h|`` (the same quotient, with no
    ``inf - inf``), which has no cancellation either once ``|h| > 2``; wherever the sinh
    form is a finite normal number it is kept, bit for bit.
    """
    mid = 0.5 * (x[:-1] + x[1:])
    half = 0.5 * h
    safe = np.where(half == 0.0, 1.0, half)
    with np.errstate(over='ignore', under='ignore', invalid='ignore'):
        out = np.exp(mid) * np.where(half == 0.0, 1.0, np.sinh(safe) / safe)
        bad = ~(np.isfinite(out) & (out >= _TINY)) & (np.abs(half) > 1.0)
        if bad.any():
            top = np.maximum(x[:-1], x[1:])[bad]
            gap = np.abs(h[bad])
            out[bad] = np.exp(top) * -np.expm1(-gap) / gap
    return out


def expm(a: npt.ArrayLike, scaling: np.ndarray | None = None) -> np.ndarray:
    """
    Return the matrix exponential of a real square matrix.

    Parameters
    ----------
    a : array_like, shape (n, n)
        A real matrix.
    scaling : ndarray, shape (n,), optional
        Balancing exponents to use instead of computing them (:func:`balance`), e.g. those of
        a matrix of the same structure; any exponents give the same exponential (the
        similarity is exact), good ones make its small entries accurate.

    Returns
    -------
    ndarray, shape (n, n)
        ``exp(a)``, the same as ``scipy.linalg.expm(a)`` to rounding (the same algorithm;
        for n >= 400 the 1-norms are exact where scipy estimates them, which can only choose a
        higher degree or one more squaring).

    """
    # a C-ordered copy: the compiled path takes C-contiguous buffers only (a transposed or
    # Fortran-ordered input would be refused there)
    a = np.array(a, dtype=float, order='C')
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f'expm needs a square matrix, got shape {a.shape}')
    n = a.shape[0]
    if n == 0:
        return np.zeros((0, 0))
    if n == 1:
        return np.exp(a)
    below, above = _off_diagonal(n)
    flat = a.ravel()
    upper = not flat[below].any()
    lower = not flat[above].any()
    if upper and lower:
        return np.diag(np.exp(np.diag(a)))
    if _matexp is not None and not (upper or lower) and (scaling is None
                                                         or np.shape(scaling) == (n,)):
        out = np.empty((n, n))
        sc = None if scaling is None else np.ascontiguousarray(scaling, dtype=float)
        if _matexp.expm(a, n, sc, out) == 0:
            return out
    b, e = balanced(a, scaling)
    if b is a:
        return _expm(a, upper, lower)
    return _expm(b, upper, lower) * (np.exp2(e)[:, None] * np.exp2(-e)[None, :])


def balanced(a: np.ndarray, scaling: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """
    Return ``(D^-1 a D, e)``, ``D = diag(2^e)`` (:func:`balance`, or ``scaling``), or ``(a, 0)``.

    The balanced matrix is kept only when it has a smaller 1-norm (balancing can raise it).
    """
    e = balance(a) if scaling is None else np.asarray(scaling, dtype=float)
    if np.any(e):
        b = a * (np.exp2(e)[None, :] * np.exp2(-e)[:, None])
        if _norm1(b) < _norm1(a):
            return b, e
    return a, np.zeros(a.shape[0])


def _expm(a: np.ndarray, upper: bool, lower: bool) -> np.ndarray:
    """Return exp(a) of a matrix that is not diagonal (``upper``/``lower``: triangular)."""
    n = a.shape[0]
    m, s, p = pade_structure(a)
    if s == 0:
        return _pade(a, m, p)
    R = _pade(a * 2.0 ** -s, m, p)
    if not (upper or lower):
        for _ in range(s):
            R = R @ R
        return R
    # triangular: Code Fragment 2.1 of Al-Mohy and Higham, the diagonal and the first
    # off-diagonal of every square from their closed forms
    diag = np.diag(a)
    off = np.diag(a, 1) if upper else np.diag(a, -1)
    h = np.diff(diag)
    idx = np.arange(n - 1)
    rows, cols = (idx, idx + 1) if upper else (idx + 1, idx)
    R[np.diag_indices(n)] = np.exp(diag * 2.0 ** -s)
    for i in range(s - 1, -1, -1):
        R = R @ R
        scale = 2.0 ** -i
        R[np.diag_indices(n)] = np.exp(diag * scale)
        R[rows, cols] = _exp_divided_difference(diag * scale, h * scale) * (off * scale)
    return np.triu(R) if upper else np.tril(R)
