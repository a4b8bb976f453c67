"""``report.md`` of a reproduction: each statement the paper makes about its figures beside what
this run shows, with the numbers, differences included.

The verdicts are computed from the KPIs with the thresholds written next to them, so a reader can
check every claim against ``summary.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mvmpc.scenarios.closed_loop import ClosedLoopResult

# a violation smaller than this (p.u.) is "on the bound": the MPC keeps active constraints at
# exactly 1.1 p.u. and the 7am model's small prediction errors leave micro-excursions
ON_BOUND_PU = 1e-3


def pf_total_variation(df) -> float:
    """Sum over the manipulated DGs of |change| of the pf reference between control instants."""
    cols = [c for c in df.columns if c.startswith("pf_ref:")]
    ctrl = df["qp_status"].notna() if "qp_status" in df else np.ones(len(df), dtype=bool)
    pf = df.loc[ctrl, cols].to_numpy(dtype=float)
    keep = ~np.all(np.isnan(pf), axis=0)
    pf = pf[:, keep]
    return float(np.nansum(np.abs(np.diff(pf, axis=0))))


def last_time_above(df, node: str, level: float, after_s: float = 0.0) -> float | None:
    """Last sample time (s) after ``after_s`` with ``node`` above ``level``; None if never."""
    t = df["t_s"].to_numpy()
    v = df[f"vm_pu:{node}"].to_numpy()
    sel = (t >= after_s) & (v > level)
    return float(t[sel].max()) if sel.any() else None


def _after_settle_violation(k: dict) -> dict[str, float]:
    """Per node, the largest distance outside the band after the settling time (p.u.)."""
    hi, lo = k["v_max_after_settle_pu"], k["v_min_after_settle_pu"]
    return {n: max(0.0, hi[n] - k["v_max_pu"], k["v_min_pu"] - lo[n]) for n in hi}


def _fmt(x, spec=".4f", none="—"):
    return none if x is None else format(x, spec)


def _us(seconds: float | None) -> float | None:
    return None if seconds is None else 1e6 * seconds


def _verdict(ok: bool) -> str:
    return "consistent" if ok else "**differs**"


def _row(statement: str, observed: str, ok: bool) -> str:
    return f"| {statement} | {observed} | {_verdict(ok)} |"


def write_report(out: Path, summary: dict, results: dict[str, ClosedLoopResult]) -> Path:
    """Write ``out/report.md`` from the reproduction's summary and runs."""
    runs = summary["runs"]
    lines = [*_intro(summary), *_experiment1(runs, results)]
    if any(k.startswith("exp2") for k in runs):
        lines += _experiment2(runs, results)
    lines += [*_WHY_DIFFERENT, *_runs_table(summary)]
    path = Path(out) / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _intro(summary: dict) -> list[str]:
    """The title, the set-up and the identification's held-out fit."""
    lines: list[str] = []
    add = lines.append
    add("# Reproduction of Farina et al.: what the paper says, what mvmpc shows\n")
    add("Plant: mvmpc's RMS simulator of the benchmark (5th-order machines with Q-tracking PI "
        "AVRs, voltage-dependent loads, OLTC) standing in for PowerFactory. Model: impulse "
        "response (M = 90, T = 2 s) identified by step experiments at 7am and used at every hour. "
        "Two MPC settings: **paper** (the paper's formulation, purely quadratic slack penalty) "
        "and **exact** (mvmpc's default: an added exact-penalty term lam = 1000). Figures "
        "`figNN_*.png` are drawn from the paper runs; `*_exact.png` from the other.\n")
    ident = summary.get("identification", {})
    val = ident.get("validation")
    if val:
        nr = [v["nrmse"] for v in val.values()]
        vaf = [v["vaf"] for v in val.values()]
        add(f"Identification ({ident.get('method')}, {ident.get('wall_s', 0):.1f} s): on a "
            "held-out random-binary experiment with 1e-4 p.u. voltage noise the model predicts "
            f"the eleven voltages with fit (1 − NRMSE) {min(nr):.2f}–{max(nr):.2f} and VAF "
            f"{min(vaf):.2f}–{max(vaf):.2f} (per output in `identification.json`).\n")
    return lines


