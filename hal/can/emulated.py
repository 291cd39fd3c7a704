"""`can-emulated`: the `can` driver against its device emulator in this process, for lockstep.

Why a driver of its own rather than a flag of `can`: scenarios (`pneuctl sim`) need a driver
that simulates the plant (`DriverSpec.simulated`) and gives it to them (`Driver.simulation`) so
the scenario's environment events reach it, and a spec's `simulated` is a property of the
driver, not of a config value. This driver *is* the `can` driver (every frame goes through python-can's
`virtual` interface, packed and unpacked by the same layouts, judged by the same code); it
only adds the emulator on the other end of a private virtual channel and runs it at the
points where a real node would act, single-threaded and deterministic:

    read(cycle k)   the emulator's time moves to the cycle's start (the plant holds the
                    voltages of command k-1), then CanDriver.read drains the bus
    write(cycle k)  CanDriver.write sends ValveCommand; the emulator takes it at once (zero
                    transport time): the sensor node samples the plant now and answers,
                    the valve node applies the new voltages

So in lockstep the plant and the valves run exactly as with `sil`, and the only differences
are the CAN ones: the sample read in cycle k is the one taken at cycle k-1's command (one cycle
old) and the frames' quantisation. Its own section is the config's `can:` (the frames, checked
as the can driver's); being simulated, it reads the plant simulation's section (`sil:`, the
emulator's plant, with every check of the simulated plant). The emulator's time runs on the
loop's simulated ns in lockstep and on the monotonic clock in real time.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

from hal.can.config import CanConfig
from hal.can.driver import CanDriver, check_section
from hal.can.emulator import DeviceEmulator
from hal.configfile import ConfigError
from hal.contract import (
    Capabilities,
    ConfigCheck,
    CycleInfo,
    DoctorCheck,
    GroundTruth,
    SensorSample,
    Simulation,
    ValveCommand,
)
from hal.model.params import ModelParams
from hal.sil.plant import Plant
from hal.sil.simulation import section_of


class CanEmulatedDriver(CanDriver):
    name = "can-emulated"

    def __init__(self, section: CanConfig, period: float, plant: Plant, safe: tuple[float, float]):
        super().__init__(section, period)
        self.plant = plant
        self.node_safe = safe
        self.emulator: DeviceEmulator | None = None
        self._node_bus: Any = None
        self._truth = GroundTruth()
        self._origin: int | None = None

    @classmethod
    def from_config(cls, config: Any) -> CanEmulatedDriver:
        sil = section_of(config)
        if sil.faults:
            raise ConfigError("sil.faults: the can-emulated driver injects bus faults (can.emulator.faults), not "
                              "the sil driver's sensor faults; move them or use driver: sil")
        section = getattr(config, "can", None) or CanConfig()
        errors, _, _ = check_section(section, config.loop.period)
        if errors:
            raise ConfigError([f"can.{path}: {msg}" for path, msg in errors])
        plant = Plant(ModelParams.from_config(config.plant), sil)
        return cls(section, config.loop.period, plant, config.plant.valve.safe_command)

    @classmethod
    def check_config(cls, section: Any, period: float) -> ConfigCheck:
        out = super().check_config(section, period)
        out.summary.append("can-emulated the can driver against its device emulator in this process (python-can "
                           "virtual bus)")
        return out

    @classmethod
    def doctor(cls, config: Any) -> list[DoctorCheck] | None:
        return None  # its bus is python-can's virtual one in this process: no interface to check

    @property
    def capabilities(self) -> Capabilities:
        return replace(super().capabilities, ground_truth=True)

    def _open_bus(self) -> Any:
        import can

        assert self.layouts is not None
        channel = f"pneuctl-can-emulated-{id(self):x}"  # private: parallel drivers never share frames
        self._node_bus = can.Bus(interface="virtual", channel=channel)
        host = can.Bus(interface="virtual", channel=channel)
        self.emulator = DeviceEmulator(self.section, self.layouts, self.plant, self._node_bus, self.node_safe)
        self.emulator.start()
        return host

    def _on_close(self) -> None:
        try:
            super()._on_close()
        finally:
            bus, self._node_bus = self._node_bus, None
            if bus is not None:
                bus.shutdown()

    def _service(self) -> None:
        if self.emulator is not None:
            self.emulator.poll()

    def _now(self, cycle: CycleInfo) -> int:
        """The emulator's time for this call: no time passes in a lifecycle write (activate,
        deactivate); the loop's simulated ns in lockstep; monotonic ns in real time."""
        emu = self.emulator
        assert emu is not None
        if cycle.period_ns == 0:
            return emu.t_ns
        if cycle.lockstep:
            return cycle.start_ns
        if self._origin is None:
            self._origin = cycle.start_ns - emu.t_ns
        return time.monotonic_ns() - self._origin

    def read(self, cycle: CycleInfo) -> SensorSample:
        emu = self.emulator
        assert emu is not None
        emu.advance_to(self._now(cycle))
        return super().read(cycle)

    def write(self, cmd: ValveCommand, cycle: CycleInfo) -> None:
        emu = self.emulator
        assert emu is not None
        try:
            super().write(cmd, cycle)
        finally:
            emu.poll(self._now(cycle))

    def truth(self) -> GroundTruth:
        return self.plant.truth(self._truth)

    @property
    def simulation(self) -> Simulation:
        return self.plant

