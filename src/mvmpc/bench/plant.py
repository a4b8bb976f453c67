"""Plant speed benchmark: the paper's Experiment 1, open loop, on mvmpc's plant and two baselines.

The scenario is the full 800 s of Table 1 (:func:`mvmpc.scenarios.experiments.experiment1_events`)
on the benchmark at 7am, sampled every T = 2 s as a controller would (401 samples, t = 0…800 s).
All three runs happen in the same process, one after the other:

1. **mvmpc** — :class:`mvmpc.plant.Plant` (5th-order machines, PI Q regulators, 1-s prime-mover
   lags, trapezoidal rule at ``PlantConfig.step_s`` = 0.02 s), advanced in 2-s steps with a
   :meth:`~mvmpc.plant.Plant.measure` of the 11 controlled nodes after each. A short warm-up run on
   a separate plant first loads the numba kernels (JIT or cache), so the timed figures exclude it;
   plant construction (initial power flow, Z-bus, AVR tuning) is timed separately from the 800-s
   loop. The timed run uses **constant-power loads** (``LoadModel(z_p=0, i_p=0, z_q=0, i_q=0)``)
   so that its final state can be compared with the constant-power power flow of (3); the plant's
   default loads (P constant current, Q constant impedance) are timed too, as
   ``wall_s_default_loads`` — the cost is the same to within a few per cent.
2. **ANDES 2.0** — :func:`mvmpc.bench.andes_peer.time_andes_experiment1` (GENROU + SEXS + TGOV1N
   lag on every DG, constant-impedance loads, h = 0.1 s, ``save_every = 0``, TDS run in 2-s chunks
   with a Python read-out of the measurements at each boundary). Its ``wall_s`` covers only that
   loop; system build, power flow and TDS initialisation are ``setup_s``. Skipped, with the reason
   recorded, when ``andes`` is not importable.
3. **pandapower quasi-static** — :func:`pandapower_quasi_static`: one ``pandapower.runpp`` (its
   defaults: Newton-Raphson, ``init="auto"``, ``numba=True`` when numba is importable) per 2-s
   sample on a copy of the net with the events applied to the tables at their times, reading
   ``res_bus.vm_pu`` at the controlled nodes after each (401 power flows). A warm-up ``runpp``
   outside the timing loads pandapower's numba kernels.

Cross-check (so that the three are doing comparable work)
--------------------------------------------------------
At t = 800 s the last event (DG8 at 600 s) has settled, so the constant-power mvmpc plant and the
quasi-static run should sit at the same steady state. Two figures are reported:

* ``max_abs_diff_final_vm_pu`` — plant vs the quasi-static run as specified (DG active powers set
  to the events' values). It is not zero to rounding: a step of a machine's power *reference*
  moves its mechanical power, and the terminal power settles lower by the stator loss ``ra·I²``
  (0.0095 MW for DG5 at 3.75 MW), which shifts voltages by ~1e-4 p.u. (measured 1.0e-4).
* ``max_abs_diff_final_vm_pu_at_plant_pq`` — ``runpp`` with every DG's P and Q set to the plant's
  final terminal values: this isolates the network models and agrees to the power-flow tolerance.

Nothing here asserts a time; ``mvmpc bench plant`` prints :func:`format_bench_plant` and can write
the dict as JSON.
"""

from __future__ import annotations

import copy
import datetime as _dt
import importlib.metadata
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from mvmpc.network import benchmark_net, control_setup
from mvmpc.plant import LoadModel, Plant, PlantConfig
from mvmpc.plant.events import DGPowerStep, Event, LoadDisconnect, LoadScale, LoadSet
from mvmpc.scenarios.experiments import experiment1_events

__all__ = [
    "MVMPC_TARGET_WALL_S",
    "SAMPLE_S",
    "bench_plant",
    "constant_power_config",
    "format_bench_plant",
    "pandapower_quasi_static",
    "time_mvmpc_plant",
]

#: Controller sampling time T (s): the plant is advanced and measured at this spacing.
SAMPLE_S = 2.0
#: Target of the issue for the 800-s run on mvmpc's plant (2-core machine), not asserted.
MVMPC_TARGET_WALL_S = 2.0
_WARMUP_S = 22.0  # covers the first LoadScale event (20 s), so the rebuild path is warmed up too


