"""The figure functions write real PNGs with the expected content."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mvmpc.network import control_setup
from mvmpc.report.figures import plot_oltc_comparison, plot_pf_refs, plot_slacks, plot_voltages

SETUP = control_setup()
PNG = b"\x89PNG\r\n\x1a\n"
F1 = ["N03", "N06", "N11", "N14", "N18"]
F2 = ["N19", "N21", "N23", "N27", "N28", "N32"]


def run_frame(closed_loop: bool = True, tap_moves: bool = False, n18_peak: float = 1.12,
              low: float = 1.0) -> pd.DataFrame:
    """A synthetic closed-loop run sampled every 1 s, control every 2 s."""
    t = np.arange(0.0, 400.0, 1.0)
    d: dict[str, np.ndarray] = {"t_s": t}
    for i, n in enumerate(SETUP.controlled_nodes):
        ref = low + 0.006 * i
        v = ref + 0.01 * np.exp(-t / 50.0)
        if n == "N18":
            v = v + (n18_peak - ref) * np.exp(-t / 40.0)
        d[f"vm_pu:{n}"] = v
        if closed_loop:
            d[f"v_ref:{n}"] = np.full_like(t, ref)
    d["vm_pu:N02"] = np.full_like(t, 1.02)
    ctrl = t % 2 == 0
    for k in range(1, 9):
        g = f"DG{k}"
        d[f"p_mw:{g}"] = np.ones_like(t)
        d[f"q_mvar:{g}"] = np.full_like(t, -0.2)
        d[f"pf_ref:{g}"] = 0.9 + 0.05 * np.cos(t / 80.0 + k) if k >= 4 else np.full_like(t, np.nan)
    d["tap_pos"] = ((t > 150) & tap_moves).astype(int)
    if closed_loop:
        d["eps1"] = np.where(ctrl, 0.0, np.nan)
        d["eps2"] = np.where(ctrl, np.maximum(0.0, d["vm_pu:N18"] - 1.1), np.nan)
        d["qp_status"] = np.where(ctrl, 0.0, np.nan)
        d["qp_time_s"] = np.where(ctrl, 1e-3, np.nan)
    return pd.DataFrame(d)


def assert_png(path, min_bytes=15_000):
    data = path.read_bytes()
    assert data[:8] == PNG
    assert len(data) > min_bytes


def test_plot_voltages_two_panels_with_references(tmp_path):
    path, fig = plot_voltages(run_frame(), tmp_path / "sub" / "v.png", "Experiment 1 - 7am",
                              return_fig=True)
    assert path == tmp_path / "sub" / "v.png"
    assert_png(path)
    assert len(fig.axes) == 2
    top, bottom = fig.axes
    # per node a solid line and its dashed reference, plus Ymax (Ymin far away: not drawn)
    assert len(top.lines) == 2 * len(F1) + 1
    assert len(bottom.lines) == 2 * len(F2) + 1
    solid = [ln for ln in top.lines if ln.get_linestyle() == "-"]
    dashed = [ln for ln in top.lines if ln.get_linestyle() == "--"]
    assert [ln.get_label() for ln in solid] == F1
    assert [ln.get_color() for ln in solid] == [ln.get_color() for ln in dashed]
    ymax = [ln for ln in top.lines if ln.get_linestyle() == "-."]
    assert len(ymax) == 1 and np.allclose(ymax[0].get_ydata(), 1.1)
    assert top.get_ylim()[1] > 1.12  # N18's initial overvoltage is in view
    legend = [t.get_text() for t in top.get_legend().get_texts()]
    assert legend[: len(F1)] == F1 and "reference" in legend
    assert bottom.get_xlabel() == "time (s)" and "p.u." in top.get_ylabel()


def test_plot_voltages_band_options(tmp_path):
    _, fig = plot_voltages(run_frame(), tmp_path / "v.png", band="both", return_fig=True)
    assert [len(ax.lines) for ax in fig.axes] == [2 * len(F1) + 2, 2 * len(F2) + 2]
    # "auto" draws Ymin in a panel whose voltages come within 0.03 p.u. of it: feeder 1 here
    _, fig = plot_voltages(run_frame(low=0.91, n18_peak=1.0), tmp_path / "v2.png",
                           return_fig=True)
    assert [len(ax.lines) for ax in fig.axes] == [2 * len(F1) + 2, 2 * len(F2) + 1]
    # open loop: no references
    _, fig = plot_voltages(run_frame(closed_loop=False), tmp_path / "v3.png", return_fig=True)
    assert [len(ax.lines) for ax in fig.axes] == [len(F1) + 1, len(F2) + 1]


def test_plot_pf_refs(tmp_path):
    path, fig = plot_pf_refs(run_frame(), tmp_path / "pf.png", "pf", return_fig=True)
    assert_png(path)
    (ax,) = fig.axes
    labels = [ln.get_label() for ln in ax.lines if not ln.get_label().startswith("_")]
    assert labels == list(SETUP.manipulated_dgs)
    assert len(ax.lines) == len(SETUP.manipulated_dgs) + 2  # + pf bounds


def test_plot_slacks(tmp_path):
    path, fig = plot_slacks(run_frame(), tmp_path / "eps.png", "slacks", return_fig=True)
    assert_png(path, 8_000)
    (ax,) = fig.axes
    assert len(ax.lines) == 3
    eps2 = next(ln for ln in ax.lines if ln.get_label() == "eps2")
    assert np.all(np.isfinite(eps2.get_ydata()))  # held between control instants
    assert np.nanmax(eps2.get_ydata()) == pytest.approx(0.03)  # N18 starts at 1.13
    with pytest.raises(KeyError):
        plot_slacks(run_frame(closed_loop=False), tmp_path / "x.png")


@pytest.mark.parametrize(("feeder", "nodes"), [(1, F1), (2, F2)])
def test_plot_oltc_comparison(tmp_path, feeder, nodes):
    without, with_ = run_frame(), run_frame(tap_moves=True, n18_peak=1.105)
    path, fig = plot_oltc_comparison(without, with_, tmp_path / f"o{feeder}.png", feeder,
                                     "Experiment 2", events=[(180.0, "loads off")],
                                     return_fig=True)
    assert_png(path, 30_000)
    assert len(fig.axes) == 4
    v0, v1, tap, eps = fig.axes
    for ax in (v0, v1):
        assert [ln.get_label() for ln in ax.lines if ln.get_linestyle() == "-"] == nodes
        assert len(ax.lines) == 2 * len(nodes) + 1 + 1  # + Ymax + event line
    assert v0.get_ylim() == v1.get_ylim()  # common voltage scale
    tap_lines = [ln for ln in tap.lines if ln.get_label().endswith("OLTC control")]
    assert [np.max(ln.get_ydata()) for ln in tap_lines] == [0, 1]
    assert len([ln for ln in eps.lines if ln.get_label().startswith("eps")]) == 4


def test_plot_oltc_comparison_open_loop_and_bad_feeder(tmp_path):
    a, b = run_frame(closed_loop=False), run_frame(closed_loop=False, tap_moves=True)
    _, fig = plot_oltc_comparison(a, b, tmp_path / "o.png", 1, return_fig=True)
    assert len(fig.axes) == 3  # no slack panel
    with pytest.raises(KeyError):
        plot_oltc_comparison(a, b, tmp_path / "o.png", 3)


def test_no_pyplot_state_is_left_behind(tmp_path):
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    out = plot_voltages(run_frame(), tmp_path / "v.png")
    plot_pf_refs(run_frame(), tmp_path / "pf.png")
    assert out == tmp_path / "v.png"
    assert plt.get_fignums() == before


def test_png_files_have_the_pixels_savefig_writes(tmp_path):
    """The PNG writer (RGB when opaque, its own zlib level) shows what matplotlib's savefig
    shows, pixel for pixel."""
    from PIL import Image

    from mvmpc.report.figures import DPI

    for draw in (lambda p: plot_voltages(run_frame(), p, "v", return_fig=True),
                 lambda p: plot_pf_refs(run_frame(), p, "pf", return_fig=True),
                 lambda p: plot_oltc_comparison(run_frame(), run_frame(tap_moves=True), p, 1,
                                                "oltc", return_fig=True)):
        path, fig = draw(tmp_path / "ours.png")
        fig.savefig(tmp_path / "savefig.png", dpi=DPI)
        with Image.open(path) as a, Image.open(tmp_path / "savefig.png") as b:
            assert a.mode == "RGB"
            assert np.array_equal(np.asarray(a.convert("RGBA")), np.asarray(b.convert("RGBA")))
