"""Compiled kernels of the RMS plant: device equations, network solution, implicit integration.

Everything here works on plain arrays prepared once by :mod:`mvmpc.plant.simulator`; nothing here
knows about pandapower or names. Units: per unit on each DG's own rating for machine quantities,
per unit on the system base for network quantities, seconds for time.

Model (per DG ``i``, state row ``x[i, :]``; see ``mvmpc.plant.simulator`` for the full statement):

* ``SYNC5``: 5th-order synchronous machine in the Park frame, stator transients neglected,
  ``X''q = X''d`` so the stator is a Norton source ``E''/(ra + jX''d)``. States
  ``delta, omega, e'q, e''q, e''d``, prime-mover power ``pm`` and the AVR integrator ``xi``::

      d delta/dt = wb (omega - 1)
      2H d omega/dt = pm - Te - D (omega - 1),      Te = e''d id + e''q iq
      T'd0 d e'q/dt = Efd - e'q - (Xd - X'd) id
      T''d0 d e''q/dt = e'q - e''q - (X'd - X''d) id
      T''q0 d e''d/dt = -e''d + (Xq - X''q) iq
      Tpm d pm/dt = pref - pm
      d xi/dt = Ki (Qref - Q)   (frozen while Efd is limited and the error pushes further)
      Efd = clip(xi + Kp (Qref - Q), Efd_min, Efd_max)

* ``SYNC2``: classical model, constant EMF ``E'`` behind ``ra + jX'd``; states ``delta, omega, pm``.
* ``INVERTER``: first-order tracking of P and Q references (states ``p``, ``q``), injected as a
  current with a magnitude limit, active current first.

``Qref`` is either a constant (Q mode) or ``-kpf * P`` with ``P`` the DG's measured terminal active
power and ``kpf = tan(acos(pf_ref))`` (power-factor mode, absorbing convention).

The network is linear except for the non-impedance parts of loads and the inverter currents:
``V_J = Vb_J + Z_JJ (I_norton + I_nl(V_J))`` over the buses ``J`` that carry an injection, solved
by a warm-started fixed-point iteration at every evaluation of the right-hand side. The DAE is thus
an ODE in the device states, integrated with the implicit trapezoidal rule and a simplified Newton
iteration on a factorised iteration matrix, refreshed when the iteration's contraction rate shows
it outdated and moved with the power-factor references (:func:`integrate`: a second-order
predictor, the network's warm start moved with the DGs' source currents).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# device types
SYNC5 = 0
SYNC2 = 1
INVERTER = 2

# state columns
NX = 7
X_DELTA, X_OMEGA, X_EQT, X_EQS, X_EDS, X_PM, X_XI = range(NX)
X_P, X_Q = 0, 1  # inverter reuses the first two columns

# parameter columns
(P_SM, P_RA, P_XD, P_XQ, P_XDT, P_XDS, P_TD0T, P_TD0S, P_TQ0S, P_H, P_D, P_TPM, P_KP, P_KI,
 P_EFDMIN, P_EFDMAX, P_EMAG, P_TP, P_TQ, P_IMAX, P_QLIM, P_QUEL) = range(22)
NPAR = 22

# input columns
U_PREF, U_QREF, U_KPF, U_QMODE, U_ONLINE = range(5)
NU = 5

# auxiliary output columns (machine base)
A_P, A_Q, A_EFD, A_TE, A_VM = range(5)
NAUX = 5

# load parameter columns: v0, i_p, p_p, i_q, p_q, exponent_p, exponent_q
L_V0, L_IP, L_PP, L_IQ, L_PQ, L_EP, L_EQ = range(7)
NLPAR = 7

# status codes
OK = 0
NET_DIVERGED = 1
NEWTON_FAILED = 2
LOST_SYNC = 3
NONFINITE = 4

WB = 2.0 * math.pi * 50.0

# The entry points called from Python release the GIL (``nogil=True``): independent plants can
# integrate in threads at once (the identification runs its held-out experiment beside the step
# experiments). They share nothing but read-only arrays.

# integrator memory between calls of :func:`integrate` (a float array of length NHIST)
H_PREV_OK, H_PREV_H, H_REFRESH, H_SINCE = range(4)
NHIST = 4

THETA_REFRESH = 1e-2
"""Contraction rate of the simplified Newton iteration (an update over the previous one) above
which :func:`integrate` asks for a new iteration matrix. With the matrix moved along with the
power-factor references (:func:`reference_jacobian_update`) the rate stays near 1e-4; 1e-2 (the
order of Hairer & Wanner's RADAU5 threshold, *Solving ODEs II*, IV.8, 1e-3) refreshes a handful of
times per 800-s run, and the iteration counts are within 2 % of refreshing at 1e-3 (measured on the
reproduction's twelve runs)."""
MIN_STEPS_BETWEEN_REFRESHES = 25
"""Steps (0.5 s at h = 0.02 s) an iteration matrix is kept at least, so that a rate that stays high
for reasons other than an outdated matrix cannot make every step pay for a new one."""


@njit(cache=True)
def _nonlinear_currents(vj, ityp, par, u, x, jdg, ld_j, ld_s0, ld_par, inj):
    """Currents (system p.u.) of the voltage-dependent loads and inverters at buses J."""
    inj[:] = 0.0
    for k in range(ld_j.shape[0]):
        v = vj[ld_j[k]]
        vm = abs(v)
        r = vm / ld_par[k, L_V0]
        # the exponential part only where it has a share (pow dominates this loop's cost; the
        # default loads have none: constant-current P, constant-impedance Q)
        fp = ld_par[k, L_IP] * r
        if ld_par[k, L_PP] != 0.0:
            fp += ld_par[k, L_PP] * r ** ld_par[k, L_EP]
        fq = ld_par[k, L_IQ] * r
        if ld_par[k, L_PQ] != 0.0:
            fq += ld_par[k, L_PQ] * r ** ld_par[k, L_EQ]
        p = ld_s0[k].real * fp
        q = ld_s0[k].imag * fq
        inj[ld_j[k]] -= (p - 1j * q) / np.conj(v)
    for i in range(ityp.shape[0]):
        if ityp[i] != INVERTER or u[i, U_ONLINE] < 0.5:
            continue
        v = vj[jdg[i]]
        vm = abs(v)
        ip = x[i, X_P] / vm
        iq = -x[i, X_Q] / vm
        imax = par[i, P_IMAX]
        if ip > imax:
            ip = imax
        elif ip < -imax:
            ip = -imax
        iqmax = math.sqrt(max(imax * imax - ip * ip, 0.0))
        if iq > iqmax:
            iq = iqmax
        elif iq < -iqmax:
            iq = -iqmax
        inj[jdg[i]] += (ip + 1j * iq) * (v / vm) * par[i, P_SM]


@njit(cache=True)
def _machine_source(typ, xi, pi, ymi):
    """Norton current (system p.u.) of one online synchronous machine (0 for an inverter)."""
    if typ == SYNC5:
        e = (xi[X_EDS] + 1j * xi[X_EQS]) * np.exp(1j * (xi[X_DELTA] - 0.5 * math.pi))
        return e * ymi
    if typ == SYNC2:
        return pi[P_EMAG] * np.exp(1j * xi[X_DELTA]) * ymi
    return 0.0j


@njit(cache=True)
def _source_currents(x, ityp, par, u, jdg, ymach, nj):
    """Norton currents (system p.u.) of the synchronous machines at buses J."""
    src = np.zeros(nj, dtype=np.complex128)
    for i in range(ityp.shape[0]):
        if u[i, U_ONLINE] < 0.5:
            continue
        src[jdg[i]] += _machine_source(ityp[i], x[i], par[i], ymach[i])
    return src


@njit(cache=True, nogil=True)
def injection_currents(x, ityp, par, u, jdg, ymach, ld_j, ld_s0, ld_par, vj):
    """Total current injection (system p.u.) at buses J for states ``x`` and voltages ``vj``."""
    nj = vj.shape[0]
    inj = np.zeros(nj, dtype=np.complex128)
    _nonlinear_currents(vj, ityp, par, u, x, jdg, ld_j, ld_s0, ld_par, inj)
    return _source_currents(x, ityp, par, u, jdg, ymach, nj) + inj


@njit(cache=True, nogil=True)
def solve_network(x, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vj, tol, max_iter):
    """Voltages at buses J for device states ``x`` (warm start and result in ``vj``).

    Returns the number of iterations, or ``-1`` if the iteration did not converge.
    """
    nj = vj.shape[0]
    src = _source_currents(x, ityp, par, u, jdg, ymach, nj)
    inj = np.zeros(nj, dtype=np.complex128)
    for it in range(1, max_iter + 1):
        _nonlinear_currents(vj, ityp, par, u, x, jdg, ld_j, ld_s0, ld_par, inj)
        tot = src + inj
        err = 0.0
        for a in range(nj):
            acc = vbj[a]
            for b in range(nj):
                acc += zjj[a, b] * tot[b]
            d = abs(acc - vj[a])
            if d > err:
                err = d
            vj[a] = acc
        if not math.isfinite(err):
            return -1
        if err < tol:
            return it
    return -1


@njit(cache=True, nogil=True)
def rhs(x, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vj, dx, aux, net_tol):
    """Right-hand side ``dx = f(x)``; fills ``aux`` (P, Q, Efd, Te, |V| per DG). Returns status."""
    it = solve_network(x, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vj, net_tol, 200)
    if it < 0:
        return NET_DIVERGED
    dx[:, :] = 0.0
    for i in range(ityp.shape[0]):
        v = vj[jdg[i]]
        aux[i, A_VM] = abs(v)
        if u[i, U_ONLINE] < 0.5:
            aux[i, A_P] = 0.0
            aux[i, A_Q] = 0.0
            aux[i, A_TE] = 0.0
            continue
        sm = par[i, P_SM]
        if ityp[i] == SYNC5 or ityp[i] == SYNC2:
            rot = np.exp(1j * (x[i, X_DELTA] - 0.5 * math.pi))
            if ityp[i] == SYNC5:
                e = (x[i, X_EDS] + 1j * x[i, X_EQS]) * rot
            else:
                e = par[i, P_EMAG] * np.exp(1j * x[i, X_DELTA])
            cur = (e - v) * ymach[i] / sm  # machine base
            s = v * np.conj(cur)
            aux[i, A_P] = s.real
            aux[i, A_Q] = s.imag
            te = (e * np.conj(cur)).real
            aux[i, A_TE] = te
            dw = x[i, X_OMEGA] - 1.0
            dx[i, X_DELTA] = WB * dw
            dx[i, X_OMEGA] = (x[i, X_PM] - te - par[i, P_D] * dw) / (2.0 * par[i, P_H])
            dx[i, X_PM] = (u[i, U_PREF] - x[i, X_PM]) / par[i, P_TPM]
            if ityp[i] == SYNC5:
                idq = cur / rot
                i_d = idq.real
                i_q = idq.imag
                qref = u[i, U_QREF] if u[i, U_QMODE] < 0.5 else -u[i, U_KPF] * s.real
                if par[i, P_QLIM] > 0.5:
                    # the rating's circle at the unit's active-power output (its prime mover's
                    # power, not the electrical power less the losses its own current causes)
                    pm = x[i, X_PM]
                    qcap = math.sqrt(max(1.0 - pm * pm, 0.0))
                    qref = min(max(qref, max(-qcap, par[i, P_QUEL])), qcap)
                err = qref - s.imag
                efd_u = x[i, X_XI] + par[i, P_KP] * err
                efd = min(max(efd_u, par[i, P_EFDMIN]), par[i, P_EFDMAX])
                aux[i, A_EFD] = efd
                windup = (efd_u > par[i, P_EFDMAX] and err > 0.0) or (
                    efd_u < par[i, P_EFDMIN] and err < 0.0
                )
                dx[i, X_XI] = 0.0 if windup else par[i, P_KI] * err
                xdt = par[i, P_XDT]
                xds = par[i, P_XDS]
                dx[i, X_EQT] = (efd - x[i, X_EQT] - (par[i, P_XD] - xdt) * i_d) / par[i, P_TD0T]
                dx[i, X_EQS] = (x[i, X_EQT] - x[i, X_EQS] - (xdt - xds) * i_d) / par[i, P_TD0S]
                dx[i, X_EDS] = (-x[i, X_EDS] + (par[i, P_XQ] - xds) * i_q) / par[i, P_TQ0S]
            else:
                aux[i, A_EFD] = par[i, P_EMAG]
        else:  # inverter: what it injects after the current limit
            vm = abs(v)
            ip = x[i, X_P] / vm
            iq = -x[i, X_Q] / vm
            imax = par[i, P_IMAX]
            ip = min(max(ip, -imax), imax)
            iqm = math.sqrt(max(imax * imax - ip * ip, 0.0))
            iq = min(max(iq, -iqm), iqm)
            aux[i, A_P] = ip * vm
            aux[i, A_Q] = -iq * vm
            aux[i, A_TE] = ip * vm
            aux[i, A_EFD] = 0.0
            qref = u[i, U_QREF] if u[i, U_QMODE] < 0.5 else -u[i, U_KPF] * x[i, X_P]
            dx[i, X_P] = (u[i, U_PREF] - x[i, X_P]) / par[i, P_TP]
            dx[i, X_Q] = (qref - x[i, X_Q]) / par[i, P_TQ]
    for i in range(ityp.shape[0]):
        for k in range(NX):
            if not math.isfinite(dx[i, k]):
                return NONFINITE
    return OK


@njit(cache=True, nogil=True)
def jacobian(x, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vj, net_tol, eps):
    """Finite-difference Jacobian of the flattened right-hand side (n_dg*NX square).

    Returns ``(jac, dp)``: ``dp[i, :]`` is the derivative of DG ``i``'s terminal active power
    (machine base) with respect to the flattened states, which is what a change of a
    power-factor reference scales in the AVR rows (:func:`reference_jacobian_update`).
    """
    nd = x.shape[0]
    n = nd * NX
    jac = np.zeros((n, n))
    dp = np.zeros((nd, n))
    f0 = np.zeros((nd, NX))
    f1 = np.zeros((nd, NX))
    aux0 = np.zeros((nd, NAUX))
    aux = np.zeros((nd, NAUX))
    vwork = vj.copy()
    rhs(x, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vwork, f0, aux0, net_tol)
    xp = x.copy()
    for i in range(nd):
        for k in range(NX):
            h = eps * max(1.0, abs(x[i, k]))
            xp[i, k] = x[i, k] + h
            vwork[:] = vj
            rhs(xp, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vwork, f1, aux,
                net_tol)
            xp[i, k] = x[i, k]
            col = i * NX + k
            for a in range(nd):
                dp[a, col] = (aux[a, A_P] - aux0[a, A_P]) / h
                for b in range(NX):
                    jac[a * NX + b, col] = (f1[a, b] - f0[a, b]) / h
    return jac, dp


@njit(cache=True, nogil=True)
def reference_jacobian_update(jac, dp, ityp, par, dkpf):
    """Move ``jac`` (in place) to new power-factor references: ``dkpf[i]`` is the change of DG
    ``i``'s effective ``kpf`` (0 in Q mode) since ``jac`` was evaluated.

    In pf mode ``Qref = -kpf P``: the AVR integrator (``Ki (Qref - Q)``) and, through the field
    voltage ``xi + Kp (Qref - Q)``, ``e'q`` depend on ``kpf`` linearly, through ``dP/dx``; an
    inverter's ``q`` row through its own ``p``. Exact while the field voltage is within its
    limits (otherwise the Newton iteration's rate shows it and the matrix is refreshed).
    """
    n = jac.shape[1]
    for i in range(ityp.shape[0]):
        d = dkpf[i]
        if d == 0.0:
            continue
        if ityp[i] == SYNC5:
            r_xi = i * NX + X_XI
            r_eq = i * NX + X_EQT
            cxi = par[i, P_KI] * d
            ceq = par[i, P_KP] / par[i, P_TD0T] * d
            for c in range(n):
                jac[r_xi, c] -= cxi * dp[i, c]
                jac[r_eq, c] -= ceq * dp[i, c]
        elif ityp[i] == INVERTER:
            jac[i * NX + X_Q, i * NX + X_P] -= d / par[i, P_TQ]


@njit(cache=True, nogil=True)
def network_response(x, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vj, net_tol,
                     eps):
    """Linear response of the voltages at buses J to each DG's injection, for warm starts.

    ``resp[i, 0, :]`` and ``resp[i, 1, :]``: change of ``V_J`` (system p.u.) per unit real and
    per unit imaginary change of a synchronous machine's Norton current (system p.u.), or per
    unit change of an inverter's ``p`` and ``q`` state. It includes the voltage dependence of the
    loads and inverters (the network is linear in the Norton currents otherwise), so
    ``V_J(x') ~ V_J(x) + resp . (I_src(x') - I_src(x))`` holds to second order in the voltage
    change whatever the angles do (:func:`_predict_voltages`). By forward differences of
    :func:`solve_network` (two solutions per DG, from the warm start ``vj``); zero for offline
    DGs.
    """
    nd = x.shape[0]
    nj = vj.shape[0]
    resp = np.zeros((nd, 2, nj), dtype=np.complex128)
    v0 = vj.copy()
    solve_network(x, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, v0, net_tol, 200)
    vw = np.empty(nj, dtype=np.complex128)
    dv = np.empty((2, nj), dtype=np.complex128)
    dc = np.zeros(2, dtype=np.complex128)
    xp = x.copy()
    pp = par.copy()
    for i in range(nd):
        if u[i, U_ONLINE] < 0.5:
            continue
        c0 = _machine_source(ityp[i], x[i], par[i], ymach[i])
        for m in range(2):
            # two perturbations whose source changes are independent over the reals
            if ityp[i] == INVERTER:
                k = X_P if m == 0 else X_Q
                hh = eps * max(1.0, abs(x[i, k]))
                xp[i, k] += hh
            elif ityp[i] == SYNC5:
                k = X_EDS if m == 0 else X_EQS
                hh = eps * max(1.0, abs(x[i, k]))
                xp[i, k] += hh
            elif m == 0:  # SYNC2: the EMF magnitude, then the angle
                hh = eps * max(1.0, abs(par[i, P_EMAG]))
                pp[i, P_EMAG] += hh
            else:
                hh = eps
                xp[i, X_DELTA] += hh
            vw[:] = v0
            solve_network(xp, ityp, pp, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vw,
                          net_tol, 200)
            if ityp[i] == INVERTER:
                dc[m] = hh if m == 0 else 1j * hh  # coordinates: (dp, dq) as (re, im)
            else:
                dc[m] = _machine_source(ityp[i], xp[i], pp[i], ymach[i]) - c0
            for a in range(nj):
                dv[m, a] = vw[a] - v0[a]
            xp[i, :] = x[i, :]
            pp[i, :] = par[i, :]
        # dv_m = Re(dc_m) resp0 + Im(dc_m) resp1: a 2x2 real system per DG
        a11, a12 = dc[0].real, dc[0].imag
        a21, a22 = dc[1].real, dc[1].imag
        det = a11 * a22 - a12 * a21
        if det == 0.0 or not math.isfinite(det):
            continue
        for a in range(nj):
            resp[i, 0, a] = (a22 * dv[0, a] - a12 * dv[1, a]) / det
            resp[i, 1, a] = (-a21 * dv[0, a] + a11 * dv[1, a]) / det
    return resp


PREDICT_MIN_MOVE = 1e-12
"""State change (p.u., rad) below which :func:`_predict_voltages` leaves a DG out: its effect on
the voltages is far below the network tolerance, and a resting plant pays nothing."""


@njit(cache=True)
def _predict_voltages(resp, x_new, x_old, src_old, vj, ityp, par, u, ymach):
    """Move ``vj``, the network solution at states ``x_old``, towards the one at ``x_new``
    (:func:`network_response`): the warm start of the next network solution.

    ``src_old[i]`` is machine ``i``'s Norton current at ``x_old`` (updated to ``x_new`` for the
    machines that moved), so each call evaluates every moving machine's source once.
    """
    nj = vj.shape[0]
    if resp.shape[2] != nj:
        return
    for i in range(x_new.shape[0]):
        if u[i, U_ONLINE] < 0.5:
            continue
        if ityp[i] == INVERTER:
            c0 = x_new[i, X_P] - x_old[i, X_P]
            c1 = x_new[i, X_Q] - x_old[i, X_Q]
            if max(abs(c0), abs(c1)) < PREDICT_MIN_MOVE:
                continue
        else:
            moved = abs(x_new[i, X_DELTA] - x_old[i, X_DELTA])
            if ityp[i] == SYNC5:
                moved = max(moved, abs(x_new[i, X_EDS] - x_old[i, X_EDS]),
                            abs(x_new[i, X_EQS] - x_old[i, X_EQS]))
            if moved < PREDICT_MIN_MOVE:
                continue
            c = _machine_source(ityp[i], x_new[i], par[i], ymach[i])
            dc = c - src_old[i]
            src_old[i] = c
            c0 = dc.real
            c1 = dc.imag
        for a in range(nj):
            vj[a] += c0 * resp[i, 0, a] + c1 * resp[i, 1, a]


@njit(cache=True, nogil=True)
def integrate(x, t0, t1, h, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vj, minv,
              f_n, aux, net_tol, newton_tol, max_newton, resp, f_prev, hist):
    """Trapezoidal integration of ``x`` from ``t0`` to ``t1`` with steps of at most ``h``.

    ``minv`` is the inverse of the iteration matrix ``I - h/2 J`` for the step ``h``; ``f_n`` holds
    ``f(x)`` at ``t0`` on entry and at the reached time on exit. Returns
    ``(status, t_reached, worst_dg, newton_iterations, steps)``; on a failed step ``x`` is left at
    the last accepted point.

    Each step solves the trapezoidal equations ``x1 - x0 - h/2 (f(x0) + f(x1)) = 0`` by simplified
    Newton iterations on ``minv`` until an update is below ``newton_tol``, every evaluation of
    ``f`` with its network solved to ``net_tol`` (the same tests as ever); what makes a step
    cheap:

    * predictor: second-order extrapolation ``x0 + h (f0 + h/(2 h_prev) (f0 - f_prev))`` when
      the previous step is continuous with this one (``hist[H_PREV_OK]``: no event, reference
      or network change in between; set here, cleared by the caller), explicit Euler otherwise;
    * the network's warm start is moved with the DGs' source currents (``resp``,
      :func:`network_response`; an empty array: warm start from the last solution), so the
      fixed point usually converges in one or two sweeps instead of four to six.

    When an iteration contracts by less than :data:`THETA_REFRESH` (update over the previous
    update) the call sets ``hist[H_REFRESH]`` and returns early (status ``OK``, ``t_reached <
    t1``), for the caller to refresh ``minv`` and go on.
    """
    nd = x.shape[0]
    n = nd * NX
    t = t0
    total_newton = 0
    steps = 0
    xk = x.copy()
    xv = x.copy()  # the states at which vj is the network solution
    src_v = np.zeros(nd, dtype=np.complex128)  # the machines' sources at xv
    for i in range(nd):
        src_v[i] = _machine_source(ityp[i], x[i], par[i], ymach[i])
    fk = np.zeros((nd, NX))
    g = np.zeros(n)
    while t < t1 - 1e-12:
        hs = min(h, t1 - t)
        scale = hs / h  # a shorter last step: M ~ I - hs/2 J, corrected below by simple scaling
        second_order = hist[H_PREV_OK] > 0.5 and hist[H_PREV_H] >= 0.5 * hs
        r = 0.5 * hs / hist[H_PREV_H] if second_order else 0.0
        for a in range(nd):
            for b in range(NX):
                xk[a, b] = x[a, b] + hs * (f_n[a, b] + r * (f_n[a, b] - f_prev[a, b]))
        ok = False
        worst = 0
        d_prev = 0.0
        for it in range(max_newton):
            _predict_voltages(resp, xk, xv, src_v, vj, ityp, par, u, ymach)
            xv[:, :] = xk
            st = rhs(xk, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vj, fk, aux,
                     net_tol)
            total_newton += 1
            if st != OK:
                return st, t, 0, total_newton, steps
            for a in range(nd):
                for b in range(NX):
                    g[a * NX + b] = xk[a, b] - x[a, b] - 0.5 * hs * (f_n[a, b] + fk[a, b])
            d = np.dot(minv, g)
            dmax = 0.0
            for r in range(n):
                acc = d[r]
                if scale < 1.0:
                    # (I - s h/2 J)^-1 ~ s M^-1 + (1 - s) I for the short final step
                    acc = scale * acc + (1.0 - scale) * g[r]
                xk[r // NX, r % NX] -= acc
                if abs(acc) > dmax:
                    dmax = abs(acc)
                    worst = r // NX
            if dmax < newton_tol:
                ok = True
                break
            if (it > 0 and dmax > THETA_REFRESH * d_prev and scale == 1.0
                    and hist[H_SINCE] >= MIN_STEPS_BETWEEN_REFRESHES):
                hist[H_REFRESH] = 1.0  # contraction rate dmax / d_prev too slow
            d_prev = dmax
        if not ok:
            return NEWTON_FAILED, t, worst, total_newton, steps
        _predict_voltages(resp, xk, xv, src_v, vj, ityp, par, u, ymach)
        xv[:, :] = xk
        st = rhs(xk, ityp, par, u, zjj, vbj, jdg, ymach, ld_j, ld_s0, ld_par, vj, fk, aux,
                 net_tol)
        if st != OK:
            return st, t, 0, total_newton, steps
        for i in range(nd):
            if ityp[i] != INVERTER and u[i, U_ONLINE] > 0.5 and abs(xk[i, X_OMEGA] - 1.0) > 0.05:
                x[:, :] = xk
                return LOST_SYNC, t + hs, i, total_newton, steps
        f_prev[:, :] = f_n
        x[:, :] = xk
        f_n[:, :] = fk
        hist[H_PREV_OK] = 1.0
        hist[H_PREV_H] = hs
        hist[H_SINCE] += 1.0
        t += hs
        steps += 1
        if hist[H_REFRESH] > 0.5:
            break
    return OK, t, 0, total_newton, steps
