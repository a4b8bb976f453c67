"""Speed of the 24-hour closed loop (``mvmpc bench day``) against named baselines, same process.

What is timed (all on the same day profile, :func:`mvmpc.scenarios.day_profile.build_day_profile`
with seed 0, 43,200 control steps for 24 h at T = 2 s):

1. **plant alone** (the baseline): the :class:`~mvmpc.plant.quasi_static.QuasiStaticPlant` built
   as :func:`~mvmpc.scenarios.closed_loop.run_controller` builds it, driven by the profile
   (:class:`~mvmpc.studies.day.ProfileDrive`) and measured at the 32 MV buses every 2 s, no
   controller, no recording: the least any closed loop on this plant can cost.
2. **closed loop** per strategy: :func:`mvmpc.studies.day.run_day` (plant, drive, controller,
   reference updates, losses, recording every 2 s, frame built at the end, KPIs excluded), its
   ``ClosedLoopResult.wall_s``; reported in seconds, steps per second and as the ratio to (1).
   The target (issue 13) is 10 s for the 43,200 steps of an MPC strategy; a shorter run is held to
   its share of it.
3. **RMS plant, extrapolated**: the RMS :class:`~mvmpc.plant.Plant` (h = 0.02 s) driven by the
   same profile for a slice (10 minutes by default, from t = 0), open loop like (1), its wall time
   scaled to the whole duration: what the same day would cost without the quasi-static reduction.

Not timed: the identification of the models and the OPFs (``prepare_s``, reported), and a short
warm-up run that loads the numba kernels. Nothing here asserts a time.
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Callable, Sequence
from typing import Any

from mvmpc.network import control_setup
from mvmpc.plant import Plant
from mvmpc.plant.quasi_static import QuasiStaticPlant
from mvmpc.scenarios.closed_loop import ClosedLoopSpec
from mvmpc.scenarios.day_profile import DayProfileConfig, build_day_profile
from mvmpc.scenarios.provenance import package_versions
from mvmpc.signals import Setpoints
from mvmpc.studies.day import RECORDED_BUSES, ProfileDrive, prepare_day, run_day

__all__ = ["BENCH_DAY_STRATEGIES", "bench_day", "format_bench_day"]

BENCH_DAY_STRATEGIES: tuple[str, ...] = ("no_control", "mpc_paper", "mpc_q_best", "mpc_scheduled",
                                         "ofo", "mpc")
"""Strategies timed by default: the loop without controller work, the paper's MPC and its
variants, OFO, and mvmpc's own MPC (the default of ``mvmpc day``)."""

TARGET_S = 10.0
"""Issue 13's target for 24 h (43,200 steps) of an MPC strategy in closed loop (s)."""


def _plant_like_run_controller(kind: str, net: Any, setup: Any) -> Any:
    """The plant as :func:`run_controller` builds it (manipulated DGs in pf mode at unity)."""
    spec = ClosedLoopSpec(name="bench", hour="7am", duration_s=1.0, net=net)
    manip = list(setup.manipulated_dgs)
    cls = QuasiStaticPlant if kind == "quasi_static" else Plant
    plant = cls(net, spec.plant, initial_pf=dict.fromkeys(manip, 1.0))
    plant.apply(Setpoints(pf_ref={d: 1.0 for d in plant.dg_names if d not in manip}))
    return plant


def _drive_open_loop(plant: Any, drive: ProfileDrive, duration_s: float, dt_s: float) -> float:
    """Drive, measure, advance every ``dt_s`` up to ``duration_s``; wall time (s)."""
    n = math.floor(duration_s / dt_s + 1e-9)
    buses = list(RECORDED_BUSES)
    w0 = time.perf_counter()
    for k in range(n + 1):
        t = k * dt_s
        drive(plant, t)
        plant.measure(buses)
        if k < n:
            plant.advance(t + dt_s)
    return time.perf_counter() - w0


