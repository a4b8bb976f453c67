"""What a DG can give in reactive power at its measured active power, and how to ask for it.

mvmpc's own controllers (:mod:`mvmpc.control.voltage_mpc`, :mod:`mvmpc.control.ofo`) decide
**reactive power** in p.u. of each DG's rating ``S_rated`` (``q = Q / S_rated``, positive
injected), in which the network is nearly linear, and turn the decision into the reference the
DG's local regulator takes. This module holds both halves, as pure functions of arrays.

Bounds (:func:`q_bounds_pu`)
----------------------------
Every step, at the DG's **measured** ``P``:

* the capability circle, ``|q| <= sqrt(max(0, 1 - (P / S_rated)^2))`` (a DG measured above its
  rating has no reactive range);
* optionally the power-factor bounds of the set-up (absorbing convention, :mod:`mvmpc.conventions`):
  ``pf_min <= pf <= pf_max`` maps to ``-P tan(acos pf_min) <= Q <= -P tan(acos pf_max)``, so the
  paper's ``[0.6, 1]`` allows absorption up to ``1.33 P`` and no injection;
* optionally a grid-code cap ``|q| <= q_max_pu`` and an under-excitation limit
  ``q >= q_min_pu`` (a synchronous DG's; the plant applies the same one, ``machines.toml``).

A DG at ``P ~ 0`` (a PV plant at night): under power-factor bounds its range is ``Q = 0`` (a
power factor is undefined there, and the paper's AVRs hold ``Q = -P tan(acos pf) = 0``); with the
capability alone it keeps its whole rating for voltage support.

Commands (:func:`dg_commands`)
------------------------------
For the paper's AVRs, which track a power-factor reference, an absorbing decision at
``P > p_min_pu S_rated`` is sent as ``pf = cos(atan(|Q| / P)) = P / sqrt(P^2 + Q^2)`` at the
measured ``P``: the AVR then holds the ratio ``Q / P`` until the next step, so a sudden rise of
the DG's own active power brings proportional absorption at once (what a fixed-pf law does), not
one sample later. An injecting decision, or one at ``P <= p_min_pu S_rated`` (where ``|Q| / P``
would divide by a vanishing P), is sent as a reactive-power reference (the plant's AVRs track
either; :class:`mvmpc.signals.Setpoints`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

__all__ = ["P_MIN_PU", "ReactiveLimits", "dg_commands", "q_bounds_pu"]

FloatArray = NDArray[np.float64]

#: Below this active power (p.u. of the rating) a DG gets a Q reference, not a power factor.
P_MIN_PU = 0.01


def _tan_of_pf(pf: float) -> float:
    return math.sqrt(1.0 - pf * pf) / pf


@dataclass(frozen=True)
class ReactiveLimits:
    """Which limits bound each DG's reactive power besides its capability circle.

    Attributes
    ----------
    pf_min, pf_max : float or None
        Absorbing power-factor bounds in ``(0, 1]`` (the set-up's, e.g. the paper's 0.6 / 1);
        None: no power-factor bound on that side (``pf_max = None`` allows injection).
    q_max_pu : float or None
        A further cap on ``|Q| / S_rated`` (> 0), e.g. a grid code's range.
    q_min_pu : float or None
        The most absorbing reactive power (p.u. of the rating, in [-1, 0)): a synchronous
        machine's under-excitation limit (the plant's ``machines.toml`` ``avr.q_min_pu``).
    """

    pf_min: float | None = None
    pf_max: float | None = None
    q_max_pu: float | None = None
    q_min_pu: float | None = None

    def __post_init__(self) -> None:
        for name in ("pf_min", "pf_max"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and 0.0 < v <= 1.0):
                raise ValueError(f"ReactiveLimits.{name} must be in (0, 1] or None, got {v!r}")
        if self.pf_min is not None and self.pf_max is not None and self.pf_min > self.pf_max:
            raise ValueError(f"ReactiveLimits.pf_min {self.pf_min} exceeds pf_max {self.pf_max}")
        if self.q_max_pu is not None and not (math.isfinite(self.q_max_pu)
                                              and self.q_max_pu > 0):
            raise ValueError(f"ReactiveLimits.q_max_pu must be > 0 or None, got {self.q_max_pu!r}")
        if self.q_min_pu is not None and not (math.isfinite(self.q_min_pu)
                                              and -1.0 <= self.q_min_pu < 0):
            raise ValueError(f"ReactiveLimits.q_min_pu must be in [-1, 0) or None, "
                             f"got {self.q_min_pu!r}")
        nan = math.nan  # the compiled bounds' arguments, NaN for an absent limit
        object.__setattr__(self, "_kernel_args", (
            nan if self.q_max_pu is None else float(self.q_max_pu),
            nan if self.q_min_pu is None else float(self.q_min_pu),
            nan if self.pf_min is None else _tan_of_pf(self.pf_min),
            nan if self.pf_max is None else _tan_of_pf(self.pf_max)))

    @property
    def kernel_args(self) -> tuple[float, float, float, float]:
        """``(q_max_pu, q_min_pu, tan(acos pf_min), tan(acos pf_max))``, NaN for an absent
        limit: the compiled bounds' arguments (not a field: derived, computed once)."""
        return self._kernel_args


