"""The automatic DG choice by voltage sensitivity and rating (``mvmpc.network.dg_choice``).

The effects come from the network's sensitivities; they are checked against pandapower's own
power flow by finite differences. The rule is checked on a two-substation net built here whose
answer follows from its symmetry: the same feeder behind each substation.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pandapower as pp
import pytest

from mvmpc.network.dg_choice import MAX_CHOSEN, auto_dg_roles, dg_effects
from mvmpc.network.topology import network_parts
from mvmpc.network.user_config import control_config_from_mapping


def _vm(net):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(net, numba=False, tolerance_mva=1e-12, max_iteration=50)
    return dict(zip(net.bus.name.astype(str), net.res_bus.vm_pu.to_numpy(float), strict=True))


def test_effects_are_pandapowers_voltage_changes(make_nets):
    net = make_nets.case33bw_with_dgs()
    dgs = [str(n) for n in net.sgen.name]
    rating = dict(zip(dgs, net.sgen.sn_mva.astype(float), strict=True))
    buses = ["B14", "B18", "B25", "B33"]
    eff = dg_effects(net, dgs, rating, buses, network_parts(net))
    base = _vm(copy.deepcopy(net))
    dq = dp = 1e-3  # MW / Mvar
    for j, d in enumerate(dgs):
        for kind, delta, e in (("q_mvar", dq, eff.e_q), ("p_mw", dp, eff.e_p)):
            moved = copy.deepcopy(net)
            moved.sgen.loc[moved.sgen.name == d, kind] += delta
            vm = _vm(moved)
            for b, bus in enumerate(buses):
                fd = abs(vm[bus] - base[bus]) / delta * rating[d]
                assert e[b, j] == pytest.approx(fd, rel=2e-3, abs=1e-6), (d, bus, kind)


def _two_substations():
    """Two identical substations (110/20 kV, 25 MVA), each with one 6-bus feeder and a 1-MVA
    DG at each of its buses, and a 5-kW unit at substation 0's busbar."""
    net = pp.create_empty_network()
    for s in range(2):
        hv = pp.create_bus(net, 110.0, name=f"HV{s}")
        pp.create_ext_grid(net, hv, vm_pu=1.0, name=f"grid {s}")
        prev = pp.create_bus(net, 20.0, name=f"S{s} busbar")
        pp.create_transformer(net, hv, prev, "25 MVA 110/20 kV", name=f"T{s}")
        for k in range(1, 7):
            b = pp.create_bus(net, 20.0, name=f"S{s} B{k}")
            pp.create_line(net, prev, b, 1.5, "NA2XS2Y 1x95 RM/25 12/20 kV", name=f"L{s}.{k}")
            pp.create_load(net, b, 0.3, 0.1, name=f"Load {s}.{k}")
            pp.create_sgen(net, b, 0.5, sn_mva=1.0, name=f"DG {s}.{k}")
            prev = b
    pp.create_sgen(net, int(net.bus.index[net.bus.name == "S0 B1"][0]), 0.004, sn_mva=0.005,
                   name="tiny")
    net.trafo["shift_degree"] = 0.0
    return net


def test_the_rule_on_two_substations():
    net = _two_substations()
    dgs = [str(n) for n in net.sgen.name]
    rating = dict(zip(dgs, net.sgen.sn_mva.astype(float), strict=True))
    roles = auto_dg_roles(net, dgs, rating)
    manip = roles.manipulated
    # at most MAX_CHOSEN, half from each substation (the same feeder twice), the far ends first
    assert len(manip) == MAX_CHOSEN
    assert sum(d.startswith("DG 0.") for d in manip) == sum(d.startswith("DG 1.") for d in manip)
    assert {f"DG {s}.{k}" for s in (0, 1) for k in (3, 4, 5, 6)} == set(manip)
    # the 5-kW unit moves nothing by 1 mV: neither manipulated nor needed as an input
    assert "tiny" not in manip and "1 mV" in roles.reasons["tiny"]
    assert roles.reasons["tiny"].startswith("measured disturbance")
    # five other DGs: all measured disturbances (at most MAX_CHOSEN)
    assert roles.measured == [d for d in dgs if d not in manip]
    assert set(roles.reasons) == set(dgs)
    assert all(roles.reasons[d].startswith("manipulated: its reactive range moves")
               for d in manip)


def test_auto_config_records_every_choice():
    net = _two_substations()
    c = control_config_from_mapping({}, net)
    assert len(c.setup.manipulated_dgs) == MAX_CHOSEN
    assert [o.name for o in c.oltcs] == ["T0", "T1"]  # the standard type has a tap changer
    assert set(c.info["dg_choice"]) == set(net.sgen.name)
    assert "round-robin over the substations" in c.info["manipulated_dgs"]
    # given manipulated DGs: only the measured disturbances are chosen
    c2 = control_config_from_mapping({"manipulated_dgs": ["DG 0.6", "DG 1.6"]}, net)
    assert c2.setup.manipulated_dgs == ("DG 0.6", "DG 1.6")
    assert len(c2.setup.measured_disturbance_dgs) == MAX_CHOSEN
    assert "tiny" not in c2.setup.measured_disturbance_dgs
    np.testing.assert_equal(sorted(c2.info["dg_choice"]), sorted(set(net.sgen.name) - {
        "DG 0.6", "DG 1.6"}))


@pytest.mark.parametrize("spec", ["pandapower:mv_oberrhein", "simbench:1-MV-rural--0-sw"])
def test_real_nets_get_a_handful_of_dgs_each_with_its_reason(spec):
    import json

    from mvmpc.network.sources import load_source
    from mvmpc.studies.compare_config import compare_config_from_mapping

    net = load_source(spec).net
    on = net.sgen[net.sgen.in_service.astype(bool)]
    dgs = [str(n) for n in on.name]
    assert len(dgs) > 60  # many small DGs: 153 on mv_oberrhein, 102 on SimBench rural
    cc = compare_config_from_mapping({}, net)
    s = cc.setup
    assert 2 <= len(s.manipulated_dgs) <= MAX_CHOSEN
    assert len(s.measured_disturbance_dgs) <= MAX_CHOSEN
    assert not set(s.manipulated_dgs) & set(s.measured_disturbance_dgs)
    # what compare.json records (network.auto): a reason for every in-service DG, JSON-ready
    auto = json.loads(json.dumps(cc.source()["auto"]))
    reasons = auto["dg_choice"]
    assert set(reasons) == set(dgs)
    assert all(reasons[d].startswith("manipulated: ") for d in s.manipulated_dgs)
    assert all(reasons[d].startswith("measured disturbance: ")
               for d in s.measured_disturbance_dgs)
    rest = set(dgs) - set(s.manipulated_dgs) - set(s.measured_disturbance_dgs)
    assert all(reasons[d].startswith("not chosen: ") for d in rest)
    # the manipulated DGs are those with the largest reactive effect on some candidate bus:
    # the largest effect of all belongs to a manipulated DG
    rating = dict(zip(dgs, on.sn_mva.astype(float), strict=True))
    ends = [str(net.bus.name.at[b]) for b in net.bus.index
            if str(net.bus.name.at[b]) in set(s.controlled_nodes)]
    eff = dg_effects(net, dgs, rating, ends, network_parts(net))
    assert dgs[int(np.argmax(eff.e_q.max(axis=0)))] in s.manipulated_dgs
    if spec.endswith("oberrhein"):  # two substations: both get manipulated DGs
        parts = {eff.part[d] for d in s.manipulated_dgs}
        assert len(parts) == 2
