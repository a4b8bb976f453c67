"""A study's OPF references solved by a worker process while the study identifies its models.

A study with ``--workers`` needs, before its runs, identified models and OPF references at
several hours. The identification runs here (its step experiments in threads); on a first run
after installing, numba compiling the plant's kernels keeps one core busy and leaves the other
idle. :func:`opf_beside` hands the OPFs this process has not cached to one worker process of
:func:`mvmpc.studies.parallel.beside` at the start, and gives each result back when the study
asks for it, kept in this process's cache as a solve here would be
(:func:`mvmpc.control.opf.remember_opf_references`). The references are the same either way:
the same function of the same net content (the workers' one BLAS thread does not change these
small problems' arithmetic: ``tests/studies/test_opf_beside.py`` compares the references, and
the comparison's parallel test its whole output with the serial run's, exactly). A worker's
failure is not taken for the OPF's: that OPF is solved again here, so that an error is this
process's own.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Hashable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from mvmpc.control.opf import (
    OPFConfig,
    OPFResult,
    cached_opf_references,
    opf_references,
    remember_opf_references,
)
from mvmpc.studies.parallel import beside

__all__ = ["opf_beside"]

#: One OPF: the net, the control set-up and the configuration (None: the default).
Case = tuple[Any, Any, OPFConfig | None]


@contextmanager
def opf_beside(cases: Mapping[Hashable, Case], *, workers: int,
               ) -> Iterator[Callable[[Hashable], OPFResult]]:
    """Start the uncached OPFs of ``cases`` in a worker process when ``workers`` > 1; yields
    ``references(key)``, the OPF of ``cases[key]`` (``opf_references(net, setup, config)``).

    Parameters
    ----------
    cases : mapping
        Key -> ``(net, setup, config)``.
    workers : int
        The study's worker processes; 1: nothing is started, every OPF is solved (or looked up)
        here when asked for.

    Notes
    -----
    Leaving the block stops the worker (at once on an exception, Ctrl-C included). Where there
    is no fork server (Windows), a worker would be a spawned interpreter that imports mvmpc
    first, later than a solve here: nothing is started there.
    """
    forks = "forkserver" in multiprocessing.get_all_start_methods()
    early = [k for k, (net, setup, cfg) in cases.items()
             if cached_opf_references(net, setup, cfg) is None] if workers > 1 and forks else []
    with beside(_solve, [cases[k] for k in early]) as futures:
        pending = dict(zip(early, futures, strict=True))

        def references(key: Hashable) -> OPFResult:
            net, setup, cfg = cases[key]
            fut = pending.pop(key, None)
            if fut is not None:
                try:
                    res = fut.result()
                except Exception:  # the worker died, or the OPF raised there: again, here
                    return opf_references(net, setup, cfg)
                remember_opf_references(net, setup, cfg, res)
                return res
            return opf_references(net, setup, cfg)

        yield references


def _solve(case: Case) -> OPFResult:
    """``opf_references(net, setup, config)`` in the worker process."""
    return opf_references(*case)
