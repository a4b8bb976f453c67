"""The paper's intermediate layer as a controller: OPF references, the impulse-response MPC and the
slack-driven OLTC logic, fed by measurements only."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mvmpc.control.base import ControlAction, StepCounters
from mvmpc.control.mpc import ImpulseResponseMPC, MPCConfig, MPCStepResult
from mvmpc.control.oltc import OLTCConfig, SlackOLTCLogic
from mvmpc.network.control_setup import ControlSetup
from mvmpc.signals import Measurement, Setpoints


def disturbance_channels(names: Sequence[str]) -> list[tuple[str, str]]:
    """Parse model disturbance names ``p_mw:<DG>`` / ``q_mvar:<DG>`` into (kind, DG) pairs."""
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
    oltc : OLTCConfig or None
        The slack-driven OLTC logic's settings; None disables the logic.
    name : str
    """

    def __init__(
        self,
        model: Any,
        setup: ControlSetup,
        v_ref: Mapping[str, float],
        pf_ref: Mapping[str, float],
        *,
        mpc: MPCConfig | None = None,
        oltc: OLTCConfig | None = None,
        name: str = "mpc",
    ) -> None:
        check = getattr(model, "check_compatible", None)
        if check is not None:
            check(output_names=setup.controlled_nodes,
                  input_names=tuple(f"pf_ref:{d}" for d in setup.manipulated_dgs),
                  sampling_time_s=setup.sampling_time_s)
        self.name = name
        self.setup = setup
        self.sampling_time_s = float(setup.sampling_time_s)
        self._nodes = tuple(setup.controlled_nodes)
        self._manip = tuple(setup.manipulated_dgs)
        self._v_ref = np.array([v_ref[n] for n in self._nodes], dtype=float)
        self._pf_ref = np.array([pf_ref[d] for d in self._manip], dtype=float)
        self.mpc = ImpulseResponseMPC.from_model(model, mpc, v_ref=self._v_ref,
                                                 pf_ref=self._pf_ref)
        self._d_index = disturbance_channels(model.disturbance_names)
        self._oltc_cfg = oltc
        self.logic = SlackOLTCLogic(oltc) if oltc is not None else None
        self.counters = StepCounters()
        self.last: MPCStepResult | None = None

    def voltage_references(self) -> Mapping[str, float]:
        """OPF voltage references of the controlled nodes (p.u.)."""
        return dict(zip(self._nodes, map(float, self._v_ref), strict=True))

    def _d(self, m: Measurement) -> np.ndarray:
        pos = {d: i for i, d in enumerate(m.dg_names)}
        return np.array([(m.p_mw if kind == "p_mw" else m.q_mvar)[pos[dg]]
                         for kind, dg in self._d_index])

    def initialise(self, m0: Measurement) -> Setpoints:
        """Fill the MPC's past with the initial steady state (measured pf of manipulated DGs)."""
        p, q = m0.dg(self._manip)
        s = np.hypot(p, q)
        pf0 = np.where(s > 1e-9, np.abs(p) / np.where(s > 0, s, 1.0), 1.0)
        pf0 = np.clip(pf0, self.mpc.config.pf_min, self.mpc.config.pf_max)
        self.mpc.initialise(u0=pf0 - self._pf_ref, d0=self._d(m0))
        if self.logic is not None:
            self.logic.reset()
        self.counters = StepCounters()
        return Setpoints()

    def step(self, m: Measurement) -> ControlAction:
        """Measure, solve the QP, apply u(k) as power-factor references (and a tap command)."""
        res = self.mpc.step(m.vm(self._nodes) - self._v_ref, self._d(m))
        self.last = res
        tap = 0
        if self.logic is not None:
            tap = int(self.logic.step(m.t_s, res.eps1, res.eps2, m.tap_pos))
            self.counters.tap_commands += tap != 0
        self.counters.fallbacks = self.mpc.n_fallbacks
        sp = Setpoints(pf_ref=dict(zip(self._manip, map(float, res.pf), strict=True)),
                       tap_step=tap)
        return ControlAction(setpoints=sp, eps1=res.eps1, eps2=res.eps2,
                             qp_status=1.0 if res.fallback else 0.0, qp_time_s=res.solve_time_s)
