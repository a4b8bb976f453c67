"""The disturbance runs of a user's comparison: the ``runs`` section of a control configuration.

:func:`load_compare_config` reads a net and a configuration file
(:func:`mvmpc.network.user_config.load_control_config`) and turns the file's ``runs`` into
:class:`~mvmpc.studies.compare.CompareRun` objects: a list of ``{name, duration_s, events}``
whose events use the event syntax of the scenario files (``docs/scenarios.md``,
:data:`mvmpc.scenarios.scenario_file.EventSpec`), or ``auto`` for :func:`auto_runs`, a Table-1-like
sequence derived from the net. Problems raise :class:`~mvmpc.network.user_config.ConfigError`
naming the file and the field (``runs[0].events[2].load``).

``--quick`` (:func:`quick_runs`) keeps every run's events but compresses its time axis to
:data:`QUICK_DURATION_S`, so a smoke run still sees the whole sequence.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Annotated, Any

import pandapower as pp
from pydantic import Field, TypeAdapter, ValidationError

from mvmpc.network.control_setup import ControlSetup
from mvmpc.network.user_config import (
    ConfigError,
    UserConfig,
    load_control_config,
    read_net,
)
from mvmpc.plant.events import DGPowerStep, Event, LoadScale, TapCommand
from mvmpc.scenarios.scenario_file import EVENT_TYPES, DGReferenceSpec, EventSpec, TapSpec
from mvmpc.studies.compare import CompareRun
from mvmpc.user_input import (
    StrictModel,
    in_range,
    pydantic_problem,
    raise_problems,
    strip_union_tags,
)

__all__ = [
    "AUTO_DURATION_S",
    "QUICK_DURATION_S",
    "CompareConfig",
    "ConfigError",
    "RunSpec",
    "auto_runs",
    "check_strategy_names",
    "compare_config_from_mapping",
    "load_compare_config",
    "quick_runs",
    "read_net",
    "runs_from_config",
]

AUTO_DURATION_S = 800.0
"""Length (s) of the automatic run: Experiment 1's."""
QUICK_DURATION_S = 200.0
"""Length (s) of every run under ``--quick`` (event times scaled by 200 / duration)."""
OPERATING_POINT = "base"
"""Label of the one operating point of a user's net (the net as given)."""

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,39}$")


class RunSpec(StrictModel):
    """One run of the ``runs`` list."""

    name: Annotated[str, Field(pattern=_NAME.pattern)]
    duration_s: Annotated[float, in_range(0.0, 86400.0, lo_open=True, what="s")]
    events: list[EventSpec] = Field(default_factory=list)


_RUNS = TypeAdapter(list[RunSpec])
#: Where pydantic writes the event type (the union member) into the location of a run's error.
_EVENT_UNIONS = ((int, "events", int),)


def _run_problem(err: Any) -> tuple[str, str]:
    """(field, message) of one pydantic error of the ``runs`` list, the field under ``runs``."""
    fld, msg = pydantic_problem(
        err, strip=lambda loc: strip_union_tags(loc, EVENT_TYPES, _EVENT_UNIONS))
    if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
        msg = f"unknown or missing event type; allowed: {', '.join(EVENT_TYPES)}"
    if err["type"] == "string_pattern_mismatch":
        msg = ("must be 1-40 characters, letters, digits, '_', '-' or '.', starting "
               f"with a letter or digit (it names files), got {err.get('input')!r}")
    return f"runs{fld if fld.startswith('[') else '.' + fld}", msg


