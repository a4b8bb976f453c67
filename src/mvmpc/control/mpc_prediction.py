"""The condensed prediction of the paper's impulse-response MPC: move blocking and the matrices
``Y = Psi U + F`` is built from (:mod:`mvmpc.control.mpc` states the model and the stacking).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["block_matrix", "condensed_prediction_matrices"]

FloatArray = NDArray[np.float64]


def block_matrix(n_total: int, n_moves: int, n_channels: int) -> FloatArray:
    """Move-blocking matrix ``T`` with ``[u(k); ...; u(k+n_total-1)] = T U``.

    Parameters
    ----------
    n_total : int
        Number of input samples spanned (N).
    n_moves : int
        Number of free moves (Nu); ``u(k+j) = u(k+Nu-1)`` for ``j >= Nu``.
    n_channels : int
        Inputs per sample (nu).

    Returns
    -------
    ndarray, shape (n_total * n_channels, n_moves * n_channels)
    """
    T = np.zeros((n_total * n_channels, n_moves * n_channels))
    eye = np.eye(n_channels)
    for t in range(n_total):
        m = min(t, n_moves - 1)
        T[t * n_channels : (t + 1) * n_channels, m * n_channels : (m + 1) * n_channels] = eye
    return T


def _history_matrix(coef: FloatArray, N: int) -> FloatArray:
    """``[W0; W1; ...; WN]`` with ``Wi @ h = sum_{p=1..M-i} coef_{p+i} h_p``.

    ``h = [x(k-1); x(k-2); ...; x(k-M)]`` (newest first).  ``W0`` gives the model's output
    ``sum_p coef_p x(k-p)``; ``Wi`` (i >= 1) the part of ``y(k+i)`` due to past samples.
    """
    M, ny, nx = coef.shape
    W = np.zeros(((N + 1) * ny, M * nx))
    for i in range(N + 1):
        shifted = np.zeros_like(coef)
        shifted[: M - i] = coef[i:]
        W[i * ny : (i + 1) * ny] = shifted.transpose(1, 0, 2).reshape(ny, M * nx)
    return W


def _future_matrix(coef: FloatArray, N: int) -> FloatArray:
    """Lower block-triangular ``G`` with ``[y(k+1..k+N)] = G [x(k); ...; x(k+N-1)]``."""
    M, ny, nx = coef.shape
    G = np.zeros((N * ny, N * nx))
    for i in range(1, N + 1):
        for t in range(i):
            j = i - t
            if j <= M:
                G[(i - 1) * ny : i * ny, t * nx : (t + 1) * nx] = coef[j - 1]
    return G


def condensed_prediction_matrices(
    g: FloatArray, gamma: FloatArray, N: int, Nu: int
) -> dict[str, FloatArray]:
    """Matrices of the condensed prediction ``Y = Psi U + F``.

    ``F = tile(delta_hat) + W_u[ny:] h_u + W_d[ny:] h_d + G_d D`` with
    ``delta_hat = y(k) - W_u[:ny] h_u - W_d[:ny] h_d`` and ``D = [d(k); ...; d(k+N-1)]``.

    Parameters
    ----------
    g : ndarray, shape (M, ny, nu)
        Input impulse-response coefficients ``g_1..g_M``.
    gamma : ndarray, shape (M, ny, nd)
        Disturbance coefficients ``gamma_1..gamma_M`` (nd may be 0).
    N, Nu : int
        Prediction and control horizons.

    Returns
    -------
    dict
        ``Psi`` (N ny, Nu nu), ``W_u`` ((N+1) ny, M nu), ``W_d`` ((N+1) ny, M nd),
        ``G_d`` (N ny, N nd) and ``G_d_hold`` (N ny, nd) = ``G_d`` applied to a held ``d(k)``.
    """
    nu = g.shape[2]
    nd = gamma.shape[2]
    G_u = _future_matrix(g, N)
    G_d = _future_matrix(gamma, N)
    return {
        "Psi": G_u @ block_matrix(N, Nu, nu),
        "W_u": _history_matrix(g, N),
        "W_d": _history_matrix(gamma, N),
        "G_d": G_d,
        "G_d_hold": G_d @ block_matrix(N, 1, nd) if nd else np.zeros((N * g.shape[1], 0)),
    }
