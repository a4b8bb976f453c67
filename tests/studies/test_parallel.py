"""Independent jobs on local processes: the same results as one after the other."""

from __future__ import annotations

import json
import multiprocessing
import operator
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from mvmpc.control import opf
from mvmpc.identification.run import identify_benchmark
from mvmpc.studies.compare import compare
from mvmpc.studies.parallel import (
    AUTO_MAX_WORKERS,
    LoadWindow,
    Outcome,
    auto_workers,
    beside,
    busy_cores,
    idle_cores,
    machine_cpu_s,
    run_jobs,
)
from mvmpc.studies.reproduce import ReproductionPlan, reproduce

# wall-clock columns: the only ones allowed to differ between a serial and a parallel run
WALL_CSV = ("wall_s", "step_time_median_us")
WALL_SERIES = ("qp_time_s", "step_time_s")
WALL_KEYS = ("wall_s", "qp_time_median_s", "qp_time_max_s")


def _collect(jobs, fn, shared, workers):
    got: dict = {}
    run_jobs(fn, jobs, shared, workers=workers, on_done=lambda j, o: got.__setitem__(j, o))
    return got


def test_auto_workers_takes_the_idle_cores_and_no_more_than_the_jobs():
    # an idle 2-core machine: two workers; one core busy with other work: serial
    assert auto_workers(12, cores=2, busy=0.2, machine_cores=2) == 2
    assert auto_workers(12, cores=2, busy=0.6, machine_cores=2) == 1
    assert auto_workers(12, cores=2, busy=2.0, machine_cores=2) == 1
    assert auto_workers(12, cores=8, busy=3.2, machine_cores=8) == 5
    assert auto_workers(3, cores=8, busy=0.0, machine_cores=8) == 3
    assert auto_workers(1, cores=8, busy=0.0, machine_cores=8) == 1  # one job: no worker to start
    assert auto_workers(cores=4, busy=0.0, machine_cores=4) == 4  # no job limit given
    # not 64 workers unasked
    assert auto_workers(75, cores=64, busy=0.0, machine_cores=64) == AUTO_MAX_WORKERS == 8
    # an unreadable load counts as an idle machine, never as fewer than one core
    assert idle_cores(cores=4, busy=float("nan"), machine_cores=4) == 4
    assert idle_cores(cores=2, busy=9.0, machine_cores=2) == 1
    # four cores of a 64-core host whose other work keeps 30 busy: about two of the four
    assert idle_cores(cores=4, busy=30.0, machine_cores=64) == 2
    # this machine's own figures give a count within its cores
    assert 1 <= auto_workers(100) <= (multiprocessing.cpu_count() or 1)


def test_busy_cores_sees_a_process_that_spins():
    if busy_cores() is None:
        pytest.skip("no /proc/stat on this platform")
    stop = multiprocessing.get_context("fork").Event()
    p = multiprocessing.get_context("fork").Process(target=_spin, args=(stop,))
    p.start()
    try:
        time.sleep(0.2)
        busy = busy_cores(window_s=0.5)
    finally:
        stop.set()
        p.join(10)
    # the spinning process keeps one core busy (whatever else runs beside this test)
    assert busy is not None and 0.8 <= busy <= (multiprocessing.cpu_count() or 1) + 1e-9


def test_a_load_window_leaves_out_this_process_s_own_work():
    if machine_cpu_s() is None:
        pytest.skip("no /proc/stat on this platform")
    # a window opened 10 s ago, over which the machine spent 15 CPU-seconds and this process 10
    # of them: the other work kept 0.5 cores busy, and nothing is waited for
    w = LoadWindow(machine_cpu_s() - 15.0, time.process_time() - 10.0, time.perf_counter() - 10.0)
    t0 = time.perf_counter()
    busy = busy_cores(since=w)
    assert time.perf_counter() - t0 < 0.05
    # the few microseconds of the call, read at /proc/stat's 10-ms tick on every core
    assert busy == pytest.approx(0.5, abs=0.01 * (multiprocessing.cpu_count() or 1))
    # a window just opened is waited out to its 0.1 s
    w = LoadWindow.start()
    t0 = time.perf_counter()
    assert busy_cores(since=w) is not None and time.perf_counter() - t0 >= 0.1
    # a one-job study is serial without a sample
    t0 = time.perf_counter()
    assert auto_workers(1) == 1 and time.perf_counter() - t0 < 0.05


