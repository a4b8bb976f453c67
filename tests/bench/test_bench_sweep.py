"""The sweep throughput benchmark: result shape, ratios to the named 1-worker baseline and the
determinism check across modes (no timed assertions)."""

import math

import pytest

from mvmpc.bench.sweep import bench_spec, bench_sweep, format_bench_sweep


def test_bench_spec_is_a_valid_small_sweep():
    spec = bench_spec(5, 60.0)
    assert spec.n_samples == 5 and spec.plant == "quasi_static"
    assert spec.disturbances[0].t_s.uniform == [10.0, 30.0]


@pytest.mark.slow
def test_bench_sweep_serial_and_one_worker(tmp_path):
    res = bench_sweep(n_samples=2, duration_s=30.0, workers=(1,),
                      strategies=("no_control", "qu_eu"), folder=tmp_path)
    modes = {m["mode"]: m for m in res["modes"]}
    assert list(modes) == ["serial (no Dask)", "Dask, 1 worker"]
    for m in modes.values():
        assert m["scenarios"] == 4 and m["ok"] == 4
        assert m["per_min_run"] == pytest.approx(60.0 * 4 / m["run_s"])
        assert m["total_s"] >= m["run_s"] > 0
    assert res["ratio_vs_1_worker"]["Dask, 1 worker"] == 1.0
    assert math.isfinite(res["ratio_vs_1_worker"]["serial (no Dask)"])
    assert modes["Dask, 1 worker"]["n_workers"] == 1
    assert res["identical_kpis"] is True
    text = format_bench_sweep(res)
    assert "| serial (no Dask) |" in text and "| Dask, 1 worker |" in text
    assert "identical across modes: yes" in text
