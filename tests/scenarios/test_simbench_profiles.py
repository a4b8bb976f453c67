"""SimBench's year of profiles: absolute powers and the 2-s day against the package's own data."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pandas as pd
import pytest
import simbench

from mvmpc.scenarios.simbench_profiles import (
    ProfileError,
    day_on_grid,
    simbench_year,
)

CODE = "1-MV-rural--0-sw"


@pytest.fixture(scope="module")
def raw():
    return simbench.get_simbench_net(CODE)


@pytest.fixture(scope="module")
def year(raw):
    return simbench_year(raw)


def _package_values(raw, table: str, col: str) -> np.ndarray:
    """Reference power x the relative profile named by each element, straight from
    net.profiles (the package's definition of the absolute values)."""
    df = raw[table]
    key = {"load": "load", "sgen": "renewables"}[table]
    prof = raw.profiles[key]
    suffix = {"p_mw": "_pload", "q_mvar": "_qload"}[col] if table == "load" else ""
    return np.column_stack([df.at[i, col] * prof[str(df.at[i, "profile"]) + suffix].to_numpy(
        float) for i in df.index])


def test_year_is_the_package_profiles(raw, year):
    assert year.n_steps == 366 * 96
    np.testing.assert_allclose(year.load_p_mw, _package_values(raw, "load", "p_mw"), rtol=1e-12)
    np.testing.assert_allclose(year.load_q_mvar, _package_values(raw, "load", "q_mvar"),
                               rtol=1e-12)
    np.testing.assert_allclose(year.sgen_p_mw, _package_values(raw, "sgen", "p_mw"), rtol=1e-12)
    assert year.sgen_names == tuple(raw.sgen.name)


@pytest.mark.parametrize("date", [dt.date(2016, 1, 14), dt.date(2016, 7, 1),
                                  dt.date(2016, 3, 27), dt.date(2016, 12, 31)])
def test_day_on_grid_equals_the_package_at_every_quarter_hour(raw, year, date):
    day = day_on_grid(year, date, dt_s=2.0)
    assert day.t_s[-1] == 86400.0 and day.dt_s == 2.0
    times = pd.to_datetime(raw.profiles["renewables"].time, format="%d.%m.%Y %H:%M")
    k0 = int(np.flatnonzero(times == pd.Timestamp(date))[0])  # local midnight (DST: CEST)
    idx = (k0 + np.arange(97)) % len(times)  # 24 h of quarter hours; 31 Dec wraps to 1 Jan
    ref = _package_values(raw, "sgen", "p_mw")[idx]
    got = day.sgen_p_mw[::450]  # every 900 s
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    ref_q = _package_values(raw, "load", "q_mvar")[idx]
    np.testing.assert_allclose(day.load_q_mvar[::450], ref_q, rtol=1e-12, atol=1e-12)
    ref_p = _package_values(raw, "load", "p_mw")[idx]
    np.testing.assert_allclose(day.load_p_mw[::450], ref_p, rtol=1e-12, atol=1e-12)
    # no overshoot: between two quarter hours every value lies between theirs
    for a in (day.sgen_p_mw, day.load_p_mw, day.load_q_mvar):
        seg = a[:-1].reshape(96, 450, -1)
        lo = np.minimum(seg[:, :1], a[450::450][:, None])
        hi = np.maximum(seg[:, :1], a[450::450][:, None])
        assert np.all(seg >= lo - 1e-12) and np.all(seg <= hi + 1e-12)


def test_a_window_of_the_day_is_the_day_s_samples_and_the_package_values(raw, year):
    """``start_h``: the same PCHIP as the whole day, index 0 at the start, and at every quarter
    hour inside the window the package's value (loads P, Q and sgens P)."""
    date = dt.date(2016, 7, 25)
    whole = day_on_grid(year, date)
    win = day_on_grid(year, date, hours=0.5, start_h=12.0)
    assert win.t_s[0] == 43200.0 and win.t_s[-1] == 45000.0 and len(win.t_s) == 901
    k = 43200 // 2
    for a, b in ((win.load_p_mw, whole.load_p_mw), (win.load_q_mvar, whole.load_q_mvar),
                 (win.sgen_p_mw, whole.sgen_p_mw)):
        np.testing.assert_array_equal(a, b[k:k + 901])
    times = pd.to_datetime(raw.profiles["load"].time, format="%d.%m.%Y %H:%M")
    rows = [int(np.flatnonzero(times == pd.Timestamp(date) + pd.Timedelta(minutes=m))[0])
            for m in (720, 735, 750)]
    np.testing.assert_allclose(win.load_p_mw[::450], _package_values(raw, "load", "p_mw")[rows],
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(win.sgen_p_mw[::450], _package_values(raw, "sgen", "p_mw")[rows],
                               rtol=1e-12, atol=1e-12)
    net = win.initial_net(raw)
    np.testing.assert_allclose(net.load.q_mvar.to_numpy(float),
                               _package_values(raw, "load", "q_mvar")[rows[0]], rtol=1e-12)


def test_initial_net_and_case_scaling(raw, year):
    from mvmpc.network.prepare import study_case_factors

    day = day_on_grid(year, dt.date(2016, 6, 1))
    net = day.initial_net(raw)
    np.testing.assert_allclose(net.sgen.p_mw.to_numpy(float), day.sgen_p_mw[0])
    f = study_case_factors(raw, "lW", CODE)
    scaled = simbench_year(raw, case="lW")
    np.testing.assert_allclose(scaled.load_p_mw, year.load_p_mw * f["load_p"])
    np.testing.assert_allclose(scaled.sgen_p_mw, year.sgen_p_mw * f["sgen"][None, :])


def test_profile_errors(year):
    with pytest.raises(ProfileError, match="2016-01-01 to 2016-12-31"):
        day_on_grid(year, dt.date(2023, 7, 1))
    with pytest.raises(ProfileError, match="divide 900"):
        day_on_grid(year, dt.date(2016, 7, 1), dt_s=7.0)
    with pytest.raises(ProfileError, match="end of the day"):
        day_on_grid(year, dt.date(2016, 7, 1), hours=2.0, start_h=23.0)
    with pytest.raises(ProfileError, match="multiple of the control period"):
        day_on_grid(year, dt.date(2016, 7, 1), hours=1.0, start_h=12.0001)
    with pytest.raises(ProfileError, match=r"\[0, 24\)"):
        day_on_grid(year, dt.date(2016, 7, 1), hours=1.0, start_h=-1.0)


def test_storage_units_are_loads_with_the_package_profile():
    """A future-scenario grid: its storage units follow the loads, named as the units, their P
    the reference power x the relative storage profile straight from net.profiles, Q constant;
    a study case leaves them as they are (SimBench's study cases have no storage factor)."""
    from mvmpc.network.prepare import study_case_factors

    raw = simbench.get_simbench_net("1-MV-rural--1-sw")
    year = simbench_year(raw)
    st = raw.storage
    n_load = len(raw.load)
    assert year.meta["storage_as_loads"] == len(st) == 53
    assert year.load_names == tuple(raw.load.name) + tuple(st.name)
    prof = raw.profiles["storage"]
    want = np.column_stack([st.at[i, "p_mw"] * prof[st.at[i, "profile"]].to_numpy(float)
                            for i in st.index])
    np.testing.assert_allclose(year.load_p_mw[:, n_load:], want, rtol=1e-12, atol=0)
    assert (year.load_q_mvar[:, n_load:] == 0.0).all() and want.min() < -0.05
    np.testing.assert_allclose(year.load_p_mw[:, :n_load], _package_values(raw, "load", "p_mw"),
                               rtol=1e-12)
    f = study_case_factors(raw, "lW", "rural--1")
    scaled = simbench_year(raw, case="lW")
    np.testing.assert_array_equal(scaled.load_p_mw[:, n_load:], year.load_p_mw[:, n_load:])
    np.testing.assert_allclose(scaled.load_p_mw[:, :n_load], year.load_p_mw[:, :n_load] * 0.1)
    assert f["load_p"] == 0.1


def test_a_year_too_large_for_memory_is_refused_before_it_is_built(raw, year):
    from mvmpc.scenarios.simbench_profiles import MAX_YEAR_BYTES, year_bytes

    need = year_bytes(raw)  # 35,136 quarter hours x (P, Q of 96 loads + P of 102 sgens) x 8 B
    assert need == 8 * 366 * 96 * (2 * len(raw.load) + len(raw.sgen)) < MAX_YEAR_BYTES
    assert need == 8 * (year.load_p_mw.size + year.load_q_mvar.size + year.sgen_p_mw.size)
    with pytest.raises(ProfileError, match=r"would take 0\.1 GiB .*one LV grid"):
        simbench_year(raw, label=CODE, max_bytes=need - 1)
