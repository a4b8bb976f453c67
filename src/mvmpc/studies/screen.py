"""Screening a year: which days and hours of a net's profiles matter for voltage control.

``mvmpc screen --net simbench:CODE`` runs every 15-min point of the net's year of profiles
(:func:`mvmpc.scenarios.simbench_profiles.simbench_year`, 35,136 points) as a steady-state power
flow and ranks the days and hours by voltage violation and by reverse flow at the HV/MV
substation, so the closed-loop studies (``day``) can be run on the days that matter.

Fast path
---------
One admittance matrix (the prepared net at its tap positions), factorised once, and the
project's fixed-point power flow (:meth:`mvmpc.network.powerflow.FactorisedNetwork.solve_many`)
on all the points at once: every iteration is one sparse triangular solve with one right-hand
side per point. A year takes seconds (``mvmpc bench screen`` measures the ratio to a
``pandapower.runpp`` loop). The equations are pandapower's (loads at their ZIP model, SimBench's
are constant power; sgens as PQ injections at the net's power factor, unity for SimBench); the
tests compare with ``runpp`` at sampled instants.

Rules
-----
* **Band**: the configuration's ``band_pu`` with ``--config``, else [0.9, 1.1] p.u. (the
  project's default ``band_pu``, EN 50160's +-10 %). Assessed on the MV buses (nominal voltage
  in (1, 36] kV), the slack excluded, as everywhere in mvmpc. The net's own ``min_vm_pu`` /
  ``max_vm_pu`` columns are OPF constraints, not used here.
* **Excess** (p.u.) of a point: ``max(V_max - v_max, v_min - V_min)`` over the MV buses,
  negative while inside the band (then minus the margin left); **violation** = ``max(0,
  excess)``. A day's ``violation_pu_h`` is the sum of its points' violations x 0.25 h.
* **Reverse flow**: the active power the net sends back through the external grid, i.e. the
  slack's injection ``P_grid`` (MW, + = drawn from the HV grid) when negative; with the slack at
  the transformer's HV bus this is the HV/MV transformer's flow. ``reverse_mwh`` sums
  ``max(0, -P_grid)`` x 0.25 h.
* **Worst day**: the largest ``violation_pu_h``; on a year without violation (ties at 0), the
  largest ``max_excess_pu`` (the day closest to the band edge).
* Days are the package's local dates (23 h on the spring DST day, 25 h on the autumn one).
* Taps stay at the net's positions (no OLTC action); the closed loop is ``day``'s job.
"""

from __future__ import annotations

import datetime as _dt
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.network.arrays import network_arrays
from mvmpc.network.powerflow import FactorisedNetwork
from mvmpc.scenarios.simbench_profiles import STEP_S, YearProfiles

__all__ = [
    "DEFAULT_BAND",
    "ScreenResult",
    "plot_screen",
    "screen_markdown",
    "screen_profiles",
    "write_screen",
]

DEFAULT_BAND = (0.9, 1.1)
"""Voltage band (p.u.) without a configuration: the project's default ``band_pu``."""

MV_KV_RANGE = (1.0, 36.0)
"""Nominal voltages (kV, open-closed) of the buses assessed (as everywhere in mvmpc)."""

_H = STEP_S / 3600.0  # one point's share of an hour


