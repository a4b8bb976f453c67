"""A single self-contained, interactive HTML page of an mvmpc output folder.

:func:`write_html_report` reads the folder written by ``mvmpc reproduce`` (``summary.json``, one
folder per run with ``timeseries.csv``, ``report.md``, ``identification.json``, the model file,
``fig*.png``), by ``mvmpc compare`` (``compare.csv``; see below) or by ``mvmpc simulate``
(``timeseries.csv`` and ``run.json``) and writes ``report.html`` beside them:

* a schematic diagram of the network coloured by the bus voltages at a chosen instant (a slider
  picks the instant, a menu the run), the DGs and the OLTC marked, the controlled nodes labelled;
* per run: the controlled voltages per feeder with their references and the voltage band, the DG
  power-factor references and reactive powers, the MPC slacks and the tap position, on one shared
  time axis (zooming one panel zooms all);
* the KPI table, sortable by clicking a column header;
* the paper's statements beside what the reproduction shows (``report.md``, rendered);
* what produced it: versions, configuration, seeds, model file.

For a comparison folder (:data:`COMPARE_SECTIONS`) the page has the machine-generated verdict
(from ``compare.md``, else ``compare.json``), every row of ``compare.csv`` in a sortable table,
bar charts of the main KPIs (:data:`COMPARE_CHARTS`) per run grouped by strategy, per run the
N18 voltage, the run's worst MV bus voltage and the tap position of every strategy overlaid on one
zoomable time axis (from ``compare_traces.csv``; without it the static ``n18_<run>.png`` is
embedded), and the provenance ``compare.json`` records (versions, date, runs, strategies and their
settings).

The page opens offline: plotly.js is embedded once in the page (no CDN, no external font, style
sheet or script); plots are plotly figures, the only hand-written JavaScript records script errors
into ``<pre id="js-errors">`` (so a headless browser can check that the page ran cleanly) and sorts
the KPI table. Time series longer than :data:`MAX_POINTS` samples are thinned per trace
(min/max per bucket, so peaks survive); held signals (references, slacks, tap) keep only their
change points, which is exact for a zero-order-hold signal drawn as steps.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import html
import itertools
import json
import math
import re
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import plotly
import plotly.graph_objects as go
from markdown_it import MarkdownIt
from plotly.colors import qualitative
from plotly.offline import get_plotlyjs
from plotly.subplots import make_subplots

from mvmpc import __version__
from mvmpc.network import ControlSetup, control_setup

HTML_FILE = "report.html"
SUMMARY_FILE = "summary.json"
REPORT_MD_FILE = "report.md"
TIMESERIES_FILE = "timeseries.csv"
RUN_FILE = "run.json"
IDENTIFICATION_FILE = "identification.json"
OLTC_NAME = "TR AT/MT"

MAX_POINTS = 1000
"""Largest number of points drawn per trace; longer series are thinned (min/max per bucket)."""

N_INSTANTS = 9
"""Number of evenly spaced instants on the network diagram's slider (plus the chosen one)."""

SECTIONS: dict[str, str] = {
    "network": "Network",
    "kpis": "Key performance indicators",
    "paper": "The paper's statements and this reproduction",
    "runs": "Runs",
    "provenance": "What produced this report",
    "files": "Files in this folder",
}
"""Section ids and titles of the page, in order."""

_PLOT_CONFIG = {"displaylogo": False, "responsive": True, "scrollZoom": False}
_TEMPLATE = "plotly_white"
_NODE_COLOURS = qualitative.D3
_DG_COLOURS = qualitative.Dark2
_BAND_LINE = {"color": "black", "dash": "dashdot", "width": 1.2}
_MANIPULATED_COLOUR = "#1b9e77"
_DISTURBANCE_COLOUR = "#7570b3"
# |V| colour scale of the diagram: blue (0.9) - white (1.0) - red (1.1); above 1.1 dark purple
_V_CMIN, _V_CMAX = 0.90, 1.12
_RUN_LABELS = {"exp1": "Experiment 1", "exp2": "Experiment 2"}


# ------------------------------------------------------------------------------------- reading


@dataclass
class _Run:
    """One run of the folder: its time series (None when missing), KPIs and description."""

    name: str
    folder: Path
    frame: pd.DataFrame | None
    kpis: dict[str, Any]
    problem: str | None = None


@dataclass
class _Output:
    """What was read from an output folder."""

    folder: Path
    kind: str  # "reproduce" or "simulate"
    runs: list[_Run]
    summary: dict[str, Any] | None = None
    run_info: dict[str, Any] | None = None
    identification: dict[str, Any] | None = None
    report_md: str | None = None
    notes: list[str] = field(default_factory=list)


#: Line colours of the tap positions of several OLTCs (one per substation).
_TAP_COLOURS = ("black", "#d62728", "#1f77b4", "#2ca02c", "#9467bd")


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read it as JSON ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object, found {type(data).__name__}")
    return data


def _read_timeseries(path: Path) -> pd.DataFrame:
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise ValueError(f"{path}: cannot read it as CSV ({type(exc).__name__}: {exc})") from exc
    missing = [c for c in ("t_s",) if c not in df]
    if missing or not any(c.startswith("vm_pu:") for c in df.columns):
        what = "a 't_s' column" if missing else "any 'vm_pu:<bus>' column"
        raise ValueError(f"{path}: not an mvmpc time series: it has no {what}")
    return df


def _load_output(folder: Path) -> _Output:
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such folder")
    summary_path = folder / SUMMARY_FILE
    if summary_path.is_file():
        return _load_reproduction(folder, _read_json(summary_path))
    ts_path = folder / TIMESERIES_FILE
    if ts_path.is_file():
        return _load_single_run(folder)
    raise ValueError(
        f"{folder} is not an mvmpc output folder: it has neither {SUMMARY_FILE} (written by "
        f"`mvmpc reproduce`) nor compare.csv (written by `mvmpc compare`) nor {TIMESERIES_FILE} "
        f"with {RUN_FILE} (written by `mvmpc simulate`)"
    )


def _load_reproduction(folder: Path, summary: dict[str, Any]) -> _Output:
    runs_kpis = summary.get("runs")
    if not isinstance(runs_kpis, dict) or not runs_kpis:
        raise ValueError(f"{folder / SUMMARY_FILE}: has no 'runs' (a mapping run name -> KPIs)")
    runs: list[_Run] = []
    for name, kpis in runs_kpis.items():
        run_folder = folder / name
        ts_path = run_folder / TIMESERIES_FILE
        frame, problem = None, None
        if ts_path.is_file():
            frame = _read_timeseries(ts_path)
            if frame.empty:
                frame, problem = None, f"{ts_path.relative_to(folder)} has no samples"
        else:
            problem = f"{ts_path.relative_to(folder)} is missing: no time series to plot"
        runs.append(_Run(name, run_folder, frame, dict(kpis or {}), problem))
    ident = summary.get("identification")
    ident_path = folder / IDENTIFICATION_FILE
    if ident is None and ident_path.is_file():
        ident = _read_json(ident_path)
    md_path = folder / REPORT_MD_FILE
    report_md = md_path.read_text(encoding="utf-8") if md_path.is_file() else None
    return _Output(folder, "reproduce", runs, summary=summary, identification=ident,
                   report_md=report_md)


def _load_single_run(folder: Path) -> _Output:
    frame = _read_timeseries(folder / TIMESERIES_FILE)
    run_path = folder / RUN_FILE
    notes = []
    if run_path.is_file():
        info = _read_json(run_path)
    else:
        info = {}
        notes.append(f"{RUN_FILE} is missing: the provenance of this run is unknown.")
    kpis: dict[str, Any] = {"status": info.get("status", "unknown")}
    scen = info.get("scenario") if isinstance(info.get("scenario"), dict) else {}
    if scen.get("hour"):
        kpis["hour"] = scen["hour"]
    kpis["controller"] = "open loop" if "eps1" not in frame else "closed loop"
    try:
        from mvmpc.report.kpis import run_kpis

        kpis.update(run_kpis(frame, control_setup()))
        notes.append("KPIs computed by the report from timeseries.csv.")
    except (KeyError, ValueError, IndexError) as exc:
        notes.append(f"KPIs not computed: {exc}")
    run = _Run(folder.name or "run", folder, frame, kpis)
    if frame.empty:
        run.frame, run.problem = None, f"{TIMESERIES_FILE} has no samples"
    return _Output(folder, "simulate", [run], run_info=info, notes=notes)


# --------------------------------------------------------------------------- signal thinning


