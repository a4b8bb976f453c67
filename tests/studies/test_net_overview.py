"""``mvmpc network --net``: what mvmpc makes of a user's net (mvmpc.studies.net_overview), against
pandapower's power flow on the net as built and distances summed by hand."""

from __future__ import annotations

import copy
import hashlib
import json
import struct
import warnings
from pathlib import Path

import pandapower as pp
import pandas as pd
import pytest

from mvmpc.cli import main
from mvmpc.studies.compare_config import compare_config_from_mapping
from mvmpc.studies.net_overview import format_overview, net_overview, plot_overview

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
PNG = b"\x89PNG\r\n\x1a\n"


def _feeder() -> pp.pandapowerNet:
    """110/20-kV substation, a 20-kV feeder A-B-C-D of 1.5, 2.0 and 0.5 km with a spur B-E of
    1.0 km, loads at B and D, a 3-MW DG at D and a 1-MW DG at E."""
    net = pp.create_empty_network()
    hv = pp.create_bus(net, 110.0, name="HV")
    pp.create_ext_grid(net, hv, vm_pu=1.02)
    a, b, c, d, e = (pp.create_bus(net, 20.0, name=n) for n in "ABCDE")
    pp.create_transformer(net, hv, a, "25 MVA 110/20 kV", name="T1")
    for f, t, km in ((a, b, 1.5), (b, c, 2.0), (c, d, 0.5), (b, e, 1.0)):
        pp.create_line(net, f, t, km, "NA2XS2Y 1x185 RM/25 12/20 kV")
    pp.create_load(net, b, 1.0, 0.3, name="LB")
    pp.create_load(net, d, 0.5, 0.1, name="LD")
    pp.create_sgen(net, d, 3.0, 0.0, sn_mva=3.5, name="DG-D")
    pp.create_sgen(net, e, 1.0, 0.0, sn_mva=1.2, name="DG-E")
    return net


def test_voltages_are_runpp_and_distances_the_line_lengths():
    net = _feeder()
    o = net_overview(compare_config_from_mapping({}, copy.deepcopy(net)))
    ref = copy.deepcopy(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(ref, numba=False, tolerance_mva=1e-10)
    vm = dict(zip(ref.bus.name, ref.res_bus.vm_pu, strict=True))
    assert list(o.buses.index) == list("ABCDE")  # the MV buses; HV is not one
    for bus, row in o.buses.iterrows():
        assert row.vm_pu == pytest.approx(vm[bus], abs=1e-8)
    assert o.buses.dist_km.to_dict() == pytest.approx(
        {"A": 0.0, "B": 1.5, "C": 3.5, "D": 4.0, "E": 2.5})
    # the DG at the feeder end moves it most: manipulated; the other is measured
    assert o.dgs.role.to_dict() == {"DG-D": "manipulated", "DG-E": "measured"}
    assert o.dgs.p_mw.to_dict() == pytest.approx({"DG-D": 3.0, "DG-E": 1.0})
    assert o.sizes["buses"] == 6 and o.sizes["mv_buses"] == 5 and o.sizes["dgs"] == 2
    assert o.sizes["load_p_mw"] == pytest.approx(1.5)
    assert o.grid_p_mw == pytest.approx(float(ref.res_ext_grid.p_mw.sum()), abs=1e-8)
    losses = float(ref.res_line.pl_mw.sum() + ref.res_trafo.pl_mw.sum())
    assert o.losses_mw == pytest.approx(losses, abs=1e-9)
    # power balance: the grid and the DGs supply the loads and the losses
    assert o.grid_p_mw + 4.0 == pytest.approx(1.5 + o.losses_mw, abs=1e-6)
    text = format_overview(o)
    assert "DG-D" in text and "manipulated" in text and "Control set-up:" in text
    lo, hi = o.band_pu
    outside = sum(not lo <= vm[b] <= hi for b in "ABCDE")
    assert f"{outside} of 5 MV buses outside the band" in text


def test_an_open_line_leaves_its_far_end_to_the_other_path(tmp_path):
    net = _feeder()
    # close a loop D-E (0.8 km) and open the line C-D: D is now fed through E
    c, d, e = (int(net.bus.index[net.bus.name == n][0]) for n in "CDE")
    pp.create_line(net, e, d, 0.8, "NA2XS2Y 1x185 RM/25 12/20 kV")
    c_d = int(net.line.index[(net.line.from_bus == c) & (net.line.to_bus == d)][0])
    pp.create_switch(net, d, c_d, "l", closed=False)
    cfg = compare_config_from_mapping({}, net)
    o = net_overview(cfg)
    assert o.buses.dist_km["D"] == pytest.approx(1.5 + 1.0 + 0.8)
    png = plot_overview(o, cfg.net, tmp_path / "p.png")
    data = png.read_bytes()
    assert data[:8] == PNG and struct.unpack(">II", data[16:24])[0] > 500
    assert len(data) > 5_000


def test_cli_network_on_an_example_net(tmp_path, capsys):
    out = tmp_path / "profile.png"
    net_file = EXAMPLES / "case33bw" / "net.json"
    code = main(["network", "--net", str(net_file), "--config",
                 str(EXAMPLES / "case33bw" / "config.yaml"), "--plot", str(out),
                 "--out", str(tmp_path / "ov")])
    text = capsys.readouterr().out
    assert code == 0
    for fragment in ("Net ", "Preparation", "Control set-up:", "manipulated dgs",
                     "Steady state at the operating point", "Controlled buses", "DGs ("):
        assert fragment in text, fragment
    assert out.read_bytes()[:8] == PNG
    # the files: the bus table is runpp's on the file as given (the example's config scales no
    # operating point), the record agrees with it, the DG table has the config's four DGs
    ref = pp.from_json(str(net_file))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(ref, numba=False, tolerance_mva=1e-10)
    vm = dict(zip(ref.bus.name, ref.res_bus.vm_pu, strict=True))
    buses = pd.read_csv(tmp_path / "ov" / "buses.csv").set_index("bus")
    assert len(buses) == len(ref.bus)
    for bus, v in buses.vm_pu.items():
        assert v == pytest.approx(vm[bus], abs=1e-8)
    rec = json.loads((tmp_path / "ov" / "network.json").read_text(encoding="utf-8"))
    assert rec["steady_state"]["v_max_pu"] == pytest.approx(buses.vm_pu.max())
    assert rec["steady_state"]["v_max_bus"] == buses.vm_pu.idxmax()
    assert rec["source"]["net_sha256"] == hashlib.sha256(
        net_file.read_bytes()).hexdigest()
    dgs = pd.read_csv(tmp_path / "ov" / "dgs.csv")
    assert sorted(dgs.dg[dgs.role == "manipulated"]) == ["DG14", "DG18", "DG24", "DG30"]
    assert (tmp_path / "ov" / "profile.png").read_bytes()[:8] == PNG


def test_cli_network_refuses_the_benchmarks_options_with_a_net(capsys):
    code = main(["network", "--net", str(EXAMPLES / "case33bw" / "net.json"), "--hour", "1am"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "--hour" in err and "operating_point" in err
