"""Device data of the plant: machine, AVR, prime-mover, inverter and load models.

The typical machine data ship in ``plant/data/machines.toml`` with their source; every value is per
unit on the DG's own rating (``sn_mva`` of its pandapower sgen) or in seconds.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from functools import cache
from importlib import resources
from typing import Literal

DGModel = Literal["sync5", "sync2", "inverter"]


@cache
def _machine_file() -> dict:
    with resources.files("mvmpc.plant").joinpath("data", "machines.toml").open("rb") as fh:
        return tomllib.load(fh)


def _positive(obj: object, names: tuple[str, ...]) -> None:
    for n in names:
        v = getattr(obj, n)
        if not v > 0:
            raise ValueError(f"{type(obj).__name__}.{n} must be > 0, got {v}")


@dataclass(frozen=True)
class Sync5Params:
    """5th-order synchronous machine (p.u. on rating, s). See ``machines.toml`` for the source."""

    ra: float
    xd: float
    xq: float
    xd_t: float
    xd_st: float
    td0_t: float
    td0_st: float
    tq0_st: float
    h_s: float
    d_pu: float

    def __post_init__(self) -> None:
        _positive(self, ("xd", "xq", "xd_t", "xd_st", "td0_t", "td0_st", "tq0_st", "h_s"))
        if self.ra < 0 or self.d_pu < 0:
            raise ValueError("Sync5Params: ra and d_pu must be >= 0")
        if not (self.xd > self.xd_t > self.xd_st and self.xq > self.xd_st):
            raise ValueError("Sync5Params: need xd > xd_t > xd_st and xq > xd_st")


@dataclass(frozen=True)
class Sync2Params:
    """Classical machine: constant EMF behind X'd (p.u. on rating, s)."""

    xd_t: float
    h_s: float
    d_pu: float
    ra: float = 0.0

    def __post_init__(self) -> None:
        _positive(self, ("xd_t", "h_s"))


@dataclass(frozen=True)
class InverterParams:
    """Converter DG: first-order P and Q tracking (s), current limit (p.u. of rating)."""

    tp_s: float
    tq_s: float
    i_max_pu: float

    def __post_init__(self) -> None:
        _positive(self, ("tp_s", "tq_s", "i_max_pu"))


@dataclass(frozen=True)
class AVRParams:
    """Reactive-power PI regulator: closed-loop time constant (s), field-voltage limits (p.u.)
    and the under-excitation limit ``q_min_pu`` (p.u. of the rating, < 0) that holds the
    reactive-power reference when the plant limits DGs to their capability."""

    tau_cl_s: float
    efd_min_pu: float
    efd_max_pu: float
    q_min_pu: float = -0.7

    def __post_init__(self) -> None:
        _positive(self, ("tau_cl_s",))
        if not self.efd_min_pu < self.efd_max_pu:
            raise ValueError("AVRParams: efd_min_pu must be below efd_max_pu")
        if not -1.0 <= self.q_min_pu < 0.0:
            raise ValueError("AVRParams: q_min_pu must be in [-1, 0)")


@dataclass(frozen=True)
class MachineData:
    """All DG dynamic data, defaults from ``machines.toml``."""

    sync5: Sync5Params
    sync2: Sync2Params
    inverter: InverterParams
    avr: AVRParams
    prime_mover_t_s: float

    @classmethod
    def default(cls) -> MachineData:
        """The shipped typical data."""
        raw = _machine_file()
        return cls(
            sync5=Sync5Params(**raw["sync5"]),
            sync2=Sync2Params(**raw["sync2"]),
            inverter=InverterParams(**raw["inverter"]),
            avr=AVRParams(**raw["avr"]),
            prime_mover_t_s=float(raw["prime_mover"]["t_s"]),
        )


