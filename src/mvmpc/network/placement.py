"""Search for DG nodes that reproduce the paper's steady-state facts (Figure 2 is missing).

The facts (Section III of the paper, with DG1-DG3 at unity power factor):

1. 7am, all DGs at unity power factor: N18 is slightly above the band, in (1.10, 1.12] p.u., and the
   other ten controlled nodes are inside [0.90, 1.10];
2. 7am: absorbing reactive power on the manipulated DGs (one common power factor >= 0.6) can bring
   all eleven controlled nodes inside [0.90, 1.10];
3. 1am: N18 stays above 1.10 p.u. even with the manipulated DGs at power factor 0.6 (the case the
   paper reports as infeasible).

The admittance matrix does not depend on where the DGs are, so it is factorised once and each
candidate costs a few fixed-point power flows (about a millisecond each).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from mvmpc.conventions import q_from_pf
from mvmpc.network.arrays import network_arrays
from mvmpc.network.benchmark import benchmark_net
from mvmpc.network.control_setup import ControlSetup, control_setup
from mvmpc.network.powerflow import FactorisedNetwork

PF_SCAN = (0.95, 0.9, 0.85, 0.8, 0.7, 0.6)


@dataclass(frozen=True)
class PlacementFacts:
    """How a DG placement scores on the paper's facts (voltages in p.u.)."""

    n18_7am_unity: float
    max_other_7am_unity: float
    min_7am_unity: float
    pf_bringing_7am_in_band: float | None
    n18_1am_pf_min: float

    @property
    def ok(self) -> bool:
        """True when all three facts hold."""
        return (
            1.10 < self.n18_7am_unity <= 1.12
            and self.max_other_7am_unity <= 1.10
            and self.min_7am_unity >= 0.90
            and self.pf_bringing_7am_in_band is not None
            and self.n18_1am_pf_min > 1.10
        )


class PlacementEvaluator:
    """Evaluate placements on the benchmark with one factorisation per hour."""

    def __init__(self, setup: ControlSetup | None = None) -> None:
        self.setup = setup or control_setup()
        self._hours = {}
        for hour in ("1am", "7am"):
            a = network_arrays(benchmark_net(hour))
            self._hours[hour] = (a, FactorisedNetwork(a.ybus, a.slacks))
        a = self._hours["7am"][0]
        self._ctrl = np.array([a.bus_pos(n) for n in self.setup.controlled_nodes])
        self._n18 = list(self.setup.controlled_nodes).index("N18")
        self._manip = np.array([a.sgen_names.index(d) for d in self.setup.manipulated_dgs])

    def _vm(self, hour: str, bus_of_dg: np.ndarray, pf: float) -> np.ndarray:
        a, fac = self._hours[hour]
        s = a.sgen_s_pu.copy()
        s[self._manip] = s[self._manip].real + 1j * q_from_pf(s[self._manip].real, pf)
        s_fixed = np.zeros(len(a.bus_names), dtype=complex)
        np.add.at(s_fixed, bus_of_dg, s)
        v, _, _, ok = fac.solve(a.v_slacks, s_fixed, a.load_bus, a.load_s_pu, a.load_zip)
        if not ok:
            return np.full(len(self._ctrl), np.nan)
        return np.abs(v[self._ctrl])

    def evaluate(self, placement: Mapping[str, str]) -> PlacementFacts:
        """Score ``placement`` (DG name -> MV node name)."""
        a = self._hours["7am"][0]
        bus_of_dg = np.array([a.bus_pos(placement[d]) for d in a.sgen_names])
        vm = self._vm("7am", bus_of_dg, 1.0)
        others = np.delete(vm, self._n18)
        pf_ok = None
        for pf in PF_SCAN:
            v = self._vm("7am", bus_of_dg, pf)
            if np.all((v >= 0.90) & (v <= 1.10)):
                pf_ok = pf
                break
        v1 = self._vm("1am", bus_of_dg, self.setup.pf_min)
        return PlacementFacts(
            n18_7am_unity=float(vm[self._n18]), max_other_7am_unity=float(others.max()),
            min_7am_unity=float(vm.min()), pf_bringing_7am_in_band=pf_ok,
            n18_1am_pf_min=float(v1[self._n18]),
        )


def search_placements(
    n_samples: int = 2000, seed: int = 0, evaluator: PlacementEvaluator | None = None
) -> list[tuple[dict[str, str], PlacementFacts]]:
    """Random search over placements that respect Table 2's feeders (one DG per node).

    Returns the placements that satisfy every fact, best first (N18 at 7am closest to 1.11 p.u.).
    """
    ev = evaluator or PlacementEvaluator()
    a = ev._hours["7am"][0]
    import pandas as pd  # edge only: read which feeder each DG and node belongs to

    net = benchmark_net("7am")
    feeder_of_bus = dict(zip(net.bus.name, net.bus.feeder, strict=True))
    nodes = {
        f: sorted(n for n, fb in feeder_of_bus.items() if fb == f and n.startswith("N"))
        for f in (1, 2)
    }
    dg_feeder = pd.Series(net.sgen.feeder.to_numpy(), index=net.sgen.name)
    rng = np.random.default_rng(seed)
    found = []
    for _ in range(n_samples):
        placement = {}
        for f in (1, 2):
            dgs = [d for d in a.sgen_names if dg_feeder[d] == f]
            chosen = rng.choice(nodes[f], size=len(dgs), replace=False)
            placement.update({d: str(n) for d, n in zip(dgs, chosen, strict=True)})
        facts = ev.evaluate(placement)
        if facts.ok:
            found.append((placement, facts))
    found.sort(key=lambda pf: abs(pf[1].n18_7am_unity - 1.11))
    return found
