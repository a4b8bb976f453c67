"""Speed of ``mvmpc screen`` (``mvmpc bench screen``) against a ``pandapower.runpp`` loop.

What is timed, same process, same prepared net (``simbench:1-MV-rural--0-sw`` by default):

1. **runpp loop** (the baseline): ``pandapower.runpp`` (Newton-Raphson, numba off, its default
   ``init="auto"``) on a copy of the prepared net, the loads and sgens set to the profile values
   of ``n_runpp`` points spread over the year, one power flow per point; its mean time per point
   scaled to the year (35,136 points) is what screening by a loop would cost.
2. **screen**: :func:`mvmpc.studies.screen.screen_profiles` on the whole year (network arrays,
   factorisation, the vectorised fixed-point power flow and the per-day tables).

Not timed: reading and preparing the net and the profiles (reported). Both paths are checked to
agree at the sampled points (highest MV voltage). Nothing here asserts a time.
"""

from __future__ import annotations

import copy
import platform
import time
import warnings
from typing import Any

import numpy as np
import pandapower as pp

from mvmpc.network.sources import load_source
from mvmpc.scenarios.provenance import package_versions
from mvmpc.scenarios.simbench_profiles import simbench_year
from mvmpc.studies.screen import MV_KV_RANGE, screen_profiles

__all__ = ["bench_screen", "format_bench_screen"]


def bench_screen(spec: str = "simbench:1-MV-rural--0-sw", n_runpp: int = 48) -> dict[str, Any]:
    """Time :func:`screen_profiles` on a year against a ``runpp`` loop (module docstring).

    Parameters
    ----------
    spec : str
        The net (``--net`` syntax).
    n_runpp : int, default 48
        Points timed with ``runpp`` (then extrapolated to the year).

    Returns
    -------
    dict
        ``screen_s``, ``runpp_per_point_s``, ``runpp_year_s`` (extrapolated), ``ratio``
        (loop / screen), ``max_abs_diff_vmax_pu`` at the sampled points, sizes and versions.
    """
    w0 = time.perf_counter()
    src = load_source(spec)
    year = simbench_year(src.raw, case=src.spec.case)
    load_s = time.perf_counter() - w0
    t0 = time.perf_counter()
    res = screen_profiles(src.net, year, label=spec)
    screen_s = time.perf_counter() - t0

    net = copy.deepcopy(src.net)
    lpos = {n: j for j, n in enumerate(year.load_names)}
    spos = {n: j for j, n in enumerate(year.sgen_names)}
    li = np.array([lpos[str(n)] for n in net.load.name])
    si = np.array([spos[str(n)] for n in net.sgen.name])
    vn = net.bus.vn_kv.to_numpy(float)
    mv = (vn > MV_KV_RANGE[0]) & (vn <= MV_KV_RANGE[1])
    mv &= ~net.bus.index.isin(net.ext_grid.bus).astype(bool)
    points = np.linspace(0, year.n_steps - 1, n_runpp).astype(int)
    diffs, wall = [], 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(net, numba=False)  # warm-up (pandapower's first call builds its lookups)
        for k in points:
            net.load["p_mw"] = year.load_p_mw[k, li]
            net.load["q_mvar"] = year.load_q_mvar[k, li]
            net.sgen["p_mw"] = year.sgen_p_mw[k, si]
            t1 = time.perf_counter()
            pp.runpp(net, numba=False)
            wall += time.perf_counter() - t1
            diffs.append(abs(float(net.res_bus.vm_pu.to_numpy()[mv].max())
                             - float(res.steps.v_max_pu.iloc[k])))
    per_point = wall / len(points)
    year_s = per_point * year.n_steps
    return {"net": spec, "points": year.n_steps, "buses": len(src.net.bus),
            "sgens": len(src.net.sgen), "load_and_prepare_s": load_s, "screen_s": screen_s,
            "screen_power_flows_s": res.info["timings_s"]["power_flows"],
            "iterations": res.info["iterations"], "n_runpp": len(points),
            "runpp_per_point_s": per_point, "runpp_year_s": year_s, "ratio": year_s / screen_s,
            "max_abs_diff_vmax_pu": float(max(diffs)), "machine": platform.machine(),
            "versions": package_versions()}


def format_bench_screen(r: dict[str, Any]) -> str:
    """A short text table of :func:`bench_screen`'s result.

    Parameters
    ----------
    r : dict
        The result of :func:`bench_screen`.
    """
    return "\n".join([
        f"Screening a year of {r['net']}: {r['points']:,} power flows, {r['buses']} buses, "
        f"{r['sgens']} sgens (reading + preparation {r['load_and_prepare_s']:.1f} s, not timed)",
        f"  {'run':<40s} {'wall (s)':>9s} {'ratio':>7s}",
        f"  {'runpp loop, extrapolated (baseline)':<40s} {r['runpp_year_s']:9.1f} {1.0:7.1f}"
        f"  ({r['n_runpp']} points, {1e3 * r['runpp_per_point_s']:.1f} ms each)",
        f"  {'mvmpc screen (vectorised fixed point)':<40s} {r['screen_s']:9.2f} "
        f"{r['ratio']:7.1f}x  ({r['iterations']} iterations; power flows "
        f"{r['screen_power_flows_s']:.2f} s)",
        f"  max |V max difference| at the sampled points: {r['max_abs_diff_vmax_pu']:.1e} p.u.",
    ])
