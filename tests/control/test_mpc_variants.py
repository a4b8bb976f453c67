"""Tests of the MPC variants: move suppression, per-node slacks, absolute (Q-mode) input bounds,
disturbance forecasts, and the controllers that use them (mvmpc.control.mpc / mpc_controller).

References are computed independently of the code under test: QPs built here from black-box
predictions (``mpc.predict``) and the formulas of the module docstring, solved by quadprog; KKT
conditions with DAQP's multipliers; FIR plants simulated here; analytic slacks of a diagonal
dead-beat model.
"""

from __future__ import annotations

import itertools
import math
from types import SimpleNamespace

import numpy as np
import pytest
import quadprog

from mvmpc.bench.control import random_fir_model
from mvmpc.control.mpc import ImpulseResponseMPC, MPCConfig
from mvmpc.control.mpc_controller import MPCController, QModeMPCController
from mvmpc.control.oltc import OLTCConfig, PerNodeSlackOLTCLogic, SlackOLTCLogic
from mvmpc.control.qp import QPResult
from mvmpc.network.control_setup import ControlSetup
from mvmpc.signals import Measurement

# ----------------------------------------------------------------------------------- helpers


def random_model(rng, M, ny, nu, nd, scale=0.05):
    """Random decaying FIR coefficients (any sign)."""
    decay = np.exp(-np.arange(M) / max(M / 4, 1.0))[:, None, None]
    g = rng.normal(0.0, scale, (M, ny, nu)) * decay
    gamma = rng.normal(0.0, scale / 5, (M, ny, nd)) * decay
    return g, gamma


def quadprog_solve(H, f, C, lb, ub):
    """min 0.5 x'Hx + f'x s.t. lb <= Cx <= ub (infinite sides dropped; equal sides as one
    equality), by quadprog."""
    eq_rows, eq_rhs, rows, rhs = [], [], [], []
    for i in range(C.shape[0]):
        if np.isfinite(lb[i]) and lb[i] == ub[i]:
            eq_rows.append(C[i])
            eq_rhs.append(lb[i])
            continue
        if np.isfinite(lb[i]):
            rows.append(C[i])
            rhs.append(lb[i])
        if np.isfinite(ub[i]):
            rows.append(-C[i])
            rhs.append(-ub[i])
    Cq = np.array(eq_rows + rows).T
    x, *_ = quadprog.solve_qp(H, -f, Cq, np.array(eq_rhs + rhs), len(eq_rows))
    return x


def variant_qp(mpc, y, d, u_lo_abs, u_hi_abs, u_ref, forecast=None):
    """The QP of the module docstring, from black-box predictions and the config only.

    x = [U; eps1 (ne); eps2 (ne)] with ne = 1 (paper) or ny (per node); move suppression with
    u(k-1) = the last applied deviation (``u_history[0]``).  Absolute input bounds and references
    are the test's own.  Returns (H, f, C, lb, ub).
    """
    cfg = mpc.config
    N, Nu, nu, ny = mpc.N, mpc.Nu, mpc.nu, mpc.ny
    nU = Nu * nu
    F = mpc.predict(np.zeros((Nu, nu)), y, d, forecast).ravel()
    Psi = np.empty((F.size, nU))
    for j in range(nU):
        e = np.zeros(nU)
        e[j] = 1.0
        Psi[:, j] = mpc.predict(e.reshape(Nu, nu), y, d, forecast).ravel() - F
    q = np.tile(np.broadcast_to(np.asarray(cfg.q, float), (ny,)), N)
    r = np.tile(np.broadcast_to(np.asarray(cfg.r, float), (nu,)), Nu)
    rd = np.broadcast_to(np.asarray(cfg.r_delta, float), (nu,))
    u_prev = mpc.u_history[0]
    ne = ny if cfg.slack_mode == "per_node" else 1
    n = nU + 2 * ne
    H = np.zeros((n, n))
    f = np.zeros(n)
    H[:nU, :nU] = 2 * (Psi.T @ np.diag(q) @ Psi + np.diag(r))
    f[:nU] = 2 * Psi.T @ (q * F)
    # move suppression, written sample by sample
    for j in range(Nu):
        Sj = np.zeros((nu, nU))  # u(k+j) - u(k+j-1) = Sj U - [j == 0] u_prev
        Sj[:, j * nu : (j + 1) * nu] = np.eye(nu)
        c = np.zeros(nu)
        if j == 0:
            c = -u_prev
        else:
            Sj[:, (j - 1) * nu : j * nu] = -np.eye(nu)
        H[:nU, :nU] += 2 * Sj.T @ np.diag(rd) @ Sj
        f[:nU] += 2 * Sj.T @ (rd * c)
    for i in range(ne):
        H[nU + i, nU + i] = 2 * cfg.mu1
        H[nU + ne + i, nU + ne + i] = 2 * cfg.mu2
    f[nU:] = cfg.lam
    v_min = np.broadcast_to(np.asarray(cfg.v_min_pu, float), (ny,))
    v_max = np.broadcast_to(np.asarray(cfg.v_max_pu, float), (ny,))
    Ymin = np.tile(v_min - mpc.v_ref, N)
    Ymax = np.tile(v_max - mpc.v_ref, N)
    nY = F.size
    S = np.zeros((nY, ne))  # which slack relaxes which predicted sample
    for row in range(nY):
        S[row, row % ny if ne > 1 else 0] = 1.0
    C = np.zeros((n + 2 * nY, n))
    C[:n, :n] = np.eye(n)
    C[n : n + nY, :nU] = Psi
    C[n : n + nY, nU : nU + ne] = S
    C[n + nY :, :nU] = Psi
    C[n + nY :, nU + ne :] = -S
    lb = np.concatenate(
        [np.tile(u_lo_abs - u_ref, Nu), np.zeros(2 * ne), Ymin - F, np.full(nY, -np.inf)]
    )
    ub = np.concatenate(
        [
            np.tile(u_hi_abs - u_ref, Nu),
            np.full(2 * ne, cfg.eps_max_pu),
            np.full(nY, np.inf),
            Ymax - F,
        ]
    )
    return H, f, C, lb, ub


