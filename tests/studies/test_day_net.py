"""``mvmpc day --net simbench:CODE``: a SimBench day in closed loop against pandapower and the
simbench package's own profiles, the worst-day pick against screen's ranking, the CLI errors."""

from __future__ import annotations

import copy
import datetime as dt
import json
import warnings

import numpy as np
import pandapower as pp
import pandas as pd
import pytest

from mvmpc.cli import main
from mvmpc.network.sources import load_source
from mvmpc.network.user_config import load_control_config
from mvmpc.scenarios.simbench_profiles import ProfileError, simbench_year
from mvmpc.studies.day import run_day
from mvmpc.studies.day_net import NET_DAY_STRATEGIES, parse_date, prepare_net_day
from mvmpc.studies.screen import screen_profiles

SPEC = "simbench:1-MV-rural--0-sw"
BUSY = dt.date(2016, 7, 25)  # the year's largest reverse-flow day (mvmpc screen)
START_H = 12.0  # its noon: PV ramping, the largest export


@pytest.fixture(scope="module")
def loaded():
    src = load_source(SPEC)
    user = load_control_config(None, src.net)
    return src, user, simbench_year(src.raw, label=SPEC)


@pytest.fixture(scope="module")
def noon(loaded):
    src, user, year = loaded
    nd = prepare_net_day(src, user, date=BUSY, strategies=("no_control",), hours=0.5,
                         start_h=START_H, year=year)
    return nd, run_day("no_control", nd.ctx)


