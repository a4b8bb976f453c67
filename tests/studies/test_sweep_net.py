"""``mvmpc sweep --net``: a sweep on a user's net.

* end to end through the CLI on the 33-bus example (the usual files, the source recorded);
* the ``no_control`` run's voltages at the end (a quiet period after the last event) equal an
  independent power flow: pandapower's Newton-Raphson on the net with the scenario's final DG
  powers and loads, the loads' documented voltage dependence (P constant current, Q constant
  impedance, relative to the initial voltage) solved by fixed-point iteration around ``runpp``;
* a SimBench study-case operating point scales loads and sgens exactly by the ``simbench``
  package's ``net.loadcases`` factors;
* bad names, operating points, strategies and nets are one-line errors (exit 2).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
import yaml

from mvmpc.cli import main
from mvmpc.plant.events import DGPowerStep, LoadScale
from mvmpc.studies.sweep import (
    KPI_COLUMNS,
    KPIS_FILE,
    RUNS_DIR,
    SWEEP_JSON,
    SharedInputs,
    simulate_scenario,
)
from mvmpc.studies.sweep_net import prepare_sweep_net
from mvmpc.studies.sweep_scenarios import expand
from mvmpc.studies.sweep_spec import sweep_spec_from_mapping

ROOT = Path(__file__).resolve().parents[2]
NET33 = str(ROOT / "examples" / "case33bw" / "net.json")
RURAL = "simbench:1-MV-rural--0-sw"

# the quasi-static plant's power flow converges to 1e-12 p.u.; the reference's runpp to 1e-10 MVA
# and its load iteration to 1e-12 p.u.; the DG lags (1 s, 2 s) have settled to e^-20 after the
# quiet period of 40 s: 1e-7 p.u. leaves room for all of that and catches any wrong load or DG
# value (a 1 % load change moves the voltages by ~1e-4 p.u. here)
V_TOL_PU = 1e-7


def _data(**kw) -> dict:
    data = {
        "name": "t_net", "seed": 4, "n_samples": 2, "duration_s": 60.0,
        "operating_points": ["base"], "strategies": ["no_control", "qu_eu"],
        "plant": "quasi_static",
        "disturbances": [
            {"kind": "dg_step", "name": "dg", "dg": "auto", "final_pu": {"uniform": [0.3, 0.95]},
             "t_s": {"uniform": [2.0, 20.0]}},
            {"kind": "load_scale", "name": "load", "load": "auto",
             "factor": {"uniform": [0.3, 2.0]}, "t_s": {"uniform": [2.0, 20.0]}},
        ],
    }
    data.update(kw)
    return data


def _write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "spec.yaml"
    p.write_text(yaml.safe_dump(data), encoding="utf-8")
    return p


def test_cli_sweep_on_a_json_net(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["sweep", str(_write(tmp_path, _data())), "--net", NET33, "--out", str(out),
                 "--workers", "1", "--no-progress"])
    assert code == 0, capsys.readouterr().err
    for f in (KPIS_FILE, SWEEP_JSON, "report.html"):
        assert (out / f).is_file(), f
    df = pd.read_parquet(out / KPIS_FILE)
    assert len(df) == 4 and len(list((out / RUNS_DIR).glob("*.parquet"))) == 4
    assert set(df.status) == {"ok"} and set(df.hour) == {"base"}
    assert set(KPI_COLUMNS) <= set(df.columns)
    assert df["v_max_pu"].notna().all() and df["n18_max_pu"].isna().all()  # no N18 here
    doc = json.loads((out / SWEEP_JSON).read_text(encoding="utf-8"))
    net = doc["network"]
    assert net["source"]["kind"] == "file" and len(net["source"]["sha256"]) == 64
    assert net["operating_points"] == ["base"] and "study_case_factors" in net["op_rule"]
    assert net["names"]["dg_auto"] == ["DG14", "DG18", "DG24", "DG30"]
    assert "relay" in net["strategies"]["left_out"]  # no OLTC
    assert "plant identification" in net["strategies"]["left_out"]["mpc_exact"]
    assert doc["spec"].get("net") is None  # the file has none; --net is recorded in network
    # a re-run skips everything: same ids
    code = main(["sweep", str(_write(tmp_path, _data())), "--net", NET33, "--out", str(out),
                 "--workers", "1", "--no-progress"])
    assert code == 0 and "4 already done" in capsys.readouterr().out


def _reference_vm(net, events) -> dict[str, float]:
    """|V| (p.u., by bus name) of ``net`` after ``events``, every DG at unity power factor, the
    loads voltage dependent (P ~ V/V0, Q ~ (V/V0)^2, V0 the initial voltage): fixed-point
    iteration of the loads around pandapower's Newton-Raphson (constant-power loads)."""
    net = copy.deepcopy(net)
    net.sgen["q_mvar"] = 0.0
    for c in ("const_z_p_percent", "const_i_p_percent", "const_z_q_percent", "const_i_q_percent"):
        net.load[c] = 0.0
    pp.runpp(net, tolerance_mva=1e-10, numba=False)
    v0 = net.res_bus.vm_pu.loc[net.load.bus].to_numpy()
    p0 = net.load.p_mw.to_numpy(dtype=float).copy()
    q0 = net.load.q_mvar.to_numpy(dtype=float).copy()
    for e in events:
        if isinstance(e, DGPowerStep):
            net.sgen.loc[net.sgen.name == e.dg, "p_mw"] = e.p_mw
        elif isinstance(e, LoadScale):
            m = (net.load.name == e.load).to_numpy()
            p0[m] *= e.factor
            q0[m] *= e.factor
        else:  # pragma: no cover - the spec of the test has no other event
            raise AssertionError(e)
    v = v0
    for _ in range(100):
        net.load["p_mw"] = p0 * v / v0
        net.load["q_mvar"] = q0 * (v / v0) ** 2
        pp.runpp(net, tolerance_mva=1e-10, numba=False)
        v_new = net.res_bus.vm_pu.loc[net.load.bus].to_numpy()
        done = np.max(np.abs(v_new - v)) < 1e-12
        v = v_new
        if done:
            break
    return dict(zip(net.bus.name.astype(str), net.res_bus.vm_pu.to_numpy(), strict=True))


