"""Compiled per-sample arithmetic of :class:`~mvmpc.plant.quasi_static.QuasiStaticPlant`.

A day-long study samples the quasi-static plant 43,200 times; each sample's work is a few small
array operations per DG and load (eight DGs, thirty loads on the benchmark), whose numpy call
overhead was most of the plant's time (the compiled power flow itself about a tenth of a
sample). Each kernel here does one of those jobs in one call, with the same floating-point
operations in the same order as the numpy expressions it replaces, so the plant's trajectories
are bit for bit the ones of those expressions (``tests/plant/test_quasi_static_kernels.py``).
The losses, which both plants record, are :func:`mvmpc.plant.common.losses_kernel`.

Units as in the plant: MW and Mvar for the DGs, system p.u. for the network.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def propagate_lags(h, ep, eq, online, tp, tq, p, q, p_ref, q_ref, kpf, pf_mode, capability,
                   sn, q_uel):  # pragma: no cover - compiled
    """Exact solution of every online DG's P and Q lags over ``h`` seconds, in place.

    ``ep = exp(-h / tp)`` and ``eq = exp(-h / tq)`` per DG (numpy's, from the caller). P follows
    ``p_ref``; Q follows ``q_ref`` (Q mode) or ``-kpf P(t)`` (pf mode, the closed form of the
    cascade), clipped to the rating's circle and the under-excitation limit when ``capability``.
    """
    for i in range(p.shape[0]):
        if not online[i]:
            continue
        p0, q0, pr, k = p[i], q[i], p_ref[i], kpf[i]
        d = p0 - pr
        p1 = pr + d * ep[i]
        if pf_mode[i]:
            dt = tp[i] - tq[i]
            if abs(dt) < 1e-9 * tq[i]:
                q1 = -k * pr + (q0 + k * pr) * eq[i] - k * d * (h / tq[i]) * eq[i]
            else:
                a = -k * d * tp[i] / dt
                q1 = -k * pr + a * ep[i] + (q0 + k * pr - a) * eq[i]
        else:
            q1 = q_ref[i] + (q0 - q_ref[i]) * eq[i]
        if capability:
            cap = math.sqrt(max(sn[i] * sn[i] - p1 * p1, 0.0))
            q1 = min(max(q1, max(-cap, q_uel[i])), cap)
        p[i] = p1
        q[i] = q1


@njit(cache=True, nogil=True)
def dg_injections(online, p, q, base, bus, n_bus):  # pragma: no cover - compiled
    """Every bus's injection by the online DGs (system p.u.): ``np.add.at(s, bus,
    np.where(online, p + 1j q, 0) / base)`` with the same operations (numpy divides a complex
    by a real as a complex, Smith's way: a product with ``1 / base``) and additions in the same
    order."""
    s = np.zeros(n_bus, dtype=np.complex128)
    scl = 1.0 / (base + 0.0 * 0.0)
    for j in range(bus.shape[0]):
        if online[j]:
            s[bus[j]] += complex((p[j] + q[j] * 0.0) * scl, (q[j] - p[j] * 0.0) * scl)
        else:
            s[bus[j]] += 0j
    return s


@njit(cache=True, nogil=True)
def load_injections(load_on, load_set, fac_p, fac_q, p_rest, q_rest, exp_p, exp_q, ld_s,
                    ld_exp_p, ld_exp_q):  # pragma: no cover - compiled
    """The power-flow kernel's loads from the set consumption: ``ld_s`` (ZIP totals), and the
    constant-power parts with a voltage exponent (``exp_p`` / ``exp_q``: present or not), in
    place. Returns whether any exponent part is non-zero."""
    any_exp = False
    for j in range(load_set.shape[0]):
        s0 = load_set[j] if load_on[j] else 0j
        ld_s[j] = complex(s0.real * fac_p[j], s0.imag * fac_q[j])
        ld_exp_p[j] = s0.real * p_rest if exp_p else 0.0
        ld_exp_q[j] = s0.imag * q_rest if exp_q else 0.0
        if ld_exp_p[j] != 0.0 or ld_exp_q[j] != 0.0:
            any_exp = True
    return any_exp
