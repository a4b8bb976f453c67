"""Sweep files: many closed-loop scenarios (Monte Carlo over disturbances, operating points and
strategies) described in one YAML file, validated at load and expanded deterministically.

A sweep file (format: ``docs/sweeps.md``) names the random seed, the number of Monte Carlo samples,
the run length, the operating points, the strategies (:data:`SWEEP_STRATEGIES`), the plant, the
base disturbances shared by every sample and random disturbances whose size and timing are drawn
per sample::

    name: dg_steps
    seed: 1
    n_samples: 20
    duration_s: 300
    operating_points: [7am, 1pm]
    strategies: [qu_eu, mpc_exact]
    plant: quasi_static
    base_disturbances: none
    disturbances:
      - {kind: dg_step, dg: [DG5, DG8], final_mw: {uniform: [1, 3.5]}, t_s: {uniform: [50, 250]}}

The sweep runs on the paper's benchmark, or on a user's net (``net:`` in the file, or ``--net``;
:mod:`mvmpc.studies.sweep_net`): its operating points are then ``base`` and the net's SimBench
study cases, its names those of the net; ``dg: auto``, ``load: auto`` and ``strategies: [auto]``
stand for the net's manipulated DGs, its :data:`AUTO_LOADS` largest loads and its default set.

:func:`load_sweep_spec` reads and validates a file (a :class:`SweepSpecError` names the file and
the dotted field); :func:`~mvmpc.studies.sweep_scenarios.expand` turns a :class:`SweepSpec` into
:class:`~mvmpc.studies.sweep_scenarios.SweepScenario` objects,
one per (sample, operating point, strategy).

Determinism and pairing
-----------------------
The draws of sample ``i`` for random disturbance ``j`` come from
``numpy.random.default_rng(SeedSequence(seed, spawn_key=(i, j)))`` (the stream
``SeedSequence(seed).spawn(...)`` would give the i-th child, one level further for ``j``): they
depend on the seed, the sample index and that disturbance's entry only. Every operating point and
strategy of a sample sees the same events (a paired comparison); adding samples keeps the earlier
ones, and adding a disturbance leaves the draws of the others unchanged.

Scenario ids
------------
:attr:`~mvmpc.studies.sweep_scenarios.SweepScenario.scenario_id` is a hash of everything that
decides the run's result: the sample index, operating point, strategy, run length, plant,
recording interval, the events (type, time and values) and the content hash of the model the
strategy uses (:meth:`~mvmpc.identification.model.ImpulseResponseModel.content_hash`: its
coefficients and metadata without the creation time; None for the local laws). A re-run of a
changed file therefore never reuses a result of different content; unchanged scenarios keep
their ids, also in a new folder where the same model is identified again. Code changes do not
change ids (re-run with ``--force`` after upgrading mvmpc).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Discriminator, Field, Tag

from mvmpc.studies.strategies import REGISTRY, STRATEGIES, unmet_needs
from mvmpc.user_input import (
    InputFileError,
    StrictModel,
    field_path,
    in_range,
    pydantic_problem,
    raise_problems,
    short,
    strip_union_tags,
    validate_mapping,
)
from mvmpc.yaml_files import read_yaml_file

__all__ = [
    "DISTURBANCE_KINDS",
    "EXCLUDED_STRATEGIES",
    "MODEL_KINDS",
    "SWEEP_STRATEGIES",
    "SweepNames",
    "SweepSpec",
    "SweepSpecError",
    "benchmark_names",
    "check_on_net",
    "draw",
    "json_sha256",
    "load_sweep_spec",
    "model_kind",
    "resolve_spec",
    "sweep_spec_from_mapping",
]

SWEEP_FORMAT = 1
"""Version of the scenario content hashed into the ids (bump when its meaning changes)."""

UNAVAILABLE: Mapping[str, str] = {
    "all_hours": "needs four identified models and builds the benchmark net at every hour for "
                 "every run (about 4 s of set-up per scenario); run it with mvmpc compare",
}
"""What a sweep does not prepare (a need of :class:`~mvmpc.studies.strategies.Needs` -> why)."""

EXCLUDED_STRATEGIES: Mapping[str, str] = {
    n: why for n in STRATEGIES if (why := unmet_needs(REGISTRY[n], UNAVAILABLE))}
"""Strategies of :data:`mvmpc.studies.strategies.STRATEGIES` a sweep does not offer, and why
(their declared needs include what :data:`UNAVAILABLE` lists)."""

SWEEP_STRATEGIES: tuple[str, ...] = tuple(s for s in STRATEGIES if s not in EXCLUDED_STRATEGIES)
"""Strategies a sweep file may name."""

MODEL_KINDS: Mapping[str, str] = {"pf": "model_pf_7am.npz", "q": "model_q_7am.npz"}
"""The identified models a sweep may need (input kind -> file name in the sweep folder)."""


def model_kind(strategy: str) -> str | None:
    """The identified model (``"pf"`` or ``"q"``, at 7am) ``strategy`` runs on, from its
    registry entry's needs; None for strategies without one (the local laws).

    Parameters
    ----------
    strategy : str
        The strategy's registry name.
    """
    entry = REGISTRY.get(strategy)
    if entry is None:
        return None
    if entry.needs.q_model:
        return "q"
    if entry.needs.pf_model:
        return "pf"
    return None


class SweepSpecError(InputFileError):
    """A sweep file cannot be used; the message names the file, the field and what is allowed.

    ``path`` is the file as given, ``field`` the dotted path of the first offending field
    (``disturbances[0].t_s``), ``problems`` every (field, message) pair found (see
    :class:`~mvmpc.user_input.InputFileError`).
    """


# ------------------------------------------------------------------------------ distributions
_Pair = Annotated[list[float], Field(min_length=2, max_length=2)]


class Uniform(StrictModel):
    """Uniform on ``[lo, hi]``."""

    uniform: _Pair

    def support(self) -> tuple[float, float]:
        """Smallest and largest value a draw can take."""
        return self.uniform[0], self.uniform[1]

    def draw(self, rng: np.random.Generator) -> float:
        """One draw."""
        lo, hi = self.uniform
        return float(rng.uniform(lo, hi))


class Normal(StrictModel):
    """Normal ``[mean, std]``, clipped to ``[min, max]`` when given (a clipped draw sits on the
    bound: the distribution has atoms there)."""

    normal: _Pair
    min: float | None = None
    max: float | None = None

    def support(self) -> tuple[float, float]:
        """Smallest and largest value a draw can take."""
        return (-math.inf if self.min is None else self.min,
                math.inf if self.max is None else self.max)

    def draw(self, rng: np.random.Generator) -> float:
        """One draw."""
        x = float(rng.normal(self.normal[0], self.normal[1]))
        lo, hi = self.support()
        return min(max(x, lo), hi)


class Choice(StrictModel):
    """One of ``values``, each equally likely."""

    choice: list[float]

    def support(self) -> tuple[float, float]:
        """Smallest and largest value a draw can take."""
        return (min(self.choice), max(self.choice)) if self.choice else (math.nan, math.nan)

    def draw(self, rng: np.random.Generator) -> float:
        """One draw."""
        return float(self.choice[int(rng.integers(len(self.choice)))])


def _dist_kind(v: Any) -> str | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, int | float):
        return "constant"
    if isinstance(v, Uniform | Normal | Choice):
        return type(v).__name__.lower()
    if isinstance(v, Mapping):
        for k in ("uniform", "normal", "choice"):
            if k in v:
                return k
    return None


_DIST_HELP = ("a number, {uniform: [lo, hi]}, {normal: [mean, std], min: a, max: b} or "
              "{choice: [x1, x2, ...]}")

Distribution = Annotated[
    Annotated[float, Tag("constant")] | Annotated[Uniform, Tag("uniform")]
    | Annotated[Normal, Tag("normal")] | Annotated[Choice, Tag("choice")],
    Discriminator(_dist_kind, custom_error_type="distribution_kind",
                  custom_error_message=f"must be {_DIST_HELP}"),
]


def _support(d: Any) -> tuple[float, float]:
    return (float(d), float(d)) if isinstance(d, int | float) else d.support()


def draw(d: Any, rng: np.random.Generator) -> float:
    """One value of a spec's value field ``d``: the constant, or a draw from its distribution.

    Parameters
    ----------
    d : float or Uniform or Normal or Choice
        The field (a number, or one of the distributions of this module).
    rng : numpy.random.Generator
        The draw's generator (the sample's stream).
    """
    return float(d) if isinstance(d, int | float) else d.draw(rng)


# ------------------------------------------------------------------------------ disturbances
Names = str | list[str]
Probability = Annotated[float, in_range(0.0, 1.0)]
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,39}$")


class _DisturbanceBase(StrictModel):
    name: str | None = Field(default=None, description="column prefix (default d<index>)")
    probability: Probability = Field(default=1.0, description="chance the event happens")
    t_s: Distribution = Field(description="time of the event (s)")


class DGStep(_DisturbanceBase):
    """A step of one DG's active-power reference to ``final_mw`` (MW), or to ``final_pu`` times
    the drawn DG's rating (exactly one of the two); the DG is drawn from ``dg``."""

    kind: Literal["dg_step"]
    dg: Names
    final_mw: Distribution | None = None
    final_pu: Distribution | None = None


