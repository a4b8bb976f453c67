"""The strategy registry: entries, declared needs, skipping, context items, custom entries."""

from __future__ import annotations

import pickle
import tomllib
from importlib import resources

import pandas as pd
import pytest

from mvmpc.control.base import Controller
from mvmpc.control.local_laws import NoControl
from mvmpc.network import benchmark_net, control_setup
from mvmpc.studies.compare import compare
from mvmpc.studies.strategies import (
    CONTEXT_ITEMS,
    LOCAL_STRATEGIES,
    MPC_STRATEGIES,
    REGISTRY,
    STRATEGIES,
    CompareRun,
    Needs,
    StrategyContext,
    StrategyEntry,
    StudyInputs,
    build_context,
    default_strategies,
    select_strategies,
    unmet_needs,
)

# the names and labels compare printed before the registry: they must not change
LABELS_BEFORE = {
    "no_control": "no control (unity pf, fixed tap)",
    "fixed_pf_0.95": "fixed pf 0.95 absorbing",
    "cosphi_p": "cos φ(P): 1 up to 0.5 Pn, 0.9 at Pn",
    "qu_ieee1547": "Q(U) IEEE 1547-2018 cat. B, 5 s",
    "qu_eu": "Q(U) European linear ±0.33 @ 0.93/1.07, 5 s",
    "relay": "OLTC relay N02 1.00 ± 0.0125 p.u., 30 s; DGs at unity",
    "mpc_paper": "paper MPC (λ = 0) + OLTC logic (Ts 75 s)",
    "mpc_exact": "exact-penalty MPC (λ = 1000) + OLTC logic (Ts 75 s)",
    "mpc_smooth": "exact-penalty MPC with move suppression (R_Δ = 1) + OLTC logic",
    "mpc_per_node": "exact-penalty MPC, one slack pair per node + per-node OLTC logic",
    "mpc_scheduled": "gain-scheduled MPC (pf models at the four hours, nearest by DG P)",
    "mpc_q": "Q-mode MPC (Q in both directions within capability) + OLTC logic",
    "mpc_q_best": "Q-mode MPC + move suppression + per-node slacks and OLTC logic",
}


def test_the_existing_strategies_keep_their_names_order_and_labels():
    for name, label in LABELS_BEFORE.items():
        assert REGISTRY[name].label == label
    assert list(STRATEGIES[:len(LABELS_BEFORE)]) == list(LABELS_BEFORE)
    assert LOCAL_STRATEGIES == ("no_control", "fixed_pf_0.95", "cosphi_p", "qu_ieee1547",
                                "qu_eu", "relay")
    assert MPC_STRATEGIES[:7] == ("mpc_paper", "mpc_exact", "mpc_smooth", "mpc_per_node",
                                  "mpc_scheduled", "mpc_q", "mpc_q_best")
    assert set(default_strategies()) == set(STRATEGIES)


def test_every_entry_pickles_for_the_worker_processes():
    for name, entry in REGISTRY.items():
        back = pickle.loads(pickle.dumps(entry))
        assert back.name == name and back.needs == entry.needs


def test_declared_needs_decide_what_is_skipped_and_why():
    unavailable = {"oltc": "no OLTC here", "all_hours": "one operating point"}
    skipped = {n: why for n, e in REGISTRY.items() if (why := unmet_needs(e, unavailable))}
    assert skipped == {"relay": "no OLTC here", "mpc_scheduled": "one operating point"}
    both = StrategyEntry("x", NoControl, "x", needs=Needs(oltc=True, all_hours=True))
    assert unmet_needs(both, unavailable) == "one operating point; no OLTC here"
    assert unmet_needs(both, {}) is None
    u = Needs.union([REGISTRY["mpc_q"].needs, REGISTRY["relay"].needs,
                     Needs(items=("tau_cl_s",))])
    assert u == Needs(q_model=True, q_references=True, oltc=True, items=("tau_cl_s",))
    assert u.names() == ("q_model", "q_references", "oltc", "tau_cl_s")
    with pytest.raises(ValueError, match=r"unknown context items.*nonsense"):
        Needs(items=("nonsense",))


def test_the_avr_time_constant_comes_from_the_plant_data_as_a_number():
    raw = tomllib.loads(resources.files("mvmpc.plant").joinpath("data", "machines.toml")
                        .read_text(encoding="utf-8"))
    net, setup = benchmark_net("7am"), control_setup()
    assert CONTEXT_ITEMS["tau_cl_s"].provide(net, setup, "rms") == raw["avr"]["tau_cl_s"]
    entry = StrategyEntry("x", NoControl, "x", needs=Needs(items=("tau_cl_s",)))
    ctx = build_context(entry, run=CompareRun("r", 1, "7am", 10.0), setup=setup, net=net,
                        local_dgs=setup.manipulated_dgs, inputs=StudyInputs())
    assert ctx.item("tau_cl_s") == raw["avr"]["tau_cl_s"] and ctx.net is net
    plain = build_context(REGISTRY["no_control"], run=CompareRun("r", 1, "7am", 10.0),
                          setup=setup, net=net, local_dgs=(), inputs=StudyInputs())
    with pytest.raises(ValueError, match=r"tau_cl_s.*Needs"):
        plain.item("tau_cl_s")


def test_select_strategies_by_name_or_factory():
    assert list(select_strategies(["relay", "no_control"])) == ["relay", "no_control"]
    with pytest.raises(ValueError, match="mpc_magic"):
        select_strategies(["mpc_magic"])
    sel = select_strategies({"relay": lambda ctx: NoControl(), "mine": lambda ctx: NoControl()})
    # a factory under a known name keeps that entry's label and needs; a new name is custom
    assert sel["relay"].needs == Needs(oltc=True) and sel["relay"].label == LABELS_BEFORE["relay"]
    assert sel["mine"].family == "custom" and sel["mine"].needs.pf_model
    with pytest.raises(ValueError, match="factory"):
        select_strategies({"x": 3})


SEEN: list[StrategyContext] = []


def _probe(ctx: StrategyContext) -> Controller:
    SEEN.append(ctx)
    return NoControl(name="probe")


def test_an_entry_with_a_new_context_item_runs_in_compare(tmp_path):
    """What the lead's ``mpc`` needs: the net and the AVR time constant, no identified model."""
    SEEN.clear()
    entry = StrategyEntry("probe", _probe, "a probe", family="mpc",
                          needs=Needs(references=True, items=("tau_cl_s",)))
    labels: list[str] = []
    res = compare(tmp_path, quick=True, strategies={"probe": entry}, figures=False,
                  progress=labels.append)
    assert "identification at 7am" not in labels and "OPF references at 7am" in labels
    assert len(SEEN) == 2  # one context per run
    for ctx in SEEN:
        assert ctx.item("tau_cl_s") > 0 and ctx.references is not None and ctx.model is None
        assert set(ctx.net.sgen.name) >= set(ctx.setup.manipulated_dgs)
    df = pd.read_csv(tmp_path / "compare.csv")
    assert list(df.strategy) == ["probe", "probe"] and (df.status == "ok").all()
    # a family "mpc" entry is the verdict's fallback candidate
    assert res["verdict"]["candidate"] == "probe"
