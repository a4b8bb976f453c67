"""Tests of the impulse-response MPC (mvmpc.control.mpc).

Every reference value below is computed independently of the code under test: direct FIR
simulation with explicit loops, a QP built here from the paper's formulas and solved by quadprog,
KKT conditions, or analytic bounds.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import quadprog
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mvmpc.bench.control import random_fir_model
from mvmpc.control.mpc import DEFAULT_LAM, ImpulseResponseMPC, MPCConfig
from mvmpc.control.qp import QPResult

# ----------------------------------------------------------------------------------- helpers


def random_model(rng, M, ny, nu, nd, scale=0.05):
    """Random decaying FIR coefficients (any sign)."""
    decay = np.exp(-np.arange(M) / max(M / 4, 1.0))[:, None, None]
    g = rng.normal(0.0, scale, (M, ny, nu)) * decay
    gamma = rng.normal(0.0, scale / 5, (M, ny, nd)) * decay
    return g, gamma


def fir_output(g, gamma, u, d, delta, t):
    """Direct simulation ``y(t) = sum_{i=1..M} g_i u(t-i) + gamma_i d(t-i) + delta`` (loops).

    ``u``, ``d`` are dicts time -> vector (times before the recorded past fall back to key None).
    """
    M = g.shape[0]
    y = np.array(delta, dtype=float).copy()
    for i in range(1, M + 1):
        ui = u.get(t - i, u[None])
        di = d.get(t - i, d[None])
        y += g[i - 1] @ ui
        if gamma.shape[2]:
            y += gamma[i - 1] @ di
    return y


def quadprog_solve(H, f, C, lb, ub):
    """min 0.5 x'Hx + f'x s.t. lb <= Cx <= ub (infinite sides dropped), by quadprog."""
    rows, rhs = [], []
    for i in range(C.shape[0]):
        if np.isfinite(lb[i]):
            rows.append(C[i])
            rhs.append(lb[i])
        if np.isfinite(ub[i]):
            rows.append(-C[i])
            rhs.append(-ub[i])
    Cq = np.array(rows).T
    x, _, _, _, lagr, _ = quadprog.solve_qp(H, -f, Cq, np.array(rhs), 0)
    return x, lagr


def paper_qp(mpc, y, d, forecast=None):
    """The paper's QP built here from black-box predictions ``mpc.predict`` and the config.

    Returns (H, f, C, lb, ub) over x = [U; eps1; eps2] for the *current* state of ``mpc``.
    """
    cfg = mpc.config
    nU = mpc.Nu * mpc.nu
    F = mpc.predict(np.zeros((mpc.Nu, mpc.nu)), y, d, forecast).ravel()
    Psi = np.empty((F.size, nU))
    for j in range(nU):
        e = np.zeros(nU)
        e[j] = 1.0
        Psi[:, j] = mpc.predict(e.reshape(mpc.Nu, mpc.nu), y, d, forecast).ravel() - F
    q = np.tile(np.broadcast_to(np.asarray(cfg.q, float), (mpc.ny,)), mpc.N)
    r = np.tile(np.broadcast_to(np.asarray(cfg.r, float), (mpc.nu,)), mpc.Nu)
    n = nU + 2
    H = np.zeros((n, n))
    H[:nU, :nU] = 2 * (Psi.T @ np.diag(q) @ Psi + np.diag(r))
    H[nU, nU] = 2 * cfg.mu1
    H[nU + 1, nU + 1] = 2 * cfg.mu2
    f = np.concatenate([2 * Psi.T @ (q * F), [cfg.lam, cfg.lam]])
    pf_min = np.broadcast_to(np.asarray(cfg.pf_min, float), (mpc.nu,))
    pf_max = np.broadcast_to(np.asarray(cfg.pf_max, float), (mpc.nu,))
    v_min = np.broadcast_to(np.asarray(cfg.v_min_pu, float), (mpc.ny,))
    v_max = np.broadcast_to(np.asarray(cfg.v_max_pu, float), (mpc.ny,))
    Ymin = np.tile(v_min - mpc.v_ref, mpc.N)
    Ymax = np.tile(v_max - mpc.v_ref, mpc.N)
    nY = F.size
    # rows: U bounds, eps bounds, Y_min - eps1 <= Psi U + F, Psi U + F <= Y_max + eps2
    C = np.zeros((n + 2 * nY, n))
    C[:n, :n] = np.eye(n)
    C[n : n + nY, :nU] = Psi
    C[n : n + nY, nU] = 1.0
    C[n + nY :, :nU] = Psi
    C[n + nY :, nU + 1] = -1.0
    lb = np.concatenate(
        [np.tile(pf_min - mpc.pf_ref, mpc.Nu), [0, 0], Ymin - F, np.full(nY, -np.inf)]
    )
    ub = np.concatenate(
        [
            np.tile(pf_max - mpc.pf_ref, mpc.Nu),
            [cfg.eps_max_pu, cfg.eps_max_pu],
            np.full(nY, np.inf),
            Ymax - F,
        ]
    )
    return H, f, C, lb, ub, Psi, F


def hard_qp_multipliers(H, f, C, lb, ub, nU, nY):
    """Solve the hard-output-constraint QP (eps fixed to 0); return (x_U, nu_lo_sum, nu_hi_sum)
    or None if it is infeasible."""
    n = nU + 2
    keep = np.r_[0:nU, n : n + 2 * nY]
    Ch = C[np.ix_(keep, np.arange(nU))]
    try:
        x, lagr = quadprog_solve(H[:nU, :nU], f[:nU], Ch, lb[keep], ub[keep])
    except ValueError:
        return None
    # quadprog's multipliers come in the order rows were added by quadprog_solve: for each kept
    # row its finite lower side then its finite upper side.  U rows have both sides.
    lag = list(lagr)
    idx = 2 * nU
    nu_lo = float(np.sum(lag[idx : idx + nY]))
    nu_hi = float(np.sum(lag[idx + nY : idx + 2 * nY]))
    return x, nu_lo, nu_hi


def kkt_residuals(prob, x, lam):
    """Stationarity, primal, dual and complementarity residuals of a DAQP solution."""
    C = prob.C
    cx = C @ x
    stat = np.abs(prob.H @ x + prob.f + C.T @ lam).max()
    primal = max(0.0, float(np.max(np.maximum(prob.blower - cx, cx - prob.bupper))))
    # dual: lam > 0 only at an active upper bound, lam < 0 only at an active lower bound
    gap_up = np.where(np.isfinite(prob.bupper), prob.bupper - cx, np.inf)
    gap_lo = np.where(np.isfinite(prob.blower), cx - prob.blower, np.inf)
    dual = max(0.0, float(np.max(np.where(np.isfinite(prob.bupper), 0.0, lam))))
    dual = max(dual, float(np.max(np.where(np.isfinite(prob.blower), 0.0, -lam))))
    comp_up = np.where(lam > 0, lam * np.where(lam > 0, gap_up, 0.0), 0.0)
    comp_lo = np.where(lam < 0, -lam * np.where(lam < 0, gap_lo, 0.0), 0.0)
    comp = float(np.max(np.abs(np.concatenate([comp_up, comp_lo]))))
    return stat, primal, dual, comp


def diversify(mpc, rng, n_steps):
    """Run a few steps with random measurements so the histories are not constant."""
    for _ in range(n_steps):
        mpc.step(rng.normal(0, 0.05, mpc.ny), rng.normal(0, 1, mpc.nd))


# ------------------------------------------------------------------------ condensed prediction


@pytest.mark.parametrize(
    ("M", "ny", "nu", "nd", "N", "Nu", "use_forecast"),
    [
        (12, 3, 2, 2, 5, 2, False),
        (12, 3, 2, 2, 5, 2, True),
        (8, 2, 3, 0, 8, 1, False),  # N = M, Nu = 1, no disturbances
        (10, 1, 1, 1, 4, 4, True),  # Nu = N
        (30, 4, 2, 3, 10, 3, True),
    ],
)
def test_condensed_prediction_equals_direct_fir_simulation(M, ny, nu, nd, N, Nu, use_forecast):
    rng = np.random.default_rng(M * 100 + N * 10 + Nu + 7 * use_forecast)
    g, gamma = random_model(rng, M, ny, nu, nd, scale=1.0)
    cfg = MPCConfig(prediction_horizon=N, control_horizon=Nu, pf_min=0.6, pf_max=1.0)
    mpc = ImpulseResponseMPC(g, gamma, 2.0, cfg, v_ref=1.0, pf_ref=0.8)
    u0 = rng.normal(0, 0.1, nu)
    d0 = rng.normal(0, 1, nd)
    mpc.initialise(u0=u0, d0=d0)
    # closed loop on the exact FIR plant with a random unmeasured delta and random d: the MPC
    # chooses and records u; the test keeps its own record of what was applied.
    u_rec = {None: u0}
    d_rec = {None: d0}
    for k in range(M + 7):
        delta = rng.normal(0, 0.05, ny)
        d_rec[k] = rng.normal(0, 1, nd)
        y = fir_output(g, gamma, u_rec, d_rec, delta, k)
        if k == M + 6:
            break
        res = mpc.step(y, d_rec[k])
        u_rec[k] = np.array(res.u)
    k = M + 6
    # future: blocked random plan, forecast or held d, delta constant
    U = rng.normal(0, 0.2, (Nu, nu))
    forecast = rng.normal(0, 1, (N, nd)) if use_forecast else None
    u_fut = dict(u_rec)
    d_fut = dict(d_rec)
    for j in range(N):
        u_fut[k + j] = U[min(j, Nu - 1)]
        if j >= 1:
            d_fut[k + j] = forecast[j - 1] if use_forecast else d_rec[k]
    Y_direct = np.array([fir_output(g, gamma, u_fut, d_fut, delta, k + i) for i in range(1, N + 1)])
    Y = mpc.predict(U, y, d_rec[k], forecast)
    np.testing.assert_allclose(Y, Y_direct, rtol=0, atol=1e-12)
    # and the delta estimate of a step is the true delta (exact model)
    res = mpc.step(y, d_rec[k], forecast)
    np.testing.assert_allclose(res.delta_hat, delta, atol=1e-12)


def test_free_response_has_no_side_effects_and_step_records_applied_input():
    rng = np.random.default_rng(1)
    g, gamma = random_model(rng, 6, 2, 2, 1)
    mpc = ImpulseResponseMPC(g, gamma, 2.0, MPCConfig(prediction_horizon=4), pf_ref=0.9)
    y, d = rng.normal(0, 0.02, 2), rng.normal(0, 1, 1)
    hist = mpc.u_history
    mpc.free_response(y, d)
    np.testing.assert_array_equal(mpc.u_history, hist)
    res = mpc.step(y, d)
    np.testing.assert_array_equal(mpc.u_history[0], res.u)
    np.testing.assert_array_equal(mpc.u_history[1:], hist[:-1])
    np.testing.assert_array_equal(mpc.d_history[0], d)
    np.testing.assert_allclose(res.pf, mpc.pf_ref + res.u, atol=1e-15)
    assert res.k == 0 and mpc.k == 1
    with pytest.raises(ValueError):
        res.u[0] = 1.0  # read-only


@pytest.mark.parametrize(
    ("spec", "seed"),
    [
        ("paper", 0),  # M = 90, ny = 11, nu = 5, nd = 6, N = 10, Nu = 2
        ((12, 3, 2, 2, 5, 2), 1),
        ((8, 2, 3, 0, 8, 1), 2),  # N = M, no disturbances
        ((10, 1, 1, 1, 4, 4), 3),  # Nu = N
    ],
)
def test_incremental_free_response_equals_dense_reference(monkeypatch, spec, seed):
    """The DMC-style state gives the same F and delta_hat as the dense product with the full
    histories, over random steps with forecasts, reference changes, re-initialisations and
    fallbacks (forced and genuine)."""
    rng = np.random.default_rng(seed)
    if spec == "paper":
        model = random_fir_model(seed)
        g, gamma, cfg = model.g, model.gamma, MPCConfig(eps_max_pu=0.05)
    else:
        M, ny, nu, nd, N, Nu = spec
        g, gamma = random_model(rng, M, ny, nu, nd, scale=1.0)
        cfg = MPCConfig(prediction_horizon=N, control_horizon=Nu, eps_max_pu=0.05)
    mpc = ImpulseResponseMPC(g, gamma, 2.0, cfg, v_ref=1.0, pf_ref=0.8)
    ny, nu, nd, N = mpc.ny, mpc.nu, mpc.nd, mpc.N
    real_solve = mpc._solver.solve
    counts = dict.fromkeys(("forecast", "refs", "init", "forced", "fallback"), 0)
    for _ in range(300):
        event = rng.random()
        if event < 0.05:
            mpc.set_references(
                pf_ref=rng.uniform(0.65, 0.95, nu), v_ref=rng.uniform(0.98, 1.04, ny)
            )
            counts["refs"] += 1
        elif event < 0.08:
            mpc.initialise(u0=rng.uniform(-0.2, 0.1, nu), d0=rng.normal(0, 1, nd))
            counts["init"] += 1
        y = rng.normal(0, 0.05, ny) + rng.choice([-0.3, 0.0, 0.0, 0.0, 0.3])
        d = rng.normal(0, 1, nd)
        fc = rng.normal(0, 1, (N, nd)) if nd and rng.random() < 0.3 else None
        counts["forecast"] += fc is not None
        F_ref, delta_ref = mpc._free_response_dense(y, d, fc)
        np.testing.assert_allclose(mpc.free_response(y, d, fc), F_ref, rtol=0, atol=1e-12)
        forced = rng.random() < 0.1
        if forced:
            monkeypatch.setattr(mpc._solver, "solve", lambda: _failed())
            counts["forced"] += 1
        res = mpc.step(y, d, fc)
        if forced:
            monkeypatch.setattr(mpc._solver, "solve", real_solve)
        counts["fallback"] += res.fallback
        np.testing.assert_allclose(res.delta_hat, delta_ref, rtol=0, atol=1e-12)
        F_step = res.y_pred - (mpc.Psi @ res.U.ravel()).reshape(N, ny)
        np.testing.assert_allclose(F_step, F_ref, rtol=0, atol=1e-12)
        # the QP the solver got is built on the same F
        qp = mpc.qp_problem()
        np.testing.assert_allclose(
            qp.blower[mpc.Nu * nu + 2 :][: N * ny],
            np.tile(mpc.y_bounds[0], N) - F_ref.ravel(),
            rtol=0,
            atol=1e-12,
        )
    # every kind of event happened (no forecasts without disturbances), and genuine fallbacks
    # (a small eps_max makes the far-off states infeasible) besides the forced ones
    assert all(v > 0 for e, v in counts.items() if nd or e != "forecast"), counts
    assert counts["fallback"] > counts["forced"], counts


def test_step_results_do_not_alias_internal_buffers():
    rng = np.random.default_rng(4)
    mpc = ImpulseResponseMPC.from_model(random_fir_model(6), v_ref=1.02, pf_ref=0.9)
    r1 = mpc.step(rng.normal(0, 0.05, 11) + 0.07, rng.normal(0, 1, 6))
    fields = ("u", "pf", "U", "y_pred", "delta_hat")
    saved = {f: getattr(r1, f).copy() for f in fields}
    x1 = mpc.last_qp_result.x.copy()
    qp1 = mpc.last_qp_result
    for _ in range(5):
        mpc.step(rng.normal(0, 0.05, 11) - 0.07, rng.normal(0, 1, 6))
    mpc.set_references(pf_ref=0.85)
    for f in fields:
        arr = getattr(r1, f)
        np.testing.assert_array_equal(arr, saved[f])
        assert not arr.flags.writeable
    np.testing.assert_array_equal(qp1.x, x1)


# ------------------------------------------------------------- QP: quadprog agreement and KKT


def _states(n_states):
    """Random MPC states: paper-sized realistic models and small random ones, varied configs."""
    rng = np.random.default_rng(2024)
    out = []
    specs = []
    for m in range(3):
        model = random_fir_model(m)
        cfg = MPCConfig() if m != 2 else MPCConfig(q=tuple(rng.uniform(1, 20, 11)), r=0.5)
        specs.append((model.g, model.gamma, cfg, 11, 5))
    for m in range(3):
        g, gamma = random_model(rng, 15, 3, 2, 2, scale=0.2)
        cfg = MPCConfig(
            prediction_horizon=6,
            control_horizon=2,
            r=(0.1, 1.0),
            pf_min=(0.6, 0.8),
            pf_max=(1.0, 0.95),
            lam=[0.0, 10.0, DEFAULT_LAM][m],
            v_min_pu=(0.9, 0.92, 0.95),
        )
        specs.append((g, gamma, cfg, 3, 2))
    per = n_states // len(specs) + 1
    for g, gamma, cfg, ny, nu in specs:
        pf_lo = np.broadcast_to(np.asarray(cfg.pf_min), (nu,))
        pf_hi = np.broadcast_to(np.asarray(cfg.pf_max), (nu,))
        for _ in range(per):
            pf_ref = rng.uniform(pf_lo, pf_hi)
            v_ref = rng.uniform(0.98, 1.05, ny)
            mpc = ImpulseResponseMPC(g, gamma, 2.0, cfg, v_ref=v_ref, pf_ref=pf_ref)
            u0 = rng.uniform(pf_lo, pf_hi) - pf_ref
            d0 = rng.normal(0, 1, gamma.shape[2])
            mpc.initialise(u0=u0, d0=d0)
            if rng.random() < 1 / 3:
                # gentle: near the reference, steady state, small disturbance change
                y = rng.normal(0, 0.002, ny)
                d = d0 + rng.normal(0, 0.05, gamma.shape[2])
            else:
                diversify(mpc, rng, int(rng.integers(0, 4)))
                # measurements from "well inside" to "far outside" the band
                y = rng.normal(0, 0.04, ny) + rng.choice([-0.1, -0.05, 0.0, 0.05, 0.1])
                d = rng.normal(0, 1, gamma.shape[2])
            out.append((mpc, y, d))
    return out[:n_states]


def test_mpc_matches_quadprog_and_satisfies_kkt_on_random_states():
    n_active_u = n_active_eps = n_interior = 0
    states = _states(240)
    assert len(states) >= 200
    for mpc, y, d in states:
        H, f, C, lb, ub, _, _ = paper_qp(mpc, y, d)
        x_ref, _ = quadprog_solve(H, f, C, lb, ub)
        res = mpc.step(y, d)
        assert not res.fallback, res.fallback_reason
        x = np.concatenate([res.U.ravel(), [res.eps1, res.eps2]])
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-6)
        # KKT of the QP that DAQP solved, with DAQP's multipliers
        prob = mpc.qp_problem()
        qpres = mpc.last_qp_result
        stat, primal, dual, comp = kkt_residuals(prob, qpres.x, qpres.lam)
        scale = 1.0 + np.abs(prob.f).max()
        assert stat <= 1e-8 * scale
        assert primal <= 1e-8
        assert dual == 0.0
        assert comp <= 1e-8 * scale
        # the QP DAQP solved is the paper's QP (same optimum as the independent construction)
        np.testing.assert_allclose(prob.H, H, rtol=1e-10, atol=1e-10 * np.abs(H).max())
        # input bounds hold exactly
        lo, hi = mpc.u_bounds
        assert np.all(res.U >= lo) and np.all(res.U <= hi)
        pf_min = np.broadcast_to(np.asarray(mpc.config.pf_min), (mpc.nu,))
        pf_max = np.broadcast_to(np.asarray(mpc.config.pf_max), (mpc.nu,))
        assert np.all(res.pf >= pf_min) and np.all(res.pf <= pf_max)
        u_act = np.any(np.isclose(res.U, lo, atol=1e-9) | np.isclose(res.U, hi, atol=1e-9))
        n_active_u += bool(u_act)
        n_active_eps += bool(res.eps1 > 1e-6 or res.eps2 > 1e-6)
        n_interior += bool(not u_act and res.eps1 == 0 and res.eps2 == 0)
    # the sample covers the interesting cases
    assert n_active_u >= 20
    assert n_active_eps >= 20
    assert n_interior >= 20


# ------------------------------------------------------------------------------------ slacks


def test_slacks_exactly_zero_when_unconstrained_output_optimum_is_feasible():
    """If the optimum without output constraints already meets them, eps = 0 for any lam."""
    rng = np.random.default_rng(5)
    model = random_fir_model(11)
    n_checked = 0
    for lam in (0.0, DEFAULT_LAM):
        cfg = MPCConfig(lam=lam)
        for _ in range(40):
            mpc = ImpulseResponseMPC.from_model(
                model, cfg, v_ref=rng.uniform(1.0, 1.04, 11), pf_ref=rng.uniform(0.7, 0.95, 5)
            )
            mpc.initialise(u0=rng.uniform(-0.05, 0.05, 5), d0=rng.normal(0, 1, 6))
            y = rng.normal(0, 0.03, 11)
            d = rng.normal(0, 1, 6)
            H, f, _, lb, ub, Psi, F = paper_qp(mpc, y, d)
            nU = 10
            # unconstrained-output problem: U bounds only, eps = 0
            xu, _ = quadprog_solve(H[:nU, :nU], f[:nU], np.eye(nU), lb[:nU], ub[:nU])
            Y = Psi @ xu + F
            ylo, yhi = mpc.y_bounds
            if not (np.all(Y >= np.tile(ylo, 10)) and np.all(Y <= np.tile(yhi, 10))):
                continue
            res = mpc.step(y, d)
            assert res.eps1 <= 1e-9 and res.eps2 <= 1e-9
            n_checked += 1
    assert n_checked >= 30


def test_exact_penalty_zero_slack_iff_lam_exceeds_hard_multipliers():
    """Hard problem feasible: eps = 0 when lam > sum of the hard multipliers; eps > 0 with lam = 0
    when an output bound is active with a positive multiplier (the paper's quadratic mode)."""
    rng = np.random.default_rng(9)
    model = random_fir_model(3)
    n_active = n_zero = 0
    for _ in range(150):
        v_ref = rng.uniform(1.0, 1.06, 11)
        pf_ref = rng.uniform(0.75, 0.95, 5)
        u0 = rng.uniform(-0.1, 0.1, 5)
        d0 = rng.normal(0, 1, 6)
        y = rng.normal(0, 0.03, 11) + rng.choice([-0.05, 0.05])
        d = rng.normal(0, 1, 6)

        def make(lam, v_ref=v_ref, pf_ref=pf_ref, u0=u0, d0=d0):
            m = ImpulseResponseMPC.from_model(model, MPCConfig(lam=lam), v_ref=v_ref, pf_ref=pf_ref)
            m.initialise(u0=u0, d0=d0)
            return m

        probe = make(0.0)
        H, f, C, lb, ub, _, _ = paper_qp(probe, y, d)
        hard = hard_qp_multipliers(H, f, C, lb, ub, 10, 110)
        if hard is None:
            continue
        _, nu_lo, nu_hi = hard
        big = make(2.0 * max(nu_lo, nu_hi) + 1.0).step(y, d)
        assert big.eps1 <= 1e-9 and big.eps2 <= 1e-9
        n_zero += 1
        paper = probe.step(y, d)
        if nu_hi > 1e-3:
            assert paper.eps2 > 1e-7
            n_active += 1
        if nu_lo > 1e-3:
            assert paper.eps1 > 1e-7
            n_active += 1
        if max(nu_lo, nu_hi) < 1e-9:
            assert paper.eps1 <= 1e-9 and paper.eps2 <= 1e-9
    assert n_zero >= 30 and n_active >= 10


def test_slack_positive_when_bound_provably_cannot_be_met():
    """Steady state at the lowest power factor and still too high: eps2 >= the analytic bound."""
    model = random_fir_model(4)
    pf_ref = np.full(5, 0.8)
    mpc = ImpulseResponseMPC.from_model(model, v_ref=1.0, pf_ref=pf_ref)
    u_lo, u_hi = mpc.u_bounds
    mpc.initialise(u0=u_lo, d0=np.zeros(6))  # already absorbing as much as allowed
    y = np.full(11, 0.16)  # V = 1.16 p.u. everywhere, above v_max = 1.1
    F = mpc.free_response(y, np.zeros(6)).ravel()
    Psi = mpc.Psi
    # lowest reachable value of every predicted output over the input box
    lowest = F + np.minimum(Psi * np.tile(u_lo, 2), Psi * np.tile(u_hi, 2)).sum(axis=1)
    bound = float(np.max(lowest - np.tile(mpc.y_bounds[1], 10)))
    assert bound > 0.05
    res = mpc.step(y, np.zeros(6))
    assert not res.fallback
    assert res.eps2 >= bound - 1e-9
    assert res.eps1 == 0.0
    assert res.delta_eps > 0
    np.testing.assert_allclose(res.u, u_lo, atol=1e-9)  # everything absorbs at the limit


# ---------------------------------------------------------------------------------- fallback


def _failed(status="infeasible", exitflag=-1):
    return QPResult(
        x=None,
        status=status,
        exitflag=exitflag,
        iterations=3,
        solve_time_s=1e-6,
        primal_residual=float("inf"),
        objective=float("nan"),
    )


def test_fallback_applies_shifted_previous_plan_and_counts(monkeypatch):
    rng = np.random.default_rng(3)
    model = random_fir_model(0)
    mpc = ImpulseResponseMPC.from_model(model, v_ref=1.02, pf_ref=0.85)
    y, d = rng.normal(0, 0.05, 11) + 0.06, rng.normal(0, 1, 6)
    first = mpc.step(y, d)
    assert not first.fallback
    assert not np.allclose(first.U[0], first.U[1])  # a plan with two distinct moves
    monkeypatch.setattr(mpc._solver, "solve", lambda: _failed())
    fb = mpc.step(y, d)
    assert fb.fallback and "infeasible" in fb.fallback_reason
    assert mpc.n_fallbacks == 1
    np.testing.assert_allclose(fb.u, first.U[1])  # the previous plan's next move
    np.testing.assert_allclose(fb.U, np.vstack([first.U[1], first.U[1]]))
    np.testing.assert_array_equal(mpc.u_history[0], fb.u)  # the model sees what was applied
    # the reported slacks are the output-band violation predicted for the applied plan
    mpc2 = ImpulseResponseMPC.from_model(model, v_ref=1.02, pf_ref=0.85)
    mpc2.step(y, d)
    Y = mpc2.predict(fb.U, y, d)
    lo, hi = mpc2.y_bounds
    assert fb.eps2 == pytest.approx(max(0.0, float(np.max(Y - hi))), abs=1e-12)
    assert fb.eps1 == pytest.approx(max(0.0, float(np.max(lo - Y))), abs=1e-12)
    fb2 = mpc.step(y, d)  # consecutive fallback: keep holding the last move
    np.testing.assert_allclose(fb2.u, first.U[1])
    assert mpc.n_fallbacks == 2
    monkeypatch.undo()
    ok = mpc.step(y, d)
    assert not ok.fallback and mpc.n_fallbacks == 2


def test_fallback_on_inaccurate_solution(monkeypatch):
    model = random_fir_model(1)
    mpc = ImpulseResponseMPC.from_model(model, pf_ref=0.9)
    bad = QPResult(
        x=np.full(12, 5.0),
        status="optimal",
        exitflag=1,
        iterations=1,
        solve_time_s=1e-6,
        primal_residual=4.0,
        objective=0.0,
    )
    monkeypatch.setattr(mpc._solver, "solve", lambda: bad)
    res = mpc.step(np.zeros(11), np.zeros(6))
    assert res.fallback and "violates" in res.fallback_reason
    lo, hi = mpc.u_bounds
    assert np.all(res.u >= lo) and np.all(res.u <= hi)


def test_genuinely_infeasible_qp_falls_back_without_raising():
    model = random_fir_model(2)
    mpc = ImpulseResponseMPC.from_model(model, MPCConfig(eps_max_pu=1e-3), pf_ref=0.9)
    res = mpc.step(np.full(11, 0.3), np.zeros(6))  # needs far more than 1e-3 p.u. relaxation
    assert res.fallback
    assert res.exitflag < 0 and res.status == "infeasible"
    assert mpc.n_fallbacks == 1
    assert res.eps2 > 0.1  # the OLTC logic still sees the violation
    np.testing.assert_array_equal(res.u, np.zeros(5))  # initial plan: hold the initial state
    # the workspace recovers: the next, feasible step equals a fresh controller's (same history)
    y_ok = np.full(11, 0.05)
    nxt = mpc.step(y_ok, np.zeros(6))
    fresh = ImpulseResponseMPC.from_model(model, MPCConfig(eps_max_pu=1e-3), pf_ref=0.9)
    ref = fresh.step(y_ok, np.zeros(6))
    assert not nxt.fallback and nxt.status == "optimal"
    np.testing.assert_allclose(nxt.U, ref.U, atol=1e-9)


# ------------------------------------------------------------------- measurements / references


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_measurements_raise_clear_error(bad):
    model = random_fir_model(0)
    mpc = ImpulseResponseMPC.from_model(model, pf_ref=0.9)
    y = np.zeros(11)
    y[4] = bad
    with pytest.raises(ValueError, match=r"y_meas.*\[4\]"):
        mpc.step(y, np.zeros(6))
    d = np.zeros(6)
    d[0] = bad
    with pytest.raises(ValueError, match="d_meas"):
        mpc.step(np.zeros(11), d)
    assert mpc.k == 0  # nothing was recorded
    with pytest.raises(ValueError, match="shape"):
        mpc.step(np.zeros(10), np.zeros(6))


def test_set_references_keeps_absolute_prediction_and_moves_bounds():
    rng = np.random.default_rng(12)
    model = random_fir_model(5)
    mpc = ImpulseResponseMPC.from_model(model, v_ref=1.0, pf_ref=0.9)
    diversify(mpc, rng, 5)
    y, d = rng.normal(0, 0.03, 11), rng.normal(0, 1, 6)
    pf_plan = rng.uniform(0.7, 1.0, (2, 5))  # absolute power factors
    Y_before = mpc.predict(pf_plan - 0.9, y, d)
    new_pf = rng.uniform(0.65, 0.95, 5)
    mpc.set_references(pf_ref=new_pf)
    Y_after = mpc.predict(pf_plan - new_pf, y, d)
    np.testing.assert_allclose(Y_after, Y_before, atol=1e-12)
    lo, hi = mpc.u_bounds
    np.testing.assert_allclose(lo, 0.6 - new_pf)
    np.testing.assert_allclose(hi, 1.0 - new_pf)
    mpc.set_references(v_ref=np.full(11, 1.05))
    ylo, yhi = mpc.y_bounds
    np.testing.assert_allclose(ylo, 0.9 - 1.05)
    np.testing.assert_allclose(yhi, 1.1 - 1.05)
    res = mpc.step(y, d)
    assert not res.fallback
    assert np.all(res.pf >= 0.6) and np.all(res.pf <= 1.0)
    with pytest.raises(ValueError, match="pf_ref"):
        mpc.set_references(pf_ref=0.5)


def _closed_loop_violation(lam, n_steps):
    """Exact FIR plant, N18 started 0.02 p.u. above v_max; violation (p.u.) per sample."""
    model = random_fir_model(7)
    mpc = ImpulseResponseMPC.from_model(model, MPCConfig(lam=lam), v_ref=1.03, pf_ref=0.95)
    M = model.g.shape[0]
    u_hist = np.zeros((M, 5))
    delta = np.zeros(11)
    delta[4] = 0.09  # V(N18) = 1.12 p.u. at the start
    ylo, yhi = mpc.y_bounds
    viol, results = [], []
    for _ in range(n_steps):
        y = np.einsum("mij,mj->i", model.g, u_hist) + delta
        viol.append(max(0.0, float(np.max(y - yhi)), float(np.max(ylo - y))))
        res = mpc.step(y, np.zeros(6))
        results.append(res)
        u_hist[1:] = u_hist[:-1]
        u_hist[0] = res.u
    return np.array(viol), results, mpc


def test_closed_loop_on_exact_model_brings_voltages_into_the_band():
    """The paper's Experiment-1 start in miniature: one node above v_max, bound reachable."""
    viol, results, mpc = _closed_loop_violation(DEFAULT_LAM, 40)
    assert viol[0] == pytest.approx(0.02)
    assert np.all(viol[10:] <= 1e-6)
    assert all(r.eps1 <= 1e-9 and r.eps2 <= 1e-9 for r in results[10:])
    assert mpc.n_fallbacks == 0


@pytest.mark.parametrize("lam", [0.0, 100.0])
def test_small_lam_lets_the_horizon_wide_slack_sustain_a_violation(lam):
    """Why DEFAULT_LAM is 1000: with a small linear weight the same case stays outside the band
    (a self-sustaining slack), although the bound is reachable (the default clears it)."""
    viol, results, _ = _closed_loop_violation(lam, 80)
    assert viol[-1] > 5e-3
    assert results[-1].eps2 > 5e-3
    assert np.all(results[-1].pf > 0.6 + 1e-3)  # no input is saturated: more was possible


# ------------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("prediction_horizon", 0),
        ("prediction_horizon", 2.5),
        ("control_horizon", 0),
        ("control_horizon", 11),
        ("q", 0.0),
        ("q", (1.0, -1.0)),
        ("r", -0.1),
        ("mu1", 0.0),
        ("mu2", -5.0),
        ("lam", -1.0),
        ("lam", float("nan")),
        ("v_min_pu", 1.2),
        ("v_max_pu", 0.8),
        ("pf_min", 0.0),
        ("pf_max", 1.2),
        ("pf_min", (0.6, 1.0, 0.95)),
        ("eps_max_pu", 0.0),
        ("eps_max_pu", float("inf")),
        ("primal_tol", 0.0),
        ("qp_iter_limit", 0),
        ("max_primal_residual", -1.0),
        ("nonfinite_measurements", "ignore"),
    ],
)
def test_bad_config_raises_value_error_naming_the_field(field, value):
    kwargs = {field: value}
    if field == "pf_min" and isinstance(value, tuple):
        kwargs["pf_max"] = (1.0, 0.9, 1.0)  # pf_min 1.0 > pf_max 0.9 in the second entry
    with pytest.raises(ValueError, match=field):
        MPCConfig(**kwargs)


