"""Online feedback optimization (OFO) of the DGs' reactive power: the peer of mvmpc's MPC.

The scheme validated on real distribution grids by Ortmann, Hauswirth, Bolognani and Dörfler
(2020) and used as the reference by e.g. Zhan et al. (IEEE Trans. Power Systems, 2025): an
optimisation algorithm run as a feedback controller. Each step it takes one projected
primal-dual gradient step on the static problem, with the gradient evaluated at the
**measured** voltages, so the plant solves the power flow and no load estimate enters:

``min_q  r/2 |q|^2 + q_c/2 Σ_i [(y_i - c_hi)_+^2 + (c_lo - y_i)_+^2]``
``s.t.   y_min <= y(q) <= y_max,   q_lo <= q <= q_hi``

with ``q`` the manipulated DGs' reactive power (p.u. of each rating, + injected), ``y`` the
controlled voltages, ``[y_min, y_max]`` the band tightened by the safety margin and
``[c_lo, c_hi]`` the operating band, exactly the steady-state cost and constraints of
:class:`mvmpc.control.voltage_mpc.VoltageMPC`. The update, with ``H = dV/dq`` from the same
sensitivity matrix as the MPC (:mod:`mvmpc.network.sensitivity`, refreshed by the same policy):

``λ_hi <- [λ_hi + ρ (y - y_max)]_+``,  ``λ_lo <- [λ_lo + ρ (y_min - y)]_+``,
``q <- Proj_[q_lo, q_hi] (q - α (r q + H' (q_c e + λ_hi - λ_lo)))``,
``e = (y - c_hi)_+ - (c_lo - y)_+``.

Tuning, one rule for every net (nothing fitted to a run): OFO assumes the plant settles between
iterations; here the DGs' reactive power follows its reference with a first-order lag
(``tau``, the pole ``a = exp(-T/tau)`` per sample). The primal step is ``α = 1 / L`` with
``L = r + q_c λ_max(H'H)`` (the standard projected-gradient step), and the dual step ``ρ`` makes
the integral loop through the stiffest direction of ``H`` critically damped against the DG lag:
``ρ α λ_max(H H') = (1 - a) / 4``. Faster settings oscillate with the lag; slower ones leave
violations longer.

Sign conventions as everywhere (:mod:`mvmpc.conventions`); commands are sent like the MPC's
(:func:`mvmpc.control.reactive.dg_commands`): a power factor for absorption at ``P > 0``, a
reactive-power reference otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mvmpc.control.base import ControlAction, StepCounters
from mvmpc.control.operating_point import (
    MeasuredPoint,
    RefreshPolicy,
    Relinearisation,
    measured_taps,
)
from mvmpc.control.reactive import ReactiveLimits, dg_commands, q_bounds_pu
from mvmpc.control.response_model import DGDynamics
from mvmpc.control.voltage_mpc import DEFAULT_MARGIN_PU
from mvmpc.network.control_setup import ControlSetup
from mvmpc.network.sensitivity import NetworkLinearisation
from mvmpc.signals import Measurement, Setpoints

__all__ = ["OFOConfig", "OFOController", "ofo_static_optimum"]


@dataclass(frozen=True)
class OFOConfig:
    """Settings of :class:`OFOController` (the MPC's steady-state cost and constraints).

    Attributes
    ----------
    r_q : float, default 1.0
        Weight of ``|q|^2`` (1/p.u.^2), as ``VoltageMPCConfig.r_q``.
    comfort_fraction : float, default 0.5
        The operating band (middle fraction of the band), as in the MPC.
    q_comfort : float or None, default None
        Its weight; None: ``r_q / ((1 - f) h)^2``, as in the MPC.
    margin_pu : float, default :data:`~mvmpc.control.voltage_mpc.DEFAULT_MARGIN_PU`
        Safety margin inside the band (p.u.).
    loop_gain : float or None, default None
        Gain of the integral loop on the stiffest mode per sample; None: ``(1 - a) / 4`` with
        ``a = exp(-T / tau)`` of the slowest DG (critically damped).
    """

    r_q: float = 1.0
    comfort_fraction: float = 0.5
    q_comfort: float | None = None
    margin_pu: float = DEFAULT_MARGIN_PU
    loop_gain: float | None = None

    def __post_init__(self) -> None:
        for name in ("r_q", "comfort_fraction", "margin_pu"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"OFOConfig.{name} must be a finite number >= 0, got {v!r}")
        if self.r_q <= 0 or self.comfort_fraction > 1:
            raise ValueError("OFOConfig: r_q must be > 0 and comfort_fraction in [0, 1]")
        for name in ("q_comfort", "loop_gain"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"OFOConfig.{name} must be > 0 or None, got {v!r}")


def _bands(setup: ControlSetup, cfg: OFOConfig, ny: int) -> tuple[np.ndarray, ...]:
    lo, hi = float(setup.v_min_pu), float(setup.v_max_pu)
    if lo + cfg.margin_pu >= hi - cfg.margin_pu:
        raise ValueError(f"band [{lo}, {hi}] with margin {cfg.margin_pu} p.u. is empty")
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    f = cfg.comfort_fraction
    qc = cfg.q_comfort if cfg.q_comfort is not None else (
        cfg.r_q / ((1.0 - f) * half) ** 2 if f < 1 else 0.0)
    ones = np.ones(ny)
    return (ones * (lo + cfg.margin_pu), ones * (hi - cfg.margin_pu), ones * (centre - f * half),
            ones * (centre + f * half), float(qc))


class OFOController:
    """Strategy ``ofo``: projected primal-dual online feedback optimization (module docstring).

    Parameters
    ----------
    network : NetworkLinearisation
        The DSO's network model (for the sensitivity matrix).
    setup : ControlSetup
        Controlled nodes, manipulated DGs, band, T.
    config : OFOConfig, optional
    limits : ReactiveLimits, optional
        Limits besides each DG's capability circle (default none), as for the MPC.
    dynamics : DGDynamics, optional
        The DGs' regulator time constants (for the tuning rule); default
        :meth:`DGDynamics.synchronous` (2 s).
    refresh : RefreshPolicy, optional
        When the sensitivities are refreshed (as for the MPC).
    name : str, default "ofo"

    Attributes
    ----------
    q : ndarray
        The current commands (p.u. of rating).
    lam_lo, lam_hi : ndarray
        The dual variables of the lower / upper voltage limits.
    alpha, rho : float
        The primal and dual steps in use.
    counters : StepCounters
    """

    def __init__(self, network: NetworkLinearisation, setup: ControlSetup, *,
                 config: OFOConfig | None = None, limits: ReactiveLimits | None = None,
                 dynamics: DGDynamics | None = None, refresh: RefreshPolicy | None = None,
                 name: str = "ofo") -> None:
        self.name = name
        self.setup = setup
        self.sampling_time_s = float(setup.sampling_time_s)
        self.network = network
        self.config = cfg = config or OFOConfig()
        self.limits = limits if limits is not None else ReactiveLimits()
        self._nodes = tuple(setup.controlled_nodes)
        self._manip = tuple(setup.manipulated_dgs)
        pos = {d: j for j, d in enumerate(network.dg_names)}
        missing = [d for d in self._manip if d not in pos]
        if missing:
            raise ValueError(f"manipulated DGs {missing} are not in the network")
        self._cols = np.array([pos[d] for d in self._manip], dtype=np.int64)
        self._s_all = np.asarray(network.dg_sn_mva, dtype=float)
        self._s = self._s_all[self._cols]
        if not (np.all(np.isfinite(self._s)) and np.all(self._s > 0)):
            raise ValueError("every manipulated DG needs a rating sn_mva > 0")
        self.dynamics = dynamics or DGDynamics.synchronous(network.dg_names, self._s_all)
        self.refresh_policy = refresh or RefreshPolicy()
        self._point = MeasuredPoint(self._nodes, network)
        self._relin = Relinearisation(network, self.refresh_policy)
        (self._y_min, self._y_max, self._c_min, self._c_max,
         self._q_c) = _bands(setup, cfg, len(self._nodes))
        tau = float(np.max(self.dynamics.tau_s[self._cols]))
        a = math.exp(-self.sampling_time_s / tau)
        self._k = cfg.loop_gain if cfg.loop_gain is not None else (1.0 - a) / 4.0
        self.counters = StepCounters()
        self._reset()

    def _reset(self) -> None:
        ny, nu = len(self._nodes), len(self._manip)
        self.q = np.zeros(nu)
        self.lam_lo = np.zeros(ny)
        self.lam_hi = np.zeros(ny)
        self._H = np.zeros((ny, nu))
        self.alpha = self.rho = 0.0

    def _refresh(self, m: Measurement, p: np.ndarray, q: np.ndarray) -> None:
        taps = measured_taps(m)
        if not self._relin.due(m.t_s, p, q, taps):
            return
        sens = self._relin.update(m.t_s, p, q, taps)
        self._H = sens.dv_dq[np.ix_(sens.rows(self._nodes), sens.columns(self._manip))] \
            * self._s[None, :]
        lmax = float(np.linalg.eigvalsh(self._H.T @ self._H).max()) if self._H.size else 0.0
        lmax = max(lmax, 1e-12)
        L = self.config.r_q + self._q_c * lmax
        self.alpha = 1.0 / L
        self.rho = self._k / (self.alpha * lmax)

    @property
    def H(self) -> np.ndarray:
        """The sensitivity matrix in use, ``dV/dq`` (p.u. per p.u. of rating), copy."""
        return self._H.copy()

    # ------------------------------------------------------------------ Controller protocol
    def voltage_references(self) -> dict[str, float]:
        """None: OFO tracks no voltage references."""
        return {}

    def initialise(self, m0: Measurement) -> Setpoints:
        """Start from the DGs' measured reactive power, duals at zero.

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        self._reset()
        self._relin.reset()
        self.counters = StepCounters()
        p, q = self._point.dg_powers(m0)
        self._refresh(m0, p, q)
        self.q = q[self._cols] / self._s
        return Setpoints()

    def step(self, m: Measurement) -> ControlAction:
        """One primal-dual step on the measured voltages (module docstring).

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.

        Raises
        ------
        ValueError
            On a non-finite measurement.
        """
        y = self._point.voltages(m)
        p, qm = self._point.dg_powers(m)
        self._refresh(m, p, qm)
        self.lam_hi = np.maximum(self.lam_hi + self.rho * (y - self._y_max), 0.0)
        self.lam_lo = np.maximum(self.lam_lo + self.rho * (self._y_min - y), 0.0)
        e = np.maximum(y - self._c_max, 0.0) - np.maximum(self._c_min - y, 0.0)
        grad = self.config.r_q * self.q + self._H.T @ (self._q_c * e + self.lam_hi - self.lam_lo)
        lo, hi = q_bounds_pu(p[self._cols], self._s, self.limits)
        self.q = np.clip(self.q - self.alpha * grad, lo, hi)
        pf_ref, q_ref = dg_commands(self._manip, self.q, p[self._cols], self._s)
        return ControlAction(setpoints=Setpoints(pf_ref=pf_ref, q_ref_mvar=q_ref))


def ofo_static_optimum(y0: np.ndarray, H: np.ndarray, q_lo: np.ndarray, q_hi: np.ndarray,
                       setup: ControlSetup, config: OFOConfig | None = None) -> np.ndarray:
    """The optimum of OFO's static problem for the linear network ``y = y0 + H q``, solved
    directly (a QP in ``q`` and the operating-band excursions), for checking OFO's fixed point.

    Parameters
    ----------
    y0 : ndarray, shape (ny,)
        Voltages (p.u.) at ``q = 0``.
    H : ndarray, shape (ny, nu)
        Sensitivity of the voltages (p.u.) to the reactive powers (p.u. of rating, + injected).
    setup : ControlSetup
        The control set-up (voltage band, p.u.).
    config : OFOConfig, optional
        OFO's costs and operating band; default ``OFOConfig()``.
    q_lo, q_hi : ndarray, shape (nu,)
        Bounds of the reactive powers (p.u. of rating, + injected).

    Returns
    -------
    ndarray
        The optimal reactive powers (p.u. of rating).
    """
    from mvmpc.control.qp import DAQPSolver

    cfg = config or OFOConfig()
    ny, nu = H.shape
    y_min, y_max, c_min, c_max, qc = _bands(setup, cfg, ny)
    # x = [q; e_hi; e_lo], min r/2 q'q + qc/2 (e_hi'e_hi + e_lo'e_lo)
    n = nu + 2 * ny
    Hq = np.zeros((n, n))
    Hq[:nu, :nu] = cfg.r_q * np.eye(nu)
    Hq[nu:, nu:] = max(qc, 1e-9) * np.eye(2 * ny)
    A = np.zeros((3 * ny, n))
    A[:ny, :nu] = H  # y_min - y0 <= H q <= y_max - y0
    A[ny:2 * ny, :nu] = H
    A[ny:2 * ny, nu:nu + ny] = -np.eye(ny)  # H q - e_hi <= c_max - y0
    A[2 * ny:, :nu] = H
    A[2 * ny:, nu + ny:] = np.eye(ny)  # H q + e_lo >= c_min - y0
    bl = np.concatenate([q_lo, np.zeros(2 * ny), y_min - y0, np.full(ny, -np.inf),
                         c_min - y0])
    bu = np.concatenate([q_hi, np.full(2 * ny, np.inf), y_max - y0, c_max - y0,
                         np.full(ny, np.inf)])
    res = DAQPSolver(Hq, np.zeros(n), A, bl, bu).solve()
    if not res.found:
        raise ValueError(f"the static problem has no solution ({res.status})")
    return res.x[:nu]
