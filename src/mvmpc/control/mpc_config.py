"""Configuration of the paper's impulse-response MPC (:class:`MPCConfig`), validated at load.

The formulation each field enters is stated in :mod:`mvmpc.control.mpc` (the controller); here
are the fields, their units and defaults, and the checks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["DEFAULT_LAM", "SLACK_MODES", "MPCConfig"]

FloatArray = NDArray[np.float64]

#: Default linear (exact-penalty) slack weight ``lam`` (1/p.u.; the cost is in units of Q y^2).
#:
#: Theory: the soft QP returns the hard-constrained solution, with ``eps1 = eps2 = 0``, iff ``lam``
#: exceeds the sum of the multipliers of the hard output constraints that the slack relaxes (lower
#: and upper rows separately).  No finite ``lam`` covers every case: the multipliers grow without
#: bound as the hard problem approaches infeasibility, typically through the first predicted
#: samples, which ``u(k)`` barely moves (``g_1`` is small).  Measured with
#: :func:`mvmpc.bench.control.slack_penalty_study` (defaults, paper-sized random models):
#:
#: * 601 random states whose hard problem is feasible: the slack is nonzero in 27 % of them with
#:   ``lam = 0`` (the paper's mode; up to 0.014 p.u.), 8.7 % with 10, 1.2 % with 100 (up to
#:   0.004 p.u.), 0.3 % with 1000 (up to 2.7e-4 p.u.) and none with 1e4;
#: * closed loop, one node started 0.005-0.04 p.u. outside the band (20 cases): after 120 s
#:   11 cases were still outside with ``lam = 0`` (up to 0.012 p.u.), 10 with 10, none with 100
#:   or more.  The failure mode is a *self-sustaining* slack: the first predicted sample is
#:   unavoidably violated, the single horizon-wide slack then relaxes the whole horizon by the
#:   same amount and the violation decays very slowly or not at all.  The test
#:   ``test_closed_loop_on_exact_model_brings_voltages_into_the_band`` has a case where
#:   ``lam = 100`` still leaves 0.007 p.u. after 160 s and ``lam = 1000`` clears it in 10 s.
#:
#: Hence 1000 (= mu1 = mu2, so the linear term dominates for violations below
#: ``lam / (2 mu) = 0.5`` p.u.: in effect an l1 exact penalty, the violation is minimised first).
#: ``lam`` only enters ``f``, so a large value costs nothing numerically (1e4 is also fine and
#: leaked in none of the states above); it should scale with ``q``.  ``lam = 0`` reproduces the
#: paper's purely quadratic penalty.
DEFAULT_LAM = 1000.0

_NONFINITE_POLICIES = ("raise",)

#: Values of :attr:`MPCConfig.slack_mode`.
SLACK_MODES = ("paper", "per_node")


def _is_int(value: Any) -> bool:
    return isinstance(value, Integral) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def _normalise_vector_field(obj: Any, name: str) -> tuple[float, ...] | float:
    """Scalars stay floats; sequences / arrays become tuples of floats (hashable, frozen)."""
    value = getattr(obj, name)
    if _is_real(value):
        out: tuple[float, ...] | float = float(value)
        vals = np.array([out])
    elif isinstance(value, Sequence | np.ndarray) and not isinstance(value, str):
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 1 or arr.size == 0:
            raise ValueError(f"{name} must be a scalar or a non-empty 1-D sequence, got {value!r}")
        out = tuple(float(v) for v in arr)
        vals = arr
    else:
        raise ValueError(f"{name} must be a real scalar or a 1-D sequence, got {value!r}")
    if not np.all(np.isfinite(vals)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    object.__setattr__(obj, name, out)
    return out


@dataclass(frozen=True)
class MPCConfig:
    """Tuning and limits of :class:`ImpulseResponseMPC` (defaults: Section III of the paper).

    Attributes
    ----------
    prediction_horizon : int, default 10
        N, number of predicted samples (``1 <= N <= M``; ``N <= M`` is checked by the MPC).
    control_horizon : int, default 2
        Nu, number of free moves (``1 <= Nu <= N``).
    q : float or tuple of float, default 10.0
        Output weights (1/p.u.^2): ``Q = diag(q)`` repeated over the horizon; scalar or one per
        output.  Must be > 0.
    r : float or tuple of float, default 0.1
        Input weights: ``R = diag(r)`` repeated over the Nu moves; scalar or one per input, > 0.
    mu1, mu2 : float, default 1000.0
        Quadratic weights of the lower / upper slack (1/p.u.^2), > 0.
    lam : float, default :data:`DEFAULT_LAM` (1000.0)
        Linear exact-penalty weight on ``eps1 + eps2`` (1/p.u.), >= 0; ``0`` is the paper's mode.
    v_min_pu, v_max_pu : float or tuple of float, default 0.9 / 1.1
        Voltage band (p.u.), scalar or one per output; ``v_min_pu < v_max_pu``.
    pf_min, pf_max : float or tuple of float, default 0.6 / 1.0
        Absorbing power-factor bounds, scalar or one per input; ``0 < pf_min <= pf_max <= 1``.
    eps_max_pu : float, default 1.0
        Finite upper bound of each slack (p.u.), > 0.  A finite bound keeps the QP well posed for
        any solver; a step that would need more relaxation is reported infeasible (fallback).
    primal_tol : float, default 1e-9
        DAQP primal feasibility tolerance (DAQP's own 1e-6 is too loose; see the field notes).
    qp_iter_limit : int, default 1000
        DAQP iteration limit (reached -> fallback).
    max_primal_residual : float, default 1e-6
        A solution whose bound violation exceeds this (p.u.) is rejected (fallback).
    nonfinite_measurements : str, default "raise"
        What to do with NaN / inf in ``y_meas`` or ``d_meas``.  Only ``"raise"`` (a clear
        ``ValueError``) exists now; measurement-fault handling will add policies here (hook:
        :meth:`ImpulseResponseMPC._handle_nonfinite`).
    r_delta : float or tuple of float, default 0.0
        Move-suppression weights ``R_Delta = diag(r_delta)`` (scalar or one per input, >= 0):
        adds ``sum_{j=0..Nu-1} ||u(k+j) - u(k+j-1)||^2_{R_Delta}`` with ``u(k-1)`` the input
        applied at the previous step (the "simple filtering action" the paper suggests for its
        oscillations, inside the optimisation).  Moves after ``Nu`` are zero by the blocking.
        ``0`` (default) is the paper's cost and leaves the step's work unchanged.
    slack_mode : {"paper", "per_node"}, default "paper"
        ``"paper"``: one horizon-wide pair ``(eps1, eps2)`` for all outputs (Section II.A).
        ``"per_node"``: one horizon-wide pair ``(eps1_i, eps2_i)`` per output (the paper's
        "future work"), each with the same penalty ``mu1 eps1_i^2 + mu2 eps2_i^2 +
        lam (eps1_i + eps2_i)``; :class:`MPCStepResult` then carries ``eps1_nodes`` /
        ``eps2_nodes``.
    u_min, u_max : float or tuple of float or None, default None
        Absolute input bounds (scalar or one per input, ``u_min <= u_max``) for inputs that are
        *not* power factors, e.g. reactive powers in p.u. of the DG rating (Q-mode): then the
        absolute input is ``u_ref + u`` and ``U_min = u_min - u_ref``.  Give both or neither;
        with them, ``pf_min`` / ``pf_max`` must stay at their defaults (they are ignored).
        ``None`` (default): power-factor inputs bounded by ``pf_min`` / ``pf_max``.

    Raises
    ------
    ValueError
        From ``__post_init__``, naming the offending field.
    """

    prediction_horizon: int = 10
    control_horizon: int = 2
    q: float | tuple[float, ...] = 10.0
    r: float | tuple[float, ...] = 0.1
    mu1: float = 1000.0
    mu2: float = 1000.0
    lam: float = DEFAULT_LAM
    v_min_pu: float | tuple[float, ...] = 0.9
    v_max_pu: float | tuple[float, ...] = 1.1
    pf_min: float | tuple[float, ...] = 0.6
    pf_max: float | tuple[float, ...] = 1.0
    eps_max_pu: float = 1.0
    primal_tol: float = 1e-9
    qp_iter_limit: int = 1000
    max_primal_residual: float = 1e-6
    nonfinite_measurements: str = "raise"
    r_delta: float | tuple[float, ...] = 0.0
    slack_mode: str = "paper"
    u_min: float | tuple[float, ...] | None = None
    u_max: float | tuple[float, ...] | None = None

    @property
    def pf_inputs(self) -> bool:
        """True if the inputs are power factors (``u_min`` / ``u_max`` not given)."""
        return self.u_min is None

    @property
    def input_min(self) -> float | tuple[float, ...]:
        """The absolute lower input bound in use: ``u_min`` if given, else ``pf_min``."""
        return self.pf_min if self.u_min is None else self.u_min

    @property
    def input_max(self) -> float | tuple[float, ...]:
        """The absolute upper input bound in use: ``u_max`` if given, else ``pf_max``."""
        return self.pf_max if self.u_max is None else self.u_max

    def __post_init__(self) -> None:
        for name in ("prediction_horizon", "control_horizon", "qp_iter_limit"):
            if not _is_int(getattr(self, name)):
                raise ValueError(f"{name} must be an int, got {getattr(self, name)!r}")
            object.__setattr__(self, name, int(getattr(self, name)))
        if self.prediction_horizon < 1:
            raise ValueError(f"prediction_horizon (N) must be >= 1, got {self.prediction_horizon}")
        if not 1 <= self.control_horizon <= self.prediction_horizon:
            raise ValueError(
                "control_horizon (Nu) must satisfy 1 <= Nu <= prediction_horizon = "
                f"{self.prediction_horizon}, got {self.control_horizon}"
            )
        if self.qp_iter_limit < 1:
            raise ValueError(f"qp_iter_limit must be >= 1, got {self.qp_iter_limit}")
        for name in ("q", "r"):
            vals = np.atleast_1d(_normalise_vector_field(self, name))
            if np.any(vals <= 0.0):
                raise ValueError(f"{name} (weights) must be > 0, got {getattr(self, name)!r}")
        for name, strict in (
            ("mu1", True),
            ("mu2", True),
            ("lam", False),
            ("eps_max_pu", True),
            ("primal_tol", True),
            ("max_primal_residual", True),
        ):
            value = getattr(self, name)
            if not _is_real(value) or not np.isfinite(value):
                raise ValueError(f"{name} must be a finite real number, got {value!r}")
            if (strict and value <= 0.0) or (not strict and value < 0.0):
                rel = "> 0" if strict else ">= 0"
                raise ValueError(f"{name} must be {rel}, got {value!r}")
            object.__setattr__(self, name, float(value))
        vmin = np.atleast_1d(_normalise_vector_field(self, "v_min_pu"))
        vmax = np.atleast_1d(_normalise_vector_field(self, "v_max_pu"))
        if vmin.size > 1 and vmax.size > 1 and vmin.size != vmax.size:
            raise ValueError("v_min_pu and v_max_pu have different lengths")
        if np.any(vmin <= 0.0):
            raise ValueError(f"v_min_pu must be > 0 p.u., got {self.v_min_pu!r}")
        if not np.all(vmin < vmax):
            raise ValueError(
                f"v_min_pu must be below v_max_pu, got {self.v_min_pu!r} and {self.v_max_pu!r}"
            )
        pmin = np.atleast_1d(_normalise_vector_field(self, "pf_min"))
        pmax = np.atleast_1d(_normalise_vector_field(self, "pf_max"))
        if pmin.size > 1 and pmax.size > 1 and pmin.size != pmax.size:
            raise ValueError("pf_min and pf_max have different lengths")
        if np.any(pmin <= 0.0) or np.any(pmin > 1.0):
            raise ValueError(f"pf_min must be in (0, 1], got {self.pf_min!r}")
        if np.any(pmax <= 0.0) or np.any(pmax > 1.0):
            raise ValueError(f"pf_max must be in (0, 1], got {self.pf_max!r}")
        if not np.all(pmin <= pmax):
            raise ValueError(
                f"pf_min must not exceed pf_max, got {self.pf_min!r} and {self.pf_max!r}"
            )
        if self.nonfinite_measurements not in _NONFINITE_POLICIES:
            raise ValueError(
                f"nonfinite_measurements must be one of {_NONFINITE_POLICIES}, "
                f"got {self.nonfinite_measurements!r}"
            )
        rd = np.atleast_1d(_normalise_vector_field(self, "r_delta"))
        if np.any(rd < 0.0):
            raise ValueError(f"r_delta (move weights) must be >= 0, got {self.r_delta!r}")
        if self.slack_mode not in SLACK_MODES:
            raise ValueError(f"slack_mode must be one of {SLACK_MODES}, got {self.slack_mode!r}")
        if (self.u_min is None) != (self.u_max is None):
            raise ValueError(
                "u_min and u_max must be given together (absolute input bounds), got "
                f"u_min={self.u_min!r}, u_max={self.u_max!r}"
            )
        if self.u_min is not None:
            umin = np.atleast_1d(_normalise_vector_field(self, "u_min"))
            umax = np.atleast_1d(_normalise_vector_field(self, "u_max"))
            if umin.size > 1 and umax.size > 1 and umin.size != umax.size:
                raise ValueError("u_min and u_max have different lengths")
            if not np.all(umin <= umax):
                raise ValueError(
                    f"u_min must not exceed u_max, got {self.u_min!r} and {self.u_max!r}"
                )
            if self.pf_min != 0.6 or self.pf_max != 1.0:
                raise ValueError(
                    "pf_min / pf_max bound power-factor inputs and cannot be combined with "
                    f"u_min / u_max; got pf_min={self.pf_min!r}, pf_max={self.pf_max!r}"
                )


def per_channel(value: float | tuple[float, ...], n: int, name: str, dim: str) -> FloatArray:
    """A config field given as one number or as a tuple per channel, as an array.

    Parameters
    ----------
    value : float or tuple of float
        The field's value (:class:`MPCConfig`).
    n : int
        Number of channels (outputs or inputs).
    name, dim : str
        The field's name and the dimension's (``"ny"``, ``"nu"``), for the error message.

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    ValueError
        If a tuple does not have ``n`` entries.
    """
    if isinstance(value, tuple):
        if len(value) != n:
            raise ValueError(f"{name} has {len(value)} entries, expected {dim} = {n}")
        return np.array(value, dtype=float)
    return np.full(n, float(value))


def checked_model(
    config: MPCConfig | None, g: ArrayLike, gamma: ArrayLike | None, sampling_time_s: float
) -> tuple[MPCConfig, FloatArray, FloatArray]:
    """The MPC's configuration and impulse-response coefficients, checked against each other.

    Parameters
    ----------
    config : MPCConfig or None
        None: the defaults.
    g, gamma : array_like
        Input and disturbance coefficients, shapes (M, ny, nu) and (M, ny, nd); ``gamma`` None:
        no measured disturbance.
    sampling_time_s : float
        Sampling time (s), > 0.

    Returns
    -------
    (MPCConfig, ndarray, ndarray)
        The configuration, ``g`` and ``gamma`` as float arrays (``gamma`` of shape (M, ny, 0)
        when there is none).

    Raises
    ------
    ValueError
        Naming the first problem: shapes, non-finite coefficients, the sampling time, or a
        prediction horizon longer than M.
    """
    cfg = MPCConfig() if config is None else config
    if not isinstance(cfg, MPCConfig):
        raise ValueError(f"config must be an MPCConfig, got {type(cfg).__name__}")
    g_arr = np.array(g, dtype=float)
    if g_arr.ndim != 3 or min(g_arr.shape) < 1:
        raise ValueError(f"g must have shape (M, ny, nu) with all > 0, got {g_arr.shape}")
    M, ny = g_arr.shape[:2]
    if gamma is None:
        gamma_arr = np.zeros((M, ny, 0))
    else:
        gamma_arr = np.array(gamma, dtype=float)
        if gamma_arr.ndim != 3 or gamma_arr.shape[:2] != (M, ny):
            raise ValueError(f"gamma must have shape ({M}, {ny}, nd), got {gamma_arr.shape}")
    if not (np.all(np.isfinite(g_arr)) and np.all(np.isfinite(gamma_arr))):
        raise ValueError("g and gamma must be finite")
    if (
        not _is_real(sampling_time_s)
        or not np.isfinite(sampling_time_s)
        or (sampling_time_s <= 0)
    ):
        raise ValueError(
            f"sampling_time_s must be a finite number > 0, got {sampling_time_s!r}"
        )
    N = cfg.prediction_horizon
    if N > M:
        raise ValueError(
            f"prediction_horizon (N = {N}) must not exceed the impulse-response length M = {M}"
        )
    return cfg, g_arr, gamma_arr
