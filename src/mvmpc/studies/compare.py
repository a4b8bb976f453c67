"""Compare the paper's MPC with the baselines a DSO would run, on the same plant and disturbances.

:func:`compare` runs every strategy on Experiment 1 (Table 1) at the four hours and on Experiment 2
(loads N03 and N18 disconnected at 180 s) at 7am, each on the benchmark plant through
:func:`mvmpc.scenarios.closed_loop.run_controller`, and writes ``compare.csv``, ``compare.md``,
one KPI bar chart per run (``kpis_<run>.png``), one N18 overlay per run (``n18_<run>.png``),
``compare_traces.csv`` (per run and strategy the N18 voltage, the run's worst MV bus voltage and
the tap position, 1-s samples; :data:`TRACE_COLUMNS`), ``compare.json`` (what produced the
comparison: versions, date, runs, strategies and their settings, the verdict) and
``report.html`` (:func:`mvmpc.report.html.write_html_report`).

``compare(out, net=..., setup=..., runs=...)`` runs the same comparison on a user's pandapower net
(``mvmpc compare --net FILE.json --config FILE.yaml``, :mod:`mvmpc.studies.compare_config`,
``docs/networks.md``): one operating point ``base``, voltages assessed on its MV buses,
``worst_<run>.png`` (worst controlled bus) instead of the N18 overlays, and the strategies that do
not apply (``mpc_scheduled``; ``relay`` without an OLTC) skipped with their reason.

Strategies (:data:`STRATEGIES`)
-------------------------------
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

import math
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.control.base import ControlAction, Controller
from mvmpc.control.local_laws import (
    QU,
    QU_EU_LINEAR,
    QU_IEEE1547_CAT_B,
    Combined,
    CosPhiP,
    FixedPowerFactor,
    NoControl,
    VoltageRelay,
    VoltageRelayConfig,
    dg_terminals,
)
from mvmpc.control.mpc import MPCConfig
from mvmpc.control.mpc_controller import MPCController, QModeMPCController
from mvmpc.control.oltc import OLTCConfig
from mvmpc.control.opf import OPFConfig, OPFResult, mv_bus_mask, opf_references
from mvmpc.control.scheduling import ScheduledMPCController
from mvmpc.network import HOURS, benchmark_net, control_setup
from mvmpc.network.benchmark import OLTC_NAME
from mvmpc.network.control_setup import ControlSetup
from mvmpc.plant.events import Event
from mvmpc.scenarios.closed_loop import ClosedLoopResult, ClosedLoopSpec, run_controller
from mvmpc.scenarios.experiments import (
    EXPERIMENT1_DURATION_S,
    EXPERIMENT2_DURATION_S,
    EXPERIMENT2_DWELL_TIME_S,
    experiment1_events,
    experiment2_events,
)
from mvmpc.scenarios.provenance import file_sha256, package_versions, provenance, write_json_atomic
from mvmpc.signals import Measurement, Setpoints

__all__ = [
    "CSV_COLUMNS",
    "LOCAL_STRATEGIES",
    "MPC_STRATEGIES",
    "STRATEGIES",
    "TRACE_COLUMNS",
    "CommandLog",
    "CompareRun",
    "StrategyContext",
    "compare",
    "compare_runs",
    "default_strategies",
    "kpi_row",
    "reversals",
]

LOCAL_STRATEGIES: tuple[str, ...] = (
    "no_control", "fixed_pf_0.95", "cosphi_p", "qu_ieee1547", "qu_eu", "relay",
)
"""The baselines, in table order."""
MPC_STRATEGIES: tuple[str, ...] = (
    "mpc_paper", "mpc_exact", "mpc_smooth", "mpc_per_node", "mpc_scheduled", "mpc_q",
    "mpc_q_best",
)
#: Move-suppression weight of the smoothed variants (R_delta on pf or Q-per-rating moves).
R_DELTA_SMOOTH = 1.0
#: Strategies that need models beyond the 7am pf model.
_NEEDS_Q_MODEL = ("mpc_q", "mpc_q_best")
_NEEDS_ALL_HOURS = ("mpc_scheduled",)
"""The MPC variants, in table order."""
STRATEGIES: tuple[str, ...] = LOCAL_STRATEGIES + MPC_STRATEGIES
"""Every default strategy, in table order."""

STRATEGY_LABELS: Mapping[str, str] = {
    "no_control": "no control (unity pf, fixed tap)",
    "fixed_pf_0.95": "fixed pf 0.95 absorbing",
    "cosphi_p": "cos φ(P): 1 up to 0.5 Pn, 0.9 at Pn",
    "qu_ieee1547": "Q(U) IEEE 1547-2018 cat. B, 5 s",
    "qu_eu": "Q(U) European linear ±0.33 @ 0.93/1.07, 5 s",
    "relay": "OLTC relay N02 1.00 ± 0.0125 p.u., 30 s; DGs at unity",
    "mpc_paper": "paper MPC (λ = 0) + OLTC logic (Ts 75 s)",
    "mpc_exact": "exact-penalty MPC (λ = 1000) + OLTC logic (Ts 75 s)",
    "mpc_smooth": "exact-penalty MPC with move suppression (R_Δ = 1) + OLTC logic",
    "mpc_per_node": "exact-penalty MPC, one slack pair per node + per-node OLTC logic",
    "mpc_scheduled": "gain-scheduled MPC (pf models at the four hours, nearest by DG P)",
    "mpc_q": "Q-mode MPC (Q in both directions within capability) + OLTC logic",
    "mpc_q_best": "Q-mode MPC + move suppression + per-node slacks and OLTC logic",
}

OSC_WINDOW_S = 200.0
"""Window (s) at the end of each run over which the oscillation metric is computed."""
OSC_HYSTERESIS = 1e-3
"""Reversal hysteresis of the oscillation metric (pf, or p.u. of rating for Q commands)."""
OSC_LIMIT = 3
"""A run oscillates when some DG's command reverses at least this often in the window."""
OUTSIDE_TOL_PU = 1e-4
"""Excursions beyond the band smaller than this (p.u.) do not count in ``time_outside_s``."""
TIE_TOL_PUS = 1e-9
"""Violation integrals closer than this (p.u.·s) count as a tie."""

CSV_COLUMNS: tuple[str, ...] = (
    "strategy", "run", "experiment", "hour", "status", "violation_integral_pus",
    "violation_integral_ctrl_pus", "time_outside_s", "time_outside_strict_s", "max_violation_pu",
    "max_abs_dev_pu", "v_max_pu", "v_min_pu", "n18_max_pu", "n18_final_pu", "tap_operations",
    "losses_mwh", "dg_q_energy_mvarh", "slack_time_s", "step_time_median_us", "osc_reversals",
    "pf_tv", "fallbacks", "wall_s", "error",
)
"""Columns of ``compare.csv``, in order (definitions: module docstring)."""

TRACE_COLUMNS: tuple[str, ...] = (
    "run", "strategy", "t_s", "v_n18_pu", "worst_node", "v_worst_pu", "tap_pos",
)
"""Columns of ``compare_traces.csv`` (long format, one row per run × strategy × sample).

``worst_node`` is, per run, the MV bus with the largest violation integral summed over the
strategies (the largest max ``|V − 1|`` when no bus leaves the band); ``v_worst_pu`` its voltage."""

MV_BUSES = tuple(f"N{i:02d}" for i in range(2, 33))
"""Buses whose voltages are assessed: the MV busbar and both feeders (N01 is the 132 kV bus)."""


# --------------------------------------------------------------------------------------------
# runs and strategies
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CompareRun:
    """One operating point × disturbance set.

    Attributes
    ----------
    name : str
        ``exp1_<hour>`` or ``exp2_7am``.
    experiment : int
        1 or 2.
    hour : str
    duration_s : float
    events : tuple of Event
    """

    name: str
    experiment: int
    hour: str
    duration_s: float
    events: tuple[Event, ...] = ()