def _thin(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, ...]:
    """At most about ``max_points`` samples of ``(t, y)``: per bucket the min and the max sample.

    Series not longer than ``max_points`` are returned unchanged. Buckets with only NaN keep their
    first sample (a gap stays a gap).
    """
    n = t.size
    if n <= max_points:
        return t, y
    n_buckets = max(1, max_points // 2)
    edges = np.linspace(0, n, n_buckets + 1).astype(int)
    keep = [0, n - 1]
    for a, b in itertools.pairwise(edges):
        seg = y[a:b]
        if seg.size == 0:
            continue
        if np.all(np.isnan(seg)):
            keep.append(a)
            continue
        keep.extend((a + int(np.nanargmin(seg)), a + int(np.nanargmax(seg))))
    idx = np.unique(np.asarray(keep))
    return t[idx], y[idx]


def _change_points(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The samples of a held (zero-order-hold) signal where it changes, plus the last sample.

    Drawn with ``line_shape="hv"`` the result is the same staircase as the full series.
    """
    if y.size <= 2:
        return t, y
    same = (y[1:] == y[:-1]) | (np.isnan(y[1:]) & np.isnan(y[:-1]))
    keep = np.concatenate([[True], ~same])
    keep[-1] = True
    return t[keep], y[keep]


def _uniform_step(t: np.ndarray) -> float | None:
    """The sampling step if ``t`` is evenly spaced (so a trace can use ``x0``/``dx``), else None."""
    if t.size < 3:
        return None
    d = np.diff(t)
    step = float(d[0])
    if step > 0 and np.allclose(d, step, rtol=0.0, atol=1e-9 * max(1.0, abs(float(t[-1])))):
        return step
    return None


def _xy(t: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    """Trace arguments for a sampled signal: float32 arrays, ``x0``/``dx`` when evenly spaced."""
    t, y = _thin(t, y)
    step = _uniform_step(t)
    y32 = y.astype(np.float32)
    if step is not None:
        return {"x0": float(t[0]), "dx": step, "y": y32}
    return {"x": t.astype(np.float32) if np.all(t < 1e6) else t, "y": y32}


def _held_xy(t: np.ndarray, y: np.ndarray, *, dropna: bool = False) -> dict[str, Any]:
    """Trace arguments for a held signal: its change points, drawn as steps."""
    if dropna:
        ok = ~np.isnan(y)
        t, y = t[ok], y[ok]
    t, y = _change_points(t, y)
    t, y = _thin(t, y)
    return {"x": t.astype(np.float32), "y": y.astype(np.float32), "line_shape": "hv"}


# -------------------------------------------------------------------------------- run figures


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


def _typed_array(a: np.ndarray) -> dict[str, str]:
    """plotly.js's typed-array form of a 1-d numeric array (what plotly writes for numpy)."""
    a = np.ascontiguousarray(a)
    code = {np.dtype(np.float32): "f4", np.dtype(np.float64): "f8"}[a.dtype]
    return {"dtype": code, "bdata": base64.b64encode(a.tobytes()).decode("ascii")}


@functools.cache
def _template_layout() -> dict[str, Any]:
    """The layout template :data:`_TEMPLATE` as a plain dict (built once; never modified)."""
    import plotly.io as pio

    return pio.templates[_TEMPLATE].to_plotly_json()


class _FigureDict:
    """A plotly figure built as a plain dict, for figures with hundreds of traces.

    The layout (subplot domains, axes, titles) comes from ``make_subplots``; traces and shapes
    are appended as dicts and serialised without plotly's validation, which cost about 0.15 s
    per run figure when every trace was a ``go.Scatter`` (the JSON written is the same).
    """

    def __init__(self, fig: go.Figure) -> None:
        self.layout: dict[str, Any] = fig.layout.to_plotly_json()
        self.data: list[dict[str, Any]] = []

    @staticmethod
    def _axis(letter: str, row: int) -> str:
        return letter if row == 1 else f"{letter}{row}"

    def scatter(self, row: int, **kw: Any) -> None:
        """Add a scatter trace in subplot ``row`` (``line_shape`` goes into ``line.shape``)."""
        line = {k: v for k, v in (kw.pop("line", None) or {}).items() if v is not None}
        if "line_shape" in kw:
            line["shape"] = kw.pop("line_shape")
        trace = {"type": "scatter", **kw, "xaxis": self._axis("x", row),
                 "yaxis": self._axis("y", row)}
        if line:
            trace["line"] = line
        for key in ("x", "y"):
            if isinstance(trace.get(key), np.ndarray):
                trace[key] = _typed_array(trace[key])
        self.data.append(trace)

    def hline(self, row: int, y: float, line: Mapping[str, Any]) -> None:
        """A horizontal line across subplot ``row`` at ``y``."""
        self.layout.setdefault("shapes", []).append({
            "type": "line", "line": dict(line), "x0": 0, "x1": 1,
            "xref": f"{self._axis('x', row)} domain", "y0": y, "y1": y,
            "yref": self._axis("y", row)})

    def yaxis(self, row: int) -> dict[str, Any]:
        return self.layout.setdefault("yaxis" if row == 1 else f"yaxis{row}", {})

    def xaxes(self) -> list[dict[str, Any]]:
        return [v for k, v in self.layout.items() if re.fullmatch(r"xaxis\d*", k)]

    def to_dict(self) -> dict[str, Any]:
        return {"data": self.data, "layout": self.layout}


def _run_figure(
    run: _Run, setup: ControlSetup, bus_feeder: Mapping[str, int], v_min: float, v_max: float
) -> dict[str, Any]:
    """One figure per run: voltages per feeder, DG pf references and Q, slacks, tap position.

    Returned as a plotly figure dict (:class:`_FigureDict`), for :func:`_fig_html`.
    """
    df = run.frame
    assert df is not None
    t = df["t_s"].to_numpy(dtype=float)
    nodes = _voltage_nodes(df, setup)
    groups: dict[int, list[str]] = {}
    for n in nodes:
        groups.setdefault(_feeder_of(n, bus_feeder), []).append(n)
    dgs = sorted(set(_columns(df, "q_mvar:")) | set(_columns(df, "pf_ref:")),
                 key=lambda s: (len(s), s))
    pf_dgs = [g for g in dgs if _finite(df, f"pf_ref:{g}")]
    if "eps1" in df and any(g in setup.manipulated_dgs for g in pf_dgs):
        # closed loop: the references the MPC sets (the others stay at their fixed value)
        pf_dgs = [g for g in pf_dgs if g in setup.manipulated_dgs]
    q_dgs = [g for g in dgs if _finite(df, f"q_mvar:{g}")]
    dg_colour = {g: _DG_COLOURS[i % len(_DG_COLOURS)] for i, g in enumerate(dgs)}
    manipulated = set(setup.manipulated_dgs)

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

    gap = 62
    total = sum(h for _, _, h in rows) + gap * (len(rows) - 1) + 120
    fig = _FigureDict(make_subplots(
        rows=len(rows), cols=1, shared_xaxes=True, vertical_spacing=gap / total,
        row_heights=[h for _, _, h in rows], subplot_titles=[title for _, title, _ in rows],
    ))
    for r, (kind, _title, _h) in enumerate(rows, start=1):
        common = {"legend": "legend" if r == 1 else f"legend{r}"}
        if kind.startswith("v"):
            ns = groups[int(kind[1:])]
            plotted = []
            for i, n in enumerate(ns):
                colour = _NODE_COLOURS[i % len(_NODE_COLOURS)]
                v = df[f"vm_pu:{n}"].to_numpy(dtype=float)
                plotted.append(v)
                fig.scatter(r, **_xy(t, v), name=n, legendgroup=f"{r}:{n}", mode="lines",
                            line={"color": colour, "width": 1.6},
                            hovertemplate="%{y:.4f} p.u.", **common)
                if _finite(df, f"v_ref:{n}"):
                    ref = df[f"v_ref:{n}"].to_numpy(dtype=float)
                    plotted.append(ref)
                    fig.scatter(r, **_held_xy(t, ref), name=f"{n} ref", legendgroup=f"{r}:{n}",
                                showlegend=False, mode="lines",
                                line={"color": colour, "width": 1.1, "dash": "dash"},
                                hovertemplate="ref %{y:.4f} p.u.", **common)
            for level in (v_min, v_max):
                fig.hline(r, level, _BAND_LINE)
            if len(plotted) > len(ns):
                fig.scatter(r, x=[None], y=[None], mode="lines", name="reference",
                            line={"color": "grey", "dash": "dash"}, **common)
            fig.scatter(r, x=[None], y=[None], mode="lines", name=f"band {v_min:g}–{v_max:g}",
                        line=_BAND_LINE, **common)
            fig.yaxis(r)["range"] = _voltage_range(plotted, v_min, v_max)
        elif kind == "pf":
            for g in pf_dgs:
                role = "manipulated" if g in manipulated else "fixed"
                fig.scatter(r, **_held_xy(t, df[f"pf_ref:{g}"].to_numpy(dtype=float)),
                            name=f"{g} ({role})", legendgroup=f"{r}:{g}", mode="lines",
                            line={"color": dg_colour[g], "width": 1.5},
                            hovertemplate="pf %{y:.4f}", **common)
            fig.yaxis(r)["range"] = [min(setup.pf_min, 0.6) - 0.02, 1.01]
        elif kind == "q":
            for g in q_dgs:
                dash = None if g in manipulated else "dot"
                fig.scatter(r, **_xy(t, df[f"q_mvar:{g}"].to_numpy(dtype=float)),
                            name=g if g in manipulated else f"{g} (disturbance)",
                            legendgroup=f"{r}:{g}", mode="lines",
                            line={"color": dg_colour[g], "width": 1.5, "dash": dash},
                            hovertemplate="%{y:.3f} Mvar", **common)
        elif kind == "eps":
            for col, colour, label in (("eps1", "#1f77b4", "ε1 (lower)"),
                                       ("eps2", "#d62728", "ε2 (upper)")):
                if col in df:
                    fig.scatter(r, **_held_xy(t, df[col].to_numpy(dtype=float), dropna=True),
                                name=label, mode="lines", line={"color": colour, "width": 1.5},
                                hovertemplate="%{y:.2e} p.u.", **common)
            fig.yaxis(r)["exponentformat"] = "e"
        elif kind == "tap":
            cols = [(c, c.split(":", 1)[1]) for c in taps] or [("tap_pos", "tap")]
            for j, (col, label) in enumerate(cols):
                fig.scatter(r, **_held_xy(t, df[col].to_numpy(dtype=float)), name=label,
                            mode="lines", line={"color": _TAP_COLOURS[j % len(_TAP_COLOURS)],
                                                "width": 1.8},
                            hovertemplate=f"{_esc(label)}: tap %{{y:.0f}}<extra></extra>"
                            if taps else "tap %{y:.0f}", **common)
            fig.yaxis(r)["dtick"] = 1

    layout = fig.layout
    # one legend per panel, beside it
    for r in range(1, len(rows) + 1):
        layout["legend" if r == 1 else f"legend{r}"] = {
            "x": 1.01, "xanchor": "left", "y": fig.yaxis(r)["domain"][1], "yanchor": "top",
            "font": {"size": 11}, "tracegroupgap": 0, "bgcolor": "rgba(255,255,255,0)"}
    for axis in fig.xaxes():
        axis["showticklabels"] = True
        if t.size:
            axis["range"] = [float(t[0]), float(t[-1])]
    layout["xaxis" if len(rows) == 1 else f"xaxis{len(rows)}"]["title"] = {"text": "t (s)"}
    for note in layout.get("annotations", []):
        note.setdefault("font", {})["size"] = 12
        note["xanchor"] = "left"
        note["x"] = 0.0
    layout.update(template=_template_layout(), height=total,
                  margin={"l": 60, "r": 170, "t": 40, "b": 50}, hovermode="x unified",
                  uirevision=run.name)
    return fig.to_dict()


# ---------------------------------------------------------------------------- network diagram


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
    return int(row["hv_bus"]), int(row["lv_bus"])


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
    mv = {int(i) for i in bus.index[bus["vn_kv"] >= 0.999 * mv_kv]}
    adj: dict[int, list[tuple[int, float]]] = {b: [] for b in mv}
    edges: list[tuple[int, int]] = []
    for _, ln in net.line.iterrows():
        a, b = int(ln["from_bus"]), int(ln["to_bus"])
        if a in mv and b in mv and bool(ln.get("in_service", True)):
            length = float(ln.get("length_km", 1.0))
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


def _network_figure(
    net: Any, oltc_name: str | None, setup: ControlSetup, runs: Sequence[_Run],
    instant_s: float | None, headline: str,
) -> dict[str, Any]:
    """The schematic network coloured by |V|: a menu picks the run, a slider the instant
    (a plotly figure dict, for :func:`_fig_html`)."""
    dia = _schematic(net, oltc_name)
    plotted = [r for r in runs if r.frame is not None]
    instants, active = _pick_instants(plotted, instant_s)
    controlled = set(setup.controlled_nodes)
    manipulated = set(setup.manipulated_dgs)
    buses = [b for b in sorted(dia.pos) if dia.oltc is None or b != dia.oltc[0]] \
        + ([dia.oltc[0]] if dia.oltc is not None else [])
    bx = [dia.pos[b][0] for b in buses]
    by = [dia.pos[b][1] for b in buses]
    bnames = [dia.name[b] for b in buses]

    fig = go.Figure()
    # lines: elbows for the tree (vertical at the parent, then along the child's lane)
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
    fig.add_trace(go.Scatter(x=ex, y=ey, mode="lines", line={"color": "#8c8c8c", "width": 2},
                             hoverinfo="skip", name="lines", showlegend=False))
    # DGs: triangles just above their bus
    for role, colour, is_manip in (("manipulated (pf reference set by the MPC)",
                                    _MANIPULATED_COLOUR, True),
                                   ("measured disturbance", _DISTURBANCE_COLOUR, False)):
        gx, gy, gt, gh = [], [], [], []
        for _, sg in net.sgen.iterrows():
            b = int(sg["bus"])
            if b not in dia.pos or (str(sg["name"]) in manipulated) != is_manip:
                continue
            gx.append(dia.pos[b][0])
            gy.append(dia.pos[b][1] + 0.3)
            gt.append(str(sg["name"]))
            gh.append(f"{sg['name']} at {dia.name[b]}: {role}<br>P = {float(sg['p_mw']):.3f} MW "
                      f"(nominal at this hour)")
        if gx:
            fig.add_trace(go.Scatter(
                x=gx, y=gy, mode="markers+text", text=gt, textposition="top center",
                textfont={"size": 10, "color": colour}, hovertext=gh, hoverinfo="text",
                marker={"symbol": "triangle-up", "size": 12, "color": colour},
                name=f"DG, {role}"))
    for end, label in dia.feeder_ends:
        x, y = dia.pos[end]
        fig.add_annotation(x=x, y=y, text=label, showarrow=False, xanchor="left", xshift=14,
                           font={"size": 11, "color": "#555"})

    # per run: the buses (coloured by |V|) and the OLTC, one pair visible at a time
    first_run_trace = len(fig.data)
    run_index = {r.name: k for k, r in enumerate(plotted)}
    shown = run_index.get(headline, 0)
    per_instant: list[list[tuple[list[float], str]]] = [[] for _ in instants]
    line_w = [2.6 if n in controlled else 0.6 for n in bnames]
    line_c = ["black" if n in controlled else "#666" for n in bnames]
    sizes = [17 if n in controlled else 11 for n in bnames]
    special = {}
    if dia.oltc is not None:
        special = {dia.name[dia.oltc[0]]: f"{dia.name[dia.oltc[0]]} (HV)",
                   dia.name[dia.oltc[1]]: f"{dia.name[dia.oltc[1]]} busbar"}
    labels = [f"<b>{n}</b>" if n in controlled else special.get(n, "") for n in bnames]
    custom = [[n, " (controlled)" if n in controlled else ""] for n in bnames]
    x_oltc = 0.5 * (dia.pos[dia.oltc[0]][0]) if dia.oltc is not None else 0.0
    vm_cols = [f"vm_pu:{n}" for n in bnames]
    for k, run in enumerate(plotted):
        df = run.frame
        assert df is not None
        t = df["t_s"].to_numpy(dtype=float)
        vm = df.reindex(columns=vm_cols).to_numpy(dtype=float)  # NaN for unrecorded buses
        for j, instant in enumerate(instants):
            i = _sample_index(t, instant)
            v = [round(float(x), 5) for x in vm[i]]
            tap = float(df["tap_pos"].iloc[i]) if "tap_pos" in df else math.nan
            per_instant[j].append((v, f"OLTC, tap {int(tap):+d}" if math.isfinite(tap)
                                   else "OLTC"))
        v0, tap0 = per_instant[active][k]
        fig.add_trace(go.Scatter(
            x=bx, y=by, mode="markers+text", text=labels, textposition="bottom center",
            textfont={"size": 11}, customdata=custom,
            hovertemplate="%{customdata[0]}: |V| = %{marker.color:.4f} p.u.%{customdata[1]}"
                          "<extra></extra>",
            marker={"size": sizes, "color": v0, "colorscale": _v_colourscale(), "cmin": _V_CMIN,
                    "cmax": _V_CMAX, "line": {"width": line_w, "color": line_c},
                    "colorbar": {"title": {"text": "|V| (p.u.)"}, "thickness": 14, "len": 0.9,
                                 "tickvals": [0.9, 0.95, 1.0, 1.05, 1.1, 1.12]}},
            name="bus, colour |V|; black ring: controlled node", visible=k == shown))
        if dia.oltc is not None:
            fig.add_trace(go.Scatter(
                x=[x_oltc], y=[0.0], mode="markers+text", text=[tap0],
                textposition="top center",
                hovertemplate="%{text} (on-load tap changer of the HV/MV transformer)"
                              "<extra></extra>",
                marker={"symbol": "diamond", "size": 16, "color": "#ff7f0e",
                        "line": {"width": 1, "color": "black"}},
                name="OLTC", visible=k == shown))
    per_run = 2 if dia.oltc is not None else 1
    run_traces = list(range(first_run_trace, len(fig.data)))
    steps = []
    for j, instant in enumerate(instants):
        colours: list[Any] = []
        texts: list[Any] = []
        for v, tap_txt in per_instant[j]:
            colours.append(v)
            texts.append(labels)
            if per_run == 2:
                colours.append("#ff7f0e")
                texts.append([tap_txt])
        steps.append({"label": f"{instant:g} s", "method": "restyle",
                      "args": [{"marker.color": colours, "text": texts}, run_traces]})
    buttons = []
    for k, run in enumerate(plotted):
        vis = [True] * first_run_trace + [False] * (len(fig.data) - first_run_trace)
        for q in range(per_run):
            vis[first_run_trace + per_run * k + q] = True
        buttons.append({"label": run.name, "method": "restyle", "args": [{"visible": vis}]})
    lane_ys = [p[1] for p in dia.pos.values()]
    fig.update_layout(
        template=_TEMPLATE, height=560, margin={"l": 30, "r": 30, "t": 70, "b": 40},
        xaxis={"title": {"text": "distance from the MV busbar (km)"}, "zeroline": False},
        yaxis={"visible": False, "range": [min(lane_ys) - 0.8, max(lane_ys) + 0.9]},
        legend={"orientation": "h", "x": 0.0, "y": -0.14, "xanchor": "left"},
        hovermode="closest",
    )
    if len(buttons) > 1:
        fig.add_annotation(text="run:", x=0.0, y=1.16, xref="paper", yref="paper",
                           showarrow=False, xanchor="left", yanchor="bottom")
    fig.update_layout(margin={"b": 150})
    # the menu and the slider carry every run's colours at every instant: added to the figure
    # dict as they are (validating them trace list by trace list was most of this figure's time)
    out = fig.to_dict()
    out["layout"]["updatemenus"] = [
        {"buttons": buttons, "active": shown, "x": 0.07, "y": 1.13, "xanchor": "left",
         "yanchor": "bottom", "showactive": True, "direction": "down"}] if len(buttons) > 1 else []
    out["layout"]["sliders"] = [
        {"active": active, "steps": steps, "x": 0.0, "len": 1.0, "y": -0.26,
         "currentvalue": {"prefix": "voltages at t = ", "font": {"size": 13}}, "pad": {"t": 10}}]
    return out


def _network_for(out: _Output) -> tuple[Any, str | None, str | None]:
    """The pandapower net of the output, the OLTC's name, or None and why not."""
    from mvmpc.network import benchmark_net

    if out.kind == "reproduce":
        return benchmark_net("7am"), OLTC_NAME, None
    info = out.run_info or {}
    scen = info.get("scenario") if isinstance(info.get("scenario"), dict) else None
    if scen is None:
        hour = "7am"
        return benchmark_net(hour), OLTC_NAME, None
    network = scen.get("network", "benchmark")
    if network == "benchmark":
        return benchmark_net(str(scen.get("hour") or "7am")), OLTC_NAME, None
    if isinstance(network, dict) and network.get("file"):
        path = Path(str(network["file"]))
        if not path.is_absolute() and info.get("scenario_file"):
            path = Path(str(info["scenario_file"])).parent / path
        try:
            import pandapower as pp

            net = pp.from_json(str(path))
        except Exception as exc:  # pandapower raises many kinds for a bad file
            return None, None, f"the network file {path} cannot be read ({type(exc).__name__})"
        return net, network.get("oltc") or OLTC_NAME, None
    return None, None, "run.json does not say which network was simulated"


# -------------------------------------------------------------------------------- HTML pieces


def _esc(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-") or "run"


def _fig_html(fig: go.Figure | dict[str, Any], div_id: str) -> str:
    """The ``<div>`` and script of one figure (a graph-objects figure, or a figure dict that is
    written as it is, unvalidated: :class:`_FigureDict`)."""
    if isinstance(fig, dict):
        import plotly.io as pio

        height = fig.get("layout", {}).get("height") or 500
        return pio.to_html(fig, full_html=False, include_plotlyjs=False, config=_PLOT_CONFIG,
                           div_id=div_id, default_height=f"{int(height)}px", validate=False)
    return fig.to_html(full_html=False, include_plotlyjs=False, config=_PLOT_CONFIG,
                       div_id=div_id, default_height=f"{int(fig.layout.height or 500)}px")


def _fmt(x: Any, spec: str) -> tuple[str, str]:
    """(shown text, sort key) of a KPI value."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—", ""
    if isinstance(x, bool):
        return ("yes" if x else "no"), ("1" if x else "0")
    if isinstance(x, int | float):
        return format(x, spec), repr(float(x))
    return str(x), ""


_KPI_COLUMNS: list[tuple[str, str, str, float]] = [
    # label, key, format, scale
    ("hour", "hour", "", 1.0),
    ("controller", "controller", "", 1.0),
    ("OLTC logic", "oltc_logic", "", 1.0),
    ("status", "status", "", 1.0),
    ("max violation after settle (p.u.)", "max_violation_after_settle_pu", ".4f", 1.0),
    ("max violation (p.u.)", "max_violation_pu", ".4f", 1.0),
    ("violation integral (p.u.·s)", "violation_integral_pus", ".3f", 1.0),
    ("time outside (s)", "time_outside_total_s", ".0f", 1.0),
    ("time outside after settle (s)", "time_outside_total_after_settle_s", ".0f", 1.0),
    ("slack time (s)", "slack_time_s", ".0f", 1.0),
    ("ε2 max (p.u.)", "eps2_max_pu", ".4f", 1.0),
    ("tap operations", "tap_operations", ".0f", 1.0),
    ("final tap", "tap_final", ".0f", 1.0),
    ("tracking |V − V_ref| (p.u.)", "tracking_mad_mean_pu", ".4f", 1.0),
    ("DG reactive energy (Mvarh)", "dg_reactive_energy_mvarh", ".3f", 1.0),
    ("QP median (µs)", "qp_time_median_s", ".1f", 1e6),
    ("QP max (µs)", "qp_time_max_s", ".1f", 1e6),
    ("QP failures", "qp_failures", ".0f", 1.0),
    ("fallbacks", "fallbacks", ".0f", 1.0),
    ("wall (s)", "wall_s", ".2f", 1.0),
]


def _kpi_table(runs: Sequence[_Run]) -> str:
    cols = [c for c in _KPI_COLUMNS if any(r.kpis.get(c[1]) is not None for r in runs)]
    head = "".join(
        f'<th data-type="{"num" if fmt else "text"}" title="sort by this column">{_esc(label)}'
        "</th>" for label, _k, fmt, _s in cols)
    body = []
    for r in runs:
        cells = [f'<td><a href="#run-{_slug(r.name)}">{_esc(r.name)}</a></td>']
        for _label, key, fmt, scale in cols:
            val = r.kpis.get(key)
            if fmt and isinstance(val, int | float) and not isinstance(val, bool):
                val = val * scale
            shown, sort = _fmt(val, fmt)
            cls = ' class="num"' if fmt else ""
            cells.append(f'<td{cls} data-sort="{_esc(sort)}">{_esc(shown)}</td>')
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (
        '<table class="sortable kpi"><thead><tr><th data-type="text" title="sort by this column">'
        f"run</th>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
    )


def _plain(v: Any) -> str:
    if isinstance(v, float) and not isinstance(v, bool):
        return format(v, ".6g")
    return "—" if v is None else str(v)


def _kv_table(rows: Iterable[tuple[str, Any]], cls: str = "kv") -> str:
    out = "".join(f"<tr><th>{_esc(k)}</th><td>{_esc(_plain(v))}</td></tr>" for k, v in rows)
    return f'<table class="{cls}"><tbody>{out}</tbody></table>'


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _find_seeds(obj: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """Every ``*seed*`` entry of a nested mapping, with its dotted path."""
    found: list[tuple[str, Any]] = []
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            path = f"{prefix}.{k}" if prefix else str(k)
            if "seed" in str(k).lower() and not isinstance(v, Mapping | list):
                found.append((path, v))
            else:
                found.extend(_find_seeds(v, path))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            found.extend(_find_seeds(v, f"{prefix}[{i}]"))
    return found


def _json_pre(obj: Any) -> str:
    return f"<pre class=\"json\">{_esc(json.dumps(obj, indent=2, default=str))}</pre>"


def _provenance(out: _Output) -> str:
    parts: list[str] = []
    writer = [("report written by", f"mvmpc {__version__} (mvmpc.report.html)"),
              ("plotly (embedded plotly.js)", plotly.__version__)]
    if out.kind == "reproduce":
        summary = out.summary or {}
        versions = summary.get("versions") or {}
        parts.append("<h3>Software</h3>" + _kv_table([*versions.items(), *writer]))
        mpc = summary.get("mpc") or {}
        if mpc:
            keys = sorted({k for cfg in mpc.values() for k in (cfg or {})})
            head = "".join(f"<th>{_esc(c)}</th>" for c in mpc)
            rows = "".join(
                f"<tr><th>{_esc(k)}</th>"
                + "".join(f"<td>{_esc(_plain((cfg or {}).get(k)))}</td>" for cfg in mpc.values())
                + "</tr>" for k in keys)
            parts.append("<h3>MPC configurations</h3><p>One column per controller setting of "
                         "the runs (<code>controller</code> in the KPI table).</p>"
                         f'<table class="kv"><thead><tr><th>parameter</th>{head}</tr></thead>'
                         f"<tbody>{rows}</tbody></table>")
        ident = dict(out.identification or {})
        validation = ident.pop("validation", None)
        if ident:
            parts.append("<h3>Identification</h3>" + _kv_table(ident.items()))
        if isinstance(validation, Mapping) and validation:
            metrics = sorted({m for v in validation.values() if isinstance(v, Mapping)
                              for m in v})
            head = "".join(f"<th>{_esc(m)}</th>" for m in metrics)
            rows = "".join(
                f"<tr><th>{_esc(node)}</th>" + "".join(
                    f'<td class="num">{_fmt((v or {}).get(m), ".3f")[0]}</td>' for m in metrics)
                + "</tr>" for node, v in validation.items())
            parts.append("<p>Held-out validation of the model per controlled voltage "
                         "(fit = 1 − NRMSE is reported as <code>nrmse</code>):</p>"
                         f'<table class="kv"><thead><tr><th>node</th>{head}</tr></thead>'
                         f"<tbody>{rows}</tbody></table>")
        model_file = (out.identification or {}).get("model_file")
        if model_file:
            mpath = Path(str(model_file))
            mpath = mpath if mpath.is_absolute() else out.folder / mpath
            if mpath.is_file():
                parts.append("<h3>Model file</h3>" + _kv_table([
                    ("file", model_file), ("size (bytes)", mpath.stat().st_size),
                    ("sha256", _sha256(mpath))]))
            else:
                parts.append(f"<h3>Model file</h3><p>{_esc(model_file)} (not found in the "
                             "folder)</p>")
        seeds = _find_seeds(summary)
        parts.append("<h3>Random seeds</h3>" + (
            _kv_table(seeds) if seeds else
            "<p>No seed is recorded in summary.json (nor in its identification summary).</p>"))
        if summary.get("wall_s") is not None:
            parts.append(f"<p>Whole reproduction: {float(summary['wall_s']):.1f} s wall.</p>")
    else:
        info = out.run_info or {}
        versions = info.get("versions") or {}
        parts.append("<h3>Software</h3>" + _kv_table([*versions.items(), *writer]))
        keys = ("status", "message", "scenario_file", "scenario_sha256", "started_utc",
                "wall_s", "t_end_s", "n_samples", "sample_s", "initial_tap_pos",
                "final_tap_pos", "tap_operations", "failed_at_s")
        parts.append("<h3>Run</h3>" + _kv_table([(k, info.get(k)) for k in keys if k in info]))
        seeds = _find_seeds(info)
        parts.append("<h3>Random seeds</h3>" + (
            _kv_table(seeds) if seeds else "<p>None: an open-loop simulation is deterministic."
                                           "</p>"))
        if info.get("scenario") is not None:
            parts.append("<h3>Scenario (as read)</h3>" + _json_pre(info["scenario"]))
        if info.get("solver_stats") is not None:
            parts.append("<h3>Solver statistics</h3>" + _json_pre(info["solver_stats"]))
    for note in out.notes:
        parts.append(f'<p class="note">{_esc(note)}</p>')
    return "\n".join(parts)


def _files_list(folder: Path, lead: str) -> str:
    """``lead`` and the folder's files as relative links (a sub-folder: its time series)."""
    items = []
    for p in sorted(folder.iterdir()):
        if p.name == HTML_FILE:
            continue
        if p.is_dir():
            ts = p / TIMESERIES_FILE
            if ts.is_file():
                items.append(f'<li><a href="{_esc(p.name)}/{TIMESERIES_FILE}">{_esc(p.name)}/'
                             f"{TIMESERIES_FILE}</a></li>")
            continue
        items.append(f'<li><a href="{_esc(p.name)}">{_esc(p.name)}</a> '
                     f"({p.stat().st_size / 1024:.0f} kB)</li>")
    return lead + "<ul class=\"files\">" + "".join(items) + "</ul>"


def _files(out: _Output) -> str:
    figs = [p.name for p in out.folder.glob("fig*.png")]
    lead = ("<p>The static PNG figures (after the paper's Figures 3–12) are kept beside this page; "
            "links below are relative to the folder.</p>" if figs else
            "<p>Links are relative to the folder.</p>")
    return _files_list(out.folder, lead)


def _run_title(run: _Run) -> str:
    k = run.kpis
    bits = []
    m = re.match(r"^(exp\d)_", run.name)
    if m and m.group(1) in _RUN_LABELS:
        bits.append(_RUN_LABELS[m.group(1)])
    if k.get("hour"):
        bits.append(str(k["hour"]))
    if k.get("controller"):
        c = str(k["controller"])
        bits.append(f"{c} MPC" if c in ("paper", "exact") else c)
    if "oltc_logic" in k:
        bits.append("OLTC logic on" if k["oltc_logic"] else "OLTC logic off")
    return f"{run.name}" + (f" — {', '.join(bits)}" if bits else "")


def _run_intro(run: _Run) -> str:
    k = run.kpis
    parts = []
    status = k.get("status")
    if status is not None:
        err = f": {k['error']}" if k.get("error") else ""
        parts.append(f"status <b>{_esc(status)}</b>{_esc(err)}")
    refs = k.get("references")
    if isinstance(refs, Mapping):
        parts.append(f"OPF references <b>{_esc(refs.get('status', '?'))}</b>"
                     + (f" — {_esc(str(refs['message']).rstrip('.'))}"
                        if refs.get("message") else ""))
    html_ = "<p>" + "; ".join(parts) + ".</p>" if parts else ""
    if isinstance(refs, Mapping) and (refs.get("v_ref_pu") or refs.get("pf_ref")):
        rows = []
        for key, label, spec in (("v_ref_pu", "V_ref (p.u.)", ".4f"), ("pf_ref", "pf_ref", ".3f")):
            vals = refs.get(key) or {}
            if vals:
                head = "".join(f"<th>{_esc(n)}</th>" for n in vals)
                row = "".join(f'<td class="num">{_fmt(v, spec)[0]}</td>' for v in vals.values())
                rows.append(f"<tr><th></th>{head}</tr><tr><th>{_esc(label)}</th>{row}</tr>")
        html_ += '<table class="refs"><tbody>' + "".join(rows) + "</tbody></table>"
    return html_


# --------------------------------------------------------------------------------- markdown


def _split_row(line: str, n_cols: int | None) -> list[str]:
    """Cells of a markdown table row; a ``|`` inside a cell that is not surrounded by spaces
    (``|V − V_ref|``) is kept as text when the plain split gives too many cells."""
    s = line.strip()
    s = s[1:] if s.startswith("|") else s
    s = s[:-1] if s.endswith("|") and not s.endswith("\\|") else s
    plain = [c.strip() for c in re.split(r"(?<!\\)\|", s)]
    if n_cols is None or len(plain) == n_cols:
        return plain
    spaced = [c.strip() for c in re.split(r"(?<!\\)(?<=\s)\|(?=\s)", f" {s} ")]
    cells = spaced if len(spaced) == n_cols else plain
    return (cells + [""] * n_cols)[:n_cols]


_TABLE_SEP = re.compile(r"^\|?\s*:?-{2,}:?\s*(\|\s*:?-{2,}:?\s*)*\|?\s*$")


def _escape_cell_pipes(text: str) -> str:
    """Escape the ``|`` that ``report.md`` writes inside table cells (``mean |V − V_ref|``).

    GFM tables split a row at every unescaped ``|``, which would cut such a cell in two; rows
    that split into more cells than their table has columns are rewritten with the cells of
    :func:`_split_row` (inner pipes escaped), so the library sees what the writer meant.
    """
    lines = text.splitlines()
    n_cols = None
    for i, line in enumerate(lines):
        stripped = line.strip()
        if i + 1 < len(lines) and stripped.startswith("|") and _TABLE_SEP.match(
                lines[i + 1].strip()):
            n_cols = len(_split_row(lines[i + 1], None))
        elif not stripped.startswith("|"):
            n_cols = None
        if n_cols is not None and stripped.startswith("|") and not _TABLE_SEP.match(stripped):
            if len(_split_row(line, None)) != n_cols:
                cells = [re.sub(r"(?<!\\)\|", r"\\|", c) for c in _split_row(line, n_cols)]
                lines[i] = "| " + " | ".join(cells) + " |"
    return "\n".join(lines)


#: Table cells whose text is one of these words get it as their class (the report's verdicts).
_CELL_CLASSES = ("differs", "consistent")


def _markdown_parser() -> MarkdownIt:
    """CommonMark with GFM tables; raw HTML is not interpreted (it is shown as text)."""
    return MarkdownIt("commonmark", {"html": False}).enable("table")


def _inline_md(text: str) -> str:
    """HTML of one line of inline markdown (emphasis, code, links), without a paragraph."""
    return _markdown_parser().renderInline(text)


def markdown_to_html(text: str, *, heading_offset: int = 2) -> str:
    """HTML of a markdown text such as ``report.md`` (rendered by markdown-it-py).

    CommonMark plus GFM pipe tables (with their column alignment as ``style="text-align:…"``);
    raw HTML in the text is escaped, links with unsafe schemes (``javascript:``) are not made.
    Headings are shifted down by ``heading_offset`` levels, tables get the class ``md``, and
    table cells reading "differs" or "consistent" get the classes ``differs`` / ``consistent``.

    Parameters
    ----------
    text : str
        Markdown source.
    heading_offset : int
        ``#`` becomes ``<h{1 + heading_offset}>`` (capped at h6).

    Returns
    -------
    str
        An HTML fragment.
    """
    md = _markdown_parser()
    tokens = md.parse(_escape_cell_pipes(text))
    for i, tok in enumerate(tokens):
        if tok.type in ("heading_open", "heading_close"):
            tok.tag = f"h{min(6, int(tok.tag[1]) + heading_offset)}"
        elif tok.type == "table_open":
            tok.attrSet("class", "md")
        elif tok.type in ("th_open", "td_open") and i + 1 < len(tokens):
            inline = tokens[i + 1]
            words = "".join(c.content for c in (inline.children or []) if c.type == "text")
            if words.strip() in _CELL_CLASSES:
                tok.attrs = {"class": words.strip(), **tok.attrs}
    return md.renderer.render(tokens, md.options, {})


# ------------------------------------------------------------------------------------- page

_CSS = """
:root { --fg: #1d1d1f; --muted: #5f6368; --rule: #dadce0; --accent: #1a5fb4; }
* { box-sizing: border-box; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial,
       sans-serif; color: var(--fg); margin: 0; line-height: 1.45; font-size: 15px; }
main { max-width: 1320px; margin: 0 auto; padding: 24px 28px 80px; }
header.page { border-bottom: 3px solid var(--accent); margin-bottom: 18px; }
h1 { font-size: 26px; margin: 0 0 4px; }
.subtitle { color: var(--muted); margin: 0 0 12px; }
h2 { font-size: 21px; border-bottom: 1px solid var(--rule); padding-bottom: 4px;
     margin-top: 40px; }
h3 { font-size: 17px; margin: 26px 0 8px; }
h4 { font-size: 15px; margin: 18px 0 6px; }
a { color: var(--accent); }
nav.toc { background: #f6f8fa; border: 1px solid var(--rule); border-radius: 6px;
          padding: 10px 18px; display: inline-block; min-width: 420px; }
nav.toc ol { margin: 4px 0; padding-left: 22px; }
nav.toc ol ol { columns: 2; column-gap: 36px; font-size: 14px; }
table { border-collapse: collapse; margin: 8px 0 14px; font-size: 13.5px; }
th, td { border: 1px solid var(--rule); padding: 4px 8px; vertical-align: top; }
thead th { background: #f1f3f4; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.kv th { text-align: left; background: #f8f9fa; font-weight: 600; }
table.sortable thead th { cursor: pointer; user-select: none; position: sticky; top: 0; }
table.sortable thead th[aria-sort="ascending"]::after { content: " \\25B2"; }
table.sortable thead th[aria-sort="descending"]::after { content: " \\25BC"; }
table.kpi { display: block; overflow-x: auto; max-width: 100%; }
table.refs { font-size: 12.5px; }
td.differs { background: #fdecea; font-weight: 600; }
td.consistent { background: #e8f5e9; }
section.run { border-top: 1px dashed var(--rule); margin-top: 28px; }
.caption { color: var(--muted); font-size: 13.5px; margin: 2px 0 10px; }
.note { color: #8a4b00; }
ul.files { columns: 3; column-gap: 28px; font-size: 13.5px; }
pre.json { background: #f6f8fa; padding: 10px; font-size: 12.5px; overflow-x: auto;
           max-height: 420px; }
code { background: #f1f3f4; padding: 0 3px; border-radius: 3px; font-size: 90%; }
tr.failed td { background: #fdecea; }
div.verdict { border-left: 5px solid #9aa0a6; background: #f8f9fa; padding: 4px 16px;
              margin: 8px 0 14px; }
div.verdict.holds { border-left-color: #1e8e3e; background: #e8f5e9; }
div.verdict.fails { border-left-color: #c5221f; background: #fdecea; }
div.verdict p { margin: 8px 0; }
img.static { max-width: 100%; height: auto; }
details summary { cursor: pointer; color: var(--accent); }
table.strategies td { max-width: 640px; }
#js-errors { color: #b00020; white-space: pre-wrap; }
#js-errors:empty { display: none; }
"""

# records script errors and console errors in <pre id="js-errors"> (checked by the browser test)
_ERROR_JS = """
(function () {
  var errors = [];
  function show() {
    var el = document.getElementById("js-errors");
    if (el) { el.textContent = errors.join("\\n"); el.setAttribute("data-count", errors.length); }
  }
  function record(msg) { errors.push(String(msg)); show(); }
  window.addEventListener("error", function (e) {
    record("error: " + (e.message || e) + " (" + (e.filename || "") + ":" + (e.lineno || "") + ")");
  });
  window.addEventListener("unhandledrejection", function (e) {
    record("unhandled rejection: " + (e.reason && e.reason.message ? e.reason.message : e.reason));
  });
  var consoleError = console.error;
  console.error = function () {
    record("console.error: " + Array.prototype.join.call(arguments, " "));
    return consoleError.apply(console, arguments);
  };
  document.addEventListener("DOMContentLoaded", show);
})();
"""

# click a column header of a table.sortable to sort by it (numbers by data-sort, text otherwise)
_SORT_JS = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  var heads = table.querySelectorAll("thead th");
  heads.forEach(function (th, col) {
    th.addEventListener("click", function () {
      var asc = th.getAttribute("aria-sort") !== "ascending";
      var num = th.getAttribute("data-type") === "num";
      heads.forEach(function (h) { h.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", asc ? "ascending" : "descending");
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      rows.sort(function (a, b) {
        var x = a.cells[col], y = b.cells[col], c;
        if (num) {
          var p = x.getAttribute("data-sort"), q = y.getAttribute("data-sort");
          if (p === "" || q === "") { return (p === "") - (q === ""); }
          c = parseFloat(p) - parseFloat(q);
        } else {
          c = x.textContent.localeCompare(y.textContent);
        }
        return asc ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


# --------------------------------------------------------------------------------- comparison

COMPARE_CSV = "compare.csv"
COMPARE_MD = "compare.md"
COMPARE_JSON = "compare.json"
COMPARE_TRACES = "compare_traces.csv"

COMPARE_SECTIONS: dict[str, str] = {
    "verdict": "Verdict",
    "kpis": "Key performance indicators",
    "charts": "KPIs per run and strategy",
    "traces": "Voltages and tap position per run",
    "provenance": "What produced this report",
    "files": "Files in this folder",
}
"""Section ids and titles of a comparison page (``mvmpc compare``), in order."""

COMPARE_CHARTS: tuple[tuple[str, str, str], ...] = (
    # column of compare.csv, panel title, hover format
    ("violation_integral_pus", "violation integral (p.u.·s)", ".4g"),
    ("time_outside_s", "time outside the band (s)", ".1f"),
    ("max_abs_dev_pu", "max |V − 1| (p.u.)", ".4f"),
    ("tap_operations", "tap operations", ".0f"),
    ("losses_mwh", "network losses (MWh)", ".4f"),
    ("dg_q_energy_mvarh", "DG reactive energy (Mvarh)", ".3f"),
)
"""The KPIs drawn as bar charts on a comparison page, one panel each."""

_COMPARE_COLUMNS: dict[str, tuple[str, str, str]] = {
    # column: (header, format ("" = text), header tooltip)
    "strategy": ("strategy", "", "the controller (description: hover the name)"),
    "run": ("run", "", "operating point × disturbance set"),
    "experiment": ("exp.", ".0f", "1: Table 1 disturbances; 2: loads N03 and N18 off at 180 s"),
    "hour": ("hour", "", "operating point"),
    "status": ("status", "", "ok, or why the run stopped"),
    "violation_integral_pus": ("violation integral (p.u.·s)", ".4g",
                               "∫ Σ_MV buses max(0, V − Vmax, Vmin − V) dt"),
    "violation_integral_ctrl_pus": ("violation integral, controlled nodes (p.u.·s)", ".4g",
                                    "the same over the eleven controlled nodes only"),
    "time_outside_s": ("time outside (s)", ".1f",
                       "time with any MV bus more than 1e-4 p.u. outside the band"),
    "time_outside_strict_s": ("time outside, strict (s)", ".1f",
                              "time with any MV bus outside the band (no tolerance)"),
    "max_violation_pu": ("max violation (p.u.)", ".4f", "largest distance outside the band"),
    "max_abs_dev_pu": ("max |V − 1| (p.u.)", ".4f", "largest |V − 1| over the MV buses"),
    "v_max_pu": ("V max (p.u.)", ".4f", "highest MV bus voltage"),
    "v_min_pu": ("V min (p.u.)", ".4f", "lowest MV bus voltage"),
    "n18_max_pu": ("N18 max (p.u.)", ".4f", "highest voltage at N18"),
    "n18_final_pu": ("N18 final (p.u.)", ".4f", "voltage at N18 at the end of the run"),
    "tap_operations": ("tap operations", ".0f", "executed tap changes"),
    "losses_mwh": ("losses (MWh)", ".4f", "∫ network losses dt"),
    "dg_q_energy_mvarh": ("DG Q energy (Mvarh)", ".3f", "∫ Σ_all DGs |Q| dt"),
    "slack_time_s": ("slack time (s)", ".0f", "time with an MPC slack above 1e-4 p.u."),
    "step_time_median_us": ("step (µs, median)", ".1f", "median controller wall time per step"),
    "osc_reversals": ("reversals", ".0f",
                      "largest number of reversals of a DG's reactive-power command over the "
                      "last 200 s (oscillation metric)"),
    "pf_tv": ("pf total variation", ".4f", "Σ_DG Σ_k |pf_k − pf_k−1| over the last 200 s"),
    "fallbacks": ("fallbacks", ".0f", "controller steps that fell back to the last command"),
    "wall_s": ("wall (s)", ".2f", "wall time of the run"),
    "error": ("error", "", "why the run failed"),
}

_STRATEGY_COLOURS = list(qualitative.D3) + list(qualitative.Dark24)


@dataclass
class _Comparison:
    """What was read from a folder written by ``mvmpc compare``."""

    folder: Path
    table: pd.DataFrame
    runs: list[str]
    strategies: list[str]
    md: str | None = None
    info: dict[str, Any] | None = None
    traces: pd.DataFrame | None = None
    notes: list[str] = field(default_factory=list)


def _read_csv(path: Path, required: Sequence[str], what: str) -> pd.DataFrame:
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise ValueError(f"{path}: cannot read it as CSV ({type(exc).__name__}: {exc})") from exc
    missing = [c for c in required if c not in df]
    if missing:
        raise ValueError(f"{path}: not {what}: it has no column "
                         + ", ".join(repr(c) for c in missing))
    return df


def _load_comparison(folder: Path) -> _Comparison:
    csv_path = folder / COMPARE_CSV
    table = _read_csv(csv_path, ("strategy", "run"), "a comparison table (mvmpc compare)")
    if table.empty:
        raise ValueError(f"{csv_path}: has no rows")
    table["strategy"] = table["strategy"].astype(str)
    table["run"] = table["run"].astype(str)
    cmp = _Comparison(folder, table, list(dict.fromkeys(table["run"])),
                      list(dict.fromkeys(table["strategy"])))
    md_path = folder / COMPARE_MD
    if md_path.is_file():
        cmp.md = md_path.read_text(encoding="utf-8")
    json_path = folder / COMPARE_JSON
    if json_path.is_file():
        cmp.info = _read_json(json_path)
    else:
        cmp.notes.append(f"{COMPARE_JSON} is missing (written by mvmpc compare since the HTML "
                         "report): versions, date and strategy settings are unknown.")
    traces_path = folder / COMPARE_TRACES
    if traces_path.is_file():
        tr = _read_csv(traces_path, ("run", "strategy", "t_s"),
                       "a trace file of mvmpc compare")
        tr["run"] = tr["run"].astype(str)
        tr["strategy"] = tr["strategy"].astype(str)
        cmp.traces = tr
    return cmp


def _md_parts(text: str) -> tuple[str | None, str, dict[str, str]]:
    """(``# title``, the text before the first ``##``, {``##`` heading: its text})."""
    title = None
    intro: list[str] = []
    parts: dict[str, list[str]] = {}
    current = intro
    for line in text.splitlines():
        m = re.match(r"^(#{1,2})\s+(.*?)\s*$", line)
        if m and len(m.group(1)) == 1 and title is None:
            title = m.group(2)
        elif m and len(m.group(1)) == 2:
            current = parts.setdefault(m.group(2), [])
        else:
            current.append(line)
    return title, "\n".join(intro).strip(), {k: "\n".join(v).strip() for k, v in parts.items()}


def _verdict_lines(cmp: _Comparison) -> tuple[list[str], str]:
    """The machine-generated verdict lines and where they come from."""
    if cmp.md:
        for heading, body in _md_parts(cmp.md)[2].items():
            if heading.lower().startswith("verdict"):
                lines = [ln.strip() for ln in body.splitlines() if ln.strip()]
                if lines:
                    return lines, COMPARE_MD
    info = cmp.info or {}
    verdict = info.get("verdict") if isinstance(info.get("verdict"), Mapping) else {}
    lines = verdict.get("lines") or str(info.get("statement") or "").splitlines()
    return [str(ln).strip() for ln in lines if str(ln).strip()], COMPARE_JSON


def _lines_html(lines: Sequence[str]) -> str:
    """Markdown lines, each its own paragraph; consecutive ``- `` lines one bullet list."""
    out: list[str] = []
    items: list[str] = []
    for line in [*lines, ""]:
        if re.match(r"^[-*]\s+", line):
            items.append(re.sub(r"^[-*]\s+", "", line))
            continue
        if items:
            out.append("<ul>" + "".join(f"<li>{_inline_md(i)}</li>" for i in items) + "</ul>")
            items = []
        if line:
            out.append(f"<p>{_inline_md(line)}</p>")
    return "\n".join(out)


def _verdict_section(cmp: _Comparison) -> str:
    lines, source = _verdict_lines(cmp)
    if not lines:
        return (f'<p class="note">No verdict: {COMPARE_MD} has no verdict section and '
                f"{COMPARE_JSON} no statement.</p>")
    info = cmp.info or {}
    holds = (info.get("verdict") or {}).get("holds") if isinstance(info.get("verdict"),
                                                                   Mapping) else None
    if holds is None:
        text = " ".join(lines)
        holds = True if "**Yes**" in text else False if "**No**" in text else None
    cls = {True: "holds", False: "fails", None: "open"}[holds]
    html_ = (f'<p class="caption">Machine-generated by <code>mvmpc compare</code> (from '
             f"<code>{_esc(source)}</code>).</p>"
             f'<div class="verdict {cls}">{_lines_html(lines)}</div>')
    if cmp.md:
        intro = _md_parts(cmp.md)[1]
        if intro:
            html_ += "<h3>What was compared</h3>" + markdown_to_html(intro)
    return html_


def _cell_value(x: Any) -> Any:
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and math.isnan(x):
        return None
    return x


def _compare_table(cmp: _Comparison) -> str:
    table = cmp.table
    labels = _strategy_labels(cmp)
    cols = [c for c in table.columns
            if c in ("strategy", "run")
            or table[c].map(lambda x: _cell_value(x) not in (None, "")).any()]
    specs = []
    for c in cols:
        label, fmt, tip = _COMPARE_COLUMNS.get(c, (c, "", ""))
        if c not in _COMPARE_COLUMNS and pd.api.types.is_numeric_dtype(table[c]):
            fmt = ".4g"
        specs.append((c, label, fmt, tip))
    head = "".join(
        f'<th data-type="{"num" if fmt else "text"}" title="{_esc(tip or "sort by this column")}"'
        f">{_esc(label)}</th>" for _c, label, fmt, tip in specs)
    body = []
    for _, row in table.iterrows():
        cells = []
        for c, _label, fmt, _tip in specs:
            val = _cell_value(row[c])
            if c == "strategy":
                tip = labels.get(str(val), "")
                cells.append(f'<td title="{_esc(tip)}">{_esc(val)}</td>')
                continue
            if c == "run":
                cells.append(f'<td><a href="#traces-{_slug(str(val))}">{_esc(val)}</a></td>')
                continue
            if fmt and not isinstance(val, int | float | type(None)):
                val = pd.to_numeric(val, errors="coerce")
                val = None if pd.isna(val) else float(val)
            shown, sort = _fmt(val, fmt) if fmt else (("—", "") if val is None else (str(val),
                                                                                     ""))
            cls = ' class="num"' if fmt else ""
            cells.append(f'<td{cls} data-sort="{_esc(sort)}">{_esc(shown)}</td>')
        failed = str(row.get("status", "ok")) not in ("ok", "nan")
        body.append(f'<tr{" class=failed" if failed else ""}>' + "".join(cells) + "</tr>")
    return (f'<table class="sortable kpi compare"><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(body)}</tbody></table>")


def _strategy_labels(cmp: _Comparison) -> dict[str, str]:
    strategies = (cmp.info or {}).get("strategies")
    out: dict[str, str] = {}
    if isinstance(strategies, Mapping):
        for name, entry in strategies.items():
            if isinstance(entry, Mapping) and entry.get("label"):
                out[str(name)] = str(entry["label"])
    if cmp.md:  # "- `name`: label" in the intro of compare.md
        for m in re.finditer(r"^[-*]\s+`([^`]+)`:\s*(.+)$", _md_parts(cmp.md)[1], re.M):
            out.setdefault(m.group(1), m.group(2).strip())
    return out


def _strategy_colours(strategies: Sequence[str]) -> dict[str, str]:
    return {s: _STRATEGY_COLOURS[i % len(_STRATEGY_COLOURS)] for i, s in enumerate(strategies)}


def _kpi_bars_figure(cmp: _Comparison) -> go.Figure | None:
    """One panel per :data:`COMPARE_CHARTS` KPI: bars per run, grouped by strategy."""
    charts = [c for c in COMPARE_CHARTS if c[0] in cmp.table]
    if not charts:
        return None
    n_cols = 2 if len(charts) > 1 else 1
    n_rows = math.ceil(len(charts) / n_cols)
    row_h, gap = 300, 80
    total = n_rows * row_h + (n_rows - 1) * gap + 150
    fig = make_subplots(rows=n_rows, cols=n_cols, subplot_titles=[c[1] for c in charts],
                        vertical_spacing=gap / total, horizontal_spacing=0.08)
    colours = _strategy_colours(cmp.strategies)
    labels = _strategy_labels(cmp)
    sub = cmp.table.set_index(["run", "strategy"])
    sub = sub[~sub.index.duplicated(keep="last")]
    for s in cmp.strategies:
        for k, (col, title, spec) in enumerate(charts):
            vals, status = [], []
            for r in cmp.runs:
                if (r, s) in sub.index:
                    v = pd.to_numeric(sub.at[(r, s), col], errors="coerce")
                    vals.append(None if pd.isna(v) else float(v))
                    status.append(str(sub.at[(r, s), "status"]) if "status" in sub else "")
                else:
                    vals.append(None)
                    status.append("not run")
            fig.add_trace(go.Bar(
                x=cmp.runs, y=vals, name=s, legendgroup=s, showlegend=k == 0,
                marker_color=colours[s], customdata=[[st, labels.get(s, "")] for st in status],
                hovertemplate=f"<b>{_esc(s)}</b> %{{customdata[1]}}<br>%{{x}}: "
                              f"%{{y:{spec}}} — {_esc(title)}<br>status %{{customdata[0]}}"
                              "<extra></extra>"),
                row=k // n_cols + 1, col=k % n_cols + 1)
    axes = [f"yaxis{'' if i == 0 else i + 1}" for i in range(len(charts))]
    buttons = [{"label": kind, "method": "relayout",
                "args": [{f"{ax}.type": kind for ax in axes}]} for kind in ("linear", "log")]
    fig.update_annotations(font_size=13)
    fig.update_layout(
        template=_TEMPLATE, height=total, barmode="group", bargap=0.18, bargroupgap=0.04,
        margin={"l": 60, "r": 200, "t": 90, "b": 50}, hovermode="closest",
        legend={"title": {"text": "strategy"}, "x": 1.01, "xanchor": "left", "y": 1.0},
        updatemenus=[{"type": "buttons", "direction": "right", "buttons": buttons,
                      "x": 0.0, "xanchor": "left", "y": 1.0 + 70 / total, "yanchor": "bottom",
                      "showactive": True, "active": 0}],
    )
    fig.add_annotation(text="y axes:", x=-0.055, y=1.0 + 78 / total, xref="paper",
                       yref="paper", showarrow=False, xanchor="left", yanchor="bottom")
    return fig


def _band(cmp: _Comparison) -> tuple[float, float]:
    band = (cmp.info or {}).get("band_pu")
    if isinstance(band, list | tuple) and len(band) == 2 and all(
            isinstance(b, int | float) for b in band):
        return float(band[0]), float(band[1])
    setup = control_setup()
    return float(setup.v_min_pu), float(setup.v_max_pu)


def _traces_figure(cmp: _Comparison, run: str, frame: pd.DataFrame) -> go.Figure | None:
    """N18, the run's worst MV bus and the tap position of every strategy, one time axis."""
    v_min, v_max = _band(cmp)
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
    if not rows:
        return None
    gap = 62
    total = sum(h for _, _, h in rows) + gap * (len(rows) - 1) + 110
    fig = make_subplots(rows=len(rows), cols=1, shared_xaxes=True,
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
            mpc = s.startswith("mpc")
            line = {"color": colours[s], "width": 2.2 if mpc else 1.4,
                    "dash": "dash" if s.endswith("exact") else None}
            if col.startswith("tap_pos"):
                fig.add_trace(go.Scatter(
                    **_held_xy(t, y, dropna=True), name=s, legendgroup=s, showlegend=r == 1,
                    mode="lines", line=line, hovertemplate=f"{_esc(s)}: tap %{{y:.0f}}"
                    "<extra></extra>"), row=r, col=1)
            else:
                plotted.append(y)
                fig.add_trace(go.Scatter(
                    **_xy(t, y), name=s, legendgroup=s, showlegend=r == 1, mode="lines",
                    line=line, hovertemplate=f"{_esc(s)}: %{{y:.4f}} p.u.<extra></extra>"),
                    row=r, col=1)
        if col.startswith("tap_pos"):
            fig.update_yaxes(dtick=1, row=r, col=1)
        elif plotted:
            for level in (v_min, v_max):
                fig.add_hline(y=level, line=_BAND_LINE, row=r, col=1)
            fig.update_yaxes(range=_near_band_range(plotted, v_min, v_max), row=r, col=1)
    fig.add_trace(go.Scatter(x=[None], y=[None], mode="lines", name=f"band {v_min:g}–{v_max:g}",
                             line=_BAND_LINE, legendgroup="band"), row=1, col=1)
    fig.update_xaxes(showticklabels=True)
    fig.update_xaxes(title_text="t (s)", row=len(rows), col=1)
    if t_all:
        fig.update_xaxes(range=[min(t_all), max(t_all)])
    fig.update_annotations(font_size=12, xanchor="left", x=0.0)
    fig.update_layout(template=_TEMPLATE, height=total, hovermode="x unified",
                      margin={"l": 60, "r": 190, "t": 40, "b": 50}, uirevision=run,
                      legend={"x": 1.01, "xanchor": "left", "y": 1.0, "font": {"size": 11},
                              "title": {"text": "strategy"}})
    return fig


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


def _png_inline(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img class="static" alt="{_esc(alt)}" src="data:image/png;base64,{data}">'


def _traces_section(cmp: _Comparison) -> tuple[str, list[str]]:
    """The per-run overlays (HTML) and the ids of the plots drawn."""
    parts, ids = [], []
    if cmp.traces is None:
        parts.append(f'<p class="note">{COMPARE_TRACES} is missing (written by mvmpc compare '
                     "since the HTML report): no interactive traces; the static N18 overlays "
                     "follow where present.</p>")
    else:
        parts.append('<p class="caption">Drag to zoom (the panels of a run share the time '
                     "axis), double-click to reset; click a strategy in the legend to hide it "
                     "in every panel, double-click to show it alone.</p>")
    for run in cmp.runs:
        sid = f"traces-{_slug(run)}"
        body = ""
        frame = None if cmp.traces is None else cmp.traces[cmp.traces["run"] == run]
        fig = None if frame is None or frame.empty else _traces_figure(cmp, run, frame)
        if fig is not None:
            div = f"plot-traces-{_slug(run)}"
            ids.append(div)
            body = _fig_html(fig, div)
        else:
            png = cmp.folder / f"n18_{run}.png"
            if png.is_file():
                body = _png_inline(png, f"{run}: N18, all strategies")
            else:
                body = f'<p class="note">No time series of {_esc(run)} in the folder.</p>'
        parts.append(f'<section class="run" id="{sid}"><h3>{_esc(run)}</h3>{body}</section>')
    return "\n".join(parts), ids


def _compare_provenance(cmp: _Comparison) -> str:
    info = cmp.info or {}
    parts: list[str] = []
    writer = [("report written by", f"mvmpc {__version__} (mvmpc.report.html)"),
              ("plotly (embedded plotly.js)", plotly.__version__)]
    versions = info.get("versions") if isinstance(info.get("versions"), Mapping) else {}
    parts.append("<h3>Software</h3>" + _kv_table([*versions.items(), *writer]))
    keys = (("started (UTC)", "started_utc"), ("finished (UTC)", "finished_utc"),
            ("wall (s)", "wall_s"), ("quick", "quick"), ("hours (Experiment 1)", "hours"),
            ("model", "model"), ("DGs driven by the local laws", "local_dgs"),
            ("voltage band (p.u.)", "band_pu"))
    rows = [(label, ", ".join(map(str, info[k])) if isinstance(info[k], list) else info[k])
            for label, k in keys if k in info]
    if rows:
        parts.append("<h3>Comparison</h3>" + _kv_table(rows))
    runs = info.get("runs")
    if isinstance(runs, list) and runs:
        body = []
        for r in runs:
            if not isinstance(r, Mapping):
                continue
            events = "; ".join(
                f"{e.get('type', 'event')} at {_plain(e.get('t_s'))} s: " + ", ".join(
                    f"{k}={_plain(v)}" for k, v in e.items() if k not in ("type", "t_s"))
                for e in r.get("events") or [] if isinstance(e, Mapping))
            body.append("<tr>" + "".join(f"<td>{_esc(_plain(r.get(k)))}</td>" for k in (
                "name", "experiment", "hour", "duration_s", "worst_node"))
                + f"<td>{_esc(events or '—')}</td></tr>")
        parts.append("<h3>Runs</h3><table class=\"kv\"><thead><tr><th>run</th><th>experiment"
                     "</th><th>hour</th><th>duration (s)</th><th>worst MV bus</th><th>events"
                     f"</th></tr></thead><tbody>{''.join(body)}</tbody></table>")
    strategies = info.get("strategies")
    labels = _strategy_labels(cmp)
    rows_s = []
    for s in cmp.strategies:
        entry = strategies.get(s) if isinstance(strategies, Mapping) else None
        settings = {k: v for k, v in (entry or {}).items() if k not in ("label", "class")}
        detail = (f"<details><summary>settings</summary>{_json_pre(settings)}</details>"
                  if settings else "—")
        cls = (entry or {}).get("class", "")
        rows_s.append(f"<tr><th>{_esc(s)}</th><td>{_esc(labels.get(s, ''))}</td>"
                      f"<td><code>{_esc(cls)}</code></td><td>{detail}</td></tr>")
    parts.append("<h3>Strategies</h3><p>As <code>mvmpc compare</code> recorded them (the "
                 "controller each strategy was built with, in the first run).</p>"
                 '<table class="kv strategies"><thead><tr><th>strategy</th><th>description</th>'
                 "<th>controller</th><th>settings</th></tr></thead><tbody>"
                 + "".join(rows_s) + "</tbody></table>")
    for note in cmp.notes:
        parts.append(f'<p class="note">{_esc(note)}</p>')
    return "\n".join(parts)


def _write_compare_report(folder: Path) -> Path:
    cmp = _load_comparison(folder)
    md_title, _intro, md_parts = _md_parts(cmp.md) if cmp.md else (None, "", {})

    kpi_caption = ""
    results = md_parts.get("Results", "")
    text = "\n".join(ln for ln in results.splitlines() if not ln.lstrip().startswith("|"))
    if text.strip():
        kpi_caption = markdown_to_html(text)
    kpi_html = ('<p class="caption">One row per run × strategy, every column of '
                f"<code>{COMPARE_CSV}</code>; click a column header to sort, hover it for its "
                "definition; failed runs are shaded.</p>" + kpi_caption + _compare_table(cmp))
    osc = md_parts.get("Oscillation metric")
    if osc:
        kpi_html += "<h3>Oscillation metric</h3>" + markdown_to_html(osc)

    bars = _kpi_bars_figure(cmp)
    if bars is not None:
        charts_html = ('<p class="caption">Per run (operating point), one bar per strategy; '
                       "the buttons switch the y axes between linear and logarithmic (zero "
                       "bars vanish on a log axis); click a legend entry to hide a strategy."
                       "</p>" + _fig_html(bars, "plot-kpi-bars"))
    else:
        charts_html = f'<p class="note">{COMPARE_CSV} has none of the charted KPI columns.</p>'
    from mvmpc.report.pareto import PARETO_CAPTION, pareto_figure, pareto_table_html

    pareto = pareto_figure(cmp.info, _strategy_colours(cmp.strategies), template=_TEMPLATE)
    if pareto is not None:  # compare.json records the front since the Pareto verdict
        charts_html += (PARETO_CAPTION + pareto_table_html(cmp.info)
                        + _fig_html(pareto, "plot-pareto"))
    traces_html, _ids = _traces_section(cmp)

    sections = {
        "verdict": _verdict_section(cmp), "kpis": kpi_html, "charts": charts_html,
        "traces": traces_html, "provenance": _compare_provenance(cmp),
        "files": _files_list(folder, "<p>The static PNG figures (<code>kpis_*.png</code>, "
                                     "<code>n18_*.png</code>) and the tables are kept beside "
                                     "this page; links are relative to the folder.</p>"),
    }
    toc_runs = "".join(f'<li><a href="#traces-{_slug(r)}">{_esc(r)}</a></li>' for r in cmp.runs)
    toc = "".join(
        f'<li><a href="#{sid}">{_esc(title)}</a>'
        + (f"<ol>{toc_runs}</ol>" if sid == "traces" and len(cmp.runs) > 1 else "") + "</li>"
        for sid, title in COMPARE_SECTIONS.items())
    body = "\n".join(
        f'<section id="{sid}"><h2>{_esc(COMPARE_SECTIONS[sid])}</h2>\n{content}\n</section>'
        for sid, content in sections.items())
    title = md_title or "mvmpc: the MPC against the DSO baselines"
    sub = (f"<code>mvmpc compare</code>: {len(cmp.strategies)} strategies × {len(cmp.runs)} "
           f"runs ({_esc(', '.join(cmp.runs))}) from <code>{_esc(folder.resolve())}</code>")
    path = folder / HTML_FILE
    path.write_text(_page(title, sub, toc, body), encoding="utf-8")
    return path


def _page(title: str, sub: str, toc: str, body: str) -> str:
    """The whole HTML document: plotly.js, the error recorder and the sort script inline."""
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="mvmpc {_esc(__version__)}, plotly {_esc(plotly.__version__)}">
<title>{_esc(title)}</title>
<style>{_CSS}</style>
<script>{_ERROR_JS}</script>
<script>window.PlotlyConfig = {{MathJaxConfig: 'local'}};</script>
<script type="text/javascript">{get_plotlyjs()}</script>
</head>
<body>
<main>
<header class="page">
<h1>{_esc(title)}</h1>
<p class="subtitle">{sub}</p>
</header>
<pre id="js-errors"></pre>
<nav class="toc"><strong>Contents</strong><ol>{toc}</ol></nav>
{body}
</main>
<script>{_SORT_JS}</script>
</body>
</html>
"""


def _headline(runs: Sequence[_Run]) -> str:
    names = [r.name for r in runs if r.frame is not None]
    for preferred in ("exp1_7am_paper", "exp1_7am_exact"):
        if preferred in names:
            return preferred
    return names[0] if names else ""


def write_html_report(run_dir: str | Path, *, instant_s: float | None = None) -> Path:
    """Write ``report.html`` into an mvmpc output folder and return its path.

    Parameters
    ----------
    run_dir : str or Path
        A folder written by ``mvmpc reproduce`` (``summary.json``, one sub-folder per run with
        ``timeseries.csv``, ``report.md``, ...), by ``mvmpc compare`` (``compare.csv``, with
        ``compare.md``, ``compare.json`` and ``compare_traces.csv`` when present) or by
        ``mvmpc simulate`` (``timeseries.csv`` and ``run.json``).
    instant_s : float, optional
        Instant (s) at which the network diagram shows the bus voltages first; the slider offers
        it beside evenly spaced instants. Default: the last sample. Not for a comparison (its
        page has no network diagram).

    Returns
    -------
    Path
        ``run_dir / "report.html"``: one self-contained file (plotly.js embedded, no network
        access needed to open it).

    Raises
    ------
    ValueError
        If ``run_dir`` is not an mvmpc output folder (the message names the folder and what is
        missing), a file in it cannot be read, or ``instant_s`` lies outside the runs' time span
        (or is given for a comparison).
    """
    folder = Path(run_dir)
    if (folder.is_dir() and not (folder / SUMMARY_FILE).is_file()
            and ((folder / "sweep.json").is_file() or (folder / "kpis.parquet").is_file())):
        from mvmpc.report.sweep_html import write_sweep_report  # a sweep folder (mvmpc sweep)

        return write_sweep_report(folder, instant_s=instant_s)
    if (folder.is_dir() and not (folder / SUMMARY_FILE).is_file()
            and (folder / COMPARE_CSV).is_file()):
        if instant_s is not None:
            raise ValueError(f"{folder}: a comparison page has no network diagram, so "
                             "instant_s cannot be used")
        return _write_compare_report(folder)
    out = _load_output(folder)
    setup = control_setup()
    v_min = float(next((r.kpis["v_min_pu"] for r in out.runs if "v_min_pu" in r.kpis),
                       setup.v_min_pu))
    v_max = float(next((r.kpis["v_max_pu"] for r in out.runs if "v_max_pu" in r.kpis),
                       setup.v_max_pu))
    plotted = [r for r in out.runs if r.frame is not None]
    if instant_s is not None and not plotted:
        raise ValueError(f"{folder}: no run has a time series, so instant_s cannot be used")

    net, oltc_name, why_not = _network_for(out)
    bus_feeder: dict[str, int] = {}
    if net is not None and "feeder" in net.bus:
        bus_feeder = {str(n): int(f) for n, f in zip(net.bus["name"], net.bus["feeder"],
                                                     strict=True) if pd.notna(f)}

    # ---- sections
    toc_runs = "".join(f'<li><a href="#run-{_slug(r.name)}">{_esc(r.name)}</a></li>'
                       for r in out.runs)
    toc = "".join(
        f'<li><a href="#{sid}">{_esc(title)}</a>'
        + (f"<ol>{toc_runs}</ol>" if sid == "runs" and len(out.runs) > 1 else "") + "</li>"
        for sid, title in SECTIONS.items() if sid != "paper" or out.kind == "reproduce")

    headline = _headline(out.runs)
    if net is not None and plotted:
        fig = _network_figure(net, oltc_name, setup, plotted, instant_s, headline)
        network_html = (
            '<p class="caption">Schematic of the MV network: x is the distance from the 20 kV '
            "busbar along the lines, each feeder runs along its own lane and side branches "
            "branch off outward (MV/LV transformers and LV buses not drawn). Buses are "
            "coloured by |V| (blue 0.9 – white 1.0 – red 1.1 p.u.; dark purple above 1.1); the "
            "controlled nodes have a black ring and a label; triangles mark the DGs (green: "
            "power-factor reference set by the MPC, purple: measured disturbance); the "
            "diamond is the OLTC with its tap position. The slider picks the instant"
            + (", the menu the run" if len(plotted) > 1 else "") + ".</p>"
            + _fig_html(fig, "plot-network"))
    else:
        reason = why_not or "no time series"
        network_html = f'<p class="note">No network diagram: {_esc(reason)}.</p>'

    kpi_html = ('<p class="caption">Click a column header to sort. Violations and times are '
                f"measured against the band {v_min:g}–{v_max:g} p.u. on the controlled nodes; "
                "\"after settle\" excludes the first "
                f"{_fmt(out.runs[0].kpis.get('settle_s', 60.0), '.0f')[0]} s; slack time counts "
                "ε above 1e-4 p.u.; definitions in <code>mvmpc.report.kpis.run_kpis</code>.</p>"
                + _kpi_table(out.runs))

    if out.kind == "reproduce":
        if out.report_md:
            paper_html = ('<p class="caption">From <code>report.md</code>: each statement the '
                          "paper makes beside what this reproduction shows, with the numbers.</p>"
                          + markdown_to_html(out.report_md))
        else:
            paper_html = f'<p class="note">{REPORT_MD_FILE} is missing from the folder.</p>'
    else:
        paper_html = ""

    run_parts = []
    for run in out.runs:
        sid = f"run-{_slug(run.name)}"
        body = _run_intro(run)
        if run.frame is not None:
            body += ('<p class="caption">Drag to zoom (all panels share the time axis), '
                     "double-click to reset, click a legend entry to hide a trace.</p>")
            body += _fig_html(_run_figure(run, setup, bus_feeder, v_min, v_max),
                              f"plot-{_slug(run.name)}")
        else:
            body += f'<p class="note">{_esc(run.problem)}</p>'
        run_parts.append(f'<section class="run" id="{sid}"><h3>{_esc(_run_title(run))}</h3>'
                         f"{body}</section>")

    if out.kind == "reproduce":
        # a summary.json may name itself (``mvmpc day`` writes this layout too)
        title = str((out.summary or {}).get("title") or "mvmpc reproduction of Farina et al.")
        sub = (f"MPC of voltage profiles in MV networks with distributed generation — "
               f"{len(out.runs)} closed-loop runs from <code>{_esc(folder.resolve())}</code>")
    else:
        title = f"mvmpc run {out.runs[0].name}"
        scen_file = (out.run_info or {}).get("scenario_file")
        sub = (f"single <code>mvmpc simulate</code> run from <code>{_esc(folder.resolve())}"
               "</code>" + (f", scenario <code>{_esc(scen_file)}</code>" if scen_file else ""))

    sections = {
        "network": network_html, "kpis": kpi_html, "paper": paper_html,
        "runs": "\n".join(run_parts), "provenance": _provenance(out), "files": _files(out),
    }
    body = "\n".join(
        f'<section id="{sid}"><h2>{_esc(SECTIONS[sid])}</h2>\n{content}\n</section>'
        for sid, content in sections.items() if sid != "paper" or out.kind == "reproduce")

    page = _page(title, sub, toc, body)
    path = folder / HTML_FILE
    path.write_text(page, encoding="utf-8")
    return path
