"""mvmpc's own voltage MPC: reactive-power decisions on a step-response model, as one QP per step.

The engine behind :class:`mvmpc.control.voltage_mpc_controller.VoltageMPCController` (strategy
``mpc``). The paper's MPC (:mod:`mvmpc.control.mpc`) stays as it is, for the reproduction; this is
a different formulation, built for what a DSO asks of a voltage controller: keep every controlled
voltage inside the band with a safety margin, using as little DG reactive power as that takes.

Signals and units
-----------------
* ``u``: reactive power of each manipulated DG in p.u. of its rating (``Q / S_rated``, positive
  injected) -- absolute, not a deviation from a reference;
* ``y``: controlled-node voltage magnitudes (p.u.), absolute.

Prediction
----------
With the step response ``s(t)`` of :class:`~mvmpc.control.response_model.ReactiveResponseModel`
and the moves ``Δu(k) = u(k) - u(k-1)`` applied so far,

``y(k + t) = y(k) + Σ_{l>=1} [s(t + l) - s(l)] Δu(k - l) + Σ_{m=0}^{Nu-1} s(t - m) Δu(k + m)``

at the prediction times ``t = 1/2 (intersample, optional), 1, 2, ..., N`` (in samples): the
measured ``y(k)`` carries every disturbance already acting (the paper's ``δ`` estimate, held
constant), the second term the part of past moves that has not yet arrived, the third the plan.
A known future shift of the outputs (a commanded tap change, a forecast) is added as an
``offset``. The move history is in input units, so a new model (refreshed sensitivities) takes
over the same history. Past moves whose remaining effect is below 1e-9 of the largest gain are
dropped from the sum (for the sensitivity model, after about 14 samples).

Optimisation problem
--------------------
``min  Σ_m w_m u_m' R u_m + r_Δ Σ_m |Δu_m|^2 + q_v Σ_t |y(k+t) - v_ref|^2
       + Σ_{g, i} (μ ε_{g,i}^2 + λ ε_{g,i})`` (lower and upper slacks alike)

``s.t. u_lo <= u_m <= u_hi``,
``v_min + margin - ε_lo[g(t), i] <= y_i(k + t) <= v_max - margin + ε_hi[g(t), i]``,
``0 <= ε <= eps_max``.

``w_m`` counts the predicted samples each planned input is in force (the last one is held to
``N``), so ``R`` prices reactive power per sample. Slacks come in two groups per node: the first
sample (and the intersample point before it), where the past may make a violation unavoidable,
and the rest of the horizon, so an unavoidable violation now does not license one later. The
linear term ``λ`` makes the penalty exact: the slacks are zero whenever the tightened band can be
met (see :data:`mvmpc.control.mpc.DEFAULT_LAM` for the argument).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mvmpc.control.finite import all_finite
from mvmpc.control.qp import DAQPSolver, QPResult
from mvmpc.control.response_model import ReactiveResponseModel
from mvmpc.control.voltage_mpc_kernels import (
    assemble_step,
    finish_step,
    lean_vectors,
    prediction_matrices,
    push_move,
    step_reserve,
)

__all__ = ["DEFAULT_MARGIN_PU", "VoltageMPC", "VoltageMPCConfig", "VoltageMPCStep"]

FloatArray = NDArray[np.float64]

#: Default safety margin inside the band (p.u.): the worst-case ratio error of a class-0.5
#: voltage transformer (IEC 61869-3: ±0.5 % at rated voltage), the dominant uncertainty of a
#: measured MV voltage; the controller cannot tell a voltage within 0.5 % of a limit from one on
#: it. The model error is smaller: the linearised network's prediction of a 0.025-p.u. swing
#: (every manipulated DG of the benchmark at 0.1 p.u. of its rating) is within 6e-4 p.u. of the
#: plant's settled voltages (tests/control/test_response_model.py).
DEFAULT_MARGIN_PU = 0.005

_DROP_TOL = 1e-9


def _real(value: object, name: str, *, low: float = 0.0, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"VoltageMPCConfig.{name} must be a finite number, got {value!r}")
    v = float(value)
    if v < low or (strict and v == low):
        raise ValueError(f"VoltageMPCConfig.{name} must be {'>' if strict else '>='} {low}, "
                         f"got {value!r}")
    return v


@dataclass(frozen=True)
class VoltageMPCConfig:
    """Tuning of :class:`VoltageMPC` (every default is a documented rule, not a fit to a run).

    Attributes
    ----------
    prediction_horizon : int, default 10
        N (samples): the paper's, 20 s, five DG time constants.
    control_horizon : int, default 2
        Nu: the paper's.
    r_q : float, default 1.0
        Weight of ``(Q / S_rated)^2`` per DG and predicted sample (1/p.u.^2): the unit of the
        cost. Reactive power is priced; voltages are constraints.
    r_delta : float, default 1.0
        Weight of ``|Δu|^2`` per move (1/p.u.^2): equal to ``r_q``, so a move costs what holding
        it for one sample costs; damps the response to model error (no limit cycles).
    r_l : float, default 0.0
        Linear weight of ``|Q|`` per DG and predicted sample, per p.u. of the *average* rating
        of the manipulated DGs (``input_scale``): the reactive energy in Mvar, the quantity a
        DSO pays for, rather than a quadratic in each DG's own rating, which spreads reactive
        power over all DGs where one well-placed DG would do. 0: no linear term.
    q_v : float, default 0.0
        Weight of ``(y - v_ref)^2`` (1/p.u.^2): tracking of the OPF layer's voltage references
        (clipped into the tightened band). 0: no tracking.
    comfort_fraction : float, default 0.5
        The operating band: the middle ``comfort_fraction`` of the band (``[0.95, 1.05]`` of a
        ±10 % band), where a voltage costs nothing. Beyond it the end-of-horizon voltage costs
        ``q_comfort e^2`` per node (``e`` the excursion): voltages are held inside the operating
        band where that is cheap, which leaves room for the next unmeasured disturbance (a DG's
        active-power step), and inside the (tightened) statutory band always. 1: no operating
        band.
    operating_band : {"step_reserve", "fixed"}, default "step_reserve"
        Where the operating band lies. ``"step_reserve"``: every step,
        :class:`~mvmpc.control.voltage_mpc_controller.VoltageMPCController` sets it to the band
        less each node's reserve for the largest credible active-power step of one DG (any DG of
        the net, manipulated or not: its P up to its rating, or down to zero, through the
        measured point's ``d|V|/dP``) or of one load disconnecting (its estimated consumption),
        at least ``margin_pu`` and at most the band's middle. A
        node is then held back from the tightened limit only as far as one DG's step could
        carry it across the statutory limit before the next sample; a DG already at its
        rating asks for no reserve. ``"fixed"``: the middle ``comfort_fraction`` of the band,
        whatever the DGs can do. A :class:`VoltageMPC` used on its own keeps the fixed band
        until :meth:`VoltageMPC.set_step_reserve` is called.
    q_comfort : float or None, default None
        Weight of the operating-band excursion (1/p.u.^2); None: ``r_q / ((1 - f) h)^2`` with
        ``h`` the band's half-width and ``f = comfort_fraction``: a node at the statutory limit
        costs what one DG at its full reactive rating costs for one sample.
    lam, mu : float, default 1e4
        Linear (exact) and quadratic slack penalties (1/p.u. and 1/p.u.^2): a violation of
        1e-4 p.u. costs 1, the price of holding 1 p.u. of reactive power for one sample, so a
        violation is removed first whenever the DGs can remove it.
    margin_pu : float, default :data:`DEFAULT_MARGIN_PU`
        Safety margin inside the band (p.u.), ``>= 0``.
    recovery_weight : float, default 1e3
        Recovery from a violation, firmly: for a node measured outside the band by ``v``, the
        predicted voltage half-way to the first sample is pulled to ``max(v, d)`` inside the
        tightened band (``d = recovery_depth_pu``) with this linear weight (1/p.u.) on the
        shortfall. It outweighs the reactive power's cost (a violation is removed as fast as the
        DGs can, not just enough to be back by the next sample) and stays a tenth of the exact
        penalty ``lam`` (no other node is pushed out for it). Needs ``intersample``; 0: recover
        just enough.
    recovery_depth_pu : float or None, default None
        The least depth ``d`` (p.u.) of the recovery target inside the tightened band; None:
        ``2 margin_pu``. A target beyond the measurement uncertainty removes a violation as
        small as the noise firmly; a target no deeper than that (or than the violation's own
        size) keeps the pull where the linearisation holds. Measured (docs/controller.md):
        ``margin_pu`` leaves CIGRE MV's recovery slower than cos φ(P)'s; an unbounded pull
        swings N27 below the band on the quasi-static benchmark at 7am.
    intersample : bool, default True
        Recovery from a violation: for a node measured outside the band, also constrain its
        voltage half-way to the first sample (``t = T/2``). With T = 2 s and a 2-s DG response
        the output moves a lot between samples, and a violation should be removed as fast as
        the DGs allow, not just by the next sample. Inside the band the half-sample row is
        free: there the model's intersample error (4 % of a move) would make the controller
        hunt around a bound it holds.
    eps_max_pu : float, default 1.0
        Upper bound of each slack (p.u.); finite, so every solver treats the QP alike.
    primal_tol : float, default 1e-9
        DAQP primal tolerance (see :mod:`mvmpc.control.qp`).
    qp_iter_limit : int, default 1000
    """

    prediction_horizon: int = 10
    control_horizon: int = 2
    r_q: float = 1.0
    r_delta: float = 1.0
    r_l: float = 0.0
    q_v: float = 0.0
    comfort_fraction: float = 0.5
    q_comfort: float | None = None
    operating_band: str = "step_reserve"
    lam: float = 1e4
    mu: float = 1e4
    recovery_weight: float = 1e3
    margin_pu: float = DEFAULT_MARGIN_PU
    recovery_depth_pu: float | None = None
    intersample: bool = True
    eps_max_pu: float = 1.0
    primal_tol: float = 1e-9
    qp_iter_limit: int = 1000

    def __post_init__(self) -> None:
        for name in ("prediction_horizon", "control_horizon", "qp_iter_limit"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"VoltageMPCConfig.{name} must be an int >= 1, got {v!r}")
        if self.control_horizon > self.prediction_horizon:
            raise ValueError("VoltageMPCConfig.control_horizon must not exceed prediction_horizon")
        for name, strict in (("r_q", True), ("r_delta", False), ("r_l", False), ("q_v", False),
                             ("lam", False),
                             ("recovery_weight", False),
                             ("mu", True), ("margin_pu", False), ("eps_max_pu", True),
                             ("primal_tol", True)):
            object.__setattr__(self, name, _real(getattr(self, name), name, strict=strict))
        f = _real(self.comfort_fraction, "comfort_fraction")
        if f > 1.0:
            raise ValueError(f"VoltageMPCConfig.comfort_fraction must be in [0, 1], got {f}")
        object.__setattr__(self, "comfort_fraction", f)
        if self.q_comfort is not None:
            object.__setattr__(self, "q_comfort", _real(self.q_comfort, "q_comfort"))
        if self.operating_band not in ("step_reserve", "fixed"):
            raise ValueError(f"VoltageMPCConfig.operating_band must be 'step_reserve' or "
                             f"'fixed', got {self.operating_band!r}")
        depth = 2.0 * self.margin_pu if self.recovery_depth_pu is None else self.recovery_depth_pu
        object.__setattr__(self, "recovery_depth_pu", _real(depth, "recovery_depth_pu"))
        if not isinstance(self.intersample, bool):
            raise ValueError(f"VoltageMPCConfig.intersample must be a bool, "
                             f"got {self.intersample!r}")


@dataclass(slots=True)  # a plain record: built every step (0.25 µs, frozen 1.7 µs)
class VoltageMPCStep:
    """What one :meth:`VoltageMPC.step` decided.

    Attributes
    ----------
    u : ndarray, shape (nu,)
        Reactive power to apply now (p.u. of each rating, + injected), within the step's bounds.
    plan : ndarray, shape (Nu, nu)
        The planned inputs ``u(k), ..., u(k + Nu - 1)``.
    times : ndarray, shape (R,)
        Prediction times (samples).
    y_pred : ndarray, shape (R, ny)
        Predicted voltages (p.u.) at ``times`` under the plan.
    eps_lo, eps_hi : ndarray, shape (ny,)
        Largest lower / upper slack per node over the groups (p.u., >= 0).
    eps_lo_late, eps_hi_late : ndarray, shape (ny,)
        The slacks of the later group (samples 2..N): non-zero only when the DGs cannot hold the
        tightened band even after the first sample.
    status : str
    fallback : bool
        The QP result was not used (the previous input, clipped, is applied).
    solve_time_s : float
    """

    u: FloatArray
    plan: FloatArray
    times: FloatArray
    y_pred: FloatArray
    eps_lo: FloatArray
    eps_hi: FloatArray
    eps_lo_late: FloatArray
    eps_hi_late: FloatArray
    status: str
    fallback: bool
    solve_time_s: float


class VoltageMPC:
    """The QP of the module docstring on one :class:`ReactiveResponseModel`.

    Parameters
    ----------
    model : ReactiveResponseModel
    config : VoltageMPCConfig, optional
    v_min_pu, v_max_pu : float or array_like, shape (ny,)
        The band (p.u.); the margin is applied inside it.
    v_ref_pu : float or array_like, shape (ny,), optional
        Voltage references for ``q_v > 0`` (clipped into the tightened band).
    input_scale : array_like, shape (nu,), optional
        Each input's unit relative to the others for the linear term ``r_l`` (the DG's rating
        over the average rating: 1 p.u. of a large DG is more Mvar); default ones.

    Attributes
    ----------
    n_fallbacks : int
        Steps since :meth:`initialise` whose QP result was not used.
    matrix_update_s : float
        Wall time (s) the steps spent handing a new model's constraint matrix to the QP
        solver (the part of a model change that :meth:`set_model` defers to the next step):
        for benchmarks, which spread a model refresh's cost over the steps.
    """

    def __init__(self, model: ReactiveResponseModel, config: VoltageMPCConfig | None = None, *,
                 v_min_pu: ArrayLike = 0.9, v_max_pu: ArrayLike = 1.1,
                 v_ref_pu: ArrayLike | None = None,
                 input_scale: ArrayLike | None = None) -> None:
        self.config = cfg = config or VoltageMPCConfig()
        self.ny, self.nu = len(model.output_names), len(model.input_names)
        sc = np.ones(self.nu) if input_scale is None else np.asarray(input_scale, dtype=float)
        if sc.shape != (self.nu,) or not (np.all(np.isfinite(sc)) and np.all(sc > 0)):
            raise ValueError(f"input_scale needs {self.nu} finite values > 0")
        self._l1_scale = sc
        N, Nu = cfg.prediction_horizon, cfg.control_horizon
        self.times = np.array(([0.5] if cfg.intersample else []) + list(range(1, N + 1)),
                              dtype=float)
        self.times.flags.writeable = False  # shared by every step's result
        self._R = len(self.times)
        self._twice = np.round(2.0 * self.times).astype(np.int64)  # in half samples
        self._early = self.times <= 1.0
        self._wm = np.ones(Nu)
        self._wm[-1] = N - Nu + 1
        self.set_band(v_min_pu, v_max_pu)
        self._v_ref = np.clip(self._ref_vector(v_ref_pu), self._y_min, self._y_max)
        self._hist = np.zeros((0, self.nu))  # moves, newest first
        self._u_prev = np.zeros(self.nu)
        self.n_fallbacks = 0
        self.matrix_update_s = 0.0
        self.set_model(model)

    # ------------------------------------------------------------------ set-up
    def _ref_vector(self, v: ArrayLike | None) -> FloatArray:
        if v is None:
            return 0.5 * (self._y_min + self._y_max)
        arr = np.broadcast_to(np.asarray(v, dtype=float), (self.ny,)).copy()
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"v_ref_pu must be finite, got {v!r}")
        return arr

    def set_band(self, v_min_pu: ArrayLike, v_max_pu: ArrayLike) -> None:
        """The band (p.u.), scalar or per node; the tightened band is ``[v_min + margin,
        v_max - margin]`` (it must stay non-empty).

        Parameters
        ----------
        v_min_pu, v_max_pu : array_like
            Lower and upper voltage limits (p.u.), scalar or one per node.
        """
        lo = np.broadcast_to(np.asarray(v_min_pu, dtype=float), (self.ny,)).copy()
        hi = np.broadcast_to(np.asarray(v_max_pu, dtype=float), (self.ny,)).copy()
        m = self.config.margin_pu
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo + m >= hi - m):
            raise ValueError(f"band [{v_min_pu}, {v_max_pu}] with margin {m} p.u. is empty")
        self._y_min, self._y_max = lo + m, hi - m
        self._v_min_band, self._v_max_band = lo, hi
        f = self.config.comfort_fraction
        centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self._c_min, self._c_max = centre - f * half, centre + f * half
        if self.config.q_comfort is not None:
            self._q_c = np.full(self.ny, self.config.q_comfort)
        elif f < 1.0:
            self._q_c = (self.config.r_q + self.config.r_l) / ((1.0 - f) * half) ** 2
        else:
            self._q_c = np.zeros(self.ny)
        if hasattr(self, "_solver"):
            self._build_qp()
            self._bind_kernels()

    def set_step_reserve(self, dv_dp: FloatArray, s_rated_mva: FloatArray,
                         p_mw: FloatArray, other_hi: FloatArray | None = None) -> None:
        """The operating band of the next steps: the band less each node's reserve for one
        DG's credible active-power step (``operating_band="step_reserve"``).

        Parameters
        ----------
        dv_dp : ndarray, shape (ny, nd)
            ``d|V_i|/dP_j`` of the controlled nodes (p.u./MW, injected), negative entries
            replaced by 0 (a step that lowers a node does not need a reserve above).
        s_rated_mva, p_mw : ndarray, shape (nd,)
            Every DG's rating (MVA) and measured active power (MW; non-finite: 0).
        other_hi : ndarray, shape (ny,), optional
            The reserve above for the other credible steps (p.u.), e.g. the largest load
            disconnecting; default none.
        """
        if other_hi is None:
            other_hi = np.zeros(self.ny)
        step_reserve(dv_dp, s_rated_mva, p_mw, other_hi, self.config.margin_pu,
                     self._v_min_band, self._v_max_band, self._c_min, self._c_max)

    @property
    def operating_band(self) -> tuple[FloatArray, FloatArray]:
        """``(c_min, c_max)`` per node (p.u., copies): where an end-of-horizon voltage costs
        nothing."""
        return self._c_min.copy(), self._c_max.copy()

    def set_references(self, v_ref_pu: ArrayLike) -> None:
        """New voltage references (p.u.), clipped into the tightened band.

        Parameters
        ----------
        v_ref_pu : array_like
            Voltage references (p.u.), scalar or one per node.
        """
        self._v_ref = np.clip(self._ref_vector(v_ref_pu), self._y_min, self._y_max)

    @property
    def v_ref(self) -> FloatArray:
        """The voltage references in use (clipped), copy."""
        return self._v_ref.copy()

    @property
    def tightened_band(self) -> tuple[FloatArray, FloatArray]:
        """``(v_min + margin, v_max - margin)`` per node (copies)."""
        return self._y_min.copy(), self._y_max.copy()

    def set_model(self, model: ReactiveResponseModel) -> None:
        """Use ``model`` from the next step on; the move history is kept (same input units).

        Rebuilds the prediction matrices; the QPs keep their Hessian factorisation and working
        set and take the new constraint matrix (a new set-up only if the costs changed). About
        a millisecond at the benchmark's size: call it when the operating point has moved, not
        every step.

        Parameters
        ----------
        model : ReactiveResponseModel
            The new model, with the same outputs and inputs.
        """
        if (len(model.output_names), len(model.input_names)) != (self.ny, self.nu):
            raise ValueError("a new model must have the same outputs and inputs")
        cfg = self.config
        nu = self.nu
        Nu = cfg.control_horizon
        self.model = model
        # every value of the step response needed, on the half-sample grid
        twice = self._twice
        grid = model.half_grid(int(twice.max()) + 2 * model.M + 2)
        # forced response Y = Psi_mv @ moves with moves = D U - E u_prev, as psi_u U + c_prev
        # u_prev; free response of the past moves l = 1..M, s(t + l) - s(l), as W @ history
        # (only the moves still moving it): one compiled pass over the grid
        gmax = float(np.max(np.abs(model.gain))) or 1.0
        psi_u, c_prev, W, L = prediction_matrices(grid, twice, model.M, Nu, nu,
                                                  _DROP_TOL * gmax)
        self._psi_u = psi_u
        self._c_prev = c_prev
        self._W = W  # rows, as the compiled kernel reads them
        self._L = L
        keep = min(L, self._hist.shape[0])
        hist = np.zeros((L, nu))
        hist[:keep] = self._hist[:keep]
        self._hist = hist
        self._hist_flat = hist.reshape(-1)  # a view: newest move first, as W's columns
        if not self._refresh_qp():
            self._build_qp()
        self._bind_kernels()

    def _bind_kernels(self) -> None:
        """The arrays and sizes the per-step kernels read, bound once per model and QP (they
        change only in place between those): one tuple each, not thirty attribute reads per
        step."""
        cfg = self.config
        self._assemble_args = (
            self._F, self._W, self._hist_flat, self._c_prev, self._u_prev, self._f_prev,
            self._qf, self._qbl, self._qbu, self._y_min_rows, self._y_max_rows, self._n,
            self._nY, self.ny, cfg.control_horizon, self.nu, cfg.intersample, self._nr,
            self._rec_row0, self._v_min_band, self._v_max_band, cfg.margin_pu,
            cfg.recovery_depth_pu, self._nc, self._c_min, self._c_max)
        self._finish_args = (self._F, self._psi_u, cfg.control_horizon, self.nu, self.ny,
                             self._ng, self._ne, self._hist, self._u_prev)
        self._lean_args = None if self._lean is None else (
            self._qf, self._qbl, self._qbu, self._lean[1], *self._lean[0].vectors)

    def _refresh_qp(self) -> bool:
        """A new model at the structure the QPs were built for: only the input columns of the
        output, band and recovery rows change (the costs do not depend on the model without
        voltage tracking); each QP takes the new matrix when next used. False if the QPs must
        be built anew."""
        if self.config.q_v > 0 or getattr(self, "_solver", None) is None:
            return False
        A, nU, nY, ny, nc = self._A_built, self._nU, self._nY, self.ny, self._nc
        A[:nY, :nU] = self._psi_u
        if nc:
            A[nY:nY + nc, :nU] = self._psi_u[(self._R - 1) * ny:]
        if self._nr:
            A[self._rec_row0 - self._n:, :nU] = self._psi_u[:ny]
        self._queue_constraint_matrix(A)
        return True

    def _queue_constraint_matrix(self, A: FloatArray) -> None:
        """Each QP takes ``A`` (the full QP's constraint matrix; the lean QP its rows and
        variables) when it is next used: most refreshes pass with only one of the two in use."""
        self._stale_A[id(self._solver)] = A
        if self._lean is not None:
            self._stale_A[id(self._lean[0])] = A[self._lean_rows][:, :self._q0]

    def _build_qp(self) -> None:
        """Build the QP (:meth:`_qp_layout`, :meth:`_qp_cost`, :meth:`_qp_rows`,
        :meth:`_qp_bounds`) and its solvers; an existing solver of the same structure and costs
        keeps its factorisation and working set and only takes the new constraint matrix."""
        self._qp_layout()
        n, nU, nY, nc, nt, nr, q0 = (self._n, self._nU, self._nY, self._nc, self._nt, self._nr,
                                     self._q0)
        H, f = self._qp_cost()
        A = self._qp_rows()
        nA = A.shape[0]
        bl, bu = self._qp_bounds(nA)
        H = 0.5 * (H + H.T)
        R = self._R
        self._F = np.empty(nY)
        self._no_offset = np.zeros(nY)
        self._y_min_rows = np.tile(self._y_min, R)
        self._y_max_rows = np.tile(self._y_max, R)
        keep = np.ones(nA, dtype=bool)  # the lean QP's rows (below)
        keep[:self.ny] = False
        keep[nY + nc + 2 * nt:] = False
        rows = np.nonzero(keep)[0]
        self._A_built, self._lean_rows = A, rows
        old = getattr(self, "_solver", None)
        if (old is not None and old.problem_shape == (n, A.shape[0]) and np.array_equal(old.H, H)
                and np.array_equal(old.vectors[0][nU:], f[nU:])
                and (self._lean is None) == (nr == 0)):
            # the same structure and costs (a new band; a new model goes through _refresh_qp):
            # only A changes, and DAQP keeps its factorisation of H and its working set
            self._queue_constraint_matrix(A)
            return
        cfg = self.config
        self._stale_A: dict[int, FloatArray] = {}
        self._solver = DAQPSolver(H, f, A, bl, bu, primal_tol=cfg.primal_tol,
                                  iter_limit=cfg.qp_iter_limit, whiten=True)
        self._qf, self._qbl, self._qbu = self._solver.vectors
        # the same QP without the half-sample and recovery rows and the recovery variables, for
        # the steps with every node inside the band: there those rows are released and the
        # recovery variables are zero, so both QPs have the same solution, and the smaller one
        # takes DAQP less than half the time
        self._lean: tuple[DAQPSolver, NDArray[np.int64]] | None = None
        if nr:
            bidx = np.concatenate([np.arange(q0), n + rows])
            lean = DAQPSolver(H[:q0, :q0], f[:q0], A[rows][:, :q0], bl[bidx], bu[bidx],
                              primal_tol=cfg.primal_tol, iter_limit=cfg.qp_iter_limit,
                              whiten=True)
            self._lean = (lean, bidx)

    def _qp_layout(self) -> None:
        """The QP's variables, in this order: the planned inputs (``nU``), the output slacks of
        each group, lower then upper (``2 ne``), the band excursions (``2 nc``), the inputs'
        magnitudes (``nt``, from ``t0``) and the recovery shortfalls (``2 nr``, from ``q0``);
        ``n`` in all, ``nY`` predicted outputs."""
        cfg = self.config
        ny, nu = self.ny, self.nu
        nU = cfg.control_horizon * nu
        ng = 2 if np.any(~self._early) else 1
        ne = ng * ny
        nc = ny if np.any(self._q_c > 0) else 0  # operating-band excursions, per side
        nt = nU if cfg.r_l > 0 else 0  # |u| of the planned inputs, for the reactive energy
        # recovery shortfalls (above / below the recovery target half a sample on), per node
        nr = ny if (cfg.intersample and cfg.recovery_weight > 0) else 0
        n = nU + 2 * ne + 2 * nc + nt + 2 * nr
        self._ng, self._ne, self._nc, self._nU, self._n, self._nY = ng, ne, nc, nU, n, self._R * ny
        self._nt, self._nr = nt, nr
        self._t0 = nU + 2 * ne + 2 * nc
        self._q0 = self._t0 + nt

    def _qp_cost(self) -> tuple[FloatArray, FloatArray]:
        """The QP's Hessian (not yet symmetrised) and linear cost, for :meth:`_qp_layout`'s
        variables; sets the input-move cost's term of the previous input and the tracking
        weights, which the steps use."""
        cfg = self.config
        ny, nu, n, nU, ne, nc, nt = (self.ny, self.nu, self._n, self._nU, self._ne, self._nc,
                                     self._nt)
        t0, q0 = self._t0, self._q0
        D = np.eye(nU) - np.eye(nU, k=-nu)
        wr = np.repeat(self._wm, nu) * cfg.r_q
        H = np.zeros((n, n))
        HU = np.diag(wr) + cfg.r_delta * D.T @ D
        self._full_rows = np.repeat(self.times >= 1.0, ny)  # tracking on whole samples only
        qv = cfg.q_v * self._full_rows.astype(float)
        if cfg.q_v > 0:
            HU = HU + self._psi_u.T @ (qv[:, None] * self._psi_u)
        H[:nU, :nU] = 2.0 * HU
        idx = np.arange(nU, nU + 2 * ne)
        H[idx, idx] = 2.0 * cfg.mu
        if nc:  # priced per sample like the inputs: the end of the horizon stands for the
            # N - Nu + 1 samples the last planned input is in force (the steady state)
            idc = np.arange(nU + 2 * ne, t0)
            H[idc, idc] = 2.0 * self._wm[-1] * np.tile(self._q_c, 2)
        # f_U += f_prev @ u_prev (moves); C order whatever the sizes, so the compiled step
        # kernel sees one array type
        self._f_prev = np.ascontiguousarray(-2.0 * cfg.r_delta * D.T[:, :nu])
        self._qv = qv
        f = np.zeros(n)
        f[nU:nU + 2 * ne] = cfg.lam
        if nt:
            f[t0:q0] = cfg.r_l * np.repeat(self._wm, nu) * np.tile(self._l1_scale,
                                                                    cfg.control_horizon)
        if self._nr:
            f[q0:] = cfg.recovery_weight
        return H, f

    def _qp_rows(self) -> FloatArray:
        """The QP's constraint matrix: the output rows, then the band, magnitude and recovery
        rows (each present or not as :meth:`_qp_layout` sized them); sets where the recovery
        rows start."""
        ny, R, nU, ne, nc, nt, nr = (self.ny, self._R, self._nU, self._ne, self._nc, self._nt,
                                     self._nr)
        nY, t0, q0, ng = self._nY, self._t0, self._q0, self._ng
        # slack maps: row (t, i) relaxed by eps[group(t), i]
        group = np.where(self._early, 0, ng - 1)
        S = np.zeros((nY, ne))
        rows = np.arange(nY)
        S[rows, np.repeat(group, ny) * ny + np.tile(np.arange(ny), R)] = 1.0
        # Every output row is two-sided, y_min - F <= Psi U + eps_lo - eps_hi <= y_max - F: at
        # the optimum at most one of a node's two slacks is positive (lowering both by the same
        # amount keeps every row and costs less), so this is the problem with one row per side,
        # in half the rows (DAQP's update and solve scale with them). The same for the band and
        # the recovery rows. (A node predicted outside on both sides within one slack group,
        # a swing of a whole band width in 20 s, would make this one infeasible: a fallback.)
        nA = nY + nc + 2 * nt + nr
        A = np.zeros((nA, self._n))
        A[:nY, :nU] = self._psi_u
        A[:nY, nU:nU + ne] = S
        A[:nY, nU + ne:nU + 2 * ne] = -S
        if nc:  # end of horizon: c_min - F_N <= Psi_N U + c_lo - c_hi <= c_max - F_N
            last = self._psi_u[(R - 1) * ny:]
            c0 = nU + 2 * ne
            A[nY:nY + nc, :nU] = last
            A[nY:nY + nc, c0:c0 + nc] = np.eye(nc)
            A[nY:nY + nc, c0 + nc:t0] = -np.eye(nc)
        if nt:  # t >= u and t >= -u: t = |u| at the optimum (t is priced)
            r0 = nY + nc
            A[r0:r0 + nt, :nU] = -np.eye(nU)
            A[r0:r0 + nt, t0:q0] = np.eye(nt)
            A[r0 + nt:r0 + 2 * nt, :nU] = np.eye(nU)
            A[r0 + nt:r0 + 2 * nt, t0:q0] = np.eye(nt)
        if nr:  # target_lo - F <= psi_half U - s_hi + s_lo <= target_hi - F
            r0 = nY + nc + 2 * nt
            A[r0:, :nU] = self._psi_u[:ny]
            A[r0:, q0:q0 + nr] = -np.eye(nr)
            A[r0:, q0 + nr:] = np.eye(nr)
        self._rec_row0 = self._n + nY + nc + 2 * nt  # the recovery rows (if any)
        return A

    def _qp_bounds(self, nA: int) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds of the variables, then of the ``nA`` rows of
        :meth:`_qp_rows`."""
        cfg = self.config
        n, nU, nY, nc, nt, t0, q0 = (self._n, self._nU, self._nY, self._nc, self._nt, self._t0,
                                     self._q0)
        bl = np.full(n + nA, -np.inf)
        bu = np.full(n + nA, np.inf)
        bl[:nU], bu[:nU] = -1.0, 1.0
        bl[nU:t0], bu[nU:t0] = 0.0, cfg.eps_max_pu
        bl[t0:q0], bu[t0:q0] = 0.0, 1.0
        bl[q0:n], bu[q0:n] = 0.0, cfg.eps_max_pu
        # the output and band rows' bounds are written every step; never equal here (DAQP's
        # current sources take a row with equal bounds for an equality, for good)
        bl[n:n + nY + nc], bu[n:n + nY + nc] = -1.0, 1.0
        if nt:
            bl[n + nY + nc:n + nY + nc + 2 * nt] = 0.0
        if self._nr:  # released until a node is outside the band (step sets the targets)
            bl[self._rec_row0:], bu[self._rec_row0:] = -1.0, 1.0
        return bl, bu

    # ------------------------------------------------------------------ lifecycle
    def initialise(self, u0: ArrayLike) -> None:
        """Start from a steady state with inputs ``u0`` (p.u. of rating): no move pending.

        Parameters
        ----------
        u0 : array_like, shape (nu,)
            Steady-state inputs (reactive power, p.u. of rating, + injected), finite.
        """
        u = np.asarray(u0, dtype=float)
        if u.shape != (self.nu,) or not np.all(np.isfinite(u)):
            raise ValueError(f"u0 must be {self.nu} finite values")
        self._u_prev[:] = u  # in place: the kernels hold it
        self._hist[:] = 0.0
        self.n_fallbacks = 0
        self.matrix_update_s = 0.0

    @property
    def u_prev(self) -> FloatArray:
        """The input applied at the last step (p.u.), copy."""
        return self._u_prev.copy()

    def free_response(self, y_meas: ArrayLike, offset: ArrayLike | None = None) -> FloatArray:
        """Predicted outputs (R, ny) if the input stayed at :attr:`u_prev` (p.u.).

        Parameters
        ----------
        y_meas : array_like, shape (ny,)
            Measured voltages (p.u.).
        offset : array_like, shape (R, ny), optional
            Added to the prediction (p.u.), e.g. a forecast disturbance's effect.
        """
        F = np.empty((self._R, self.ny))
        F[:] = np.asarray(y_meas, dtype=float)
        F = F.reshape(self._nY)
        if self._L:
            F += self._W @ self._hist_flat
        if offset is not None:
            F += np.asarray(offset, dtype=float).reshape(self._nY)
        return F.reshape(self._R, self.ny)

    def step(self, y_meas: ArrayLike, u_lo: ArrayLike, u_hi: ArrayLike,
             offset: ArrayLike | None = None) -> VoltageMPCStep:
        """One control step.

        Parameters
        ----------
        y_meas : array_like, shape (ny,)
            Measured controlled-node voltages (p.u.), finite.
        u_lo, u_hi : array_like, shape (nu,)
            Input bounds of this step (p.u. of rating), ``u_lo <= u_hi``.
        offset : array_like, shape (R, ny), optional
            Known future shift of the outputs at :attr:`times` (p.u.), e.g. a commanded tap.

        Raises
        ------
        ValueError
            On non-finite measurements or bounds (a fault the caller's supervisor handles).
        """
        cfg = self.config
        y = np.asarray(y_meas, dtype=float)
        lo = np.asarray(u_lo, dtype=float)
        hi = np.asarray(u_hi, dtype=float)
        if y.shape != (self.ny,) or lo.shape != (self.nu,) or hi.shape != (self.nu,):
            raise ValueError(f"step needs {self.ny} voltages and {self.nu} bounds per side, got "
                             f"shapes {y.shape}, {lo.shape}, {hi.shape}")
        F = self._F
        nU, nY, ny = self._nU, self._nY, self.ny
        if offset is None:
            off, has_off = self._no_offset, False
        else:
            off = np.ascontiguousarray(offset, dtype=float).reshape(nY)
            has_off = True
        outside = assemble_step(y, lo, hi, off, has_off, *self._assemble_args)
        if outside < 0:  # the kernel checked them and wrote nothing
            if not all_finite(y):
                raise ValueError(f"measured voltages must be {self.ny} finite values, got "
                                 f"{y_meas!r}")
            raise ValueError("input bounds must be finite with u_lo <= u_hi")
        if cfg.q_v > 0:
            self._qf[:nU] += 2.0 * self._psi_u.T @ (self._qv * (F - np.tile(self._v_ref,
                                                                            self._R)))
        if self._lean is not None and outside == 0:
            solver = self._lean[0]
            lean_vectors(*self._lean_args)
        else:
            solver = self._solver
        if self._stale_A:
            a_new = self._stale_A.pop(id(solver), None)
            if a_new is not None:
                t0 = time.perf_counter()
                solver.set_constraint_matrix(a_new)
                self.matrix_update_s += time.perf_counter() - t0
        solver.update()
        res: QPResult = solver.solve(objective=False, multipliers=False)
        Nu, nu = cfg.control_horizon, self.nu
        if res.x is not None and res.primal_residual <= 1e-6:  # x only when found
            plan = np.empty((Nu, nu))
            Y = np.empty((self._R, ny))
            e_lo, e_hi, e_lo_late, e_hi_late = np.empty((4, ny))
            # also pushes the move into the history and sets u_prev
            finish_step(res.x, lo, hi, plan, Y.reshape(nY), e_lo, e_hi, e_lo_late, e_hi_late,
                        *self._finish_args)
            fallback = False
        else:
            plan = np.tile(np.clip(self._u_prev, lo, hi), (Nu, 1))
            fallback = True
            self.n_fallbacks += 1
            Y = (F + self._psi_u @ plan.ravel()).reshape(self._R, ny)  # F is a buffer
            # the violation the applied plan is predicted to need
            eps_lo_t = np.maximum(self._y_min[None, :] - Y, 0.0)
            eps_hi_t = np.maximum(Y - self._y_max[None, :], 0.0)
            e_lo = eps_lo_t.max(axis=0)
            e_hi = eps_hi_t.max(axis=0)
            late = ~self._early
            e_lo_late = eps_lo_t[late].max(axis=0) if late.any() else np.zeros(ny)
            e_hi_late = eps_hi_t[late].max(axis=0) if late.any() else np.zeros(ny)
            if self._L:
                push_move(self._hist, plan[0], self._u_prev)
            self._u_prev[:] = plan[0]
        u_now = plan[0].copy()
        return VoltageMPCStep(u=u_now, plan=plan, times=self.times, y_pred=Y,
                              eps_lo=e_lo, eps_hi=e_hi, eps_lo_late=e_lo_late,
                              eps_hi_late=e_hi_late, status=res.status, fallback=fallback,
                              solve_time_s=res.solve_time_s)

    def record_applied(self, u_applied: ArrayLike) -> None:
        """Replace the last applied input (e.g. a supervisor overrode the decision).

        Parameters
        ----------
        u_applied : array_like, shape (nu,)
            The input actually applied (p.u. of rating, + injected), finite.
        """
        u = np.asarray(u_applied, dtype=float)
        if u.shape != (self.nu,) or not np.all(np.isfinite(u)):
            raise ValueError("u_applied must be finite, one value per input")
        if self._L:
            self._hist[0] += u - self._u_prev
        self._u_prev[:] = u
