"""Upper layer of the control hierarchy: a static AC OPF that computes the MPC's references.

Section II of Farina et al.: "at the upper layer (tertiary control) a static OPF is periodically
solved and the optimal voltage profiles along the distribution network are computed". The paper does
not state the OPF; we use the usual one for this set-up:

* decision variables: the reactive powers of the manipulated DGs (DG4 ... DG8), each inside its
  power-factor range (absorbing only by default:
  ``q in [-P tan(acos(pf_min)), -P tan(acos(pf_max))]``);
* everything else fixed at the caller's operating point: DG active powers, the P and Q of the other
  (measured-disturbance) DGs, loads, the OLTC tap and the external-grid voltage;
* constraints: AC power flow, MV bus voltages in ``[v_min, v_max]``;
* objective: network losses. With loads and DG active powers fixed, the external-grid import
  equals losses plus a constant, so a linear cost of 1 per MW on the external grid's P is the loss
  objective.

Two solvers of this one problem (``OPFConfig.solver``): by default SLSQP in the reduced space of
the manipulated DGs' Q on the network's arrays (:mod:`mvmpc.control.opf_solver`, 20-40 ms a
solve), or pandapower's ``runopp`` (PYPOWER interior point, 0.3-0.8 s), which also solves every
net whose ``runopp`` problem the array solver does not model (:class:`OPFConfig`). Three
pandapower facts shape the implementation (see the field notes and ``tests/control/test_opf.py``):

1. ``runopp`` always models loads as constant power (``voltage_depend_loads`` is off in the OPF),
   as do the benchmark net and ``runpp`` (ZIP percentages zero, see ``assumptions.toml``); so does
   the array solver. The returned references are not the OPF's own voltages but those of a
   confirming ``runpp`` of the caller's network at the OPF's reactive powers, so ``v_ref`` and
   ``pf_ref`` are one power-flow solution by construction; the OPF/``runpp`` mismatch (about 1e-9
   p.u. here) is reported in the message if it exceeds 1e-6 p.u. (e.g. a net with
   voltage-dependent loads).
2. With default tolerances ``runopp`` can report success at a point that violates the power balance
   by 0.04 MW (seen at 1pm with ``init="pf"``) or is visibly sub-optimal; we solve with tight
   tolerances and accept a point only after the independent ``runpp`` confirms it is in band. Even
   so it stops up to 1e-3 Mvar (2e-6 MW of losses) short of the optimum the array solver finds
   (``tests/control/test_opf_solver.py``).
3. ``OPFNotConverged`` is raised for infeasible and for numerically failed problems alike (and an
   SLSQP failure does not say which either); the fallback chain below distinguishes them with two
   extreme-point power flows.
"""

from __future__ import annotations

import copy
import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Literal

import numpy as np
import pandapower as pp
from pandapower.optimal_powerflow import OPFNotConverged
from pandapower.powerflow import LoadflowNotConverged

from mvmpc.blas_threads import one_blas_thread
from mvmpc.control.opf_config import Q_MODES, SOLVERS, OPFConfig
from mvmpc.control.opf_solver import (
    ReactivePowerOPF,
    branch_limit_excess,
    has_branch_limits,
    runopp_extras,
)
from mvmpc.conventions import pf_from_pq, q_from_pf
from mvmpc.network import ControlSetup, control_setup
from mvmpc.network.arrays import NetworkModelError
from mvmpc.network.content import ByContent, net_fingerprint, shared_network_arrays
from mvmpc.network.net_copy import copy_net

__all__ = ["Q_MODES", "SOLVERS", "OPFConfig", "OPFResult", "cached_opf_references", "mv_bus_mask",
           "opf_references", "remember_opf_references"]

#: Buses with a nominal voltage in (MV_KV_RANGE[0], MV_KV_RANGE[1]] kV carry the voltage band.
MV_KV_RANGE = (1.0, 36.0)
#: Voltage limits given to the buses that do not carry the band (132 kV slack, 0.4 kV LV buses).
_UNCONSTRAINED_PU = (0.5, 1.5)
#: Tolerance (p.u.) on the band when the independent power flow checks an OPF point.
_FEAS_TOL_PU = 1e-6
#: OPF-vs-runpp voltage mismatch (p.u.) above which the message mentions it.
_MISMATCH_NOTE_PU = 1e-6
#: Largest difference (p.u.) between the array power flow and the confirming ``runpp`` at the
#: returned point (the same model: 1e-10 on the benchmark); above it the arrays do not represent
#: the net and the OPF is solved again with ``runopp``.
_ARRAY_CHECK_PU = 1e-6

# Tight interior-point tolerances: the defaults (5e-6 / 1e-6) stop early at sub-optimal points.
_OPF_TOLERANCES = dict(
    OPF_VIOLATION=1e-8, PDIPM_GRADTOL=1e-9, PDIPM_COMPTOL=1e-9, PDIPM_COSTTOL=1e-9,
    PDIPM_MAX_IT=200,
)


