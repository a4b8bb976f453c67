"""Net preparation, step 0: every bus, load, sgen and transformer with a name of its own.

mvmpc names buses, loads, DGs and transformers in its configurations, results and messages, and
pandapower's ``create_*`` leave them unnamed by default. :func:`name_elements` names the unnamed
(``"bus 12"``) and tells apart those sharing a name (``"Busbar (bus 3)"``); the rule and its reason
are in :mod:`mvmpc.network.prepare`, step 0, and ``docs/networks.md``.
"""

from __future__ import annotations

from typing import Any

import pandas as pd

from mvmpc.network.preparation_record import PreparationStep, unique_name

__all__ = ["name_elements"]

#: The tables whose rows step 0 names (a generated name: ``"<table> <index>"``).
_NAMED_TABLES = ("bus", "load", "sgen", "trafo", "trafo3w")


def name_elements(net: Any) -> PreparationStep | None:
    """Step 0, in place: name every unnamed bus, load, sgen and (two- or three-winding)
    transformer, and tell apart those sharing a name (the rule: :mod:`mvmpc.network.prepare`,
    step 0).

    Parameters
    ----------
    net : pandapowerNet
        The net being prepared.

    Returns
    -------
    PreparationStep or None
        What was named; None if every element had a name of its own.
    """
    parts = []
    for table in _NAMED_TABLES:
        df = net.get(table)
        if not isinstance(df, pd.DataFrame) or df.empty:
            continue
        raw = df["name"] if "name" in df else pd.Series(None, index=df.index, dtype=object)
        blank = raw.map(lambda v: not (isinstance(v, str) and v.strip()))
        text = raw.where(~blank, None)
        shared = text.notna() & text.duplicated(keep=False)
        if not (blank.any() or shared.any()):
            continue
        names = text.astype(object).copy()
        taken = set(text[text.notna() & ~shared].astype(str))
        for i in df.index[blank | shared]:
            name = unique_name(f"{text.at[i]} ({table} {i})" if shared.at[i] else f"{table} {i}",
                               taken)
            taken.add(name)
            names.at[i] = name
        df["name"] = names.astype(str)
        what = []
        if blank.any():
            what.append(f"{int(blank.sum())} unnamed")
        if shared.any():
            what.append(f"{int(shared.sum())} sharing a name")
        parts.append(f"{table}: {' and '.join(what)} of {len(df)} named "
                     f"(e.g. {str(names.at[df.index[blank | shared][0]])!r})")
    if not parts:
        return None
    return PreparationStep("names", "configurations, results and messages name buses, loads, "
                           "DGs and transformers: each needs a name of its own", "; ".join(parts))
