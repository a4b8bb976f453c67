"""The OPF's and the QP's numba kernels compiled beside a serial study's identification.

On the first run after installing, ``mvmpc reproduce`` compiles the plant's kernels in its
identification (about 15 s on this project's 2-core machine), then the OPF's (power flow,
Jacobian, sparse LU: about 2 s) and the MPC's QP kernels (under 1 s) when it first calls them.
While the plant compiles, the second core is idle. :func:`compile_beside` forks a child that
solves one OPF and one small QP and exits: numba writes the kernels it compiles to its cache, and
this process, which looks the cache up at each kernel's first call, loads them from there instead
of compiling them. Nothing else comes back from the child: it is given no result store, and its
in-memory caches end with it. The compiled code is the same either way, so are the results.

Nothing is forked without ``os.fork`` or when this process has the kernels already; a child
still running once the study has its model and references (it is not needed any more) is
stopped (:func:`~mvmpc.report.fork_split.wait_child`).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from mvmpc.control.opf import opf_references
from mvmpc.control.qp import DAQPSolver
from mvmpc.network.control_setup import ControlSetup
from mvmpc.network.powerflow import fixed_point_iteration
from mvmpc.report.fork_split import start_child

__all__ = ["compile_beside"]


def _small_qp() -> None:
    """A two-variable QP through the same solver path as the paper's MPC (unwhitened)."""
    qp = DAQPSolver(np.eye(2), np.ones(2), np.eye(2), -np.ones(2), np.ones(2))
    qp.update(f=-np.ones(2))
    qp.solve()


def compile_beside(net: Any, setup: ControlSetup) -> int | None:
    """Fork the child of the module docstring; its pid, or None when nothing was forked.

    Parameters
    ----------
    net : pandapowerNet
        A net whose OPF the child solves (the benchmark at one of the study's hours).
    setup : ControlSetup
        The study's control set-up.
    """
    if not hasattr(os, "fork") or fixed_point_iteration.signatures:
        return None  # compiled (or loaded) in this process already
    return start_child([lambda: opf_references(net, setup), _small_qp])
