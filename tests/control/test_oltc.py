"""Tests of the slack-driven OLTC logic (mvmpc.control.oltc), table-driven."""

from __future__ import annotations

import pytest

from mvmpc.control.oltc import (
    TAP_STEP_LOWER_VOLTAGE,
    TAP_STEP_RAISE_VOLTAGE,
    OLTCConfig,
    PerNodeSlackOLTCLogic,
    SlackOLTCLogic,
)

UP = (0.0, 0.01)  # eps2 > eps1: upper bound violated -> lower the voltage
DOWN = (0.01, 0.0)  # eps1 > eps2: lower bound violated -> raise the voltage
NONE = (0.0, 0.0)


def run(logic, eps_of_t, t_end, T=2.0, tap0=0):
    """Sample every T s from 0 to t_end; apply each command to the tap; return the switches."""
    tap = tap0
    switches = []
    n = round(t_end / T)
    for i in range(n + 1):
        t = i * T
        e1, e2 = eps_of_t(t)
        cmd = logic.step(t, e1, e2, tap)
        assert cmd in (-1, 0, 1)
        if cmd:
            tap += cmd
            switches.append((t, cmd, tap))
    return switches


def test_plant_convention_of_the_command():
    # HV-side tap changer: a higher tap position lowers the MV busbar voltage
    assert TAP_STEP_LOWER_VOLTAGE == +1
    assert TAP_STEP_RAISE_VOLTAGE == -1


@pytest.mark.parametrize(
    ("eps1", "eps2", "expected"),
    [
        (0.0, 0.0, 0),  # bounds met
        (0.0, 0.02, +1),  # only the upper bound violated -> lower the voltage
        (0.01, 0.03, +1),  # both, upper more
        (0.02, 0.0, -1),  # only the lower bound violated -> raise the voltage
        (0.03, 0.01, -1),  # both, lower more
        (0.02, 0.02, 0),  # equal nonzero slacks: no action
        (0.0, 5e-5, 0),  # below the threshold (solver noise)
        (5e-5, 0.0, 0),
        (0.0, 2e-4, +1),  # just above it
        (2e-4, 0.0, -1),
    ],
)
def test_three_cases_of_delta_eps(eps1, eps2, expected):
    logic = SlackOLTCLogic(OLTCConfig(dwell_time_s=0.0))
    assert logic.condition(eps1, eps2) == expected
    assert logic.step(0.0, eps1, eps2, 0) == expected  # zero dwell: immediate


@pytest.mark.parametrize(
    ("dwell_s", "T", "first_switch_s"),
    [
        (75.0, 2.0, 76.0),  # the paper's Ts with T = 2 s: 38 samples after first seen
        (76.0, 2.0, 76.0),
        (74.0, 2.0, 74.0),
        (10.0, 2.0, 10.0),
        (7.0, 3.0, 9.0),
        (75.0, 1.0, 75.0),
        (0.0, 2.0, 0.0),
    ],
)
@pytest.mark.parametrize(("eps", "cmd"), [(UP, +1), (DOWN, -1)])
def test_dwell_time_before_first_switch(dwell_s, T, first_switch_s, eps, cmd):
    logic = SlackOLTCLogic(OLTCConfig(dwell_time_s=dwell_s))
    switches = run(logic, lambda t: eps, first_switch_s + 0.5 * dwell_s, T=T)
    assert switches[0][:2] == (first_switch_s, cmd)


def test_dwell_time_restarts_after_every_switch():
    logic = SlackOLTCLogic()  # Ts = 75 s
    switches = run(logic, lambda t: UP, 400.0)
    assert [s[0] for s in switches] == [76.0, 152.0, 228.0, 304.0, 380.0]
    assert [s[2] for s in switches] == [1, 2, 3, 4, 5]
    assert logic.n_switches == 5 and logic.last_switch_s == 380.0


