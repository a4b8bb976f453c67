"""The static figures of ``compare``: one KPI bar chart per run (``kpis_<run>.png``) and one
voltage overlay per run (``n18_<run>.png`` on the benchmark, ``worst_<run>.png`` on a user's
net), drawn with matplotlib's object API (no global pyplot state)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["figure", "plot_bus", "plot_kpis", "plot_n18"]

_KPI_PANELS = (
    ("violation_integral_pus", "violation integral (p.u.·s)"),
    ("time_outside_s", "time outside the band (s)"),
    # from the first minute on: over the whole run every strategy has the same maximum when
    # the run starts outside the band (compare_kpis.SETTLE_S)
    ("max_violation_settled_pu", "max violation, settled (p.u.)"),
    ("tap_operations", "tap operations"),
    ("dg_q_energy_mvarh", "DG reactive energy (Mvarh)"),
    ("losses_mwh", "network losses (MWh)"),
)


def figure(figsize: tuple[float, float]) -> Any:
    """A matplotlib Figure with an Agg canvas (no pyplot, no global state).

    Parameters
    ----------
    figsize : (float, float)
        Width and height (inches).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _colours(n: int) -> list:
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def plot_kpis(table: pd.DataFrame, run: str, path: Path) -> Path:
    """Bar charts of the run's KPIs, one panel per KPI, one bar per strategy.

    Parameters
    ----------
    table : pandas.DataFrame
        The KPI table, one row per run and strategy (``compare.csv``).
    run : str
        The run's name.
    path : Path
        The PNG file.
    """
    sub = table[table.run == run]
    names = list(sub.strategy)
    cols = _colours(len(names))
    fig = figure((11.0, 6.5))
    axes = fig.subplots(2, 3).ravel()
    y = np.arange(len(names))
    for ax, (key, label) in zip(axes, _KPI_PANELS, strict=True):
        if key not in sub:  # a table from before the settled maximum was written
            key, label = "max_violation_pu", "max violation (p.u.)"
        vals = pd.to_numeric(sub[key], errors="coerce").fillna(0.0).to_numpy(dtype=float)
        ax.barh(y, vals, color=cols)
        ax.set_yticks(y, names if ax in (axes[0], axes[3]) else [""] * len(names), fontsize=8)
        ax.invert_yaxis()
        ax.set_title(label, fontsize=10)
        ax.grid(True, axis="x", alpha=0.35)
        ax.tick_params(axis="x", labelsize=8)
    fig.suptitle(f"{run}: KPIs per strategy (all MV buses)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_n18(frames: Mapping[str, pd.DataFrame], run: str, path: Path,
              v_max: float) -> Path:
    """N18 under every strategy (the benchmark's critical node).

    Parameters
    ----------
    frames : mapping of str to pandas.DataFrame
        Each strategy's time series (columns ``t_s``, ``vm_pu:<bus>``, ...).
    run : str
        The run's name.
    path : Path
        The PNG file.
    v_max : float
        Upper band limit (p.u.).
    """
    return plot_bus(frames, run, path, v_max, "N18")


def plot_bus(frames: Mapping[str, pd.DataFrame], run: str, path: Path, v_max: float, bus: str,
              v_min: float | None = None, what: str = "") -> Path:
    """Voltage of ``bus`` under every strategy, with the band limit(s).

    Parameters
    ----------
    frames : mapping of str to pandas.DataFrame
        Each strategy's time series (columns ``t_s``, ``vm_pu:<bus>``, ...).
    run : str
        The run's name.
    path : Path
        The PNG file.
    v_max : float
        Upper band limit (p.u.).
    bus : str
        The bus plotted.
    v_min : float, optional
        Lower band limit (p.u.); None: not drawn.
    what : str, default ""
        Added to the title.
    """
    fig = figure((10.0, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    styles = ["-", "-", "-", "-", "-", "-", "--", "--", ":", ":"]
    col = f"vm_pu:{bus}"
    for i, ((name, df), c) in enumerate(zip(frames.items(), _colours(len(frames)), strict=True)):
        if col in df:
            ax.plot(df["t_s"], df[col], color=c, lw=1.3 if i < 6 else 1.8,
                    ls=styles[i % len(styles)], label=name)
    ax.axhline(v_max, color="k", ls="-.", lw=1.1, label=f"Ymax = {v_max:g} p.u.")
    if v_min is not None:
        ax.axhline(v_min, color="k", ls=":", lw=1.1, label=f"Ymin = {v_min:g} p.u.")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{bus} voltage (p.u.)")
    ax.set_title(f"{run}: {bus}{what}, all strategies")
    ax.grid(True, alpha=0.35)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


