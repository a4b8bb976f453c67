"""mvmpc's MPC controller: the operating band it sets each step is the band less every node's
reserve for one DG's credible active-power step or one load's disconnection, against
pandapower's power flow."""

from __future__ import annotations

import copy

import numpy as np
import pandapower as pp
import pytest

from mvmpc.control.voltage_mpc import VoltageMPCConfig
from mvmpc.control.voltage_mpc_controller import VoltageMPCController
from mvmpc.network import benchmark_net, control_setup
from mvmpc.network.sensitivity import NetworkLinearisation
from mvmpc.signals import Measurement

SETUP = control_setup()


def _measurement(lin: NetworkLinearisation, vm: np.ndarray) -> Measurement:
    return Measurement(t_s=0.0, bus_names=SETUP.controlled_nodes, vm_pu=vm,
                       dg_names=lin.dg_names, p_mw=lin.dg_p_mw.copy(),
                       q_mvar=lin.dg_q_mvar.copy(), tap_pos=None)


@pytest.fixture(scope="module")
def case():
    net = benchmark_net("7am")
    pp.runpp(net, numba=False)
    # pandapower's own load model (constant P and Q) in both the linearisation and the reference
    lin = NetworkLinearisation(net)
    bus_of = dict(zip(net.bus.name, net.bus.index, strict=True))
    rows = [bus_of[n] for n in SETUP.controlled_nodes]
    vm0 = net.res_bus.vm_pu.loc[rows].to_numpy()
    return net, lin, rows, vm0


def _rise(net, rows, vm0, dg: str, p_mw: float, table: str = "sgen") -> np.ndarray:
    """Voltage change at the controlled nodes when ``dg`` (or a load) moves to ``p_mw``
    (pandapower)."""
    n = copy.deepcopy(net)
    getattr(n, table).loc[getattr(n, table).name == dg, "p_mw"] = p_mw
    pp.runpp(n, numba=False)
    return n.res_bus.vm_pu.loc[rows].to_numpy() - vm0


def test_operating_band_is_the_band_less_the_largest_credible_step(case):
    net, lin, rows, vm0 = case
    ctl = VoltageMPCController(lin, SETUP)
    ctl.initialise(_measurement(lin, vm0))
    ctl.step(_measurement(lin, vm0))
    c_min, c_max = ctl.mpc.operating_band
    up = np.zeros(len(rows))
    down = np.zeros(len(rows))
    full_up = np.zeros(len(rows))
    delta = 1e-3  # MW: finite differences of pandapower's power flow
    for name, p, s in zip(lin.dg_names, lin.dg_p_mw, lin.dg_sn_mva, strict=True):
        slope = _rise(net, rows, vm0, name, p + delta) / delta
        up = np.maximum(up, slope * (s - p))      # P up to the rating
        down = np.maximum(down, slope * p)        # P down to zero
        full_up = np.maximum(full_up, _rise(net, rows, vm0, name, s))
    for name, p in zip(net.load.name, net.load.p_mw, strict=True):  # a load disconnecting
        if p > 0:
            slope = -_rise(net, rows, vm0, name, p + delta, "load") / delta
            up = np.maximum(up, slope * p)
    m = ctl.config.margin_pu
    half = 0.5 * (SETUP.v_max_pu - SETUP.v_min_pu)
    np.testing.assert_allclose(SETUP.v_max_pu - c_max, np.clip(up, m, half), rtol=2e-3)
    np.testing.assert_allclose(c_min - SETUP.v_min_pu, np.clip(down, m, half), rtol=2e-3)
    assert np.max(up) > 2 * m  # the reserve, not the margin, sets the band somewhere
    # on the safe side: a whole step to the rating raises no node by more than its reserve
    # (the voltage rises ever less per MW as the DG's P grows)
    assert np.all(full_up <= SETUP.v_max_pu - c_max + 1e-6)


def test_fixed_operating_band_is_the_middle_of_the_band(case):
    _net, lin, _rows, vm0 = case
    ctl = VoltageMPCController(lin, SETUP, config=VoltageMPCConfig(operating_band="fixed"))
    ctl.initialise(_measurement(lin, vm0))
    ctl.step(_measurement(lin, vm0))
    c_min, c_max = ctl.mpc.operating_band
    np.testing.assert_allclose(c_min, 0.95)
    np.testing.assert_allclose(c_max, 1.05)


def test_unknown_operating_band_is_refused():
    with pytest.raises(ValueError, match="operating_band"):
        VoltageMPCConfig(operating_band="wide")


