"""A day in closed loop on a SimBench net, driven by the net's own year of profiles.

``mvmpc day --net simbench:CODE[@CASE] (--date YYYY-MM-DD | --worst-day)`` runs the strategies
over one day of the net's 15-min profiles (:mod:`mvmpc.scenarios.simbench_profiles`) on the
quasi-static plant, every 2 s, with the same control set-up ``mvmpc compare --net`` uses (the
automatic choices of :func:`mvmpc.network.user_config.load_control_config`, or ``--config``).
:func:`prepare_net_day` builds the :class:`~mvmpc.studies.day.DayContext`;
:func:`run_net_days` runs and writes it through :func:`mvmpc.studies.day.write_day_runs` (the
benchmark day's files, KPI names and report layout).

Modelling statement (``docs/day.md``, "A SimBench day")
-------------------------------------------------------
* **Profiles**: SimBench's absolute 15-min powers (``simbench.get_absolute_values(net,
  profiles_instead_of_study_cases=True)``: reference power x relative profile), of loads (P and
  Q) and sgens (P), resampled to the 2-s control grid by PCHIP through the quarter hours
  (:func:`~mvmpc.scenarios.simbench_profiles.day_on_grid`: exact at every quarter hour, C1, no
  overshoot). ``@CASE`` multiplies the year by the study case's factors
  (:func:`~mvmpc.scenarios.simbench_profiles.simbench_year`), a what-if scaling.
* **Day**: the 96 quarter hours (24 h of physical time) from the local midnight of the date (the
  DST days: module docstring of :mod:`~mvmpc.scenarios.simbench_profiles`); ``start_h`` and
  ``hours`` pick a window inside it.
* **Initial state**: the plant is built on the prepared net with every load and sgen at its
  value at the start (:meth:`~mvmpc.scenarios.simbench_profiles.DayOnGrid.initial_net`), tap at
  the net's position, every DG at unity power factor: the run starts in equilibrium.
* **Drive** (:class:`NetProfileDrive`): at every control instant, before the measurement, every
  load's P and Q (absolute, signed: SimBench loads' Q changes sign) and every sgen's P reference
  (the manipulated DGs' too) are set to the sample of that instant in one
  :meth:`~mvmpc.plant.common.EventHandling.set_exogenous` call and held for the 2-s step. The
  DGs follow their P reference through their 1-s lag. SimBench's wind profiles dip to -2e-5 of
  the rating at standstill: a DG's P reference is clipped at 0 (a DG does not consume). The
  plant's loads are those of every study (``STUDY_PLANT``: P constant current, Q constant
  impedance, relative to each load's voltage at the start, ``docs/modelling.md``): the profile
  value is the consumption at that voltage.
* **Strategies**: by default those that need no plant experiment (:data:`NET_DAY_STRATEGIES`;
  the relay only with an OLTC). The identified-model MPCs (``mpc_paper``, ``mpc_q*``, ...) run
  only when named: their model is identified on the plant at the day's start (step experiments,
  as ``compare --net`` does at the net's operating point) and their OPF references are one OPF
  at the day's start, held all day (:attr:`~mvmpc.studies.day.DayContext.fixed_references`);
  ``mpc_scheduled`` (the benchmark's four hours) and, without an OLTC, the relay cannot run and
  are refused with the reason. ``mpc`` and ``ofo`` need neither: their model is the net's
  power-flow sensitivities, refreshed as the operating point moves; ``mpc`` runs in band mode.
* **KPIs**: :func:`~mvmpc.report.day_kpis.day_kpis` (same names as the benchmark's day) over the
  net's MV buses (nominal voltage in (1, 36] kV, slack excluded), the band of the set-up.
* **Worst day** (``worst_day=True``): :func:`mvmpc.studies.screen.screen_profiles` on the year
  (the set-up's band), its ``worst_day``: the largest ``violation_pu_h``; in a year without
  violation, the largest ``max_excess_pu`` (the day closest to the band edge).
"""

