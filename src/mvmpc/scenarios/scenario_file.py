"""Scenario files: what an open-loop (or later closed-loop) run does to the plant, as YAML.

A scenario names the network (the paper's benchmark at one of its hours, or a pandapower JSON net),
the run length and output sampling, the plant's modelling options, the initial tap and power factors
and a list of timed events. :func:`load_scenario` reads and validates a file and returns a
:class:`Scenario`; every problem is reported as a :class:`ScenarioError` that names the file, the
field (a dotted path such as ``events[2].factor``) and what is allowed. The format is documented in
``docs/scenarios.md``.

Validation has two stages: the structure, types and ranges of the fields (pydantic v2 models,
unknown fields forbidden), then the facts that need the network (bus, load and DG names, the OLTC
range) and cross-field rules (event times within the run).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Annotated, Any, Literal, NoReturn

import pandapower as pp
from pydantic import Discriminator, Field, Tag, model_validator
from pydantic_core import PydanticCustomError

from mvmpc.network.arrays import NetworkModelError
from mvmpc.network.benchmark import OLTC_NAME, benchmark_net
from mvmpc.network.io import NetworkFileError, load_net
from mvmpc.network.net_copy import copy_net
from mvmpc.network.tables import HOURS
from mvmpc.plant import Plant
from mvmpc.plant.devices import LoadModel, PlantConfig
from mvmpc.plant.events import (
    DGPowerStep,
    DGReconnect,
    DGReference,
    DGTrip,
    Event,
    LoadDisconnect,
    LoadReconnect,
    LoadScale,
    LoadSet,
    TapCommand,
)
from mvmpc.user_input import (
    InputFileError,
    StrictModel,
    field_path,
    in_range,
    name_list,
    pydantic_problem,
    raise_problems,
    short,
    strip_union_tags,
    validate_mapping,
)
from mvmpc.yaml_files import read_yaml_file

__all__ = [
    "EVENT_TYPES",
    "Scenario",
    "ScenarioError",
    "ScenarioSpec",
    "load_scenario",
    "scenario_from_mapping",
]


class ScenarioError(InputFileError):
    """A scenario file cannot be used; the message names the file, the field and what is allowed.

    ``path`` is the scenario file as given (None for a scenario built from a mapping), ``field``
    the dotted path of the first offending field (``events[2].factor``), ``problems`` every
    (field, message) pair found (see :class:`~mvmpc.user_input.InputFileError`).
    """


# ----------------------------------------------------------------------------- value types
Seconds = Annotated[float, in_range(0.0, None, what="s")]
PositiveSeconds = Annotated[float, in_range(0.0, None, lo_open=True, what="s")]
PowerFactor = Annotated[float, in_range(0.0, 1.0, lo_open=True, what="(absorbing power factor)")]
NonNegativeMW = Annotated[float, in_range(0.0, None, what="MW")]
Fraction = Annotated[float, in_range(0.0, 1.0)]

DGModelName = Literal["sync5", "sync2", "inverter"]
HourName = Literal["1am", "7am", "1pm", "7pm"]  # mvmpc.network.HOURS (tested)

_PLANT_DEFAULTS = PlantConfig()
_LOAD_DEFAULTS = LoadModel()


# ----------------------------------------------------------------------------- network
class NetworkFile(StrictModel):
    """A pandapower net stored as JSON (``pandapower.to_json``)."""

    file: str = Field(description="path of the JSON net, relative to the scenario file's folder")
    oltc: str | None = Field(
        default=None,
        description=f"name of the tap-changing transformer (default {OLTC_NAME!r} if present)",
    )


def _network_kind(v: Any) -> str | None:
    if isinstance(v, NetworkFile):
        return "file"
    if isinstance(v, str):
        return "benchmark"
    if isinstance(v, Mapping):
        return "file"
    return None


NetworkSpec = Annotated[
    Annotated[Literal["benchmark"], Tag("benchmark")] | Annotated[NetworkFile, Tag("file")],
    Discriminator(
        _network_kind,
        custom_error_type="network_kind",
        custom_error_message="must be 'benchmark' or a mapping {file: net.json}",
    ),
]


# ----------------------------------------------------------------------------- plant options
class ZipLoad(StrictModel):
    """ZIP load model: shares of constant impedance (z) and current (i); the rest constant power."""

    z_p: Fraction = _LOAD_DEFAULTS.z_p
    i_p: Fraction = _LOAD_DEFAULTS.i_p
    z_q: Fraction = _LOAD_DEFAULTS.z_q
    i_q: Fraction = _LOAD_DEFAULTS.i_q

    @model_validator(mode="after")
    def _shares(self) -> ZipLoad:
        for a, b in (("z_p", "i_p"), ("z_q", "i_q")):
            if getattr(self, a) + getattr(self, b) > 1.0 + 1e-12:
                raise PydanticCustomError(
                    "zip_shares",
                    "{a} + {b} must be <= 1 (the rest is constant power), got {s}",
                    {"a": a, "b": b, "s": getattr(self, a) + getattr(self, b)},
                )
        return self

    def to_load_model(self) -> LoadModel:
        """The plant's :class:`~mvmpc.plant.devices.LoadModel`."""
        return LoadModel(z_p=self.z_p, i_p=self.i_p, z_q=self.z_q, i_q=self.i_q)


