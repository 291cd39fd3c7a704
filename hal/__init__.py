"""Hardware abstraction: the driver contract, the drivers, and the physical model of the rig.

`hal` never imports `pneuctl`; drivers know nothing about control.
"""

from hal.contract import (
                          Capabilities,
                          ConfigCheck,
                          CycleInfo,
                          Driver,
                          DriverError,
                          GroundTruth,
                          LifecycleError,
                          LifecycleState,
                          SensorSample,
                          SensorStatus,
                          TransientDriverError,
                          ValveCommand,
)
from hal.registry import DriverSpec
from hal.registry import available as available_drivers
from hal.registry import create as create_driver

__all__ = ["Capabilities", "ConfigCheck", "CycleInfo", "Driver", "DriverError", "DriverSpec", "GroundTruth",
           "LifecycleError", "LifecycleState", "SensorSample", "SensorStatus", "TransientDriverError",
           "ValveCommand", "available_drivers", "create_driver"]
