"""The paper's Figures 3-12 from a reproduction's runs (PNG files in the output folder)."""

from __future__ import annotations

from pathlib import Path

from mvmpc.network.control_setup import ControlSetup
from mvmpc.report.figures import plot_oltc_comparison, plot_pf_refs, plot_voltages
from mvmpc.scenarios.closed_loop import ClosedLoopResult

# paper figure numbers of Experiment 1: (voltages, power factors) per hour
FIGURES_EXP1 = {"7am": (3, 4), "1pm": (5, 6), "7pm": (7, 8), "1am": (9, 10)}
FIGURES_EXP2 = {1: 11, 2: 12}


def write_figures(
    out: Path, results: dict[str, ClosedLoopResult], setup: ControlSetup
) -> list[Path]:
    """Write every figure that the runs in ``results`` allow; returns the files written."""
    written = []
    for controller in ("paper", "exact"):
        suffix = "" if controller == "paper" else "_exact"
        label = "paper's MPC" if controller == "paper" else "MPC with exact slack penalty"
        for hour, (fv, fp) in FIGURES_EXP1.items():
            res = results.get(f"exp1_{hour}_{controller}")
            if res is None:
                continue
            written.append(plot_voltages(
                res.frame, out / f"fig{fv:02d}_exp1_{hour}_voltages{suffix}.png",
                f"Experiment 1, {hour} ({label}, 7am model): voltages", setup,
            ))
            written.append(plot_pf_refs(
                res.frame, out / f"fig{fp:02d}_exp1_{hour}_pf{suffix}.png",
                f"Experiment 1, {hour} ({label}): power-factor references", setup,
            ))
        without = results.get(f"exp2_no_oltc_{controller}")
        with_ = results.get(f"exp2_oltc_{controller}")
        if without is not None and with_ is not None:
            for feeder, fig in FIGURES_EXP2.items():
                written.append(plot_oltc_comparison(
                    without.frame, with_.frame,
                    out / f"fig{fig:02d}_exp2_feeder{feeder}{suffix}.png", feeder,
                    f"Experiment 2, feeder {feeder} ({label}): without / with OLTC control",
                    setup, events=[(180.0, "loads N03, N18 off")],
                ))
    return written
