"""The paper's Figures 3-12 from a reproduction's runs (PNG files in the output folder).

:func:`write_figures` draws them after the runs; :class:`FigureWriter` draws them as the runs
finish (:data:`FIGURE_MODES`): in a forked child process per finished run while the next runs
compute (what :func:`mvmpc.studies.reproduce.reproduce` uses), in a background thread, or after
the runs; the files are the same whichever.

Drawn after the runs (:func:`write_figures`, :class:`FigureWriter` in mode ``"after"``), the
figures are split between this process and one forked child (:func:`_draw_split`,
:func:`mvmpc.report.fork_split.run_split`): on two cores that halves the stage's wall time
(matplotlib holds the GIL, so a thread would not), and the files are the same bytes whichever
process draws them (the child inherits this process's matplotlib state). Without ``os.fork``,
with fewer than :data:`~mvmpc.report.fork_split.SPLIT_MIN` figures, or when the child fails or
hangs, this process draws what the child did not.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from mvmpc.network.control_setup import ControlSetup
from mvmpc.report.figures import plot_oltc_comparison, plot_pf_refs, plot_voltages
from mvmpc.report.fork_split import Children, run_each, run_split
from mvmpc.scenarios.closed_loop import ClosedLoopResult

# paper figure numbers of Experiment 1: (voltages, power factors) per hour
FIGURES_EXP1 = {"7am": (3, 4), "1pm": (5, 6), "7pm": (7, 8), "1am": (9, 10)}
FIGURES_EXP2 = {1: 11, 2: 12}

_Results = Mapping[str, ClosedLoopResult]

#: Relative drawing time of a figure kind (measured: 0.17, 0.08, 0.25 s), to balance the split.
_COST = {"voltages": 2.0, "pf": 1.0, "oltc": 3.0}


@dataclass(frozen=True)
class _Figure:
    """One figure file: the runs it shows (``runs``) and how it is drawn from them."""

    runs: tuple[str, ...]
    kind: str  # "voltages", "pf" or "oltc"
    path: Path
    title: str
    feeder: int = 0

    def ready(self, results: _Results) -> bool:
        """Every run the figure shows has finished."""
        return all(r in results for r in self.runs)

    def draw(self, results: _Results, setup: ControlSetup) -> Path:
        """Write the PNG file; returns its path."""
        frames = [results[r].frame for r in self.runs]
        if self.kind == "voltages":
            return plot_voltages(frames[0], self.path, self.title, setup)
        if self.kind == "pf":
            return plot_pf_refs(frames[0], self.path, self.title, setup)
        return plot_oltc_comparison(frames[0], frames[1], self.path, self.feeder, self.title,
                                    setup, events=[(180.0, "loads N03, N18 off")])


def _figures(out: Path) -> list[_Figure]:
    """Every figure of a reproduction, in file order."""
    figs: list[_Figure] = []
    for controller in ("paper", "exact"):
        suffix = "" if controller == "paper" else "_exact"
        label = "paper's MPC" if controller == "paper" else "MPC with exact slack penalty"
        for hour, (fv, fp) in FIGURES_EXP1.items():
            run = (f"exp1_{hour}_{controller}",)
            figs.append(_Figure(run, "voltages",
                                out / f"fig{fv:02d}_exp1_{hour}_voltages{suffix}.png",
                                f"Experiment 1, {hour} ({label}, 7am model): voltages"))
            figs.append(_Figure(run, "pf", out / f"fig{fp:02d}_exp1_{hour}_pf{suffix}.png",
                                f"Experiment 1, {hour} ({label}): power-factor references"))
        pair = (f"exp2_no_oltc_{controller}", f"exp2_oltc_{controller}")
        for feeder, fig in FIGURES_EXP2.items():
            figs.append(_Figure(
                pair, "oltc", out / f"fig{fig:02d}_exp2_feeder{feeder}{suffix}.png",
                f"Experiment 2, feeder {feeder} ({label}): without / with OLTC control",
                feeder))
    return figs


def write_figures(out: Path, results: _Results, setup: ControlSetup) -> list[Path]:
    """Write every figure that the runs in ``results`` allow.

    Parameters
    ----------
    out : Path
        Output folder (exists).
    results : mapping of str to ClosedLoopResult
        The finished runs by name (:meth:`~mvmpc.studies.reproduce.ReproductionPlan.specs`).
    setup : ControlSetup
        Controlled nodes and DGs of the figures.

    Returns
    -------
    list of Path
        The files written, in file order.
    """
    figs = [f for f in _figures(out) if f.ready(results)]
    return _draw_split([(f, results) for f in figs], setup)


def _tasks(jobs: Sequence[tuple[_Figure, _Results]], setup: ControlSetup) -> list:
    return [lambda f=f, r=r: f.draw(r, setup) for f, r in jobs]


def _draw_split(jobs: Sequence[tuple[_Figure, _Results]], setup: ControlSetup) -> list[Path]:
    """Draw every job, about half of them in a forked child process
    (:func:`mvmpc.report.fork_split.run_split`); the paths in job order. Every figure is
    attempted; the first error is raised at the end."""
    errors = run_split(_tasks(jobs, setup), [_COST.get(f.kind, 1.0) for f, _ in jobs])
    error = next((e for e in errors if e is not None), None)
    if error is not None:
        raise error
    return [f.path for f, _ in jobs]


FIGURE_MODES = ("after", "thread", "child")
"""When :class:`FigureWriter` draws: after the runs (split with one forked child), in one
background thread as the runs finish, or in a forked child process per finished run."""


class FigureWriter:
    """The figures of :func:`write_figures`, queued as the runs finish and drawn according to
    ``mode``:

    * ``"after"``: by :meth:`finish`, after the runs, about half of them in a forked child
      (:func:`_draw_split`);
    * ``"thread"``: in one background thread as soon as the runs a figure shows have finished.
      A thread pays only while this process is idle: with the runs on worker processes
      (``reproduce(..., workers=2)``) the main thread waits for them and the figures are drawn in
      the meantime. With the runs in this process it gains nothing — matplotlib holds the GIL
      while it draws and so does most of the closed loop's Python step (docs/benchmarks.md);
    * ``"child"``: as soon as a run's figures are ready, a forked child process draws them and
      exits while this process goes on with the next run: on two cores the drawing moves off the
      runs' core (the child inherits the finished runs' frames; nothing is sent back but its
      exit status). The first run's figures are drawn here, at once, so that the children
      inherit matplotlib's warm caches (a process's first figure costs about 0.2 s more); of the
      last figures, which nothing is left to overlap, this process draws half in
      :meth:`finish`. :meth:`finish` waits for the children and draws again, in this
      process, the figures of a child that failed or hung (so that the error is this process's
      to raise).
      Without ``os.fork`` this is ``"after"``.

    Every matplotlib call of the writer goes through the object API (:mod:`mvmpc.report.figures`:
    a ``Figure`` with its own Agg canvas, no pyplot state); the files are those
    :func:`write_figures` writes for the same runs, whichever process or thread draws them.

    Parameters
    ----------
    out : Path
        Output folder (exists).
    setup : ControlSetup
        Controlled nodes and DGs of the figures.
    mode : str
        One of :data:`FIGURE_MODES`.
    """

    def __init__(self, out: Path, setup: ControlSetup, *, mode: str = "child") -> None:
        if mode not in FIGURE_MODES:
            raise ValueError(f"figure mode must be one of {', '.join(FIGURE_MODES)}, got {mode!r}")
        if mode == "child" and not hasattr(os, "fork"):
            mode = "after"
        self.mode = mode
        self._setup = setup
        self._pending = _figures(Path(out))
        self._results: dict[str, ClosedLoopResult] = {}
        self._pool = (ThreadPoolExecutor(max_workers=1, thread_name_prefix="mvmpc-figures")
                      if mode == "thread" else None)
        self._futures: list[Future[Path]] = []
        self._ready: list[tuple[_Figure, dict[str, ClosedLoopResult]]] = []
        self._children = Children()  # "child": payload = the batch of (figure, results)
        self._warm = False  # "child": this process has drawn a figure (its caches are warm)
        self._early: list[tuple[list[tuple[_Figure, dict[str, ClosedLoopResult]]],
                                list[BaseException | None]]] = []

    def add(self, name: str, result: ClosedLoopResult) -> None:
        """A run has finished: queue the figures that now have all their runs."""
        self._results[name] = result
        snapshot = dict(self._results)
        ready = [f for f in self._pending if f.ready(snapshot)]
        self._pending = [f for f in self._pending if not f.ready(snapshot)]
        jobs = [(f, snapshot) for f in ready]
        if self.mode == "thread" and self._pool is not None:
            self._futures += [self._pool.submit(f.draw, r, self._setup) for f, r in jobs]
        elif self.mode == "child" and jobs and not self._warm:
            # the first figures are drawn here: matplotlib's first figure of a process costs
            # about 0.2 s more (text and font caches), which every child would pay again
            self._warm = True
            self._early.append((jobs, run_each(_tasks(jobs, self._setup))))
        elif self.mode == "child" and jobs:
            # the last figures: half of them are this process's, drawn by finish() while the
            # child draws the others (nothing else is left to overlap with)
            mine = jobs[: len(jobs) // 2] if not self._pending else []
            theirs = jobs[len(mine):]
            self._children.start(_tasks(theirs, self._setup), theirs)
            self._ready += mine
        else:
            self._ready += jobs

    def finish(self) -> list[Path]:
        """Draw (or wait for) every queued figure and stop the thread.

        Returns
        -------
        list of Path
            The files written, in the order the figures were queued.

        Raises
        ------
        Exception
            The first figure's error, once every other figure is drawn.
        """
        try:
            if self.mode == "after":  # split with a child process
                ready, self._ready = self._ready, []
                return _draw_split(ready, self._setup)
            if self.mode == "child":
                return self._finish_children()
            paths: list[Path] = []
            error: Exception | None = None
            for fut in self._futures:
                try:
                    paths.append(fut.result())
                except Exception as exc:  # keep drawing the others
                    error = error or exc
            if error is not None:
                raise error
            return paths
        finally:
            self.close()

    def _finish_children(self) -> list[Path]:
        """Draw this process's share of the last figures, wait for each child, and draw here
        what a failed one should have drawn."""
        ready, self._ready = self._ready, []
        early, self._early = self._early, []
        errors = [e for _, errs in early for e in errs] + run_each(_tasks(ready, self._setup))
        paths = [f.path for jobs, _ in early for f, _ in jobs] + [f.path for f, _ in ready]
        error = next((e for e in errors if e is not None), None)
        for jobs, ok in self._children.collect():
            if not ok:
                errors = run_each(_tasks(jobs, self._setup))
                error = error or next((e for e in errors if e is not None), None)
            paths += [f.path for f, _ in jobs]
        if error is not None:
            raise error
        return paths

    def close(self) -> None:
        """Stop the thread without drawing what is still queued (the figure being drawn is
        finished), or end the children that are still drawing. Idempotent; :meth:`finish`
        calls it."""
        self._ready = []
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._children.close()