def test_no_control_end_voltages_equal_an_independent_power_flow():
    spec = sweep_spec_from_mapping(_data(n_samples=1, strategies=["no_control"]), user_net=True)
    sn, resolved = prepare_sweep_net(spec, net=NET33)
    (sc,) = expand(resolved, net_key=sn.key, ratings=sn.names.ratings)
    assert {type(e) for e in sc.events} == {DGPowerStep, LoadScale}
    assert max(e.t_s for e in sc.events) < 20.0  # 40 s of quiet before the end
    shared = SharedInputs(setup=sn.setup, nets=sn.nets, assessed=sn.assessed,
                          recorded=sn.recorded, oltc=sn.oltc, other_dgs=sn.user.spec.other_dgs)
    res, kpis = simulate_scenario(sc, shared)
    last = res.frame.iloc[-1]
    assert last["t_s"] == 60.0
    ref = _reference_vm(sn.nets["base"], sc.events)
    got = {b: float(last[f"vm_pu:{b}"]) for b in sn.assessed}
    err = max(abs(got[b] - ref[b]) for b in got)
    assert err < V_TOL_PU, err
    # the step moved the voltages by far more than the tolerance (the check has teeth)
    first = res.frame.iloc[0]
    assert max(abs(float(first[f"vm_pu:{b}"]) - ref[b]) for b in got) > 1e3 * V_TOL_PU
    # the KPIs are over the assessed buses of that same run
    cols = [f"vm_pu:{b}" for b in sn.assessed]
    assert kpis["v_max_pu"] == pytest.approx(res.frame[cols].to_numpy().max(), abs=0)


