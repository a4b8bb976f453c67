"""Voltage sensitivities of a network at a solved operating point, from its power-flow Jacobian.

What a controller needs to predict how bus voltage magnitudes move when a DG changes its active or
reactive power, or when the OLTC moves one tap: ``d|V|/dP``, ``d|V|/dQ`` (p.u. per MW / Mvar
injected) and the voltage change of one tap step. No plant experiment is involved: the numbers
come from the network's admittance matrix, the operating point and the load model.

Method
------
At a power-flow solution ``V`` the mismatch ``G(θ, |V|) = V ⊙ conj(Y V) − S_inj + S_load(|V|) = 0``
holds at every non-slack bus. A small injection change ``ΔS`` at bus ``j`` moves the solution by
``Δx = J⁻¹ [ΔP e_j; ΔQ e_j]`` with ``x = (θ, |V|)`` of the non-slack buses and ``J = ∂G/∂x``
(the polar Newton-Raphson Jacobian, ``dS/dθ`` and ``dS/d|V|`` as in MATPOWER's ``dSbus_dV``,
plus the loads' voltage dependence ``dS_load/d|V|`` on the ``|V|`` columns). One sparse LU of
``J`` gives every DG's columns (two solves per DG bus). Slack buses keep their voltage.

The load model is each load's ZIP polynomial in ``|V|`` (relative to 1 p.u., as
:class:`mvmpc.network.powerflow.FactorisedNetwork` and pandapower evaluate it); constant-power
loads contribute nothing to ``J``.

Sign conventions: injections positive (pandapower's sgen convention, :mod:`mvmpc.conventions`):
``dv_dp[i, j] > 0`` means more active power from DG ``j`` raises ``|V_i|``. A tap step ``+1``
raises the HV tap position (lowers the MV voltage in the benchmark); ``dv_dtap`` is the voltage
change of that one step, computed by a power flow at the next position (a finite step, not a
derivative: taps are discrete).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandapower as pp
from numpy.typing import ArrayLike, NDArray
from scipy import sparse

from mvmpc.network.arrays import NetworkArrays, NetworkModelError
from mvmpc.network.content import shared_network_arrays
from mvmpc.network.jacobian import PolarJacobian
from mvmpc.network.net_copy import copy_net
from mvmpc.network.powerflow import FactorisedNetwork

__all__ = [
    "NetworkLinearisation",
    "VoltageSensitivities",
    "injection_sensitivities",
]

FloatArray = NDArray[np.float64]


def _slack_positions(slack: int | ArrayLike, n: int) -> NDArray[np.int64]:
    pos = np.atleast_1d(np.asarray(slack, dtype=np.int64))
    if pos.size == 0 or np.any(pos < 0) or np.any(pos >= n):
        raise ValueError(f"slack positions must lie in [0, {n}), got {slack!r}")
    return np.unique(pos)


def injection_sensitivities(
    ybus: sparse.spmatrix,
    slack: int | ArrayLike,
    v: ArrayLike,
    inj_bus: ArrayLike,
    *,
    load_bus: ArrayLike | None = None,
    load_s: ArrayLike | None = None,
    load_zip: ArrayLike | None = None,
    load_dsdv: ArrayLike | None = None,
    slack_power: bool = False,
) -> tuple[FloatArray, ...]:
    """``d|V|/dP`` and ``d|V|/dQ`` of every bus for injections at ``inj_bus`` (all in p.u.).

    Parameters
    ----------
    ybus : sparse matrix, shape (n, n)
        Complex bus admittance matrix (p.u.).
    slack : int or array of int
        Positions of the buses whose voltage is fixed (external grids).
    v : array_like, shape (n,)
        Complex bus voltages of a power-flow solution (p.u.).
    inj_bus : array_like of int, shape (m,)
        Bus positions of the injections (e.g. DG terminals); repeats allowed.
    load_bus, load_s, load_zip : array_like, optional
        Loads: bus positions, nominal consumption (p.u., at 1 p.u. voltage) and ZIP fractions
        ``(z_p, i_p, z_q, i_q)`` per load; their voltage dependence enters the Jacobian.
        Default: no voltage-dependent load.
    load_dsdv : array_like of complex, shape (n_load,), optional
        Instead of ``load_s`` / ``load_zip``: each load's ``dS/d|V|`` at the point (p.u. of
        consumption per p.u. of voltage), e.g. from voltage exponents about the operating point.
    slack_power : bool
        Also return the derivatives of the active power the slack buses deliver (from the same
        Jacobian solve).

    Returns
    -------
    dvm_dp, dvm_dq : ndarray, shape (n, m)
        Change of ``|V|`` (p.u.) per p.u. of active / reactive power injected at each
        ``inj_bus``. Rows of slack buses are zero; a column for an injection at a slack bus is
        zero.
    dps_dp, dps_dq : ndarray, shape (m,)
        Only with ``slack_power=True``: change of the total active power injected by the slack
        buses, ``sum_s Re(V_s conj((Y V)_s))`` (p.u.), per p.u. of active / reactive power
        injected at each ``inj_bus``. With the loads' and the other injections' active powers
        fixed this is the change of the network's active losses (constant-power loads: exactly;
        voltage-dependent loads: plus their consumption change, which the Jacobian includes).
        An injection at a slack bus gets ``-1`` for ``dps_dp`` and ``0`` for ``dps_dq``.

    Raises
    ------
    ValueError
        If the shapes disagree, ``v`` is not finite or the Jacobian is singular (a voltage
        collapse point or an islanded bus).
    """
    y = ybus if sparse.isspmatrix_csr(ybus) and ybus.dtype == complex else \
        sparse.csr_matrix(ybus, dtype=complex)
    n = y.shape[0]
    v = np.asarray(v, dtype=complex)
    if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v == 0):
        raise ValueError(f"v must be {n} finite non-zero complex voltages")
    inj = np.asarray(inj_bus, dtype=np.int64).ravel()
    if np.any(inj < 0) or np.any(inj >= n):
        raise ValueError(f"inj_bus positions must lie in [0, {n})")
    sl = _slack_positions(slack, n)
    d_load = None
    lb = None
    if load_bus is not None and len(np.atleast_1d(load_bus)) and (
            load_s is not None or load_dsdv is not None):
        lb = np.asarray(load_bus, dtype=np.int64)
        d_load = _load_dsdv(lb, np.abs(v), load_s, load_zip, load_dsdv)
    return PolarJacobian(y, sl, lb).sensitivities(v, inj, d_load, slack_power=slack_power)


def _load_dsdv(lb: NDArray[np.int64], vm: FloatArray, load_s: ArrayLike | None,
               load_zip: ArrayLike | None, load_dsdv: ArrayLike | None,
               ) -> NDArray[np.complex128]:
    """Each load's ``dS/d|V|`` (p.u.): given, or from its ZIP fractions at ``vm``."""
    if load_dsdv is not None:
        d_load = np.asarray(load_dsdv, dtype=complex)
        if d_load.shape != lb.shape or not np.all(np.isfinite(d_load)):
            raise ValueError("load_dsdv needs one finite value per load")
        return d_load
    ls = np.asarray(load_s, dtype=complex)
    zp, ip, zq, iq = np.asarray(load_zip, dtype=float).reshape(-1, 4).T
    vml = vm[lb]
    return ls.real * (2.0 * zp * vml + ip) + 1j * ls.imag * (2.0 * zq * vml + iq)