def test_reversal_right_after_a_switch_waits_a_full_dwell():
    logic = SlackOLTCLogic()
    switches = run(logic, lambda t: UP if t <= 76.0 else DOWN, 300.0)
    assert switches[0] == (76.0, +1, 1)
    # DOWN first seen at 78 s -> switch at 78 + 76 = 154 s (>= 75 s after the previous switch)
    assert switches[1] == (154.0, -1, 0)


@pytest.mark.parametrize(
    ("gap_at", "gap_eps", "expected_first"),
    [
        (70.0, NONE, 148.0),  # lapses at 70 s -> re-armed at 72 s -> 72 + 76
        (70.0, DOWN, 148.0),  # one opposite sample also resets
        (70.0, (0.015, 0.015), 148.0),  # equal nonzero slacks count as "no condition"
        (76.0, NONE, 154.0),  # lapse exactly when the switch was due
        (None, None, 76.0),  # no lapse
    ],
)
def test_timer_resets_when_condition_lapses(gap_at, gap_eps, expected_first):
    logic = SlackOLTCLogic()

    def eps(t):
        return gap_eps if gap_at is not None and t == gap_at else UP

    switches = [s for s in run(logic, eps, 200.0) if s[1] == +1]
    assert switches[0][0] == expected_first


@pytest.mark.parametrize(
    ("tap0", "eps", "expected_taps"),
    [
        (6, UP, []),  # already at the upper end stop: never beyond
        (-6, DOWN, []),
        (5, UP, [6]),  # one step to the end stop, then nothing
        (-5, DOWN, [-6]),
        (6, DOWN, [5, 4, 3]),  # the other direction is allowed
        (0, UP, [1, 2, 3]),
    ],
)
def test_tap_limits(tap0, eps, expected_taps):
    logic = SlackOLTCLogic()
    switches = run(logic, lambda t: eps, 240.0, tap0=tap0)
    assert [s[2] for s in switches] == expected_taps
    assert all(-6 <= s[2] <= 6 for s in switches)


def test_custom_tap_range_and_end_stop_keeps_condition_armed():
    logic = SlackOLTCLogic(OLTCConfig(tap_min=-2, tap_max=2, dwell_time_s=10.0))
    assert run(logic, lambda t: UP, 100.0, tap0=1) == [(10.0, 1, 2)]
    assert logic.armed_direction == +1  # still wants to lower the voltage


def test_reset_forgets_timer_and_time():
    logic = SlackOLTCLogic()
    for i in range(30):  # 58 s of condition
        assert logic.step(2.0 * i, *UP, 0) == 0
    assert logic.armed_since_s == 0.0
    logic.reset()
    assert logic.armed_direction == 0 and logic.armed_since_s is None
    # time may restart after a reset, and the full dwell is needed again
    cmds = [logic.step(2.0 * i, *UP, 0) for i in range(39)]
    assert cmds.index(1) == 38 and sum(cmds) == 1


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((4.0, 0.0, 0.0, 0), "increase"),  # t not increasing (after t = 4)
        ((6.0, float("nan"), 0.0, 0), "finite"),
        ((6.0, 0.0, 0.0, 7), "outside"),
        ((6.0, 0.0, 0.0, 1.0), "int"),
    ],
)
def test_step_input_validation(args, match):
    logic = SlackOLTCLogic()
    logic.step(4.0, 0.0, 0.0, 0)
    with pytest.raises(ValueError, match=match):
        logic.step(*args)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("dwell_time_s", -1.0),
        ("dwell_time_s", float("inf")),
        ("threshold_pu", -1e-4),
        ("tap_min", 1.5),
        ("tap_max", -7),
    ],
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        OLTCConfig(**{field: value})


# ------------------------------------------------------------------- per-node slacks (variant)

