"""Build the paper's 20 kV rural benchmark as a pandapower network.

Names are part of the interface: MV buses ``N01`` (132 kV side of the OLTC) ... ``N32``; LV buses
``LV1.05`` ...; loads as in Table 8 (``N03``, ``N27.2``, ...); static generators ``DG1`` ...
``DG8``; transformers as in Table 5 (``TR AT/MT`` is the OLTC); lines as in Table 7.
"""

from __future__ import annotations

import hashlib
import math
import re
from functools import lru_cache
from typing import Any

import pandapower as pp

from mvmpc.network.net_copy import copy_net
from mvmpc.network.tables import _TABLES, _data_file, assumptions, check_hour, read_table

OLTC_NAME = "TR AT/MT"
BUSBAR = "N02"
SLACK_BUS = "N01"

OLTC_FLAG = "mvmpc_oltc"
"""Boolean ``net.trafo`` column marking the tap-changing transformers of a net with several
substations (one OLTC per HV/MV substation; set by :mod:`mvmpc.network.user_config`). A net
with one OLTC names it :data:`OLTC_NAME` instead."""


def oltc_names(net: pp.pandapowerNet) -> tuple[str, ...]:
    """The transformers the plants and controllers tap, first one first.

    Those flagged by a true :data:`OLTC_FLAG` column, in table order; else the one named
    :data:`OLTC_NAME`; else none (tap fixed).
    """
    tr = net.trafo
    if OLTC_FLAG in tr:
        flag = tr[OLTC_FLAG].fillna(False).astype(bool)
        if flag.any():
            return tuple(str(n) for n in tr.name[flag])
    if (tr.name == OLTC_NAME).any():
        return (OLTC_NAME,)
    return ()


def _norm(type_name: str) -> str:
    return re.sub(r"\s+", "", type_name)


def _mv_node_of_trafo(trafo_name: str) -> str:
    # "TR2.27.1" -> "N27"; "TR1.05" -> "N05"
    number = trafo_name.split(".")[1]
    return f"N{number}"


def data_fingerprint() -> str:
    """sha256 of the bytes of every data file the benchmark is built from (Tables 2-8 and
    ``assumptions.toml``): the content half of :func:`benchmark_net`'s cache key."""
    h = hashlib.sha256()
    for name in (*sorted(_TABLES.values()), "assumptions.toml"):
        h.update(name.encode())
        h.update(_data_file(name).read_bytes())
    return h.hexdigest()


def benchmark_net(hour: str = "7am", *, tap_pos: int | None = None) -> pp.pandapowerNet:
    """Return the benchmark network at one of the paper's operating points.

    Parameters
    ----------
    hour : {"1am", "7am", "1pm", "7pm"}
        Operating point: loads from Table 8 and DG active powers from Table 2 at that hour.
    tap_pos : int, optional
        OLTC position (-6 ... +6); default from ``assumptions.toml`` (-3).

    Returns
    -------
    pandapower.pandapowerNet
        All DGs at unity power factor (``q_mvar = 0``). ``net.bus`` carries extra columns ``feeder``
        (0 for the substation, 1 or 2) and ``dist_km`` (line distance from N02). Loads use the ZIP
        percentages of ``assumptions.toml``. ``net.sgen`` carries ``dg_type`` (TG/PV/AE) and
        ``p_nominal_mw`` from Table 2.

    Notes
    -----
    Building the net through pandapower's ``create_*`` functions (one bulk call per element
    table, one call per DG, on a copy of one empty network per process: :func:`_empty_net`)
    takes about 0.15 s, 0.4 s more the first time, so the built net is kept (:func:`_built_net`,
    a ``functools.lru_cache``) under a key of the hour, the tap and :func:`data_fingerprint`
    (the content of the data files), and every call returns an independent deep copy: callers
    may modify what they get without affecting later calls.
    """
    check_hour(hour)
    tap = None if tap_pos is None else int(tap_pos)
    return copy_net(_built_net(hour, tap, data_fingerprint()))


@lru_cache(maxsize=16)
def _built_net(hour: str, tap_pos: int | None, fingerprint: str) -> pp.pandapowerNet:
    """The benchmark net built from the data files; never handed out, only copied.

    ``fingerprint`` (:func:`data_fingerprint`) is not used in the body: it is part of the key, so
    that changed data files (an editable install being edited) give a new build.
    """
    a = assumptions()
    net = copy_net(_empty_net(float(a["lines"]["frequency_hz"])))
    net.name = f"Farina MV benchmark {hour}"
    bus = _create_substation(net, a, tap_pos)
    _create_lines(net, bus, a)
    lv_bus_of_load = _create_mv_lv_transformers(net, bus, a)
    _create_loads(net, bus, lv_bus_of_load, a, hour)
    _create_dgs(net, bus, a, hour)
    _annotate_feeders(net)
    return net


