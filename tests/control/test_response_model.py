"""The step-response model from the network's sensitivities against the plant, and its forms."""

from __future__ import annotations

import numpy as np
import pytest

from mvmpc.control.response_model import DGDynamics, ReactiveResponseModel
from mvmpc.network import benchmark_net, control_setup
from mvmpc.network.benchmark import OLTC_NAME
from mvmpc.network.sensitivity import NetworkLinearisation
from mvmpc.plant import Plant
from mvmpc.signals import Setpoints

SETUP = control_setup()
NODES = ("N14", "N18", "N19", "N27")
STEP_PU = -0.1  # every manipulated DG absorbs 0.1 p.u. of its rating (0.4-0.7 Mvar)


@pytest.fixture(scope="module")
def plant_step():
    """The plant's voltage changes after the five manipulated DGs step together (t in s)."""
    net = benchmark_net("7am")
    plant = Plant(net)
    m0 = plant.measure()
    s = dict(zip(plant.dg_names, plant.sn_mva, strict=True))
    plant.apply(Setpoints(q_ref_mvar={d: STEP_PU * s[d] for d in SETUP.manipulated_dgs}))
    out = {}
    for t in (1.0, 2.0, 4.0, 60.0):
        plant.advance(t)
        out[t] = plant.measure().vm(NODES) - m0.vm(NODES)
    return net, out


def _model(net, coupled: bool) -> ReactiveResponseModel:
    # the plant's loads: P constant current, Q constant impedance (exponents 1 and 2)
    lin = NetworkLinearisation(net, oltc=OLTC_NAME, load_exponents=(1.0, 2.0))
    sens = lin.at()
    dyn = DGDynamics.synchronous(lin.dg_names, lin.dg_sn_mva)  # machines.toml: 2 s, X'd 0.30
    if not coupled:
        dyn = dyn.without_coupling()
    return ReactiveResponseModel.from_sensitivities(sens, NODES, SETUP.manipulated_dgs, dyn,
                                                    2.0, 90)


def test_settled_response_is_the_sensitivity_times_the_rating(plant_step):
    net, out = plant_step
    for coupled in (True, False):
        model = _model(net, coupled)
        predicted = model.gain @ np.full(5, STEP_PU)
        # the power flow's curvature over a swing of 0.025 p.u. (2 % of it): a fifth of the
        # default safety margin
        np.testing.assert_allclose(predicted, out[60.0], atol=1e-3)


def test_coupled_dynamics_predict_the_first_seconds(plant_step):
    """The large DGs' absorption lowers every voltage and holds back the small DGs' Q until their
    regulators react: the coupled model sees it, independent first-order lags do not. The
    coupling uses the transient reactance (right in the first second, where a violation at
    t = 0 is removed); later the field's own response, not modelled, leaves up to 10 %."""
    net, out = plant_step
    coupled, free = _model(net, True), _model(net, False)
    u = np.full(5, STEP_PU)
    err = {}
    for t, k in ((1.0, 0.5), (2.0, 1.0), (4.0, 2.0)):
        scale = np.max(np.abs(out[t]))
        err[t] = (np.max(np.abs(coupled.at([k])[0] @ u - out[t])) / scale,
                  np.max(np.abs(free.at([k])[0] @ u - out[t])) / scale)
    assert err[1.0][0] < 0.06 and err[1.0][1] > 0.15  # 4 % against 21 % (measured)
    assert err[2.0][0] < err[2.0][1]
    assert max(e[0] for e in err.values()) < 0.10


def test_identified_form_and_interpolated_half_samples():
    rng = np.random.default_rng(0)
    g = rng.normal(size=(6, 2, 3))

    class Identified:
        input_names = ("q_ref:A", "q_ref:B", "q_ref:C")
        output_names = ("X", "Y")
        sampling_time_s = 2.0

    Identified.g = g
    m = ReactiveResponseModel.from_impulse_response(Identified)
    np.testing.assert_allclose(m.step[1:], np.cumsum(g, axis=0))
    np.testing.assert_allclose(m.at([0.5, 1.5, 10.0]),
                               [0.5 * m.step[1], 0.5 * (m.step[1] + m.step[2]), m.step[-1]])
    assert m.input_names == ("A", "B", "C") and m.source == "identified"

    class PfModel(Identified):
        input_names = ("pf_ref:A", "pf_ref:B", "pf_ref:C")

    with pytest.raises(ValueError, match="q_ref"):
        ReactiveResponseModel.from_impulse_response(PfModel)


def test_bad_models_are_refused():
    with pytest.raises(ValueError, match="step must have shape"):
        ReactiveResponseModel(("a",), ("b",), 2.0, np.zeros((3, 2, 1)), np.zeros((2, 2, 1)), "x")
    with pytest.raises(ValueError, match="zero"):
        ReactiveResponseModel(("a",), ("b",), 2.0, np.ones((3, 1, 1)), np.zeros((2, 1, 1)), "x")
    with pytest.raises(ValueError, match="half a sample"):
        ReactiveResponseModel(("a",), ("b",), 2.0, np.zeros((3, 1, 1)), np.zeros((2, 1, 1)),
                              "x").at([0.3])
    with pytest.raises(ValueError, match="tau_s"):
        DGDynamics(("a",), np.ones(1), np.zeros(1), np.zeros(1))


def test_time_responses_against_the_first_order_solution_and_the_matrix_exponential():
    from scipy.linalg import expm

    from mvmpc.control.response_model import _responses

    T, M = 2.0, 90
    # one DG: tau dq/dt = q_ref - q, q(t) = (1 - exp(-t / tau)) q_ref, kept until it has
    # settled to 1e-12: ceil(ln(1e12) tau / T) = 28 samples
    one = _responses(np.array([[2.0]]), np.array([[3.0]]), np.array([[0.5]]), T, M)
    assert one.shape == (2 * 28 + 1, 1, 1)
    t = 0.5 * T * np.arange(one.shape[0])
    np.testing.assert_allclose(one[:, 0, 0], 0.5 * 3.0 * (1.0 - np.exp(-t / 2.0)), atol=1e-14)
    assert abs(one[-1, 0, 0] - 1.5) <= 1.5e-12  # settled
    # coupled DGs: the modal form and the matrix exponential (all M samples) agree
    rng = np.random.default_rng(2)
    n = 6
    B = rng.uniform(1.5, 2.5, n)[:, None] * (np.eye(n) + 0.05 * rng.normal(size=(n, n)))
    q_ref = rng.normal(size=(n, 3))
    out = rng.normal(size=(4, n))
    modal = _responses(B, q_ref, out, T, M)
    full = _responses(B, q_ref, out, T, M, modal=False)
    assert full.shape[0] == 2 * M + 1 and modal.shape[0] < full.shape[0]
    np.testing.assert_allclose(modal, full[:modal.shape[0]], atol=1e-12)
    np.testing.assert_allclose(full[modal.shape[0]:], full[-1:].repeat(
        full.shape[0] - modal.shape[0], axis=0), atol=1e-11)  # the rest is the settled value
    # a defective A (a Jordan block) has no eigenbasis: the exponential, exactly
    J = np.array([[2.0, 1.0], [0.0, 2.0]])
    q1 = np.array([[1.0], [1.0]])
    got = _responses(J, q1, np.eye(2), T, 10)
    t = 0.5 * T * np.arange(21)
    want = np.array([q1 - expm(-np.linalg.inv(J) * tk) @ q1 for tk in t])
    np.testing.assert_allclose(got, want, atol=1e-12)