class Exponents(StrictModel):
    """Exponents of the exponential load model ``P = P0 (V/V0)^n_p``, ``Q = Q0 (V/V0)^n_q``."""

    n_p: float
    n_q: float


class ExponentialLoad(StrictModel):
    """Exponential load model."""

    exponential: Exponents

    def to_load_model(self) -> LoadModel:
        """The plant's :class:`~mvmpc.plant.devices.LoadModel`."""
        return LoadModel.exponential(self.exponential.n_p, self.exponential.n_q)


def _load_kind(v: Any) -> str | None:
    if isinstance(v, ZipLoad):
        return "zip"
    if isinstance(v, ExponentialLoad):
        return "exponential"
    if isinstance(v, Mapping):
        return "exponential" if "exponential" in v else "zip"
    return None


LoadModelSpec = Annotated[
    Annotated[ZipLoad, Tag("zip")] | Annotated[ExponentialLoad, Tag("exponential")],
    Discriminator(
        _load_kind,
        custom_error_type="load_model_kind",
        custom_error_message="must be a mapping {z_p, i_p, z_q, i_q} or {exponential: {n_p, n_q}}",
    ),
]


class PlantOptions(StrictModel):
    """Numerical and modelling options of the plant (:class:`mvmpc.plant.PlantConfig`)."""

    step_s: Annotated[float, in_range(0.0, 0.5, lo_open=True, what="s")] = _PLANT_DEFAULTS.step_s
    load_model: LoadModelSpec = Field(default_factory=ZipLoad)
    dg_models: dict[str, DGModelName] = Field(default_factory=dict)
    tap_operating_time_s: Seconds = _PLANT_DEFAULTS.tap_operating_time_s
    rest_tol: Annotated[float, in_range(0.0, None, what="p.u./s")] = _PLANT_DEFAULTS.rest_tol

    def to_config(self) -> PlantConfig:
        """The :class:`~mvmpc.plant.PlantConfig` these options describe."""
        return PlantConfig(
            step_s=self.step_s,
            dg_models=dict(self.dg_models),
            load_model=self.load_model.to_load_model(),
            tap_operating_time_s=self.tap_operating_time_s,
            rest_tol=self.rest_tol,
        )


class Initial(StrictModel):
    """Initial operating point: OLTC position and the DGs that start in power-factor mode."""

    tap: int | None = Field(default=None, description="OLTC position (default: the net's)")
    pf: dict[str, PowerFactor] = Field(
        default_factory=dict, description="DG name -> absorbing power factor in (0, 1]"
    )


