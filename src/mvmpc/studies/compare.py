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
excepted (:mod:`mvmpc.studies.compare_jobs`). Progress, failures and interrupts are kept by
:class:`~mvmpc.studies.ledger.RunLedger`; the strategies come from the registry
(:mod:`mvmpc.studies.strategies`); the files are written by :mod:`mvmpc.studies.compare_outputs`
with the formatters of :mod:`mvmpc.studies.compare_writers` and
:mod:`mvmpc.studies.compare_figures`.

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
    ``time_outside_strict_s`` is the same without the tolerance, so for a run held on a bound it
    counts round-off (it moves by tens of seconds when a computation's last bits change);
``max_violation_pu``
    largest distance outside the band (p.u., 0 if always inside);
``max_violation_settled_pu``
    the same from ``settle_s`` on (:data:`~mvmpc.studies.compare_kpis.SETTLE_S` = 60 s,
    compressed with the time axis in a run ``--quick`` compresses): every strategy starts from
    the same uncontrolled point, so the whole run's largest violation is often the same for all
    of them, the one at t = 0;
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
``q_energy_tie_mvarh``
    the reactive-energy difference the verdict's condition (d) counts as none (Mvarh):
    :data:`~mvmpc.studies.compare_kpis.Q_ENERGY_TIE_SHARE` = 1 % of the manipulated DGs' total
    rating held over the run;
``osc_window_s``
    the window of ``osc_reversals`` (s): :data:`OSC_WINDOW_S`, or for a run ``--quick``
    compressed in time that window compressed by the same factor
    (:func:`~mvmpc.studies.compare_config.quick_runs`: Table 1's 800 s and 200-s window become
    200 s and 50 s, the window still after the last disturbance);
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

from mvmpc.control.opf import OPFConfig, OPFResult
from mvmpc.network import HOURS, benchmark_net, control_setup
from mvmpc.network.control_setup import ControlSetup
from mvmpc.scenarios.experiments import (
    EXPERIMENT1_DURATION_S,
    EXPERIMENT2_DURATION_S,
    experiment1_events,
    experiment2_events,
)
from mvmpc.studies.compare_jobs import JobResults, run_compare_jobs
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
from mvmpc.studies.compare_outputs import EarlyFigures, call_provenance, finish, write_outputs
from mvmpc.studies.compare_study import CompareStudy, user_study
from mvmpc.studies.compare_writers import CSV_COLUMNS, TRACE_COLUMNS
from mvmpc.studies.ledger import RunLedger, now_utc
from mvmpc.studies.opf_beside import opf_beside
from mvmpc.studies.parallel import check_workers, prestart
from mvmpc.studies.result_store import Origins, ResultStore
from mvmpc.studies.strategies import (
    LOCAL_STRATEGIES,
    MPC_STRATEGIES,
    OTHER_DG_LAWS,
    R_DELTA_SMOOTH,
    REGISTRY,
    STRATEGIES,
    STRATEGY_LABELS,
    CompareRun,
    Needs,
    StrategyContext,
    StrategyEntry,
    StrategyFactory,
    StudyInputs,
    default_strategies,
    select_strategies,
    strategy_label,
    unmet_needs,
)
from mvmpc.studies.verdict import TIE_TOL_PUS, Verdict, explain_losses, verdict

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


def _benchmark_runs(hours: Sequence[str], runs: Sequence[CompareRun] | None,
                    quick: bool) -> list[CompareRun]:
    """The benchmark's runs: :func:`compare_runs`, or the given ones (each at one of ``hours``;
    ``quick`` compresses them as a user net's, :func:`~mvmpc.studies.compare_config.quick_runs`).
    """
    if runs is None:
        return compare_runs(hours, quick=quick)
    runs = list(runs)
    if not runs:
        raise ValueError("compare: runs is empty; give at least one CompareRun or None")
    bad = sorted({r.hour for r in runs if r.hour not in hours})
    if bad:
        raise ValueError(f"compare: run hour(s) {bad} not among the benchmark's hours "
                         f"{tuple(hours)}")
    from mvmpc.studies.compare_config import quick_runs

    return quick_runs(runs) if quick else runs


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
             note: Callable[[str], None], workers: int = 1, store: ResultStore | None = None,
             ) -> tuple[StudyInputs, dict[str, Any], str, dict[str, Any] | None]:
    """(the study inputs, the identification seeds, the model's label, what came from
    ``store``: per identification and OPF ``"loaded"`` or ``"computed"``, None without one);
    with ``workers`` > 1 the OPFs are solved by a worker process beside the identifications
    (:func:`~mvmpc.studies.opf_beside.opf_beside`, the same results)."""
    need = Needs.union(e.needs for e in entries.values())
    setup, op = study.setup, study.op_model
    seeds: dict[str, Any] = {}
    origins = Origins(store)
    hz = f"M = {setup.impulse_response_length}, T = {setup.sampling_time_s:g} s"

    def identify(input_kind: str, hour: str | None = None) -> Any:
        net, label = _identified_on(study, hour)
        # the first asking tells (the 7am pf model is asked for again among the four hours)
        res, _ = origins.identification(net, label, setup=setup, input_kind=input_kind)
        if hour is None:
            seeds[f"{input_kind}_{op}"] = res.seeds()
        return res.model

    hours = list(dict.fromkeys(r.hour for r in study.runs))
    q_cfg = OPFConfig(q_mode="capability")
    cases: dict[tuple[str, str], Any] = {}
    if need.references or need.all_hours:
        cases |= {("pf", h): (study.net_at(h), setup, None) for h in hours}
    if need.q_model or need.q_references:
        cases |= {("q", h): (study.net_at(h), setup, q_cfg) for h in hours}
    if need.all_hours:  # the benchmark's (no user net has hours)
        cases |= {("pf", h): (benchmark_net(h), setup, None) for h in HOURS
                  if ("pf", h) not in cases}
    # beside identifications only: without one a worker would just start later
    identifies = (model is None and need.pf_model) or need.q_model or need.all_hours
    with opf_beside(cases, workers=workers if identifies else 1, store=store) as references:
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
        # every identification first, then the OPFs: the worker has solved them meanwhile
        q_model = None
        if need.q_model:
            note(f"Q-mode identification at {op}")
            q_model = identify("q")
        models_by_hour = refs_by_hour = None
        if need.all_hours:
            note("identification at every hour")
            models_by_hour = {h: identify("pf", h) for h in HOURS}
        refs: dict[str, OPFResult] = {}
        if need.references or need.all_hours:
            for h in hours:
                note(f"OPF references at {h}")
                refs[h] = references(("pf", h))
        q_refs: dict[str, OPFResult] = {}
        if need.q_model or need.q_references:
            for h in hours:
                note(f"Q-mode OPF references at {h}")
                q_refs[h] = references(("q", h))
        if models_by_hour is not None:
            refs_by_hour = {h: refs.get(h) or references(("pf", h)) for h in models_by_hour}
    inputs = StudyInputs(model=model, q_model=q_model, references=refs, q_references=q_refs,
                         models_by_hour=models_by_hour, references_by_hour=refs_by_hour)
    for kind, h in cases:
        origins.add("OPF", kind, h, (kind, h) in references.loaded)
    return inputs, seeds, model_label, origins.record()