def bench_day(
    hours: float = 24.0,
    strategies: Sequence[str] = BENCH_DAY_STRATEGIES,
    *,
    seed: int = 0,
    rms_slice_s: float | None = 600.0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Time the day closed loop; see the module docstring.

    Parameters
    ----------
    hours : float
        Length of the day (h, from midnight).
    strategies : sequence of str
        Strategies to time (names of :data:`mvmpc.studies.compare.STRATEGIES`).
    seed : int
        Profile seed.
    rms_slice_s : float or None
        Length of the RMS slice (s); None skips the RMS baseline.
    progress : callable, optional
        Called with a label before each stage.

    Returns
    -------
    dict
        ``n_steps``, ``duration_s``, ``prepare_s``, ``plant_alone_s``, ``strategies`` (per name
        ``wall_s``, ``steps_per_s``, ``ratio_to_plant_alone``, ``under_target``, ``status``),
        ``rms`` (``slice_s``, ``wall_s``, ``extrapolated_s``, ``ratio_to_plant_alone``),
        ``target_s``, ``platform``, ``versions``.
    """
    note = progress or (lambda _label: None)
    setup = control_setup()
    note("profile and preparation (models, OPFs)")
    profile = build_day_profile(DayProfileConfig(seed=seed, hours=hours))
    ctx = prepare_day(profile, strategies, setup=setup)
    dt = profile.dt_s
    n_steps = math.floor(profile.duration_s / dt + 1e-9) + 1

    note("warm-up (numba kernels)")
    warm = build_day_profile(DayProfileConfig(seed=seed, hours=0.05))
    wctx = prepare_day(warm, ["no_control"], setup=setup)
    run_day("no_control", wctx)
    _drive_open_loop(_plant_like_run_controller("rms", wctx.net, setup),
                     ProfileDrive(warm, wctx.net), 4.0, dt)

    note("plant alone")
    drive = ProfileDrive(profile, ctx.net)
    plant = _plant_like_run_controller("quasi_static", ctx.net, setup)
    plant_s = _drive_open_loop(plant, drive, profile.duration_s, dt)

    out_s: dict[str, Any] = {}
    for name in strategies:
        note(f"closed loop {name}")
        res = run_day(name, ctx)
        w = res.result.wall_s
        out_s[name] = {
            "wall_s": w, "steps_per_s": n_steps / w, "ratio_to_plant_alone": w / plant_s,
            "under_target": bool(w < TARGET_S * hours / 24.0), "status": res.kpis["status"],
            "fallbacks": res.kpis.get("fallbacks"),
        }

    rms = None
    if rms_slice_s is not None:
        slice_s = min(float(rms_slice_s), profile.duration_s)
        note(f"RMS plant, {slice_s:g} s slice")
        rplant = _plant_like_run_controller("rms", ctx.net, setup)
        w = _drive_open_loop(rplant, drive, slice_s, dt)
        ext = w * profile.duration_s / slice_s
        rms = {"slice_s": slice_s, "wall_s": w, "extrapolated_s": ext,
               "ratio_to_plant_alone": ext / plant_s}
    return {
        "hours": hours, "duration_s": profile.duration_s, "n_steps": n_steps, "seed": seed,
        "prepare_s": ctx.prepare_s, "plant_alone_s": plant_s,
        "plant_alone_steps_per_s": n_steps / plant_s, "strategies": out_s, "rms": rms,
        "target_s": TARGET_S * hours / 24.0,
        "platform": {"machine": platform.machine(), "python": platform.python_version(),
                     "processor": platform.processor()},
        "versions": package_versions(),
    }


def format_bench_day(result: dict[str, Any]) -> str:
    """A short text table of :func:`bench_day`'s result.

    Parameters
    ----------
    result : dict
        The result of :func:`bench_day`.
    """
    n, h = result["n_steps"], result["hours"]
    lines = [
        f"Day closed loop: {h:g} h, {n:,} control steps of 2 s on the quasi-static plant "
        f"(preparation: identification + OPFs {result['prepare_s']:.1f} s, not timed)",
        f"  {'run':<32s} {'wall (s)':>9s} {'steps/s':>9s} {'ratio':>7s}",
        f"  {'plant alone (baseline)':<32s} {result['plant_alone_s']:9.2f} "
        f"{result['plant_alone_steps_per_s']:9.0f} {1.0:7.2f}",
    ]
    for name, r in result["strategies"].items():
        flag = "" if r["status"] == "ok" else f"  [{r['status']}]"
        lines.append(f"  {'closed loop ' + name:<32s} {r['wall_s']:9.2f} {r['steps_per_s']:9.0f} "
                     f"{r['ratio_to_plant_alone']:7.2f}{flag}")
    rms = result.get("rms")
    if rms:
        lines.append(f"  {'RMS plant alone, extrapolated':<32s} {rms['extrapolated_s']:9.1f} "
                     f"{n / rms['extrapolated_s']:9.0f} {rms['ratio_to_plant_alone']:7.1f}"
                     f"  (from a {rms['slice_s']:g}-s slice: {rms['wall_s']:.1f} s)")
    mpcs = {k: v for k, v in result["strategies"].items() if k.startswith("mpc")}
    if mpcs:
        worst = max(v["wall_s"] for v in mpcs.values())
        ok = "met" if worst < result["target_s"] else "NOT met"
        lines.append(f"  target: MPC strategies under {result['target_s']:.0f} s -> {ok} "
                     f"(slowest {worst:.1f} s)")
    return "\n".join(lines)
