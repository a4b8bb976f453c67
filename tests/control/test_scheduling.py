"""Gain scheduling of the MPC over operating points (mvmpc.control.scheduling).

Most tests use a small synthetic set-up (2 nodes, 2 manipulated DGs, 1 disturbance DG, M = 12),
so they run in milliseconds; the closed-loop tests identify the benchmark's 7am and 1pm models.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from mvmpc.control.base import Controller
from mvmpc.control.mpc_controller import MPCController
from mvmpc.control.opf import opf_references
from mvmpc.control.scheduling import (
    BlendedModel,
    ScheduledMPCController,
    blend_models,
    inverse_distance_weights,
)
from mvmpc.identification.model import ImpulseResponseModel
from mvmpc.network import ControlSetup, benchmark_net, control_setup
from mvmpc.signals import Measurement

# ----------------------------------------------------------------- synthetic set-up
NODES = ("A", "B")
MANIP = ("G1", "G2")
DIST = ("D1",)
DGS = DIST + MANIP
RATING = {"D1": 4.0, "G1": 2.0, "G2": 2.0}
SETUP = ControlSetup(controlled_nodes=NODES, manipulated_dgs=MANIP, measured_disturbance_dgs=DIST,
                     impulse_response_length=12)
# P (MW) characterising each operating point; in p.u. of rating (D1, G1, G2):
# low (0.25, 0.1, 0.1), mid (0.25, 0.5, 0.5), high (0.25, 0.9, 0.9): 0.566 p.u. apart.
OP_P = {
    "low": {"D1": 1.0, "G1": 0.2, "G2": 0.2},
    "mid": {"D1": 1.0, "G1": 1.0, "G2": 1.0},
    "high": {"D1": 1.0, "G1": 1.8, "G2": 1.8},
}
GAP_PU = float(np.hypot(0.4, 0.4))


class _Refs:
    def __init__(self, v: float, pf: float) -> None:
        self.v_ref_pu = dict.fromkeys(NODES, v)
        self.pf_ref = dict.fromkeys(MANIP, pf)


REFS = {"low": _Refs(1.00, 1.0), "mid": _Refs(1.02, 0.95), "high": _Refs(1.04, 0.9)}


def _model(op: str, gain: float) -> ImpulseResponseModel:
    # first-order responses, static gain `gain` p.u. per unit pf (scaled per node / input)
    m = SETUP.impulse_response_length
    decay = 0.6 ** np.arange(m)
    shape = np.array([[1.0, 0.5], [0.4, 1.0]])
    g = (1 - 0.6) * decay[:, None, None] * gain * shape[None]
    gamma = (1 - 0.6) * decay[:, None, None] * np.array([[0.004, 0.01], [0.002, 0.005]])[None]
    return ImpulseResponseModel(
        g=g, gamma=gamma, sampling_time_s=SETUP.sampling_time_s, output_names=NODES,
        input_names=tuple(f"pf_ref:{d}" for d in MANIP),
        disturbance_names=("p_mw:D1", "q_mvar:D1"), operating_point=op,
    )


MODELS = {"low": _model("low", 0.01), "mid": _model("mid", 0.05), "high": _model("high", 0.09)}


def _meas(t_s: float, p_pu: tuple[float, float, float], v: float = 1.0) -> Measurement:
    p = np.array(p_pu) * np.array([RATING[d] for d in DGS])
    return Measurement(t_s=float(t_s), bus_names=NODES, vm_pu=np.full(len(NODES), v),
                       dg_names=DGS, p_mw=p, q_mvar=np.zeros(len(DGS)), tap_pos=0)


def _pu(op: str) -> tuple[float, float, float]:
    return tuple(OP_P[op][d] / RATING[d] for d in DGS)  # type: ignore[return-value]


def _sched(**kw) -> ScheduledMPCController:
    return ScheduledMPCController(MODELS, OP_P, REFS, SETUP, RATING, **kw)


# ----------------------------------------------------------------- nearest
def test_is_a_controller() -> None:
    assert isinstance(_sched(), Controller)


@pytest.mark.parametrize("op", list(OP_P))
def test_picks_the_operating_point_it_is_at(op: str) -> None:
    s = _sched()
    s.initialise(_meas(0.0, _pu(op)))
    assert s.active == op and s.model is MODELS[op]
    assert s.weights == {h: float(h == op) for h in OP_P}
    assert s.distances[op] == pytest.approx(0.0, abs=1e-12)
    assert s.voltage_references() == REFS[op].v_ref_pu
    assert isinstance(s.controller, MPCController)
    np.testing.assert_allclose(s.controller.mpc.pf_ref, [REFS[op].pf_ref[d] for d in MANIP])


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("op", list(OP_P))
def test_picks_the_nearest_for_perturbed_powers(op: str, seed: int) -> None:
    # a perturbation below half the gap between operating points keeps op the nearest
    rng = np.random.default_rng(seed)
    step = rng.normal(size=3)
    step *= 0.45 * GAP_PU * rng.uniform(0.2, 1.0) / np.linalg.norm(step)
    x = np.clip(np.array(_pu(op)) + step, 0.0, 1.0)
    s = _sched()
    s.initialise(_meas(0.0, tuple(x)))
    assert s.active == op
    assert min(s.distances, key=s.distances.get) == op


def _run(s: ScheduledMPCController, rows: list[tuple[float, tuple[float, float, float]]]):
    s.initialise(_meas(rows[0][0], rows[0][1]))
    seen = [s.active]
    for t, x in rows[1:]:
        s.step(_meas(t, x))
        seen.append(s.active)
    return seen


def _between(a: str, b: str, frac: float) -> tuple[float, float, float]:
    xa, xb = np.array(_pu(a)), np.array(_pu(b))
    return tuple(xa + frac * (xb - xa))  # type: ignore[return-value]


# (hysteresis p.u., min dwell s, rows of (t, P in p.u.), expected active after each row)
# On the low-mid line at fraction f: d_low = f GAP, d_mid = (1 - f) GAP (GAP = 0.566 p.u.), so
# mid is nearer by (2 f - 1) GAP: 0.057 at f = 0.55, 0.170 at f = 0.65.
CASES = {
    "no hysteresis switches as soon as nearer": (
        0.0, 0.0,
        [(0, _pu("low")), (2, _between("low", "mid", 0.45)), (4, _between("low", "mid", 0.55)),
         (6, _between("low", "mid", 0.45))],
        ["low", "low", "mid", "low"],
    ),
    "hysteresis holds inside the margin": (
        0.1, 0.0,
        [(0, _pu("low")), (2, _between("low", "mid", 0.55)), (4, _between("low", "mid", 0.58)),
         (6, _between("low", "mid", 0.65)), (8, _between("low", "mid", 0.45)),
         (10, _between("low", "mid", 0.35))],
        ["low", "low", "low", "mid", "mid", "low"],
    ),
    "dwell delays the switch from initialise": (
        0.0, 60.0,
        [(0, _pu("low")), (10, _pu("mid")), (58, _pu("mid")), (60, _pu("mid")), (62, _pu("mid"))],
        ["low", "low", "low", "mid", "mid"],
    ),
    "dwell counts from the last switch": (
        0.05, 60.0,
        [(0, _pu("low")), (60, _pu("mid")), (62, _pu("high")), (100, _pu("high")),
         (118, _pu("high")), (120, _pu("high")), (122, _pu("low"))],
        ["low", "mid", "mid", "mid", "mid", "high", "high"],
    ),
    "jump over a point goes to the nearest": (
        0.05, 0.0,
        # at 0.46 of mid-high mid is nearer by 0.08 GAP = 0.045 < 0.05, at 0.4 by 0.113
        [(0, _pu("low")), (2, _pu("high")), (4, _between("mid", "high", 0.46)),
         (6, _between("mid", "high", 0.4))],
        ["low", "high", "high", "mid"],
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_hysteresis_and_dwell(case: str) -> None:
    hyst, dwell, rows, expected = CASES[case]
    s = _sched(hysteresis_pu=hyst, min_dwell_s=dwell)
    assert _run(s, rows) == expected
    changes = sum(a != b for a, b in pairwise(expected))
    assert s.n_switches == changes == len(s.switch_log) - 1
    assert s.counters.extra["switches"] == changes
    for rec in s.switch_log[1:]:
        assert rec.distances[rec.active] < rec.distances[rec.previous] - hyst
    times = [r.t_s for r in s.switch_log]
    assert all(b - a >= dwell - 1e-9 for a, b in pairwise(times))


def test_switch_initialises_the_new_mpc_from_the_measurement() -> None:
    s = _sched(min_dwell_s=0.0)
    s.initialise(_meas(0.0, _pu("low")))
    s.step(_meas(2.0, _pu("low")))
    first = s.controller
    m = _meas(4.0, _pu("high"), v=1.03)
    s.step(m)
    assert s.controller is not first and s.active == "high"
    # constant past at the measured pf (1.0 here) in the new references' deviations
    u_hist = s.controller.mpc.u_history
    # row 0 is the input just applied; the rest is the constant past
    np.testing.assert_allclose(u_hist[1:], 1.0 - REFS["high"].pf_ref["G1"])
    assert s.voltage_references() == REFS["high"].v_ref_pu


def test_voltage_references_before_initialise() -> None:
    assert _sched().voltage_references() == {}
    assert _sched(initial="mid").voltage_references() == REFS["mid"].v_ref_pu


def test_step_before_initialise_raises() -> None:
    with pytest.raises(RuntimeError, match="before initialise"):
        _sched().step(_meas(0.0, _pu("low")))


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"policy": "fancy"}, "policy"),
        ({"hysteresis_pu": -0.1}, "hysteresis_pu"),
        ({"min_dwell_s": float("nan")}, "min_dwell_s"),
        ({"blend_threshold": 1.0}, "blend_threshold"),
        ({"blend_power": 0.0}, "blend_power"),
        ({"initial": "noon"}, "initial"),
    ],
)
def test_settings_are_validated(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _sched(**kw)


def test_operating_points_must_agree() -> None:
    with pytest.raises(ValueError, match="operating points"):
        ScheduledMPCController(MODELS, {"low": OP_P["low"]}, REFS, SETUP, RATING)
    bad = {**OP_P, "mid": {"D1": 1.0, "G1": 1.0}}
    with pytest.raises(ValueError, match="same scheduling DGs"):
        ScheduledMPCController(MODELS, bad, REFS, SETUP, RATING)
    with pytest.raises(ValueError, match="lacks the scheduling"):
        ScheduledMPCController(MODELS, OP_P, REFS, SETUP, {"D1": 4.0, "G1": 2.0})


# ----------------------------------------------------------------- blend
@pytest.mark.parametrize("power", [1.0, 2.0, 4.0])
def test_inverse_distance_weights(power: float) -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        d = dict(zip("abcd", rng.uniform(0.01, 2.0, 4), strict=True))
        w = inverse_distance_weights(d, power)
        assert sum(w.values()) == pytest.approx(1.0, abs=1e-12)
        assert all(0 <= v <= 1 for v in w.values())
        order = sorted(d, key=d.get)  # nearer points weigh more
        assert all(w[a] >= w[b] for a, b in pairwise(order))
    assert inverse_distance_weights({"a": 0.3, "b": 0.0, "c": 0.0}) == {"a": 0.0, "b": 1.0,
                                                                        "c": 0.0}
    # continuous at the point: a tiny distance gives nearly one-hot weights
    assert inverse_distance_weights({"a": 1e-6, "b": 0.5})["a"] > 1 - 1e-10


def test_blend_models_is_the_weighted_sum() -> None:
    w = {"low": 0.2, "mid": 0.3, "high": 0.5}
    b = blend_models(MODELS, w)
    assert isinstance(b, BlendedModel) and b.M == 12
    np.testing.assert_allclose(b.g, sum(w[h] * MODELS[h].g for h in w))
    np.testing.assert_allclose(b.gamma, sum(w[h] * MODELS[h].gamma for h in w))
    assert b.input_names == MODELS["low"].input_names
    with pytest.raises(ValueError, match="sum to 1"):
        blend_models(MODELS, {"low": 0.5})
    other = ImpulseResponseModel(g=np.zeros((12, 2, 2)), gamma=np.zeros((12, 2, 2)),
                                 sampling_time_s=2.0, output_names=("A", "C"),
                                 input_names=MODELS["low"].input_names,
                                 disturbance_names=MODELS["low"].disturbance_names)
    with pytest.raises(ValueError, match="channels"):
        blend_models({"low": MODELS["low"], "x": other}, {"low": 1.0})


@pytest.mark.parametrize("op", list(OP_P))
def test_blend_is_one_hot_at_an_operating_point(op: str) -> None:
    s = _sched(policy="blend")
    s.initialise(_meas(0.0, _pu(op)))
    assert s.weights == {h: float(h == op) for h in OP_P}
    assert s.active == op
    np.testing.assert_allclose(s.model.g, MODELS[op].g)
    assert s.voltage_references() == pytest.approx(REFS[op].v_ref_pu)


def test_blend_between_points_and_rebuild_threshold() -> None:
    s = _sched(policy="blend", blend_threshold=0.1, min_dwell_s=0.0)
    x = _between("low", "mid", 0.5)
    s.initialise(_meas(0.0, x))
    w = s.weights
    assert sum(w.values()) == pytest.approx(1.0)
    assert w["low"] == pytest.approx(w["mid"]) and w["high"] < w["low"]
    np.testing.assert_allclose(s.model.g, sum(w[h] * MODELS[h].g for h in OP_P))
    v = sum(w[h] * REFS[h].v_ref_pu["A"] for h in OP_P)
    assert s.voltage_references()["A"] == pytest.approx(v)
    # a small move changes the weights by less than the threshold: no rebuild
    s.step(_meas(2.0, _between("low", "mid", 0.52)))
    assert s.n_switches == 0 and s.weights == w
    # a large move does
    s.step(_meas(4.0, _between("low", "mid", 0.8)))
    assert s.n_switches == 1 and s.weights["mid"] > w["mid"] + 0.1
    assert s.active == "mid"


def test_blend_respects_the_dwell() -> None:
    s = _sched(policy="blend", blend_threshold=0.05, min_dwell_s=30.0)
    s.initialise(_meas(0.0, _pu("low")))
    s.step(_meas(2.0, _pu("high")))
    assert s.n_switches == 0 and s.active == "low"
    s.step(_meas(30.0, _pu("high")))
    assert s.n_switches == 1 and s.active == "high"


# ----------------------------------------------------------------- closed loop on the plant
@pytest.fixture(scope="module")
def benchmark_schedule():
    from mvmpc.identification.run import identify_all_hours

    setup = control_setup()
    hours = ("7am", "1pm")
    models = identify_all_hours("step", "pf", hours=hours, setup=setup)
    nets = {h: benchmark_net(h) for h in hours}
    p = {h: dict(zip(n.sgen.name, n.sgen.p_mw.astype(float), strict=True))
         for h, n in nets.items()}
    rating = dict(zip(nets["1pm"].sgen.name, nets["1pm"].sgen.sn_mva.astype(float), strict=True))
    refs = {h: opf_references(n, setup) for h, n in nets.items()}
    return setup, models, p, refs, rating


@pytest.mark.slow
def test_closed_loop_at_1pm_uses_the_1pm_model(benchmark_schedule) -> None:
    from mvmpc.scenarios.closed_loop import ClosedLoopSpec, run_closed_loop, run_controller

    setup, models, p, refs, rating = benchmark_schedule
    sched = ScheduledMPCController(models, p, refs, setup, rating, initial="1pm")
    spec = ClosedLoopSpec(name="sched", hour="1pm", duration_s=120.0)
    res = run_controller(spec, sched, setup, references=refs["1pm"])
    assert res.status == "ok", res.error
    assert sched.active == "1pm" and sched.model is models["1pm"]
    assert sched.n_switches == 0 and res.n_fallbacks == 0
    assert sched.distances["1pm"] < 0.01 < 0.5 < sched.distances["7am"]
    # exactly the plain MPC on the 1pm model
    plain = run_closed_loop(spec, models["1pm"], setup, references=refs["1pm"])
    cols = [f"pf_ref:{d}" for d in setup.manipulated_dgs]
    np.testing.assert_allclose(res.frame[cols].to_numpy(), plain.frame[cols].to_numpy(),
                               atol=1e-9)


@pytest.mark.slow
def test_closed_loop_switches_when_the_production_moves(benchmark_schedule) -> None:
    # Start at 7am and step DG3, DG4, DG6-DG8 to their 1pm production at t = 10 s (DG8: 0.55 ->
    # 3.57 MW, so its pf gain grows 6.5x). The scheduler moves to the 1pm model (and references)
    # once the dwell (60 s from the start) has passed, and only once; then the loop settles with
    # N18 on the band edge. The plain MPC on the 7am model keeps oscillating instead (measured:
    # pf moves up to 0.16 per step and N18 up to 1.1036 p.u. until 300 s; the scheduler: no pf
    # move and N18 <= 1.1000 after 120 s).
    from mvmpc.plant.events import DGPowerStep
    from mvmpc.scenarios.closed_loop import ClosedLoopSpec, run_closed_loop, run_controller

    setup, models, p, refs, rating = benchmark_schedule
    moved = ("DG3", "DG4", "DG6", "DG7", "DG8")
    events = tuple(DGPowerStep(10.0, d, p["1pm"][d]) for d in moved)
    sched = ScheduledMPCController(models, p, refs, setup, rating, min_dwell_s=60.0)
    spec = ClosedLoopSpec(name="sched-switch", hour="7am", duration_s=200.0, events=events)
    res = run_controller(spec, sched, setup, references=refs["7am"])
    assert res.status == "ok", res.error
    assert [r.active for r in sched.switch_log] == ["7am", "1pm"]
    assert sched.switch_log[1].t_s == pytest.approx(60.0)
    assert res.n_fallbacks == 0
    nodes = [f"vm_pu:{n}" for n in setup.controlled_nodes]
    pfs = [f"pf_ref:{d}" for d in setup.manipulated_dgs]

    def late(frame):
        sel = frame.t_s.to_numpy() >= 120.0
        v = frame.loc[sel, nodes].to_numpy()
        moves = np.abs(np.diff(frame.loc[sel, pfs].to_numpy(), axis=0)).max()
        return v, moves

    v, moves = late(res.frame)
    assert v.max() <= 1.1 + 5e-4 and v.min() >= 0.9
    assert moves < 1e-3
    plain = run_closed_loop(spec, models["7am"], setup, references=refs["7am"])
    _, plain_moves = late(plain.frame)
    assert plain_moves > 0.05
