"""Identification experiments on a plant: step responses and a random-binary FIR fit.

Everything here talks to the plant only through :class:`PlantLike` (measure / apply / advance), as
an engineer would with a simulator or the real network, and is driven by one frozen
:class:`~mvmpc.identification.config.IdentificationConfig`; the held-out validation of a model is
in :mod:`mvmpc.identification.validation`. Each experiment gets a **fresh** plant from
``make_plant()``, so all start from the same steady state at the operating point.

Sampling and timing convention (the paper's model is strictly proper):
at sample ``k`` (time ``t0 + k T``) the experiment first **measures** ``y(k)`` and ``d(k)``, then
**applies** the references ``u(k)`` (and the disturbance references), then advances the plant to
``t0 + (k + 1) T``. So ``u(k)`` first shows in ``y(k + 1)``.

Signals, units and signs (:mod:`mvmpc.conventions`):

* outputs ``y``: voltage magnitude deviations (p.u.) of ``output_buses`` from the baseline;
* inputs ``u`` (``input_kind="pf"``, the paper's): deviations of the manipulated DGs'
  power-factor references from ``pf_initial`` (absorbing convention, pf in (0, 1]; the pf can only
  go **down** from 1, so input steps are negative, ``u = -pf_step``), channels ``pf_ref:DG``;
* or inputs ``u`` (``input_kind="q"``): the manipulated DGs' reactive-power references in p.u. of
  their rating, ``u = Q_ref / S_rated`` (positive when injected), from an initial Q of 0; steps of
  ``q_input_step_pu`` (default -0.1, absorbing), channels ``q_ref:DG``. The network is (nearly)
  linear in Q, whereas ``Q(pf) = -P tan(acos pf)`` makes a pf-input model depend on the DG's P;
* disturbances ``d``: deviations of the *measured* active power (MW) and reactive power (Mvar,
  positive when injected) of ``disturbance_dgs``, channels ``p_mw:DG`` and ``q_mvar:DG``.

The disturbance powers are moved by their references: P by ``Setpoints(p_ref_mw=...)`` (or a
``set_p_ref`` hook, see :class:`IdentificationConfig`), Q by ``Setpoints(q_ref_mvar=...)``. The
machines respond with their own dynamics, so ``d`` is not an ideal step and ``gamma`` is obtained by
deconvolution (least squares) of the measured ``d`` record, not from the reference.
"""
from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mvmpc.conventions import pf_from_pq
from mvmpc.identification.config import IdentificationConfig, PlantLike
from mvmpc.identification.fir import FIRRegressor, lagged_regressor
from mvmpc.identification.metrics import nrmse
from mvmpc.identification.model import ImpulseResponseModel
from mvmpc.signals import Measurement, Setpoints

__all__ = [
    "ExperimentRecord",
    "FIRIdentification",
    "StepIdentification",
    "identify_fir",
    "identify_step",
    "prbs_experiment",
    "step_experiments",
]


@dataclass(frozen=True, eq=False)
class ExperimentRecord:
    """One experiment's data in deviation form.

    Attributes
    ----------
    label : str
        E.g. ``"step:pf_ref:DG4"``, ``"prbs:seed=0"``, ``"free"``.
    t_s : numpy.ndarray, shape (N,)
        Sample times (s, plant clock).
    u : numpy.ndarray, shape (N, nu)
        Input deviations applied at each sample: pf-reference deviations (dimensionless, <= 0)
        or, with ``input_kind="q"``, Q references in p.u. of the DG rating (+ injected).
    d : numpy.ndarray, shape (N, nd)
        Measured disturbance deviations (MW, Mvar; Q + injected), noise included.
    y : numpy.ndarray, shape (N, ny)
        Measured voltage deviations (p.u.), noise included.
    d_ref : numpy.ndarray, shape (N, nd)
        Deviations of the P/Q **references** commanded (what an ideal actuator would produce).
    y_reference, d_reference : numpy.ndarray, shapes (N, ny), (N, nd)
        What was subtracted from the measurements: the baseline (constant rows) or the free
        response. ``y + y_reference`` is the measured voltage (p.u.).
    step_channel : str or None
        Channel stepped in a step experiment.
    step_size : float or None
        Its signed deviation (pf units or p.u. of rating for an input, MW or Mvar).
    """

    label: str
    t_s: NDArray[np.float64]
    u: NDArray[np.float64]
    d: NDArray[np.float64]
    y: NDArray[np.float64]
    d_ref: NDArray[np.float64]
    y_reference: NDArray[np.float64]
    d_reference: NDArray[np.float64]
    step_channel: str | None = None
    step_size: float | None = None

    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return int(self.y.shape[0])


