"""The comparison page's interactive figures: KPI bars per run and strategy, the traces."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.network import control_setup
from mvmpc.report.html.common import (
    _BAND_LINE,
    _esc,
)
from mvmpc.report.html.compare_data import (
    COMPARE_CHARTS,
    _Comparison,
    _strategy_colours,
    _strategy_labels,
)
from mvmpc.report.html.figure_dict import _FigureDict, _template_layout
from mvmpc.report.html.signals import _held_xy, _xy


def _bar_trace(cmp: _Comparison, sub: pd.DataFrame, s: str, chart: tuple[str, str, str],
               first: bool, colour: str, label: str) -> dict[str, Any]:
    """The bars of strategy ``s`` for one KPI, one per run (None where it did not run)."""
    col, title, spec = chart
    vals, status = [], []
    for r in cmp.runs:
        if (r, s) in sub.index:
            v = pd.to_numeric(sub.at[(r, s), col], errors="coerce")
            vals.append(None if pd.isna(v) else float(v))
            status.append(str(sub.at[(r, s), "status"]) if "status" in sub else "")
        else:
            vals.append(None)
            status.append("not run")
    return {"type": "bar", "x": list(cmp.runs), "y": vals, "name": s, "legendgroup": s,
            "showlegend": first, "marker": {"color": colour},
            "customdata": [[st, label] for st in status],
            "hovertemplate": f"<b>{_esc(s)}</b> %{{customdata[1]}}<br>%{{x}}: "
                             f"%{{y:{spec}}} — {_esc(title)}<br>status %{{customdata[0]}}"
                             "<extra></extra>"}


def _kpi_bars_figure(cmp: _Comparison) -> dict[str, Any] | None:
    """One panel per :data:`COMPARE_CHARTS` KPI: bars per run, grouped by strategy (a plotly
    figure dict)."""
    charts = [c for c in COMPARE_CHARTS if c[0] in cmp.table]
    if not charts:
        return None
    n_cols = 2 if len(charts) > 1 else 1
    n_rows = math.ceil(len(charts) / n_cols)
    row_h, gap = 300, 80
    total = n_rows * row_h + (n_rows - 1) * gap + 150
    fig = _FigureDict.grid(n_rows, n_cols, subplot_titles=[c[1] for c in charts],
                           vertical_spacing=gap / total, horizontal_spacing=0.08)
    colours = _strategy_colours(cmp.strategies)
    labels = _strategy_labels(cmp)
    sub = cmp.table.set_index(["run", "strategy"])
    sub = sub[~sub.index.duplicated(keep="last")]
    for s in cmp.strategies:
        for k, chart in enumerate(charts):
            fig.add(_bar_trace(cmp, sub, s, chart, k == 0, colours[s], labels.get(s, "")),
                    row=k // n_cols + 1, col=k % n_cols + 1)
    axes = [f"yaxis{'' if i == 0 else i + 1}" for i in range(len(charts))]
    buttons = [{"label": kind, "method": "relayout",
                "args": [{f"{ax}.type": kind for ax in axes}]} for kind in ("linear", "log")]
    layout = fig.layout
    for note in layout.get("annotations", []):
        note["font"]["size"] = 13
    layout.update(
        template=_template_layout(), height=total, barmode="group", bargap=0.18,
        bargroupgap=0.04, margin={"l": 60, "r": 200, "t": 90, "b": 50}, hovermode="closest",
        legend={"title": {"text": "strategy"}, "x": 1.01, "xanchor": "left", "y": 1.0},
        updatemenus=[{"type": "buttons", "direction": "right", "buttons": buttons,
                      "x": 0.0, "xanchor": "left", "y": 1.0 + 70 / total, "yanchor": "bottom",
                      "showactive": True, "active": 0}],
    )
    layout.setdefault("annotations", []).append({
        "text": "y axes:", "x": -0.055, "y": 1.0 + 78 / total, "xref": "paper",
        "yref": "paper", "showarrow": False, "xanchor": "left", "yanchor": "bottom"})
    return fig.to_dict()


def _band(cmp: _Comparison) -> tuple[float, float]:
    band = (cmp.info or {}).get("band_pu")
    if isinstance(band, list | tuple) and len(band) == 2 and all(
            isinstance(b, int | float) for b in band):
        return float(band[0]), float(band[1])
    setup = control_setup()
    return float(setup.v_min_pu), float(setup.v_max_pu)


def _trace_rows(frame: pd.DataFrame) -> list[tuple[str, str, int]]:
    """The panels of a run's overlay: (column, title, height in px)."""
    worst = ""
    if "worst_node" in frame and frame["worst_node"].notna().any():
        worst = str(frame["worst_node"].dropna().iloc[0])
    rows: list[tuple[str, str, int]] = []
    if "v_n18_pu" in frame and frame["v_n18_pu"].notna().any():
        rows.append(("v_n18_pu", "N18 voltage |V| (p.u.), all strategies; band dash-dotted",
                     320))
    if worst and worst != "N18" and "v_worst_pu" in frame and frame["v_worst_pu"].notna().any():
        rows.append(("v_worst_pu", f"{worst} voltage |V| (p.u.): the run's worst MV bus "
                                   "(largest violation integral over the strategies)", 320))
    per_oltc = [c for c in frame.columns if str(c).startswith("tap_pos:")
                and frame[c].notna().any()]
    if per_oltc:  # several OLTCs: one panel per substation
        for c in per_oltc:
            rows.append((c, f"tap position of {c.split(':', 1)[1]} (higher = lower voltage "
                            "behind it)", 170))
    elif "tap_pos" in frame and frame["tap_pos"].notna().any():
        rows.append(("tap_pos", "OLTC tap position (higher = lower MV busbar voltage)", 170))
    return rows


