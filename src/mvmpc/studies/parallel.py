"""Independent jobs of a study on the local cores (``--workers N``), or one after the other.

:func:`run_jobs` runs ``fn(job, shared)`` for every job: in this process when ``workers`` is 1
(the default of the functions ``compare`` and ``reproduce``; the commands' default
``--workers auto`` takes one worker per idle core, :func:`auto_workers`), else on a
:class:`concurrent.futures.ProcessPoolExecutor` of ``workers`` processes. ``shared`` (models, OPF
references, nets: everything the jobs have in common) is pickled once per worker process, not
once per job, by the pool's initializer. Results are handed to ``on_done`` in this process as
they arrive, each wrapped in an :class:`Outcome` (an exception in a job is its outcome, not the
end of the study).

Why a process pool and not Dask (which ``sweep`` uses): a comparison or a reproduction is a fixed,
small set of jobs of seconds each on one machine; the standard library's pool starts faster (no
scheduler, no nanny processes), needs no cluster configuration, and a worker that dies shows up
as an error of its job (``BrokenProcessPool``) rather than a hang. Each job is computed from its
own inputs only (its own plant, its own controller), so the results do not depend on the number
of workers; only wall-clock columns differ.

Workers are started with the ``forkserver`` method, the server preloading mvmpc's closed loop, so
a worker starts in a fraction of a second without inheriting this process's threads (a progress
bar's monitor, say), with one BLAS/OpenMP thread each (the workers are the parallelism; unless
``OPENBLAS_NUM_THREADS`` and the like are set); they ignore SIGINT: on Ctrl-C this process
cancels what has not started, terminates the workers and re-raises.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import (
    FIRST_COMPLETED,
    Future,
    InvalidStateError,
    ProcessPoolExecutor,
    wait,
)
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.reduction import ForkingPickler
from types import MappingProxyType
from typing import Any, TypeVar

__all__ = [
    "AUTO_MAX_WORKERS",
    "LoadWindow",
    "Outcome",
    "auto_workers",
    "beside",
    "busy_cores",
    "check_picklable",
    "check_workers",
    "forkserver_method",
    "idle_cores",
    "machine_cpu_s",
    "main_module_hint",
    "prestart",
    "record_bytes",
    "run_jobs",
]

J = TypeVar("J")
S = TypeVar("S")

#: Modules the fork server imports once, so that each worker starts with them loaded.
PRELOAD = ["mvmpc.studies.compare", "mvmpc.studies.reproduce", "mvmpc.studies.sweep_task"]

_TRACEBACK_LIMIT = 20


@dataclass(frozen=True)
class Outcome:
    """The result of one job: its ``value``, or the exception it raised (``error_type``,
    ``error``, ``traceback``).

    Attributes
    ----------
    value : object
        The job's return value (None after a failure).
    error_type, error, traceback : str
        The exception's type name, message and traceback; empty on success.
    """

    value: Any = None
    error_type: str = ""
    error: str = ""
    traceback: str = ""

    @property
    def ok(self) -> bool:
        """The job returned."""
        return not self.error_type

    def record(self) -> dict[str, str]:
        """``error_type``, ``error``, ``traceback``, as a study's ledger keeps them."""
        return {"error_type": self.error_type, "error": self.error, "traceback": self.traceback}