class LoadScaleDist(_DisturbanceBase):
    """A load's P and Q set to ``factor`` times their nominal values; the load is drawn from
    ``load``."""

    kind: Literal["load_scale"]
    load: Names
    factor: Distribution


class LoadDisconnectDist(_DisturbanceBase):
    """A load disconnected; the load is drawn from ``load``."""

    kind: Literal["load_disconnect"]
    load: Names


Disturbance = Annotated[DGStep | LoadScaleDist | LoadDisconnectDist,
                        Field(discriminator="kind")]
DISTURBANCE_KINDS: tuple[str, ...] = ("dg_step", "load_scale", "load_disconnect")
"""The ``kind`` values a random disturbance may have."""

BaseDisturbances = Literal["none", "experiment1", "experiment2"]


def json_sha256(obj: Any) -> str:
    """sha256 (hex) of ``obj`` as canonical JSON (sorted keys, no spaces, no NaN).

    Parameters
    ----------
    obj : JSON-serialisable object
    """
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class SweepSpec(StrictModel):
    """The content of a sweep file (``docs/sweeps.md``)."""

    name: str
    description: str = ""
    seed: Annotated[int, in_range(0, None)]
    n_samples: Annotated[int, in_range(1, 100_000)]
    duration_s: Annotated[float, in_range(0.0, 86_400.0, lo_open=True, what="s")]
    operating_points: list[str]
    strategies: list[str]
    plant: Literal["rms", "quasi_static"] = "rms"
    record_s: Annotated[float, in_range(0.0, 2.0, lo_open=True, what="s")] = 1.0
    base_disturbances: BaseDisturbances = "none"
    disturbances: list[Disturbance] = Field(default_factory=list)
    net: str | None = Field(default=None, description="a user's net (FILE.json, simbench:CODE, "
                                                      "pandapower:NAME); none: the benchmark")
    config: str | None = Field(default=None, description="its control configuration (YAML)")

    def dump(self) -> dict[str, Any]:
        """The validated content as JSON-ready data (defaults filled in; ``net`` and ``config``
        only when given, so that a benchmark sweep's record and hash are those it always had)."""
        out = self.model_dump(mode="json")
        for k in ("net", "config"):
            if out.get(k) is None:
                out.pop(k, None)
        for d in out.get("disturbances", []):
            for k in ("final_mw", "final_pu"):
                if d.get("kind") == "dg_step" and d.get(k) is None:
                    d.pop(k, None)
        return out

    def column_prefixes(self) -> list[str]:
        """Prefix of each random disturbance's parameter columns (its ``name`` or ``d<j>``)."""
        return [d.name or f"d{j}" for j, d in enumerate(self.disturbances)]

    def content_hash(self) -> str:
        """sha256 of the validated content (defaults filled in)."""
        return json_sha256(self.dump())



