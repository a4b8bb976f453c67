"""The scaling benchmark: replicated network and result shape (no timed assertions)."""

import math

import numpy as np
import pandapower as pp
import pytest

from mvmpc.bench.scale import (
    METRICS,
    bench_scale,
    format_bench_scale,
    plot_bench_scale,
    random_scaled_fir_model,
    replicated_benchmark,
)
from mvmpc.network import benchmark_net


def _vm(net):
    pp.runpp(net, numba=False)
    return net.res_bus.vm_pu.set_axis(net.bus.name)


def test_replicated_benchmark_doubles_feeders_with_unique_names():
    base = benchmark_net("7am")
    net = replicated_benchmark(4)
    n_feeder_buses = int((base.bus.feeder > 0).sum())
    assert len(net.bus) == len(base.bus) + n_feeder_buses
    assert int((net.bus.feeder > 0).sum()) == 2 * n_feeder_buses
    assert len(net.sgen) == 2 * len(base.sgen)
    assert len(net.load) == 2 * len(base.load)
    assert len(net.line) == 2 * len(base.line)
    assert len(net.trafo) == 2 * len(base.trafo) - 1  # one HV/MV transformer
    for table in ("bus", "line", "trafo", "load", "sgen"):
        assert not net[table].name.duplicated().any(), table
    assert set(net.sgen.name) == set(base.sgen.name) | {f"{n}_c1" for n in base.sgen.name}
    hv = net.trafo[net.trafo.name == "TR AT/MT"].iloc[0]
    hv0 = base.trafo[base.trafo.name == "TR AT/MT"].iloc[0]
    assert hv.sn_mva == pytest.approx(2 * hv0.sn_mva)
    assert hv.vk_percent == hv0.vk_percent and hv.vkr_percent == hv0.vkr_percent
    # the copies' first lines leave the busbar N02
    n02 = int(net.bus.index[net.bus.name == "N02"][0])
    from_n02 = net.line[net.line.from_bus == n02].name
    assert set(from_n02) == {"D1-02_03", "D2-02_19", "D1-02_03_c1", "D2-02_19_c1"}


def test_replicated_power_flow_equals_benchmark_by_symmetry():
    v0 = _vm(benchmark_net("7am"))
    v = _vm(replicated_benchmark(4))
    # identical copies on a busbar fed through a transformer of twice the rating: the same
    # voltages (measured: differences of about 1e-14 p.u.; the brief's tolerance is 1e-3)
    assert abs(v["N18"] - v0["N18"]) < 1e-3
    assert abs(v["N18_c1"] - v0["N18"]) < 1e-3
    assert abs(v["N18_c1"] - v["N18"]) < 1e-9
    assert abs(v["N02"] - v0["N02"]) < 1e-9


@pytest.mark.parametrize("n", [0, 3, -2, 2.0])
def test_replicated_benchmark_rejects_bad_sizes(n):
    with pytest.raises(ValueError, match="even integer"):
        replicated_benchmark(n)


def test_random_scaled_fir_model_shape():
    m = random_scaled_fir_model(3, M=20)
    assert m.g.shape == (20, 33, 15)
    assert m.gamma.shape == (20, 33, 18)
    assert np.all(np.isfinite(m.g)) and np.all(m.g >= 0)


def test_bench_scale_small(tmp_path):
    r = bench_scale(sizes=(2, 4), t_sim_s=20, mpc_steps=20)
    rows = r["rows"]
    assert [row["n_feeders"] for row in rows] == [2, 4]
    assert rows[0]["buses"] == 50 and rows[1]["buses"] == 98
    assert rows[1]["dgs"] == 16 and rows[1]["loads"] == 62
    for row in rows:
        for key in (
            "plant_construct_s",
            "plant_wall_s",
            "plant_real_time_factor",
            "plant_s_per_simulated_s",
            "identification_s",
            "mpc_step_median_s",
            "qp_variables",
            "qp_rows",
            *METRICS,
        ):
            assert math.isfinite(row[key]) and row[key] > 0, key
        assert row["identification_skipped"] is None
        assert row["plant_simulated_s"] == pytest.approx(20.0)
    assert rows[0]["qp_variables"] == 12  # the paper's size: Nu nu + 2 = 2 * 5 + 2
    assert rows[0]["qp_rows"] == 12 + 220
    assert rows[1]["qp_variables"] == 22
    assert set(r["exponents"]) == set(METRICS)
    assert all(math.isfinite(a) for a in r["exponents"].values())
    text = format_bench_scale(r)
    assert text.startswith("| feeders |")
    assert text.count("grows like n^") == len(METRICS)
    out = plot_bench_scale(r, tmp_path / "scale.png")
    assert out.stat().st_size > 1000
