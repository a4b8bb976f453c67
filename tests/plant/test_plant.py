"""The RMS plant against pandapower's power flow, analytic facts and its own convergence."""

import copy
import math

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pytest

from mvmpc.conventions import q_from_pf
from mvmpc.network import HOURS, benchmark_net
from mvmpc.plant import LoadModel, Plant, PlantConfig, SimulationError
from mvmpc.plant.events import (
    DGPowerStep,
    DGReference,
    DGTrip,
    LoadDisconnect,
    LoadScale,
    TapCommand,
)
from mvmpc.signals import Setpoints


def _runpp_vm(net, names):
    ref = copy.deepcopy(net)
    pp.runpp(ref, numba=False, tolerance_mva=1e-11, max_iteration=50)
    vm = ref.res_bus.vm_pu.copy()
    vm.index = ref.bus.name.to_numpy()
    return vm.loc[list(names)].to_numpy()


@pytest.fixture(scope="module")
def plant7():
    return Plant(benchmark_net("7am"))


@pytest.mark.parametrize("hour", HOURS)
def test_initial_point_equals_runpp(hour):
    net = benchmark_net(hour)
    plant = Plant(net, initial_pf={"DG5": 0.9})
    ref_net = copy.deepcopy(net)
    m5 = ref_net.sgen.name == "DG5"
    ref_net.sgen.loc[m5, "q_mvar"] = q_from_pf(ref_net.sgen.loc[m5, "p_mw"], 0.9)
    m = plant.measure()
    assert np.max(np.abs(m.vm_pu - _runpp_vm(ref_net, m.bus_names))) < 1e-5
    assert m.p_mw == pytest.approx(net.sgen.p_mw.to_numpy(), abs=1e-9)


def test_no_event_run_does_not_drift():
    plant = Plant(benchmark_net("1pm"))
    v0 = plant.measure().vm_pu
    plant.advance(600.0)
    assert np.max(np.abs(plant.measure().vm_pu - v0)) < 1e-6
    assert plant.t_s == pytest.approx(600.0)


def test_settled_state_after_events_equals_runpp():
    net = benchmark_net("7am")
    plant = Plant(net)
    plant.schedule([
        LoadScale(5.0, "N32.2", 1.5), DGPowerStep(10.0, "DG2", 1.75), LoadScale(15.0, "N08", 2.0),
        DGReference(20.0, "DG5", pf=0.9), DGReference(20.0, "DG7", q_mvar=-0.3),
        LoadDisconnect(25.0, "N03"), TapCommand(30.0, +1),
    ])
    plant.advance(150.0)
    m = plant.measure()
    assert m.tap_pos == -2
    # the same operating point in pandapower: loads at the plant's consumption, DGs at its P, Q
    p_ld, q_ld = plant.load_power()
    ref = copy.deepcopy(net)
    ref.trafo.loc[ref.trafo.name == "TR AT/MT", "tap_pos"] = -2
    ref.load["p_mw"], ref.load["q_mvar"], ref.load["scaling"] = p_ld, q_ld, 1.0
    ref.sgen["p_mw"], ref.sgen["q_mvar"] = m.p_mw, m.q_mvar
    assert np.max(np.abs(m.vm_pu - _runpp_vm(ref, m.bus_names))) < 1e-5
    # settled: the references are met
    p, q = m.dg(["DG2", "DG5", "DG7"])
    assert q[1] == pytest.approx(q_from_pf(p[1], 0.9), abs=1e-5)
    assert q[2] == pytest.approx(-0.3, abs=1e-5)
    assert p[0] == pytest.approx(1.75, abs=0.01)  # reference is mechanical power; minus ra I^2


def test_avr_tracks_pf_step_without_overshoot(plant7):
    plant = copy.deepcopy(plant7)
    plant.apply(Setpoints(pf_ref={"DG5": 0.9}))
    t = np.arange(0.0, 60.0, 0.5)
    q = []
    for tk in t:
        plant.advance(tk)
        q.append(plant.measure([]).dg(["DG5"])[1][0])
    q = np.array(q)
    p_end = plant.measure([]).dg(["DG5"])[0][0]
    target = q_from_pf(p_end, 0.9)
    assert q[-1] == pytest.approx(target, abs=1e-4)  # zero steady-state error
    assert q.min() >= target - 0.02 * abs(target)  # no overshoot (absorbing: Q goes down)
    settled = np.abs(q - target) <= 0.02 * abs(target)
    first = int(np.argmax(settled))
    assert settled[first:].all() and t[first] < 20.0  # << 90 x 2 s


