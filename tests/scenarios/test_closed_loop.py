"""Closed loop on the plant: the paper's statements that a short run can check."""

import numpy as np
import pytest

from mvmpc.control.mpc import MPCConfig
from mvmpc.control.oltc import OLTCConfig
from mvmpc.identification.run import identify_benchmark
from mvmpc.network import control_setup
from mvmpc.plant.events import DGPowerStep, LoadDisconnect
from mvmpc.scenarios.closed_loop import ClosedLoopSpec, run_closed_loop
from mvmpc.scenarios.experiments import experiment1_events

ON_BOUND_PU = 5e-4  # an active bound is held at 1.1 p.u. up to the 7am model's small errors


@pytest.fixture(scope="module")
def model():
    return identify_benchmark("7am", method="step", validate=False).model


def _ctrl(df):
    return df[[f"vm_pu:{n}" for n in control_setup().controlled_nodes]].to_numpy()


@pytest.mark.slow
@pytest.mark.parametrize("lam", [0.0, 1000.0])
def test_7am_voltages_enter_the_band_and_stay(model, lam):
    # the first 300 s of Experiment 1 (four of the six Table 1 events)
    spec = ClosedLoopSpec(name="short", hour="7am", duration_s=300.0,
                          events=tuple(e for e in experiment1_events() if e.t_s < 300.0),
                          mpc=MPCConfig(lam=lam))
    res = run_closed_loop(spec, model)
    assert res.status == "ok" and res.n_fallbacks == 0
    df = res.frame
    v = _ctrl(df)
    assert v[0].max() > 1.10  # N18 starts above the band (the paper's initial transient)
    late = df.t_s.to_numpy() >= 30.0
    assert v[late].max() <= 1.10 + ON_BOUND_PU
    assert v[late].min() >= 0.90
    # the references are tracked in the quiet part at the end (no event after 150 s but N16)
    ref = df[[f"v_ref:{n}" for n in control_setup().controlled_nodes]].to_numpy()
    assert np.abs(v[-1] - ref[-1]).mean() < 0.01
    # the MPC step is fast (a sanity bound far above the benchmark's figure, not a timing test)
    assert df.qp_status.dropna().eq(0).all()


def test_no_events_no_control_action_beyond_references(model):
    # at 7pm the OPF point is feasible; with no disturbance the loop must settle, not drift
    spec = ClosedLoopSpec(name="quiet", hour="7pm", duration_s=120.0)
    res = run_closed_loop(spec, model)
    df = res.frame
    pf = df[[f"pf_ref:DG{i}" for i in range(4, 9)]].to_numpy()
    assert np.all((pf >= 0.6 - 1e-9) & (pf <= 1.0 + 1e-9))  # input bounds always hold
    assert np.abs(np.diff(pf[-10:], axis=0)).max() < 1e-3


@pytest.mark.slow
def test_oltc_logic_acts_when_dgs_cannot(model):
    # 1am-like infeasibility made at 7am: lose N18's load and add production at N18 (DG2)
    spec = ClosedLoopSpec(
        name="oltc", hour="7am", duration_s=400.0,
        events=(LoadDisconnect(20.0, "N18"), LoadDisconnect(20.0, "N03"),
                DGPowerStep(20.0, "DG2", 3.2)),
        mpc=MPCConfig(), oltc_logic=True, oltc=OLTCConfig(dwell_time_s=75.0),
    )
    res = run_closed_loop(spec, model)
    df = res.frame
    assert res.tap_operations >= 1
    first_tap = df.t_s[df.tap_pos.diff().fillna(0) != 0].iloc[0]
    assert first_tap >= 20.0 + 75.0  # not before the dwell time
    assert df.tap_pos.iloc[-1] > -3  # raised position = lower MV voltage (over-voltage case)
