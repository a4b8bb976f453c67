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

import copy
import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Annotated, Any, Literal, NoReturn

import pandapower as pp
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    model_validator,
)
from pydantic_core import PydanticCustomError

from mvmpc.network.arrays import NetworkModelError
from mvmpc.network.benchmark import OLTC_NAME, benchmark_net
from mvmpc.network.io import NetworkFileError, load_net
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
from mvmpc.yaml_files import read_yaml_file

__all__ = [
    "EVENT_TYPES",
    "Scenario",
    "ScenarioError",
    "ScenarioSpec",
    "load_scenario",
    "scenario_from_mapping",
]


class ScenarioError(ValueError):
    """A scenario file cannot be used; the message names the file, the field and what is allowed.

    Attributes
    ----------
    path : str or None
        The scenario file as given (None for a scenario built from a mapping).
    field : str or None
        Dotted path of the first offending field (``events[2].factor``), None for file-level
        problems (unreadable, malformed YAML).
    problems : list of (str, str)
        Every problem found, as (field, message) pairs; the message shows the first one.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | None = None,
        field: str | None = None,
        problems: list[tuple[str, str]] | None = None,
    ) -> None:
        super().__init__(message)
        self.path = path
        self.field = field
        self.problems = list(problems or ([] if field is None else [(field, message)]))


# ----------------------------------------------------------------------------- value types
def _range(
    lo: float | None,
    hi: float | None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    what: str = "",
) -> AfterValidator:
    """A validator that explains the allowed interval in interval notation."""

    def check(v: float) -> float:
        bad = (
            (lo is not None and (v <= lo if lo_open else v < lo))
            or (hi is not None and (v >= hi if hi_open else v > hi))
        )
        if bad:
            left = "(" if lo_open or lo is None else "["
            right = ")" if hi_open or hi is None else "]"
            a = "-inf" if lo is None else f"{lo:g}"
            b = "inf" if hi is None else f"{hi:g}"
            extra = f" {what}" if what else ""
            raise PydanticCustomError(
                "out_of_range",
                "must be in {interval}{extra}, got {value}",
                {"interval": f"{left}{a}, {b}{right}", "extra": extra, "value": v},
            )
        return v

    return AfterValidator(check)


Seconds = Annotated[float, _range(0.0, None, what="s")]
PositiveSeconds = Annotated[float, _range(0.0, None, lo_open=True, what="s")]
PowerFactor = Annotated[float, _range(0.0, 1.0, lo_open=True, what="(absorbing power factor)")]
NonNegativeMW = Annotated[float, _range(0.0, None, what="MW")]
Fraction = Annotated[float, _range(0.0, 1.0)]

DGModelName = Literal["sync5", "sync2", "inverter"]
HourName = Literal["1am", "7am", "1pm", "7pm"]
assert tuple(HourName.__args__) == HOURS  # the Literal mirrors mvmpc.network.HOURS

_PLANT_DEFAULTS = PlantConfig()
_LOAD_DEFAULTS = LoadModel()


class _Model(BaseModel):
    """Base of every file model: strict types, no unknown fields, immutable."""

    model_config = ConfigDict(
        strict=True, extra="forbid", allow_inf_nan=False, frozen=True, validate_default=True
    )

    @model_validator(mode="before")
    @classmethod
    def _no_unknown_fields(cls, data: Any) -> Any:
        if isinstance(data, Mapping):
            unknown = [k for k in data if k not in cls.model_fields]
            if unknown:
                allowed = ", ".join(cls.model_fields)
                raise PydanticCustomError(
                    "unknown_field",
                    "unknown field {name}; allowed here: {allowed}",
                    {"name": repr(unknown[0]), "allowed": allowed, "field": str(unknown[0])},
                )
        return data


# ----------------------------------------------------------------------------- network
class NetworkFile(_Model):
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
class ZipLoad(_Model):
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


class Exponents(_Model):
    """Exponents of the exponential load model ``P = P0 (V/V0)^n_p``, ``Q = Q0 (V/V0)^n_q``."""

    n_p: float
    n_q: float


class ExponentialLoad(_Model):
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


class PlantOptions(_Model):
    """Numerical and modelling options of the plant (:class:`mvmpc.plant.PlantConfig`)."""

    step_s: Annotated[float, _range(0.0, 0.5, lo_open=True, what="s")] = _PLANT_DEFAULTS.step_s
    load_model: LoadModelSpec = Field(default_factory=ZipLoad)
    dg_models: dict[str, DGModelName] = Field(default_factory=dict)
    tap_operating_time_s: Seconds = _PLANT_DEFAULTS.tap_operating_time_s

    def to_config(self) -> PlantConfig:
        """The :class:`~mvmpc.plant.PlantConfig` these options describe."""
        return PlantConfig(
            step_s=self.step_s,
            dg_models=dict(self.dg_models),
            load_model=self.load_model.to_load_model(),
            tap_operating_time_s=self.tap_operating_time_s,
        )


class Initial(_Model):
    """Initial operating point: OLTC position and the DGs that start in power-factor mode."""

    tap: int | None = Field(default=None, description="OLTC position (default: the net's)")
    pf: dict[str, PowerFactor] = Field(
        default_factory=dict, description="DG name -> absorbing power factor in (0, 1]"
    )


# ----------------------------------------------------------------------------- events
class _EventBase(_Model):
    t: Seconds = Field(description="time of the event (s), within [0, duration_s]")


class LoadScaleSpec(_EventBase):
    """Set a load's P and Q to ``factor`` times their initial values."""

    type: Literal["load_scale"]
    load: str
    factor: Annotated[float, _range(0.0, None)]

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
    """Command the OLTC by ``step`` positions (+1 lowers the MV busbar voltage)."""

    type: Literal["tap"]
    step: int

    def to_event(self) -> Event:
        """The plant event."""
        return TapCommand(self.t, self.step)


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
class ScenarioSpec(_Model):
    """The content of a scenario file (see ``docs/scenarios.md``)."""

    description: str = ""
    network: NetworkSpec = "benchmark"
    hour: HourName | None = None
    duration_s: PositiveSeconds
    sample_s: Annotated[float, _range(0.0, 1.0, lo_open=True, what="s")] = 1.0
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
        net = copy.deepcopy(self._net)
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