def _traces_figure(cmp: _Comparison, run: str, frame: pd.DataFrame) -> dict[str, Any] | None:
    """N18, the run's worst MV bus and the tap position of every strategy, one time axis (a
    plotly figure dict)."""
    v_min, v_max = _band(cmp)
    rows = _trace_rows(frame)
    if not rows:
        return None
    gap = 62
    total = sum(h for _, _, h in rows) + gap * (len(rows) - 1) + 110
    fig = _FigureDict.grid(len(rows), shared_xaxes=True,
                           vertical_spacing=gap / total if len(rows) > 1 else 0.0,
                           row_heights=[h for _, _, h in rows],
                           subplot_titles=[title for _, title, _ in rows])
    colours = _strategy_colours(cmp.strategies)
    t_all: list[float] = []
    for r, (col, _title, _h) in enumerate(rows, start=1):
        plotted = []
        for s in cmp.strategies:
            df = frame[frame["strategy"] == s]
            if df.empty:
                continue
            t = df["t_s"].to_numpy(dtype=float)
            y = df[col].to_numpy(dtype=float)
            if not np.isfinite(y).any():
                continue
            t_all += [float(t[0]), float(t[-1])]
            line = {"color": colours[s], "width": 2.2 if s.startswith("mpc") else 1.4,
                    "dash": "dash" if s.endswith("exact") else None}
            if col.startswith("tap_pos"):
                fig.scatter(r, **_held_xy(t, y, dropna=True), name=s, legendgroup=s,
                            showlegend=r == 1, mode="lines", line=line,
                            hovertemplate=f"{_esc(s)}: tap %{{y:.0f}}<extra></extra>")
            else:
                plotted.append(y)
                fig.scatter(r, **_xy(t, y), name=s, legendgroup=s, showlegend=r == 1,
                            mode="lines", line=line,
                            hovertemplate=f"{_esc(s)}: %{{y:.4f}} p.u.<extra></extra>")
        if col.startswith("tap_pos"):
            fig.yaxis(r)["dtick"] = 1
        elif plotted:
            for level in (v_min, v_max):
                fig.hline(r, level, _BAND_LINE)
            fig.yaxis(r)["range"] = _near_band_range(plotted, v_min, v_max)
    fig.scatter(1, x=[None], y=[None], mode="lines", name=f"band {v_min:g}–{v_max:g}",
                line=_BAND_LINE, legendgroup="band")
    layout = fig.layout
    for axis in fig.xaxes():
        axis["showticklabels"] = True
        if t_all:
            axis["range"] = [min(t_all), max(t_all)]
    layout["xaxis" if len(rows) == 1 else f"xaxis{len(rows)}"]["title"] = {"text": "t (s)"}
    for note in layout.get("annotations", []):
        note["font"]["size"] = 12
        note.update(xanchor="left", x=0.0)
    layout.update(template=_template_layout(), height=total, hovermode="x unified",
                  margin={"l": 60, "r": 190, "t": 40, "b": 50}, uirevision=run,
                  legend={"x": 1.01, "xanchor": "left", "y": 1.0, "font": {"size": 11},
                          "title": {"text": "strategy"}})
    return fig.to_dict()


def _near_band_range(values: Iterable[np.ndarray], v_min: float, v_max: float) -> list[float]:
    """The range of the values, widened to a band limit they come within 0.03 p.u. of."""
    arr = np.concatenate([np.asarray(v, dtype=float).ravel() for v in values])
    arr = arr[np.isfinite(arr)]
    lo, hi = (float(arr.min()), float(arr.max())) if arr.size else (v_min, v_max)
    if hi > v_max - 0.03:
        hi = max(hi, v_max)
    if lo < v_min + 0.03:
        lo = min(lo, v_min)
    pad = max(0.004, 0.04 * (hi - lo))
    return [lo - pad, hi + pad]
