"""The one loop core: read -> (hook) -> control cycle -> write -> telemetry, every Ts.

SIL lockstep (as fast as possible, simulated time), SIL real time and hardware differ only
in the driver and the clock; they all run `ControlLoop.run`. The clock decides when a cycle
starts: `LockstepClock` never waits (the SIL plant advances exactly one period per read);
the real-time scheduler (absolute deadlines, overrun handling) is another Clock.

On every exit path (end, exception, KeyboardInterrupt) the driver gets the safe command and
the telemetry is flushed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from hal.contract import Driver, ValveCommand
from pneuctl.cycle import ControlCycle
from pneuctl.telemetry import CONTROL_CHANNELS, SIL_CHANNELS, TelemetryWriter


class LockstepClock:
    """No waiting: the next cycle starts when the previous one is done (simulated time)."""

    def start(self) -> None:
        pass

    def wait(self, k: int) -> None:
        pass


@dataclass
class LoopResult:
    cycles: int = 0
    transitions: list[tuple[float, str, str, str]] = field(default_factory=list)
    wall_s: float = 0.0
    error: BaseException | None = None


def channels_for(driver: Driver) -> tuple:
    return CONTROL_CHANNELS + (SIL_CHANNELS if driver.truth() is not None else ())


class ControlLoop:
    def __init__(self, driver: Driver, cycle: ControlCycle, writer: TelemetryWriter | None = None,
                 clock: LockstepClock | None = None,
                 before_cycle: Callable[[int, float], None] | None = None,
                 progress: Callable[[int], None] | None = None, progress_every: int = 2500):
        self.driver = driver
        self.cycle = cycle
        self.writer = writer
        self.clock = clock or LockstepClock()
        self.before_cycle = before_cycle
        self.progress = progress
        self.progress_every = progress_every
        self.result = LoopResult()

    def run(self, n_cycles: int) -> LoopResult:
        driver, cycle, writer = self.driver, self.cycle, self.writer
        res = self.result
        hook = self.before_cycle
        clock = self.clock
        Ts = cycle.Ts
        has_truth = driver.truth() is not None
        transitions = cycle.sup.transitions
        perf_ns = time.perf_counter_ns
        t_wall = time.perf_counter()
        clock.start()
        k = 0
        try:
            for k in range(n_cycles):
                clock.wait(k)
                s = driver.read()
                if hook is not None:
                    hook(k, k * Ts)
                c0 = perf_ns()
                cmd = cycle.step(s, k)
                c1 = perf_ns()
                driver.write(cmd)
                if writer is not None:
                    row = cycle.row(s, c1 - c0)
                    if has_truth:
                        g = driver.truth()
                        row += (g.tau_contact, 1 if g.contact else 0, g.q, g.dq, g.F_t1, g.F_t2)
                    writer.append(row)
                if transitions:
                    res.transitions.extend(transitions)
                    transitions.clear()
                if self.progress is not None and k % self.progress_every == 0:
                    self.progress(k)
            res.cycles = n_cycles
        except BaseException as e:
            res.cycles = k
            res.error = e
            raise
        finally:
            try:
                driver.write(driver.safe_command)
            finally:
                if writer is not None:
                    writer.flush()
                res.wall_s = time.perf_counter() - t_wall
        return res


def safe_command(values: list[float]) -> ValveCommand:
    return ValveCommand(float(values[0]), float(values[1]))