@dataclass
class ScreenResult:
    """A screened year.

    Attributes
    ----------
    label : str
        The net (``--net`` argument).
    band : (float, float)
        ``(v_min, v_max)`` (p.u.); ``band_rule`` says where it came from.
    steps : pandas.DataFrame
        One row per point: ``time`` (local label), ``v_max_pu``, ``v_max_bus``, ``v_min_pu``,
        ``v_min_bus``, ``excess_pu``, ``violation_pu``, ``p_grid_mw``, ``q_grid_mvar``,
        ``converged``.
    days : pandas.DataFrame
        One row per date, in date order (columns: :func:`_days`).
    worst_day : datetime.date
    worst_reason : str
    info : dict
        Iterations, timings, counts.
    band_rule : str
        Where ``band`` came from.
    """

    label: str
    band: tuple[float, float]
    band_rule: str
    steps: pd.DataFrame
    days: pd.DataFrame
    worst_day: _dt.date
    worst_reason: str
    info: dict[str, Any] = field(default_factory=dict)

    def voltage_ranking(self) -> pd.DataFrame:
        """Days, worst first (the worst-day rule: module docstring)."""
        return self.days.sort_values(["violation_pu_h", "max_excess_pu"], ascending=False,
                                     kind="stable")

    def reverse_ranking(self) -> pd.DataFrame:
        """Days by reverse-flow energy, then by the lowest ``P_grid``."""
        return self.days.sort_values(["reverse_mwh", "p_grid_min_mw"], ascending=[False, True],
                                     kind="stable")

    def hours(self) -> pd.DataFrame:
        """The points grouped by local date and hour (max excess, extreme voltages, min P)."""
        s = self.steps
        key = s.time.dt.floor("h")
        g = s.groupby(key, sort=True)
        return pd.DataFrame({
            "hour": g.time.first().dt.strftime("%Y-%m-%d %H:00"),
            "max_excess_pu": g.excess_pu.max(), "v_max_pu": g.v_max_pu.max(),
            "v_min_pu": g.v_min_pu.min(), "p_grid_min_mw": g.p_grid_mw.min(),
        }).reset_index(drop=True)


def _injections(net: Any, arrays: Any, year: YearProfiles) -> tuple[np.ndarray, np.ndarray, list]:
    """(s_fixed (n_bus, T), load_s (n_load, T)) in p.u., and the names without a profile."""
    base = arrays.base_mva
    t = year.n_steps
    lpos = {n: j for j, n in enumerate(year.load_names)}
    spos = {n: j for j, n in enumerate(year.sgen_names)}
    missing = []
    load_on = net.load.in_service.astype(float).to_numpy() if len(net.load) else np.zeros(0)
    load_s = np.empty((len(arrays.load_names), t), dtype=complex)
    for j, name in enumerate(arrays.load_names):
        if name in lpos:
            k = lpos[name]
            load_s[j] = load_on[j] * (year.load_p_mw[:, k] + 1j * year.load_q_mvar[:, k]) / base
        else:
            load_s[j] = arrays.load_s_pu[j]
            missing.append(name)
    sg = net.sgen
    on = sg.in_service.astype(float).to_numpy() if len(sg) else np.zeros(0)
    p_net = sg.p_mw.to_numpy(dtype=float)
    q_net = sg.q_mvar.to_numpy(dtype=float)
    ratio = np.divide(q_net, p_net, out=np.zeros_like(q_net), where=p_net != 0)
    s_fixed = np.zeros((len(arrays.bus_names), t), dtype=complex)
    for j, name in enumerate(arrays.sgen_names):
        if name in spos:
            p = year.sgen_p_mw[:, spos[name]] * on[j]
            s = (p + 1j * ratio[j] * p) / base
        else:
            s = np.full(t, arrays.sgen_s_pu[j])
            missing.append(name)
        s_fixed[arrays.sgen_bus[j]] += s
    return s_fixed, load_s, missing