@dataclass(frozen=True)
class VoltageSensitivities:
    """Voltage sensitivities at one operating point, in physical units.

    Attributes
    ----------
    bus_names : tuple of str
        Rows: the buses, in array order.
    dg_names : tuple of str
        Columns: the DGs (static generators), in the net's order.
    vm_pu : ndarray, shape (nb,)
        Voltage magnitudes at the operating point (p.u.).
    dv_dp, dv_dq : ndarray, shape (nb, ndg)
        ``d|V_i| / dP_j`` and ``d|V_i| / dQ_j`` (p.u. per MW and per Mvar injected by DG ``j``).
    dv_dtap : ndarray, shape (nb,), or None
        Voltage change of one tap step ``+1`` of the (first) OLTC from the operating point
        (p.u.), None without an OLTC or at the end stop.
    dv_dtap_down : ndarray, shape (nb,), or None
        The same for a step ``-1``.
    tap_pos : int or None
        Tap position of the (first) OLTC at the operating point.
    dg_buses : tuple of str
        Terminal bus of each DG (``dg_names`` order); empty when not known.
    load_names : tuple of str
        The loads of ``dv_dp_load``'s columns; empty when not computed.
    dv_dp_load : ndarray, shape (nb, nload), or None
        ``d|V_i| / dP`` injected at each load's bus (p.u. per MW): minus the effect of the
        load's own consumption growing.
    load_p_mw : ndarray, shape (nload,), or None
        Each load's active consumption at the operating point (MW, at its voltage).
    dv_dtaps, dv_dtaps_down : mapping of str to ndarray or None
        ``dv_dtap`` / ``dv_dtap_down`` of every OLTC, by transformer name (one HV/MV
        substation each): a step of one substation's tap moves the feeders it supplies.
    tap_positions : mapping of str to int
        Every OLTC's position at the operating point.
    v_pu : ndarray of complex, shape (nb,), or None
        The complex bus voltages of the operating point's power flow (p.u.), from which
        :meth:`NetworkLinearisation.tap_effects` starts.
    """

    bus_names: tuple[str, ...]
    dg_names: tuple[str, ...]
    vm_pu: FloatArray
    dv_dp: FloatArray
    dv_dq: FloatArray
    dv_dtap: FloatArray | None = None
    dv_dtap_down: FloatArray | None = None
    tap_pos: int | None = None
    dg_buses: tuple[str, ...] = ()
    load_names: tuple[str, ...] = ()
    dv_dp_load: FloatArray | None = None
    load_p_mw: FloatArray | None = None
    dv_dtaps: Mapping[str, FloatArray | None] = field(default_factory=dict)
    dv_dtaps_down: Mapping[str, FloatArray | None] = field(default_factory=dict)
    tap_positions: Mapping[str, int] = field(default_factory=dict)
    v_pu: NDArray[np.complex128] | None = field(default=None, repr=False, compare=False)
    _rows: Mapping[str, int] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_rows", {b: i for i, b in enumerate(self.bus_names)})

    def rows(self, buses: Sequence[str]) -> NDArray[np.int64]:
        """Row positions of ``buses``; KeyError naming the first unknown one.

        Parameters
        ----------
        buses : sequence of str
            Bus names.
        """
        try:
            return np.array([self._rows[b] for b in buses], dtype=np.int64)
        except KeyError as exc:
            raise KeyError(f"bus {exc.args[0]!r} is not in the network") from None

    def columns(self, dgs: Sequence[str]) -> NDArray[np.int64]:
        """Column positions of ``dgs``; KeyError naming the first unknown one.

        Parameters
        ----------
        dgs : sequence of str
            DG names.
        """
        pos = {d: j for j, d in enumerate(self.dg_names)}
        try:
            return np.array([pos[d] for d in dgs], dtype=np.int64)
        except KeyError as exc:
            raise KeyError(f"DG {exc.args[0]!r} is not in the network") from None


