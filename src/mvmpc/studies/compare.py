"""Compare the paper's MPC with the baselines a DSO would run, on the same plant and disturbances.

:func:`compare` runs every strategy on Experiment 1 (Table 1) at the four hours and on Experiment 2
(loads N03 and N18 disconnected at 180 s) at 7am, each on the benchmark plant through
:func:`mvmpc.scenarios.closed_loop.run_controller`, and writes ``compare.csv``, ``compare.md``,
one KPI bar chart per run (``kpis_<run>.png``), one N18 overlay per run (``n18_<run>.png``),
``compare_traces.csv`` (per run and strategy the N18 voltage, the run's worst MV bus voltage and
the tap position, 1-s samples; :data:`TRACE_COLUMNS`), ``compare.json`` (what produced the
comparison: versions, date, runs, strategies and their settings, the verdict) and
``report.html`` (:func:`mvmpc.report.html.write_html_report`), and per run the Pareto front over
violation integral, DG reactive energy, losses and tap operations (``compare.md``, ``compare.json``
``pareto``, ``pareto_<run>.png``, a panel of ``report.html``). The verdict (a named candidate,
default mvmpc's own MPC, else the best MPC variant, wins a run when conditions (a)-(d) hold) and
the front are defined in :mod:`mvmpc.studies.verdict`; ``docs/compare.md`` states both.

The jobs (run × strategy) are independent: ``workers`` > 1 runs them on that many local processes
(:mod:`mvmpc.studies.parallel`) with the same results as the serial run, wall-clock columns
excepted. Progress, failures and interrupts are kept by :class:`~mvmpc.studies.ledger.RunLedger`;
the strategies come from the registry (:mod:`mvmpc.studies.strategies`), the writers from
:mod:`mvmpc.studies.compare_writers` and :mod:`mvmpc.studies.compare_figures`.

``compare(out, net=..., setup=..., runs=...)`` runs the same comparison on a user's pandapower net
(``mvmpc compare --net FILE.json --config FILE.yaml``, :mod:`mvmpc.studies.compare_config`,
``docs/networks.md``): one operating point ``base``, voltages assessed on its MV buses,
``worst_<run>.png`` (worst controlled bus) instead of the N18 overlays, and the strategies that do
not apply (their declared needs unmet: ``mpc_scheduled`` needs the four hours, ``relay`` an OLTC)
skipped with their reason. The strategies on a model identified on the plant (the paper's MPC
variants: ``Needs(pf_model)``, ``Needs(q_model)``) run there only when named
(``--strategies auto,mpc_paper`` or ``all``, :data:`STRATEGY_GROUPS`): their step identification
is most of the cost on a large net (one experiment per manipulated DG and per measured DG's P and
Q), so by default they are skipped with that cost as the reason (``docs/networks.md``).

Strategies (:data:`~mvmpc.studies.strategies.STRATEGIES`, the registry's defaults)
------------------------------------------------------------------------------------
``no_control``
    every DG at unity power factor, OLTC fixed (:class:`~mvmpc.control.local_laws.NoControl`);
``fixed_pf_0.95``
    the local DGs at a fixed absorbing power factor of 0.95;
``cosphi_p``
    the local DGs on the cos φ(P) characteristic (1 up to 0.5 Pn, 0.9 absorbing at Pn);
``qu_ieee1547`` / ``qu_eu``
    the local DGs on Q(U): IEEE 1547-2018 category B default, and the European-style linear
    curve (±0.33 p.u. at 0.93 / 1.07 p.u.), both with a 5-s open-loop response time;
``relay``
    a conventional busbar OLTC relay (N02, 1.00 ± 0.0125 p.u., 30 s delay), DGs at unity;
``mpc_paper``
    the paper's MPC (``MPCConfig(lam=0.0)``) with the slack-driven OLTC logic, Ts = 75 s;
``mpc_exact``
    the same with mvmpc's default exact-penalty slack (``MPCConfig()``), OLTC logic Ts = 75 s;
``mpc_smooth``
    ``mpc_exact`` with move suppression (``r_delta`` = :data:`R_DELTA_SMOOTH`), the "simple
    filtering action" the paper suggests against its oscillations;
``mpc_per_node``
    ``mpc_exact`` with one slack pair per controlled node and the per-node OLTC logic (the paper's
    future work);
``mpc_scheduled``
    gain scheduling (the paper's future work): pf models identified at all four hours, the
    nearest operating point by measured DG active power picked with hysteresis and dwell
    (:class:`~mvmpc.control.scheduling.ScheduledMPCController`);
``mpc_q``
    Q-mode: the inputs are the DGs' reactive powers (p.u. of rating, both directions, within the
    capability circle at the measured P), model identified in Q at 7am, OPF references over the
    capability (:class:`~mvmpc.control.mpc_controller.QModeMPCController`);
``mpc_q_best``
    Q-mode with move suppression and per-node slacks: the combination of the improvements.

Choices (all stated again in ``compare.md``):

* **Which DGs the local laws drive.** The MPC manipulates DG4-DG8 only (DG1-DG3 are the paper's
  measured disturbances, at unity power factor). The local laws drive the same five DGs by default
  (``local_dgs``), so every strategy has the same actuators; DG2 sits at N18, so a law on all
  eight DGs would act on N18 directly, which the MPC is not allowed to.
* **OLTC logic for both MPC variants in every run**, Experiment 1 included, with the paper's
  Experiment 2 dwell time Ts = 75 s: a DSO would not switch it off, and it makes the tap count
  comparable with the relay's. (The paper's Experiment 1 figures show no tap action; with the OLTC
  logic on, the paper MPC's leaking slacks may move the tap where the paper did not.)
* One impulse-response model identified at 7am (step method) for every hour, as in the paper;
  OPF references per hour.

KPIs (one row of ``compare.csv`` per strategy × run)
----------------------------------------------------
Voltages are assessed on **all MV buses N02-N32** (what a DSO is held to), not only the eleven
controlled nodes (``violation_integral_ctrl_pus`` gives those):

``violation_integral_pus``
    ∫ Σ_buses max(0, V − 1.1, 0.9 − V) dt (p.u.·s), exact for the piecewise-linear recording
    (:func:`mvmpc.report.kpis.run_kpis`);
``time_outside_s``
    time with any MV bus outside [0.9, 1.1] p.u. by more than :data:`OUTSIDE_TOL_PU` = 1e-4 p.u.
    (2 V at 20 kV, the slack KPI's threshold) (s): a voltage held *on* a bound by an MPC sits
    there up to solver round-off (1e-12 p.u.), which is not time outside;
    ``time_outside_strict_s`` is the same without the tolerance;
``max_violation_pu``
    largest distance outside the band (p.u., 0 if always inside);
``max_abs_dev_pu``
    largest |V − 1| over the MV buses (p.u.);
``tap_operations``
    executed tap changes;
``losses_mwh``
    ∫ ``losses_mw`` dt, trapezoid, over the run (MWh);
``dg_q_energy_mvarh``
    ∫ Σ_all eight DGs |Q| dt (Mvarh);
``slack_time_s``
    time with an MPC slack above 1e-4 p.u. (s; NaN for strategies without slacks);
``step_time_median_us``
    median wall time of one controller step (µs);
``osc_reversals``
    oscillation metric: for each DG the strategy commands, the number of **direction reversals
    of its reactive-power command** over the last :data:`OSC_WINDOW_S` = 200 s of the run,
    counted with a hysteresis of :data:`OSC_HYSTERESIS` = 1e-3 in the command's own unit (power
    factor for pf references, p.u. of rating for Q references): a reversal is counted when the
    command, after rising (falling), falls (rises) more than 1e-3 below (above) its running
    extremum. The column holds the largest count over the DGs; a run **oscillates** when it is
    >= :data:`OSC_LIMIT` = 3 (a single overshoot-and-settle gives at most 2);
``pf_tv``
    total variation Σ_DG Σ_k |pf_k − pf_{k−1}| of the pf commands over the same window (-);
plus ``violation_integral_ctrl_pus``, ``v_max_pu``, ``v_min_pu``, ``n18_max_pu``,
``n18_final_pu``, ``fallbacks``, ``status``, ``error``, ``wall_s``.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from mvmpc.control.local_laws import dg_terminals
from mvmpc.control.opf import OPFConfig, OPFResult, opf_references
from mvmpc.network import HOURS, benchmark_net, control_setup
from mvmpc.network.benchmark import OLTC_NAME
from mvmpc.network.control_setup import ControlSetup
from mvmpc.scenarios.closed_loop import ClosedLoopSpec, run_controller
from mvmpc.scenarios.experiments import (
    EXPERIMENT1_DURATION_S,
    EXPERIMENT2_DURATION_S,
    experiment1_events,
    experiment2_events,
)
from mvmpc.scenarios.provenance import file_sha256, package_versions, provenance, write_json_atomic
from mvmpc.studies.compare_figures import plot_bus, plot_kpis, plot_n18
from mvmpc.studies.compare_kpis import (
    MV_BUSES,
    OSC_HYSTERESIS,
    OSC_LIMIT,
    OSC_WINDOW_S,
    OUTSIDE_TOL_PU,
    CommandLog,
    kpi_row,
    reversals,
)
from mvmpc.studies.compare_study import CompareStudy, user_study
from mvmpc.studies.compare_writers import (
    CSV_COLUMNS,
    TRACE_COLUMNS,
    compare_md,
    controller_settings,
    kpi_table,
    plain_json,
    traces_frame,
    worst_node,
)
from mvmpc.studies.ledger import RunLedger, now_utc, write_csv_atomic
from mvmpc.studies.parallel import Outcome, check_picklable, check_workers, run_jobs
from mvmpc.studies.strategies import (
    LOCAL_STRATEGIES,
    MPC_STRATEGIES,
    OTHER_DG_LAWS,
    R_DELTA_SMOOTH,
    REGISTRY,
    STRATEGIES,
    STRATEGY_LABELS,
    STUDY_PLANT,
    CompareRun,
    Needs,
    OLTCInfo,
    StrategyContext,
    StrategyEntry,
    StrategyFactory,
    StudyInputs,
    build_context,
    default_strategies,
    select_strategies,
    strategy_label,
    unmet_needs,
    with_other_dgs,
)
from mvmpc.studies.verdict import (
    PARETO_OBJECTIVES,
    TIE_TOL_PUS,
    Verdict,
    explain_losses,
    pareto_front,
    verdict,
)

__all__ = [
    "CSV_COLUMNS",
    "LOCAL_STRATEGIES",
    "MPC_STRATEGIES",
    "MV_BUSES",
    "OSC_HYSTERESIS",
    "OSC_LIMIT",
    "OSC_WINDOW_S",
    "OUTSIDE_TOL_PU",
    "R_DELTA_SMOOTH",
    "STRATEGIES",
    "STRATEGY_GROUPS",
    "STRATEGY_LABELS",
    "TIE_TOL_PUS",
    "TRACE_COLUMNS",
    "CommandLog",
    "CompareRun",
    "StrategyContext",
    "Verdict",
    "compare",
    "compare_runs",
    "default_strategies",
    "explain_losses",
    "kpi_row",
    "reversals",
    "strategy_label",
    "verdict",
]


def compare_runs(hours: Sequence[str] = HOURS, *, quick: bool = False) -> list[CompareRun]:
    """Experiment 1 at each of ``hours``, then Experiment 2 at 7am.

    ``quick``: 7am only, both experiments for 200 s.

    Parameters
    ----------
    hours : sequence of str, default :data:`HOURS`
        Operating hours of Experiment 1 (a subset of :data:`HOURS`).
    quick : bool, default False
        7am only, both experiments for 200 s.
    """
    for h in hours:
        if h not in HOURS:
            raise ValueError(f"unknown hour {h!r}; choose from {HOURS}")
    if quick:
        hours, d1, d2 = ("7am",), 200.0, 200.0
    else:
        d1, d2 = EXPERIMENT1_DURATION_S, EXPERIMENT2_DURATION_S
    out = [CompareRun(f"exp1_{h}", 1, h, d1, tuple(experiment1_events())) for h in hours]
    out.append(CompareRun("exp2_7am", 2, "7am", d2, tuple(experiment2_events())))
    return out


STRATEGY_GROUPS: Mapping[str, str] = {
    "auto": "the default set of the net: the registry's defaults on the benchmark; on a user's "
            "net those without a model identified on the plant (the others are named to run)",
    "all": "every default strategy of the registry, identified-model variants included (the "
           "benchmark's set)",
}
"""Words a strategy list may contain besides registry names (``--strategies auto,mpc_paper``)."""


def _choose_strategies(
    strategies: Sequence[str] | Mapping[str, StrategyFactory | StrategyEntry] | None,
    study: CompareStudy, model: Any,
) -> tuple[dict[str, StrategyEntry], dict[str, str], str]:
    """(the entries to run, those left out of ``auto`` with the reason, how they were chosen).

    ``strategies`` None is ``["auto"]``; a list may mix registry names with the words of
    :data:`STRATEGY_GROUPS`, expanded in place (``auto``: on a user's net the defaults whose
    needs are not in ``study.not_by_default``; ``all``: every default). A given ``model`` is
    no identification: the pf-model strategies then stay in ``auto``. A mapping is taken as
    given (:func:`~mvmpc.studies.strategies.select_strategies`).
    """
    if isinstance(strategies, Mapping):
        return select_strategies(strategies), {}, "given"
    names = ["auto"] if strategies is None else (
        [strategies] if isinstance(strategies, str) else list(strategies))
    defaults = select_strategies(None)
    held = {k: v for k, v in study.not_by_default.items()
            if not (k == "pf_model" and model is not None)}
    auto = {n: e for n, e in defaults.items() if unmet_needs(e, held) is None}
    chosen: list[str] = []
    for n in names:
        group = {"auto": list(auto), "all": list(defaults)}.get(n, [n])
        chosen += [g for g in group if g not in chosen]
    words = [n for n in names if n in STRATEGY_GROUPS]
    if words:  # a group expanded: the whole in table order (a plain list keeps its order)
        chosen.sort(key=_registry_order)
    entries = select_strategies(chosen)
    left_out = {n: str(unmet_needs(e, held)) for n, e in defaults.items()
                if n not in entries and n not in auto}
    rule = ("auto" if strategies is None else "given: " + ", ".join(names))
    if "auto" in words or strategies is None:
        rule += (f" (auto: {STRATEGY_GROUPS['auto']})" if study.foreign and held else
                 " (auto: the registry's defaults)")
    return entries, left_out, rule


def _registry_order(name: str) -> int:
    """Position of ``name`` in the registry (unknown names last)."""
    order = list(REGISTRY)
    return order.index(name) if name in order else len(order)


# --------------------------------------------------------------------------------------------
# what the strategies need, prepared once
# --------------------------------------------------------------------------------------------


def _prepare(entries: Mapping[str, StrategyEntry], study: CompareStudy, model: Any,
             note: Callable[[str], None]) -> tuple[StudyInputs, dict[str, Any], str]:
    """(the study inputs, the identification seeds, the model's label)."""
    need = Needs.union(e.needs for e in entries.values())
    setup, op = study.setup, study.op_model
    seeds: dict[str, Any] = {}
    hz = f"M = {setup.impulse_response_length}, T = {setup.sampling_time_s:g} s"

    def identify(input_kind: str) -> Any:
        from mvmpc.identification.run import identify_benchmark, identify_on_net

        if study.foreign:
            res = identify_on_net(study.net, op, method="step", setup=setup, validate=False,
                                  input_kind=input_kind)
        else:
            res = identify_benchmark("7am", method="step", setup=setup, validate=False,
                                     input_kind=input_kind)
        seeds[f"{input_kind}_{op}"] = {k: res.summary().get(k)
                                       for k in ("seed", "validation_seed")}
        return res.model

    if model is None and need.pf_model:
        note(f"identification at {op}")
        model = identify("pf")
        model_label = f"impulse response identified at {op} (step method, {hz})"
    elif model is not None:
        model_label = "given"
    elif need.q_model or need.all_hours:
        what = f"Q-input impulse response at {op}" if need.q_model else (
            "pf impulse responses at each of the four hours")
        model_label = f"{what}, identified (step method, {hz})"
    else:
        model_label = "none (no strategy needs an identified model)"
    hours = list(dict.fromkeys(r.hour for r in study.runs))
    refs: dict[str, OPFResult] = {}
    if need.references or need.all_hours:
        for h in hours:
            note(f"OPF references at {h}")
            refs[h] = opf_references(study.net_at(h), setup)
    q_model = None
    q_refs: dict[str, OPFResult] = {}
    if need.q_model or need.q_references:
        if need.q_model:
            note(f"Q-mode identification at {op}")
            q_model = identify("q")
        for h in hours:
            note(f"Q-mode OPF references at {h}")
            q_refs[h] = opf_references(study.net_at(h), setup, OPFConfig(q_mode="capability"))
    models_by_hour = refs_by_hour = None
    if need.all_hours:
        from mvmpc.identification.run import identify_all_hours

        note("identification at every hour")
        models_by_hour = identify_all_hours(method="step", setup=setup)
        refs_by_hour = {h: refs.get(h) or opf_references(benchmark_net(h), setup)
                        for h in models_by_hour}
    inputs = StudyInputs(model=model, q_model=q_model, references=refs, q_references=q_refs,
                         models_by_hour=models_by_hour, references_by_hour=refs_by_hour)
    return inputs, seeds, model_label


def _save_models(out: Path, inputs: StudyInputs, op: str) -> dict[str, Any]:
    """``model_<op>.npz`` and ``model_q_<op>.npz`` with their sha256 (or why not)."""
    files: dict[str, Any] = {}
    for label, m in ((f"model_{op}.npz", inputs.model), (f"model_q_{op}.npz", inputs.q_model)):
        if m is not None and hasattr(m, "save"):
            try:
                m.save(out / label)
                files[label] = {"sha256": file_sha256(out / label)}
            except Exception as exc:  # a custom model object that cannot be saved
                files[label] = {"error": f"{type(exc).__name__}: {exc}"}
    return files


# --------------------------------------------------------------------------------------------
# one job (run × strategy); module level so that it runs in a worker process too
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Shared:
    """What every job needs: sent once to each worker process."""

    entries: Mapping[str, StrategyEntry]
    setup: ControlSetup
    nets: Mapping[str, Any]
    local_dgs: tuple[str, ...]
    inputs: StudyInputs
    oltc: OLTCInfo | tuple[OLTCInfo, ...]
    foreign: bool
    recorded: tuple[str, ...] | None
    assessed: list[str]
    other_dgs: str = "unity"


def _run_job(job: tuple[CompareRun, str], shared: _Shared) -> dict[str, Any]:
    """One strategy on one run: ``row`` (KPIs), ``frame`` (time series), ``settings``."""
    run, name = job
    entry = shared.entries[name]
    run_net = shared.nets[run.hour]
    _, ratings = dg_terminals(run_net)
    ctx = build_context(entry, run=run, setup=shared.setup, net=run_net,
                        local_dgs=shared.local_dgs, inputs=shared.inputs, oltc=shared.oltc)
    log = CommandLog(with_other_dgs(entry.factory(ctx), ctx, shared.other_dgs))
    spec = ClosedLoopSpec(name=f"{run.name}_{name}", hour=run.hour, duration_s=run.duration_s,
                          events=run.events, net=run_net if shared.foreign else None,
                          buses=shared.recorded, plant=STUDY_PLANT)
    # the references travel with the result, for the record (MPC variants only, as before)
    with_refs = entry.needs.references or entry.needs.q_references or entry.needs.all_hours
    res = run_controller(spec, log, shared.setup, references=ctx.references if with_refs else None)
    row = kpi_row(name, run, res, log, shared.setup, ratings,
                  buses=shared.assessed if shared.foreign else None)
    return {"row": row, "frame": res.frame, "settings": controller_settings(log.inner)}


@dataclass
class _Results:
    """What the jobs produced, collected in this process as they finish."""

    out: Path
    ledger: RunLedger
    entries: Mapping[str, StrategyEntry]
    order: dict[str, int]
    note: Callable[[str], None]
    parallel: bool
    rows: list[dict[str, Any]] = field(default_factory=list)
    frames: dict[str, dict[str, pd.DataFrame]] = field(default_factory=dict)
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)

    def start(self, job: tuple[CompareRun, str]) -> None:
        self.ledger.start(f"{job[0].name}/{job[1]}")
        self.note(f"{job[0].name} {job[1]}")

    def done(self, job: tuple[CompareRun, str], outcome: Outcome) -> None:
        run, name = job
        label = f"{run.name}/{name}"
        if self.parallel:
            self.note(f"{run.name} {name}")
        if not outcome.ok:
            self.ledger.fail(label, record=outcome.record())
            return
        with self.ledger.job(label):
            res = outcome.value
            ts_dir = self.out / "timeseries" / run.name
            ts_dir.mkdir(parents=True, exist_ok=True)
            write_csv_atomic(res["frame"], ts_dir / f"{name}.csv")
            self.rows.append(res["row"])
            self.rows.sort(key=lambda r: self.order[f"{r['run']}/{r['strategy']}"])
            self.frames.setdefault(run.name, {})[name] = res["frame"]
            self.settings.setdefault(name, res["settings"])
            write_csv_atomic(kpi_table(self.rows)[list(CSV_COLUMNS)],
                             self.out / "compare_partial.csv")

    def interrupted(self, jobs: Sequence[tuple[CompareRun, str]]) -> None:
        self.ledger.current = ", ".join(f"{r.name}/{n}" for r, n in jobs) or None


