"""mvmpc.blas_threads: one BLAS thread inside the block, the caller's count after it."""

from __future__ import annotations

from threadpoolctl import threadpool_info, threadpool_limits

from mvmpc.blas_threads import one_blas_thread


def _blas_threads() -> set[int]:
    return {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}


def test_one_thread_inside_and_the_callers_count_restored():
    import numpy as np

    np.ones((2, 2)) @ np.ones((2, 2))  # numpy's OpenBLAS is loaded
    with threadpool_limits(limits=2, user_api="blas"):
        assert _blas_threads() == {2}
        with one_blas_thread():
            assert _blas_threads() == {1}
        assert _blas_threads() == {2}
