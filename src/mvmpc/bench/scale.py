"""Scaling benchmark: the paper's benchmark replicated to many feeders on one busbar.

:func:`replicated_benchmark` builds a synthetic network from the paper's two feeders: the original
two plus ``n_feeders / 2 - 1`` identical copies of both (every bus, line, MV/LV transformer, load
and DG, names suffixed ``_c1``, ``_c2``...), all hanging from the same 20 kV busbar N02. The
HV/MV transformer's rating is multiplied by the number of feeder pairs (its vk/vkr percentages
kept), so its series impedance in ohms shrinks by that factor and the busbar voltage sees about
the same drop as in the original.

:func:`bench_scale` measures, for each size: buses, DGs and loads; plant construction time and
the plant's real-time factor over a short open-loop run with one load step (numba and
pandapower warm-up excluded, a full garbage collection before every timed section); the
step-identification time (two feeder-end outputs, N18 and N32, and the five manipulated DGs
DG4-DG8 of every feeder pair, ``validate=False`` in spirit: no held-out experiment is run); the
median time of one MPC step on a random FIR model of the replicated
paper control set-up (11 outputs, 5 inputs, 6 measured disturbances per feeder pair) and the size
of its QP. :func:`growth_exponents` fits log-log slopes against the number of buses.

Nothing here asserts a time.
"""

from __future__ import annotations

import copy
import functools
import gc
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandapower as pp
import pandas as pd

from mvmpc.bench.control import FIRModel, random_fir_model
from mvmpc.control.mpc import ImpulseResponseMPC, MPCConfig
from mvmpc.identification.config import IdentificationConfig
from mvmpc.identification.experiments import identify_step
from mvmpc.network import benchmark_net
from mvmpc.plant import Plant
from mvmpc.plant.events import LoadScale

__all__ = [
    "METRICS",
    "bench_scale",
    "format_bench_scale",
    "growth_exponents",
    "plot_bench_scale",
    "random_scaled_fir_model",
    "replicated_benchmark",
]

HV_MV_TRAFO = "TR AT/MT"
BUSBAR = "N02"
SAMPLE_S = 2.0
#: Feeder-end outputs of the identification experiment (ends of feeder 1 and feeder 2).
ID_OUTPUTS = ("N18", "N32")
#: Manipulated DGs of the paper (Section III), per feeder pair.
ID_DGS = ("DG4", "DG5", "DG6", "DG7", "DG8")
#: Identification is capped (smaller M) when the estimated time exceeds this (s).
ID_BUDGET_S = 60.0
#: Smallest M the cap goes down to.
ID_MIN_M = 10
#: Identification is skipped when even ``ID_MIN_M`` is estimated above this x the budget.
ID_SKIP_FACTOR = 3.0

#: Per-size metrics reported and fitted: key -> (label, unit).
METRICS: dict[str, tuple[str, str]] = {
    "plant_construct_s": ("plant construction", "s"),
    "plant_wall_s": ("plant run wall", "s"),
    "plant_s_per_simulated_s": ("plant wall per simulated second", "s/s"),
    "identification_s": ("identification (step)", "s"),
    "identification_s_per_experiment_sample": ("identification per experiment-sample", "s"),
    "mpc_step_median_s": ("MPC step (median)", "s"),
    "qp_variables": ("QP variables", ""),
    "qp_rows": ("QP constraint rows", ""),
}


def _suffix(name: object, c: int) -> str:
    return f"{name}_c{c}"


