"""The measured operating point of a network-model-based controller, and when to re-linearise.

Shared by mvmpc's MPC (:mod:`mvmpc.control.voltage_mpc_controller`) and the OFO peer
(:mod:`mvmpc.control.ofo`): both read the controlled voltages and every DG's P and Q from a
:class:`~mvmpc.signals.Measurement` (name lookups prepared once per set of names, not every
step) and linearise the DSO's network model (:class:`~mvmpc.network.sensitivity.
NetworkLinearisation`) at the measured point when it has moved (:class:`RefreshPolicy`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from mvmpc.network.sensitivity import NetworkLinearisation, VoltageSensitivities
from mvmpc.signals import Measurement

__all__ = ["MeasuredPoint", "RefreshPolicy", "Relinearisation"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RefreshPolicy:
    """When a controller re-linearises the network at the measured operating point.

    Attributes
    ----------
    p_fraction : float, default 0.1
        Any DG's P or Q moved by more than this fraction of its rating since the last
        linearisation (the operating point is the DGs' P and Q and the tap position).
    period_s : float, default inf
        At least this often (s); ``inf``: only when the operating point moves. The
        sensitivities barely change otherwise.
    load_scale : float, default 1.0
        The loads of the linearisation, as a multiple of the net's (the DSO's load estimate).
    """

    p_fraction: float = 0.1
    period_s: float = math.inf
    load_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p_fraction", "period_s", "load_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v) or v <= 0:
                raise ValueError(f"RefreshPolicy.{name} must be a number > 0, got {v!r}")
        if not math.isfinite(self.p_fraction) or not math.isfinite(self.load_scale):
            raise ValueError("RefreshPolicy.p_fraction and load_scale must be finite")


@njit(cache=True, nogil=True)
def _moved(p, p0, q, q0, threshold):  # pragma: no cover - compiled
    """Whether any ``|p - p0|`` or ``|q - q0|`` exceeds its ``threshold`` (NaN: no)."""
    for j in range(p.shape[0]):
        if abs(p[j] - p0[j]) > threshold[j] or abs(q[j] - q0[j]) > threshold[j]:
            return True
    return False


class _Positions:
    """Positions of fixed names in a measurement's name tuple, recomputed when it changes."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self._key: tuple[str, ...] | None = None
        self._have = np.zeros(0, dtype=bool)
        self._idx = np.zeros(0, dtype=np.intp)
        self.all_present = False

    def __call__(self, available: tuple[str, ...]) -> tuple[NDArray[np.bool_], NDArray[np.intp]]:
        if available is not self._key and available != self._key:
            pos = {n: i for i, n in enumerate(available)}
            self._have = np.array([n in pos for n in self.names], dtype=bool)
            self._idx = np.array([pos.get(n, 0) for n in self.names], dtype=np.intp)
            self._key = available
            self.all_present = bool(self._have.all())
        return self._have, self._idx


