"""Configurations of the local voltage-control laws and the OLTC relay, validated at load.

The characteristics (:class:`QUCurve`, :class:`CosPhiCurve` and the grid-code defaults), each law's
frozen configuration dataclass, and the net helpers they take their defaults from (the DGs'
terminals and rated powers). The laws themselves, and the conventions of every field (Mvar
positive injected, power factors absorbing, a tap step +1 lowering the MV busbar), are in
:mod:`mvmpc.control.local_laws`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from itertools import pairwise
from numbers import Integral, Real
from types import MappingProxyType
from typing import Any

import numpy as np

__all__ = [
    "COSPHI_P_STANDARD",
    "DEFAULT_SAMPLING_TIME_S",
    "QU_CURVES",
    "QU_EU_LINEAR",
    "QU_IEEE1547_CAT_B",
    "CosPhiCurve",
    "CosPhiPConfig",
    "FixedPowerFactorConfig",
    "NoControlConfig",
    "QUConfig",
    "QUCurve",
    "VoltageRelayConfig",
    "dg_rated_power_mw",
    "dg_terminals",
]

DEFAULT_SAMPLING_TIME_S = 2.0
"""Default controller period (s): the MPC's sampling time T of the paper."""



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
