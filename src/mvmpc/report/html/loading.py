"""Reading a reproduce or simulate output folder."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from mvmpc.network import control_setup
from mvmpc.report.html.common import (
    IDENTIFICATION_FILE,
    OLTC_NAME,
    REPORT_MD_FILE,
    RUN_FILE,
    SUMMARY_FILE,
    TIMESERIES_FILE,
    _read_json,
)


@dataclass
class _Run:
    """One run of the folder: its time series (None when missing), KPIs and description."""

    name: str
    folder: Path
    frame: pd.DataFrame | None
    kpis: dict[str, Any]
    problem: str | None = None


@dataclass
class _Output:
    """What was read from an output folder."""

    folder: Path
    kind: str  # "reproduce" or "simulate"
    runs: list[_Run]
    summary: dict[str, Any] | None = None
    run_info: dict[str, Any] | None = None
    identification: dict[str, Any] | None = None
    report_md: str | None = None
    notes: list[str] = field(default_factory=list)


def _read_timeseries(path: Path) -> pd.DataFrame:
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise ValueError(f"{path}: cannot read it as CSV ({type(exc).__name__}: {exc})") from exc
    missing = [c for c in ("t_s",) if c not in df]
    if missing or not any(c.startswith("vm_pu:") for c in df.columns):
        what = "a 't_s' column" if missing else "any 'vm_pu:<bus>' column"
        raise ValueError(f"{path}: not an mvmpc time series: it has no {what}")
    return df


def _load_output(folder: Path) -> _Output:
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such folder")
    summary_path = folder / SUMMARY_FILE
    if summary_path.is_file():
        return _load_reproduction(folder, _read_json(summary_path))
    ts_path = folder / TIMESERIES_FILE
    if ts_path.is_file():
        return _load_single_run(folder)
    raise ValueError(
        f"{folder} is not an mvmpc output folder: it has neither {SUMMARY_FILE} (written by "
        f"`mvmpc reproduce`) nor compare.csv (written by `mvmpc compare`) nor {TIMESERIES_FILE} "
        f"with {RUN_FILE} (written by `mvmpc simulate`)"
    )


def _load_reproduction(folder: Path, summary: dict[str, Any]) -> _Output:
    runs_kpis = summary.get("runs")
    if not isinstance(runs_kpis, dict) or not runs_kpis:
        raise ValueError(f"{folder / SUMMARY_FILE}: has no 'runs' (a mapping run name -> KPIs)")
    runs: list[_Run] = []
    for name, kpis in runs_kpis.items():
        run_folder = folder / name
        ts_path = run_folder / TIMESERIES_FILE
        frame, problem = None, None
        if ts_path.is_file():
            frame = _read_timeseries(ts_path)
            if frame.empty:
                frame, problem = None, f"{ts_path.relative_to(folder)} has no samples"
        else:
            problem = f"{ts_path.relative_to(folder)} is missing: no time series to plot"
        runs.append(_Run(name, run_folder, frame, dict(kpis or {}), problem))
    ident = summary.get("identification")
    ident_path = folder / IDENTIFICATION_FILE
    if ident is None and ident_path.is_file():
        ident = _read_json(ident_path)
    md_path = folder / REPORT_MD_FILE
    report_md = md_path.read_text(encoding="utf-8") if md_path.is_file() else None
    return _Output(folder, "reproduce", runs, summary=summary, identification=ident,
                   report_md=report_md)


def _load_single_run(folder: Path) -> _Output:
    frame = _read_timeseries(folder / TIMESERIES_FILE)
    run_path = folder / RUN_FILE
    notes = []
    if run_path.is_file():
        info = _read_json(run_path)
    else:
        info = {}
        notes.append(f"{RUN_FILE} is missing: the provenance of this run is unknown.")
    kpis: dict[str, Any] = {"status": info.get("status", "unknown")}
    scen = info.get("scenario") if isinstance(info.get("scenario"), dict) else {}
    if scen.get("hour"):
        kpis["hour"] = scen["hour"]
    kpis["controller"] = "open loop" if "eps1" not in frame else "closed loop"
    try:
        from mvmpc.report.kpis import run_kpis

        kpis.update(run_kpis(frame, control_setup()))
        notes.append("KPIs computed by the report from timeseries.csv.")
    except (KeyError, ValueError, IndexError) as exc:
        notes.append(f"KPIs not computed: {exc}")
    run = _Run(folder.name or "run", folder, frame, kpis)
    if frame.empty:
        run.frame, run.problem = None, f"{TIMESERIES_FILE} has no samples"
    return _Output(folder, "simulate", [run], run_info=info, notes=notes)



def _network_for(out: _Output) -> tuple[Any, str | None, str | None]:
    """The pandapower net of the output, the OLTC's name, or None and why not."""
    from mvmpc.network import benchmark_net

    if out.kind == "reproduce":
        return benchmark_net("7am"), OLTC_NAME, None
    info = out.run_info or {}
    scen = info.get("scenario") if isinstance(info.get("scenario"), dict) else None
    if scen is None:
        hour = "7am"
        return benchmark_net(hour), OLTC_NAME, None
    network = scen.get("network", "benchmark")
    if network == "benchmark":
        return benchmark_net(str(scen.get("hour") or "7am")), OLTC_NAME, None
    if isinstance(network, dict) and network.get("file"):
        path = Path(str(network["file"]))
        if not path.is_absolute() and info.get("scenario_file"):
            path = Path(str(info["scenario_file"])).parent / path
        from mvmpc.network.io import NetworkFileError, read_json_net

        try:
            net = read_json_net(path)
        except NetworkFileError as exc:
            return None, None, f"the network file cannot be read: {exc}"
        return net, network.get("oltc") or OLTC_NAME, None
    return None, None, "run.json does not say which network was simulated"


