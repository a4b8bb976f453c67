"""Closed-loop runs with faults between the plant and the controller, and their KPIs.

A :class:`FaultSchedule` lists time windows of

* measurement faults of controlled voltages (:class:`MeasurementFault`): ``"nan"`` (missing),
  ``"frozen"`` (the value of the window's first sample repeated), ``"out_of_range"`` (a value
  outside the physical range, ``value_pu``), ``"all_lost"`` (every voltage, P and Q NaN);
* communication losses to DGs (:class:`CommsLoss`): the DG's entries of the controller's
  setpoints are dropped, so the DG keeps its last reference; after ``dg_timeout_s`` (default
  30 s) without a reference the DG switches to its own local law (default cos φ(P) of
  :class:`~mvmpc.control.local_laws.CosPhiP`, evaluated on the DG's true local P) until the
  link returns; the controller is told at once (``set_dg_available``, if it has one: a lost
  link is seen from the missing acknowledgements);
* forced QP failures at given MPC steps (:func:`force_solver_failures`).

Plant-side faults (DG trip / reconnection, OLTC stuck / freed, end stop) are ordinary plant
events in ``ClosedLoopSpec.events`` (:class:`~mvmpc.plant.events.DGTrip`,
:class:`~mvmpc.plant.events.TapStuck`, ...).

:func:`run_with_faults` is :func:`mvmpc.scenarios.closed_loop.run_controller` with the
:class:`FaultyChannel` in both directions; it records the true plant plus the columns
``fault:<node>`` (1 where the channel corrupted the node's voltage), ``flag:<node>`` (the
supervisor's guard flag, NaN without a supervisor), ``mode`` (supervisor mode),
``comms_lost:<DG>`` and ``dg_local:<DG>`` (1 while the DG runs its own law), at control instants.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.control.base import ControlAction, Controller
from mvmpc.control.local_laws import CosPhiP
from mvmpc.control.opf import OPFResult
from mvmpc.control.qp import QPResult
from mvmpc.network import benchmark_net, control_setup
from mvmpc.network.control_setup import ControlSetup
from mvmpc.scenarios.closed_loop import ClosedLoopSpec, run_controller
from mvmpc.signals import Measurement, Setpoints

__all__ = [
    "MEASUREMENT_FAULTS",
    "CommsLoss",
    "FaultRunResult",
    "FaultSchedule",
    "FaultyChannel",
    "MeasurementFault",
    "band_excess",
    "force_solver_failures",
    "run_with_faults",
]

MEASUREMENT_FAULTS = ("nan", "frozen", "out_of_range", "all_lost")


def _window(t: float, t0: float, t1: float) -> bool:
    return t0 - 1e-9 <= t < t1 - 1e-9


@dataclass(frozen=True)
class MeasurementFault:
    """A measurement fault on ``nodes`` for ``t_start_s <= t < t_end_s`` (see module docs).

    Attributes
    ----------
    kind : str
        ``"nan"``, ``"frozen"``, ``"out_of_range"`` or ``"all_lost"`` (module docstring).
    t_start_s, t_end_s : float
        The window ``t_start_s <= t < t_end_s`` (s).
    nodes : tuple of str
        Affected controlled nodes.
    value_pu : float, default 2.0
        The reported voltage (p.u.) of an ``"out_of_range"`` fault.
    """

    kind: str
    t_start_s: float
    t_end_s: float
    nodes: tuple[str, ...] = ()
    value_pu: float = 2.0

    def __post_init__(self) -> None:
        if self.kind not in MEASUREMENT_FAULTS:
            raise ValueError(f"kind must be one of {MEASUREMENT_FAULTS}, got {self.kind!r}")
        if not self.t_start_s < self.t_end_s:
            raise ValueError("MeasurementFault needs t_start_s < t_end_s")
        if self.kind != "all_lost" and not self.nodes:
            raise ValueError(f"a {self.kind!r} fault needs nodes")


@dataclass(frozen=True)
class CommsLoss:
    """The link to ``dg`` is down for ``t_start_s <= t < t_end_s``.

    Attributes
    ----------
    dg : str
        The DG whose link is down.
    t_start_s, t_end_s : float
        The window ``t_start_s <= t < t_end_s`` (s).
    """

    dg: str
    t_start_s: float
    t_end_s: float

    def __post_init__(self) -> None:
        if not self.t_start_s < self.t_end_s:
            raise ValueError("CommsLoss needs t_start_s < t_end_s")


@dataclass(frozen=True)
class FaultSchedule:
    """The faults of a run (see the module docstring).

    Attributes
    ----------
    measurement : tuple of MeasurementFault
        Measurement faults.
    comms : tuple of CommsLoss
        Communication losses.
    dg_timeout_s : float, default 30.0
        Time (s, >= 0) without a reference after which a DG switches to its own local law.
    """

    measurement: tuple[MeasurementFault, ...] = ()
    comms: tuple[CommsLoss, ...] = ()
    dg_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        if not self.dg_timeout_s >= 0:
            raise ValueError("FaultSchedule.dg_timeout_s must be >= 0")


class FaultyChannel:
    """The communication between plant and controller, with the faults of ``schedule``.

    Parameters
    ----------
    schedule : FaultSchedule
    dg_local_law : Controller, optional
        The DGs' own law after ``dg_timeout_s`` without a reference (stepped on the true
        measurement, its pf / Q of the DG used).  None: the DG keeps its last reference.
    """

    def __init__(self, schedule: FaultSchedule, dg_local_law: Controller | None = None) -> None:
        self.schedule = schedule
        self.law = dg_local_law
        self._frozen: dict[tuple[int, str], float] = {}

    def corrupted(self, t_s: float, nodes: Sequence[str]) -> np.ndarray:
        """1.0 where the channel corrupts the voltage of ``nodes`` at ``t_s``, else 0.0.

        Parameters
        ----------
        t_s : float
            Time (s).
        nodes : sequence of str
            Bus names.
        """
        out = np.zeros(len(nodes))
        for f in self.schedule.measurement:
            if _window(t_s, f.t_start_s, f.t_end_s):
                for i, n in enumerate(nodes):
                    if f.kind == "all_lost" or n in f.nodes:
                        out[i] = 1.0
        return out

    def measure(self, m: Measurement) -> Measurement:
        """What the controller receives of the true measurement ``m``.

        Parameters
        ----------
        m : Measurement
            The plant's true measurement (voltages p.u., P MW, Q Mvar with + injected).
        """
        vm = np.array(m.vm_pu, dtype=float)
        p, q = m.p_mw, m.q_mvar
        pos = {b: i for i, b in enumerate(m.bus_names)}
        for j, f in enumerate(self.schedule.measurement):
            if not _window(m.t_s, f.t_start_s, f.t_end_s):
                continue
            if f.kind == "all_lost":
                vm[:] = np.nan
                p, q = np.full_like(p, np.nan), np.full_like(q, np.nan)
                continue
            for n in f.nodes:
                i = pos[n]
                if f.kind == "nan":
                    vm[i] = np.nan
                elif f.kind == "out_of_range":
                    vm[i] = f.value_pu
                else:  # frozen at the window's first sample
                    vm[i] = self._frozen.setdefault((j, n), float(m.vm_pu[i]))
        return replace(m, vm_pu=vm, p_mw=p, q_mvar=q)

    def lost_since(self, dg: str, t_s: float) -> float | None:
        """Start of the comms loss to ``dg`` in force at ``t_s`` (None if the link is up).

        Parameters
        ----------
        dg : str
            DG name.
        t_s : float
            Time (s).
        """
        for c in self.schedule.comms:
            if c.dg == dg and _window(t_s, c.t_start_s, c.t_end_s):
                return c.t_start_s
        return None

    def send(self, sp: Setpoints, m_true: Measurement) -> tuple[Setpoints, set[str]]:
        """The setpoints that reach the plant, and the DGs now on their own law.

        Parameters
        ----------
        sp : Setpoints
            The controller's setpoints.
        m_true : Measurement
            The plant's true measurement now (its time and DG powers).
        """
        t = m_true.t_s
        lost = {d for d in m_true.dg_names if self.lost_since(d, t) is not None}
        pf = {d: v for d, v in sp.pf_ref.items() if d not in lost}
        q = {d: v for d, v in sp.q_ref_mvar.items() if d not in lost}
        p = {d: v for d, v in sp.p_ref_mw.items() if d not in lost}
        local: set[str] = set()
        if self.law is not None:
            act = self.law.step(m_true)  # stepped every time: a local law sees its own P
            for d in lost:
                t0 = self.lost_since(d, t)
                if t0 is not None and t - t0 >= self.schedule.dg_timeout_s - 1e-9:
                    if d in act.setpoints.pf_ref:
                        pf[d] = act.setpoints.pf_ref[d]
                        local.add(d)
                    elif d in act.setpoints.q_ref_mvar:
                        q[d] = act.setpoints.q_ref_mvar[d]
                        local.add(d)
        return Setpoints(pf_ref=pf, q_ref_mvar=q, p_ref_mw=p, tap_step=sp.tap_step), local


def force_solver_failures(controller: Any, steps: Iterable[int]) -> list[int]:
    """Make the MPC's QP solve fail (a DAQP-like failure, exit flag -99) at the given solve
    calls (0-based, counted from now over the controller's life); returns the list of the
    calls that were failed (filled during the run).  ``controller`` is an MPCController or a
    supervisor wrapping one (``.inner``).

    Parameters
    ----------
    controller : MPCController or supervisor
        The controller (a supervisor's ``.inner`` is used).
    steps : iterable of int
        The QP solve calls to fail (0-based, counted from now).
    """
    ctrl = getattr(controller, "inner", controller)
    solver = ctrl.mpc._solver
    orig = solver.solve
    targets = set(int(s) for s in steps)
    calls = [0]
    failed: list[int] = []

    def solve() -> QPResult:
        k = calls[0]
        calls[0] += 1
        if k in targets:
            failed.append(k)
            return QPResult(x=None, status="forced_failure", exitflag=-99, iterations=0,
                            solve_time_s=0.0, primal_residual=math.inf, objective=math.nan,
                            message="forced by force_solver_failures")
        return orig()

    solver.solve = solve
    return failed


@dataclass(frozen=True)
class FaultRunResult:
    """A run with faults: the frame (true plant + flag columns), KPIs and status.

    Attributes
    ----------
    spec : ClosedLoopSpec
        The run's specification.
    frame : pandas.DataFrame
        True plant time series plus the fault and flag columns (module docstring).
    kpis : dict of str to float
        KPIs (:func:`run_with_faults`).
    status : str
        The run's status (``"failed"`` after a simulation or controller failure).
    error : str
        The failure's message, empty otherwise.
    wall_s : float
        Wall-clock time of the run (s).
    counters : dict of str to float
        The controller's counters.
    """

    spec: ClosedLoopSpec
    frame: pd.DataFrame
    kpis: dict[str, float]
    status: str
    error: str
    wall_s: float
    counters: dict[str, float] = field(default_factory=dict)


def band_excess(frame: pd.DataFrame, nodes: Sequence[str], v_min: float = 0.9,
                v_max: float = 1.1, t_from_s: float = 0.0) -> np.ndarray:
    """Per sample (t >= t_from_s), the largest excursion (p.u., >= 0) of ``nodes`` out of
    ``[v_min, v_max]``.

    Parameters
    ----------
    frame : pandas.DataFrame
        A run's time series (columns ``t_s``, ``vm_pu:<node>``).
    nodes : sequence of str
        Buses checked.
    v_min, v_max : float
        The band (p.u.), default [0.9, 1.1].
    t_from_s : float, default 0.0
        Only samples with ``t >= t_from_s`` (s).
    """
    df = frame[frame.t_s >= t_from_s]
    v = df[[f"vm_pu:{n}" for n in nodes]].to_numpy()
    return np.maximum(np.maximum(v - v_max, v_min - v), 0.0).max(axis=1)


def _kpis(frame: pd.DataFrame, setup: ControlSetup, record_s: float) -> dict[str, float]:
    ex = band_excess(frame, setup.controlled_nodes, setup.v_min_pu, setup.v_max_pu)
    v = frame[[f"vm_pu:{n}" for n in setup.controlled_nodes]].to_numpy()
    return {
        "max_excess_pu": float(ex.max()) if ex.size else math.nan,
        "time_out_of_band_s": float((ex > 1e-3).sum() * record_s),
        "v_max_pu": float(np.nanmax(v)),
        "v_min_pu": float(np.nanmin(v)),
    }


class _FaultHooks:
    """:class:`~mvmpc.scenarios.closed_loop.LoopHooks` of a :class:`FaultyChannel`."""

    failures = (ValueError,)

    def __init__(self, channel: FaultyChannel, nodes: Sequence[str], dgs: Sequence[str]) -> None:
        self.channel = channel
        self.nodes = list(nodes)
        self.dgs = list(dgs)
        self.columns = tuple(
            [f"fault:{n}" for n in self.nodes] + [f"flag:{n}" for n in self.nodes] + ["mode"]
            + [f"comms_lost:{d}" for d in self.dgs] + [f"dg_local:{d}" for d in self.dgs]
        )
        self.available = dict.fromkeys(self.dgs, True)
        self.local: set[str] = set()

    def start(self, m0: Measurement, controller: Controller) -> None:
        self.channel.law.initialise(m0)

    def observe(self, m: Measurement, controller: Controller) -> Measurement:
        notify = getattr(controller, "set_dg_available", None)
        for d in self.dgs:
            up = self.channel.lost_since(d, m.t_s) is None
            if up != self.available[d]:
                self.available[d] = up
                if notify is not None:
                    notify(d, up)
        return self.channel.measure(m)

    def send(self, act: ControlAction, m: Measurement) -> Setpoints:
        sp, self.local = self.channel.send(act.setpoints, m)
        return sp

    def values(self, t_s: float, controller: Controller) -> list[float]:
        flags = getattr(controller, "last_flags", None)
        out = list(self.channel.corrupted(t_s, self.nodes))
        out += [math.nan] * len(self.nodes) if flags is None else list(flags)
        out.append(getattr(controller, "mode", math.nan))
        out += [0.0 if self.available[d] else 1.0 for d in self.dgs]
        out += [1.0 if d in self.local else 0.0 for d in self.dgs]
        return out


def run_with_faults(
    spec: ClosedLoopSpec,
    controller: Controller,
    faults: FaultSchedule,
    setup: ControlSetup | None = None,
    *,
    references: OPFResult | None = None,
    dg_local_law: Controller | None = None,
    on_step: Callable[[float], None] | None = None,
) -> FaultRunResult:
    """:func:`~mvmpc.scenarios.closed_loop.run_controller` with a :class:`FaultyChannel`.

    Parameters
    ----------
    dg_local_law : Controller, optional
        The DGs' own law after a comms timeout; default cos φ(P) of the manipulated DGs
        (:meth:`CosPhiP.for_net`).
    spec : ClosedLoopSpec
        The closed-loop run (plant, duration, events).
    controller : Controller
        The controller (e.g. a :class:`SupervisedController`).
    faults : FaultSchedule
        The faults of the run.
    setup : ControlSetup, optional
        The control set-up (voltage band, controlled nodes, manipulated DGs).
    references : OPFResult, optional
        The OPF references; default computed as in ``run_controller``.
    on_step : callable, optional
        Called with the time (s) at every control step.

    Returns
    -------
    FaultRunResult
        ``kpis``: ``max_excess_pu`` (largest excursion of a controlled voltage out of the band),
        ``time_out_of_band_s`` (> 1e-3 p.u. out), ``v_max_pu``, ``v_min_pu``, ``n_fallbacks``,
        ``tap_operations``, ``taps_refused``, ``taps_stuck`` and the controller's
        ``counters.extra``.  A simulation failure or a controller's ``ValueError`` (e.g. an
        unsupervised MPC given a NaN) gives ``status == "failed"``.
    """
    setup = setup or control_setup()
    manip = list(setup.manipulated_dgs)
    law = (dg_local_law if dg_local_law is not None
           else CosPhiP.for_net(benchmark_net(spec.hour), dgs=manip))
    hooks = _FaultHooks(FaultyChannel(faults, law), setup.controlled_nodes, manip)
    res = run_controller(spec, controller, setup, references=references, on_step=on_step,
                         hooks=hooks)
    counters = getattr(controller, "counters", None)
    cnt = dict(getattr(counters, "extra", {}) or {})
    kpis = _kpis(res.frame, setup, spec.record_s)
    kpis.update({
        "n_fallbacks": float(getattr(counters, "fallbacks", 0)),
        "tap_operations": float(res.tap_operations),
        "taps_refused": float(res.taps_refused),
        "taps_stuck": float(res.taps_stuck),
    })
    kpis.update(cnt)
    return FaultRunResult(spec=spec, frame=res.frame, kpis=kpis, status=res.status,
                          error=res.error, wall_s=res.wall_s, counters=cnt)
