"""The 24-hour closed loop: a day of load and generation on the quasi-static plant, every 2 s.

A DSO compares voltage-control strategies over a day, not over a 15-minute disturbance test.
:func:`run_day` runs one strategy over a :class:`~mvmpc.scenarios.day_profile.DayProfile`
(43,200 control steps for 24 h at T = 2 s) on the
:class:`~mvmpc.plant.quasi_static.QuasiStaticPlant` through
:func:`mvmpc.scenarios.closed_loop.run_controller`; :func:`run_days` runs several and writes the
results (time series, KPI table, provenance, a figure) as each strategy finishes.

How the day is driven
---------------------
* The plant is built on ``benchmark_net("7am")`` with every load and DG set to the profile's
  values at t = 0 (:func:`day_net`), so the run starts in equilibrium; a load that is off at
  t = 0 is built at its reference instead (a multiplier of 0 cannot be scaled up).
* :class:`ProfileDrive` is the ``drive`` callback of ``run_controller``: at every control instant,
  before the measurement, it sets every load's P and Q scale and every DG's active-power reference
  from the profile sample of that instant in one call
  (:meth:`~mvmpc.plant.common.EventHandling.set_exogenous`), held for the 2-s step. The DGs follow
  their P reference with their own lags (1 s); the loads' voltage dependence applies on top of the
  profile's value, relative to the initial voltage (``docs/modelling.md``).
* On a SimBench net (``mvmpc day --net``) the net's own 15-min profiles drive the same closed
  loop instead (:mod:`mvmpc.studies.day_net`: the set-up, the drive, the fields of
  :class:`DayContext` that carry the net's buses, OLTCs and fixed references).

Strategies (:data:`DAY_STRATEGIES`)
-----------------------------------
The strategy registry of :mod:`mvmpc.studies.strategies` (any of its names works; what each
needs, models and OPF references, is prepared once by :func:`prepare_day` from its declared
``needs``):
``no_control``, ``cosphi_p``, ``qu_ieee1547`` (local laws on DG4-DG8), ``mpc_paper`` (the paper's
MPC with its 7am model and the slack-driven OLTC logic), ``mpc_q_best`` (Q-mode MPC with move
suppression and per-node slacks, 7am Q model) and ``mpc_scheduled`` (pf models at the four hours,
picked by measured DG power: the natural day-long controller).

OPF references along the day
----------------------------
The paper's OPF layer gives references at one operating point. Over a day they must move:
:class:`DayReferences` interpolates the OPF results of the four hours (``opf_references`` at
1am, 7am, 1pm, 7pm; power-factor OPF for the pf MPCs, capability OPF for the Q-mode MPC) with the
same periodic PCHIP as the profile, and :class:`FollowDayReferences` hands them to the MPC every
:data:`REFERENCE_UPDATE_S` = 60 s (an OPF layer runs on minutes, and a change of the input
reference costs the MPC a rebuild of its free response). The recorded ``v_ref:<node>`` columns are
the references in force. The alternative, an OPF on the noisy profile every few minutes, costs
0.5-1.5 s per solve (50-140 s per OPF mode for 15-minute updates over a day), more than the whole
closed loop; the interpolation is exact at the four hours.

KPIs
----
:func:`~mvmpc.report.day_kpis.day_kpis` (definitions there) and the figure
:func:`~mvmpc.report.day_figure.plot_day`, imported here for the day's writers.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.control.base import Controller
from mvmpc.control.mpc_controller import QModeMPCController
from mvmpc.control.opf import OPFConfig, OPFResult
from mvmpc.network import HOURS, benchmark_net, control_setup
from mvmpc.network.control_setup import ControlSetup
from mvmpc.report.day_figure import plot_day
from mvmpc.report.day_kpis import (
    KPI_COLUMNS,
    MV_BUSES,
    day_kpis,
    outside_by_hour,
)
from mvmpc.scenarios.closed_loop import ClosedLoopResult, ClosedLoopSpec, run_controller
from mvmpc.scenarios.day_profile import (
    DayProfile,
    DayProfileConfig,
    build_day_profile,
)
from mvmpc.scenarios.provenance import provenance
from mvmpc.studies.day_references import REFERENCE_UPDATE_S, DayReferences, FollowDayReferences
from mvmpc.studies.ledger import RunLedger, now_utc, write_atomic
from mvmpc.studies.result_store import Origins, ResultStore
from mvmpc.studies.strategies import (
    REGISTRY,
    STRATEGY_LABELS,
    STUDY_PLANT,
    CompareRun,
    Needs,
    StrategyContext,
    StrategyEntry,
    StudyInputs,
    build_context,
    with_other_dgs,
)

__all__ = [
    "DAY_STRATEGIES",
    "KPI_COLUMNS",
    "DayContext",
    "DayReferences",
    "DayResult",
    "FollowDayReferences",
    "ProfileDrive",
    "day_kpis",
    "day_net",
    "plot_day",
    "prepare_day",
    "run_day",
    "run_days",
    "write_day_runs",
]

DAY_STRATEGIES: tuple[str, ...] = (
    "no_control", "cosphi_p", "qu_ieee1547", "mpc_paper", "mpc_q_best", "mpc_scheduled",
    "ofo", "mpc",
)
"""The strategies a DSO would compare over a day (default of :func:`run_days`)."""

RECORDED_BUSES = tuple(f"N{i:02d}" for i in range(1, 33))
"""Buses measured and recorded (the DG terminals, needed by Q(U), are among them)."""

REPORT_SAMPLE_S = 60.0
"""Sampling of the ``timeseries.csv`` kept for the HTML report (the full 2-s series is parquet)."""




# --------------------------------------------------------------------------------------------
# network and drive
# --------------------------------------------------------------------------------------------


def day_net(profile: DayProfile, base_hour: str = "7am") -> Any:
    """``benchmark_net(base_hour)`` with every load and DG at the profile's t = 0 values.

    Loads get ``P = scale_p[0] * ref_p`` (and Q alike); a load whose value at t = 0 is 0 is built
    at its reference (the multiplier scales the plant's nominal, which must not be 0). DGs get
    ``p_mw = dg_p_mw[0]``, ``q_mvar = 0``.

    Parameters
    ----------
    profile : DayProfile
        The day.
    base_hour : str, default ``"7am"``
        The benchmark hour the net is built at.

    Raises
    ------
    ValueError
        If the profile's loads or DGs are not those of the benchmark.
    """
    net = benchmark_net(base_hour)
    lp = dict(zip(profile.load_names, profile.load_p_mw()[0], strict=True))
    lq = dict(zip(profile.load_names, profile.load_q_mvar()[0], strict=True))
    rp = dict(zip(profile.load_names, profile.load_ref_p_mw, strict=True))
    rq = dict(zip(profile.load_names, profile.load_ref_q_mvar, strict=True))
    dg = dict(zip(profile.dg_names, profile.dg_p_mw[0], strict=True))
    if set(net.load.name) != set(lp) or set(net.sgen.name) != set(dg):
        raise ValueError("the day profile's loads and DGs must be the benchmark's")
    net.load["p_mw"] = [lp[n] if lp[n] > 0 else rp[n] for n in net.load.name]
    net.load["q_mvar"] = [lq[n] if lq[n] > 0 else rq[n] for n in net.load.name]
    net.sgen["p_mw"] = [float(dg[n]) for n in net.sgen.name]
    net.sgen["q_mvar"] = 0.0
    return net


class ProfileDrive:
    """The ``drive(plant, t_s)`` callback that plays a :class:`DayProfile` into a plant.

    Parameters
    ----------
    profile : DayProfile
    net : pandapowerNet
        The net the plant was built from (its loads' P and Q are the plant's nominal values,
        the constant-power convention of the net's power flow).

    Notes
    -----
    The per-sample arrays are prepared once, in the plant's load and DG order (by name), so each
    call is one indexing and one :meth:`set_exogenous`.
    """

    def __init__(self, profile: DayProfile, net: Any) -> None:
        self.profile = profile
        lpos = {n: j for j, n in enumerate(profile.load_names)}
        dpos = {n: j for j, n in enumerate(profile.dg_names)}
        load_names = [str(n) for n in net.load.name]
        dg_names = [str(n) for n in net.sgen.name]
        li = np.array([lpos[n] for n in load_names])
        di = np.array([dpos[n] for n in dg_names])
        nom_p = net.load.p_mw.to_numpy(dtype=float)
        nom_q = net.load.q_mvar.to_numpy(dtype=float)
        if np.any(nom_p <= 0) or np.any(nom_q <= 0):
            raise ValueError("every load of the day net needs P > 0 and Q > 0 (its nominal)")
        self._sp = np.ascontiguousarray(profile.load_p_mw()[:, li] / nom_p)
        self._sq = np.ascontiguousarray(profile.load_q_mvar()[:, li] / nom_q)
        self._p = np.ascontiguousarray(profile.dg_p_mw[:, di])
        self.load_names, self.dg_names = tuple(load_names), tuple(dg_names)
        self._dt = profile.dt_s
        self._n = profile.n_samples

    def __call__(self, plant: Any, t_s: float) -> None:
        """Set the plant's loads and DG P references to the profile sample at ``t_s``."""
        k = min(round(t_s / self._dt), self._n - 1)
        plant.set_exogenous(self._sp[k], self._sq[k], self._p[k])


# --------------------------------------------------------------------------------------------
# preparation (models, OPFs) and one day
# --------------------------------------------------------------------------------------------


@dataclass
class DayContext:
    """Everything the strategies of a day need, prepared once (:func:`prepare_day`).

    Attributes
    ----------
    profile : DayProfile
        The day's inputs (a :class:`~mvmpc.studies.day_net.NetDayProfile` on a SimBench net:
        what is used is ``duration_s``, ``start_h``, ``dt_s``).
    setup : ControlSetup
    net : pandapowerNet
        :func:`day_net` of the profile (the net at the day's start).
    model, q_model : impulse-response models or None
        pf and Q-mode models identified at 7am.
    models_by_hour : mapping or None
        pf models at the four hours (``mpc_scheduled``).
    opf_pf, opf_q : mapping of hour to OPFResult
        Power-factor and capability OPFs at the four hours.
    references_pf, references_q : DayReferences or None
    seeds : dict
        Identification seeds.
    prepare_s : float
        Wall time of the preparation (s).
    recorded, assessed : tuple of str
        Buses measured and recorded, and those the KPIs assess (default the benchmark's
        N01-N32 and N02-N32).
    oltc : OLTCInfo, tuple of OLTCInfo or None
        The net's OLTC(s) as the strategies see them (None: the benchmark's).
    hour : str
        Label of the operating point the strategies are built at (``"7am"``: the benchmark's
        models and references; ``"base"`` on a user's net).
    drive : callable or None
        The ``drive(plant, t_s)`` callback (None: :class:`ProfileDrive` of ``profile``).
    other_dgs : str
        What the DGs outside the set-up do in every strategy
        (:data:`~mvmpc.studies.strategies.OTHER_DG_LAWS`).
    fixed_references : bool
        The MPC variants keep the references of ``opf_pf[hour]`` / ``opf_q[hour]`` all day
        (no :class:`DayReferences`); a user's net has one operating point.
    from_store : dict or None
        With a result store (:mod:`mvmpc.studies.result_store`): its folder and, per
        identification and OPF, ``"loaded"`` or ``"computed"``; None without one.
    """

    profile: DayProfile
    setup: ControlSetup
    net: Any
    model: Any = None
    q_model: Any = None
    models_by_hour: Mapping[str, Any] | None = None
    opf_pf: dict[str, OPFResult] = field(default_factory=dict)
    opf_q: dict[str, OPFResult] = field(default_factory=dict)
    references_pf: DayReferences | None = None
    references_q: DayReferences | None = None
    seeds: dict[str, Any] = field(default_factory=dict)
    prepare_s: float = 0.0
    recorded: tuple[str, ...] = RECORDED_BUSES
    assessed: tuple[str, ...] = MV_BUSES
    oltc: Any = None
    hour: str = "7am"
    drive: Callable[[Any, float], None] | None = None
    other_dgs: str = "unity"
    fixed_references: bool = False
    from_store: dict[str, Any] | None = None


def prepare_day(profile: DayProfile, strategies: Sequence[str] = DAY_STRATEGIES, *,
                setup: ControlSetup | None = None, model: Any = None,
                progress: Callable[[str], None] | None = None,
                store: ResultStore | None = None) -> DayContext:
    """Identify the models and solve the OPFs the ``strategies`` need (once for the day).

    Parameters
    ----------
    profile : DayProfile
    strategies : sequence of str
        Names of the registry (:data:`mvmpc.studies.strategies.REGISTRY`).
    setup : ControlSetup, optional
    model : ImpulseResponseModel, optional
        The 7am pf model; default identified (step method, no validation).
    progress : callable, optional
        Called with a short label before each stage.
    store : ResultStore, optional
        Where models and OPF references are kept between processes (taken from it when there;
        ``ctx.from_store`` says which).
    """
    w0 = time.perf_counter()
    note = progress or (lambda _label: None)
    setup = setup or control_setup()
    unknown = [s for s in strategies if s not in REGISTRY]
    if unknown:
        raise ValueError(f"unknown strategies {unknown}; choose from {list(REGISTRY)}")
    ctx = DayContext(profile=profile, setup=setup, net=day_net(profile))
    need = Needs.union(REGISTRY[s].needs for s in strategies)
    origins = Origins(store)

    def identify(hour: str, kind: str = "pf", seeds: bool = True) -> Any:
        res, _ = origins.identification(benchmark_net(hour), hour, setup=setup,
                                        input_kind=kind)
        if seeds:
            ctx.seeds[f"{kind}_{hour}"] = res.seeds()
        return res.model

    def opf(hour: str, kind: str) -> OPFResult:
        cfg = OPFConfig(q_mode="capability") if kind == "q" else None
        return origins.opf(benchmark_net(hour), setup, kind, hour, cfg)[0]

    if model is None and need.pf_model:
        note("identification at 7am")
        model = identify("7am")
    ctx.model = model
    if need.references or need.all_hours:
        for h in HOURS:
            note(f"OPF references at {h}")
            ctx.opf_pf[h] = opf(h, "pf")
        ctx.references_pf = DayReferences(ctx.opf_pf, setup, "pf")
    if need.q_model:
        note("Q-mode identification at 7am")
        ctx.q_model = identify("7am", "q")
    if need.q_references:
        for h in HOURS:
            note(f"Q-mode OPF references at {h}")
            ctx.opf_q[h] = opf(h, "q")
        ctx.references_q = DayReferences(ctx.opf_q, setup, "q")
    if need.all_hours:
        note("identification at every hour")
        ctx.models_by_hour = {h: identify(h, seeds=False) for h in HOURS}
    ctx.from_store = origins.record()
    ctx.prepare_s = time.perf_counter() - w0
    return ctx


@dataclass(frozen=True)
class DayResult:
    """One strategy over the day.

    Attributes
    ----------
    strategy : str
    result : ClosedLoopResult
        The closed-loop run; its frame has an extra ``hour`` column (time of day, h) and the
        references in force in ``v_ref:<node>``.
    kpis : dict
        :func:`day_kpis` plus ``strategy``, ``status``, ``error``, ``fallbacks``, ``wall_s``,
        ``steps_per_s``, ``n_steps``.
    reference_updates : int
        Reference updates made (0 for strategies without OPF references).
    """

    strategy: str
    result: ClosedLoopResult
    kpis: dict[str, Any]
    reference_updates: int = 0

    @property
    def frame(self) -> pd.DataFrame:
        """The recorded time series (2-s samples)."""
        return self.result.frame


def _strategy_context(ctx: DayContext, entry: StrategyEntry) -> StrategyContext:
    run = CompareRun(name="day", experiment=0, hour=ctx.hour, duration_s=ctx.profile.duration_s)
    inputs = StudyInputs(model=ctx.model, q_model=ctx.q_model, references=ctx.opf_pf,
                         q_references=ctx.opf_q, models_by_hour=ctx.models_by_hour,
                         references_by_hour=ctx.opf_pf or None)
    return build_context(entry, run=run, setup=ctx.setup, net=ctx.net,
                         local_dgs=tuple(ctx.setup.manipulated_dgs), inputs=inputs,
                         oltc=ctx.oltc, plant_kind="quasi_static")


def build_controller(strategy: str, ctx: DayContext,
                     factory: Callable[[StrategyContext], Controller] | None = None,
                     update_s: float = REFERENCE_UPDATE_S) -> Controller:
    """The controller of ``strategy`` for the day; one that takes references along the day
    (``set_references``: the MPC variants) is wrapped in :class:`FollowDayReferences`, with the
    capability OPF's references when its entry needs those (Q mode), the pf OPF's otherwise.

    Raises
    ------
    ValueError
        For an unknown strategy or one whose models / references were not prepared.
    """
    entry = REGISTRY.get(strategy)
    if factory is None:
        if entry is None:
            raise ValueError(f"unknown strategy {strategy!r}; choose from {list(REGISTRY)}")
        factory = entry.factory
    if entry is None:
        entry = StrategyEntry(strategy, factory, "custom strategy", "custom")
    sctx = _strategy_context(ctx, entry)
    ctrl = factory(sctx)
    if ctx.other_dgs != "unity":
        ctrl = with_other_dgs(ctrl, sctx, ctx.other_dgs)
    takes_refs = (entry.needs.references or entry.needs.q_references or entry.needs.all_hours
                  if entry.family != "custom" else True)
    if ctx.fixed_references:  # one operating point: the factory's references hold all day
        takes_refs = False
    if takes_refs and callable(getattr(ctrl, "set_references", None)):
        q = entry.needs.q_references if entry.family != "custom" else isinstance(
            ctrl, QModeMPCController)
        refs = ctx.references_q if q else ctx.references_pf
        if refs is None:
            raise ValueError(f"strategy {strategy}: OPF references were not prepared")
        ctrl = FollowDayReferences(ctrl, refs, ctx.profile.start_h, update_s)
    return ctrl


def run_day(strategy: str, ctx: DayContext, *,
            factory: Callable[[StrategyContext], Controller] | None = None,
            record_s: float = 2.0, update_s: float = REFERENCE_UPDATE_S,
            on_step: Callable[[float], None] | None = None) -> DayResult:
    """Run ``strategy`` over ``ctx.profile`` on the quasi-static plant.

    Parameters
    ----------
    strategy : str
        A name of the registry (:data:`mvmpc.studies.strategies.REGISTRY`; or a label for
        ``factory``).
    ctx : DayContext
        From :func:`prepare_day` with ``strategy`` among its strategies.
    factory : callable, optional
        A custom ``f(StrategyContext) -> Controller``.
    record_s : float
        Recording interval (s); 2 s (the control period) keeps a day fast.
    update_s : float
        Interval of the MPC reference updates (s).
    on_step : callable, optional
        Called with the simulated time after every control step.

    Returns
    -------
    DayResult
        A failing simulation does not raise: ``kpis["status"] == "failed"``.
    """
    prof = ctx.profile
    ctrl = build_controller(strategy, ctx, factory, update_s)
    spec = ClosedLoopSpec(name=f"day_{strategy}", hour=ctx.hour, duration_s=prof.duration_s,
                          record_s=record_s, net=ctx.net, plant_kind="quasi_static",
                          buses=ctx.recorded, plant=STUDY_PLANT)
    drive = ctx.drive if ctx.drive is not None else ProfileDrive(prof, ctx.net)
    res = run_controller(spec, ctrl, ctx.setup, drive=drive, on_step=on_step)
    frame = res.frame
    t = frame["t_s"].to_numpy(dtype=float)
    frame.insert(1, "hour", np.mod(prof.start_h + t / 3600.0, 24.0))
    n_upd = 0
    if isinstance(ctrl, FollowDayReferences):
        n_upd = ctrl.n_updates
        # the references in force at each sample: those of the last update instant
        t_upd = np.floor(t / ctrl.update_s + 1e-9) * ctrl.update_s
        v = ctrl.references.v_table(prof.start_h + t_upd / 3600.0)
        for j, node in enumerate(ctrl.references.nodes):
            col = f"v_ref:{node}"
            if col in frame:
                frame[col] = v[:, j]
    kpis: dict[str, Any] = {"strategy": strategy, "status": res.status, "error": res.error,
                            "fallbacks": res.n_fallbacks, "wall_s": res.wall_s}
    kpis.update(day_kpis(frame, ctx.setup, buses=ctx.assessed))
    kpis["n_steps"] = math.floor(prof.duration_s / ctrl.sampling_time_s + 1e-9) + 1
    kpis["steps_per_s"] = kpis["n_steps"] / res.wall_s if res.wall_s > 0 else math.nan
    kpis["tap_operations"] = int(res.tap_operations)
    return DayResult(strategy, res, kpis, n_upd)


# --------------------------------------------------------------------------------------------
# the day run with its files
# --------------------------------------------------------------------------------------------


def _kpi_table(rows: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    df = pd.DataFrame(list(rows))
    for c in KPI_COLUMNS:
        if c not in df:
            df[c] = np.nan
    return df[list(KPI_COLUMNS)]


def _report_md(table: pd.DataFrame, info: Mapping[str, Any]) -> str:
    lines = [f"# A day in closed loop ({info['hours']:g} h from {info['start_h']:g} h, "
             f"seed {info['seed']})", ""]
    lines.append("Quasi-static plant, every 2 s, driven by the day profile (periodic PCHIP through "
                 "the paper's four hours, cloud transients on DG3/DG4, load and wind noise; "
                 "docs/day.md). KPIs on all MV buses N02–N32, band 0.9–1.1 p.u.")
    lines.append("")
    cols = [("strategy", "strategy", "{}"), ("time_outside_s", "outside (s)", "{:.0f}"),
            ("violation_energy_pus", "violation (p.u.·s)", "{:.3f}"),
            ("v_max_pu", "V max", "{:.4f}"), ("v_min_pu", "V min", "{:.4f}"),
            ("tap_operations", "taps", "{:.0f}"), ("dg_q_energy_mvarh", "∫|Q| (Mvarh)", "{:.1f}"),
            ("losses_mwh", "losses (MWh)", "{:.3f}"), ("fallbacks", "QP fallbacks", "{:.0f}"),
            ("wall_s", "wall (s)", "{:.1f}")]
    lines.append("| " + " | ".join(c[1] for c in cols) + " |")
    lines.append("|" + "|".join("---" if i == 0 else "---:" for i in range(len(cols))) + "|")
    for _, r in table.iterrows():
        cells = []
        for key, _label, fmt in cols:
            v = r.get(key)
            cells.append("—" if v is None or (isinstance(v, float) and not math.isfinite(v))
                         else fmt.format(v))
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def run_days(
    out_dir: str | Path,
    strategies: Sequence[str] = DAY_STRATEGIES,
    config: DayProfileConfig | None = None,
    *,
    model: Any = None,
    progress: Callable[[str], None] | None = None,
    figures: bool = True,
    store: ResultStore | None = None,
) -> dict[str, Any]:
    """Run every strategy over the day and write the results, each strategy as it finishes.

    Files in ``out_dir``:

    * ``profile.parquet`` (the day profile, :meth:`DayProfile.to_frame`);
    * per strategy ``<strategy>/timeseries.parquet`` (every 2 s) and ``<strategy>/timeseries.csv``
      (every :data:`REPORT_SAMPLE_S` s, for ``mvmpc report`` / ``report.html``);
    * ``day_kpis.csv`` (:data:`KPI_COLUMNS`, rewritten after each strategy);
    * ``day.json``: status (``running`` / ``complete`` / ``failed`` / ``interrupted``), provenance
      (:func:`mvmpc.scenarios.provenance.provenance`: versions, commit, configuration, seeds),
      the profile's construction, the KPIs, time outside per hour of the day, preparation time;
    * ``summary.json`` + ``report.md`` (the layout ``mvmpc report`` renders: one run per strategy);
    * ``day.png`` (:func:`plot_day`).

    Parameters
    ----------
    out_dir : str or Path
        The output folder.
    strategies : sequence of str, default :data:`DAY_STRATEGIES`
        The strategies run.
    config : DayProfileConfig, optional
        The day profile's settings; default ``DayProfileConfig()``.
    model : ImpulseResponseModel, optional
        The identified model; default identified here.
    progress : callable, optional
        Called with a progress message.
    figures : bool, default True
        Also draw ``day.png``.
    store : ResultStore, optional
        Where the models and OPF references are kept between processes
        (:mod:`mvmpc.studies.result_store`); ``day.json``'s ``result_store`` says which came
        from it.

    Returns
    -------
    dict
        ``rows`` (KPI dicts), ``status``, ``failures``, ``files``, ``wall_s``, ``prepare_s``.
    """
    w0 = time.perf_counter()
    started = now_utc()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    note = progress or (lambda _label: None)
    cfg = config or DayProfileConfig()
    strategies = list(strategies)
    if not strategies:
        raise ValueError("no strategy to run")
    unknown = [s for s in strategies if s not in REGISTRY]
    if unknown:
        raise ValueError(f"unknown strategies {unknown}; choose from {list(REGISTRY)}")
    note("day profile")
    profile = build_day_profile(cfg)
    write_atomic(out / "profile.parquet", lambda p: profile.to_frame().to_parquet(p))
    ctx = prepare_day(profile, strategies, model=model, progress=note, store=store)
    prov = provenance(
        {"strategies": strategies, "profile": profile.meta["config"],
         "record_s": 2.0, "reference_update_s": REFERENCE_UPDATE_S,
         "plant": "quasi_static", "out_dir": str(out),
         "result_store": None if store is None else str(store.root)},
        seed={"profile": cfg.seed, **ctx.seeds},
    )
    fields = {
        "result_store": ctx.from_store,
        "profile": {k: v for k, v in profile.meta.items() if k != "config"},
        "references": {
            "pf": ctx.references_pf.status if ctx.references_pf else None,
            "q": ctx.references_q.status if ctx.references_q else None,
            "method": "periodic PCHIP of the four hours' OPF references, updated every "
                      f"{REFERENCE_UPDATE_S:g} s",
        },
    }
    return write_day_runs(
        out, ctx, strategies, prov=prov, fields=fields, seed=cfg.seed, w0=w0, started=started,
        report_md=lambda table: _report_md(table, {"hours": cfg.hours, "start_h": cfg.start_h,
                                                   "seed": cfg.seed}),
        progress=note, figures=figures)


def write_day_runs(
    out: Path, ctx: DayContext, strategies: Sequence[str], *, prov: Mapping[str, Any],
    fields: Mapping[str, Any], seed: Any, w0: float, started: str,
    report_md: Callable[[pd.DataFrame], str], progress: Callable[[str], None],
    figures: bool = True, title: str = "mvmpc day in closed loop",
    plot_title: str | None = None,
) -> dict[str, Any]:
    """Run every strategy of a prepared day and write its files as each finishes (the part of
    :func:`run_days` shared with a user's net's day, :mod:`mvmpc.studies.day_net`).

    Parameters
    ----------
    out : Path
        The output folder (exists).
    ctx : DayContext
        The prepared day.
    strategies : sequence of str
        Registry names, run in this order.
    prov : mapping
        The provenance recorded in ``day.json``.
    fields : mapping
        Extra top-level fields of ``day.json`` (before ``prepare_s``, ``kpis``, ...).
    seed : object
        Recorded as ``seed`` in ``summary.json``.
    w0 : float
        ``time.perf_counter()`` at the start of the study (s).
    started : str
        UTC start time (ISO 8601).
    report_md : callable
        ``f(kpi_table) -> str``, the text of ``report.md``.
    progress : callable
        Called with a progress message before each strategy.
    figures : bool, default True
        Also draw ``day.png``.
    title : str
        ``summary.json`` title (the HTML report's).
    plot_title : str, optional
        Title of ``day.png`` (default :func:`plot_day`'s).

    Returns
    -------
    dict
        ``rows``, ``status``, ``failures``, ``files``, ``wall_s``, ``prepare_s``.
    """
    note = progress
    rows: list[dict[str, Any]] = []
    frames: dict[str, pd.DataFrame] = {}

    def summary(lg: RunLedger) -> dict[str, Any]:
        return {"kind": "day", "title": title,
                "runs": {r["strategy"]: {k: v for k, v in r.items() if k != "strategy"}
                         for r in rows},
                "versions": prov["versions"], "seed": seed, "wall_s": lg.wall_s}

    ledger = RunLedger(out / "day.json", jobs=list(strategies), provenance=dict(prov), t0=w0,
                       started_utc=started, also=[(out / "summary.json", summary)], fields={
        **fields,
        "prepare_s": ctx.prepare_s, "kpis": {}, "outside_by_hour_s": {},
        "labels": {s: STRATEGY_LABELS.get(s, s) for s in strategies},
    })
    state = ledger.state
    ledger.save()
    with ledger.interruptible():
        for name in strategies:
            note(f"day {name}")
            with ledger.job(name):
                res = run_day(name, ctx)
                _write_strategy(out / name, res, ctx.profile.dt_s)
                row = dict(res.kpis)
                row["reference_updates"] = res.reference_updates
                rows.append(row)
                frames[name] = res.frame
                state["kpis"][name] = row
                state["outside_by_hour_s"][name] = outside_by_hour(res.frame, ctx.setup,
                                                                   ctx.assessed)
                write_atomic(out / "day_kpis.csv", lambda p: _kpi_table(rows).to_csv(
                    p, index=False, float_format="%.6g"))
                if res.kpis["status"] != "ok":
                    state["failures"][name] = {"error_type": "SimulationError",
                                               "error": res.kpis.get("error", "")}
        ledger.close(failed=bool(state["failed"]) or any(r["status"] != "ok" for r in rows))
    files: dict[str, Any] = {"kpis": out / "day_kpis.csv", "json": out / "day.json",
                             "profile": out / "profile.parquet"}
    if rows:
        table = _kpi_table(rows)
        (out / "report.md").write_text(report_md(table), encoding="utf-8")
        files["report_md"] = out / "report.md"
        if figures and ledger.interrupt is None:
            try:
                files["figure"] = plot_day(frames, out / "day.png", ctx.setup, ctx.assessed,
                                           plot_title)
            except Exception as exc:  # a broken figure must not lose the results
                state["failures"]["day.png"] = {"error_type": type(exc).__name__,
                                                "error": str(exc)}
    ledger.save()
    ledger.reraise()
    return {"rows": rows, "status": ledger.status, "failures": state["failures"],
            "files": files, "wall_s": ledger.wall_s, "prepare_s": ctx.prepare_s}


def _write_strategy(folder: Path, res: DayResult, dt_s: float) -> None:
    """``<strategy>/timeseries.parquet`` (every sample) and ``timeseries.csv`` (every
    :data:`REPORT_SAMPLE_S` s)."""
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / "timeseries.parquet",
                 lambda p: res.frame.to_parquet(p, index=False))
    step = max(1, round(REPORT_SAMPLE_S / dt_s))
    write_atomic(folder / "timeseries.csv", lambda p: res.frame.iloc[::step].to_csv(
        p, index=False, float_format="%.8g"))
