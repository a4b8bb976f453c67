"""The integrator's shortcuts against what they stand for: the iteration matrix's device blocks
moved to new power-factor references against finite differences at those references, the network
warm start against the network solution, and a run with references changing every 2 s against
the same run with the Newton iteration converged far tighter."""

import dataclasses

import numpy as np
import pytest

from mvmpc.network import benchmark_net, control_setup
from mvmpc.plant import Plant, PlantConfig
from mvmpc.plant import kernel as K
from mvmpc.plant.events import DGPowerStep, LoadScale
from mvmpc.signals import Setpoints

MANIPULATED = list(control_setup().manipulated_dgs)


def _plant(config=None):
    return Plant(benchmark_net("1pm"), config, initial_pf=dict.fromkeys(MANIPULATED, 0.95))


def test_reference_update_of_the_device_blocks_equals_new_blocks():
    plant = _plant()
    plant.advance(1.0)  # the plant builds its iteration matrix and network response
    fx0, fv0, _, _, _, _, _, px, pv = plant._local_blocks()
    kpf0 = plant._effective_kpf()
    plant.apply(Setpoints(pf_ref={d: pf for d, pf in zip(MANIPULATED, (0.9, 0.8, 1.0, 0.85, 0.7),
                                                          strict=True)}))
    dkpf = plant._effective_kpf() - kpf0
    assert np.count_nonzero(dkpf) == len(MANIPULATED)
    fx, fv = fx0.copy(), fv0.copy()
    K.reference_block_update(fx, fv, px, pv, plant._ityp, plant._par, dkpf)
    fresh_x, fresh_v = plant._local_blocks()[:2]
    for moved, old, fresh in ((fx, fx0, fresh_x), (fv, fv0, fresh_v)):
        scale = np.abs(fresh).max()
        change = np.abs(fresh - old).max()
        # the references moved the blocks visibly; the update reproduces the new ones to the
        # finite differences' own accuracy
        assert change > 1e-3 * scale
        assert np.abs(moved - fresh).max() < 1e-3 * change


def test_network_warm_start_is_second_order_in_the_voltage_change():
    plant = _plant(PlantConfig(rest_tol=0.0))  # integrated though at rest: builds the response
    plant.advance(1.0)
    x0 = plant._x.copy()
    v0 = plant._vj.copy()
    args = plant._kargs()
    ityp, par, u, _, _, ymach = args[:6]
    errors = []
    for size in (1e-2, 1e-3):
        x1 = x0.copy()
        x1[:, K.X_DELTA] += size * np.linspace(-1.0, 1.0, len(x0))
        x1[:, K.X_EQS] += 0.5 * size
        exact = v0.copy()
        assert K.solve_network(x1, *args, exact, 1e-14, 200) > 0
        guess = v0.copy()
        src = np.array([K._machine_source(ityp[i], x0[i], par[i], ymach[i])
                        for i in range(len(x0))])
        K._predict_voltages(plant._resp, x1, x0, src, guess, ityp, par, u, ymach)
        change = np.abs(exact - v0).max()
        errors.append(np.abs(exact - guess).max())
        assert errors[-1] < 1e-3 * change
    # tenfold smaller moves, about a hundredfold smaller error
    assert errors[1] < errors[0] / 30


def _reference_walk(config):
    """Every manipulated DG's pf reference changed every 2 s for 100 s (a busy controller),
    voltages measured every second."""
    plant = _plant(config)
    rng = np.random.default_rng(5)
    out = []
    for k in range(50):
        pf = dict(zip(MANIPULATED, rng.uniform(0.85, 1.0, len(MANIPULATED)), strict=True))
        plant.apply(Setpoints(pf_ref=pf))
        for j in (1, 2):
            plant.advance(2.0 * k + j)
            out.append(plant.measure().vm_pu)
    return np.array(out), plant.stats


@pytest.fixture(scope="module")
def walks():
    tight = dataclasses.replace(PlantConfig(), newton_tol=1e-13)
    return _reference_walk(PlantConfig()), _reference_walk(tight)


def test_busy_references_give_the_tightly_converged_trajectory(walks):
    (v, stats), (v_tight, _) = walks
    assert np.abs(v - v_tight).max() < 1e-10
    # and the voltages did move (the comparison is not between two resting plants)
    assert np.ptp(v, axis=0).max() > 1e-3
    # the iteration matrix followed the references rather than being rebuilt each time
    assert stats.reference_updates >= 45
    assert stats.jacobian_updates <= 10



def _events_at_rest_between(config):
    """A load step at 5 s and a DG power step at 70 s, each followed by a long settled stretch;
    voltages measured every second up to 150 s."""
    plant = Plant(benchmark_net("7am"), config, initial_pf=dict.fromkeys(MANIPULATED, 0.95))
    load = str(plant.load_names[3])
    plant.schedule([LoadScale(t_s=5.0, load=load, factor=1.5),
                    DGPowerStep(t_s=70.0, dg=plant.dg_names[0], p_mw=0.5)])
    v0 = plant.measure().vm_pu
    out = [plant.advance(float(k)) or plant.measure().vm_pu for k in range(1, 151)]
    return v0, np.array(out), plant.stats


def test_a_settled_plant_is_not_integrated_and_stays_exactly_where_it_is():
    plant = _plant()
    v0 = plant.measure().vm_pu
    plant.advance(60.0)
    assert plant.stats.rest_s == pytest.approx(60.0)
    assert plant.stats.steps == 0
    assert np.array_equal(plant.measure().vm_pu, v0)
    # the same 60 s integrated: the initial state is an equilibrium, it does not move either
    busy = _plant(PlantConfig(rest_tol=0.0))
    busy.advance(60.0)
    assert busy.stats.steps >= 3000 and busy.stats.rest_s == 0.0
    assert np.abs(busy.measure().vm_pu - v0).max() < 1e-10


def test_the_rest_left_out_moves_voltages_by_less_than_its_bound():
    v0, v, stats = _events_at_rest_between(PlantConfig())
    _, v_all, stats_all = _events_at_rest_between(PlantConfig(rest_tol=0.0))
    # both events moved the voltages and were followed by rest that was not integrated
    assert np.abs(v[10] - v0).max() > 1e-3 and np.abs(v[100] - v[60]).max() > 1e-4
    assert stats.rest_s > 60.0 and stats.steps < 0.6 * stats_all.steps
    # what rest_tol = 1e-9 p.u./s leaves out: far below the integrator's own error (1e-5 p.u.)
    assert np.abs(v - v_all).max() < 1e-8


@pytest.mark.parametrize("tol", [-1e-9, float("nan"), float("inf")])
def test_rest_tol_must_be_a_finite_non_negative_number(tol):
    with pytest.raises(ValueError, match="rest_tol"):
        PlantConfig(rest_tol=tol)