def replicated_benchmark(n_feeders: int, hour: str = "7am") -> pp.pandapowerNet:
    """The benchmark with ``n_feeders`` feeders on busbar N02 (copies of the paper's two).

    Parameters
    ----------
    n_feeders : int
        Even, >= 2. ``2`` is the benchmark itself (a copy of it).
    hour : str
        Operating point, as in :func:`mvmpc.network.benchmark_net`.

    Returns
    -------
    pandapowerNet
        The original two feeders plus, for ``c = 1 .. n_feeders/2 - 1``, a copy of every element
        of both feeders (buses, lines, MV/LV transformers, loads, sgens) named ``<name>_c<c>``;
        the copies' first lines start at N02. The HV/MV transformer's ``sn_mva`` is multiplied by
        ``n_feeders / 2`` (vk/vkr percent kept).

    Raises
    ------
    ValueError
        If ``n_feeders`` is not an even integer >= 2.
    """
    if isinstance(n_feeders, bool) or not isinstance(n_feeders, (int, np.integer)):
        raise ValueError(f"n_feeders must be an even integer >= 2, got {n_feeders!r}")
    if n_feeders < 2 or n_feeders % 2:
        raise ValueError(f"n_feeders must be an even integer >= 2, got {n_feeders}")
    net = benchmark_net(hour)
    n_copies = int(n_feeders) // 2
    busbar = int(net.bus.index[net.bus.name == BUSBAR][0])
    feeder_buses = net.bus.index[net.bus.feeder > 0]
    fb = set(int(b) for b in feeder_buses)
    lines = net.line[net.line.from_bus.isin(fb) | net.line.to_bus.isin(fb)]
    trafos = net.trafo[net.trafo.hv_bus.isin(fb) | net.trafo.lv_bus.isin(fb)]
    loads = net.load[net.load.bus.isin(fb)]
    sgens = net.sgen[net.sgen.bus.isin(fb)]
    orig_bus = net.bus.loc[feeder_buses]

    new_bus, new_line, new_trafo, new_load, new_sgen = [], [], [], [], []
    next_bus = int(net.bus.index.max()) + 1
    nxt = {k: int(net[k].index.max()) + 1 for k in ("line", "trafo", "load", "sgen")}
    for c in range(1, n_copies):
        bmap = {int(b): next_bus + i for i, b in enumerate(orig_bus.index)}
        bmap[busbar] = busbar
        next_bus += len(orig_bus)

        b = orig_bus.copy()
        b.index = [bmap[int(i)] for i in b.index]
        b["name"] = [_suffix(n, c) for n in b.name]
        new_bus.append(b)
        for df, key, cols, out in (
            (lines, "line", ("from_bus", "to_bus"), new_line),
            (trafos, "trafo", ("hv_bus", "lv_bus"), new_trafo),
            (loads, "load", ("bus",), new_load),
            (sgens, "sgen", ("bus",), new_sgen),
        ):
            e = df.copy()
            for col in cols:
                e[col] = e[col].map(bmap).astype(df[col].dtype)
            e["name"] = [_suffix(n, c) for n in e.name]
            e.index = pd.RangeIndex(nxt[key], nxt[key] + len(e))
            nxt[key] += len(e)
            out.append(e)
    for key, parts in (
        ("bus", new_bus),
        ("line", new_line),
        ("trafo", new_trafo),
        ("load", new_load),
        ("sgen", new_sgen),
    ):
        if parts:
            net[key] = pd.concat([net[key], *parts]).astype(net[key].dtypes.to_dict())
    hv = net.trafo.index[net.trafo.name == HV_MV_TRAFO]
    net.trafo.loc[hv, "sn_mva"] = net.trafo.loc[hv, "sn_mva"] * n_copies
    net.name = f"benchmark x{n_copies} ({n_feeders} feeders, {hour})"
    return net


