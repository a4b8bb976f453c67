"""The closed loop of the paper: OPF references, the impulse-response MPC every T, the slack-driven
OLTC logic and the plant's local AVRs.

The controller side sees only :class:`mvmpc.signals.Measurement` objects and the identified model;
the plant is driven only through ``measure``, ``apply`` and ``advance``.

Timing: at every control instant ``t_k = k T`` the controller measures, solves its QP and sends the
new power-factor references (and possibly a tap command); the plant holds them (zero-order hold)
while it integrates to ``t_{k+1}``. Everything is recorded every ``record_s`` seconds; the MPC
channels (``eps1``, ``eps2``, ``qp_status``, ``qp_time_s``, ``step_time_s``) are NaN between
control instants.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from mvmpc.control.mpc import ImpulseResponseMPC, MPCConfig
from mvmpc.control.oltc import OLTCConfig, SlackOLTCLogic
from mvmpc.control.opf import OPFResult, opf_references
from mvmpc.identification.model import ImpulseResponseModel
from mvmpc.network import benchmark_net, control_setup
from mvmpc.network.control_setup import ControlSetup
from mvmpc.plant import Plant, PlantConfig, SimulationError
from mvmpc.plant.events import Event
from mvmpc.scenarios.recorder import TimeSeriesRecorder
from mvmpc.signals import Setpoints

MV_BUSES = tuple(f"N{i:02d}" for i in range(1, 33))


@dataclass(frozen=True)
class ClosedLoopSpec:
    """One closed-loop run.

    Attributes
    ----------
    name : str
        Run label (used for file names).
    hour : {"1am", "7am", "1pm", "7pm"}
        Operating point of the plant (and of the OPF references).
    duration_s : float
    events : tuple of Event
        Disturbances applied to the plant.
    oltc_logic : bool
        Whether the slack-driven OLTC logic may move the tap.
    mpc : MPCConfig
    oltc : OLTCConfig
    plant : PlantConfig
    record_s : float
        Recording interval (s), at most the controller's sampling time.
    initial_pf : float
        Power factor of the manipulated DGs at t = 0 (the paper starts from the nominal condition:
        unity).
    """

    name: str
    hour: str
    duration_s: float
    events: tuple[Event, ...] = ()
    oltc_logic: bool = False
    mpc: MPCConfig = field(default_factory=MPCConfig)
    oltc: OLTCConfig = field(default_factory=OLTCConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    record_s: float = 1.0
    initial_pf: float = 1.0

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise ValueError(f"ClosedLoopSpec.duration_s must be > 0, got {self.duration_s}")
        if not 0 < self.record_s:
            raise ValueError("ClosedLoopSpec.record_s must be > 0")
        if not 0 < self.initial_pf <= 1:
            raise ValueError("ClosedLoopSpec.initial_pf must be in (0, 1]")


@dataclass(frozen=True)
class ClosedLoopResult:
    """What a closed-loop run produced.

    Attributes
    ----------
    spec : ClosedLoopSpec
    frame : DataFrame
        The recorded time series (:mod:`mvmpc.scenarios.recorder` columns plus ``eps1``,
        ``eps2``, ``qp_status``, ``qp_time_s``, ``step_time_s``, ``v_ref:<node>``).
    references : OPFResult
    status : str
        ``"ok"`` or ``"failed"``; ``error`` holds the message of a failure.
    wall_s : float
    n_fallbacks : int
        MPC steps whose QP result was not used.
    """

    spec: ClosedLoopSpec
    frame: pd.DataFrame
    references: OPFResult
    status: str
    error: str
    wall_s: float
    n_fallbacks: int
    tap_operations: int


def _channel_dgs(names: Sequence[str], prefix: str) -> list[str]:
    out = []
    for n in names:
        if not n.startswith(prefix):
            raise ValueError(f"model channel {n!r} does not start with {prefix!r}")
        out.append(n[len(prefix):])
    return out


def run_closed_loop(
    spec: ClosedLoopSpec,
    model: ImpulseResponseModel,
    setup: ControlSetup | None = None,
    *,
    references: OPFResult | None = None,
    on_step: Callable[[float], None] | None = None,
) -> ClosedLoopResult:
    """Run ``spec`` on the benchmark plant with the MPC built from ``model``.

    Parameters
    ----------
    spec : ClosedLoopSpec
    model : ImpulseResponseModel
        Outputs = controlled nodes, inputs ``pf_ref:<DG>``, disturbances ``p_mw:<DG>`` /
        ``q_mvar:<DG>``; checked against ``setup`` and its sampling time.
    setup : ControlSetup, optional
        Default: the paper's.
    references : OPFResult, optional
        Voltage and power-factor references; default: :func:`opf_references` on the plant's
        network at ``spec.hour`` at t = 0.
    on_step : callable, optional
        Called with the simulated time after every control step (progress bars).

    Returns
    -------
    ClosedLoopResult
        A failing simulation does not raise: ``status == "failed"`` and the frame holds what was
        recorded up to the failure.
    """
    setup = setup or control_setup()
    model.check_compatible(
        output_names=setup.controlled_nodes,
        input_names=tuple(f"pf_ref:{d}" for d in setup.manipulated_dgs),
        sampling_time_s=setup.sampling_time_s,
    )
    w0 = time.perf_counter()
    net = benchmark_net(spec.hour)
    refs = references or opf_references(net, setup)
    manip = list(setup.manipulated_dgs)
    plant = Plant(net, spec.plant, initial_pf=dict.fromkeys(manip, spec.initial_pf))
    # every DG runs on a power-factor reference (unity for the non-manipulated ones, as in the net)
    plant.apply(Setpoints(pf_ref={d: 1.0 for d in plant.dg_names if d not in manip}))
    plant.schedule(spec.events)

    v_ref = np.array([refs.v_ref_pu[n] for n in setup.controlled_nodes])
    pf_ref = np.array([refs.pf_ref[d] for d in manip])
    mpc = ImpulseResponseMPC.from_model(model, spec.mpc, v_ref=v_ref, pf_ref=pf_ref)
    d_dgs = _disturbance_index(model.disturbance_names)
    logic = SlackOLTCLogic(spec.oltc) if spec.oltc_logic else None

    buses = [b for b in MV_BUSES if b in plant.bus_names]
    extra = ["eps1", "eps2", "qp_status", "qp_time_s", "step_time_s"]
    extra += [f"v_ref:{n}" for n in setup.controlled_nodes]
    rec = TimeSeriesRecorder(buses, plant.dg_names, extra)
    ctrl_idx = [buses.index(n) for n in setup.controlled_nodes]
    dg_pos = {d: i for i, d in enumerate(plant.dg_names)}
    manip_pos = [dg_pos[d] for d in manip]
    pf_now = np.ones(len(plant.dg_names))
    pf_now[manip_pos] = spec.initial_pf

    m0 = plant.measure(buses)
    mpc.initialise(u0=pf_now[manip_pos] - pf_ref, d0=_d_vector(m0, d_dgs, dg_pos))
    T = setup.sampling_time_s
    n_ctrl = math.floor(spec.duration_s / T + 1e-9)
    sub = max(1, round(T / spec.record_s))
    ch = np.full(len(extra), np.nan)
    ch[5:] = v_ref
    ch_between = ch.copy()  # MPC channels are NaN between control instants
    status, error = "ok", ""
    try:
        for k in range(n_ctrl + 1):
            t_k = k * T
            m = plant.measure(buses)
            ts = time.perf_counter()
            res = mpc.step(m.vm_pu[ctrl_idx] - v_ref, _d_vector(m, d_dgs, dg_pos))
            tap_step = logic.step(t_k, res.eps1, res.eps2, m.tap_pos) if logic else 0
            step_time = time.perf_counter() - ts
            ch[0], ch[1] = res.eps1, res.eps2
            ch[2] = 0.0 if not res.fallback else 1.0
            ch[3], ch[4] = res.solve_time_s, step_time
            pf_now[manip_pos] = res.pf
            rec.add(m, pf_now, ch)
            if k == n_ctrl:
                break
            plant.apply(Setpoints(pf_ref=dict(zip(manip, map(float, res.pf), strict=True)),
                                  tap_step=int(tap_step)))
            for j in range(1, sub):
                plant.advance(t_k + j * spec.record_s)
                rec.add(plant.measure(buses), pf_now, ch_between)
            plant.advance(t_k + T)
            if on_step is not None:
                on_step(t_k + T)
    except SimulationError as exc:
        status, error = "failed", str(exc)
    return ClosedLoopResult(
        spec=spec, frame=rec.to_frame(), references=refs, status=status, error=error,
        wall_s=time.perf_counter() - w0, n_fallbacks=mpc.n_fallbacks,
        tap_operations=plant.tap_operations,
    )


def _disturbance_index(names: Sequence[str]) -> list[tuple[str, str]]:
    out = []
    for n in names:
        kind, _, dg = n.partition(":")
        if kind not in ("p_mw", "q_mvar") or not dg:
            raise ValueError(f"unsupported disturbance channel {n!r} (need p_mw:<DG>/q_mvar:<DG>)")
        out.append((kind, dg))
    return out


def _d_vector(m, d_index, dg_pos) -> np.ndarray:
    return np.array(
        [(m.p_mw if kind == "p_mw" else m.q_mvar)[dg_pos[dg]] for kind, dg in d_index]
    )
