"""Net preparation, step 5 (transformers): a three-winding transformer as its star equivalent.

pandapower's power flow models a three-winding transformer (``trafo3w``) as three two-winding
transformers joined at an internal star point: the HV leg from the HV terminal to the star point,
the MV and LV legs from the star point to the MV and LV terminals, the star point at the HV
nominal voltage, the short-circuit voltages of the three pairs turned into the legs' by the
wye-delta rule on the windings' ratings, the tap changer on the leg of its side, the no-load losses
on the leg of ``loss_side`` (default HV) and the MV and LV phase shifts on their legs.
:func:`trafo3w_as_trafos` builds exactly those three transformers and the star-point bus into the
net, with pandapower's own formulas (``pandapower.build_branch``, private API: pinned pandapower
version, tested against ``runpp`` on the net as given). From then on the net has two-winding
transformers only: the plant, the topology, the OLTC choice and the OPF need nothing else.

The HV leg of a transformer fed from an external grid, with its tap changer on the HV side, is an
OLTC candidate like any HV/MV transformer; the busbar its relay regulates is the MV terminal
(:func:`mvmpc.network.topology.oltc_busbar`), not the star point.

Refused, each with a one-line error naming the transformer: a tap changer at the star point
(``tap_at_star_point``: pandapower corrects its step at the present position, so the equivalent
holds at that position only), no-load losses at the star point (``loss_side`` "star"), a
tap-dependent impedance table, a leg of zero or negative short-circuit voltage (the star
equivalent of windings whose pairwise impedances break the triangle inequality), and non-finite or
non-positive ratings, voltages or short-circuit voltages.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.network.preparation_record import (
    PreparationStep,
    fail,
    in_service,
    number_column,
    unique_name,
)

__all__ = ["SIDES", "trafo3w_as_trafos"]

SIDES = ("hv", "mv", "lv")
"""The windings, in the order of pandapower's legs."""

#: trafo3w columns that must be finite and > 0 (ratings MVA, voltages kV, short-circuit voltages %)
_POSITIVE = tuple(f"{q}_{s}_{u}" for q, u in (("sn", "mva"), ("vn", "kv"), ("vk", "percent"))
                  for s in SIDES)
_FINITE = (*(f"vkr_{s}_percent" for s in SIDES), "pfe_kw", "i0_percent")


def _name(t3: pd.DataFrame, i: Any) -> str:
    n = t3.at[i, "name"] if "name" in t3 else None
    return str(n) if isinstance(n, str) and n.strip() else f"trafo3w {i}"


def _check(t3: pd.DataFrame, label: str) -> None:
    values = {col: number_column(t3, col, np.nan) for col in _POSITIVE + _FINITE}
    for i in t3.index:
        what = f"three-winding transformer {_name(t3, i)!r}"
        for col in _POSITIVE + _FINITE:
            v = float(values[col].at[i])
            if not np.isfinite(v) or (col in _POSITIVE and v <= 0):
                fail(label, f"{what}: {col} must be a finite number"
                            f"{' > 0' if col in _POSITIVE else ''}, got {v!r}",
                     element=f"trafo3w {_name(t3, i)!r}", fld=col)
        for side in SIDES:
            if float(t3.at[i, f"vkr_{side}_percent"]) > float(t3.at[i, f"vk_{side}_percent"]):
                fail(label, f"{what}: vkr_{side}_percent (the resistive part) exceeds "
                            f"vk_{side}_percent", element=f"trafo3w {_name(t3, i)!r}",
                     fld=f"vkr_{side}_percent")
        tap = t3.at[i, "tap_side"] if "tap_side" in t3 else None
        star = t3.at[i, "tap_at_star_point"] if "tap_at_star_point" in t3 else False
        if isinstance(tap, str) and isinstance(star, bool | np.bool_) and star:
            fail(label, f"{what}: a tap changer at the star point is not supported (its step "
                        "depends on the position); model it at its terminal (tap_at_star_point "
                        "False)", element=f"trafo3w {_name(t3, i)!r}", fld="tap_at_star_point")
        loss = t3.at[i, "loss_side"] if "loss_side" in t3 else "hv"
        if loss not in SIDES:
            fail(label, f"{what}: loss_side {loss!r} is not supported; use 'hv', 'mv' or 'lv' "
                        "(pandapower's default is 'hv')", element=f"trafo3w {_name(t3, i)!r}",
                 fld="loss_side")
        dep = t3.at[i, "tap_dependency_table"] if "tap_dependency_table" in t3 else False
        if isinstance(dep, bool | np.bool_) and dep:
            fail(label, f"{what}: a tap-dependent impedance table is not supported",
                 element=f"trafo3w {_name(t3, i)!r}", fld="tap_dependency_table")


