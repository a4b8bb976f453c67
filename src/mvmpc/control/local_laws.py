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
from dataclasses import dataclass
from itertools import pairwise
from numbers import Integral, Real
from types import MappingProxyType
from typing import Any

import numpy as np

from mvmpc.control.base import ControlAction, Controller, StepCounters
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

DEFAULT_SAMPLING_TIME_S = 2.0
"""Default controller period (s): the MPC's sampling time T of the paper."""

_TIME_TOL_S = 1e-9


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------


def _real(value: Any, name: str) -> float:
    if not isinstance(value, Real) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite real number, got {value!r}")
    return float(value)


def _positive(value: Any, name: str) -> float:
    v = _real(value, name)
    if v <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


def _int(value: Any, name: str) -> int:
    if not isinstance(value, Integral) or isinstance(value, bool):
        raise ValueError(f"{name} must be an int, got {value!r}")
    return int(value)


def _pf(value: Any, name: str) -> float:
    v = _real(value, name)
    if not 0.0 < v <= 1.0:
        raise ValueError(f"{name} must be a power factor in (0, 1] (absorbing), got {value!r}")
    return v


def _dgs(value: Any, name: str = "dgs") -> tuple[str, ...] | None:
    if value is None:
        return None
    if isinstance(value, str) or not isinstance(value, Iterable):
        raise ValueError(f"{name} must be a sequence of DG names or None, got {value!r}")
    out = tuple(value)
    if not out or not all(isinstance(d, str) and d for d in out):
        raise ValueError(f"{name} must be a non-empty sequence of DG names, got {value!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"{name} has duplicates: {out}")
    return out


def _mapping(value: Any, name: str, check: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping) or not value:
        raise ValueError(f"{name} must be a non-empty mapping of DG name to value, got {value!r}")
    out = {}
    for k, v in value.items():
        if not isinstance(k, str) or not k:
            raise ValueError(f"{name} keys must be DG names, got {k!r}")
        out[k] = check(v, f"{name}[{k!r}]")
    return MappingProxyType(out)


def _bus(value: Any, name: str) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{name} must be a bus name, got {value!r}")
    return value


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def _config_from(cls: type, config: Any, fields: dict[str, Any]) -> Any:
    if config is not None and fields:
        raise ValueError(f"give either a {cls.__name__} or its fields, not both")
    if config is None:
        return cls(**fields)
    if not isinstance(config, cls):
        raise ValueError(f"config must be a {cls.__name__}, got {type(config).__name__}")
    return config


# --------------------------------------------------------------------------------------------
# curves
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Curve:
    name: str
    x: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"curve name must be a non-empty str, got {self.name!r}")
        x = tuple(_real(v, f"{self.name}: x") for v in self.x)
        y = tuple(_real(v, f"{self.name}: y") for v in self.y)
        if len(x) < 2 or len(x) != len(y):
            raise ValueError(f"{self.name}: need >= 2 points with as many x as y values")
        if any(b <= a for a, b in pairwise(x)):
            raise ValueError(f"{self.name}: x must be strictly increasing, got {x}")
        _set(self, "x", x)
        _set(self, "y", y)

    def __call__(self, x: float) -> float:
        """Piecewise-linear interpolation, flat (end values) outside ``[x[0], x[-1]]``."""
        return float(np.interp(float(x), self.x, self.y))

    @property
    def points(self) -> tuple[tuple[float, float], ...]:
        """The curve's points ``(x, y)``."""
        return tuple(zip(self.x, self.y, strict=True))


@dataclass(frozen=True)
class QUCurve(_Curve):
    """A volt-var (Q(U)) characteristic.

    Attributes
    ----------
    name : str
    x : tuple of float
        Terminal voltages (p.u.), strictly increasing.
    y : tuple of float
        Reactive power at those voltages, p.u. of the DG rating (``sn_mva``), **+ injected**;
        non-increasing (more voltage never asks for more injection), within [-1, 1].
        Flat beyond the end points.
    """

    def __post_init__(self) -> None:
        super().__post_init__()
        if any(b > a for a, b in pairwise(self.y)):
            raise ValueError(f"{self.name}: Q must not increase with V, got {self.y}")
        if any(abs(v) > 1.0 for v in self.y):
            raise ValueError(f"{self.name}: Q must be within +-1 p.u. of the rating, got {self.y}")


