"""Sparse LU factors as plain arrays, and compiled triangular solves on them.

Both plants solve the network with a sparse LU of its admittance matrix at every evaluation of
their equations, inside compiled (numba) loops, and so does the network's own power flow
(:meth:`mvmpc.network.powerflow.FactorisedNetwork.solve`). SciPy's SuperLU factorises (with a
fill-reducing ordering; on radial and weakly meshed MV feeders the factors have about as many
entries as the matrix), and :class:`SparseLU` keeps only its factors as numpy arrays: they can be
handed to numba, copied with the plant (identification copies a plant per experiment; a SuperLU
object cannot be copied or pickled) and shared between processes.

SuperLU factorises ``Pr A Pc = L U`` (``L`` unit lower, ``U`` upper triangular); with its
``perm_r`` and ``perm_c`` the solution of ``A x = b`` is ``w[perm_r] = b``, ``w <- U^-1 L^-1 w``,
``x = w[perm_c]`` (checked against ``SuperLU.solve`` in ``tests/plant/test_sparse_network.py``).

:class:`PatternLU` factorises many matrices of one sparsity pattern (a power-flow Jacobian at
moving operating points) without SuperLU: the ordering, the pivot sequence (the diagonal, after a
symmetric minimum-degree ordering) and the fill of ``L`` and ``U`` are fixed once from the
pattern, and each matrix is then only a compiled numeric pass over that structure (the idea of
KLU's refactorisation). A pivot that is too small, or a solution whose backward error is not at
round-off level, makes it hand the matrix back (``None``): the caller factorises it with
threshold pivoting (:meth:`SparseLU.factor`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy import sparse
from scipy.sparse import linalg as spla

__all__ = ["PatternLU", "SparseLU", "lu_solve", "lu_solve_columns", "lu_solve_into"]


@dataclass(frozen=True)
class SparseLU:
    """The factors of one sparse matrix, as arrays (see the module docstring).

    Attributes
    ----------
    arrays : tuple
        ``(l_ptr, l_idx, l_val, u_ptr, u_idx, u_val, u_diag, perm_r, perm_c)``: the strictly
        lower part of ``L`` and the strictly upper part of ``U`` in compressed-column form, the
        diagonal of ``U`` and SuperLU's two permutations: what :func:`lu_solve` takes.
    n : int
        Order of the matrix.
    nnz : int
        Stored entries of ``L`` and ``U`` together (the cost of one solve).
    """

    arrays: tuple
    n: int
    nnz: int

    @classmethod
    def factor(cls, a: sparse.spmatrix) -> SparseLU:
        """Factorise the square sparse matrix ``a`` (real or complex).

        The ordering is minimum degree on ``A^T + A`` and pivots stay on the diagonal where they
        are large enough (``SymmetricMode``): admittance matrices are structurally symmetric and
        diagonally dominant, so the ordering's low fill survives.

        Parameters
        ----------
        a : scipy.sparse matrix
            Square, real or complex.

        Raises
        ------
        ValueError
            If ``a`` is not square or is singular.
        """
        a = sparse.csc_matrix(a)
        n = a.shape[0]
        if a.shape != (n, n):
            raise ValueError(f"SparseLU: matrix must be square, got {a.shape}")
        if n == 0:
            empty_i = np.zeros(1, dtype=np.int64)
            z = np.zeros(0, dtype=a.dtype)
            zi = np.zeros(0, dtype=np.int64)
            return cls((empty_i, zi, z, empty_i, zi, z, z, zi, zi), 0, 0)
        try:
            lu = spla.splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1,
                           options={"SymmetricMode": True})
        except RuntimeError as exc:  # "Factor is exactly singular"
            raise ValueError(f"SparseLU: singular matrix ({exc})") from None
        lp, li, lx = _strict_part(lu.L, lower=True)
        up, ui, ux = _strict_part(lu.U, lower=False)
        diag = lu.U.diagonal()
        if not np.all(np.isfinite(diag)) or np.any(diag == 0):
            raise ValueError("SparseLU: singular matrix (zero pivot)")
        arrays = (lp, li, lx, up, ui, ux, np.ascontiguousarray(diag),
                  lu.perm_r.astype(np.int64), lu.perm_c.astype(np.int64))
        return cls(arrays, n, int(len(lx) + len(ux) + n))

    def solve(self, b: NDArray) -> NDArray:
        """``A^-1 b`` for a vector or for the columns of a matrix ``b`` (shape ``(n, k)``).

        Parameters
        ----------
        b : ndarray, shape (n,) or (n, k)
            Right-hand side(s).
        """
        b = np.asarray(b)
        dtype = np.result_type(b.dtype, self.arrays[2].dtype)
        if b.ndim == 1:
            out = np.empty(self.n, dtype=dtype)
            lu_solve_into(self.arrays, np.ascontiguousarray(b, dtype=dtype),
                          np.empty(self.n, dtype=dtype), out)
            return out
        if dtype != np.float64 or self.arrays[2].dtype != np.float64:
            out = np.empty((self.n, b.shape[1]), dtype=dtype)
            work = np.empty(self.n, dtype=dtype)
            col = np.empty(self.n, dtype=dtype)
            for k in range(b.shape[1]):
                lu_solve_into(self.arrays, np.ascontiguousarray(b[:, k], dtype=dtype), work, col)
                out[:, k] = col
            return out
        out = np.empty((self.n, b.shape[1]))
        lu_solve_columns(self.arrays, np.ascontiguousarray(b, dtype=float),
                         np.empty((self.n, b.shape[1])), out)
        return out


class PatternLU:
    """Compiled LU factorisations of real matrices that share one compressed-column pattern
    (module docstring).

    Parameters
    ----------
    indptr, indices : array_like of int
        The pattern (compressed-column, square, every diagonal entry present), as the matrices
        to factorise will have it.
    n : int
        Order.

    Raises
    ------
    ValueError
        If the pattern lacks a diagonal entry or is structurally singular.
    """

    #: A pivot smaller than this fraction of the largest entry of its (updated) column is
    #: refused: the matrix goes to threshold pivoting.
    PIVOT_TOL = 1e-6
    #: Largest accepted backward error of the check solve, ``|b - A x| / (|A| |x| + |b|)``
    #: (infinity norms): round-off level for the matrices here (1e-16 to 1e-15 measured).
    BACKWARD_TOL = 1e-12

    def __init__(self, indptr: NDArray, indices: NDArray, n: int) -> None:
        ptr = np.asarray(indptr, dtype=np.int64)
        idx = np.asarray(indices, dtype=np.int64)
        self.n = int(n)
        self._ptr, self._idx = ptr, idx
        col = np.repeat(np.arange(self.n), np.diff(ptr))
        if not np.array_equal(np.unique(idx[idx == col]), np.arange(self.n)):
            raise ValueError("PatternLU: the pattern must hold every diagonal entry")
        # generic values on the pattern, the diagonal dominant: SuperLU's ordering then keeps
        # every pivot on the diagonal, and no fill cancels by accident
        rng = np.random.default_rng(0)
        vals = rng.uniform(0.5, 1.0, idx.size)
        vals[idx == col] += np.bincount(col, minlength=self.n)[col[idx == col]] + 1.0
        ref = SparseLU.factor(sparse.csc_matrix((vals, idx, ptr), shape=(self.n, self.n)))
        lp, li, _, up, ui, _, _, pr, pc = ref.arrays
        self._lu_pattern = (lp, li, up, ui, pr, pc)
        self.nnz = ref.nnz
        # where each stored entry of a matrix goes: column pc[j] of Pr A Pc, row pr[i]
        order = np.argsort(pc[col], kind="stable")
        self._a_src = order.astype(np.int64)
        self._a_row = pr[idx[order]].astype(np.int64)
        self._a_ptr = np.zeros(self.n + 1, dtype=np.int64)
        np.cumsum(np.bincount(pc[col], minlength=self.n), out=self._a_ptr[1:])
        self._check_x = np.ones(self.n)

    def factor(self, data: NDArray[np.float64]) -> SparseLU | None:
        """The LU of the matrix with this pattern and the stored values ``data``; None when a
        pivot is refused or the check solve's backward error is not at round-off level (the
        caller then uses :meth:`SparseLU.factor`).

        Parameters
        ----------
        data : ndarray of float, shape (nnz of the pattern,)
            The matrix's values in the pattern's compressed-column order.
        """
        d = np.asarray(data, dtype=float)
        if d.shape != self._idx.shape or not np.all(np.isfinite(d)):
            return None
        lp, li, up, ui, pr, pc = self._lu_pattern
        lx = np.empty(li.size)
        ux = np.empty(ui.size)
        ud = np.empty(self.n)
        ok = _refactor(self._a_ptr, self._a_row, self._a_src, d, lp, li, up, ui, lx, ux, ud,
                       np.zeros(self.n), self.PIVOT_TOL)
        if not ok:
            return None
        lu = SparseLU((lp, li, lx, up, ui, ux, ud, pr, pc), self.n, self.nnz)
        if _backward_error(lu.arrays, self._ptr, self._idx, d, self._check_x,
                           np.empty(self.n), np.empty(self.n)) > self.BACKWARD_TOL:
            return None
        return lu


def _strict_part(m: sparse.spmatrix, *, lower: bool) -> tuple[NDArray, NDArray, NDArray]:
    """The strictly lower (or upper) part of a square matrix in compressed-column form with
    sorted row indices, as ``(indptr, indices, data)`` (int64, int64, contiguous): what
    ``sparse.tril(m, -1)`` / ``sparse.triu(m, 1)`` give, without their conversions."""
    c = sparse.csc_matrix(m)
    c.sort_indices()
    col = np.repeat(np.arange(c.shape[1]), np.diff(c.indptr))
    keep = c.indices > col if lower else c.indices < col
    ptr = np.zeros(c.shape[1] + 1, dtype=np.int64)
    np.cumsum(np.bincount(col[keep], minlength=c.shape[1]), out=ptr[1:])
    return (ptr, c.indices[keep].astype(np.int64), np.ascontiguousarray(c.data[keep]))


@njit(cache=True)
def lu_solve_into(lu, b, work, out):  # pragma: no cover - compiled
    """``out = A^-1 b`` from the factors ``lu`` (:attr:`SparseLU.arrays`); ``work`` is scratch
    of the same length. ``b`` is not modified."""
    lp, li, lx, up, ui, ux, ud, pr, pc = lu
    n = b.shape[0]
    for i in range(n):
        work[pr[i]] = b[i]
    for j in range(n):  # L is unit lower triangular
        wj = work[j]
        if wj != 0:
            for k in range(lp[j], lp[j + 1]):
                work[li[k]] -= lx[k] * wj
    for j in range(n - 1, -1, -1):
        wj = work[j] / ud[j]
        work[j] = wj
        if wj != 0:
            for k in range(up[j], up[j + 1]):
                work[ui[k]] -= ux[k] * wj
    for i in range(n):
        out[i] = work[pc[i]]


@njit(cache=True)
def lu_solve(lu, b):  # pragma: no cover - compiled
    """``A^-1 b`` as a new array (see :func:`lu_solve_into`)."""
    work = np.empty_like(b)
    out = np.empty_like(b)
    lu_solve_into(lu, b, work, out)
    return out


@njit(cache=True, nogil=True)
def lu_solve_columns(lu, b, work, out):  # pragma: no cover - compiled
    """``out = A^-1 b`` for every column of the real ``b`` (shape ``(n, k)``, C order) at once:
    the sweeps of :func:`lu_solve_into` with the right-hand sides in the inner, contiguous loop.
    ``work`` is scratch of ``b``'s shape; ``b`` is not modified."""
    lp, li, lx, up, ui, ux, ud, pr, pc = lu
    n, k = b.shape
    for i in range(n):
        for c in range(k):
            work[pr[i], c] = b[i, c]
    for j in range(n):
        for p in range(lp[j], lp[j + 1]):
            r = li[p]
            f = lx[p]
            for c in range(k):
                work[r, c] -= f * work[j, c]
    for j in range(n - 1, -1, -1):
        d = ud[j]
        for c in range(k):
            work[j, c] /= d  # a division, as lu_solve_into: the same bits
        for p in range(up[j], up[j + 1]):
            r = ui[p]
            f = ux[p]
            for c in range(k):
                work[r, c] -= f * work[j, c]
    for i in range(n):
        for c in range(k):
            out[i, c] = work[pc[i], c]


