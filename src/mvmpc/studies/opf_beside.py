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

import copy
import multiprocessing
from collections.abc import Hashable, Iterator, Mapping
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
from mvmpc.studies.result_store import ResultStore, StoreKey, opf_key

__all__ = ["References", "opf_beside"]

#: One OPF: the net, the control set-up and the configuration (None: the default).
Case = tuple[Any, Any, OPFConfig | None]


class References:
    """``references(key)``: the OPF of ``cases[key]``, as :func:`opf_beside` yields it.

    Parameters
    ----------
    cases : mapping
        Key -> ``(net, setup, config)``.
    pending : dict
        Key -> the worker's future, for the OPFs sent to it.
    store : ResultStore or None
        Where what is solved is stored.
    keys : mapping
        Key -> its :class:`~mvmpc.studies.result_store.StoreKey` (with a store).
    loaded : dict
        Key -> the result found in the store.

    Attributes
    ----------
    loaded : frozenset
        The keys whose results came from the result store.
    """

    def __init__(self, cases: Mapping[Hashable, Case], pending: dict[Hashable, Any],
                 store: ResultStore | None, keys: Mapping[Hashable, StoreKey],
                 loaded: Mapping[Hashable, OPFResult]) -> None:
        self._cases, self._pending = cases, pending
        self._store, self._keys = store, keys
        self._loaded = dict(loaded)
        self.loaded = frozenset(loaded)
        self._stored: set[Hashable] = set()  # asked for again: stored once

    def __call__(self, key: Hashable) -> OPFResult:
        net, setup, cfg = self._cases[key]
        if key in self._loaded:  # its own copy, as opf_references gives
            return copy.deepcopy(self._loaded[key])
        fut = self._pending.pop(key, None)
        res = None
        if fut is not None:
            try:
                res = fut.result()
            except Exception:  # the worker died, or the OPF raised there: again, here
                res = None
            else:
                remember_opf_references(net, setup, cfg, res)
        if res is None:
            res = opf_references(net, setup, cfg)
        if self._store is not None and key not in self._stored:
            self._store.save(self._keys[key], res)
            self._stored.add(key)
        return res


@contextmanager
def opf_beside(cases: Mapping[Hashable, Case], *, workers: int,
               store: ResultStore | None = None) -> Iterator[References]:
    """Start the uncached OPFs of ``cases`` in a worker process when ``workers`` > 1; yields
    ``references(key)`` (:class:`References`), the OPF of ``cases[key]``
    (``opf_references(net, setup, config)``).

    Parameters
    ----------
    cases : mapping
        Key -> ``(net, setup, config)``.
    workers : int
        The study's worker processes; 1: nothing is started, every OPF is solved (or looked up)
        here when asked for.
    store : ResultStore, optional
        Looked up first (:mod:`mvmpc.studies.result_store`): what it holds is put in this
        process's OPF cache, neither sent to the worker nor solved; what is solved is stored
        there when asked for.

    Notes
    -----
    Leaving the block stops the worker (at once on an exception, Ctrl-C included). Where there
    is no fork server (Windows), a worker would be a spawned interpreter that imports mvmpc
    first, later than a solve here: nothing is started there.
    """
    keys = ({k: opf_key(store, net, setup, cfg) for k, (net, setup, cfg) in cases.items()}
            if store is not None else {})
    loaded = {}
    for k, skey in keys.items():
        res = store.load(skey, OPFResult)  # type: ignore[union-attr]
        if res is not None:  # in this process's cache too: not sent to the worker below
            net, setup, cfg = cases[k]
            remember_opf_references(net, setup, cfg, res)
            loaded[k] = res
    forks = "forkserver" in multiprocessing.get_all_start_methods()
    early = [k for k, (net, setup, cfg) in cases.items()
             if k not in loaded and cached_opf_references(net, setup, cfg) is None
             ] if workers > 1 and forks else []
    with beside(_solve, [cases[k] for k in early]) as futures:
        yield References(cases, dict(zip(early, futures, strict=True)), store, keys, loaded)


def _solve(case: Case) -> OPFResult:
    """``opf_references(net, setup, config)`` in the worker process."""
    return opf_references(*case)