def constant_power_config() -> PlantConfig:
    """The plant configuration of the timed run: default numerics, constant-power loads."""
    return PlantConfig(load_model=LoadModel(z_p=0.0, i_p=0.0, z_q=0.0, i_q=0.0))


def _n_samples(t_end_s: float, sample_s: float) -> int:
    n = round(t_end_s / sample_s)
    if n < 1 or abs(n * sample_s - t_end_s) > 1e-9 * max(1.0, t_end_s):
        raise ValueError(f"t_end_s = {t_end_s} must be a positive multiple of {sample_s} s")
    return n


def _log(progress: bool, msg: str) -> None:
    if progress:
        print(f"[bench plant] {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- mvmpc's plant
def time_mvmpc_plant(
    net_hour: str = "7am",
    t_end_s: float = 800.0,
    *,
    config: PlantConfig | None = None,
    events: Sequence[Event] | None = None,
    nodes: Sequence[str] | None = None,
    sample_s: float = SAMPLE_S,
    warm_up: bool = True,
) -> dict[str, Any]:
    """One timed run of :class:`~mvmpc.plant.Plant` over ``[0, t_end_s]`` in ``sample_s`` steps.

    Parameters
    ----------
    net_hour : str, default ``"7am"``
        The benchmark hour of the net.
    t_end_s : float, default 800.0
        Simulated time (s).
    config : PlantConfig, optional
        Plant settings; default constant-power loads.
    events : sequence of Event, optional
        Plant events; default Experiment 1's (Table 1).
    nodes : sequence of str, optional
        Buses whose voltages (p.u.) are read; default the controlled nodes.
    sample_s : float, default :data:`SAMPLE_S`
        Sampling interval (s).
    warm_up : bool, default True
        Run an untimed warm-up first (numba loading).

    Returns
    -------
    dict
        ``construct_s`` (plant construction), ``wall_s`` (the advance/measure loop only),
        ``warmup_s`` (the untimed warm-up incl. numba loading, NaN without warm-up),
        ``simulated_s``, ``n_samples``, ``stats`` (:class:`~mvmpc.plant.simulator.SolverStats` as a
        dict), ``nodes``, ``final_vm_pu`` (at ``nodes``), ``final_p_mw``, ``final_q_mvar`` (DGs, in
        ``dg_names`` order), ``dg_names``, ``tap_pos``.
    """
    net = benchmark_net(net_hour)
    cfg = config or constant_power_config()
    evs = list(experiment1_events() if events is None else events)
    nodes = tuple(control_setup().controlled_nodes if nodes is None else nodes)
    n = _n_samples(t_end_s, sample_s)
    warmup_s = math.nan
    if warm_up:
        w0 = time.perf_counter()
        w = Plant(net, cfg)
        w.schedule(evs)
        t = 0.0
        while t < min(_WARMUP_S, t_end_s) - 1e-9:
            t += sample_s
            w.advance(t)
            w.measure(nodes)
        warmup_s = time.perf_counter() - w0
        del w
    t0 = time.perf_counter()
    plant = Plant(net, cfg)
    construct_s = time.perf_counter() - t0
    plant.schedule(evs)
    m = plant.measure(nodes)
    t1 = time.perf_counter()
    for k in range(1, n + 1):
        plant.advance(k * sample_s)
        m = plant.measure(nodes)
    wall_s = time.perf_counter() - t1
    st = plant.stats
    return dict(
        construct_s=construct_s,
        wall_s=wall_s,
        warmup_s=warmup_s,
        simulated_s=float(plant.t_s),
        n_samples=n + 1,
        stats=dict(
            steps=st.steps,
            newton_iterations=st.newton_iterations,
            jacobian_updates=st.jacobian_updates,
            network_rebuilds=st.network_rebuilds,
            step_halvings=st.step_halvings,
            rest_s=st.rest_s,
        ),
        step_s=float(cfg.step_s),
        nodes=list(nodes),
        final_vm_pu=m.vm_pu.tolist(),
        dg_names=list(m.dg_names),
        final_p_mw=m.p_mw.tolist(),
        final_q_mvar=m.q_mvar.tolist(),
        tap_pos=int(m.tap_pos),
    )


# --------------------------------------------------------------------------- pandapower baseline
def _apply_event_pp(net: Any, ev: Event, nominal: dict[str, tuple[float, float]]) -> None:
    """Apply a plant event to the pandapower tables (the quasi-static equivalent)."""
    if isinstance(ev, LoadScale | LoadSet | LoadDisconnect):
        hit = net.load.index[net.load.name == ev.load]
        if len(hit) != 1:
            raise KeyError(f"load {ev.load!r} not found (or not unique)")
        i = hit[0]
        sc = float(net.load.at[i, "scaling"])
        if isinstance(ev, LoadScale):
            p0, q0 = nominal[ev.load]
            net.load.at[i, "p_mw"] = p0 * ev.factor / sc
            net.load.at[i, "q_mvar"] = q0 * ev.factor / sc
        elif isinstance(ev, LoadSet):
            net.load.at[i, "p_mw"] = ev.p_mw / sc
            net.load.at[i, "q_mvar"] = ev.q_mvar / sc
        else:
            net.load.at[i, "in_service"] = False
    elif isinstance(ev, DGPowerStep):
        hit = net.sgen.index[net.sgen.name == ev.dg]
        if len(hit) != 1:
            raise KeyError(f"DG {ev.dg!r} not found (or not unique)")
        i = hit[0]
        net.sgen.at[i, "p_mw"] = ev.p_mw / float(net.sgen.at[i, "scaling"])
    else:
        raise NotImplementedError(f"no quasi-static equivalent for {type(ev).__name__}")


def pandapower_quasi_static(
    net_hour: str = "7am",
    t_end_s: float = 800.0,
    *,
    events: Sequence[Event] | None = None,
    nodes: Sequence[str] | None = None,
    sample_s: float = SAMPLE_S,
    net: Any = None,
) -> dict[str, Any]:
    """Quasi-static baseline: one ``pandapower.runpp`` per ``sample_s`` over ``[0, t_end_s]``.

    Events (``LoadScale`` — P and Q of the named load set to ``factor`` × its value in the net —,
    ``LoadSet``, ``LoadDisconnect``, ``DGPowerStep`` on ``sgen.p_mw``) are applied to a copy of the
    net at the first sample with ``t >= t_event``; ``res_bus.vm_pu`` at ``nodes`` is read after each
    power flow. A warm-up ``runpp`` (untimed) precedes the loop.

    Parameters
    ----------
    net : pandapowerNet, optional
        Use this net (copied) instead of ``benchmark_net(net_hour)``.
    net_hour : str, default ``"7am"``
        The benchmark hour of the net.
    t_end_s : float, default 800.0
        Simulated time (s).
    events : sequence of Event, optional
        Plant events; default Experiment 1's (Table 1).
    nodes : sequence of str, optional
        Buses whose voltages (p.u.) are read; default the controlled nodes.
    sample_s : float, default :data:`SAMPLE_S`
        Sampling interval (s).

    Returns
    -------
    dict
        ``wall_s`` (the loop), ``simulated_s``, ``n_power_flows``, ``numba`` (as pandapower ran),
        ``nodes``, ``final_vm_pu``, ``vm_pu`` (all samples, shape ``(n_power_flows, len(nodes))``
        as nested lists), ``t_s``, ``final_net`` (the pandapower net after the last power flow).
    """
    import pandapower as pp

    net = copy.deepcopy(benchmark_net(net_hour) if net is None else net)
    evs = sorted(experiment1_events() if events is None else events, key=lambda e: e.t_s)
    nodes = tuple(control_setup().controlled_nodes if nodes is None else nodes)
    n = _n_samples(t_end_s, sample_s)
    bus_pos = {b: i for i, b in enumerate(net.bus.name)}
    try:
        rows = np.array([bus_pos[b] for b in nodes])
    except KeyError as exc:
        raise KeyError(f"unknown bus {exc.args[0]!r}") from None
    nominal = {
        str(r.name): (float(r.p_mw * r.scaling), float(r.q_mvar * r.scaling))
        for r in net.load.itertuples()
    }
    pp.runpp(copy.deepcopy(net))  # warm-up: numba kernels, imports
    vm = np.empty((n + 1, len(nodes)))
    t_s = np.arange(n + 1) * sample_s
    pending = list(evs)
    t1 = time.perf_counter()
    for k in range(n + 1):
        t = k * sample_s
        while pending and pending[0].t_s <= t + 1e-9:
            _apply_event_pp(net, pending.pop(0), nominal)
        pp.runpp(net)
        vm[k] = net.res_bus.vm_pu.values[rows]
    wall_s = time.perf_counter() - t1
    return dict(
        wall_s=wall_s,
        simulated_s=float(n * sample_s),
        n_power_flows=n + 1,
        numba=bool(net._options.get("numba", False)),
        nodes=list(nodes),
        t_s=t_s.tolist(),
        vm_pu=vm.tolist(),
        final_vm_pu=vm[-1].tolist(),
        final_net=net,
    )


def _vm_at_plant_pq(pp_net: Any, mv: dict[str, Any]) -> np.ndarray:
    """``runpp`` on the quasi-static final net with DG P, Q at the plant's final terminal values."""
    import pandapower as pp

    net = copy.deepcopy(pp_net)
    for name, p, q in zip(mv["dg_names"], mv["final_p_mw"], mv["final_q_mvar"], strict=True):
        i = net.sgen.index[net.sgen.name == name][0]
        sc = float(net.sgen.at[i, "scaling"])
        net.sgen.at[i, "p_mw"] = p / sc
        net.sgen.at[i, "q_mvar"] = q / sc
    oltc = net.trafo.index[net.trafo.name == "TR AT/MT"]
    if len(oltc):
        net.trafo.at[oltc[0], "tap_pos"] = mv["tap_pos"]
    pp.runpp(net, tolerance_mva=1e-10)
    pos = {b: i for i, b in enumerate(net.bus.name)}
    return net.res_bus.vm_pu.values[[pos[b] for b in mv["nodes"]]]


# --------------------------------------------------------------------------- the benchmark
def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _machine() -> dict[str, Any]:
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        usable = os.cpu_count()
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:  # pragma: no cover
        pass
    return dict(
        platform=platform.platform(),
        cpu=cpu,
        cpu_count=os.cpu_count(),
        cpus_usable=usable,
        python=platform.python_version(),
        versions={
            d: _version(d)
            for d in ("mvmpc", "numpy", "scipy", "numba", "pandapower", "andes")
        },
    )


def _rtf(sim: float, wall: float) -> float:
    return sim / wall if wall > 0 else math.inf


def bench_plant(
    *,
    include_andes: bool = True,
    include_pandapower: bool = True,
    repeats: int = 1,
    progress: bool = False,
    t_end_s: float = 800.0,
) -> dict[str, Any]:
    """Time Experiment 1 (open loop, 7am) on mvmpc's plant, ANDES 2.0 and pandapower.

    Parameters
    ----------
    include_andes, include_pandapower : bool
        Run these baselines (ANDES is skipped anyway, with the reason, if not importable).
    repeats : int
        Timed runs per simulator; wall times are medians (all runs listed in ``*_all``).
    progress : bool
        Print one line per run to stderr.
    t_end_s : float
        Horizon (s), a multiple of 2 s; 800 is the paper's.

    Returns
    -------
    dict (JSON-serialisable)
        ``date_utc``, ``machine`` (platform, cpu, cpu_count, cpus_usable, python, versions),
        ``scenario`` (hour, t_end_s, sample_s, events, controlled nodes), ``repeats``;
        ``mvmpc``: ``wall_s``, ``construct_s``, ``simulated_s``, ``real_time_factor``,
        ``wall_s_all``, ``construct_s_all``, ``warmup_s``, ``stats``, ``step_s``, ``n_samples``,
        ``load_model``, ``wall_s_default_loads``, ``target_wall_s``, ``meets_target``;
        ``andes`` and ``pandapower``: ``wall_s``, ``simulated_s``, ``real_time_factor``,
        ``wall_s_all`` and details — or ``{"skipped": reason}``;
        ``ratios``: ``andes_wall_over_mvmpc_wall``, ``pandapower_wall_over_mvmpc_wall`` (None when
        skipped); ``cross_check`` and the top-level ``max_abs_diff_final_vm_pu`` (NaN without
        pandapower).
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    hour = "7am"
    nodes = tuple(control_setup().controlled_nodes)
    evs = experiment1_events()
    _n_samples(t_end_s, SAMPLE_S)
    out: dict[str, Any] = dict(
        date_utc=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        machine=_machine(),
        scenario=dict(
            name="Experiment 1 (Table 1), open loop",
            hour=hour,
            t_end_s=float(t_end_s),
            sample_s=SAMPLE_S,
            events=[repr(e) for e in evs],
            controlled_nodes=list(nodes),
        ),
        repeats=repeats,
    )

    out["mvmpc"], mv = _time_mvmpc(hour, t_end_s, nodes, repeats, progress)
    wall = out["mvmpc"]["wall_s"]
    ratios: dict[str, float | None] = dict(
        andes_wall_over_mvmpc_wall=None, pandapower_wall_over_mvmpc_wall=None
    )
    if not include_andes:
        out["andes"] = {"skipped": "not requested (include_andes=False)"}
    else:
        out["andes"] = _time_andes(hour, t_end_s, repeats, progress)
        if "skipped" not in out["andes"]:
            ratios["andes_wall_over_mvmpc_wall"] = out["andes"]["wall_s"] / wall
    cross: dict[str, Any] = {}
    if not include_pandapower:
        out["pandapower"] = {"skipped": "not requested (include_pandapower=False)"}
        out["max_abs_diff_final_vm_pu"] = math.nan
    else:
        out["pandapower"], q = _time_pandapower(hour, t_end_s, evs, nodes, repeats, progress)
        ratios["pandapower_wall_over_mvmpc_wall"] = out["pandapower"]["wall_s"] / wall
        cross = _cross_check(mv, q, evs, t_end_s)
        out["max_abs_diff_final_vm_pu"] = cross["max_abs_diff_final_vm_pu"]
    out["cross_check"] = cross
    out["ratios"] = ratios
    return out


def _time_mvmpc(hour: str, t_end_s: float, nodes: tuple[str, ...], repeats: int,
                progress: bool) -> tuple[dict[str, Any], dict[str, Any]]:
    """mvmpc's plant, timed ``repeats`` times with constant-power loads (the first run warms the
    kernels up) and as many with the default loads: (its ``mvmpc`` figures, the last run)."""
    runs = []
    for r in range(repeats):
        runs.append(time_mvmpc_plant(hour, t_end_s, warm_up=(r == 0), nodes=nodes))
        _log(progress, f"mvmpc run {r + 1}/{repeats}: {runs[-1]['wall_s']:.3f} s")
    default_runs = []
    for r in range(repeats):
        default_runs.append(time_mvmpc_plant(hour, t_end_s, config=PlantConfig(), warm_up=False,
                                             nodes=nodes))
        _log(progress, f"mvmpc (default loads) run {r + 1}/{repeats}: "
                       f"{default_runs[-1]['wall_s']:.3f} s")
    mv = runs[-1]
    walls = [x["wall_s"] for x in runs]
    wall = statistics.median(walls)
    return dict(
        wall_s=wall,
        construct_s=statistics.median(x["construct_s"] for x in runs),
        simulated_s=mv["simulated_s"],
        real_time_factor=_rtf(mv["simulated_s"], wall),
        wall_s_all=walls,
        construct_s_all=[x["construct_s"] for x in runs],
        warmup_s=runs[0]["warmup_s"],
        stats=mv["stats"],
        step_s=mv["step_s"],
        n_samples=mv["n_samples"],
        load_model="constant power: LoadModel(z_p=0, i_p=0, z_q=0, i_q=0) (timed, cross-checked)",
        wall_s_default_loads=statistics.median(x["wall_s"] for x in default_runs),
        target_wall_s=MVMPC_TARGET_WALL_S,
        meets_target=bool(wall <= MVMPC_TARGET_WALL_S * t_end_s / 800.0),
        final_vm_pu=mv["final_vm_pu"],
    ), mv


def _time_andes(hour: str, t_end_s: float, repeats: int, progress: bool) -> dict[str, Any]:
    """ANDES 2.0 timed ``repeats`` times: its ``andes`` figures, or ``{"skipped": reason}``
    when it cannot be imported."""
    try:
        import andes  # noqa: F401
    except Exception as exc:  # ImportError or a broken installation
        return {"skipped": f"andes not importable: {type(exc).__name__}: {exc}"}
    from mvmpc.bench.andes_peer import time_andes_experiment1

    aruns = []
    for r in range(repeats):
        aruns.append(time_andes_experiment1(net_hour=hour, h_s=0.1, t_end_s=t_end_s))
        _log(progress, f"andes run {r + 1}/{repeats}: {aruns[-1]['wall_s']:.3f} s")
    a = aruns[-1]
    aw = statistics.median(x["wall_s"] for x in aruns)
    return dict(
        wall_s=aw,
        setup_s=statistics.median(x["setup_s"] for x in aruns),
        simulated_s=float(a["t_reached_s"]),
        real_time_factor=_rtf(float(a["t_reached_s"]), aw),
        wall_s_all=[x["wall_s"] for x in aruns],
        h_s=a["h_s"],
        n_chunks=a["n_chunks"],
        ok=all(x["ok"] for x in aruns),
        model="GENROU + SEXS + TGOV1N lag, constant-impedance loads, trapezoidal h = 0.1 s",
        version=a["andes_version"],
    )


def _time_pandapower(hour: str, t_end_s: float, evs: Sequence[Event], nodes: tuple[str, ...],
                     repeats: int, progress: bool) -> tuple[dict[str, Any], dict[str, Any]]:
    """pandapower's quasi-static run timed ``repeats`` times: (its ``pandapower`` figures, the
    last run)."""
    pruns = []
    for r in range(repeats):
        pruns.append(pandapower_quasi_static(hour, t_end_s, events=evs, nodes=nodes))
        _log(progress, f"pandapower run {r + 1}/{repeats}: {pruns[-1]['wall_s']:.3f} s")
    q = pruns[-1]
    pw = statistics.median(x["wall_s"] for x in pruns)
    return dict(
        wall_s=pw,
        simulated_s=q["simulated_s"],
        real_time_factor=_rtf(q["simulated_s"], pw),
        wall_s_all=[x["wall_s"] for x in pruns],
        n_power_flows=q["n_power_flows"],
        numba=q["numba"],
        model="pandapower.runpp defaults (Newton-Raphson, init='auto'), constant-power loads",
        final_vm_pu=q["final_vm_pu"],
    ), q


def _cross_check(mv: dict[str, Any], q: dict[str, Any], evs: Sequence[Event],
                 t_end_s: float) -> dict[str, Any]:
    """The ``cross_check`` of the last mvmpc run ``mv`` against the last pandapower run ``q``
    (controlled-node voltages at ``t_end_s``)."""
    d_ev = float(np.max(np.abs(np.asarray(mv["final_vm_pu"]) - np.asarray(q["final_vm_pu"]))))
    d_pq = float(np.max(np.abs(np.asarray(mv["final_vm_pu"])
                               - _vm_at_plant_pq(q["final_net"], mv))))
    dp = {
        n: p - float(q["final_net"].sgen.p_mw[q["final_net"].sgen.name == n].iloc[0])
        for n, p in zip(mv["dg_names"], mv["final_p_mw"], strict=True)
    }
    last_ev = max((e.t_s for e in evs if e.t_s <= t_end_s), default=0.0)
    return dict(
        t_s=float(t_end_s),
        s_after_last_event=float(t_end_s - last_ev),
        max_abs_diff_final_vm_pu=d_ev,
        max_abs_diff_final_vm_pu_at_plant_pq=d_pq,
        plant_minus_event_dg_p_mw=dp,
        note=(
            "mvmpc plant with constant-power loads vs pandapower runpp at t_end (meaningful "
            "once the last event has settled: s_after_last_event >> 10 s). The first figure "
            "uses the events' DG powers in runpp; the plant's DG power reference is the "
            "machine's mechanical power, so its terminal power settles lower by the stator "
            "loss ra*I^2 (plant_minus_event_dg_p_mw: -0.003 to -0.01 MW for the stepped DGs, "
            "|.| < 1e-3 MW for the others). The second uses the plant's final DG P, Q in "
            "runpp and so isolates the two network models."
        ),
    )


# --------------------------------------------------------------------------- formatting
def _fmt(x: Any, spec: str) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return format(x, spec)


def format_bench_plant(result: dict[str, Any]) -> str:
    """A small markdown table of :func:`bench_plant`'s result, with the cross-check and machine.

    Parameters
    ----------
    result : dict
        The result of :func:`bench_plant`.
    """
    sc = result["scenario"]
    mv = result["mvmpc"]
    ratios = result.get("ratios", {})
    lines = [
        f"## Plant benchmark: {sc['name']}, {sc['hour']}, {sc['t_end_s']:g} s simulated, "
        f"sampled every {sc['sample_s']:g} s (median of {result['repeats']})",
        "",
        "| simulator | wall (s) | real-time factor | baseline wall / mvmpc wall | notes |",
        "|---|---:|---:|---:|---|",
        f"| mvmpc plant | {_fmt(mv['wall_s'], '.3f')} | "
        f"{_fmt(mv['real_time_factor'], ',.0f')} | 1 | "
        f"construction {_fmt(mv['construct_s'], '.3f')} s; h = {mv['step_s']:g} s; "
        f"{mv['stats']['steps']} steps, {mv['stats']['newton_iterations']} Newton iterations, "
        f"{mv['stats']['jacobian_updates']} Jacobian updates; constant-power loads "
        f"(default loads: {_fmt(mv['wall_s_default_loads'], '.3f')} s) |",
    ]
    for key, label, ratio_key in (
        ("andes", "ANDES 2.0", "andes_wall_over_mvmpc_wall"),
        ("pandapower", "pandapower quasi-static", "pandapower_wall_over_mvmpc_wall"),
    ):
        b = result.get(key) or {"skipped": "not run"}
        if "skipped" in b:
            lines.append(f"| {label} | – | – | – | skipped: {b['skipped']} |")
            continue
        if key == "andes":
            note = (f"GENROU+SEXS, h = {b['h_s']:g} s, setup {_fmt(b['setup_s'], '.2f')} s"
                    + ("" if b.get("ok", True) else ", **run failed**"))
        else:
            note = f"{b['n_power_flows']} runpp, numba={b['numba']}"
        lines.append(
            f"| {label} | {_fmt(b['wall_s'], '.3f')} | {_fmt(b['real_time_factor'], ',.1f')} | "
            f"{_fmt(ratios.get(ratio_key), '.1f')} | {note} |"
        )
    lines.append("")
    target = "meets" if mv["meets_target"] else "misses"
    lines.append(f"mvmpc {target} the target of {mv['target_wall_s']:g} s wall for 800 s "
                 "(warm-up with numba loading excluded).")
    cc = result.get("cross_check") or {}
    if cc:
        lines.append(
            f"Cross-check at t = {cc['t_s']:g} s ({cc['s_after_last_event']:g} s after the last "
            "event), controlled-node |V|, mvmpc vs pandapower: "
            f"max |ΔV| = {cc['max_abs_diff_final_vm_pu']:.2e} p.u. with the events' DG powers, "
            f"{cc['max_abs_diff_final_vm_pu_at_plant_pq']:.2e} p.u. with the plant's final DG P, Q "
            "(the difference between the two is the stator loss ra·I²: the plant's P reference is "
            "mechanical power)."
        )
    m = result["machine"]
    vers = ", ".join(f"{k} {v}" for k, v in m["versions"].items() if v)
    lines.append(
        f"Machine: {m['cpu']}, {m['cpus_usable']}/{m['cpu_count']} CPUs usable, {m['platform']}, "
        f"Python {m['python']}; {vers}; {result['date_utc']}."
    )
    return "\n".join(lines) + "\n"
