"""The verdict of a comparison and the Pareto front of each run.

The verdict (:func:`verdict`) is about one **candidate** strategy: the one named by the caller,
else :data:`DEFAULT_CANDIDATE` (mvmpc's own MPC) when it was run, else the best MPC variant (the
smallest violation integral summed over the runs). The candidate **wins a run** when

(a) its violation integral is no larger than any other strategy's: within :data:`TIE_TOL_PUS` of
    the smallest (equal integrals, typically both zero, are a tie);
(b) it does not oscillate: fewer than :data:`~mvmpc.studies.compare_kpis.OSC_LIMIT` reversals of
    a reactive-power command in the last 200 s;
(c) it makes no more tap operations than the voltage relay (when the relay ran; on a net without
    an OLTC the condition does not apply, and the verdict says so);
(d) among the strategies tied with it on (a) it uses at most :data:`Q_ENERGY_TOL` (10 %) more DG
    reactive energy (``dg_q_energy_mvarh``) than the least of them, or no more than the run's
    ``q_energy_tie_mvarh`` more (:data:`~mvmpc.studies.compare_kpis.Q_ENERGY_TIE_SHARE`: 1 % of
    the manipulated DGs' rating over the run, below any command's resolution): a tie is won by
    the cheaper strategy, so zero violation bought with more reactive energy than a law that
    also has zero violation is no win.

The statement holds when the candidate wins every run, every expected strategy was run (or is
skipped on the net with its reason) and no run failed. Per run the verdict says which condition
fails and by how much (:class:`RunVerdict`).

The Pareto front (:func:`pareto_front`) of a run is the set of strategies no other strategy of
that run dominates over :data:`PARETO_OBJECTIVES` (violation integral, DG reactive energy, losses,
tap operations, all minimised): ``j`` dominates ``i`` when it is no worse in every objective and
better in at least one (violation integrals within :data:`TIE_TOL_PUS` count as equal). Failed
runs and runs with a missing objective are left out of the front (``assessed`` False).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from mvmpc.studies.compare_kpis import OSC_LIMIT, OSC_WINDOW_S, Q_ENERGY_TIE_SHARE
from mvmpc.studies.strategies import LOCAL_STRATEGIES, MPC_STRATEGIES, STRATEGIES

__all__ = [
    "DEFAULT_CANDIDATE",
    "PARETO_OBJECTIVES",
    "Q_ENERGY_ABS_TOL_MVARH",
    "Q_ENERGY_TOL",
    "TIE_TOL_PUS",
    "Condition",
    "RunVerdict",
    "Verdict",
    "explain_losses",
    "group_reasons",
    "pareto_front",
    "pick_candidate",
    "verdict",
]

TIE_TOL_PUS = 1e-9
"""Violation integrals closer than this (p.u.·s) count as a tie."""
Q_ENERGY_TOL = 0.10
"""Condition (d): among the tied strategies the candidate may use at most this fraction more DG
reactive energy than the least of them."""
Q_ENERGY_ABS_TOL_MVARH = 1e-9
"""Round-off allowance (Mvarh) of condition (d), so that equal energies never fail it."""
DEFAULT_CANDIDATE = "mpc"
"""The strategy the verdict is about when none is named and it was run (mvmpc's own MPC)."""
PARETO_OBJECTIVES: tuple[str, ...] = (
    "violation_integral_pus", "dg_q_energy_mvarh", "losses_mwh", "tap_operations",
)
"""The columns of ``compare.csv`` the Pareto front is taken over (all minimised)."""

_VI = "violation_integral_pus"
_Q = "dg_q_energy_mvarh"
_CONDITIONS = {"a": "violation integral", "b": "no oscillation",
               "c": "tap operations ≤ relay", "d": "reactive energy among ties"}


def _fmt(x: Any, nd: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, int | np.integer):
        return str(int(x))
    return f"{x:.{nd}g}"


@dataclass(frozen=True)
class Condition:
    """One condition of one run.

    Attributes
    ----------
    key : str
        ``a`` ... ``d`` (module docstring).
    holds : bool or None
        None: does not apply (no OLTC) or cannot be assessed (data missing), see ``detail``.
    detail : str
        What was compared, with the numbers.
    excess : float or None
        By how much it fails, in the condition's unit (p.u.·s, reversals, tap operations,
        Mvarh); None when it holds or does not apply.
    """

    key: str
    holds: bool | None
    detail: str
    excess: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"key": self.key, "name": _CONDITIONS[self.key], "holds": self.holds,
                "detail": self.detail, "excess": self.excess}