@pytest.mark.slow
def test_simbench_study_case_scales_exactly_by_the_package_factors():
    import simbench

    spec = sweep_spec_from_mapping(_data(operating_points=["base", "hL", "lW"]), user_net=True)
    sn, _ = prepare_sweep_net(spec, net=RURAL)
    assert list(sn.nets) == ["base", "hL", "lW"]
    raw = simbench.get_simbench_net(RURAL.split(":", 1)[1])
    base = sn.nets["base"]
    typ = raw.sgen.set_index("name").loc[base.sgen.name, "type"].astype(str)
    wind = typ.str.contains("Wind").to_numpy()
    pv = typ.str.contains("PV").to_numpy() & ~wind
    n_factors = set()
    for case in ("hL", "lW"):
        lc, net = raw.loadcases.loc[case], sn.nets[case]
        assert list(net.load.name) == list(base.load.name)
        np.testing.assert_array_equal(net.load.p_mw.to_numpy(),
                                      base.load.p_mw.to_numpy() * lc.pload)
        np.testing.assert_array_equal(net.load.q_mvar.to_numpy(),
                                      base.load.q_mvar.to_numpy() * lc.qload)
        f = np.where(wind, lc.Wind_p, np.where(pv, lc.PV_p, lc.RES_p))
        n_factors |= {(case, v) for v in f.tolist()}
        np.testing.assert_array_equal(net.sgen.p_mw.to_numpy(), base.sgen.p_mw.to_numpy() * f)
        assert float(net.ext_grid.vm_pu.iloc[0]) == float(lc.Slack_vm)
    # hL has no generation; lW sets wind, PV and the other sgens apart: the rule is exercised
    assert len({v for c, v in n_factors if c == "lW"}) > 1


@pytest.mark.parametrize(("data", "net", "fragments"), [
    (_data(operating_points=["7am"]), NET33,
     ["operating_points[0]: unknown operating point '7am'", "choose from base"]),
    (_data(operating_points=["hL"]), NET33, ["operating_points[0]", "choose from base"]),
    ({**_data(), "disturbances": [{"kind": "dg_step", "dg": ["DG5"], "final_mw": 0.1,
                                   "t_s": 5}]}, NET33,
     ["disturbances[0].dg[0]: unknown DG 'DG5'", "DG14", "or auto"]),
    ({**_data(), "disturbances": [{"kind": "load_scale", "load": "N32.2", "factor": 2,
                                   "t_s": 5}]}, NET33,
     ["disturbances[0].load: unknown load 'N32.2'", "L24", "or auto"]),
    (_data(strategies=["relay"]), NET33, ["strategies[0]: 'relay' cannot run", "no OLTC"]),
    (_data(strategies=["mpc_scheduled"]), NET33, ["strategies[0]", "not offered in sweeps"]),
    (_data(), str(ROOT / "no_such_net.json"), ["no_such_net.json"]),
    (_data(), "simbench:no-such-code", ["no-such-code"]),
])
def test_bad_sweep_on_a_net_is_one_line(data, net, fragments, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["sweep", str(_write(tmp_path, data)), "--net", net, "--out", str(out),
                 "--no-progress"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith("mvmpc: error: ") and "Traceback" not in lines[0]
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    assert not out.exists()


def test_config_needs_a_net(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("{}\n", encoding="utf-8")
    code = main(["sweep", str(_write(tmp_path, _data(operating_points=["7am"],
                                                     disturbances=[]))),
                 "--config", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--config needs a user's net" in err[0]


def test_net_field_in_the_file_is_relative_to_it(tmp_path):
    (tmp_path / "n.json").write_bytes(Path(NET33).read_bytes())
    spec = sweep_spec_from_mapping({**_data(), "net": "n.json"})
    sn, _ = prepare_sweep_net(spec, base_dir=tmp_path)
    assert sn.text == str(tmp_path / "n.json")


def test_a_named_identified_mpc_is_identified_once_at_base(tmp_path):
    from mvmpc.studies.sweep import sweep

    spec = sweep_spec_from_mapping(_data(n_samples=1, strategies=["mpc_exact"]), user_net=True)
    res = sweep(spec, tmp_path / "o", net=NET33, serial=True, report=False)
    assert res.status == "complete" and res.counts["ok"] == 1
    doc = json.loads((tmp_path / "o" / SWEEP_JSON).read_text(encoding="utf-8"))
    key = doc["network"]["key"]
    info = doc["provenance"]["model_files"]["pf"]
    assert info["operating_point"] == "base" and info["file"] == f"model_pf_base_{key}.npz"
    assert (tmp_path / "o" / info["file"]).is_file()
