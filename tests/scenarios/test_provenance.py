"""Nothing lost: provenance, repeatability, incremental results and interrupted reproductions."""

from __future__ import annotations

import hashlib
import json

import pandas as pd
import pytest

import mvmpc.studies.reproduce as rep
from mvmpc.identification.run import identify_benchmark
from mvmpc.scenarios.provenance import provenance, write_json_atomic
from mvmpc.studies.reproduce import ReproductionPlan, reproduce

# wall-clock columns of the recording and wall-time KPIs: the only things allowed to differ
WALL_COLUMNS = ("qp_time_s", "step_time_s")
WALL_KEYS = ("wall_s", "qp_time_median_s", "qp_time_max_s")


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model_7am.npz"
    identify_benchmark("7am", method="step", validate=False).model.save(path)
    return path


def _plan(n: int = 1) -> ReproductionPlan:
    hours = ("7am", "1pm", "7pm")[:n]
    return ReproductionPlan(hours=hours, controllers=("paper",), experiment1_duration_s=60.0,
                            experiment2=False)


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in WALL_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def test_provenance_and_atomic_write(tmp_path):
    f = tmp_path / "m.bin"
    f.write_bytes(b"abc")
    p = provenance({"a": (1, 2), "b": float("nan")}, model_path=f, seed={"seed": 3})
    assert p["model"]["sha256"] == hashlib.sha256(b"abc").hexdigest()
    assert p["config"] == {"a": [1, 2], "b": None} and p["seed"] == {"seed": 3}
    for k in ("mvmpc", "python", "numpy", "scipy", "pandapower", "numba", "daqp", "plotly"):
        assert k in p["versions"]
    assert "git_commit" in p and p["platform"]["system"] and p["created_utc"]
    write_json_atomic(tmp_path / "x.json", p)
    assert json.loads((tmp_path / "x.json").read_text()) == json.loads(json.dumps(p))
    assert [x.name for x in tmp_path.iterdir() if x.name.endswith(".tmp")] == []


def test_repeating_a_reproduction_gives_identical_numbers(tmp_path, model_file):
    a = reproduce(tmp_path / "a", plan=_plan(), model_path=model_file, figures=False)
    b = reproduce(tmp_path / "b", plan=_plan(), model_path=model_file, figures=False)
    assert a["status"] == b["status"] == "complete"
    name = "exp1_7am_paper"
    ta = pd.read_csv(tmp_path / "a" / name / "timeseries.csv", dtype=str)
    tb = pd.read_csv(tmp_path / "b" / name / "timeseries.csv", dtype=str)
    assert len(ta) == 61
    # every recorded number is bit-identical (as written), except the wall-clock channels
    pd.testing.assert_frame_equal(ta.drop(columns=list(WALL_COLUMNS)),
                                  tb.drop(columns=list(WALL_COLUMNS)))
    sa = json.loads((tmp_path / "a" / "summary.json").read_text())
    sb = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert _strip(sa["runs"]) == _strip(sb["runs"])
    assert sa["runs"][name]["violation_integral_pus"] is not None
    digest = hashlib.sha256(model_file.read_bytes()).hexdigest()
    assert sa["provenance"]["model"]["sha256"] == digest
    assert sa["provenance"]["config"]["plan"]["experiment1_duration_s"] == 60.0
    assert sa["finished"] == [name] and sa["pending"] == [] and sa["failed"] == []
    assert (tmp_path / "a" / "report.md").is_file() and sa["write_errors"] == {}


def test_interrupted_reproduction_keeps_finished_runs(tmp_path, model_file, monkeypatch):
    real = rep.run_closed_loop
    calls = []

    def flaky(spec, *args, **kwargs):
        calls.append(spec.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(spec, *args, **kwargs)

    monkeypatch.setattr(rep, "run_closed_loop", flaky)
    out = tmp_path / "int"
    with pytest.raises(KeyboardInterrupt):
        reproduce(out, plan=_plan(3), model_path=model_file, figures=False)
    first, second, third = (s.name for s in _plan(3).specs())
    df = pd.read_csv(out / first / "timeseries.csv")
    assert len(df) == 61 and df["vm_pu:N18"].notna().all()
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["interrupted_run"] == second
    assert s["finished"] == [first] and s["pending"] == [second, third]
    assert s["runs"][first]["violation_integral_pus"] is not None
    assert not (out / second / "timeseries.csv").exists()
    assert "report.md" not in s["write_errors"] and (out / "report.md").is_file()
    assert s["provenance"]["model"]["sha256"] == hashlib.sha256(
        model_file.read_bytes()).hexdigest()


def test_a_crash_in_one_run_does_not_stop_the_others(tmp_path, model_file, monkeypatch):
    real = rep.run_closed_loop
    first, second, third = (s.name for s in _plan(3).specs())

    def crashing(spec, *args, **kwargs):
        if spec.name == second:
            raise RuntimeError("solver exploded")
        return real(spec, *args, **kwargs)

    monkeypatch.setattr(rep, "run_closed_loop", crashing)
    out = tmp_path / "crash"
    summary = reproduce(out, plan=_plan(3), model_path=model_file, figures=False)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == summary["status"] == "failed"
    assert s["finished"] == [first, third] and s["failed"] == [second] and s["pending"] == []
    assert s["failures"][second]["error"] == "solver exploded"
    assert s["failures"][second]["error_type"] == "RuntimeError"
    for name in (first, third):
        assert (out / name / "timeseries.csv").is_file() and name in s["runs"]
    assert second not in s["runs"]


def test_compare_records_progress_crashes_and_interrupts(tmp_path, monkeypatch):
    import mvmpc.studies.compare as cmp
    import mvmpc.studies.compare_jobs as jobs  # where the jobs look run_controller up

    real = jobs.run_controller
    calls = []

    def flaky(spec, *args, **kwargs):
        calls.append(spec.name)
        if spec.name == "exp1_7am_relay":
            raise RuntimeError("relay broke")
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(spec, *args, **kwargs)

    monkeypatch.setattr(jobs, "run_controller", flaky)
    out = tmp_path / "cmp"
    with pytest.raises(KeyboardInterrupt):
        cmp.compare(out, quick=True, strategies=["no_control", "relay"], figures=False)
    p = json.loads((out / "progress.json").read_text())
    assert p["status"] == "interrupted" and p["interrupted_run"] == "exp2_7am/no_control"
    assert p["finished"] == ["exp1_7am/no_control"] and p["failed"] == ["exp1_7am/relay"]
    assert p["pending"] == ["exp2_7am/no_control", "exp2_7am/relay"]
    assert p["failures"]["exp1_7am/relay"]["error"] == "relay broke"
    part = pd.read_csv(out / "compare_partial.csv")
    assert list(part.strategy) == ["no_control"] and part.status.tolist() == ["ok"]
    assert len(pd.read_csv(out / "timeseries" / "exp1_7am" / "no_control.csv")) == 201
    rec = json.loads((out / "compare.json").read_text())
    assert rec["status"] == "interrupted" and rec["provenance"]["versions"]["numpy"]
    assert rec["pending"] == p["pending"]