@dataclass(frozen=True)
class _Raw:
    t_s: NDArray[np.float64]
    vm: NDArray[np.float64]  # (N, ny) absolute p.u.
    dm: NDArray[np.float64]  # (N, nd) absolute MW / Mvar
    u: NDArray[np.float64]  # (N, nu) pf deviation or Q in p.u. of rating
    d_ref: NDArray[np.float64]  # (N, nd) reference deviation


def _check_plant(plant: object) -> PlantLike:
    if not isinstance(plant, PlantLike):
        raise TypeError(
            f"make_plant() returned {type(plant).__name__}, which lacks t_s/measure/apply/advance "
            "(see mvmpc.identification.PlantLike)"
        )
    return plant


def _index(names: tuple[str, ...], wanted: tuple[str, ...], what: str) -> NDArray[np.intp]:
    pos = {n: i for i, n in enumerate(names)}
    missing = [n for n in wanted if n not in pos]
    if missing:
        raise KeyError(f"the plant does not report {what} {missing}; it reports {names}")
    return np.array([pos[n] for n in wanted], dtype=np.intp)


def _levels(cfg: IdentificationConfig, m0: Measurement, p_frac: float, q_frac: float):
    """Signed P and Q deviations (MW, Mvar) per disturbance DG, and the initial P/Q."""
    dg_idx = _index(m0.dg_names, cfg.disturbance_dgs, "DGs")
    p0 = np.asarray(m0.p_mw, dtype=float)[dg_idx]
    q0 = np.asarray(m0.q_mvar, dtype=float)[dg_idx]
    rating = np.array([cfg.dg_rating_mva[dg] for dg in cfg.disturbance_dgs])
    dp = p_frac * rating
    tol = 1e-9 * rating
    out_of_range = (p0 + dp < -tol) | (p0 + dp > rating + tol)
    dp = np.where(out_of_range, -dp, dp)
    still = (p0 + dp < -tol) | (p0 + dp > rating + tol)
    if np.any(still):
        bad = [cfg.disturbance_dgs[i] for i in np.flatnonzero(still)]
        raise ValueError(
            f"a P step of {p_frac:+.0%} of rating does not fit in [0, rating] for {bad}"
        )
    return p0, q0, dp, q_frac * rating


def _check_q(cfg: IdentificationConfig, m0: Measurement) -> None:
    if cfg.q_check_tol_pu is None:
        return
    reported = [dg for dg in cfg.manipulated_dgs if dg in m0.dg_names]  # check what is measured
    idx = _index(tuple(m0.dg_names), tuple(reported), "DGs")
    q = np.asarray(m0.q_mvar, dtype=float)[idx]
    rating = np.array([cfg.dg_rating_mva[dg] for dg in reported])
    bad = [
        f"{dg} (Q={q[i]:+.4g} Mvar = {q[i] / rating[i]:+.4f} p.u.)"
        for i, dg in enumerate(reported)
        if abs(q[i]) > cfg.q_check_tol_pu * rating[i]
    ]
    if bad:
        raise ValueError(
            "input_kind='q' needs the manipulated DG(s) at Q = 0 at the operating point, but: "
            f"{', '.join(bad)}; start the plant in Q mode at Q = 0 (or q_check_tol_pu=None)"
        )


def _check_pf(cfg: IdentificationConfig, m0: Measurement) -> None:
    if cfg.input_kind == "q":
        _check_q(cfg, m0)
        return
    if cfg.pf_check_tol is None:
        return
    reported = [dg for dg in cfg.manipulated_dgs if dg in m0.dg_names]  # check what is measured
    idx = _index(tuple(m0.dg_names), tuple(reported), "DGs")
    p = np.asarray(m0.p_mw, dtype=float)[idx]
    q = np.asarray(m0.q_mvar, dtype=float)[idx]
    pf = pf_from_pq(p, q)
    bad = [
        f"{dg} (P={p[i]:.4g} MW, Q={q[i]:+.4g} Mvar, pf={pf[i]:.4f})"
        for i, dg in enumerate(reported)
        if p[i] > 1e-6 and abs(pf[i] - cfg.pf_initial) > cfg.pf_check_tol
    ]
    if bad:
        raise ValueError(
            f"manipulated DG(s) do not run at pf_initial = {cfg.pf_initial} at the operating "
            f"point: {', '.join(bad)}; set pf_initial (or pf_check_tol=None)"
        )