def screen_profiles(net: Any, year: YearProfiles, *, band: tuple[float, float] = DEFAULT_BAND,
                    band_rule: str = "default [0.9, 1.1] p.u.", label: str = "<net>",
                    tol: float = 1e-9, max_iter: int = 60) -> ScreenResult:
    """Screen ``year`` on ``net`` (the fast path and the rules: module docstring).

    Parameters
    ----------
    net : pandapowerNet
        Prepared (:func:`mvmpc.network.sources.load_source`); loads and sgens are matched to
        the profiles by name (those without one keep the net's value).
    year : YearProfiles
    band : (float, float)
        ``(v_min, v_max)`` (p.u.).
    band_rule : str
        Where the band came from (reported).
    label : str
        The net's name in the outputs.
    tol, max_iter
        Of the fixed-point iteration (p.u., count).

    Returns
    -------
    ScreenResult
    """
    w0 = time.perf_counter()
    arr = network_arrays(net)
    fac = FactorisedNetwork(arr.ybus, arr.slacks)
    s_fixed, load_s, missing = _injections(net, arr, year)
    w1 = time.perf_counter()
    v, iters, err = fac.solve_many(arr.v_slacks, s_fixed, arr.load_bus, load_s, arr.load_zip,
                                   tol=tol, max_iter=max_iter)
    w2 = time.perf_counter()
    vn = net.bus.vn_kv.loc[arr.bus_index].to_numpy(dtype=float)
    mv = (vn > MV_KV_RANGE[0]) & (vn <= MV_KV_RANGE[1])
    mv[arr.slacks] = False
    mv_idx = np.flatnonzero(mv)
    names = np.array(arr.bus_names, dtype=object)
    vm = np.abs(v[mv_idx])
    i_max, i_min = vm.argmax(axis=0), vm.argmin(axis=0)
    cols = np.arange(vm.shape[1])
    v_max, v_min = vm[i_max, cols], vm[i_min, cols]
    lo, hi = band
    excess = np.maximum(v_max - hi, lo - v_min)
    rows = arr.ybus[arr.slacks]  # every external grid: their sum is the exchange with HV
    s_grid = np.sum(v[arr.slacks] * np.conj(np.asarray(rows @ v)), axis=0) * arr.base_mva
    ok = err < tol
    steps = pd.DataFrame({
        "time": pd.to_datetime(year.time), "v_max_pu": v_max, "v_max_bus": names[mv_idx][i_max],
        "v_min_pu": v_min, "v_min_bus": names[mv_idx][i_min], "excess_pu": excess,
        "violation_pu": np.maximum(excess, 0.0), "p_grid_mw": s_grid.real,
        "q_grid_mvar": s_grid.imag, "converged": ok,
    })
    days = _days(steps)
    rank = days.sort_values(["violation_pu_h", "max_excess_pu"], ascending=False, kind="stable")
    top = rank.iloc[0]
    worst = top.date
    if top.violation_pu_h > 0:
        reason = (f"largest violation integral {top.violation_pu_h:.4g} p.u.·h "
                  f"({top.hours_outside:g} h outside [{lo:g}, {hi:g}] p.u.)")
    else:
        reason = (f"no violation in the year; the day closest to the band (margin "
                  f"{-top.max_excess_pu:.4f} p.u.)")
    info = {"points": len(steps), "iterations": int(iters),
            "not_converged": int((~ok).sum()), "max_error_pu": float(np.max(err)),
            "buses_assessed": len(mv_idx), "without_profile": missing,
            "points_outside_band": int((excess > 0).sum()),
            "days_with_violation": int((days.violation_pu_h > 0).sum()),
            "reverse_flow_hours": float((steps.p_grid_mw < 0).sum() * _H),
            "timings_s": {"prepare": w1 - w0, "power_flows": w2 - w1,
                          "total": time.perf_counter() - w0},
            "profiles": year.meta}
    return ScreenResult(label=label, band=(float(lo), float(hi)), band_rule=band_rule,
                        steps=steps, days=days, worst_day=worst, worst_reason=reason, info=info)


def _days(steps: pd.DataFrame) -> pd.DataFrame:
    s = steps.assign(date=steps.time.dt.date, reverse=np.maximum(-steps.p_grid_mw, 0.0))
    g = s.groupby("date", sort=True)
    imax = g.v_max_pu.idxmax()
    imin = g.v_min_pu.idxmin()
    ipg = g.p_grid_mw.idxmin()
    out = pd.DataFrame({
        "date": list(g.groups),
        "v_max_pu": s.v_max_pu[imax].to_numpy(), "v_max_bus": s.v_max_bus[imax].to_numpy(),
        "v_max_time": s.time[imax].dt.strftime("%H:%M").to_numpy(),
        "v_min_pu": s.v_min_pu[imin].to_numpy(), "v_min_bus": s.v_min_bus[imin].to_numpy(),
        "v_min_time": s.time[imin].dt.strftime("%H:%M").to_numpy(),
        "max_excess_pu": g.excess_pu.max().to_numpy(),
        "max_violation_pu": g.violation_pu.max().to_numpy(),
        "violation_pu_h": (g.violation_pu.sum() * _H).to_numpy(),
        "hours_outside": ((g.violation_pu.apply(lambda x: (x > 0).sum())) * _H).to_numpy(),
        "p_grid_min_mw": s.p_grid_mw[ipg].to_numpy(),
        "p_grid_min_time": s.time[ipg].dt.strftime("%H:%M").to_numpy(),
        "p_grid_max_mw": g.p_grid_mw.max().to_numpy(),
        "reverse_mwh": (g.reverse.sum() * _H).to_numpy(),
        "reverse_hours": ((g.reverse.apply(lambda x: (x > 0).sum())) * _H).to_numpy(),
        "points": g.size().to_numpy(),
    })
    return out