# ----------------------------------------------------------------------------- events
class _EventBase(StrictModel):
    t: Seconds = Field(description="time of the event (s), within [0, duration_s]")


class LoadScaleSpec(_EventBase):
    """Set a load's P and Q to ``factor`` times their initial values."""

    type: Literal["load_scale"]
    load: str
    factor: Annotated[float, in_range(0.0, None)]

    def to_event(self) -> Event:
        """The plant event."""
        return LoadScale(self.t, self.load, self.factor)


class LoadSetSpec(_EventBase):
    """Set a load's P (MW) and Q (Mvar) at its initial voltage."""

    type: Literal["load_set"]
    load: str
    p_mw: NonNegativeMW
    q_mvar: float

    def to_event(self) -> Event:
        """The plant event."""
        return LoadSet(self.t, self.load, self.p_mw, self.q_mvar)


class LoadDisconnectSpec(_EventBase):
    """Disconnect a load."""

    type: Literal["load_disconnect"]
    load: str

    def to_event(self) -> Event:
        """The plant event."""
        return LoadDisconnect(self.t, self.load)


class LoadReconnectSpec(_EventBase):
    """Reconnect a load at its last set value."""

    type: Literal["load_reconnect"]
    load: str

    def to_event(self) -> Event:
        """The plant event."""
        return LoadReconnect(self.t, self.load)


class DGPowerSpec(_EventBase):
    """Step a DG's active-power reference to ``p_mw``."""

    type: Literal["dg_power"]
    dg: str
    p_mw: NonNegativeMW

    def to_event(self) -> Event:
        """The plant event."""
        return DGPowerStep(self.t, self.dg, self.p_mw)


class DGReferenceSpec(_EventBase):
    """Change a DG's reactive reference: exactly one of ``pf`` (absorbing) or ``q_mvar``."""

    type: Literal["dg_reference"]
    dg: str
    pf: PowerFactor | None = None
    q_mvar: float | None = None

    def to_event(self) -> Event:
        """The plant event."""
        return DGReference(self.t, self.dg, pf=self.pf, q_mvar=self.q_mvar)


class TapSpec(_EventBase):
    """Command the OLTC by ``step`` positions (+1 lowers the MV busbar voltage); ``oltc`` names
    the transformer on a net with several substations (default: the first OLTC)."""

    type: Literal["tap"]
    step: int
    oltc: str | None = None

    def to_event(self) -> Event:
        """The plant event."""
        return TapCommand(self.t, self.step, self.oltc)


class DGTripSpec(_EventBase):
    """Disconnect a DG."""

    type: Literal["dg_trip"]
    dg: str

    def to_event(self) -> Event:
        """The plant event."""
        return DGTrip(self.t, self.dg)


class DGReconnectSpec(_EventBase):
    """Reconnect a tripped DG."""

    type: Literal["dg_reconnect"]
    dg: str

    def to_event(self) -> Event:
        """The plant event."""
        return DGReconnect(self.t, self.dg)


_EVENT_MODELS: tuple[type[_EventBase], ...] = (
    LoadScaleSpec, LoadSetSpec, LoadDisconnectSpec, LoadReconnectSpec, DGPowerSpec,
    DGReferenceSpec, TapSpec, DGTripSpec, DGReconnectSpec,
)
EVENT_TYPES: tuple[str, ...] = tuple(
    m.model_fields["type"].annotation.__args__[0] for m in _EVENT_MODELS  # type: ignore[union-attr]
)
"""The ``type`` values an event may have."""

EventSpec = Annotated[
    LoadScaleSpec | LoadSetSpec | LoadDisconnectSpec | LoadReconnectSpec | DGPowerSpec
    | DGReferenceSpec | TapSpec | DGTripSpec | DGReconnectSpec,
    Field(discriminator="type"),
]


