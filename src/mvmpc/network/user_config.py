"""A user's control configuration for any pandapower net: which DGs, which buses, which band.

``mvmpc identify|compare --net NET.json --config CONFIG.yaml`` read the net with
:func:`read_net` and the YAML file with :func:`load_control_config`, which returns a
:class:`UserConfig`: the :class:`~mvmpc.network.control_setup.ControlSetup` the identification and
the controllers use, the *prepared* net (ratings filled in, operating point scaled, the OLTC
marked for the plant) and a record of every automatic choice with its reason. The format, every
field's default and unit and the reasons behind the automatic choices are in ``docs/networks.md``.

Layering: this module knows the network and the control set-up only. The ``runs`` section (the
disturbances to compare, as plant events) is passed through unvalidated as
:attr:`UserConfig.runs_raw` and validated in :mod:`mvmpc.studies.compare_config`, which needs
the plant's event types.

Every problem raises :class:`ConfigError` (a ``ValueError``) whose message names the file and the
field (a dotted path such as ``band_pu[1]``) and says what is allowed.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, NoReturn

import pandapower as pp
from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

from mvmpc.network.benchmark import OLTC_FLAG, OLTC_NAME
from mvmpc.network.control_setup import ControlSetup
from mvmpc.network.dg_choice import DGRoles, auto_dg_roles
from mvmpc.network.io import NetworkFileError
from mvmpc.network.net_copy import copy_net
from mvmpc.network.sources import (
    DEFAULT_RATING_PF,
    NetSource,
    check_initial_power_flow,
    fill_ratings,
    load_source,
)
from mvmpc.network.topology import (
    MV_KV_RANGE,
    feeder_ends,
    mv_buses,
    oltc_busbar,
    oltc_candidates,
    supplied_buses,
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
    unique_names,
    validate_mapping,
)
from mvmpc.yaml_files import parse_yaml as _parse_yaml
from mvmpc.yaml_files import read_yaml_file

__all__ = [
    "DEFAULT_RATING_PF",
    "ConfigError",
    "ControlConfigSpec",
    "DGRoles",
    "OLTCChoice",
    "UserConfig",
    "auto_dg_roles",
    "auto_manipulated_dgs",
    "control_config_from_mapping",
    "feeder_ends",
    "load_control_config",
    "read_net",
    "read_net_source",
    "supplied_buses",
]

class ConfigError(InputFileError):
    """A control configuration cannot be used; the message names the file and the field.

    ``path`` is the configuration file as given (``"<config>"`` for a mapping), ``field`` the
    dotted path of the first offending field (None for file-level problems), ``problems`` every
    (field, message) pair found (see :class:`~mvmpc.user_input.InputFileError`).
    """


# ----------------------------------------------------------------------------- value types
Names = Annotated[list[str], unique_names(
    empty_message="must name at least one element, or be 'auto'")]
NamesOrNone = Annotated[list[str], unique_names(allow_empty=True)]
VoltagePU = Annotated[float, in_range(0.5, 1.5, lo_open=True, hi_open=True, what="p.u.")]
PowerFactor = Annotated[float, in_range(0.0, 1.0, lo_open=True, what="(absorbing power factor)")]
PositiveSeconds = Annotated[float, in_range(0.0, None, lo_open=True, what="s")]
PositiveInt = Annotated[int, in_range(1, None)]
Scale = Annotated[float, in_range(0.0, 10.0, what="(factor)")]


class RatingRule(StrictModel):
    """How DGs without a rating get one: ``sn_mva = |p_mw| * scaling / power_factor``."""

    power_factor: PowerFactor = DEFAULT_RATING_PF


class OperatingPoint(StrictModel):
    """What-if scaling of the net's operating point (both factors in [0, 10])."""

    loads: Scale = Field(default=1.0, description="factor on every load's p_mw and q_mvar")
    dgs: Scale = Field(default=1.0, description="factor on every sgen's p_mw, q_mvar and sn_mva "
                                                "(installed capacity scaled with the output)")


