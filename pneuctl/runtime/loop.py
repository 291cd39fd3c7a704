"""The one loop core: wait -> read -> (hook) -> control cycle -> watchdog -> write -> record.

SIL lockstep (as fast as possible, simulated time), SIL real time and hardware differ only
in the driver and the clock; they all run `ControlLoop.run`. The clock decides when cycle k
starts (`LockstepClock` never waits; `RealtimeClock` sleeps to absolute deadlines and skips
forward after an overrun; `DriverPacedClock` lets a hardware-timed read() pace the loop).

Faults latch in the watchdog; from the cycle a fault is seen, the safe command goes out,
and reading and recording go on. On every exit path (end, stop request, exception,
KeyboardInterrupt) the driver gets the safe command and the telemetry is flushed.

Nothing is logged or formatted inside a cycle's computation: events (transitions, faults,
resets, overrun summaries) are queued and handed to `on_events` every ~100 ms, after that
cycle's write, in its slack before the next deadline.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hal.contract import Driver, DriverError, SensorSample, SensorStatus, ValveCommand
from pneuctl.control.cycle import ControlCycle
from pneuctl.recording.telemetry import CONTROL_CHANNELS, LOOP_CHANNELS, SIL_CHANNELS, TelemetryWriter
from pneuctl.runtime.clock import LockstepClock
from pneuctl.runtime.watchdog import Watchdog

__all__ = ["ControlLoop", "LockstepClock", "LoopResult", "channels_for", "safe_command"]

OVERRUN_LOG_INTERVAL = 1.0  # s: at most one overrun summary event per second


@dataclass
class LoopResult:
    cycles: int = 0  # cycles run
    last_k: int = 0  # the cycle index the loop stopped at (the first slot it did not run)
    missed: int = 0  # cycles skipped after overruns
    overruns: int = 0  # overrun events (each may skip several cycles)
    transitions: list[tuple[float, str, str, str]] = field(default_factory=list)
    faults: list[tuple[float, str]] = field(default_factory=list)
    wall_s: float = 0.0
    stopped_by: str = ""
    error: BaseException | None = None


def channels_for(driver: Driver) -> tuple:
    return CONTROL_CHANNELS + LOOP_CHANNELS + (SIL_CHANNELS if driver.truth() is not None else ())


def safe_command(values: list[float]) -> ValveCommand:
    return ValveCommand(float(values[0]), float(values[1]))


class ControlLoop:
    def __init__(self, driver: Driver, cycle: ControlCycle, writer: TelemetryWriter | None = None,
                 clock=None, before_cycle: Callable[[int, float], None] | None = None,
                 progress: Callable[[int], None] | None = None, progress_every: int = 2500,
                 watchdog: Watchdog | None = None,
                 on_events: Callable[[list[dict]], None] | None = None, keep_stats: int = 0):
        self.driver = driver
        self.cycle = cycle
        self.writer = writer
        self.clock = clock or LockstepClock()
        self.before_cycle = before_cycle
        self.progress = progress
        self.progress_every = progress_every
        self.watchdog = watchdog
        self.on_events = on_events
        self.result = LoopResult()
        self.stop_reason: str | None = None  # set from a signal handler or a hook: stops at a cycle boundary
        self._reset_requested = False
        self.events: list[dict] = []
        # wake latency and compute time of the last `keep_stats` cycles (a ring), for summaries
        self.stats_n = keep_stats
        self.stat_latency = np.zeros(keep_stats, dtype=np.int64)
        self.stat_compute = np.zeros(keep_stats, dtype=np.int64)

    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason

    def request_reset(self) -> None:
        """Picked up at the next cycle boundary (the watchdog decides whether it clears)."""
        self._reset_requested = True

    def _event(self, t: float, event: str, **kw) -> None:
        e = {"t": round(t, 6), "event": event}
        e.update(kw)
        self.events.append(e)

    def _emit(self) -> None:
        if self.events and self.on_events is not None:
            batch, self.events = self.events, []
            self.on_events(batch)

    def run(self, n_cycles: int | None) -> LoopResult:
        """Run until n_cycles cycle slots have passed (None: until stopped)."""
        driver, cycle, writer, wd = self.driver, self.cycle, self.writer, self.watchdog
        res = self.result
        hook = self.before_cycle
        clock = self.clock
        Ts = cycle.Ts
        has_truth = driver.truth() is not None
        transitions = cycle.sup.transitions
        safe = cycle.safe
        perf_ns = time.perf_counter_ns
        last = SensorSample()
        n_limit = n_cycles if n_cycles is not None else 1 << 62
        t_wall = time.perf_counter()
        self._overruns_pending = 0
        self._overruns_logged_at = -OVERRUN_LOG_INTERVAL
        # slack-time work (events to structlog) every ~100 ms, with or without a recording
        hk_every = max(1, int(round(0.1 / Ts)))
        k = 0
        ran = 0
        clock.start()
        try:
            while True:
                k = clock.wait(k)
                if k >= n_limit:
                    res.stopped_by = "duration"
                    break
                if self.stop_reason is not None:
                    res.stopped_by = self.stop_reason
                    break
                t = k * Ts
                missed = clock.missed
                if missed:
                    res.missed += missed
                    res.overruns += 1
                    self._overruns_pending += missed
                err = None
                try:
                    s = driver.read()
                except DriverError as e:
                    err = str(e) or type(e).__name__
                    s = last
                    s.status |= SensorStatus.DRIVER_ERROR
                if hook is not None:
                    hook(k, t)
                if self._reset_requested and wd is not None:
                    self._reset_requested = False
                    ok, msg = wd.request_reset()
                    self._event(t, "reset", accepted=ok, message=msg)
                c0 = perf_ns()
                cmd = cycle.step(s, k)
                if wd is not None:
                    wd.check(s, cmd, clock.lateness_ns, err)
                    if wd.fault is not None:
                        if not cycle.faulted:
                            cycle.enter_fault(k, wd.fault)
                        if wd.new_fault:
                            res.faults.append((t, wd.fault))
                            self._event(t, "fault", cause=wd.fault)
                        cmd = cycle.cmd  # the recorded command is the written one
                        cmd.u1, cmd.u2 = safe.u1, safe.u2
                    elif cycle.faulted:
                        cycle.leave_fault(k)
                        self._event(t, "fault cleared")
                elif not (math.isfinite(cmd.u1) and math.isfinite(cmd.u2)):
                    cmd.u1, cmd.u2 = safe.u1, safe.u2  # without a watchdog a NaN still never reaches the valves
                c1 = perf_ns()
                try:
                    driver.write(cmd)
                except DriverError as e:
                    if wd is None:
                        raise
                    if wd.trip(f"driver error: write: {e}"):
                        res.faults.append((t, wd.fault))
                        self._event(t, "fault", cause=wd.fault)
                        cycle.enter_fault(k, wd.fault)
                if writer is not None:
                    row = cycle.row(s, c1 - c0) + (clock.latency_ns, missed, 0 if wd is None or wd.fault is None else 1)
                    if has_truth:
                        g = driver.truth()
                        row += (g.tau_contact, 1 if g.contact else 0, g.q, g.dq, g.F_t1, g.F_t2)
                    writer.append(row)  # a full batch goes to the file here, after this cycle's write
                if transitions:
                    for tr in transitions:
                        res.transitions.append(tr)
                        self._event(tr[0], "transition", **{"from": tr[1], "to": tr[2], "cause": tr[3]})
                    transitions.clear()
                if err is None:
                    last = s
                if self.stats_n:
                    j = ran % self.stats_n
                    self.stat_latency[j] = clock.latency_ns
                    self.stat_compute[j] = c1 - c0
                ran += 1
                if ran % hk_every == 0:
                    self._housekeeping(t)
                if self.progress is not None and k % self.progress_every == 0:
                    self.progress(k)
                k += 1
        except BaseException as e:
            res.error = e
            res.stopped_by = res.stopped_by or f"error: {type(e).__name__}: {e}"
            raise
        finally:
            res.cycles = ran
            res.last_k = k
            try:
                driver.write(driver.safe_command)
            finally:
                if self._overruns_pending:
                    self._event(k * Ts, "overruns", missed_cycles=self._overruns_pending, total_missed=res.missed)
                self._event(k * Ts, "stop", reason=res.stopped_by, cycles=ran, missed=res.missed)
                if writer is not None:
                    writer.flush()
                self._emit()
                res.wall_s = time.perf_counter() - t_wall
        return res

    def stats(self) -> dict[str, np.ndarray]:
        """Wake latency and compute time (ns) of the cycles kept (the most recent keep_stats)."""
        n = min(self.result.cycles, self.stats_n)
        return {"latency_ns": self.stat_latency[:n].copy(), "compute_ns": self.stat_compute[:n].copy()}

    def _housekeeping(self, t: float) -> None:
        """Slack-time work: a rate-limited overrun summary, then hand queued events on."""
        if self._overruns_pending and t - self._overruns_logged_at >= OVERRUN_LOG_INTERVAL:
            self._event(t, "overruns", missed_cycles=self._overruns_pending, total_missed=self.result.missed)
            self._overruns_pending = 0
            self._overruns_logged_at = t
        self._emit()
