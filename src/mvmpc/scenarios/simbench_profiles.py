"""SimBench's year of load and generation profiles as arrays, and one day on the control grid.

Every SimBench grid ships relative profiles for 2016 (a leap year: 366 days x 96 quarter hours =
35,136 values per profile, ``net.profiles``); :func:`simbench_year` turns them into absolute
powers with the package's own ``simbench.get_absolute_values(net,
profiles_instead_of_study_cases=True)`` (reference power x relative profile) and keeps them as
numpy arrays (:class:`YearProfiles`), named like the net's loads and sgens; storage units
(SimBench's ``--1-``/``--2-`` home PV batteries) are loads of the prepared net
(:func:`mvmpc.network.prepare.prepare_net`, step 5) and appear among the loads, with the
package's storage profile as their P and their constant ``q_mvar``. The time column is
the package's (``"01.01.2016 00:00"`` ...): local clock time with daylight saving, so 27 March
2016 has 92 quarter hours (02:00-02:45 skipped) and 30 October 100 (02:00-02:45 twice); the
values are one every 15 min of physical time throughout. A *day* here is the 96 quarter hours
(24 h of physical time) from the local midnight of that date; on the two DST days it ends at
01:00 of the next day or at 23:00 local time, respectively.

Resampling to the control period (:func:`day_on_grid`)
------------------------------------------------------
PCHIP (piecewise cubic Hermite, Fritsch-Carlson slopes, scipy's ``PchipInterpolator``)
through the 15-min values, evaluated every ``dt_s`` (2 s): it passes through every 15-min value
exactly (so the value at each quarter hour *is* the package's value), it is C1 (no kink every
15 minutes: the 2-s increments the controllers see change smoothly), and it never overshoots
(between two quarter hours it stays between their values, so PV stays >= 0, a load never exceeds
its 15-min peak and a sign change of a load's Q happens only where the data has one). Linear
interpolation has the same three properties except C1 and would do nearly as well at this
spacing; a cubic spline overshoots. The same choice as the benchmark's day
(:mod:`mvmpc.scenarios.day_profile`). The profiles are 15-min values, not instantaneous
measurements: what happens inside a quarter hour (a cloud, a motor start) is not in the data, and
the interpolation invents none of it.

The knots used for a day are its 96 quarter hours plus two on each side (the previous and next
days; the year wraps around: 31 December is followed by 1 January, its profile being a typical
year), so the slopes at midnight see their neighbours.

Study cases as scalings (``case``)
----------------------------------
A SimBench study case (``net.loadcases``: hL, n1, hW, hPV, lW, lPV) is a set of factors on the
reference powers (:func:`mvmpc.network.prepare.study_case_factors`). With ``case`` the year's
powers are multiplied by those factors (loads P by ``pload``, Q by ``qload``, sgens by
``Wind_p``/``PV_p``/``RES_p`` by type; storage units, for which a study case has no factor,
unscaled): a what-if ("this year with the load of the low-load case") for stress tests, not a
SimBench convention.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy.interpolate import PchipInterpolator

from mvmpc.network.net_copy import copy_net

__all__ = [
    "MAX_YEAR_BYTES",
    "STEP_S",
    "DayOnGrid",
    "ProfileError",
    "YearProfiles",
    "day_on_grid",
    "simbench_year",
    "year_bytes",
]

STEP_S = 900.0
"""SimBench's profile step (s): 15 minutes."""


class ProfileError(ValueError):
    """A profile request that cannot be served (no profiles, a date outside the year, ...)."""