def _legs(t3: pd.DataFrame) -> dict[str, np.ndarray]:
    """pandapower's three legs of every row of ``t3``: each key an array of 3 x len(t3) values,
    HV legs first (``pandapower.build_branch._trafo_df_from_trafo3w`` without the internal bus
    lookup it also does)."""
    from pandapower.build_branch import (
        _calculate_3w_tap_changers,
        _calculate_sc_voltages_of_equivalent_transformers,
    )

    t3 = t3.copy()
    if "tap_dependency_table" not in t3:
        t3["tap_dependency_table"] = False
    t3["tap_dependency_table"] = t3.tap_dependency_table.fillna(False).astype(bool)
    t2: dict[str, dict[str, Any]] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _calculate_sc_voltages_of_equivalent_transformers(t3, t2, "pf")
        _calculate_3w_tap_changers(t3, t2, list(SIDES))
    n = len(t3)
    zeros = np.zeros(n)
    loss = t3.loss_side.to_numpy() if "loss_side" in t3 else np.full(n, "hv")
    t2["i0_percent"] = {s: np.where(loss == s, t3.i0_percent.to_numpy(float), zeros)
                        for s in SIDES}
    t2["pfe_kw"] = {s: np.where(loss == s, t3.pfe_kw.to_numpy(float), zeros) for s in SIDES}
    t2["vn_hv_kv"] = {s: t3.vn_hv_kv.to_numpy(float) for s in SIDES}
    t2["vn_lv_kv"] = {s: t3[f"vn_{s}_kv"].to_numpy(float) for s in SIDES}
    t2["shift_degree"] = {"hv": zeros,
                          "mv": number_column(t3, "shift_mv_degree", 0.0).fillna(0.0).to_numpy(),
                          "lv": number_column(t3, "shift_lv_degree", 0.0).fillna(0.0).to_numpy()}
    limit = number_column(t3, "max_loading_percent", np.nan).to_numpy()
    t2["max_loading_percent"] = {s: limit for s in SIDES}
    typ = t3["tap_changer_type"] if "tap_changer_type" in t3 else pd.Series(None, t3.index)
    t2["tap_changer_type"] = {s: np.where(t3.get("tap_side", pd.Series(None, t3.index))
                                          .to_numpy() == s, typ.to_numpy(), None) for s in SIDES}
    return {k: np.concatenate([np.asarray(v[s]) for s in SIDES]) for k, v in t2.items()}


