"""Net preparation, step 5: the elements the plant has no model of its own for, made loads.

pandapower's balanced power flow models a storage unit, a motor and an asymmetric load as a PQ
injection, and a ward as a PQ injection plus a constant-impedance shunt; the plant models loads
(with their voltage dependence) and shunts, so each in-service element becomes the load (and
shunt) pandapower's power flow makes of it, named as the element (:func:`rows_as_loads`). The
rules and their reasons: :mod:`mvmpc.network.prepare`, step 5, and ``docs/networks.md``. An
asymmetric sgen becomes the sgen of its phases' sum (what the balanced power flow takes), a DG
like any other, and an sgen of zero rating at zero P and Q is
dropped (:func:`zero_rated_sgens`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.network.preparation_record import (
    PreparationStep,
    fail,
    in_service,
    number_column,
)

__all__ = ["elements_as_loads", "rows_as_loads", "zero_rated_sgens"]


def rows_as_loads(net: Any, table: str) -> tuple[pd.DataFrame, list[str]]:
    """The rows of ``net[table]`` that step 5 turns into loads, and the loads' names.

    The in-service rows (``in_service`` missing: all; NaN: out of service, as everywhere in the
    preparation), each named as the element, or ``<table> <index>`` when its name is missing or
    blank. :func:`mvmpc.scenarios.simbench_profiles.simbench_year` names the storage units'
    profile columns with it.

    Parameters
    ----------
    net : pandapowerNet
        The net (``net[table]`` may be missing or empty).
    table : str
        ``"storage"``, ``"motor"``, ``"asymmetric_load"``, ``"ward"`` or ``"asymmetric_sgen"``
        (which becomes an sgen of that name).
    """
    df = net.get(table) if hasattr(net, "get") else None
    if not isinstance(df, pd.DataFrame) or df.empty:
        return pd.DataFrame(), []
    kept = df[in_service(df)]
    names = kept.get("name", pd.Series(None, index=kept.index))
    return kept, [_load_name(table, i, n) for i, n in names.items()]


def _load_name(table: str, index: Any, name: Any) -> str:
    return str(name) if isinstance(name, str) and name.strip() else f"{table} {index}"


def _loads_from(net: Any, label: str, table: str, what: str, pq: Any,
                into: str = "load") -> tuple[int, int, float] | None:
    """Replace the in-service rows of ``net[table]`` by loads (``into`` "load") or sgens
    (``into`` "sgen") of the same name (step 5).

    ``pq(rows)`` gives their P and Q (MW, Mvar, pandapower's sign of the element made: a load's
    consumption, an sgen's generation positive) as two Series; ``what`` names one row in
    messages. A load made has the type ``table``, an sgen the row's own ``type``; both keep
    ``sn_mva``. Returns (elements made, rows dropped out of service, total P), or None without
    rows.
    """
    df = net.get(table)
    if not isinstance(df, pd.DataFrame) or df.empty:
        return None
    kept, names = rows_as_loads(net, table)
    target = net[into]
    one = {"load": "a load", "sgen": "an sgen"}[into]
    taken = set(target.name.astype(str)) if "name" in target else set()
    for n in names:
        if n in taken:
            fail(label, f"{what} {n!r} has the name of {one}; {what}s become "
                        f"{into}s of that name (preparation), so give it a name of its own",
                 element=f"{table} {n!r}", fld="name")
        taken.add(n)
    p, q = pq(kept)
    ok = np.isfinite(p.to_numpy(float)) & np.isfinite(q.to_numpy(float))
    if not ok.all():
        k = int(np.flatnonzero(~ok)[0])
        fail(label, f"{what} {names[k]!r}: its P and Q must be finite numbers (MW, Mvar; "
                    f"pandapower's sign of {one})", element=f"{table} {names[k]!r}",
             fld="p_mw")
    if len(kept):
        import pandapower as pp

        sn = number_column(kept, "sn_mva", math.nan).to_numpy(float)
        args = (net, kept.bus.astype(int).to_numpy(), p.to_numpy(float))
        if into == "load":
            pp.create_loads(*args, q_mvar=q.to_numpy(float), name=names, sn_mva=sn, type=table)
        else:
            typ = kept["type"].astype(object).where(kept["type"].notna(), None).tolist() \
                if "type" in kept else None
            pp.create_sgens(*args, q_mvar=q.to_numpy(float), name=names, sn_mva=sn, type=typ)
    net[table] = df.iloc[0:0]
    return len(kept), len(df) - len(kept), float(p.sum())


def _motor_pq(m: pd.DataFrame) -> tuple[pd.Series, pd.Series]:
    """pandapower's PQ of a motor (``build_bus._get_motor_pq``): P = pn_mech / efficiency x
    loading x scaling, Q from cos_phi (scaling is not folded by step 3, so it applies here)."""
    col = number_column
    p = (col(m, "pn_mech_mw", math.nan) / col(m, "efficiency_percent", math.nan) * 100.0
         * col(m, "loading_percent", 100.0) / 100.0 * col(m, "scaling", 1.0))
    cos = number_column(m, "cos_phi", math.nan)
    q = np.sqrt((p / cos) ** 2 - p ** 2)
    return p, q.where(cos <= 1.0)


def _as_loads(net: Any, label: str, table: str, what: str, pq: Any, step: str, reason: str,
              made: str, into: str = "load") -> PreparationStep | None:
    """Step 5 for one table (:func:`_loads_from`), recorded as ``step`` with ``reason``;
    ``made`` is the detail's start, with ``{n}`` (elements made) and ``{p}`` (their total MW)."""
    got = _loads_from(net, label, table, what, pq, into)
    if got is None:
        return None
    n, off, p_sum = got
    detail = made.format(n=n, p=p_sum)
    if off:
        detail += f"; {off} out of service dropped"
    return PreparationStep(step, reason, detail)


def _asymmetric_pq(d: pd.DataFrame) -> tuple[pd.Series, pd.Series]:
    """The three phases' sum x scaling, what pandapower's balanced runpp takes."""
    k = number_column(d, "scaling", 1.0)
    return (sum(number_column(d, f"p_{ph}_mw", 0.0) for ph in "abc") * k,
            sum(number_column(d, f"q_{ph}_mvar", 0.0) for ph in "abc") * k)


def _ward_shunts(net: Any, label: str) -> None:
    """Each in-service ward's constant-impedance part (pz, qz at 1 p.u.) as a shunt of its name;
    its PQ part becomes a load (:func:`_as_loads`)."""
    on, names = rows_as_loads(net, "ward")
    if on.empty:
        return
    pz, qz = number_column(on, "pz_mw", 0.0), number_column(on, "qz_mvar", 0.0)
    if not (np.isfinite(pz.to_numpy(float)).all() and np.isfinite(qz.to_numpy(float)).all()):
        fail(label, "ward: pz_mw and qz_mvar must be finite numbers (MW, Mvar at 1 p.u.)",
             element="ward", fld="pz_mw")
    import pandapower as pp

    buses = on.bus.astype(int).to_numpy()
    pp.create_shunts(net, buses, q_mvar=qz.to_numpy(float), p_mw=pz.to_numpy(float),
                     vn_kv=net.bus.vn_kv.loc[buses].to_numpy(float), name=names)


def elements_as_loads(net: Any, label: str) -> list[PreparationStep | None]:
    """Step 5's conversions, in place: storage units, motors, asymmetric loads and wards made
    loads (wards and shunts), asymmetric sgens made sgens.

    Parameters
    ----------
    net : pandapowerNet
        The net being prepared.
    label : str
        How messages name the net.

    Returns
    -------
    list of PreparationStep or None
        One entry per table, None where the table had no rows.

    Raises
    ------
    NetworkFileError
        An element named like the load (sgen) it becomes, or with a P or Q that is not a finite
        number.
    """
    steps = [
        _as_loads(net, label, "storage", "storage unit",
                  lambda d: (number_column(d, "p_mw", 0.0), number_column(d, "q_mvar", 0.0)),
                  "storage_as_loads", "the plant models no storage: a storage unit is a PQ "
                  "injection in pandapower's power flow, a load of its scheduled P and Q here",
                  "{n} storage unit(s) made loads at their scheduled P and Q ({p:+.4g} MW in "
                  "all, consumption positive)"),
        _as_loads(net, label, "motor", "motor", _motor_pq, "motors_as_loads",
                  "pandapower's power flow models a motor as a PQ load (P from its mechanical "
                  "rating, efficiency and loading, Q from cos phi); so does the plant, with the "
                  "loads' voltage dependence",
                  "{n} motor(s) made loads of pandapower's P and Q ({p:.4g} MW in all)"),
        _as_loads(net, label, "asymmetric_load", "asymmetric load", _asymmetric_pq,
                  "asymmetric_loads_as_loads", "the plant is a balanced (positive-sequence) "
                  "model, like pandapower's runpp, which takes an asymmetric load as the sum of "
                  "its phases",
                  "{n} asymmetric load(s) made loads of their three phases' sum ({p:.4g} MW in "
                  "all)"),
    ]
    _ward_shunts(net, label)
    steps.append(_as_loads(
        net, label, "ward", "ward",
        lambda d: (number_column(d, "ps_mw", 0.0), number_column(d, "qs_mvar", 0.0)),
        "wards_as_loads_and_shunts", "pandapower models a ward as a PQ load plus a "
        "constant-impedance shunt; so does the plant",
        "{n} ward(s) made a load (ps, qs) and a shunt (pz, qz at 1 p.u.) each"))
    steps.append(_as_loads(
        net, label, "asymmetric_sgen", "asymmetric sgen", _asymmetric_pq,
        "asymmetric_sgens_as_sgens", "the plant is a balanced model, like pandapower's runpp, "
        "which takes an asymmetric sgen as the sum of its phases",
        "{n} made sgens of their three phases' sum ({p:.4g} MW in all)", into="sgen"))
    return steps


def zero_rated_sgens(net: Any) -> PreparationStep | None:
    """Drop every sgen of zero rating (``sn_mva`` 0) at zero P and Q, in place.

    Parameters
    ----------
    net : pandapowerNet
        The net being prepared.

    Returns
    -------
    PreparationStep or None
        What was dropped; None if there was nothing to drop.
    """
    sg = net.sgen
    if sg.empty or "sn_mva" not in sg:
        return None
    sn = pd.to_numeric(sg.sn_mva, errors="coerce")
    p = pd.to_numeric(sg.p_mw, errors="coerce")
    q = pd.to_numeric(sg.q_mvar, errors="coerce")
    idle = sg.index[(sn == 0.0) & (p == 0.0) & (q == 0.0)]
    if not len(idle):
        return None
    names = [repr(str(n)) for n in sg.name.loc[idle[:5]]]
    more = f" and {len(idle) - 5} more" if len(idle) > 5 else ""
    net.sgen = sg.drop(index=idle)
    return PreparationStep(
        "zero_rated_sgens", "an sgen of zero rating at zero P and Q carries nothing, and a "
                            "machine of no size has no per-unit base",
        f"dropped {len(idle)}: {', '.join(names)}{more}")

