"""Speed of ``mvmpc reproduce`` stage by stage (``mvmpc bench reproduce``), cold and warm.

What is timed, on the full :class:`~mvmpc.studies.reproduce.ReproductionPlan` (identification at
7am, the OPF at each hour, the twelve 800-s closed-loop runs, figures, ``report.md``,
``report.html``), each reproduction written to a temporary folder:

1. **cold**: a fresh Python process (``sys.executable``) that imports mvmpc and runs one
   reproduction, as ``mvmpc reproduce`` does, with a result store
   (:mod:`mvmpc.studies.result_store`) in a temporary folder. Three variants
   (:data:`COLD_MODES`): ``compile`` with an empty numba cache (``NUMBA_CACHE_DIR`` set to a
   new folder) and an empty store: the first run after installing from a fresh clone, numba
   compiles every kernel; ``load`` with numba's cache as installed (the kernels are loaded) and
   an empty store: every identification and OPF computed, as with ``--no-cache``; ``stored``
   with both filled, the store by ``load``: a later run of the command, which takes the model
   and the OPF references from the store. ``process_s`` is the process's wall time as seen
   from outside (interpreter start and imports included), ``import_s`` the import of mvmpc
   inside it.
2. **in this process**: a first pass, then a second (**warm**) pass: everything imported and
   compiled, the content-keyed caches filled by the first pass (benchmark nets, network arrays,
   OPF results); then a third pass like the warm one with the figures drawn after the runs
   (``figure_mode="after"``; the default draws each run's figures in a forked child process
   while the next runs compute), which shows what drawing beside the runs gains. ``workers``
   (``--workers``) is that of every timed reproduction, cold ones included.

Each pass reports the wall time of every stage, from the reproduction's own progress labels
(``identification at 7am``, ``OPF references at <hour>``, ``closed-loop runs``, one per run,
``figures``, ``report``, ``HTML report``): a stage lasts from its label to the next one (a run's
stage includes writing its CSV and computing its KPIs; with workers the runs' labels come as
they end). The CPU time of the reproducing process (with the child process
that draws about half of the figures) is reported beside it: on a machine shared with other jobs
it varies far less than the wall time. So is the CPU time of the whole machine over each
reproduction (:func:`machine_cpu_s`, Linux): with worker processes the work is spread over
processes that no ``rusage`` of the reproducing process counts, and on an otherwise idle machine
that figure divided by the number of cores is the least wall time any schedule of the same work
could take.

Named baseline, measured in this process right after the warm pass: the **open-loop plant on
the same events** — for each hour and event list of the plan, the RMS
:class:`~mvmpc.plant.Plant` built as :func:`~mvmpc.scenarios.closed_loop.run_controller` builds
it (fresh benchmark net, manipulated DGs at unity pf), the same events, measured at the 32 MV
buses every ``record_s`` up to the run's duration, no controller, no recording. Every warm run's
wall time is given as a ratio to it (the serial runs': with ``workers`` > 1 a serial warm pass
is added for them). Two extra closed-loop runs (Experiment 1, 7am and 1pm, paper MPC) split a
run into plant integration (``plant_wall_s``) and the rest, and set it against a second named
baseline, the **replay of its own setpoints**: the same loop, plant and recording with the
commands the MPC sent, at the same instants, without computing them, i.e. the plant's cost on
the closed loop's trajectory (where the controller keeps the DGs moving, the plant's Newton
iteration needs more iterations than on the open-loop plant's settled trajectory). The replay's
voltages are compared with the run's (``replay_max_dv_pu``). ``benchmark_net("7am")``
after its first call is timed against building the net (the uncached builder).

The OPF alone, per hour (:func:`time_opf`): ``opf_references`` of each hour's net solved by
the default array solver and by pandapower's ``runopp`` (``OPFConfig(solver="pandapower")``),
one after the other in this process, with the OPF cache bypassed (``cache=False``) and the
network-array cache cleared before each array solve: the cost of a first solve of an operating
point, as a ratio to ``runopp``.

The KPIs of the passes are compared (largest absolute difference over every numeric KPI of every
run): caches must not change results. Nothing here asserts a time.
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any

from mvmpc.studies.compare_kpis import CommandLog
from mvmpc.studies.parallel import machine_cpu_s

__all__ = ["COLD_MODES", "bench_reproduce", "format_bench_reproduce", "kpi_max_abs_diff",
           "machine_cpu_s", "time_open_loop", "time_opf", "time_reproduction"]

COLD_MODES = ("compile", "load", "stored")
"""The fresh-process variants: ``compile`` (numba compiling into an empty cache, an empty result
store: the first run after installing), ``load`` (numba's installed cache, an empty result
store: ``--no-cache``, or a first run on a new net), ``stored`` (numba's installed cache and the
result store that ``load`` filled: a later run; :mod:`mvmpc.studies.result_store`)."""

TARGETS_S = {"warm": 10.0, "cold": 30.0, "identification": 3.0, "opf_per_hour": 0.2,
             "figures_and_report": 3.0, "closed_loop_ratio": 1.5}
"""Targets of issue 13 (this 2-core machine), reported beside the figures, not asserted."""

# The child process: import, one reproduction, its stage times as JSON on stdout's last line.
_CHILD = """
import json, sys, time
t0 = time.perf_counter()
from mvmpc.studies.parallel import prestart
prestart(1 if sys.argv[2] == "quick" else int(sys.argv[3]))  # as the CLI does, before imports
import mvmpc.studies.reproduce
from mvmpc.bench.reproduce import _plan, time_reproduction
from mvmpc.studies.result_store import ResultStore
t1 = time.perf_counter()
out = time_reproduction(sys.argv[1], _plan(sys.argv[2] == "quick"), workers=int(sys.argv[3]),
                        store=ResultStore(sys.argv[4]))