_NO_LIMITS = ReactiveLimits()


def q_bounds_pu(p_mw: ArrayLike, s_rated_mva: ArrayLike,
                limits: ReactiveLimits | None = None) -> tuple[FloatArray, FloatArray]:
    """Reactive-power bounds ``(lo, hi)`` in p.u. of each rating at the measured ``p_mw``.

    Parameters
    ----------
    p_mw : array_like, shape (n,)
        Measured active power of the DGs (MW, generating positive; a negative value is treated
        as its magnitude).
    s_rated_mva : array_like, shape (n,)
        Ratings (MVA, > 0).
    limits : ReactiveLimits, optional
        Default: the capability circle only.

    Returns
    -------
    lo, hi : ndarray, shape (n,)
        ``lo <= 0 <= hi`` except where power-factor bounds exclude ``Q = 0`` (``pf_max < 1``:
        then ``hi < 0``).

    Raises
    ------
    ValueError
        If ``p_mw`` is not finite or a rating is not > 0.
    """
    p = np.asarray(p_mw, dtype=float)
    s = np.asarray(s_rated_mva, dtype=float)
    lims = limits or _NO_LIMITS
    lo, hi = np.empty(p.shape), np.empty(p.shape)
    flag = _q_bounds_kernel(p, s, *lims.kernel_args, lo, hi) if p.shape == s.shape else -2
    if flag == -1:
        raise ValueError(f"measured active powers must be finite, got {p_mw!r}")
    if flag == -2:
        raise ValueError(f"DG ratings must be finite and > 0, got {s_rated_mva!r}")
    return lo, hi


@njit(cache=True, nogil=True)
def _q_bounds_kernel(p, s, q_max, q_min, tan_min, tan_max, lo, hi):  # pragma: no cover
    """:func:`q_bounds_pu` into ``lo, hi``; 0, or -1 for a non-finite P, -2 for a bad rating
    (NaN limits are absent)."""
    for j in range(p.shape[0]):
        if not np.isfinite(p[j]):
            return -1
        if not (np.isfinite(s[j]) and s[j] > 0.0):
            return -2
    for j in range(p.shape[0]):
        ratio = abs(p[j]) / s[j]
        cap = math.sqrt(max(1.0 - ratio * ratio, 0.0))
        if q_max == q_max:
            cap = min(cap, q_max)
        a, b = -cap, cap
        if q_min == q_min:
            a = max(a, q_min)
        if tan_min == tan_min:
            a = max(a, -ratio * tan_min)
        if tan_max == tan_max:
            b = min(b, -ratio * tan_max)
        lo[j] = min(a, b)  # a pf bound beyond the circle pins the DG at the circle's edge
        hi[j] = b
    return 0


def dg_commands(names: tuple[str, ...] | list[str], q_pu: ArrayLike, p_mw: ArrayLike,
                s_rated_mva: ArrayLike, *, p_min_pu: float = P_MIN_PU,
                ) -> tuple[dict[str, float], dict[str, float]]:
    """The references that deliver reactive powers ``q_pu`` (p.u. of rating) at measured ``p_mw``.

    Parameters
    ----------
    names : sequence of str
        DG names, in the order of the arrays.
    q_pu : array_like
        Reactive-power decisions (p.u. of rating, + injected, < 0 absorbing).
    p_mw : array_like
        Measured active powers (MW; the magnitude is used).
    s_rated_mva : array_like
        Ratings (MVA).
    p_min_pu : float, default :data:`P_MIN_PU`
        Below ``p_min_pu S_rated`` the reference is a Q value, not a power factor.

    Returns
    -------
    pf_ref, q_ref_mvar : dict of str to float
        Absorbing decisions at ``P > p_min_pu S_rated`` as power factors
        ``P / sqrt(P^2 + Q^2)`` (in (0, 1]); the others as reactive powers (Mvar, + injected).
        Every name is in exactly one of the two.
    """
    pf_ref: dict[str, float] = {}
    q_ref: dict[str, float] = {}
    # Python floats: for the few DGs of a net, cheaper than numpy calls (the same IEEE products)
    for name, qi, pi, si in zip(names, np.asarray(q_pu, dtype=float).tolist(),
                                np.asarray(p_mw, dtype=float).tolist(),
                                np.asarray(s_rated_mva, dtype=float).tolist(), strict=True):
        qi *= si
        pi = abs(pi)
        if not (math.isfinite(qi) and math.isfinite(pi)):
            raise ValueError("reactive-power decisions and measured P must be finite")
        if qi <= 0.0 and pi > p_min_pu * si:
            pf_ref[name] = pi / math.hypot(pi, qi)
        else:
            q_ref[name] = qi
    return pf_ref, q_ref
