"""Tests of the array OPF solver (mvmpc.control.opf_solver) behind ``opf_references``.

The reference is pandapower's ``runopp`` on an OPF net built here from the benchmark net (not by
mvmpc's own ``opf_net``), with interior-point tolerances 1e-12: at the module's production
tolerances (1e-9) ``runopp`` stops up to 1e-3 Mvar and 2e-6 MW short of the optimum, which the
last test of the first group documents. Losses, voltages and bands are checked with independent
``runpp`` calls.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings

import numpy as np
import pandapower as pp
import pytest

from mvmpc.control import opf
from mvmpc.control.opf import OPFConfig, opf_references
from mvmpc.control.opf_solver import ReactivePowerOPF, runopp_extras
from mvmpc.network import benchmark_net, control_setup
from mvmpc.network.content import shared_network_arrays

SETUP = control_setup()
DGS = list(SETUP.manipulated_dgs)
TAN_MIN = math.tan(math.acos(0.6))
MARGIN = OPFConfig().band_margin_pu
HOURS = ("1am", "7am", "1pm", "7pm")


def _mv(net) -> np.ndarray:
    names = net.bus.name.astype(str)
    return (names.str.fullmatch(r"N\d\d") & (names != "N01")).to_numpy()


def _p(net, dg: str) -> float:
    return float(net.sgen.loc[net.sgen.name == dg, "p_mw"].iloc[0])


def _tight_runopp(net, v_lo: float, v_hi: float, two_sided: bool = False) -> dict[str, float]:
    """runopp (tolerances 1e-12) of the loss-minimising Q OPF on ``[v_lo, v_hi]`` at the MV buses,
    0.5 ... 1.5 elsewhere, absorbing pf range 0.6 ... 1 (or +-P tan(acos 0.6))."""
    n = copy.deepcopy(net)
    mv = _mv(n)
    n.bus["min_vm_pu"] = np.where(mv, v_lo, 0.5)
    n.bus["max_vm_pu"] = np.where(mv, v_hi, 1.5)
    n.ext_grid["controllable"] = False
    n.load["controllable"] = False
    sg = n.sgen
    manip = sg.name.isin(DGS).to_numpy() & (sg.p_mw.to_numpy() > 1e-6)
    sg["controllable"] = manip
    sg["min_p_mw"] = sg.p_mw
    sg["max_p_mw"] = sg.p_mw
    sg["min_q_mvar"] = np.where(manip, -sg.p_mw * TAN_MIN, 0.0)
    sg["max_q_mvar"] = np.where(manip, sg.p_mw * TAN_MIN if two_sided else 0.0, 0.0)
    sg.loc[sg.name.isin(DGS) & ~manip, "q_mvar"] = 0.0
    pp.create_poly_cost(n, n.ext_grid.index[0], "ext_grid", cp1_eur_per_mw=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runopp(n, init="flat", numba=False, OPF_VIOLATION=1e-10, PDIPM_GRADTOL=1e-12,
                  PDIPM_COMPTOL=1e-12, PDIPM_COSTTOL=1e-12, PDIPM_MAX_IT=500)
    return {d: float(n.res_sgen.q_mvar[n.sgen.name == d].iloc[0]) for d in DGS}


def _runpp(net, q: dict[str, float]):
    m = copy.deepcopy(net)
    for d, v in q.items():
        m.sgen.loc[m.sgen.name == d, "q_mvar"] = v
    pp.runpp(m, numba=False, tolerance_mva=1e-11, max_iteration=50)
    return m


def _losses(m) -> float:
    return float(m.res_ext_grid.p_mw.sum() + m.res_sgen.p_mw.sum() - m.res_load.p_mw.sum())


@pytest.fixture(scope="module")
def results() -> dict:
    """Per hour: the array solver's result, the tight runopp's Q on its band, and the
    production runopp path's result."""
    out = {}
    for h in HOURS:
        net = benchmark_net(h)
        res = opf_references(net, SETUP, cache=False)
        ref = _tight_runopp(net, res.v_min_used_pu + MARGIN, res.v_max_used_pu - MARGIN)
        old = opf_references(net, SETUP, OPFConfig(solver="pandapower"), cache=False)
        out[h] = (net, res, ref, old)
    return out


