"""Independent drawing tasks shared between this process and one forked child.

matplotlib holds the GIL while it draws, so a thread gains nothing; a forked child draws its share
on the second core with this process's matplotlib state, so the files are the same bytes
whichever process writes them. :func:`run_split` gives the child about half of the tasks by their
estimated cost; the child runs its share and leaves (``os._exit``: no exit handler of this
process runs in it), with status 0 only if every one of its tasks succeeded. When the child
fails, hangs past ``timeout_s`` or cannot be forked, this process runs the child's share itself,
so every task's outcome (its exception, or None) is this process's own. Tasks must be
idempotent (they write files) and keep nothing in memory that the caller needs from the child.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["SPLIT_MIN", "SPLIT_TIMEOUT_S", "Children", "halves", "run_each", "run_split",
           "start_child", "wait_child"]

SPLIT_MIN = 4
"""Fewest tasks for which a child process takes half of them."""

SPLIT_TIMEOUT_S = 120.0
"""How long this process waits for the child before it kills it and runs its share."""


def run_each(tasks: Sequence[Callable[[], Any]]) -> list[BaseException | None]:
    """Run every task, also after a failed one: each task's exception, or None.

    Parameters
    ----------
    tasks : sequence of callable
        Called without arguments.
    """
    out: list[BaseException | None] = []
    for task in tasks:
        try:
            task()
            out.append(None)
        except Exception as exc:  # keep running the others
            out.append(exc)
    return out


def halves(costs: Sequence[float]) -> tuple[list[int], list[int]]:
    """Two shares of the task indices of about equal cost (costliest first, each to the
    lighter share), each in index order.

    Parameters
    ----------
    costs : sequence of float
        Estimated cost of each task (any unit).
    """
    shares: tuple[list[int], list[int]] = ([], [])
    load = [0.0, 0.0]
    for i in sorted(range(len(costs)), key=lambda i: -costs[i]):
        k = 0 if load[0] <= load[1] else 1
        shares[k].append(i)
        load[k] += costs[i]
    return sorted(shares[0]), sorted(shares[1])


def start_child(tasks: Sequence[Callable[[], Any]]) -> int:
    """Fork a child process that runs every task (:func:`run_each`) and leaves with status 0 if
    none raised, 1 otherwise, without running any exit handler of this process; its pid.

    Parameters
    ----------
    tasks : sequence of callable
        Called without arguments, in the child; nothing they return reaches this process.
    """
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            code = 0 if not any(run_each(tasks)) else 1
        finally:
            os._exit(code)
    return pid


def wait_child(pid: int, timeout_s: float) -> bool:
    """Wait for a child of :func:`start_child`; True if it exited with status 0 (else, past
    ``timeout_s`` seconds, it is killed and reaped, and False).

    Parameters
    ----------
    pid : int
        The child's process id.
    timeout_s : float
        How long to wait (s); 0 ends a child that is still running at once.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0
        if time.monotonic() > deadline:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            return False
        time.sleep(0.005)


def run_split(tasks: Sequence[Callable[[], Any]], costs: Sequence[float] | None = None, *,
              min_tasks: int = SPLIT_MIN, timeout_s: float = SPLIT_TIMEOUT_S,
              ) -> list[BaseException | None]:
    """Run every task, about half of them in a forked child process; each task's exception (or
    None), in task order, as this process saw it.

    Parameters
    ----------
    tasks : sequence of callable
        Independent, idempotent tasks, called without arguments.
    costs : sequence of float, optional
        Estimated cost of each task, to balance the shares; default all equal.
    min_tasks : int
        With fewer tasks (or without ``os.fork``) everything runs in this process.
    timeout_s : float
        How long to wait for the child (s).
    """
    if len(tasks) < min_tasks or not hasattr(os, "fork"):
        return run_each(tasks)
    mine, theirs = halves(costs if costs is not None else [1.0] * len(tasks))
    pid = start_child([tasks[i] for i in theirs])
    out: list[BaseException | None] = [None] * len(tasks)
    try:
        for i, e in zip(mine, run_each([tasks[i] for i in mine]), strict=True):
            out[i] = e
    finally:
        child_ok = wait_child(pid, timeout_s)
    if not child_ok:  # its failures are this process's to see (and record)
        for i, e in zip(theirs, run_each([tasks[i] for i in theirs]), strict=True):
            out[i] = e
    return out


class Children:
    """Forked children (:func:`start_child`), each running a batch of tasks while this process
    goes on, each with what the caller needs to redo the batch if the child fails (its
    ``payload``).

    A caller starts batches as they become ready, waits for all of them with :meth:`collect`
    (then redoes those that failed, so that their errors are its own), or ends them with
    :meth:`close` when it stops early.
    """

    def __init__(self) -> None:
        self._running: list[tuple[int, Any]] = []

    def start(self, tasks: Sequence[Callable[[], Any]], payload: Any) -> None:
        """Fork a child that runs ``tasks``; ``payload`` comes back from :meth:`collect`.

        Parameters
        ----------
        tasks : sequence of callable
            Called without arguments, in the child.
        payload : object
            Kept here for the caller (e.g. the batch, to redo it).
        """
        self._running.append((start_child(tasks), payload))

    def payloads(self) -> list[Any]:
        """The payloads of the children not yet collected, in start order."""
        return [payload for _, payload in self._running]

    def collect(self, timeout_s: float = SPLIT_TIMEOUT_S) -> list[tuple[Any, bool]]:
        """Wait for every child (each at most ``timeout_s``, then killed): ``(payload, ok)`` in
        start order, ``ok`` when the child exited with status 0.

        Parameters
        ----------
        timeout_s : float
            How long to wait for each child (s).
        """
        running, self._running = self._running, []
        return [(payload, wait_child(pid, timeout_s)) for pid, payload in running]

    def close(self) -> None:
        """End the children still running and reap all of them. Idempotent."""
        running, self._running = self._running, []
        for pid, _ in running:
            wait_child(pid, 0.0)
