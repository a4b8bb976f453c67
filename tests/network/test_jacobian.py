"""The prepared Jacobian structure against MATPOWER's ``dSbus_dV`` (pandapower's PYPOWER copy,
which returns ``(dS/d|V|, dS/dθ)``)."""

from __future__ import annotations

import numpy as np
import pytest
from pandapower.pypower.dSbus_dV import dSbus_dV
from scipy import sparse

from mvmpc.network import benchmark_net
from mvmpc.network.arrays import network_arrays
from mvmpc.network.jacobian import PolarJacobian
from mvmpc.network.powerflow import FactorisedNetwork


def _point(hour: str):
    arr = network_arrays(benchmark_net(hour))
    fac = FactorisedNetwork(arr.ybus, arr.slacks)
    s = np.zeros(len(arr.bus_names), dtype=complex)
    np.add.at(s, arr.sgen_bus, arr.sgen_s_pu)
    v, _, _, ok = fac.solve(arr.v_slacks, s, arr.load_bus, arr.load_s_pu, arr.load_zip)
    assert ok
    return arr, v


@pytest.mark.parametrize("hour", ["7am", "1pm"])
def test_matrix_equals_dsbus_dv_with_the_load_terms(hour):
    arr, v = _point(hour)
    rng = np.random.default_rng(3)
    d_load = rng.normal(size=len(arr.load_bus)) + 1j * rng.normal(size=len(arr.load_bus))
    jac = PolarJacobian(arr.ybus, np.unique(arr.slacks), arr.load_bus)
    got = jac.matrix(v, d_load).toarray()
    ds_dvm, ds_dva = (np.asarray(sparse.csr_matrix(m).todense())
                      for m in dSbus_dV(sparse.csr_matrix(arr.ybus), v))
    ds_dvm = ds_dvm.copy()
    for b, d in zip(arr.load_bus, d_load, strict=True):
        ds_dvm[b, b] += d  # consumption grows with |V|: the mismatch gains dS_load/d|V|
    pq = jac.pq
    ref = np.block([[ds_dva[np.ix_(pq, pq)].real, ds_dvm[np.ix_(pq, pq)].real],
                    [ds_dva[np.ix_(pq, pq)].imag, ds_dvm[np.ix_(pq, pq)].imag]])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    # the structure is reused: a second point gives that point's matrix, not the first's
    v2 = v * np.exp(0.01j) * 1.01
    again = jac.matrix(v2).toarray()
    m2, a2 = (np.asarray(sparse.csr_matrix(m).todense())
              for m in dSbus_dV(sparse.csr_matrix(arr.ybus), v2))
    ref2 = np.block([[a2[np.ix_(pq, pq)].real, m2[np.ix_(pq, pq)].real],
                     [a2[np.ix_(pq, pq)].imag, m2[np.ix_(pq, pq)].imag]])
    np.testing.assert_allclose(again, ref2, rtol=0, atol=1e-12 * np.abs(ref2).max())


def test_sensitivities_solve_the_jacobian_system():
    arr, v = _point("7am")
    jac = PolarJacobian(arr.ybus, np.unique(arr.slacks))
    inj = np.array([arr.sgen_bus[0], arr.slacks[0], arr.sgen_bus[3]])
    dvp, dvq = jac.sensitivities(v, inj)
    assert np.all(dvp[:, 1] == 0) and np.all(dvq[:, 1] == 0)  # an injection at the slack
    assert np.all(dvp[arr.slacks] == 0)
    dense = jac.matrix(v).toarray()
    npq = len(jac.pq)
    for k in (0, 2):
        col = np.searchsorted(jac.pq, inj[k])
        for off, got in ((0, dvp), (npq, dvq)):
            e = np.zeros(2 * npq)
            e[off + col] = 1.0
            x = np.linalg.solve(dense, e)
            np.testing.assert_allclose(got[jac.pq, k], x[npq:], rtol=1e-10, atol=1e-14)


def test_reactive_columns_at_other_buses_than_the_active_ones():
    arr, v = _point("7am")
    jac = PolarJacobian(arr.ybus, np.unique(arr.slacks), arr.load_bus)
    d_load = np.full(len(arr.load_bus), 0.01 + 0.02j)
    p_bus = np.concatenate([arr.sgen_bus, arr.load_bus])
    dvp, dvq = jac.sensitivities(v, p_bus, d_load, q_bus=arr.sgen_bus)
    full_p, full_q = jac.sensitivities(v, p_bus, d_load)
    assert dvq.shape == (len(arr.bus_names), len(arr.sgen_bus))
    np.testing.assert_allclose(dvp, full_p, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dvq, full_q[:, :len(arr.sgen_bus)], rtol=0, atol=1e-15)


def test_the_fixed_pattern_factors_and_the_pivoting_fallback_give_the_same_sensitivities(
        monkeypatch):
    from mvmpc.network import sparse_lu

    arr, v = _point("7am")
    inj = np.concatenate([arr.sgen_bus, arr.load_bus]).astype(np.int64)
    jac = PolarJacobian(arr.ybus, np.unique(arr.slacks), arr.load_bus)
    d_load = np.full(len(arr.load_bus), 0.01 + 0.005j)
    assert jac.factor(v, d_load) is not None and jac._pattern_lu  # the pattern is in use
    fixed = jac.sensitivities(v, inj, d_load)
    monkeypatch.setattr(sparse_lu.PatternLU, "factor", lambda self, data: None)
    pivoted = jac.sensitivities(v, inj, d_load)  # SuperLU with threshold pivoting
    for a, b in zip(fixed, pivoted, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