def test_config_is_frozen_and_normalises_sequences():
    cfg = MPCConfig(q=[1, 2, 3], pf_min=np.array([0.6, 0.7]))
    assert cfg.q == (1.0, 2.0, 3.0) and cfg.pf_min == (0.6, 0.7)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.lam = 3.0  # type: ignore[misc]
    assert MPCConfig().lam == DEFAULT_LAM > 0


def test_constructor_validation_names_the_problem():
    rng = np.random.default_rng(0)
    g, gamma = random_model(rng, 5, 2, 2, 1)
    with pytest.raises(ValueError, match="prediction_horizon"):
        ImpulseResponseMPC(g, gamma, 2.0, MPCConfig(prediction_horizon=6))
    with pytest.raises(ValueError, match="q"):
        ImpulseResponseMPC(g, gamma, 2.0, MPCConfig(prediction_horizon=5, q=(1.0, 2.0, 3.0)))
    with pytest.raises(ValueError, match="gamma"):
        ImpulseResponseMPC(g, gamma[:, :1], 2.0, MPCConfig(prediction_horizon=5))
    with pytest.raises(ValueError, match="sampling_time_s"):
        ImpulseResponseMPC(g, gamma, 0.0, MPCConfig(prediction_horizon=5))
    with pytest.raises(ValueError, match="pf_ref"):
        ImpulseResponseMPC(g, gamma, 2.0, MPCConfig(prediction_horizon=5), pf_ref=0.3)
    with pytest.raises(ValueError, match="v_ref"):
        ImpulseResponseMPC(g, gamma, 2.0, MPCConfig(prediction_horizon=5), v_ref=np.nan)