# ------------------------------------------------------------------------------ error messages
_DIST_FIELDS = {"t_s", "final_mw", "final_pu", "factor"}
_TAGS = {"constant", "uniform", "normal", "choice", *DISTURBANCE_KINDS}


#: Where the unions are: a disturbance (its kind) and its distributions.
_UNIONS = (("disturbances", int), *(("disturbances", int, f) for f in _DIST_FIELDS))
#: The names of a disturbance (``Names``: one name or a list) and the tags of the two branches.
_NAME_FIELDS = {"dg": "DG", "load": "load"}
_NAME_UNIONS = tuple(("disturbances", int, f) for f in _NAME_FIELDS)
_NAME_TAGS = ("str", "list[str]")


def _strip(loc: Sequence[Any]) -> list[Any]:
    """Drop the union tags pydantic puts into error locations."""
    return strip_union_tags(loc, {*_TAGS, *_NAME_TAGS}, (*_UNIONS, *_NAME_UNIONS))


def _names_branch(loc: Sequence[Any]) -> tuple[str, str] | None:
    """(field, branch tag) when the error comes from one branch of a ``Names`` field."""
    kept = strip_union_tags(loc, _TAGS, _UNIONS)
    if len(kept) > 3 and kept[0] == "disturbances" and kept[2] in _NAME_FIELDS \
            and kept[3] in _NAME_TAGS:
        return kept[2], kept[3]
    return None


