"""``--workers``: a comparison and a reproduction serially and on local worker processes.

:func:`bench_parallel` runs ``mvmpc compare`` (every default strategy × Experiment 1 at the four
hours and Experiment 2) and ``mvmpc reproduce`` (the full plan) once per number of workers, in
this process, one after the other, each into its own folder, with the same 7am model (identified
once before the first run, not timed) and without the PNG figures (the same serial cost in every
mode). Per run it reports:

* ``total_s``: the whole call (OPF references, the jobs, the tables and reports);
* ``jobs_s``: the closed-loop jobs only (from the end of the set-up to the start of the reports,
  from the study's own progress labels), the part the workers share;
* the ratio of each to the serial run's (the named baseline, measured in the same process);
* whether the deterministic results are identical to the serial run's (``compare.csv`` without
  its wall-clock columns; ``summary.json``'s KPIs without the wall times).

``quick``: the 200-s comparison runs at 7am and a four-run reproduction (7am and 1pm, both
controllers, 300 s). Nothing here asserts a time.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from mvmpc.identification.run import identify_benchmark
from mvmpc.network import control_setup
from mvmpc.studies.compare import compare
from mvmpc.studies.reproduce import ReproductionPlan, reproduce

__all__ = ["bench_parallel", "format_bench_parallel"]

#: compare.csv columns that hold wall-clock times (the only ones allowed to differ).
WALL_COLUMNS = ("wall_s", "step_time_median_us")
#: KPI keys of summary.json that hold wall-clock times.
WALL_KEYS = ("wall_s", "qp_time_median_s", "qp_time_max_s")
_SETUP_PREFIXES = ("identification", "OPF references", "Q-mode")


class _Clock:
    """Times of a study's progress labels: the jobs run between the last set-up label and
    ``report``."""

    def __init__(self, say: Callable[[str], None] | None) -> None:
        self.t0 = time.perf_counter()
        self.setup_end = self.t0
        self.report = math.nan
        self.say = say

    def __call__(self, label: str) -> None:
        t = time.perf_counter()
        if label.startswith(_SETUP_PREFIXES):
            self.setup_end = t
        elif label == "report" and math.isnan(self.report):
            self.report = t
        if self.say is not None:
            self.say(label)

    def done(self) -> dict[str, float]:
        t = time.perf_counter()
        return {"total_s": t - self.t0, "jobs_s": self.report - self.setup_end}


def _strip(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in WALL_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _ratios(modes: list[dict[str, Any]]) -> None:
    base = modes[0]
    for m in modes:
        for k in ("total_s", "jobs_s"):
            m[f"speedup_{k}"] = base[k] / m[k] if m[k] > 0 else math.nan


def bench_parallel(*, workers: Sequence[int] = (1, 2), quick: bool = False,
                   studies: Sequence[str] = ("compare", "reproduce"),
                   folder: str | Path | None = None,
                   progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Wall times of ``compare`` and ``reproduce`` with each number of ``workers``.

    Parameters
    ----------
    workers : sequence of int, default (1, 2)
        Numbers of worker processes compared (the first is the baseline).
    quick : bool, default False
        Quick runs.
    studies : sequence of str
        Studies timed, of ``"compare"`` and ``"reproduce"``.
    folder : str or Path, optional
        Output folder; default a temporary one.
    progress : callable, optional
        Called with a progress message.

    Returns
    -------
    dict
        ``cpu_count``, ``quick``, ``workers``, and per study (``compare``, ``reproduce``) a list
        of modes: ``workers``, ``jobs``, ``total_s``, ``jobs_s``, ``speedup_total_s`` and
        ``speedup_jobs_s`` (the first mode's time over this one's; the first is the baseline),
        ``identical`` (deterministic results equal to the first mode's).
    """
    say = progress or (lambda _label: None)
    workers = list(workers)
    tmp = None
    if folder is None:
        tmp = tempfile.TemporaryDirectory(prefix="mvmpc-bench-parallel-")
        folder = tmp.name
    root = Path(folder)
    say("identification at 7am (not timed)")
    model = identify_benchmark("7am", method="step", setup=control_setup(),
                               validate=False).model
    model_path = root / "model_7am.npz"
    model.save(model_path)
    out: dict[str, Any] = {"cpu_count": os.cpu_count(), "quick": quick, "workers": workers}
    try:
        if "compare" in studies:
            modes, ref = [], None
            for w in workers:
                clock = _Clock(lambda lab, w=w: say(f"compare, {w} worker(s): {lab}"))
                res = compare(root / f"compare_w{w}", model=model, quick=quick, figures=False,
                              workers=w, progress=clock)
                t = pd.DataFrame(res["rows"]).drop(columns=list(WALL_COLUMNS))
                ref = t if ref is None else ref
                modes.append({"workers": w, "jobs": len(t), **clock.done(),
                              "identical": t.equals(ref)})
            _ratios(modes)
            out["compare"] = modes
        if "reproduce" in studies:
            plan = (ReproductionPlan(hours=("7am", "1pm"), experiment1_duration_s=300.0,
                                     experiment2=False) if quick else ReproductionPlan())
            modes, ref_runs = [], None
            for w in workers:
                clock = _Clock(lambda lab, w=w: say(f"reproduce, {w} worker(s): {lab}"))
                s = reproduce(root / f"reproduce_w{w}", plan=plan, model_path=model_path,
                              figures=False, workers=w, progress=clock)
                runs = _strip(s["runs"])
                ref_runs = runs if ref_runs is None else ref_runs
                modes.append({"workers": w, "jobs": len(runs), **clock.done(),
                              "identical": runs == ref_runs})
            _ratios(modes)
            out["reproduce"] = modes
    finally:
        if tmp is not None:
            tmp.cleanup()
    return out


def format_bench_parallel(result: dict[str, Any]) -> str:
    """The result as a small table per study.

    Parameters
    ----------
    result : dict
        The result of :func:`bench_parallel`.
    """
    lines = [f"Local worker processes (--workers), {result['cpu_count']} cores, "
             f"{'quick' if result['quick'] else 'full'} runs; baseline: the serial run "
             "(1 worker) in the same process"]
    for study in ("compare", "reproduce"):
        if study not in result:
            continue
        lines.append(f"\n{study}: workers  jobs  total (s)  jobs (s)  speed-up total  "
                     "speed-up jobs  identical")
        for m in result[study]:
            lines.append(f"{'':>{len(study) + 2}}{m['workers']:>7d}  {m['jobs']:>4d}  "
                         f"{m['total_s']:>9.1f}  {m['jobs_s']:>8.1f}  "
                         f"{m['speedup_total_s']:>13.2f}x  {m['speedup_jobs_s']:>12.2f}x  "
                         f"{'yes' if m['identical'] else 'NO'}")
    return "\n".join(lines)
