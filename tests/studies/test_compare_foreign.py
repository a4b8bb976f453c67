"""``mvmpc compare --net --config`` on nets mvmpc did not ship with: CIGRE MV and IEEE 33-bus."""

from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path

import numpy as np
import pandapower as pp
import pandas as pd
import pytest

from mvmpc.cli import main
from mvmpc.studies.compare_config import (
    auto_runs,
    compare_config_from_mapping,
    load_compare_config,
    quick_runs,
)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="module")
def nets(tmp_path_factory, make_nets):
    """The two example nets written by examples/make_nets.py (fresh, not the checked-in files)."""
    d = tmp_path_factory.mktemp("nets")
    out = {}
    for name, net in (("case33bw", make_nets.case33bw_with_dgs()),
                      ("cigre_mv", make_nets.cigre_mv())):
        p = d / f"{name}.json"
        pp.to_json(net, str(p))
        out[name] = p
    return out


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_auto_runs_on_case33bw_follow_table1(make_nets):
    c = compare_config_from_mapping({}, make_nets.case33bw_with_dgs())
    (run,) = c.runs
    assert run.duration_s == 800.0 and run.hour == "base"
    ev = [(type(e).__name__, e.t_s) for e in run.events]
    # no measured-disturbance DG: the 100-s step is left out
    assert ev == [("LoadScale", 20.0), ("LoadScale", 150.0), ("DGPowerStep", 200.0),
                  ("LoadScale", 300.0), ("DGPowerStep", 600.0)]
    # loads L24 and L25 are the largest (0.42 MW each); DG24 (1.1 of 1.4 MW) steps to 0.95 x 1.4
    assert run.events[0].load == "L24" and run.events[1].load == "L25"
    assert run.events[2].dg == "DG24" and run.events[2].p_mw == pytest.approx(1.33)
    q = quick_runs([run])[0]
    assert q.duration_s == 200.0
    assert [e.t_s for e in q.events] == [5.0, 37.5, 50.0, 75.0, 150.0]
    assert run.oscillation_window_s is None  # the default, OSC_WINDOW_S = 200 s
    assert q.oscillation_window_s == 50.0  # compressed with the time axis: after 150 s
    assert run.settle_s is None and q.settle_s == 15.0  # SETTLE_S = 60 s, compressed too


def test_auto_runs_with_one_manipulated_dg_step_it_down_and_back(make_nets):
    net = make_nets.cigre_mv()
    c = compare_config_from_mapping({}, net)
    runs, text = auto_runs(c.net, c.setup)
    steps = [e for e in runs[0].events if type(e).__name__ == "DGPowerStep"]
    # WKA 7 runs at its rating: down to half at 200 s, back to 1.5 MW at 600 s; PV 10 (the
    # largest PV, 0.04 MW at its rating) halves at 100 s
    assert [(e.dg, e.t_s, e.p_mw) for e in steps] == [
        ("PV 10", 100.0, pytest.approx(0.02)), ("WKA 7", 200.0, pytest.approx(0.75)),
        ("WKA 7", 600.0, pytest.approx(1.5))]
    assert "Table-1-like" in text


def test_example_configs_load(nets):
    for name in ("case33bw", "cigre_mv"):
        c = load_compare_config(EXAMPLES / name / "config.yaml", nets[name])
        assert c.setup.v_min_pu == 0.95 and c.setup.v_max_pu == 1.05
    c33 = load_compare_config(EXAMPLES / "case33bw" / "config.yaml", nets["case33bw"])
    assert [r.name for r in c33.runs] == ["dg_rise", "dg_trip"]


def _initial_voltages_equal_runpp(out: Path, run: str, prepared) -> float:
    ts = pd.read_csv(out / "timeseries" / run / "no_control.csv")
    ref = copy.deepcopy(prepared)
    pp.runpp(ref, numba=False)
    vm = dict(zip(ref.bus.name.astype(str), ref.res_bus.vm_pu, strict=True))
    cols = [c for c in ts.columns if c.startswith("vm_pu:")]
    return max(abs(float(ts[c].iloc[0]) - vm[c[6:]]) for c in cols)


