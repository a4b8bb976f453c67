"""The files of a comparison (:func:`mvmpc.studies.compare.compare`), written from its call.

Before the jobs, :func:`call_provenance` saves the identified models and records where the
comparison came from; after them, :func:`write_outputs` writes ``compare.csv``, the verdict and
the Pareto front, the figures, ``compare.md`` and ``compare_traces.csv``, and :func:`finish`
``compare.json``, ``report.html`` and the last ``progress.json``. A writer that fails is a
``write_errors`` entry of the ledger, not a lost comparison. The tables and texts themselves
are formatted by :mod:`mvmpc.studies.compare_writers` and :mod:`mvmpc.studies.compare_figures`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from mvmpc.network.benchmark import OLTC_NAME
from mvmpc.report.fork_split import Children, run_each, run_split
from mvmpc.scenarios.provenance import file_sha256, package_versions, provenance, write_json_atomic
from mvmpc.studies.compare_figures import plot_bus, plot_kpis, plot_n18
from mvmpc.studies.compare_study import CompareStudy
from mvmpc.studies.compare_writers import (
    CSV_COLUMNS,
    calm_hint,
    compare_md,
    kpi_table,
    plain_json,
    traces_frame,
    worst_node,
)
from mvmpc.studies.ledger import now_utc, write_csv_atomic
from mvmpc.studies.strategies import StudyInputs, strategy_label
from mvmpc.studies.verdict import (
    PARETO_OBJECTIVES,
    TIE_TOL_PUS,
    explain_losses,
    pareto_front,
    verdict,
)

if TYPE_CHECKING:
    from mvmpc.studies.compare import _Call

__all__ = ["EarlyFigures", "call_provenance", "finish", "write_outputs"]


def call_provenance(c: _Call, seeds: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`~mvmpc.scenarios.provenance.provenance` of the call, with the model files (saved
    here as ``model_<op>.npz`` / ``model_q_<op>.npz``).

    Parameters
    ----------
    c : _Call
        The call, its inputs prepared.
    seeds : mapping
        The identification seeds.
    """
    model_files = _save_models(c.out, c.inputs, c.study.op_model)
    main = f"model_{c.study.op_model}.npz"
    prov = provenance(
        {"quick": c.quick, "hours": list(c.study.hours), "strategies": list(c.entries),
         "local_dgs": list(c.ldgs), "model": c.model_label, "out_dir": str(c.out),
         "runs": [{"name": r.name, "duration_s": r.duration_s} for r in c.study.runs],
         "models_by_hour": sorted(c.inputs.models_by_hour) if c.inputs.models_by_hour else None,
         "network": plain_json(c.source) if c.study.foreign else "benchmark",
         "skipped": c.skipped, "workers": c.workers},
        model_path=c.out / main if "sha256" in model_files.get(main, {}) else None,
        seed=dict(seeds) or None,
    )
    prov["model_files"] = model_files
    prov["result_store"] = c.from_store
    return prov


def _save_models(out: Path, inputs: StudyInputs, op: str) -> dict[str, Any]:
    """``model_<op>.npz`` and ``model_q_<op>.npz`` with their sha256 (or why not)."""
    files: dict[str, Any] = {}
    for label, m in ((f"model_{op}.npz", inputs.model), (f"model_q_{op}.npz", inputs.q_model)):
        if m is not None and hasattr(m, "save"):
            try:
                m.save(out / label)
                files[label] = {"sha256": file_sha256(out / label)}
            except Exception as exc:  # a custom model object that cannot be saved
                files[label] = {"error": f"{type(exc).__name__}: {exc}"}
    return files


#: Relative drawing time of a comparison figure (measured on the benchmark: the bar charts of
#: every strategy's KPIs take about three times an overlay), to balance the split.
_FIGURE_COST = {"kpis": 3.0, "n18": 1.0, "worst": 1.0, "pareto": 1.0}


class _NotWritten(Exception):
    """A figure whose error the ledger recorded (:func:`_figures`)."""