@lru_cache(maxsize=2)
def _empty_net(f_hz: float) -> pp.pandapowerNet:
    """pandapower's empty network (its standard types included), only copied: creating one is
    about 0.4 s of pandas tables, two thirds of a benchmark build, the same for every hour."""
    return pp.create_empty_network(f_hz=f_hz)


def _create_substation(net: pp.pandapowerNet, a: dict[str, Any], tap_pos: int | None,
                       ) -> dict[str, int]:
    """The HV bus N01, the MV buses N02-N32, the HV grid and the OLTC (Table 3); the bus
    indices by name."""
    hv = read_table("hv_mv_transformer").iloc[0]
    grid = a["grid"]
    oltc = a["oltc"]
    bus = {}
    bus["N01"] = pp.create_bus(net, vn_kv=oltc["vn_hv_kv"], name="N01", zone="substation")
    mv_names = sorted(f"N{i:02d}" for i in range(2, 33))
    # one bulk call per element table: pandapower's per-element create_* calls were most of
    # the build's second
    idx = pp.create_buses(net, len(mv_names), vn_kv=oltc["vn_lv_kv"], name=mv_names)
    bus.update(zip(mv_names, (int(i) for i in idx), strict=True))
    pp.create_ext_grid(
        net,
        bus["N01"],
        vm_pu=grid["vm_pu"],
        va_degree=grid["va_degree"],
        name="HV grid",
        s_sc_max_mva=grid["s_sc_max_mva"],
        rx_max=grid["rx_max"],
    )

    # HV/MV OLTC transformer (Table 3). Copper losses -> vkr = P_cu / S_n.
    sn = float(hv["sn_mva"])
    pp.create_transformer_from_parameters(
        net,
        bus["N01"],
        bus["N02"],
        sn_mva=sn,
        vn_hv_kv=oltc["vn_hv_kv"],
        vn_lv_kv=oltc["vn_lv_kv"],
        vk_percent=float(hv["vk_percent"]),
        vkr_percent=float(hv["copper_losses_kw"]) / (10 * sn),
        pfe_kw=oltc["pfe_kw"],
        i0_percent=oltc["i0_percent"],
        shift_degree=0.0,
        tap_side=oltc["tap_side"],
        tap_neutral=oltc["tap_neutral"],
        tap_min=int(hv["tap_min"]),
        tap_max=int(hv["tap_max"]),
        tap_step_percent=float(hv["tap_step_percent"]),
        tap_changer_type="Ratio",
        tap_pos=oltc["initial_tap"] if tap_pos is None else int(tap_pos),
        name=OLTC_NAME,
    )
    return bus


def _create_lines(net: pp.pandapowerNet, bus: dict[str, int], a: dict[str, Any]) -> None:
    """The MV lines (Tables 6 and 7): X = 2 pi f L, C in nF/km for pandapower."""
    line_types = read_table("line_types")
    lines = read_table("lines")
    f = a["lines"]["frequency_hz"]
    lt = {_norm(r["name"]): r for _, r in line_types.iterrows()}
    ratings = {_norm(k): v for k, v in a["lines"]["max_i_ka"].items()}
    cols: dict[str, list] = {k: [] for k in ("from_buses", "to_buses", "length_km", "r_ohm_per_km",
                                              "x_ohm_per_km", "c_nf_per_km", "max_i_ka", "name",
                                              "type")}
    for _, row in lines.iterrows():
        t = lt[_norm(row["type"])]
        m = re.fullmatch(r"D(\d)-(\d\d)_(\d\d)", row["name"])
        if m is None:
            raise ValueError(f"line name {row['name']!r} does not follow D<feeder>-<from>_<to>")
        cols["from_buses"].append(bus[f"N{m.group(2)}"])
        cols["to_buses"].append(bus[f"N{m.group(3)}"])
        cols["length_km"].append(float(row["length_km"]))
        cols["r_ohm_per_km"].append(float(t["r_ohm_per_km"]))
        cols["x_ohm_per_km"].append(2 * math.pi * f * float(t["l_mh_per_km"]) * 1e-3)
        cols["c_nf_per_km"].append(float(t["c_uf_per_km"]) * 1e3)
        cols["max_i_ka"].append(ratings[_norm(t["name"])])
        cols["name"].append(row["name"])
        cols["type"].append("cs" if t["kind"] == "cable" else "ol")
    pp.create_lines_from_parameters(net, **cols)


