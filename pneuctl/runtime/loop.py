"""The one loop core: wait -> read -> commands -> judge the sample -> control step -> write -> record.

SIL lockstep (as fast as possible, simulated time), SIL real time and hardware differ only
in the driver and the clock; they all run `ControlLoop.run`. The clock decides when cycle k
starts (`LockstepClock` never waits; `RealtimeClock` sleeps to absolute deadlines and skips
forward after an overrun; `DriverPacedClock` lets a hardware-timed read() pace the loop and
reads cycle index and lateness off the sample).

Per cycle: the driver's sample is copied into the loop's own `SensorSample` (the driver's
object is read-only to us). Commands that arrived through the command port are applied at
this boundary, then the set-point generator runs. The watchdog judges the sample *before*
the control step: a bad sample goes straight to the fault step, so no NaN or spike ever
reaches a filter or the energy tank. The step's command is judged after it.

Faults latch in the watchdog; from the cycle a fault is seen, the safe command goes out
(the valves' one safe command, shared by the cycle and the driver), and reading and
recording go on. `on_fault: stop` ends the run once `stop_delay` of the fault is recorded;
`hold` waits in FAULT for a reset. A transient driver error holds the last command for
that cycle, counted by the watchdog's policy. On every exit path (end, stop request,
exception, KeyboardInterrupt) the driver gets the safe command, a last row with the state
STOPPED records exactly that, and the recorder is flushed.

Nothing is logged or formatted inside a cycle's computation: events go to the recorder's
queue (and to `events` in lockstep); the overrun summary and the driver's diagnostics are
gathered every ~100 ms in the slack after that cycle's write.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from hal.contract import (
    CycleInfo,
    Driver,
    DriverError,
    GroundTruth,
    SensorSample,
    SensorStatus,
    TransientDriverError,
    ValveCommand,
)
from pneuctl import commands
from pneuctl.control.cycle import ControlCycle
from pneuctl.control.limits import JointLimits, LimitError
from pneuctl.runtime.apply import apply_command
from pneuctl.runtime.channels import LoopStats, Row, channels, row_function
from pneuctl.runtime.clock import LockstepClock
from pneuctl.runtime.command_port import CommandPort, Reply, Request
from pneuctl.runtime.judged_step import NOT_READY, JudgedStep
from pneuctl.runtime.setpoints import SetpointGenerator
from pneuctl.runtime.watchdog import Watchdog

__all__ = ["ControlLoop", "CycleHook", "LoopResult", "Recorder"]

RECENT_EVENTS = 32  # the last events, for status and `pneuctl watch`
OVERRUN_LOG_INTERVAL = 1.0  # s: at most one overrun summary event per second
DIAGNOSTICS_INTERVAL = 1.0  # s: the driver's diagnostics are looked at this often


class CycleHook(Protocol):
    """Called once per cycle, after the read and before the commands are taken: `hook(k, t)`.
    A hook that needs the session (its loop, its driver) also has `attach(session)`, which
    the session builder calls once everything exists."""

    def __call__(self, k: int, t: float) -> None: ...


class Recorder(Protocol):
    """What the loop needs of a recorder (pneuctl.recording.recorder.Recorder in real time,
    pneuctl.recording.direct.DirectRecorder in lockstep)."""

    error: str | None

    @property
    def records_rows(self) -> bool: ...

    def append(self, row: tuple) -> bool: ...

    def event(self, e: dict) -> None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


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
    worst_lateness_ns: int = 0  # the latest a cycle started after its own deadline


def _text(e: BaseException) -> str:
    return str(e) or type(e).__name__


class ControlLoop:
    def __init__(self, driver: Driver, cycle: ControlCycle, watchdog: Watchdog, *,
                 recorder: Recorder | None = None, clock: Any = None, port: CommandPort | None = None,
                 setpoints: SetpointGenerator | None = None,
                 before_cycle: CycleHook | None = None,
                 progress: Callable[[int], None] | None = None, progress_every: int = 2500,
                 on_fault: str = "hold", stop_delay: float = 0.5, keep_events: bool = False,
                 keep_stats: int = 0, limits: JointLimits | None = None, stiffness_ramp: float = 0.0):
        self.driver = driver
        self.cycle = cycle
        self.watchdog = watchdog
        self.recorder = recorder
        self.clock = clock or LockstepClock(cycle.Ts)
        self.port = port or CommandPort()
        self.setpoints = setpoints
        self.before_cycle = before_cycle
        self.progress = progress
        self.progress_every = progress_every
        self.on_fault = on_fault
        self.stop_delay = stop_delay
        self.result = LoopResult()
        self.stop_reason: str | None = None  # set from a signal handler or a hook: stops at a cycle boundary
        self.keep_events = keep_events
        self.events: list[dict] = []  # kept only with keep_events (lockstep runs, tests)
        self.caps = driver.capabilities
        self.judged = JudgedStep(watchdog, cycle)
        self.channels = channels(self.caps.ground_truth)
        self.row: Row = row_function(self.channels)
        self.sample = SensorSample()  # the loop's own copy of this cycle's sample
        self.stats_row = LoopStats()
        # wake latency and compute time of the last `keep_stats` cycles (a ring), for summaries
        self.stats_n = keep_stats
        self.stat_latency = np.zeros(keep_stats, dtype=np.int64)
        self.stat_compute = np.zeros(keep_stats, dtype=np.int64)
        self.k = 0  # the cycle running now (read by non-real-time threads for status)
        # operator interface (pneuctl.runtime.operator): the joint's limits for the checks that
        # need the current state, the configured stiffness ramp, and the last events (for
        # `status` and `watch`, forwarded by pneuctl.runtime.oplink)
        self.limits = limits
        self.stiffness_ramp = stiffness_ramp
        self.recent: deque[dict] = deque(maxlen=RECENT_EVENTS)
        self._last_diag: dict | None = None

    # --- from any thread ---------------------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        """Stop at the next cycle boundary (signal handlers, hooks, the fault policy)."""
        if self.stop_reason is None:
            self.stop_reason = reason

    def submit(self, command: commands.Command, text: str = "", source: str = "",
               audit: dict | None = None) -> Request:
        """Hand a validated command to the loop through the command port; returns the request
        (its id is what the reply will carry). `audit`: more fields for its command event."""
        req = Request(self.port.next_id(), command, text, source, audit)
        self.port.submit(req)
        return req

    # --- events --------------------------------------------------------------------------------
    def event(self, t: float, event: str, **kw: Any) -> None:
        e = {"t": round(t, 6), "event": event}
        e.update(kw)
        self.event_dict(e)

    def event_dict(self, e: dict) -> None:
        if self.keep_events:
            self.events.append(e)
        self.recent.append(e)  # one deque append: read by the operator server for status
        if self.recorder is not None:
            self.recorder.event(e)

    # --- the loop ------------------------------------------------------------------------------
    def run(self, n_cycles: int | None) -> LoopResult:
        """Run until n_cycles cycle slots have passed (None: until stopped)."""
        driver, cycle, wd, rec, port = self.driver, self.cycle, self.watchdog, self.recorder, self.port
        rows = rec is not None and rec.records_rows
        res = self.result
        hook = self.before_cycle
        gen = self.setpoints
        clock = self.clock
        Ts = cycle.Ts
        truth = driver.truth if self.caps.ground_truth else None
        transitions = cycle.sup.transitions
        tank = cycle.tank
        tank_limited = False
        row = self.row
        judged = self.judged
        s = self.sample
        L = self.stats_row
        info = CycleInfo(period_ns=int(round(Ts * 1e9)), lockstep=not clock.realtime)
        perf_ns = time.perf_counter_ns
        n_limit = n_cycles if n_cycles is not None else 1 << 62
        stop_on_fault = self.on_fault == "stop"
        fault_at: float | None = None
        t_wall = time.perf_counter()
        self._overruns_pending = 0
        self._overruns_logged_at = -OVERRUN_LOG_INTERVAL
        self._diag_at = -DIAGNOSTICS_INTERVAL
        hk_every = max(1, int(round(0.1 / Ts)))  # slack-time work every ~100 ms
        k = 0
        ran = 0
        g = None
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
                info.index = k
                info.deadline_ns = clock.deadline(k)
                info.start_ns = clock.start_ns
                info.missed = clock.missed
                fault_text = transient = None
                try:
                    driver.read(info).copy_into(s)
                except TransientDriverError as e:
                    transient = _text(e)
                    s.status |= SensorStatus.DRIVER_ERROR | SensorStatus.STALE  # s still holds the last sample
                    driver.on_error(e)
                except DriverError as e:
                    fault_text = _text(e)
                    s.status |= SensorStatus.DRIVER_ERROR
                    driver.on_error(e)
                k = clock.after_read(s, k)
                self.k = k
                t = k * Ts
                missed = clock.missed
                if missed:
                    res.missed += missed
                    res.overruns += 1
                    self._overruns_pending += missed
                if clock.lateness_ns > res.worst_lateness_ns:
                    res.worst_lateness_ns = clock.lateness_ns
                if hook is not None:
                    hook(k, t)
                if port.pending:
                    self._take_commands(k, t)
                if gen is not None:
                    gen.update(t, cycle.setpoints)
                c0 = perf_ns()
                # the common cycle: the watchdog's checks and the control step in one compiled call
                # (pneuctl.runtime.judged_step); the telemetry values: publish(), after the write
                cmd = judged.step(s, k, clock.lateness_ns, info.start_ns) if fault_text is None and \
                    transient is None else NOT_READY
                if cmd is NOT_READY:
                    cmd = self._compute_rare(s, k, t, fault_text, transient, info.start_ns)
                elif cmd is None:
                    cmd = self._enter_fault(k, t)
                c1 = perf_ns()
                try:
                    driver.write(cmd, info)
                    wd.commanded(cmd)  # what the valves hold while the next sample is taken
                except TransientDriverError as e:
                    driver.on_error(e)
                    if wd.transient_error(f"write: {_text(e)}", info.start_ns):
                        self._latch(k, t)  # the safe command goes out from the next cycle
                except DriverError as e:
                    driver.on_error(e)
                    if wd.trip(f"driver error: write: {_text(e)}"):
                        self._latch(k, t)
                cycle.publish()
                # an operator's estop holds until a reset or a stop, whatever on_fault says
                if wd.fault is not None and stop_on_fault and not wd.estopped:
                    if fault_at is None:
                        fault_at = t
                    elif t - fault_at >= self.stop_delay:
                        self.request_stop(f"fault: {wd.fault}")
                elif fault_at is not None and wd.fault is None:
                    fault_at = None
                if rows:
                    L.compute_ns = c1 - c0
                    L.latency_ns = clock.latency_ns
                    L.missed = missed
                    L.fault = 0 if wd.fault is None else 1
                    if truth is not None:
                        g = truth()
                    if not rec.append(row(cycle, s, L, g)):
                        L.rows_dropped += 1
                if tank.limited is not tank_limited:  # the tank starts or stops cutting the torque
                    tank_limited = tank.limited
                    if tank_limited:
                        self.event(t, "tank limiting", energy_J=tank.T, lower_J=tank.T_l)
                    else:
                        self.event(t, "tank limiting ended", energy_J=tank.T)
                if transitions:
                    for tr in transitions:
                        res.transitions.append(tr)
                        self.event(tr[0], "transition", **{"from": tr[1], "to": tr[2], "cause": tr[3]})
                    transitions.clear()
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
                self._final(k, s, truth, g)
            finally:
                if self._overruns_pending:
                    self.event(k * Ts, "overruns", missed_cycles=self._overruns_pending, total_missed=res.missed)
                self._diagnostics(k * Ts, force=True)
                self.event(k * Ts, "stop", reason=res.stopped_by, cycles=ran, missed=res.missed)
                if rec is not None:
                    rec.flush()  # readable now, even before the recorder is closed
                res.wall_s = time.perf_counter() - t_wall
        return res

    def _compute_rare(self, s: SensorSample, k: int, t: float, fault_text: str | None, transient: str | None,
                      now_ns: int) -> ValveCommand:
        """A cycle's compute through the watchdog's and the cycle's own paths: a driver error or
        a transient one, an estop, a latched fault (reset pending or not), the cycle in FAULT."""
        wd, cycle = self.watchdog, self.cycle
        wd.check_sample(s, self.clock.lateness_ns, fault_text, transient, now_ns)
        if wd.fault is None:
            if cycle.faulted:
                cycle.leave_fault(k)
                self.event(t, "fault cleared")
            if transient is None:
                cmd = cycle.compute(s, k)
                if wd.check_command(cmd) is not None:
                    cmd = self._enter_fault(k, t)
            else:
                cmd = cycle.hold_step(k)  # no new sample to act on: hold the last command
        else:
            cmd = self._enter_fault(k, t) if not cycle.faulted else cycle.fault_step(s, k)
        return cmd

    def _enter_fault(self, k: int, t: float):
        """Latch FAULT in the cycle and return the safe command for this cycle."""
        self._latch(k, t)
        return self.cycle.fault_step(self.sample, k)

    def _latch(self, k: int, t: float) -> None:
        """FAULT in the cycle (PID off; the fault step from now on) and the fault event, once."""
        wd, cycle = self.watchdog, self.cycle
        if not cycle.faulted:
            cycle.enter_fault(k, wd.fault or "fault")
        if wd.new_fault:
            wd.new_fault = False
            self.result.faults.append((t, wd.fault))
            self.event(t, "fault", cause=wd.fault)

    def _final(self, k: int, s: SensorSample, truth, g_last) -> None:
        """The exit path: the safe command to the driver, then a last row (state STOPPED) that
        records exactly what the valves got."""
        driver, cycle = self.driver, self.cycle
        cmd = cycle.final_step(k)
        try:
            driver.write(cmd, CycleInfo(index=k))
        finally:
            rec = self.recorder
            if rec is not None and rec.records_rows:
                L = self.stats_row
                L.compute_ns = L.latency_ns = L.missed = 0
                L.fault = 0 if self.watchdog.fault is None else 1
                g = g_last
                if truth is not None:
                    try:
                        g = truth()
                    except Exception:  # a broken simulation must not cost the recording its last row
                        g = g_last if g_last is not None else GroundTruth()
                rec.append(self.row(cycle, s, L, g))

    # --- commands --------------------------------------------------------------------------------
    def _take_commands(self, k: int, t: float) -> None:
        port = self.port
        port.pending = False  # before the scan: a request submitted during it sets it again
        while True:
            req = port.take()
            if req is None:
                return
            try:
                ok, msg = self._apply(req.command, t, req.source)
            except LimitError as e:  # a check that needs the current state (a move's speed, a step)
                ok, msg = False, str(e)
            except Exception as e:  # a command must never stop the loop
                ok, msg = False, f"{type(e).__name__}: {e}"
            port.reply(Reply(req.id, ok, k, msg))
            if not req.logged:  # the operator server logs its own requests, off the loop's process
                self.event(t, "command", id=req.id, command=req.text or repr(req.command), source=req.source,
                           accepted=ok, message=msg, cycle=k, **(req.audit or {}))

    def _apply(self, cmd: commands.Command, t: float = 0.0, source: str = "") -> tuple[bool, str]:
        """One command at the boundary of the cycle at time t: (accepted, message); what each
        command does is in pneuctl.runtime.apply."""
        return apply_command(self, cmd, t, source)

    # --- slack time ------------------------------------------------------------------------------
    def stats(self) -> dict[str, np.ndarray]:
        """Wake latency and compute time (ns) of the cycles kept (the most recent keep_stats)."""
        n = min(self.result.cycles, self.stats_n)
        return {"latency_ns": self.stat_latency[:n].copy(), "compute_ns": self.stat_compute[:n].copy()}

    def _housekeeping(self, t: float) -> None:
        """Slack-time work: a rate-limited overrun summary, the driver's diagnostics, and a
        recording that failed ends the run (in the safe state, by the exit path)."""
        if self._overruns_pending and t - self._overruns_logged_at >= OVERRUN_LOG_INTERVAL:
            self.event(t, "overruns", missed_cycles=self._overruns_pending, total_missed=self.result.missed)
            self._overruns_pending = 0
            self._overruns_logged_at = t
        if t - self._diag_at >= DIAGNOSTICS_INTERVAL:
            self._diag_at = t
            self._diagnostics(t)
        rec = self.recorder
        if rec is not None and rec.error is not None and self.stop_reason is None:
            self.request_stop(f"recording failed: {rec.error}")

    def _diagnostics(self, t: float, force: bool = False) -> None:
        try:
            d = self.driver.diagnostics()
        except Exception as e:  # diagnostics are informative; they never stop the loop
            d = {"error": f"diagnostics() raised {type(e).__name__}: {e}"}
        if d and (force or d != self._last_diag):
            self._last_diag = dict(d)
            self.event(t, "diagnostics", **d)
