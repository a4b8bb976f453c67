"""Voltage profile along the feeders (voltage against distance from the substation)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import networkx as nx
import pandapower as pp
import pandas as pd


def plot_voltage_profile(
    net: pp.pandapowerNet, profile: pd.DataFrame, path: str | Path, *, title: str = "",
    v_min: float = 0.9, v_max: float = 1.1, controlled: tuple[str, ...] = (),
) -> Path:
    """Save a voltage-profile figure (PNG) with the [v_min, v_max] band drawn.

    Parameters
    ----------
    net : pandapowerNet
        Gives the line topology (each line is drawn as a segment from bus to bus).
    profile : DataFrame
        Columns ``name``, ``feeder``, ``dist_km``, ``vm_pu`` for the MV buses.
    path : str or Path
        Output file.
    """
    path = Path(path)
    fig, ax = plt.subplots(figsize=(9, 4.8))
    pos = profile.set_index("name")
    names = net.bus.name
    colors = {1: "tab:blue", 2: "tab:orange"}
    g = nx.Graph()
    for _, ln in net.line.iterrows():
        g.add_edge(names[ln.from_bus], names[ln.to_bus])
    for u, v in g.edges():
        if u in pos.index and v in pos.index:
            fd = int(max(pos.feeder[u], pos.feeder[v]))
            ax.plot([pos.dist_km[u], pos.dist_km[v]], [pos.vm_pu[u], pos.vm_pu[v]],
                    color=colors.get(fd, "grey"), lw=1.5)
    for fd, grp in pos.groupby("feeder"):
        lbl = "busbar" if fd == 0 else f"feeder {int(fd)}"
        ax.scatter(grp.dist_km, grp.vm_pu, s=14, color=colors.get(int(fd), "black"), label=lbl,
                   zorder=3)
    for n in controlled:
        if n in pos.index:
            ax.annotate(n, (pos.dist_km[n], pos.vm_pu[n]), textcoords="offset points",
                        xytext=(3, 4), fontsize=7)
    ax.axhspan(v_min, v_max, color="green", alpha=0.07, label=f"[{v_min}, {v_max}] p.u.")
    ax.axhline(v_max, color="k", ls="-.", lw=1)
    ax.axhline(v_min, color="k", ls="-.", lw=1)
    ax.set_xlabel("distance from the MV busbar N02 (km)")
    ax.set_ylabel("voltage magnitude (p.u.)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
