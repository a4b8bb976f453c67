"""The branches the control set-up's topology sees, against pandapower's own graph of the net
(``pandapower.topology.create_nxgraph`` with its switches respected)."""

from __future__ import annotations

import copy
import os
import warnings
from collections import Counter

import pandapower as pp
import pandapower.networks as pn
import pandapower.topology as top
import pytest

from mvmpc.network import benchmark_net
from mvmpc.network.topology import closed_branches


def _benchmark_with_switches() -> pp.pandapowerNet:
    """The 7am benchmark with an open line switch, a closed transformer switch, an open one on
    an out-of-service line and two bus-bus switches (one closed to a new bus, one open)."""
    net = benchmark_net("7am")
    line = net.line.index[2]
    pp.create_switch(net, int(net.line.at[line, "from_bus"]), line, et="l", closed=False)
    pp.create_switch(net, int(net.trafo.hv_bus.iloc[0]), net.trafo.index[0], et="t", closed=True)
    net.line.loc[net.line.index[5], "in_service"] = False
    pp.create_switch(net, int(net.line.at[net.line.index[5], "to_bus"]), net.line.index[5],
                     et="l", closed=False)
    new = pp.create_bus(net, vn_kv=20.0, name="spare")
    pp.create_switch(net, int(net.line.at[line, "to_bus"]), new, et="b", closed=True)
    pp.create_switch(net, int(net.line.at[line, "to_bus"]), int(net.bus.index[3]), et="b",
                     closed=False)
    return net


NAMES = ["benchmark", "benchmark, switches", "mv_oberrhein", "mv_oberrhein, 40 opened",
         "cigre_mv"]


@pytest.fixture(scope="module")
def nets() -> dict[str, pp.pandapowerNet]:
    """The nets of :data:`NAMES`."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # the builder's file (the builder itself adds a power flow, which JIT-compiles)
        oberrhein = pp.from_json(os.path.join(pp.pp_dir, "networks", "mv_oberrhein.json"))
        cigre = pn.create_cigre_network_mv(with_der="pv_wind")  # S1-S3 open: a radial net
    opened = copy.deepcopy(oberrhein)
    opened.switch.loc[opened.switch.index[:40], "closed"] = False
    return {"benchmark": benchmark_net("7am"), "benchmark, switches": _benchmark_with_switches(),
            "mv_oberrhein": oberrhein, "mv_oberrhein, 40 opened": opened, "cigre_mv": cigre}


@pytest.mark.parametrize("name", NAMES)
def test_closed_branches_are_pandapowers_graph(nets, name):
    net = nets[name]
    lines, trafos = closed_branches(net)
    g = top.create_nxgraph(net, respect_switches=True, include_impedances=False,
                           include_dclines=False, include_trafo3ws=False, include_tcsc=False,
                           include_vsc=False, include_line_dc=False)
    on = set(net.bus.index[net.bus.in_service.astype(bool)])
    want_lines: list[tuple[int, tuple[int, int]]] = []
    want_trafos: list[tuple[int, tuple[int, int]]] = []
    for u, v, (kind, idx) in g.edges(keys=True):
        if not (u in on and v in on):
            continue
        if kind == "trafo":
            want_trafos.append((int(idx), (int(u), int(v))))
        elif u != v:  # a line or a closed bus-bus switch
            want_lines.append(((0 if kind == "line" else 1, int(idx)), (int(u), int(v))))

    def unordered(pairs):
        return Counter(frozenset(p) for p in pairs)

    assert unordered(lines) == unordered(p for _, p in want_lines)
    assert unordered(trafos) == unordered(p for _, p in want_trafos)
    # in table order (the lines, then the bus-bus switches), each as its table writes it
    assert [frozenset(p) for p in lines] == [frozenset(p) for _, p in sorted(want_lines)]
    expected = [(int(net.line.at[i, "from_bus"]), int(net.line.at[i, "to_bus"]))
                for (k, i), _ in sorted(want_lines) if k == 0]
    assert lines[:len(expected)] == expected
    assert trafos == [(int(net.trafo.at[i, "hv_bus"]), int(net.trafo.at[i, "lv_bus"]))
                      for i, _ in sorted(want_trafos)]
    if name == "benchmark, switches":  # the case actually has something to leave out
        assert len(lines) == len(net.line) - 2 + 1 and len(trafos) == len(net.trafo)


@pytest.mark.parametrize("how", ["switch", "out_of_service"])
@pytest.mark.parametrize("reverse", [False, True])
def test_distance_along_a_closed_line_not_a_shorter_parallel_one_that_is_open(how, reverse):
    """Two lines join A and B, 3.0 km closed and 1.0 km open (a switch, or out of service, in
    either direction): B is 3.0 km from the slack, and an impedance beside an open line is 0 km
    (the open line's length used to count: lengths were taken from every line by bus pair)."""
    from mvmpc.network.topology import distances_km

    net = pp.create_empty_network()
    a, b, c = (pp.create_bus(net, 20.0, name=n) for n in "ABC")
    pp.create_ext_grid(net, a)
    std = "NA2XS2Y 1x185 RM/25 12/20 kV"
    pp.create_line(net, a, b, 3.0, std)
    short = pp.create_line(net, b, a, 1.0, std) if reverse else pp.create_line(net, a, b, 1.0, std)
    far = pp.create_line(net, b, c, 2.0, std)
    pp.create_impedance(net, b, c, 0.01, 0.01, 10.0)
    for line in (short, far):
        if how == "switch":
            pp.create_switch(net, b, line, "l", closed=False)
        else:
            net.line.loc[line, "in_service"] = False
    d = distances_km(net)
    assert d == {a: 0.0, b: 3.0, c: 3.0}
