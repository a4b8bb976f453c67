"""Tests of the reference OPF (mvmpc.control.opf).

Every check recomputes its facts independently with pandapower ``runpp`` on a fresh copy of the
benchmark net (references, band, Q ranges, losses from the external-grid balance), instead of
comparing the OPF with its own earlier outputs.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
from pandapower.toolbox import nets_equal

from mvmpc.control.opf import (
    OPFConfig,
    OPFResult,
    cached_opf_references,
    opf_references,
    remember_opf_references,
)
from mvmpc.network import benchmark_net, control_setup

SETUP = control_setup()
V_MIN, V_MAX, PF_MIN = 0.9, 1.1, 0.6
TAN_MIN = math.tan(math.acos(PF_MIN))  # 4/3


# ------------------------------------------------------------------------------------------------
# independent helpers
# ------------------------------------------------------------------------------------------------


def _mv(net) -> np.ndarray:
    """MV buses by name: N02 ... N32 (N01 is the 132 kV side, LV... are 0.4 kV)."""
    names = net.bus.name.astype(str)
    return (names.str.fullmatch(r"N\d\d") & (names != "N01")).to_numpy()


def _runpp_with_q(net, q_by_dg: dict[str, float]):
    """runpp on a copy of ``net`` with the named sgens at the given Q (Mvar); returns the copy."""
    m = copy.deepcopy(net)
    for name, q in q_by_dg.items():
        m.sgen.loc[m.sgen.name == name, "q_mvar"] = q
    pp.runpp(m, numba=False)
    return m


def _losses_from_balance(m) -> float:
    """Losses (MW) from the power balance: import + generation - load."""
    return float(m.res_ext_grid.p_mw.sum() + m.res_sgen.p_mw.sum() - m.res_load.p_mw.sum())


def _in_band(m, lo: float = V_MIN, hi: float = V_MAX, tol: float = 1e-6) -> bool:
    v = m.res_bus.vm_pu.to_numpy()[_mv(m)]
    return bool(v.min() >= lo - tol and v.max() <= hi + tol)


def _q_at_pf(net, pf: float) -> dict[str, float]:
    p = net.sgen.set_index("name").p_mw
    t = math.tan(math.acos(pf))
    return {dg: -float(p[dg]) * t for dg in SETUP.manipulated_dgs}


def _p(net, dg: str) -> float:
    return float(net.sgen.loc[net.sgen.name == dg, "p_mw"].iloc[0])


# ------------------------------------------------------------------------------------------------
# fixtures (module scope: each OPF is solved once)
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def net7() -> pp.pandapowerNet:
    return benchmark_net("7am")


@pytest.fixture(scope="module")
def res7(net7) -> OPFResult:
    return opf_references(net7, SETUP)


@pytest.fixture(scope="module")
def net1() -> pp.pandapowerNet:
    return benchmark_net("1am")


@pytest.fixture(scope="module")
def res1(net1) -> OPFResult:
    return opf_references(net1, SETUP)


# ------------------------------------------------------------------------------------------------
# 7am: feasible
# ------------------------------------------------------------------------------------------------


def test_7am_unity_pf_violates_the_band(net7):
    """Premise of the paper's 7am experiment: at unity pf N18 is above 1.1 (Q control needed)."""
    m = _runpp_with_q(net7, {dg: 0.0 for dg in SETUP.manipulated_dgs})
    assert float(m.res_bus.vm_pu[m.bus.name == "N18"].iloc[0]) > V_MAX
    assert not _in_band(m)