def _problems(errors: list[Any]) -> list[tuple[str, str]]:
    probs = [p for p in map(_problem, errors) if p is not None]
    # never none at all (defensive: the branches of a Names field always leave one)
    return probs or [pydantic_problem(e, strip=_strip) for e in errors]


def _problem(err: Any) -> tuple[str, str] | None:
    """(field, message) of one pydantic error; None for an error another one already explains
    (of the two branches of a ``Names`` field only the one matching the input's kind speaks)."""
    typ = err["type"]
    f = field_path(_strip(err["loc"]))
    branch = _names_branch(err["loc"])
    if branch is not None:
        inp = err.get("input")
        if branch[1] == "str" and not isinstance(inp, list):
            what = _NAME_FIELDS[branch[0]]
            return f, f"must be a {what} name or a list of {what} names, got {short(inp)}"
        if branch[1] == "str" or typ == "list_type":
            return None  # a list: its item errors say which; not a list: the str branch says
    if typ in ("union_tag_not_found", "union_tag_invalid"):
        what = (f"unknown kind {err.get('ctx', {}).get('tag')!r}"
                if typ == "union_tag_invalid" else "missing kind")
        return f"{f}.kind", f"{what}; allowed: {', '.join(DISTURBANCE_KINDS)}"
    if typ in ("too_short", "too_long"):
        return f, f"must be two numbers [a, b], got {err.get('input')!r}"[:200]
    if typ == "distribution_kind":
        return f, f"must be {_DIST_HELP}, got {err.get('input')!r}"[:200]
    return pydantic_problem(err, strip=_strip)


# ------------------------------------------------------------------------------ content checks
AUTO_LOADS = 5
"""How many loads ``load: auto`` names: the largest by active power (MW) at the net as loaded
(the benchmark: at 7am), ties in table order."""

AUTO_WORD = "auto"
"""The word that stands for a set of names: ``dg: auto`` (every manipulated DG of the control
set-up), ``load: auto`` (the :data:`AUTO_LOADS` largest loads), ``strategies: [auto]`` (the
default set of the net)."""


@dataclass(frozen=True)
class SweepNames:
    """What a sweep's operating points and element names are checked against.

    Attributes
    ----------
    where : str
        How messages name the net (``the benchmark``, or the ``--net`` argument).
    dgs, loads : tuple of str
        The DG (sgen) and load names of the net.
    ratings : mapping of str to float
        Each DG's rating (MVA).
    manipulated : tuple of str
        The control set-up's manipulated DGs (``dg: auto``).
    loads_by_p : tuple of str
        The loads by decreasing active power (MW), ties in table order (``load: auto`` takes
        the first :data:`AUTO_LOADS`).
    operating_points : tuple of str
        The operating points the net offers.
    benchmark : bool
        The paper's benchmark (its messages keep their wording).
    """

    where: str
    dgs: tuple[str, ...]
    loads: tuple[str, ...]
    ratings: Mapping[str, float]
    manipulated: tuple[str, ...]
    loads_by_p: tuple[str, ...]
    operating_points: tuple[str, ...]
    benchmark: bool = False

    def auto(self, kind: str) -> list[str]:
        """The names ``auto`` stands for in a ``dg`` (``kind="dg"``) or ``load`` field.

        Parameters
        ----------
        kind : {"dg", "load"}
            The field.
        """
        if kind == "dg":
            return list(self.manipulated)
        return list(self.loads_by_p[:AUTO_LOADS])

    @staticmethod
    def of_net(net: Any, *, where: str, manipulated: Sequence[str],
               operating_points: Sequence[str], benchmark: bool = False) -> SweepNames:
        """The names of a pandapower net.

        Parameters
        ----------
        net : pandapowerNet
            The net (its ``sgen`` and ``load`` tables).
        where : str
            How messages name it.
        manipulated : sequence of str
            The set-up's manipulated DGs.
        operating_points : sequence of str
            The operating points it offers.
        benchmark : bool
            The paper's benchmark.
        """
        dgs = tuple(str(n) for n in net.sgen.name)
        loads = [str(n) for n in net.load.name]
        p = np.abs(net.load.p_mw.to_numpy(dtype=float))
        unique = [k for k, n in enumerate(loads) if loads.count(n) == 1]
        by_p = tuple(loads[k] for k in sorted(unique, key=lambda k: (-p[k], k)))
        ratings = dict(zip(dgs, net.sgen.sn_mva.astype(float), strict=True))
        return SweepNames(where=where, dgs=dgs, loads=tuple(loads), ratings=ratings,
                          manipulated=tuple(manipulated), loads_by_p=by_p,
                          operating_points=tuple(operating_points), benchmark=benchmark)


