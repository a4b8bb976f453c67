"""The user's input checked for the ``mvmpc`` command line: :class:`UserError` (printed in one
line, exit status 2, no traceback), the parser that turns usage errors into it, and the checks
several sub-commands share (output paths, ``--workers``, ``--model``, ``--net`` / ``--config``,
``--strategies``) and their progress bar.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the studies' imports stay out of the command line's start-up
    from mvmpc.studies.parallel import LoadWindow


class UserError(Exception):
    """An error caused by the user's input; printed without a traceback."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors become :class:`UserError` (one line, exit 2)."""

    def error(self, message: str):  # type: ignore[override]
        cmd = self.prog.removeprefix("mvmpc").strip()
        raise UserError(f"{cmd + ': ' if cmd else ''}{message} (see {self.prog} --help)")


def _out_dir(path: str, what: str = "--out") -> None:
    """Create an output folder, or raise UserError naming it."""
    from pathlib import Path

    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{what} {path}: cannot create the output folder: "
                        f"{exc.strerror or type(exc).__name__}") from None


def _out_file(path: str, what: str) -> None:
    """Check that a file can be written at ``path`` (its folder exists), or raise UserError."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        raise UserError(f"{what} {path}: is a folder; give a file name")
    if not p.parent.is_dir():
        raise UserError(f"{what} {path}: the folder {str(p.parent)!r} does not exist")


def _benchmark_model(path: str, setup=None, net=None):
    """Load ``--model`` and check it fits the benchmark and the paper's MPC; UserError if not.

    With ``setup`` and ``net`` (a user's net, ``--net``/``--config``) the model is checked
    against those instead: their controlled buses, manipulated DGs, T, N and measured DGs.

    The model must be an mvmpc model file, identified on the benchmark network with the
    controller's sampling time (T = 2 s), for the controlled nodes and manipulated DGs of the
    benchmark (in order), with measured disturbances ``p_mw:<DG>`` / ``q_mvar:<DG>`` of its DGs,
    and at least as many coefficients (M) as the prediction horizon (N = 10).
    """
    from mvmpc.control.mpc import MPCConfig
    from mvmpc.control.mpc_controller import MPCController
    from mvmpc.identification.model import (
        ImpulseResponseModel,
        ModelCompatibilityError,
        ModelFileError,
    )
    from mvmpc.identification.run import network_label
    from mvmpc.network import benchmark_net, control_setup

    try:
        model = ImpulseResponseModel.load(path)
    except ModelFileError as exc:
        raise UserError(str(exc)) from None
    user = setup is not None
    setup = setup or control_setup()
    net = net if net is not None else benchmark_net("7am")
    what = "this net's MPC (--net/--config)" if user else "the benchmark's MPC"
    where = f"model file {path!r}"
    try:
        model.check_compatible(
            output_names=setup.controlled_nodes,
            input_names=tuple(f"{MPCController.input_prefix}:{d}" for d in setup.manipulated_dgs),
            sampling_time_s=setup.sampling_time_s,
            network=network_label(net),
        )
    except ModelCompatibilityError as exc:
        raise UserError(f"{where}: {exc} ({what} needs T = "
                        f"{setup.sampling_time_s:g} s on {network_label(net)!r})") from None
    horizon = setup.prediction_horizon if user else MPCConfig().prediction_horizon
    if model.M < horizon:
        raise UserError(f"{where}: M = {model.M} impulse-response coefficients; the paper's MPC "
                        f"needs M >= the prediction horizon N = {horizon}")
    dgs = list(setup.measured_disturbance_dgs) if user else [str(n) for n in net.sgen.name]
    for name in model.disturbance_names:
        kind, _, dg = name.partition(":")
        if kind not in ("p_mw", "q_mvar") or dg not in dgs:
            raise UserError(f"{where}: disturbance_names: unsupported channel {name!r}; allowed: "
                            f"p_mw:<DG> or q_mvar:<DG> with DG one of {', '.join(dgs)}")
    return model


def _progress_bar(total: int | None, desc: str, enabled: bool = True):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="stage", leave=True, dynamic_ncols=True,
                disable=not enabled)


def _user_net(args: argparse.Namespace):
    """``--net`` / ``--config`` as a CompareConfig, None for the benchmark; UserError if bad."""
    if args.config and not args.net:
        raise UserError("--config needs --net (the net it configures: FILE.json, simbench:CODE "
                        "or pandapower:NAME)")
    if not args.net:
        return None
    from mvmpc.network.io import NetworkFileError
    from mvmpc.network.user_config import ConfigError
    from mvmpc.studies.compare_config import load_compare_config

    try:
        return load_compare_config(args.config, args.net)
    except (ConfigError, NetworkFileError) as exc:
        raise UserError(str(exc)) from None


def _check_workers(workers: int | str) -> None:
    if workers != "auto" and (not isinstance(workers, int) or workers < 1):
        raise UserError(f"--workers must be an integer >= 1 or auto, got {workers}")


def _workers_arg(text: str) -> int | str:
    """``--workers``: ``auto`` or an integer (checked by :func:`_check_workers`)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be an integer >= 1 or auto, got {text!r}") from None


def _load_window(workers: int | str) -> LoadWindow | None:
    """For ``--workers auto``, a :class:`~mvmpc.studies.parallel.LoadWindow` opened now, which
    :func:`_resolve_workers` closes: the command's start-up work in between is the load
    sample; None for a given number."""
    if workers != "auto":
        return None
    from mvmpc.studies.parallel import LoadWindow

    return LoadWindow.start()


def _resolve_workers(workers: int | str, n_jobs: int | None = None,
                     since: LoadWindow | None = None) -> int:
    """The number of worker processes: ``workers`` itself, or for ``auto`` one per idle core
    (:func:`mvmpc.studies.parallel.auto_workers`, the load sampled since the window ``since``,
    :func:`_load_window`; default: from now); either way no more than ``n_jobs`` (None: no job
    limit, as in every full reproduction and comparison), so a one-job study starts none."""
    _check_workers(workers)
    if workers != "auto":
        return int(workers) if n_jobs is None else min(int(workers), max(1, int(n_jobs)))
    from mvmpc.studies.parallel import auto_workers

    return auto_workers(n_jobs, since=since)


def _compare_strategies(text: str) -> list[str]:
    """``--strategies`` of compare: registry names and the words auto / all; UserError if
    unknown."""
    from mvmpc.studies.compare import STRATEGY_GROUPS
    from mvmpc.studies.strategies import REGISTRY

    names = [s.strip() for s in text.split(",") if s.strip()]
    known = list(STRATEGY_GROUPS) + list(REGISTRY)
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise UserError(f"--strategies: unknown {', '.join(unknown) or repr(text)}; choose from "
                        f"{', '.join(known)}")
    return names


#: The forms of a ``--net`` argument (:func:`mvmpc.network.sources.load_source`), for the help.
_NET_FORMS = "FILE.json, simbench:CODE or pandapower:NAME, with @CASE / :subK"
