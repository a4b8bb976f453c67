"""The polar power-flow Jacobian of one admittance matrix, its sparsity prepared once.

A controller re-linearises the same network many times (every few seconds of a closed loop) at
moving operating points: the admittance matrix, the slack buses and the load buses stay, only
the voltages and the loads' voltage dependence change. :class:`PolarJacobian` reads the
structure once (which entries of ``Ybus`` couple non-slack buses, where each of the Jacobian's
four blocks puts them in compressed-column order) and then builds the Jacobian at a point by
scattering the new values into that fixed structure, without the coordinate-format sort and
duplicate summation a fresh sparse matrix costs (about half of a re-linearisation before).

The equations are the ones :func:`mvmpc.network.sensitivity.injection_sensitivities`
documents: the mismatch ``G(θ, |V|) = V ⊙ conj(Y V) − S_inj + S_load(|V|)`` at every non-slack
bus, the unknowns ``x = (θ, |V|)`` of the non-slack buses, ``J = ∂G/∂x`` as MATPOWER's
``dSbus_dV`` in polar coordinates plus the loads' ``dS_load/d|V|`` on the diagonal of the
``|V|`` columns. Units: p.u. throughout; injections positive.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray
from scipy import sparse

from mvmpc.network.sparse_lu import PatternLU, SparseLU

__all__ = ["PolarJacobian"]

FloatArray = NDArray[np.float64]

_NO_LOAD = np.zeros(0, dtype=np.complex128)
_NO_LOAD_BUS = np.zeros(0, dtype=np.int64)
_NO_LOAD_BUS.setflags(write=False)  # read-only, as every load-bus array passed (one signature)


@njit(cache=True, nogil=True)
def _jacobian_values(y_data, y_ptr, y_idx, v, where, load_bus, d_load, slot,
                     nnz):  # pragma: no cover - compiled
    """The Jacobian's compressed-column values at ``v``: each entry of ``Ybus`` between two
    non-slack buses gives its four blocks' entries, each non-slack bus its diagonal terms,
    scattered by ``slot`` (the order :class:`PolarJacobian` prepared: the off-diagonal entries
    block by block, then the diagonals) and summed where they meet."""
    n = v.shape[0]
    npq = 0
    for i in range(n):
        if where[i] >= 0:
            npq += 1
    ibus = np.zeros(n, dtype=np.complex128)
    for i in range(n):
        acc = 0j
        for k in range(y_ptr[i], y_ptr[i + 1]):
            acc += y_data[k] * v[y_idx[k]]
        ibus[i] = acc
    diag_vm = np.empty(n, dtype=np.complex128)
    for i in range(n):
        diag_vm[i] = np.conj(ibus[i]) * v[i] / abs(v[i])
    for k in range(load_bus.shape[0]):
        diag_vm[load_bus[k]] += d_load[k]  # consumption is subtracted from the injection
    m = 0
    for i in range(n):
        if where[i] < 0:
            continue
        for k in range(y_ptr[i], y_ptr[i + 1]):
            if where[y_idx[k]] >= 0:
                m += 1
    data = np.zeros(nnz)
    # MATPOWER's dSbus_dV in polar coordinates, entry by entry on Ybus's own sparsity:
    # dS_i/dθ_k = -j V_i conj(Y_ik V_k) (k != i; the diagonal adds j V_i conj(I_i)),
    # dS_i/d|V_k| = V_i conj(Y_ik V_k / |V_k|) (the diagonal adds conj(I_i) V_i / |V_i|)
    e = 0
    for i in range(n):
        if where[i] < 0:
            continue
        for k in range(y_ptr[i], y_ptr[i + 1]):
            c = y_idx[k]
            if where[c] < 0:
                continue
            yv_conj = np.conj(y_data[k] * v[c])
            a = -1j * v[i] * yv_conj
            b = v[i] * yv_conj / abs(v[c])
            data[slot[e]] += a.real
            data[slot[m + e]] += b.real
            data[slot[2 * m + e]] += a.imag
            data[slot[3 * m + e]] += b.imag
            e += 1
    d = 0
    for i in range(n):
        if where[i] < 0:
            continue
        dva = 1j * v[i] * np.conj(ibus[i])
        base = 4 * m
        data[slot[base + d]] += dva.real
        data[slot[base + npq + d]] += diag_vm[i].real
        data[slot[base + 2 * npq + d]] += dva.imag
        data[slot[base + 3 * npq + d]] += diag_vm[i].imag
        d += 1
    return data


class PolarJacobian:
    """The Jacobian's structure for one ``Ybus``, its slack and its load buses.

    Parameters
    ----------
    ybus : sparse matrix, shape (n, n)
        Complex bus admittance matrix (p.u.); copied (the caller's may be read-only).
    slack : array_like of int
        Positions of the buses with a fixed voltage (sorted, unique, inside ``[0, n)``; the
        caller checks).
    load_bus : array_like of int, optional
        Bus positions of voltage-dependent loads (repeats allowed): their ``dS/d|V|`` enters the
        diagonal of the ``|V|`` columns.

    Attributes
    ----------
    n : int
        Buses.
    pq : ndarray of int
        Positions of the non-slack buses: the Jacobian's rows and columns are ``θ`` of these,
        then ``|V|`` of these.
    """

    def __init__(self, ybus: sparse.spmatrix, slack: ArrayLike,
                 load_bus: ArrayLike | None = None) -> None:
        # a copy: sum_duplicates / sort_indices work in place, and shared network arrays are
        # read-only
        y = sparse.csr_matrix(ybus, dtype=complex, copy=True)
        y.sum_duplicates()
        y.sort_indices()
        self._y = y
        n = y.shape[0]
        self.n = n
        sl = np.asarray(slack, dtype=np.int64)
        self.pq = np.setdiff1d(np.arange(n), sl)
        npq = len(self.pq)
        self._npq = npq
        where = np.full(n, -1, dtype=np.int64)
        where[self.pq] = np.arange(npq)
        self._where = where
        rows = np.repeat(np.arange(n), np.diff(y.indptr))
        cols = y.indices
        keep = np.flatnonzero((where[rows] >= 0) & (where[cols] >= 0))
        r, c = where[rows[keep]], where[cols[keep]]
        dr = np.arange(npq)
        # the order in which the values are listed (:func:`_jacobian_values`), block by block
        ri = np.concatenate([r, r, r + npq, r + npq, dr, dr, dr + npq, dr + npq])
        ci = np.concatenate([c, c + npq, c, c + npq, dr, dr + npq, dr, dr + npq])
        size = 2 * npq
        key = ci * size + ri  # column-major: compressed-column order once sorted
        uniq, slot = np.unique(key, return_inverse=True)
        self._slot = slot.ravel()
        self._nnz = len(uniq)
        self._indices = (uniq % size).astype(np.int32)
        self._indptr = np.searchsorted(uniq // size, np.arange(size + 1)).astype(np.int32)
        self._shape = (size, size)
        # a read-only copy whatever it came from: the compiled kernel sees one array type
        if load_bus is None:
            self._load_bus = _NO_LOAD_BUS
        else:
            self._load_bus = np.array(load_bus, dtype=np.int64).ravel()
            self._load_bus.setflags(write=False)
        # the entries of the slack buses' rows on non-slack columns: how the slack's power
        # moves with x = (θ, |V|), for :meth:`sensitivities`' ``slack_power``
        at_slack = np.zeros(n, dtype=bool)
        at_slack[sl] = True
        srow = np.flatnonzero(at_slack[rows] & (where[cols] >= 0))
        self._slack_entries = srow
        self._slack_rows, self._slack_cols = rows[srow], cols[srow]
        # the Jacobian's pattern (every diagonal entry is in it: the structure adds them), its LU
        # structure prepared on the first factorisation
        self._pattern_lu: PatternLU | None = None

    def matrix(self, v: NDArray[np.complex128],
               load_dsdv: NDArray[np.complex128] | None = None) -> sparse.csc_matrix:
        """The Jacobian at bus voltages ``v`` (p.u.), compressed-column.

        Parameters
        ----------
        v : ndarray of complex, shape (n,)
            Bus voltages of a power-flow solution (p.u.; finite, non-zero: the caller checks).
        load_dsdv : ndarray of complex, shape (n_load,), optional
            Each load's ``dS/d|V|`` (p.u. of consumption per p.u. of voltage), in the order of
            ``load_bus``; None: no voltage-dependent load.
        """
        return sparse.csc_matrix((self._values(v, load_dsdv), self._indices, self._indptr),
                                 shape=self._shape)

    def _values(self, v: NDArray[np.complex128],
                load_dsdv: NDArray[np.complex128] | None) -> FloatArray:
        """The Jacobian's values in its compressed-column order (:meth:`matrix`'s data)."""
        if load_dsdv is None or not len(self._load_bus):
            load_bus, d_load = _NO_LOAD_BUS, _NO_LOAD
        else:
            load_bus, d_load = self._load_bus, np.asarray(load_dsdv, dtype=np.complex128)
            if d_load.shape != load_bus.shape:
                raise ValueError(f"load_dsdv needs {len(load_bus)} values, one per load bus")
        return _jacobian_values(self._y.data, self._y.indptr, self._y.indices, v,
                                self._where, load_bus, d_load, self._slot, self._nnz)

    def factor(self, v: NDArray[np.complex128],
               load_dsdv: NDArray[np.complex128] | None = None) -> SparseLU:
        """The Jacobian at ``v`` (:meth:`matrix`), LU-factorised.

        On the Jacobian's fixed pattern (:class:`~mvmpc.network.sparse_lu.PatternLU`, prepared
        on the first call): a compiled numeric pass, the same for every point, so equal points
        give equal factors whatever came before. Where it refuses a pivot, or its check solve is
        not accurate to round-off, SuperLU with threshold pivoting
        (:meth:`~mvmpc.network.sparse_lu.SparseLU.factor`).

        Parameters
        ----------
        v, load_dsdv
            As in :meth:`matrix`.

        Raises
        ------
        ValueError
            If the Jacobian is singular (a voltage collapse point or an islanded bus).
        """
        data = self._values(v, load_dsdv)
        if self._pattern_lu is None:
            try:
                self._pattern_lu = PatternLU(self._indptr, self._indices, self._shape[0])
            except ValueError as exc:  # structurally singular: every such Jacobian is
                raise ValueError(f"the power-flow Jacobian is singular at this point ({exc})") \
                    from None
        lu = self._pattern_lu.factor(data)
        if lu is None:
            try:
                lu = SparseLU.factor(sparse.csc_matrix((data, self._indices, self._indptr),
                                                       shape=self._shape))
            except ValueError as exc:
                raise ValueError(f"the power-flow Jacobian is singular at this point ({exc})") \
                    from None
        return lu

    def sensitivities(self, v: NDArray[np.complex128], inj_bus: NDArray[np.int64],
                      load_dsdv: NDArray[np.complex128] | None = None, *,
                      q_bus: NDArray[np.int64] | None = None, slack_power: bool = False,
                      ) -> tuple[FloatArray, ...]:
        """``d|V|/dP`` and ``d|V|/dQ`` of every bus for injections at ``inj_bus`` (p.u.).

        Parameters
        ----------
        v : ndarray of complex, shape (n,)
            Bus voltages of a power-flow solution (p.u.).
        inj_bus : ndarray of int, shape (m,)
            Bus positions of the injections (inside ``[0, n)``; repeats allowed).
        load_dsdv : ndarray of complex, shape (n_load,), optional
            As in :meth:`matrix`.
        q_bus : ndarray of int, shape (m_q,), optional
            Bus positions of the reactive-power injections, when not those of ``inj_bus``
            (e.g. a caller who needs ``d|V|/dP`` at more places than ``d|V|/dQ``: one
            right-hand side less per position left out).
        slack_power : bool
            Also return the derivatives of the active power the slack buses deliver (from the
            same solve).

        Returns
        -------
        dvm_dp : ndarray, shape (n, m)
        dvm_dq : ndarray, shape (n, m) or (n, m_q)
            Rows of slack buses are zero; a column for an injection at a slack bus is zero.
        dps_dp, dps_dq : ndarray, shape (m,) and (m_q,)
            Only with ``slack_power``: the change of the total active power injected by the
            slack buses, ``sum_s Re(V_s conj((Y V)_s))`` (p.u.), per p.u. of active / reactive
            power injected at each position (an injection at a slack bus: ``-1`` / ``0``).

        Raises
        ------
        ValueError
            If the Jacobian is singular (a voltage collapse point or an islanded bus).
        """
        lu = self.factor(v, load_dsdv)
        npq = self._npq
        m = len(inj_bus)
        q_bus = inj_bus if q_bus is None else q_bus
        rhs = np.zeros((2 * npq, m + len(q_bus)))
        cols = self._where[inj_bus]
        ok = np.flatnonzero(cols >= 0)
        rhs[cols[ok], ok] = 1.0  # ΔP at the bus
        cols = self._where[q_bus]
        ok = np.flatnonzero(cols >= 0)
        rhs[npq + cols[ok], m + ok] = 1.0  # ΔQ at the bus
        sol = lu.solve(rhs)
        if not np.all(np.isfinite(sol)):
            raise ValueError("the power-flow Jacobian is singular at this point")
        dvm = np.zeros((self.n, rhs.shape[1]))
        dvm[self.pq] = sol[npq:]
        if not slack_power:
            return dvm[:, :m], dvm[:, m:]
        r, c = self._slack_rows, self._slack_cols
        yv_conj = np.conj(self._y.data[self._slack_entries] * v[c])
        g = np.zeros(2 * npq)
        pos = self._where[c]
        np.add.at(g, pos, (-1j * v[r] * yv_conj).real)  # dP_s/dθ_c
        np.add.at(g, npq + pos, (v[r] * yv_conj / np.abs(v[c])).real)  # dP_s/d|V_c|
        dps = g @ sol
        dps_p, dps_q = dps[:m], dps[m:]
        dps_p[self._where[inj_bus] < 0] = -1.0  # injected at a slack: displaces its own
        dps_q[self._where[q_bus] < 0] = 0.0
        return dvm[:, :m], dvm[:, m:], dps_p, dps_q