@dataclass(frozen=True, eq=False)
class YearProfiles:
    """A year of 15-min absolute powers (numpy arrays, read-only).

    Attributes
    ----------
    time : numpy.ndarray of datetime64[m], shape (n,)
        Start of each quarter hour as the package's time column labels it: local clock time
        (CET/CEST; module docstring). The values themselves are uniform in physical time, one
        every 15 min.
    load_names, sgen_names : tuple of str
    load_p_mw, load_q_mvar : numpy.ndarray, shape (n, n_loads)
        Load consumption (MW, Mvar; consumption positive, Q may be negative). Storage units
        follow the loads, named as the storage units (a discharging battery is negative).
    sgen_p_mw : numpy.ndarray, shape (n, n_sgens)
        Generation (MW, injection positive; SimBench's wind profiles dip to -2e-5 of the rating
        at standstill, kept as given).
    meta : dict
        Source, case, rule.
    """

    time: NDArray[np.datetime64]
    load_names: tuple[str, ...]
    load_p_mw: NDArray[np.float64]
    load_q_mvar: NDArray[np.float64]
    sgen_names: tuple[str, ...]
    sgen_p_mw: NDArray[np.float64]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.time)
        if n < 96:
            raise ProfileError(f"a year of profiles needs at least one day (96 values), got {n}")
        for name, cols in (("load_p_mw", len(self.load_names)),
                           ("load_q_mvar", len(self.load_names)),
                           ("sgen_p_mw", len(self.sgen_names))):
            a = np.ascontiguousarray(np.asarray(getattr(self, name), dtype=float))
            if a.shape != (n, cols):
                raise ProfileError(f"{name} must have shape ({n}, {cols}), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ProfileError(f"{name} contains NaN or inf")
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def n_steps(self) -> int:
        """Number of quarter hours."""
        return len(self.time)

    def dates(self) -> list[_dt.date]:
        """The days covered (each complete day once, in order)."""
        d = self.time.astype("datetime64[D]")
        return [x.astype(object) for x in np.unique(d)]

    def day_start(self, date: _dt.date) -> int:
        """Index of the first quarter hour of ``date``.

        Parameters
        ----------
        date : datetime.date
            The day.

        Raises
        ------
        ProfileError
            ``date`` is not covered (the message gives the covered range).
        """
        d = np.datetime64(date, "D")
        hit = np.flatnonzero(self.time.astype("datetime64[D]") == d)
        if hit.size < 90:  # 92 on the spring DST day, 100 on the autumn one
            first, last = self.dates()[0], self.dates()[-1]
            raise ProfileError(f"{date.isoformat()} is not in the profiles, which cover "
                               f"{first.isoformat()} to {last.isoformat()}; give a date in "
                               f"that range")
        return int(hit[0])

    def scaled(self, load_p: float | NDArray[np.float64], load_q: float | NDArray[np.float64],
               sgen: NDArray[np.float64], label: str) -> YearProfiles:
        """A copy with loads' P x ``load_p``, Q x ``load_q`` and sgen j's P x ``sgen[j]``.

        Parameters
        ----------
        load_p, load_q : float or ndarray
            Factors of the loads' P and Q: one for all, or one per load in
            :attr:`load_names` order.
        sgen : ndarray
            Factor of each sgen's P, in :attr:`sgen_names` order.
        label : str
            Recorded in ``meta["scaled"]``.
        """
        meta = dict(self.meta, scaled=label)
        fp = np.asarray(load_p, dtype=float)
        fq = np.asarray(load_q, dtype=float)
        return YearProfiles(self.time, self.load_names, self.load_p_mw * fp,
                            self.load_q_mvar * fq, self.sgen_names,
                            self.sgen_p_mw * np.asarray(sgen, dtype=float)[None, :], meta)


def _times(raw: Any) -> NDArray[np.datetime64]:
    for key in ("load", "renewables", "powerplants"):
        df = raw.profiles.get(key) if hasattr(raw, "profiles") else None
        if isinstance(df, pd.DataFrame) and "time" in df and len(df):
            t = pd.to_datetime(df["time"], format="%d.%m.%Y %H:%M")
            return t.to_numpy().astype("datetime64[m]")
    raise ProfileError("the net has no profile time column (net.profiles)")


MAX_YEAR_BYTES = 2 * 1024**3
"""Largest year :func:`simbench_year` builds (bytes of its arrays, 2 GiB). Building it takes about
2.5 times as much at the peak (the package's ``get_absolute_values`` frames beside the arrays:
21.4 GiB resident for the 8.7 GiB year of ``1-MVLV-urban-all-2-sw``, 15,875 loads and storage
units, measured on this 24-GiB machine), and ``screen`` adds its voltages, so a larger year is
refused before it is built instead of exhausting the memory. Every MV grid and every MV grid
with one LV grid is below it (at most 0.26 GiB, every code measured); the ``-all-`` MV/LV
grids, 3.0 to 8.7 GiB, are above it."""


def year_bytes(raw: Any) -> int:
    """Bytes of the arrays :func:`simbench_year` would build for ``raw``: 15-min steps x (P and
    Q of every load and in-service storage unit + P of every sgen) x 8.

    Parameters
    ----------
    raw : pandapowerNet
        The SimBench net as shipped.
    """
    n = 0
    for key in ("load", "renewables", "powerplants"):
        df = raw.profiles.get(key) if isinstance(getattr(raw, "profiles", None), dict) else None
        if isinstance(df, pd.DataFrame):
            n = max(n, len(df))
    from mvmpc.network.element_loads import rows_as_loads

    n_st = len(rows_as_loads(raw, "storage")[0])
    return 8 * n * (2 * (len(raw.load) + n_st) + len(raw.sgen))


def simbench_year(raw: Any, *, case: str | None = None, label: str = "<net>",
                  max_bytes: int = MAX_YEAR_BYTES) -> YearProfiles:
    """The year of absolute 15-min powers of a SimBench net as shipped.

    Parameters
    ----------
    raw : pandapowerNet
        The SimBench net as ``simbench.get_simbench_net`` returns it (not a prepared one: the
        reference powers must be the package's; :attr:`mvmpc.network.sources.NetSource.raw`).
    case : str, optional
        Multiply by this study case's factors (module docstring).
    label : str
        How messages name the net.
    max_bytes : int
        Refuse a year whose arrays would be larger (:func:`year_bytes`; default
        :data:`MAX_YEAR_BYTES`).

    Returns
    -------
    YearProfiles
        Loads and sgens named as in the net, in its table order.

    Raises
    ------
    ProfileError
        The net has no profiles, not for every load and sgen, or too many for ``max_bytes``.
    """
    profiles = getattr(raw, "profiles", None) if hasattr(raw, "profiles") else None
    if not isinstance(profiles, dict) or not profiles:
        raise ProfileError(f"{label}: the net has no time series (net.profiles); only SimBench "
                           "nets (simbench:CODE) ship a year of profiles")
    need = year_bytes(raw)
    if need > max_bytes:
        raise ProfileError(
            f"{label}: its year of profiles would take {need / 1024**3:.1f} GiB as arrays "
            f"({len(raw.load)} loads, {len(raw.sgen)} sgens; at most "
            f"{max_bytes / 1024**3:.1f} GiB, and 2.5 times that while it is built); "
            "screen and day need the year: take a code with one LV grid (1-MVLV-...-<grid>-...) "
            "or the MV grid alone (1-MV-...); compare needs no year")
    import copy
    import warnings

    import simbench

    work = copy.deepcopy(raw)  # get_absolute_values adds helper columns to the net
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        av = simbench.get_absolute_values(work, profiles_instead_of_study_cases=True)
    t = _times(raw)
    lp, lq, sp = av[("load", "p_mw")], av[("load", "q_mvar")], av[("sgen", "p_mw")]
    for what, df, table in (("load P", lp, raw.load), ("load Q", lq, raw.load),
                            ("sgen P", sp, raw.sgen)):
        missing = [str(n) for i, n in table.name.items() if i not in df.columns]
        if missing or len(df) != len(t):
            raise ProfileError(f"{label}: no {what} profile for "
                               f"{', '.join(missing[:5]) or 'every time step'}")
    li, si = raw.load.index, raw.sgen.index
    names = [str(n) for n in raw.load.name]
    load_p, load_q = lp[li].to_numpy(float), lq[li].to_numpy(float)
    storage = _storage_columns(raw, av, len(t), label)
    if storage is not None:  # storage units are loads of the prepared net (preparation step 5)
        names += storage[0]
        load_p = np.hstack([load_p, storage[1]])
        load_q = np.hstack([load_q, np.broadcast_to(storage[2], storage[1].shape)])
    n_storage = 0 if storage is None else len(storage[0])
    year = YearProfiles(
        time=t, load_names=tuple(names), load_p_mw=load_p, load_q_mvar=load_q,
        sgen_names=tuple(str(n) for n in raw.sgen.name), sgen_p_mw=sp[si].to_numpy(float),
        meta={"source": "simbench.get_absolute_values(net, profiles_instead_of_study_cases=True)",
              "step_s": STEP_S, "storage_as_loads": n_storage})
    if case is not None:
        from mvmpc.network.prepare import study_case_factors

        f = study_case_factors(raw, case, label)
        # a study case has no factor for storage units (SimBench's rule): they keep theirs
        keep = np.r_[np.ones(len(li)), np.zeros(n_storage)].astype(bool)
        year = year.scaled(np.where(keep, f["load_p"], 1.0), np.where(keep, f["load_q"], 1.0),
                           f["sgen"], f"study case {case}")
    return year


def _storage_columns(raw: Any, av: dict, n: int, label: str
                     ) -> tuple[list[str], NDArray[np.float64], NDArray[np.float64]] | None:
    """The in-service storage units as load columns: names, P (n, k) and the constant Q (k,).

    P is SimBench's storage profile (``av[("storage", "p_mw")]``, pandapower's sign: charging
    positive); Q stays at the unit's ``q_mvar`` (SimBench has no storage Q profile).
    """
    from mvmpc.network.element_loads import rows_as_loads

    st, names = rows_as_loads(raw, "storage")
    if st.empty:
        return None
    prof = av.get(("storage", "p_mw"))
    missing = [] if prof is None else [x for i, x in zip(st.index, names, strict=True)
                                       if i not in prof.columns]
    if prof is None or missing or len(prof) != n:
        raise ProfileError(f"{label}: no storage P profile for "
                           f"{', '.join(missing[:5]) or 'every time step'}")
    q = pd.to_numeric(st.q_mvar, errors="coerce").fillna(0.0).to_numpy(float)
    return names, prof[st.index].to_numpy(float), q


@dataclass(frozen=True, eq=False)
class DayOnGrid:
    """One day of a :class:`YearProfiles` on the control grid.

    Attributes
    ----------
    date : datetime.date
    t_s : numpy.ndarray, shape (n,)
        Seconds from midnight of ``date``, every ``dt_s``, both ends included (from the start
        given to :func:`day_on_grid`; index 0 is the start).
    load_names, sgen_names : tuple of str
    load_p_mw, load_q_mvar, sgen_p_mw : numpy.ndarray, shape (n, ...)
        Interpolated powers (module docstring: PCHIP through the quarter hours).
    """

    date: _dt.date
    t_s: NDArray[np.float64]
    load_names: tuple[str, ...]
    load_p_mw: NDArray[np.float64]
    load_q_mvar: NDArray[np.float64]
    sgen_names: tuple[str, ...]
    sgen_p_mw: NDArray[np.float64]

    @property
    def dt_s(self) -> float:
        """Sampling interval (s)."""
        return float(self.t_s[1] - self.t_s[0])

    def initial_net(self, net: Any) -> Any:
        """A copy of ``net`` (prepared: ``scaling`` 1) with its loads and sgens at the start
        (index 0).

        Loads and sgens are matched by name; those the day has no profile for keep their
        values. An sgen's Q follows its P at the net's power factor (``q_mvar / p_mw``; 0 for
        SimBench's unity-pf sgens).

        Parameters
        ----------
        net : pandapowerNet
            The prepared net (not modified).
        """

        out = copy_net(net)
        lpos = {n: j for j, n in enumerate(self.load_names)}
        spos = {n: j for j, n in enumerate(self.sgen_names)}
        for i, name in zip(out.load.index, out.load.name.astype(str), strict=True):
            if name in lpos:
                out.load.at[i, "p_mw"] = float(self.load_p_mw[0, lpos[name]])
                out.load.at[i, "q_mvar"] = float(self.load_q_mvar[0, lpos[name]])
        for i, name in zip(out.sgen.index, out.sgen.name.astype(str), strict=True):
            if name in spos:
                p0, q0 = float(out.sgen.at[i, "p_mw"]), float(out.sgen.at[i, "q_mvar"])
                p = float(self.sgen_p_mw[0, spos[name]])
                out.sgen.at[i, "p_mw"] = p
                out.sgen.at[i, "q_mvar"] = q0 / p0 * p if p0 else 0.0
        return out


def day_on_grid(year: YearProfiles, date: _dt.date, dt_s: float = 2.0,
                hours: float = 24.0, start_h: float = 0.0) -> DayOnGrid:
    """``hours`` of ``date`` from ``start_h`` resampled every ``dt_s`` (PCHIP; module docstring).

    Parameters
    ----------
    year : YearProfiles
    date : datetime.date
    dt_s : float
        Control period (s, > 0, dividing 900 s so every quarter hour is a sample).
    hours : float
        Length (h, in (0, 24]).
    start_h : float
        Start (h of physical time after the local midnight of ``date``, in [0, 24), a
        multiple of ``dt_s``); ``start_h + hours`` must not pass the end of the day (24 h).

    Raises
    ------
    ProfileError
        A date outside the profiles, or a bad ``dt_s``/``hours``/``start_h``.
    """
    if not (math.isfinite(dt_s) and dt_s > 0 and abs(STEP_S / dt_s - round(STEP_S / dt_s)) < 1e-9):
        raise ProfileError(f"dt_s must divide 900 s (the profiles' 15 min), got {dt_s:g}")
    if not (math.isfinite(hours) and 0 < hours <= 24):
        raise ProfileError(f"hours must be in (0, 24], got {hours:g}")
    if not (math.isfinite(start_h) and 0 <= start_h < 24):
        raise ProfileError(f"the start must be in [0, 24) h, got {start_h:g}")
    if start_h + hours > 24 + 1e-9:
        raise ProfileError(f"the start ({start_h:g} h) plus the length ({hours:g} h) must not "
                           "pass the end of the day (24 h)")
    k_start = start_h * 3600.0 / dt_s
    if abs(k_start - round(k_start)) > 1e-6:
        raise ProfileError(f"the start ({start_h:g} h) must be a multiple of the control period "
                           f"({dt_s:g} s)")
    k0 = year.day_start(date)
    n = year.n_steps
    idx = np.arange(k0 - 2, k0 + 96 + 3) % n  # the year wraps around (module docstring)
    knots = (np.arange(-2, 96 + 3) * STEP_S).astype(float)
    t = (round(k_start) + np.arange(round(hours * 3600.0 / dt_s) + 1)) * dt_s

    def res(a: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.ascontiguousarray(PchipInterpolator(knots, a[idx], axis=0)(t))

    return DayOnGrid(date=date, t_s=t, load_names=year.load_names, load_p_mw=res(year.load_p_mw),
                     load_q_mvar=res(year.load_q_mvar), sgen_names=year.sgen_names,
                     sgen_p_mw=res(year.sgen_p_mw))
