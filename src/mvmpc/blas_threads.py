"""One BLAS thread for the computations whose last bits must not depend on the machine's
thread count.

OpenBLAS splits a matrix product over its threads, and the order of the partial sums changes
the result's last bits. The array OPF's sequential quadratic programme carries such a
difference to its references (3e-13 Mvar between one thread and two on the benchmark), and an
800-s closed loop amplifies it: a reproduction that solved its OPFs in a worker process (one
BLAS thread, :mod:`mvmpc.studies.parallel`) differed from the serial one (two threads here) by
1e-10 in the violation integrals and 5e-5 s in a time outside the band. Under
:func:`one_blas_thread` the same inputs give the same bits in this process, in a worker and on
a machine with any number of cores (of the same CPU architecture). The problems are small
(a few hundred unknowns), so one thread costs nothing measurable.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from functools import cache
from typing import Any

__all__ = ["one_blas_thread"]


@cache
def _controller() -> Any:
    # one scan of the loaded BLAS libraries per process (1 ms; a limit set on it costs 20 us)
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Inside the block every loaded BLAS library (numpy's, scipy's) runs on one thread; the
    thread counts are restored afterwards."""
    with _controller().limit(limits=1, user_api="blas"):
        yield
