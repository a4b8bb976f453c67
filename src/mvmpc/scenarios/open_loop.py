"""Open-loop runs: a scenario's events applied to the plant, no controller, recorded to disk.

:func:`simulate` builds the plant of a :class:`~mvmpc.scenarios.scenario_file.Scenario`, schedules
its events and advances in ``sample_s`` steps, recording one row per sample (t = 0 included) in the
column format of :class:`~mvmpc.scenarios.recorder.TimeSeriesRecorder`. It writes

* ``timeseries.csv``: ``t_s``, ``vm_pu:<bus>`` (every bus of the net, or ``record_buses``),
  ``p_mw:<DG>``, ``q_mvar:<DG>`` (+ injected), ``pf_ref:<DG>`` (absorbing; NaN in Q mode),
  ``tap_pos``;
* ``run.json``: versions, the scenario file and its SHA-256, the parsed scenario, wall time, solver
  statistics, tap operations and the status (``ok``, ``failed`` with the message, or
  ``interrupted``).

A sample at time t is taken after the events due at t have fired: a step shows at its own time.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from mvmpc.plant import PLANT_VERSION, SimulationError
from mvmpc.scenarios.provenance import package_versions
from mvmpc.scenarios.recorder import TimeSeriesRecorder
from mvmpc.scenarios.scenario_file import Scenario, ScenarioError, load_scenario

__all__ = ["OpenLoopResult", "run_simulate_command", "sample_times", "simulate"]

TIMESERIES_FILE = "timeseries.csv"
RUN_FILE = "run.json"


@dataclass(frozen=True)
class OpenLoopResult:
    """What an open-loop run produced.

    Attributes
    ----------
    status : str
        ``"ok"`` (a failed run raises instead of returning).
    out_dir : pathlib.Path
        Output folder.
    timeseries_csv, run_json : pathlib.Path
        The two files written.
    frame : pandas.DataFrame
        The recorded table (the content of ``timeseries.csv``).
    wall_s : float
        Wall-clock time of the run, plant construction included (s).
    n_samples : int
        Rows recorded.
    tap_operations : int
        OLTC operations executed.
    stats : dict
        The plant's solver statistics (:class:`mvmpc.plant.simulator.SolverStats` as a dict).
    """

    status: str
    out_dir: Path
    timeseries_csv: Path
    run_json: Path
    frame: pd.DataFrame
    wall_s: float
    n_samples: int
    tap_operations: int
    stats: dict[str, Any]


def sample_times(duration_s: float, sample_s: float) -> np.ndarray:
    """Output instants: ``0, sample_s, 2 sample_s, ...`` and ``duration_s`` itself (s).

    Computed as ``k * sample_s`` (no accumulated rounding); the last interval is shorter when
    ``duration_s`` is not a multiple of ``sample_s``.

    Parameters
    ----------
    duration_s : float
        Length of the run (s).
    sample_s : float
        Output interval (s).
    """
    n = math.floor(duration_s / sample_s + 1e-9)
    t = np.arange(n + 1, dtype=float) * sample_s
    if n >= 1 and abs(t[-1] - duration_s) <= 1e-9 * max(1.0, duration_s):
        t[-1] = duration_s
    elif t[-1] < duration_s:
        t = np.append(t, duration_s)
    return t


def _write_run_json(path: Path, info: dict[str, Any]) -> None:
    def default(o: Any) -> Any:
        if isinstance(o, np.integer | np.floating):
            return o.item()
        if isinstance(o, Path):
            return str(o)
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    path.write_text(json.dumps(info, indent=2, default=default, allow_nan=False) + "\n",
                    encoding="utf-8")


def simulate(scenario: Scenario, out_dir: str | Path, progress: bool = True) -> OpenLoopResult:
    """Run a scenario open loop and write ``timeseries.csv`` and ``run.json`` to ``out_dir``.

    Parameters
    ----------
    scenario : Scenario
        From :func:`~mvmpc.scenarios.scenario_file.load_scenario`.
    out_dir : str or Path
        Output folder, created if needed; existing files of the same names are replaced.
    progress : bool
        Show a tqdm bar over simulated time (only on a terminal).

    Returns
    -------
    OpenLoopResult

    Raises
    ------
    mvmpc.plant.SimulationError
        If the plant fails (at initialisation or mid-run). What was recorded until then is written,
        with ``status: failed`` and the message in ``run.json``; the exception carries a note naming
        the output folder.
    ScenarioError
        If the plant cannot model the scenario's network.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out / TIMESERIES_FILE, out / RUN_FILE
    for stale in (csv_path, json_path):
        stale.unlink(missing_ok=True)
    spec = scenario.spec
    started = datetime.now(UTC).isoformat(timespec="seconds")
    w0 = time.perf_counter()
    info: dict[str, Any] = {
        "status": "running",
        "message": None,
        "versions": {**package_versions(), "plant": PLANT_VERSION},
        "scenario_file": None if scenario.path is None else str(scenario.path),
        "scenario_sha256": scenario.sha256,
        "scenario": scenario.content(),
        "started_utc": started,
    }
    plant = None
    rec: TimeSeriesRecorder | None = None
    bar = None
    status, message, error = "ok", None, None
    try:
        plant = scenario.build_plant()
        plant.schedule(scenario.plant_events())
        buses = tuple(spec.record_buses) if spec.record_buses is not None else plant.bus_names
        measure_arg = None if buses == plant.bus_names else buses
        dgs = plant.dg_names
        names = tuple(plant.oltc_names)
        rec = TimeSeriesRecorder(buses, dgs, oltcs=names if len(names) > 1 else ())
        nan = math.nan
        times = sample_times(spec.duration_s, spec.sample_s)
        bar = tqdm(
            total=float(spec.duration_s), unit="s", desc="simulating", leave=False,
            disable=None if progress else True,
            bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]",
        )
        t_prev = 0.0
        for t in times:
            plant.advance(float(t))  # at t = 0 this fires the events due at 0
            refs = plant.references()
            rec.add(plant.measure(measure_arg), [refs[d].get("pf_ref", nan) for d in dgs])
            bar.update(float(t) - t_prev)
            t_prev = float(t)
    except SimulationError as exc:
        status, message, error = "failed", str(exc), exc
    except KeyboardInterrupt as exc:
        status, message, error = "interrupted", "interrupted by the user", exc
    finally:
        if bar is not None:
            bar.close()

    frame = rec.to_frame() if rec is not None else pd.DataFrame()
    if rec is not None:
        frame.to_csv(csv_path, index=False, float_format="%.10g")
    wall = time.perf_counter() - w0
    info.update(
        status=status,
        message=message,
        failed_at_s=getattr(error, "t_s", None),
        wall_s=round(wall, 4),
        t_end_s=None if plant is None else float(plant.t_s),
        n_samples=len(frame),
        sample_s=spec.sample_s,
        columns=list(frame.columns),
        timeseries=TIMESERIES_FILE if rec is not None else None,
        tap_operations=None if plant is None else int(plant.tap_operations),
        final_tap_pos=None if plant is None else int(plant.tap_pos),
        solver_stats=None if plant is None else asdict(plant.stats),
        initial_tap_pos=None if frame.empty else int(frame["tap_pos"].iloc[0]),
    )
    _write_run_json(json_path, info)
    if error is not None:
        error.add_note(f"partial results ({len(frame)} samples) written to {out}")
        raise error
    if plant is None:  # not reached: a run without an error has built its plant
        raise RuntimeError("the open-loop run ended with neither a plant nor an error")
    return OpenLoopResult(
        status=status, out_dir=out, timeseries_csv=csv_path, run_json=json_path, frame=frame,
        wall_s=wall, n_samples=len(frame), tap_operations=int(plant.tap_operations),
        stats=asdict(plant.stats),
    )