@dataclass(frozen=True)
class LoadModel:
    """Voltage dependence of the loads in the dynamic plant, relative to the initial voltage V0.

    ``P = P0 (z_p (V/V0)^2 + i_p (V/V0) + (1 - z_p - i_p) (V/V0)^n_p)``, the same for Q; ``P0``,
    ``Q0`` are the consumption in the initial power flow. ZIP is ``n_p = n_q = 0``; a pure
    exponential model is ``z = i = 0`` with exponents ``n``. The default is the classical choice of
    stability programs: P constant current, Q constant impedance.
    """

    z_p: float = 0.0
    i_p: float = 1.0
    z_q: float = 1.0
    i_q: float = 0.0
    n_p: float = 0.0
    n_q: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or v != v:
                raise ValueError(f"LoadModel.{f.name} must be a number, got {v!r}")
        for a, b in (("z_p", "i_p"), ("z_q", "i_q")):
            x, y = getattr(self, a), getattr(self, b)
            if x < 0 or y < 0 or x + y > 1 + 1e-12:
                raise ValueError(f"LoadModel: need {a}, {b} >= 0 and {a} + {b} <= 1")

    @classmethod
    def exponential(cls, n_p: float, n_q: float) -> LoadModel:
        """``P = P0 (V/V0)^n_p``, ``Q = Q0 (V/V0)^n_q``."""
        return cls(z_p=0.0, i_p=0.0, z_q=0.0, i_q=0.0, n_p=n_p, n_q=n_q)

    @classmethod
    def constant_impedance(cls) -> LoadModel:
        """All loads constant impedance (the case ANDES uses in time domain)."""
        return cls(z_p=1.0, i_p=0.0, z_q=1.0, i_q=0.0)


@dataclass(frozen=True)
class PlantConfig:
    """Numerical and modelling options of :class:`mvmpc.plant.Plant`.

    Attributes
    ----------
    step_s : float
        Integration step (s) of the implicit trapezoidal rule.
    dg_models : mapping of DG name to model
        ``"sync5"`` (default for every DG, as in the paper), ``"sync2"`` or ``"inverter"``.
    machine_data : MachineData
        Dynamic data (defaults from ``machines.toml``).
    load_model : LoadModel
        Voltage dependence of all loads.
    tap_operating_time_s : float
        Delay between a tap command and the tap change (s).
    network_tol_pu, newton_tol : float
        Convergence thresholds of the network fixed point (p.u.) and of the Newton iteration.
    max_newton : int
        Newton iterations per step before the iteration matrix is refreshed.
    reactive_capability : bool
        Each synchronous DG's regulator limits its reactive-power reference to the capability
        circle of its rating at its active-power output, ``|Q| <= sqrt(S_rated^2 - P_m^2)`` with
        ``P_m`` its prime mover's power (the stator-current limit of a real unit), and its
        absorption to the under-excitation limit ``machine_data.avr.q_min_pu`` (converters are
        limited by their current limit already): whatever a controller asks for, no DG runs
        beyond its rating. Default False, the machine the paper's reproduction runs on (the
        paper gives no ratings or limiters; only the field limits bound the machine); the
        comparison of strategies runs every strategy with True (:mod:`mvmpc.studies.compare`),
        so no strategy wins by driving a DG beyond its rating.
    rest_tol : float
        The plant is at rest when no state derivative exceeds this (p.u./s and rad/s, the
        states' own units); an integration interval that starts at rest, with nothing changing
        inside it (events, tap operations and new references split the intervals, and each
        change is evaluated before the test), is not integrated: the states stay where they
        are. What is left out is the rest of a decaying motion, at most ``rest_tol`` times the
        slowest time constant (a few seconds here): at most 1.4e-9 p.u. in the reproduction's
        voltages (docs/modelling.md), against 1e-5 p.u. of the trapezoidal rule's own error at
        ``step_s``. 0 integrates every interval.
    """

    step_s: float = 0.02
    dg_models: dict[str, DGModel] = field(default_factory=dict)
    machine_data: MachineData = field(default_factory=MachineData.default)
    load_model: LoadModel = field(default_factory=LoadModel)
    tap_operating_time_s: float = 5.0
    network_tol_pu: float = 1e-11
    newton_tol: float = 1e-9
    max_newton: int = 8
    reactive_capability: bool = False
    rest_tol: float = 1e-9

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rest_tol) and self.rest_tol >= 0):
            raise ValueError(f"PlantConfig.rest_tol must be a number >= 0, got {self.rest_tol}")
        if not 0 < self.step_s <= 0.5:
            raise ValueError(f"PlantConfig.step_s must be in (0, 0.5] s, got {self.step_s}")
        if self.tap_operating_time_s < 0:
            raise ValueError("PlantConfig.tap_operating_time_s must be >= 0")
        for name, m in self.dg_models.items():
            if m not in ("sync5", "sync2", "inverter"):
                raise ValueError(
                    f"PlantConfig.dg_models[{name!r}] = {m!r}; allowed: sync5, sync2, inverter"
                )
        if self.max_newton < 2:
            raise ValueError("PlantConfig.max_newton must be >= 2")