from __future__ import annotations

import datetime as _dt
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.control.opf import OPFConfig
from mvmpc.scenarios.provenance import provenance
from mvmpc.scenarios.simbench_profiles import (
    STEP_S,
    DayOnGrid,
    YearProfiles,
    day_on_grid,
    simbench_year,
)
from mvmpc.studies.day import DayContext, write_day_runs
from mvmpc.studies.ledger import now_utc, write_atomic
from mvmpc.studies.result_store import Origins, ResultStore
from mvmpc.studies.strategies import REGISTRY, Needs, unmet_needs

__all__ = [
    "IDENTIFIED_NEEDS",
    "INTERPOLATION",
    "NET_DAY_STRATEGIES",
    "NetDay",
    "NetDayProfile",
    "NetProfileDrive",
    "default_net_strategies",
    "parse_date",
    "prepare_net_day",
    "run_net_days",
]

NET_DAY_STRATEGIES: tuple[str, ...] = ("no_control", "cosphi_p", "qu_ieee1547", "ofo", "mpc",
                                       "relay")
"""The default strategies of a SimBench day: none needs a plant experiment (the relay is dropped
on a net without OLTC)."""

IDENTIFIED_NEEDS: tuple[str, ...] = ("pf_model", "q_model", "references", "q_references",
                                     "all_hours")
"""Needs that mean plant experiments or OPF references: run on a SimBench day only when named."""

INTERPOLATION = ("PCHIP (scipy PchipInterpolator, Fritsch-Carlson slopes) through the 15-min "
                 "values, every 2 s: exact at every quarter hour, C1, no overshoot; sgen P "
                 "clipped at 0")
"""How the 15-min profiles become the 2-s drive (recorded in ``day.json``)."""


def parse_date(text: str) -> _dt.date:
    """``YYYY-MM-DD`` as a date; ValueError in one sentence otherwise.

    Parameters
    ----------
    text : str
        The date as given (``--date``).
    """
    try:
        if len(text) != 10:
            raise ValueError
        return _dt.date.fromisoformat(text)
    except ValueError:
        raise ValueError(f"--date {text!r} is not a date in the form YYYY-MM-DD "
                         "(e.g. 2016-06-21)") from None


def default_net_strategies(has_oltc: bool) -> tuple[str, ...]:
    """:data:`NET_DAY_STRATEGIES`, without the relay on a net without OLTC.

    Parameters
    ----------
    has_oltc : bool
        Whether the net has an OLTC.
    """
    return tuple(s for s in NET_DAY_STRATEGIES if has_oltc or s != "relay")


# --------------------------------------------------------------------------------------------
# the day's inputs and their drive
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class NetDayProfile:
    """The window of a SimBench day the closed loop plays (what :class:`DayContext` calls its
    profile).

    Attributes
    ----------
    day : DayOnGrid
        The 2-s samples; index 0 is the start.
    start_h : float
        Time of day at the start (h after the local midnight of the date).
    knots : pandas.DataFrame
        The package's 15-min values over the window (``time`` label, ``p_mw:<load>``,
        ``q_mvar:<load>``, ``sgen_p_mw:<sgen>``), written as ``profile.parquet``.
    meta : dict
        Source, date, rule, interpolation.
    """

    day: DayOnGrid
    start_h: float
    knots: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def dt_s(self) -> float:
        """Sampling interval (s)."""
        return self.day.dt_s

    @property
    def n_samples(self) -> int:
        """Number of 2-s samples, both ends included."""
        return len(self.day.t_s)

    @property
    def duration_s(self) -> float:
        """Length of the window (s)."""
        return float(self.day.t_s[-1] - self.day.t_s[0])

    def to_frame(self) -> pd.DataFrame:
        """The 15-min values of the window (:attr:`knots`)."""
        return self.knots


