"""Sweep files: validation and the deterministic, paired expansion into scenarios."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mvmpc.plant.events import DGPowerStep, LoadDisconnect, LoadScale
from mvmpc.scenarios.experiments import experiment1_events
from mvmpc.studies.sweep_scenarios import expand, sample_events
from mvmpc.studies.sweep_spec import (
    SWEEP_STRATEGIES,
    SweepSpecError,
    load_sweep_spec,
    sweep_spec_from_mapping,
)


def spec_data(**kw):
    data = {
        "name": "t", "seed": 11, "n_samples": 4, "duration_s": 200,
        "operating_points": ["7am", "1pm"], "strategies": ["qu_eu", "mpc_exact"],
        "plant": "quasi_static",
        "disturbances": [
            {"kind": "dg_step", "dg": ["DG5", "DG8"], "final_mw": {"uniform": [1, 3.5]},
             "t_s": {"uniform": [10, 150]}},
            {"kind": "load_scale", "name": "ld", "load": ["N08", "N16"],
             "factor": {"normal": [1.0, 0.3], "min": 0.2, "max": 2.0}, "t_s": 40},
            {"kind": "load_disconnect", "load": "N03", "t_s": {"choice": [60, 120]},
             "probability": 0.5},
        ],
    }
    data.update(kw)
    return data


def test_expansion_order_and_pairing():
    spec = sweep_spec_from_mapping(spec_data())
    scs = expand(spec, {"pf": "a" * 64})
    assert len(scs) == 4 * 2 * 2
    assert [(s.sample, s.hour, s.strategy) for s in scs[:4]] == [
        (0, "7am", "qu_eu"), (0, "7am", "mpc_exact"), (0, "1pm", "qu_eu"), (0, "1pm", "mpc_exact")]
    assert len({s.scenario_id for s in scs}) == len(scs)
    for i in range(4):
        same = [s for s in scs if s.sample == i]
        assert len({s.events for s in same}) == 1  # every strategy and hour sees the same events
        assert len({tuple(sorted(s.params.items())) for s in same}) == 1
    assert scs[0].model_sha256 is None and scs[1].model_sha256 == "a" * 64


def test_draws_follow_the_documented_seed_sequence():
    """Sample i, disturbance j: default_rng(SeedSequence(seed).spawn(i+1)[i].spawn(j+1)[j])."""
    spec = sweep_spec_from_mapping(spec_data(seed=123))
    for i in range(3):
        _, params = sample_events(spec, i)
        child = np.random.SeedSequence(123).spawn(i + 1)[i].spawn(1)[0]
        rng = np.random.default_rng(child)
        active = rng.random() < 1.0
        dg = ["DG5", "DG8"][int(rng.integers(2))]
        final = rng.uniform(1, 3.5)
        t = rng.uniform(10, 150)
        assert params["d0_active"] is active
        assert params["d0_dg"] == dg
        assert params["d0_final_mw"] == final and params["d0_t_s"] == t


def test_events_match_the_sampled_parameters():
    spec = sweep_spec_from_mapping(spec_data())
    for i in range(spec.n_samples):
        events, p = sample_events(spec, i)
        assert DGPowerStep(p["d0_t_s"], p["d0_dg"], p["d0_final_mw"]) in events
        assert LoadScale(40.0, p["ld_load"], p["ld_factor"]) in events
        assert 0.2 <= p["ld_factor"] <= 2.0
        assert p["d2_t_s"] in (60.0, 120.0)
        assert (LoadDisconnect(p["d2_t_s"], "N03") in events) is p["d2_active"]
        assert len(events) == 2 + p["d2_active"]


def test_same_seed_same_scenarios_other_seed_others():
    a = expand(sweep_spec_from_mapping(spec_data()))
    b = expand(sweep_spec_from_mapping(spec_data()))
    c = expand(sweep_spec_from_mapping(spec_data(seed=12)))
    assert [s.scenario_id for s in a] == [s.scenario_id for s in b]
    assert [s.events for s in a] == [s.events for s in b]
    assert not {s.scenario_id for s in a} & {s.scenario_id for s in c}


def test_ids_are_stable_for_unchanged_content_and_change_with_it():
    base = expand(sweep_spec_from_mapping(spec_data()), {"pf": "a" * 64})
    ids = {(s.sample, s.hour, s.strategy): s.scenario_id for s in base}
    # more samples and one strategy fewer: the common scenarios keep their ids
    more = expand(sweep_spec_from_mapping(spec_data(n_samples=7, strategies=["mpc_exact"])),
                  {"pf": "a" * 64})
    for s in more:
        if s.sample < 4:
            assert ids[(s.sample, s.hour, s.strategy)] == s.scenario_id
    # a new model changes the MPC ids only
    other_model = expand(sweep_spec_from_mapping(spec_data()), {"pf": "b" * 64})
    for s in other_model:
        same = ids[(s.sample, s.hour, s.strategy)] == s.scenario_id
        assert same is (s.strategy == "qu_eu")
    # a changed distribution, run length or plant changes every id
    for kw in ({"duration_s": 201}, {"plant": "rms"}, {"record_s": 0.5}):
        changed = expand(sweep_spec_from_mapping(spec_data(**kw)), {"pf": "a" * 64})
        assert not {s.scenario_id for s in changed} & set(ids.values()), kw


def test_adding_a_disturbance_keeps_the_draws_of_the_others():
    d = spec_data()
    extra = spec_data()
    extra["disturbances"] = [*d["disturbances"],
                             {"kind": "dg_step", "dg": "DG6", "final_mw": 2.0, "t_s": 30}]
    a = sweep_spec_from_mapping(d)
    b = sweep_spec_from_mapping(extra)
    for i in range(4):
        pa, pb = sample_events(a, i)[1], sample_events(b, i)[1]
        assert {k: pb[k] for k in pa} == pa


def test_distributions_statistics():
    """Many samples: the draws follow the stated distributions (loose statistical bounds)."""
    n = 4000
    spec = sweep_spec_from_mapping(spec_data(n_samples=n, operating_points=["7am"],
                                             strategies=["qu_eu"]))
    params = [sample_events(spec, i)[1] for i in range(n)]
    final = np.array([p["d0_final_mw"] for p in params])
    assert final.min() >= 1.0 and final.max() <= 3.5
    # uniform on [1, 3.5]: mean 2.25, std 2.5 / sqrt(12)
    assert abs(final.mean() - 2.25) < 4 * (2.5 / math.sqrt(12)) / math.sqrt(n)
    active = np.array([p["d2_active"] for p in params], dtype=float)
    assert abs(active.mean() - 0.5) < 4 * 0.5 / math.sqrt(n)
    dgs = [p["d0_dg"] for p in params]
    assert abs(dgs.count("DG5") / n - 0.5) < 4 * 0.5 / math.sqrt(n)
    fac = np.array([p["ld_factor"] for p in params])
    assert fac.min() >= 0.2 and fac.max() <= 2.0
    assert abs(np.median(fac) - 1.0) < 0.03


def test_base_disturbances_are_cut_to_the_run():
    spec = sweep_spec_from_mapping(spec_data(base_disturbances="experiment1", disturbances=[],
                                             duration_s=250))
    sc = expand(spec)[0]
    assert list(sc.events) == [e for e in experiment1_events() if e.t_s <= 250]
    assert sc.params == {}


def test_strategies_offered():
    assert "mpc_scheduled" not in SWEEP_STRATEGIES
    assert {"no_control", "qu_eu", "mpc_exact", "mpc_q"} <= set(SWEEP_STRATEGIES)


@pytest.mark.parametrize(("kw", "field", "fragment"), [
    ({"n_samples": 1.5}, "n_samples", "integer"),
    ({"record_s": 5}, "record_s", "(0, 2]"),
    ({"operating_points": ["7am", "7am"]}, "operating_points", "twice"),
])
def test_mapping_errors_name_the_field(kw, field, fragment):
    with pytest.raises(SweepSpecError) as info:
        sweep_spec_from_mapping(spec_data(**kw), label="my.yaml")
    assert info.value.field == field
    assert str(info.value).startswith(f"my.yaml: {field}: ")
    assert fragment in str(info.value)


def test_several_problems_are_counted(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("name: x\nseed: -1\nn_samples: 0\nduration_s: 10\noperating_points: [7am]\n"
                 "strategies: [qu_eu]\n", encoding="utf-8")
    with pytest.raises(SweepSpecError) as info:
        load_sweep_spec(p)
    assert [f for f, _ in info.value.problems] == ["seed", "n_samples"]
    assert "(and 1 more: n_samples)" in str(info.value)


def test_unreadable_file(tmp_path):
    with pytest.raises(SweepSpecError, match="cannot read the sweep file"):
        load_sweep_spec(tmp_path / "missing.yaml")
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(b"name: caf\xe9\n")
    with pytest.raises(SweepSpecError, match="not UTF-8"):
        load_sweep_spec(bad)


def test_examples_are_valid():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    files = sorted((root / "examples" / "sweep").glob("*.yaml"))
    assert len(files) >= 3
    for f in files:
        if f.name == "user_net.yaml":  # for any net (--net): checked on the 33-bus example
            from mvmpc.studies.sweep_net import prepare_sweep_net

            sn, spec = prepare_sweep_net(load_sweep_spec(f, user_net=True),
                                         net=str(root / "examples" / "case33bw" / "net.json"))
            assert expand(spec, net_key=sn.key, ratings=sn.names.ratings)
        else:
            assert expand(load_sweep_spec(f))


def test_auto_on_the_benchmark():
    from mvmpc.studies.sweep_spec import SWEEP_STRATEGIES, benchmark_names

    spec = sweep_spec_from_mapping(spec_data(
        strategies=["auto"], operating_points=["7am"], n_samples=3,
        disturbances=[{"kind": "dg_step", "dg": "auto", "final_pu": {"uniform": [0.1, 0.9]},
                       "t_s": 30},
                      {"kind": "load_scale", "load": "auto", "factor": 1.5, "t_s": 40}]))
    scs = expand(spec)
    assert list(dict.fromkeys(sc.strategy for sc in scs)) == list(SWEEP_STRATEGIES)
    assert {sc.params["d0_dg"] for sc in scs} <= {"DG4", "DG5", "DG6", "DG7", "DG8"}
    rating = {"DG4": 4.0, "DG5": 6.875, "DG6": 6.875, "DG7": 6.875, "DG8": 6.875}  # MVA
    for sc in scs:  # final_pu is a fraction of the drawn DG's rating
        assert sc.params["d0_final_mw"] == pytest.approx(
            rating[sc.params["d0_dg"]] * sc.params["d0_final_pu"], rel=1e-15)
    assert {sc.params["d1_load"] for sc in scs} <= set(benchmark_names().loads_by_p[:5])
