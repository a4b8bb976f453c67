"""nrmse (fit) and vaf on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from mvmpc.identification import nrmse, vaf


@pytest.fixture
def y() -> np.ndarray:
    return np.random.default_rng(0).normal(size=(200, 3)) + np.array([1.0, -2.0, 0.5])


def test_perfect_prediction(y: np.ndarray) -> None:
    np.testing.assert_array_equal(nrmse(y, y), np.ones(3))
    np.testing.assert_array_equal(vaf(y, y), np.ones(3))


def test_mean_prediction_is_zero(y: np.ndarray) -> None:
    mean = np.broadcast_to(y.mean(axis=0), y.shape)
    np.testing.assert_allclose(nrmse(y, mean), 0.0, atol=1e-12)
    np.testing.assert_allclose(vaf(y, mean), 0.0, atol=1e-12)


def test_half_prediction_analytic() -> None:
    y = np.sin(np.linspace(0, 20 * np.pi, 1000, endpoint=False))  # zero mean
    assert nrmse(y, 0.5 * y) == pytest.approx(0.5)  # ||0.5 y|| / ||y||
    assert vaf(y, 0.5 * y) == pytest.approx(0.75)  # 1 - 0.25


def test_bias_lowers_nrmse_not_vaf(y: np.ndarray) -> None:
    biased = y + 0.3
    assert np.all(vaf(y, biased) == pytest.approx(1.0))
    assert np.all(nrmse(y, biased) < 1.0)


def test_worse_than_mean_is_negative(y: np.ndarray) -> None:
    assert np.all(nrmse(y, -y) < 0.0)


def test_scalar_for_1d_and_nan_for_constant() -> None:
    assert isinstance(nrmse([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]), float)
    out = nrmse(np.array([[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]]), np.zeros((3, 2)))
    assert np.isnan(out[0]) and np.isfinite(out[1])
    assert np.isnan(vaf([2.0, 2.0], [2.0, 2.0]))


@pytest.mark.parametrize("fn", [nrmse, vaf])
def test_bad_inputs(fn) -> None:
    with pytest.raises(ValueError, match="same shape"):
        fn(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="2 samples"):
        fn(np.zeros(1), np.zeros(1))
    with pytest.raises(ValueError, match="finite"):
        fn([1.0, np.nan], [1.0, 2.0])
