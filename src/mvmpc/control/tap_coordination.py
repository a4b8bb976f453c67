"""The OLTC under mvmpc's MPC: a busbar rule for the slow voltage level, vetoed or forced by the
network-wide prediction.

Division of labour: the DGs' reactive power handles fast and local deviations; the OLTC sets the
feeder voltage level. Two rules propose tap steps, one veto filters them:

* **busbar rule** -- the DSO's own set point for the MV busbar, as a conventional relay holds it
  (:class:`~mvmpc.control.local_laws.VoltageRelay`, the same settings as the ``relay`` baseline:
  1.00 ± 0.0125 p.u., 30 s): in a generation-dominated network the busbar belongs in the middle
  of the band, so the voltage rise along the feeders fits and the DGs keep their reactive power
  for disturbances;
* **slack rule** -- the paper's OLTC logic: when the MPC's *later* slacks (samples 2..N: the DGs
  cannot hold the tightened band even after the first sample) stay above a threshold on one side
  for the dwell time, step towards the other side;
* **veto** -- no step that the prediction says would push a controlled node across the opposite
  tightened bound: the predicted end-of-horizon voltages plus the step's voltage change (from the
  network's own power flow at the next tap, :mod:`mvmpc.network.sensitivity`) must stay inside.

One command at a time: after a command nothing is proposed until the tap position has changed
(or the OLTC's operating time plus one sample has passed, when the OLTC refused it). Sign
convention (:mod:`mvmpc.conventions`): ``+1`` raises the tap position and lowers the MV voltage.

Several substations: one coordinator per OLTC (``TapCoordinationConfig.oltc``), each with its own
busbar and its own tap's voltage effect, and the slack rule and the veto on the controlled nodes
its substation supplies (``TapCoordinationConfig.nodes``): a tap moves the feeders behind its
transformer only, so another substation's violation neither asks for nor vetoes it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from mvmpc.control.local_laws import VoltageRelay, VoltageRelayConfig
from mvmpc.signals import Measurement

__all__ = ["TapCoordinationConfig", "TapCoordinator"]


@dataclass(frozen=True)
class TapCoordinationConfig:
    """Settings of :class:`TapCoordinator`.

    Attributes
    ----------
    busbar : VoltageRelayConfig or None
        The busbar rule (its bus, set point, band, delay and end stops); None switches it off.
        Default: the ``relay`` baseline's settings.
    slack_rule : bool, default True
        Use the paper's slack-driven rule as well.
    dwell_time_s : float, default 75.0
        Dwell time of the slack rule (s): the paper's Experiment 2 value.
    slack_threshold_pu : float, default 1e-4
        A slack above this (p.u.) counts as a violation (2 V at 20 kV).
    operating_time_s : float, default 5.0
        Time from a command to the tap change (s): the OLTC's mechanism (the plant's
        ``tap_operating_time_s``); the MPC adds the step's effect to its prediction from then on.
    tap_min, tap_max : int
        End stops (the benchmark's -6 / +6).
    oltc : str or None, default None
        The transformer this coordinator taps on a net with several substations (its position
        ``Measurement.tap_positions[oltc]``, its command ``Setpoints.tap_steps[oltc]``); None:
        the net's only OLTC.
    nodes : tuple of str or None, default None
        The controlled nodes its substation supplies (the slack rule and the veto look at these
        only); None: every controlled node.
    """

    busbar: VoltageRelayConfig | None = field(default_factory=VoltageRelayConfig)
    slack_rule: bool = True
    dwell_time_s: float = 75.0
    slack_threshold_pu: float = 1e-4
    operating_time_s: float = 5.0
    tap_min: int = -6
    tap_max: int = 6
    oltc: str | None = None
    nodes: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        for name in ("dwell_time_s", "slack_threshold_pu", "operating_time_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"TapCoordinationConfig.{name} must be a finite number >= 0, "
                                 f"got {v!r}")
        if not self.tap_min < self.tap_max:
            raise ValueError("TapCoordinationConfig.tap_min must be below tap_max")
        if self.nodes is not None:
            object.__setattr__(self, "nodes", tuple(str(n) for n in self.nodes))
            if not self.nodes:
                raise ValueError("TapCoordinationConfig.nodes must name at least one node")


class TapCoordinator:
    """Decides the MPC's tap commands (see the module docstring).

    Parameters
    ----------
    config : TapCoordinationConfig
    sampling_time_s : float
        The MPC's period (s).
    nodes : sequence of str, optional
        The controller's controlled nodes, in the order of the arrays :meth:`step` receives
        (needed when ``config.nodes`` restricts the coordinator to some of them).

    Attributes
    ----------
    n_vetoed : int
        Proposals withheld by the veto since :meth:`reset`.
    pending : tuple of (float, int) or None
        ``(t_command_s, step)`` of a command not yet executed.
    """

    def __init__(self, config: TapCoordinationConfig, sampling_time_s: float,
                 nodes: Sequence[str] | None = None) -> None:
        self.config = config
        self.sampling_time_s = float(sampling_time_s)
        self.rows: np.ndarray | None = None
        if config.nodes is not None:
            if nodes is None:
                raise ValueError("TapCoordinator: config.nodes needs the controller's nodes")
            pos = {n: i for i, n in enumerate(nodes)}
            missing = [n for n in config.nodes if n not in pos]
            if missing:
                raise ValueError(f"TapCoordinator: nodes {missing} are not controlled nodes")
            self.rows = np.array([pos[n] for n in config.nodes], dtype=np.intp)
        self._relay = None
        if config.busbar is not None:
            relay_cfg = VoltageRelayConfig(
                bus=config.busbar.bus, vreg_pu=config.busbar.vreg_pu,
                band_pu=config.busbar.band_pu, delay_s=config.busbar.delay_s,
                tap_min=config.tap_min, tap_max=config.tap_max,
                sampling_time_s=self.sampling_time_s, oltc=config.oltc)
            self._relay = VoltageRelay(relay_cfg, name="mpc_busbar_rule")
        self.reset()

    @property
    def oltc(self) -> str | None:
        """The transformer this coordinator taps (None: the net's only OLTC)."""
        return self.config.oltc

    @property
    def busbar(self) -> str | None:
        """The bus the busbar rule measures (None when it is off)."""
        return None if self.config.busbar is None else self.config.busbar.bus

    def reset(self, m0: Measurement | None = None) -> None:
        """Forget timers and pending commands (``m0`` initialises the busbar rule).

        Parameters
        ----------
        m0 : Measurement or None
            The first measurement (t = 0); it initialises the busbar rule. None: no busbar state.
        """
        self._slack_dir = 0
        self._slack_since: float | None = None
        self.pending: tuple[float, int] | None = None
        self._tap_at_command: int | None = None
        self.n_vetoed = 0
        if self._relay is not None and m0 is not None:
            self._relay.initialise(m0)

    def refresh(self, m: Measurement) -> None:
        """Forget the pending command once the measurement shows its tap change (or its time,
        the operating time plus one sample, has run out: the OLTC refused it).

        The controller calls this before it predicts with the pending step's effect
        (:attr:`pending`): a step already in the measured voltages must not be added again.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (its tap position).
        """
        if self.pending is None:
            return
        t_c, _ = self.pending
        if m.tap(self.config.oltc) != self._tap_at_command or \
                float(m.t_s) >= t_c + self.config.operating_time_s + self.sampling_time_s - 1e-9:
            self.pending = None

    def _slack_proposal(self, t: float, eps_lo: np.ndarray, eps_hi: np.ndarray) -> int:
        thr = self.config.slack_threshold_pu
        hi = eps_hi.size > 0 and max(eps_hi.tolist()) > thr
        lo = eps_lo.size > 0 and max(eps_lo.tolist()) > thr
        want = (+1 if hi else 0) - (1 if lo else 0)
        if want == 0:
            self._slack_dir, self._slack_since = 0, None
            return 0
        if want != self._slack_dir:
            self._slack_dir, self._slack_since = want, t
        since = self._slack_since if self._slack_since is not None else t
        if t - since >= self.config.dwell_time_s - 1e-9:
            return want
        return 0

    def step(self, m: Measurement, *, y_end: ArrayLike, y_min: ArrayLike, y_max: ArrayLike,
             eps_lo_late: ArrayLike, eps_hi_late: ArrayLike,
             dv_up: ArrayLike | Callable[[], ArrayLike | None] | None,
             dv_down: ArrayLike | Callable[[], ArrayLike | None] | None) -> int:
        """The tap step to command now (``+1``, ``-1`` or ``0``).

        Parameters
        ----------
        m : Measurement
            The step's measurement (busbar voltage, tap position).
        y_end : array_like, shape (ny,)
            Predicted controlled voltages at the end of the horizon (p.u.).
        y_min, y_max : array_like, shape (ny,)
            The tightened band (p.u.).
        eps_lo_late, eps_hi_late : array_like, shape (ny,)
            The MPC's later slacks (p.u.).
        dv_up, dv_down : array_like, shape (ny,), or None, or a callable returning one
            Voltage change of the controlled nodes for a step ``+1`` / ``-1`` (p.u.; None at an
            end stop). A callable is called only when that step is about to be commanded (the
            effect of a tap step costs power flows; most steps command none).
        """
        t = float(m.t_s)
        pos = m.tap(self.config.oltc)
        self.refresh(m)
        if self.pending is not None:
            return 0
        bus = 0
        if self._relay is not None:
            bus = self._relay.command(m)
        rows = self.rows if self.rows is not None else slice(None)
        slack = 0
        if self.config.slack_rule:
            e_lo, e_hi = np.asarray(eps_lo_late, dtype=float), np.asarray(eps_hi_late, dtype=float)
            if self.rows is not None:
                e_lo, e_hi = e_lo[rows], e_hi[rows]
            slack = self._slack_proposal(t, e_lo, e_hi)
        want = slack if slack != 0 else bus
        if want == 0:
            return 0
        target = pos + want
        if not self.config.tap_min <= target <= self.config.tap_max:
            return 0
        dv = dv_up if want > 0 else dv_down
        if callable(dv):
            dv = dv()
        if dv is None:
            return 0
        after = (np.asarray(y_end, dtype=float) + np.asarray(dv, dtype=float))[rows]
        if (want > 0 and np.any(after < np.asarray(y_min)[rows])) or \
                (want < 0 and np.any(after > np.asarray(y_max)[rows])):
            self.n_vetoed += 1
            return 0
        self.pending = (t, want)
        self._tap_at_command = pos
        self._slack_dir, self._slack_since = 0, None
        return want
