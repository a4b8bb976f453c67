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
from typing import Any, Literal, Protocol

import numpy as np
import pandas as pd

from mvmpc.control.base import ControlAction, Controller
from mvmpc.control.mpc import MPCConfig
from mvmpc.control.mpc_controller import MPCController
from mvmpc.control.oltc import OLTCConfig
from mvmpc.control.opf import OPFResult, opf_references
from mvmpc.identification.model import ImpulseResponseModel
from mvmpc.network import benchmark_net, control_setup
from mvmpc.network.control_setup import ControlSetup
from mvmpc.plant import Plant, PlantConfig, SimulationError
from mvmpc.plant.events import Event
from mvmpc.plant.quasi_static import QuasiStaticPlant
from mvmpc.scenarios.recorder import TimeSeriesRecorder
from mvmpc.signals import Measurement, Setpoints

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
    net : pandapowerNet, optional
        The network to simulate; default ``benchmark_net(hour)`` (``hour`` is then only a label).
        Not compared or shown in the repr.
    plant_kind : {"rms", "quasi_static"}
        :class:`~mvmpc.plant.Plant` (RMS dynamics) or
        :class:`~mvmpc.plant.quasi_static.QuasiStaticPlant` (day-long studies).
    buses : tuple of str, optional
        Buses whose voltages are measured and recorded; default the benchmark's MV buses N01-N32
        when the net has them, else every bus of the net.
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
    net: Any = field(default=None, compare=False, repr=False)
    plant_kind: Literal["rms", "quasi_static"] = "rms"
    buses: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.plant_kind not in ("rms", "quasi_static"):
            raise ValueError(
                f"ClosedLoopSpec.plant_kind must be 'rms' or 'quasi_static', "
                f"got {self.plant_kind!r}"
            )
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
        ``eps2``, ``qp_status``, ``qp_time_s``, ``step_time_s``, ``losses_mw`` (line and transformer
        losses, MW), ``v_ref:<node>``).
    references : OPFResult or None
        The OPF references the controller tracks (None for controllers without them).
    status : str
        ``"ok"`` or ``"failed"``; ``error`` holds the message of a failure.
    wall_s : float
    n_fallbacks : int
        MPC steps whose QP result was not used.
    tap_operations, taps_refused, taps_stuck : int
        Tap changes made, tap commands refused (end stop, pending, stuck) and refused while the
        OLTC was stuck.
    plant_wall_s : float
        Part of ``wall_s`` spent integrating the plant (its ``advance``); the rest is set-up,
        controller, measuring and recording.
    """

    spec: ClosedLoopSpec
    frame: pd.DataFrame
    references: OPFResult | None
    status: str
    error: str
    wall_s: float
    n_fallbacks: int
    tap_operations: int
    taps_refused: int = 0
    taps_stuck: int = 0
    plant_wall_s: float = math.nan


def run_closed_loop(
    spec: ClosedLoopSpec,
    model: ImpulseResponseModel,
    setup: ControlSetup | None = None,
    *,
    references: OPFResult | None = None,
    on_step: Callable[[float], None] | None = None,
) -> ClosedLoopResult:
    """Run ``spec`` on the benchmark plant with the paper's MPC layer built from ``model``.

    Parameters
    ----------
    spec : ClosedLoopSpec
        Its ``mpc``, ``oltc`` and ``oltc_logic`` configure the :class:`MPCController`.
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
    refs = references or opf_references(
        spec.net if spec.net is not None else benchmark_net(spec.hour), setup)
    controller = paper_controller(spec, model, setup, refs)
    return run_controller(spec, controller, setup, references=refs, on_step=on_step)


def paper_controller(spec: ClosedLoopSpec, model: ImpulseResponseModel, setup: ControlSetup,
                     references: OPFResult) -> MPCController:
    """The paper's MPC layer of :func:`run_closed_loop`: ``spec``'s MPC set-up and OLTC logic
    (if ``spec.oltc_logic``) on ``model``, tracking ``references``."""
    return MPCController(
        model, setup, references.v_ref_pu, references.pf_ref, mpc=spec.mpc,
        oltc=spec.oltc if spec.oltc_logic else None,
    )


class LoopHooks(Protocol):
    """What can sit between the plant and the controller in :func:`run_controller`.

    The default (no hooks) is a perfect channel. :mod:`mvmpc.scenarios.faults` uses hooks to
    corrupt measurements and drop setpoints, and records its own columns.
    """

    #: Names of the extra columns recorded at control instants (NaN in between).
    columns: tuple[str, ...]
    #: Exceptions that end the run as ``"failed"`` besides :class:`SimulationError`.
    failures: tuple[type[BaseException], ...]

    def start(self, m0: Measurement, controller: Controller) -> None:
        """Called once with the first (true) measurement, after the controller's initialise."""
        ...

    def observe(self, m: Measurement, controller: Controller) -> Measurement:
        """What the controller sees of the true measurement ``m``."""
        ...

    def send(self, act: ControlAction, m: Measurement) -> Setpoints:
        """What reaches the plant of the controller's action (``m`` is the true measurement)."""
        ...

    def values(self, t_s: float, controller: Controller) -> Sequence[float]:
        """Values of :attr:`columns` at the control instant ``t_s``."""
        ...


