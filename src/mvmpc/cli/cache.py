"""The result store on the command line: ``--cache-dir`` / ``--no-cache`` of ``reproduce``,
``compare``, ``day`` and ``sweep``, and ``mvmpc cache`` (what the store holds; ``--clear``,
``--prune``).
See :mod:`mvmpc.studies.result_store`."""

from __future__ import annotations

import argparse

from mvmpc.cli.checks import UserError


def _add_store_options(p: argparse.ArgumentParser) -> None:
    """``--cache-dir`` / ``--no-cache``: the identified models and OPF references kept on disk
    between runs."""
    p.add_argument("--cache-dir", metavar="DIR", default=None,
                   help="keep identified models and OPF references here between runs, keyed "
                        "by the content of net, settings and mvmpc's code (default: "
                        "$MVMPC_CACHE_DIR, else ~/.cache/mvmpc)")
    p.add_argument("--no-cache", action="store_true",
                   help="compute the identification and the OPFs again; keep nothing on disk")


def _store(args: argparse.Namespace):
    """The :class:`~mvmpc.studies.result_store.ResultStore` the options ask for, or None."""
    from mvmpc.studies.result_store import ResultStore, default_store_dir

    if args.no_cache:
        if args.cache_dir is not None:
            raise UserError("--cache-dir and --no-cache contradict each other")
        return None
    return ResultStore(args.cache_dir if args.cache_dir is not None else default_store_dir())


def _add_cache(sub: argparse._SubParsersAction) -> None:
    """The ``mvmpc cache`` sub-command's arguments."""
    c = sub.add_parser("cache", help="what the result store holds (identified models, OPF "
                                     "references kept between runs); --clear empties it, "
                                     "--prune removes what this mvmpc cannot use")
    c.add_argument("--cache-dir", metavar="DIR", default=None,
                   help="the store (default: $MVMPC_CACHE_DIR, else ~/.cache/mvmpc)")
    what = c.add_mutually_exclusive_group()
    what.add_argument("--clear", action="store_true",
                      help="remove every entry (only the store's own files)")
    what.add_argument("--prune", action="store_true",
                      help="remove the entries no run of this mvmpc can use (computed by other "
                           "versions of its code or of the numerical packages, or unreadable)")
    c.set_defaults(func=_cmd_cache, no_cache=False)


def _cmd_cache(args: argparse.Namespace) -> int:
    store = _store(args)
    if args.clear or args.prune:
        n = store.clear() if args.clear else store.prune()
        print(f"{store.root}: {n} entries removed")
        return 0
    entries = store.entries()
    if not entries:
        print(f"{store.root}: empty")
        return 0
    print(f"{store.root}:")
    for kind, (n, size) in entries.items():
        print(f"  {kind:16s} {n:5d} entries {size / 1e3:10.1f} kB")
    stale = len(store.stale_entries())
    if stale:
        print(f"  {stale} of them from other versions of mvmpc or its packages, or unreadable "
              "(--prune removes them)")
    return 0
