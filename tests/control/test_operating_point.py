"""The measured operating point and the re-linearisation policy: when a controller re-linearises,
and the tap effects it asks for only when it is about to command a step (against pandapower)."""

from __future__ import annotations

import copy

import numpy as np
import pandapower as pp
import pytest

from mvmpc.control.operating_point import RefreshPolicy, Relinearisation
from mvmpc.network import benchmark_net
from mvmpc.network.benchmark import OLTC_NAME
from mvmpc.network.sensitivity import NetworkLinearisation


@pytest.fixture(scope="module")
def lin():
    return NetworkLinearisation(benchmark_net("7am"), oltc=OLTC_NAME)


def test_tap_effects_are_computed_on_demand_once_per_linearisation(lin):
    relin = Relinearisation(lin, RefreshPolicy())
    p, q = lin.dg_p_mw * 0.8, lin.dg_q_mvar.copy()
    sens = relin.update(0.0, p, q, -2)
    assert sens.dv_dtaps == {}  # not computed by the linearisation itself
    ups, downs = relin.tap_effects()
    assert relin.tap_effects()[0] is ups  # kept until the next linearisation
    # the same as the eager computation, and as pandapower at the next tap positions
    eager = lin.at(p, q, tap=-2, with_tap=True)
    np.testing.assert_allclose(ups[OLTC_NAME], eager.dv_dtaps[OLTC_NAME], atol=1e-12)
    np.testing.assert_allclose(downs[OLTC_NAME], eager.dv_dtaps_down[OLTC_NAME], atol=1e-12)
    net = benchmark_net("7am")
    net.sgen["p_mw"] = [dict(zip(lin.dg_names, p, strict=True))[n] for n in net.sgen.name]
    tr = net.trafo.index[net.trafo.name == OLTC_NAME][0]
    vm = {}
    for t in (-2, -1):
        other = copy.deepcopy(net)
        other.trafo.at[tr, "tap_pos"] = t
        pp.runpp(other, tolerance_mva=1e-11, numba=False)
        vm[t] = dict(zip(other.bus.name, other.res_bus.vm_pu, strict=True))
    rows = sens.rows(["N05", "N18", "N32"])
    expected = [vm[-1][b] - vm[-2][b] for b in ("N05", "N18", "N32")]
    np.testing.assert_allclose(ups[OLTC_NAME][rows], expected, atol=1e-7)
    relin.update(2.0, p * 1.1, q, -2)  # a new linearisation forgets them
    assert relin.tap_effects()[0] is not ups


def test_due_follows_the_policy(lin):
    relin = Relinearisation(lin, RefreshPolicy(p_fraction=0.1, period_s=100.0))
    p, q = lin.dg_p_mw.copy(), lin.dg_q_mvar.copy()
    assert relin.due(0.0, p, q, -3)  # never linearised
    relin.update(0.0, p, q, -3)
    assert not relin.due(2.0, p, q, -3)
    assert relin.due(2.0, p, q, -2)  # the tap moved
    assert relin.due(2.0, p, q, {OLTC_NAME: -2})
    assert not relin.due(2.0, p, q, {OLTC_NAME: -3})
    moved = p.copy()
    j = int(np.argmax(lin.dg_sn_mva))
    moved[j] += 0.09 * lin.dg_sn_mva[j]
    assert not relin.due(2.0, moved, q, -3)  # below the fraction of the rating
    moved[j] += 0.02 * lin.dg_sn_mva[j]
    assert relin.due(2.0, moved, q, -3)
    assert relin.due(2.0, p, q + 0.11 * lin.dg_sn_mva, -3)  # Q counts too
    assert relin.due(100.0, p, q, -3)  # the period
    with pytest.raises(RuntimeError, match="update"):
        Relinearisation(lin, RefreshPolicy()).tap_effects()
