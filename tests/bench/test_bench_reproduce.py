"""``mvmpc bench reproduce`` on the short plan: stages, baselines and KPI checks are there and
consistent (no timed assertion)."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import pytest

from mvmpc.bench.reproduce import (
    bench_reproduce,
    format_bench_reproduce,
    kpi_max_abs_diff,
    machine_cpu_s,
    time_open_loop,
)
from mvmpc.studies.reproduce import short_plan

STAGES = ["start", "identification at 7am", "OPF references at 7am", "closed-loop runs",
          "exp1_7am_paper",
          "held-out validation",
          "figures", "report", "HTML report"]


@pytest.mark.slow
def test_bench_reproduce_short_plan():
    res = bench_reproduce(cold=("load", "stored"), quick=True)
    cold = res["cold"]["load"]
    assert "error" not in cold, cold.get("error")
    # the later process takes the model and the OPF from the store that the first one filled
    stored = res["cold"]["stored"]
    assert "error" not in stored, stored.get("error")
    assert cold["result_store"]["identification pf 7am"] == "computed"
    assert cold["result_store"]["OPF pf 7am"] == "computed"
    assert stored["result_store"]["identification pf 7am"] == "loaded"
    assert stored["result_store"]["OPF pf 7am"] == "loaded"
    assert res["kpi_max_abs_diff"]["cold_stored_vs_warm"] <= 1e-6
    for p in (cold, res["first"], res["warm"], res["warm_figures_after"]):
        assert [row[0] for row in p["stages"]] == STAGES
        assert p["status"] == "complete"
        # the stages tile the reproduce call
        assert sum(row[1] for row in p["stages"]) == pytest.approx(p["total_s"], rel=1e-9)
        assert sum(row[2] for row in p["stages"]) == pytest.approx(p["cpu_s"], rel=1e-9)
        assert math.isclose(sum(p["groups"].values()), p["total_s"], rel_tol=1e-9)
    assert cold["process_s"] > cold["total_s"] + cold["import_s"] > 0
    # the whole machine's CPU over a pass holds at least the reproducing process's own (Linux,
    # where CI runs; 0.05 s: the clock-tick granularity of /proc/stat)
    assert cold["process_machine_cpu_s"] >= cold["cpu_s"] - 0.05
    for p in (res["first"], res["warm"]):
        assert p["machine_cpu_s"] >= p["cpu_s"] - 0.05
    # the caches and when the figures are drawn leave results alone: passes in one process
    # give the same KPIs, bitwise
    assert set(res["kpi_max_abs_diff"]) == {"first_vs_warm", "figures_after_vs_warm",
                                            "cold_load_vs_warm", "cold_stored_vs_warm"}
    assert res["kpi_max_abs_diff"]["first_vs_warm"] == 0.0
    assert res["kpi_max_abs_diff"]["figures_after_vs_warm"] == 0.0
    # a fresh process against this one: under xdist, a worker that had run other test files
    # first differed from a fresh process by 6e-11 to 1.2e-7 (a few runs in many, one at load
    # 7; never in isolation; origin not found, recorded on the issue), so the bound is 1e-6
    assert res["kpi_max_abs_diff"]["cold_load_vs_warm"] <= 1e-6
    run = res["runs"]["exp1_7am_paper"]
    assert run["ratio"] == pytest.approx(run["closed_s"] / run["open_loop_s"])
    assert run["stage_s"] >= run["closed_s"]  # the stage adds the CSV and the KPIs
    split = res["split"]
    assert list(res["splits"]) == ["exp1_7am_paper"] and res["splits"]["exp1_7am_paper"] is split
    assert split["repeats"] == 1  # the quick bench times each once (the full one: the fastest of 3)
    assert split["plant_wall_s"] + split["other_s"] == pytest.approx(split["wall_s"])
    assert 0 < split["plant_wall_s"] < split["wall_s"]
    # the replay of the run's own setpoints is the run's trajectory, bit for bit
    assert split["replay_max_dv_pu"] == 0.0
    assert split["replay_ratio"] == pytest.approx(split["wall_s"] / split["replay_s"])
    assert 0 < split["replay_plant_s"] < split["replay_s"]
    # with the rest skip off in both: the ratio of the two, and the run's voltages within the
    # skip's documented bound (1.4e-9 p.u. over the reproduction's runs: docs/modelling.md)
    assert split["norest_ratio"] == pytest.approx(split["norest_wall_s"]
                                                  / split["norest_open_loop_s"])
    assert split["norest_max_dv_pu"] <= 1.5e-9
    b = res["benchmark_net"]
    assert 0 < b["cached_median_s"] <= b["cached_max_s"] and b["build_s"] > 0
    opf = res["opf"]  # the array solver against runopp, 7am only in the quick bench
    assert list(opf["hours"]) == ["7am"]
    h = opf["hours"]["7am"]
    assert h["status"] == ["optimal", "optimal"]
    assert h["ratio"] == pytest.approx(h["pandapower_s"] / h["arrays_s"])
    assert h["max_dq_mvar"] < 2e-3 and h["dlosses_mw"] <= 1e-9  # never worse than runopp
    text = format_bench_reproduce(res)
    for word in ("cold load", "warm pass", "fig. after", "exp1_7am_paper", "open-loop plant",
                 "KPIs", "benchmark_net", "OPF, first solve", "replaying its own setpoints",
                 "CPU, every process", "least wall", "every step integrated in both"):
        assert word in text
    # with workers the third pass is a serial one, its column found by label whatever the
    # order the runs finished in
    par = {k: v for k, v in res.items() if k != "warm_figures_after"}
    par["warm_serial"] = dict(res["warm"], stages=res["warm"]["stages"][::-1])
    text = format_bench_reproduce(par)
    assert "warm serial" in text and "fig. after" not in text
    row = next(line for line in text.splitlines() if line.startswith("exp1_7am_paper"))
    warm_run = dict((a, b) for a, b, _ in res["warm"]["stages"])["exp1_7am_paper"]
    assert row.split()[-1] == row.split()[-2] == f"{warm_run:.2f}"


def test_machine_cpu_counts_a_busy_child_process():
    # a child process that burns CPU is seen by the machine-wide count, not by this process's
    c0, w0 = machine_cpu_s(), time.process_time()
    burn = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.5: pass"
    subprocess.run([sys.executable, "-c", burn], check=True)
    c1 = machine_cpu_s()
    assert c0 is not None and c1 is not None  # Linux
    assert c1 - c0 >= 0.45 > time.process_time() - w0


def test_open_loop_baseline_runs_the_plan_events():
    spec = short_plan().specs()[0]
    assert time_open_loop(spec) > 0


def test_kpi_difference():
    a = {"r": {"x": 1.0, "y": math.nan}}
    assert kpi_max_abs_diff(a, {"r": {"x": 1.0, "y": math.nan}}) == 0.0
    assert kpi_max_abs_diff(a, {"r": {"x": 1.5, "y": math.nan}}) == 0.5
    assert kpi_max_abs_diff(a, {"r": {"x": 1.0}}) == math.inf
    assert kpi_max_abs_diff(a, {"s": {"x": 1.0, "y": math.nan}}) == math.inf


def test_unknown_cold_mode():
    with pytest.raises(ValueError, match="cold mode"):
        bench_reproduce(cold=("hot",), quick=True)


def test_stored_mode_needs_load_before_it():
    # 'stored' reads the store that 'load' fills: alone, or before it, it would time a miss
    for modes in (("stored",), ("stored", "load"), ("compile", "stored")):
        with pytest.raises(ValueError, match="'load' before it"):
            bench_reproduce(cold=modes, quick=True)
