"""What every controller of the closed loop looks like: measurements in, setpoints out.

The closed-loop runner (:mod:`mvmpc.scenarios.closed_loop`) drives any object with this shape: the
paper's MPC layer (:class:`mvmpc.control.mpc_controller.MPCController`) as well as the local laws
and relays engineers compare it with. A controller never sees the plant, only
:class:`mvmpc.signals.Measurement` objects, every ``sampling_time_s``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from mvmpc.signals import Measurement, Setpoints


@dataclass(frozen=True)
class ControlAction:
    """One controller step's output.

    Attributes
    ----------
    setpoints : Setpoints
        References to send now (held until the next step).
    eps1, eps2 : float
        The MPC's lower / upper slacks (p.u.); NaN for controllers without them.
    qp_status : float
        0 when the step's optimisation was used, 1 for a fallback; NaN without optimisation.
    qp_time_s : float
        Solver time of the step (s); NaN without optimisation.
    """

    setpoints: Setpoints
    eps1: float = math.nan
    eps2: float = math.nan
    qp_status: float = math.nan
    qp_time_s: float = math.nan


@runtime_checkable
class Controller(Protocol):
    """A closed-loop controller (pandapower-style lifecycle: initialise, then step)."""

    #: Short name used in tables and file names.
    name: str
    #: Period (s) at which :meth:`step` is called.
    sampling_time_s: float

    def initialise(self, m0: Measurement) -> Setpoints:
        """Reset from the first measurement; return the references to apply at t = 0."""
        ...

    def step(self, m: Measurement) -> ControlAction:
        """One control step at time ``m.t_s``."""
        ...

    def voltage_references(self) -> Mapping[str, float]:
        """Voltage references (p.u.) per controlled node, for plots (empty if none)."""
        ...


@dataclass
class StepCounters:
    """Bookkeeping a controller may expose (fallbacks, tap commands)."""

    fallbacks: int = 0
    tap_commands: int = 0
    extra: dict[str, float] = field(default_factory=dict)
