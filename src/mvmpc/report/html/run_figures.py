"""The interactive figure of one run: voltages per feeder, DG pf references and Q, slacks, taps."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.network import ControlSetup
from mvmpc.report.html.common import (
    _BAND_LINE,
    _DG_COLOURS,
    _NODE_COLOURS,
    _TAP_COLOURS,
    _esc,
)
from mvmpc.report.html.figure_dict import (
    _FigureDict,
    _template_layout,
)
from mvmpc.report.html.loading import (
    _Run,
)
from mvmpc.report.html.signals import (
    _held_xy,
    _xy,
)


def _columns(df: pd.DataFrame, prefix: str) -> list[str]:
    return [c[len(prefix):] for c in df.columns if c.startswith(prefix)]


def _feeder_of(node: str, bus_feeder: Mapping[str, int]) -> int:
    if node in bus_feeder:
        return int(bus_feeder[node])
    from mvmpc.report.kpis import node_feeder

    try:
        return node_feeder(node)
    except ValueError:
        return 0


def _voltage_nodes(df: pd.DataFrame, setup: ControlSetup) -> list[str]:
    nodes = [n for n in setup.controlled_nodes if f"vm_pu:{n}" in df]
    if nodes:
        return nodes
    # not the benchmark: at most a dozen recorded buses, evenly picked
    buses = _columns(df, "vm_pu:")
    step = max(1, math.ceil(len(buses) / 12))
    return buses[::step]


def _finite(df: pd.DataFrame, col: str) -> bool:
    return col in df and bool(np.isfinite(df[col].to_numpy(dtype=float)).any())


def _voltage_range(values: Iterable[np.ndarray], v_min: float, v_max: float) -> list[float]:
    arr = np.concatenate([np.asarray(v, dtype=float).ravel() for v in values])
    arr = arr[np.isfinite(arr)]
    lo = float(arr.min()) if arr.size else v_min
    hi = float(arr.max()) if arr.size else v_max
    hi = max(hi, v_max) + 0.004
    lo = lo - 0.004
    if lo < v_min + 0.03:
        lo = min(lo, v_min - 0.004)
    return [lo, hi]



@dataclass
class _Panels:
    """What one run's figure draws: its panels (kind, title, height in px) and the signals."""

    t: np.ndarray
    groups: dict[int, list[str]]
    pf_dgs: list[str]
    q_dgs: list[str]
    dg_colour: dict[str, str]
    manipulated: set[str]
    taps: list[str]
    rows: list[tuple[str, str, int]]


def _panels(df: pd.DataFrame, setup: ControlSetup, bus_feeder: Mapping[str, int],
            v_min: float, v_max: float) -> _Panels:
    """The panels of a run's figure, from the columns its time series records."""
    groups: dict[int, list[str]] = {}
    for n in _voltage_nodes(df, setup):
        groups.setdefault(_feeder_of(n, bus_feeder), []).append(n)
    dgs = sorted(set(_columns(df, "q_mvar:")) | set(_columns(df, "pf_ref:")),
                 key=lambda s: (len(s), s))
    pf_dgs = [g for g in dgs if _finite(df, f"pf_ref:{g}")]
    if "eps1" in df and any(g in setup.manipulated_dgs for g in pf_dgs):
        # closed loop: the references the MPC sets (the others stay at their fixed value)
        pf_dgs = [g for g in pf_dgs if g in setup.manipulated_dgs]
    q_dgs = [g for g in dgs if _finite(df, f"q_mvar:{g}")]
    rows: list[tuple[str, str, int]] = []
    for f in sorted(groups):
        label = f"Feeder {f}" if f else "Busbar"
        rows.append((f"v{f}", f"{label}: controlled-node voltages |V| (p.u.), references "
                              f"dashed, band {v_min:g}/{v_max:g} dash-dotted", 300))
    if pf_dgs:
        rows.append(("pf", "DG power-factor references (absorbing)", 210))
    if q_dgs:
        rows.append(("q", "DG reactive power Q (Mvar, + injected)", 210))
    if _finite(df, "eps1") or _finite(df, "eps2"):
        rows.append(("eps", "MPC slacks: ε1 (lower bound), ε2 (upper bound) (p.u.)", 170))
    taps = [c for c in df.columns if str(c).startswith("tap_pos:")]
    if taps:  # several OLTCs: one line per substation
        rows.append(("tap", "OLTC tap positions, one per substation (higher = lower MV busbar "
                            "voltage)", 170))
    elif "tap_pos" in df:
        rows.append(("tap", "OLTC tap position (higher = lower MV busbar voltage)", 150))
    return _Panels(df["t_s"].to_numpy(dtype=float), groups, pf_dgs, q_dgs,
                   {g: _DG_COLOURS[i % len(_DG_COLOURS)] for i, g in enumerate(dgs)},
                   set(setup.manipulated_dgs), taps, rows)


