"""mv_oberrhein in closed loop with both of its HV/MV substations, one OLTC each.

External grid 0 is set 1 % lower than shipped, so that substation 0's busbar starts inside
the relay's band (1.00 ± 0.0125 p.u.) and substation 1's (1.029 p.u.) above it: each
substation's relay must act on its own transformer only, and the reports must show both taps.
"""

from __future__ import annotations

import json

import pandas as pd
import pytest

from mvmpc.network.sources import load_source
from mvmpc.network.user_config import control_config_from_mapping
from mvmpc.plant.events import LoadScale
from mvmpc.studies.compare import CompareRun, compare

OLTCS = ("HV/MV Transformer 0", "HV/MV Transformer 1")


@pytest.mark.slow
def test_mv_oberrhein_closed_loop_with_both_substations(tmp_path):
    net = load_source("pandapower:mv_oberrhein").net
    net.ext_grid.loc[net.ext_grid.index[0], "vm_pu"] = 0.99
    # two DGs per substation, the largest of each (mvmpc's own split of the feeders)
    cfg0 = control_config_from_mapping({"manipulated_dgs": [str(net.sgen.name.iloc[0])]}, net)
    by_sub = []
    for c in cfg0.oltcs:
        own = net.sgen[net.bus.name.loc[net.sgen.bus].isin(c.buses).to_numpy()]
        by_sub += [str(n) for n in own.sort_values("sn_mva").name.iloc[-2:]]
    at = [str(net.bus.name.at[int(b)]) for b in net.sgen.set_index("name").bus.loc[by_sub]]
    cfg = control_config_from_mapping({"manipulated_dgs": by_sub, "controlled_buses": at,
                                       "measured_disturbance_dgs": []}, net)
    assert [c.name for c in cfg.oltcs] == list(OLTCS)
    busbars = [c.busbar for c in cfg.oltcs]
    load = str(net.load.sort_values("p_mw").name.iloc[-1])
    run = CompareRun("step", 1, "base", 120.0, (LoadScale(60.0, load, 1.3),))
    out = compare(tmp_path, net=cfg.net, setup=cfg.setup, runs=[run],
                  strategies=["relay", "mpc"], figures=False)
    rows = {r["strategy"]: r for r in out["rows"]}
    assert all(r["status"] == "ok" for r in rows.values())
    record = json.loads((tmp_path / "compare.json").read_text())
    assert [o["name"] for o in record["oltcs"]] == list(OLTCS)
    # each relay on its own busbar: substation 1 lowers its busbar, substation 0 holds
    relay_taps = record["taps_per_oltc"]["step"]["relay"]
    assert relay_taps[OLTCS[0]] == 0 and relay_taps[OLTCS[1]] >= 1
    assert rows["relay"]["tap_operations_per_oltc"] == relay_taps
    assert rows["relay"]["tap_operations"] == relay_taps[OLTCS[1]]
    # mvmpc's MPC: one coordinator per OLTC, its busbar rule on its own busbar
    assert rows["mpc"]["tap_operations_per_oltc"][OLTCS[0]] == 0
    traces = pd.read_csv(tmp_path / "compare_traces.csv")
    for name in OLTCS:
        assert f"tap_pos:{name}" in traces
    relay = traces[traces.strategy == "relay"]
    first, last = relay[f"tap_pos:{OLTCS[1]}"].iloc[[0, -1]]
    assert last == first + relay_taps[OLTCS[1]]  # every step lowered substation 1's busbar
    assert relay[f"tap_pos:{OLTCS[0]}"].nunique() == 1
    md = (tmp_path / "compare.md").read_text()
    assert "Tap operations per OLTC" in md and "OLTC relays " + ", ".join(busbars) in md
    assert record["strategies"]["relay"]["label"].startswith("OLTC relays")