def test_7am_converges_and_references_are_a_power_flow(net7, res7):
    assert res7.status == "optimal", res7.message
    assert (res7.v_min_used_pu, res7.v_max_used_pu) == (V_MIN, V_MAX)
    assert set(res7.v_ref_pu) == set(SETUP.controlled_nodes)
    assert set(res7.pf_ref) == set(res7.q_mvar) == set(SETUP.manipulated_dgs)
    m = _runpp_with_q(net7, res7.q_mvar)
    vm = m.res_bus.set_index(m.bus.name).vm_pu
    for node, v in res7.v_ref_pu.items():
        assert abs(vm[node] - v) < 1e-6, node
    # The external grid stayed at its set point (runpp pins it; the OPF must not have assumed less).
    assert abs(vm["N01"] - 1.0) < 1e-9
    assert _in_band(m), m.res_bus.vm_pu[_mv(m)].agg(["min", "max"])
    # The returned losses are the losses of that power flow (independent balance formula).
    assert abs(res7.losses_mw - _losses_from_balance(m)) < 1e-6
    # A binding upper band: the optimum sits at (just below) 1.1 somewhere on feeder 1.
    assert max(res7.v_mv_pu.values()) > V_MAX - 1e-3


def test_7am_q_within_absorbing_pf_range_and_pf_ref_consistent(net7, res7):
    for dg in SETUP.manipulated_dgs:
        p, q = _p(net7, dg), res7.q_mvar[dg]
        assert -p * TAN_MIN - 1e-9 <= q <= 1e-9, dg
        expected_pf = p / math.hypot(p, q) if q < 0 and p > 0 else 1.0
        assert abs(res7.pf_ref[dg] - expected_pf) < 1e-9, dg
        assert PF_MIN - 1e-12 <= res7.pf_ref[dg] <= 1.0


@pytest.mark.parametrize("pf", [0.9, 0.95])
def test_7am_losses_not_above_hand_made_feasible_points(net7, res7, pf):
    m = _runpp_with_q(net7, _q_at_pf(net7, pf))
    assert _in_band(m), f"pf {pf} point should be feasible at 7am"
    assert res7.losses_mw <= _losses_from_balance(m) + 1e-7


def test_7am_no_nearby_feasible_point_has_lower_losses(net7, res7):
    """Local optimality: random Q perturbations inside the pf range that stay in the band (shrunk by
    the OPF's documented safety margin) never have lower losses."""
    rng = np.random.default_rng(7)
    margin = OPFConfig().band_margin_pu
    dgs = list(SETUP.manipulated_dgs)
    lo = np.array([-_p(net7, d) * TAN_MIN for d in dgs])
    q0 = np.array([res7.q_mvar[d] for d in dgs])
    n_feasible = 0
    for _ in range(16):
        q = np.clip(q0 + rng.normal(scale=0.05, size=len(dgs)), lo, 0.0)
        m = _runpp_with_q(net7, dict(zip(dgs, q, strict=True)))
        if _in_band(m, V_MIN + margin, V_MAX - margin, tol=0.0):
            n_feasible += 1
            assert res7.losses_mw <= _losses_from_balance(m) + 1e-6, q
    assert n_feasible >= 3  # the check must actually have compared something


def test_7am_two_sided_range_is_no_worse(net7, res7):
    """A superset of the feasible Q set cannot give higher optimal losses."""
    r = opf_references(net7, SETUP, OPFConfig(q_mode="two_sided"))
    assert r.status == "optimal", r.message
    for dg in SETUP.manipulated_dgs:
        p = _p(net7, dg)
        assert -p * TAN_MIN - 1e-9 <= r.q_mvar[dg] <= p * TAN_MIN + 1e-9
    m = _runpp_with_q(net7, r.q_mvar)
    assert _in_band(m)
    assert r.losses_mw <= res7.losses_mw + 1e-7
    assert abs(r.losses_mw - _losses_from_balance(m)) < 1e-6


def test_controllable_ext_grid_in_callers_net_is_still_pinned(net7, res7):
    """Field note: a controllable ext_grid lets runopp lower the 132 kV voltage to 0.96."""
    n = copy.deepcopy(net7)
    n.ext_grid["controllable"] = True
    r = opf_references(n, SETUP)
    assert r.status == "optimal"
    for node in SETUP.controlled_nodes:
        assert abs(r.v_ref_pu[node] - res7.v_ref_pu[node]) < 1e-5


