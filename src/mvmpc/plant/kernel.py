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
``Ynet_oo V_o = b_o + E_J (I_norton + I_nl(V_J))`` over the non-slack buses, with the machines'
Norton admittances and the loads' impedance part inside the sparse matrix ``Ynet_oo`` and the
injections at the buses ``J`` that carry a device. It is solved by a warm-started fixed-point
iteration (one sparse LU solve per iteration, :mod:`mvmpc.network.sparse_lu`) at every evaluation of
the right-hand side. The DAE is thus an ODE in the device states, integrated with the implicit
trapezoidal rule and a simplified Newton iteration on the iteration matrix ``I - h/2 J``, kept in
factored form (per-device blocks and one sparse LU of the network: :func:`newton_direction`),
refreshed when the iteration's contraction rate shows it outdated and moved with the power-factor
references (:func:`reference_block_update`); :func:`integrate` predicts each step to second order
and, on small networks, moves the network's warm start with the DGs' source currents
(:func:`network_response`). Every cost here grows with the number of buses and devices, not with
its square (the warm start's response, DGs x buses, is used only where it is cheaper than the
network solutions it saves: :mod:`mvmpc.plant.simulator`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mvmpc.network.sparse_lu import lu_solve, lu_solve_into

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
power-factor references (:func:`reference_block_update`) the rate stays near 1e-4; 1e-2 (the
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
        inj[ld_j[k]] += _load_current(vj[ld_j[k]], ld_s0[k], ld_par[k])
    for i in range(ityp.shape[0]):
        if ityp[i] != INVERTER or u[i, U_ONLINE] < 0.5:
            continue
        inj[jdg[i]] += _inverter_current(vj[jdg[i]], x, par, i)


@njit(cache=True)
def _load_current(v, s0, lp):
    """Current (system p.u., injected) of one load's non-impedance part at voltage ``v``."""
    vm = abs(v)
    r = vm / lp[L_V0]
    # the exponential part only where it has a share (pow dominates this loop's cost; the
    # default loads have none: constant-current P, constant-impedance Q)
    fp = lp[L_IP] * r
    if lp[L_PP] != 0.0:
        fp += lp[L_PP] * r ** lp[L_EP]
    fq = lp[L_IQ] * r
    if lp[L_PQ] != 0.0:
        fq += lp[L_PQ] * r ** lp[L_EQ]
    return -(s0.real * fp - 1j * s0.imag * fq) / np.conj(v)


@njit(cache=True)
def _inverter_current(v, x, par, i):
    """Current (system p.u.) online inverter ``i`` injects at its terminal voltage ``v``."""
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
    return (ip + 1j * iq) * (v / vm) * par[i, P_SM]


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
def _source_currents_into(x, ityp, par, u, jdg, ymach, src):
    """Norton currents (system p.u.) of the synchronous machines at buses J, into ``src``."""
    src[:] = 0.0
    for i in range(ityp.shape[0]):
        if u[i, U_ONLINE] < 0.5:
            continue
        src[jdg[i]] += _machine_source(ityp[i], x[i], par[i], ymach[i])


@njit(cache=True)
def _source_currents(x, ityp, par, u, jdg, ymach, nj):
    """Norton currents (system p.u.) of the synchronous machines at buses J."""
    src = np.zeros(nj, dtype=np.complex128)
    _source_currents_into(x, ityp, par, u, jdg, ymach, src)
    return src


@njit(cache=True)
def _device_current(i, ityp, x, par, u, ymach, v):
    """Current (system p.u.) DG ``i`` injects into the network equation at terminal voltage
    ``v``: the Norton source of a machine (its admittance is in the network matrix) or an
    inverter's current; 0 offline."""
    if u[i, U_ONLINE] < 0.5:
        return 0.0j
    if ityp[i] == INVERTER:
        return _inverter_current(v, x, par, i)
    return _machine_source(ityp[i], x[i], par[i], ymach[i])


@njit(cache=True, nogil=True)
def injection_currents(x, ityp, par, u, jdg, ymach, ld_j, ld_s0, ld_par, vj):
    """Total current injection (system p.u.) at buses J for states ``x`` and voltages ``vj``."""
    nj = vj.shape[0]
    inj = np.zeros(nj, dtype=np.complex128)
    _nonlinear_currents(vj, ityp, par, u, x, jdg, ld_j, ld_s0, ld_par, inj)
    return _source_currents(x, ityp, par, u, jdg, ymach, nj) + inj


@njit(cache=True, nogil=True)
def bus_voltages(net, tot):
    """Voltages at the non-slack buses (system p.u.) for the injections ``tot`` at buses J:
    ``V_o = Ynet_oo^-1 (b_o + E_J tot)``."""
    lu, b_o, jo, _ = net
    rhs_ = b_o.copy()
    for a in range(jo.shape[0]):
        rhs_[jo[a]] += tot[a]
    return lu_solve(lu, rhs_)


@njit(cache=True, nogil=True)
def solve_network(x, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vj, tol, max_iter):
    """Voltages at buses J for device states ``x`` (warm start and result in ``vj``).

    ``net = (lu, b_o, jo, ws)``: the sparse LU factors of the network matrix ``Ynet_oo`` of the
    non-slack buses (lines, transformers, shunts, the loads' impedance part and the machines'
    Norton admittances), the slack buses' contribution ``b_o = -Y_os V_s``, the positions of
    the buses J among the non-slack buses and scratch arrays ``ws = (src, inj, rhs, work, vo)``
    (J, J, and three of the non-slack buses' length). Every iteration is one sparse solve,
    ``V_o = Ynet_oo^-1 (b_o + E_J (I_source + I_nl(V_J)))``.

    Returns the number of iterations, or ``-1`` if the iteration did not converge.
    """
    lu, b_o, jo, ws = net
    src, inj, rhs_, work, vo = ws
    nj = vj.shape[0]
    no = b_o.shape[0]
    _source_currents_into(x, ityp, par, u, jdg, ymach, src)
    for it in range(1, max_iter + 1):
        _nonlinear_currents(vj, ityp, par, u, x, jdg, ld_j, ld_s0, ld_par, inj)
        for r in range(no):
            rhs_[r] = b_o[r]
        for a in range(nj):
            rhs_[jo[a]] += src[a] + inj[a]
        lu_solve_into(lu, rhs_, work, vo)
        err = 0.0
        for a in range(nj):
            acc = vo[jo[a]]
            d = abs(acc - vj[a])
            if d > err:
                err = d
            vj[a] = acc
        if not math.isfinite(err):
            return -1
        if err < tol:
            return it
    return -1


@njit(cache=True)
def _device_rhs(i, ityp, x, par, u, ymach, v, dx, aux):
    """Derivatives ``dx[i]`` and outputs ``aux[i]`` (P, Q, Efd, Te, |V|) of DG ``i`` at
    terminal voltage ``v`` (all on the machine base)."""
    for k in range(NX):
        dx[i, k] = 0.0
    aux[i, A_VM] = abs(v)
    if u[i, U_ONLINE] < 0.5:
        aux[i, A_P] = 0.0
        aux[i, A_Q] = 0.0
        aux[i, A_TE] = 0.0
        return
    typ = ityp[i]
    sm = par[i, P_SM]
    if typ == SYNC5 or typ == SYNC2:
        rot = np.exp(1j * (x[i, X_DELTA] - 0.5 * math.pi))
        if typ == SYNC5:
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
        if typ == SYNC5:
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


@njit(cache=True, nogil=True)
def rhs(x, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vj, dx, aux, net_tol):
    """Right-hand side ``dx = f(x)``; fills ``aux`` (P, Q, Efd, Te, |V| per DG). Returns status."""
    it = solve_network(x, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vj, net_tol, 200)
    if it < 0:
        return NET_DIVERGED
    for i in range(ityp.shape[0]):
        _device_rhs(i, ityp, x, par, u, ymach, vj[jdg[i]], dx, aux)
    for i in range(ityp.shape[0]):
        for k in range(NX):
            if not math.isfinite(dx[i, k]):
                return NONFINITE
    return OK


@njit(cache=True, nogil=True)
def local_blocks(x, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vj, net_tol, eps):
    """The device parts of the Jacobian of the DAE, by forward differences device by device.

    With the network equation ``G(x, V) = Ynet V - b - E (I_dev(x, V) + I_load(V)) = 0`` and
    each DG's ``dx_i/dt = f_i(x_i, V_i)``, every derivative below involves one device and its
    own terminal voltage only (voltages as real pairs ``(Re V, Im V)``, currents likewise).
    ``vj`` is the warm start; the network is first solved at ``x`` (on a copy).

    Returns
    -------
    fx : (nd, NX, NX)  ``df_i/dx_i``
    fv : (nd, NX, 2)   ``df_i/dV_i``
    ix : (nd, 2, NX)   ``dI_i/dx_i`` of the current DG ``i`` injects into the network equation
    iv : (nd, 2, 2)    ``dI_i/dV_i`` (inverters; 0 for machines, whose admittance is in Ynet)
    qx : (nd, NX), qv : (nd, 2)  derivatives of each DG's Q output (machine base)
    lv : (n_load_j, 2, 2)  ``dI_load/dV`` of the loads' non-impedance part
    px : (nd, NX), pv : (nd, 2)  derivatives of each DG's P output (machine base): what a change
        of a power-factor reference scales in the AVR rows (:func:`reference_block_update`)
    """
    nd = x.shape[0]
    vwork = vj.copy()
    f0 = np.zeros((nd, NX))
    aux0 = np.zeros((nd, NAUX))
    rhs(x, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vwork, f0, aux0, net_tol)
    fx = np.zeros((nd, NX, NX))
    fv = np.zeros((nd, NX, 2))
    ix = np.zeros((nd, 2, NX))
    iv = np.zeros((nd, 2, 2))
    qx = np.zeros((nd, NX))
    qv = np.zeros((nd, 2))
    px = np.zeros((nd, NX))
    pv = np.zeros((nd, 2))
    xs = x.copy()
    f1 = np.zeros((nd, NX))
    a1 = np.zeros((nd, NAUX))
    for i in range(nd):
        v = vwork[jdg[i]]
        c0 = _device_current(i, ityp, xs, par, u, ymach, v)
        for k in range(NX):
            hk = eps * max(1.0, abs(x[i, k]))
            xs[i, k] = x[i, k] + hk
            _device_rhs(i, ityp, xs, par, u, ymach, v, f1, a1)
            c1 = _device_current(i, ityp, xs, par, u, ymach, v)
            xs[i, k] = x[i, k]
            for r in range(NX):
                fx[i, r, k] = (f1[i, r] - f0[i, r]) / hk
            ix[i, 0, k] = (c1 - c0).real / hk
            ix[i, 1, k] = (c1 - c0).imag / hk
            qx[i, k] = (a1[i, A_Q] - aux0[i, A_Q]) / hk
            px[i, k] = (a1[i, A_P] - aux0[i, A_P]) / hk
        hv = eps * max(1.0, abs(v))
        for m in range(2):
            dv = hv if m == 0 else 1j * hv
            _device_rhs(i, ityp, xs, par, u, ymach, v + dv, f1, a1)
            c1 = _device_current(i, ityp, xs, par, u, ymach, v + dv)
            for r in range(NX):
                fv[i, r, m] = (f1[i, r] - f0[i, r]) / hv
            iv[i, 0, m] = (c1 - c0).real / hv
            iv[i, 1, m] = (c1 - c0).imag / hv
            qv[i, m] = (a1[i, A_Q] - aux0[i, A_Q]) / hv
            pv[i, m] = (a1[i, A_P] - aux0[i, A_P]) / hv
    nl = ld_j.shape[0]
    lv = np.zeros((nl, 2, 2))
    for k in range(nl):
        v = vwork[ld_j[k]]
        c0 = _load_current(v, ld_s0[k], ld_par[k])
        hv = eps * max(1.0, abs(v))
        for m in range(2):
            dv = hv if m == 0 else 1j * hv
            c1 = _load_current(v + dv, ld_s0[k], ld_par[k])
            lv[k, 0, m] = (c1 - c0).real / hv
            lv[k, 1, m] = (c1 - c0).imag / hv
    return fx, fv, ix, iv, qx, qv, lv, px, pv


@njit(cache=True, nogil=True)
def reference_block_update(fx, fv, px, pv, ityp, par, dkpf):
    """Move the device blocks ``fx``, ``fv`` (in place, :func:`local_blocks`) to new
    power-factor references: ``dkpf[i]`` is the change of DG ``i``'s effective ``kpf`` (0 in Q
    mode) since they were evaluated.

    In pf mode ``Qref = -kpf P``: the AVR integrator (``Ki (Qref - Q)``) and, through the field
    voltage ``xi + Kp (Qref - Q)``, ``e'q`` depend on ``kpf`` linearly, through ``dP/dx_i`` and
    ``dP/dV_i`` (``px``, ``pv``); an inverter's ``q`` row through its own ``p``. Exact while the
    field voltage is within its limits (otherwise the Newton iteration's rate shows it and the
    matrix is refreshed).
    """
    for i in range(ityp.shape[0]):
        d = dkpf[i]
        if d == 0.0:
            continue
        if ityp[i] == SYNC5:
            cxi = par[i, P_KI] * d
            ceq = par[i, P_KP] / par[i, P_TD0T] * d
            for c in range(NX):
                fx[i, X_XI, c] -= cxi * px[i, c]
                fx[i, X_EQT, c] -= ceq * px[i, c]
            for m in range(2):
                fv[i, X_XI, m] -= cxi * pv[i, m]
                fv[i, X_EQT, m] -= ceq * pv[i, m]
        elif ityp[i] == INVERTER:
            fx[i, X_Q, X_P] -= d / par[i, P_TQ]


@njit(cache=True, nogil=True)
def newton_direction(nm, g, d):
    """``d = M^-1 g`` for the iteration matrix ``M = I - h/2 J`` of the trapezoidal rule.

    ``J`` is the Jacobian of the ODE in the device states with the network eliminated,
    ``J = f_x - f_V G_V^-1 G_x`` (:func:`local_blocks`; ``G_x = -E I_x``); ``M`` is never
    formed. ``nm = (ainv, bmat, cmat, s_lu, dgo, ws)`` holds per DG ``A_i^-1 = (I - h/2
    f_x,i)^-1``, ``B_i = h/2 A_i^-1 f_V,i`` and ``C_i = I_x,i A_i^-1``, the sparse LU of the
    real network matrix ``S = G_V + h/2 G_x A^-1 f_V`` (the network's own sparsity, one 2x2
    block per DG added on its diagonal), each DG's bus among the non-slack buses and three
    scratch vectors of the real network's size. Block elimination gives
    ``M^-1 g = A^-1 g + B w`` with ``S w = E C g``: one sparse solve.
    """
    ainv, bmat, cmat, s_lu, dgo, ws = nm
    rw, work, w = ws
    nd = g.shape[0]
    rw[:] = 0.0
    for i in range(nd):
        for a in range(NX):
            acc = 0.0
            for b in range(NX):
                acc += ainv[i, a, b] * g[i, b]
            d[i, a] = acc
        for r in range(2):
            acc = 0.0
            for b in range(NX):
                acc += cmat[i, r, b] * g[i, b]
            rw[2 * dgo[i] + r] += acc
    lu_solve_into(s_lu, rw, work, w)
    for i in range(nd):
        w0 = w[2 * dgo[i]]
        w1 = w[2 * dgo[i] + 1]
        for a in range(NX):
            d[i, a] += bmat[i, a, 0] * w0 + bmat[i, a, 1] * w1


@njit(cache=True)
def _copy_rows(dst, src):
    """``dst[:, :] = src`` for two arrays of one shape. An explicit loop: numba's array
    assignment carries a shape check whose error message compiles its string formatting, about
    3 s of every fresh compilation of the plant."""
    for a in range(dst.shape[0]):
        for b in range(dst.shape[1]):
            dst[a, b] = src[a, b]


@njit(cache=True, nogil=True)
def network_response(x, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vj, net_tol, eps):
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
    solve_network(x, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, v0, net_tol, 200)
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
            for a in range(nj):
                vw[a] = v0[a]
            solve_network(xp, ityp, pp, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vw, net_tol,
                          200)
            if ityp[i] == INVERTER:
                dc[m] = hh if m == 0 else 1j * hh  # coordinates: (dp, dq) as (re, im)
            else:
                dc[m] = _machine_source(ityp[i], xp[i], pp[i], ymach[i]) - c0
            for a in range(nj):
                dv[m, a] = vw[a] - v0[a]
            for c in range(x.shape[1]):
                xp[i, c] = x[i, c]
            for c in range(par.shape[1]):
                pp[i, c] = par[i, c]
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
def integrate(x, t0, t1, h, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vj, nm,
              f_n, aux, net_tol, newton_tol, max_newton, resp, f_prev, hist):
    """Trapezoidal integration of ``x`` from ``t0`` to ``t1`` with steps of at most ``h``.

    ``nm`` is the iteration matrix ``I - h/2 J`` for the step ``h`` in the factored form of
    :func:`newton_direction`; ``f_n`` holds ``f(x)`` at ``t0`` on entry and at the reached time
    on exit. Returns ``(status, t_reached, worst_dg, newton_iterations, steps)``; on a failed
    step ``x`` is left at the last accepted point.

    Each step solves the trapezoidal equations ``x1 - x0 - h/2 (f(x0) + f(x1)) = 0`` by simplified
    Newton iterations on ``nm`` until an update is below ``newton_tol``, every evaluation of
    ``f`` with its network solved to ``net_tol`` (the same tests as ever); what makes a step
    cheap:

    * predictor: second-order extrapolation ``x0 + h (f0 + h/(2 h_prev) (f0 - f_prev))`` when
      the previous step is continuous with this one (``hist[H_PREV_OK]``: no event, reference
      or network change in between; set here, cleared by the caller), explicit Euler otherwise;
    * the network's warm start is moved with the DGs' source currents (``resp``,
      :func:`network_response`; an empty array: warm start from the last solution);
    * no evaluation at the accepted point: its derivative is the last evaluation's corrected by
      the update, ``f(x1) = f(x1 + d) - J d`` with the iteration matrix's ``J d = (2/h) (d -
      g)`` (``g`` the residual the update ``d`` solved for), which is what the trapezoidal
      equations give at ``x1``. Its error, the iteration matrix's error times ``d``, moves the
      next step by the Newton iteration's own order (tested: a busy run against the same run
      converged to 1e-13). The call ends with one evaluation at the reached state, so the
      network solution and the outputs read there (measurements) are exactly those of the state.

    When an iteration contracts by less than :data:`THETA_REFRESH` (update over the previous
    update) the call sets ``hist[H_REFRESH]`` and returns early (status ``OK``, ``t_reached <
    t1``), for the caller to refresh ``nm`` and go on.
    """
    nd = x.shape[0]
    t = t0
    total_newton = 0
    steps = 0
    xk = x.copy()
    xv = x.copy()  # the states at which vj is the network solution
    src_v = np.zeros(nd, dtype=np.complex128)  # the machines' sources at xv
    for i in range(nd):
        src_v[i] = _machine_source(ityp[i], x[i], par[i], ymach[i])
    fk = np.zeros((nd, NX))
    g = np.zeros((nd, NX))
    dk = np.zeros((nd, NX))
    stale = False  # vj and aux are not yet those of x (the last step took f from its update)
    while t < t1 - 1e-12:
        hs = min(h, t1 - t)
        scale = hs / h  # a shorter last step: M ~ I - hs/2 J, corrected below by simple scaling
        second_order = hist[H_PREV_OK] > 0.5 and hist[H_PREV_H] >= 0.5 * hs
        r2 = 0.5 * hs / hist[H_PREV_H] if second_order else 0.0
        for a in range(nd):
            for b in range(NX):
                xk[a, b] = x[a, b] + hs * (f_n[a, b] + r2 * (f_n[a, b] - f_prev[a, b]))
        ok = False
        worst = 0
        d_prev = 0.0
        for it in range(max_newton):
            _predict_voltages(resp, xk, xv, src_v, vj, ityp, par, u, ymach)
            _copy_rows(xv, xk)
            st = rhs(xk, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vj, fk, aux,
                     net_tol)
            total_newton += 1
            if st != OK:
                return st, t, 0, total_newton, steps
            for a in range(nd):
                for b in range(NX):
                    g[a, b] = xk[a, b] - x[a, b] - 0.5 * hs * (f_n[a, b] + fk[a, b])
            newton_direction(nm, g, dk)
            dmax = 0.0
            for a in range(nd):
                for b in range(NX):
                    acc = dk[a, b]
                    if scale < 1.0:
                        # (I - s h/2 J)^-1 ~ s M^-1 + (1 - s) I for the short final step
                        acc = scale * acc + (1.0 - scale) * g[a, b]
                    xk[a, b] -= acc
                    if abs(acc) > dmax:
                        dmax = abs(acc)
                        worst = a
            if dmax < newton_tol:
                ok = True
                break
            if (it > 0 and dmax > THETA_REFRESH * d_prev and scale == 1.0
                    and hist[H_SINCE] >= MIN_STEPS_BETWEEN_REFRESHES):
                hist[H_REFRESH] = 1.0  # contraction rate dmax / d_prev too slow
            d_prev = dmax
        if not ok:
            return NEWTON_FAILED, t, worst, total_newton, steps
        if scale == 1.0:
            # f at the accepted point from the last evaluation, f(xk + d) - J d with the
            # iteration matrix's J d = (2/h) (d - g): no further network solution
            c2 = 2.0 / hs
            for a in range(nd):
                for b in range(NX):
                    fk[a, b] -= c2 * (dk[a, b] - g[a, b])
            stale = True
        else:
            _predict_voltages(resp, xk, xv, src_v, vj, ityp, par, u, ymach)
            _copy_rows(xv, xk)
            st = rhs(xk, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vj, fk, aux,
                     net_tol)
            if st != OK:
                return st, t, 0, total_newton, steps
            stale = False
        for i in range(nd):
            if ityp[i] != INVERTER and u[i, U_ONLINE] > 0.5 and abs(xk[i, X_OMEGA] - 1.0) > 0.05:
                _copy_rows(x, xk)
                return LOST_SYNC, t + hs, i, total_newton, steps
        _copy_rows(f_prev, f_n)
        _copy_rows(x, xk)
        _copy_rows(f_n, fk)
        hist[H_PREV_OK] = 1.0
        hist[H_PREV_H] = hs
        hist[H_SINCE] += 1.0
        t += hs
        steps += 1
        if hist[H_REFRESH] > 0.5:
            break
    if stale:
        # the network, the outputs and f exactly at the reached point, for what is read there
        _predict_voltages(resp, x, xv, src_v, vj, ityp, par, u, ymach)
        st = rhs(x, ityp, par, u, net, jdg, ymach, ld_j, ld_s0, ld_par, vj, f_n, aux, net_tol)
        if st != OK:
            return st, t, 0, total_newton, steps
    return OK, t, 0, total_newton, steps
