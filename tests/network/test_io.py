"""Reading pandapower JSON nets (mvmpc.network.io): the nets pandapower's own parse makes."""

from __future__ import annotations

import json

import pandapower as pp
import pandas as pd
from pandapower.toolbox import nets_equal

from mvmpc.network import benchmark_net
from mvmpc.network.io import _empty_template, read_json_net


def test_tables_a_file_leaves_out_are_pandapowers_empty_ones(tmp_path):
    # the parse fills a copy of one empty net built per process: a file without some tables
    # (an older or hand-made one) gets the typed empty tables of pandapower's own parse, and
    # no parse leaves anything in the template for the next
    net = benchmark_net("7am")
    data = json.loads(pp.to_json(net))
    for table in ("motor", "storage", "shunt", "ward"):
        del data["_object"][table]
    p = tmp_path / "partial.json"
    p.write_text(json.dumps(data), encoding="utf-8")
    ours, fresh = read_json_net(p), pp.from_json(str(p))
    assert nets_equal(ours, fresh, check_only_results=False)
    for table in ("motor", "storage", "shunt", "ward", "bus", "load"):
        pd.testing.assert_frame_equal(ours[table], fresh[table])
    ours.motor.loc[0, "name"] = "written by a caller"
    ours.std_types["line"].clear()
    q = tmp_path / "other.json"
    q.write_text(json.dumps(data).replace('"N01"', '"N01 renamed"'), encoding="utf-8")
    assert nets_equal(read_json_net(q), pp.from_json(str(q)), check_only_results=False)
    assert nets_equal(_empty_template(), pp.create_empty_network(), check_only_results=False)
