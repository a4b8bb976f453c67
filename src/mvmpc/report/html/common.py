"""File names, colours and small HTML helpers shared by the report's modules."""

from __future__ import annotations

import hashlib
import html
import json
import math
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from plotly.colors import qualitative

HTML_FILE = "report.html"
SUMMARY_FILE = "summary.json"
REPORT_MD_FILE = "report.md"
TIMESERIES_FILE = "timeseries.csv"
RUN_FILE = "run.json"
IDENTIFICATION_FILE = "identification.json"
OLTC_NAME = "TR AT/MT"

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


def _esc(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-") or "run"


def _fmt(x: Any, spec: str) -> tuple[str, str]:
    """(shown text, sort key) of a KPI value."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—", ""
    if isinstance(x, bool):
        return ("yes" if x else "no"), ("1" if x else "0")
    if isinstance(x, int | float):
        return format(x, spec), repr(float(x))
    return str(x), ""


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

