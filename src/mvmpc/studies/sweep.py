"""Run a sweep (:mod:`mvmpc.studies.sweep_spec`) in parallel on Dask and collect per-run KPIs.

:func:`sweep` expands the spec into scenarios (sample × operating point × strategy), skips those
that already have an ``ok`` result in the folder, identifies the models it needs once on the
client (saved in the folder with their sha256, shipped to the workers once), computes the OPF
references once per operating point (both through the result store, ``store``: a new folder
takes what an earlier study on the same inputs computed), and runs one Dask task per scenario — on a
:class:`distributed.LocalCluster` (processes, one thread each) by default, on an existing cluster
with ``scheduler=ADDRESS``, or in this process with ``serial=True``. The task is
:func:`~mvmpc.studies.sweep_task.run_scenario`; :mod:`mvmpc.studies.sweep_dask` starts or reaches
the cluster and hands the results back as they complete.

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

import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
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
from mvmpc.studies.result_store import Origins, ResultStore
from mvmpc.studies.sweep_dask import connect, run_dask, scheduler_record
from mvmpc.studies.sweep_net import NET_OP, SweepNet
from mvmpc.studies.sweep_scenarios import SweepScenario, expand
from mvmpc.studies.sweep_spec import MODEL_KINDS, SweepSpec, load_sweep_spec, model_kind
from mvmpc.studies.sweep_task import (
    SharedInputs,
    _benchmark,
    run_scenario,
    simulate_scenario,
    warm_worker,
)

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
            note: Callable[[str], None], user_net: SweepNet | None, origins: Origins,
            ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The models the strategies need: read from the folder, else taken from the store of
    ``origins`` or identified (at 7am; on a user's net at ``base``, its file named with the
    net's key), and saved in the folder. ``force`` identifies them anew, the store neither read
    nor written."""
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
            note(f"identification at {op} ({kind} inputs)")
            net = _benchmark(op) if user_net is None else user_net.nets[NET_OP]
            res, loaded = origins.identification(net, op, setup=setup, input_kind=kind,
                                                 use_store=not force)
            models[kind] = res.model
            res.model.save(path)
            identified = not loaded
            seeds = res.seeds()
        info[kind] = {"file": path.name, "sha256": file_sha256(path),
                      "content_sha256": models[kind].content_hash(),
                      "identified_now": identified, "seeds": seeds,
                      "method": "step", "operating_point": op}
    return models, info


def _references(pending: Sequence[SweepScenario], setup: ControlSetup,
                note: Callable[[str], None], nets: Mapping[str, Any] | None,
                origins: Origins) -> tuple[dict[str, Any], dict[str, Any]]:
    """OPF references per hour, only for the hours where a pending scenario needs them (its
    registry entry's ``needs.references`` / ``needs.q_references``), on ``nets`` (a user's
    net per operating point) or the benchmark; through the store of ``origins``."""
    from mvmpc.control.opf import OPFConfig
    from mvmpc.studies.strategies import REGISTRY

    at = (lambda h: nets[h]) if nets else _benchmark

    def solve(kind: str, hour: str, config: Any = None) -> Any:
        return origins.opf(at(hour), setup, kind, hour, config)[0]

    refs: dict[str, Any] = {}
    q_refs: dict[str, Any] = {}
    for sc in pending:
        needs = REGISTRY[sc.strategy].needs
        if needs.references and sc.hour not in refs:
            note(f"OPF references at {sc.hour}")
            refs[sc.hour] = solve("pf", sc.hour)
        if needs.q_references and sc.hour not in q_refs:
            note(f"Q-mode OPF references at {sc.hour}")
            q_refs[sc.hour] = solve("q", sc.hour, OPFConfig(q_mode="capability"))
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


