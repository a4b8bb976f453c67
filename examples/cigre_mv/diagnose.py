"""Why the paper's pf MPC chatters on the CIGRE MV example, and which change stops it.

Run from the repository root (about 1.5 min on a 2-core machine)::

    python examples/cigre_mv/diagnose.py [--out /tmp/cigre_diag]

Part 1 (plant step tests) measures the RMS plant's static gain from WKA 7's power-factor reference
to the Bus 7 voltage at several pf levels and compares it with the identified model's gain
(identified like ``mvmpc compare`` does: one pf step 1 -> 0.95). Part 2 runs the automatic 800-s
run of ``examples/cigre_mv/config.yaml`` through :func:`mvmpc.studies.compare.compare` with the
paper's MPC and candidate fixes as custom strategies, and prints their KPIs (``compare.csv``
columns). Results are discussed in ``docs/networks.md`` ("Why the paper's MPC chatters on CIGRE
MV"). Diagnostic only: nothing here is used by the package.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
WIND = "WKA 7"
BUS = "Bus 7"
SMALL_PF_STEP = 0.002  # pf 1 -> 0.998: Q = -0.19 Mvar, the size of the chatter's moves
WINDOWS_S = ((0.0, 20.0), (20.0, 600.0), (600.0, 660.0), (660.0, 800.0))
SETTLE_S = 60.0  # the AVR closes in 2 s, the slowest machine mode in < 10 s: 60 s is steady


def _steady_v(net: Any, setpoints: Any, bus: str) -> tuple[float, float]:
    """Bus voltage (p.u.) and WKA 7's Q (Mvar) SETTLE_S after ``setpoints`` on a fresh plant."""
    from mvmpc.plant import Plant

    plant = Plant(net)
    if setpoints is not None:
        plant.apply(setpoints)
    plant.advance(SETTLE_S)
    m = plant.measure()
    i = list(m.dg_names).index(WIND)
    return float(m.vm([bus])[0]), float(m.q_mvar[i])


def step_tests(net: Any, model: Any) -> None:
    """Part 1: the plant's pf -> V gain at several pf levels against the model's."""
    from mvmpc.signals import Setpoints

    p = float(net.sgen.p_mw[net.sgen.name == WIND].iloc[0])
    v0, _ = _steady_v(net, None, BUS)
    v_q, _ = _steady_v(net, Setpoints(q_ref_mvar={WIND: -0.1}), BUS)
    dv_dq = (v_q - v0) / -0.1
    out = list(model.output_names)
    g = np.asarray(model.g)[:, out.index(BUS), 0]
    k_model = float(g.sum())
    print(f"\n== Part 1: plant step tests at the base point ({WIND} P = {p:.3f} MW, pf 1) ==")
    print(f"{BUS} at pf 1: {v0:.6f} p.u.; dV/dQ (Q 0 -> -0.1 Mvar): {dv_dq:.5f} p.u./Mvar")
    print(f"model ({model.input_names[0]} -> {BUS}): static gain {k_model:.4f} p.u. per unit pf, "
          f"first sample g1 = {g[0]:.4f} ({g[0] / k_model:.0%} of it)")
    print(f"{'pf':>7} {'Q (Mvar)':>9} {'dV (p.u.)':>10} {'secant':>8} {'local':>8} "
          f"{'local/model':>11}")
    for pf in (0.95, 0.99, 0.9957, 0.998, 0.9993, 0.9999):
        v, q = _steady_v(net, Setpoints(pf_ref={WIND: pf}), BUS)
        secant = (v - v0) / (pf - 1.0)
        # local slope: dV/dpf = dV/dQ * dQ/dpf, dQ/dpf = P / (pf^2 sqrt(1 - pf^2)) (absorbing)
        local = dv_dq * p / (pf * pf * math.sqrt(1.0 - pf * pf))
        print(f"{pf:7.4f} {q:9.4f} {v - v0:10.6f} {secant:8.4f} {local:8.4f} "
              f"{local / k_model:11.2f}")


class _ScaledModel(SimpleNamespace):
    """A duck-typed model (``g``, ``gamma``, names, T) for the custom MPC variants."""


