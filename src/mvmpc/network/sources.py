"""Network sources: what a user's ``--net`` argument names, read and prepared in one place.

Syntax (``docs/networks.md``, "Network sources")::

    FILE.json                 a pandapower JSON net (pandapower.to_json)
    simbench:CODE             a SimBench MV grid, e.g. simbench:1-MV-rural--0-sw, or one with
                              its LV grids, e.g. simbench:1-MVLV-rural-1.108-0-sw (the simbench
                              package ships its data: no download)
    pandapower:NAME           a net of pandapower.networks: mv_oberrhein (scenario 'load'),
                              mv_oberrhein_generation (scenario 'generation'), cigre_mv
                              (create_cigre_network_mv(with_der="pv_wind")), or any other
                              network builder of pandapower.networks that needs no argument,
                              called without one, its net judged like a file's

    any of them + @CASE       apply a study case of net.loadcases (SimBench: hL, n1, hW, hPV,
                              lW, lPV)
               + :subK        keep the K-th external grid (substation, 0-based) and the part of
                              the net it supplies

e.g. ``simbench:1-MV-rural--0-sw@lW`` or ``pandapower:mv_oberrhein:sub0``. A name that is an
existing file is always that file.

:func:`load_source` reads the net, prepares it (:func:`mvmpc.network.prepare.prepare_net`: every
quirk of a net as shipped, with its reason), rates the sgens that lack ``sn_mva``, validates it
(:func:`mvmpc.network.io.validate_net`), checks that it is connected to its slack and that the
power flow converges at its operating point. Every problem raises
:class:`~mvmpc.network.io.NetworkFileError`, one line naming the net, the cause and what to try.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mvmpc.network.arrays import NetworkModelError, network_arrays
from mvmpc.network.io import (
    NetworkFileError,
    check_bus_references,
    check_switches,
    read_json_net,
    validate_net,
)
from mvmpc.network.net_copy import copy_net
from mvmpc.network.powerflow import solve_power_flow
from mvmpc.network.preparation_record import PreparationStep
from mvmpc.network.prepare import check_connected, prepare_net

__all__ = [
    "DEFAULT_RATING_PF",
    "PANDAPOWER_NETS",
    "NetSource",
    "NetSpec",
    "check_initial_power_flow",
    "fill_ratings",
    "load_source",
    "parse_net_spec",
    "simbench_codes",
    "simbench_mv_codes",
]

DEFAULT_RATING_PF = 0.9
"""An sgen without ``sn_mva`` is rated ``|P| / 0.9`` (``dg_rating.power_factor``'s default).

0.9 is the rated power factor usual for DG converters and small synchronous units (the paper's
benchmark uses the same, ``assumptions.toml [dgs]``): at full active power the DG can still run at
pf 0.9."""

PANDAPOWER_NETS: dict[str, str] = {
    "mv_oberrhein": "pandapower.networks.mv_oberrhein() (scenario 'load'; two substations)",
    "mv_oberrhein_generation": "pandapower.networks.mv_oberrhein(scenario='generation')",
    "cigre_mv": "pandapower.networks.create_cigre_network_mv(with_der='pv_wind')",
}
"""The built-in nets ``pandapower:NAME`` names, with how each is made; any other name is the
function of ``pandapower.networks`` of that name, called without arguments."""

_SUB = re.compile(r"^(?P<base>.+?):sub(?P<k>\d+)$")
_CASE = re.compile(r"^(?P<base>.+?)@(?P<case>[A-Za-z0-9_.-]+)$")
_PREFIX = re.compile(r"^(?P<kind>[A-Za-z][A-Za-z0-9_]+):(?P<name>.*)$")
_KINDS = ("simbench", "pandapower")


@dataclass(frozen=True)
class NetSpec:
    """A parsed ``--net`` argument.

    Attributes
    ----------
    text : str
        As given.
    kind : {"file", "simbench", "pandapower"}
    name : str
        The file path, the SimBench code or the pandapower net's name.
    case : str or None
        Study case (``@CASE``).
    substation : int or None
        External grid to keep (``:subK``).
    """

    text: str
    kind: str
    name: str
    case: str | None = None
    substation: int | None = None

    @property
    def base(self) -> str:
        """The source without its ``:subK`` part (for advice)."""
        return self.text if self.substation is None else self.text[: self.text.rindex(":sub")]


def parse_net_spec(text: str | os.PathLike[str]) -> NetSpec:
    """Parse a ``--net`` argument (syntax: module docstring).

    Parameters
    ----------
    text : str or path-like
        The ``--net`` argument.

    Raises
    ------
    NetworkFileError
        An empty argument or an unknown ``kind:`` prefix.
    """
    s = str(text)
    if not s.strip():
        raise NetworkFileError("--net: empty; give FILE.json, simbench:CODE or pandapower:NAME",
                               path=s)
    if Path(s).is_file():
        return NetSpec(s, "file", s)
    rest, sub, case = s, None, None
    m = _SUB.match(rest)
    if m:
        rest, sub = m["base"], int(m["k"])
    m = _CASE.match(rest)
    if m and not Path(rest).is_file():
        rest, case = m["base"], m["case"]
    m = _PREFIX.match(rest)
    if m and not Path(rest).exists():
        kind = m["kind"].lower()
        if kind not in _KINDS:
            raise NetworkFileError(
                f"{s}: unknown network source {m['kind']!r}; give FILE.json, simbench:CODE or "
                f"pandapower:NAME (docs/networks.md)", path=s)
        return NetSpec(s, kind, m["name"], case, sub)
    return NetSpec(s, "file", rest, case, sub)


def simbench_mv_codes() -> list[str]:
    """The SimBench codes of the pure MV grids (``1-MV-...``, 24 in simbench 1.6)."""
    import simbench

    return [c for c in simbench.collect_all_simbench_codes() if c.startswith("1-MV-")]


def simbench_codes() -> list[str]:
    """The SimBench codes ``--net simbench:CODE`` takes: the 24 pure MV grids and the 96 MV grids
    with their LV grids (``1-MVLV-...``: one LV grid, or ``all`` of them), in the package's order.
    The HV, EHV and LV-only grids are not MV networks under one HV/MV substation."""
    import simbench

    return [c for c in simbench.collect_all_simbench_codes()
            if c.startswith(("1-MV-", "1-MVLV-"))]


def _simbench_net(spec: NetSpec) -> Any:
    try:
        import simbench
    except ImportError:  # a declared dependency; a broken install still gets a sentence
        raise NetworkFileError(f"{spec.text}: the simbench package is not installed "
                               "(pip install simbench)", path=spec.text) from None
    codes = simbench_codes()
    if spec.name not in codes:
        other = spec.name in simbench.collect_all_simbench_codes()
        why = ("is a SimBench code but not an MV grid (HV, EHV and LV-only grids are not run)"
               if other else "unknown SimBench MV code")
        raise NetworkFileError(
            f"{spec.text}: {why}; the MV grids are 1-MV-{{rural,semiurb,urban,comm}}--{{0,1,2}}-"
            f"{{sw,no_sw}}, e.g. simbench:1-MV-rural--0-sw, and the same with their LV grids, "
            f"1-MVLV-..., e.g. simbench:1-MVLV-rural-1.108-0-sw (list them: python -c \"import "
            f"mvmpc.network.sources as s; print(s.simbench_codes())\")", path=spec.text)
    return copy_net(_shipped_simbench_net(spec.name))


@functools.lru_cache(maxsize=4)
def _shipped_simbench_net(code: str) -> Any:
    """The simbench package's net ``code`` as shipped, read once per process (parsing its CSV
    data set takes 5-10 s; a deep copy of the result 15 ms): callers get copies, so the cached
    net is never changed, like the benchmark net's cache."""
    import warnings

    import simbench

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simbench.get_simbench_net(code)


