"""OPF references along the day: the four hours' OPF results interpolated (periodic PCHIP) and
handed to an MPC every :data:`REFERENCE_UPDATE_S` (see :mod:`mvmpc.studies.day`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from mvmpc.control.base import ControlAction
from mvmpc.control.mpc_controller import QModeMPCController
from mvmpc.control.opf import OPFResult
from mvmpc.network import HOURS
from mvmpc.network.control_setup import ControlSetup
from mvmpc.scenarios.day_profile import HOUR_OF_DAY, periodic_pchip_interpolator
from mvmpc.signals import Measurement, Setpoints

__all__ = ["REFERENCE_UPDATE_S", "DayReferences", "FollowDayReferences"]

REFERENCE_UPDATE_S = 60.0
"""How often the MPC strategies get the day's interpolated OPF references (s)."""


class DayReferences:
    """OPF references of the four hours, interpolated over the day (periodic PCHIP).

    Parameters
    ----------
    by_hour : mapping of hour to OPFResult
        ``opf_references`` at each of 1am, 7am, 1pm, 7pm.
    setup : ControlSetup
    kind : {"pf", "q"}
        Which input reference the MPC uses: ``pf_ref`` (power factors) or ``q_mvar`` (Mvar).

    Notes
    -----
    PCHIP keeps each interpolated reference between its two neighbouring hourly values, so power
    factors stay in their range and voltages in the range of the hourly optima.
    """

    def __init__(self, by_hour: Mapping[str, OPFResult], setup: ControlSetup,
                 kind: str = "pf") -> None:
        if kind not in ("pf", "q"):
            raise ValueError(f"kind must be 'pf' or 'q', got {kind!r}")
        missing = [h for h in HOURS if h not in by_hour]
        if missing:
            raise ValueError(f"DayReferences needs the OPF at every hour; missing {missing}")
        self.kind = kind
        self.nodes = tuple(setup.controlled_nodes)
        self.dgs = tuple(setup.manipulated_dgs)
        self.status = {h: by_hour[h].status for h in HOURS}
        knots = np.array([HOUR_OF_DAY[h] for h in HOURS])
        v = np.array([[by_hour[h].v_ref_pu[n] for n in self.nodes] for h in HOURS])
        u = np.array([[(by_hour[h].pf_ref if kind == "pf" else by_hour[h].q_mvar)[d]
                       for d in self.dgs] for h in HOURS])
        self.hourly_v = v
        self.hourly_u = u
        self._fv = periodic_pchip_interpolator(knots, v)
        self._fu = periodic_pchip_interpolator(knots, u)

    def at(self, t_h: float) -> tuple[dict[str, float], dict[str, float]]:
        """``(v_ref, u_ref)`` at time of day ``t_h`` (h): voltage references per controlled node
        (p.u.) and input references per manipulated DG (pf or Mvar, by :attr:`kind`).

        Parameters
        ----------
        t_h : float
            Time of day (h).
        """
        v = self._fv([t_h])[0]
        u = self._fu([t_h])[0]
        return (dict(zip(self.nodes, map(float, v), strict=True)),
                dict(zip(self.dgs, map(float, u), strict=True)))

    def v_table(self, t_h: np.ndarray) -> np.ndarray:
        """Voltage references (p.u.) at times ``t_h`` (h), shape (n, n_nodes).

        Parameters
        ----------
        t_h : ndarray, shape (n,)
            Times of day (h).
        """
        return self._fv(t_h)


class FollowDayReferences:
    """A :class:`~mvmpc.control.base.Controller` that moves an MPC's references along the day.

    Wraps an :class:`MPCController`, :class:`QModeMPCController` or
    :class:`ScheduledMPCController`; every ``update_s`` (and at :meth:`initialise`) it calls the
    inner controller's ``set_references`` with :meth:`DayReferences.at` of the time of day.

    Parameters
    ----------
    inner : controller with ``set_references``
    references : DayReferences
        ``kind="q"`` for a :class:`QModeMPCController`, ``"pf"`` otherwise.
    start_h : float
        Time of day (h) at t = 0.
    update_s : float
        Interval between reference updates (s, > 0).
    """

    def __init__(self, inner: Any, references: DayReferences, start_h: float,
                 update_s: float = REFERENCE_UPDATE_S) -> None:
        if not (math.isfinite(update_s) and update_s > 0):
            raise ValueError(f"update_s must be > 0 s, got {update_s}")
        want = "q" if isinstance(inner, QModeMPCController) else "pf"
        if references.kind != want:
            raise ValueError(f"{type(inner).__name__} needs {want!r} references, got "
                             f"{references.kind!r}")
        self.inner = inner
        self.references = references
        self.start_h = float(start_h)
        self.update_s = float(update_s)
        self.name = inner.name
        self.sampling_time_s = float(inner.sampling_time_s)
        self.n_updates = 0
        self._next_s = math.inf
        self._v_now, _ = references.at(self.start_h)

    @property
    def counters(self) -> Any:
        """The inner controller's counters."""
        return getattr(self.inner, "counters", None)

    def _update(self, t_s: float) -> None:
        v, u = self.references.at(self.start_h + t_s / 3600.0)
        if self.references.kind == "q":
            self.inner.set_references(v_ref=v, q_ref_mvar=u)
        else:
            self.inner.set_references(v_ref=v, pf_ref=u)
        self._v_now = v
        self.n_updates += 1
        self._next_s = (math.floor(t_s / self.update_s + 1e-9) + 1) * self.update_s

    def initialise(self, m0: Measurement) -> Setpoints:
        """Initialise the inner controller, then give it the references of ``m0.t_s``.

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        sp = self.inner.initialise(m0)
        self.n_updates = 0
        self._update(m0.t_s)
        return sp

    def step(self, m: Measurement) -> ControlAction:
        """Update the references if due, then one step of the inner controller.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.
        """
        if m.t_s >= self._next_s - 1e-9:
            self._update(m.t_s)
        return self.inner.step(m)

    def voltage_references(self) -> Mapping[str, float]:
        """The voltage references in force (p.u.)."""
        return dict(self._v_now)
