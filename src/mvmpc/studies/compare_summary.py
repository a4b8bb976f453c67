"""One table of several comparisons: the candidate against the best other strategy, per run.

``mvmpc summarize NAME=DIR [NAME=DIR ...] [--readme README.md]`` reads the ``compare.csv`` and
``compare.json`` of each comparison folder (:mod:`mvmpc.studies.compare`) and writes one markdown
table: per net and run the candidate's violation integral, the best other strategy's, the
candidate's reactive energy and tap operations against the relay's, OFO's violation integral, and
whether the candidate wins the run (the four conditions of :mod:`mvmpc.studies.verdict`), then the
verdict of each comparison. With ``--readme`` the table replaces the part of the file between
the markers :data:`BEGIN` and :data:`END`: the README's "What the comparison shows" is regenerated
from the runs, never typed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

__all__ = ["BEGIN", "END", "summary_markdown", "update_readme"]

BEGIN = "<!-- mvmpc summarize: begin -->"
END = "<!-- mvmpc summarize: end -->"


def _fmt(x: Any, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, int) or (isinstance(x, float) and x.is_integer() and abs(x) < 1e6 and nd == 0):
        return str(int(x))
    return f"{x:.{nd}g}"


def _read(folder: Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    csv, js = folder / "compare.csv", folder / "compare.json"
    for p in (csv, js):
        if not p.is_file():
            raise ValueError(f"{folder} is not a comparison folder: {p.name} is missing")
    info = json.loads(js.read_text(encoding="utf-8"))
    if not isinstance(info.get("verdict"), Mapping) or "candidate" not in info["verdict"]:
        raise ValueError(f"{js}: has no verdict with a candidate (an older mvmpc?)")
    return pd.read_csv(csv), info


def summary_markdown(folders: Mapping[str, str | Path]) -> str:
    """The summary table of the comparison folders, keyed by the net's label (module docstring).

    Parameters
    ----------
    folders : mapping of str to str or Path
        Comparison folder of each net, keyed by the net's label.

    Raises
    ------
    ValueError
        If a folder is not a comparison folder.
    """
    head = ("| net | run | candidate: violation integral (p.u.·s) | best other strategy "
            "(p.u.·s) | OFO (p.u.·s) | candidate's DG reactive energy (Mvarh) | "
            "tap operations, candidate / relay | candidate wins |")
    lines = [head, "|---|---|---:|---|---:|---:|---:|---|"]
    verdicts = []
    for label, folder in folders.items():
        table, info = _read(Path(folder))
        v = info["verdict"]
        cand = v["candidate"]
        wins = {r["run"]: r for r in v.get("runs", [])}
        ok = table[table.status == "ok"]
        for run in dict.fromkeys(table.run):
            sub = ok[ok.run == run].set_index("strategy")
            if cand not in sub.index:
                continue
            c = sub.loc[cand]
            others = sub.drop(index=cand)
            best = (others.violation_integral_pus.idxmin() if len(others) else None)
            best_txt = (f"{best}: {_fmt(float(others.loc[best, 'violation_integral_pus']))}"
                        if best is not None else "–")
            ofo = (float(sub.loc["ofo", "violation_integral_pus"]) if "ofo" in sub.index
                   and cand != "ofo" else math.nan)
            relay = int(sub.loc["relay", "tap_operations"]) if "relay" in sub.index else None
            taps = f"{int(c.tap_operations)} / {'–' if relay is None else relay}"
            r = wins.get(run, {})
            failed = [k["name"] for k in r.get("conditions", []) if k.get("holds") is False]
            won = "yes" if r.get("wins") else ("no: " + ", ".join(failed) if failed else "no")
            lines.append(f"| {label} | {run} | {_fmt(float(c.violation_integral_pus))} | "
                         f"{best_txt} | {_fmt(ofo)} | {_fmt(float(c.dg_q_energy_mvarh))} | "
                         f"{taps} | {won} |")
        verdicts.append(f"- {label}: **{'Yes' if v.get('holds') else 'No'}** "
                        f"(candidate `{cand}`)"
                        + ("" if v.get("holds") else ": " + "; ".join(v.get("failures", []))))
    return "\n".join([*lines, "", "Verdicts (`compare.json` of each run):", "", *verdicts]) + "\n"


def update_readme(readme: str | Path, folders: Mapping[str, str | Path]) -> bool:
    """Replace the README's part between :data:`BEGIN` and :data:`END` by the summary table.

    Parameters
    ----------
    readme : str or Path
        The README file.
    folders : mapping of str to str or Path
        Comparison folder of each net, keyed by the net's label.

    Returns
    -------
    bool
        Whether the file changed.

    Raises
    ------
    ValueError
        If the markers are missing or out of order.
    """
    path = Path(readme)
    text = path.read_text(encoding="utf-8")
    i, j = text.find(BEGIN), text.find(END)
    if i < 0 or j < i:
        raise ValueError(f"{path}: needs the markers {BEGIN} ... {END} (in that order)")
    new = text[:i + len(BEGIN)] + "\n" + summary_markdown(folders) + text[j:]
    if new == text:
        return False
    path.write_text(new, encoding="utf-8")
    return True
