"""One scenario of a sweep as a task runs it on a worker (:func:`mvmpc.studies.sweep.sweep`).

:class:`SharedInputs` is what every task needs besides its scenario, computed once on the client
and shipped once; :func:`warm_worker` loads a worker before the tasks; :func:`run_scenario` is the
task: the scenario in closed loop (:func:`simulate_scenario`) and its KPI row, never raising for a
run that fails. A task depends on its scenario and the shared inputs only, so its row is the same
whatever the worker or the order.
"""

from __future__ import annotations

import functools
import math
import os
import socket
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from mvmpc.network.control_setup import ControlSetup
from mvmpc.scenarios.sweep_layout import KPI_COLUMNS
from mvmpc.studies.sweep_scenarios import SweepScenario

__all__ = ["SharedInputs", "run_scenario", "simulate_scenario", "warm_worker"]


@dataclass(frozen=True)
class SharedInputs:
    """What every task needs besides its scenario, computed once on the client and shipped once.

    Attributes
    ----------
    setup : ControlSetup
    models : dict
        ``{"pf": model, "q": model}`` (:data:`~mvmpc.studies.sweep_spec.MODEL_KINDS`), only
        those the sweep's strategies need.
    references, q_references : dict
        OPF references per hour (pf mode; Q mode over the capability for ``mpc_q*``).
    factories : mapping, optional
        Strategy factories that replace those of the registry
        (:data:`mvmpc.studies.strategies.REGISTRY`; tests; they must be picklable).
    nets : dict
        A user's net (:mod:`mvmpc.studies.sweep_net`): operating point -> net; empty for the
        benchmark (built per hour in each worker).
    assessed, recorded : tuple of str
        A user's net: the buses the KPIs assess and those the runs record.
    oltc : OLTCInfo or tuple of OLTCInfo, optional
        A user's net: its OLTC(s) (:func:`~mvmpc.studies.strategies.build_context`).
    other_dgs : str
        A user's net: what its DGs outside the manipulated ones do (the configuration's
        ``other_dgs``, :func:`~mvmpc.studies.strategies.with_other_dgs`).
    """

    setup: ControlSetup
    models: dict[str, Any] = field(default_factory=dict)
    references: dict[str, Any] = field(default_factory=dict)
    q_references: dict[str, Any] = field(default_factory=dict)
    factories: Mapping[str, Callable[..., Any]] | None = None
    nets: dict[str, Any] = field(default_factory=dict)
    assessed: tuple[str, ...] = ()
    recorded: tuple[str, ...] | None = None
    oltc: Any = None
    other_dgs: str = "unity"

    def net(self, hour: str) -> Any:
        """The net at operating point ``hour`` (a user's, or the benchmark's).

        Parameters
        ----------
        hour : str
            The operating point.
        """
        return self.nets[hour] if self.nets else _benchmark(hour)


@functools.cache
def _benchmark(hour: str) -> Any:
    """The benchmark net at ``hour``, built once per process (0.5 s each; the plants deep-copy
    it, so sharing it between runs is safe)."""
    from mvmpc.network import benchmark_net

    return benchmark_net(hour)


def warm_worker(hours: Sequence[str], plant_kind: str, net: Any = None) -> float:
    """Import the closed loop, build the benchmark nets of ``hours`` and one plant (loading the
    numba kernels from their cache) in this process; return the wall time (s). Run on every worker
    before the tasks so that the throughput is not charged with each worker's start-up.

    Parameters
    ----------
    hours : sequence of str
        Benchmark hours whose nets are built.
    plant_kind : str
        The plant built (``"rms"`` or ``"quasi_static"``).
    net : pandapowerNet, optional
        A user's net: its plant is built instead (``hours`` then empty).
    """
    w0 = time.perf_counter()
    import mvmpc.scenarios.closed_loop
    import mvmpc.studies.compare_kpis
    import mvmpc.studies.strategies  # noqa: F401
    from mvmpc.plant import Plant
    from mvmpc.plant.quasi_static import QuasiStaticPlant

    for h in hours:
        _benchmark(h)
    if hours or net is not None:
        (Plant if plant_kind == "rms" else QuasiStaticPlant)(
            net if net is not None else _benchmark(hours[0]))
    return time.perf_counter() - w0