@cache
def benchmark_names() -> SweepNames:
    """The names of the benchmark (the same at every hour; ``load: auto`` by P at 7am)."""
    from mvmpc.network import HOURS, benchmark_net, control_setup

    return SweepNames.of_net(benchmark_net("7am"), where="the benchmark",
                             manipulated=control_setup().manipulated_dgs,
                             operating_points=HOURS, benchmark=True)


def _interval(lo: float, hi: float) -> str:
    return f"[{lo:g}, {hi:g}]"


def _check_dist(d: Any, where: str, lo: float, hi: float, unit: str,
                probs: list[tuple[str, str]]) -> None:
    if isinstance(d, Uniform) and d.uniform[0] > d.uniform[1]:
        probs.append((f"{where}.uniform", f"needs lo <= hi, got {list(d.uniform)}"))
        return
    if isinstance(d, Normal):
        if not d.normal[1] >= 0:
            probs.append((f"{where}.normal", f"the standard deviation must be >= 0, got "
                          f"{d.normal[1]:g}"))
            return
        if d.min is not None and d.max is not None and d.min > d.max:
            probs.append((where, f"needs min <= max, got min {d.min:g}, max {d.max:g}"))
            return
    if isinstance(d, Choice) and not d.choice:
        probs.append((f"{where}.choice", "needs at least one value"))
        return
    a, b = _support(d)
    if a < lo or b > hi:
        hint = " (give normal's min and max)" if isinstance(d, Normal) else ""
        probs.append((where, f"values must lie in {_interval(lo, hi)}{unit}, but the distribution "
                             f"reaches {_interval(a, b)}{hint}"))


def _few(names: Sequence[str], n: int = 6) -> str:
    return ", ".join(names[:n]) + (f", ... ({len(names)} in all)" if len(names) > n else "")


def _check_names(value: Names, where: str, names: SweepNames | None, kind: str,
                 probs: list[tuple[str, str]]) -> list[str]:
    """The names ``value`` stands for (``auto`` resolved); problems appended. ``names`` None:
    the net is not known yet (checked later), the syntax only."""
    what = _NAME_FIELDS[kind]
    if value == AUTO_WORD:
        got = names.auto(kind) if names is not None else []
        if names is not None and not got:
            probs.append((where, f"auto: {names.where} has no "
                                 f"{'manipulated DG' if kind == 'dg' else 'named load'}"))
        return got
    listed = [value] if isinstance(value, str) else list(value)
    if not listed:
        probs.append((where, f"needs at least one {what} name"))
    for k, n in enumerate(listed):
        fld = where if isinstance(value, str) else f"{where}[{k}]"
        if n == AUTO_WORD:
            probs.append((fld, f"auto stands alone ({kind}: auto), not in a list"))
        elif names is None:
            continue
        elif names.benchmark and n not in (known := names.dgs if kind == "dg" else names.loads):
            probs.append((fld, f"unknown {what} {n!r}; the benchmark has {', '.join(known)}"))
        elif n not in (names.dgs if kind == "dg" else names.loads):
            known = list(names.manipulated) + [d for d in names.dgs if d not in names.manipulated] \
                if kind == "dg" else list(names.loads_by_p)
            auto = ("every manipulated DG" if kind == "dg" else
                    f"the {AUTO_LOADS} largest loads by P")
            probs.append((fld, f"unknown {what} {n!r}; {names.where} has {_few(known)} (or "
                               f"auto: {auto})"))
    if len(set(listed)) < len(listed):
        probs.append((where, f"lists a {what} twice"))
    return listed


