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
Constant correction of the nominal entries by regularised least squares (paper Eqs. 23-24).

The least-squares problem is solved through its ``Q x Q`` normal equations, accumulated record
by record (:func:`normal_terms`), so that records can be processed apart (on other machines)
and only the sums meet: :func:`solve_normal` is the same arithmetic for one process or many.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import numpy.typing as npt


def normal_terms(S: np.ndarray, e: np.ndarray, weights: npt.ArrayLike,
                 output_weights: npt.ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    One record's share ``(M^T M, M^T e)`` of the normal equations, ``M = S / W``.

    Parameters
    ----------
    S : ndarray (N, m, Q)
        Signed sensitivities of the record (missing outputs zeroed).
    e : ndarray (N, m)
        Residuals ``y - y_n`` (missing outputs zeroed).
    weights : array_like (Q,)
        ``W_q``; the unknowns are in relative units ``W d``.
    output_weights : array_like (m,), optional
        Per-output weights (default ones).

    Returns
    -------
    A : ndarray (Q, Q)
    r : ndarray (Q,)

    """
    W = np.asarray(weights, dtype=float)
    Q = W.size
    if output_weights is not None:
        ow = np.asarray(output_weights, dtype=float)
        S = S * ow[None, :, None]
        e = e * ow[None, :]
    M = S.reshape(-1, Q) / W[None, :]
    return M.T @ M, M.T @ e.reshape(-1)


def solve_normal(A: np.ndarray, r: np.ndarray, weights: npt.ArrayLike, g: float,
                 current: npt.ArrayLike | None = None) -> np.ndarray:
    """
    Solve the summed normal equations ``(A + g^2 I) W d = r - g^2 W c`` for ``d``.

    One regularised least-squares step for the constant correction: the increment ``d`` of
    the current correction ``c`` that minimises
    ``sum_p,o w_o^2 (sum_q S_oq(p) d_q - e_o(p))^2 + g^2 sum_q (W_q (c_q + d_q))^2``, with
    ``A`` and ``r`` the records' :func:`normal_terms` summed (:func:`sum_terms`).
    """
    W = np.asarray(weights, dtype=float)
    Q = W.size
    c = np.zeros(Q) if current is None else np.asarray(current, dtype=float)
    z = np.linalg.solve(A + g * g * np.eye(Q), r - g * g * (W * c))
    return z / W


def sum_terms(terms: Sequence[tuple[np.ndarray, np.ndarray]], Q: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """Sum per-record normal terms in the given (record) order."""
    A, r = np.zeros((Q, Q)), np.zeros(Q)
    for Ak, rk in terms:
        A = A + Ak
        r = r + rk
    return A, r


def correction_step(S: Sequence[np.ndarray], e: Sequence[np.ndarray], weights: npt.ArrayLike,
                    g: float, current: npt.ArrayLike | None = None,
                    output_weights: npt.ArrayLike | None = None) -> np.ndarray:
    """
    One regularised least-squares step for the constant correction.

    Solves ``min sum_p,o w_o^2 (sum_q S_oq(p) d_q - e_o(p))^2 + g^2 sum_q (W_q (c_q + d_q))^2``
    for the increment ``d`` of the current correction ``c``, through the normal equations
    summed over the records in order.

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
    A, r = sum_terms([normal_terms(Sk, ek, W, output_weights) for Sk, ek in zip(S, e)], W.size)
    return solve_normal(A, r, W, g, current)
