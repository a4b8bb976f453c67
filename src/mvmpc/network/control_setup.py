"""The paper's control set-up (controlled nodes, manipulated DGs, measured disturbances) as data."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, replace
from importlib import resources


@dataclass(frozen=True)
class ControlSetup:
    """Which signals the MPC sees and moves (Section III of the paper).

    Attributes
    ----------
    controlled_nodes : tuple of str
        Buses whose voltage magnitudes (p.u.) are controlled outputs.
    manipulated_dgs : tuple of str
        DGs whose power-factor references (absorbing, (0, 1]) the MPC sets.
    measured_disturbance_dgs : tuple of str
        DGs whose P (MW) and Q (Mvar, + injected) are measured disturbances.
    sampling_time_s : float
        Controller sampling time T (s).
    impulse_response_length : int
        Number M of impulse-response coefficients.
    prediction_horizon, control_horizon : int
        N and Nu.
    v_min_pu, v_max_pu : float
        Voltage band (p.u.).
    pf_min, pf_max : float
        Power-factor reference bounds.
    """

    controlled_nodes: tuple[str, ...]
    manipulated_dgs: tuple[str, ...]
    measured_disturbance_dgs: tuple[str, ...]
    sampling_time_s: float = 2.0
    impulse_response_length: int = 90
    prediction_horizon: int = 10
    control_horizon: int = 2
    v_min_pu: float = 0.9
    v_max_pu: float = 1.1
    pf_min: float = 0.6
    pf_max: float = 1.0

    def __post_init__(self) -> None:
        overlap = set(self.manipulated_dgs) & set(self.measured_disturbance_dgs)
        if overlap:
            raise ValueError(f"DGs cannot be both manipulated and measured disturbances: {overlap}")
        if not self.controlled_nodes or not self.manipulated_dgs:
            raise ValueError("a control set-up needs at least one controlled node and one DG")
        if self.sampling_time_s <= 0:
            raise ValueError(f"sampling_time_s must be > 0, got {self.sampling_time_s}")
        if not 1 <= self.control_horizon <= self.prediction_horizon <= self.impulse_response_length:
            raise ValueError(
                "need 1 <= control_horizon <= prediction_horizon <= impulse_response_length, got "
                f"{self.control_horizon}, {self.prediction_horizon}, {self.impulse_response_length}"
            )
        if not self.v_min_pu < self.v_max_pu:
            raise ValueError("v_min_pu must be below v_max_pu")
        if not 0.0 < self.pf_min <= self.pf_max <= 1.0:
            raise ValueError("need 0 < pf_min <= pf_max <= 1")

    def with_(self, **changes) -> ControlSetup:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


def control_setup() -> ControlSetup:
    """The paper's default control set-up, read from ``control_setup.toml``."""
    path = resources.files("mvmpc.network").joinpath("data", "control_setup.toml")
    with path.open("rb") as fh:
        raw = tomllib.load(fh)
    for key in ("controlled_nodes", "manipulated_dgs", "measured_disturbance_dgs"):
        raw[key] = tuple(raw[key])
    return ControlSetup(**raw)