class Horizons(StrictModel):
    """Sampling time and horizons of the identification and the MPC (the paper's by default)."""

    sampling_time_s: PositiveSeconds = 2.0
    impulse_response_length: PositiveInt = 90
    prediction_horizon: PositiveInt = 10
    control_horizon: PositiveInt = 2

    @model_validator(mode="after")
    def _order(self) -> Horizons:
        if not (self.control_horizon <= self.prediction_horizon
                <= self.impulse_response_length):
            raise PydanticCustomError(
                "horizons", "need control_horizon <= prediction_horizon <= "
                "impulse_response_length, got {a} <= {b} <= {c}",
                {"a": self.control_horizon, "b": self.prediction_horizon,
                 "c": self.impulse_response_length})
        return self


class ControlConfigSpec(StrictModel):
    """The content of a control configuration file (``docs/networks.md``)."""

    description: str = ""
    manipulated_dgs: Literal["auto"] | Names = "auto"
    measured_disturbance_dgs: Literal["auto"] | NamesOrNone = "auto"
    controlled_buses: Literal["auto"] | Names = "auto"
    # Field(default=...): ruff does not see through StrictModel that pydantic copies the list
    band_pu: Annotated[list[VoltagePU], Field(min_length=2, max_length=2)] = Field(
        default=[0.9, 1.1])
    pf_min: PowerFactor = 0.6
    pf_max: PowerFactor = 1.0
    horizons: Horizons = Field(default_factory=Horizons)
    dg_rating: RatingRule = Field(default_factory=RatingRule)
    operating_point: OperatingPoint = Field(default_factory=OperatingPoint)
    oltc: str | Names | None = "auto"
    # as mvmpc.studies.strategies.OTHER_DG_LAWS (network may not import studies)
    other_dgs: Literal["unity", "fixed_pf", "cosphi_p", "qu_ieee1547", "qu_eu"] = "unity"
    runs: Any = "auto"  # validated by mvmpc.studies.compare_config (plant events)
    # names checked by mvmpc.studies.compare_config (the strategy registry)
    strategies: Literal["auto", "all"] | Names = "auto"

    def cross_field_problems(self) -> list[tuple[str, str]]:
        """Rules between fields (reported under the first field's name)."""
        probs = []
        if not self.band_pu[0] < self.band_pu[1]:
            probs.append(("band_pu", f"the lower limit {self.band_pu[0]:g} must be below the "
                                     f"upper {self.band_pu[1]:g}"))
        if self.pf_min > self.pf_max:
            probs.append(("pf_min", f"must not exceed pf_max ({self.pf_min:g} > "
                                    f"{self.pf_max:g})"))
        return probs


# ----------------------------------------------------------------------------- the result
@dataclass(frozen=True)
class OLTCChoice:
    """One tap-changing HV/MV transformer the study controls (one per substation).

    Attributes
    ----------
    name : str
        Its name in the prepared net, the one the plants and controllers use
        (:data:`~mvmpc.network.benchmark.OLTC_NAME` when the net has one OLTC).
    transformer : str
        Its name in the net as given.
    busbar : str
        The bus on its MV side (what a busbar relay regulates).
    tap_range : tuple of int
        ``(tap_min, tap_max)``.
    buses : tuple of str
        The buses it supplies: those its MV side reaches without passing another substation's
        transformer or an external grid (its feeders), in table order.
    """

    name: str
    transformer: str
    busbar: str
    tap_range: tuple[int, int]
    buses: tuple[str, ...]


@dataclass(frozen=True)
class UserConfig:
    """A validated configuration applied to a net.

    Attributes
    ----------
    setup : ControlSetup
        Controlled buses, manipulated and measured DGs, band, pf bounds, T, M, N, Nu.
    net : pandapowerNet
        The prepared net: missing ratings filled in, the operating point scaled, the chosen OLTC
        named :data:`~mvmpc.network.benchmark.OLTC_NAME` (the name the plant looks for) and any
        other transformer of that name renamed so the plant keeps its tap fixed.
    oltc : str or None
        The original name of the (first) OLTC transformer, None when the net has none (tap
        fixed).
    busbar : str or None
        The bus on the (first) OLTC's MV side (what a busbar relay regulates).
    tap_range : tuple of int or None
        The (first) OLTC's ``(tap_min, tap_max)``.
    info : dict
        Every automatic choice and its reason (JSON-ready).
    spec : ControlConfigSpec
        The parsed content, defaults filled in.
    runs_raw : Any
        The ``runs`` section as read (``"auto"`` by default), for the scenarios layer.
    path, sha256 : str or None
        The file and the SHA-256 of its bytes (None for a mapping).
    oltcs : tuple of OLTCChoice
        Every OLTC, one per substation with a usable tap changer (the first is ``oltc``).
    """

    setup: ControlSetup
    net: Any = field(repr=False)
    oltc: str | None
    busbar: str | None
    tap_range: tuple[int, int] | None
    info: dict[str, Any]
    spec: ControlConfigSpec
    runs_raw: Any = "auto"
    path: str | None = None
    sha256: str | None = None
    oltcs: tuple[OLTCChoice, ...] = ()

    @property
    def label(self) -> str:
        """How messages name the configuration."""
        return self.path or "<config>"

    def content(self) -> dict[str, Any]:
        """The parsed content (defaults included) as JSON-ready data."""
        return self.spec.model_dump(mode="json")


