"""The files of ``compare``: ``compare.csv``, ``compare.md``, ``compare_traces.csv`` and the
JSON-ready pieces of ``compare.json`` (the controllers' settings, plain values).

Column definitions: :mod:`mvmpc.studies.compare`; the verdict and the Pareto front:
:mod:`mvmpc.studies.verdict`. The writers take what the comparison produced and know nothing of
how it was run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.control.mpc_controller import MPCController
from mvmpc.network.control_setup import ControlSetup
from mvmpc.studies.compare_kpis import (
    MV_BUSES,
    OSC_HYSTERESIS,
    OSC_LIMIT,
    OSC_WINDOW_S,
    SETTLE_S,
    trapz,
)
from mvmpc.studies.strategies import strategy_label
from mvmpc.studies.verdict import PARETO_OBJECTIVES, TIE_TOL_PUS, Verdict, group_reasons

__all__ = [
    "CSV_COLUMNS",
    "TRACE_COLUMNS",
    "calm_hint",
    "compare_md",
    "controller_settings",
    "kpi_table",
    "md_table",
    "pareto_lines",
    "plain_json",
    "traces_frame",
    "worst_node",
]

CSV_COLUMNS: tuple[str, ...] = (
    "strategy", "run", "experiment", "hour", "status", "violation_integral_pus",
    "violation_integral_ctrl_pus", "time_outside_s", "time_outside_strict_s", "max_violation_pu",
    "max_violation_settled_pu", "settle_s", "max_abs_dev_pu", "v_max_pu", "v_min_pu",
    "n18_max_pu", "n18_final_pu", "tap_operations",
    "losses_mwh", "dg_q_energy_mvarh", "q_energy_tie_mvarh", "slack_time_s",
    "step_time_median_us", "osc_reversals", "osc_window_s", "pf_tv", "fallbacks", "wall_s", "error",
)
"""Columns of ``compare.csv``, in order (definitions: :mod:`mvmpc.studies.compare`)."""

TRACE_COLUMNS: tuple[str, ...] = (
    "run", "strategy", "t_s", "v_n18_pu", "worst_node", "v_worst_pu", "tap_pos",
)
"""Columns of ``compare_traces.csv`` (long format, one row per run × strategy × sample); on a
net with several OLTCs ``tap_pos:<transformer>`` follow, one per substation (``tap_pos`` is the
first one's).

``worst_node`` is, per run, the MV bus with the largest violation integral summed over the
strategies (the largest max ``|V − 1|`` when no bus leaves the band); ``v_worst_pu`` its voltage."""

PARETO_LABELS: Mapping[str, str] = {
    "violation_integral_pus": "violation integral (p.u.·s)",
    "dg_q_energy_mvarh": "DG reactive energy (Mvarh)",
    "losses_mwh": "losses (MWh)",
    "tap_operations": "tap operations",
}
"""Headers of the Pareto objectives."""


def _fmt(x: Any, nd: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, int | np.integer):
        return str(int(x))
    return f"{x:.{nd}g}"


# --------------------------------------------------------------------------------------------
# compare.md
# --------------------------------------------------------------------------------------------

_MD_COLUMNS = (
    ("strategy", "strategy", None),
    ("run", "run", None),
    ("violation_integral_pus", "viol. integral (p.u.·s)", 4),
    ("time_outside_s", "time outside (s)", 4),
    ("max_violation_pu", "max viol. (p.u.)", 3),
    ("max_violation_settled_pu", "max viol. settled (p.u.)", 3),
    ("max_abs_dev_pu", "max abs(V−1) (p.u.)", 4),
    ("tap_operations", "taps", None),
    ("losses_mwh", "losses (MWh)", 4),
    ("dg_q_energy_mvarh", "DG Q energy (Mvarh)", 4),
    ("slack_time_s", "slack time (s)", 4),
    ("step_time_median_us", "step (µs, median)", 3),
    ("osc_reversals", "reversals (window)", None),
)


def _settle_text(table: pd.DataFrame) -> str:
    """When the settled part of the runs starts, for the results' paragraph: ``"60 s"``, or
    each time a ``--quick`` run compressed."""
    if "settle_s" not in table:
        return f"{SETTLE_S:g} s"
    times = sorted({float(x) for x in pd.to_numeric(table.settle_s, errors="coerce")
                    if math.isfinite(float(x))}) or [SETTLE_S]
    return " or ".join(f"{x:g} s" for x in times)


def _quick_window(table: pd.DataFrame) -> str:
    """The oscillation windows of runs that ``--quick`` compressed, for the metric's paragraph."""
    if "osc_window_s" not in table:
        return ""
    w = pd.to_numeric(table.osc_window_s, errors="coerce")
    short = sorted({float(x) for x in w[w < OSC_WINDOW_S]})
    if not short:
        return ""
    return (f" (a run `--quick` compressed in time: the window compressed with it, "
            f"{', '.join(f'{x:g}' for x in short)} s, so that it still follows the last "
            "disturbance)")


def taps_per_oltc_lines(table: pd.DataFrame) -> list[str]:
    """``compare.md``'s table of tap operations per OLTC (a net with several substations;
    nothing otherwise)."""
    if "tap_operations_per_oltc" not in table:
        return []
    per = [r for r in table.tap_operations_per_oltc if isinstance(r, Mapping)]
    if not per:
        return []
    names = list(dict.fromkeys(n for r in per for n in r))
    lines = ["Tap operations per OLTC (one per substation; `taps` above is their sum):", "",
             "| run | strategy | " + " | ".join(names) + " |",
             "|---|---|" + "---:|" * len(names)]
    for _, row in table.iterrows():
        r = row.tap_operations_per_oltc
        if isinstance(r, Mapping):
            lines.append(f"| {row.run} | {row.strategy} | "
                         + " | ".join(str(int(r.get(n, 0))) for n in names) + " |")
    return [*lines, ""]


def md_table(table: pd.DataFrame) -> list[str]:
    """The KPI table as markdown lines (header, separator, one line per row).

    Parameters
    ----------
    table : pandas.DataFrame
        The KPI table, one row per run and strategy (``compare.csv``).
    """
    head = "| " + " | ".join(h for _, h, _ in _MD_COLUMNS) + " |"
    sep = "|" + "|".join("---" if nd is None and k in ("strategy", "run") else "---:"
                         for k, _, nd in _MD_COLUMNS) + "|"
    lines = [head, sep]
    for _, row in table.iterrows():
        cells = []
        for k, _, nd in _MD_COLUMNS:
            x = row.get(k)
            if k in ("strategy", "run"):
                cells.append(str(x))
            elif nd is None:
                cells.append(_fmt(int(x)) if x is not None and not pd.isna(x) else "–")
            else:
                cells.append(_fmt(float(x), nd) if x is not None and not pd.isna(x) else "–")
        if row.get("status") != "ok":
            cells[0] += " (failed)"
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def calm_hint(table: pd.DataFrame, band: tuple[float, float]) -> list[str]:
    """A paragraph for a user's net on which no strategy ever left the band (else nothing).

    With every violation integral zero (within :data:`~mvmpc.studies.verdict.TIE_TOL_PUS`) the
    comparison says nothing about voltage control: the verdict turns on reactive energy and tap
    operations alone. The paragraph says so and names the ways to stress the net.

    Parameters
    ----------
    table : pandas.DataFrame
        The KPI table (``compare.csv``), with ``violation_integral_pus``.
    band : (float, float)
        The band (p.u.).
    """
    if "violation_integral_pus" not in table or table.empty:
        return []
    vi = pd.to_numeric(table["violation_integral_pus"], errors="coerce").to_numpy(float)
    if not np.isfinite(vi).all() or float(np.abs(vi).max()) > TIE_TOL_PUS:
        return []  # a violation somewhere, or a failed run: the verdict speaks for itself
    lo, hi = band
    return [
        "",
        f"**Nothing left [{lo:g}, {hi:g}] p.u. in any run, with or without control**: on this "
        "operating point every strategy holds the band, so the verdict above is decided by "
        "reactive energy and tap operations alone. To see the controllers at work, stress the "
        "net in a configuration file (`--config`): a narrower `band_pu` (e.g. `[0.95, 1.05]`, "
        "the band the MV level is often planned with), an `operating_point` with less load and "
        "more generation (e.g. `{loads: 0.3, dgs: 2.0}`) or explicit `runs`; on SimBench, a "
        "study case (`--net simbench:CODE@lW`: low load, high wind) (docs/networks.md, "
        "\"Configuration reference\").",
    ]


def _intro(table: pd.DataFrame, info: Mapping[str, Any]) -> tuple[str, str, str, str]:
    """(intro, setting, where the voltages are assessed, the controlled nodes) of compare.md."""
    runs = list(dict.fromkeys(table.run))
    foreign = info.get("foreign")
    if foreign is None:
        intro = (
            f"Every strategy on the same benchmark plant and disturbances: {', '.join(runs)} "
            "(Experiment 1 = Table 1 of the paper at each hour; Experiment 2 = loads N03 and N18 "
            "disconnected at 180 s, 7am). "
            f"Durations: {info['durations']}. Model: {info['model']}. OPF references per hour.")
        setting = (
            f"Local laws drive {', '.join(info['local_dgs'])} (the MPC's manipulated DGs, so every "
            "strategy has the same actuators); the other DGs stay at unity power factor. Both MPC "
            "variants run the slack-driven OLTC logic (Ts = 75 s) in every run, Experiment 1 "
            "included, so their tap counts compare with the relay's. Every run starts from the "
            "benchmark's nominal point, tap −3, busbar N02 at 1.034–1.044 p.u.: above the relay's "
            "band, so the relay lowers the busbar in its first minute at every hour.")
        where, ctrl_txt = "all MV buses N02–N32", "the eleven controlled nodes"
    else:
        intro = (
            f"Every strategy on the same plant of the user's net {foreign['network']} "
            f"(one operating point: the net as given, label `base`) and disturbances: "
            f"{', '.join(runs)} ({foreign['runs']}). Durations: {info['durations']}. "
            f"Model: {info['model']}. OPF references at the operating point.")
        setting = (
            f"Local laws drive {', '.join(info['local_dgs'])} (the MPC's manipulated DGs, so every "
            "strategy has the same actuators); the other DGs stay at unity power factor. "
            f"OLTC: {foreign['oltc']}. Controlled buses: {', '.join(foreign['controlled'])}.")
        where = f"the {len(foreign['buses'])} MV buses of the net (slack excluded)"
        ctrl_txt = f"the {len(foreign['controlled'])} controlled buses"
    return intro, setting, where, ctrl_txt


def compare_md(table: pd.DataFrame, v: Verdict, info: Mapping[str, Any],
               figures: Sequence[Path], *, front: pd.DataFrame | None = None,
               losses: Sequence[str] = (), ledger_state: Mapping[str, Any] | None = None,
               ) -> str:
    """The text of ``compare.md``.

    ``info``: ``model``, ``local_dgs``, ``durations``, ``wall_s``, ``band`` and, on a user's
    net, ``foreign`` (``network``, ``runs``, ``buses``, ``controlled``, ``skipped``,
    ``has_oltc``, ``oltc``); ``front``: :func:`~mvmpc.studies.verdict.pareto_front`;
    ``losses``: :func:`~mvmpc.studies.verdict.explain_losses`; ``ledger_state``: the run
    ledger's state (an incomplete comparison lists what failed and what did not run).

    Parameters
    ----------
    table : pandas.DataFrame
        The KPI table, one row per run and strategy (``compare.csv``).
    v : Verdict
        The verdict on the candidate.
    info : mapping
        ``model``, ``local_dgs``, ``durations``, ``wall_s``, ``band`` and, on a user's net,
        ``foreign``.
    figures : sequence of Path
        The figures linked.
    front : pandas.DataFrame, optional
        The Pareto front (:func:`~mvmpc.studies.verdict.pareto_front`).
    losses : sequence of str
        Notes from :func:`~mvmpc.studies.verdict.explain_losses`.
    ledger_state : mapping, optional
        The run ledger's state (what failed, what did not run).
    """
    strategies = list(dict.fromkeys(table.strategy))
    foreign = info.get("foreign")
    lo, hi = info.get("band", (0.9, 1.1))
    intro, setting, where, ctrl_txt = _intro(table, info)
    lines = [
        "# mvmpc: the MPC against the DSO baselines",
        "",
        intro,
        "",
        "Strategies:",
        "",
    ]
    no_oltc = foreign is not None and not foreign.get("has_oltc", True)
    busbars = foreign.get("busbars") if foreign is not None else None
    lines += [f"- `{s}`: {strategy_label(s, has_oltc=not no_oltc, busbars=busbars)}"
              for s in strategies]
    if foreign is not None and foreign.get("skipped"):
        lines += ["", "Not run on this net:", ""]
        lines += [f"- {', '.join(f'`{k}`' for k in names)}: {r}"
                  for r, names in group_reasons(foreign["skipped"]).items()]
    lines += [
        "",
        setting,
        "",
        "## Verdict (machine-generated)",
        "",
        *v.lines,
        *(calm_hint(table, (lo, hi)) if foreign is not None else []),
        "",
        "## Results",
        "",
        f"Voltages assessed on {where}. Violation integral: ∫ Σ_buses max(0, V − {hi:g}, "
        f"{lo:g} − V) dt. Time outside: time with any assessed bus more than 1e-4 p.u. outside "
        f"[{lo:g}, {hi:g}] "
        "(a voltage held on a bound sits there within solver round-off; `compare.csv` has the "
        "strict figure too). Max viol.: "
        "largest distance outside the band; settled: the same from "
        f"{_settle_text(table)} on (every strategy starts from the same uncontrolled point, so "
        "the whole run's largest violation is often the same for all of them, the one at "
        "t = 0). Losses: ∫ losses_mw dt (trapezoid). DG Q energy: "
        "∫ Σ_all DGs |Q| dt. Slack time: MPC slack > 1e-4 p.u. (– without slacks). Step: median "
        "controller wall time per step. Reversals: oscillation metric, below.",
        "",
        *md_table(table),
        "",
        *taps_per_oltc_lines(table),
        "## Oscillation metric",
        "",
        f"For each DG a strategy commands, count the direction reversals of its reactive-power "
        f"command over the last {OSC_WINDOW_S:g} s of the run{_quick_window(table)}, with a "
        "hysteresis of "
        f"{OSC_HYSTERESIS:g} in the command's own unit (power factor for pf references, p.u. of "
        "rating for Q references): after rising (falling), a reversal is counted when the "
        f"command falls (rises) more than {OSC_HYSTERESIS:g} from its running extremum. The "
        f"table shows the largest count over the DGs; a run oscillates when it is ≥ {OSC_LIMIT}. "
        "`compare.csv` also has `pf_tv`, the total variation of the pf commands over the same "
        f"window, and the violation integral over {ctrl_txt} only.",
        "",
    ]
    if front is not None and len(front):
        lines += ["## Pareto front", "", *pareto_lines(front, v.best), ""]
    lines += ["## Figures", ""]
    lines += [f"- [{p.name}]({p.name})" for p in figures]
    lines += ["", f"Wall time: {info['wall_s']:.0f} s.", ""]
    if losses:
        lines += ["## Where the candidate loses, and why (from the runs)", "", *losses, ""]
    state = ledger_state or {}
    if state.get("status", "complete") != "complete":
        lines += [f"## Incomplete comparison ({state['status']})", ""]
        lines += [f"- {k}: {f.get('error_type')}: {f.get('error')}"
                  for k, f in state.get("failures", {}).items()]
        if state.get("pending"):
            lines.append(f"- not run: {', '.join(state['pending'])}")
        lines.append("")
    return "\n".join(lines)


def pareto_lines(front: pd.DataFrame, candidate: str | None = None) -> list[str]:
    """The ``## Pareto front`` section of compare.md: per run the front members with their
    objectives, then the dominated strategies with (up to three of) those dominating them.

    Parameters
    ----------
    front : pandas.DataFrame
        The Pareto front (:func:`~mvmpc.studies.verdict.pareto_front`).
    candidate : str, optional
        The candidate strategy, marked.
    """
    cols = [c for c in PARETO_OBJECTIVES if c in front]
    lines = [
        "Per run, the strategies no other strategy dominates over "
        + ", ".join(PARETO_LABELS.get(c, c) for c in cols)
        + " (all minimised; violation integrals within 1e-9 p.u.·s count as equal; failed runs "
        "left out). The candidate of the verdict is in bold. All rows, with what dominates "
        "each, are in `compare.json` (`pareto`); the pictures are `pareto_<run>.png`.",
        "",
        "| run | strategy | " + " | ".join(PARETO_LABELS.get(c, c) for c in cols) + " |",
        "|---|---|" + "---:|" * len(cols),
    ]
    notes = []
    for run, grp in front.groupby("run", sort=False):
        for _, r in grp[grp.on_front].iterrows():
            name = f"**{r.strategy}**" if r.strategy == candidate else str(r.strategy)
            cells = [str(int(r[c])) if c == "tap_operations" and math.isfinite(r[c])
                     else _fmt(float(r[c])) for c in cols]
            lines.append(f"| {run} | {name} | " + " | ".join(cells) + " |")
        dom = []
        for _, r in grp[~grp.on_front].iterrows():
            if not r.assessed:
                dom.append(f"{r.strategy} (not assessed)")
                continue
            by = [s for s in str(r.dominated_by).split(", ") if s]
            dom.append(f"{r.strategy} (by {', '.join(by[:3])}{', …' if len(by) > 3 else ''})")
        if dom:
            notes.append(f"- {run}: not on the front: " + "; ".join(dom) + ".")
    return [*lines, "", *notes] if notes else lines


# --------------------------------------------------------------------------------------------
# compare_traces.csv and the pieces of compare.json
# --------------------------------------------------------------------------------------------


def worst_node(frames: Mapping[str, pd.DataFrame], setup: ControlSetup, *,
                buses: Sequence[str] | None = None) -> str | None:
    """The bus of ``buses`` (default the MV buses N02-N32) with the largest violation integral
    summed over the strategies (trapezoid on the clipped excursion), or the largest max
    ``|V − 1|`` when every bus stays in the band.

    Parameters
    ----------
    frames : mapping of str to pandas.DataFrame
        Each strategy's time series (columns ``t_s``, ``vm_pu:<bus>``, ...).
    setup : ControlSetup
        The control set-up (voltage band in p.u., controlled nodes, manipulated DGs).
    buses : sequence of str, optional
        Candidate buses; default the MV buses N02-N32.
    """
    viol: dict[str, float] = {}
    dev: dict[str, float] = {}
    for df in frames.values():
        if len(df) < 2:
            continue
        t = df["t_s"].to_numpy(dtype=float)
        for b in (MV_BUSES if buses is None else buses):
            col = f"vm_pu:{b}"
            if col not in df:
                continue
            v = df[col].to_numpy(dtype=float)
            out = np.maximum(0.0, np.maximum(v - setup.v_max_pu, setup.v_min_pu - v))
            viol[b] = viol.get(b, 0.0) + trapz(t, out)
            d = np.abs(v - 1.0)
            dev[b] = max(dev.get(b, 0.0), float(np.nanmax(d)) if np.isfinite(d).any() else 0.0)
    if not dev:
        return None
    if max(viol.values()) > 0.0:
        return max(viol, key=lambda b: viol[b])
    return max(dev, key=lambda b: dev[b])


def traces_frame(frames: Mapping[str, Mapping[str, pd.DataFrame]], worst: Mapping[str, str | None],
            ) -> pd.DataFrame:
    """``compare_traces.csv``: :data:`TRACE_COLUMNS`, one row per run × strategy × sample.

    Parameters
    ----------
    frames : mapping of str to mapping of str to pandas.DataFrame
        Per run, each strategy's time series.
    worst : mapping of str to str or None
        Per run, the worst bus (:func:`worst_node`).
    """
    parts = []
    for run, per in frames.items():
        w = worst.get(run)
        for name, df in per.items():
            n = len(df)

            def col(c: str, df: pd.DataFrame = df, n: int = n) -> np.ndarray:
                return df[c].to_numpy(dtype=float) if c in df else np.full(n, np.nan)

            part = pd.DataFrame({
                "run": run, "strategy": name, "t_s": col("t_s"), "v_n18_pu": col("vm_pu:N18"),
                "worst_node": w or "", "v_worst_pu": col(f"vm_pu:{w}") if w else np.nan,
                "tap_pos": col("tap_pos"),
            })
            for c in df.columns:  # several OLTCs: every substation's tap
                if str(c).startswith("tap_pos:"):
                    part[c] = col(c)
            parts.append(part)
    if not parts:
        return pd.DataFrame(columns=list(TRACE_COLUMNS))
    out = pd.concat(parts, ignore_index=True)
    extra = [c for c in out.columns if str(c).startswith("tap_pos:")]
    return out[list(TRACE_COLUMNS) + extra]


def plain_json(obj: Any) -> Any:
    """``obj`` with dataclasses, tuples, numpy scalars and arrays turned into JSON values
    (non-finite floats become None; anything else unknown becomes its ``str``).

    Parameters
    ----------
    obj : object
        The value to convert.
    """
    import dataclasses

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: plain_json(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): plain_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        return [plain_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain_json(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    return str(obj)


def controller_settings(controller: Any) -> dict[str, Any]:
    """The settings a strategy's controller was built with, as compare records them.

    Parameters
    ----------
    controller : Controller
        The strategy's controller.
    """
    out: dict[str, Any] = {"class": type(controller).__name__,
                           "sampling_time_s": getattr(controller, "sampling_time_s", None)}
    if isinstance(controller, MPCController):
        out["mpc"] = plain_json(controller.mpc.config)
        oltc = getattr(controller, "_oltc_cfg", None)
        out["oltc_logic"] = plain_json(oltc) if oltc is not None else None
    elif hasattr(controller, "controllers"):
        out["parts"] = [controller_settings(c) for c in controller.controllers]
    elif getattr(controller, "config", None) is not None:
        out["config"] = plain_json(controller.config)
    return out


def kpi_table(rows: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    """The rows as a frame with :data:`CSV_COLUMNS`, and ``tap_operations_per_oltc`` (a mapping
    per row, for ``compare.md`` and ``compare.json``) on a net with several OLTCs.

    Parameters
    ----------
    rows : sequence of mapping
        The KPI rows (:func:`~mvmpc.studies.compare_kpis.kpi_row`).
    """
    table = pd.DataFrame(list(rows))
    for c in CSV_COLUMNS:
        if c not in table:
            table[c] = np.nan
    cols = list(CSV_COLUMNS)
    if "tap_operations_per_oltc" in table and table.tap_operations_per_oltc.map(
            lambda x: isinstance(x, Mapping)).any():
        cols.append("tap_operations_per_oltc")
    return table[cols]