def _run(
    make_plant: Callable[[], PlantLike],
    cfg: IdentificationConfig,
    u_dev: NDArray[np.float64],
    p_on: NDArray[np.bool_],
    q_on: NDArray[np.bool_],
    p_frac: float,
    q_frac: float,
    settled: int = 0,
) -> _Raw:
    """Run one experiment. ``u_dev`` (N, nu) input deviations; ``p_on``/``q_on`` (N, ndg) levels.

    ``settled > 0``: stop once ``settled`` consecutive samples after the last command equal the
    sample before them bitwise (voltages and every DG's P and Q), and fill the rest with it
    (:attr:`IdentificationConfig.settled_samples`).

    With ``input_kind="q"`` the Q references of all manipulated DGs are sent at sample 0 (Q = 0
    unless the input moves then), so they run on a Q reference whatever mode the plant started
    in; the check at sample 0 has confirmed Q = 0 already, so this moves nothing.
    """
    n = u_dev.shape[0]
    plant = _check_plant(make_plant())
    buses = cfg.output_buses
    t0 = float(plant.t_s)
    big_t = cfg.sampling_time_s
    m0 = plant.measure(buses)
    _check_pf(cfg, m0)
    bus_names0 = tuple(m0.bus_names)
    bus_idx = _index(bus_names0, buses, "buses")
    dg_names0 = tuple(m0.dg_names)
    ndg = len(cfg.disturbance_dgs)
    if ndg:
        p0, q0, dp, dq = _levels(cfg, m0, p_frac, q_frac)
        dg_idx = _index(dg_names0, cfg.disturbance_dgs, "DGs")
    else:
        p0 = q0 = dp = dq = np.zeros(0)
        dg_idx = np.zeros(0, dtype=np.intp)

    # Pre-compute every command so the loop does nothing but talk to the plant.
    p_abs = p0 + np.where(p_on, dp, 0.0)
    q_abs = q0 + np.where(q_on, dq, 0.0)
    commands = _commands(cfg, u_dev, p_abs, q_abs, p0, q0)

    ny, nd = len(buses), 2 * ndg
    t_rec = np.empty(n)
    vm = np.empty((n, ny))
    dm = np.empty((n, nd))
    hook = cfg.set_p_ref
    m = m0
    changes = [k for k, (sp, hooks) in enumerate(commands) if sp is not None or hooks]
    last_change = changes[-1] if changes else -1
    same, prev = 0, None
    for k in range(n):
        if k:
            m = plant.measure(buses)
            if m.bus_names != bus_names0:
                bus_idx = _index(tuple(m.bus_names), buses, "buses")
                bus_names0 = tuple(m.bus_names)
            if m.dg_names != dg_names0 and ndg:
                dg_idx = _index(tuple(m.dg_names), cfg.disturbance_dgs, "DGs")
                dg_names0 = tuple(m.dg_names)
        t_rec[k] = m.t_s
        vm[k] = m.vm_pu[bus_idx]
        if ndg:
            dm[k, 0::2] = m.p_mw[dg_idx]
            dm[k, 1::2] = m.q_mvar[dg_idx]
        if settled and k > last_change:
            # every quantity measured at this sample, compared bitwise with the sample before
            now = (m.vm_pu[bus_idx].tobytes(), np.asarray(m.p_mw).tobytes(),
                   np.asarray(m.q_mvar).tobytes())
            same = same + 1 if now == prev else 0
            prev = now
            if same >= settled:
                t_rec[k + 1:] = t0 + big_t * np.arange(k + 1, n)
                vm[k + 1:] = vm[k]
                dm[k + 1:] = dm[k]
                break
        sp, hooks = commands[k]
        if sp is not None:
            plant.apply(sp)
        for dg, val in hooks:
            hook(plant, dg, val)  # type: ignore[misc]
        if k + 1 < n:
            plant.advance(t0 + (k + 1) * big_t)

    _check_record(t_rec, vm, dm, t0, big_t)
    d_ref = np.empty((n, nd))
    d_ref[:, 0::2] = p_abs - p0
    d_ref[:, 1::2] = q_abs - q0
    return _Raw(t_s=t_rec, vm=vm, dm=dm, u=u_dev.astype(float, copy=True), d_ref=d_ref)