# ----------------------------------------------------------------------------- the file
class ScenarioSpec(StrictModel):
    """The content of a scenario file (see ``docs/scenarios.md``)."""

    description: str = ""
    network: NetworkSpec = "benchmark"
    hour: HourName | None = None
    duration_s: PositiveSeconds
    sample_s: Annotated[float, in_range(0.0, 1.0, lo_open=True, what="s")] = 1.0
    record_buses: list[str] | None = None
    plant: PlantOptions = Field(default_factory=PlantOptions)
    initial: Initial = Field(default_factory=Initial)
    events: list[EventSpec] = Field(default_factory=list)


# ----------------------------------------------------------------------------- the scenario
@dataclass(frozen=True)
class Scenario:
    """A validated scenario, ready to build its network and plant.

    Attributes
    ----------
    spec : ScenarioSpec
        The parsed file content, defaults filled in.
    path : pathlib.Path or None
        The scenario file (None when built from a mapping).
    sha256 : str or None
        SHA-256 of the file's bytes.
    base_dir : pathlib.Path
        Folder that relative paths in the file (``network.file``) refer to.
    """

    spec: ScenarioSpec
    path: Path | None
    sha256: str | None
    base_dir: Path
    _net: pp.pandapowerNet = field(repr=False, compare=False)

    # convenience accessors
    @property
    def duration_s(self) -> float:
        """Length of the run (s)."""
        return self.spec.duration_s

    @property
    def sample_s(self) -> float:
        """Output sampling period (s)."""
        return self.spec.sample_s

    @property
    def network_label(self) -> str:
        """``benchmark 7am`` or the net file's name."""
        net = self.spec.network
        return f"benchmark {self.spec.hour}" if net == "benchmark" else f"file {net.file}"

    @property
    def oltc(self) -> str | None:
        """Name of the OLTC transformer, None when the network has none."""
        return _oltc_name(self.spec, self._net)

    def content(self) -> dict[str, Any]:
        """The parsed content (defaults included) as plain JSON-compatible data."""
        return self.spec.model_dump(mode="json")

    def build_net(self) -> pp.pandapowerNet:
        """A fresh copy of the pandapower net, with the initial tap applied."""
        net = copy_net(self._net)
        tap = self.spec.initial.tap
        name = self.oltc
        if tap is not None and name is not None:
            net.trafo.loc[net.trafo.name == name, "tap_pos"] = tap
        return net

    def build_plant(self) -> Plant:
        """The dynamic plant at the scenario's initial point (tap, power factors, options).

        Raises
        ------
        ScenarioError
            If the network cannot be modelled by the plant (names the ``network`` field).
        mvmpc.plant.SimulationError
            If the initial power flow does not converge.
        """
        try:
            return Plant(
                self.build_net(),
                self.spec.plant.to_config(),
                oltc=self.oltc,
                initial_pf=dict(self.spec.initial.pf),
            )
        except (NetworkModelError, KeyError) as exc:
            where = "network.file" if self.spec.network != "benchmark" else "network"
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
            raise ScenarioError(
                f"{self._label()}: {where}: the plant cannot model this network: {msg}",
                path=self._label(), field=where,
            ) from None

    def plant_events(self) -> list[Event]:
        """The events as :mod:`mvmpc.plant.events` objects, sorted by time (stable)."""
        evs = [e.to_event() for e in self.spec.events]
        return sorted(evs, key=lambda e: e.t_s)

    def _label(self) -> str:
        return "<scenario>" if self.path is None else str(self.path)


# ----------------------------------------------------------------------------- error messages
_UNION_PREFIXES: tuple[tuple[Any, ...], ...] = (
    ("network",), ("plant", "load_model"), ("events", int),
)
_TAGS = {"benchmark", "file", "zip", "exponential", *EVENT_TYPES}


def _strip_tags(loc: tuple[Any, ...]) -> list[Any]:
    """Drop the union-member tags pydantic inserts into error locations."""
    return strip_union_tags(loc, _TAGS, _UNION_PREFIXES)


