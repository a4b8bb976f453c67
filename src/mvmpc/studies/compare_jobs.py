"""The run × strategy jobs of a comparison (:func:`mvmpc.studies.compare.compare`).

:func:`run_compare_jobs` runs every job, in this process or on ``workers`` local processes
(:mod:`mvmpc.studies.parallel`), and collects what they produce in :class:`JobResults` as they
finish (time series and KPI rows written at once, progress in the
:class:`~mvmpc.studies.ledger.RunLedger`). One job (:func:`_run_job`) builds its strategy's
controller from the shared inputs and runs it in closed loop on the run's plant; it is at module
level so that it runs in a worker process too, and depends on its inputs only, so the results
are those of the serial run whatever the number of workers.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from mvmpc.control.local_laws import dg_terminals
from mvmpc.network.control_setup import ControlSetup
from mvmpc.scenarios.closed_loop import ClosedLoopSpec, run_controller
from mvmpc.studies.compare_kpis import CommandLog, kpi_row
from mvmpc.studies.compare_study import CompareStudy
from mvmpc.studies.compare_writers import CSV_COLUMNS, controller_settings, kpi_table
from mvmpc.studies.ledger import RunLedger, write_csv_atomic
from mvmpc.studies.parallel import Outcome, check_picklable, run_jobs
from mvmpc.studies.strategies import (
    STUDY_PLANT,
    CompareRun,
    OLTCInfo,
    StrategyEntry,
    StudyInputs,
    build_context,
    with_other_dgs,
)

__all__ = ["JobResults", "run_compare_jobs"]


@dataclass(frozen=True)
class _Shared:
    """What every job needs: sent once to each worker process."""

    entries: Mapping[str, StrategyEntry]
    setup: ControlSetup
    nets: Mapping[str, Any]
    local_dgs: tuple[str, ...]
    inputs: StudyInputs
    oltc: OLTCInfo | tuple[OLTCInfo, ...]
    foreign: bool
    recorded: tuple[str, ...] | None
    assessed: list[str]
    other_dgs: str = "unity"


def _run_job(job: tuple[CompareRun, str], shared: _Shared) -> dict[str, Any]:
    """One strategy on one run: ``row`` (KPIs), ``frame`` (time series), ``settings``."""
    run, name = job
    entry = shared.entries[name]
    run_net = shared.nets[run.hour]
    _, ratings = dg_terminals(run_net)
    ctx = build_context(entry, run=run, setup=shared.setup, net=run_net,
                        local_dgs=shared.local_dgs, inputs=shared.inputs, oltc=shared.oltc)
    log = CommandLog(with_other_dgs(entry.factory(ctx), ctx, shared.other_dgs))
    # the shared net (the plant works on its own copy): a worker does not build the
    # benchmark's nets again
    spec = ClosedLoopSpec(name=f"{run.name}_{name}", hour=run.hour, duration_s=run.duration_s,
                          events=run.events, net=run_net, buses=shared.recorded,
                          plant=STUDY_PLANT)
    # the references travel with the result, for the record (MPC variants only, as before)
    with_refs = entry.needs.references or entry.needs.q_references or entry.needs.all_hours
    res = run_controller(spec, log, shared.setup, references=ctx.references if with_refs else None)
    row = kpi_row(name, run, res, log, shared.setup, ratings,
                  buses=shared.assessed if shared.foreign else None)
    return {"row": row, "frame": res.frame, "settings": controller_settings(log.inner)}


@dataclass
class JobResults:
    """What the jobs produced, collected in this process as they finish: each job's time series
    (``timeseries/<run>/<strategy>.csv``) and the KPI rows so far (``compare_partial.csv``) are
    written at once, its progress recorded in the ledger.

    Attributes
    ----------
    out : Path
        The comparison's folder.
    ledger : RunLedger
        Progress, failures and interrupts (``progress.json``).
    entries : mapping of str to StrategyEntry
        The strategies that run.
    order : dict of str to int
        Position of each ``run/strategy`` label in the job list (the rows' order).
    note : callable
        Progress callback, called with a short label.
    parallel : bool
        The jobs run on worker processes (their labels are noted as they end).
    rows : list of dict
        The KPI rows of the finished jobs, in job order.
    frames : dict
        Run name -> strategy -> time series.
    settings : dict
        Strategy -> its controller's settings (from its first finished job).
    run_done : callable, optional
        Called with a run's name, the KPI rows so far and the run's time series by strategy
        once every strategy of that run has ended (succeeded or failed): what depends on that
        run alone can be written then (:class:`~mvmpc.studies.compare_outputs.EarlyFigures`).
    ended : dict of str to int
        Run name -> its jobs that have ended.
    """

    out: Path
    ledger: RunLedger
    entries: Mapping[str, StrategyEntry]
    order: dict[str, int]
    note: Callable[[str], None]
    parallel: bool
    rows: list[dict[str, Any]] = field(default_factory=list)
    frames: dict[str, dict[str, pd.DataFrame]] = field(default_factory=dict)
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    run_done: Callable[[str, list[dict[str, Any]], dict[str, pd.DataFrame]], None] | None = None
    ended: dict[str, int] = field(default_factory=dict)

    def start(self, job: tuple[CompareRun, str]) -> None:
        """A job is starting.

        Parameters
        ----------
        job : (CompareRun, str)
            The run and the strategy.
        """
        self.ledger.start(f"{job[0].name}/{job[1]}")
        self.note(f"{job[0].name} {job[1]}")

    def done(self, job: tuple[CompareRun, str], outcome: Outcome) -> None:
        """A job ended: record its failure, or write and collect its results.

        Parameters
        ----------
        job : (CompareRun, str)
            The run and the strategy.
        outcome : Outcome
            What :func:`_run_job` returned or raised.
        """
        run, name = job
        label = f"{run.name}/{name}"
        if self.parallel:
            self.note(f"{run.name} {name}")
        try:
            self._record(run, name, label, outcome)
        finally:
            self.ended[run.name] = self.ended.get(run.name, 0) + 1
        if self.run_done is not None and self.ended[run.name] == len(self.entries):
            self.run_done(run.name, list(self.rows), dict(self.frames.get(run.name, {})))

    def _record(self, run: CompareRun, name: str, label: str, outcome: Outcome) -> None:
        if not outcome.ok:
            self.ledger.fail(label, record=outcome.record())
            return
        with self.ledger.job(label):
            res = outcome.value
            ts_dir = self.out / "timeseries" / run.name
            ts_dir.mkdir(parents=True, exist_ok=True)
            write_csv_atomic(res["frame"], ts_dir / f"{name}.csv")
            self.rows.append(res["row"])
            self.rows.sort(key=lambda r: self.order[f"{r['run']}/{r['strategy']}"])
            self.frames.setdefault(run.name, {})[name] = res["frame"]
            self.settings.setdefault(name, res["settings"])
            write_csv_atomic(kpi_table(self.rows)[list(CSV_COLUMNS)],
                             self.out / "compare_partial.csv")

    def interrupted(self, jobs: Sequence[tuple[CompareRun, str]]) -> None:
        """Ctrl-C while ``jobs`` ran: they are the ledger's current stage.

        Parameters
        ----------
        jobs : sequence of (CompareRun, str)
            The jobs that were running.
        """
        self.ledger.current = ", ".join(f"{r.name}/{n}" for r, n in jobs) or None


def run_compare_jobs(study: CompareStudy, entries: Mapping[str, StrategyEntry],
                     inputs: StudyInputs, ledger: RunLedger, *, out: Path,
                     local_dgs: tuple[str, ...], other_dgs: str, workers: int,
                     note: Callable[[str], None],
                     run_done: Callable[[str, list[dict[str, Any]], dict[str, pd.DataFrame]],
                                        None] | None = None) -> JobResults:
    """Every run × strategy job, serially or on the workers.

    Parameters
    ----------
    study : CompareStudy
        The runs, the nets and what is assessed and recorded.
    entries : mapping of str to StrategyEntry
        The strategies to run, in table order.
    inputs : StudyInputs
        The models and references the strategies need.
    ledger : RunLedger
        The comparison's progress; saved before and closed after the jobs.
    out : Path
        The comparison's folder.
    local_dgs : tuple of str
        The DGs the local laws drive.
    other_dgs : str
        What the DGs outside the manipulated ones do
        (:func:`~mvmpc.studies.strategies.with_other_dgs`).
    workers : int
        Local processes (1: in this process, one job after the other).
    note : callable
        Progress callback, called with a short label.
    run_done : callable, optional
        :attr:`JobResults.run_done`.

    Returns
    -------
    JobResults
        What the finished jobs produced (all of them, or those before a Ctrl-C, which the
        ledger records and swallows).
    """
    jobs = [(run, name) for run in study.runs for name in entries]
    nets = {h: study.net_at(h) for h in dict.fromkeys(r.hour for r in study.runs)}
    shared = _Shared(entries=entries, setup=study.setup, nets=nets, local_dgs=local_dgs,
                     inputs=inputs, oltc=study.oltc_arg(), foreign=study.foreign,
                     recorded=study.recorded, assessed=study.assessed, other_dgs=other_dgs)
    if workers > 1:
        check_picklable(shared, "compare(workers > 1): the strategies' factories and inputs")
    order = {f"{r.name}/{n}": i for i, (r, n) in enumerate(jobs)}
    res = JobResults(out, ledger, entries, order, note, workers > 1, run_done=run_done)
    ledger.save()
    with ledger.interruptible():
        run_jobs(_run_job, jobs, shared, workers=workers, on_start=res.start,
                 on_done=res.done, on_interrupt=res.interrupted)
        ledger.close()
    return res
