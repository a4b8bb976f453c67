"""The plant speed benchmark: its pandapower baseline, result dict and table (no timings)."""

import copy
import dataclasses
import json
import math

import numpy as np
import pandapower as pp
import pytest

from mvmpc.bench.plant import (
    bench_plant,
    format_bench_plant,
    pandapower_quasi_static,
)
from mvmpc.network import benchmark_net, control_setup
from mvmpc.plant.events import DGReference, LoadScale
from mvmpc.scenarios.experiments import experiment1_events

NODES = tuple(control_setup().controlled_nodes)


def _direct_runpp(changes_load, changes_dg):
    """runpp on the 7am net with loads scaled and DG powers set by hand (not via the bench code)."""
    net = copy.deepcopy(benchmark_net("7am"))
    for name, f in changes_load.items():
        m = net.load.name == name
        net.load.loc[m, "p_mw"] *= f
        net.load.loc[m, "q_mvar"] *= f
    for name, p in changes_dg.items():
        net.sgen.loc[net.sgen.name == name, "p_mw"] = p
    pp.runpp(net, numba=False)
    return net.res_bus.set_index(net.bus.name).loc[list(NODES), "vm_pu"].to_numpy()


@pytest.mark.slow  # 160 s of the quasi-static plant against pandapower's power flow
def test_quasi_static_matches_direct_runpp_at_event_states():
    # 160 s: the events at 20 s (N32.2 x1.5), 100 s (DG2 -> 1.75 MW), 150 s (N08 x2) have happened
    r = pandapower_quasi_static("7am", 160.0)
    t = np.asarray(r["t_s"])
    vm = np.asarray(r["vm_pu"])
    assert r["n_power_flows"] == 81 and vm.shape == (81, len(NODES))
    assert r["nodes"] == list(NODES)
    assert t[0] == 0.0 and t[-1] == 160.0 and r["simulated_s"] == 160.0
    final = _direct_runpp({"N32.2": 1.5, "N08": 2.0}, {"DG2": 1.75})
    np.testing.assert_allclose(r["final_vm_pu"], final, rtol=0, atol=1e-9)
    np.testing.assert_allclose(vm[-1], final, rtol=0, atol=1e-9)
    # each event is in force from its own sample on, not before
    base = _direct_runpp({}, {})
    after_20 = _direct_runpp({"N32.2": 1.5}, {})
    after_100 = _direct_runpp({"N32.2": 1.5}, {"DG2": 1.75})
    k = {tk: i for i, tk in enumerate(t)}
    np.testing.assert_allclose(vm[k[18.0]], base, atol=1e-9)
    np.testing.assert_allclose(vm[k[20.0]], after_20, atol=1e-9)
    np.testing.assert_allclose(vm[k[98.0]], after_20, atol=1e-9)
    np.testing.assert_allclose(vm[k[100.0]], after_100, atol=1e-9)
    np.testing.assert_allclose(vm[k[148.0]], after_100, atol=1e-9)
    # the events really move the voltages (the comparison is not of identical states)
    assert np.max(np.abs(final - base)) > 1e-3
    assert np.max(np.abs(after_100 - after_20)) > 1e-3


def test_quasi_static_rejects_events_without_table_equivalent_and_bad_horizon():
    with pytest.raises(NotImplementedError, match="DGReference"):
        pandapower_quasi_static("7am", 4.0, events=[DGReference(2.0, "DG4", pf=0.9)])
    with pytest.raises(KeyError, match="nope"):
        pandapower_quasi_static("7am", 4.0, events=[LoadScale(2.0, "nope", 2.0)])
    with pytest.raises(ValueError, match="multiple"):
        pandapower_quasi_static("7am", 3.0)


def _finite_pos(x):
    return isinstance(x, int | float) and math.isfinite(x) and x > 0