@dataclass(frozen=True)
class CosPhiCurve(_Curve):
    """A cos φ(P) characteristic.

    Attributes
    ----------
    name : str
    x : tuple of float
        Active power over rated active power ``P/Pn`` (-), strictly increasing.
    y : tuple of float
        Absorbing power factor in (0, 1] at those points. Flat beyond the end points.
    """

    def __post_init__(self) -> None:
        super().__post_init__()
        for v in self.y:
            _pf(v, f"{self.name}: pf")


QU_IEEE1547_CAT_B = QUCurve("ieee1547_cat_b", (0.92, 0.98, 1.02, 1.08), (0.44, 0.0, 0.0, -0.44))
"""IEEE 1547-2018 category B default volt-var curve (V_ref = 1 p.u.; Q in p.u. of rating)."""

QU_EU_LINEAR = QUCurve("eu_linear", (0.93, 1.00, 1.07), (0.33, 0.0, -0.33))
"""European-style linear Q(U) without dead band (our choice, VDE-AR-N 4110 style; see module)."""

QU_CURVES: Mapping[str, QUCurve] = MappingProxyType(
    {QU_IEEE1547_CAT_B.name: QU_IEEE1547_CAT_B, QU_EU_LINEAR.name: QU_EU_LINEAR}
)
"""The Q(U) presets by name."""

COSPHI_P_STANDARD = CosPhiCurve("cosphi_p_standard", (0.5, 1.0), (1.0, 0.9))
"""cos φ(P): unity up to P/Pn = 0.5, linear to 0.9 absorbing at P/Pn = 1, flat beyond."""


# --------------------------------------------------------------------------------------------
# network helpers
# --------------------------------------------------------------------------------------------


def dg_terminals(net: Any) -> tuple[dict[str, str], dict[str, float]]:
    """Terminal bus and rating of every DG of a pandapower net.

    Parameters
    ----------
    net : pandapowerNet
        With ``net.sgen`` (``name``, ``bus``, ``sn_mva``) and ``net.bus.name``.

    Returns
    -------
    (dict, dict)
        DG name → terminal bus name, DG name → rated apparent power ``sn_mva`` (MVA).
    """
    buses = {str(r["name"]): str(net.bus.at[int(r["bus"]), "name"]) for _, r in net.sgen.iterrows()}
    ratings = {str(r["name"]): float(r["sn_mva"]) for _, r in net.sgen.iterrows()}
    return buses, ratings


def dg_rated_power_mw(net: Any) -> dict[str, float]:
    """Rated active power ``Pn`` (MW) of every DG of a pandapower net.

    ``net.sgen.p_nominal_mw`` (Table 2 "nominal" in the benchmark) when present, else
    ``sn_mva`` times the benchmark's rated power factor (``assumptions.toml [dgs]``).

    Parameters
    ----------
    net : pandapowerNet
        The network; its DGs are the rows of ``net.sgen`` (by ``name``).
    """
    if "p_nominal_mw" in net.sgen:
        return {str(r["name"]): float(r["p_nominal_mw"]) for _, r in net.sgen.iterrows()}
    from mvmpc.network.tables import assumptions

    pf = float(assumptions()["dgs"]["rated_power_factor"])
    return {str(r["name"]): float(r["sn_mva"]) * pf for _, r in net.sgen.iterrows()}


# --------------------------------------------------------------------------------------------
# configurations
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NoControlConfig:
    """:class:`NoControl` settings.

    Attributes
    ----------
    dgs : tuple of str or None
        DGs held at unity power factor; None: every DG of the first measurement.
    sampling_time_s : float, default 2.0
        Controller period (s), > 0.
    """

    dgs: tuple[str, ...] | None = None
    sampling_time_s: float = DEFAULT_SAMPLING_TIME_S

    def __post_init__(self) -> None:
        _set(self, "dgs", _dgs(self.dgs))
        _set(self, "sampling_time_s", _positive(self.sampling_time_s, "sampling_time_s"))


