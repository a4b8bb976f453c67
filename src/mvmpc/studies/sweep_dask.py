"""Where a sweep's tasks run (:func:`mvmpc.studies.sweep.sweep`): the execution arguments checked,
a Dask scheduler asked under a hard deadline, and the tasks run on a local cluster or an existing
one, their results handed back as they complete.
"""

from __future__ import annotations

import logging
import math
import os
import time
import traceback
import uuid
from collections.abc import Callable, Sequence
from typing import Any

from mvmpc.studies.parallel import forkserver_method, main_module_hint
from mvmpc.studies.sweep_scenarios import SweepScenario
from mvmpc.studies.sweep_task import SharedInputs, run_scenario, warm_worker

__all__ = ["connect", "run_dask", "scheduler_record"]


def scheduler_record(n_workers: int | None, serial: bool, scheduler: str | None,
                     connect_timeout_s: float) -> dict[str, Any]:
    """Check the execution arguments of :func:`~mvmpc.studies.sweep.sweep`; the ``scheduler``
    record of sweep.json.

    Parameters
    ----------
    n_workers : int or None
        Worker processes of the local cluster (default: the cores).
    serial : bool
        Run in the client's process, without Dask.
    scheduler : str or None
        Address of an existing Dask scheduler.
    connect_timeout_s : float
        How long to wait for the scheduler at ``scheduler`` (s).

    Returns
    -------
    dict
        ``kind`` (``serial``, ``address`` or ``local``) and its details.
    """
    if n_workers is not None and n_workers < 1:
        raise ValueError(f"n_workers must be >= 1, got {n_workers}")
    if serial and scheduler is not None:
        raise ValueError("serial=True runs without Dask: do not give a scheduler address")
    if not (isinstance(connect_timeout_s, int | float) and math.isfinite(connect_timeout_s)
            and connect_timeout_s > 0):
        raise ValueError(f"connect_timeout_s must be a finite number > 0 (s), "
                         f"got {connect_timeout_s!r}")
    if serial:
        return {"kind": "serial", "n_workers": 1}
    if scheduler is not None:
        return {"kind": "address", "address": scheduler}
    return {"kind": "local", "n_workers": n_workers or os.cpu_count() or 1,
            "threads_per_worker": 1}


def _probe_scheduler(address: str, timeout_s: float) -> dict[str, Any]:
    """The ``identity`` of the Dask server at ``address``, asked under a hard deadline.

    ``Client(address, timeout=...)`` bounds the TCP connection only: a server that accepts it but
    is not Dask (an HTTP server, say) keeps it waiting for ever, and a foreign reply can be read
    as a frame length of exabytes (MemoryError). Asking in a fresh event loop of a helper thread
    (the caller may run a loop of its own) with ``asyncio.wait_for`` bounds every case.
    """
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from distributed.core import rpc

    async def ask() -> dict[str, Any]:
        async with rpc(address, timeout=timeout_s) as r:
            return await r.identity()

    async def bounded() -> dict[str, Any]:
        return await asyncio.wait_for(ask(), timeout_s)

    with ThreadPoolExecutor(1, thread_name_prefix="mvmpc-probe") as pool:
        return pool.submit(asyncio.run, bounded()).result()


def connect(address: str, timeout_s: float = 20.0) -> Any:
    """A :class:`distributed.Client` of the scheduler at ``address``; ValueError (naming the
    address) if no Dask scheduler answers within ``timeout_s`` (s).

    Parameters
    ----------
    address : str
        The scheduler's address (``tcp://host:8786``).
    timeout_s : float
        The deadline of the whole handshake (s).
    """
    from distributed import Client

    def fail(exc: BaseException | str) -> ValueError:
        why = exc if isinstance(exc, str) else f"{type(exc).__name__}: {str(exc) or 'no answer'}"
        return ValueError(f"--scheduler {address}: cannot connect to a Dask scheduler within "
                          f"{timeout_s:g} s ({why})")

    try:  # any failure here means "no usable scheduler at that address": a user error
        info = _probe_scheduler(address, timeout_s)
    except Exception as exc:
        raise fail(exc) from None
    kind = info.get("type") if isinstance(info, dict) else None
    if kind != "Scheduler":
        raise fail(f"the server there is a {kind or 'non-Dask service'}, not a scheduler")
    try:
        return Client(address, timeout=f"{timeout_s}s")
    except Exception as exc:
        raise fail(exc) from None