def _identified_on(study: CompareStudy, hour: str | None) -> tuple[Any, str]:
    """The net a model is identified on and its operating-point label: the user's net, or the
    benchmark at ``hour`` (None: 7am, the paper's model)."""
    if study.foreign:
        return study.net, study.op_model
    return benchmark_net(hour or "7am"), hour or "7am"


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
    res: JobResults | None = None
    table: pd.DataFrame | None = None
    verdict: Verdict | None = None
    figures: list[Path] = field(default_factory=list)
    worst: dict[str, str | None] = field(default_factory=dict)
    pareto: dict[str, Any] | None = None
    from_store: dict[str, Any] | None = None
    early: EarlyFigures | None = None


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
    store: ResultStore | None = None,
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
        7am only, 200 s per experiment (tests); given ``runs`` are compressed to 200 s.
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
        The runs; default on the benchmark :func:`compare_runs` of ``hours`` (each given run's
        hour must be one of ``hours``), with ``net`` :func:`mvmpc.studies.compare_config.
        auto_runs`. ``quick`` compresses given or automatic runs to 200 s
        (:func:`~mvmpc.studies.compare_config.quick_runs`).
    source : mapping, optional
        What the net and the configuration came from (files, sha256, parsed content, automatic
        choices), recorded in ``compare.json`` (``network``) and the provenance.
    workers : int
        Local processes for the run × strategy jobs (1: in this process, one after the other);
        with more, one more solves the OPFs beside the identifications
        (:mod:`mvmpc.studies.opf_beside`). Results are the same either way, wall-clock columns
        excepted.
    candidate : str, optional
        The strategy the verdict is about (default: :func:`mvmpc.studies.verdict.pick_candidate`).
    other_dgs : str
        What the DGs outside the set-up's manipulated ones do in every strategy
        (:data:`~mvmpc.studies.strategies.OTHER_DG_LAWS`, applied by
        :func:`~mvmpc.studies.strategies.with_other_dgs`): ``"unity"`` (default) or a local law.
    store : ResultStore, optional
        Where identified models and OPF references are kept between processes
        (:mod:`mvmpc.studies.result_store`): found there, they are not computed again. Default
        None: computed. ``compare.json``'s provenance (``result_store``) says which came from it.

    Returns
    -------
    dict
        ``rows`` (list of dicts, the CSV rows), ``verdict`` (``best_mpc``, ``holds``, ``lines``,
        ``failures``, ``runs``, ...), ``statement`` (markdown text), ``hint`` (on a user's
        net where no strategy left the band: how to stress it, else empty;
        :func:`~mvmpc.studies.compare_writers.calm_hint`), ``pareto`` (rows of the front),
        ``status``, ``failures`` (runs that raised), ``files`` (paths written), ``wall_s``.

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
        study = CompareStudy(setup=control_setup(), runs=_benchmark_runs(hours, runs, quick),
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
    # the workers' fork server starts beside the identifications and OPFs
    many = len(study.runs) * len(entries) > 1
    prestart(workers if many else 1)
    c.inputs, seeds, c.model_label, c.from_store = _prepare(
        entries, study, model, c.note, workers if many else 1, store)
    labels = [f"{r.name}/{n}" for r in study.runs for n in entries]
    c.ledger = RunLedger(out / "progress.json", jobs=labels, provenance=call_provenance(c, seeds),
                         t0=w0, started_utc=started)
    c.early = EarlyFigures(out, study) if figures else None
    try:
        c.res = run_compare_jobs(study, entries, c.inputs, c.ledger, out=out, local_dgs=c.ldgs,
                                 other_dgs=other_dgs, workers=workers, note=c.note,
                                 run_done=c.early.run_done if c.early is not None else None)
        write_outputs(c, figures=figures, candidate=candidate)
    finally:
        if c.early is not None:  # children still drawing after an error or an interrupt
            c.early.close()
    return finish(c)
