"""Hardware abstraction: the driver contract, the drivers, and the physical model of the rig.

`hal` never imports `pneuctl`; drivers know nothing about control.
"""

from hal.contract import Driver, DriverError, GroundTruth, LifecycleState, SensorSample, SensorStatus, ValveCommand
from hal.registry import available as available_drivers
from hal.registry import create as create_driver

__all__ = ["Driver", "DriverError", "GroundTruth", "LifecycleState", "SensorSample", "SensorStatus",
           "ValveCommand", "available_drivers", "create_driver"]
