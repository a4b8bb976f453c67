"""Timing of one control step (prediction update + QP + OLTC logic) on a paper-sized model.

The model is random but shaped like the paper's network (Section III): 11 controlled voltages
(5 on feeder 1, 6 on feeder 2), 5 manipulated DGs (DG4-DG6 on feeder 2, DG7-DG8 on feeder 1),
6 measured disturbances (P and Q of DG1-DG3, feeder 1), M = 90, T = 2 s, N = 10, Nu = 2.  Gains
are of the order of real sensitivities (0.05-0.35 p.u. per unit of power factor on the own
feeder, a few percent of that across the busbar; 2-15 mp.u./MW and 5-30 mp.u./Mvar for the
disturbances) and the responses are over-damped second-order lags (3-12 s for the DG/AVR loops),
exhausted well before M samples.

:func:`bench_control` runs the MPC in closed loop on that same FIR model with random disturbance
steps, times each step, and — if ``cvxpy`` is importable — solves each step's QP again through a
parametrised cvxpy problem in the same process and reports the time ratio and the largest
difference of the solutions.  Nothing here asserts on time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mvmpc.control.mpc import ImpulseResponseMPC, MPCConfig
from mvmpc.control.oltc import SlackOLTCLogic
from mvmpc.control.qp import DAQPSolver

__all__ = ["FIRModel", "bench_control", "random_fir_model", "slack_penalty_study"]

FloatArray = NDArray[np.float64]

#: Voltage change of one tap step (Table 3: 1.5 % per tap), applied to all outputs in the bench.
TAP_STEP_PU = 0.015


@dataclass(frozen=True)
class FIRModel:
    """An impulse-response model ``y(k) = sum_i g_i u(k-i) + gamma_i d(k-i)`` (duck-typed input
    of :meth:`ImpulseResponseMPC.from_model`).

    Attributes
    ----------
    g : ndarray, shape (M, ny, nu)
    gamma : ndarray, shape (M, ny, nd)
    sampling_time_s : float
    """

    g: FloatArray
    gamma: FloatArray
    sampling_time_s: float


def _second_order_impulse(
    rng: np.random.Generator, M: int, T: float, tau_range: tuple
) -> FloatArray:
    """Unit-DC-gain impulse response of two real poles with time constants in ``tau_range``."""
    tau1, tau2 = rng.uniform(*tau_range, size=2)
    if abs(tau1 - tau2) < 0.3:
        tau2 = tau1 + 0.5
    p1, p2 = np.exp(-T / tau1), np.exp(-T / tau2)
    i = np.arange(1, M + 1)
    h = (p1**i - p2**i) / (p1 - p2)
    return h / h.sum()


def random_fir_model(
    seed: int | np.random.Generator = 0,
    *,
    M: int = 90,
    sampling_time_s: float = 2.0,
) -> FIRModel:
    """A paper-sized random but realistic FIR model (11 outputs, 5 inputs, 6 disturbances).

    Parameters
    ----------
    seed : int or numpy.random.Generator
        Randomness.
    M : int, default 90
        Number of coefficients.
    sampling_time_s : float, default 2.0
        T (s).

    Returns
    -------
    FIRModel
        Positive gains: more power factor (less absorption) or more DG P/Q injection raises the
        voltages.
    """
    rng = np.random.default_rng(seed)
    T = float(sampling_time_s)
    out_feeder = np.array([1] * 5 + [2] * 6)
    in_feeder = np.array([2, 2, 2, 1, 1])  # DG4, DG5, DG6, DG7, DG8
    ny, nu, nd = 11, 5, 6
    same = out_feeder[:, None] == in_feeder[None, :]
    K_u = np.where(same, rng.uniform(0.05, 0.35, (ny, nu)), rng.uniform(0.0, 0.02, (ny, nu)))
    # disturbances: P1, Q1, P2, Q2, P3, Q3 of DG1-DG3 (all on feeder 1)
    is_p = np.array([True, False] * 3)
    f1 = (out_feeder == 1)[:, None]
    K_d = np.where(
        f1,
        np.where(is_p, rng.uniform(0.002, 0.015, (ny, nd)), rng.uniform(0.005, 0.03, (ny, nd))),
        rng.uniform(0.0, 0.002, (ny, nd)),
    )
    h_u = np.stack([_second_order_impulse(rng, M, T, (3.0, 12.0)) for _ in range(nu)], axis=1)
    h_d = np.stack([_second_order_impulse(rng, M, T, (1.0, 4.0)) for _ in range(nd)], axis=1)
    g = h_u[:, None, :] * K_u[None, :, :]
    gamma = h_d[:, None, :] * K_d[None, :, :]
    return FIRModel(g=g, gamma=gamma, sampling_time_s=T)


class _FIRPlant:
    """The FIR model itself as a plant (shift-register simulation), plus an unmeasured step."""

    def __init__(self, model: FIRModel) -> None:
        self.g, self.gamma = model.g, model.gamma
        M, _ny, nu = model.g.shape
        self.hu = np.zeros((M, nu))
        self.hd = np.zeros((M, model.gamma.shape[2]))

    def output(self, delta: FloatArray) -> FloatArray:
        return (
            np.einsum("mij,mj->i", self.g, self.hu)
            + np.einsum("mij,mj->i", self.gamma, self.hd)
            + delta
        )

    def push(self, u: FloatArray, d: FloatArray) -> None:
        self.hu[1:] = self.hu[:-1]
        self.hu[0] = u
        self.hd[1:] = self.hd[:-1]
        self.hd[0] = d


def _cvxpy_importable() -> bool:
    try:
        import cvxpy  # noqa: F401
    except ImportError:
        return False
    return True


def _cvxpy_problem(mpc: ImpulseResponseMPC, solver: str | None) -> dict[str, Any] | None:
    """The MPC's QP as a parametrised cvxpy problem (``None`` if cvxpy is not importable)."""
    try:
        import cvxpy as cp
    except ImportError:
        return None
    cfg = mpc.config
    N, Nu, nu, ny = mpc.N, mpc.Nu, mpc.nu, mpc.ny
    Psi = mpc.Psi
    q = np.tile(np.broadcast_to(np.asarray(cfg.q, dtype=float), (ny,)), N)
    r = np.tile(np.broadcast_to(np.asarray(cfg.r, dtype=float), (nu,)), Nu)
    U = cp.Variable(Nu * nu)
    e1 = cp.Variable()
    e2 = cp.Variable()
    F = cp.Parameter(N * ny)
    y_lo = cp.Parameter(N * ny)  # Y_min - F
    y_hi = cp.Parameter(N * ny)  # Y_max - F
    u_lo = cp.Parameter(Nu * nu)
    u_hi = cp.Parameter(Nu * nu)
    Y = Psi @ U + F
    cost = (
        cp.sum_squares(cp.multiply(np.sqrt(q), Y))
        + cp.sum_squares(cp.multiply(np.sqrt(r), U))
        + cfg.mu1 * cp.square(e1)
        + cfg.mu2 * cp.square(e2)
        + cfg.lam * (e1 + e2)
    )
    cons = [
        U >= u_lo,
        U <= u_hi,
        Psi @ U + e1 >= y_lo,
        Psi @ U - e2 <= y_hi,
        e1 >= 0,
        e2 >= 0,
        e1 <= cfg.eps_max_pu,
        e2 <= cfg.eps_max_pu,
    ]
    prob = cp.Problem(cp.Minimize(cost), cons)
    return {
        "cp": cp,
        "prob": prob,
        "U": U,
        "e1": e1,
        "e2": e2,
        "F": F,
        "y_lo": y_lo,
        "y_hi": y_hi,
        "u_lo": u_lo,
        "u_hi": u_hi,
        "solver": solver,
    }


