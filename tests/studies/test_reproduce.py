"""The reproduction pipeline writes what the issue asks for (shortened runs)."""

import json

import pandas as pd
import pytest

from mvmpc.cli import main
from mvmpc.control.oltc import OLTCConfig
from mvmpc.studies.reproduce import ReproductionPlan


@pytest.mark.slow
def test_quick_reproduction_via_cli(tmp_path, capsys):
    out = tmp_path / "repro"
    assert main(["reproduce", "--out", str(out), "--quick"]) == 0
    assert "runs in" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    k = summary["runs"]["exp1_7am_paper"]
    for key in ("v_min_after_settle_pu", "v_max_after_settle_pu", "time_outside_s",
                "violation_integral_pus", "slack_time_s", "tap_operations", "qp_time_median_s",
                "qp_time_max_s", "qp_failures"):
        assert key in k
    assert set(k["time_outside_s"]) == {"N03", "N06", "N11", "N14", "N18", "N19", "N21", "N23",
                                        "N27", "N28", "N32"}
    assert summary["identification"]["validation"]["N18"]["vaf"] > 0.5
    df = pd.read_csv(out / "exp1_7am_paper" / "timeseries.csv")
    for col in ("t_s", "vm_pu:N01", "vm_pu:N32", "p_mw:DG1", "q_mvar:DG8", "pf_ref:DG4",
                "tap_pos", "eps1", "eps2", "qp_status", "qp_time_s"):
        assert col in df
    assert df.t_s.iloc[0] == 0.0 and df.t_s.diff().max() <= 1.0 + 1e-9
    for name in ("fig03_exp1_7am_voltages.png", "fig04_exp1_7am_pf.png", "report.md",
                 "model_7am.npz", "identification.json"):
        assert (out / name).stat().st_size > 500
    report = (out / "report.md").read_text()
    assert "the paper says" in report and "7am" in report


def test_plan_covers_the_paper():
    specs = ReproductionPlan().specs()
    names = {s.name for s in specs}
    for h in ("1am", "7am", "1pm", "7pm"):
        assert f"exp1_{h}_paper" in names
    exp2 = [s for s in specs if s.name.startswith("exp2") and s.name.endswith("_paper")]
    assert [s.oltc_logic for s in exp2] == [False, True]
    assert all(s.hour == "7am" and s.oltc == OLTCConfig(dwell_time_s=75.0) for s in exp2)
    paper = next(s for s in specs if s.name == "exp1_7am_paper").mpc
    assert (paper.prediction_horizon, paper.control_horizon, paper.q, paper.r, paper.mu1,
            paper.mu2, paper.lam) == (10, 2, 10.0, 0.1, 1000.0, 1000.0, 0.0)


@pytest.fixture(scope="module")
def finished_runs(tmp_path_factory, synthetic_frame):
    """Seven finished runs (Experiments 1 and 2 of the paper's MPC, the exact MPC's 7am run, as
    synthetic frames) and the figures the serial writer draws of them after the runs."""
    import types

    from mvmpc.network import control_setup
    from mvmpc.studies.reproduce_figures import write_figures

    names = [s.name for s in ReproductionPlan().specs()][:7]
    results = {n: types.SimpleNamespace(frame=synthetic_frame(t_end=120.0,
                                                              tap_moves="oltc" in n))
               for n in names}
    return results, write_figures(tmp_path_factory.mktemp("after"), results, control_setup())


@pytest.mark.parametrize("mode", ["thread", "child", "after"])
def test_figures_drawn_during_the_runs_are_those_drawn_after(tmp_path, finished_runs, mode):
    import numpy as np
    from PIL import Image

    from mvmpc.network import control_setup
    from mvmpc.studies.reproduce_figures import FigureWriter

    results, serial = finished_runs
    writer = FigureWriter(tmp_path, control_setup(), mode=mode)
    for n, res in results.items():
        writer.add(n, res)
    during = writer.finish()
    # 8 + 2 figures of the paper's MPC, 2 of the exact one's 7am run; none for unfinished runs
    assert sorted(p.name for p in during) == sorted(p.name for p in serial)
    assert len(serial) == 12
    for a, b in zip(sorted(serial), sorted(during), strict=True):
        with Image.open(a) as ia, Image.open(b) as ib:
            assert ia.size == ib.size
            assert np.array_equal(np.asarray(ia), np.asarray(ib))


@pytest.mark.parametrize("mode", ["thread", "child", "after"])
def test_a_failing_figure_does_not_stop_the_others(tmp_path, synthetic_frame, mode):
    import types

    from mvmpc.network import control_setup
    from mvmpc.studies.reproduce_figures import FigureWriter

    writer = FigureWriter(tmp_path, control_setup(), mode=mode)
    broken = synthetic_frame(t_end=60.0).drop(columns=["t_s"])
    writer.add("exp1_7am_paper", types.SimpleNamespace(frame=broken))
    writer.add("exp1_1pm_paper", types.SimpleNamespace(frame=synthetic_frame(t_end=60.0)))
    with pytest.raises(Exception):  # noqa: B017 - whatever the plotting code raises
        writer.finish()
    assert (tmp_path / "fig05_exp1_1pm_voltages.png").stat().st_size > 500


def test_figures_split_with_a_child_process_are_the_serial_bytes(tmp_path, finished_runs):
    """write_figures draws about half of the figures in a forked child: the files are the bytes
    one process writes drawing them all."""
    from mvmpc.network import control_setup
    from mvmpc.report.fork_split import SPLIT_MIN, halves, run_each
    from mvmpc.studies import reproduce_figures as rf

    results, split = finished_runs
    jobs = [(f, results) for f in rf._figures(tmp_path) if f.ready(results)]
    costs = [rf._COST.get(f.kind, 1.0) for f, _ in jobs]
    assert len(jobs) >= SPLIT_MIN and all(len(h) for h in halves(costs))
    assert run_each(rf._tasks(jobs, control_setup())) == [None] * len(jobs)  # all here
    assert sorted(p.name for p in split) == sorted(f.path.name for f, _ in jobs)
    for p in split:
        assert (tmp_path / p.name).read_bytes() == p.read_bytes(), p.name


def test_a_failing_figure_in_a_split_draw_is_raised_and_the_others_written(tmp_path,
                                                                          synthetic_frame):
    import types

    from mvmpc.network import control_setup
    from mvmpc.studies.reproduce_figures import write_figures

    good = types.SimpleNamespace(frame=synthetic_frame(t_end=60.0))
    broken = types.SimpleNamespace(frame=synthetic_frame(t_end=60.0).drop(columns=["t_s"]))
    results = {"exp1_7am_paper": broken, "exp1_1pm_paper": good, "exp1_7pm_paper": good,
               "exp1_1am_paper": good}  # 8 figures, the two of 7am fail
    with pytest.raises(Exception):  # noqa: B017 - whatever the plotting code raises
        write_figures(tmp_path, results, control_setup())
    written = sorted(p.name for p in tmp_path.glob("*.png"))
    assert len(written) == 6 and not any("7am" in n for n in written)


def test_an_unknown_figure_mode_is_refused(tmp_path):
    from mvmpc.network import control_setup
    from mvmpc.studies.reproduce_figures import FigureWriter

    with pytest.raises(ValueError, match="figure mode must be one of after, thread, child"):
        FigureWriter(tmp_path, control_setup(), mode="fork")