@njit(cache=True, nogil=True)
def _refactor(a_ptr, a_row, a_src, data, lp, li, up, ui, lx, ux, ud, work,
              pivot_tol):  # pragma: no cover - compiled
    """Left-looking LU of ``Pr A Pc`` on the fixed pattern of ``L`` (strictly lower, by column)
    and ``U`` (strictly upper, by column, rows ascending): column ``j`` of ``U`` solves ``L u =
    a_j`` by the updates of the columns ``k < j`` it holds, in ascending order, and the rest of
    the column over the pivot is ``L``'s. False (factors incomplete) for a pivot below
    ``pivot_tol`` times the largest entry of its updated column, or not finite."""
    n = a_ptr.shape[0] - 1
    for j in range(n):
        for p in range(up[j], up[j + 1]):
            work[ui[p]] = 0.0
        work[j] = 0.0
        for p in range(lp[j], lp[j + 1]):
            work[li[p]] = 0.0
        for p in range(a_ptr[j], a_ptr[j + 1]):
            work[a_row[p]] += data[a_src[p]]
        for p in range(up[j], up[j + 1]):
            k = ui[p]
            ukj = work[k]
            ux[p] = ukj
            if ukj != 0.0:
                for q in range(lp[k], lp[k + 1]):
                    work[li[q]] -= lx[q] * ukj
        piv = work[j]
        big = abs(piv)
        for p in range(lp[j], lp[j + 1]):
            big = max(big, abs(work[li[p]]))
        if not (np.isfinite(piv) and abs(piv) > pivot_tol * big and piv != 0.0):
            return False
        ud[j] = piv
        inv = 1.0 / piv
        for p in range(lp[j], lp[j + 1]):
            lx[p] = work[li[p]] * inv
    return True


