"""The content-keyed cache of identify_on_net: a hit is the model the experiments give."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from mvmpc.identification.run import identify_on_net
from mvmpc.network import benchmark_net, control_setup
from mvmpc.plant import PlantConfig

SETUP = control_setup()


@pytest.fixture(scope="module")
def first():
    # a plant configuration no other test uses, so this call runs the experiments
    cfg = PlantConfig(tap_operating_time_s=4.5)
    return cfg, identify_on_net(benchmark_net("7am"), "7am", plant_config=cfg, validate=False)


def _same_model(a, b) -> None:
    np.testing.assert_array_equal(a.g, b.g)
    np.testing.assert_array_equal(a.gamma, b.gamma)
    assert repr(a.info) == repr(b.info) and a.input_names == b.input_names


@pytest.mark.slow
def test_a_hit_is_the_model_the_experiments_give(first):
    cfg, res = first
    assert not res.cached
    again = identify_on_net(benchmark_net("7am"), "7am", plant_config=copy.deepcopy(cfg),
                            validate=False)  # equal content, other objects
    assert again.cached
    solved = identify_on_net(benchmark_net("7am"), "7am", plant_config=cfg, validate=False,
                             cache=False)
    assert not solved.cached
    _same_model(res.model, solved.model)
    _same_model(again.model, solved.model)


@pytest.mark.slow
def test_hits_are_independent_copies(first):
    cfg, _ = first
    a = identify_on_net(benchmark_net("7am"), "7am", plant_config=cfg, validate=False)
    with pytest.raises(ValueError, match="read-only"):
        a.model.g[0, 0, 0] = 0.0  # models are immutable anyway
    a.model.info["step_sizes"].clear()  # but nested info is plain data
    b = identify_on_net(benchmark_net("7am"), "7am", plant_config=cfg, validate=False)
    assert b.cached and b.model.info["step_sizes"]
    assert b.model is not a.model and b.model.g is not a.model.g


@pytest.mark.slow
def test_a_changed_net_or_setting_is_a_new_key(first):
    cfg, res = first
    net = benchmark_net("7am")
    net.sgen.loc[net.sgen.name == "DG5", "p_mw"] *= 0.8  # modified in place
    changed = identify_on_net(net, "7am", plant_config=cfg, validate=False)
    assert not changed.cached
    assert not np.array_equal(changed.model.g, res.model.g)
    other_cfg = identify_on_net(benchmark_net("7am"), "7am", validate=False,
                                plant_config=PlantConfig(tap_operating_time_s=4.25))
    assert not other_cfg.cached


@pytest.mark.slow
def test_the_held_out_fit_run_beside_the_experiments_and_the_caller_is_the_serial_one():
    # identify_on_net runs the held-out experiment in a thread beside the step experiments and,
    # deferred, beside the caller's own work: its fit is the one of a serial validation
    from mvmpc.identification.validation import validate_model
    from mvmpc.plant import Plant

    cfg = PlantConfig(tap_operating_time_s=5.5)  # a key no other test uses
    net = benchmark_net("7am")
    deferred = identify_on_net(net, "7am", plant_config=cfg, defer_validation=True)
    assert deferred.validation is None and deferred.pending is not None
    assert deferred.summary()["validation"] == "pending"
    # a second caller of the same content shares the one background computation
    again = identify_on_net(net, "7am", plant_config=cfg, defer_validation=True)
    assert again.cached and again.pending is deferred.pending
    waited = identify_on_net(net, "7am", plant_config=cfg)  # the default waits for it
    assert waited.pending is None and waited.validation_wall_s > 0
    done = deferred.resolved()
    assert done.validation is not waited.validation  # each resolution is its own copy
    base = Plant(net, cfg, initial_pf=dict.fromkeys(SETUP.manipulated_dgs, 1.0))
    serial = validate_model(done.model, lambda: copy.deepcopy(base), done.config)
    for res in (done, waited):
        np.testing.assert_array_equal(res.validation.record.y, serial.record.y)
        for out, stats in serial.summary().items():
            assert res.validation.summary()[out] == stats


def test_a_failed_validation_is_raised_where_it_is_waited_for(monkeypatch):
    from mvmpc.identification import run

    def broken(*_a, **_k):
        raise RuntimeError("plant exploded")

    monkeypatch.setattr(run, "prbs_experiment", broken)
    cfg = PlantConfig(tap_operating_time_s=7.5)
    res = identify_on_net(benchmark_net("7am"), "7am", plant_config=cfg, cache=False,
                          defer_validation=True)
    assert res.model is not None  # the model does not wait for the validation
    with pytest.raises(RuntimeError, match="plant exploded"):
        res.resolved()
