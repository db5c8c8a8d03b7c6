"""The numba FLIP simulator. Imports numpy and numba only (no torch, no hydra)."""

from neuroflip.sim.errors import ConfigError, SimulationError
from neuroflip.sim.grid import AIR, FLUID, SOLID, Grid

__all__ = ["AIR", "FLUID", "SOLID", "Grid", "ConfigError", "SimulationError"]
