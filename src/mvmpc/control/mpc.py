"""Impulse-response (FIR) model predictive controller of Farina et al., Section II.A.

Signals and sign conventions
----------------------------
The MPC works on **deviations from the OPF layer's references** (our reading of the paper's
"deviations of the voltages with respect to their nominal values" and "deviations of the power
factor references"):

* ``y = V - v_ref`` (p.u.): controlled-node voltage magnitudes ``V`` minus the OPF voltage
  references ``v_ref`` of those nodes;
* ``u = pf - pf_ref`` (dimensionless): DG power-factor references minus the OPF power-factor
  references.  Power factors are **absorbing** (under-excited), in ``[pf_min, pf_max]`` (default
  ``[0.6, 1]``), as in :mod:`mvmpc.conventions`; so a positive ``u`` means *less* absorption and
  normally a *higher* voltage;
* ``d``: measured disturbances (e.g. P in MW and Q in Mvar, + injected, of DG1-DG3) in exactly the
  offset and units the impulse-response coefficients ``gamma`` were identified with.

Constant offsets between these coordinates and the ones the model was identified in are absorbed by
the disturbance estimate ``delta_hat`` (the model is linear and ``delta_hat`` is re-estimated every
step), so no integral action is needed for offset-free prediction.

Model and prediction (exactly the paper's)
------------------------------------------
``y(k) = sum_{i=1..M} [g_i u(k-i) + gamma_i d(k-i)] + delta(k)``,
``delta_hat(k) = y(k) - sum_{i=1..M} [g_i u(k-i) + gamma_i d(k-i)]``, held constant over the
horizon; future disturbances are held at the last measurement ``d(k)`` unless a forecast is given;
the control is blocked after ``Nu`` moves (``u(k+j) = u(k+Nu-1)`` for ``j >= Nu``).  Stacking
``Y = [y(k+1); ...; y(k+N)]`` and ``U = [u(k); ...; u(k+Nu-1)]`` gives the condensed prediction
``Y = Psi U + F`` where ``Psi`` is built once in ``__init__``.

The free response is updated incrementally (as in DMC) instead of being recomputed from the
histories: the controller keeps, for ``j = 0..M-1``, the part of ``y(k+j)`` due to the past
samples ``x(k-p) = [u(k-p); d(k-p)]``, ``S_j(k) = sum_{p=1..M-j} c_{p+j} x(k-p)`` with
``c_i = [g_i gamma_i]``.  Then ``delta_hat(k) = y(k) - S_0(k)``,
``F_j = y(k) + S_j(k) - S_0(k) + sum_{i=1..j} gamma_i d(k)`` (held ``d``; a forecast enters
through the same block-triangular map as before), and after ``u(k)`` is applied
``S_j(k+1) = S_{j+1}(k) + c_{j+1} x(k)`` (``S_M = 0``): ``O(M ny (nu + nd))`` per step instead of
the ``O(N ny M (nu + nd))`` product with the full histories.  ``S(k)`` is a function of the last
``M`` samples only (every term leaves after at most ``M`` shifts), so rounding cannot drift; the
histories themselves are still kept (:attr:`ImpulseResponseMPC.u_history`) and the state is
rebuilt from them when :meth:`ImpulseResponseMPC.set_references` re-expresses the input history.

Optimisation problem
--------------------
``min  Y'QY + U'RU + mu1 eps1^2 + mu2 eps2^2 + lam (eps1 + eps2)``
``s.t. U_min <= U <= U_max``, ``Y_min - eps1 1 <= Y <= Y_max + eps2 1``, ``0 <= eps_i <= eps_max``

with ``U_min = pf_min - pf_ref``, ``U_max = pf_max - pf_ref``, ``Y_min = v_min - v_ref``,
``Y_max = v_max - v_ref``.

.. warning:: The paper prints the output constraint as ``eps1 1 + Y_min <= Y <= eps2 1 + Y_max``.
   Read literally, a positive ``eps1`` would *tighten* the lower bound (and could never restore
   feasibility); the stated intent (soft constraints that guarantee feasibility) is the relaxation
   ``Y_min - eps1 1 <= Y``, which is what is implemented here.

``lam`` is an added *exact-penalty* term (not in the paper, whose mode is ``lam = 0``).  With a
quadratic penalty only, the slacks are positive (about ``sum(nu) / (2 mu)``, ``nu`` the multipliers
of the hard output constraints) whenever an output bound is active, even when it could be met; the
OLTC logic, which reads the slacks, would then see spurious violations.  With
``lam > sum(nu)`` (for the lower and the upper rows separately) the soft QP returns exactly the
hard-constrained solution and ``eps1 = eps2 = 0`` whenever the bounds can be met.  See
:data:`DEFAULT_LAM` for the default.

Variants (configuration; the defaults are the formulation above)
-----------------------------------------------------------------
* **Move suppression** (``MPCConfig.r_delta``, default 0): the cost gets
  ``sum_{j=0..Nu-1} ||u(k+j) - u(k+j-1)||^2_{R_Delta}`` with ``u(k-1)`` the input applied at
  the previous step.  With the differencing matrix ``Dm`` (``(Dm U)_j = u(k+j) - u(k+j-1)`` for
  ``j >= 1``, ``u(k)`` for ``j = 0``) and ``E = [I; 0]`` this is ``||Dm U - E u(k-1)||^2``:
  ``H`` gets ``2 Dm' R_Delta Dm`` (once, in ``__init__``) and ``f_U`` gets
  ``-2 Dm' R_Delta E u(k-1)`` (one small product per step, skipped when ``r_delta = 0``).
* **One slack pair per output** (``MPCConfig.slack_mode = "per_node"``): ``eps1``, ``eps2``
  become vectors ``(eps1_i)``, ``(eps2_i)`` over the controlled outputs, each horizon-wide
  (``Y_min,i - eps1_i <= y_i(k+j) <= Y_max,i + eps2_i`` for all ``j``), with the penalty
  ``sum_i mu1 eps1_i^2 + mu2 eps2_i^2 + lam (eps1_i + eps2_i)``; the exact-penalty argument
  above then holds node by node.  :class:`MPCStepResult` reports the vectors
  (``eps1_nodes``, ``eps2_nodes``) and their maxima as ``eps1``, ``eps2``.
* **Absolute input bounds** (``MPCConfig.u_min`` / ``u_max``) instead of ``pf_min`` / ``pf_max``,
  for inputs that are not power factors (Q-mode: reactive power in p.u. of the DG rating,
  both signs); the references are then called ``u_ref`` (an alias of ``pf_ref``) and the
  bounds may be changed every step with :meth:`ImpulseResponseMPC.set_input_bounds`
  (vectors only).
* **Forecasts** of the measured disturbances: ``step(..., forecast=D)`` with
  ``D = [d(k+1); ...; d(k+N)]`` replaces the held ``d(k)`` in the prediction.

Lifecycle (in the spirit of pandapower controllers)
---------------------------------------------------
``__init__`` builds all matrices and the DAQP workspace once; :meth:`ImpulseResponseMPC.initialise`
fills the histories with a constant past; :meth:`ImpulseResponseMPC.step` is called every sampling
time ``T``; :meth:`ImpulseResponseMPC.set_references` lets the OPF layer move the references (only
vectors are rebuilt).  A failed or infeasible QP never raises: the previous plan is shifted and
applied (see :meth:`ImpulseResponseMPC.step`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mvmpc.control.finite import all_finite
from mvmpc.control.mpc_config import (
    DEFAULT_LAM,
    SLACK_MODES,
    MPCConfig,
    checked_model,
    per_channel,
)
from mvmpc.control.mpc_prediction import (
    IncrementalFreeResponse,
    _dense_free_response_map,
    block_matrix,
    condensed_prediction_matrices,
)
from mvmpc.control.mpc_qp import Slacks, condensed_qp, predicted_slacks, solution_slacks
from mvmpc.control.mpc_result import MPCStepResult
from mvmpc.control.qp import DAQPSolver, QPProblem, QPResult

__all__ = [
    "DEFAULT_LAM",
    "SLACK_MODES",
    "ImpulseResponseMPC",
    "MPCConfig",
    "MPCStepResult",
    "block_matrix",
    "condensed_prediction_matrices",
]

FloatArray = NDArray[np.float64]


def _ro(a: ArrayLike) -> FloatArray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


def _frozen(a: FloatArray) -> FloatArray:
    """Mark a freshly computed array (referenced nowhere else) read-only; no copy."""
    a.setflags(write=False)
    return a


_EMPTY = _ro(np.zeros(0))


class ImpulseResponseMPC:
    """The paper's impulse-response MPC (Section II.A), one instance per controller.

    Parameters
    ----------
    g : array_like, shape (M, ny, nu)
        Input impulse-response coefficients ``g_1..g_M`` (p.u. voltage per unit power factor).
        ``g[i-1]`` is ``g_i``: the effect of ``u(k-i)`` on ``y(k)``.
    gamma : array_like, shape (M, ny, nd), or None
        Measured-disturbance coefficients; ``None`` or ``nd = 0`` for none.
    sampling_time_s : float
        Sampling time T (s), the period at which :meth:`step` must be called (2 s in the paper).
        Stored for the caller; the algebra is in samples.
    config : MPCConfig, optional
        Tuning and limits (paper defaults).
    v_ref : float or array_like, shape (ny,), default 1.0
        OPF voltage references of the controlled nodes (p.u.).
    pf_ref : float or array_like, shape (nu,), default 1.0
        OPF absorbing power-factor references of the manipulated DGs, within
        ``[pf_min, pf_max]``.
    u_ref : float or array_like, shape (nu,), optional
        Input references for configs with absolute input bounds (``u_min`` / ``u_max``), within
        them; default 0.  An alias of ``pf_ref`` (give at most one of the two): the MPC is
        input-agnostic, ``u = input - reference`` either way.

    Raises
    ------
    ValueError
        On bad shapes, non-finite coefficients, ``prediction_horizon > M``, references out of
        range, or per-channel config vectors of the wrong length.

    Attributes
    ----------
    n_fallbacks : int
        Number of steps since :meth:`initialise` in which the QP result was not used.
    """

    def __init__(
        self,
        g: ArrayLike,
        gamma: ArrayLike | None,
        sampling_time_s: float,
        config: MPCConfig | None = None,
        *,
        v_ref: ArrayLike = 1.0,
        pf_ref: ArrayLike | None = None,
        u_ref: ArrayLike | None = None,
    ) -> None:
        cfg, g_arr, gamma_arr = checked_model(config, g, gamma, sampling_time_s)
        M, ny, nu = g_arr.shape
        nd = gamma_arr.shape[2]
        N, Nu = cfg.prediction_horizon, cfg.control_horizon
        self.config = cfg
        self.sampling_time_s = float(sampling_time_s)
        self.M, self.ny, self.nu, self.nd, self.N, self.Nu = M, ny, nu, nd, N, Nu
        self._g = _ro(g_arr)
        self._gamma = _ro(gamma_arr)

        # --- per-channel parameters -----------------------------------------------------------
        self._q = per_channel(cfg.q, ny, "q", "ny")
        self._r = per_channel(cfg.r, nu, "r", "nu")
        self._v_min = per_channel(cfg.v_min_pu, ny, "v_min_pu", "ny")
        self._v_max = per_channel(cfg.v_max_pu, ny, "v_max_pu", "ny")
        lo_name, hi_name = ("pf_min", "pf_max") if cfg.pf_inputs else ("u_min", "u_max")
        self._in_min = per_channel(cfg.input_min, nu, lo_name, "nu")  # absolute input bounds
        self._in_max = per_channel(cfg.input_max, nu, hi_name, "nu")
        self._r_delta = per_channel(cfg.r_delta, nu, "r_delta", "nu")
        if pf_ref is not None and u_ref is not None:
            raise ValueError("give pf_ref or u_ref (aliases of the input reference), not both")
        ref_arg = pf_ref if u_ref is None else u_ref
        if ref_arg is None:
            ref_arg = 1.0 if cfg.pf_inputs else 0.0

        # --- condensed prediction (built once) ------------------------------------------------
        mats = condensed_prediction_matrices(g_arr, gamma_arr, N, Nu)
        self._Psi = mats["Psi"]
        self._G_d = mats["G_d"]
        # column-major copies of the tall matrices: faster matrix-vector products
        self._G_d_hold = np.asfortranarray(mats["G_d_hold"])
        self._Psi_F = np.asfortranarray(self._Psi)
        self._Z: FloatArray | None = None  # dense reference map, built on demand (_dense_Z)
        # the incremental free response (see the module docstring), coef[i-1] = [g_i gamma_i]
        self._state = IncrementalFreeResponse(np.concatenate([g_arr, gamma_arr], axis=2), N)
        self._S_stale = False  # set_references moved the input history: rebuild before use

        # --- references and bounds ------------------------------------------------------------
        nU, nY = Nu * nu, N * ny
        self._nU, self._nY, self._nUnu = nU, nY, (Nu, nu)
        self._v_ref = np.empty(ny)
        self._u_ref = np.empty(nu)
        self._Y_min = np.empty(nY)
        self._Y_max = np.empty(nY)
        self._u_lo = np.empty(nu)
        self._u_hi = np.empty(nu)
        self._U_lo = np.empty(nU)  # tile(u_lo, Nu): the simple bounds of U
        self._U_hi = np.empty(nU)
        self._set_refs(self._check_v_ref(v_ref), self._check_u_ref(ref_arg))

        # --- the QP: x = [U (Nu nu); eps1 (ne); eps2 (ne)], ne = 1 (paper) or ny (per_node) --
        self._per_node = cfg.slack_mode == "per_node"
        qp = condensed_qp(self._Psi, self._q, self._r, self._r_delta, cfg,
                          u_bounds=(self._U_lo, self._U_hi), y_bounds=(self._Y_min, self._Y_max))
        self._ne = qp.n_slacks
        n = nU + 2 * qp.n_slacks
        self._Pf, self._Pd = qp.Pf, qp.Pd
        if self._Pd is not None:
            self._fd_U = np.empty(nU)
        self._solver = DAQPSolver(
            qp.H,
            qp.f0,
            qp.A,
            qp.lower,
            qp.upper,
            primal_tol=cfg.primal_tol,
            iter_limit=cfg.qp_iter_limit,
        )
        # The per-step parts of the QP vectors are written straight into the solver's buffers;
        # the U bounds are copied there at the first step after a reference change.
        self._qf, self._qbl, self._qbu = self._solver.vectors
        self._qf_U = self._qf[:nU]
        self._qbl_Y = self._qbl[n : n + nY]
        self._qbu_Y = self._qbu[n + nY :]
        self._refs_pending = False
        # Histories, newest first: row p = x(k-1-p) = [u(k-1-p); d(k-1-p)].
        self._X = np.zeros((M, nu + nd))
        self._X0 = self._X[0]  # the newest sample x(k-1) (a view)
        self._X0_u = self._X0[:nu]
        self._X0_d = self._X0[nu:]
        self._plan = np.zeros((Nu, nu))
        self._F = np.empty(nY)
        self._F2 = self._F.reshape(N, ny)
        self._Fd = np.empty(nY)
        self._D = np.empty(N * nd)
        self.n_fallbacks = 0
        self.k = 0
        self.last_qp_result: QPResult | None = None
        self.initialise()

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_model(
        cls,
        model: Any,
        config: MPCConfig | None = None,
        *,
        sampling_time_s: float | None = None,
        v_ref: ArrayLike = 1.0,
        pf_ref: ArrayLike | None = None,
        u_ref: ArrayLike | None = None,
    ) -> ImpulseResponseMPC:
        """Build from any object with attributes ``g`` and (optionally) ``gamma`` (duck-typed).

        Parameters
        ----------
        model : object
            Has ``g`` (M, ny, nu), optionally ``gamma`` (M, ny, nd) and ``sampling_time_s``.
        config, v_ref, pf_ref, u_ref
            As in the constructor.
        sampling_time_s : float, optional
            Overrides ``model.sampling_time_s``; one of the two is required.
        """
        if not hasattr(model, "g"):
            raise ValueError("model must have an attribute g of shape (M, ny, nu)")
        ts = (
            sampling_time_s
            if sampling_time_s is not None
            else getattr(model, "sampling_time_s", None)
        )
        if ts is None:
            raise ValueError("sampling_time_s not given and model has no sampling_time_s")
        return cls(
            model.g, getattr(model, "gamma", None), ts, config, v_ref=v_ref, pf_ref=pf_ref,
            u_ref=u_ref,
        )

    def _check_v_ref(self, v_ref: ArrayLike) -> FloatArray:
        v = np.broadcast_to(np.asarray(v_ref, dtype=float), (self.ny,)).copy()
        if not np.all(np.isfinite(v)) or np.any(v <= 0.0):
            raise ValueError(f"v_ref must be finite and > 0 p.u., got {v_ref!r}")
        return v

    def _check_u_ref(self, u_ref: ArrayLike) -> FloatArray:
        """An input reference: finite, within the *configured* absolute input bounds."""
        cfg = self.config
        name, lo, hi = (
            ("pf_ref", "pf_min", "pf_max") if cfg.pf_inputs else ("u_ref", "u_min", "u_max")
        )
        try:
            p = np.broadcast_to(np.asarray(u_ref, dtype=float), (self.nu,)).copy()
        except ValueError:
            raise ValueError(f"{name} must be a scalar or have shape ({self.nu},)") from None
        if not np.all(np.isfinite(p)):
            raise ValueError(f"{name} must be finite, got {u_ref!r}")
        lo_cfg = per_channel(cfg.input_min, self.nu, lo, "nu")
        hi_cfg = per_channel(cfg.input_max, self.nu, hi, "nu")
        if np.any(p < lo_cfg - 1e-12) or np.any(p > hi_cfg + 1e-12):
            raise ValueError(
                f"{name} must lie in [{lo}, {hi}] = [{cfg.input_min}, {cfg.input_max}], "
                f"got {u_ref!r}"
            )
        return p

    def _set_refs(self, v_ref: FloatArray, u_ref: FloatArray) -> None:
        self._v_ref[:] = v_ref
        self._u_ref[:] = u_ref
        self._Y_min[:] = np.tile(self._v_min - v_ref, self.N)
        self._Y_max[:] = np.tile(self._v_max - v_ref, self.N)
        self._set_u_bounds()

    def _set_u_bounds(self) -> None:
        """Deviation bounds from the absolute bounds and the references (vectors only)."""
        np.subtract(self._in_min, self._u_ref, out=self._u_lo)
        np.subtract(self._in_max, self._u_ref, out=self._u_hi)
        self._U_lo.reshape(self._nUnu)[:] = self._u_lo  # tile over the Nu moves
        self._U_hi.reshape(self._nUnu)[:] = self._u_hi
        self._refs_pending = True

    def set_input_bounds(self, u_min: ArrayLike, u_max: ArrayLike) -> None:
        """Replace the absolute input bounds from the next step on (only vectors change).

        For time-varying limits such as a DG's reactive capability at its measured P (see
        :class:`mvmpc.control.mpc_controller.QModeMPCController`).  The configured bounds
        (``pf_min`` / ``pf_max`` or ``u_min`` / ``u_max``) are the initial ones.

        Parameters
        ----------
        u_min, u_max : array_like, shape (nu,) or scalar
            New absolute bounds, finite, ``u_min <= u_max`` (equal pins the input).  For
            power-factor inputs they must lie in ``(0, 1]``.

        Notes
        -----
        The current references may lie outside the new bounds (e.g. an OPF reactive power that
        the DG can no longer deliver at its present P): then ``U = 0`` is infeasible, but the QP
        stays well posed (its input bounds are simple bounds) and simply optimises within the
        new bounds.  :meth:`initialise` keeps the bounds set here.
        """
        lo = self._bound_vector(u_min, "u_min")
        hi = self._bound_vector(u_max, "u_max")
        if (lo > hi).any():
            raise ValueError(f"u_min must not exceed u_max, got {lo} and {hi}")
        if self.config.pf_inputs and ((lo <= 0.0).any() or (hi > 1.0).any()):
            raise ValueError(f"power-factor bounds must lie in (0, 1], got {lo} and {hi}")
        self._in_min[:] = lo
        self._in_max[:] = hi
        self._set_u_bounds()

    def _bound_vector(self, value: ArrayLike, name: str) -> FloatArray:
        v = np.asarray(value, dtype=float)
        if v.shape != (self.nu,):
            if v.ndim != 0:
                raise ValueError(f"{name} must be a scalar or have shape ({self.nu},)")
            v = np.full(self.nu, float(v))
        if not all_finite(v):
            raise ValueError(f"{name} must be finite, got {value!r}")
        return v

    # ------------------------------------------------------------------ public read-only views
    @property
    def Psi(self) -> FloatArray:
        """Forced-response matrix, shape (N ny, Nu nu) (copy)."""
        return self._Psi.copy()

    @property
    def v_ref(self) -> FloatArray:
        """Current voltage references (p.u.), copy."""
        return self._v_ref.copy()

    @property
    def pf_ref(self) -> FloatArray:
        """Current power-factor references (the input references, see :attr:`u_ref`), copy."""
        return self._u_ref.copy()

    @property
    def u_ref(self) -> FloatArray:
        """Current input references (same as :attr:`pf_ref`), copy."""
        return self._u_ref.copy()

    @property
    def u_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Current deviation bounds ``(pf_min - pf_ref, pf_max - pf_ref)``, copies."""
        return self._u_lo.copy(), self._u_hi.copy()

    @property
    def input_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Current absolute input bounds (``pf_min, pf_max`` or ``u_min, u_max``), copies."""
        return self._in_min.copy(), self._in_max.copy()

    @property
    def slack_mode(self) -> str:
        """``"paper"`` or ``"per_node"`` (from the config)."""
        return self.config.slack_mode

    @property
    def y_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Current output bounds ``(v_min - v_ref, v_max - v_ref)`` (p.u.), shape (ny,)."""
        return self._Y_min[: self.ny].copy(), self._Y_max[: self.ny].copy()

    @property
    def u_history(self) -> FloatArray:
        """Past applied deviations, shape (M, nu), row 0 = ``u(k-1)`` (copy)."""
        return self._X[:, : self.nu].copy()

    @property
    def d_history(self) -> FloatArray:
        """Past disturbances, shape (M, nd), row 0 = ``d(k-1)`` (copy)."""
        return self._X[:, self.nu :].copy()

    @property
    def plan(self) -> FloatArray:
        """The plan of the last step, shape (Nu, nu) (copy)."""
        return self._plan.copy()

    def qp_problem(self) -> QPProblem:
        """The QP as last set up (after :meth:`step`: the one just solved), as a snapshot."""
        return self._solver.problem

    # ------------------------------------------------------------------ lifecycle
    def initialise(self, u0: ArrayLike | None = None, d0: ArrayLike | None = None) -> None:
        """Reset the controller to a constant past (an initial steady state).

        Parameters
        ----------
        u0 : array_like, shape (nu,), optional
            Deviation ``pf0 - pf_ref`` (or ``u0_abs - u_ref``) applied over the whole past
            (default 0: at the reference).
        d0 : array_like, shape (nd,), optional
            Disturbance over the whole past (default 0).

        Notes
        -----
        Also resets the fallback plan to ``u0`` held, the step counter and ``n_fallbacks``.
        """
        u = np.zeros(self.nu) if u0 is None else self._vector(u0, self.nu, "u0")
        d = np.zeros(self.nd) if d0 is None else self._vector(d0, self.nd, "d0")
        self._X[:, : self.nu] = u
        self._X[:, self.nu :] = d
        self._state.reset(self._X[0])  # constant past
        self._S_stale = False
        self._plan[:] = u
        self.n_fallbacks = 0
        self.k = 0
        self.last_qp_result = None

    def set_references(
        self,
        v_ref: ArrayLike | None = None,
        pf_ref: ArrayLike | None = None,
        *,
        u_ref: ArrayLike | None = None,
    ) -> None:
        """Update the OPF references (only vectors are rebuilt).

        Parameters
        ----------
        v_ref : array_like, shape (ny,) or scalar, optional
            New voltage references (p.u.); moves ``Y_min``, ``Y_max``.
        pf_ref : array_like, shape (nu,) or scalar, optional
            New power-factor references in ``[pf_min, pf_max]``; moves ``U_min``, ``U_max``.
        u_ref : array_like, shape (nu,) or scalar, optional
            Alias of ``pf_ref`` for absolute-bound (``u_min`` / ``u_max``) inputs.

        Notes
        -----
        The stored input history and the fallback plan are re-expressed in the new coordinates
        (shifted by ``-(pf_ref_new - pf_ref_old)``), so they keep describing the *absolute*
        power factors that were applied and the prediction stays consistent.  Output deviations
        need no such care: ``y(k)`` is measured afresh every step against the current ``v_ref``.
        """
        if pf_ref is not None and u_ref is not None:
            raise ValueError("give pf_ref or u_ref (aliases of the input reference), not both")
        ref = pf_ref if u_ref is None else u_ref
        v = self._v_ref.copy() if v_ref is None else self._check_v_ref(v_ref)
        p = self._u_ref.copy() if ref is None else self._check_u_ref(ref)
        shift = p - self._u_ref
        if np.any(shift != 0.0):
            self._X[:, : self.nu] -= shift
            self._plan -= shift
            self._S_stale = True  # rebuilt from the histories at the next use (~0.3 ms)
        self._set_refs(v, p)

    # ------------------------------------------------------------------ measurements
    def _vector(self, value: ArrayLike | None, n: int, name: str) -> FloatArray:
        if value is None:
            if n == 0:
                return _EMPTY
            raise ValueError(f"{name} is required (expected shape ({n},))")
        arr = np.asarray(value, dtype=float)
        if arr.shape != (n,):
            if arr.ndim == 0 and n == 1:
                arr = arr.reshape(1)
            else:
                raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
        if not all_finite(arr):
            return self._handle_nonfinite(name, arr)
        return arr

    def _handle_nonfinite(self, name: str, value: FloatArray) -> FloatArray:
        """Hook for measurement faults (policy ``config.nonfinite_measurements``).

        Only ``"raise"`` exists: a ``ValueError`` naming the signal and the bad channels.  A later
        fault-handling policy can return a substitute vector here instead.
        """
        bad = np.flatnonzero(~np.isfinite(value)).tolist()
        raise ValueError(f"{name} contains non-finite values at indices {bad}: {value}")

    def _forecast(self, d: FloatArray, forecast: ArrayLike | None) -> FloatArray | None:
        if forecast is None or self.nd == 0:
            return None
        fc = np.asarray(forecast, dtype=float)
        if fc.shape != (self.N, self.nd):
            raise ValueError(f"forecast must have shape ({self.N}, {self.nd}), got {fc.shape}")
        if not all_finite(fc):
            raise ValueError("forecast contains non-finite values")
        D = self._D
        D[: self.nd] = d
        D[self.nd :] = fc[:-1].ravel()
        return D

    def _free_response_into(self, y: FloatArray, d: FloatArray, D: FloatArray | None) -> FloatArray:
        """Write ``F`` into ``self._F`` (from the incremental state) and return ``delta_hat``."""
        if self._S_stale:  # recomputed from the histories
            self._state.rebuild(self._X)
            self._S_stale = False
        S0, S1N = self._state.current()
        delta = np.subtract(y, S0)
        np.add(S1N, delta, out=self._F2)
        if self.nd:
            if D is None:
                np.dot(self._G_d_hold, d, out=self._Fd)
            else:
                np.dot(self._G_d, D, out=self._Fd)
            np.add(self._F, self._Fd, out=self._F)
        return delta

    def _dense_Z(self) -> FloatArray:
        """The dense map ``z = Z [h_u; h_d; d(k)]`` of the original formulation (reference)."""
        if self._Z is None:
            self._Z = _dense_free_response_map(np.asarray(self._g), np.asarray(self._gamma),
                                               self.N, self._G_d_hold)
        return self._Z

    def _free_response_dense(
        self, y_meas: ArrayLike, d_meas: ArrayLike | None = None, forecast: ArrayLike | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Reference: ``(F, delta_hat)`` by the dense product with the full histories.

        ``z = Z [u(k-1); ...; u(k-M) | d(k-1); ...; d(k-M) | d(k)]`` with ``z[:ny]`` the model
        output of the past (``delta_hat = y(k) - z[:ny]``) and ``z[ny:] = F - tile(y(k))``; what
        :meth:`free_response` computed before the incremental update.  Only for tests.
        """
        ny, N = self.ny, self.N
        y = self._vector(y_meas, ny, "y_meas")
        d = self._vector(d_meas, self.nd, "d_meas")
        D = self._forecast(d, forecast)
        hist = np.concatenate(
            [
                self._X[:, : self.nu].ravel(),
                self._X[:, self.nu :].ravel(),
                d if D is None else np.zeros_like(d),
            ]
        )
        z = self._dense_Z() @ hist
        delta = y - z[:ny]
        F = z[ny:].reshape(N, ny) + y
        if D is not None:
            F += (self._G_d @ D).reshape(N, ny)
        return F, delta

    def free_response(
        self, y_meas: ArrayLike, d_meas: ArrayLike | None = None, forecast: ArrayLike | None = None
    ) -> FloatArray:
        """Free response ``F`` (prediction for ``U = 0``) of the current histories; no side effects.

        Parameters
        ----------
        y_meas : array_like, shape (ny,)
            Output deviation ``y(k) = V(k) - v_ref`` (p.u.).
        d_meas : array_like, shape (nd,), optional
            Measured disturbance ``d(k)`` (required if nd > 0).
        forecast : array_like, shape (N, nd), optional
            ``d(k+1), ..., d(k+N)`` (row ``j`` is ``d(k+j+1)``; the last row does not affect
            ``y(k+1..k+N)`` because the model is strictly proper).  Default: ``d(k)`` held.

        Returns
        -------
        ndarray, shape (N, ny)
            ``F`` such that ``Y = Psi U + F``.
        """
        y = self._vector(y_meas, self.ny, "y_meas")
        d = self._vector(d_meas, self.nd, "d_meas")
        D = self._forecast(d, forecast)
        self._free_response_into(y, d, D)  # self._F is scratch, rewritten by every step
        return self._F2.copy()

    def predict(
        self,
        U: ArrayLike,
        y_meas: ArrayLike,
        d_meas: ArrayLike | None = None,
        forecast: ArrayLike | None = None,
    ) -> FloatArray:
        """``Y = Psi U + F`` for a given plan ``U`` of shape (Nu, nu); returns shape (N, ny).

        Parameters
        ----------
        U : array_like, shape (Nu, nu)
            Input plan (deviation from the operating point, the model's input units).
        y_meas : array_like, shape (ny,)
            Output deviation ``V(k) - v_ref`` (p.u.).
        d_meas : array_like, shape (nd,), optional
            Measured disturbance ``d(k)`` (required if nd > 0).
        forecast : array_like, shape (N, nd), optional
            ``d(k+1), ..., d(k+N)``; default ``d(k)`` held (see :meth:`free_response`).
        """
        Uv = np.asarray(U, dtype=float).reshape(self._nU)
        F = self.free_response(y_meas, d_meas, forecast).ravel()
        return (self._Psi @ Uv + F).reshape(self.N, self.ny)

    # ------------------------------------------------------------------ the control step
    def _solve_qp(self, F: FloatArray) -> QPResult:
        """Write this step's QP vectors (from the free response ``F``) and solve."""
        nU = self._nU
        np.dot(self._Pf, F, out=self._qf_U)
        if self._Pd is not None:  # move suppression: the term of u(k-1) (still row 0 of X)
            np.add(self._qf_U, np.dot(self._Pd, self._X0_u, out=self._fd_U), out=self._qf_U)
        np.subtract(self._Y_min, F, out=self._qbl_Y)
        np.subtract(self._Y_max, F, out=self._qbu_Y)
        if self._refs_pending:
            self._qbl[:nU] = self._U_lo
            self._qbu[:nU] = self._U_hi
            self._refs_pending = False
        solver = self._solver
        solver.update(f=self._qf, blower=self._qbl, bupper=self._qbu)
        res = solver.solve()
        self.last_qp_result = res
        return res

    def _plan_of_solution(self, x: FloatArray, F: FloatArray
                          ) -> tuple[FloatArray, FloatArray, Slacks]:
        """``(U, y_pred, slacks)`` of an accepted QP solution ``x``."""
        nU = self._nU
        # clip (to rounding: DAQP meets the bounds to primal_tol); a new array, not a view of x
        U = np.maximum(x[:nU].reshape(self._nUnu), self._u_lo)
        np.minimum(U, self._u_hi, out=U)
        slacks = solution_slacks(x, nU, self._ne, self._per_node)
        y_pred = np.dot(self._Psi_F, U.reshape(nU))
        np.add(y_pred, F, out=y_pred)
        return U, y_pred, slacks

    def _fallback_plan(self, F: FloatArray) -> tuple[FloatArray, FloatArray, Slacks]:
        """``(U, y_pred, slacks)`` of the previous plan shifted, clipped to the input bounds; the
        slacks are the band violation it is predicted to need."""
        U = np.vstack([self._plan[1:], self._plan[-1:]])
        U = np.clip(U, self._u_lo, self._u_hi)
        y_pred = self._Psi @ U.ravel() + F
        return U, y_pred, predicted_slacks(y_pred, self._Y_min, self._Y_max, self.ny,
                                           self._per_node)

    def _apply(self, U: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Apply the plan's first move, clipped to the absolute input bounds, and record it with
        ``d(k)`` in the histories and the state: ``(pf, u_applied)``."""
        pf = np.add(self._u_ref, U[0])
        np.maximum(pf, self._in_min, out=pf)
        np.minimum(pf, self._in_max, out=pf)
        u_applied = np.subtract(pf, self._u_ref)
        # Record what is applied: u(k) acts on y(k+1); d(k) likewise.
        X = self._X
        X[1:] = X[:-1]
        self._X0_u[:] = u_applied
        if self.nd:
            self._X0_d[:] = d
        self._state.advance(self._X0)
        self._plan[:] = U
        return pf, u_applied

    def step(
        self,
        y_meas: ArrayLike,
        d_meas: ArrayLike | None = None,
        forecast: ArrayLike | None = None,
    ) -> MPCStepResult:
        """One receding-horizon step at time k.

        Parameters
        ----------
        y_meas : array_like, shape (ny,)
            Measured output deviations ``y(k) = V(k) - v_ref`` (p.u.).
        d_meas : array_like, shape (nd,), optional
            Measured disturbances ``d(k)`` (required if nd > 0).
        forecast : array_like, shape (N, nd), optional
            ``d(k+1..k+N)``; see :meth:`free_response`.  Default: ``d(k)`` held.

        Returns
        -------
        MPCStepResult

        Raises
        ------
        ValueError
            On wrong shapes or non-finite measurements (policy ``"raise"``).  Solver failures
            never raise.

        Notes
        -----
        Fallback: if DAQP does not report success, returns a non-finite ``x``, or its solution
        violates a bound by more than ``config.max_primal_residual``, the previous plan shifted
        by one sample with its last move held (``[U_prev[1], ..., U_prev[Nu-1], U_prev[Nu-1]]``),
        clipped to the current input bounds, is applied instead and ``n_fallbacks`` is
        incremented.  Consecutive fallbacks keep shifting, i.e. hold the last planned move.

        After ``u(k)`` is chosen it is pushed into the input history together with ``d(k)``, so
        that the next step's free response accounts for ``u(k)`` acting on ``y(k+1)``.
        """
        y = self._vector(y_meas, self.ny, "y_meas")
        d = self._vector(d_meas, self.nd, "d_meas")
        D = self._forecast(d, forecast)
        delta = self._free_response_into(y, d, D)
        F = self._F
        res = self._solve_qp(F)
        reason: str | None = None
        if res.x is None or not res.found:
            reason = f"QP {res.status} (exitflag {res.exitflag})"
        elif res.primal_residual > self.config.max_primal_residual:
            reason = f"QP solution violates a bound by {res.primal_residual:.3g}"
        if reason is None and res.x is not None:
            U, y_pred, (eps1, eps2, e1n, e2n) = self._plan_of_solution(res.x, F)
        else:
            self.n_fallbacks += 1
            U, y_pred, (eps1, eps2, e1n, e2n) = self._fallback_plan(F)
        pf, u_applied = self._apply(U, d)
        k = self.k
        self.k += 1
        # u_applied, pf, U, y_pred and delta are new arrays referenced nowhere else: freeze them
        return MPCStepResult(
            k=k,
            u=_frozen(u_applied),
            pf=_frozen(pf),
            U=_frozen(U),
            eps1=eps1,
            eps2=eps2,
            status=res.status,
            exitflag=res.exitflag,
            iterations=res.iterations,
            solve_time_s=res.solve_time_s,
            fallback=reason is not None,
            fallback_reason=reason,
            y_pred=_frozen(y_pred).reshape(self.N, self.ny),
            delta_hat=_frozen(delta),
            eps1_nodes=None if e1n is None else _frozen(e1n),
            eps2_nodes=None if e2n is None else _frozen(e2n),
        )
