"""plotly figures as plain dicts (the JSON plotly.js takes), and their HTML.

Every figure of the page is built here as ``{"data": [...], "layout": {...}}`` without
``plotly.graph_objects``: its validation (and ``make_subplots``' deep copies) cost about 0.05 s
per figure and was half of the page's time. :func:`subplots_layout` writes the layout
``make_subplots`` writes (subplot domains, axes, title annotations; the tests compare the two),
:class:`_FigureDict` adds traces and shapes, and the template is the plain dict of
:data:`~mvmpc.report.html.common._TEMPLATE`. plotly's own validation accepts every figure
(tests/report/test_html.py).
"""

from __future__ import annotations

import base64
import functools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mvmpc.report.html.common import _PLOT_CONFIG, _TEMPLATE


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


def _clamp(y: float) -> float:
    """make_subplots' rounding of a domain end within 0.01 outside [0, 1]."""
    if -0.01 < y < 0.0:
        return 0.0
    if 1.0 < y < 1.01:
        return 1.0
    return y


def subplots_layout(
    rows: int, cols: int = 1, *, shared_xaxes: bool = False, vertical_spacing: float | None = None,
    horizontal_spacing: float | None = None, row_heights: Sequence[float] | None = None,
    subplot_titles: Sequence[str] = (),
) -> dict[str, Any]:
    """The layout ``plotly.subplots.make_subplots`` writes for a grid, as a plain dict.

    Subplots are numbered row by row from the top left (``xaxis``/``yaxis``, ``xaxis2``, ...);
    ``shared_xaxes`` (one column only) makes every x axis match the bottom one and hides the
    tick labels of the others; titles are annotations above each subplot. No template.
    """
    if shared_xaxes and cols != 1:
        raise ValueError("shared_xaxes is implemented for one column only")
    vs = 0.3 / rows if vertical_spacing is None else vertical_spacing
    hs = 0.2 / cols if horizontal_spacing is None else horizontal_spacing
    widths = [(1.0 - hs * (cols - 1)) / cols] * cols
    if row_heights is None:
        heights = [(1.0 - vs * (rows - 1)) / rows] * rows
    else:
        total = float(sum(row_heights))
        heights = [(1.0 - vs * (rows - 1)) * (h / total) for h in row_heights][::-1]
    layout: dict[str, Any] = {}
    titles = []
    for r in range(rows):
        rr = rows - 1 - r  # make_subplots' grid runs bottom-up
        y_s = sum(heights[:rr]) + rr * vs
        y_dom = [_clamp(y_s), _clamp(y_s + heights[-1 - r])]
        for c in range(cols):
            k = r * cols + c + 1
            x_s = sum(widths[:c]) + c * hs
            x_dom = [x_s, x_s + widths[c]]
            suffix = "" if k == 1 else str(k)
            layout[f"xaxis{suffix}"] = {"anchor": f"y{suffix}", "domain": x_dom}
            layout[f"yaxis{suffix}"] = {"anchor": f"x{suffix}", "domain": y_dom}
            titles.append((x_dom, y_dom))
    if shared_xaxes and rows > 1:
        for r in range(1, rows):
            axis = layout["xaxis" if r == 1 else f"xaxis{r}"]
            axis.update(matches=f"x{rows}", showticklabels=False)
    notes = [
        {"font": {"size": 16}, "showarrow": False, "text": text, "x": sum(x_dom) / 2.0,
         "xanchor": "center", "xref": "paper", "y": y_dom[1], "yanchor": "bottom",
         "yref": "paper"}
        for text, (x_dom, y_dom) in zip(subplot_titles, titles, strict=False) if text]
    if notes:
        layout["annotations"] = notes
    return layout


class _FigureDict:
    """A plotly figure built as a plain dict: a :func:`subplots_layout` grid, traces and shapes
    appended as dicts, serialised as they are (no validation)."""

    def __init__(self, layout: dict[str, Any], cols: int = 1) -> None:
        self.layout = layout
        self.cols = cols
        self.data: list[dict[str, Any]] = []

    @classmethod
    def grid(cls, rows: int, cols: int = 1, **kw: Any) -> _FigureDict:
        """A figure with the layout of :func:`subplots_layout` (same arguments)."""
        return cls(subplots_layout(rows, cols, **kw), cols)

    def _suffix(self, row: int, col: int) -> str:
        k = (row - 1) * self.cols + col
        return "" if k == 1 else str(k)

    def add(self, trace: dict[str, Any], row: int | None = None, col: int = 1) -> None:
        """Append a trace (a dict with its ``type``), in subplot ``(row, col)`` if given."""
        if row is not None:
            s = self._suffix(row, col)
            trace = {**trace, "xaxis": f"x{s}", "yaxis": f"y{s}"}
        self.data.append(trace)

    def scatter(self, row: int | None, **kw: Any) -> None:
        """Add a scatter trace in subplot ``row`` (``line_shape`` goes into ``line.shape``,
        ``None`` entries of ``line`` are left out, numpy arrays become typed arrays)."""
        line = {k: v for k, v in (kw.pop("line", None) or {}).items() if v is not None}
        if "line_shape" in kw:
            line["shape"] = kw.pop("line_shape")
        trace = {"type": "scatter", **kw}
        if line:
            trace["line"] = line
        for key in ("x", "y"):
            if isinstance(trace.get(key), np.ndarray):
                trace[key] = _typed_array(trace[key])
        self.add(trace, row)

    def hline(self, row: int, y: float, line: Mapping[str, Any]) -> None:
        """A horizontal line across subplot ``row`` at ``y`` (what ``add_hline`` writes)."""
        s = self._suffix(row, 1)
        self.layout.setdefault("shapes", []).append({
            "type": "line", "line": dict(line), "x0": 0, "x1": 1, "xref": f"x{s} domain",
            "y0": y, "y1": y, "yref": f"y{s}"})

    def yaxis(self, row: int, col: int = 1) -> dict[str, Any]:
        """The y axis of subplot ``(row, col)`` (a dict of the layout, to update in place)."""
        return self.layout.setdefault(f"yaxis{self._suffix(row, col)}", {})

    def xaxes(self) -> list[dict[str, Any]]:
        """Every x axis of the layout."""
        return [v for k, v in self.layout.items()
                if k == "xaxis" or (k.startswith("xaxis") and k[5:].isdigit())]

    def to_dict(self) -> dict[str, Any]:
        """``{"data": [...], "layout": {...}}``."""
        return {"data": self.data, "layout": self.layout}


def _fig_html(fig: Any, div_id: str) -> str:
    """The ``<div>`` and script of one figure: a figure dict, written as it is (unvalidated),
    or a ``plotly.graph_objects.Figure`` (the sweep page's and the Pareto panel's)."""
    if isinstance(fig, dict):
        import plotly.io as pio

        height = fig.get("layout", {}).get("height") or 500
        return pio.to_html(fig, full_html=False, include_plotlyjs=False, config=_PLOT_CONFIG,
                           div_id=div_id, default_height=f"{int(height)}px", validate=False)
    return fig.to_html(full_html=False, include_plotlyjs=False, config=_PLOT_CONFIG,
                       div_id=div_id, default_height=f"{int(fig.layout.height or 500)}px")