def test_tap_moves_busbar_by_about_one_step(plant7):
    plant = copy.deepcopy(plant7)
    v0 = plant.measure(["N02"]).vm_pu[0]
    plant.apply(Setpoints(tap_step=-1))
    plant.advance(plant.t_s + 4.0)
    assert plant.tap_pos == -3  # still moving (operating time 5 s)
    plant.advance(plant.t_s + 30.0)
    assert plant.tap_pos == -4 and plant.tap_operations == 1
    dv = plant.measure(["N02"]).vm_pu[0] - v0
    assert 0.8 * 0.015 * v0 < dv < 1.2 * 0.015 * v0


def test_tap_limits_refuse():
    plant = Plant(benchmark_net("7am", tap_pos=6))
    plant.apply(Setpoints(tap_step=+1))
    plant.advance(10.0)
    assert plant.tap_pos == 6 and plant.stats.taps_refused == 1


def test_halving_the_step_changes_little():
    def run(h):
        plant = Plant(benchmark_net("7am"), PlantConfig(step_s=h))
        plant.schedule([DGPowerStep(1.0, "DG5", 3.75), LoadScale(2.0, "N08", 2.0)])
        out = []
        for tk in np.arange(0.0, 10.0, 0.1):
            plant.advance(float(tk))
            m = plant.measure(["N18", "N19"])
            out.append(np.r_[m.vm_pu, m.q_mvar])
        return np.array(out)

    a, b = run(0.02), run(0.01)
    assert np.max(np.abs(a - b)) < 1e-4


def test_collapse_raises_clear_error():
    plant = Plant(benchmark_net("7am"))
    plant.schedule([LoadScale(1.0, "N18", 400.0)])
    with pytest.raises(SimulationError, match=r"t = 1\.\d+ s") as info:
        plant.advance(20.0)
    assert info.value.where.startswith(("N", "LV", "DG"))
    # a failed plant never hands out numbers afterwards
    with pytest.raises(SimulationError, match="diverged"):
        plant.measure()
    with pytest.raises(SimulationError, match="diverged"):
        plant.advance(30.0)


def test_trip_removes_dg(plant7):
    plant = copy.deepcopy(plant7)
    plant.schedule([DGTrip(plant.t_s + 1.0, "DG1")])
    plant.advance(plant.t_s + 30.0)
    m = plant.measure(["N11"])
    assert m.dg(["DG1"])[0][0] == 0.0
    assert m.vm_pu[0] < 1.08  # DG1 (4.9 MW at N11) no longer lifts its node


def test_bad_inputs(plant7):
    plant = copy.deepcopy(plant7)
    with pytest.raises(KeyError, match="unknown DG"):
        plant.apply(Setpoints(pf_ref={"DG9": 0.9}))
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        plant.apply(Setpoints(pf_ref={"DG4": 1.2}))
    with pytest.raises(ValueError, match="finite"):
        plant.apply(Setpoints(q_ref_mvar={"DG4": math.nan}))
    with pytest.raises(KeyError, match="unknown bus"):
        plant.measure(["N99"])
    with pytest.raises(KeyError, match="unknown load"):
        plant.schedule([LoadScale(1.0, "N99", 2.0)])
    with pytest.raises(ValueError, match="back in time"):
        plant.advance(-1.0)
    with pytest.raises(ValueError, match="step_s"):
        PlantConfig(step_s=0.0)


@pytest.mark.parametrize("bad", [
    Setpoints(pf_ref={"DG4": 0.9, "DG5": math.nan}),
    Setpoints(pf_ref={"DG4": 0.9}, q_ref_mvar={"DG9": 0.1}),
    Setpoints(pf_ref={"DG4": 0.9}, p_ref_mw={"DG5": -1.0}),
    Setpoints(pf_ref={"DG4": 0.9}, tap_steps={"no such OLTC": 1}),
])
def test_a_refused_apply_changes_nothing(plant7, bad):
    """A call with one bad entry raises before any reference moves: the plant then runs exactly
    as a copy that was never sent the call."""
    refused, untouched = copy.deepcopy(plant7), copy.deepcopy(plant7)
    with pytest.raises((KeyError, ValueError)):
        refused.apply(bad)
    assert refused.references() == untouched.references()
    for p in (refused, untouched):
        p.advance(plant7.t_s + 5.0)
    assert np.array_equal(refused.measure().vm_pu, untouched.measure().vm_pu)


