"""What one step of the paper's impulse-response MPC decided (:class:`MPCStepResult`).

:meth:`mvmpc.control.mpc.ImpulseResponseMPC.step` returns it; the controllers of
:mod:`mvmpc.control.mpc_controller` and the OLTC logic (:mod:`mvmpc.control.oltc`) read it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["MPCStepResult"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MPCStepResult:
    """What one :meth:`~mvmpc.control.mpc.ImpulseResponseMPC.step` decided.  Arrays are
    read-only copies.

    Attributes
    ----------
    k : int
        Step index (0 for the first step after
        :meth:`~mvmpc.control.mpc.ImpulseResponseMPC.initialise`).
    u : ndarray, shape (nu,)
        Deviation ``pf - pf_ref`` applied now (recorded in the input history).
    pf : ndarray, shape (nu,)
        Absolute absorbing power-factor references ``pf_ref + u``, clipped to
        ``[pf_min, pf_max]``; send these to the DGs.  With absolute input bounds
        (``MPCConfig.u_min`` / ``u_max``, e.g. Q-mode) this is the absolute input
        ``u_ref + u`` in its own units, clipped to the current input bounds (also
        available as :attr:`u_abs`).
    U : ndarray, shape (Nu, nu)
        The plan ``u(k), ..., u(k+Nu-1)`` (deviations) this step stands for (the shifted previous
        plan after a fallback).
    eps1, eps2 : float
        Lower / upper output slack (p.u., >= 0).  After a fallback: the violation of the output
        band that the applied plan is *predicted* to need (so the OLTC logic still sees it).
        With ``slack_mode="per_node"``: the largest of the per-node slacks, so consumers of
        the paper's pair keep working.
    status : str
        QP status string (see :mod:`mvmpc.control.qp`).
    exitflag : int
        Raw DAQP exit flag.
    iterations : int
        QP iterations.
    solve_time_s : float
        Wall-clock time of the QP solve (s).
    fallback : bool
        True if the QP result was not used.
    fallback_reason : str or None
        Why (``None`` when ``fallback`` is False).
    y_pred : ndarray, shape (N, ny)
        Predicted output deviations ``y(k+1..k+N)`` under ``U`` (p.u.).
    delta_hat : ndarray, shape (ny,)
        Unmeasured-disturbance estimate ``delta_hat(k)`` (p.u.).
    eps1_nodes, eps2_nodes : ndarray, shape (ny,), or None
        ``slack_mode="per_node"``: the lower / upper slack of every output (p.u., >= 0; after a
        fallback the per-node predicted violation).  ``slack_mode="paper"``: ``None`` -- the
        paper's single pair is not attributable to nodes (broadcasting it would claim that every
        node is violated); use ``eps1`` / ``eps2``.
    """

    k: int
    u: FloatArray
    pf: FloatArray
    U: FloatArray
    eps1: float
    eps2: float
    status: str
    exitflag: int
    iterations: int
    solve_time_s: float
    fallback: bool
    fallback_reason: str | None
    y_pred: FloatArray
    delta_hat: FloatArray
    eps1_nodes: FloatArray | None = None
    eps2_nodes: FloatArray | None = None

    @property
    def delta_eps(self) -> float:
        """``eps2 - eps1`` (p.u.): > 0 upper bound violated more, < 0 lower bound violated more."""
        return self.eps2 - self.eps1

    @property
    def u_abs(self) -> FloatArray:
        """Absolute inputs ``u_ref + u`` (the same array as :attr:`pf`)."""
        return self.pf