# ----------------------------------------------------------------------------- YAML
def parse_yaml(text: str, label: str) -> Any:
    """Parse YAML text safely; :class:`ConfigError` naming ``label`` if malformed."""
    return _parse_yaml(text, label, ConfigError.for_file)

# ----------------------------------------------------------------------------- messages
_UNION_TAGS = {"literal['auto']", "list[str]", "str", "none"}


def _strip(loc: Sequence[Any]) -> list[Any]:
    """Drop the union-member tags (``auto`` or a list of names) from an error location."""
    return [c for c in loc if not (isinstance(c, str) and (
        c.lower() in _UNION_TAGS or c.startswith(("function-after", "literal[", "list["))))]


def _error_message(err: Mapping[str, Any]) -> tuple[str, str]:
    """(field, message) of one pydantic error, union-member tags dropped from the location."""
    loc = _strip(err["loc"])
    if err["type"] in ("too_short", "too_long") and loc[-1:] == ["band_pu"]:
        return field_path(loc), ("must be a list of two voltages [v_min, v_max] (p.u.), got "
                                 f"{short(err.get('input'))}")
    return pydantic_problem(err, strip=_strip, passthrough=("horizons", "band", "pf"))


def _error_messages(errors: Sequence[Mapping[str, Any]]) -> list[tuple[str, str]]:
    """(field, message) pairs of a validation error, one per field: of the branches of a union
    (``auto`` or a list) only the one that matches the input's kind is reported."""
    by_field: dict[str, list[tuple[Mapping[str, Any], str]]] = {}
    for e in errors:
        fld, msg = _error_message(e)
        by_field.setdefault(fld, []).append((e, msg))
    out = []
    for fld, items in by_field.items():
        if len(items) > 1 and any(e["type"] == "literal_error" for e, _ in items):
            inp = next(e.get("input") for e, _ in items if e["type"] == "literal_error")
            rest = [(e, m) for e, m in items if e["type"] not in ("literal_error",
                                                                   "list_type")]
            if isinstance(inp, list) and rest:
                items = rest
            else:
                items = [(items[0][0], f"must be 'auto' or a list of names, got {short(inp)}")]
        out.append((fld, items[0][1]))
    # item errors of a list ("manipulated_dgs[1]") make the list's own union error redundant
    return [(f, m) for f, m in out if not any(g.startswith(f + "[") for g, _ in out)] or out


def _raise(label: str, problems: list[tuple[str, str]]) -> NoReturn:
    raise_problems(ConfigError, label, problems)


# ----------------------------------------------------------------------------- net reading
def _fill_ratings(net: pp.pandapowerNet, power_factor: float, label: str) -> list[str]:
    """:func:`mvmpc.network.sources.fill_ratings` (sgens without ``sn_mva`` rated)."""
    return fill_ratings(net, power_factor, label)


def read_net_source(spec: str | os.PathLike[str], *,
                    rating_power_factor: float = DEFAULT_RATING_PF) -> NetSource:
    """Read, prepare and validate the net a ``--net`` argument names.

    Parameters
    ----------
    spec : str or os.PathLike
        ``FILE.json``, ``simbench:CODE`` or ``pandapower:NAME`` with optional ``@CASE`` and
        ``:subK`` (:mod:`mvmpc.network.sources`).
    rating_power_factor : float
        An sgen with a missing (NaN) ``sn_mva`` gets ``|p_mw| * scaling / rating_power_factor``
        (MVA).

    Returns
    -------
    NetSource
        The prepared net, the preparation steps and the DGs whose rating was derived.

    Raises
    ------
    NetworkFileError
        One line naming the net, the cause and what to try.
    """
    return load_source(spec, rating_power_factor=rating_power_factor)