@pytest.mark.parametrize("model", ["sync2", "inverter"])
def test_other_dg_models_start_in_equilibrium_and_respond(model):
    cfg = PlantConfig(dg_models={f"DG{i}": model for i in range(1, 9)})
    plant = Plant(benchmark_net("7am"), cfg)
    v0 = plant.measure(["N18"]).vm_pu[0]
    plant.advance(20.0)
    assert abs(plant.measure(["N18"]).vm_pu[0] - v0) < 1e-6
    plant.apply(Setpoints(p_ref_mw={"DG2": 1.75}))
    plant.advance(60.0)
    m = plant.measure(["N18"])
    assert m.vm_pu[0] < v0 - 0.01
    assert m.dg(["DG2"])[0][0] == pytest.approx(1.75, abs=0.02)


def test_voltage_dependent_loads_react():
    z = Plant(benchmark_net("7am"), PlantConfig(load_model=LoadModel.constant_impedance()))
    z.apply(Setpoints(tap_step=+1))
    z.advance(40.0)
    p, _ = z.load_power()
    nominal = benchmark_net("7am").load.p_mw.to_numpy()
    assert np.all(p < nominal + 1e-12) and p.sum() < nominal.sum() * 0.99  # V fell by ~1.5 %


@pytest.mark.parametrize("maker", ["cigre", "case33"])
def test_other_pandapower_nets_load(maker):
    if maker == "cigre":
        net = pn.create_cigre_network_mv(with_der="pv_wind")
    else:
        net = pn.case33bw()
        for b in (17, 32):
            pp.create_sgen(net, b, p_mw=0.5, q_mvar=0.0, sn_mva=1.0, name=f"DG@{b}")
        net.bus["name"] = [f"B{i}" for i in net.bus.index]
    if "sn_mva" not in net.sgen or net.sgen.sn_mva.isna().any():
        net.sgen["sn_mva"] = net.sgen.p_mw.clip(lower=0.1) * 1.25
    net.sgen["name"] = [f"DG{i}" for i in range(len(net.sgen))]
    net.load["name"] = [f"L{i}" for i in range(len(net.load))]
    plant = Plant(net)
    m0 = plant.measure()
    assert np.max(np.abs(m0.vm_pu - _runpp_vm(net, m0.bus_names))) < 1e-5
    p0 = np.abs(m0.dg(plant.dg_names)[0])
    room = np.sqrt(np.maximum(plant.sn_mva**2 - p0**2, 0.0))  # the capability circle
    dg = plant.dg_names[int(np.argmax(room))]
    q_target = -0.5 * float(room.max())
    plant.apply(Setpoints(q_ref_mvar={dg: q_target}))
    plant.advance(60.0)
    m = plant.measure()
    assert np.all(np.isfinite(m.vm_pu))
    assert m.dg([dg])[1][0] == pytest.approx(q_target, rel=1e-3)


def test_grid_power_and_losses_equal_runpp():
    net = benchmark_net("1pm")
    plant = Plant(net, PlantConfig(load_model=LoadModel(z_p=0.0, i_p=0.0, z_q=0.0, i_q=0.0)))
    ref = copy.deepcopy(net)
    pp.runpp(ref, numba=False, tolerance_mva=1e-11)
    s = plant.grid_power()
    assert s.real == pytest.approx(ref.res_ext_grid.p_mw.iloc[0], abs=1e-7)
    assert s.imag == pytest.approx(ref.res_ext_grid.q_mvar.iloc[0], abs=1e-7)
    losses = ref.res_line.pl_mw.sum() + ref.res_trafo.pl_mw.sum()
    assert plant.losses_mw() == pytest.approx(losses, abs=1e-7)


