"""Topology of a pandapower net as the control set-up sees it: feeders, ends, substations.

The graph is the in-service buses joined by the in-service lines, impedances and transformers no
switch opens, plus the closed bus-bus switches. :func:`feeder_ends` gives the automatic controlled
buses their ends, :func:`oltc_candidates` the transformers fed from a slack (the substations),
:func:`supplied_buses` the feeders each substation transformer supplies and
:func:`network_parts` the parts of the net once the slack buses are taken out (one per
substation), :func:`distances_km` each bus's distance from the slack along the lines.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandapower as pp

__all__ = ["MV_KV_RANGE", "closed_branches", "distances_km", "feeder_ends", "mv_buses",
           "network_parts",
           "oltc_busbar", "oltc_candidates", "supplied_buses"]

MV_KV_RANGE = (1.0, 36.0)
"""Nominal voltages (kV, open-closed interval) of the buses counted as MV (as
:data:`mvmpc.control.opf.MV_KV_RANGE`, which ``network`` may not import)."""


def closed_branches(net: pp.pandapowerNet) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """(lines, transformers) in service and not opened by a switch, as (from, to) bus pairs
    (transformers as (hv, lv)); the lines include the closed bus-bus switches and the series
    impedances (``net.impedance``).

    Parameters
    ----------
    net : pandapowerNet
        The network.
    """
    lines, trafos = _closed_branches_km(net)
    return [(a, b) for a, b, _ in lines], trafos


def _closed_branches_km(net: pp.pandapowerNet
                        ) -> tuple[list[tuple[int, int, float]], list[tuple[int, int]]]:
    """:func:`closed_branches` with each line's length (km; 0 for an impedance or a bus-bus
    switch, and for a line without a finite length)."""
    # whole columns at once: a per-line filter of the switch table took 0.1 s on mv_oberrhein
    # (181 lines, 322 switches), and the topology is read several times per study
    sw = net.switch if "switch" in net and len(net.switch) else None
    if sw is not None:
        et = sw.et.to_numpy()
        closed = sw.closed.astype(bool).to_numpy()
        element = sw.element.to_numpy()
    buses_on = set(_in_service(net.bus).index.tolist())

    def pairs(df: Any, a: str, b: str, et_code: str | None,
              km: str | None = None) -> list[tuple[int, int, float]]:
        df = _in_service(df)
        keep = np.ones(len(df), dtype=bool)
        if sw is not None and et_code is not None:  # opened: a switch of it that is not closed
            keep &= ~np.isin(df.index.to_numpy(), element[(et == et_code) & ~closed])
        length = (df[km].to_numpy(dtype=float) if km is not None else np.zeros(len(df)))[keep]
        return [(int(x), int(y), float(d) if math.isfinite(d) else 0.0)
                for x, y, d in zip(df[a].to_numpy()[keep], df[b].to_numpy()[keep], length,
                                   strict=True)]

    lines = pairs(net.line, "from_bus", "to_bus", "l", "length_km")
    imp = net.get("impedance")
    if imp is not None and len(imp):  # a series impedance joins its buses as a line does
        lines += pairs(imp, "from_bus", "to_bus", None)  # no switch opens one
    trafos = [(a, b) for a, b, _ in pairs(net.trafo, "hv_bus", "lv_bus", "t")]
    if sw is not None:
        bb = (et == "b") & closed
        lines += [(int(x), int(y), 0.0) for x, y in zip(sw.bus.to_numpy()[bb], element[bb],
                                                        strict=True)]
    keep = [(a, b, d) for a, b, d in lines if a in buses_on and b in buses_on and a != b]
    return keep, [(a, b) for a, b in trafos if a in buses_on and b in buses_on]


def distances_km(net: pp.pandapowerNet) -> dict[int, float]:
    """Each bus's distance (km) from the nearest external grid along the closed branches
    (:func:`closed_branches`): a line counts its ``length_km``, a transformer, a series
    impedance or a bus-bus switch 0 km; of parallel closed branches the shortest counts (an
    open or out-of-service line counts for nothing); buses with no path are left out.

    Parameters
    ----------
    net : pandapowerNet
        The network.
    """
    import networkx as nx

    lines, trafos = _closed_branches_km(net)
    g = nx.Graph()
    for a, b, km in lines:
        if not g.has_edge(a, b) or g[a][b]["km"] > km:
            g.add_edge(a, b, km=km)
    for a, b in trafos:
        g.add_edge(a, b, km=0.0)
    sources = [int(b) for b in net.ext_grid.bus if int(b) in g]
    if not sources:
        return {}
    return nx.multi_source_dijkstra_path_length(g, sources, weight="km")


def _in_service(df: Any) -> Any:
    return df[df.in_service.astype(bool)] if "in_service" in df else df


def mv_buses(net: pp.pandapowerNet) -> set[int]:
    """Indices of the MV buses (nominal voltage in (1, 36] kV).

    Parameters
    ----------
    net : pandapowerNet
        The network.
    """
    vn = net.bus.vn_kv.astype(float)
    return set(net.bus.index[(vn > MV_KV_RANGE[0]) & (vn <= MV_KV_RANGE[1])].tolist())


def feeder_ends(net: pp.pandapowerNet) -> list[int]:
    """Leaf buses of the MV graph: the feeder ends.

    The graph has the MV buses (nominal voltage in (1, 36] kV) and, as edges, the in-service lines
    and transformers not opened by a switch plus the closed bus-bus switches, between two MV
    buses. A feeder end is an MV bus with exactly one MV neighbour that is neither the slack bus
    nor fed by a transformer from a higher voltage (that is a feeder's root, not its end).

    Parameters
    ----------
    net : pandapowerNet
        The network.

    Returns
    -------
    list of int
        Bus indices, ascending.
    """
    mv = mv_buses(net)
    lines, trafos = closed_branches(net)
    slack = {int(b) for b in net.ext_grid.bus}
    nbr: dict[int, set[int]] = {b: set() for b in mv}
    roots = set(slack)
    for a, b in lines + trafos:
        if a in mv and b in mv:
            nbr[a].add(b)
            nbr[b].add(a)
    for hv, lv in trafos:
        if lv in mv and hv not in mv and float(net.bus.at[hv, "vn_kv"]) > MV_KV_RANGE[1]:
            roots.add(lv)
    return sorted(b for b, n in nbr.items() if len(n) == 1 and b not in roots)


def supplied_buses(net: pp.pandapowerNet, trafos: Sequence[int]) -> dict[int, set[int]]:
    """The buses each HV/MV transformer of ``trafos`` supplies (trafo index -> bus indices).

    In the graph of in-service buses joined by in-service lines and transformers not opened by
    a switch and closed bus-bus switches, without the transformers fed from an external grid
    and without the external grids' buses: the part its MV side is in (its substation's
    feeders). Two transformers whose MV sides meet share one part.

    Parameters
    ----------
    net : pandapowerNet
        The network.
    trafos : sequence of int
        Indices of HV/MV transformers (``net.trafo``).
    """
    lines, trafo_edges = closed_branches(net)
    slack = {int(b) for b in net.ext_grid.bus}
    subst = {(int(net.trafo.at[i, "hv_bus"]), int(net.trafo.at[i, "lv_bus"]))
             for i in oltc_candidates(net)}
    nbr: dict[int, set[int]] = {}
    for a, b in lines + [e for e in trafo_edges if e not in subst]:
        if a in slack or b in slack:
            continue
        nbr.setdefault(a, set()).add(b)
        nbr.setdefault(b, set()).add(a)
    out: dict[int, set[int]] = {}
    for i in trafos:
        start = int(net.trafo.at[i, "lv_bus"])
        seen = {start}
        todo = [start]
        while todo:
            for b in nbr.get(todo.pop(), ()):
                if b not in seen:
                    seen.add(b)
                    todo.append(b)
        out[int(i)] = seen
    return out


def oltc_candidates(net: pp.pandapowerNet) -> list[int]:
    """Transformers fed from a slack bus (HV side at an external grid), in service, closed.

    Parameters
    ----------
    net : pandapowerNet
        The network.
    """
    slack = {int(b) for b in net.ext_grid.bus}
    _, trafos = closed_branches(net)
    closed = set(trafos)
    t = net.trafo
    return [int(i) for i in t.index
            if int(t.at[i, "hv_bus"]) in slack and (int(t.at[i, "hv_bus"]),
                                                     int(t.at[i, "lv_bus"])) in closed]


def oltc_busbar(net: pp.pandapowerNet, trafo: int) -> int:
    """The bus a busbar relay on transformer ``trafo`` regulates: its LV bus, or, where that is
    the star point of a three-winding transformer's equivalent
    (:mod:`mvmpc.network.three_winding`: not an MV bus, no line, two legs leaving it), the MV
    bus of the leg from it with the highest nominal voltage (the MV winding's terminal).

    Parameters
    ----------
    net : pandapowerNet
        The network.
    trafo : int
        Index in ``net.trafo``.
    """
    lv = int(net.trafo.at[trafo, "lv_bus"])
    mv = mv_buses(net)
    if lv in mv:
        return lv
    t = _in_service(net.trafo)
    legs = t[(t.hv_bus == lv) & t.lv_bus.isin(list(mv))]
    lines, _ = closed_branches(net)
    # a star point: two legs leave it, no line reaches it (not an HV/HV transformer's bus)
    if len(t[t.hv_bus == lv]) != 2 or legs.empty or any(lv in e for e in lines):
        return lv
    vn = net.bus.vn_kv.astype(float)
    return int(max(legs.lv_bus, key=lambda b: (float(vn.at[int(b)]), -int(b))))


def network_parts(net: pp.pandapowerNet) -> dict[str, int]:
    """The part of the net (numbered from 0, table order of the first bus) every bus belongs to
    once the external grids' buses are taken out: one part per substation's feeders.

    Parameters
    ----------
    net : pandapowerNet
        The network.
    """
    slack = {int(b) for b in net.ext_grid.bus}
    lines, trafos = closed_branches(net)
    nbr: dict[int, set[int]] = {}
    for a, b in lines + trafos:
        if a not in slack and b not in slack:
            nbr.setdefault(a, set()).add(b)
            nbr.setdefault(b, set()).add(a)
    part: dict[str, int] = {}
    k = 0
    for start in net.bus.index:
        name = str(net.bus.at[start, "name"])
        if int(start) in slack or name in part:
            continue
        todo, seen = [int(start)], {int(start)}
        while todo:
            for b in nbr.get(todo.pop(), ()):
                if b not in seen:
                    seen.add(b)
                    todo.append(b)
        for b in seen:
            part[str(net.bus.at[b, "name"])] = k
        k += 1
    return part