def _spin(stop) -> None:
    while not stop.is_set():
        pass


def test_run_jobs_gives_the_same_outcomes_on_two_workers():
    jobs = [1.0, 2.0, 0.0, 4.0]
    serial = _collect(jobs, operator.truediv, 2.0, 1)
    par = _collect(jobs, operator.truediv, 2.0, 2)
    assert serial == par and set(par) == set(jobs)
    assert [par[j].value for j in jobs] == [0.5, 1.0, 0.0, 2.0]
    bad = _collect([1.0, 2.0], operator.truediv, 0.0, 2)
    for o in bad.values():  # a job's exception is its outcome, with the worker's traceback
        assert isinstance(o, Outcome) and not o.ok and o.error_type == "ZeroDivisionError"
        assert "ZeroDivisionError" in o.traceback


def test_ctrl_c_stops_the_workers_and_names_the_jobs_in_flight():
    before = set(multiprocessing.active_children())
    seen: list = []

    def stop(job, outcome):
        raise KeyboardInterrupt

    jobs = [time.sleep] * 4
    with pytest.raises(KeyboardInterrupt):
        run_jobs(operator.call, jobs, 1.0, workers=2, on_done=stop, on_interrupt=seen.append)
    assert len(seen) == 1 and 1 <= len(seen[0]) <= len(jobs) - 1  # handed out, not finished
    assert set(multiprocessing.active_children()) - before == set()
    # serially a KeyboardInterrupt in a job is not an outcome: it stops the study
    with pytest.raises(KeyboardInterrupt):
        run_jobs(operator.call, [_interrupt], None, on_done=lambda j, o: None)
    with pytest.raises(ValueError, match="workers"):
        run_jobs(operator.call, [], None, workers=0, on_done=lambda j, o: None)


def _interrupt(_):
    raise KeyboardInterrupt


def test_beside_gives_each_job_s_result_or_its_exception_in_order():
    with beside(operator.neg, []) as none:
        assert none == []
    with beside(abs, [-3, 2.5, "x", -1], workers=2) as futures:
        assert [f.result() for f in futures[:2]] == [3, 2.5]
        with pytest.raises(TypeError, match="bad operand"):
            futures[2].result()
        assert futures[3].result() == 1
    with pytest.raises(ValueError, match="workers"), beside(abs, [1], workers=0):
        pass


def test_leaving_beside_on_an_exception_stops_its_workers_at_once():
    before = set(multiprocessing.active_children())
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt), beside(time.sleep, [60.0, 60.0], workers=2):
        time.sleep(0.5)  # the workers have started their minute
        raise KeyboardInterrupt
    assert time.perf_counter() - t0 < 30.0
    assert set(multiprocessing.active_children()) - before == set()


@pytest.fixture(scope="module")
def model_7am():
    return identify_benchmark("7am", method="step", validate=False).model


def _no_solve_here(*args):
    raise AssertionError("the OPF was solved in this process")


@pytest.mark.slow
def test_compare_on_two_workers_equals_the_serial_run(tmp_path, model_7am, monkeypatch):
    kw = {"quick": True, "model": model_7am, "figures": False,
          "strategies": ["no_control", "qu_eu", "relay", "mpc_exact", "mpc_q"]}
    a = compare(tmp_path / "serial", **kw)
    # the OPFs (pf and Q mode) come from a worker beside the identification (solving refused
    # here), the same as solved here
    opf._cached_solve.cache_clear()
    with monkeypatch.context() as m:
        m.setattr(opf, "_solve", _no_solve_here)
        b = compare(tmp_path / "two", workers=2, **kw)
    ta, tb = (pd.read_csv(tmp_path / d / "compare.csv") for d in ("serial", "two"))
    assert len(ta) == 10 and list(ta.columns) == list(tb.columns)
    pd.testing.assert_frame_equal(ta.drop(columns=list(WALL_CSV)),
                                  tb.drop(columns=list(WALL_CSV)), check_exact=True)
    assert a["verdict"]["lines"] == b["verdict"]["lines"] and a["pareto"] == b["pareto"]
    for run, s in zip(ta.run, ta.strategy, strict=True):
        fa, fb = (pd.read_csv(tmp_path / d / "timeseries" / run / f"{s}.csv")
                  for d in ("serial", "two"))
        pd.testing.assert_frame_equal(fa.drop(columns=list(WALL_SERIES)),
                                      fb.drop(columns=list(WALL_SERIES)), check_exact=True)
    p = json.loads((tmp_path / "two" / "progress.json").read_text())
    assert p["status"] == "complete" and sorted(p["finished"]) == sorted(
        json.loads((tmp_path / "serial" / "progress.json").read_text())["finished"])
    assert json.loads((tmp_path / "two" / "compare.json").read_text())["workers"] == 2


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in WALL_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


