"""compare.md's hint on a net that no strategy ever took outside the band."""

from __future__ import annotations

import math

import pandas as pd

from mvmpc.studies.compare_writers import calm_hint


def _table(vis):
    return pd.DataFrame({"strategy": [f"s{i}" for i in range(len(vis))], "run": "auto",
                         "violation_integral_pus": vis})


def test_the_hint_only_when_every_run_of_every_strategy_held_the_band():
    hint = calm_hint(_table([0.0, 0.0, 5e-10]), (0.95, 1.05))
    assert len(hint) == 2 and hint[0] == ""
    assert "Nothing left [0.95, 1.05] p.u. in any run" in hint[1]
    for word in ("band_pu", "operating_point", "runs", "@lW"):
        assert word in hint[1]
    assert calm_hint(_table([0.0, 0.0, 2e-9]), (0.9, 1.1)) == []  # a violation beyond a tie
    assert calm_hint(_table([0.0, math.nan]), (0.9, 1.1)) == []  # a failed run says nothing
    assert calm_hint(_table([]), (0.9, 1.1)) == []
    assert calm_hint(pd.DataFrame({"strategy": ["a"]}), (0.9, 1.1)) == []