out["import_s"] = t1 - t0
print(json.dumps(out), flush=True)
import gc
gc.freeze()  # as the command's entry point does before it exits (mvmpc.cli.run)
"""


SPLIT_REPEATS = 3
"""Repeats of each timed run of a split (:func:`_split_run`); the fastest is kept."""


def _cpu_s() -> float:
    """CPU time of this process and of the child processes it has waited for (the figures
    drawn after the runs are split with a forked child: its CPU time belongs to the stage)."""
    t = os.times()
    return time.process_time() + t.children_user + t.children_system


def _machine_cpu_delta(c0: float | None) -> float | None:
    c1 = machine_cpu_s()
    return None if c0 is None or c1 is None else c1 - c0


def _plan(quick: bool) -> Any:
    from mvmpc.studies.reproduce import ReproductionPlan, short_plan

    return short_plan() if quick else ReproductionPlan()


def time_reproduction(out_dir: str | Path, plan: Any = None, **kwargs: Any) -> dict[str, Any]:
    """One reproduction into ``out_dir``, timed stage by stage (``kwargs`` go to
    :func:`~mvmpc.studies.reproduce.reproduce`).

    Parameters
    ----------
    out_dir : str or Path
        The output folder.
    plan : ReproductionPlan, optional
        The reproduction plan (default the full one), passed to
        :func:`~mvmpc.studies.reproduce.reproduce`.

    Returns
    -------
    dict
        ``stages`` (list of ``[label, wall seconds, CPU seconds of this process and its
        waited-for children]`` in order;
        ``start`` is the time before the first label), ``total_s`` and ``cpu_s`` (the whole
        call), ``wall_s`` (the reproduction's own
        ``summary["wall_s"]``), ``machine_cpu_s`` (:func:`machine_cpu_s` over the call: the
        CPU time of every process, workers included; None off Linux), ``status``, ``kpis``
        (per run, the numeric KPIs), ``run_walls`` (per run, the closed-loop run's own
        ``wall_s``) and ``result_store`` (what came from the store, if one was given).
    """
    from mvmpc.studies.reproduce import reproduce

    def mark(label: str) -> None:
        marks.append((label, time.perf_counter(), _cpu_s()))

    marks: list[tuple[str, float, float]] = []
    c0 = machine_cpu_s()
    mark("start")
    summary = reproduce(out_dir, plan=plan, progress=mark, **kwargs)
    mark("end")
    machine = _machine_cpu_delta(c0)
    stages = [[label, marks[i + 1][1] - t, marks[i + 1][2] - c]
              for i, (label, t, c) in enumerate(marks[:-1])]
    return {
        "stages": stages, "total_s": marks[-1][1] - marks[0][1],
        "cpu_s": marks[-1][2] - marks[0][2], "machine_cpu_s": machine,
        "wall_s": float(summary["wall_s"]),
        "status": summary["status"], "kpis": _numeric_kpis(summary),
        "run_walls": {run: float(k["wall_s"]) for run, k in summary.get("runs", {}).items()},
        "result_store": summary.get("result_store"),
    }


#: KPIs that are measured times of the computer, not results of the run.
_TIMING_KPIS = ("wall_s", "qp_time_median_s", "qp_time_max_s")


def _numeric_kpis(summary: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Per run, the numeric KPIs that are results (not computer timings)."""
    out = {}
    for run, k in summary.get("runs", {}).items():
        out[run] = {key: float(v) for key, v in k.items()
                    if isinstance(v, int | float) and not isinstance(v, bool)
                    and key not in _TIMING_KPIS}
    return out


