"""The RMS plant: a nonlinear AC phasor network with dynamic DGs, loads and an OLTC.

:class:`Plant` is what controllers drive, through ``measure()``, ``apply()`` and ``advance()``
only. Internally it holds arrays prepared once from a pandapower net (admittance matrix at each tap,
device parameters) and calls the compiled kernels of :mod:`mvmpc.plant.kernel`.

Modelling statement
-------------------
* Network: pandapower's own bus admittance matrix (lines as pi sections, transformers at their tap,
  shunts); the external grid is an ideal source at its set point.
* DGs: 5th-order synchronous machines (default), classical machines or converters, each with a
  first-order prime mover (or converter) from its active-power reference. Synchronous machines carry
  the paper's local AVR: a PI regulator of reactive power acting on the field voltage (limits and
  anti-windup). The reference is ``Q_ref = -P tan(acos(pf_ref))`` (absorbing) or a Q value.
* AVR tuning rule: at initialisation the field-to-Q response of each machine is linearised at the
  operating point: static gain ``K = dQ/dEfd`` (all other states settled, other AVRs open) and the
  time constant ``T = T'd0 (X'd + Xth)/(Xd + Xth)`` of the transient d axis behind the Thevenin
  reactance ``Xth`` of the network at its bus. The PI zero cancels that pole (``Kp/Ki = T``) and
  ``Ki = 1/(K tau_cl)`` places the closed loop at ``tau_cl`` (``machines.toml``): a first-order
  response, no overshoot.
* Loads: voltage dependent relative to their initial voltage (:class:`LoadModel`).
* OLTC: discrete positions within the transformer's limits, a command executed after
  ``tap_operating_time_s``; a command while one is pending or beyond an end stop is refused (and
  counted).
* Initialisation: a power flow at t = 0 (DG P and Q of the net, loads at their power) and every
  device state computed from it, so every derivative is zero.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandapower as pp
from numpy.typing import NDArray

from mvmpc.network.arrays import NetworkArrays, NetworkModelError
from mvmpc.network.content import shared_network_arrays
from mvmpc.network.powerflow import FactorisedNetwork
from mvmpc.plant import kernel as K
from mvmpc.plant.common import PlantBase, SimulationError, checked_dg_net, kpf
from mvmpc.plant.devices import PlantConfig

PLANT_VERSION = "rms-1"
"""Changes whenever the plant's equations or data change (stored in identified models)."""

_TYPE_CODE = {"sync5": K.SYNC5, "sync2": K.SYNC2, "inverter": K.INVERTER}


@dataclass
class SolverStats:
    """Counters of the numerical work done so far."""

    steps: int = 0
    newton_iterations: int = 0
    jacobian_updates: int = 0
    #: Iteration matrices moved to new power-factor references without a new Jacobian.
    reference_updates: int = 0
    network_rebuilds: int = 0
    step_halvings: int = 0
    taps_refused: int = 0
    #: Tap commands refused because the OLTC was stuck (:class:`~mvmpc.plant.events.TapStuck`;
    #: also counted in ``taps_refused``).
    taps_stuck: int = 0
    wall_s: float = 0.0


