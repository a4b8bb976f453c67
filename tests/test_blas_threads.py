"""mvmpc.blas_threads: one BLAS thread inside the block, the caller's counts after it."""

from __future__ import annotations

from threadpoolctl import threadpool_info, threadpool_limits

from mvmpc.blas_threads import one_blas_thread


def _blas_threads() -> dict[str, int]:
    return {p["filepath"]: p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}


def test_one_thread_inside_and_the_callers_counts_restored():
    import numpy as np

    np.ones((2, 2)) @ np.ones((2, 2))  # numpy's OpenBLAS is loaded
    # two threads where a library can have them (a single-threaded build stays at one)
    with threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        assert before and 2 in before.values()
        with one_blas_thread():
            assert set(_blas_threads().values()) == {1}
        assert _blas_threads() == before