@dataclass(frozen=True)
class OPFResult:
    """References for the MPC layer, all taken from one operating point.

    Attributes
    ----------
    v_ref_pu : dict of str to float
        Voltage references (p.u.) of the controlled nodes: the plant (``runpp``, ZIP loads) voltages
        at the returned reactive powers. For ``status="fallback"`` they are clipped into the nominal
        band (see :func:`opf_references`); otherwise they equal ``v_mv_pu`` at those nodes.
    pf_ref : dict of str to float
        Power-factor references of the manipulated DGs, absorbing convention (0, 1]:
        ``P / sqrt(P**2 + Q**2)`` for ``Q < 0``; 1.0 when ``Q >= 0`` or ``|P| <= p_zero_mw``.
        In the two-sided / capability modes an injecting DG (``Q > 0``) also gets 1.0: use
        ``q_mvar`` there.
    q_mvar : dict of str to float
        Reactive powers (Mvar, positive injected) of the manipulated DGs at the returned point.
    q_bounds_mvar : dict of str to tuple of float
        The ``(q_min, q_max)`` range (Mvar) each manipulated DG was given.
    v_mv_pu : dict of str to float
        Unclipped voltages (p.u.) of all MV buses at the returned point.
    losses_mw : float
        Active losses (MW) of lines and transformers at the returned point (``runpp``).
    status : {"optimal", "relaxed", "fallback"}
        ``"optimal"``: OPF solved on the requested band. ``"relaxed"``: solved on a widened band
        ``[v_min_used_pu, v_max_used_pu]``. ``"fallback"``: no OPF point; extreme-Q power flow.
    v_min_used_pu, v_max_used_pu : float
        Band (p.u.) the returned point satisfies (the nominal band for ``"fallback"``, into which
        ``v_ref_pu`` is clipped; ``v_mv_pu`` may lie outside it).
    message : str
        Human-readable account of what was solved and, if not optimal, why.
    solve_time_s : float
        Wall-clock time (s) of the whole call.
    n_opf_solves : int
        Number of OPF solves made (when the result was first computed, if ``cached``): ``runopp``
        calls, or SLSQP solves of the array solver (both when it handed over to ``runopp``).
    cached : bool
        The result came from the content-keyed cache of :func:`opf_references` (then
        ``solve_time_s`` is the time of the look-up).
    """

    v_ref_pu: dict[str, float]
    pf_ref: dict[str, float]
    q_mvar: dict[str, float]
    q_bounds_mvar: dict[str, tuple[float, float]]
    v_mv_pu: dict[str, float]
    losses_mw: float
    status: Literal["optimal", "relaxed", "fallback"]
    v_min_used_pu: float
    v_max_used_pu: float
    message: str
    solve_time_s: float
    n_opf_solves: int = field(default=0)
    cached: bool = False


def mv_bus_mask(net: pp.pandapowerNet) -> np.ndarray:
    """Boolean mask over ``net.bus`` of the MV buses (nominal voltage in (1, 36] kV).

    Parameters
    ----------
    net : pandapowerNet
        The network.
    """
    vn = net.bus.vn_kv.to_numpy(dtype=float)
    return (vn > MV_KV_RANGE[0]) & (vn <= MV_KV_RANGE[1])


# ----------------------------------------------------------------------------------------------
# internals
# ----------------------------------------------------------------------------------------------


@dataclass
class _Point:
    """One plant operating point: manipulated-DG Q (Mvar) and its runpp results."""

    q: np.ndarray
    vm: np.ndarray  # all buses, net.bus order
    losses_mw: float


