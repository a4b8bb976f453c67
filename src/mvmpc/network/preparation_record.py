"""What net preparation records, and the small rules its steps share.

:class:`PreparationStep` is one step applied to a net (listed in ``compare.json`` under
``network.auto.preparation``), :class:`PreparedNet` the prepared net with its steps. The steps
themselves are in :mod:`mvmpc.network.prepare` and :mod:`mvmpc.network.element_loads`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import pandas as pd

from mvmpc.network.io import NetworkFileError

__all__ = ["PreparationStep", "PreparedNet", "bus_names", "fail", "in_service", "number_column",
           "unique_name"]


@dataclass(frozen=True)
class PreparationStep:
    """One preparation step applied to a net.

    Attributes
    ----------
    name : str
        Short key (``"bus_bus_switches"``, ``"scaling"``, ...).
    reason : str
        Why the step exists (one sentence, the same for every net).
    detail : str
        What it did on this net.
    """

    name: str
    reason: str
    detail: str

    def as_dict(self) -> dict[str, str]:
        """JSON-ready form."""
        return {"step": self.name, "reason": self.reason, "detail": self.detail}


@dataclass(frozen=True)
class PreparedNet:
    """A prepared net and the steps that made it.

    Attributes
    ----------
    net : pandapowerNet
        The prepared copy (the input is not modified).
    steps : tuple of PreparationStep
        The steps that changed something, in order.
    fused_buses : dict
        Name of each bus fused away (step 7) -> name of the bus it became.
    """

    net: Any
    steps: tuple[PreparationStep, ...]
    fused_buses: dict[str, str]

    def record(self) -> list[dict[str, str]]:
        """The steps as JSON-ready data."""
        return [s.as_dict() for s in self.steps]


def fail(label: str, msg: str, element: str | None = None, fld: str | None = None):
    """Raise the preparation's one-line :class:`~mvmpc.network.io.NetworkFileError`.

    Parameters
    ----------
    label : str
        How the message names the net (the ``--net`` argument).
    msg : str
        The cause and what to try.
    element : str, optional
        The element at fault (``"ext_grid"``, ``"storage 'B1'"``, ...).
    fld : str, optional
        Its field at fault.
    """
    raise NetworkFileError(f"{label}: {msg}", path=label, element=element, field=fld)


def bus_names(net: Any, buses: Sequence[int], n: int = 5) -> str:
    """The first ``n`` of ``buses`` by name, for messages (``'a', 'b' and 3 more``).

    Parameters
    ----------
    net : pandapowerNet
        The net the buses are in.
    buses : sequence of int
        Bus indices.
    n : int
        How many to name.
    """
    names = [repr(str(net.bus.name.get(b, f"index {b}"))) for b in list(buses)[:n]]
    more = len(buses) - n
    return ", ".join(names) + (f" and {more} more" if more > 0 else "")


def in_service(df: pd.DataFrame) -> pd.Series:
    """Which rows are in service: all without an ``in_service`` column, none where it is NaN.

    Parameters
    ----------
    df : pandas.DataFrame
        An element table.
    """
    if "in_service" not in df:
        return pd.Series(True, index=df.index)
    return df.in_service.fillna(False).astype(bool)


def number_column(df: pd.DataFrame, col: str, default: float) -> pd.Series:
    """``df[col]`` as floats (anything not a number: NaN), or ``default`` on every row when the
    table has no such column.

    Parameters
    ----------
    df : pandas.DataFrame
        An element table.
    col : str
        The column.
    default : float
        The value of a missing column.
    """
    return pd.to_numeric(df[col], errors="coerce").astype(float) if col in df else \
        pd.Series(default, index=df.index, dtype=float)


def unique_name(want: str, taken: set[str]) -> str:
    """``want``, or ``"<want> #2"``, ``"#3"``, ... if that is in ``taken`` (not added to it).

    Parameters
    ----------
    want : str
        The name wanted.
    taken : set of str
        The names in use.
    """
    name, k = want, 1
    while name in taken:
        k += 1
        name = f"{want} #{k}"
    return name
