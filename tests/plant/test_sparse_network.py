"""The plant's sparse network algebra against dense linear algebra on the same equations.

The RMS plant keeps the network as a sparse LU (``mvmpc.network.sparse_lu``) and the Newton
iteration matrix ``I - h/2 J`` in factored form (per-device blocks and one sparse LU,
``kernel.newton_direction``). Here each piece is compared with the dense computation it
replaces: ``numpy.linalg.solve`` of the network matrix, the dense finite-difference Jacobian of
the whole right-hand side (network re-solved for every column, as a dense plant would do it)
and the AVR tuning's static gain from that dense Jacobian.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse
from scipy.sparse import linalg as spla

from mvmpc.network import benchmark_net
from mvmpc.network.sparse_lu import SparseLU
from mvmpc.plant import Plant, PlantConfig
from mvmpc.plant import kernel as K


@pytest.fixture(scope="module")
def plant():
    p = Plant(benchmark_net("7am"))
    p.advance(4.0)
    return p


def _dense_jacobian(p: Plant, eps: float = 1e-7) -> np.ndarray:
    """Forward differences of the whole right-hand side, the network re-solved per column."""
    nd = len(p.dg_names)
    n = nd * K.NX
    tol = 1e-13
    f0 = np.zeros((nd, K.NX))
    aux = np.zeros((nd, K.NAUX))
    vj = p._vj.copy()
    K.rhs(p._x, *p._kargs(), vj, f0, aux, tol)
    jac = np.zeros((n, n))
    for col in range(n):
        xp = p._x.copy()
        h = eps * max(1.0, abs(xp[col // K.NX, col % K.NX]))
        xp[col // K.NX, col % K.NX] += h
        f1 = np.zeros_like(f0)
        v1 = vj.copy()
        K.rhs(xp, *p._kargs(), v1, f1, aux, tol)
        jac[:, col] = ((f1 - f0) / h).ravel()
    return jac


def test_sparse_lu_solves_like_scipy():
    arr_y = Plant(benchmark_net("1pm"))._y_oo
    rng = np.random.default_rng(0)
    b = rng.normal(size=(arr_y.shape[0], 3)) + 1j * rng.normal(size=(arr_y.shape[0], 3))
    lu = SparseLU.factor(arr_y)
    ref = spla.splu(sparse.csc_matrix(arr_y)).solve(b)
    assert np.max(np.abs(lu.solve(b) - ref)) < 1e-12
    assert np.max(np.abs(lu.solve(b[:, 0]) - ref[:, 0])) < 1e-12
    # a real matrix with off-diagonal pivots and fill-in
    a = sparse.random(40, 40, density=0.1, random_state=3) + sparse.eye(40)
    x = rng.normal(size=40)
    assert np.max(np.abs(SparseLU.factor(a).solve(a @ x) - x)) < 1e-10
    # the radial network is factorised without fill-in
    assert lu.nnz == arr_y.nnz
    with pytest.raises(ValueError, match="singular"):
        SparseLU.factor(sparse.csc_matrix((3, 3)))


def test_network_solution_equals_a_dense_solve(plant):
    """The plant's bus voltages solve Ynet V = b + I(V) with Ynet built and solved densely."""
    p = plant
    v = p._bus_voltages()
    arr = p._arrays(p._tap_key())
    lm = p.config.load_model
    y = arr.ybus.toarray().astype(complex)
    s0 = np.where(p._load_on, p._load_set, 0.0)
    np.add.at(y, (p._load_bus, p._load_bus), (s0.real * lm.z_p - 1j * s0.imag * lm.z_q)
              / p._load_v0**2)
    np.add.at(y, (p._dg_bus, p._dg_bus), p._ymach)
    o = np.array([i for i in range(len(v)) if i != arr.slack])
    tot = K.injection_currents(p._x, p._ityp, p._par, p._u, p._jdg, p._ymach, p._ld_j,
                               p._ld_s0, p._ld_par, v[p._j_buses])
    i_bus = np.zeros(len(v), dtype=complex)
    i_bus[p._j_buses] = tot
    v_dense = np.linalg.solve(y[np.ix_(o, o)], i_bus[o] - y[o, arr.slack] * arr.v_slack)
    assert np.max(np.abs(v[o] - v_dense)) < 1e-10


@pytest.mark.parametrize("models", [{}, {"DG3": "inverter", "DG7": "sync2"}])
def test_factored_newton_matrix_equals_the_dense_one(models):
    p = Plant(benchmark_net("7am"), PlantConfig(dg_models=models))
    p.advance(2.0)
    h = p.config.step_s
    jac = _dense_jacobian(p)
    m_dense = np.eye(jac.shape[0]) - 0.5 * h * jac
    rng = np.random.default_rng(1)
    g = rng.normal(size=(len(p.dg_names), K.NX))
    d = np.zeros_like(g)
    K.newton_direction(p._iteration_matrix(h), g, d)
    ref = np.linalg.solve(m_dense, g.ravel())
    # both are finite-difference Jacobians (step 1e-7): agreement to their truncation error
    assert np.max(np.abs(d.ravel() - ref)) < 1e-6 * np.max(np.abs(ref))


def test_avr_gains_equal_the_dense_static_gain():
    """The tuning rule's dQ/dEfd from the dense Jacobian of the whole plant (AVRs open)."""
    p = Plant(benchmark_net("1am"))
    par = p._par.copy()
    p._par[:, K.P_KP] = 0.0
    p._par[:, K.P_KI] = 0.0
    p._eval()
    jac = _dense_jacobian(p)
    nd = len(p.dg_names)
    keep = np.array([k for k in range(nd * K.NX) if k % K.NX != K.X_XI])
    eps = 1e-7
    q0 = p._aux[:, K.A_Q].copy()
    dq = np.zeros((nd, nd * K.NX))
    for col in range(nd * K.NX):
        xs = p._x.copy()
        xs[col // K.NX, col % K.NX] += eps
        aux = np.zeros_like(p._aux)
        K.rhs(xs, *p._kargs(), p._vj.copy(), np.zeros_like(p._f), aux, 1e-13)
        dq[:, col] = (aux[:, K.A_Q] - q0) / eps
    p._par[:, :] = par
    md = p.config.machine_data
    for i, name in enumerate(p.dg_names):
        col = i * K.NX + K.X_XI
        dxr = -np.linalg.solve(jac[np.ix_(keep, keep)], jac[keep, col])
        gain = dq[i, col] + dq[i, keep] @ dxr
        _kp, ki = p.avr_gains[name]
        assert ki == pytest.approx(1.0 / (gain * md.avr.tau_cl_s), rel=1e-5)