class _Arrivals:
    """The results of a sweep call as they arrive: each written at once to
    ``runs/<scenario_id>.parquet``, the progress bar or callback told, ``sweep.json`` saved
    (throttled)."""

    def __init__(self, spec: SweepSpec, folder: Path, columns: list[str],
                 results: dict[str, dict[str, Any]], timings: dict[str, float],
                 ledger: RunLedger, n_pending: int, progress: bool | ProgressFn | None) -> None:
        self.spec, self.folder, self.columns = spec, folder, columns
        self.results, self.timings, self.ledger = results, timings, ledger
        self.n_pending, self.progress = n_pending, progress
        self.bar = None
        if progress is True:
            from tqdm import tqdm

            self.bar = tqdm(total=n_pending, desc=f"sweep {spec.name}", unit="run", leave=True,
                            dynamic_ncols=True)
        self.done = 0
        # when the first task is handed out (after the cluster start): throughput is counted
        # from here
        self.submitted_at = time.perf_counter()

    def mark_submit(self) -> None:
        self.submitted_at = time.perf_counter()

    def finished(self, sc: SweepScenario, row: dict[str, Any]) -> None:
        row["finished_utc"] = now_utc()
        self.results[sc.scenario_id] = row
        full = _full_row(sc, self.spec, row)
        write_parquet_atomic(_table([full], self.columns), self.folder / RUNS_DIR /
                             f"{sc.scenario_id}.parquet")
        self.done += 1
        if self.done == 1:
            self.timings["first_result_s"] = time.perf_counter() - self.submitted_at
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(f"{sc.strategy} {sc.hour} #{sc.sample}: {row['status']}")
        elif callable(self.progress):
            self.progress(self.done, self.n_pending, full)
        self.ledger.save(throttle_s=5.0)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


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
    store: ResultStore | None = None,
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
    store : ResultStore, optional
        Where the identified models (when the folder has none) and the OPF references are
        taken from and kept between runs (:mod:`mvmpc.studies.result_store`; the CLI's
        default folder); None computes them and keeps nothing but the folder's model files.
        ``sweep.json``'s provenance (``result_store``) says what was loaded.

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
    sched = scheduler_record(n_workers, serial, scheduler, connect_timeout_s)
    spec, run_spec, spec_file, user_net = _sweep_inputs(spec, net, config)
    from mvmpc.network import control_setup

    say = note or (lambda _label: None)
    if scheduler is not None:  # fail before the set-up if the scheduler is not there
        connect(scheduler, connect_timeout_s).close()
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RUNS_DIR).mkdir(exist_ok=True)
    setup = control_setup() if user_net is None else user_net.setup

    origins = Origins(store)
    models, model_info = _models(run_spec, folder, setup, force, say, user_net, origins)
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
    refs, q_refs = _references(pending, setup, say, user_net.nets if user_net else None,
                               origins)
    on_net: dict[str, Any] = {} if user_net is None else {
        "nets": user_net.nets, "assessed": user_net.assessed, "recorded": user_net.recorded,
        "oltc": user_net.oltc, "other_dgs": user_net.user.spec.other_dgs}
    shared = SharedInputs(setup=setup, models=models, references=refs, q_references=q_refs,
                          factories=dict(factories) if factories else None, **on_net)
    timings: dict[str, float] = {"setup_s": time.perf_counter() - w0}
    network = None if user_net is None else user_net.record()
    prov = _sweep_provenance(spec, spec_file, folder, sched, force, network, model_info)
    prov["result_store"] = origins.record()
    record = _SweepRecord(spec, spec_file, scenarios, results, len(pending), stale, timings,
                          sched, prov, param_cols, started, network)
    counts = record.counts
    ledger = RunLedger(folder / SWEEP_JSON, provenance=prov, render=record.document, t0=w0,
                       started_utc=started)
    ledger.save()
    got = _Arrivals(spec, folder, columns, results, timings, ledger, len(pending), progress)
    try:
        with ledger.interruptible():
            if pending and serial:
                got.mark_submit()
                for sc in pending:
                    got.finished(sc, run_scenario(sc, shared))
            elif pending:
                run_dask(pending, shared, scheduler, sched, timings, got.finished,
                         got.mark_submit, connect_timeout_s)
            ledger.status = "complete"
    finally:
        got.close()
    if pending and got.done:
        timings["run_s"] = time.perf_counter() - got.submitted_at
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
