"""The sub-commands of the ``mvmpc`` command line but ``bench``: for each, its arguments
(``_add_<name>``) and what it does (``_cmd_<name>``), in the order ``mvmpc --help`` lists them:
``network``, ``simulate``, ``reproduce``, ``compare``, ``day``, ``screen``, ``report``,
``summarize``, ``sweep``, ``identify``.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from mvmpc.cli.cache import _add_store_options, _store
from mvmpc.cli.checks import (
    _NET_FORMS,
    UserError,
    _benchmark_model,
    _check_workers,
    _compare_strategies,
    _load_window,
    _out_dir,
    _out_file,
    _progress_bar,
    _resolve_workers,
    _user_net,
    _workers_arg,
)

# --------------------------------------------------------------------------------------------
# network
# --------------------------------------------------------------------------------------------


def _add_network(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc network`` sub-command's arguments."""
    net = sub.add_parser("network", help="steady state of the paper's benchmark network, or "
                                          "what mvmpc makes of your net (--net)")
    net.add_argument("--hour", default=None, choices=["1am", "7am", "1pm", "7pm"],
                     help="operating point of the benchmark (default 7am)")
    net.add_argument("--pf", type=float, default=None,
                     help="absorbing power factor of the manipulated DGs (default: unity)")
    net.add_argument("--tap", type=int, default=None, help="OLTC position (default -3)")
    net.add_argument("--net", default=None,
                     help="your net (FILE.json, simbench:CODE, pandapower:NAME): its "
                          "preparation, control set-up and steady state, as compare --net "
                          "reads them")
    net.add_argument("--config", default=None, help="its configuration file (with --net)")
    net.add_argument("--out", default=None,
                     help="with --net: also write network.json, buses.csv, dgs.csv and "
                          "profile.png into this folder")
    net.add_argument("--plot", metavar="FILE.png", default=None, help="save a voltage profile")
    net.set_defaults(func=_cmd_network)


def _cmd_network(args: argparse.Namespace) -> int:
    if args.net or args.config or args.out:
        return _network_overview(args)
    from mvmpc.conventions import q_from_pf
    from mvmpc.network import benchmark_net, control_setup
    from mvmpc.network.summary import run_steady_state

    setup = control_setup()
    args.hour = args.hour or "7am"
    if args.plot:
        _out_file(args.plot, "--plot")
    try:
        net = benchmark_net(args.hour, tap_pos=args.tap)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if args.tap is not None:
        from mvmpc.network.benchmark import OLTC_NAME

        oltc = net.trafo[net.trafo.name == OLTC_NAME]
        lo, hi = int(oltc.tap_min.iloc[0]), int(oltc.tap_max.iloc[0])
        if not lo <= args.tap <= hi:
            raise UserError(f"--tap must be an integer in [{lo}, {hi}] (the OLTC range), "
                            f"got {args.tap}")
    if args.pf is not None:
        if not 0.0 < args.pf <= 1.0:
            raise UserError(f"--pf must be in (0, 1], got {args.pf}")
        m = net.sgen.name.isin(setup.manipulated_dgs)
        net.sgen.loc[m, "q_mvar"] = q_from_pf(net.sgen.loc[m, "p_mw"], args.pf)
    ss = run_steady_state(net, setup)
    dgs = ", ".join(setup.manipulated_dgs)
    pf_txt = "unity" if args.pf is None else f"{args.pf} (absorbing) on {dgs}"
    print(f"Benchmark network at {args.hour}, DG power factor: {pf_txt}")
    print(f"OLTC tap position: {ss.tap_pos:+d}   busbar N02: {ss.busbar_vm_pu:.4f} p.u.\n")
    print("Controlled nodes (p.u.):")
    ctrl = ss.controlled.copy()
    ctrl["in_band"] = ctrl.in_band.map({True: "yes", False: "NO"})
    print(ctrl.to_string(float_format=lambda v: f"{v:.4f}"))
    print("\nDistributed generators (Q > 0 injected):")
    print(ss.dgs.to_string(float_format=lambda v: f"{v:.3f}"))
    print("\nLosses (MW):")
    print(ss.feeder_losses_mw.to_string(float_format=lambda v: f"{v:.4f}"))
    if args.plot:
        from mvmpc.report.profile_plot import plot_voltage_profile

        out = plot_voltage_profile(
            net, ss.profile, args.plot, title=f"Voltage profile at {args.hour} ({pf_txt})",
            v_min=setup.v_min_pu, v_max=setup.v_max_pu, controlled=setup.controlled_nodes,
        )
        print(f"\nvoltage profile written to {out}")
    return 0


