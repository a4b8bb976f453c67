"""Net preparation: the one place where a net as its package ships it becomes a net mvmpc runs.

Public MV nets (SimBench, ``pandapower.networks.mv_oberrhein``, a user's pandapower JSON) carry
modelling conventions the plant, the identification and the OPF do not share. :func:`prepare_net`
handles each of them here, in this order, and records what it did on the net at hand
(:class:`PreparationStep`, listed in ``compare.json`` under ``network.auto.preparation``). The
reasons are repeated in ``docs/networks.md`` ("Net preparation").

0. **Names** (:func:`mvmpc.network.naming.name_elements`): mvmpc names buses, loads, DGs and
   transformers in its configurations, results and messages, and pandapower's ``create_*`` leave
   them unnamed by default. Every bus, load, sgen and (two- or three-winding) transformer
   without a name (missing, NaN, blank) is named ``"<table> <index>"`` (``"bus 12"``), and every
   member of a group sharing one name gets its index appended (``"Busbar (bus 3)"``, ``"Busbar
   (bus 17)"``): a configuration could not say which one it meant. A generated name that is
   taken gets a suffix. Named, unique elements are left as they are (SimBench, mv_oberrhein, the
   benchmark). **Controllers**: pandapower controllers in ``net.controller`` (a
   ``DiscreteTapControl``, a ``ConstControl`` of a time series) belong to pandapower's own
   control loop and are not run: in mvmpc the strategies compared are the control (the
   conventional tap relay is the ``relay`` strategy). They are dropped and listed
   (:func:`drop_controllers`), never run in silence nor ignored in silence.
1. **Substations** (``:subK`` in the source, :func:`select_substation`): every in-service
   external grid is a slack of the plant, one per HV/MV substation (mv_oberrhein has two), each
   supplying the part of the net connected to it. With ``:subK`` only the part connected
   (through in-service, closed branches) to the K-th external grid is kept and the rest dropped,
   as pandapower's ``mv_oberrhein(separation_by_sub=True)`` does. Several external grids inside
   one connected part (meshed substations) are an error: the per-substation OLTC control needs
   each substation to supply feeders of its own.
2. **Study case** (``@CASE`` in the source, :func:`apply_study_case`): SimBench's
   ``net.loadcases`` row applied once: every load's P by ``pload`` and Q by ``qload``, every sgen
   by ``Wind_p`` (type containing "Wind" or "WP"), ``PV_p`` (type containing "PV") or ``RES_p``
   (the others), the external grid's voltage set to ``Slack_vm``, the rule of
   ``simbench.get_absolute_values(net, profiles_instead_of_study_cases=False)``.
3. **Scaling folded in**: every load's and sgen's ``p_mw`` and ``q_mvar`` multiplied by its
   ``scaling``, then ``scaling = 1``. pandapower's power flow multiplies by ``scaling``; code that
   sets a power factor or a Q must divide by it, which is 0/0 for mv_oberrhein's default
   scenario 'load' (every sgen at scaling 0). Folded once here, nothing downstream divides by it.
   Ratings (``sn_mva``) are installed capacity and are not scaled.
4. **Out-of-service buses dropped** with the elements attached to them: they carry nothing, and
   pandapower's internal model leaves them out of its admittance matrix.
5. **Elements the plant has no model of its own for**
   (:mod:`mvmpc.network.element_loads`): every in-service storage unit (SimBench's home PV
   batteries of the ``--1-``/``--2-`` scenarios) becomes a load at its bus
   with its scheduled ``p_mw`` and ``q_mvar`` (pandapower's sign, consumption positive: a
   discharging battery is a negative load), named as the storage unit: pandapower's power flow
   models a storage unit as exactly that (a PQ injection), and so does the plant, with the loads'
   voltage dependence; charge limits are not modelled (a scheduled P, not a state of charge).
   Out-of-service storage units are dropped. Every in-service motor becomes the PQ load
   pandapower's power flow makes of it (``pn_mech_mw`` / efficiency x loading x ``scaling``, Q
   from ``cos_phi``), named as the motor; every asymmetric load the load of its three phases'
   sum (the plant is balanced, as pandapower's ``runpp``, which sums them too), every asymmetric
   sgen likewise an sgen; every ward a
   load of its ``ps_mw``, ``qs_mvar`` and a shunt of its ``pz_mw``, ``qz_mvar`` (pandapower's
   model of a ward). An sgen with a zero rating (``sn_mva`` 0) at zero
   P and Q is dropped (SimBench ``1-MV-comm--1-``/``--2-`` ship one): a DG of no size carries
   nothing, and the plant cannot give it a machine base.
   Every in-service three-winding transformer becomes its star equivalent, three two-winding
   transformers and a star-point bus, pandapower's own model of it
   (:mod:`mvmpc.network.three_winding`).
6. **Numeric limit columns**: object-dtype columns holding only numbers and NaN (SimBench's
   ``min_p_mw``, ``max_q_mvar``, ... of sgens, loads and external grids, ``max_loading_percent``
   ...) become float: pandapower's ``runopp`` calls ``isnan`` on them ("ufunc 'isnan' not
   supported for the input types").
7. **Bus-bus switches**: each closed one (impedance ``z_ohm`` 0 or missing) fuses its two buses
   into one (pandapower's own power flow does the same internally), the bus that survives being
   the external grid's, else the lower index; each open one is removed (it connects nothing). A
   closed one with ``z_ohm > 0`` is kept: pandapower's power flow makes it a branch (R and X from
   ``z_ohm`` and ``switch_rx_ratio``), and the plant takes pandapower's admittance matrix.
   Loads, DGs, lines and transformers of a fused bus move to the surviving bus; the fused bus's
   name is gone (listed in the step).
8. **Tap changer type**: a transformer with a usable ratio tap changer (``tap_step_percent > 0``,
   ``tap_min < tap_max``, no ``tap_step_degree``) but no ``tap_changer_type`` gets "Ratio".
   pandapower >= 3 ignores the tap position of a transformer without a type, and SimBench's data
   (written for pandapower 2, where a tap was a ratio tap unless flagged a phase shifter) has none:
   as shipped, a SimBench transformer at tap -1 (1-MV-urban) is computed at tap 0. Here the tap is
   what the data says; at tap 0 nothing changes. A missing ``tap_dependency_table`` column
   (pandapower 3's, absent from mv_oberrhein) is added as False, what pandapower assumes.
9. **Parallel transformers**: in-service transformers between the same two buses (after step 7),
   not opened by a switch and with identical data (every electrical and tap column, tap position
   included) become one transformer with ``parallel`` = their number: SimBench's twin HV/MV
   transformers behind bus-bus switches. pandapower models ``parallel = n`` as n identical units
   in parallel (the admittance matrix is the same), and a tap command on the merged transformer
   moves both units together, which is how twin transformers of one substation are operated (one
   OLTC group); tapping one against its twin would drive a circulating current. Parallel
   transformers whose data differ are kept (the OLTC choice then asks which to control).
10. **Phase shifts**: a transformer group's shift (Dyn5/YNd5: 150 degrees, every SimBench MV
   grid and mv_oberrhein) that no loop of the net closes over (checked: the angle offsets
   propagated from the slack agree on every branch) only rotates every angle behind it, so it
   is set to 0: voltage magnitudes and every branch flow are unchanged (to rounding; the tests
   compare with ``runpp`` on the shipped net), the bus angles differ by the shift. pandapower's
   OPF (PIPS) does not converge on a SimBench MV grid with the shift and does at once without
   it; mvmpc's controllers use magnitudes only. A shift that a loop closes over is kept, and
   every power flow still starts from a solution that carries it
   (:func:`mvmpc.network.arrays.ybus_of` from pandapower's DC start, 16 Newton iterations
   from a flat start otherwise; :class:`mvmpc.network.powerflow.FactorisedNetwork` from the
   no-load solution).
11. **Islands** (:func:`check_connected`, after validation): an in-service bus that no
    in-service, closed branch connects to the external grid is an error naming the buses (the
    plant needs one connected net).

Every problem raises :class:`~mvmpc.network.io.NetworkFileError`: one line naming the net, the
cause and what to try.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.network.element_loads import elements_as_loads, zero_rated_sgens
from mvmpc.network.io import check_tables
from mvmpc.network.naming import name_elements
from mvmpc.network.net_copy import copy_net
from mvmpc.network.preparation_record import (
    PreparationStep,
    PreparedNet,
    bus_names,
    fail,
    in_service,
)
from mvmpc.network.three_winding import trafo3w_as_trafos
from mvmpc.network.topology import closed_branches

__all__ = [
    "NUMERIC_LIMIT_COLUMNS",
    "PreparationStep",
    "PreparedNet",
    "apply_study_case",
    "check_connected",
    "drop_controllers",
    "prepare_net",
    "select_substation",
    "study_case_factors",
]

#: Columns step 6 converts to float when they are object-dtype and hold only numbers and NaN.
NUMERIC_LIMIT_COLUMNS = ("min_p_mw", "max_p_mw", "min_q_mvar", "max_q_mvar", "min_vm_pu",
                         "max_vm_pu", "max_loading_percent", "max_i_ka", "p_disp_mw", "sn_mva",
                         "slack_weight", "rx_max", "rx_min", "s_sc_max_mva", "s_sc_min_mva")

#: Transformer columns that must agree for two parallel transformers to be merged (step 9).
_TRAFO_DATA = ("sn_mva", "vn_hv_kv", "vn_lv_kv", "vk_percent", "vkr_percent", "pfe_kw",
               "i0_percent", "shift_degree", "tap_side", "tap_neutral", "tap_min", "tap_max",
               "tap_step_percent", "tap_step_degree", "tap_pos", "tap_changer_type", "df")


# ------------------------------------------------------------------------ 0. controllers
def drop_controllers(net: Any) -> PreparationStep | None:
    """Step 0, in place: drop pandapower's controllers (``net.controller``), listing them.

    Parameters
    ----------
    net : pandapowerNet
        The net being prepared.

    Returns
    -------
    PreparationStep or None
        The controllers dropped; None if the net has none.
    """
    ctrl = net.get("controller")
    if not isinstance(ctrl, pd.DataFrame) or ctrl.empty:
        return None
    on = in_service(ctrl)
    what = [str(o) for o in ctrl["object"][on]] if "object" in ctrl else []
    net.controller = ctrl.iloc[0:0]
    listed = ", ".join(what[:4]) + (f" and {len(what) - 4} more" if len(what) > 4 else "")
    detail = f"{int(on.sum())} in service dropped" + (f": {listed}" if listed else "")
    if len(ctrl) > int(on.sum()):
        detail += f"; {len(ctrl) - int(on.sum())} out of service"
    return PreparationStep("controllers", "pandapower's controllers belong to its own control "
                           "loop; in mvmpc the compared strategies are the control (the tap "
                           "relay is the 'relay' strategy): not run", detail)


# ------------------------------------------------------------------------ 1. substation
def _graph_component(net: Any, bus: int) -> set[int]:
    import pandapower.topology as top

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = top.create_nxgraph(net, respect_switches=True, include_out_of_service=False)
    return {int(b) for b in top.connected_component(g, int(bus))}


def select_substation(net: Any, k: int, label: str) -> tuple[Any, PreparationStep]:
    """Keep the part of ``net`` connected to its ``k``-th in-service external grid (step 1).

    Parameters
    ----------
    net : pandapowerNet
        Modified in place.
    k : int
        Position of the external grid among the in-service ones, in table order (0-based).
    label : str
        How messages name the net.

    Raises
    ------
    NetworkFileError
        ``k`` out of range, or that part holds several external grids.
    """
    eg = net.ext_grid[in_service(net.ext_grid)]
    if not 0 <= k < len(eg):
        fail(label, f"substation {k} requested (:sub{k}) but the net has {len(eg)} in-service "
                    f"external grid(s): use :sub0"
                    + (f" to :sub{len(eg) - 1}" if len(eg) > 1 else ""), element="ext_grid")
    row = eg.iloc[k]
    keep = _graph_component(net, int(row.bus))
    others = [int(b) for b in eg.bus if int(b) in keep and int(b) != int(row.bus)]
    if others:
        fail(label, f"external grid {k} ({str(row.get('name', ''))!r}) shares its part of the "
                    f"net with {len(others)} other external grid(s) (at "
                    f"{bus_names(net, others)}): meshed substations are not supported yet; "
                    "open the switches between them", element="ext_grid")
    drop = sorted(set(net.bus.index.astype(int)) - keep)
    import pandapower.toolbox as tb

    n_before = (len(net.bus), len(net.load), len(net.sgen))
    if drop:
        tb.drop_buses(net, drop, drop_elements=True)
    detail = (f"kept external grid {k} ({str(row.get('name', ''))!r} at bus "
              f"{str(net.bus.at[int(row.bus), 'name'])!r}) and the part it supplies: "
              f"{len(net.bus)} of {n_before[0]} buses, {len(net.load)} of {n_before[1]} loads, "
              f"{len(net.sgen)} of {n_before[2]} sgens")
    return net, PreparationStep(
        "substation", "one substation selected with the feeders it supplies (:subK)", detail)


def _check_slack(net: Any, label: str, base_label: str) -> None:
    eg = net.ext_grid[in_service(net.ext_grid)]
    if len(eg) == 0:
        fail(label, "no usable slack: the net has no in-service external grid (ext_grid); "
                    "add one at the HV side of the HV/MV transformer (pandapower.create_ext_grid)",
             element="ext_grid")
    buses = []
    for bus in eg.bus:
        try:
            bus_i = int(bus)
        except (TypeError, ValueError):
            return  # validate_net names an unknown bus
        if bus_i in net.bus.index and not bool(in_service(net.bus).get(bus_i, True)):
            fail(label, f"no usable slack: the external grid is at bus "
                        f"{str(net.bus.at[bus_i, 'name'])!r}, which is out of service; put the "
                        "bus in service or move the external grid", element="ext_grid")
        buses.append(bus_i)
    if len(set(buses)) != len(buses):
        fail(label, "two in-service external grids at one bus; keep one", element="ext_grid")
    if len(buses) > 1 and all(b in net.bus.index for b in buses):
        seen: set[int] = set()
        for b in buses:
            if b in seen:
                part = _graph_component(net, b)
                shared = [x for x in buses if x in part]
                fail(label, f"external grids at {bus_names(net, shared)} share one connected "
                            "part of the net (meshed substations): each substation must supply "
                            "feeders of its own; open the switches between them, or keep one "
                            f"substation with {base_label}:sub0 (or :sub1, ...)",
                     element="ext_grid")
            seen |= _graph_component(net, b)


# ------------------------------------------------------------------------ 2. study case
def study_case_factors(net: Any, case: str, label: str) -> dict[str, Any]:
    """The factors of SimBench study case ``case`` for ``net`` (step 2's rule).

    Parameters
    ----------
    net : pandapowerNet
        The network, with ``net.loadcases``.
    case : str
        The SimBench study case.
    label : str
        How messages name the net (e.g. its file).

    Returns
    -------
    dict
        ``load_p``, ``load_q`` (float), ``sgen`` (numpy array, one factor per sgen row in table
        order), ``slack_vm_pu`` (float or None).

    Raises
    ------
    NetworkFileError
        The net has no study cases, or not this one.
    """
    lc = net.get("loadcases") if hasattr(net, "get") else None
    if not isinstance(lc, pd.DataFrame) or lc.empty:
        fail(label, f"study case {case!r} requested (@{case}) but the net has no study cases "
                    "(net.loadcases, shipped with SimBench nets); drop the @ part")
    if case not in lc.index:
        fail(label, f"unknown study case {case!r}; this net's study cases: "
                    f"{', '.join(map(str, lc.index))}")
    row = lc.loc[case]
    typ = net.sgen.type.astype(str) if "type" in net.sgen else pd.Series("", index=net.sgen.index)
    wind = typ.str.contains("Wind") | typ.str.contains("WP")
    pv = typ.str.contains("PV") & ~wind
    f = np.where(wind, float(row["Wind_p"]), np.where(pv, float(row["PV_p"]),
                                                      float(row["RES_p"])))
    vm = float(row["Slack_vm"]) if "Slack_vm" in row and pd.notna(row["Slack_vm"]) else None
    return {"load_p": float(row["pload"]), "load_q": float(row["qload"]), "sgen": f,
            "slack_vm_pu": vm}


def apply_study_case(net: Any, case: str, label: str) -> PreparationStep:
    """Apply study case ``case`` of ``net.loadcases`` to ``net`` in place (step 2).

    Parameters
    ----------
    net : pandapowerNet
        Modified in place.
    case : str
        The SimBench study case, a row of ``net.loadcases``.
    label : str
        How messages name the net (e.g. its file).
    """
    f = study_case_factors(net, case, label)
    net.load["p_mw"] = net.load.p_mw.astype(float) * f["load_p"]
    net.load["q_mvar"] = net.load.q_mvar.astype(float) * f["load_q"]
    net.sgen["p_mw"] = net.sgen.p_mw.astype(float) * f["sgen"]
    net.sgen["q_mvar"] = net.sgen.q_mvar.astype(float) * f["sgen"]
    vm = ""
    if f["slack_vm_pu"] is not None:
        net.ext_grid["vm_pu"] = f["slack_vm_pu"]
        vm = f", external grid at {f['slack_vm_pu']:g} p.u."
    return PreparationStep(
        "study_case", "a SimBench study case is an operating point defined by factors on the "
                      "reference powers (net.loadcases)",
        f"study case {case!r}: loads P x {f['load_p']:g}, Q x {f['load_q']:g}; sgens x "
        f"{', '.join(f'{v:g}' for v in sorted(set(f['sgen'].tolist())))} by type{vm}")


# ------------------------------------------------------------------------ 3.-6.
def _fold_scaling(net: Any) -> PreparationStep | None:
    parts = []
    for table in ("load", "sgen", "storage"):
        df = net.get(table)
        if not isinstance(df, pd.DataFrame) or "scaling" not in df or df.empty:
            continue
        s = pd.to_numeric(df.scaling, errors="coerce").astype(float)
        odd = s != 1.0
        if not odd.any():
            continue
        for col in ("p_mw", "q_mvar"):
            if col in df:
                df[col] = pd.to_numeric(df[col], errors="coerce").astype(float) * s
        df["scaling"] = 1.0
        vals = sorted({float(v) for v in s[odd] if math.isfinite(v)})
        parts.append(f"{table}: {int(odd.sum())} of {len(df)} at scaling "
                     f"{', '.join(f'{v:g}' for v in vals[:4])}{' ...' if len(vals) > 4 else ''}")
    if not parts:
        return None
    return PreparationStep(
        "scaling", "p_mw and q_mvar times scaling, then scaling = 1: nothing downstream divides "
                   "by scaling (mv_oberrhein's scenario 'load' has every sgen at scaling 0)",
        "; ".join(parts))


def _drop_out_of_service_buses(net: Any) -> PreparationStep | None:
    off = net.bus.index[~in_service(net.bus)]
    if not len(off):
        return None
    import pandapower.toolbox as tb

    names = bus_names(net, [int(b) for b in off])
    tb.drop_buses(net, [int(b) for b in off], drop_elements=True)
    return PreparationStep("out_of_service_buses", "out-of-service buses carry nothing and are "
                           "not in pandapower's admittance matrix",
                           f"dropped {len(off)} with their elements: {names}")



def _numeric_columns(net: Any) -> PreparationStep | None:
    done = []
    for table in ("bus", "load", "sgen", "ext_grid", "line", "trafo", "gen", "storage", "shunt"):
        df = net.get(table)
        if not isinstance(df, pd.DataFrame):
            continue
        for col in NUMERIC_LIMIT_COLUMNS:
            if col not in df or df[col].dtype != object:
                continue
            vals = df[col]
            ok = all(v is None or (isinstance(v, int | float | np.integer | np.floating)
                                   and not isinstance(v, bool | np.bool_)) for v in vals)
            if ok:
                df[col] = pd.to_numeric(vals, errors="coerce").astype(float)
                done.append(f"{table}.{col}")
    if not done:
        return None
    return PreparationStep("numeric_columns", "object-dtype limit columns (numbers and NaN) made "
                           "float: pandapower's runopp calls isnan on them",
                           ", ".join(done))


# ------------------------------------------------------------------------ 7. bus-bus switches
def _bus_bus_switches(net: Any, label: str) -> tuple[PreparationStep | None, dict[str, str]]:
    sw = net.get("switch")
    if not isinstance(sw, pd.DataFrame) or sw.empty or "et" not in sw:
        return None, {}
    bb = sw[sw.et == "b"]
    if bb.empty:
        return None, {}
    closed = bb.closed.fillna(False).astype(bool) if "closed" in bb else pd.Series(True, bb.index)
    z = pd.to_numeric(bb.z_ohm, errors="coerce").fillna(0.0) if "z_ohm" in bb else \
        pd.Series(0.0, index=bb.index)
    # a closed switch with an impedance is a branch of pandapower's admittance matrix (R and X
    # from z_ohm and the power flow's switch_rx_ratio): kept, as a line of the topology
    branch = closed & (z > 0)
    closed = closed & ~branch
    slack = {int(b) for b in net.ext_grid.bus[in_service(net.ext_grid)]}
    parent: dict[int, int] = {}

    def root(b: int) -> int:
        while parent.get(b, b) != b:
            b = parent[b]
        return b

    def key(b: int) -> tuple[int, int]:
        return (0 if b in slack else 1, b)

    for i in bb.index[closed]:
        a, b = root(int(bb.at[i, "bus"])), root(int(bb.at[i, "element"]))
        if a != b:
            keep, gone = (a, b) if key(a) < key(b) else (b, a)
            parent[gone] = keep
    fused: dict[str, str] = {}
    groups: dict[int, list[int]] = {}
    for b in list(parent):
        r = root(b)
        if r != b:
            groups.setdefault(r, []).append(b)
    import pandapower.toolbox as tb

    n_open = int((~closed & ~branch).sum())
    net.switch = sw.drop(index=bb.index[~branch])
    for keep, gone in groups.items():
        for g in gone:
            fused[str(net.bus.at[g, "name"])] = str(net.bus.at[keep, "name"])
        tb.fuse_buses(net, keep, gone)
    detail = (f"{int(closed.sum())} closed: {len(fused)} buses fused "
              f"({', '.join(f'{a!r} -> {b!r}' for a, b in list(fused.items())[:6])}"
              f"{' ...' if len(fused) > 6 else ''}); {n_open} open: removed")
    if branch.any():
        detail += f"; {int(branch.sum())} closed with an impedance (z_ohm > 0): kept as branches"
    return PreparationStep("bus_bus_switches", "closed bus-bus switches fuse their buses (as "
                           "pandapower's own power flow does; one with an impedance is a branch "
                           "there, and here); open ones connect nothing", detail), fused


# ------------------------------------------------------------------------ 8.-10. transformers
def _num(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _ratio_tap_type(net: Any) -> PreparationStep | None:
    t = net.trafo
    if t.empty or "tap_pos" not in t:
        return None
    if "tap_dependency_table" not in t:  # a pandapower 3 column older nets lack (it warns)
        t["tap_dependency_table"] = False
    if "tap_changer_type" not in t:
        t["tap_changer_type"] = None
    fixed = []
    for i in t.index:
        typ = t.at[i, "tap_changer_type"]
        if isinstance(typ, str) and typ:
            continue
        step, lo, hi = (_num(t.at[i, c]) if c in t else math.nan
                        for c in ("tap_step_percent", "tap_min", "tap_max"))
        deg = _num(t.at[i, "tap_step_degree"]) if "tap_step_degree" in t else math.nan
        if math.isfinite(step) and step > 0 and math.isfinite(lo) and math.isfinite(hi) \
                and lo < hi and not (math.isfinite(deg) and deg != 0):
            t["tap_changer_type"] = t.tap_changer_type.astype(object)
            t.at[i, "tap_changer_type"] = "Ratio"
            fixed.append(f"{str(t.at[i, 'name'])!r} (tap {_num(t.at[i, 'tap_pos']):g})")
    if not fixed:
        return None
    return PreparationStep("tap_changer_type", "a ratio tap changer without tap_changer_type is "
                           "ignored by pandapower >= 3 (SimBench's data predates the column): "
                           "typed 'Ratio' so its tap position counts",
                           ", ".join(fixed))


def _opened_trafos(net: Any) -> set[int]:
    sw = net.get("switch")
    if not isinstance(sw, pd.DataFrame) or sw.empty:
        return set()
    t = sw[(sw.et == "t") & ~sw.closed.fillna(False).astype(bool)]
    return {int(e) for e in t.element}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    fa, fb = _num(a), _num(b)
    if math.isnan(fa) and math.isnan(fb):
        return True
    return fa == fb


def _parallel_transformers(net: Any) -> PreparationStep | None:
    t = net.trafo
    if len(t) < 2:
        return None
    opened = _opened_trafos(net)
    cand = t[in_service(t) & ~t.index.isin(list(opened))]
    merged, kept_apart = [], []
    for (_hv, _lv), grp in cand.groupby(["hv_bus", "lv_bus"]):
        if len(grp) < 2:
            continue
        first = grp.index[0]
        cols = [c for c in _TRAFO_DATA if c in t]
        differ = [c for c in cols if not all(_same(t.at[first, c], t.at[j, c])
                                             for j in grp.index[1:])]
        names = [str(t.at[j, "name"]) for j in grp.index]
        if differ:
            kept_apart.append(f"{' + '.join(map(repr, names))} differ in {', '.join(differ)}")
            continue
        par = sum(int(_num(t.at[j, "parallel"])) if "parallel" in t and math.isfinite(
            _num(t.at[j, "parallel"])) else 1 for j in grp.index)
        rest = list(grp.index[1:])
        t.at[first, "parallel"] = par
        net.trafo = t = t.drop(index=rest)
        sw = net.get("switch")
        if isinstance(sw, pd.DataFrame) and not sw.empty:
            net.switch = sw[~((sw.et == "t") & sw.element.isin(rest))]
        meas = net.get("measurement")
        if isinstance(meas, pd.DataFrame) and not meas.empty and "element_type" in meas:
            net.measurement = meas[~((meas.element_type == "trafo") & meas.element.isin(rest))]
        merged.append(f"{' + '.join(map(repr, names))} -> {names[0]!r} (parallel = {par})")
    if not merged and not kept_apart:
        return None
    detail = "; ".join(merged)
    if kept_apart:
        detail += ("; " if detail else "") + "kept apart: " + "; ".join(kept_apart)
    return PreparationStep("parallel_transformers", "identical transformers in parallel are one "
                           "OLTC group: merged into one with parallel = n, so a tap command "
                           "moves every unit (exact for identical units)", detail)


def _shift_offsets(net: Any) -> dict[int, float] | None:
    """Angle offset (degrees) of every bus reachable from the slack through in-service, closed
    branches (:func:`mvmpc.network.topology.closed_branches`; a transformer adds its shift from
    HV to LV); None if some loop closes over a net shift (the offsets disagree)."""
    edges: dict[int, list[tuple[int, float]]] = {}

    def add(a: int, b: int, shift: float) -> None:
        edges.setdefault(a, []).append((b, shift))
        edges.setdefault(b, []).append((a, -shift))

    lines, _ = closed_branches(net)  # lines, impedances, bus-bus switches left by step 7
    for a, b in lines:
        add(a, b, 0.0)
    tr = net.trafo[in_service(net.trafo)]
    off_t = _opened_trafos(net)
    for i, r in tr.iterrows():
        if int(i) not in off_t:
            add(int(r.hv_bus), int(r.lv_bus), _num(r.get("shift_degree", 0.0)) or 0.0)
    offset: dict[int, float] = {}
    for start in (int(b) for b in net.ext_grid.bus[in_service(net.ext_grid)]):
        if start in offset:
            continue
        offset[start] = 0.0  # every substation's part from its own external grid
        todo = [start]
        while todo:
            a = todo.pop()
            for b, sh in edges.get(a, []):
                want = offset[a] + sh
                if b not in offset:
                    offset[b] = want
                    todo.append(b)
                elif abs((offset[b] - want + 180.0) % 360.0 - 180.0) > 1e-9:
                    return None
    return offset


def _phase_shift(net: Any) -> PreparationStep | None:
    t = net.trafo
    if t.empty or "shift_degree" not in t:
        return None
    shifts = pd.to_numeric(t.shift_degree, errors="coerce").fillna(0.0)
    odd = shifts[(shifts % 360.0) != 0.0]
    if odd.empty:
        return None
    values = ", ".join(f"{v:g}" for v in sorted(set(odd.tolist())))
    reason = ("phase shifts that no loop closes over only rotate the angles behind them: set "
              "to 0 (exact for voltage magnitudes and flows), which pandapower's OPF needs; "
              "kept where a loop closes over a shift")
    if _shift_offsets(net) is None:
        return PreparationStep("phase_shift", reason,
                               f"{len(odd)} transformer(s) at {values} degrees kept: a loop "
                               "closes over a net shift (power flows start from the DC or "
                               "no-load solution, which carries it)")
    t["shift_degree"] = 0.0
    return PreparationStep("phase_shift", reason,
                           f"{len(odd)} transformer(s) at {values} degrees set to 0: MV bus "
                           "angles are those of the shipped net minus the group's shift")


# ------------------------------------------------------------------------ 11. islands
def check_connected(net: Any, label: str) -> None:
    """Step 11: every in-service bus connected to an external grid (run after validation).

    Parameters
    ----------
    net : pandapowerNet
        The network.
    label : str
        How messages name the net (e.g. its file).

    Raises
    ------
    NetworkFileError
        Naming the island's buses and what to try.
    """
    eg = net.ext_grid[in_service(net.ext_grid)]
    reach: set[int] = set()
    for b in eg.bus:
        if int(b) not in reach:
            reach |= _graph_component(net, int(b))
    on = set(net.bus.index[in_service(net.bus)].astype(int))
    island = sorted(on - reach)
    if island:
        fail(label, f"{len(island)} in-service bus(es) not connected to the external grid "
                    f"(an island: {bus_names(net, island)}); close the switch or put in service "
                    "the line that feeds them, or set those buses out of service",
             element="bus")


# ------------------------------------------------------------------------ entry point
def prepare_net(net: Any, label: str, *, case: str | None = None, substation: int | None = None,
                base_label: str | None = None) -> PreparedNet:
    """Prepare a net as shipped for mvmpc (the steps and reasons: module docstring).

    Parameters
    ----------
    net : pandapowerNet
        Not modified.
    label : str
        How messages name the net (the ``--net`` argument).
    case : str, optional
        A study case of ``net.loadcases`` to apply (step 2).
    substation : int, optional
        Keep only this external grid's part of the net (step 1).
    base_label : str, optional
        The source without its ``:subK`` part, for the advice on nets with several external
        grids (default ``label``).

    Returns
    -------
    PreparedNet

    Raises
    ------
    NetworkFileError
        Missing tables or columns, no or several usable slacks, an unknown study case, an element
        named like a load or without a finite P and Q (step 5) or a three-winding transformer
        its star equivalent cannot carry; one line naming the net, the cause and what to try.
        Islands (step 11) are checked by :func:`check_connected`, after validation.
    """
    check_tables(net, label, optional=(("sgen", "sn_mva"),))
    net = copy_net(net)
    steps: list[PreparationStep | None] = [name_elements(net), drop_controllers(net)]
    if substation is not None:
        net, step = select_substation(net, substation, label)
        steps.append(step)
    _check_slack(net, label, base_label or label)
    if case is not None:
        steps.append(apply_study_case(net, case, label))
    steps.append(_fold_scaling(net))
    steps.append(_drop_out_of_service_buses(net))
    _check_slack(net, label, base_label or label)
    steps += elements_as_loads(net, label)
    steps.append(trafo3w_as_trafos(net, label))
    steps.append(zero_rated_sgens(net))
    steps.append(_numeric_columns(net))
    step, fused = _bus_bus_switches(net, label)
    steps.append(step)
    steps.append(_ratio_tap_type(net))
    steps.append(_parallel_transformers(net))
    steps.append(_phase_shift(net))
    from pandapower.results import reset_results

    reset_results(net)
    return PreparedNet(net=net, steps=tuple(s for s in steps if s is not None),
                       fused_buses=fused)