def _knots(year: YearProfiles, date: _dt.date, start_h: float, hours: float) -> pd.DataFrame:
    """The year's quarter hours inside ``[start, start + hours]`` of ``date``."""
    k0 = year.day_start(date)
    a = int(np.ceil(start_h * 3600.0 / STEP_S - 1e-9))
    b = int(np.floor((start_h + hours) * 3600.0 / STEP_S + 1e-9))
    idx = (k0 + np.arange(a, b + 1)) % year.n_steps
    cols: dict[str, Any] = {"t_s": np.arange(a, b + 1) * STEP_S,
                            "time": pd.to_datetime(year.time[idx])}
    for j, n in enumerate(year.load_names):
        cols[f"p_mw:{n}"] = year.load_p_mw[idx, j]
        cols[f"q_mvar:{n}"] = year.load_q_mvar[idx, j]
    for j, n in enumerate(year.sgen_names):
        cols[f"sgen_p_mw:{n}"] = year.sgen_p_mw[idx, j]
    return pd.DataFrame(cols)


class NetProfileDrive:
    """The ``drive(plant, t_s)`` callback that plays a :class:`NetDayProfile` into a plant.

    Every load's P and Q (MW, Mvar, consumption positive, any sign) and every sgen's P
    reference (MW, >= 0: clipped) are set at each control instant from the sample of that
    instant (module docstring); loads and sgens the profiles do not name keep their values.

    Parameters
    ----------
    profile : NetDayProfile
        The window.
    net : pandapowerNet
        The net the plant was built from (its load and sgen order is the plant's).
    """

    def __init__(self, profile: NetDayProfile, net: Any) -> None:
        day = profile.day
        lpos = {n: j for j, n in enumerate(day.load_names)}
        spos = {n: j for j, n in enumerate(day.sgen_names)}
        load_names = [str(n) for n in net.load.name]
        dg_names = [str(n) for n in net.sgen.name]
        n = profile.n_samples

        def table(names: list[str], pos: Mapping[str, int], data: np.ndarray,
                  const: np.ndarray) -> np.ndarray:
            out = np.repeat(const[None, :].astype(float), n, axis=0)
            for i, name in enumerate(names):
                if name in pos:
                    out[:, i] = data[:, pos[name]]
            return np.ascontiguousarray(out)

        self._lp = table(load_names, lpos, day.load_p_mw, net.load.p_mw.to_numpy(float))
        self._lq = table(load_names, lpos, day.load_q_mvar, net.load.q_mvar.to_numpy(float))
        self._p = np.maximum(table(dg_names, spos, day.sgen_p_mw,
                                   net.sgen.p_mw.to_numpy(float)), 0.0)
        self.load_names, self.dg_names = tuple(load_names), tuple(dg_names)
        self.missing = tuple(x for x in load_names if x not in lpos) + tuple(
            x for x in dg_names if x not in spos)
        self._dt = profile.dt_s
        self._n = n

    def __call__(self, plant: Any, t_s: float) -> None:
        """Set the plant's loads and DG P references to the sample at ``t_s`` (s from the
        start)."""
        k = min(round(t_s / self._dt), self._n - 1)
        plant.set_exogenous(dg_p_mw=self._p[k], load_p_mw=self._lp[k], load_q_mvar=self._lq[k])


# --------------------------------------------------------------------------------------------
# preparation
# --------------------------------------------------------------------------------------------


@dataclass
class NetDay:
    """A SimBench day ready to run: the context and what ``day.json`` records.

    Attributes
    ----------
    ctx : DayContext
        The prepared day (profile, set-up, initial net, OLTCs, buses, references, models).
    strategies : tuple of str
        The strategies to run.
    date : datetime.date
    date_rule : str
        Why this date (given, or the worst-day rule and the screen's reason).
    info : dict
        Source, configuration, automatic choices, references, models (JSON-ready).
    """

    ctx: DayContext
    strategies: tuple[str, ...]
    date: _dt.date
    date_rule: str
    info: dict[str, Any] = field(default_factory=dict)