# per-node slack vectors over 3 nodes: (eps1_nodes, eps2_nodes)
P_UP = ((0.0, 0.0, 0.0), (0.0, 0.01, 0.0))  # node 1 too high -> lower the voltage
P_DOWN = ((0.0, 0.0, 0.02), (0.0, 0.0, 0.0))  # node 2 too low -> raise it
P_BOTH = ((0.0, 0.0, 0.02), (0.03, 0.0, 0.0))  # node 0 too high, node 2 too low -> nothing
P_NONE = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def run_nodes(logic, eps_of_t, t_end, T=2.0, tap0=0):
    """As :func:`run` for the per-node logic; returns the switches."""
    tap = tap0
    switches = []
    for i in range(round(t_end / T) + 1):
        t = i * T
        e1, e2 = eps_of_t(t)
        cmd = logic.step(t, e1, e2, tap)
        assert cmd in (-1, 0, 1)
        if cmd:
            tap += cmd
            switches.append((t, cmd, tap))
    return switches


@pytest.mark.parametrize(
    ("eps1_nodes", "eps2_nodes", "expected", "blocking"),
    [
        ((0, 0, 0), (0, 0, 0), 0, ()),  # all bounds met
        ((0, 0, 0), (0, 0.02, 0), +1, ()),  # one node too high -> lower the voltage
        ((0, 0, 0), (0.01, 0.02, 0.005), +1, ()),  # several too high
        ((0, 0.02, 0), (0, 0, 0), -1, ()),  # one node too low -> raise it
        ((0.01, 0, 0.03), (0, 0, 0), -1, ()),
        ((0, 0, 0.02), (0.03, 0, 0), 0, (0, 2)),  # opposite violations: no tap, conflict
        ((0, 0.01, 0), (0, 0.01, 0), 0, (1,)),  # one node both ways (band too narrow)
        ((0, 0, 0), (0, 5e-5, 0), 0, ()),  # below the threshold (solver noise)
        ((0, 5e-5, 0), (0, 0.02, 0), +1, ()),  # opposite slack below threshold: ignored
        ((0, 0, 0), (0, 2e-4, 0), +1, ()),  # just above it
        ((2e-4,), (0.0,), -1, ()),  # a single node
    ],
)
def test_per_node_cases(eps1_nodes, eps2_nodes, expected, blocking):
    logic = PerNodeSlackOLTCLogic(OLTCConfig(dwell_time_s=0.0))
    assert logic.condition(eps1_nodes, eps2_nodes) == (expected, blocking)
    assert logic.step(0.0, eps1_nodes, eps2_nodes, 0) == expected  # zero dwell: immediate
    assert logic.conflict is bool(blocking)
    assert logic.conflict_nodes == blocking
    assert logic.n_conflicts == int(bool(blocking))


@pytest.mark.parametrize(
    ("eps", "margin_lo", "margin_hi", "expected", "blocking"),
    [
        # node 1 too high; node 0 is 0.01 above its lower bound: one tap (0.015) would push it out
        (P_UP, (0.01, 0.0, 0.05), (0.1, 0.0, 0.1), 0, (0,)),
        (P_UP, (0.02, 0.0, 0.05), (0.1, 0.0, 0.1), +1, ()),  # enough room everywhere
        (P_UP, (0.02, -0.5, 0.05), (0.1, -0.1, 0.1), +1, ()),  # the asking node is exempt
        # node 2 too low; node 1 is near its upper bound: no raise
        (P_DOWN, (0.1, 0.1, 0.0), (0.1, 0.005, 0.0), 0, (1,)),
        (P_DOWN, (0.1, 0.1, 0.0), (0.1, 0.05, 0.0), -1, ()),
        (P_UP, None, None, +1, ()),  # margins not given: slack rule only
    ],
)
def test_per_node_tap_withheld_without_margin(eps, margin_lo, margin_hi, expected, blocking):
    logic = PerNodeSlackOLTCLogic(OLTCConfig(dwell_time_s=0.0), tap_voltage_step_pu=0.015)
    kw = {} if margin_lo is None else {"margin_lo_pu": margin_lo, "margin_hi_pu": margin_hi}
    assert logic.step(0.0, *eps, 0, **kw) == expected
    assert logic.conflict_nodes == blocking
    # margins are ignored without tap_voltage_step_pu
    plain = PerNodeSlackOLTCLogic(OLTCConfig(dwell_time_s=0.0))
    assert plain.step(0.0, *eps, 0, **kw) == (+1 if eps is P_UP else -1)