def check_workers(workers: Any) -> int:
    """``workers`` as an int >= 1; ValueError otherwise.

    Parameters
    ----------
    workers : object
        The number of worker processes asked for.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    return workers


def machine_cpu_s() -> float | None:
    """CPU time (s) the whole machine has spent so far (every process, user + nice + system +
    interrupts, Linux ``/proc/stat``); None where that file is not readable.

    A difference of two readings around a study is the CPU time of all its processes (worker
    processes and the fork server included, which no ``rusage`` of this process counts) plus
    that of anything else running meanwhile; over a wall-clock interval, the number of cores
    kept busy.
    """
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
        ticks = os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, AttributeError):
        return None
    if not fields or fields[0] != "cpu" or len(fields) < 8:
        return None
    user, nice, system, _idle, _iowait, irq, softirq = (int(x) for x in fields[1:8])
    return (user + nice + system + irq + softirq) / ticks


@dataclass(frozen=True)
class LoadWindow:
    """The start of a window over which :func:`busy_cores` samples the machine's load: the
    machine's CPU time, this process's own and the wall clock, read together
    (:meth:`start`).

    A command opens one before its own start-up work and resolves ``--workers auto`` after it
    (``compare --net``: after its imports and the reading of the net): the work done meanwhile
    is the sample, and nothing waits for one.

    Attributes
    ----------
    machine_cpu_s : float or None
        :func:`machine_cpu_s` at the start (None where it is not readable).
    own_cpu_s : float
        This process's CPU time (s, every thread: :func:`time.process_time`) at the start.
    t_s : float
        :func:`time.perf_counter` at the start (s).
    """

    machine_cpu_s: float | None
    own_cpu_s: float
    t_s: float

    @classmethod
    def start(cls) -> LoadWindow:
        """A window starting now."""
        return cls(machine_cpu_s(), time.process_time(), time.perf_counter())


def busy_cores(window_s: float = 0.1, since: LoadWindow | None = None) -> float | None:
    """How many cores other work keeps busy now: the machine's CPU time over at least
    ``window_s`` seconds of wall-clock time less this process's own
    (:func:`machine_cpu_s`, :func:`time.process_time`), at most the machine's cores; None where
    the machine's CPU time is not readable.

    Parameters
    ----------
    window_s : float
        The shortest window (s): one opened ``since`` earlier than that is waited out (this
        process sleeping meanwhile); the clock tick of ``/proc/stat`` (10 ms) makes 0.1 s good to
        a tenth of a core.
    since : LoadWindow, optional
        Where the window starts (default: now). The processes this one started meanwhile count
        as other work.
    """
    w = since if since is not None else LoadWindow.start()
    if w.machine_cpu_s is None:
        return None
    rest = window_s - (time.perf_counter() - w.t_s)
    if rest > 0:
        time.sleep(rest)
    c1, own1, t1 = machine_cpu_s(), time.process_time(), time.perf_counter()
    if c1 is None or t1 <= w.t_s:
        return None
    other = (c1 - w.machine_cpu_s) - (own1 - w.own_cpu_s)
    # the clock tick's rounding can give a little more than every core, or less than none
    return min(max(0.0, other / (t1 - w.t_s)), float(os.cpu_count() or 1))


def idle_cores(cores: int | None = None, busy: float | None = None,
               machine_cores: int | None = None, since: LoadWindow | None = None) -> int:
    """The cores this process may use that nothing else is busy on, at least 1: the cores it
    may run on (its CPU affinity) less its share of those other work keeps busy, rounded.

    Parameters
    ----------
    cores : int, optional
        The usable cores (default: ``os.sched_getaffinity``, else ``os.cpu_count``).
    busy : float, optional
        The machine's cores busy with other work (default: :func:`busy_cores`, else the
        one-minute load average where the platform has no ``/proc/stat``, else 0).
    machine_cores : int, optional
        The machine's cores (default ``os.cpu_count``). A process allowed fewer of them (a
        container's CPU set) counts ``busy`` in proportion: the load is taken as spread evenly.
    since : LoadWindow, optional
        The start of :func:`busy_cores`' window, when ``busy`` is not given (default: now).
    """
    if cores is None:
        try:
            cores = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            cores = os.cpu_count() or 1
    if busy is None:
        busy = busy_cores(since=since)
    if busy is None:
        try:
            busy = os.getloadavg()[0]
        except (AttributeError, OSError):
            busy = 0.0
    if not math.isfinite(busy) or busy < 0:
        busy = 0.0
    machine = max(int(machine_cores or os.cpu_count() or cores), int(cores))
    return max(1, int(cores) - round(busy * int(cores) / machine))


#: The most workers ``--workers auto`` starts: each holds its own imports and the study's
#: inputs (300 MB resident after the imports alone), so a many-core machine is not filled
#: with them unasked; ``--workers N`` takes more.
AUTO_MAX_WORKERS = 8


def auto_workers(n_jobs: int | None = None, cores: int | None = None,
                 busy: float | None = None, machine_cores: int | None = None,
                 since: LoadWindow | None = None) -> int:
    """The number of worker processes ``--workers auto`` uses for ``n_jobs`` independent jobs:
    one per idle core (:func:`idle_cores`), no more than there are jobs nor
    :data:`AUTO_MAX_WORKERS`; 1 (serial, no worker started) when fewer than two cores are idle
    or there is one job.

    Why the machine's present load decides: on this 2-core machine two workers ran a
    reproduction's runs 1.5× as fast as one process and a comparison's jobs 1.6× when nothing
    else ran, but 0.8–1.1× as fast while other jobs kept the cores busy (``mvmpc bench
    parallel``, docs/benchmarks.md): the workers' start-up is then a loss. The load is sampled
    (``/proc/stat`` over at least 0.1 s, :func:`busy_cores`) rather than read from the load
    average, which still counts a job that ended a minute ago; a study of one job is serial
    without a sample. The results do not depend on the number of workers.

    Parameters
    ----------
    n_jobs : int, optional
        The study's independent jobs (runs, or run × strategy pairs); None: no fewer than the
        workers it could start (a full reproduction or comparison).
    cores, busy, machine_cores, since : optional
        As :func:`idle_cores` (given, for a test; default: this machine's, sampled from now).
    """
    if n_jobs is not None and int(n_jobs) < 2:
        return 1
    free = idle_cores(cores, busy, machine_cores, since)
    n = min(free, AUTO_MAX_WORKERS, AUTO_MAX_WORKERS if n_jobs is None else int(n_jobs))
    return n if n >= 2 else 1


def _mappingproxy(d: Mapping[str, Any]) -> MappingProxyType:
    return MappingProxyType(dict(d))


def _reduce_mappingproxy(m: MappingProxyType) -> tuple[Any, tuple[dict]]:
    return _mappingproxy, (dict(m),)


def _register_reducers() -> None:
    """Teach multiprocessing's pickler read-only mappings (``MappingProxyType``, which plain
    pickle refuses): mvmpc's frozen records (identified models, OPF results, curves) keep their
    mappings read-only that way. Only multiprocessing's own pickler is extended; idempotent."""
    ForkingPickler.register(MappingProxyType, _reduce_mappingproxy)