# --------------------------------------------------------------------------------------------
# one call of compare
# --------------------------------------------------------------------------------------------


@dataclass
class _Call:
    """What one ``compare`` call works with, filled stage by stage."""

    out: Path
    note: Callable[[str], None]
    study: CompareStudy
    entries: dict[str, StrategyEntry]
    skipped: dict[str, str]
    ldgs: tuple[str, ...]
    quick: bool
    workers: int
    source: Mapping[str, Any] | None
    other_dgs: str = "unity"
    strategy_choice: str = ""
    inputs: StudyInputs = field(default_factory=StudyInputs)
    model_label: str = ""
    ledger: RunLedger | None = None
    res: _Results | None = None
    table: pd.DataFrame | None = None
    verdict: Verdict | None = None
    figures: list[Path] = field(default_factory=list)
    worst: dict[str, str | None] = field(default_factory=dict)
    pareto: dict[str, Any] | None = None


def _provenance(c: _Call, seeds: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`~mvmpc.scenarios.provenance.provenance` of the call, with the model files."""
    model_files = _save_models(c.out, c.inputs, c.study.op_model)
    main = f"model_{c.study.op_model}.npz"
    prov = provenance(
        {"quick": c.quick, "hours": list(c.study.hours), "strategies": list(c.entries),
         "local_dgs": list(c.ldgs), "model": c.model_label, "out_dir": str(c.out),
         "runs": [{"name": r.name, "duration_s": r.duration_s} for r in c.study.runs],
         "models_by_hour": sorted(c.inputs.models_by_hour) if c.inputs.models_by_hour else None,
         "network": plain_json(c.source) if c.study.foreign else "benchmark",
         "skipped": c.skipped, "workers": c.workers},
        model_path=c.out / main if "sha256" in model_files.get(main, {}) else None,
        seed=dict(seeds) or None,
    )
    prov["model_files"] = model_files
    return prov


def _execute(c: _Call) -> None:
    """Every run × strategy job, serially or on the workers, into ``c.res``."""
    study, ledger = c.study, c.ledger
    jobs = [(run, name) for run in study.runs for name in c.entries]
    nets = {h: study.net_at(h) for h in dict.fromkeys(r.hour for r in study.runs)}
    shared = _Shared(entries=c.entries, setup=study.setup, nets=nets, local_dgs=c.ldgs,
                     inputs=c.inputs, oltc=study.oltc_arg(), foreign=study.foreign,
                     recorded=study.recorded, assessed=study.assessed, other_dgs=c.other_dgs)
    if c.workers > 1:
        check_picklable(shared, "compare(workers > 1): the strategies' factories and inputs")
    order = {f"{r.name}/{n}": i for i, (r, n) in enumerate(jobs)}
    c.res = _Results(c.out, ledger, c.entries, order, c.note, c.workers > 1)
    ledger.save()
    with ledger.interruptible():
        run_jobs(_run_job, jobs, shared, workers=c.workers, on_start=c.res.start,
                 on_done=c.res.done, on_interrupt=c.res.interrupted)
        ledger.close()


def _figures(c: _Call) -> list[Path]:
    """The PNGs of every finished run; a figure that fails is a ``write_errors`` entry."""
    from mvmpc.report.pareto import plot_pareto_png

    c.note("figures")
    out, lg, setup, frames_by_run = c.out, c.ledger, c.study.setup, c.res.frames
    figs: list[Path] = []
    for run in [r for r in c.study.runs if r.name in frames_by_run]:
        name, frames = run.name, frames_by_run[run.name]
        got = [lg.guard(f"kpis_{name}.png",
                        lambda n=name: plot_kpis(c.table, n, out / f"kpis_{n}.png"))]
        if not c.study.foreign:
            got.append(lg.guard(f"n18_{name}.png", lambda n=name, f=frames: plot_n18(
                f, n, out / f"n18_{n}.png", float(setup.v_max_pu))))
        elif c.worst.get(name):
            got.append(lg.guard(f"worst_{name}.png", lambda n=name, f=frames: plot_bus(
                f, n, out / f"worst_{n}.png", float(setup.v_max_pu), str(c.worst[n]),
                float(setup.v_min_pu), " (worst controlled bus)")))
        got.append(lg.guard(f"pareto_{name}.png", lambda n=name: plot_pareto_png(
            {"pareto": c.pareto}, n, out / f"pareto_{n}.png")))
        figs += [x for x in got if x is not None]
    return figs


def _info(c: _Call) -> dict[str, Any]:
    """What compare.md says about the set-up."""
    study, setup = c.study, c.study.setup
    info: dict[str, Any] = {
        "model": c.model_label, "local_dgs": c.ldgs,
        "durations": ", ".join(sorted({f"{r.duration_s:g} s" for r in study.runs})),
        "wall_s": c.ledger.wall_s, "band": (float(setup.v_min_pu), float(setup.v_max_pu))}
    if study.foreign:
        src = c.source or {}
        o = study.oltc
        info["foreign"] = {
            "network": src.get("net_file") or str(getattr(study.net, "name", "") or "(in memory)"),
            "runs": study.runs_desc, "buses": study.assessed,
            "controlled": list(setup.controlled_nodes), "skipped": dict(c.skipped),
            "has_oltc": o.has_oltc, "busbars": study.busbars(),
            "oltc": (f"{src.get('oltc') or OLTC_NAME}, busbar {o.busbar}, taps "
                     f"{o.tap_range[0]}..{o.tap_range[1]}; the MPC variants run the "
                     "slack-driven OLTC logic (Ts = 75 s)") if o.has_oltc and not study.oltcs
            else ("; ".join(f"{x.name}, busbar {x.busbar}, taps {x.tap_range[0]}.."
                            f"{x.tap_range[1]}" for x in study.oltcs)
                  + f": {len(study.oltcs)} substations, one OLTC each; the relay and the MPC "
                    "variants' OLTC logic act per substation on the feeders it supplies")
            if study.oltcs else "none (tap fixed); the MPC variants run without OLTC logic"}
    return info


def _pareto_info(front: pd.DataFrame, candidate: str | None) -> dict[str, Any]:
    """``compare.json``'s ``pareto``."""
    from mvmpc.studies.compare_writers import PARETO_LABELS

    return {"objectives": [{"column": k, "label": PARETO_LABELS.get(k, k), "sense": "min"}
                           for k in PARETO_OBJECTIVES],
            "candidate": candidate, "tie_tol_pus": TIE_TOL_PUS,
            "rows": plain_json(front.to_dict(orient="records"))}


def _write_outputs(c: _Call, *, figures: bool, candidate: str | None) -> None:
    """compare.csv, the verdict, the Pareto front, the figures, compare.md, the traces."""
    lg, res, study = c.ledger, c.res, c.study
    setup = study.setup
    c.table = table = kpi_table(res.rows)
    front = lg.guard("pareto", lambda: pareto_front(table))
    families = {n: e.family for n, e in c.entries.items()}
    c.verdict = v = lg.guard("verdict", lambda: verdict(
        table, c.skipped, candidate=candidate, front=front, families=families))
    with lg.interruptible("figures and reports"):
        write_csv_atomic(table[list(CSV_COLUMNS)], c.out / "compare.csv")
        c.worst = {r.name: lg.guard(f"worst node {r.name}", lambda r=r: worst_node(
            res.frames.get(r.name, {}), setup, buses=study.worst_buses)) for r in study.runs}
        if front is not None:
            c.pareto = _pareto_info(front, v.best if v is not None else None)
        if figures:
            c.figures = _figures(c)
        c.note("report")
        info = _info(c)

        def md() -> None:
            why = explain_losses(table, res.frames, v.best,
                                 buses=study.assessed if study.foreign else None,
                                 band=(float(setup.v_min_pu), float(setup.v_max_pu)))
            text = compare_md(table, v, info, c.figures, front=front, losses=why,
                              ledger_state=lg.state)
            (c.out / "compare.md").write_text(text, encoding="utf-8")

        if v is None:
            lg.state["write_errors"]["compare.md"] = "no verdict (see 'verdict')"
        else:
            lg.guard("compare.md", md)
        lg.guard("compare_traces.csv", lambda: traces_frame(res.frames, c.worst).to_csv(
            c.out / "compare_traces.csv", index=False, float_format="%.7g"))


def _record(c: _Call) -> dict[str, Any]:
    """The content of ``compare.json``."""
    st, study, setup, v = c.ledger.state, c.study, c.study.setup, c.verdict
    settings = c.res.settings if c.res is not None else {}
    return plain_json({
        "status": st["status"], "finished": st["finished"], "pending": st["pending"],
        "failed": st["failed"], "failures": st["failures"],
        "interrupted_run": st["interrupted_run"], "started_utc": c.ledger.started_utc,
        "finished_utc": now_utc(), "wall_s": c.ledger.wall_s, "versions": package_versions(),
        "provenance": st["provenance"], "quick": c.quick, "workers": c.workers,
        "hours": list(dict.fromkeys(r.hour for r in study.runs if r.experiment == 1)),
        "model": c.model_label, "local_dgs": list(c.ldgs),
        "band_pu": [float(setup.v_min_pu), float(setup.v_max_pu)],
        "network": plain_json(c.source) if study.foreign else "benchmark",
        "assessed_buses": list(study.assessed),
        "controlled_nodes": list(setup.controlled_nodes),
        "manipulated_dgs": list(setup.manipulated_dgs),
        "measured_disturbance_dgs": list(setup.measured_disturbance_dgs),
        "skipped": dict(c.skipped),
        "strategy_choice": c.strategy_choice,
        "runs": [{"name": r.name, "experiment": r.experiment, "hour": r.hour,
                  "duration_s": r.duration_s, "worst_node": c.worst.get(r.name),
                  "events": [{"type": type(e).__name__, **plain_json(e)} for e in r.events]}
                 for r in study.runs],
        "strategies": {s: {"label": strategy_label(s, has_oltc=study.oltc.has_oltc,
                                                   busbars=study.busbars() if study.foreign
                                                   else None)
                           if e.family != "custom" else e.label,
                           "family": e.family, "needs": list(e.needs.names()),
                           **settings.get(s, {})} for s, e in c.entries.items()},
        "verdict": v.as_dict() if v is not None else None,
        "statement": "\n".join(v.lines) if v is not None else "",
        "pareto": c.pareto,
        "oltcs": [{"name": o.name, "busbar": o.busbar, "tap_range": list(o.tap_range),
                   "buses_supplied": len(o.nodes)} for o in study.oltcs],
        "taps_per_oltc": _taps_per_oltc(c.table),
        "write_errors": st["write_errors"],
    })


def _taps_per_oltc(table: pd.DataFrame | None) -> dict[str, dict[str, dict[str, int]]]:
    """Tap operations per run, strategy and OLTC (a net with several substations; empty
    otherwise)."""
    out: dict[str, dict[str, dict[str, int]]] = {}
    if table is None or "tap_operations_per_oltc" not in table:
        return out
    for _, r in table.iterrows():
        if isinstance(r.tap_operations_per_oltc, Mapping):
            out.setdefault(str(r.run), {})[str(r.strategy)] = {
                str(k): int(v) for k, v in r.tap_operations_per_oltc.items()}
    return out


def _finish(c: _Call) -> dict[str, Any]:
    """compare.json, report.html, the last progress.json; what compare() returns."""
    json_path = c.out / "compare.json"
    write_json_atomic(json_path, _record(c))
    c.note("HTML report")
    html_path = c.ledger.guard("report.html", lambda: _html(c.out))
    write_json_atomic(json_path, _record(c))
    c.ledger.save()
    c.ledger.reraise()
    v = c.verdict
    if v is None:  # every run failed: nothing to compare
        raise RuntimeError(f"compare: no verdict ({c.ledger.state['write_errors'].get('verdict')})"
                           f"; see {json_path}")
    return {
        "rows": c.table.to_dict(orient="records"),
        "verdict": v.as_dict(),
        "statement": "\n".join(v.lines),
        "pareto": (c.pareto or {}).get("rows", []),
        "status": c.ledger.status,
        "failures": c.ledger.state["failures"],
        "files": {"csv": c.out / "compare.csv", "md": c.out / "compare.md",
                  "figures": c.figures, "traces": c.out / "compare_traces.csv",
                  "json": json_path, "html": html_path},
        "wall_s": c.ledger.wall_s,
    }


def _html(out: Path) -> Path:
    from mvmpc.report.html import write_html_report

    return write_html_report(out)


# --------------------------------------------------------------------------------------------
# the entry point
# --------------------------------------------------------------------------------------------


def compare(
    out_dir: str | Path,
    *,
    model: Any = None,
    hours: Sequence[str] = HOURS,
    strategies: Sequence[str] | Mapping[str, StrategyFactory | StrategyEntry] | None = None,
    progress: Callable[[str], None] | None = None,
    quick: bool = False,
    local_dgs: Sequence[str] | None = None,
    figures: bool = True,
    net: Any = None,
    setup: ControlSetup | None = None,
    runs: Sequence[CompareRun] | None = None,
    source: Mapping[str, Any] | None = None,
    workers: int = 1,
    candidate: str | None = None,
    other_dgs: str = "unity",
) -> dict[str, Any]:
    """Run every strategy on every run and write the comparison.

    Parameters
    ----------
    out_dir : path
        Gets ``compare.csv`` (:data:`CSV_COLUMNS`), ``compare.md``, ``kpis_<run>.png``,
        ``n18_<run>.png``, ``pareto_<run>.png``, ``compare_traces.csv`` (:data:`TRACE_COLUMNS`),
        ``compare.json`` and ``report.html``.
    model : ImpulseResponseModel, optional
        For the MPC strategies; default: identified once at 7am
        (``identify_benchmark("7am", method="step", validate=False).model``).
    hours : sequence of str
        Hours of Experiment 1 (Experiment 2 always runs at 7am).
    strategies : sequence of names or mapping of name to factory or entry, optional
        Names of the registry (:data:`~mvmpc.studies.strategies.REGISTRY`), with the words of
        :data:`STRATEGY_GROUPS` among them if wanted (``["auto", "mpc_paper"]``), or custom
        factories ``f(StrategyContext) -> Controller`` / :class:`StrategyEntry` objects
        (:func:`~mvmpc.studies.strategies.select_strategies`); default ``auto``: the registry's
        defaults on the benchmark; on a user's net (``net``) those that need no model identified
        on the plant (the others: skipped with the identification they would take, see ``net``).
    progress : callable, optional
        Called with a short label before each stage (with ``workers`` > 1: as each job ends).
    quick : bool
        7am only, 200 s per experiment (tests).
    local_dgs : sequence of str, optional
        DGs the local laws drive; default the MPC's manipulated DGs (DG4-DG8).
    figures : bool
        Draw the PNGs (``report.html`` is written either way).
    net : pandapowerNet, optional
        A user's net instead of the benchmark (prepared by
        :func:`mvmpc.network.user_config.load_control_config`; the OLTC, if any, is the
        transformer named :data:`~mvmpc.network.benchmark.OLTC_NAME`). One operating point
        (label ``base``), the model identified on it, voltages assessed on its MV buses (slack
        excluded), ``worst_<run>.png`` (the worst controlled bus) instead of ``n18_<run>.png``.
        Strategies whose needs the net cannot meet are skipped with the reason in ``compare.md``
        and ``compare.json`` (``skipped``): those needing the benchmark's four hours
        (``mpc_scheduled``) and, without an OLTC, those needing one (``relay``). By default the
        strategies on a model identified on the plant (the paper's MPC variants ``mpc_paper``,
        ``mpc_exact``, ``mpc_smooth``, ``mpc_per_node``, ``mpc_q``, ``mpc_q_best``) are skipped
        too, with the step experiments they would take: they run when named (``strategies``,
        ``"all"``), the pf ones also when ``model`` is given. ``hours`` is ignored.
    setup : ControlSetup, optional
        With ``net``: required (its controlled buses, DGs, band, T, M, N, Nu).
    runs : sequence of CompareRun, optional
        With ``net``: the runs (default :func:`mvmpc.studies.compare_config.auto_runs`);
        ``quick`` compresses them to 200 s (:func:`~mvmpc.studies.compare_config.quick_runs`).
    source : mapping, optional
        What the net and the configuration came from (files, sha256, parsed content, automatic
        choices), recorded in ``compare.json`` (``network``) and the provenance.
    workers : int
        Local processes for the run × strategy jobs (1: in this process, one after the other).
        Results are the same either way, wall-clock columns excepted.
    candidate : str, optional
        The strategy the verdict is about (default: :func:`mvmpc.studies.verdict.pick_candidate`).
    other_dgs : str
        What the DGs outside the set-up's manipulated ones do in every strategy
        (:data:`~mvmpc.studies.strategies.OTHER_DG_LAWS`, applied by
        :func:`~mvmpc.studies.strategies.with_other_dgs`): ``"unity"`` (default) or a local law.

    Returns
    -------
    dict
        ``rows`` (list of dicts, the CSV rows), ``verdict`` (``best_mpc``, ``holds``, ``lines``,
        ``failures``, ``runs``, ...), ``statement`` (markdown text), ``pareto`` (rows of the
        front), ``status``, ``failures`` (runs that raised), ``files`` (paths written),
        ``wall_s``.

    Notes
    -----
    Nothing is lost on an interruption: after every strategy × run its time series is written to
    ``timeseries/<run>/<strategy>.csv``, its KPI row to ``compare_partial.csv`` and
    ``progress.json`` rewritten atomically (:class:`~mvmpc.studies.ledger.RunLedger`:
    ``status`` ``running`` / ``complete`` / ``interrupted`` / ``failed``, ``finished``,
    ``pending``, ``failed``, ``failures``, ``provenance``). A strategy × run that raises is
    recorded and skipped; on ``KeyboardInterrupt`` the files above are written for what
    finished, then the interrupt is re-raised. ``compare.json`` carries the same status and the
    provenance (:func:`mvmpc.scenarios.provenance.provenance`, with the sha256 of the model saved
    as ``model_7am.npz`` and the identification seeds); writers that fail are listed in its
    ``write_errors``.
    """
    w0, started = time.perf_counter(), now_utc()
    workers = check_workers(workers)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if other_dgs not in OTHER_DG_LAWS:
        raise ValueError(f"other_dgs: unknown law {other_dgs!r}; choose from "
                         f"{', '.join(OTHER_DG_LAWS)}")
    if net is not None:
        study = user_study(net, setup, runs, quick)
    else:
        study = CompareStudy(setup=control_setup(), runs=compare_runs(hours, quick=quick),
                       hours=tuple(hours), op_model="7am")
    entries, left_out, chosen = _choose_strategies(strategies, study, model)
    skipped = {n: why for n, e in entries.items() if (why := unmet_needs(e, study.unavailable))}
    entries = {n: e for n, e in entries.items() if n not in skipped}
    skipped |= left_out
    skipped = {n: skipped[n] for n in sorted(skipped, key=_registry_order)}
    if not entries:
        raise ValueError(f"no strategy applies to this net ({skipped})")
    c = _Call(out=out, note=progress or (lambda _label: None), study=study, entries=entries,
              skipped=skipped, quick=quick, workers=workers, source=source, other_dgs=other_dgs,
              ldgs=tuple(local_dgs) if local_dgs is not None else study.setup.manipulated_dgs,
              strategy_choice=chosen)
    c.inputs, seeds, c.model_label = _prepare(entries, study, model, c.note)
    labels = [f"{r.name}/{n}" for r in study.runs for n in entries]
    c.ledger = RunLedger(out / "progress.json", jobs=labels, provenance=_provenance(c, seeds),
                         t0=w0, started_utc=started)
    _execute(c)
    _write_outputs(c, figures=figures, candidate=candidate)
    return _finish(c)