@dataclass(frozen=True)
class FixedPowerFactorConfig:
    """:class:`FixedPowerFactor` settings.

    Attributes
    ----------
    pf : float, default 0.95
        Absorbing power factor in (0, 1].
    dgs : tuple of str or None
        DGs that follow it; None: every DG of the first measurement.
    sampling_time_s : float, default 2.0
    """

    pf: float = 0.95
    dgs: tuple[str, ...] | None = None
    sampling_time_s: float = DEFAULT_SAMPLING_TIME_S

    def __post_init__(self) -> None:
        _set(self, "pf", _pf(self.pf, "pf"))
        _set(self, "dgs", _dgs(self.dgs))
        _set(self, "sampling_time_s", _positive(self.sampling_time_s, "sampling_time_s"))


@dataclass(frozen=True)
class CosPhiPConfig:
    """:class:`CosPhiP` settings.

    Attributes
    ----------
    p_rated_mw : mapping of DG name to MW
        Rated active power ``Pn`` of each DG (> 0); see :func:`dg_rated_power_mw`.
    curve : CosPhiCurve, default :data:`COSPHI_P_STANDARD`
    dgs : tuple of str or None
        DGs that follow the law; None: every DG of ``p_rated_mw``.
    sampling_time_s : float, default 2.0
    """

    p_rated_mw: Mapping[str, float]
    curve: CosPhiCurve = COSPHI_P_STANDARD
    dgs: tuple[str, ...] | None = None
    sampling_time_s: float = DEFAULT_SAMPLING_TIME_S

    def __post_init__(self) -> None:
        _set(self, "p_rated_mw", _mapping(self.p_rated_mw, "p_rated_mw", _positive))
        if not isinstance(self.curve, CosPhiCurve):
            raise ValueError(f"curve must be a CosPhiCurve, got {type(self.curve).__name__}")
        dgs = _dgs(self.dgs)
        if dgs is None:
            dgs = tuple(self.p_rated_mw)
        missing = [d for d in dgs if d not in self.p_rated_mw]
        if missing:
            raise ValueError(f"p_rated_mw has no rated power for {missing}")
        _set(self, "dgs", dgs)
        _set(self, "sampling_time_s", _positive(self.sampling_time_s, "sampling_time_s"))


@dataclass(frozen=True)
class QUConfig:
    """:class:`QU` settings.

    Attributes
    ----------
    dg_buses : mapping of DG name to bus name
        Terminal bus of each DG, whose measured voltage drives its curve (:func:`dg_terminals`).
    rating_mva : mapping of DG name to MVA
        Rated apparent power (``sn_mva``, > 0): the base of the curve's Q.
    curve : QUCurve, default :data:`QU_IEEE1547_CAT_B`
    response_time_s : float, default 5.0
        Open-loop response time (s, >= 0) of the reference: time to ``response_fraction`` of a
        step's final change. 0 disables the filter.
    response_fraction : float, default 0.9
        In (0, 1); 0.9 is IEEE 1547-2018's definition (``τ = T_resp / ln 10``).
    dgs : tuple of str or None
        DGs that follow the law; None: every DG of ``dg_buses``.
    sampling_time_s : float, default 2.0
    """

    dg_buses: Mapping[str, str]
    rating_mva: Mapping[str, float]
    curve: QUCurve = QU_IEEE1547_CAT_B
    response_time_s: float = 5.0
    response_fraction: float = 0.9
    dgs: tuple[str, ...] | None = None
    sampling_time_s: float = DEFAULT_SAMPLING_TIME_S

    def __post_init__(self) -> None:
        _set(self, "dg_buses", _mapping(self.dg_buses, "dg_buses", _bus))
        _set(self, "rating_mva", _mapping(self.rating_mva, "rating_mva", _positive))
        if not isinstance(self.curve, QUCurve):
            raise ValueError(f"curve must be a QUCurve, got {type(self.curve).__name__}")
        t = _real(self.response_time_s, "response_time_s")
        if t < 0:
            raise ValueError(f"response_time_s must be >= 0, got {self.response_time_s!r}")
        _set(self, "response_time_s", t)
        f = _real(self.response_fraction, "response_fraction")
        if not 0.0 < f < 1.0:
            raise ValueError(f"response_fraction must be in (0, 1), got {self.response_fraction!r}")
        _set(self, "response_fraction", f)
        dgs = _dgs(self.dgs)
        if dgs is None:
            dgs = tuple(self.dg_buses)
        for what, m in (("dg_buses", self.dg_buses), ("rating_mva", self.rating_mva)):
            missing = [d for d in dgs if d not in m]
            if missing:
                raise ValueError(f"{what} has no entry for {missing}")
        _set(self, "dgs", dgs)
        _set(self, "sampling_time_s", _positive(self.sampling_time_s, "sampling_time_s"))

    @property
    def time_constant_s(self) -> float:
        """τ (s) of the first-order response: ``-T_resp / ln(1 - response_fraction)``."""
        if self.response_time_s == 0.0:
            return 0.0
        return -self.response_time_s / math.log(1.0 - self.response_fraction)

    @property
    def filter_coefficient(self) -> float:
        """``a = exp(-T/τ)`` of the discretised lag (0 without filter)."""
        tau = self.time_constant_s
        return 0.0 if tau == 0.0 else math.exp(-self.sampling_time_s / tau)