@dataclass(frozen=True)
class CompareConfig:
    """A user's comparison: the prepared net, its control set-up and the runs.

    Attributes
    ----------
    user : UserConfig
        The control part (set-up, prepared net, automatic choices).
    runs : list of CompareRun
        Full-length runs (``--quick`` applies :func:`quick_runs` on top).
    runs_info : str
        How the runs were chosen (``auto`` and its rule, or "given").
    net_path : str or None
        The net file.
    """

    user: UserConfig
    runs: list[CompareRun]
    runs_info: str
    net_path: str | None = None

    @property
    def strategies(self) -> list[str] | None:
        """The configuration's ``strategies`` for :func:`~mvmpc.studies.compare.compare`
        (None: ``auto``, the default set)."""
        raw = self.user.spec.strategies
        return None if raw == "auto" else ([raw] if isinstance(raw, str) else list(raw))

    @property
    def setup(self) -> ControlSetup:
        """The control set-up."""
        return self.user.setup

    @property
    def net(self) -> pp.pandapowerNet:
        """The prepared net."""
        return self.user.net

    def source(self) -> dict[str, Any]:
        """What ``compare.json`` records as ``network``: the files with their SHA-256, the parsed
        configuration (defaults included), every automatic choice and the runs' origin."""
        from mvmpc.scenarios.provenance import file_sha256

        src = self.user.info.get("source") or {}
        net_sha = src.get("sha256") if src else (
            file_sha256(self.net_path) if self.net_path else None)
        return {"net_file": self.net_path, "net_sha256": net_sha, "net_source": src or None,
                "net_name": str(getattr(self.net, "name", "") or ""),
                "config_file": self.user.path, "config_sha256": self.user.sha256,
                "config": self.user.content(), "auto": self.user.info, "runs": self.runs_info,
                "oltc": self.user.oltc, "busbar": self.user.busbar}


def _step_p(net: pp.pandapowerNet, dg: str) -> tuple[float, float]:
    """(P0, stepped P) of ``dg`` (MW): up to 0.95 x rating when P0 < 0.9 x rating, else down to
    half of P0 — a DG with room steps up (more voltage rise, as in Table 1), a DG at its rating
    can only step down."""
    r = net.sgen[net.sgen.name == dg].iloc[0]
    p0 = float(r.p_mw) * float(r.get("scaling", 1.0))
    sn = float(r.sn_mva)
    return p0, (0.95 * sn if p0 < 0.9 * sn else 0.5 * p0)


def auto_runs(net: pp.pandapowerNet, setup: ControlSetup) -> tuple[list[CompareRun], str]:
    """The automatic disturbance sequence on a user's net, modelled on Table 1 of the paper.

    One run ``auto`` of :data:`AUTO_DURATION_S` with, in the order and at the times of Table 1
    (loads ranked by P, DGs by rating, in service only):

    ========  =====================================================================
    20 s      the largest load x 1.5 (Table 1: N32.2 x 1.5)
    100 s     the largest measured-disturbance DG steps (Table 1: DG2; skipped without one)
    150 s     the second-largest load x 2 (Table 1: N08 x 2; skipped with one load)
    200 s     the largest manipulated DG steps (Table 1: DG5)
    300 s     the largest load to 0.5 x its initial value (Table 1: N16 x 0.5)
    600 s     the second-largest manipulated DG steps (Table 1: DG8); with one manipulated DG,
              that DG returns to its initial P (a step back up if it stepped down at 200 s)
    ========  =====================================================================

    A DG "steps" to 0.95 x its rating when it runs below 0.9 x rating, else to half its P.
    Load steps move the voltages down, DG steps up (or down then up): the band is exercised
    on both sides where the net allows it.

    Parameters
    ----------
    net : pandapowerNet
        The network.
    setup : ControlSetup
        The control set-up (voltage band in p.u., controlled nodes, manipulated DGs).

    Returns
    -------
    runs, description : list of CompareRun, str
    """
    loads = net.load[net.load.in_service.astype(bool)] if "in_service" in net.load else net.load
    ranked = [str(n) for n in loads.sort_values("p_mw", ascending=False, kind="stable").name]
    rating = dict(zip(net.sgen.name.astype(str), net.sgen.sn_mva.astype(float), strict=True))
    man = sorted(setup.manipulated_dgs, key=lambda d: -rating[d])
    dist = sorted(setup.measured_disturbance_dgs, key=lambda d: -rating[d])
    ev: list[Event] = []
    lines: list[str] = []
    if ranked:
        ev.append(LoadScale(20.0, ranked[0], 1.5))
        lines.append(f"20 s: load {ranked[0]} x 1.5")
    if dist:
        p0, p1 = _step_p(net, dist[0])
        ev.append(DGPowerStep(100.0, dist[0], p1))
        lines.append(f"100 s: {dist[0]} {p0:.4g} -> {p1:.4g} MW")
    if len(ranked) > 1:
        ev.append(LoadScale(150.0, ranked[1], 2.0))
        lines.append(f"150 s: load {ranked[1]} x 2")
    p0, p1 = _step_p(net, man[0])
    ev.append(DGPowerStep(200.0, man[0], p1))
    lines.append(f"200 s: {man[0]} {p0:.4g} -> {p1:.4g} MW")
    if ranked:
        ev.append(LoadScale(300.0, ranked[0], 0.5))
        lines.append(f"300 s: load {ranked[0]} x 0.5")
    if len(man) > 1:
        q0, q1 = _step_p(net, man[1])
        ev.append(DGPowerStep(600.0, man[1], q1))
        lines.append(f"600 s: {man[1]} {q0:.4g} -> {q1:.4g} MW")
    else:
        ev.append(DGPowerStep(600.0, man[0], p0))
        lines.append(f"600 s: {man[0]} back to {p0:.4g} MW")
    run = CompareRun("auto", 1, OPERATING_POINT, AUTO_DURATION_S, tuple(ev))
    return [run], "auto (Table-1-like sequence): " + "; ".join(lines)


