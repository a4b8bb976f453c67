"""Reproduce the paper's experiments end to end: identify at 7am, compute the OPF references, run
Experiments 1 and 2 in closed loop, and write time series, KPIs, figures and a short report.

Two controller settings are run side by side:

* ``paper``: the paper's MPC exactly (Section III): N = 10, Nu = 2, Q = 10 I, R = 0.1 I,
  mu1 = mu2 = 1000, purely quadratic slack penalty (``lam = 0``);
* ``exact``: the same MPC with mvmpc's default exact-penalty term (``lam = 1000``), which keeps the
  slacks at zero whenever the DGs can meet the band (see :mod:`mvmpc.control.mpc`).

The paper's figures are drawn from the ``paper`` runs.
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mvmpc import __version__
from mvmpc.control.mpc import MPCConfig
from mvmpc.control.oltc import OLTCConfig
from mvmpc.control.opf import OPFResult, opf_references
from mvmpc.identification.model import ImpulseResponseModel
from mvmpc.identification.run import identify_benchmark
from mvmpc.network import HOURS, benchmark_net, control_setup
from mvmpc.scenarios.closed_loop import ClosedLoopResult, ClosedLoopSpec, run_closed_loop
from mvmpc.scenarios.experiments import (
    EXPERIMENT1_DURATION_S,
    EXPERIMENT2_DURATION_S,
    EXPERIMENT2_DWELL_TIME_S,
    experiment1_events,
    experiment2_events,
)

CONTROLLERS: dict[str, MPCConfig] = {
    "paper": MPCConfig(lam=0.0),
    "exact": MPCConfig(),
}


@dataclass(frozen=True)
class ReproductionPlan:
    """Which runs a reproduction makes (all of them by default)."""

    hours: tuple[str, ...] = HOURS
    controllers: tuple[str, ...] = ("paper", "exact")
    experiment1_duration_s: float = EXPERIMENT1_DURATION_S
    experiment2_duration_s: float = EXPERIMENT2_DURATION_S
    experiment2: bool = True

    def specs(self) -> list[ClosedLoopSpec]:
        """The closed-loop runs, Experiment 1 at every hour, then Experiment 2 without/with OLTC."""
        out = []
        for c in self.controllers:
            mpc = CONTROLLERS[c]
            for h in self.hours:
                out.append(ClosedLoopSpec(
                    name=f"exp1_{h}_{c}", hour=h, duration_s=self.experiment1_duration_s,
                    events=tuple(experiment1_events()), mpc=mpc,
                ))
            if self.experiment2:
                for with_oltc in (False, True):
                    tag = "oltc" if with_oltc else "no_oltc"
                    out.append(ClosedLoopSpec(
                        name=f"exp2_{tag}_{c}", hour="7am",
                        duration_s=self.experiment2_duration_s,
                        events=tuple(experiment2_events()), mpc=mpc, oltc_logic=with_oltc,
                        oltc=OLTCConfig(dwell_time_s=EXPERIMENT2_DWELL_TIME_S),
                    ))
        return out


def _versions() -> dict[str, str]:
    import numba
    import pandapower
    import scipy

    return {
        "mvmpc": __version__, "python": platform.python_version(), "numpy": np.__version__,
        "scipy": scipy.__version__, "pandapower": pandapower.__version__,
        "numba": numba.__version__,
    }


def reproduce(
    out_dir: str | Path,
    *,
    plan: ReproductionPlan | None = None,
    model_path: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
    figures: bool = True,
) -> dict:
    """Run the reproduction and write everything under ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Output folder; gets ``model_7am.npz``, ``identification.json``, one folder per run with
        ``timeseries.csv``, ``summary.json``, ``fig*.png`` and ``report.md``.
    plan : ReproductionPlan, optional
    model_path : path, optional
        Use this impulse-response model instead of identifying one.
    progress : callable, optional
        Called with a short label before each stage (progress bars).
    figures : bool
        Draw the PNG figures.

    Returns
    -------
    dict
        The content of ``summary.json``.
    """
    from mvmpc.report.kpis import run_kpis

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plan = plan or ReproductionPlan()
    setup = control_setup()
    note = progress or (lambda _label: None)
    w0 = time.perf_counter()

    note("identification at 7am")
    if model_path is not None:
        model = ImpulseResponseModel.load(model_path)
        ident = {"model_file": str(model_path), "identified": False}
    else:
        ident_res = identify_benchmark("7am", method="step", setup=setup, validate=True)
        model = ident_res.model
        model.save(out / "model_7am.npz")
        ident = ident_res.summary()
        ident["model_file"] = "model_7am.npz"
        ident["identified"] = True
    (out / "identification.json").write_text(json.dumps(ident, indent=2))

    refs: dict[str, OPFResult] = {}
    for h in sorted({s.hour for s in plan.specs()}, key=HOURS.index):
        note(f"OPF references at {h}")
        refs[h] = opf_references(benchmark_net(h), setup)

    results: dict[str, ClosedLoopResult] = {}
    summary_runs = {}
    for spec in plan.specs():
        note(spec.name)
        res = run_closed_loop(spec, model, setup, references=refs[spec.hour])
        results[spec.name] = res
        run_dir = out / spec.name
        run_dir.mkdir(exist_ok=True)
        res.frame.to_csv(run_dir / "timeseries.csv", index=False, float_format="%.10g")
        k = run_kpis(res.frame, setup)
        k.update({
            "status": res.status, "error": res.error, "wall_s": res.wall_s,
            "hour": spec.hour, "controller": _controller_name(spec.mpc),
            "oltc_logic": spec.oltc_logic, "fallbacks": res.n_fallbacks,
            "references": {
                "status": res.references.status, "message": res.references.message,
                "v_ref_pu": res.references.v_ref_pu, "pf_ref": res.references.pf_ref,
            },
        })
        summary_runs[spec.name] = k

    summary = {
        "runs": summary_runs,
        "identification": ident,
        "versions": _versions(),
        "wall_s": time.perf_counter() - w0,
        "mpc": {c: _mpc_dict(CONTROLLERS[c]) for c in plan.controllers},
    }
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2))
    if figures:
        note("figures")
        from mvmpc.scenarios.reproduce_figures import write_figures

        write_figures(out, results, setup)
    note("report")
    from mvmpc.scenarios.reproduce_report import write_report

    write_report(out, summary, results)
    note("HTML report")
    from mvmpc.report.html import write_html_report

    write_html_report(out)
    return summary


def _controller_name(cfg: MPCConfig) -> str:
    for name, c in CONTROLLERS.items():
        if c == cfg:
            return name
    return "custom"


def _mpc_dict(cfg: MPCConfig) -> dict:
    from dataclasses import asdict

    return asdict(cfg)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def short_plan() -> ReproductionPlan:
    """A reduced plan for tests: 7am only, Experiment 1 for 300 s, paper controller."""
    return replace(ReproductionPlan(), hours=("7am",), controllers=("paper",),
                   experiment1_duration_s=300.0, experiment2=False)
