"""The user's control configuration (mvmpc.network.user_config): automatic choices against
hand-checked topology facts, the prepared net against pandapower, errors, fuzzing."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mvmpc.network import benchmark_net
from mvmpc.network.benchmark import OLTC_NAME
from mvmpc.network.io import NetworkFileError
from mvmpc.network.user_config import (
    ConfigError,
    control_config_from_mapping,
    feeder_ends,
    load_control_config,
    read_net,
)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="module")
def case33(make_nets):
    return make_nets.case33bw_with_dgs()


@pytest.fixture(scope="module")
def cigre(make_nets):
    return make_nets.cigre_mv()


# ----------------------------------------------------------------------------- topology facts
def test_feeder_ends_of_case33bw_are_the_four_branch_tails(case33):
    # case33bw: main feeder 0..17, laterals 1-18..21, 2-22..24, 5-25..32; the five tie lines
    # (in_service False) must not count.
    assert feeder_ends(case33) == [17, 21, 24, 32]
    assert feeder_ends(pn.case33bw()) == [17, 21, 24, 32]


def test_feeder_ends_of_cigre_follow_the_open_switches(cigre):
    # CIGRE MV: S1 (line 14 at bus 8), S2 (line 12 at bus 7) and S3 (line 13 at bus 4) are open,
    # so the loops are broken and the feeders end at buses 6, 7, 11 and 14; buses 1 and 12 are
    # the roots (fed by the 110/20 kV transformers), bus 0 is the 110 kV slack.
    assert feeder_ends(cigre) == [6, 7, 11, 14]
    closed = copy.deepcopy(cigre)
    closed.switch["closed"] = True  # every loop closed: a meshed net has fewer ends
    assert feeder_ends(closed) == []


def test_benchmark_feeder_ends_are_n14_n18_n27_n32():
    # Table 7: feeder 1 ends at N18 (with the N14 branch), feeder 2 at N27 and N32.
    net = benchmark_net("7am")
    names = [str(net.bus.at[b, "name"]) for b in feeder_ends(net)]
    assert names == ["N14", "N18", "N27", "N32"]


# ----------------------------------------------------------------------------- auto choices
def test_auto_choices_on_case33bw(case33):
    c = control_config_from_mapping({}, case33)
    s = c.setup
    assert s.manipulated_dgs == ("DG14", "DG18", "DG24", "DG30")
    assert s.measured_disturbance_dgs == ()
    # the DG buses B14, B18, B24, B30 plus the ends B18, B22, B25, B33, in bus order
    assert s.controlled_nodes == ("B14", "B18", "B22", "B24", "B25", "B30", "B33")
    assert (s.v_min_pu, s.v_max_pu, s.pf_min, s.sampling_time_s) == (0.9, 1.1, 0.6, 2.0)
    assert (s.impulse_response_length, s.prediction_horizon, s.control_horizon) == (90, 10, 2)
    assert c.oltc is None and c.busbar is None and c.tap_range is None


def test_auto_choices_on_cigre_take_only_the_big_dg(cigre):
    c = control_config_from_mapping({}, cigre)
    # WKA 7 is 1.5 MVA, the PV units 0.01-0.04 MVA (< 5 % of it): measured disturbances
    assert c.setup.manipulated_dgs == ("WKA 7",)
    assert set(c.setup.measured_disturbance_dgs) == {f"PV {i}" for i in (3, 4, 5, 6, 8, 9, 10, 11)}
    assert c.setup.controlled_nodes == tuple(f"Bus {i}" for i in (3, 4, 5, 6, 7, 8, 9, 10, 11,
                                                                  14))
    assert c.oltc is None  # neither 110/20 kV transformer has a tap changer
    assert "no usable tap changer" in c.info["oltc"]


def test_auto_oltc_on_the_benchmark_and_oltc_null():
    net = benchmark_net("7am")
    c = control_config_from_mapping({}, net)
    assert (c.oltc, c.busbar, c.tap_range) == (OLTC_NAME, "N02", (-6, 6))
    fixed = control_config_from_mapping({"oltc": None}, net)
    assert fixed.oltc is None
    # the plant looks for OLTC_NAME: with oltc null no transformer of the prepared net has it
    assert not (fixed.net.trafo.name == OLTC_NAME).any()
    assert (net.trafo.name == OLTC_NAME).sum() == 1  # the caller's net is untouched


def test_named_oltc_is_renamed_for_the_plant():
    net = benchmark_net("7am")
    net.trafo.loc[net.trafo.name == OLTC_NAME, "name"] = "T1"
    c = control_config_from_mapping({"oltc": "T1"}, net)
    assert c.oltc == "T1" and c.busbar == "N02"
    assert (c.net.trafo.name == OLTC_NAME).sum() == 1
    with pytest.raises(ConfigError, match="has no tap changer"):
        control_config_from_mapping({"oltc": "TR1.05"}, benchmark_net("7am"))


def test_one_oltc_per_substation_on_mv_oberrhein():
    from mvmpc.network.benchmark import OLTC_FLAG, oltc_names
    from mvmpc.network.sources import load_source

    net = load_source("pandapower:mv_oberrhein").net
    c = control_config_from_mapping({"manipulated_dgs": [str(net.sgen.name.iloc[0])]}, net)
    names = ("HV/MV Transformer 0", "HV/MV Transformer 1")
    assert tuple(o.name for o in c.oltcs) == names == oltc_names(c.net)
    assert c.net.trafo[OLTC_FLAG].sum() == 2 and c.oltc == names[0]
    a, b = (set(o.buses) for o in c.oltcs)
    # the two substations' feeders: disjoint, every bus but the two HV buses (the slacks)
    hv = {str(c.net.bus.name.at[int(x)]) for x in c.net.ext_grid.bus}
    assert not a & b and a | b == set(c.net.bus.name) - hv
    assert [o.busbar in o.buses for o in c.oltcs] == [True, True]
    assert [x["name"] for x in c.info["oltcs"]] == list(names)
    # one of them named: that one only, under the plant's name
    one = control_config_from_mapping({"manipulated_dgs": [str(net.sgen.name.iloc[0])],
                                       "oltc": [names[1]]}, net)
    assert one.oltc == names[1] and oltc_names(one.net) == (OLTC_NAME,)


def test_two_tap_changers_on_one_mv_part_are_refused():
    net = benchmark_net("7am")
    tr = net.trafo[net.trafo.name == OLTC_NAME].iloc[0]
    pp.create_transformer_from_parameters(
        net, int(tr.hv_bus), int(tr.lv_bus), sn_mva=float(tr.sn_mva) / 2, vn_hv_kv=tr.vn_hv_kv,
        vn_lv_kv=tr.vn_lv_kv, vkr_percent=tr.vkr_percent, vk_percent=tr.vk_percent,
        pfe_kw=0.0, i0_percent=0.0, tap_side="hv", tap_neutral=0, tap_min=-6, tap_max=6,
        tap_pos=int(tr.tap_pos), tap_step_percent=1.5, tap_changer_type="Ratio",
        name="second")
    with pytest.raises(ConfigError, match="feed the same MV part"):
        control_config_from_mapping({}, net)
    assert control_config_from_mapping({"oltc": "second"}, net).oltc == "second"


# ----------------------------------------------------------------------------- the prepared net
def test_operating_point_scaling_and_plant_start_equal_runpp(cigre):
    from mvmpc.plant import Plant

    c = control_config_from_mapping({"operating_point": {"loads": 0.25, "dgs": 2.0}}, cigre)
    np.testing.assert_allclose(c.net.load.p_mw, 0.25 * cigre.load.p_mw)
    np.testing.assert_allclose(c.net.sgen.sn_mva, 2.0 * cigre.sgen.sn_mva)
    np.testing.assert_allclose(c.net.sgen.p_mw, 2.0 * cigre.sgen.p_mw)
    ref = copy.deepcopy(c.net)
    pp.runpp(ref, numba=False)
    m0 = Plant(c.net).measure()
    vm = ref.res_bus.vm_pu.to_numpy()[[list(ref.bus.name).index(b) for b in m0.bus_names]]
    assert np.max(np.abs(m0.vm_pu - vm)) < 1e-6
    # the documented design point: the wind farm's bus starts just above 1.05 p.u.
    assert 1.05 < float(ref.res_bus.vm_pu[7]) < 1.06


def test_missing_ratings_follow_the_rule(tmp_path, make_nets):
    net = make_nets.case33bw_with_dgs()
    net.sgen["sn_mva"] = net.sgen.sn_mva.astype(float)
    net.sgen.loc[1, "sn_mva"] = math.nan
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    (tmp_path / "c.yaml").write_text("dg_rating: {power_factor: 0.8}\n", encoding="utf-8")
    c = load_control_config(tmp_path / "c.yaml", path)
    assert c.net.sgen.at[1, "sn_mva"] == pytest.approx(0.5 / 0.8)  # DG18: P = 0.5 MW
    assert c.info["filled_ratings"] == {"DG18": pytest.approx(0.625)}
    got, filled = read_net(path)
    assert filled == ["DG18"] and got.sgen.at[1, "sn_mva"] == pytest.approx(0.5 / 0.9)
    net.sgen.loc[1, "p_mw"] = 0.0
    pp.to_json(net, str(path))
    with pytest.raises(NetworkFileError, match="sn_mva"):
        read_net(path)


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize(("content", "field"), [
    ({"bandwidth": 1}, "bandwidth"),
    ({"band_pu": [1.05, 0.95]}, "band_pu"),
    ({"band_pu": [0.95, float("nan")]}, "band_pu[1]"),
    ({"band_pu": "0.9-1.1"}, "band_pu"),
    ({"pf_min": "0.9"}, "pf_min"),
    ({"pf_min": True}, "pf_min"),
    ({"manipulated_dgs": []}, "manipulated_dgs"),
    ({"manipulated_dgs": ["DG14", "DG77"]}, "manipulated_dgs[1]"),
    ({"measured_disturbance_dgs": ["DG99"]}, "measured_disturbance_dgs[0]"),
    ({"controlled_buses": ["B1"]}, "controlled_buses[0]"),
    ({"controlled_buses": ["N18"]}, "controlled_buses[0]"),
    ({"horizons": {"control_horizon": 20}}, "horizons"),
    ({"horizons": {"impulse_response_length": 0}}, "horizons.impulse_response_length"),
    ({"operating_point": {"dgs": 0}}, "operating_point.dgs"),
    ({"operating_point": {"loads": math.inf}}, "operating_point.loads"),
    ({"oltc": "T9"}, "oltc"),
])
def test_bad_content_names_the_field(case33, content, field):
    with pytest.raises(ConfigError) as info:
        control_config_from_mapping(content, case33, label="my.yaml")
    exc = info.value
    assert exc.field == field, str(exc)
    assert str(exc).startswith(f"my.yaml: {field}: ")


def test_file_level_errors(tmp_path, case33):
    p = tmp_path / "c.yaml"
    for text, what in (("band_pu: [0.9\n", "malformed YAML"), ("a: 1\na: 2\n", "duplicate key"),
                       ("- 1\n", "mapping"), (b"\xff\xfe", "UTF-8")):
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        with pytest.raises(ConfigError, match=what) as info:
            load_control_config(p, case33)
        assert str(p) in str(info.value)
    with pytest.raises(ConfigError, match="cannot read"):
        load_control_config(tmp_path / "missing.yaml", case33)
    p.write_text("", encoding="utf-8")  # an empty file: every default
    assert load_control_config(p, case33).setup.manipulated_dgs == ("DG14", "DG18", "DG24",
                                                                    "DG30")


def test_cli_config_without_net_is_a_user_error(capsys):
    from mvmpc.cli import main

    assert main(["compare", "--config", "c.yaml", "--out", "x"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mvmpc: error: --config needs --net") and len(err.splitlines()) == 1
    assert main(["identify", "--net", "n.json", "--hour", "1am", "--out", "m.npz"]) == 2


# ----------------------------------------------------------------------------- fuzzing
_VALUE = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 200) | st.floats(allow_nan=True)
    | st.sampled_from(["auto", "DG14", "B18", "B1", "x", ""]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
        st.sampled_from(["power_factor", "loads", "dgs", "sampling_time_s",
                         "prediction_horizon", "control_horizon", "zz"]), inner, max_size=3),
    max_leaves=8,
)
_KEYS = st.sampled_from(["manipulated_dgs", "measured_disturbance_dgs", "controlled_buses",
                         "band_pu", "pf_min", "pf_max", "horizons", "dg_rating",
                         "operating_point", "oltc", "description", "unknown"])


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(content=st.dictionaries(_KEYS, _VALUE, max_size=4) | _VALUE)
def test_fuzz_the_loader_raises_only_config_error(case33, content):
    try:
        c = control_config_from_mapping(content, case33, label="fuzz.yaml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.yaml: ")
    else:
        assert c.setup.manipulated_dgs and c.setup.controlled_nodes
        assert c.setup.v_min_pu < c.setup.v_max_pu


@pytest.mark.parametrize(("folder", "make"), [("cigre_mv", "cigre_mv"),
                                                ("case33bw", "case33bw_with_dgs")])
def test_checked_in_example_nets_are_what_make_nets_writes(folder, make, make_nets):
    """The README's commands use examples/*/net.json: they must be make_nets.py's nets."""
    saved, _ = read_net(EXAMPLES / folder / "net.json")
    fresh = getattr(make_nets, make)()
    for table, cols in (("bus", ["name", "vn_kv"]), ("line", ["from_bus", "to_bus", "length_km",
                                                                "r_ohm_per_km", "x_ohm_per_km"]),
                        ("load", ["name", "bus", "p_mw", "q_mvar"]),
                        ("sgen", ["name", "bus", "p_mw", "q_mvar", "sn_mva"]),
                        ("ext_grid", ["bus", "vm_pu"])):
        a = saved[table][cols].reset_index(drop=True)
        b = fresh[table][cols].reset_index(drop=True)
        pd.testing.assert_frame_equal(a, b, check_dtype=False, obj=f"{folder} {table}")