class NetworkLinearisation:
    """A network prepared once, linearised on demand at measured operating points.

    The pandapower net is read once (admittance matrices per tap position, built lazily and
    kept); :meth:`at` then works on arrays only: a power flow with the measured DG powers (loads
    at the net's values, optionally scaled) and the Jacobian sensitivities there.

    Parameters
    ----------
    net : pandapowerNet
        Not modified. Its in-service static generators are the DGs; every in-service external
        grid is a slack (one per HV/MV substation).
    oltc : str or sequence of str, optional
        Name(s) of the tap-changing transformer(s) whose steps :meth:`at` evaluates (one per
        substation; the first is the one ``tap_pos``, ``tap_range`` and ``dv_dtap`` refer to);
        None: no tap effect.
    load_exponents : (float, float), optional
        Voltage exponents ``(k_p, k_q)`` of the loads about the operating point,
        ``dP/P = k_p d|V|/|V|`` (1: constant current, 2: constant impedance): the DSO's load
        model, e.g. ``(1, 2)`` for the plant's default loads (P constant current, Q constant
        impedance, :class:`mvmpc.plant.LoadModel`). Default: the net's own ZIP data (constant
        power for pandapower's defaults).

    Raises
    ------
    NetworkModelError
        If the net cannot be represented (see :func:`mvmpc.network.arrays.network_arrays`) or
        ``oltc`` names no transformer.
    """

    def __init__(self, net: pp.pandapowerNet, oltc: str | Sequence[str] | None = None, *,
                 load_exponents: tuple[float, float] | None = None) -> None:
        if load_exponents is not None:
            kp, kq = (float(x) for x in load_exponents)
            if not (np.isfinite(kp) and np.isfinite(kq)):
                raise ValueError(f"load_exponents must be finite, got {load_exponents!r}")
            load_exponents = (kp, kq)
        self.load_exponents = load_exponents
        self._net = copy_net(net)
        names = () if oltc is None else ((oltc,) if isinstance(oltc, str) else tuple(oltc))
        self.oltc_names: tuple[str, ...] = names
        self._oltc_idxs: dict[str, int] = {}
        self._tap_ranges: dict[str, tuple[int, int]] = {}
        for name in names:
            hit = self._net.trafo.index[self._net.trafo.name == name]
            if len(hit) != 1:
                raise NetworkModelError(f"no single transformer named {name!r} for the OLTC")
            idx = int(hit[0])
            tr = self._net.trafo.loc[idx]
            self._oltc_idxs[name] = idx
            self._tap_ranges[name] = (int(tr.tap_min), int(tr.tap_max))
        self._by_tap: dict[tuple[int, ...] | None, tuple[NetworkArrays, FactorisedNetwork]] = {}
        # per tap key: the Jacobian's prepared structure and the injection buses it is asked
        # for (the DG terminals, then the load buses)
        self._jac: dict[tuple[int, ...] | None, tuple[PolarJacobian, NDArray[np.int64]]] = {}
        # the private copy's own positions never change (other positions are other copies)
        self._own_taps = {n: int(self._net.trafo.at[i, "tap_pos"])
                          for n, i in self._oltc_idxs.items()}
        arr, _ = self._prepared(self._key(None))
        self.bus_names: tuple[str, ...] = arr.bus_names
        self.dg_names: tuple[str, ...] = arr.sgen_names
        self.base_mva = float(arr.base_mva)
        self.dg_sn_mva: FloatArray = np.asarray(arr.sgen_sn_mva, dtype=float).copy()
        self.dg_p_mw: FloatArray = arr.sgen_s_pu.real * arr.base_mva
        self.dg_q_mvar: FloatArray = arr.sgen_s_pu.imag * arr.base_mva

    @property
    def _oltc_idx(self) -> int | None:
        return self._oltc_idxs[self.oltc_names[0]] if self.oltc_names else None

    @property
    def tap_positions(self) -> dict[str, int]:
        """The net's own position of every OLTC, by name."""
        return dict(self._own_taps)

    @property
    def tap_pos(self) -> int | None:
        """The net's own tap position of the (first) OLTC (None without one)."""
        if not self.oltc_names:
            return None
        return self.tap_positions[self.oltc_names[0]]

    @property
    def tap_range(self) -> tuple[int, int] | None:
        """End stops of the (first) OLTC (None without one)."""
        return self._tap_ranges[self.oltc_names[0]] if self.oltc_names else None

    @property
    def tap_ranges(self) -> dict[str, tuple[int, int]]:
        """End stops of every OLTC, by name."""
        return dict(self._tap_ranges)

    def _prepared(self, key: tuple[int, ...] | None) -> tuple[NetworkArrays, FactorisedNetwork]:
        if key not in self._by_tap:
            net = self._net
            if key is not None and key != self._key(None):
                net = copy_net(net)
                for name, t in zip(self.oltc_names, key, strict=True):
                    net.trafo.loc[self._oltc_idxs[name], "tap_pos"] = t
            arr = shared_network_arrays(net)  # read-only, cached by the net's content
            self._by_tap[key] = (arr, FactorisedNetwork(arr.ybus, arr.slacks))
        return self._by_tap[key]

    def _jacobian(self, key: tuple[int, ...] | None, arr: NetworkArrays,
                  ) -> tuple[PolarJacobian, NDArray[np.int64]]:
        """The power-flow Jacobian's structure at tap positions ``key``, prepared once, with the
        injection buses of :meth:`at` (DG terminals, then load buses)."""
        if key not in self._jac:
            jac = PolarJacobian(arr.ybus, _slack_positions(arr.slacks, len(arr.bus_names)),
                                arr.load_bus)
            inj = np.concatenate([arr.sgen_bus, arr.load_bus]).astype(np.int64)
            self._jac[key] = (jac, inj)
        return self._jac[key]

    def solve(self, p_mw: ArrayLike | None = None, q_mvar: ArrayLike | None = None, *,
              tap: int | Mapping[str, int] | None = None, load_scale: float = 1.0,
              v0: ArrayLike | None = None) -> NDArray[np.complex128]:
        """Complex bus voltages (p.u., :attr:`bus_names` order) with the DGs at ``p_mw`` /
        ``q_mvar`` (MW / Mvar injected, :attr:`dg_names` order; default the net's values),
        the loads at ``load_scale`` times the net's and the OLTCs at ``tap`` (the first
        OLTC's position, or a position per OLTC name; the others at the net's).

        Parameters
        ----------
        p_mw, q_mvar : array_like, shape (ndg,), optional
            DG active / reactive power (MW / Mvar injected, :attr:`dg_names` order); default the
            net's values.
        tap : int or mapping of str to int, optional
            OLTC position(s): the first OLTC's, or one per OLTC name; default the net's.
        load_scale : float, default 1.0
            Loads at this multiple (>= 0) of the net's values.
        v0 : array_like of complex, optional
            Starting voltages (p.u.) of the power flow; default the solver's.

        Raises
        ------
        ValueError
            If the inputs are not finite or the power flow does not converge.
        """
        return self._solve_key(self._key(tap), p_mw, q_mvar, load_scale, v0)

    def _solve_key(self, key: tuple[int, ...] | None, p_mw: ArrayLike | None,
                   q_mvar: ArrayLike | None, load_scale: float,
                   v0: ArrayLike | None) -> NDArray[np.complex128]:
        arr, fac = self._prepared(key)
        s = self._injections(arr, p_mw, q_mvar)
        if not (np.isfinite(load_scale) and load_scale >= 0):
            raise ValueError(f"load_scale must be finite and >= 0, got {load_scale!r}")
        v, _, err, ok = fac.solve(arr.v_slacks, s, arr.load_bus, arr.load_s_pu * load_scale,
                                  arr.load_zip, v0=None if v0 is None else np.asarray(v0))
        if not ok:
            raise ValueError(f"power flow did not converge at this operating point "
                             f"(last update {err:.2e} p.u.)")
        return v

    def _key(self, tap: int | Mapping[str, int] | None) -> tuple[int, ...] | None:
        """Every OLTC's position (``oltc_names`` order) for a ``tap`` argument; None without
        OLTC. ValueError outside an end stop or for an unknown OLTC."""
        if not self.oltc_names:
            return None
        pos = self.tap_positions
        if isinstance(tap, Mapping):
            unknown = [n for n in tap if n not in pos]
            if unknown:
                raise ValueError(f"unknown OLTC {unknown[0]!r}; OLTCs: {list(self.oltc_names)}")
            pos.update({n: int(t) for n, t in tap.items()})
        elif tap is not None:
            pos[self.oltc_names[0]] = int(tap)
        for name, t in pos.items():
            lo, hi = self._tap_ranges[name]
            if not lo <= t <= hi:
                raise ValueError(f"tap position {t} of {name!r} outside the end stops {lo}..{hi}")
        return tuple(pos[n] for n in self.oltc_names)

    def _injections(self, arr: NetworkArrays, p_mw: ArrayLike | None,
                    q_mvar: ArrayLike | None) -> NDArray[np.complex128]:
        nd = len(arr.sgen_names)
        p = self.dg_p_mw if p_mw is None else np.asarray(p_mw, dtype=float)
        q = self.dg_q_mvar if q_mvar is None else np.asarray(q_mvar, dtype=float)
        if p.shape != (nd,) or q.shape != (nd,):
            raise ValueError(f"p_mw and q_mvar need one value per DG ({nd})")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise ValueError("DG powers must be finite")
        s = np.zeros(len(arr.bus_names), dtype=complex)
        np.add.at(s, arr.sgen_bus, (p + 1j * q) / arr.base_mva)
        return s

    def at(self, p_mw: ArrayLike | None = None, q_mvar: ArrayLike | None = None, *,
           tap: int | Mapping[str, int] | None = None, load_scale: float = 1.0,
           with_tap: bool = True, v0: ArrayLike | None = None) -> VoltageSensitivities:
        """Sensitivities at the operating point with the DGs at ``p_mw`` / ``q_mvar``.

        Parameters
        ----------
        p_mw, q_mvar : array_like, shape (ndg,), optional
            DG active / reactive power (MW / Mvar injected, :attr:`dg_names` order), e.g.
            measured; default the net's values.
        tap : int or mapping of str to int, optional
            OLTC position(s): the first OLTC's, or one per OLTC name; default the net's.
        load_scale : float
            Loads at this multiple of the net's values (the DSO's load estimate).
        with_tap : bool
            Also compute the voltage change of one step up and down of every OLTC (two more
            power flows per OLTC, warm-started).
        v0 : array_like of complex, shape (nb,), optional
            Start of the power flow (p.u.), e.g. the last linearisation's ``v_pu`` (fewer
            iterations; the same solution to the power flow's tolerance).

        Returns
        -------
        VoltageSensitivities
        """
        key = self._key(tap)
        arr, _ = self._prepared(key)
        v = self._solve_key(key, p_mw, q_mvar, load_scale, v0)
        ls = arr.load_s_pu * load_scale
        vml = np.abs(v[arr.load_bus])
        zp, ip, zq, iq = arr.load_zip.T  # the consumption at the point, by the net's ZIP
        pc = ls.real * (zp * vml**2 + ip * vml + 1.0 - zp - ip)
        if self.load_exponents is None:
            d_load = _load_dsdv(arr.load_bus, np.abs(v), ls, arr.load_zip, None)
        else:
            qc = ls.imag * (zq * vml**2 + iq * vml + 1.0 - zq - iq)
            kp, kq = self.load_exponents
            d_load = (kp * pc + 1j * kq * qc) / vml
        # DG terminals, then the load buses (an injection there: a load disconnecting)
        # (the loads' reactive power is not asked for: no Q columns there)
        jac, inj = self._jacobian(key, arr)
        dvp, dvq = jac.sensitivities(v, inj, d_load, q_bus=arr.sgen_bus)
        nd = len(arr.sgen_bus)
        dvp_load = dvp[:, nd:]
        dvp = dvp[:, :nd]
        ups: dict[str, FloatArray | None] = {}
        downs: dict[str, FloatArray | None] = {}
        if with_tap and key is not None:
            ups, downs = self._tap_effects(key, v, p_mw, q_mvar, load_scale)
        first = self.oltc_names[0] if self.oltc_names else None
        base = arr.base_mva
        return VoltageSensitivities(
            bus_names=arr.bus_names, dg_names=arr.sgen_names, vm_pu=np.abs(v),
            dv_dp=dvp / base, dv_dq=dvq / base, dv_dtap=ups.get(first),
            dv_dtap_down=downs.get(first), tap_pos=None if key is None else key[0],
            dg_buses=tuple(arr.bus_names[b] for b in arr.sgen_bus),
            dv_dtaps=ups, dv_dtaps_down=downs,
            tap_positions={} if key is None else dict(zip(self.oltc_names, key, strict=True)),
            load_names=tuple(arr.load_names), dv_dp_load=dvp_load / base,
            load_p_mw=pc * base, v_pu=v)

    def tap_effects(self, sens: VoltageSensitivities, p_mw: ArrayLike | None = None,
                    q_mvar: ArrayLike | None = None, *, load_scale: float = 1.0,
                    ) -> tuple[dict[str, FloatArray | None], dict[str, FloatArray | None]]:
        """The voltage change of one step up and one step down of every OLTC from the point of
        ``sens`` (what :meth:`at` with ``with_tap=True`` puts in ``dv_dtaps`` /
        ``dv_dtaps_down``), for a caller that needs them only now and then: two power flows
        per OLTC, warm-started from ``sens.v_pu``.

        Parameters
        ----------
        sens : VoltageSensitivities
            A linearisation by :meth:`at` of this network (its tap positions and voltages).
        p_mw, q_mvar : array_like, shape (ndg,), optional
            The DG powers ``sens`` was computed at (MW / Mvar injected); default the net's.
        load_scale : float, default 1.0
            The load scale ``sens`` was computed at.

        Returns
        -------
        ups, downs : dict of str to ndarray or None
            Per OLTC name, ``|V|`` after the step less ``|V|`` before (p.u., every bus); None
            at an end stop. Empty without an OLTC.

        Raises
        ------
        ValueError
            If ``sens`` has no voltages (not made by :meth:`at`) or a power flow fails.
        """
        if not self.oltc_names:
            return {}, {}
        if sens.v_pu is None:
            raise ValueError("tap_effects needs a linearisation made by at() (it has v_pu)")
        key = self._key(dict(sens.tap_positions))
        return self._tap_effects(key, sens.v_pu, p_mw, q_mvar, load_scale)

    def _tap_effects(self, key: tuple[int, ...], v: NDArray[np.complex128],
                     p_mw: ArrayLike | None, q_mvar: ArrayLike | None, load_scale: float,
                     ) -> tuple[dict[str, FloatArray | None], dict[str, FloatArray | None]]:
        ups: dict[str, FloatArray | None] = {}
        downs: dict[str, FloatArray | None] = {}
        vm = np.abs(v)
        for k, name in enumerate(self.oltc_names):
            lo, hi = self._tap_ranges[name]
            ups[name] = downs[name] = None
            for step, out in ((+1, ups), (-1, downs)):
                if lo <= key[k] + step <= hi:
                    moved = (*key[:k], key[k] + step, *key[k + 1:])
                    out[name] = np.abs(self._solve_key(moved, p_mw, q_mvar, load_scale, v)) - vm
        return ups, downs
