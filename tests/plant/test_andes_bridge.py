"""ANDES 2.0 peer: the pandapower → ANDES conversion, the classical-machine load step, Experiment 1.

The ANDES code generation (``andes prepare``, ~10-30 s) happens on the first ``andes.System`` of a
fresh machine; later runs load the cached code.
"""

import copy

import numpy as np
import pytest

andes = pytest.importorskip("andes")

from mvmpc.bench.andes_peer import (  # noqa: E402
    andes_system_from_net,
    reference_pf,
    run_andes_load_step,
    time_andes_experiment1,
)
from mvmpc.network import benchmark_net  # noqa: E402


@pytest.fixture(scope="module")
def net7():
    return benchmark_net("7am")


@pytest.fixture(scope="module")
def step(net7):
    return run_andes_load_step(net7, "N08", 2.0, t_event_s=1.0, t_end_s=10.0, h_s=0.01)


def test_power_flow_matches_pandapower(net7):
    ss = andes_system_from_net(net7, "GENCLS")
    ref = reference_pf(net7, "nominal")
    pos = ss.Bus.idx2uid(ss.mvmpc["bus_idx"])
    vm = np.asarray(ss.Bus.v.v)[pos]
    va = np.rad2deg(np.asarray(ss.Bus.a.v)[pos])
    assert ss.mvmpc["bus_names"] == list(net7.bus["name"])
    np.testing.assert_allclose(vm, ref.res_bus["vm_pu"].to_numpy(), rtol=0, atol=1e-6)
    np.testing.assert_allclose(va, ref.res_bus["va_degree"].to_numpy(), rtol=0, atol=1e-4)
    # the DGs are PQ injections at their set point (pv2pq with qmin = qmax = q)
    np.testing.assert_allclose(np.asarray(ss.PV.q.v), 0.0, atol=1e-9)
    np.testing.assert_allclose(
        float(ss.Slack.p.v[0]) * net7.sn_mva, float(ref.res_ext_grid["p_mw"].iloc[0]), atol=1e-6
    )
    # the admittance matrix in ANDES' Line equations (series admittance ``yhk``, which includes
    # ANDES' +1e-8 on r and x, so not ``build_ybus``) equals pandapower's
    from pandapower.pypower.makeYbus import makeYbus

    y_pp = makeYbus(ref._ppc["baseMVA"], ref._ppc["bus"], ref._ppc["branch"])[0].toarray()
    ln = ss.Line
    y_an = np.zeros((ss.Bus.n, ss.Bus.n), complex)
    f, t = np.asarray(ln.a1.a), np.asarray(ln.a2.a)
    m = np.asarray(ln.tap.v) * np.exp(1j * np.asarray(ln.phi.v))
    ys, yh, yk = np.asarray(ln.yhk.v), np.asarray(ln.yh.v), np.asarray(ln.yk.v)
    np.add.at(y_an, (f, f), (ys + yh) / np.abs(m) ** 2)
    np.add.at(y_an, (f, t), -ys / np.conj(m))
    np.add.at(y_an, (t, f), -ys / m)
    np.add.at(y_an, (t, t), ys + yk)
    lookup = ref._pd2ppc_lookups["bus"][net7.bus.index]
    a_pos = np.asarray(ss.Bus.a.a)[pos]
    np.testing.assert_allclose(
        y_an[np.ix_(a_pos, a_pos)], y_pp[np.ix_(lookup, lookup)], rtol=1e-12, atol=1e-9
    )


def test_zip_operating_point_reproduced():
    """A net with ZIP loads: ANDES reproduces the fixed point of the ZIP law (not ZIP runpp)."""
    net = copy.deepcopy(benchmark_net("7am"))
    net.load["const_i_p_percent"] = 100.0
    net.load["const_z_q_percent"] = 100.0
    ref = reference_pf(net, "zip")
    v = ref.res_bus["vm_pu"].to_numpy()[ref.bus.index.get_indexer(ref.load["bus"])]
    np.testing.assert_allclose(ref.load["p_mw"], net.load["p_mw"] * v, atol=1e-9)
    np.testing.assert_allclose(ref.load["q_mvar"], net.load["q_mvar"] * v**2, atol=1e-9)
    ss = andes_system_from_net(net, "GENCLS", load_power="zip")
    pos = ss.Bus.idx2uid(ss.mvmpc["bus_idx"])
    np.testing.assert_allclose(np.asarray(ss.Bus.v.v)[pos], ref.res_bus["vm_pu"], atol=1e-6)


