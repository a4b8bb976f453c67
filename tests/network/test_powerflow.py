"""The fast fixed-point power flow equals pandapower runpp within 1e-8 p.u."""

import copy

import numpy as np
import pandapower as pp
import pytest

from mvmpc.conventions import q_from_pf
from mvmpc.network import HOURS, benchmark_net
from mvmpc.network.arrays import NetworkModelError, network_arrays
from mvmpc.network.powerflow import solve_power_flow


def _complex_v(net, order):
    r = net.res_bus.loc[order]
    return r.vm_pu.to_numpy() * np.exp(1j * np.deg2rad(r.va_degree.to_numpy()))


def _assert_equals_runpp(net):
    """The fixed-point power flow of ``net`` converges to pandapower's Newton solution."""
    ref = copy.deepcopy(net)
    pp.runpp(ref, numba=False, tolerance_mva=1e-12, max_iteration=50)
    a = network_arrays(net)
    res = solve_power_flow(a)
    assert res.converged
    assert np.max(np.abs(res.v - _complex_v(ref, a.bus_index))) < 1e-8


@pytest.mark.parametrize("hour", HOURS)
@pytest.mark.parametrize("pf", [1.0, 0.8])
def test_matches_runpp(hour, pf):
    net = benchmark_net(hour)
    m = net.sgen.name.isin(["DG4", "DG5", "DG6", "DG7", "DG8"])
    net.sgen.loc[m, "q_mvar"] = q_from_pf(net.sgen.loc[m, "p_mw"], pf)
    _assert_equals_runpp(net)


@pytest.mark.parametrize("tap", [-6, 0, 6])
def test_matches_runpp_other_taps_and_zip(tap):
    net = benchmark_net("1pm", tap_pos=tap)
    # ZIP loads on buses without DGs, where pandapower applies the fractions to the load alone
    dg_buses = set(net.sgen.bus)
    free = ~net.load.bus.isin(dg_buses)
    net.load.loc[free, "const_z_q_percent"] = 100.0
    net.load.loc[free, "const_i_p_percent"] = 60.0
    net.load.loc[free, "const_z_p_percent"] = 20.0
    net.load.loc[net.load.name == "N05", "in_service"] = False
    net.load.loc[net.load.name == "N08", "scaling"] = 1.7
    ref = copy.deepcopy(net)
    pp.runpp(ref, numba=False, tolerance_mva=1e-12, max_iteration=50)
    a = network_arrays(net)
    res = solve_power_flow(a)
    assert np.max(np.abs(res.v - _complex_v(ref, a.bus_index))) < 1e-8


def test_two_slacks_match_runpp():
    """Every external grid is a voltage source: a second one inside a feeder (feeding it from
    two sides; N31 carries no load or DG) gives pandapower's voltages and both grids' powers."""
    net = benchmark_net("7am")
    pp.create_ext_grid(net, int(net.bus.index[net.bus.name == "N31"][0]), vm_pu=1.02,
                       va_degree=-1.0)
    ref = copy.deepcopy(net)
    pp.runpp(ref, numba=False, tolerance_mva=1e-12, max_iteration=50,
             calculate_voltage_angles=True)
    a = network_arrays(net)
    assert len(a.slacks) == 2 and a.slacks[0] == a.slack
    res = solve_power_flow(a)
    assert res.converged
    assert np.max(np.abs(res.v - _complex_v(ref, a.bus_index))) < 1e-8
    s = a.v_slacks * np.conj(a.ybus[a.slacks] @ res.v) * a.base_mva
    np.testing.assert_allclose(s.real, ref.res_ext_grid.p_mw.to_numpy(), atol=1e-7)
    np.testing.assert_allclose(s.imag, ref.res_ext_grid.q_mvar.to_numpy(), atol=1e-7)


def test_rejects_two_slacks_at_one_bus():
    net = benchmark_net("7am")
    pp.create_ext_grid(net, int(net.ext_grid.bus.iloc[0]))
    with pytest.raises(NetworkModelError, match="one bus"):
        network_arrays(net)


def test_unknown_bus_name():
    a = network_arrays(benchmark_net("7am"))
    with pytest.raises(KeyError, match="N99"):
        a.bus_pos("N99")


def test_a_load_at_the_slack_bus_changes_nothing_below_it():
    """A load on the external grid's bus is served by the grid: the compiled iteration skips it
    (it has no place among the non-slack buses) and the solution equals runpp's. (The plants
    refuse such a net with a sentence: they model no device at the slack.)"""
    from mvmpc.network.arrays import NetworkModelError as ModelError
    from mvmpc.plant.quasi_static import QuasiStaticPlant

    net = benchmark_net("7am")
    slack_bus = int(net.ext_grid.bus.iloc[0])
    pp.create_load(net, bus=slack_bus, p_mw=3.0, q_mvar=1.0, name="at slack",
                   const_z_p_percent=100.0)
    _assert_equals_runpp(net)
    with pytest.raises(ModelError, match="external-grid bus"):
        QuasiStaticPlant(net)