class _Problem:
    """The caller's network (deep-copied) and everything derived from it once."""

    def __init__(self, net: pp.pandapowerNet, setup: ControlSetup, cfg: OPFConfig) -> None:
        self.plant = copy.deepcopy(net)  # never mutated except sgen.q of manipulated DGs
        self.cfg = cfg
        self.v_min = float(setup.v_min_pu if cfg.v_min_pu is None else cfg.v_min_pu)
        self.v_max = float(setup.v_max_pu if cfg.v_max_pu is None else cfg.v_max_pu)
        if not self.v_min < self.v_max:
            raise ValueError(f"v_min_pu ({self.v_min}) must be below v_max_pu ({self.v_max})")
        self.pf_min = float(setup.pf_min if cfg.pf_min is None else cfg.pf_min)
        self.pf_max = float(setup.pf_max if cfg.pf_max is None else cfg.pf_max)
        if self.pf_min > self.pf_max:
            raise ValueError(f"pf_min ({self.pf_min}) must not exceed pf_max ({self.pf_max})")

        bus_names = self.plant.bus.name.astype(str).to_numpy()
        self.bus_names = bus_names
        self.mv = mv_bus_mask(self.plant)
        pos = {n: i for i, n in enumerate(bus_names)}
        missing = [n for n in setup.controlled_nodes if n not in pos]
        if missing:
            raise ValueError(f"controlled nodes not in net.bus.name: {missing}")
        self.ctrl_pos = np.array([pos[n] for n in setup.controlled_nodes], dtype=int)
        self.ctrl_names = tuple(setup.controlled_nodes)

        sgen_names = self.plant.sgen.name.astype(str)
        idx = []
        for name in setup.manipulated_dgs:
            hit = self.plant.sgen.index[sgen_names == name]
            if len(hit) != 1:
                raise ValueError(
                    f"manipulated DG {name!r} must match exactly one sgen, got {len(hit)}"
                )
            idx.append(hit[0])
        self.dg_idx = np.array(idx)
        self.dg_names = tuple(setup.manipulated_dgs)
        sg = self.plant.sgen.loc[self.dg_idx]
        scaling = sg.scaling.to_numpy(dtype=float)
        on = sg.in_service.to_numpy(dtype=bool)
        self.scaling = scaling
        self.p = np.where(on, sg.p_mw.to_numpy(dtype=float) * scaling, 0.0)  # effective P (MW)
        self._check_finite()
        self.active = on & (np.abs(self.p) > cfg.p_zero_mw)
        if cfg.q_mode == "capability":
            self.active = on.copy()
        self.q_lo, self.q_hi = self._q_bounds(sg)
        self.q_net = sg.q_mvar.to_numpy(dtype=float) * scaling  # the caller's Q (Mvar)
        # the array solver, or why runopp solves this net instead (empty: the requested solver)
        self.fast: ReactivePowerOPF | None = None
        self.fast_note = ""
        self.plant_on_arrays = False  # plant points by the array power flow (else runpp)
        self.branch_limits = False  # runopp would limit branch currents: check the result
        if cfg.solver == "arrays":
            self._build_fast()

    def _check_finite(self) -> None:
        """ValueError naming the first in-service element with a non-finite power or set point
        (runpp and runopp would fail on it or silently return NaN)."""
        for tab, cols in (("sgen", ("p_mw", "q_mvar", "scaling")),
                          ("load", ("p_mw", "q_mvar", "scaling")),
                          ("ext_grid", ("vm_pu", "va_degree"))):
            df = self.plant[tab]
            on = df.in_service.to_numpy(dtype=bool)
            for col in cols:
                x = df[col].to_numpy(dtype=float)
                bad = np.flatnonzero(on & ~np.isfinite(x))
                if len(bad):
                    who = df.name.iloc[bad[0]] if "name" in df else df.index[bad[0]]
                    raise ValueError(f"net.{tab}.{col} of {who!r} must be finite, got "
                                     f"{x[bad[0]]}")

    def _build_fast(self) -> None:
        why = runopp_extras(self.plant, self.dg_idx)
        if why is None:
            try:
                arr = shared_network_arrays(self.plant)
            except NetworkModelError as exc:
                why = f"the network arrays cannot represent this net: {exc}"
        if why is not None:
            self.fast_note = f" (solved with pandapower runopp: {why})"
            return
        self.branch_limits = has_branch_limits(self.plant)
        self.arr_pos = self.plant.bus.index.get_indexer(arr.bus_index)  # net.bus positions
        self.mv_arr = self.mv[self.arr_pos]
        self.fast = ReactivePowerOPF(arr, self.plant.sgen.index.get_indexer(self.dg_idx),
                                     self.q_lo, self.q_hi)
        # With voltage-dependent loads the plant points stay runpp's: at a bus with a DG,
        # pandapower applies the ZIP fractions to the bus's net injection, not to the load
        # alone (tests/network/test_powerflow.py), so the array power flow is not its model.
        loads = np.abs(np.asarray(arr.load_s_pu)) > 0.0
        self.plant_on_arrays = not np.any(np.asarray(arr.load_zip)[loads] != 0.0)

    def _q_bounds(self, sg) -> tuple[np.ndarray, np.ndarray]:
        cfg, p = self.cfg, np.abs(self.p)
        if cfg.q_mode == "absorbing":
            lo, hi = q_from_pf(p, self.pf_min), q_from_pf(p, self.pf_max)
        elif cfg.q_mode == "two_sided":
            lo = q_from_pf(p, self.pf_min)
            hi = -lo
        else:
            cap = cfg.q_capability_mvar
            if cap is None:
                sn = sg.sn_mva.to_numpy(dtype=float)
                if np.any(~np.isfinite(sn)):
                    raise ValueError(
                        "q_mode='capability' without q_capability_mvar needs sgen.sn_mva"
                    )
                c = np.sqrt(np.maximum(sn**2 - p**2, 0.0))
            elif isinstance(cap, Mapping):
                missing = [n for n in self.dg_names if n not in cap]
                if missing:
                    raise ValueError(f"q_capability_mvar has no entry for {missing}")
                c = np.array([float(cap[n]) for n in self.dg_names])
            else:
                c = np.full(len(self.dg_names), float(cap))
            lo, hi = -c, c
        lo = np.where(self.active, lo, 0.0)
        hi = np.where(self.active, hi, 0.0)
        return lo.astype(float), hi.astype(float)

    # -- plant power flow --------------------------------------------------------------------
    def plant_point(self, q: np.ndarray) -> _Point:
        """``runpp`` of the caller's network with the manipulated DGs at ``q`` (Mvar)."""
        net = self.plant
        with np.errstate(divide="ignore", invalid="ignore"):
            q_set = np.where(self.scaling != 0.0, q / self.scaling, 0.0)
        net.sgen.loc[self.dg_idx, "q_mvar"] = q_set
        # numba=False (here and in runopp): pandapower's numba path JIT-compiles for seconds in
        # every new process and gains nothing on a network this size (the same references to
        # the last bit, losses to 1e-15; tested)
        pp.runpp(net, numba=False)
        losses = float(net.res_line.pl_mw.sum() + net.res_trafo.pl_mw.sum())
        if len(net.trafo3w):
            losses += float(net.res_trafo3w.pl_mw.sum())
        return _Point(
            q=np.asarray(q, dtype=float).copy(), vm=net.res_bus.vm_pu.to_numpy(), losses_mw=losses
        )

    def point(self, q: np.ndarray) -> _Point:
        """The plant point at ``q`` (Mvar): :meth:`plant_point` (``runpp``), or with the array
        solver on a net with constant-power loads the array power flow (the same model; the
        point that is returned is confirmed by ``runpp``). LoadflowNotConverged if it does not
        converge."""
        if self.fast is None or not self.plant_on_arrays:
            return self.plant_point(q)
        v = self.fast.power_flow(q, constant_power=False)
        if v is None:
            raise LoadflowNotConverged("the array power flow did not converge")
        return self._array_point(q, v)

    def _array_point(self, q: np.ndarray, v: np.ndarray) -> _Point:
        vm = np.full(len(self.bus_names), np.nan)
        vm[self.arr_pos] = np.abs(v)
        return _Point(q=np.asarray(q, dtype=float).copy(), vm=vm,
                      losses_mw=self.fast.losses_mw(v) if self.fast else math.nan)

    def band_violation(self, pt: _Point, v_lo: float, v_hi: float) -> tuple[float, float]:
        """(over-voltage, under-voltage) in p.u. of the MV buses of ``pt`` w.r.t. the band."""
        v = pt.vm[self.mv]
        return max(0.0, float(v.max()) - v_hi), max(0.0, v_lo - float(v.min()))

    # -- OPF ---------------------------------------------------------------------------------
    def opf_net(self, v_lo: float, v_hi: float) -> pp.pandapowerNet:
        """A fresh OPF copy: manipulated DGs controllable in Q, all else fixed, loss cost."""
        n = copy_net(self.plant)
        m = self.cfg.band_margin_pu
        n.bus["min_vm_pu"] = np.where(self.mv, v_lo + m, _UNCONSTRAINED_PU[0])
        n.bus["max_vm_pu"] = np.where(self.mv, v_hi - m, _UNCONSTRAINED_PU[1])
        # External grid: voltage pinned at its set point (controllable=True lets runopp move it).
        n.ext_grid["controllable"] = False
        for tab in ("gen", "storage", "load"):
            if len(n[tab]):
                n[tab]["controllable"] = False
        sg = n.sgen
        # Effective powers, scaling folded in, so bounds are in the same units as results.
        sg["p_mw"] = sg.p_mw * sg.scaling
        sg["q_mvar"] = sg.q_mvar * sg.scaling
        sg["scaling"] = 1.0
        sg["controllable"] = False
        ctrl = np.zeros(len(sg), dtype=bool)
        ctrl[sg.index.get_indexer(self.dg_idx)] = self.active
        sg["controllable"] = ctrl
        sg["min_p_mw"] = sg.p_mw
        sg["max_p_mw"] = sg.p_mw
        sg["min_q_mvar"] = 0.0
        sg["max_q_mvar"] = 0.0
        sg.loc[self.dg_idx, "min_q_mvar"] = self.q_lo
        sg.loc[self.dg_idx, "max_q_mvar"] = self.q_hi
        # Inactive manipulated DGs sit at Q = 0 (empty range).
        sg.loc[self.dg_idx[~self.active], "q_mvar"] = 0.0
        for tab in ("poly_cost", "pwl_cost"):
            if tab in n and len(n[tab]):
                n[tab] = n[tab].iloc[0:0]
        for eg in n.ext_grid.index[n.ext_grid.in_service]:
            pp.create_poly_cost(n, eg, "ext_grid", cp1_eur_per_mw=1.0)
        return n

    def solve(self, v_lo: float, v_hi: float) -> tuple[_Point | None, str, int]:
        """OPF on band ``[v_lo, v_hi]``, checked by a plant power flow (:meth:`point`).

        Returns the checked plant point (or None), a note, and the number of OPF solves.
        """
        if self.fast is None:
            return self._solve_runopp(v_lo, v_hi)
        m = self.cfg.band_margin_pu
        lo = np.where(self.mv_arr, v_lo + m, _UNCONSTRAINED_PU[0])
        hi = np.where(self.mv_arr, v_hi - m, _UNCONSTRAINED_PU[1])
        # like runopp's flat and power-flow starts: the middle of each Q range, then the
        # caller's Q (clipped into its range) if that is another start
        sol = self.fast.solve(lo, hi)
        solves = 1
        q_net = np.clip(np.where(self.active, self.q_net, 0.0), self.q_lo, self.q_hi)
        if not sol.converged and np.any(q_net != 0.5 * (self.q_lo + self.q_hi)):
            sol = self.fast.solve(lo, hi, q_net)
            solves = 2
        if not sol.converged:
            return None, f"the array OPF did not converge (SLSQP: {sol.message})", solves
        try:
            pt = self.point(sol.q_mvar)
        except LoadflowNotConverged:
            return None, "the power flow at the OPF point did not converge", solves
        err = float(np.max(np.abs(pt.vm[self.arr_pos] - np.abs(sol.v_pu))))
        return (*self._confirmed(pt, err, v_lo, v_hi, "the array OPF converged but the power "
                                 "flow with the net's loads is out of band", "OPF/plant"), solves)

    def _solve_runopp(self, v_lo: float, v_hi: float) -> tuple[_Point | None, str, int]:
        """:meth:`solve` by ``runopp``, confirmed by ``runpp``."""
        n = self.opf_net(v_lo, v_hi)
        solves = 0
        ok = False
        for init in ("flat", "pf"):
            solves += 1
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    pp.runopp(n, init=init, numba=False, **_OPF_TOLERANCES)
                ok = True
                break
            except (OPFNotConverged, LoadflowNotConverged):
                continue
        if not ok:
            return None, "runopp did not converge", solves
        q = n.res_sgen.q_mvar.to_numpy(dtype=float)[n.sgen.index.get_indexer(self.dg_idx)]
        q = np.clip(q, self.q_lo, self.q_hi)
        try:
            pt = self.plant_point(q)
        except LoadflowNotConverged:
            return None, "runpp at the OPF point did not converge", solves
        err = float(np.max(np.abs(pt.vm - n.res_bus.vm_pu.to_numpy())))
        return (*self._confirmed(pt, err, v_lo, v_hi, "runopp reported success but the "
                                 "confirming power flow is out of band", "OPF/runpp"), solves)

    def _confirmed(self, pt: _Point, err: float, v_lo: float, v_hi: float, failure: str,
                   mismatch: str) -> tuple[_Point | None, str]:
        """``pt`` with the note on the OPF's voltage mismatch ``err`` (p.u.) if its power flow
        is in the band, else None with ``failure`` and by how much (``mismatch`` names the two
        power flows compared)."""
        over, under = self.band_violation(pt, v_lo, v_hi)
        if over > _FEAS_TOL_PU or under > _FEAS_TOL_PU:
            return None, (f"{failure} (over {over:.2e}, under {under:.2e} p.u.; {mismatch} "
                          f"voltage mismatch {err:.1e} p.u.)")
        return pt, _mismatch_note(err)


