"""Identify the paper's impulse-response model on mvmpc's RMS plant of a network.

Each experiment starts from a copy of one plant built at the operating point (manipulated DGs at
unity power factor, the others at their power-flow Q), so every experiment sees the same steady
state, as repeated experiments on a real network at the same hour would.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from typing import Literal

import pandapower as pp

from mvmpc.identification.experiments import (
    IdentificationConfig,
    ValidationResult,
    identify_fir,
    identify_step,
    validate_model,
)
from mvmpc.identification.model import ImpulseResponseModel
from mvmpc.network import benchmark_net, control_setup
from mvmpc.network.control_setup import ControlSetup
from mvmpc.plant import PLANT_VERSION, Plant, PlantConfig


@dataclass(frozen=True)
class IdentifyResult:
    """An identified model and how well it predicts a held-out experiment."""

    model: ImpulseResponseModel
    validation: ValidationResult | None
    wall_s: float
    config: IdentificationConfig = field(repr=False)

    def summary(self) -> dict:
        """JSON-ready summary: method, operating point, fit per output, wall time."""
        out = {
            "method": self.model.method, "operating_point": self.model.operating_point,
            "network": self.model.network, "M": self.model.M,
            "sampling_time_s": self.model.sampling_time_s, "wall_s": self.wall_s,
            "pf_step": self.config.pf_step, "p_step_frac": self.config.p_step_frac,
            "q_step_frac": self.config.q_step_frac,
            "validation_noise_std_vm_pu": self.config.noise_std_vm_pu,
            "seed": self.config.seed,
            "validation_seed": self.config.validation_seed,
        }
        if self.validation is not None:
            out["validation"] = {
                n: {"nrmse": float(v["nrmse"]), "vaf": float(v["vaf"])}
                for n, v in self.validation.summary().items()
            }
        return out


def network_label(net: pp.pandapowerNet) -> str:
    """The name stored in a model's ``network`` field (checked when a model is reused)."""
    return str(net.name or "unnamed network").split(" at ")[0].replace(" 1am", "").replace(
        " 7am", "").replace(" 1pm", "").replace(" 7pm", "")


def identify_on_net(
    net: pp.pandapowerNet,
    operating_point: str,
    *,
    method: Literal["step", "fir"] = "step",
    setup: ControlSetup | None = None,
    plant_config: PlantConfig | None = None,
    validate: bool = True,
    config: IdentificationConfig | None = None,
) -> IdentifyResult:
    """Identify the model of ``net`` with the paper's experiments (or a least-squares FIR fit).

    Parameters
    ----------
    net : pandapowerNet
        The operating point (loads, DG P) at which to identify.
    operating_point : str
        Label stored in the model (e.g. ``"7am"``).
    method : {"step", "fir"}
        ``"step"``: one step per input and disturbance channel (the paper's "simple
        experiments"); ``"fir"``: regularised least squares on one random-binary experiment with
        measurement noise.
    validate : bool
        Also run a held-out random-binary experiment and report NRMSE / VAF per output.
    """
    setup = setup or control_setup()
    w0 = time.perf_counter()
    base = Plant(net, plant_config, initial_pf=dict.fromkeys(setup.manipulated_dgs, 1.0))

    def make_plant() -> Plant:
        return copy.deepcopy(base)

    rating = dict(zip(net.sgen.name, net.sgen.sn_mva.astype(float), strict=True))
    cfg = config or IdentificationConfig.from_control_setup(setup, rating)
    label = network_label(net)
    kw = dict(operating_point=operating_point, network=label, plant_version=PLANT_VERSION)
    if method == "step":
        model = identify_step(make_plant, cfg, **kw).model
    elif method == "fir":
        model = identify_fir(make_plant, cfg, **kw).model
    else:
        raise ValueError(f"unknown identification method {method!r}; allowed: step, fir")
    val = validate_model(model, make_plant, cfg) if validate else None
    return IdentifyResult(model=model, validation=val, wall_s=time.perf_counter() - w0,
                          config=cfg)


def identify_benchmark(
    hour: str = "7am",
    *,
    method: Literal["step", "fir"] = "step",
    setup: ControlSetup | None = None,
    validate: bool = True,
) -> IdentifyResult:
    """:func:`identify_on_net` on the paper's benchmark at ``hour``."""
    return identify_on_net(benchmark_net(hour), hour, method=method, setup=setup,
                           validate=validate)