def _network_overview(args: argparse.Namespace) -> int:
    """``mvmpc network --net``: what mvmpc makes of the user's net (studies.net_overview)."""
    given = [f"--{k}" for k in ("hour", "pf", "tap") if getattr(args, k) is not None]
    if given:
        raise UserError(f"{', '.join(given)} set the benchmark's operating point; with --net the "
                        "operating point is the net's own (operating_point in --config)")
    if args.out and not args.net:
        raise UserError("--out writes the overview of a net: give the net with --net")
    if args.plot:
        _out_file(args.plot, "--plot")
    if args.out:
        _out_dir(args.out)
    from mvmpc.studies.net_overview import (
        format_overview,
        net_overview,
        plot_overview,
        write_overview,
    )

    cfg = _user_net(args)
    try:
        overview = net_overview(cfg)
    except RuntimeError as exc:
        raise UserError(str(exc)) from None
    print(format_overview(overview))
    if args.plot:
        out = plot_overview(overview, cfg.net, args.plot)
        print(f"\nvoltage profile written to {out}")
    if args.out:
        files = write_overview(overview, cfg, args.out)
        print(f"\n{', '.join(p.name for p in files.values())} written to {args.out}")
    return 0


# --------------------------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------------------------


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc simulate`` sub-command's arguments."""
    sim = sub.add_parser("simulate", help="run a scenario file open loop on the plant")
    sim.add_argument("scenario", help="scenario file (YAML, see docs/scenarios.md)")
    sim.add_argument("--out", required=True, help="output folder")
    sim.add_argument("--no-progress", action="store_true", help="no progress bar")
    sim.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from mvmpc.scenarios.open_loop import run_simulate_command
    from mvmpc.scenarios.scenario_file import ScenarioError

    try:
        return run_simulate_command(args.scenario, args.out, not args.no_progress)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None


# --------------------------------------------------------------------------------------------
# reproduce
# --------------------------------------------------------------------------------------------


