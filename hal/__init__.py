"""Hardware abstraction: the driver contract, the drivers, and the physical model of the rig.

`hal` never imports `pneuctl`; drivers know nothing about control.
"""

from hal.contract import (
                          Capabilities,
                          ConfigCheck,
                          CycleInfo,
                          DoctorCheck,
                          Driver,
                          DriverError,
                          GroundTruth,
                          LifecycleError,
                          LifecycleState,
                          SensorNoise,
                          SensorSample,
                          SensorStatus,
                          Simulation,
                          TransientDriverError,
                          ValveCommand,
)
from hal.registry import DriverSpec
from hal.registry import available as available_drivers
from hal.registry import create as create_driver

__all__ = ["Capabilities", "ConfigCheck", "CycleInfo", "DoctorCheck", "Driver", "DriverError", "DriverSpec",
           "GroundTruth", "LifecycleError", "LifecycleState", "SensorNoise", "SensorSample", "SensorStatus",
           "Simulation", "TransientDriverError", "ValveCommand", "available_drivers", "create_driver"]
