"""The lumped-mass cable plant: pure model (:mod:`plant_fmu.cable_model`) and its FMU."""
from .cable_model import CableModel, CableParams, ZohStepper, equilibrium, expm, state_space

__all__ = ["CableModel", "CableParams", "ZohStepper", "equilibrium", "expm", "state_space"]
