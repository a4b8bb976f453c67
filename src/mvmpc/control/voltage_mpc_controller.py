"""mvmpc's own MPC layer as a controller (strategy ``mpc``): measurements in, DG references and
tap commands out.

Every step (period T):

1. read the controlled-node voltages, every DG's measured P and Q (the manipulated DGs' own P
   included: they set the operating point, the reactive bounds and the power factor a decision
   is sent as) and the tap position;
2. **refresh the model** when the operating point has moved since the last linearisation: a
   change of tap position or any DG's P moved by more than a fraction of its rating
   (:class:`~mvmpc.control.operating_point.RefreshPolicy`). The refresh linearises the network
   at the measured point (:class:`~mvmpc.network.sensitivity.NetworkLinearisation`: one power flow
   with the measured DG powers, loads at the DSO's estimate, and the Jacobian) and rebuilds the
   step-response model (:meth:`ReactiveResponseModel.from_sensitivities`). A given identified
   model (``model=``) is used as it is, never refreshed;
3. bound each manipulated DG's reactive power at its measured P
   (:func:`~mvmpc.control.reactive.q_bounds_pu`);
4. solve the QP (:class:`~mvmpc.control.voltage_mpc.VoltageMPC`), with the predicted effect of a
   commanded, not yet executed tap step added to the prediction;
5. let the tap coordinator decide a tap step (:class:`~mvmpc.control.tap_coordination.
   TapCoordinator`);
6. send each DG what its regulator takes (:func:`~mvmpc.control.reactive.dg_commands`).

The measured disturbances do not enter the prediction as impulse-response channels: the network
responds to a DG's P algebraically, so a change is fully in the measured voltages at the same
instant (an FIR channel ``γ_1 d(k-1)`` would count it twice). They act through the refresh, the
bounds and the power factor of the commands.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np

from mvmpc.control.base import ControlAction, StepCounters
from mvmpc.control.operating_point import (
    MeasuredPoint,
    RefreshPolicy,
    Relinearisation,
    measured_taps,
)
from mvmpc.control.reactive import ReactiveLimits, dg_commands, q_bounds_pu
from mvmpc.control.response_model import DGDynamics, ReactiveResponseModel
from mvmpc.control.tap_coordination import TapCoordinationConfig, TapCoordinator
from mvmpc.control.voltage_mpc import VoltageMPC, VoltageMPCConfig, VoltageMPCStep
from mvmpc.control.voltage_mpc_kernels import read_step
from mvmpc.network.control_setup import ControlSetup
from mvmpc.network.sensitivity import NetworkLinearisation, VoltageSensitivities
from mvmpc.signals import Measurement, Setpoints

__all__ = ["VoltageMPCController"]


@dataclass
class _State:
    last: VoltageMPCStep | None = None
    # per OLTC (None: the net's only one): step (+1 / -1) -> voltage change of the nodes, or
    # None at an end stop; filled on demand from the linearisation (reset at each refresh)
    tap_effect: dict[tuple[str | None, int], np.ndarray | None] = field(default_factory=dict)


class VoltageMPCController:
    """Strategy ``mpc``: the reactive-power MPC with OLTC coordination (module docstring).

    Parameters
    ----------
    network : NetworkLinearisation
        The DSO's network model (prepared once from the pandapower net), with its OLTC if the
        tap is to be coordinated.
    setup : ControlSetup
        Controlled nodes, manipulated DGs, band, T, N, Nu.
    config : VoltageMPCConfig, optional
        Tuning; its N and Nu are taken from ``setup`` when left at their defaults.
    limits : ReactiveLimits, optional
        Limits besides each DG's capability circle; default none: the capability circle at the
        measured P, both directions. (The paper's power-factor bounds [0.6, 1] are a limit of
        its power-factor *inputs*: absorption only, at most 1.33 P, nothing at P = 0. Applied
        here they leave N18 infeasible at 1am -- measured: 0.45 p.u.·s against 0.054 for the
        capability-bounded ``mpc_q_best`` -- so they are an option,
        ``ReactiveLimits(pf_min=0.6, pf_max=1.0)``, not the default.)
    dynamics : DGDynamics, optional
        Every DG's reactive-power response (regulator time constant, voltage coupling), from
        the plant's data; default :meth:`DGDynamics.synchronous` with the benchmark machines'
        values (``tau_cl_s`` = 2 s, ``X'd`` = 0.30 p.u., ``machines.toml``).
    model : ReactiveResponseModel, optional
        An identified model to use instead of the network's sensitivities (never refreshed).
    tap : TapCoordinationConfig, sequence of them, or None, optional
        OLTC coordination, one coordinator per OLTC (several HV/MV substations: each config
        names its OLTC and the nodes its substation supplies, :class:`TapCoordinationConfig`);
        None: the taps are left alone.
    refresh : RefreshPolicy, optional
    v_ref : mapping of node to p.u., optional
        OPF voltage references, tracked with weight ``config.q_v`` (clipped into the tightened
        band); default the middle of the tightened band.
    name : str, default "mpc"

    Attributes
    ----------
    counters : StepCounters
        ``fallbacks``, ``tap_commands``, ``extra["refreshes"]``, ``extra["taps_vetoed"]``.
    refresh_wall_s : float
        Wall time (s) of the model refreshes made inside :meth:`step` since
        :meth:`initialise` (re-linearisation, new response model and prediction matrices, and
        the QP solver taking the new constraint matrix): for benchmarks that spread it over
        the steps ("model refresh amortised"). Not a result: it is not in ``counters``.
    last : VoltageMPCStep or None
    sensitivities : VoltageSensitivities or None
        Of the last linearisation.
    """

    def __init__(self, network: NetworkLinearisation, setup: ControlSetup, *,
                 config: VoltageMPCConfig | None = None, limits: ReactiveLimits | None = None,
                 dynamics: DGDynamics | None = None,
                 model: ReactiveResponseModel | None = None,
                 tap: TapCoordinationConfig | Sequence[TapCoordinationConfig] | None = None,
                 refresh: RefreshPolicy | None = None,
                 v_ref: Mapping[str, float] | None = None, name: str = "mpc") -> None:
        self.name = name
        self.setup = setup
        self.sampling_time_s = float(setup.sampling_time_s)
        self.network = network
        cfg = config or VoltageMPCConfig()
        base = VoltageMPCConfig()
        if cfg.prediction_horizon == base.prediction_horizon \
                and cfg.control_horizon == base.control_horizon:
            cfg = replace(cfg, prediction_horizon=int(setup.prediction_horizon),
                          control_horizon=int(setup.control_horizon))
        self.config = cfg
        self.limits = limits if limits is not None else ReactiveLimits()
        self._nodes = tuple(setup.controlled_nodes)
        self._manip = tuple(setup.manipulated_dgs)
        unknown = [d for d in self._manip if d not in network.dg_names]
        if unknown:
            raise ValueError(f"manipulated DGs {unknown} are not in the network")
        missing = [b for b in self._nodes if b not in network.bus_names]
        if missing:
            raise ValueError(f"controlled nodes {missing} are not in the network")
        pos = {d: j for j, d in enumerate(network.dg_names)}
        self._manip_cols = np.array([pos[d] for d in self._manip], dtype=np.int64)
        # an own (writable) copy, whatever the network's flags: the compiled step-reserve
        # kernel sees one array type
        self._s_all = np.array(network.dg_sn_mva, dtype=float)
        self._s = self._s_all[self._manip_cols]
        if not (np.all(np.isfinite(self._s)) and np.all(self._s > 0)):
            raise ValueError("every manipulated DG needs a rating sn_mva > 0")
        self.dynamics = dynamics or DGDynamics.synchronous(network.dg_names, self._s_all)
        if tuple(self.dynamics.dg_names) != tuple(network.dg_names):
            raise ValueError("dynamics must describe the network's DGs, in its order")
        if model is not None and (tuple(model.output_names) != self._nodes
                                  or tuple(model.input_names) != self._manip):
            raise ValueError("model outputs / inputs must be the set-up's controlled nodes and "
                             "manipulated DGs, in order")
        if model is not None and abs(model.sampling_time_s - self.sampling_time_s) > 1e-9:
            raise ValueError("model sampling time differs from the set-up's")
        self._fixed_model = model
        self.refresh_policy = refresh or RefreshPolicy()
        self._point = MeasuredPoint(self._nodes, network)
        taps = () if tap is None else ((tap,) if isinstance(tap, TapCoordinationConfig)
                                       else tuple(tap))
        if taps and network.tap_range is None:
            raise ValueError("tap coordination needs a network linearisation with its OLTC")
        known = tuple(getattr(network, "oltc_names", ()))
        for cfg_t in taps:
            if cfg_t.oltc is not None and cfg_t.oltc not in known:
                raise ValueError(f"tap coordination of OLTC {cfg_t.oltc!r}: the network "
                                 f"linearisation has the OLTCs {list(known)}")
        if len({c.oltc for c in taps}) != len(taps):
            raise ValueError("one tap coordinator per OLTC")
        self.tap_config = tap
        self._taps = tuple(TapCoordinator(c, self.sampling_time_s, self._nodes) for c in taps)
        self._relin = Relinearisation(network, self.refresh_policy)
        self._effects = {c.oltc: (partial(self._tap_effect, c.oltc, +1),
                                  partial(self._tap_effect, c.oltc, -1)) for c in self._taps}
        self._v_ref_map = dict(v_ref) if v_ref is not None else None
        self.mpc: VoltageMPC | None = None
        self._st = _State()
        self.counters = StepCounters()
        self._refresh_s = 0.0
        nd, nu = len(network.dg_names), len(self._manip)
        # what read_step writes every step (read within the step, never kept: a refresh copies)
        self._read_buf = (np.empty(len(self._nodes)), np.empty(nd), np.empty(nd), np.empty(nu),
                          np.empty(nu), np.empty(nu))

    # ------------------------------------------------------------------ helpers
    def _read_fast(self, m: Measurement) -> tuple[np.ndarray, ...] | None:
        """``(y, p, q, p_manip, q_lo, q_hi, moved)`` of ``m`` in one compiled pass
        (:func:`~mvmpc.control.voltage_mpc_kernels.read_step`), or None where the checked
        path must read it: a node or DG not reported, a non-finite value (which that path
        reports), arrays of another type, no linearisation yet."""
        last = self._relin.last_powers
        pos = self._point.positions(m) if last is not None else None
        arrays = (m.vm_pu, m.p_mw, m.q_mvar)
        if pos is None or not all(type(a) is np.ndarray and a.dtype == np.float64
                                  for a in arrays):
            return None
        y, p, q, pm, lo, hi = self._read_buf
        code = read_step(m.vm_pu, pos[0], m.p_mw, m.q_mvar, pos[1], y, p, q, *last,
                         self._manip_cols, self._s, *self.limits.kernel_args, pm, lo, hi)
        return None if code < 0 else (y, p, q, pm, lo, hi, code == 1)

    @property
    def last(self) -> VoltageMPCStep | None:
        """The last step's decision."""
        return self._st.last

    @property
    def refresh_wall_s(self) -> float:
        """Wall time (s) of the model refreshes inside :meth:`step` (class docstring)."""
        return self._refresh_s + (self.mpc.matrix_update_s if self.mpc is not None else 0.0)

    @property
    def sensitivities(self) -> VoltageSensitivities | None:
        """Sensitivities of the last linearisation."""
        return self._relin.sens

    def _linearise(self, m: Measurement, p: np.ndarray, q: np.ndarray) -> None:
        st = self._st
        sens = self._relin.update(m.t_s, p, q, measured_taps(m))
        self.counters.extra["refreshes"] = float(self._relin.count)
        rows = sens.rows(self._nodes)
        self._dv_dp = np.ascontiguousarray(np.maximum(sens.dv_dp[rows], 0.0))
        # a load disconnecting: its consumption injected at its bus (the loads are not
        # measured: the linearisation's estimate, fixed until the next refresh)
        self._load_reserve = np.zeros(len(rows))
        if sens.dv_dp_load is not None and sens.dv_dp_load.shape[1]:
            rise = np.maximum(sens.dv_dp_load[rows], 0.0) * np.maximum(sens.load_p_mw, 0.0)
            self._load_reserve = np.ascontiguousarray(rise.max(axis=1))
        st.tap_effect = {}
        self._rows = rows
        if self._fixed_model is not None:
            return
        model = ReactiveResponseModel.from_sensitivities(
            sens, self._nodes, self._manip, self.dynamics, self.sampling_time_s,
            int(self.setup.impulse_response_length))
        if self.mpc is None:
            self._new_engine(model)
        else:
            self.mpc.set_model(model)

    def _new_engine(self, model: ReactiveResponseModel) -> None:
        v_ref = None
        if self._v_ref_map is not None:
            v_ref = np.array([float(self._v_ref_map[n]) for n in self._nodes])
        self.mpc = VoltageMPC(model, self.config, v_min_pu=float(self.setup.v_min_pu),
                              v_max_pu=float(self.setup.v_max_pu), v_ref_pu=v_ref,
                              input_scale=self._s / float(np.mean(self._s)))
        self._band = self.mpc.tightened_band  # fixed for the engine: read by the taps each step

    def _tap_effect(self, oltc: str | None, step: int) -> np.ndarray | None:
        """Voltage change of the controlled nodes for one ``step`` of ``oltc`` (p.u.; None at
        an end stop), at the last linearisation: the two power flows per OLTC it takes are run
        only when a coordinator is about to command a step, not at every refresh."""
        key = (oltc, step)
        eff = self._st.tap_effect
        if key not in eff:
            ups, downs = self._relin.tap_effects()
            name = oltc if oltc is not None else next(iter(getattr(self.network, "oltc_names",
                                                                     ())), None)
            dv = (ups if step > 0 else downs).get(name) if name is not None else None
            eff[key] = None if dv is None else dv[self._rows]
        return eff[key]

    def _offset(self, t: float) -> np.ndarray | None:
        """Predicted effect of the commanded, not yet executed tap steps (every OLTC's)."""
        if self.mpc is None:
            return None
        total = None
        for c in self._taps:
            if c.pending is None:
                continue
            t_c, step = c.pending
            dv = self._tap_effect(c.oltc, step)
            if dv is None:
                continue
            t_exec = t_c + c.config.operating_time_s
            after = (t + self.mpc.times * self.sampling_time_s) >= t_exec - 1e-9
            part = after[:, None] * dv[None, :]
            total = part if total is None else total + part
        return total

    # ------------------------------------------------------------------ Controller protocol
    def voltage_references(self) -> Mapping[str, float]:
        """The voltage references in use (p.u.; the middle of the tightened band by default)."""
        if self.mpc is None:
            return dict(self._v_ref_map or {})
        return dict(zip(self._nodes, map(float, self.mpc.v_ref), strict=True))

    def set_references(self, v_ref: Mapping[str, float] | None = None) -> None:
        """New OPF voltage references (p.u.) of (at least) the controlled nodes.

        Parameters
        ----------
        v_ref : mapping of str to float, optional
            Voltage references (p.u.) of (at least) the controlled nodes; None: no change.
        """
        if v_ref is None:
            return
        missing = [n for n in self._nodes if n not in v_ref]
        if missing:
            raise ValueError(f"v_ref has no value for {missing}")
        self._v_ref_map = dict(v_ref)
        if self.mpc is not None:
            self.mpc.set_references(np.array([float(v_ref[n]) for n in self._nodes]))

    def initialise(self, m0: Measurement) -> Setpoints:
        """Linearise at ``m0`` and start from its DG reactive powers (a steady state).

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        self._st = _State()
        self.counters = StepCounters()
        self.mpc = None
        self._refresh_s = 0.0
        self._relin.reset()
        p, q = self._point.dg_powers(m0)
        self._linearise(m0, p, q)
        if self._fixed_model is not None:
            self._new_engine(self._fixed_model)
        if self.mpc is None:
            raise RuntimeError("no model: neither a linearisation nor a given model")
        self.mpc.initialise(q[self._manip_cols] / self._s)
        for c in self._taps:
            c.reset(m0)
        return Setpoints()

    def step(self, m: Measurement) -> ControlAction:
        """One control step at ``m.t_s`` (see the module docstring).

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.

        Raises
        ------
        ValueError
            On a non-finite measurement (a supervisor decides what to do).
        """
        if self.mpc is None:
            raise RuntimeError("initialise() must be called before step()")
        st = self._st
        fast = self._read_fast(m)
        if fast is None:  # the checked path: missing or bad values raise here
            y = self._point.voltages(m)
            p, q = self._point.dg_powers(m)
            due = self._relin.due(m.t_s, p, q, measured_taps(m))
            pm = p[self._manip_cols]
            lo, hi = q_bounds_pu(pm, self._s, self.limits)
        else:
            y, p, q, pm, lo, hi, moved = fast
            due = moved or self._relin.due_apart_from_powers(m.t_s, measured_taps(m))
        if due:
            t0 = time.perf_counter()
            self._linearise(m, p, q)
            self._refresh_s += time.perf_counter() - t0
        if self.config.operating_band == "step_reserve":
            self.mpc.set_step_reserve(self._dv_dp, self._s_all, p, self._load_reserve)
        for c in self._taps:  # a step the measurement already shows is no longer ahead
            c.refresh(m)
        res = self.mpc.step(y, lo, hi, self._offset(m.t_s))
        st.last = res
        tap = 0
        taps: dict[str, int] = {}
        if self._taps:
            y_min, y_max = self._band
            for c in self._taps:
                up, down = self._effects[c.oltc]
                step = c.step(m, y_end=res.y_pred[-1], y_min=y_min, y_max=y_max,
                              eps_lo_late=res.eps_lo_late, eps_hi_late=res.eps_hi_late,
                              dv_up=up, dv_down=down)
                self.counters.tap_commands += step != 0
                if c.oltc is None:
                    tap = step
                elif step:
                    taps[c.oltc] = step
            vetoed = float(sum(c.n_vetoed for c in self._taps))
            if vetoed != self.counters.extra.get("taps_vetoed"):
                self.counters.extra["taps_vetoed"] = vetoed
        pf_ref, q_ref = dg_commands(self._manip, res.u, pm, self._s)
        self.counters.fallbacks = self.mpc.n_fallbacks
        return ControlAction(
            setpoints=Setpoints(pf_ref=pf_ref, q_ref_mvar=q_ref, tap_step=tap, tap_steps=taps),
            # max of the list: a third of a numpy reduction's call cost on ny values
            eps1=max(res.eps_lo.tolist()), eps2=max(res.eps_hi.tolist()),
            qp_status=1.0 if res.fallback else 0.0, qp_time_s=res.solve_time_s)
