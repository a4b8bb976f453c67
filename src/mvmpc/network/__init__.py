"""The benchmark network as data, its pandapower builder and fast power-flow kernels.

pandapower lives at this edge of the package; the layers above see arrays.
"""

from mvmpc.network.benchmark import benchmark_net
from mvmpc.network.control_setup import ControlSetup, control_setup
from mvmpc.network.tables import HOURS

__all__ = ["HOURS", "ControlSetup", "benchmark_net", "control_setup"]