class MeasuredPoint:
    """Reads the controlled voltages and every DG's P, Q from measurements.

    Parameters
    ----------
    nodes : tuple of str
        Controlled nodes (every one must be measured).
    network : NetworkLinearisation
        Its DGs (order) and their values in the net, kept for DGs a measurement does not report.
    """

    def __init__(self, nodes: tuple[str, ...], network: NetworkLinearisation) -> None:
        self._nodes = _Positions(tuple(nodes))
        self._dgs = _Positions(tuple(network.dg_names))
        self._p0 = np.array(network.dg_p_mw, dtype=float)
        self._q0 = np.array(network.dg_q_mvar, dtype=float)

    def positions(self, m: Measurement) -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:
        """Where the controlled nodes and the network's DGs are in ``m``'s arrays, or None when
        some are not reported (then :meth:`voltages` and :meth:`dg_powers` say what to do).

        Parameters
        ----------
        m : Measurement
        """
        node_idx = self._nodes(m.bus_names)[1]
        if not (self._nodes.all_present and m.dg_names):
            return None
        dg_idx = self._dgs(m.dg_names)[1]
        return (node_idx, dg_idx) if self._dgs.all_present else None

    def voltages(self, m: Measurement) -> FloatArray:
        """Controlled-node voltages (p.u.), finite.

        Parameters
        ----------
        m : Measurement
            The measurement; it must report every controlled node's voltage (p.u.).

        Raises
        ------
        KeyError
            For a controlled node the measurement does not report.
        ValueError
            For a non-finite value.
        """
        have, idx = self._nodes(m.bus_names)
        if not self._nodes.all_present:
            missing = [n for n, h in zip(self._nodes.names, have, strict=True) if not h]
            raise KeyError(f"bus {missing[0]!r} is not measured; measured: {m.bus_names}")
        y = m.vm_pu[idx]
        if not math.isfinite(y.dot(y)):
            raise ValueError(f"non-finite voltage measurement at t = {m.t_s:g} s")
        return y

    def dg_powers(self, m: Measurement) -> tuple[FloatArray, FloatArray]:
        """Every DG's (P in MW, Q in Mvar, + injected), in the network's order; a DG the
        measurement does not report keeps the net's value (it is not controlled here).

        Parameters
        ----------
        m : Measurement
            The measurement (P in MW, Q in Mvar, + injected).

        Raises
        ------
        ValueError
            For a non-finite value.
        """
        have, idx = self._dgs(m.dg_names)
        if not m.dg_names:
            p, q = self._p0.copy(), self._q0.copy()
        elif self._dgs.all_present:
            p, q = m.p_mw[idx], m.q_mvar[idx]
        else:
            p = np.where(have, m.p_mw[idx], self._p0)
            q = np.where(have, m.q_mvar[idx], self._q0)
        if not (math.isfinite(p.dot(p)) and math.isfinite(q.dot(q))):
            raise ValueError(f"non-finite DG power measurement at t = {m.t_s:g} s")
        return p, q


def measured_taps(m: Measurement) -> int | dict[str, int] | None:
    """The tap positions a measurement reports: every OLTC's by name when the plant gives
    them (several substations), else the one ``tap_pos`` (None: no tap reported, a net
    without an OLTC)."""
    if m.tap_positions:
        return dict(m.tap_positions)
    return None if m.tap_pos is None else int(m.tap_pos)


