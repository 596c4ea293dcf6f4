"""Nominal simulation and output sensitivities to the uncertain entries, batch and streaming.

Index convention (METHOD.md section 2): a perturbation acting during sample interval ``q``
enters ``x(q + 1)`` and first shows in ``y`` at sample ``q + 1``. For an A or B entry ``k`` the
forcing of the sensitivity state in interval ``q`` is ``f_k(q) = G_k x_n(q) + H_k u(q)`` with the
exact derivatives ``G_k = dAd/dtheta_k``, ``H_k = dBd/dtheta_k`` of the sampled model (for a B
entry this is ``BId[:, i] u_l(q)``).

- slow: ``s_k(p + 1) = Ad s_k(p) + f_k(p)``, ``S_ok(p) = C_o s_k(p)`` (signed)
- rapid: ``R_ok(p) = sum_{j < P} |C_o Ad^j f_k(p - 1 - j)|`` (nonnegative, window ``P``)
- C entry ``(o, i)``: ``x_n,i(p)`` in output ``o``; D entry ``(o, l)``: ``u_l(p)`` in output ``o``.

Batch functions are vectorised over samples; :class:`SensitivityFilter` does the same recursion
one sample at a time with bounded work per sample. Both give the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .errors import ShapeError
from .model import Discretization, LinearModel


@dataclass(frozen=True)
class Sensitivities:
    """Nominal response and sensitivities of one record under one model.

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


def window_kernels(model: LinearModel, disc: Discretization, window: int) -> np.ndarray:
    """``C Ad^j`` for ``j = 0 .. window-1``, shape (window, m, n)."""
    K = np.empty((window, model.m, model.n))
    P = np.array(model.C, dtype=float)
    for j in range(window):
        K[j] = P
        P = P @ disc.Ad
    return K


def lti_response(Ad: np.ndarray, Bu: np.ndarray, z0: np.ndarray, block: int = 64) -> np.ndarray:
    """States of ``z(p+1) = Ad z(p) + Bu(p)`` for ``p = 0 .. N-1`` given ``z(0) = z0``.

    Processes ``block`` samples per step with precomputed powers of ``Ad`` (a block Toeplitz
    product), so the Python loop runs ``N / block`` times instead of ``N``. Several systems
    with the same ``Ad`` run at once when ``Bu`` has a third axis.

    Parameters
    ----------
    Ad : ndarray (d, d)
    Bu : ndarray (N, d) or (N, d, c)
        Forcing of each sample interval (the last row is unused).
    z0 : ndarray (d,) or (d, c)
    """
    squeeze = Bu.ndim == 2
    F = Bu[:, :, None] if squeeze else Bu
    N, d, c = F.shape
    Z = np.empty((N, d, c))
    Z[0] = np.asarray(z0, dtype=float).reshape(d, -1)
    L = max(1, min(block, N - 1))
    powers = np.empty((L + 1, d, d))
    powers[0] = np.eye(d)
    for k in range(1, L + 1):
        powers[k] = Ad @ powers[k - 1]
    # T[i, j] = Ad^(i - j) for j <= i: the block's state i+1 from forcing j
    T = np.zeros((L, L, d, d))
    for i in range(L):
        T[i, :i + 1] = powers[i::-1]
    T2 = T.transpose(0, 2, 1, 3).reshape(L * d, L * d)
    P = powers[1:].reshape(L * d, d)
    p = 0
    while p < N - 1:
        k = min(L, N - 1 - p)
        if k == L:
            blk = P @ Z[p] + T2 @ F[p:p + L].reshape(L * d, c)
            Z[p + 1:p + 1 + L] = blk.reshape(L, d, c)
        else:
            for i in range(k):
                Z[p + 1 + i] = Ad @ Z[p + i] + F[p + i]
        p += k
    return Z[:, :, 0] if squeeze else Z


def simulate(model: LinearModel, disc: Discretization, u: npt.ArrayLike,
             x0: npt.ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Nominal response ``x(p+1) = Ad x(p) + Bd u(p)``, ``y(p) = C x(p) + D u(p)``.

    Returns
    -------
    x : ndarray, shape (N, n)
    y : ndarray, shape (N, m)
    """
    U = np.asarray(u, dtype=float)
    z0 = np.array(model.x0 if x0 is None else x0, dtype=float)
    x = lti_response(disc.Ad, U @ disc.Bd.T, z0)
    y = x @ model.C.T + U @ model.D.T
    return x, y


def forcing(disc: Discretization, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Forcing of the dynamic entries' sensitivity states, shape (N, n, Q_dyn)."""
    F = np.einsum('kab,pb->pak', disc.G, x)
    if disc.H.size:
        F += np.einsum('kab,pb->pak', disc.H, u)
    return F


def _static_columns(model: LinearModel, x: np.ndarray, u: np.ndarray, out: np.ndarray) -> None:
    """Fill the C and D entries' coefficients (signed) into ``out`` (N, m, Q)."""
    for q, e in enumerate(model.uncertain):
        if e.matrix == 'C':
            out[:, e.row, q] = x[:, e.col]
        elif e.matrix == 'D':
            out[:, e.row, q] = u[:, e.col]


def sensitivities(model: LinearModel, u: npt.ArrayLike, x0: npt.ArrayLike | None = None,
                  window: int | None = None, disc: Discretization | None = None
                  ) -> Sensitivities:
    """Batch nominal simulation, slow and rapid sensitivities for one record.

    Parameters
    ----------
    model : LinearModel
    u : array_like, shape (N, r)
        Measured inputs.
    x0 : array_like, shape (n,), optional
        Initial nominal state (default ``model.x0``).
    window : int, optional
        Rapid window in samples (default :meth:`LinearModel.default_window`).
    disc : Discretization, optional
        Reuse a discretisation of ``model``.
    """
    U = np.asarray(u, dtype=float)
    if U.ndim != 2 or U.shape[1] != model.r:
        raise ShapeError('u', (U.shape[0] if U.ndim else 0, model.r), U.shape)
    disc = model.discretize() if disc is None else disc
    x, yn = simulate(model, disc, U, x0)
    N, Q = U.shape[0], model.Q
    S = np.zeros((N, model.m, Q))
    dyn = model.dynamic_index
    if dyn.size:
        F = forcing(disc, x, U)
        s = lti_response(disc.Ad, F, np.zeros((model.n, dyn.size)))
        S[:, :, dyn] = np.einsum('oa,pak->pok', model.C, s)
    _static_columns(model, x, U, S)
    coef = np.abs(S)
    rapid = [k for k, q in enumerate(dyn) if model.uncertain[q].variation == 'rapid']
    if rapid:
        P = model.default_window() if window is None else int(window)
        K = window_kernels(model, disc, P)
        Fr = F[:, :, rapid]
        R = np.zeros((N, model.m, len(rapid)))
        for j in range(min(P, N - 1)):
            R[j + 1:] += np.abs(np.einsum('oa,pak->pok', K[j], Fr[:N - 1 - j]))
        coef[:, :, dyn[rapid]] = R
    return Sensitivities(x=x, yn=yn, S=S, coef=coef)


class SensitivityFilter:
    """Streaming nominal simulation and sensitivities: one sample in, one row set out.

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
    """

    def __init__(self, model: LinearModel, x0: npt.ArrayLike | None = None,
                 window: int | None = None, disc: Discretization | None = None) -> None:
        self.model = model
        self.disc = model.discretize() if disc is None else disc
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

    def step(self, u: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Advance by one sample with input ``u`` (shape (r,)).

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
