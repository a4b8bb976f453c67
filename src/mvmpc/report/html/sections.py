"""HTML sections of a reproduce or simulate page: KPI table, provenance, files, run headers."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import plotly

from mvmpc import __version__
from mvmpc.report.html.common import (
    _RUN_LABELS,
    HTML_FILE,
    TIMESERIES_FILE,
    _esc,
    _find_seeds,
    _fmt,
    _json_pre,
    _kv_table,
    _plain,
    _sha256,
    _slug,
)
from mvmpc.report.html.loading import (
    _Output,
    _Run,
)

_KPI_COLUMNS: list[tuple[str, str, str, float]] = [
    # label, key, format, scale
    ("hour", "hour", "", 1.0),
    ("controller", "controller", "", 1.0),
    ("OLTC logic", "oltc_logic", "", 1.0),
    ("status", "status", "", 1.0),
    ("max violation after settle (p.u.)", "max_violation_after_settle_pu", ".4f", 1.0),
    ("max violation (p.u.)", "max_violation_pu", ".4f", 1.0),
    ("violation integral (p.u.·s)", "violation_integral_pus", ".3f", 1.0),
    ("time outside by > 1e-4 p.u. (s)", "time_outside_beyond_tol_s", ".0f", 1.0),
    ("the same after settle (s)", "time_outside_beyond_tol_after_settle_s", ".0f", 1.0),
    ("time outside, strict (s)", "time_outside_total_s", ".0f", 1.0),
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

