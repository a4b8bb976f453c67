"""mvmpc's voltage MPC: the QP against the same problem written independently in cvxpy, the
prediction against superposition of the step response, and the closed loop on the plant."""

from __future__ import annotations

import numpy as np
import pytest

from mvmpc.control.response_model import ReactiveResponseModel
from mvmpc.control.voltage_mpc import VoltageMPC, VoltageMPCConfig

cp = pytest.importorskip("cvxpy")


def _random_model(seed: int, ny: int = 3, nu: int = 2, M: int = 12,
                  scale: float = 1.0) -> ReactiveResponseModel:
    rng = np.random.default_rng(seed)
    gain = scale * rng.uniform(0.005, 0.05, size=(ny, nu))
    tau = rng.uniform(1.0, 4.0, size=nu)
    t = np.arange(M + 1) * 2.0
    th = (np.arange(M) + 0.5) * 2.0
    step = gain[None] * (1 - np.exp(-t[:, None] / tau))[:, None, :]
    half = gain[None] * (1 - np.exp(-th[:, None] / tau))[:, None, :]
    return ReactiveResponseModel(tuple(f"n{i}" for i in range(ny)),
                                 tuple(f"d{j}" for j in range(nu)), 2.0, step, half, "test")


def _predict(model, times, y, past_moves, u_prev, plan):
    """y(k+t) by superposition of the step response, written out directly."""
    out = np.zeros((len(times), len(y)))
    for r, t in enumerate(times):
        v = y.copy()
        for l_, du in enumerate(past_moves, start=1):  # newest first
            v = v + (model.at([t + l_])[0] - model.at([float(l_)])[0]) @ du
        prev = u_prev
        for m, u in enumerate(plan):
            v = v + model.at([t - m])[0] @ (u - prev)
            prev = u
        out[r] = v
    return out


def _cvxpy_solution(model, cfg, y, past_moves, u_prev, lo, hi, band, violated, op_band=None):
    ny, nu = len(model.output_names), len(model.input_names)
    N, Nu = cfg.prediction_horizon, cfg.control_horizon
    times = ([0.5] if cfg.intersample else []) + list(range(1, N + 1))
    U = cp.Variable((Nu, nu))
    groups = 2
    e_lo, e_hi = cp.Variable((groups, ny), nonneg=True), cp.Variable((groups, ny), nonneg=True)
    c_lo, c_hi = cp.Variable(ny, nonneg=True), cp.Variable(ny, nonneg=True)
    vmin, vmax = band
    m = cfg.margin_pu
    half_band = 0.5 * (vmax - vmin)
    f = cfg.comfort_fraction
    q_c = cfg.r_q / ((1 - f) * half_band) ** 2
    w = np.ones(Nu)
    w[-1] = N - Nu + 1
    cost = 0
    cons = [U >= np.tile(lo, (Nu, 1)), U <= np.tile(hi, (Nu, 1)), e_lo <= cfg.eps_max_pu,
            e_hi <= cfg.eps_max_pu]
    prev = u_prev
    for mm in range(Nu):
        cost += w[mm] * cfg.r_q * cp.sum_squares(U[mm]) + cfg.r_delta * cp.sum_squares(
            U[mm] - prev)
        prev = U[mm]
    for t in times:
        v = y.copy()
        for l_, du in enumerate(past_moves, start=1):
            v = v + (model.at([t + l_])[0] - model.at([float(l_)])[0]) @ du
        expr = v
        prev = u_prev
        for mm in range(Nu):
            expr = expr + model.at([t - mm])[0] @ (U[mm] - prev)
            prev = U[mm]
        g = 0 if t <= 1.0 else 1
        if t == 0.5:
            for i in range(ny):
                if violated[i] > 0:
                    cons.append(expr[i] <= vmax - m + e_hi[g, i])
                elif violated[i] < 0:
                    cons.append(expr[i] >= vmin + m - e_lo[g, i])
                # recovery: a linear price on the shortfall from a target as deep inside the
                # tightened band as the violation is outside the band, or d if that is deeper
                d = cfg.recovery_depth_pu
                if violated[i] > 0:
                    target = vmax - m - max(y[i] - vmax, d)
                    cost += cfg.recovery_weight * cp.pos(expr[i] - target)
                elif violated[i] < 0:
                    target = vmin + m + max(vmin - y[i], d)
                    cost += cfg.recovery_weight * cp.pos(target - expr[i])
            continue
        cons += [expr <= vmax - m + e_hi[g], expr >= vmin + m - e_lo[g]]
        if t == N:
            centre = 0.5 * (vmin + vmax)
            c_min, c_max = op_band or (centre - f * half_band, centre + f * half_band)
            cons += [expr - c_hi <= c_max, expr + c_lo >= c_min]
    cost += cfg.mu * (cp.sum_squares(e_lo) + cp.sum_squares(e_hi)) + cfg.lam * (
        cp.sum(e_lo) + cp.sum(e_hi))
    cost += w[-1] * q_c * (cp.sum_squares(c_lo) + cp.sum_squares(c_hi))
    cp.Problem(cp.Minimize(cost), cons).solve(solver=cp.CLARABEL, tol_gap_abs=1e-11,
                                               tol_gap_rel=1e-11, tol_feas=1e-11)
    return U.value