# --------------------------------------------------------------------------- MPC model
def random_scaled_fir_model(
    n_copies: int, seed: int = 0, *, M: int = 90, sampling_time_s: float = SAMPLE_S
) -> FIRModel:
    """A random FIR model of ``n_copies`` replicated paper control set-ups.

    Diagonal blocks (one per feeder pair: 11 outputs, 5 inputs, 6 disturbances) are
    :func:`mvmpc.bench.control.random_fir_model`; between pairs the inputs and disturbances act
    through the common busbar with small gains (0-0.007 p.u. per unit pf, 0-0.2 mp.u. per MW or
    Mvar) and the same impulse shapes as in their own pair.

    Parameters
    ----------
    n_copies : int
        Number of replicated control set-ups.
    seed : int, default 0
        Random seed.
    M : int, default 90
        Number of impulse-response coefficients.
    sampling_time_s : float, default :data:`SAMPLE_S`
        Sampling time (s).
    """
    rng = np.random.default_rng(seed)
    blocks = [
        random_fir_model(int(rng.integers(0, 2**31)), M=M, sampling_time_s=sampling_time_s)
        for _ in range(n_copies)
    ]
    ny0, nu0 = blocks[0].g.shape[1:]
    nd0 = blocks[0].gamma.shape[2]
    c = n_copies
    g = np.zeros((M, ny0 * c, nu0 * c))
    gamma = np.zeros((M, ny0 * c, nd0 * c))
    for b, blk in enumerate(blocks):
        # per-channel impulse shape (unit DC gain) of this block's inputs / disturbances
        hu = blk.g.sum(axis=1)
        hu = hu / hu.sum(axis=0, keepdims=True)
        hd = blk.gamma.sum(axis=1)
        hd = hd / hd.sum(axis=0, keepdims=True)
        cu = slice(b * nu0, (b + 1) * nu0)
        cd = slice(b * nd0, (b + 1) * nd0)
        for a in range(c):
            rows = slice(a * ny0, (a + 1) * ny0)
            if a == b:
                g[:, rows, cu] = blk.g
                gamma[:, rows, cd] = blk.gamma
            else:
                g[:, rows, cu] = hu[:, None, :] * rng.uniform(0.0, 0.007, (ny0, nu0))[None]
                gamma[:, rows, cd] = hd[:, None, :] * rng.uniform(0.0, 2e-4, (ny0, nd0))[None]
    return FIRModel(g=g, gamma=gamma, sampling_time_s=float(sampling_time_s))


def _time_mpc(n_copies: int, steps: int, seed: int) -> dict[str, Any]:
    model = random_scaled_fir_model(n_copies, seed)
    ny, nu = model.g.shape[1:]
    nd = model.gamma.shape[2]
    mpc = ImpulseResponseMPC.from_model(
        model, MPCConfig(), v_ref=np.full(ny, 1.03), pf_ref=np.full(nu, 0.9)
    )
    rng = np.random.default_rng(seed + 1)
    times = []
    y = rng.normal(0.0, 0.03, ny)
    d = rng.normal(0.0, 1.0, nd)
    for k in range(steps):
        if k % 20 == 0:  # a new random operating condition now and then, noise every step
            y0 = rng.normal(0.0, 0.03, ny) + rng.choice([-0.08, 0.0, 0.08])
            d = rng.normal(0.0, 1.0, nd)
        y = y0 + rng.normal(0.0, 1e-3, ny)
        t0 = time.perf_counter()
        mpc.step(y, d)
        times.append(time.perf_counter() - t0)
    qp = mpc.qp_problem()
    n_var = int(qp.H.shape[0])
    n_general = int(qp.A.shape[0])
    return {
        "mpc_ny": int(ny),
        "mpc_nu": int(nu),
        "mpc_nd": int(nd),
        "mpc_step_median_s": float(np.median(times)),
        "mpc_step_p95_s": float(np.percentile(times, 95)),
        "mpc_fallbacks": int(mpc.n_fallbacks),
        "qp_variables": n_var,
        "qp_general_rows": n_general,
        "qp_simple_bounds": int(qp.n_simple),
        "qp_rows": int(qp.n_simple) + n_general,
    }


# --------------------------------------------------------------------------- plant
def _plant_run(plant: Plant, t_sim_s: float, nodes: Sequence[str], load: str) -> float:
    plant.schedule([LoadScale(t_s=min(10.0, t_sim_s / 2), load=load, factor=1.5)])
    n = max(1, round(t_sim_s / SAMPLE_S))
    t0 = time.perf_counter()
    for k in range(1, n + 1):
        plant.advance(k * SAMPLE_S)
        plant.measure(nodes)
    return time.perf_counter() - t0


def _warm_up() -> None:
    """Load the plant's numba kernels (JIT or cache) and pandapower's first-call costs once,
    outside every timing (on a copy of the benchmark that no size reuses)."""
    net = replicated_benchmark(2)
    net.name = "bench scale warm-up"
    plant = Plant(net)
    _plant_run(plant, 12.0, ("N18",), "N08")


def _names_per_copy(names: Sequence[str], n_copies: int) -> tuple[str, ...]:
    return tuple(n if c == 0 else _suffix(n, c) for c in range(n_copies) for n in names)


