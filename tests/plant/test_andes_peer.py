"""Peer check: mvmpc's plant and ANDES 2.0 on a case both can model.

Classical machines (GENCLS, the [sync2] data) on every DG, constant-impedance loads, the benchmark
at 7am, load N03 (1.7 MW) tripled at t = 1 s. Both integrate with the trapezoidal rule at
h = 0.01 s but solve different formulations (ANDES: the full DAE with Newton; mvmpc: the
network eliminated by a Z-bus fixed point), written independently.
"""

import numpy as np
import pytest

andes = pytest.importorskip("andes")

from mvmpc.bench.andes_peer import run_andes_load_step  # noqa: E402
from mvmpc.network import benchmark_net  # noqa: E402
from mvmpc.plant import LoadModel, Plant, PlantConfig  # noqa: E402
from mvmpc.plant import kernel as K  # noqa: E402
from mvmpc.plant.events import LoadScale  # noqa: E402

pytestmark = pytest.mark.slow

T_EVENT, T_END, H = 1.0, 10.0, 0.01
# stated tolerances of the peer check
TOL_DELTA_RAD = 1e-4  # measured: 9e-6 rad, against a swing of 0.024 rad
TOL_VM_PU = 2e-5  # measured: 2e-6 p.u., against a voltage change of 7e-3 p.u.


def _mvmpc_run(h):
    net = benchmark_net("7am")
    cfg = PlantConfig(step_s=h, load_model=LoadModel.constant_impedance(),
                      dg_models={n: "sync2" for n in net.sgen.name})
    plant = Plant(net, cfg)
    plant.schedule([LoadScale(T_EVENT, "N03", 3.0)])
    t = np.round(np.arange(0.0, T_END + 1e-9, 0.05), 10)
    delta, vm = [], []
    for tk in t:
        plant.advance(float(tk))
        delta.append(plant._x[:, K.X_DELTA].copy())
        vm.append(plant.measure().vm_pu)
    return t, np.array(delta), np.array(vm), plant.bus_names, plant.dg_names


@pytest.fixture(scope="module")
def runs():
    a = run_andes_load_step(benchmark_net("7am"), load_name="N03", scale=3.0, t_event_s=T_EVENT,
                            t_end_s=T_END, h_s=H,
                            machine="GENCLS")
    return a, _mvmpc_run(H)


def _interp(t_src, y_src, t):
    return np.column_stack([np.interp(t, t_src, y_src[:, k]) for k in range(y_src.shape[1])])


def test_rotor_angles_and_voltages_agree(runs):
    a, (t, delta, vm, bus_names, dg_names) = runs
    assert list(a["dg_names"]) == list(dg_names)
    # ANDES puts its post-event samples 1e-4 s late; compare on our grid away from the step
    mask = np.abs(t - T_EVENT) > 0.02
    d_a = _interp(a["t_s"], a["delta_rad"], t)
    assert np.max(np.abs(delta[mask] - d_a[mask])) < TOL_DELTA_RAD
    col = [list(a["bus_names"]).index(b) for b in bus_names]
    v_a = _interp(a["t_s"], a["vm_pu"][:, col], t)
    assert np.max(np.abs(vm[mask] - v_a[mask])) < TOL_VM_PU
    # the event really moved things: the comparison is not of two flat lines
    assert np.ptp(delta, axis=0).max() > 100 * TOL_DELTA_RAD
    assert np.ptp(vm, axis=0).max() > 100 * TOL_VM_PU


def test_halving_step_changes_trajectories_little(runs):
    _, (_t, delta, vm, *_rest) = runs
    _t2, delta2, vm2, *_ = _mvmpc_run(H / 2)
    # the trapezoidal phase error of the ~3 Hz swing accumulates over the run: measured 5e-4 rad
    # (2 % of the swing) between h = 0.01 s and 0.005 s; the mean level agrees much better
    assert np.max(np.abs(delta - delta2)) < 1e-3
    assert np.max(np.abs(vm - vm2)) < 2e-4
    assert abs(delta[-40:].mean() - delta2[-40:].mean()) < 1e-4