def _commands(cfg: IdentificationConfig, u_dev: NDArray[np.float64], p_abs: NDArray[np.float64],
              q_abs: NDArray[np.float64], p0: NDArray[np.float64], q0: NDArray[np.float64],
              ) -> list[tuple[Setpoints | None, list[tuple[str, float]]]]:
    """Per sample, the setpoints to apply (None: nothing changes) and the ``set_p_ref`` hook
    calls: only the references that change from the previous sample (with ``input_kind="q"``
    every input's at sample 0). ``p_abs``/``q_abs`` (N, ndg): the disturbance DGs' absolute
    references, ``p0``/``q0`` their levels before the experiment."""
    n = u_dev.shape[0]
    q_mode = cfg.input_kind == "q"
    if q_mode:
        u_rating = np.array([cfg.dg_rating_mva[dg] for dg in cfg.manipulated_dgs])
        u_abs = u_dev * u_rating  # Mvar
        prev_u = np.full(len(cfg.manipulated_dgs), np.nan)  # send all at sample 0
    else:
        u_abs = cfg.pf_initial + u_dev
        prev_u = np.full(len(cfg.manipulated_dgs), cfg.pf_initial)
    prev_p, prev_q = p0.copy(), q0.copy()
    use_hook = cfg.set_p_ref is not None
    commands: list[tuple[Setpoints | None, list[tuple[str, float]]]] = []
    for k in range(n):
        cu = np.flatnonzero(u_abs[k] != prev_u)
        cp = np.flatnonzero(p_abs[k] != prev_p)
        cq = np.flatnonzero(q_abs[k] != prev_q)
        u_ref = {cfg.manipulated_dgs[j]: float(u_abs[k, j]) for j in cu}
        pf_ref = {} if q_mode else u_ref
        q_ref = {cfg.disturbance_dgs[j]: float(q_abs[k, j]) for j in cq}
        if q_mode:
            q_ref.update(u_ref)
        p_ref = [(cfg.disturbance_dgs[j], float(p_abs[k, j])) for j in cp]
        sp: Setpoints | None = None
        p_sp = {} if use_hook else dict(p_ref)
        if pf_ref or q_ref or p_sp:
            sp = Setpoints(pf_ref=pf_ref, q_ref_mvar=q_ref, p_ref_mw=p_sp)
        commands.append((sp, p_ref if use_hook else []))
        prev_u, prev_p, prev_q = u_abs[k], p_abs[k], q_abs[k]
    return commands


def _check_record(t_rec: NDArray[np.float64], vm: NDArray[np.float64],
                  dm: NDArray[np.float64], t0: float, big_t: float) -> None:
    """RuntimeError if the plant's clock missed a sample time, ValueError if it reported a NaN
    voltage or P/Q."""
    expected = t0 + big_t * np.arange(len(t_rec))
    late = np.flatnonzero(np.abs(t_rec - expected) > 1e-6 * big_t + 1e-9)
    if late.size:
        k = int(late[0])
        raise RuntimeError(
            f"plant clock is {t_rec[k]} s at sample {k}, expected {expected[k]} s: advance(t_s) "
            "must integrate to the absolute time t_s"
        )
    for arr, what in ((vm, "voltage"), (dm, "P/Q")):
        if not np.all(np.isfinite(arr)):
            k = int(np.argwhere(~np.isfinite(arr))[0, 0])
            raise ValueError(f"the plant reported a missing (NaN) {what} measurement at sample {k}")


def _add_noise(raw: _Raw, cfg: IdentificationConfig, rng: np.random.Generator | None) -> _Raw:
    if rng is None:
        return raw
    vm = raw.vm.copy()
    if cfg.noise_std_vm_pu:
        vm += rng.normal(0.0, cfg.noise_std_vm_pu, vm.shape)
    dm = raw.dm.copy()
    if cfg.noise_std_p_mw:
        dm[:, 0::2] += rng.normal(0.0, cfg.noise_std_p_mw, dm[:, 0::2].shape)
    if cfg.noise_std_q_mvar:
        dm[:, 1::2] += rng.normal(0.0, cfg.noise_std_q_mvar, dm[:, 1::2].shape)
    return _Raw(t_s=raw.t_s, vm=vm, dm=dm, u=raw.u, d_ref=raw.d_ref)


