"""A cheap exact finiteness test of float arrays, for the controllers' checks of measurements,
predictions and solver results on every step."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["all_finite"]

_add_reduce = np.add.reduce


def all_finite(a: NDArray[np.float64]) -> bool:
    """``np.all(np.isfinite(a))`` of a float array, cheaply: a sum is finite only if every term is.

    Exact: a finite sum (of squares, for a 1-D array: one BLAS call) proves all terms finite; a
    non-finite one (a non-finite term, or an overflow of huge finite terms) falls back to the
    element-wise test.  (Entries above ~1e154 make numpy warn about the overflow; the answer is
    still exact.)

    Parameters
    ----------
    a : ndarray of float
        The array (any shape).
    """
    s = a.dot(a) if a.ndim == 1 else _add_reduce(a, axis=None)
    return math.isfinite(s) or bool(np.isfinite(a).all())