def kpi_max_abs_diff(a: dict[str, dict[str, float]], b: dict[str, dict[str, float]]) -> float:
    """Largest absolute difference between two runs' numeric KPIs (inf if their keys differ;
    NaN equals NaN).

    Parameters
    ----------
    a, b : dict of str to dict of str to float
        Per run, the numeric KPIs.
    """
    if a.keys() != b.keys() or any(a[r].keys() != b[r].keys() for r in a):
        return math.inf
    worst = 0.0
    for run in a:
        for key, x in a[run].items():
            y = b[run][key]
            if math.isnan(x) and math.isnan(y):
                continue
            worst = max(worst, abs(x - y))
    return worst


def time_open_loop(spec: Any, setup: Any = None) -> float:
    """Wall time (s) of the open-loop plant on ``spec``'s events: the baseline of a run.

    The plant is built as :func:`~mvmpc.scenarios.closed_loop.run_controller` builds it (net
    ``benchmark_net(spec.hour)``, manipulated DGs in pf mode at ``spec.initial_pf``, the others at
    unity pf), the events are scheduled, and it is measured at the 32 MV buses every
    ``spec.record_s`` up to ``spec.duration_s``; no controller, no recording.

    Parameters
    ----------
    spec : ClosedLoopSpec
        The run (hour, initial pf, events, ``record_s``, ``duration_s``).
    setup : ControlSetup, optional
        The control set-up; default the benchmark's.
    """
    from mvmpc.network import benchmark_net, control_setup
    from mvmpc.plant import Plant
    from mvmpc.scenarios.closed_loop import MV_BUSES
    from mvmpc.signals import Setpoints

    setup = setup or control_setup()
    w0 = time.perf_counter()
    manip = list(setup.manipulated_dgs)
    plant = Plant(benchmark_net(spec.hour), spec.plant,
                  initial_pf=dict.fromkeys(manip, spec.initial_pf))
    plant.apply(Setpoints(pf_ref={d: 1.0 for d in plant.dg_names if d not in manip}))
    plant.schedule(spec.events)
    buses = list(MV_BUSES)
    n = math.floor(spec.duration_s / spec.record_s + 1e-9)
    plant.measure(buses)
    for k in range(1, n + 1):
        plant.advance(k * spec.record_s)
        plant.measure(buses)
    return time.perf_counter() - w0


