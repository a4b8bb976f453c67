"""mvmpc.network.net_copy.copy_net against copy.deepcopy (pandapower's own deep copy)."""

from __future__ import annotations

import copy

import pandapower as pp
import pandapower.networks as pn
import pandas as pd
from pandapower.toolbox import nets_equal

from mvmpc.network import benchmark_net
from mvmpc.network.net_copy import copy_net


def _same_tables(a, b) -> None:
    assert set(a.keys()) == set(b.keys())
    for key, value in a.items():
        if isinstance(value, pd.DataFrame):
            assert value.dtypes.equals(b[key].dtypes), key
            assert value.index.equals(b[key].index), key


def test_the_copy_is_pandapowers_deep_copy_and_shares_no_table():
    net = benchmark_net("7am")
    pp.runpp(net)  # results and pandapower's private entries are copied too
    fast, ref = copy_net(net), copy.deepcopy(net)
    assert type(fast) is type(net)
    assert nets_equal(fast, ref, check_only_results=False)
    _same_tables(fast, ref)
    for key, value in fast.items():
        if isinstance(value, pd.DataFrame):
            assert value is not net[key], key
    assert vars(fast)["_allow_invalid_attributes"] == vars(ref)["_allow_invalid_attributes"]
    fast.load.loc[fast.load.index[0], "p_mw"] += 1.0
    fast.std_types["line"].clear()
    assert net.load.at[net.load.index[0], "p_mw"] == ref.load.at[ref.load.index[0], "p_mw"]
    assert net.std_types["line"] == ref.std_types["line"]


def test_a_net_with_a_controller_is_copied_as_pandapower_copies_it():
    from pandapower.control import ContinuousTapControl

    net = pn.example_simple()
    ContinuousTapControl(net, element_index=0, vm_set_pu=1.0)
    fast = copy_net(net)
    assert nets_equal(fast, copy.deepcopy(net), check_only_results=False)
    # the controller object itself is copied, not shared
    assert fast.controller.at[0, "object"] is not net.controller.at[0, "object"]
