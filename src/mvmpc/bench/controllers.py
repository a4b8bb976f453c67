"""One step of the compared controllers on the benchmark, side by side (``mvmpc bench control``).

Each controller runs the same closed loop: Experiment 1 at 7am (Table 1, 800 s, 401 control
steps) on the quasi-static plant (cheap; the controllers see the same kind of measurements as on
the RMS plant), built by the strategy registry exactly as ``mvmpc compare`` builds it. The loop
records each step's wall time (:func:`mvmpc.scenarios.closed_loop.run_controller`,
``step_time_s``) in the second of two identical runs, each with a fresh controller (the
process's first use of a code path loads compiled kernels from numba's cache: a one-off cost of
the process, not of a step). Reported per controller: the median and the 95th percentile, the
mean (which also carries the occasional slow steps: a re-linearisation, a larger QP, a garbage
collection), the model refresh amortised (a controller that reports the wall time of its
refreshes, ``refresh_wall_s``: the median step plus that time spread over every step), and the
median as a ratio to the paper's MPC measured in the same process. Nothing here asserts on time.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mvmpc.network import benchmark_net, control_setup
from mvmpc.scenarios.closed_loop import ClosedLoopSpec, run_controller
from mvmpc.scenarios.experiments import experiment1_events
from mvmpc.studies.strategies import (
    REGISTRY,
    STUDY_PLANT,
    CompareRun,
    OLTCInfo,
    StudyInputs,
    build_context,
)

__all__ = ["BASELINE", "CONTROLLERS", "bench_controllers"]

#: The controllers timed, in order; the first is the baseline of the ratios.
CONTROLLERS: tuple[str, ...] = ("mpc_paper", "mpc", "ofo")
BASELINE = "mpc_paper"



def _inputs(names: tuple[str, ...], setup: Any) -> StudyInputs:
    from mvmpc.control.opf import opf_references
    from mvmpc.identification.run import identify_benchmark

    need_pf = any(REGISTRY[n].needs.pf_model for n in names)
    model = identify_benchmark("7am", method="step", setup=setup, validate=False).model \
        if need_pf else None
    refs = {"7am": opf_references(benchmark_net("7am"), setup)} if need_pf else {}
    return StudyInputs(model=model, references=refs)


def bench_controllers(names: tuple[str, ...] = CONTROLLERS,
                      duration_s: float = 800.0) -> dict[str, Any]:
    """Time one step of each controller in the same closed loop (module docstring).

    Parameters
    ----------
    names : tuple of str, default :data:`CONTROLLERS`
        The controllers timed.
    duration_s : float, default 800.0
        Length of the closed-loop run (s).

    Returns
    -------
    dict
        Per name: ``step_median_us``, ``step_p95_us``, ``step_mean_us``, ``steps``,
        ``refreshes`` (mvmpc's MPC and OFO: re-linearisations), ``refresh_share_us`` (the
        refreshes' wall time over the steps, for a controller that reports it) and
        ``step_amortised_us`` (median plus that share), ``ratio_to_baseline`` (median step over
        the baseline's median, when the baseline ran); plus ``baseline``.
    """
    setup = control_setup()
    net = benchmark_net("7am")
    run = CompareRun("exp1_7am", 1, "7am", duration_s,
                     tuple(e for e in experiment1_events() if e.t_s < duration_s))
    inputs = _inputs(tuple(names), setup)
    out: dict[str, Any] = {"baseline": BASELINE if BASELINE in names else None}
    for name in names:
        entry = REGISTRY[name]
        ctx = build_context(entry, run=run, setup=setup, net=net,
                            local_dgs=tuple(setup.manipulated_dgs), inputs=inputs,
                            oltc=OLTCInfo(), plant_kind="quasi_static")
        spec = ClosedLoopSpec(name=f"bench_{name}", hour="7am", duration_s=duration_s,
                              events=run.events, plant_kind="quasi_static", plant=STUDY_PLANT)
        # the same run once untimed first, with a fresh copy of the controller: the first use
        # of each code path in a process pays one-off costs (numba loading compiled kernels
        # from its cache, first allocations: up to ~90 ms on single steps), not step costs
        run_controller(spec, entry.factory(ctx), setup, references=inputs.references.get("7am"))
        ctl = entry.factory(ctx)
        res = run_controller(spec, ctl, setup, references=inputs.references.get("7am"))
        st = res.frame["step_time_s"].dropna().to_numpy(dtype=float) * 1e6
        counters = getattr(ctl, "counters", None)
        extra = getattr(counters, "extra", {}) or {}
        refresh_s = getattr(ctl, "refresh_wall_s", None)
        share = None if refresh_s is None else float(refresh_s) * 1e6 / max(st.size, 1)
        out[name] = {"step_median_us": float(np.median(st)),
                     "refresh_share_us": share,
                     "step_amortised_us": None if share is None else float(np.median(st)) + share,
                     "step_p95_us": float(np.percentile(st, 95)),
                     "step_mean_us": float(np.mean(st)), "steps": int(st.size),
                     "refreshes": int(extra.get("refreshes", 0)) or None,
                     "status": res.status}
    base = out.get(BASELINE)
    for name in names:
        out[name]["ratio_to_baseline"] = (out[name]["step_median_us"] / base["step_median_us"]
                                          if base else None)
    return out


def format_table(res: dict[str, Any]) -> str:
    """A markdown table of :func:`bench_controllers`' result."""
    lines = ["| controller | median step (µs) | p95 (µs) | mean (µs) | re-linearisations | "
             "median + refreshes spread (µs) | median / paper MPC |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for name, r in res.items():
        if not isinstance(r, dict):
            continue
        ratio = r["ratio_to_baseline"]
        am = r.get("step_amortised_us")
        lines.append(f"| {name} | {r['step_median_us']:.0f} | {r['step_p95_us']:.0f} | "
                     f"{r['step_mean_us']:.0f} | {r['refreshes'] or '–'} | "
                     f"{'–' if am is None else f'{am:.0f}'} | "
                     f"{'–' if ratio is None else f'{ratio:.2f}'} |")
    return "\n".join(lines)