def _unavailable(study: Any) -> dict[str, str]:
    """The needs a SimBench day cannot meet, with the reason (``compare --net``'s, plus)."""
    out = dict(study.unavailable)
    out["all_hours"] = ("gain scheduling needs models at the benchmark's four hours; a SimBench "
                        "day has one net")
    return out


def prepare_net_day(
    source: Any,
    user: Any,
    *,
    date: _dt.date | None = None,
    worst_day: bool = False,
    strategies: Sequence[str] | None = None,
    hours: float = 24.0,
    start_h: float = 0.0,
    year: YearProfiles | None = None,
    progress: Callable[[str], None] | None = None,
    store: ResultStore | None = None,
) -> NetDay:
    """Pick the date, resample its profiles, build the initial net and what the strategies need.

    Parameters
    ----------
    source : NetSource
        The ``--net`` source (:func:`mvmpc.network.sources.load_source`): its ``raw`` net
        carries the profiles, its spec the study case.
    user : UserConfig
        The control configuration applied to ``source.net``
        (:func:`mvmpc.network.user_config.load_control_config`).
    date : datetime.date, optional
        The day (exactly one of ``date`` / ``worst_day``).
    worst_day : bool
        Screen the year and take its worst day (module docstring).
    strategies : sequence of str, optional
        Registry names; default :func:`default_net_strategies`.
    hours : float
        Length of the window (h, in (0, 24]).
    start_h : float
        Start of the window (h after the local midnight of the date).
    year : YearProfiles, optional
        The year, if already read (default :func:`simbench_year` of ``source.raw``).
    progress : callable, optional
        Called with a short label before each stage.
    store : ResultStore, optional
        Where the models and OPF references are kept between processes
        (:mod:`mvmpc.studies.result_store`; ``ctx.from_store`` says which came from it).

    Raises
    ------
    ValueError
        One sentence: no profiles, a date outside them, a bad window, both or neither of
        ``date`` / ``worst_day``, a strategy that cannot run on the net, a configuration whose
        ``operating_point`` is not 1 (:class:`~mvmpc.scenarios.simbench_profiles.ProfileError`
        is a ValueError).
    """
    from mvmpc.studies.compare_study import user_study  # the set-up compare --net uses

    w0 = time.perf_counter()
    note = progress or (lambda _label: None)
    label = source.label
    if (date is None) == (not worst_day):
        raise ValueError("give exactly one of --date YYYY-MM-DD or --worst-day")
    op = user.spec.operating_point
    if op.loads != 1.0 or op.dgs != 1.0:
        raise ValueError(f"{user.label}: operating_point scales the net's one operating point; "
                         "a SimBench day is driven by its profiles: leave operating_point at 1 "
                         "and use @CASE for a scaling")
    setup = user.setup
    study = user_study(user.net, setup, None, False)
    has_oltc = bool(study.oltc.has_oltc)
    unavailable = _unavailable(study)
    if strategies is None:
        names = default_net_strategies(has_oltc)
    else:
        names = tuple(strategies)
        unknown = [s for s in names if s not in REGISTRY]
        if unknown or not names:
            raise ValueError(f"unknown strategies {unknown}; choose from {list(REGISTRY)}")
        for s in names:
            why = unmet_needs(REGISTRY[s], unavailable)
            if why:
                raise ValueError(f"strategy {s} cannot run on {label}: {why}")
    if year is None:
        note("profiles")
        year = simbench_year(source.raw, case=source.spec.case, label=label)
    if worst_day:
        from mvmpc.studies.screen import screen_profiles

        note("screening the year")
        band = (float(setup.v_min_pu), float(setup.v_max_pu))
        scr = screen_profiles(source.net, year, band=band,
                              band_rule=f"the set-up's band {band[0]:g}-{band[1]:g} p.u.",
                              label=label)
        day_date = scr.worst_day
        rule = (f"--worst-day: the worst day of mvmpc screen (largest violation_pu_h; without "
                f"violation the largest max_excess_pu): {scr.worst_reason}")
    elif date is not None:
        day_date, rule = date, "--date: given"
    day = day_on_grid(year, day_date, dt_s=float(setup.sampling_time_s), hours=hours,
                      start_h=start_h)
    knots = _knots(year, day_date, start_h, hours)
    date = day_date
    meta = {"source": year.meta.get("source"), "scaled": year.meta.get("scaled"),
            "date": date.isoformat(), "date_rule": rule, "start_h": start_h, "hours": hours,
            "dt_s": day.dt_s, "interpolation": INTERPOLATION,
            "initial_state": "every load and sgen at its value at the start (initial_net), "
                             "tap at the net's position, DGs at unity power factor"}
    profile = NetDayProfile(day=day, start_h=start_h, knots=knots, meta=meta)
    net = day.initial_net(user.net)
    net.sgen["p_mw"] = np.maximum(net.sgen.p_mw.to_numpy(float), 0.0)
    drive = NetProfileDrive(profile, net)
    ctx = DayContext(profile=profile, setup=setup, net=net, recorded=study.recorded,
                     assessed=tuple(study.assessed), oltc=study.oltc_arg(), hour="base",
                     drive=drive, other_dgs=user.spec.other_dgs, fixed_references=True)
    refs_info = _prepare_identified(ctx, names, note, store)
    ctx.prepare_s = time.perf_counter() - w0
    info = {"references": refs_info,
            "strategies_default": strategies is None,
            "without_profile": list(drive.missing),
            "has_oltc": has_oltc, "busbars": study.busbars(),
            "assessed_buses": len(study.assessed)}
    return NetDay(ctx=ctx, strategies=names, date=date, date_rule=rule, info=info)