def _voltage_traces(fig: _FigureDict, r: int, df: pd.DataFrame, p: _Panels, nodes: list[str],
                    v_min: float, v_max: float, common: dict[str, Any]) -> None:
    """One feeder's controlled voltages, their references (dashed) and the band."""
    plotted = []
    for i, n in enumerate(nodes):
        colour = _NODE_COLOURS[i % len(_NODE_COLOURS)]
        v = df[f"vm_pu:{n}"].to_numpy(dtype=float)
        plotted.append(v)
        fig.scatter(r, **_xy(p.t, v), name=n, legendgroup=f"{r}:{n}", mode="lines",
                    line={"color": colour, "width": 1.6},
                    hovertemplate="%{y:.4f} p.u.", **common)
        if _finite(df, f"v_ref:{n}"):
            ref = df[f"v_ref:{n}"].to_numpy(dtype=float)
            plotted.append(ref)
            fig.scatter(r, **_held_xy(p.t, ref), name=f"{n} ref", legendgroup=f"{r}:{n}",
                        showlegend=False, mode="lines",
                        line={"color": colour, "width": 1.1, "dash": "dash"},
                        hovertemplate="ref %{y:.4f} p.u.", **common)
    for level in (v_min, v_max):
        fig.hline(r, level, _BAND_LINE)
    if len(plotted) > len(nodes):
        fig.scatter(r, x=[None], y=[None], mode="lines", name="reference",
                    line={"color": "grey", "dash": "dash"}, **common)
    fig.scatter(r, x=[None], y=[None], mode="lines", name=f"band {v_min:g}–{v_max:g}",
                line=_BAND_LINE, **common)
    fig.yaxis(r)["range"] = _voltage_range(plotted, v_min, v_max)


def _dg_traces(fig: _FigureDict, r: int, kind: str, df: pd.DataFrame, p: _Panels,
               setup: ControlSetup, common: dict[str, Any]) -> None:
    """The DGs' power-factor references (``kind="pf"``) or reactive powers (``"q"``)."""
    if kind == "pf":
        for g in p.pf_dgs:
            role = "manipulated" if g in p.manipulated else "fixed"
            fig.scatter(r, **_held_xy(p.t, df[f"pf_ref:{g}"].to_numpy(dtype=float)),
                        name=f"{g} ({role})", legendgroup=f"{r}:{g}", mode="lines",
                        line={"color": p.dg_colour[g], "width": 1.5},
                        hovertemplate="pf %{y:.4f}", **common)
        fig.yaxis(r)["range"] = [min(setup.pf_min, 0.6) - 0.02, 1.01]
        return
    for g in p.q_dgs:
        dash = None if g in p.manipulated else "dot"
        fig.scatter(r, **_xy(p.t, df[f"q_mvar:{g}"].to_numpy(dtype=float)),
                    name=g if g in p.manipulated else f"{g} (disturbance)",
                    legendgroup=f"{r}:{g}", mode="lines",
                    line={"color": p.dg_colour[g], "width": 1.5, "dash": dash},
                    hovertemplate="%{y:.3f} Mvar", **common)


