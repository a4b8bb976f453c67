"""Tests of the local laws and the OLTC relay (mvmpc.control.local_laws), table-driven.

Every expected value below is computed by hand from the curve points of the module docstring.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mvmpc.control.base import ControlAction, Controller
from mvmpc.control.local_laws import (
    COSPHI_P_STANDARD,
    QU,
    QU_EU_LINEAR,
    QU_IEEE1547_CAT_B,
    Combined,
    CosPhiCurve,
    CosPhiP,
    CosPhiPConfig,
    FixedPowerFactor,
    FixedPowerFactorConfig,
    NoControl,
    QUConfig,
    QUCurve,
    VoltageRelay,
    VoltageRelayConfig,
    dg_rated_power_mw,
    dg_terminals,
    merge_setpoints,
)
from mvmpc.signals import Measurement, Setpoints

BUSES = ("N02", "N14", "N21")
DGS = ("DGA", "DGB")


def meas(t=0.0, v=None, p=(1.0, 1.0), q=(0.0, 0.0), tap=0):
    """A measurement of three buses (default 1 p.u.) and two DGs."""
    vm = dict.fromkeys(BUSES, 1.0)
    vm.update(v or {})
    return Measurement(t_s=float(t), bus_names=BUSES, vm_pu=np.array([vm[b] for b in BUSES]),
                       dg_names=DGS, p_mw=np.array(p, dtype=float),
                       q_mvar=np.array(q, dtype=float), tap_pos=tap)


# --------------------------------------------------------------------------------------------
# protocol, no control, fixed power factor
# --------------------------------------------------------------------------------------------


def test_every_law_is_a_controller():
    laws = [
        NoControl(), FixedPowerFactor(), CosPhiP(p_rated_mw={"DGA": 5.5}),
        QU(dg_buses={"DGA": "N14"}, rating_mva={"DGA": 4.0}), VoltageRelay(),
        Combined(NoControl(), VoltageRelay()),
    ]
    for law in laws:
        assert isinstance(law, Controller)
        assert law.sampling_time_s == 2.0
        assert law.voltage_references() == {}
    assert [c.name for c in laws] == ["no_control", "fixed_pf_0.95", "cosphi_p",
                                      "qu_ieee1547_cat_b", "relay", "no_control+relay"]


def test_sampling_time_is_configurable():
    assert FixedPowerFactor(sampling_time_s=5.0).sampling_time_s == 5.0
    assert VoltageRelay(VoltageRelayConfig(sampling_time_s=1.0)).sampling_time_s == 1.0


@pytest.mark.parametrize("dgs", [None, ("DGB",)])
def test_no_control_holds_unity_and_never_taps(dgs):
    law = NoControl(dgs=dgs)
    sp0 = law.initialise(meas())
    want = dict.fromkeys(dgs or DGS, 1.0)
    assert dict(sp0.pf_ref) == want and not sp0.q_ref_mvar and sp0.tap_step == 0
    for k, v in enumerate((1.2, 0.8, 1.0)):  # whatever the voltages, nothing changes
        act = law.step(meas(t=2.0 * k, v={"N02": v, "N14": v}, p=(3.0, 0.5)))
        assert dict(act.setpoints.pf_ref) == want and act.setpoints.tap_step == 0
        assert math.isnan(act.eps1) and math.isnan(act.qp_time_s)


@pytest.mark.parametrize("pf", [0.95, 0.9, 1.0])
def test_fixed_power_factor(pf):
    law = FixedPowerFactor(pf=pf, dgs=("DGA",))
    assert dict(law.initialise(meas()).pf_ref) == {"DGA": pf}
    assert dict(law.step(meas(t=0.0, p=(4.0, 2.0))).setpoints.pf_ref) == {"DGA": pf}
    assert law.name == f"fixed_pf_{pf:g}"


def test_unknown_dg_is_named():
    with pytest.raises(KeyError, match="DGX"):
        FixedPowerFactor(dgs=("DGX",)).initialise(meas())


# --------------------------------------------------------------------------------------------
# cos phi (P)
# --------------------------------------------------------------------------------------------

PN = 5.5  # MW


@pytest.mark.parametrize(
    ("p_mw", "pf"),
    [
        (-0.5, 1.0),  # absorbing active power: treated as P = 0
        (0.0, 1.0),
        (1.0, 1.0),  # P/Pn = 0.18: flat part
        (2.75, 1.0),  # P/Pn = 0.5: the knee
        (3.3, 0.98),  # 0.6 -> 1 - 0.1 * 0.1 / 0.5
        (4.125, 0.95),  # 0.75 -> half way
        (4.95, 0.92),  # 0.9
        (5.5, 0.9),  # rated power
        (6.6, 0.9),  # above rated: flat
    ],
)
def test_cosphi_p_characteristic(p_mw, pf):
    law = CosPhiP(p_rated_mw={"DGA": PN, "DGB": 3.2}, dgs=("DGA",))
    sp0 = law.initialise(meas(p=(p_mw, 0.0)))
    assert sp0.pf_ref["DGA"] == pytest.approx(pf, abs=1e-12)
    act = law.step(meas(t=2.0, p=(p_mw, 0.0)))
    assert set(act.setpoints.pf_ref) == {"DGA"} and not act.setpoints.q_ref_mvar
    assert act.setpoints.pf_ref["DGA"] == pytest.approx(pf, abs=1e-12)


def test_cosphi_p_follows_measured_power_and_holds_on_nan():
    law = CosPhiP(p_rated_mw={"DGA": PN, "DGB": 3.2})
    law.initialise(meas(p=(0.0, 0.0)))
    sp = law.step(meas(t=2.0, p=(4.125, 3.2))).setpoints.pf_ref
    assert sp["DGA"] == pytest.approx(0.95) and sp["DGB"] == pytest.approx(0.9)
    sp = law.step(meas(t=4.0, p=(math.nan, 1.6))).setpoints.pf_ref
    assert sp["DGA"] == pytest.approx(0.95)  # held
    assert sp["DGB"] == pytest.approx(1.0)  # 1.6 / 3.2 = 0.5


def test_cosphi_p_curve_points():
    assert COSPHI_P_STANDARD.points == ((0.5, 1.0), (1.0, 0.9))


# --------------------------------------------------------------------------------------------
# Q(U)
# --------------------------------------------------------------------------------------------

RATING = 4.0  # MVA


def qu_law(curve, response_time_s=0.0, **kw):
    return QU(dg_buses={"DGA": "N14"}, rating_mva={"DGA": RATING}, curve=curve,
              response_time_s=response_time_s, **kw)


@pytest.mark.parametrize(
    ("curve", "v_pu", "q_pu"),
    [
        # IEEE 1547-2018 category B: (0.92, +0.44) (0.98, 0) (1.02, 0) (1.08, -0.44)
        (QU_IEEE1547_CAT_B, 0.85, 0.44),  # flat below V1
        (QU_IEEE1547_CAT_B, 0.92, 0.44),
        (QU_IEEE1547_CAT_B, 0.95, 0.22),  # half way V1 -> V2
        (QU_IEEE1547_CAT_B, 0.98, 0.0),
        (QU_IEEE1547_CAT_B, 1.00, 0.0),  # dead band
        (QU_IEEE1547_CAT_B, 1.02, 0.0),
        (QU_IEEE1547_CAT_B, 1.05, -0.22),
        (QU_IEEE1547_CAT_B, 1.065, -0.33),
        (QU_IEEE1547_CAT_B, 1.08, -0.44),
        (QU_IEEE1547_CAT_B, 1.15, -0.44),  # flat above V4
        # European linear: (0.93, +0.33) (1.00, 0) (1.07, -0.33)
        (QU_EU_LINEAR, 0.90, 0.33),
        (QU_EU_LINEAR, 0.93, 0.33),
        (QU_EU_LINEAR, 0.965, 0.165),
        (QU_EU_LINEAR, 1.00, 0.0),
        (QU_EU_LINEAR, 1.035, -0.165),
        (QU_EU_LINEAR, 1.056, -0.264),
        (QU_EU_LINEAR, 1.07, -0.33),
        (QU_EU_LINEAR, 1.10, -0.33),
    ],
)
def test_qu_characteristic_without_filter(curve, v_pu, q_pu):
    law = qu_law(curve)
    assert law.config.filter_coefficient == 0.0
    law.initialise(meas())
    act = law.step(meas(t=0.0, v={"N14": v_pu, "N02": 1.3 - v_pu}))  # only the terminal counts
    assert set(act.setpoints.q_ref_mvar) == {"DGA"} and not act.setpoints.pf_ref
    assert act.setpoints.q_ref_mvar["DGA"] == pytest.approx(q_pu * RATING, abs=1e-12)


def test_qu_initialisation_is_bumpless():
    law = qu_law(QU_IEEE1547_CAT_B, response_time_s=5.0)
    sp0 = law.initialise(meas(q=(-0.7, 0.0)))
    assert dict(sp0.q_ref_mvar) == {"DGA": pytest.approx(-0.7)}


@pytest.mark.parametrize(
    ("response_time_s", "fraction", "tau_s"),
    [
        (5.0, 0.9, 5.0 / math.log(10.0)),  # IEEE 1547 definition: 90 % of the change
        (5.0, 0.95, 5.0 / math.log(20.0)),  # about T / 3
        (10.0, 0.9, 10.0 / math.log(10.0)),
    ],
)
@pytest.mark.parametrize("ts", [2.0, 1.0])
def test_qu_first_order_step_response(response_time_s, fraction, tau_s, ts):
    law = qu_law(QU_IEEE1547_CAT_B, response_time_s=response_time_s,
                 response_fraction=fraction, sampling_time_s=ts)
    assert law.config.time_constant_s == pytest.approx(tau_s)
    law.initialise(meas(q=(0.0, 0.0)))
    final = -0.44 * RATING  # step of the terminal voltage 1.0 -> 1.10 p.u.
    for n in range(1, 8):
        q = law.step(meas(t=n * ts, v={"N14": 1.10})).setpoints.q_ref_mvar["DGA"]
        assert q == pytest.approx(final * (1.0 - math.exp(-n * ts / tau_s)), rel=1e-12)


def test_qu_response_time_is_the_90_percent_time():
    law = qu_law(QU_EU_LINEAR, response_time_s=5.0, sampling_time_s=0.1)
    law.initialise(meas())
    q = [law.step(meas(t=0.1 * n, v={"N14": 0.90})).setpoints.q_ref_mvar["DGA"]
         for n in range(1, 51)]
    assert q[-1] == pytest.approx(0.9 * 0.33 * RATING, rel=1e-9)  # after 50 x 0.1 s = 5 s
    assert np.all(np.diff(q) > 0)  # monotone, no overshoot


def test_qu_holds_on_missing_voltage():
    law = qu_law(QU_IEEE1547_CAT_B, response_time_s=5.0)
    law.initialise(meas())
    q1 = law.step(meas(t=2.0, v={"N14": 1.08})).setpoints.q_ref_mvar["DGA"]
    q2 = law.step(meas(t=4.0, v={"N14": math.nan})).setpoints.q_ref_mvar["DGA"]
    assert q2 == q1 < 0


# --------------------------------------------------------------------------------------------
# the OLTC relay
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("v", "expected"),
    [
        (1.0, 0),
        (1.0124, 0),  # inside vreg + band/2 = 1.0125
        (1.0126, +1),  # above: raise the tap position = lower the voltage
        (1.05, +1),
        (0.9876, 0),
        (0.9874, -1),
        (0.93, -1),
        (math.nan, 0),  # missing measurement: no action
    ],
)
def test_relay_band(v, expected):
    relay = VoltageRelay(delay_s=0.0)  # vreg 1.0, band 0.025
    relay.initialise(meas())
    assert relay.condition(v) == expected
    assert relay.step(meas(t=0.0, v={"N02": v})).setpoints.tap_step == expected


def run_relay(relay, v_of_t, t_end, ts=2.0, tap0=0, dv_per_tap=0.0):
    """Sample every ts; the tap follows each command at once and moves the voltage by
    ``-dv_per_tap`` per position; return the commands (t, step, tap)."""
    tap = tap0
    out = []
    relay.initialise(meas(tap=tap))
    for i in range(round(t_end / ts) + 1):
        t = i * ts
        v = v_of_t(t) - dv_per_tap * (tap - tap0)
        cmd = relay.step(meas(t=t, v={"N02": v}, tap=tap)).setpoints.tap_step
        assert cmd in (-1, 0, 1)
        if cmd:
            tap += cmd
            out.append((t, cmd, tap))
    return out


@pytest.mark.parametrize(
    ("delay_s", "ts", "first_s"),
    [(30.0, 2.0, 30.0), (31.0, 2.0, 32.0), (10.0, 2.0, 10.0), (30.0, 1.0, 30.0),
     (7.0, 3.0, 9.0), (0.0, 2.0, 0.0)],
)
@pytest.mark.parametrize(("v", "cmd"), [(1.04, +1), (0.96, -1)])
def test_relay_delay_before_first_tap(delay_s, ts, first_s, v, cmd):
    relay = VoltageRelay(delay_s=delay_s, sampling_time_s=ts)
    taps = run_relay(relay, lambda t: v, first_s + 0.5 * max(delay_s, ts), ts=ts)
    assert taps[0][:2] == (first_s, cmd)


def test_relay_timer_restarts_after_every_tap():
    relay = VoltageRelay()  # 30 s
    taps = run_relay(relay, lambda t: 1.05, 130.0)
    assert [t for t, _, _ in taps] == [30.0, 60.0, 90.0, 120.0]
    assert [p for _, _, p in taps] == [1, 2, 3, 4]
    assert relay.n_commands == 4 and relay.counters.tap_commands == 4


@pytest.mark.parametrize(
    ("lapse_at", "lapse_v", "first_s"),
    [
        (20.0, 1.0, 52.0),  # back in band at 20 s: re-armed at 22 s -> 22 + 30
        (20.0, 0.95, 52.0),  # the other side also resets
        (20.0, math.nan, 52.0),  # a missing sample too
        (30.0, 1.0, 62.0),  # lapse exactly when the tap was due
        (None, None, 30.0),
    ],
)
def test_relay_needs_the_deviation_continuously(lapse_at, lapse_v, first_s):
    relay = VoltageRelay()
    taps = run_relay(relay, lambda t: lapse_v if t == lapse_at else 1.05, 70.0)
    assert taps[0][:2] == (first_s, +1)


def test_relay_brings_the_busbar_into_band_and_stops():
    # the benchmark at 7am: busbar 1.036 p.u. at tap -3, about 0.0155 p.u. per position
    relay = VoltageRelay()
    taps = run_relay(relay, lambda t: 1.036, 300.0, tap0=-3, dv_per_tap=0.0155)
    assert taps == [(30.0, +1, -2), (60.0, +1, -1)]  # 1.0205 still above 1.0125, 1.005 inside


@pytest.mark.parametrize(
    ("tap0", "v", "expected_taps"),
    [
        (6, 1.05, []),  # at the upper end stop: never beyond
        (5, 1.05, [6]),  # one step, then the end stop
        (-6, 0.95, []),
        (-5, 0.95, [-6]),
        (6, 0.95, [5, 4, 3]),  # the other direction is free
    ],
)
def test_relay_end_stops(tap0, v, expected_taps):
    relay = VoltageRelay()
    taps = run_relay(relay, lambda t: v, 100.0, tap0=tap0)
    assert [p for _, _, p in taps] == expected_taps


def test_relay_custom_limits_and_set_point():
    relay = VoltageRelay(vreg_pu=1.03, band_pu=0.02, tap_min=-2, tap_max=2, delay_s=4.0)
    assert relay.condition(1.041) == +1 and relay.condition(1.039) == 0
    taps = run_relay(relay, lambda t: 1.06, 40.0)
    assert [p for _, _, p in taps] == [1, 2]


def test_relay_rejects_time_going_back():
    relay = VoltageRelay()
    relay.initialise(meas())
    relay.step(meas(t=2.0))
    with pytest.raises(ValueError, match="increase"):
        relay.step(meas(t=2.0))


# --------------------------------------------------------------------------------------------
# Combined
# --------------------------------------------------------------------------------------------


class FakeMPC:
    """A controller reporting slacks and a pf reference for DGA."""

    name = "fake"
    sampling_time_s = 2.0

    def initialise(self, m0):
        return Setpoints(pf_ref={"DGA": 0.97})

    def step(self, m):
        return ControlAction(setpoints=Setpoints(pf_ref={"DGA": 0.9}, tap_step=1), eps1=0.0,
                             eps2=0.02, qp_status=0.0, qp_time_s=1e-4)

    def voltage_references(self):
        return {"N14": 1.05}


@pytest.mark.parametrize(
    ("parts", "pf", "q", "tap"),
    [
        ([Setpoints(pf_ref={"A": 0.9}), Setpoints(pf_ref={"A": 0.95, "B": 1.0})],
         {"A": 0.95, "B": 1.0}, {}, 0),  # later wins
        ([Setpoints(q_ref_mvar={"A": -1.0}), Setpoints(pf_ref={"A": 0.95})],
         {"A": 0.95}, {}, 0),  # a later pf replaces an earlier Q reference
        ([Setpoints(pf_ref={"A": 0.95}), Setpoints(q_ref_mvar={"A": -1.0})],
         {}, {"A": -1.0}, 0),  # and vice versa
        ([Setpoints(pf_ref={"A": 0.9}, q_ref_mvar={"A": 0.5})], {}, {"A": 0.5}, 0),  # Q wins
        ([Setpoints(tap_step=1), Setpoints(tap_step=1), Setpoints(tap_step=-1)], {}, {}, 1),
    ],
)
def test_merge_setpoints(parts, pf, q, tap):
    sp = merge_setpoints(parts)
    assert dict(sp.pf_ref) == pf and dict(sp.q_ref_mvar) == q and sp.tap_step == tap


def test_combined_merges_steps_and_forwards_slacks():
    c = Combined(NoControl(), FakeMPC(), VoltageRelay(delay_s=0.0))
    assert c.name == "no_control+fake+relay"
    sp0 = c.initialise(meas())
    assert dict(sp0.pf_ref) == {"DGA": 0.97, "DGB": 1.0}
    act = c.step(meas(t=0.0, v={"N02": 1.05}))
    assert dict(act.setpoints.pf_ref) == {"DGA": 0.9, "DGB": 1.0}
    assert act.setpoints.tap_step == 2  # the fake's +1 and the relay's +1
    assert (act.eps1, act.eps2, act.qp_status, act.qp_time_s) == (0.0, 0.02, 0.0, 1e-4)
    assert c.voltage_references() == {"N14": 1.05}
    assert c.counters.tap_commands == 1  # the relay's own count
    assert isinstance(c, Controller)


def test_combined_law_and_relay():
    c = Combined(FixedPowerFactor(pf=0.95), VoltageRelay())
    c.initialise(meas())
    acts = [c.step(meas(t=2.0 * k, v={"N02": 1.05})) for k in range(16)]
    assert all(dict(a.setpoints.pf_ref) == {"DGA": 0.95, "DGB": 0.95} for a in acts)
    assert [a.setpoints.tap_step for a in acts].index(1) == 15  # t = 30 s


def test_combined_rejects_mixed_sampling_times():
    with pytest.raises(ValueError, match="sampling time"):
        Combined(NoControl(), VoltageRelay(sampling_time_s=1.0))
    with pytest.raises(ValueError, match="at least one"):
        Combined()


# --------------------------------------------------------------------------------------------
# configurations and helpers
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: FixedPowerFactorConfig(pf=1.2), "power factor"),
        (lambda: FixedPowerFactorConfig(pf=0.0), "power factor"),
        (lambda: FixedPowerFactorConfig(dgs="DG4"), "sequence"),
        (lambda: FixedPowerFactorConfig(dgs=("DG4", "DG4")), "duplicates"),
        (lambda: FixedPowerFactorConfig(sampling_time_s=0.0), "sampling_time_s"),
        (lambda: CosPhiPConfig(p_rated_mw={"A": -1.0}), "p_rated_mw"),
        (lambda: CosPhiPConfig(p_rated_mw={"A": 1.0}, dgs=("B",)), "rated power for"),
        (lambda: QUConfig(dg_buses={"A": "N14"}, rating_mva={}), "rating_mva"),
        (lambda: QUConfig(dg_buses={"A": "N14"}, rating_mva={"B": 1.0}), "no entry"),
        (lambda: QUConfig(dg_buses={"A": "N14"}, rating_mva={"A": 1.0}, response_time_s=-1),
         "response_time_s"),
        (lambda: QUConfig(dg_buses={"A": "N14"}, rating_mva={"A": 1.0}, response_fraction=1.0),
         "response_fraction"),
        (lambda: QUCurve("up", (0.9, 1.1), (-0.4, 0.4)), "must not increase"),
        (lambda: QUCurve("x", (1.0, 1.0), (0.0, 0.0)), "strictly increasing"),
        (lambda: QUCurve("big", (0.9, 1.1), (1.5, -1.5)), "within"),
        (lambda: CosPhiCurve("c", (0.5, 1.0), (1.0, 1.1)), "power factor"),
        (lambda: VoltageRelayConfig(band_pu=0.0), "band_pu"),
        (lambda: VoltageRelayConfig(delay_s=-1.0), "delay_s"),
        (lambda: VoltageRelayConfig(tap_min=3, tap_max=3), "below"),
        (lambda: VoltageRelayConfig(tap_min=1.5), "int"),
        (lambda: VoltageRelayConfig(vreg_pu=1.5), "vreg_pu"),
        (lambda: FixedPowerFactor(FixedPowerFactorConfig(), pf=0.9), "not both"),
    ],
)
def test_configs_are_validated(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_configs_are_frozen():
    cfg = VoltageRelayConfig()
    with pytest.raises(AttributeError):
        cfg.vreg_pu = 1.05  # type: ignore[misc]
    assert (cfg.bus, cfg.vreg_pu, cfg.band_pu, cfg.delay_s, cfg.tap_min, cfg.tap_max) == (
        "N02", 1.0, 0.025, 30.0, -6, 6)


def test_helpers_read_the_benchmark():
    from mvmpc.network import benchmark_net

    net = benchmark_net("7am")
    buses, ratings = dg_terminals(net)
    assert buses["DG2"] == "N18" and buses["DG8"] == "N14"
    assert ratings["DG5"] == pytest.approx(5.5 / 0.8)
    assert dg_rated_power_mw(net)["DG4"] == pytest.approx(3.2)
    law = CosPhiP.for_net(net, dgs=("DG5",))
    # DG5 at 7am: 4.923 MW of 5.5 -> pf = 1 - 0.1 (0.895 - 0.5) / 0.5
    assert law.power_factor("DG5", 4.923) == pytest.approx(1 - 0.2 * (4.923 / 5.5 - 0.5))
    qu = QU.for_net(net, curve=QU_EU_LINEAR, dgs=("DG8",))
    assert qu.name == "qu_eu_linear" and qu.config.dg_buses["DG8"] == "N14"