def test_from_model_is_duck_typed():
    rng = np.random.default_rng(0)
    g, gamma = random_model(rng, 12, 2, 1, 2)
    obj = SimpleNamespace(g=g, gamma=gamma, sampling_time_s=2.0)
    mpc = ImpulseResponseMPC.from_model(obj, MPCConfig(prediction_horizon=4), pf_ref=0.9)
    assert (mpc.M, mpc.ny, mpc.nu, mpc.nd, mpc.sampling_time_s) == (12, 2, 1, 2, 2.0)
    no_dist = ImpulseResponseMPC.from_model(
        SimpleNamespace(g=g), MPCConfig(prediction_horizon=4), sampling_time_s=1.0
    )
    assert no_dist.nd == 0
    assert not no_dist.step(np.zeros(2)).fallback
    with pytest.raises(ValueError, match="sampling_time_s"):
        ImpulseResponseMPC.from_model(SimpleNamespace(g=g), MPCConfig(prediction_horizon=4))


@settings(
    max_examples=40, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    seed=st.integers(0, 2**31 - 1),
    y_level=st.floats(-0.5, 0.5),
    pf_ref=st.floats(0.6, 1.0),
)
def test_input_bounds_always_hold(seed, y_level, pf_ref):
    rng = np.random.default_rng(seed)
    g, gamma = random_model(rng, 10, 3, 2, 1, scale=0.3)
    mpc = ImpulseResponseMPC(g, gamma, 2.0, MPCConfig(prediction_horizon=5), pf_ref=pf_ref)
    for _ in range(3):
        res = mpc.step(rng.normal(y_level, 0.1, 3), rng.normal(0, 2, 1))
        assert np.all(res.pf >= 0.6) and np.all(res.pf <= 1.0)
        lo, hi = mpc.u_bounds
        assert np.all(res.U >= lo) and np.all(res.U <= hi)
        assert res.eps1 >= 0.0 and res.eps2 >= 0.0