def simulate_scenario(sc: SweepScenario, shared: SharedInputs) -> tuple[Any, dict[str, Any]]:
    """Run one scenario in closed loop: its result (time series included) and its KPIs.

    Parameters
    ----------
    sc : SweepScenario
        The scenario.
    shared : SharedInputs
        Nets, models and references shared by the scenarios.

    Returns
    -------
    (ClosedLoopResult, dict)
        The run (:class:`~mvmpc.scenarios.closed_loop.ClosedLoopResult`) and its KPI row
        (:func:`~mvmpc.studies.compare_kpis.kpi_row`).
    """
    from mvmpc.control.local_laws import dg_terminals
    from mvmpc.scenarios.closed_loop import ClosedLoopSpec, run_controller
    from mvmpc.studies.compare_kpis import CommandLog, kpi_row
    from mvmpc.studies.strategies import (
        REGISTRY,
        STUDY_PLANT,
        CompareRun,
        StudyInputs,
        build_context,
        select_strategies,
        with_other_dgs,
    )

    entries = dict(REGISTRY)
    if shared.factories:
        entries.update(select_strategies(shared.factories))
    entry = entries[sc.strategy]
    net = shared.net(sc.hour)
    user = bool(shared.nets)
    _, ratings = dg_terminals(net)
    run = CompareRun(name=f"sample{sc.sample}_{sc.hour}", experiment=0, hour=sc.hour,
                     duration_s=sc.duration_s, events=sc.events)
    inputs = StudyInputs(model=shared.models.get("pf"), q_model=shared.models.get("q"),
                         references=shared.references, q_references=shared.q_references)
    ctx = build_context(entry, run=run, setup=shared.setup, net=net,
                        local_dgs=tuple(shared.setup.manipulated_dgs), inputs=inputs,
                        plant_kind=sc.plant, oltc=shared.oltc if user else None)
    controller = entry.factory(ctx)
    if user:  # a user's net: its other DGs as its configuration says (compare --net)
        controller = with_other_dgs(controller, ctx, shared.other_dgs)
    log = CommandLog(controller)
    spec = ClosedLoopSpec(name=f"{sc.scenario_id}", hour=sc.hour, duration_s=sc.duration_s,
                          events=sc.events, record_s=sc.record_s, net=net,
                          plant_kind=sc.plant, plant=STUDY_PLANT,  # type: ignore[arg-type]
                          buses=shared.recorded if user else None)
    refs = ctx.references if entry.needs.references else None
    res = run_controller(spec, log, shared.setup, references=refs)
    kpis = kpi_row(sc.strategy, run, res, log, shared.setup, ratings,
                   buses=list(shared.assessed) if user else None)
    return res, kpis


def run_scenario(sc: SweepScenario, shared: SharedInputs) -> dict[str, Any]:
    """Run one scenario in closed loop and return its KPI row (never raises for a failing run).

    Parameters
    ----------
    sc : SweepScenario
        The scenario.
    shared : SharedInputs
        Nets, models and references shared by the scenarios.

    Returns
    -------
    dict
        ``status`` (``ok`` / ``failed`` / ``error``), ``error_type``, ``error``, ``traceback``
        (for ``error``), :data:`KPI_COLUMNS` and :data:`VOLATILE_COLUMNS` except
        ``finished_utc``.
    """
    w0 = time.perf_counter()
    row: dict[str, Any]
    try:
        res, kpis = simulate_scenario(sc, shared)
        row = {k: kpis.get(k, math.nan) for k in KPI_COLUMNS}
        row["sim_end_s"] = float(res.frame["t_s"].iloc[-1]) if len(res.frame) else 0.0
        row["status"] = res.status
        row["error_type"] = "SimulationError" if res.status != "ok" else ""
        row["error"] = res.error
        row["wallclock_run_s"] = float(kpis.get("wall_s", math.nan))
        row["wallclock_step_median_us"] = float(kpis.get("step_time_median_us", math.nan))
    except Exception as exc:  # the task must return: the client records the error, others go on
        row = {"status": "error", "error_type": type(exc).__name__, "error": str(exc),
               "traceback": traceback.format_exc(limit=30)}
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["wallclock_task_s"] = time.perf_counter() - w0
    return row