def _mismatch_note(err: float) -> str:
    """The message's note on an OPF/plant voltage mismatch of ``err`` p.u. at the same Q."""
    return "" if err <= _MISMATCH_NOTE_PU else (
        f" (OPF and runpp voltages differ by up to {err:.1e} p.u. at the same Q: voltage-"
        "dependent loads? the OPF models loads as constant power, as runopp does; the "
        "references are runpp's)"
    )


def _pf_ref(
    p: np.ndarray, q: np.ndarray, active: np.ndarray, pf_min: float, p_zero: float
) -> np.ndarray:
    pf = pf_from_pq(p, q)
    pf = np.where(active & (q < 0.0) & (np.abs(p) > p_zero), pf, 1.0)
    # Q within its bounds already implies pf >= pf_min; the clip only removes round-off.
    return np.clip(pf, pf_min, 1.0)


def opf_references(
    net: pp.pandapowerNet,
    setup: ControlSetup | None = None,
    config: OPFConfig | None = None,
    *,
    cache: bool = True,
) -> OPFResult:
    """Solve the loss-minimising OPF and return voltage and power-factor references for the MPC.

    Parameters
    ----------
    net : pandapower.pandapowerNet
        The network at the current operating point (e.g. :func:`mvmpc.network.benchmark_net`). Not
        modified: all work is done on deep copies. Loads, DG active powers, the reactive powers of
        the DGs that are not manipulated, the OLTC tap and the external-grid voltage set point are
        taken as they are and held fixed.
    setup : ControlSetup, optional
        Controlled nodes and manipulated DGs (default :func:`mvmpc.network.control_setup`); also the
        default band and power-factor range.
    config : OPFConfig, optional
        Solver settings (default ``OPFConfig()``).
    cache : bool
        Look the result up by content first (default): see Caching below. ``False`` always
        solves.

    Returns
    -------
    OPFResult
        References from one operating point of the plant model (``runpp`` with the network's ZIP
        loads): ``v_ref_pu`` of the controlled nodes, ``pf_ref`` and ``q_mvar`` of the manipulated
        DGs, losses (MW), status and the band used.

    Notes
    -----
    Which buses carry the band: every MV bus (nominal voltage in (1, 36] kV: N02 ... N32), not just
    the eleven controlled nodes, because the paper's band is statutory. The 132 kV bus N01 is fixed
    by the external grid (not controllable, so ``runopp`` cannot lower it) and gets no band; the
    0.4 kV LV buses sit one MV/LV transformer drop (up to a few per cent) below their MV node, are
    not controlled by the paper's MPC, and would make low-voltage cases infeasible spuriously, so
    they get only the loose limits 0.5 ... 1.5 p.u.

    Infeasibility handling (``runopp`` raises ``OPFNotConverged`` for infeasible and for numerically
    failed problems alike, and an SLSQP failure does not tell them apart either):

    1. Solve on the nominal band; each solve is tried with ``init="flat"`` and then ``init="pf"``
       (array solver: from the middle of each Q range, then from the caller's Q).
       Success -> ``status="optimal"``.
    2. Otherwise run two extreme-point power flows, all manipulated DGs at their lowest Q (maximum
       absorption, pf_min) and at their highest Q. Since MV voltages rise with injected Q, the first
       gives the lowest reachable over-voltage and the second the least under-voltage. The side(s)
       still violated there are the infeasible side(s); if neither is, the failure is treated as
       numerical/coupled and both sides are widened. If the needed widening exceeds
       ``relax_max_pu``, go to 3. Else widen the violated side(s) to the first multiple of
       ``relax_step_pu`` that covers the extreme-point violation (capped at ``relax_max_pu``),
       then by further steps, the last one exactly ``relax_max_pu``, until the OPF solves ->
       ``status="relaxed"`` with the band used in
       ``v_min_used_pu`` / ``v_max_used_pu``. Within the widened band the OPF still minimises
       losses, so the relaxed point may use some of the extra band instead of the full
       power-factor range; ``v_ref`` is that consistent point, unclipped.
    3. Fallback (``status="fallback"``): of the two extreme points, the one with the smaller worst
       band violation (for over-voltage: every manipulated DG at pf_min); ``v_ref`` are its
       controlled-node voltages clipped into the nominal band, so the MPC is asked for the band
       edge while its power-factor references sit at the limit that pushes that way.

    ``v_ref`` and ``pf_ref`` always come from the same plant operating point (apart from the
    fallback clipping), so the MPC's two tracking terms (Q = 10 I on voltages, R = 0.1 on power
    factors) do not pull against each other at the reference.

    Caching: the result is a pure function of the net's input content, the set-up and the
    configuration, and a first solve costs 0.1 s (``runopp``: 0.3-0.8 s), so results are kept in a
    ``functools.lru_cache`` (:func:`_cached_solve`, 32 entries) keyed by
    :func:`mvmpc.network.content.net_fingerprint` of ``net``, ``setup`` and ``config`` (not by
    object identity: a net modified in place is a new key). Every call returns its own deep
    copy, marked ``cached=True`` on a hit. A configuration with a per-DG
    ``q_capability_mvar`` mapping (not hashable) is always solved.
    :func:`cached_opf_references` looks a result up without solving, and
    :func:`remember_opf_references` adds one solved in another process.
    """
    t0 = time.perf_counter()
    key = _cache_key(net, setup, config) if cache else None  # None: a q_capability_mvar mapping
    if key is None:
        return _solve(net, control_setup() if setup is None else setup,
                      OPFConfig() if config is None else config, t0)
    hits = _cached_solve.cache_info().hits
    res = _cached_solve(ByContent(net, key[0]), key[1], key[2])
    hit = _cached_solve.cache_info().hits > hits
    return replace(copy.deepcopy(res), solve_time_s=time.perf_counter() - t0, cached=hit)


