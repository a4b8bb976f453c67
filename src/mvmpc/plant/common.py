"""What both plants (RMS and quasi-static) share: errors, input checks and event handling.

:class:`EventHandling` queues, validates and executes the timed :mod:`mvmpc.plant.events` and the
OLTC commands the same way for every plant; a plant supplies the state it acts on and two hooks,
``_loads_changed()`` and ``_set_online(i, online)``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from mvmpc.plant.events import (
    DGPowerStep,
    DGReconnect,
    DGReference,
    DGTrip,
    Event,
    LoadDisconnect,
    LoadReconnect,
    LoadScale,
    LoadSet,
    TapCommand,
    TapFreed,
    TapStuck,
)
from mvmpc.signals import Setpoints


class SimulationError(RuntimeError):
    """The simulation diverged or collapsed; the message names the time and the bus or machine."""

    def __init__(self, message: str, t_s: float, where: str) -> None:
        super().__init__(message)
        self.t_s = t_s
        self.where = where


def kpf(pf: float) -> float:
    """``tan(acos(pf))``: absorbed Mvar per MW at the absorbing power factor ``pf``."""
    return math.tan(math.acos(pf))


def check_pf(pf: float, name: str) -> None:
    """ValueError unless ``pf`` is a number in (0, 1]."""
    if not (isinstance(pf, int | float) and math.isfinite(pf) and 0.0 < pf <= 1.0):
        raise ValueError(f"power factor of {name} must be in (0, 1] (absorbing), got {pf!r}")


def check_finite(v: float, what: str) -> None:
    """ValueError unless ``v`` is a finite number."""
    if not (isinstance(v, int | float) and math.isfinite(v)):
        raise ValueError(f"{what} must be a finite number, got {v!r}")


class EventHandling:
    """Event queue, validation and execution shared by the plants.

    The plant provides ``_t``, ``_events``, ``_failure``, ``_dg_pos``, ``_load_pos``,
    ``dg_names``, ``load_names``, ``_oltc_idx``, ``_tap``, ``tap_min``, ``tap_max``,
    ``_tap_stuck``, ``_pending_tap``, ``stats``, ``config``, ``_load_set``, ``_load_nominal``,
    ``_load_on``, ``_base``, ``apply()``, and the hooks below.
    """

    def _loads_changed(self) -> None:  # pragma: no cover - provided by the plant
        raise NotImplementedError

    def _set_online(self, i: int, online: bool) -> None:  # pragma: no cover - by the plant
        raise NotImplementedError

    def schedule(self, events: Iterable[Event]) -> None:
        """Queue timed events; ``advance`` executes each at its exact time."""
        for ev in events:
            if ev.t_s < self._t - 1e-12:
                raise ValueError(f"event at t = {ev.t_s} s is in the past (now {self._t} s)")
            self._validate_event(ev)
            self._events.append(ev)
        self._events.sort(key=lambda e: e.t_s)

    def _check_alive(self) -> None:
        if self._failure is not None:
            raise SimulationError(
                f"the simulation has failed earlier: {self._failure}", self._failure.t_s,
                self._failure.where,
            )

    def _dg(self, name: str) -> int:
        try:
            return self._dg_pos[name]
        except KeyError:
            raise KeyError(f"unknown DG {name!r}; DGs: {list(self.dg_names)}") from None

    def _load(self, name: str) -> int:
        try:
            return self._load_pos[name]
        except KeyError:
            raise KeyError(f"unknown load {name!r}; loads: {list(self.load_names)}") from None

    def _command_tap(self, step: int) -> None:
        if self._oltc_idx is None:
            raise ValueError("this network has no OLTC")
        if self._tap_stuck:
            self.stats.taps_refused += 1
            self.stats.taps_stuck += 1
            return
        target = self._tap + step
        if self._pending_tap is not None or not self.tap_min <= target <= self.tap_max:
            self.stats.taps_refused += 1
            return
        self._pending_tap = (self._t + self.config.tap_operating_time_s, target)

    def _validate_event(self, ev: Event) -> None:
        if isinstance(ev, LoadScale | LoadSet | LoadDisconnect | LoadReconnect):
            self._load(ev.load)
        if isinstance(ev, DGPowerStep | DGReference | DGTrip | DGReconnect):
            self._dg(ev.dg)
        if isinstance(ev, LoadScale):
            check_finite(ev.factor, "factor")
            if ev.factor < 0:
                raise ValueError(f"load scale factor must be >= 0, got {ev.factor}")
        if isinstance(ev, DGReference):
            if (ev.pf is None) == (ev.q_mvar is None):
                raise ValueError("DGReference needs exactly one of pf, q_mvar")
            if ev.pf is not None:
                check_pf(ev.pf, ev.dg)
        if isinstance(ev, TapCommand | TapStuck | TapFreed) and self._oltc_idx is None:
            raise ValueError("tap command on a network without OLTC")

    def _execute(self, ev: Event) -> None:
        if isinstance(ev, LoadScale):
            i = self._load(ev.load)
            self._load_set[i] = self._load_nominal[i] * ev.factor
            self._loads_changed()
        elif isinstance(ev, LoadSet):
            i = self._load(ev.load)
            self._load_set[i] = complex(ev.p_mw, ev.q_mvar) / self._base
            self._loads_changed()
        elif isinstance(ev, LoadDisconnect | LoadReconnect):
            self._load_on[self._load(ev.load)] = isinstance(ev, LoadReconnect)
            self._loads_changed()
        elif isinstance(ev, DGPowerStep):
            self.apply(Setpoints(p_ref_mw={ev.dg: ev.p_mw}))
        elif isinstance(ev, DGReference):
            if ev.pf is not None:
                self.apply(Setpoints(pf_ref={ev.dg: ev.pf}))
            else:
                self.apply(Setpoints(q_ref_mvar={ev.dg: float(ev.q_mvar)}))
        elif isinstance(ev, TapCommand):
            self._command_tap(ev.step)
        elif isinstance(ev, TapStuck):
            self._tap_stuck = True
            self._pending_tap = None  # the operation under way is not completed
        elif isinstance(ev, TapFreed):
            self._tap_stuck = False
        elif isinstance(ev, DGTrip | DGReconnect):
            self._set_online(self._dg(ev.dg), isinstance(ev, DGReconnect))
        else:  # pragma: no cover - all Event subclasses are handled above
            raise TypeError(f"unknown event {ev!r}")
