"""``write_csv`` writes pandas' own ``to_csv`` bytes (the reference), by its fast path or by
handing the frame to pandas."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mvmpc import csv_files
from mvmpc.csv_files import write_csv


def _pandas_bytes(frame, tmp_path, fmt="%.10g"):
    p = tmp_path / "pandas.csv"
    frame.to_csv(p, index=False, float_format=fmt)
    return p.read_bytes()


def _ours(frame, tmp_path, fmt="%.10g"):
    p = tmp_path / "ours.csv"
    write_csv(frame, p, float_format=fmt)
    return p.read_bytes()


def _numeric_frame(rng):
    n = 50
    x = rng.standard_normal(n) * 10.0 ** rng.integers(-12, 12, n)
    x[[0, 5]] = np.nan
    x[1], x[2], x[3], x[4] = np.inf, -np.inf, -0.0, 0.0
    return pd.DataFrame({
        "t_s": np.arange(n) * 2.0, "v:N1": 1.0 + rng.standard_normal(n) * 1e-3, "wild": x,
        "tap_pos": rng.integers(-6, 7, n), "flag": rng.random(n) > 0.5,
        "u8": rng.integers(0, 255, n).astype(np.uint8), "f32": rng.random(n).astype(np.float32),
        "name, with comma": np.full(n, 1.5), 'quote"d': np.full(n, np.nan),
        # held values, as a resting plant's: each distinct value is formatted once, so the
        # repeats, the two zeros and NaN among them must come out as pandas writes each
        "held": np.tile([1.0 + 1e-12, -0.0, 0.0, np.nan, 1.0, 0.1 + 0.2], n // 6 + 1)[:n],
    })


@pytest.mark.parametrize("fmt", ["%.10g", "%.6g", "%.3f"])
def test_numeric_frames_are_pandas_bytes_by_the_fast_path(tmp_path, fmt):
    frame = _numeric_frame(np.random.default_rng(3))
    assert csv_files._fast_columns(frame, fmt) is not None  # the fast path is the one tested
    assert _ours(frame, tmp_path, fmt) == _pandas_bytes(frame, tmp_path, fmt)


@pytest.mark.parametrize("frame", [
    pd.DataFrame({"run": ["a", "b,c"], "x": [1.0, np.nan]}),  # text
    pd.DataFrame({"x": [1.0, 2.0]}, index=[5, 7]).T.reset_index(drop=True),  # integer header
    pd.DataFrame(np.ones((2, 2)), columns=pd.MultiIndex.from_tuples([("a", "b"), ("a", "c")])),
    pd.DataFrame({"x": pd.Series([1, None], dtype="Int64")}),  # nullable integers
    pd.DataFrame({"x": []}, dtype=float),  # no rows
], ids=["text", "int-header", "multiindex", "nullable", "empty"])
def test_other_frames_go_to_pandas(tmp_path, frame):
    assert csv_files._fast_columns(frame, "%.10g") is None
    assert _ours(frame, tmp_path) == _pandas_bytes(frame, tmp_path)
