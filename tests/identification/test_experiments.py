"""Identification experiments against a known linear plant (LinearTestPlant)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from linear_test_plant import LinearTestPlant, hook_set_p_ref

from mvmpc.identification import (
    IdentificationConfig,
    ImpulseResponseModel,
    PlantLike,
    evaluate,
    identify_fir,
    identify_step,
    prbs_experiment,
    step_experiments,
    validate_model,
)

# Stated tolerances.
STEP_RTOL = 1e-9  # step method, noise-free: exact up to round-off (max-abs error / max-abs value)
FIR_REL_ERR = 0.10  # LS FIR with 1e-4 p.u. noise: ||g_hat - g|| / ||g|| per coefficient block
HELD_OUT_NRMSE = 0.90  # held-out fit per output with 1e-4 p.u. noise


def rel_err(est: np.ndarray, true: np.ndarray) -> float:
    return float(np.linalg.norm(est - true) / np.linalg.norm(true))


@pytest.fixture(scope="module")
def step_result(make_plant, config):
    return identify_step(make_plant, config, operating_point="test", network="linear-test")


@pytest.fixture(scope="module")
def fir_result(make_plant, config):
    return identify_fir(make_plant, config, operating_point="test", network="linear-test")


def test_test_plant_is_plantlike(make_plant) -> None:
    assert isinstance(make_plant(), PlantLike)


# --------------------------------------------------------------------- steps
@pytest.mark.parametrize("solver", ["difference", "joint"])
@pytest.mark.parametrize("subtract_free", [True, False])
def test_step_recovers_analytic_impulse_response(
    system, make_plant, config, solver: str, subtract_free: bool
) -> None:
    cfg = dataclasses.replace(config, step_solver=solver, subtract_free_response=subtract_free)
    mdl = identify_step(make_plant, cfg).model
    g, gamma = system.impulse_response(cfg.M)
    assert mdl.g.shape == g.shape and mdl.gamma.shape == gamma.shape
    assert np.max(np.abs(mdl.g - g)) <= STEP_RTOL * np.max(np.abs(g))
    assert np.max(np.abs(mdl.gamma - gamma)) <= STEP_RTOL * np.max(np.abs(gamma))


def test_step_model_metadata_and_records(step_result, config) -> None:
    mdl = step_result.model
    assert mdl.method == "step" and mdl.network == "linear-test"
    assert mdl.operating_point == "test"
    assert mdl.input_names == ("pf_ref:DG4", "pf_ref:DG5")
    assert mdl.disturbance_names == ("p_mw:DG1", "q_mvar:DG1", "p_mw:DG2", "q_mvar:DG2")
    assert set(step_result.records) == set(mdl.input_names) | set(mdl.disturbance_names)
    assert step_result.free is not None
    k0 = config.step_index
    for name, rec in step_result.records.items():
        assert rec.n_samples == config.step_record_length
        assert rec.step_channel == name
        assert np.all(rec.y[: k0 + 1] == 0.0)  # nothing moves before the step shows
    # pf steps go down by pf_step; P/Q steps are -10 % of the 5 MVA rating
    assert step_result.step_sizes["pf_ref:DG4"] == -config.pf_step
    assert step_result.step_sizes["p_mw:DG1"] == pytest.approx(-0.5)
    assert step_result.step_sizes["q_mvar:DG2"] == pytest.approx(-0.5)
    # the measured disturbance is not an ideal step: actuator lag and a P -> Q kick
    rec = step_result.records["p_mw:DG1"]
    assert not np.allclose(rec.d[:, 0], rec.d_ref[:, 0])
    assert np.max(np.abs(rec.d[:, 1])) > 1e-3
    np.testing.assert_allclose(rec.d[-1, 0], -0.5, rtol=1e-6)
    assert mdl.info["settling_tail"]["pf_ref:DG4"] < 1e-4
    # over the whole record, incl. the n_extra samples beyond M (truncation)
    assert min(min(v) for v in mdl.info["record_nrmse"].values()) > 1 - 1e-5


def test_p_step_sign_flips_to_stay_in_range(system, make_plant, config) -> None:
    cfg = dataclasses.replace(config, p_step_frac=-0.5)  # -2.5 MW would go below 0 for P0 < 2.5
    records, _ = step_experiments(make_plant, cfg)
    for j, dg in enumerate(system.disturbance_dgs):
        size = records[f"p_mw:{dg}"].step_size
        expected = 2.5 if system.p0[j] < 2.5 else -2.5
        assert size == pytest.approx(expected)


def test_only_changes_are_sent(system, config) -> None:
    plants: list[LinearTestPlant] = []

    def make():
        plants.append(LinearTestPlant(system))
        return plants[-1]

    step_experiments(make, config)
    # free, 2 pf steps, 2 x (P step via hook: no apply, Q step: one apply)
    assert [p.n_apply for p in plants] == [0, 1, 1, 0, 1, 0, 1]


# ------------------------------------------------------------------ LS FIR fit
def test_fir_recovers_impulse_response_with_noise(system, fir_result, config) -> None:
    g, gamma = system.impulse_response(config.M)
    mdl = fir_result.model
    assert mdl.method == "fir-ls"
    assert rel_err(mdl.g, g) < FIR_REL_ERR
    assert rel_err(mdl.gamma, gamma) < FIR_REL_ERR
    # the residual is the measurement noise
    np.testing.assert_allclose(fir_result.regressor.residual_std_, config.noise_std_vm_pu, rtol=0.1)
    assert fir_result.record.n_samples == config.prbs_n_samples


def test_fir_held_out_validation(fir_result, make_plant, config) -> None:
    val = validate_model(fir_result.model, make_plant, config)
    assert val.record.label == f"prbs:seed={config.validation_seed}"
    assert not np.array_equal(val.record.u, fir_result.record.u)  # really new data
    assert val.nrmse.shape == (3,)
    assert np.all(val.nrmse > HELD_OUT_NRMSE), val.summary()
    assert np.all(val.vaf > 0.99), val.summary()
    assert np.all(val.vaf >= val.nrmse)


def test_step_and_fir_agree(step_result, fir_result) -> None:
    assert rel_err(fir_result.model.g, step_result.model.g) < FIR_REL_ERR
    assert rel_err(fir_result.model.gamma, step_result.model.gamma) < FIR_REL_ERR
    # and the step model explains the noisy random-binary record down to the noise
    val = evaluate(step_result.model, fir_result.record)
    assert np.all(val.nrmse > HELD_OUT_NRMSE)


def test_prbs_is_reproducible_and_binary(make_plant, config) -> None:
    a = prbs_experiment(make_plant, config, seed=7)
    b = prbs_experiment(make_plant, config, seed=7)
    np.testing.assert_array_equal(a.y, b.y)
    assert set(np.unique(a.u)) == {0.0, -config.prbs_pf_amplitude}
    k0 = config.step_index
    assert np.all(a.u[:k0] == 0.0)
    # levels held for prbs_hold samples
    changes = np.flatnonzero(np.any(np.diff(a.u[k0:], axis=0) != 0, axis=1)) + 1
    assert np.all(changes % config.prbs_hold == 0)
    assert np.std(a.y[:k0]) > 0  # noise is on


def test_identified_model_round_trip_and_compat(step_result, config, tmp_path: Path) -> None:
    path = step_result.model.save(tmp_path / "step.npz")
    back = ImpulseResponseModel.load(path)
    assert back.equals(step_result.model)
    back.check_compatible(
        output_names=config.output_buses, input_names=config.input_names,
        disturbance_names=config.disturbance_names, sampling_time_s=config.sampling_time_s,
        network="linear-test",
    )


def test_validate_rejects_incompatible_model(step_result, make_plant, config) -> None:
    cfg = dataclasses.replace(config, sampling_time_s=1.0)
    with pytest.raises(ValueError, match="sampling time"):
        validate_model(step_result.model, make_plant, cfg)


# ------------------------------------------------------------ plant problems
def test_make_plant_must_return_a_plant(config) -> None:
    with pytest.raises(TypeError, match="PlantLike"):
        step_experiments(lambda: object(), config)  # type: ignore[arg-type, return-value]


def test_pf_check(system, config) -> None:
    sys95 = dataclasses.replace(system, pf0=0.95)
    with pytest.raises(ValueError, match="pf_initial"):
        step_experiments(lambda: LinearTestPlant(sys95), config)
    cfg = dataclasses.replace(config, pf_initial=0.95)
    step_experiments(lambda: LinearTestPlant(sys95), cfg)


class _StuckPlant(LinearTestPlant):
    def advance(self, t_s: float) -> None:  # ignores the request
        return None


class _NaNPlant(LinearTestPlant):
    def measure(self, buses):
        m = super().measure(buses)
        vm = m.vm_pu.copy()
        if self.t_s > self.sys.t0_s + 10:
            vm[0] = np.nan
        return dataclasses.replace(m, vm_pu=vm)


def test_plant_clock_and_missing_measurements(system, config) -> None:
    with pytest.raises(RuntimeError, match="absolute time"):
        step_experiments(lambda: _StuckPlant(system), config)
    with pytest.raises(ValueError, match="NaN"):
        step_experiments(lambda: _NaNPlant(system), config)


def test_unknown_bus(system, config) -> None:
    cfg = dataclasses.replace(config, output_buses=("N10", "N99"))
    with pytest.raises(KeyError, match="N99"):
        step_experiments(lambda: LinearTestPlant(system), cfg)


# ------------------------------------------------------------------- config
@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"sampling_time_s": 0.0}, "sampling_time_s"),
        ({"M": 0}, "M must be"),
        ({"n_extra": 0}, "n_extra"),
        ({"pf_step": 0.5}, "pf_step"),
        ({"pf_step": 0.0}, "pf_step"),
        ({"pf_initial": 1.2}, "pf_initial"),
        ({"p_step_frac": 0.0}, "p_step_frac"),
        ({"q_step_frac": 0.8}, "q_step_frac"),
        ({"prbs_n_samples": 30}, "prbs_n_samples"),
        ({"prbs_hold": 0}, "prbs_hold"),
        ({"noise_std_vm_pu": -1.0}, "noise_std_vm_pu"),
        ({"validation_seed": 0}, "must differ"),
        ({"dg_rating_mva": {"DG1": 5.0}}, "lacks"),
        ({"dg_rating_mva": {"DG1": 5.0, "DG2": 0.0}}, "> 0"),
        ({"manipulated_dgs": ("DG1", "DG4")}, "both"),
        ({"output_buses": ()}, "must not be empty"),
        ({"step_solver": "magic"}, "step_solver"),
        ({"fir_decay": 1.5}, "decay"),
        ({"set_p_ref": 3}, "callable"),
    ],
)
def test_config_validation(config, changes: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(config, **changes)


def test_default_p_reference_goes_through_setpoints(system, config) -> None:
    cfg = dataclasses.replace(config, set_p_ref=None)
    plants: list[LinearTestPlant] = []

    def make():
        plants.append(LinearTestPlant(system))
        return plants[-1]

    mdl = identify_step(make, cfg).model
    _, gamma = system.impulse_response(cfg.M)
    assert np.max(np.abs(mdl.gamma - gamma)) <= STEP_RTOL * np.max(np.abs(gamma))
    # free, 2 pf steps, 2 x (P step, Q step): each step is one Setpoints
    assert [p.n_apply for p in plants] == [0, 1, 1, 1, 1, 1, 1]


def test_from_control_setup() -> None:
    from mvmpc.network import control_setup

    setup = control_setup()
    cfg = IdentificationConfig.from_control_setup(
        setup, {"DG1": 6.0, "DG2": 3.5, "DG3": 3.5}, set_p_ref=hook_set_p_ref
    )
    assert cfg.output_buses == setup.controlled_nodes and cfg.M == 90
    assert cfg.sampling_time_s == 2.0 and len(cfg.input_names) == 5
    assert cfg.disturbance_names[:2] == ("p_mw:DG1", "q_mvar:DG1")
    assert cfg.step_record_length == 5 + 90 + 10 + 1


# --------------------------------------------------------- step experiments that end when settled
class _Quiet(LinearTestPlant):
    """The linear test plant, with the state rounded to 1e-9 after each sample: its responses
    end bitwise constant (as the RMS plant's do), so the early stop can trigger."""

    def advance(self, t_s: float) -> None:
        super().advance(t_s)
        self._x = np.round(self._x, 9)
        self._p = np.round(self._p, 9)
        self._q = np.round(self._q, 9)


def _counting(make):
    calls = {"advance": 0}

    def make_plant():
        plant = make()
        orig = plant.advance

        def advance(t_s):
            calls["advance"] += 1
            orig(t_s)

        plant.advance = advance
        return plant

    return make_plant, calls


def test_settled_step_experiments_give_the_full_records(system, config) -> None:
    """The filled tail of a settled record is what simulating it gives, sample for sample."""
    full_make, full_calls = _counting(lambda: _Quiet(system))
    early_make, early_calls = _counting(lambda: _Quiet(system))
    full, free_full = step_experiments(full_make, dataclasses.replace(config, settled_samples=0))
    early, free_early = step_experiments(early_make, config)
    assert early_calls["advance"] < 0.8 * full_calls["advance"]  # it did stop early
    for name, rec in full.items():
        np.testing.assert_array_equal(early[name].y, rec.y, err_msg=name)
        np.testing.assert_array_equal(early[name].d, rec.d, err_msg=name)
        np.testing.assert_allclose(early[name].t_s, rec.t_s, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(free_early.y, free_full.y)


def test_no_early_stop_while_the_plant_still_moves(make_plant, config) -> None:
    """The exact linear plant's step responses decay geometrically and do not repeat bitwise
    within the record, so only its free response (a constant from the start) ends early."""
    counted, calls = _counting(make_plant)
    step_experiments(counted, config)
    n_steps = len(config.input_names) + len(config.disturbance_names)
    full = config.step_record_length - 1
    assert n_steps * full <= calls["advance"] < (n_steps + 1) * full


def test_settled_samples_validation(config) -> None:
    with pytest.raises(ValueError, match="settled_samples"):
        dataclasses.replace(config, settled_samples=-1)


def test_threaded_step_experiments_are_the_serial_ones(make_plant, config, monkeypatch) -> None:
    import mvmpc.identification.experiments as E

    cfg = dataclasses.replace(config, noise_in_steps=True, noise_std_vm_pu=1e-4)
    monkeypatch.setattr(E, "EXPERIMENT_THREADS", 1)
    serial, free_s = step_experiments(make_plant, cfg)
    monkeypatch.setattr(E, "EXPERIMENT_THREADS", 3)
    threaded, free_t = step_experiments(make_plant, cfg)
    assert list(serial) == list(threaded)
    for name, rec in serial.items():
        np.testing.assert_array_equal(rec.y, threaded[name].y)
        np.testing.assert_array_equal(rec.d, threaded[name].d)
    np.testing.assert_array_equal(free_s.y, free_t.y)
