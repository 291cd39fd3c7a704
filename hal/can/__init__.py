"""The CAN driver (`driver: can`), its frame database, bus-load budget and device emulator.

    hal.can.config     the `can:` section (CanConfig)
    hal.can.frames     the DBC read with cantools, turned into fixed struct layouts
    hal.can.busload    worst-case bus load of the loop's frames (classic CAN, CAN FD)
    hal.can.driver     CanDriver on python-can
    hal.can.emulator   the sensor and valve nodes with the SIL plant (pneuctl emulate-can)
    hal.can.emulated   `can-emulated`: CanDriver plus the emulator in one process (lockstep)
    hal.can.bridge     `pneuctl-unix`, a python-can interface over a Unix socket (two processes)

Imports stay lazy here: `hal.registry` loads the driver only for configs that ask for it.
"""
