"""Measure each switch of mvmpc's MPC on the comparison's runs (``docs/controller.md``).

Usage::

    python examples/mpc_switches.py OUT_DIR [--baselines NAME=DIR ...]

runs ``mpc`` with one switch changed at a time (the variants of :data:`VARIANTS`) on the
benchmark (Experiment 1 at the four hours, Experiment 2) and on the two example nets, each
through :func:`mvmpc.studies.compare.compare` exactly as ``mvmpc compare`` runs ``mpc``, and
writes ``OUT_DIR/switches.md``: per variant and net the violation integral summed over the runs,
the reactive energy, the tap operations, the largest oscillation count, and in how many runs the
variant would win the comparison against the other strategies of the baseline folders given
(``--baselines benchmark=results/compare case33bw=... cigre_mv=...``: complete ``mvmpc compare``
outputs, whose ``mpc`` rows are replaced by the variant's).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from functools import partial
from pathlib import Path

import pandas as pd

from mvmpc.control.voltage_mpc import VoltageMPCConfig
from mvmpc.control.voltage_mpc_controller import VoltageMPCController
from mvmpc.studies.compare import compare
from mvmpc.studies.compare_config import load_compare_config
from mvmpc.studies.strategies import REGISTRY, StrategyContext, _tap_coordination
from mvmpc.studies.verdict import verdict

HERE = Path(__file__).resolve().parent

#: name -> (what changes, VoltageMPCConfig fields, controller keywords)
VARIANTS: dict[str, tuple[str, dict, dict]] = {
    "default": ("the defaults", {}, {}),
    "no_recovery_effort": ("recover just enough (recovery_weight 0)", {"recovery_weight": 0.0},
                           {}),
    "shallow_recovery": ("recovery target one margin deep (recovery_depth_pu 0.005)",
                         {"recovery_depth_pu": 0.005}, {}),
    "no_intersample": ("no half-sample rows (intersample off)", {"intersample": False}, {}),
    "fixed_operating_band": ("operating band the middle half of the band, whatever the DGs can "
                             "do (operating_band fixed)", {"operating_band": "fixed"}, {}),
    "no_operating_band": ("no operating band (comfort_fraction 1)", {"comfort_fraction": 1.0},
                          {}),
    "no_margin": ("no safety margin (margin_pu 0)", {"margin_pu": 0.0}, {}),
    "no_move_suppression": ("no move suppression (r_delta 0)", {"r_delta": 0.0}, {}),
    "l1_energy": ("reactive energy priced linearly (r_l 1, r_q 0.1)", {"r_l": 1.0, "r_q": 0.1},
                  {}),
    "no_oltc": ("tap left alone", {}, {"tap": "off"}),
    "slack_rule_only": ("OLTC: the paper's slack rule only (no busbar rule)", {},
                        {"tap": "slack"}),
    "pf_bounds": ("the paper's pf bounds [0.6, 1] as limits", {}, {"pf": True}),
    "uncoupled": ("independent first-order DG responses", {}, {"uncoupled": True}),
}


def _factory(ctx: StrategyContext, cfg: dict, kw: dict) -> VoltageMPCController:
    tap = _tap_coordination(ctx)
    if tap is not None and kw.get("tap") == "off":
        tap = None
    elif tap is not None and kw.get("tap") == "slack":
        tap = replace(tap, busbar=None)
    limits = ctx.item("reactive_limits")
    if kw.get("pf"):
        limits = replace(limits, pf_min=float(ctx.setup.pf_min), pf_max=float(ctx.setup.pf_max))
    dyn = ctx.item("dg_dynamics")
    if kw.get("uncoupled"):
        dyn = dyn.without_coupling()
    return VoltageMPCController(ctx.item("linearisation"), ctx.setup, limits=limits,
                                dynamics=dyn, tap=tap, config=VoltageMPCConfig(**cfg), name="mpc")


def _nets() -> dict[str, dict]:
    out: dict[str, dict] = {"benchmark": {}}
    for name in ("case33bw", "cigre_mv"):
        c = load_compare_config(HERE / name / "config.yaml", HERE / name / "net.json")
        out[name] = {"net": c.net, "setup": c.setup, "runs": c.runs}
    return out


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    out = Path(argv[0])
    baselines = {}
    if "--baselines" in argv:
        for item in argv[argv.index("--baselines") + 1:]:
            k, _, v = item.partition("=")
            baselines[k] = pd.read_csv(Path(v) / "compare.csv")
    rows = []
    for vname, (what, cfg, kw) in VARIANTS.items():
        entry = replace(REGISTRY["mpc"], factory=partial(_factory, cfg=cfg, kw=kw))
        for net, spec in _nets().items():
            folder = out / vname / net
            compare(folder, strategies={"mpc": entry}, figures=False, **spec)
            mine = pd.read_csv(folder / "compare.csv")
            row = {"variant": vname, "what": what, "net": net,
                   "violation_pus": mine.violation_integral_pus.sum(),
                   "q_mvarh": mine.dg_q_energy_mvarh.sum(),
                   "taps": int(mine.tap_operations.sum()),
                   "max_reversals": int(mine.osc_reversals.max())}
            base = baselines.get(net)
            if base is not None:
                table = pd.concat([base[base.strategy != "mpc"], mine], ignore_index=True)
                v = verdict(table, expected=list(dict.fromkeys(table.strategy)),
                            candidate="mpc")
                row["wins"] = f"{sum(r['wins'] for r in v.as_dict()['runs'])}/{mine.run.nunique()}"
            rows.append(row)
            print(row, flush=True)
    table = pd.DataFrame(rows)
    lines = ["| variant | what | net | violation (p.u.·s, sum) | DG reactive energy (Mvarh) "
             "| taps | max reversals | runs won |", "|---|---|---|---:|---:|---:|---:|---:|"]
    for r in table.itertuples():
        lines.append(f"| {r.variant} | {r.what} | {r.net} | {r.violation_pus:.3g} | "
                     f"{r.q_mvarh:.3g} | {r.taps} | {r.max_reversals} | "
                     f"{getattr(r, 'wins', '–')} |")
    (out / "switches.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {out / 'switches.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
