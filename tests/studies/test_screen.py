"""Screening a year: the fast path against a plain pandapower runpp loop, and the rankings."""

from __future__ import annotations

import copy
import datetime as dt
import json
import warnings

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
import simbench

from mvmpc.cli import main
from mvmpc.network.sources import load_source
from mvmpc.scenarios.simbench_profiles import YearProfiles, simbench_year
from mvmpc.studies.screen import screen_profiles

SPEC = "simbench:1-MV-rural--0-sw"


@pytest.fixture(scope="module")
def screened():
    src = load_source(SPEC)
    year = simbench_year(src.raw)
    return src, year, screen_profiles(src.net, year, label=SPEC)


def test_screen_equals_runpp_on_the_shipped_net(screened):
    src, _, res = screened
    raw = copy.deepcopy(src.raw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        av = simbench.get_absolute_values(copy.deepcopy(raw),
                                          profiles_instead_of_study_cases=True)
    assert res.info["not_converged"] == 0
    mv = raw.bus.index[(raw.bus.vn_kv > 1) & (raw.bus.vn_kv <= 36)]
    for k in (0, 4321, 17000, 20000, 35135):  # night, spring, summer noon, ..., the last point
        net = copy.deepcopy(raw)
        net.load["p_mw"] = av[("load", "p_mw")].loc[k, net.load.index].to_numpy()
        net.load["q_mvar"] = av[("load", "q_mvar")].loc[k, net.load.index].to_numpy()
        net.sgen["p_mw"] = av[("sgen", "p_mw")].loc[k, net.sgen.index].to_numpy()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pp.runpp(net, tolerance_mva=1e-10, numba=False)
        vm = net.res_bus.vm_pu.loc[mv]
        row = res.steps.iloc[k]
        assert abs(row.v_max_pu - vm.max()) < 1e-7, k
        assert abs(row.v_min_pu - vm.min()) < 1e-7, k
        assert net.bus.name.loc[vm.idxmax()] == row.v_max_bus or abs(
            vm.max() - vm.sort_values().iloc[-2]) < 1e-7
        assert abs(row.p_grid_mw - float(net.res_ext_grid.p_mw.sum())) < 1e-6, k
        assert abs(row.q_grid_mvar - float(net.res_ext_grid.q_mvar.sum())) < 1e-6, k


def test_days_are_local_dates_and_add_up(screened):
    _, year, res = screened
    assert len(res.days) == 366
    assert int(res.days.points.sum()) == year.n_steps
    dst = res.days.set_index("date").points
    assert dst[dt.date(2016, 3, 27)] == 92 and dst[dt.date(2016, 10, 30)] == 100
    reverse = np.maximum(-res.steps.p_grid_mw.to_numpy(), 0).sum() * 0.25
    assert abs(res.days.reverse_mwh.sum() - reverse) < 1e-6


def _two_bus_net():
    net = pp.create_empty_network()
    a = pp.create_bus(net, 20.0, name="A")
    b = pp.create_bus(net, 20.0, name="B")
    pp.create_ext_grid(net, a, vm_pu=1.0)
    pp.create_line(net, a, b, 10.0, "NA2XS2Y 1x185 RM/25 12/20 kV", name="L")
    pp.create_load(net, b, 0.5, 0.1, name="load")
    pp.create_sgen(net, b, 0.0, 0.0, sn_mva=4.0, name="pv")
    return net


def _vm_at(net, p_sgen):
    n = copy.deepcopy(net)
    n.sgen["p_mw"] = p_sgen
    pp.runpp(n, numba=False)
    return float(n.res_bus.vm_pu.iloc[1])


def test_worst_day_ranking_on_a_synthetic_year():
    """Day 2 has a short high peak (3 MW for 1 h), day 3 a long lower one (2.5 MW for 6 h): the
    violation integral makes day 3 the worst; with a band nothing leaves, the day closest to
    the edge (day 2) is."""
    net = _two_bus_net()
    t = np.arange(np.datetime64("2016-06-01T00:00"), np.datetime64("2016-06-04T00:00"),
                  np.timedelta64(15, "m"))
    p = np.zeros(len(t))
    p[96 + 48: 96 + 52] = 3.0
    p[192 + 40: 192 + 64] = 2.5
    year = YearProfiles(time=t, load_names=("load",), load_p_mw=np.full((len(t), 1), 0.5),
                        load_q_mvar=np.full((len(t), 1), 0.1), sgen_names=("pv",),
                        sgen_p_mw=p[:, None])
    v_hi = _vm_at(net, 2.0)  # both peaks above it, nothing else
    res = screen_profiles(net, year, band=(0.9, v_hi))
    ranked = list(res.voltage_ranking().date)
    assert res.worst_day == dt.date(2016, 6, 3)
    assert ranked == [dt.date(2016, 6, 3), dt.date(2016, 6, 2), dt.date(2016, 6, 1)]
    days = res.days.set_index("date")
    assert days.hours_outside[dt.date(2016, 6, 2)] == 1.0
    assert days.hours_outside[dt.date(2016, 6, 3)] == 6.0
    assert abs(days.v_max_pu[dt.date(2016, 6, 2)] - _vm_at(net, 3.0)) < 1e-8
    assert next(iter(res.reverse_ranking().date)) == dt.date(2016, 6, 3)
    wide = screen_profiles(net, year, band=(0.5, 1.5))
    assert wide.info["points_outside_band"] == 0
    assert wide.worst_day == dt.date(2016, 6, 2)


@pytest.mark.slow
def test_screen_command_writes_tables_plot_and_worst_day(tmp_path, capsys):
    out = tmp_path / "screen"
    assert main(["screen", "--net", SPEC, "--out", str(out), "--top", "3"]) == 0
    text = capsys.readouterr().out
    for f in ("screen.md", "screen_days.csv", "screen_steps.parquet", "screen.png",
              "screen.json"):
        assert (out / f).is_file(), f
    summary = json.loads((out / "screen.json").read_text())
    days = pd.read_csv(out / "screen_days.csv")
    top = days.sort_values(["violation_pu_h", "max_excess_pu"], ascending=False).iloc[0]
    assert summary["worst_day"] == top.date
    assert f"worst day: {top.date}" in text
    assert summary["source"]["preparation"]