def _summary(scenario: Scenario, res: OpenLoopResult) -> str:
    df = res.frame
    vm_cols = [c for c in df.columns if c.startswith("vm_pu:")]
    vm = df[vm_cols].to_numpy()
    i_lo, j_lo = np.unravel_index(int(np.argmin(vm)), vm.shape)
    i_hi, j_hi = np.unravel_index(int(np.argmax(vm)), vm.shape)
    t = df["t_s"].to_numpy()
    name = scenario.path.name if scenario.path is not None else "<scenario>"
    lines = [
        f"scenario   {name} ({scenario.network_label}, {scenario.duration_s:g} s, "
        f"{len(scenario.spec.events)} events)",
        f"simulated  {t[-1]:g} s in {res.wall_s:.1f} s wall ({res.n_samples} samples every "
        f"{scenario.sample_s:g} s, {res.stats['steps']} integration steps)",
        f"voltages   min {vm[i_lo, j_lo]:.4f} p.u. ({vm_cols[j_lo][6:]} at {t[i_lo]:g} s), "
        f"max {vm[i_hi, j_hi]:.4f} p.u. ({vm_cols[j_hi][6:]} at {t[i_hi]:g} s)",
        f"OLTC       {res.tap_operations} operations, final position "
        f"{int(df['tap_pos'].iloc[-1]):+d}",
        f"wrote      {res.timeseries_csv}, {res.run_json}",
    ]
    return "\n".join(lines)


def run_simulate_command(scenario_path: str, out_dir: str, progress: bool) -> int:
    """What ``mvmpc simulate SCENARIO.yaml --out DIR`` does: load, run, print a short summary.

    Parameters
    ----------
    scenario_path : str
        The scenario file.
    out_dir : str
        Output folder.
    progress : bool
        Show a progress bar (on a terminal).

    Returns
    -------
    int
        0 on success; 1 when the simulation failed (the message is printed to stderr and the
        partial results are on disk).

    Raises
    ------
    ScenarioError
        For user errors: a bad scenario file, or an output folder that cannot be created.
    """
    scenario = load_scenario(scenario_path)
    try:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError(
            f"{out_dir}: cannot create the output folder: {exc.strerror or exc}", path=out_dir
        ) from None
    try:
        res = simulate(scenario, out_dir, progress=progress)
    except SimulationError as exc:
        print(f"mvmpc: simulation failed: {exc}", file=sys.stderr)
        print(f"partial results and run.json written to {out_dir}", file=sys.stderr)
        return 1
    print(_summary(scenario, res))
    return 0