def _run_figures(out: Path, table: pd.DataFrame, frames: Mapping[str, pd.DataFrame],
                 run: str, study: CompareStudy, worst: str | None) -> list[tuple[str, Any]]:
    """The figures of one run that need only its own KPI rows and time series: the KPI bars,
    and the voltage overlay (N18 on the benchmark, the worst controlled bus ``worst`` on a
    user's net); (file name, drawing function) pairs."""
    setup = study.setup
    todo: list[tuple[str, Any]] = [(f"kpis_{run}.png",
                                    lambda: plot_kpis(table, run, out / f"kpis_{run}.png"))]
    if not study.foreign:
        todo.append((f"n18_{run}.png", lambda: plot_n18(
            frames, run, out / f"n18_{run}.png", float(setup.v_max_pu))))
    elif worst:
        todo.append((f"worst_{run}.png", lambda: plot_bus(
            frames, run, out / f"worst_{run}.png", float(setup.v_max_pu), str(worst),
            float(setup.v_min_pu), " (worst controlled bus)")))
    return todo


class EarlyFigures:
    """Each run's :func:`_run_figures`, drawn by a forked child as soon as every strategy of the
    run has ended, while the other runs compute (or, with worker processes, while this process
    waits for them); the Pareto panels wait for the verdict, which marks its candidate.

    The child inherits the rows and time series (nothing is pickled) and leaves with status 0
    only if every figure was written; :func:`_figures` then skips those files, and draws again,
    through the ledger's guard, those of a child that failed or hung. The files are the bytes
    one process writes drawing them after the jobs (the rows of a finished run are those of the
    final table, in its order). Without ``os.fork`` nothing is drawn early.

    Parameters
    ----------
    out : Path
        The comparison's folder.
    study : CompareStudy
        Its runs, set-up and what a user's net plots.
    """

    def __init__(self, out: Path, study: CompareStudy) -> None:
        self._out, self._study = out, study
        self._children = Children()  # payload: the file names a child writes

    def run_done(self, run: str, rows: list[dict[str, Any]],
                 frames: dict[str, pd.DataFrame]) -> None:
        """Every strategy of ``run`` has ended: fork the child that draws its figures.

        Parameters
        ----------
        run : str
            The run's name.
        rows : list of dict
            The KPI rows so far (those of ``run`` complete).
        frames : dict of str to pandas.DataFrame
            The run's time series by strategy.
        """
        if not hasattr(os, "fork") or not frames:
            return
        try:  # the figures are drawn after the jobs anyway: nothing here may stop the jobs
            worst = (worst_node(frames, self._study.setup, buses=self._study.worst_buses)
                     if self._study.foreign else None)
            todo = _run_figures(self._out, kpi_table(rows), frames, run, self._study, worst)
        except Exception:  # drawn, and the error recorded, after the jobs
            return
        self._children.start([fn for _, fn in todo], [n for n, _ in todo])

    def scheduled(self) -> set[str]:
        """The file names the children were started to write."""
        return {name for names in self._children.payloads() for name in names}

    def collect(self) -> set[str]:
        """Wait for every child; the file names the successful ones wrote."""
        return {name for names, ok in self._children.collect() if ok for name in names}

    def close(self) -> None:
        """End the children still drawing (an interrupted comparison). Idempotent."""
        self._children.close()


def _figures(c: _Call) -> list[Path]:
    """The PNGs of every finished run: those :class:`EarlyFigures` drew during the jobs, and
    the others (the Pareto panels), about half of them drawn by a forked child
    (:func:`mvmpc.report.fork_split.run_split`: the same bytes) while the last run's early
    child finishes; then what an early child did not write is drawn here. A figure that fails
    is a ``write_errors`` entry (recorded by this process, which draws again what a failed
    child drew)."""
    from mvmpc.report.pareto import plot_pareto_png

    c.note("figures")
    out, lg, frames_by_run = c.out, c.ledger, c.res.frames
    scheduled = c.early.scheduled() if c.early is not None else set()
    todo: list[tuple[str, Any]] = []
    for run in [r for r in c.study.runs if r.name in frames_by_run]:
        name = run.name
        todo += _run_figures(out, c.table, frames_by_run[name], name, c.study,
                             c.worst.get(name))
        todo.append((f"pareto_{name}.png", lambda n=name: plot_pareto_png(
            {"pareto": c.pareto}, n, out / f"pareto_{n}.png")))

    def task(label: str, fn: Any) -> Any:
        def draw() -> None:
            if lg.guard(label, fn) is None:
                raise _NotWritten(label)
        return draw

    # the others first, while the last run's child still draws; then what a child did not
    left = [(label, fn) for label, fn in todo if label not in scheduled]
    errors = run_split([task(label, fn) for label, fn in left],
                       [_FIGURE_COST.get(label.split("_", 1)[0], 1.0) for label, _ in left])
    drawn = c.early.collect() if c.early is not None else set()
    again = [(label, fn) for label, fn in todo if label in scheduled and label not in drawn]
    errors += run_each([task(label, fn) for label, fn in again])
    failed = {label for (label, _), e in zip(left + again, errors, strict=True) if e is not None}
    return [out / label for label, _ in todo if label not in failed]


