"""What an identification experiment talks to and how it is set up.

:class:`PlantLike` is the plant as an experiment sees it (measure / apply / advance: a simulator
or the real network); :class:`IdentificationConfig` is every setting of the experiments and the
fits, validated once (channels, step sizes, lengths, noise, the FIR fit's regularisation). The
signals' units and signs are stated in :mod:`mvmpc.identification.experiments`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from mvmpc.identification.fir import FIRRegressor
from mvmpc.signals import Measurement, Setpoints

__all__ = ["IdentificationConfig", "PlantLike", "SetPRef"]


@runtime_checkable
class PlantLike(Protocol):
    """What an identification experiment needs from a plant (simulator or test double)."""

    @property
    def t_s(self) -> float:
        """Current simulation time (s)."""
        ...

    def measure(self, buses: Sequence[str]) -> Measurement:
        """Sensor snapshot with the voltages of ``buses`` and P/Q of (at least) the DGs used.

        Parameters
        ----------
        buses : sequence of str
            Buses whose voltages (p.u.) are reported.
        """
        ...

    def apply(self, setpoints: Setpoints) -> None:
        """Send references; omitted entries leave the plant unchanged.

        Parameters
        ----------
        setpoints : Setpoints
            References (pf, Q in Mvar + injected, P in MW, tap steps).
        """
        ...

    def advance(self, t_s: float) -> None:
        """Integrate to the **absolute** time ``t_s`` (s).

        Parameters
        ----------
        t_s : float
            Absolute time (s) to integrate to.
        """
        ...


SetPRef = Callable[[PlantLike, str, float], None]
"""Hook ``set_p_ref(plant, dg, p_mw)`` that sets DG ``dg``'s active-power reference (MW)."""


def _names(value: Sequence[str], what: str, *, allow_empty: bool = False) -> tuple[str, ...]:
    if isinstance(value, str):
        raise ValueError(f"{what} must be a sequence of names, not the string {value!r}")
    out = tuple(value)
    if not out and not allow_empty:
        raise ValueError(f"{what} must not be empty")
    if any(not isinstance(n, str) or not n for n in out):
        raise ValueError(f"{what} must be non-empty strings, got {out}")
    if len(set(out)) != len(out):
        raise ValueError(f"{what} must be unique, got {out}")
    return out


