"""The strategy comparison (mvmpc.studies.compare): files, columns, strategies, physics."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest

from mvmpc.identification.config import IdentificationConfig
from mvmpc.studies.compare import (
    CSV_COLUMNS,
    LOCAL_STRATEGIES,
    MPC_STRATEGIES,
    OSC_LIMIT,
    STRATEGIES,
    compare,
    compare_runs,
    reversals,
    verdict,
)

QUICK_RUNS = ("exp1_7am", "exp2_7am")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    labels: list[str] = []
    result = compare(out, quick=True, progress=labels.append)
    return out, result, labels


@pytest.mark.slow
def test_quick_compare_writes_csv_markdown_and_figures(quick):
    out, result, labels = quick
    df = pd.read_csv(out / "compare.csv")
    assert tuple(df.columns) == CSV_COLUMNS
    assert len(df) == len(STRATEGIES) * len(QUICK_RUNS)
    for run in QUICK_RUNS:
        assert sorted(df[df.run == run].strategy) == sorted(STRATEGIES)
        assert (out / f"kpis_{run}.png").stat().st_size > 5000
        assert (out / f"n18_{run}.png").stat().st_size > 5000
    assert (df.status == "ok").all()
    md = (out / "compare.md").read_text(encoding="utf-8")
    assert "viol. integral (p.u.·s)" in md and "## Verdict (machine-generated)" in md
    for s in STRATEGIES:
        assert f"| {s} | exp1_7am |" in md
    assert "Oscillation metric" in md and "reversals" in md
    assert result["verdict"]["best_mpc"] in MPC_STRATEGIES
    assert isinstance(result["verdict"]["holds"], bool)
    assert result["statement"].splitlines()[1].startswith(("**Yes**", "**No**"))
    assert {"identification at 7am", "OPF references at 7am", "exp1_7am mpc_exact",
            "figures", "report"} <= set(labels)
    assert len(result["rows"]) == len(df)


@pytest.mark.slow
def test_provenance_records_each_model_s_identification_seeds(quick):
    out, _, _ = quick
    prov = json.loads((out / "compare.json").read_text(encoding="utf-8"))["provenance"]
    # compare identifies with the configuration's default seeds
    seeds = {f.name: f.default for f in dataclasses.fields(IdentificationConfig)
             if f.name in ("seed", "validation_seed")}
    assert prov["seed"] == {"pf_7am": seeds, "q_7am": seeds}


@pytest.mark.slow
def test_quick_compare_physics(quick):
    _, result, _ = quick
    df = pd.DataFrame(result["rows"]).set_index(["run", "strategy"])
    for run in QUICK_RUNS:
        none, fixed = df.loc[(run, "no_control")], df.loc[(run, "fixed_pf_0.95")]
        # unity power factor, fixed tap: no reactive energy, no tap operation
        assert none.tap_operations == 0
        assert none.dg_q_energy_mvarh == pytest.approx(0.0, abs=2e-3)
        # absorbing 0.95 on DG4-DG8 costs reactive energy (and losses) and lowers the feeder end
        assert fixed.dg_q_energy_mvarh > 0.1
        assert fixed.losses_mwh > none.losses_mwh
        assert fixed.n18_final_pu < none.n18_final_pu - 1e-3
        assert fixed.violation_integral_pus < none.violation_integral_pus
        # the relay sees the busbar at about 1.036 p.u. > 1.0125 and taps within the run
        assert df.loc[(run, "relay")].tap_operations >= 1
        for s in LOCAL_STRATEGIES:
            assert math.isnan(df.loc[(run, s)].slack_time_s)
            assert df.loc[(run, s)].step_time_median_us < 1000.0
        for s in MPC_STRATEGIES:
            if s in STRATEGIES:  # the defaults (mpc_fir is an option)
                assert df.loc[(run, s)].slack_time_s >= 0.0
    # Experiment 2 (loads N03, N18 off at 180 s) raises N18 without control
    assert df.loc[("exp2_7am", "no_control")].n18_max_pu > df.loc[("exp1_7am", "no_control")
                                                                  ].n18_max_pu + 0.01


def test_settled_max_violation_is_the_time_series_from_the_first_minute_on(quick):
    # recomputed from each job's recorded MV voltages: max(0, V - 1.1, 0.9 - V) over the buses
    # N02-N32 and the samples at t >= 60 s (the CSV keeps 10 digits: 1e-9 p.u. at 1.1 p.u.)
    out, result, _ = quick
    df = pd.DataFrame(result["rows"]).set_index(["run", "strategy"])
    earlier = 0
    for (run, strategy), row in df.iterrows():
        ts = pd.read_csv(out / "timeseries" / run / f"{strategy}.csv")
        vm = ts[[f"vm_pu:N{k:02d}" for k in range(2, 33)]].to_numpy(float)
        viol = np.maximum(0.0, np.maximum(vm - 1.1, 0.9 - vm)).max(axis=1)
        settled = viol[ts.t_s.to_numpy(float) >= 60.0].max()
        assert row.settle_s == 60.0
        assert row.max_violation_settled_pu == pytest.approx(settled, abs=2e-9)
        assert row.max_violation_pu == pytest.approx(viol.max(), abs=2e-9)
        earlier += row.max_violation_settled_pu < row.max_violation_pu - 1e-4
    # at 7am N18 starts above 1.1 for every strategy: the controlled ones bring it down, so
    # their largest violation is the initial one and the settled figure is smaller
    assert earlier >= len(MPC_STRATEGIES)


def test_subset_without_mpc_needs_no_model(tmp_path):
    labels: list[str] = []
    res = compare(tmp_path, quick=True, strategies=["no_control", "relay"], figures=False,
                  progress=labels.append)
    assert "identification at 7am" not in labels
    df = pd.read_csv(tmp_path / "compare.csv")
    assert sorted(set(df.strategy)) == ["no_control", "relay"]
    assert res["verdict"]["best_mpc"] is None and not res["verdict"]["holds"]
    assert "No MPC variant" in (tmp_path / "compare.md").read_text(encoding="utf-8")


def test_given_runs_are_the_benchmark_comparison_s_runs(tmp_path):
    """compare(runs=...) on the benchmark runs those runs (it used to run Experiments 1 and 2
    whatever was given): one 30-s run at 1pm, its load step at 10 s."""
    from mvmpc.plant.events import LoadScale
    from mvmpc.studies.strategy_context import CompareRun

    run = CompareRun("step_1pm", 1, "1pm", 30.0, (LoadScale(10.0, "N18", 1.5),))
    compare(tmp_path, runs=[run], strategies=["no_control"], figures=False)
    df = pd.read_csv(tmp_path / "compare.csv")
    assert list(df.run) == ["step_1pm"] and list(df.strategy) == ["no_control"]
    frame = pd.read_csv(tmp_path / "timeseries" / "step_1pm" / "no_control.csv")
    assert frame.t_s.iloc[-1] == pytest.approx(30.0)
    # the load step shows: N18's voltage moves at 10 s and not before
    v = frame["vm_pu:N18"]
    before, after = v[frame.t_s < 10.0], v[frame.t_s > 10.5]
    assert before.max() - before.min() < 1e-6 < abs(after.iloc[-1] - before.iloc[-1])
    with pytest.raises(ValueError, match=r"run hour\(s\) \['3am'\] not among"):
        compare(tmp_path / "bad", runs=[CompareRun("x", 1, "3am", 30.0)])
    with pytest.raises(ValueError, match="runs is empty"):
        compare(tmp_path / "bad", runs=[])


def test_figures_drawn_during_the_jobs_are_the_bytes_drawn_after(tmp_path, monkeypatch):
    """Each run's KPI bars and N18 overlay are drawn by a forked child as soon as the run's
    strategies have ended: the files equal those one process draws after the jobs."""
    import os

    from mvmpc.studies import compare_outputs

    early: list[set[str]] = []
    collect = compare_outputs.EarlyFigures.collect

    def recording(self):
        got = collect(self)
        early.append(got)
        return got

    monkeypatch.setattr(compare_outputs.EarlyFigures, "collect", recording)
    compare(tmp_path / "early", quick=True, strategies=["no_control"])
    assert early == [{f"{k}_{r}.png" for k in ("kpis", "n18") for r in ("exp1_7am", "exp2_7am")}]
    monkeypatch.delattr(os, "fork")  # every figure in this process, after the jobs
    compare(tmp_path / "after", quick=True, strategies=["no_control"])
    assert early[-1] == set()
    pngs = sorted(p.name for p in (tmp_path / "early").glob("*.png"))
    assert len(pngs) == 6 and pngs == sorted(p.name for p in (tmp_path / "after").glob("*.png"))
    for name in pngs:
        assert (tmp_path / "early" / name).read_bytes() == (tmp_path / "after" / name).read_bytes()
    # a child that fails: this process draws its figures again, the same bytes
    monkeypatch.undo()
    monkeypatch.setattr(compare_outputs.EarlyFigures, "collect", recording)
    parent, plot_n18 = os.getpid(), compare_outputs.plot_n18

    def fails_in_a_child(*args, **kwargs):
        if os.getpid() != parent:
            raise RuntimeError("a child's figure failed")
        return plot_n18(*args, **kwargs)

    monkeypatch.setattr(compare_outputs, "plot_n18", fails_in_a_child)
    res = compare(tmp_path / "redrawn", quick=True, strategies=["no_control"])
    assert early[-1] == set()  # both children failed (each run's n18 figure)
    assert not json.loads((tmp_path / "redrawn" / "compare.json").read_text()).get("write_errors")
    assert sorted(p.name for p in res["files"]["figures"]) == pngs
    for name in pngs:
        redrawn = (tmp_path / "redrawn" / name).read_bytes()
        assert redrawn == (tmp_path / "after" / name).read_bytes()


def test_unknown_strategy_is_named(tmp_path):
    with pytest.raises(ValueError, match="mpc_magic"):
        compare(tmp_path, quick=True, strategies=["mpc_magic"])


def test_runs():
    full = compare_runs()
    assert [r.name for r in full] == ["exp1_1am", "exp1_7am", "exp1_1pm", "exp1_7pm",
                                      "exp2_7am"]
    assert all(r.duration_s == 800.0 for r in full)
    assert len(full[0].events) == 6 and len(full[-1].events) == 2
    assert [(r.name, r.duration_s) for r in compare_runs(quick=True)] == [
        ("exp1_7am", 200.0), ("exp2_7am", 200.0)]
    with pytest.raises(ValueError, match="3am"):
        compare_runs(("3am",))


@pytest.mark.parametrize(
    ("x", "h", "n"),
    [
        ([0, 1, 0, 1, 0], 0.5, 3),
        ([0, 0.1, 0, 0.1, 0], 0.5, 0),  # inside the hysteresis
        ([0, 1, 2, 3], 0.5, 0),  # monotone
        ([1.0, 0.9, 0.95, 0.9, 0.95], 0.01, 3),
        ([0, 1, 0.6, 1.2], 0.5, 0),  # the dip of 0.4 is inside the hysteresis
        ([0, 1, 0.4, 1.2], 0.5, 2),
        ([0, np.nan, 1, 0], 0.5, 1),  # NaN skipped
        ([], 0.5, 0),
    ],
)
def test_reversals(x, h, n):
    assert reversals(x, h) == n


def _table(vi, taps=None, osc=None):
    rows = []
    for (run, s), v in vi.items():
        rows.append({"run": run, "strategy": s, "status": "ok", "error": "",
                     "violation_integral_pus": v,
                     "tap_operations": (taps or {}).get((run, s), 0),
                     "osc_reversals": (osc or {}).get((run, s), 0)})
    return pd.DataFrame(rows)


# the tables below leave out mvmpc's own MPC (the default candidate when it ran), so the verdict
# falls back to the best MPC variant, as it did before that MPC existed
OLD = tuple(s for s in STRATEGIES if s not in ("mpc", "ofo"))


def test_verdict_holds_when_the_best_mpc_beats_everything():
    vi = {(r, s): (0.0 if s == "mpc_exact" else 1.0 + i)
          for r in ("a", "b") for i, s in enumerate(OLD)}
    v = verdict(_table(vi), expected=OLD)
    assert v.best == "mpc_exact" and v.holds and not v.failures
    assert "**Yes**" in v.lines[1]


def test_verdict_says_what_fails_with_numbers():
    vi = {(r, s): (0.5 if s == "mpc_exact" else 1.0) for r in ("a", "b") for s in OLD}
    vi[("b", "relay")] = 0.25
    taps = {("a", "mpc_exact"): 3, ("a", "relay"): 2}
    osc = {("b", "mpc_exact"): OSC_LIMIT}
    v = verdict(_table(vi, taps, osc), expected=OLD)
    assert v.best == "mpc_exact" and not v.holds
    text = "\n".join(v.lines)
    assert "**No**" in text
    assert "b: mpc_exact has a larger violation integral than relay (0.5 vs 0.25" in text
    assert "a: mpc_exact makes more tap operations than the relay (3 vs 2)" in text
    assert f"b: mpc_exact oscillates ({OSC_LIMIT} reversals" in text


def test_verdict_reports_ties_separately():
    vi = {(r, s): (0.0 if s in ("mpc_exact", "qu_eu") else 1.0)
          for r in ("a",) for s in OLD}
    v = verdict(_table(vi), expected=OLD)
    assert v.holds
    assert any("Ties" in line and "qu_eu" in line for line in v.lines)


def test_explain_losses_names_the_winner_and_the_bus():
    import pandas as pd

    from mvmpc.studies.compare import explain_losses

    table = pd.DataFrame([
        {"strategy": "a", "run": "r", "violation_integral_pus": 1.0, "dg_q_energy_mvarh": 2.0,
         "losses_mwh": 0.1, "tap_operations": 0},
        {"strategy": "b", "run": "r", "violation_integral_pus": 0.5, "dg_q_energy_mvarh": 3.0,
         "losses_mwh": 0.2, "tap_operations": 1},
    ])
    frame = pd.DataFrame({"t_s": [0.0, 1.0, 2.0], "vm_pu:N01": [1.0] * 3,
                          "vm_pu:N14": [1.0, 1.12, 1.05], "vm_pu:N18": [1.09, 1.1, 1.1]})
    lines = explain_losses(table, {"r": {"a": frame}}, "a")
    assert "b wins" in lines[0] and "0.0200 p.u. at N14 at t = 1 s" in lines[0]
    assert explain_losses(table, {}, "b") == []  # b wins everywhere: nothing to explain


def test_strategy_labels_drop_the_oltc_logic_on_a_net_without_oltc():
    from mvmpc.studies.compare import MPC_STRATEGIES, STRATEGY_LABELS, strategy_label

    for s in MPC_STRATEGIES:
        assert strategy_label(s) == STRATEGY_LABELS[s]
        assert "OLTC" not in strategy_label(s, has_oltc=False), s
    assert strategy_label("mpc", has_oltc=False).endswith("step reserve")
    assert strategy_label("mpc_paper", has_oltc=False) == "paper MPC (λ = 0)"
    assert strategy_label("not_a_strategy") == "custom strategy"