def _add_reproduce(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc reproduce`` sub-command's arguments."""
    rep = sub.add_parser("reproduce", help="reproduce the paper's Experiments 1 and 2")
    rep.add_argument("--out", required=True, help="output folder")
    rep.add_argument("--model", default=None, help="reuse an identified model (.npz)")
    rep.add_argument("--quick", action="store_true",
                     help="7am, 300 s, paper controller only (a smoke run)")
    rep.add_argument("--workers", type=_workers_arg, default="auto", metavar="N|auto",
                     help="local processes for the closed-loop runs (default auto: one per "
                          "idle core, serial when fewer than two are idle; the results are "
                          "the same)")
    rep.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_store_options(rep)
    rep.set_defaults(func=_cmd_reproduce)


def _early_workers(workers: int) -> None:
    """Start the workers' fork server before this process imports the study (seconds of
    pandapower, scipy and numba): its own imports then run on the other core at the same time.
    Measured with ``--workers 2`` (eight runs each way, docs/benchmarks.md): a reproduction
    that takes its model from the result store 15.4 s instead of 18.4 s (median), one that
    computes it 20.7 s instead of 21.1 s."""
    from mvmpc.studies.parallel import prestart

    prestart(workers)


def _processes(workers: int) -> str:
    return "in this process" if workers == 1 else f"on {workers} worker processes"


def _cmd_reproduce(args: argparse.Namespace) -> int:
    # --quick: one run, no worker
    workers = _resolve_workers(args.workers, 1 if args.quick else None)
    store = _store(args)
    _early_workers(workers)

    from mvmpc.identification.model import ModelFileError
    from mvmpc.studies.reproduce import ReproductionPlan, reproduce, short_plan

    if args.model:
        _benchmark_model(args.model)
    _out_dir(args.out)
    plan = short_plan() if args.quick else ReproductionPlan()
    # identification, the OPF per hour, the runs' start and each run, the held-out validation,
    # figures, two reports
    n_stages = 1 + len({s.hour for s in plan.specs()}) + 1 + len(plan.specs()) + 4
    bar = _progress_bar(n_stages, "reproduce", not args.no_progress)

    def note(label: str) -> None:
        bar.set_postfix_str(label)
        bar.update(1)

    try:
        summary = reproduce(args.out, plan=plan, model_path=args.model, progress=note,
                            workers=workers, store=store)
    except (ModelFileError, ValueError) as exc:
        bar.close()
        raise UserError(str(exc)) from None
    bar.close()
    failed = [n for n, k in summary["runs"].items() if k["status"] != "ok"]
    print(f"{len(summary['runs'])} runs in {summary['wall_s']:.1f} s "
          f"({_processes(workers)}); results in {args.out}/ "
          f"(report.md, summary.json, fig*.png, one folder per run)")
    for name in failed:
        print(f"run {name} FAILED: {summary['runs'][name]['error']}", file=sys.stderr)
    return 1 if failed else 0


# --------------------------------------------------------------------------------------------
# compare
# --------------------------------------------------------------------------------------------


def _add_compare(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc compare`` sub-command's arguments."""
    cmp_ = sub.add_parser("compare", help="the MPC against local laws and an OLTC relay")
    cmp_.add_argument("--out", required=True, help="output folder")
    cmp_.add_argument("--model", default=None, help="reuse an identified model (.npz)")
    cmp_.add_argument("--quick", action="store_true",
                      help="7am only, 200 s (a smoke run); with --net: every run compressed "
                           "to 200 s")
    cmp_.add_argument("--net", default=None, metavar="NET",
                      help=f"a net instead of the benchmark: {_NET_FORMS} (docs/networks.md)")
    cmp_.add_argument("--config", default=None, metavar="FILE.yaml",
                      help="with --net: controlled buses, DGs, band, runs (default: automatic)")
    cmp_.add_argument("--workers", type=_workers_arg, default="auto", metavar="N|auto",
                      help="local processes for the run x strategy jobs (default auto: one "
                           "per idle core, serial when fewer than two are idle; the results "
                           "are the same)")
    cmp_.add_argument("--strategies", default=None, metavar="A,B,...",
                      help="comma-separated strategies, and the words auto (the default set) "
                           "and all (every default); with --net auto leaves out the paper's "
                           "MPC variants, which need a plant identification: "
                           "--strategies auto,mpc_paper runs one too (docs/networks.md)")
    cmp_.add_argument("--candidate", default=None, metavar="STRATEGY",
                      help="the strategy the verdict is about (default: mpc if it runs, else "
                           "the best MPC variant; docs/compare.md)")
    cmp_.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_store_options(cmp_)
    cmp_.set_defaults(func=_cmd_compare)


def _cmd_compare(args: argparse.Namespace) -> int:
    window = _load_window(args.workers)
    _check_workers(args.workers)
    store = _store(args)
    workers = None
    if args.net is None and args.config is None:
        # the benchmark, no file to read first: the fork server imports beside this process's
        # imports of the study (its first job 1.4 s sooner, docs/benchmarks.md); a refused
        # --candidate or --model has then started it for nothing, and it ends with this process
        workers = _resolve_workers(args.workers, since=window)
        _early_workers(workers)
    from mvmpc.studies.compare import compare
    from mvmpc.studies.strategies import STRATEGIES

    if args.candidate is not None and args.candidate not in STRATEGIES:
        raise UserError(f"--candidate: {args.candidate!r} is not a strategy compare runs; "
                        f"choose from {', '.join(STRATEGIES)}")
    cc = _user_net(args)
    if workers is None:
        # a user's net: read (and refused, or not) before any worker starts; --workers auto
        # samples the load over the imports and the reading
        workers = _resolve_workers(args.workers, since=window)
        _early_workers(workers)
    strategies = _compare_strategies(args.strategies) if args.strategies else (
        cc.strategies if cc is not None else None)
    if cc is None:
        model = _benchmark_model(args.model) if args.model else None
    else:
        model = _benchmark_model(args.model, cc.setup, cc.net) if args.model else None
    _out_dir(args.out)
    bar = _progress_bar(None, "compare", not args.no_progress)

    def note(label: str) -> None:
        bar.set_postfix_str(label)
        bar.update(1)

    try:
        kw = {"model": model, "quick": args.quick, "progress": note, "workers": workers,
              "candidate": args.candidate, "strategies": strategies, "store": store}
        if cc is None:
            result = compare(args.out, **kw)
        else:
            result = compare(args.out, net=cc.net, setup=cc.setup, runs=cc.runs,
                             source=cc.source(), other_dgs=cc.user.spec.other_dgs, **kw)
    except ValueError as exc:
        bar.close()
        raise UserError(str(exc)) from None
    bar.close()
    print(result["statement"])
    if result.get("hint"):
        print(result["hint"])
    figs = "n18_*.png" if cc is None else "worst_*.png"
    print(f"results in {args.out}/ (compare.md, compare.csv, kpis_*.png, {figs}, report.html) "
          f"after {result['wall_s']:.0f} s ({_processes(workers)})")
    return 0


# --------------------------------------------------------------------------------------------
# day
# --------------------------------------------------------------------------------------------


def _add_day(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc day`` sub-command's arguments."""
    day = sub.add_parser("day", help="24 hours in closed loop on the quasi-static plant, "
                                     "every strategy (docs/day.md)")
    day.add_argument("--out", required=True, help="output folder")
    day.add_argument("--strategies", default=None,
                     help="comma-separated strategies (default: no_control, cosphi_p, "
                          "qu_ieee1547, mpc_paper, mpc_q_best, mpc_scheduled, ofo, mpc; with "
                          "--net: no_control, cosphi_p, qu_ieee1547, ofo, mpc, relay)")
    day.add_argument("--net", default=None, metavar="NET",
                     help="a SimBench net driven by its own year of profiles: "
                          "simbench:CODE[@CASE] (docs/day.md, 'A SimBench day')")
    day.add_argument("--config", default=None, metavar="FILE.yaml",
                     help="with --net: controlled buses, DGs, band (default: automatic, as "
                          "compare --net)")
    day.add_argument("--date", default=None, metavar="YYYY-MM-DD",
                     help="with --net: the day of the profiles to run")
    day.add_argument("--worst-day", action="store_true",
                     help="with --net: the worst day of mvmpc screen (largest violation)")
    day.add_argument("--seed", type=int, default=None,
                     help="seed of the benchmark profile's noise (default 0; not with --net)")
    day.add_argument("--hours-of-day", type=float, default=24.0,
                     help="length of the run (h, default 24)")
    day.add_argument("--start-h", type=float, default=0.0,
                     help="time of day at the start (h, default 0 = midnight)")
    day.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_store_options(day)
    day.set_defaults(func=_cmd_day)


def _net_day(args: argparse.Namespace, names: tuple[str, ...] | None, note, store):
    """``mvmpc day --net``: the SimBench day prepared (source, configuration, date, context)."""
    from mvmpc.network.io import NetworkFileError
    from mvmpc.network.sources import load_source
    from mvmpc.network.user_config import ConfigError, load_control_config
    from mvmpc.studies.day_net import parse_date, prepare_net_day

    if args.seed is not None:
        raise UserError("--seed drives the benchmark day's synthetic noise; a SimBench day "
                        "(--net) has none: leave it out")
    if bool(args.date) == bool(args.worst_day):
        raise UserError("day --net: give exactly one of --date YYYY-MM-DD or --worst-day")
    try:
        date = parse_date(args.date) if args.date else None
    except ValueError as exc:
        raise UserError(str(exc)) from None
    try:
        note("net")
        src = load_source(args.net)
        user = load_control_config(args.config, src.net)
        nd = prepare_net_day(src, user, date=date, worst_day=args.worst_day, strategies=names,
                             hours=args.hours_of_day, start_h=args.start_h, progress=note,
                             store=store)
    except (ConfigError, NetworkFileError, ValueError) as exc:
        raise UserError(str(exc)) from None
    return src, user, nd


def _cmd_day(args: argparse.Namespace) -> int:
    from mvmpc.scenarios.day_profile import DayProfileConfig
    from mvmpc.studies.day import DAY_STRATEGIES, run_days
    from mvmpc.studies.strategies import REGISTRY

    store = _store(args)  # --cache-dir and --no-cache checked before anything starts
    names = None
    if args.strategies:
        names = tuple(s.strip() for s in args.strategies.split(",") if s.strip())
        unknown = [s for s in names if s not in REGISTRY]
        if unknown or not names:
            raise UserError(f"--strategies: unknown {unknown or args.strategies!r}; choose from "
                            f"{', '.join(REGISTRY)}")
    if not args.net:
        if args.config:
            raise UserError("--config needs --net (the net it configures: simbench:CODE)")
        if args.date or args.worst_day:
            raise UserError("--date/--worst-day need --net simbench:CODE (the benchmark's day "
                            "is a synthetic profile, not a calendar day)")
        try:
            cfg = DayProfileConfig(seed=0 if args.seed is None else args.seed,
                                   hours=args.hours_of_day, start_h=args.start_h)
        except ValueError as exc:
            raise UserError(f"--seed/--hours-of-day/--start-h: {exc}") from None
    _out_dir(args.out)
    bar = _progress_bar(None, "day", not args.no_progress)

    def note(label: str) -> None:
        bar.set_postfix_str(label)
        bar.update(1)

    try:
        if args.net:
            src, user, nd = _net_day(args, names, note, store)
            bar.write(f"mvmpc day: {nd.date.isoformat()} ({nd.date_rule})")
            from mvmpc.studies.day_net import run_net_days

            result = run_net_days(args.out, nd, source=src, user=user, progress=note)
        else:
            result = run_days(args.out, names or DAY_STRATEGIES, cfg, progress=note,
                              store=store)
    except ValueError as exc:
        bar.close()
        raise UserError(str(exc)) from None
    except UserError:
        bar.close()
        raise
    bar.close()
    try:
        from mvmpc.report.html import write_html_report

        write_html_report(args.out)
    except Exception as exc:  # the results are written; a failed page is reported, not fatal
        print(f"mvmpc day: report.html not written: {type(exc).__name__}: {exc}",
              file=sys.stderr)
    for r in result["rows"]:
        print(f"{r['strategy']:<14s} {r['status']:<6s} outside {r['time_outside_s']:7.0f} s  "
              f"violation {r['violation_energy_pus']:9.3f} p.u.s  V {r['v_min_pu']:.4f}-"
              f"{r['v_max_pu']:.4f}  taps {r['tap_operations']:3d}  "
              f"wall {r['wall_s']:5.1f} s")
    for name, f in result["failures"].items():
        print(f"{name} FAILED: {f.get('error')}", file=sys.stderr)
    print(f"results in {args.out}/ (day_kpis.csv, day.json, day.png, report.html, one folder "
          f"per strategy) after {result['wall_s']:.0f} s")
    return 1 if result["status"] != "complete" else 0


# --------------------------------------------------------------------------------------------
# screen
# --------------------------------------------------------------------------------------------


def _add_screen(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc screen`` sub-command's arguments."""
    scr = sub.add_parser("screen", help="a year of the net's 15-min profiles as power flows: "
                                        "the days and hours that matter (docs/networks.md)")
    scr.add_argument("--net", required=True, metavar="NET",
                     help="a net with a year of profiles: simbench:CODE[@CASE] (or a SimBench "
                          "net saved as JSON)")
    scr.add_argument("--config", default=None, metavar="FILE.yaml",
                     help="its band_pu is the voltage band (default [0.9, 1.1] p.u.)")
    scr.add_argument("--out", default=None, help="folder for screen.md, screen_days.csv, "
                                                 "screen_steps.parquet, screen.png, screen.json")
    scr.add_argument("--top", type=int, default=10, help="rows per ranking (default 10)")
    scr.set_defaults(func=_cmd_screen)


def _cmd_screen(args: argparse.Namespace) -> int:
    from mvmpc.network.io import NetworkFileError
    from mvmpc.network.sources import load_source
    from mvmpc.network.user_config import ConfigError, load_control_config
    from mvmpc.scenarios.simbench_profiles import ProfileError, simbench_year
    from mvmpc.studies.screen import DEFAULT_BAND, screen_markdown, screen_profiles, write_screen

    if args.top < 1:
        raise UserError(f"--top must be an integer >= 1, got {args.top}")
    if args.out:
        _out_dir(args.out)
    band, rule = DEFAULT_BAND, "default [0.9, 1.1] p.u."
    try:
        src = load_source(args.net)
        if args.config:  # the whole file is checked against the net; the band is what is used
            band = tuple(load_control_config(args.config, src.net).spec.band_pu)
            rule = f"band_pu of {args.config}"
        year = simbench_year(src.raw, case=src.spec.case, label=args.net)
    except (ConfigError, NetworkFileError, ProfileError) as exc:
        raise UserError(str(exc)) from None
    res = screen_profiles(src.net, year, band=band, band_rule=rule, label=args.net)
    print(screen_markdown(res, args.top))
    if args.out:
        write_screen(res, args.out, args.top, extra={"source": src.record()})
        print(f"results in {args.out}/ (screen.md, screen_days.csv, screen_steps.parquet, "
              f"screen.png, screen.json)")
    return 0


# --------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------


def _add_report(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc report`` sub-command's arguments."""
    rpt = sub.add_parser("report", help="write DIR/report.html (self-contained, opens offline)")
    rpt.add_argument("dir", help="output folder of reproduce, compare, simulate, day or sweep")
    rpt.add_argument("--instant", type=float, default=None,
                     help="time (s) at which the network diagram is coloured (default: the end)")
    rpt.set_defaults(func=_cmd_report)


def _cmd_report(args: argparse.Namespace) -> int:
    from mvmpc.report.html import write_html_report

    try:
        path = write_html_report(args.dir, instant_s=args.instant)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {path}")
    return 0


# --------------------------------------------------------------------------------------------
# summarize
# --------------------------------------------------------------------------------------------


def _add_summarize(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc summarize`` sub-command's arguments."""
    smz = sub.add_parser("summarize", help="one table of several comparisons (the README's "
                                           "'What the comparison shows')")
    smz.add_argument("folders", nargs="+", metavar="NAME=DIR",
                     help="a label and the output folder of a compare run")
    smz.add_argument("--readme", default=None, metavar="FILE.md",
                     help="write the table between the file's mvmpc summarize markers")
    smz.set_defaults(func=_cmd_summarize)


def _cmd_summarize(args: argparse.Namespace) -> int:
    from mvmpc.studies.compare_summary import summary_markdown, update_readme

    folders = {}
    for item in args.folders:
        label, sep, folder = item.partition("=")
        if not sep or not label or not folder:
            raise UserError(f"summarize: {item!r} is not NAME=DIR (e.g. benchmark=results/compare)")
        folders[label] = folder
    try:
        if args.readme:
            changed = update_readme(args.readme, folders)
            print(f"{'updated' if changed else 'unchanged'}: {args.readme}")
        else:
            print(summary_markdown(folders), end="")
    except (OSError, ValueError) as exc:
        raise UserError(str(exc)) from None
    return 0


# --------------------------------------------------------------------------------------------
# sweep
# --------------------------------------------------------------------------------------------


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc sweep`` sub-command's arguments."""
    swp = sub.add_parser("sweep", help="many closed-loop scenarios in parallel (Dask)")
    swp.add_argument("spec", help="sweep file (YAML, see docs/sweeps.md)")
    swp.add_argument("--out", required=True, help="sweep folder (re-runs skip finished runs)")
    swp.add_argument("--net", default=None, metavar="NET",
                     help=f"a user's net instead of the benchmark: {_NET_FORMS} (replaces the "
                          "file's net: and config:; docs/sweeps.md)")
    swp.add_argument("--config", default=None, metavar="FILE.yaml",
                     help="the net's control configuration (default: the automatic choices of "
                          "compare --net; replaces the file's config:)")
    swp.add_argument("--workers", type=int, default=None,
                     help="worker processes of the local Dask cluster (default: the cores)")
    swp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="use the Dask scheduler at ADDRESS instead of a local cluster")
    swp.add_argument("--connect-timeout", type=float, default=20.0, metavar="S",
                     help="--scheduler: give up if no scheduler answers within S seconds "
                          "(default 20)")
    swp.add_argument("--force", action="store_true",
                     help="run every scenario again and re-identify the models")
    swp.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_store_options(swp)
    swp.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from mvmpc.studies.sweep import sweep
    from mvmpc.studies.sweep_spec import SweepSpecError, load_sweep_spec

    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be an integer >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        raise UserError("--workers and --scheduler exclude each other (the cluster at "
                        "--scheduler brings its own workers)")
    if not (args.connect_timeout > 0 and args.connect_timeout < float("inf")):
        raise UserError(f"--connect-timeout must be a number of seconds > 0, "
                        f"got {args.connect_timeout:g}")
    try:
        spec = load_sweep_spec(args.spec, user_net=bool(args.net))
    except SweepSpecError as exc:
        raise UserError(str(exc)) from None
    if args.config and not args.net and spec.net is None:
        raise UserError("--config needs a user's net: --net FILE.json, simbench:CODE or "
                        "pandapower:NAME (or net: in the sweep file)")
    store = _store(args)
    fresh = not Path(args.out).exists()
    _out_dir(args.out)
    try:  # a net, configuration or name error is a ValueError of one line
        res = sweep(args.spec, args.out, scheduler=args.scheduler, n_workers=args.workers,
                    force=args.force, progress=not args.no_progress,
                    connect_timeout_s=args.connect_timeout, net=args.net, config=args.config,
                    note=lambda label: print(f"sweep: {label}", file=sys.stderr),
                    store=store)
    except ValueError as exc:
        if fresh:  # a folder made for a sweep that could not start: leave nothing behind
            with contextlib.suppress(OSError):
                Path(args.out).rmdir()
        raise UserError(str(exc)) from None
    except KeyboardInterrupt:
        print(f"mvmpc: sweep interrupted; finished runs are kept in {args.out}/ "
              "(kpis.parquet, runs/); run the same command again to finish", file=sys.stderr)
        return 130
    c = res.counts
    print(f"{c['scenarios']} scenarios: {c['ok']} ok, {c['failed']} failed (plant), "
          f"{c['error']} errors; {c['skipped']} already done, {c['submitted']} run in "
          f"{res.timings['total_s']:.0f} s; results in {args.out}/ (kpis.parquet, sweep.json, "
          "report.html)")
    return 1 if c["error"] else 0


# --------------------------------------------------------------------------------------------
# identify
# --------------------------------------------------------------------------------------------


def _add_identify(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc identify`` sub-command's arguments."""
    ide = sub.add_parser("identify", help="identify the impulse-response model on the plant")
    ide.add_argument("--hour", default=None, choices=["1am", "7am", "1pm", "7pm"],
                     help="benchmark operating point (default 7am)")
    ide.add_argument("--net", default=None, metavar="NET",
                     help=f"a net instead of the benchmark: {_NET_FORMS} (docs/networks.md)")
    ide.add_argument("--config", default=None, metavar="FILE.yaml",
                     help="with --net: controlled buses, DGs, T, M (default: automatic)")
    ide.add_argument("--method", default="step", choices=["step", "fir"])
    ide.add_argument("--out", required=True, help="model file to write (.npz)")
    ide.add_argument("--no-validate", action="store_true", help="skip the held-out experiment")
    ide.set_defaults(func=_cmd_identify)


def _cmd_identify(args: argparse.Namespace) -> int:
    from mvmpc.identification.run import identify_benchmark, identify_on_net

    cc = _user_net(args)
    if cc is not None and args.hour is not None:
        raise UserError("--hour is for the benchmark; a --net has one operating point (the net "
                        "as given)")
    hour = args.hour or "7am"
    _out_file(args.out, "--out")
    try:
        if cc is None:
            res = identify_benchmark(hour, method=args.method, validate=not args.no_validate)
        else:
            hour = "base"
            res = identify_on_net(cc.net, hour, method=args.method, setup=cc.setup,
                                  validate=not args.no_validate)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    path = res.model.save(args.out)
    print(f"{res.model.method} model at {hour}: M = {res.model.M}, T = "
          f"{res.model.sampling_time_s} s, {res.model.ny} outputs, {res.model.nu} inputs, "
          f"{res.model.nd} measured disturbances ({res.wall_s:.1f} s) -> {path}")
    if res.validation is not None:
        print("held-out random-binary experiment (fit = 1 - NRMSE, VAF):")
        for node, v in res.validation.summary().items():
            print(f"  {node:5s}  fit {v['nrmse']:.3f}   VAF {v['vaf']:.3f}")
    return 0
