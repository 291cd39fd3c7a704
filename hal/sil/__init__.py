"""Software-in-the-loop plant: the simulated joint and the `sil` driver."""

from hal.sil.plant import Contact, Plant, PlantDivergedError, PlantState

__all__ = ["Contact", "Plant", "PlantDivergedError", "PlantState"]
