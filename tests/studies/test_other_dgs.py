"""``other_dgs``: the DGs a strategy does not set follow a local law in every strategy.

Checked in closed loop on the plant: with ``fixed_pf`` every DG outside the manipulated ones
settles at ``Q = -P tan(acos 0.95)`` (the law's definition) while the strategy keeps its own DG
at unity; with ``unity`` they stay at ``Q = 0``.
"""

from __future__ import annotations

import math
import typing

import pytest

from mvmpc.control.local_laws import NoControl
from mvmpc.network.user_config import ConfigError, ControlConfigSpec
from mvmpc.scenarios.closed_loop import ClosedLoopSpec, run_controller
from mvmpc.studies.compare_config import compare_config_from_mapping
from mvmpc.studies.strategies import (
    OTHER_DG_LAWS,
    REGISTRY,
    STUDY_PLANT,
    CompareRun,
    StudyInputs,
    build_context,
    with_other_dgs,
)


def test_config_offers_the_strategies_laws():
    field = ControlConfigSpec.model_fields["other_dgs"]
    assert typing.get_args(field.annotation) == OTHER_DG_LAWS
    assert field.default == "unity"


def _closed_loop(net, law):
    cc = compare_config_from_mapping({"other_dgs": law}, net)
    run = CompareRun("r", 0, "base", 30.0)
    ctx = build_context(REGISTRY["no_control"], run=run, setup=cc.setup, net=cc.net,
                        local_dgs=cc.setup.manipulated_dgs, inputs=StudyInputs())
    ctl = with_other_dgs(NoControl(name="no_control"), ctx, cc.user.spec.other_dgs)
    spec = ClosedLoopSpec(name="other", hour="base", duration_s=30.0, net=cc.net,
                          plant=STUDY_PLANT)
    res = run_controller(spec, ctl, cc.setup)
    return cc, ctl, res.frame.iloc[-1]


@pytest.mark.parametrize("law", ["fixed_pf", "unity"])
def test_other_dgs_follow_their_law_in_closed_loop(make_nets, law):
    net = make_nets.cigre_mv()
    cc, ctl, last = _closed_loop(net, law)
    manip = set(cc.setup.manipulated_dgs)
    others = [str(d) for d in cc.net.sgen.name if str(d) not in manip]
    assert manip == {"WKA 7"} and len(others) == 8
    assert ctl.name == "no_control"
    tan = math.tan(math.acos(0.95)) if law == "fixed_pf" else 0.0
    for d in others:
        assert last[f"q_mvar:{d}"] == pytest.approx(-last[f"p_mw:{d}"] * tan, abs=1e-5), d
    assert last["q_mvar:WKA 7"] == pytest.approx(0.0, abs=1e-5)
    assert cc.user.info["other_dgs"].startswith(law)


def test_unknown_law_is_a_config_error(make_nets):
    with pytest.raises(ConfigError, match="other_dgs") as err:
        compare_config_from_mapping({"other_dgs": "droop"}, make_nets.cigre_mv())
    assert "\n" not in str(err.value) and "cosphi_p" in str(err.value)