def quick_runs(runs: list[CompareRun], duration_s: float = QUICK_DURATION_S,
               ) -> list[CompareRun]:
    """The runs compressed to ``duration_s``: event times scaled by ``duration_s / duration``,
    and the oscillation window with them (runs already shorter are kept as they are).

    The window of a full run follows its last disturbance (Table 1's last event is at 600 s of
    800, the window the last 200 s); compressed by the same factor it still does, instead of
    covering the whole quick run, start-up transient included.

    Parameters
    ----------
    runs : list of CompareRun
        The runs.
    duration_s : float, default :data:`QUICK_DURATION_S`
        The compressed duration (s).
    """
    out = []
    for r in runs:
        if r.duration_s <= duration_s:
            out.append(r)
            continue
        f = duration_s / r.duration_s
        out.append(replace(r, duration_s=duration_s,
                           events=tuple(replace(e, t_s=e.t_s * f) for e in r.events),
                           oscillation_window_s=r.window_s * f, settle_s=r.settled_from_s * f))
    return out


def _event_problems(i: int, run: RunSpec, net: pp.pandapowerNet, has_oltc: bool,
                    tap_range: tuple[int, int] | None,
                    oltcs: Mapping[str, tuple[int, int]] | None = None,
                    ) -> list[tuple[str, str]]:
    loads = [str(n) for n in net.load.name]
    dgs = [str(n) for n in net.sgen.name]
    probs = []
    for j, ev in enumerate(run.events):
        f = f"runs[{i}].events[{j}]"
        if not ev.t <= run.duration_s:
            probs.append((f"{f}.t", f"must be in [0, {run.duration_s:g}] s (the run), "
                                    f"got {ev.t:g}"))
        if hasattr(ev, "load") and ev.load not in loads:
            probs.append((f"{f}.load", f"unknown load {ev.load!r}; loads: "
                                       f"{', '.join(loads[:40])}"))
        if hasattr(ev, "dg") and ev.dg not in dgs:
            probs.append((f"{f}.dg", f"unknown DG {ev.dg!r}; DGs: {', '.join(dgs[:40])}"))
        if isinstance(ev, DGReferenceSpec) and (ev.pf is None) == (ev.q_mvar is None):
            probs.append((f"{f}.pf", "give exactly one of pf (absorbing, in (0, 1]) or "
                                     "q_mvar (Mvar, + injected)"))
        if isinstance(ev, TapSpec):
            if ev.oltc is not None and has_oltc and oltcs is not None:
                if ev.oltc not in oltcs:
                    probs.append((f"{f}.oltc", f"unknown OLTC {ev.oltc!r}; OLTCs: "
                                               f"{', '.join(oltcs)}"))
                    continue
                tap_range = oltcs[ev.oltc]
            if not has_oltc:
                probs.append((f"{f}.step", "the net has no OLTC (see the field oltc)"))
            elif tap_range is not None:
                span = tap_range[1] - tap_range[0]
                if ev.step == 0 or abs(ev.step) > span:
                    probs.append((f"{f}.step", f"must be a non-zero integer in [-{span}, "
                                               f"{span}], got {ev.step}"))
    return probs