def cached_opf_references(net: pp.pandapowerNet, setup: ControlSetup | None = None,
                          config: OPFConfig | None = None) -> OPFResult | None:
    """What :func:`opf_references` would return from its cache (its own copy, ``cached=True``),
    or None when it would have to solve; never solves.

    Parameters
    ----------
    net : pandapower.pandapowerNet
        The network (its content is the key).
    setup : ControlSetup, optional
        As in :func:`opf_references`.
    config : OPFConfig, optional
        As in :func:`opf_references`.
    """
    key = _cache_key(net, setup, config)
    if key is None:
        return None
    try:
        res = _cached_solve(ByContent(_NOT_CACHED, key[0]), key[1], key[2])
    except _NotCached:
        return None
    return replace(copy.deepcopy(res), solve_time_s=0.0, cached=True)


def remember_opf_references(net: pp.pandapowerNet, setup: ControlSetup | None,
                            config: OPFConfig | None, result: OPFResult) -> None:
    """Keep ``result``, solved elsewhere (in a worker process) on a net of the same content, in
    :func:`opf_references`' cache, as if it had been solved here.

    Parameters
    ----------
    net : pandapower.pandapowerNet
        The network it was solved on (or one of equal content).
    setup : ControlSetup or None
        As in :func:`opf_references`.
    config : OPFConfig or None
        As in :func:`opf_references`.
    result : OPFResult
        ``opf_references(net, setup, config)``'s result (copied in).
    """
    key = _cache_key(net, setup, config)
    if key is not None:
        _cached_solve(ByContent(_Solved(copy.deepcopy(result)), key[0]), key[1], key[2])


