"""``set_exogenous`` (all load scales and DG P references at once) against pandapower runpp."""

from __future__ import annotations

import copy

import numpy as np
import pandapower as pp
import pytest

from mvmpc.network import benchmark_net
from mvmpc.plant import LoadModel, Plant, PlantConfig
from mvmpc.plant.quasi_static import QuasiStaticPlant
from mvmpc.scenarios.day_profile import DayProfileConfig, build_day_profile
from mvmpc.studies.day import ProfileDrive, day_net

CONST_POWER = PlantConfig(load_model=LoadModel(z_p=0.0, i_p=0.0, z_q=0.0, i_q=0.0))


def _inputs(plant):
    rng = np.random.default_rng(5)
    sp = rng.uniform(0.3, 1.6, len(plant.load_names))
    sq = rng.uniform(0.3, 1.6, len(plant.load_names))
    p = np.array([3.0, 2.0, 0.5, 1.0, 4.0, 2.5, 0.2, 5.0])[: len(plant.dg_names)]
    return sp, sq, p


def _runpp_vm(net, plant, load_p, load_q, dg_p, dg_q):
    """runpp on ``net`` with loads and sgens set by name; |V| in the plant's bus order."""
    net = copy.deepcopy(net)
    lp = dict(zip(plant.load_names, load_p, strict=True))
    lq = dict(zip(plant.load_names, load_q, strict=True))
    net.load["p_mw"] = [lp[n] for n in net.load.name]
    net.load["q_mvar"] = [lq[n] for n in net.load.name]
    gp = dict(zip(plant.dg_names, dg_p, strict=True))
    gq = dict(zip(plant.dg_names, dg_q, strict=True))
    net.sgen["p_mw"] = [gp[n] for n in net.sgen.name]
    net.sgen["q_mvar"] = [gq[n] for n in net.sgen.name]
    pp.runpp(net, tolerance_mva=1e-11, numba=False)
    vm = dict(zip(net.bus.name, net.res_bus.vm_pu, strict=True))
    return np.array([vm[b] for b in plant.bus_names])


def test_quasi_static_constant_power_equals_runpp_on_the_scaled_net():
    net = benchmark_net("7am")
    plant = QuasiStaticPlant(net, CONST_POWER)
    sp, sq, p = _inputs(plant)
    nom = {n: (float(a), float(b)) for n, a, b in zip(net.load.name, net.load.p_mw,
                                                      net.load.q_mvar, strict=True)}
    plant.set_exogenous(sp, sq, p)
    plant.advance(60.0)  # P lags (1 s) settled to exp(-60)
    m = plant.measure()
    np.testing.assert_allclose(m.p_mw, p, atol=1e-12)
    load_p = [nom[n][0] * s for n, s in zip(plant.load_names, sp, strict=True)]
    load_q = [nom[n][1] * s for n, s in zip(plant.load_names, sq, strict=True)]
    want = _runpp_vm(net, plant, load_p, load_q, p, m.q_mvar)
    assert np.max(np.abs(m.vm_pu - want)) < 1e-8
    # and the plant consumes exactly the scaled powers (constant power)
    got_p, got_q = plant.load_power()
    np.testing.assert_allclose(got_p, load_p, rtol=1e-12)
    np.testing.assert_allclose(got_q, load_q, rtol=1e-12)


def test_quasi_static_voltage_dependent_loads_equal_runpp_at_their_consumption():
    """Default loads (P constant current, Q constant impedance, relative to V0): the network
    solution is the constant-power flow of what each load consumes at its own voltage."""
    net = benchmark_net("1pm")
    plant = QuasiStaticPlant(net)
    sp, sq, p = _inputs(plant)
    plant.set_exogenous(sp, sq, p)
    plant.advance(60.0)
    m = plant.measure()
    lp, lq = plant.load_power()
    want = _runpp_vm(net, plant, lp, lq, m.p_mw, m.q_mvar)
    assert np.max(np.abs(m.vm_pu - want)) < 1e-8
    # the voltage dependence really acted (the consumption is not the scaled nominal)
    nominal = dict(zip(net.load.name, net.load.p_mw, strict=True))
    scaled = np.array([nominal[n] * s for n, s in zip(plant.load_names, sp, strict=True)])
    on = scaled > 0  # the lighting loads are off at 1pm
    assert np.max(np.abs(lp[on] / scaled[on] - 1.0)) > 1e-3


