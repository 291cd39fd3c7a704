"""The `sil` driver: the simulated plant behind the same contract as the hardware drivers.

Each `read()` first lets the plant run, with the last written voltages held, for the time
since the previous read, then samples the sensors. In lockstep (`pneuctl sim`, tests) that
time is exactly one loop period, so a run is deterministic and faster than real time. A
real-time loop passes the time that actually elapsed (`elapsed=`), so a late cycle has the
physical consequence it would have on the rig.
"""

from __future__ import annotations

import time
from typing import Any

from hal.contract import Driver, GroundTruth, SensorSample, ValveCommand
from hal.model.params import ModelParams
from hal.registry import register
from hal.sil.config import SilConfig
from hal.sil.faults import FaultInjector
from hal.sil.plant import Plant


@register("sil")
class SilDriver(Driver):
    paces_loop = False

    def __init__(self, plant: Plant, period: float, realtime: bool = False):
        super().__init__()
        self.plant = plant
        self.loop_period = period
        self.realtime = realtime
        self._t_read = 0
        self.faults = FaultInjector(plant.sil.faults) if plant.sil.faults else None
        self._sample = SensorSample()
        self._truth = GroundTruth()
        self._u1 = self._u2 = 5.0
        self._first = True

    @classmethod
    def from_config(cls, config: Any, realtime: bool = False) -> "SilDriver":
        sil = getattr(config, "sil", None) or SilConfig()
        return cls(Plant(ModelParams.from_config(config.plant), sil), config.loop.period, realtime)

    def _on_activate(self) -> None:
        self._first = True

    def read(self, elapsed: float | None = None) -> SensorSample:
        """Advance the plant (one period in lockstep; the wall time since the last read in
        real time, or `elapsed` seconds when given), then sample the sensors."""
        if self.realtime:
            now = time.monotonic_ns()
            if elapsed is None and not self._first:
                elapsed = (now - self._t_read) / 1e9
            self._t_read = now
        if self._first:
            self._first = False  # the first sample is the initial state
        else:
            self.plant.advance(self._u1, self._u2, self.loop_period if elapsed is None else elapsed)
        s = self.plant.measure(self._sample)
        if self.faults is not None:
            self.faults.apply(s, self.plant.t)
        return s

    def write(self, cmd: ValveCommand) -> None:
        self._u1 = cmd.u1
        self._u2 = cmd.u2

    def truth(self) -> GroundTruth:
        return self.plant.truth(self._truth)

    @property
    def command(self) -> ValveCommand:
        """The voltages the simulated valves hold now."""
        return ValveCommand(self._u1, self._u2)
