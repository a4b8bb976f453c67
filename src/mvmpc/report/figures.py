"""Time-series figures of a run, after the paper's Figures 3-12.

* :func:`plot_voltages` — Figures 3, 5, 7, 9: controlled-node voltages, feeder 1 (up) and
  feeder 2 (down); dashed lines: the references ``v_ref:<node>`` in the node's colour;
  dash-dotted black: Ymax (and Ymin when the voltages come near it).
* :func:`plot_pf_refs` — Figures 4, 6, 8, 10: the manipulated DGs' power-factor references.
* :func:`plot_oltc_comparison` — Figures 11, 12 (Experiment 2): one feeder's voltages without
  (up) and with (down) OLTC control, then the tap positions and the MPC slacks of both runs.
* :func:`plot_slacks` — the MPC slacks eps1 (lower bound) and eps2 (upper bound).

Figures are built on :class:`matplotlib.figure.Figure` and rendered by the Agg canvas directly,
so nothing here touches pyplot's global state or backend (the module has no import-time side
effects); styling is applied through a local ``rc_context``. Every function returns the saved
path, or ``(path, figure)`` with ``return_fig=True`` (for tests and further inspection).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from PIL import Image
from PIL.PngImagePlugin import PngInfo

from mvmpc.network import ControlSetup, control_setup
from mvmpc.report.kpis import SLACK_THRESHOLD_PU, nodes_by_feeder

DPI = 130
_STYLE = {
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "legend.fontsize": 8,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "lines.linewidth": 1.4,
}
_BAND_STYLE = {"color": "k", "ls": "-.", "lw": 1.1}
# how close (p.u.) the voltages must come to Ymin for the Ymin line to be drawn ("auto")
_YMIN_AUTO_MARGIN = 0.03


@contextmanager
def _style() -> Iterator[None]:
    with matplotlib.rc_context(_STYLE):
        yield


def _new_figure(figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize, dpi=DPI)  # drawn at the dpi it is written with
    FigureCanvasAgg(fig)
    return fig


PNG_COMPRESS_LEVEL = 3
"""zlib level of the PNG files (matplotlib's default through Pillow: 6)."""


def _write_png(fig: Figure, path: Path) -> None:
    """Draw the figure on its Agg canvas and write it as a PNG.

    What ``fig.savefig(path, dpi=DPI)`` writes, with two differences in the file, not in the
    pixels: RGB instead of RGBA when every pixel is opaque (the figures have an opaque white
    background), and :data:`PNG_COMPRESS_LEVEL`. Measured on a voltage figure: 24 ms to encode
    instead of 36 ms, and 2 % smaller.
    """
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    opaque = bool((rgba[..., 3] == 255).all())
    image = Image.fromarray(np.ascontiguousarray(rgba[..., :3]) if opaque else rgba,
                            mode="RGB" if opaque else "RGBA")
    info = PngInfo()
    info.add_text("Software", f"Matplotlib version{matplotlib.__version__}, "
                              "https://matplotlib.org/")
    image.save(path, format="png", pnginfo=info, dpi=(DPI, DPI),
               compress_level=PNG_COMPRESS_LEVEL)


@dataclass(frozen=True)
class _Margins:
    """Fixed margins of a figure kind (inches): tick and axis labels (left, bottom), titles
    (top), the legends beside the axes (right), and the gap between stacked panels.

    Measured with ``tight_layout`` on the reproduction's figures and rounded up. Fixed margins
    replace ``tight_layout``, whose extra text-layout pass cost a third of each figure.
    """

    left: float
    right: float
    top: float
    bottom: float = 0.6
    gap: float = 0.45


_VOLTAGES = _Margins(left=0.8, right=1.7, top=0.7)
_PF = _Margins(left=0.72, right=1.0, top=0.4)
_SLACKS = _Margins(left=0.88, right=0.3, top=0.4)
_OLTC = _Margins(left=0.88, right=1.9, top=0.7)


def _save(fig: Figure, path: str | Path, return_fig: bool, margins: _Margins,
          ) -> Path | tuple[Path, Figure]:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    w, h = fig.get_size_inches()
    n = max(1, fig.axes[0].get_gridspec().nrows) if fig.axes else 1
    mean_h = (h - margins.top - margins.bottom - (n - 1) * margins.gap) / n
    fig.subplots_adjust(left=margins.left / w, right=1.0 - margins.right / w,
                        bottom=margins.bottom / h, top=1.0 - margins.top / h,
                        hspace=margins.gap / mean_h)
    _write_png(fig, path)
    return (path, fig) if return_fig else path


def _title(ax: Axes, text: str) -> None:
    """An axes title at its default place (``pad`` points above the axes).

    Given ``y=1.0`` explicitly, matplotlib skips its automatic title placement, which measures
    every tick label of the axes (and of its shared axes) to move the title above top-side
    decorations: a fifth of each figure's drawing time. These axes have none (x ticks at the
    bottom, no offset text), so the title lands on the same pixels.
    """
    ax.set_title(text, y=1.0)


def _colors(n: int) -> list:
    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _nodes_present(df: pd.DataFrame, nodes: Sequence[str]) -> list[str]:
    return [n for n in nodes if f"vm_pu:{n}" in df]


def _draw_band(ax: Axes, lo_data: float, hi_data: float, v_min: float, v_max: float,
               band: str) -> list:
    """Ymax (always) and Ymin (``band="both"``, or ``"auto"`` when the data come near it);
    sets y-limits around the data and the drawn bounds; returns legend handles."""
    draw_min = band == "both" or (band == "auto" and lo_data - v_min < _YMIN_AUTO_MARGIN)
    draw_max = band in ("both", "upper") or (band == "auto")
    handles = []
    if draw_max:
        ax.axhline(v_max, **_BAND_STYLE)
        handles.append(Line2D([], [], **_BAND_STYLE, label=f"Ymax = {v_max:g} p.u."))
    if draw_min:
        ax.axhline(v_min, **_BAND_STYLE)
        handles.append(Line2D([], [], **_BAND_STYLE, label=f"Ymin = {v_min:g} p.u."))
    lo = min(lo_data, v_min) if draw_min else lo_data
    hi = max(hi_data, v_max) if draw_max else hi_data
    pad = max(0.08 * (hi - lo), 0.002)
    ax.set_ylim(lo - pad, hi + pad)
    return handles


def _voltage_panel(
    ax: Axes, df: pd.DataFrame, nodes: Sequence[str], v_min: float, v_max: float, band: str,
    ylim: tuple[float, float] | None = None,
) -> None:
    """Solid: ``vm_pu:<node>``; dashed, same colour: ``v_ref:<node>``; band lines; legend."""
    t = df["t_s"].to_numpy(dtype=float)
    handles: list = []
    values = []
    for n, c in zip(nodes, _colors(len(nodes)), strict=True):
        v = df[f"vm_pu:{n}"].to_numpy(dtype=float)
        (h,) = ax.plot(t, v, color=c, label=n)
        handles.append(h)
        values.append(v)
        if f"v_ref:{n}" in df:
            r = df[f"v_ref:{n}"].to_numpy(dtype=float)
            ax.plot(t, r, color=c, ls="--", lw=1.0)
            values.append(r)
    if any(f"v_ref:{n}" in df for n in nodes):
        handles.append(Line2D([], [], color="grey", ls="--", lw=1.0, label="reference"))
    allv = np.concatenate(values) if values else np.array([v_max])
    allv = allv[np.isfinite(allv)]
    lo, hi = (float(allv.min()), float(allv.max())) if allv.size else (v_min, v_max)
    if ylim is not None:
        lo, hi = min(lo, ylim[0]), max(hi, ylim[1])
    handles += _draw_band(ax, lo, hi, v_min, v_max, band)
    ax.set_xlim(t[0], t[-1])
    ax.set_ylabel("voltage (p.u.)")
    ax.legend(handles=handles, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)


def plot_voltages(
    df: pd.DataFrame,
    path: str | Path,
    title: str = "",
    setup: ControlSetup | None = None,
    *,
    feeder_map: Mapping[str, int] | None = None,
    band: str = "auto",
    return_fig: bool = False,
) -> Path | tuple[Path, Figure]:
    """Controlled-node voltages against time: feeder 1 (up), feeder 2 (down) (Figures 3/5/7/9).

    Each node gets a solid line and, when ``v_ref:<node>`` is present, a dashed reference line in
    the same colour. ``band``: ``"auto"`` draws Ymax always and Ymin when a voltage comes within
    0.03 p.u. of it, ``"both"`` draws both, ``"upper"`` only Ymax.
    """
    setup = setup or control_setup()
    nodes = _nodes_present(df, setup.controlled_nodes)
    groups = nodes_by_feeder(nodes, feeder_map)
    feeders = [f for f in sorted(groups) if f > 0] or sorted(groups)
    with _style():
        fig = _new_figure((9.5, 3.1 * len(feeders) + 0.6))
        axes = fig.subplots(len(feeders), 1, sharex=True, squeeze=False)[:, 0]
        for ax, f in zip(axes, feeders, strict=True):
            _voltage_panel(ax, df, groups[f], setup.v_min_pu, setup.v_max_pu, band)
            _title(ax, f"feeder {f}" if f > 0 else "busbar")
        axes[-1].set_xlabel("time (s)")
        if title:
            fig.suptitle(title)
        return _save(fig, path, return_fig, _VOLTAGES)


def plot_pf_refs(
    df: pd.DataFrame,
    path: str | Path,
    title: str = "",
    setup: ControlSetup | None = None,
    *,
    return_fig: bool = False,
) -> Path | tuple[Path, Figure]:
    """The manipulated DGs' power-factor references (absorbing) against time (Figures 4/6/8/10).

    References are drawn as held between updates (steps); DGs whose ``pf_ref`` is all NaN are
    left out. Dotted lines mark the bounds ``pf_min``/``pf_max``.
    """
    setup = setup or control_setup()
    dgs = [d for d in setup.manipulated_dgs
           if f"pf_ref:{d}" in df and df[f"pf_ref:{d}"].notna().any()]
    t = df["t_s"].to_numpy(dtype=float)
    with _style():
        fig = _new_figure((9.5, 3.8))
        ax = fig.add_subplot(1, 1, 1)
        for d, c in zip(dgs, _colors(len(dgs)), strict=True):
            ax.plot(t, df[f"pf_ref:{d}"].to_numpy(dtype=float), color=c, label=d,
                    drawstyle="steps-post")
        for b in (setup.pf_min, setup.pf_max):
            ax.axhline(b, color="k", ls=":", lw=1.0)
        ax.set_ylim(setup.pf_min - 0.04, setup.pf_max + 0.02)
        ax.set_xlim(t[0], t[-1])
        ax.set_xlabel("time (s)")
        ax.set_ylabel("power-factor reference (absorbing)")
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
        if title:
            _title(ax, title)
        return _save(fig, path, return_fig, _PF)


def _slack_lines(ax: Axes, df: pd.DataFrame, label_suffix: str = "", ls: str = "-") -> int:
    """eps1/eps2 held between control instants; returns the number of lines drawn."""
    t = df["t_s"].to_numpy(dtype=float)
    k = 0
    for c, col in (("eps1", "tab:blue"), ("eps2", "tab:red")):
        if c in df:
            y = df[c].astype(float).ffill().to_numpy()
            ax.plot(t, y, color=col, ls=ls, drawstyle="steps-post",
                    label=f"{c}{label_suffix}")
            k += 1
    return k


def plot_slacks(
    df: pd.DataFrame,
    path: str | Path,
    title: str = "",
    *,
    threshold_pu: float = SLACK_THRESHOLD_PU,
    return_fig: bool = False,
) -> Path | tuple[Path, Figure]:
    """The MPC slacks eps1 (lower-bound violation) and eps2 (upper-bound violation) against time,
    held between control instants, with the OLTC threshold dotted."""
    if "eps1" not in df and "eps2" not in df:
        raise KeyError("the frame has no 'eps1'/'eps2' columns (open-loop run?)")
    t = df["t_s"].to_numpy(dtype=float)
    with _style():
        fig = _new_figure((9.5, 3.4))
        ax = fig.add_subplot(1, 1, 1)
        _slack_lines(ax, df)
        ax.axhline(threshold_pu, color="k", ls=":", lw=1.0, label=f"threshold {threshold_pu:g}")
        ax.set_xlim(t[0], t[-1])
        ax.set_ylim(bottom=0.0)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("slack (p.u.)")
        ax.legend(loc="upper right", frameon=False)
        if title:
            _title(ax, title)
        return _save(fig, path, return_fig, _SLACKS)


def plot_oltc_comparison(
    df_without: pd.DataFrame,
    df_with: pd.DataFrame,
    path: str | Path,
    feeder: int,
    title: str = "",
    setup: ControlSetup | None = None,
    *,
    feeder_map: Mapping[str, int] | None = None,
    events: Sequence[tuple[float, str]] = (),
    band: str = "auto",
    return_fig: bool = False,
) -> Path | tuple[Path, Figure]:
    """Experiment 2 (Figures 11/12): one feeder's controlled voltages without (up) and with
    (second panel) OLTC control on a common voltage scale, then the tap position of both runs and
    the MPC slacks of both runs (solid: with OLTC control, dashed: without).

    ``events``: ``(t_s, label)`` pairs drawn as vertical dotted lines (e.g. the disconnection of
    the loads at 180 s).
    """
    setup = setup or control_setup()
    groups = nodes_by_feeder(_nodes_present(df_with, setup.controlled_nodes), feeder_map)
    if feeder not in groups:
        raise KeyError(f"no controlled node of feeder {feeder} in the frame")
    nodes = [n for n in groups[feeder] if f"vm_pu:{n}" in df_without]
    vals = np.concatenate([d[f"vm_pu:{n}"].to_numpy(dtype=float)
                           for d in (df_without, df_with) for n in nodes])
    vals = vals[np.isfinite(vals)]
    common = (float(vals.min()), float(vals.max()))
    has_slack = any(c in d for d in (df_without, df_with) for c in ("eps1", "eps2"))
    ratios = [3.0, 3.0, 1.2] + ([1.2] if has_slack else [])
    with _style():
        fig = _new_figure((9.5, 2.3 * sum(ratios) / 1.9 + 0.6))
        axes = fig.subplots(len(ratios), 1, sharex=True,
                            gridspec_kw={"height_ratios": ratios})
        for ax, d, lbl in ((axes[0], df_without, "without OLTC control"),
                           (axes[1], df_with, "with OLTC control")):
            _voltage_panel(ax, d, nodes, setup.v_min_pu, setup.v_max_pu, band, ylim=common)
            _title(ax, f"feeder {feeder}, {lbl}")
        ax_tap = axes[2]
        for d, lbl, ls in ((df_without, "without OLTC control", "--"),
                           (df_with, "with OLTC control", "-")):
            if "tap_pos" in d:
                ax_tap.plot(d["t_s"], d["tap_pos"], color="k", ls=ls, drawstyle="steps-post",
                            label=lbl)
        ax_tap.set_ylabel("tap position")
        ax_tap.yaxis.get_major_locator().set_params(integer=True)
        ax_tap.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
        if has_slack:
            ax_eps = axes[3]
            _slack_lines(ax_eps, df_without, " without", ls="--")
            _slack_lines(ax_eps, df_with, " with", ls="-")
            ax_eps.set_ylabel("slack (p.u.)")
            ax_eps.set_ylim(bottom=0.0)
            ax_eps.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
        for ax in axes:
            for te, _ in events:
                ax.axvline(te, color="grey", ls=":", lw=1.0)
        for te, lbl in events:
            axes[0].annotate(lbl, (te, 1.0), xycoords=("data", "axes fraction"),
                             xytext=(3, -12), textcoords="offset points", fontsize=8,
                             color="dimgrey")
        axes[-1].set_xlabel("time (s)")
        if title:
            fig.suptitle(title)
        return _save(fig, path, return_fig, _OLTC)