def _record(
    raw: _Raw,
    cfg: IdentificationConfig,
    label: str,
    free: _Raw | None = None,
    step_channel: str | None = None,
    step_size: float | None = None,
) -> ExperimentRecord:
    if free is not None:
        y_ref, d_ref0 = free.vm, free.dm
    else:
        k0 = cfg.step_index
        y_ref = np.broadcast_to(raw.vm[: k0 + 1].mean(axis=0), raw.vm.shape).copy()
        d_ref0 = np.broadcast_to(raw.dm[: k0 + 1].mean(axis=0), raw.dm.shape).copy()
    return ExperimentRecord(
        label=label,
        t_s=raw.t_s,
        u=raw.u,
        d=raw.dm - d_ref0,
        y=raw.vm - y_ref,
        d_ref=raw.d_ref,
        y_reference=y_ref,
        d_reference=d_ref0,
        step_channel=step_channel,
        step_size=step_size,
    )


# ------------------------------------------------------------ step experiments
@dataclass(frozen=True, eq=False)
class StepIdentification:
    """Result of :func:`identify_step`.

    Attributes
    ----------
    model : ImpulseResponseModel
        ``method="step"``.
    records : mapping of str to ExperimentRecord
        One per stepped channel, keyed by channel name (``"pf_ref:DG4"``, ``"p_mw:DG1"``...).
    free : ExperimentRecord or None
        The free-response record (nothing moved), if ``subtract_free_response``.
    step_sizes : mapping of str to float
        Signed step per channel (pf units, MW, Mvar).
    """

    model: ImpulseResponseModel
    records: Mapping[str, ExperimentRecord]
    free: ExperimentRecord | None
    step_sizes: Mapping[str, float]


EXPERIMENT_THREADS = min(4, os.cpu_count() or 1)
"""Threads the step experiments of :func:`step_experiments` run in (each on its own plant copy;
same records as one after the other)."""


def step_experiments(
    make_plant: Callable[[], PlantLike], config: IdentificationConfig
) -> tuple[dict[str, ExperimentRecord], ExperimentRecord | None]:
    """Run one step experiment per input and per disturbance channel (plus the free response).

    Each record has ``config.step_record_length`` samples; the step is applied at sample
    ``k0 = config.n_settle`` (after measuring it) and held. Input steps lower one DG's pf reference
    from ``pf_initial`` by ``pf_step`` (or, with ``input_kind="q"``, move its Q reference from 0
    by ``q_input_step_pu`` times its rating); disturbance steps move one DG's active-power
    reference by ``p_step_frac`` (or its reactive-power reference by ``q_step_frac``) times its
    rating.

    Parameters
    ----------
    make_plant : callable
        Returns a fresh plant at the operating point (:class:`PlantLike`), one per experiment.
    config : IdentificationConfig
        The experiment settings (channels, amplitudes, sampling time in s, noise).

    Returns
    -------
    (dict of str to ExperimentRecord, ExperimentRecord or None)
        Records keyed by channel name, and the free-response record.
    """
    cfg = config
    n, k0 = cfg.step_record_length, cfg.step_index
    nu, ndg = len(cfg.manipulated_dgs), len(cfg.disturbance_dgs)
    zeros_u = np.zeros((n, nu))
    off = np.zeros((n, ndg), dtype=bool)
    rng = np.random.default_rng(cfg.seed) if cfg.noise_in_steps else None
    frac = (cfg.p_step_frac, cfg.q_step_frac)
    settle = cfg.settled_samples

    # every experiment as (channel, disturbance column or -1 for an input, input deviations,
    # P levels, Q levels), in the serial order; the free response first
    plan: list[tuple[str, int, Any, Any, Any]] = []
    for j, name in enumerate(cfg.input_names):
        u = zeros_u.copy()
        u[k0:, j] = cfg.input_step
        plan.append((name, -1, u, off, off))
    for j in range(ndg):
        for which in ("p", "q"):
            on = off.copy()
            on[k0:, j] = True
            p_on, q_on = (on, off) if which == "p" else (off, on)
            col = 2 * j + (0 if which == "p" else 1)
            plan.append((cfg.disturbance_names[col], col, zeros_u, p_on, q_on))
    runs = ([(zeros_u, off, off)] if cfg.subtract_free_response else []) + [
        (u, p_on, q_on) for _, _, u, p_on, q_on in plan]
    # independent simulations, each on its own plant (made here, in the serial order), in
    # threads (the plant's kernels release the GIL); the noise is drawn afterwards in the serial
    # order, so the records are the serial ones
    with ThreadPoolExecutor(max_workers=max(1, min(EXPERIMENT_THREADS, len(runs))),
                            thread_name_prefix="mvmpc-step") as pool:
        futures = []
        for u, p_on, q_on in runs:
            plant = make_plant()
            futures.append(pool.submit(_run, lambda p=plant: p, cfg, u, p_on, q_on, *frac,
                                       settle))
        raws = [_add_noise(f.result(), cfg, rng) for f in futures]
    free_raw = raws.pop(0) if cfg.subtract_free_response else None
    records: dict[str, ExperimentRecord] = {}
    for (name, col, _, _, _), raw in zip(plan, raws, strict=True):
        size = cfg.input_step if col < 0 else float(raw.d_ref[-1, col])
        records[name] = _record(raw, cfg, f"step:{name}", free_raw, name, size)
    free = _record(free_raw, cfg, "free") if free_raw is not None else None
    return records, free


