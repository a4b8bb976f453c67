"""The day profile: interpolation through the paper's four hours, seeded noise, input checks."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from mvmpc.network.tables import HOURS, read_table
from mvmpc.scenarios.day_profile import (
    DayProfile,
    DayProfileConfig,
    build_day_profile,
    cloud_events,
    cloud_index,
    ou_noise,
    periodic_pchip,
)


@pytest.fixture(scope="module")
def clean() -> DayProfile:
    return build_day_profile(DayProfileConfig(noise=False))


@pytest.fixture(scope="module")
def noisy() -> DayProfile:
    return build_day_profile(DayProfileConfig(seed=3))


def test_grid_is_the_controllers():
    p = build_day_profile(DayProfileConfig(noise=False, hours=1.0))
    assert p.n_samples == 1801 and p.dt_s == 2.0 and p.duration_s == 3600.0
    assert build_day_profile(DayProfileConfig(noise=False)).n_samples == 43_201


def test_hits_the_tables_at_the_four_hours(clean):
    # independent reference: the CSV transcriptions of Tables 8 and 2, read here directly
    loads = read_table("loads").set_index("name")
    dgs = read_table("dg").set_index("name")
    p, q = clean.load_p_mw(), clean.load_q_mvar()
    for hour, h in zip(HOURS, (1, 7, 13, 19), strict=True):
        k = int(h * 3600 / clean.dt_s)
        assert clean.hour_of_day()[k] == h
        want_p = loads.loc[list(clean.load_names), f"p_{hour}_mw"].to_numpy(float)
        want_q = loads.loc[list(clean.load_names), f"q_{hour}_mvar"].to_numpy(float)
        want_dg = dgs.loc[list(clean.dg_names), f"p_{hour}_mw"].to_numpy(float)
        np.testing.assert_allclose(p[k], want_p, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(q[k], want_q, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(clean.dg_p_mw[k], want_dg, rtol=1e-12, atol=1e-15)


def test_stays_within_the_hourly_range_and_between_neighbours(clean):
    loads = read_table("loads").set_index("name").loc[list(clean.load_names)]
    dgs = read_table("dg").set_index("name").loc[list(clean.dg_names)]
    lp = np.column_stack([loads[f"p_{h}_mw"] for h in HOURS]).astype(float)
    dp = np.column_stack([dgs[f"p_{h}_mw"] for h in HOURS]).astype(float)
    p, g = clean.load_p_mw(), clean.dg_p_mw
    tol = 1e-12
    assert np.all(p >= lp.min(axis=1) - tol) and np.all(p <= lp.max(axis=1) + tol)
    assert np.all(g >= dp.min(axis=1) - tol) and np.all(g <= dp.max(axis=1) + tol)
    # no overshoot: between 7am and 1pm every load lies between its 7am and 1pm values
    seg = p[(7 * 1800):(13 * 1800) + 1]
    lo, hi = np.minimum(lp[:, 1], lp[:, 2]), np.maximum(lp[:, 1], lp[:, 2])
    assert np.all(seg >= lo - tol) and np.all(seg <= hi + tol)


def test_pv_is_zero_at_night_and_positive_in_the_day(clean):
    pv = [i for i, t in enumerate(clean.dg_type) if t == "PV"]
    assert [clean.dg_names[i] for i in pv] == ["DG3", "DG4"]  # Table 2
    h = clean.hour_of_day()
    night = (h >= 19.0) | (h <= 5.0)
    assert np.all(clean.dg_p_mw[night][:, pv] == 0.0)
    day = (h > 5.5) & (h < 18.5)
    assert np.all(clean.dg_p_mw[day][:, pv] > 0.0)


def test_periodic_over_midnight():
    a = build_day_profile(DayProfileConfig(noise=False, start_h=22.0, hours=4.0))
    b = build_day_profile(DayProfileConfig(noise=False, start_h=0.0, hours=2.0))
    # 22:00 + 2 h = midnight: the same sample as the start of a day
    np.testing.assert_allclose(a.dg_p_mw[3600], b.dg_p_mw[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.load_scale_p[3600:], b.load_scale_p, rtol=0, atol=1e-12)


def test_periodic_pchip_analytic_and_checks():
    # two knots of a 24-h period: PCHIP on a monotone segment stays between its ends
    t = np.linspace(0, 24, 97)
    y = periodic_pchip([6.0, 18.0], [0.0, 1.0], t)
    assert y[24] == 0.0 and y[72] == 1.0 and np.all((y >= 0) & (y <= 1))
    assert np.all(np.diff(y[24:73]) >= 0)  # monotone rising 6 h -> 18 h
    with pytest.raises(ValueError, match="strictly increasing"):
        periodic_pchip([7.0, 1.0], [1.0, 2.0], t)
    with pytest.raises(ValueError, match="finite"):
        periodic_pchip([1.0, 7.0], [1.0, math.nan], t)
    with pytest.raises(ValueError, match="shape"):
        periodic_pchip([1.0, 7.0, 13.0], [1.0, 2.0], t)


def test_noise_is_seeded(noisy):
    same = build_day_profile(DayProfileConfig(seed=3))
    other = build_day_profile(DayProfileConfig(seed=4))
    np.testing.assert_array_equal(noisy.dg_p_mw, same.dg_p_mw)
    np.testing.assert_array_equal(noisy.load_scale_q, same.load_scale_q)
    assert not np.array_equal(noisy.dg_p_mw, other.dg_p_mw)
    assert not np.array_equal(noisy.load_scale_p, other.load_scale_p)


def test_load_noise_keeps_power_factor_and_has_its_sigma(noisy, clean):
    ok = clean.load_scale_p > 0
    with np.errstate(divide="ignore", invalid="ignore"):  # lighting loads are off by day
        rel_p = noisy.load_scale_p / clean.load_scale_p - 1.0
        rel_q = noisy.load_scale_q / clean.load_scale_q - 1.0
    np.testing.assert_allclose(rel_p[ok], rel_q[ok], atol=1e-12)  # same factor on P and Q
    # 31 loads x 86,400 s / (2 x 300 s) ~ 4,500 independent samples: std within ~3 %
    assert np.std(rel_p[ok]) == pytest.approx(0.02, rel=0.08)
    assert abs(np.mean(rel_p[ok])) < 0.004


def test_ou_noise_statistics_against_the_analytic_process():
    rng = np.random.default_rng(11)
    x = ou_noise(rng, 20_000, 2.0, 60.0, 0.05, 40)
    assert x.shape == (20_000, 40)
    assert np.std(x) == pytest.approx(0.05, rel=0.03)
    r1 = np.mean(x[1:] * x[:-1]) / np.mean(x * x)
    assert r1 == pytest.approx(math.exp(-2.0 / 60.0), abs=0.005)
    r30 = np.mean(x[30:] * x[:-30]) / np.mean(x * x)
    assert r30 == pytest.approx(math.exp(-60.0 / 60.0), abs=0.03)


def test_cloud_events_poisson_count_and_ranges():
    counts = []
    for s in range(200):
        ev = cloud_events(np.random.default_rng(s), 86_400.0, 3.0, (0.3, 0.7), (60.0, 600.0),
                          (10.0, 40.0))
        counts.append(len(ev))
        assert np.all((ev.depth >= 0.3) & (ev.depth <= 0.7))
        assert np.all((ev.duration_s >= 60.0) & (ev.duration_s <= 600.0))
        assert np.all(ev.ramp_s <= 0.5 * ev.duration_s + 1e-12)
    # Poisson(72): the mean of 200 draws is within 4 standard errors (0.6 each) of 72
    assert np.mean(counts) == pytest.approx(72.0, abs=4 * math.sqrt(72 / 200))
    assert np.var(counts) == pytest.approx(72.0, rel=0.35)


def test_cloud_index_trapezoid():
    from mvmpc.scenarios.day_profile import CloudEvents

    ev = CloudEvents(np.array([100.0]), np.array([200.0]), np.array([40.0]), np.array([0.5]))
    t = np.arange(0.0, 400.0, 2.0)
    k = cloud_index(t, ev)
    want = 1.0 - 0.5 * np.clip(np.minimum(t - 100.0, 300.0 - t) / 40.0, 0.0, 1.0)
    want[(t < 100) | (t >= 300)] = 1.0
    np.testing.assert_allclose(k, want, atol=1e-15)
    assert k.min() == 0.5 and k[t == 120.0][0] == 0.75


def test_pv_with_clouds_never_above_clear_sky(noisy, clean):
    pv = [i for i, t in enumerate(noisy.dg_type) if t == "PV"]
    assert np.all(noisy.dg_p_mw[:, pv] <= clean.dg_p_mw[:, pv] + 1e-12)
    assert noisy.meta["cloud_passages"]["DG3"] > 0
    dips = noisy.dg_p_mw[:, pv] < 0.99 * clean.dg_p_mw[:, pv]
    assert dips.any()
    assert np.all(noisy.dg_p_mw <= noisy.dg_p_max_mw + 1e-12)


def _fields(p: DayProfile) -> dict:
    return {k: getattr(p, k) for k in ("t_s", "start_h", "load_names", "load_ref_p_mw",
                                       "load_ref_q_mvar", "load_scale_p", "load_scale_q",
                                       "dg_names", "dg_type", "dg_p_max_mw", "dg_p_mw")}


@pytest.mark.parametrize("field,value,match", [
    ("load_scale_p", "nan", "NaN"),
    ("dg_p_mw", "neg", "negative"),
    ("load_scale_q", "shape", "shape"),
    ("dg_p_mw", "over", "exceeds its nominal"),
    ("t_s", "gap", "uniform"),
])
def test_profile_validation(field, value, match):
    p = build_day_profile(DayProfileConfig(noise=False, hours=0.1))
    kw = _fields(p)
    a = np.array(kw[field], dtype=float)
    if value == "nan":
        a[3, 2] = np.nan
    elif value == "neg":
        a[1, 0] = -0.1
    elif value == "shape":
        a = a[:, :-1]
    elif value == "over":
        a[0, 0] = 100.0
    elif value == "gap":
        a[5] += 0.5
    kw[field] = a
    with pytest.raises(ValueError, match=match):
        DayProfile(**kw)


@pytest.mark.parametrize("kw,match", [
    ({"seed": -1}, "seed"), ({"hours": 0.0}, "hours"), ({"start_h": 24.0}, "start_h"),
    ({"pv_sunrise_h": 8.0}, "pv_sunrise_h"), ({"cloud_depth": (0.8, 0.2)}, "cloud_depth"),
    ({"load_sigma": math.nan}, "load_sigma"), ({"hours": 1.0001}, "whole number"),
])
def test_config_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        DayProfileConfig(**kw)


def test_frame_and_csv(tmp_path):
    p = build_day_profile(DayProfileConfig(hours=0.1, seed=1))
    df = p.to_frame()
    assert len(df) == p.n_samples
    assert {"t_s", "hour", "p_scale:N03", "q_scale:N27.2", "p_mw:DG8"} <= set(df.columns)
    back = pd.read_csv(p.to_csv(tmp_path / "profile.csv"))
    np.testing.assert_allclose(back["p_mw:DG3"], p.dg_p_mw[:, p.dg_names.index("DG3")],
                               rtol=1e-9)
    with pytest.raises(ValueError):
        p.dg_p_mw[0, 0] = 1.0  # read-only data