def _create_mv_lv_transformers(net: pp.pandapowerNet, bus: dict[str, int], a: dict[str, Any]
                               ) -> dict[str, int]:
    """The MV/LV transformers (Tables 4 and 5) and their LV buses (added to ``bus``); the LV bus
    of each LV load."""
    lv_types = read_table("mv_lv_transformer_types").set_index("model")
    trafos = read_table("transformers")
    mvlv = a["mv_lv_transformers"]
    rows = trafos[trafos["name"] != OLTC_NAME]
    lv_names = ["LV" + n[2:] for n in rows["name"]]
    idx = pp.create_buses(net, len(lv_names), vn_kv=mvlv["vn_lv_kv"], name=lv_names)
    bus.update(zip(lv_names, (int(i) for i in idx), strict=True))
    ty = lv_types.loc[rows["type"]]
    sn_t = ty["sn_kva"].to_numpy(dtype=float) / 1e3
    pp.create_transformers_from_parameters(
        net,
        [bus[_mv_node_of_trafo(n)] for n in rows["name"]],
        [bus[n] for n in lv_names],
        sn_mva=sn_t,
        vn_hv_kv=mvlv["vn_hv_kv"],
        vn_lv_kv=mvlv["vn_lv_kv"],
        vk_percent=ty["vk_percent"].to_numpy(dtype=float),
        vkr_percent=ty["copper_losses_kw"].to_numpy(dtype=float) / (10 * sn_t),
        pfe_kw=mvlv["pfe_kw"],
        i0_percent=mvlv["i0_percent"],
        shift_degree=0.0,
        name=list(rows["name"]),
    )
    return {mvlv["lv_load_of"][n]: bus[lv] for n, lv in zip(rows["name"], lv_names, strict=True)}


def _create_loads(net: pp.pandapowerNet, bus: dict[str, int], lv_bus_of_load: dict[str, int],
                  a: dict[str, Any], hour: str) -> None:
    """The loads of Table 8 at ``hour``, with the ZIP percentages of ``assumptions.toml``."""
    loads = read_table("loads")
    zip_ = a["loads"]
    mv_of = a["mv_loads"]
    at = []
    for _, row in loads.iterrows():
        name, kind = row["name"], row["type"]
        if kind.endswith("-LV"):
            if name not in lv_bus_of_load:
                raise ValueError(f"LV load {name} has no MV/LV transformer in assumptions.toml")
            at.append(lv_bus_of_load[name])
        else:
            at.append(bus[mv_of.get(name, name)])
    pp.create_loads(net, at, p_mw=loads[f"p_{hour}_mw"].to_numpy(dtype=float),
                    q_mvar=loads[f"q_{hour}_mvar"].to_numpy(dtype=float),
                    name=list(loads["name"]), type=list(loads["type"]), **zip_)


def _create_dgs(net: pp.pandapowerNet, bus: dict[str, int], a: dict[str, Any], hour: str) -> None:
    """The DGs of Table 2 at ``hour``, at the nodes of the placement assumption, unity power
    factor; ``net.sgen`` gets ``dg_type``, ``p_nominal_mw`` and ``feeder``."""
    dgs = read_table("dg")
    place = a["placement"]
    pf_rated = a["dgs"]["rated_power_factor"]
    for _, row in dgs.iterrows():  # one by one: create_sgens adds a column create_sgen does not
        pp.create_sgen(
            net,
            bus[place[row["name"]]],
            p_mw=float(row[f"p_{hour}_mw"]),
            q_mvar=0.0,
            sn_mva=float(row["p_nominal_mw"]) / pf_rated,
            name=row["name"],
            type=row["type"],
        )
    net.sgen["dg_type"] = dgs["type"].to_numpy()
    net.sgen["p_nominal_mw"] = dgs["p_nominal_mw"].to_numpy(dtype=float)
    net.sgen["feeder"] = dgs["feeder"].to_numpy(dtype=int)


def _annotate_feeders(net: pp.pandapowerNet) -> None:
    """Add ``feeder`` and ``dist_km`` (line distance from the busbar N02) to ``net.bus``."""
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(net.bus.index)
    for ln in net.line.itertuples():
        g.add_edge(ln.from_bus, ln.to_bus, km=ln.length_km, feeder=int(ln.name[1]))
    for tr in net.trafo.itertuples():
        g.add_edge(tr.hv_bus, tr.lv_bus, km=0.0, feeder=0)
    busbar = int(net.bus.index[net.bus.name == BUSBAR][0])
    dist = nx.single_source_dijkstra_path_length(g, busbar, weight="km")
    net.bus["dist_km"] = [float(dist.get(b, 0.0)) for b in net.bus.index]
    # a bus belongs to the feeder of the first line on its path from the busbar
    feeder = dict.fromkeys(net.bus.index, 0)
    for b, path in nx.single_source_shortest_path(g, busbar).items():
        if len(path) > 1 and g.edges[path[0], path[1]]["feeder"]:
            feeder[b] = g.edges[path[0], path[1]]["feeder"]
    net.bus["feeder"] = [feeder[b] for b in net.bus.index]
