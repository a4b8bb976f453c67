"""A quasi-static plant for long (day-long) studies: algebraic network, first-order DG responses.

:class:`QuasiStaticPlant` has the public interface of :class:`mvmpc.plant.Plant` (``measure``,
``apply``, ``advance``, ``schedule``, ``references``, ``pf_references``, ``load_power``,
``losses_mw``, ``grid_power``, ``tap_pos``, ``t_s``, ``dg_names``, ``bus_names``, ``stats``,
``tap_operations``), so the closed loops that drive the RMS plant can drive it by duck typing.

Modelling statement
-------------------
* DGs: the state of each DG is its terminal active power P and reactive power Q. P follows its
  reference through a first-order lag of the prime-mover time constant
  (``MachineData.prime_mover_t_s``, 1 s); Q follows its reference through a first-order lag of the
  AVR closed-loop time constant (``MachineData.avr.tau_cl_s``, 2 s). The RMS plant's Q-tracking AVR
  is tuned to exactly that first-order closed loop (pole-zero cancellation), so this is the
  consistent reduction of the synchronous machine + AVR. Converter DGs (``dg_models`` =
  ``"inverter"``) use their own ``tp_s`` / ``tq_s`` (their current limit is not modelled);
  classical machines (``"sync2"``) are treated like ``"sync5"`` (the quasi-static DG always tracks
  its Q reference). In pf mode the reference is ``Q_ref = -P tan(acos pf)`` with the DG's present
  P, as in the RMS plant's AVR. The two lags are integrated exactly (exponential discretisation,
  closed form of the cascade P -> Q_ref -> Q), so the step only decides where the network is solved.
* Network: at each internal step (``step_s``, 2 s by default, or the requested interval if shorter;
  also at every event and tap operation) the algebraic network is solved with the fixed-point
  power flow of :class:`mvmpc.network.powerflow.FactorisedNetwork` (same iteration), compiled on
  the sparse LU factors of ``Y_oo`` kept per tap position, warm-started from the previous
  solution. DGs are PQ
  injections. Dense exogenous profiles (a day of load and DG curves) enter through
  :meth:`set_exogenous`.
* Loads: voltage dependent relative to their initial voltage V0, the same :class:`LoadModel` as the
  RMS plant, with the consumption at the initial power flow as the nominal value (what
  :class:`~mvmpc.plant.events.LoadScale` scales).
* OLTC, events, tap refusals and stuck taps: as in the RMS plant (command executed after
  ``PlantConfig.tap_operating_time_s``). A tripped DG injects nothing and its P, Q freeze.
* What the reduction leaves out: the electromechanical and flux dynamics. A network change (load
  step, tap) moves the RMS machines' Q instantaneously before their AVRs pull it back; here Q does
  not move. In steady state the RMS machine's terminal P is its P reference less the stator loss
  ``ra I^2``; here it is the reference itself. Hence voltages agree to about 1e-3 p.u. during
  transients and 1e-5 p.u. once settled on the benchmark (``tests/plant/test_quasi_static.py``).

``PlantConfig.step_s``, ``network_tol_pu``, ``newton_tol`` and ``max_newton`` (RMS integration
options) are not used; the network tolerance of the power flow is ``tol_pu``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np
import pandapower as pp
from numpy.typing import NDArray
from scipy import sparse

from mvmpc.network.arrays import NetworkArrays
from mvmpc.network.content import shared_network_arrays
from mvmpc.network.net_copy import copy_net
from mvmpc.network.powerflow import FactorisedNetwork, fixed_point_iteration
from mvmpc.plant.common import PlantBase, SimulationError, checked_dg_net, kpf
from mvmpc.plant.devices import PlantConfig
from mvmpc.plant.quasi_static_kernels import (
    dg_injections,
    load_injections,
    propagate_lags,
)
from mvmpc.plant.simulator import SolverStats

QS_PLANT_VERSION = "qs-1"
"""Changes whenever the quasi-static plant's equations change."""