def read_net(path: str | os.PathLike[str], *, rating_power_factor: float = DEFAULT_RATING_PF,
             ) -> tuple[pp.pandapowerNet, list[str]]:
    """:func:`read_net_source` as ``(net, filled)``: the prepared net and the DGs rated.

    Parameters
    ----------
    path : str or path-like
        The network file (or ``--net`` argument).
    rating_power_factor : float, default :data:`DEFAULT_RATING_PF`
        An sgen with a missing ``sn_mva`` is rated ``|p_mw| * scaling / rating_power_factor`` (MVA).

    Raises
    ------
    NetworkFileError
        As :func:`read_net_source`.
    """
    src = read_net_source(path, rating_power_factor=rating_power_factor)
    return src.net, list(src.filled_ratings)


def _tap_problem(net: pp.pandapowerNet, idx: int) -> str | None:
    """Why transformer ``idx`` cannot be the OLTC, None if it can."""
    t = net.trafo.loc[idx]

    def num(col: str) -> float:
        try:
            return float(t[col]) if col in t.index else math.nan
        except (TypeError, ValueError):
            return math.nan

    lo, hi, pos, step = num("tap_min"), num("tap_max"), num("tap_pos"), num("tap_step_percent")
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        if oltc_busbar(net, idx) != int(t["lv_bus"]):  # the HV leg of a star equivalent
            return ("has no tap changer: it is the HV winding of a three-winding transformer "
                    "whose tap changer, if any, is on another winding, and only an HV-side one "
                    "can be the OLTC")
        return "has no tap changer (tap_min < tap_max needed)"
    if not (math.isfinite(pos) and lo <= pos <= hi):
        return f"tap_pos {t.get('tap_pos')!r} is not in [{lo:g}, {hi:g}]"
    if not (math.isfinite(step) and step > 0):
        return "tap_step_percent must be > 0"
    if str(t.get("tap_side")) != "hv":
        return ("the tap changer must sit on the HV winding (tap_side 'hv'): mvmpc's convention "
                "is that a higher tap position lowers the MV voltage")
    if not all(float(x).is_integer() for x in (lo, hi, pos)):
        return "tap_min, tap_max and tap_pos must be integers"
    return None


# ----------------------------------------------------------------------------- automatic DGs
def auto_manipulated_dgs(net: pp.pandapowerNet, dgs: Sequence[str],
                         rating: Mapping[str, float]) -> tuple[list[str], str]:
    """The rule behind ``manipulated_dgs: auto``: the DGs the MPC sets, and why.

    The one place the automatic choice is made (:func:`auto_dg_roles`, the rule in
    :mod:`mvmpc.network.dg_choice`): by voltage sensitivity and rating, at most
    :data:`~mvmpc.network.dg_choice.MAX_CHOSEN`.

    Parameters
    ----------
    net : pandapowerNet
        The network.
    dgs : sequence of str
        The candidate DGs.
    rating : mapping of str to float
        Each DG's rating (MVA).

    Returns
    -------
    manipulated, reason : list of str, str
        In ``dgs`` order; the reason is recorded in ``compare.json`` (``network.auto``).
    """
    roles = auto_dg_roles(net, dgs, rating, measured_auto=False)
    return roles.manipulated, roles.manipulated_reason


