"""On a user's net ``compare`` runs, by default, nothing that needs a model identified on the
plant: the paper's MPC variants are skipped with the identification they would take, and run
when named (``--strategies auto,mpc_paper``, ``all``, a configuration's ``strategies:``).

The experiment count the reason states is checked against the experiments the identification
really simulates (the records :func:`~mvmpc.identification.experiments.step_experiments`
returns, plus its free response), and "no identification" by making every identification
entry point raise.
"""

from __future__ import annotations

import json

import pytest

import mvmpc.identification.experiments as experiments
import mvmpc.identification.run as id_run
from mvmpc.cli import main
from mvmpc.network.user_config import ConfigError
from mvmpc.plant.events import LoadScale
from mvmpc.studies.compare import compare
from mvmpc.studies.compare_config import compare_config_from_mapping
from mvmpc.studies.strategies import REGISTRY, STRATEGIES, CompareRun

#: The registry's defaults that need a model identified on the plant (pf or Q inputs).
IDENTIFIED = tuple(n for n in STRATEGIES if REGISTRY[n].needs.pf_model
                   or REGISTRY[n].needs.q_model)


def _run(cc) -> CompareRun:
    load = str(cc.net.load.sort_values("p_mw").name.iloc[-1])
    return CompareRun("short", 1, "base", 20.0, (LoadScale(6.0, load, 1.3),))


def _no_identification(*_a, **_k):
    raise AssertionError("a plant identification ran")


def test_the_paper_mpc_variants_are_named_to_run():
    assert IDENTIFIED == ("mpc_paper", "mpc_exact", "mpc_smooth", "mpc_per_node", "mpc_q",
                          "mpc_q_best")


def test_default_set_on_a_user_net_identifies_nothing(make_nets, tmp_path, monkeypatch):
    cc = compare_config_from_mapping({}, make_nets.cigre_mv())
    n_in, n_meas = len(cc.setup.manipulated_dgs), len(cc.setup.measured_disturbance_dgs)
    assert (n_in, n_meas) == (1, 8)
    monkeypatch.setattr(id_run, "_identify", _no_identification)
    monkeypatch.setattr(experiments, "step_experiments", _no_identification)
    out = compare(tmp_path, net=cc.net, setup=cc.setup, runs=[_run(cc)], figures=False)
    ran = {r["strategy"] for r in out["rows"]}
    assert ran == {"no_control", "fixed_pf_0.95", "cosphi_p", "qu_ieee1547", "qu_eu", "mpc",
                   "ofo"}
    rec = json.loads((tmp_path / "compare.json").read_text())
    assert set(rec["skipped"]) == set(IDENTIFIED) | {"relay", "mpc_scheduled"}
    # the free response, one step per manipulated DG, one per measured DG's P and one per Q
    n_exp = 1 + n_in + 2 * n_meas
    for name in IDENTIFIED:
        why = rec["skipped"][name]
        assert "needs a plant identification" in why and f"{n_exp} step experiments" in why
        assert "--strategies auto,NAME" in why
    assert rec["strategy_choice"].startswith("auto")
    assert not (tmp_path / "model_base.npz").exists()
    # skipped, not missing: the statement does not fail for them
    assert "missing" not in out["statement"]
    assert ("mpc_paper, mpc_exact, mpc_smooth, mpc_per_node (needs a plant identification"
            in out["statement"])
    # the hint to stress the net comes exactly when nothing ever left the band
    calm = all(r["violation_integral_pus"] == 0.0 for r in out["rows"])
    assert bool(out["hint"]) == calm
    assert ("Nothing left" in (tmp_path / "compare.md").read_text(encoding="utf-8")) == calm


def test_a_named_variant_runs_on_its_identified_model(make_nets, tmp_path, monkeypatch):
    cc = compare_config_from_mapping({"manipulated_dgs": ["WKA 7"],
                                      "measured_disturbance_dgs": []}, make_nets.cigre_mv())
    simulated = []
    real = experiments.step_experiments

    def counting(make_plant, config):
        records, free = real(make_plant, config)
        simulated.append(len(records) + (free is not None))
        return records, free

    monkeypatch.setattr(experiments, "step_experiments", counting)
    id_run._cached_identify.cache_clear()  # identify here, not from another test's result
    out = compare(tmp_path, net=cc.net, setup=cc.setup, runs=[_run(cc)], figures=False,
                  strategies=["auto", "mpc_paper"])
    rows = {r["strategy"]: r for r in out["rows"]}
    assert rows["mpc_paper"]["status"] == "ok" and "mpc" in rows and "no_control" in rows
    assert list(rows).index("mpc_paper") < list(rows).index("mpc")  # the registry's order
    assert simulated == [2]  # the pf model only: free response + WKA 7's pf step
    rec = json.loads((tmp_path / "compare.json").read_text())
    assert "mpc_paper" not in rec["skipped"]
    assert "2 step experiments" in rec["skipped"]["mpc_exact"]
    assert (tmp_path / "model_base.npz").is_file()
    assert rec["strategy_choice"].startswith("given: auto, mpc_paper")


def test_config_strategies_are_checked_and_all_is_every_default(make_nets):
    net = make_nets.cigre_mv()
    assert compare_config_from_mapping({}, net).strategies is None
    assert compare_config_from_mapping({"strategies": "all"}, net).strategies == ["all"]
    assert compare_config_from_mapping({"strategies": ["auto", "mpc_q"]}, net).strategies == [
        "auto", "mpc_q"]
    with pytest.raises(ConfigError) as exc:
        compare_config_from_mapping({"strategies": ["auto", "mpc_bogus"]}, net)
    assert exc.value.field == "strategies[1]" and "mpc_bogus" in str(exc.value)


def test_benchmark_default_set_is_unchanged():
    from mvmpc.network import control_setup
    from mvmpc.studies.compare import _choose_strategies, compare_runs
    from mvmpc.studies.compare_study import CompareStudy

    study = CompareStudy(setup=control_setup(), runs=compare_runs(quick=True), hours=("7am",),
                   op_model="7am")
    for given in (None, ["auto"], ["all"]):
        entries, left_out, _ = _choose_strategies(given, study, None)
        assert tuple(entries) == STRATEGIES and left_out == {}


def test_cli_refuses_an_unknown_strategy(tmp_path, capsys):
    code = main(["compare", "--out", str(tmp_path / "x"), "--strategies", "auto,nope"])
    err = capsys.readouterr().err
    assert code == 2 and "nope" in err and len(err.strip().splitlines()) == 1