# ------------------------------------------------------------------------------------------------
# the optimum against runopp at the four benchmark hours
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("hour", HOURS)
def test_optimum_matches_tight_runopp(results, hour):
    net, res, ref, _ = results[hour]
    assert res.status == ("relaxed" if hour == "1am" else "optimal"), res.message
    assert "runopp" not in res.message  # the array solver solved it
    for d in DGS:
        assert abs(res.q_mvar[d] - ref[d]) <= 1e-5 * max(1.0, abs(ref[d])), (d, res.q_mvar, ref)
    mine, theirs = _runpp(net, res.q_mvar), _runpp(net, ref)
    assert abs(_losses(mine) - _losses(theirs)) <= 1e-7
    assert abs(res.losses_mw - _losses(mine)) <= 1e-7
    v = mine.res_bus.vm_pu.to_numpy()[_mv(mine)]
    assert v.min() >= res.v_min_used_pu - 1e-6 and v.max() <= res.v_max_used_pu + 1e-6
    vm = mine.res_bus.set_index(mine.bus.name).vm_pu
    for node, x in res.v_ref_pu.items():  # the references are one runpp solution
        assert abs(vm[node] - x) <= 1e-8, node


@pytest.mark.parametrize("hour", HOURS)
def test_same_status_band_and_bounds_as_the_runopp_path(results, hour):
    _, res, _, old = results[hour]
    assert (res.status, res.v_min_used_pu, res.v_max_used_pu) == (
        old.status, old.v_min_used_pu, old.v_max_used_pu)
    assert res.q_bounds_mvar == old.q_bounds_mvar
    for d in DGS:  # the production runopp (tolerances 1e-9) stops up to ~1e-3 Mvar short
        assert abs(res.q_mvar[d] - old.q_mvar[d]) <= 2e-3


@pytest.mark.parametrize("hour", HOURS)
def test_losses_never_above_the_production_runopp(results, hour):
    net, res, _, old = results[hour]
    assert _losses(_runpp(net, res.q_mvar)) <= _losses(_runpp(net, old.q_mvar)) + 1e-9


def test_active_voltage_constraint_at_7am(results):
    """7am: N18's feeder sits on the shrunk upper band edge, and relaxing that edge would lower
    the losses (so the constraint is really active, not just touched)."""
    net, res, _, _ = results["7am"]
    top = max(res.v_mv_pu.values())
    assert abs(top - (1.1 - MARGIN)) <= 1e-7
    wider = opf_references(net, SETUP.with_(v_max_pu=1.101), cache=False)
    assert wider.status == "optimal"
    assert wider.losses_mw < res.losses_mw - 1e-5


def test_two_sided_range_matches_tight_runopp():
    net = benchmark_net("7am")
    res = opf_references(net, SETUP, OPFConfig(q_mode="two_sided"), cache=False)
    ref = _tight_runopp(net, 0.9 + MARGIN, 1.1 - MARGIN, two_sided=True)
    for d in DGS:
        assert abs(res.q_mvar[d] - ref[d]) <= 1e-5 * max(1.0, abs(ref[d])), d
    for d in DGS:
        p = _p(net, d)
        assert -p * TAN_MIN - 1e-9 <= res.q_mvar[d] <= p * TAN_MIN + 1e-9


def test_zip_loads_are_constant_power_in_the_opf_and_zip_in_the_references():
    """runopp models loads as constant power; so does the array OPF. The plant points are runpp's
    (with the ZIP loads): at 7am the constant-power optimum is out of band there, so both
    solvers take the same relaxation step, and the message says the models differ."""
    net = benchmark_net("7am")
    net.load["const_z_p_percent"] = 50.0
    net.load["const_z_q_percent"] = 100.0
    res = opf_references(net, SETUP, cache=False)
    old = opf_references(net, SETUP, OPFConfig(solver="pandapower"), cache=False)
    assert "runopp:" not in res.message  # solved by the array solver
    assert (res.status, res.v_min_used_pu, res.v_max_used_pu) == (
        old.status, old.v_min_used_pu, old.v_max_used_pu)
    # runopp ignores the ZIP columns
    ref = _tight_runopp(net, res.v_min_used_pu + MARGIN, res.v_max_used_pu - MARGIN)
    for d in DGS:
        assert abs(res.q_mvar[d] - ref[d]) <= 1e-5 * max(1.0, abs(ref[d])), d
    m = _runpp(net, res.q_mvar)  # runpp with the ZIP loads
    vm = m.res_bus.set_index(m.bus.name).vm_pu
    for node, x in res.v_ref_pu.items():
        assert abs(vm[node] - x) <= 1e-8, node
    assert "constant power" in res.message


# ------------------------------------------------------------------------------------------------
# infeasible, invalid and unsupported inputs
# ------------------------------------------------------------------------------------------------


def _solver(hour: str = "1am") -> tuple[ReactivePowerOPF, np.ndarray]:
    net = benchmark_net(hour)
    arr = shared_network_arrays(net)
    pos = [arr.sgen_names.index(d) for d in DGS]
    p = np.array([_p(net, d) for d in DGS])
    return ReactivePowerOPF(arr, pos, -p * TAN_MIN, np.zeros(len(DGS))), _mv(net)


