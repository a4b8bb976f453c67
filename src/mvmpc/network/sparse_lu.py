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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy import sparse
from scipy.sparse import linalg as spla

__all__ = ["SparseLU", "lu_solve", "lu_solve_into"]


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
        out = np.empty((self.n, b.shape[1]), dtype=dtype)
        work = np.empty(self.n, dtype=dtype)
        col = np.empty(self.n, dtype=dtype)
        for k in range(b.shape[1]):
            lu_solve_into(self.arrays, np.ascontiguousarray(b[:, k], dtype=dtype), work, col)
            out[:, k] = col
        return out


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
