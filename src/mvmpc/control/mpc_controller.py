"""The paper's intermediate layer as a controller: OPF references, the impulse-response MPC and the
slack-driven OLTC logic, fed by measurements only.

:class:`MPCController` is the paper's layer (power-factor inputs).  :class:`QModeMPCController`
moves the DGs' reactive powers directly, in both directions, within each DG's capability circle
at its measured active power.  Both accept an optional forecast of the measured disturbances
(``forecast_fn``) and either OLTC logic (the paper's ``delta_eps`` rule or the per-node one of
:class:`~mvmpc.control.oltc.PerNodeSlackOLTCLogic`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from numbers import Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from mvmpc.control.base import ControlAction, StepCounters
from mvmpc.control.finite import all_finite
from mvmpc.control.mpc import ImpulseResponseMPC, MPCConfig, MPCStepResult
from mvmpc.control.oltc import (
    OLTCConfig,
    PerNodeSlackOLTCLogic,
    SlackOLTCLogic,
    substation_slacks,
)
from mvmpc.network.control_setup import ControlSetup
from mvmpc.signals import Measurement, Setpoints

__all__ = [
    "OLTC_LOGICS",
    "MPCController",
    "QModeMPCController",
    "config_for_setup",
    "disturbance_channels",
]

#: MPCConfig fields that the control set-up also defines (Section III of the paper).
_SETUP_FIELDS = ("v_min_pu", "v_max_pu", "prediction_horizon", "control_horizon")
_PF_FIELDS = ("pf_min", "pf_max")


def config_for_setup(cfg: MPCConfig | None, setup: ControlSetup, *,
                     pf_inputs: bool = True) -> MPCConfig:
    """``cfg`` with the voltage band, N, Nu (and, for power-factor inputs, the pf bounds) of
    ``setup``, so that the controller enforces the band the set-up and the OPF use.

    A field of ``cfg`` left at its :class:`MPCConfig` default takes the set-up's value; a field
    set to another value must agree with the set-up. A per-output band (tuple) is kept as given.

    Parameters
    ----------
    cfg : MPCConfig or None
        The MPC settings; None: the defaults.
    setup : ControlSetup
        The control set-up (voltage band in p.u., horizons, pf bounds).
    pf_inputs : bool, default True
        Also take the power-factor bounds (for power-factor inputs).

    Raises
    ------
    ValueError
        If ``cfg`` sets one of these fields to a value that contradicts ``setup``.
    """
    base = MPCConfig()
    cfg = cfg if cfg is not None else base
    changes: dict[str, Any] = {}
    for f in _SETUP_FIELDS + (_PF_FIELDS if pf_inputs else ()):
        have, want = getattr(cfg, f), getattr(setup, f)
        if isinstance(have, tuple) or have == want:
            continue
        if have == getattr(base, f):
            changes[f] = want
        else:
            raise ValueError(f"MPCConfig.{f} = {have} contradicts the control set-up's {f} = "
                             f"{want}; leave it at its default or set the same value")
    return dataclasses.replace(cfg, **changes) if changes else cfg

#: Values of the controllers' ``oltc_logic`` argument.
OLTC_LOGICS = ("paper", "per_node")

#: ``forecast_fn(t_s)`` returns ``d(k+1..k+N)``, shape (N, nd) (see :class:`MPCController`).
ForecastFn = Callable[[float], ArrayLike]


def disturbance_channels(names: Sequence[str]) -> list[tuple[str, str]]:
    """Parse model disturbance names ``p_mw:<DG>`` / ``q_mvar:<DG>`` into (kind, DG) pairs.

    Parameters
    ----------
    names : sequence of str
        Disturbance names ``p_mw:<DG>`` (MW) or ``q_mvar:<DG>`` (Mvar, + injected).
    """
    out = []
    for n in names:
        kind, _, dg = n.partition(":")
        if kind not in ("p_mw", "q_mvar") or not dg:
            raise ValueError(f"unsupported disturbance channel {n!r} (need p_mw:<DG>/q_mvar:<DG>)")
        out.append((kind, dg))
    return out


class MPCController:
    """MPC + OLTC logic of Farina et al. behind the :class:`~mvmpc.control.base.Controller` shape.

    Parameters
    ----------
    model : object with ``g``, ``gamma``, ``sampling_time_s``, ``output_names``, ``input_names``
        and ``disturbance_names``
        The identified impulse-response model (e.g. an
        :class:`mvmpc.identification.model.ImpulseResponseModel`); outputs are the controlled
        nodes, inputs ``pf_ref:<DG>``.
    setup : ControlSetup
    v_ref : mapping of node to p.u.
        OPF voltage references of the controlled nodes.
    pf_ref : mapping of DG to power factor
        OPF power-factor references of the manipulated DGs (absorbing).
    mpc : MPCConfig, optional
        Tuning. Its band, N, Nu and pf bounds come from ``setup``
        (:func:`config_for_setup`): left at their defaults they take the set-up's values, set
        explicitly they must agree with it.
    oltc : OLTCConfig, sequence of them, or None
        The slack-driven OLTC logic's settings; None disables the logic. Several HV/MV
        substations: one per OLTC, each naming its transformer and the nodes it supplies
        (:class:`~mvmpc.control.oltc.OLTCConfig` ``oltc``, ``nodes``), each logic on the slacks
        of its own nodes (:func:`~mvmpc.control.oltc.substation_slacks`, per-node slacks
        restricted to them with ``oltc_logic="per_node"``).
    oltc_logic : {"paper", "per_node"}, optional
        Which logic reads the slacks: ``"paper"`` (:class:`~mvmpc.control.oltc.SlackOLTCLogic`,
        ``eps2 - eps1``; with per-node slacks it sees their maxima) or ``"per_node"``
        (:class:`~mvmpc.control.oltc.PerNodeSlackOLTCLogic`, needs
        ``mpc.slack_mode="per_node"``).  Default: ``"per_node"`` when the MPC has per-node
        slacks, else ``"paper"``.
    tap_voltage_step_pu : float, optional
        Only for the per-node logic: voltage change of one tap (p.u.); then a tap that would push
        a node inside the band across the opposite bound (by the MPC's prediction) is withheld.
    forecast_fn : callable ``t_s -> array (N, nd)``, optional
        Forecast of the measured disturbances, called every step with the measurement time
        ``t_s``: row ``j`` is ``d`` at ``t_s + (j + 1) T`` in the model's disturbance channels
        (``model.disturbance_names``) and units (MW / Mvar).  Passed to
        :meth:`ImpulseResponseMPC.step` (the last row does not affect the prediction).  Default:
        ``d`` held at its measurement (the paper).  E.g. a known DG schedule.
    name : str

    Attributes
    ----------
    mpc : ImpulseResponseMPC
    logic : SlackOLTCLogic, PerNodeSlackOLTCLogic or None
        The (first) OLTC's logic; ``logics`` has every OLTC's.
    counters : StepCounters
        ``fallbacks``, ``tap_commands``; with the per-node logic ``extra["oltc_conflicts"]``.
    last : MPCStepResult or None
    """

    #: Prefix of the model's input names (``<prefix>:<DG>``).
    input_prefix = "pf_ref"

    def __init__(
        self,
        model: Any,
        setup: ControlSetup,
        v_ref: Mapping[str, float],
        pf_ref: Mapping[str, float],
        *,
        mpc: MPCConfig | None = None,
        oltc: OLTCConfig | Sequence[OLTCConfig] | None = None,
        oltc_logic: str | None = None,
        tap_voltage_step_pu: float | None = None,
        forecast_fn: ForecastFn | None = None,
        name: str = "mpc",
    ) -> None:
        manip = tuple(setup.manipulated_dgs)
        u_ref = np.array([pf_ref[d] for d in manip], dtype=float)
        self._build(model, setup, v_ref, u_ref, mpc, oltc, oltc_logic, tap_voltage_step_pu,
                    forecast_fn, name)

    def _build(
        self,
        model: Any,
        setup: ControlSetup,
        v_ref: Mapping[str, float],
        u_ref: np.ndarray,
        cfg: MPCConfig | None,
        oltc: OLTCConfig | Sequence[OLTCConfig] | None,
        oltc_logic: str | None,
        tap_voltage_step_pu: float | None,
        forecast_fn: ForecastFn | None,
        name: str,
    ) -> None:
        check = getattr(model, "check_compatible", None)
        if check is not None:
            check(output_names=setup.controlled_nodes,
                  input_names=tuple(f"{self.input_prefix}:{d}" for d in setup.manipulated_dgs),
                  sampling_time_s=setup.sampling_time_s)
        self.name = name
        self.setup = setup
        self.sampling_time_s = float(setup.sampling_time_s)
        self._nodes = tuple(setup.controlled_nodes)
        self._manip = tuple(setup.manipulated_dgs)
        self._v_ref = np.array([v_ref[n] for n in self._nodes], dtype=float)
        self._u_ref = u_ref
        cfg = config_for_setup(cfg, setup, pf_inputs=self.input_prefix == "pf_ref")
        self.mpc = ImpulseResponseMPC.from_model(model, cfg, v_ref=self._v_ref, u_ref=u_ref)
        self._d_index = disturbance_channels(getattr(model, "disturbance_names", ()))
        if forecast_fn is not None and not callable(forecast_fn):
            raise ValueError(f"forecast_fn must be callable t_s -> (N, nd), got {forecast_fn!r}")
        if forecast_fn is not None and self.mpc.nd == 0:
            raise ValueError("forecast_fn given but the model has no measured disturbances")
        self._forecast_fn = forecast_fn
        self._oltc_cfg = oltc
        kind = oltc_logic
        if kind is None:
            kind = "per_node" if self.mpc.slack_mode == "per_node" else "paper"
        if kind not in OLTC_LOGICS:
            raise ValueError(f"oltc_logic must be one of {OLTC_LOGICS}, got {oltc_logic!r}")
        if kind == "per_node" and self.mpc.slack_mode != "per_node":
            raise ValueError(
                'oltc_logic="per_node" needs per-node slacks: MPCConfig(slack_mode="per_node")'
            )
        if tap_voltage_step_pu is not None and kind != "per_node":
            raise ValueError('tap_voltage_step_pu is used by oltc_logic="per_node" only')
        self.oltc_logic = kind
        cfgs = () if oltc is None else ((oltc,) if isinstance(oltc, OLTCConfig) else tuple(oltc))
        if len({c.oltc for c in cfgs}) != len(cfgs):
            raise ValueError("one OLTC logic per OLTC")
        pos = {n: i for i, n in enumerate(self._nodes)}
        logics = []
        for c in cfgs:
            rows = None
            if c.nodes is not None:
                missing = [n for n in c.nodes if n not in pos]
                if missing:
                    raise ValueError(f"OLTC {c.oltc!r}: nodes {missing} are not controlled")
                rows = np.array([pos[n] for n in c.nodes], dtype=np.intp)
            lg = (PerNodeSlackOLTCLogic(c, tap_voltage_step_pu=tap_voltage_step_pu)
                  if kind == "per_node" else SlackOLTCLogic(c))
            logics.append((c.oltc, lg, rows))
        self.logics: tuple[tuple[str | None, SlackOLTCLogic | PerNodeSlackOLTCLogic,
                                 np.ndarray | None], ...] = tuple(logics)
        self.logic: SlackOLTCLogic | PerNodeSlackOLTCLogic | None = (
            logics[0][1] if logics else None)
        self._margins = tap_voltage_step_pu is not None
        self.counters = StepCounters()
        self.last: MPCStepResult | None = None
        # inputs taken out of the optimisation (comms loss, trip): pinned at their current value
        self._unavailable: set[str] = set()
        self._manip_at: tuple[tuple[str, ...], np.ndarray] | None = None  # see _manip_p
        self._pinned = False
        lo, hi = self.mpc.input_bounds
        self._base_bounds = (lo.copy(), hi.copy())

    # ----------------------------------------------------------------- unavailable inputs
    @property
    def unavailable_inputs(self) -> frozenset[str]:
        """Manipulated DGs currently taken out of the optimisation."""
        return frozenset(self._unavailable)

    def set_input_available(self, dg: str, available: bool) -> None:
        """Take a manipulated DG out of (``available=False``) or back into the optimisation.

        While unavailable (e.g. its communication link is down) its input is pinned every step
        at its current value, ``u_min = u_max =`` the input measured now (its power factor or
        ``Q / S_rated``; the last applied value if that is not finite), through
        :meth:`ImpulseResponseMPC.set_input_bounds`; the other DGs are optimised knowing it
        does not move.  Back available, its bounds are the normal ones from the next step.

        Parameters
        ----------
        dg : str
            A manipulated DG (KeyError otherwise).
        available : bool
            False: pin its input at the measured value; True: optimise it again.
        """
        if dg not in self._manip:
            raise KeyError(f"{dg!r} is not a manipulated DG; manipulated: {self._manip}")
        if available:
            self._unavailable.discard(dg)
        else:
            self._unavailable.add(dg)

    def _pin_unavailable(self, m: Measurement) -> None:
        if not self._unavailable:
            return
        lo, hi = self.mpc.input_bounds
        lo, hi = lo.copy(), hi.copy()
        u_now = np.asarray(self._u0(m), dtype=float)
        if self.last is not None:
            u_now = np.where(np.isfinite(u_now), u_now, self.last.u_abs)
        u_now = np.clip(np.where(np.isfinite(u_now), u_now, hi), lo, hi)
        for i, dg in enumerate(self._manip):
            if dg in self._unavailable:
                lo[i] = hi[i] = u_now[i]
        self.mpc.set_input_bounds(lo, hi)
        self._pinned = True

    def _bounds_for(self, m: Measurement) -> None:
        if self._pinned:  # restore the configured bounds before the per-step ones and the pins
            self.mpc.set_input_bounds(*self._base_bounds)
            self._pinned = False
        self._update_bounds(m)
        self._pin_unavailable(m)

    def voltage_references(self) -> Mapping[str, float]:
        """OPF voltage references of the controlled nodes (p.u.)."""
        return dict(zip(self._nodes, map(float, self._v_ref), strict=True))

    def _ordered(self, values: Mapping[str, float], names: Sequence[str], what: str) -> np.ndarray:
        missing = [n for n in names if n not in values]
        if missing:
            raise ValueError(f"{what} has no value for {missing}")
        return np.array([float(values[n]) for n in names])

    def _set_reference_arrays(self, v: np.ndarray | None, u: np.ndarray | None) -> None:
        """New references in the MPC's own units (``u``: the input reference, absolute)."""
        self.mpc.set_references(v_ref=v, u_ref=u)
        self._v_ref = self.mpc.v_ref
        self._u_ref = self.mpc.u_ref

    def set_references(self, v_ref: Mapping[str, float] | None = None,
                       pf_ref: Mapping[str, float] | None = None) -> None:
        """Move the OPF references (e.g. along a day); None keeps that part.

        Parameters
        ----------
        v_ref : mapping of node to p.u., optional
            Voltage references of (at least) the controlled nodes.
        pf_ref : mapping of DG to power factor, optional
            Absorbing power-factor references of (at least) the manipulated DGs.

        Notes
        -----
        :meth:`ImpulseResponseMPC.set_references`: the input history is re-expressed against the
        new reference (the applied absolute inputs are kept), so a change does not disturb the
        prediction; a change of the input reference costs a rebuild of the free response
        (~0.3 ms), so call it at the OPF layer's pace, not every step.
        """
        v = None if v_ref is None else self._ordered(v_ref, self._nodes, "v_ref")
        u = None if pf_ref is None else self._ordered(pf_ref, self._manip, "pf_ref")
        self._set_reference_arrays(v, u)

    def _d(self, m: Measurement) -> np.ndarray:
        pos = {d: i for i, d in enumerate(m.dg_names)}
        return np.array([(m.p_mw if kind == "p_mw" else m.q_mvar)[pos[dg]]
                         for kind, dg in self._d_index])

    def _manip_p(self, m: Measurement) -> np.ndarray:
        """The manipulated DGs' measured P (MW), in their order: ``m.dg(manipulated)[0]``, the
        positions kept per set of measured names (the same names every step)."""
        cached = self._manip_at
        if cached is None or cached[0] != m.dg_names:
            pos = {n: i for i, n in enumerate(m.dg_names)}
            if any(d not in pos for d in self._manip):
                return m.dg(self._manip)[0]  # raises its KeyError naming the DG
            cached = self._manip_at = (tuple(m.dg_names),
                                       np.array([pos[d] for d in self._manip], dtype=np.intp))
        return m.p_mw[cached[1]]

    # ----------------------------------------------------------------- hooks of the input kind
    def _u0(self, m0: Measurement) -> np.ndarray:
        """The absolute inputs in force at ``m0`` (measured power factor, absorbing)."""
        p, q = m0.dg(self._manip)
        s = np.hypot(p, q)
        pf0 = np.where(s > 1e-9, np.abs(p) / np.where(s > 0, s, 1.0), 1.0)
        lo, hi = self.mpc.input_bounds
        return np.clip(pf0, lo, hi)

    def _update_bounds(self, m: Measurement) -> None:
        """Per-step input bounds from the measurement (none for power factors)."""

    def _setpoints(self, res: MPCStepResult, tap: int,
                   taps: Mapping[str, int] | None = None) -> Setpoints:
        return Setpoints(pf_ref=dict(zip(self._manip, map(float, res.pf), strict=True)),
                         tap_step=tap, tap_steps=dict(taps or {}))

    # ----------------------------------------------------------------- lifecycle
    def initialise(self, m0: Measurement) -> Setpoints:
        """Fill the MPC's past with the initial steady state (measured inputs of the DGs).

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        if self._pinned:
            self.mpc.set_input_bounds(*self._base_bounds)
            self._pinned = False
        self._update_bounds(m0)
        self.mpc.initialise(u0=self._u0(m0) - self._u_ref, d0=self._d(m0))
        for _, lg, _ in self.logics:
            lg.reset()
        self.counters = StepCounters()
        return Setpoints()

    def _tap(self, m: Measurement, res: MPCStepResult) -> tuple[int, dict[str, int]]:
        """The tap step of the net's only OLTC and the steps of named OLTCs."""
        tap, taps = 0, {}
        conflicts = 0.0
        for oltc, logic, rows in self.logics:
            pos = m.tap(oltc)
            sel = slice(None) if rows is None else rows
            if isinstance(logic, PerNodeSlackOLTCLogic):
                kw = {}
                if self._margins:
                    ylo, yhi = self.mpc.y_bounds
                    kw = {"margin_lo_pu": (res.y_pred.min(axis=0) - ylo)[sel],
                          "margin_hi_pu": (yhi - res.y_pred.max(axis=0))[sel]}
                step = int(logic.step(m.t_s, res.eps1_nodes[sel], res.eps2_nodes[sel], pos,
                                      **kw))
                conflicts += float(logic.n_conflicts)
                self.counters.extra["oltc_conflicts"] = conflicts
            elif rows is None:
                step = int(logic.step(m.t_s, res.eps1, res.eps2, pos))
            else:
                ylo, yhi = self.mpc.y_bounds
                e1, e2 = substation_slacks(res.y_pred, ylo, yhi, rows, res.eps1, res.eps2)
                step = int(logic.step(m.t_s, e1, e2, pos))
            self.counters.tap_commands += step != 0
            if oltc is None:
                tap = step
            elif step:
                taps[oltc] = step
        return tap, taps

    def step(self, m: Measurement) -> ControlAction:
        """Measure, solve the QP, apply u(k) as references (and a tap command).

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.
        """
        self._bounds_for(m)
        fc = None if self._forecast_fn is None else self._forecast_fn(m.t_s)
        res = self.mpc.step(m.vm(self._nodes) - self._v_ref, self._d(m), fc)
        self.last = res
        tap, taps = self._tap(m, res)
        self.counters.fallbacks = self.mpc.n_fallbacks
        return ControlAction(setpoints=self._setpoints(res, tap, taps), eps1=res.eps1,
                             eps2=res.eps2,
                             qp_status=1.0 if res.fallback else 0.0, qp_time_s=res.solve_time_s)


def _positive_finite(value: Any, name: str) -> float:
    if not isinstance(value, Real) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return float(value)


class QModeMPCController(MPCController):
    """The MPC layer moving the DGs' reactive powers directly (both signs), not power factors.

    Inputs are ``q_ref:<DG>``: the DG's reactive power in p.u. of its rating, ``Q / S_rated``,
    positive injected (the model must be identified with these inputs).  Each step the absolute
    input bounds are the DG's capability circle at its **measured** active power,

    ``|Q| / S_rated <= q_cap = sqrt(max(0, 1 - (P / S_rated)^2))``,

    clipped at ``>= 0`` (a DG measured above its rating gets ``q_cap = 0``: its Q is pinned at 0),
    optionally capped by ``q_max_pu`` and by the config's static ``u_min`` / ``u_max``.  Only
    vectors change (:meth:`ImpulseResponseMPC.set_input_bounds`).  A DG with ``P = 0`` (a PV
    plant at night) keeps its whole rating for voltage support.

    Parameters
    ----------
    model : object
        As for :class:`MPCController`, inputs ``q_ref:<DG>`` (p.u. of the rating).
    setup : ControlSetup
    v_ref : mapping of node to p.u.
        OPF voltage references.
    q_ref_mvar : mapping of DG to Mvar
        OPF reactive-power references of the manipulated DGs (+ injected), e.g.
        :attr:`mvmpc.control.opf.OPFResult.q_mvar`; converted to p.u. with ``s_rated_mva``.
    s_rated_mva : mapping of DG to MVA
        Ratings of the manipulated DGs (> 0).
    mpc : MPCConfig, optional
        Tuning.  Without ``u_min`` / ``u_max`` (power-factor fields at their defaults) the
        static bounds are ``[-1, 1]`` p.u.; given, they must contain 0 (per input) and are
        intersected with the capability every step.
    q_max_pu : float or mapping of DG to float, optional
        A further cap on ``|Q| / S_rated`` (> 0), e.g. a grid code's reactive range; in a
        mapping, DGs not listed are capped by their circle only.  Default: no cap.
    oltc, oltc_logic, tap_voltage_step_pu, forecast_fn, name
        As for :class:`MPCController`.

    Notes
    -----
    Sends ``Setpoints(q_ref_mvar={dg: (q_ref_pu + u) * S_rated})``.  The OPF reference may lie
    outside the capability of the moment (P rose since the OPF); the MPC then applies the
    nearest feasible input (see :meth:`ImpulseResponseMPC.set_input_bounds`).
    """

    input_prefix = "q_ref"

    def __init__(
        self,
        model: Any,
        setup: ControlSetup,
        v_ref: Mapping[str, float],
        q_ref_mvar: Mapping[str, float],
        s_rated_mva: Mapping[str, float],
        *,
        mpc: MPCConfig | None = None,
        q_max_pu: float | Mapping[str, float] | None = None,
        oltc: OLTCConfig | None = None,
        oltc_logic: str | None = None,
        tap_voltage_step_pu: float | None = None,
        forecast_fn: ForecastFn | None = None,
        name: str = "mpc_q",
    ) -> None:
        manip = tuple(setup.manipulated_dgs)
        missing = [d for d in manip if d not in s_rated_mva]
        if missing:
            raise ValueError(f"s_rated_mva has no rating for the manipulated DGs {missing}")
        self._s_rated = np.array(
            [_positive_finite(s_rated_mva[d], f"s_rated_mva[{d!r}]") for d in manip]
        )
        if q_max_pu is None:
            self._q_max = None
        elif isinstance(q_max_pu, Mapping):
            # DGs not in the mapping are not capped beyond their capability circle
            self._q_max = np.array(
                [_positive_finite(q_max_pu[d], f"q_max_pu[{d!r}]") if d in q_max_pu else math.inf
                 for d in manip]
            )
        else:
            self._q_max = np.full(len(manip), _positive_finite(q_max_pu, "q_max_pu"))
        cfg = MPCConfig() if mpc is None else mpc
        if not isinstance(cfg, MPCConfig):
            raise ValueError(f"mpc must be an MPCConfig, got {type(cfg).__name__}")
        if cfg.pf_inputs:
            cfg = dataclasses.replace(cfg, u_min=-1.0, u_max=1.0)
        lo = np.broadcast_to(np.asarray(cfg.u_min, dtype=float), (len(manip),)).copy()
        hi = np.broadcast_to(np.asarray(cfg.u_max, dtype=float), (len(manip),)).copy()
        if np.any(lo > 0.0) or np.any(hi < 0.0):
            raise ValueError(
                f"Q-mode u_min / u_max must contain 0 (Q = 0 is always within the capability), "
                f"got u_min={cfg.u_min!r}, u_max={cfg.u_max!r}"
            )
        self._static_lo, self._static_hi = lo, hi
        missing = [d for d in manip if d not in q_ref_mvar]
        if missing:
            raise ValueError(f"q_ref_mvar has no reference for the manipulated DGs {missing}")
        q_ref_pu = np.array([q_ref_mvar[d] for d in manip], dtype=float) / self._s_rated
        self._build(model, setup, v_ref, q_ref_pu, cfg, oltc, oltc_logic, tap_voltage_step_pu,
                    forecast_fn, name)

    def set_references(self, v_ref: Mapping[str, float] | None = None,  # type: ignore[override]
                       q_ref_mvar: Mapping[str, float] | None = None) -> None:
        """Move the OPF references; None keeps that part.

        Parameters
        ----------
        v_ref : mapping of node to p.u., optional
            Voltage references of (at least) the controlled nodes.
        q_ref_mvar : mapping of DG to Mvar, optional
            Reactive-power references (+ injected) of (at least) the manipulated DGs.
        """
        v = None if v_ref is None else self._ordered(v_ref, self._nodes, "v_ref")
        u = None
        if q_ref_mvar is not None:
            u = self._ordered(q_ref_mvar, self._manip, "q_ref_mvar") / self._s_rated
        self._set_reference_arrays(v, u)

    @property
    def s_rated_mva(self) -> dict[str, float]:
        """Ratings of the manipulated DGs (MVA)."""
        return dict(zip(self._manip, map(float, self._s_rated), strict=True))

    @property
    def q_ref_pu(self) -> np.ndarray:
        """OPF reactive-power references (p.u. of the ratings), copy."""
        return self._u_ref.copy()

    def q_capability_pu(self, p_mw: ArrayLike) -> np.ndarray:
        """``q_cap`` (p.u.) of the manipulated DGs at active powers ``p_mw`` (their order).

        ``sqrt(max(0, 1 - (P/S)^2))``, then ``min(., q_max_pu)``.

        Parameters
        ----------
        p_mw : array_like, shape (nu,)
            Measured active powers (MW, finite) of the manipulated DGs, in their order.
        """
        ratio = np.asarray(p_mw, dtype=float) / self._s_rated
        if not all_finite(ratio):
            raise ValueError(f"measured P of the manipulated DGs must be finite, got {p_mw}")
        cap = np.sqrt(np.maximum(1.0 - ratio * ratio, 0.0))
        if self._q_max is not None:
            np.minimum(cap, self._q_max, out=cap)
        return cap

    def _update_bounds(self, m: Measurement) -> None:
        cap = self.q_capability_pu(self._manip_p(m))
        self.mpc.set_input_bounds(np.maximum(-cap, self._static_lo),
                                  np.minimum(cap, self._static_hi))

    def _u0(self, m0: Measurement) -> np.ndarray:
        _, q = m0.dg(self._manip)
        return np.asarray(q, dtype=float) / self._s_rated

    def _setpoints(self, res: MPCStepResult, tap: int,
                   taps: Mapping[str, int] | None = None) -> Setpoints:
        q = res.u_abs * self._s_rated
        return Setpoints(q_ref_mvar=dict(zip(self._manip, map(float, q), strict=True)),
                         tap_step=tap, tap_steps=dict(taps or {}))