@pytest.mark.parametrize("limited", [True, False])
def test_reactive_power_stops_at_the_capability_circle(limited):
    """A reference beyond the rating's circle at the present P is held at its edge."""
    net = benchmark_net("7am")
    plant = Plant(net, PlantConfig(reactive_capability=limited))  # default False
    p, _ = plant.measure().dg(["DG5"])
    s_rated = float(net.sgen.sn_mva[net.sgen.name == "DG5"].iloc[0])
    cap = math.sqrt(s_rated**2 - float(p[0]) ** 2)
    ask = -0.9 * s_rated  # 6.2 Mvar absorbed at 4.92 MW on 6.875 MVA: beyond the 4.8 Mvar circle
    assert -ask > cap + 1.0
    plant.apply(Setpoints(q_ref_mvar={"DG5": ask}))
    plant.advance(60.0)
    p1, q1 = plant.measure().dg(["DG5"])
    # the circle at the prime mover's power: the terminal P plus the stator loss (0.4 %)
    edge = -math.sqrt(s_rated**2 - float(p[0]) ** 2)
    if limited:
        assert float(q1[0]) == pytest.approx(edge, abs=0.03)
        assert math.hypot(float(p1[0]), float(q1[0])) <= s_rated + 2e-3
    else:
        assert float(q1[0]) == pytest.approx(ask, rel=1e-3)


def test_under_excitation_limit_keeps_a_lightly_loaded_machine_in_step():
    """At 1am DG6 makes 0.75 MW of 6.875 MVA: asked for 95 % of its rating absorbed it would lose
    synchronism (the field at its lower limit); the limiter holds it at -0.7 p.u."""
    net = benchmark_net("1am")
    plant = Plant(net, PlantConfig(reactive_capability=True))
    s_rated = float(plant.sn_mva[plant.dg_names.index("DG6")])
    plant.apply(Setpoints(q_ref_mvar={"DG6": -0.95 * s_rated}))
    plant.advance(40.0)
    q = float(plant.measure().dg(["DG6"])[1][0])
    assert q == pytest.approx(-0.7 * s_rated, rel=2e-3)
    free = Plant(net)
    free.apply(Setpoints(q_ref_mvar={"DG6": -0.95 * s_rated}))
    with pytest.raises(SimulationError):
        free.advance(40.0)


def test_a_deep_copy_is_an_independent_plant(plant7):
    """Identification starts each experiment from a copy: the copy shares the (read-only) network
    but no state; it runs exactly as the original would, and leaves the original alone."""
    from mvmpc.plant.events import DGPowerStep, TapCommand

    base = copy.deepcopy(plant7)
    ref = copy.deepcopy(plant7)
    a = copy.deepcopy(base)
    a.schedule([DGPowerStep(2.0, "DG5", 3.0), TapCommand(4.0, 1)])
    a.advance(60.0)  # a new tap: new network arrays for the copy only
    assert a.tap_pos == base.tap_pos + 1
    assert base.t_s == 0.0 and set(base._arrays_by_tap) == {(base.tap_pos,)}
    assert base._net is a._net  # shared, never modified
    b = copy.deepcopy(base)
    b.schedule([DGPowerStep(2.0, "DG5", 3.0), TapCommand(4.0, 1)])
    b.advance(60.0)
    np.testing.assert_array_equal(a.measure().vm_pu, b.measure().vm_pu)
    np.testing.assert_array_equal(base.measure().vm_pu, ref.measure().vm_pu)


@pytest.mark.parametrize("kind", ["rms", "quasi_static"])
def test_a_copy_shares_what_is_read_only_and_runs_apart_from_the_original(kind):
    from mvmpc.plant.common import losses_kernel
    from mvmpc.plant.quasi_static import QuasiStaticPlant

    cls = Plant if kind == "rms" else QuasiStaticPlant
    plant = cls(benchmark_net("7am"))
    plant.advance(2.0)
    v0 = plant.measure().vm_pu
    loss0 = plant.losses_mw()
    compiled = len(losses_kernel.signatures)
    twin = copy.deepcopy(plant)
    # the net and the read-only arrays are shared, the states are not
    assert twin._net is plant._net and twin._load_bus is plant._load_bus
    assert not twin._load_bus.flags.writeable
    if kind == "rms":
        assert twin._x is not plant._x and np.array_equal(twin._x, plant._x)
    # the copy's read-only arguments are the original's: numba compiles nothing new
    assert twin.losses_mw() == loss0 and len(losses_kernel.signatures) == compiled
    twin.schedule([LoadScale(t_s=3.0, load="N18", factor=2.0)])
    twin.advance(10.0)
    plant.advance(10.0)
    assert np.abs(twin.measure().vm_pu - v0).max() > 1e-3  # the copy moved ...
    assert np.abs(plant.measure().vm_pu - v0).max() < 1e-9  # ... the original did not