def _deconvolve(
    recs: Sequence[ExperimentRecord], m: int, k0: int, use_u: bool, use_d: bool
) -> tuple[NDArray[np.float64], int, float]:
    """Least-squares impulse response from step records.

    An input step is applied at sample ``k0`` (``u(k0) != 0``) while a measured disturbance first
    moves at ``k0 + 1``; the rows used are the ``M`` samples after that first non-zero sample. In
    them every lag 1..M is excited and no lag beyond M, so for a noise-free linear plant the
    solution is exact (no truncation error). Returns (coefficients (M, ny, n), rank, condition
    number of the column-scaled regressor).
    """
    blocks, targets = [], []
    for r in recs:
        x = np.hstack([r.u] * use_u + [r.d] * use_d)
        first = k0 if np.any(r.u[k0] != 0.0) else k0 + 1
        phi = lagged_regressor(x, m)[first + 1 : first + m + 1]
        blocks.append(phi)
        targets.append(r.y[first + 1 : first + m + 1])
    phi = np.vstack(blocks)
    y = np.vstack(targets)
    n_ch = phi.shape[1] // m
    col_scale = np.linalg.norm(phi, axis=0)
    col_scale[col_scale == 0.0] = 1.0
    theta, _, rank, sv = np.linalg.lstsq(phi / col_scale, y, rcond=None)
    theta = theta / col_scale[:, None]
    cond = float(sv[0] / sv[-1]) if sv.size and sv[-1] > 0 else math.inf
    coeffs = np.transpose(theta.reshape(n_ch, m, y.shape[1]), (1, 2, 0))
    return np.ascontiguousarray(coeffs), int(rank), cond


