"""Network sources and net preparation: SimBench and mv_oberrhein load as shipped, and the power
flow of the prepared net equals pandapower's ``runpp`` on the net as its package gives it."""

from __future__ import annotations

import copy
import itertools
import pathlib
import warnings

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pandas as pd
import pytest
import simbench

from mvmpc.network.arrays import network_arrays
from mvmpc.network.powerflow import solve_power_flow
from mvmpc.network.sources import load_source, parse_net_spec

RURAL = "simbench:1-MV-rural--0-sw"
SEMIURB = "simbench:1-MV-semiurb--0-sw"
FUTURE_MVLV = "simbench:1-MVLV-comm-5.401-1-sw"  # comm MV grid, one LV grid, storage


@pytest.fixture(scope="module")
def sources():
    return {spec: load_source(spec) for spec in (RURAL, SEMIURB)}


def _runpp(net):
    net = copy.deepcopy(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(net, init="dc", tolerance_mva=1e-11, max_iteration=30, numba=False)
    return net


def _vm_by_name(net):
    return dict(zip(net.bus.name.astype(str), net.res_bus.vm_pu.to_numpy(float), strict=True))


@pytest.mark.parametrize("spec", [RURAL, SEMIURB])
def test_simbench_prepared_net_has_runpp_voltages_of_the_shipped_net(sources, spec):
    src = sources[spec]
    shipped = _vm_by_name(_runpp(src.raw))  # pandapower fuses the switches itself
    prepared = _vm_by_name(_runpp(src.net))
    arr = network_arrays(src.net)
    own = dict(zip(arr.bus_names, solve_power_flow(arr).vm_pu, strict=True))
    assert set(prepared) < set(shipped)  # the fused buses are gone, nothing else
    assert len(shipped) - len(prepared) == len(src.fused_buses) == 2
    for name in prepared:
        assert abs(prepared[name] - shipped[name]) < 1e-6, name
        assert abs(own[name] - shipped[name]) < 1e-6, name
    steps = {s.name for s in src.steps}
    assert {"bus_bus_switches", "parallel_transformers", "numeric_columns",
            "phase_shift"} <= steps
    assert len(src.net.trafo) == 1 and int(src.net.trafo.parallel.iloc[0]) == 2
    for col in ("min_p_mw", "max_p_mw"):
        assert src.net.sgen[col].dtype == float and src.raw.sgen[col].dtype == object
    assert (src.net.trafo.shift_degree == 0.0).all() and (src.raw.trafo.shift_degree == 150).all()


def test_opf_runs_on_a_prepared_simbench_grid(sources):
    """As shipped, runopp fails on SimBench ("ufunc 'isnan' not supported", then PIPS diverges
    with the 150-degree shift); prepared, the loss-minimising OPF is solved on the band."""
    from mvmpc.control.opf import opf_references
    from mvmpc.network.user_config import control_config_from_mapping

    src = sources[RURAL]
    big = src.net.sgen.sort_values("sn_mva", ascending=False).name.astype(str).tolist()[:3]
    user = control_config_from_mapping({"manipulated_dgs": big}, src.net, net_label=RURAL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = opf_references(user.net, user.setup)
    assert res.status == "optimal", res.message
    assert all(0.9 - 1e-6 <= v <= 1.1 + 1e-6 for v in res.v_mv_pu.values())


def test_merged_twin_transformers_tap_like_both_units(sources):
    src = sources[RURAL]
    prep = copy.deepcopy(src.net)
    prep.trafo["tap_pos"] = 4.0
    twins = copy.deepcopy(src.raw)
    twins.trafo["tap_pos"] = 4.0
    twins.trafo["tap_changer_type"] = "Ratio"  # both units tapped, as one OLTC group
    a, b = _vm_by_name(_runpp(prep)), _vm_by_name(_runpp(twins))
    moved = _vm_by_name(_runpp(src.net))
    mv = "MV1.101 Bus 15"
    assert abs(a[mv] - moved[mv]) > 0.04  # four 1.5-% steps on the HV side lower the MV side
    assert max(abs(a[n] - b[n]) for n in a) < 1e-9


def test_phase_shifting_group_power_flow_matches_runpp():
    net = pp.create_empty_network()
    hv = pp.create_bus(net, 110.0, name="HV")
    buses = [pp.create_bus(net, 20.0, name=f"B{i}") for i in range(3)]
    pp.create_ext_grid(net, hv, vm_pu=1.02)
    pp.create_transformer(net, hv, buses[0], "25 MVA 110/20 kV", name="T")
    assert float(net.trafo.shift_degree.iloc[0]) == 150.0
    for a, b in itertools.pairwise(buses):
        pp.create_line(net, a, b, 3.0, "NA2XS2Y 1x185 RM/25 12/20 kV")
    pp.create_load(net, buses[2], 3.0, 1.0, name="L")
    pp.create_sgen(net, buses[1], 1.0, 0.0, sn_mva=1.2, name="G")
    with pytest.raises(pp.LoadflowNotConverged):  # the shipped defaults: flat start, 10 iter.
        pp.runpp(copy.deepcopy(net), init="flat", calculate_voltage_angles=True, numba=False)
    ref = _vm_by_name(_runpp(net))
    arr = network_arrays(net)
    res = solve_power_flow(arr)
    assert res.converged
    for name, v in zip(arr.bus_names, res.vm_pu, strict=True):
        assert abs(v - ref[name]) < 1e-8


def test_study_case_is_simbench_own_rule():
    src = load_source(RURAL + "@lW")
    raw = copy.deepcopy(src.raw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = simbench.get_absolute_values(raw, profiles_instead_of_study_cases=False)
    for table, col in (("load", "p_mw"), ("load", "q_mvar"), ("sgen", "p_mw")):
        got = src.net[table].set_index("name")[col]
        want = ref[(table, col)].loc["lW"]
        want.index = src.raw[table].name.loc[want.index]
        np.testing.assert_allclose(got.loc[want.index].to_numpy(float), want.to_numpy(float),
                                   rtol=1e-12, atol=1e-12)
    assert float(src.net.ext_grid.vm_pu.iloc[0]) == float(ref[("ext_grid", "vm_pu")].loc["lW"]
                                                          .iloc[0])


@pytest.mark.parametrize("scenario", ["load", "generation"])
def test_mv_oberrhein_source_is_pandapowers_builder(scenario):
    """mvmpc reads mv_oberrhein without the builder's closing power flow: same tables."""
    from mvmpc.network.content import net_fingerprint
    from mvmpc.network.sources import _mv_oberrhein

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = pn.mv_oberrhein(scenario=scenario)
    own = _mv_oberrhein(scenario)
    for key in ("bus", "line", "trafo", "load", "sgen", "ext_grid", "switch"):
        pd.testing.assert_frame_equal(own[key], ref[key], check_exact=True)
    assert net_fingerprint(own) == net_fingerprint(ref)


def test_mv_oberrhein_as_shipped():
    # both substations: every external grid a slack, the power flow is pandapower's
    both = load_source("pandapower:mv_oberrhein")
    assert len(both.net.ext_grid) == 2 and len(both.net.bus) == 179
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        whole = pn.mv_oberrhein()
    ref = _vm_by_name(_runpp(whole))
    arr = network_arrays(both.net)
    assert len(arr.slacks) == 2
    own = dict(zip(arr.bus_names, solve_power_flow(arr).vm_pu, strict=True))
    assert max(abs(own[n] - ref[n]) for n in own) < 1e-6
    with warnings.catch_warnings():  # pandapower's own builder warns about its old data
        warnings.simplefilter("ignore")
        parts = pn.mv_oberrhein(separation_by_sub=True)
    for k, part in enumerate(parts):
        src = load_source(f"pandapower:mv_oberrhein:sub{k}")
        assert set(src.net.bus.name) == set(part.bus.name)
        assert set(src.net.sgen.name) == set(part.sgen.name)
        # scenario 'load': every sgen at scaling 0, folded into P = 0
        assert (src.net.sgen.scaling == 1.0).all() and (src.net.sgen.p_mw == 0.0).all()
        ref = _vm_by_name(_runpp(part))
        arr = network_arrays(src.net)
        own = dict(zip(arr.bus_names, solve_power_flow(arr).vm_pu, strict=True))
        assert max(abs(own[n] - ref[n]) for n in own) < 1e-6


def test_mv_oberrhein_plant_starts_without_nan():
    from mvmpc.plant.simulator import Plant

    src = load_source("pandapower:mv_oberrhein:sub0")
    dg = str(src.net.sgen.name.iloc[0])
    plant = Plant(src.net, initial_pf={dg: 0.95})  # Q = -P tan(phi) / scaling was 0/0
    assert np.all(np.isfinite(plant.measure().vm_pu))


def test_parse_net_spec_forms(tmp_path):
    s = parse_net_spec("simbench:1-MV-rural--0-sw@lW:sub0")
    assert (s.kind, s.name, s.case, s.substation, s.base) == (
        "simbench", "1-MV-rural--0-sw", "lW", 0, "simbench:1-MV-rural--0-sw@lW")
    s = parse_net_spec("pandapower:mv_oberrhein:sub1")
    assert (s.kind, s.name, s.case, s.substation) == ("pandapower", "mv_oberrhein", None, 1)
    odd = tmp_path / "odd@name:sub2.json"
    odd.write_text("{}")
    s = parse_net_spec(str(odd))  # an existing file is always that file
    assert (s.kind, s.name, s.case, s.substation) == ("file", str(odd), None, None)
    s = parse_net_spec("nets/a.json:sub1")
    assert (s.kind, s.name, s.substation) == ("file", "nets/a.json", 1)


def test_operating_point_that_breaks_the_power_flow_is_one_config_error():
    from mvmpc.network.user_config import ConfigError, control_config_from_mapping

    src = load_source("pandapower:cigre_mv")
    with pytest.raises(ConfigError, match=r"operating_point: .*does not converge"):
        control_config_from_mapping({"operating_point": {"loads": 10.0}}, src.net,
                                    net_label="pandapower:cigre_mv")


def test_a_pandapower_net_read_again_is_a_fresh_build():
    """pandapower's builders run once per process: every read equals the builder's net and is
    the caller's own copy."""
    from pandapower.toolbox import nets_equal

    from mvmpc.network.sources import _pandapower_net

    spec = parse_net_spec("pandapower:cigre_mv")
    first = _pandapower_net(spec)
    first.load.loc[first.load.index[0], "p_mw"] = 99.0  # the caller's copy, changed in place
    first.switch["closed"] = True
    again = _pandapower_net(spec)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fresh = pn.create_cigre_network_mv(with_der="pv_wind")
    assert again is not first and again.load is not first.load
    assert nets_equal(again, fresh, check_only_results=False)
    assert not nets_equal(first, fresh, check_only_results=False)


def test_simbench_future_mv_lv_grid_has_runpp_voltages_of_the_shipped_net():
    """A future-scenario MV/LV code: storage units (pandapower's PQ model of them), a zero-rated
    wind sgen, twin HV/MV transformers and one LV grid behind its own MV/LV transformer.
    pandapower's power flow of the net as shipped against the prepared net's (the storage units
    its loads) and mvmpc's own power flow, on every bus, the LV ones included."""
    src = load_source(FUTURE_MVLV)
    st = src.raw.storage[src.raw.storage.in_service.astype(bool)]
    assert len(st) == 61 and len(src.net.storage) == 0
    steps = {s.name: s.detail for s in src.steps}
    assert steps["storage_as_loads"].startswith("61 storage unit(s)")
    assert "'MV4.101 MV SGen 7'" in steps["zero_rated_sgens"]
    assert len(src.net.sgen) == len(src.raw.sgen) - 1
    loads = src.net.load.set_index("name")
    for _, row in st.iterrows():  # each unit a load at its bus, with its P and Q
        assert loads.at[row["name"], "p_mw"] == row.p_mw and loads.at[row["name"], "q_mvar"] == 0
        bus = src.raw.bus.name[row.bus]
        assert src.net.bus.name[loads.at[row["name"], "bus"]] == src.fused_buses.get(bus, bus)
    shipped = _vm_by_name(_runpp(src.raw))
    prepared = _vm_by_name(_runpp(src.net))
    arr = network_arrays(src.net)
    own = dict(zip(arr.bus_names, solve_power_flow(arr).vm_pu, strict=True))
    without = copy.deepcopy(src.raw)
    without.storage["in_service"] = False
    dropped = _vm_by_name(_runpp(without))
    assert max(abs(dropped[n] - shipped[n]) for n in prepared) > 1e-3  # the units matter
    lv = set(src.net.bus.name[src.net.bus.vn_kv < 1.0])
    assert len(lv) > 100 and set(prepared) < set(shipped) and lv <= set(prepared)
    for name in prepared:
        assert abs(prepared[name] - shipped[name]) < 1e-6, name
        assert abs(own[name] - shipped[name]) < 1e-6, name
    hv_mv = src.net.trafo[src.net.trafo.vn_hv_kv > 100]
    assert len(hv_mv) == 1 and int(hv_mv.parallel.iloc[0]) == 2
    assert len(src.net.trafo) == len(src.raw.trafo) - 1  # the MV/LV one kept


def test_simbench_codes_are_the_mv_and_mv_lv_grids():
    from mvmpc.network.io import NetworkFileError
    from mvmpc.network.sources import simbench_codes, simbench_mv_codes

    codes = simbench_codes()
    assert len(simbench_mv_codes()) == 24 and len(codes) == 24 + 96
    assert set(simbench_mv_codes()) < set(codes)
    assert all(c.startswith(("1-MV-", "1-MVLV-")) for c in codes)
    every = set(simbench.collect_all_simbench_codes())
    assert {c for c in every if c.startswith("1-MVLV-")} <= set(codes)
    with pytest.raises(NetworkFileError, match="not an MV grid"):
        load_source("simbench:1-HV-mixed--0-sw")


def test_a_closed_bus_bus_switch_with_an_impedance_is_the_branch_runpp_makes_of_it(tmp_path):
    """Step 7 fuses an ideal closed bus-bus switch and keeps one with ``z_ohm > 0``: pandapower's
    power flow makes the latter a branch (``switch_rx_ratio``), and so does the plant's."""
    from mvmpc.network.topology import feeder_ends

    net = pp.from_json(str(pathlib.Path(__file__).parents[1] / "bad_inputs" / "configs"
                           / "net.json"))
    far = pp.create_bus(net, 12.66, name="B34")
    pp.create_switch(net, int(net.bus.index[17]), far, et="b", closed=True, z_ohm=8.0,
                     name="reactor")
    pp.create_load(net, far, 0.4, 0.2, name="L34")
    twin = pp.create_bus(net, 12.66, name="B35")  # fused into bus index 5 by an ideal switch
    pp.create_switch(net, int(net.bus.index[5]), twin, et="b", closed=True, name="coupler")
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    src = load_source(str(path))
    assert list(src.net.switch.name[src.net.switch.et == "b"]) == ["reactor"]
    assert src.fused_buses == {"B35": str(net.bus.name.iloc[5])}
    assert "kept as branches" in {s.name: s.detail for s in src.steps}["bus_bus_switches"]
    ref = _vm_by_name(_runpp(net))
    arr = network_arrays(src.net)
    own = dict(zip(arr.bus_names, solve_power_flow(arr).vm_pu, strict=True))
    assert set(own) == set(ref) - {"B35"}
    for name, v in own.items():
        assert abs(v - ref[name]) < 1e-8, name
    assert ref[str(net.bus.name.iloc[17])] - ref["B34"] > 0.005  # the switch's drop matters
    assert far in feeder_ends(src.net)


def test_unnamed_and_shared_names_are_named_by_table_and_index(tmp_path):
    """Step 0: pandapower's create_* leave elements unnamed; a user's net runs without renaming
    anything by hand, and a name two elements share is told apart."""
    from mvmpc.network.user_config import load_control_config

    net = pp.from_json(str(pathlib.Path(__file__).parents[1] / "bad_inputs" / "configs"
                           / "net.json"))
    net.bus["name"] = None
    net.bus.loc[7, "name"] = "bus 3"  # taken: the generated name of bus 3 gets a suffix
    net.load.loc[[2, 5], "name"] = "shop"
    net.load.loc[6, "name"] = "  "
    net.sgen["name"] = None
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    src = load_source(str(path))
    bus, load = src.net.bus.name, src.net.load.name
    assert bus.at[0] == "bus 0" and bus.at[7] == "bus 3" and bus.at[3] == "bus 3 #2"
    assert (load.at[2], load.at[5], load.at[6]) == ("shop (load 2)", "shop (load 5)", "load 6")
    assert load.drop(index=[2, 5, 6]).equals(net.load.name.drop(index=[2, 5, 6]))
    assert list(src.net.sgen.name) == [f"sgen {i}" for i in net.sgen.index]
    step = {s.name: s.detail for s in src.steps}["names"]
    assert "bus: 32 unnamed" in step and "load: 1 unnamed and 2 sharing a name" in step
    assert not bus.duplicated().any() and not load.duplicated().any()
    ref = _runpp(net)  # the same net: its voltages by index
    arr = network_arrays(src.net)
    vm = solve_power_flow(arr).vm_pu
    assert np.abs(vm - ref.res_bus.vm_pu.loc[arr.bus_index].to_numpy()).max() < 1e-8
    cfg = load_control_config(None, str(path))
    assert set(cfg.setup.controlled_nodes) <= set(bus)


def test_pandapower_controllers_are_dropped_and_listed(tmp_path):
    from pandapower.control import DiscreteTapControl

    net = pp.from_json(str(pathlib.Path(__file__).parents[1] / "bad_inputs" / "configs"
                           / "net.json"))
    hv = pp.create_bus(net, 110.0, name="HV")
    net.ext_grid.loc[:, "bus"] = hv
    t = pp.create_transformer(net, hv, int(net.bus.index[0]), "25 MVA 110/20 kV", name="T1")
    net.trafo.loc[t, "vn_lv_kv"] = 12.66
    DiscreteTapControl(net, t, vm_lower_pu=0.99, vm_upper_pu=1.01)
    DiscreteTapControl(net, t, vm_lower_pu=0.98, vm_upper_pu=1.02, in_service=False)
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    src = load_source(str(path))
    step = {s.name: s.detail for s in src.steps}["controllers"]
    assert step.startswith("1 in service dropped: DiscreteTapControl of trafo")
    assert step.endswith("; 1 out of service")
    assert len(src.net.controller) == 0 and len(src.raw.controller) == 2


def test_the_conversion_a_refused_gen_names_makes_a_net_that_runs(tmp_path):
    """The refusal of a gen names pandapower's replace_gen_by_sgen; the net it makes runs."""
    import pandapower.toolbox as tb

    from mvmpc.network.io import NetworkFileError

    corpus = pathlib.Path(__file__).parents[1] / "bad_inputs" / "networks" / "foreign_gen.json"
    with pytest.raises(NetworkFileError, match="replace_gen_by_sgen"):
        load_source(str(corpus))
    net = pp.from_json(str(corpus))
    tb.replace_gen_by_sgen(net)
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    src = load_source(str(path))
    assert "PV bus" in set(src.net.sgen.name) and len(src.net.gen) == 0
