"""A day of load and generation on the controller's 2-s grid, built from the paper's four hours.

The paper gives the benchmark at four operating points only (Tables 2 and 8: 1am, 7am, 1pm, 7pm).
:func:`build_day_profile` turns them into dense exogenous inputs for a day-long closed loop:

* **Loads**: per load a P and a Q multiplier (-) on its *reference*, the largest of its four
  hourly values (P and Q separately), so every multiplier lies in [0, 1] before noise and a load
  that is off at some hour (the public-lighting loads N11 and N23 at 7am and 1pm) needs no special
  case.
* **DGs**: per DG the available active power (MW), clipped to its Table 2 nominal power.

Interpolation
-------------
Periodic PCHIP (piecewise cubic Hermite, Fritsch-Carlson slopes) through the hourly values at
1, 7, 13 and 19 h, wrapped over 24 h (:func:`periodic_pchip`): it passes through the four values
exactly, is C1, and never overshoots (between two knots it stays between their values), so no
load or DG ever leaves the range of its hourly values; a linear interpolation would have kinks at
the knots, a cubic spline overshoots (negative PV power, loads above their peak).

The photovoltaic DGs (Table 2: DG3, DG4 are "PV") get one extra knot, zero at
:attr:`DayProfileConfig.pv_sunrise_h` (5:00 by default): Table 2 has them at 0 at 1am and 7pm but
at 49 % of nominal at 7am, and without the knot PCHIP would produce PV power from 1am on. The
paper's day is a summer one (PV at half power at 7am), and in central Italy the summer sun rises
around 5:30 local time (4:30 solar time), hence 5:00. Between 19:00 and the sunrise knot PCHIP
gives exactly 0 (flat segments stay flat).

Noise (all seeded; :attr:`DayProfileConfig.seed`)
-------------------------------------------------
* **Cloud transients on the PV DGs** (:func:`cloud_events`, :func:`cloud_index`): cloud passages
  arrive as a Poisson process, :attr:`~DayProfileConfig.cloud_rate_per_h` per hour (3 by
  default: a broken-cloud day), independently for DG3 and DG4 (they are on different feeders,
  kilometres apart, much farther than a cumulus shadow, ~1 km). Each passage has a depth ``d``
  (fraction of the output lost, uniform in ``cloud_depth``, 0.3-0.7: the clear-sky index of a
  thick cumulus shadow is 0.3-0.5), a duration uniform in ``cloud_duration_s`` (1-10 min) and
  linear edges (ramps) uniform in ``cloud_ramp_s`` (10-40 s: a shadow edge crossing a multi-MW
  plant of 0.5-1 km at 10-20 m/s), trapezoidal in time. Overlapping passages multiply:
  ``k(t) = prod_i (1 - d_i s_i(t))``, PV power = clear-sky PCHIP x ``k``. These are the fastest and
  largest exogenous moves of a real day, which is why they are modelled explicitly.
* **Load noise** (:func:`ou_noise`): each load's multipliers times ``1 + x(t)`` with ``x`` an
  Ornstein-Uhlenbeck process, standard deviation ``load_sigma`` (2 %) and correlation time
  ``load_tau_s`` (5 min), the same ``x`` on P and Q (a load's power factor does not flicker),
  independent between loads (each is an aggregate of many customers).
* **Wind noise** on the aeolic DGs (DG6-DG8): ``1 + x(t)``, Ornstein-Uhlenbeck, ``wind_sigma``
  (5 %) and ``wind_tau_s`` (2 min), independent per farm: turbulence of a wind farm's aggregate
  output on the minutes scale. Clipped to [0, nominal].
* The turbogas DGs (DG1, DG2, DG5) are dispatchable: no noise.

The noise processes start from their stationary distribution (no start-up transient). Every
random stream is spawned from one :class:`numpy.random.SeedSequence` (``seed``), one stream per
noise kind, so a change to one kind's settings does not change the others' draws.

Profiles are data: :class:`DayProfile` holds numpy arrays (validated at construction) and is
exported at the edge with :meth:`DayProfile.to_frame` / :meth:`DayProfile.to_csv`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import PchipInterpolator
from scipy.signal import lfilter

from mvmpc.network.tables import HOURS, read_table

__all__ = [
    "HOUR_OF_DAY",
    "DayProfile",
    "DayProfileConfig",
    "build_day_profile",
    "cloud_events",
    "cloud_index",
    "hourly_points",
    "ou_noise",
    "periodic_pchip",
    "periodic_pchip_interpolator",
]

HOUR_OF_DAY: dict[str, float] = {"1am": 1.0, "7am": 7.0, "1pm": 13.0, "7pm": 19.0}
"""Time of day (h) of the paper's operating points."""

