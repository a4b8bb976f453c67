"""The compiled LU layer (mvmpc.network.sparse_lu) against SciPy's solvers: the factors of one
pattern computed once (PatternLU), the many-right-hand-side solve, and the refusals that send a
matrix back to threshold pivoting."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse
from scipy.sparse import linalg as spla

from mvmpc.network.sparse_lu import PatternLU, SparseLU, lu_solve_columns, lu_solve_into


def _pattern(rng, n=60, density=0.06):
    """A random structurally symmetric pattern with its diagonal (as an admittance-like
    Jacobian has), compressed-column."""
    a = sparse.random(n, n, density=density, random_state=np.random.RandomState(1), format="csr")
    a = (a + a.T + sparse.eye(n)).tocsc()
    a.sort_indices()
    return a.indptr, a.indices


def _values(rng, indptr, indices, n, dominance=1.0):
    col = np.repeat(np.arange(n), np.diff(indptr))
    data = rng.normal(size=indices.size)
    diag = indices == col
    data[diag] = dominance * (np.abs(data[diag]) + 3.0) * rng.choice([-1.0, 1.0], diag.sum())
    return sparse.csc_matrix((data, indices.copy(), indptr.copy()), shape=(n, n))


def test_pattern_factors_solve_like_scipy_for_many_matrices_of_one_pattern():
    rng = np.random.default_rng(0)
    n = 60
    indptr, indices = _pattern(rng, n)
    plan = PatternLU(indptr, indices, n)
    for _ in range(5):  # new values every time, one prepared structure
        a = _values(rng, indptr, indices, n)
        lu = plan.factor(a.data)
        assert lu is not None
        b = rng.normal(size=(n, 7))
        np.testing.assert_allclose(lu.solve(b), spla.spsolve(a, b), rtol=1e-11, atol=1e-12)


def test_equal_matrices_get_equal_factors_whatever_was_factorised_before():
    rng = np.random.default_rng(1)
    n = 40
    indptr, indices = _pattern(rng, n)
    plan = PatternLU(indptr, indices, n)
    a1, a2 = _values(rng, indptr, indices, n), _values(rng, indptr, indices, n)
    first = plan.factor(a1.data)
    plan.factor(a2.data)
    again = plan.factor(a1.data)
    for x, y in zip(first.arrays, again.arrays, strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_matrix_that_needs_pivoting_is_handed_back():
    # the pattern's pivot order takes the diagonal; a zero (or tiny) diagonal entry needs row
    # exchanges, which only threshold pivoting does
    a = sparse.csc_matrix(np.array([[1e-14, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 2.0]]))
    a.sort_indices()
    plan = PatternLU(a.indptr, a.indices, 3)
    assert plan.factor(a.data) is None
    lu = SparseLU.factor(a)  # the caller's fallback
    b = np.array([1.0, 2.0, 3.0])
    # the exact solution is (0, 1, 1): an absolute tolerance, since LAPACK's answer for the
    # zero entry is 0 or -2.2e-16 depending on the machine's BLAS kernels
    np.testing.assert_allclose(lu.solve(b), [0.0, 1.0, 1.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(lu.solve(b), np.linalg.solve(a.toarray(), b), rtol=0, atol=1e-12)
    bad = a.data.copy()
    bad[0] = np.nan
    assert plan.factor(bad) is None


def test_a_pattern_without_its_diagonal_is_refused():
    a = sparse.csc_matrix(np.array([[0.0, 1.0], [1.0, 1.0]]))
    a.eliminate_zeros()
    with pytest.raises(ValueError, match="diagonal"):
        PatternLU(a.indptr, a.indices, 2)


def test_the_many_column_solve_equals_the_one_column_solve():
    rng = np.random.default_rng(3)
    n = 50
    indptr, indices = _pattern(rng, n)
    a = _values(rng, indptr, indices, n)
    lu = SparseLU.factor(a)
    b = rng.normal(size=(n, 9))
    out = np.empty_like(b)
    lu_solve_columns(lu.arrays, b, np.empty_like(b), out)
    for k in range(b.shape[1]):
        col = np.empty(n)
        lu_solve_into(lu.arrays, np.ascontiguousarray(b[:, k]), np.empty(n), col)
        np.testing.assert_array_equal(out[:, k], col)
    np.testing.assert_allclose(out, spla.spsolve(a, b), rtol=1e-11, atol=1e-12)
