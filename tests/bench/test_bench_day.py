"""``mvmpc bench day`` on a tiny day: the figures are there and consistent (no timed assertion)."""

from __future__ import annotations

import pytest

from mvmpc.bench.day import bench_day, format_bench_day


@pytest.mark.slow
def test_bench_day_small():
    res = bench_day(hours=0.02, strategies=("no_control",), rms_slice_s=8.0)
    assert res["n_steps"] == 37 and res["duration_s"] == pytest.approx(72.0)
    assert res["plant_alone_s"] > 0
    r = res["strategies"]["no_control"]
    assert r["status"] == "ok"
    assert r["ratio_to_plant_alone"] == pytest.approx(r["wall_s"] / res["plant_alone_s"])
    rms = res["rms"]
    assert rms["slice_s"] == 8.0
    assert rms["extrapolated_s"] == pytest.approx(rms["wall_s"] * 72.0 / 8.0)
    text = format_bench_day(res)
    assert "plant alone (baseline)" in text and "closed loop no_control" in text
    assert "RMS plant alone, extrapolated" in text