def time_opf(hours: Iterable[str] = ("1am", "7am", "1pm", "7pm"),
             setup: Any = None) -> dict[str, Any]:
    """First-solve time of the reference OPF per hour, array solver against ``runopp``.

    Each hour's net is built first (not timed); then ``opf_references(net, setup,
    OPFConfig(solver=...), cache=False)`` is called once per solver, the array solver first with
    the content-keyed network-array cache cleared (so it pays for reading the net, as on a new
    operating point). One untimed call of each solver on the first hour warms the process up
    (imports, numba kernels loaded).

    Parameters
    ----------
    hours : iterable of str
        Benchmark hours.
    setup : ControlSetup, optional
        The control set-up; default the benchmark's.

    Returns
    -------
    dict
        ``hours`` (per hour: ``arrays_s``, ``pandapower_s``, ``ratio`` = pandapower / arrays,
        ``status`` of each, ``max_dq_mvar`` between the two solvers' Q, ``dlosses_mw`` = array
        minus pandapower losses), ``arrays_s`` and ``pandapower_s`` (sums) and ``ratio``.
    """
    from mvmpc.control.opf import OPFConfig, opf_references
    from mvmpc.network import benchmark_net, control_setup
    from mvmpc.network.content import _arrays_of

    setup = setup or control_setup()
    hours = list(hours)
    fast, ref = OPFConfig(), OPFConfig(solver="pandapower")
    for cfg in (fast, ref):  # warm-up, not timed
        opf_references(benchmark_net(hours[0]), setup, cfg, cache=False)
    out: dict[str, Any] = {"hours": {}}
    for h in hours:
        net = benchmark_net(h)
        _arrays_of.cache_clear()
        a = opf_references(net, setup, fast, cache=False)
        b = opf_references(net, setup, ref, cache=False)
        out["hours"][h] = {
            "arrays_s": a.solve_time_s, "pandapower_s": b.solve_time_s,
            "ratio": b.solve_time_s / a.solve_time_s, "status": [a.status, b.status],
            "max_dq_mvar": max(abs(a.q_mvar[d] - b.q_mvar[d]) for d in a.q_mvar),
            "dlosses_mw": a.losses_mw - b.losses_mw}
    out["arrays_s"] = sum(x["arrays_s"] for x in out["hours"].values())
    out["pandapower_s"] = sum(x["pandapower_s"] for x in out["hours"].values())
    out["ratio"] = out["pandapower_s"] / out["arrays_s"]
    return out


def _cold(mode: str, log: Callable[[str], None], quick: bool, workers: int, store: Path,
          ) -> dict[str, Any]:
    """One reproduction in a fresh process (``mode`` in :data:`COLD_MODES`); ``store``: the
    result store of ``load`` and ``stored`` (``compile`` has its own, empty)."""
    env = dict(os.environ)
    with tempfile.TemporaryDirectory(prefix="mvmpc-bench-") as tmp:
        if mode == "compile":
            env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba-cache")
            store = Path(tmp) / "result-store"
        log(f"cold ({mode}): a fresh process reproduces into a temporary folder")
        w0, c0 = time.perf_counter(), machine_cpu_s()
        proc = subprocess.run(
            [sys.executable, "-c", _CHILD, str(Path(tmp) / "out"), "quick" if quick else "full",
             str(workers), str(store)],
            env=env, capture_output=True, text=True, check=False)
        process_s = time.perf_counter() - w0
        process_machine_cpu_s = _machine_cpu_delta(c0)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        return {"mode": mode, "error": f"exit status {proc.returncode}: {tail[0]}",
                "process_s": process_s}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out.update(mode=mode, process_s=process_s, process_machine_cpu_s=process_machine_cpu_s)
    return out


def _stage_groups(stages: Iterable[list], column: int = 1) -> dict[str, float]:
    """Stage times (``column`` 1: wall, 2: CPU) summed by kind: identification, OPF,
    closed-loop runs, figures+reports."""
    g = {"start": 0.0, "identification": 0.0, "opf": 0.0, "runs": 0.0,
         "figures_and_report": 0.0}
    for row in stages:
        label, s = row[0], row[column]
        if label == "start":
            g["start"] += s
        elif label.startswith("identification") or label == "held-out validation":
            # the wait for the held-out validation, which runs beside the OPF and the runs
            g["identification"] += s
        elif label.startswith("OPF"):
            g["opf"] += s
        elif label in ("figures", "report", "HTML report"):
            g["figures_and_report"] += s
        else:
            g["runs"] += s
    return g


