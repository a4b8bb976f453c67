"""Voltage sensitivities from the power-flow Jacobian against finite differences of pandapower's
power flow (and of the project's own ZIP-load power flow, which pandapower cannot reproduce for
ZIP loads sharing a bus with a DG)."""

from __future__ import annotations

import copy

import numpy as np
import pandapower as pp
import pytest

from mvmpc.network import benchmark_net
from mvmpc.network.benchmark import OLTC_NAME
from mvmpc.network.sensitivity import NetworkLinearisation, injection_sensitivities

EPS_MW = 1e-3


def _runpp_vm(net) -> np.ndarray:
    pp.runpp(net, numba=False, tolerance_mva=1e-11, calculate_voltage_angles=True,
             init="results" if len(net.res_bus) else "auto")
    return net.res_bus.vm_pu.to_numpy(dtype=float)


def _central_difference(net, j: int, column: str) -> np.ndarray:
    plus, minus = copy.deepcopy(net), copy.deepcopy(net)
    plus.sgen.loc[plus.sgen.index[j], column] += EPS_MW
    minus.sgen.loc[minus.sgen.index[j], column] -= EPS_MW
    return (_runpp_vm(plus) - _runpp_vm(minus)) / (2 * EPS_MW)


@pytest.mark.parametrize("hour", ["7am", "1am"])
def test_sensitivities_match_pandapower_finite_differences(hour):
    net = benchmark_net(hour)
    # an operating point with some absorption, not the net's own
    net.sgen.loc[net.sgen.index[4:], "q_mvar"] = -0.4
    lin = NetworkLinearisation(net, oltc=OLTC_NAME)
    sens = lin.at(net.sgen.p_mw.to_numpy(float), net.sgen.q_mvar.to_numpy(float))
    ref = copy.deepcopy(net)
    vm0 = _runpp_vm(ref)
    order = [list(ref.bus.name).index(b) for b in sens.bus_names]
    np.testing.assert_allclose(sens.vm_pu, vm0[order], atol=1e-8)
    for j in range(len(net.sgen)):
        for column, mine in (("p_mw", sens.dv_dp), ("q_mvar", sens.dv_dq)):
            fd = _central_difference(ref, j, column)[order]
            np.testing.assert_allclose(mine[:, j], fd, atol=1e-6, rtol=0,
                                       err_msg=f"{hour} DG {j} {column}")
    # the physics: at a DG's own bus more injected P and more injected Q both raise |V|
    own = sens.rows([net.bus.name[b] for b in net.sgen.bus])
    assert np.all(sens.dv_dp[own, np.arange(len(own))] > 0)
    assert np.all(sens.dv_dq[own, np.arange(len(own))] > 0)


def test_tap_step_equals_pandapower_at_the_next_position():
    net = benchmark_net("7am")
    lin = NetworkLinearisation(net, oltc=OLTC_NAME)
    sens = lin.at()
    base = _runpp_vm(copy.deepcopy(net))
    order = [list(net.bus.name).index(b) for b in sens.bus_names]
    ups, downs = lin.tap_effects(lin.at(with_tap=False))  # on demand, as a controller asks
    for step, got in ((+1, sens.dv_dtap), (-1, sens.dv_dtap_down), (+1, ups[OLTC_NAME]),
                      (-1, downs[OLTC_NAME])):
        other = copy.deepcopy(net)
        idx = other.trafo.index[other.trafo.name == OLTC_NAME][0]
        other.trafo.at[idx, "tap_pos"] += step
        expected = (_runpp_vm(other) - base)[order]
        np.testing.assert_allclose(got, expected, atol=1e-8)
    mv = sens.rows(["N02", "N18"])
    assert np.all(sens.dv_dtap[mv] < -0.01)  # +1 tap lowers the MV side by about 1.5 %
    assert sens.tap_pos == -3


def test_end_stop_has_no_step_beyond_it():
    net = benchmark_net("7am")
    idx = net.trafo.index[net.trafo.name == OLTC_NAME][0]
    net.trafo.at[idx, "tap_pos"] = int(net.trafo.at[idx, "tap_max"])
    sens = NetworkLinearisation(net, oltc=OLTC_NAME).at()
    assert sens.dv_dtap is None and sens.dv_dtap_down is not None


def test_zip_loads_match_finite_differences_of_the_zip_power_flow():
    net = benchmark_net("7am")
    net.load["const_z_p_percent"] = 30.0
    net.load["const_i_q_percent"] = 50.0
    lin = NetworkLinearisation(net)
    p0, q0 = lin.dg_p_mw.copy(), lin.dg_q_mvar.copy()
    sens = lin.at(p0, q0, load_scale=1.3)
    for j in (1, 7):
        for which, mine in (("p", sens.dv_dp), ("q", sens.dv_dq)):
            dp = np.zeros_like(p0)
            dp[j] = EPS_MW
            args_hi = (p0 + dp, q0) if which == "p" else (p0, q0 + dp)
            args_lo = (p0 - dp, q0) if which == "p" else (p0, q0 - dp)
            fd = (np.abs(lin.solve(*args_hi, load_scale=1.3))
                  - np.abs(lin.solve(*args_lo, load_scale=1.3))) / (2 * EPS_MW)
            np.testing.assert_allclose(mine[:, j], fd, atol=1e-7)
    # voltage-dependent loads change the sensitivities (the Jacobian term is not a no-op)
    const = NetworkLinearisation(benchmark_net("7am")).at(p0, q0, load_scale=1.3)
    assert np.max(np.abs(const.dv_dq - sens.dv_dq)) > 1e-5


