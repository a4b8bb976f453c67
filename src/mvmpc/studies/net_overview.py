"""What mvmpc makes of a user's net, before a comparison runs on it: ``mvmpc network --net``.

One call reads the net and its configuration as ``mvmpc compare --net`` does
(:func:`~mvmpc.studies.compare_config.load_compare_config`: preparation, ratings, operating point,
the automatic choices) and tells what came of them: the preparation's steps, which DGs the
controllers manipulate and which are measured, with the reasons, the controlled buses, the OLTCs,
and the steady state at the operating point from pandapower's ``runpp`` (the MV voltages against
the band, the losses, the exchange with the grid). :func:`plot_overview` draws the MV voltages
against the electrical distance from the slack, line by line; :func:`write_overview` writes it
all as files (``network.json``, ``buses.csv``, ``dgs.csv``, ``profile.png``).

Sign conventions: DG and grid powers as pandapower's ``res_sgen`` and ``res_ext_grid`` give them
(a DG's P and Q positive when injected, the grid's positive when it supplies the net).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from mvmpc.network.summary import solved_copy
from mvmpc.network.topology import closed_branches, distances_km, mv_buses
from mvmpc.studies.compare_config import CompareConfig

__all__ = ["NetOverview", "format_overview", "net_overview", "plot_overview", "write_overview"]


@dataclass(frozen=True)
class NetOverview:
    """A prepared net, its control set-up and its steady state, as tables.

    Attributes
    ----------
    label : str
        The ``--net`` argument.
    sizes : dict
        ``buses``, ``mv_buses``, ``lines``, ``transformers``, ``loads``, ``dgs`` (counts) and
        ``load_p_mw``, ``load_q_mvar``, ``dg_p_mw``, ``dg_rating_mva`` (totals, in service).
    preparation : list of dict
        The preparation's steps that changed something: ``step``, ``reason``, ``detail``.
    choices : dict of str to str
        Each automatic choice (or ``given``) and its reason: manipulated and measured DGs, the
        other DGs, the controlled buses, the OLTC, the rating rule.
    dgs : pandas.DataFrame
        One row per in-service DG (index: name): ``bus``, ``p_mw``, ``q_mvar``, ``sn_mva``,
        ``role`` (``manipulated``, ``measured`` or ``other``), ``reason``.
    buses : pandas.DataFrame
        One row per MV bus (index: name): ``vm_pu``, ``dist_km`` (along the closed lines from
        the nearest external grid; NaN where no path), ``controlled`` (bool), ``in_band``.
    band_pu : (float, float)
        The voltage band (p.u.).
    losses_mw : float
        Active losses of lines, transformers and impedances.
    grid_p_mw, grid_q_mvar : float
        Power the external grid(s) supply.
    """

    label: str
    sizes: dict[str, float]
    preparation: list[dict[str, str]]
    choices: dict[str, str]
    dgs: pd.DataFrame = field(repr=False)
    buses: pd.DataFrame = field(repr=False)
    band_pu: tuple[float, float]
    losses_mw: float
    grid_p_mw: float
    grid_q_mvar: float


def net_overview(config: CompareConfig) -> NetOverview:
    """The overview of a user's prepared net and its control set-up.

    Parameters
    ----------
    config : CompareConfig
        The net and its configuration as ``compare --net`` reads them
        (:func:`~mvmpc.studies.compare_config.load_compare_config`).

    Raises
    ------
    RuntimeError
        If pandapower's power flow does not converge at the operating point (the preparation
        checked it once already, so this is not expected).
    """
    user, setup = config.user, config.setup
    work = solved_copy(user.net, str(config.net_path))
    name = work.bus.name.astype(str)
    on_sg = work.sgen.in_service.astype(bool)
    sg = work.sgen[on_sg]
    manip, meas = set(setup.manipulated_dgs), set(setup.measured_disturbance_dgs)
    reasons = user.info.get("dg_choice", {})
    dgs = pd.DataFrame({
        "bus": name.loc[sg.bus].to_numpy(),
        "p_mw": work.res_sgen.p_mw[on_sg].to_numpy(float),
        "q_mvar": work.res_sgen.q_mvar[on_sg].to_numpy(float),
        "sn_mva": sg.sn_mva.to_numpy(float),
    }, index=pd.Index(sg.name.astype(str), name="dg"))
    dgs["role"] = ["manipulated" if d in manip else "measured" if d in meas else "other"
                   for d in dgs.index]
    dgs["reason"] = [str(reasons.get(d, "")) for d in dgs.index]
    mv = sorted(mv_buses(work) & set(work.bus.index[work.bus.in_service.astype(bool)].tolist()))
    dist = distances_km(work)
    lo, hi = float(setup.v_min_pu), float(setup.v_max_pu)
    vm = work.res_bus.vm_pu.loc[mv].to_numpy(float)
    buses = pd.DataFrame({
        "vm_pu": vm,
        "dist_km": [dist.get(int(b), math.nan) for b in mv],
        "controlled": [name[b] in setup.controlled_nodes for b in mv],
        "in_band": (vm >= lo) & (vm <= hi),
    }, index=pd.Index(name.loc[mv].to_numpy(), name="bus"))
    on_ld = work.load.in_service.astype(bool)
    losses = float(work.res_line.pl_mw.sum() + work.res_trafo.pl_mw.sum()
                   + (work.res_impedance.pl_mw.sum() if len(work.impedance) else 0.0))
    sizes = {
        "buses": len(work.bus), "mv_buses": len(mv), "lines": len(work.line),
        "transformers": len(work.trafo), "loads": int(on_ld.sum()), "dgs": len(dgs),
        "load_p_mw": float(work.load.p_mw[on_ld].mul(work.load.scaling[on_ld]).sum()),
        "load_q_mvar": float(work.load.q_mvar[on_ld].mul(work.load.scaling[on_ld]).sum()),
        "dg_p_mw": float(dgs.p_mw.sum()), "dg_rating_mva": float(dgs.sn_mva.sum()),
    }
    given = {"manipulated_dgs": setup.manipulated_dgs,
             "measured_disturbance_dgs": setup.measured_disturbance_dgs,
             "controlled_buses": setup.controlled_nodes}
    choices = {}
    for k in ("manipulated_dgs", "measured_disturbance_dgs", "other_dgs", "controlled_buses",
              "oltc", "rating_rule"):
        if user.info.get(k) is not None:  # an automatic choice and its reason
            choices[k] = str(user.info[k])
        elif k in given:
            choices[k] = f"given: {', '.join(given[k]) or 'none'}"
    steps = [dict(s) for s in user.info.get("preparation", []) if isinstance(s, dict)]
    return NetOverview(
        label=str(config.net_path), sizes=sizes, preparation=steps, choices=choices, dgs=dgs,
        buses=buses, band_pu=(lo, hi), losses_mw=losses,
        grid_p_mw=float(work.res_ext_grid.p_mw.sum()),
        grid_q_mvar=float(work.res_ext_grid.q_mvar.sum()))


def format_overview(o: NetOverview) -> str:
    """The overview as the text ``mvmpc network --net`` prints.

    Parameters
    ----------
    o : NetOverview
        The overview (:func:`net_overview`).
    """
    s = o.sizes
    lo, hi = o.band_pu
    b = o.buses
    out = [
        f"Net {o.label}: {s['buses']} buses ({s['mv_buses']} MV), {s['lines']} lines, "
        f"{s['transformers']} transformers, {s['loads']} loads ({s['load_p_mw']:.3f} MW, "
        f"{s['load_q_mvar']:.3f} Mvar), {s['dgs']} DGs ({s['dg_p_mw']:.3f} MW of "
        f"{s['dg_rating_mva']:.3f} MVA rated)",
        "",
        "Preparation (docs/networks.md, \"Net preparation\"):",
    ]
    out += [f"  - {p.get('step', '?')}: {p.get('detail') or p.get('reason', '')}"
            for p in o.preparation] or ["  - nothing to change"]
    out += ["", "Control set-up:"]
    out += [f"  - {k.replace('_', ' ')}: {v}" for k, v in o.choices.items()]
    out += ["", f"Steady state at the operating point (pandapower runpp), band [{lo:g}, {hi:g}] "
                f"p.u.:"]
    if len(b):
        out.append(f"  - MV voltages {b.vm_pu.min():.4f} ({b.vm_pu.idxmin()}) to "
                   f"{b.vm_pu.max():.4f} ({b.vm_pu.idxmax()}) p.u.; "
                   f"{int((~b.in_band).sum())} of {len(b)} MV buses outside the band")
    out.append(f"  - losses {o.losses_mw:.4f} MW; the grid supplies {o.grid_p_mw:.3f} MW, "
               f"{o.grid_q_mvar:.3f} Mvar")
    ctrl = b[b.controlled]
    if len(ctrl):
        out += ["", "Controlled buses (p.u.; km from the slack):"]
        out += [f"  {n:<24} {r.vm_pu:.4f}  {r.dist_km:7.2f} km"
                + ("" if r.in_band else "  outside the band") for n, r in ctrl.iterrows()]
    out += ["", "DGs (P, Q injected; role in every strategy):"]
    out += [f"  {n:<24} {r.bus:<20} P {r.p_mw:8.3f} MW  Q {r.q_mvar:8.3f} Mvar  "
            f"rated {r.sn_mva:7.3f} MVA  {r.role}" for n, r in o.dgs.iterrows()]
    return "\n".join(out)


def plot_overview(o: NetOverview, net: Any, path: str | Path) -> Path:
    """The MV voltages against the distance from the slack (km), each closed line a segment,
    the band, the controlled buses and the DGs marked; a PNG.

    Parameters
    ----------
    o : NetOverview
        The overview (:func:`net_overview`).
    net : pandapowerNet
        The prepared net it was made of (``CompareConfig.net``): the lines drawn.
    path : str or Path
        The PNG file.
    """
    from mvmpc.studies.compare_figures import figure

    path = Path(path)
    b = o.buses
    fig = figure((10.0, 4.8))
    ax = fig.subplots()
    name = net.bus.name.astype(str)
    lines, _ = closed_branches(net)
    for f, t in lines:
        nf, nt = name.get(f), name.get(t)
        if nf in b.index and nt in b.index:
            ax.plot([b.dist_km[nf], b.dist_km[nt]], [b.vm_pu[nf], b.vm_pu[nt]],
                    color="tab:blue", lw=1.0, alpha=0.7)
    ax.scatter(b.dist_km, b.vm_pu, s=10, color="tab:blue", label="MV bus", zorder=3)
    c = b[b.controlled]
    ax.scatter(c.dist_km, c.vm_pu, s=40, facecolors="none", edgecolors="black",
               label="controlled", zorder=4)
    for role, colour in (("manipulated", "tab:green"), ("measured", "tab:orange"),
                         ("other", "tab:grey")):
        at = [d for d in o.dgs.bus[o.dgs.role == role] if d in b.index]
        if at:
            ax.scatter(b.dist_km[at], b.vm_pu[at], marker="^", s=55, color=colour,
                       label=f"DG, {role}", zorder=5)
    lo, hi = o.band_pu
    for v in (lo, hi):
        ax.axhline(v, color="tab:red", ls="--", lw=1.0)
    ax.set_xlabel("distance from the slack along the lines (km)")
    ax.set_ylabel("voltage (p.u.)")
    ax.set_title(f"{o.label}: MV voltages at the operating point")
    ax.grid(True, alpha=0.35)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")  # PNG whatever the name (an atomic write's is .tmp)
    return path


def write_overview(o: NetOverview, config: CompareConfig, out: str | Path) -> dict[str, Path]:
    """The overview as files in ``out``: ``network.json`` (sizes, preparation, choices, band,
    steady state, and the source as ``compare.json`` records it: files with their SHA-256 and
    the parsed configuration), ``buses.csv`` and ``dgs.csv`` (the tables, index first) and
    ``profile.png`` (:func:`plot_overview`); each written atomically.

    Parameters
    ----------
    o : NetOverview
        The overview (:func:`net_overview`).
    config : CompareConfig
        What it was made of.
    out : str or Path
        The folder (created if missing).

    Returns
    -------
    dict of str to Path
        ``json``, ``buses``, ``dgs``, ``plot``.
    """
    from mvmpc.scenarios.provenance import write_json_atomic
    from mvmpc.studies.ledger import write_atomic, write_csv_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    b = o.buses
    record = {
        "net": o.label, "source": config.source(), "sizes": o.sizes,
        "preparation": o.preparation, "choices": o.choices, "band_pu": list(o.band_pu),
        "steady_state": {
            "v_min_pu": float(b.vm_pu.min()) if len(b) else None,
            "v_min_bus": str(b.vm_pu.idxmin()) if len(b) else None,
            "v_max_pu": float(b.vm_pu.max()) if len(b) else None,
            "v_max_bus": str(b.vm_pu.idxmax()) if len(b) else None,
            "mv_buses_outside_band": int((~b.in_band).sum()),
            "losses_mw": o.losses_mw, "grid_p_mw": o.grid_p_mw, "grid_q_mvar": o.grid_q_mvar,
        },
    }
    files = {
        "json": write_json_atomic(out / "network.json", record),
        "buses": write_csv_atomic(b.reset_index(), out / "buses.csv"),
        "dgs": write_csv_atomic(o.dgs.reset_index(), out / "dgs.csv"),
        "plot": write_atomic(out / "profile.png", lambda p: plot_overview(o, config.net, p)),
    }
    return files