def test_infeasible_band_is_reported_not_converged():
    """1am: N18 stays above 1.1 at pf 0.6 (the paper), so SLSQP must refuse the nominal band."""
    s, mv = _solver("1am")
    sol = s.solve(np.where(mv, 0.9, 0.5), np.where(mv, 1.1, 1.5))
    assert not sol.converged
    assert sol.message
    wide = s.solve(np.where(mv, 0.9, 0.5), np.where(mv, 1.2, 1.5))
    assert wide.converged, wide.message


@pytest.mark.parametrize("setup", [SETUP.with_(v_min_pu=1.02), SETUP.with_(v_max_pu=1.03)])
def test_infeasible_bands_give_the_runopp_paths_fallback(setup):
    """7am with a band no Q can meet and no relaxation: the same status and message as with
    runopp, the same extreme point."""
    net = benchmark_net("7am")
    new = opf_references(net, setup, OPFConfig(relax_max_pu=0.0), cache=False)
    old = opf_references(net, setup, OPFConfig(relax_max_pu=0.0, solver="pandapower"),
                         cache=False)
    assert new.status == old.status == "fallback"
    assert new.message == old.message
    assert new.q_mvar == old.q_mvar
    assert new.v_ref_pu == old.v_ref_pu


def test_nan_in_the_net_raises_naming_the_field():
    net = benchmark_net("7am")
    net.load.loc[3, "p_mw"] = float("nan")
    with pytest.raises(ValueError, match=r"load\.p_mw"):
        opf_references(net, SETUP, cache=False)
    net = benchmark_net("7am")
    net.sgen.loc[net.sgen.name == "DG5", "p_mw"] = float("inf")
    with pytest.raises(ValueError, match=r"sgen\.p_mw of 'DG5'"):
        opf_references(net, SETUP, cache=False)