def identify_step(
    make_plant: Callable[[], PlantLike],
    config: IdentificationConfig,
    *,
    operating_point: str = "",
    network: str = "",
    plant_version: str = "",
) -> StepIdentification:
    """Identify ``g`` and ``gamma`` from step experiments (the paper's procedure).

    ``g_i = (s_i - s_{i-1}) / step`` for each input step (``s`` the sampled step response of the
    voltage deviations, ``s_0`` the sample at which the step is applied), and ``gamma`` by
    least-squares deconvolution of the *measured* disturbance records of all disturbance
    experiments together (P and Q of one DG move together when one reference is stepped, and
    neither is an ideal step). With ``step_solver="joint"`` both are solved together.

    Parameters
    ----------
    make_plant : callable
        Returns a fresh plant at the operating point.
    config : IdentificationConfig
    operating_point, network, plant_version : str
        Stored in the model's metadata.

    Returns
    -------
    StepIdentification
        ``model.info`` holds the step sizes, the in-sample NRMSE of the model on every step record
        (``"record_nrmse"``, per output) and, per input, ``"settling_tail"``: the largest change of
        the step response over the ``n_extra`` samples after ``M`` relative to its largest value
        (should be small if ``M`` covers the dynamics).
    """
    cfg = config
    records, free = step_experiments(make_plant, cfg)
    m, k0 = cfg.M, cfg.step_index
    u_recs = [records[n] for n in cfg.input_names]
    d_recs = [records[n] for n in cfg.disturbance_names]
    ny, nu, nd = len(cfg.output_buses), len(cfg.input_names), len(cfg.disturbance_names)
    info: dict[str, Any] = {
        "experiment": "step", "step_solver": cfg.step_solver, "input_kind": cfg.input_kind,
    }
    if cfg.step_solver == "joint":
        coeffs, rank, cond = _deconvolve(u_recs + d_recs, m, k0, use_u=True, use_d=True)
        g, gamma = coeffs[:, :, :nu], coeffs[:, :, nu:]
        info.update(deconvolution_rank=rank, deconvolution_cond=cond)
    else:
        g = np.empty((m, ny, nu))
        for j, r in enumerate(u_recs):
            s = r.y[k0 : k0 + m + 1]
            g[:, :, j] = np.diff(s, axis=0) / r.step_size
        if nd:
            gamma, rank, cond = _deconvolve(d_recs, m, k0, use_u=False, use_d=True)
            info.update(deconvolution_rank=rank, deconvolution_cond=cond)
        else:
            gamma = np.zeros((m, ny, 0))
    tails = {}
    for r in u_recs:
        s = r.y[k0:]
        peak = float(np.max(np.abs(s)))
        tail = float(np.max(np.abs(s[m:] - s[m]))) if peak > 0 else 0.0
        tails[r.step_channel] = tail / peak if peak > 0 else 0.0
    model0 = ImpulseResponseModel(
        g=g, gamma=gamma, sampling_time_s=cfg.sampling_time_s, output_names=cfg.output_buses,
        input_names=cfg.input_names, disturbance_names=cfg.disturbance_names,
    )
    rec_fit = {  # None where an output does not move at all in that record (fit undefined)
        name: [None if math.isnan(v) else v for v in nrmse(r.y, model0.simulate(r.u, r.d)).tolist()]
        for name, r in records.items()
    }
    coupling = {}
    if nd:
        d_scale = np.array([abs(records[n].step_size) for n in cfg.disturbance_names])
        for r in u_recs:
            coupling[r.step_channel] = float(np.max(np.abs(r.d) / d_scale)) if r.d.size else 0.0
    step_sizes = {name: float(r.step_size) for name, r in records.items()}
    info.update(
        step_sizes=step_sizes,
        settling_tail=tails,
        record_nrmse=rec_fit,
        d_moved_by_inputs=coupling,
        subtract_free_response=cfg.subtract_free_response,
        n_extra=cfg.n_extra,
    )
    model = ImpulseResponseModel(
        g=g,
        gamma=gamma,
        sampling_time_s=cfg.sampling_time_s,
        output_names=cfg.output_buses,
        input_names=cfg.input_names,
        disturbance_names=cfg.disturbance_names,
        operating_point=operating_point,
        network=network,
        method="step",
        plant_version=plant_version,
        info=info,
    )
    return StepIdentification(
        model=model,
        records=MappingProxyType(records),
        free=free,
        step_sizes=MappingProxyType(step_sizes),
    )


