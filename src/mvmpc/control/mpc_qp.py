"""The QP of the paper's impulse-response MPC, built once, and the slacks read back from it.

:mod:`mvmpc.control.mpc` states the problem (its "Optimisation problem" section) and the
variants that shape it (move suppression, one slack pair per output).  Here the decision vector
``x = [U (Nu nu); eps1 (ne); eps2 (ne)]`` (``ne = 1`` in the paper's mode, ``ny`` per node) gets
its Hessian, constraint matrix and constant vectors (:func:`condensed_qp`), and the slacks of a
step are read from a QP solution (:func:`solution_slacks`) or, after a fallback, from the
violation a plan is predicted to need (:func:`predicted_slacks`).  The per-step parts of the
vectors (``f_U`` and the output bounds, which move with the free response ``F``) are written by
:class:`~mvmpc.control.mpc.ImpulseResponseMPC` into the solver's buffers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mvmpc.control.mpc_config import MPCConfig

__all__ = ["CondensedQP", "condensed_qp", "predicted_slacks", "solution_slacks"]

FloatArray = NDArray[np.float64]

#: ``(eps1, eps2, eps1_nodes, eps2_nodes)``: the largest lower / upper slack and, per node, the
#: vectors (``None`` in the paper's mode).
Slacks = tuple[float, float, FloatArray | None, FloatArray | None]


@dataclass(frozen=True)
class CondensedQP:
    """The QP data of :func:`condensed_qp`, in DAQP's form ``min 0.5 x'Hx + f'x``,
    ``lower <= [x; A x] <= upper``.

    Attributes
    ----------
    H : ndarray, shape (n, n)
        Hessian (symmetric).
    f0 : ndarray, shape (n,)
        Linear term with ``f_U = 0``: ``lam`` on the slacks.
    A : ndarray, shape (2 N ny, n)
        The output rows: ``Psi U + eps1 >= Y_min - F`` (first ``N ny``), then
        ``Psi U - eps2 <= Y_max - F``.
    lower, upper : ndarray, shape (n + 2 N ny,)
        Bounds of ``[x; A x]`` at ``F = 0``: the input bounds, ``0 <= eps <= eps_max_pu``, the
        output bounds (``-inf`` / ``inf`` on the sides the rows leave open).
    Pf : ndarray, shape (Nu nu, N ny)
        ``f_U = Pf @ F`` (C-contiguous).
    Pd : ndarray, shape (Nu nu, nu), or None
        Move suppression: ``f_U += Pd @ u(k-1)``; ``None`` when ``r_delta`` is 0 everywhere.
    n_slacks : int
        ``ne``: slacks per side (1, or ny with one pair per output).
    """

    H: FloatArray
    f0: FloatArray
    A: FloatArray
    lower: FloatArray
    upper: FloatArray
    Pf: FloatArray
    Pd: FloatArray | None
    n_slacks: int


def condensed_qp(
    Psi: FloatArray,
    q: FloatArray,
    r: FloatArray,
    r_delta: FloatArray,
    config: MPCConfig,
    *,
    u_bounds: tuple[FloatArray, FloatArray],
    y_bounds: tuple[FloatArray, FloatArray],
) -> CondensedQP:
    """The QP of the condensed prediction ``Y = Psi U + F`` (see :mod:`mvmpc.control.mpc`).

    Parameters
    ----------
    Psi : ndarray, shape (N ny, Nu nu)
        Forced-response matrix.
    q : ndarray, shape (ny,)
        Output weights (per channel, held over the horizon).
    r : ndarray, shape (nu,)
        Input weights.
    r_delta : ndarray, shape (nu,)
        Move-suppression weights (all 0: none).
    config : MPCConfig
        Its ``mu1``, ``mu2``, ``lam``, ``eps_max_pu`` and ``slack_mode``.
    u_bounds : (ndarray, ndarray), each shape (Nu nu,)
        Deviation bounds of ``U`` (the input bounds tiled over the moves).
    y_bounds : (ndarray, ndarray), each shape (N ny,)
        Output deviation bounds ``(Y_min, Y_max)`` over the horizon.

    Returns
    -------
    CondensedQP
    """
    ny, nu = len(q), len(r)
    nY, nU = Psi.shape
    N, Nu = nY // ny, nU // nu
    ne = ny if config.slack_mode == "per_node" else 1
    n = nU + 2 * ne
    q_stack = np.tile(q, N)
    r_stack = np.tile(r, Nu)
    H = np.zeros((n, n))
    H[:nU, :nU] = 2.0 * (Psi.T @ (q_stack[:, None] * Psi) + np.diag(r_stack))
    # move suppression: sum_j ||u(k+j) - u(k+j-1)||^2_{R_Delta} = ||Dm U - E u(k-1)||^2
    Pd: FloatArray | None = None
    if np.any(r_delta > 0.0):
        Dm = np.eye(nU) - np.eye(nU, k=-nu)
        E = np.eye(nU, nu)
        rd_stack = np.tile(r_delta, Nu)
        H[:nU, :nU] += 2.0 * Dm.T @ (rd_stack[:, None] * Dm)
        Pd = np.ascontiguousarray(-2.0 * Dm.T @ (rd_stack[:, None] * E))  # f += Pd u
    idx = np.arange(nU, nU + ne)
    H[idx, idx] = 2.0 * config.mu1
    H[idx + ne, idx + ne] = 2.0 * config.mu2
    H = 0.5 * (H + H.T)
    Pf = np.ascontiguousarray(2.0 * Psi.T * q_stack[None, :])  # f_U = Pf @ F
    # slack-to-row map: every predicted sample of output i is relaxed by eps_i (or eps)
    Sm = np.ones((nY, 1)) if ne == 1 else np.tile(np.eye(ny), (N, 1))
    A = np.zeros((2 * nY, n))
    A[:nY, :nU] = Psi
    A[:nY, nU : nU + ne] = Sm  # Psi U + eps1 >= Y_min - F
    A[nY:, :nU] = Psi
    A[nY:, nU + ne :] = -Sm  # Psi U - eps2 <= Y_max - F
    f0 = np.zeros(n)
    f0[nU:] = config.lam
    lower = np.empty(n + 2 * nY)
    upper = np.empty(n + 2 * nY)
    lower[:nU], upper[:nU] = u_bounds
    lower[nU:n] = 0.0
    upper[nU:n] = config.eps_max_pu
    lower[n : n + nY] = y_bounds[0]
    upper[n : n + nY] = np.inf
    lower[n + nY :] = -np.inf
    upper[n + nY :] = y_bounds[1]
    return CondensedQP(H=H, f0=f0, A=A, lower=lower, upper=upper, Pf=Pf, Pd=Pd, n_slacks=ne)


def solution_slacks(x: FloatArray, n_u: int, n_slacks: int, per_node: bool) -> Slacks:
    """The slacks of a QP solution, clipped at 0 (DAQP meets the bounds to ``primal_tol``).

    Parameters
    ----------
    x : ndarray, shape (n_u + 2 n_slacks,)
        The solution ``[U; eps1; eps2]``.
    n_u : int
        ``Nu nu``, the length of ``U``.
    n_slacks : int
        ``ne``, slacks per side.
    per_node : bool
        One pair per output (``slack_mode="per_node"``): the vectors are returned too.

    Returns
    -------
    (float, float, ndarray or None, ndarray or None)
        ``eps1``, ``eps2`` (the largest per side) and the per-node vectors (``None`` in the
        paper's mode).
    """
    if per_node:
        e1n = np.maximum(x[n_u : n_u + n_slacks], 0.0)
        e2n = np.maximum(x[n_u + n_slacks :], 0.0)
        return float(e1n.max()), float(e2n.max()), e1n, e2n
    return max(float(x[n_u]), 0.0), max(float(x[n_u + 1]), 0.0), None, None


def predicted_slacks(y_pred: FloatArray, y_min: FloatArray, y_max: FloatArray, ny: int,
                     per_node: bool) -> Slacks:
    """The violation of the output band a plan is predicted to need (after a fallback).

    Parameters
    ----------
    y_pred : ndarray, shape (N ny,)
        Predicted output deviations under the plan.
    y_min, y_max : ndarray, shape (N ny,)
        Output deviation bounds over the horizon.
    ny : int
        Outputs per sample.
    per_node : bool
        Per output (``slack_mode="per_node"``): the vectors are returned too.

    Returns
    -------
    (float, float, ndarray or None, ndarray or None)
        As :func:`solution_slacks`.
    """
    if per_node:
        shape = (len(y_pred) // ny, ny)
        e1n = np.maximum((y_min - y_pred).reshape(shape).max(axis=0), 0.0)
        e2n = np.maximum((y_pred - y_max).reshape(shape).max(axis=0), 0.0)
        return float(e1n.max()), float(e2n.max()), e1n, e2n
    return (max(0.0, float(np.max(y_min - y_pred))), max(0.0, float(np.max(y_pred - y_max))),
            None, None)
