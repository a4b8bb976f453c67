"""The plants' compiled per-sample kernels against the numpy expressions they replace: bit for
bit (the quasi-static plant's dynamics), or to round-off (the losses' sums)."""

from __future__ import annotations

import numpy as np
import pytest

from mvmpc.plant.common import losses_kernel
from mvmpc.plant.quasi_static_kernels import dg_injections, load_injections, propagate_lags


def _numpy_propagate(h, on, tp, tq, p0, q0, pr, q_ref, k, pf_mode, capability, sn, q_uel):
    """The plant's lags as numpy expressions (the code the kernel replaced)."""
    ep, eq = np.exp(-h / tp), np.exp(-h / tq)
    d = p0 - pr
    p1 = pr + d * ep
    q_qmode = q_ref + (q0 - q_ref) * eq
    dt = tp - tq
    close = np.abs(dt) < 1e-9 * tq
    a = np.where(close, 0.0, -k * d * tp / np.where(close, 1.0, dt))
    q_far = -k * pr + a * ep + (q0 + k * pr - a) * eq
    q_close = -k * pr + (q0 + k * pr) * eq - k * d * (h / tq) * eq
    q1 = np.where(pf_mode, np.where(close, q_close, q_far), q_qmode)
    if capability:
        cap = np.sqrt(np.maximum(sn**2 - p1**2, 0.0))
        q1 = np.clip(q1, np.maximum(-cap, q_uel), cap)
    return np.where(on, p1, p0), np.where(on, q1, q0)


@pytest.mark.parametrize("capability", [False, True])
def test_the_lags_are_the_numpy_expressions_bit_for_bit(capability):
    rng = np.random.default_rng(0)
    n = 40
    tp = rng.choice([1.0, 2.0, 0.5], n)
    tq = np.where(rng.random(n) < 0.3, tp, rng.choice([2.0, 0.2], n))  # some equal: the limit
    sn = rng.uniform(1.0, 5.0, n)
    p0, pr = rng.uniform(0, 1, n) * sn, rng.uniform(0, 1, n) * sn
    q0, q_ref = rng.normal(size=n), rng.normal(size=n)
    k = rng.uniform(0, 1.5, n)
    pf_mode = rng.random(n) < 0.6
    on = rng.random(n) < 0.9
    q_uel = np.where(rng.random(n) < 0.5, -np.inf, -0.3 * sn)
    for h in (2.0, 0.37, 1e-3):
        want_p, want_q = _numpy_propagate(h, on, tp, tq, p0, q0, pr, q_ref, k, pf_mode,
                                          capability, sn, q_uel)
        p, q = p0.copy(), q0.copy()
        propagate_lags(h, np.exp(-h / tp), np.exp(-h / tq), on, tp, tq, p, q, pr, q_ref, k,
                       pf_mode, capability, sn, q_uel)
        np.testing.assert_array_equal(p, want_p)
        np.testing.assert_array_equal(q, want_q)


def test_the_injections_and_the_loads_are_the_numpy_expressions_bit_for_bit():
    rng = np.random.default_rng(1)
    nd, nb, nl = 9, 12, 15
    on = rng.random(nd) < 0.8
    p, q, base = rng.uniform(0, 3, nd), rng.normal(size=nd), 1.7
    bus = rng.integers(0, nb, nd)  # repeats: two DGs at a bus
    want = np.zeros(nb, dtype=complex)
    np.add.at(want, bus, np.where(on, p + 1j * q, 0.0) / base)
    np.testing.assert_array_equal(dg_injections(on, p, q, base, bus, nb), want)
    load_on = rng.random(nl) < 0.9
    load_set = rng.uniform(0.1, 1, nl) + 1j * rng.normal(size=nl)
    fac_p, fac_q = rng.uniform(0.5, 1.5, nl), rng.uniform(0.5, 1.5, nl)
    ld_s, exp_p, exp_q = np.empty(nl, dtype=complex), np.empty(nl), np.empty(nl)
    for with_exp in (False, True):
        got_any = load_injections(load_on, load_set, fac_p, fac_q, 0.3, 0.2, with_exp, False,
                                  ld_s, exp_p, exp_q)
        s0 = np.where(load_on, load_set, 0.0)
        np.testing.assert_array_equal(ld_s, (s0.real * fac_p + 1j * (s0.imag * fac_q)))
        np.testing.assert_array_equal(exp_p, s0.real * 0.3 if with_exp else np.zeros(nl))
        np.testing.assert_array_equal(exp_q, np.zeros(nl))
        assert got_any == with_exp


def test_the_losses_are_the_balance_of_grid_dgs_and_loads():
    from scipy import sparse

    rng = np.random.default_rng(2)
    nb, nl, nd = 10, 6, 4
    v = (1 + 0.02 * rng.normal(size=nb)) * np.exp(1j * 0.01 * rng.normal(size=nb))
    y = sparse.random(nb, nb, density=0.4, random_state=3, format="csr") * (1 - 5j)
    slacks = np.array([0, 3])
    rows = y[slacks]
    load_bus = rng.integers(0, nb, nl)
    v0 = rng.uniform(0.95, 1.05, nl)
    load_on = rng.random(nl) < 0.8
    load_set = rng.uniform(0.1, 1, nl) + 0.3j
    p_dg = rng.uniform(0, 2, nd)
    base = 10.0
    for z, i, n in ((0.3, 0.2, 0.0), (0.0, 1.0, 0.0), (0.1, 0.1, 1.5)):
        got = losses_kernel(v, load_bus, v0, load_on, load_set, z, i, n, p_dg.sum(), slacks,
                            rows.indptr, rows.indices, rows.data, base)
        r = np.abs(v[load_bus]) / v0
        p_load = np.where(load_on, load_set.real, 0.0) * base * (z * r**2 + i * r
                                                                + (1 - z - i) * r**n)
        grid = (v[slacks] * np.conj(rows @ v)).real.sum() * base
        want = grid + p_dg.sum() - p_load.sum()
        assert got == pytest.approx(want, rel=1e-13, abs=1e-13)


@pytest.mark.parametrize("plant_kind", ["quasi_static", "rms"])
def test_a_plants_losses_are_its_grid_power_plus_dgs_less_its_loads(plant_kind):
    """The compiled losses against the plant's own public balance (its ZIP loads, at 1pm with a
    load switched off and a DG tripped): the same terms, summed another way."""
    from mvmpc.network import benchmark_net
    from mvmpc.plant import Plant
    from mvmpc.plant.events import DGTrip, LoadDisconnect
    from mvmpc.plant.quasi_static import QuasiStaticPlant

    cls = QuasiStaticPlant if plant_kind == "quasi_static" else Plant
    plant = cls(benchmark_net("1pm"))
    plant.schedule([LoadDisconnect(t_s=1.0, load=plant.load_names[3]),
                    DGTrip(t_s=1.0, dg=plant.dg_names[2])])
    plant.advance(4.0)
    p_dg = plant.measure().p_mw
    balance = plant.grid_power().real + p_dg.sum() - plant.load_power()[0].sum()
    assert plant.losses_mw() == pytest.approx(balance, rel=1e-12, abs=1e-12)