@pytest.mark.parametrize("seed", range(6))
def test_qp_equals_an_independent_cvxpy_formulation(seed):
    rng = np.random.default_rng(100 + seed)
    model = _random_model(seed)
    cfg = VoltageMPCConfig(prediction_horizon=6, control_horizon=2)
    band = (0.9, 1.1)
    mpc = VoltageMPC(model, cfg, v_min_pu=band[0], v_max_pu=band[1])
    u = rng.uniform(-0.2, 0.2, size=2)
    mpc.initialise(u)
    applied = [u]
    lo, hi = np.full(2, -0.6), np.full(2, 0.6)
    for _ in range(4):  # a history of moves
        res = mpc.step(rng.uniform(0.95, 1.08, size=3), lo, hi)
        applied.append(res.u)
    moves = [applied[i] - applied[i - 1] for i in range(len(applied) - 1, 0, -1)]
    y = np.array([1.12, 1.04, 0.97]) if seed % 2 else rng.uniform(1.0, 1.09, size=3)
    violated = np.where(y > band[1], 1, np.where(y < band[0], -1, 0))
    expected = _cvxpy_solution(model, cfg, y, moves, applied[-1], lo, hi, band, violated)
    res = mpc.step(y, lo, hi)
    np.testing.assert_allclose(res.plan, expected, atol=2e-5)
    # and the engine's own prediction is superposition of the step response
    direct = _predict(model, mpc.times, y, moves, applied[-1], res.plan)
    np.testing.assert_allclose(res.y_pred, direct, atol=1e-10)


def test_an_operating_band_squeezed_to_its_middle_then_released_matches_cvxpy():
    """The band's two-sided row with equal bounds must not stay an equality in DAQP."""
    rng = np.random.default_rng(7)
    model = _random_model(3)
    cfg = VoltageMPCConfig(prediction_horizon=6, control_horizon=2)
    band = (0.9, 1.1)
    mpc = VoltageMPC(model, cfg, v_min_pu=band[0], v_max_pu=band[1])
    u = np.zeros(2)
    mpc.initialise(u)
    applied = [u]
    lo, hi = np.full(2, -0.6), np.full(2, 0.6)
    s_rated, p = np.ones(1), np.full(1, 0.5)
    mpc.set_step_reserve(np.full((3, 1), 10.0), s_rated, p)  # reserves beyond half the band
    c_min, c_max = mpc.operating_band
    np.testing.assert_allclose(c_min, 1.0)
    np.testing.assert_allclose(c_max, 1.0)
    for _ in range(3):
        applied.append(mpc.step(rng.uniform(1.0, 1.06, size=3), lo, hi).u)
    mpc.set_step_reserve(np.zeros((3, 1)), s_rated, p)  # released to the tightened band
    c_min, c_max = mpc.operating_band
    moves = [applied[i] - applied[i - 1] for i in range(len(applied) - 1, 0, -1)]
    y = np.array([1.085, 1.05, 0.93])
    expected = _cvxpy_solution(model, cfg, y, moves, applied[-1], lo, hi, band,
                               np.zeros(3, dtype=int), op_band=(c_min, c_max))
    np.testing.assert_allclose(mpc.step(y, lo, hi).plan, expected, atol=2e-5)


