"""The network diagram coloured by the bus voltages (a slider over instants, a menu over runs)."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mvmpc.network import ControlSetup
from mvmpc.network.topology import MV_KV_RANGE, oltc_busbar
from mvmpc.report.html.common import (
    _DISTURBANCE_COLOUR,
    _MANIPULATED_COLOUR,
    _V_CMAX,
    _V_CMIN,
)
from mvmpc.report.html.figure_dict import _template_layout
from mvmpc.report.html.loading import (
    _Run,
)

N_INSTANTS = 9


@dataclass
class _Diagram:
    """Schematic positions of the MV network."""

    pos: dict[int, tuple[float, float]]
    name: dict[int, str]
    edges: list[tuple[int, int]]
    tree_edges: set[tuple[int, int]]
    oltc: tuple[int, int] | None
    feeder_ends: list[tuple[int, str]]


def _oltc_buses(net: Any, oltc_name: str | None) -> tuple[int, int] | None:
    trafo = net.trafo
    if not len(trafo):
        return None
    sel = trafo[trafo["name"] == oltc_name] if oltc_name else trafo.iloc[0:0]
    if not len(sel) and "tap_pos" in trafo:
        sel = trafo[trafo["tap_pos"].notna()]
    if not len(sel):  # the largest transformer
        big = int(np.argmax(trafo["sn_mva"].to_numpy())) if "sn_mva" in trafo else 0
        sel = trafo.iloc[[big]]
    row = sel.iloc[0]
    return int(row["hv_bus"]), oltc_busbar(net, sel.index[0])


def _schematic(net: Any, oltc_name: str | None) -> _Diagram:
    """x = distance from the MV busbar (km), y = a lane per feeder path, side branches outward.

    At a bus with several children the child with the larger subtree (tie: the lower index) goes
    on the parent's lane, the others on new lanes further out; feeders leaving the busbar are
    split above and below it. LV buses (below the MV level) and MV/LV transformers are left out.
    """
    bus = net.bus
    names = {int(i): str(n) for i, n in bus["name"].items()}
    oltc = _oltc_buses(net, oltc_name)
    if oltc is not None:
        hv, root = oltc
        mv_kv = float(bus.at[root, "vn_kv"])
    else:
        hv = None
        root = int(net.ext_grid["bus"].iloc[0])
        mv_kv = float(bus.at[root, "vn_kv"])
    # the busbar's level and up to the MV range's top: not the HV side, nor the star point of
    # a three-winding transformer's equivalent (at the HV voltage)
    vn = bus["vn_kv"].astype(float)
    mv = {int(i) for i in bus.index[(vn >= 0.999 * mv_kv)
                                    & (vn <= 1.001 * max(mv_kv, MV_KV_RANGE[1]))]}
    adj: dict[int, list[tuple[int, float]]] = {b: [] for b in mv}
    edges: list[tuple[int, int]] = []
    imp = net.get("impedance")
    rows = [(int(r["from_bus"]), int(r["to_bus"]), r) for _, r in net.line.iterrows()]
    if imp is not None:
        rows += [(int(r["from_bus"]), int(r["to_bus"]), r) for _, r in imp.iterrows()]
    sw = net.get("switch")
    if sw is not None and len(sw):  # closed bus-bus switches left by preparation (z_ohm > 0)
        bb = sw[(sw["et"] == "b") & sw["closed"].astype(bool)]
        rows += [(int(r["bus"]), int(r["element"]), r) for _, r in bb.iterrows()]
    for a, b, ln in rows:  # an impedance or a switch is a branch of no length
        if a in mv and b in mv and bool(ln.get("in_service", True)):
            length = float(ln.get("length_km", 0.0))
            adj[a].append((b, length))
            adj[b].append((a, length))
            edges.append((a, b))
    # breadth-first tree from the busbar
    parent: dict[int, int] = {}
    dist: dict[int, float] = {root: 0.0}
    order, queue = [root], deque([root])
    while queue:
        u = queue.popleft()
        for v, length in sorted(adj[u]):
            if v not in dist:
                dist[v], parent[v] = dist[u] + length, u
                order.append(v)
                queue.append(v)
    if "dist_km" in bus:
        for b in dist:
            d = bus.at[b, "dist_km"]
            if d is not None and np.isfinite(d):
                dist[b] = float(d)
    children: dict[int, list[int]] = {b: [] for b in dist}
    for v, u in parent.items():
        children[u].append(v)
    size: dict[int, int] = {}
    for b in reversed(order):
        size[b] = 1 + sum(size[c] for c in children[b])

    pos: dict[int, tuple[float, float]] = {}
    lanes = {1: 0, -1: 0}
    feeder_ends: list[tuple[int, str]] = []

    def place(b: int, y: float, side: int) -> int:
        pos[b] = (dist[b], y)
        kids = sorted(children[b])
        if not kids:
            return b
        main = max(kids, key=lambda c: (size[c], -c))
        end = place(main, y, side)
        for c in kids:
            if c != main:
                lanes[side] += side
                place(c, float(lanes[side]), side)
        return end

    pos[root] = (0.0, 0.0)
    heads = sorted(children[root])
    n_up = math.ceil(len(heads) / 2)
    for k, h in enumerate(heads):
        side = 1 if k < n_up else -1
        lanes[side] += side
        end = place(h, float(lanes[side]), side)
        feeder_ends.append((end, f"feeder {k + 1}"))
    # anything not reached from the busbar: a row of its own below
    stray = sorted(mv - set(pos) - ({hv} if hv is not None else set()))
    for k, b in enumerate(stray):
        pos[b] = (float(k), float(lanes[-1] - 1))
    max_x = max((p[0] for p in pos.values()), default=1.0)
    if hv is not None:
        pos[hv] = (-max(2.0, 0.08 * max_x), 0.0)
    tree = {(u, v) for v, u in parent.items()}
    return _Diagram(pos, names, edges, tree, oltc, feeder_ends)


def _pick_instants(runs: Sequence[_Run], instant_s: float | None) -> tuple[list[float], int]:
    t_max = max(float(r.frame["t_s"].iloc[-1]) for r in runs if r.frame is not None)
    t_min = min(float(r.frame["t_s"].iloc[0]) for r in runs if r.frame is not None)
    if instant_s is not None:
        if not (math.isfinite(instant_s) and t_min <= instant_s <= t_max):
            raise ValueError(f"instant_s={instant_s!r} is outside the runs' time span "
                             f"{t_min:g}–{t_max:g} s")
    grid = np.linspace(t_min, t_max, N_INSTANTS)
    instants = sorted({*(round(float(x), 1) for x in grid[:-1]), t_max,
                       *(() if instant_s is None else (float(instant_s),))})
    active = instants.index(float(instant_s)) if instant_s is not None else len(instants) - 1
    return instants, active


def _sample_index(t: np.ndarray, instant: float) -> int:
    return int(np.clip(np.searchsorted(t, instant + 1e-9, side="right") - 1, 0, t.size - 1))


def _v_colourscale() -> list[list[Any]]:
    def at(v: float) -> float:
        return (v - _V_CMIN) / (_V_CMAX - _V_CMIN)

    return [[0.0, "#2166ac"], [at(0.95), "#92c5de"], [at(1.0), "#f7f7f7"],
            [at(1.05), "#fddbc7"], [at(1.08), "#f4a582"], [at(1.1), "#b2182b"],
            [at(1.1) + 1e-6, "#67001f"], [1.0, "#40004b"]]


def _line_trace(dia: _Diagram) -> dict[str, Any]:
    """The lines: elbows for the tree (vertical at the parent, then along the child's lane)."""
    ex: list[float | None] = []
    ey: list[float | None] = []
    for a, b in dia.edges:
        (xa, ya), (xb, yb) = dia.pos[a], dia.pos[b]
        if (b, a) in dia.tree_edges:
            (xa, ya), (xb, yb) = (xb, yb), (xa, ya)
        if (a, b) in dia.tree_edges or (b, a) in dia.tree_edges:
            ex += [xa, xa, xb, None]
            ey += [ya, yb, yb, None]
        else:
            ex += [xa, xb, None]
            ey += [ya, yb, None]
    if dia.oltc is not None:
        (xh, yh), (xl, yl) = dia.pos[dia.oltc[0]], dia.pos[dia.oltc[1]]
        ex += [xh, xl, None]
        ey += [yh, yl, None]
    return {"type": "scatter", "x": ex, "y": ey, "mode": "lines",
            "line": {"color": "#8c8c8c", "width": 2}, "hoverinfo": "skip", "name": "lines",
            "showlegend": False}


def _dg_traces(net: Any, dia: _Diagram, manipulated: set[str]) -> list[dict[str, Any]]:
    """The DGs: triangles just above their bus, manipulated ones and disturbances apart."""
    sgen = net.sgen
    buses = sgen["bus"].astype(int).tolist()
    names = sgen["name"].astype(str).tolist()
    p_mw = sgen["p_mw"].astype(float).tolist()
    traces = []
    for role, colour, is_manip in (("manipulated (pf reference set by the MPC)",
                                    _MANIPULATED_COLOUR, True),
                                   ("measured disturbance", _DISTURBANCE_COLOUR, False)):
        gx, gy, gt, gh = [], [], [], []
        for b, name, p in zip(buses, names, p_mw, strict=True):
            if b not in dia.pos or (name in manipulated) != is_manip:
                continue
            gx.append(dia.pos[b][0])
            gy.append(dia.pos[b][1] + 0.3)
            gt.append(name)
            gh.append(f"{name} at {dia.name[b]}: {role}<br>P = {p:.3f} MW (nominal at this hour)")
        if gx:
            traces.append({
                "type": "scatter", "x": gx, "y": gy, "mode": "markers+text", "text": gt,
                "textposition": "top center", "textfont": {"size": 10, "color": colour},
                "hovertext": gh, "hoverinfo": "text",
                "marker": {"symbol": "triangle-up", "size": 12, "color": colour},
                "name": f"DG, {role}"})
    return traces


@dataclass
class _Buses:
    """The buses of the diagram in drawing order, with their labels and ring styles."""

    x: list[float]
    y: list[float]
    names: list[str]
    labels: list[str]
    custom: list[list[str]]
    sizes: list[int]
    line_w: list[float]
    line_c: list[str]


def _buses(dia: _Diagram, controlled: set[str]) -> _Buses:
    buses = [b for b in sorted(dia.pos) if dia.oltc is None or b != dia.oltc[0]] \
        + ([dia.oltc[0]] if dia.oltc is not None else [])
    names = [dia.name[b] for b in buses]
    special = {}
    if dia.oltc is not None:
        special = {dia.name[dia.oltc[0]]: f"{dia.name[dia.oltc[0]]} (HV)",
                   dia.name[dia.oltc[1]]: f"{dia.name[dia.oltc[1]]} busbar"}
    return _Buses(
        [dia.pos[b][0] for b in buses], [dia.pos[b][1] for b in buses], names,
        [f"<b>{n}</b>" if n in controlled else special.get(n, "") for n in names],
        [[n, " (controlled)" if n in controlled else ""] for n in names],
        [17 if n in controlled else 11 for n in names],
        [2.6 if n in controlled else 0.6 for n in names],
        ["black" if n in controlled else "#666" for n in names])


def _snapshots(run: _Run, names: Sequence[str], instants: Sequence[float],
               ) -> list[tuple[list[float], str]]:
    """Per instant: the buses' |V| (NaN where not recorded) and the OLTC's label."""
    df = run.frame
    if df is None:
        raise ValueError(f"run {run.name!r} has no time series to plot")
    t = df["t_s"].to_numpy(dtype=float)
    vm = df.reindex(columns=[f"vm_pu:{n}" for n in names]).to_numpy(dtype=float)
    taps = df["tap_pos"].to_numpy(dtype=float) if "tap_pos" in df else None
    out = []
    for instant in instants:
        i = _sample_index(t, instant)
        tap = float(taps[i]) if taps is not None else math.nan
        out.append(([round(float(x), 5) for x in vm[i]],
                    f"OLTC, tap {int(tap):+d}" if math.isfinite(tap) else "OLTC"))
    return out


def _run_traces(b: _Buses, v0: list[float], tap0: str, x_oltc: float | None, visible: bool,
                ) -> list[dict[str, Any]]:
    """One run's buses coloured by |V| (and the OLTC diamond), at the first shown instant."""
    traces = [{
        "type": "scatter", "x": b.x, "y": b.y, "mode": "markers+text", "text": b.labels,
        "textposition": "bottom center", "textfont": {"size": 11}, "customdata": b.custom,
        "hovertemplate": "%{customdata[0]}: |V| = %{marker.color:.4f} p.u.%{customdata[1]}"
                         "<extra></extra>",
        "marker": {"size": b.sizes, "color": v0, "colorscale": _v_colourscale(),
                   "cmin": _V_CMIN, "cmax": _V_CMAX,
                   "line": {"width": b.line_w, "color": b.line_c},
                   "colorbar": {"title": {"text": "|V| (p.u.)"}, "thickness": 14, "len": 0.9,
                                "tickvals": [0.9, 0.95, 1.0, 1.05, 1.1, 1.12]}},
        "name": "bus, colour |V|; black ring: controlled node", "visible": visible}]
    if x_oltc is not None:
        traces.append({
            "type": "scatter", "x": [x_oltc], "y": [0.0], "mode": "markers+text",
            "text": [tap0], "textposition": "top center",
            "hovertemplate": "%{text} (on-load tap changer of the HV/MV transformer)"
                             "<extra></extra>",
            "marker": {"symbol": "diamond", "size": 16, "color": "#ff7f0e",
                       "line": {"width": 1, "color": "black"}},
            "name": "OLTC", "visible": visible})
    return traces


def _network_figure(
    net: Any, oltc_name: str | None, setup: ControlSetup, runs: Sequence[_Run],
    instant_s: float | None, headline: str,
) -> dict[str, Any]:
    """The schematic network coloured by |V|: a menu picks the run, a slider the instant
    (a plotly figure dict, for :func:`_fig_html`)."""
    dia = _schematic(net, oltc_name)
    plotted = [r for r in runs if r.frame is not None]
    instants, active = _pick_instants(plotted, instant_s)
    b = _buses(dia, set(setup.controlled_nodes))
    data = [_line_trace(dia), *_dg_traces(net, dia, set(setup.manipulated_dgs))]
    annotations = [{"x": dia.pos[end][0], "y": dia.pos[end][1], "text": label,
                    "showarrow": False, "xanchor": "left", "xshift": 14,
                    "font": {"size": 11, "color": "#555"}} for end, label in dia.feeder_ends]
    # per run: the buses (coloured by |V|) and the OLTC, one pair visible at a time
    first = len(data)
    shown = {r.name: k for k, r in enumerate(plotted)}.get(headline, 0)
    x_oltc = 0.5 * (dia.pos[dia.oltc[0]][0]) if dia.oltc is not None else None
    per_run = [_snapshots(run, b.names, instants) for run in plotted]
    for k, snaps in enumerate(per_run):
        data += _run_traces(b, *snaps[active], x_oltc, k == shown)
    n_per_run = 2 if dia.oltc is not None else 1
    run_traces = list(range(first, len(data)))
    steps = []
    for j, instant in enumerate(instants):
        colours: list[Any] = []
        texts: list[Any] = []
        for snaps in per_run:
            v, tap_txt = snaps[j]
            colours.append(v)
            texts.append(b.labels)
            if n_per_run == 2:
                colours.append("#ff7f0e")
                texts.append([tap_txt])
        steps.append({"label": f"{instant:g} s", "method": "restyle",
                      "args": [{"marker.color": colours, "text": texts}, run_traces]})
    buttons = []
    for k, run in enumerate(plotted):
        vis = [True] * first + [False] * (len(data) - first)
        for q in range(n_per_run):
            vis[first + n_per_run * k + q] = True
        buttons.append({"label": run.name, "method": "restyle", "args": [{"visible": vis}]})
    if len(buttons) > 1:
        annotations.append({"text": "run:", "x": 0.0, "y": 1.16, "xref": "paper",
                            "yref": "paper", "showarrow": False, "xanchor": "left",
                            "yanchor": "bottom"})
    lane_ys = [p[1] for p in dia.pos.values()]
    layout = {
        "template": _template_layout(), "height": 560,
        "margin": {"l": 30, "r": 30, "t": 70, "b": 150},
        "xaxis": {"title": {"text": "distance from the MV busbar (km)"}, "zeroline": False},
        "yaxis": {"visible": False, "range": [min(lane_ys) - 0.8, max(lane_ys) + 0.9]},
        "legend": {"orientation": "h", "x": 0.0, "y": -0.14, "xanchor": "left"},
        "hovermode": "closest", "annotations": annotations,
        "updatemenus": [
            {"buttons": buttons, "active": shown, "x": 0.07, "y": 1.13, "xanchor": "left",
             "yanchor": "bottom", "showactive": True, "direction": "down"}]
        if len(buttons) > 1 else [],
        "sliders": [
            {"active": active, "steps": steps, "x": 0.0, "len": 1.0, "y": -0.26,
             "currentvalue": {"prefix": "voltages at t = ", "font": {"size": 13}},
             "pad": {"t": 10}}],
    }
    return {"data": data, "layout": layout}