# ------------------------------------------------------------------------------------------------
# 1am: infeasible (paper: N18 stays above 1.1 p.u. even at pf 0.6)
# ------------------------------------------------------------------------------------------------


def test_1am_max_absorption_cannot_fix_n18(net1):
    m = _runpp_with_q(net1, _q_at_pf(net1, PF_MIN))
    assert float(m.res_bus.vm_pu[m.bus.name == "N18"].iloc[0]) > V_MAX


def test_1am_is_relaxed_with_a_reason_and_a_consistent_point(net1, res1):
    assert res1.status in ("relaxed", "fallback")
    assert res1.status == "relaxed"  # relaxation within the default 0.05 p.u. suffices
    assert "N18" in res1.message and "1.1" in res1.message
    assert res1.v_max_used_pu > V_MAX and res1.v_min_used_pu == V_MIN
    assert res1.v_max_used_pu <= V_MAX + OPFConfig().relax_max_pu
    m = _runpp_with_q(net1, res1.q_mvar)
    assert _in_band(m, res1.v_min_used_pu, res1.v_max_used_pu)
    vm = m.res_bus.set_index(m.bus.name).vm_pu
    for node, v in res1.v_ref_pu.items():
        assert abs(vm[node] - v) < 1e-6, node
    for dg in SETUP.manipulated_dgs:
        p = _p(net1, dg)
        assert -p * TAN_MIN - 1e-9 <= res1.q_mvar[dg] <= 1e-9
        if p == 0.0:  # DG4 produces nothing at 1am: no pf range, pf_ref 1
            assert res1.q_mvar[dg] == 0.0 and res1.pf_ref[dg] == 1.0


def test_1am_without_relaxation_falls_back_to_max_absorption(net1):
    r = opf_references(net1, SETUP, OPFConfig(relax_max_pu=0.0))
    assert r.status == "fallback"
    assert "N18" in r.message and "fallback" in r.message
    q_min = _q_at_pf(net1, PF_MIN)
    for dg in SETUP.manipulated_dgs:
        assert abs(r.q_mvar[dg] - q_min[dg]) < 1e-9
        assert abs(r.pf_ref[dg] - (PF_MIN if _p(net1, dg) > 0 else 1.0)) < 1e-9
    m = _runpp_with_q(net1, q_min)
    vm = m.res_bus.set_index(m.bus.name).vm_pu
    for node, v in r.v_ref_pu.items():
        assert abs(v - min(max(vm[node], V_MIN), V_MAX)) < 1e-9, node
    assert r.v_ref_pu["N18"] == pytest.approx(V_MAX)
    assert abs(r.v_mv_pu["N18"] - vm["N18"]) < 1e-9  # the unclipped point is kept


def test_band_defaults_follow_the_control_setup(net1):
    """OPFConfig() takes its band from the set-up: with v_max 1.105, 1am is feasible."""
    r = opf_references(net1, SETUP.with_(v_max_pu=1.105))
    assert r.status == "optimal", r.message
    assert r.v_max_used_pu == 1.105
    assert _in_band(_runpp_with_q(net1, r.q_mvar), V_MIN, 1.105)


# ------------------------------------------------------------------------------------------------
# hygiene
# ------------------------------------------------------------------------------------------------


