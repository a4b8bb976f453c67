"""What crosses the boundary between the plant and its controllers.

A controller sees :class:`Measurement` objects and returns :class:`Setpoints`, as it would in a
control room; it never sees the simulator's internals. Both live here, below ``plant`` and
``control``, so neither has to import the other.

Units and signs follow :mod:`mvmpc.conventions`: voltages in p.u., P in MW, Q in Mvar (positive when
injected), power factors absorbing in (0, 1].
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Measurement:
    """A snapshot of what the plant's sensors report.

    Attributes
    ----------
    t_s : float
        Simulation time (s).
    bus_names : tuple of str
        Buses whose voltage magnitudes are reported, in the order of ``vm_pu``.
    vm_pu : numpy.ndarray
        Voltage magnitudes (p.u.). NaN marks a missing measurement.
    dg_names : tuple of str
        DGs reported, in the order of ``p_mw`` and ``q_mvar``.
    p_mw, q_mvar : numpy.ndarray
        DG terminal active (MW) and reactive (Mvar, + injected) power.
    tap_pos : int
        Current position of the OLTC (the first one on a net with several; 0 without OLTC).
    tap_positions : mapping of str to int
        Current position of every OLTC by transformer name (one HV/MV substation each); empty
        when the plant did not report them (then ``tap_pos`` is the only OLTC's).
    """

    t_s: float
    bus_names: tuple[str, ...]
    vm_pu: NDArray[np.float64]
    dg_names: tuple[str, ...]
    p_mw: NDArray[np.float64]
    q_mvar: NDArray[np.float64]
    tap_pos: int
    tap_positions: Mapping[str, int] = field(default_factory=dict)

    def tap(self, oltc: str | None = None) -> int:
        """Position of the OLTC ``oltc`` (None: ``tap_pos``); KeyError for an unreported one."""
        if oltc is None:
            return int(self.tap_pos)
        try:
            return int(self.tap_positions[oltc])
        except KeyError:
            raise KeyError(f"OLTC {oltc!r} is not reported; reported: "
                           f"{sorted(self.tap_positions)}") from None

    def vm(self, names: tuple[str, ...] | list[str]) -> NDArray[np.float64]:
        """Voltages (p.u.) of ``names`` in that order; raises KeyError for an unknown bus."""
        idx = {n: i for i, n in enumerate(self.bus_names)}
        try:
            return self.vm_pu[[idx[n] for n in names]]
        except KeyError as exc:
            msg = f"bus {exc.args[0]!r} is not measured; measured: {self.bus_names}"
            raise KeyError(msg) from None

    def dg(
        self, names: tuple[str, ...] | list[str]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(P in MW, Q in Mvar) of ``names`` in that order; raises KeyError for an unknown DG."""
        idx = {n: i for i, n in enumerate(self.dg_names)}
        try:
            sel = [idx[n] for n in names]
        except KeyError as exc:
            msg = f"DG {exc.args[0]!r} is not measured; measured: {self.dg_names}"
            raise KeyError(msg) from None
        return self.p_mw[sel], self.q_mvar[sel]


@dataclass(frozen=True)
class Setpoints:
    """References a controller sends to the plant. Omitted entries leave the plant unchanged.

    Attributes
    ----------
    pf_ref : mapping of str to float
        Power-factor reference per DG, absorbing convention, in (0, 1].
    q_ref_mvar : mapping of str to float
        Reactive-power reference per DG (Mvar, + injected); overrides a pf reference for that DG.
    p_ref_mw : mapping of str to float
        Active-power reference per DG (MW): the set point of the DG's prime mover (or converter),
        which its output follows with the DG's own dynamics.
    tap_step : int
        Relative OLTC command: +1 raises the tap position (lowers the MV busbar voltage), -1 lowers
        it, 0 does nothing. Executed after the tap changer's operating time. On a net with
        several OLTCs it commands the first one.
    tap_steps : mapping of str to int
        Relative commands per OLTC, by transformer name (same signs), for nets with several
        HV/MV substations; each OLTC executes its own.
    """

    pf_ref: Mapping[str, float] = field(default_factory=dict)
    q_ref_mvar: Mapping[str, float] = field(default_factory=dict)
    p_ref_mw: Mapping[str, float] = field(default_factory=dict)
    tap_step: int = 0
    tap_steps: Mapping[str, int] = field(default_factory=dict)

    def tap_command(self, oltc: str | None = None) -> int:
        """The step commanded to ``oltc`` (None: ``tap_step``)."""
        if oltc is None:
            return int(self.tap_step)
        return int(self.tap_steps.get(oltc, 0))
