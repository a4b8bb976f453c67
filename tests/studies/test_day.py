"""The day closed loop: references along the day, KPIs, a 1-hour slice, the CLI."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from mvmpc.cli import main
from mvmpc.network import control_setup
from mvmpc.scenarios.day_profile import DayProfileConfig, build_day_profile
from mvmpc.studies.day import (
    DayReferences,
    FollowDayReferences,
    day_kpis,
    prepare_day,
    run_day,
)

SETUP = control_setup()
NODES, DGS = tuple(SETUP.controlled_nodes), tuple(SETUP.manipulated_dgs)


def _fake_opf(k: float, status: str = "optimal") -> SimpleNamespace:
    return SimpleNamespace(
        status=status,
        v_ref_pu={n: 1.0 + 0.01 * k + 0.001 * i for i, n in enumerate(NODES)},
        pf_ref={d: 1.0 - 0.05 * k for d in DGS},
        q_mvar={d: -0.5 * k for d in DGS},
    )


def _refs(kind: str = "pf") -> DayReferences:
    return DayReferences({"1am": _fake_opf(0), "7am": _fake_opf(1), "1pm": _fake_opf(2),
                          "7pm": _fake_opf(3)}, SETUP, kind)


def test_day_references_hit_each_hour_and_interpolate_between():
    refs = _refs()
    for h, k in ((1.0, 0), (7.0, 1), (13.0, 2), (19.0, 3)):
        v, u = refs.at(h)
        want = _fake_opf(k)
        assert v == pytest.approx(want.v_ref_pu, abs=1e-15)
        assert u == pytest.approx(want.pf_ref, abs=1e-15)
    v, u = refs.at(10.0)  # between 7am (k = 1) and 1pm (k = 2): strictly between, PCHIP
    assert 0.90 < u["DG5"] < 0.95 and 1.01 < v[NODES[0]] < 1.02
    v, u = refs.at(22.0)  # across midnight: between 7pm (k = 3) and 1am (k = 0)
    assert 0.85 < u["DG5"] < 1.0
    _, q = _refs("q").at(13.0)
    assert q["DG7"] == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="missing"):
        DayReferences({"7am": _fake_opf(1)}, SETUP)


class _Inner:
    name, sampling_time_s = "fake", 2.0

    def __init__(self) -> None:
        self.calls: list[tuple[float, dict, dict]] = []
        self.t = 0.0

    def initialise(self, m0):
        return "sp0"

    def set_references(self, v_ref=None, pf_ref=None):
        self.calls.append((self.t, v_ref, pf_ref))

    def step(self, m):
        return "act"


def test_follow_day_references_updates_every_minute():
    inner = _Inner()
    f = FollowDayReferences(inner, _refs(), start_h=12.0, update_s=60.0)
    assert f.initialise(SimpleNamespace(t_s=0.0)) == "sp0"
    for k in range(1, 91):  # 180 s at T = 2 s
        inner.t = 2.0 * k
        assert f.step(SimpleNamespace(t_s=2.0 * k)) == "act"
    assert [c[0] for c in inner.calls] == [0.0, 60.0, 120.0, 180.0]
    v, u = _refs().at(12.0 + 120.0 / 3600.0)
    assert inner.calls[2][1] == v and inner.calls[2][2] == u
    assert f.voltage_references() == _refs().at(12.0 + 180.0 / 3600.0)[0]
    from mvmpc.control.mpc_controller import QModeMPCController

    q_inner = QModeMPCController.__new__(QModeMPCController)
    with pytest.raises(ValueError, match="needs 'q' references"):
        FollowDayReferences(q_inner, _refs("pf"), 0.0)


def test_day_kpis_on_a_hand_computed_frame():
    frame = pd.DataFrame({
        "t_s": [0.0, 2.0, 4.0, 6.0],
        "vm_pu:N02": [1.0, 1.12, 1.0, 0.85],
        "vm_pu:N03": [1.0, 1.05, 1.0, 1.0],
        "q_mvar:DG5": [-3.6, -3.6, -3.6, -3.6],
        "q_mvar:DG1": [0.0, 0.0, 0.0, 0.0],
        "tap_pos": [0, 1, 1, 0],
        "losses_mw": [1.8, 1.8, 1.8, 1.8],
        "eps1": [0.0, 0.0, 0.0, 0.0], "eps2": [0.0, 0.01, 0.0, 0.0],
    })
    k = day_kpis(frame, SETUP, settle_s=5.0)
    assert k["time_outside_s"] == 2.0  # sample 1 outside, counted for its 2-s interval
    # trapezoid of the excursions [0, 0.02, 0, 0.05]: 0.02 + 0.02 + 0.05
    assert k["violation_energy_pus"] == pytest.approx(0.09, abs=1e-12)
    assert k["max_violation_pu"] == pytest.approx(0.05)
    assert k["max_violation_settled_pu"] == pytest.approx(0.05)
    assert day_kpis(frame, SETUP, settle_s=7.0)["max_violation_settled_pu"] == 0.0
    assert (k["v_max_pu"], k["v_max_bus"]) == (1.12, "N02")
    assert k["v_min_hour"] == pytest.approx(6.0 / 3600.0)
    assert k["tap_operations"] == 2
    assert k["dg_q_energy_mvarh"] == pytest.approx(3.6 * 6.0 / 3600.0)
    assert k["dg_q_energy_manip_mvarh"] == pytest.approx(3.6 * 6.0 / 3600.0)
    assert k["losses_mwh"] == pytest.approx(1.8 * 6.0 / 3600.0)
    assert k["slack_time_s"] == 2.0


@pytest.mark.slow
def test_one_hour_around_1pm_mpc_keeps_the_band_where_no_control_does_not():
    prof = build_day_profile(DayProfileConfig(seed=1, start_h=12.5, hours=1.0))
    ctx = prepare_day(prof, ["no_control", "mpc_paper"])
    nc = run_day("no_control", ctx)
    mpc = run_day("mpc_paper", ctx)
    assert nc.kpis["status"] == mpc.kpis["status"] == "ok"
    # unity pf at 1pm: N18 ~1.13 p.u. (README), outside the whole hour
    assert nc.kpis["time_outside_s"] >= 0.99 * 3600.0
    assert nc.kpis["v_max_bus"] == "N18"
    # the MPC brings the band back within minutes and keeps it through the clouds and noise
    late = mpc.frame[mpc.frame["t_s"] >= 600.0]
    vm = late[[c for c in late.columns if c.startswith("vm_pu:") and c != "vm_pu:N01"]]
    assert float(vm.to_numpy().max()) <= SETUP.v_max_pu + 1e-3
    assert mpc.kpis["violation_energy_pus"] < 0.01 * nc.kpis["violation_energy_pus"]
    assert mpc.kpis["fallbacks"] == 0
    # its references followed the day (updated every minute, moving between the hours)
    assert mpc.reference_updates == 61
    vref = mpc.frame[f"v_ref:{NODES[0]}"].to_numpy()
    assert np.ptp(vref) > 0 and np.all(np.isfinite(vref))
    assert mpc.frame["hour"].iloc[-1] == pytest.approx(13.5)


@pytest.mark.slow
def test_cli_day_writes_its_files(tmp_path):
    out = tmp_path / "day"
    rc = main(["day", "--out", str(out), "--strategies", "no_control,cosphi_p",
               "--hours-of-day", "0.1", "--start-h", "12", "--seed", "7"])
    assert rc == 0
    for f in ("day_kpis.csv", "day.json", "summary.json", "report.md", "day.png",
              "report.html", "profile.parquet", "no_control/timeseries.parquet",
              "cosphi_p/timeseries.csv"):
        assert (out / f).is_file(), f
    kpis = pd.read_csv(out / "day_kpis.csv")
    assert list(kpis.strategy) == ["no_control", "cosphi_p"]
    assert (kpis.status == "ok").all()
    info = json.loads((out / "day.json").read_text())
    assert info["status"] == "complete" and info["provenance"]["seed"]["profile"] == 7
    ts = pd.read_parquet(out / "no_control" / "timeseries.parquet")
    assert len(ts) == 181 and math.isclose(ts["hour"].iloc[0], 12.0)
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "run-no_control" in page and "run-cosphi_p" in page  # one section per strategy


@pytest.mark.parametrize("argv,match", [
    (["--strategies", "nope"], "--strategies"),
    (["--hours-of-day", "-1"], "hours"),
    (["--start-h", "25"], "start_h"),
])
def test_cli_day_bad_input_is_one_line(tmp_path, capsys, argv, match):
    rc = main(["day", "--out", str(tmp_path / "x"), *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and match in err