def kkt_residuals(prob, x, lam):
    """Stationarity, primal, dual and complementarity residuals (DAQP's sign convention)."""
    C = prob.C
    cx = C @ x
    stat = np.abs(prob.H @ x + prob.f + C.T @ lam).max()
    primal = max(0.0, float(np.max(np.maximum(prob.blower - cx, cx - prob.bupper))))
    gap_up = np.where(np.isfinite(prob.bupper), prob.bupper - cx, np.inf)
    gap_lo = np.where(np.isfinite(prob.blower), cx - prob.blower, np.inf)
    dual = max(0.0, float(np.max(np.where(np.isfinite(prob.bupper), 0.0, lam))))
    dual = max(dual, float(np.max(np.where(np.isfinite(prob.blower), 0.0, -lam))))
    comp_up = np.where(lam > 0, lam * np.where(lam > 0, gap_up, 0.0), 0.0)
    comp_lo = np.where(lam < 0, -lam * np.where(lam < 0, gap_lo, 0.0), 0.0)
    comp = float(np.max(np.abs(np.concatenate([comp_up, comp_lo]))))
    return stat, primal, dual, comp


def fir_sim_output(g, gamma, u_hist, d_hist, delta):
    """``y = sum_i g_i u(k-i) + gamma_i d(k-i) + delta``; histories newest first (row 0 = k-1)."""
    y = np.array(delta, dtype=float)
    for i in range(g.shape[0]):
        y = y + g[i] @ u_hist[i]
        if gamma.shape[2]:
            y = y + gamma[i] @ d_hist[i]
    return y


def push(hist, x):
    hist[1:] = hist[:-1]
    hist[0] = x


# ----------------------------------------------------------------- defaults: the paper's problem


def test_defaults_are_the_paper_formulation_with_exact_penalty():
    cfg = MPCConfig()
    assert cfg.r_delta == 0.0 and cfg.slack_mode == "paper"
    assert cfg.u_min is None and cfg.u_max is None and cfg.pf_inputs
    assert (cfg.input_min, cfg.input_max) == (0.6, 1.0) and cfg.lam == 1000.0
    mpc = ImpulseResponseMPC.from_model(random_fir_model(0), pf_ref=0.9)
    assert mpc._Pd is None  # no move-suppression work on the hot path
    assert mpc.qp_problem().H.shape == (12, 12)  # x = [U; eps1; eps2]
    res = mpc.step(np.full(11, 0.09), np.zeros(6))
    assert res.eps1_nodes is None and res.eps2_nodes is None  # documented for "paper"
    assert res.u_abs is res.pf


# ----------------------------------------------------- QP: quadprog agreement and KKT, >= 100


def _variant_states(n_per_family, seed=99):
    """Random states of three variant families; yields (mpc, y, d, lo_abs, hi_abs, u_ref)."""
    rng = np.random.default_rng(seed)
    fams = []
    # (a) Q-mode absolute bounds (paper slacks), realistic paper-sized model
    model = random_fir_model(3)
    fams.append(("q_bounds", model.g, model.gamma, MPCConfig(u_min=-1.0, u_max=1.0), 11, 5))
    # (b) per-node slacks, power-factor bounds, small random models with any-sign gains
    g, gamma = random_model(rng, 15, 3, 2, 2, scale=0.2)
    fams.append(
        ("per_node", g, gamma,
         MPCConfig(prediction_horizon=6, slack_mode="per_node", v_min_pu=(0.9, 0.92, 0.95)),
         3, 2)
    )
    # (c) per-node + Q-mode + move suppression, paper-sized model
    model = random_fir_model(4)
    fams.append(
        ("all", model.g, model.gamma,
         MPCConfig(slack_mode="per_node", u_min=-1.0, u_max=1.0, r_delta=(0.5, 1, 2, 0, 3)),
         11, 5)
    )
    for fam, g, gamma, cfg, ny, nu in fams:
        for _ in range(n_per_family):
            pf_mode = cfg.pf_inputs
            if pf_mode:
                lo_abs, hi_abs = np.full(nu, 0.6), np.full(nu, 1.0)
                u_ref = rng.uniform(0.6, 1.0, nu)
            else:
                u_ref = rng.uniform(-0.6, 0.6, nu)
            mpc = ImpulseResponseMPC(
                g, gamma, 2.0, cfg, v_ref=rng.uniform(0.98, 1.05, ny), u_ref=u_ref
            )
            mpc.initialise(u0=rng.uniform(-0.2, 0.2, nu), d0=rng.normal(0, 1, gamma.shape[2]))
            for _ in range(int(rng.integers(0, 4))):
                if not pf_mode:  # time-varying capability: set new bounds every step
                    cap = np.sqrt(np.maximum(0.0, 1.0 - rng.uniform(0, 1.1, nu) ** 2))
                    mpc.set_input_bounds(-cap, cap)
                mpc.step(rng.normal(0, 0.05, ny), rng.normal(0, 1, gamma.shape[2]))
            gentle = rng.random() < 0.3  # near the references: mostly interior optima
            if not pf_mode:
                # P/S up to 1.1: includes P > S, where the cap is clipped at 0
                p_over_s = rng.uniform(0.0, 0.5 if gentle else 1.1, nu)
                cap = np.sqrt(np.maximum(0.0, 1.0 - p_over_s**2))
                lo_abs, hi_abs = -cap, cap
                mpc.set_input_bounds(lo_abs, hi_abs)
            if gentle:
                y = rng.normal(0, 0.002, ny)
                d = rng.normal(0, 0.05, gamma.shape[2])
            else:
                y = rng.normal(0, 0.04, ny) + rng.choice([-0.12, -0.06, 0.0, 0.06, 0.12])
                d = rng.normal(0, 1, gamma.shape[2])
            yield fam, mpc, y, d, lo_abs, hi_abs, u_ref