def bench_reproduce(
    *,
    cold: Iterable[str] = COLD_MODES,
    progress: Callable[[str], None] | None = None,
    quick: bool = False,
    workers: int = 1,
) -> dict[str, Any]:
    """Time the reproduction cold and warm with the open-loop baseline; see the module doc.

    Parameters
    ----------
    cold : iterable of str
        Cold variants to run (:data:`COLD_MODES`; empty: none).
    progress : callable, optional
        Called with a short label before each part.
    quick : bool
        Time :func:`~mvmpc.studies.reproduce.short_plan` (7am, one 300-s run) instead of the
        full plan: a check of the machinery (tests), not a measurement.
    workers : int
        Worker processes of every timed reproduction (``mvmpc reproduce --workers``).

    Returns
    -------
    dict
        ``cold`` (per mode: ``process_s``, ``process_machine_cpu_s`` (:func:`machine_cpu_s`
        over the whole process), ``import_s``, ``stages``, ``groups``, ``total_s``),
        ``first``, ``warm`` and ``warm_figures_after`` (the in-process passes: ``stages``,
        ``groups``, ``total_s``; with ``workers`` > 1 ``warm_serial``, one worker, instead of
        ``warm_figures_after``),
        ``runs`` (per run: ``closed_s`` of the warm pass, the serial one with workers,
        ``open_loop_s``, ``ratio``),
        ``splits`` (Experiment 1 at 7am and 1pm, paper MPC, each timing the fastest of
        :data:`SPLIT_REPEATS`, of one with ``quick``: ``repeats``, ``wall_s``, ``plant_wall_s``,
        ``other_s``, ``open_loop_s``, CPU times, and the replay of the run's own setpoints:
        ``replay_s``, ``replay_plant_s``, ``replay_ratio``, ``replay_max_dv_pu``), ``split``
        (the 7am one), ``opf`` (:func:`time_opf` at every hour of the plan, 7am only with
        ``quick``), ``benchmark_net`` (a cached call against the build),
        ``kpi_max_abs_diff`` (first vs warm, and vs each cold pass), ``targets_s``, ``machine``.
    """
    from mvmpc.network import control_setup

    log = progress or (lambda _label: None)
    modes = list(cold)
    bad = [m for m in modes if m not in COLD_MODES]
    if bad:
        raise ValueError(f"unknown cold mode(s) {bad}; allowed: {', '.join(COLD_MODES)}")
    if "stored" in modes and "load" not in modes[:modes.index("stored")]:
        raise ValueError("cold mode 'stored' reads the result store that 'load' fills: "
                         "ask for 'load' before it")
    result: dict[str, Any] = {"cold": {}}
    with tempfile.TemporaryDirectory(prefix="mvmpc-bench-store-") as store:
        for mode in modes:
            c = _cold(mode, log, quick, workers, Path(store))
            if "stages" in c:
                c["groups"] = _stage_groups(c["stages"])
                c["cpu_groups"] = _stage_groups(c["stages"], 2)
            result["cold"][mode] = c

    passes = {}
    # first and warm: reproduce's default (figures beside the runs); the third pass: the figures
    # after the runs in one process, or with workers the serial runs the baseline is set against
    third = "warm_figures_after" if workers == 1 else "warm_serial"
    for name in ("first", "warm", third):
        log(f"{name.replace('_', ' ')} pass in this process")
        with tempfile.TemporaryDirectory(prefix="mvmpc-bench-") as tmp:
            p = time_reproduction(Path(tmp) / "out", _plan(quick),
                                  workers=1 if name == "warm_serial" else workers,
                                  figure_mode="after" if name == "warm_figures_after" else "child")
        p["groups"] = _stage_groups(p["stages"])
        p["cpu_groups"] = _stage_groups(p["stages"], 2)
        passes[name] = p
    result.update(passes)

    log("baseline: the open-loop plant on each run's events")
    setup = control_setup()
    specs = _plan(quick).specs()
    serial = passes["warm" if workers == 1 else "warm_serial"]  # runs one at a time
    warm_stage = {row[0]: row[1] for row in serial["stages"]}
    warm_wall = serial["run_walls"]
    open_by_key: dict[tuple, float] = {}
    runs = {}
    for spec in specs:
        key = (spec.hour, spec.events, spec.duration_s, spec.record_s, spec.initial_pf)
        if key not in open_by_key:
            open_by_key[key] = time_open_loop(spec, setup)
        o = open_by_key[key]
        closed = warm_wall.get(spec.name)
        runs[spec.name] = {"closed_s": closed, "stage_s": warm_stage.get(spec.name),
                           "open_loop_s": o,
                           "ratio": closed / o if closed is not None and o > 0 else None}
    result["runs"] = runs

    log("the OPF per hour: the array solver against pandapower runopp")
    result["opf"] = time_opf(["7am"] if quick else ("1am", "7am", "1pm", "7pm"), setup)

    log("benchmark_net: a cached call against building the net")
    result["benchmark_net"] = _time_benchmark_net()

    log("closed-loop runs split into plant integration and the rest, and replayed")
    repeats = 1 if quick else SPLIT_REPEATS
    result["splits"] = {s.name: _split_run(s, setup, repeats) for s in specs
                        if s.name in ("exp1_7am_paper", "exp1_1pm_paper")}
    result["split"] = result["splits"]["exp1_7am_paper"]

    diffs = {"first_vs_warm": kpi_max_abs_diff(passes["first"]["kpis"], passes["warm"]["kpis"]),
             f"{third.removeprefix('warm_')}_vs_warm": kpi_max_abs_diff(
                 passes[third]["kpis"], passes["warm"]["kpis"])}
    for mode, c in result["cold"].items():
        if "kpis" in c:
            diffs[f"cold_{mode}_vs_warm"] = kpi_max_abs_diff(c["kpis"], passes["warm"]["kpis"])
    result["kpi_max_abs_diff"] = diffs
    result["targets_s"] = dict(TARGETS_S)
    result["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(),
                         "platform": platform.platform(),
                         "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg")
                         else None}
    return result


