"""A three-winding transformer becomes its star equivalent (:mod:`mvmpc.network.three_winding`)
and a series impedance stays a branch: both against ``runpp`` on the net as given, the HV leg's
tap against the three-winding transformer's own tap, and the topology the control set-up reads."""

from __future__ import annotations

import copy
import warnings

import pandapower as pp
import pandapower.toolbox
import pytest

from mvmpc.network.arrays import network_arrays
from mvmpc.network.io import NetworkFileError
from mvmpc.network.powerflow import solve_power_flow
from mvmpc.network.sources import load_source
from mvmpc.network.topology import (
    feeder_ends,
    network_parts,
    oltc_busbar,
    oltc_candidates,
)


def _net(loss_side: str = "hv") -> pp.pandapowerNet:
    """110/20/10-kV substation as a trafo3w (tap -2 on the HV side, the 10-kV winding at 150
    degrees), a 20-kV feeder ending behind a series reactor (an impedance), a 10-kV feeder."""
    net = pp.create_empty_network()
    hv = pp.create_bus(net, 110.0, name="HV")
    mv0, lv0 = pp.create_bus(net, 20.0, name="MV0"), pp.create_bus(net, 10.0, name="T0")
    pp.create_ext_grid(net, hv, vm_pu=1.02)
    pp.create_transformer3w_from_parameters(
        net, hv, mv0, lv0, 110.0, 20.0, 10.0, 40.0, 25.0, 20.0, vk_hv_percent=11.0,
        vk_mv_percent=7.0, vk_lv_percent=14.0, vkr_hv_percent=0.3, vkr_mv_percent=0.35,
        vkr_lv_percent=0.4, pfe_kw=30.0, i0_percent=0.1, shift_lv_degree=150.0, tap_side="hv",
        tap_neutral=0, tap_min=-9, tap_max=9, tap_step_percent=1.5, tap_pos=-2,
        tap_changer_type="Ratio", name="TR3")
    net.trafo3w["loss_side"] = loss_side
    prev = mv0
    for k in range(1, 6):
        b = pp.create_bus(net, 20.0, name=f"MV{k}")
        pp.create_line(net, prev, b, 3.0, "NA2XS2Y 1x185 RM/25 12/20 kV", name=f"L{k}")
        pp.create_load(net, b, 0.8, 0.2, name=f"LD{k}")
        prev = b
    pp.create_sgen(net, prev, 3.0, 0.0, sn_mva=3.5, name="DG5")
    end = pp.create_bus(net, 20.0, name="MV6")
    pp.create_impedance(net, prev, end, rft_pu=0.05, xft_pu=0.3, sn_mva=10.0, name="Z56")
    pp.create_load(net, end, 0.5, 0.1, name="LD6")
    pp.create_sgen(net, end, 2.0, 0.0, sn_mva=2.5, name="DG6")
    prev = lv0
    for k in range(1, 4):
        b = pp.create_bus(net, 10.0, name=f"T{k}")
        pp.create_line(net, prev, b, 1.5, "NA2XS2Y 1x95 RM/25 6/10 kV", name=f"LT{k}")
        pp.create_load(net, b, 0.6, 0.15, name=f"LT{k}")
        prev = b
    pp.create_sgen(net, prev, 1.5, 0.0, sn_mva=2.0, name="DGT3")
    pp.create_switch(net, lv0, 0, "t3", closed=True, name="CB T0")
    return net


