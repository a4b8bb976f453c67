"""Reading a pandapower JSON net from a user's file, with validation.

:func:`load_net` reads a file written by :func:`pandapower.to_json` and checks what the plant and
the controllers need of it; every problem raises :class:`NetworkFileError`, whose message names the
file, the element (table, row name and index) and the field, and says what is allowed.

A file's content is parsed by pandapower once per process (:func:`_parsed_net`, keyed by the
sha256 of its bytes; pandapower's JSON reader takes about 0.25 s for a 33-bus net, a deep copy
10 ms): every read gets its own deep copy of that parse, the same net a fresh parse gives, and a
file whose bytes changed is parsed anew.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import threading
from collections import OrderedDict
from numbers import Integral
from pathlib import Path
from typing import Any

import numpy as np
import pandapower as pp
import pandas as pd

from mvmpc.network.net_copy import copy_net

__all__ = ["NetworkFileError", "check_switches", "check_tables", "load_net", "read_json_net",
           "validate_net"]

#: Columns every table must have (the pandapower JSON format always writes them).
_REQUIRED: dict[str, tuple[str, ...]] = {
    "bus": ("name", "vn_kv"),
    "ext_grid": ("bus", "vm_pu"),
    "line": ("from_bus", "to_bus", "length_km", "r_ohm_per_km", "x_ohm_per_km"),
    "load": ("name", "bus", "p_mw", "q_mvar"),
    "sgen": ("name", "bus", "p_mw", "q_mvar", "sn_mva"),
    "trafo": ("hv_bus", "lv_bus", "sn_mva", "vn_hv_kv", "vn_lv_kv", "vk_percent"),
}

#: (table, column, rule, unit) for the numeric checks; rule ">0", ">=0" or "finite".
_NUMERIC: tuple[tuple[str, str, str, str], ...] = (
    ("bus", "vn_kv", ">0", "kV"),
    ("ext_grid", "vm_pu", ">0", "p.u."),
    ("line", "length_km", ">0", "km"),
    ("line", "r_ohm_per_km", ">=0", "ohm/km"),
    ("line", "x_ohm_per_km", ">=0", "ohm/km"),
    ("load", "p_mw", "finite", "MW"),
    ("load", "q_mvar", "finite", "Mvar"),
    ("sgen", "p_mw", "finite", "MW"),
    ("sgen", "q_mvar", "finite", "Mvar"),
    ("sgen", "sn_mva", ">0", "MVA, the DG rating the plant needs"),
    ("trafo", "sn_mva", ">0", "MVA"),
    ("trafo", "vn_hv_kv", ">0", "kV"),
    ("trafo", "vn_lv_kv", ">0", "kV"),
    ("trafo", "vk_percent", ">0", "%"),
    ("impedance", "rft_pu", "finite", "p.u. on its sn_mva"),
    ("impedance", "xft_pu", "finite", "p.u. on its sn_mva"),
    ("impedance", "rtf_pu", "finite", "p.u. on its sn_mva"),
    ("impedance", "xtf_pu", "finite", "p.u. on its sn_mva"),
    ("impedance", "sn_mva", ">0", "MVA"),
)

_BUS_REFS: tuple[tuple[str, str], ...] = (
    ("ext_grid", "bus"),
    ("line", "from_bus"),
    ("line", "to_bus"),
    ("load", "bus"),
    ("sgen", "bus"),
    ("trafo", "hv_bus"),
    ("trafo", "lv_bus"),
    ("impedance", "from_bus"),
    ("impedance", "to_bus"),
    # the elements the preparation converts or refuses: checked on the user's net
    ("trafo3w", "hv_bus"),
    ("trafo3w", "mv_bus"),
    ("trafo3w", "lv_bus"),
    ("gen", "bus"),
    ("shunt", "bus"),
    ("ward", "bus"),
    ("xward", "bus"),
    ("motor", "bus"),
    ("storage", "bus"),
    ("asymmetric_load", "bus"),
    ("asymmetric_sgen", "bus"),
)

_RULE_TEXT = {">0": "must be finite and > 0", ">=0": "must be finite and >= 0",
              "finite": "must be a finite number"}


class NetworkFileError(ValueError):
    """A network file cannot be used; the message names the file, the element and the field.

    Parameters
    ----------
    message : str
        The error message.

    Attributes
    ----------
    path : str
        The file as given.
    element : str or None
        The offending element, e.g. ``"line 'L3' (index 3)"`` or ``"ext_grid"``; None for
        file-level problems (unreadable, malformed JSON, not a pandapower net).
    field : str or None
        The offending column, e.g. ``"length_km"``.
    """

    def __init__(self, message: str, *, path: str, element: str | None = None,
                 field: str | None = None) -> None:
        super().__init__(message)
        self.path = path
        self.element = element
        self.field = field


def _short(v: Any, n: int = 60) -> str:
    s = repr(v.item() if isinstance(v, np.generic) else v)  # 99, not np.int64(99)
    return s if len(s) <= n else s[: n - 3] + "..."


def _row_label(table: str, df: pd.DataFrame, idx: Any) -> str:
    name = df.at[idx, "name"] if "name" in df.columns else None
    if isinstance(name, str) and name:
        return f"{table} {name!r} (index {idx})"
    return f"{table} index {idx}"


def check_tables(net: Any, label: str = "<net>", *, optional: tuple[tuple[str, str], ...] = (),
                 ) -> None:
    """Check that ``net`` is a pandapower net with the tables and columns mvmpc reads.

    Parameters
    ----------
    net : Any
    label : str
        How messages name the source.
    optional : tuple of (table, column)
        Columns not required here (e.g. ``("sgen", "sn_mva")`` before ratings are filled).

    Raises
    ------
    NetworkFileError
        Not a pandapower net, a missing table or column, or duplicate row indices.
    """
    def fail(msg: str, element: str | None = None, fld: str | None = None) -> None:
        where = "" if element is None else f"{element}: "
        where += "" if fld is None else f"{fld}: "
        raise NetworkFileError(f"{label}: {where}{msg}", path=label, element=element, field=fld)

    if not isinstance(net, pp.pandapowerNet):
        fail(f"does not hold a pandapower net (got {type(net).__name__}); write one with "
             f"pandapower.to_json(net, path)")
    for table, cols in _REQUIRED.items():
        df = net.get(table) if hasattr(net, "get") else None
        if not isinstance(df, pd.DataFrame):
            fail(f"the net has no {table!r} table (a pandapower DataFrame)", element=table)
        for c in cols:
            if c not in df.columns and (table, c) not in optional:
                fail(f"missing column; the {table} table needs the columns {', '.join(cols)}",
                     element=table, fld=c)
        if not df.index.is_unique:
            fail("duplicate row indices", element=table)


def validate_net(net: Any, label: str = "<net>") -> None:
    """Check a pandapower net for what mvmpc needs; raise :class:`NetworkFileError` if not.

    Parameters
    ----------
    net : pandapowerNet
        The net to check.
    label : str
        How messages name the source (normally the file).

    Raises
    ------
    NetworkFileError
        Not a pandapower net, a missing table or column, no in-service external grid, a
        non-positive line length, negative r/x, a missing or non-positive sgen ``sn_mva``,
        duplicate or missing bus names, an element at an unknown bus, NaN/non-numeric values
        in a required column, or a switch at an unknown bus, of an unknown kind (``et``), on a
        missing element, or whose ``closed`` is not true or false.
    """

    def fail(msg: str, element: str | None = None, fld: str | None = None) -> None:
        where = "" if element is None else f"{element}: "
        where += "" if fld is None else f"{fld}: "
        raise NetworkFileError(f"{label}: {where}{msg}", path=label, element=element, field=fld)

    check_tables(net, label)

    eg_on = (net.ext_grid.in_service.fillna(False).astype(bool) if "in_service" in net.ext_grid
             else pd.Series(True, index=net.ext_grid.index))
    if int(eg_on.sum()) < 1:
        fail("need at least one in-service external grid (the slack; one per HV/MV "
             "substation), found none", element="ext_grid")
    eg_bus = net.ext_grid.bus[eg_on]
    if eg_bus.duplicated().any():
        twice = eg_bus[eg_bus.duplicated()].iloc[0]
        fail(f"two in-service external grids at one bus ({_short(twice)}): keep one",
             element="ext_grid", fld="bus")

    bus = net.bus
    if len(bus) == 0:
        fail("the net has no buses", element="bus")
    seen: dict[str, Any] = {}
    for idx, name in bus.name.items():
        if not isinstance(name, str) or not name.strip():
            fail(f"every bus needs a non-empty name (string), got {_short(name)}",
                 element=f"bus index {idx}", fld="name")
        if name in seen:
            fail(f"duplicate bus name {name!r} (also index {seen[name]}); bus names must be "
                 f"unique", element=f"bus index {idx}", fld="name")
        seen[name] = idx
    for table in ("load", "sgen"):
        df = net[table]
        for idx, name in df.name.items():
            if not isinstance(name, str) or not name.strip():
                fail(f"every {table} needs a non-empty name (string), got {_short(name)}",
                     element=f"{table} index {idx}", fld="name")
        dup = df.name[df.name.duplicated()]
        if len(dup):
            fail(f"duplicate {table} name {dup.iloc[0]!r}; names must be unique",
                 element=f"{table} index {dup.index[0]}", fld="name")

    for table, col, rule, unit in _NUMERIC:
        df = net[table] if table in _REQUIRED else net.get(table)
        if not isinstance(df, pd.DataFrame) or len(df) == 0:
            continue
        try:
            vals = pd.to_numeric(df[col], errors="coerce").astype(float)
        except (TypeError, ValueError):
            vals = pd.Series(np.nan, index=df.index)
        raw = df[col]
        for idx in df.index:
            v = vals.at[idx]
            r = raw.at[idx]
            if isinstance(r, bool | np.bool_):
                v = math.nan
            ok = math.isfinite(v) and (
                rule == "finite" or (rule == ">0" and v > 0) or (rule == ">=0" and v >= 0)
            )
            if not ok:
                fail(f"{_RULE_TEXT[rule]} ({unit}), got {_short(r)}",
                     element=_row_label(table, df, idx), fld=col)

    check_bus_references(net, label)
    check_switches(net, label)


def _bus_indices_text(bus: pd.DataFrame) -> str:
    """What the bus table's indices are, for a message: ``"indices 0..12"``, or with their count
    where they have gaps (``"4 rows, indices 10..19"``)."""
    idx = [int(i) for i in bus.index if isinstance(i, Integral)]
    if not idx:
        return f"{len(bus)} rows"
    lo, hi = min(idx), max(idx)
    if hi - lo + 1 == len(bus) == len(idx):
        return f"indices {lo}..{hi}"
    return f"{len(bus)} rows, indices {lo}..{hi}"


def check_bus_references(net: Any, label: str = "<net>") -> None:
    """Check that every element of ``net`` is at a bus of its bus table.

    :func:`mvmpc.network.sources.load_source` checks the net as the user gave it before the
    preparation adds buses of its own (the star points of three-winding transformers), so that
    the message gives the user's bus indices; :func:`validate_net` checks again after.

    Parameters
    ----------
    net : pandapowerNet
        The net to check (its bus table and the tables of elements at buses).
    label : str
        How messages name the source.

    Raises
    ------
    NetworkFileError
        Naming the first element at an unknown bus, and the bus table's indices.
    """
    bus = net.get("bus") if isinstance(net, dict) else None
    if not isinstance(bus, pd.DataFrame):
        return  # not a net with a bus table: validate_net names what is missing
    bus_idx = set(bus.index.tolist())
    for table, col in _BUS_REFS:
        df = net.get(table)
        if not isinstance(df, pd.DataFrame) or len(df) == 0 or col not in df.columns:
            continue
        for idx, b in df[col].items():
            if not _index_known(b, bus_idx):
                element = _row_label(table, df, idx)
                raise NetworkFileError(
                    f"{label}: {element}: {col}: unknown bus {_short(b)}; must be the index of "
                    f"a row of the bus table ({_bus_indices_text(bus)} here)",
                    path=label, element=element, field=col)


#: A switch's ``et`` -> the table its ``element`` indexes.
_SWITCH_TABLES = {"l": "line", "t": "trafo", "b": "bus", "t3": "trafo3w"}


def check_switches(net: Any, label: str = "<net>") -> None:
    """Check that every switch of ``net`` is at a known bus, of a known kind, on an existing
    element, and open or closed.

    A switch the topology cannot place would otherwise be ignored without a word, one neither
    open nor closed be read as open by the preparation and as closed by the topology, and a
    bus-bus switch to a missing bus stop the preparation (:mod:`mvmpc.network.prepare`), which
    is why :func:`mvmpc.network.sources.load_source` checks before preparing, and
    :func:`validate_net` again after.

    Parameters
    ----------
    net : pandapowerNet
        The net (its ``switch`` table may be missing or empty).
    label : str
        How messages name the source.

    Raises
    ------
    NetworkFileError
        A missing column of a non-empty switch table, or the first switch that breaks a rule.
    """
    sw = net.get("switch") if hasattr(net, "get") else None
    if not isinstance(sw, pd.DataFrame) or not len(sw):
        return

    def fail(msg: str, element: str, fld: str) -> None:
        raise NetworkFileError(f"{label}: {element}: {fld}: {msg}", path=label, element=element,
                               field=fld)

    for col in ("bus", "element", "et", "closed"):
        if col not in sw.columns:
            fail("missing column; the switch table needs the columns bus, element, et, closed",
                 "switch", col)
    rows = {t: set(net[t].index.tolist()) if isinstance(net.get(t), pd.DataFrame) else set()
            for t in set(_SWITCH_TABLES.values())}
    bus_idx = rows["bus"]
    for idx in sw.index:
        row = _row_label("switch", sw, idx)
        closed, b, et, el = (sw.at[idx, c] for c in ("closed", "bus", "et", "element"))
        if not _is_bool(closed):
            fail(f"must be true or false, got {_short(closed)}", row, "closed")
        if not _index_known(b, bus_idx):
            fail(f"unknown bus {_short(b)}; must be the index of a row of the bus table", row,
                 "bus")
        table = _SWITCH_TABLES.get(et) if isinstance(et, str) else None
        if table is None:
            fail(f"must be 'l' (line), 't' (transformer), 'b' (bus) or 't3' (three-winding "
                 f"transformer), got {_short(et)}", row, "et")
        elif not _index_known(el, rows[table]):
            fail(f"no {table} with index {_short(el)} (the element a switch of kind {et!r} "
                 f"sits on)", row, "element")


def _is_bool(v: Any) -> bool:
    if isinstance(v, bool | np.bool_):
        return True
    return isinstance(v, int | np.integer | float | np.floating) and v in (0, 1)


def _index_known(b: Any, bus_idx: set[Any]) -> bool:
    if isinstance(b, bool | np.bool_):
        return False
    if isinstance(b, int | np.integer):
        return int(b) in bus_idx
    if isinstance(b, float | np.floating) and math.isfinite(b) and float(b).is_integer():
        return int(b) in bus_idx
    return False


def read_json_net(path: str | os.PathLike[str]) -> pp.pandapowerNet:
    """Read a pandapower JSON net (written by :func:`pandapower.to_json`) without validating it.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.json`` file.

    Returns
    -------
    pandapowerNet

    Raises
    ------
    NetworkFileError
        If the file is missing or unreadable, not UTF-8, malformed JSON or not a pandapower net.
    """
    label = str(path)
    p = Path(path)

    def fail(msg: str) -> NetworkFileError:
        return NetworkFileError(f"{label}: {msg}", path=label)

    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise fail(f"cannot read the network file: {exc.strerror or type(exc).__name__}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise fail(f"not UTF-8 text (byte {exc.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise fail(f"malformed JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise fail("malformed JSON: nested too deeply") from None
    if not (
        isinstance(data, dict)
        and data.get("_class") == "pandapowerNet"
        and isinstance(data.get("_module"), str)
        and data["_module"].startswith("pandapower")
        and isinstance(data.get("_object"), dict)
    ):
        raise fail("not a pandapower net: expected the JSON written by pandapower.to_json "
                   "(an object with _module, _class: pandapowerNet and _object)")
    try:
        net = _parsed_net(hashlib.sha256(raw).hexdigest(), text)
    except Exception as exc:  # pandapower raises many kinds for a corrupt net
        raise fail(f"cannot read as a pandapower JSON net: {type(exc).__name__}: "
                   f"{_short(str(exc), 200)}") from None
    return net


#: Parsed nets by the sha256 of their file's bytes, least recently used first; never handed out.
_PARSED: OrderedDict[str, pp.pandapowerNet] = OrderedDict()
_PARSED_MAX = 16
_PARSED_LOCK = threading.Lock()


@functools.lru_cache(maxsize=1)
def _empty_template() -> pp.pandapowerNet:
    """``pandapower.create_empty_network()``, built once per process; never handed out."""
    return pp.create_empty_network()


def _empty_net() -> pp.pandapowerNet:
    """A copy of :func:`_empty_template`: what ``pandapower.from_json_string`` fills with the
    file's tables (its ``empty_dict_like_object``), instead of building an empty net of ~90
    typed tables for every parse: about 40 % of the parse of the benchmark net
    (docs/benchmarks.md), and the same net (tested)."""
    return copy_net(_empty_template())


def _parsed_net(digest: str, text: str) -> pp.pandapowerNet:
    """A deep copy of ``pandapower.from_json_string(text)``, parsed once per ``digest`` (the
    sha256 of the bytes ``text`` was decoded from). A parse that raises is not kept."""
    with _PARSED_LOCK:
        net = _PARSED.get(digest)
        if net is not None:
            _PARSED.move_to_end(digest)
    if net is None:
        net = pp.from_json_string(text, empty_dict_like_object=_empty_net())
        with _PARSED_LOCK:
            _PARSED[digest] = net
            while len(_PARSED) > _PARSED_MAX:
                _PARSED.popitem(last=False)
    return copy_net(net)


def load_net(path: str | os.PathLike[str]) -> pp.pandapowerNet:
    """Read and validate a pandapower JSON net (written by :func:`pandapower.to_json`).

    The net is used as stored (no preparation; :mod:`mvmpc.network.sources` reads ``--net``
    arguments with :mod:`mvmpc.network.prepare` on top).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.json`` file.

    Returns
    -------
    pandapowerNet

    Raises
    ------
    NetworkFileError
        If the file is missing or unreadable, not UTF-8, malformed JSON, not a pandapower net, or
        fails :func:`validate_net`. The message names the file, the element and the field.
    """
    net = read_json_net(path)
    validate_net(net, str(path))
    return net
