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

Per-node slacks
---------------
With the MPC's ``slack_mode="per_node"`` (one slack pair per controlled node, the paper's future
work) :class:`PerNodeSlackOLTCLogic` decides from the vectors ``eps1_nodes`` / ``eps2_nodes``
instead of ``eps2 - eps1``:

* some node's upper slack ``> threshold`` and no node's lower slack ``> threshold``: **lower**
  the busbar voltage (``+1``);
* some node's lower slack ``> threshold`` and no node's upper slack ``> threshold``: **raise** it
  (``-1``);
* both kinds present (one node too high, another too low): **nothing** -- a tap moves every
  voltage of the feeders the same way, so it would trade one violation for a worse other; the
  sample counts as a *conflict* (:attr:`PerNodeSlackOLTCLogic.n_conflicts`,
  :attr:`PerNodeSlackOLTCLogic.conflict`, :attr:`PerNodeSlackOLTCLogic.conflict_nodes`);
* none: nothing.

The paper's ``delta_eps`` rule would instead tap whenever ``max eps2 > max eps1`` and push the
lower-violated node further out.  Optionally (``tap_voltage_step_pu`` and per-node margins passed
to :meth:`PerNodeSlackOLTCLogic.step`) a tap is also withheld if it would push a node that is
inside the band now across the opposite bound (margin to that bound below one tap's voltage
change); that sample is reported as a conflict too.  Dwell time, threshold and end stops are
exactly those of :class:`SlackOLTCLogic` (same :class:`OLTCConfig`, same timer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mvmpc.control.finite import all_finite

__all__ = [
    "TAP_STEP_LOWER_VOLTAGE",
    "TAP_STEP_RAISE_VOLTAGE",
    "OLTCConfig",
    "PerNodeSlackOLTCLogic",
    "SlackOLTCLogic",
    "substation_slacks",
]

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
    oltc : str or None, default None
        On a net with several HV/MV substations, the transformer this logic taps (the MPC then
        commands ``Setpoints.tap_steps[oltc]`` and reads ``Measurement.tap_positions[oltc]``);
        None: the net's only OLTC.
    nodes : tuple of str or None, default None
        The controlled nodes that OLTC's substation supplies: the logic reads their slacks only
        (:func:`substation_slacks`); None: every node (one substation).
    """

    dwell_time_s: float = 75.0
    threshold_pu: float = 1e-4
    tap_min: int = -6
    tap_max: int = 6
    oltc: str | None = None
    nodes: tuple[str, ...] | None = None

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
        if self.oltc is not None and (not isinstance(self.oltc, str) or not self.oltc):
            raise ValueError(f"oltc must be a transformer name or None, got {self.oltc!r}")
        if self.nodes is not None:
            object.__setattr__(self, "nodes", tuple(str(n) for n in self.nodes))
            if not self.nodes:
                raise ValueError("nodes must name at least one controlled node, or be None")


def substation_slacks(y_pred: ArrayLike, y_lo: ArrayLike, y_hi: ArrayLike,
                      rows: ArrayLike, eps1: float, eps2: float) -> tuple[float, float]:
    """The paper's slack pair read on one substation's nodes.

    The MPC's scalar slacks are the largest predicted violation of the band over every node
    and step (``y >= y_lo - eps1``, ``y <= y_hi + eps2``, the slacks as small as the QP can make
    them). On a net with several substations a tap moves only the feeders behind its own
    transformer, so each substation's logic reads the part of the violation on its own nodes:
    ``eps1_k = max(0, max over its nodes and the horizon of y_lo - y)``, likewise ``eps2_k``,
    each at most the MPC's own slack. The largest over the substations is the MPC's pair.

    Parameters
    ----------
    y_pred : array_like, shape (N, ny)
        Predicted outputs (deviations from their references, p.u.).
    y_lo, y_hi : array_like, shape (ny,)
        The band in the same deviations (p.u.).
    rows : array_like of int
        The substation's nodes among the outputs.
    eps1, eps2 : float
        The MPC's lower / upper slack (p.u.).
    """
    y = np.asarray(y_pred, dtype=float)[:, rows]
    lo = np.asarray(y_lo, dtype=float)[rows]
    hi = np.asarray(y_hi, dtype=float)[rows]
    e1 = max(0.0, float(np.max(lo[None, :] - y))) if y.size else 0.0
    e2 = max(0.0, float(np.max(y - hi[None, :]))) if y.size else 0.0
    return min(e1, float(eps1)), min(e2, float(eps2))


class _DwellTimedLogic:
    """The dwell timer and end stops shared by the slack-driven logics (module docstring)."""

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

    def _check_time_and_tap(self, t: float, tap_pos: int) -> None:
        if self._last_t_s is not None and t <= self._last_t_s:
            raise ValueError(f"t_s must increase, got {t} after {self._last_t_s}")
        if not _is_int(tap_pos):
            raise ValueError(f"tap_pos must be an int, got {tap_pos!r}")
        cfg = self.config
        if not cfg.tap_min <= tap_pos <= cfg.tap_max:
            raise ValueError(f"tap_pos {tap_pos} outside [{cfg.tap_min}, {cfg.tap_max}]")

    def _timed(self, t: float, wanted: int, tap_pos: int) -> int:
        """Advance the dwell timer with the condition ``wanted`` seen at ``t``; the command."""
        cfg = self.config
        self._last_t_s = t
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


class SlackOLTCLogic(_DwellTimedLogic):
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

    def condition(self, eps1: float, eps2: float) -> int:
        """The tap step the slacks ask for *now*, ignoring dwell time and end stops.

        Returns ``+1`` (lower the voltage) if ``eps2 - eps1 > threshold``, ``-1`` (raise it) if
        ``eps2 - eps1 < -threshold``, else ``0``.

        Parameters
        ----------
        eps1 : float
            The MPC's lower-band slack (p.u., >= 0: how far below ``v_min`` it plans).
        eps2 : float
            The upper-band slack (p.u., >= 0: how far above ``v_max``).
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
        self._check_time_and_tap(t, tap_pos)
        return self._timed(t, self.condition(eps1, eps2), tap_pos)


def _node_vector(value: ArrayLike, name: str, n: int | None) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1 or arr.size == 0 or (n is not None and arr.size != n):
        want = "a non-empty 1-D array" if n is None else f"shape ({n},)"
        raise ValueError(f"{name} must have {want}, got shape {arr.shape}")
    if not all_finite(arr):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


class PerNodeSlackOLTCLogic(_DwellTimedLogic):
    """Dwell-timed tap commands from per-node slacks (``slack_mode="per_node"`` MPC).

    Rules in the module docstring ("Per-node slacks"); dwell time, threshold and end stops as
    :class:`SlackOLTCLogic`.

    Parameters
    ----------
    config : OLTCConfig, optional
        Dwell time, threshold and end stops.
    tap_voltage_step_pu : float, optional
        Voltage change of one tap at the controlled nodes (p.u., > 0; 0.015 for Table 3's
        1.5 % steps).  Used only when :meth:`step` is given the per-node margins: a tap is then
        withheld if a node without a violation is closer than this to the opposite bound.
        ``None`` (default): the slack rule alone.

    Attributes
    ----------
    n_switches : int
        Commands issued since the last :meth:`reset`.
    last_switch_s : float or None
        Time of the last command (s).
    n_conflicts : int
        Samples since the last :meth:`reset` at which a tap was wanted but withheld because
        nodes need opposite directions (or, with margins, the tap would push a node out).
    conflict : bool
        Whether the last sample was such a conflict.
    conflict_nodes : tuple of int
        At the last conflict sample: the indices of the nodes that block the tap (the other
        direction's violated nodes, or those without margin); empty otherwise.
    """

    def __init__(
        self, config: OLTCConfig | None = None, *, tap_voltage_step_pu: float | None = None
    ) -> None:
        if tap_voltage_step_pu is not None and (
            not isinstance(tap_voltage_step_pu, Real)
            or isinstance(tap_voltage_step_pu, bool)
            or not math.isfinite(tap_voltage_step_pu)
            or tap_voltage_step_pu <= 0
        ):
            raise ValueError(
                f"tap_voltage_step_pu must be a finite number > 0 or None, got "
                f"{tap_voltage_step_pu!r}"
            )
        self.tap_voltage_step_pu = (
            None if tap_voltage_step_pu is None else float(tap_voltage_step_pu)
        )
        super().__init__(config)

    def reset(self) -> None:
        """Forget the armed condition, the last switch, the last time and the conflicts."""
        super().reset()
        self.n_conflicts = 0
        self.conflict = False
        self.conflict_nodes: tuple[int, ...] = ()

    def condition(
        self,
        eps1_nodes: ArrayLike,
        eps2_nodes: ArrayLike,
        margin_lo_pu: ArrayLike | None = None,
        margin_hi_pu: ArrayLike | None = None,
    ) -> tuple[int, tuple[int, ...]]:
        """The tap step the slacks ask for *now* and the nodes blocking it, if any.

        Parameters
        ----------
        eps1_nodes, eps2_nodes : array_like, shape (ny,)
            Lower / upper slacks per node (p.u., >= 0).
        margin_lo_pu, margin_hi_pu : array_like, shape (ny,), optional
            Per node, the predicted distance to the lower / upper bound (p.u., e.g. the minimum
            over the horizon of ``y_pred - Y_min`` / ``Y_max - y_pred``).  Used only with
            ``tap_voltage_step_pu``; give both or neither.

        Returns
        -------
        (int, tuple of int)
            ``(+1, ())`` lower the voltage, ``(-1, ())`` raise it, ``(0, ())`` nothing wanted,
            ``(0, nodes)`` a tap is wanted but ``nodes`` block it (a conflict).
        """
        e1 = _node_vector(eps1_nodes, "eps1_nodes", None)
        e2 = _node_vector(eps2_nodes, "eps2_nodes", e1.size)
        if (margin_lo_pu is None) != (margin_hi_pu is None):
            raise ValueError("give both margin_lo_pu and margin_hi_pu, or neither")
        thr = self.config.threshold_pu
        hi, lo = e2 > thr, e1 > thr
        if hi.any() and lo.any():
            # every node on the other side blocks either direction
            return 0, tuple(int(i) for i in np.flatnonzero(hi | lo))
        if not (hi.any() or lo.any()):
            return 0, ()
        wanted = TAP_STEP_LOWER_VOLTAGE if hi.any() else TAP_STEP_RAISE_VOLTAGE
        if self.tap_voltage_step_pu is not None and margin_lo_pu is not None:
            m_lo = _node_vector(margin_lo_pu, "margin_lo_pu", e1.size)
            m_hi = _node_vector(margin_hi_pu, "margin_hi_pu", e1.size)
            # lowering the voltage moves every node towards its lower bound, raising towards the
            # upper one; the nodes that ask for the tap are exempt (they are outside already)
            margin = m_lo if wanted == TAP_STEP_LOWER_VOLTAGE else m_hi
            asking = hi if wanted == TAP_STEP_LOWER_VOLTAGE else lo
            blocked = (~asking) & (margin < self.tap_voltage_step_pu)
            if blocked.any():
                return 0, tuple(int(i) for i in np.flatnonzero(blocked))
        return wanted, ()

    def step(
        self,
        t_s: float,
        eps1_nodes: ArrayLike,
        eps2_nodes: ArrayLike,
        tap_pos: int,
        *,
        margin_lo_pu: ArrayLike | None = None,
        margin_hi_pu: ArrayLike | None = None,
    ) -> int:
        """Sample the per-node condition at ``t_s`` and return the tap step to apply now.

        Parameters
        ----------
        t_s : float
            Current time (s); strictly increasing between calls (until :meth:`reset`).
        eps1_nodes, eps2_nodes : array_like, shape (ny,)
            The MPC step's per-node slacks (``MPCStepResult.eps1_nodes`` / ``eps2_nodes``).
        tap_pos : int
            Current tap position, within ``[tap_min, tap_max]``.
        margin_lo_pu, margin_hi_pu : array_like, shape (ny,), optional
            See :meth:`condition`.

        Returns
        -------
        int
            ``+1`` (higher tap, lowers the MV voltage), ``-1`` (raises it) or ``0``.  A conflict
            counts as "no condition" for the dwell timer (it disarms it).

        Raises
        ------
        ValueError
            On non-finite inputs or wrong shapes, non-increasing time, or a tap position outside
            the end stops.
        """
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite, got {t_s}")
        wanted, blocking = self.condition(eps1_nodes, eps2_nodes, margin_lo_pu, margin_hi_pu)
        self._check_time_and_tap(t, tap_pos)
        self.conflict = bool(blocking)
        self.conflict_nodes = blocking
        self.n_conflicts += self.conflict
        return self._timed(t, wanted, tap_pos)
