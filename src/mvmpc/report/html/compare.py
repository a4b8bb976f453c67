"""The page of a comparison folder (``mvmpc compare``)."""

from __future__ import annotations

import base64
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import plotly

from mvmpc import __version__
from mvmpc.report.html.assets import _page
from mvmpc.report.html.common import (
    _TEMPLATE,
    HTML_FILE,
    _esc,
    _fmt,
    _json_pre,
    _kv_table,
    _plain,
    _slug,
)
from mvmpc.report.html.compare_data import (
    COMPARE_CSV,
    COMPARE_JSON,
    COMPARE_MD,
    COMPARE_SECTIONS,
    COMPARE_TRACES,
    _Comparison,
    _load_comparison,
    _md_parts,
    _strategy_colours,
    _strategy_labels,
)
from mvmpc.report.html.compare_figures import (
    _kpi_bars_figure,
    _traces_figure,
)
from mvmpc.report.html.figure_dict import _fig_html
from mvmpc.report.html.markdown import _inline_md, markdown_to_html
from mvmpc.report.html.sections import _files_list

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
    "max_violation_settled_pu": ("max violation, settled (p.u.)", ".4f",
                                 "the same from the run's settle time on (every strategy "
                                 "starts from the same uncontrolled point)"),
    "settle_s": ("settle time (s)", ".0f",
                 "start of the settled part: 60 s, compressed in a --quick run"),
    "max_abs_dev_pu": ("max |V − 1| (p.u.)", ".4f", "largest |V − 1| over the MV buses"),
    "v_max_pu": ("V max (p.u.)", ".4f", "highest MV bus voltage"),
    "v_min_pu": ("V min (p.u.)", ".4f", "lowest MV bus voltage"),
    "n18_max_pu": ("N18 max (p.u.)", ".4f", "highest voltage at N18"),
    "n18_final_pu": ("N18 final (p.u.)", ".4f", "voltage at N18 at the end of the run"),
    "tap_operations": ("tap operations", ".0f", "executed tap changes"),
    "losses_mwh": ("losses (MWh)", ".4f", "∫ network losses dt"),
    "dg_q_energy_mvarh": ("DG Q energy (Mvarh)", ".3f", "∫ Σ_all DGs |Q| dt"),
    "q_energy_tie_mvarh": ("Q energy tie (Mvarh)", ".3g",
                           "DG reactive energies closer than this are equal for the verdict's "
                           "condition (d): 1 % of the manipulated DGs' rating over the run"),
    "slack_time_s": ("slack time (s)", ".0f", "time with an MPC slack above 1e-4 p.u."),
    "step_time_median_us": ("step (µs, median)", ".1f", "median controller wall time per step"),
    "osc_reversals": ("reversals", ".0f",
                      "largest number of reversals of a DG's reactive-power command over the "
                      "oscillation window (oscillation metric)"),
    "osc_window_s": ("osc. window (s)", ".0f",
                     "the oscillation window: the run's last 200 s (a --quick run's compressed "
                     "with its time axis)"),
    "pf_tv": ("pf total variation", ".4f",
              "Σ_DG Σ_k |pf_k − pf_k−1| over the oscillation window"),
    "fallbacks": ("fallbacks", ".0f", "controller steps that fell back to the last command"),
    "wall_s": ("wall (s)", ".2f", "wall time of the run"),
    "error": ("error", "", "why the run failed"),
}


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