# ----------------------------------------------------------------------------- outputs
def _table(df: pd.DataFrame, cols: list[tuple[str, str, str]]) -> list[str]:
    head = "| " + " | ".join(h for _, h, _ in cols) + " |"
    sep = "|" + "|".join("---:" if f else "---" for _, _, f in cols) + "|"
    lines = [head, sep]
    for _, r in df.iterrows():
        cells = [format(r[c], f) if f else str(r[c]) for c, _, f in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def screen_markdown(res: ScreenResult, top: int = 10) -> str:
    """The screening as markdown: summary, worst days (voltage, reverse flow), worst hours.

    Parameters
    ----------
    res : ScreenResult
        The screened year.
    top : int, default 10
        Number of worst days and hours listed.
    """
    i = res.info
    lo, hi = res.band
    lines = [f"# Screening of {res.label}", "",
             f"{i['points']} points (15 min) as power flows in {i['timings_s']['total']:.1f} s "
             f"({i['iterations']} fixed-point iterations, {i['not_converged']} not converged); "
             f"band [{lo:g}, {hi:g}] p.u. ({res.band_rule}) on {i['buses_assessed']} MV buses.",
             "",
             f"- points outside the band: {i['points_outside_band']}; days with a violation: "
             f"{i['days_with_violation']}",
             f"- hours with reverse flow to the HV grid: {i['reverse_flow_hours']:g}",
             f"- **worst day: {res.worst_day.isoformat()}** ({res.worst_reason})", "",
             f"## Days by voltage (worst {top})", ""]
    lines += _table(res.voltage_ranking().head(top), [
        ("date", "date", ""), ("violation_pu_h", "violation (p.u.·h)", ".4g"),
        ("hours_outside", "h outside", "g"), ("max_excess_pu", "max excess (p.u.)", "+.4f"),
        ("v_max_pu", "V max", ".4f"), ("v_max_bus", "at", ""), ("v_max_time", "time", ""),
        ("v_min_pu", "V min", ".4f"), ("v_min_bus", "at", ""), ("v_min_time", "time", "")])
    lines += ["", f"## Days by reverse flow (worst {top})", ""]
    lines += _table(res.reverse_ranking().head(top), [
        ("date", "date", ""), ("reverse_mwh", "reverse energy (MWh)", ".3f"),
        ("reverse_hours", "h reverse", "g"), ("p_grid_min_mw", "P grid min (MW)", ".3f"),
        ("p_grid_min_time", "time", ""), ("v_max_pu", "V max", ".4f")])
    hrs = res.hours()
    lines += ["", f"## Hours by voltage excess (worst {top})", ""]
    lines += _table(hrs.sort_values("max_excess_pu", ascending=False, kind="stable").head(top), [
        ("hour", "hour", ""), ("max_excess_pu", "max excess (p.u.)", "+.4f"),
        ("v_max_pu", "V max", ".4f"), ("v_min_pu", "V min", ".4f"),
        ("p_grid_min_mw", "P grid min (MW)", ".3f")])
    lines += ["", f"## Hours by reverse flow (worst {top})", ""]
    lines += _table(hrs.sort_values("p_grid_min_mw", kind="stable").head(top), [
        ("hour", "hour", ""), ("p_grid_min_mw", "P grid min (MW)", ".3f"),
        ("v_max_pu", "V max", ".4f")])
    lines += ["", "Excess = max(V max - v_max, v_min - V min) over the MV buses (negative: "
                  "margin). Reverse flow: P drawn from the HV grid < 0. Rules: "
                  "docs/networks.md, \"Screening a year\".", ""]
    return "\n".join(lines)


def plot_screen(res: ScreenResult, path: str | Path) -> Path:
    """Year overview: highest MV voltage per quarter hour (day x time of day), the daily
    voltage envelope with the band, and the daily range of the grid flow.

    Parameters
    ----------
    res : ScreenResult
        The screened year.
    path : str or Path
        The PNG file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = res.steps
    d = res.days
    lo, hi = res.band
    dates = pd.to_datetime(d.date)
    fig, axes = plt.subplots(3, 1, figsize=(11, 10), gridspec_kw={"height_ratios": [1.6, 1, 1]})
    # heat map: one row per day, 96 quarter hours (a DST day's extra or missing hour dropped)
    day = s.time.dt.date
    slot = (s.time.dt.hour * 4 + s.time.dt.minute // 15).to_numpy()
    grid = np.full((len(d), 96), np.nan)
    pos = {x: k for k, x in enumerate(d.date)}
    grid[[pos[x] for x in day], slot] = s.v_max_pu.to_numpy()
    im = axes[0].imshow(grid.T, aspect="auto", origin="lower", cmap="coolwarm",
                        extent=(0, len(d), 0, 24), vmin=min(lo, np.nanmin(grid)),
                        vmax=max(hi, np.nanmax(grid)))
    fig.colorbar(im, ax=axes[0], label="highest MV voltage (p.u.)")
    axes[0].set_ylabel("time of day (h)")
    axes[0].set_xlabel("day of the year")
    axes[0].set_title(f"{res.label}: {res.info['points']} power flows, band [{lo:g}, {hi:g}] "
                      "p.u.")
    axes[1].fill_between(dates, d.v_min_pu, d.v_max_pu, color="tab:blue", alpha=0.4,
                         label="MV voltage range")
    for v in (lo, hi):
        axes[1].axhline(v, color="k", lw=0.8, ls="--")
    wd = pd.Timestamp(res.worst_day)
    for ax in axes[1:]:
        ax.axvline(wd, color="tab:red", lw=1.0, label=f"worst day {res.worst_day.isoformat()}")
    axes[1].set_ylabel("V (p.u.)")
    axes[1].legend(loc="best", fontsize=8)
    axes[2].fill_between(dates, d.p_grid_min_mw, d.p_grid_max_mw, color="tab:green", alpha=0.4,
                         label="grid flow range (+ = from HV)")
    axes[2].axhline(0.0, color="k", lw=0.8)
    axes[2].set_ylabel("P grid (MW)")
    axes[2].legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_screen(res: ScreenResult, out: str | Path, top: int = 10,
                 extra: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write ``screen.md``, ``screen_days.csv``, ``screen_steps.parquet``, ``screen.png`` and
    ``screen.json`` (summary, worst day, rules) into ``out``.

    Parameters
    ----------
    res : ScreenResult
        The screened year.
    out : str or Path
        The output folder (created).
    top : int, default 10
        Number of worst days and hours listed.
    extra : dict, optional
        Added to ``screen.json``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"md": out / "screen.md", "days": out / "screen_days.csv",
             "steps": out / "screen_steps.parquet", "png": out / "screen.png",
             "json": out / "screen.json"}
    paths["md"].write_text(screen_markdown(res, top), encoding="utf-8")
    res.days.to_csv(paths["days"], index=False, float_format="%.6g")
    res.steps.to_parquet(paths["steps"], index=False)
    plot_screen(res, paths["png"])
    summary = {"net": res.label, "band_pu": list(res.band), "band_rule": res.band_rule,
               "worst_day": res.worst_day.isoformat(), "worst_reason": res.worst_reason,
               "info": res.info, **(extra or {})}
    paths["json"].write_text(json.dumps(summary, indent=2, default=str), encoding="utf-8")
    return paths
