"""Topology, names and the paper's steady-state facts of the benchmark (pandapower runpp)."""

import copy

import numpy as np
import pandapower as pp
import pytest

from mvmpc.conventions import q_from_pf
from mvmpc.network import HOURS, benchmark_net, control_setup
from mvmpc.network import benchmark as bm
from mvmpc.network.benchmark import OLTC_NAME


def _runpp(net):
    net = copy.deepcopy(net)
    pp.runpp(net, numba=False, tolerance_mva=1e-10, max_iteration=30)
    return net


def _vm(net, names):
    by = net.res_bus.vm_pu.copy()
    by.index = net.bus.name.to_numpy()
    return by.loc[list(names)]


def _with_pf(hour, pf, dgs):
    net = benchmark_net(hour)
    m = net.sgen.name.isin(dgs)
    net.sgen.loc[m, "q_mvar"] = q_from_pf(net.sgen.loc[m, "p_mw"], pf)
    return _runpp(net)


@pytest.fixture(scope="module")
def net7():
    return benchmark_net("7am")


def test_counts_and_names(net7):
    mv = [f"N{i:02d}" for i in range(1, 33)]
    assert set(mv) <= set(net7.bus.name)
    assert len(net7.load) == 31 and len(net7.sgen) == 8 and len(net7.line) == 30
    assert len(net7.trafo) == 19
    assert (net7.trafo.name != OLTC_NAME).sum() == 18
    assert list(net7.sgen.name) == [f"DG{i}" for i in range(1, 9)]
    assert {"N27.2", "N32.2", "N03"} <= set(net7.load.name)
    assert net7.bus.vn_kv[net7.bus.name == "N01"].iloc[0] == 132.0
    oltc = net7.trafo[net7.trafo.name == OLTC_NAME].iloc[0]
    assert (oltc.tap_min, oltc.tap_max, oltc.tap_step_percent, oltc.tap_pos) == (-6, 6, 1.5, -3)


def test_feeders(net7):
    mvb = net7.bus[net7.bus.name.str.match(r"^N\d\d$")]
    # the paper counts the busbar N02 with feeder 1: 17 nodes; feeder 2 has 14
    assert (mvb.feeder == 1).sum() + 1 == 17
    assert (mvb.feeder == 2).sum() == 14
    lengths = net7.line.groupby(net7.line.name.str[1]).length_km.sum()
    assert lengths["1"] == pytest.approx(27.0, abs=0.05)
    assert lengths["2"] == pytest.approx(36.9, abs=0.05)
    dgf = dict(zip(net7.sgen.name, net7.bus.feeder.loc[net7.sgen.bus], strict=True))
    assert [dgf[f"DG{i}"] for i in range(1, 9)] == [1, 1, 1, 2, 2, 2, 1, 1]  # Table 2


def test_line_parameters(net7):
    ln = net7.line.set_index("name").loc["D1-17_18"]
    assert ln.length_km == 4
    assert ln.r_ohm_per_km == 0.72
    assert ln.x_ohm_per_km == pytest.approx(2 * np.pi * 50 * 1.389e-3)
    assert ln.c_nf_per_km == pytest.approx(8.3)


@pytest.mark.parametrize("hour", HOURS)
def test_power_flow_converges_with_large_reverse_flow(hour):
    net = _runpp(benchmark_net(hour))
    assert net.converged
    # DG output exceeds load on both feeders: power flows back to the 132 kV grid
    assert net.res_ext_grid.p_mw.iloc[0] < 0


def test_7am_unity_n18_slightly_high():
    cs = control_setup()
    net = _runpp(benchmark_net("7am"))
    vm = _vm(net, cs.controlled_nodes)
    assert 1.10 < vm["N18"] <= 1.12
    others = vm.drop("N18")
    assert others.max() <= 1.10 and others.min() >= 0.90
    assert _vm(net, ["N02"]).iloc[0] == pytest.approx(1.036, abs=0.002)


def test_7am_absorbing_brings_all_in_band():
    cs = control_setup()
    net = _with_pf("7am", 0.9, cs.manipulated_dgs)
    vm = _vm(net, cs.controlled_nodes)
    assert vm.max() <= 1.10 and vm.min() >= 0.90


def test_1am_n18_infeasible_even_at_pf_min():
    cs = control_setup()
    net = _with_pf("1am", cs.pf_min, cs.manipulated_dgs)
    assert _vm(net, ["N18"]).iloc[0] > 1.10