# ------------------------------------------------------ random-binary experiment
def _random_binary(rng: np.random.Generator, n: int, k0: int, hold: int, n_ch: int) -> NDArray:
    n_seg = -(-(n - k0) // hold)
    levels = rng.integers(0, 2, size=(n_seg, n_ch)).astype(bool)
    # Make sure every channel switches at least once (identifiability), without bias.
    for c in np.flatnonzero(levels.min(axis=0) == levels.max(axis=0)):
        levels[rng.integers(0, n_seg), c] ^= True
    out = np.zeros((n, n_ch), dtype=bool)
    out[k0:] = np.repeat(levels, hold, axis=0)[: n - k0]
    return out


def prbs_experiment(
    make_plant: Callable[[], PlantLike], config: IdentificationConfig, *, seed: int
) -> ExperimentRecord:
    """One experiment moving all inputs and disturbance references by independent random binary
    signals, with measurement noise.

    After ``n_settle`` samples at the operating point every channel switches at random between its
    initial value and initial + amplitude (``prbs_pf_amplitude`` downwards for the pf, or
    ``prbs_q_input_pu`` of the rating for a Q input, ``prbs_p_frac`` / ``prbs_q_frac`` of the
    rating for the disturbance P and Q), the level being redrawn every
    ``prbs_hold`` samples. Signals and noise come from ``numpy.random.default_rng(seed)``.

    Parameters
    ----------
    make_plant : callable
        Returns a fresh plant at the operating point (:class:`PlantLike`), one per experiment.
    config : IdentificationConfig
        The experiment settings (channels, amplitudes, sampling time in s, noise).
    seed : int
        Seed of the random-binary signals and the measurement noise.

    Returns
    -------
    ExperimentRecord
        ``prbs_n_samples`` samples, deviations from the mean of the first ``n_settle + 1``.
    """
    cfg = config
    n, k0, hold = cfg.prbs_n_samples, cfg.step_index, cfg.prbs_hold
    nu, ndg = len(cfg.manipulated_dgs), len(cfg.disturbance_dgs)
    sig_ss, noise_ss = np.random.SeedSequence(seed).spawn(2)
    levels = _random_binary(np.random.default_rng(sig_ss), n, k0, hold, nu + 2 * ndg)
    u = np.where(levels[:, :nu], cfg.prbs_input_level, 0.0)
    p_on, q_on = levels[:, nu : nu + ndg], levels[:, nu + ndg :]
    raw = _run(make_plant, cfg, u, p_on, q_on, cfg.prbs_p_frac, cfg.prbs_q_frac)
    raw = _add_noise(raw, cfg, np.random.default_rng(noise_ss))
    return _record(raw, cfg, f"prbs:seed={seed}")


@dataclass(frozen=True, eq=False)
class FIRIdentification:
    """Result of :func:`identify_fir`: the model, the record it was fitted on and the estimator.

    Attributes
    ----------
    model : ImpulseResponseModel
        The identified model.
    record : ExperimentRecord
        The random-binary experiment it was fitted on.
    regressor : FIRRegressor
        The fitted estimator.
    """

    model: ImpulseResponseModel
    record: ExperimentRecord
    regressor: FIRRegressor


def identify_fir(
    make_plant: Callable[[], PlantLike],
    config: IdentificationConfig,
    *,
    operating_point: str = "",
    network: str = "",
    plant_version: str = "",
) -> FIRIdentification:
    """Identify ``g`` and ``gamma`` by regularised least squares from one random-binary experiment.

    Runs :func:`prbs_experiment` with ``config.seed`` and fits a
    :class:`~mvmpc.identification.fir.FIRRegressor` (``M``, ``fir_ridge``, ``fir_kernel``,
    ``fir_decay``) to the input deviations (pf references, or Q references in p.u. of rating)
    and the *measured* disturbance deviations.

    Parameters
    ----------
    make_plant : callable
        Returns a fresh plant at the operating point (:class:`PlantLike`), one per experiment.
    config : IdentificationConfig
        The experiment settings (channels, amplitudes, sampling time in s, noise).
    operating_point : str, default ""
        Operating point identified at, e.g. ``"7am"`` (model metadata).
    network : str, default ""
        Name or fingerprint of the network (model metadata).
    plant_version : str, default ""
        Plant version (model metadata).

    Returns
    -------
    FIRIdentification
        ``model.method == "fir-ls"``; ``model.info`` holds the estimator settings, fitted offset,
        residual std per output and the experiment settings.
    """
    cfg = config
    rec = prbs_experiment(make_plant, cfg, seed=cfg.seed)
    reg = FIRRegressor(
        M=cfg.M, ridge=cfg.fir_ridge, kernel=cfg.fir_kernel, decay=cfg.fir_decay
    ).fit(rec.u, rec.d, rec.y)
    info = {
        "experiment": "prbs",
        "seed": cfg.seed,
        "n_samples": cfg.prbs_n_samples,
        "hold": cfg.prbs_hold,
        "input_kind": cfg.input_kind,
        "pf_amplitude": cfg.prbs_pf_amplitude,
        "q_input_pu": cfg.prbs_q_input_pu,
        "p_frac": cfg.prbs_p_frac,
        "q_frac": cfg.prbs_q_frac,
        "noise_std_vm_pu": cfg.noise_std_vm_pu,
        "noise_std_p_mw": cfg.noise_std_p_mw,
        "noise_std_q_mvar": cfg.noise_std_q_mvar,
    }
    model = reg.to_model(
        sampling_time_s=cfg.sampling_time_s,
        output_names=cfg.output_buses,
        input_names=cfg.input_names,
        disturbance_names=cfg.disturbance_names,
        operating_point=operating_point,
        network=network,
        plant_version=plant_version,
        info=info,
    )
    return FIRIdentification(model=model, record=rec, regressor=reg)


# ------------------------------------------------------------------ validation