def _error_message(err: Any) -> tuple[str, str]:
    """(field, message) of one pydantic error."""
    typ, ctx, inp = err["type"], err.get("ctx") or {}, err.get("input")
    if typ in ("union_tag_not_found", "union_tag_invalid"):
        fld = [*_strip_tags(tuple(err["loc"])), "type"]
        what = ("missing event type" if typ == "union_tag_not_found"
                else f"unknown event type {short(ctx.get('tag'))}")
        return field_path(fld), f"{what}; allowed: {', '.join(EVENT_TYPES)}"
    if typ == "literal_error" and _strip_tags(tuple(err["loc"])) == ["network"]:
        return "network", f"must be 'benchmark' or a mapping {{file: net.json}}, got {short(inp)}"
    return pydantic_problem(err, strip=_strip_tags,
                            passthrough=("zip_shares", "network_kind", "load_model_kind"))


def _raise(label: str, problems: list[tuple[str, str]]) -> NoReturn:
    raise_problems(ScenarioError, label, problems)


# ----------------------------------------------------------------------------- network checks
@cache
def _benchmark_cached(hour: str) -> pp.pandapowerNet:
    return benchmark_net(hour)


def _load_network(spec: ScenarioSpec, base_dir: Path, label: str) -> pp.pandapowerNet:
    if spec.network == "benchmark":
        if spec.hour is None:
            _raise(label, [("hour", f"required for network: benchmark; allowed: "
                                    f"{', '.join(HOURS)}")])
        return _benchmark_cached(spec.hour)
    if spec.hour is not None:
        _raise(label, [("hour", "only meaningful for network: benchmark; remove it for a "
                                "network file")])
    path = Path(spec.network.file)
    if not path.is_absolute():
        path = base_dir / path
    if not path.is_file():
        _raise(label, [("network.file", f"no such file: {path}")])
    try:
        net = load_net(path)
    except NetworkFileError as exc:
        _raise(label, [("network.file", f"cannot read the network file {exc}")])
    return net


def _oltc_name(spec: ScenarioSpec, net: pp.pandapowerNet) -> str | None:
    if spec.network != "benchmark" and spec.network.oltc is not None:
        return spec.network.oltc
    return OLTC_NAME if (net.trafo.name == OLTC_NAME).any() else None


def _names(table: Any) -> list[str]:
    t = table[table.in_service] if "in_service" in table else table
    return [str(n) for n in t.name]


