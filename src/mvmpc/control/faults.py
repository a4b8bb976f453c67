"""Fault handling around the MPC layer: measurement validation and a supervisor with timeouts.

:class:`MeasurementGuard` validates every controlled-voltage channel each sample and flags it:

* ``MISSING`` -- not finite (NaN / inf);
* ``OUT_OF_RANGE`` -- outside the physical range ``[v_min_pu, v_max_pu]`` (default [0.5, 1.5]);
* ``STALE`` -- exactly the same value in ``stale_samples`` consecutive samples while another
  valid channel moved in that time (a frozen sensor or a stuck RTU).

:class:`SupervisedController` wraps an :class:`~mvmpc.control.mpc_controller.MPCController` and a
safe local law (a :class:`~mvmpc.control.base.Controller`, e.g.
:class:`~mvmpc.control.local_laws.CosPhiP` on the manipulated DGs) and is itself a Controller.
Its policies:

* **Rejected channel** (some controlled voltages flagged): the MPC gets, for that node, its own
  one-step-ahead prediction of the previous step (``y_pred[0] + v_ref``; before any MPC step the
  last valid value, else ``v_ref``).  Non-finite DG P / Q (measured disturbances) are replaced by
  their last valid values.
* **All controlled voltages rejected** ("measurements lost"): the last setpoints are held (no
  tap command) for ``lost_timeout_s`` (default 30 s); after that the manipulated DGs are handed
  to the local law, which is stepped on what still arrives (``CosPhiP`` holds its reference for
  a non-finite P).  On the first sample with at least one valid voltage the MPC is
  re-initialised from that measurement (its past = the inputs measured now, in steady state:
  the held samples are not in its input history) and takes over again.
* **Communication loss to a DG** (reported by the communication layer through
  :meth:`SupervisedController.set_dg_available`): the MPC pins that DG's input at its measured
  value (:meth:`MPCController.set_input_available`) until the link returns.  What the DG does
  meanwhile (hold its last reference, then its own local law after a timeout) is the DG's side,
  simulated by :mod:`mvmpc.scenarios.faults`.
* **Solver failure / time-out**: the MPC's own fallback (previous plan shifted) -- counted in
  ``counters.fallbacks`` (summed over re-initialisations).

Counters (``counters.extra``): ``rejected:<node>`` (samples rejected per node), ``hold_s``,
``fallback_s`` (time on the local law), ``comms_lost_s:<DG>``, ``reinitialisations``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mvmpc.control.base import ControlAction, Controller, StepCounters
from mvmpc.signals import Measurement, Setpoints

__all__ = [
    "MISSING",
    "MODE_FALLBACK",
    "MODE_HOLD",
    "MODE_MPC",
    "OK",
    "OUT_OF_RANGE",
    "STALE",
    "GuardConfig",
    "MeasurementGuard",
    "SupervisedController",
    "SupervisorConfig",
]

#: Channel flags of :class:`MeasurementGuard` (0 = valid).
OK, MISSING, OUT_OF_RANGE, STALE = 0, 1, 2, 3
#: Modes of :class:`SupervisedController`.
MODE_MPC, MODE_HOLD, MODE_FALLBACK = 0, 1, 2


@dataclass(frozen=True)
class GuardConfig:
    """Validation of the controlled-voltage channels.

    Attributes
    ----------
    v_min_pu, v_max_pu : float
        Physical range (p.u.); a value outside is ``OUT_OF_RANGE``.
    stale_samples : int
        A value identical in this many consecutive samples (>= 2), while another channel moved,
        is ``STALE`` (from the ``stale_samples``-th sample on).
    moving_tol_pu : float
        A channel "moves" when it changes by more than this between two samples.
    """

    v_min_pu: float = 0.5
    v_max_pu: float = 1.5
    stale_samples: int = 5
    moving_tol_pu: float = 1e-7

    def __post_init__(self) -> None:
        if not self.v_min_pu < self.v_max_pu:
            raise ValueError("GuardConfig needs v_min_pu < v_max_pu")
        if self.stale_samples < 2:
            raise ValueError("GuardConfig.stale_samples must be >= 2")


class MeasurementGuard:
    """Per-channel validation with flags (see the module docstring).

    Parameters
    ----------
    n_channels : int
        Number of measured channels (voltage magnitudes) checked per sample.
    config : GuardConfig, optional
        Range (p.u.), stale and moving tolerances; default ``GuardConfig()``.
    """

    def __init__(self, n_channels: int, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        self.n = int(n_channels)
        self.reset()

    def reset(self) -> None:
        """Forget the history (stale counters)."""
        self._prev = np.full(self.n, np.nan)
        self._same = np.zeros(self.n, dtype=int)  # consecutive samples with the same value
        self._others_moved = np.zeros(self.n, dtype=bool)
        self.n_rejected = np.zeros(self.n, dtype=int)

    def check(self, v: ArrayLike) -> NDArray[np.int_]:
        """Flags of the sample ``v`` (shape (n,)); updates the stale history and counters.

        Parameters
        ----------
        v : array_like, shape (n_channels,)
            This sample's voltage magnitudes (p.u.); NaN marks a missing value.
        """
        cfg = self.config
        v = np.asarray(v, dtype=float).reshape(self.n)
        flags = np.full(self.n, OK, dtype=int)
        finite = np.isfinite(v)
        flags[~finite] = MISSING
        flags[finite & ((v < cfg.v_min_pu) | (v > cfg.v_max_pu))] = OUT_OF_RANGE
        both = finite & np.isfinite(self._prev)
        same = both & (v == self._prev)
        moved = both & (np.abs(v - self._prev) > cfg.moving_tol_pu)
        self._same = np.where(same, self._same + 1, np.where(finite, 1, 0))
        n_moved = int(moved.sum())
        # another channel moved during the current run of identical values
        other = (n_moved - moved.astype(int)) > 0
        self._others_moved = np.where(same, self._others_moved | other, False)
        stale = (flags == OK) & (self._same >= cfg.stale_samples) & self._others_moved
        flags[stale] = STALE
        self._prev = np.where(finite, v, np.nan)
        self.n_rejected += flags != OK
        return flags


@dataclass(frozen=True)
class SupervisorConfig:
    """Timeouts of :class:`SupervisedController`.

    Attributes
    ----------
    lost_timeout_s : float
        With all controlled voltages lost, the last setpoints are held this long, then the local
        law takes over (default 30 s).
    guard : GuardConfig
    """

    lost_timeout_s: float = 30.0
    guard: GuardConfig = dataclasses.field(default_factory=GuardConfig)

    def __post_init__(self) -> None:
        if not self.lost_timeout_s >= 0 or not math.isfinite(self.lost_timeout_s):
            raise ValueError("SupervisorConfig.lost_timeout_s must be finite and >= 0")


class SupervisedController:
    """An MPC controller with measurement validation and a safe local fallback (a Controller).

    Parameters
    ----------
    inner : MPCController
        The MPC layer (anything with its ``setup``, ``mpc``, ``last``, ``counters``,
        ``voltage_references``, ``initialise``, ``step``, ``set_input_available``).
    fallback : Controller
        Safe local law for the manipulated DGs (e.g. ``CosPhiP.for_net(net, dgs=manip)``).
    config : SupervisorConfig, optional
    name : str, optional
        Default ``"<inner.name>+sup"``.

    Attributes
    ----------
    mode : int
        ``MODE_MPC``, ``MODE_HOLD`` or ``MODE_FALLBACK`` after the last step.
    last_flags : ndarray of int
        Guard flags of the controlled nodes at the last step.
    counters : StepCounters
    """

    def __init__(self, inner: Any, fallback: Controller, config: SupervisorConfig | None = None,
                 *, name: str | None = None) -> None:
        self.inner = inner
        self.fallback = fallback
        self.config = config or SupervisorConfig()
        self.name = name or f"{inner.name}+sup"
        self.sampling_time_s = float(inner.sampling_time_s)
        self._nodes = tuple(inner.setup.controlled_nodes)
        self._manip = tuple(inner.setup.manipulated_dgs)
        self.guard = MeasurementGuard(len(self._nodes), self.config.guard)
        self._reset_state()

    def _reset_state(self) -> None:
        self.mode = MODE_MPC
        self.last_flags = np.zeros(len(self._nodes), dtype=int)
        self.counters = StepCounters()
        self._fallbacks_before = 0
        self._lost_since: float | None = None
        self._last_sp = Setpoints()
        self._last_valid_v = np.full(len(self._nodes), np.nan)
        self._last_p: NDArray[np.float64] | None = None
        self._last_q: NDArray[np.float64] | None = None
        self._unavailable: set[str] = set()
        self._t_prev: float | None = None
        ex = self.counters.extra
        ex.update({f"rejected:{n}": 0.0 for n in self._nodes})
        ex.update({"hold_s": 0.0, "fallback_s": 0.0, "reinitialisations": 0.0})
        ex.update({f"comms_lost_s:{d}": 0.0 for d in self._manip})

    # ----------------------------------------------------------------- Controller protocol
    def voltage_references(self) -> Mapping[str, float]:
        """The MPC's voltage references."""
        return self.inner.voltage_references()

    def initialise(self, m0: Measurement) -> Setpoints:
        """Initialise the MPC and the local law from ``m0`` (assumed healthy).

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        self._reset_state()
        self.guard.reset()
        for dg in self._manip:
            self.inner.set_input_available(dg, True)
        self.fallback.initialise(m0)
        m0 = self._clean_dg(m0)
        self._last_valid_v = m0.vm(self._nodes).copy()
        self._last_sp = self.inner.initialise(m0)
        return self._last_sp

    def set_dg_available(self, dg: str, available: bool) -> None:
        """The communication layer reports the link to ``dg`` lost / back (takes effect at the
        next step).

        Parameters
        ----------
        dg : str
            DG name; a DG that is not manipulated is ignored.
        available : bool
            False: its link is lost (its input is pinned); True: back.
        """
        if dg not in self._manip:
            return  # not a manipulated DG: nothing the MPC sends to it
        (self._unavailable.discard if available else self._unavailable.add)(dg)
        self.inner.set_input_available(dg, available)

    def step(self, m: Measurement) -> ControlAction:
        """Validate, then MPC with substitutes / hold / local law (see the module docstring).

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.
        """
        dt = 0.0 if self._t_prev is None else m.t_s - self._t_prev
        self._t_prev = m.t_s
        ex = self.counters.extra
        for dg in self._unavailable:
            ex[f"comms_lost_s:{dg}"] += dt
        m = self._clean_dg(m)
        v = m.vm(self._nodes)
        flags = self.guard.check(v)
        self.last_flags = flags
        bad = flags != OK
        for n, b in zip(self._nodes, bad, strict=True):
            ex[f"rejected:{n}"] += float(b)
        if bad.all():
            return self._lost(m, dt)
        if self._lost_since is not None:  # measurements are back
            self._lost_since = None
            if self.mode != MODE_MPC:
                self._fallbacks_before += int(self.inner.counters.fallbacks)
                self.inner.initialise(m)  # bounds / pins stay as set (set_input_available)
                for dg in self._unavailable:
                    self.inner.set_input_available(dg, False)
                ex["reinitialisations"] += 1.0
        self.mode = MODE_MPC
        self._last_valid_v = np.where(bad, self._last_valid_v, v)
        if bad.any():
            v = np.where(bad, self._substitute(), v)
            m = self._with_vm(m, v)
        act = self.inner.step(m)
        self._last_sp = act.setpoints
        self.counters.fallbacks = self._fallbacks_before + int(self.inner.counters.fallbacks)
        self.counters.tap_commands = int(self.inner.counters.tap_commands)
        return act

    # ----------------------------------------------------------------- internals
    def _lost(self, m: Measurement, dt: float) -> ControlAction:
        ex = self.counters.extra
        if self._lost_since is None:
            self._lost_since = m.t_s
        if self.mode == MODE_FALLBACK or (
            m.t_s - self._lost_since >= self.config.lost_timeout_s - 1e-9
        ):
            if self.mode == MODE_FALLBACK:
                ex["fallback_s"] += dt
            else:
                ex["hold_s"] += dt
            self.mode = MODE_FALLBACK
            act = self.fallback.step(m)
            pf = {d: v for d, v in act.setpoints.pf_ref.items() if d in self._manip}
            q = {d: v for d, v in act.setpoints.q_ref_mvar.items() if d in self._manip}
            return ControlAction(setpoints=Setpoints(pf_ref=pf, q_ref_mvar=q))
        if self.mode == MODE_HOLD:
            ex["hold_s"] += dt
        self.mode = MODE_HOLD
        sp = self._last_sp
        return ControlAction(setpoints=Setpoints(pf_ref=dict(sp.pf_ref),
                                                 q_ref_mvar=dict(sp.q_ref_mvar)))

    def _substitute(self) -> NDArray[np.float64]:
        last = getattr(self.inner, "last", None)
        v_ref = np.array([self.inner.voltage_references()[n] for n in self._nodes])
        if last is not None:
            return np.asarray(last.y_pred[0], dtype=float) + v_ref
        return np.where(np.isfinite(self._last_valid_v), self._last_valid_v, v_ref)

    def _with_vm(self, m: Measurement, v: NDArray[np.float64]) -> Measurement:
        vm = np.array(m.vm_pu, dtype=float)
        pos = {b: i for i, b in enumerate(m.bus_names)}
        vm[[pos[n] for n in self._nodes]] = v
        return dataclasses.replace(m, vm_pu=vm)

    def _clean_dg(self, m: Measurement) -> Measurement:
        """Non-finite DG P / Q replaced by their last valid values (0 before any)."""
        p, q = np.asarray(m.p_mw, dtype=float), np.asarray(m.q_mvar, dtype=float)
        if self._last_p is None or self._last_p.shape != p.shape:
            self._last_p = np.where(np.isfinite(p), p, 0.0)
            self._last_q = np.where(np.isfinite(q), q, 0.0)
        ok_p, ok_q = np.isfinite(p), np.isfinite(q)
        self._last_p = np.where(ok_p, p, self._last_p)
        self._last_q = np.where(ok_q, q, self._last_q)
        if ok_p.all() and ok_q.all():
            return m
        return dataclasses.replace(m, p_mw=self._last_p.copy(), q_mvar=self._last_q.copy())

    @property
    def flagged_nodes(self) -> Sequence[str]:
        """Controlled nodes rejected at the last step."""
        return [n for n, f in zip(self._nodes, self.last_flags, strict=True) if f != OK]