# ----------------------------------------------------------------------------- entry points
def control_config_from_mapping(data: Any, net: pp.pandapowerNet, *, label: str = "<config>",
                                net_label: str = "<net>", path: str | None = None,
                                sha256: str | None = None,
                                filled_ratings: Sequence[str] = (),
                                source: Mapping[str, Any] | None = None) -> UserConfig:
    """Validate already-parsed configuration content against ``net`` and prepare the net.

    Parameters
    ----------
    data : Any
        The content (normally a mapping read from YAML; None = an empty file = every default).
    net : pandapowerNet
        The user's net (already validated, e.g. by :func:`read_net`); not modified.
    label, net_label : str
        How messages name the configuration and the net.
    path, sha256 : str, optional
        Stored in the result.
    filled_ratings : sequence of str
        DGs whose rating :func:`read_net` derived (recorded in ``info``).
    source : mapping, optional
        :meth:`~mvmpc.network.sources.NetSource.record` of the net (recorded in ``info`` as
        ``source`` and ``preparation``).

    Raises
    ------
    ConfigError
    """
    if data is None:
        data = {}
    spec = validate_mapping(ControlConfigSpec, data, error=ConfigError, label=label,
                            what="configuration", problems=_error_messages)
    if spec.cross_field_problems():
        _raise(label, spec.cross_field_problems())

    net = copy_net(net)
    filled = list(filled_ratings)
    try:
        filled += _fill_ratings(net, spec.dg_rating.power_factor, net_label)
    except NetworkFileError as exc:
        _raise(label, [("dg_rating.power_factor", str(exc))])
    # the operating point first: every choice below (and the reported ratings) sees it
    _scale_operating_point(net, spec.operating_point, label, net_label)
    sg_on = net.sgen[net.sgen.in_service.astype(bool)] if "in_service" in net.sgen else net.sgen
    if len(sg_on) == 0:
        _raise(label, [("manipulated_dgs", f"the net {net_label} has no in-service sgen (DG) "
                                           "to manipulate")])
    if not mv_buses(net) - {int(b) for b in net.ext_grid.bus}:
        levels = net.bus.vn_kv.astype(float).value_counts().sort_index(ascending=False)
        _raise(label, [("(net)", f"the net {net_label} has no MV bus (nominal voltage in "
                                 f"({MV_KV_RANGE[0]:g}, {MV_KV_RANGE[1]:g}] kV) but its "
                                 f"external-grid bus: mvmpc controls MV voltages, and this net's "
                                 f"buses are " + ", ".join(f"{n} at {kv:g} kV"
                                                           for kv, n in levels.items()))])
    bus_name = {int(i): str(n) for i, n in net.bus.name.items()}
    name_to_bus = {v: k for k, v in bus_name.items()}
    dgs = [str(n) for n in sg_on.name]
    rating = dict(zip(dgs, sg_on.sn_mva.astype(float), strict=True))
    dg_bus = dict(zip(dgs, (bus_name[int(b)] for b in sg_on.bus), strict=True))
    slack = {int(b) for b in net.ext_grid.bus}
    probs: list[tuple[str, str]] = []
    info: dict[str, Any] = {}
    if source is not None:
        info["source"] = {k: v for k, v in source.items() if k != "preparation"}
        info["preparation"] = list(source.get("preparation", []))
    info |= {"filled_ratings": {d: rating[d] for d in filled if d in rating},
                            "rating_rule": f"sn_mva = |p_mw| * scaling / "
                                           f"{spec.dg_rating.power_factor:g}"}

    # elements the plant cannot model at the slack bus
    for table in ("sgen", "load"):
        df = net[table]
        at_slack = df[df.bus.astype(int).isin(slack)]
        if len(at_slack):
            probs.append(("(net)", f"{net_label}: {table} {str(at_slack.name.iloc[0])!r} sits at "
                                   f"the external-grid bus; the plant does not model loads or "
                                   f"DGs at the slack"))

    # manipulated DGs and measured disturbances (the automatic rule: auto_dg_roles)
    manip, meas = _dg_roles(spec, net, dgs, rating, probs, info)
    n_other = len([d for d in dgs if d not in set(manip)])
    info["other_dgs"] = (
        f"{spec.other_dgs}: the {n_other} DGs not manipulated "
        + ("stay at unity power factor in every strategy" if spec.other_dgs == "unity" else
           f"follow the local law {spec.other_dgs} in every strategy"))
    # controlled buses
    ctrl = _controlled_buses(spec, net, bus_name, name_to_bus, slack,
                             {dg_bus[d] for d in manip + meas if d in dg_bus}, probs, info)

    # OLTCs: one per substation with a usable tap changer
    oltc_idxs = _chosen_oltcs(spec, net, probs, info)
    if probs:
        _raise(label, probs)

    # the setup
    hz = spec.horizons
    try:
        setup = ControlSetup(
            controlled_nodes=tuple(ctrl), manipulated_dgs=tuple(manip),
            measured_disturbance_dgs=tuple(meas), sampling_time_s=hz.sampling_time_s,
            impulse_response_length=hz.impulse_response_length,
            prediction_horizon=hz.prediction_horizon, control_horizon=hz.control_horizon,
            v_min_pu=spec.band_pu[0], v_max_pu=spec.band_pu[1], pf_min=spec.pf_min,
            pf_max=spec.pf_max)
    except ValueError as exc:  # cross-field rules of ControlSetup not covered above
        _raise(label, [("(top level)", str(exc))])

    # the prepared net: one OLTC under the name the plant looks for; several flagged
    choices = _prepare_oltcs(net, sorted(oltc_idxs), bus_name)
    first = choices[0] if choices else None
    info["busbar"] = None if first is None else first.busbar
    info["oltcs"] = [{"name": c.name, "transformer": c.transformer, "busbar": c.busbar,
                      "tap_range": list(c.tap_range), "buses_supplied": len(c.buses),
                      "controlled_buses": [b for b in ctrl if b in set(c.buses)]}
                     for c in choices]
    return UserConfig(setup=setup, net=net, oltc=None if first is None else first.transformer,
                      busbar=None if first is None else first.busbar,
                      tap_range=None if first is None else first.tap_range, info=info,
                      spec=spec, runs_raw=spec.runs, path=path, sha256=sha256,
                      oltcs=tuple(choices))