class Plant(PlantBase):
    """Dynamic RMS simulation of a pandapower network.

    Parameters
    ----------
    net : pandapowerNet
        Buses, lines, transformers, loads, static generators (the DGs) and one external grid. Not
        modified. Every in-service sgen becomes a dynamic DG; it needs ``sn_mva`` (its rating).
    config : PlantConfig, optional
    oltc : str, optional
        Name of the tap-changing transformer (default ``"TR AT/MT"`` if present, else none).
    initial_pf : mapping of DG name to float, optional
        Start these DGs in power-factor mode at this (absorbing) power factor. The net's ``q_mvar``
        is overridden with ``-P tan(acos(pf))`` before the initial power flow. Other DGs start in Q
        mode at the net's ``q_mvar``.
    """

    def __init__(
        self,
        net: pp.pandapowerNet,
        config: PlantConfig | None = None,
        *,
        oltc: str | None = None,
        initial_pf: dict[str, float] | None = None,
    ) -> None:
        self.config = cfg = config or PlantConfig()
        net = copy.deepcopy(net)
        initial_pf = checked_dg_net(net, initial_pf)
        for name, pf in initial_pf.items():
            m = net.sgen.name == name
            p = net.sgen.loc[m, "p_mw"] * net.sgen.loc[m, "scaling"]
            net.sgen.loc[m, "q_mvar"] = -p * math.tan(math.acos(pf)) / net.sgen.loc[m, "scaling"]
        self._net = net

        # OLTC and per-tap admittance matrices (built lazily, cached)
        self._attach_oltc(net, oltc)
        self._arrays_by_tap: dict[int, NetworkArrays] = {}
        self._slack_rows: dict[int, Any] = {}
        arr = self._arrays(self._tap)
        self._index_network(arr)

        # initial power flow (loads as in the net, DGs as PQ injections)
        fac = FactorisedNetwork(arr.ybus, arr.slack)
        s_fixed = np.zeros(len(arr.bus_names), dtype=complex)
        np.add.at(s_fixed, arr.sgen_bus, arr.sgen_s_pu)
        v, _, err, ok = fac.solve(arr.v_slack, s_fixed, arr.load_bus, arr.load_s_pu, arr.load_zip)
        if not ok:
            raise SimulationError(
                f"initial power flow did not converge (last update {err:.2e} p.u.)", 0.0, "network"
            )
        self._v0 = v
        vm_load = np.abs(v[arr.load_bus])
        z_p, i_p, z_q, i_q = arr.load_zip.T
        p0 = arr.load_s_pu.real * (z_p * vm_load**2 + i_p * vm_load + 1 - z_p - i_p)
        q0 = arr.load_s_pu.imag * (z_q * vm_load**2 + i_q * vm_load + 1 - z_q - i_q)
        # Loads: consumption at the initial point, referred to the initial voltage.
        self._load_nominal = p0 + 1j * q0  # system p.u.; what "nominal" means for LoadScale
        self._load_set = self._load_nominal.copy()
        self._load_on = np.ones(len(arr.load_names), dtype=bool)
        self._load_v0 = vm_load
        self._load_bus = arr.load_bus

        # device arrays
        nd = len(arr.sgen_names)
        self._ityp = np.array(
            [_TYPE_CODE[cfg.dg_models.get(n, "sync5")] for n in arr.sgen_names], dtype=np.int64
        )
        unknown = set(cfg.dg_models) - set(arr.sgen_names)
        if unknown:
            raise KeyError(f"dg_models names unknown DGs {sorted(unknown)}")
        self._dg_bus = arr.sgen_bus
        self._par = np.zeros((nd, K.NPAR))
        self._u = np.zeros((nd, K.NU))
        self._u[:, K.U_ONLINE] = 1.0
        self._x = np.zeros((nd, K.NX))
        self._ymach = np.zeros(nd, dtype=complex)
        self._fill_parameters()
        s_dg = arr.sgen_s_pu * self._base / self.sn_mva  # machine base
        self._init_states(v[arr.sgen_bus], s_dg)
        for name in self.dg_names:
            i = self._dg_pos[name]
            if name in initial_pf:
                self._u[i, K.U_QMODE] = 1.0
                self._u[i, K.U_KPF] = kpf(initial_pf[name])
            else:
                self._u[i, K.U_QMODE] = 0.0
                self._u[i, K.U_QREF] = s_dg[i].imag

        self.stats = SolverStats()
        # integrator memory (kernel.integrate): previous derivative, predictor/stopping state
        self._f_prev = np.zeros_like(self._x)
        self._hist = np.zeros(K.NHIST)
        self._jac: NDArray[np.float64] | None = None
        self._init_run_state()
        self._rebuild()
        self._tune_avrs()
        self._dirty = True
        self._check_equilibrium()

    def __deepcopy__(self, memo: dict) -> Plant:
        """An independent plant in the same state (identification starts every experiment from
        a copy of one plant).

        The pandapower net and the per-tap network arrays are shared, not copied: the plant
        never modifies them after construction (the arrays are read-only, the net is only read
        to build the arrays of a new tap, on a copy). Every state and parameter array is copied.
        """
        memo[id(self._net)] = self._net
        for arr in self._arrays_by_tap.values():
            memo[id(arr)] = arr
        new = type(self).__new__(type(self))
        memo[id(self)] = new
        for key, value in self.__dict__.items():
            setattr(new, key, copy.deepcopy(value, memo))
        return new

    # ------------------------------------------------------------------ set-up helpers
    def _arrays(self, tap: int) -> NetworkArrays:
        if tap not in self._arrays_by_tap:
            net = self._net
            if self._oltc_idx is not None:
                net = copy.deepcopy(net)
                net.trafo.loc[self._oltc_idx, "tap_pos"] = tap
            self._arrays_by_tap[tap] = shared_network_arrays(net)  # read-only, cached by content
        return self._arrays_by_tap[tap]

    def _fill_parameters(self) -> None:
        md = self.config.machine_data
        par = self._par
        par[:, K.P_SM] = self.sn_mva / self._base
        s5, s2, inv, avr = md.sync5, md.sync2, md.inverter, md.avr
        for i, typ in enumerate(self._ityp):
            if typ == K.SYNC5:
                vals = {
                    K.P_RA: s5.ra, K.P_XD: s5.xd, K.P_XQ: s5.xq, K.P_XDT: s5.xd_t,
                    K.P_XDS: s5.xd_st, K.P_TD0T: s5.td0_t, K.P_TD0S: s5.td0_st,
                    K.P_TQ0S: s5.tq0_st, K.P_H: s5.h_s, K.P_D: s5.d_pu,
                    K.P_EFDMIN: avr.efd_min_pu, K.P_EFDMAX: avr.efd_max_pu,
                }
                self._ymach[i] = par[i, K.P_SM] / complex(s5.ra, s5.xd_st)
            elif typ == K.SYNC2:
                vals = {K.P_RA: s2.ra, K.P_XDT: s2.xd_t, K.P_H: s2.h_s, K.P_D: s2.d_pu}
                self._ymach[i] = par[i, K.P_SM] / complex(s2.ra, s2.xd_t)
            else:
                vals = {K.P_TP: inv.tp_s, K.P_TQ: inv.tq_s, K.P_IMAX: inv.i_max_pu}
                self._ymach[i] = 0.0
            for k, val in vals.items():
                par[i, k] = val
            par[i, K.P_TPM] = md.prime_mover_t_s
            par[i, K.P_QLIM] = 1.0 if self.config.reactive_capability else 0.0
            par[i, K.P_QUEL] = avr.q_min_pu

    def _init_states(self, v_dg: NDArray[np.complex128], s_dg: NDArray[np.complex128]) -> None:
        x, par, u = self._x, self._par, self._u
        for i, typ in enumerate(self._ityp):
            v, s = v_dg[i], s_dg[i]
            cur = np.conj(s / v)  # machine base
            if typ == K.INVERTER:
                x[i, K.X_P], x[i, K.X_Q] = s.real, s.imag
                if abs(cur) > par[i, K.P_IMAX]:
                    raise NetworkModelError(
                        f"{self.dg_names[i]}: initial current {abs(cur):.2f} p.u. exceeds i_max"
                    )
                u[i, K.U_PREF] = s.real
                continue
            ra = par[i, K.P_RA]
            if typ == K.SYNC2:
                e = v + complex(ra, par[i, K.P_XDT]) * cur
                x[i, K.X_DELTA] = np.angle(e)
                par[i, K.P_EMAG] = abs(e)
                te = (e * np.conj(cur)).real
            else:
                eq = v + complex(ra, par[i, K.P_XQ]) * cur
                delta = float(np.angle(eq))
                rot = np.exp(-1j * (delta - 0.5 * math.pi))
                idq, vdq = cur * rot, v * rot
                i_d, i_q = idq.real, idq.imag
                efd = vdq.imag + ra * i_q + par[i, K.P_XD] * i_d
                eqt = efd - (par[i, K.P_XD] - par[i, K.P_XDT]) * i_d
                eqs = eqt - (par[i, K.P_XDT] - par[i, K.P_XDS]) * i_d
                eds = (par[i, K.P_XQ] - par[i, K.P_XDS]) * i_q
                x[i, K.X_DELTA], x[i, K.X_EQT], x[i, K.X_EQS], x[i, K.X_EDS] = delta, eqt, eqs, eds
                x[i, K.X_XI] = efd
                te = eds * i_d + eqs * i_q
                if not par[i, K.P_EFDMIN] <= efd <= par[i, K.P_EFDMAX]:
                    raise NetworkModelError(
                        f"{self.dg_names[i]}: initial field voltage {efd:.3f} p.u. outside the AVR "
                        f"limits [{par[i, K.P_EFDMIN]}, {par[i, K.P_EFDMAX]}]"
                    )
            x[i, K.X_OMEGA] = 1.0
            x[i, K.X_PM] = te
            u[i, K.U_PREF] = te

    def _rebuild(self) -> None:
        """Rebuild the network matrices after a tap, load or DG status change."""
        arr = self._arrays(self._tap)
        lm = self.config.load_model
        n = len(arr.bus_names)
        slack = arr.slack
        y = arr.ybus.toarray().astype(complex)
        on = self._load_on
        s0 = np.where(on, self._load_set, 0.0)
        v0 = self._load_v0
        y_load = (s0.real * lm.z_p - 1j * s0.imag * lm.z_q) / v0**2
        np.add.at(y, (self._load_bus, self._load_bus), y_load)
        online = self._u[:, K.U_ONLINE] > 0.5
        np.add.at(y, (self._dg_bus[online], self._dg_bus[online]), self._ymach[online])
        others = np.array([i for i in range(n) if i != slack])
        nl_load = (abs(1.0 - lm.z_p) > 0) | (abs(1.0 - lm.z_q) > 0)
        j_buses = sorted(set(self._dg_bus.tolist()) | (set(self._load_bus.tolist()) if nl_load
                                                       else set()))
        self._j_buses = np.array(j_buses, dtype=np.int64)
        jpos = {b: k for k, b in enumerate(j_buses)}
        opos = {b: k for k, b in enumerate(others)}
        y_oo = y[np.ix_(others, others)]
        e = np.zeros((len(others), len(j_buses)), dtype=complex)
        for k, b in enumerate(j_buses):
            e[opos[b], k] = 1.0
        rhs = np.column_stack([e, -y[others, slack] * arr.v_slack])
        sol = np.linalg.solve(y_oo, rhs)
        self._z_oj = np.ascontiguousarray(sol[:, :-1])
        self._vb_o = sol[:, -1].copy()
        jrows = np.array([opos[b] for b in j_buses], dtype=np.int64)
        self._zjj = np.ascontiguousarray(self._z_oj[jrows])
        self._vbj = self._vb_o[jrows].copy()
        self._others = others
        self._v_slack = arr.v_slack
        self._jdg = np.array([jpos[b] for b in self._dg_bus], dtype=np.int64)
        if nl_load:
            self._ld_j = np.array([jpos[b] for b in self._load_bus], dtype=np.int64)
        else:
            self._ld_j = np.zeros(0, dtype=np.int64)
        ldp = np.zeros((len(self._ld_j), K.NLPAR))
        if len(self._ld_j):
            ldp[:, K.L_V0] = v0
            ldp[:, K.L_IP] = lm.i_p
            ldp[:, K.L_PP] = 1.0 - lm.z_p - lm.i_p
            ldp[:, K.L_IQ] = lm.i_q
            ldp[:, K.L_PQ] = 1.0 - lm.z_q - lm.i_q
            ldp[:, K.L_EP] = lm.n_p
            ldp[:, K.L_EQ] = lm.n_q
        self._ld_par = ldp
        self._ld_s0 = s0.astype(complex) if len(self._ld_j) else np.zeros(0, dtype=complex)
        if not hasattr(self, "_vj") or len(getattr(self, "_vj", [])) != len(j_buses):
            self._vj = self._v0[self._j_buses].copy()
        self._aux = np.zeros((len(self.dg_names), K.NAUX))
        self._f = np.zeros_like(self._x)
        self._minv = None
        self._resp = np.zeros((len(self.dg_names), 2, 0), dtype=complex)  # with the next minv
        self._dirty = True
        self.stats.network_rebuilds += 1

    def _kargs(self) -> tuple:
        return (self._ityp, self._par, self._u, self._zjj, self._vbj, self._jdg, self._ymach,
                self._ld_j, self._ld_s0, self._ld_par)

    def _eval(self) -> None:
        st = K.rhs(self._x, *self._kargs(), self._vj, self._f, self._aux,
                   self.config.network_tol_pu)
        if st != K.OK:
            self._raise(st, self._t, 0)
        self._dirty = False
        # a discontinuity (event, reference, network): the integrator's last step is no longer
        # one of this right-hand side, so the next predictor is explicit Euler
        self._hist[K.H_PREV_OK] = 0.0

    def _effective_kpf(self) -> NDArray[np.float64]:
        """``kpf`` of each DG in pf mode, 0 in Q mode: how ``Qref`` depends on ``P``."""
        return np.where(self._u[:, K.U_QMODE] > 0.5, self._u[:, K.U_KPF], 0.0)

    def _update_jacobian(self) -> None:
        """New Jacobian, iteration matrix and network response at the present state."""
        tol = self.config.network_tol_pu
        self._jac, self._dpdx = K.jacobian(self._x, *self._kargs(), self._vj.copy(), tol, 1e-7)
        self._jac_kpf = self._effective_kpf()
        self._set_iteration_matrix()
        # forward differences of the network solution: a step of 1e-5 and a tolerance well
        # below it keep the response accurate to ~1e-7 (the network is linear in the sources
        # but for the loads' voltage dependence)
        self._resp = K.network_response(self._x, *self._kargs(), self._vj.copy(),
                                        min(tol, 1e-13), 1e-5)
        self._hist[K.H_REFRESH] = 0.0
        self._hist[K.H_SINCE] = 0.0
        self.stats.jacobian_updates += 1

    def _set_iteration_matrix(self) -> None:
        h = self.config.step_s
        n = self._jac.shape[0]
        self._minv = np.ascontiguousarray(np.linalg.inv(np.eye(n) - 0.5 * h * self._jac))

    def _follow_references(self) -> None:
        """Move the iteration matrix to the present power-factor references.

        A controller changes the references every few seconds; the Jacobian's AVR rows depend on
        them linearly (:func:`~mvmpc.plant.kernel.reference_jacobian_update`), so the matrix
        follows them for the cost of one inverse instead of a finite-difference Jacobian, and
        the Newton iteration keeps converging in one or two iterations.
        """
        if self._jac is None:
            return
        kpf_now = self._effective_kpf()
        d = kpf_now - self._jac_kpf
        if not np.any(d):
            return
        K.reference_jacobian_update(self._jac, self._dpdx, self._ityp, self._par, d)
        self._jac_kpf = kpf_now
        self._set_iteration_matrix()
        self.stats.reference_updates += 1

    def _tune_avrs(self) -> None:
        """PI gains of every synchronous machine's AVR (the tuning rule in the module docstring)."""
        sync5 = np.flatnonzero(self._ityp == K.SYNC5)
        if not len(sync5):
            return
        # Open the AVRs (Efd = xi) and linearise: the columns of xi give dQ/dEfd.
        par_save = self._par.copy()
        self._par[:, K.P_KP] = 0.0
        self._par[:, K.P_KI] = 0.0
        self._eval()
        q0 = self._aux[:, K.A_Q].copy()
        jac, _ = K.jacobian(self._x, *self._kargs(), self._vj.copy(),
                            self.config.network_tol_pu, 1e-7)
        nd = len(self.dg_names)
        keep = np.array([k for k in range(nd * K.NX) if k % K.NX != K.X_XI or
                         self._ityp[k // K.NX] != K.SYNC5])
        keep = np.array([k for k in keep if self._ityp[k // K.NX] != K.INVERTER or
                         k % K.NX in (K.X_P, K.X_Q)])
        keep = np.array([k for k in keep if self._ityp[k // K.NX] != K.SYNC2 or
                         k % K.NX in (K.X_DELTA, K.X_OMEGA, K.X_PM)])
        j_rr = jac[np.ix_(keep, keep)]
        # dQ/dx by finite differences of the algebraic output
        eps = 1e-6
        dq = np.zeros((nd, nd * K.NX))
        for col in range(nd * K.NX):
            xs = self._x.copy()
            xs[col // K.NX, col % K.NX] += eps
            vj = self._vj.copy()
            aux = np.zeros_like(self._aux)
            f = np.zeros_like(self._f)
            K.rhs(xs, *self._kargs(), vj, f, aux, self.config.network_tol_pu)
            dq[:, col] = (aux[:, K.A_Q] - q0) / eps
        md = self.config.machine_data
        zth = self._thevenin_reactance_pu()
        for i in sync5:
            col = i * K.NX + K.X_XI
            dxr = -np.linalg.solve(j_rr, jac[keep, col])
            gain = dq[i, col] + dq[i, keep] @ dxr
            if not gain > 1e-6:
                raise NetworkModelError(f"{self.dg_names[i]}: non-positive field-to-Q gain {gain}")
            xth = zth[i]
            t_eff = md.sync5.td0_t * (md.sync5.xd_t + xth) / (md.sync5.xd + xth)
            ki = 1.0 / (gain * md.avr.tau_cl_s)
            par_save[i, K.P_KI] = ki
            par_save[i, K.P_KP] = ki * t_eff
        self._par[:, :] = par_save
        self.avr_gains = {
            self.dg_names[i]: (float(self._par[i, K.P_KP]), float(self._par[i, K.P_KI]))
            for i in sync5
        }
        self._dirty = True

    def _thevenin_reactance_pu(self) -> NDArray[np.float64]:
        """Network Thevenin reactance at each DG bus without its own machine (machine base)."""
        out = np.zeros(len(self.dg_names))
        for i in range(len(self.dg_names)):
            zii = self._zjj[self._jdg[i], self._jdg[i]]
            y_net = 1.0 / zii - self._ymach[i]
            out[i] = float((1.0 / y_net).imag) * self._par[i, K.P_SM]
        return out

    def _check_equilibrium(self) -> None:
        self._eval()
        worst = float(np.max(np.abs(self._f)))
        if worst > 1e-7:
            i = int(np.argmax(np.max(np.abs(self._f), axis=1)))
            raise SimulationError(
                f"initial state is not an equilibrium (max derivative {worst:.2e} at "
                f"{self.dg_names[i]})", 0.0, self.dg_names[i],
            )

    # ------------------------------------------------------------------ public API
    # ------------------------------------------------------------------ PlantBase hooks
    def _dg_output_mw(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self._aux[:, K.A_P] * self.sn_mva, self._aux[:, K.A_Q] * self.sn_mva

    def _dg_refs(self) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64],
                                NDArray[np.float64]]:
        u = self._u
        return (u[:, K.U_PREF] * self.sn_mva, u[:, K.U_QMODE] > 0.5, u[:, K.U_KPF],
                u[:, K.U_QREF] * self.sn_mva)

    def _set_dg_pf(self, i: int, k: float) -> None:
        self._u[i, K.U_QMODE] = 1.0
        self._u[i, K.U_KPF] = k

    def _set_dg_q(self, i: int, q_mvar: float) -> None:
        self._u[i, K.U_QMODE] = 0.0
        self._u[i, K.U_QREF] = q_mvar / self.sn_mva[i]

    def _set_dg_p(self, i: int, p_mw: float) -> None:
        self._u[i, K.U_PREF] = p_mw / self.sn_mva[i]

    def _refs_changed(self) -> None:
        self._dirty = True

    def _bus_voltages(self) -> NDArray[np.complex128]:
        self._check_alive()
        if self._dirty:
            self._eval()
        tot = K.injection_currents(self._x, self._ityp, self._par, self._u, self._jdg,
                                   self._ymach, self._ld_j, self._ld_s0, self._ld_par, self._vj)
        v = np.empty(len(self.bus_names), dtype=complex)
        v[self._others] = self._vb_o + self._z_oj @ tot
        v[self._slack_pos()] = self._v_slack
        return v

    def _grid_power_at(self, v: NDArray[np.complex128]) -> complex:
        arr = self._arrays(self._tap)
        s = arr.slack
        # the slack's row of Ybus (columns, values), extracted once per tap: called at every
        # recorded sample, where a sparse row product costs more than the rest
        row = self._slack_rows.get(self._tap)
        if row is None:
            r = arr.ybus.getrow(s).tocsr()
            row = self._slack_rows[self._tap] = (r.indices.copy(), r.data.copy())
        cols, vals = row
        i_s = (vals * v[cols]).sum()
        return complex(v[s] * np.conj(i_s) * self._base)

    def _slack_pos(self) -> int:
        return self._arrays(self._tap).slack

    def advance(self, t_s: float) -> None:
        """Integrate to absolute time ``t_s`` (s), executing queued events and tap operations.

        Raises
        ------
        SimulationError
            If the network solution or the integration diverges; names the time and where.
        """
        self._check_alive()
        if not math.isfinite(t_s):
            raise ValueError(f"advance: time must be finite, got {t_s}")
        if t_s < self._t - 1e-12:
            raise ValueError(f"advance: cannot go back in time ({t_s} < {self._t})")
        w0 = time.perf_counter()
        while True:
            t_next = t_s
            if self._events and self._events[0].t_s <= t_next:
                t_next = self._events[0].t_s
            if self._pending_tap is not None and self._pending_tap[0] <= t_next:
                t_next = self._pending_tap[0]
            self._integrate_to(t_next)
            if self._pending_tap is not None and self._pending_tap[0] <= self._t + 1e-12:
                self._tap = self._pending_tap[1]
                self._pending_tap = None
                self.tap_operations += 1
                self._rebuild()
            fired = False
            while self._events and self._events[0].t_s <= self._t + 1e-12:
                self._execute(self._events.pop(0))
                fired = True
            if fired:
                self._dirty = True
            if self._t >= t_s - 1e-12:
                break
        self.stats.wall_s += time.perf_counter() - w0

    # ------------------------------------------------------------------ internals
    def _integrate_to(self, t1: float) -> None:
        if t1 <= self._t + 1e-12:
            return
        if self._dirty:
            self._eval()
        if self._minv is None:
            self._update_jacobian()
        else:
            self._follow_references()
        cfg = self.config
        h = cfg.step_s
        halvings = 0
        refreshed = False
        minv = self._minv
        while self._t < t1 - 1e-12:
            st, t_reached, worst, nit, steps = K.integrate(
                self._x, float(self._t), float(t1), float(h), *self._kargs(), self._vj, minv,
                self._f, self._aux,
                cfg.network_tol_pu, cfg.newton_tol, cfg.max_newton,
                self._resp, self._f_prev, self._hist,
            )
            self.stats.newton_iterations += nit
            self.stats.steps += steps
            self._t = t_reached
            if st == K.OK:
                if self._hist[K.H_REFRESH] > 0.5:
                    # the kernel saw the Newton rate degrade: a new matrix, then go on
                    if halvings:
                        self._hist[K.H_REFRESH] = 0.0
                    else:
                        self._update_jacobian()
                        minv = self._minv
                    continue
                break
            if st == K.NEWTON_FAILED:
                # refresh the iteration matrix, then halve the step, before giving up
                if not refreshed:
                    self._update_jacobian()
                    minv = self._minv
                    refreshed = True
                    continue
                if halvings < 6:
                    halvings += 1
                    self.stats.step_halvings += 1
                    h *= 0.5
                    jac, _ = K.jacobian(self._x, *self._kargs(), self._vj.copy(),
                                        cfg.network_tol_pu, 1e-7)
                    minv = np.linalg.inv(np.eye(jac.shape[0]) - 0.5 * h * jac)
                    continue
            self._raise(st, t_reached, worst)
        if halvings or refreshed:
            self._minv = None if halvings else self._minv

    def _raise(self, status: int, t: float, worst: int) -> None:
        try:
            self._raise_for(status, t, worst)
        except SimulationError as exc:
            self._failure = exc
            raise

    def _raise_for(self, status: int, t: float, worst: int) -> None:
        if status == K.LOST_SYNC:
            name = self.dg_names[worst]
            w = self._x[worst, K.X_OMEGA]
            raise SimulationError(
                f"{name} lost synchronism at t = {t:.3f} s (speed {w:.3f} p.u.)", t, name
            )
        if status == K.NET_DIVERGED:
            vm = np.abs(self._vj)
            b = self.bus_names[int(self._j_buses[int(np.argmin(vm))])]
            raise SimulationError(
                f"network solution diverged at t = {t:.3f} s (voltage collapse near bus {b}, "
                f"|V| = {float(vm.min()):.3f} p.u.)", t, b,
            )
        if status == K.NEWTON_FAILED:
            name = self.dg_names[worst]
            raise SimulationError(
                f"integration failed to converge at t = {t:.3f} s even with a step of "
                f"{self.config.step_s / 64:.2e} s; largest update at {name}", t, name,
            )
        raise SimulationError(f"non-finite state at t = {t:.3f} s", t, "states")

    def _loads_changed(self) -> None:
        self._rebuild()

    def _set_p_refs(self, p_mw: NDArray[np.float64]) -> None:
        """Active-power references of all DGs (MW), validated by ``set_exogenous``."""
        self._u[:, K.U_PREF] = p_mw / self.sn_mva
        self._dirty = True

    def _set_online(self, i: int, online: bool) -> None:
        self._u[i, K.U_ONLINE] = 1.0 if online else 0.0
        self._rebuild()
