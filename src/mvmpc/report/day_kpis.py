"""KPIs of a 24-hour closed loop (``mvmpc day``), from its uniform 2-s recording.

Definitions (all MV buses N02-N32, band 0.9-1.1 p.u.): ``time_outside_s`` (samples with some MV
bus outside the band by more than :data:`OUTSIDE_TOL_PU`, each counting one 2-s interval;
``time_outside_strict_s`` without the tolerance), ``violation_energy_pus`` (trapezoid of
``sum_buses max(0, V - 1.1, 0.9 - V)``, p.u.·s), ``max_violation_pu`` (and
``max_violation_settled_pu``, after the first :data:`SETTLE_S` = 600 s: every strategy starts
from unity power factor at t = 0), ``v_max_pu`` / ``v_min_pu`` and where and when,
``tap_operations``, ``dg_q_energy_mvarh`` (``∫ sum_DG |Q| dt``), ``losses_mwh``,
``slack_time_s`` (MPC slack above :data:`SLACK_THRESHOLD_PU`), ``fallbacks`` (QP results not
used), ``wall_s`` and ``steps_per_s`` (:data:`KPI_COLUMNS`, the columns of ``day_kpis.csv``).
The day itself: :mod:`mvmpc.studies.day`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.network import control_setup
from mvmpc.network.control_setup import ControlSetup
from mvmpc.report.kpis import OUTSIDE_TOL_PU

__all__ = ["KPI_COLUMNS", "MV_BUSES", "OUTSIDE_TOL_PU", "SETTLE_S", "SLACK_THRESHOLD_PU",
           "day_kpis", "outside_by_hour", "tap_columns"]

SETTLE_S = 600.0
"""Start-up excluded from ``max_violation_settled_pu`` (s)."""

SLACK_THRESHOLD_PU = 1e-4
"""A slack above this (p.u.) counts as non-zero (the OLTC logic's threshold)."""

MV_BUSES = tuple(f"N{i:02d}" for i in range(2, 33))
"""Buses whose voltages are assessed (N01 is the 132 kV bus)."""


KPI_COLUMNS: tuple[str, ...] = (
    "strategy", "status", "time_outside_s", "time_outside_strict_s", "violation_energy_pus",
    "max_violation_pu", "max_violation_settled_pu", "v_max_pu", "v_max_bus", "v_max_hour",
    "v_min_pu", "v_min_bus", "v_min_hour", "tap_operations", "dg_q_energy_mvarh",
    "dg_q_energy_manip_mvarh", "losses_mwh", "slack_time_s", "fallbacks", "n_steps", "wall_s",
    "steps_per_s", "error",
)
"""Columns of ``day_kpis.csv``, in order (definitions: this module's docstring)."""


def tap_columns(frame: pd.DataFrame) -> list[str]:
    """The tap columns of a recorded day: ``tap_pos``, or every OLTC's ``tap_pos:<name>`` on a
    net with several.

    Parameters
    ----------
    frame : pandas.DataFrame
        The day's recording.
    """
    per = [c for c in frame.columns if str(c).startswith("tap_pos:")]
    return per or ["tap_pos"]



def _trapz(t: np.ndarray, y: np.ndarray) -> float:
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def day_kpis(frame: pd.DataFrame, setup: ControlSetup | None = None,
             buses: Sequence[str] = MV_BUSES, settle_s: float = SETTLE_S) -> dict[str, Any]:
    """KPIs of a day's recording (definitions in the module docstring).

    Parameters
    ----------
    frame : DataFrame
        Recorder columns (``t_s``, ``vm_pu:<bus>``, ``q_mvar:<DG>``, ``tap_pos``, ``losses_mw``,
        ``eps1``/``eps2``); ``hour`` if present gives the time of day of the extremes.
    setup : ControlSetup, optional
        The band and the manipulated DGs.
    buses : sequence of str
        Buses assessed (those present in the frame).
    settle_s : float
        ``max_violation_settled_pu`` ignores the samples before this time (s): every strategy
        starts from the uncontrolled state (unity power factor) at t = 0.
    """
    setup = setup or control_setup()
    t = frame["t_s"].to_numpy(dtype=float)
    out: dict[str, Any] = {}
    if t.size < 2:
        return out
    mv = [b for b in buses if f"vm_pu:{b}" in frame]
    vm = frame[[f"vm_pu:{b}" for b in mv]].to_numpy(dtype=float)
    lo, hi = float(setup.v_min_pu), float(setup.v_max_pu)
    exc = np.maximum(0.0, np.maximum(vm - hi, lo - vm))
    worst = exc.max(axis=1)
    dt = np.diff(t)
    hour = frame["hour"].to_numpy(dtype=float) if "hour" in frame else t / 3600.0
    i_max = np.unravel_index(int(np.argmax(vm)), vm.shape)
    i_min = np.unravel_index(int(np.argmin(vm)), vm.shape)
    q_cols = [c for c in frame.columns if c.startswith("q_mvar:")]
    q_abs = np.abs(frame[q_cols].to_numpy(dtype=float)) if q_cols else np.zeros((t.size, 0))
    manip = [q_cols.index(f"q_mvar:{d}") for d in setup.manipulated_dgs
             if f"q_mvar:{d}" in q_cols]
    out.update({
        "time_outside_s": float(dt[worst[:-1] > OUTSIDE_TOL_PU].sum()),
        "time_outside_strict_s": float(dt[worst[:-1] > 0].sum()),
        "violation_energy_pus": _trapz(t, exc.sum(axis=1)),
        "max_violation_pu": float(worst.max()),
        "max_violation_settled_pu": float(worst[t >= settle_s].max(initial=0.0)),
        "v_max_pu": float(vm[i_max]), "v_max_bus": mv[i_max[1]],
        "v_max_hour": float(hour[i_max[0]]),
        "v_min_pu": float(vm[i_min]), "v_min_bus": mv[i_min[1]],
        "v_min_hour": float(hour[i_min[0]]),
        "tap_operations": int(sum(np.abs(np.diff(frame[c].to_numpy())).sum()
                                  for c in tap_columns(frame))),
        "dg_q_energy_mvarh": _trapz(t, q_abs.sum(axis=1)) / 3600.0,
        "dg_q_energy_manip_mvarh": _trapz(t, q_abs[:, manip].sum(axis=1)) / 3600.0,
        "losses_mwh": (_trapz(t, frame["losses_mw"].to_numpy(dtype=float)) / 3600.0
                       if "losses_mw" in frame else math.nan),
    })
    eps = [c for c in ("eps1", "eps2") if c in frame]
    e = frame[eps].to_numpy(dtype=float) if eps else np.zeros((t.size, 0))
    if e.size and np.isfinite(e).any():
        # zero-order hold of the slacks between control instants
        held = pd.DataFrame(e).ffill().fillna(0.0).to_numpy().max(axis=1)
        out["slack_time_s"] = float(dt[held[:-1] > SLACK_THRESHOLD_PU].sum())
    else:
        out["slack_time_s"] = math.nan
    return out


def outside_by_hour(frame: pd.DataFrame, setup: ControlSetup | None = None,
                    buses: Sequence[str] = MV_BUSES) -> list[float]:
    """Seconds with some assessed bus outside the band (beyond 1e-4 p.u.) in each hour of the
    day.

    Parameters
    ----------
    frame : DataFrame
        The recording (``t_s``, ``vm_pu:<bus>``; ``hour`` if present).
    setup : ControlSetup, optional
        Its band (p.u.); default the benchmark's.
    buses : sequence of str
        Buses assessed (those present in the frame).
    """
    setup = setup or control_setup()
    mv = [f"vm_pu:{b}" for b in buses if f"vm_pu:{b}" in frame]
    vm = frame[mv].to_numpy(dtype=float)
    worst = np.maximum(0.0, np.maximum(vm - setup.v_max_pu, setup.v_min_pu - vm)).max(axis=1)
    t = frame["t_s"].to_numpy(dtype=float)
    hour = frame["hour"].to_numpy(dtype=float) if "hour" in frame else t / 3600.0
    dt = np.diff(t)
    flag = worst[:-1] > OUTSIDE_TOL_PU
    return np.bincount(np.floor(hour[:-1]).astype(int) % 24, weights=dt * flag,
                       minlength=24).tolist()
