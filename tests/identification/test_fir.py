"""FIRRegressor on synthetic FIR data (no plant)."""

from __future__ import annotations

import numpy as np
import pytest

from mvmpc.identification import FIRRegressor, fir_response, lagged_regressor


def fir_data(n: int = 600, m: int = 12, ny: int = 2, nu: int = 2, nd: int = 1, noise: float = 0.0,
             seed: int = 0):
    rng = np.random.default_rng(seed)
    lags = np.arange(1, m + 1)
    g = rng.normal(size=(1, ny, nu)) * (0.6 ** lags)[:, None, None]
    gamma = rng.normal(size=(1, ny, nd)) * (0.5 ** lags)[:, None, None]
    u = rng.choice([0.0, -0.05], size=(n, nu))
    d = rng.choice([0.0, 0.5], size=(n, nd))
    y = fir_response(g, u) + fir_response(gamma, d) + 0.01 + noise * rng.normal(size=(n, ny))
    return g, gamma, u, d, y


def test_lagged_regressor_layout() -> None:
    x = np.arange(10.0).reshape(5, 2)
    phi = lagged_regressor(x, 3)
    assert phi.shape == (5, 6)
    # column c*m + (i-1) holds x[k-i, c]
    assert phi[3, 0] == x[2, 0] and phi[3, 2] == x[0, 0] and phi[3, 3 + 1] == x[1, 1]
    assert np.all(phi[0] == 0.0) and phi[1, 1] == 0.0


@pytest.mark.parametrize("kernel", ["ridge", "tc"])
def test_noise_free_exact_recovery(kernel: str) -> None:
    g, gamma, u, d, y = fir_data()
    reg = FIRRegressor(M=12, ridge=0.0, kernel=kernel, decay=0.8)
    assert reg.fit(u, d, y) is reg
    np.testing.assert_allclose(reg.g_, g, atol=1e-9)
    np.testing.assert_allclose(reg.gamma_, gamma, atol=1e-9)
    np.testing.assert_allclose(reg.offset_, 0.01, atol=1e-9)
    assert reg.residual_std_.shape == (2,) and np.all(reg.residual_std_ < 1e-9)
    np.testing.assert_allclose(reg.predict(u, d), y, atol=1e-9)


def test_gcv_with_noise_beats_plain_ls_and_estimates_noise() -> None:
    g, gamma, u, d, y = fir_data(n=400, m=30, noise=1e-2, seed=1)
    true = np.concatenate([g, gamma], axis=2)
    err = {}
    for name, reg in {"ls": FIRRegressor(M=30, ridge=0.0, kernel="ridge"),
                      "tc": FIRRegressor(M=30, ridge="gcv", kernel="tc", decay=0.7)}.items():
        reg.fit(u, d, y)
        est = np.concatenate([reg.g_, reg.gamma_], axis=2)
        err[name] = np.linalg.norm(est - true) / np.linalg.norm(true)
    assert err["tc"] < 0.7 * err["ls"]
    assert err["tc"] < 0.1
    np.testing.assert_allclose(reg.residual_std_, 1e-2, rtol=0.15)
    assert reg.ridge_.shape == (2,) and np.all(reg.ridge_ > 0)


def test_no_disturbances_and_to_model() -> None:
    _, _, u, _, y = fir_data(nd=0)
    reg = FIRRegressor(M=12, ridge=1e-9, kernel="ridge").fit(u, None, y)
    assert reg.gamma_.shape == (12, 2, 0)
    mdl = reg.to_model(sampling_time_s=2.0, output_names=["N1", "N2"],
                       input_names=["pf_ref:DG4", "pf_ref:DG5"], info={"extra": 1})
    assert mdl.method == "fir-ls" and mdl.info["extra"] == 1
    assert mdl.info["offset"] == pytest.approx([0.01, 0.01], abs=1e-6)
    np.testing.assert_allclose(mdl.simulate(u) + reg.offset_, reg.predict(u), atol=1e-12)


def test_errors() -> None:
    _, _, u, d, y = fir_data()
    with pytest.raises(ValueError, match="not fitted"):
        FIRRegressor(M=3).predict(u, d)
    with pytest.raises(ValueError, match="M must be"):
        FIRRegressor(M=0).fit(u, d, y)
    with pytest.raises(ValueError, match="ridge"):
        FIRRegressor(M=3, ridge=-1.0).fit(u, d, y)
    with pytest.raises(ValueError, match="decay"):
        FIRRegressor(M=3, decay=1.0).fit(u, d, y)
    with pytest.raises(ValueError, match="constant"):
        FIRRegressor(M=3).fit(np.zeros_like(u), d, y)
    with pytest.raises(ValueError, match="Y must be"):
        FIRRegressor(M=3).fit(u, d, y[:-1])
    reg = FIRRegressor(M=3).fit(u, d, y)
    with pytest.raises(ValueError, match="channels"):
        reg.predict(u, None)