def _check_folder(out: Path, net_path: Path, cfg_path: Path) -> pd.DataFrame:
    for f in ("compare.csv", "compare.md", "compare.json", "compare_traces.csv", "report.html",
              "model_base.npz"):
        assert (out / f).is_file(), f
    rec = json.loads((out / "compare.json").read_text())
    assert rec["status"] == "complete"
    assert rec["network"]["net_sha256"] == _sha(net_path)
    assert rec["network"]["config_sha256"] == _sha(cfg_path)
    assert rec["network"]["config"]["band_pu"] == [0.95, 1.05]
    assert set(rec["skipped"]) == {"relay", "mpc_scheduled"}  # no OLTC; one operating point
    df = pd.read_csv(out / "compare.csv")
    assert (df.status == "ok").all()
    for run in df.run.unique():
        assert (out / f"worst_{run}.png").stat().st_size > 5000
    assert "Not run on this net" in (out / "compare.md").read_text(encoding="utf-8")
    return df


@pytest.mark.slow
def test_compare_case33bw_end_to_end(nets, tmp_path, capsys):
    net_path, cfg = nets["case33bw"], EXAMPLES / "case33bw" / "config.yaml"
    out = tmp_path / "c33"
    assert main(["compare", "--net", str(net_path), "--config", str(cfg), "--out", str(out),
                 "--quick"]) == 0
    df = _check_folder(out, net_path, cfg).set_index(["run", "strategy"])
    prepared = load_compare_config(cfg, net_path).net
    assert _initial_voltages_equal_runpp(out, "dg_rise", prepared) < 1e-6
    # the design of the example: at unity pf DG18's step to 0.95 MW (with L18 halved) puts B18
    # above 1.05 p.u. in pandapower's steady state ...
    ss = copy.deepcopy(prepared)
    ss.sgen.loc[ss.sgen.name == "DG18", "p_mw"] = 0.95
    ss.load.loc[ss.load.name == "L18", ["p_mw", "q_mvar"]] *= 0.5
    pp.runpp(ss, numba=False)
    assert float(ss.res_bus.vm_pu[17]) > 1.05
    # ... so without control the band is left, and the MPC spends less time outside it
    none, mpc = df.loc[("dg_rise", "no_control")], df.loc[("dg_rise", "mpc_exact")]
    assert none.v_max_pu > 1.05 and none.time_outside_s > 60.0
    assert mpc.time_outside_s < 0.5 * none.time_outside_s
    assert mpc.violation_integral_pus < 0.1 * none.violation_integral_pus
    for run in ("dg_rise", "dg_trip"):
        assert df.loc[(run, "mpc_exact")].time_outside_s <= df.loc[(run, "no_control")
                                                                    ].time_outside_s
        assert df.loc[(run, "no_control")].dg_q_energy_mvarh == pytest.approx(0.0, abs=2e-3)
    # a model identified on this net does not fit the CIGRE net: named, exit 2, nothing run
    capsys.readouterr()
    code = main(["compare", "--net", str(nets["cigre_mv"]), "--out", str(tmp_path / "x"),
                 "--model", str(out / "model_base.npz")])
    err = capsys.readouterr().err
    assert code == 2 and "model_base.npz" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_compare_cigre_end_to_end(nets, tmp_path):
    net_path, cfg = nets["cigre_mv"], EXAMPLES / "cigre_mv" / "config.yaml"
    out = tmp_path / "cigre"
    assert main(["compare", "--net", str(net_path), "--config", str(cfg), "--out", str(out),
                 "--quick"]) == 0
    df = _check_folder(out, net_path, cfg).set_index(["run", "strategy"])
    prepared = load_compare_config(cfg, net_path).net
    assert _initial_voltages_equal_runpp(out, "auto", prepared) < 1e-6
    none, mpc = df.loc[("auto", "no_control")], df.loc[("auto", "mpc_exact")]
    # Bus 7 starts above 1.05 (the documented operating point): outside without control
    assert none.time_outside_s > 10.0
    assert mpc.time_outside_s < none.time_outside_s
    assert mpc.violation_integral_pus < none.violation_integral_pus
    traces = pd.read_csv(out / "compare_traces.csv")
    assert set(traces.worst_node) <= set(load_compare_config(cfg, net_path).setup.controlled_nodes)
    assert np.isfinite(traces.v_worst_pu).all()
    assert main(["report", str(out)]) == 0
