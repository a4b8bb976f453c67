"""Speed of ``mvmpc compare --net NET`` by stage (``mvmpc bench net --net NET [--quick]``).

What is timed, in one process, as ``mvmpc compare --net`` runs it (serially, the default
``--workers 1``): reading and preparing the net with its configuration
(:func:`~mvmpc.studies.compare_config.load_compare_config`: the source, the automatic choices),
then :func:`~mvmpc.studies.compare.compare` into a temporary folder, split at its progress
labels into the stages

* ``pf identification`` / ``Q identification``: the step experiments on the plant (only when a
  strategy that needs the model is named: on a user's net the default set needs none);
* ``OPF references``: pf-mode and capability OPFs (the same);
* ``runs``: every strategy × run on the plant, also reported per strategy;
* ``figures and reports``: the PNGs, ``compare.md``, ``report.html``;
* ``set-up``: what ``compare`` does before its first labelled stage.

Wall time (``time.perf_counter``) and CPU time of the process (``time.process_time``: every
thread, the identification's experiment threads included) per stage, and the 1-minute load
average at the start and the end: on a machine shared with other jobs the wall time is the
noisy one. The imports before the first stage are not timed. Nothing here asserts a time.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from collections.abc import Callable, Sequence
from itertools import pairwise
from pathlib import Path
from typing import Any

from mvmpc.scenarios.provenance import package_versions

__all__ = ["STAGES", "bench_compare_net", "format_bench_compare_net"]

STAGES: tuple[str, ...] = ("net and configuration", "set-up", "pf identification",
                           "Q identification", "OPF references", "runs", "figures and reports")
"""The stages reported, in the order they run."""


def _stage(label: str, strategies: Sequence[str]) -> str:
    """The stage a progress label of ``compare`` starts."""
    if label.startswith("Q-mode identification"):
        return "Q identification"
    if label.startswith("identification"):
        return "pf identification"
    if "OPF references" in label:
        return "OPF references"
    if label in ("figures", "report", "HTML report"):
        return "figures and reports"
    if label.split(" ")[-1] in strategies:
        return "runs"
    return "set-up"


def bench_compare_net(spec: str, *, quick: bool = False, config: str | None = None,
                      strategies: Sequence[str] | None = None,
                      progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Time ``mvmpc compare --net spec`` by stage (module docstring).

    Parameters
    ----------
    spec : str
        The net (``--net`` syntax: ``FILE.json``, ``simbench:CODE``, ``pandapower:NAME``).
    quick : bool, default False
        ``--quick``: every run compressed to 200 s.
    config : str, optional
        The configuration file (``--config``; default every field automatic).
    strategies : sequence of str, optional
        ``--strategies`` (default: the configuration's, else ``auto``).
    progress : callable, optional
        Called with each of compare's progress labels.

    Returns
    -------
    dict
        ``stages`` (stage -> ``{"wall_s", "cpu_s"}``, :data:`STAGES` that ran), ``runs_wall_s``
        (strategy -> wall time of its runs, s), ``wall_s`` and ``cpu_s`` (the whole, s),
        ``load_avg_start`` / ``load_avg_end`` (1-minute), the net's size and chosen DGs,
        ``strategies``, ``skipped``, the verdict's ``holds``, ``cpu_count``, ``versions``.
    """
    from mvmpc.studies.compare import compare
    from mvmpc.studies.compare_config import load_compare_config

    load0 = os.getloadavg()[0]
    w0, c0 = time.perf_counter(), time.process_time()
    cc = load_compare_config(config, spec)
    marks: list[tuple[str, float, float]] = [("net and configuration", w0, c0),
                                             ("set-up", time.perf_counter(), time.process_time())]
    names = strategies if strategies is not None else cc.strategies

    def note(label: str) -> None:
        marks.append((label, time.perf_counter(), time.process_time()))
        if progress is not None:
            progress(label)

    with tempfile.TemporaryDirectory(prefix="mvmpc-bench-net-") as out:
        res = compare(out, net=cc.net, setup=cc.setup, runs=cc.runs, source=cc.source(),
                      other_dgs=cc.user.spec.other_dgs, quick=quick, strategies=names,
                      progress=note, figures=True)
        marks.append(("end", time.perf_counter(), time.process_time()))
        record = json.loads((Path(out) / "compare.json").read_text(encoding="utf-8"))
    ran = list(record["strategies"])
    stages: dict[str, dict[str, float]] = {}
    per_strategy: dict[str, float] = {}
    for (label, w, c), (_, w1, c1) in pairwise(marks):
        st = label if label in STAGES else _stage(label, ran)
        acc = stages.setdefault(st, {"wall_s": 0.0, "cpu_s": 0.0})
        acc["wall_s"] += w1 - w
        acc["cpu_s"] += c1 - c
        if st == "runs":
            name = label.split(" ")[-1]
            per_strategy[name] = per_strategy.get(name, 0.0) + (w1 - w)
    net = cc.net
    return {
        "net": spec, "config": config, "quick": quick,
        "buses": len(net.bus), "sgens": len(net.sgen), "loads": len(net.load),
        "manipulated_dgs": len(cc.setup.manipulated_dgs),
        "measured_disturbance_dgs": len(cc.setup.measured_disturbance_dgs),
        "controlled_buses": len(cc.setup.controlled_nodes),
        "runs": [r.name for r in cc.runs], "strategies": ran,
        "skipped": dict(record["skipped"]),
        "stages": {s: stages[s] for s in STAGES if s in stages},
        "runs_wall_s": per_strategy,
        "wall_s": marks[-1][1] - w0, "cpu_s": marks[-1][2] - c0,
        "load_avg_start": load0, "load_avg_end": os.getloadavg()[0],
        "holds": bool(res["verdict"].get("holds")), "cpu_count": os.cpu_count(),
        "machine": platform.machine(), "versions": package_versions(),
    }


def format_bench_compare_net(r: dict[str, Any]) -> str:
    """A short text table of :func:`bench_compare_net`'s result.

    Parameters
    ----------
    r : dict
        The result of :func:`bench_compare_net`.
    """
    what = "--quick" if r["quick"] else "full"
    lines = [
        f"mvmpc compare --net {r['net']} ({what}): {r['buses']} buses, {r['sgens']} sgens, "
        f"{r['manipulated_dgs']} manipulated + {r['measured_disturbance_dgs']} measured DGs, "
        f"{r['controlled_buses']} controlled buses; {len(r['strategies'])} strategies x "
        f"{len(r['runs'])} run(s)",
        f"  {'stage':<24s} {'wall (s)':>9s} {'CPU (s)':>9s}",
    ]
    for s, v in r["stages"].items():
        lines.append(f"  {s:<24s} {v['wall_s']:9.1f} {v['cpu_s']:9.1f}")
    lines.append(f"  {'total':<24s} {r['wall_s']:9.1f} {r['cpu_s']:9.1f}   (load average "
                 f"{r['load_avg_start']:.2f} at the start, {r['load_avg_end']:.2f} at the end; "
                 f"{r['cpu_count']} CPUs)")
    if r["runs_wall_s"]:
        lines.append("  runs per strategy (wall, s): " + ", ".join(
            f"{k} {v:.1f}" for k, v in r["runs_wall_s"].items()))
    if r["skipped"]:
        lines.append("  not run: " + ", ".join(r["skipped"]))
    return "\n".join(lines)