def _pandapower_net(spec: NetSpec) -> Any:
    if spec.name not in PANDAPOWER_NETS:
        _check_builder(spec)  # the one-line error for a name that builds no net
    return copy_net(_shipped_pandapower_net(spec.name))


def _check_builder(spec: NetSpec) -> None:
    """Check that ``pandapower:NAME`` names a network builder of ``pandapower.networks`` that
    needs no argument (:func:`_shipped_pandapower_net` calls it); :class:`NetworkFileError`
    otherwise."""
    import inspect

    import pandapower.networks as pn

    hint = (f"choose one of {', '.join('pandapower:' + k for k in PANDAPOWER_NETS)} or any "
            f"network builder of pandapower.networks that needs no argument (such as case9), "
            f"or save any net with pandapower.to_json and pass the file")
    fn = getattr(pn, spec.name, None) if not spec.name.startswith("_") else None
    # a builder is defined in pandapower.networks; the package also re-exports pandapower's
    # create_* functions, runpp and json helpers, which build no network
    if not (inspect.isfunction(fn) and fn.__module__.startswith("pandapower.networks")):
        raise NetworkFileError(f"{spec.text}: unknown pandapower net {spec.name!r}; {hint}",
                               path=spec.text)
    needs = [p.name for p in inspect.signature(fn).parameters.values()
             if p.default is inspect.Parameter.empty
             and p.kind not in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)]
    if needs:
        raise NetworkFileError(
            f"{spec.text}: pandapower.networks.{spec.name} needs the argument(s) "
            f"{', '.join(needs)}; build the net in Python, save it with pandapower.to_json and "
            f"pass the file", path=spec.text)