def _scale_operating_point(net: pp.pandapowerNet, op: OperatingPoint, label: str,
                           net_label: str) -> None:
    """Scale ``net``'s loads and DGs (in place) to the configured operating point; ConfigError
    naming the field if the DGs vanish or the scaled net has no power flow."""
    if op.loads != 1.0:
        net.load["p_mw"] = net.load.p_mw.astype(float) * op.loads
        net.load["q_mvar"] = net.load.q_mvar.astype(float) * op.loads
    if op.dgs != 1.0:
        for c in ("p_mw", "q_mvar", "sn_mva"):
            net.sgen[c] = net.sgen[c].astype(float) * op.dgs
    if op.dgs == 0.0:
        _raise(label, [("operating_point.dgs", "must be > 0: a DG with zero rating cannot be "
                                               "modelled")])
    if op.loads != 1.0 or op.dgs != 1.0:
        try:
            check_initial_power_flow(net, f"{net_label} at the operating point", (
                "make the operating_point factors smaller"))
        except NetworkFileError as exc:
            _raise(label, [("operating_point", str(exc))])


def _dg_roles(spec: ControlConfigSpec, net: pp.pandapowerNet, dgs: list[str],
              rating: dict[str, float], probs: list[tuple[str, str]], info: dict[str, Any],
              ) -> tuple[list[str], list[str]]:
    """The manipulated DGs and the measured disturbances, given (checked: problems into
    ``probs``) or chosen by :func:`auto_dg_roles` (the reasons into ``info``)."""
    roles: DGRoles | None = None
    if spec.manipulated_dgs == "auto":
        roles = auto_dg_roles(net, dgs, rating,
                              measured_auto=spec.measured_disturbance_dgs == "auto")
        manip = roles.manipulated
        info["manipulated_dgs"] = roles.manipulated_reason
    else:
        manip = list(spec.manipulated_dgs)
        for i, d in enumerate(manip):
            if d not in rating:
                probs.append((f"manipulated_dgs[{i}]", f"unknown DG {d!r}; DGs (in service): "
                                                       f"{name_list(dgs)}"))
    if spec.measured_disturbance_dgs == "auto":
        if roles is None:
            roles = auto_dg_roles(net, dgs, rating,
                                  manipulated=[d for d in manip if d in rating])
        meas = list(roles.measured or [])
        info["measured_disturbance_dgs"] = roles.measured_reason
    else:
        meas = list(spec.measured_disturbance_dgs)
        for i, d in enumerate(meas):
            if d not in rating:
                probs.append((f"measured_disturbance_dgs[{i}]",
                              f"unknown DG {d!r}; DGs (in service): {name_list(dgs)}"))
            elif d in manip:
                probs.append((f"measured_disturbance_dgs[{i}]",
                              f"DG {d!r} is also manipulated; a DG is either manipulated or a "
                              f"measured disturbance"))

    if roles is not None:
        info["dg_choice"] = roles.reasons
    return manip, meas