def _package_instant(raw, when: pd.Timestamp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Loads' P, Q and sgens' P (MW, Mvar) at ``when``: the rated value x the relative profile
    the element names, read from ``net.profiles`` (the package's definition)."""
    lt = raw.profiles["load"]
    rt = raw.profiles["renewables"]
    k = int(np.flatnonzero(pd.to_datetime(lt.time, format="%d.%m.%Y %H:%M") == when)[0])
    assert (pd.to_datetime(rt.time, format="%d.%m.%Y %H:%M") == when).iloc[k]
    lp = np.array([raw.load.at[i, "p_mw"] * lt.at[k, f"{raw.load.at[i, 'profile']}_pload"]
                   for i in raw.load.index])
    lq = np.array([raw.load.at[i, "q_mvar"] * lt.at[k, f"{raw.load.at[i, 'profile']}_qload"]
                   for i in raw.load.index])
    sp = np.array([raw.sgen.at[i, "p_mw"] * rt.at[k, str(raw.sgen.at[i, "profile"])]
                   for i in raw.sgen.index])
    return lp, lq, sp


def _runpp(raw, lp, lq, sp, v0=None):
    """runpp on the SimBench net as shipped (its switches, twin transformers and phase shift
    handled by pandapower itself), constant-power loads. With ``v0`` (each load bus's voltage
    at the start) the loads follow the plant's documented model, P constant current and Q
    constant impedance relative to v0: the constant-power flow repeated with each load at
    ``lp V / v0``, ``lq (V / v0)^2`` of the last solution until V stops moving (pandapower's own
    constant-current loads are not used: behind the shipped 150-degree transformer they give a
    different solution, ~1e-3 p.u. at the start, where every model must agree)."""
    net = copy.deepcopy(raw)
    net.sgen["p_mw"], net.sgen["q_mvar"] = np.maximum(sp, 0.0), 0.0  # clipped, as the drive
    v = v0
    for _ in range(30):
        r = 1.0 if v0 is None else v / v0
        net.load["p_mw"], net.load["q_mvar"] = lp * r, lq * r**2
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pp.runpp(net, tolerance_mva=1e-11, numba=False)
        if v0 is None:
            return net
        v_new = net.res_bus.vm_pu.loc[raw.load.bus].to_numpy()
        if np.max(np.abs(v_new - v)) < 1e-11:
            return net
        v = v_new
    raise AssertionError("the reference load iteration did not converge")


def test_no_control_noon_equals_runpp_at_the_quarter_hours(loaded, noon):
    """The plant's voltages at 12:00, 12:15, 12:30 against runpp on the shipped net with that
    quarter hour's package values. Tolerance 1e-8 p.u. at the start (both solve the same
    equations) and 5e-6 p.u. after: the loads are set exactly, but the DGs follow their P
    reference through a 1-s lag and the reference is held for the 2-s step, so each DG's P
    trails the profile by its change over ~3 s at the noon ramp (measured: 1.3e-6 p.u. at 12:15,
    6e-7 at 12:30). The loads' voltage dependence moves the voltages by 1.6e-5 p.u. at 12:30, so
    the tolerance tells the documented load model from constant power (checked below)."""
    src, _, _ = loaded
    _, res = noon
    raw = src.raw
    assert res.kpis["status"] == "ok"
    frame = res.frame
    t0 = pd.Timestamp(BUSY) + pd.Timedelta(hours=START_H)
    start = _runpp(raw, *_package_instant(raw, t0))
    v0 = start.res_bus.vm_pu.loc[raw.load.bus].to_numpy()
    mv = raw.bus.index[(raw.bus.vn_kv > 1) & (raw.bus.vn_kv <= 36)]
    names = [str(raw.bus.at[i, "name"]) for i in mv]
    cols = [f"vm_pu:{b}" for b in names if f"vm_pu:{b}" in frame]
    assert len(cols) >= 90
    for minutes in (0, 15, 30):
        net = _runpp(raw, *_package_instant(raw, t0 + pd.Timedelta(minutes=minutes)), v0=v0)
        want = dict(zip(net.bus.name.astype(str), net.res_bus.vm_pu, strict=True))
        row = frame.loc[np.isclose(frame.t_s, 60.0 * minutes)].iloc[0]
        got = row[cols].to_numpy(float)
        ref = np.array([want[c.removeprefix("vm_pu:")] for c in cols])
        err = np.max(np.abs(got - ref))
        assert err < (1e-8 if minutes == 0 else 5e-6), (minutes, err)
    # the voltage dependence of the loads is larger than the tolerance (not a vacuous test)
    plain = _runpp(raw, *_package_instant(raw, t0 + pd.Timedelta(minutes=30)))
    got = frame.loc[np.isclose(frame.t_s, 1800.0)].iloc[0]
    d = [abs(got[c] - plain.res_bus.vm_pu[plain.bus.name.astype(str) == c[6:]].iloc[0])
         for c in cols]
    assert max(d) > 1e-5


def test_no_control_dg_power_follows_the_package_profile(loaded, noon):
    """Every recorded sgen P at a quarter hour is the package's value there, up to the lag."""
    src, _, _ = loaded
    _, res = noon
    raw = src.raw
    frame = res.frame
    t0 = pd.Timestamp(BUSY) + pd.Timedelta(hours=START_H)
    for minutes in (15, 30):
        _, _, sp = _package_instant(raw, t0 + pd.Timedelta(minutes=minutes))
        row = frame.loc[np.isclose(frame.t_s, 60.0 * minutes)].iloc[0]
        got = np.array([row[f"p_mw:{n}"] for n in raw.sgen.name])
        rating = raw.sgen.sn_mva.to_numpy(float)
        assert np.max(np.abs(got - np.maximum(sp, 0.0)) / rating) < 5e-3


def test_net_day_context_is_compare_s_set_up(loaded, noon):
    _, user, _ = loaded
    nd, res = noon
    assert nd.ctx.setup == user.setup
    assert set(nd.ctx.assessed) <= set(nd.ctx.recorded)
    assert len(nd.ctx.assessed) == 94  # the MV buses, slack (HV) excluded
    assert res.kpis["v_max_bus"] in nd.ctx.assessed
    assert nd.ctx.fixed_references and nd.info["references"]["rule"] == "none needed"


def test_worst_day_is_the_top_of_screen_s_ranking(loaded):
    src, user, year = loaded
    nd = prepare_net_day(src, user, worst_day=True, strategies=("no_control",), hours=0.1,
                         year=year)
    res = screen_profiles(src.net, year, label=SPEC)
    top = res.voltage_ranking().iloc[0]
    assert nd.date == pd.Timestamp(top.date).date()
    assert res.worst_reason in nd.date_rule


def test_default_strategies_and_refusals(loaded):
    src, user, year = loaded
    nd = prepare_net_day(src, user, date=BUSY, hours=0.1, year=year)
    assert nd.strategies == NET_DAY_STRATEGIES  # the rural net has an OLTC: relay included
    with pytest.raises(ValueError, match=r"mpc_scheduled cannot run.*four hours"):
        prepare_net_day(src, user, date=BUSY, strategies=("mpc_scheduled",), hours=0.1,
                        year=year)
    with pytest.raises(ProfileError, match="2016-01-01 to 2016-12-31"):
        prepare_net_day(src, user, date=dt.date(2023, 7, 1), hours=0.1, year=year)
    with pytest.raises(ValueError, match="exactly one"):
        prepare_net_day(src, user, date=BUSY, worst_day=True, year=year)
    with pytest.raises(ProfileError, match="end of the day"):
        prepare_net_day(src, user, date=BUSY, start_h=23.0, hours=2.0, year=year)


def test_parse_date():
    assert parse_date("2016-02-29") == dt.date(2016, 2, 29)
    for bad in ("2016-13-01", "2016-2-3", "yesterday", "2016-02-30"):
        with pytest.raises(ValueError, match="YYYY-MM-DD"):
            parse_date(bad)


@pytest.mark.parametrize("argv, msg", [
    (["--net", SPEC, "--date", "2016-13-01"], "not a date in the form YYYY-MM-DD"),
    (["--net", SPEC], "exactly one of --date YYYY-MM-DD or --worst-day"),
    (["--net", SPEC, "--date", "2016-07-01", "--worst-day"], "exactly one of"),
    (["--date", "2016-07-01"], "need --net simbench:CODE"),
    (["--worst-day"], "need --net simbench:CODE"),
    (["--net", SPEC, "--worst-day", "--seed", "3"], "--seed"),
    (["--net", "pandapower:cigre_mv", "--date", "2016-07-01"], "no time series"),
    (["--net", SPEC, "--date", "2023-07-01"], "not in the profiles, which cover 2016-01-01"),
])
def test_cli_errors_are_one_line_exit_2(tmp_path, capsys, argv, msg):
    assert main(["day", "--out", str(tmp_path / "d"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("mvmpc: error:") and msg in err[-1]
    assert "Traceback" not in "\n".join(err)


@pytest.mark.slow
def test_cli_day_net_end_to_end(tmp_path, capsys):
    out = tmp_path / "noon"
    assert main(["day", "--net", SPEC, "--date", BUSY.isoformat(), "--start-h", "12",
                 "--hours-of-day", "0.25", "--strategies", "no_control,mpc",
                 "--out", str(out)]) == 0
    info = json.loads((out / "day.json").read_text())
    assert info["status"] == "complete"
    assert info["date"] == "2016-07-25" and info["date_rule"] == "--date: given"
    assert "PCHIP" in info["profile"]["interpolation"]
    assert info["network"]["source"]["net"] == SPEC
    assert info["setup"]["manipulated_dgs"] and len(info["setup"]["assessed_buses"]) == 94
    kpis = pd.read_csv(out / "day_kpis.csv")
    assert list(kpis.strategy) == ["no_control", "mpc"] and set(kpis.status) == {"ok"}
    knots = pd.read_parquet(out / "profile.parquet")
    assert len(knots) == 2  # 12:00 and 12:15
    for f in ("day.png", "report.html", "report.md", "summary.json",
              "mpc/timeseries.parquet", "mpc/timeseries.csv"):
        assert (out / f).exists(), f


@pytest.mark.slow
def test_identified_mpc_runs_on_its_model_and_one_opf_at_the_day_s_start(loaded):
    """A named identified-model MPC: model identified on the plant at the day's start, one OPF
    there, its references held all day (no four hours to interpolate)."""
    from pathlib import Path

    from mvmpc.control.opf import opf_references

    src, _, year = loaded
    cfg = Path(__file__).resolve().parents[2] / "examples" / "simbench" / "config.yaml"
    user = load_control_config(cfg, src.net)
    nd = prepare_net_day(src, user, date=dt.date(2016, 11, 30), strategies=("mpc_paper",),
                         hours=0.1, start_h=3.0, year=year)
    ctx = nd.ctx
    assert ctx.model is not None and set(ctx.opf_pf) == {"base"}
    assert ctx.model.output_names == user.setup.controlled_nodes
    res = run_day("mpc_paper", ctx)
    assert res.kpis["status"] == "ok" and res.reference_updates == 0
    want = opf_references(ctx.net, ctx.setup).v_ref_pu  # the OPF of the day's start net
    for node in ctx.setup.controlled_nodes:
        col = res.frame[f"v_ref:{node}"].to_numpy(float)
        np.testing.assert_allclose(col, want[node], atol=1e-9)