def _runpp_vm(net) -> dict[str, float]:
    net = copy.deepcopy(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(net, init="dc", tolerance_mva=1e-11, max_iteration=30, numba=False)
    return dict(zip(net.bus.name.astype(str), net.res_bus.vm_pu.to_numpy(float), strict=True))


def _as_file(net, tmp_path) -> str:
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    return str(path)


@pytest.mark.parametrize("loss_side", ["hv", "mv"])
def test_star_equivalent_and_impedance_have_runpp_voltages(tmp_path, loss_side):
    net = _net(loss_side)
    src = load_source(_as_file(net, tmp_path))
    assert len(src.net.trafo3w) == 0 and len(src.net.trafo) == 3
    assert "trafo3w_as_trafos" in {s.name for s in src.steps}
    sw = src.net.switch
    assert list(sw.et) == ["t"] and int(sw.element.iloc[0]) in src.net.trafo.index
    assert str(src.net.trafo.at[int(sw.element.iloc[0]), "name"]) == "TR3 (LV)"
    ref = _runpp_vm(net)
    arr = network_arrays(src.net)
    own = dict(zip(arr.bus_names, solve_power_flow(arr).vm_pu, strict=True))
    prepared = _runpp_vm(src.net)
    assert set(ref) < set(own) and set(own) - set(ref) == {"TR3 star point"}
    for name, v in ref.items():
        assert abs(own[name] - v) < 1e-8, name
        assert abs(prepared[name] - v) < 1e-8, name
    # the transformer and the reactor matter: not a net any model of them would match
    assert abs(ref["MV0"] - ref["HV"]) > 0.01 and abs(ref["MV6"] - ref["MV5"]) > 1e-3


def test_hv_leg_taps_like_the_three_winding_transformer(tmp_path):
    net = _net()
    src = load_source(_as_file(net, tmp_path))
    t = src.net.trafo
    (leg,) = t.index[t.name == "TR3 (HV)"]
    for pos in (-9, 0, 4, 9):
        a, b = copy.deepcopy(net), copy.deepcopy(src.net)
        a.trafo3w.loc[0, "tap_pos"] = pos
        b.trafo.loc[leg, "tap_pos"] = pos
        va, vb = _runpp_vm(a), _runpp_vm(b)
        assert max(abs(va[n] - vb[n]) for n in va) < 1e-8, pos
    assert abs(_runpp_vm(a)["MV0"] - _runpp_vm(net)["MV0"]) > 0.05  # 11 steps of 1.5 %


def test_topology_sees_through_the_star_point_and_the_impedance(tmp_path):
    net = load_source(_as_file(_net(), tmp_path)).net
    t = net.trafo
    name = {int(i): str(n) for i, n in net.bus.name.items()}
    (leg,) = t.index[t.name == "TR3 (HV)"]
    assert oltc_candidates(net) == [int(leg)]
    assert name[oltc_busbar(net, int(leg))] == "MV0"  # not the star point
    assert sorted(name[b] for b in feeder_ends(net)) == ["MV6", "T3"]
    assert len(set(network_parts(net).values())) == 1


def test_compare_runs_the_relay_on_the_mv_terminal(tmp_path):
    from mvmpc.network.user_config import load_control_config

    cfg = load_control_config(None, _as_file(_net(), tmp_path))
    (oltc,) = cfg.oltcs
    assert oltc.transformer == "TR3 (HV)" and oltc.busbar == "MV0"
    assert oltc.tap_range == (-9, 9)


@pytest.mark.parametrize(("column", "value", "match"), [
    ("tap_at_star_point", True, "star point is not supported"),
    ("loss_side", "star", "loss_side 'star'"),
    ("vk_mv_percent", float("nan"), "vk_mv_percent must be"),
    ("vk_mv_percent", 30.0, r"HV leg .* triangle rule"),
    ("vkr_lv_percent", 15.0, "vkr_lv_percent .* exceeds"),
])
def test_what_the_star_equivalent_cannot_carry_is_one_line(tmp_path, column, value, match):
    net = _net()
    net.trafo3w.loc[0, column] = value
    with pytest.raises(NetworkFileError, match=match) as err:
        load_source(_as_file(net, tmp_path))
    assert "'TR3'" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("reindex", [False, True])
def test_an_element_at_an_unknown_bus_is_named_with_the_users_bus_indices(tmp_path, reindex):
    # the preparation adds a star-point bus; the message gives the bus table the user wrote,
    # with its own indices (pandapower's need not run from 0 without gaps)
    net = _net()
    n = len(net.bus)
    if reindex:
        pp.toolbox.reindex_buses(net, {int(b): 100 + 2 * int(b) for b in net.bus.index})
    net.sgen.loc[net.sgen.name == "DG6", "bus"] = 999
    with pytest.raises(NetworkFileError, match="unknown bus 999") as err:
        load_source(_as_file(net, tmp_path))
    text = str(err.value)
    assert "sgen 'DG6'" in text and "\n" not in text
    rows = f"{n} rows, indices 100..{100 + 2 * (n - 1)}" if reindex else f"indices 0..{n - 1}"
    assert f"({rows} here)" in text


def test_an_open_switch_at_a_terminal_opens_that_leg(tmp_path):
    net = _net()
    net.switch.loc[0, "closed"] = False
    with pytest.raises(NetworkFileError, match=r"not connected to the external grid.*'T0'"):
        load_source(_as_file(net, tmp_path))


def test_compare_on_a_three_winding_substation_taps_it(tmp_path):
    """End to end on the CLI: the relay and the MPC move the HV leg's tap, the busbar the relay
    regulates is the MV terminal, and the runs start from runpp's voltages of the net as given."""
    import json

    import pandas as pd

    from mvmpc.cli import main

    cfg = tmp_path / "stress.yaml"
    cfg.write_text("band_pu: [0.95, 1.05]\noperating_point: {loads: 0.3, dgs: 2.0}\n",
                   encoding="utf-8")
    net = _net()
    out = tmp_path / "out"
    assert main(["compare", "--net", _as_file(net, tmp_path), "--config", str(cfg), "--quick",
                 "--strategies", "no_control,relay,mpc", "--out", str(out)]) == 0
    rec = json.loads((out / "compare.json").read_text(encoding="utf-8"))
    (oltc,) = rec["network"]["auto"]["oltcs"]
    assert (oltc["transformer"], oltc["busbar"]) == ("TR3 (HV)", "MV0")
    df = pd.read_csv(out / "compare.csv").set_index("strategy")
    assert df.at["no_control", "tap_operations"] == 0
    assert df.at["relay", "tap_operations"] >= 1
    assert (df.osc_window_s == 50.0).all()  # --quick: 800 s -> 200 s, the window 200 s -> 50 s
    # condition (d)'s floor: 1 % of the manipulated DGs' ratings over 200 s (the net's sn_mva,
    # doubled by operating_point.dgs, which scales installed capacity with P)
    assert rec["network"]["auto"]["manipulated_dgs"].endswith(": DG5, DG6, DGT3")
    rated = 2.0 * net.sgen.set_index("name").sn_mva[["DG5", "DG6", "DGT3"]].sum()
    assert df.q_energy_tie_mvarh.to_numpy() == pytest.approx(0.01 * rated * 200.0 / 3600.0)
    # the first sample of the run without control: runpp at the configured operating point
    stressed = copy.deepcopy(net)
    stressed.load[["p_mw", "q_mvar"]] *= 0.3
    stressed.sgen[["p_mw", "q_mvar"]] *= 2.0
    ref = _runpp_vm(stressed)
    ts = pd.read_csv(out / "timeseries" / "auto" / "no_control.csv")
    cols = [c for c in ts.columns if c.startswith("vm_pu:")]
    assert {c[6:] for c in cols} == set(ref) - {"HV"}  # every MV bus, not the star point
    assert max(abs(float(ts[c].iloc[0]) - ref[c[6:]]) for c in cols) < 1e-6


def test_a_tap_changer_on_the_mv_winding_is_modelled_but_no_oltc(tmp_path):
    from mvmpc.network.user_config import load_control_config

    net = _net()
    net.trafo3w.loc[0, "tap_side"] = "mv"
    path = _as_file(net, tmp_path)
    src = load_source(path)
    t = src.net.trafo.set_index("name")
    assert t.at["TR3 (MV)", "tap_pos"] == -2 and t.at["TR3 (HV)", "tap_side"] is None
    ref = _runpp_vm(net)
    arr = network_arrays(src.net)
    own = dict(zip(arr.bus_names, solve_power_flow(arr).vm_pu, strict=True))
    assert max(abs(own[n] - v) for n, v in ref.items()) < 1e-8
    cfg = load_control_config(None, path)
    assert not cfg.oltcs
    assert "HV winding of a three-winding transformer" in cfg.info["oltc"]