def _network_problems(spec: ScenarioSpec, net: pp.pandapowerNet) -> list[tuple[str, str]]:
    """Names, OLTC range and event times, checked against the network and the run length."""
    probs: list[tuple[str, str]] = []
    buses, loads, dgs = _names(net.bus), _names(net.load), _names(net.sgen)
    bus_set, load_set, dg_set = set(buses), set(loads), set(dgs)

    oltc = _oltc_name(spec, net)
    tap_range: tuple[int, int] | None = None
    if oltc is not None:
        hit = net.trafo[net.trafo.name == oltc]
        if len(hit) != 1:
            probs.append(("network.oltc", f"transformer {oltc!r} not found (or not unique); "
                                          f"transformers: {name_list(_names(net.trafo))}"))
        else:
            lo, hi = hit.tap_min.iloc[0], hit.tap_max.iloc[0]
            if math.isfinite(lo) and math.isfinite(hi):
                tap_range = (int(lo), int(hi))
            else:
                probs.append(("network.oltc", f"transformer {oltc!r} has no tap range"))

    if spec.record_buses is not None:
        if not spec.record_buses:
            probs.append(("record_buses", "must name at least one bus (or be omitted: all)"))
        seen: set[str] = set()
        for i, b in enumerate(spec.record_buses):
            if b in seen:
                probs.append((f"record_buses[{i}]", f"bus {b!r} is listed twice"))
            seen.add(b)
            if b not in bus_set:
                probs.append((f"record_buses[{i}]",
                              f"unknown bus {b!r}; buses: {name_list(buses)}"))
    for name in spec.plant.dg_models:
        if name not in dg_set:
            probs.append((f"plant.dg_models.{name}", f"unknown DG; DGs: {name_list(dgs)}"))
    for name in spec.initial.pf:
        if name not in dg_set:
            probs.append((f"initial.pf.{name}", f"unknown DG; DGs: {name_list(dgs)}"))
    tap = spec.initial.tap
    if tap is not None:
        if tap_range is None and oltc is None:
            probs.append(("initial.tap", "the network has no OLTC"))
        elif tap_range is not None and not tap_range[0] <= tap <= tap_range[1]:
            probs.append(("initial.tap", f"must be an integer in [{tap_range[0]}, "
                                         f"{tap_range[1]}] (the OLTC range), got {tap}"))

    for i, ev in enumerate(spec.events):
        f = f"events[{i}]"
        if not ev.t <= spec.duration_s:
            probs.append((f"{f}.t", f"must be in [0, {spec.duration_s:g}] s (the run), "
                                    f"got {ev.t:g}"))
        if hasattr(ev, "load") and ev.load not in load_set:
            probs.append((f"{f}.load", f"unknown load {ev.load!r}; loads: {name_list(loads)}"))
        if hasattr(ev, "dg") and ev.dg not in dg_set:
            probs.append((f"{f}.dg", f"unknown DG {ev.dg!r}; DGs: {name_list(dgs)}"))
        if isinstance(ev, DGReferenceSpec) and (ev.pf is None) == (ev.q_mvar is None):
            probs.append((f"{f}.pf", "give exactly one of pf (absorbing, in (0, 1]) or "
                                     "q_mvar (Mvar, + injected)"))
        if isinstance(ev, TapSpec):
            if oltc is None:
                probs.append((f"{f}.step", "the network has no OLTC"))
            elif tap_range is not None:
                span = tap_range[1] - tap_range[0]
                if ev.step == 0 or abs(ev.step) > span:
                    probs.append((f"{f}.step", f"must be a non-zero integer in [-{span}, {span}] "
                                               f"(+1 lowers the MV voltage), got {ev.step}"))
    return probs


# ----------------------------------------------------------------------------- entry points
def scenario_from_mapping(
    data: Any,
    *,
    base_dir: str | Path = ".",
    label: str = "<scenario>",
    path: Path | None = None,
    sha256: str | None = None,
) -> Scenario:
    """Validate already-parsed scenario content.

    Parameters
    ----------
    data : Any
        The content (normally a mapping read from YAML).
    base_dir : str or Path
        Folder that a relative ``network.file`` refers to.
    label : str
        How error messages name the source.
    path, sha256 : optional
        Stored in the returned :class:`Scenario`.

    Raises
    ------
    ScenarioError
    """
    if data is None:
        raise ScenarioError(f"{label}: the file is empty; a scenario needs at least "
                            f"'hour' and 'duration_s'", path=label)
    spec = validate_mapping(ScenarioSpec, data, error=ScenarioError, label=label,
                            what="scenario",
                            problems=lambda errors: [_error_message(e) for e in errors])
    base = Path(base_dir)
    net = _load_network(spec, base, label)
    probs = _network_problems(spec, net)
    if probs:
        _raise(label, probs)
    return Scenario(spec=spec, path=path, sha256=sha256, base_dir=base, _net=net)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str or Path
        A YAML file in the format of ``docs/scenarios.md``.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        For an unreadable file, malformed YAML, a missing, unknown or mistyped field, a value out of
        range, or a name the network does not have. The message names the file and the field.
    """
    label = str(path)
    p = Path(path)
    data, raw = read_yaml_file(p, "scenario file", ScenarioError.for_file)
    return scenario_from_mapping(
        data, base_dir=p.resolve().parent, label=label, path=p.resolve(),
        sha256=hashlib.sha256(raw).hexdigest(),
    )
