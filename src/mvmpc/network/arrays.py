"""Pure-array view of a pandapower network: the one place that reads pandapower internals.

The dynamic plant, the fast power flow and the placement search work on :class:`NetworkArrays`;
everything pandapower-specific stays in this module. The bus admittance matrix is taken from
pandapower's own model (``net._ppc["internal"]["Ybus"]``, private API: pinned pandapower version,
and tests compare the resulting power flow with ``runpp`` to 1e-8 p.u.).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pandapower as pp
import pandas as pd
from numpy.typing import NDArray
from scipy import sparse

from mvmpc.network.net_copy import copy_net


class NetworkModelError(ValueError):
    """The pandapower net cannot be represented (unsupported element, topology or data)."""


@dataclass(frozen=True)
class NetworkArrays:
    """Arrays describing one network state, in a fixed bus order.

    All per-unit quantities are on ``base_mva`` and the bus nominal voltages.

    Attributes
    ----------
    bus_names : tuple of str
        Names of the in-service buses, in array order (the pandapower bus order).
    bus_index : numpy.ndarray
        pandapower bus indices, in array order.
    base_mva : float
        System power base (MVA).
    ybus : scipy.sparse.csr_matrix
        Bus admittance matrix (p.u.) of lines, transformers at their tap and shunts; loads and
        generators are not in it.
    slack : int
        Array position of the first in-service external grid's bus; ``v_slack`` its complex
        voltage (p.u.).
    load_names, load_bus, load_s_pu, load_zip : arrays
        Load names, bus positions, nominal complex powers (p.u., consumption positive, already
        multiplied by ``scaling``; zero when out of service) and ZIP fractions as an (n_load, 4)
        array of (z_p, i_p, z_q, i_q) in [0, 1]; the constant-power part is the remainder.
    sgen_names, sgen_bus, sgen_s_pu, sgen_sn_mva : arrays
        Static generators: names, bus positions, complex power (p.u., injection positive) and
        rating (MVA).
    slacks : numpy.ndarray
        Array positions of every in-service external grid's bus (table order; ``slacks[0] ==
        slack``); ``v_slacks`` their complex voltages (p.u.). Every external grid is an ideal
        voltage source at its set point: a net with several substations has several slacks.
    """

    bus_names: tuple[str, ...]
    bus_index: NDArray[np.int64]
    base_mva: float
    ybus: sparse.csr_matrix
    slack: int
    v_slack: complex
    load_names: tuple[str, ...]
    load_bus: NDArray[np.int64]
    load_s_pu: NDArray[np.complex128]
    load_zip: NDArray[np.float64]
    sgen_names: tuple[str, ...]
    sgen_bus: NDArray[np.int64]
    sgen_s_pu: NDArray[np.complex128]
    sgen_sn_mva: NDArray[np.float64]
    slacks: NDArray[np.int64] = None  # type: ignore[assignment]
    v_slacks: NDArray[np.complex128] = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.slacks is None:
            object.__setattr__(self, "slacks", np.array([self.slack], dtype=np.int64))
        if self.v_slacks is None:
            object.__setattr__(self, "v_slacks", np.array([self.v_slack], dtype=np.complex128))

    def bus_pos(self, name: str) -> int:
        """Array position of the bus called ``name``; KeyError naming the known buses otherwise."""
        try:
            return self.bus_names.index(name)
        except ValueError:
            raise KeyError(f"unknown bus {name!r}") from None


MODELLED_TABLES = ("bus", "ext_grid", "line", "trafo", "impedance", "switch", "load", "sgen",
                   "shunt")
"""The element tables the plant models (an impedance as the branch of pandapower's admittance
matrix). Storage units, motors, asymmetric loads and wards become loads (and shunts), an
asymmetric sgen an sgen, a three-winding transformer its star equivalent of three transformers,
in preparation (:mod:`mvmpc.network.prepare`, step 5)."""

#: what a user can do about a refused table, where pandapower has a conversion (it changes the
#: model: the user's decision, never made here)
_WHAT_TO_TRY = {
    "gen": "a gen holds its bus voltage, which the plant's DGs do not; if that voltage control "
           "may be left out, pandapower.toolbox.replace_gen_by_sgen makes it a PQ DG",
}

#: columns by which a table of a pandapower net is an element connected to the grid
_CONNECTING = ("bus", "hv_bus", "from_bus", "bus_dc", "from_bus_dc")


def _unmodelled_tables(net: pp.pandapowerNet) -> list[str]:
    """Element tables of ``net`` with in-service rows that the plant does not model: any table
    connected to a bus (``gen``, ``xward``, the DC and FACTS devices; ``trafo3w``, ``motor`` and
    ``ward`` before preparation; whatever a later pandapower adds), so that none is ignored
    silently."""
    out = []
    for name in net.keys():
        df = net[name]
        if (name in MODELLED_TABLES or name.startswith(("res_", "_"))
                or not isinstance(df, pd.DataFrame) or df.empty
                or not any(c in df.columns for c in _CONNECTING)):
            continue
        on = df["in_service"].fillna(False).astype(bool) if "in_service" in df else \
            pd.Series(True, index=df.index)
        if on.any():
            out.append(str(name))
    return out


def _check_supported(net: pp.pandapowerNet) -> None:
    eg = net.ext_grid[net.ext_grid.in_service.astype(bool)]
    if len(eg) == 0:
        raise NetworkModelError("need at least one in-service ext_grid (the slack)")
    if eg.bus.duplicated().any():
        raise NetworkModelError("two in-service ext_grids at one bus; keep one")
    bad = _unmodelled_tables(net)
    if bad:
        what = ", ".join(repr(t) for t in bad)
        hints = "".join(f"; {_WHAT_TO_TRY[t]}" for t in bad if t in _WHAT_TO_TRY)
        raise NetworkModelError(f"pandapower element table{'s' if len(bad) > 1 else ''} {what} "
                                f"{'are' if len(bad) > 1 else 'is'} not supported (the plant "
                                f"models {', '.join(MODELLED_TABLES)}){hints}")
    names = net.bus.name
    if names.isna().any() or names.duplicated().any():
        raise NetworkModelError("every bus needs a unique name")


def ybus_of(net: pp.pandapowerNet) -> tuple[sparse.csr_matrix, NDArray[np.int64], float]:
    """Bus admittance matrix of ``net`` in pandapower's model, in ``net.bus`` order.

    Returns
    -------
    ybus : scipy.sparse.csr_matrix
        Complex admittance (p.u. on ``base_mva``), rows/columns in the order of in-service buses.
    bus_index : numpy.ndarray
        pandapower indices of those buses.
    base_mva : float
    """
    work = copy_net(net)
    # A power flow with no injections leaves pandapower's internal model (Ybus with taps and
    # shunts) in work._ppc. It starts from the DC solution, which carries the transformers' phase
    # shifts: from a flat start a 150-degree group (Dyn5/YNd5, every SimBench MV grid and
    # mv_oberrhein) needs about 16 Newton iterations, more than pandapower's default 10; from the
    # DC start any shift converges in one or two.
    work.load["in_service"] = False
    work.sgen["in_service"] = False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            pp.runpp(work, numba=False, init="dc", calculate_voltage_angles=True,
                     max_iteration=30)
        except pp.LoadflowNotConverged:
            raise NetworkModelError(
                "the no-load power flow (lines, transformers and shunts only) does not converge: "
                "check transformer and line data (impedances, ratios)") from None
    ppc = work._ppc
    lookup = work._pd2ppc_lookups["bus"]
    in_service = net.bus.index[net.bus.in_service.astype(bool)].to_numpy()
    pos = lookup[in_service]
    if len(np.unique(pos)) != len(pos):
        raise NetworkModelError("buses joined by bus-bus switches are not supported; merge them")
    ybus = sparse.csr_matrix(ppc["internal"]["Ybus"])
    if ybus.shape[0] != len(ppc["bus"]):
        raise NetworkModelError("isolated or out-of-service buses are not supported; drop them")
    aux = np.setdiff1d(np.arange(ybus.shape[0]), pos)
    if len(aux):
        # pandapower adds auxiliary buses (e.g. at open line switches); they carry no injection,
        # so eliminating them (Kron reduction) is exact
        y_aa = ybus[aux][:, aux].toarray()
        y_na = ybus[pos][:, aux].toarray()
        y_an = ybus[aux][:, pos].toarray()
        red = ybus[pos][:, pos].toarray() - y_na @ np.linalg.solve(y_aa, y_an)
        red[np.abs(red) < 1e-14] = 0.0
        return sparse.csr_matrix(red), in_service.astype(np.int64), float(ppc["baseMVA"])
    ybus = ybus[pos][:, pos]
    return ybus.tocsr(), in_service.astype(np.int64), float(ppc["baseMVA"])


def network_arrays(net: pp.pandapowerNet) -> NetworkArrays:
    """Extract :class:`NetworkArrays` from a pandapower net (which is not modified)."""
    _check_supported(net)
    ybus, bus_index, base = ybus_of(net)
    pos = {int(b): i for i, b in enumerate(bus_index)}
    names = tuple(str(n) for n in net.bus.name.loc[bus_index])

    egs = net.ext_grid[net.ext_grid.in_service.astype(bool)]
    slacks = np.array([pos[int(b)] for b in egs.bus], dtype=np.int64)
    v_slacks = (egs.vm_pu.to_numpy(float)
                * np.exp(1j * np.deg2rad(egs.va_degree.to_numpy(float)))).astype(np.complex128)

    ld = net.load
    on = ld.in_service.astype(float).to_numpy()
    scale = ld.scaling.to_numpy(dtype=float) * on
    load_s = (ld.p_mw.to_numpy(float) + 1j * ld.q_mvar.to_numpy(float)) * scale / base
    zip_ = np.column_stack(
        [
            ld[c].fillna(0.0).to_numpy(float) / 100.0
            for c in ("const_z_p_percent", "const_i_p_percent", "const_z_q_percent",
                      "const_i_q_percent")
        ]
    ) if len(ld) else np.zeros((0, 4))
    if np.any(zip_ < 0) or np.any(zip_[:, 0] + zip_[:, 1] > 1 + 1e-12) or np.any(
        zip_[:, 2] + zip_[:, 3] > 1 + 1e-12
    ):
        raise NetworkModelError("load ZIP percentages must be >= 0 and sum to at most 100 per axis")
    try:
        load_bus = np.array([pos[int(b)] for b in ld.bus], dtype=np.int64)
        sg = net.sgen
        sgen_bus = np.array([pos[int(b)] for b in sg.bus], dtype=np.int64)
    except KeyError as exc:
        raise NetworkModelError(f"element connected to out-of-service bus {exc.args[0]}") from None
    sg_on = sg.in_service.astype(float).to_numpy() * sg.scaling.to_numpy(dtype=float)
    sgen_s = (sg.p_mw.to_numpy(float) + 1j * sg.q_mvar.to_numpy(float)) * sg_on / base
    sn = sg.sn_mva.to_numpy(dtype=float) if "sn_mva" in sg else np.full(len(sg), np.nan)
    return NetworkArrays(
        bus_names=names, bus_index=bus_index, base_mva=base, ybus=ybus,
        slack=int(slacks[0]), v_slack=complex(v_slacks[0]), slacks=slacks, v_slacks=v_slacks,
        load_names=tuple(str(n) for n in ld.name), load_bus=load_bus,
        load_s_pu=load_s.astype(np.complex128), load_zip=zip_,
        sgen_names=tuple(str(n) for n in sg.name), sgen_bus=sgen_bus,
        sgen_s_pu=sgen_s.astype(np.complex128), sgen_sn_mva=sn,
    )
