"""Open-loop runs end to end: files written, sampling, physics, failures and the CLI function."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mvmpc.plant import SimulationError
from mvmpc.plant.simulator import Plant
from mvmpc.scenarios.open_loop import run_simulate_command, sample_times, simulate
from mvmpc.scenarios.scenario_file import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parents[2]
MINIMAL = ROOT / "examples" / "minimal.yaml"
DGS = [f"DG{i}" for i in range(1, 9)]
MV_BUSES = [f"N{i:02d}" for i in range(1, 33)]


@pytest.fixture(scope="module")
def minimal_run(tmp_path_factory):
    """examples/minimal.yaml through the CLI function: a load step at 5 s, DG5 to pf 0.9 at 10 s."""
    out = tmp_path_factory.mktemp("minimal")
    scenario = tmp_path_factory.mktemp("scn") / "minimal.yaml"
    shutil.copy(MINIMAL, scenario)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = run_simulate_command(str(scenario), str(out), progress=False)
    df = pd.read_csv(out / "timeseries.csv")
    run = json.loads((out / "run.json").read_text(encoding="utf-8"))
    return {"rc": rc, "stdout": buf.getvalue(), "df": df, "run": run, "scenario": scenario}


def test_minimal_example_is_what_the_tests_assume():
    sc = load_scenario(MINIMAL)
    evs = [(e.type, e.t) for e in sc.spec.events]
    assert evs == [("load_scale", 5.0), ("dg_reference", 10.0)]
    assert sc.spec.events[0].load == "N08" and sc.spec.events[0].factor > 1
    assert sc.spec.events[1].dg == "DG5" and sc.spec.events[1].pf == 0.9


def test_columns_sampling_and_finiteness(minimal_run):
    df = minimal_run["df"]
    assert minimal_run["rc"] == 0
    cols = list(df.columns)
    assert cols[0] == "t_s" and cols[-1] == "tap_pos"
    assert {f"vm_pu:{b}" for b in MV_BUSES} <= set(cols)
    for kind in ("p_mw", "q_mvar", "pf_ref"):
        assert [c for c in cols if c.startswith(f"{kind}:")] == [f"{kind}:{d}" for d in DGS]
    t = df["t_s"].to_numpy()
    assert t[0] == 0.0 and t[-1] == pytest.approx(30.0)
    assert np.all(np.diff(t) > 0) and np.all(np.diff(t) <= 1.0 + 1e-9)
    numeric = df.drop(columns=[f"pf_ref:{d}" for d in DGS])
    assert np.isfinite(numeric.to_numpy(dtype=float)).all()
    # pf_ref: DG5 is in pf mode (1.0 then 0.9), the others in Q mode (NaN)
    assert df["pf_ref:DG5"].notna().all()
    assert df[[f"pf_ref:{d}" for d in DGS if d != "DG5"]].isna().all().all()
    assert df.loc[df.t_s < 10, "pf_ref:DG5"].eq(1.0).all()
    assert df.loc[df.t_s >= 10, "pf_ref:DG5"].eq(0.9).all()
    vm = df[[f"vm_pu:{b}" for b in MV_BUSES]].to_numpy()
    assert np.all((vm > 0.9) & (vm < 1.15))
    assert (df["tap_pos"] == -3).all()


def test_dg_settles_at_its_power_factor(minimal_run):
    df = minimal_run["df"]
    last = df.iloc[-1]
    p, q = last["p_mw:DG5"], last["q_mvar:DG5"]
    assert p > 1.0
    assert q == pytest.approx(-p * math.tan(math.acos(0.9)), abs=1e-3)
    assert abs(df.loc[df.t_s == 4.0, "q_mvar:DG5"].iloc[0]) < 1e-6  # unity before the events


def test_load_step_lowers_its_bus_voltage(minimal_run):
    df = minimal_run["df"].set_index("t_s")
    sc = load_scenario(MINIMAL)
    net = sc.build_net()
    bus = net.bus.name[int(net.load.bus[net.load.name == "N08"].iloc[0])]
    before, after = df.loc[4.0, f"vm_pu:{bus}"], df.loc[9.0, f"vm_pu:{bus}"]
    assert after < before - 1e-4
    # the event is visible at its own time: the sample at t = 5 is after the step
    assert df.loc[5.0, f"vm_pu:{bus}"] < before - 1e-4


def test_run_json(minimal_run):
    run = minimal_run["run"]
    scenario: Path = minimal_run["scenario"]
    assert run["status"] == "ok" and run["message"] is None
    assert run["scenario_file"] == str(scenario.resolve())
    assert run["scenario_sha256"] == hashlib.sha256(scenario.read_bytes()).hexdigest()
    assert run["scenario"]["hour"] == "7am" and run["scenario"]["events"][1]["pf"] == 0.9
    assert {"mvmpc", "plant", "python", "numpy", "scipy", "pandapower", "numba"} <= set(
        run["versions"])
    assert run["versions"]["plant"] == "rms-1"
    assert run["n_samples"] == len(minimal_run["df"]) == 31
    assert run["solver_stats"]["steps"] > 0 and run["wall_s"] > 0
    assert run["tap_operations"] == 0
    assert "scenario" in minimal_run["stdout"] and "timeseries.csv" in minimal_run["stdout"]


def test_sampling_grid_tap_and_recorded_buses(tmp_path):
    scn = tmp_path / "s.yaml"
    scn.write_text(
        "hour: 1pm\nduration_s: 12.25\nsample_s: 0.5\nrecord_buses: [N02, N18]\n"
        "plant: {tap_operating_time_s: 1}\n"
        "events: [{t: 2, type: tap, step: 1}]\n", encoding="utf-8")
    res = simulate(load_scenario(scn), tmp_path / "out", progress=False)
    df = res.frame
    assert [c for c in df.columns if c.startswith("vm_pu:")] == ["vm_pu:N02", "vm_pu:N18"]
    np.testing.assert_allclose(df.t_s.to_numpy(), [*np.arange(25) * 0.5, 12.25])
    assert res.tap_operations == 1
    tap = df.set_index("t_s")["tap_pos"]
    assert tap[2.5] == -3 and tap[3.0] == -2  # command at 2 s, 1 s operating time
    v = df.set_index("t_s")["vm_pu:N02"]
    assert v[3.0] < v[2.5] - 0.005  # +1 lowers the MV busbar voltage


def test_sample_times():
    np.testing.assert_allclose(sample_times(3.0, 1.0), [0, 1, 2, 3])
    np.testing.assert_allclose(sample_times(0.3, 0.1), [0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(sample_times(0.5, 1.0), [0, 0.5])
    assert len(sample_times(800.0, 1.0)) == 801


def test_failure_writes_partial_results_and_reraises(tmp_path, monkeypatch):
    original = Plant.advance

    def failing(self, t_s):
        if t_s > 3.0:
            raise SimulationError(f"network solution diverged at t = {t_s:.3f} s", t_s, "N18")
        return original(self, t_s)

    monkeypatch.setattr(Plant, "advance", failing)
    sc = load_scenario(MINIMAL)
    out = tmp_path / "failed"
    with pytest.raises(SimulationError, match="diverged") as info:
        simulate(sc, out, progress=False)
    assert any("partial results" in n for n in getattr(info.value, "__notes__", []))
    df = pd.read_csv(out / "timeseries.csv")
    assert df.t_s.tolist() == [0.0, 1.0, 2.0, 3.0]
    run = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert run["status"] == "failed" and "diverged" in run["message"]
    assert run["failed_at_s"] == pytest.approx(4.0) and run["n_samples"] == 4
    # the CLI function reports it and returns 1
    assert run_simulate_command(str(MINIMAL), str(tmp_path / "cli"), progress=False) == 1


def test_cli_function_raises_scenario_error_for_user_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("hour: 9am\nduration_s: 5\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"bad\.yaml: hour:"):
        run_simulate_command(str(bad), str(tmp_path / "out"), progress=False)
    blocker = tmp_path / "file"
    blocker.write_text("x", encoding="utf-8")
    with pytest.raises(ScenarioError, match="cannot create the output folder"):
        run_simulate_command(str(MINIMAL), str(blocker / "out"), progress=False)
