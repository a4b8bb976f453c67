"""A small pure-array AC power flow for radial and weakly meshed distribution networks.

A fixed-point (implicit Z-bus) iteration on the factorised admittance matrix of the non-slack buses:

    V_o <- Y_oo^{-1} ( conj(S(V)/V) - Y_os V_s )

with ZIP loads evaluated at the current iterate. It is exact at convergence (same equations as
Newton-Raphson), converges in a handful of iterations on MV feeders with a strong slack, and costs
one triangular solve per iteration once ``Y_oo`` is factorised, which is why the placement search
and the plant's initialisation use it. The kernel returns ``(V, iterations, error, converged)`` like
PyPSA's Newton kernel; it never raises on non-convergence, callers decide.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy import sparse
from scipy.sparse import linalg as spla

from mvmpc.network.arrays import NetworkArrays
from mvmpc.network.sparse_lu import SparseLU, lu_solve_into


@dataclass(frozen=True)
class PowerFlowResult:
    """Outcome of :func:`solve_power_flow`.

    Attributes
    ----------
    v : numpy.ndarray
        Complex bus voltages (p.u.) in ``NetworkArrays.bus_names`` order.
    iterations : int
    error : float
        Largest voltage update of the last iteration (p.u.).
    converged : bool
    """

    v: NDArray[np.complex128]
    iterations: int
    error: float
    converged: bool

    @property
    def vm_pu(self) -> NDArray[np.float64]:
        """Voltage magnitudes (p.u.)."""
        return np.abs(self.v)


@njit(cache=True, nogil=True)
def fixed_point_iteration(
    lu: tuple,
    v_noload: NDArray[np.complex128],
    s_fixed: NDArray[np.complex128],
    load_pos: NDArray[np.int64],
    load_s: NDArray[np.complex128],
    load_zip: NDArray[np.float64],
    v: NDArray[np.complex128],
    tol: float,
    max_iter: int,
) -> tuple[int, float, bool]:  # pragma: no cover - compiled
    """The fixed point of the module docstring on the non-slack buses,
    ``V <- Y_oo^-1 conj(S(V)/V) + V_noload``, in place on ``v``, compiled.

    Shared by :meth:`FactorisedNetwork.solve` and the quasi-static plant: interpreted, one
    solution costs ~0.3 ms at the benchmark's size (the bulk of a day-long run), compiled a few
    tens of microseconds, and it grows with the number of buses (a dense ``Y_oo^-1`` would grow
    with its square).

    Parameters
    ----------
    lu : tuple
        ``SparseLU.arrays`` of ``Y_oo`` (:class:`mvmpc.network.sparse_lu.SparseLU`).
    v_noload : ndarray of complex, shape (n,)
        ``-Y_oo^-1 Y_os V_s``: the no-load voltages of the non-slack buses (p.u.).
    s_fixed : ndarray of complex, shape (n,)
        Voltage-independent injections at the non-slack buses (p.u., generation positive).
    load_pos : ndarray of int64, shape (nl,)
        Positions among the non-slack buses of the loads (none at a slack bus).
    load_s : ndarray of complex, shape (nl,)
        Nominal consumption (p.u. at 1 p.u. voltage).
    load_zip : ndarray, shape (nl, 4)
        ZIP fractions ``(z_p, i_p, z_q, i_q)``.
    v : ndarray of complex, shape (n,)
        Start, overwritten with the last iterate (p.u.).
    tol : float
        Convergence threshold on the largest voltage update (p.u.).
    max_iter : int
        Iteration limit.

    Returns
    -------
    (iterations, last update, converged)
    """
    n = v.shape[0]
    nl = load_pos.shape[0]
    s = np.empty(n, dtype=np.complex128)
    i_inj = np.empty(n, dtype=np.complex128)
    work = np.empty(n, dtype=np.complex128)
    v_new = np.empty(n, dtype=np.complex128)
    err = np.inf
    for it in range(1, max_iter + 1):
        for j in range(n):
            s[j] = s_fixed[j]
        for k in range(nl):
            b = load_pos[k]
            vm = abs(v[b])
            zp, ip, zq, iq = load_zip[k, 0], load_zip[k, 1], load_zip[k, 2], load_zip[k, 3]
            pl = load_s[k].real * (zp * vm * vm + ip * vm + 1.0 - zp - ip)
            ql = load_s[k].imag * (zq * vm * vm + iq * vm + 1.0 - zq - iq)
            s[b] -= complex(pl, ql)
        for j in range(n):
            i_inj[j] = (s[j] / v[j]).conjugate()
        lu_solve_into(lu, i_inj, work, v_new)
        err = 0.0
        finite = True
        for r in range(n):
            acc = v_noload[r] + v_new[r]
            v_new[r] = acc
            if not (np.isfinite(acc.real) and np.isfinite(acc.imag)):
                finite = False
            d = abs(acc - v[r])
            if d > err:
                err = d
        for r in range(n):
            v[r] = v_new[r]
        if not finite:
            return it, np.inf, False
        if err < tol:
            return it, err, True
    return max_iter, err, False


DENSE_MANY_MAX = 2000
"""Up to this many non-slack buses :meth:`FactorisedNetwork.solve_many` uses the dense inverse
of ``Y_oo`` (at most 64 MB) instead of the sparse factors."""


class FactorisedNetwork:
    """Y_oo factorised once for repeated power flows with changing injections.

    Parameters
    ----------
    ybus : scipy.sparse matrix
        Complex bus admittance matrix (p.u.).
    slack : int or array of int
        Position(s) of the slack bus(es): every external grid is a voltage source.
    """

    def __init__(self, ybus: sparse.spmatrix, slack: int | NDArray[np.int64]) -> None:
        n = ybus.shape[0]
        self.n = n
        self.slacks = np.unique(np.atleast_1d(np.asarray(slack, dtype=np.int64)))
        self.slack = int(np.atleast_1d(slack)[0])
        self.others = np.setdiff1d(np.arange(n), self.slacks).astype(np.int64)
        y = sparse.csc_matrix(ybus)
        y_o = y[self.others]
        self._y_oo = y_o[:, self.others].tocsc()
        self._superlu: Any = None  # SuperLU of Y_oo for solve_many, factored on its first use
        self.sparse_lu = SparseLU.factor(self._y_oo)  # the compiled iteration's
        self._y_os = y_o[:, self.slacks].toarray()
        self._slack_order = np.atleast_1d(np.asarray(slack, dtype=np.int64))
        # bus position -> position among the non-slack buses (-1 for a slack)
        self.opos = np.full(n, -1, dtype=np.int64)
        self.opos[self.others] = np.arange(len(self.others))

    def _lu(self) -> Any:
        """SciPy's SuperLU of ``Y_oo`` (the dense inverse or the many-column solves of
        :meth:`solve_many`): factored once, when first needed; every other solve uses
        :attr:`sparse_lu`."""
        if self._superlu is None:
            self._superlu = spla.splu(self._y_oo)
        return self._superlu

    def _slack_voltages(self, v_slack: complex | NDArray[np.complex128]) -> NDArray:
        """The slack voltages in :attr:`slacks` order (one value: every slack)."""
        vs = np.atleast_1d(np.asarray(v_slack, dtype=complex))
        if vs.size == 1:
            return np.full(len(self.slacks), vs[0])
        if vs.size != len(self._slack_order):
            raise ValueError(f"need {len(self._slack_order)} slack voltages, got {vs.size}")
        by_pos = dict(zip(self._slack_order.tolist(), vs, strict=True))
        return np.array([by_pos[int(b)] for b in self.slacks])

    def solve(
        self,
        v_slack: complex,
        s_fixed: NDArray[np.complex128],
        load_bus: NDArray[np.int64],
        load_s: NDArray[np.complex128],
        load_zip: NDArray[np.float64],
        v0: NDArray[np.complex128] | None = None,
        tol: float = 1e-12,
        max_iter: int = 100,
    ) -> tuple[NDArray[np.complex128], int, float, bool]:
        """Run the fixed-point iteration.

        Parameters
        ----------
        v_slack : complex or array of complex
            Slack voltage(s) (p.u.), in the order the slacks were given (one value: all).
        s_fixed : numpy.ndarray
            Voltage-independent net injection per bus (p.u., generation positive).
        load_bus, load_s, load_zip
            Loads: bus positions, nominal consumption (p.u.) and ZIP fractions (z_p, i_p, z_q, i_q).
        v0 : numpy.ndarray, optional
            Start (default: the no-load solution, which carries transformer ratios and phase
            shifts, so any shift angle converges as fast as none).
        tol : float
            Convergence threshold on the largest voltage update (p.u.).
        max_iter : int

        Returns
        -------
        (V, iterations, error, converged)
        """
        n = self.n
        o = self.others
        vs = self._slack_voltages(v_slack)
        v_noload = self.sparse_lu.solve(-self._y_os @ vs)
        if v0 is None:
            # the no-load solution: carries transformer ratios and phase shifts, unlike a flat start
            v = np.empty(n, dtype=complex)
            v[o] = v_noload
        else:
            v = np.array(v0, dtype=complex)
        v[self.slacks] = vs
        lp = self.opos[np.asarray(load_bus, dtype=np.int64)]
        on = lp >= 0  # a load at a slack bus does not enter the non-slack buses' equations
        v_o = np.ascontiguousarray(v[o])
        it, err, ok = fixed_point_iteration(
            self.sparse_lu.arrays, np.ascontiguousarray(v_noload, dtype=complex),
            np.ascontiguousarray(np.asarray(s_fixed, dtype=complex)[o]), lp[on],
            np.ascontiguousarray(np.asarray(load_s, dtype=complex)[on]),
            np.ascontiguousarray(np.asarray(load_zip, dtype=float).reshape(-1, 4)[on]), v_o,
            float(tol), int(max_iter))
        v[o] = v_o
        return v, int(it), float(err), bool(ok)

    def solve_many(
        self,
        v_slack: complex,
        s_fixed: NDArray[np.complex128],
        load_bus: NDArray[np.int64],
        load_s: NDArray[np.complex128],
        load_zip: NDArray[np.float64],
        tol: float = 1e-10,
        max_iter: int = 100,
    ) -> tuple[NDArray[np.complex128], int, NDArray[np.float64]]:
        """The fixed-point iteration of :meth:`solve` for many operating points at once.

        Every column is one operating point (a time step); each iteration is one sparse
        triangular solve with all the columns as right-hand sides, so a year of 15-min points
        costs about as many solves as one point needs iterations.

        Parameters
        ----------
        v_slack : complex or array of complex
            Slack voltage(s) (p.u.), the same for every column.
        s_fixed : numpy.ndarray, shape (n_bus, n_points)
            Voltage-independent net injection per bus and point (p.u., generation positive).
        load_bus : numpy.ndarray, shape (n_load,)
        load_s : numpy.ndarray, shape (n_load, n_points)
            Nominal consumption per load and point (p.u.).
        load_zip : numpy.ndarray, shape (n_load, 4)
            ZIP fractions (z_p, i_p, z_q, i_q).
        tol : float
            Convergence threshold on a column's largest voltage update (p.u.).
        max_iter : int

        Returns
        -------
        (V, iterations, error)
            ``V`` of shape (n_bus, n_points); ``error`` per column (p.u.; ``< tol``: converged,
            inf: diverged to a non-finite value).
        """
        n, o = self.n, self.others
        m = s_fixed.shape[1]
        vs = self._slack_voltages(v_slack)
        rhs_slack = (-self._y_os @ vs)[:, None]
        if len(o) <= DENSE_MANY_MAX:
            # small nets: one dense product with Z = Y_oo^-1 beats SuperLU's column-by-column
            # solves by about 5x for thousands of right-hand sides
            z = self._lu().solve(np.eye(len(o), dtype=complex))

            def solve(b: NDArray[np.complex128]) -> NDArray[np.complex128]:
                return z @ b
        else:
            solve = self._lu().solve
        v = np.empty((n, m), dtype=complex)
        v[o] = solve(np.repeat(rhs_slack, m, axis=1))  # the no-load start, as solve()
        v[self.slacks] = vs[:, None]
        # loads summed per bus by one sparse product per iteration
        nl = len(load_bus)
        inc = sparse.csr_matrix((np.ones(nl), (load_bus, np.arange(nl))), shape=(n, nl))
        zp, ip, zq, iq = (c[:, None] for c in load_zip.T)
        pp_, pq_ = 1.0 - zp - ip, 1.0 - zq - iq
        p0, q0 = load_s.real, load_s.imag
        err = np.full(m, np.inf)
        it = 0
        constant_power = not np.any(load_zip)
        s_const = (s_fixed - inc @ load_s)[o] if constant_power else None
        vo = v[o]  # the non-slack voltages, kept beside v instead of gathered twice an iteration
        while it < max_iter:
            it += 1
            if constant_power:
                s_o = s_const
            else:
                vm = np.abs(v[load_bus])
                s_load = p0 * (zp * vm * vm + ip * vm + pp_) + 1j * q0 * (zq * vm * vm
                                                                           + iq * vm + pq_)
                s_o = (s_fixed - inc @ s_load)[o]
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                v_new = solve(np.conj(s_o / vo) + rhs_slack)
                err = np.max(np.abs(v_new - vo), axis=0) if len(o) else np.zeros(m)
            err = np.where(np.all(np.isfinite(v_new), axis=0), err, np.inf)
            v[o] = v_new
            vo = v_new
            if np.all((err < tol) | ~np.isfinite(err)):
                break
        return v, it, err


def solve_power_flow(
    arrays: NetworkArrays, tol: float = 1e-12, max_iter: int = 100
) -> PowerFlowResult:
    """Steady-state power flow of ``arrays`` (sgens as PQ injections, ZIP loads, every external
    grid a slack)."""
    fac = FactorisedNetwork(arrays.ybus, arrays.slacks)
    s_fixed = np.zeros(len(arrays.bus_names), dtype=complex)
    np.add.at(s_fixed, arrays.sgen_bus, arrays.sgen_s_pu)
    v, it, err, ok = fac.solve(
        arrays.v_slacks, s_fixed, arrays.load_bus, arrays.load_s_pu, arrays.load_zip,
        tol=tol, max_iter=max_iter,
    )
    return PowerFlowResult(v=v, iterations=it, error=err, converged=ok)
