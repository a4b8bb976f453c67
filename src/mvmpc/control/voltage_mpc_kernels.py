"""Compiled per-step arithmetic of :class:`~mvmpc.control.voltage_mpc.VoltageMPC`: the free
response, the QP's changing vectors, and the decision's bookkeeping; and the controller's
reading of a measurement (:func:`read_step`).

One call each instead of some thirty small numpy operations per control step (their call
overhead, not their arithmetic, was most of a step's time at the benchmark's size). Everything
works in place on the arrays the engine prepared when it built its QP; the layout of those
arrays (variables ``[U, eps_lo, eps_hi, c_lo, c_hi, t, s_hi, s_lo]``, rows
``[simple bounds, y_min <= Y <= y_max, band rows, |u| rows, recovery rows]``, the output, band
and recovery rows two-sided) is the one
:meth:`VoltageMPC._build_qp` writes. Units: p.u. of voltage and of each DG's rating.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mvmpc.control.operating_point import _moved
from mvmpc.control.reactive import _q_bounds_kernel

# reassociation lets the compiler vectorise the free response's sums (the result differs from a
# left-to-right sum in the last bits only); no assumption about NaN or infinity
_SUMS = {"reassoc", "contract"}

#: Smallest width of a two-sided row's range (p.u.), far above DAQP's zero tolerance.
_MIN_WIDTH = 1e-9


@njit(cache=True, nogil=True, fastmath=_SUMS)
def assemble_step(y, lo, hi, offset, has_offset, F, W, hist, c_prev, u_prev, f_prev, qf, qbl,
                  qbu, y_min_rows, y_max_rows, n, nY, ny, Nu, nu, intersample, nr, rec_row,
                  v_min_band, v_max_band, margin, depth, nc, c_min, c_max):  # pragma: no cover
    """Write the step's free response ``F`` and the QP's ``f`` (first ``Nu nu`` entries) and
    bounds into the solver's buffers.

    ``F = tile(y) + W hist + offset + c_prev u_prev``; ``f_U = f_prev u_prev``; input bounds
    ``lo, hi`` on every planned input; output rows ``y_min - F`` / ``y_max - F``, the half-sample
    rows released (1 p.u. away) for nodes inside the band; recovery targets half a sample on
    for nodes outside it; the operating band's rows at the end of the horizon.

    Returns the number of nodes measured outside the band (0 without ``intersample``), or -1
    (nothing written) if ``y``, ``lo`` or ``hi`` is not finite or some ``lo > hi``.
    """
    for i in range(ny):
        if not np.isfinite(y[i]):
            return -1
    for j in range(nu):
        if not (np.isfinite(lo[j]) and np.isfinite(hi[j]) and lo[j] <= hi[j]):
            return -1
    outside = 0
    R = nY // ny
    nh = hist.shape[0]
    for r in range(R):
        for i in range(ny):
            k = r * ny + i
            acc = y[i]
            for j in range(nh):
                acc += W[k, j] * hist[j]
            if has_offset:
                acc += offset[k]
            for j in range(nu):
                acc += c_prev[k, j] * u_prev[j]
            F[k] = acc
    nU = Nu * nu
    for a in range(nU):
        acc = 0.0
        for j in range(nu):
            acc += f_prev[a, j] * u_prev[j]
        qf[a] = acc
    for m in range(Nu):
        for j in range(nu):
            qbl[m * nu + j] = lo[j]
            qbu[m * nu + j] = hi[j]
    for k in range(nY):
        qbl[n + k] = y_min_rows[k] - F[k]
        qbu[n + k] = y_max_rows[k] - F[k]
    if intersample:
        for i in range(ny):
            low = y[i] < v_min_band[i]
            high = y[i] > v_max_band[i]
            if low or high:
                outside += 1
            if not low:
                qbl[n + i] -= 1.0
            if not high:
                qbu[n + i] += 1.0
            if nr > 0:
                if high:
                    hi_t = v_max_band[i] - margin - max(y[i] - v_max_band[i], depth)
                else:
                    hi_t = 2.0
                if low:
                    lo_t = v_min_band[i] + margin + max(v_min_band[i] - y[i], depth)
                else:
                    lo_t = 0.0
                qbu[rec_row + i] = hi_t - F[i]
                qbl[rec_row + i] = lo_t - F[i]
    if nc > 0:
        base = (R - 1) * ny
        for i in range(nc):
            qbl[n + nY + i] = c_min[i] - F[base + i]
            # a band squeezed to its middle (both reserves at half the band) stays a range:
            # DAQP's current sources (daqp_check_bounds) mark a row with equal bounds as an
            # equality for good (0.11.0, installed here, does not; the guard costs nothing)
            qbu[n + nY + i] = max(c_max[i], c_min[i] + _MIN_WIDTH) - F[base + i]
    return outside


@njit(cache=True, nogil=True)
def lean_vectors(qf, qbl, qbu, bidx, lf, lbl, lbu):  # pragma: no cover
    """The lean QP's vectors from the full QP's: ``f``'s leading entries and the bounds of the
    rows ``bidx`` (the lean QP's variables and rows, in its order)."""
    for a in range(lf.shape[0]):
        lf[a] = qf[a]
    for k in range(bidx.shape[0]):
        lbl[k] = qbl[bidx[k]]
        lbu[k] = qbu[bidx[k]]


@njit(cache=True, nogil=True)
def still_moving(grid, twice, M, tol):  # pragma: no cover
    """The number ``L`` of past moves whose remaining effect still counts: the largest lag ``l``
    in ``1..M`` with some ``|s(t + l) - s(l)| > tol`` over the prediction times ``t`` (``grid``
    the step response on the half-sample grid, ``twice`` the times in half samples); 0 if
    none."""
    for lag in range(M, 0, -1):
        for t2 in twice:
            for i in range(grid.shape[1]):
                for j in range(grid.shape[2]):
                    if abs(grid[t2 + 2 * lag, i, j] - grid[2 * lag, i, j]) > tol:
                        return lag
    return 0


@njit(cache=True, nogil=True)
def prediction_matrices(grid, twice, M, Nu, nu, tol):  # pragma: no cover
    """The prediction matrices of a step-response model, for :meth:`VoltageMPC.set_model`.

    ``grid[k]`` is the step response at ``k`` half samples (shape ``(K, ny, nu)``), ``twice``
    the prediction times in half samples. Returns ``(psi_u, c_prev, W, L)``: the forced
    response in the planned inputs ``Y = psi_u U + c_prev u_prev`` (the moves ``D U - E u_prev``
    folded in: ``psi_u``'s block ``m`` is the response ``m`` samples late less the one ``m + 1``
    samples late, the last block alone), the free response of the past moves still moving it
    (``W[(r, i), (l - 1, j)] = s(t_r + l) - s(l)``, newest move first) and their number ``L``
    (:func:`still_moving`). Rows ``(r, i)``: prediction time, then node.
    """
    R = twice.shape[0]
    ny = grid.shape[1]
    psi_u = np.empty((R * ny, Nu * nu))
    c_prev = np.empty((R * ny, nu))
    L = still_moving(grid, twice, M, tol)
    W = np.empty((R * ny, L * nu))
    for r in range(R):
        t2 = twice[r]
        for i in range(ny):
            row = r * ny + i
            for m in range(Nu):
                k = max(t2 - 2 * m, 0)
                k_next = max(t2 - 2 * (m + 1), 0)
                for j in range(nu):
                    a = grid[k, i, j]
                    psi_u[row, m * nu + j] = a - grid[k_next, i, j] if m < Nu - 1 else a
            for j in range(nu):
                c_prev[row, j] = -grid[max(t2, 0), i, j]
            for lag in range(1, L + 1):
                for j in range(nu):
                    W[row, (lag - 1) * nu + j] = grid[t2 + 2 * lag, i, j] - grid[2 * lag, i, j]
    return psi_u, c_prev, W, L


@njit(cache=True, nogil=True)
def push_move(hist, u_now, u_prev):  # pragma: no cover
    """The move history, newest first: shift it by one and put ``u_now - u_prev`` in front."""
    for r in range(hist.shape[0] - 1, 0, -1):
        for j in range(hist.shape[1]):
            hist[r, j] = hist[r - 1, j]
    for j in range(hist.shape[1]):
        hist[0, j] = u_now[j] - u_prev[j]


@njit(cache=True, nogil=True, fastmath=_SUMS)
def finish_step(x, lo, hi, plan, Y, eps_lo, eps_hi, eps_lo_late, eps_hi_late, F, psi_u, Nu, nu,
                ny, ng, ne, hist, u_prev):  # pragma: no cover
    """From the QP's solution ``x``: the plan clipped to the bounds, the predicted outputs
    ``Y = F + psi_u plan`` (flat, ``R ny``) and the largest slack per node, overall and in the
    later group, all written into the given arrays; then the applied move ``plan[0] - u_prev``
    pushed into the history (:func:`push_move`) and ``u_prev`` set to ``plan[0]``."""
    nU = Nu * nu
    for m in range(Nu):
        for j in range(nu):
            plan[m, j] = min(max(x[m * nu + j], lo[j]), hi[j])
    nY = F.shape[0]
    for k in range(nY):
        acc = F[k]
        for a in range(nU):
            acc += psi_u[k, a] * plan[a // nu, a % nu]
        Y[k] = acc
    for i in range(ny):
        a_lo = 0.0
        a_hi = 0.0
        for g in range(ng):
            v_lo = max(x[nU + g * ny + i], 0.0)
            v_hi = max(x[nU + ne + g * ny + i], 0.0)
            a_lo = max(a_lo, v_lo)
            a_hi = max(a_hi, v_hi)
        eps_lo[i] = a_lo
        eps_hi[i] = a_hi
        eps_lo_late[i] = max(x[nU + (ng - 1) * ny + i], 0.0)
        eps_hi_late[i] = max(x[nU + ne + (ng - 1) * ny + i], 0.0)
    if hist.shape[0] > 0:
        push_move(hist, plan[0], u_prev)
    for j in range(nu):
        u_prev[j] = plan[0, j]


@njit(cache=True, nogil=True)
def step_reserve(dv_dp, s_rated, p, r_other_hi, margin, v_min, v_max, c_min,
                 c_max):  # pragma: no cover
    """The operating band ``[c_min, c_max]`` (written in place): the band ``[v_min, v_max]``
    (per node)
    less each node's reserve for one DG's credible active-power step, ``max_j dV_i/dP_j (S_j -
    P_j)`` above and ``max_j dV_i/dP_j P_j`` below (``dv_dp`` >= 0, p.u./MW; a non-finite P
    counts as 0 MW), and above at least ``r_other_hi`` (the reserve for the other credible
    steps, e.g. a load disconnecting); at least ``margin`` and at most half the band."""
    ny, nd = dv_dp.shape
    for i in range(ny):
        mid = 0.5 * (v_min[i] + v_max[i])
        r_hi = max(margin, r_other_hi[i])
        r_lo = margin
        for j in range(nd):
            pj = p[j] if np.isfinite(p[j]) else 0.0
            up = max(s_rated[j] - pj, 0.0)
            down = max(pj, 0.0)
            r_hi = max(r_hi, dv_dp[i, j] * up)
            r_lo = max(r_lo, dv_dp[i, j] * down)
        c_max[i] = max(v_max[i] - r_hi, mid)
        c_min[i] = min(v_min[i] + r_lo, mid)


@njit(cache=True, nogil=True)
def read_step(vm, node_idx, pm, qm, dg_idx, y, p, q, p_last, q_last, threshold, manip_cols,
              s_manip, q_max, q_min, tan_min, tan_max, p_manip, lo, hi):  # pragma: no cover
    """One step's reading of a measurement by
    :class:`~mvmpc.control.voltage_mpc_controller.VoltageMPCController`, into the given arrays:
    the controlled voltages ``y`` (p.u.), every DG's ``p``, ``q`` (MW, Mvar), the manipulated
    DGs' ``p_manip`` and their reactive bounds ``lo, hi`` (p.u., :func:`~mvmpc.control.
    reactive.q_bounds_pu`). Returns 1 when a DG's P or Q has moved by more than its
    ``threshold`` since the last linearisation (``p_last``, ``q_last``), 0 when none has, and
    -1 (the caller's checked path then says what is wrong) for a non-finite value or rating."""
    for i in range(node_idx.shape[0]):
        v = vm[node_idx[i]]
        if not np.isfinite(v):
            return -1
        y[i] = v
    for j in range(dg_idx.shape[0]):
        a, b = pm[dg_idx[j]], qm[dg_idx[j]]
        if not (np.isfinite(a) and np.isfinite(b)):
            return -1
        p[j] = a
        q[j] = b
    for k in range(manip_cols.shape[0]):
        p_manip[k] = p[manip_cols[k]]
    if _q_bounds_kernel(p_manip, s_manip, q_max, q_min, tan_min, tan_max, lo, hi) < 0:
        return -1
    return 1 if _moved(p, p_last, q, q_last, threshold) else 0