def _pos_int(value: object, what: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{what} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _finite(value: object, what: str) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return x


@dataclass(frozen=True)
class IdentificationConfig:
    """Settings of the identification experiments, validated at construction.

    Step sizes. They must be large enough that the response stands well above measurement noise and
    the simulator's numerical noise (solver tolerances, ~1e-6 p.u.), and small enough that the
    network stays in its linear range. The defaults:

    * ``pf_step = 0.05`` (pf 1 -> 0.95): the DG then absorbs ``Q = P tan(acos 0.95) = 0.33 P``, a
      few tenths of a Mvar for the paper's DGs, i.e. voltage changes of the order of 1e-3 p.u. on a
      20 kV rural feeder, one to two orders above a 1e-4 p.u. sensor noise. Note that ``Q(pf)`` is
      strongly non-linear near pf = 1 (``dQ/dpf`` is unbounded there), so the identified gain in
      p.u. per unit pf depends on the step size; it is the secant gain over ``[1 - pf_step, 1]``.
    * ``p_step_frac = q_step_frac = -0.1``: 10 % of the DG rating, comparable to the pf step's Q and
      to ordinary load/production changes, far from machine limits. Negative means P decreases and
      Q goes towards absorption; a P step that would leave ``[0, rating]`` is flipped in sign.
    * ``q_input_step_pu = -0.1`` (``input_kind="q"``): the manipulated DG absorbs 10 % of its
      rating, 0.4-0.7 Mvar for the paper's DGs, the same order as the pf step's Q at mid
      production; unlike the pf step its size does not depend on the DG's P.

    Parameters
    ----------
    output_buses : sequence of str
        Controlled buses (voltage magnitudes, p.u.), e.g. ``("N03", "N06")``.
    manipulated_dgs : sequence of str
        DGs whose power-factor reference (``input_kind="pf"``; channels ``"pf_ref:<DG>"``) or
        reactive-power reference (``input_kind="q"``; channels ``"q_ref:<DG>"``) is an input.
    disturbance_dgs : sequence of str
        DGs whose measured P and Q are disturbances; channels ``"p_mw:<DG>"``, ``"q_mvar:<DG>"``.
    dg_rating_mva : mapping of str to float
        Rating (MVA) of each disturbance DG, sets the P/Q step sizes. Required for those DGs, and
        for the manipulated DGs when ``input_kind="q"`` (the input is in p.u. of the rating).
    sampling_time_s : float
        Sampling time T (s) > 0; the paper uses 2 s.
    M : int
        Impulse-response length (>= 1); the paper uses 90.
    n_settle : int
        Samples recorded at the operating point before anything is moved (>= 1). The baseline is
        their mean (together with the sample at which the first change is applied).
    n_extra : int
        Step experiments record ``M + n_extra`` samples after the step (>= 1), so that one can
        check the response has settled within ``M`` samples.
    settled_samples : int
        A step experiment stops simulating once, after its last change, this many consecutive
        samples (>= 1) are bitwise equal to the sample before them in every recorded voltage and
        every DG's P and Q; the rest of its record is that sample repeated. A deterministic,
        time-invariant plant (mvmpc's :class:`~mvmpc.plant.Plant` without scheduled events) is
        then at a fixed point of its integrator, so the filled samples are exactly what
        simulating them would give (the identified model is bitwise the same, tested), and the
        benchmark's responses get there after about 45 of the ``M + n_extra`` samples. 0 always
        simulates the whole record (a plant that changes by itself, e.g. with queued events).
    input_kind : {"pf", "q"}
        ``"pf"`` (default, the paper's): the inputs are power-factor references, ``u = pf -
        pf_initial``, applied with ``Setpoints(pf_ref=...)``. ``"q"``: the inputs are reactive-power
        references in p.u. of the DG rating, ``u = Q / S_rated`` (+ injected) from an initial Q of
        0, applied with ``Setpoints(q_ref_mvar={dg: u * rating})``; the plant must run the
        manipulated DGs at Q = 0 at the operating point (checked, see ``q_check_tol_pu``). The
        ``pf_*`` settings are then unused (but still validated).
    pf_initial : float
        Power-factor reference of the manipulated DGs at the operating point, in (pf_min, 1].
    pf_min : float
        Lowest admissible pf reference (the paper's 0.6).
    pf_step : float
        Size of the pf step (> 0; applied downwards), at most ``pf_initial - pf_min``.
    p_step_frac, q_step_frac : float
        Signed P and Q step of the disturbance DGs as a fraction of the DG rating,
        0 < |frac| <= 0.5.
    q_input_step_pu : float
        ``input_kind="q"``: signed step of the manipulated DGs' Q reference (p.u. of rating,
        negative = absorbing), 0 < |step| <= 0.5.
    subtract_free_response : bool
        Also run an experiment with nothing moved and subtract it sample by sample from every
        step record; removes any drift of an imperfect initial steady state.
    step_solver : {"difference", "joint"}
        ``"difference"``: ``g_i = (s_i - s_{i-1}) / step`` from each input step response (the
        paper's method) and ``gamma`` by deconvolution of the disturbance experiments.
        ``"joint"``: ``g`` and ``gamma`` together by least squares over all step records, using
        the measured ``d`` also in the input experiments (for plants where moving a pf also moves
        a measured disturbance).
    prbs_n_samples : int
        Length of the random-binary experiment (> M + n_settle).
    prbs_hold : int
        The random-binary levels are held for this many samples (>= 1).
    prbs_pf_amplitude : float
        pf levels are ``pf_initial`` and ``pf_initial - prbs_pf_amplitude``.
    prbs_p_frac, prbs_q_frac : float
        Signed P / Q levels as a fraction of the rating (other level: the initial value).
    prbs_q_input_pu : float
        ``input_kind="q"``: the manipulated DGs' Q reference toggles between 0 and this signed
        level (p.u. of rating), 0 < |level| <= 0.5.
    noise_std_vm_pu, noise_std_p_mw, noise_std_q_mvar : float
        Standard deviation of additive Gaussian measurement noise (p.u., MW, Mvar) put on the
        recorded voltages and powers of the random-binary experiments (and of the step
        experiments if ``noise_in_steps``). Only the records get noise; the references are
        computed from the noise-free first measurement.
    noise_in_steps : bool
        Add the noise to the step experiments too.
    seed, validation_seed : int
        Seeds of the identification and the held-out random-binary experiments (signals and
        noise). They must differ.
    fir_ridge, fir_kernel, fir_decay
        Settings of :class:`~mvmpc.identification.fir.FIRRegressor`.
    pf_check_tol : float or None
        ``input_kind="pf"``: at the start of each experiment the measured pf of every manipulated
        DG with P > 0 must be within this of ``pf_initial``; None disables the check.
    q_check_tol_pu : float or None
        ``input_kind="q"``: at the start of each experiment the measured Q of every manipulated DG
        must be within this (p.u. of its rating) of 0; None disables the check.
    set_p_ref : callable or None
        Hook ``set_p_ref(plant, dg, p_mw)`` setting a DG's active-power reference (MW). If None,
        ``Setpoints(p_ref_mw={dg: p_mw})`` is sent with the other references (the normal way);
        a hook is for plants that take the P reference some other way. It is called right after
        ``plant.apply`` at the same sample.

    Raises
    ------
    ValueError
        On any out-of-range setting.
    """

    output_buses: tuple[str, ...]
    manipulated_dgs: tuple[str, ...]
    disturbance_dgs: tuple[str, ...] = ()
    dg_rating_mva: Mapping[str, float] = field(default_factory=dict)
    sampling_time_s: float = 2.0
    M: int = 90
    n_settle: int = 5
    n_extra: int = 10
    settled_samples: int = 5
    input_kind: Literal["pf", "q"] = "pf"
    pf_initial: float = 1.0
    pf_min: float = 0.6
    pf_step: float = 0.05
    p_step_frac: float = -0.1
    q_step_frac: float = -0.1
    q_input_step_pu: float = -0.1
    subtract_free_response: bool = True
    step_solver: Literal["difference", "joint"] = "difference"
    prbs_n_samples: int = 2000
    prbs_hold: int = 5
    prbs_pf_amplitude: float = 0.05
    prbs_p_frac: float = -0.1
    prbs_q_frac: float = -0.1
    prbs_q_input_pu: float = -0.1
    noise_std_vm_pu: float = 1e-4
    noise_std_p_mw: float = 0.0
    noise_std_q_mvar: float = 0.0
    noise_in_steps: bool = False
    seed: int = 0
    validation_seed: int = 1
    fir_ridge: float | Literal["gcv"] = "gcv"
    fir_kernel: Literal["tc", "ridge"] = "tc"
    fir_decay: float = 0.9
    pf_check_tol: float | None = 0.01
    q_check_tol_pu: float | None = 0.01
    set_p_ref: SetPRef | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        outs = _names(self.output_buses, "output_buses")
        manip = _names(self.manipulated_dgs, "manipulated_dgs")
        dist = _names(self.disturbance_dgs, "disturbance_dgs", allow_empty=True)
        both = set(manip) & set(dist)
        if both:
            raise ValueError(f"DGs cannot be both manipulated and disturbances: {sorted(both)}")
        if not isinstance(self.dg_rating_mva, Mapping):
            raise ValueError("dg_rating_mva must be a mapping DG name -> rating (MVA)")
        ratings = {
            str(k): _finite(v, f"dg_rating_mva[{k!r}]") for k, v in self.dg_rating_mva.items()
        }
        if self.input_kind not in ("pf", "q"):
            raise ValueError(f"input_kind must be 'pf' or 'q', got {self.input_kind!r}")
        missing = [dg for dg in dist if dg not in ratings]
        if missing:
            raise ValueError(f"dg_rating_mva lacks the disturbance DG(s) {missing}")
        rated = dist + manip if self.input_kind == "q" else dist
        missing = [dg for dg in manip if dg not in ratings] if self.input_kind == "q" else []
        if missing:
            raise ValueError(
                f"dg_rating_mva lacks the manipulated DG(s) {missing}, needed with input_kind='q' "
                "(the input is Q in p.u. of the rating)"
            )
        bad = [dg for dg in rated if ratings[dg] <= 0.0]
        if bad:
            raise ValueError(f"dg_rating_mva must be > 0 for {bad}")
        t = _finite(self.sampling_time_s, "sampling_time_s")
        if t <= 0.0:
            raise ValueError(f"sampling_time_s must be > 0, got {t}")
        m = _pos_int(self.M, "M", 1)
        _pos_int(self.n_settle, "n_settle", 1)
        _pos_int(self.n_extra, "n_extra", 1)
        _pos_int(self.settled_samples, "settled_samples", 0)
        pf0 = _finite(self.pf_initial, "pf_initial")
        pf_min = _finite(self.pf_min, "pf_min")
        if not 0.0 < pf_min < pf0 <= 1.0:
            raise ValueError(f"need 0 < pf_min < pf_initial <= 1, got {pf_min}, {pf0}")
        for name in ("pf_step", "prbs_pf_amplitude"):
            step = _finite(getattr(self, name), name)
            if not 0.0 < step <= pf0 - pf_min + 1e-12:
                raise ValueError(
                    f"{name} must be in (0, pf_initial - pf_min] = (0, {pf0 - pf_min:g}] so the pf "
                    f"stays in [{pf_min}, {pf0}] (steps go down), got {step}"
                )
        for name in (
            "p_step_frac", "q_step_frac", "prbs_p_frac", "prbs_q_frac", "q_input_step_pu",
            "prbs_q_input_pu",
        ):
            frac = _finite(getattr(self, name), name)
            if not 0.0 < abs(frac) <= 0.5:
                raise ValueError(f"{name} must satisfy 0 < |{name}| <= 0.5 (of rating), got {frac}")
        if self.step_solver not in ("difference", "joint"):
            raise ValueError(
                f"step_solver must be 'difference' or 'joint', got {self.step_solver!r}"
            )
        n_prbs = _pos_int(self.prbs_n_samples, "prbs_n_samples", 2)
        if n_prbs <= m + self.n_settle:
            raise ValueError(f"prbs_n_samples must exceed M + n_settle = {m + self.n_settle}")
        _pos_int(self.prbs_hold, "prbs_hold", 1)
        for name in ("noise_std_vm_pu", "noise_std_p_mw", "noise_std_q_mvar"):
            if _finite(getattr(self, name), name) < 0.0:
                raise ValueError(f"{name} must be >= 0")
        _pos_int(self.seed, "seed", 0)
        _pos_int(self.validation_seed, "validation_seed", 0)
        if self.seed == self.validation_seed:
            raise ValueError("seed and validation_seed must differ (held-out data must be new)")
        if self.pf_check_tol is not None and not _finite(self.pf_check_tol, "pf_check_tol") > 0:
            raise ValueError("pf_check_tol must be > 0 or None")
        if self.q_check_tol_pu is not None and not (
            _finite(self.q_check_tol_pu, "q_check_tol_pu") > 0
        ):
            raise ValueError("q_check_tol_pu must be > 0 or None")
        if self.set_p_ref is not None and not callable(self.set_p_ref):
            raise ValueError("set_p_ref must be callable(plant, dg, p_mw) or None")
        # The regressor validates its own settings; fail here rather than after an experiment.
        FIRRegressor(
            M=m, ridge=self.fir_ridge, kernel=self.fir_kernel, decay=self.fir_decay
        )._check_params()
        set_(self, "output_buses", outs)
        set_(self, "manipulated_dgs", manip)
        set_(self, "disturbance_dgs", dist)
        set_(self, "dg_rating_mva", MappingProxyType(ratings))
        set_(self, "sampling_time_s", t)

    @classmethod
    def from_control_setup(
        cls, setup: Any, dg_rating_mva: Mapping[str, float], **overrides: Any
    ) -> IdentificationConfig:
        """Config from a :class:`mvmpc.network.ControlSetup` (nodes, DGs, T, M, pf_min).

        Parameters
        ----------
        setup : mvmpc.network.ControlSetup
        dg_rating_mva : mapping of str to float
            Ratings (MVA) of at least the measured-disturbance DGs.
        **overrides
            Any other field of this class.
        """
        kw: dict[str, Any] = {
            "output_buses": tuple(setup.controlled_nodes),
            "manipulated_dgs": tuple(setup.manipulated_dgs),
            "disturbance_dgs": tuple(setup.measured_disturbance_dgs),
            "dg_rating_mva": dict(dg_rating_mva),
            "sampling_time_s": float(setup.sampling_time_s),
            "M": int(setup.impulse_response_length),
            "pf_min": float(setup.pf_min),
        }
        kw.update(overrides)
        return cls(**kw)

    # ---------------------------------------------------------------- channels
    @property
    def input_names(self) -> tuple[str, ...]:
        """Input channel names, ``"pf_ref:<DG>"`` (``input_kind="pf"``) or ``"q_ref:<DG>"``."""
        prefix = "q_ref" if self.input_kind == "q" else "pf_ref"
        return tuple(f"{prefix}:{dg}" for dg in self.manipulated_dgs)

    @property
    def input_step(self) -> float:
        """Signed input step of the step experiments: ``-pf_step`` (pf units) or
        ``q_input_step_pu`` (p.u. of rating)."""
        return float(self.q_input_step_pu if self.input_kind == "q" else -self.pf_step)

    @property
    def prbs_input_level(self) -> float:
        """Signed non-zero input level of the random-binary experiment: ``-prbs_pf_amplitude``
        (pf units) or ``prbs_q_input_pu`` (p.u. of rating)."""
        return float(
            self.prbs_q_input_pu if self.input_kind == "q" else -self.prbs_pf_amplitude
        )

    @property
    def disturbance_names(self) -> tuple[str, ...]:
        """Disturbance channel names, ``"p_mw:<DG>"``, ``"q_mvar:<DG>"`` per DG, in that order."""
        return tuple(n for dg in self.disturbance_dgs for n in (f"p_mw:{dg}", f"q_mvar:{dg}"))

    @property
    def step_index(self) -> int:
        """Sample ``k0`` at which the first change is applied (= ``n_settle``)."""
        return int(self.n_settle)

    @property
    def step_record_length(self) -> int:
        """Samples in each step record, ``n_settle + M + n_extra + 1``."""
        return int(self.n_settle + self.M + self.n_extra + 1)


# --------------------------------------------------------------------- records
