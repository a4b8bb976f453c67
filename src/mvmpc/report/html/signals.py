"""Thinning of the time series drawn in the page's figures."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

MAX_POINTS = 1000
"""Largest number of points drawn per trace; longer series are thinned (min/max per bucket)."""


def _thin(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, ...]:
    """At most about ``max_points`` samples of ``(t, y)``: per bucket the min and the max sample.

    Series not longer than ``max_points`` are returned unchanged. Buckets with only NaN keep their
    first sample (a gap stays a gap).
    """
    n = t.size
    if n <= max_points:
        return t, y
    n_buckets = max(1, max_points // 2)
    edges = np.linspace(0, n, n_buckets + 1).astype(int)
    keep = [0, n - 1]
    for a, b in itertools.pairwise(edges):
        seg = y[a:b]
        if seg.size == 0:
            continue
        if np.all(np.isnan(seg)):
            keep.append(a)
            continue
        keep.extend((a + int(np.nanargmin(seg)), a + int(np.nanargmax(seg))))
    idx = np.unique(np.asarray(keep))
    return t[idx], y[idx]


def _change_points(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The samples of a held (zero-order-hold) signal where it changes, plus the last sample.

    Drawn with ``line_shape="hv"`` the result is the same staircase as the full series.
    """
    if y.size <= 2:
        return t, y
    same = (y[1:] == y[:-1]) | (np.isnan(y[1:]) & np.isnan(y[:-1]))
    keep = np.concatenate([[True], ~same])
    keep[-1] = True
    return t[keep], y[keep]


def _uniform_step(t: np.ndarray) -> float | None:
    """The sampling step if ``t`` is evenly spaced (so a trace can use ``x0``/``dx``), else None."""
    if t.size < 3:
        return None
    d = np.diff(t)
    step = float(d[0])
    if step > 0 and np.allclose(d, step, rtol=0.0, atol=1e-9 * max(1.0, abs(float(t[-1])))):
        return step
    return None


def _xy(t: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    """Trace arguments for a sampled signal: float32 arrays, ``x0``/``dx`` when evenly spaced."""
    t, y = _thin(t, y)
    step = _uniform_step(t)
    y32 = y.astype(np.float32)
    if step is not None:
        return {"x0": float(t[0]), "dx": step, "y": y32}
    return {"x": t.astype(np.float32) if np.all(t < 1e6) else t, "y": y32}


def _held_xy(t: np.ndarray, y: np.ndarray, *, dropna: bool = False) -> dict[str, Any]:
    """Trace arguments for a held signal: its change points, drawn as steps."""
    if dropna:
        ok = ~np.isnan(y)
        t, y = t[ok], y[ok]
    t, y = _change_points(t, y)
    t, y = _thin(t, y)
    return {"x": t.astype(np.float32), "y": y.astype(np.float32), "line_shape": "hv"}

