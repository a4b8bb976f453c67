"""Local voltage-control laws and a conventional OLTC relay: the baselines a DSO compares with.

Every class here is a :class:`~mvmpc.control.base.Controller` (``initialise(m0)``, ``step(m)``,
``voltage_references()``), called every ``sampling_time_s`` (default 2 s, the MPC's T) by
:func:`mvmpc.scenarios.closed_loop.run_controller`. Each keeps its state in the object and reads a
frozen, validated configuration dataclass.

Conventions (:mod:`mvmpc.conventions`): reactive power in Mvar, **positive when injected**;
power-factor references in (0, 1] and **absorbing** (under-excited), ``Q = -P tan(acos pf)``;
voltages in p.u.; a tap step ``+1`` raises the HV tap position and so **lowers** the MV busbar
voltage.

The laws
--------
:class:`NoControl`
    Every DG at unity power factor, the OLTC left where it is.
:class:`FixedPowerFactor`
    A constant absorbing power factor (default 0.95) on the selected DGs.
:class:`CosPhiP`
    The cos φ(P) characteristic: ``pf = 1`` up to ``P/Pn = 0.5``, then linear in pf down to
    ``pf = 0.9`` absorbing at ``P/Pn = 1``, flat beyond (:data:`COSPHI_P_STANDARD`). This is the
    standard characteristic as commonly reported for the German VDE-AR-N 4105 (LV; there the end
    point is 0.95 for small units) and VDE-AR-N 4110 (MV) application rules; the Italian
    CEI 0-21 / CEI 0-16 rules are commonly reported to use the same shape (cos φ = 1 up to
    0.5 Pn, linear to the minimum cos φ, 0.9, at Pn), there enabled only above a lock-in voltage
    (about 1.05 Vn) and disabled below a lock-out voltage. The lock-in / lock-out logic is
    **not** modelled here and the exact figures (minimum cos φ by unit size, lock-in values)
    vary between editions: the curve is "in the style of" these codes, not a certified
    implementation. ``P`` is the DG's measured terminal power and ``Pn`` its rated active power
    (Table 2 "nominal"); the result is sent as a power-factor reference, which the DG's AVR turns
    into ``Q = -P tan(acos pf)``.
:class:`QU`
    Volt-var: a reactive-power reference from the DG's own measured terminal voltage, through a
    piecewise-linear curve in p.u. of the DG's rating ``sn_mva`` (flat beyond the end points) and
    a first-order response filter. Presets:

    * :data:`QU_IEEE1547_CAT_B` — IEEE 1547-2018 category B default: (0.92 p.u., +0.44),
      (0.98, 0), (1.02, 0), (1.08, -0.44), with V_ref = 1 p.u. and an open-loop response time of
      5 s;
    * :data:`QU_EU_LINEAR` — a European-style Q(U) characteristic without dead band, our choice
      in the style commonly reported for VDE-AR-N 4110: linear from +0.33 p.u. (injecting) at
      0.93 p.u. through 0 at 1.00 p.u. to -0.33 p.u. (absorbing) at 1.07 p.u., flat beyond.
      0.33 is tan(acos 0.95), the Q range that code family is commonly reported to require
      (there relative to the installed active power; here, for simplicity, relative to the
      rating ``sn_mva``, which is larger by 1 / 0.8, the rated power factor — a stronger law).

    **Response time → time constant.** IEEE 1547-2018 defines the open-loop response time as the
    time for the output to reach 90 % of its final change after a step of the input. For a
    first-order lag ``1 - exp(-t/τ) = 0.9`` gives ``τ = T_resp / ln 10`` (5 s → 2.17 s); the
    fraction is configurable (``response_fraction = 0.95`` gives the common ``τ = T_resp / 3``).
    The lag is discretised exactly for a piecewise-constant input: at every step
    ``q_k = a q_{k-1} + (1 - a) q*(V_k)``, ``a = exp(-T/τ)``, so after a step of the target the
    reference has moved by ``1 - exp(-n T/τ)`` of it after the n-th step. The DG's own Q loop
    (the plant's AVR, a first-order lag of 2 s) comes on top.
:class:`VoltageRelay`
    A conventional automatic voltage-control relay on the OLTC, as OpenDSS's ``RegControl`` or
    GridLAB-D's ``regulator`` without line-drop compensation: it measures the MV busbar (N02),
    and when the voltage stays outside ``vreg ± band/2`` for ``delay_s`` continuously it commands
    one tap step towards the band; the timer then restarts. Reverse-flow unaware by construction:
    it never sees the feeder ends. Defaults and their reasons: ``vreg = 1.00 p.u.`` (in a
    generation-dominated network the DSO lowers the busbar set point from the load-era
    1.03-1.05 p.u. to the centre of the statutory band so the voltage rise along the feeders
    fits), ``band = 0.025 p.u.`` total (±0.0125: wider than the ≈0.0155 p.u. a 1.5 % tap moves
    the busbar, otherwise the relay hunts — 0.015 would be narrower than one step), ``delay_s =
    30 s`` (a typical first-step delay of MV relays), end stops -6 … +6 (Table 3).
:class:`Combined`
    Several controllers at once (e.g. a DG law and the relay): setpoints are merged, later
    controllers win per DG, tap steps add up.

Helpers :func:`dg_terminals` and :func:`dg_rated_power_mw` read the DGs' terminal buses, ratings
and rated active powers from a pandapower net (``net.sgen``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from mvmpc.control.base import ControlAction, Controller, StepCounters
from mvmpc.control.local_law_config import (
    COSPHI_P_STANDARD,
    DEFAULT_SAMPLING_TIME_S,
    QU_CURVES,
    QU_EU_LINEAR,
    QU_IEEE1547_CAT_B,
    CosPhiCurve,
    CosPhiPConfig,
    FixedPowerFactorConfig,
    NoControlConfig,
    QUConfig,
    QUCurve,
    VoltageRelayConfig,
    _config_from,
    dg_rated_power_mw,
    dg_terminals,
)
from mvmpc.signals import Measurement, Setpoints

__all__ = [
    "COSPHI_P_STANDARD",
    "QU",
    "QU_CURVES",
    "QU_EU_LINEAR",
    "QU_IEEE1547_CAT_B",
    "Combined",
    "CosPhiCurve",
    "CosPhiP",
    "CosPhiPConfig",
    "FixedPowerFactor",
    "FixedPowerFactorConfig",
    "NoControl",
    "NoControlConfig",
    "QUConfig",
    "QUCurve",
    "VoltageRelay",
    "VoltageRelayConfig",
    "dg_rated_power_mw",
    "dg_terminals",
    "merge_setpoints",
]

_TIME_TOL_S = 1e-9


# --------------------------------------------------------------------------------------------
# controllers
# --------------------------------------------------------------------------------------------


class _Picker:
    """Positions of fixed names in a measurement's name tuple, recomputed only when it changes."""

    def __init__(self, names: Sequence[str], kind: str) -> None:
        self.names = tuple(names)
        self.kind = kind
        self._key: tuple[str, ...] | None = None
        self._idx = np.zeros(0, dtype=np.intp)

    def __call__(self, available: tuple[str, ...]) -> np.ndarray:
        if available is not self._key and available != self._key:
            pos = {n: i for i, n in enumerate(available)}
            missing = [n for n in self.names if n not in pos]
            if missing:
                raise KeyError(f"{self.kind} {missing[0]!r} is not measured; measured: {available}")
            self._idx = np.array([pos[n] for n in self.names], dtype=np.intp)
            self._key = available
        return self._idx


