"""Reading a comparison folder (``mvmpc compare``): its files, strategies and colours."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from plotly.colors import qualitative

from mvmpc.report.html.common import (
    _read_json,
)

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