@dataclass
class RunVerdict:
    """The candidate's conditions in one run; ``on_front``: on that run's Pareto front.

    Attributes
    ----------
    run : str
        The run's name.
    conditions : list of Condition
        The candidate's conditions in the run.
    on_front : bool or None
        Whether the candidate is on the run's Pareto front (None: unknown).
    """

    run: str
    conditions: list[Condition]
    on_front: bool | None = None

    @property
    def wins(self) -> bool:
        """No condition fails (those that do not apply or cannot be assessed do not count
        here; the missing data makes the whole statement fail instead)."""
        return all(c.holds is not False for c in self.conditions)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"run": self.run, "wins": self.wins, "on_pareto_front": self.on_front,
                "conditions": [c.as_dict() for c in self.conditions]}

    def summary(self) -> str:
        """One markdown bullet: wins or not, and each condition's outcome."""
        word = {True: "yes", False: "**no**", None: "n/a"}
        parts = ", ".join(f"({c.key}) {word[c.holds]}" for c in self.conditions)
        front = ("" if self.on_front is None else
                 "; on the Pareto front" if self.on_front else "; not on the Pareto front")
        return f"- {self.run}: {'wins' if self.wins else 'does not win'} ({parts}){front}"


@dataclass
class Verdict:
    """The machine-generated statement of ``compare.md`` and ``compare.json``.

    Attributes
    ----------
    best : str or None
        The candidate (``best_mpc`` in :meth:`as_dict`, the key older readers know).
    holds : bool
    lines : list of str
        Markdown: the candidate, Yes/No with what fails, the runs, ties, skipped strategies.
    failures : list of str
    rule : str
        How the candidate was chosen: ``named``, ``default`` or ``best MPC variant``.
    runs : list of RunVerdict
    """

    best: str | None
    holds: bool
    lines: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    rule: str = "best MPC variant"
    runs: list[RunVerdict] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (``compare.json`` ``verdict``)."""
        return {"best_mpc": self.best, "candidate": self.best, "candidate_rule": self.rule,
                "holds": self.holds, "lines": self.lines, "failures": self.failures,
                "runs": [r.as_dict() for r in self.runs],
                "rules": {"tie_tol_pus": TIE_TOL_PUS, "q_energy_tol": Q_ENERGY_TOL,
                          "q_energy_tie_share": Q_ENERGY_TIE_SHARE,
                          "osc_limit": OSC_LIMIT, "osc_window_s": OSC_WINDOW_S}}


# --------------------------------------------------------------------------------------------
# the conditions of one run
# --------------------------------------------------------------------------------------------


def _value(sub: pd.DataFrame, run: str, s: str, col: str) -> float:
    if col not in sub.columns or (run, s) not in sub.index:
        return math.nan
    v = pd.to_numeric(sub.at[(run, s), col], errors="coerce")
    return float(v) if not pd.isna(v) else math.nan


def _cond_a(run: str, c: str, rivals: Sequence[str], sub: pd.DataFrame,
            failures: list[str], ties: list[str]) -> tuple[Condition, list[str]]:
    """(a) and the strategies tied with ``c``."""
    a = _value(sub, run, c, _VI)
    if not math.isfinite(a):
        failures.append(f"{run}: violation integral of {c} missing")
        return Condition("a", None, f"violation integral of {c} missing"), []
    beaten: list[tuple[float, str]] = []
    tied: list[str] = []
    for s in rivals:
        b = _value(sub, run, s, _VI)
        if not math.isfinite(b):
            failures.append(f"{run}: violation integral of {c} or {s} missing")
        elif abs(a - b) <= TIE_TOL_PUS:
            tied.append(s)
            ties.append(f"{run} vs {s} ({_fmt(a)})")
        elif b < a:
            beaten.append((b, s))
    if beaten:
        b, s = min(beaten)
        more = [x for _, x in sorted(beaten) if x != s]
        text = (f"{c} has a larger violation integral than {s} ({_fmt(a)} vs {_fmt(b)} p.u.·s, "
                f"{_fmt(a - b, 3)} more)")
        if more:
            text += f"; also smaller: {', '.join(more)}"
        failures.append(f"{run}: {text}")
        return Condition("a", False, text, a - b), tied
    text = (f"the smallest violation integral ({_fmt(a)} p.u.·s)" if not tied else
            f"the smallest violation integral ({_fmt(a)} p.u.·s), tied with {', '.join(tied)}")
    return Condition("a", True, text), tied


def _cond_b(run: str, c: str, sub: pd.DataFrame, failures: list[str]) -> Condition:
    osc = _value(sub, run, c, "osc_reversals")
    if not math.isfinite(osc):
        return Condition("b", None, "no reactive-power command recorded (not assessed)")
    if osc >= OSC_LIMIT:
        window = _value(sub, run, c, "osc_window_s")
        window = window if math.isfinite(window) else OSC_WINDOW_S
        text = (f"{c} oscillates ({int(osc)} reversals of a reactive-power command in the last "
                f"{window:g} s; at most {OSC_LIMIT - 1} allowed)")
        failures.append(f"{run}: {text}")
        return Condition("b", False, text, osc - (OSC_LIMIT - 1))
    return Condition("b", True, f"{int(osc)} reversals (< {OSC_LIMIT})")


def _cond_c(run: str, c: str, sub: pd.DataFrame, failures: list[str], *, no_oltc: bool,
            relay_ran: bool) -> Condition:
    if no_oltc:
        return Condition("c", None, "does not apply: the net has no OLTC")
    if not relay_ran or (run, "relay") not in sub.index:
        return Condition("c", None, "not assessed: the relay was not run")
    a, b = _value(sub, run, c, "tap_operations"), _value(sub, run, "relay", "tap_operations")
    if not (math.isfinite(a) and math.isfinite(b)):
        return Condition("c", None, "not assessed: a tap count is missing")
    if a > b:
        text = (f"{c} makes more tap operations than the relay ({int(a)} vs {int(b)}): "
                f"{int(a - b)} more")
        failures.append(f"{run}: {text}")
        return Condition("c", False, text, a - b)
    return Condition("c", True, f"{int(a)} tap operations, the relay {int(b)}")


def _cond_d(run: str, c: str, tied: Sequence[str], sub: pd.DataFrame,
            failures: list[str]) -> Condition:
    if not tied:
        return Condition("d", True, "no strategy tied with it on the violation integral")
    if _Q not in sub.columns:
        return Condition("d", None, f"not assessed: the table has no {_Q}")
    q = {s: _value(sub, run, s, _Q) for s in (c, *tied)}
    if not math.isfinite(q[c]):
        failures.append(f"{run}: DG reactive energy of {c} missing")
        return Condition("d", None, f"DG reactive energy of {c} missing")
    finite = {s: v for s, v in q.items() if math.isfinite(v)}
    least = min(finite, key=lambda s: (finite[s], s != c))
    q_min = finite[least]
    floor = _value(sub, run, c, "q_energy_tie_mvarh")
    floor = floor if math.isfinite(floor) and floor > 0 else 0.0
    limit = max((1.0 + Q_ENERGY_TOL) * q_min, q_min + floor) + Q_ENERGY_ABS_TOL_MVARH
    allowed = (f"at most {Q_ENERGY_TOL * 100:g} % more" + (
        f", or {_fmt(floor)} Mvarh more ({Q_ENERGY_TIE_SHARE * 100:g} % of the manipulated DGs' "
        "rating over the run)"
        if floor else ""))
    if q[c] <= limit:
        return Condition("d", True, f"{_fmt(q[c])} Mvarh against the least of the tied ({least}, "
                                    f"{_fmt(q_min)} Mvarh; {allowed} allowed)")
    pct = f"{100.0 * (q[c] / q_min - 1.0):.0f} %" if q_min > 0 else "infinitely"
    text = (f"{c} is tied with {', '.join(tied)} on the violation integral but uses "
            f"{_fmt(q[c])} Mvarh of DG reactive energy, {pct} more than {least} "
            f"({_fmt(q_min)} Mvarh; {allowed} allowed)")
    failures.append(f"{run}: {text}")
    return Condition("d", False, text, q[c] - limit)


# --------------------------------------------------------------------------------------------
# the verdict
# --------------------------------------------------------------------------------------------


def _mpc_family(table: pd.DataFrame, families: Mapping[str, str] | None) -> list[str]:
    """The MPC variants of the table, in its order (``families``: strategy -> family, default
    the registry's)."""
    present = list(dict.fromkeys(table.strategy))
    if families is None:
        return [s for s in present if s in MPC_STRATEGIES]
    return [s for s in present if families.get(s) == "mpc"]


def pick_candidate(table: pd.DataFrame, candidate: str | None = None, *,
                   families: Mapping[str, str] | None = None) -> tuple[str | None, str]:
    """(the candidate, how it was chosen): ``candidate`` if given (None when it was not run),
    else :data:`DEFAULT_CANDIDATE` if it was run, else the MPC variant (family ``mpc`` in
    ``families``, default the registry's) with the smallest violation integral summed over the
    runs (None when no MPC variant was run).

    Parameters
    ----------
    table : pandas.DataFrame
        The KPI table, one row per run and strategy (``compare.csv``).
    candidate : str, optional
        The candidate asked for.
    families : mapping of str to str, optional
        Each strategy's family; default the registry's.
    """
    present = set(table.strategy)
    if candidate is not None:
        return (candidate if candidate in present else None), "named"
    if DEFAULT_CANDIDATE in present:
        return DEFAULT_CANDIDATE, "default"
    mpcs = _mpc_family(table, families)
    if not mpcs:
        return None, "best MPC variant"
    total = pd.to_numeric(table[_VI], errors="coerce").groupby(table.strategy).sum()
    return min(mpcs, key=lambda s: float(total[s])), "best MPC variant"


def _candidate_line(c: str, rule: str, table: pd.DataFrame, runs: Sequence[str],
                    families: Mapping[str, str] | None) -> str:
    total = pd.to_numeric(table[_VI], errors="coerce").groupby(table.strategy).sum()
    others = "".join(f"; {s}: {_fmt(float(total[s]))}" for s in _mpc_family(table, families)
                     if s != c)
    if rule == "best MPC variant":
        return (f"Best MPC variant (smallest violation integral summed over the {len(runs)} "
                f"runs): **{c}** ({_fmt(float(total[c]))} p.u.·s{others}).")
    why = "named by the caller" if rule == "named" else "mvmpc's own MPC, the default candidate"
    return (f"Candidate: **{c}** ({why}; violation integral summed over the {len(runs)} runs: "
            f"{_fmt(float(total[c]))} p.u.·s{others}).")


def verdict(table: pd.DataFrame, skipped: Mapping[str, str] | None = None, *,
            candidate: str | None = None, expected: Sequence[str] | None = None,
            front: pd.DataFrame | None = None,
            families: Mapping[str, str] | None = None) -> Verdict:
    """Does the candidate win every run (conditions (a)-(d) of the module docstring)?

    Parameters
    ----------
    table : DataFrame
        ``compare.csv`` rows (``run``, ``strategy``, ``status``, ``error``,
        ``violation_integral_pus``, ``osc_reversals``, ``tap_operations``,
        ``dg_q_energy_mvarh``; a table without the last is assessed without (d), stated).
    skipped : mapping, optional
        Strategy -> reason for the strategies that do not apply to the net: they are not
        counted as missing; ``relay`` among them means no OLTC, so (c) does not apply.
    candidate : str, optional
        The strategy to assess (default: :func:`pick_candidate`).
    expected : sequence of str, optional
        Strategies a complete comparison runs (default the registry's defaults); those neither
        run nor skipped make the statement fail.
    front : DataFrame, optional
        :func:`pareto_front` of ``table``, to say per run whether the candidate is on it.
    families : mapping, optional
        Strategy -> family of the strategies run (default the registry's): the fallback
        candidate is the best of family ``mpc``.
    """
    skipped = dict(skipped or {})
    c, rule = pick_candidate(table, candidate, families=families)
    if c is None:
        what = (f"The candidate {candidate} was not run" if candidate is not None else
                "No MPC variant was run")
        return Verdict(None, False, [f"{what}: nothing to assess."], rule=rule)
    runs = list(dict.fromkeys(table.run))
    present = list(dict.fromkeys(table.strategy))
    rivals = [s for s in present if s != c]
    sub = table.set_index(["run", "strategy"])
    sub = sub[~sub.index.duplicated(keep="last")]
    v = Verdict(c, True, [_candidate_line(c, rule, table, runs, families)], rule=rule)
    no_oltc = "relay" in skipped
    relay_ran = "relay" in present
    ties: list[str] = []
    on_front = None
    if front is not None and len(front):
        on_front = front.set_index(["run", "strategy"])["on_front"]
    for r in runs:
        run_rivals = [s for s in rivals if (r, s) in sub.index]
        a, tied = _cond_a(r, c, run_rivals, sub, v.failures, ties)
        conds = [a, _cond_b(r, c, sub, v.failures),
                 _cond_c(r, c, sub, v.failures, no_oltc=no_oltc, relay_ran=relay_ran),
                 _cond_d(r, c, tied, sub, v.failures)]
        of = (bool(on_front[(r, c)]) if on_front is not None and (r, c) in on_front.index
              else None)
        v.runs.append(RunVerdict(r, conds, of))
    if not no_oltc and not relay_ran:
        v.failures.append("the relay was not run: the tap-operation condition is not assessed")
    exp = STRATEGIES if expected is None else expected
    missing = [s for s in exp if s not in present and s not in skipped]
    if missing:
        v.failures.append(f"not every baseline was run (missing: {', '.join(missing)})")
    if "status" in table:
        for _, row in table[table.status != "ok"].iterrows():
            v.failures.append(f"{row.run}: {row.strategy} failed ({row.error})")
    v.holds = not v.failures
    v.lines += _statement(v, c, no_oltc)
    v.lines += _context_lines(table, c, runs, ties, skipped)
    return v


def _statement(v: Verdict, c: str, no_oltc: bool) -> list[str]:
    claim = (f"{c} beats or ties every other strategy on the violation integral in every run "
             f"(a tie: within {TIE_TOL_PUS:g} p.u.·s, and then at most {Q_ENERGY_TOL * 100:g} % "
             f"more DG reactive energy than the least of the tied, or {Q_ENERGY_TIE_SHARE * 100:g} "
             "% of the manipulated DGs' rating over the run), without oscillations "
             f"(< {OSC_LIMIT} reversals), with no more tap operations than the voltage relay")
    if no_oltc:
        claim = claim.replace(", with no more tap operations than the voltage relay", "")
    if v.holds:
        out = [f"**Yes**: {claim}."]
    else:
        out = [f"**No**: it is not true that {claim}. What fails:"]
        out += [f"- {f}" for f in v.failures]
    out.append("Per run, conditions (a) violation integral, (b) no oscillation, (c) tap "
               "operations ≤ relay, (d) reactive energy among the tied (n/a: does not apply or "
               "not assessed):")
    out += [r.summary() for r in v.runs]
    if no_oltc:
        out.append("Condition (c) does not apply: the net has no OLTC (no relay to compare "
                   "the tap operations with).")
    return out


def _context_lines(table: pd.DataFrame, c: str, runs: Sequence[str], ties: Sequence[str],
                   skipped: Mapping[str, str]) -> list[str]:
    out = []
    vi = table.pivot_table(index="run", columns="strategy", values=_VI, aggfunc="last",
                           dropna=False)
    local = [s for s in LOCAL_STRATEGIES if s in vi.columns]
    if local and c in vi.columns:
        per_run = []
        for r in runs:
            if r not in vi.index:
                continue
            vals = {s: float(vi.at[r, s]) for s in local}
            finite = {s: x for s, x in vals.items() if math.isfinite(x)}
            if not finite:
                continue
            b = min(finite, key=lambda s: finite[s])
            per_run.append(f"{r}: {c} {_fmt(float(vi.at[r, c]))}, best baseline {b} "
                           f"{_fmt(finite[b])}")
        if per_run:
            out.append("Violation integral per run (p.u.·s): " + "; ".join(per_run) + ".")
    if ties:
        out.append("Ties (equal violation integrals, decided by condition (d)): "
                   + "; ".join(ties) + ".")
    if skipped:
        out.append("Not run on this net: " + "; ".join(
            f"{', '.join(names)} ({r})" for r, names in group_reasons(skipped).items()) + ".")
    return out


def group_reasons(skipped: Mapping[str, str]) -> dict[str, list[str]]:
    """Reason -> the strategies skipped for it, in first-appearance order (several strategies
    skipped for the same reason are named once together).

    Parameters
    ----------
    skipped : mapping of str to str
        Strategy -> why it was not run.
    """
    out: dict[str, list[str]] = {}
    for name, why in skipped.items():
        out.setdefault(why, []).append(name)
    return out


# --------------------------------------------------------------------------------------------
# Pareto front
# --------------------------------------------------------------------------------------------


def pareto_front(table: pd.DataFrame, objectives: Sequence[str] = PARETO_OBJECTIVES, *,
                 tol: Mapping[str, float] | None = None) -> pd.DataFrame:
    """Per run, which strategies are on the Pareto front over ``objectives`` (all minimised).

    Parameters
    ----------
    table : DataFrame
        ``compare.csv`` rows (``run``, ``strategy``, ``status`` if present, the objectives).
    objectives : sequence of str
        Columns to minimise (default :data:`PARETO_OBJECTIVES`).
    tol : mapping, optional
        Column -> differences at most this large count as equal (default: the violation
        integral's :data:`TIE_TOL_PUS`, exact comparison for the others).

    Returns
    -------
    DataFrame
        ``run``, ``strategy``, the objectives, ``assessed`` (status ok and every objective
        finite), ``on_front`` and ``dominated_by`` (the strategies that dominate it, comma
        separated), in the table's order.
    """
    tol = {_VI: TIE_TOL_PUS} if tol is None else dict(tol)
    cols = list(objectives)
    out = []
    for run, grp in table.groupby("run", sort=False):
        names = [str(s) for s in grp.strategy]
        vals = np.column_stack([
            pd.to_numeric(grp[c], errors="coerce").to_numpy(dtype=float) if c in grp
            else np.full(len(grp), np.nan) for c in cols]) if cols else np.zeros((len(grp), 0))
        ok = np.isfinite(vals).all(axis=1)
        if "status" in grp:
            ok &= (grp.status.astype(str) == "ok").to_numpy()
        eps = np.array([tol.get(c, 0.0) for c in cols])
        for i, name in enumerate(names):
            dom = []
            if ok[i]:
                for j in np.flatnonzero(ok):
                    if j == i:
                        continue
                    diff = vals[j] - vals[i]
                    if np.all(diff <= eps) and np.any(diff < -eps):
                        dom.append(names[j])
            row = {"run": str(run), "strategy": name}
            row.update({c: float(vals[i, k]) for k, c in enumerate(cols)})
            row.update({"assessed": bool(ok[i]), "on_front": bool(ok[i]) and not dom,
                        "dominated_by": ", ".join(dom)})
            out.append(row)
    return pd.DataFrame(out, columns=["run", "strategy", *cols, "assessed", "on_front",
                                      "dominated_by"])


# --------------------------------------------------------------------------------------------
# where the candidate loses, from the runs
# --------------------------------------------------------------------------------------------


def explain_losses(table: pd.DataFrame, frames: Mapping[str, Mapping[str, pd.DataFrame]],
                   best: str | None, *, buses: Sequence[str] | None = None,
                   band: tuple[float, float] = (0.9, 1.1)) -> list[str]:
    """Data-driven notes on each run where ``best`` is beaten on the violation integral.

    For each such run: when and where ``best`` reaches its largest violation (MV buses), and the
    reactive energy, losses and tap operations of ``best`` against the run's winner, so a reader
    sees what the winner paid for its margin.

    Parameters
    ----------
    table : pandas.DataFrame
        The KPI table, one row per run and strategy (``compare.csv``).
    frames : mapping of str to mapping of str to pandas.DataFrame
        Per run, each strategy's time series.
    best : str or None
        The candidate strategy.
    buses : sequence of str, optional
        Buses assessed; default the MV buses.
    band : (float, float), default (0.9, 1.1)
        The voltage band (p.u.).
    """
    if best is None or best not in set(table.strategy):
        return []
    out = []
    for run, grp in table.groupby("run", sort=False):
        g = grp.set_index("strategy")
        if best not in g.index:
            continue
        winner = g.violation_integral_pus.idxmin()
        if winner == best or g.violation_integral_pus[winner] >= g.violation_integral_pus[best]:
            continue
        df = frames.get(run, {}).get(best)
        where = ""
        if df is not None:
            if buses is None:
                cols = [c for c in df.columns if c.startswith("vm_pu:N") and c != "vm_pu:N01"]
            else:
                cols = [f"vm_pu:{b}" for b in buses if f"vm_pu:{b}" in df]
            v = df[cols].to_numpy(dtype=float)
            viol = np.maximum(v - band[1], 0.0) + np.maximum(band[0] - v, 0.0)
            i, j = np.unravel_index(int(np.argmax(viol)), viol.shape)
            where = (f"its largest violation is {viol[i, j]:.4f} p.u. at {cols[j][6:]} at "
                     f"t = {df.t_s.iloc[i]:.0f} s; ")
        b, w = g.loc[best], g.loc[winner]
        out.append(
            f"- {run}: {winner} wins ({w.violation_integral_pus:.4g} vs "
            f"{b.violation_integral_pus:.4g} p.u.·s); {where}{winner} used "
            f"{w.dg_q_energy_mvarh:.3g} Mvarh of DG reactive energy, {w.losses_mwh:.4g} MWh of "
            f"losses and {int(w.tap_operations)} tap operations, {best} "
            f"{b.dg_q_energy_mvarh:.3g} Mvarh, {b.losses_mwh:.4g} MWh and "
            f"{int(b.tap_operations)} tap operations."
        )
    if out:
        out.append(
            "\nReading: the MPC keeps the voltages at the OPF's loss-minimising references, "
            f"close to the upper limit {band[1]:g} p.u. where the OPF puts them, and reacts to "
            "unmeasured disturbances (DG steps) one sample later. A local law or relay that "
            "runs with a permanent margin avoids the short overshoot after such a step; compare "
            "its losses and tap operations above with the MPC's to see what the margin costs."
        )
    return out
