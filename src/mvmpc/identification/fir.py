"""Regularised least-squares FIR (impulse-response) estimation from input/output records.

With the paper's ``M = 90`` and e.g. 5 inputs plus 6 measured disturbances there are 990
coefficients per output, so plain least squares needs very long records and is noisy. The
estimator here is kernel-regularised least squares (the "TC" stable-spline kernel of Chen, Ohlsson
and Ljung, Automatica 2012), or plain ridge:

.. math::

    \\hat\\theta = \\arg\\min_\\theta \\|Y - \\Phi\\theta\\|^2
    + \\alpha\\,\\theta^T K^{-1}\\theta

where ``Phi`` is the block-Toeplitz regressor of lagged inputs, ``K`` is block diagonal with one
``M x M`` block per input channel, ``K_ij = lambda^max(i, j)`` (TC, ``lambda`` = ``decay``) or the
identity (ridge). The prior says the impulse response is smooth and decays exponentially. Each
channel is scaled to unit standard deviation first, so ``alpha`` does not depend on units. The
weight ``alpha`` is chosen per output by generalised cross-validation (GCV) unless given.

The regressor is built once and all outputs are solved together from one eigendecomposition of
``Phi^T Phi``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mvmpc.identification.model import ImpulseResponseModel, fir_response

__all__ = ["FIRRegressor", "lagged_regressor"]


def lagged_regressor(x: NDArray[np.float64], m: int) -> NDArray[np.float64]:
    """Block-Toeplitz regressor of lags 1..m, zero before the record.

    Parameters
    ----------
    x : numpy.ndarray, shape (N, n)
        Input channels.
    m : int
        Number of lags.

    Returns
    -------
    numpy.ndarray, shape (N, n * m)
        Column ``c * m + (i - 1)`` holds ``x[k - i, c]`` at row ``k`` (0 for ``k < i``).
    """
    n_samples, n = x.shape
    phi = np.zeros((n_samples, n, m))
    for i in range(1, min(m, n_samples - 1) + 1):
        phi[i:, :, i - 1] = x[: n_samples - i]
    return phi.reshape(n_samples, n * m)


def _tc_factor(m: int, decay: float) -> NDArray[np.float64]:
    idx = np.arange(1, m + 1)
    k = decay ** np.maximum.outer(idx, idx)
    return np.linalg.cholesky(k)


@dataclass
class FIRRegressor:
    """Multi-input multi-output FIR estimator (scikit-learn style).

    Parameters
    ----------
    M : int
        Number of impulse-response coefficients per input channel (lags 1..M), >= 1.
    ridge : float or "gcv"
        Regularisation weight ``alpha`` (>= 0, relative to unit-variance regressors), or ``"gcv"``
        to choose it per output by generalised cross-validation over ``ridge_grid``.
    kernel : {"tc", "ridge"}
        Prior: ``"tc"`` (smooth, exponentially decaying impulse response) or ``"ridge"`` (plain
        shrinkage to zero).
    decay : float
        TC decay rate ``lambda`` per sample, in (0, 1). The prior standard deviation of ``g_i`` is
        proportional to ``lambda ** (i / 2)``; 0.9 gives a 1/e decay of the prior variance in
        about 10 samples and makes coefficients beyond ~60 samples negligible.
    fit_offset : bool
        Fit a constant output offset (not regularised), e.g. an error in the baseline.
    zero_initial : bool
        True if the inputs were 0 (at the operating point) before the record, so every row can be
        used; otherwise the first ``M`` rows are dropped.
    ridge_grid : tuple of float
        ``(log10 min, log10 max, count)`` of the GCV grid for ``alpha`` relative to the mean
        eigenvalue of the regressor's normal matrix.

    Attributes
    ----------
    g_ : numpy.ndarray, shape (M, ny, nu)
        Input coefficients, in output unit per input unit.
    gamma_ : numpy.ndarray, shape (M, ny, nd)
        Disturbance coefficients.
    offset_ : numpy.ndarray, shape (ny,)
        Fitted constant output offset (0 if ``fit_offset`` is False).
    residual_std_ : numpy.ndarray, shape (ny,)
        In-sample residual standard deviation per output, corrected for the effective number of
        parameters.
    ridge_ : numpy.ndarray, shape (ny,)
        The ``alpha`` used per output.
    dof_ : numpy.ndarray, shape (ny,)
        Effective number of parameters per output.
    n_samples_ : int
        Rows used in the fit.
    """

    M: int = 90
    ridge: float | Literal["gcv"] = "gcv"
    kernel: Literal["tc", "ridge"] = "tc"
    decay: float = 0.9
    fit_offset: bool = True
    zero_initial: bool = True
    ridge_grid: tuple[float, float, int] = (-10.0, 2.0, 49)

    def _check_params(self) -> None:
        if not isinstance(self.M, int | np.integer) or self.M < 1:
            raise ValueError(f"M must be an integer >= 1, got {self.M!r}")
        if isinstance(self.ridge, str):
            if self.ridge != "gcv":
                raise ValueError(f"ridge must be a float >= 0 or 'gcv', got {self.ridge!r}")
        elif not (np.isfinite(self.ridge) and self.ridge >= 0.0):
            raise ValueError(f"ridge must be finite and >= 0, got {self.ridge!r}")
        if self.kernel not in ("tc", "ridge"):
            raise ValueError(f"kernel must be 'tc' or 'ridge', got {self.kernel!r}")
        if self.kernel == "tc" and not 0.0 < self.decay < 1.0:
            raise ValueError(f"decay must be in (0, 1), got {self.decay!r}")
        lo, hi, count = self.ridge_grid
        if not (lo < hi and int(count) >= 2):
            raise ValueError(f"ridge_grid must be (lo < hi, count >= 2), got {self.ridge_grid!r}")

    @staticmethod
    def _inputs(
        u: ArrayLike, d: ArrayLike | None, n: int | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        uu = np.asarray(u, dtype=float)
        if uu.ndim != 2:
            raise ValueError(f"U must be 2-D (N, nu), got shape {uu.shape}")
        n_samples = uu.shape[0]
        dd = np.zeros((n_samples, 0)) if d is None else np.asarray(d, dtype=float)
        if dd.ndim != 2 or dd.shape[0] != n_samples:
            raise ValueError(f"D must be 2-D (N={n_samples}, nd), got shape {dd.shape}")
        if not (np.all(np.isfinite(uu)) and np.all(np.isfinite(dd))):
            raise ValueError("U and D must be finite")
        if n is not None and uu.shape[1] + dd.shape[1] != n:
            raise ValueError(f"expected nu + nd = {n} channels, got {uu.shape[1]} + {dd.shape[1]}")
        return uu, dd

    def fit(self, U: ArrayLike, D: ArrayLike | None, Y: ArrayLike) -> FIRRegressor:
        """Estimate the impulse responses from one record.

        Parameters
        ----------
        U : array_like, shape (N, nu)
            Manipulated-input deviations (e.g. pf reference, dimensionless), sample k applied at kT.
        D : array_like, shape (N, nd), or None
            Measured-disturbance deviations (MW, Mvar) sampled at kT; None for nd = 0.
        Y : array_like, shape (N, ny)
            Output deviations (p.u.) measured at kT.

        Returns
        -------
        FIRRegressor
            ``self``, with the learned attributes set.

        Raises
        ------
        ValueError
            On bad parameters or shapes, too few samples, or a constant input channel.
        """
        self._check_params()
        uu, dd = self._inputs(U, D)
        y = np.asarray(Y, dtype=float)
        if y.ndim != 2 or y.shape[0] != uu.shape[0]:
            raise ValueError(f"Y must be 2-D (N={uu.shape[0]}, ny), got shape {y.shape}")
        if not np.all(np.isfinite(y)):
            raise ValueError("Y must be finite")
        x = np.hstack([uu, dd])
        m = int(self.M)
        n_ch = x.shape[1]
        if n_ch == 0:
            raise ValueError("need at least one input or disturbance channel")
        scale = x.std(axis=0)
        flat = np.flatnonzero(~(scale > 0.0))
        if flat.size:
            raise ValueError(
                f"input channel(s) {flat.tolist()} (U columns first, then D) are constant: "
                "their impulse response cannot be identified"
            )
        phi = lagged_regressor(x / scale, m)
        if not self.zero_initial:
            phi, y = phi[m:], y[m:]
        n_rows = phi.shape[0]
        if n_rows < 2:
            raise ValueError(f"too few samples ({n_rows} usable rows) for M = {m}")
        if self.kernel == "tc":
            lf = _tc_factor(m, float(self.decay))
            phi = (phi.reshape(n_rows, n_ch, m) @ lf).reshape(n_rows, n_ch * m)
        if self.fit_offset:
            phi_mean = phi.mean(axis=0)
            y_mean = y.mean(axis=0)
            phi = phi - phi_mean
            yc = y - y_mean
        else:
            yc = y
        gram = phi.T @ phi
        s, v = np.linalg.eigh(gram)
        s = np.clip(s, 0.0, None)
        b = v.T @ (phi.T @ yc)  # (p, ny)
        ny = y.shape[1]
        if self.ridge == "gcv":
            alpha = self._gcv(s, b, yc, n_rows, float(s.mean()))
        else:
            alpha = np.full(ny, float(self.ridge) * max(float(s.mean()), np.finfo(float).tiny))
        den = s[:, None] + alpha[None, :]
        ok = den > s.max() * 1e-13  # with alpha = 0, directions the data do not excite get 0
        safe = np.where(ok, den, 1.0)
        beta = v @ np.where(ok, b / safe, 0.0)  # (p, ny)
        resid = yc - phi @ beta
        dof = np.sum(np.where(ok, s[:, None] / safe, 0.0), axis=0)
        theta = beta
        if self.kernel == "tc":
            theta = (lf @ beta.reshape(n_ch, m, ny)).reshape(n_ch * m, ny)
        self.offset_ = (y_mean - phi_mean @ beta) if self.fit_offset else np.zeros(ny)
        # theta rows: channel c, lag i -> c*m + i-1 ; undo the channel scaling.
        coeffs = theta.reshape(n_ch, m, ny) / scale[:, None, None]
        coeffs = np.transpose(coeffs, (1, 2, 0))  # (M, ny, n_ch)
        nu = uu.shape[1]
        self.g_ = np.ascontiguousarray(coeffs[:, :, :nu])
        self.gamma_ = np.ascontiguousarray(coeffs[:, :, nu:])
        n_eff = np.maximum(n_rows - dof - (1.0 if self.fit_offset else 0.0), 1.0)
        self.residual_std_ = np.sqrt(np.sum(resid * resid, axis=0) / n_eff)
        # alpha is reported relative to the mean eigenvalue, like the ``ridge`` parameter.
        self.ridge_ = alpha / max(float(s.mean()), np.finfo(float).tiny)
        self.dof_ = dof
        self.n_samples_ = int(n_rows)
        return self

    def _gcv(
        self,
        s: NDArray[np.float64],
        b: NDArray[np.float64],
        yc: NDArray[np.float64],
        n_rows: int,
        s_mean: float,
    ) -> NDArray[np.float64]:
        lo, hi, count = self.ridge_grid
        grid = s_mean * np.logspace(lo, hi, int(count))
        keep = s > s.max() * 1e-13
        sk, bk = s[keep], b[keep]
        # RSS(alpha) = RSS_ls + sum_i (alpha / (s_i + alpha))^2 b_i^2 / s_i: the alpha-independent
        # part RSS_ls is never needed to compare alphas except through the GCV denominator, so
        # it is computed once (clipped at 0 against round-off).
        rss_ls = np.clip(np.sum(yc * yc, axis=0) - np.sum(bk * bk / sk[:, None], axis=0), 0.0, None)
        shrink = (grid[:, None] / (sk[None, :] + grid[:, None])) ** 2  # (n_grid, p)
        rss = rss_ls[None, :] + shrink @ (bk * bk / sk[:, None])  # (n_grid, ny)
        dof = np.sum(sk[None, :] / (sk[None, :] + grid[:, None]), axis=1)  # (n_grid,)
        denom = np.maximum(n_rows - dof - (1.0 if self.fit_offset else 0.0), 1.0) ** 2
        gcv = rss / denom[:, None]
        return grid[np.argmin(gcv, axis=0)]

    def _check_fitted(self) -> None:
        if not hasattr(self, "g_"):
            raise ValueError("this FIRRegressor is not fitted yet: call fit(U, D, Y) first")

    def predict(self, U: ArrayLike, D: ArrayLike | None = None) -> NDArray[np.float64]:
        """Predicted outputs (including ``offset_``) for new input records, zero before the record.

        Parameters
        ----------
        U : array_like, shape (N, nu)
        D : array_like, shape (N, nd), or None when nd = 0

        Returns
        -------
        numpy.ndarray, shape (N, ny)
        """
        self._check_fitted()
        nu, nd = self.g_.shape[2], self.gamma_.shape[2]
        uu, dd = self._inputs(U, D, nu + nd)
        if uu.shape[1] != nu:
            raise ValueError(f"U must have {nu} columns, got {uu.shape[1]}")
        return fir_response(self.g_, uu) + fir_response(self.gamma_, dd) + self.offset_

    def to_model(
        self,
        *,
        sampling_time_s: float,
        output_names: tuple[str, ...] | list[str],
        input_names: tuple[str, ...] | list[str],
        disturbance_names: tuple[str, ...] | list[str] = (),
        operating_point: str = "",
        network: str = "",
        plant_version: str = "",
        info: dict | None = None,
    ) -> ImpulseResponseModel:
        """The fitted coefficients as an :class:`ImpulseResponseModel` (``method="fir-ls"``).

        The fitted offset is not part of the model (deviation form); it is recorded in
        ``info["offset"]`` together with the regularisation settings and residual std.

        Parameters
        ----------
        sampling_time_s : float
            Sampling time (s) of the data fitted.
        output_names : sequence of str
            Output channels (bus voltages, p.u.), in the order of ``ny``.
        input_names : sequence of str
            Manipulated channels, e.g. ``"pf_ref:DG4"``, in the order of ``nu``.
        disturbance_names : sequence of str
            Measured disturbances, e.g. ``"p_mw:DG1"``, in the order of ``nd``.
        operating_point : str, default ""
            Operating point identified at, e.g. ``"7am"`` (model metadata).
        network : str, default ""
            Name or fingerprint of the network (model metadata).
        plant_version : str, default ""
            Plant version (model metadata).
        info : dict, optional
            Extra JSON-serialisable information, merged into the estimator's ``info``.
        """
        self._check_fitted()
        meta = {
            "estimator": "FIRRegressor",
            "kernel": self.kernel,
            "decay": float(self.decay) if self.kernel == "tc" else None,
            "ridge": self.ridge_.tolist(),
            "dof": self.dof_.tolist(),
            "n_samples": self.n_samples_,
            "offset": self.offset_.tolist(),
            "residual_std": self.residual_std_.tolist(),
        }
        meta.update(info or {})
        return ImpulseResponseModel(
            g=self.g_,
            gamma=self.gamma_,
            sampling_time_s=sampling_time_s,
            output_names=tuple(output_names),
            input_names=tuple(input_names),
            disturbance_names=tuple(disturbance_names),
            operating_point=operating_point,
            network=network,
            method="fir-ls",
            plant_version=plant_version,
            info=meta,
        )