class Relinearisation:
    """Linearises ``network`` at the measured point when :class:`RefreshPolicy` says so.

    Parameters
    ----------
    network : NetworkLinearisation
    policy : RefreshPolicy
    with_tap : bool
        Compute the voltage change of one tap step with every linearisation; otherwise
        :meth:`tap_effects` computes it when first asked.

    Attributes
    ----------
    sens : VoltageSensitivities or None
        Of the last linearisation.
    count : int
        Linearisations made since :meth:`reset`.
    """

    def __init__(self, network: NetworkLinearisation, policy: RefreshPolicy, *,
                 with_tap: bool = False) -> None:
        self.network = network
        self.policy = policy
        self.with_tap = with_tap
        s = np.asarray(network.dg_sn_mva, dtype=float)
        self._threshold = np.where(np.isfinite(s), policy.p_fraction * s, np.inf)
        self.reset()

    def reset(self) -> None:
        """Forget the last linearisation (the next :meth:`due` is True)."""
        self.sens: VoltageSensitivities | None = None
        self.count = 0
        self._p: FloatArray | None = None
        self._q: FloatArray | None = None
        self._t = -math.inf
        self._tap: dict[str, int] | None = None
        self._tap_raw: object = None  # the measured value behind _tap, for a cheap comparison
        self._tap_effects: tuple[dict, dict] | None = None

    def _taps(self, tap_pos: int | Mapping[str, int] | None) -> dict[str, int] | None:
        """The positions of the network's OLTCs in a measured ``tap_pos`` (one position: the
        first OLTC's; a mapping: by name, an OLTC it omits at the network's own position;
        None, no tap reported: every OLTC at the network's own position)."""
        names = tuple(getattr(self.network, "oltc_names", ()))
        if not names or self.network.tap_range is None:
            return None
        if tap_pos is None:
            return {}
        if isinstance(tap_pos, Mapping):
            return {n: int(tap_pos[n]) for n in names if n in tap_pos}
        return {names[0]: int(tap_pos)}

    @property
    def last_powers(self) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """``(P, Q, threshold)`` of the last linearisation (MW, Mvar, MW/Mvar; the arrays
        themselves, to read): what :meth:`due` compares a measurement with; None before the
        first."""
        if self._p is None or self._q is None:
            return None
        return self._p, self._q, self._threshold

    def due_apart_from_powers(self, t_s: float,
                              tap_pos: int | Mapping[str, int] | None) -> bool:
        """:meth:`due` without the comparison of the DGs' powers (which a caller has made on
        :attr:`last_powers`, e.g. in a compiled pass): a first linearisation, a tap position
        moved, or the period run out.

        Parameters
        ----------
        t_s : float
            Current time (s).
        tap_pos : int or mapping of str to int or None
            Measured tap position(s), as in :meth:`due`.
        """
        if self._p is None or self._q is None:
            return True
        if tap_pos != self._tap_raw and self._taps(tap_pos) != self._tap:
            return True
        return t_s - self._t >= self.policy.period_s - 1e-9

    def due(self, t_s: float, p_mw: FloatArray, q_mvar: FloatArray,
            tap_pos: int | Mapping[str, int] | None) -> bool:
        """Whether the operating point has moved since the last linearisation.

        Parameters
        ----------
        t_s : float
            Current time (s).
        tap_pos : int or mapping of str to int or None
            Measured tap position(s): one position (the first OLTC's), every OLTC's by name, or None
            (not reported).
        p_mw, q_mvar : ndarray
            Every DG's measured active (MW) and reactive (Mvar, + injected) power, in the network's
            order.
        """
        if self.due_apart_from_powers(t_s, tap_pos):
            return True
        return bool(_moved(np.asarray(p_mw, dtype=float), self._p,
                           np.asarray(q_mvar, dtype=float), self._q, self._threshold))

    def update(self, t_s: float, p_mw: FloatArray, q_mvar: FloatArray,
               tap_pos: int | Mapping[str, int] | None) -> VoltageSensitivities:
        """Linearise at the measured point now (``tap_pos``: one position, the first OLTC's,
        or every OLTC's by name: :func:`measured_taps`).

        Parameters
        ----------
        t_s : float
            Current time (s).
        tap_pos : int or mapping of str to int or None
            Measured tap position(s), as in :meth:`due`.
        p_mw, q_mvar : ndarray
            Every DG's measured active (MW) and reactive (Mvar, + injected) power, in the network's
            order.
        """
        tap = self._taps(tap_pos)
        v0 = None if self.sens is None else self.sens.v_pu  # a warm start: fewer iterations
        self.sens = self.network.at(p_mw, q_mvar, tap=tap, load_scale=self.policy.load_scale,
                                    with_tap=self.with_tap, v0=v0)
        self._p, self._q, self._t, self._tap = p_mw.copy(), q_mvar.copy(), float(t_s), tap
        self._tap_raw = dict(tap_pos) if isinstance(tap_pos, Mapping) else tap_pos
        self._tap_effects = None
        self.count += 1
        return self.sens

    def tap_effects(self) -> tuple[dict[str, FloatArray | None], dict[str, FloatArray | None]]:
        """Every OLTC's voltage change for a step up and down at the last linearised point
        (p.u., every bus; None at an end stop), computed on the first call after each
        :meth:`update` (two power flows per OLTC) and kept until the next: a tap coordinator
        needs them only when it is about to command a step.

        Raises
        ------
        RuntimeError
            Before the first :meth:`update`.
        """
        if self.sens is None:
            raise RuntimeError("tap_effects() needs a linearisation: call update() first")
        if self._tap_effects is None:
            if self.with_tap:
                self._tap_effects = (dict(self.sens.dv_dtaps), dict(self.sens.dv_dtaps_down))
            else:
                self._tap_effects = self.network.tap_effects(
                    self.sens, self._p, self._q, load_scale=self.policy.load_scale)
        return self._tap_effects
