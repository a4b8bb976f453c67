"""Settings of the reference OPF (:func:`mvmpc.control.opf.opf_references`).

:class:`OPFConfig` is re-exported by :mod:`mvmpc.control.opf`, where the problem, its two
solvers and the fallback chain are described.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

__all__ = ["Q_MODES", "SOLVERS", "OPFConfig"]

Q_MODES = ("absorbing", "two_sided", "capability")
SOLVERS = ("arrays", "pandapower")


@dataclass(frozen=True)
class OPFConfig:
    """Settings of the reference OPF.

    Attributes
    ----------
    v_min_pu, v_max_pu : float or None
        Voltage band (p.u.) imposed on every MV bus. ``None`` takes the band of the
        :class:`~mvmpc.network.ControlSetup` (0.9 ... 1.1 p.u. in the paper), so the OPF and the MPC
        cannot disagree silently.
    pf_min, pf_max : float or None
        Power-factor range (absorbing convention, (0, 1]) of the manipulated DGs; ``None`` takes the
        set-up's (0.6 ... 1).
    q_mode : {"absorbing", "two_sided", "capability"}
        Reactive-power range of each manipulated DG with active power P (MW):

        * ``"absorbing"`` (paper): ``q in [q_from_pf(P, pf_min), q_from_pf(P, pf_max)]``, i.e.
          ``[-P tan(acos(pf_min)), 0]`` Mvar for ``pf_max = 1``;
        * ``"two_sided"``: ``q in [-P tan(acos(pf_min)), +P tan(acos(pf_min))]``;
        * ``"capability"``: ``q in [-c, +c]`` with ``c`` from ``q_capability_mvar``.
    q_capability_mvar : float, mapping of str to float, or None
        Only for ``q_mode="capability"``: the reactive capability ``c`` (Mvar, >= 0), one value for
        all manipulated DGs or one per DG name. ``None`` uses each sgen's
        ``sqrt(sn_mva**2 - P**2)``.
    relax_step_pu : float
        Step (p.u., > 0) by which a violated side of the band is widened when the OPF is infeasible.
    relax_max_pu : float
        Largest widening (p.u., >= 0) of either side before falling back; 0 disables relaxation.
    band_margin_pu : float
        The OPF is solved on the band shrunk by this margin (p.u., >= 0) on both sides, so that the
        confirming power flow lands inside the band despite solver tolerances.
    p_zero_mw : float
        A manipulated DG with ``|P| <= p_zero_mw`` (MW, >= 0) has an empty power-factor range: its
        Q is held at 0 and its ``pf_ref`` is 1 (except in ``"capability"`` mode).
    screen_infeasible : bool
        Run the two extreme-point power flows of step 2 (see
        :func:`~mvmpc.control.opf.opf_references`) *before* the OPF on the nominal band, and skip
        that OPF when they already prove a side of the band infeasible (violated by more than the
        1e-6 p.u. acceptance tolerance with every manipulated DG at its extreme Q). Such an OPF
        cannot be accepted (every MV voltage rises with every DG's Q, the premise step 2 rests on),
        and ``runopp`` spends its whole iteration budget failing on it (twice: flat and power-flow
        start), seconds at 1am. The result is the same either way (tested); ``False`` runs the
        doomed OPF as before.
    solver : {"arrays", "pandapower"}
        ``"arrays"`` (default): the same OPF solved by SLSQP in the reduced space of the
        manipulated DGs' Q on the network's arrays (:mod:`mvmpc.control.opf_solver`, 20-40 ms
        a solve), with pandapower ``runpp`` confirming the returned point; a net the arrays
        cannot represent, or one whose ``runopp`` problem has more than this module states
        (external-grid power limits, reactive capability curves:
        :func:`~mvmpc.control.opf_solver.runopp_extras`), is solved by ``runopp`` instead and
        the message says so; so is a net with branch loading limits (``max_loading_percent``)
        whose array optimum exceeds one (below them it is also the optimum with them).
        ``"pandapower"``: ``runopp`` throughout (0.3-0.8 s a solve), as before.
    """

    v_min_pu: float | None = None
    v_max_pu: float | None = None
    pf_min: float | None = None
    pf_max: float | None = None
    q_mode: Literal["absorbing", "two_sided", "capability"] = "absorbing"
    q_capability_mvar: float | Mapping[str, float] | None = None
    relax_step_pu: float = 0.005
    relax_max_pu: float = 0.05
    band_margin_pu: float = 1e-5
    p_zero_mw: float = 1e-6
    screen_infeasible: bool = True
    solver: Literal["arrays", "pandapower"] = "arrays"

    def __post_init__(self) -> None:
        def finite(name: str, value: object) -> float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
            return float(value)

        for name in ("v_min_pu", "v_max_pu"):
            v = getattr(self, name)
            if v is not None and not 0.0 < finite(name, v) < 2.0:
                raise ValueError(f"{name} must be in (0, 2) p.u., got {v}")
        if self.v_min_pu is not None and self.v_max_pu is not None:
            if not self.v_min_pu < self.v_max_pu:
                raise ValueError(
                    f"v_min_pu ({self.v_min_pu}) must be below v_max_pu ({self.v_max_pu})"
                )
        for name in ("pf_min", "pf_max"):
            v = getattr(self, name)
            if v is not None and not 0.0 < finite(name, v) <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {v}")
        if self.pf_min is not None and self.pf_max is not None and self.pf_min > self.pf_max:
            raise ValueError(f"pf_min ({self.pf_min}) must not exceed pf_max ({self.pf_max})")
        if self.q_mode not in Q_MODES:
            raise ValueError(f"q_mode must be one of {Q_MODES}, got {self.q_mode!r}")
        cap = self.q_capability_mvar
        if cap is not None:
            values = cap.values() if isinstance(cap, Mapping) else [cap]
            for v in values:
                if finite("q_capability_mvar", v) < 0.0:
                    raise ValueError(f"q_capability_mvar must be >= 0, got {v}")
        if finite("relax_step_pu", self.relax_step_pu) <= 0.0:
            raise ValueError(f"relax_step_pu must be > 0, got {self.relax_step_pu}")
        if finite("relax_max_pu", self.relax_max_pu) < 0.0:
            raise ValueError(f"relax_max_pu must be >= 0, got {self.relax_max_pu}")
        if not 0.0 <= finite("band_margin_pu", self.band_margin_pu) < 0.01:
            raise ValueError(f"band_margin_pu must be in [0, 0.01), got {self.band_margin_pu}")
        if finite("p_zero_mw", self.p_zero_mw) < 0.0:
            raise ValueError(f"p_zero_mw must be >= 0, got {self.p_zero_mw}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