def test_variants_match_quadprog_and_satisfy_kkt_on_random_states():
    counts = dict.fromkeys(
        ("states", "u_active", "eps_active", "interior", "pinned", "ref_outside"), 0
    )
    node_mixed = 0
    for _fam, mpc, y, d, lo_abs, hi_abs, u_ref in _variant_states(45):
        H, f, C, lb, ub = variant_qp(mpc, y, d, lo_abs, hi_abs, u_ref)
        x_ref = quadprog_solve(H, f, C, lb, ub)
        res = mpc.step(y, d)
        assert not res.fallback, res.fallback_reason
        x = mpc.last_qp_result.x
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-6)
        # the QP DAQP solved is the one built here
        prob = mpc.qp_problem()
        np.testing.assert_allclose(prob.H, H, rtol=1e-10, atol=1e-10 * np.abs(H).max())
        np.testing.assert_allclose(prob.f, f, rtol=1e-9, atol=1e-9 * (1 + np.abs(f).max()))
        # KKT with DAQP's multipliers
        stat, primal, dual, comp = kkt_residuals(prob, x, mpc.last_qp_result.lam)
        scale = 1.0 + np.abs(prob.f).max()
        assert stat <= 1e-8 * scale
        assert primal <= 1e-8
        assert dual == 0.0
        assert comp <= 1e-8 * scale
        # absolute input bounds hold exactly
        assert np.all(res.u_abs >= lo_abs) and np.all(res.u_abs <= hi_abs)
        ulo, uhi = mpc.u_bounds
        assert np.all(res.U >= ulo) and np.all(res.U <= uhi)
        if mpc.slack_mode == "per_node":
            assert res.eps1_nodes.shape == (mpc.ny,) and res.eps2_nodes.shape == (mpc.ny,)
            assert res.eps1 == res.eps1_nodes.max() and res.eps2 == res.eps2_nodes.max()
            e = np.concatenate([res.eps1_nodes, res.eps2_nodes])
            node_mixed += bool(np.any(e > 1e-6) and np.any(e[: mpc.ny] + e[mpc.ny :] == 0))
        counts["states"] += 1
        act = np.isclose(res.U, ulo, atol=1e-9) | np.isclose(res.U, uhi, atol=1e-9)
        counts["u_active"] += bool(act.any())
        counts["eps_active"] += bool(res.eps1 > 1e-6 or res.eps2 > 1e-6)
        counts["interior"] += bool(not act.any() and res.eps1 == 0 and res.eps2 == 0)
        counts["pinned"] += bool(np.any(hi_abs == lo_abs))
        counts["ref_outside"] += bool(np.any((u_ref < lo_abs) | (u_ref > hi_abs)))
    assert counts["states"] >= 100
    # the sample covers the interesting cases
    assert counts["u_active"] >= 30 and counts["eps_active"] >= 20, counts
    assert counts["interior"] >= 10, counts
    assert counts["pinned"] >= 5 and counts["ref_outside"] >= 10, counts
    assert node_mixed >= 10  # some nodes relaxed while others are not


# -------------------------------------------------------- per-node slacks: analytic diagonal case


def _deadbeat_diagonal(K, M=6):
    """y_i(k) = K_i u_i(k-1) + delta_i: a diagonal model whose input acts fully in one sample."""
    g = np.zeros((M, K.size, K.size))
    g[0] = np.diag(K)
    return g


def test_per_node_slacks_zero_exactly_where_bounds_can_be_met():
    """Diagonal dead-beat model: node i's predictions are y_i + K_i (u_i - u0_i), so its band is
    reachable iff [y_i + K_i (lo_i - u0_i), y_i + K_i (hi_i - u0_i)] meets it, and otherwise the
    least violation is the distance between the two intervals."""
    rng = np.random.default_rng(17)
    ny = 4
    n_met = n_unmet = 0
    for _ in range(60):
        K = rng.uniform(0.05, 0.3, ny) * rng.choice([-1.0, 1.0], ny)
        g = _deadbeat_diagonal(K)
        cfg = MPCConfig(prediction_horizon=5, slack_mode="per_node", u_min=-1.0, u_max=1.0)
        v_ref = rng.uniform(0.97, 1.03, ny)
        mpc = ImpulseResponseMPC(g, None, 2.0, cfg, v_ref=v_ref, u_ref=0.0)
        cap = rng.uniform(0.0, 1.0, ny)
        mpc.set_input_bounds(-cap, cap)
        u0 = rng.uniform(-0.3, 0.3, ny)
        mpc.initialise(u0=u0)
        y = rng.normal(0.0, 0.12, ny)  # V - v_ref, from well inside to far outside the band
        res = mpc.step(y)
        assert not res.fallback
        ends = np.stack([y + K * (-cap - u0), y + K * (cap - u0)])
        low, high = ends.min(axis=0), ends.max(axis=0)
        ylo, yhi = 0.9 - v_ref, 1.1 - v_ref
        need_down = np.maximum(low - yhi, 0.0)  # the least upper violation
        need_up = np.maximum(ylo - high, 0.0)
        met = (need_down == 0.0) & (need_up == 0.0)
        assert np.all(res.eps2_nodes[met] == 0.0) and np.all(res.eps1_nodes[met] == 0.0)
        np.testing.assert_allclose(res.eps2_nodes, need_down, rtol=0, atol=1e-8)
        np.testing.assert_allclose(res.eps1_nodes, need_up, rtol=0, atol=1e-8)
        assert np.all(res.eps2_nodes[need_down > 0] > 0)
        assert np.all(res.eps1_nodes[need_up > 0] > 0)
        n_met += int(met.sum())
        n_unmet += int((~met).sum())
        # the paper's single pair on the same state: the worst node's violation
        paper = ImpulseResponseMPC(g, None, 2.0, MPCConfig(
            prediction_horizon=5, u_min=-1.0, u_max=1.0), v_ref=v_ref, u_ref=0.0)
        paper.set_input_bounds(-cap, cap)
        paper.initialise(u0=u0)
        rp = paper.step(y)
        assert rp.eps2 == pytest.approx(need_down.max(), abs=1e-8)
        assert rp.eps1 == pytest.approx(need_up.max(), abs=1e-8)
    assert n_met >= 60 and n_unmet >= 40


