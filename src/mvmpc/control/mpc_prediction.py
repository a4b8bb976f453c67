"""The condensed prediction of the paper's impulse-response MPC: move blocking, the matrices
``Y = Psi U + F`` is built from, and the free response's incremental state
(:mod:`mvmpc.control.mpc` states the model, the stacking and the update).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["IncrementalFreeResponse", "block_matrix", "condensed_prediction_matrices"]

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


def _dense_free_response_map(g: FloatArray, gamma: FloatArray, N: int,
                             G_d_hold: FloatArray) -> FloatArray:
    """The dense map ``z = Z [h_u; h_d; d(k)]`` of the original formulation (a reference).

    ``h_u = [u(k-1); ...; u(k-M)]``, ``h_d`` likewise; ``z[:ny]`` is the model output of the past,
    ``z[ny:] = F - tile(y(k))`` with ``d(k)`` held (``G_d_hold``).
    """
    M, ny, nu = g.shape
    nd = gamma.shape[2]
    W_u = _history_matrix(g, N)
    W_d = _history_matrix(gamma, N)
    nh_u, nh_d = M * nu, M * nd
    Z = np.zeros(((N + 1) * ny, nh_u + nh_d + nd))
    Z[:ny, :nh_u] = W_u[:ny]
    Z[:ny, nh_u : nh_u + nh_d] = W_d[:ny]
    Z[ny:, :nh_u] = W_u[ny:] - np.tile(W_u[:ny], (N, 1))
    Z[ny:, nh_u : nh_u + nh_d] = W_d[ny:] - np.tile(W_d[:ny], (N, 1))
    Z[ny:, nh_u + nh_d :] = G_d_hold
    return Z


class IncrementalFreeResponse:
    """The part of ``y(k+j)`` due to the past samples, ``S_j(k)`` for ``j = 0..M-1``, updated
    sample by sample (:mod:`mvmpc.control.mpc`, "Model and prediction").

    ``S_j(k) = sum_{p=1..M-j} c_{p+j} x(k-p)`` with ``c_i = [g_i gamma_i]`` and
    ``x(k-p) = [u(k-p); d(k-p)]``; after ``x(k)`` is recorded ``S_j(k+1) = S_{j+1}(k) + c_{j+1}
    x(k)`` (``S_M = 0``).  Two buffers: the update writes ``S(k+1)`` into the other one.

    Parameters
    ----------
    coef : ndarray, shape (M, ny, nu + nd)
        ``coef[i-1] = c_i``.
    N : int
        Prediction horizon (``N <= M``): :meth:`current` gives ``S_1..S_N``.
    """

    def __init__(self, coef: FloatArray, N: int) -> None:
        M, ny, nx = coef.shape
        self._M = M
        self._C_step = np.asfortranarray(coef.reshape(M * ny, nx))  # S' = C_step x + shift(S)
        self._C_tail = np.cumsum(coef[::-1], axis=0)[::-1].reshape(M * ny, nx)  # sum_{i>j} c_i
        # block j of a buffer is S_j, j = 0..M-1, plus a trailing zero block S_M
        self._views: list[tuple[FloatArray, FloatArray, FloatArray, FloatArray]] = []
        for _ in range(2):
            buf = np.zeros((M + 1) * ny)
            # (S_0, [S_1; ...; S_N] as (N, ny), S_0..S_{M-1} (written), S_1..S_M (read))
            self._views.append(
                (buf[:ny], buf[ny : (N + 1) * ny].reshape(N, ny), buf[: M * ny], buf[ny:])
            )
        self._cur = 0

    def current(self) -> tuple[FloatArray, FloatArray]:
        """``(S_0, [S_1; ...; S_N])``, shapes (ny,) and (N, ny): views of the current state."""
        S0, S1N, _, _ = self._views[self._cur]
        return S0, S1N

    def reset(self, x0: FloatArray) -> None:
        """A constant past ``x(k-p) = x0``: ``S_j = sum_{i=j+1..M} c_i x0``.

        Parameters
        ----------
        x0 : ndarray, shape (nu + nd,)
            The sample held over the whole past.
        """
        np.matmul(self._C_tail, x0, out=self._views[self._cur][2])

    def advance(self, x: FloatArray) -> None:
        """Record the sample ``x(k) = [u(k); d(k)]``: ``S_j <- S_{j+1} + c_{j+1} x(k)``.

        Parameters
        ----------
        x : ndarray, shape (nu + nd,)
            The newest sample.
        """
        nxt = 1 - self._cur
        head = self._views[nxt][2]
        np.dot(self._C_step, x, out=head)
        np.add(head, self._views[self._cur][3], out=head)
        self._cur = nxt

    def rebuild(self, history: FloatArray) -> None:
        """Recompute the state from the stored histories (replay, oldest first).

        The replay performs the very operations the steps would have performed, so the state is
        the same as if the histories had been recorded step by step.

        Parameters
        ----------
        history : ndarray, shape (M, nu + nd)
            Row ``p`` is ``x(k-1-p)`` (newest first).
        """
        self._views[self._cur][2][:] = 0.0
        for p in range(self._M - 1, -1, -1):
            self.advance(history[p])
