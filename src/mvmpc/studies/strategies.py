"""The strategy registry: every controller a study can run, by name, with what it needs.

Like a solver-backend table, :data:`REGISTRY` maps a name to a :class:`StrategyEntry`: the
factory that builds the controller from a :class:`StrategyContext`, the label printed in tables,
the family (``local`` for the grid-code baselines and the relay, ``mpc`` for the MPC variants,
any other name for a new kind of peer), whether ``compare`` runs it by default, and its
:class:`Needs`: what a study must prepare for it (an identified pf or Q model, OPF references,
models at the benchmark's four hours, an OLTC, named context items). ``compare``, ``sweep`` and
``day`` prepare only what the chosen entries need, and skip an entry whose needs the network or
the study cannot meet, with the reason (:func:`unmet_needs`), instead of special cases per name.
Here are the factories, the registry and choosing from it; what a factory sees and what an entry
needs (the context, its items, the needs, the entry's type) are defined in
:mod:`mvmpc.studies.strategy_context` and re-exported.

Adding a strategy
-----------------
One entry in :data:`_ENTRIES`: a name, a module-level factory (``f(ctx) -> Controller``, or a
:func:`functools.partial` of one, so that it pickles to the worker processes of
``--workers``), a label and its needs. If the factory needs a value no study prepares yet, add a
:class:`ContextItem` to :data:`CONTEXT_ITEMS` (in :mod:`~mvmpc.studies.strategy_context`: a name,
a provider ``f(net, setup) -> value`` and what it is) and name it in ``Needs(items=(...))``; the
factory reads it with :meth:`StrategyContext.item`. ``control`` never imports ``plant``: a value
from the plant's data (the AVR's closed-loop time constant, :data:`CONTEXT_ITEMS` ``"tau_cl_s"``)
reaches a controller this way, as a number.

The names, labels and settings of the strategies that existed before the registry are unchanged
(``mpc_paper`` and the other variants stay for fidelity to the paper).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from functools import partial
from typing import Any

from mvmpc.control.base import Controller
from mvmpc.control.local_laws import (
    QU,
    QU_EU_LINEAR,
    QU_IEEE1547_CAT_B,
    Combined,
    CosPhiP,
    FixedPowerFactor,
    NoControl,
    QUCurve,
    VoltageRelay,
    VoltageRelayConfig,
)
from mvmpc.control.mpc import MPCConfig
from mvmpc.control.mpc_controller import MPCController, QModeMPCController
from mvmpc.control.ofo import OFOController
from mvmpc.control.oltc import OLTCConfig
from mvmpc.control.response_model import ReactiveResponseModel
from mvmpc.control.scheduling import ScheduledMPCController
from mvmpc.control.tap_coordination import TapCoordinationConfig
from mvmpc.control.voltage_mpc_controller import VoltageMPCController
from mvmpc.network import benchmark_net
from mvmpc.network.control_setup import ControlSetup
from mvmpc.scenarios.experiments import EXPERIMENT2_DWELL_TIME_S
from mvmpc.studies.strategy_context import (
    CONTEXT_ITEMS,
    STUDY_PLANT,
    CompareRun,
    ContextItem,
    Needs,
    OLTCInfo,
    StrategyContext,
    StrategyEntry,
    StrategyFactory,
    StudyInputs,
    build_context,
)

__all__ = [
    "CONTEXT_ITEMS",
    "LOCAL_STRATEGIES",
    "MPC_STRATEGIES",
    "OTHER_DG_LAWS",
    "REGISTRY",
    "R_DELTA_SMOOTH",
    "STRATEGIES",
    "STRATEGY_LABELS",
    "STUDY_PLANT",
    "CompareRun",
    "ContextItem",
    "Needs",
    "OLTCInfo",
    "StrategyContext",
    "StrategyEntry",
    "StudyInputs",
    "build_context",
    "default_strategies",
    "select_strategies",
    "strategy_label",
    "unmet_needs",
    "with_other_dgs",
]

#: Move-suppression weight of the smoothed variants (R_delta on pf or Q-per-rating moves).
R_DELTA_SMOOTH = 1.0


# --------------------------------------------------------------------------------------------
# the factories (module level: they pickle to worker processes)
# --------------------------------------------------------------------------------------------


def _oltc_logic(ctx: StrategyContext) -> OLTCConfig | list[OLTCConfig] | None:
    """The slack-driven OLTC logic of the MPC variants (Ts = 75 s), None without an OLTC; one
    per OLTC, each on the nodes its substation supplies, on a net with several."""
    oltcs = ctx.oltc_list()
    if not oltcs:
        return None
    cfgs = [OLTCConfig(dwell_time_s=EXPERIMENT2_DWELL_TIME_S, tap_min=o.tap_range[0],
                       tap_max=o.tap_range[1], oltc=o.name,
                       nodes=_own_nodes(o, ctx.setup))
            for o in oltcs]
    return cfgs[0] if len(cfgs) == 1 and cfgs[0].oltc is None else cfgs


def _own_nodes(o: OLTCInfo, setup: ControlSetup) -> tuple[str, ...] | None:
    """The controlled nodes an OLTC supplies (None: all, the net's only OLTC)."""
    if not o.nodes:
        return None
    own = tuple(n for n in setup.controlled_nodes if n in set(o.nodes))
    return own or None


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


def _ratings(ctx: StrategyContext) -> dict[str, float]:
    return dict(zip(ctx.net.sgen.name, ctx.net.sgen.sn_mva.astype(float), strict=True))


def _no_control(ctx: StrategyContext) -> Controller:
    return NoControl(name="no_control")


def _fixed_pf(ctx: StrategyContext) -> Controller:
    return FixedPowerFactor(pf=0.95, dgs=ctx.local_dgs, name="fixed_pf_0.95")


def _cosphi_p(ctx: StrategyContext) -> Controller:
    return CosPhiP.for_net(ctx.net, dgs=ctx.local_dgs, name="cosphi_p")


def _qu(ctx: StrategyContext, curve: QUCurve, name: str) -> Controller:
    return QU.for_net(ctx.net, curve=curve, dgs=ctx.local_dgs, name=name)


def _relay(ctx: StrategyContext) -> Controller:
    relays = [VoltageRelay(VoltageRelayConfig(bus=o.busbar, tap_min=o.tap_range[0],
                                              tap_max=o.tap_range[1], oltc=o.name),
                           name="relay" if o.name is None else f"relay {o.busbar}")
              for o in ctx.oltc_list()]
    if not relays:  # pragma: no cover - the registry needs an OLTC for the relay
        raise ValueError("strategy relay needs an OLTC")
    return Combined(NoControl(), *relays, name="relay")


def _mpc(ctx: StrategyContext, cfg: MPCConfig, name: str) -> Controller:
    r = ctx.references
    if ctx.model is None or r is None:
        raise ValueError(f"strategy {name} needs a pf model and OPF references")
    return MPCController(ctx.model, ctx.setup, r.v_ref_pu, r.pf_ref,
                         mpc=_from_setup(cfg, ctx.setup), oltc=_oltc_logic(ctx), name=name)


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
    p_by_hour = {}
    for h in ctx.models_by_hour:
        sgen = benchmark_net(h).sgen
        p_by_hour[h] = dict(zip(sgen.name, sgen.p_mw.astype(float), strict=True))
    return ScheduledMPCController(
        ctx.models_by_hour, p_by_hour, ctx.references_by_hour, ctx.setup, _ratings(ctx),
        mpc=_from_setup(cfg, ctx.setup), oltc=_oltc_logic(ctx), name=name,
    )


def _tap_coordination(ctx: StrategyContext
                      ) -> TapCoordinationConfig | list[TapCoordinationConfig] | None:
    """mvmpc's MPC coordinates the OLTC with the relay baseline's busbar settings and the
    paper's dwell time for its slack rule; None without an OLTC. One coordinator per OLTC on a
    net with several substations, each with its busbar and the nodes it supplies."""
    cfgs = []
    for o in ctx.oltc_list():
        lo, hi = o.tap_range
        cfgs.append(TapCoordinationConfig(
            busbar=VoltageRelayConfig(bus=o.busbar, tap_min=lo, tap_max=hi, oltc=o.name),
            dwell_time_s=EXPERIMENT2_DWELL_TIME_S,
            operating_time_s=float(STUDY_PLANT.tap_operating_time_s), tap_min=lo, tap_max=hi,
            oltc=o.name, nodes=_own_nodes(o, ctx.setup)))
    if not cfgs:
        return None
    return cfgs[0] if len(cfgs) == 1 and cfgs[0].oltc is None else cfgs


def _voltage_mpc(ctx: StrategyContext, name: str, identified: bool = False) -> Controller:
    model = None
    if identified:
        if ctx.q_model is None:
            raise ValueError(f"strategy {name} needs a Q-mode (q_ref) identified model")
        model = ReactiveResponseModel.from_impulse_response(ctx.q_model)
    return VoltageMPCController(
        ctx.item("linearisation"), ctx.setup, limits=ctx.item("reactive_limits"),
        dynamics=ctx.item("dg_dynamics"), model=model, tap=_tap_coordination(ctx), name=name)


def _ofo(ctx: StrategyContext) -> Controller:
    return OFOController(ctx.item("linearisation"), ctx.setup,
                         limits=ctx.item("reactive_limits"), dynamics=ctx.item("dg_dynamics"),
                         name="ofo")


_MVMPC = Needs(items=("linearisation", "dg_dynamics", "reactive_limits"))
_PF_MPC = Needs(pf_model=True, references=True)
_Q_MPC = Needs(q_model=True, q_references=True)
_Q_BOTH = {"u_min": -1.0, "u_max": 1.0}

_ENTRIES: tuple[StrategyEntry, ...] = (
    StrategyEntry("no_control", _no_control, "no control (unity pf, fixed tap)"),
    StrategyEntry("fixed_pf_0.95", _fixed_pf, "fixed pf 0.95 absorbing"),
    StrategyEntry("cosphi_p", _cosphi_p, "cos φ(P): 1 up to 0.5 Pn, 0.9 at Pn"),
    StrategyEntry("qu_ieee1547", partial(_qu, curve=QU_IEEE1547_CAT_B, name="qu_ieee1547"),
                  "Q(U) IEEE 1547-2018 cat. B, 5 s"),
    StrategyEntry("qu_eu", partial(_qu, curve=QU_EU_LINEAR, name="qu_eu"),
                  "Q(U) European linear ±0.33 @ 0.93/1.07, 5 s"),
    StrategyEntry("relay", _relay, "OLTC relay N02 1.00 ± 0.0125 p.u., 30 s; DGs at unity",
                  needs=Needs(oltc=True)),
    StrategyEntry("mpc_paper", partial(_mpc, cfg=MPCConfig(lam=0.0), name="mpc_paper"),
                  "paper MPC (λ = 0) + OLTC logic (Ts 75 s)", "mpc", _PF_MPC),
    StrategyEntry("mpc_exact", partial(_mpc, cfg=MPCConfig(), name="mpc_exact"),
                  "exact-penalty MPC (λ = 1000) + OLTC logic (Ts 75 s)", "mpc", _PF_MPC),
    StrategyEntry("mpc_smooth",
                  partial(_mpc, cfg=MPCConfig(r_delta=R_DELTA_SMOOTH), name="mpc_smooth"),
                  "exact-penalty MPC with move suppression (R_Δ = 1) + OLTC logic", "mpc",
                  _PF_MPC),
    StrategyEntry("mpc_per_node",
                  partial(_mpc, cfg=MPCConfig(slack_mode="per_node"), name="mpc_per_node"),
                  "exact-penalty MPC, one slack pair per node + per-node OLTC logic", "mpc",
                  _PF_MPC),
    StrategyEntry("mpc_scheduled",
                  partial(_mpc_scheduled, cfg=MPCConfig(), name="mpc_scheduled"),
                  "gain-scheduled MPC (pf models at the four hours, nearest by DG P)", "mpc",
                  Needs(references=True, all_hours=True)),
    StrategyEntry("mpc_q", partial(_mpc_q, cfg=MPCConfig(**_Q_BOTH), name="mpc_q"),
                  "Q-mode MPC (Q in both directions within capability) + OLTC logic", "mpc",
                  _Q_MPC),
    StrategyEntry("mpc_q_best",
                  partial(_mpc_q, cfg=MPCConfig(**_Q_BOTH, r_delta=R_DELTA_SMOOTH,
                                                slack_mode="per_node"), name="mpc_q_best"),
                  "Q-mode MPC + move suppression + per-node slacks and OLTC logic", "mpc",
                  _Q_MPC),
    StrategyEntry("mpc", partial(_voltage_mpc, name="mpc"),
                  "mvmpc MPC: reactive power on the network's sensitivities, margin, "
                  "step reserve + OLTC logic", "mpc", _MVMPC),
    # an option of ``mpc`` (the "compare both" models: docs/compare.md), not a peer:
    # not run unless named
    StrategyEntry("mpc_fir", partial(_voltage_mpc, name="mpc_fir", identified=True),
                  "mvmpc MPC on the identified Q-mode impulse response instead", "mpc",
                  Needs(q_model=True, items=_MVMPC.items), default=False),
    StrategyEntry("ofo", _ofo, "online feedback optimization (projected primal-dual) on the "
                               "same sensitivities", "ofo", _MVMPC),
)

REGISTRY: dict[str, StrategyEntry] = {e.name: e for e in _ENTRIES}
"""Every strategy a study can run, by name, in table order."""

STRATEGIES: tuple[str, ...] = tuple(n for n, e in REGISTRY.items() if e.default)
"""The strategies ``compare`` runs by default, in table order."""
LOCAL_STRATEGIES: tuple[str, ...] = tuple(n for n, e in REGISTRY.items() if e.family == "local")
"""The baselines (grid-code laws and the relay), in table order."""
MPC_STRATEGIES: tuple[str, ...] = tuple(n for n, e in REGISTRY.items() if e.family == "mpc")
"""The MPC variants, in table order."""
STRATEGY_LABELS: Mapping[str, str] = {n: e.label for n, e in REGISTRY.items()}
"""Label of every registered strategy."""

CUSTOM_NEEDS = Needs(pf_model=True, references=True)
"""What a factory given by the caller under a name the registry does not know gets: the pf
model and the references, as every caller-given factory got before the registry."""


def default_strategies() -> dict[str, StrategyFactory]:
    """Factories of the :data:`STRATEGIES`, keyed by name."""
    return {n: REGISTRY[n].factory for n in STRATEGIES}


def strategy_label(name: str, *, has_oltc: bool = True,
                   busbars: Sequence[str] | None = None) -> str:
    """Human-readable label of a strategy; without an OLTC its "+ OLTC logic" part is dropped
    (the logic has nothing to move); ``busbars`` (the net's OLTC busbars) replace the
    benchmark's N02 in the relay's label.

    Parameters
    ----------
    name : str
        The strategy's registry name.
    has_oltc : bool, default True
        False drops the "+ OLTC logic" part.
    busbars : sequence of str, optional
        The net's OLTC busbars (replace N02 in the relay's label).
    """
    entry = REGISTRY.get(name)
    label = entry.label if entry is not None else "custom strategy"
    if busbars and name == "relay":
        many = len(busbars) > 1
        label = label.replace("OLTC relay N02", ("OLTC relays " if many else "OLTC relay ")
                              + ", ".join(busbars) + (" (one per substation)" if many else ""))
    if not has_oltc:
        for part in (" + per-node OLTC logic", " + OLTC logic (Ts 75 s)", " + OLTC logic",
                     " and OLTC logic"):
            label = label.replace(part, "")
    return label


def select_strategies(
    strategies: Sequence[str] | Mapping[str, StrategyFactory | StrategyEntry] | None = None,
    *, known: Mapping[str, StrategyEntry] | None = None,
) -> dict[str, StrategyEntry]:
    """The entries to run, by name.

    Parameters
    ----------
    strategies : names, mapping of name to factory or entry, or None
        None: the default entries. Names: registry entries (ValueError naming the unknown ones).
        A mapping: a factory under a registry name keeps that entry's label, family and needs;
        under a new name it becomes a ``custom`` entry with :data:`CUSTOM_NEEDS`.
    known : mapping, optional
        The registry to pick from (default :data:`REGISTRY`).
    """
    reg = REGISTRY if known is None else known
    if strategies is None:
        return {n: e for n, e in reg.items() if e.default}
    if isinstance(strategies, Mapping):
        out: dict[str, StrategyEntry] = {}
        for k, f in strategies.items():
            if isinstance(f, StrategyEntry):
                out[str(k)] = f
                continue
            if not isinstance(k, str) or not callable(f):
                raise ValueError(f"strategy {k!r}: need a name and a factory callable")
            base = reg.get(k)
            out[k] = (replace(base, factory=f) if base is not None else
                      StrategyEntry(k, f, "custom strategy", "custom", CUSTOM_NEEDS))
    else:
        if isinstance(strategies, str):
            strategies = [strategies]
        unknown = [s for s in strategies if s not in reg]
        if unknown:
            raise ValueError(f"unknown strategies {unknown}; choose from {list(reg)}")
        out = {s: reg[s] for s in strategies}
    if not out:
        raise ValueError("no strategy to compare")
    return out


OTHER_DG_LAWS: tuple[str, ...] = ("unity", "fixed_pf", "cosphi_p", "qu_ieee1547", "qu_eu")
"""What the DGs no strategy sets (every in-service DG but the manipulated ones) do in every
strategy of a user's net (``other_dgs`` in its configuration): stay at unity power factor, or
follow one of the local laws of the registry (``fixed_pf_0.95``, ``cosphi_p``, ``qu_ieee1547``,
``qu_eu``), as grid codes ask of small units."""


def with_other_dgs(controller: Controller, ctx: StrategyContext, law: str) -> Controller:
    """``controller`` with the DGs it does not set following ``law`` (:data:`OTHER_DG_LAWS`).

    The other DGs are the in-service DGs of ``ctx.net`` outside ``ctx.setup.manipulated_dgs``;
    their law runs after the strategy at its sampling time (:class:`Combined`: it wins on
    them, the strategy keeps its own DGs and the OLTC), under the strategy's name.
    ``"unity"`` (or no other DG) returns ``controller`` itself.

    Parameters
    ----------
    controller : Controller
        The strategy's controller.
    ctx : StrategyContext
        The run's context (net, set-up).
    law : str
        The other DGs' law, a key of :data:`OTHER_DG_LAWS`.
    """
    if law not in OTHER_DG_LAWS:
        raise ValueError(f"other_dgs: unknown law {law!r}; choose from "
                         f"{', '.join(OTHER_DG_LAWS)}")
    on = ctx.net.sgen[ctx.net.sgen.in_service.astype(bool)]
    manip = set(ctx.setup.manipulated_dgs)
    others = tuple(str(n) for n in on.name if str(n) not in manip)
    if law == "unity" or not others:
        return controller
    t_s = float(controller.sampling_time_s)
    name = f"other_dgs_{law}"
    if law == "fixed_pf":
        extra: Controller = FixedPowerFactor(pf=0.95, dgs=others, name=name, sampling_time_s=t_s)
    elif law == "cosphi_p":
        extra = CosPhiP.for_net(ctx.net, dgs=others, name=name, sampling_time_s=t_s)
    else:
        curve = QU_IEEE1547_CAT_B if law == "qu_ieee1547" else QU_EU_LINEAR
        extra = QU.for_net(ctx.net, curve=curve, dgs=others, name=name, sampling_time_s=t_s)
    return Combined(controller, extra, name=controller.name)


def unmet_needs(entry: StrategyEntry, unavailable: Mapping[str, str]) -> str | None:
    """Why ``entry`` cannot run where ``unavailable`` (need name -> why it is missing) holds,
    or None when every need of it is met.

    Parameters
    ----------
    entry : StrategyEntry
        The strategy's registry entry.
    unavailable : mapping of str to str
        Need name to why it is missing.
    """
    why = [unavailable[n] for n in entry.needs.names() if n in unavailable]
    return "; ".join(dict.fromkeys(why)) or None