def _info(c: _Call) -> dict[str, Any]:
    """What compare.md says about the set-up."""
    study, setup = c.study, c.study.setup
    info: dict[str, Any] = {
        "model": c.model_label, "local_dgs": c.ldgs,
        "durations": ", ".join(sorted({f"{r.duration_s:g} s" for r in study.runs})),
        "wall_s": c.ledger.wall_s, "band": (float(setup.v_min_pu), float(setup.v_max_pu))}
    if study.foreign:
        src = c.source or {}
        o = study.oltc
        info["foreign"] = {
            "network": src.get("net_file") or str(getattr(study.net, "name", "") or "(in memory)"),
            "runs": study.runs_desc, "buses": study.assessed,
            "controlled": list(setup.controlled_nodes), "skipped": dict(c.skipped),
            "has_oltc": o.has_oltc, "busbars": study.busbars(),
            "oltc": (f"{src.get('oltc') or OLTC_NAME}, busbar {o.busbar}, taps "
                     f"{o.tap_range[0]}..{o.tap_range[1]}; the MPC variants run the "
                     "slack-driven OLTC logic (Ts = 75 s)") if o.has_oltc and not study.oltcs
            else ("; ".join(f"{x.name}, busbar {x.busbar}, taps {x.tap_range[0]}.."
                            f"{x.tap_range[1]}" for x in study.oltcs)
                  + f": {len(study.oltcs)} substations, one OLTC each; the relay and the MPC "
                    "variants' OLTC logic act per substation on the feeders it supplies")
            if study.oltcs else "none (tap fixed); the MPC variants run without OLTC logic"}
    return info


def _pareto_info(front: pd.DataFrame, candidate: str | None) -> dict[str, Any]:
    """``compare.json``'s ``pareto``."""
    from mvmpc.studies.compare_writers import PARETO_LABELS

    return {"objectives": [{"column": k, "label": PARETO_LABELS.get(k, k), "sense": "min"}
                           for k in PARETO_OBJECTIVES],
            "candidate": candidate, "tie_tol_pus": TIE_TOL_PUS,
            "rows": plain_json(front.to_dict(orient="records"))}


def write_outputs(c: _Call, *, figures: bool, candidate: str | None) -> None:
    """compare.csv, the verdict, the Pareto front, the figures, compare.md, the traces.

    Parameters
    ----------
    c : _Call
        The call, its jobs run.
    figures : bool
        Draw the PNGs.
    candidate : str or None
        The strategy the verdict is about (None: :func:`mvmpc.studies.verdict.pick_candidate`).
    """
    lg, res, study = c.ledger, c.res, c.study
    setup = study.setup
    c.table = table = kpi_table(res.rows)
    front = lg.guard("pareto", lambda: pareto_front(table))
    families = {n: e.family for n, e in c.entries.items()}
    c.verdict = v = lg.guard("verdict", lambda: verdict(
        table, c.skipped, candidate=candidate, front=front, families=families))
    with lg.interruptible("figures and reports"):
        write_csv_atomic(table[list(CSV_COLUMNS)], c.out / "compare.csv")
        c.worst = {r.name: lg.guard(f"worst node {r.name}", lambda r=r: worst_node(
            res.frames.get(r.name, {}), setup, buses=study.worst_buses)) for r in study.runs}
        if front is not None:
            c.pareto = _pareto_info(front, v.best if v is not None else None)
        if figures:
            c.figures = _figures(c)
        c.note("report")
        info = _info(c)

        def md() -> None:
            why = explain_losses(table, res.frames, v.best,
                                 buses=study.assessed if study.foreign else None,
                                 band=(float(setup.v_min_pu), float(setup.v_max_pu)))
            text = compare_md(table, v, info, c.figures, front=front, losses=why,
                              ledger_state=lg.state)
            (c.out / "compare.md").write_text(text, encoding="utf-8")

        if v is None:
            lg.state["write_errors"]["compare.md"] = "no verdict (see 'verdict')"
        else:
            lg.guard("compare.md", md)
        lg.guard("compare_traces.csv", lambda: traces_frame(res.frames, c.worst).to_csv(
            c.out / "compare_traces.csv", index=False, float_format="%.7g"))