def _fit(x: Sequence[float], y: Sequence[float]) -> float:
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    if lx.size < 2 or np.ptp(lx) == 0:
        return math.nan
    return float(np.polyfit(lx, ly, 1)[0])


def growth_exponents(result: dict[str, Any]) -> dict[str, float]:
    """Log-log slope ``a`` of every metric in :data:`METRICS` against the number of buses.

    Parameters
    ----------
    result : dict
        The result of :func:`bench_scale`.
    """
    rows = result["rows"]
    buses = [r["buses"] for r in rows]
    out = {}
    for key in METRICS:
        pairs = [
            (b, r[key])
            for b, r in zip(buses, rows, strict=True)
            if r.get(key) is not None and np.isfinite(r[key]) and r[key] > 0
        ]
        out[key] = _fit(*zip(*pairs, strict=True)) if len(pairs) >= 2 else math.nan
    return out


def _time_plant(net: Any, t_sim_s: float, nodes: Sequence[str], row: dict[str, Any]) -> Plant:
    """Time building the plant of ``net`` and an open-loop run of ``t_sim_s`` on a copy; the
    figures go into ``row``; the plant built (not advanced) is returned."""
    gc.collect()  # a full collection inside a timed section would cost 0.1-0.2 s
    t0 = time.perf_counter()
    base_plant = Plant(net)
    row["plant_construct_s"] = time.perf_counter() - t0
    plant = copy.deepcopy(base_plant)
    gc.collect()
    wall = _plant_run(plant, t_sim_s, nodes, "N08")
    sim = plant.t_s
    row.update(
        plant_wall_s=wall,
        plant_simulated_s=sim,
        plant_real_time_factor=sim / wall,
        plant_s_per_simulated_s=wall / sim,
    )
    return base_plant