@functools.lru_cache(maxsize=8)
def _shipped_pandapower_net(name: str) -> Any:
    """pandapower's net ``name`` (:data:`PANDAPOWER_NETS`, or the function of
    ``pandapower.networks`` of that name called without arguments), built once per process
    (reading mv_oberrhein's JSON file takes 0.7 s; a deep copy 11 ms): callers get copies, as
    from :func:`_shipped_simbench_net`."""
    import warnings

    import pandapower as pp
    import pandapower.networks as pn

    with warnings.catch_warnings():  # pandapower's own builders run a power flow on old data
        warnings.simplefilter("ignore")
        if name == "cigre_mv":
            return pn.create_cigre_network_mv(with_der="pv_wind")
        if name in ("mv_oberrhein", "mv_oberrhein_generation"):
            return _mv_oberrhein("load" if name == "mv_oberrhein" else "generation")
        net = getattr(pn, name)()
    if not isinstance(net, pp.pandapowerNet):
        raise NetworkFileError(f"pandapower:{name}: pandapower.networks.{name}() returned "
                               f"{type(net).__name__}, not a pandapower net",
                               path=f"pandapower:{name}")
    return net


def _mv_oberrhein(scenario: str) -> Any:
    """``pandapower.networks.mv_oberrhein(scenario)`` without the builder's closing
    ``runpp``: the same file and the same table edits (cos φ 0.98 loads, unity sgens, the
    scenario's scalings and HV/MV taps), no power-flow results. That power flow only fills
    ``res_*`` tables, which preparation drops, and runs pandapower's numba JIT (about 4 s per
    process). Tested against the builder's net (``tests/network/test_sources.py``)."""
    import os

    import numpy as np
    import pandapower as pp

    net = pp.from_json(os.path.join(pp.pp_dir, "networks", "mv_oberrhein.json"))
    net.load["q_mvar"] = np.tan(np.arccos(0.98)) * net.load.p_mw
    net.sgen["q_mvar"] = np.tan(np.arccos(1.0)) * net.sgen.p_mw
    hv = net.trafo[net.trafo.sn_mva > 1].index
    net.trafo["tap_pos"] = net.trafo["tap_pos"].astype("float64")
    load, sgen, taps = (0.6, 0.0, [-2, -3]) if scenario == "load" else (0.1, 0.8, [0, 0])
    net.load["scaling"] = load
    net.sgen["scaling"] = sgen
    net.trafo.loc[hv, "tap_pos"] = taps
    net.name = "MV Oberrhein"
    return net


# ----------------------------------------------------------------------------- ratings
def fill_ratings(net: Any, power_factor: float, label: str) -> list[str]:
    """Give every sgen without a usable ``sn_mva`` the rating ``|P| * scaling / power_factor``.

    Parameters
    ----------
    net : pandapowerNet
        Modified in place.
    power_factor : float
        The rated power factor, in (0, 1].
    label : str
        How messages name the net.

    Returns
    -------
    list of str
        Names of the DGs that got a rating.

    Raises
    ------
    NetworkFileError
        For a DG at P = 0 without a rating (nothing to scale a rating from).
    """
    sg = net.sgen
    if "sn_mva" not in sg:
        sg["sn_mva"] = np.nan
    filled = []
    for idx in sg.index:
        raw = sg.at[idx, "sn_mva"]
        try:
            sn = float(raw)
        except (TypeError, ValueError):
            continue  # not a number: validate_net names it
        if math.isfinite(sn) or isinstance(raw, bool | np.bool_):
            continue
        try:
            p = abs(float(sg.at[idx, "p_mw"])) * float(sg.at[idx, "scaling"]
                                                       if "scaling" in sg else 1.0)
        except (TypeError, ValueError):
            continue
        name = sg.at[idx, "name"]
        if not math.isfinite(p) or p <= 0.0:
            raise NetworkFileError(
                f"{label}: sgen {name!r} (index {idx}): sn_mva: missing, and it cannot be "
                f"derived from p_mw = {sg.at[idx, 'p_mw']!r} (the rule sn_mva = |p_mw| / "
                f"{power_factor:g} needs p_mw != 0); give the DG a rating in MVA",
                path=label, element=f"sgen {name!r} (index {idx})", field="sn_mva")
        sg.at[idx, "sn_mva"] = p / power_factor
        filled.append(str(name))
    return filled


