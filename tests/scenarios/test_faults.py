"""Faults in closed loop on the benchmark at 7am: the supervised MPC keeps the voltages in band
wherever the healthy controller does (or the excess is asserted and reported)."""

import numpy as np
import pytest

from mvmpc.control.faults import MODE_FALLBACK, MODE_HOLD, SupervisedController
from mvmpc.control.local_laws import CosPhiP
from mvmpc.control.mpc_controller import MPCController
from mvmpc.control.oltc import OLTCConfig
from mvmpc.control.opf import opf_references
from mvmpc.identification.run import identify_benchmark
from mvmpc.network import benchmark_net, control_setup
from mvmpc.plant.events import DGPowerStep, DGReconnect, DGTrip, LoadDisconnect, TapStuck
from mvmpc.scenarios.closed_loop import ClosedLoopSpec
from mvmpc.scenarios.experiments import experiment1_events
from mvmpc.scenarios.faults import (
    CommsLoss,
    FaultSchedule,
    MeasurementFault,
    band_excess,
    force_solver_failures,
    run_with_faults,
)

pytestmark = pytest.mark.slow  # the module fixture identifies the 7am model (~15 s)

TOL_PU = 1e-3  # held on the bound
SETUP = control_setup()
NODES = SETUP.controlled_nodes
EVENTS = tuple(e for e in experiment1_events() if e.t_s < 200.0)
SPEC = ClosedLoopSpec(name="faults", hour="7am", duration_s=200.0, events=EVENTS)


@pytest.fixture(scope="module")
def bench():
    model = identify_benchmark("7am", validate=False).model
    refs = opf_references(benchmark_net("7am"))
    return model, refs


def _sup(bench, oltc=None):
    model, refs = bench
    inner = MPCController(model, SETUP, refs.v_ref_pu, refs.pf_ref, oltc=oltc)
    law = CosPhiP.for_net(benchmark_net("7am"), dgs=SETUP.manipulated_dgs)
    return SupervisedController(inner, law)


def _run(bench, faults, spec=SPEC, oltc=None, fail_steps=()):
    ctrl = _sup(bench, oltc)
    failed = force_solver_failures(ctrl, fail_steps) if fail_steps else []
    res = run_with_faults(spec, ctrl, faults, SETUP, references=bench[1])
    assert res.status == "ok", res.error
    return res, failed


def _worse_where_healthy_ok(healthy, faulty):
    """Largest excess of the faulty run at samples where the healthy one is in band (+TOL)."""
    eh = band_excess(healthy.frame, NODES)
    ef = band_excess(faulty.frame, NODES)
    ok = eh <= TOL_PU
    return float(ef[ok].max()) if ok.any() else 0.0


@pytest.fixture(scope="module")
def healthy(bench):
    return _run(bench, FaultSchedule())[0]


MEAS_CASES = {
    "nan": MeasurementFault("nan", 40.0, 120.0, ("N18", "N11")),
    "frozen": MeasurementFault("frozen", 40.0, 120.0, ("N18",)),
    "out_of_range": MeasurementFault("out_of_range", 40.0, 120.0, ("N18",), value_pu=0.2),
}


@pytest.mark.parametrize("kind", sorted(MEAS_CASES))
def test_measurement_fault_rejected_and_voltages_in_band(bench, healthy, kind):
    f = MEAS_CASES[kind]
    res, _ = _run(bench, FaultSchedule(measurement=(f,)))
    df = res.frame
    ctrl = df.dropna(subset=[f"flag:{NODES[0]}"])
    for n in f.nodes:
        rejected = res.kpis[f"rejected:{n}"]
        # every corrupted sample is rejected (a frozen one after the stale detection's 5 samples)
        n_bad = int(ctrl[f"fault:{n}"].sum())
        assert n_bad - (4 if kind == "frozen" else 0) <= rejected <= n_bad
    untouched = [n for n in NODES if n not in f.nodes]
    assert all(res.kpis[f"rejected:{n}"] == 0 for n in untouched)
    assert _worse_where_healthy_ok(healthy, res) <= TOL_PU


