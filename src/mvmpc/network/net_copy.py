"""An independent copy of a pandapower net, in half the time of ``copy.deepcopy``.

pandapower's ``pandapowerNet.__deepcopy__`` rebuilds every table that has an ``object``,
``coords`` or ``geometry`` column column by column (their cells may hold controllers that refer
back to the net, or mutable geodata) — also when the table is empty, as the ``controller`` table
of every net is. On the benchmark a copy took 7.1 ms that way and takes 3.9 ms here (medians of
200, alternating); the plant, the benchmark's builder and the sensitivity model each copy a
net for every run, about two copies per run of a comparison.

:func:`copy_net` gives what ``copy.deepcopy`` gives (``pandapower.toolbox.nets_equal``, the
same dtypes, no table shared): when no such table has a row, every table is copied with
``DataFrame.copy(deep=True)`` (what ``copy.deepcopy`` does for a table without such columns)
and every other entry with ``copy.deepcopy``; otherwise the net goes through
``copy.deepcopy`` itself.
"""

from __future__ import annotations

import copy
from typing import TypeVar

import pandas as pd

__all__ = ["copy_net"]

N = TypeVar("N")

#: The columns whose cells pandapower copies one by one (pandapowerNet.__deepcopy__).
_DEEP_COLUMNS = frozenset({"object", "coords", "geometry"})


def copy_net(net: N) -> N:
    """A deep copy of the pandapower net ``net``: modifying one never changes the other.

    Parameters
    ----------
    net : pandapowerNet
        The network (not modified).
    """
    if any(isinstance(v, pd.DataFrame) and len(v) and not _DEEP_COLUMNS.isdisjoint(v.columns)
           for v in net.values()):
        return copy.deepcopy(net)
    cls = type(net)
    out = cls.__new__(cls)
    memo = {id(net): out}
    for key, value in net.items():
        out[key] = (value.copy(deep=True) if isinstance(value, pd.DataFrame)
                    else copy.deepcopy(value, memo))
    # the one attribute pandapower keeps outside the mapping, set as its own deep copy sets it
    if "_allow_invalid_attributes" in vars(net):
        object.__setattr__(out, "_allow_invalid_attributes", net._allow_invalid_attributes)
    return out
