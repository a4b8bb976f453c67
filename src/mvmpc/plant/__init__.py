"""The dynamic (RMS) plant: a nonlinear AC network with dynamic DGs, AVRs, loads and an OLTC."""

from mvmpc.plant.devices import LoadModel, MachineData, PlantConfig
from mvmpc.plant.simulator import PLANT_VERSION, Plant, SimulationError

__all__ = ["PLANT_VERSION", "LoadModel", "MachineData", "Plant", "PlantConfig", "SimulationError"]
