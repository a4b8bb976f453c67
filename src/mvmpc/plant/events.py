"""Timed disturbances and commands that the plant executes at exact times.

Controllers do not use these: they send :class:`mvmpc.signals.Setpoints`. Events are what an
experiment does to the network (load changes, DG output steps, trips) and what an operator could
command directly (reference changes, taps).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Event:
    """Base class: something that happens at ``t_s`` (s)."""

    t_s: float


@dataclass(frozen=True)
class LoadScale(Event):
    """Set a load's P and Q to ``factor`` times its nominal (initial) value; 1.5 = +50 %."""

    load: str
    factor: float


@dataclass(frozen=True)
class LoadSet(Event):
    """Set a load's P (MW) and Q (Mvar) at its initial voltage."""

    load: str
    p_mw: float
    q_mvar: float


@dataclass(frozen=True)
class LoadDisconnect(Event):
    """Disconnect a load."""

    load: str


@dataclass(frozen=True)
class LoadReconnect(Event):
    """Reconnect a load at its last set value."""

    load: str


@dataclass(frozen=True)
class DGPowerStep(Event):
    """Step a DG's active-power reference to ``p_mw`` (MW)."""

    dg: str
    p_mw: float


@dataclass(frozen=True)
class DGReference(Event):
    """Change a DG's reactive reference: a power factor (absorbing) or a Q (Mvar, + injected)."""

    dg: str
    pf: float | None = None
    q_mvar: float | None = None


@dataclass(frozen=True)
class TapCommand(Event):
    """Command the OLTC by ``step`` positions (+1 lowers the MV busbar voltage); ``oltc`` names
    the transformer on a net with several (None: the first)."""

    step: int
    oltc: str | None = None


@dataclass(frozen=True)
class DGTrip(Event):
    """Disconnect a DG (its states freeze; it injects nothing)."""

    dg: str


@dataclass(frozen=True)
class DGReconnect(Event):
    """Reconnect a tripped DG at its pre-trip state (an idealised resynchronisation)."""

    dg: str


@dataclass(frozen=True)
class TapStuck(Event):
    """The OLTC mechanism jams: from ``t_s`` on every tap command is refused (and counted in
    ``Plant.stats.taps_stuck``) until a :class:`TapFreed`; a tap operation already under way
    is not completed. ``oltc`` names the transformer (None: the first)."""

    oltc: str | None = None


@dataclass(frozen=True)
class TapFreed(Event):
    """The OLTC mechanism works again after a :class:`TapStuck` (``oltc``: as there)."""

    oltc: str | None = None
