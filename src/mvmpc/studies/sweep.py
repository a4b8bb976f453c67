"""Run a sweep (:mod:`mvmpc.studies.sweep_spec`) in parallel on Dask and collect per-run KPIs.

:func:`sweep` expands the spec into scenarios (sample × operating point × strategy), skips those
that already have an ``ok`` result in the folder, identifies the models it needs once on the
client (saved in the folder with their sha256, shipped to the workers once), computes the OPF
references once per operating point, and runs one Dask task per scenario — on a
:class:`distributed.LocalCluster` (processes, one thread each) by default, on an existing cluster
with ``scheduler=ADDRESS``, or in this process with ``serial=True``.

The folder
----------
``runs/<scenario_id>.parquet``
    One row per finished scenario, written atomically as soon as its result arrives (nothing
    finished is lost on an interrupt or a crash of the client).
``kpis.parquet``
    The tidy table, one row per scenario of the spec in expansion order (:data:`ID_COLUMNS`, the
    sampled parameters, ``status``, ``error_type``, ``error``, :data:`KPI_COLUMNS`,
    :data:`VOLATILE_COLUMNS`); scenarios without a result have status ``pending``. Rewritten at the
    end and on an interrupt.
``sweep.json``
    Status (``running``, ``complete``, ``complete_with_failures``, ``interrupted``), counts, the
    spec, the failures with their errors, timings, the scheduler and the provenance
    (:func:`mvmpc.scenarios.provenance.provenance`).
``model_pf_7am.npz``, ``model_q_7am.npz``
    The identified models the MPC strategies run on (reused by a re-run; ``force`` re-identifies).
``report.html``
    :func:`mvmpc.report.html.write_html_report` (KPI distributions per strategy).

Statuses
--------
``ok``; ``failed``: the plant's simulation failed (divergence, voltage collapse: a result of the
scenario, recorded with the plant's message, ``error_type`` ``SimulationError``); ``error``: the
task raised (a bug, a worker that died): ``error_type`` and ``error`` hold the exception.
``failed`` and ``error`` scenarios are retried by a re-run; ``ok`` ones only with ``force``.

Determinism
-----------
Each scenario is computed from its own content only (no state shared between tasks, the models and
references computed once on the client), so every column except :data:`VOLATILE_COLUMNS` (wall-clock
times, the worker, the finishing time) is the same whatever the number of workers or their order.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import socket
import time
import traceback
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from mvmpc.network.control_setup import ControlSetup
from mvmpc.scenarios.provenance import file_sha256, provenance
from mvmpc.scenarios.sweep_layout import (
    ID_COLUMNS,
    KPI_COLUMNS,
    KPIS_FILE,
    RUNS_DIR,
    STATUS_COLUMNS,
    SWEEP_JSON,
    VOLATILE_COLUMNS,
)
from mvmpc.studies.ledger import RunLedger, now_utc, write_parquet_atomic
from mvmpc.studies.sweep_net import NET_OP, SweepNet
from mvmpc.studies.sweep_scenarios import SweepScenario, expand
from mvmpc.studies.sweep_spec import MODEL_KINDS, SweepSpec, load_sweep_spec, model_kind

__all__ = [
    "ID_COLUMNS",
    "KPIS_FILE",
    "KPI_COLUMNS",
    "RUNS_DIR",
    "SWEEP_JSON",
    "VOLATILE_COLUMNS",
    "SharedInputs",
    "SweepResult",
    "run_scenario",
    "simulate_scenario",
    "sweep",
    "warm_worker",
]


_LOG = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# the task (runs on a worker)
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# the folder
# --------------------------------------------------------------------------------------------


def _columns(spec: SweepSpec, param_cols: Sequence[str]) -> list[str]:
    return [*ID_COLUMNS, *param_cols, *STATUS_COLUMNS, *KPI_COLUMNS, *VOLATILE_COLUMNS]


def _full_row(sc: SweepScenario, spec: SweepSpec, result: Mapping[str, Any] | None,
              ) -> dict[str, Any]:
    """The tidy row of ``sc``: ids, sampled parameters, then the result (pending if None)."""
    row: dict[str, Any] = {"scenario_id": sc.scenario_id, "sweep": spec.name,
                           "sample": sc.sample, "hour": sc.hour, "strategy": sc.strategy,
                           "seed": spec.seed, "plant": sc.plant, "duration_s": sc.duration_s}
    row.update(sc.params)
    res = dict(result or {"status": "pending", "error_type": "", "error": ""})
    for c in (*STATUS_COLUMNS, *KPI_COLUMNS, *VOLATILE_COLUMNS):
        v = res.get(c)
        row[c] = ("" if c in ("status", "error_type", "error", "worker", "finished_utc")
                  else math.nan) if v is None else v
    return row


def _table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> pd.DataFrame:
    df = pd.DataFrame(list(rows), columns=list(columns))
    for c in (*KPI_COLUMNS, "wallclock_run_s", "wallclock_step_median_us", "wallclock_task_s"):
        df[c] = pd.to_numeric(df[c], errors="coerce").astype(float)
    for c in ("status", "error_type", "error", "worker", "finished_utc"):
        df[c] = df[c].fillna("").astype(str)
    return df


def _read_runs(folder: Path) -> dict[str, dict[str, Any]]:
    """Every readable ``runs/*.parquet`` row, by scenario id (unreadable files are ignored: their
    scenarios run again)."""
    out: dict[str, dict[str, Any]] = {}
    for p in sorted((folder / RUNS_DIR).glob("*.parquet")):
        try:
            df = pd.read_parquet(p)
        except Exception as exc:  # a foreign or damaged file: re-run that scenario
            _LOG.warning("ignoring %s: %s", p, exc)
            continue
        if len(df) == 1 and "scenario_id" in df:
            row = {k: (None if isinstance(v, float) and math.isnan(v) else v)
                   for k, v in df.iloc[0].to_dict().items()}
            out[str(row["scenario_id"])] = row
    return out


# --------------------------------------------------------------------------------------------
# models and references (on the client)
# --------------------------------------------------------------------------------------------


def _models(spec: SweepSpec, folder: Path, setup: ControlSetup, force: bool,
            note: Callable[[str], None], user_net: SweepNet | None = None,
            ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The models the strategies need: read from the folder, or identified (at 7am; on a user's
    net at ``base``, its file named with the net's key) and saved."""
    from mvmpc.identification.model import ImpulseResponseModel, ModelFileError

    kinds = sorted({k for s in spec.strategies if (k := model_kind(s)) is not None})
    models: dict[str, Any] = {}
    info: dict[str, dict[str, Any]] = {}
    op = "7am" if user_net is None else NET_OP
    for kind in kinds:
        path = folder / (MODEL_KINDS[kind] if user_net is None else
                         f"model_{kind}_{op}_{user_net.key}.npz")
        identified = False
        seeds = None
        if path.is_file() and not force:
            try:
                models[kind] = ImpulseResponseModel.load(path)
            except ModelFileError as exc:
                raise ValueError(f"{path}: the sweep folder's model cannot be read ({exc}); "
                                 "delete it (it is identified again) or use --force") from None
        else:
            from mvmpc.identification.run import identify_benchmark, identify_on_net

            note(f"identification at {op} ({kind} inputs)")
            if user_net is None:
                res = identify_benchmark("7am", method="step", setup=setup, validate=False,
                                         input_kind=kind)  # type: ignore[arg-type]
            else:
                res = identify_on_net(user_net.nets[NET_OP], op, method="step", setup=setup,
                                      validate=False, input_kind=kind)  # type: ignore[arg-type]
            models[kind] = res.model
            res.model.save(path)
            identified = True
            seeds = {k: res.summary().get(k) for k in ("seed", "validation_seed")}
        info[kind] = {"file": path.name, "sha256": file_sha256(path),
                      "content_sha256": models[kind].content_hash(),
                      "identified_now": identified, "seeds": seeds,
                      "method": "step", "operating_point": op}
    return models, info


def _references(pending: Sequence[SweepScenario], setup: ControlSetup,
                note: Callable[[str], None], nets: Mapping[str, Any] | None = None,
                ) -> tuple[dict[str, Any], dict[str, Any]]:
    """OPF references per hour, only for the hours where a pending scenario needs them (its
    registry entry's ``needs.references`` / ``needs.q_references``), on ``nets`` (a user's
    net per operating point) or the benchmark."""
    from mvmpc.control.opf import OPFConfig, opf_references
    from mvmpc.studies.strategies import REGISTRY

    refs: dict[str, Any] = {}
    q_refs: dict[str, Any] = {}
    at = (lambda h: nets[h]) if nets else _benchmark
    for sc in pending:
        needs = REGISTRY[sc.strategy].needs
        if needs.references and sc.hour not in refs:
            note(f"OPF references at {sc.hour}")
            refs[sc.hour] = opf_references(at(sc.hour), setup)
        if needs.q_references and sc.hour not in q_refs:
            note(f"Q-mode OPF references at {sc.hour}")
            q_refs[sc.hour] = opf_references(at(sc.hour), setup,
                                             OPFConfig(q_mode="capability"))
    return refs, q_refs


# --------------------------------------------------------------------------------------------
# the entry point
# --------------------------------------------------------------------------------------------


@dataclass
class SweepResult:
    """What :func:`sweep` did.

    Attributes
    ----------
    status : str
        ``complete``, ``complete_with_failures`` or ``interrupted`` (then re-raised).
    table : DataFrame
        ``kpis.parquet``.
    counts : dict
        ``scenarios``, ``ok``, ``failed``, ``error``, ``pending``, ``skipped`` (ok before this
        call), ``submitted`` (tasks run by this call), ``stale_run_files``.
    files : dict
        Paths written.
    timings : dict
        Wall times (s): ``setup_s`` (spec, models, references), ``cluster_start_s``,
        ``first_result_s`` and ``run_s`` (from the first submission), ``total_s``.
    scheduler : dict
    """

    status: str
    table: pd.DataFrame
    counts: dict[str, int]
    files: dict[str, Path]
    timings: dict[str, float]
    scheduler: dict[str, Any]

    @property
    def submitted(self) -> int:
        """Number of scenarios run by this call."""
        return self.counts["submitted"]

    def scenarios_per_minute(self) -> float:
        """Throughput of this call: scenarios run per minute of ``run_s``."""
        run = self.timings.get("run_s", math.nan)
        return 60.0 * self.submitted / run if run and run > 0 else math.nan


ProgressFn = Callable[[int, int, Mapping[str, Any]], None]


@dataclass
class _SweepRecord:
    """What ``sweep.json`` says about a sweep in progress (rendered by its run ledger)."""

    spec: SweepSpec
    spec_file: dict[str, Any] | None
    scenarios: list[SweepScenario]
    results: dict[str, dict[str, Any]]
    n_pending: int
    stale: int
    timings: dict[str, float]
    sched: dict[str, Any]
    prov: dict[str, Any]
    param_cols: list[str]
    started: str
    network: dict[str, Any] | None = None

    def counts(self) -> dict[str, int]:
        """Scenarios by status, skipped (ok before this call), submitted, stale run files."""
        st = [self.results.get(sc.scenario_id, {}).get("status") for sc in self.scenarios]
        n = len(self.scenarios)
        return {"scenarios": n, "ok": st.count("ok"), "failed": st.count("failed"),
                "error": st.count("error"), "pending": sum(s is None for s in st),
                "skipped": n - self.n_pending, "submitted": self.n_pending,
                "stale_run_files": self.stale}

    def document(self, lg: RunLedger) -> dict[str, Any]:
        """The content of ``sweep.json``."""
        fails = [{"scenario_id": sc.scenario_id, "sample": sc.sample, "hour": sc.hour,
                  "strategy": sc.strategy, "status": r.get("status"),
                  "error_type": r.get("error_type"), "error": r.get("error"),
                  "traceback": r.get("traceback")}
                 for sc in self.scenarios
                 if (r := self.results.get(sc.scenario_id)) and r.get("status") not in ("ok", None)]
        spec = self.spec
        net = {} if self.network is None else {"network": self.network}
        return {
            "kind": "mvmpc sweep", "name": spec.name, "status": lg.status,
            "started_utc": self.started, "updated_utc": now_utc(), "counts": self.counts(),
            "wall_s": lg.wall_s, "timings": self.timings, "scheduler": self.sched, **net,
            "spec": spec.dump(), "spec_sha256": spec.content_hash(),
            "spec_file": self.spec_file,
            "columns": {"ids": list(ID_COLUMNS), "params": self.param_cols,
                        "status": list(STATUS_COLUMNS), "kpis": list(KPI_COLUMNS),
                        "volatile": list(VOLATILE_COLUMNS)},
            "failures": fails[:500], "n_failures": len(fails),
            "provenance": self.prov,
        }


def _scheduler(n_workers: int | None, serial: bool, scheduler: str | None,
               connect_timeout_s: float) -> dict[str, Any]:
    """Check the execution arguments of :func:`sweep`; the ``scheduler`` record of sweep.json."""
    if n_workers is not None and n_workers < 1:
        raise ValueError(f"n_workers must be >= 1, got {n_workers}")
    if serial and scheduler is not None:
        raise ValueError("serial=True runs without Dask: do not give a scheduler address")
    if not (isinstance(connect_timeout_s, int | float) and math.isfinite(connect_timeout_s)
            and connect_timeout_s > 0):
        raise ValueError(f"connect_timeout_s must be a finite number > 0 (s), "
                         f"got {connect_timeout_s!r}")
    if serial:
        return {"kind": "serial", "n_workers": 1}
    if scheduler is not None:
        return {"kind": "address", "address": scheduler}
    return {"kind": "local", "n_workers": n_workers or os.cpu_count() or 1,
            "threads_per_worker": 1}


def sweep(
    spec: SweepSpec | str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    scheduler: str | None = None,
    n_workers: int | None = None,
    serial: bool = False,
    force: bool = False,
    progress: bool | ProgressFn | None = None,
    note: Callable[[str], None] | None = None,
    factories: Mapping[str, Callable[..., Any]] | None = None,
    report: bool = True,
    connect_timeout_s: float = 20.0,
    net: str | None = None,
    config: str | None = None,
) -> SweepResult:
    """Run every scenario of a sweep that has no ``ok`` result in ``out_dir`` yet.

    Parameters
    ----------
    spec : SweepSpec or path
        The sweep, or its YAML file (:func:`~mvmpc.studies.sweep_spec.load_sweep_spec`).
    out_dir : path
        The sweep folder (see the module docstring); created if needed.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); its workers need mvmpc
        installed. Default: a :class:`distributed.LocalCluster` started for this call.
    n_workers : int, optional
        Worker processes of the local cluster (one thread each); default the number of cores.
    serial : bool
        Run in this process, one scenario after the other, without Dask (a baseline).
    force : bool
        Run every scenario again and identify the models again.
    progress : bool or callable, optional
        True: a tqdm bar; a callable ``f(done, total, row)`` is called after each result (an
        exception it raises, e.g. KeyboardInterrupt, stops the sweep like Ctrl-C).
    note : callable, optional
        Called with a short label before each set-up stage.
    factories : mapping, optional
        Replacement strategy factories (see :class:`SharedInputs`).
    report : bool
        Write ``report.html`` at the end.
    connect_timeout_s : float
        How long (s) to wait for the scheduler at ``scheduler`` to answer, the whole handshake
        included (a server that accepts the connection but never answers counts as none).
    net : str, optional
        A user's net (``FILE.json``, ``simbench:CODE``, ``pandapower:NAME``, with ``@CASE`` /
        ``:subK``) instead of the spec's ``net`` (or the benchmark); it replaces the spec's
        ``config`` too (:mod:`mvmpc.studies.sweep_net`).
    config : str, optional
        The net's control configuration (YAML) instead of the spec's ``config``.

    Returns
    -------
    SweepResult

    Raises
    ------
    SweepSpecError
        For a bad spec file, or an operating point, name or strategy a user's net does not
        offer.
    NetworkFileError, ConfigError
        A user's net or its configuration cannot be used (one line).
    ValueError
        For bad arguments, an unreadable model file in the folder, or no Dask scheduler
        answering at ``scheduler`` within ``connect_timeout_s``.
    KeyboardInterrupt
        Re-raised after ``kpis.parquet`` and ``sweep.json`` are written for what finished.
    """
    w0 = time.perf_counter()
    started = now_utc()
    sched = _scheduler(n_workers, serial, scheduler, connect_timeout_s)
    spec, run_spec, spec_file, user_net = _sweep_inputs(spec, net, config)
    from mvmpc.network import control_setup

    say = note or (lambda _label: None)
    if scheduler is not None:  # fail before the set-up if the scheduler is not there
        _connect(scheduler, connect_timeout_s).close()
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RUNS_DIR).mkdir(exist_ok=True)
    setup = control_setup() if user_net is None else user_net.setup

    models, model_info = _models(run_spec, folder, setup, force, say, user_net)
    scenarios = expand(run_spec, {k: v["content_sha256"] for k, v in model_info.items()},
                       net_key=None if user_net is None else user_net.key,
                       ratings=None if user_net is None else user_net.names.ratings)
    param_cols = list(scenarios[0].params) if scenarios else []
    columns = _columns(spec, param_cols)
    ids = {sc.scenario_id for sc in scenarios}
    existing = _read_runs(folder)
    stale = sum(1 for k in existing if k not in ids)
    done_before = {k for k, r in existing.items() if k in ids and r.get("status") == "ok"}
    pending = [sc for sc in scenarios if force or sc.scenario_id not in done_before]
    results: dict[str, dict[str, Any]] = {k: existing[k] for k in ids if k in existing}
    refs, q_refs = _references(pending, setup, say, user_net.nets if user_net else None)
    on_net: dict[str, Any] = {} if user_net is None else {
        "nets": user_net.nets, "assessed": user_net.assessed, "recorded": user_net.recorded,
        "oltc": user_net.oltc, "other_dgs": user_net.user.spec.other_dgs}
    shared = SharedInputs(setup=setup, models=models, references=refs, q_references=q_refs,
                          factories=dict(factories) if factories else None, **on_net)
    timings: dict[str, float] = {"setup_s": time.perf_counter() - w0}
    network = None if user_net is None else user_net.record()
    prov = _sweep_provenance(spec, spec_file, folder, sched, force, network, model_info)
    record = _SweepRecord(spec, spec_file, scenarios, results, len(pending), stale, timings,
                          sched, prov, param_cols, started, network)
    counts = record.counts
    ledger = RunLedger(folder / SWEEP_JSON, provenance=prov, render=record.document, t0=w0,
                       started_utc=started)
    ledger.save()
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=len(pending), desc=f"sweep {spec.name}", unit="run", leave=True,
                   dynamic_ncols=True)
    done = 0

    def finished(sc: SweepScenario, row: dict[str, Any]) -> None:
        nonlocal done
        row["finished_utc"] = now_utc()
        results[sc.scenario_id] = row
        full = _full_row(sc, spec, row)
        write_parquet_atomic(_table([full], columns), folder / RUNS_DIR /
                             f"{sc.scenario_id}.parquet")
        done += 1
        if done == 1:
            timings["first_result_s"] = time.perf_counter() - clock["submit"]
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{sc.strategy} {sc.hour} #{sc.sample}: {row['status']}")
        elif callable(progress):
            progress(done, len(pending), full)
        ledger.save(throttle_s=5.0)

    # when the first task is handed out (after the cluster start): throughput is counted from here
    clock = {"submit": time.perf_counter()}

    def mark_submit() -> None:
        clock["submit"] = time.perf_counter()

    try:
        with ledger.interruptible():
            if pending and serial:
                mark_submit()
                for sc in pending:
                    finished(sc, run_scenario(sc, shared))
            elif pending:
                _run_dask(pending, shared, scheduler, sched, timings, finished, mark_submit,
                          connect_timeout_s)
            ledger.status = "complete"
    finally:
        if bar is not None:
            bar.close()
    if pending and done:
        timings["run_s"] = time.perf_counter() - clock["submit"]
    c = counts()
    if ledger.status == "complete" and (c["failed"] or c["error"]):
        ledger.status = "complete_with_failures"
    table = _table([_full_row(sc, spec, results.get(sc.scenario_id)) for sc in scenarios],
                   columns)
    write_parquet_atomic(table, folder / KPIS_FILE)
    files = {"kpis": folder / KPIS_FILE, "json": folder / SWEEP_JSON, "runs": folder / RUNS_DIR}
    files.update({f"model_{k}": folder / v["file"] for k, v in model_info.items()})
    timings["total_s"] = time.perf_counter() - w0
    ledger.save()
    if report:
        try:
            from mvmpc.report.html import write_html_report

            files["html"] = write_html_report(folder)
        except Exception as exc:  # the results are safe; say why the page is missing
            prov["report_error"] = f"{type(exc).__name__}: {exc}"
            ledger.save()
    ledger.reraise()
    return SweepResult(status=ledger.status, table=table, counts=c, files=files,
                       timings=timings, scheduler=sched)


def _sweep_inputs(spec: SweepSpec | str | Path, net: Any, config: Any,
                  ) -> tuple[SweepSpec, SweepSpec, dict[str, Any] | None, SweepNet | None]:
    """The validated spec (read from its file when given a path: ``spec_file`` names it with its
    sha256), the spec the runs use (resolved on a user's net) and that net's set-up, if any."""
    spec_file: dict[str, Any] | None = None
    base_dir = None
    label = "<sweep>"
    if not isinstance(spec, SweepSpec):
        spec_file = {"path": str(Path(spec).resolve()), "sha256": None}
        label = str(spec)
        spec = load_sweep_spec(spec, user_net=net is not None)
        spec_file["sha256"] = file_sha256(spec_file["path"])
        base_dir = Path(spec_file["path"]).parent
    if config is not None and net is None and spec.net is None:
        raise ValueError("--config needs a user's net (--net, or net: in the sweep file)")
    user_net: SweepNet | None = None
    run_spec = spec
    if net is not None or spec.net is not None:
        from mvmpc.studies.sweep_net import prepare_sweep_net

        user_net, run_spec = prepare_sweep_net(spec, net=net, config=config, base_dir=base_dir,
                                               label=label)
    return spec, run_spec, spec_file, user_net


def _sweep_provenance(spec: SweepSpec, spec_file: dict[str, Any] | None, folder: Path,
                      sched: Mapping[str, Any], force: bool, network: dict[str, Any] | None,
                      model_info: dict[str, Any]) -> dict[str, Any]:
    """:func:`~mvmpc.scenarios.provenance.provenance` of a sweep, with its model files."""
    prov = provenance(
        {"spec": spec.dump(), "spec_file": spec_file, "out_dir": str(folder),
         "scheduler": sched, "force": force, **({} if network is None else {"network": network})},
        model_path=folder / model_info["pf"]["file"] if "pf" in model_info else None,
        seed={"sweep": spec.seed, **{f"identification_{k}": v["seeds"]
                                     for k, v in model_info.items() if v["seeds"]}},
    )
    prov["model_files"] = model_info
    return prov


def _probe_scheduler(address: str, timeout_s: float) -> dict[str, Any]:
    """The ``identity`` of the Dask server at ``address``, asked under a hard deadline.

    ``Client(address, timeout=...)`` bounds the TCP connection only: a server that accepts it but
    is not Dask (an HTTP server, say) keeps it waiting for ever, and a foreign reply can be read
    as a frame length of exabytes (MemoryError). Asking in a fresh event loop of a helper thread
    (the caller may run a loop of its own) with ``asyncio.wait_for`` bounds every case.
    """
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from distributed.core import rpc

    async def ask() -> dict[str, Any]:
        async with rpc(address, timeout=timeout_s) as r:
            return await r.identity()

    async def bounded() -> dict[str, Any]:
        return await asyncio.wait_for(ask(), timeout_s)

    with ThreadPoolExecutor(1, thread_name_prefix="mvmpc-probe") as pool:
        return pool.submit(asyncio.run, bounded()).result()


def _connect(address: str, timeout_s: float = 20.0) -> Any:
    """A :class:`distributed.Client` of the scheduler at ``address``; ValueError (naming the
    address) if no Dask scheduler answers within ``timeout_s`` (s)."""
    from distributed import Client

    def fail(exc: BaseException | str) -> ValueError:
        why = exc if isinstance(exc, str) else f"{type(exc).__name__}: {str(exc) or 'no answer'}"
        return ValueError(f"--scheduler {address}: cannot connect to a Dask scheduler within "
                          f"{timeout_s:g} s ({why})")

    try:  # any failure here means "no usable scheduler at that address": a user error
        info = _probe_scheduler(address, timeout_s)
    except Exception as exc:
        raise fail(exc) from None
    kind = info.get("type") if isinstance(info, dict) else None
    if kind != "Scheduler":
        raise fail(f"the server there is a {kind or 'non-Dask service'}, not a scheduler")
    try:
        return Client(address, timeout=f"{timeout_s}s")
    except Exception as exc:
        raise fail(exc) from None


def _run_dask(pending: Sequence[SweepScenario], shared: SharedInputs, scheduler: str | None,
              sched: dict[str, Any], timings: dict[str, float],
              finished: Callable[[SweepScenario, dict[str, Any]], None],
              mark_submit: Callable[[], None], connect_timeout_s: float = 20.0) -> None:
    """Run ``pending`` on Dask: one task per scenario, results handled as they complete.

    Whatever stops it (Ctrl-C, an exception of ``finished``), the submitted futures are
    cancelled and the client and the local cluster (its worker processes) are closed.
    """
    from distributed import Client, LocalCluster, as_completed

    t0 = time.perf_counter()
    cluster = None
    client = None
    futures = []
    try:  # the cluster is closed even if Ctrl-C comes while the client starts
        if scheduler is None:
            cluster = LocalCluster(n_workers=int(sched["n_workers"]), threads_per_worker=1,
                                   processes=True, dashboard_address=None,
                                   silence_logs=logging.ERROR)
            client = Client(cluster)
        else:
            client = _connect(scheduler, connect_timeout_s)
            sched["n_workers"] = len(client.scheduler_info().get("workers", {}))
        timings["cluster_start_s"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        if shared.nets:  # a user's net: its plant, not the benchmark's hours
            warm = client.run(warm_worker, [], pending[0].plant, shared.net(pending[0].hour))
        else:
            hours = list(dict.fromkeys(sc.hour for sc in pending))
            warm = client.run(warm_worker, hours, pending[0].plant)
        timings["worker_warmup_s"] = time.perf_counter() - t1
        timings["worker_warmup_max_s"] = max(warm.values(), default=0.0)
        shared_f = client.scatter(shared, broadcast=True, hash=False)
        token = uuid.uuid4().hex[:8]
        by_key: dict[str, SweepScenario] = {}
        mark_submit()
        for sc in pending:
            key = f"mvmpc-sweep-{sc.scenario_id}-{token}"
            by_key[key] = sc
            futures.append(client.submit(run_scenario, sc, shared_f, key=key, pure=False))
        for fut in as_completed(futures):
            sc = by_key[fut.key]
            if fut.status == "finished":
                row = fut.result()
            else:  # the task itself could not run (worker died, unpicklable input, ...)
                exc = fut.exception()
                row = {"status": "error", "error_type": type(exc).__name__,
                       "error": str(exc), "traceback": "".join(
                           traceback.format_exception(exc, limit=30))}
            fut.release()
            finished(sc, row)
    except BaseException:
        if client is not None and futures:
            client.cancel(futures)
        raise
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()

