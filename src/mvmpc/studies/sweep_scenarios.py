"""A validated sweep specification expanded into its scenarios: the draws and the ids.

:func:`expand` turns a :class:`~mvmpc.studies.sweep_spec.SweepSpec` into one
:class:`SweepScenario` per sample, operating point and strategy, the random disturbances drawn
from the spec's seed (:func:`sample_events`), each with the content hash that keys its result
(:func:`scenario_id`; what enters it: :mod:`mvmpc.studies.sweep_spec`, "Scenario ids").
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mvmpc.plant.events import DGPowerStep, Event, LoadDisconnect, LoadScale
from mvmpc.scenarios.experiments import experiment1_events, experiment2_events
from mvmpc.studies.sweep_spec import (
    SWEEP_FORMAT,
    SWEEP_STRATEGIES,
    DGStep,
    LoadScaleDist,
    SweepSpec,
    benchmark_names,
    draw,
    json_sha256,
    model_kind,
    resolve_spec,
)


@dataclass(frozen=True)
class SweepScenario:
    """One closed-loop run of a sweep.

    Attributes
    ----------
    scenario_id : str
        16 hex digits of :func:`scenario_id` (stable across re-runs of the same content).
    sample : int
        Monte Carlo sample index (0-based); every strategy and operating point of a sample sees
        the same events.
    hour, strategy : str
    duration_s, record_s : float
    plant : {"rms", "quasi_static"}
    events : tuple of Event
        Base disturbances then the active random ones, sorted by time (stable).
    params : dict
        The sampled parameters, ``<prefix>_active`` / ``_dg`` or ``_load`` / ``_final_mw`` or
        ``_factor`` / ``_t_s`` per random disturbance (drawn even when inactive).
    model_sha256 : str or None
        Content hash of the model the strategy runs on (None for the local laws).
    """

    scenario_id: str
    sample: int
    hour: str
    strategy: str
    duration_s: float
    record_s: float
    plant: str
    events: tuple[Event, ...]
    params: dict[str, Any] = field(default_factory=dict, compare=False)
    model_sha256: str | None = None


def _event_dict(e: Event) -> dict[str, Any]:
    return {"type": type(e).__name__, **{k: getattr(e, k) for k in e.__dataclass_fields__}}


def scenario_id(*, sample: int, hour: str, strategy: str, duration_s: float, record_s: float,
                plant: str, events: Sequence[Event], model_sha256: str | None,
                net_key: str | None = None) -> str:
    """16 hex digits of the sha256 of the scenario's content (see the module docstring).

    Parameters
    ----------
    sample : int
        The sample number.
    hour : str
        The benchmark hour.
    strategy : str
        The strategy.
    duration_s : float
        Length of the run (s).
    record_s : float
        Recording interval (s).
    plant : str
        The plant kind.
    events : sequence of Event
        The plant events.
    model_sha256 : str or None
        sha256 of the identified model used (None: none).
    net_key : str or None
        A user's net and its control set-up (:attr:`mvmpc.studies.sweep_net.SweepNet.key`);
        None for the benchmark (its ids are those it always had).
    """
    content = {"format": SWEEP_FORMAT, "sample": sample, "hour": hour, "strategy": strategy,
               "duration_s": float(duration_s), "record_s": float(record_s), "plant": plant,
               "events": [_event_dict(e) for e in events], "model_sha256": model_sha256}
    if net_key is not None:
        content["net"] = net_key
    return json_sha256(content)[:16]


def _base_events(spec: SweepSpec) -> list[Event]:
    evs: list[Event] = {"none": list, "experiment1": experiment1_events,
                        "experiment2": experiment2_events}[spec.base_disturbances]()
    # the paper's events past the end of a shorter run would never happen: leave them out
    return [e for e in evs if e.t_s <= spec.duration_s]


def sample_events(spec: SweepSpec, sample: int, ratings: Mapping[str, float] | None = None,
                  ) -> tuple[list[Event], dict[str, Any]]:
    """The random events of ``sample`` and its sampled parameters (see the module docstring).

    Parameters
    ----------
    spec : SweepSpec
        The sweep (``auto`` resolved).
    sample : int
        The sample index (0-based).
    ratings : mapping of str to float, optional
        DG ratings (MVA) for ``final_pu``; default the benchmark's.
    """
    events: list[Event] = []
    params: dict[str, Any] = {}
    for j, (d, pre) in enumerate(zip(spec.disturbances, spec.column_prefixes(), strict=True)):
        rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(sample, j)))
        active = bool(rng.random() < d.probability)
        names = [d.dg] if isinstance(getattr(d, "dg", None), str) else getattr(d, "dg", None)
        if names is None:
            names = [d.load] if isinstance(d.load, str) else d.load
        who = str(names[int(rng.integers(len(names)))])
        if isinstance(d, DGStep):
            if d.final_pu is not None:
                pu = draw(d.final_pu, rng)
                value = pu * float((ratings or benchmark_names().ratings)[who])
                params[f"{pre}_final_pu"] = pu
            else:
                value = draw(d.final_mw, rng)
            t = draw(d.t_s, rng)
            params.update({f"{pre}_active": active, f"{pre}_dg": who,
                           f"{pre}_final_mw": value, f"{pre}_t_s": t})
            ev: Event = DGPowerStep(t, who, value)
        elif isinstance(d, LoadScaleDist):
            value = draw(d.factor, rng)
            t = draw(d.t_s, rng)
            params.update({f"{pre}_active": active, f"{pre}_load": who,
                           f"{pre}_factor": value, f"{pre}_t_s": t})
            ev = LoadScale(t, who, value)
        else:
            t = draw(d.t_s, rng)
            params.update({f"{pre}_active": active, f"{pre}_load": who, f"{pre}_t_s": t})
            ev = LoadDisconnect(t, who)
        if active:
            events.append(ev)
    return events, params


def expand(spec: SweepSpec, model_sha256: Mapping[str, str] | None = None, *,
           net_key: str | None = None,
           ratings: Mapping[str, float] | None = None) -> list[SweepScenario]:
    """Every scenario of ``spec``: samples outermost, then operating points, then strategies (the
    order of the file).

    Parameters
    ----------
    spec : SweepSpec
        The sweep; an ``auto`` left in it is resolved on the benchmark (:func:`resolve_spec`).
    model_sha256 : mapping, optional
        ``{"pf": sha, "q": sha}`` of the model files (:data:`MODEL_KINDS`); enters the ids of the
        MPC strategies.
    net_key : str, optional
        A user's net (:func:`scenario_id`); its spec must be resolved on it already.
    ratings : mapping of str to float, optional
        A user's net: its DG ratings (MVA), for ``final_pu``.
    """
    if net_key is None:
        spec = resolve_spec(spec, benchmark_names(), SWEEP_STRATEGIES)
    shas = dict(model_sha256 or {})
    base = _base_events(spec)
    out: list[SweepScenario] = []
    for i in range(spec.n_samples):
        rand, params = sample_events(spec, i, ratings)
        events = tuple(sorted(base + rand, key=lambda e: e.t_s))
        for hour in spec.operating_points:
            for strategy in spec.strategies:
                kind = model_kind(strategy)
                sha = shas.get(kind) if kind is not None else None
                sid = scenario_id(sample=i, hour=hour, strategy=strategy,
                                  duration_s=spec.duration_s, record_s=spec.record_s,
                                  plant=spec.plant, events=events, model_sha256=sha,
                                  net_key=net_key)
                out.append(SweepScenario(
                    scenario_id=sid, sample=i, hour=hour, strategy=strategy,
                    duration_s=spec.duration_s, record_s=spec.record_s, plant=spec.plant,
                    events=events, params=dict(params), model_sha256=sha))
    return out
