"""The run ledger every study keeps: progress, failures, interrupts, provenance, atomic writes.

A study (``reproduce``, ``compare``, ``day``, ``sweep``) runs many independent jobs and must lose
nothing when one of them crashes or the user presses Ctrl-C. :class:`RunLedger` is the one place
that keeps its progress file:

* ``status``: ``running``, then ``complete``, ``failed`` (a job raised), ``interrupted``
  (KeyboardInterrupt) — or a study's own final word (the sweep's ``complete_with_failures``);
* ``finished``, ``pending``, ``failed``: job labels; ``failures``: per job ``error_type``,
  ``error`` and ``traceback``, and ``interrupt`` (``run``: the job in flight, ``stage``);
  ``interrupted_run``; ``write_errors``: writers (figures, reports) that failed;
* ``started_utc``, ``updated_utc``, ``wall_s`` and the ``provenance``
  (:func:`mvmpc.scenarios.provenance.provenance`);

rewritten atomically (:func:`~mvmpc.scenarios.provenance.write_json_atomic`: a reader never sees
half a file) after every job. A study that writes a different document (the sweep's counts and
scheduler) passes ``render``; one that keeps a second file up to date (the day's
``summary.json``) passes ``also``.

The usual pattern::

    ledger = RunLedger(out / "progress.json", jobs=labels, provenance=prov)
    with ledger.interruptible():          # Ctrl-C: recorded, the figures are still written
        for label in labels:
            with ledger.job(label):       # an exception: recorded, the next job runs
                ...
        ledger.close()                    # complete or failed
    ...write figures and reports with ledger.guard(...)...
    ledger.save()
    ledger.reraise()                      # re-raise the KeyboardInterrupt, if there was one

The atomic writers (:func:`~mvmpc.atomic_files.write_atomic`, re-exported here,
:func:`write_csv_atomic`, :func:`write_parquet_atomic`) write through a temporary file in the
target's folder and ``os.replace`` (:mod:`mvmpc.atomic_files`).
"""

from __future__ import annotations

import os
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mvmpc.atomic_files import write_atomic
from mvmpc.csv_files import write_csv
from mvmpc.scenarios.provenance import write_json_atomic

__all__ = ["RunLedger", "now_utc", "write_atomic", "write_csv_atomic", "write_parquet_atomic"]

#: Traceback depth kept per failure.
TRACEBACK_LIMIT = 20