@njit(cache=True, nogil=True)
def _backward_error(lu, ptr, idx, data, x_ref, b, x):  # pragma: no cover - compiled
    """``|b - A x|_inf / (|A|_inf |x|_inf + |b|_inf)`` for ``b = A x_ref`` solved by ``lu``:
    the factors' backward error on one right-hand side (inf if anything is not finite)."""
    n = b.shape[0]
    for i in range(n):
        b[i] = 0.0
    row_abs = np.zeros(n)
    for j in range(n):
        for p in range(ptr[j], ptr[j + 1]):
            b[idx[p]] += data[p] * x_ref[j]
            row_abs[idx[p]] += abs(data[p])
    work = np.empty(n)
    lu_solve_into(lu, b, work, x)
    r = np.zeros(n)
    for i in range(n):
        r[i] = b[i]
    for j in range(n):
        for p in range(ptr[j], ptr[j + 1]):
            r[idx[p]] -= data[p] * x[j]
    res = 0.0
    a_norm = 0.0
    x_norm = 0.0
    b_norm = 0.0
    for i in range(n):
        res = max(res, abs(r[i]))
        a_norm = max(a_norm, row_abs[i])
        x_norm = max(x_norm, abs(x[i]))
        b_norm = max(b_norm, abs(b[i]))
    if not (np.isfinite(res) and np.isfinite(x_norm)):
        return np.inf
    den = a_norm * x_norm + b_norm
    return res / den if den > 0 else 0.0