def test_per_node_fallback_reports_per_node_predicted_violation(monkeypatch):
    K = np.array([0.2, 0.1, -0.15])
    cfg = MPCConfig(prediction_horizon=4, slack_mode="per_node", u_min=-0.1, u_max=0.1)
    mpc = ImpulseResponseMPC(_deadbeat_diagonal(K), None, 2.0, cfg, v_ref=1.0)
    failed = QPResult(x=None, status="infeasible", exitflag=-1, iterations=0,
                      solve_time_s=0.0, primal_residual=math.inf, objective=math.nan)
    monkeypatch.setattr(mpc._solver, "solve", lambda: failed)
    y = np.array([0.15, 0.0, -0.2])  # node 0 above the band, node 2 below
    res = mpc.step(y)
    assert res.fallback
    # the held initial plan (u = 0): predictions equal y
    np.testing.assert_allclose(res.eps2_nodes, [0.05, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(res.eps1_nodes, [0.0, 0.0, 0.1], atol=1e-12)
    assert (res.eps1, res.eps2) == (pytest.approx(0.1), pytest.approx(0.05))


# ------------------------------------------------------------------------- move suppression


def _closed_loop_inputs(r_delta, n_steps=120, gain=3.0):
    """Exact FIR plant with ``gain`` times the model's input gains; one node starts 0.02 p.u.
    above v_max.  Returns (applied inputs incl. the initial one, final violation)."""
    model = random_fir_model(7)
    cfg = MPCConfig(r_delta=r_delta)
    mpc = ImpulseResponseMPC.from_model(model, cfg, v_ref=1.03, pf_ref=0.95)
    g_plant = gain * model.g
    M = model.g.shape[0]
    u_hist = np.zeros((M, 5))
    d_hist = np.zeros((M, 6))
    delta = np.zeros(11)
    delta[4] = 0.09
    ylo, yhi = mpc.y_bounds
    us = [np.zeros(5)]
    viol = 0.0
    for _ in range(n_steps):
        y = fir_sim_output(g_plant, model.gamma, u_hist, d_hist, delta)
        viol = max(0.0, float(np.max(y - yhi)), float(np.max(ylo - y)))
        res = mpc.step(y, np.zeros(6))
        push(u_hist, res.u)
        us.append(np.array(res.u))
    assert mpc.n_fallbacks == 0
    return np.array(us), viol


def total_variation(us):
    return float(np.abs(np.diff(us, axis=0)).sum())


def test_move_suppression_reduces_total_variation_under_gain_mismatch():
    weights = (0.0, 1.0, 10.0, 100.0)
    runs = {rd: _closed_loop_inputs(rd) for rd in weights}
    tv = [total_variation(runs[rd][0]) for rd in weights]
    assert all(a > b for a, b in itertools.pairwise(tv)), tv
    # without suppression the mismatch sustains an oscillation of the inputs; with it, it dies
    late = {rd: total_variation(runs[rd][0][60:]) for rd in weights}
    assert late[0.0] > 5.0 and late[10.0] < 0.2 * late[0.0], late
    # and the voltages still end in the band
    assert runs[10.0][1] <= 1e-6 and runs[100.0][1] <= 1e-3


def test_move_suppression_uses_the_last_applied_input():
    """With r_delta huge and the output in the band, the plan stays at u(k-1) (not at 0)."""
    model = random_fir_model(2)
    mpc = ImpulseResponseMPC.from_model(model, MPCConfig(r_delta=1e6), pf_ref=0.9)
    u0 = np.array([-0.1, 0.05, -0.2, 0.0, 0.1])
    mpc.initialise(u0=u0)
    res = mpc.step(np.zeros(11), np.zeros(6))
    np.testing.assert_allclose(res.U, np.tile(u0, (2, 1)), atol=1e-4)
    # and re-expressed after a reference change (absolute pf kept)
    mpc.set_references(pf_ref=0.8)
    res2 = mpc.step(np.zeros(11), np.zeros(6))
    np.testing.assert_allclose(res2.pf, res.pf, atol=1e-4)


# ---------------------------------------------------------------------------------- forecasts

NODES = ("NA", "NB")
MANIP = ("DGA", "DGB")
DIST = ("DGC",)


def _forecast_model(M=30):
    """Slow inputs (time constant ~ 10 s), a fast measured disturbance (one sample)."""
    i = np.arange(1, M + 1)
    h = np.exp(-2.0 * (i - 1) / 10.0)
    h /= h.sum()
    g = h[:, None, None] * np.array([[0.30, 0.05], [0.05, 0.25]])[None]
    gamma = np.zeros((M, 2, 1))
    gamma[0, :, 0] = [0.02, 0.01]  # p.u. per MW, within 2 s
    return SimpleNamespace(
        g=g, gamma=gamma, sampling_time_s=2.0, output_names=NODES,
        input_names=tuple(f"pf_ref:{d}" for d in MANIP), disturbance_names=("p_mw:DGC",),
    )


def _forecast_run(with_forecast, *, k_step=20, n_steps=45, d_step_mw=4.0):
    """MPCController on the exact FIR plant; DGC's P steps 0 -> 4 MW at sample k_step."""
    model = _forecast_model()
    M = model.g.shape[0]
    setup = ControlSetup(controlled_nodes=NODES, manipulated_dgs=MANIP,
                         measured_disturbance_dgs=DIST, sampling_time_s=2.0,
                         impulse_response_length=M, prediction_horizon=10, control_horizon=2)
    pf_ref = {"DGA": 0.95, "DGB": 0.95}
    v_ref = {"NA": 1.06, "NB": 1.06}

    def schedule(k):
        return d_step_mw if k >= k_step else 0.0

    def forecast_fn(t_s):
        k = round(t_s / 2.0)
        return np.array([[schedule(k + j)] for j in range(1, 11)])

    ctrl = MPCController(model, setup, v_ref, pf_ref,
                         forecast_fn=forecast_fn if with_forecast else None)
    pf0 = np.array([0.95, 0.95])
    p_dg = np.array([1.0, 1.0])

    def meas(k, v, pf):
        q = -p_dg * np.tan(np.arccos(pf))
        return Measurement(t_s=2.0 * k, bus_names=NODES, vm_pu=v, dg_names=MANIP + DIST,
                           p_mw=np.r_[p_dg, schedule(k)], q_mvar=np.r_[q, 0.0], tap_pos=0)

    u_hist = np.zeros((M, 2))
    d_hist = np.zeros((M, 1))
    base = np.array([1.06, 1.06])  # steady state at the references, in the band
    ctrl.initialise(meas(0, base, pf0))
    pf = pf0
    volts, moves = [], []
    for k in range(n_steps):
        v = base + fir_sim_output(model.g, model.gamma, u_hist, d_hist, np.zeros(2))
        volts.append(v)
        act = ctrl.step(meas(k, v, pf))
        pf = np.array([act.setpoints.pf_ref[d] for d in MANIP])
        push(u_hist, pf - pf0)
        push(d_hist, [schedule(k)])
        moves.append(pf - pf0)
    assert ctrl.mpc.n_fallbacks == 0
    return np.array(volts), np.array(moves)


def test_perfect_forecast_makes_the_mpc_act_before_the_disturbance():
    k_step = 20
    v_fc, u_fc = _forecast_run(True, k_step=k_step)
    v_no, u_no = _forecast_run(False, k_step=k_step)
    over_fc = np.maximum(v_fc - 1.1, 0.0).max(axis=1)
    over_no = np.maximum(v_no - 1.1, 0.0).max(axis=1)
    # without a forecast nothing happens before the step is measured, and the step (which the
    # slow inputs cannot counter within one sample) violates the band
    np.testing.assert_allclose(u_no[:k_step], 0.0, atol=1e-9)
    assert over_no[k_step + 1] > 0.01
    # with it, the MPC absorbs ahead of the step (predicted violation avoided earlier) ...
    first_move = int(np.flatnonzero(np.abs(u_fc).max(axis=1) > 1e-4)[0])
    assert first_move < k_step
    assert np.all(u_fc[k_step - 1] < -1e-3)  # both DGs absorb more (lower pf) before the step
    # ... so the violation after the step is smaller, shorter and ends earlier (here: none)
    assert over_fc.max() < 0.5 * over_no.max()
    assert over_fc.max() <= 1e-6
    assert np.sum(over_fc > 1e-4) < np.sum(over_no > 1e-4)
    last_fc = np.flatnonzero(over_fc > 1e-4)
    last_no = np.flatnonzero(over_no > 1e-4)
    assert last_fc.size == 0 or last_fc[-1] < last_no[-1]


def test_forecast_fn_validation():
    model = _forecast_model()
    setup = ControlSetup(controlled_nodes=NODES, manipulated_dgs=MANIP,
                         measured_disturbance_dgs=DIST, impulse_response_length=30)
    refs = ({"NA": 1.0, "NB": 1.0}, {"DGA": 0.95, "DGB": 0.95})
    with pytest.raises(ValueError, match="forecast_fn"):
        MPCController(model, setup, *refs, forecast_fn=3.0)
    no_dist = SimpleNamespace(**{**vars(model), "gamma": None, "disturbance_names": ()})
    with pytest.raises(ValueError, match="forecast_fn"):
        MPCController(no_dist, setup, *refs, forecast_fn=lambda t: np.zeros((10, 1)))
    ctrl = MPCController(model, setup, *refs, forecast_fn=lambda t: np.zeros((3, 1)))
    m = Measurement(t_s=0.0, bus_names=NODES, vm_pu=np.array([1.0, 1.0]),
                    dg_names=MANIP + DIST, p_mw=np.array([1.0, 1.0, 0.0]),
                    q_mvar=np.zeros(3), tap_pos=0)
    ctrl.initialise(m)
    with pytest.raises(ValueError, match="forecast must have shape"):
        ctrl.step(m)


# ---------------------------------------------------------------------------------- Q-mode


Q_MANIP = ("DG4", "DG5")
Q_NODES = ("N1", "N2")
S_RATED = {"DG4": 2.0, "DG5": 5.0}


def _q_model(M=20):
    i = np.arange(1, M + 1)
    h = np.exp(-2.0 * (i - 1) / 4.0)
    h /= h.sum()
    g = h[:, None, None] * np.array([[0.06, 0.01], [0.01, 0.08]])[None]  # p.u. V per p.u. Q
    return SimpleNamespace(g=g, gamma=np.zeros((M, 2, 0)), sampling_time_s=2.0,
                           output_names=Q_NODES, input_names=tuple(f"q_ref:{d}" for d in Q_MANIP),
                           disturbance_names=())


def _q_setup(M=20):
    return ControlSetup(controlled_nodes=Q_NODES, manipulated_dgs=Q_MANIP,
                        measured_disturbance_dgs=(), impulse_response_length=M)


def _q_meas(t, v, p, q, tap=0):
    return Measurement(t_s=t, bus_names=Q_NODES, vm_pu=np.asarray(v, float), dg_names=Q_MANIP,
                       p_mw=np.asarray(p, float), q_mvar=np.asarray(q, float), tap_pos=tap)


@pytest.mark.parametrize(
    ("p_mw", "q_max_pu", "cap"),
    [
        ((0.0, 0.0), None, (1.0, 1.0)),  # PV at 1 am: the whole rating
        ((1.2, 4.0), None, (0.8, 0.6)),  # P/S = 0.6 and 0.8
        ((2.0, 5.0), None, (0.0, 0.0)),  # at the rating: Q pinned at 0
        ((2.4, 6.0), None, (0.0, 0.0)),  # above it (measurement): clipped at >= 0
        ((0.0, 4.0), 0.436, (0.436, 0.436)),  # a grid-code cap below the circle ...
        ((0.0, 4.0), {"DG5": 0.5}, (1.0, 0.5)),  # ... per DG
    ],
)
def test_q_mode_bounds_follow_the_capability_at_measured_p(p_mw, q_max_pu, cap):
    ctrl = QModeMPCController(_q_model(), _q_setup(), {"N1": 1.0, "N2": 1.0},
                              {"DG4": 0.0, "DG5": 0.0}, S_RATED, q_max_pu=q_max_pu)
    ctrl.initialise(_q_meas(0.0, [1.0, 1.0], (0.5, 0.5), (0.0, 0.0)))
    act = ctrl.step(_q_meas(2.0, [1.12, 1.12], p_mw, (0.0, 0.0)))  # both nodes too high
    lo, hi = ctrl.mpc.input_bounds
    np.testing.assert_allclose(hi, cap, atol=1e-12)
    np.testing.assert_allclose(lo, -np.array(cap), atol=1e-12)
    q = np.array([act.setpoints.q_ref_mvar[d] for d in Q_MANIP])
    assert act.setpoints.pf_ref == {}
    s = np.array([S_RATED[d] for d in Q_MANIP])
    assert np.all(np.abs(q) <= np.array(cap) * s + 1e-9)
    np.testing.assert_allclose(q, ctrl.last.u_abs * s)
    # too high: every DG with capability absorbs
    assert np.all(q[np.array(cap) > 0.1] < -0.05)


def test_q_mode_dg_at_zero_p_supports_the_voltage_in_both_directions():
    """Exact FIR plant; PV-like DGs at P = 0 move the voltages back into the band from above
    (absorbing) and from below (injecting), in p.u. of their ratings."""
    model = _q_model()
    M = model.g.shape[0]
    s = np.array([S_RATED[d] for d in Q_MANIP])
    for offset, sign in ((0.13, -1.0), (-0.13, +1.0)):
        ctrl = QModeMPCController(model, _q_setup(), {"N1": 1.0, "N2": 1.0},
                                  {"DG4": 0.0, "DG5": 0.0}, S_RATED)
        u_hist = np.zeros((M, 2))
        base = 1.0 + offset
        q = np.zeros(2)
        ctrl.initialise(_q_meas(0.0, [base, base], (0.0, 0.0), q))
        for k in range(30):
            v = base + fir_sim_output(model.g, model.gamma, u_hist, np.zeros((M, 0)), 0.0)
            act = ctrl.step(_q_meas(2.0 * k, v, (0.0, 0.0), q))
            q = np.array([act.setpoints.q_ref_mvar[d] for d in Q_MANIP])
            push(u_hist, q / s)
        assert np.all(sign * q > 0.5)  # absorbing for too high, injecting for too low
        assert np.all(np.abs(q) <= s + 1e-9)
        assert np.all(np.abs(v - 1.0) <= 0.1 + 1e-6), v


def test_q_mode_reference_and_initial_state():
    ctrl = QModeMPCController(_q_model(), _q_setup(), {"N1": 1.01, "N2": 1.0},
                              {"DG4": -0.4, "DG5": 1.0}, S_RATED)
    np.testing.assert_allclose(ctrl.q_ref_pu, [-0.2, 0.2])
    ctrl.initialise(_q_meas(0.0, [1.01, 1.0], (1.0, 1.0), (-0.4, 1.0)))
    np.testing.assert_allclose(ctrl.mpc.u_history[0], 0.0, atol=1e-15)  # at the reference
    act = ctrl.step(_q_meas(2.0, [1.01, 1.0], (1.0, 1.0), (-0.4, 1.0)))
    np.testing.assert_allclose([act.setpoints.q_ref_mvar[d] for d in Q_MANIP], [-0.4, 1.0],
                               atol=1e-6)  # at the reference, in the band: stays there


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"s_rated_mva": {"DG4": 2.0}}, "s_rated_mva"),
        ({"s_rated_mva": {"DG4": 2.0, "DG5": 0.0}}, "s_rated_mva"),
        ({"q_max_pu": -0.1}, "q_max_pu"),
        ({"q_max_pu": {"DG5": math.nan}}, "q_max_pu"),
        ({"mpc": MPCConfig(u_min=0.1, u_max=0.5)}, "u_min"),
        ({"mpc": MPCConfig(pf_min=0.8)}, "pf_min"),
        ({"q_ref_mvar": {"DG4": 0.0}}, "q_ref_mvar"),
        ({"q_ref_mvar": {"DG4": 3.0, "DG5": 0.0}}, "u_ref"),  # 1.5 p.u. > u_max
        ({"oltc": OLTCConfig(), "oltc_logic": "per_node"}, "slack_mode"),
        ({"oltc": OLTCConfig(), "oltc_logic": "nope"}, "oltc_logic"),
        ({"tap_voltage_step_pu": 0.015}, "tap_voltage_step_pu"),
    ],
)
def test_q_mode_bad_arguments_raise_naming_the_field(kwargs, match):
    args = {"q_ref_mvar": {"DG4": 0.0, "DG5": 0.0}, "s_rated_mva": S_RATED}
    args.update(kwargs)
    q_ref, s_rated = args.pop("q_ref_mvar"), args.pop("s_rated_mva")
    with pytest.raises(ValueError, match=match):
        QModeMPCController(_q_model(), _q_setup(), {"N1": 1.0, "N2": 1.0}, q_ref, s_rated,
                           **args)