def _cache_key(net: pp.pandapowerNet, setup: ControlSetup | None, config: OPFConfig | None,
               ) -> tuple[str, ControlSetup, OPFConfig] | None:
    """(fingerprint, set-up, configuration), or None for a configuration that is not hashable
    (always solved)."""
    setup = control_setup() if setup is None else setup
    cfg = OPFConfig() if config is None else config
    try:
        hash((setup, cfg))
    except TypeError:
        return None
    return net_fingerprint(net), setup, cfg


class _NotCached(Exception):
    """A look-up found nothing (an exception: ``lru_cache`` keeps no entry for it)."""


_NOT_CACHED = object()  # the look-up's stand-in for a net: solving it is refused


@dataclass(frozen=True)
class _Solved:
    """A result solved elsewhere, standing in for the net it was solved on."""

    result: OPFResult


@lru_cache(maxsize=32)
def _cached_solve(net: ByContent, setup: ControlSetup, cfg: OPFConfig) -> OPFResult:
    """:func:`_solve` by content (the key drops its net once solved); never handed out. The key
    may stand for a look-up instead of a net (:func:`cached_opf_references`: nothing is stored)
    or for a result solved elsewhere (:func:`remember_opf_references`: it is stored)."""
    obj = net.release()
    if obj is _NOT_CACHED:
        raise _NotCached
    if isinstance(obj, _Solved):
        return obj.result
    return _solve(obj, setup, cfg, time.perf_counter())