def check_strategy_names(user: UserConfig) -> None:
    """:class:`ConfigError` for a name of ``strategies`` that is neither a registry strategy
    nor a word of :data:`~mvmpc.studies.compare.STRATEGY_GROUPS`.

    Parameters
    ----------
    user : UserConfig
        The validated user configuration.
    """
    from mvmpc.studies.compare import STRATEGY_GROUPS
    from mvmpc.studies.strategies import REGISTRY

    raw = user.spec.strategies
    if isinstance(raw, str):
        return
    known = list(STRATEGY_GROUPS) + list(REGISTRY)
    probs = [(f"strategies[{i}]", f"unknown strategy {n!r}; choose from {', '.join(known)}")
             for i, n in enumerate(raw) if n not in known]
    if probs:
        raise_problems(ConfigError, user.label, probs)


def runs_from_config(user: UserConfig) -> tuple[list[CompareRun], str]:
    """The :class:`CompareRun` list of ``user.runs_raw`` (``"auto"``: :func:`auto_runs`).

    Parameters
    ----------
    user : UserConfig
        The validated user configuration.
    """
    label = user.label
    raw = user.runs_raw
    if raw == "auto":
        return auto_runs(user.net, user.setup)
    if not isinstance(raw, list):
        raise_problems(ConfigError, label, [
            ("runs", f"must be 'auto' or a list of {{name, duration_s, events}}, got "
                     f"{type(raw).__name__}")])
    if not raw:
        raise_problems(ConfigError, label, [("runs", "must name at least one run, or be 'auto'")])
    try:
        specs = _RUNS.validate_python(raw)
    except ValidationError as exc:
        raise_problems(ConfigError, label, [_run_problem(e) for e in exc.errors()])
    probs = []
    seen: set[str] = set()
    # a tap event names an OLTC by its transformer name (or the plant's name for it)
    alias = {c.transformer: c.name for c in user.oltcs} | {c.name: c.name for c in user.oltcs}
    ranges = {c.transformer: c.tap_range for c in user.oltcs} | {
        c.name: c.tap_range for c in user.oltcs}
    for i, r in enumerate(specs):
        if r.name in seen:
            probs.append((f"runs[{i}].name", f"run name {r.name!r} is used twice"))
        seen.add(r.name)
        probs += _event_problems(i, r, user.net, user.oltc is not None, user.tap_range,
                                 ranges)
    if probs:
        raise_problems(ConfigError, label, probs)

    def event(e: Any) -> Event:
        ev = e.to_event()
        if isinstance(ev, TapCommand) and ev.oltc is not None:  # the plant's name of it
            ev = TapCommand(ev.t_s, ev.step, alias[ev.oltc])
        return ev

    runs = [CompareRun(r.name, 1, OPERATING_POINT, r.duration_s,
                       tuple(sorted((event(e) for e in r.events), key=lambda e: e.t_s)))
            for r in specs]
    return runs, f"given: {', '.join(r.name for r in runs)}"


def load_compare_config(config_path: str | os.PathLike[str] | None,
                        net_path: str | os.PathLike[str]) -> CompareConfig:
    """Read a net file and a configuration file into a :class:`CompareConfig`.

    ``config_path`` None: every field automatic (as an empty file).

    Parameters
    ----------
    config_path : str or path-like or None
        The configuration file; None: every field automatic.
    net_path : str or path-like
        The network file (or ``--net`` argument).

    Raises
    ------
    ConfigError
        For the configuration (file and field named).
    NetworkFileError
        For the net file.
    """
    user = load_control_config(config_path, net_path)  # None: every field automatic
    check_strategy_names(user)
    runs, info = runs_from_config(user)
    return CompareConfig(user=user, runs=runs, runs_info=info, net_path=str(net_path))


def compare_config_from_mapping(data: Any, net: pp.pandapowerNet, *,
                                label: str = "<config>") -> CompareConfig:
    """:func:`load_compare_config` for already-parsed content and an in-memory net.

    Parameters
    ----------
    data : object
        The parsed configuration (a mapping, as from YAML).
    net : pandapowerNet
        The network.
    label : str, default ``"<config>"``
        How messages name the configuration.
    """
    from mvmpc.network.user_config import control_config_from_mapping

    user = control_config_from_mapping(data, net, label=label)
    check_strategy_names(user)
    runs, info = runs_from_config(user)
    return CompareConfig(user=user, runs=runs, runs_info=info)