# ------------------------------------------------------- controllers with the per-node OLTC logic


def test_controller_with_per_node_logic_taps_only_without_opposite_violation():
    """N1 cannot be brought below v_max (the DGs are pinned at P = S): with per-node slacks the
    logic lowers the busbar voltage; with N2 also unreachably low it does nothing (conflict)."""
    cfg = MPCConfig(slack_mode="per_node")
    oltc = OLTCConfig(dwell_time_s=4.0)
    for v, expected_cmd, conflict in (((1.13, 1.0), +1, False), ((1.13, 0.85), 0, True)):
        ctrl = QModeMPCController(_q_model(), _q_setup(), {"N1": 1.0, "N2": 1.0},
                                  {"DG4": 0.0, "DG5": 0.0}, S_RATED, mpc=cfg, oltc=oltc)
        assert isinstance(ctrl.logic, PerNodeSlackOLTCLogic)
        p_full = (2.0, 5.0)  # no reactive capability left
        ctrl.initialise(_q_meas(0.0, v, p_full, (0.0, 0.0)))
        cmds = [ctrl.step(_q_meas(2.0 * k, v, p_full, (0.0, 0.0))).setpoints.tap_step
                for k in range(4)]
        res = ctrl.last
        assert res.eps2_nodes[0] == pytest.approx(0.03, abs=1e-8)
        assert res.eps2_nodes[1] == 0.0
        assert res.eps1_nodes[1] == pytest.approx(0.05 if conflict else 0.0, abs=1e-8)
        assert cmds == [0, 0, expected_cmd, 0]  # dwell 4 s at T = 2 s
        assert ctrl.logic.conflict is conflict
        assert ctrl.counters.extra["oltc_conflicts"] == (4.0 if conflict else 0.0)
        # the paper's logic on the same slacks (their maxima) would tap in both cases
        paper = SlackOLTCLogic(oltc)
        assert paper.condition(res.eps1, res.eps2) == (+1 if not conflict else -1)