def test_bench_plant_short_horizon_keys_numbers_and_table():
    # 40 s: the first event (N32.2 x1.5 at 20 s) has happened and settled
    r = bench_plant(include_andes=False, t_end_s=40.0)
    for key in ("date_utc", "machine", "scenario", "repeats", "mvmpc", "andes", "pandapower",
                "ratios", "cross_check", "max_abs_diff_final_vm_pu"):
        assert key in r, key
    m = r["machine"]
    for key in ("platform", "cpu_count", "python", "versions"):
        assert key in m
    assert m["versions"]["pandapower"] and m["versions"]["numpy"]
    mv = r["mvmpc"]
    for key in ("wall_s", "construct_s", "simulated_s", "real_time_factor", "warmup_s",
                "wall_s_default_loads"):
        assert _finite_pos(mv[key]), (key, mv[key])
    assert mv["simulated_s"] == 40.0 and mv["n_samples"] == 21
    assert mv["real_time_factor"] == pytest.approx(40.0 / mv["wall_s"])
    for key in ("steps", "newton_iterations", "jacobian_updates"):
        assert isinstance(mv["stats"][key], int) and mv["stats"][key] > 0
    # every step of h, but for the time the plant spent at rest (not integrated)
    at_rest = mv["stats"]["rest_s"]
    # the settled start up to the first event is at rest; what follows the event is integrated
    assert 20.0 - 1e-9 <= at_rest <= 36.0
    assert mv["stats"]["steps"] == round((40.0 - at_rest) / mv["step_s"])
    assert "constant power" in mv["load_model"]
    assert "skipped" in r["andes"]
    assert r["ratios"]["andes_wall_over_mvmpc_wall"] is None
    q = r["pandapower"]
    for key in ("wall_s", "simulated_s", "real_time_factor"):
        assert _finite_pos(q[key]), (key, q[key])
    assert q["n_power_flows"] == 21 and isinstance(q["numba"], bool)
    assert _finite_pos(r["ratios"]["pandapower_wall_over_mvmpc_wall"])
    # cross-check: both at the same steady state 20 s after the load step
    cc = r["cross_check"]
    assert cc["s_after_last_event"] == 20.0
    assert r["max_abs_diff_final_vm_pu"] == cc["max_abs_diff_final_vm_pu"]
    assert 0 <= cc["max_abs_diff_final_vm_pu"] < 1e-4
    assert 0 <= cc["max_abs_diff_final_vm_pu_at_plant_pq"] < 1e-7
    json.dumps(r)  # JSON-serialisable

    text = format_bench_plant(r)
    assert "| mvmpc plant |" in text and "| pandapower quasi-static |" in text
    assert "| ANDES 2.0 | – | – | – | skipped:" in text
    assert f"{mv['wall_s']:.3f}" in text and f"{q['wall_s']:.3f}" in text
    ratio = r["ratios"]["pandapower_wall_over_mvmpc_wall"]
    assert f"{ratio:.1f}" in text
    assert f"{cc['max_abs_diff_final_vm_pu']:.2e}" in text
    # a markdown table: header, separator and three rows with the same number of columns
    rows = [ln for ln in text.splitlines() if ln.startswith("|")]
    assert len(rows) == 5 and len({ln.count("|") for ln in rows}) == 1


def test_bench_plant_without_baselines_and_validation():
    r = bench_plant(include_andes=False, include_pandapower=False, t_end_s=4.0, repeats=2)
    assert len(r["mvmpc"]["wall_s_all"]) == 2
    assert "skipped" in r["pandapower"] and math.isnan(r["max_abs_diff_final_vm_pu"])
    assert r["ratios"] == {"andes_wall_over_mvmpc_wall": None,
                           "pandapower_wall_over_mvmpc_wall": None}
    text = format_bench_plant(r)
    assert "| pandapower quasi-static | – | – | – | skipped:" in text
    assert "Cross-check" not in text
    with pytest.raises(ValueError):
        bench_plant(repeats=0)
    with pytest.raises(ValueError):
        bench_plant(include_andes=False, t_end_s=5.0)


def test_experiment1_events_are_all_translatable():
    # every Table 1 event has a pandapower-table equivalent (else the baseline would be unfair)
    events = [dataclasses.replace(e, t_s=0.0) for e in experiment1_events()]
    r = pandapower_quasi_static("7am", 2.0, events=events)
    final = _direct_runpp({"N32.2": 1.5, "N08": 2.0, "N16": 0.5},
                          {"DG2": 1.75, "DG5": 3.75, "DG8": 3.0})
    np.testing.assert_allclose(r["final_vm_pu"], final, atol=1e-9)