def _time_benchmark_net(n: int = 21) -> dict[str, float]:
    """``benchmark_net("7am")`` after the first call (median and largest of ``n`` calls, each
    returning its own copy) against the builder behind the cache (what every call cost before:
    pandapower's ``create_*`` for every element)."""
    from mvmpc.network import benchmark_net
    from mvmpc.network.benchmark import _built_net, data_fingerprint

    benchmark_net("7am")
    calls = []
    for _ in range(n):
        t0 = time.perf_counter()
        benchmark_net("7am")
        calls.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    _built_net.__wrapped__("7am", None, data_fingerprint())
    build = time.perf_counter() - t0
    median = statistics.median(calls)
    return {"cached_median_s": median, "cached_max_s": max(calls), "build_s": build,
            "ratio": build / median}


class _Recording(CommandLog):
    """The compare's command log of a controller, its initial setpoints kept too, for
    :class:`_Replay`."""

    def initialise(self, m0: Any) -> Any:
        self.initial = super().initialise(m0)
        return self.initial


class _Replay:
    """Sends the setpoints a :class:`_Recording` kept, in their order: the same commands at the
    same instants without computing them."""

    def __init__(self, rec: _Recording) -> None:
        from mvmpc.control.base import ControlAction

        self._action = ControlAction
        self.name = f"replay of {rec.name}"
        self.sampling_time_s = rec.sampling_time_s
        self._sent = [rec.initial, *rec.setpoints]
        self._k = 0
        self._refs = rec.voltage_references()

    def initialise(self, m0: Any) -> Any:
        self._k = 1
        return self._sent[0]

    def step(self, m: Any) -> Any:
        act = self._action(self._sent[self._k])
        self._k += 1
        return act

    def voltage_references(self) -> Any:
        return self._refs


