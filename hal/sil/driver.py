"""The `sil` driver: the simulated plant behind the same contract as the hardware drivers.

Each `read(cycle)` first lets the plant run, with the last written voltages held, through
the loop periods since the previous read, then samples the sensors. The plant advances by
cycle *index* (index difference x period), not by wall time: in lockstep (`pneuctl sim`,
tests) that is one period per cycle, so a run is deterministic and faster than real time;
in real time a cycle the loop missed after an overrun is a period the valves held their
voltages, as on the rig, and the samples of the missed cycles count as lost (the sample
index advances by them, as a hardware sample clock's would). The plant's
time therefore always equals the loop's k Ts, and each advance is a whole number of RK4
steps.
"""

from __future__ import annotations

from typing import Any

from hal.contract import (
    Capabilities,
    CycleInfo,
    Driver,
    GroundTruth,
    SafeConfirmation,
    SensorSample,
    Simulation,
    ValveCommand,
)
from hal.model.params import ModelParams
from hal.sil.faults import FaultInjector
from hal.sil.plant import Plant
from hal.sil.simulation import section_of

_CAPABILITIES = Capabilities(paces_loop=False, period=None, timebase="simulated", hardware_safe_state=False,
                             ground_truth=True)


class SilDriver(Driver):
    name = "sil"

    def __init__(self, plant: Plant, period: float):
        super().__init__()
        self.plant = plant
        self.loop_period = period
        self.faults = FaultInjector(plant.sil.faults) if plant.sil.faults else None
        self._sample = SensorSample()
        self._truth = GroundTruth()
        self._u1 = self._u2 = 5.0
        self._last_index: int | None = None
        self._index = 0
        self._lost = 0

    @classmethod
    def from_config(cls, config: Any) -> SilDriver:
        # no section of its own: the plant simulation's (hal.sil.simulation), as every simulated driver
        return cls(Plant(ModelParams.from_config(config.plant), section_of(config)), config.loop.period)

    @property
    def capabilities(self) -> Capabilities:
        return _CAPABILITIES

    def _on_configure(self) -> None:
        self.plant.truth(self._truth)  # a first call costs more than the others: not in cycle 0

    def _on_activate(self) -> None:
        self._last_index = None
        self._lost = 0

    def read(self, cycle: CycleInfo) -> SensorSample:
        """Advance the plant to cycle.index x period (the first read samples the initial
        state), then sample the sensors."""
        last = self._last_index
        k = cycle.index
        self._last_index = k
        if last is None:
            self._index = 1
            s = self.plant.measure(self._sample)
        elif k > last:
            n = k - last
            # advance and sample in one compiled call; u1, u2 are floats (write)
            s = self.plant.advance_and_measure(self._u1, self._u2, n * self.loop_period, self._sample)
            if n > 1:
                self._lost += n - 1
            self._index += n  # like a sample clock: the samples nobody read still count
        else:
            s = self.plant.measure(self._sample)
        s.index = self._index
        s.host_ns = cycle.start_ns  # the sample exists as soon as the cycle starts
        s.lost = self._lost
        f = self.faults
        if f is not None:
            f.simulate_stalls = cycle.lockstep
            f.apply(s, self.plant.t)
            if f.pending_stall:
                s = self._hang(f, cycle)
        return s

    def _hang(self, f: FaultInjector, cycle: CycleInfo) -> SensorSample:
        """A read that hangs in lockstep: the plant runs on with the held voltages for the stall
        (whole periods), and the sample returned is the one of the slot the read returns in,
        so the loop sees the cycles in between as missed and the sample as late."""
        n = max(1, round(f.pending_stall / self.loop_period))
        f.pending_stall = 0.0
        self.plant.advance(self._u1, self._u2, n * self.loop_period)
        self._last_index = cycle.index + n
        self._index += n
        self._lost += n
        s = self.plant.measure(self._sample)
        s.index = self._index
        s.host_ns = cycle.start_ns + n * cycle.period_ns
        s.lost = self._lost
        f.apply(s, self.plant.t)
        return s

    def write(self, cmd: ValveCommand, cycle: CycleInfo) -> None:
        # floats for the plant's compiled read, which takes nothing else
        self._u1 = float(cmd.u1)
        self._u2 = float(cmd.u2)

    def confirm_safe(self, timeout: float) -> SafeConfirmation:
        # the simulated valves take what is written at once: the write is the acknowledgement
        return SafeConfirmation("acknowledged", f"the simulated valves hold {self._u1:.3f}/{self._u2:.3f} V")

    def truth(self) -> GroundTruth:
        return self.plant.truth(self._truth)

    @property
    def simulation(self) -> Simulation:
        return self.plant

    def diagnostics(self) -> dict[str, int | float | str]:
        return {"lost_samples": self._lost}

    @property
    def command(self) -> ValveCommand:
        """The voltages the simulated valves hold now."""
        return ValveCommand(self._u1, self._u2)