def now_utc() -> str:
    """The current UTC time, ISO 8601 to the second."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def write_csv_atomic(frame: Any, path: str | os.PathLike, *,
                     float_format: str = "%.10g") -> Path:
    """``frame.to_csv`` (no index) atomically (:func:`mvmpc.csv_files.write_csv`: its bytes).

    Parameters
    ----------
    frame : pandas.DataFrame
        The table (written without its index).
    path : str or path-like
        The file (replaced atomically).
    float_format : str, default ``"%.10g"``
        Format of the floats.
    """
    return write_atomic(path, lambda p: write_csv(frame, p, float_format=float_format))


def write_parquet_atomic(frame: Any, path: str | os.PathLike) -> Path:
    """``frame.to_parquet`` (no index) atomically.

    Parameters
    ----------
    frame : pandas.DataFrame
        The table (written without its index).
    path : str or path-like
        The file (replaced atomically).
    """
    return write_atomic(path, lambda p: frame.to_parquet(p, index=False))


def failure_record(exc: BaseException, tb: str | None = None) -> dict[str, str]:
    """``error_type``, ``error`` and ``traceback`` of an exception (``tb``: a traceback text
    from elsewhere, e.g. a worker process)."""
    return {"error_type": type(exc).__name__, "error": str(exc),
            "traceback": tb if tb is not None else "".join(
                traceback.format_exception(exc, limit=TRACEBACK_LIMIT))}


class RunLedger:
    """The progress file of one study run (module docstring).

    Parameters
    ----------
    path : path
        The progress file (``progress.json``, ``summary.json``, ``day.json``, ``sweep.json``).
    jobs : sequence of str
        Job labels, all pending at the start.
    provenance : dict, optional
        Stored under ``provenance``.
    fields : mapping, optional
        More keys of the document (a study's own: ``runs``, ``identification``, ...); they
        live in :attr:`state` and may be updated there.
    render : callable, optional
        ``f(ledger) -> dict``: the document to write instead of :attr:`state`.
    also : sequence of (path, callable)
        More files rewritten on every :meth:`save`, each ``f(ledger) -> dict``.
    t0, started_utc : optional
        When the study started (``time.perf_counter()`` and :func:`now_utc`), if before the
        ledger was opened (its set-up counts in ``wall_s``).
    """

    def __init__(self, path: str | os.PathLike, *, jobs: Sequence[str] = (),
                 provenance: Mapping[str, Any] | None = None,
                 fields: Mapping[str, Any] | None = None,
                 render: Callable[[RunLedger], Mapping[str, Any]] | None = None,
                 also: Sequence[tuple[str | os.PathLike, Callable[[RunLedger], Any]]] = (),
                 t0: float | None = None, started_utc: str | None = None) -> None:
        self.path = Path(path)
        self.w0 = time.perf_counter() if t0 is None else float(t0)
        self.started_utc = started_utc or now_utc()
        self.state: dict[str, Any] = {
            "status": "running", "started_utc": self.started_utc,
            "updated_utc": self.started_utc, "finished": [], "pending": list(jobs),
            "failed": [], "failures": {}, "interrupted_run": None, "write_errors": {},
            "provenance": provenance,
            "wall_s": 0.0,
        }
        self.state.update(fields or {})
        self.render = render
        self.also = list(also)
        self.current: str | None = None
        self.interrupt: KeyboardInterrupt | None = None
        self._last_save = -float("inf")

    # ---------------------------------------------------------------- the document
    @property
    def status(self) -> str:
        """``running``, ``complete``, ``failed``, ``interrupted``, or a study's own."""
        return str(self.state["status"])

    @status.setter
    def status(self, value: str) -> None:
        self.state["status"] = value

    @property
    def wall_s(self) -> float:
        """Wall time since the ledger was opened (s)."""
        return time.perf_counter() - self.w0

    def save(self, *, throttle_s: float = 0.0) -> None:
        """Rewrite the progress file(s) atomically; with ``throttle_s`` only if the last save
        is older than that (s).

        Parameters
        ----------
        throttle_s : float, default 0.0
            Skip the save if the last one is younger than this (s).
        """
        t = time.perf_counter()
        if throttle_s > 0 and t - self._last_save < throttle_s:
            return
        self._last_save = t
        self.state["updated_utc"] = now_utc()
        self.state["wall_s"] = self.wall_s
        write_json_atomic(self.path, self.render(self) if self.render else self.state)
        for path, doc in self.also:
            write_json_atomic(path, doc(self))

    # ---------------------------------------------------------------- jobs
    def start(self, label: str) -> None:
        """``label`` is the job in flight (named by an interrupt).

        Parameters
        ----------
        label : str
            The job's label.
        """
        self.current = label

    def done(self, label: str) -> None:
        """``label`` finished: moved from pending to finished, saved.

        Parameters
        ----------
        label : str
            The job's label.
        """
        self._unpend(label)
        self.state["finished"].append(label)
        self.current = None
        self.save()

    def fail(self, label: str, exc: BaseException | None = None, *,
             record: Mapping[str, Any] | None = None) -> None:
        """``label`` raised: moved from pending to failed with the error (``exc``, or a
        ready ``record`` with ``error_type``, ``error``, ``traceback``), saved.

        Parameters
        ----------
        label : str
            The job's label.
        exc : BaseException, optional
            The exception raised.
        record : mapping, optional
            A ready record (``error_type``, ``error``, ``traceback``) instead of ``exc``.
        """
        self._unpend(label)
        if label not in self.state["failed"]:
            self.state["failed"].append(label)
        self.state["failures"][label] = dict(record) if record is not None else (
            failure_record(exc) if exc is not None else {"error_type": "", "error": ""})
        self.current = None
        self.save()

    def _unpend(self, label: str) -> None:
        if label in self.state["pending"]:
            self.state["pending"].remove(label)

    @contextmanager
    def job(self, label: str) -> Iterator[None]:
        """Run one job: an Exception is recorded (:meth:`fail`) and swallowed, success is
        recorded (:meth:`done`); a KeyboardInterrupt passes through with ``label`` in flight.

        Parameters
        ----------
        label : str
            The job's label.
        """
        self.start(label)
        try:
            yield
        except Exception as exc:  # one job's crash is recorded, the next one runs
            self.fail(label, exc)
        else:
            self.done(label)

    def close(self, *, failed: bool | None = None) -> None:
        """After the last job: ``complete``, or ``failed`` when a job failed (or ``failed``).

        Parameters
        ----------
        failed : bool, optional
            Force the status; default ``failed`` when a job failed.
        """
        bad = bool(self.state["failed"]) if failed is None else failed
        self.status = "failed" if bad else "complete"

    # ---------------------------------------------------------------- interrupts
    def interrupted(self, exc: KeyboardInterrupt, stage: str | None = None) -> None:
        """Record a KeyboardInterrupt (the job in flight, or the ``stage``) and save; the first
        one is kept for :meth:`reraise`.

        Parameters
        ----------
        exc : KeyboardInterrupt
            The interrupt.
        stage : str, optional
            The stage interrupted, when no job is in flight.
        """
        self.status = "interrupted"
        rec: dict[str, Any] = {"error_type": "KeyboardInterrupt", "run": self.current,
                               "error": str(exc) or "interrupted by the user (KeyboardInterrupt)"}
        if stage is not None:
            rec["stage"] = stage
        if self.current is not None:
            self.state["interrupted_run"] = self.current
        self.state["failures"]["interrupt"] = rec
        self.interrupt = self.interrupt or exc
        self.save()

    @contextmanager
    def interruptible(self, stage: str | None = None) -> Iterator[RunLedger]:
        """A block after which the study goes on writing what it has, even on Ctrl-C: the
        interrupt is recorded (:meth:`interrupted`) and swallowed; :meth:`reraise` raises it.

        Parameters
        ----------
        stage : str, optional
            The stage's name, recorded on an interrupt.
        """
        try:
            yield self
        except KeyboardInterrupt as exc:
            self.interrupted(exc, stage)

    def reraise(self) -> None:
        """Raise the recorded KeyboardInterrupt, if any."""
        if self.interrupt is not None:
            raise self.interrupt

    # ---------------------------------------------------------------- writers
    def guard(self, what: str, fn: Callable[[], Any], default: Any = None) -> Any:
        """``fn()``; an Exception is recorded in ``write_errors[what]`` and ``default`` returned
        (a broken figure or report must not lose the results).

        Parameters
        ----------
        what : str
            Key of ``write_errors`` on failure.
        fn : callable
            Called without arguments.
        default : object, optional
            Returned when ``fn`` raises.
        """
        try:
            return fn()
        except Exception as exc:
            self.state["write_errors"][what] = f"{type(exc).__name__}: {exc}"
            return default
