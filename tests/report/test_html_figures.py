"""The page's figures are plain dicts: their layout is what plotly's ``make_subplots`` writes, and
each run figure's traces are the run's recorded columns (checked against the raw time series,
not against saved output): every sample where nothing is thinned, the min and max of every
bucket where it is, the full staircase of every held signal."""

from __future__ import annotations

import base64
import itertools
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mvmpc.network import control_setup
from mvmpc.report.html import HTML_FILE, MAX_POINTS, write_html_report
from mvmpc.report.html.figure_dict import subplots_layout

SETUP = control_setup()
RUNS = {"exp1_7am_paper": 300.0, "exp1_long_paper": 2999.0}  # 301 and 3000 samples


@pytest.mark.parametrize("kw", [
    {"rows": 1, "shared_xaxes": True, "vertical_spacing": 0.0, "row_heights": [300],
     "subplot_titles": ["one"]},
    {"rows": 6, "shared_xaxes": True, "vertical_spacing": 62 / 1700,
     "row_heights": [300, 300, 210, 210, 170, 150], "subplot_titles": list("abcdef")},
    {"rows": 3, "cols": 2, "vertical_spacing": 80 / 1210, "horizontal_spacing": 0.08,
     "subplot_titles": list("abcde")},
    {"rows": 2, "cols": 2},
])
def test_subplots_layout_is_what_make_subplots_writes(kw):
    from plotly.subplots import make_subplots

    expected = make_subplots(**kw).layout.to_plotly_json()
    expected.pop("template", None)
    got = subplots_layout(kw.pop("rows"), kw.pop("cols", 1), **kw)
    assert json.loads(json.dumps(got)) == json.loads(json.dumps(expected))


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory, synthetic_frame) -> Path:
    out = tmp_path_factory.mktemp("repro_figs")
    for name, t_end in RUNS.items():
        (out / name).mkdir()
        synthetic_frame(t_end=t_end, tap_moves=True).to_csv(
            out / name / "timeseries.csv", index=False, float_format="%.10g")
    (out / "summary.json").write_text(json.dumps({"runs": {n: {} for n in RUNS}}))
    write_html_report(out)
    return out


def _array(v, trace, axis):
    if isinstance(v, dict):
        return np.frombuffer(base64.b64decode(v["bdata"]),
                             dtype={"f4": np.float32, "f8": np.float64}[v["dtype"]])
    if v is None and axis == "x":  # evenly spaced: x0 + k dx
        n = len(_array(trace["y"], trace, "y"))
        return (trace["x0"] + trace["dx"] * np.arange(n)).astype(np.float32)
    return np.asarray(v, dtype=float)


def _xy(trace):
    return _array(trace.get("x"), trace, "x"), _array(trace["y"], trace, "y")


def _check_sampled(t, raw, x, y):
    """Every point is a sample; all samples if short, else every bucket's min and max."""
    t32, raw32 = t.astype(np.float32), raw.astype(np.float32)
    idx = np.searchsorted(t32, x)
    assert np.array_equal(t32[idx], x) and np.array_equal(raw32[idx], y)
    if t.size <= MAX_POINTS:
        assert idx.size == t.size
        return
    assert idx.size <= MAX_POINTS + 2
    kept = set(idx.tolist())
    assert {0, t.size - 1} <= kept
    edges = np.linspace(0, t.size, MAX_POINTS // 2 + 1).astype(int)
    for a, b in itertools.pairwise(edges):
        seg = raw[a:b]
        assert seg.min() in raw[sorted(k for k in kept if a <= k < b)]
        assert seg.max() in raw[sorted(k for k in kept if a <= k < b)]


def _check_held(t, raw, x, y, dropna=False):
    """The staircase through the change points is the raw series at every sample."""
    t32, raw32 = t.astype(np.float32), raw.astype(np.float32)
    if dropna:
        ok = ~np.isnan(raw32)
        t32, raw32 = t32[ok], raw32[ok]
    changes = 1 + int(np.count_nonzero(raw32[1:] != raw32[:-1]))
    if changes > MAX_POINTS:  # too many steps to draw them all: thinned like a sampled signal
        idx = np.searchsorted(t32, x)
        assert np.array_equal(t32[idx], x) and np.array_equal(raw32[idx], y)
        assert {raw32.min(), raw32.max()} <= set(y.tolist())
        return
    at = y[np.searchsorted(x, t32, side="right") - 1]
    assert np.array_equal(at, raw32, equal_nan=True)


@pytest.mark.parametrize("run", list(RUNS))
def test_run_figure_traces_are_the_recorded_columns(folder: Path, run: str, plotly_figures):
    df = pd.read_csv(folder / run / "timeseries.csv")
    t = df["t_s"].to_numpy(dtype=float)
    fig = plotly_figures((folder / HTML_FILE).read_text(encoding="utf-8"))[f"plot-{run}"]
    traces = {}
    for tr in fig["data"]:
        if tr.get("x") == [None]:  # legend entries only
            continue
        assert tr["name"] not in traces, tr["name"]
        traces[tr["name"]] = tr
    nodes = [n for n in SETUP.controlled_nodes if f"vm_pu:{n}" in df]
    manipulated = [g for g in SETUP.manipulated_dgs if f"pf_ref:{g}" in df]
    q_dgs = [c.split(":", 1)[1] for c in df.columns if c.startswith("q_mvar:")]
    expected = ({*nodes, *(f"{n} ref" for n in nodes), *(f"{g} (manipulated)" for g in manipulated),
                 *(g if g in SETUP.manipulated_dgs else f"{g} (disturbance)" for g in q_dgs),
                 "ε1 (lower)", "ε2 (upper)", "tap"})
    assert set(traces) == expected
    for n in nodes:
        _check_sampled(t, df[f"vm_pu:{n}"].to_numpy(dtype=float), *_xy(traces[n]))
        _check_held(t, df[f"v_ref:{n}"].to_numpy(dtype=float), *_xy(traces[f"{n} ref"]))
    for g in q_dgs:
        name = g if g in SETUP.manipulated_dgs else f"{g} (disturbance)"
        _check_sampled(t, df[f"q_mvar:{g}"].to_numpy(dtype=float), *_xy(traces[name]))
    for g in manipulated:
        _check_held(t, df[f"pf_ref:{g}"].to_numpy(dtype=float),
                    *_xy(traces[f"{g} (manipulated)"]))
    for col, name in (("eps1", "ε1 (lower)"), ("eps2", "ε2 (upper)")):
        _check_held(t, df[col].to_numpy(dtype=float), *_xy(traces[name]), dropna=True)
    _check_held(t, df["tap_pos"].to_numpy(dtype=float), *_xy(traces["tap"]))