def _scenario_error(message: str, label: str) -> ScenarioError:
    return ScenarioError(message, path=label)


# ----------------------------------------------------------------------------- error messages
_UNION_PREFIXES: tuple[tuple[Any, ...], ...] = (
    ("network",), ("plant", "load_model"), ("events", int),
)
_TAGS = {"benchmark", "file", "zip", "exponential", *EVENT_TYPES}


def _strip_tags(loc: tuple[Any, ...]) -> list[Any]:
    """Drop the union-member tags pydantic inserts into error locations."""
    out: list[Any] = []
    stripped_at = -1
    for comp in loc:
        if (
            isinstance(comp, str) and comp in _TAGS and stripped_at != len(out)
            and _matches_union_prefix(out)
        ):
            stripped_at = len(out)
            continue
        out.append(comp)
    return out


def _matches_union_prefix(prefix: list[Any]) -> bool:
    for pat in _UNION_PREFIXES:
        if len(pat) == len(prefix) and all(
            (p is int and isinstance(c, int)) or p == c for p, c in zip(pat, prefix, strict=True)
        ):
            return True
    return False


def _dotted(parts: list[Any]) -> str:
    s = ""
    for c in parts:
        if isinstance(c, int):
            s += f"[{c}]"
        elif c == "[key]":
            s += " (key)"
        else:
            s += ("." if s else "") + str(c)
    return s or "(top level)"


def _short(v: Any, n: int = 60) -> str:
    r = repr(v)
    return r if len(r) <= n else r[: n - 3] + "..."


def _error_message(err: Any) -> tuple[str, str]:
    """(field, message) of one pydantic error."""
    parts = _strip_tags(tuple(err["loc"]))
    typ, ctx, inp = err["type"], err.get("ctx") or {}, err.get("input")
    if typ == "unknown_field":
        parts.append(ctx["field"])
        return _dotted(parts), f"unknown field; allowed here: {ctx['allowed']}"
    if typ == "missing":
        return _dotted(parts), "required field is missing"
    if typ == "union_tag_not_found":
        parts.append("type")
        return _dotted(parts), f"missing event type; allowed: {', '.join(EVENT_TYPES)}"
    if typ == "union_tag_invalid":
        parts.append("type")
        return (
            _dotted(parts),
            f"unknown event type {_short(ctx.get('tag'))}; allowed: {', '.join(EVENT_TYPES)}",
        )
    if typ in ("model_type", "model_attributes_type", "dict_type"):
        return _dotted(parts), f"must be a mapping (key: value), got {_short(inp)}"
    if typ == "literal_error" and parts == ["network"]:
        return "network", f"must be 'benchmark' or a mapping {{file: net.json}}, got {_short(inp)}"
    if typ in ("out_of_range", "zip_shares", "network_kind", "load_model_kind"):
        return _dotted(parts), err["msg"]
    msg = err["msg"]
    if msg.startswith("Input should be"):
        msg = "must be" + msg[len("Input should be"):]
    hint = ""
    if typ in ("float_type", "int_type") and isinstance(inp, str):
        hint = " (write numbers without quotes)"
    return _dotted(parts), f"{msg}, got {_short(inp)}{hint}"


def _raise(label: str, problems: list[tuple[str, str]]) -> NoReturn:
    fld, msg = problems[0]
    text = f"{label}: {fld}: {msg}"
    if len(problems) > 1:
        others = ", ".join(f for f, _ in problems[1:4]) + (", ..." if len(problems) > 4 else "")
        text += f" (and {len(problems) - 1} more: {others})"
    raise ScenarioError(text, path=label, field=fld, problems=problems)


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


def _allowed(names: list[str], n: int = 40) -> str:
    return ", ".join(names[:n]) + (f", ... ({len(names)} in all)" if len(names) > n else "")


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
                                          f"transformers: {_allowed(_names(net.trafo))}"))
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
                probs.append((f"record_buses[{i}]", f"unknown bus {b!r}; buses: {_allowed(buses)}"))
    for name in spec.plant.dg_models:
        if name not in dg_set:
            probs.append((f"plant.dg_models.{name}", f"unknown DG; DGs: {_allowed(dgs)}"))
    for name in spec.initial.pf:
        if name not in dg_set:
            probs.append((f"initial.pf.{name}", f"unknown DG; DGs: {_allowed(dgs)}"))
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
            probs.append((f"{f}.load", f"unknown load {ev.load!r}; loads: {_allowed(loads)}"))
        if hasattr(ev, "dg") and ev.dg not in dg_set:
            probs.append((f"{f}.dg", f"unknown DG {ev.dg!r}; DGs: {_allowed(dgs)}"))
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
    if not isinstance(data, Mapping):
        raise ScenarioError(
            f"{label}: the scenario must be a mapping (key: value) at the top level, got a "
            f"{type(data).__name__}", path=label,
        )
    try:
        spec = ScenarioSpec.model_validate(data)
    except ValidationError as exc:
        _raise(label, [_error_message(e) for e in exc.errors()])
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
    data, raw = read_yaml_file(p, "scenario file", _scenario_error)
    return scenario_from_mapping(
        data, base_dir=p.resolve().parent, label=label, path=p.resolve(),
        sha256=hashlib.sha256(raw).hexdigest(),
    )
