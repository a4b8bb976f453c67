"""Writing result tables as CSV: the bytes of pandas' ``to_csv``, several times faster.

``DataFrame.to_csv(float_format=...)`` formats every float cell through a chain of Python
calls (about 3.5 µs a cell): the 801 x 75 time series of one closed-loop run took 0.2 s to
write, 2.6 s of a reproduction's twelve runs. :func:`write_csv` formats the cells itself, for
frames whose columns are all numbers or booleans under a plain header; any other frame (text or
object columns, a multi-level header, non-default options) goes to ``to_csv`` itself. The tests
hold the two to the same bytes, NaN, infinities, signed zeros and integer columns included.

What makes it fast: each distinct value of a float column is formatted once, with one ``%`` (a
time series repeats its values: a resting plant, held setpoints and taps; two thirds of a
comparison's cells are repeats), the values told apart by their bits so that ``-0.0`` stays
``-0``; and the rows are joined with commas, not passed through the ``csv`` module, which is
safe because no cell of such a frame (a number, an empty NaN, True or False) can hold a comma,
a quote or a line break. Only the header, whose names can, is written by ``csv``.
"""

from __future__ import annotations

import csv
import io
import os
from typing import Any

import numpy as np

__all__ = ["write_csv"]


def write_csv(frame: Any, path: str | os.PathLike, *, float_format: str = "%.10g") -> None:
    """``frame.to_csv(path, index=False, float_format=float_format)``, byte for byte.

    Parameters
    ----------
    frame : pandas.DataFrame
        The table; written without its index. NaN cells are written empty.
    path : str or path-like
        The file (overwritten).
    float_format : str, default ``"%.10g"``
        ``%``-format of the float cells.
    """
    columns = _fast_columns(frame, float_format)
    if columns is None:
        frame.to_csv(path, index=False, float_format=float_format)
        return
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([str(c) for c in frame.columns])
    buf.write("".join([",".join(row) + "\n" for row in zip(*columns, strict=True)]))
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(buf.getvalue())


def _fast_columns(frame: Any, float_format: str) -> list[list[str]] | None:
    """Each column's cells as pandas would write them, or None when the frame is not all
    floats, integers and booleans under a one-level header of strings."""
    if frame.columns.nlevels != 1 or not all(isinstance(c, str) for c in frame.columns):
        return None
    if len(frame.columns) == 0 or len(frame) == 0:
        return None
    out = []
    for _, col in frame.items():
        if not isinstance(col.dtype, np.dtype):  # pandas' extension types (nullable, ...)
            return None
        v = col.to_numpy()
        kind = v.dtype.kind
        if kind == "f":
            out.append(_formatted(v, float_format))
        elif kind in "iu":
            out.append([str(x) for x in v.tolist()])
        elif kind == "b":
            out.append(["True" if x else "False" for x in v.tolist()])
        else:
            return None
    return out


def _formatted(v: np.ndarray, float_format: str) -> list[str]:
    """``float_format % x`` of each value of ``v``, NaN as an empty cell: each distinct value
    (by its bits: ``-0.0`` is not ``0.0``) formatted once."""
    bits = np.ascontiguousarray(v, dtype=np.float64).view(np.int64)
    distinct, where = np.unique(bits, return_inverse=True)
    values = distinct.view(np.float64)
    text = np.array(list(map(float_format.__mod__, values.tolist())), dtype=object)
    text[np.isnan(values)] = ""
    return text[where.ravel()].tolist()