def _check_operating_points(spec: SweepSpec, names: SweepNames | None,
                            probs: list[tuple[str, str]]) -> None:
    if names is None:
        return
    for k, op in enumerate(spec.operating_points):
        if op in names.operating_points:
            continue
        if names.benchmark:
            ops = [repr(h) for h in names.operating_points]
            msg = (f"unknown operating point {op!r}; the benchmark's are {', '.join(ops[:-1])} "
                   f"or {ops[-1]} (base and study cases are for a user's net: --net or net:)")
        else:
            msg = (f"unknown operating point {op!r} on {names.where}; choose from "
                   f"{', '.join(names.operating_points)}")
        probs.append((f"operating_points[{k}]", msg))


def _content_problems(spec: SweepSpec, names: SweepNames | None) -> list[tuple[str, str]]:
    probs: list[tuple[str, str]] = []
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,79}", spec.name):
        probs.append(("name", "must be 1-80 letters, digits, '_', '.' or '-' (it names files), "
                              f"got {spec.name!r}"))
    if not spec.operating_points:
        ops = ("1am, 7am, 1pm, 7pm" if names is None or names.benchmark else
               ", ".join(names.operating_points))
        probs.append(("operating_points", f"needs at least one of {ops}"))
    if len(set(spec.operating_points)) < len(spec.operating_points):
        probs.append(("operating_points", "lists an operating point twice"))
    _check_operating_points(spec, names, probs)
    if not spec.strategies:
        probs.append(("strategies", f"needs at least one of {', '.join(SWEEP_STRATEGIES)}"))
    for k, s in enumerate(spec.strategies):
        if s in EXCLUDED_STRATEGIES:
            probs.append((f"strategies[{k}]", f"{s!r} is not offered in sweeps: "
                                              f"{EXCLUDED_STRATEGIES[s]}"))
        elif s not in SWEEP_STRATEGIES and s != AUTO_WORD:
            probs.append((f"strategies[{k}]", f"unknown strategy {s!r}; allowed: "
                                              f"{', '.join(SWEEP_STRATEGIES)} or auto"))
    if len(set(spec.strategies)) < len(spec.strategies):
        probs.append(("strategies", "lists a strategy twice"))
    for fld, val in (("net", spec.net), ("config", spec.config)):
        if val is not None and not val.strip():
            probs.append((fld, "is empty; leave it out (the benchmark) or give a net"
                          if fld == "net" else "is empty; leave it out or give a file"))
    if spec.config is not None and spec.net is None and names is not None and names.benchmark:
        probs.append(("config", "configures a user's net: give net: (or --net) with it"))
    prefixes = spec.column_prefixes()
    for j, d in enumerate(spec.disturbances):
        where = f"disturbances[{j}]"
        if d.name is not None and not _NAME_RE.fullmatch(d.name):
            probs.append((f"{where}.name", "must start with a letter and hold only letters, "
                                           f"digits and '_' (at most 40), got {d.name!r}"))
        elif prefixes.count(prefixes[j]) > 1:
            probs.append((f"{where}.name", f"the column prefix {prefixes[j]!r} is used twice"))
        _check_dist(d.t_s, f"{where}.t_s", 0.0, spec.duration_s, " s (the run)", probs)
        if isinstance(d, DGStep):
            listed = _check_names(d.dg, f"{where}.dg", names, "dg", probs)
            rated = [names.ratings[n] for n in listed if n in names.ratings] if names else []
            top = min(rated) if rated else math.inf
            if (d.final_mw is None) == (d.final_pu is None):
                probs.append((f"{where}.final_mw", "give exactly one of final_mw (MW) and "
                                                   "final_pu (of the drawn DG's rating)"))
            elif d.final_mw is not None:
                _check_dist(d.final_mw, f"{where}.final_mw", 0.0, top,
                            " MW (0 to the smallest rating of the DGs listed)", probs)
            else:
                _check_dist(d.final_pu, f"{where}.final_pu", 0.0, 1.0,
                            " (of the DG's rating)", probs)
        else:
            _check_names(d.load, f"{where}.load", names, "load", probs)
            if isinstance(d, LoadScaleDist):
                _check_dist(d.factor, f"{where}.factor", 0.0, math.inf, "", probs)
    return probs


