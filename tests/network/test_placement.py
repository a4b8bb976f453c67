"""The placement evaluator agrees with runpp and accepts the shipped placement."""

import pytest

from mvmpc.network.placement import PlacementEvaluator, search_placements
from mvmpc.network.tables import assumptions


def test_shipped_placement_meets_the_facts():
    facts = PlacementEvaluator().evaluate(assumptions()["placement"])
    assert facts.ok
    # the brief's numbers, obtained independently of this code
    assert facts.n18_7am_unity == pytest.approx(1.102, abs=1e-3)
    assert facts.n18_1am_pf_min == pytest.approx(1.103, abs=1e-3)


def test_a_bad_placement_fails():
    p = dict(assumptions()["placement"])
    p["DG2"], p["DG3"] = p["DG3"], p["DG2"]  # the 3.2 MW turbogas at the busbar end
    p["DG1"] = "N04"
    assert not PlacementEvaluator().evaluate(p).ok


def test_search_returns_only_valid_placements():
    found = search_placements(60, seed=3)
    ev = PlacementEvaluator()
    for placement, facts in found:
        assert facts.ok and ev.evaluate(placement).ok
