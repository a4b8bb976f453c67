"""Several HV/MV substations: every external grid a slack, one OLTC per substation.

mv_oberrhein as pandapower ships it has two substations, each behind its own external grid.
A tap on one substation's transformer moves the feeders it supplies and nothing else; the
settled plant is pandapower's power flow at the new taps. Which buses a substation supplies is
taken from pandapower's own split (``mv_oberrhein(separation_by_sub=True)``), independent of
mvmpc's.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pytest

from mvmpc.network.sources import load_source
from mvmpc.plant import LoadModel, Plant, PlantConfig
from mvmpc.plant.events import TapCommand, TapStuck
from mvmpc.plant.quasi_static import QuasiStaticPlant
from mvmpc.signals import Setpoints

OLTCS = ("HV/MV Transformer 0", "HV/MV Transformer 1")
CONST_P = PlantConfig(load_model=LoadModel(z_p=0.0, i_p=0.0, z_q=0.0, i_q=0.0))


@pytest.fixture(scope="module")
def oberrhein():
    net = load_source("pandapower:mv_oberrhein").net
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parts = pn.mv_oberrhein(separation_by_sub=True)
    subs = []
    for part in parts:  # which substation each part hangs from: its external grid's bus name
        eg_bus = str(part.bus.name.at[int(part.ext_grid.bus.iloc[0])])
        subs.append((eg_bus, set(part.bus.name.astype(str))))
    by_trafo = {}
    for name in OLTCS:
        tr = net.trafo[net.trafo.name == name].iloc[0]
        hv = str(net.bus.name.at[int(tr.hv_bus)])
        by_trafo[name] = next(b for eg, b in subs if eg == hv)
    return net, by_trafo


def _runpp_vm(net, taps, p_mw, q_mvar, names):
    ref = copy.deepcopy(net)
    for name, t in taps.items():
        ref.trafo.loc[ref.trafo.name == name, "tap_pos"] = t
    ref.sgen["p_mw"] = p_mw
    ref.sgen["q_mvar"] = q_mvar
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(ref, numba=False, init="dc", tolerance_mva=1e-11, max_iteration=30)
    vm = dict(zip(ref.bus.name.astype(str), ref.res_bus.vm_pu.to_numpy(float), strict=True))
    return np.array([vm[n] for n in names])


@pytest.mark.parametrize("plant_cls", [Plant, QuasiStaticPlant])
def test_a_tap_moves_only_its_own_substations_feeders(oberrhein, plant_cls):
    net, by_trafo = oberrhein
    plant = plant_cls(net, CONST_P, oltc=OLTCS)
    assert plant.oltc_names == OLTCS and plant.tap_positions == {"HV/MV Transformer 0": -2,
                                                                  "HV/MV Transformer 1": -3}
    names = plant.bus_names
    before = plant.measure().vm_pu
    plant.apply(Setpoints(tap_steps={OLTCS[1]: +1}))
    plant.advance(60.0)
    m = plant.measure()
    assert m.tap_positions == {OLTCS[0]: -2, OLTCS[1]: -2} and m.tap_pos == -2
    assert plant.tap_operations_by_oltc == {OLTCS[0]: 0, OLTCS[1]: 1}
    moved = np.abs(m.vm_pu - before)
    own = np.array([n in by_trafo[OLTCS[1]] for n in names])
    other = np.array([n in by_trafo[OLTCS[0]] for n in names])
    assert own.sum() + other.sum() == len(names)
    assert moved[other].max() < 1e-6  # the other substation's feeders do not move
    vn = dict(zip(net.bus.name.astype(str), net.bus.vn_kv.astype(float), strict=True))
    mv = np.array([vn[n] <= 36.0 for n in names])
    # its own MV feeders all move down by about one step (the HV bus is the slack)
    assert moved[own & mv].min() > 5e-3 and np.all((m.vm_pu - before)[own & mv] < 0)
    ref = _runpp_vm(net, m.tap_positions, *m.dg(plant.dg_names), names)
    assert np.max(np.abs(m.vm_pu - ref)) < 1e-5
    # both grids supply their own part; the total is what the plant reports
    s = plant.grid_powers()
    assert len(s) == 2 and abs(complex(s.sum()) - plant.grid_power()) < 1e-9


def test_taps_of_each_substation_are_their_own_mechanism(oberrhein):
    net, _ = oberrhein
    plant = QuasiStaticPlant(net, oltc=OLTCS)
    plant.schedule([TapStuck(1.0, oltc=OLTCS[0]), TapCommand(2.0, +1, OLTCS[0]),
                    TapCommand(2.0, -1, OLTCS[1])])
    plant.advance(20.0)
    assert plant.tap_positions == {OLTCS[0]: -2, OLTCS[1]: -4}  # the stuck one stays
    assert plant.stats.taps_stuck == 1
    # unnamed commands go to the first OLTC; an unknown name is refused before anything moves
    with pytest.raises(KeyError, match="unknown OLTC"):
        plant.apply(Setpoints(tap_step=1, tap_steps={"nope": 1}))
    assert plant.tap_positions == {OLTCS[0]: -2, OLTCS[1]: -4}