@pytest.mark.parametrize(("eps", "cmd"), [(P_UP, +1), (P_DOWN, -1)])
@pytest.mark.parametrize(
    ("dwell_s", "T", "first_switch_s"),
    [(75.0, 2.0, 76.0), (10.0, 2.0, 10.0), (7.0, 3.0, 9.0), (0.0, 2.0, 0.0)],
)
def test_per_node_dwell_time_same_as_paper_logic(dwell_s, T, first_switch_s, eps, cmd):
    logic = PerNodeSlackOLTCLogic(OLTCConfig(dwell_time_s=dwell_s))
    switches = run_nodes(logic, lambda t: eps, first_switch_s + 0.5 * dwell_s, T=T)
    assert switches[0][:2] == (first_switch_s, cmd)


def test_per_node_dwell_restarts_after_every_switch_and_end_stops_hold():
    logic = PerNodeSlackOLTCLogic()
    switches = run_nodes(logic, lambda t: P_UP, 400.0, tap0=3)
    assert [s[0] for s in switches] == [76.0, 152.0, 228.0]
    assert [s[2] for s in switches] == [4, 5, 6]  # then the end stop
    assert logic.armed_direction == +1 and logic.n_switches == 3


@pytest.mark.parametrize(
    ("gap_eps", "expected_first"),
    [
        (P_NONE, 148.0),  # lapses at 70 s -> re-armed at 72 s -> 72 + 76
        (P_BOTH, 148.0),  # a conflict sample disarms the timer too
        (P_DOWN, 148.0),
    ],
)
def test_per_node_timer_resets_on_lapse_or_conflict(gap_eps, expected_first):
    logic = PerNodeSlackOLTCLogic()
    switches = run_nodes(logic, lambda t: gap_eps if t == 70.0 else P_UP, 200.0)
    assert next(s for s in switches if s[1] == +1)[0] == expected_first
    assert logic.n_conflicts == (1 if gap_eps is P_BOTH else 0)


def test_per_node_persistent_conflict_never_taps_and_is_counted():
    logic = PerNodeSlackOLTCLogic(OLTCConfig(dwell_time_s=10.0))
    assert run_nodes(logic, lambda t: P_BOTH, 200.0) == []
    assert logic.n_conflicts == 101 and logic.conflict and logic.conflict_nodes == (0, 2)
    logic.reset()
    assert logic.n_conflicts == 0 and not logic.conflict and logic.conflict_nodes == ()


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        ((4.0, (0, 0), (0, 0), 0), {}, "increase"),
        ((6.0, (0, float("nan")), (0, 0), 0), {}, "eps1_nodes"),
        ((6.0, (0, 0), (0, 0, 0), 0), {}, "eps2_nodes"),
        ((6.0, (), (), 0), {}, "eps1_nodes"),
        ((6.0, (0, 0), (0, 0), 7), {}, "outside"),
        ((6.0, (0, 0), (0, 0), 1.0), {}, "int"),
        ((float("inf"), (0, 0), (0, 0), 0), {}, "finite"),
        ((6.0, (0, 0), (0, 0.1), 0), {"margin_lo_pu": (0.1, 0.1)}, "margin"),
    ],
)
def test_per_node_step_input_validation(args, kwargs, match):
    logic = PerNodeSlackOLTCLogic()
    logic.step(4.0, (0, 0), (0, 0), 0)
    with pytest.raises(ValueError, match=match):
        logic.step(*args, **kwargs)


@pytest.mark.parametrize("value", [0.0, -0.01, float("nan"), True, "0.015"])
def test_per_node_bad_tap_voltage_step_names_the_field(value):
    with pytest.raises(ValueError, match="tap_voltage_step_pu"):
        PerNodeSlackOLTCLogic(tap_voltage_step_pu=value)