def compare_runs(hours: Sequence[str] = HOURS, *, quick: bool = False) -> list[CompareRun]:
    """Experiment 1 at each of ``hours``, then Experiment 2 at 7am.

    ``quick``: 7am only, both experiments for 200 s.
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


@dataclass(frozen=True)
class StrategyContext:
    """What a strategy factory may use to build its controller for one run.

    Attributes
    ----------
    run : CompareRun
    model : object
        The impulse-response model (identified at 7am unless given).
    references : OPFResult
        OPF references at ``run.hour``.
    setup : ControlSetup
    net : pandapowerNet
        ``benchmark_net(run.hour)`` (DG terminal buses, ratings, rated powers).
    local_dgs : tuple of str
        DGs the local laws drive.
    q_model, q_references, models_by_hour, references_by_hour : optional
        What the Q-mode and gain-scheduled variants need.
    has_oltc, tap_range, busbar :
        The OLTC (defaults: the benchmark's).
    """

    run: CompareRun
    model: Any
    references: OPFResult
    setup: ControlSetup
    net: Any
    local_dgs: tuple[str, ...]
    q_model: Any = None
    q_references: OPFResult | None = None
    models_by_hour: Mapping[str, Any] | None = None
    references_by_hour: Mapping[str, OPFResult] | None = None
    #: Whether the net has an OLTC (False: the MPC variants run without OLTC logic).
    has_oltc: bool = True
    #: End stops of the OLTC (the benchmark's Table 3: -6 ... +6).
    tap_range: tuple[int, int] = (-6, 6)
    #: The bus on the OLTC's MV side, regulated by the relay (the benchmark's N02).
    busbar: str = "N02"


StrategyFactory = Callable[[StrategyContext], Controller]


def _oltc_logic(ctx: StrategyContext) -> OLTCConfig | None:
    """The slack-driven OLTC logic of the MPC variants (Ts = 75 s), None without an OLTC."""
    if not ctx.has_oltc:
        return None
    lo, hi = ctx.tap_range
    return OLTCConfig(dwell_time_s=EXPERIMENT2_DWELL_TIME_S, tap_min=lo, tap_max=hi)


def _from_setup(cfg: MPCConfig, setup: ControlSetup, *, pf: bool = True) -> MPCConfig:
    """``cfg`` with the band, the horizons N, Nu and (pf inputs) the pf bounds of ``setup``:
    the controller enforces what the set-up (and the OPF) use. For the paper's set-up these are
    MPCConfig's defaults already."""
    kw: dict[str, Any] = {"v_min_pu": float(setup.v_min_pu), "v_max_pu": float(setup.v_max_pu),
                          "prediction_horizon": int(setup.prediction_horizon),
                          "control_horizon": int(setup.control_horizon)}
    if pf:
        kw.update(pf_min=float(setup.pf_min), pf_max=float(setup.pf_max))
    return replace(cfg, **kw)


def strategy_label(name: str, *, has_oltc: bool = True) -> str:
    """Human-readable label of a strategy; without an OLTC its "+ OLTC logic" part is dropped
    (the logic has nothing to move)."""
    label = STRATEGY_LABELS.get(name, "custom strategy")
    if not has_oltc:
        for part in (" + per-node OLTC logic", " + OLTC logic (Ts 75 s)", " + OLTC logic",
                     " and OLTC logic"):
            label = label.replace(part, "")
    return label


def _mpc(ctx: StrategyContext, cfg: MPCConfig, name: str) -> Controller:
    r = ctx.references
    return MPCController(ctx.model, ctx.setup, r.v_ref_pu, r.pf_ref,
                         mpc=_from_setup(cfg, ctx.setup), oltc=_oltc_logic(ctx), name=name)


def _relay(ctx: StrategyContext) -> Controller:
    lo, hi = ctx.tap_range
    cfg = VoltageRelayConfig(bus=ctx.busbar, tap_min=lo, tap_max=hi)
    return Combined(NoControl(), VoltageRelay(cfg), name="relay")


def _ratings(ctx: StrategyContext) -> dict[str, float]:
    return dict(zip(ctx.net.sgen.name, ctx.net.sgen.sn_mva.astype(float), strict=True))


def _mpc_q(ctx: StrategyContext, cfg: MPCConfig, name: str) -> Controller:
    r = ctx.q_references
    if ctx.q_model is None or r is None:
        raise ValueError(f"strategy {name} needs a Q-mode model and Q references")
    return QModeMPCController(ctx.q_model, ctx.setup, r.v_ref_pu, r.q_mvar, _ratings(ctx),
                              mpc=_from_setup(cfg, ctx.setup, pf=False),
                              oltc=_oltc_logic(ctx), name=name)


def _mpc_scheduled(ctx: StrategyContext, cfg: MPCConfig, name: str) -> Controller:
    if ctx.models_by_hour is None or ctx.references_by_hour is None:
        raise ValueError(f"strategy {name} needs models and references at every hour")
    p_by_hour = {
        h: dict(zip(benchmark_net(h).sgen.name, benchmark_net(h).sgen.p_mw.astype(float),
                    strict=True))
        for h in ctx.models_by_hour
    }
    return ScheduledMPCController(
        ctx.models_by_hour, p_by_hour, ctx.references_by_hour, ctx.setup, _ratings(ctx),
        mpc=_from_setup(cfg, ctx.setup), oltc=_oltc_logic(ctx), name=name,
    )


def default_strategies() -> dict[str, StrategyFactory]:
    """Factories of the :data:`STRATEGIES`, keyed by name."""
    return {
        "no_control": lambda ctx: NoControl(name="no_control"),
        "fixed_pf_0.95": lambda ctx: FixedPowerFactor(pf=0.95, dgs=ctx.local_dgs,
                                                      name="fixed_pf_0.95"),
        "cosphi_p": lambda ctx: CosPhiP.for_net(ctx.net, dgs=ctx.local_dgs, name="cosphi_p"),
        "qu_ieee1547": lambda ctx: QU.for_net(ctx.net, curve=QU_IEEE1547_CAT_B,
                                              dgs=ctx.local_dgs, name="qu_ieee1547"),
        "qu_eu": lambda ctx: QU.for_net(ctx.net, curve=QU_EU_LINEAR, dgs=ctx.local_dgs,
                                        name="qu_eu"),
        "relay": _relay,
        "mpc_paper": lambda ctx: _mpc(ctx, MPCConfig(lam=0.0), "mpc_paper"),
        "mpc_exact": lambda ctx: _mpc(ctx, MPCConfig(), "mpc_exact"),
        "mpc_smooth": lambda ctx: _mpc(ctx, MPCConfig(r_delta=R_DELTA_SMOOTH), "mpc_smooth"),
        "mpc_per_node": lambda ctx: _mpc(ctx, MPCConfig(slack_mode="per_node"), "mpc_per_node"),
        "mpc_scheduled": lambda ctx: _mpc_scheduled(ctx, MPCConfig(), "mpc_scheduled"),
        "mpc_q": lambda ctx: _mpc_q(ctx, MPCConfig(u_min=-1.0, u_max=1.0), "mpc_q"),
        "mpc_q_best": lambda ctx: _mpc_q(
            ctx, MPCConfig(u_min=-1.0, u_max=1.0, r_delta=R_DELTA_SMOOTH, slack_mode="per_node"),
            "mpc_q_best"),
    }


def _select(strategies: Sequence[str] | Mapping[str, StrategyFactory] | None,
            ) -> dict[str, StrategyFactory]:
    defaults = default_strategies()
    if strategies is None:
        return defaults
    if isinstance(strategies, Mapping):
        out = dict(strategies)
        for k, f in out.items():
            if not isinstance(k, str) or not callable(f):
                raise ValueError(f"strategy {k!r}: need a name and a factory callable")
    else:
        if isinstance(strategies, str):
            strategies = [strategies]
        unknown = [s for s in strategies if s not in defaults]
        if unknown:
            raise ValueError(f"unknown strategies {unknown}; choose from {list(STRATEGIES)}")
        out = {s: defaults[s] for s in strategies}
    if not out:
        raise ValueError("no strategy to compare")
    return out


class CommandLog:
    """Wraps a controller and logs the reactive-power commands it sends (for the oscillation
    metric): per step, DG → (kind, value) with kind ``"pf"`` or ``"q"`` (Mvar)."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.name = inner.name
        self.sampling_time_s = inner.sampling_time_s
        self.t: list[float] = []
        self.setpoints: list[Setpoints] = []

    @property
    def counters(self) -> Any:
        return getattr(self.inner, "counters", None)

    def initialise(self, m0: Measurement) -> Setpoints:
        return self.inner.initialise(m0)

    def step(self, m: Measurement) -> ControlAction:
        act = self.inner.step(m)
        self.t.append(m.t_s)
        self.setpoints.append(act.setpoints)
        return act

    def voltage_references(self) -> Mapping[str, float]:
        return self.inner.voltage_references()

    def command_series(self, ratings: Mapping[str, float], t0: float,
                       ) -> dict[str, tuple[str, np.ndarray]]:
        """Per DG: (kind, values at the steps with ``t >= t0``), a held value where a step sent
        nothing for the DG; pf as is, Q in p.u. of rating. DGs never commanded are left out."""
        held: dict[str, tuple[str, float]] = {}
        series: dict[str, list[tuple[str, float]]] = {}
        for t, sp in zip(self.t, self.setpoints, strict=True):
            for d, v in sp.pf_ref.items():
                held[d] = ("pf", float(v))
            for d, v in sp.q_ref_mvar.items():
                held[d] = ("q", float(v) / ratings.get(d, 1.0))
            if t >= t0 - 1e-9:
                for d, kv in held.items():
                    series.setdefault(d, []).append(kv)
        out = {}
        for d, kv in series.items():
            kind = kv[-1][0]
            out[d] = (kind, np.array([v for k, v in kv if k == kind], dtype=float))
        return out


def reversals(x: Sequence[float] | np.ndarray, hysteresis: float = OSC_HYSTERESIS) -> int:
    """Direction reversals of a sampled signal, with hysteresis.

    The direction is set when the signal first moves more than ``hysteresis`` from its start; a
    reversal is counted each time it then moves more than ``hysteresis`` back from its running
    extremum. Non-finite samples are skipped.

    Examples
    --------
    >>> reversals([0, 1, 0, 1, 0], 0.5)
    3
    >>> reversals([0, 0.1, 0, 0.1], 0.5)
    0
    """
    v = np.asarray(x, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return 0
    direction = 0
    ext = lo = hi = float(v[0])
    n = 0
    for y in v[1:]:
        y = float(y)
        if direction == 0:
            lo, hi = min(lo, y), max(hi, y)
            if y - lo > hysteresis:
                direction, ext = 1, y
            elif hi - y > hysteresis:
                direction, ext = -1, y
        elif direction > 0:
            if y > ext:
                ext = y
            elif ext - y > hysteresis:
                direction, ext, n = -1, y, n + 1
        else:
            if y < ext:
                ext = y
            elif y - ext > hysteresis:
                direction, ext, n = 1, y, n + 1
    return n


# --------------------------------------------------------------------------------------------
# KPIs of one run
# --------------------------------------------------------------------------------------------


def _trapz(t: np.ndarray, y: np.ndarray) -> float:
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return 0.0
    t, y = t[ok], y[ok]
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def kpi_row(strategy: str, run: CompareRun, res: ClosedLoopResult, log: CommandLog,
            setup: ControlSetup, ratings: Mapping[str, float], *,
            buses: Sequence[str] | None = None) -> dict[str, Any]:
    """One ``compare.csv`` row; voltages assessed on ``buses`` (default :data:`MV_BUSES`)."""
    from mvmpc.report.kpis import integrate_abs, run_kpis

    df = res.frame
    t = df["t_s"].to_numpy(dtype=float)
    row: dict[str, Any] = {
        "strategy": strategy, "run": run.name, "experiment": run.experiment, "hour": run.hour,
        "status": res.status, "error": res.error, "wall_s": res.wall_s,
        "fallbacks": res.n_fallbacks,
    }
    if t.size < 2:
        return row
    mv = [b for b in (MV_BUSES if buses is None else buses) if f"vm_pu:{b}" in df]
    # a user's bus names do not follow the benchmark's feeder numbering: one group (the
    # per-feeder KPIs are not part of compare.csv)
    fmap = None if buses is None else dict.fromkeys([*mv, *setup.controlled_nodes], 1)
    k_all = run_kpis(df, setup, nodes=mv, feeder_map=fmap)
    k_ctrl = run_kpis(df, setup, feeder_map=fmap)
    loose = replace(setup, v_min_pu=setup.v_min_pu - OUTSIDE_TOL_PU,
                    v_max_pu=setup.v_max_pu + OUTSIDE_TOL_PU)
    k_tol = run_kpis(df, loose, nodes=mv, feeder_map=fmap)
    vm = df[[f"vm_pu:{b}" for b in mv]].to_numpy(dtype=float)
    row.update({
        "violation_integral_pus": k_all["violation_integral_pus"],
        "violation_integral_ctrl_pus": k_ctrl["violation_integral_pus"],
        "time_outside_s": k_tol["time_outside_total_s"],
        "time_outside_strict_s": k_all["time_outside_total_s"],
        "max_violation_pu": k_all["max_violation_pu"],
        "max_abs_dev_pu": float(np.nanmax(np.abs(vm - 1.0))),
        "v_max_pu": float(np.nanmax(vm)),
        "v_min_pu": float(np.nanmin(vm)),
        "n18_max_pu": float(df["vm_pu:N18"].max()) if "vm_pu:N18" in df else math.nan,
        "n18_final_pu": float(df["vm_pu:N18"].iloc[-1]) if "vm_pu:N18" in df else math.nan,
        "tap_operations": k_all["tap_operations"],
        "losses_mwh": _trapz(t, df["losses_mw"].to_numpy(dtype=float)) / 3600.0,
        "dg_q_energy_mvarh": sum(
            integrate_abs(t, df[c].to_numpy(dtype=float)) for c in df.columns
            if c.startswith("q_mvar:")) / 3600.0,
    })
    has_eps = df[["eps1", "eps2"]].notna().to_numpy().any()
    row["slack_time_s"] = k_all["slack_time_s"] if has_eps else math.nan
    st = df["step_time_s"].dropna().to_numpy(dtype=float)
    row["step_time_median_us"] = float(np.median(st)) * 1e6 if st.size else math.nan
    t0 = float(t[-1]) - OSC_WINDOW_S
    series = log.command_series(ratings, t0)
    row["osc_reversals"] = max((reversals(v) for _, v in series.values()), default=0)
    row["pf_tv"] = float(sum(np.abs(np.diff(v)).sum() for k, v in series.values() if k == "pf"))
    return row


# --------------------------------------------------------------------------------------------
# verdict
# --------------------------------------------------------------------------------------------


@dataclass
class Verdict:
    """The machine-generated statement of ``compare.md``."""

    best: str | None
    holds: bool
    lines: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"best_mpc": self.best, "holds": self.holds, "lines": self.lines,
                "failures": self.failures}


def _fmt(x: Any, nd: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, int | np.integer):
        return str(int(x))
    return f"{x:.{nd}g}"


def verdict(table: pd.DataFrame, skipped: Mapping[str, str] | None = None) -> Verdict:
    """Does the best MPC variant beat the paper's MPC and every local baseline on the violation
    integral in every run, without oscillating, with no more tap operations than the relay?

    The best MPC variant is the one with the smallest violation integral summed over the runs.
    "Beats" is strict; equal integrals (within :data:`TIE_TOL_PUS`, typically both zero) are
    reported as ties and do not break the statement. ``skipped`` (strategy -> reason) names
    strategies that do not apply to the net (no OLTC: no relay; one operating point: no gain
    scheduling): they are not counted as missing, and without an OLTC the tap-operation condition
    does not apply.
    """
    skipped = dict(skipped or {})
    mpcs = [s for s in MPC_STRATEGIES if s in set(table.strategy)]
    if not mpcs:
        return Verdict(None, False, ["No MPC variant was run: nothing to assess."])
    vi = table.pivot(index="run", columns="strategy", values="violation_integral_pus")
    runs = list(dict.fromkeys(table.run))
    vi = vi.loc[runs]
    best = min(mpcs, key=lambda s: float(vi[s].sum()))
    others = [s for s in vi.columns if s != best]
    rivals = [s for s in others if s in MPC_STRATEGIES or s in LOCAL_STRATEGIES]
    rivals += [s for s in others if s not in rivals]
    v = Verdict(best, True)
    total = {s: float(vi[s].sum()) for s in vi.columns}
    v.lines.append(
        f"Best MPC variant (smallest violation integral summed over the {len(runs)} runs): "
        f"**{best}** ({_fmt(total[best])} p.u.·s"
        + "".join(f"; {s}: {_fmt(total[s])}" for s in mpcs if s != best) + ")."
    )
    ties: list[str] = []
    for r in runs:
        for s in rivals:
            a, b = float(vi.at[r, best]), float(vi.at[r, s])
            if not (math.isfinite(a) and math.isfinite(b)):
                v.failures.append(f"{r}: violation integral of {best} or {s} missing")
            elif abs(a - b) <= TIE_TOL_PUS:
                ties.append(f"{r} vs {s} ({_fmt(a)})")
            elif a > b:
                v.failures.append(
                    f"{r}: {best} has a larger violation integral than {s} "
                    f"({_fmt(a)} vs {_fmt(b)} p.u.·s)")
    sub = table.set_index(["run", "strategy"])
    for r in runs:
        osc = sub.at[(r, best), "osc_reversals"]
        if osc >= OSC_LIMIT:
            v.failures.append(
                f"{r}: {best} oscillates ({int(osc)} reversals of a reactive-power command "
                f"in the last {OSC_WINDOW_S:g} s; at most {OSC_LIMIT - 1} allowed)")
    if "relay" in skipped:
        pass  # no OLTC: the condition does not apply (stated below)
    elif "relay" in set(table.strategy):
        for r in runs:
            a, b = sub.at[(r, best), "tap_operations"], sub.at[(r, "relay"), "tap_operations"]
            if a > b:
                v.failures.append(
                    f"{r}: {best} makes more tap operations than the relay ({int(a)} vs {int(b)})")
    else:
        v.failures.append("the relay was not run: the tap-operation condition is not assessed")
    missing = [s for s in STRATEGIES if s not in set(table.strategy) and s not in skipped]
    if missing:
        v.failures.append(f"not every baseline was run (missing: {', '.join(missing)})")
    failed = table[table.status != "ok"]
    for _, row in failed.iterrows():
        v.failures.append(f"{row.run}: {row.strategy} failed ({row.error})")
    v.holds = not v.failures
    claim = (f"{best} beats the paper's MPC and every local baseline on the violation integral "
             f"in every run, without oscillations (< {OSC_LIMIT} reversals), with no more tap "
             "operations than the voltage relay")
    if "relay" in skipped:
        claim = claim.replace(", with no more tap operations than the voltage relay", "")
    if best == "mpc_paper":
        claim = claim.replace("the paper's MPC and ", "")
    if v.holds:
        v.lines.append(f"**Yes**: {claim}.")
    else:
        v.lines.append(f"**No**: it is not true that {claim}. What fails:")
        v.lines += [f"- {f}" for f in v.failures]
    local = [s for s in LOCAL_STRATEGIES if s in vi.columns]
    if local:
        per_run = []
        for r in runs:
            b = min(local, key=lambda s, r=r: float(vi.at[r, s]))
            per_run.append(f"{r}: {best} {_fmt(float(vi.at[r, best]))}, best baseline {b} "
                           f"{_fmt(float(vi.at[r, b]))}")
        v.lines.append("Violation integral per run (p.u.·s): " + "; ".join(per_run) + ".")
    if ties:
        v.lines.append("Ties (equal violation integrals, not counted as beaten): "
                       + "; ".join(ties) + ".")
    if skipped:
        v.lines.append("Not run on this net: " + "; ".join(f"{k} ({r})" for k, r in
                                                          skipped.items()) + ".")
    return v


# --------------------------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------------------------

_KPI_PANELS = (
    ("violation_integral_pus", "violation integral (p.u.·s)"),
    ("time_outside_s", "time outside the band (s)"),
    ("max_violation_pu", "max violation (p.u.)"),
    ("tap_operations", "tap operations"),
    ("dg_q_energy_mvarh", "DG reactive energy (Mvarh)"),
    ("losses_mwh", "network losses (MWh)"),
)


def _figure(figsize: tuple[float, float]) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _colours(n: int) -> list:
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _plot_kpis(table: pd.DataFrame, run: str, path: Path) -> Path:
    sub = table[table.run == run]
    names = list(sub.strategy)
    cols = _colours(len(names))
    fig = _figure((11.0, 6.5))
    axes = fig.subplots(2, 3).ravel()
    y = np.arange(len(names))
    for ax, (key, label) in zip(axes, _KPI_PANELS, strict=True):
        vals = pd.to_numeric(sub[key], errors="coerce").fillna(0.0).to_numpy(dtype=float)
        ax.barh(y, vals, color=cols)
        ax.set_yticks(y, names if ax in (axes[0], axes[3]) else [""] * len(names), fontsize=8)
        ax.invert_yaxis()
        ax.set_title(label, fontsize=10)
        ax.grid(True, axis="x", alpha=0.35)
        ax.tick_params(axis="x", labelsize=8)
    fig.suptitle(f"{run}: KPIs per strategy (all MV buses)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _plot_n18(frames: Mapping[str, pd.DataFrame], run: str, path: Path,
              v_max: float) -> Path:
    return _plot_bus(frames, run, path, v_max, "N18")


def _plot_bus(frames: Mapping[str, pd.DataFrame], run: str, path: Path, v_max: float, bus: str,
              v_min: float | None = None, what: str = "") -> Path:
    """Voltage of ``bus`` under every strategy, with the band limit(s)."""
    fig = _figure((10.0, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    styles = ["-", "-", "-", "-", "-", "-", "--", "--", ":", ":"]
    col = f"vm_pu:{bus}"
    for i, ((name, df), c) in enumerate(zip(frames.items(), _colours(len(frames)), strict=True)):
        if col in df:
            ax.plot(df["t_s"], df[col], color=c, lw=1.3 if i < 6 else 1.8,
                    ls=styles[i % len(styles)], label=name)
    ax.axhline(v_max, color="k", ls="-.", lw=1.1, label=f"Ymax = {v_max:g} p.u.")
    if v_min is not None:
        ax.axhline(v_min, color="k", ls=":", lw=1.1, label=f"Ymin = {v_min:g} p.u.")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{bus} voltage (p.u.)")
    ax.set_title(f"{run}: {bus}{what}, all strategies")
    ax.grid(True, alpha=0.35)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


# --------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------

_MD_COLUMNS = (
    ("strategy", "strategy", None),
    ("run", "run", None),
    ("violation_integral_pus", "viol. integral (p.u.·s)", 4),
    ("time_outside_s", "time outside (s)", 4),
    ("max_violation_pu", "max viol. (p.u.)", 3),
    ("max_abs_dev_pu", "max abs(V−1) (p.u.)", 4),
    ("tap_operations", "taps", None),
    ("losses_mwh", "losses (MWh)", 4),
    ("dg_q_energy_mvarh", "DG Q energy (Mvarh)", 4),
    ("slack_time_s", "slack time (s)", 4),
    ("step_time_median_us", "step (µs, median)", 3),
    ("osc_reversals", "reversals (last 200 s)", None),
)


def _md_table(table: pd.DataFrame) -> list[str]:
    head = "| " + " | ".join(h for _, h, _ in _MD_COLUMNS) + " |"
    sep = "|" + "|".join("---" if nd is None and k in ("strategy", "run") else "---:"
                         for k, _, nd in _MD_COLUMNS) + "|"
    lines = [head, sep]
    for _, row in table.iterrows():
        cells = []
        for k, _, nd in _MD_COLUMNS:
            x = row.get(k)
            if k in ("strategy", "run"):
                cells.append(str(x))
            elif nd is None:
                cells.append(_fmt(int(x)) if x is not None and not pd.isna(x) else "–")
            else:
                cells.append(_fmt(float(x), nd) if x is not None and not pd.isna(x) else "–")
        if row.get("status") != "ok":
            cells[0] += " (failed)"
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def explain_losses(table: pd.DataFrame, frames: Mapping[str, Mapping[str, pd.DataFrame]],
                   best: str | None, *, buses: Sequence[str] | None = None,
                   band: tuple[float, float] = (0.9, 1.1)) -> list[str]:
    """Data-driven notes on each run where ``best`` is beaten on the violation integral.

    For each such run: when and where ``best`` reaches its largest violation (MV buses), and the
    reactive energy, losses and tap operations of ``best`` against the run's winner, so a reader
    sees what the winner paid for its margin.
    """
    if best is None or best not in set(table.strategy):
        return []
    out = []
    for run, grp in table.groupby("run", sort=False):
        g = grp.set_index("strategy")
        if best not in g.index:
            continue
        winner = g.violation_integral_pus.idxmin()
        if winner == best or g.violation_integral_pus[winner] >= g.violation_integral_pus[best]:
            continue
        df = frames.get(run, {}).get(best)
        where = ""
        if df is not None:
            if buses is None:
                cols = [c for c in df.columns if c.startswith("vm_pu:N") and c != "vm_pu:N01"]
            else:
                cols = [f"vm_pu:{b}" for b in buses if f"vm_pu:{b}" in df]
            v = df[cols].to_numpy(dtype=float)
            viol = np.maximum(v - band[1], 0.0) + np.maximum(band[0] - v, 0.0)
            i, j = np.unravel_index(int(np.argmax(viol)), viol.shape)
            where = (f"its largest violation is {viol[i, j]:.4f} p.u. at {cols[j][6:]} at "
                     f"t = {df.t_s.iloc[i]:.0f} s; ")
        b, w = g.loc[best], g.loc[winner]
        out.append(
            f"- {run}: {winner} wins ({w.violation_integral_pus:.4g} vs "
            f"{b.violation_integral_pus:.4g} p.u.·s); {where}{winner} used "
            f"{w.dg_q_energy_mvarh:.3g} Mvarh of DG reactive energy, {w.losses_mwh:.4g} MWh of "
            f"losses and {int(w.tap_operations)} tap operations, {best} "
            f"{b.dg_q_energy_mvarh:.3g} Mvarh, {b.losses_mwh:.4g} MWh and "
            f"{int(b.tap_operations)} tap operations."
        )
    if out:
        out.append(
            "\nReading: the MPC keeps the voltages at the OPF's loss-minimising references, "
            f"close to the upper limit {band[1]:g} p.u. where the OPF puts them, and reacts to "
            "unmeasured disturbances (DG steps) one sample later. A local law or relay that "
            "runs with a permanent margin avoids the short overshoot after such a step; compare "
            "its losses and tap operations above with the MPC's to see what the margin costs."
        )
    return out


def _write_md(path: Path, table: pd.DataFrame, v: Verdict, info: Mapping[str, Any],
              figures: Sequence[Path]) -> None:
    runs = list(dict.fromkeys(table.run))
    strategies = list(dict.fromkeys(table.strategy))
    foreign = info.get("foreign")
    lo, hi = info.get("band", (0.9, 1.1))
    if foreign is None:
        intro = (
            f"Every strategy on the same benchmark plant and disturbances: {', '.join(runs)} "
            "(Experiment 1 = Table 1 of the paper at each hour; Experiment 2 = loads N03 and N18 "
            "disconnected at 180 s, 7am). "
            f"Durations: {info['durations']}. Model: {info['model']}. OPF references per hour.")
        setting = (
            f"Local laws drive {', '.join(info['local_dgs'])} (the MPC's manipulated DGs, so every "
            "strategy has the same actuators); the other DGs stay at unity power factor. Both MPC "
            "variants run the slack-driven OLTC logic (Ts = 75 s) in every run, Experiment 1 "
            "included, so their tap counts compare with the relay's. Every run starts from the "
            "benchmark's nominal point, tap −3, busbar N02 at 1.034–1.044 p.u.: above the relay's "
            "band, so the relay lowers the busbar in its first minute at every hour.")
        where, ctrl_txt = "all MV buses N02–N32", "the eleven controlled nodes"
    else:
        intro = (
            f"Every strategy on the same plant of the user's net {foreign['network']} "
            f"(one operating point: the net as given, label `base`) and disturbances: "
            f"{', '.join(runs)} ({foreign['runs']}). Durations: {info['durations']}. "
            f"Model: {info['model']}. OPF references at the operating point.")
        setting = (
            f"Local laws drive {', '.join(info['local_dgs'])} (the MPC's manipulated DGs, so every "
            "strategy has the same actuators); the other DGs stay at unity power factor. "
            f"OLTC: {foreign['oltc']}. Controlled buses: {', '.join(foreign['controlled'])}.")
        where = f"the {len(foreign['buses'])} MV buses of the net (slack excluded)"
        ctrl_txt = f"the {len(foreign['controlled'])} controlled buses"
    lines = [
        "# mvmpc: the MPC against the DSO baselines",
        "",
        intro,
        "",
        "Strategies:",
        "",
    ]
    no_oltc = foreign is not None and not foreign.get("has_oltc", True)
    lines += [f"- `{s}`: {strategy_label(s, has_oltc=not no_oltc)}" for s in strategies]
    if foreign is not None and foreign.get("skipped"):
        lines += ["", "Not run on this net:", ""]
        lines += [f"- `{k}`: {r}" for k, r in foreign["skipped"].items()]
    lines += [
        "",
        setting,
        "",
        "## Verdict (machine-generated)",
        "",
        *v.lines,
        "",
        "## Results",
        "",
        f"Voltages assessed on {where}. Violation integral: ∫ Σ_buses max(0, V − {hi:g}, "
        f"{lo:g} − V) dt. Time outside: time with any assessed bus more than 1e-4 p.u. outside "
        f"[{lo:g}, {hi:g}] "
        "(a voltage held on a bound sits there within solver round-off; `compare.csv` has the "
        "strict figure too). Max viol.: "
        "largest distance outside the band. Losses: ∫ losses_mw dt (trapezoid). DG Q energy: "
        "∫ Σ_all DGs |Q| dt. Slack time: MPC slack > 1e-4 p.u. (– without slacks). Step: median "
        "controller wall time per step. Reversals: oscillation metric, below.",
        "",
        *_md_table(table),
        "",
        "## Oscillation metric",
        "",
        f"For each DG a strategy commands, count the direction reversals of its reactive-power "
        f"command over the last {OSC_WINDOW_S:g} s of the run, with a hysteresis of "
        f"{OSC_HYSTERESIS:g} in the command's own unit (power factor for pf references, p.u. of "
        "rating for Q references): after rising (falling), a reversal is counted when the "
        f"command falls (rises) more than {OSC_HYSTERESIS:g} from its running extremum. The "
        f"table shows the largest count over the DGs; a run oscillates when it is ≥ {OSC_LIMIT}. "
        "`compare.csv` also has `pf_tv`, the total variation of the pf commands over the same "
        f"window, and the violation integral over {ctrl_txt} only.",
        "",
        "## Figures",
        "",
    ]
    lines += [f"- [{p.name}]({p.name})" for p in figures]
    lines += ["", f"Wall time: {info['wall_s']:.0f} s.", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


# --------------------------------------------------------------------------------------------
# what the HTML report needs: traces and provenance
# --------------------------------------------------------------------------------------------


def _worst_node(frames: Mapping[str, pd.DataFrame], setup: ControlSetup, *,
                buses: Sequence[str] | None = None) -> str | None:
    """The bus of ``buses`` (default the MV buses N02-N32) with the largest violation integral
    summed over the strategies (trapezoid on the clipped excursion), or the largest max
    ``|V − 1|`` when every bus stays in the band."""
    viol: dict[str, float] = {}
    dev: dict[str, float] = {}
    for df in frames.values():
        if len(df) < 2:
            continue
        t = df["t_s"].to_numpy(dtype=float)
        for b in (MV_BUSES if buses is None else buses):
            col = f"vm_pu:{b}"
            if col not in df:
                continue
            v = df[col].to_numpy(dtype=float)
            out = np.maximum(0.0, np.maximum(v - setup.v_max_pu, setup.v_min_pu - v))
            viol[b] = viol.get(b, 0.0) + _trapz(t, out)
            d = np.abs(v - 1.0)
            dev[b] = max(dev.get(b, 0.0), float(np.nanmax(d)) if np.isfinite(d).any() else 0.0)
    if not dev:
        return None
    if max(viol.values()) > 0.0:
        return max(viol, key=lambda b: viol[b])
    return max(dev, key=lambda b: dev[b])


def _traces(frames: Mapping[str, Mapping[str, pd.DataFrame]], worst: Mapping[str, str | None],
            ) -> pd.DataFrame:
    """``compare_traces.csv``: :data:`TRACE_COLUMNS`, one row per run × strategy × sample."""
    parts = []
    for run, per in frames.items():
        w = worst.get(run)
        for name, df in per.items():
            n = len(df)

            def col(c: str, df: pd.DataFrame = df, n: int = n) -> np.ndarray:
                return df[c].to_numpy(dtype=float) if c in df else np.full(n, np.nan)

            parts.append(pd.DataFrame({
                "run": run, "strategy": name, "t_s": col("t_s"), "v_n18_pu": col("vm_pu:N18"),
                "worst_node": w or "", "v_worst_pu": col(f"vm_pu:{w}") if w else np.nan,
                "tap_pos": col("tap_pos"),
            }))
    if not parts:
        return pd.DataFrame(columns=list(TRACE_COLUMNS))
    return pd.concat(parts, ignore_index=True)[list(TRACE_COLUMNS)]


def _plain_json(obj: Any) -> Any:
    """``obj`` with dataclasses, tuples, numpy scalars and arrays turned into JSON values
    (non-finite floats become None; anything else unknown becomes its ``str``)."""
    import dataclasses

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain_json(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): _plain_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        return [_plain_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain_json(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    return str(obj)


def _settings(controller: Any) -> dict[str, Any]:
    """The settings a strategy's controller was built with, as compare records them."""
    out: dict[str, Any] = {"class": type(controller).__name__,
                           "sampling_time_s": getattr(controller, "sampling_time_s", None)}
    if isinstance(controller, MPCController):
        out["mpc"] = _plain_json(controller.mpc.config)
        oltc = getattr(controller, "_oltc_cfg", None)
        out["oltc_logic"] = _plain_json(oltc) if oltc is not None else None
    elif hasattr(controller, "controllers"):
        out["parts"] = [_settings(c) for c in controller.controllers]
    elif getattr(controller, "config", None) is not None:
        out["config"] = _plain_json(controller.config)
    return out


def _table(rows: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    """The rows as a frame with exactly :data:`CSV_COLUMNS`."""
    table = pd.DataFrame(list(rows))
    for c in CSV_COLUMNS:
        if c not in table:
            table[c] = np.nan
    return table[list(CSV_COLUMNS)]


def _write_table_atomic(table: pd.DataFrame, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    table.to_csv(tmp, index=False, float_format="%.10g")
    os.replace(tmp, path)


def write_html_report_(out: Path) -> Path:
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
    strategies: Sequence[str] | Mapping[str, StrategyFactory] | None = None,
    progress: Callable[[str], None] | None = None,
    quick: bool = False,
    local_dgs: Sequence[str] | None = None,
    figures: bool = True,
    net: Any = None,
    setup: ControlSetup | None = None,
    runs: Sequence[CompareRun] | None = None,
    source: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Run every strategy on every run and write the comparison.

    Parameters
    ----------
    out_dir : path
        Gets ``compare.csv`` (:data:`CSV_COLUMNS`), ``compare.md``, ``kpis_<run>.png``,
        ``n18_<run>.png``, ``compare_traces.csv`` (:data:`TRACE_COLUMNS`), ``compare.json``
        and ``report.html``.
    model : ImpulseResponseModel, optional
        For the MPC strategies; default: identified once at 7am
        (``identify_benchmark("7am", method="step", validate=False).model``).
    hours : sequence of str
        Hours of Experiment 1 (Experiment 2 always runs at 7am).
    strategies : sequence of names or mapping of name to factory, optional
        A subset of :data:`STRATEGIES`, or custom factories ``f(StrategyContext) -> Controller``;
        default: all of :data:`STRATEGIES`.
    progress : callable, optional
        Called with a short label before each stage.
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
        Strategies that do not apply are skipped with the reason in ``compare.md`` and
        ``compare.json`` (``skipped``): ``mpc_scheduled`` (needs the benchmark's four hours) and,
        without an OLTC, ``relay``. ``hours`` is ignored.
    setup : ControlSetup, optional
        With ``net``: required (its controlled buses, DGs, band, T, M, N, Nu).
    runs : sequence of CompareRun, optional
        With ``net``: the runs (default :func:`mvmpc.studies.compare_config.auto_runs`);
        ``quick`` compresses them to 200 s (:func:`~mvmpc.studies.compare_config.quick_runs`).
    source : mapping, optional
        What the net and the configuration came from (files, sha256, parsed content, automatic
        choices), recorded in ``compare.json`` (``network``) and the provenance.

    Returns
    -------
    dict
        ``rows`` (list of dicts, the CSV rows), ``verdict`` (``best_mpc``, ``holds``, ``lines``,
        ``failures``), ``statement`` (markdown text), ``status``, ``failures`` (runs that
        raised), ``files`` (paths written), ``wall_s``.

    Notes
    -----
    Nothing is lost on an interruption: after every strategy × run its time series is written to
    ``timeseries/<run>/<strategy>.csv``, its KPI row appended to ``compare_partial.csv`` and
    ``progress.json`` rewritten atomically (``status`` ``running`` / ``complete`` /
    ``interrupted`` / ``failed``, ``finished``, ``pending``, ``failed``, ``failures``,
    ``provenance``). A strategy × run that raises is recorded and skipped; on
    ``KeyboardInterrupt`` the files above are written for what finished, then the interrupt is
    re-raised. ``compare.json`` carries the same status and the provenance
    (:func:`mvmpc.scenarios.provenance.provenance`, with the sha256 of the model saved as
    ``model_7am.npz`` and the identification seeds); writers that fail are listed in its
    ``write_errors``.
    """
    w0 = time.perf_counter()
    started = datetime.now(UTC).isoformat(timespec="seconds")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    note = progress or (lambda _label: None)
    factories = _select(strategies)
    foreign = net is not None
    skipped: dict[str, str] = {}
    oltc_ctx: dict[str, Any] = {}
    if foreign:
        from mvmpc.studies.compare_config import OPERATING_POINT, auto_runs, quick_runs

        if setup is None:
            raise ValueError("compare(net=...) needs setup=, the net's ControlSetup")
        if runs is None:
            runs_full, runs_desc = auto_runs(net, setup)
        else:
            runs_full, runs_desc = list(runs), "given"
        if not runs_full:
            raise ValueError("compare(net=...): no run to compare")
        runs = quick_runs(runs_full) if quick else list(runs_full)
        hours = (OPERATING_POINT,)
        tr = net.trafo[net.trafo.name == OLTC_NAME]
        if len(tr) == 1:
            oltc_ctx = {"has_oltc": True,
                        "tap_range": (int(tr.tap_min.iloc[0]), int(tr.tap_max.iloc[0])),
                        "busbar": str(net.bus.at[int(tr.lv_bus.iloc[0]), "name"])}
        else:
            oltc_ctx = {"has_oltc": False}
        for name in list(factories):
            if name in _NEEDS_ALL_HOURS:
                skipped[name] = ("gain scheduling needs models at the benchmark's four hours; a "
                                 "user's net has one operating point")
            elif name == "relay" and not oltc_ctx["has_oltc"]:
                skipped[name] = "the net has no OLTC: nothing for a busbar relay to move"
        factories = {k: f for k, f in factories.items() if k not in skipped}
        if not factories:
            raise ValueError(f"no strategy applies to this net ({skipped})")
        slack = {int(b) for b in net.ext_grid.bus}
        mv = mv_bus_mask(net)
        assessed = [str(net.bus.at[i, "name"]) for k, i in enumerate(net.bus.index)
                    if mv[k] and int(i) not in slack]
        dg_buses = set(dg_terminals(net)[0].values())
        want = set(assessed) | set(setup.controlled_nodes) | dg_buses
        if oltc_ctx.get("busbar"):
            want.add(oltc_ctx["busbar"])
        recorded = tuple(str(n) for n in net.bus.name if str(n) in want)
        worst_buses: Sequence[str] | None = tuple(setup.controlled_nodes)
    else:
        setup = control_setup()
        runs = compare_runs(hours, quick=quick)
        runs_desc = None
        assessed = list(MV_BUSES)
        recorded = None
        worst_buses = None
    ldgs = tuple(local_dgs) if local_dgs is not None else tuple(setup.manipulated_dgs)

    seeds: dict[str, Any] = {}
    needs_model = isinstance(strategies, Mapping) or any(s in MPC_STRATEGIES for s in factories)
    op_model = OPERATING_POINT if foreign else "7am"
    hz = (f"M = {setup.impulse_response_length}, T = {setup.sampling_time_s:g} s")

    def identify(input_kind: str) -> Any:
        from mvmpc.identification.run import identify_benchmark, identify_on_net

        if foreign:
            return identify_on_net(net, op_model, method="step", setup=setup, validate=False,
                                   input_kind=input_kind)
        return identify_benchmark("7am", method="step", setup=setup, validate=False,
                                  input_kind=input_kind)

    if model is None and needs_model:
        note(f"identification at {op_model}")
        ident_res = identify("pf")
        model = ident_res.model
        seeds[f"pf_{op_model}"] = {k: ident_res.summary().get(k)
                                   for k in ("seed", "validation_seed")}
        model_label = f"impulse response identified at {op_model} (step method, {hz})"
    else:
        model_label = "given" if model is not None else "none (no MPC strategy)"

    def net_at(h: str) -> Any:
        return net if foreign else benchmark_net(h)

    nets = {h: net_at(h) for h in dict.fromkeys(r.hour for r in runs)}
    refs: dict[str, OPFResult] = {}
    for h in nets:
        note(f"OPF references at {h}")
        refs[h] = opf_references(net_at(h), setup)
    q_model = None
    q_refs: dict[str, OPFResult] = {}
    if any(s in _NEEDS_Q_MODEL for s in factories):
        note(f"Q-mode identification at {op_model}")
        q_res = identify("q")
        q_model = q_res.model
        seeds[f"q_{op_model}"] = {k: q_res.summary().get(k) for k in ("seed", "validation_seed")}
        for h in nets:
            note(f"Q-mode OPF references at {h}")
            q_refs[h] = opf_references(net_at(h), setup, OPFConfig(q_mode="capability"))
    models_by_hour = refs_by_hour = None
    if any(s in _NEEDS_ALL_HOURS for s in factories):
        from mvmpc.identification.run import identify_all_hours

        note("identification at every hour")
        models_by_hour = identify_all_hours(method="step", setup=setup)
        refs_by_hour = {h: refs.get(h) or opf_references(benchmark_net(h), setup)
                        for h in models_by_hour}

    model_files: dict[str, Any] = {}
    for label, m in ((f"model_{op_model}.npz", model), (f"model_q_{op_model}.npz", q_model)):
        if m is not None and hasattr(m, "save"):
            try:
                m.save(out / label)
                model_files[label] = {"sha256": file_sha256(out / label)}
            except Exception as exc:  # a custom model object that cannot be saved
                model_files[label] = {"error": f"{type(exc).__name__}: {exc}"}
    prov = provenance(
        {"quick": quick, "hours": list(hours), "strategies": list(factories),
         "local_dgs": list(ldgs), "model": model_label, "out_dir": str(out),
         "runs": [{"name": r.name, "duration_s": r.duration_s} for r in runs],
         "models_by_hour": sorted(models_by_hour) if models_by_hour else None,
         "network": _plain_json(source) if foreign else "benchmark", "skipped": skipped},
        model_path=out / f"model_{op_model}.npz"
        if "sha256" in model_files.get(f"model_{op_model}.npz", {}) else None,
        seed=seeds or None,
    )
    prov["model_files"] = model_files

    jobs = [(run, name) for run in runs for name in factories]
    state: dict[str, Any] = {
        "status": "running", "started_utc": started, "updated_utc": started,
        "finished": [], "pending": [f"{r.name}/{n}" for r, n in jobs], "failed": [],
        "failures": {}, "interrupted_run": None, "write_errors": {}, "provenance": prov,
    }
    rows: list[dict[str, Any]] = []
    frames: dict[str, dict[str, pd.DataFrame]] = {}
    settings: dict[str, dict[str, Any]] = {}
    partial_path = out / "compare_partial.csv"

    def save_progress() -> None:
        state["updated_utc"] = datetime.now(UTC).isoformat(timespec="seconds")
        state["wall_s"] = time.perf_counter() - w0
        write_json_atomic(out / "progress.json", state)

    save_progress()
    interrupted: BaseException | None = None
    label = None
    try:
        for run, name in jobs:
            label = f"{run.name}/{name}"
            run_net = nets[run.hour]
            note(f"{run.name} {name}")
            try:
                _, ratings = dg_terminals(run_net)
                ctx = StrategyContext(run=run, model=model, references=refs[run.hour],
                                      setup=setup, net=run_net, local_dgs=ldgs, q_model=q_model,
                                      q_references=q_refs.get(run.hour),
                                      models_by_hour=models_by_hour,
                                      references_by_hour=refs_by_hour, **oltc_ctx)
                log = CommandLog(factories[name](ctx))
                settings.setdefault(name, _settings(log.inner))
                spec = ClosedLoopSpec(name=f"{run.name}_{name}", hour=run.hour,
                                      duration_s=run.duration_s, events=run.events,
                                      net=run_net if foreign else None, buses=recorded)
                is_mpc = isinstance(log.inner, MPCController | QModeMPCController |
                                    ScheduledMPCController)
                res = run_controller(spec, log, setup,
                                     references=refs[run.hour] if is_mpc else None)
                row = kpi_row(name, run, res, log, setup, ratings,
                           buses=assessed if foreign else None)
                ts_dir = out / "timeseries" / run.name
                ts_dir.mkdir(parents=True, exist_ok=True)
                tmp = ts_dir / f".{name}.csv.tmp"
                res.frame.to_csv(tmp, index=False, float_format="%.10g")
                os.replace(tmp, ts_dir / f"{name}.csv")
            except Exception as exc:  # a crash in one run: record it, go on with the next
                state["failed"].append(label)
                state["failures"][label] = {"error_type": type(exc).__name__,
                                            "error": str(exc),
                                            "traceback": traceback.format_exc(limit=20)}
                state["pending"].remove(label)
                save_progress()
                continue
            rows.append(row)
            frames.setdefault(run.name, {})[name] = res.frame
            _write_table_atomic(_table(rows), partial_path)
            state["finished"].append(label)
            state["pending"].remove(label)
            save_progress()
        label = None
    except KeyboardInterrupt as exc:
        interrupted = exc
        state["status"] = "interrupted"
        state["interrupted_run"] = label
        state["failures"]["interrupt"] = {
            "error_type": "KeyboardInterrupt", "run": label,
            "error": str(exc) or "interrupted by the user (KeyboardInterrupt)"}
        save_progress()
    else:
        state["status"] = "failed" if state["failed"] else "complete"

    errors = state["write_errors"]

    def guarded(what: str, fn: Callable[[], Any], default: Any = None) -> Any:
        try:
            return fn()
        except Exception as exc:
            errors[what] = f"{type(exc).__name__}: {exc}"
            return default

    table = _table(rows)
    csv_path = out / "compare.csv"
    md_path = out / "compare.md"
    traces_path = out / "compare_traces.csv"
    json_path = out / "compare.json"
    html_path = None
    figs: list[Path] = []
    v = guarded("verdict", lambda: verdict(table, skipped))
    done_runs = [r for r in runs if r.name in frames]
    worst: dict[str, str | None] = {}
    try:
        _write_table_atomic(table, csv_path)
        worst = {r.name: guarded(f"worst node {r.name}",
                                 lambda r=r: _worst_node(frames.get(r.name, {}), setup,
                                                         buses=worst_buses))
                 for r in runs}
        if figures:
            note("figures")
            for run in done_runs:
                f = guarded(f"kpis_{run.name}.png",
                            lambda run=run: _plot_kpis(table, run.name,
                                                       out / f"kpis_{run.name}.png"))
                if not foreign:
                    g = guarded(f"n18_{run.name}.png",
                                lambda run=run: _plot_n18(frames[run.name], run.name,
                                                          out / f"n18_{run.name}.png",
                                                          float(setup.v_max_pu)))
                elif worst.get(run.name):
                    g = guarded(f"worst_{run.name}.png",
                                lambda run=run: _plot_bus(
                                    frames[run.name], run.name, out / f"worst_{run.name}.png",
                                    float(setup.v_max_pu), str(worst[run.name]),
                                    float(setup.v_min_pu), " (worst controlled bus)"))
                else:
                    g = None
                figs += [x for x in (f, g) if x is not None]

        note("report")
        durations = ", ".join(sorted({f"{r.duration_s:g} s" for r in runs}))
        info: dict[str, Any] = {"model": model_label, "local_dgs": ldgs, "durations": durations,
                                "wall_s": time.perf_counter() - w0,
                                "band": (float(setup.v_min_pu), float(setup.v_max_pu))}
        if foreign:
            src = source or {}
            info["foreign"] = {
                "network": src.get("net_file") or str(getattr(net, "name", "") or "(in memory)"),
                "runs": runs_desc, "buses": assessed,
                "controlled": list(setup.controlled_nodes), "skipped": skipped,
                "has_oltc": bool(oltc_ctx.get("has_oltc")),
                "oltc": (f"{src.get('oltc') or OLTC_NAME}, busbar {oltc_ctx['busbar']}, taps "
                         f"{oltc_ctx['tap_range'][0]}..{oltc_ctx['tap_range'][1]}; the MPC "
                         "variants run the slack-driven OLTC logic (Ts = 75 s)")
                if oltc_ctx.get("has_oltc") else "none (tap fixed); the MPC variants run "
                                                 "without OLTC logic"}

        def md() -> None:
            _write_md(md_path, table, v, info, figs)
            why = explain_losses(table, frames, v.best, buses=assessed if foreign else None,
                                 band=(float(setup.v_min_pu), float(setup.v_max_pu)))
            with md_path.open("a", encoding="utf-8") as fh:
                if why:
                    fh.write("\n## Where the best MPC variant loses, and why (from the runs)\n\n")
                    fh.write("\n".join(why) + "\n")
                if state["status"] != "complete":
                    fh.write(f"\n## Incomplete comparison ({state['status']})\n\n")
                    fh.write("".join(f"- {k}: {f.get('error_type')}: {f.get('error')}\n"
                                     for k, f in state["failures"].items()))
                    if state["pending"]:
                        fh.write(f"- not run: {', '.join(state['pending'])}\n")

        if v is None:
            errors["compare.md"] = "no verdict (see 'verdict')"
        else:
            guarded("compare.md", md)
        guarded("compare_traces.csv",
                lambda: _traces(frames, worst).to_csv(traces_path, index=False,
                                                      float_format="%.7g"))
    except KeyboardInterrupt as exc:
        state["status"] = "interrupted"
        state["failures"]["interrupt"] = {"error_type": "KeyboardInterrupt", "run": None,
                                          "stage": "figures and reports",
                                          "error": str(exc) or "interrupted by the user"}
        interrupted = interrupted or exc

    def record() -> dict[str, Any]:
        return {
            "status": state["status"],
            "finished": state["finished"], "pending": state["pending"],
            "failed": state["failed"], "failures": state["failures"],
            "interrupted_run": state["interrupted_run"],
            "started_utc": started,
            "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "wall_s": time.perf_counter() - w0,
            "versions": package_versions(),
            "provenance": prov,
            "quick": quick,
            "hours": list(dict.fromkeys(r.hour for r in runs if r.experiment == 1)),
            "model": model_label,
            "local_dgs": list(ldgs),
            "band_pu": [float(setup.v_min_pu), float(setup.v_max_pu)],
            "network": _plain_json(source) if foreign else "benchmark",
            "assessed_buses": list(assessed),
            "controlled_nodes": list(setup.controlled_nodes),
            "manipulated_dgs": list(setup.manipulated_dgs),
            "measured_disturbance_dgs": list(setup.measured_disturbance_dgs),
            "skipped": skipped,
            "runs": [{"name": r.name, "experiment": r.experiment, "hour": r.hour,
                      "duration_s": r.duration_s, "worst_node": worst.get(r.name),
                      "events": [{"type": type(e).__name__, **_plain_json(e)}
                                 for e in r.events]}
                     for r in runs],
            "strategies": {s: {"label": strategy_label(s, has_oltc=oltc_ctx.get("has_oltc", True)),
                               **settings.get(s, {})} for s in factories},
            "verdict": v.as_dict() if v is not None else None,
            "statement": "\n".join(v.lines) if v is not None else "",
            "write_errors": errors,
        }

    write_json_atomic(json_path, _plain_json(record()))
    note("HTML report")
    html_path = guarded("report.html", lambda: write_html_report_(out))
    write_json_atomic(json_path, _plain_json(record()))
    save_progress()
    if interrupted is not None:
        raise interrupted
    if v is None:  # every run failed: nothing to compare
        raise RuntimeError(f"compare: no verdict ({errors.get('verdict')}); see {json_path}")
    return {
        "rows": table.to_dict(orient="records"),
        "verdict": v.as_dict(),
        "statement": "\n".join(v.lines),
        "status": state["status"],
        "failures": state["failures"],
        "files": {"csv": csv_path, "md": md_path, "figures": figs, "traces": traces_path,
                  "json": json_path, "html": html_path},
        "wall_s": time.perf_counter() - w0,
    }
