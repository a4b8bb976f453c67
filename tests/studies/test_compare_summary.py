"""The summary table of several comparisons, and the README's copy of it."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from mvmpc.cli import main
from mvmpc.studies.compare_summary import BEGIN, END, summary_markdown, update_readme

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
# the README's labels, in the README's order, and the checked-in comparison folders
CHECKED_IN = {"benchmark": RESULTS / "benchmark", "case33bw": RESULTS / "case33bw",
              "cigre_mv": RESULTS / "cigre_mv"}


def _folder(tmp_path: Path, name: str, rows: list[dict], verdict: dict) -> Path:
    d = tmp_path / name
    d.mkdir()
    pd.DataFrame(rows).to_csv(d / "compare.csv", index=False)
    (d / "compare.json").write_text(json.dumps({"verdict": verdict}), encoding="utf-8")
    return d


def _row(strategy, run, vi, q, taps, status="ok"):
    return {"strategy": strategy, "run": run, "status": status, "violation_integral_pus": vi,
            "dg_q_energy_mvarh": q, "tap_operations": taps}


@pytest.fixture
def two_runs(tmp_path):
    rows = [_row("mpc", "r1", 1e-4, 0.5, 1), _row("relay", "r1", 3e-3, 0.0, 2),
            _row("cosphi_p", "r1", 2e-4, 0.9, 0), _row("ofo", "r1", 5e-4, 0.6, 0),
            _row("mpc", "r2", 0.0, 0.8, 0), _row("relay", "r2", 0.0, 0.0, 1),
            _row("cosphi_p", "r2", 0.0, 0.4, 0), _row("ofo", "r2", 1.0, 0.6, 0, status="failed")]
    verdict = {"candidate": "mpc", "holds": False, "failures": ["r2: too much Q"],
               "runs": [{"run": "r1", "wins": True, "conditions": []},
                        {"run": "r2", "wins": False, "conditions": [
                            {"name": "violation integral", "holds": True},
                            {"name": "reactive energy among ties", "holds": False}]}]}
    return _folder(tmp_path, "cmp", rows, verdict)


def _table_rows(md: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in md.splitlines()
            if line.startswith("| ") and not line.startswith("| net ")]


def test_summary_picks_the_best_other_strategy_and_the_failed_conditions(two_runs):
    md = summary_markdown({"toy": two_runs})
    r1, r2 = _table_rows(md)
    assert r1[:3] == ["toy", "r1", "0.0001"]
    assert r1[3] == "cosphi_p: 0.0002"  # the least violation among the others, not the relay
    assert r1[4] == "0.0005" and r1[5] == "0.5" and r1[6] == "1 / 2" and r1[7] == "yes"
    # a failed run of OFO is not counted; a tie is reported with the first of the tied
    assert r2[3] == "relay: 0" and r2[4] == "–"
    assert r2[7] == "no: reactive energy among ties"
    assert "- toy: **No** (candidate `mpc`): r2: too much Q" in md


def test_summary_refuses_a_folder_that_is_not_a_comparison(tmp_path, two_runs):
    with pytest.raises(ValueError, match=r"compare\.csv is missing"):
        summary_markdown({"x": tmp_path})
    (two_runs / "compare.json").write_text('{"verdict": {}}', encoding="utf-8")
    with pytest.raises(ValueError, match="no verdict with a candidate"):
        summary_markdown({"x": two_runs})


def test_update_readme_replaces_only_between_the_markers(tmp_path, two_runs):
    readme = tmp_path / "README.md"
    readme.write_text(f"# t\n\nbefore\n{BEGIN}\nold\n{END}\nafter\n", encoding="utf-8")
    assert update_readme(readme, {"toy": two_runs}) is True
    text = readme.read_text(encoding="utf-8")
    assert text.startswith("# t\n\nbefore\n") and text.endswith(f"{END}\nafter\n")
    assert "old" not in text and "| toy | r1 |" in text
    assert update_readme(readme, {"toy": two_runs}) is False
    readme.write_text("no markers\n", encoding="utf-8")
    with pytest.raises(ValueError, match="needs the markers"):
        update_readme(readme, {"toy": two_runs})


def test_cli_summarize(tmp_path, two_runs, capsys):
    assert main(["summarize", f"toy={two_runs}"]) == 0
    assert "| toy | r2 |" in capsys.readouterr().out
    assert main(["summarize", str(two_runs)]) == 2
    assert "is not NAME=DIR" in capsys.readouterr().err
    assert main(["summarize", f"toy={tmp_path / 'nowhere'}"]) == 2


def test_the_readme_table_is_the_summary_of_the_checked_in_comparisons():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    i, j = text.index(BEGIN), text.index(END)
    assert text[i + len(BEGIN):j].strip() == summary_markdown(CHECKED_IN).strip()


@pytest.mark.parametrize("label", list(CHECKED_IN))
def test_checked_in_verdicts_agree_with_their_tables(label):
    """Condition (a) and the tap condition recomputed from compare.csv, independently."""
    folder = CHECKED_IN[label]
    table = pd.read_csv(folder / "compare.csv")
    info = json.loads((folder / "compare.json").read_text(encoding="utf-8"))
    v = info["verdict"]
    tol = v["rules"]["tie_tol_pus"]
    ok = table[table.status == "ok"]
    for r in v["runs"]:
        sub = ok[ok.run == r["run"]].set_index("strategy")
        mine = sub.loc[v["candidate"]]
        best_other = sub.drop(index=v["candidate"]).violation_integral_pus.min()
        a = mine.violation_integral_pus <= best_other + tol
        cond = {c["key"]: c["holds"] for c in r["conditions"]}
        assert cond["a"] == a
        if "relay" in sub.index:
            assert cond["c"] == (mine.tap_operations <= sub.loc["relay", "tap_operations"])
        if r["wins"]:
            assert a and all(h is not False for h in cond.values())
    assert v["holds"] == all(r["wins"] for r in v["runs"])