def test_controller_default_logic_follows_slack_mode():
    model = _forecast_model()
    setup = ControlSetup(controlled_nodes=NODES, manipulated_dgs=MANIP,
                         measured_disturbance_dgs=DIST, impulse_response_length=30)
    refs = ({"NA": 1.0, "NB": 1.0}, {"DGA": 0.95, "DGB": 0.95})
    assert isinstance(MPCController(model, setup, *refs, oltc=OLTCConfig()).logic,
                      SlackOLTCLogic)
    per = MPCController(model, setup, *refs, oltc=OLTCConfig(),
                        mpc=MPCConfig(slack_mode="per_node"))
    assert isinstance(per.logic, PerNodeSlackOLTCLogic) and per.oltc_logic == "per_node"
    # per-node slacks read by the paper's logic (their maxima) is allowed
    mixed = MPCController(model, setup, *refs, oltc=OLTCConfig(), oltc_logic="paper",
                          mpc=MPCConfig(slack_mode="per_node"))
    assert isinstance(mixed.logic, SlackOLTCLogic)


# ------------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"r_delta": -0.1}, "r_delta"),
        ({"r_delta": (0.1, math.nan)}, "r_delta"),
        ({"r_delta": "big"}, "r_delta"),
        ({"slack_mode": "per_output"}, "slack_mode"),
        ({"slack_mode": None}, "slack_mode"),
        ({"u_min": -1.0}, "u_max"),
        ({"u_max": 1.0}, "u_min"),
        ({"u_min": 0.5, "u_max": 0.2}, "u_min"),
        ({"u_min": (-1.0, math.inf), "u_max": 1.0}, "u_min"),
        ({"u_min": (-1.0, -1.0), "u_max": (1.0, 1.0, 1.0)}, "u_min"),
        ({"u_min": -1.0, "u_max": 1.0, "pf_min": 0.8}, "pf_min"),
        ({"u_min": -1.0, "u_max": "x"}, "u_max"),
    ],
)
def test_bad_variant_config_raises_naming_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MPCConfig(**kwargs)


