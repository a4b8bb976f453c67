"""Unit tests of the measurement guard and the supervisor's timeouts (no plant)."""

import math

import numpy as np
import pytest

from mvmpc.control.base import ControlAction
from mvmpc.control.faults import (
    MISSING,
    MODE_FALLBACK,
    MODE_HOLD,
    MODE_MPC,
    OK,
    OUT_OF_RANGE,
    STALE,
    GuardConfig,
    MeasurementGuard,
    SupervisedController,
    SupervisorConfig,
)
from mvmpc.network.control_setup import ControlSetup
from mvmpc.signals import Measurement, Setpoints


@pytest.mark.parametrize(
    ("sample", "flag"),
    [
        (1.0, OK),
        (math.nan, MISSING),
        (math.inf, MISSING),
        (0.49, OUT_OF_RANGE),
        (1.51, OUT_OF_RANGE),
        (0.5, OK),
        (1.5, OK),
    ],
)
def test_guard_range_and_missing(sample, flag):
    g = MeasurementGuard(2)
    assert g.check([sample, 1.0]).tolist() == [flag, OK]
    assert g.n_rejected.tolist() == [int(flag != OK), 0]


@pytest.mark.parametrize(
    ("k", "others_move", "expected"),
    [
        (3, True, [OK, OK, STALE, STALE, STALE]),
        (5, True, [OK, OK, OK, OK, STALE]),
        (3, False, [OK] * 5),  # everything constant: a steady plant, not a frozen sensor
    ],
)
def test_guard_stale(k, others_move, expected):
    g = MeasurementGuard(2, GuardConfig(stale_samples=k))
    flags = []
    for i in range(5):
        other = 1.0 + (1e-3 * i if others_move else 0.0)
        flags.append(int(g.check([1.02, other])[0]))
    assert flags == expected
    # the value moving again clears the flag
    assert g.check([1.03, 1.1])[0] == OK


def test_guard_config_checks():
    with pytest.raises(ValueError):
        GuardConfig(stale_samples=1)
    with pytest.raises(ValueError):
        GuardConfig(v_min_pu=1.2, v_max_pu=1.1)


class _Last:
    def __init__(self, y):
        self.y_pred = np.array([y])


class _FakeMPC:
    """Stands in for MPCController: records what it is given."""

    def __init__(self):
        self.name = "fake"
        self.sampling_time_s = 2.0
        self.setup = ControlSetup(("A", "B"), ("DG1",), ())
        self.last = None
        self.seen = []
        self.inits = 0
        self.unavailable = set()
        from mvmpc.control.base import StepCounters

        self.counters = StepCounters()

    def voltage_references(self):
        return {"A": 1.0, "B": 1.0}

    def set_input_available(self, dg, available):
        (self.unavailable.discard if available else self.unavailable.add)(dg)

    def initialise(self, m0):
        self.inits += 1
        return Setpoints(pf_ref={"DG1": 0.95})

    def step(self, m):
        self.seen.append(m.vm(("A", "B")).copy())
        self.last = _Last([0.01, 0.02])  # predicts A = 1.01, B = 1.02 at the next step
        return ControlAction(setpoints=Setpoints(pf_ref={"DG1": 0.9}), qp_status=0.0)


class _Law:
    name = "law"
    sampling_time_s = 2.0

    def initialise(self, m0):
        return Setpoints(pf_ref={"DG1": 0.97})

    def step(self, m):
        return ControlAction(setpoints=Setpoints(pf_ref={"DG1": 0.97, "DGX": 1.0}))

    def voltage_references(self):
        return {}


def _m(t, a, b):
    return Measurement(t, ("A", "B"), np.array([a, b]), ("DG1",), np.array([1.0]),
                       np.array([0.0]), 0)


def test_supervisor_substitutes_prediction_for_a_rejected_node():
    inner = _FakeMPC()
    sup = SupervisedController(inner, _Law())
    sup.initialise(_m(0.0, 1.0, 1.0))
    sup.step(_m(0.0, 1.0, 1.0))
    sup.step(_m(2.0, math.nan, 1.03))
    assert inner.seen[-1].tolist() == pytest.approx([1.01, 1.03])
    assert sup.flagged_nodes == ["A"]
    assert sup.counters.extra["rejected:A"] == 1 and sup.counters.extra["rejected:B"] == 0


def test_supervisor_hold_then_fallback_then_back():
    inner = _FakeMPC()
    sup = SupervisedController(inner, _Law(), SupervisorConfig(lost_timeout_s=6.0))
    sup.initialise(_m(0.0, 1.0, 1.0))
    assert sup.step(_m(0.0, 1.0, 1.0)).setpoints.pf_ref == {"DG1": 0.9}
    modes, pfs = [], []
    for t in (2.0, 4.0, 6.0, 8.0, 10.0):
        act = sup.step(_m(t, math.nan, math.nan))
        modes.append(sup.mode)
        pfs.append(act.setpoints.pf_ref)
    assert modes == [MODE_HOLD, MODE_HOLD, MODE_HOLD, MODE_FALLBACK, MODE_FALLBACK]
    assert pfs[:3] == [{"DG1": 0.9}] * 3  # the last setpoints held
    assert pfs[3:] == [{"DG1": 0.97}] * 2  # local law, only for the manipulated DGs
    assert sup.counters.extra["hold_s"] == pytest.approx(6.0)
    assert sup.counters.extra["fallback_s"] == pytest.approx(2.0)
    n_init = inner.inits
    sup.step(_m(12.0, 1.0, 1.01))
    assert sup.mode == MODE_MPC and inner.inits == n_init + 1  # MPC re-initialised
    assert sup.counters.extra["reinitialisations"] == 1


def test_supervisor_short_loss_only_holds():
    inner = _FakeMPC()
    sup = SupervisedController(inner, _Law(), SupervisorConfig(lost_timeout_s=30.0))
    sup.initialise(_m(0.0, 1.0, 1.0))
    sup.step(_m(0.0, 1.0, 1.0))
    sup.step(_m(2.0, math.nan, math.nan))
    assert sup.mode == MODE_HOLD
    sup.step(_m(4.0, 1.0, 1.0))
    assert sup.mode == MODE_MPC and inner.inits == 2  # re-initialised: held samples not in its past


def test_supervisor_comms_forwarded_and_timed():
    inner = _FakeMPC()
    sup = SupervisedController(inner, _Law())
    sup.initialise(_m(0.0, 1.0, 1.0))
    sup.step(_m(0.0, 1.0, 1.0))
    sup.set_dg_available("DG1", False)
    assert inner.unavailable == {"DG1"}
    sup.step(_m(2.0, 1.0, 1.0))
    sup.step(_m(4.0, 1.0, 1.0))
    sup.set_dg_available("DG1", True)
    sup.step(_m(6.0, 1.0, 1.0))
    assert inner.unavailable == set()
    assert sup.counters.extra["comms_lost_s:DG1"] == pytest.approx(4.0)
    sup.set_dg_available("DG9", False)  # not manipulated: ignored
