"""Step-response models of the controlled voltages to the DGs' reactive-power references.

:class:`ReactiveResponseModel` is what :mod:`mvmpc.control.voltage_mpc` predicts with: for every
controlled node ``i`` and manipulated DG ``j``, the voltage change (p.u.) ``t`` seconds after a
unit step of the DG's reactive-power reference (1 p.u. of its rating, injected), sampled at the
control instants ``t = kT`` and half-way between them (``t = (k - 1/2) T``, for the intersample
constraints). It is the truncated impulse-response form of the paper's MPC with the coefficients
summed (``s_k = g_1 + ... + g_k``).

Two ways to obtain it:

* :meth:`ReactiveResponseModel.from_sensitivities`, **no plant experiment**: the network's
  ``d|V|/dQ`` at the measured operating point (:mod:`mvmpc.network.sensitivity`, from the
  power-flow Jacobian) times the DGs' reactive-power responses (:class:`DGDynamics`): each DG's
  regulator a first-order closed loop with time constant ``tau_s`` (the plant's AVRs are tuned
  to exactly that shape: :mod:`mvmpc.plant.simulator`, ``machines.toml`` ``tau_cl_s``), coupled
  through the network by each machine's voltage-dependent reactive power. The network is
  algebraic on this time scale, so this is exact up to the linearisation and the machines'
  residual dynamics.
* :meth:`ReactiveResponseModel.from_impulse_response`: an impulse-response model identified on the
  plant with reactive-power inputs (``q_ref:<DG>`` in p.u. of the rating,
  ``mvmpc identify --input q``); its half-sample values are interpolated linearly between the
  samples (an identified model has no intersample information).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm

from mvmpc.network.sensitivity import VoltageSensitivities

__all__ = ["DGDynamics", "ReactiveResponseModel"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DGDynamics:
    """How every DG's reactive power answers its reference and the voltage at its terminal.

    Each DG's regulator holds a first-order closed loop from reference to reactive power, time
    constant ``tau_s``; on that time scale a synchronous machine's internal voltage is nearly
    constant, so a change ``ΔV`` of its terminal voltage moves its reactive power by about
    ``-dq_dv ΔV`` until the regulator has corrected it (``dq_dv = S_rated V / X'd``: the machine's
    transient reactance on its own rating; 0 for a current-controlled converter). The network
    couples the DGs: ``diag(tau) (I + C) dQ/dt + Q = Q_ref`` with ``C = diag(dq_dv) dV/dQ``
    between DG terminals (its diagonal is zero: a DG's own bus is inside its regulator's tuning,
    :mod:`mvmpc.plant.simulator`). Without the coupling a large DG's absorption, which lowers
    every voltage, would be predicted to leave the small DGs' reactive power untouched. On the
    benchmark (five DGs stepping together) the coupled model is within 4 % of the plant's voltage
    change after 1 s, the uncoupled one 21 % off; from 2 to 8 s the field's own response, which
    the transient reactance does not describe, leaves up to 9 % (the uncoupled model 3-12 %)
    (tests/control/test_response_model.py).

    Attributes
    ----------
    dg_names : tuple of str
        Every DG of the network, in the network's order.
    s_rated_mva : ndarray
        Ratings (MVA, > 0).
    tau_s : ndarray
        Closed-loop time constant of each DG's reactive-power regulator (s, > 0).
    dq_dv_mvar_per_pu : ndarray
        Reactive power lost per p.u. rise of the terminal voltage before the regulator acts
        (Mvar per p.u., >= 0).
    """

    dg_names: tuple[str, ...]
    s_rated_mva: FloatArray
    tau_s: FloatArray
    dq_dv_mvar_per_pu: FloatArray

    def __post_init__(self) -> None:
        n = len(self.dg_names)
        for name, positive in (("s_rated_mva", True), ("tau_s", True),
                               ("dq_dv_mvar_per_pu", False)):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a < 0) or (
                    positive and np.any(a <= 0)):
                raise ValueError(f"DGDynamics.{name} needs {n} finite values "
                                 f"{'> 0' if positive else '>= 0'}, got {getattr(self, name)!r}")
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @classmethod
    def synchronous(cls, dg_names: Sequence[str], s_rated_mva: ArrayLike, *,
                    tau_s: float | ArrayLike = 2.0, x_transient_pu: float | ArrayLike = 0.30,
                    ) -> DGDynamics:
        """Synchronous DGs: ``dq_dv = S_rated / X'd`` (at 1 p.u. voltage).

        Parameters
        ----------
        dg_names : sequence of str
            Every DG of the network, in the network's order.
        s_rated_mva : array_like
            Ratings (MVA, > 0).
        tau_s : float or array_like, default 2.0
            Time constant (s) of each DG's reactive-power loop.
        x_transient_pu : float or array_like, default 0.30
            Transient reactance ``X'd`` (p.u. of the DG's own rating, > 0).
        """
        s = np.asarray(s_rated_mva, dtype=float)
        x = np.broadcast_to(np.asarray(x_transient_pu, dtype=float), s.shape)
        if np.any(x <= 0) or not np.all(np.isfinite(x)):
            raise ValueError(f"x_transient_pu must be finite and > 0, got {x_transient_pu!r}")
        t = np.broadcast_to(np.asarray(tau_s, dtype=float), s.shape)
        return cls(tuple(dg_names), s, t.copy(), s / x)

    def without_coupling(self) -> DGDynamics:
        """The same DGs with ``dq_dv = 0`` (independent first-order responses)."""
        return DGDynamics(self.dg_names, self.s_rated_mva, self.tau_s,
                          np.zeros(len(self.dg_names)))


#: A mode counts as settled once it has decayed to this fraction of its amplitude.
_SETTLED = 1e-12


def _responses(B: FloatArray, q_ref: FloatArray, out: FloatArray, T: float, M: int, *,
               modal: bool = True) -> FloatArray:
    """``out (I - exp(-A t)) q_ref`` on the half-sample grid ``t = k T / 2``,
    ``k = 0 .. 2 M' `` for ``B dq/dt = q_ref - q``, ``A = B^-1``: shape ``(2 M' + 1, out rows,
    q_ref columns)``, with ``M' <= M`` the samples until every mode has decayed to
    :data:`_SETTLED` of its amplitude (later samples would repeat the settled value).

    By the eigenvalues of ``A`` (a few, real, > 0 for stable, well-damped responses): ``B``'s
    eigenvectors with the reciprocal eigenvalues, so neither ``A`` nor a second decomposition is
    formed. The matrix exponential (all ``M`` samples) when they do not make a well-conditioned
    basis (1-norm condition number >= 1e8, a defective ``A``), when a mode does not decay, or
    when ``modal`` is False. Either way only ``q_ref``'s columns are propagated (n x nu per
    time, not n x n: on a net with 150 DGs the full matrix power cost seconds per
    linearisation).
    """
    n = B.shape[0]
    basis_ok = False
    if modal:
        mu, vec = np.linalg.eig(B)
        try:
            vinv = np.linalg.inv(vec)
            basis_ok = (np.linalg.norm(vec, 1) * np.linalg.norm(vinv, 1) < 1e8
                        and bool(np.all(mu != 0)) and bool(np.all(np.real(1.0 / mu) > 0)))
        except np.linalg.LinAlgError:
            basis_ok = False
    if basis_ok:
        # the slowest mode's time constant: Re(mu) / |mu|^2 is 1 / Re(1 / mu)
        slowest = float(np.max(1.0 / np.real(1.0 / mu)))
        m_used = int(min(M, max(1, math.ceil(-math.log(_SETTLED) * slowest / T))))
        t = 0.5 * T * np.arange(2 * m_used + 1)
        # out q(t) = out q_ref - Re(sum_b exp(-t / mu_b) (out vec_b) proj_b): one product of
        # the decays with each mode's (rows x columns) share
        proj = vinv @ q_ref
        share = (out @ vec).T[:, :, None] * proj[:, None, :]
        decay = np.exp(-np.outer(t, 1.0 / mu))
        return (out @ q_ref)[None] - np.real(
            decay @ share.reshape(n, -1)).reshape(t.size, *share.shape[1:])
    step = expm(-np.linalg.inv(B) * (0.5 * T))  # one half-sample propagator, repeated
    q = np.empty((2 * M + 1, n, q_ref.shape[1]))
    decayed = q_ref.copy()
    for k in range(2 * M + 1):
        q[k] = q_ref - decayed
        decayed = step @ decayed
    return out @ q


@dataclass(frozen=True)
class ReactiveResponseModel:
    """Sampled step response of controlled-node voltages to DG reactive-power references.

    Attributes
    ----------
    output_names : tuple of str
        Controlled nodes (rows).
    input_names : tuple of str
        Manipulated DGs (columns).
    sampling_time_s : float
        T (s).
    step : ndarray, shape (M + 1, ny, nu)
        ``step[k]`` = voltage change (p.u.) at ``t = kT`` after a unit step (1 p.u. of the DG's
        rating, injected) at ``t = 0``; ``step[0] = 0``, ``step[M]`` the settled value.
    half : ndarray, shape (M, ny, nu)
        ``half[k]`` = the same at ``t = (k + 1/2) T``.
    source : str
        ``"sensitivity"`` or ``"identified"``.
    """

    output_names: tuple[str, ...]
    input_names: tuple[str, ...]
    sampling_time_s: float
    step: FloatArray
    half: FloatArray
    source: str

    def __post_init__(self) -> None:
        s = np.asarray(self.step, dtype=float)
        h = np.asarray(self.half, dtype=float)
        ny, nu = len(self.output_names), len(self.input_names)
        if s.ndim != 3 or s.shape[1:] != (ny, nu) or s.shape[0] < 2:
            raise ValueError(f"step must have shape (M + 1, {ny}, {nu}), got {s.shape}")
        if h.shape != (s.shape[0] - 1, ny, nu):
            raise ValueError(f"half must have shape ({s.shape[0] - 1}, {ny}, {nu}), got {h.shape}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(h))):
            raise ValueError("step-response coefficients must be finite")
        if np.any(s[0] != 0.0):
            raise ValueError("step[0] must be zero (no direct feedthrough)")
        if not self.sampling_time_s > 0:
            raise ValueError(f"sampling_time_s must be > 0, got {self.sampling_time_s}")
        s.setflags(write=False)
        h.setflags(write=False)
        object.__setattr__(self, "step", s)
        object.__setattr__(self, "half", h)

    @property
    def M(self) -> int:
        """Number of samples after which the response is taken as settled."""
        return self.step.shape[0] - 1

    @property
    def gain(self) -> FloatArray:
        """Settled response ``step[M]`` (p.u. voltage per p.u. of rating), shape (ny, nu)."""
        return self.step[-1]

    def half_grid(self, n_half: int) -> FloatArray:
        """``out[k]`` = the step response at ``t = k T / 2``, ``k = 0 .. n_half - 1`` (settled
        beyond ``M``), shape (n_half, ny, nu): every value :meth:`at` can give, for
        vectorised look-ups.

        Parameters
        ----------
        n_half : int
            Number of half-sample times, from t = 0.
        """
        M = self.M
        out = np.empty((max(n_half, 2 * M + 1), *self.step.shape[1:]))
        out[0:2 * M + 1:2] = self.step
        out[1:2 * M:2] = self.half
        out[2 * M + 1:] = self.step[M]
        return out[:n_half]

    def at(self, t_samples: ArrayLike) -> FloatArray:
        """Step response at times ``t_samples`` (in samples, multiples of 1/2; <= 0 gives 0,
        beyond M the settled value), shape (len(t), ny, nu).

        Parameters
        ----------
        t_samples : array_like
            Times in samples (multiples of 1/2).
        """
        t = np.atleast_1d(np.asarray(t_samples, dtype=float))
        twice = np.round(2.0 * t).astype(np.int64)
        if np.any(np.abs(2.0 * t - twice) > 1e-9):
            raise ValueError("step-response times must be multiples of half a sample")
        out = np.zeros((len(t), *self.step.shape[1:]))
        M = self.M
        for r, tw in enumerate(twice):
            if tw <= 0:
                continue
            if tw >= 2 * M:
                out[r] = self.step[M]
            elif tw % 2 == 0:
                out[r] = self.step[tw // 2]
            else:
                out[r] = self.half[tw // 2]
        return out

    @classmethod
    def from_sensitivities(
        cls,
        sens: VoltageSensitivities,
        nodes: Sequence[str],
        dgs: Sequence[str],
        dynamics: DGDynamics,
        sampling_time_s: float,
        M: int,
    ) -> ReactiveResponseModel:
        """The model of a linearised network and the DGs' coupled reactive-power responses.

        Parameters
        ----------
        sens : VoltageSensitivities
            At the operating point (``dv_dq`` in p.u. per Mvar, every DG of the network, with
            ``dg_buses``).
        nodes, dgs : sequence of str
            Controlled nodes and manipulated DGs.
        dynamics : DGDynamics
            Ratings, regulator time constants and voltage coupling of every DG of ``sens``.
        sampling_time_s : float
        M : int
            Number of samples kept at most (the slowest mode is settled to
            ``exp(-M T / tau)``); fewer when every mode has decayed to 1e-12 of its amplitude
            before (the model's ``M`` is then that number: later samples would repeat the
            settled value, which the model gives beyond ``M`` anyway).
        """
        dgs = tuple(dgs)
        if tuple(dynamics.dg_names) != tuple(sens.dg_names):
            raise ValueError("dynamics must describe the DGs of the sensitivities, in order")
        if not (isinstance(M, int) and M >= 1):
            raise ValueError(f"M must be an int >= 1, got {M!r}")
        if len(sens.dg_buses) != len(sens.dg_names):
            raise ValueError("the sensitivities do not say where the DGs are (dg_buses)")
        T = float(sampling_time_s)
        cols = sens.columns(dgs)
        s_dd = sens.dv_dq[sens.rows(sens.dg_buses)]  # p.u./Mvar, DG terminals x DGs
        coupling = dynamics.dq_dv_mvar_per_pu[:, None] * s_dd
        np.fill_diagonal(coupling, 0.0)  # a DG's own bus is inside its regulator's tuning
        n = len(sens.dg_names)
        # tau (I + coupling) dq/dt = q_ref - q: dq/dt = A (q_ref - q) with A = B^-1
        B = dynamics.tau_s[:, None] * (np.eye(n) + coupling)
        out = sens.dv_dq[sens.rows(nodes)]  # p.u./Mvar, nodes x DGs
        q_ref = np.zeros((n, len(dgs)))
        q_ref[cols, np.arange(len(dgs))] = dynamics.s_rated_mva[cols]
        resp = _responses(B, q_ref, out, T, M)
        resp[0] = 0.0
        return cls(tuple(nodes), dgs, T, resp[0::2], resp[1::2], "sensitivity")

    @classmethod
    def from_impulse_response(cls, model: Any) -> ReactiveResponseModel:
        """From an identified impulse-response model with inputs ``q_ref:<DG>`` (p.u. of the
        rating): ``step[k] = g_1 + ... + g_k``, half samples interpolated linearly.

        Parameters
        ----------
        model : ImpulseResponseModel
            Identified model with inputs ``q_ref:<DG>`` (p.u. of rating) and voltage outputs (p.u.).

        Raises
        ------
        ValueError
            If the model's inputs are not reactive-power references.
        """
        names = tuple(getattr(model, "input_names", ()))
        if not names or not all(n.startswith("q_ref:") for n in names):
            raise ValueError(f"need a model with inputs q_ref:<DG> (p.u. of rating), got {names}")
        g = np.asarray(model.g, dtype=float)
        step = np.concatenate([np.zeros((1, *g.shape[1:])), np.cumsum(g, axis=0)])
        half = 0.5 * (step[:-1] + step[1:])
        return cls(tuple(model.output_names), tuple(n.partition(":")[2] for n in names),
                   float(model.sampling_time_s), step, half, "identified")