def _split_run(spec: Any, setup: Any, repeats: int = SPLIT_REPEATS) -> dict[str, float]:
    """One closed-loop run split into plant integration and the rest, against the open-loop
    plant on its events and against a replay of its own setpoints (the same loop, the
    controller's commands sent without computing them: what the plant costs on the closed
    loop's trajectory); ``replay_max_dv_pu`` checks that the replay is that trajectory. Each
    of the three is timed ``repeats`` times, one after the other, and its fastest repeat kept:
    a single first run of this process's many is slowed by what came before it (0.71 s
    against 0.54 s for the same run repeated).

    The same run and the open-loop plant are also timed with the rest skip off in both
    (``PlantConfig.rest_tol = 0``: every step integrated, the setting when issue 13 set its
    1.5x target): ``norest_*``, with ``norest_max_dv_pu`` the largest difference of the run's
    voltages with and without the skip."""
    from mvmpc.control.opf import opf_references
    from mvmpc.identification.run import identify_benchmark
    from mvmpc.network import benchmark_net
    from mvmpc.scenarios.closed_loop import paper_controller, run_controller

    model = identify_benchmark(spec.hour, setup=setup, validate=False).model
    refs = opf_references(benchmark_net(spec.hour), setup)
    runs, opens, replays = [], [], []
    for _ in range(repeats):
        rec = _Recording(paper_controller(spec, model, setup, refs))
        c0 = time.process_time()
        res = run_controller(spec, rec, setup, references=refs)
        runs.append((res.wall_s, time.process_time() - c0, res, rec))
    for _ in range(repeats):
        c0 = time.process_time()
        opens.append((time_open_loop(spec, setup), time.process_time() - c0))
    rec = runs[0][3]
    for _ in range(repeats):
        replays.append(run_controller(spec, _Replay(rec), setup, references=refs))
    full = replace(spec, plant=replace(spec.plant, rest_tol=0.0))
    full_runs, full_opens = [], []
    for _ in range(repeats):
        full_runs.append(run_controller(full, paper_controller(full, model, setup, refs), setup,
                                        references=refs))
    for _ in range(repeats):
        full_opens.append(time_open_loop(full, setup))
    wall, cpu, res, _ = min(runs, key=lambda r: r[0])
    o, o_cpu = min(opens)
    rep = min(replays, key=lambda r: r.wall_s)
    full_run = min(full_runs, key=lambda r: r.wall_s)
    vm = [c for c in res.frame.columns if c.startswith("vm_pu:")]
    dv = float((res.frame[vm] - rep.frame[vm]).abs().to_numpy().max())
    dv_full = float((res.frame[vm] - full_run.frame[vm]).abs().to_numpy().max())
    return {"run": spec.name, "repeats": repeats, "wall_s": wall,
            "plant_wall_s": res.plant_wall_s, "other_s": wall - res.plant_wall_s,
            "open_loop_s": o, "ratio": wall / o, "cpu_s": cpu, "open_loop_cpu_s": o_cpu,
            "cpu_ratio": cpu / o_cpu if o_cpu > 0 else None,
            "replay_s": rep.wall_s, "replay_plant_s": rep.plant_wall_s,
            "replay_ratio": wall / rep.wall_s, "replay_max_dv_pu": dv,
            "norest_wall_s": full_run.wall_s, "norest_open_loop_s": min(full_opens),
            "norest_ratio": full_run.wall_s / min(full_opens), "norest_max_dv_pu": dv_full}


