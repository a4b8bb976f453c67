"""A sweep on a user's net: ``mvmpc sweep SPEC.yaml --net NET [--config FILE.yaml]``.

:func:`prepare_sweep_net` reads the net (any ``--net`` source of
:mod:`mvmpc.network.sources`: ``FILE.json``, ``simbench:CODE``, ``pandapower:NAME``, with
``@CASE`` / ``:subK``), applies the same control set-up ``mvmpc compare --net`` uses (the
automatic choices of :func:`mvmpc.network.user_config.load_control_config`, or ``--config``),
checks the sweep's operating points and element names against the net, resolves its ``auto``
words and builds the net of every operating point. :func:`mvmpc.studies.sweep.sweep` runs the
scenarios on those nets with the benchmark sweep's files, KPI names and report.

Rules (``docs/sweeps.md``, "On your own net")
---------------------------------------------
* **Which net**: ``--net`` replaces the file's ``net:`` *and* its ``config:`` (a configuration
  names the elements of the net it was written for); ``--config`` replaces the file's
  ``config:``. A relative ``FILE.json`` or configuration in the file is relative to the file's
  folder; on the command line, to the working directory.
* **Operating points** (:data:`OP_RULE`): ``base`` is the net as loaded; on a net with SimBench
  study cases (``net.loadcases``) a case's name (``hL``, ``n1``, ``hW``, ``hPV``, ``lW``, ``lPV``)
  is the base net with that case's factors (the rule of ``@CASE``,
  :func:`mvmpc.network.prepare.study_case_factors`). A source already given with ``@CASE`` offers
  ``base`` only (factors would compound). The benchmark's hours are refused. The control set-up
  is chosen once, on ``base``, and used at every operating point.
* **Names**: ``dg`` and ``load`` name the net's sgens and loads; ``dg: auto`` is every
  manipulated DG of the set-up, ``load: auto`` the
  :data:`~mvmpc.studies.sweep_spec.AUTO_LOADS` largest loads by P on ``base``.
* **Strategies**: ``auto`` is the default set of ``compare --net``: the sweep's strategies that
  need no plant identification (and, without an OLTC, no relay). The identified-model MPC
  variants (``mpc_paper``, ``mpc_exact``, ``mpc_q*``, ...) run when named: their model is
  identified once, on the plant at ``base`` (step method, as ``compare --net``), and reused for
  every operating point. ``mpc_scheduled`` (the benchmark's four hours) and the relay without an
  OLTC are refused with the reason.
* **KPIs**: as ``compare --net``: voltages assessed on the net's MV buses (slack excluded), the
  band of the set-up; the same KPI columns as the benchmark sweep (``n18_*`` are NaN: a user's net
  has no bus N18).
* **Ids**: the scenario ids include :attr:`SweepNet.key` (the source and the configuration), so
  one folder never mixes results of two nets; the model files are named with it too.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mvmpc.network.net_copy import copy_net
from mvmpc.studies.sweep_spec import (
    UNAVAILABLE,
    SweepNames,
    SweepSpec,
    SweepSpecError,
    check_on_net,
    resolve_spec,
)

__all__ = ["NET_OP", "OP_RULE", "SweepNet", "net_operating_points", "prepare_sweep_net"]

NET_OP = "base"
"""The operating point of a user's net as loaded."""

OP_RULE = (
    "base: the net as loaded (with the source's @CASE and the configuration's operating_point, if "
    "any); a SimBench study case name (net.loadcases): the base net with the loads' P and Q times "
    "pload and qload, the sgens' P and Q times the case's factor by type (Wind_p, PV_p, RES_p) "
    "and the external grid at Slack_vm (mvmpc.network.prepare.study_case_factors, the rule of "
    "@CASE); a source given with @CASE offers base only; the control set-up is chosen on base and "
    "used at every operating point"
)
"""What an operating point is on a user's net (recorded in ``sweep.json``)."""

_SOURCE_PREFIX = re.compile(r"^(simbench|pandapower):", re.IGNORECASE)