def _controlled_buses(spec: ControlConfigSpec, net: pp.pandapowerNet, bus_name: dict[int, str],
                      name_to_bus: dict[str, int], slack: set[int], dg_buses: set[str],
                      probs: list[tuple[str, str]], info: dict[str, Any]) -> list[str]:
    """The controlled buses: given (checked) or, ``auto``, the DG buses ``dg_buses`` and the
    feeder ends (leaf buses of the MV graph), never the slack."""
    ends = [bus_name[b] for b in feeder_ends(net)]
    if spec.controlled_buses == "auto":
        dg_b = set(dg_buses)
        ctrl = [bus_name[b] for b in sorted(bus_name) if bus_name[b] in dg_b | set(ends)
                and b not in slack]
        info["controlled_buses"] = (f"auto: the DG buses and the feeder ends (leaf buses of the "
                                    f"MV graph: {', '.join(ends) or 'none'}): {', '.join(ctrl)}")
    else:
        ctrl = list(spec.controlled_buses)
        for i, b in enumerate(ctrl):
            if b not in name_to_bus:
                probs.append((f"controlled_buses[{i}]",
                              f"unknown bus {b!r}; buses: {name_list(list(name_to_bus))}"))
            elif name_to_bus[b] in slack:
                probs.append((f"controlled_buses[{i}]",
                              f"bus {b!r} is the external-grid (slack) bus: its voltage is fixed"))
    info["feeder_ends"] = ends
    return ctrl


def _chosen_oltcs(spec: ControlConfigSpec, net: pp.pandapowerNet,
                  probs: list[tuple[str, str]], info: dict[str, Any]) -> list[int]:
    """The transformers whose taps are controlled (one per substation), by index: given
    (checked) or, ``auto``, every usable tap changer fed from a slack bus."""
    oltc_idxs: list[int] = []
    cands = oltc_candidates(net)
    names = [str(n) for n in net.trafo.name]

    def tname(i: int) -> str:
        return repr(str(net.trafo.at[i, "name"]))

    if spec.oltc == "auto":
        usable = [i for i in cands if _tap_problem(net, i) is None]
        parts = supplied_buses(net, usable)
        clash = [(a, b) for k, a in enumerate(usable) for b in usable[k + 1:]
                 if parts[a] & parts[b]]
        if clash:
            a, b = clash[0]
            probs.append(("oltc", f"transformers {tname(a)} and {tname(b)} with tap changers "
                                  "feed the same MV part from the slack (tapping one against "
                                  "the other drives a circulating current); name the one to "
                                  "control, or write oltc: null"))
        else:
            oltc_idxs = usable
        fixed = [i for i in cands if i not in usable]
        if usable:
            why = ("auto: " + ", ".join(tname(i) for i in usable)
                   + (", the HV/MV transformer fed from the slack bus with a tap changer"
                      if len(usable) == 1 else
                      f": the {len(usable)} HV/MV transformers fed from the slack buses with a "
                      "tap changer, one OLTC per substation"))
            if fixed:
                why += "; tap fixed at " + "; ".join(f"{tname(i)} ({_tap_problem(net, i)})"
                                                     for i in fixed)
        else:
            reasons = "; ".join(f"{tname(i)} {_tap_problem(net, i)}"
                                for i in cands) or "no transformer is fed from the slack bus"
            why = f"auto: no usable tap changer ({reasons}): tap fixed"
        info["oltc"] = why
    elif spec.oltc is not None:
        given = [spec.oltc] if isinstance(spec.oltc, str) else list(spec.oltc)
        for k, want in enumerate(given):
            fld = "oltc" if isinstance(spec.oltc, str) else f"oltc[{k}]"
            hit = [i for i in net.trafo.index if str(net.trafo.at[i, "name"]) == want]
            if len(hit) != 1:
                probs.append((fld, f"transformer {want!r} not found (or not unique); "
                                   f"transformers: {name_list(names) or 'none'}"))
                continue
            why = _tap_problem(net, int(hit[0]))
            if why is not None:
                probs.append((fld, f"transformer {want!r} {why}"))
            else:
                oltc_idxs.append(int(hit[0]))
        parts = supplied_buses(net, oltc_idxs)
        for k, a in enumerate(oltc_idxs):
            for b in oltc_idxs[k + 1:]:
                if parts[a] & parts[b]:
                    probs.append(("oltc", f"transformers {tname(a)} and {tname(b)} feed the "
                                          "same MV part: name one OLTC per substation"))
        info["oltc"] = f"given: {', '.join(given)}"
    else:
        info["oltc"] = "none (oltc: null): tap fixed"
    return oltc_idxs