def _prepare_identified(ctx: DayContext, names: Sequence[str], note: Callable[[str], None],
                        store: ResultStore | None = None) -> dict[str, Any]:
    """Models and OPF references of the named identified-model strategies, on the initial net
    (module docstring); what was prepared, for ``day.json``."""
    need = Needs.union(REGISTRY[s].needs for s in names)
    out: dict[str, Any] = {"rule": "none needed" if not any(
        getattr(need, n) for n in IDENTIFIED_NEEDS) else
        "one OPF on the net at the day's start, held all day; models identified on the plant "
        "at the day's start (step method)"}
    if not any(getattr(need, n) for n in IDENTIFIED_NEEDS):
        return out
    origins = Origins(store)

    def identify(kind: str) -> Any:
        res, _ = origins.identification(ctx.net, ctx.hour, setup=ctx.setup, input_kind=kind)
        ctx.seeds[f"{kind}_{ctx.hour}"] = res.seeds()
        return res.model

    def opf(kind: str) -> Any:
        cfg = OPFConfig(q_mode="capability") if kind == "q" else None
        return origins.opf(ctx.net, ctx.setup, kind, ctx.hour, cfg)[0]

    if need.pf_model:
        note("identification at the day's start")
        ctx.model = identify("pf")
    if need.references:
        note("OPF references at the day's start")
        ctx.opf_pf = {ctx.hour: opf("pf")}
        out["pf"] = ctx.opf_pf[ctx.hour].status
    if need.q_model:
        note("Q-mode identification at the day's start")
        ctx.q_model = identify("q")
    if need.q_references:
        note("Q-mode OPF references at the day's start")
        ctx.opf_q = {ctx.hour: opf("q")}
        out["q"] = ctx.opf_q[ctx.hour].status
    ctx.from_store = origins.record()
    return out


# --------------------------------------------------------------------------------------------
# the run with its files
# --------------------------------------------------------------------------------------------


