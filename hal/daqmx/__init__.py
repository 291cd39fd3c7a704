"""The NI-DAQmx driver (`driver: daqmx`) and its simulated device (`driver: daqmx-sim`).

    hal.daqmx.config     the `daqmx:` section's schema (imports without nidaqmx)
    hal.daqmx.scaling    volts <-> pascals, ticks <-> metres
    hal.daqmx.driver     DaqmxDriver on NI's nidaqmx package (optional extra pneuctl[daqmx])
    hal.daqmx.simulated  SIMULATION ONLY: a device behind nidaqmx's interpreter layer, backed by
                         the SIL plant, and the daqmx-sim driver that runs on it

Nothing here imports nidaqmx at import time: a config that does not use these drivers never
needs the package.
"""

from hal.daqmx.config import DaqmxConfig

__all__ = ["DaqmxConfig"]
