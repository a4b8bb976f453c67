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

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandapower as pp
from numpy.typing import NDArray
from scipy import sparse

from mvmpc.network.arrays import NetworkArrays, NetworkModelError
from mvmpc.network.content import shared_network_arrays
from mvmpc.network.net_copy import copy_net
from mvmpc.network.powerflow import FactorisedNetwork
from mvmpc.network.sparse_lu import SparseLU
from mvmpc.plant import kernel as K
from mvmpc.plant.common import PlantBase, SimulationError, checked_dg_net, kpf
from mvmpc.plant.devices import PlantConfig

PLANT_VERSION = "rms-1"

WARM_START_MAX_COST = 4.0
"""The network's warm start is moved with the DGs' source currents
(:func:`~mvmpc.plant.kernel.network_response`) when one move, ``2 n_dg n_J`` products, costs at
most this many fixed-point sweeps of the network (a sweep: one solve with the sparse LU, about
its number of entries); it saves two to four sweeps per evaluation. On the benchmark it is used,
on nets with a hundred DGs and more (mv_oberrhein, SimBench, ``bench scale``) the dense response
would cost more than it saves and the warm start is the last solution."""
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
    #: Simulated time (s) not integrated because the plant was at rest
    #: (:attr:`~mvmpc.plant.devices.PlantConfig.rest_tol`).
    rest_s: float = 0.0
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
    oltc : str or sequence of str, optional
        Name(s) of the tap-changing transformer(s), one per HV/MV substation (default: those
        :func:`mvmpc.network.benchmark.oltc_names` marks, ``"TR AT/MT"`` if present, else none).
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
        oltc: str | Sequence[str] | None = None,
        initial_pf: dict[str, float] | None = None,
    ) -> None:
        self.config = cfg = config or PlantConfig()
        net = copy_net(net)
        initial_pf = checked_dg_net(net, initial_pf)
        for name, pf in initial_pf.items():
            m = net.sgen.name == name
            p = net.sgen.loc[m, "p_mw"] * net.sgen.loc[m, "scaling"]
            net.sgen.loc[m, "q_mvar"] = -p * math.tan(math.acos(pf)) / net.sgen.loc[m, "scaling"]
        self._net = net

        # OLTC and per-tap admittance matrices (built lazily, cached)
        self._attach_oltc(net, oltc)
        self._arrays_by_tap: dict[tuple[int, ...], NetworkArrays] = {}
        self._slack_csr: dict[tuple[int, ...], tuple] = {}
        arr = self._arrays(self._tap_key())
        self._index_network(arr)

        # initial power flow (loads as in the net, DGs as PQ injections)
        fac = FactorisedNetwork(arr.ybus, arr.slacks)
        s_fixed = np.zeros(len(arr.bus_names), dtype=complex)
        np.add.at(s_fixed, arr.sgen_bus, arr.sgen_s_pu)
        v, _, err, ok = fac.solve(arr.v_slacks, s_fixed, arr.load_bus, arr.load_s_pu, arr.load_zip)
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
        self._evals = 0  # right-hand-side evaluations (the bus voltages' memo key)
        self._v_memo: tuple[tuple, NDArray[np.complex128]] | None = None
        # integrator memory (kernel.integrate): previous derivative, predictor/stopping state
        self._f_prev = np.zeros_like(self._x)
        self._hist = np.zeros(K.NHIST)
        self._blocks: tuple | None = None  # device blocks of the iteration matrix
        self._init_run_state()
        self._rebuild()
        self._tune_avrs()
        self._dirty = True
        self._check_equilibrium()

    def _shared_on_copy(self) -> tuple[NetworkArrays, ...]:
        """The per-tap network arrays (read-only, cached by content): shared by copies."""
        return tuple(self._arrays_by_tap.values())

    # ------------------------------------------------------------------ set-up helpers
    def _arrays(self, taps: tuple[int, ...]) -> NetworkArrays:
        if taps not in self._arrays_by_tap:
            # read-only, cached by content
            self._arrays_by_tap[taps] = shared_network_arrays(self._net_at_taps(taps))
        return self._arrays_by_tap[taps]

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
        """Rebuild the network matrices after a tap, load or DG status change.

        The network matrix ``Ynet_oo`` of the non-slack buses (the net's admittance matrix plus
        the loads' impedance part and the online machines' Norton admittances) is factorised
        sparsely once here; every network solution is then one sparse solve per fixed-point
        iteration (:func:`mvmpc.plant.kernel.solve_network`).
        """
        arr = self._arrays(self._tap_key())
        lm = self.config.load_model
        n = len(arr.bus_names)
        slacks = np.asarray(arr.slacks, dtype=np.int64)
        v_slacks = np.asarray(arr.v_slacks, dtype=complex)
        on = self._load_on
        s0 = np.where(on, self._load_set, 0.0)
        v0 = self._load_v0
        y_load = (s0.real * lm.z_p - 1j * s0.imag * lm.z_q) / v0**2
        online = self._u[:, K.U_ONLINE] > 0.5
        diag = np.zeros(n, dtype=complex)
        np.add.at(diag, self._load_bus, y_load)
        np.add.at(diag, self._dg_bus[online], self._ymach[online])
        y = (sparse.csr_matrix(arr.ybus, dtype=complex) + sparse.diags(diag)).tocsr()
        others = np.setdiff1d(np.arange(n), slacks)
        y_o = y[others]
        y_oo = y_o[:, others].tocsc()
        b_o = np.ascontiguousarray(-(y_o[:, slacks] @ v_slacks), dtype=complex)
        lu = SparseLU.factor(y_oo)
        nl_load = (abs(1.0 - lm.z_p) > 0) | (abs(1.0 - lm.z_q) > 0)
        j_buses = sorted(set(self._dg_bus.tolist()) | (set(self._load_bus.tolist()) if nl_load
                                                       else set()))
        self._j_buses = np.array(j_buses, dtype=np.int64)
        jpos = {b: k for k, b in enumerate(j_buses)}
        opos = np.full(n, -1, dtype=np.int64)
        opos[others] = np.arange(len(others))
        self._net_lu = lu
        nj, no = len(j_buses), len(others)
        scratch = (np.zeros(nj, dtype=complex), np.zeros(nj, dtype=complex),
                   np.zeros(no, dtype=complex), np.zeros(no, dtype=complex),
                   np.zeros(no, dtype=complex))
        self._netk = (lu.arrays, b_o, np.ascontiguousarray(opos[self._j_buses]), scratch)
        self._y_oo = y_oo
        self._y_real = None  # its real form, built by the first iteration matrix
        self._s_pat = None  # the iteration matrix's network pattern (_s_pattern)
        self._others = others
        self._opos = opos
        self._slacks = slacks
        self._v_slacks = v_slacks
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
        self._blocks = None
        self._resp = np.zeros((len(self.dg_names), 2, 0), dtype=complex)  # with the next minv
        self._dirty = True
        self.stats.network_rebuilds += 1

    def _kargs(self) -> tuple:
        return (self._ityp, self._par, self._u, self._netk, self._jdg, self._ymach,
                self._ld_j, self._ld_s0, self._ld_par)

    def _eval(self) -> None:
        self._evals += 1  # the network solution moves: bus voltages read before are stale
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

    def _local_blocks(self) -> tuple:
        """The devices' parts of the Jacobian at the present state
        (:func:`mvmpc.plant.kernel.local_blocks`)."""
        return K.local_blocks(self._x, *self._kargs(), self._vj, self.config.network_tol_pu,
                              1e-7)

    def _network_real(self) -> sparse.coo_matrix:
        """``Ynet_oo`` as a real matrix on ``(Re V, Im V)`` pairs, bus by bus."""
        if self._y_real is None:
            y = self._y_oo.tocoo()
            r, c, d = y.row, y.col, y.data
            rows = np.concatenate([2 * r, 2 * r, 2 * r + 1, 2 * r + 1])
            cols = np.concatenate([2 * c, 2 * c + 1, 2 * c, 2 * c + 1])
            vals = np.concatenate([d.real, -d.imag, d.imag, d.real])
            n2 = 2 * y.shape[0]
            self._y_real = sparse.coo_matrix((vals, (rows, cols)), shape=(n2, n2))
        return self._y_real

    def _s_pattern(self) -> tuple[sparse.csc_matrix, NDArray[np.int64], NDArray[np.int64]]:
        """The real network matrix with explicit entries at every device block (the pattern of
        the iteration matrix's network part ``S``, built once per network), and the positions
        in its ``data`` of the DGs' and the loads' 2x2 blocks (``_device_bus_blocks`` order):
        a new ``S`` is its data with the blocks subtracted, no sparse arithmetic."""
        if self._s_pat is None:
            y = self._network_real()
            dg = self._device_bus_blocks(np.zeros((len(self._jdg), 2, 2)),
                                         self._netk[2][self._jdg])
            ld = self._device_bus_blocks(np.zeros((len(self._ld_j), 2, 2)),
                                         self._netk[2][self._ld_j])
            base = sparse.coo_matrix((np.concatenate([y.data, dg.data, ld.data]), (
                np.concatenate([y.row, dg.row, ld.row]),
                np.concatenate([y.col, dg.col, ld.col]))), shape=y.shape).tocsc()
            base.sort_indices()
            marker = sparse.csc_matrix((np.arange(1, base.nnz + 1, dtype=float),
                                        base.indices, base.indptr), shape=base.shape)

            def where(m: sparse.coo_matrix) -> NDArray[np.int64]:
                if not m.nnz:
                    return np.zeros(0, dtype=np.int64)
                return np.asarray(marker[m.row, m.col]).ravel().astype(np.int64) - 1

            self._s_pat = (base, where(dg), where(ld))
        return self._s_pat

    def _device_bus_blocks(self, blocks: NDArray[np.float64], buses: NDArray[np.int64]
                           ) -> sparse.coo_matrix:
        """2x2 ``blocks`` (one per device) on the diagonal of the real network matrix at the
        devices' buses (positions among the non-slack buses); blocks at one bus add up."""
        n2 = 2 * len(self._others)
        two = np.arange(2)
        rows = np.broadcast_to(2 * buses[:, None, None] + two[None, :, None], blocks.shape)
        cols = np.broadcast_to(2 * buses[:, None, None] + two[None, None, :], blocks.shape)
        return sparse.coo_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(n2, n2))

    def _iteration_matrix(self, h: float) -> tuple:
        """``I - h/2 J`` at the present state in the factored form of
        :func:`mvmpc.plant.kernel.newton_direction`: per-DG blocks and one sparse LU."""
        return self._factor_iteration_matrix(self._local_blocks(), h)

    def _factor_iteration_matrix(self, blocks: tuple, h: float) -> tuple:
        """``I - h/2 J`` for the device blocks ``blocks`` (:meth:`_local_blocks`), factored."""
        fx, fv, ix, iv, _, _, lv, _, _ = blocks
        ainv, bmat, cmat = self._device_part(fx, fv, ix, h)
        dgo = self._netk[2][self._jdg]
        base, pos_dg, pos_ld = self._s_pattern()
        data = base.data.copy()
        np.subtract.at(data, pos_dg, (iv + ix @ bmat).ravel())
        if len(self._ld_j):
            np.subtract.at(data, pos_ld, lv.ravel())
        s_lu = SparseLU.factor(sparse.csc_matrix((data, base.indices, base.indptr),
                                                 shape=base.shape))
        n2 = s_lu.n
        scratch = (np.zeros(n2), np.zeros(n2), np.zeros(n2))
        return (ainv, bmat, cmat, s_lu.arrays, np.ascontiguousarray(dgo), scratch)

    def _update_jacobian(self) -> None:
        """New iteration matrix (device blocks and its sparse LU) and, where it pays, the
        network response at the present state."""
        blocks = self._local_blocks()
        self._blocks = blocks
        self._jac_kpf = self._effective_kpf()
        self._set_iteration_matrix()
        self._resp = self._network_response()
        self._hist[K.H_REFRESH] = 0.0
        self._hist[K.H_SINCE] = 0.0
        self.stats.jacobian_updates += 1

    def _set_iteration_matrix(self) -> None:
        self._minv = self._factor_iteration_matrix(self._blocks, self.config.step_s)

    def _network_response(self) -> NDArray[np.complex128]:
        """The warm start's response of the voltages at buses J to the DGs' sources
        (:func:`~mvmpc.plant.kernel.network_response`), or an empty one (warm start from the
        last solution) when moving the warm start would cost more than the fixed-point sweeps
        it saves: every use costs ``2 n_dg n_J`` products, a sweep about the sparse LU's entries
        (:data:`WARM_START_MAX_COST`)."""
        nd, nj = len(self.dg_names), len(self._j_buses)
        if 2 * nd * nj > WARM_START_MAX_COST * self._net_lu.nnz:
            return np.zeros((nd, 2, 0), dtype=complex)
        # forward differences of the network solution: a step of 1e-5 and a tolerance well
        # below it keep the response accurate to ~1e-7 (the network is linear in the sources
        # but for the loads' voltage dependence)
        tol = self.config.network_tol_pu
        return K.network_response(self._x, *self._kargs(), self._vj.copy(), min(tol, 1e-13),
                                  1e-5)

    def _follow_references(self) -> None:
        """Move the iteration matrix to the present power-factor references.

        A controller changes the references every few seconds; the devices' AVR rows depend on
        them linearly (:func:`~mvmpc.plant.kernel.reference_block_update`), so the per-DG
        blocks of the matrix (``A_i^-1``, ``B_i``, ``C_i``) follow them for the cost of a few
        7x7 inverses, and the Newton iteration keeps converging in one or two iterations. The
        network part ``S`` (one sparse LU) is kept from the last full matrix: it moves only
        through the DGs' 2x2 terminal blocks, and refactorising it at every reference change
        cost more than it saved (same iteration counts to 0.01 % on the benchmark's busy
        references). The iteration is a simplified Newton one either way: the matrix changes
        the rate, never the converged result (the same stopping tests), and a rate that
        degrades refreshes the whole matrix (:data:`~mvmpc.plant.kernel.THETA_REFRESH`).
        """
        if self._blocks is None or self._minv is None:
            return
        kpf_now = self._effective_kpf()
        d = kpf_now - self._jac_kpf
        if not np.any(d):
            return
        fx, fv, ix, _, _, _, _, px, pv = self._blocks
        K.reference_block_update(fx, fv, px, pv, self._ityp, self._par, d)
        self._jac_kpf = kpf_now
        self._minv = self._device_part(fx, fv, ix, self.config.step_s) + self._minv[3:]
        self.stats.reference_updates += 1

    @staticmethod
    def _device_part(fx: NDArray[np.float64], fv: NDArray[np.float64],
                     ix: NDArray[np.float64], h: float) -> tuple:
        """The per-DG blocks ``(A^-1, B, C)`` of the factored iteration matrix for step ``h``
        (:func:`mvmpc.plant.kernel.newton_direction`)."""
        c = 0.5 * h
        ainv = np.linalg.inv(np.eye(K.NX)[None] - c * fx)
        return (np.ascontiguousarray(ainv), np.ascontiguousarray(c * (ainv @ fv)),
                np.ascontiguousarray(ix @ ainv))

    def _avr_keep(self) -> NDArray[np.bool_]:
        """States that move with the AVRs open, per DG and state column (``(nd, NX)``)."""
        keep = np.zeros((len(self.dg_names), K.NX), dtype=bool)
        for i, typ in enumerate(self._ityp):
            if typ == K.SYNC5:
                keep[i] = True
                keep[i, K.X_XI] = False  # Efd = xi, held
            elif typ == K.INVERTER:
                keep[i, [K.X_P, K.X_Q]] = True
            else:
                keep[i, [K.X_DELTA, K.X_OMEGA, K.X_PM]] = True
        return keep

    def _tune_avrs(self) -> None:
        """PI gains of every synchronous machine's AVR (the tuning rule in the module docstring).

        The static gain ``dQ_i/dEfd_i`` (every other state settled, every AVR open) solves the
        linearised steady state of all devices and the network at once: one sparse system
        ``[f_x, f_V; G_x, G_V] [dx; dV] = -[f_x, G_x] e_xi`` (the kept states and the real bus
        voltages), factorised once, one right-hand side per machine.
        """
        sync5 = np.flatnonzero(self._ityp == K.SYNC5)
        if not len(sync5):
            return
        par_save = self._par.copy()
        self._par[:, K.P_KP] = 0.0
        self._par[:, K.P_KI] = 0.0
        self._eval()
        fx, fv, ix, iv, qx, qv, lv, _, _ = self._local_blocks()
        keep = self._avr_keep()
        nd = len(self.dg_names)
        idx = np.full((nd, K.NX), -1, dtype=np.int64)
        idx[keep] = np.arange(int(keep.sum()))
        ns = int(keep.sum())
        dgo = self._netk[2][self._jdg]
        rows: list[NDArray] = []
        cols: list[NDArray] = []
        vals: list[NDArray] = []
        for i in range(nd):
            ks = np.flatnonzero(keep[i])
            ri = idx[i, ks]
            vcols = ns + 2 * dgo[i] + np.arange(2)
            vrows = vcols
            # device rows: f_x on the kept states, f_V on the terminal voltage
            rows += [np.repeat(ri, len(ks)), np.repeat(ri, 2)]
            cols += [np.tile(ri, len(ks)), np.tile(vcols, len(ks))]
            vals += [fx[i][np.ix_(ks, ks)].ravel(), fv[i][ks].ravel()]
            # network rows: G_x = -dI/dx
            rows.append(np.repeat(vrows, len(ks)))
            cols.append(np.tile(ri, 2))
            vals.append(-ix[i][:, ks].ravel())
        aug = sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                         np.concatenate(cols))),
                                shape=(ns + 2 * len(self._others),) * 2).tocsr()
        g_v = self._network_real() - self._device_bus_blocks(iv, dgo)
        if len(self._ld_j):
            g_v = g_v - self._device_bus_blocks(lv, self._netk[2][self._ld_j])
        aug = aug + sparse.block_diag([sparse.csr_matrix((ns, ns)), g_v])
        lu = SparseLU.factor(aug)
        md = self.config.machine_data
        zth = self._thevenin_reactance_pu()
        for chunk in np.array_split(sync5, max(1, len(sync5) // 64)):
            rhs_ = np.zeros((aug.shape[0], len(chunk)))
            for c, i in enumerate(chunk):
                ks = np.flatnonzero(keep[i])
                rhs_[idx[i, ks], c] = -fx[i, ks, K.X_XI]
                rhs_[ns + 2 * dgo[i] + np.arange(2), c] = ix[i, :, K.X_XI]
            sol = lu.solve(rhs_)
            for c, i in enumerate(chunk):
                ks = np.flatnonzero(keep[i])
                gain = (qx[i, K.X_XI] + qx[i, ks] @ sol[idx[i, ks], c]
                        + qv[i] @ sol[ns + 2 * dgo[i] + np.arange(2), c])
                if not gain > 1e-6:
                    raise NetworkModelError(
                        f"{self.dg_names[i]}: non-positive field-to-Q gain {gain}")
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
        dgo = self._netk[2][self._jdg]
        buses, inv = np.unique(dgo, return_inverse=True)
        e = np.zeros((len(self._others), len(buses)), dtype=complex)
        e[buses, np.arange(len(buses))] = 1.0
        zii = self._net_lu.solve(e)[buses, np.arange(len(buses))][inv]
        y_net = 1.0 / zii - self._ymach
        return (1.0 / y_net).imag * self._par[:, K.P_SM]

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
        """The bus voltages at the present state (p.u.), kept until the state moves: a sample
        reads them for the measurement and again for the losses. The states move only through
        an integration (the step count) or an evaluation of the right-hand side (every
        reference, event, load change or network rebuild marks the plant dirty, which
        evaluates it on the next read); the key holds both with the time. Callers only read the
        array."""
        self._check_alive()
        if self._dirty:
            self._eval()
        key = (self._t, self.stats.steps, self._evals)
        if self._v_memo is not None and self._v_memo[0] == key:
            return self._v_memo[1]
        tot = K.injection_currents(self._x, self._ityp, self._par, self._u, self._jdg,
                                   self._ymach, self._ld_j, self._ld_s0, self._ld_par, self._vj)
        v = np.empty(len(self.bus_names), dtype=complex)
        v[self._others] = K.bus_voltages(self._netk, tot)
        v[self._slacks] = self._v_slacks
        self._v_memo = (key, v)
        return v

    def _slack_rows_at(self) -> tuple:
        key = self._tap_key()
        got = self._slack_csr.get(key)
        if got is None:  # once per tap position
            arr = self._arrays(key)
            slacks = np.asarray(arr.slacks, dtype=np.int64)
            rows = sparse.csr_matrix(arr.ybus, dtype=complex)[slacks]
            rows.sort_indices()
            got = self._slack_csr[key] = (slacks, rows.indptr, rows.indices, rows.data)
        return got

    def _grid_powers_at(self, v: NDArray[np.complex128]) -> NDArray[np.complex128]:
        slacks, ptr, idx, val = self._slack_rows_at()
        i_s = np.array([(val[a:b] * v[idx[a:b]]).sum() for a, b in itertools.pairwise(ptr)],
                       dtype=complex)
        return v[slacks] * np.conj(i_s) * self._base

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
            t_tap = self._next_tap_time()
            if t_tap is not None and t_tap <= t_next:
                t_next = t_tap
            self._integrate_to(t_next)
            if self._complete_taps():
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
        if self._at_rest():
            self.stats.rest_s += t1 - self._t
            self._t = float(t1)
            return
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
                    minv = self._factor_iteration_matrix(self._local_blocks(), h)
                    continue
            self._raise(st, t_reached, worst)
        if halvings or refreshed:
            self._minv = None if halvings else self._minv

    def _at_rest(self) -> bool:
        """No state moves faster than ``config.rest_tol``: ``self._f`` is the derivative at
        the present state and inputs, exactly (after :meth:`_eval`, or from the kernel's closing
        evaluation), so an interval without changes would leave the states where they are."""
        tol = self.config.rest_tol
        return tol > 0.0 and float(np.abs(self._f).max(initial=0.0)) <= tol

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