def _solve(net: pp.pandapowerNet, setup: ControlSetup, cfg: OPFConfig, t0: float) -> OPFResult:
    """:func:`_solve_chain` on one BLAS thread, so that its result's last bits are the same in
    any process and on any number of cores (:mod:`mvmpc.blas_threads`)."""
    with one_blas_thread():
        return _solve_chain(net, setup, cfg, t0)


def _solve_chain(net: pp.pandapowerNet, setup: ControlSetup, cfg: OPFConfig,
                 t0: float) -> OPFResult:
    """The OPF and its fallback chain (the body of :func:`opf_references`).

    With the array solver on a net with constant-power loads the chain's plant points are array
    power flows and the point it returns is confirmed by ``runpp`` (the references are
    ``runpp``'s, as with ``runopp``); if the two differ by more than 1e-6 p.u. the arrays do not
    represent the net, and the whole chain is run again with ``runopp``. So it is when the net
    has branch loading limits (``runopp`` constrains the branch currents, the array solver does
    not) and the point the array solver returns (``optimal`` or ``relaxed``) exceeds one: below
    them it is also the optimum with them.
    """
    prob = _Problem(net, setup, cfg)
    pt, status, v_lo, v_hi, msg, n_solves, clip = _chain(prob)
    limits = prob.branch_limits and status != "fallback"
    if prob.plant_on_arrays or limits:
        why = None
        try:
            confirmed = prob.plant_point(pt.q)
            err = float(np.nanmax(np.abs(confirmed.vm - pt.vm))) if prob.plant_on_arrays else 0.0
        except LoadflowNotConverged:
            err = math.inf
        if not err <= _ARRAY_CHECK_PU:
            why = (f"the array power flow and runpp differ by {err:.1e} p.u. at the array "
                   "OPF's point")
        elif limits:
            # runopp's problem also limits the branch currents; the array OPF solved it without
            # them, so its optimum is runopp's as long as it keeps within them
            ratio, where = branch_limit_excess(prob.plant)
            if ratio > 1.0:
                why = f"the array OPF's point exceeds the branch loading limits ({where})"
        if why is not None:
            res = _solve_chain(net, setup, replace(cfg, solver="pandapower"), t0)
            return replace(res, n_opf_solves=res.n_opf_solves + n_solves,
                           message=f"{res.message} (solved with pandapower runopp: {why})")
        pt = confirmed
    return _result(prob, pt, status, v_lo, v_hi, msg + prob.fast_note, t0, n_solves, clip)


