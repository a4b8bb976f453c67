"""Read the paper's benchmark tables and our assumptions file shipped with the package.

The CSV files transcribe Tables 2-8 of Farina et al. exactly (decimal points, units in column
names); ``assumptions.toml`` holds what the paper leaves open, each with its reason.
"""

from __future__ import annotations

import tomllib
from functools import cache
from importlib import resources
from typing import Any

import pandas as pd

HOURS: tuple[str, ...] = ("1am", "7am", "1pm", "7pm")
"""The paper's four operating points."""

_TABLES = {
    "dg": "table2_dg.csv",
    "hv_mv_transformer": "table3_hv_mv_transformer.csv",
    "mv_lv_transformer_types": "table4_mv_lv_transformer_types.csv",
    "transformers": "table5_transformers.csv",
    "line_types": "table6_line_types.csv",
    "lines": "table7_lines.csv",
    "loads": "table8_loads.csv",
}


def _data_file(name: str):
    return resources.files("mvmpc.network").joinpath("data", name)


def read_table(key: str) -> pd.DataFrame:
    """Return one of the paper's tables as a fresh DataFrame.

    Parameters
    ----------
    key : str
        One of ``dg`` (Table 2), ``hv_mv_transformer`` (3), ``mv_lv_transformer_types`` (4),
        ``transformers`` (5), ``line_types`` (6), ``lines`` (7), ``loads`` (8).
    """
    if key not in _TABLES:
        raise KeyError(f"unknown benchmark table {key!r}; choose one of {sorted(_TABLES)}")
    with _data_file(_TABLES[key]).open("r", encoding="utf-8") as fh:
        return pd.read_csv(fh, dtype={"name": str, "type": str, "model": str})


@cache
def _assumptions_cached() -> dict[str, Any]:
    with _data_file("assumptions.toml").open("rb") as fh:
        return tomllib.load(fh)


def assumptions() -> dict[str, Any]:
    """The parsed ``assumptions.toml`` (a deep copy, safe to modify)."""
    import copy

    return copy.deepcopy(_assumptions_cached())


def check_hour(hour: str) -> str:
    """Validate an operating-point name and return it.

    Raises
    ------
    ValueError
        If ``hour`` is not one of ``1am``, ``7am``, ``1pm``, ``7pm``.
    """
    if hour not in HOURS:
        raise ValueError(f"unknown operating point {hour!r}; allowed: {', '.join(HOURS)}")
    return hour