def _slack_traces(fig: _FigureDict, r: int, df: pd.DataFrame, p: _Panels,
                  common: dict[str, Any]) -> None:
    for col, colour, label in (("eps1", "#1f77b4", "ε1 (lower)"),
                               ("eps2", "#d62728", "ε2 (upper)")):
        if col in df:
            fig.scatter(r, **_held_xy(p.t, df[col].to_numpy(dtype=float), dropna=True),
                        name=label, mode="lines", line={"color": colour, "width": 1.5},
                        hovertemplate="%{y:.2e} p.u.", **common)
    fig.yaxis(r)["exponentformat"] = "e"


def _tap_traces(fig: _FigureDict, r: int, df: pd.DataFrame, p: _Panels,
                common: dict[str, Any]) -> None:
    cols = [(c, c.split(":", 1)[1]) for c in p.taps] or [("tap_pos", "tap")]
    for j, (col, label) in enumerate(cols):
        fig.scatter(r, **_held_xy(p.t, df[col].to_numpy(dtype=float)), name=label,
                    mode="lines", line={"color": _TAP_COLOURS[j % len(_TAP_COLOURS)],
                                        "width": 1.8},
                    hovertemplate=f"{_esc(label)}: tap %{{y:.0f}}<extra></extra>"
                    if p.taps else "tap %{y:.0f}", **common)
    fig.yaxis(r)["dtick"] = 1


def _finish_layout(fig: _FigureDict, p: _Panels, total: int, uirevision: str) -> None:
    """One legend per panel beside it, the shared time axis, titles, template and size."""
    layout = fig.layout
    n = len(p.rows)
    for r in range(1, n + 1):
        layout["legend" if r == 1 else f"legend{r}"] = {
            "x": 1.01, "xanchor": "left", "y": fig.yaxis(r)["domain"][1], "yanchor": "top",
            "font": {"size": 11}, "tracegroupgap": 0, "bgcolor": "rgba(255,255,255,0)"}
    for axis in fig.xaxes():
        axis["showticklabels"] = True
        if p.t.size:
            axis["range"] = [float(p.t[0]), float(p.t[-1])]
    layout["xaxis" if n == 1 else f"xaxis{n}"]["title"] = {"text": "t (s)"}
    for note in layout.get("annotations", []):
        note.setdefault("font", {})["size"] = 12
        note["xanchor"] = "left"
        note["x"] = 0.0
    layout.update(template=_template_layout(), height=total,
                  margin={"l": 60, "r": 170, "t": 40, "b": 50}, hovermode="x unified",
                  uirevision=uirevision)


def _run_figure(
    run: _Run, setup: ControlSetup, bus_feeder: Mapping[str, int], v_min: float, v_max: float
) -> dict[str, Any]:
    """One figure per run: voltages per feeder, DG pf references and Q, slacks, tap position.

    Returned as a plotly figure dict (:class:`_FigureDict`), for :func:`_fig_html`.
    """
    df = run.frame
    if df is None:
        raise ValueError(f"run {run.name!r} has no time series to plot")
    p = _panels(df, setup, bus_feeder, v_min, v_max)
    gap = 62
    total = sum(h for _, _, h in p.rows) + gap * (len(p.rows) - 1) + 120
    fig = _FigureDict.grid(len(p.rows), shared_xaxes=True, vertical_spacing=gap / total,
                           row_heights=[h for _, _, h in p.rows],
                           subplot_titles=[title for _, title, _ in p.rows])
    for r, (kind, _title, _h) in enumerate(p.rows, start=1):
        common = {"legend": "legend" if r == 1 else f"legend{r}"}
        if kind.startswith("v"):
            _voltage_traces(fig, r, df, p, p.groups[int(kind[1:])], v_min, v_max, common)
        elif kind in ("pf", "q"):
            _dg_traces(fig, r, kind, df, p, setup, common)
        elif kind == "eps":
            _slack_traces(fig, r, df, p, common)
        elif kind == "tap":
            _tap_traces(fig, r, df, p, common)
    _finish_layout(fig, p, total, run.name)
    return fig.to_dict()