@pytest.mark.parametrize("plant_cls", [QuasiStaticPlant, Plant])
def test_absolute_loads_with_sign_changes_equal_runpp(plant_cls):
    """``load_p_mw`` / ``load_q_mvar``: absolute consumption at V0, any sign (SimBench loads'
    Q changes sign, which no non-negative scale of the nominal can reach)."""
    net = benchmark_net("7am")
    plant = plant_cls(net, CONST_POWER)
    rng = np.random.default_rng(9)
    nl = len(plant.load_names)
    lp = rng.uniform(0.0, 1.5, nl)
    lq = rng.uniform(-0.4, 0.4, nl)  # both signs
    _, _, p = _inputs(plant)
    plant.set_exogenous(dg_p_mw=p, load_p_mw=lp, load_q_mvar=lq)
    plant.advance(150.0)
    m = plant.measure()
    got_p, got_q = plant.load_power()
    np.testing.assert_allclose(got_p, lp, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got_q, lq, rtol=1e-12, atol=1e-12)
    want = _runpp_vm(net, plant, lp, lq, m.p_mw, m.q_mvar)
    assert np.max(np.abs(m.vm_pu - want)) < (1e-8 if plant_cls is QuasiStaticPlant else 1e-6)
    with pytest.raises(ValueError, match="not both"):
        plant.set_exogenous(load_scale_q=np.ones(nl), load_q_mvar=lq)
    with pytest.raises(ValueError, match="load_p_mw must be finite"):
        plant.set_exogenous(load_p_mw=np.r_[lp[:-1], np.nan])


def test_rms_plant_settles_on_runpp_of_the_scaled_net():
    net = benchmark_net("7am")
    plant = Plant(net, CONST_POWER)
    sp, sq, p = _inputs(plant)
    plant.set_exogenous(sp, sq, p)
    plant.advance(150.0)
    m = plant.measure()
    lp, lq = plant.load_power()
    nominal = dict(zip(net.load.name, net.load.p_mw, strict=True))
    np.testing.assert_allclose(lp, [nominal[n] * s for n, s in zip(plant.load_names, sp,
                                                                   strict=True)], rtol=1e-12)
    # terminal P settles at the reference less the stator loss (docs/modelling.md): small
    assert np.max(np.abs(m.p_mw - p)) < 0.05
    want = _runpp_vm(net, plant, lp, lq, m.p_mw, m.q_mvar)
    assert np.max(np.abs(m.vm_pu - want)) < 1e-6


@pytest.mark.parametrize("plant_cls", [QuasiStaticPlant, Plant])
def test_set_exogenous_input_checks_change_nothing(plant_cls):
    plant = plant_cls(benchmark_net("7am"))
    nl, nd = len(plant.load_names), len(plant.dg_names)
    ref0 = plant.references()
    v0 = plant.measure().vm_pu
    bad = [
        ({"load_scale_p": np.ones(nl - 1)}, "load_scale_p must have shape"),
        ({"load_scale_q": np.r_[np.ones(nl - 1), np.nan]}, "load_scale_q must be finite"),
        ({"dg_p_mw": np.r_[np.ones(nd - 1), -1.0]}, "dg_p_mw must be >= 0"),
        ({"load_scale_p": np.ones(nl), "dg_p_mw": np.full(nd, np.inf)}, "dg_p_mw must be finite"),
        # both scales as arrays: the compiled path, which hands bad values to the checks
        ({"load_scale_p": np.r_[np.nan, np.ones(nl - 1)], "load_scale_q": np.ones(nl)},
         "load_scale_p must be finite"),
        ({"load_scale_p": 1.5 * np.ones(nl), "load_scale_q": np.r_[np.ones(nl - 1), -0.5]},
         "load_scale_q must be >= 0"),
        ({"load_scale_p": 1.5 * np.ones(nl), "load_scale_q": np.ones(nl),
          "dg_p_mw": np.r_[np.ones(nd - 1), np.nan]}, "dg_p_mw must be finite"),
    ]
    for kw, match in bad:
        with pytest.raises(ValueError, match=match):
            plant.set_exogenous(**kw)
    assert plant.references() == ref0
    np.testing.assert_array_equal(plant.measure().vm_pu, v0)


def test_profile_drive_plays_the_profile_into_the_plant():
    prof = build_day_profile(DayProfileConfig(seed=2, hours=0.05))
    net = day_net(prof)
    plant = QuasiStaticPlant(net, CONST_POWER)
    drive = ProfileDrive(prof, net)
    k = 40
    drive(plant, k * prof.dt_s)
    lp, lq = plant.load_power()
    want_p = dict(zip(prof.load_names, prof.load_p_mw()[k], strict=True))
    want_q = dict(zip(prof.load_names, prof.load_q_mvar()[k], strict=True))
    np.testing.assert_allclose(lp, [want_p[n] for n in plant.load_names], rtol=1e-12)
    np.testing.assert_allclose(lq, [want_q[n] for n in plant.load_names], rtol=1e-12)
    refs = plant.references()
    for j, d in enumerate(prof.dg_names):
        assert refs[d]["p_ref_mw"] == pytest.approx(prof.dg_p_mw[k, j], abs=1e-12)
    # the day net starts in equilibrium at the profile's t = 0
    plant0 = QuasiStaticPlant(net, CONST_POWER)
    m0 = plant0.measure()
    drive(plant0, 0.0)
    plant0.advance(2.0)
    assert np.max(np.abs(plant0.measure().vm_pu - m0.vm_pu)) < 2e-3