def test_recovery_pulls_harder_than_just_enough():
    model = _random_model(3, scale=8.0)
    lo, hi = np.full(2, -1.0), np.full(2, 1.0)
    y = np.array([1.115, 1.0, 1.0])
    firm, gentle = (VoltageMPC(model, VoltageMPCConfig(prediction_horizon=6, recovery_weight=w))
                    for w in (1e3, 0.0))
    for m in (firm, gentle):
        m.initialise(np.zeros(2))
    a, b = firm.step(y, lo, hi), gentle.step(y, lo, hi)
    m = firm.config.margin_pu
    assert firm.config.recovery_depth_pu == pytest.approx(2 * m)
    # as far inside the tightened band half a sample on as it is outside now, no further
    assert a.y_pred[0, 0] == pytest.approx(1.1 - m - 0.015, abs=1e-6)
    assert b.y_pred[0, 0] == pytest.approx(1.1 - m, abs=1e-6)
    # a violation smaller than the depth floor is pulled to the floor
    for mm in (firm, gentle):
        mm.initialise(np.zeros(2))
    small = np.array([1.101, 1.0, 1.0])
    assert firm.step(small, lo, hi).y_pred[0, 0] == pytest.approx(1.1 - 3 * m, abs=1e-6)


def test_recovery_depth_is_validated():
    with pytest.raises(ValueError, match="recovery_depth_pu"):
        VoltageMPCConfig(recovery_depth_pu=-0.01)
    assert VoltageMPCConfig(margin_pu=0.01).recovery_depth_pu == pytest.approx(0.02)


def test_a_new_model_takes_over_the_history():
    m1, m2 = _random_model(1), _random_model(2)
    mpc = VoltageMPC(m1, VoltageMPCConfig(prediction_horizon=5))
    mpc.initialise(np.zeros(2))
    lo, hi = np.full(2, -0.5), np.full(2, 0.5)
    applied = [np.zeros(2)]
    for y in (1.12, 1.11, 1.09):
        applied.append(mpc.step(np.full(3, y), lo, hi).u)
    mpc.set_model(m2)
    moves = [applied[i] - applied[i - 1] for i in range(len(applied) - 1, 0, -1)]
    free = mpc.free_response(np.full(3, 1.05))
    direct = _predict(m2, mpc.times, np.full(3, 1.05), moves, applied[-1],
                      np.tile(applied[-1], (1, 1)))
    np.testing.assert_allclose(free, direct, atol=1e-12)


def test_inside_the_band_nothing_is_spent_and_a_violation_is_removed():
    model = _random_model(3, scale=4.0)
    mpc = VoltageMPC(model, VoltageMPCConfig(prediction_horizon=6, comfort_fraction=1.0))
    mpc.initialise(np.zeros(2))
    lo, hi = np.full(2, -1.0), np.full(2, 1.0)
    quiet = mpc.step(np.array([1.0, 1.02, 0.98]), lo, hi)
    np.testing.assert_allclose(quiet.u, 0.0, atol=1e-9)  # no cost for voltages in the band
    mpc.initialise(np.zeros(2))
    hot = mpc.step(np.array([1.12, 1.0, 1.0]), lo, hi)
    # the node measured above the band is back inside the tightened band half a sample later
    # (the intersample row), and stays there
    assert hot.times[0] == 0.5
    assert np.all(hot.y_pred[:, 0] <= 1.1 - mpc.config.margin_pu + 1e-9)
    assert hot.eps_hi.max() == pytest.approx(0.0, abs=1e-9)
    weak = VoltageMPC(_random_model(3), VoltageMPCConfig(prediction_horizon=6,
                                                         comfort_fraction=1.0))
    weak.initialise(np.zeros(2))
    slow = weak.step(np.array([1.12, 1.0, 1.0]), np.full(2, -0.3), np.full(2, 0.3))
    # too weak to get back in half a sample: the early slack relaxes the first rows only
    assert slow.eps_hi[0] > 1e-3 and slow.y_pred[0, 0] > 1.1


def test_bad_inputs_raise_clearly():
    mpc = VoltageMPC(_random_model(0))
    mpc.initialise(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        mpc.step(np.array([1.0, np.nan, 1.0]), np.full(2, -1.0), np.full(2, 1.0))
    with pytest.raises(ValueError, match="u_lo <= u_hi"):
        mpc.step(np.ones(3), np.full(2, 1.0), np.full(2, -1.0))
    with pytest.raises(ValueError, match="empty"):
        VoltageMPC(_random_model(0), VoltageMPCConfig(margin_pu=0.2))
    with pytest.raises(ValueError, match="control_horizon"):
        VoltageMPCConfig(prediction_horizon=2, control_horizon=3)