def _experiment1(runs: dict, results: dict[str, ClosedLoopResult]) -> list[str]:
    """The paper's statements on Experiment 1 beside each controller's runs."""
    lines: list[str] = []
    add = lines.append
    add("## Experiment 1 (Table 1 disturbances, 7am model)\n")
    add("| the paper says | this reproduction shows | |")
    add("|---|---|---|")
    for ctrl in ("paper", "exact"):
        k7 = runs.get(f"exp1_7am_{ctrl}")
        if k7 is None:
            continue
        res7 = results[f"exp1_7am_{ctrl}"]
        df7 = res7.frame
        n18_0 = float(df7["vm_pu:N18"].iloc[0])
        mv = k7["max_violation_after_settle_pu"] or 0.0
        viol7 = _after_settle_violation(k7)
        worst = max(viol7, key=viol7.get)
        add(_row(f"[{ctrl}] 7am: constraints met save for the initial transient (N18 starts "
                 "above 1.1)",
                 f"N18 starts at {n18_0:.4f} p.u.; after 60 s the largest violation is "
                 f"{mv:.4f} p.u. (worst node {worst}), violation integral after 60 s "
                 f"{k7['violation_integral_after_settle_pus']:.3f} p.u.·s",
                 n18_0 > 1.1 and mv <= ON_BOUND_PU))
        mad = k7["tracking_mad_mean_pu"]
        add(_row(f"[{ctrl}] 7am: the voltages tend to their references",
                 f"mean \\|V − V_ref\\| over the last 100 s: {_fmt(mad)} p.u.",
                 mad is not None and mad < 0.01))
        tv7 = pf_total_variation(df7)
        for h in ("1pm", "7pm", "1am"):
            kh = runs.get(f"exp1_{h}_{ctrl}")
            if kh is None:
                continue
            tv = pf_total_variation(results[f"exp1_{h}_{ctrl}"].frame)
            mvh = kh["max_violation_after_settle_pu"] or 0.0
            if h == "1am":
                n18 = kh["v_max_after_settle_pu"]["N18"]
                others = {n: v for n, v in _after_settle_violation(kh).items() if n != "N18"}
                worst_o = max(others.values()) if others else 0.0
                add(_row(f"[{ctrl}] 1am: N18 infeasible, its slack non-zero; the rest within "
                         "limits",
                         f"N18 max after 60 s {n18:.4f} p.u., slack non-zero for "
                         f"{kh['slack_time_s']:.0f} s "
                         f"(eps2 max {_fmt(kh['eps2_max_pu'])}); other nodes' largest violation "
                         f"{worst_o:.4f} p.u.",
                         (kh["slack_time_s"] or 0) > 0 and worst_o <= ON_BOUND_PU))
            else:
                add(_row(f"[{ctrl}] {h}: slight deterioration, small oscillations, constraints "
                         "met",
                         f"largest violation after 60 s {mvh:.4f} p.u.; pf-reference total "
                         f"variation {tv:.2f} (7am: {tv7:.2f})", mvh <= ON_BOUND_PU))
    add("")
    return lines