def test_load_step_shapes_and_finite(step, net7):
    n = step["t_s"].size
    assert step["delta_rad"].shape == (n, len(net7.sgen))
    assert step["omega_pu"].shape == (n, len(net7.sgen))
    assert step["vm_pu"].shape == (n, len(net7.bus)) == step["va_rad"].shape
    assert step["dg_names"] == list(net7.sgen["name"])
    assert step["bus_names"] == list(net7.bus["name"])
    assert step["t_s"][-1] == pytest.approx(10.0)
    for key in ("delta_rad", "omega_pu", "vm_pu", "va_rad", "pe_pu", "qe_pu"):
        assert np.isfinite(step[key]).all(), key


def test_load_step_initialisation_is_equilibrium(step):
    t = step["t_s"]
    pre = t < 1.0
    ddelta = np.diff(step["delta_rad"][pre], axis=0) / np.diff(t[pre])[:, None]
    assert np.abs(ddelta).max() < 1e-6
    assert np.abs(step["omega_pu"][pre] - 1.0).max() < 1e-9


def test_load_step_voltage_drops_at_event(step):
    t = step["t_s"]
    k = step["bus_names"].index("N08")
    v = step["vm_pu"][:, k]
    before = v[t <= 1.0][-1]
    after = v[t > 1.0][0]
    assert t[t > 1.0][0] < 1.0 + 1e-3  # ANDES steps onto the event (t + 1e-4 s)
    assert before - after > 5e-4
    assert np.abs(v[t <= 1.0] - v[0]).max() < 1e-9
    # the machines react: speed deviations appear after the event only
    assert np.abs(step["omega_pu"][t > 1.0] - 1.0).max() > 1e-6


def test_gencls_equations_as_documented(step):
    """Pin the GENCLS equations of the module docstring (what mvmpc's classical model must match).

    Implicit trapezoid on machine base: M dω/dt = τm − Pe − D(ω − 1), M = 2H = 3, D = 2, τm = Pe(0)
    (ra = 0); dδ/dt = 2π·50·(ω − 1); E' = V + j x'd I constant with arg E' = δ.
    """
    t, w, d, pe = step["t_s"], step["omega_pu"], step["delta_rad"], step["pe_pu"]
    h = np.diff(t)[:, None]
    f_w = (pe[0] - pe - 2.0 * (w - 1.0)) / 3.0
    np.testing.assert_allclose(np.diff(w, axis=0) / h, 0.5 * (f_w[1:] + f_w[:-1]), atol=1e-9)
    f_d = 2 * np.pi * 50.0 * (w - 1.0)
    np.testing.assert_allclose(np.diff(d, axis=0) / h, 0.5 * (f_d[1:] + f_d[:-1]), atol=1e-8)
    b = step["dg_bus_pos"]
    v = step["vm_pu"][:, b] * np.exp(1j * step["va_rad"][:, b])
    e = v + 1j * 0.3 * np.conj((pe + 1j * step["qe_pu"]) / v)
    np.testing.assert_allclose(np.abs(e), np.abs(e[:1]).repeat(len(t), 0), atol=1e-9)
    np.testing.assert_allclose(np.angle(e), d, atol=1e-9)


def test_experiment1_short_run():
    out = time_andes_experiment1("7am", h_s=0.1, t_end_s=40.0)
    assert out["ok"]
    assert out["n_chunks"] == 20
    assert out["t_reached_s"] == pytest.approx(40.0)
    assert out["andes_version"] == "2.0.0"
    assert out["wall_s"] > 0


@pytest.mark.slow
def test_experiment1_run_applies_every_dg_step():
    # to 40 s after Table 1's last step (DG8 at 600 s); the bench runs the whole 800 s. What is
    # checked is that the bridge applies every step, in settled powers: ANDES's step of 0.5 s
    # gives them to 1e-4 MW of its 0.1-s step (tried) in a quarter of the time
    out = time_andes_experiment1("7am", h_s=0.5, t_end_s=640.0)
    assert out["ok"]
    assert out["n_chunks"] == 320
    p = dict(zip(benchmark_net("7am").sgen["name"], out["p_dg_mw_final"], strict=True))
    # mechanical power steps by (target − P0); Pe differs by the change of stator losses ra·I²
    assert p["DG2"] == pytest.approx(1.75, abs=0.02)
    assert p["DG5"] == pytest.approx(3.75, abs=0.02)
    assert p["DG8"] == pytest.approx(3.0, abs=0.02)