def trafo3w_as_trafos(net: Any, label: str) -> PreparationStep | None:
    """Replace every three-winding transformer by its star equivalent, in place.

    Each in-service row of ``net.trafo3w`` becomes a star-point bus (named ``"<name> star
    point"``, at the HV nominal voltage) and three two-winding transformers named ``"<name>
    (HV)"``, ``"<name> (MV)"`` and ``"<name> (LV)"`` (module docstring); a switch at one of its
    terminals becomes the same switch on that terminal's leg. Out-of-service rows are dropped.

    Parameters
    ----------
    net : pandapowerNet
        The net being prepared.
    label : str
        How messages name the net.

    Returns
    -------
    PreparationStep or None
        What was replaced; None if the net has no three-winding transformer.

    Raises
    ------
    NetworkFileError
        A transformer the star equivalent cannot carry (module docstring), named.
    """
    t3 = net.get("trafo3w")
    if not isinstance(t3, pd.DataFrame) or t3.empty:
        return None
    on = t3[in_service(t3)]
    n_off = len(t3) - len(on)
    made: list[str] = []
    if len(on):
        _check(on, label)
        legs = _legs(on)
        n = len(on)
        vk = legs["vk_percent"]
        if np.any(~np.isfinite(vk) | (vk <= 0)):
            k = int(np.flatnonzero(~np.isfinite(vk) | (vk <= 0))[0])
            i = on.index[k % n]
            fail(label, f"three-winding transformer {_name(on, i)!r}: its {SIDES[k // n].upper()} "
                        f"leg of the star equivalent has a short-circuit voltage of {vk[k]:.4g} % "
                        "(the pairwise vk_*_percent break the triangle rule); check vk_hv_percent "
                        "(HV-MV), vk_mv_percent (MV-LV) and vk_lv_percent (HV-LV)",
                 element=f"trafo3w {_name(on, i)!r}", fld="vk_hv_percent")
        import pandapower as pp

        switch_leg: dict[tuple[int, int], int] = {}
        for k, i in enumerate(on.index):
            name = _name(on, i)
            row = on.loc[i]
            star = pp.create_bus(net, float(row.vn_hv_kv),
                                 name=unique_name(f"{name} star point",
                                                  set(net.bus.name.astype(str))),
                                 zone=net.bus.at[int(row.hv_bus), "zone"]
                                 if "zone" in net.bus else None)
            ends = {"hv": (int(row.hv_bus), star), "mv": (star, int(row.mv_bus)),
                    "lv": (star, int(row.lv_bus))}
            for s_i, side in enumerate(SIDES):
                j = s_i * n + k
                tap = legs["tap_side"][j]
                has_tap = isinstance(tap, str)
                hv_bus, lv_bus = ends[side]
                idx = pp.create_transformer_from_parameters(
                    net, hv_bus, lv_bus, sn_mva=float(legs["sn_mva"][j]),
                    vn_hv_kv=float(legs["vn_hv_kv"][j]), vn_lv_kv=float(legs["vn_lv_kv"][j]),
                    vkr_percent=float(legs["vkr_percent"][j]),
                    vk_percent=float(legs["vk_percent"][j]), pfe_kw=float(legs["pfe_kw"][j]),
                    i0_percent=float(legs["i0_percent"][j]),
                    shift_degree=float(legs["shift_degree"][j]),
                    tap_side=tap if has_tap else None,
                    tap_neutral=float(legs["tap_neutral"][j]),
                    tap_max=float(legs["tap_max"][j]), tap_min=float(legs["tap_min"][j]),
                    tap_step_percent=float(legs["tap_step_percent"][j]),
                    tap_step_degree=float(legs["tap_step_degree"][j]),
                    tap_pos=float(legs["tap_pos"][j]),
                    tap_changer_type=legs["tap_changer_type"][j] if has_tap else None,
                    max_loading_percent=float(legs["max_loading_percent"][j]),
                    name=f"{name} ({side.upper()})")
                terminal = hv_bus if side == "hv" else lv_bus
                switch_leg[(int(i), terminal)] = int(idx)
            made.append(f"{name!r} -> {name} (HV), (MV), (LV) at "
                        f"{str(net.bus.at[star, 'name'])!r}")
        _move_switches(net, switch_leg)
    net.trafo3w = t3.iloc[0:0]
    meas = net.get("measurement")
    if isinstance(meas, pd.DataFrame) and not meas.empty and "element_type" in meas:
        net.measurement = meas[meas.element_type != "trafo3w"]
    detail = "; ".join(made[:4]) + (f" and {len(made) - 4} more" if len(made) > 4 else "")
    if n_off:
        detail += ("; " if detail else "") + f"{n_off} out of service dropped"
    return PreparationStep(
        "trafo3w_as_trafos", "pandapower's power flow models a three-winding transformer as "
        "three two-winding legs at a star point; the plant takes those legs (the HV leg is the "
        "OLTC where the tap changer is on the HV side)", detail)


def _move_switches(net: Any, switch_leg: dict[tuple[int, int], int]) -> None:
    """A switch of a three-winding transformer (``et`` "t3", at one terminal) becomes the switch
    of that terminal's leg (``et`` "t"); one of a dropped (out-of-service) transformer goes."""
    sw = net.get("switch")
    if not isinstance(sw, pd.DataFrame) or sw.empty or "et" not in sw:
        return
    t3 = sw.index[sw.et == "t3"]
    drop = []
    for s in t3:
        leg = switch_leg.get((int(sw.at[s, "element"]), int(sw.at[s, "bus"])))
        if leg is None:
            drop.append(s)
            continue
        sw.at[s, "et"] = "t"
        sw.at[s, "element"] = leg
    if drop:
        net.switch = sw.drop(index=drop)