def test_all_measurements_lost_hold_then_local_law(bench, healthy):
    res, _ = _run(bench, FaultSchedule(measurement=(MeasurementFault("all_lost", 40.0, 120.0),)))
    df = res.frame.dropna(subset=["mode"])
    t, mode = np.round(df.t_s.to_numpy(), 6), df["mode"].to_numpy()
    assert np.all(mode[(t >= 40) & (t < 70)] == MODE_HOLD)
    assert np.all(mode[(t >= 70) & (t < 120)] == MODE_FALLBACK)
    assert np.all(mode[t >= 120] == 0)
    assert res.kpis["hold_s"] == pytest.approx(30.0)
    assert res.kpis["fallback_s"] == pytest.approx(48.0)  # 70 .. 118 s
    assert res.kpis["reinitialisations"] == 1
    assert _worse_where_healthy_ok(healthy, res) <= TOL_PU


def test_comms_loss_to_two_dgs(bench, healthy):
    faults = FaultSchedule(comms=(CommsLoss("DG5", 40.0, 150.0), CommsLoss("DG8", 40.0, 150.0)))
    res, _ = _run(bench, faults)
    df = res.frame.dropna(subset=["mode"])
    t = np.round(df.t_s.to_numpy(), 6)
    assert res.kpis["comms_lost_s:DG5"] == pytest.approx(110.0)
    local = df["dg_local:DG5"].to_numpy()
    assert np.all(local[(t >= 70) & (t < 150)] == 1) and np.all(local[t < 70] == 0)
    assert np.all(local[t >= 150] == 0)
    # the DG keeps its last reference until its timeout
    pf = df["pf_ref:DG5"].to_numpy()
    hold = (t >= 40) & (t < 70)
    assert np.ptp(pf[hold]) < 1e-12
    assert _worse_where_healthy_ok(healthy, res) <= TOL_PU


def test_dg_trip_and_reconnection(bench):
    spec = ClosedLoopSpec(name="trip", hour="7am", duration_s=200.0,
                          events=(*EVENTS, DGTrip(60.0, "DG5"), DGReconnect(130.0, "DG5")))
    res, _ = _run(bench, FaultSchedule(), spec=spec)
    ex = band_excess(res.frame, NODES, t_from_s=30.0)
    t = res.frame.t_s.to_numpy()[res.frame.t_s.to_numpy() >= 30.0]
    out = t[ex > TOL_PU]
    # reported, not hidden: the trip / reconnection transients leave the band briefly
    print(f"DG trip: out of band by {ex.max():.4f} p.u. for {out.size} s at t = {out}")
    assert ex.max() <= 0.005 and out.size <= 10
    assert res.kpis["n_fallbacks"] == 0


def test_solver_failures_counted_and_voltages_in_band(bench, healthy):
    steps = [10, 11, 12, 30, 50, 51]
    res, failed = _run(bench, FaultSchedule(), fail_steps=steps)
    assert failed == steps
    assert res.kpis["n_fallbacks"] == len(steps)
    status = res.frame.qp_status.dropna().to_numpy()
    assert int(status.sum()) == len(steps)
    assert _worse_where_healthy_ok(healthy, res) <= TOL_PU


def test_oltc_stuck_refuses_and_reports_excess(bench):
    # over-voltage the DGs cannot remove (test_closed_loop's OLTC case), dwell 30 s
    evo = (LoadDisconnect(20.0, "N18"), LoadDisconnect(20.0, "N03"),
           DGPowerStep(20.0, "DG2", 3.2))
    oltc = OLTCConfig(dwell_time_s=30.0)
    ok, _ = _run(bench, FaultSchedule(), ClosedLoopSpec("o", "7am", 200.0, evo), oltc)
    stuck, _ = _run(bench, FaultSchedule(),
                    ClosedLoopSpec("s", "7am", 200.0, (*evo, TapStuck(10.0))), oltc)
    assert ok.kpis["tap_operations"] >= 1
    assert stuck.kpis["tap_operations"] == 0
    assert stuck.kpis["taps_stuck"] >= 1
    assert stuck.kpis["taps_stuck"] == stuck.kpis["taps_refused"]
    worse = _worse_where_healthy_ok(ok, stuck)
    # reported: with the tap stuck the over-voltage stays (the DGs are at their limits)
    print(f"OLTC stuck: out of band by {worse:.4f} p.u. where the healthy OLTC was in band")
    assert worse < 0.05