class _LocalLaw:
    """Common parts: name, period, counters, no voltage references."""

    name: str
    sampling_time_s: float

    def __init__(self, name: str, sampling_time_s: float) -> None:
        if not isinstance(name, str) or not name:
            raise ValueError(f"name must be a non-empty str, got {name!r}")
        self.name = name
        self.sampling_time_s = float(sampling_time_s)
        self.counters = StepCounters()

    def voltage_references(self) -> Mapping[str, float]:
        """None: local laws track no voltage references."""
        return {}

    @staticmethod
    def _resolve(dgs: tuple[str, ...] | None, m: Measurement) -> tuple[str, ...]:
        if dgs is None:
            return tuple(m.dg_names)
        m.dg(dgs)  # raises KeyError naming an unmeasured DG
        return dgs


class NoControl(_LocalLaw):
    """DGs at unity power factor, OLTC fixed.

    Parameters
    ----------
    config : NoControlConfig, optional
        Or its fields as keywords (``dgs``, ``sampling_time_s``).
    name : str, default "no_control"
    """

    def __init__(self, config: NoControlConfig | None = None, *, name: str = "no_control",
                 **fields: Any) -> None:
        self.config: NoControlConfig = _config_from(NoControlConfig, config, fields)
        super().__init__(name, self.config.sampling_time_s)
        self._sp = Setpoints()

    def initialise(self, m0: Measurement) -> Setpoints:
        """Unity power factor on the DGs from t = 0.

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        self._sp = Setpoints(pf_ref=dict.fromkeys(self._resolve(self.config.dgs, m0), 1.0))
        self.counters = StepCounters()
        return self._sp

    def step(self, m: Measurement) -> ControlAction:
        """The same unity references; never a tap command.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.
        """
        return ControlAction(setpoints=self._sp)


class FixedPowerFactor(_LocalLaw):
    """A constant absorbing power factor on the selected DGs (``Q = -P tan(acos pf)``, Q <= 0).

    Parameters
    ----------
    config : FixedPowerFactorConfig, optional
        Or its fields as keywords (``pf``, ``dgs``, ``sampling_time_s``).
    name : str, optional
        Default ``"fixed_pf_<pf>"``.
    """

    def __init__(self, config: FixedPowerFactorConfig | None = None, *, name: str | None = None,
                 **fields: Any) -> None:
        self.config: FixedPowerFactorConfig = _config_from(FixedPowerFactorConfig, config, fields)
        super().__init__(name or f"fixed_pf_{self.config.pf:g}", self.config.sampling_time_s)
        self._sp = Setpoints()

    def initialise(self, m0: Measurement) -> Setpoints:
        """The fixed power factor from t = 0.

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        dgs = self._resolve(self.config.dgs, m0)
        self._sp = Setpoints(pf_ref=dict.fromkeys(dgs, self.config.pf))
        self.counters = StepCounters()
        return self._sp

    def step(self, m: Measurement) -> ControlAction:
        """The same references every step.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.
        """
        return ControlAction(setpoints=self._sp)


