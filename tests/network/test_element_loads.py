"""Preparation step 5 (:mod:`mvmpc.network.element_loads`): storage units, motors, asymmetric
loads and wards become the loads (and shunts) pandapower's power flow makes of them; checked
against ``runpp`` on the net as given."""

from __future__ import annotations

import copy
import pathlib
import warnings

import numpy as np
import pandapower as pp
import pytest

from mvmpc.network.arrays import network_arrays
from mvmpc.network.powerflow import solve_power_flow
from mvmpc.network.sources import load_source


def _runpp_vm(net):
    """pandapower's bus voltages (p.u.) of a copy of ``net``, by bus name."""
    net = copy.deepcopy(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(net, init="dc", tolerance_mva=1e-11, max_iteration=30, numba=False)
    return dict(zip(net.bus.name.astype(str), net.res_bus.vm_pu.to_numpy(float), strict=True))


def test_storage_preparation_rules():
    from mvmpc.network.io import NetworkFileError
    from mvmpc.network.prepare import prepare_net

    net = pp.create_empty_network()
    b0, b1 = pp.create_bus(net, 110.0, name="HV"), pp.create_bus(net, 20.0, name="MV")
    b2 = pp.create_bus(net, 20.0, name="MV2")
    pp.create_ext_grid(net, b0)
    pp.create_transformer(net, b0, b1, "25 MVA 110/20 kV")
    pp.create_line(net, b1, b2, 2.0, "NA2XS2Y 1x185 RM/25 12/20 kV")
    pp.create_load(net, b2, 1.0, 0.2, name="L")
    pp.create_storage(net, b2, -0.3, 1.0, q_mvar=0.05, scaling=0.5)  # unnamed
    pp.create_storage(net, b1, 0.4, 1.0, name="off", in_service=False)
    prep = prepare_net(net, "small")
    ld = prep.net.load.set_index("name")
    assert list(ld.index) == ["L", "storage 0"]  # the out-of-service unit is gone
    assert (ld.at["storage 0", "p_mw"], ld.at["storage 0", "q_mvar"]) == (-0.15, 0.025)
    assert "1 out of service dropped" in {s.name: s.detail for s in prep.steps}[
        "storage_as_loads"]
    net.storage.loc[0, "name"] = "L"
    with pytest.raises(NetworkFileError, match="'L' has the name of a load"):
        prepare_net(net, "small")


def test_motors_asymmetric_elements_wards_and_shunts_are_what_runpp_makes_of_them(tmp_path):
    """A motor becomes the PQ load pandapower's power flow makes of it, an asymmetric load (sgen)
    the load (sgen) of its phases' sum, a ward a load and a shunt (preparation step 5); a shunt
    stays a shunt of the admittance matrix: all against runpp on the net as given."""

    net = pp.from_json(str(pathlib.Path(__file__).parents[1] / "bad_inputs" / "configs"
                           / "net.json"))
    pp.create_motor(net, int(net.bus.index[10]), pn_mech_mw=0.5, cos_phi=0.85,
                    efficiency_percent=95.0, loading_percent=80.0, scaling=0.9, name="M1")
    pp.create_motor(net, int(net.bus.index[12]), 0.3, 0.9, name="off", in_service=False)
    pp.create_shunt(net, int(net.bus.index[17]), q_mvar=-0.5, p_mw=0.01, name="cap")
    pp.create_asymmetric_load(net, int(net.bus.index[20]), p_a_mw=0.3, p_b_mw=0.1, p_c_mw=0.2,
                              q_a_mvar=0.05, scaling=0.5, name="single phase")
    pp.create_ward(net, int(net.bus.index[24]), 0.2, 0.1, 0.05, -0.3, name="W")
    pp.create_asymmetric_sgen(net, int(net.bus.index[22]), p_a_mw=0.2, p_b_mw=0.1,
                              q_c_mvar=-0.05, scaling=0.8, sn_mva=0.5, name="1ph PV")
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    src = load_source(str(path))
    ld = src.net.load.set_index("name")
    p = 0.5 / 0.95 * 0.8 * 0.9
    assert ld.at["M1", "p_mw"] == pytest.approx(p, rel=1e-12)
    assert ld.at["M1", "q_mvar"] == pytest.approx(p * np.tan(np.arccos(0.85)), rel=1e-12)
    assert "off" not in ld.index and len(src.net.motor) == 0
    assert "1 out of service dropped" in {s.name: s.detail for s in src.steps}["motors_as_loads"]
    assert ld.at["single phase", "p_mw"] == pytest.approx(0.3, rel=1e-12)  # (0.3 + 0.1 + 0.2) / 2
    assert ld.at["single phase", "q_mvar"] == pytest.approx(0.025, rel=1e-12)
    assert (ld.at["W", "p_mw"], ld.at["W", "q_mvar"]) == (0.2, 0.1)
    sh = src.net.shunt.set_index("name")
    assert (sh.at["W", "p_mw"], sh.at["W", "q_mvar"]) == (0.05, -0.3)
    assert len(src.net.ward) == len(src.net.asymmetric_load) == len(src.net.asymmetric_sgen) == 0
    sg = src.net.sgen.set_index("name")
    assert sg.at["1ph PV", "p_mw"] == pytest.approx(0.24, rel=1e-12)  # (0.2 + 0.1) x 0.8
    assert sg.at["1ph PV", "q_mvar"] == pytest.approx(-0.04, rel=1e-12)
    assert sg.at["1ph PV", "sn_mva"] == 0.5
    ref = _runpp_vm(net)
    arr = network_arrays(src.net)
    own = dict(zip(arr.bus_names, solve_power_flow(arr).vm_pu, strict=True))
    without = copy.deepcopy(net)
    for table in ("motor", "shunt", "asymmetric_load", "ward", "asymmetric_sgen"):
        without[table]["in_service"] = False
    assert max(abs(_runpp_vm(without)[n] - ref[n]) for n in ref) > 0.01  # they matter
    for name, v in own.items():
        assert abs(v - ref[name]) < 1e-8, name