#: Where the local cluster's scheduler serves HTTP: this machine only, a port the system picks.
HTTP_ADDRESS = "127.0.0.1:0"


def _local_cluster(n_workers: int) -> Any:
    """A local Dask cluster of ``n_workers`` single-threaded worker processes, forked from
    mvmpc's fork server (:func:`mvmpc.studies.parallel.forkserver_method`: mvmpc and the
    sweep's task module already imported, one BLAS thread) rather than spawned, where a worker
    imports mvmpc on its first task (about 2.5 s).

    No dashboard; the scheduler's HTTP server (health and metrics, which distributed starts
    even without one) takes a free port of the loopback interface (:data:`HTTP_ADDRESS`)
    rather than 8787, which a second cluster on the machine (another sweep, a user's own) had
    taken, with a warning."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.worker.multiprocessing-method": forkserver_method()}):
        try:
            return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                dashboard_address=None, silence_logs=logging.ERROR,
                                scheduler_kwargs={"dashboard_address": HTTP_ADDRESS})
        except RuntimeError as exc:  # "Nanny failed to start.": a worker died at its start
            hint = main_module_hint()
            if not hint:
                raise
            raise RuntimeError(f"{exc} {hint}") from exc


def run_dask(pending: Sequence[SweepScenario], shared: SharedInputs, scheduler: str | None,
             sched: dict[str, Any], timings: dict[str, float],
             finished: Callable[[SweepScenario, dict[str, Any]], None],
             mark_submit: Callable[[], None], connect_timeout_s: float = 20.0) -> None:
    """Run ``pending`` on Dask: one task per scenario, results handled as they complete.

    Whatever stops it (Ctrl-C, an exception of ``finished``), the submitted futures are
    cancelled and the client and the local cluster (its worker processes) are closed.

    Parameters
    ----------
    pending : sequence of SweepScenario
        The scenarios to run (at least one).
    shared : SharedInputs
        Scattered once to every worker.
    scheduler : str or None
        Address of an existing scheduler; None starts a local cluster.
    sched : dict
        The ``scheduler`` record (:func:`scheduler_record`); gets the worker count of an
        existing cluster.
    timings : dict
        Gets ``cluster_start_s``, ``worker_warmup_s`` and ``worker_warmup_max_s``.
    finished : callable
        ``finished(scenario, row)`` for each result, in completion order.
    mark_submit : callable
        Called when the first task is handed out.
    connect_timeout_s : float
        Deadline for the scheduler at ``scheduler`` to answer (s).
    """
    from distributed import Client, as_completed

    t0 = time.perf_counter()
    cluster = None
    client = None
    futures = []
    try:  # the cluster is closed even if Ctrl-C comes while the client starts
        if scheduler is None:
            cluster = _local_cluster(int(sched["n_workers"]))
            client = Client(cluster)
        else:
            client = connect(scheduler, connect_timeout_s)
            sched["n_workers"] = len(client.scheduler_info().get("workers", {}))
        timings["cluster_start_s"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        if shared.nets:  # a user's net: its plant, not the benchmark's hours
            warm = client.run(warm_worker, [], pending[0].plant, shared.net(pending[0].hour))
        else:
            hours = list(dict.fromkeys(sc.hour for sc in pending))
            warm = client.run(warm_worker, hours, pending[0].plant)
        timings["worker_warmup_s"] = time.perf_counter() - t1
        timings["worker_warmup_max_s"] = max(warm.values(), default=0.0)
        shared_f = client.scatter(shared, broadcast=True, hash=False)
        token = uuid.uuid4().hex[:8]
        by_key: dict[str, SweepScenario] = {}
        mark_submit()
        for sc in pending:
            key = f"mvmpc-sweep-{sc.scenario_id}-{token}"
            by_key[key] = sc
            futures.append(client.submit(run_scenario, sc, shared_f, key=key, pure=False))
        for fut in as_completed(futures):
            sc = by_key[fut.key]
            if fut.status == "finished":
                row = fut.result()
            else:  # the task itself could not run (worker died, unpicklable input, ...)
                exc = fut.exception()
                row = {"status": "error", "error_type": type(exc).__name__,
                       "error": str(exc), "traceback": "".join(
                           traceback.format_exception(exc, limit=30))}
            fut.release()
            finished(sc, row)
    except BaseException:
        if client is not None and futures:
            client.cancel(futures)
        raise
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