def test_two_bus_analytic_case():
    # slack 1 p.u. behind z = r + jx; at a small injection dV/dP ≈ r, dV/dQ ≈ x (V ≈ 1)
    r, x = 0.02, 0.05
    y = 1 / complex(r, x)
    ybus = np.array([[y, -y], [-y, y]])
    v = np.array([1.0 + 0j, 1.0 + 0j])
    dvp, dvq = injection_sensitivities(ybus, 0, v, [1])
    assert dvp[1, 0] == pytest.approx(r, rel=1e-12)
    assert dvq[1, 0] == pytest.approx(x, rel=1e-12)
    assert dvp[0, 0] == 0.0 and dvq[0, 0] == 0.0


def test_bad_inputs_are_refused():
    ybus = np.array([[1.0, -1.0], [-1.0, 1.0]], dtype=complex)
    with pytest.raises(ValueError, match="finite"):
        injection_sensitivities(ybus, 0, [1.0, np.nan], [1])
    with pytest.raises(ValueError, match="inj_bus"):
        injection_sensitivities(ybus, 0, [1.0, 1.0], [2])
    lin = NetworkLinearisation(benchmark_net("7am"), oltc=OLTC_NAME)
    with pytest.raises(ValueError, match="one value per DG"):
        lin.at([1.0], [0.0])
    with pytest.raises(ValueError, match="finite"):
        lin.at(np.full(8, np.nan), np.zeros(8))
    with pytest.raises(ValueError, match="end stops"):
        lin.at(tap=9)
    with pytest.raises(KeyError, match="N99"):
        lin.at().rows(["N99"])


@pytest.mark.parametrize("hour", ["7am", "1pm"])
def test_slack_power_gradient_matches_pandapower_finite_differences(hour):
    """dP_slack/dP and dP_slack/dQ (slack_power=True) against central differences of the
    external grid's P in runpp, at a point with some absorption; the voltage part unchanged."""
    from mvmpc.network.arrays import network_arrays

    net = benchmark_net(hour)
    net.sgen.loc[net.sgen.index[4:], "q_mvar"] = -0.3
    ref = copy.deepcopy(net)
    _runpp_vm(ref)
    arr = network_arrays(net)
    order = [arr.bus_names.index(b) for b in ref.bus.name]
    v = (ref.res_bus.vm_pu.to_numpy() * np.exp(1j * np.deg2rad(ref.res_bus.va_degree.to_numpy())))
    v_arr = np.empty(len(v), dtype=complex)
    v_arr[order] = v
    dvp, dvq, dpp, dpq = injection_sensitivities(arr.ybus, arr.slacks, v_arr, arr.sgen_bus,
                                                 slack_power=True)
    plain = injection_sensitivities(arr.ybus, arr.slacks, v_arr, arr.sgen_bus)
    np.testing.assert_array_equal(dvp, plain[0])
    np.testing.assert_array_equal(dvq, plain[1])

    def p_ext(n) -> float:
        _runpp_vm(n)
        return float(n.res_ext_grid.p_mw.sum())

    for j in range(len(net.sgen)):
        for column, mine in (("p_mw", dpp), ("q_mvar", dpq)):
            plus, minus = copy.deepcopy(ref), copy.deepcopy(ref)
            plus.sgen.loc[plus.sgen.index[j], column] += EPS_MW
            minus.sgen.loc[minus.sgen.index[j], column] -= EPS_MW
            fd = (p_ext(plus) - p_ext(minus)) / (2 * EPS_MW)  # MW per MW: p.u. per p.u.
            assert mine[j] == pytest.approx(fd, abs=1e-7), (hour, j, column)
    # physics: a MW more from a DG displaces about a MW of import, less or more by its effect
    # on the losses
    assert np.all((dpp > -1.2) & (dpp < -0.8))


def test_slack_power_of_an_injection_at_the_slack_bus():
    r, x = 0.02, 0.05
    y = 1 / complex(r, x)
    ybus = np.array([[y, -y], [-y, y]])
    v = np.array([1.0 + 0j, 0.99 + 0j])  # bus 2 consumes: injecting there lowers the losses
    _, _, dpp, dpq = injection_sensitivities(ybus, 0, v, [0, 1], slack_power=True)
    assert dpp[0] == -1.0 and dpq[0] == 0.0
    assert dpp[1] < -1.0
    # against central differences of the two-bus power flow
    from mvmpc.network.powerflow import FactorisedNetwork

    fac = FactorisedNetwork(ybus, 0)
    s2 = v[1] * np.conj(ybus[1] @ v)
    none = np.zeros(0, dtype=np.int64)

    def p_slack(ds: complex) -> float:
        w, *_ = fac.solve(1.0, np.array([0.0, s2 + ds]), none, np.zeros(0, complex),
                          np.zeros((0, 4)), v0=v)
        return float((w[0] * np.conj(ybus[0] @ w)).real)

    h = 1e-5
    assert dpp[1] == pytest.approx((p_slack(h) - p_slack(-h)) / (2 * h), abs=1e-7)
    assert dpq[1] == pytest.approx((p_slack(1j * h) - p_slack(-1j * h)) / (2 * h), abs=1e-7)