def test_a_measurement_without_a_tap_linearises_at_the_nets_own_position(case):
    net, _lin, _rows, vm0 = case
    from mvmpc.network.benchmark import OLTC_NAME

    lin = NetworkLinearisation(net, oltc=OLTC_NAME)
    ctl = VoltageMPCController(lin, SETUP)
    ctl.initialise(_measurement(lin, vm0))  # tap_pos None
    ctl.step(_measurement(lin, vm0))
    own = int(net.trafo.tap_pos[net.trafo.name == OLTC_NAME].iloc[0])
    assert ctl.sensitivities.tap_pos == own


def test_the_compiled_reading_equals_the_checked_one_and_hands_bad_values_back(case):
    from mvmpc.control.operating_point import measured_taps
    from mvmpc.control.reactive import q_bounds_pu

    _net, lin, _rows, vm0 = case
    ctl = VoltageMPCController(lin, SETUP)
    m0 = _measurement(lin, vm0)
    ctl.initialise(m0)
    rng = np.random.default_rng(4)
    m = Measurement(t_s=2.0, bus_names=m0.bus_names, vm_pu=vm0 + 1e-3 * rng.normal(size=vm0.size),
                    dg_names=m0.dg_names, p_mw=m0.p_mw * 1.02, q_mvar=m0.q_mvar + 0.01,
                    tap_pos=None)
    y, p, q, pm, lo, hi, moved = ctl._read_fast(m)
    np.testing.assert_array_equal(y, ctl._point.voltages(m))
    p_ref, q_ref = ctl._point.dg_powers(m)
    np.testing.assert_array_equal(p, p_ref)
    np.testing.assert_array_equal(q, q_ref)
    np.testing.assert_array_equal(pm, p_ref[ctl._manip_cols])
    lo_ref, hi_ref = q_bounds_pu(p_ref[ctl._manip_cols], ctl._s, ctl.limits)
    np.testing.assert_array_equal(lo, lo_ref)
    np.testing.assert_array_equal(hi, hi_ref)
    assert moved == ctl._relin.due(m.t_s, p_ref, q_ref, measured_taps(m))
    far = Measurement(t_s=2.0, bus_names=m.bus_names, vm_pu=m.vm_pu, dg_names=m.dg_names,
                      p_mw=m0.p_mw + 0.5 * lin.dg_sn_mva, q_mvar=m.q_mvar, tap_pos=None)
    assert ctl._read_fast(far)[-1]  # half a rating moved: a refresh
    bad = Measurement(t_s=2.0, bus_names=m.bus_names, vm_pu=np.where(np.arange(vm0.size) == 1,
                                                                    np.nan, m.vm_pu),
                      dg_names=m.dg_names, p_mw=m.p_mw, q_mvar=m.q_mvar, tap_pos=None)
    assert ctl._read_fast(bad) is None  # the checked path says what is wrong
    with pytest.raises(ValueError, match="non-finite voltage"):
        ctl.step(bad)
    partial = Measurement(t_s=2.0, bus_names=m.bus_names, vm_pu=m.vm_pu,
                          dg_names=m.dg_names[1:], p_mw=m.p_mw[1:], q_mvar=m.q_mvar[1:],
                          tap_pos=None)
    assert ctl._read_fast(partial) is None  # a DG not reported keeps the net's value there


@pytest.mark.parametrize(("moved", "offset_expected"), [(True, False), (False, True)])
def test_a_tap_step_the_measurement_shows_is_not_predicted_again(case, moved, offset_expected):
    """A commanded tap step is added to the MPC's prediction until the measurement shows it
    (then its effect is in the measured voltages) and no longer: the sample after the change
    predicted it twice, which released the DGs' reactive power and overshot."""
    from dataclasses import replace as dc_replace

    from mvmpc.control.tap_coordination import TapCoordinationConfig
    from mvmpc.network.benchmark import OLTC_NAME

    net, _lin, _rows, vm0 = case
    lin = NetworkLinearisation(net, oltc=OLTC_NAME)
    own = int(net.trafo.tap_pos[net.trafo.name == OLTC_NAME].iloc[0])
    ctl = VoltageMPCController(lin, SETUP, tap=TapCoordinationConfig(busbar=None))
    m0 = dc_replace(_measurement(lin, vm0), tap_pos=own)
    ctl.initialise(m0)
    (coord,) = ctl._taps
    coord.pending, coord._tap_at_command = (0.0, +1), own  # commanded at t = 0
    offsets = []
    inner = ctl.mpc.step

    def spy(y, lo, hi, offset=None):
        offsets.append(offset)
        return inner(y, lo, hi, offset)

    ctl.mpc.step = spy
    # 6 s later: past the 5-s operating time, within its sample of grace
    ctl.step(dc_replace(m0, t_s=6.0, tap_pos=own + 1 if moved else own))
    assert (offsets[0] is not None) is offset_expected
    assert (coord.pending is None) is moved