# ------------------------------------------------------------------------------ benchmark smoke


def test_bench_control_runs_and_skips_cvxpy_cleanly(monkeypatch):
    import mvmpc.bench.control as bench

    monkeypatch.setattr(bench, "_cvxpy_importable", lambda: False)
    r = bench.bench_control(n_steps=15, seed=1)
    assert r["cvxpy_available"] is False and r["ratio_median"] is None
    assert r["n_fallbacks"] == 0 and r["step_median_s"] > 0 and r["step_p95_s"] > 0
    assert r["sizes"] == {"ny": 11, "nu": 5, "nd": 6, "M": 90, "N": 10, "Nu": 2}


def test_bench_control_cvxpy_cross_check_agrees():
    cp = pytest.importorskip("cvxpy")
    if "CLARABEL" not in cp.installed_solvers():
        pytest.skip("CLARABEL not installed")
    from mvmpc.bench.control import bench_control

    r = bench_control(n_steps=12, seed=2, cvxpy_solver="CLARABEL")
    assert r["cvxpy_available"] and r["cvxpy_solver"] == "CLARABEL"
    assert r["cvxpy_max_abs_dx"] < 1e-4  # interior-point accuracy; a wrong QP is off by >> 1e-3


def test_slack_penalty_study_smoke():
    from mvmpc.bench.control import slack_penalty_study

    r = slack_penalty_study((0.0, 1000.0), n_models=1, n_states=4, n_loops=1, loop_steps=5)
    assert set(r["states"]) == {0.0, 1000.0} and set(r["closed_loop"]) == {0.0, 1000.0}
