"""Where a comparison runs: the benchmark or a user's net, and what that net offers.

:class:`CompareStudy` is what :func:`mvmpc.studies.compare.compare` runs on (the set-up, the runs,
the buses assessed and recorded, the OLTCs, what the net cannot offer and why);
:func:`user_study` builds it for a user's prepared net, the one set-up ``compare --net``, ``day
--net`` and ``sweep --net`` share, so a user sees the same choices in all three.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from mvmpc.control.local_laws import dg_terminals
from mvmpc.control.opf import mv_bus_mask
from mvmpc.network import benchmark_net
from mvmpc.network.benchmark import oltc_names
from mvmpc.network.control_setup import ControlSetup
from mvmpc.studies.compare_kpis import MV_BUSES
from mvmpc.studies.strategies import CompareRun, OLTCInfo

__all__ = ["CompareStudy", "identification_costs", "oltc_infos", "user_study"]




@dataclass
class CompareStudy:
    """Where the comparison runs: the benchmark or a user's net, and what that offers.

    Attributes
    ----------
    setup : ControlSetup
        Controlled buses, manipulated and measured DGs, band, MPC timing.
    runs : list of CompareRun
        The runs (events, length, operating point).
    hours : tuple of str
        The operating points the strategies are prepared at (the benchmark's hours, or the
        user net's one).
    op_model : str
        The operating point of the identified models.
    net : pandapowerNet or None
        A user's prepared net (None: the benchmark at each hour).
    runs_desc : str or None
        How the runs were chosen (recorded).
    assessed : list of str
        The buses whose voltages the KPIs assess.
    recorded : tuple of str or None
        The buses recorded (None: the loop's default).
    worst_buses : tuple of str or None
        The buses among which the worst one is plotted (a user's net).
    oltc : OLTCInfo
        The (first) OLTC, or one with ``has_oltc`` False.
    unavailable : dict of str to str
        Need name -> why the net cannot meet it (those strategies are skipped with it).
    oltcs : tuple of OLTCInfo
        Every OLTC of a net with several substations (empty: ``oltc`` is the only one).
    not_by_default : dict of str to str
        Need name -> why the strategies with that need run only when named (a user's net: the
        models identified on the plant, :func:`identification_costs`).
    """

    setup: ControlSetup
    runs: list[CompareRun]
    hours: tuple[str, ...]
    op_model: str
    net: Any = None
    runs_desc: str | None = None
    assessed: list[str] = field(default_factory=lambda: list(MV_BUSES))
    recorded: tuple[str, ...] | None = None
    worst_buses: tuple[str, ...] | None = None
    oltc: OLTCInfo = field(default_factory=OLTCInfo)
    unavailable: dict[str, str] = field(default_factory=dict)
    oltcs: tuple[OLTCInfo, ...] = ()
    not_by_default: dict[str, str] = field(default_factory=dict)

    def oltc_arg(self) -> OLTCInfo | tuple[OLTCInfo, ...]:
        """What :func:`build_context` takes: the one OLTC, or every OLTC."""
        return self.oltcs or self.oltc

    def busbars(self) -> list[str]:
        """The OLTCs' busbars."""
        if not self.oltc.has_oltc:
            return []
        return [o.busbar for o in self.oltcs] or [self.oltc.busbar]

    @property
    def foreign(self) -> bool:
        """A user's net, not the benchmark."""
        return self.net is not None

    def net_at(self, hour: str) -> Any:
        """The net at an operating point.

        Parameters
        ----------
        hour : str
            The operating point (a benchmark hour; ignored on a user's net).
        """
        return self.net if self.foreign else benchmark_net(hour)


def user_study(net: Any, setup: ControlSetup | None, runs: Sequence[CompareRun] | None,
               quick: bool) -> CompareStudy:
    """The study on a user's prepared net: one operating point, the net's MV buses assessed,
    its OLTCs, what it cannot offer (no OLTC: the relay; one operating point: gain
    scheduling) and the identified-model strategies held back (:func:`identification_costs`).

    Parameters
    ----------
    net : pandapowerNet
        The prepared net (:mod:`mvmpc.network.prepare`).
    setup : ControlSetup
        Its control set-up (automatic choices or a configuration); None is an error.
    runs : sequence of CompareRun, optional
        The runs; None: :func:`~mvmpc.studies.compare_config.auto_runs` of the net.
    quick : bool
        Shorten the runs (:func:`~mvmpc.studies.compare_config.quick_runs`).

    Raises
    ------
    ValueError
        Without a set-up or without a run.
    """
    from mvmpc.studies.compare_config import OPERATING_POINT, auto_runs, quick_runs

    if setup is None:
        raise ValueError("compare(net=...) needs setup=, the net's ControlSetup")
    if runs is None:
        runs_full, runs_desc = auto_runs(net, setup)
    else:
        runs_full, runs_desc = list(runs), "given"
    if not runs_full:
        raise ValueError("compare(net=...): no run to compare")
    study = CompareStudy(setup=setup, runs=quick_runs(runs_full) if quick else list(runs_full),
                   hours=(OPERATING_POINT,), op_model=OPERATING_POINT, net=net,
                   runs_desc=runs_desc, worst_buses=tuple(setup.controlled_nodes))
    study.oltcs = oltc_infos(net)
    if len(study.oltcs) == 1:
        study.oltc, study.oltcs = study.oltcs[0], ()
    elif study.oltcs:
        study.oltc = study.oltcs[0]
    else:
        study.oltc = OLTCInfo(has_oltc=False)
        study.unavailable["oltc"] = "the net has no OLTC: nothing for a busbar relay to move"
    study.unavailable["all_hours"] = ("gain scheduling needs models at the benchmark's four "
                                      "hours; a user's net has one operating point")
    study.not_by_default = identification_costs(net, setup)
    slack = {int(b) for b in net.ext_grid.bus}
    mv = mv_bus_mask(net)
    study.assessed = [str(net.bus.at[i, "name"]) for k, i in enumerate(net.bus.index)
                      if mv[k] and int(i) not in slack]
    want = set(study.assessed) | set(setup.controlled_nodes) | set(dg_terminals(net)[0].values())
    want |= set(study.busbars())
    study.recorded = tuple(str(n) for n in net.bus.name if str(n) in want)
    return study


def identification_costs(net: Any, setup: ControlSetup) -> dict[str, str]:
    """Why the strategies on an identified model are not run by default on a user's net:
    need name (``pf_model``, ``q_model``) -> the plant identification it takes, counted from
    the set-up (:func:`~mvmpc.identification.experiments.step_experiments`: the free response,
    one step per manipulated DG, one per measured DG's P and Q).

    Parameters
    ----------
    net : pandapowerNet
        The prepared net (its sgens' ratings, MVA).
    setup : ControlSetup
        Its control set-up.
    """
    from mvmpc.identification.config import IdentificationConfig

    rating = dict(zip(net.sgen.name.astype(str), net.sgen.sn_mva.astype(float), strict=True))
    out = {}
    for need, kind, what in (("pf_model", "pf", "pf-input"), ("q_model", "q", "Q-input")):
        try:
            cfg = IdentificationConfig.from_control_setup(setup, rating, input_kind=kind)
        except (ValueError, TypeError) as exc:  # the identification itself would say so
            cost = f"{what} model, step experiments on the plant; its settings: {exc}"
        else:
            cost = (f"{what} model: {1 + len(cfg.input_names) + len(cfg.disturbance_names)} "
                    f"step experiments of {(cfg.step_record_length - 1) * cfg.sampling_time_s:g}"
                    f" s simulated on the plant, {len(cfg.input_names)} input"
                    f"{'s' if len(cfg.input_names) != 1 else ''} and "
                    f"{len(cfg.disturbance_dgs)} measured DGs' P and Q")
        out[need] = (
            f"needs a plant identification ({cost}), not run by default on a user's net: name "
            "it to run it (--strategies auto,NAME or strategies: in the configuration"
            + (", or --model with a model from mvmpc identify" if need == "pf_model" else "")
            + ")")
    return out


def oltc_infos(net: Any) -> tuple[OLTCInfo, ...]:
    """The OLTCs of a prepared user's net (:func:`~mvmpc.network.benchmark.oltc_names`): one,
    unnamed (``tap_step``), or one per substation, named, with the buses each supplies.

    Parameters
    ----------
    net : pandapowerNet
        The prepared net.
    """
    from mvmpc.network.topology import oltc_busbar
    from mvmpc.network.user_config import supplied_buses

    names = oltc_names(net)
    idx = {str(net.trafo.at[i, "name"]): int(i) for i in net.trafo.index}
    parts = supplied_buses(net, [idx[n] for n in names]) if len(names) > 1 else {}
    out = []
    for n in names:
        i = idx[n]
        rng = (int(net.trafo.at[i, "tap_min"]), int(net.trafo.at[i, "tap_max"]))
        bus = str(net.bus.at[oltc_busbar(net, i), "name"])
        if len(names) == 1:
            out.append(OLTCInfo(True, rng, bus))
        else:
            out.append(OLTCInfo(True, rng, bus, name=n, transformer=n, nodes=tuple(
                str(net.bus.at[b, "name"]) for b in sorted(parts[i]))))
    return tuple(out)