@dataclass(frozen=True, eq=False)
class SweepNet:
    """A user's net prepared for a sweep.

    Attributes
    ----------
    text : str
        The ``--net`` argument (as resolved).
    user : UserConfig
        The control configuration applied to the net (set-up, prepared net, automatic choices).
    nets : dict
        Operating point -> the pandapower net of that point.
    names : SweepNames
        What the spec was checked against.
    key : str
        12 hex digits of the sha256 of the source record and the configuration (enters the
        scenario ids and the model file names).
    assessed : tuple of str
        Buses whose voltages the KPIs assess (MV, slack excluded).
    recorded : tuple of str
        Buses the runs record (assessed, controlled, DG terminals, busbars).
    oltc : OLTCInfo or tuple of OLTCInfo
        What :func:`~mvmpc.studies.strategies.build_context` takes.
    unavailable : dict
        Need -> why the net cannot meet it.
    strategy_rule : str
        How the strategies were chosen.
    left_out : dict
        Strategies of the default set ``auto`` left out, with the reason.
    """

    text: str
    user: Any
    nets: dict[str, Any]
    names: SweepNames
    key: str
    assessed: tuple[str, ...]
    recorded: tuple[str, ...]
    oltc: Any
    unavailable: dict[str, str] = field(default_factory=dict)
    strategy_rule: str = ""
    left_out: dict[str, str] = field(default_factory=dict)

    @property
    def setup(self) -> Any:
        """The control set-up (the same at every operating point)."""
        return self.user.setup

    def record(self) -> dict[str, Any]:
        """What ``sweep.json`` records as ``network`` (JSON-ready): the source
        (:meth:`~mvmpc.network.sources.NetSource.record`), the configuration, every automatic
        choice, the operating-point rule, the strategies' rule and what ``auto`` stood for."""
        info = dict(self.user.info)
        return {
            "net": self.text, "key": self.key, "source": info.pop("source", None),
            "config_file": self.user.path, "config_sha256": self.user.sha256,
            "config": self.user.content(), "auto": info,
            "operating_points": list(self.nets), "op_rule": OP_RULE,
            "strategies": {"rule": self.strategy_rule, "left_out": self.left_out},
            "names": {"dg_auto": self.names.auto("dg"), "load_auto": self.names.auto("load"),
                      "n_dgs": len(self.names.dgs), "n_loads": len(self.names.loads)},
            "assessed_buses": len(self.assessed), "recorded_buses": len(self.recorded),
            "kpi_buses": "the net's MV buses (nominal voltage in (1, 36] kV), slack excluded",
        }


def net_operating_points(net: Any, source: Mapping[str, Any] | None = None) -> tuple[str, ...]:
    """The operating points a user's net offers: ``base``, then its SimBench study cases (none
    when the source already applied one).

    Parameters
    ----------
    net : pandapowerNet
        The prepared net.
    source : mapping, optional
        Its source record (:meth:`~mvmpc.network.sources.NetSource.record`; ``study_case``).
    """
    if source and source.get("study_case"):
        return (NET_OP,)
    lc = net.get("loadcases") if hasattr(net, "get") else None
    cases = [str(c) for c in lc.index] if lc is not None and hasattr(lc, "index") else []
    return (NET_OP, *[c for c in cases if c != NET_OP])


def _case_net(net: Any, case: str, label: str) -> Any:
    """``net`` with study case ``case``'s factors (:func:`study_case_factors`), its power flow
    checked."""
    from mvmpc.network.prepare import study_case_factors
    from mvmpc.network.sources import check_initial_power_flow

    out = copy_net(net)
    f = study_case_factors(out, case, label)
    out.load["p_mw"] = out.load.p_mw.astype(float) * f["load_p"]
    out.load["q_mvar"] = out.load.q_mvar.astype(float) * f["load_q"]
    out.sgen["p_mw"] = out.sgen.p_mw.astype(float) * f["sgen"]
    out.sgen["q_mvar"] = out.sgen.q_mvar.astype(float) * f["sgen"]
    if f["slack_vm_pu"] is not None:
        out.ext_grid["vm_pu"] = f["slack_vm_pu"]
    check_initial_power_flow(out, f"{label} at study case {case}")
    return out


