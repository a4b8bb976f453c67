"""Sweep throughput: scenarios per minute in this process (no Dask) and on 1 and 2 local Dask
workers, on the same small sweep.

:func:`bench_sweep` runs :func:`bench_spec` (quasi-static plant, 7am, one random DG step per
sample, a local law and the exact-penalty MPC) once per mode, each into its own folder with
``force=True``; the model is identified once (in the serial run, the baseline, which runs first)
and copied into the other folders, so no mode pays for identification. Per mode it reports:

* ``warmup_s``: the workers' start-up before the first task (imports, benchmark nets, numba
  kernels loaded from their cache; :func:`~mvmpc.studies.sweep.warm_worker`);
* ``run_s``: from the first task handed out to the last result (the steady-state throughput);
* ``total_s``: the whole :func:`~mvmpc.studies.sweep.sweep` call (spec, OPF references, cluster
  start, run, writing the folder and ``report.html``);
* scenarios per minute over both, and the ratio of each mode's ``run_s`` throughput to the
  1-worker Dask run's (the named baseline, measured in the same process);
* whether the deterministic columns of ``kpis.parquet`` are identical across the modes.

Nothing here asserts a time.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from mvmpc.studies.sweep import KPIS_FILE, VOLATILE_COLUMNS, sweep
from mvmpc.studies.sweep_spec import MODEL_KINDS, SweepSpec, sweep_spec_from_mapping

__all__ = ["bench_spec", "bench_sweep", "format_bench_sweep"]


def bench_spec(n_samples: int = 12, duration_s: float = 300.0,
               strategies: Sequence[str] = ("qu_eu", "mpc_exact")) -> SweepSpec:
    """The benchmark's sweep: ``n_samples`` × 7am × ``strategies``, quasi-static plant.

    Parameters
    ----------
    n_samples : int, default 12
        Number of samples.
    duration_s : float, default 300.0
        Length of each run (s).
    strategies : sequence of str
        The strategies.
    """
    return sweep_spec_from_mapping({
        "name": "bench", "seed": 2024, "n_samples": n_samples, "duration_s": duration_s,
        "operating_points": ["7am"], "strategies": list(strategies), "plant": "quasi_static",
        "disturbances": [{"kind": "dg_step", "dg": ["DG5", "DG8"],
                          "final_mw": {"uniform": [1.0, 3.5]},
                          "t_s": {"uniform": [10.0, duration_s / 2]}}],
    }, label="<bench sweep>")


def _mode(label: str, res: Any, wall: float) -> dict[str, Any]:
    n = res.submitted
    run = res.timings.get("run_s", math.nan)
    return {
        "mode": label, "scenarios": n, "ok": res.counts["ok"],
        "n_workers": res.scheduler.get("n_workers"),
        "setup_s": res.timings.get("setup_s"), "cluster_start_s": res.timings.get(
            "cluster_start_s", 0.0), "warmup_s": res.timings.get("worker_warmup_s", 0.0),
        "first_result_s": res.timings.get("first_result_s"),
        "run_s": run, "total_s": wall,
        "per_min_run": 60.0 * n / run if run > 0 else math.nan,
        "per_min_total": 60.0 * n / wall if wall > 0 else math.nan,
    }


def bench_sweep(*, n_samples: int = 12, duration_s: float = 300.0,
                workers: Sequence[int] = (1, 2), serial: bool = True,
                strategies: Sequence[str] = ("qu_eu", "mpc_exact"),
                folder: str | Path | None = None) -> dict[str, Any]:
    """Throughput of the same sweep serially and on local Dask clusters of ``workers`` workers.

    Parameters
    ----------
    n_samples : int, default 12
        Number of samples.
    duration_s : float, default 300.0
        Length of each run (s).
    workers : sequence of int, default (1, 2)
        Sizes of the local Dask clusters.
    serial : bool, default True
        Also run serially.
    strategies : sequence of str
        The strategies.
    folder : str or Path, optional
        Output folder; default a temporary one.

    Returns
    -------
    dict
        ``spec`` (name, scenarios, duration), ``modes`` (one dict per mode, see the module
        docstring), ``ratio_vs_1_worker`` (mode -> run throughput / the 1-worker run's),
        ``identical_kpis`` (deterministic columns equal across modes), ``cpu_count``.
    """
    import os

    spec = bench_spec(n_samples, duration_s, strategies)
    tmp = tempfile.mkdtemp(prefix="mvmpc-bench-sweep-") if folder is None else None
    base = Path(folder) if folder is not None else Path(tmp)  # type: ignore[arg-type]
    modes: list[dict[str, Any]] = []
    tables: dict[str, pd.DataFrame] = {}
    model_src: Path | None = None

    def prepare(d: Path) -> None:
        shutil.rmtree(d / "runs", ignore_errors=True)  # a reused folder: nothing to skip
        d.mkdir(parents=True, exist_ok=True)
        if model_src is not None:
            for name in MODEL_KINDS.values():
                if (model_src / name).is_file():
                    shutil.copy2(model_src / name, d / name)

    try:
        plan: list[tuple[str, str, dict[str, Any]]] = []
        if serial:
            plan.append(("serial (no Dask)", "serial", {"serial": True}))
        plan += [(f"Dask, {n} worker{'s' if n > 1 else ''}", f"dask{n}", {"n_workers": n})
                 for n in workers]
        for label, sub, kw in plan:
            # a fresh folder per mode (nothing to skip), the model of the first mode copied in
            d = base / sub
            prepare(d)
            t0 = time.perf_counter()
            res = sweep(spec, d, force=False, report=True, **kw)
            wall = time.perf_counter() - t0
            modes.append(_mode(label, res, wall))
            tables[label] = pd.read_parquet(d / KPIS_FILE).drop(columns=list(VOLATILE_COLUMNS))
            if model_src is None:
                model_src = d
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    ref = next((m for m in modes if m["mode"] == "Dask, 1 worker"), None)
    ratios = {m["mode"]: (m["per_min_run"] / ref["per_min_run"] if ref else math.nan)
              for m in modes}
    frames = list(tables.values())
    identical = all(f.equals(frames[0]) for f in frames[1:]) if frames else False
    return {
        "spec": {"name": spec.name, "scenarios": spec.n_samples * len(spec.strategies),
                 "duration_s": spec.duration_s, "plant": spec.plant,
                 "strategies": list(spec.strategies)},
        "modes": modes, "ratio_vs_1_worker": ratios, "identical_kpis": identical,
        "cpu_count": os.cpu_count(),
    }


def _f(x: Any, spec: str) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x,
                                                                                         spec)


def format_bench_sweep(result: dict[str, Any]) -> str:
    """A markdown table of :func:`bench_sweep`'s result.

    Parameters
    ----------
    result : dict
        The result of :func:`bench_sweep`.
    """
    sp = result["spec"]
    lines = [
        f"## Sweep throughput: {sp['scenarios']} scenarios ({', '.join(sp['strategies'])}; "
        f"{sp['duration_s']:g} s each, {sp['plant']} plant), {result['cpu_count']} cores",
        "",
        "| mode | run (s) | scenarios/min (run) | ratio to 1 worker | whole call (s) | "
        "scenarios/min (whole call) | cluster start (s) | worker start-up (s) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m in result["modes"]:
        lines.append(
            f"| {m['mode']} | {_f(m['run_s'], '.2f')} | {_f(m['per_min_run'], '.0f')} | "
            f"{_f(result['ratio_vs_1_worker'].get(m['mode']), '.2f')} | "
            f"{_f(m['total_s'], '.2f')} | {_f(m['per_min_total'], '.0f')} | "
            f"{_f(m['cluster_start_s'], '.2f')} | {_f(m['warmup_s'], '.2f')} |")
    lines += ["", "run = first task handed out to last result (after the workers' start-up); "
                  "whole call = spec, OPF references, cluster and worker start-up, run, folder "
                  "and report.html. "
                  f"Deterministic KPI columns identical across modes: "
                  f"{'yes' if result['identical_kpis'] else 'NO'}."]
    return "\n".join(lines)