def test_callers_net_is_unchanged():
    net = benchmark_net("1am")  # the relaxed path touches the most code
    pp.runpp(net, numba=False)
    before = copy.deepcopy(net)
    opf_references(net, SETUP)
    assert nets_equal(net, before, check_only_results=False)
    for tab in ("bus", "sgen", "load", "ext_grid", "trafo", "line", "poly_cost", "res_bus"):
        pd.testing.assert_frame_equal(net[tab], before[tab], check_exact=True, obj=tab)
    assert "min_vm_pu" not in net.bus.columns
    assert len(net.poly_cost) == 0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        (dict(v_min_pu=1.1, v_max_pu=1.0), "v_min_pu"),
        (dict(v_max_pu=float("nan")), "v_max_pu"),
        (dict(v_min_pu=-0.1), "v_min_pu"),
        (dict(pf_min=0.0), "pf_min"),
        (dict(pf_min=1.2), "pf_min"),
        (dict(pf_max=0.5, pf_min=0.6), "pf_min"),
        (dict(q_mode="both"), "q_mode"),
        (dict(q_capability_mvar=-1.0), "q_capability_mvar"),
        (dict(relax_step_pu=0.0), "relax_step_pu"),
        (dict(relax_max_pu=-0.01), "relax_max_pu"),
        (dict(band_margin_pu=-1e-6), "band_margin_pu"),
        (dict(p_zero_mw=-1.0), "p_zero_mw"),
        (dict(relax_step_pu="0.005"), "relax_step_pu"),
        (dict(solver="ipopt"), "solver"),
    ],
)
def test_bad_config_raises_value_error_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        OPFConfig(**kwargs)


def test_unknown_names_raise(net7):
    with pytest.raises(ValueError, match="N99"):
        opf_references(net7, SETUP.with_(controlled_nodes=("N99",)))
    with pytest.raises(ValueError, match="DG9"):
        opf_references(net7, SETUP.with_(manipulated_dgs=("DG9",)))


# ------------------------------------------------------------------------------------------------
# speed paths: the infeasibility screen and the content-keyed cache give today's results
# ------------------------------------------------------------------------------------------------

_TIMING_FIELDS = {"solve_time_s", "n_opf_solves", "cached"}


def _same_result(a: OPFResult, b: OPFResult) -> None:
    import dataclasses

    for f in dataclasses.fields(OPFResult):
        if f.name not in _TIMING_FIELDS:
            assert getattr(a, f.name) == getattr(b, f.name), f.name


@pytest.mark.slow
@pytest.mark.parametrize(("hour", "setup", "cfg"), [
    ("1am", SETUP, OPFConfig()),  # relaxed (N18 infeasible)
    ("7am", SETUP, OPFConfig()),
    ("1pm", SETUP, OPFConfig()),
    ("7pm", SETUP, OPFConfig()),
    ("1am", SETUP, OPFConfig(relax_max_pu=0.0)),  # fallback
    ("1am", SETUP.with_(v_max_pu=1.105), OPFConfig()),  # optimal on a wider set-up band
    ("7am", SETUP.with_(v_min_pu=1.02), OPFConfig()),  # under-voltage side infeasible
])
def test_infeasibility_screen_gives_the_unscreened_result(hour, setup, cfg):
    """The screen only skips OPFs that cannot be accepted: compare with runopp run regardless."""
    net = benchmark_net(hour)
    old = opf_references(net, setup, OPFConfig(**{**cfg.__dict__, "screen_infeasible": False}),
                         cache=False)
    new = opf_references(net, setup, cfg, cache=False)
    _same_result(old, new)
    assert new.n_opf_solves <= old.n_opf_solves
    if old.status != "optimal":
        assert new.n_opf_solves < old.n_opf_solves  # the doomed nominal-band OPF was skipped


def test_cache_returns_the_solved_result_as_independent_copies(net7):
    cfg = OPFConfig(band_margin_pu=2e-5)  # a key no other test uses, so the first call solves
    first = opf_references(net7, SETUP, cfg)
    solved = opf_references(net7, SETUP, cfg, cache=False)
    assert not first.cached and not solved.cached
    again = opf_references(benchmark_net("7am"), SETUP, cfg)  # an equal net, another object
    assert again.cached
    _same_result(first, solved)
    _same_result(again, solved)
    again.v_ref_pu["N18"] = 0.0
    again.q_mvar.clear()
    _same_result(opf_references(net7, SETUP, cfg), solved)


