"""A study's OPFs solved by a worker process beside its identification: the references a solve
here gives, kept in this process's cache; nothing started with one worker; a failure there is
solved again here and raises this process's own error."""

from __future__ import annotations

import copy
import dataclasses
import multiprocessing

import pytest

from mvmpc.control import opf
from mvmpc.control.opf import OPFConfig, OPFResult, cached_opf_references, opf_references
from mvmpc.network import benchmark_net, control_setup
from mvmpc.studies import opf_beside as opf_beside_module
from mvmpc.studies.opf_beside import opf_beside

SETUP = control_setup()
TIMING = ("solve_time_s", "cached")


def _same(a: OPFResult, b: OPFResult) -> None:
    for f in dataclasses.fields(OPFResult):
        if f.name not in TIMING:
            assert getattr(a, f.name) == getattr(b, f.name), f.name


def _refused(*args):
    raise AssertionError("the OPF was solved in this process")


def test_the_worker_s_references_are_a_solve_here_and_are_kept(monkeypatch):
    q_cfg = OPFConfig(q_mode="capability", band_margin_pu=4e-5)  # keys no other test uses
    pf_cfg = OPFConfig(band_margin_pu=4e-5)
    cases = {("pf", "1pm"): (benchmark_net("1pm"), SETUP, pf_cfg),
             ("q", "1pm"): (benchmark_net("1pm"), SETUP, q_cfg),
             ("pf", "1am"): (benchmark_net("1am"), SETUP, pf_cfg)}  # 1am: relaxed
    for net, setup, cfg in cases.values():
        assert cached_opf_references(net, setup, cfg) is None
    with monkeypatch.context() as m:
        m.setattr(opf, "_solve", _refused)  # not in the worker: it has its own module
        with opf_beside(cases, workers=2) as references:
            got = {k: references(k) for k in cases}
    for k, (net, setup, cfg) in cases.items():
        _same(got[k], opf_references(net, setup, cfg, cache=False))
        kept = cached_opf_references(net, setup, cfg)
        assert kept is not None
        _same(kept, got[k])
    assert got[("pf", "1am")].status == "relaxed" and got[("q", "1pm")].status == "optimal"


@pytest.mark.parametrize("fork_server", [True, False])
def test_one_worker_or_no_fork_server_starts_nothing_and_solves_here(monkeypatch, fork_server):
    if not fork_server:  # as on Windows: a spawned worker would come later than a solve here
        monkeypatch.setattr(multiprocessing, "get_all_start_methods", lambda: ["spawn"])
    sent: list[int] = []
    real = opf_beside_module.beside
    monkeypatch.setattr(opf_beside_module, "beside",
                        lambda fn, jobs, **kw: sent.append(len(jobs)) or real(fn, jobs, **kw))
    before = set(multiprocessing.active_children())
    cfg = OPFConfig(band_margin_pu=5e-5 if fork_server else 6e-5)
    net = benchmark_net("7pm")
    with opf_beside({"x": (net, SETUP, cfg)}, workers=1 if fork_server else 2) as references:
        assert set(multiprocessing.active_children()) == before
        res = references("x")
    assert sent == [0] and not res.cached
    _same(res, opf_references(net, SETUP, cfg, cache=False))


def test_a_failure_in_the_worker_is_solved_again_here_and_raises_here(monkeypatch):
    # the worker's error and this process's are the same ValueError: what is counted is that
    # the OPF went to the worker and was then solved here (the worker does not see the spies)
    sent: list[int] = []
    here: list[object] = []
    real_beside, real_opf = opf_beside_module.beside, opf_beside_module.opf_references
    monkeypatch.setattr(opf_beside_module, "beside",
                        lambda fn, jobs, **kw: sent.append(len(jobs)) or real_beside(fn, jobs,
                                                                                     **kw))
    monkeypatch.setattr(opf_beside_module, "opf_references",
                        lambda *a: here.append(a) or real_opf(*a))
    bad = copy.deepcopy(benchmark_net("7am"))
    bad.load.loc[bad.load.index[0], "p_mw"] = float("nan")
    with opf_beside({"bad": (bad, SETUP, None)}, workers=2) as references, \
            pytest.raises(ValueError, match="must be finite"):
        references("bad")
    assert sent == [1] and len(here) == 1


def test_what_the_store_holds_is_neither_sent_nor_solved(monkeypatch, tmp_path):
    from mvmpc.studies.result_store import ResultStore

    store = ResultStore(tmp_path / "store")
    net = benchmark_net("7pm")
    # a mapping of capabilities: not hashable, so outside this process's OPF cache
    caps = {d: 0.5 for d in SETUP.manipulated_dgs}
    cases = {"pf": (net, SETUP, OPFConfig(band_margin_pu=3e-5)),
             "q": (net, SETUP, OPFConfig(q_mode="capability", q_capability_mvar=caps))}
    with opf_beside(cases, workers=1, store=store) as references:
        first = {k: references(k) for k in cases}
        assert references.loaded == frozenset()
    sent: list[int] = []
    real = opf_beside_module.beside
    with monkeypatch.context() as m:
        m.setattr(opf, "_solve", _refused)
        m.setattr(opf_beside_module, "beside",
                  lambda fn, jobs, **kw: sent.append(len(jobs)) or real(fn, jobs, **kw))
        with opf_beside(cases, workers=2, store=store) as references:
            again = {k: references(k) for k in cases}
            assert references.loaded == frozenset(cases)
            assert references("q") is not again["q"]  # each call its own copy
    assert sent == [0]
    for k in cases:
        _same(again[k], first[k])
        _same(again[k], opf_references(*cases[k], cache=False))
