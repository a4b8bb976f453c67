"""Tests of the QP layer (mvmpc.control.qp): DAQP wrapper against quadprog and KKT conditions."""

from __future__ import annotations

import numpy as np
import pytest
import quadprog

from mvmpc.control.qp import DAQP_EXIT_STATUS, DAQPSolver, QPResult, primal_residual


def random_qp(rng, n=6, m=15, n_simple=None):
    """A strictly convex random QP with a known feasible point 0 (bounds straddle 0)."""
    n_simple = n if n_simple is None else n_simple
    L = rng.normal(size=(n, n))
    H = L @ L.T + 0.1 * np.eye(n)
    f = rng.normal(size=n) * 3
    A = rng.normal(size=(m, n))
    lo = np.concatenate([-rng.uniform(0.1, 1, n_simple), -rng.uniform(0.1, 1, m)])
    hi = np.concatenate([rng.uniform(0.1, 1, n_simple), rng.uniform(0.1, 1, m)])
    # some one-sided rows
    lo[n_simple : n_simple + m // 3] = -np.inf
    hi[n_simple + m // 3 : n_simple + 2 * (m // 3)] = np.inf
    return H, f, A, lo, hi, n_simple


def quadprog_reference(H, f, A, lo, hi, n_simple):
    n = H.shape[0]
    C = np.vstack([np.eye(n_simple, n), A])
    rows, rhs = [], []
    for i in range(C.shape[0]):
        if np.isfinite(lo[i]):
            rows.append(C[i])
            rhs.append(lo[i])
        if np.isfinite(hi[i]):
            rows.append(-C[i])
            rhs.append(-hi[i])
    return quadprog.solve_qp(H, -f, np.array(rows).T, np.array(rhs), 0)[0]


@pytest.mark.parametrize("seed", range(40))
def test_daqp_solver_matches_quadprog_and_kkt(seed):
    rng = np.random.default_rng(seed)
    H, f, A, lo, hi, ms = random_qp(rng, n_simple=[6, 3, 0][seed % 3])
    solver = DAQPSolver(H, f, A, lo, hi)
    res = solver.solve()
    assert res.found and res.status == "optimal" and res.exitflag == 1
    x_ref = quadprog_reference(H, f, A, lo, hi, ms)
    np.testing.assert_allclose(res.x, x_ref, atol=1e-7)
    # KKT with DAQP's multipliers: H x + f + C' lam = 0, sign <-> active side, complementarity
    C = solver.problem.C
    cx = C @ res.x
    lam = res.lam
    np.testing.assert_allclose(H @ res.x + f + C.T @ lam, 0.0, atol=1e-9)
    assert res.primal_residual <= 1e-9
    up = lam > 1e-12
    dn = lam < -1e-12
    np.testing.assert_allclose(cx[up], hi[up], atol=1e-8)
    np.testing.assert_allclose(cx[dn], lo[dn], atol=1e-8)
    assert res.objective == pytest.approx(0.5 * res.x @ H @ res.x + f @ res.x, rel=1e-12)
    assert res.iterations >= 0 and res.solve_time_s >= 0


def test_update_changes_only_vectors_and_agrees_with_fresh_solve():
    rng = np.random.default_rng(1)
    H, f, A, lo, hi, ms = random_qp(rng, n=5, m=12)
    solver = DAQPSolver(H, f, A, lo, hi)
    solver.solve()
    for _ in range(20):
        f2 = rng.normal(size=5) * 3
        lo2 = lo * rng.uniform(0.5, 1.5, lo.size)
        hi2 = hi * rng.uniform(0.5, 1.5, hi.size)
        solver.update(f=f2, blower=lo2, bupper=hi2)
        res = solver.solve()
        assert res.found
        np.testing.assert_allclose(res.x, quadprog_reference(H, f2, A, lo2, hi2, ms), atol=1e-7)
        fresh = DAQPSolver(H, f2, A, lo2, hi2).solve()
        np.testing.assert_allclose(res.x, fresh.x, atol=1e-9)


def test_a_new_constraint_matrix_agrees_with_quadprog_and_keeps_the_vectors():
    rng = np.random.default_rng(7)
    H, f, A, lo, hi, ms = random_qp(rng, n=5, m=12, n_simple=3)
    solver = DAQPSolver(H, f, A, lo, hi)
    solver.solve()
    for _ in range(10):
        A2 = A + 0.2 * rng.normal(size=A.shape)
        solver.set_constraint_matrix(A2)
        res = solver.solve()
        assert res.found
        np.testing.assert_allclose(res.x, quadprog_reference(H, f, A2, lo, hi, ms), atol=1e-7)
        assert res.primal_residual <= 1e-9  # against the new rows
        np.testing.assert_array_equal(solver.problem.A, A2)
    with pytest.raises(ValueError, match="shape"):
        solver.set_constraint_matrix(A[:-1])
    with pytest.raises(ValueError, match="finite"):
        solver.set_constraint_matrix(np.full_like(A, np.nan))


def test_primal_tolerance_is_tight():
    rng = np.random.default_rng(0)
    H, f, A, lo, hi, _ = random_qp(rng)
    solver = DAQPSolver(H, f, A, lo, hi)
    assert solver._model.settings["primal_tol"] == pytest.approx(1e-9)
    assert DAQPSolver(H, f, A, lo, hi, primal_tol=1e-7)._model.settings[
        "primal_tol"
    ] == pytest.approx(1e-7)


def test_infeasible_problem_is_reported_not_raised():
    H = np.eye(2)
    f = np.zeros(2)
    A = np.array([[1.0, 1.0], [1.0, 1.0]])
    lo = np.array([-1.0, -1.0, 1.5, -np.inf])
    hi = np.array([1.0, 1.0, np.inf, 0.5])  # x1 + x2 >= 1.5 and <= 0.5
    res = DAQPSolver(H, f, A, lo, hi).solve()
    assert not res.found
    assert res.status == "infeasible" and res.exitflag == -1
    assert res.x is None and res.primal_residual == float("inf")


def test_crossed_bounds_update_fails_the_next_solve():
    """DAQP rejects the update; without the check the *old* problem would be solved silently."""
    rng = np.random.default_rng(2)
    H, f, A, lo, hi, _ = random_qp(rng, n=3, m=4)
    solver = DAQPSolver(H, f, A, lo, hi)
    assert solver.solve().found
    bad_hi = hi.copy()
    bad_hi[0] = lo[0] - 1.0
    solver.update(bupper=bad_hi)
    res = solver.solve()
    assert not res.found and res.status == "update_failed" and res.exitflag < 0
    solver.update(bupper=hi)
    assert solver.solve().found


def test_nonfinite_vector_fails_the_next_solve():
    rng = np.random.default_rng(3)
    H, f, A, lo, hi, _ = random_qp(rng, n=3, m=4)
    solver = DAQPSolver(H, f, A, lo, hi)
    f_bad = f.copy()
    f_bad[1] = np.nan
    solver.update(f=f_bad)
    res = solver.solve()
    assert not res.found and res.status == "nonfinite_data"
    lo_bad = lo.copy()
    lo_bad[4] = np.nan
    solver.update(f=f, blower=lo_bad)
    assert solver.solve().status == "nonfinite_data"


def test_constructor_validation():
    H = np.eye(2)
    with pytest.raises(ValueError, match="symmetric"):
        DAQPSolver(np.array([[1.0, 0.5], [0.0, 1.0]]), np.zeros(2), np.ones((1, 2)), [0], [1])
    with pytest.raises(ValueError, match="A must have shape"):
        DAQPSolver(H, np.zeros(2), np.ones((1, 3)), [0], [1])
    with pytest.raises(ValueError, match="simple bounds"):
        DAQPSolver(H, np.zeros(2), np.ones((1, 2)), np.zeros(4), np.ones(4))
    with pytest.raises(ValueError, match="f must"):
        DAQPSolver(H, np.zeros(3), np.ones((1, 2)), [0], [1])


def test_primal_residual_and_result_flags():
    A = np.array([[1.0, 1.0]])
    lo = np.array([0.0, -np.inf, -1.0])
    hi = np.array([1.0, 2.0, 1.0])
    assert primal_residual(np.array([0.5, 0.2]), A, lo, hi, 2) == 0.0
    assert primal_residual(np.array([1.5, 0.2]), A, lo, hi, 2) == pytest.approx(0.7)
    assert primal_residual(np.array([-0.25, -0.9]), A, lo, hi, 2) == pytest.approx(0.25)
    r = QPResult(np.array([np.nan]), "optimal", 1, 1, 0.0, 0.0, 0.0)
    assert not r.found
    assert DAQP_EXIT_STATUS[1] == "optimal" and DAQP_EXIT_STATUS[-1] == "infeasible"


@pytest.mark.parametrize("n_simple", [6, 3, 0])
def test_in_place_vectors_and_fast_bookkeeping_match_the_reference(n_simple):
    """Writing into ``vectors`` + update() equals passing copies; the per-solve residual and
    objective equal :func:`primal_residual` and ``0.5 x'Hx + f'x``."""
    rng = np.random.default_rng(10 + n_simple)
    H, f, A, lo, hi, ms = random_qp(rng, n_simple=n_simple)
    copying = DAQPSolver(H, f, A, lo, hi)
    in_place = DAQPSolver(H, f, A, lo, hi)
    vf, vlo, vhi = in_place.vectors
    for _ in range(20):
        f2 = rng.normal(size=f.size) * 3
        lo2 = lo * rng.uniform(0.5, 1.5, lo.size)
        hi2 = hi * rng.uniform(0.5, 1.5, hi.size)
        copying.update(f=f2, blower=lo2, bupper=hi2)
        vf[:], vlo[:], vhi[:] = f2, lo2, hi2
        in_place.update(f=vf, blower=vlo, bupper=vhi)
        a, b = copying.solve(), in_place.solve()
        assert a.found and b.found
        np.testing.assert_array_equal(a.x, b.x)
        assert a.primal_residual == pytest.approx(
            primal_residual(a.x, A, lo2, hi2, ms), rel=1e-12, abs=1e-15
        )
        assert a.objective == pytest.approx(0.5 * a.x @ H @ a.x + f2 @ a.x, rel=1e-12)
        # arbitrary (mostly infeasible) points
        z = rng.normal(size=f.size) * 2
        assert copying._primal_residual(z) == pytest.approx(
            primal_residual(z, A, lo2, hi2, ms), rel=1e-12, abs=1e-15
        )
        assert copying._objective(z) == pytest.approx(0.5 * z @ H @ z + f2 @ z, rel=1e-12)
    np.testing.assert_array_equal(in_place.problem.bupper, copying.problem.bupper)
    # the result does not alias the solver's buffers or the previous result
    r1 = in_place.solve()
    x1 = r1.x.copy()
    vf[:] = rng.normal(size=f.size)
    in_place.update(f=vf)
    in_place.solve()
    np.testing.assert_array_equal(r1.x, x1)
    # NaN bounds: the residual is inf, as for primal_residual
    vlo[ms] = np.nan
    assert in_place._primal_residual(x1) == float("inf")
    assert primal_residual(x1, A, vlo, vhi, ms) == float("inf")


def test_finiteness_screening_is_exact():
    # the test itself: tests/control/test_finite.py; here what the solver makes of huge values
    H = np.eye(2)
    solver = DAQPSolver(H, np.zeros(2), np.ones((1, 2)), [-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])
    with np.errstate(over="ignore"):
        solver.update(f=np.array([1e300, 1e300]))  # huge but finite: sent to DAQP
        assert solver.solve().status != "nonfinite_data"
        assert QPResult(np.array([1e200, 1e200]), "optimal", 1, 1, 0.0, 0.0, 0.0).found
    # a bound DAQP cannot take (+inf below, -inf above) is refused before it reaches DAQP
    for lo, hi in (([np.inf, -1.0, -1.0], [np.inf, 1.0, 1.0]),
                   ([-1.0, -1.0, -np.inf], [1.0, 1.0, -np.inf])):
        solver.update(f=np.zeros(2), blower=np.array(lo), bupper=np.array(hi))
        assert solver.solve().status == "nonfinite_data"
    solver.update(f=np.zeros(2), blower=-np.ones(3), bupper=np.ones(3))
    assert solver.solve().found


def coupled_qp(rng, n=12, k=5, m=14, n_simple=8):
    """A QP whose Hessian couples only its first ``k`` variables (as the voltage MPC's inputs),
    the others weighted alone, with simple bounds on the first ``n_simple``."""
    L = rng.normal(size=(k, k))
    H = np.diag(rng.uniform(0.5, 3.0, n))
    H[:k, :k] = L @ L.T + 0.1 * np.eye(k)
    f = rng.normal(size=n) * 3
    A = rng.normal(size=(m, n))
    lo = np.concatenate([-rng.uniform(0.1, 1, n_simple), -rng.uniform(0.1, 1, m)])
    hi = np.concatenate([rng.uniform(0.1, 1, n_simple), rng.uniform(0.1, 1, m)])
    lo[n_simple:n_simple + m // 3] = -np.inf
    return H, f, A, lo, hi, n_simple


@pytest.mark.parametrize("seed", range(12))
def test_whitened_solver_matches_quadprog_and_kkt_in_the_original_variables(seed):
    rng = np.random.default_rng(100 + seed)
    H, f, A, lo, hi, ms = coupled_qp(rng, n_simple=[8, 5, 12][seed % 3])
    solver = DAQPSolver(H, f, A, lo, hi, whiten=True)
    assert solver._k == 5  # the transform is in use
    res = solver.solve()
    assert res.found and res.status == "optimal"
    np.testing.assert_allclose(res.x, quadprog_reference(H, f, A, lo, hi, ms), atol=1e-7)
    # the multipliers in the original rows: H x + f + C' lam = 0, signs on the active side
    C = solver.problem.C
    np.testing.assert_allclose(H @ res.x + f + C.T @ res.lam, 0.0, atol=1e-9)
    cx = C @ res.x
    up, dn = res.lam > 1e-12, res.lam < -1e-12
    np.testing.assert_allclose(cx[up], hi[up], atol=1e-8)
    np.testing.assert_allclose(cx[dn], lo[dn], atol=1e-8)
    assert res.primal_residual <= 1e-9
    assert res.objective == pytest.approx(0.5 * res.x @ H @ res.x + f @ res.x, rel=1e-12)
    assert solver.solve(multipliers=False).lam is None


def test_whitened_solver_takes_new_vectors_and_a_new_matrix_like_a_fresh_one():
    rng = np.random.default_rng(7)
    H, f, A, lo, hi, ms = coupled_qp(rng)
    solver = DAQPSolver(H, f, A, lo, hi, whiten=True)
    solver.solve()
    f2, bl, bu = solver.vectors  # in place, in the original layout
    f2[:] = rng.normal(size=f.size)
    bl[:ms] -= 0.2
    solver.update()
    A2 = A + 0.3 * rng.normal(size=A.shape)
    solver.set_constraint_matrix(A2)
    res = solver.solve()
    ref = quadprog_reference(H, f2, A2, bl, bu, ms)
    np.testing.assert_allclose(res.x, ref, atol=1e-7)
    np.testing.assert_array_equal(solver.problem.A, A2)  # the caller's view stays the original


def test_whitening_is_refused_where_it_cannot_apply_and_skipped_where_it_is_not_needed():
    rng = np.random.default_rng(3)
    H, f, A, lo, hi, _ = coupled_qp(rng, n_simple=4)  # the block has 5 variables
    with pytest.raises(ValueError, match="simple bounds"):
        DAQPSolver(H, f, A, lo, hi, whiten=True)
    H, f, A, lo, hi, ms = coupled_qp(rng)
    bad = H.copy()
    bad[0, 0] = -1.0
    with pytest.raises(ValueError, match="positive definite"):
        DAQPSolver(bad, f, A, lo, hi, whiten=True)
    diag = np.diag(np.diag(H))
    solver = DAQPSolver(diag, f, A, lo, hi, whiten=True)
    assert solver._k == 0  # already diagonal: DAQP's own diagonal path
    np.testing.assert_allclose(solver.solve().x, quadprog_reference(diag, f, A, lo, hi, ms),
                               atol=1e-7)


def test_whitened_solver_reports_crossed_bounds_and_nonfinite_data_as_failed_solves():
    rng = np.random.default_rng(5)
    H, f, A, lo, hi, _ = coupled_qp(rng)
    solver = DAQPSolver(H, f, A, lo, hi, whiten=True)
    bl = lo.copy()
    bl[1] = hi[1] + 1.0  # a bound of the coupled block, a general row in DAQP's layout
    solver.update(blower=bl)
    res = solver.solve()
    assert not res.found and res.x is None and res.status == "update_failed"
    f_bad = f.copy()
    f_bad[0] = np.nan
    solver.update(f=f_bad, blower=lo)
    assert solver.solve().status == "nonfinite_data"
    solver.update(f=f)
    assert solver.solve().found
