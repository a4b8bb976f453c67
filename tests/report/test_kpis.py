"""KPIs on analytic time series whose values are known by hand."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from mvmpc.network import benchmark_net, control_setup
from mvmpc.report.kpis import (
    OUTSIDE_TOL_PU,
    SLACK_THRESHOLD_PU,
    integrate_abs,
    kpi_table,
    node_feeder,
    nodes_by_feeder,
    run_kpis,
    write_kpis_json,
)

SETUP = control_setup()


def frame(t, volts: dict[str, np.ndarray], **extra) -> pd.DataFrame:
    """A recorder-style frame: ``t_s``, ``vm_pu:<node>`` and any extra columns."""
    t = np.asarray(t, dtype=float)
    d: dict[str, np.ndarray] = {"t_s": t}
    for n, v in volts.items():
        d[f"vm_pu:{n}"] = np.broadcast_to(np.asarray(v, dtype=float), t.shape).copy()
    d["tap_pos"] = np.zeros(t.size, dtype=int)
    for k, v in extra.items():
        d[k.replace("__", ":")] = np.broadcast_to(np.asarray(v, dtype=float), t.shape).copy()
    return pd.DataFrame(d)


def ramp(t, v0, v1):
    t = np.asarray(t, dtype=float)
    return v0 + (v1 - v0) * (t - t[0]) / (t[-1] - t[0])


# --- voltage band ---------------------------------------------------------------------------


@pytest.mark.parametrize("t", [np.arange(0.0, 41.0, 2.0), np.array([0.0, 40.0]),
                               np.array([0.0, 7.0, 33.0, 40.0])])
def test_linear_ramp_through_vmax(t):
    """1.08 -> 1.12 over 40 s: 20 s above 1.1, violation 0.5*20*0.02 = 0.2 p.u.s, whatever the
    sampling (the crossing at 20 s is located inside the sample interval)."""
    k = run_kpis(frame(t, {"N18": ramp(t, 1.08, 1.12)}), nodes=["N18"])
    assert k["time_outside_s"]["N18"] == pytest.approx(20.0, abs=1e-12)
    assert k["time_outside_total_s"] == pytest.approx(20.0, abs=1e-12)
    assert k["violation_integral_pus"] == pytest.approx(0.2, abs=1e-12)
    assert k["max_violation_pu"] == pytest.approx(0.02, abs=1e-12)


def test_time_outside_beyond_the_tolerance_leaves_out_a_voltage_held_on_the_bound():
    """1.08 -> 1.12 over 40 s is beyond 1.1 + 1e-4 from 20.1 s on (19.9 s); a voltage held on
    the bound, 1e-12 above it, is outside by the strict measure all the time and not at all by
    the tolerant one."""
    t = np.arange(0.0, 41.0, 2.0)
    k = run_kpis(frame(t, {"N18": ramp(t, 1.08, 1.12), "N03": 1.1 + 1e-12}),
                 nodes=["N03", "N18"], settle_s=30.0)
    assert OUTSIDE_TOL_PU == 1e-4
    assert k["time_outside_s"]["N03"] == pytest.approx(40.0)
    assert k["time_outside_total_s"] == pytest.approx(40.0)
    assert k["time_outside_beyond_tol_s"] == pytest.approx(19.9, abs=1e-9)
    assert k["time_outside_beyond_tol_after_settle_s"] == pytest.approx(10.0, abs=1e-9)


def test_crossing_inside_a_sample_interval():
    """1.081 -> 1.121 over 40 s sampled every 2 s: crosses at 19 s (mid-interval); the trapezoid
    rule on the samples would give 0.221 p.u.s, the exact answer is 0.5*21*0.021 = 0.2205."""
    t = np.arange(0.0, 41.0, 2.0)
    k = run_kpis(frame(t, {"N18": ramp(t, 1.081, 1.121)}), nodes=["N18"])
    assert k["time_outside_s"]["N18"] == pytest.approx(21.0, abs=1e-9)
    assert k["violation_integral_pus"] == pytest.approx(0.2205, abs=1e-12)


def test_constant_overvoltage():
    t = np.arange(0.0, 101.0, 1.0)
    k = run_kpis(frame(t, {"N18": 1.12, "N03": 1.05}), nodes=["N03", "N18"])
    assert k["violation_integral_pus"] == pytest.approx(2.0, abs=1e-12)
    assert k["violation_integral_per_node_pus"] == pytest.approx({"N03": 0.0, "N18": 2.0})
    assert k["time_outside_s"] == pytest.approx({"N03": 0.0, "N18": 100.0})
    assert k["time_outside_total_s"] == pytest.approx(100.0)
    assert k["max_violation_per_node_pu"]["N03"] == 0.0


def test_undervoltage_and_on_the_bound():
    t = np.arange(0.0, 51.0, 2.0)
    k = run_kpis(frame(t, {"N32": 0.88, "N19": 1.1, "N21": 0.9}), nodes=["N19", "N21", "N32"])
    assert k["violation_integral_pus"] == pytest.approx(0.02 * 50.0, abs=1e-12)
    # exactly on a bound is inside the band
    assert k["time_outside_s"] == pytest.approx({"N19": 0.0, "N21": 0.0, "N32": 50.0})
    assert k["max_violation_pu"] == pytest.approx(0.02)


def test_segment_crossing_the_whole_band():
    """1.15 -> 0.85 in one 30 s interval: 5 s above Ymax, 5 s below Ymin."""
    t = np.array([0.0, 30.0])
    k = run_kpis(frame(t, {"N11": [1.15, 0.85]}), nodes=["N11"])
    assert k["time_outside_s"]["N11"] == pytest.approx(10.0)
    assert k["violation_integral_pus"] == pytest.approx(2 * 0.5 * 5.0 * 0.05)
    assert k["max_violation_pu"] == pytest.approx(0.05)


def test_total_time_is_the_union_over_nodes():
    t = np.array([0.0, 40.0])
    # N03 above on [0, 10), N06 above on (30, 40]: disjoint -> 20 s in total
    k = run_kpis(frame(t, {"N03": [1.11, 1.07], "N06": [1.07, 1.11]}), nodes=["N03", "N06"])
    assert k["time_outside_s"] == pytest.approx({"N03": 10.0, "N06": 10.0})
    assert k["time_outside_total_s"] == pytest.approx(20.0)
    # overlapping within one interval: N03 above on [0, 10), N06 on [0, 20) -> 20 s, not 30 s
    k = run_kpis(frame(t, {"N03": [1.11, 1.07], "N06": [1.12, 1.08]}), nodes=["N03", "N06"])
    assert k["time_outside_total_s"] == pytest.approx(20.0)
    # N03 above all the time, N06 for the last 20 s: union = 40 s, not 60 s
    t = np.arange(0.0, 41.0, 4.0)
    k = run_kpis(frame(t, {"N03": 1.12, "N06": ramp(t, 1.08, 1.12)}), nodes=["N03", "N06"])
    assert k["time_outside_total_s"] == pytest.approx(40.0)
    assert sum(k["time_outside_s"].values()) == pytest.approx(60.0)


def test_per_feeder_totals():
    t = np.array([0.0, 40.0])
    k = run_kpis(frame(t, {"N18": 1.12, "N32": [1.08, 1.12], "N19": 1.0}),
                 nodes=["N18", "N19", "N32"])
    assert k["time_outside_per_feeder_s"] == pytest.approx({"feeder1": 40.0, "feeder2": 20.0})


def test_after_settle_window_interpolates_its_start():
    """1.0 -> 1.2 over 100 s, sampled every 4 s; settle at 62 s (between samples)."""
    t = np.arange(0.0, 101.0, 4.0)
    k = run_kpis(frame(t, {"N14": ramp(t, 1.0, 1.2)}), nodes=["N14"], settle_s=62.0)
    assert k["v_min_after_settle_pu"]["N14"] == pytest.approx(1.124)
    assert k["v_max_after_settle_pu"]["N14"] == pytest.approx(1.2)
    # whole run: above 1.1 from 50 s; after settle: all of [62, 100]
    assert k["time_outside_s"]["N14"] == pytest.approx(50.0)
    assert k["time_outside_after_settle_s"]["N14"] == pytest.approx(38.0)
    assert k["violation_integral_pus"] == pytest.approx(0.5 * 50 * 0.1)
    assert k["violation_integral_after_settle_pus"] == pytest.approx(0.5 * 38 * (0.024 + 0.1))
    assert k["max_violation_after_settle_pu"] == pytest.approx(0.1)


def test_settle_after_the_end_gives_none():
    t = np.arange(0.0, 11.0)
    k = run_kpis(frame(t, {"N03": 1.0}), nodes=["N03"], settle_s=60.0)
    assert k["v_min_after_settle_pu"] == {"N03": None}
    assert k["time_outside_total_after_settle_s"] == 0.0


def test_band_from_setup():
    t = np.array([0.0, 10.0])
    k = run_kpis(frame(t, {"N03": 1.06}), SETUP.with_(v_max_pu=1.05), nodes=["N03"])
    assert k["v_max_pu"] == 1.05
    assert k["violation_integral_pus"] == pytest.approx(0.1)


def test_default_nodes_are_the_controlled_ones_and_missing_are_reported():
    t = np.arange(0.0, 5.0)
    volts = dict.fromkeys(SETUP.controlled_nodes[:-1], 1.0) | {"N02": 1.2}
    k = run_kpis(frame(t, volts))
    assert k["nodes"] == list(SETUP.controlled_nodes[:-1])
    assert k["missing_nodes"] == [SETUP.controlled_nodes[-1]]
    assert k["time_outside_total_s"] == 0.0  # the busbar N02 is not a controlled node
    with pytest.raises(KeyError):
        run_kpis(frame(t, {"N02": 1.0}))


def test_time_must_increase():
    with pytest.raises(ValueError, match="increasing"):
        run_kpis(frame([0.0, 2.0, 2.0], {"N03": 1.0}), nodes=["N03"])


# --- slacks, tap, QP ------------------------------------------------------------------------


def test_tap_operations():
    df = frame(np.arange(5.0), {"N03": 1.0})
    df["tap_pos"] = [0, 0, 1, 1, 0]
    k = run_kpis(df, nodes=["N03"])
    assert (k["tap_operations"], k["tap_steps"]) == (2, 2)
    assert (k["tap_min"], k["tap_max"], k["tap_final"]) == (0, 1, 0)
    df["tap_pos"] = [0, 2, 2, -1, -1]
    k = run_kpis(df, nodes=["N03"])
    assert (k["tap_operations"], k["tap_steps"]) == (2, 5)


def test_slack_time_zero_order_hold_and_threshold():
    """Sampled every 1 s, slacks computed every 2 s (NaN in between) and held."""
    t = np.arange(0.0, 12.0)
    nan = np.nan
    eps1 = [0, nan, 0, nan, 0, nan, 3e-4, nan, 0, nan, 0, nan]
    eps2 = [0, nan, 5e-5, nan, 2e-4, nan, 0, nan, 0.9 * SLACK_THRESHOLD_PU, nan, 1e-3, nan]
    k = run_kpis(frame(t, {"N03": 1.0}, eps1=eps1, eps2=eps2), nodes=["N03"])
    # eps2 > 1e-4 on [4, 6), eps1 on [6, 8), eps2 on [10, 11] (last interval ends at 11 s)
    assert k["slack_time_s"] == pytest.approx(2.0 + 2.0 + 1.0)
    assert k["eps1_max_pu"] == pytest.approx(3e-4)
    assert k["eps2_max_pu"] == pytest.approx(1e-3)
    k = run_kpis(frame(t, {"N03": 1.0}, eps1=eps1, eps2=eps2), nodes=["N03"],
                 slack_threshold_pu=5e-4)
    assert k["slack_time_s"] == pytest.approx(1.0)


def test_slack_below_threshold_everywhere():
    t = np.arange(0.0, 20.0, 2.0)
    k = run_kpis(frame(t, {"N03": 1.0}, eps1=0.0, eps2=0.5e-4), nodes=["N03"])
    assert k["slack_time_s"] == 0.0


def test_qp_statistics():
    t = np.arange(0.0, 7.0)
    nan = np.nan
    df = frame(t, {"N03": 1.0},
               qp_time_s=[1e-3, nan, 3e-3, nan, 2e-3, nan, 10e-3],
               qp_status=[0, nan, 2, nan, 0, nan, -1])
    k = run_kpis(df, nodes=["N03"])
    assert k["qp_solves"] == 4
    assert k["qp_failures"] == 2
    assert k["qp_time_median_s"] == pytest.approx(2.5e-3)
    assert k["qp_time_max_s"] == pytest.approx(10e-3)


def test_open_loop_frame_gives_none_and_is_json():
    t = np.arange(0.0, 10.0)
    k = run_kpis(frame(t, {"N03": 1.0}), nodes=["N03"])
    for key in ("slack_time_s", "eps1_max_pu", "eps2_max_pu", "qp_time_median_s",
                "qp_time_max_s", "qp_failures", "qp_solves", "tracking_mad_pu",
                "tracking_mad_mean_pu", "dg_reactive_energy_mvarh"):
        assert k[key] is None, key
    assert k["tap_operations"] == 0
    json.dumps(k, allow_nan=False)


# --- reactive energy, tracking --------------------------------------------------------------


def test_dg_reactive_energy_exact_through_zero():
    t = np.array([0.0, 1800.0, 3600.0])
    df = frame(t, {"N03": 1.0}, q_mvar__DG4=-1.0, q_mvar__DG5=[-1.0, 0.0, 1.0],
               q_mvar__DG1=5.0)  # DG1 is not manipulated: ignored
    k = run_kpis(df, nodes=["N03"])
    assert k["dg_reactive_energy_per_dg_mvarh"] == pytest.approx({"DG4": 1.0, "DG5": 0.5})
    assert k["dg_reactive_energy_mvarh"] == pytest.approx(1.5)
    # a zero crossing inside the one interval: trapezoid would give 0, exact gives 0.5
    assert integrate_abs([0.0, 3600.0], [-1.0, 1.0]) == pytest.approx(1800.0)


def test_columns_at_once_equal_each_column_alone():
    # the KPIs take every node (DG, reference) in one array pass: each column's integral must be
    # exactly what that column alone gives, in C and in F order, with gaps and band crossings
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.1, 3.0, 400))
    y = 1.0 + 0.08 * np.sin(np.outer(t, rng.uniform(0.01, 0.2, 6))) + rng.normal(0, 0.01, (400, 6))
    y[rng.random(y.shape) < 0.03] = np.nan
    for a in (np.ascontiguousarray(y), np.asfortranarray(y)):
        got = integrate_abs(t, a - 1.0)
        assert got.shape == (6,)
        assert [float(g) for g in got] == [integrate_abs(t, a[:, j] - 1.0) for j in range(6)]
    nodes = ["N03", "N06", "N09", "N18", "N19", "N32"]
    k = run_kpis(frame(t, dict(zip(nodes, y.T, strict=True))), nodes=nodes, settle_s=100.0)
    # a node's KPIs do not depend on the others (its sums over samples are added row after
    # row among several nodes, pairwise alone: equal to round-off)
    for j, n in enumerate(nodes):
        alone = run_kpis(frame(t, {n: y[:, j]}), nodes=[n], settle_s=100.0)
        assert k["max_violation_per_node_pu"][n] == alone["max_violation_per_node_pu"][n]
        for key in ("time_outside_s", "violation_integral_per_node_pus",
                    "time_outside_after_settle_s"):
            assert k[key][n] == pytest.approx(alone[key][n], rel=1e-13, abs=1e-15), (key, n)
    per_feeder = {}
    for f, ns in nodes_by_feeder(nodes).items():
        sub = run_kpis(frame(t, {n: y[:, nodes.index(n)] for n in ns}), nodes=ns)
        per_feeder[f"feeder{f}"] = sub["time_outside_total_s"]
    assert k["time_outside_per_feeder_s"] == per_feeder
    assert len(per_feeder) == 2 and min(per_feeder.values()) > 0
    assert integrate_abs(t[:1], y[:1]).tolist() == [0.0] * 6


def test_tracking_over_the_last_100_s():
    t = np.arange(0.0, 301.0, 2.0)
    v = np.where(t < 150.0, 1.08, 1.03)  # large deviation early, 0.01 in the final window
    df = frame(t, {"N03": v, "N06": ramp(t, 1.0, 1.03)}, v_ref__N03=1.02, v_ref__N06=1.02)
    k = run_kpis(df, nodes=["N03", "N06"])
    assert k["tracking_mad_pu"]["N03"] == pytest.approx(0.01)
    # N06: v - ref goes linearly from -0.01 (at 200 s) to +0.01 (at 300 s): mean |.| = 0.005
    assert k["tracking_mad_pu"]["N06"] == pytest.approx(0.005)
    assert k["tracking_mad_mean_pu"] == pytest.approx(0.0075)
    k = run_kpis(df, nodes=["N03", "N06"], tracking_window_s=10.0)
    assert k["tracking_mad_pu"]["N06"] == pytest.approx(0.5 * (0.009 + 0.01))


# --- helpers --------------------------------------------------------------------------------


def test_node_feeder_matches_the_benchmark():
    bus = benchmark_net("7am").bus
    for name, feeder in zip(bus["name"], bus["feeder"], strict=True):
        if name.startswith(("N", "LV")):
            assert node_feeder(name) == int(feeder), name
    assert nodes_by_feeder(SETUP.controlled_nodes) == {
        1: ["N03", "N06", "N11", "N14", "N18"],
        2: ["N19", "N21", "N23", "N27", "N28", "N32"],
    }
    assert node_feeder("X1", {"X1": 2}) == 2
    with pytest.raises(ValueError):
        node_feeder("X1")


def test_kpi_table_and_json(tmp_path):
    t = np.arange(0.0, 101.0, 1.0)
    runs = {"a": run_kpis(frame(t, {"N18": 1.12}), nodes=["N18"]),
            "b": run_kpis(frame(t, {"N18": 1.0}), nodes=["N18"])}
    tab = kpi_table(runs)
    assert list(tab.index) == ["a", "b"]
    assert tab.loc["a", "violation_integral_pus"] == pytest.approx(2.0)
    assert "time_outside_s" not in tab.columns  # per-node dicts are left out
    p = write_kpis_json(runs, tmp_path / "k" / "kpis.json")
    assert json.loads(p.read_text())["a"]["time_outside_total_s"] == pytest.approx(100.0)
