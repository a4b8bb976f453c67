"""Reproduce the paper's experiments end to end: identify at 7am, compute the OPF references, run
Experiments 1 and 2 in closed loop, and write time series, KPIs, figures and a short report.

Two controller settings are run side by side:

* ``paper``: the paper's MPC exactly (Section III): N = 10, Nu = 2, Q = 10 I, R = 0.1 I,
  mu1 = mu2 = 1000, purely quadratic slack penalty (``lam = 0``);
* ``exact``: the same MPC with mvmpc's default exact-penalty term (``lam = 1000``), which keeps the
  slacks at zero whenever the DGs can meet the band (see :mod:`mvmpc.control.mpc`).

The paper's figures are drawn from the ``paper`` runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mvmpc.control.mpc import MPCConfig
from mvmpc.control.oltc import OLTCConfig
from mvmpc.control.opf import OPFResult
from mvmpc.identification.model import ImpulseResponseModel
from mvmpc.identification.run import IdentifyResult, identify_benchmark
from mvmpc.network import HOURS, benchmark_net, control_setup
from mvmpc.report.fork_split import wait_child
from mvmpc.scenarios.closed_loop import ClosedLoopResult, ClosedLoopSpec, run_closed_loop
from mvmpc.scenarios.experiments import (
    EXPERIMENT1_DURATION_S,
    EXPERIMENT2_DURATION_S,
    EXPERIMENT2_DWELL_TIME_S,
    experiment1_events,
    experiment2_events,
)
from mvmpc.scenarios.provenance import package_versions, provenance, write_json_atomic
from mvmpc.studies.kernel_warmup import compile_beside
from mvmpc.studies.ledger import RunLedger, now_utc, write_csv_atomic
from mvmpc.studies.opf_beside import opf_beside
from mvmpc.studies.parallel import Outcome, check_workers, prestart, run_jobs
from mvmpc.studies.result_store import Origins, ResultStore, StoreKey, identification_key

CONTROLLERS: dict[str, MPCConfig] = {
    "paper": MPCConfig(lam=0.0),
    "exact": MPCConfig(),
}


@dataclass(frozen=True)
class ReproductionPlan:
    """Which runs a reproduction makes (all of them by default)."""

    hours: tuple[str, ...] = HOURS
    controllers: tuple[str, ...] = ("paper", "exact")
    experiment1_duration_s: float = EXPERIMENT1_DURATION_S
    experiment2_duration_s: float = EXPERIMENT2_DURATION_S
    experiment2: bool = True

    def specs(self) -> list[ClosedLoopSpec]:
        """The closed-loop runs, Experiment 1 at every hour, then Experiment 2 without/with OLTC."""
        out = []
        for c in self.controllers:
            mpc = CONTROLLERS[c]
            for h in self.hours:
                out.append(ClosedLoopSpec(
                    name=f"exp1_{h}_{c}", hour=h, duration_s=self.experiment1_duration_s,
                    events=tuple(experiment1_events()), mpc=mpc,
                ))
            if self.experiment2:
                for with_oltc in (False, True):
                    tag = "oltc" if with_oltc else "no_oltc"
                    out.append(ClosedLoopSpec(
                        name=f"exp2_{tag}_{c}", hour="7am",
                        duration_s=self.experiment2_duration_s,
                        events=tuple(experiment2_events()), mpc=mpc, oltc_logic=with_oltc,
                        oltc=OLTCConfig(dwell_time_s=EXPERIMENT2_DWELL_TIME_S),
                    ))
        return out


def reproduce(
    out_dir: str | Path,
    *,
    plan: ReproductionPlan | None = None,
    model_path: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
    figures: bool = True,
    workers: int = 1,
    figure_mode: str = "child",
    store: ResultStore | None = None,
) -> dict:
    """Run the reproduction and write everything under ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Output folder; gets ``model_7am.npz``, ``identification.json``, one folder per run with
        ``timeseries.csv``, ``summary.json``, ``fig*.png`` and ``report.md``.
    plan : ReproductionPlan, optional
    model_path : path, optional
        Use this impulse-response model instead of identifying one.
    progress : callable, optional
        Called with a short label before each stage (progress bars): ``closed-loop runs`` as
        they start, then one per run (with ``workers`` > 1 as each run ends).
    figures : bool
        Draw the PNG figures.
    workers : int
        Local processes for the closed-loop runs (1: in this process, one after the other;
        :mod:`mvmpc.studies.parallel`); with more, one more solves the OPFs beside the
        identification (:mod:`mvmpc.studies.opf_beside`). The KPIs are the same either way,
        wall-clock times excepted.
    figure_mode : str, default "child"
        When the figures are drawn (:data:`~mvmpc.studies.reproduce_figures.FIGURE_MODES`,
        :class:`~mvmpc.studies.reproduce_figures.FigureWriter`): ``"after"`` the runs,
        ``"thread"`` (a background thread as each run finishes) or ``"child"`` (a forked child
        process per finished run). ``"child"``: in-process runs and a thread share the
        GIL, a child draws on the other core (``mvmpc bench reproduce`` measures the modes);
        with ``workers`` > 1 a thread left 1.3-2.1 s of figures and reports after the runs and
        children 0.7-1.1 s (three reproductions each, alternating). Same files either way.
    store : ResultStore, optional
        Where the identified model (with its held-out validation) and the OPF references are
        kept between processes (:mod:`mvmpc.studies.result_store`): found there, they are not
        computed again. Default None: computed (and kept only in this process's caches).
        ``summary.json``'s ``result_store`` says which came from it.

    Returns
    -------
    dict
        The content of ``summary.json``.

    Notes
    -----
    Nothing is lost on an interruption: each run's ``timeseries.csv`` and KPI entry are written
    as soon as the run finishes, and ``summary.json`` is rewritten atomically after every run
    (:class:`~mvmpc.studies.ledger.RunLedger`) with ``status`` (``running``, ``complete``,
    ``interrupted`` or ``failed``), ``finished``, ``pending``, ``failed``, ``failures`` (per run
    the error) and ``provenance`` (:func:`mvmpc.scenarios.provenance.provenance`: versions, git
    commit, plan, identification seeds, the model file's sha256). A run that raises is recorded
    as failed and the next one runs; on ``KeyboardInterrupt`` the figures and reports of the
    finished runs are still written, then the interrupt is re-raised. Failures of the figure and
    report writers are recorded in ``write_errors``.
    """
    workers = check_workers(workers)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plan = plan or ReproductionPlan()
    setup = control_setup()
    note = progress or (lambda _label: None)
    w0, started = time.perf_counter(), now_utc()
    specs = plan.specs()
    # the workers' fork server starts beside the identification (one run: no worker); in one
    # process, a child compiles the OPF's and the QP's kernels there if this process lacks them
    prestart(workers if len(specs) > 1 else 1)
    compiling = compile_beside(benchmark_net(specs[0].hour), setup) if workers == 1 else None
    try:
        inputs = _inputs(out, model_path, setup, specs, workers if len(specs) > 1 else 1, note,
                         store)
    finally:
        if compiling is not None:  # finished during the identification, else not needed now
            wait_child(compiling, 0.0)
    model, ident, refs = inputs.model, inputs.ident, inputs.refs
    seeds = {k: ident.get(k) for k in ("seed", "validation_seed")}
    mpc = {c: _mpc_dict(CONTROLLERS[c]) for c in plan.controllers}
    prov = provenance(
        {"plan": plan, "specs": [s.name for s in specs], "out_dir": str(out),
         "model_path": None if model_path is None else str(model_path),
         "identified": ident["identified"], "mpc": mpc, "workers": workers,
         "result_store": None if store is None else str(store.root)},
        model_path=inputs.model_file, seed=seeds,
    )
    ledger = RunLedger(out / "summary.json", jobs=[s.name for s in specs], provenance=prov,
                       t0=w0, started_utc=started, fields={
                           "finished_utc": None, "runs": {}, "identification": ident,
                           "versions": package_versions(), "mpc": mpc,
                           "result_store": inputs.from_store})
    summary = ledger.state
    ledger.save()
    writer = None
    if figures:
        from mvmpc.studies.reproduce_figures import FigureWriter

        writer = FigureWriter(out, setup, mode=figure_mode)
    runs = _Runs(out, ledger, setup, note, workers > 1, writer)
    try:
        with ledger.interruptible():
            shared = _Shared(model, setup, refs, inputs.nets if workers > 1 else None)
            # with workers the runs' labels come as they end: this one marks their start, so
            # that the OPF stage ends when its last reference has come
            note("closed-loop runs")
            run_jobs(_run_spec, specs, shared, workers=workers,
                     on_start=runs.start, on_done=runs.done, on_interrupt=runs.interrupted)
            # the runs' order in summary.json is the plan's, whatever order they finished in
            summary["runs"] = {s.name: summary["runs"][s.name] for s in specs
                               if s.name in summary["runs"]}
            ledger.close()
        note("held-out validation")  # it ran beside the OPF and the runs
        _validated(out, summary, inputs)
        ledger.save()
        with ledger.interruptible("figures and reports"):
            _finish(out, summary, {s.name: runs.results[s.name] for s in specs
                                   if s.name in runs.results}, setup, note, writer)
    finally:
        if writer is not None:  # stops its thread whatever happened above
            writer.close()
    summary["finished_utc"] = now_utc()
    ledger.save()
    ledger.reraise()
    return summary


#: The reproduction's identification (:func:`~mvmpc.identification.run.identify_benchmark`).
_IDENTIFY = {"method": "step", "input_kind": "pf", "validate": True}


@dataclass
class _Inputs:
    """What every run needs, and where it came from.

    Attributes
    ----------
    model : ImpulseResponseModel
        The 7am model.
    ident : dict
        Its ``identification.json`` entry.
    model_file : Path
        Its file (given, or written in the output folder).
    ident_res : IdentifyResult or None
        The identification made here, its held-out validation possibly still running; None
        with a given or stored model.
    nets : dict
        Per hour, the benchmark net.
    refs : dict
        Per hour, the OPF references.
    from_store : dict
        The store's ``dir``, and ``"loaded"`` or ``"computed"`` for ``identification pf 7am``
        and each ``OPF pf <hour>`` (``store`` given); None without a store.
    store : ResultStore or None
    ident_key : StoreKey or None
        The identification's key in ``store``: where ``ident_res``, once validated, is kept.
    """

    model: ImpulseResponseModel
    ident: dict
    model_file: Path
    ident_res: IdentifyResult | None
    nets: dict[str, Any]
    refs: dict[str, OPFResult]
    from_store: dict[str, Any] | None = None
    store: ResultStore | None = None
    ident_key: StoreKey | None = None


def _inputs(out: Path, model_path: str | Path | None, setup: Any, specs: list[ClosedLoopSpec],
            workers: int, note: Callable[[str], None], store: ResultStore | None) -> _Inputs:
    """The model (:func:`_model`) and each hour's net and OPF references: from ``store`` when
    it has them, else with workers solved by a worker process beside the identification
    (:func:`~mvmpc.studies.opf_beside.opf_beside`), with a given or stored model here."""
    hours = sorted({s.hour for s in specs}, key=HOURS.index)
    nets = {h: benchmark_net(h) for h in hours}
    cases = {h: (nets[h], setup, None) for h in hours}
    stored_model, ident_key = None, None
    if store is not None and model_path is None:
        net_7am = nets["7am"] if "7am" in nets else benchmark_net("7am")  # the model's hour
        ident_key = identification_key(store, net_7am, "7am", setup=setup, **_IDENTIFY)
        stored_model = store.load(ident_key, IdentifyResult)
    # beside an identification only: with a given or stored model a worker would start later
    beside_id = workers > 1 and model_path is None and stored_model is None
    with opf_beside(cases, workers=workers if beside_id else 1, store=store) as references:
        note("identification at 7am")
        model, ident, model_file, ident_res = _model(out, model_path, setup, stored_model)
        refs = {}
        for h in hours:
            note(f"OPF references at {h}")
            refs[h] = references(h)
    origins = Origins(store)
    if model_path is None:
        origins.add("identification", "pf", "7am", stored_model is not None)
    for h in hours:
        origins.add("OPF", "pf", h, h in references.loaded)
    return _Inputs(model, ident, model_file, ident_res, nets, refs, origins.record(), store,
                   ident_key)


def _model(out: Path, model_path: str | Path | None, setup: Any,
           stored: IdentifyResult | None = None,
           ) -> tuple[ImpulseResponseModel, dict, Path, IdentifyResult | None]:
    """The 7am model (loaded from ``model_path``, taken from ``stored``, else identified; saved
    in ``out`` unless given), its ``identification.json`` entry (written), its file, and the
    identification made here (its held-out validation still running beside the reproduction:
    :func:`_validated`)."""
    ident_res = None
    if model_path is not None:
        model = ImpulseResponseModel.load(model_path)
        ident = {"model_file": str(model_path), "identified": False}
        model_file = Path(model_path)
    else:
        if stored is not None:
            res = stored
        else:
            ident_res = res = identify_benchmark("7am", setup=setup, defer_validation=True,
                                                 **_IDENTIFY)
        model = res.model
        model_file = out / "model_7am.npz"
        model.save(model_file)
        ident = _ident_entry(res)
    write_json_atomic(out / "identification.json", ident)
    return model, ident, model_file, ident_res


def _ident_entry(res: IdentifyResult) -> dict:
    ident = res.summary()
    ident["model_file"] = "model_7am.npz"
    ident["identified"] = True
    return ident


def _validated(out: Path, summary: dict, inputs: _Inputs) -> None:
    """Wait for the held-out validation and write it into ``identification.json`` and the
    summary (a failed validation is recorded there, the reproduction goes on); a validated
    identification is then kept in the store (if any)."""
    res = inputs.ident_res
    if res is None:
        return
    try:
        done = res.resolved()
    except Exception as exc:  # the fit is a report, not a result the runs depend on
        ident = _ident_entry(res)
        ident["validation"] = {"error": f"{type(exc).__name__}: {exc}"}
    else:
        ident = _ident_entry(done)
        if inputs.store is not None and inputs.ident_key is not None:
            inputs.store.save(inputs.ident_key, done)
    summary["identification"] = ident
    write_json_atomic(out / "identification.json", ident)


@dataclass(frozen=True)
class _Shared:
    """What every run needs: sent once to each worker process. ``nets`` (per hour, the
    benchmark net as :func:`~mvmpc.network.benchmark_net` gives it) spares each worker building
    the nets again (about 0.4-0.7 s each); None: the runs build them."""

    model: ImpulseResponseModel
    setup: Any
    references: dict[str, OPFResult]
    nets: dict[str, Any] | None = None


def _run_spec(spec: ClosedLoopSpec, shared: _Shared) -> ClosedLoopResult:
    """One closed-loop run (module level, so that a worker process can run it); with
    ``shared.nets``, on the hour's shared net (the plant works on its own copy)."""
    if shared.nets is not None and spec.net is None:
        spec = replace(spec, net=shared.nets[spec.hour])
    return run_closed_loop(spec, shared.model, shared.setup,
                           references=shared.references[spec.hour])


@dataclass
class _Runs:
    """The closed-loop runs as they finish, collected in this process: each run's
    ``timeseries.csv`` and ``summary.json`` entry written at once, its figures handed to the
    figure writer (if any)."""

    out: Path
    ledger: RunLedger
    setup: Any
    note: Callable[[str], None]
    parallel: bool
    writer: Any = None
    results: dict[str, ClosedLoopResult] = field(default_factory=dict)

    def start(self, spec: ClosedLoopSpec) -> None:
        self.ledger.start(spec.name)
        self.note(spec.name)

    def done(self, spec: ClosedLoopSpec, outcome: Outcome) -> None:
        ledger = self.ledger
        if self.parallel:
            self.note(spec.name)
        if not outcome.ok:
            ledger.fail(spec.name, record=outcome.record())
            return
        with ledger.job(spec.name):
            res = outcome.value
            run_dir = self.out / spec.name
            run_dir.mkdir(exist_ok=True)
            write_csv_atomic(res.frame, run_dir / "timeseries.csv")
            ledger.state["runs"][spec.name] = _run_summary(spec, res, self.setup)
            self.results[spec.name] = res
            if self.writer is not None:
                self.writer.add(spec.name, res)

    def interrupted(self, running: list[ClosedLoopSpec]) -> None:
        self.ledger.current = ", ".join(s.name for s in running) or None


def _run_summary(spec: ClosedLoopSpec, res: ClosedLoopResult, setup: Any) -> dict:
    """The KPI entry of one run in ``summary.json``."""
    from mvmpc.report.kpis import run_kpis

    k = run_kpis(res.frame, setup)
    k.update({
        "status": res.status, "error": res.error, "wall_s": res.wall_s,
        "hour": spec.hour, "controller": _controller_name(spec.mpc),
        "oltc_logic": spec.oltc_logic, "fallbacks": res.n_fallbacks,
        "references": {
            "status": res.references.status, "message": res.references.message,
            "v_ref_pu": res.references.v_ref_pu, "pf_ref": res.references.pf_ref,
        },
    })
    return k


def _finish(out: Path, summary: dict, results: dict[str, ClosedLoopResult], setup, note,
            figures: Any) -> None:
    """Figures (``figures``: the :class:`~mvmpc.studies.reproduce_figures.FigureWriter` of the
    runs, or None), ``report.md`` and ``report.html`` of the
    finished runs; a writer that fails is recorded in ``summary["write_errors"]`` and does not
    stop the others."""
    errors = summary["write_errors"]

    def guarded(label: str, fn) -> None:
        try:
            fn()
        except Exception as exc:  # a broken figure or report must not lose the results
            errors[label] = f"{type(exc).__name__}: {exc}"

    if figures is not None:
        note("figures")  # all of them, or what is left to draw after the last run
        guarded("figures", figures.finish)
    note("report")

    def md() -> None:
        from mvmpc.studies.reproduce_report import write_report

        write_report(out, summary, results)

    guarded("report.md", md)
    note("HTML report")

    def html() -> None:
        from mvmpc.report.html import write_html_report

        write_html_report(out)

    guarded("report.html", html)


def _controller_name(cfg: MPCConfig) -> str:
    for name, c in CONTROLLERS.items():
        if c == cfg:
            return name
    return "custom"


def _mpc_dict(cfg: MPCConfig) -> dict:
    from dataclasses import asdict

    return asdict(cfg)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def short_plan() -> ReproductionPlan:
    """A reduced plan for tests: 7am only, Experiment 1 for 300 s, paper controller."""
    return replace(ReproductionPlan(), hours=("7am",), controllers=("paper",),
                   experiment1_duration_s=300.0, experiment2=False)