def test_tap_lowers_busbar():
    lo = _runpp(benchmark_net("7am", tap_pos=-3))
    hi = _runpp(benchmark_net("7am", tap_pos=-2))
    d = _vm(hi, ["N02"]).iloc[0] - _vm(lo, ["N02"]).iloc[0]
    assert -0.02 < d < -0.01  # about one 1.5 % step, downwards


def test_bad_hour():
    with pytest.raises(ValueError, match="unknown operating point"):
        benchmark_net("noon")


def test_control_setup_defaults():
    cs = control_setup()
    assert cs.controlled_nodes == ("N03", "N06", "N11", "N14", "N18", "N19", "N21", "N23",
                                   "N27", "N28", "N32")
    assert cs.manipulated_dgs == ("DG4", "DG5", "DG6", "DG7", "DG8")
    assert cs.measured_disturbance_dgs == ("DG1", "DG2", "DG3")
    assert (cs.prediction_horizon, cs.control_horizon, cs.impulse_response_length) == (10, 2, 90)
    with pytest.raises(ValueError, match="both manipulated"):
        cs.with_(measured_disturbance_dgs=("DG4",))
    assert cs.with_(manipulated_dgs=("DG1", "DG4"), measured_disturbance_dgs=()).manipulated_dgs


# ------------------------------------------------------------------ the cache of built nets
def _tables_equal(a, b) -> None:
    import pandas.testing as pdt

    for key in ("bus", "line", "trafo", "load", "sgen", "ext_grid"):
        pdt.assert_frame_equal(a[key], b[key], check_exact=True)
    assert (a.name, a.f_hz, a.sn_mva) == (b.name, b.f_hz, b.sn_mva)


@pytest.mark.parametrize("hour", HOURS)
def test_cached_net_equals_a_fresh_build(hour):
    from mvmpc.network.benchmark import _built_net, data_fingerprint

    # __wrapped__ is the builder without the cache: what every call returned before the cache
    fresh = _built_net.__wrapped__(hour, None, data_fingerprint())
    _tables_equal(benchmark_net(hour), fresh)
    _tables_equal(benchmark_net(hour, tap_pos=2), _built_net.__wrapped__(hour, 2, "x"))


def test_cached_net_is_an_independent_copy():
    from mvmpc.network.tables import read_table

    a = benchmark_net("1pm")
    a.sgen.loc[a.sgen.name == "DG5", "p_mw"] = 99.0
    a.load["p_mw"] = -1.0
    a.bus.loc[0, "name"] = "renamed"
    a["extra"] = 1
    b = benchmark_net("1pm")
    table2 = read_table("dg").set_index("name")
    assert b.sgen.p_mw[b.sgen.name == "DG5"].iloc[0] == table2.at["DG5", "p_1pm_mw"]
    assert (b.load.p_mw >= 0).all() and b.bus.name.iloc[0] == "N01" and "extra" not in b
    assert b is not benchmark_net("1pm")


def test_cache_key_holds_the_data_content(monkeypatch):
    from mvmpc.network import benchmark as bm

    before = bm._built_net.cache_info().misses
    benchmark_net("7am")
    benchmark_net("7am")
    # new data-file content (an edited editable install) means a new build, not the old net
    monkeypatch.setattr(bm, "data_fingerprint", lambda: "edited data files")
    benchmark_net("7am")
    assert bm._built_net.cache_info().misses >= before + 1
    assert bm._built_net.cache_info().hits >= 1


def test_a_build_on_the_kept_empty_network_is_a_build_on_a_fresh_one(monkeypatch):
    """The builds copy one empty network per process (pandapower's is slow to create): the
    nets, as pandapower writes them, are those built on a fresh empty network, and the kept
    one is left empty by the builds."""
    fp = bm.data_fingerprint()
    hours = ("1am", "1pm")
    kept = {h: pp.to_json(bm._built_net.__wrapped__(h, 2, fp)) for h in hours}
    assert pp.to_json(bm._empty_net(50.0)) == pp.to_json(pp.create_empty_network(f_hz=50.0))
    monkeypatch.setattr(bm, "_empty_net", lambda f_hz: pp.create_empty_network(f_hz=f_hz))
    for h in hours:
        assert pp.to_json(bm._built_net.__wrapped__(h, 2, fp)) == kept[h]