def test_cache_key_is_the_content_of_net_setup_and_config(net7, res7):
    n = copy.deepcopy(net7)
    n.sgen.loc[n.sgen.name == "DG5", "p_mw"] *= 0.5  # modified in place: a new key
    changed = opf_references(n, SETUP)
    assert not changed.cached
    assert changed.q_bounds_mvar["DG5"] != res7.q_bounds_mvar["DG5"]
    _same_result(changed, opf_references(n, SETUP, cache=False))
    other_setup = opf_references(net7, SETUP.with_(v_max_pu=1.099))
    assert not other_setup.cached and other_setup.v_max_used_pu == 1.099


def test_unhashable_config_is_solved_without_the_cache(net7):
    cfg = OPFConfig(q_mode="capability", q_capability_mvar={d: 1.0 for d in SETUP.manipulated_dgs})
    a, b = opf_references(net7, SETUP, cfg), opf_references(net7, SETUP, cfg)
    assert not a.cached and not b.cached
    _same_result(a, b)


def test_a_look_up_never_solves_and_a_result_from_elsewhere_is_kept(net7):
    cfg = OPFConfig(band_margin_pu=3e-5)  # a key no other test uses
    assert cached_opf_references(net7, SETUP, cfg) is None
    assert cached_opf_references(net7, SETUP, cfg) is None  # the miss left no entry
    solved = opf_references(net7, SETUP, cfg, cache=False)  # "in another process"
    remember_opf_references(benchmark_net("7am"), SETUP, cfg, solved)  # an equal net
    got = cached_opf_references(net7, SETUP, cfg)
    assert got.cached and got is not solved
    _same_result(got, solved)
    again = opf_references(net7, SETUP, cfg)
    assert again.cached
    _same_result(again, solved)
    solved.v_ref_pu["N18"] = 0.0  # the cache holds its own copy
    _same_result(opf_references(net7, SETUP, cfg), again)
    # not hashable: never cached, so never found
    unhashable = OPFConfig(q_mode="capability",
                           q_capability_mvar={d: 1.0 for d in SETUP.manipulated_dgs})
    remember_opf_references(net7, SETUP, unhashable, solved)
    assert cached_opf_references(net7, SETUP, unhashable) is None


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["arrays", "pandapower"])
def test_the_python_power_flow_gives_the_numba_paths_references(monkeypatch, solver):
    """The OPF runs pandapower without numba (its JIT costs seconds per process): the references
    are those of pandapower's default (numba) path to the last bit, the losses to rounding
    (with the array solver pandapower only confirms the returned point)."""
    from mvmpc.control import opf

    net = benchmark_net("1am")  # the relaxed path: every kind of call
    cfg = OPFConfig(solver=solver)
    ours = opf_references(net, SETUP, cfg, cache=False)
    runpp, runopp = pp.runpp, pp.runopp
    monkeypatch.setattr(opf.pp, "runpp", lambda n, **k: runpp(n, **{**k, "numba": True}))
    monkeypatch.setattr(opf.pp, "runopp", lambda n, **k: runopp(n, **{**k, "numba": True}))
    theirs = opf_references(net, SETUP, cfg, cache=False)
    assert ours.status == theirs.status == "relaxed"
    for f in ("v_ref_pu", "pf_ref", "q_mvar", "v_mv_pu", "q_bounds_mvar", "message"):
        assert getattr(ours, f) == getattr(theirs, f), f
    assert ours.losses_mw == pytest.approx(theirs.losses_mw, abs=1e-12)


@pytest.mark.parametrize("hour", ["7am", "7pm"])
def test_the_references_do_not_depend_on_the_blas_thread_count(hour):
    # OpenBLAS on two threads sums a product's parts in another order: without one thread
    # inside the OPF, 7pm's references differed from a one-thread solve by 3e-13 Mvar, and a
    # reproduction whose OPFs a worker process solved differed from the serial one
    from threadpoolctl import threadpool_limits

    net = benchmark_net(hour)
    with threadpool_limits(limits=2, user_api="blas"):
        two = opf_references(net, SETUP, cache=False)
    with threadpool_limits(limits=1, user_api="blas"):
        one = opf_references(net, SETUP, cache=False)
    _same_result(two, one)