def _prepare_oltcs(net: pp.pandapowerNet, oltc_idxs: list[int], bus_name: dict[int, str],
                   ) -> list[OLTCChoice]:
    """Name the controlled OLTC (one: the name the plant looks for; several: flagged) in
    ``net`` (in place) and describe each: its busbar, tap range and the buses it supplies."""
    for i in net.trafo.index:
        if str(net.trafo.at[i, "name"]) == OLTC_NAME and i not in oltc_idxs:
            net.trafo.at[i, "name"] = f"{OLTC_NAME} (fixed tap, index {i})"
    parts = supplied_buses(net, oltc_idxs)
    choices: list[OLTCChoice] = []
    for i in oltc_idxs:
        original = str(net.trafo.at[i, "name"])
        if len(oltc_idxs) == 1:
            net.trafo.at[i, "name"] = OLTC_NAME
        if "tap_changer_type" in net.trafo and not isinstance(
                net.trafo.at[i, "tap_changer_type"], str):
            net.trafo.at[i, "tap_changer_type"] = "Ratio"
        choices.append(OLTCChoice(
            name=str(net.trafo.at[i, "name"]), transformer=original,
            busbar=bus_name[oltc_busbar(net, i)],
            tap_range=(int(net.trafo.at[i, "tap_min"]), int(net.trafo.at[i, "tap_max"])),
            buses=tuple(bus_name[b] for b in sorted(parts[i]))))
    if len(oltc_idxs) > 1:
        net.trafo[OLTC_FLAG] = [int(i) in oltc_idxs for i in net.trafo.index]
    return choices


def load_control_config(path: str | os.PathLike[str] | None,
                        net: pp.pandapowerNet | str | os.PathLike) -> UserConfig:
    """Read a control configuration file and apply it to a net.

    Parameters
    ----------
    path : str or os.PathLike or None
        The YAML file (``docs/networks.md``); None: every field automatic (as an empty file).
    net : pandapowerNet or str
        The net, or a ``--net`` argument (a file or a source, read with
        :func:`read_net_source` and the file's ``dg_rating`` rule).

    Returns
    -------
    UserConfig

    Raises
    ------
    ConfigError
        Unreadable file, malformed YAML, an unknown, mistyped, NaN or out-of-range field, an empty
        list, or a name the net does not have; the message names the file and the field.
    NetworkFileError
        If ``net`` is a file that cannot be used.
    """
    if path is None:
        label, data, sha, cfg_path = "(automatic configuration)", {}, None, None
    else:
        label = str(path)
        data, raw = read_yaml_file(path, "configuration file", ConfigError.for_file)
        sha, cfg_path = hashlib.sha256(raw).hexdigest(), str(Path(path))
    filled: list[str] = []
    record = None
    if isinstance(net, str | os.PathLike):
        pf = DEFAULT_RATING_PF
        if isinstance(data, Mapping) and isinstance(data.get("dg_rating"), Mapping):
            cand = data["dg_rating"].get("power_factor", pf)
            if isinstance(cand, float | int) and not isinstance(cand, bool) and 0 < cand <= 1:
                pf = float(cand)
        net_label = str(net)
        src = read_net_source(net, rating_power_factor=pf)
        net, filled, record = src.net, list(src.filled_ratings), src.record()
    else:
        net_label = str(getattr(net, "name", "") or "<net>")
    return control_config_from_mapping(
        data, net, label=label, net_label=net_label, path=cfg_path, sha256=sha,
        filled_ratings=filled, source=record)
