"""The Pareto front of a comparison, drawn: a PNG per run (matplotlib) and a plotly panel for
``report.html``.

``compare`` computes the front (:func:`mvmpc.studies.verdict.pareto_front`) and records it in
``compare.json`` under ``pareto``: ``objectives`` (``[{"column", "label"}]``, all minimised),
``candidate`` (the verdict's) and ``rows`` (per run and strategy: the objectives, ``assessed``,
``on_front``, ``dominated_by``). This module only reads those rows, so a report can be rebuilt from
the folder.

Each picture has two views of the same run: the violation integral against the DG reactive energy
(front members filled and named, dominated strategies hollow and grey, the candidate with a black
edge), and every objective side by side, each scaled to [0, 1] over the run's assessed strategies
(0 = the best value in the run), one line per strategy: a front member is a line no other line lies
on or below everywhere.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["PARETO_CAPTION", "front_frame", "pareto_figure", "pareto_table_html",
           "plot_pareto_png"]

PARETO_CAPTION = (
    '<h3>Pareto front per run</h3><p class="caption">Over the violation integral, the DG '
    "reactive energy, the network losses and the tap operations, all minimised: a strategy is on "
    "the front when no other strategy of the run is at least as good in all four and better in "
    "one (violation integrals within 1e-9 p.u.·s count as equal; failed runs are left out). Left: "
    "violation integral against reactive energy, front members filled and named, the verdict's "
    "candidate with a black edge. Right: the four objectives, each scaled to [0, 1] over the run "
    "(0 = best), one line per strategy.</p>"
)
"""Caption of the report's Pareto panel."""

_LABELS = {"violation_integral_pus": "violation integral (p.u.·s)",
           "dg_q_energy_mvarh": "DG reactive energy (Mvarh)",
           "losses_mwh": "losses (MWh)", "tap_operations": "tap operations"}


def front_frame(info: Mapping[str, Any] | None) -> tuple[pd.DataFrame, list[str], list[str],
                                                         str | None] | None:
    """(rows, objective columns, their labels, candidate) from ``compare.json``'s ``pareto``;
    None when the folder has no front (an older compare).

    Parameters
    ----------
    info : mapping or None
        ``compare.json``'s content.
    """
    p = (info or {}).get("pareto")
    if not isinstance(p, Mapping) or not p.get("rows"):
        return None
    objs = [o for o in p.get("objectives", []) if isinstance(o, Mapping) and "column" in o]
    cols = [str(o["column"]) for o in objs]
    labels = [str(o.get("label") or _LABELS.get(o["column"], o["column"])) for o in objs]
    rows = pd.DataFrame(list(p["rows"]))
    if not cols or not {"run", "strategy", "on_front", *cols} <= set(rows.columns):
        return None
    for c in cols:
        rows[c] = pd.to_numeric(rows[c], errors="coerce")
    rows["on_front"] = rows["on_front"].astype(bool)
    if "assessed" not in rows:
        rows["assessed"] = np.isfinite(rows[cols].to_numpy(dtype=float)).all(axis=1)
    if "dominated_by" not in rows:
        rows["dominated_by"] = ""
    rows["dominated_by"] = rows["dominated_by"].fillna("").astype(str)
    cand = p.get("candidate")
    return rows, cols, labels, str(cand) if cand else None


def _scaled(sub: pd.DataFrame, cols: Sequence[str]) -> np.ndarray:
    """Each objective scaled to [0, 1] over the assessed rows (0 = best; 0 where all equal)."""
    v = sub[list(cols)].to_numpy(dtype=float)
    ok = sub["assessed"].to_numpy(dtype=bool)
    out = np.full(v.shape, np.nan)
    if not ok.any():
        return out
    lo, hi = v[ok].min(axis=0), v[ok].max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    out[ok] = (v[ok] - lo) / span
    return out


def _cell(x: float, col: str) -> str:
    if not math.isfinite(x):
        return "–"
    return str(round(x)) if col == "tap_operations" else f"{x:.4g}"


# --------------------------------------------------------------------------------------------
# PNG
# --------------------------------------------------------------------------------------------