def _chain(prob: _Problem) -> tuple[_Point, str, float, float, str, int, bool]:
    """The fallback chain of :func:`opf_references`: the plant point, status, band used,
    message, number of OPF solves and whether ``v_ref`` is clipped."""
    cfg = prob.cfg
    n_solves = 0
    low = high = None
    proven = False
    if cfg.screen_infeasible:
        try:
            low, high = prob.point(prob.q_lo), prob.point(prob.q_hi)
        except LoadflowNotConverged:  # no screening; the chain below decides as without it
            low = high = None
        else:
            over, _ = prob.band_violation(low, prob.v_min, prob.v_max)
            _, under = prob.band_violation(high, prob.v_min, prob.v_max)
            proven = over > _FEAS_TOL_PU or under > _FEAS_TOL_PU
    first_failure = "not solved: the extreme points prove the band infeasible"
    if not proven:
        pt, note, k = prob.solve(prob.v_min, prob.v_max)
        n_solves += k
        if pt is not None:
            msg = f"optimal: OPF solved on the band [{prob.v_min:g}, {prob.v_max:g}] p.u.{note}"
            return pt, "optimal", prob.v_min, prob.v_max, msg, n_solves, False
        first_failure = note

    # Extreme points: lowest Q everywhere (max absorption) and highest Q everywhere.
    if low is None or high is None:
        low = prob.point(prob.q_lo)
        high = prob.point(prob.q_hi)
    over, _ = prob.band_violation(low, prob.v_min, prob.v_max)
    _, under = prob.band_violation(high, prob.v_min, prob.v_max)
    v_mv_low, v_mv_high = low.vm[prob.mv], high.vm[prob.mv]
    mv_names = prob.bus_names[prob.mv]
    why = []
    if over > 0:
        why.append(
            f"with every manipulated DG at its lowest Q ({_q_desc(cfg, prob.pf_min)}) the highest "
            f"MV voltage is still {v_mv_low.max():.4f} p.u. at {mv_names[v_mv_low.argmax()]} "
            f"> v_max {prob.v_max:g}"
        )
    if under > 0:
        why.append(
            f"with every manipulated DG at its highest Q the lowest MV voltage is still "
            f"{v_mv_high.min():.4f} p.u. at {mv_names[v_mv_high.argmin()]} < v_min {prob.v_min:g}"
        )
    if not why:
        why.append(f"the OPF failed ({first_failure}) although neither extreme point proves "
                   "infeasibility (numerical failure or coupled over/under-voltage)")
    reason = "; ".join(why)

    step, rmax = cfg.relax_step_pu, cfg.relax_max_pu
    widen_hi, widen_lo = (over > 0, under > 0) if (over > 0 or under > 0) else (True, True)
    eps = 1e-12
    # First widening: the smallest multiple of the step that covers the extreme-point violation
    # (a lower bound on the widening needed, since every MV voltage rises with every DG's Q).
    k_hi = max(1, math.ceil(over / step - eps)) if widen_hi else 0
    k_lo = max(1, math.ceil(under / step - eps)) if widen_lo else 0
    attempts: list[str] = []
    if max(over, under) <= rmax + eps and rmax > 0.0:
        while True:
            w_hi = min(k_hi * step, rmax)
            w_lo = min(k_lo * step, rmax)
            v_lo, v_hi = prob.v_min - w_lo, prob.v_max + w_hi
            pt, note, k = prob.solve(v_lo, v_hi)
            n_solves += k
            if pt is not None:
                return pt, "relaxed", v_lo, v_hi, (
                    f"relaxed: {reason}; OPF solved on the widened band [{v_lo:g}, {v_hi:g}] p.u."
                    f"{note}"), n_solves, False
            attempts.append(f"[{v_lo:g}, {v_hi:g}] ({note})")
            if (not widen_hi or w_hi >= rmax - eps) and (not widen_lo or w_lo >= rmax - eps):
                break
            k_hi += 1 if widen_hi else 0
            k_lo += 1 if widen_lo else 0

    # Fallback: the extreme point with the smaller worst violation of the nominal band.
    worst_low = max(prob.band_violation(low, prob.v_min, prob.v_max))
    worst_high = max(prob.band_violation(high, prob.v_min, prob.v_max))
    pt, which = (low, "lowest Q (maximum absorption)") if worst_low <= worst_high else (
        high, "highest Q")
    tried = f"; widened bands tried: {', '.join(attempts)}" if attempts else (
        f"; no widening within relax_max_pu={rmax:g} covers it")
    msg = (f"fallback: {reason}{tried}. Returned the power flow with every manipulated DG at its "
           f"{which}; v_ref clipped into [{prob.v_min:g}, {prob.v_max:g}] p.u.")
    return pt, "fallback", prob.v_min, prob.v_max, msg, n_solves, True


def _q_desc(cfg: OPFConfig, pf_min: float) -> str:
    if cfg.q_mode == "capability":
        return "minus its capability"
    return f"pf {pf_min:g} absorbing"


def _result(prob: _Problem, pt: _Point, status: str, v_lo: float, v_hi: float, message: str,
            t0: float, n_solves: int, clip: bool = False) -> OPFResult:
    v_ctrl = pt.vm[prob.ctrl_pos]
    if clip:
        v_ctrl = np.clip(v_ctrl, prob.v_min, prob.v_max)
    pf_floor = prob.pf_min if prob.cfg.q_mode != "capability" else 0.0
    pf = _pf_ref(prob.p, pt.q, prob.active, pf_floor, prob.cfg.p_zero_mw)
    return OPFResult(
        v_ref_pu={n: float(v) for n, v in zip(prob.ctrl_names, v_ctrl, strict=True)},
        pf_ref={n: float(v) for n, v in zip(prob.dg_names, pf, strict=True)},
        q_mvar={n: float(v) for n, v in zip(prob.dg_names, pt.q, strict=True)},
        q_bounds_mvar={
            n: (float(lo), float(hi))
            for n, lo, hi in zip(prob.dg_names, prob.q_lo, prob.q_hi, strict=True)
        },
        v_mv_pu={str(n): float(v) for n, v in zip(prob.bus_names[prob.mv], pt.vm[prob.mv],
                                                   strict=True)},
        losses_mw=pt.losses_mw,
        status=status,  # type: ignore[arg-type]
        v_min_used_pu=float(v_lo),
        v_max_used_pu=float(v_hi),
        message=message,
        solve_time_s=time.perf_counter() - t0,
        n_opf_solves=n_solves,
    )
