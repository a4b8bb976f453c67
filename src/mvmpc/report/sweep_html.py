"""The HTML page of a sweep folder (``mvmpc sweep``): KPI distributions per strategy.

:func:`write_sweep_report` reads ``kpis.parquet`` (or, for a sweep still running, the per-run
files under ``runs/``) and ``sweep.json`` and writes ``report.html`` with, in order:

* a summary: counts per status, the sweep's settings and its random disturbances;
* the distribution of each KPI of :data:`SWEEP_CHARTS` per strategy (box plots over the runs that
  finished ``ok``; every run drawn as a point up to :data:`MAX_POINTS_PER_BOX` per box);
* the same per operating point (boxes grouped by strategy);
* a sortable table of n, median and 95th percentile (linear interpolation, numpy's default) per
  strategy over all operating points and per strategy × operating point;
* the runs that failed or raised, with their error and sampled parameters;
* what produced it (versions, spec and its sha256, model files, scheduler, timings, seed).

It uses the page, styles and scripts of :mod:`mvmpc.report.html` (plotly.js embedded once, no
network access needed to open it).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import plotly
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from mvmpc import __version__
from mvmpc.report.html import (
    _TEMPLATE,
    HTML_FILE,
    _esc,
    _fig_html,
    _files_list,
    _fmt,
    _json_pre,
    _kv_table,
    _page,
    _strategy_colours,
)
from mvmpc.scenarios.sweep_layout import (
    ID_COLUMNS,
    KPIS_FILE,
    RUNS_DIR,
    STATUS_COLUMNS,
    SWEEP_JSON,
    VOLATILE_COLUMNS,
)

__all__ = ["MAX_POINTS_PER_BOX", "SWEEP_CHARTS", "SWEEP_SECTIONS", "kpi_summary",
           "write_sweep_report"]

SWEEP_SECTIONS: dict[str, str] = {
    "summary": "Summary",
    "distributions": "KPI distributions per strategy",
    "hours": "Per operating point",
    "table": "Medians and 95th percentiles",
    "failures": "Failed runs",
    "provenance": "What produced this report",
    "files": "Files in this folder",
}
"""Section ids and titles of a sweep page, in order."""

SWEEP_CHARTS: tuple[tuple[str, str, str], ...] = (
    # column of kpis.parquet, panel title, number format
    ("violation_integral_pus", "violation integral (p.u.·s)", ".4g"),
    ("time_outside_s", "time outside the band (s)", ".4g"),
    ("max_violation_pu", "max violation (p.u.)", ".4g"),
    ("max_abs_dev_pu", "max |V − 1| (p.u.)", ".4g"),
    ("tap_operations", "tap operations", ".4g"),
    ("losses_mwh", "network losses (MWh)", ".4g"),
    ("dg_q_energy_mvarh", "DG reactive energy (Mvarh)", ".4g"),
    ("osc_reversals", "command reversals (oscillation)", ".4g"),
)
"""The KPIs drawn and tabulated on a sweep page."""

HOUR_CHARTS = ("violation_integral_pus", "time_outside_s", "max_abs_dev_pu", "losses_mwh")
"""The KPIs drawn per operating point."""

MAX_POINTS_PER_BOX = 200
"""Up to this many runs per box every run is drawn beside the box; above, only outliers."""

_HOURS = ("1am", "7am", "1pm", "7pm")


# ------------------------------------------------------------------------------------ reading


def _load(folder: Path) -> tuple[pd.DataFrame, dict[str, Any], list[str]]:
    notes: list[str] = []
    info: dict[str, Any] = {}
    jpath = folder / SWEEP_JSON
    if jpath.is_file():
        try:
            info = json.loads(jpath.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            notes.append(f"{SWEEP_JSON} cannot be read ({type(exc).__name__}: {exc}).")
    else:
        notes.append(f"{SWEEP_JSON} is missing: no provenance or settings to show.")
    kpath = folder / KPIS_FILE
    if kpath.is_file():
        try:
            table = pd.read_parquet(kpath)
        except Exception as exc:  # pyarrow raises several kinds for a damaged file
            raise ValueError(f"{kpath}: cannot read it as Parquet ({type(exc).__name__}: "
                             f"{exc})") from exc
    else:
        parts = []
        for p in sorted((folder / RUNS_DIR).glob("*.parquet")):
            try:
                parts.append(pd.read_parquet(p))
            except Exception:  # a damaged run file: skipped, as the runner does
                continue
        if not parts:
            raise ValueError(f"{folder}: not a finished sweep folder: no {KPIS_FILE} and no "
                             f"run files under {RUNS_DIR}/")
        table = pd.concat(parts, ignore_index=True)
        notes.append(f"{KPIS_FILE} is not written yet (the sweep is running or was killed): "
                     f"the page shows the {len(table)} run files under {RUNS_DIR}/.")
    missing = [c for c in ("scenario_id", "strategy", "hour", "status") if c not in table]
    if missing:
        raise ValueError(f"{kpath}: not a sweep table: it has no column "
                         + ", ".join(repr(c) for c in missing))
    return table, info, notes


def _order(values: Sequence[str], preferred: Sequence[str]) -> list[str]:
    seen = list(dict.fromkeys(str(v) for v in values))
    first = [p for p in preferred if p in seen]
    return first + [v for v in seen if v not in first]


# ------------------------------------------------------------------------------------ numbers


def kpi_summary(table: pd.DataFrame, kpis: Sequence[str], by: Sequence[str]) -> pd.DataFrame:
    """n (ok runs), n not ok, and per KPI its median and 95th percentile over the ``ok`` runs.

    Parameters
    ----------
    table : DataFrame
        ``kpis.parquet``.
    kpis : sequence of str
        KPI columns.
    by : sequence of str
        Grouping columns (``["strategy"]`` or ``["strategy", "hour"]``).

    Returns
    -------
    DataFrame
        One row per group (in first-appearance order): ``by``, ``n_ok``, ``n_not_ok`` and
        ``<kpi>_median``, ``<kpi>_p95`` (NaN when no ok run has a finite value).
    """
    rows = []
    for key, grp in table.groupby(list(by), sort=False):
        key = key if isinstance(key, tuple) else (key,)
        ok = grp[grp["status"] == "ok"]
        row: dict[str, Any] = dict(zip(by, key, strict=True))
        row["n_ok"] = len(ok)
        row["n_not_ok"] = int((grp["status"] != "ok").sum())
        for k in kpis:
            x = pd.to_numeric(ok[k], errors="coerce").to_numpy(dtype=float) if k in ok else []
            x = x[np.isfinite(x)] if len(x) else np.array([])
            row[f"{k}_median"] = float(np.median(x)) if x.size else math.nan
            row[f"{k}_p95"] = float(np.percentile(x, 95)) if x.size else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------------ figures


def _ok(table: pd.DataFrame) -> pd.DataFrame:
    return table[table["status"] == "ok"]


def _log_buttons(n_axes: int, total: float) -> list[dict[str, Any]]:
    axes = [f"yaxis{'' if i == 0 else i + 1}" for i in range(n_axes)]
    buttons = [{"label": kind, "method": "relayout",
                "args": [{f"{ax}.type": kind for ax in axes}]} for kind in ("linear", "log")]
    return [{"type": "buttons", "direction": "right", "buttons": buttons, "x": 0.0,
             "xanchor": "left", "y": 1.0 + 60 / total, "yanchor": "bottom", "showactive": True,
             "active": 0}]


def _hover(table: pd.DataFrame) -> tuple[list[list[Any]], str]:
    cols = [c for c in ("scenario_id", "sample", "hour") if c in table]
    data = table[cols].astype(str).to_numpy().tolist()
    tmpl = "<br>".join(f"{c} %{{customdata[{i}]}}" for i, c in enumerate(cols))
    return data, tmpl


def _distributions_figure(table: pd.DataFrame, strategies: Sequence[str]) -> go.Figure | None:
    charts = [c for c in SWEEP_CHARTS if c[0] in table]
    ok = _ok(table)
    if not charts or ok.empty:
        return None
    n_cols = 2
    n_rows = math.ceil(len(charts) / n_cols)
    row_h, gap = 290, 80
    total = n_rows * row_h + (n_rows - 1) * gap + 140
    fig = make_subplots(rows=n_rows, cols=n_cols, subplot_titles=[c[1] for c in charts],
                        vertical_spacing=gap / total, horizontal_spacing=0.08)
    colours = _strategy_colours(strategies)
    for s in strategies:
        sub = ok[ok["strategy"] == s]
        if sub.empty:
            continue
        custom, tmpl = _hover(sub)
        points = "all" if len(sub) <= MAX_POINTS_PER_BOX else "outliers"
        for k, (col, title, spec) in enumerate(charts):
            y = pd.to_numeric(sub[col], errors="coerce").to_numpy(dtype=float)
            fig.add_trace(go.Box(
                y=y, x=[s] * len(y), name=s, legendgroup=s, showlegend=k == 0,
                marker_color=colours[s], boxpoints=points, jitter=0.4, pointpos=0,
                marker={"size": 4, "opacity": 0.6}, customdata=custom,
                hovertemplate=f"<b>{_esc(s)}</b><br>{_esc(title)}: %{{y:{spec}}}<br>{tmpl}"
                              "<extra></extra>"),
                row=k // n_cols + 1, col=k % n_cols + 1)
    fig.update_annotations(font_size=13)
    fig.update_layout(template=_TEMPLATE, height=total, margin={"l": 60, "r": 200, "t": 90,
                                                                 "b": 50},
                      legend={"title": {"text": "strategy"}, "x": 1.01, "xanchor": "left",
                              "y": 1.0},
                      updatemenus=_log_buttons(len(charts), total))
    return fig


def _hours_figure(table: pd.DataFrame, strategies: Sequence[str], hours: Sequence[str],
                  ) -> go.Figure | None:
    charts = [c for c in SWEEP_CHARTS if c[0] in HOUR_CHARTS and c[0] in table]
    ok = _ok(table)
    if not charts or ok.empty:
        return None
    row_h, gap = 300, 80
    total = len(charts) * row_h + (len(charts) - 1) * gap + 140
    fig = make_subplots(rows=len(charts), cols=1, subplot_titles=[c[1] for c in charts],
                        vertical_spacing=gap / total, shared_xaxes=False)
    colours = _strategy_colours(strategies)
    for s in strategies:
        sub = ok[ok["strategy"] == s]
        if sub.empty:
            continue
        custom, tmpl = _hover(sub)
        for k, (col, title, spec) in enumerate(charts):
            fig.add_trace(go.Box(
                x=sub["hour"].astype(str).tolist(),
                y=pd.to_numeric(sub[col], errors="coerce").to_numpy(dtype=float),
                name=s, legendgroup=s, showlegend=k == 0, marker_color=colours[s],
                boxpoints="outliers", customdata=custom,
                hovertemplate=f"<b>{_esc(s)}</b><br>{_esc(title)}: %{{y:{spec}}}<br>{tmpl}"
                              "<extra></extra>"),
                row=k + 1, col=1)
    fig.update_xaxes(categoryorder="array", categoryarray=list(hours))
    fig.update_annotations(font_size=13)
    fig.update_layout(template=_TEMPLATE, height=total, boxmode="group",
                      margin={"l": 60, "r": 200, "t": 90, "b": 50},
                      legend={"title": {"text": "strategy"}, "x": 1.01, "xanchor": "left",
                              "y": 1.0},
                      updatemenus=_log_buttons(len(charts), total))
    return fig


# ------------------------------------------------------------------------------------ tables


def _num_cell(x: Any, spec: str = ".4g") -> str:
    v = None if x is None or (isinstance(x, float) and not math.isfinite(x)) else float(x)
    shown, sort = _fmt(v, spec)
    return f'<td class="num" data-sort="{_esc(sort)}">{_esc(shown)}</td>'


def _summary_table(table: pd.DataFrame, by: Sequence[str], table_id: str) -> str:
    kpis = [c for c, _t, _s in SWEEP_CHARTS if c in table]
    summ = kpi_summary(table, kpis, by)
    titles = dict((c, t) for c, t, _s in SWEEP_CHARTS)
    head = "".join(f'<th data-type="text" title="sort by this column">{_esc(b)}</th>'
                   for b in by)
    head += ('<th data-type="num" title="runs that finished ok">n ok</th>'
             '<th data-type="num" title="failed or raised">n failed</th>')
    for k in kpis:
        for stat in ("median", "p95"):
            head += (f'<th data-type="num" title="{_esc(titles[k])}: {stat} over the ok runs" '
                     f'data-kpi="{k}" data-stat="{stat}">{_esc(titles[k])} {stat}</th>')
    body = []
    for _, r in summ.iterrows():
        cells = "".join(f"<td>{_esc(r[b])}</td>" for b in by)
        cells += _num_cell(r["n_ok"], ".0f") + _num_cell(r["n_not_ok"], ".0f")
        cells += "".join(_num_cell(r[f"{k}_{stat}"]) for k in kpis for stat in ("median", "p95"))
        key = "/".join(str(r[b]) for b in by)
        body.append(f'<tr data-key="{_esc(key)}">{cells}</tr>')
    return (f'<table class="sortable kpi sweep-summary" id="{table_id}"><thead><tr>{head}</tr>'
            f"</thead><tbody>{''.join(body)}</tbody></table>")


def _failures(table: pd.DataFrame, info: Mapping[str, Any]) -> str:
    bad = table[~table["status"].isin(["ok", "pending"])]
    pending = int((table["status"] == "pending").sum())
    parts = []
    if pending:
        parts.append(f'<p class="note">{pending} scenarios have no result yet (status '
                     "<code>pending</code>): the sweep was interrupted or is running; run "
                     "<code>mvmpc sweep</code> again to finish them.</p>")
    if bad.empty:
        parts.append("<p>No run failed.</p>")
        return "".join(parts)
    fixed = set(ID_COLUMNS) | set(STATUS_COLUMNS) | set(VOLATILE_COLUMNS)
    kpi_cols = {c for c, _t, _s in SWEEP_CHARTS}
    params = [c for c in table.columns if c not in fixed and c not in kpi_cols
              and not c.startswith(("violation", "time_outside", "v_", "n18", "slack", "pf_tv",
                                    "fallbacks", "sim_end", "traceback"))]
    tracebacks = {f.get("scenario_id"): f.get("traceback")
                  for f in info.get("failures") or [] if isinstance(f, Mapping)}
    parts.append(f"<p>{len(bad)} runs did not finish <code>ok</code>: <code>failed</code> = the "
                 "plant's simulation failed (a result of the scenario, e.g. voltage collapse); "
                 "<code>error</code> = the task raised. A re-run of <code>mvmpc sweep</code> "
                 "retries them.</p>")
    head = ("<th>scenario</th><th>sample</th><th>hour</th><th>strategy</th><th>status</th>"
            "<th>error type</th><th>error</th><th>simulated to (s)</th><th>sampled parameters"
            "</th>")
    rows = []
    for _, r in bad.iterrows():
        ps = ", ".join(f"{c}={_fmt(r[c], '.4g')[0] if isinstance(r[c], float) else r[c]}"
                       for c in params)
        tb = tracebacks.get(r["scenario_id"])
        err = _esc(r.get("error", ""))
        if tb:
            err += f"<details><summary>traceback</summary><pre>{_esc(tb)}</pre></details>"
        rows.append(
            f'<tr class="failed" data-id="{_esc(r["scenario_id"])}"><td><code>'
            f'{_esc(r["scenario_id"])}</code></td><td>{_esc(r.get("sample", ""))}</td>'
            f'<td>{_esc(r["hour"])}</td><td>{_esc(r["strategy"])}</td>'
            f'<td>{_esc(r["status"])}</td><td>{_esc(r.get("error_type", ""))}</td>'
            f"<td>{err}</td><td>{_esc(_fmt(r.get('sim_end_s'), '.0f')[0])}</td>"
            f"<td>{_esc(ps)}</td></tr>")
    parts.append(f'<table class="kv failures"><thead><tr>{head}</tr></thead><tbody>'
                 f"{''.join(rows)}</tbody></table>")
    return "".join(parts)


def _dist_text(d: Any) -> str:
    if isinstance(d, Mapping):
        return ", ".join(f"{k} {v}" for k, v in d.items())
    return str(d)


def _summary(table: pd.DataFrame, info: Mapping[str, Any]) -> str:
    spec = info.get("spec") if isinstance(info.get("spec"), Mapping) else {}
    st = table["status"].value_counts().to_dict()
    counts = [("status of the sweep", info.get("status", "—")),
              ("scenarios", len(table))]
    counts += [(f"runs {k}", int(st.get(k, 0))) for k in ("ok", "failed", "error", "pending")]
    c = info.get("counts") or {}
    if c:
        counts += [("skipped (already done) in the last call", c.get("skipped")),
                   ("run by the last call", c.get("submitted"))]
    settings = [(k, ", ".join(map(str, v)) if isinstance(v, list) else v)
                for k, v in spec.items() if k not in ("disturbances",)]
    parts = ['<div class="summary-grid"><div><h3>Runs</h3>' + _kv_table(counts) + "</div>",
             "<div><h3>Settings</h3>" + _kv_table(settings) + "</div></div>"]
    dists = spec.get("disturbances") or []
    if dists:
        rows = []
        for j, d in enumerate(dists):
            if not isinstance(d, Mapping):
                continue
            what = d.get("dg", d.get("load"))
            what = ", ".join(what) if isinstance(what, list) else what
            size = d.get("final_mw", d.get("factor"))
            size_label = ("final P (MW)" if "final_mw" in d else "factor" if "factor" in d
                          else "")
            rows.append(
                f"<tr><td>{_esc(d.get('name') or f'd{j}')}</td><td>{_esc(d.get('kind'))}</td>"
                f"<td>{_esc(what)}</td><td>{_esc(size_label)} "
                f"{_esc(_dist_text(size)) if size is not None else '—'}</td>"
                f"<td>{_esc(_dist_text(d.get('t_s')))}</td>"
                f"<td>{_esc(d.get('probability', 1.0))}</td></tr>")
        parts.append("<h3>Random disturbances (drawn per sample, shared by every strategy and "
                     "operating point)</h3><table class=\"kv\"><thead><tr><th>columns</th>"
                     "<th>kind</th><th>element (one drawn)</th><th>size</th><th>time (s)</th>"
                     f"<th>probability</th></tr></thead><tbody>{''.join(rows)}</tbody></table>")
    return "\n".join(parts)


def _provenance(info: Mapping[str, Any], notes: Sequence[str]) -> str:
    prov = info.get("provenance") if isinstance(info.get("provenance"), Mapping) else {}
    parts: list[str] = []
    writer = [("report written by", f"mvmpc {__version__} (mvmpc.report.sweep_html)"),
              ("plotly (embedded plotly.js)", plotly.__version__)]
    versions = prov.get("versions") if isinstance(prov.get("versions"), Mapping) else {}
    parts.append("<h3>Software</h3>" + _kv_table([*versions.items(),
                                                  ("git commit", prov.get("git_commit")),
                                                  ("git dirty", prov.get("git_dirty")),
                                                  *writer]))
    spec_file = info.get("spec_file") if isinstance(info.get("spec_file"), Mapping) else {}
    rows = [("sweep", info.get("name")), ("started (UTC)", info.get("started_utc")),
            ("updated (UTC)", info.get("updated_utc")), ("wall (s)", info.get("wall_s")),
            ("spec sha256 (validated content)", info.get("spec_sha256")),
            ("spec file", spec_file.get("path")), ("spec file sha256", spec_file.get("sha256")),
            ("seed", (info.get("spec") or {}).get("seed"))]
    sched = info.get("scheduler") if isinstance(info.get("scheduler"), Mapping) else {}
    rows += [(f"scheduler {k}", v) for k, v in sched.items()]
    timings = info.get("timings") if isinstance(info.get("timings"), Mapping) else {}
    rows += [(f"time {k}", v) for k, v in timings.items()]
    parts.append("<h3>Sweep</h3>" + _kv_table(rows))
    models = prov.get("model_files") if isinstance(prov.get("model_files"), Mapping) else {}
    if models:
        mrows = "".join(
            f"<tr><th>{_esc(k)}</th><td>{_esc(m.get('file'))}</td><td><code>"
            f"{_esc(m.get('sha256'))}</code></td><td>{_esc(m.get('method'))} at "
            f"{_esc(m.get('operating_point'))}</td><td>{_esc(m.get('seeds'))}</td></tr>"
            for k, m in models.items() if isinstance(m, Mapping))
        parts.append("<h3>Models (identified once, shipped to every worker)</h3>"
                     '<table class="kv"><thead><tr><th>inputs</th><th>file</th><th>sha256</th>'
                     f"<th>identification</th><th>seeds</th></tr></thead><tbody>{mrows}</tbody>"
                     "</table>")
    cols = info.get("columns") if isinstance(info.get("columns"), Mapping) else {}
    if cols.get("volatile"):
        parts.append("<p>Columns that depend on the machine and schedule (not compared between "
                     "runs): " + ", ".join(f"<code>{_esc(c)}</code>" for c in cols["volatile"])
                     + "; every other column is deterministic for the seed.</p>")
    if info.get("spec"):
        parts.append("<h3>Spec (as validated)</h3>" + _json_pre(info["spec"]))
    for note in notes:
        parts.append(f'<p class="note">{_esc(note)}</p>')
    return "\n".join(parts)


# ------------------------------------------------------------------------------------ page

_EXTRA_CSS = """<style>
div.summary-grid { display: flex; gap: 32px; flex-wrap: wrap; }
table.sweep-summary th { font-size: 12.5px; }
table.failures td { font-size: 13px; max-width: 520px; }
</style>"""


def write_sweep_report(folder: str | Path, *, instant_s: float | None = None) -> Path:
    """Write ``report.html`` into a sweep folder and return its path.

    Parameters
    ----------
    folder : str or Path
        The sweep folder.
    instant_s : float, optional
        Not supported (a sweep page has no network diagram); must be None.

    Raises
    ------
    ValueError
        If the folder has neither ``kpis.parquet`` nor run files, a file cannot be read, or
        ``instant_s`` is given (a sweep page has no network diagram).
    """
    folder = Path(folder)
    if instant_s is not None:
        raise ValueError(f"{folder}: a sweep page has no network diagram, so instant_s cannot "
                         "be used")
    table, info, notes = _load(folder)
    spec = info.get("spec") if isinstance(info.get("spec"), Mapping) else {}
    strategies = _order(table["strategy"], spec.get("strategies") or [])
    hours = _order(table["hour"], spec.get("operating_points") or _HOURS)

    dist = _distributions_figure(table, strategies)
    dist_html = ('<p class="caption">One box per strategy over the runs that finished ok '
                 "(box: quartiles, line: median, whiskers: 1.5 × IQR); every run is a point up to "
                 f"{MAX_POINTS_PER_BOX} per box; hover a point for its scenario. The buttons "
                 "switch the y axes between linear and logarithmic (zeros vanish on a log "
                 "axis). Every strategy sees the same sampled disturbances (paired).</p>"
                 + _fig_html(dist, "plot-sweep-distributions")) if dist is not None else (
        '<p class="note">No run finished ok: nothing to draw.</p>')
    hrs = _hours_figure(table, strategies, hours)
    hours_html = ('<p class="caption">The same KPIs per operating point, boxes grouped by '
                  "strategy.</p>" + _fig_html(hrs, "plot-sweep-hours")) if hrs is not None else (
        '<p class="note">No run finished ok: nothing to draw.</p>')
    table_html = ('<p class="caption">Over the runs that finished ok; p95 = 95th percentile '
                  "(linear interpolation). Click a header to sort.</p><h3>Per strategy (all "
                  "operating points)</h3>" + _summary_table(table, ["strategy"], "summary-all")
                  + "<h3>Per strategy and operating point</h3>"
                  + _summary_table(table, ["strategy", "hour"], "summary-hour"))
    sections = {
        "summary": _summary(table, info), "distributions": dist_html, "hours": hours_html,
        "table": table_html, "failures": _failures(table, info),
        "provenance": _provenance(info, notes),
        "files": _files_list(folder, f"<p>The tidy table is <code>{KPIS_FILE}</code> (one row "
                                     "per scenario); one Parquet file per finished run is "
                                     f"under <code>{RUNS_DIR}/</code>. Links are relative to "
                                     "the folder.</p>"),
    }
    toc = "".join(f'<li><a href="#{sid}">{_esc(t)}</a></li>' for sid, t in SWEEP_SECTIONS.items())
    body = _EXTRA_CSS + "\n".join(
        f'<section id="{sid}"><h2>{_esc(SWEEP_SECTIONS[sid])}</h2>\n{content}\n</section>'
        for sid, content in sections.items())
    name = info.get("name") or (str(table["sweep"].iloc[0]) if "sweep" in table and len(table)
                                else folder.name)
    title = f"mvmpc sweep {name}"
    n_samples = table["sample"].nunique() if "sample" in table else "?"
    sub = (f"<code>mvmpc sweep</code>: {len(table)} scenarios ({len(strategies)} strategies × "
           f"{len(hours)} operating points × {n_samples} samples) from "
           f"<code>{_esc(folder.resolve())}</code>")
    path = folder / HTML_FILE
    path.write_text(_page(title, sub, toc, body), encoding="utf-8")
    return path