def test_constructor_and_bound_validation_name_the_problem():
    rng = np.random.default_rng(0)
    g, gamma = random_model(rng, 8, 2, 2, 1)
    with pytest.raises(ValueError, match="r_delta"):
        ImpulseResponseMPC(g, gamma, 2.0, MPCConfig(prediction_horizon=4, r_delta=(1, 2, 3)))
    with pytest.raises(ValueError, match="u_min"):
        ImpulseResponseMPC(g, gamma, 2.0, MPCConfig(prediction_horizon=4, u_min=(-1, -1, -1),
                                                    u_max=1.0))
    qcfg = MPCConfig(prediction_horizon=4, u_min=-0.5, u_max=0.5)
    with pytest.raises(ValueError, match="u_ref"):
        ImpulseResponseMPC(g, gamma, 2.0, qcfg, u_ref=0.7)
    with pytest.raises(ValueError, match="not both"):
        ImpulseResponseMPC(g, gamma, 2.0, qcfg, u_ref=0.1, pf_ref=0.1)
    mpc = ImpulseResponseMPC(g, gamma, 2.0, qcfg)
    np.testing.assert_array_equal(mpc.u_ref, 0.0)  # default reference of absolute inputs
    with pytest.raises(ValueError, match="u_min"):
        mpc.set_input_bounds([0.2, 0.0], [0.1, 0.3])
    with pytest.raises(ValueError, match="u_max"):
        mpc.set_input_bounds(-0.1, [0.1, math.nan])
    with pytest.raises(ValueError, match="u_min"):
        mpc.set_input_bounds([0.0, 0.0, 0.0], 0.1)
    with pytest.raises(ValueError, match="u_ref"):
        mpc.set_references(u_ref=0.9)
    pf_mpc = ImpulseResponseMPC(g, gamma, 2.0, MPCConfig(prediction_horizon=4), pf_ref=0.9)
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        pf_mpc.set_input_bounds(0.5, 1.2)
    pf_mpc.set_input_bounds(0.8, 0.95)  # narrower pf range: the next step respects it
    res = pf_mpc.step(np.full(2, 0.3), np.zeros(1))
    assert np.all(res.pf >= 0.8) and np.all(res.pf <= 0.95)