def record_bytes(obj: Any) -> bytes:
    """``obj`` pickled as a worker process receives it: read-only mappings included
    (:func:`_register_reducers`); :func:`pickle.loads` reads it back.

    Parameters
    ----------
    obj : object
        A picklable object (mvmpc's frozen records among them).
    """
    _register_reducers()
    return bytes(ForkingPickler.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


def check_picklable(obj: Any, what: str) -> None:
    """ValueError naming ``what`` when ``obj`` cannot be sent to a worker process.

    Parameters
    ----------
    obj : object
        The object to send.
    what : str
        How the message names it.
    """
    _register_reducers()
    try:
        ForkingPickler.dumps(obj)
    except Exception as exc:
        raise ValueError(f"{what} must be picklable to run in worker processes "
                         f"({type(exc).__name__}: {exc}); use module-level functions or "
                         "workers=1") from None


def _call(fn: Callable[[J, S], Any], job: J, shared: S) -> Outcome:
    try:
        return Outcome(value=fn(job, shared))
    except Exception as exc:  # the job's failure is its outcome; the study goes on
        return Outcome(error_type=type(exc).__name__, error=str(exc),
                       traceback=traceback.format_exc(limit=_TRACEBACK_LIMIT))


# what a worker process keeps between its jobs (set once by the pool's initializer)
_WORKER: dict[str, Any] = {}


def _worker_setup() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _register_reducers()  # the results travel back through the same pickler


def _init_worker(fn: Callable[[Any, Any], Any], shared: Any) -> None:
    _worker_setup()
    _WORKER["fn"] = fn
    _WORKER["shared"] = shared


def _in_worker(job: Any) -> Outcome:
    return _call(_WORKER["fn"], job, _WORKER["shared"])


def _context() -> multiprocessing.context.BaseContext:
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        return ctx
    return multiprocessing.get_context("spawn")


#: Thread pools of the numerical libraries, one thread each in the workers: N workers are the
#: parallelism, and a BLAS pool per worker would only oversubscribe the cores.
_THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextmanager
def _one_thread_per_worker() -> Iterator[None]:
    """While the workers (and the fork server) start: one BLAS/OpenMP thread, unless the user
    set a number; this process's environment is restored afterwards."""
    old = {k: os.environ.get(k) for k in _THREAD_ENV}
    for k in _THREAD_ENV:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def prestart(workers: int) -> None:
    """Start the fork server now when ``workers`` > 1 (idempotent; no-op otherwise).

    The server imports :data:`PRELOAD` (about 3 s) before it can fork a worker. A study calls
    this before its serial part (identification, OPF), so that the import runs beside it on the
    other core instead of before the first job. Its environment is the workers'
    (:func:`_one_thread_per_worker`).

    Parameters
    ----------
    workers : int
        The study's number of worker processes.
    """
    if check_workers(workers) > 1:
        forkserver_method()


def forkserver_method() -> str:
    """``"forkserver"`` with the fork server started (preloading :data:`PRELOAD`, one BLAS
    thread), for a process pool that takes a start method by name (Dask's local cluster);
    ``"spawn"`` where there is no fork server."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return "spawn"
    from multiprocessing import forkserver

    _context()  # sets the preload
    with _one_thread_per_worker():
        forkserver.ensure_running()
    return "forkserver"


@contextmanager
def beside(fn: Callable[[J], Any], jobs: Sequence[J], *, workers: int = 1,
           ) -> Iterator[list[Future]]:
    """Start ``fn(job)`` for every job in ``workers`` processes now, while this process goes on
    with something else (a study's OPFs while it identifies its model); yields their futures in
    job order.

    The processes come from the same fork server as :func:`run_jobs`' (one BLAS thread each,
    SIGINT ignored); the jobs are submitted by a thread, since a first process waits for the
    server to finish its imports, which this process need not. Leaving the block shuts them
    down: after the jobs when it ends normally, at once (the workers terminated, what they
    were computing lost) when it raises, Ctrl-C included. A future's ``result()`` raises what
    its job raised, or ``BrokenProcessPool`` if the worker died: the caller decides what to do
    then (compute it here, say). No jobs: no process, an empty list.

    Parameters
    ----------
    fn : callable
        A module-level function of one job (pickled by reference).
    jobs : sequence
        Picklable arguments, one per call.
    workers : int
        Processes (at most one per job).
    """
    workers = check_workers(workers)
    if not jobs:
        yield []
        return
    check_picklable((fn, list(jobs)), "the function run beside and its jobs")
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=_context(),
                               initializer=_worker_setup)
    futures = [Future() for _ in jobs]
    # A process's start waits until the fork server has imported PRELOAD (seconds, when it was
    # started just before): the submissions are made by a thread, so that this process goes on.
    forkserver_method()  # the server started with the workers' environment (no-op if running)
    submitter = threading.Thread(target=_submit_all, args=(pool, fn, jobs, futures),
                                 name="mvmpc-beside", daemon=True)
    submitter.start()
    try:
        yield futures
    except BaseException:
        submitter.join()
        _abandon(pool, futures)
        raise
    submitter.join()
    pool.shutdown(wait=True)


def _submit_all(pool: ProcessPoolExecutor, fn: Callable[[Any], Any], jobs: Sequence[Any],
                futures: list[Future]) -> None:
    """Submit every job, each pool future's outcome forwarded to the caller's future (a failed
    submission, the pool broken say, is the outcome of the jobs it leaves)."""
    for job, mine in zip(jobs, futures, strict=True):
        try:
            theirs = pool.submit(fn, job)
        except BaseException as exc:
            for f in futures[futures.index(mine):]:
                _settle(f, exc=exc)
            return
        theirs.add_done_callback(lambda t, mine=mine: _forward(t, mine))


def _forward(theirs: Future, mine: Future) -> None:
    if theirs.cancelled():
        mine.cancel()
        return
    exc = theirs.exception()
    _settle(mine, exc=exc, value=None if exc is not None else theirs.result())


def _settle(f: Future, *, exc: BaseException | None = None, value: Any = None) -> None:
    """Give ``f`` its outcome unless it has one already (cancelled by the caller)."""
    try:
        if exc is not None:
            f.set_exception(exc)
        else:
            f.set_result(value)
    except InvalidStateError:  # cancelled meanwhile
        pass


def _abandon(pool: ProcessPoolExecutor, futures: Iterable[Future]) -> None:
    """Cancel ``futures``, stop the workers at once and wait for the pool to close."""
    for f in futures:
        f.cancel()
    _terminate(pool)
    pool.shutdown(wait=True, cancel_futures=True)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop the workers now (jobs in flight are lost; their results would be thrown away)."""
    stop = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if callable(stop):
        stop()
        return
    for p in list(getattr(pool, "_processes", {}).values()):
        if p.is_alive():
            p.terminate()


def _worker_failure(exc: BaseException) -> Outcome:
    """The outcome of a job whose worker failed rather than the job; a worker that died gets
    the likeliest reason of a death at its start said (:func:`main_module_hint`)."""
    error = str(exc)
    if isinstance(exc, BrokenProcessPool):
        error = f"{error} {main_module_hint()}".rstrip()
    return Outcome(error_type=type(exc).__name__, error=error,
                   traceback="".join(traceback.format_exception(exc, limit=_TRACEBACK_LIMIT)))


def main_module_hint() -> str:
    """What to check when a worker process died, if this process runs a script: a worker
    imports the main module before its first job (``forkserver`` and ``spawn`` alike), so a
    script that starts a study at its top level starts it again in every worker, which
    multiprocessing refuses with a RuntimeError printed by the worker (its parent only sees the
    worker die). Empty when the main module is no file (an interactive session)."""
    path = getattr(sys.modules.get("__main__"), "__file__", None)
    if not path:
        return ""
    return (f"Worker processes import the main module ({path}) before their first job: if it "
            "starts the study at its top level, put that call under `if __name__ == "
            "\"__main__\":`. A worker's own error, if it printed one, is in this process's "
            "error output.")


def run_jobs(fn: Callable[[J, S], Any], jobs: Sequence[J], shared: S, *,
             on_done: Callable[[J, Outcome], None], workers: int = 1,
             on_start: Callable[[J], None] | None = None,
             on_interrupt: Callable[[list[J]], None] | None = None) -> None:
    """Run ``fn(job, shared)`` for every job, serially or on ``workers`` processes.

    Worker processes import the main module before their first job: a script that calls this
    (or a study with ``workers`` > 1) at its top level must put the call under ``if __name__ ==
    "__main__":``, else every worker dies at its start and each job's outcome is
    ``BrokenProcessPool``, its error saying so.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled by reference to the workers).
    jobs : sequence
        Picklable job descriptions.
    shared : object
        What every job needs besides itself (picklable; sent once per worker).
    on_done : callable
        ``f(job, outcome)``, called in this process for every job, in completion order (the
        job order when serial). An exception it raises stops the run (and the workers).
    workers : int
        1: in this process, one job after the other (``fn`` is looked up as given, so a test
        may monkeypatch what it calls). More: that many worker processes (at most one per
        job).
    on_start : callable, optional
        ``f(job)`` before a job runs in this process (serial only).
    on_interrupt : callable, optional
        ``f(jobs in flight)`` on KeyboardInterrupt, before it is re-raised (parallel only; a
        serial study knows its job in flight from ``on_start``): the jobs handed to the workers
        and not finished.
    """
    workers = check_workers(workers)
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            if on_start is not None:
                on_start(job)
            on_done(job, _call(fn, job, shared))
        return
    check_picklable((fn, shared), "the jobs' function and shared inputs")
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=_context(),
                               initializer=_init_worker, initargs=(fn, shared))
    pending: dict[Future, J] = {}
    try:
        with _one_thread_per_worker():  # the processes start at the first submissions
            pending = {pool.submit(_in_worker, job): job for job in jobs}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in [f for f in pending if f in done]:  # submission order among the done
                job = pending.pop(fut)
                exc = fut.exception()
                if exc is None:
                    outcome = fut.result()
                else:  # the worker itself failed (died, could not unpickle the inputs, ...)
                    outcome = _worker_failure(exc)
                on_done(job, outcome)
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt) and on_interrupt is not None:
            # "running" here: handed to a worker's queue (at most one queued per worker beyond
            # the job it runs), not yet finished
            on_interrupt([j for f, j in pending.items() if f.running()])
        _abandon(pool, pending)
        raise
    pool.shutdown(wait=True)