def _variant_model(model: Any, *, g_scale: float = 1.0,
                   keep: tuple[str, ...] | None = None) -> _ScaledModel:
    out = list(model.output_names)
    idx = [out.index(b) for b in (keep or out)]
    return _ScaledModel(g=np.asarray(model.g)[:, idx, :] * g_scale,
                        gamma=np.asarray(model.gamma)[:, idx, :],
                        sampling_time_s=model.sampling_time_s,
                        output_names=tuple(out[i] for i in idx),
                        input_names=tuple(model.input_names),
                        disturbance_names=tuple(model.disturbance_names))


def _with_margin(v_ref: Any, setup: Any, margin: float) -> dict[str, float]:
    """OPF voltage references moved at least ``margin`` (p.u.) inside the band."""
    lo, hi = float(setup.v_min_pu) + margin, float(setup.v_max_pu) - margin
    return {b: min(max(float(v), lo), hi) for b, v in v_ref.items()}


def variants(setup: Any, small_model: Any) -> dict[str, Any]:
    """Custom strategy factories ``f(StrategyContext) -> Controller`` (Part 2)."""
    from mvmpc.control.mpc import MPCConfig
    from mvmpc.control.mpc_controller import MPCController, QModeMPCController
    from mvmpc.studies.compare import default_strategies

    base = default_strategies()
    band = {"v_min_pu": float(setup.v_min_pu), "v_max_pu": float(setup.v_max_pu),
            "prediction_horizon": int(setup.prediction_horizon),
            "control_horizon": int(setup.control_horizon),
            "pf_min": float(setup.pf_min), "pf_max": float(setup.pf_max)}

    def pf_mpc(name: str, *, g_scale: float = 1.0, margin: float = 0.0,
               keep: tuple[str, ...] | None = None, **cfg: Any) -> Any:
        def make(ctx: Any) -> Any:
            s = ctx.setup if keep is None else dataclasses.replace(ctx.setup,
                                                                    controlled_nodes=keep)
            model = _variant_model(ctx.model, g_scale=g_scale, keep=keep)
            v_ref = _with_margin(ctx.references.v_ref_pu, s, margin)
            return MPCController(model, s, v_ref, ctx.references.pf_ref,
                                 mpc=MPCConfig(**band, **{"lam": 0.0, **cfg}), name=name)
        return make

    def pf_mpc_model(name: str, model: Any, **cfg: Any) -> Any:
        def make(ctx: Any) -> Any:
            return MPCController(model, ctx.setup, ctx.references.v_ref_pu,
                                 ctx.references.pf_ref,
                                 mpc=MPCConfig(**band, **{"lam": 0.0, **cfg}), name=name)
        return make

    def q_mpc(name: str, *, margin: float = 0.0, **cfg: Any) -> Any:
        def make(ctx: Any) -> Any:
            r = ctx.q_references
            s = ctx.setup
            v_ref = _with_margin(r.v_ref_pu, s, margin)
            ratings = dict(zip(ctx.net.sgen.name, ctx.net.sgen.sn_mva.astype(float),
                               strict=True))
            kw = {k: band[k] for k in ("v_min_pu", "v_max_pu", "prediction_horizon",
                                       "control_horizon")}
            return QModeMPCController(ctx.q_model, s, v_ref, r.q_mvar, ratings,
                                      mpc=MPCConfig(u_min=-1.0, u_max=1.0, **kw, **cfg),
                                      name=name)
        return make

    no14 = tuple(b for b in setup.controlled_nodes if b != "Bus 14")
    return {
        "mpc_paper": base["mpc_paper"],
        "mpc_exact": base["mpc_exact"],
        "paper_no_bus14": pf_mpc("paper_no_bus14", keep=no14),
        "paper_margin_2mV": pf_mpc("paper_margin_2mV", margin=0.002),
        "paper_rdelta_10": pf_mpc("paper_rdelta_10", r_delta=10.0),
        "paper_rdelta_100": pf_mpc("paper_rdelta_100", r_delta=100.0),
        "paper_r_10": pf_mpc("paper_r_10", r=10.0),
        "paper_gain_x2": pf_mpc("paper_gain_x2", g_scale=2.0),
        "paper_gain_x4": pf_mpc("paper_gain_x4", g_scale=4.0),
        "paper_gain_x4_margin": pf_mpc("paper_gain_x4_margin", g_scale=4.0, margin=0.001),
        "paper_rdelta_10_margin": pf_mpc("paper_rdelta_10_margin", r_delta=10.0, margin=0.001),
        "paper_small_step_model": pf_mpc_model("paper_small_step_model", small_model),
        "mpc_q": base["mpc_q"],
        "mpc_q_best": base["mpc_q_best"],
        "q_margin_1mV": q_mpc("q_margin_1mV", margin=0.001),
        "q_margin_1mV_rdelta": q_mpc("q_margin_1mV_rdelta", margin=0.001, r_delta=1.0),
        "cosphi_p": base["cosphi_p"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/cigre_diag", help="output folder of the comparison")
    ap.add_argument("--skip-steps", action="store_true", help="skip part 1")
    args = ap.parse_args(argv)

    import pandas as pd

    from mvmpc.identification.run import identify_on_net
    from mvmpc.studies.compare import compare
    from mvmpc.studies.compare_config import load_compare_config

    cc = load_compare_config(HERE / "config.yaml", HERE / "net.json")
    t0 = time.perf_counter()
    model = identify_on_net(cc.net, "base", method="step", setup=cc.setup,
                            validate=False).model
    print(f"identified in {time.perf_counter() - t0:.1f} s")
    if not args.skip_steps:
        step_tests(cc.net, model)
    # the same experiment with a pf step of the size the MPC moves near pf 1 (1 -> 0.998)
    from mvmpc.identification.experiments import IdentificationConfig

    ratings = dict(zip(cc.net.sgen.name, cc.net.sgen.sn_mva.astype(float), strict=True))
    small = identify_on_net(cc.net, "base", method="step", setup=cc.setup, validate=False,
                            config=IdentificationConfig.from_control_setup(
                                cc.setup, ratings, pf_step=SMALL_PF_STEP)).model
    gb = np.asarray(small.g)[:, list(small.output_names).index(BUS), 0].sum()
    print(f"model identified with a pf step of {SMALL_PF_STEP}: static gain {gb:.4f} p.u./pf")

    print("\n== Part 2: the automatic run, paper MPC and candidate fixes ==")
    res = compare(args.out, model=model, net=cc.net, setup=cc.setup, runs=cc.runs,
                  strategies=variants(cc.setup, small), figures=False)
    df = pd.DataFrame(res["rows"])
    slack = {int(b) for b in cc.net.ext_grid.bus}
    assessed = {str(cc.net.bus.at[i, "name"]) for i in cc.net.bus.index
                if 1.0 < float(cc.net.bus.at[i, "vn_kv"]) <= 36.0 and int(i) not in slack}
    cols = ["strategy", "violation_integral_pus", "time_outside_s", "max_violation_pu",
            "dg_q_energy_mvarh", "losses_mwh", "osc_reversals", "pf_tv", "slack_time_s"]
    with pd.option_context("display.width", 200, "display.float_format", "{:.4g}".format):
        print(df[cols].to_string(index=False))
    print("\nviolation integral (p.u.*s, all MV buses, from the 1-s time series) per window:")
    print(f"{'strategy':>24} " + " ".join(f"{f'{a:g}-{b:g} s':>11}" for a, b in WINDOWS_S)
          + f" {'V7 min..max 660-800 s':>22}")
    for s in df.strategy:
        ts = pd.read_csv(Path(args.out) / "timeseries" / "auto" / f"{s}.csv")
        t = ts.t_s.to_numpy()
        vm = ts[[c for c in ts.columns if c.startswith("vm_pu:") and c[6:] in assessed]]
        lo, hi = float(cc.setup.v_min_pu), float(cc.setup.v_max_pu)
        # linear between the 1-s samples (as the KPI): integrate on a 10-ms grid
        tf = np.arange(t[0], t[-1] + 1e-9, 0.01)
        viol = np.zeros_like(tf)
        for c in vm.columns:
            v = np.interp(tf, t, vm[c].to_numpy())
            viol += np.maximum(v - hi, 0.0) + np.maximum(lo - v, 0.0)
        parts = []
        for a, b in WINDOWS_S:
            w = (tf >= a) & (tf <= b)
            parts.append(f"{np.trapezoid(viol[w], tf[w]):11.2e}")
        tail = ts[f"vm_pu:{BUS}"][t >= 660.0]
        print(f"{s:>24} " + " ".join(parts) + f"   {tail.min():.5f}..{tail.max():.5f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