@pytest.mark.slow
def test_reproduce_on_two_workers_equals_the_serial_run(tmp_path, model_7am):
    model_7am.save(tmp_path / "model.npz")
    plan = ReproductionPlan(hours=("7am", "1pm"), controllers=("paper",),
                            experiment1_duration_s=60.0, experiment2=False)
    a = reproduce(tmp_path / "serial", plan=plan, model_path=tmp_path / "model.npz")
    # with workers, the figures are drawn in a thread of this process while the runs go on
    # (the OPFs beside an identification: test_opf_beside.py and the comparison below)
    b = reproduce(tmp_path / "two", plan=plan, model_path=tmp_path / "model.npz", workers=2)
    assert a["status"] == b["status"] == "complete"
    assert a["write_errors"] == b["write_errors"] == {}
    figs = sorted(p.name for p in (tmp_path / "serial").glob("fig*.png"))
    assert figs == sorted(p.name for p in (tmp_path / "two").glob("fig*.png"))
    assert figs == ["fig03_exp1_7am_voltages.png", "fig04_exp1_7am_pf.png",
                    "fig05_exp1_1pm_voltages.png", "fig06_exp1_1pm_pf.png"]
    for f in figs:
        with Image.open(tmp_path / "serial" / f) as ia, Image.open(tmp_path / "two" / f) as ib:
            assert np.array_equal(np.asarray(ia), np.asarray(ib)), f
    assert list(a["runs"]) == list(b["runs"]) == ["exp1_7am_paper", "exp1_1pm_paper"]
    assert _strip(a["runs"]) == _strip(b["runs"])
    for name in a["runs"]:
        fa, fb = (pd.read_csv(tmp_path / d / name / "timeseries.csv") for d in ("serial", "two"))
        pd.testing.assert_frame_equal(fa.drop(columns=list(WALL_SERIES)),
                                      fb.drop(columns=list(WALL_SERIES)), check_exact=True)


UNGUARDED = """
import json
from mvmpc.studies.parallel import run_jobs
from mvmpc.studies.sweep_dask import _local_cluster

def double(job, shared):
    return 2 * job

out = []
run_jobs(double, [1, 2, 3], None, workers=2, on_done=lambda job, o: out.append(o))
print(json.dumps([[o.error_type, o.error, o.value] for o in out]))
try:  # a sweep's local Dask cluster: its workers come from the same fork server
    _local_cluster(1).close()
except RuntimeError as exc:
    print(json.dumps(str(exc)))
"""


@pytest.mark.slow
def test_a_script_without_the_main_guard_gets_each_job_failed_with_the_reason(tmp_path):
    """The workers import the main module; an unguarded script would start the jobs again in
    each of them, which multiprocessing refuses: each job fails and says what to change, and so
    does a sweep's local Dask cluster. (The guarded case is every other test here: pytest's own
    main module is guarded.)"""
    script = tmp_path / "study_script.py"
    script.write_text(UNGUARDED, encoding="utf-8")
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=300, cwd=tmp_path)
    # each worker dies importing the script, before its prints: the lines are this process's
    assert run.returncode == 0, run.stderr
    lines = run.stdout.strip().splitlines()
    outcomes, cluster_error = json.loads(lines[-2]), json.loads(lines[-1])
    assert [o[0] for o in outcomes] == ["BrokenProcessPool"] * 3
    for _, error, value in outcomes:
        assert value is None
        assert 'if __name__ == "__main__":' in error and str(script) in error
    assert "bootstrapping phase" in run.stderr  # multiprocessing's own RuntimeError, in a worker
    assert "failed to start" in cluster_error  # Dask's words, then the same hint
    assert 'if __name__ == "__main__":' in cluster_error and str(script) in cluster_error
