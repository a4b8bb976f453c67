"""The figure of a 24-hour closed loop (``mvmpc day``): ``day.png``, one column per strategy."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from mvmpc.network import control_setup
from mvmpc.network.control_setup import ControlSetup
from mvmpc.report.day_kpis import MV_BUSES, tap_columns

__all__ = ["plot_day"]


def plot_day(frames: Mapping[str, pd.DataFrame], path: str | Path,
             setup: ControlSetup | None = None, buses: Sequence[str] = MV_BUSES,
             title: str | None = None) -> Path:
    """The day per strategy: MV voltage envelope with the band, tap position, DG4-DG8 total Q.

    The envelope is the highest and lowest MV bus voltage per minute (so short peaks survive the
    drawing).

    Parameters
    ----------
    frames : mapping of str to pandas.DataFrame
        Each strategy's time series (columns ``t_s``, ``vm_pu:<bus>``, ...).
    path : str or Path
        The PNG file.
    setup : ControlSetup, optional
        Its voltage band (p.u.) is drawn and its manipulated DGs' Q summed (Mvar, + injected);
        default the benchmark's.
    buses : sequence of str
        Buses of the envelope (default the benchmark's N02-N32).
    title : str, optional
        Title of the top panel (default the benchmark's).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    setup = setup or control_setup()
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True,
                             gridspec_kw={"height_ratios": [2.2, 1, 1.2]})
    colours = plt.get_cmap("tab10").colors
    for i, (name, df) in enumerate(frames.items()):
        c = colours[i % len(colours)]
        t = df["t_s"].to_numpy(dtype=float) / 3600.0
        h0 = float(df["hour"].iloc[0]) if "hour" in df else 0.0
        x = h0 + t
        mv = df[[f"vm_pu:{b}" for b in buses if f"vm_pu:{b}" in df]].to_numpy(dtype=float)
        minute = np.floor(t * 60.0).astype(int)
        starts = np.flatnonzero(np.r_[True, np.diff(minute) > 0])
        vmax = np.maximum.reduceat(mv.max(axis=1), starts)
        vmin = np.minimum.reduceat(mv.min(axis=1), starts)
        axes[0].plot(x[starts], vmax, color=c, lw=0.9, label=name)
        axes[0].plot(x[starts], vmin, color=c, lw=0.9, ls="--")
        for j, col in enumerate(tap_columns(df)):  # several OLTCs: one line per substation
            axes[1].step(x, df[col].to_numpy(), where="post", color=c, lw=1.0,
                         ls=("-", "--", ":", "-.")[j % 4], label=name if j == 0 else None)
        q = df[[f"q_mvar:{d}" for d in setup.manipulated_dgs if f"q_mvar:{d}" in df]]
        axes[2].plot(x, q.to_numpy(dtype=float).sum(axis=1), color=c, lw=0.8, label=name)
    for v in (setup.v_min_pu, setup.v_max_pu):
        axes[0].axhline(v, color="k", ls="-.", lw=1.0)
    axes[0].set_ylabel("MV voltage (p.u.)\nmax — / min - -")
    axes[0].legend(fontsize=8, ncol=3, loc="lower center")
    axes[0].set_title(title or "Day closed loop: MV voltage envelope (N02–N32), tap, "
                              "reactive power")
    axes[1].set_ylabel("OLTC tap")
    axes[2].set_ylabel("Σ Q DG4–DG8 (Mvar)\n(+ injected)" if title is None else
                       "Σ Q manipulated DGs (Mvar)\n(+ injected)")
    axes[2].set_xlabel("time of day (h)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