# ----------------------------------------------------------------------------- checks
def check_initial_power_flow(net: Any, label: str, what_to_try: str | None = None) -> None:
    """The plant's power flow at the net's operating point must converge; else one line.

    Parameters
    ----------
    net : pandapowerNet
        Validated.
    label : str
        How the message names the net.
    what_to_try : str, optional
        Advice replacing the default.

    Raises
    ------
    NetworkFileError
        The plant cannot represent the net (an unsupported element), or the power flow (the
        plant's own fixed-point iteration, sgens as PQ injections) does not converge.
    """
    try:
        arrays = network_arrays(net)
    except NetworkModelError as exc:
        raise NetworkFileError(f"{label}: the plant cannot model this net: {exc}",
                               path=label) from None
    res = solve_power_flow(arrays, tol=1e-10, max_iter=200)
    vm = res.vm_pu
    if not res.converged or not np.all(np.isfinite(vm)) or float(vm.min()) < 0.5:
        state = (f"largest voltage update {res.error:.1e} p.u. after {res.iterations} iterations"
                 if not res.converged else f"it settles at {float(vm.min()):.2f} p.u.")
        advice = what_to_try or ("the loads or the generation exceed what the lines and "
                                 "transformers can carry; try a study case (@CASE), smaller "
                                 "operating_point factors in the configuration, or check the "
                                 "line and transformer data")
        raise NetworkFileError(f"{label}: the power flow does not converge at the net's "
                               f"operating point ({state}): {advice}", path=label)


# ----------------------------------------------------------------------------- loading
@dataclass(frozen=True)
class NetSource:
    """A ``--net`` argument read, prepared and validated.

    Attributes
    ----------
    spec : NetSpec
    net : pandapowerNet
        Prepared and validated (ratings filled).
    raw : pandapowerNet
        As the source gave it (before preparation; SimBench profiles are read from it).
    steps : tuple of PreparationStep
    filled_ratings : tuple of str
        DGs whose rating was derived.
    fused_buses : dict
        Bus fused away by a bus-bus switch -> the bus it became.
    sha256 : str or None
        Of the file (``kind == "file"``).
    """

    spec: NetSpec
    net: Any
    raw: Any
    steps: tuple[PreparationStep, ...]
    filled_ratings: tuple[str, ...] = ()
    fused_buses: dict[str, str] = field(default_factory=dict)
    sha256: str | None = None

    @property
    def label(self) -> str:
        """The argument as given."""
        return self.spec.text

    def record(self) -> dict[str, Any]:
        """What ``compare.json`` records about the source (JSON-ready)."""
        return {"net": self.spec.text, "kind": self.spec.kind, "name": self.spec.name,
                "study_case": self.spec.case, "substation": self.spec.substation,
                "sha256": self.sha256, "preparation": [s.as_dict() for s in self.steps]}


def load_source(text: str | os.PathLike[str], *,
                rating_power_factor: float = DEFAULT_RATING_PF) -> NetSource:
    """Read, prepare and validate the net a ``--net`` argument names.

    Parameters
    ----------
    text : str or os.PathLike
        ``FILE.json``, ``simbench:CODE`` or ``pandapower:NAME``, each with optional ``@CASE``
        and ``:subK`` (module docstring).
    rating_power_factor : float
        Rule for sgens without ``sn_mva`` (:func:`fill_ratings`).

    Returns
    -------
    NetSource

    Raises
    ------
    NetworkFileError
        One line naming the net, the cause and what to try.
    """
    spec = parse_net_spec(text)
    label = spec.text
    sha = None
    if spec.kind == "file":
        raw = read_json_net(spec.name)
        try:
            sha = hashlib.sha256(Path(spec.name).read_bytes()).hexdigest()
        except OSError:  # read a moment ago; a vanished file is named by the next read
            sha = None
    elif spec.kind == "simbench":
        raw = _simbench_net(spec)
    else:
        raw = _pandapower_net(spec)
    # an element or a switch the preparation could not place stops it; and the messages give
    # the user's bus indices, before the preparation adds buses
    check_bus_references(raw, label)
    check_switches(raw, label)
    prepared = prepare_net(raw, label, case=spec.case, substation=spec.substation,
                           base_label=spec.base)
    net = prepared.net
    filled = fill_ratings(net, rating_power_factor, label)
    validate_net(net, label)
    check_connected(net, label)
    check_initial_power_flow(net, label)
    return NetSource(spec=spec, net=net, raw=raw, steps=prepared.steps,
                     filled_ratings=tuple(filled), fused_buses=prepared.fused_buses, sha256=sha)
