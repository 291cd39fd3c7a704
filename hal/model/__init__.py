"""The physical model of the rig, shared by the SIL plant and the force controller."""

from hal.model.params import ModelParams, PlantConfig

__all__ = ["ModelParams", "PlantConfig"]
