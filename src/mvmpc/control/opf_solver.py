"""The reference OPF of :mod:`mvmpc.control.opf` solved on the network's arrays.

The same optimisation problem as ``pandapower.runopp`` is given in :func:`mvmpc.control.opf.
opf_references` (its module docstring states it once), in the reduced space of the few
decision variables:

    minimise    P_slack(q)                        (MW: the network's losses plus a constant)
    subject to  q_lo <= q <= q_hi                 (Mvar, each manipulated DG's range)
                v_lo_b <= |V_b(q)| <= v_hi_b      (p.u., every non-slack bus b)

where ``V(q)`` is the AC power flow of the network with the manipulated DGs injecting ``q``
(positive injected, :mod:`mvmpc.conventions`), every other injection and the external-grid
voltage(s) fixed, and the loads at **constant power** (what ``runopp`` models, whatever the
net's ZIP data: :meth:`ReactivePowerOPF.solve` zeroes them; :meth:`ReactivePowerOPF.power_flow`
evaluates either model). ``P_slack`` is the total active power the external grid(s) deliver,
``sum_s Re(V_s conj((Y V)_s))``: with the loads and the DG active powers fixed it differs from
the losses by a constant, so it is ``runopp``'s objective (a cost of 1 per MW on every external
grid's P).

Method: scipy's SLSQP (sequential least squares programming: a BFGS quasi-Newton SQP with an
active-set QP per step) over the manipulated DGs whose range is not empty. Every evaluation is
one power flow on the factorised admittance matrix
(:class:`mvmpc.network.powerflow.FactorisedNetwork`, warm-started from the last one); the exact
gradients ``d|V|/dQ`` and ``dP_slack/dQ`` come from one solve with the power-flow Jacobian at the
point (:meth:`mvmpc.network.jacobian.PolarJacobian.sensitivities` with ``slack_power=True``).
With five variables a solve takes 15-25 iterations, about as many power flows and Jacobians,
20-40 ms on the benchmark.

A solve that SLSQP does not finish with success, or whose end point is out of the bounds or
out of the band by more than 1e-9 p.u., is reported as not converged with SLSQP's message
(e.g. "Inequality constraints incompatible" when the band cannot be met, "Iteration limit
reached"); the caller's fallback chain decides what that means.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from mvmpc.network.arrays import NetworkArrays
from mvmpc.network.jacobian import PolarJacobian
from mvmpc.network.powerflow import FactorisedNetwork

__all__ = ["ArrayOPFSolution", "ReactivePowerOPF", "branch_limit_excess", "has_branch_limits",
           "runopp_extras"]

#: Tolerance (p.u.) on the band and (Mvar) on the bounds at an accepted SLSQP end point.
FEASIBILITY_TOL = 1e-9
#: SLSQP's ``ftol``: the objective's change (MW) and the constraint violation (p.u.) at which
#: it stops. Smaller gains nothing: the power flow's own tolerance (1e-12 p.u.) is the floor.
SLSQP_FTOL = 1e-12
#: Iteration limit of one SLSQP solve (successful solves on the benchmark need 15-25).
SLSQP_MAX_ITER = 200
#: An end point this close (Mvar) to a bound is put on it.
BOUND_SNAP_MVAR = 1e-12
#: Power-flow tolerance (p.u., largest voltage update) of every evaluation.
PF_TOL = 1e-12


@dataclass(frozen=True)
class ArrayOPFSolution:
    """Outcome of :meth:`ReactivePowerOPF.solve`.

    Attributes
    ----------
    q_mvar : ndarray, shape (n_dg,)
        Reactive power of every manipulated DG (Mvar, positive injected) at the end point; the
        DGs with an empty range sit at their bound.
    v_pu : ndarray of complex, shape (n_bus,)
        Complex bus voltages (p.u., the arrays' bus order) of the constant-power power flow at
        ``q_mvar``: the OPF's own voltages.
    p_slack_mw : float
        Active power delivered by the external grid(s) at that point (MW): the objective.
    converged : bool
        SLSQP finished with success at a point within the bounds and the band (to
        :data:`FEASIBILITY_TOL`).
    message : str
        SLSQP's message, or why the end point was refused.
    iterations : int
        SLSQP iterations.
    n_power_flows : int
        Power flows evaluated (each Jacobian is taken at one of them).
    """

    q_mvar: NDArray[np.float64]
    v_pu: NDArray[np.complex128]
    p_slack_mw: float
    converged: bool
    message: str
    iterations: int
    n_power_flows: int


class _Band(NamedTuple):
    """The buses whose voltage is bounded below / above, and the bounds (p.u.)."""

    b_lo: NDArray[np.intp]
    b_hi: NDArray[np.intp]
    v_lo: NDArray[np.float64]
    v_hi: NDArray[np.float64]


class ReactivePowerOPF:
    """The loss-minimising reactive-power OPF of the module docstring on one network's arrays.

    Parameters
    ----------
    arrays : NetworkArrays
        The network at the operating point (:func:`mvmpc.network.content.shared_network_arrays`):
        admittance matrix, slacks, loads, every static generator's power.
    dg_sgen_pos : array_like of int, shape (n_dg,)
        Positions of the manipulated DGs among ``arrays.sgen_names``. Their reactive power in
        ``arrays`` is ignored (replaced by the decision variables); their active power is kept.
    q_lo_mvar, q_hi_mvar : array_like, shape (n_dg,)
        Range of each manipulated DG's reactive power (Mvar, positive injected; finite,
        ``q_lo <= q_hi``; equal bounds fix the DG).

    Raises
    ------
    ValueError
        If a position is out of range or repeated, the bounds are not finite or crossed, or
        the arrays' powers or slack voltages are not finite.
    """

    def __init__(self, arrays: NetworkArrays, dg_sgen_pos: ArrayLike, q_lo_mvar: ArrayLike,
                 q_hi_mvar: ArrayLike) -> None:
        pos = np.asarray(dg_sgen_pos, dtype=np.int64).ravel()
        n_sgen = len(arrays.sgen_names)
        if np.any(pos < 0) or np.any(pos >= n_sgen) or len(np.unique(pos)) != len(pos):
            raise ValueError(f"dg_sgen_pos must be distinct positions in [0, {n_sgen})")
        lo = np.asarray(q_lo_mvar, dtype=float).ravel()
        hi = np.asarray(q_hi_mvar, dtype=float).ravel()
        if lo.shape != pos.shape or hi.shape != pos.shape:
            raise ValueError(f"q_lo_mvar and q_hi_mvar need one value per DG ({len(pos)})")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo > hi):
            raise ValueError("reactive-power bounds must be finite with q_lo <= q_hi")
        for name, a in (("load powers", arrays.load_s_pu), ("sgen powers", arrays.sgen_s_pu),
                        ("slack voltages", arrays.v_slacks)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"the network's {name} must be finite")
        self.arrays = arrays
        self.base_mva = float(arrays.base_mva)
        self.fac = FactorisedNetwork(arrays.ybus, arrays.slacks)
        self.q_lo, self.q_hi = lo, hi
        self.free = lo < hi
        self.dg_bus = np.asarray(arrays.sgen_bus, dtype=np.int64)[pos]
        s = np.array(arrays.sgen_s_pu, dtype=complex)
        s[pos] = s[pos].real  # the manipulated DGs' Q is the decision variable
        self._s_base = np.zeros(len(arrays.bus_names), dtype=complex)
        np.add.at(self._s_base, np.asarray(arrays.sgen_bus, dtype=np.int64), s)
        self._no_zip = np.zeros_like(np.asarray(arrays.load_zip, dtype=float))
        self.non_slack = np.setdiff1d(np.arange(len(arrays.bus_names)), arrays.slacks)
        self._slack_rows = arrays.ybus[arrays.slacks]
        self._v_last: NDArray[np.complex128] | None = None

    # -- the model ---------------------------------------------------------------------------
    def power_flow(self, q_mvar: ArrayLike, *, constant_power: bool = True,
                   ) -> NDArray[np.complex128] | None:
        """Complex bus voltages (p.u., the arrays' bus order) with the manipulated DGs at
        ``q_mvar``; None if the power flow does not converge.

        Parameters
        ----------
        q_mvar : array_like, shape (n_dg,)
            Reactive power of each manipulated DG (Mvar, positive injected).
        constant_power : bool
            Loads at constant power (the OPF's model, default) or by the net's ZIP data (the
            plant model of ``runpp``).
        """
        q = np.asarray(q_mvar, dtype=float)
        if q.shape != self.q_lo.shape or not np.all(np.isfinite(q)):
            raise ValueError(f"q_mvar needs {len(self.q_lo)} finite values")
        s = self._s_base.copy()
        np.add.at(s, self.dg_bus, 1j * q / self.base_mva)
        arr = self.arrays
        zip_ = self._no_zip if constant_power else arr.load_zip
        v, _, _, ok = self.fac.solve(arr.v_slacks, s, arr.load_bus, arr.load_s_pu, zip_,
                                     v0=self._v_last, tol=PF_TOL)
        if not ok or not np.all(np.isfinite(v)):
            self._v_last = None
            return None
        self._v_last = v
        return v

    def p_slack_mw(self, v: NDArray[np.complex128]) -> float:
        """Active power (MW) the external grid(s) deliver at the bus voltages ``v`` (p.u.).

        Parameters
        ----------
        v : ndarray of complex, shape (n_bus,)
            A power-flow solution (p.u.).
        """
        s = v[self.arrays.slacks] * np.conj(self._slack_rows @ v)
        return float(np.sum(s.real)) * self.base_mva

    def losses_mw(self, v: NDArray[np.complex128]) -> float:
        """Active power (MW) absorbed by the admittance matrix's elements (lines, transformers,
        shunts) at the bus voltages ``v``: ``Re(sum_b V_b conj((Y V)_b))``.

        Parameters
        ----------
        v : ndarray of complex, shape (n_bus,)
            A power-flow solution (p.u.).
        """
        return float(np.sum((v * np.conj(self.arrays.ybus @ v)).real)) * self.base_mva

    # -- the optimisation --------------------------------------------------------------------
    def solve(self, v_min_pu: ArrayLike, v_max_pu: ArrayLike,
              q0_mvar: ArrayLike | None = None) -> ArrayOPFSolution:
        """Minimise ``P_slack`` over the manipulated DGs' Q with every bus in its band.

        Parameters
        ----------
        v_min_pu, v_max_pu : array_like, shape (n_bus,)
            Band of every bus (p.u., the arrays' bus order; the slack buses' entries are not
            used, an infinite entry is no limit).
        q0_mvar : array_like, shape (n_dg,), optional
            Start (Mvar); default the middle of each range.

        Returns
        -------
        ArrayOPFSolution

        Raises
        ------
        ValueError
            If a band entry is NaN or a start value is not finite.
        """
        band = self._band(v_min_pu, v_max_pu)
        b_lo, b_hi, v_lo, v_hi = band
        n_bus = len(self.arrays.bus_names)
        free = self.free
        q_full = self._start(q0_mvar)
        inj = self.dg_bus[free]
        base = self.base_mva
        count = {"pf": 0}
        memo: dict[str, object] = {}
        self._v_last = None

        def point(x: NDArray[np.float64]) -> dict:
            """The power flow at ``x`` (memoised: SLSQP asks f, g and the constraints there)."""
            key = x.tobytes()
            if memo.get("key") != key:
                q = q_full.copy()
                q[free] = x
                count["pf"] += 1
                v = self.power_flow(q)
                memo.clear()
                memo.update(key=key, v=v, vm=None if v is None else np.abs(v))
            return memo

        # the Jacobian's structure once per solve; only reactive-power columns are asked for
        jac = PolarJacobian(self.arrays.ybus, np.unique(np.asarray(self.arrays.slacks)))
        no_p = np.zeros(0, dtype=np.int64)
        inj = np.asarray(inj, dtype=np.int64)

        def grads(x: NDArray[np.float64]) -> dict:
            d = point(x)
            if "dvm" not in d:
                if d["v"] is None:
                    d["dvm"] = np.full((n_bus, len(inj)), np.nan)
                    d["dps"] = np.full(len(inj), np.nan)
                else:
                    _, dvq, _, dpq = jac.sensitivities(d["v"], no_p, q_bus=inj,
                                                       slack_power=True)
                    d["dvm"], d["dps"] = dvq / base, dpq  # per Mvar; MW per Mvar
            return d

        def f(x):
            v = point(x)["v"]
            return np.nan if v is None else self.p_slack_mw(v)

        def g(x):
            return grads(x)["dps"]

        def c(x):
            vm = point(x)["vm"]
            if vm is None:
                return np.full(len(b_hi) + len(b_lo), np.nan)
            return np.concatenate([v_hi - vm[b_hi], vm[b_lo] - v_lo])

        def dc(x):
            dvm = grads(x)["dvm"]
            return np.vstack([-dvm[b_hi], dvm[b_lo]])

        x0 = q_full[free]
        if len(x0) == 0:  # nothing to decide: the fixed point is the answer if it is in band
            res_x, ok, msg, nit = x0, True, "no free variable", 0
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                r = minimize(f, x0, jac=g, method="SLSQP",
                             bounds=list(zip(self.q_lo[free], self.q_hi[free], strict=True)),
                             constraints=[{"type": "ineq", "fun": c, "jac": dc}],
                             options={"ftol": SLSQP_FTOL, "maxiter": SLSQP_MAX_ITER})
            res_x, ok, msg, nit = np.asarray(r.x, dtype=float), bool(r.success), str(r.message), \
                int(r.nit)
        return self._end_point(q_full, res_x, band, ok, msg, nit, count["pf"])

    def _band(self, v_min_pu: ArrayLike, v_max_pu: ArrayLike) -> _Band:
        """The non-slack buses with a finite lower / upper limit, and those limits; ValueError
        for a band of the wrong length or with a NaN."""
        lo_all = np.asarray(v_min_pu, dtype=float)
        hi_all = np.asarray(v_max_pu, dtype=float)
        n_bus = len(self.arrays.bus_names)
        if lo_all.shape != (n_bus,) or hi_all.shape != (n_bus,):
            raise ValueError(f"v_min_pu and v_max_pu need one value per bus ({n_bus})")
        if np.any(np.isnan(lo_all)) or np.any(np.isnan(hi_all)):
            raise ValueError("the voltage band must not contain NaN")
        ns = self.non_slack
        b_lo = ns[np.isfinite(lo_all[ns])]
        b_hi = ns[np.isfinite(hi_all[ns])]
        return _Band(b_lo, b_hi, lo_all[b_lo], hi_all[b_hi])

    def _start(self, q0_mvar: ArrayLike | None) -> NDArray[np.float64]:
        """Every DG's Q at the start (Mvar): a fixed one at its value, a free one at ``q0_mvar``
        clipped to its range (default the middle of the range); ValueError for a bad start."""
        free = self.free
        q_full = np.where(free, 0.5 * (self.q_lo + self.q_hi), self.q_lo)
        if q0_mvar is not None:
            q0 = np.asarray(q0_mvar, dtype=float)
            if q0.shape != q_full.shape or not np.all(np.isfinite(q0)):
                raise ValueError(f"q0_mvar needs {len(q_full)} finite values")
            q_full[free] = np.clip(q0, self.q_lo, self.q_hi)[free]
        return q_full

    def _end_point(self, q_full: NDArray[np.float64], res_x: NDArray[np.float64], band: _Band,
                   ok: bool, msg: str, nit: int, n_pf: int) -> ArrayOPFSolution:
        """The solution at the optimiser's end point ``res_x``: clipped and snapped to the Q
        bounds, its power flow, and not ``ok`` if it is out of band or out of the Q range."""
        free = self.free
        b_lo, b_hi, v_lo, v_hi = band
        q = q_full.copy()
        q[free] = np.clip(res_x, self.q_lo[free], self.q_hi[free])
        # SLSQP ends a round-off away from an active bound (-6e-17 for 0): put it there
        q = np.where(np.abs(q - self.q_lo) <= BOUND_SNAP_MVAR, self.q_lo, q)
        q = np.where(np.abs(q - self.q_hi) <= BOUND_SNAP_MVAR, self.q_hi, q)
        v = self.power_flow(q)
        n_pf += 1
        if v is None:
            return ArrayOPFSolution(q, np.full(len(self.arrays.bus_names), np.nan + 0j), np.nan,
                                    False, f"{msg}; the power flow at the end point did not "
                                    "converge", nit, n_pf)
        vm = np.abs(v)
        over = float(np.max(vm[b_hi] - v_hi, initial=0.0))
        under = float(np.max(v_lo - vm[b_lo], initial=0.0))
        out_q = float(np.max(np.abs(q[free] - res_x), initial=0.0))
        if ok and max(over, under) > FEASIBILITY_TOL:
            ok, msg = False, (f"{msg}, but the end point is out of band by "
                              f"{max(over, under):.1e} p.u.")
        elif ok and out_q > FEASIBILITY_TOL:
            ok, msg = False, f"{msg}, but the end point is out of the Q range by {out_q:.1e} Mvar"
        return ArrayOPFSolution(q, v, self.p_slack_mw(v), ok, msg, nit, n_pf)


def _rate_a_mva(net: Any) -> dict[str, NDArray[np.float64]]:
    """Per line and transformer, the limit ``runopp`` puts on it (pandapower's ``RATE_A``, MVA
    at 1 p.u. voltage: a current limit, pandapower's ``OPF_FLOW_LIM=2``); NaN where there is
    none (no number, 0, or out of service)."""
    out = {}
    for tab in ("line", "trafo"):
        df = net[tab]
        if "max_loading_percent" not in df or not len(df):
            out[tab] = np.full(len(df), np.nan)
            continue
        on = df.in_service.to_numpy(dtype=bool)
        try:
            ml = np.asarray(df.max_loading_percent, dtype=float)
        except (TypeError, ValueError):  # unreadable: a limit of 0 MVA, which nothing meets
            out[tab] = np.where(on, 0.0, np.nan)
            continue
        if tab == "line":
            vn = net.bus.vn_kv.loc[df.from_bus].to_numpy(dtype=float)
            rate = (ml / 100.0 * df.max_i_ka.to_numpy(dtype=float) * df.df.to_numpy(dtype=float)
                    * df.parallel.to_numpy(dtype=float) * vn * np.sqrt(3.0))
        else:
            rate = ml / 100.0 * df.sn_mva.to_numpy(dtype=float)
        out[tab] = np.where(on & np.isfinite(ml) & (ml != 0.0), rate, np.nan)
    return out


def has_branch_limits(net: Any) -> bool:
    """Whether ``runopp`` would limit a branch current of ``net`` (an in-service line or
    transformer with a non-zero ``max_loading_percent``).

    Parameters
    ----------
    net : pandapowerNet
        The network.
    """
    return any(bool(np.any(~np.isnan(r))) for r in _rate_a_mva(net).values())


def branch_limit_excess(net: Any) -> tuple[float, str]:
    """How far the power flow in ``net``'s result tables (``runpp``) exceeds ``runopp``'s branch
    limits: the largest ratio of a branch end's current to its limit,
    ``|S_end| / |V_end| / RATE_A`` (MVA per p.u. voltage over MVA), and which branch it is.

    Parameters
    ----------
    net : pandapowerNet
        A network after ``runpp``.

    Returns
    -------
    ratio : float
        The largest ratio (0 without limits; above 1: a limit exceeded).
    where : str
        The branch and its ratio in per cent, e.g. ``"line 'L7' at 104.2 %"``.
    """
    worst, where = 0.0, ""
    vm = net.res_bus.vm_pu
    ends = {"line": (("from_bus", "p_from_mw", "q_from_mvar"), ("to_bus", "p_to_mw", "q_to_mvar")),
            "trafo": (("hv_bus", "p_hv_mw", "q_hv_mvar"), ("lv_bus", "p_lv_mw", "q_lv_mvar"))}
    for tab, rate in _rate_a_mva(net).items():
        limited = ~np.isnan(rate)
        if not np.any(limited):
            continue
        df, res = net[tab], net[f"res_{tab}"]
        for bus, p, q in ends[tab]:
            i_end = np.hypot(res[p].to_numpy(dtype=float), res[q].to_numpy(dtype=float)) / (
                vm.loc[df[bus]].to_numpy(dtype=float))
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(limited, i_end / rate, 0.0)
            ratio = np.where(limited & ~np.isfinite(ratio), np.inf, ratio)  # unknown: exceeded
            k = int(np.argmax(ratio))
            if ratio[k] > worst:
                name = df.name.iloc[k] if "name" in df else df.index[k]
                worst, where = float(ratio[k]), f"{tab} {name!r} at {100.0 * ratio[k]:.1f} %"
    return worst, where


def runopp_extras(net: Any, dg_idx: ArrayLike) -> str | None:
    """What ``runopp`` would add on ``net`` to the OPF of the module docstring (so the array
    solver would solve another problem), or None.

    Checked: external-grid P/Q limits (``min_p_mw`` ... ``max_q_mvar``), reactive capability
    curves of the manipulated DGs (``runopp`` takes their Q limits from the curve) and
    three-winding transformer loading limits. Line and two-winding transformer loading limits
    are not in this list: the array solver's optimum is checked against them afterwards
    (:func:`branch_limit_excess`). What the arrays cannot represent at all (gen, xward, a
    three-winding transformer not yet made its star equivalent, ...) is refused by
    :func:`mvmpc.network.arrays.network_arrays`.

    Parameters
    ----------
    net : pandapowerNet
        The caller's network (not modified).
    dg_idx : array_like
        ``net.sgen`` index labels of the manipulated DGs.

    Returns
    -------
    str or None
        What ``runopp`` would add, naming the table and column.
    """
    def finite(tab: str, col: str) -> bool:
        """Any in-service row of ``net[tab]`` with a number in ``col``."""
        df = net[tab] if tab in net else None
        if df is None or col not in df or not len(df):
            return False
        try:
            x = np.asarray(df[col], dtype=float)
        except (TypeError, ValueError):
            return True
        return bool(np.any(df.in_service.to_numpy(dtype=bool) & np.isfinite(x)))

    if finite("trafo3w", "max_loading_percent"):
        return "branch loading limits (net.trafo3w.max_loading_percent)"
    for col in ("min_p_mw", "max_p_mw", "min_q_mvar", "max_q_mvar"):
        if finite("ext_grid", col):
            return f"external-grid power limits (net.ext_grid.{col})"
    sg = net.sgen
    if "reactive_capability_curve" in sg:
        curve = sg.reactive_capability_curve.loc[dg_idx].to_numpy()
        if np.any(curve == True):  # noqa: E712 - object column with None / NaN
            return "reactive capability curves of manipulated DGs (net.sgen)"
    return None
