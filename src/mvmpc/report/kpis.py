"""Key performance indicators of one run, from its recorded time series.

Input: a DataFrame in the column format of :mod:`mvmpc.scenarios.recorder` (``t_s``,
``vm_pu:<bus>``, ``q_mvar:<DG>``, ``tap_pos`` and, for closed-loop runs, ``eps1``, ``eps2``,
``qp_status``, ``qp_time_s``, ``v_ref:<node>``).

How signals are read between samples
------------------------------------
* Voltages, DG reactive powers and voltage references are **piecewise linear** between samples
  (linear interpolation of the samples). Every integral and duration over them is computed
  **exactly** for that signal: band crossings inside a sample interval are located by linear
  interpolation, so a ramp from 1.08 to 1.12 p.u. over 40 s spends exactly 20 s above 1.1 p.u. and
  contributes exactly 0.2 p.u.·s of violation. (The trapezoid rule on the samples would not be
  exact across a crossing.)
* The MPC slacks ``eps1``/``eps2`` are computed at control instants and held in between
  (**zero-order hold**): NaN samples between control instants take the last computed value; samples
  before the first control instant count as zero. A slack is "non-zero" when it exceeds
  :data:`SLACK_THRESHOLD_PU` (the OLTC logic's default threshold).
* ``qp_status`` / ``qp_time_s`` are counted on their non-NaN samples (one per QP solved).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from mvmpc.network import ControlSetup, control_setup

SLACK_THRESHOLD_PU = 1e-4
"""A slack above this (p.u.) counts as non-zero; the default threshold of the OLTC logic."""

OUTSIDE_TOL_PU = 1e-4
"""Excursions beyond the band smaller than this (p.u.; 2 V at 20 kV, the slack KPI's threshold)
do not count in the tolerant times outside (``time_outside_beyond_tol*_s`` here, compare's and
the day's ``time_outside_s``): a voltage an MPC holds *on* a bound sits there up to solver
round-off (1e-12 p.u.), which is not time outside, while the strict time counts it and moves
by hundreds of seconds when a computation's last bits change."""

TRACKING_WINDOW_S = 100.0
"""Length of the final window over which tracking of the voltage references is measured (s)."""

_NODE_RE = re.compile(r"^N(\d+)$")
_LV_RE = re.compile(r"^LV(\d)\.")


# --------------------------------------------------------------------------------------------
# feeder membership
# --------------------------------------------------------------------------------------------



def tap_columns(df: pd.DataFrame) -> dict[str, str]:
    """The per-OLTC tap columns of a recorded frame (``tap_pos:<transformer>``, a net with
    several OLTCs), by transformer name; empty with one OLTC (``tap_pos`` only)."""
    return {c.split(":", 1)[1]: c for c in df.columns if str(c).startswith("tap_pos:")}

def node_feeder(name: str, mapping: Mapping[str, int] | None = None) -> int:
    """Feeder of a benchmark bus: 0 for N01/N02 (HV side, busbar), 1 for N03..N18, 2 for N19..N32.

    The rule follows the benchmark's numbering (``benchmark_net(h).bus.feeder`` agrees; the tests
    check it). LV buses ``LV<f>.<nn>`` belong to feeder ``f``. ``mapping`` overrides the rule.
    """
    if mapping is not None and name in mapping:
        return int(mapping[name])
    m = _NODE_RE.match(name)
    if m:
        k = int(m.group(1))
        if k <= 2:
            return 0
        if k <= 18:
            return 1
        if k <= 32:
            return 2
    m = _LV_RE.match(name)
    if m:
        return int(m.group(1))
    raise ValueError(f"cannot tell the feeder of bus {name!r}; pass a mapping")


def nodes_by_feeder(
    nodes: Iterable[str], mapping: Mapping[str, int] | None = None
) -> dict[int, list[str]]:
    """Group node names by feeder, keeping their order."""
    out: dict[int, list[str]] = {}
    for n in nodes:
        out.setdefault(node_feeder(n, mapping), []).append(n)
    return out


# --------------------------------------------------------------------------------------------
# exact integrals of piecewise-linear signals
# --------------------------------------------------------------------------------------------


def _positive_part(t: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the piecewise-linear ``e(t)``, per sample interval: the integral of ``max(0, e)`` and the
    lengths of the prefix and suffix of the interval where ``e > 0``.

    On a linear segment ``{e > 0}`` is empty, the whole interval (reported as a prefix), a prefix
    or a suffix. Intervals with a non-finite endpoint contribute nothing. ``e`` may be 2-D, one
    signal per column (samples along axis 0): every column is computed as it would be alone,
    element by element, in one pass.
    """
    dt = np.diff(t)
    if e.ndim == 2:
        dt = dt[:, None]
    e0, e1 = e[:-1], e[1:]
    ok = np.isfinite(e0) & np.isfinite(e1)
    e0 = np.where(ok, e0, 0.0)
    e1 = np.where(ok, e1, 0.0)
    both = (e0 > 0) & (e1 > 0)
    down = (e0 > 0) & (e1 <= 0)  # positive at the start only
    up = (e0 <= 0) & (e1 > 0)  # positive at the end only
    with np.errstate(divide="ignore", invalid="ignore"):
        frac_down = np.where(down, e0 / (e0 - e1), 0.0)
        frac_up = np.where(up, e1 / (e1 - e0), 0.0)
    integral = np.where(both, 0.5 * (e0 + e1) * dt, 0.0)
    integral += np.where(down, 0.5 * e0 * frac_down * dt, 0.0)
    integral += np.where(up, 0.5 * e1 * frac_up * dt, 0.0)
    prefix = np.where(both, dt, frac_down * dt)
    suffix = frac_up * dt
    return integral, prefix, suffix


def _band_excursion(
    t: np.ndarray, v: np.ndarray, v_min: float, v_max: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sample interval: the integral of ``max(0, v - v_max, v_min - v)`` and the prefix/suffix
    lengths of the interval where ``v`` is outside ``[v_min, v_max]`` (exact, piecewise linear;
    ``v`` 1-D or one node per column)."""
    i_hi, p_hi, s_hi = _positive_part(t, v - v_max)
    i_lo, p_lo, s_lo = _positive_part(t, v_min - v)
    return i_hi + i_lo, np.maximum(p_hi, p_lo), np.maximum(s_hi, s_lo)


def _column_sums(a: np.ndarray) -> np.ndarray:
    """Per column, the sum numpy gives for that column alone (a contiguous 1-D sum, pairwise;
    ``a.sum(axis=0)`` adds row after row and may differ in the last bits)."""
    return np.ascontiguousarray(a.T).sum(axis=1)


def integrate_abs(t: np.ndarray, y: np.ndarray) -> float | np.ndarray:
    """Exact ``∫ |y| dt`` of the piecewise-linear interpolation of the samples ``y(t)``.

    ``y`` 1-D gives a float; 2-D (one signal per column) gives one value per column, each
    the float its column alone would give, bit for bit.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if y.ndim == 2:
        if t.size < 2:
            return np.zeros(y.shape[1])
        return _column_sums(_positive_part(t, y)[0]) + _column_sums(_positive_part(t, -y)[0])
    if t.size < 2:
        return 0.0
    return float(_positive_part(t, y)[0].sum() + _positive_part(t, -y)[0].sum())


def _clip_from(t: np.ndarray, y: np.ndarray, t0: float) -> tuple[np.ndarray, np.ndarray]:
    """The samples of ``y(t)`` on ``[t0, t_end]``, with the linearly interpolated value at ``t0``
    prepended when ``t0`` falls between samples. ``y`` may be 2-D (samples along axis 0)."""
    if t0 <= t[0]:
        return t, y
    k = int(np.searchsorted(t, t0, side="left"))
    if k >= t.size:
        return t[:0], y[:0]
    if t[k] == t0:
        return t[k:], y[k:]
    w = (t0 - t[k - 1]) / (t[k] - t[k - 1])
    y0 = y[k - 1] + w * (y[k] - y[k - 1])
    return np.concatenate(([t0], t[k:])), np.concatenate((y0[None, ...], y[k:]), axis=0)


def _outside_stats(t: np.ndarray, vm: np.ndarray, v_min: float, v_max: float,
                   groups: Sequence[Sequence[int]] = ()) -> tuple[np.ndarray, float, np.ndarray,
                                                                  list[float]]:
    """Per node time outside the band, total time with any node outside, per node violation
    integral, and the total time of each group of columns in ``groups``. ``vm`` has one column
    per node."""
    n = vm.shape[1]
    if t.size < 2 or n == 0:
        return np.zeros(n), 0.0, np.zeros(n), [0.0] * len(groups)
    dt = np.diff(t)
    # C order, whatever the frame gave: the sums over samples below add row after row, as
    # they always have (an F-ordered array would be summed pairwise: other last bits)
    integ, pre, suf = _band_excursion(t, np.ascontiguousarray(vm), v_min, v_max)
    per_node_time = np.minimum(dt[:, None], pre + suf).sum(axis=0)

    def union(cols: Any) -> float:
        # on each interval the outside set of every node is a prefix and/or a suffix
        p, s = pre[:, cols], suf[:, cols]
        return float(np.minimum(dt, p.max(axis=1) + s.max(axis=1)).sum())

    total_time = union(slice(None))
    return per_node_time, total_time, integ.sum(axis=0), [union(list(g)) for g in groups]


def _max_violation(vm: np.ndarray, v_min: float, v_max: float) -> np.ndarray:
    """Per node maximum of ``max(0, v - v_max, v_min - v)`` (attained at a sample)."""
    if vm.shape[0] == 0:
        return np.full(vm.shape[1], np.nan)
    dev = np.maximum(np.maximum(vm - v_max, v_min - vm), 0.0)
    return np.nanmax(np.where(np.isfinite(vm), dev, np.nan), axis=0)


# --------------------------------------------------------------------------------------------
# the KPIs
# --------------------------------------------------------------------------------------------


def _plain(x: Any) -> Any:
    """Recursively turn numpy scalars into Python ones and NaN/inf into None."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def _held(s: pd.Series) -> np.ndarray:
    """Zero-order hold of a sampled-at-control-instants channel (leading NaN -> 0)."""
    return s.astype(float).ffill().fillna(0.0).to_numpy()


def _time_where(t: np.ndarray, flag: np.ndarray) -> float:
    """Duration where a zero-order-held boolean sampled at ``t`` is true (value held forward)."""
    if t.size < 2:
        return 0.0
    return float(np.diff(t)[flag[:-1]].sum())


def _voltage_kpis(t: NDArray[np.float64], vm: NDArray[np.float64], nodes_: list[str],
                  settle_s: float, v_min: float, v_max: float,
                  feeder_map: Mapping[str, int] | None) -> dict[str, Any]:
    """Voltage KPIs per node and in total, over the whole run and after ``settle_s``."""
    out: dict[str, Any] = {}
    ts, vs = _clip_from(t, vm, settle_s)
    if ts.size:
        out["v_min_after_settle_pu"] = dict(zip(nodes_, np.nanmin(vs, axis=0), strict=True))
        out["v_max_after_settle_pu"] = dict(zip(nodes_, np.nanmax(vs, axis=0), strict=True))
    else:
        out["v_min_after_settle_pu"] = dict.fromkeys(nodes_)
        out["v_max_after_settle_pu"] = dict.fromkeys(nodes_)

    groups = sorted(nodes_by_feeder(nodes_, feeder_map).items())
    cols = [[nodes_.index(n) for n in ns] for _f, ns in groups]
    for suffix, (tt, vv) in (("", (t, vm)), ("_after_settle", (ts, vs))):
        per_node, total, integ, per_group = _outside_stats(tt, vv, v_min, v_max, cols)
        out[f"time_outside{suffix}_s"] = dict(zip(nodes_, per_node, strict=True))
        out[f"time_outside_total{suffix}_s"] = total
        out[f"time_outside_per_feeder{suffix}_s"] = {
            f"feeder{f}": tf for (f, _ns), tf in zip(groups, per_group, strict=True)
        }
        out[f"violation_integral{suffix}_pus"] = float(integ.sum())
        out[f"time_outside_beyond_tol{suffix}_s"] = _outside_stats(
            tt, vv, v_min - OUTSIDE_TOL_PU, v_max + OUTSIDE_TOL_PU)[1]
        if suffix == "":
            out["violation_integral_per_node_pus"] = dict(zip(nodes_, integ, strict=True))
        mv = _max_violation(vv, v_min, v_max)
        out[f"max_violation{suffix}_pu"] = float(np.nanmax(mv)) if np.isfinite(mv).any() else None
        if suffix == "":
            out["max_violation_per_node_pu"] = dict(zip(nodes_, mv, strict=True))
    return out


def _slack_kpis(t: NDArray[np.float64], df: pd.DataFrame,
                slack_threshold_pu: float) -> dict[str, Any]:
    """The MPC's slacks: time with a slack above the threshold, their maxima."""
    out: dict[str, Any] = {}
    out["slack_threshold_pu"] = float(slack_threshold_pu)
    eps_cols = [c for c in ("eps1", "eps2") if c in df]
    if eps_cols:
        held = np.column_stack([_held(df[c]) for c in eps_cols])
        out["slack_time_s"] = _time_where(t, (held > slack_threshold_pu).any(axis=1))
        for c in ("eps1", "eps2"):
            has = c in df and df[c].notna().any()
            out[f"{c}_max_pu"] = float(np.nanmax(df[c])) if has else None
    else:
        out["slack_time_s"] = out["eps1_max_pu"] = out["eps2_max_pu"] = None
    return out


def _tap_kpis(df: pd.DataFrame) -> dict[str, Any]:
    """Tap operations and positions (every OLTC's, with several)."""
    out: dict[str, Any] = {}
    if "tap_pos" in df and df["tap_pos"].notna().any():
        tap = np.rint(df["tap_pos"].dropna().to_numpy(dtype=float)).astype(int)
        d = np.diff(tap)
        out["tap_operations"] = int(np.count_nonzero(d))
        out["tap_steps"] = int(np.abs(d).sum())
        out["tap_min"] = int(tap.min())
        out["tap_max"] = int(tap.max())
        out["tap_final"] = int(tap[-1])
        per = tap_columns(df)
        if per:  # several OLTCs: every substation's taps count
            ops: dict[str, int] = {}
            steps = 0
            for name, col in per.items():
                x = np.rint(df[col].dropna().to_numpy(dtype=float)).astype(int)
                dx = np.diff(x)
                ops[name] = int(np.count_nonzero(dx))
                steps += int(np.abs(dx).sum())
            out["tap_operations"] = int(sum(ops.values()))
            out["tap_steps"] = steps
            out["tap_operations_per_oltc"] = ops
    else:
        for k in ("tap_operations", "tap_steps", "tap_min", "tap_max", "tap_final"):
            out[k] = None
    return out


def _qp_kpis(df: pd.DataFrame) -> dict[str, Any]:
    """QP solve times, solves and failures."""
    out: dict[str, Any] = {}
    if "qp_time_s" in df and df["qp_time_s"].notna().any():
        qt = df["qp_time_s"].dropna().to_numpy(dtype=float)
        out["qp_time_median_s"] = float(np.median(qt))
        out["qp_time_max_s"] = float(qt.max())
    else:
        out["qp_time_median_s"] = out["qp_time_max_s"] = None
    if "qp_status" in df:
        qs = df["qp_status"].dropna().to_numpy(dtype=float)
        out["qp_solves"] = int(qs.size)
        out["qp_failures"] = int(np.count_nonzero(qs != 0))
    else:
        out["qp_solves"] = out["qp_failures"] = None
    return out


def _reactive_energy_kpis(t: NDArray[np.float64], df: pd.DataFrame,
                          setup: ControlSetup) -> dict[str, Any]:
    """The manipulated DGs' reactive energy |Q| dt (Mvarh), total and per DG."""
    out: dict[str, Any] = {}
    dgs = [d for d in setup.manipulated_dgs if f"q_mvar:{d}" in df]
    if dgs:
        q = df[[f"q_mvar:{d}" for d in dgs]].to_numpy(dtype=float)
        per_dg = dict(zip(dgs, integrate_abs(t, q) / 3600.0, strict=True))
        out["dg_reactive_energy_mvarh"] = float(sum(per_dg.values()))
        out["dg_reactive_energy_per_dg_mvarh"] = per_dg
    else:
        out["dg_reactive_energy_mvarh"] = out["dg_reactive_energy_per_dg_mvarh"] = None
    return out


def _tracking_kpis(t: NDArray[np.float64], df: pd.DataFrame, nodes_: list[str], t_end: float,
                   tracking_window_s: float) -> dict[str, Any]:
    """Mean absolute deviation from the OPF references over the last ``tracking_window_s``."""
    out: dict[str, Any] = {}
    out["tracking_window_s"] = float(tracking_window_s)
    ref_nodes = [n for n in nodes_ if f"v_ref:{n}" in df]
    if ref_nodes and t.size >= 2:
        t0 = max(float(t[0]), t_end - tracking_window_s)
        dev = (df[[f"vm_pu:{n}" for n in ref_nodes]].to_numpy(dtype=float)
               - df[[f"v_ref:{n}" for n in ref_nodes]].to_numpy(dtype=float))
        tw, dw = _clip_from(t, dev, t0)
        span = tw[-1] - tw[0] if tw.size >= 2 else 0.0
        if span > 0:
            mad = dict(zip(ref_nodes, integrate_abs(tw, dw) / span, strict=True))
        else:  # a single sample in the window
            mad = {n: float(abs(dw[-1, j])) for j, n in enumerate(ref_nodes)}
        out["tracking_mad_pu"] = mad
        out["tracking_mad_mean_pu"] = float(np.mean(list(mad.values())))
    else:
        out["tracking_mad_pu"] = out["tracking_mad_mean_pu"] = None
    return out


def run_kpis(
    df: pd.DataFrame,
    setup: ControlSetup | None = None,
    *,
    settle_s: float = 60.0,
    nodes: Sequence[str] | None = None,
    slack_threshold_pu: float = SLACK_THRESHOLD_PU,
    tracking_window_s: float = TRACKING_WINDOW_S,
    feeder_map: Mapping[str, int] | None = None,
) -> dict[str, Any]:
    """KPIs of one run (JSON-serialisable: plain floats/ints/None, dicts keyed by name).

    Parameters
    ----------
    df : DataFrame
        One run in the recorder's column format (``t_s`` increasing).
    setup : ControlSetup, optional
        Controlled nodes, manipulated DGs and voltage band; default :func:`control_setup`.
    settle_s : float
        Start of the "settled" part of the run: the ``*_after_settle`` KPIs (and the per node min
        and max) cover ``[settle_s, t_end]``; the others cover the whole run.
    nodes : sequence of str, optional
        Nodes to assess instead of ``setup.controlled_nodes``.
    slack_threshold_pu : float
        A slack above this counts as non-zero.
    tracking_window_s : float
        Tracking of ``v_ref:<node>`` is measured over the last ``tracking_window_s`` seconds.
    feeder_map : mapping, optional
        Feeder of each node, overriding :func:`node_feeder`.

    Returns
    -------
    dict
        ``t_end_s``, ``settle_s``, ``v_min_pu``, ``v_max_pu``, ``nodes``;
        ``v_min_after_settle_pu`` / ``v_max_after_settle_pu`` ({node: p.u.});
        ``time_outside_s`` ({node: s}), ``time_outside_total_s`` (any node outside, s),
        ``time_outside_per_feeder_s`` ({"feeder1": s, ...}) and the same ``*_after_settle``;
        ``time_outside_beyond_tol_s`` and ``time_outside_beyond_tol_after_settle_s`` (any node
        outside by more than :data:`OUTSIDE_TOL_PU`, s: the time outside that round-off does not
        move);
        ``violation_integral_pus`` (∫ Σ_nodes max(0, v − v_max, v_min − v) dt, p.u.·s, exact for
        the piecewise-linear signal), ``violation_integral_per_node_pus``,
        ``violation_integral_after_settle_pus``; ``max_violation_pu`` (largest distance outside the
        band, 0 if always inside), ``max_violation_per_node_pu``, ``max_violation_after_settle_pu``;
        ``slack_time_s`` (time with eps1 or eps2 > threshold), ``eps1_max_pu``, ``eps2_max_pu``,
        ``slack_threshold_pu``; ``tap_operations`` (number of changes of ``tap_pos``; with
        several OLTCs of every ``tap_pos:<transformer>`` column together, and
        ``tap_operations_per_oltc``), ``tap_steps`` (Σ|Δtap|), ``tap_min``, ``tap_max``,
        ``tap_final`` (of ``tap_pos``, the first OLTC); ``qp_solves``,
        ``qp_time_median_s``, ``qp_time_max_s``, ``qp_failures`` (count of ``qp_status != 0``);
        ``dg_reactive_energy_mvarh`` (∫ Σ|q| dt over the manipulated DGs, Mvarh) and
        ``dg_reactive_energy_per_dg_mvarh``; ``tracking_window_s``, ``tracking_mad_pu``
        ({node: time-averaged |v − v_ref| over the final window}), ``tracking_mad_mean_pu``.
        Channels a frame lacks (open-loop runs: no ``eps*``, ``qp_*``, ``v_ref:*``) give None.
    """
    setup = setup or control_setup()
    v_min, v_max = float(setup.v_min_pu), float(setup.v_max_pu)
    if "t_s" not in df:
        raise KeyError("the frame has no 't_s' column")
    t = df["t_s"].to_numpy(dtype=float)
    if t.size and np.any(np.diff(t) <= 0):
        raise ValueError("'t_s' must be strictly increasing")
    wanted = list(nodes) if nodes is not None else list(setup.controlled_nodes)
    nodes_ = [n for n in wanted if f"vm_pu:{n}" in df]
    if not nodes_:
        raise KeyError(f"none of the nodes {wanted} has a 'vm_pu:<node>' column")
    vm = df[[f"vm_pu:{n}" for n in nodes_]].to_numpy(dtype=float)
    t_end = float(t[-1]) if t.size else float("nan")

    out: dict[str, Any] = {
        "t_end_s": t_end,
        "settle_s": float(settle_s),
        "v_min_pu": v_min,
        "v_max_pu": v_max,
        "nodes": nodes_,
        "missing_nodes": [n for n in wanted if n not in nodes_],
    }

    # --- voltages ------------------------------------------------------------------------
    out.update(_voltage_kpis(t, vm, nodes_, settle_s, v_min, v_max, feeder_map))
    # --- slacks --------------------------------------------------------------------------
    out.update(_slack_kpis(t, df, slack_threshold_pu))
    # --- OLTC ----------------------------------------------------------------------------
    out.update(_tap_kpis(df))
    # --- QP ------------------------------------------------------------------------------
    out.update(_qp_kpis(df))
    # --- DG reactive energy --------------------------------------------------------------
    out.update(_reactive_energy_kpis(t, df, setup))
    # --- tracking of the OPF references --------------------------------------------------
    out.update(_tracking_kpis(t, df, nodes_, t_end, tracking_window_s))

    return _plain(out)


def kpi_table(runs: Mapping[str, Mapping[str, Any]]) -> pd.DataFrame:
    """The scalar KPIs of several runs side by side (one row per run, one column per KPI)."""
    rows = {name: {k: v for k, v in k_.items() if not isinstance(v, dict | list)}
            for name, k_ in runs.items()}
    return pd.DataFrame.from_dict(rows, orient="index")


def write_kpis_json(kpis: Mapping[str, Any], path: str | Path) -> Path:
    """Write KPIs (of one run or a ``{run: kpis}`` mapping) as indented JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_plain(dict(kpis)), indent=2, allow_nan=False) + "\n")
    return path