def format_bench_reproduce(r: dict[str, Any]) -> str:
    """A plain-text table of :func:`bench_reproduce`'s result.

    Parameters
    ----------
    r : dict
        The result of :func:`bench_reproduce`.
    """
    lines = []
    cols = [("cold " + m, c) for m, c in r["cold"].items()] + [
        ("first pass", r["first"]), ("warm pass", r["warm"])] + (
        [("fig. after", r["warm_figures_after"])] if "warm_figures_after" in r else []) + (
        [("warm serial", r["warm_serial"])] if "warm_serial" in r else [])
    labels = [row[0] for row in r["warm"]["stages"]]
    head = f"{'stage':28s}" + "".join(f"{name:>14s}" for name, _ in cols)
    # with workers the runs' labels come as they finish: rows by label, not by position
    lines += ["mvmpc reproduce, stage wall times (s; with workers, a run's stage ends when it "
              "has finished, the runs overlapping):", head]
    for label in labels:
        row = f"{label:28s}"
        for _, c in cols:
            st = {row_[0]: row_[1] for row_ in c.get("stages") or ()}
            row += f"{st[label]:14.2f}" if label in st else f"{'—':>14s}"
        lines.append(row)
    lines.append(f"{'total (reproduce call)':28s}" + "".join(
        f"{c['total_s']:14.2f}" if "total_s" in c else f"{'error':>14s}" for _, c in cols))
    lines.append(f"{'total CPU of the process':28s}" + "".join(
        f"{c['cpu_s']:14.2f}" if "cpu_s" in c else f"{'error':>14s}" for _, c in cols))
    lines.append(f"{'process (imports incl.)':28s}" + "".join(
        f"{c['process_s']:14.2f}" if "process_s" in c else f"{'':>14s}" for _, c in cols))
    machine = [c.get("process_machine_cpu_s", c.get("machine_cpu_s")) for _, c in cols]
    if any(m is not None for m in machine):
        cpus = (r.get("machine") or {}).get("cpus") or 1
        lines.append(f"{'CPU, every process':28s}" + "".join(
            f"{m:14.2f}" if m is not None else f"{'':>14s}" for m in machine))
        lines.append(f"{f'  / {cpus} cores: least wall':28s}" + "".join(
            f"{m / cpus:14.2f}" if m is not None else f"{'':>14s}" for m in machine))
    lines.append("")
    lines.append("by kind (s; wall, and CPU time of the reproducing process and its child):")
    for name, c in cols:
        for kind, key in (("wall", "groups"), ("CPU", "cpu_groups")):
            g = c.get(key)
            if g:
                n_opf = sum(1 for row in c["stages"] if row[0].startswith("OPF"))
                lines.append(
                    f"  {name:14s} {kind:4s} identification {g['identification']:.2f}, "
                    f"OPF {g['opf']:.2f} ({g['opf'] / max(1, n_opf):.3f} per hour), "
                    f"runs {g['runs']:.2f}, figures+reports {g['figures_and_report']:.2f}")
    lines.append("")
    lines.append("closed-loop runs (warm pass) against the open-loop plant on the same events:")
    for name, x in r["runs"].items():
        if x["closed_s"] is None:
            continue
        lines.append(f"  {name:22s} {x['closed_s']:6.2f} s vs {x['open_loop_s']:5.2f} s "
                     f"-> {x['ratio']:.2f}x")
    for s in r["splits"].values():
        lines.append(f"  {s['run']} split (fastest of {s.get('repeats', 1)}): "
                     f"{s['wall_s']:.2f} s = plant integration "
                     f"{s['plant_wall_s']:.2f} s + the rest {s['other_s']:.2f} s; open loop "
                     f"{s['open_loop_s']:.2f} s ({s['ratio']:.2f}x; CPU time {s['cpu_s']:.2f} s "
                     f"vs {s['open_loop_cpu_s']:.2f} s, {s['cpu_ratio']:.2f}x)")
        if "replay_s" in s:
            lines.append(f"    replaying its own setpoints: {s['replay_s']:.2f} s (plant "
                         f"{s['replay_plant_s']:.2f} s; the run {s['replay_ratio']:.2f}x the "
                         f"replay; voltages equal to {s['replay_max_dv_pu']:.1e} p.u.)")
        if "norest_wall_s" in s:
            lines.append(f"    every step integrated in both (rest_tol = 0): "
                         f"{s['norest_wall_s']:.2f} s vs {s['norest_open_loop_s']:.2f} s open loop "
                         f"({s['norest_ratio']:.2f}x; the run's voltages within "
                         f"{s['norest_max_dv_pu']:.1e} p.u. of the run with the skip)")
    if "opf" in r:
        o = r["opf"]
        lines.append("OPF, first solve of each hour (cache bypassed): array solver vs runopp")
        for h, x in o["hours"].items():
            lines.append(f"  {h:5s} {x['arrays_s']:6.3f} s vs {x['pandapower_s']:6.3f} s "
                         f"({x['ratio']:.1f}x; {x['status'][0]}/{x['status'][1]}; Q differs "
                         f"by up to {x['max_dq_mvar']:.1e} Mvar, losses by "
                         f"{x['dlosses_mw']:+.1e} MW)")
        lines.append(f"  total {o['arrays_s']:6.3f} s vs {o['pandapower_s']:6.3f} s "
                     f"({o['ratio']:.1f}x)")
    b = r["benchmark_net"]
    lines.append(f"benchmark_net('7am') after the first call: median "
                 f"{1e3 * b['cached_median_s']:.1f} ms (largest {1e3 * b['cached_max_s']:.1f} ms) "
                 f"against {b['build_s']:.2f} s to build it ({b['ratio']:.0f}x)")
    lines.append("")
    lines.append("KPIs, largest absolute difference: " + ", ".join(
        f"{k} {v:.1e}" for k, v in r["kpi_max_abs_diff"].items()))
    t = r["targets_s"]
    lines.append(f"targets (issue 13): warm <= {t['warm']:g} s, cold <= {t['cold']:g} s, "
                 f"identification <= {t['identification']:g} s, OPF <= {t['opf_per_hour']:g} s "
                 f"per hour, figures+reports <= {t['figures_and_report']:g} s, closed loop <= "
                 f"{t['closed_loop_ratio']:g}x open loop")
    return "\n".join(lines)
