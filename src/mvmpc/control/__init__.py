"""Controllers: the impulse-response MPC, the slack-driven OLTC logic and the OPF references.

Nothing here imports :mod:`mvmpc.plant`: controllers see measurements and models only.
"""

from mvmpc.control.mpc import ImpulseResponseMPC, MPCConfig, MPCStepResult
from mvmpc.control.oltc import OLTCConfig, SlackOLTCLogic
from mvmpc.control.qp import DAQPSolver, QPResult

__all__ = [
    "DAQPSolver",
    "ImpulseResponseMPC",
    "MPCConfig",
    "MPCStepResult",
    "OLTCConfig",
    "QPResult",
    "SlackOLTCLogic",
]
