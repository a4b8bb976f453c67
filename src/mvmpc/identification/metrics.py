"""Goodness-of-fit measures for identified models.

Two conventions are in common use and are easily confused, so both are given here under distinct
names. Both are returned as **fractions** (1 is a perfect fit); multiply by 100 for percent.

* :func:`nrmse` is the *normalised-RMSE fit* ("fit %" of system-identification toolboxes):
  ``1 - ||y - yhat|| / ||y - mean(y)||``. It is 1 for a perfect prediction, 0 for a prediction
  that is no better than the constant mean of ``y`` and negative for anything worse. It penalises a
  constant bias.
* :func:`vaf` is the *variance accounted for*: ``1 - var(y - yhat) / var(y)``. It is 1 for a perfect
  prediction and 0 when the error is as variable as ``y`` itself; a constant bias in ``yhat`` does
  **not** lower it.

Both work column by column: for ``(n_samples, n_outputs)`` inputs they return one value per output.
An output with zero variance gives NaN (the measure is undefined there).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["nrmse", "vaf"]


def _pair(y: ArrayLike, yhat: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    a = np.asarray(y, dtype=float)
    b = np.asarray(yhat, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"y and yhat must have the same shape, got {a.shape} and {b.shape}")
    if a.ndim not in (1, 2):
        raise ValueError(f"y must be 1-D (n_samples,) or 2-D (N, n_outputs), got {a.ndim}-D")
    if a.shape[0] < 2:
        raise ValueError(f"need at least 2 samples, got {a.shape[0]}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("y and yhat must be finite")
    return a, b


def _ratio(num: NDArray[np.float64], den: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.full(np.shape(num), np.nan)
    np.divide(num, den, out=out, where=den > 0.0)
    return out


def nrmse(y: ArrayLike, yhat: ArrayLike) -> float | NDArray[np.float64]:
    """Normalised-RMSE fit ``1 - ||y - yhat|| / ||y - mean(y)||`` (1 = perfect, 0 = mean predictor).

    Parameters
    ----------
    y : array_like, shape (n_samples,) or (n_samples, n_outputs)
        Measured signal (any unit, e.g. voltage deviation in p.u.).
    yhat : array_like, same shape as ``y``
        Predicted signal, same unit.

    Returns
    -------
    float or numpy.ndarray
        The fit as a fraction, a float for 1-D input or one value per output (column) for 2-D input.
        NaN for an output whose ``y`` is constant.

    Raises
    ------
    ValueError
        If the shapes differ, fewer than two samples are given or values are not finite.
    """
    a, b = _pair(y, yhat)
    err = np.linalg.norm(a - b, axis=0)
    spread = np.linalg.norm(a - a.mean(axis=0), axis=0)
    out = 1.0 - _ratio(err, spread)
    return float(out) if a.ndim == 1 else out


def vaf(y: ArrayLike, yhat: ArrayLike) -> float | NDArray[np.float64]:
    """Variance accounted for, ``1 - var(y - yhat) / var(y)`` (1 = perfect; blind to a bias).

    Parameters
    ----------
    y : array_like, shape (n_samples,) or (n_samples, n_outputs)
        Measured signal.
    yhat : array_like, same shape as ``y``
        Predicted signal.

    Returns
    -------
    float or numpy.ndarray
        VAF as a fraction, a float for 1-D input or one value per output for 2-D input. NaN for an
        output whose ``y`` is constant.

    Raises
    ------
    ValueError
        If the shapes differ, fewer than two samples are given or values are not finite.
    """
    a, b = _pair(y, yhat)
    out = 1.0 - _ratio(np.var(a - b, axis=0), np.var(a, axis=0))
    return float(out) if a.ndim == 1 else out