class _TapNetwork:
    """What the quasi-static plant needs of the network at one tap position (built once)."""

    def __init__(self, arr: NetworkArrays) -> None:
        self.arr = arr
        self.fac = FactorisedNetwork(arr.ybus, arr.slacks)
        others = self.fac.others
        slacks = np.asarray(arr.slacks, dtype=np.int64)
        y = sparse.csr_matrix(arr.ybus, dtype=complex)
        y_o = y[others]
        self.lu = self.fac.sparse_lu  # the factors of Y_oo the compiled iteration works on
        self.v_noload = self.lu.solve(-(y_o[:, slacks] @ np.asarray(arr.v_slacks)))
        self.others = others
        self.slacks = slacks
        self.v_slacks = np.asarray(arr.v_slacks, dtype=complex)
        self.opos = self.fac.opos  # bus position -> position among the non-slack buses, -1
        self.slack_rows = y[slacks]  # for the grid power
        # the loads' positions among the non-slack buses, and which loads are there (None: all;
        # a load at a slack bus does not enter the non-slack buses' equations)
        lp = self.opos[np.asarray(arr.load_bus)]
        on = lp >= 0
        self.load_pos = lp[on]
        self.load_mask: NDArray[np.bool_] | None = None if on.all() else on


class QuasiStaticPlant(PlantBase):
    """Quasi-static simulation of a pandapower network (same interface as :class:`Plant`).

    Parameters
    ----------
    net : pandapowerNet
        As for :class:`~mvmpc.plant.Plant` (not modified; every in-service sgen is a DG with a
        positive ``sn_mva``).
    config : PlantConfig, optional
        Load model, machine data (time constants), DG models and the tap operating time are used.
    oltc : str or sequence of str, optional
        Name(s) of the tap-changing transformer(s), as for :class:`~mvmpc.plant.Plant`.
    initial_pf : mapping of DG name to float, optional
        Start these DGs in power-factor mode at this (absorbing) power factor.
    step_s : float
        Largest interval between two network solutions (s); default 2 s, the controller's T.
        The trajectories do not depend on it (the DG lags are integrated exactly and the network
        is algebraic): it only sets how often a voltage collapse is looked for between two
        measurements.
    tol_pu : float
        Convergence threshold of the fixed-point power flow (largest voltage update, p.u.).
    max_iter : int
        Fixed-point iterations per solution before :class:`SimulationError`.
    """

    def __init__(
        self,
        net: pp.pandapowerNet,
        config: PlantConfig | None = None,
        *,
        oltc: str | Sequence[str] | None = None,
        initial_pf: dict[str, float] | None = None,
        step_s: float = 2.0,
        tol_pu: float = 1e-12,
        max_iter: int = 100,
    ) -> None:
        if not (math.isfinite(step_s) and step_s > 0):
            raise ValueError(f"step_s must be a positive number of seconds, got {step_s}")
        self.config = cfg = config or PlantConfig()
        self.step_s = float(step_s)
        self._tol = float(tol_pu)
        self._max_iter = int(max_iter)
        net = copy_net(net)
        initial_pf = checked_dg_net(net, initial_pf)
        self._net = net

        self._attach_oltc(net, oltc)
        self._by_tap: dict[tuple[int, ...], _TapNetwork] = {}
        tn = self._network(self._tap_key())
        arr, fac = tn.arr, tn.fac
        self._index_network(arr)
        nd = len(self.dg_names)

        # DG states and references (MW, Mvar)
        s_dg = arr.sgen_s_pu * self._base
        self._p = s_dg.real.astype(float).copy()
        self._q = s_dg.imag.astype(float).copy()
        self._p_ref = self._p.copy()
        self._q_ref = self._q.copy()
        self._kpf = np.zeros(nd)
        self._qmode = np.zeros(nd, dtype=bool)  # True: pf mode
        for name, pf in initial_pf.items():
            i = self._dg_pos[name]
            self._qmode[i] = True
            self._kpf[i] = kpf(pf)
            self._q[i] = -self._p[i] * self._kpf[i]
        self._online = np.ones(nd, dtype=bool)
        unknown = set(cfg.dg_models) - set(self.dg_names)
        if unknown:
            raise KeyError(f"dg_models names unknown DGs {sorted(unknown)}")
        md = cfg.machine_data
        inv = np.array([cfg.dg_models.get(n, "sync5") == "inverter" for n in self.dg_names],
                       dtype=bool)
        self._tp = np.where(inv, md.inverter.tp_s, md.prime_mover_t_s).astype(float)
        self._tq = np.where(inv, md.inverter.tq_s, md.avr.tau_cl_s).astype(float)
        self._q_capability = bool(cfg.reactive_capability)
        # under-excitation limit of the synchronous DGs (converters: their current limit)
        self._q_uel = np.where(inv, -np.inf, md.avr.q_min_pu * self.sn_mva)
        self._decays: dict[float, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        self._dg_bus = arr.sgen_bus

        # initial power flow, loads referred to it
        self._load_bus = arr.load_bus
        self._load_on = np.ones(len(self.load_names), dtype=bool)
        s_fixed = np.zeros(len(self.bus_names), dtype=complex)
        np.add.at(s_fixed, self._dg_bus, (self._p + 1j * self._q) / self._base)
        v, _, err, ok = fac.solve(arr.v_slacks, s_fixed, arr.load_bus, arr.load_s_pu, arr.load_zip,
                                  tol=self._tol, max_iter=self._max_iter)
        if not ok:
            raise SimulationError(
                f"initial power flow did not converge (last update {err:.2e} p.u.)", 0.0, "network"
            )
        vm_load = np.abs(v[arr.load_bus])
        z_p, i_p, z_q, i_q = arr.load_zip.T
        p0 = arr.load_s_pu.real * (z_p * vm_load**2 + i_p * vm_load + 1 - z_p - i_p)
        q0 = arr.load_s_pu.imag * (z_q * vm_load**2 + i_q * vm_load + 1 - z_q - i_q)
        self._load_nominal = p0 + 1j * q0  # system p.u., at the initial voltage
        self._load_set = self._load_nominal.copy()
        self._load_v0 = vm_load
        self._v = v

        self.stats = SolverStats()
        self._init_run_state()
        self._loads_changed()
        self._dirty = True
        self._solve()

    # ------------------------------------------------------------------ network
    def _network(self, taps: tuple[int, ...]) -> _TapNetwork:
        if taps not in self._by_tap:
            # read-only, by content
            self._by_tap[taps] = _TapNetwork(shared_network_arrays(self._net_at_taps(taps)))
        return self._by_tap[taps]

    def _shared_on_copy(self) -> tuple[_TapNetwork, ...]:
        """The per-tap networks (built once, only read afterwards): shared by copies."""
        return tuple(self._by_tap.values())

    def _load_fractions(self) -> None:
        """Per load, the kernel's ZIP form of the plant's load model (depends on V0 only).

        The plant's ``P = P0 (z (V/V0)^2 + i (V/V0) + rest)`` (V0 the initial voltage) is
        ``a V^2 + b V + c`` with ``a = P0 z / V0^2``, ``b = P0 i / V0``, ``c = P0 rest``; the
        power-flow kernel takes ``tot (zf V^2 + if V + 1 - zf - if)`` with ``tot = a + b + c``. The
        fractions ``zf = a / tot``, ``if = b / tot`` do not depend on ``P0``, so they are computed
        once and a load change only rescales ``tot`` (the hot path of a day-long profile).
        """
        lm = self.config.load_model
        v0 = self._load_v0
        cols = []
        for z, i, n in ((lm.z_p, lm.i_p, lm.n_p), (lm.z_q, lm.i_q, lm.n_q)):
            a, b = z / v0**2, i / v0
            c = np.full_like(v0, 1.0 - z - i) if n == 0 else np.zeros_like(v0)
            tot = a + b + c
            safe = np.where(tot != 0, tot, 1.0)
            cols.append((tot, np.where(tot != 0, a / safe, 0.0), np.where(tot != 0, b / safe, 0.0)))
        (self._ld_fac_p, pz, pi), (self._ld_fac_q, qz, qi) = cols
        self._ld_zip = np.ascontiguousarray(np.column_stack([pz, pi, qz, qi]))

    def _loads_changed(self) -> None:
        """Loads as ZIP fractions of the power-flow kernel (voltage relative to 1 p.u.)."""
        if not hasattr(self, "_ld_fac_p"):
            self._load_fractions()
            nl = len(self._load_set)
            self._ld_s = np.empty(nl, dtype=complex)
            self._ld_exp = (np.empty(nl), np.empty(nl))
        lm = self.config.load_model
        # constant-power part with a voltage exponent (n != 0): iterated as a fixed injection
        self._has_exp = bool(load_injections(
            self._load_on, self._load_set, self._ld_fac_p, self._ld_fac_q,
            1.0 - lm.z_p - lm.i_p, 1.0 - lm.z_q - lm.i_q, lm.n_p != 0, lm.n_q != 0, self._ld_s,
            *self._ld_exp))
        self.stats.network_rebuilds += 1
        self._dirty = True

    def _power_flow(
        self, tn: _TapNetwork, s_fixed: NDArray[np.complex128], v0: NDArray[np.complex128],
    ) -> tuple[NDArray[np.complex128], int, float, bool]:
        """``FactorisedNetwork.solve`` of the loads ``_ld_s``/``_ld_zip`` from ``v0``, compiled."""
        o = tn.others
        v = v0.copy()
        v_o = np.ascontiguousarray(v[o])
        on = tn.load_mask
        ld_s, ld_zip = ((self._ld_s, self._ld_zip) if on is None
                        else (self._ld_s[on], self._ld_zip[on]))
        it, err, ok = fixed_point_iteration(tn.lu.arrays, tn.v_noload,
                                            np.ascontiguousarray(s_fixed[o]), tn.load_pos,
                                            ld_s, ld_zip, v_o, self._tol, self._max_iter)
        v[o] = v_o
        v[tn.slacks] = tn.v_slacks
        return v, it, err, ok

    def _solve(self) -> None:
        tn = self._network(self._tap_key())
        arr = tn.arr
        s_fixed = dg_injections(self._online, self._p, self._q, float(self._base), self._dg_bus,
                                len(self.bus_names))
        v = self._v
        lm = self.config.load_model
        for _ in range(self._max_iter if self._has_exp else 1):
            s = s_fixed
            if self._has_exp:
                r = np.abs(v[self._load_bus]) / self._load_v0
                s = s_fixed.copy()
                np.subtract.at(s, self._load_bus,
                               self._ld_exp[0] * r**lm.n_p + 1j * self._ld_exp[1] * r**lm.n_q)
            v_new, it, err, ok = self._power_flow(tn, s, v)
            self.stats.newton_iterations += it
            if not ok:
                break
            if not self._has_exp:
                v = v_new
                break
            change = float(np.max(np.abs(v_new - v)))
            v = v_new
            if change < self._tol * 10:
                break
        else:
            ok, err = False, change
        if not ok:
            # where the iteration ran away: the largest departure from the last solution
            dev = np.abs(v_new - self._v)
            dev = np.where(np.isfinite(dev), dev, np.inf)
            dev[arr.slacks] = -1.0
            pos = int(np.argmax(dev))
            b = self.bus_names[pos]
            exc = SimulationError(
                f"network solution did not converge at t = {self._t:.3f} s (last update "
                f"{err:.2e} p.u.; voltage collapse near bus {b}, last |V| there "
                f"{abs(self._v[pos]):.3f} p.u.)", self._t, b,
            )
            self._failure = exc
            raise exc
        self._v = v
        self._dirty = False

    def _bus_voltages(self) -> NDArray[np.complex128]:
        self._check_alive()
        if self._dirty:
            self._solve()
        return self._v

    # ------------------------------------------------------------------ DG dynamics
    def _propagate(self, h: float) -> None:
        """Exact solution of the P and Q lags over ``h`` seconds (online DGs only)."""
        if h <= 0:
            return
        decays = self._decays.get(h)
        if decays is None:  # the same few intervals all day long: the exponentials once each
            if len(self._decays) > 64:
                self._decays.clear()
            decays = self._decays[h] = (np.exp(-h / self._tp), np.exp(-h / self._tq))
        propagate_lags(h, *decays, self._online, self._tp, self._tq, self._p, self._q,
                       self._p_ref, self._q_ref, self._kpf, self._qmode, self._q_capability,
                       self.sn_mva, self._q_uel)
        self._dirty = True

    def _slack_rows_at(self) -> tuple:
        tn = self._network(self._tap_key())
        sr = tn.slack_rows
        return tn.slacks, sr.indptr, sr.indices, sr.data

    # ------------------------------------------------------------------ public API
    # ------------------------------------------------------------------ PlantBase hooks
    def _dg_output_mw(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return np.where(self._online, self._p, 0.0), np.where(self._online, self._q, 0.0)

    def _dg_refs(self) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64],
                                NDArray[np.float64]]:
        return self._p_ref, self._qmode, self._kpf, self._q_ref

    def _set_dg_pf(self, i: int, k: float) -> None:
        self._qmode[i] = True
        self._kpf[i] = k

    def _set_dg_q(self, i: int, q_mvar: float) -> None:
        self._qmode[i] = False
        self._q_ref[i] = q_mvar

    def _set_dg_p(self, i: int, p_mw: float) -> None:
        self._p_ref[i] = p_mw

    def _grid_powers_at(self, v: NDArray[np.complex128]) -> NDArray[np.complex128]:
        tn = self._network(self._tap_key())
        i_s = tn.slack_rows @ v
        return v[tn.slacks] * np.conj(i_s) * self._base

    def advance(self, t_s: float) -> None:
        """Go to absolute time ``t_s`` (s), executing queued events and tap operations.

        The network is solved at every internal step, event and tap operation on the way; at
        ``t_s`` itself, when only the DG lags moved, it is solved by the first call that needs it
        (``measure``, ``losses_mw``, ...), so inputs changed right after ``advance`` (a day
        profile's next sample) cost one solution, not two. A collapse is reported with the same
        time and bus either way (a pending state is also solved at the start of ``advance``).

        Raises
        ------
        SimulationError
            If a network solution does not converge; names the time and the bus.
        """
        self._check_alive()
        if not math.isfinite(t_s):
            raise ValueError(f"advance: time must be finite, got {t_s}")
        if t_s < self._t - 1e-12:
            raise ValueError(f"advance: cannot go back in time ({t_s} < {self._t})")
        w0 = time.perf_counter()
        try:
            if self._dirty:
                self._solve()
            while True:
                t_next = min(t_s, self._t + self.step_s)
                if self._events and self._events[0].t_s <= t_next:
                    t_next = self._events[0].t_s
                t_tap = self._next_tap_time()
                if t_tap is not None and t_tap <= t_next:
                    t_next = t_tap
                if t_next > self._t + 1e-12:
                    self._propagate(t_next - self._t)
                    self._t = t_next
                    self.stats.steps += 1
                changed = False
                if self._complete_taps():
                    self.stats.network_rebuilds += 1
                    self._dirty = changed = True
                while self._events and self._events[0].t_s <= self._t + 1e-12:
                    self._execute(self._events.pop(0))
                    changed = True
                final = self._t >= t_s - 1e-12
                if self._dirty and (changed or not final):
                    self._solve()
                if final:
                    self._t = max(self._t, float(t_s))
                    break
        finally:
            self.stats.wall_s += time.perf_counter() - w0

    # ------------------------------------------------------------------ internals
    def _set_online(self, i: int, online: bool) -> None:
        self._online[i] = online
        self._dirty = True

    def _set_p_refs(self, p_mw: NDArray[np.float64]) -> None:
        """Active-power references of all DGs (MW), validated by ``set_exogenous``."""
        self._p_ref[:] = p_mw