def _record(c: _Call) -> dict[str, Any]:
    """The content of ``compare.json``."""
    st, study, setup, v = c.ledger.state, c.study, c.study.setup, c.verdict
    settings = c.res.settings if c.res is not None else {}
    return plain_json({
        "status": st["status"], "finished": st["finished"], "pending": st["pending"],
        "failed": st["failed"], "failures": st["failures"],
        "interrupted_run": st["interrupted_run"], "started_utc": c.ledger.started_utc,
        "finished_utc": now_utc(), "wall_s": c.ledger.wall_s, "versions": package_versions(),
        "provenance": st["provenance"], "quick": c.quick, "workers": c.workers,
        "hours": list(dict.fromkeys(r.hour for r in study.runs if r.experiment == 1)),
        "model": c.model_label, "local_dgs": list(c.ldgs),
        "band_pu": [float(setup.v_min_pu), float(setup.v_max_pu)],
        "network": plain_json(c.source) if study.foreign else "benchmark",
        "assessed_buses": list(study.assessed),
        "controlled_nodes": list(setup.controlled_nodes),
        "manipulated_dgs": list(setup.manipulated_dgs),
        "measured_disturbance_dgs": list(setup.measured_disturbance_dgs),
        "skipped": dict(c.skipped),
        "strategy_choice": c.strategy_choice,
        "runs": [{"name": r.name, "experiment": r.experiment, "hour": r.hour,
                  "duration_s": r.duration_s, "worst_node": c.worst.get(r.name),
                  "events": [{"type": type(e).__name__, **plain_json(e)} for e in r.events]}
                 for r in study.runs],
        "strategies": {s: {"label": strategy_label(s, has_oltc=study.oltc.has_oltc,
                                                   busbars=study.busbars() if study.foreign
                                                   else None)
                           if e.family != "custom" else e.label,
                           "family": e.family, "needs": list(e.needs.names()),
                           **settings.get(s, {})} for s, e in c.entries.items()},
        "verdict": v.as_dict() if v is not None else None,
        "statement": "\n".join(v.lines) if v is not None else "",
        "pareto": c.pareto,
        "oltcs": [{"name": o.name, "busbar": o.busbar, "tap_range": list(o.tap_range),
                   "buses_supplied": len(o.nodes)} for o in study.oltcs],
        "taps_per_oltc": _taps_per_oltc(c.table),
        "write_errors": st["write_errors"],
    })


def _taps_per_oltc(table: pd.DataFrame | None) -> dict[str, dict[str, dict[str, int]]]:
    """Tap operations per run, strategy and OLTC (a net with several substations; empty
    otherwise)."""
    out: dict[str, dict[str, dict[str, int]]] = {}
    if table is None or "tap_operations_per_oltc" not in table:
        return out
    for _, r in table.iterrows():
        if isinstance(r.tap_operations_per_oltc, Mapping):
            out.setdefault(str(r.run), {})[str(r.strategy)] = {
                str(k): int(v) for k, v in r.tap_operations_per_oltc.items()}
    return out


def finish(c: _Call) -> dict[str, Any]:
    """compare.json, report.html, the last progress.json; what compare() returns.

    Parameters
    ----------
    c : _Call
        The call, its outputs written.
    """
    json_path = c.out / "compare.json"
    write_json_atomic(json_path, _record(c))
    c.note("HTML report")
    html_path = c.ledger.guard("report.html", lambda: _html(c.out))
    write_json_atomic(json_path, _record(c))
    c.ledger.save()
    c.ledger.reraise()
    v = c.verdict
    if v is None:  # every run failed: nothing to compare
        raise RuntimeError(f"compare: no verdict ({c.ledger.state['write_errors'].get('verdict')})"
                           f"; see {json_path}")
    return {
        "rows": c.table.to_dict(orient="records"),
        "verdict": v.as_dict(),
        "statement": "\n".join(v.lines),
        "hint": "\n".join(calm_hint(c.table, (float(c.study.setup.v_min_pu),
                                               float(c.study.setup.v_max_pu)))).strip()
        if c.study.foreign else "",
        "pareto": (c.pareto or {}).get("rows", []),
        "status": c.ledger.status,
        "failures": c.ledger.state["failures"],
        "files": {"csv": c.out / "compare.csv", "md": c.out / "compare.md",
                  "figures": c.figures, "traces": c.out / "compare_traces.csv",
                  "json": json_path, "html": html_path},
        "wall_s": c.ledger.wall_s,
    }


def _html(out: Path) -> Path:
    from mvmpc.report.html import write_html_report

    return write_html_report(out)