def _report_md(table: pd.DataFrame, nd: NetDay, label: str) -> str:
    from mvmpc.studies.day import _report_md as bench_md

    prof = nd.ctx.profile
    head = (f"# A day in closed loop on {label}: {nd.date.isoformat()} "
            f"({prof.duration_s / 3600.0:g} h from {prof.start_h:g} h)")
    text = bench_md(table, {"hours": prof.duration_s / 3600.0, "start_h": prof.start_h,
                            "seed": "-"}).split("\n")
    body = "\n".join(text[4:])  # the benchmark's table, without its title and profile line
    s = nd.ctx.setup
    return "\n".join([
        head, "",
        f"Date: {nd.date_rule}. Quasi-static plant, every 2 s, driven by SimBench's 15-min "
        f"profiles ({INTERPOLATION}). KPIs on the net's {len(nd.ctx.assessed)} MV buses, band "
        f"{s.v_min_pu:g}-{s.v_max_pu:g} p.u. (docs/day.md, \"A SimBench day\").", "",
        body])


def run_net_days(out_dir: str | Path, nd: NetDay, *, source: Any = None, user: Any = None,
                 progress: Callable[[str], None] | None = None,
                 figures: bool = True) -> dict[str, Any]:
    """Run the strategies of a prepared SimBench day and write the benchmark day's files.

    Files in ``out_dir``: as :func:`mvmpc.studies.day.run_days` (``day_kpis.csv``, ``day.json``,
    ``summary.json``, ``report.md``, ``day.png``, ``<strategy>/timeseries.*``), with
    ``profile.parquet`` holding the package's 15-min values of the window; ``day.json`` adds
    ``network`` (the source, its preparation, the configuration and every automatic choice),
    ``date``, ``date_rule``, ``interpolation``, ``initial_state`` and ``references``.

    Parameters
    ----------
    out_dir : str or Path
        The output folder.
    nd : NetDay
        From :func:`prepare_net_day`.
    source : NetSource, optional
        Recorded (:meth:`~mvmpc.network.sources.NetSource.record`).
    user : UserConfig, optional
        Recorded (the configuration file, its content, the automatic choices).
    progress : callable, optional
        Called with a progress message.
    figures : bool, default True
        Also draw ``day.png``.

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
    ctx = nd.ctx
    prof = ctx.profile
    label = source.label if source is not None else str(getattr(ctx.net, "name", "") or "net")
    write_atomic(out / "profile.parquet", lambda p: prof.to_frame().to_parquet(p, index=False))
    network: dict[str, Any] = {"source": source.record() if source is not None else None}
    if user is not None:
        network.update({"config_file": user.path, "config_sha256": user.sha256,
                        "config": user.content(), "auto": user.info})
    prov = provenance(
        {"strategies": list(nd.strategies), "network": network, "date": nd.date.isoformat(),
         "start_h": prof.start_h, "hours": prof.duration_s / 3600.0, "record_s": 2.0,
         "plant": "quasi_static", "out_dir": str(out)},
        seed=dict(ctx.seeds) or None,
    )
    fields = {
        "result_store": ctx.from_store,
        "network": network,
        "date": nd.date.isoformat(), "date_rule": nd.date_rule,
        "profile": {k: v for k, v in prof.meta.items()},
        "references": nd.info.get("references"),
        "setup": {"controlled_buses": list(ctx.setup.controlled_nodes),
                  "manipulated_dgs": list(ctx.setup.manipulated_dgs),
                  "measured_disturbance_dgs": list(ctx.setup.measured_disturbance_dgs),
                  "band_pu": [ctx.setup.v_min_pu, ctx.setup.v_max_pu],
                  "assessed_buses": list(ctx.assessed), "other_dgs": ctx.other_dgs},
        "choices": nd.info,
    }
    return write_day_runs(
        out, ctx, nd.strategies, prov=prov, fields=fields, seed=None, w0=w0, started=started,
        report_md=lambda table: _report_md(table, nd, label), progress=note, figures=figures,
        title=f"mvmpc day on {label}, {nd.date.isoformat()}",
        plot_title=f"{label}, {nd.date.isoformat()}: MV voltage envelope "
                   f"({len(ctx.assessed)} buses), tap, reactive power")