def test_invalid_solver_inputs_raise():
    s, mv = _solver("7am")
    with pytest.raises(ValueError, match="NaN"):
        s.solve(np.where(mv, np.nan, 0.5), np.full(len(mv), 1.5))
    with pytest.raises(ValueError, match="one value per bus"):
        s.solve(np.zeros(3), np.ones(3))
    arr = s.arrays
    with pytest.raises(ValueError, match="bounds"):
        ReactivePowerOPF(arr, [3, 4], [np.nan, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="bounds"):
        ReactivePowerOPF(arr, [3, 4], [1.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="distinct"):
        ReactivePowerOPF(arr, [3, 3], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        s.power_flow([0.0, np.nan, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="solver"):
        OPFConfig(solver="ipopt")


def test_inactive_branch_limits_keep_the_array_optimum():
    """runopp also limits branch currents (max_loading_percent). Below the limits the array
    optimum (solved without them) is runopp's optimum with them."""
    net = benchmark_net("7am")
    net.line["max_loading_percent"] = 100.0
    net.trafo["max_loading_percent"] = 100.0
    res = opf_references(net, SETUP, cache=False)
    assert res.status == "optimal" and "runopp" not in res.message
    ref = _tight_runopp(net, 0.9 + MARGIN, 1.1 - MARGIN)  # with the limits
    for d in DGS:
        assert abs(res.q_mvar[d] - ref[d]) <= 1e-5 * max(1.0, abs(ref[d])), d
    m = _runpp(net, res.q_mvar)
    assert m.res_line.loading_percent.max() < 100.0


def test_an_active_branch_limit_goes_to_runopp_and_says_so():
    """A line limit below the array optimum's loading: runopp's problem differs there, so the
    result is runopp's, with the reason (here runopp fails the nominal band and solves a relaxed
    one: three runopp calls; 0.5 % below the loading it would try 22 and fall back)."""
    net = benchmark_net("7am")
    free = opf_references(net, SETUP, cache=False)
    m = _runpp(net, free.q_mvar)
    worst = m.res_line.loading_percent.idxmax()
    limit = 0.999 * float(m.res_line.loading_percent[worst])
    net.line["max_loading_percent"] = np.nan
    net.line.loc[worst, "max_loading_percent"] = limit
    res = opf_references(net, SETUP, cache=False)
    old = opf_references(net, SETUP, OPFConfig(solver="pandapower"), cache=False)
    assert "solved with pandapower runopp: the array OPF's point exceeds the branch loading " \
        "limits (line" in res.message
    assert res.q_mvar == old.q_mvar and res.message.startswith(old.message)
    assert res.n_opf_solves == old.n_opf_solves + 1
    assert res.status == old.status


def test_branch_limit_excess_is_pandapowers_loading():
    from mvmpc.control.opf_solver import branch_limit_excess, has_branch_limits

    net = benchmark_net("1pm")
    assert not has_branch_limits(net)
    net.line["max_loading_percent"] = 50.0
    net.trafo["max_loading_percent"] = 80.0
    assert has_branch_limits(net)
    pp.runpp(net, numba=False)
    ratio, where = branch_limit_excess(net)
    want = max(net.res_line.loading_percent.max() / 50.0,
               net.res_trafo.loading_percent.max() / 80.0)
    assert ratio == pytest.approx(want, rel=1e-6)
    assert where.startswith(("line", "trafo")) and where.endswith("%")


def test_what_runopp_would_add_is_recognised():
    net = benchmark_net("7am")
    dg = net.sgen.index[net.sgen.name.isin(DGS)].to_numpy()
    assert runopp_extras(net, dg) is None  # the benchmark: the same problem
    from mvmpc.control.opf_solver import has_branch_limits

    n = copy.deepcopy(net)
    n.line["max_loading_percent"] = np.nan  # a column without numbers adds nothing
    assert not has_branch_limits(n)
    n.line.loc[n.line.index[0], "in_service"] = False
    n.line.loc[n.line.index[0], "max_loading_percent"] = 80.0  # out of service: nothing
    assert not has_branch_limits(n)
    n.line.loc[n.line.index[1], "max_loading_percent"] = 0.0  # 0: unlimited in pandapower
    assert not has_branch_limits(n)
    n.line.loc[n.line.index[2], "max_loading_percent"] = 100.0
    assert has_branch_limits(n)
    n.trafo["max_loading_percent"] = 100.0  # checked after the solve, not a reason for runopp
    assert runopp_extras(n, dg) is None
    n = copy.deepcopy(net)
    n.ext_grid["max_q_mvar"] = 5.0
    assert "net.ext_grid.max_q_mvar" in runopp_extras(n, dg)
    n = copy.deepcopy(net)
    n.sgen["reactive_capability_curve"] = n.sgen.name == "DG1"  # not a manipulated DG
    assert runopp_extras(n, dg) is None
    n.sgen["reactive_capability_curve"] = n.sgen.name == "DG6"
    assert "capability curves" in runopp_extras(n, dg)


def test_array_model_disagreeing_with_runpp_falls_back_to_runopp(monkeypatch):
    """If the confirming runpp differs from the array power flow, the arrays do not represent
    the net: the result is the runopp path's, with the reason in the message."""
    net = benchmark_net("7pm")
    old = opf_references(net, SETUP, OPFConfig(solver="pandapower"), cache=False)
    monkeypatch.setattr(opf, "_ARRAY_CHECK_PU", -1.0)
    res = opf_references(net, SETUP, cache=False)
    assert res.q_mvar == old.q_mvar and res.v_ref_pu == old.v_ref_pu
    assert res.message.startswith(old.message)
    assert "the array power flow and runpp differ" in res.message
    assert res.n_opf_solves == old.n_opf_solves + 1


def test_a_failed_first_start_is_retried_from_the_callers_q(monkeypatch):
    """As runopp is tried from a flat and a power-flow start, a failed SLSQP solve is retried
    once from the caller's Q (here 0): the same optimum, two solves counted."""
    net = benchmark_net("7am")
    want = opf_references(net, SETUP, cache=False)
    real = ReactivePowerOPF.solve
    starts = []

    def flaky(self, v_min_pu, v_max_pu, q0_mvar=None):
        starts.append(None if q0_mvar is None else np.array(q0_mvar))
        sol = real(self, v_min_pu, v_max_pu, q0_mvar)
        if len(starts) == 1:
            return dataclasses.replace(sol, converged=False, message="made to fail")
        return sol

    monkeypatch.setattr(ReactivePowerOPF, "solve", flaky)
    got = opf_references(net, SETUP, cache=False)
    assert starts[0] is None and np.array_equal(starts[1], np.zeros(len(DGS)))
    assert got.status == "optimal" and got.n_opf_solves == 2
    for d in DGS:
        assert abs(got.q_mvar[d] - want.q_mvar[d]) <= 1e-6
    starts.clear()
    monkeypatch.setattr(ReactivePowerOPF, "solve", lambda self, lo, hi, q0=None: (
        starts.append(q0), dataclasses.replace(real(self, lo, hi, q0), converged=False,
                                               message="made to fail"))[1])
    failed = opf_references(net, SETUP, OPFConfig(relax_max_pu=0.0), cache=False)
    assert failed.status == "fallback" and failed.n_opf_solves == 2
    assert "the array OPF did not converge (SLSQP: made to fail)" in failed.message
