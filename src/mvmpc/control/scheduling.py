"""Gain scheduling of the impulse-response MPC over operating points.

The paper's conclusions propose to adapt the MPC to the operating condition, with "different
linearized (impulse response) models determined at any new operating condition" and gain
scheduling. :class:`ScheduledMPCController` does that with a small set of operating points
(e.g. the benchmark's 1am, 7am, 1pm and 7pm), each given by

* an identified impulse-response model (inputs ``pf_ref:<DG>``, as the paper's MPC);
* the DG active powers that characterise it (MW; e.g. ``benchmark_net(hour).sgen.p_mw``);
* its OPF references (``v_ref_pu`` of the controlled nodes, ``pf_ref`` of the manipulated DGs;
  e.g. :func:`mvmpc.control.opf.opf_references` at that hour).

Which operating point applies is decided every step from the **measured** DG active powers only:
the scheduling variable is the vector ``x = P / S_rated`` of the scheduling DGs (p.u. of their
ratings, so large and small machines count alike), and the distance of the measurement to
operating point ``h`` is the Euclidean norm ``d_h = ||x - x_h||`` (p.u.). The pf-input gain of a DG
is proportional to its P (``Q = -P tan(acos pf)``, see ``docs/modelling.md``), so the DG powers are
the natural scheduling variable; loads are not measured and do not enter.

Policies
--------
``"nearest"``
    Use the model (and references) of the nearest operating point. To avoid chattering between
    two operating points when the measurement lies half-way, a switch from the active point ``a``
    to the nearest ``c`` happens only if ``d_c < d_a - hysteresis_pu`` **and** at least
    ``min_dwell_s`` have passed since the last model change (or since :meth:`initialise`).
``"blend"``
    Inverse-distance (Shepard) weights ``w_h = d_h^-p / sum_j d_j^-p`` (``p = blend_power``; one-hot
    at an operating point, ``d_h <= 1e-9``), and the blended model
    ``g = sum_h w_h g_h``, ``gamma = sum_h w_h gamma_h`` (all models must have the same channels,
    sampling time and ``M``). The references are blended with the same weights (a convex
    combination, so power factors stay within their range); this approximates the OPF references
    at the point in between, which are not available without the network model. The MPC is rebuilt
    only when some weight has moved by more than ``blend_threshold`` from the weights of the model
    in use, and not within ``min_dwell_s`` of the last rebuild.

Model changes
-------------
At every change a new :class:`~mvmpc.control.mpc_controller.MPCController` is built for the new
model and references and initialised from the current measurement: its past inputs are all set to
the measured power factors and its past disturbances to the measured P/Q (a **constant past**).
That is exact only if the plant is in (near) steady state at the switch: the responses still under
way to earlier input moves are then forgotten, and the disturbance estimate ``delta_hat`` absorbs
the resulting offset at the first step, so a switch during a fast transient gives a prediction error
for up to ``M`` samples. The minimum dwell time and the hysteresis keep switches rare; the
operating points the benchmark schedules on (hours of the day) change slowly.

The slack-driven OLTC logic is owned by the scheduler, not by the inner MPC controller, so its
dwell timer survives model changes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from mvmpc.control.base import ControlAction, StepCounters
from mvmpc.control.mpc import MPCConfig
from mvmpc.control.mpc_controller import MPCController
from mvmpc.control.oltc import OLTCConfig, SlackOLTCLogic
from mvmpc.network.control_setup import ControlSetup
from mvmpc.signals import Measurement, Setpoints

__all__ = [
    "POLICIES",
    "BlendedModel",
    "References",
    "ScheduledMPCController",
    "SwitchRecord",
    "blend_models",
    "inverse_distance_weights",
]

POLICIES = ("nearest", "blend")

#: A distance (p.u.) at or below this counts as "at the operating point" (one-hot weights).
_AT_POINT_PU = 1e-9
#: Tolerance (s) on the dwell-time comparison (sample times are sums of floats).
_TIME_TOL_S = 1e-9


class References(Protocol):
    """OPF references of one operating point (e.g. :class:`mvmpc.control.opf.OPFResult`)."""

    @property
    def v_ref_pu(self) -> Mapping[str, float]:
        """Voltage references (p.u.) of (at least) the controlled nodes."""
        ...

    @property
    def pf_ref(self) -> Mapping[str, float]:
        """Absorbing power-factor references of (at least) the manipulated DGs."""
        ...


@dataclass(frozen=True, eq=False)
class BlendedModel:
    """A convex combination of impulse-response models (duck-types the MPC's model).

    Attributes
    ----------
    g : numpy.ndarray, shape (M, ny, nu)
        ``sum_h w_h g_h`` (p.u. voltage per unit pf).
    gamma : numpy.ndarray, shape (M, ny, nd)
        ``sum_h w_h gamma_h`` (p.u./MW, p.u./Mvar).
    sampling_time_s : float
        Sampling time T (s), common to all blended models.
    output_names, input_names, disturbance_names : tuple of str
        Channels, common to all blended models.
    weights : mapping of str to float
        Weight of each operating point (sum 1).
    operating_point : str
        ``"blend(7am=0.25,1pm=0.75)"``-style label (weights above 1e-3).
    """

    g: NDArray[np.float64]
    gamma: NDArray[np.float64]
    sampling_time_s: float
    output_names: tuple[str, ...]
    input_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    weights: Mapping[str, float]
    operating_point: str

    @property
    def M(self) -> int:
        """Impulse-response length."""
        return int(self.g.shape[0])


@dataclass(frozen=True)
class SwitchRecord:
    """One model change of a :class:`ScheduledMPCController`.

    Attributes
    ----------
    t_s : float
        Time (s) of the measurement at which the new model was taken into use.
    previous, active : str or None
        Active operating point before (None at :meth:`ScheduledMPCController.initialise`) and after.
    weights : mapping of str to float
        Weights of the model taken into use (one-hot for the ``"nearest"`` policy).
    distances : mapping of str to float
        Distances (p.u.) of the measurement to each operating point.
    """

    t_s: float
    previous: str | None
    active: str
    weights: Mapping[str, float]
    distances: Mapping[str, float]


def _channels(model: Any) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    return (tuple(model.output_names), tuple(model.input_names), tuple(model.disturbance_names))


def _gamma(model: Any, m: int, ny: int) -> NDArray[np.float64]:
    gamma = getattr(model, "gamma", None)
    return np.zeros((m, ny, 0)) if gamma is None else np.asarray(gamma, dtype=float)


def inverse_distance_weights(
    distances: Mapping[str, float], power: float = 2.0
) -> dict[str, float]:
    """Shepard (inverse-distance) interpolation weights.

    Parameters
    ----------
    distances : mapping of str to float
        Distance (>= 0, any unit) of the query point to each operating point.
    power : float
        Exponent ``p`` > 0 of ``w_h ∝ d_h^-p``; larger values favour the nearest point.

    Returns
    -------
    dict of str to float
        Weights in ``distances``' order, each in [0, 1], summing to 1. One-hot (1 for the first
        point at distance <= 1e-9) when the query point coincides with an operating point.

    Raises
    ------
    ValueError
        For no distances, a negative or non-finite distance, or ``power <= 0``.
    """
    if not distances:
        raise ValueError("need at least one operating point")
    if not (math.isfinite(power) and power > 0):
        raise ValueError(f"power must be finite and > 0, got {power}")
    names = list(distances)
    d = np.array([float(distances[n]) for n in names])
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError(f"distances must be finite and >= 0, got {dict(distances)}")
    hit = np.flatnonzero(d <= _AT_POINT_PU)
    if hit.size:
        w = np.zeros(len(names))
        w[hit[0]] = 1.0
    else:
        # scale by the smallest distance first: no overflow for tiny d, exact one-hot limit
        inv = (d.min() / d) ** power
        w = inv / inv.sum()
    return dict(zip(names, map(float, w), strict=True))


def blend_models(models: Mapping[str, Any], weights: Mapping[str, float]) -> BlendedModel:
    """``g = sum_h w_h g_h`` and ``gamma = sum_h w_h gamma_h``.

    Parameters
    ----------
    models : mapping of str to model
        Objects with ``g`` (M, ny, nu), optionally ``gamma`` (M, ny, nd), ``sampling_time_s`` and
        the channel names ``output_names``, ``input_names``, ``disturbance_names`` (e.g.
        :class:`mvmpc.identification.model.ImpulseResponseModel`).
    weights : mapping of str to float
        Weight per operating point (keys of ``models``; missing keys count as 0), each >= 0,
        summing to 1 (to 1e-9).

    Returns
    -------
    BlendedModel

    Raises
    ------
    ValueError
        For weights that are negative, do not sum to 1 or name unknown operating points, or for
        models that differ in channels, sampling time or shape.
    """
    unknown = set(weights) - set(models)
    if unknown:
        raise ValueError(f"weights name unknown operating points {sorted(unknown)}")
    w = {h: float(weights.get(h, 0.0)) for h in models}
    if any(not math.isfinite(v) or v < 0 for v in w.values()) or abs(sum(w.values()) - 1) > 1e-9:
        raise ValueError(f"weights must be >= 0 and sum to 1, got {w}")
    first_name = next(iter(models))
    first = models[first_name]
    chans = _channels(first)
    g0 = np.asarray(first.g, dtype=float)
    ts = float(first.sampling_time_s)
    g = np.zeros_like(g0)
    gamma = np.zeros_like(_gamma(first, *g0.shape[:2]))
    for h, model in models.items():
        gh = np.asarray(model.g, dtype=float)
        gam = _gamma(model, *gh.shape[:2])
        if _channels(model) != chans:
            raise ValueError(f"models {first_name!r} and {h!r} have different channels")
        if gh.shape != g0.shape or gam.shape != gamma.shape:
            raise ValueError(
                f"models {first_name!r} and {h!r} have different shapes: g {g0.shape} vs "
                f"{gh.shape}, gamma {gamma.shape} vs {gam.shape}"
            )
        if not math.isclose(float(model.sampling_time_s), ts, rel_tol=1e-12):
            raise ValueError(f"models {first_name!r} and {h!r} have different sampling times")
        if w[h]:
            g += w[h] * gh
            gamma += w[h] * gam
    label = ",".join(f"{h}={v:.3g}" for h, v in w.items() if v > 1e-3)
    return BlendedModel(
        g=g, gamma=gamma, sampling_time_s=ts, output_names=chans[0], input_names=chans[1],
        disturbance_names=chans[2], weights=MappingProxyType(w), operating_point=f"blend({label})",
    )


class ScheduledMPCController:
    """The paper's MPC layer with one impulse-response model per operating point, scheduled on
    the measured DG active powers (see the module docstring for the policies).

    Implements the :class:`~mvmpc.control.base.Controller` protocol.

    Parameters
    ----------
    models : mapping of str to model
        ``{operating_point: model}``; models as for
        :class:`~mvmpc.control.mpc_controller.MPCController` (outputs the controlled nodes, inputs
        ``pf_ref:<DG>``), e.g. :func:`mvmpc.identification.run.identify_all_hours`.
    dg_p_mw : mapping of str to mapping of str to float
        ``{operating_point: {dg: P (MW)}}``, the active powers characterising each operating
        point, e.g. ``dict(zip(net.sgen.name, net.sgen.p_mw))`` of ``benchmark_net(hour)``. The DGs
        named (the same for every operating point) are the scheduling DGs; they must be measured.
    references : mapping of str to References
        ``{operating_point: references}`` with ``v_ref_pu`` and ``pf_ref`` mappings, e.g.
        :func:`mvmpc.control.opf.opf_references` of ``benchmark_net(hour)``.
    setup : ControlSetup
        Controlled nodes, manipulated DGs, sampling time.
    dg_rating_mva : mapping of str to float
        Rating (MVA, > 0) of every scheduling DG; P is normalised by it.
    policy : {"nearest", "blend"}
    hysteresis_pu : float
        ``"nearest"``: switch only if the nearest point is nearer than the active one by more than
        this (p.u. of rating, Euclidean norm), >= 0.
    min_dwell_s : float
        Minimum time (s) between model changes (counted from :meth:`initialise` too), >= 0.
    blend_power : float
        ``"blend"``: inverse-distance exponent p > 0.
    blend_threshold : float
        ``"blend"``: rebuild when some weight moves by more than this (in [0, 1)).
    mpc : MPCConfig, optional
        Tuning shared by all operating points.
    oltc : OLTCConfig or None
        The slack-driven OLTC logic's settings; None disables it.
    name : str
    initial : str or None
        Operating point whose references :meth:`voltage_references` reports before
        :meth:`initialise` (the closed-loop runner asks once, before initialising); None reports
        none until then. The model in use at :meth:`initialise` is always chosen from the
        measurement.

    Attributes
    ----------
    active : str or None
        Operating point in use (``"blend"``: the one with the largest weight); None before
        :meth:`initialise`.
    weights : dict of str to float
        Weights of the model in use (one-hot for ``"nearest"``).
    distances : dict of str to float
        Distances (p.u.) of the last measurement to each operating point.
    n_switches : int
        Model changes since :meth:`initialise` (the initial choice not counted).
    switch_log : list of SwitchRecord
        Every model taken into use since :meth:`initialise`, the initial one first.
    controller : MPCController or None
        The inner MPC controller in use.
    counters : StepCounters
        ``fallbacks`` (summed over all inner controllers since :meth:`initialise`),
        ``tap_commands`` and ``extra["switches"]``.

    Raises
    ------
    ValueError
        On inconsistent operating points (different key sets, unknown or unrated DGs), bad
        settings, or (``"blend"``) models that cannot be blended.
    """

    def __init__(
        self,
        models: Mapping[str, Any],
        dg_p_mw: Mapping[str, Mapping[str, float]],
        references: Mapping[str, References],
        setup: ControlSetup,
        dg_rating_mva: Mapping[str, float],
        *,
        policy: Literal["nearest", "blend"] = "nearest",
        hysteresis_pu: float = 0.05,
        min_dwell_s: float = 60.0,
        blend_power: float = 2.0,
        blend_threshold: float = 0.05,
        mpc: MPCConfig | None = None,
        oltc: OLTCConfig | None = None,
        name: str = "scheduled-mpc",
        initial: str | None = None,
    ) -> None:
        ops = tuple(models)
        if not ops:
            raise ValueError("need at least one operating point")
        for what, mapping in (("dg_p_mw", dg_p_mw), ("references", references)):
            if set(mapping) != set(ops):
                raise ValueError(
                    f"{what} must have the operating points of models {list(ops)}, got "
                    f"{list(mapping)}"
                )
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
        for label, value, lo in (("hysteresis_pu", hysteresis_pu, 0.0),
                                 ("min_dwell_s", min_dwell_s, 0.0)):
            if not (math.isfinite(value) and value >= lo):
                raise ValueError(f"{label} must be finite and >= {lo}, got {value}")
        if not (math.isfinite(blend_power) and blend_power > 0):
            raise ValueError(f"blend_power must be finite and > 0, got {blend_power}")
        if not (math.isfinite(blend_threshold) and 0 <= blend_threshold < 1):
            raise ValueError(f"blend_threshold must be in [0, 1), got {blend_threshold}")
        if initial is not None and initial not in ops:
            raise ValueError(f"initial {initial!r} is not an operating point {list(ops)}")
        dgs: tuple[str, ...] = tuple(dg_p_mw[ops[0]])
        if not dgs:
            raise ValueError("dg_p_mw must name at least one scheduling DG")
        for h in ops:
            if set(dg_p_mw[h]) != set(dgs):
                raise ValueError(
                    f"dg_p_mw[{h!r}] names DGs {sorted(dg_p_mw[h])}, dg_p_mw[{ops[0]!r}] "
                    f"{sorted(dgs)}: every operating point needs the same scheduling DGs"
                )
        missing = [d for d in dgs if d not in dg_rating_mva]
        if missing:
            raise ValueError(f"dg_rating_mva lacks the scheduling DG(s) {missing}")
        rating = np.array([float(dg_rating_mva[d]) for d in dgs])
        if not np.all(np.isfinite(rating) & (rating > 0)):
            raise ValueError(f"ratings must be finite and > 0, got {dict(dg_rating_mva)}")
        x_op = np.array([[float(dg_p_mw[h][d]) for d in dgs] for h in ops]) / rating
        if not np.all(np.isfinite(x_op)):
            raise ValueError("dg_p_mw must be finite")
        nodes, manip = tuple(setup.controlled_nodes), tuple(setup.manipulated_dgs)
        for h in ops:
            refs = references[h]
            lack_v = [n for n in nodes if n not in refs.v_ref_pu]
            lack_pf = [d for d in manip if d not in refs.pf_ref]
            if lack_v or lack_pf:
                raise ValueError(
                    f"references[{h!r}] lacks v_ref_pu of {lack_v} / pf_ref of {lack_pf}"
                )
        self.name = name
        self.setup = setup
        self.sampling_time_s = float(setup.sampling_time_s)
        self.policy: Literal["nearest", "blend"] = policy
        self.hysteresis_pu = float(hysteresis_pu)
        self.min_dwell_s = float(min_dwell_s)
        self.blend_power = float(blend_power)
        self.blend_threshold = float(blend_threshold)
        self.operating_points = ops
        self.scheduling_dgs = dgs
        self._models = dict(models)
        self._refs = {
            h: (
                {n: float(references[h].v_ref_pu[n]) for n in nodes},
                {d: float(references[h].pf_ref[d]) for d in manip},
            )
            for h in ops
        }
        self._rating = rating
        self._x_op = x_op
        self._mpc_cfg = mpc
        self._oltc_cfg = oltc
        self._initial = initial
        if policy == "blend":  # fail now, not at the first step
            blend_models(self._models, dict.fromkeys(ops, 1.0 / len(ops)))
        self.logic = SlackOLTCLogic(oltc) if oltc is not None else None
        self._ref_override: tuple[dict[str, float] | None, dict[str, float] | None] = (None, None)
        self._reset_state()

    # ------------------------------------------------------------------ state
    def _reset_state(self) -> None:
        self.active: str | None = None
        self.weights: dict[str, float] = {}
        self.distances: dict[str, float] = {}
        self.n_switches = 0
        self.switch_log: list[SwitchRecord] = []
        self.controller: MPCController | None = None
        self.counters = StepCounters(extra={"switches": 0.0})
        self._fallbacks_before = 0
        self._last_change_s = -math.inf
        self._v_ref_now: dict[str, float] | None = None
        self._model_now: Any = None

    @property
    def model(self) -> Any:
        """The model in use (an operating point's own model, or a :class:`BlendedModel`)."""
        return self._model_now

    def voltage_references(self) -> Mapping[str, float]:
        """Voltage references (p.u.) of the controlled nodes in use (empty before
        :meth:`initialise` unless ``initial`` was given)."""
        if self._v_ref_now is not None:
            return dict(self._v_ref_now)
        if self._initial is not None:
            return dict(self._refs[self._initial][0])
        return {}

    # ------------------------------------------------------------------ scheduling
    def operating_point_vector(self, m: Measurement) -> NDArray[np.float64]:
        """Measured ``P / S_rated`` (p.u.) of the scheduling DGs, in ``scheduling_dgs`` order.

        Parameters
        ----------
        m : Measurement
            The measurement; it must report every scheduling DG's active power (MW).

        Raises
        ------
        KeyError
            If a scheduling DG is not measured.
        ValueError
            If a measured P is not finite.
        """
        p, _ = m.dg(list(self.scheduling_dgs))
        x = np.asarray(p, dtype=float) / self._rating
        if not np.all(np.isfinite(x)):
            raise ValueError(f"non-finite DG active power measurement at t = {m.t_s} s: {p}")
        return x

    def distances_to(self, m: Measurement) -> dict[str, float]:
        """Euclidean distance (p.u. of rating) of the measured ``P / S_rated`` to each operating
        point's.

        Parameters
        ----------
        m : Measurement
            The measurement; it must report every scheduling DG's active power (MW).
        """
        d = np.linalg.norm(self._x_op - self.operating_point_vector(m)[None, :], axis=1)
        return dict(zip(self.operating_points, map(float, d), strict=True))

    def _nearest(self, dist: Mapping[str, float]) -> str:
        return min(self.operating_points, key=lambda h: dist[h])  # ties: first in order

    def _first_target(self, dist: Mapping[str, float]) -> dict[str, float]:
        """Weights of the first model, from the initial distances."""
        if self.policy == "nearest":
            cand = self._nearest(dist)
            return {h: float(h == cand) for h in self.operating_points}
        return inverse_distance_weights(dist, self.blend_power)

    def _target(self, dist: Mapping[str, float], active: str) -> dict[str, float] | None:
        """Weights to switch to now from the model of ``active``, or None to keep it."""
        if self.policy == "nearest":
            cand = self._nearest(dist)
            if cand == active or not dist[cand] < dist[active] - self.hysteresis_pu:
                return None
            return {h: float(h == cand) for h in self.operating_points}
        w = inverse_distance_weights(dist, self.blend_power)
        change = max(abs(w[h] - self.weights[h]) for h in self.operating_points)
        return w if change > self.blend_threshold else None

    def _use(self, weights: dict[str, float], m: Measurement) -> None:
        """Build and initialise the inner MPC for ``weights`` from measurement ``m``."""
        ops = self.operating_points
        if self.policy == "nearest":
            active = next(h for h in ops if weights[h] == 1.0)
            model = self._models[active]
            v_ref, pf_ref = self._refs[active]
        else:
            active = max(ops, key=lambda h: weights[h])
            model = blend_models(self._models, weights)
            nodes, manip = self.setup.controlled_nodes, self.setup.manipulated_dgs
            v_ref = {n: sum(weights[h] * self._refs[h][0][n] for h in ops) for n in nodes}
            pf_ref = {d: sum(weights[h] * self._refs[h][1][d] for h in ops) for d in manip}
        if self.controller is not None:
            self._fallbacks_before += self.controller.mpc.n_fallbacks
        v_over, pf_over = self._ref_override
        v_ref, pf_ref = v_over or v_ref, pf_over or pf_ref
        ctrl = MPCController(model, self.setup, v_ref, pf_ref, mpc=self._mpc_cfg, oltc=None,
                             name=f"{self.name}[{active}]")
        ctrl.initialise(m)  # constant past at the measured pf and P/Q (see the module docstring)
        previous = self.active
        self.controller = ctrl
        self._model_now = model
        self.active = active
        self.weights = dict(weights)
        self._v_ref_now = dict(v_ref)
        self._last_change_s = float(m.t_s)
        self.switch_log.append(SwitchRecord(
            t_s=float(m.t_s), previous=previous, active=active,
            weights=MappingProxyType(dict(weights)),
            distances=MappingProxyType(dict(self.distances)),
        ))

    def set_references(self, v_ref: Mapping[str, float] | None = None,
                       pf_ref: Mapping[str, float] | None = None) -> None:
        """Override the operating points' OPF references (e.g. references that follow a day).

        From now on every model in use, the current one and those chosen later, tracks these
        references instead of its operating point's own; None keeps that part (the override
        given before, or the operating point's references).

        Parameters
        ----------
        v_ref : mapping of str to float, optional
            Voltage references (p.u.) of (at least) every controlled node; None keeps the current
            ones.
        pf_ref : mapping of str to float, optional
            Power-factor references of (at least) every manipulated DG; None keeps the current ones.

        Raises
        ------
        ValueError
            If a controlled node or manipulated DG is missing.
        """
        nodes, manip = tuple(self.setup.controlled_nodes), tuple(self.setup.manipulated_dgs)
        v_over, pf_over = self._ref_override
        if v_ref is not None:
            missing = [n for n in nodes if n not in v_ref]
            if missing:
                raise ValueError(f"v_ref has no value for {missing}")
            v_over = {n: float(v_ref[n]) for n in nodes}
        if pf_ref is not None:
            missing = [d for d in manip if d not in pf_ref]
            if missing:
                raise ValueError(f"pf_ref has no value for {missing}")
            pf_over = {d: float(pf_ref[d]) for d in manip}
        self._ref_override = (v_over, pf_over)
        if self.controller is not None:
            self.controller.set_references(v_ref=v_over, pf_ref=pf_over)
            self._v_ref_now = dict(self.controller.voltage_references())

    # ------------------------------------------------------------------ Controller protocol
    def initialise(self, m0: Measurement) -> Setpoints:
        """Choose the operating point nearest to ``m0`` (no hysteresis, no dwell), build its MPC
        and fill its past with ``m0`` (steady state assumed); reset the OLTC logic.

        Parameters
        ----------
        m0 : Measurement
            The first measurement, at t = 0 (voltages p.u., powers MW/Mvar with Q > 0 injected).
        """
        self._reset_state()
        if self.logic is not None:
            self.logic.reset()
        self.distances = self.distances_to(m0)
        self._use(self._first_target(self.distances), m0)
        return Setpoints()

    def step(self, m: Measurement) -> ControlAction:
        """Update the schedule from ``m`` (maybe change the model), then one MPC (and OLTC) step.

        Parameters
        ----------
        m : Measurement
            This sample's measurement (voltages p.u., powers MW/Mvar with Q > 0 injected); NaN marks
            a missing value.

        Raises
        ------
        RuntimeError
            If called before :meth:`initialise`.
        """
        if self.controller is None or self.active is None:
            raise RuntimeError("ScheduledMPCController.step called before initialise")
        self.distances = self.distances_to(m)
        if m.t_s - self._last_change_s >= self.min_dwell_s - _TIME_TOL_S:
            target = self._target(self.distances, self.active)
            if target is not None:
                self._use(target, m)
                self.n_switches += 1
        ctrl = self.controller
        act = ctrl.step(m)
        tap = 0
        if self.logic is not None:
            tap = int(self.logic.step(m.t_s, act.eps1, act.eps2, m.tap_pos))
            self.counters.tap_commands += tap != 0
        self.counters.fallbacks = self._fallbacks_before + ctrl.mpc.n_fallbacks
        self.counters.extra["switches"] = float(self.n_switches)
        if tap:
            sp = Setpoints(pf_ref=act.setpoints.pf_ref, q_ref_mvar=act.setpoints.q_ref_mvar,
                           p_ref_mw=act.setpoints.p_ref_mw, tap_step=tap)
            act = ControlAction(setpoints=sp, eps1=act.eps1, eps2=act.eps2,
                                qp_status=act.qp_status, qp_time_s=act.qp_time_s)
        return act