def _percentiles(samples: list[float]) -> tuple[float, float]:
    arr = np.asarray(samples, dtype=float)
    return float(np.median(arr)), float(np.percentile(arr, 95))


def bench_control(
    n_steps: int = 300,
    seed: int = 0,
    *,
    cvxpy_solver: str | None = None,
    with_cvxpy: bool = True,
) -> dict[str, Any]:
    """Time one control step (prediction update + QP + OLTC logic) in closed loop.

    Parameters
    ----------
    n_steps : int, default 300
        Closed-loop steps (T = 2 s each) on the random FIR plant.
    seed : int, default 0
        Seed of the model and of the disturbance sequence.
    cvxpy_solver : str, optional
        cvxpy solver name (default: cvxpy's choice for a QP).
    with_cvxpy : bool, default True
        Also solve every step's QP through cvxpy when it is importable.

    Returns
    -------
    dict
        ``step_median_s``, ``step_p95_s`` (full step: prediction update + QP + OLTC logic),
        ``qp_median_s`` (DAQP solve call only), ``iterations_median``, ``n_fallbacks``,
        ``max_eps``, ``n_tap_commands``, ``cvxpy_available`` and, when cvxpy ran,
        ``cvxpy_solver``, ``cvxpy_median_s``, ``cvxpy_p95_s``, ``ratio_median`` (cvxpy solve /
        full MPC step), ``ratio_qp_median`` (cvxpy solve / DAQP solve) and ``cvxpy_max_abs_dx``
        (largest ``|x_cvxpy - x_daqp|`` over the run); otherwise those keys are ``None``.

    Notes
    -----
    The MPC steps are timed first; each step's QP vectors are recorded and the cvxpy problem is
    built and solved on them afterwards, in the same process (interleaving the two, or keeping
    cvxpy's objects alive during the MPC loop, slowed the MPC step about 2x through cache
    eviction and garbage collection).
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    rng = np.random.default_rng(seed)
    model = random_fir_model(rng)
    v_ref = np.full(11, 1.03)
    pf_ref = np.full(5, 0.9)
    mpc = ImpulseResponseMPC.from_model(model, MPCConfig(), v_ref=v_ref, pf_ref=pf_ref)
    oltc = SlackOLTCLogic()
    plant = _FIRPlant(model)
    plant.push(np.zeros(5), np.zeros(6))

    # The cvxpy problem is built only after the MPC loop: its many Python objects would otherwise
    # make every garbage collection during the timed MPC steps slower (measured: ~2x median).
    cvx_wanted = with_cvxpy and _cvxpy_importable()

    # Disturbance scenario: piecewise-constant DG1-3 P/Q deviations and unmeasured steps that push
    # the voltages against the bounds from time to time (the paper's Table 1 in spirit).
    d = np.zeros(6)
    delta = np.zeros(11)
    tap = 0
    step_times: list[float] = []
    qp_times: list[float] = []
    iters: list[int] = []
    cvx_times: list[float] = []
    recorded: list[tuple[FloatArray, FloatArray, FloatArray]] = []
    max_dx = 0.0
    max_eps = 0.0
    n_tap = 0
    for k in range(n_steps):
        if k % 60 == 0:  # a new operating condition every 120 s (> the 76 s OLTC dwell)
            d = rng.normal(0.0, 1.0, 6)
            delta = rng.normal(0.0, 0.04, 11) + rng.choice([-0.08, 0.0, 0.08])
        y = plant.output(delta) - TAP_STEP_PU * tap  # higher tap (HV side) lowers MV voltages
        t0 = time.perf_counter()
        res = mpc.step(y, d)
        cmd = oltc.step(k * model.sampling_time_s, res.eps1, res.eps2, tap)
        step_times.append(time.perf_counter() - t0)
        tap += cmd
        n_tap += abs(cmd)
        qp_times.append(res.solve_time_s)
        iters.append(res.iterations)
        max_eps = max(max_eps, res.eps1, res.eps2)
        plant.push(res.u, d)
        if cvx_wanted and not res.fallback:
            # record this step's QP vectors; solved through cvxpy after the loop, so that the two
            # solvers do not evict each other's data from the caches between timed calls
            qp = mpc.qp_problem()
            x_daqp = np.concatenate([res.U.ravel(), [res.eps1, res.eps2]])
            recorded.append((qp.blower.copy(), qp.bupper.copy(), x_daqp))

    cvx = _cvxpy_problem(mpc, cvxpy_solver) if cvx_wanted else None
    if cvx is not None:
        cvx_times, max_dx = _solve_with_cvxpy(cvx, mpc, recorded)

    step_med, step_p95 = _percentiles(step_times)
    qp_med, _ = _percentiles(qp_times)
    out: dict[str, Any] = {
        "n_steps": n_steps,
        "seed": seed,
        "sizes": {"ny": mpc.ny, "nu": mpc.nu, "nd": mpc.nd, "M": mpc.M, "N": mpc.N, "Nu": mpc.Nu},
        "step_median_s": step_med,
        "step_p95_s": step_p95,
        "qp_median_s": qp_med,
        "iterations_median": float(np.median(iters)),
        "n_fallbacks": mpc.n_fallbacks,
        "max_eps": max_eps,
        "n_tap_commands": n_tap,
        "cvxpy_available": cvx is not None,
        "cvxpy_solver": None,
        "cvxpy_median_s": None,
        "cvxpy_p95_s": None,
        "ratio_median": None,
        "ratio_qp_median": None,
        "cvxpy_max_abs_dx": None,
    }
    if cvx is not None and cvx_times:
        c_med, c_p95 = _percentiles(cvx_times)
        out.update(
            cvxpy_solver=cvx["prob"].solver_stats.solver_name,
            cvxpy_median_s=c_med,
            cvxpy_p95_s=c_p95,
            ratio_median=c_med / step_med,
            ratio_qp_median=c_med / qp_med,
            cvxpy_max_abs_dx=max_dx,
        )
    return out


def _solve_with_cvxpy(cvx: dict[str, Any], mpc: ImpulseResponseMPC,
                      recorded: list[tuple[FloatArray, FloatArray, FloatArray]],
                      ) -> tuple[list[float], float]:
    """Solve the recorded QPs (``(blower, bupper, x_daqp)`` of each step) through the cvxpy
    problem ``cvx`` (:func:`_cvxpy_problem`): (the solve times, the largest ``|x_cvxpy -
    x_daqp|``)."""
    cvx_times: list[float] = []
    max_dx = 0.0
    nU, n, nY = mpc.Nu * mpc.nu, mpc.Nu * mpc.nu + 2, mpc.N * mpc.ny
    Y_min = np.tile(mpc.y_bounds[0], mpc.N)  # references are constant in this run
    for blower, bupper, x_daqp in recorded:
        y_lo = blower[n : n + nY]
        cvx["F"].value = Y_min - y_lo
        cvx["y_lo"].value = y_lo
        cvx["y_hi"].value = bupper[n + nY :]
        cvx["u_lo"].value = blower[:nU]
        cvx["u_hi"].value = bupper[:nU]
        t1 = time.perf_counter()
        cvx["prob"].solve(solver=cvx["solver"], warm_start=True)
        cvx_times.append(time.perf_counter() - t1)
        if cvx["U"].value is not None:
            x_cvx = np.concatenate([cvx["U"].value, [cvx["e1"].value, cvx["e2"].value]])
            max_dx = max(max_dx, float(np.max(np.abs(x_cvx - x_daqp))))
    return cvx_times, max_dx


def _hard_feasible(mpc: ImpulseResponseMPC) -> bool:
    """Is the last-solved QP feasible with ``eps1 = eps2 = 0`` (hard output bounds)?"""
    qp = mpc.qp_problem()
    nU = mpc.Nu * mpc.nu
    n = nU + 2
    keep = np.r_[0:nU, n : qp.blower.size]
    hard = DAQPSolver(
        qp.H[:nU, :nU],
        qp.f[:nU],
        qp.A[:, :nU],
        qp.blower[keep],
        qp.bupper[keep],
        primal_tol=mpc.config.primal_tol,
    )
    return hard.solve().found


def slack_penalty_study(
    lams: tuple[float, ...] = (0.0, 10.0, 100.0, 1000.0),
    *,
    n_models: int = 6,
    n_states: int = 300,
    n_loops: int = 20,
    loop_steps: int = 60,
    seed: int = 0,
) -> dict[str, Any]:
    """Evidence for the exact-penalty default: how often the slacks leak for a given ``lam``.

    Parameters
    ----------
    lams : tuple of float
        Linear slack weights to compare.
    n_models, n_states : int
        Random paper-sized models and random one-step states per model (part 1).
    n_loops, loop_steps : int
        Closed-loop cases (one node started 0.075-0.11 p.u. off its reference, so 0.005-0.04
        p.u. outside the band) and their length in samples (part 2).
    seed : int
        Randomness.

    Returns
    -------
    dict
        ``"states"``: per ``lam``, among states whose hard-constrained QP is feasible, the number
        of such states, the fraction with ``max(eps) > 1e-9`` and the largest slack;
        ``"closed_loop"``: per ``lam``, the number of cases still outside the band after
        ``loop_steps`` samples and the final violations (p.u.).
    """
    rng = np.random.default_rng(seed)
    states: dict[float, list[tuple[bool, float]]] = {lam: [] for lam in lams}
    for _m in range(n_models):
        model = random_fir_model(int(rng.integers(0, 2**31)))
        mpcs = {lam: ImpulseResponseMPC.from_model(model, MPCConfig(lam=lam)) for lam in lams}
        for _ in range(n_states):
            v_ref = rng.uniform(1.0, 1.06, 11)
            pf_ref = rng.uniform(0.75, 0.95, 5)
            u0 = rng.uniform(-0.1, 0.1, 5)
            d0 = rng.normal(0.0, 1.0, 6)
            y = rng.normal(0.0, 0.04, 11) + rng.choice([-0.06, 0.0, 0.06])
            d = rng.normal(0.0, 1.0, 6)
            eps = {}
            for lam, mpc in mpcs.items():
                mpc.set_references(v_ref=v_ref, pf_ref=pf_ref)
                mpc.initialise(u0=u0, d0=d0)
                r = mpc.step(y, d)
                eps[lam] = max(r.eps1, r.eps2)
            feasible = _hard_feasible(mpcs[lams[0]])
            for lam in lams:
                states[lam].append((feasible, eps[lam]))
    out_states = {}
    for lam in lams:
        a = np.array(states[lam])
        fe = a[:, 0] == 1.0
        out_states[lam] = {
            "n_hard_feasible": int(fe.sum()),
            "frac_eps_positive": float(np.mean(a[fe, 1] > 1e-9)) if fe.any() else float("nan"),
            "max_eps": float(a[fe, 1].max()) if fe.any() else float("nan"),
        }
    loops: dict[float, list[float]] = {lam: [] for lam in lams}
    for _ in range(n_loops):
        model = random_fir_model(int(rng.integers(0, 2**31)))
        M = model.g.shape[0]
        node = int(rng.integers(0, 11))
        offset = float(rng.uniform(0.075, 0.11))
        sign = float(rng.choice([1.0, -1.0]))
        for lam in lams:
            mpc = ImpulseResponseMPC.from_model(
                model, MPCConfig(lam=lam), v_ref=1.0 + 0.03 * sign, pf_ref=0.9
            )
            u_hist = np.zeros((M, 5))
            delta = np.zeros(11)
            delta[node] = sign * offset
            lo, hi = mpc.y_bounds
            viol = 0.0
            for _k in range(loop_steps):
                y = np.einsum("mij,mj->i", model.g, u_hist) + delta
                viol = max(0.0, float(np.max(y - hi)), float(np.max(lo - y)))
                r = mpc.step(y, np.zeros(6))
                u_hist[1:] = u_hist[:-1]
                u_hist[0] = r.u
            loops[lam].append(viol)
    out_loops = {
        lam: {
            "n_outside_band_at_end": int(np.sum(np.array(v) > 1e-6)),
            "final_violation_pu": [round(x, 5) for x in v],
        }
        for lam, v in loops.items()
    }
    return {"states": out_states, "closed_loop": out_loops}


if __name__ == "__main__":  # pragma: no cover
    import json

    print(json.dumps(bench_control(), indent=2))