def _experiment2(runs: dict, results: dict[str, ClosedLoopResult]) -> list[str]:
    """The paper's statement on Experiment 2 (N18 with and without the OLTC logic)."""
    lines: list[str] = []
    add = lines.append
    add("## Experiment 2 (loads N03 and N18 disconnected at 180 s, Ts = 75 s)\n")
    add("| the paper says | this reproduction shows | |")
    add("|---|---|---|")
    for ctrl in ("paper", "exact"):
        a, b = results.get(f"exp2_no_oltc_{ctrl}"), results.get(f"exp2_oltc_{ctrl}")
        if a is None or b is None:
            continue
        la = last_time_above(a.frame, "N18", 1.1 + ON_BOUND_PU, 180.0)
        lb = last_time_above(b.frame, "N18", 1.1 + ON_BOUND_PU, 180.0)
        taps = runs[f"exp2_oltc_{ctrl}"]["tap_operations"]
        end = float(a.frame["t_s"].iloc[-1])
        txt_a = "never returns" if la is not None and la >= end - 1 else (
            "returns at once" if la is None else f"returns at {la:.0f} s")
        txt_b = "never returns" if lb is not None and lb >= end - 1 else (
            "returns at once" if lb is None else f"returns at {lb:.0f} s")
        faster = (la is not None) and (lb is None or lb < la)
        add(_row(f"[{ctrl}] N18 returns within limits much faster with the OLTC logic",
                 f"without OLTC N18 {txt_a} (above 1.1 + {ON_BOUND_PU} p.u.); with it {txt_b}, "
                 f"after {taps} tap operation(s)", faster))
    add("")
    return lines


#: The section on where and why the reproduction differs from the paper (fixed text).
_WHY_DIFFERENT = (
    "## Why results differ where they do\n",
    "- **The DG placement is ours** (Figure 2 is missing). It reproduces the paper's "
    "steady-state facts, but which node is most sensitive to which DG is our choice. With "
    "it, DG8 sits at the controlled node N14 at the end of a 25 mm² overhead branch; its "
    "0.55 → 3.0 MW step at 600 s pushes N14 to the bound.",
    "- **The power-factor input is strongly nonlinear.** Q = −P·tan(acos pf): the gain of a "
    "pf reference scales with the DG's active power and is steep near pf = 1. After DG8's "
    "step its gain is about 5.5× what the 7am model knows, the closed loop overshoots and the "
    "pf references oscillate — the mismatch the paper attributes to operating points far "
    "from 7am, here already at 7am after a large step.",
    "- **Quadratic slack penalty.** With the paper's purely quadratic slack cost an active "
    "bound is held slightly violated even when the DGs could meet it (the slack leaks). In "
    "Experiment 2 this leaves N18 above 1.1 without the OLTC, which is what makes the OLTC "
    "logic act. With the exact-penalty term the DGs alone bring N18 back within seconds and "
    "the slack — hence the OLTC logic — stays at zero: in our network the paper's "
    "Experiment 2 violation is a consequence of the penalty, not of infeasibility.",
    "- **AVRs, machine data and loads are typical values** (`plant/data/machines.toml`, "
    "`network/data/assumptions.toml`), not the paper's unpublished PowerFactory data.\n",
)


def _runs_table(summary: dict) -> list[str]:
    """One row of KPIs per run, and the whole reproduction's wall time."""
    lines = [
        "## Runs\n",
        "| run | status | max violation after 60 s (p.u.) | violation integral (p.u.·s) | "
        "time outside by > 1e-4 p.u. (s) | slack time (s) | taps | QP median (µs) | "
        "QP max (µs) | fallbacks |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, k in summary["runs"].items():
        lines.append(
            f"| {name} | {k['status']} | {_fmt(k['max_violation_after_settle_pu'])} | "
            f"{k['violation_integral_pus']:.3f} | {k['time_outside_beyond_tol_s']:.0f} | "
            f"{_fmt(k['slack_time_s'], '.0f')} | {k['tap_operations']} | "
            f"{_fmt(_us(k['qp_time_median_s']), '.1f')} | "
            f"{_fmt(_us(k['qp_time_max_s']), '.1f')} | {k['fallbacks']} |")
    lines.append("\nTime outside: some controlled node outside the band by more than 1e-4 p.u. "
                 "`summary.json` also has the strict time (`time_outside_total_s`), which counts "
                 "a voltage the MPC holds on a bound whenever round-off puts it 1e-12 p.u. "
                 "beyond.")
    lines.append(f"\nWhole reproduction: {summary['wall_s']:.1f} s wall.")
    return lines
