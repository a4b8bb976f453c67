"""The ``mvmpc`` command line.

User errors (bad files, unknown names, values out of range) print one clear line and exit with
status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from mvmpc import __version__


class UserError(Exception):
    """An error caused by the user's input; printed without a traceback."""


def _cmd_network(args: argparse.Namespace) -> int:
    from mvmpc.conventions import q_from_pf
    from mvmpc.network import benchmark_net, control_setup
    from mvmpc.network.summary import run_steady_state

    setup = control_setup()
    try:
        net = benchmark_net(args.hour, tap_pos=args.tap)
    except ValueError as exc:
        raise UserError(str(exc)) from None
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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``mvmpc`` command."""
    p = argparse.ArgumentParser(
        prog="mvmpc", description="Model predictive voltage control of MV networks with DG."
    )
    p.add_argument("--version", action="version", version=f"mvmpc {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    net = sub.add_parser("network", help="steady state of the paper's benchmark network")
    net.add_argument("--hour", default="7am", choices=["1am", "7am", "1pm", "7pm"])
    net.add_argument("--pf", type=float, default=None,
                     help="absorbing power factor of the manipulated DGs (default: unity)")
    net.add_argument("--tap", type=int, default=None, help="OLTC position (default -3)")
    net.add_argument("--plot", metavar="FILE.png", default=None, help="save a voltage profile")
    net.set_defaults(func=_cmd_network)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mvmpc`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except UserError as exc:
        print(f"mvmpc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