def run_controller(
    spec: ClosedLoopSpec,
    controller: Controller,
    setup: ControlSetup | None = None,
    *,
    references: OPFResult | None = None,
    on_step: Callable[[float], None] | None = None,
    hooks: LoopHooks | None = None,
    drive: Callable[[Any, float], None] | None = None,
) -> ClosedLoopResult:
    """Run ``spec`` on its plant with any :class:`~mvmpc.control.base.Controller`.

    The controller is called every ``controller.sampling_time_s``; its setpoints are held in
    between. Only ``spec.hour``, ``duration_s``, ``events``, ``plant``, ``record_s``,
    ``initial_pf``, ``net``, ``plant_kind`` and ``buses`` are used here (the MPC fields are the
    MPC controller's business). ``hooks`` (see :class:`LoopHooks`) may stand between the plant and
    the controller. ``drive(plant, t_s)``, if given, is called at every control instant before the
    measurement, to move exogenous inputs (load and DG profiles) that are too dense for events;
    it is the disturbance side and may use any public plant method.
    """
    setup = setup or control_setup()
    w0 = time.perf_counter()
    net = spec.net if spec.net is not None else benchmark_net(spec.hour)
    manip = list(setup.manipulated_dgs)
    plant_cls = Plant if spec.plant_kind == "rms" else QuasiStaticPlant
    plant = plant_cls(net, spec.plant, initial_pf=dict.fromkeys(manip, spec.initial_pf))
    # every DG runs on a power-factor reference (unity for the non-manipulated ones, as in the net)
    plant.apply(Setpoints(pf_ref={d: 1.0 for d in plant.dg_names if d not in manip}))
    plant.schedule(spec.events)

    if spec.buses is not None:
        unknown = [b for b in spec.buses if b not in plant.bus_names]
        if unknown:
            raise ValueError(f"ClosedLoopSpec.buses: unknown buses {unknown}")
        buses = list(spec.buses)
    else:
        buses = [b for b in MV_BUSES if b in plant.bus_names]
        if len(buses) < len(MV_BUSES):
            buses = list(plant.bus_names)
    v_ref_map = dict(controller.voltage_references())
    extra = ["eps1", "eps2", "qp_status", "qp_time_s", "step_time_s", "losses_mw"]
    extra += [f"v_ref:{n}" for n in setup.controlled_nodes]
    n_base = len(extra)
    extra += list(hooks.columns) if hooks is not None else []
    rec = TimeSeriesRecorder(buses, plant.dg_names, extra, oltcs=tap_columns(plant))
    ch = np.full(len(extra), np.nan)
    ch[6:n_base] = [v_ref_map.get(n, np.nan) for n in setup.controlled_nodes]
    ch_between = ch.copy()  # controller channels are NaN between control instants
    failures: tuple[type[BaseException], ...] = (SimulationError,)
    if hooks is not None:
        failures += tuple(hooks.failures)

    m0 = plant.measure(buses)
    plant.apply(controller.initialise(m0))
    if hooks is not None:
        hooks.start(m0, controller)
    T = float(controller.sampling_time_s)
    n_ctrl = math.floor(spec.duration_s / T + 1e-9)
    sub = max(1, round(T / spec.record_s))
    status, error = "ok", ""
    try:
        for k in range(n_ctrl + 1):
            t_k = k * T
            if drive is not None:
                drive(plant, t_k)
            m = plant.measure(buses)
            seen = m if hooks is None else hooks.observe(m, controller)
            ts = time.perf_counter()
            act = controller.step(seen)
            step_time = time.perf_counter() - ts
            ch[0], ch[1], ch[2], ch[3], ch[4] = (act.eps1, act.eps2, act.qp_status,
                                                 act.qp_time_s, step_time)
            if hooks is None:
                plant.apply(act.setpoints)
            else:
                plant.apply(hooks.send(act, m))
                ch[n_base:] = hooks.values(t_k, controller)
            ch[5] = plant.losses_mw()
            rec.add(m, _pf_refs(plant), ch)
            if k == n_ctrl:
                break
            for j in range(1, sub):
                plant.advance(t_k + j * spec.record_s)
                ch_between[5] = plant.losses_mw()
                rec.add(plant.measure(buses), _pf_refs(plant), ch_between)
            plant.advance(t_k + T)
            if on_step is not None:
                on_step(t_k + T)
    except failures as exc:
        status = "failed"
        error = str(exc) if isinstance(exc, SimulationError) else f"{type(exc).__name__}: {exc}"
    counters = getattr(controller, "counters", None)
    return ClosedLoopResult(
        spec=spec, frame=rec.to_frame(), references=references, status=status, error=error,
        wall_s=time.perf_counter() - w0,
        n_fallbacks=int(getattr(counters, "fallbacks", 0)),
        tap_operations=plant.tap_operations,
        taps_refused=plant.stats.taps_refused,
        taps_stuck=plant.stats.taps_stuck,
        plant_wall_s=float(plant.stats.wall_s),
    )


def tap_columns(plant: Plant | QuasiStaticPlant) -> tuple[str, ...]:
    """The OLTCs recorded one column each: every one on a net with several, none otherwise
    (``tap_pos`` is the only one's)."""
    names = tuple(getattr(plant, "oltc_names", ()))
    return names if len(names) > 1 else ()


def _pf_refs(plant: Plant | QuasiStaticPlant) -> np.ndarray:
    """The pf reference each DG runs on now (NaN for DGs on a Q reference)."""
    return plant.pf_references()
