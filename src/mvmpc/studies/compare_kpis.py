"""The KPIs of one closed-loop run, as ``compare`` (and ``sweep``) tabulate them.

:func:`kpi_row` is one row of ``compare.csv`` (definitions: :mod:`mvmpc.studies.compare`);
:class:`CommandLog` records the reactive-power commands a controller sends, for the oscillation
metric (:func:`reversals`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mvmpc.control.base import ControlAction, Controller
from mvmpc.network.control_setup import ControlSetup
from mvmpc.report.kpis import OUTSIDE_TOL_PU, integrate_abs, run_kpis
from mvmpc.scenarios.closed_loop import ClosedLoopResult
from mvmpc.signals import Measurement, Setpoints
from mvmpc.studies.strategies import CompareRun
from mvmpc.studies.strategy_context import OSC_WINDOW_S, SETTLE_S

__all__ = [
    "MV_BUSES",
    "OSC_HYSTERESIS",
    "OSC_LIMIT",
    "OSC_WINDOW_S",
    "OUTSIDE_TOL_PU",
    "Q_ENERGY_TIE_SHARE",
    "SETTLE_S",
    "CommandLog",
    "kpi_row",
    "reversals",
    "trapz",
]

OSC_HYSTERESIS = 1e-3
"""Reversal hysteresis of the oscillation metric (pf, or p.u. of rating for Q commands)."""
OSC_LIMIT = 3
"""A run oscillates when some DG's command reverses at least this often in the window."""
Q_ENERGY_TIE_SHARE = 0.01
"""The verdict's condition (d) counts two DG reactive energies as equal when they differ by less
than this share of the manipulated DGs' total rating held over the whole run
(``q_energy_tie_mvarh``): 1 % of rating is below the resolution of any DG's reactive-power command
(a pf command's step of 0.001 near pf 1 moves Q by 4.5 % of P), so a smaller difference is no
difference a DSO would pay for. Without it a net where no strategy ever leaves the band is decided
by a few thousandths of an Mvarh of AVR transients."""

MV_BUSES = tuple(f"N{i:02d}" for i in range(2, 33))
"""Buses whose voltages are assessed: the MV busbar and both feeders (N01 is the 132 kV bus)."""