@dataclass(frozen=True)
class VoltageRelayConfig:
    """:class:`VoltageRelay` settings (defaults and their reasons: module docstring).

    Attributes
    ----------
    bus : str, default "N02"
        Regulated bus (the MV busbar).
    vreg_pu : float, default 1.0
        Set point (p.u.), in (0.8, 1.2).
    band_pu : float, default 0.025
        Total bandwidth (p.u.), > 0: the relay acts when ``|V - vreg| > band_pu / 2``.
    delay_s : float, default 30.0
        Time (s, >= 0) the voltage must stay outside the band (same side, at every sample) before
        a tap command; the timer restarts after each command.
    tap_min, tap_max : int, default -6 / +6
        End stops; no command would pass them.
    sampling_time_s : float, default 2.0
    oltc : str or None, default None
        The transformer the relay taps on a net with several HV/MV substations (one relay per
        substation, each on its own busbar: it reads ``Measurement.tap_positions[oltc]`` and
        commands ``Setpoints.tap_steps[oltc]``); None: the net's only OLTC (``tap_pos``,
        ``tap_step``).
    """

    bus: str = "N02"
    vreg_pu: float = 1.0
    band_pu: float = 0.025
    delay_s: float = 30.0
    tap_min: int = -6
    tap_max: int = 6
    sampling_time_s: float = DEFAULT_SAMPLING_TIME_S
    oltc: str | None = None

    def __post_init__(self) -> None:
        _bus(self.bus, "bus")
        v = _real(self.vreg_pu, "vreg_pu")
        if not 0.8 < v < 1.2:
            raise ValueError(f"vreg_pu must be in (0.8, 1.2), got {self.vreg_pu!r}")
        _set(self, "vreg_pu", v)
        _set(self, "band_pu", _positive(self.band_pu, "band_pu"))
        d = _real(self.delay_s, "delay_s")
        if d < 0:
            raise ValueError(f"delay_s must be >= 0, got {self.delay_s!r}")
        _set(self, "delay_s", d)
        lo, hi = _int(self.tap_min, "tap_min"), _int(self.tap_max, "tap_max")
        if not lo < hi:
            raise ValueError(f"tap_min must be below tap_max, got {lo} and {hi}")
        _set(self, "tap_min", lo)
        _set(self, "tap_max", hi)
        _set(self, "sampling_time_s", _positive(self.sampling_time_s, "sampling_time_s"))
        if self.oltc is not None and (not isinstance(self.oltc, str) or not self.oltc):
            raise ValueError(f"oltc must be a transformer name or None, got {self.oltc!r}")

    @property
    def half_band_pu(self) -> float:
        """Half of the bandwidth (p.u.)."""
        return 0.5 * self.band_pu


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

