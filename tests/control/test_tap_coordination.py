"""The MPC's tap coordination: busbar rule, slack rule, veto, one command at a time."""

from __future__ import annotations

import numpy as np
import pytest

from mvmpc.control.local_laws import VoltageRelayConfig
from mvmpc.control.tap_coordination import TapCoordinationConfig, TapCoordinator
from mvmpc.signals import Measurement

NODES = 3
Y_MIN, Y_MAX = np.full(NODES, 0.905), np.full(NODES, 1.095)
UP, DOWN = np.full(NODES, -0.015), np.full(NODES, 0.015)
ZERO = np.zeros(NODES)


def _m(t, v_busbar, tap=-3):
    return Measurement(t_s=t, bus_names=("N02",), vm_pu=np.array([v_busbar]), dg_names=(),
                       p_mw=np.zeros(0), q_mvar=np.zeros(0), tap_pos=tap)


def _run(coord, seq, y_end=None, eps_hi=ZERO, tap=-3):
    out = []
    for t, v in seq:
        out.append(coord.step(_m(t, v, tap), y_end=np.full(NODES, 1.0) if y_end is None else
                              y_end, y_min=Y_MIN, y_max=Y_MAX, eps_lo_late=ZERO,
                              eps_hi_late=eps_hi, dv_up=UP, dv_down=DOWN))
    return out


def test_busbar_rule_after_its_delay_then_one_command_at_a_time():
    coord = TapCoordinator(TapCoordinationConfig(slack_rule=False), 2.0)
    coord.reset(_m(0.0, 1.036))
    out = _run(coord, [(2.0 * k, 1.036) for k in range(0, 40)])
    first = out.index(1)
    assert first * 2.0 == pytest.approx(30.0)  # the relay's 30-s delay
    # pending: no second command until the tap has moved (it never does here) or the OLTC's
    # operating time plus a sample has passed
    assert out[first + 1:first + 3] == [0, 0]
    assert coord.pending is None or coord.pending[0] == first * 2.0


def test_veto_when_the_step_would_cross_the_opposite_bound():
    coord = TapCoordinator(TapCoordinationConfig(slack_rule=False), 2.0)
    coord.reset(_m(0.0, 1.036))
    low_end = np.array([1.0, 0.915, 1.0])  # -0.015 would take node 1 below 0.905
    out = _run(coord, [(2.0 * k, 1.036) for k in range(0, 40)], y_end=low_end)
    assert 1 not in out and coord.n_vetoed >= 1


def test_slack_rule_after_the_dwell_time():
    cfg = TapCoordinationConfig(busbar=None, dwell_time_s=75.0)
    coord = TapCoordinator(cfg, 2.0)
    coord.reset(_m(0.0, 1.0))
    eps = np.array([0.0, 0.002, 0.0])
    out = _run(coord, [(2.0 * k, 1.0) for k in range(0, 50)], eps_hi=eps)
    assert out.index(1) * 2.0 == pytest.approx(76.0)  # the first sample past 75 s


def test_end_stop_and_bad_config():
    coord = TapCoordinator(TapCoordinationConfig(slack_rule=False), 2.0)
    coord.reset(_m(0.0, 1.036, tap=6))
    assert 1 not in _run(coord, [(2.0 * k, 1.036) for k in range(40)], tap=6)
    with pytest.raises(ValueError, match="dwell_time_s"):
        TapCoordinationConfig(dwell_time_s=-1.0)
    with pytest.raises(ValueError, match="tap_min"):
        TapCoordinationConfig(tap_min=3, tap_max=3, busbar=VoltageRelayConfig())


def test_a_callable_tap_effect_is_asked_only_when_a_step_is_about_to_be_commanded():
    """The controller passes the tap effects as callables (they cost power flows): the same
    commands as with arrays, and each asked only at a proposal that passes the end stops."""
    asked = {+1: 0, -1: 0}

    def effect(step, dv):
        def f():
            asked[step] += 1
            return dv
        return f

    seq = [(2.0 * k, 1.036) for k in range(0, 40)]
    plain = TapCoordinator(TapCoordinationConfig(slack_rule=False), 2.0)
    plain.reset(_m(0.0, 1.036))
    expected = _run(plain, seq)
    lazy = TapCoordinator(TapCoordinationConfig(slack_rule=False), 2.0)
    lazy.reset(_m(0.0, 1.036))
    out = [lazy.step(_m(t, v), y_end=np.full(NODES, 1.0), y_min=Y_MIN, y_max=Y_MAX,
                     eps_lo_late=ZERO, eps_hi_late=ZERO, dv_up=effect(+1, UP),
                     dv_down=effect(-1, DOWN)) for t, v in seq]
    assert out == expected and 1 in out
    assert asked[-1] == 0  # never proposed down
    assert asked[+1] == out.count(1)  # once per command (no vetoed proposal here)
