"""The stricter verdict (conditions (a)-(d)) and the Pareto front, on small hand-made tables."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from mvmpc.studies.compare_kpis import OSC_LIMIT
from mvmpc.studies.verdict import (
    Q_ENERGY_TOL,
    TIE_TOL_PUS,
    pareto_front,
    pick_candidate,
    verdict,
)

# a complete comparison's strategies would all be expected; these tables name a few
EXPECTED = ("no_control", "qu_eu", "relay", "mpc_exact", "mpc_paper")


def _table(rows: dict[tuple[str, str], dict]) -> pd.DataFrame:
    """compare.csv rows from {(run, strategy): {column: value}} (defaults: ok, no taps, no
    oscillation, no reactive energy, no losses)."""
    out = []
    for (run, s), kv in rows.items():
        row = {"run": run, "strategy": s, "status": "ok", "error": "",
               "violation_integral_pus": 1.0, "osc_reversals": 0, "tap_operations": 0,
               "dg_q_energy_mvarh": 0.0, "losses_mwh": 0.1}
        row.update(kv)
        out.append(row)
    return pd.DataFrame(out)


def _base(run: str = "r1", **cand) -> dict[tuple[str, str], dict]:
    """Every EXPECTED strategy in ``run``; the candidate mpc_exact gets ``cand``."""
    rows = {(run, s): {"violation_integral_pus": 1.0 + i, "dg_q_energy_mvarh": 1.0}
            for i, s in enumerate(EXPECTED)}
    rows[(run, "relay")]["tap_operations"] = 2
    rows[(run, "mpc_exact")] = {"violation_integral_pus": 0.1, "dg_q_energy_mvarh": 2.0,
                                "tap_operations": 1, **cand}
    return rows


def _cond(v, run: str, key: str):
    (rv,) = [r for r in v.runs if r.run == run]
    return next(c for c in rv.conditions if c.key == key), rv


def test_a_winner_wins_every_condition():
    v = verdict(_table(_base()), candidate="mpc_exact", expected=EXPECTED)
    assert v.best == "mpc_exact" and v.holds and not v.failures
    assert v.lines[1].startswith("**Yes**")
    for key in "abcd":
        c, rv = _cond(v, "r1", key)
        assert c.holds is True, (key, c.detail)
    assert rv.wins
    assert "- r1: wins ((a) yes, (b) yes, (c) yes, (d) yes)" in v.lines


def test_a_smaller_violation_elsewhere_fails_a_by_the_difference():
    rows = _base(violation_integral_pus=0.5)
    rows[("r1", "qu_eu")]["violation_integral_pus"] = 0.2
    rows[("r1", "no_control")]["violation_integral_pus"] = 0.3
    v = verdict(_table(rows), candidate="mpc_exact", expected=EXPECTED)
    c, rv = _cond(v, "r1", "a")
    assert not v.holds and not rv.wins and c.holds is False
    assert c.excess == pytest.approx(0.3)
    assert ("r1: mpc_exact has a larger violation integral than qu_eu (0.5 vs 0.2 p.u.·s, "
            "0.3 more); also smaller: no_control") in v.failures


@pytest.mark.parametrize(("q_cand", "wins"), [
    (1.0 * (1 + Q_ENERGY_TOL) - 1e-6, True),   # just within 10 % of the least tied
    (1.0 * (1 + Q_ENERGY_TOL) + 1e-3, False),  # just beyond
    (0.9, True),                               # the cheapest of the tied
])
def test_a_tie_is_decided_by_reactive_energy(q_cand, wins):
    rows = _base(violation_integral_pus=0.0, dg_q_energy_mvarh=q_cand)
    # qu_eu ties on (a) (within the tolerance), with 1.0 Mvarh; relay ties too but spends more
    rows[("r1", "qu_eu")].update(violation_integral_pus=0.5 * TIE_TOL_PUS, dg_q_energy_mvarh=1.0)
    rows[("r1", "relay")].update(violation_integral_pus=0.0, dg_q_energy_mvarh=5.0)
    v = verdict(_table(rows), candidate="mpc_exact", expected=EXPECTED)
    a, rv = _cond(v, "r1", "a")
    d, _ = _cond(v, "r1", "d")
    assert a.holds is True and "tied with qu_eu, relay" in a.detail
    assert d.holds is wins and rv.wins is wins and v.holds is wins
    if not wins:
        assert d.excess == pytest.approx(1e-3, abs=1e-8)  # above 1.1 x the least, in Mvarh
        assert any("r1: mpc_exact is tied with qu_eu, relay on the violation integral but uses "
                   "1.101 Mvarh of DG reactive energy, 10 % more than qu_eu" in f
                   for f in v.failures), v.failures


def test_a_tie_with_doing_nothing_is_lost_on_any_reactive_energy():
    # zero violation everywhere: no_control spends no reactive energy, so the MPC cannot win
    rows = {("r1", s): {"violation_integral_pus": 0.0, "dg_q_energy_mvarh": q}
            for s, q in zip(EXPECTED, (0.0, 0.5, 0.0, 0.4, 0.3), strict=True)}
    v = verdict(_table(rows), candidate="mpc_exact", expected=EXPECTED)
    d, _ = _cond(v, "r1", "d")
    assert d.holds is False and "infinitely more than no_control" in d.detail


@pytest.mark.parametrize(("floor", "wins"), [
    (None, False),   # no floor in the table: 0.0017 is 70 % more than 0.0010
    (0.0005, False),  # 0.0007 more than the least: beyond 10 % and beyond the floor
    (0.0067, True),   # SimBench rural --quick's floor: the difference is no difference
])
def test_a_reactive_energy_difference_below_the_runs_floor_is_a_tie(floor, wins):
    # a net where nothing leaves the band: AVR transients of a few thousandths of an Mvarh
    rows = {("r1", s): {"violation_integral_pus": 0.0, "dg_q_energy_mvarh": q}
            for s, q in zip(EXPECTED, (0.0010, 0.0030, 0.0012, 0.0017, 0.0020), strict=True)}
    if floor is not None:
        for kv in rows.values():
            kv["q_energy_tie_mvarh"] = floor
    v = verdict(_table(rows), candidate="mpc_exact", expected=EXPECTED)
    d, _ = _cond(v, "r1", "d")
    assert d.holds is wins and v.holds is wins
    assert ("Mvarh more (1 % of the manipulated DGs' rating over the run)" in d.detail) is (
        floor is not None)
    if not wins:
        assert d.excess == pytest.approx(0.0017 - max(0.0011, 0.0010 + (floor or 0.0)),
                                         abs=1e-8)


def test_an_oscillating_winner_is_rejected():
    v = verdict(_table(_base(osc_reversals=OSC_LIMIT + 2)), candidate="mpc_exact",
                expected=EXPECTED)
    b, rv = _cond(v, "r1", "b")
    assert _cond(v, "r1", "a")[0].holds is True  # it has the smallest violation ...
    assert b.holds is False and b.excess == 3 and not rv.wins and not v.holds  # ... yet loses
    assert f"r1: mpc_exact oscillates ({OSC_LIMIT + 2} reversals" in v.failures[0]


def test_a_winner_with_more_taps_than_the_relay_is_rejected():
    v = verdict(_table(_base(tap_operations=5)), candidate="mpc_exact", expected=EXPECTED)
    c, rv = _cond(v, "r1", "c")
    assert c.holds is False and c.excess == 3 and not rv.wins and not v.holds
    assert "r1: mpc_exact makes more tap operations than the relay (5 vs 2): 3 more" in v.failures


def test_without_an_oltc_the_tap_condition_does_not_apply_and_says_so():
    rows = {k: r for k, r in _base(tap_operations=0).items() if k[1] != "relay"}
    v = verdict(_table(rows), {"relay": "the net has no OLTC"}, candidate="mpc_exact",
                expected=EXPECTED)
    c, rv = _cond(v, "r1", "c")
    assert c.holds is None and "no OLTC" in c.detail and rv.wins and v.holds
    text = "\n".join(v.lines)
    assert "Condition (c) does not apply: the net has no OLTC" in text
    assert "tap operations than the voltage relay" not in v.lines[1]
    # with an OLTC but no relay run the condition cannot be assessed: the statement fails
    v = verdict(_table(rows), candidate="mpc_exact", expected=EXPECTED)
    assert not v.holds and any("the relay was not run" in f for f in v.failures)


def test_the_candidate_is_named_or_mpc_or_the_best_mpc_variant():
    rows = _base()
    rows[("r1", "mpc_paper")]["violation_integral_pus"] = 0.05
    t = _table(rows)
    assert pick_candidate(t) == ("mpc_paper", "best MPC variant")
    assert pick_candidate(t, "mpc_exact") == ("mpc_exact", "named")
    assert pick_candidate(t, "mpc") == (None, "named")
    rows[("r1", "mpc")] = {"violation_integral_pus": 7.0}
    assert pick_candidate(_table(rows)) == ("mpc", "default")
    v = verdict(_table(rows), expected=EXPECTED)
    assert v.best == "mpc" and v.lines[0].startswith("Candidate: **mpc** (mvmpc's own MPC")
    assert verdict(t, candidate="ofo").lines == ["The candidate ofo was not run: nothing to "
                                                 "assess."]


def test_every_run_is_assessed_separately():
    rows = {**_base("r1"), **_base("r2", osc_reversals=OSC_LIMIT)}
    v = verdict(_table(rows), candidate="mpc_exact", expected=EXPECTED)
    assert [r.wins for r in v.runs] == [True, False]
    assert not v.holds and len(v.failures) == 1 and v.failures[0].startswith("r2: ")
    d = v.as_dict()
    assert d["candidate"] == d["best_mpc"] == "mpc_exact" and d["holds"] is False
    assert [r["wins"] for r in d["runs"]] == [True, False]
    assert d["runs"][1]["conditions"][1] == {
        "key": "b", "name": "no oscillation", "holds": False, "excess": 1.0,
        "detail": v.runs[1].conditions[1].detail}


# ---------------------------------------------------------------------------------- Pareto


def _brute_front(points: dict[str, tuple[float, ...]]) -> set[str]:
    """Independent reference: a point is on the front when no other point is <= everywhere and
    < somewhere (exact comparisons)."""
    front = set()
    for a, pa in points.items():
        if not any(all(x <= y for x, y in zip(pb, pa, strict=True)) and pb != pa
                   for b, pb in points.items() if b != a):
            front.add(a)
    return front


def test_pareto_front_of_a_hand_made_table():
    # (violation, Q energy, losses, taps)
    pts = {
        "A": (0.0, 5.0, 1.0, 0),   # no violation, expensive in Q: front
        "B": (0.1, 1.0, 1.0, 0),   # cheap in Q: front
        "C": (0.1, 2.0, 1.0, 0),   # B is better in Q, equal elsewhere: dominated by B
        "D": (0.2, 0.5, 2.0, 3),   # cheapest Q: front despite the rest
        "E": (0.3, 6.0, 3.0, 4),   # worse than A, B, C and D everywhere
        "F": (0.0, 5.0, 1.0, 0),   # a duplicate of A: both stay on the front
    }
    rows = [{"run": "r", "strategy": s, "status": "ok", "violation_integral_pus": p[0],
             "dg_q_energy_mvarh": p[1], "losses_mwh": p[2], "tap_operations": p[3]}
            for s, p in pts.items()]
    rows.append({"run": "r", "strategy": "G", "status": "failed", "violation_integral_pus": 0.0,
                 "dg_q_energy_mvarh": 0.0, "losses_mwh": 0.0, "tap_operations": 0})
    rows.append({"run": "r", "strategy": "H", "status": "ok",
                 "violation_integral_pus": math.nan, "dg_q_energy_mvarh": 0.0,
                 "losses_mwh": 0.0, "tap_operations": 0})
    f = pareto_front(pd.DataFrame(rows)).set_index("strategy")
    on = set(f.index[f.on_front])
    assert on == {"A", "B", "D", "F"} == _brute_front(pts)
    assert f.at["C", "dominated_by"] == "B"
    assert set(f.at["E", "dominated_by"].split(", ")) == {"A", "B", "C", "D", "F"}
    # a failed run or a missing objective is neither on the front nor dominating anyone
    assert not f.at["G", "assessed"] and not f.at["G", "on_front"]
    assert not f.at["H", "assessed"] and not f.at["H", "on_front"]


def test_pareto_front_treats_violations_within_the_tie_tolerance_as_equal():
    rows = [{"run": "r", "strategy": s, "status": "ok", "violation_integral_pus": v,
             "dg_q_energy_mvarh": q, "losses_mwh": 1.0, "tap_operations": 0}
            for s, v, q in (("x", 0.0, 2.0), ("y", 0.5 * TIE_TOL_PUS, 1.0))]
    f = pareto_front(pd.DataFrame(rows)).set_index("strategy")
    # exactly, x would be on the front (smaller violation); within the tolerance y dominates
    assert list(f.index[f.on_front]) == ["y"] and f.at["x", "dominated_by"] == "y"


def test_pareto_front_matches_brute_force_on_random_tables():
    rng = np.random.default_rng(3)
    for run in ("r1", "r2", "r3"):
        # small integers: many ties and duplicates, several front members
        pts = {f"s{i}": tuple(float(x) for x in rng.integers(0, 4, 4)) for i in range(25)}
        rows = [{"run": run, "strategy": s, "status": "ok", "violation_integral_pus": p[0],
                 "dg_q_energy_mvarh": p[1], "losses_mwh": p[2], "tap_operations": p[3]}
                for s, p in pts.items()]
        f = pareto_front(pd.DataFrame(rows))
        front = set(f.strategy[f.on_front])
        assert front == _brute_front(pts) and 1 < len(front) < len(pts)