class CosPhiP(_LocalLaw):
    """cos φ(P): power-factor reference from the measured active power (see the module docstring).

    ``pf = curve(max(P, 0) / Pn)`` per DG, absorbing. A non-finite P measurement holds the
    previous reference (unity before the first valid one).

    Parameters
    ----------
    config : CosPhiPConfig, optional
        Or its fields as keywords (``p_rated_mw``, ``curve``, ``dgs``, ``sampling_time_s``).
    name : str, default "cosphi_p"
    """

    def __init__(self, config: CosPhiPConfig | None = None, *, name: str = "cosphi_p",
                 **fields: Any) -> None:
        self.config: CosPhiPConfig = _config_from(CosPhiPConfig, config, fields)
        super().__init__(name, self.config.sampling_time_s)
        self._pick = _Picker(self.config.dgs, "DG")
        self._pn = np.array([self.config.p_rated_mw[d] for d in self.config.dgs])
        self._pf = np.ones(len(self.config.dgs))

    @classmethod
    def for_net(cls, net: Any, *, dgs: Sequence[str] | None = None,
                curve: CosPhiCurve = COSPHI_P_STANDARD, name: str = "cosphi_p",
                sampling_time_s: float = DEFAULT_SAMPLING_TIME_S) -> CosPhiP:
        """The law with the rated powers of ``net``'s DGs (:func:`dg_rated_power_mw`).

        Parameters
        ----------
        net : pandapowerNet
            The network; its DGs are the rows of ``net.sgen`` (by ``name``).
        dgs : sequence of str, optional
            DGs that follow the law; None: every DG of ``net``.
        curve : CosPhiCurve, default :data:`COSPHI_P_STANDARD`
            cos phi(P) characteristic (P in p.u. of ``Pn``, absorbing pf).
        name : str, default ``"cosphi_p"``
            The controller's name.
        sampling_time_s : float, default 2.0
            Sampling time (s) of the law.
        """
        cfg = CosPhiPConfig(p_rated_mw=dg_rated_power_mw(net), curve=curve,
                            dgs=None if dgs is None else tuple(dgs),
                            sampling_time_s=sampling_time_s)
        return cls(cfg, name=name)

    def power_factor(self, dg: str, p_mw: float) -> float:
        """The characteristic's pf (absorbing) for ``dg`` at active power ``p_mw`` (MW).

        Parameters
        ----------
        dg : str
            DG name (a key of ``config.p_rated_mw``).
        p_mw : float
            Its active power (MW, generation > 0; a negative value counts as 0).
        """
        return self.config.curve(max(float(p_mw), 0.0) / self.config.p_rated_mw[dg])

    def _update(self, m: Measurement) -> dict[str, float]:
        p = m.p_mw[self._pick(m.dg_names)]
        ok = np.isfinite(p)
        ratio = np.maximum(np.where(ok, p, 0.0), 0.0) / self._pn
        pf = np.interp(ratio, self.config.curve.x, self.config.curve.y)
        self._pf = np.where(ok, pf, self._pf)
        return dict(zip(self.config.dgs, self._pf.tolist(), strict=True))

    def initialise(self, m0: Measurement) -> Setpoints:
        """The characteristic at the initial measured P.

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        self._pick = _Picker(self.config.dgs, "DG")
        self._pn = np.array([self.config.p_rated_mw[d] for d in self.config.dgs])
        self._pf = np.ones(len(self.config.dgs))
        self.counters = StepCounters()
        return Setpoints(pf_ref=self._update(m0))

    def step(self, m: Measurement) -> ControlAction:
        """pf references from the P measured now.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.
        """
        return ControlAction(setpoints=Setpoints(pf_ref=self._update(m)))


class QU(_LocalLaw):
    """Volt-var: ``q_ref = filter(curve(V_terminal)) × sn_mva`` (Mvar, + injected).

    Initialisation is bumpless: the filter starts from each DG's measured Q. A non-finite
    terminal-voltage measurement holds the reference (the filter is not updated).

    Parameters
    ----------
    config : QUConfig, optional
        Or its fields as keywords (``dg_buses``, ``rating_mva``, ``curve``, ``response_time_s``,
        ``response_fraction``, ``dgs``, ``sampling_time_s``).
    name : str, optional
        Default ``"qu_<curve name>"``.
    """

    def __init__(self, config: QUConfig | None = None, *, name: str | None = None,
                 **fields: Any) -> None:
        self.config: QUConfig = _config_from(QUConfig, config, fields)
        super().__init__(name or f"qu_{self.config.curve.name}", self.config.sampling_time_s)
        self._q_pu = np.zeros(len(self.config.dgs))
        self._rating = np.ones(len(self.config.dgs))

    @classmethod
    def for_net(cls, net: Any, *, curve: QUCurve = QU_IEEE1547_CAT_B,
                dgs: Sequence[str] | None = None, response_time_s: float = 5.0,
                response_fraction: float = 0.9, name: str | None = None,
                sampling_time_s: float = DEFAULT_SAMPLING_TIME_S) -> QU:
        """The law with the terminal buses and ratings of ``net``'s DGs (:func:`dg_terminals`).

        Parameters
        ----------
        net : pandapowerNet
            The network; its DGs are the rows of ``net.sgen`` (by ``name``).
        curve : QUCurve, default :data:`QU_IEEE1547_CAT_B`
            Q(V) characteristic (V in p.u., Q in p.u. of rating, + injected).
        dgs : sequence of str, optional
            DGs that follow the law; None: every DG of ``net``.
        response_time_s : float, default 5.0
            Open-loop response time (s, >= 0) to ``response_fraction`` of a step; 0 disables the
            filter.
        response_fraction : float, default 0.9
            In (0, 1); 0.9 is IEEE 1547-2018's definition.
        name : str, optional
            The controller's name (default: the class default).
        sampling_time_s : float, default 2.0
            Sampling time (s) of the law.
        """
        buses, ratings = dg_terminals(net)
        cfg = QUConfig(dg_buses=buses, rating_mva=ratings, curve=curve,
                       response_time_s=response_time_s, response_fraction=response_fraction,
                       dgs=None if dgs is None else tuple(dgs), sampling_time_s=sampling_time_s)
        return cls(cfg, name=name)

    def target_pu(self, v_pu: float) -> float:
        """The curve's (unfiltered) Q at terminal voltage ``v_pu``, p.u. of rating, + injected.

        Parameters
        ----------
        v_pu : float
            Terminal voltage magnitude (p.u.).
        """
        return self.config.curve(v_pu)

    def _refs(self) -> dict[str, float]:
        return dict(zip(self.config.dgs, (self._q_pu * self._rating).tolist(), strict=True))

    def initialise(self, m0: Measurement) -> Setpoints:
        """Start the filters from the measured Q; hold it as the first reference.

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        dgs = self.config.dgs
        self._pick_dg = _Picker(dgs, "DG")
        self._pick_bus = _Picker(tuple(self.config.dg_buses[d] for d in dgs), "bus")
        self._pick_bus(m0.bus_names)  # raises KeyError if a terminal is not measured
        self._rating = np.array([self.config.rating_mva[d] for d in dgs])
        q = m0.q_mvar[self._pick_dg(m0.dg_names)]
        self._q_pu = np.where(np.isfinite(q), q, 0.0) / self._rating
        self.counters = StepCounters()
        return Setpoints(q_ref_mvar=self._refs())

    def step(self, m: Measurement) -> ControlAction:
        """One filter step towards the curve at the measured terminal voltages.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.
        """
        a = self.config.filter_coefficient
        v = m.vm_pu[self._pick_bus(m.bus_names)]
        ok = np.isfinite(v)
        target = np.interp(np.where(ok, v, 1.0), self.config.curve.x, self.config.curve.y)
        self._q_pu = np.where(ok, a * self._q_pu + (1.0 - a) * target, self._q_pu)
        return ControlAction(setpoints=Setpoints(q_ref_mvar=self._refs()))


