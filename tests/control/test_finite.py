"""``all_finite`` against numpy's element-wise test, overflowing sums included."""

import numpy as np

from mvmpc.control.finite import all_finite


def test_all_finite_is_numpys_elementwise_answer():
    big = np.full(5, 1e200)  # the sum of squares overflows: falls back to the element-wise test
    with np.errstate(over="ignore"):
        assert all_finite(big)
    assert all_finite(np.zeros(0)) and all_finite(np.ones((3, 2)))
    for bad in (np.nan, np.inf, -np.inf):
        v = np.ones(7)
        v[3] = bad
        assert not all_finite(v)
        assert not all_finite(v.reshape(1, 7))
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = rng.normal(size=(4, 6)) * 10.0 ** rng.integers(-300, 300)
        if rng.random() < 0.5:
            a[rng.integers(4), rng.integers(6)] = rng.choice([np.nan, np.inf, -np.inf])
        with np.errstate(over="ignore"):
            assert all_finite(a) == bool(np.isfinite(a).all())
            assert all_finite(a.ravel()) == bool(np.isfinite(a).all())
