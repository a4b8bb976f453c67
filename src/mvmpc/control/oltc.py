"""Slack-driven OLTC logic of Farina et al., Section II.B.

The MPC's output slacks say which voltage bound cannot be met with the DGs alone:
``delta_eps = eps2 - eps1`` (p.u.).

* ``delta_eps > threshold`` (upper bound violated more): **lower** the MV busbar voltage;
* ``delta_eps < -threshold`` (lower bound violated more): **raise** it;
* otherwise (bounds met, or violated equally on both sides): do nothing.

Plant convention (:mod:`mvmpc.conventions`): the tap changer is on the HV winding, so a **higher**
tap position **lowers** the MV voltage.  The command returned by :meth:`SlackOLTCLogic.step` is a
relative tap step: ``+1`` = lower the voltage, ``-1`` = raise it, ``0`` = no change.  A command
that would pass an end stop (default ``-6 ... +6``, Table 3) is not issued.

Dwell time and sampling
-----------------------
The condition is sampled whenever :meth:`SlackOLTCLogic.step` is called (every MPC sample,
T = 2 s in the paper).  A direction is *armed* at the first sample ``t0`` at which it is seen; it
must then be seen at **every** following sample, and a switch is commanded at the first sample
``t`` with ``t - t0 >= dwell_time_s``.  Any sample with another (or no) condition disarms it
(the timer restarts from the next sample showing a condition).  After a switch at ``t_sw`` the
timer restarts at ``t_sw``: the next switch needs the condition at every sample after ``t_sw`` and
comes at the earliest at ``t_sw + dwell_time_s``.  With T = 2 s and Ts = 75 s (Experiment 2)
switching therefore happens 38 samples (76 s, ``ceil(Ts / T) * T``) after the condition is first
seen, and at most every 76 s while it persists.  While at an end stop the condition may stay armed
but no command is issued (and the timer is not restarted, as no switch happened).

Threshold
---------
The default threshold ``1e-4`` p.u. (2 V at 20 kV) matches the MPC's exact-penalty default
(``lam > 0``): then the slacks are *exactly* zero whenever the bounds can be met (DAQP returns
active simple bounds exactly), and otherwise at least the unavoidable violation.  The threshold
only filters solver noise (DAQP primal tolerance 1e-9) and is two orders of magnitude below one
tap step (1.5 % = 0.015 p.u.).  In the paper's pure-quadratic mode (``lam = 0``) the slacks leak
(about ``sum(multipliers) / (2 mu)``, easily 1e-3 ... 1e-2 p.u.) whenever a bound is active, so a
much larger threshold would be needed to avoid needless tap moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

__all__ = ["TAP_STEP_LOWER_VOLTAGE", "TAP_STEP_RAISE_VOLTAGE", "OLTCConfig", "SlackOLTCLogic"]

#: Relative tap step that lowers the MV busbar voltage (HV-side tap changer: higher position).
TAP_STEP_LOWER_VOLTAGE = +1
#: Relative tap step that raises the MV busbar voltage.
TAP_STEP_RAISE_VOLTAGE = -1

_TIME_TOL_S = 1e-9


def _is_int(value: Any) -> bool:
    return isinstance(value, Integral) and not isinstance(value, bool)


@dataclass(frozen=True)
class OLTCConfig:
    """Parameters of :class:`SlackOLTCLogic`.

    Attributes
    ----------
    dwell_time_s : float, default 75.0
        Ts (s): how long a condition must hold before the first switch and after every switch
        (Experiment 2 of the paper).  >= 0; 0 switches at every sample the condition holds.
    threshold_pu : float, default 1e-4
        Dead band on ``|eps2 - eps1|`` (p.u.), >= 0.  See the module docstring.
    tap_min, tap_max : int, default -6 / +6
        End stops of the tap position (Table 3: 12 taps, +6 ... -6); ``tap_min < tap_max``.
    """

    dwell_time_s: float = 75.0
    threshold_pu: float = 1e-4
    tap_min: int = -6
    tap_max: int = 6

    def __post_init__(self) -> None:
        for name in ("dwell_time_s", "threshold_pu"):
            value = getattr(self, name)
            if not isinstance(value, Real) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite real number, got {value!r}")
            if value < 0:
                raise ValueError(f"{name} must be >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("tap_min", "tap_max"):
            if not _is_int(getattr(self, name)):
                raise ValueError(f"{name} must be an int, got {getattr(self, name)!r}")
        if not self.tap_min < self.tap_max:
            raise ValueError(
                f"tap_min must be below tap_max, got {self.tap_min} and {self.tap_max}"
            )


class SlackOLTCLogic:
    """Dwell-timed tap commands from the MPC slacks (Section II.B).

    Parameters
    ----------
    config : OLTCConfig, optional
        Dwell time, threshold and end stops (defaults as documented there).

    Attributes
    ----------
    n_switches : int
        Commands issued since the last :meth:`reset`.
    last_switch_s : float or None
        Time of the last command (s).
    """

    def __init__(self, config: OLTCConfig | None = None) -> None:
        cfg = OLTCConfig() if config is None else config
        if not isinstance(cfg, OLTCConfig):
            raise ValueError(f"config must be an OLTCConfig, got {type(cfg).__name__}")
        self.config = cfg
        self.reset()

    def reset(self) -> None:
        """Forget the armed condition, the last switch and the last time."""
        self._direction = 0  # armed tap step (+1 / -1) or 0
        self._since_s: float | None = None  # when the armed condition was first seen / restarted
        self._last_t_s: float | None = None
        self.n_switches = 0
        self.last_switch_s: float | None = None

    @property
    def armed_direction(self) -> int:
        """Tap step the logic is currently timing (``+1``, ``-1`` or ``0``)."""
        return self._direction

    @property
    def armed_since_s(self) -> float | None:
        """Start of the running dwell timer (s), ``None`` if nothing is armed."""
        return self._since_s

    def condition(self, eps1: float, eps2: float) -> int:
        """The tap step the slacks ask for *now*, ignoring dwell time and end stops.

        Returns ``+1`` (lower the voltage) if ``eps2 - eps1 > threshold``, ``-1`` (raise it) if
        ``eps2 - eps1 < -threshold``, else ``0``.
        """
        delta = float(eps2) - float(eps1)
        if delta > self.config.threshold_pu:
            return TAP_STEP_LOWER_VOLTAGE
        if delta < -self.config.threshold_pu:
            return TAP_STEP_RAISE_VOLTAGE
        return 0

    def step(self, t_s: float, eps1: float, eps2: float, tap_pos: int) -> int:
        """Sample the condition at time ``t_s`` and return the tap step to apply now.

        Parameters
        ----------
        t_s : float
            Current time (s); strictly increasing between calls (until :meth:`reset`).
        eps1, eps2 : float
            Lower / upper output slacks of the MPC step at ``t_s`` (p.u., >= 0).
        tap_pos : int
            Current tap position, within ``[tap_min, tap_max]``.

        Returns
        -------
        int
            ``+1`` (higher tap, lowers the MV voltage), ``-1`` (raises it) or ``0``.

        Raises
        ------
        ValueError
            On non-finite inputs, non-increasing time, or a tap position outside the end stops.
        """
        t = float(t_s)
        if not (math.isfinite(t) and math.isfinite(float(eps1)) and math.isfinite(float(eps2))):
            raise ValueError(f"t_s, eps1 and eps2 must be finite, got {t_s}, {eps1}, {eps2}")
        if self._last_t_s is not None and t <= self._last_t_s:
            raise ValueError(f"t_s must increase, got {t} after {self._last_t_s}")
        if not _is_int(tap_pos):
            raise ValueError(f"tap_pos must be an int, got {tap_pos!r}")
        cfg = self.config
        if not cfg.tap_min <= tap_pos <= cfg.tap_max:
            raise ValueError(f"tap_pos {tap_pos} outside [{cfg.tap_min}, {cfg.tap_max}]")
        self._last_t_s = t

        wanted = self.condition(eps1, eps2)
        if wanted == 0:
            self._direction, self._since_s = 0, None
            return 0
        if wanted != self._direction or self._since_s is None:
            self._direction, self._since_s = wanted, t  # (re)arm
        if t - self._since_s < cfg.dwell_time_s - _TIME_TOL_S:
            return 0
        if not cfg.tap_min <= tap_pos + wanted <= cfg.tap_max:
            return 0  # end stop: stay armed, no command
        self._since_s = t  # the dwell timer restarts after a switch
        self.n_switches += 1
        self.last_switch_s = t
        return wanted