def check_on_net(spec: SweepSpec, names: SweepNames, *, label: str = "<sweep>") -> None:
    """Check a sweep's operating points and element names against a net.

    Parameters
    ----------
    spec : SweepSpec
        A spec validated without its net (:func:`sweep_spec_from_mapping` with
        ``user_net=True``).
    names : SweepNames
        The net's names.
    label : str, default ``"<sweep>"``
        How messages name the sweep.

    Raises
    ------
    SweepSpecError
        Naming ``label``, the first offending field and a few valid names.
    """
    probs = _content_problems(spec, names)
    if probs:
        raise_problems(SweepSpecError, label, probs)


def resolve_spec(spec: SweepSpec, names: SweepNames,
                 auto_strategies: Sequence[str] = ()) -> SweepSpec:
    """``spec`` with every ``auto`` replaced by the names it stands for (``spec`` itself when it
    has none): ``dg`` / ``load`` by :meth:`SweepNames.auto`, ``strategies`` by
    ``auto_strategies`` (then the whole list in the registry's order, as ``compare`` does).

    Parameters
    ----------
    spec : SweepSpec
        A validated spec.
    names : SweepNames
        The names of its net.
    auto_strategies : sequence of str
        What ``auto`` stands for in ``strategies``.
    """
    dist: list[Any] = []
    changed = False
    for d in spec.disturbances:
        kind = "dg" if isinstance(d, DGStep) else "load"
        if getattr(d, kind) == AUTO_WORD:
            d = d.model_copy(update={kind: names.auto(kind)})
            changed = True
        dist.append(d)
    strategies = list(spec.strategies)
    if AUTO_WORD in strategies:
        chosen: list[str] = []
        for s in strategies:
            chosen += [g for g in (auto_strategies if s == AUTO_WORD else [s]) if g not in chosen]
        order = list(REGISTRY)
        strategies = sorted(chosen, key=lambda n: order.index(n) if n in order else len(order))
        changed = True
    if not changed:
        return spec
    return spec.model_copy(update={"disturbances": dist, "strategies": strategies})


# ------------------------------------------------------------------------------ entry points
def sweep_spec_from_mapping(data: Any, *, label: str = "<sweep>",
                            user_net: bool = False) -> SweepSpec:
    """Validate already-parsed sweep content.

    Parameters
    ----------
    data : object
        The parsed sweep content (a mapping).
    label : str, default ``"<sweep>"``
        How messages name the sweep.
    user_net : bool
        The sweep runs on a user's net given outside the content (``--net``): its operating
        points and names are checked later, against that net (:func:`check_on_net`). A content
        with ``net:`` is treated so too.

    Raises
    ------
    SweepSpecError
        Naming ``label`` and the first offending field.
    """
    if data is None:
        raise SweepSpecError(f"{label}: the file is empty; a sweep needs name, seed, n_samples, "
                             "duration_s, operating_points and strategies", path=label)
    spec = validate_mapping(SweepSpec, data, error=SweepSpecError, label=label, what="sweep",
                            problems=_problems)
    names = None if user_net or spec.net is not None else benchmark_names()
    probs = _content_problems(spec, names)
    if probs:
        raise_problems(SweepSpecError, label, probs)
    return spec


def load_sweep_spec(path: str | Path, *, user_net: bool = False) -> SweepSpec:
    """Read and validate a sweep file (YAML, ``docs/sweeps.md``).

    Parameters
    ----------
    path : str or Path
        The sweep file (YAML).
    user_net : bool
        A user's net is given outside the file (``--net``; see :func:`sweep_spec_from_mapping`).

    Raises
    ------
    SweepSpecError
        For an unreadable file, malformed YAML, a missing, unknown or mistyped field, a value or
        distribution out of range, or a name the benchmark does not have; the message names the
        file and the field.
    """

    label = str(path)
    data, _ = read_yaml_file(path, "sweep file", SweepSpecError.for_file)
    return sweep_spec_from_mapping(data, label=label, user_net=user_net)