def _time_identification(base_plant: Plant, net: Any, n_copies: int, nodes: Sequence[str],
                         row: dict[str, Any], id_ratio: float | None, M: int,
                         budget_s: float) -> float | None:
    """Time the step identification of every copy's DGs on copies of ``base_plant``, with M
    lowered (or the run skipped) when the cost estimated from the previous size (``id_ratio``:
    identification cost per sample over plant cost per sample) exceeds ``budget_s``; the
    figures go into ``row``; the ratio measured here (or ``id_ratio`` when skipped)."""
    dgs = _names_per_copy(ID_DGS, n_copies)
    n_exp = len(dgs) + 1  # one step per input + the free response
    est = None
    if id_ratio is not None:
        # one experiment-sample costs about id_ratio x the plant's wall per 2 simulated s
        per = id_ratio * row["plant_s_per_simulated_s"] * SAMPLE_S
        est = per * n_exp * (M + 16)
        while M > ID_MIN_M and est > budget_s:
            M = max(ID_MIN_M, M // 2)
            est = per * n_exp * (M + 16)
    row["identification_estimate_s"] = est
    if est is not None and est > ID_SKIP_FACTOR * budget_s:
        row.update(
            identification_s=None,
            identification_M=None,
            identification_outputs=len(nodes),
            identification_inputs=len(dgs),
            identification_experiments=n_exp,
            identification_s_per_experiment_sample=None,
            identification_skipped=(
                f"estimated {est:.0f} s even at M = {M} (budget "
                f"{budget_s:.0f} s)"
            ),
        )
        return id_ratio
    ratings = {dg: float(net.sgen.sn_mva[net.sgen.name == dg].iloc[0]) for dg in dgs}
    cfg = IdentificationConfig(
        output_buses=nodes,
        manipulated_dgs=dgs,
        disturbance_dgs=(),
        dg_rating_mva=ratings,
        M=M,
    )
    gc.collect()
    t0 = time.perf_counter()
    ident = identify_step(functools.partial(copy.deepcopy, base_plant), cfg)
    t_id = time.perf_counter() - t0
    samples = n_exp * cfg.step_record_length
    row.update(
        identification_s=t_id,
        identification_M=M,
        identification_outputs=len(nodes),
        identification_inputs=len(dgs),
        identification_experiments=n_exp,
        identification_s_per_experiment_sample=t_id / samples,
        identification_finite=bool(np.all(np.isfinite(ident.model.g))),
        identification_skipped=None,
    )
    return (t_id / samples) / (row["plant_s_per_simulated_s"] * SAMPLE_S)


def bench_scale(
    sizes: Sequence[int] = (2, 8, 32, 80),
    *,
    t_sim_s: float = 100.0,
    mpc_steps: int = 200,
    hour: str = "7am",
    identification_M: int = 90,
    identification_budget_s: float = ID_BUDGET_S,
    seed: int = 0,
) -> dict[str, Any]:
    """Plant, identification and MPC cost against network size.

    Parameters
    ----------
    sizes : sequence of int
        Numbers of feeders (even, >= 2) of :func:`replicated_benchmark`.
    t_sim_s : float, default 100
        Simulated time of the timed open-loop plant run (2-s samples, a +50 % step of load N08
        and its copies' first, N08, at ``min(10, t_sim_s / 2)`` s).
    mpc_steps : int, default 200
        MPC steps timed per size (median reported).
    hour : str
        Operating point.
    identification_M : int, default 90
        Impulse-response length M of the identification experiments. It is lowered for a size
        when the time estimated from the previous size (identification cost grows about like
        ``experiments x plant cost``) exceeds ``identification_budget_s``; the M used is
        reported per size (``identification_M``).
    identification_budget_s : float, default 60
    seed : int
        Randomness of the MPC model and measurements.

    Returns
    -------
    dict
        ``rows``: one dict per size with ``n_feeders``, ``buses``, ``dgs``, ``loads``, ``lines``,
        ``plant_construct_s``, ``plant_wall_s``, ``plant_simulated_s``,
        ``plant_real_time_factor``, ``plant_s_per_simulated_s``, ``identification_s``,
        ``identification_M``, ``identification_outputs``, ``identification_inputs``,
        ``identification_experiments``, ``identification_s_per_experiment_sample``,
        ``mpc_ny``, ``mpc_nu``, ``mpc_nd``, ``mpc_step_median_s``, ``mpc_step_p95_s``,
        ``mpc_fallbacks``, ``qp_variables``, ``qp_simple_bounds``, ``qp_general_rows``,
        ``qp_rows`` (simple bounds + general rows);
        ``exponents``: :func:`growth_exponents`; ``settings``.
    """
    sizes = [int(s) for s in sizes]
    if not sizes:
        raise ValueError("sizes must not be empty")
    if t_sim_s < SAMPLE_S:
        raise ValueError(f"t_sim_s must be >= {SAMPLE_S}, got {t_sim_s}")
    if mpc_steps < 1:
        raise ValueError(f"mpc_steps must be >= 1, got {mpc_steps}")
    _warm_up()
    rows: list[dict[str, Any]] = []
    id_ratio: float | None = None  # identification cost per sample / plant cost per sample
    for n_feeders in sorted(sizes):
        n_copies = n_feeders // 2
        net = replicated_benchmark(n_feeders, hour)
        nodes = _names_per_copy(ID_OUTPUTS, n_copies)
        row: dict[str, Any] = {
            "n_feeders": n_feeders,
            "buses": len(net.bus),
            "dgs": len(net.sgen),
            "loads": len(net.load),
            "lines": len(net.line),
        }
        base_plant = _time_plant(net, t_sim_s, nodes, row)
        id_ratio = _time_identification(base_plant, net, n_copies, nodes, row, id_ratio,
                                        int(identification_M), identification_budget_s)
        row.update(_time_mpc(n_copies, int(mpc_steps), seed))
        rows.append(row)
    result: dict[str, Any] = {
        "rows": rows,
        "settings": {
            "sizes": sorted(sizes),
            "t_sim_s": float(t_sim_s),
            "mpc_steps": int(mpc_steps),
            "hour": hour,
            "identification_M": int(identification_M),
            "identification_budget_s": float(identification_budget_s),
            "seed": seed,
            "sample_s": SAMPLE_S,
        },
    }
    result["exponents"] = growth_exponents(result)
    return result


# --------------------------------------------------------------------------- output
def _fmt(v: float) -> str:
    if v == 0 or not np.isfinite(v):
        return f"{v:g}"
    a = abs(v)
    if a >= 100:
        return f"{v:,.0f}"
    if a >= 1:
        return f"{v:.2f}"
    if a >= 1e-3:
        return f"{v * 1e3:.2f} ms"
    return f"{v * 1e6:.1f} µs"


def format_bench_scale(result: dict[str, Any]) -> str:
    """Markdown table (one row per size) and one "grows like n^a" line per metric.

    Parameters
    ----------
    result : dict
        The result of :func:`bench_scale`.
    """
    rows = result["rows"]
    head = [
        "feeders",
        "buses",
        "DGs",
        "loads",
        "plant build",
        "plant RTF",
        "identification (M)",
        "MPC ny/nu/nd",
        "MPC step (median)",
        "QP vars",
        "QP rows",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for r in rows:
        cells = [
            str(r["n_feeders"]),
            str(r["buses"]),
            str(r["dgs"]),
            str(r["loads"]),
            _fmt(r["plant_construct_s"]) + (" s" if r["plant_construct_s"] >= 1 else ""),
            f"{r['plant_real_time_factor']:,.0f}",
            (
                f"{r['identification_s']:.2f} s ({r['identification_M']})"
                if r["identification_s"] is not None
                else "skipped"
            ),
            f"{r['mpc_ny']}/{r['mpc_nu']}/{r['mpc_nd']}",
            _fmt(r["mpc_step_median_s"]),
            str(r["qp_variables"]),
            str(r["qp_rows"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    exps = result.get("exponents") or growth_exponents(result)
    for key, (label, _unit) in METRICS.items():
        a = exps.get(key, math.nan)
        txt = f"n^{a:.2f}" if np.isfinite(a) else "n/a (fewer than two sizes)"
        lines.append(f"- {label} grows like {txt} (n = buses)")
    for r in rows:
        if r.get("identification_skipped"):
            lines.append(
                f"- identification skipped at {r['n_feeders']} feeders: "
                f"{r['identification_skipped']}"
            )
    ms = sorted({r["identification_M"] for r in rows if r["identification_M"] is not None})
    if len(ms) > 1:
        lines.append(
            f"- identification M was capped at larger sizes (M = {ms}); its exponent mixes "
            "sizes and M — the per-experiment-sample figure is comparable"
        )
    return "\n".join(lines) + "\n"


def plot_bench_scale(result: dict[str, Any], path: str | Path) -> Path:
    """Log-log plot of the time metrics (s) and QP size against the number of buses.

    Parameters
    ----------
    result : dict
        The result of :func:`bench_scale`.
    path : str or Path
        The PNG file.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = result["rows"]
    buses = np.array([r["buses"] for r in rows], float)
    exps = result.get("exponents") or growth_exponents(result)
    fig = Figure(figsize=(10, 4.2))
    FigureCanvasAgg(fig)
    ax_t, ax_q = fig.subplots(1, 2)
    for key in (
        "plant_construct_s",
        "plant_s_per_simulated_s",
        "identification_s",
        "mpc_step_median_s",
    ):
        y = np.array([r[key] for r in rows], float)
        a = exps.get(key, math.nan)
        ax_t.loglog(buses, y, "o-", label=f"{METRICS[key][0]} (n^{a:.2f})")
    ax_t.set_xlabel("buses")
    ax_t.set_ylabel("time (s)")
    ax_t.set_title("cost against network size")
    ax_t.grid(True, which="both", alpha=0.3)
    for key in ("qp_variables", "qp_rows"):
        y = np.array([r[key] for r in rows], float)
        a = exps.get(key, math.nan)
        ax_q.loglog(buses, y, "s-", label=f"{METRICS[key][0]} (n^{a:.2f})")
    ax_q.set_xlabel("buses")
    ax_q.set_ylabel("count")
    ax_q.set_title("MPC QP size")
    ax_q.grid(True, which="both", alpha=0.3)
    ax_q.legend(fontsize=7)
    from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter

    for ax in (ax_t, ax_q):
        # label the measured sizes only: the default minor labels of a short log axis overlap
        ax.xaxis.set_major_locator(FixedLocator(buses))
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
    lo, hi = ax_t.get_ylim()
    ax_t.set_ylim(lo, hi * 1e3)  # headroom for the legend above the curves
    ax_t.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    return out
