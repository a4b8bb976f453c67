"""Steady-state summary of a benchmark-like net from pandapower ``runpp`` (the user-facing edge)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pandapower as pp
import pandas as pd

from mvmpc.network.benchmark import BUSBAR, OLTC_NAME
from mvmpc.network.control_setup import ControlSetup, control_setup
from mvmpc.network.net_copy import copy_net


@dataclass(frozen=True)
class SteadyState:
    """Results of one power flow, as tables (p.u., MW, Mvar, km).

    Attributes
    ----------
    controlled : DataFrame
        Controlled nodes: ``vm_pu``, ``feeder``, ``in_band``.
    busbar_vm_pu : float
        Voltage of the MV busbar N02.
    tap_pos : int
    dgs : DataFrame
        ``p_mw``, ``q_mvar`` (+ injected), ``bus``.
    feeder_losses_mw : Series
        Active losses of the lines of each feeder, plus ``"transformers"``.
    profile : DataFrame
        MV buses with ``feeder``, ``dist_km``, ``vm_pu`` (for plots).
    """

    controlled: pd.DataFrame
    busbar_vm_pu: float
    tap_pos: int
    dgs: pd.DataFrame
    feeder_losses_mw: pd.Series
    profile: pd.DataFrame


def solved_copy(net: pp.pandapowerNet, label: str = "") -> pp.pandapowerNet:
    """A copy of ``net`` with pandapower's ``runpp`` results (Newton-Raphson to 1e-10 MVA,
    without numba's JIT); ``net`` itself is not touched.

    Parameters
    ----------
    net : pandapowerNet
        The net.
    label : str, default ""
        Names the net in the error message.

    Raises
    ------
    RuntimeError
        If the power flow does not converge.
    """
    work = copy_net(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            pp.runpp(work, numba=False, tolerance_mva=1e-10, max_iteration=30)
        except pp.LoadflowNotConverged as exc:
            where = f"{label}: " if label else ""
            raise RuntimeError(f"{where}power flow did not converge: {exc}") from None
    return work


def run_steady_state(net: pp.pandapowerNet, setup: ControlSetup | None = None) -> SteadyState:
    """Run ``runpp`` on a copy of ``net`` and tabulate what an operator looks at.

    Raises
    ------
    RuntimeError
        If the power flow does not converge.
    """
    setup = setup or control_setup()
    work = solved_copy(net)
    bus = work.bus.assign(vm_pu=work.res_bus.vm_pu)
    by_name = bus.set_index("name")
    missing = [n for n in setup.controlled_nodes if n not in by_name.index]
    if missing:
        raise KeyError(f"controlled nodes not in the network: {missing}")
    ctrl = by_name.loc[list(setup.controlled_nodes), ["vm_pu"]].copy()
    if "feeder" in by_name:
        ctrl["feeder"] = by_name.loc[ctrl.index, "feeder"]
    ctrl["in_band"] = (ctrl.vm_pu >= setup.v_min_pu) & (ctrl.vm_pu <= setup.v_max_pu)
    dgs = pd.DataFrame(
        {
            "bus": work.bus.name.loc[work.sgen.bus].to_numpy(),
            "p_mw": work.res_sgen.p_mw.to_numpy(),
            "q_mvar": work.res_sgen.q_mvar.to_numpy(),
        },
        index=work.sgen.name.to_numpy(),
    )
    oltc = work.trafo[work.trafo.name == OLTC_NAME]
    tap = int(oltc.tap_pos.iloc[0]) if len(oltc) else 0
    line_loss = work.res_line.pl_mw
    if "feeder" in work.bus:
        fd = np.maximum(work.bus.feeder.loc[work.line.from_bus].to_numpy(),
                        work.bus.feeder.loc[work.line.to_bus].to_numpy())
        losses = line_loss.groupby(fd).sum()
        losses.index = [f"feeder {int(i)}" for i in losses.index]
    else:
        losses = pd.Series({"lines": line_loss.sum()})
    losses["transformers"] = work.res_trafo.pl_mw.sum()
    mv = bus
    if (bus.name == BUSBAR).any():
        mv = bus[bus.vn_kv == bus.vn_kv[bus.name == BUSBAR].iloc[0]]
    cols = [c for c in ("name", "feeder", "dist_km", "vm_pu") if c in mv]
    return SteadyState(
        controlled=ctrl, busbar_vm_pu=float(by_name.vm_pu.get(BUSBAR, float("nan"))),
        tap_pos=tap, dgs=dgs, feeder_losses_mw=losses, profile=mv[cols].reset_index(drop=True),
    )