class CommandLog:
    """Wraps a controller and logs the reactive-power commands it sends (for the oscillation
    metric): per step, DG → (kind, value) with kind ``"pf"`` or ``"q"`` (Mvar).

    Parameters
    ----------
    inner : Controller
        The controller whose commands are logged.
    """

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.name = inner.name
        self.sampling_time_s = inner.sampling_time_s
        self.t: list[float] = []
        self.setpoints: list[Setpoints] = []

    @property
    def counters(self) -> Any:
        return getattr(self.inner, "counters", None)

    def initialise(self, m0: Measurement) -> Setpoints:
        """The wrapped controller's initial setpoints.

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        return self.inner.initialise(m0)

    def step(self, m: Measurement) -> ControlAction:
        """The wrapped controller's action, logged.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.
        """
        act = self.inner.step(m)
        self.t.append(m.t_s)
        self.setpoints.append(act.setpoints)
        return act

    def voltage_references(self) -> Mapping[str, float]:
        return self.inner.voltage_references()

    def command_series(self, ratings: Mapping[str, float], t0: float,
                       ) -> dict[str, tuple[str, np.ndarray]]:
        """Per DG: (kind, values at the steps with ``t >= t0``), a held value where a step sent
        nothing for the DG; pf as is, Q in p.u. of rating. DGs never commanded are left out.

        Parameters
        ----------
        ratings : mapping of str to float
            Each DG's rating (MVA), the base of Q in p.u.
        t0 : float
            Only steps with ``t >= t0`` (s).
        """
        held: dict[str, tuple[str, float]] = {}
        series: dict[str, list[tuple[str, float]]] = {}
        for t, sp in zip(self.t, self.setpoints, strict=True):
            for d, v in sp.pf_ref.items():
                held[d] = ("pf", float(v))
            for d, v in sp.q_ref_mvar.items():
                held[d] = ("q", float(v) / ratings.get(d, 1.0))
            if t >= t0 - 1e-9:
                for d, kv in held.items():
                    series.setdefault(d, []).append(kv)
        out = {}
        for d, kv in series.items():
            kind = kv[-1][0]
            out[d] = (kind, np.array([v for k, v in kv if k == kind], dtype=float))
        return out


def reversals(x: Sequence[float] | np.ndarray, hysteresis: float = OSC_HYSTERESIS) -> int:
    """Direction reversals of a sampled signal, with hysteresis.

    The direction is set when the signal first moves more than ``hysteresis`` from its start; a
    reversal is counted each time it then moves more than ``hysteresis`` back from its running
    extremum. Non-finite samples are skipped.

    Parameters
    ----------
    x : sequence of float or ndarray
        The sampled signal.
    hysteresis : float, default :data:`OSC_HYSTERESIS`
        Minimum move counted (the signal's units).

    Examples
    --------
    >>> reversals([0, 1, 0, 1, 0], 0.5)
    3
    >>> reversals([0, 0.1, 0, 0.1], 0.5)
    0
    """
    v = np.asarray(x, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return 0
    direction = 0
    ext = lo = hi = float(v[0])
    n = 0
    for y in v[1:]:
        y = float(y)
        if direction == 0:
            lo, hi = min(lo, y), max(hi, y)
            if y - lo > hysteresis:
                direction, ext = 1, y
            elif hi - y > hysteresis:
                direction, ext = -1, y
        elif direction > 0:
            if y > ext:
                ext = y
            elif ext - y > hysteresis:
                direction, ext, n = -1, y, n + 1
        else:
            if y < ext:
                ext = y
            elif y - ext > hysteresis:
                direction, ext, n = 1, y, n + 1
    return n


def trapz(t: np.ndarray, y: np.ndarray) -> float:
    """Trapezoid integral of ``y`` over ``t``, non-finite samples left out (0 with < 2 left).

    Parameters
    ----------
    t : ndarray
        Sample times.
    y : ndarray
        Values at ``t``.
    """
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return 0.0
    t, y = t[ok], y[ok]
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def kpi_row(strategy: str, run: CompareRun, res: ClosedLoopResult, log: CommandLog,
            setup: ControlSetup, ratings: Mapping[str, float], *,
            buses: Sequence[str] | None = None) -> dict[str, Any]:
    """One ``compare.csv`` row; voltages assessed on ``buses`` (default :data:`MV_BUSES`).

    Parameters
    ----------
    strategy : str
        The strategy's name.
    run : CompareRun
        The run.
    res : ClosedLoopResult
        The run's result.
    log : CommandLog
        The commands the controller sent.
    setup : ControlSetup
        The control set-up (voltage band in p.u., controlled nodes, manipulated DGs).
    ratings : mapping of str to float
        Each DG's rating (MVA).
    buses : sequence of str, optional
        Buses whose voltages are assessed; default :data:`MV_BUSES`.
    """
    df = res.frame
    t = df["t_s"].to_numpy(dtype=float)
    row: dict[str, Any] = {
        "strategy": strategy, "run": run.name, "experiment": run.experiment, "hour": run.hour,
        "status": res.status, "error": res.error, "wall_s": res.wall_s,
        "fallbacks": res.n_fallbacks,
    }
    if t.size < 2:
        return row
    mv = [b for b in (MV_BUSES if buses is None else buses) if f"vm_pu:{b}" in df]
    # a user's bus names do not follow the benchmark's feeder numbering: one group (the
    # per-feeder KPIs are not part of compare.csv)
    fmap = None if buses is None else dict.fromkeys([*mv, *setup.controlled_nodes], 1)
    settle = run.settled_from_s
    k_all = run_kpis(df, setup, nodes=mv, feeder_map=fmap, settle_s=settle)
    k_ctrl = run_kpis(df, setup, feeder_map=fmap)
    vm = df[[f"vm_pu:{b}" for b in mv]].to_numpy(dtype=float)
    row.update({
        "violation_integral_pus": k_all["violation_integral_pus"],
        "violation_integral_ctrl_pus": k_ctrl["violation_integral_pus"],
        "time_outside_s": k_all["time_outside_beyond_tol_s"],
        "time_outside_strict_s": k_all["time_outside_total_s"],
        "max_violation_pu": k_all["max_violation_pu"],
        "max_violation_settled_pu": k_all["max_violation_after_settle_pu"],
        "settle_s": float(settle),
        "max_abs_dev_pu": float(np.nanmax(np.abs(vm - 1.0))),
        "v_max_pu": float(np.nanmax(vm)),
        "v_min_pu": float(np.nanmin(vm)),
        "n18_max_pu": float(df["vm_pu:N18"].max()) if "vm_pu:N18" in df else math.nan,
        "n18_final_pu": float(df["vm_pu:N18"].iloc[-1]) if "vm_pu:N18" in df else math.nan,
        "tap_operations": k_all["tap_operations"],
        "tap_operations_per_oltc": k_all.get("tap_operations_per_oltc"),
        "losses_mwh": trapz(t, df["losses_mw"].to_numpy(dtype=float)) / 3600.0,
        "dg_q_energy_mvarh": float(sum(integrate_abs(t, df[[
            c for c in df.columns if c.startswith("q_mvar:")]].to_numpy(dtype=float)))) / 3600.0,
    })
    has_eps = df[["eps1", "eps2"]].notna().to_numpy().any()
    row["slack_time_s"] = k_all["slack_time_s"] if has_eps else math.nan
    st = df["step_time_s"].dropna().to_numpy(dtype=float)
    row["step_time_median_us"] = float(np.median(st)) * 1e6 if st.size else math.nan
    window = run.window_s
    row["osc_window_s"] = float(window)
    rated = sum(float(ratings.get(d, 0.0)) for d in setup.manipulated_dgs)
    row["q_energy_tie_mvarh"] = Q_ENERGY_TIE_SHARE * rated * float(t[-1] - t[0]) / 3600.0
    series = log.command_series(ratings, float(t[-1]) - window)
    row["osc_reversals"] = max((reversals(v) for _, v in series.values()), default=0)
    row["pf_tv"] = float(sum(np.abs(np.diff(v)).sum() for k, v in series.values() if k == "pf"))
    return row