def test_controller_enforces_the_set_up_band_and_horizons():
    """A set-up with a ±5 % band and N = 6 gives an MPC with that band (not MPCConfig's 0.9-1.1)."""
    from mvmpc.control.mpc_controller import config_for_setup

    model = _forecast_model()
    setup = ControlSetup(controlled_nodes=NODES, manipulated_dgs=MANIP,
                         measured_disturbance_dgs=DIST, impulse_response_length=30,
                         v_min_pu=0.95, v_max_pu=1.05, prediction_horizon=6, pf_min=0.8)
    refs = ({"NA": 1.0, "NB": 1.0}, {"DGA": 0.95, "DGB": 0.95})
    ctrl = MPCController(model, setup, *refs)
    cfg = ctrl.mpc.config
    assert (cfg.v_min_pu, cfg.v_max_pu, cfg.prediction_horizon, cfg.pf_min) == (0.95, 1.05, 6, 0.8)
    # the (absolute) input bounds follow the set-up's pf bounds
    lo, hi = ctrl.mpc.input_bounds
    np.testing.assert_allclose(lo, 0.8)
    np.testing.assert_allclose(hi, 1.0)
    # a value set on purpose must agree with the set-up
    with pytest.raises(ValueError, match="v_max_pu"):
        MPCController(model, setup, *refs, mpc=MPCConfig(v_max_pu=1.08))
    same = config_for_setup(MPCConfig(v_max_pu=1.05, r_delta=0.3), setup)
    assert (same.v_max_pu, same.v_min_pu, same.r_delta) == (1.05, 0.95, 0.3)
    # the paper's set-up leaves MPCConfig's defaults as they are
    paper = ControlSetup(controlled_nodes=NODES, manipulated_dgs=MANIP,
                         measured_disturbance_dgs=DIST)
    assert config_for_setup(None, paper) == MPCConfig()


def test_q_mode_bounds_follow_the_measured_names_whatever_their_order():
    """The manipulated DGs' P is read by name: a measurement that lists the DGs in another order,
    or with another DG besides, gives the same bounds; one without a manipulated DG is refused."""
    ctrl = QModeMPCController(_q_model(), _q_setup(), {"N1": 1.0, "N2": 1.0},
                              {"DG4": 0.0, "DG5": 0.0}, S_RATED)
    ctrl.initialise(_q_meas(0.0, [1.0, 1.0], (0.5, 0.5), (0.0, 0.0)))
    ctrl.step(_q_meas(2.0, [1.0, 1.0], (1.2, 4.0), (0.0, 0.0)))
    want = ctrl.mpc.input_bounds[1].copy()
    other = Measurement(t_s=4.0, bus_names=Q_NODES, vm_pu=np.ones(2),
                        dg_names=("DGX", Q_MANIP[1], Q_MANIP[0]), p_mw=np.array([9.0, 4.0, 1.2]),
                        q_mvar=np.zeros(3), tap_pos=0)
    ctrl.step(other)
    np.testing.assert_array_equal(ctrl.mpc.input_bounds[1], want)
    missing = Measurement(t_s=6.0, bus_names=Q_NODES, vm_pu=np.ones(2), dg_names=(Q_MANIP[0],),
                          p_mw=np.array([1.2]), q_mvar=np.zeros(1), tap_pos=0)
    with pytest.raises(KeyError, match=Q_MANIP[1]):
        ctrl.step(missing)
