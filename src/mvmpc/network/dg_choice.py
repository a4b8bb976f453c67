"""Which DGs of a user's net the controllers move, and which ones their models measure.

A real MV net carries tens to hundreds of small generators (90 LV aggregates of 6–160 kW on
SimBench rural, 153 sgens on mv_oberrhein). Moving every one of them, or identifying a plant
experiment per unit, is neither what a DSO would do nor affordable; what matters is which units
can move the voltages that are controlled. The rule (``docs/networks.md``, "The automatic
choices"), from the net's own power-flow sensitivities at its operating point
(:class:`~mvmpc.network.sensitivity.NetworkLinearisation`, no plant experiment):

* **Effect.** A DG of rating ``S`` (MVA) can move the voltage of bus ``b`` by about
  ``E_Q[b] = |dV_b/dQ| S`` with its reactive power (the reactive range of a unit of that rating:
  its capability circle at low output, about ``1.33 P`` at the pf bound 0.6) and by
  ``E_P[b] = |dV_b/dP| S`` with its active power (from nothing to its rating).
* **Candidate buses**: every DG's terminal and every feeder end (the buses the automatic
  ``controlled_buses`` can contain), MV and not a slack.
* **Votes.** Every candidate bus votes for the DGs whose effect on it is at least
  :data:`VOTE_SHARE` of the largest one there, if that effect is at least
  :data:`MIN_EFFECT_PU` (1 mV on 1 p.u.: less is below a voltage measurement's resolution and
  would give the QP near-zero, ill-conditioned columns). A DG's **score** is its largest effect
  on a bus that voted for it.
* **Cap.** At most :data:`MAX_CHOSEN` DGs, taken round-robin over the net's parts (every
  substation's feeders: the connected parts once the slack buses are removed, each in the
  order of its best score), so that every substation gets its units; inside a part by score.
* **Manipulated** (``manipulated_dgs: auto``): by ``E_Q``. If no DG reaches the threshold the one
  with the largest effect is taken (a net needs one).
* **Measured disturbances** (``measured_disturbance_dgs: auto``): the other DGs, all of them when
  there are at most :data:`MAX_CHOSEN`, else the ones voted by ``E_P`` (same cap). They are the
  identified models' disturbance channels. Every DG's P and Q is measured anyway: mvmpc's MPC
  and OFO read all of them when they linearise the net; the DGs neither manipulated nor chosen
  here stay at unity power factor (or follow a local law, ``other_dgs``).

The reason for each DG's role is recorded (``compare.json``: ``network.auto.dg_choice``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandapower as pp

from mvmpc.network.sensitivity import NetworkLinearisation
from mvmpc.network.topology import feeder_ends, mv_buses, network_parts

__all__ = ["MAX_CHOSEN", "MIN_EFFECT_PU", "VOTE_SHARE", "DGChoice", "DGRoles", "auto_dg_roles",
           "choose_dgs", "dg_effects"]

MAX_CHOSEN = 8
"""At most this many DGs are manipulated, and at most this many are a model's measured
disturbances (the QP's inputs and the plant experiments of an identified model stay few)."""

MIN_EFFECT_PU = 1e-3
"""An effect below 1 mV on 1 p.u. (p.u.) gives a DG no vote."""

VOTE_SHARE = 0.5
"""A bus votes for every DG with at least this share of the largest effect on it."""


@dataclass(frozen=True)
class DGEffects:
    """Effects of every DG on the candidate buses (p.u. of voltage for the DG's full range).

    Attributes
    ----------
    buses : tuple of str
        Candidate buses (rows).
    dgs : tuple of str
        The DGs (columns), the net's order.
    e_q, e_p : ndarray, shape (n_buses, n_dgs)
        ``|dV/dQ| S`` and ``|dV/dP| S`` (p.u.).
    part : dict of str to int
        Each DG's part of the net (substation feeders), numbered by first appearance.
    """

    buses: tuple[str, ...]
    dgs: tuple[str, ...]
    e_q: np.ndarray
    e_p: np.ndarray
    part: Mapping[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class DGChoice:
    """The chosen DGs and why.

    Attributes
    ----------
    chosen : list of str
        In the net's order.
    reasons : dict of str to str
        One sentence per DG considered (chosen or not).
    """

    chosen: list[str]
    reasons: dict[str, str]


def dg_effects(net: Any, dgs: Sequence[str], rating: Mapping[str, float],
               buses: Sequence[str], parts: Mapping[str, int]) -> DGEffects:
    """The effect matrices of the rule (module docstring) at the net's operating point.

    Parameters
    ----------
    net : pandapowerNet
        The prepared net (ratings filled, operating point applied).
    dgs : sequence of str
        The in-service DGs.
    rating : mapping of str to float
        Their ratings (MVA).
    buses : sequence of str
        The candidate buses.
    parts : mapping of bus name to int
        The part of the net each bus belongs to.
    """
    lin = NetworkLinearisation(net)
    sens = lin.at(with_tap=False)
    rows = sens.rows(list(buses))
    cols = sens.columns(list(dgs))
    s = np.array([float(rating[d]) for d in dgs])
    e_q = np.abs(sens.dv_dq[np.ix_(rows, cols)]) * s[None, :]
    e_p = np.abs(sens.dv_dp[np.ix_(rows, cols)]) * s[None, :]
    where = dict(zip(sens.dg_names, sens.dg_buses, strict=True))
    return DGEffects(tuple(buses), tuple(dgs), e_q, e_p,
                     {d: int(parts.get(where[d], -1)) for d in dgs})


def choose_dgs(effects: DGEffects, effect: np.ndarray, among: Sequence[str], *,
               what: str, at_least_one: bool = False, cap: int = MAX_CHOSEN) -> DGChoice:
    """The DGs of ``among`` the rule picks by ``effect`` (rows: candidate buses, columns:
    ``effects.dgs``), with a reason for every DG of ``among``.

    ``what`` names the effect in the reasons ("reactive range", "active power").

    Parameters
    ----------
    effects : DGEffects
        Effects of every DG on the candidate buses (:func:`dg_effects`).
    effect : ndarray, shape (n_buses, n_dgs)
        The effect that votes (``effects.e_q`` or ``effects.e_p``, p.u.).
    among : sequence of str
        The DGs that may be chosen.
    what : str
        Names the effect in the reasons ("reactive range", "active power").
    at_least_one : bool, default False
        Choose one DG of ``among`` even if none is voted.
    cap : int, default :data:`MAX_CHOSEN`
        At most this many DGs are chosen.
    """
    col = {d: j for j, d in enumerate(effects.dgs)}
    idx = [col[d] for d in among]
    e = effect[:, idx] if idx else np.zeros((len(effects.buses), 0))
    votes: dict[str, list[tuple[float, str]]] = {d: [] for d in among}
    for b, bus in enumerate(effects.buses):
        if not e.shape[1]:
            break
        best = float(e[b].max())
        if best < MIN_EFFECT_PU:
            continue
        for k in np.flatnonzero(e[b] >= VOTE_SHARE * best):
            if e[b, k] >= MIN_EFFECT_PU:
                votes[among[k]].append((float(e[b, k]), bus))
    score = {d: max(v)[0] for d, v in votes.items() if v}
    top_bus = {d: max(v)[1] for d, v in votes.items() if v}
    # round-robin over the parts of the net (each substation's feeders), best part first
    parts: dict[int, list[str]] = {}
    for d in sorted(score, key=lambda x: -score[x]):
        parts.setdefault(effects.part.get(d, -1), []).append(d)
    order = sorted(parts, key=lambda p: -score[parts[p][0]])
    picked: list[str] = []
    k = 0
    while len(picked) < cap and any(k < len(parts[p]) for p in order):
        for p in order:
            if k < len(parts[p]) and len(picked) < cap:
                picked.append(parts[p][k])
        k += 1
    if not picked and at_least_one and among and e.size:
        j = int(np.argmax(e.max(axis=0)))
        picked = [among[j]]
        top_bus[among[j]] = effects.buses[int(np.argmax(e[:, j]))]
        score[among[j]] = float(e[:, j].max())
    reasons = {}
    for j, d in enumerate(among):
        best = float(e[:, j].max()) if e.shape[0] else 0.0
        if d in picked:
            n = len(votes[d])
            reasons[d] = (f"its {what} moves {top_bus[d]} by {1e3 * score[d]:.1f} mV"
                          + (f" (among the largest at {n} candidate bus{'es' if n != 1 else ''})"
                             if n else " (the largest of all, below the 1-mV threshold)"))
        elif d in score:
            reasons[d] = (f"its {what} moves {top_bus[d]} by {1e3 * score[d]:.1f} mV, but the "
                          f"cap of {cap} was reached (taken by effect, round-robin over the "
                          "substations)")
        else:
            reasons[d] = (f"its {what} moves no candidate bus by both "
                          f"{1e3 * MIN_EFFECT_PU:g} mV and {VOTE_SHARE:.0%} of the largest "
                          f"effect there (at most {1e3 * best:.2f} mV)")
    return DGChoice([d for d in among if d in picked], reasons)


@dataclass(frozen=True)
class DGRoles:
    """The automatic DG choices of :func:`auto_dg_roles` (``docs/networks.md``).

    Attributes
    ----------
    manipulated, measured : list of str
        In the net's order (``measured`` None when not chosen automatically).
    manipulated_reason, measured_reason : str
        The rule and its result, for ``compare.json`` (``network.auto``).
    reasons : dict of str to str
        The role of every in-service DG and why (``network.auto.dg_choice``).
    """

    manipulated: list[str]
    measured: list[str] | None
    manipulated_reason: str
    measured_reason: str
    reasons: dict[str, str]


def _candidate_buses(net: pp.pandapowerNet, dgs: Sequence[str]) -> list[str]:
    """The buses the choice looks at: DG terminals and feeder ends, MV, not a slack."""
    slack = {int(b) for b in net.ext_grid.bus}
    mv = mv_buses(net)
    sg = net.sgen.set_index(net.sgen.name.astype(str))
    want = {int(sg.bus.at[d]) for d in dgs} | set(feeder_ends(net))
    return [str(net.bus.at[b, "name"]) for b in net.bus.index
            if int(b) in want and int(b) in mv and int(b) not in slack]


def auto_dg_roles(net: pp.pandapowerNet, dgs: Sequence[str], rating: Mapping[str, float], *,
                  manipulated: Sequence[str] | None = None,
                  measured_auto: bool = True) -> DGRoles:
    """The rule behind ``manipulated_dgs: auto`` and ``measured_disturbance_dgs: auto``.

    By the voltage sensitivities at the net's operating point and the DGs' ratings
    (:mod:`mvmpc.network.dg_choice`): per candidate bus the DGs whose reactive range moves its
    voltage most, at most :data:`~mvmpc.network.dg_choice.MAX_CHOSEN` of them, round-robin over
    the substations; the other DGs are measured disturbances, all of them up to that many, else
    those whose active power moves the candidate buses most.

    Parameters
    ----------
    net : pandapowerNet
        The prepared net at its operating point (ratings filled, ``operating_point`` applied).
    dgs : sequence of str
        The in-service DGs, in table order.
    rating : mapping of str to float
        Their ratings (MVA).
    manipulated : sequence of str, optional
        Given manipulated DGs (then only the measured ones are chosen).
    measured_auto : bool
        Choose the measured disturbances too.
    """
    eff = dg_effects(net, dgs, rating, _candidate_buses(net, dgs), network_parts(net))
    reasons: dict[str, str] = {}
    if manipulated is None:
        ch = choose_dgs(eff, eff.e_q, list(dgs), what="reactive range", at_least_one=True)
        manip = ch.chosen
        for d in manip:
            reasons[d] = f"manipulated: {ch.reasons[d]}"
        m_reason = (f"auto: by voltage sensitivity and rating, per candidate bus the DGs whose "
                    f"reactive range (|dV/dQ| x rating) moves it most (>= {VOTE_SHARE:.0%} of "
                    f"the largest there and >= {1e3 * MIN_EFFECT_PU:g} mV), at most "
                    f"{MAX_CHOSEN}, round-robin over the substations: {', '.join(manip)}")
        rest_q = {d: ch.reasons[d] for d in dgs if d not in manip}
    else:
        manip, m_reason, rest_q = list(manipulated), "given", {}
    others = [d for d in dgs if d not in manip]
    meas: list[str] | None = None
    meas_reason = ""
    if measured_auto:
        if len(others) <= MAX_CHOSEN:
            meas = others
            meas_reason = ("auto: every other in-service DG (at most "
                           f"{MAX_CHOSEN})" + (f": {', '.join(meas)}" if meas else ": none"))
            for d in meas:
                reasons[d] = (f"measured disturbance: one of the {len(others)} other DGs (at "
                              f"most {MAX_CHOSEN}: all measured)"
                              + (f"; as an input, {rest_q[d]}" if d in rest_q else ""))
        else:
            ch = choose_dgs(eff, eff.e_p, others, what="active power")
            meas = ch.chosen
            meas_reason = (f"auto: of the {len(others)} other DGs, those whose active power "
                           f"(|dV/dP| x rating) moves a candidate bus most (same rule, at most "
                           f"{MAX_CHOSEN}): {', '.join(meas) or 'none'}; the rest are neither "
                           "manipulated nor in an identified model (measured by the MPC that "
                           "linearises the net, at unity pf or their local law)")
            for d in others:
                reasons[d] = ((f"measured disturbance: {ch.reasons[d]}" if d in meas else
                               f"not chosen: {ch.reasons[d]}")
                              + (f"; as an input, {rest_q[d]}" if d in rest_q else ""))
    for d in others:
        reasons.setdefault(d, f"not manipulated: {rest_q[d]}" if d in rest_q else
                           "not manipulated")
    return DGRoles(manip, meas, m_reason, meas_reason, {d: reasons[d] for d in dgs
                                                        if d in reasons})