PERIOD_H = 24.0


# --------------------------------------------------------------------------------------------
# interpolation
# --------------------------------------------------------------------------------------------


def periodic_pchip(knots_h: ArrayLike, values: ArrayLike, t_h: ArrayLike,
                   period_h: float = PERIOD_H) -> NDArray[np.float64]:
    """Periodic PCHIP interpolation of ``values`` at ``knots_h``, evaluated at ``t_h``.

    Parameters
    ----------
    knots_h : array_like, shape (k,)
        Strictly increasing knot times within one period, ``0 <= knot < period_h`` (h), k >= 2.
    values : array_like, shape (k,) or (k, m)
        Values at the knots (finite), one column per signal.
    t_h : array_like, shape (n,)
        Evaluation times (h), any real values (wrapped into the period).
    period_h : float
        Period (h).

    Returns
    -------
    numpy.ndarray, shape (n,) or (n, m)
        Exactly the knot values at the knots; between two knots monotone and within their values.

    Raises
    ------
    ValueError
        For knots not strictly increasing or outside the period, non-finite values, or shapes that
        do not match.

    Notes
    -----
    Periodicity: the knots are repeated one period before and after, so the PCHIP slopes at the
    first and last knot of the day see their neighbours across midnight.
    """
    k = np.asarray(knots_h, dtype=float)
    y = np.asarray(values, dtype=float)
    t = np.asarray(t_h, dtype=float)
    if not (math.isfinite(period_h) and period_h > 0):
        raise ValueError(f"period_h must be a positive number of hours, got {period_h}")
    if k.ndim != 1 or k.size < 2:
        raise ValueError(f"knots_h must be a 1-D array of at least 2 times, got shape {k.shape}")
    if not np.all(np.isfinite(k)) or np.any(np.diff(k) <= 0) or k[0] < 0 or k[-1] >= period_h:
        raise ValueError(f"knots_h must be strictly increasing within [0, {period_h}) h, got {k}")
    if y.shape[0] != k.size or y.ndim not in (1, 2):
        raise ValueError(f"values must have shape ({k.size},) or ({k.size}, m), got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("values must be finite (no NaN or inf)")
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise ValueError("t_h must be a 1-D array of finite times (h)")
    return periodic_pchip_interpolator(k, y, period_h)(t)


def periodic_pchip_interpolator(knots_h: ArrayLike, values: ArrayLike,
                                period_h: float = PERIOD_H) -> Callable[[ArrayLike], np.ndarray]:
    """The interpolant of :func:`periodic_pchip` as a callable ``f(t_h)`` (built once).

    Knots and values are not validated here; :func:`periodic_pchip` does.

    Parameters
    ----------
    knots_h : array_like
        Knot times (h) within one period.
    values : array_like
        Values at the knots.
    period_h : float, default :data:`PERIOD_H`
        Period (h).
    """
    k = np.asarray(knots_h, dtype=float)
    y = np.asarray(values, dtype=float)
    kk = np.concatenate([k - period_h, k, k + period_h])
    yy = np.concatenate([y, y, y], axis=0)
    f = PchipInterpolator(kk, yy, axis=0, extrapolate=False)

    def at(t_h: ArrayLike) -> np.ndarray:
        return np.asarray(f(np.mod(np.asarray(t_h, dtype=float), period_h)), dtype=float)

    return at


# --------------------------------------------------------------------------------------------
# noise
# --------------------------------------------------------------------------------------------


def ou_noise(rng: np.random.Generator, n: int, dt_s: float, tau_s: float, sigma: float,
             size: int) -> NDArray[np.float64]:
    """``size`` independent stationary Ornstein-Uhlenbeck processes sampled every ``dt_s``.

    Exact discretisation ``x[k+1] = a x[k] + sigma sqrt(1 - a^2) w[k]``, ``a = exp(-dt/tau)``,
    ``w`` standard normal, ``x[0] ~ N(0, sigma^2)``: mean 0, standard deviation ``sigma``,
    autocorrelation ``exp(-lag/tau)`` at every sample.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    n : int
        Number of samples.
    dt_s : float
        Sampling interval (s).
    tau_s : float
        Correlation time (s).
    sigma : float
        Stationary standard deviation.
    size : int
        Number of independent processes.

    Returns
    -------
    numpy.ndarray, shape (n, size)
    """
    if n < 1 or size < 0:
        raise ValueError(f"need n >= 1 and size >= 0, got n={n}, size={size}")
    for name, v in (("dt_s", dt_s), ("tau_s", tau_s)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number of seconds, got {v}")
    if not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be finite and >= 0, got {sigma}")
    a = math.exp(-dt_s / tau_s)
    x0 = rng.standard_normal(size) * sigma
    w = rng.standard_normal((n, size)) * (sigma * math.sqrt(1.0 - a * a))
    if n == 1:
        return x0[None, :]
    # x[k] = a x[k-1] + w[k] for k >= 1, x[0] = x0: a first-order recursive filter
    w[0] = x0
    return lfilter([1.0], [1.0, -a], w, axis=0)


@dataclass(frozen=True)
class CloudEvents:
    """Cloud passages over one PV plant.

    Attributes
    ----------
    start_s, duration_s, ramp_s : numpy.ndarray
        Start (s from the profile's t = 0), total duration and edge (ramp) time of each passage.
    depth : numpy.ndarray
        Fraction of the output lost at full shadow (-).
    """

    start_s: NDArray[np.float64]
    duration_s: NDArray[np.float64]
    ramp_s: NDArray[np.float64]
    depth: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.start_s.size)


def cloud_events(rng: np.random.Generator, horizon_s: float, rate_per_h: float,
                 depth: tuple[float, float], duration_s: tuple[float, float],
                 ramp_s: tuple[float, float]) -> CloudEvents:
    """Draw the cloud passages of one PV plant over ``[0, horizon_s)``.

    Count ~ Poisson(``rate_per_h * horizon_s / 3600``), start times uniform over the horizon,
    depth, duration and ramp uniform in their ranges; a ramp is at most half the duration.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    horizon_s : float
        Length of the horizon (s).
    rate_per_h : float
        Mean number of passages per hour.
    depth : tuple of float
        (low, high) range of the depth ``d`` (fraction of clear-sky power, in [0, 1]).
    duration_s : tuple of float
        (low, high) range of a passage's duration (s).
    ramp_s : tuple of float
        (low, high) range of its ramp time (s).
    """
    n = int(rng.poisson(rate_per_h * horizon_s / 3600.0))
    start = np.sort(rng.uniform(0.0, horizon_s, n))
    dur = rng.uniform(*duration_s, n)
    ramp = np.minimum(rng.uniform(*ramp_s, n), 0.5 * dur)
    dep = rng.uniform(*depth, n)
    return CloudEvents(start, dur, ramp, dep)


def cloud_index(t_s: NDArray[np.float64], events: CloudEvents) -> NDArray[np.float64]:
    """Clear-sky index ``k(t) = prod_i (1 - d_i s_i(t))`` of ``events`` at ``t_s``.

    ``s_i`` is the trapezoid of passage ``i``: 0 before its start, rising linearly to 1 over its
    ramp, 1, falling to 0 over its ramp at its end. ``k`` is 1 outside every passage and never
    below ``prod_i (1 - d_i)``.

    Parameters
    ----------
    t_s : ndarray
        Times (s).
    events : CloudEvents
        The passages (:func:`cloud_events`).
    """
    t = np.asarray(t_s, dtype=float)
    k = np.ones(t.size)
    for t0, dur, r, d in zip(events.start_s, events.duration_s, events.ramp_s, events.depth,
                             strict=True):
        lo, hi = np.searchsorted(t, [t0, t0 + dur])
        if hi <= lo:
            continue
        tt = t[lo:hi] - t0
        shape = np.clip(np.minimum(tt, dur - tt) / r, 0.0, 1.0) if r > 0 else np.ones(tt.size)
        k[lo:hi] *= 1.0 - d * shape
    return k


# --------------------------------------------------------------------------------------------
# configuration and the profile
# --------------------------------------------------------------------------------------------


def _range(v: Any, name: str, lo: float, hi: float) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"DayProfileConfig.{name} must be a pair (low, high), got {v!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and lo <= a <= b <= hi):
        raise ValueError(f"DayProfileConfig.{name} must satisfy {lo} <= low <= high <= {hi}, "
                         f"got {v!r}")
    return a, b


@dataclass(frozen=True)
class DayProfileConfig:
    """How :func:`build_day_profile` builds the day (the reasons are in the module docstring).

    Attributes
    ----------
    seed : int
        Seed of every noise stream.
    start_h : float
        Time of day (h, in [0, 24)) at t = 0.
    hours : float
        Length of the profile (h, > 0, at most 48).
    dt_s : float
        Sampling interval (s): the controller's T = 2 s.
    noise : bool
        False: the interpolated profile alone (clouds, load and wind noise off).
    pv_sunrise_h : float
        Time (h) of the extra zero knot of the PV DGs, in (1, 7).
    cloud_rate_per_h : float
        Mean cloud passages per hour over each PV plant (>= 0).
    cloud_depth : (float, float)
        Range of the output fraction lost at full shadow, within [0, 1].
    cloud_duration_s, cloud_ramp_s : (float, float)
        Ranges of a passage's duration and edge time (s).
    load_sigma, load_tau_s : float
        Standard deviation (-) and correlation time (s) of the load noise.
    wind_sigma, wind_tau_s : float
        Standard deviation (-) and correlation time (s) of the wind-farm noise.
    """

    seed: int = 0
    start_h: float = 0.0
    hours: float = 24.0
    dt_s: float = 2.0
    noise: bool = True
    pv_sunrise_h: float = 5.0
    cloud_rate_per_h: float = 3.0
    cloud_depth: tuple[float, float] = (0.3, 0.7)
    cloud_duration_s: tuple[float, float] = (60.0, 600.0)
    cloud_ramp_s: tuple[float, float] = (10.0, 40.0)
    load_sigma: float = 0.02
    load_tau_s: float = 300.0
    wind_sigma: float = 0.05
    wind_tau_s: float = 120.0

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) \
                or self.seed < 0:
            raise ValueError(f"DayProfileConfig.seed must be an integer >= 0, got {self.seed!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("seed", "noise") or isinstance(v, tuple):
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"DayProfileConfig.{f.name} must be a finite number, got {v!r}")
        if not 0.0 <= self.start_h < PERIOD_H:
            raise ValueError(f"DayProfileConfig.start_h must be in [0, 24) h, got {self.start_h}")
        if not 0.0 < self.hours <= 48.0:
            raise ValueError(f"DayProfileConfig.hours must be in (0, 48] h, got {self.hours}")
        if not self.dt_s > 0:
            raise ValueError(f"DayProfileConfig.dt_s must be > 0 s, got {self.dt_s}")
        if abs(self.hours * 3600.0 / self.dt_s - round(self.hours * 3600.0 / self.dt_s)) > 1e-6:
            raise ValueError("DayProfileConfig.hours must be a whole number of dt_s samples")
        if not 1.0 < self.pv_sunrise_h < 7.0:
            raise ValueError("DayProfileConfig.pv_sunrise_h must lie between the 1am and 7am "
                             f"knots, got {self.pv_sunrise_h}")
        for name in ("cloud_rate_per_h", "load_sigma", "wind_sigma"):
            if getattr(self, name) < 0:
                raise ValueError(f"DayProfileConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("load_tau_s", "wind_tau_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DayProfileConfig.{name} must be > 0 s")
        object.__setattr__(self, "cloud_depth", _range(self.cloud_depth, "cloud_depth", 0, 1))
        object.__setattr__(self, "cloud_duration_s",
                           _range(self.cloud_duration_s, "cloud_duration_s", 1e-9, math.inf))
        object.__setattr__(self, "cloud_ramp_s",
                           _range(self.cloud_ramp_s, "cloud_ramp_s", 0, math.inf))

    @property
    def n_samples(self) -> int:
        """Samples of the profile: both ends included (``hours * 3600 / dt_s + 1``)."""
        return round(self.hours * 3600.0 / self.dt_s) + 1


def _array(v: ArrayLike, shape: tuple[int, ...], name: str, *, nonneg: bool = True
           ) -> NDArray[np.float64]:
    a = np.asarray(v, dtype=float)
    if a.shape != shape:
        raise ValueError(f"DayProfile.{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"DayProfile.{name} contains NaN or inf")
    if nonneg and a.size and float(a.min()) < 0:
        raise ValueError(f"DayProfile.{name} contains negative values (min {float(a.min()):g})")
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class DayProfile:
    """Exogenous inputs of a day on a uniform grid (numpy arrays, validated, read-only).

    Attributes
    ----------
    t_s : numpy.ndarray, shape (n,)
        Sample times (s) from 0, uniform.
    start_h : float
        Time of day (h) at ``t_s = 0``.
    load_names : tuple of str
    load_ref_p_mw, load_ref_q_mvar : numpy.ndarray, shape (n_loads,)
        What the multipliers multiply: each load's largest hourly P (MW) and Q (Mvar).
    load_scale_p, load_scale_q : numpy.ndarray, shape (n, n_loads)
        P and Q multipliers (-, >= 0).
    dg_names : tuple of str
    dg_type : tuple of str
        Table 2 technology per DG (TG, PV, AE).
    dg_p_max_mw : numpy.ndarray, shape (n_dgs,)
        Nominal (Table 2) active power (MW): the upper bound of ``dg_p_mw``.
    dg_p_mw : numpy.ndarray, shape (n, n_dgs)
        Available active power (MW, >= 0) of each DG.
    meta : dict
        How it was made (configuration, seeds, cloud passages per PV DG).

    Raises
    ------
    ValueError
        At construction, for a wrong shape, NaN/inf, a negative value, a non-uniform time grid or
        a DG power above its nominal.
    """

    t_s: NDArray[np.float64]
    start_h: float
    load_names: tuple[str, ...]
    load_ref_p_mw: NDArray[np.float64]
    load_ref_q_mvar: NDArray[np.float64]
    load_scale_p: NDArray[np.float64]
    load_scale_q: NDArray[np.float64]
    dg_names: tuple[str, ...]
    dg_type: tuple[str, ...]
    dg_p_max_mw: NDArray[np.float64]
    dg_p_mw: NDArray[np.float64]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"DayProfile.t_s must be 1-D with >= 2 samples, got shape {t.shape}")
        dt = np.diff(t)
        if not (np.all(np.isfinite(t)) and t[0] == 0.0 and dt.min() > 0
                and np.allclose(dt, dt[0], rtol=1e-9, atol=1e-9)):
            raise ValueError("DayProfile.t_s must start at 0 and be uniform and increasing")
        if not (math.isfinite(self.start_h) and 0.0 <= self.start_h < PERIOD_H):
            raise ValueError(f"DayProfile.start_h must be in [0, 24) h, got {self.start_h}")
        n, nl, nd = t.size, len(self.load_names), len(self.dg_names)
        if len(set(self.load_names)) != nl or len(set(self.dg_names)) != nd:
            raise ValueError("DayProfile: load and DG names must be unique")
        if len(self.dg_type) != nd:
            raise ValueError(f"DayProfile.dg_type must name {nd} technologies")
        set_ = object.__setattr__
        set_(self, "t_s", _array(t, (n,), "t_s"))
        set_(self, "load_names", tuple(self.load_names))
        set_(self, "dg_names", tuple(self.dg_names))
        set_(self, "dg_type", tuple(self.dg_type))
        set_(self, "start_h", float(self.start_h))
        for name, shape in (("load_ref_p_mw", (nl,)), ("load_ref_q_mvar", (nl,)),
                            ("load_scale_p", (n, nl)), ("load_scale_q", (n, nl)),
                            ("dg_p_max_mw", (nd,)), ("dg_p_mw", (n, nd))):
            set_(self, name, _array(getattr(self, name), shape, name))
        over = self.dg_p_mw - self.dg_p_max_mw[None, :]
        if over.size and float(over.max()) > 1e-9:
            j = int(np.argmax(over.max(axis=0)))
            raise ValueError(f"DayProfile.dg_p_mw: {self.dg_names[j]} exceeds its nominal "
                             f"{self.dg_p_max_mw[j]:g} MW")

    # ------------------------------------------------------------------ views
    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.t_s.size)

    @property
    def dt_s(self) -> float:
        """Sampling interval (s)."""
        return float(self.t_s[1] - self.t_s[0])

    @property
    def duration_s(self) -> float:
        """Last sample time (s)."""
        return float(self.t_s[-1])

    def hour_of_day(self) -> NDArray[np.float64]:
        """Time of day (h, in [0, 24)) of every sample."""
        return np.mod(self.start_h + self.t_s / 3600.0, PERIOD_H)

    def load_p_mw(self) -> NDArray[np.float64]:
        """Load active powers (MW), shape (n, n_loads)."""
        return self.load_scale_p * self.load_ref_p_mw[None, :]

    def load_q_mvar(self) -> NDArray[np.float64]:
        """Load reactive powers (Mvar), shape (n, n_loads)."""
        return self.load_scale_q * self.load_ref_q_mvar[None, :]

    def index(self, t_s: float) -> int:
        """Sample index of time ``t_s`` (s; the nearest sample, clipped to the profile).

        Parameters
        ----------
        t_s : float
            Time (s) from the profile's start.
        """
        k = round(t_s / self.dt_s)
        return min(max(k, 0), self.n_samples - 1)

    # ------------------------------------------------------------------ export (edge)
    def to_frame(self) -> pd.DataFrame:
        """Columns ``t_s``, ``hour``, ``p_scale:<load>``, ``q_scale:<load>``, ``p_mw:<DG>``."""
        cols = {"t_s": self.t_s, "hour": self.hour_of_day()}
        cols.update({f"p_scale:{n}": self.load_scale_p[:, j] for j, n in
                     enumerate(self.load_names)})
        cols.update({f"q_scale:{n}": self.load_scale_q[:, j] for j, n in
                     enumerate(self.load_names)})
        cols.update({f"p_mw:{n}": self.dg_p_mw[:, j] for j, n in enumerate(self.dg_names)})
        return pd.DataFrame(cols)

    def to_csv(self, path: str | Path) -> Path:
        """Write :meth:`to_frame` as CSV (the references are in :attr:`meta`).

        Parameters
        ----------
        path : str or Path
            The CSV file (its folder is created).
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.to_frame().to_csv(path, index=False, float_format="%.10g")
        return path


# --------------------------------------------------------------------------------------------
# building the day
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HourlyPoints:
    """The paper's four operating points as arrays (rows in :data:`HOURS` order)."""

    hours_h: NDArray[np.float64]
    load_names: tuple[str, ...]
    load_p_mw: NDArray[np.float64]
    load_q_mvar: NDArray[np.float64]
    dg_names: tuple[str, ...]
    dg_type: tuple[str, ...]
    dg_p_mw: NDArray[np.float64]
    dg_p_nominal_mw: NDArray[np.float64]


