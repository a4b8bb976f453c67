"""The ``mvmpc`` command line: its parser and entry point (:func:`main`).

User errors (bad files, unknown names, values out of range) print one clear line and exit with
status 2; no traceback (:mod:`mvmpc.cli.checks`). The sub-commands are in
:mod:`mvmpc.cli.commands`, for ``mvmpc bench`` in :mod:`mvmpc.cli.bench`, for ``mvmpc cache``
(and the studies' ``--cache-dir`` / ``--no-cache``) in :mod:`mvmpc.cli.cache`.
"""

from __future__ import annotations

import argparse
import gc
import sys
from collections.abc import Callable, Sequence

from mvmpc import __version__
from mvmpc.cli.bench import _add_bench
from mvmpc.cli.cache import _add_cache
from mvmpc.cli.checks import UserError, _Parser
from mvmpc.cli.commands import (
    _add_compare,
    _add_day,
    _add_identify,
    _add_network,
    _add_report,
    _add_reproduce,
    _add_screen,
    _add_simulate,
    _add_summarize,
    _add_sweep,
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``mvmpc`` command."""
    p = _Parser(
        prog="mvmpc", description="Model predictive voltage control of MV networks with DG."
    )
    p.add_argument("--version", action="version", version=f"mvmpc {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    _add_network(sub)
    _add_simulate(sub)
    _add_reproduce(sub)
    _add_compare(sub)
    _add_day(sub)
    _add_screen(sub)
    _add_report(sub)
    _add_summarize(sub)
    _add_sweep(sub)
    _add_identify(sub)
    _add_cache(sub)
    _add_bench(sub)
    return p


def run() -> None:
    """Entry point of the ``mvmpc`` console script and of ``python -m mvmpc``: :func:`main` on
    the command line's arguments, then exit with its status.

    Before exiting, every object is frozen (:func:`gc.freeze`), so the interpreter's last
    garbage collections skip them: they took 0.5 s after an import of pandapower alone and
    0.9-1.3 s after a reproduction, with the command's work done (its files are written and
    closed by then, and the handlers registered with :mod:`atexit` still run).
    """
    code = main()
    gc.freeze()
    sys.exit(code)


def main(argv: Sequence[str] | None = None) -> int:
    """The ``mvmpc`` command on ``argv`` (default: the command line's arguments); returns the
    exit status (2 for a user error, printed in one line)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        func: Callable[[argparse.Namespace], int] = args.func
        return func(args)
    except UserError as exc:
        print(f"mvmpc: error: {exc}", file=sys.stderr)
        return 2
