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
                  window: int | None = None, disc: Discretization | None = None,
                  y: npt.ArrayLike | None = None, gain: npt.ArrayLike | None = None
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
    y : array_like, shape (N, m), optional
        Measured outputs (NaN: missing); needed with ``gain``.
    gain : array_like, shape (n, m), optional
        Observer gain ``L``: the nominal response is the one-step predictor (None: open loop).
    """
    U = np.asarray(u, dtype=float)
    if U.ndim != 2 or U.shape[1] != model.r:
        raise ShapeError('u', (U.shape[0] if U.ndim else 0, model.r), U.shape)
    disc = model.discretize() if disc is None else disc
    if gain is not None:
        return _predictor_sensitivities(model, disc, U, y, x0, window, gain)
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


def _entry_forcing(model: LinearModel, disc: Discretization, L: np.ndarray, x: np.ndarray,
                   u: np.ndarray, fin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forcing (N, n, Q) and direct term (N, m, Q) of every entry's predictor sensitivity.

    ``fin`` (N, m) marks the outputs that give an innovation.
    """
    N, Q = x.shape[0], model.Q
    F = np.zeros((N, model.n, Q))
    Dt = np.zeros((N, model.m, Q))
    dyn = model.dynamic_index
    if dyn.size:
        F[:, :, dyn] = forcing(disc, x, u)
    for q, e in enumerate(model.uncertain):
        if e.matrix in ('C', 'D'):
            w = x[:, e.col] if e.matrix == 'C' else u[:, e.col]
            Dt[:, e.row, q] = w
            F[:, :, q] = -(w * fin[:, e.row])[:, None] * L[None, :, e.row]
    return F, Dt


def _predictor_sensitivities(model: LinearModel, disc: Discretization, U: np.ndarray,
                             y: npt.ArrayLike | None, x0: npt.ArrayLike | None,
                             window: int | None, gain: npt.ArrayLike) -> Sensitivities:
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
        x = lti_response(M, U @ (Bd - L @ D).T + Y @ L.T, z0)
    else:
        x = np.empty((N, model.n))
        x[0] = z0
        Y0 = np.where(fin, Y, 0.0)
        for p in range(N - 1):
            e = np.where(fin[p], Y0[p] - C @ x[p] - D @ U[p], 0.0)
            x[p + 1] = Ad @ x[p] + Bd @ U[p] + L @ e
    yn = x @ C.T + U @ D.T
    F, Dt = _entry_forcing(model, disc, L, x, U, fin)
    Q = model.Q
    if fin.all():
        s = lti_response(M, F, np.zeros((model.n, Q)))
    else:
        s = np.zeros((N, model.n, Q))
        for p in range(N - 1):
            Mp = Ad - (L * fin[p][None, :]) @ C
            s[p + 1] = Mp @ s[p] + F[p]
    S = np.einsum('oa,pak->pok', C, s) + Dt
    coef = np.abs(S)
    rapid = [q for q, e in enumerate(model.uncertain) if e.variation == 'rapid']
    if rapid:
        P = model.default_window() if window is None else int(window)
        K = window_kernels(model, disc, P, M)
        Fr = F[:, :, rapid]
        R = np.abs(Dt[:, :, rapid])
        for j in range(min(P, N - 1)):
            R[j + 1:] += np.abs(np.einsum('oa,pak->pok', K[j], Fr[:N - 1 - j]))
        coef[:, :, rapid] = R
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
        """Advance by one sample with input ``u`` (shape (r,)) and, with an observer, the
        measured outputs ``y`` (shape (m,), NaN: missing).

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
