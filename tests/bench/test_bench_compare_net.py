"""``mvmpc bench net``: the stages add up to the whole, and only the stages that ran appear."""

from __future__ import annotations

import pandapower as pp
import pytest

from mvmpc.bench.compare_net import STAGES, bench_compare_net, format_bench_compare_net
from mvmpc.cli import main


@pytest.mark.slow
def test_bench_net_stages_add_up(make_nets, tmp_path):
    path = tmp_path / "cigre.json"
    pp.to_json(make_nets.cigre_mv(), str(path))
    labels = []
    r = bench_compare_net(str(path), quick=True, strategies=["no_control", "mpc"],
                          progress=labels.append)
    assert r["strategies"] == ["no_control", "mpc"] and r["runs"] == ["auto"]
    # nothing identified, no OPF: those stages did not run
    assert list(r["stages"]) == [s for s in STAGES if s not in (
        "pf identification", "Q identification", "OPF references")]
    assert sum(v["wall_s"] for v in r["stages"].values()) == pytest.approx(r["wall_s"])
    assert sum(v["cpu_s"] for v in r["stages"].values()) == pytest.approx(r["cpu_s"])
    assert set(r["runs_wall_s"]) == {"no_control", "mpc"}
    assert sum(r["runs_wall_s"].values()) == pytest.approx(r["stages"]["runs"]["wall_s"])
    assert "auto mpc" in labels
    text = format_bench_compare_net(r)
    assert "--quick" in text and "runs per strategy" in text


def test_bench_net_needs_a_net(capsys):
    assert main(["bench", "net"]) == 2
    assert "--net" in capsys.readouterr().err
