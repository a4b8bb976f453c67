"""The page of a reproduce or simulate folder, and :func:`write_html_report`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from mvmpc.network import ControlSetup, control_setup
from mvmpc.report.html.assets import (
    _page,
)
from mvmpc.report.html.common import (
    HTML_FILE,
    REPORT_MD_FILE,
    SUMMARY_FILE,
    _esc,
    _fmt,
    _slug,
)
from mvmpc.report.html.compare import (
    COMPARE_CSV,
    _write_compare_report,
)
from mvmpc.report.html.figure_dict import _fig_html
from mvmpc.report.html.loading import (
    _load_output,
    _network_for,
    _Output,
    _Run,
)
from mvmpc.report.html.markdown import (
    markdown_to_html,
)
from mvmpc.report.html.network_figure import (
    _network_figure,
)
from mvmpc.report.html.run_figures import (
    _run_figure,
)
from mvmpc.report.html.sections import (
    _files,
    _kpi_table,
    _provenance,
    _run_intro,
    _run_title,
)

SECTIONS: dict[str, str] = {
    "network": "Network",
    "kpis": "Key performance indicators",
    "paper": "The paper's statements and this reproduction",
    "runs": "Runs",
    "provenance": "What produced this report",
    "files": "Files in this folder",
}
"""Section ids and titles of the page, in order."""


def _headline(runs: Sequence[_Run]) -> str:
    names = [r.name for r in runs if r.frame is not None]
    for preferred in ("exp1_7am_paper", "exp1_7am_exact"):
        if preferred in names:
            return preferred
    return names[0] if names else ""


def _network_section(out: _Output, setup: ControlSetup, instant_s: float | None,
                     net: Any, oltc_name: str | None, why_not: str | None) -> str:
    plotted = [r for r in out.runs if r.frame is not None]
    if net is None or not plotted:
        reason = why_not or "no time series"
        return f'<p class="note">No network diagram: {_esc(reason)}.</p>'
    fig = _network_figure(net, oltc_name, setup, plotted, instant_s, _headline(out.runs))
    return (
        '<p class="caption">Schematic of the MV network: x is the distance from the 20 kV '
        "busbar along the lines, each feeder runs along its own lane and side branches "
        "branch off outward (MV/LV transformers and LV buses not drawn). Buses are "
        "coloured by |V| (blue 0.9 – white 1.0 – red 1.1 p.u.; dark purple above 1.1); the "
        "controlled nodes have a black ring and a label; triangles mark the DGs (green: "
        "power-factor reference set by the MPC, purple: measured disturbance); the "
        "diamond is the OLTC with its tap position. The slider picks the instant"
        + (", the menu the run" if len(plotted) > 1 else "") + ".</p>"
        + _fig_html(fig, "plot-network"))


def _kpi_section(out: _Output, v_min: float, v_max: float) -> str:
    return ('<p class="caption">Click a column header to sort. Violations and times are '
            f"measured against the band {v_min:g}–{v_max:g} p.u. on the controlled nodes; "
            "\"after settle\" excludes the first "
            f"{_fmt(out.runs[0].kpis.get('settle_s', 60.0), '.0f')[0]} s; slack time counts "
            "ε above 1e-4 p.u.; definitions in <code>mvmpc.report.kpis.run_kpis</code>.</p>"
            + _kpi_table(out.runs))


def _paper_section(out: _Output) -> str:
    if out.kind != "reproduce":
        return ""
    if not out.report_md:
        return f'<p class="note">{REPORT_MD_FILE} is missing from the folder.</p>'
    return ('<p class="caption">From <code>report.md</code>: each statement the '
            "paper makes beside what this reproduction shows, with the numbers.</p>"
            + markdown_to_html(out.report_md))


def _runs_section(out: _Output, setup: ControlSetup, bus_feeder: Mapping[str, int],
                  v_min: float, v_max: float) -> str:
    parts = []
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
        parts.append(f'<section class="run" id="{sid}"><h3>{_esc(_run_title(run))}</h3>'
                     f"{body}</section>")
    return "\n".join(parts)


def _titles(out: _Output) -> tuple[str, str]:
    """The page's title and subtitle."""
    folder = out.folder
    if out.kind == "reproduce":
        # a summary.json may name itself (``mvmpc day`` writes this layout too)
        title = str((out.summary or {}).get("title") or "mvmpc reproduction of Farina et al.")
        sub = (f"MPC of voltage profiles in MV networks with distributed generation — "
               f"{len(out.runs)} closed-loop runs from <code>{_esc(folder.resolve())}</code>")
        return title, sub
    title = f"mvmpc run {out.runs[0].name}"
    scen_file = (out.run_info or {}).get("scenario_file")
    sub = (f"single <code>mvmpc simulate</code> run from <code>{_esc(folder.resolve())}"
           "</code>" + (f", scenario <code>{_esc(scen_file)}</code>" if scen_file else ""))
    return title, sub


def _write_output_report(folder: Path, instant_s: float | None) -> Path:
    """The page of a reproduce or simulate folder."""
    out = _load_output(folder)
    setup = control_setup()
    v_min = float(next((r.kpis["v_min_pu"] for r in out.runs if "v_min_pu" in r.kpis),
                       setup.v_min_pu))
    v_max = float(next((r.kpis["v_max_pu"] for r in out.runs if "v_max_pu" in r.kpis),
                       setup.v_max_pu))
    if instant_s is not None and not any(r.frame is not None for r in out.runs):
        raise ValueError(f"{folder}: no run has a time series, so instant_s cannot be used")

    net, oltc_name, why_not = _network_for(out)
    bus_feeder: dict[str, int] = {}
    if net is not None and "feeder" in net.bus:
        bus_feeder = {str(n): int(f) for n, f in zip(net.bus["name"], net.bus["feeder"],
                                                     strict=True) if pd.notna(f)}
    shown = [sid for sid in SECTIONS if sid != "paper" or out.kind == "reproduce"]
    toc_runs = "".join(f'<li><a href="#run-{_slug(r.name)}">{_esc(r.name)}</a></li>'
                       for r in out.runs)
    toc = "".join(
        f'<li><a href="#{sid}">{_esc(SECTIONS[sid])}</a>'
        + (f"<ol>{toc_runs}</ol>" if sid == "runs" and len(out.runs) > 1 else "") + "</li>"
        for sid in shown)
    sections = {
        "network": _network_section(out, setup, instant_s, net, oltc_name, why_not),
        "kpis": _kpi_section(out, v_min, v_max), "paper": _paper_section(out),
        "runs": _runs_section(out, setup, bus_feeder, v_min, v_max),
        "provenance": _provenance(out), "files": _files(out),
    }
    body = "\n".join(
        f'<section id="{sid}"><h2>{_esc(SECTIONS[sid])}</h2>\n{sections[sid]}\n</section>'
        for sid in shown)
    path = folder / HTML_FILE
    path.write_text(_page(*_titles(out), toc, body), encoding="utf-8")
    return path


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
    return _write_output_report(folder, instant_s)