def plot_pareto_png(info: Mapping[str, Any], run: str, path: str | Path) -> Path | None:
    """``pareto_<run>.png``: the two views of the module docstring; None without a front.

    Parameters
    ----------
    info : mapping
        ``compare.json``'s content.
    run : str
        The run's name.
    path : str or Path
        The PNG file.
    """
    parsed = front_frame(info)
    if parsed is None:
        return None
    rows, cols, labels, cand = parsed
    sub = rows[rows.run == run].reset_index(drop=True)
    if sub.empty:
        return None
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12.0, 4.8))
    FigureCanvasAgg(fig)
    ax, par = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.2]})
    cmap = matplotlib.colormaps["tab10"]
    x, y = sub[cols[0]].to_numpy(dtype=float), sub[cols[1]].to_numpy(dtype=float)
    scaled = _scaled(sub, cols)
    k = 0
    for i, r in sub.iterrows():
        edge = "black" if r.strategy == cand else "none"
        if r.on_front:
            c = cmap(k % 10)
            k += 1
            ax.scatter(x[i], y[i], s=70, color=c, edgecolors=edge, linewidths=1.6, zorder=3)
            ax.annotate(str(r.strategy), (x[i], y[i]), textcoords="offset points",
                        xytext=(5, 4), fontsize=8)
            par.plot(range(len(cols)), scaled[i], color=c, lw=2.0, marker="o",
                     label=str(r.strategy))
        elif r.assessed:
            ax.scatter(x[i], y[i], s=30, facecolors="none",
                       edgecolors="black" if r.strategy == cand else "0.6", zorder=2)
            par.plot(range(len(cols)), scaled[i], color="0.75", lw=0.9, zorder=1)
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_title(f"{run}: Pareto front (filled)", fontsize=10)
    ax.grid(True, alpha=0.35)
    par.set_xticks(range(len(cols)), labels, fontsize=8)
    par.set_ylabel("scaled over the run (0 = best)")
    par.set_ylim(-0.05, 1.05)
    par.grid(True, alpha=0.35)
    par.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    par.set_title("every objective (grey: dominated)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    return path


# --------------------------------------------------------------------------------------------
# report.html
# --------------------------------------------------------------------------------------------


def pareto_table_html(info: Mapping[str, Any] | None) -> str:
    """The front members of every run as an HTML table ("" without a front).

    Parameters
    ----------
    info : mapping or None
        ``compare.json``'s content.
    """
    parsed = front_frame(info)
    if parsed is None:
        return ""
    rows, cols, labels, cand = parsed
    head = "".join(f"<th>{html.escape(h)}</th>" for h in ("run", "strategy", *labels))
    body = []
    for _, r in rows[rows.on_front].iterrows():
        name = html.escape(str(r.strategy))
        if r.strategy == cand:
            name = f"<strong>{name}</strong>"
        cells = "".join(f'<td class="num">{_cell(float(r[c]), c)}</td>' for c in cols)
        body.append(f"<tr><td>{html.escape(str(r.run))}</td><td>{name}</td>{cells}</tr>")
    return (f'<table class="kpi pareto"><thead><tr>{head}</tr></thead><tbody>'
            + "".join(body) + "</tbody></table>")


def pareto_figure(info: Mapping[str, Any] | None, colours: Mapping[str, str] | None = None,
                  *, template: str = "plotly_white") -> Any:
    """The plotly panel: per run (one row each) the two views of the module docstring; None
    without a front in ``info``.

    Parameters
    ----------
    info : mapping or None
        ``compare.json``'s content.
    colours : mapping of str to str, optional
        Colour of each strategy.
    template : str
        The plotly template.
    """
    parsed = front_frame(info)
    if parsed is None:
        return None
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    rows, cols, labels, cand = parsed
    runs = list(dict.fromkeys(rows.run))
    colours = dict(colours or {})
    titles = [t for r in runs for t in (f"{r}: {labels[0]} against {labels[1]}",
                                        f"{r}: every objective, scaled (0 = best)")]
    fig = make_subplots(rows=len(runs), cols=2, subplot_titles=titles, horizontal_spacing=0.1,
                        vertical_spacing=min(0.12, 0.5 / max(len(runs), 1)))
    for k, run in enumerate(runs, start=1):
        sub = rows[rows.run == run].reset_index(drop=True)
        scaled = _scaled(sub, cols)
        for i, r in sub.iterrows():
            if not r.assessed:
                continue
            s = str(r.strategy)
            front = bool(r.on_front)
            colour = colours.get(s, "#1f77b4") if front else "#b0b0b0"
            hover = "<br>".join(f"{lab}: {_cell(float(r[c]), c)}"
                                for c, lab in zip(cols, labels, strict=True))
            hover += ("<br>on the Pareto front" if front else
                      f"<br>dominated by {html.escape(r.dominated_by)}")
            fig.add_trace(go.Scatter(
                x=[r[cols[0]]], y=[r[cols[1]]], mode="markers+text" if front else "markers",
                text=[s] if front else None, textposition="top right", name=s, legendgroup=s,
                showlegend=False,
                marker={"size": 12 if front else 8, "color": colour if front else "white",
                        "line": {"color": "black" if s == cand else colour,
                                 "width": 2 if s == cand else 1}},
                hovertemplate=f"<b>{html.escape(s)}</b><br>{hover}<extra></extra>"),
                row=k, col=1)
            fig.add_trace(go.Scatter(
                x=labels, y=scaled[i].tolist(), mode="lines+markers", name=s, legendgroup=s,
                showlegend=False, line={"color": colour, "width": 2.5 if front else 1},
                customdata=[[_cell(float(r[c]), c)] for c in cols],
                hovertemplate=f"<b>{html.escape(s)}</b> %{{x}}: %{{customdata[0]}}"
                              "<extra></extra>"),
                row=k, col=2)
        fig.update_xaxes(title_text=labels[0], row=k, col=1)
        fig.update_yaxes(title_text=labels[1], row=k, col=1)
        fig.update_yaxes(range=[-0.05, 1.05], row=k, col=2)
    fig.update_annotations(font_size=12)
    fig.update_layout(template=template, height=330 * len(runs) + 100, hovermode="closest",
                      margin={"l": 60, "r": 30, "t": 60, "b": 50})
    return fig
