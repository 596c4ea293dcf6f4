"""Constant correction of the nominal entries by regularised least squares (paper Eqs. 23-24)."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import numpy.typing as npt


def correction_step(S: Sequence[np.ndarray], e: Sequence[np.ndarray], weights: npt.ArrayLike,
                    g: float, current: npt.ArrayLike | None = None,
                    output_weights: npt.ArrayLike | None = None) -> np.ndarray:
    """One regularised least-squares step for the constant correction.

    Solves ``min sum_p,o w_o^2 (sum_q S_oq(p) d_q - e_o(p))^2 + g^2 sum_q (W_q (c_q + d_q))^2``
    for the increment ``d`` of the current correction ``c``.

    Parameters
    ----------
    S : sequence of ndarray, each (N_k, m, Q)
        Signed sensitivities, one array per record.
    e : sequence of ndarray, each (N_k, m)
        Residuals ``y - y_n`` under the current model.
    weights : array_like (Q,)
        ``W_q`` (default ``1/|nominal|``); also used to scale the unknowns.
    g : float
        Regularisation constant (> 0).
    current : array_like (Q,), optional
        Correction already applied to the model (default zero).
    output_weights : array_like (m,), optional
        Per-output weights for outputs in different units (default ones).

    Returns
    -------
    ndarray (Q,)
        The increment ``d``.
    """
    W = np.asarray(weights, dtype=float)
    Q = W.size
    c = np.zeros(Q) if current is None else np.asarray(current, dtype=float)
    blocks, rhs = [], []
    for Sk, ek in zip(S, e):
        if output_weights is not None:
            ow = np.asarray(output_weights, dtype=float)
            Sk = Sk * ow[None, :, None]
            ek = ek * ow[None, :]
        blocks.append(Sk.reshape(-1, Q) / W[None, :])  # unknowns in relative units W d
        rhs.append(ek.reshape(-1))
    blocks.append(g * np.eye(Q))
    rhs.append(-g * W * c)
    M = np.concatenate(blocks)
    b = np.concatenate(rhs)
    z, *_ = np.linalg.lstsq(M, b, rcond=None)
    return z / W