def _resolve(text: str | None, base_dir: Path | None) -> str | None:
    """A file named in the sweep file, relative to its folder (sources stay as they are)."""
    if text is None or base_dir is None or _SOURCE_PREFIX.match(text) or Path(text).is_absolute():
        return text
    return str(base_dir / text)


def _key(user: Any) -> str:
    content = {"source": user.info.get("source"), "config": user.content(),
               "config_sha256": user.sha256}
    text = json.dumps(content, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]


def prepare_sweep_net(spec: SweepSpec, *, net: str | None = None, config: str | None = None,
                      base_dir: str | Path | None = None, label: str = "<sweep>",
                      ) -> tuple[SweepNet, SweepSpec]:
    """Read and configure the net of a sweep, check the spec on it and resolve its ``auto``.

    Parameters
    ----------
    spec : SweepSpec
        The sweep (validated without its net).
    net : str, optional
        ``--net``: replaces the spec's ``net`` and ``config`` (module docstring).
    config : str, optional
        ``--config``: replaces the spec's ``config``.
    base_dir : str or Path, optional
        The sweep file's folder (relative ``net:`` / ``config:`` files are taken from there).
    label : str, default ``"<sweep>"``
        How messages name the sweep.

    Returns
    -------
    (SweepNet, SweepSpec)
        The net and the spec with every ``auto`` resolved.

    Raises
    ------
    NetworkFileError
        The net cannot be used (one line naming it).
    ConfigError
        The configuration cannot be used (file and field named).
    SweepSpecError
        An operating point, element name or strategy the net does not offer (field named).
    """
    from mvmpc.network.user_config import load_control_config
    from mvmpc.studies.compare import CompareRun
    from mvmpc.studies.compare_study import user_study  # the set-up compare --net uses
    from mvmpc.studies.strategies import REGISTRY, STRATEGIES, unmet_needs
    from mvmpc.studies.sweep_spec import SWEEP_STRATEGIES

    bd = Path(base_dir) if base_dir is not None else None
    if net is not None:
        text, cfg = net, config
    else:
        text, cfg = _resolve(spec.net, bd), config or _resolve(spec.config, bd)
    if text is None:
        raise SweepSpecError(f"{label}: net: a user's net is needed here (--net or net:)",
                             path=label, field="net")
    user = load_control_config(cfg, text)
    study = user_study(user.net, user.setup, [CompareRun("sweep", 0, NET_OP, 1.0, ())], False)
    ops = net_operating_points(user.net, user.info.get("source"))
    names = SweepNames.of_net(user.net, where=text, manipulated=user.setup.manipulated_dgs,
                              operating_points=ops)
    check_on_net(spec, names, label=label)
    unavailable = {**study.unavailable, **UNAVAILABLE}
    held = {**unavailable, **{
        k: v.split(", not run by default")[0] + ", not run by default on a user's net: name it "
        "in the sweep's strategies to run it (identified once, at base)"
        for k, v in study.not_by_default.items()}}
    for k, s in enumerate(spec.strategies):
        why = unmet_needs(REGISTRY[s], unavailable) if s in REGISTRY else None
        if why:
            raise SweepSpecError(f"{label}: strategies[{k}]: {s!r} cannot run on {text}: {why}",
                                 path=label, field=f"strategies[{k}]")
    auto = [s for s in SWEEP_STRATEGIES if unmet_needs(REGISTRY[s], held) is None]
    left_out = {s: str(unmet_needs(REGISTRY[s], held)) for s in STRATEGIES
                if s not in auto and s not in spec.strategies}
    rule = ("given: " + ", ".join(spec.strategies)
            + (" (auto: the sweep's strategies that need no plant identification; the others "
               "run when named)" if "auto" in spec.strategies else ""))
    resolved = resolve_spec(spec, names, auto)
    nets = {op: user.net if op == NET_OP else _case_net(user.net, op, text)
            for op in resolved.operating_points}
    return SweepNet(text=text, user=user, nets=nets, names=names, key=_key(user),
                    assessed=tuple(study.assessed), recorded=tuple(study.recorded or ()),
                    oltc=study.oltc_arg(), unavailable=unavailable, strategy_rule=rule,
                    left_out=left_out), resolved
