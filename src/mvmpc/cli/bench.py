"""``mvmpc bench``: its arguments and the speed benchmarks it runs and prints
(:mod:`mvmpc.bench`).
"""

from __future__ import annotations

import argparse
import sys

from mvmpc.cli.checks import UserError, _check_workers, _compare_strategies, _out_file


def _add_bench(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc bench`` sub-command's arguments."""
    ben = sub.add_parser("bench", help="speed benchmarks against named baselines")
    ben.add_argument("what", choices=["plant", "control", "scale", "sweep", "day", "screen",
                                      "parallel", "reproduce", "net"])
    ben.add_argument("--hours", type=float, default=24.0, help="day: length of the day (h)")
    ben.add_argument("--sizes", default="2,8,32,80",
                     help="scale: feeder counts of the replicated benchmark (even numbers)")
    ben.add_argument("--plot", default=None, help="scale: log-log plot file (.png)")
    ben.add_argument("--json", default=None, help="also write the figures to this JSON file")
    ben.add_argument("--repeats", type=int, default=1, help="plant: repetitions (median)")
    ben.add_argument("--no-andes", action="store_true", help="plant: skip the ANDES baseline")
    ben.add_argument("--steps", type=int, default=600, help="control: MPC steps to time")
    ben.add_argument("--quick", action="store_true",
                     help="parallel: 200-s comparison at 7am and a four-run reproduction; "
                          "net: compare --quick (every run 200 s)")
    ben.add_argument("--net", default=None, metavar="NET",
                     help="net: the net compare runs on, timed by stage (FILE.json, "
                          "simbench:CODE, pandapower:NAME)")
    ben.add_argument("--config", default=None, metavar="FILE.yaml",
                     help="net: its configuration (default: automatic)")
    ben.add_argument("--strategies", default=None, metavar="A,B,...",
                     help="net: as compare --strategies (default: the configuration's, else "
                          "auto)")
    ben.add_argument("--workers", type=int, default=1,
                     help="reproduce: worker processes of each timed reproduction")
    ben.add_argument("--samples", type=int, default=12,
                     help="sweep: Monte Carlo samples (x 2 strategies) per mode")
    ben.add_argument("--cvxpy-solver", default="CLARABEL",
                     help="control: solver behind the cvxpy baseline (CLARABEL is accurate here; "
                          "OSQP is faster but inaccurate at these tolerances)")
    ben.set_defaults(func=_cmd_bench)


def _cmd_bench(args: argparse.Namespace) -> int:
    import json

    if args.json:
        _out_file(args.json, "--json")
    if args.repeats < 1:
        raise UserError(f"--repeats must be an integer >= 1, got {args.repeats}")
    if args.steps < 1:
        raise UserError(f"--steps must be an integer >= 1, got {args.steps}")
    if args.what == "screen":
        from mvmpc.bench.screen import bench_screen, format_bench_screen

        result = bench_screen()
        print(format_bench_screen(result))
    elif args.what == "day":
        from mvmpc.bench.day import bench_day, format_bench_day

        if not 0 < args.hours <= 48:
            raise UserError(f"--hours must be in (0, 48], got {args.hours}")
        result = bench_day(hours=args.hours,
                           progress=lambda label: print(f"bench day: {label}", file=sys.stderr))
        print(format_bench_day(result))
    elif args.what == "sweep":
        from mvmpc.bench.sweep import bench_sweep, format_bench_sweep

        if args.samples < 1:
            raise UserError(f"--samples must be an integer >= 1, got {args.samples}")
        result = bench_sweep(n_samples=args.samples)
        print(format_bench_sweep(result))
    elif args.what == "net":
        from mvmpc.bench.compare_net import bench_compare_net, format_bench_compare_net

        if not args.net:
            raise UserError("bench net needs --net NET (FILE.json, simbench:CODE or "
                            "pandapower:NAME)")
        from mvmpc.network.io import NetworkFileError
        from mvmpc.network.user_config import ConfigError

        try:
            result = bench_compare_net(
                args.net, quick=args.quick, config=args.config,
                strategies=_compare_strategies(args.strategies) if args.strategies else None,
                progress=lambda label: print(f"bench net: {label}", file=sys.stderr))
        except (ConfigError, NetworkFileError) as exc:
            raise UserError(str(exc)) from None
        print(format_bench_compare_net(result))
    elif args.what == "parallel":
        from mvmpc.bench.parallel import bench_parallel, format_bench_parallel

        result = bench_parallel(quick=args.quick, progress=lambda label: print(
            f"bench parallel: {label}", file=sys.stderr))
        print(format_bench_parallel(result))
    elif args.what == "scale":
        from mvmpc.bench.scale import bench_scale, format_bench_scale, plot_bench_scale

        sizes = tuple(int(x) for x in args.sizes.split(","))
        if any(n < 2 or n % 2 for n in sizes):
            raise UserError(f"--sizes must be even feeder counts >= 2, got {args.sizes}")
        result = bench_scale(sizes=sizes)
        print(format_bench_scale(result))
        if args.plot:
            print(f"log-log plot written to {plot_bench_scale(result, args.plot)}")
    elif args.what == "reproduce":
        from mvmpc.bench.reproduce import bench_reproduce, format_bench_reproduce

        _check_workers(args.workers)
        result = bench_reproduce(
            workers=args.workers,
            progress=lambda label: print(f"bench reproduce: {label}", file=sys.stderr))
        print(format_bench_reproduce(result))
    elif args.what == "plant":
        from mvmpc.bench.plant import bench_plant, format_bench_plant

        result = bench_plant(include_andes=not args.no_andes, repeats=args.repeats,
                             progress=True)
        print(format_bench_plant(result))
    else:
        result = _bench_control(args)
    if args.json:
        from pathlib import Path

        Path(args.json).write_text(json.dumps(result, indent=2, default=str))
        print(f"figures written to {args.json}")
    return 0


def _bench_control(args: argparse.Namespace) -> dict:
    """``bench control``: one MPC step of the paper's size against the cvxpy baseline, then one
    step of each compared controller; printed, and returned for ``--json``."""
    from mvmpc.bench.control import bench_control

    result = bench_control(n_steps=args.steps, cvxpy_solver=args.cvxpy_solver)
    print("One MPC step (prediction + QP + OLTC logic), paper size "
          f"(ny={result['sizes']['ny']}, nu={result['sizes']['nu']}, "
          f"nd={result['sizes']['nd']}, M={result['sizes']['M']}, N={result['sizes']['N']}, "
          f"Nu={result['sizes']['Nu']}), {result['n_steps']} closed-loop steps:")
    print(f"  mvmpc (DAQP, condensed QP updated in place): median "
          f"{1e6 * result['step_median_s']:.1f} us, p95 {1e6 * result['step_p95_s']:.1f} us "
          f"(QP alone {1e6 * result['qp_median_s']:.1f} us)")
    if result.get("cvxpy_available"):
        print(f"  cvxpy ({result['cvxpy_solver']}), same QPs: median "
              f"{1e6 * result['cvxpy_median_s']:.1f} us -> ratio "
              f"{result['ratio_median']:.1f}x the whole mvmpc step, "
              f"{result['ratio_qp_median']:.0f}x its QP; max |dx| "
              f"{result['cvxpy_max_abs_dx']:.1e}")
    else:
        print("  cvxpy not installed (pip install -e '.[bench]'): no baseline ratio")
    from mvmpc.bench.controllers import bench_controllers, format_table

    print("\nOne step of the compared controllers, Experiment 1 at 7am (800 s) on the "
          "quasi-static plant, as `mvmpc compare` builds them:")
    ctl = bench_controllers()
    print(format_table(ctl))
    return {"paper_size_random_model": result, "controllers": ctl}