def hourly_points() -> HourlyPoints:
    """Tables 8 (loads) and 2 (DGs) at 1am, 7am, 1pm and 7pm."""
    loads = read_table("loads")
    dgs = read_table("dg")
    return HourlyPoints(
        hours_h=np.array([HOUR_OF_DAY[h] for h in HOURS]),
        load_names=tuple(loads["name"]),
        load_p_mw=np.column_stack([loads[f"p_{h}_mw"] for h in HOURS]).T.astype(float),
        load_q_mvar=np.column_stack([loads[f"q_{h}_mvar"] for h in HOURS]).T.astype(float),
        dg_names=tuple(dgs["name"]),
        dg_type=tuple(dgs["type"]),
        dg_p_mw=np.column_stack([dgs[f"p_{h}_mw"] for h in HOURS]).T.astype(float),
        dg_p_nominal_mw=dgs["p_nominal_mw"].to_numpy(dtype=float),
    )


def _multipliers(values: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    ref = values.max(axis=0)
    safe = np.where(ref > 0, ref, 1.0)
    return ref, values / safe[None, :]


def build_day_profile(config: DayProfileConfig | None = None,
                      points: HourlyPoints | None = None) -> DayProfile:
    """The day of :class:`DayProfileConfig` (see the module docstring for every choice).

    Parameters
    ----------
    config : DayProfileConfig, optional
    points : HourlyPoints, optional
        The four operating points; default :func:`hourly_points` (the paper's tables).

    Returns
    -------
    DayProfile
        ``config.n_samples`` samples every ``config.dt_s`` from ``config.start_h``.
    """
    cfg = config or DayProfileConfig()
    pts = points or hourly_points()
    for name in ("load_p_mw", "load_q_mvar", "dg_p_mw"):
        a = getattr(pts, name)
        if not np.all(np.isfinite(a)) or a.min() < 0:
            raise ValueError(f"hourly points: {name} must be finite and >= 0")
    n = cfg.n_samples
    t_s = np.arange(n) * cfg.dt_s
    t_h = cfg.start_h + t_s / 3600.0
    knots = pts.hours_h

    ref_p, mult_p = _multipliers(pts.load_p_mw)
    ref_q, mult_q = _multipliers(pts.load_q_mvar)
    scale_p = np.clip(periodic_pchip(knots, mult_p, t_h), 0.0, None)
    scale_q = np.clip(periodic_pchip(knots, mult_q, t_h), 0.0, None)

    is_pv = np.array([t == "PV" for t in pts.dg_type])
    is_wind = np.array([t == "AE" for t in pts.dg_type])
    dg_p = np.empty((n, len(pts.dg_names)))
    other = ~is_pv
    if other.any():
        dg_p[:, other] = periodic_pchip(knots, pts.dg_p_mw[:, other], t_h)
    if is_pv.any():
        # the sunrise knot (0 MW) between 1am and 7am, see the module docstring
        pv_knots = np.insert(knots, 1, cfg.pv_sunrise_h)
        pv_vals = np.insert(pts.dg_p_mw[:, is_pv], 1, 0.0, axis=0)
        dg_p[:, is_pv] = periodic_pchip(pv_knots, pv_vals, t_h)

    meta: dict[str, Any] = {
        "config": {f.name: getattr(cfg, f.name) for f in fields(cfg)},
        "interpolation": "periodic PCHIP through 1, 7, 13, 19 h (PV: + 0 MW at pv_sunrise_h)",
        "load_reference": "largest of the four hourly values, P and Q separately",
        "pv_dgs": [d for d, f in zip(pts.dg_names, is_pv, strict=True) if f],
        "wind_dgs": [d for d, f in zip(pts.dg_names, is_wind, strict=True) if f],
        "cloud_passages": {},
    }
    if cfg.noise:
        ss = np.random.SeedSequence(int(cfg.seed))
        s_load, s_wind, s_cloud = ss.spawn(3)
        x_load = ou_noise(np.random.default_rng(s_load), n, cfg.dt_s, cfg.load_tau_s,
                          cfg.load_sigma, len(pts.load_names))
        scale_p = np.clip(scale_p * (1.0 + x_load), 0.0, None)
        scale_q = np.clip(scale_q * (1.0 + x_load), 0.0, None)
        if is_wind.any():
            x_wind = ou_noise(np.random.default_rng(s_wind), n, cfg.dt_s, cfg.wind_tau_s,
                              cfg.wind_sigma, int(is_wind.sum()))
            dg_p[:, is_wind] *= 1.0 + x_wind
        pv_idx = np.flatnonzero(is_pv)
        for j, s in zip(pv_idx, s_cloud.spawn(len(pv_idx)), strict=True):
            ev = cloud_events(np.random.default_rng(s), float(t_s[-1]), cfg.cloud_rate_per_h,
                              cfg.cloud_depth, cfg.cloud_duration_s, cfg.cloud_ramp_s)
            dg_p[:, j] *= cloud_index(t_s, ev)
            meta["cloud_passages"][pts.dg_names[j]] = len(ev)
    dg_p = np.clip(dg_p, 0.0, pts.dg_p_nominal_mw[None, :])
    return DayProfile(
        t_s=t_s, start_h=float(cfg.start_h), load_names=pts.load_names, load_ref_p_mw=ref_p,
        load_ref_q_mvar=ref_q, load_scale_p=scale_p, load_scale_q=scale_q,
        dg_names=pts.dg_names, dg_type=pts.dg_type, dg_p_max_mw=pts.dg_p_nominal_mw,
        dg_p_mw=dg_p, meta=meta,
    )