class VoltageRelay(_LocalLaw):
    """Conventional OLTC relay on the busbar voltage (set point, bandwidth, time delay).

    Sampled every ``sampling_time_s``: a direction is armed at the first sample ``t0`` outside the
    band (above: ``+1``, lower the voltage; below: ``-1``, raise it); it must be seen at every
    following sample, and a tap step is commanded at the first sample with ``t - t0 >= delay_s``.
    The timer then restarts at the command, so a persisting deviation gives one step every
    ``ceil(delay_s / T) T`` seconds. Any sample inside the band, on the other side, or with a
    non-finite measurement disarms it. At an end stop no command is issued (the direction stays
    armed).

    Parameters
    ----------
    config : VoltageRelayConfig, optional
        Or its fields as keywords.
    name : str, default "relay"

    Attributes
    ----------
    n_commands : int
        Tap commands issued since :meth:`initialise`.
    """

    def __init__(self, config: VoltageRelayConfig | None = None, *, name: str = "relay",
                 **fields: Any) -> None:
        self.config: VoltageRelayConfig = _config_from(VoltageRelayConfig, config, fields)
        super().__init__(name, self.config.sampling_time_s)
        self._pick = _Picker((self.config.bus,), "bus")
        self._reset()

    def _reset(self) -> None:
        self._direction = 0
        self._since_s: float | None = None
        self._last_t_s: float | None = None
        self.n_commands = 0

    @property
    def armed_direction(self) -> int:
        """Tap step the relay is timing (``+1``, ``-1`` or ``0``)."""
        return self._direction

    def condition(self, v_pu: float) -> int:
        """``+1`` above the band (lower the voltage), ``-1`` below it, ``0`` inside (or NaN).

        Parameters
        ----------
        v_pu : float
            Measured busbar voltage (p.u.); NaN gives 0.
        """
        if not math.isfinite(v_pu):
            return 0
        err = v_pu - self.config.vreg_pu
        if err > self.config.half_band_pu:
            return +1
        if err < -self.config.half_band_pu:
            return -1
        return 0

    def initialise(self, m0: Measurement) -> Setpoints:
        """Reset the timer; no command at t = 0.

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        self._pick = _Picker((self.config.bus,), "bus")
        self._pick(m0.bus_names)  # raises KeyError if the bus is not measured
        self._reset()
        self.counters = StepCounters()
        return Setpoints()

    def step(self, m: Measurement) -> ControlAction:
        """Sample the busbar voltage; return a tap command when the delay has run out.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.
        """
        wanted = self.command(m)
        if wanted == 0:
            return ControlAction(setpoints=Setpoints())
        if self.config.oltc is None:
            return ControlAction(setpoints=Setpoints(tap_step=wanted))
        return ControlAction(setpoints=Setpoints(tap_steps={self.config.oltc: wanted}))

    def command(self, m: Measurement) -> int:
        """:meth:`step`'s tap command alone (``+1``, ``-1`` or ``0``), for a caller that
        embeds the relay (the MPC's busbar rule) and needs no :class:`ControlAction`.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (busbar voltage in p.u., NaN: missing; tap position).
        """
        t = float(m.t_s)
        if self._last_t_s is not None and t <= self._last_t_s:
            raise ValueError(f"t_s must increase, got {t} after {self._last_t_s}")
        self._last_t_s = t
        wanted = self.condition(float(m.vm_pu[self._pick(m.bus_names)[0]]))
        if wanted == 0:
            self._direction, self._since_s = 0, None
            return 0
        if wanted != self._direction or self._since_s is None:
            self._direction, self._since_s = wanted, t
        cfg = self.config
        if t - self._since_s < cfg.delay_s - _TIME_TOL_S:
            return 0
        if not cfg.tap_min <= m.tap(cfg.oltc) + wanted <= cfg.tap_max:
            return 0
        self._since_s = t
        self.n_commands += 1
        self.counters.tap_commands += 1
        return wanted


# --------------------------------------------------------------------------------------------
# combination
# --------------------------------------------------------------------------------------------


def merge_setpoints(parts: Iterable[Setpoints]) -> Setpoints:
    """Merge setpoints in order: later entries win per DG, tap steps add up (per OLTC).

    A DG's reactive reference is either a power factor or a Q value: a later ``pf_ref`` for a DG
    removes an earlier ``q_ref_mvar`` for it and vice versa (inside one :class:`Setpoints` the Q
    reference wins, as in the plant).

    Parameters
    ----------
    parts : iterable of Setpoints
        The setpoints to merge, earliest first.
    """
    pf: dict[str, float] = {}
    q: dict[str, float] = {}
    p: dict[str, float] = {}
    tap = 0
    taps: dict[str, int] = {}
    for sp in parts:
        for d, v in sp.pf_ref.items():
            pf[d] = v
            q.pop(d, None)
        for d, v in sp.q_ref_mvar.items():
            q[d] = v
            pf.pop(d, None)
        p.update(sp.p_ref_mw)
        tap += int(sp.tap_step)
        for name, step in sp.tap_steps.items():
            taps[name] = taps.get(name, 0) + int(step)
    return Setpoints(pf_ref=pf, q_ref_mvar=q, p_ref_mw=p, tap_step=tap,
                     tap_steps={n: s for n, s in taps.items() if s})


class Combined:
    """Several controllers acting together (e.g. a DG law and :class:`VoltageRelay`).

    Every controller is stepped in order at each sample; setpoints are merged by
    :func:`merge_setpoints` (later controllers win per DG, tap steps add up). The MPC channels of
    the action (``eps1``, ``eps2``, ``qp_status``, ``qp_time_s``) come from the last controller
    reporting finite slacks.

    Parameters
    ----------
    *controllers : Controller
        At least one, all with the same ``sampling_time_s``.
    name : str, optional
        Default: the names joined with ``"+"``.
    """

    def __init__(self, *controllers: Controller, name: str | None = None) -> None:
        if not controllers:
            raise ValueError("Combined needs at least one controller")
        for c in controllers:
            if not isinstance(c, Controller):
                raise ValueError(f"{c!r} is not a Controller")
        ts = {float(c.sampling_time_s) for c in controllers}
        if max(ts) - min(ts) > 1e-12:
            raise ValueError(
                "all controllers must share one sampling time, got "
                + ", ".join(f"{c.name}: {c.sampling_time_s} s" for c in controllers)
            )
        self.controllers: tuple[Controller, ...] = tuple(controllers)
        self.name = name or "+".join(c.name for c in controllers)
        self.sampling_time_s = float(controllers[0].sampling_time_s)

    @property
    def counters(self) -> StepCounters:
        """Fallbacks and tap commands summed over the controllers."""
        out = StepCounters()
        for c in self.controllers:
            k = getattr(c, "counters", None)
            if k is not None:
                out.fallbacks += int(getattr(k, "fallbacks", 0))
                out.tap_commands += int(getattr(k, "tap_commands", 0))
        return out

    def initialise(self, m0: Measurement) -> Setpoints:
        """Initialise every controller; merge their first setpoints.

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        return merge_setpoints([c.initialise(m0) for c in self.controllers])

    def step(self, m: Measurement) -> ControlAction:
        """Step every controller; merge their setpoints.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.
        """
        acts = [c.step(m) for c in self.controllers]
        out = ControlAction(setpoints=merge_setpoints(a.setpoints for a in acts))
        for a in reversed(acts):
            if math.isfinite(a.eps1) or math.isfinite(a.eps2):
                out = ControlAction(setpoints=out.setpoints, eps1=a.eps1, eps2=a.eps2,
                                    qp_status=a.qp_status, qp_time_s=a.qp_time_s)
                break
        return out

    def voltage_references(self) -> Mapping[str, float]:
        """The controllers' voltage references merged (later ones win)."""
        out: dict[str, float] = {}
        for c in self.controllers:
            out.update(c.voltage_references())
        return out

