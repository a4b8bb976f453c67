"""What a strategy factory sees and what a strategy needs (:mod:`mvmpc.studies.strategies`).

A study builds one :class:`StrategyContext` per strategy and run (:func:`build_context`): the run
(:class:`CompareRun`), the net and set-up, the OLTCs (:class:`OLTCInfo`), what the study prepared
once (:class:`StudyInputs`: identified models, OPF references) and the named values the entry
declared (:data:`CONTEXT_ITEMS`, each a :class:`ContextItem` computed from the run's net).
:class:`Needs` says what a strategy needs prepared, :class:`StrategyEntry` is one row of the
registry, and :data:`STUDY_PLANT` the plant every strategy of a study runs on.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from mvmpc.control.base import Controller
from mvmpc.control.opf import OPFResult
from mvmpc.control.reactive import ReactiveLimits
from mvmpc.control.response_model import DGDynamics
from mvmpc.network.benchmark import oltc_names
from mvmpc.network.control_setup import ControlSetup
from mvmpc.network.sensitivity import NetworkLinearisation
from mvmpc.plant import PlantConfig
from mvmpc.plant.events import Event

__all__ = [
    "CONTEXT_ITEMS",
    "OSC_WINDOW_S",
    "SETTLE_S",
    "STUDY_PLANT",
    "CompareRun",
    "ContextItem",
    "Needs",
    "OLTCInfo",
    "StrategyContext",
    "StrategyEntry",
    "StrategyFactory",
    "StudyInputs",
    "build_context",
]

STUDY_PLANT = PlantConfig(reactive_capability=True)
"""The plant every strategy of a comparison, sweep and day runs on: the default plant with the
DGs' reactive limits (their capability circle and under-excitation limit), so that no strategy
wins by driving a DG beyond its rating. (The reproduction of the paper runs on the default
plant, without them.)"""


# --------------------------------------------------------------------------------------------
# what a factory sees
# --------------------------------------------------------------------------------------------


OSC_WINDOW_S = 200.0
"""Window (s) at the end of each run over which the oscillation metric is computed."""
SETTLE_S = 60.0
"""Start (s) of a run's settled part (``max_violation_settled_pu``): every strategy starts from the
same uncontrolled point, so the largest violation of the whole run is often the same for all of
them, the one at t = 0; from the first minute on it shows how well each holds the band (the
reproduction's ``*_after_settle`` KPIs start there too)."""


@dataclass(frozen=True)
class CompareRun:
    """One operating point × disturbance set.

    Attributes
    ----------
    name : str
        ``exp1_<hour>`` or ``exp2_7am`` (the benchmark), a user's run name, ``day``, ...
    experiment : int
        1 or 2 (0 for sweep samples and the day).
    hour : str
        Operating point (``1am`` ... ``7pm``, ``base`` for a user's net).
    duration_s : float
    events : tuple of Event
    oscillation_window_s : float, optional
        The window (s) at the run's end over which the oscillation metric counts command
        reversals; None: :data:`OSC_WINDOW_S`. A ``--quick`` run
        compressed in time has it compressed by the same factor
        (:func:`~mvmpc.studies.compare_config.quick_runs`).
    settle_s : float, optional
        Start (s) of the run's settled part, over which ``max_violation_settled_pu`` is taken
        (every strategy starts from the same uncontrolled point); None:
        :data:`SETTLE_S`. Compressed by ``--quick`` as the window.
    """

    name: str
    experiment: int
    hour: str
    duration_s: float
    events: tuple[Event, ...] = ()
    oscillation_window_s: float | None = None
    settle_s: float | None = None

    @property
    def window_s(self) -> float:
        """The oscillation window in force (s): ``oscillation_window_s``, else
        :data:`OSC_WINDOW_S`."""
        return OSC_WINDOW_S if self.oscillation_window_s is None else self.oscillation_window_s

    @property
    def settled_from_s(self) -> float:
        """The start of the settled part in force (s): ``settle_s``, else :data:`SETTLE_S`."""
        return SETTLE_S if self.settle_s is None else self.settle_s


@dataclass(frozen=True)
class OLTCInfo:
    """One OLTC of the net as the strategies see it (defaults: the benchmark's, Table 3).

    A net with several HV/MV substations has one per tap-changing transformer
    (:attr:`StrategyContext.oltcs`), each named and with the controlled nodes it supplies.

    Attributes
    ----------
    has_oltc : bool, default True
        Whether the net has an OLTC (False: the MPC variants run without OLTC logic).
    tap_range : (int, int), default (-6, 6)
        End stops of the OLTC.
    busbar : str, default ``"N02"``
        The bus on the OLTC's MV side, regulated by the relay.
    name : str or None
        The transformer's name in the plant's net on a net with several OLTCs (controllers command
        ``Setpoints.tap_steps[name]``); None: the net's only OLTC (``tap_step``).
    nodes : tuple of str
        The controlled nodes its substation supplies (empty: every controlled node).
    transformer : str or None
        Its name as the user's net gives it (for reports).
    """

    #: Whether the net has an OLTC (False: the MPC variants run without OLTC logic).
    has_oltc: bool = True
    #: End stops of the OLTC (the benchmark's -6 ... +6).
    tap_range: tuple[int, int] = (-6, 6)
    #: The bus on the OLTC's MV side, regulated by the relay (the benchmark's N02).
    busbar: str = "N02"
    #: The transformer's name in the plant's net on a net with several OLTCs (controllers
    #: command ``Setpoints.tap_steps[name]``); None: the net's only OLTC (``tap_step``).
    name: str | None = None
    #: The controlled nodes its substation supplies (empty: every controlled node).
    nodes: tuple[str, ...] = ()
    #: Its name as the user's net gives it (for reports; None: ``name`` or the benchmark's).
    transformer: str | None = None


@dataclass(frozen=True)
class StrategyContext:
    """What a strategy factory may use to build its controller for one run.

    Attributes
    ----------
    run : CompareRun
    model : object
        The pf-input impulse-response model (identified at 7am / the user's operating point).
    references : OPFResult or None
        pf-mode OPF references at ``run.hour`` (None when no chosen strategy needs them).
    setup : ControlSetup
    net : pandapowerNet
        The net at the run's operating point (DG terminal buses, ratings, rated powers).
    local_dgs : tuple of str
        DGs the local laws drive.
    q_model, q_references, models_by_hour, references_by_hour : optional
        What the Q-mode and gain-scheduled variants need.
    has_oltc, tap_range, busbar :
        The (first) OLTC (:class:`OLTCInfo`; defaults: the benchmark's).
    oltcs : tuple of OLTCInfo
        Every OLTC, one per HV/MV substation (empty: the one of ``has_oltc``, ``tap_range``,
        ``busbar``, or none).
    items : mapping
        The :data:`CONTEXT_ITEMS` the entry declared (``Needs.items``), by name.
    """

    run: CompareRun
    model: Any
    references: OPFResult | None
    setup: ControlSetup
    net: Any
    local_dgs: tuple[str, ...]
    q_model: Any = None
    q_references: OPFResult | None = None
    models_by_hour: Mapping[str, Any] | None = None
    references_by_hour: Mapping[str, OPFResult] | None = None
    has_oltc: bool = True
    tap_range: tuple[int, int] = (-6, 6)
    busbar: str = "N02"
    items: Mapping[str, Any] = field(default_factory=dict)
    oltcs: tuple[OLTCInfo, ...] = ()

    def oltc_list(self) -> tuple[OLTCInfo, ...]:
        """Every OLTC the strategies may move (none without one)."""
        if not self.has_oltc:
            return ()
        return self.oltcs or (OLTCInfo(True, self.tap_range, self.busbar),)

    def item(self, name: str) -> Any:
        """The context item ``name``; ValueError when the entry did not declare it.

        Parameters
        ----------
        name : str
            A :data:`CONTEXT_ITEMS` name the entry declared.
        """
        if name not in self.items:
            raise ValueError(f"context item {name!r} was not prepared: declare it in the "
                             f"strategy's Needs(items=...) (known: {', '.join(CONTEXT_ITEMS)})")
        return self.items[name]


StrategyFactory = Callable[[StrategyContext], Controller]


@dataclass(frozen=True)
class ContextItem:
    """A value a factory may ask for by name, computed by the study from the run's net.

    Attributes
    ----------
    provide : callable
        ``f(net, setup, plant_kind) -> value`` (module-level, so that it pickles); ``plant_kind``
        is the plant the run uses (``"rms"`` or ``"quasi_static"``).
    what : str
        What the value is, with its unit and source.
    """

    provide: Callable[[Any, ControlSetup, str], Any]
    what: str


def _tau_cl_s(net: Any, setup: ControlSetup, plant_kind: str) -> float:
    return float(STUDY_PLANT.machine_data.avr.tau_cl_s)


def _load_exponents(plant: PlantConfig) -> tuple[float, float]:
    """Voltage exponents (k_p, k_q) of the plant's loads about their operating point."""
    lm = plant.load_model
    kp = 2.0 * lm.z_p + lm.i_p + (1.0 - lm.z_p - lm.i_p) * lm.n_p
    kq = 2.0 * lm.z_q + lm.i_q + (1.0 - lm.z_q - lm.i_q) * lm.n_q
    return kp, kq


def _linearisation(net: Any, setup: ControlSetup, plant_kind: str) -> NetworkLinearisation:
    return NetworkLinearisation(net, oltc=oltc_names(net) or None,
                                load_exponents=_load_exponents(STUDY_PLANT))


def _dg_dynamics(net: Any, setup: ControlSetup, plant_kind: str) -> DGDynamics:
    md = STUDY_PLANT.machine_data
    on = net.sgen[net.sgen.in_service.astype(bool)]
    names = [str(n) for n in on.name]
    inverter = [STUDY_PLANT.dg_models.get(n, "sync5") == "inverter" for n in names]
    dyn = DGDynamics.synchronous(names, on.sn_mva.to_numpy(dtype=float),
                                 tau_s=md.avr.tau_cl_s, x_transient_pu=md.sync5.xd_t)
    if any(inverter):  # a converter's current control holds Q whatever the voltage
        k = np.where(inverter, 0.0, dyn.dq_dv_mvar_per_pu)
        tau = np.where(inverter, md.inverter.tq_s, dyn.tau_s)
        dyn = DGDynamics(dyn.dg_names, dyn.s_rated_mva, tau, k)
    if plant_kind == "quasi_static":  # its DGs' Q are independent first-order lags, no machine
        dyn = dyn.without_coupling()
    return dyn


def _reactive_limits(net: Any, setup: ControlSetup, plant_kind: str) -> ReactiveLimits:
    return ReactiveLimits(q_min_pu=float(STUDY_PLANT.machine_data.avr.q_min_pu))


CONTEXT_ITEMS: dict[str, ContextItem] = {
    "tau_cl_s": ContextItem(_tau_cl_s, "closed-loop time constant of the DGs' reactive-power AVR "
                                       "(s), from plant/data/machines.toml [avr] tau_cl_s"),
    "linearisation": ContextItem(
        _linearisation, "the DSO's network model for sensitivities (NetworkLinearisation of the "
                        "run's net, its OLTC, the plant's load voltage exponents)"),
    "dg_dynamics": ContextItem(
        _dg_dynamics, "the DGs' reactive-power response: AVR time constant and X'd from "
                      "plant/data/machines.toml (DGDynamics)"),
    "reactive_limits": ContextItem(
        _reactive_limits, "the DGs' reactive limits besides the capability circle: the "
                          "under-excitation limit of machines.toml [avr] q_min_pu"),
}
"""Named values a study computes for the factories that declare them (``Needs.items``)."""


@dataclass(frozen=True)
class Needs:
    """What a study must prepare for a strategy.

    Attributes
    ----------
    pf_model : bool
        The pf-input impulse-response model, identified at the study's operating point.
    q_model : bool
        The Q-input model (Q-mode MPC).
    references : bool
        pf-mode OPF references at each run's operating point.
    q_references : bool
        Capability (Q-mode) OPF references at each run's operating point.
    all_hours : bool
        pf models and references at the benchmark's four hours (several operating points).
    oltc : bool
        An OLTC: without one the strategy has nothing to act on (the relay).
    items : tuple of str
        Names of :data:`CONTEXT_ITEMS` the factory reads.
    """

    pf_model: bool = False
    q_model: bool = False
    references: bool = False
    q_references: bool = False
    all_hours: bool = False
    oltc: bool = False
    items: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = [i for i in self.items if i not in CONTEXT_ITEMS]
        if unknown:
            raise ValueError(f"Needs.items: unknown context items {unknown}; add them to "
                             f"CONTEXT_ITEMS (known: {', '.join(CONTEXT_ITEMS)})")

    def names(self) -> tuple[str, ...]:
        """The needs as names: the true flags, then the context items."""
        flags = tuple(f.name for f in fields(self) if f.name != "items" and getattr(self, f.name))
        return flags + tuple(self.items)

    @staticmethod
    def union(needs: Iterable[Needs]) -> Needs:
        """What a set of strategies needs together.

        Parameters
        ----------
        needs : iterable of Needs
            The strategies' needs.
        """
        out: dict[str, Any] = {}
        items: list[str] = []
        for n in needs:
            for f in fields(n):
                if f.name == "items":
                    items += [i for i in n.items if i not in items]
                elif getattr(n, f.name):
                    out[f.name] = True
        return Needs(**out, items=tuple(items))


@dataclass(frozen=True)
class StrategyEntry:
    """One row of the registry.

    Attributes
    ----------
    name : str
    factory : callable
        ``f(StrategyContext) -> Controller``.
    label : str
        What the strategy is, for tables and reports.
    family : str
        ``local`` (grid-code laws, the relay), ``mpc`` (MPC variants: the verdict's fallback
        candidate is the best of them), ``custom``, or a new family.
    needs : Needs
    default : bool
        Run by ``compare`` when no strategy is named (and expected by the verdict).
    """

    name: str
    factory: StrategyFactory
    label: str
    family: str = "local"
    needs: Needs = field(default_factory=Needs)
    default: bool = True


@dataclass(frozen=True)
class StudyInputs:
    """What a study prepared once for its strategies (None / empty where nobody needs it).

    Attributes
    ----------
    model, q_model : impulse-response models
    references, q_references : mapping of hour to OPFResult
        pf-mode and capability OPF references per operating point.
    models_by_hour, references_by_hour : mapping of hour to model / OPFResult
        The gain-scheduled variant's (the benchmark's four hours).
    """

    model: Any = None
    q_model: Any = None
    references: Mapping[str, OPFResult] = field(default_factory=dict)
    q_references: Mapping[str, OPFResult] = field(default_factory=dict)
    models_by_hour: Mapping[str, Any] | None = None
    references_by_hour: Mapping[str, OPFResult] | None = None


def build_context(entry: StrategyEntry, *, run: CompareRun, setup: ControlSetup, net: Any,
                  local_dgs: Sequence[str], inputs: StudyInputs,
                  oltc: OLTCInfo | Sequence[OLTCInfo] | None = None,
                  reference_hour: str | None = None,
                  plant_kind: str = "rms") -> StrategyContext:
    """The :class:`StrategyContext` of ``entry`` for ``run`` on ``net``.

    ``oltc``: the net's OLTC, or every OLTC of a net with several substations (default the
    benchmark's). ``reference_hour`` picks the references (default ``run.hour``); the context
    items the entry declares are computed here from ``net``, ``setup`` and ``plant_kind``
    (the run's plant, ``"rms"`` or ``"quasi_static"``).

    Parameters
    ----------
    entry : StrategyEntry
        The strategy's registry entry.
    run : CompareRun
        The run.
    setup : ControlSetup
        The control set-up (voltage band in p.u., controlled nodes, manipulated DGs).
    net : pandapowerNet
        The net at the run's operating point.
    local_dgs : sequence of str
        DGs the local laws drive.
    inputs : StudyInputs
        Models and OPF references of the study.
    oltc : OLTCInfo or sequence of OLTCInfo, optional
        The net's OLTC, or every OLTC of a net with several substations; default the benchmark's.
    reference_hour : str, optional
        The hour whose references are used; default ``run.hour``.
    plant_kind : str, default ``"rms"``
        The run's plant, ``"rms"`` or ``"quasi_static"``.
    """
    hour = reference_hour or run.hour
    many: tuple[OLTCInfo, ...] = ()
    if isinstance(oltc, OLTCInfo) or oltc is None:
        o = oltc or OLTCInfo()
    else:
        many = tuple(oltc)
        o = many[0] if many else OLTCInfo(has_oltc=False)
        if len(many) == 1 and many[0].name is None:
            many = ()
    items = {name: CONTEXT_ITEMS[name].provide(net, setup, plant_kind)
             for name in entry.needs.items}
    return StrategyContext(
        run=run, model=inputs.model, references=inputs.references.get(hour), setup=setup,
        net=net, local_dgs=tuple(local_dgs), q_model=inputs.q_model,
        q_references=inputs.q_references.get(hour), models_by_hour=inputs.models_by_hour,
        references_by_hour=inputs.references_by_hour, has_oltc=o.has_oltc,
        tap_range=o.tap_range, busbar=o.busbar, items=items, oltcs=many,
    )
