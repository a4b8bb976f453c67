"""The paper's experiments as data: Table 1 (Experiment 1) and Experiment 2's load disconnection.

Times in s, powers in MW. "50 % increase of the load active and reactive power with respect to
nominal values" is a scale of 1.5 of the load's initial (Table 8) P and Q; a "DG active power step
variation with final value X MW" is a step of that DG's active-power reference to X.
"""

from __future__ import annotations

from mvmpc.plant.events import DGPowerStep, Event, LoadDisconnect, LoadScale

EXPERIMENT1_DURATION_S = 800.0
EXPERIMENT2_DURATION_S = 800.0
EXPERIMENT2_DWELL_TIME_S = 75.0


def experiment1_events() -> list[Event]:
    """Table 1 of the paper."""
    return [
        LoadScale(20.0, "N32.2", 1.5),
        DGPowerStep(100.0, "DG2", 1.75),
        LoadScale(150.0, "N08", 2.0),
        DGPowerStep(200.0, "DG5", 3.75),
        LoadScale(300.0, "N16", 0.5),
        DGPowerStep(600.0, "DG8", 3.0),
    ]


def experiment2_events() -> list[Event]:
    """Experiment 2: loads N03 and N18 disconnected at 180 s."""
    return [LoadDisconnect(180.0, "N03"), LoadDisconnect(180.0, "N18")]
