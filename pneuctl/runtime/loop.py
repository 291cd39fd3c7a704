"""The one loop core: wait -> read -> commands -> judge the sample -> control step -> write -> record.

SIL lockstep (as fast as possible, simulated time), SIL real time and hardware differ only
in the driver and the clock; they all run `ControlLoop.run`. The clock decides when cycle k
starts (`LockstepClock` never waits; `RealtimeClock` sleeps to absolute deadlines and skips
forward after an overrun; `DriverPacedClock` lets a hardware-timed read() pace the loop and
reads cycle index and lateness off the sample).

Per cycle: the driver's sample is copied into the loop's own `SensorSample` (the driver's
object is read-only to us). Commands that arrived through the command port are applied at
this boundary, then the set-point generator runs. Then the one compiled step
(pneuctl/runtime/step.py) judges the sample *before* the control step, so a bad sample goes
straight to the fault step and no NaN or spike ever reaches a filter or the energy tank,
and steps the cycle in the mode the judgement leaves; what happened in the read (an error,
a transient error) and at the boundary (an estop) are its inputs. Python after it only
formats a cause, keeps the fault's text, records transitions and emits events.

Faults latch in the watchdog; from the cycle a fault is seen, the safe command goes out
(the valves' one safe command, shared by the cycle and the driver), and reading and
recording go on. `on_fault: stop` ends the run once `stop_delay` of the fault is recorded;
`hold` waits in FAULT for a reset. A transient driver error holds the last command for
that cycle, counted by the watchdog's policy. A failed write latches (or is counted) at
once; the cycle enters FAULT in the next one, whose step gives the safe command. On every
exit path (end, stop request, exception, KeyboardInterrupt) the driver gets the safe
command, a last row with the state STOPPED records exactly that, and the recorder is
flushed. That write never raises out of the exit path: what became of it (sent and
acknowledged, sent, not sent and why) is kept in `safe` (pneuctl/runtime/safe_state.py) and
said in the `stop` event, and an exception that ended the run stays the one that propagates.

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
)
from pneuctl import commands
from pneuctl.control.cycle import ControlCycle, Out
from pneuctl.control.limits import JointLimits, LimitError
from pneuctl.control.supervisor import FAULT_RESET
from pneuctl.runtime import step
from pneuctl.runtime.apply import CommandTarget, apply_command
from pneuctl.runtime.channels import LoopStats, Row, channels, row_function
from pneuctl.runtime.clock import LockstepClock
from pneuctl.runtime.command_port import CommandPort, Reply, Request
from pneuctl.runtime.safe_state import CONFIRM_TIMEOUT, SafeState
from pneuctl.runtime.setpoints import SetpointGenerator
from pneuctl.runtime.watchdog import NEW, WROTE, Watchdog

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


@dataclass
class LoopHooks:
    """Who takes part in a cycle besides the driver, the cycle and the watchdog."""

    recorder: Recorder | None = None  # rows and events (set by the session once it exists)
    before_cycle: CycleHook | None = None
    progress: Callable[[int], None] | None = None  # progress(k) every progress_every cycles
    progress_every: int = 2500
    keep_events: bool = False  # keep every event in `events` (lockstep runs, tests)
    keep_stats: int = 0  # keep the wake-up latency and compute time of the last this many cycles


@dataclass
class LoopPolicy:
    """What the loop does with a fault, and the joint's limits the commands are checked against."""

    on_fault: str = "hold"  # "stop": end the run once stop_delay of the fault is recorded
    stop_delay: float = 0.5
    limits: JointLimits | None = None
    stiffness_ramp: float = 0.0  # a commanded stiffness change is a quintic ramp this long, s

    @classmethod
    def from_config(cls, cfg: Any) -> LoopPolicy:
        return cls(cfg.watchdog.on_fault, cfg.watchdog.stop_delay, JointLimits.from_config(cfg),
                   cfg.setpoints.stiffness_ramp)


class ControlLoop:
    def __init__(self, driver: Driver, cycle: ControlCycle, watchdog: Watchdog, clock: Any = None, *,
                 port: CommandPort | None = None, setpoints: SetpointGenerator | None = None,
                 hooks: LoopHooks | None = None, policy: LoopPolicy | None = None):
        """`clock`: when cycles start (default: lockstep); `port`: where commands come in;
        `setpoints`: the set-point generator (None: the cycle's set points as they are)."""
        hooks = hooks or LoopHooks()
        policy = policy or LoopPolicy()
        self.driver = driver
        self.cycle = cycle
        self.watchdog = watchdog
        self.recorder = hooks.recorder
        self.clock = clock or LockstepClock(cycle.Ts)
        self.port = port or CommandPort()
        self.setpoints = setpoints
        self.before_cycle = hooks.before_cycle
        self.progress = hooks.progress
        self.progress_every = hooks.progress_every
        self.on_fault = policy.on_fault
        self.stop_delay = policy.stop_delay
        self.result = LoopResult()
        self.stop_reason: str | None = None  # set from a signal handler or a hook: stops at a cycle boundary
        self.keep_events = hooks.keep_events
        self.events: list[dict] = []  # kept only with keep_events (lockstep runs, tests)
        self.caps = driver.capabilities
        self._step = step.compiled(watchdog, cycle)  # the one compiled step (pneuctl/runtime/step.py)
        self.channels = channels(self.caps.ground_truth)
        self.row: Row = row_function(self.channels)
        self.sample = SensorSample()  # the loop's own copy of this cycle's sample
        self.stats_row = LoopStats()
        # wake latency and compute time of the last `keep_stats` cycles (a ring), for summaries
        self.stats_n = hooks.keep_stats
        self.stat_latency = np.zeros(self.stats_n, dtype=np.int64)
        self.stat_compute = np.zeros(self.stats_n, dtype=np.int64)
        self.k = 0  # the cycle running now (read by non-real-time threads for status)
        # what the commands act on, each part named (pneuctl/runtime/apply.py)
        self.commands = CommandTarget(cycle, setpoints, policy.limits, watchdog, driver, self.request_stop,
                                      policy.stiffness_ramp)
        # the last events, for `status` and `watch` (forwarded by pneuctl.operator.server.link)
        self.recent: deque[dict] = deque(maxlen=RECENT_EVENTS)
        self._last_diag: dict | None = None
        self.safe = SafeState()  # what the exit path's safe command became
        self.running = False  # between the first cycle and the exit path (a second Ctrl-C may interrupt)

    def share_latency(self, ring: np.ndarray) -> None:
        """Keep the wake-up latencies in `ring` (memory another process reads: the operator
        server's status), which must be as long as keep_stats."""
        if ring.shape != self.stat_latency.shape or ring.dtype != self.stat_latency.dtype:
            raise ValueError(f"a latency ring of {self.stats_n} int64, got {ring.shape} {ring.dtype}")
        ring[:] = 0
        self.stat_latency = ring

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
        sup, sp, o, mem, wmem = cycle.sup, cycle.setpoints, cycle.o, cycle.mem, wd.mem
        step_ = self._step
        cmd = cycle.cmd
        TL = int(Out.tank_limited)
        tank_limited = False
        wrote = 0
        row = self.row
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
        self.running = True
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
                inputs = wrote
                try:
                    driver.read(info).copy_into(s)
                except TransientDriverError as e:
                    inputs |= wd.read_failed(_text(e), True)
                    s.status |= SensorStatus.DRIVER_ERROR | SensorStatus.STALE  # s still holds the last sample
                    driver.on_error(e)
                except DriverError as e:
                    inputs |= wd.read_failed(_text(e), False)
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
                    gen.update(t, sp)
                if wd.estop_pending:
                    inputs |= wd.take_estop()
                c0 = perf_ns()
                # the one compiled step (pneuctl.runtime.step): the watchdog's judgement, the cycle
                w, trans, cmd.u1, cmd.u2 = step_(wmem, mem, inputs, s.status, s.index, s.valid, s.p11, s.p12, s.p21,
                                                s.p22, s.x1, s.x2, clock.lateness_ns, info.start_ns, t, sp.q_d2,
                                                sp.tau_d_f, sp.stiffness, sp.damping, sup.unified)
                c1 = perf_ns()
                if w or trans:
                    self._judged(w, trans, t)
                try:
                    driver.write(cmd, info)
                    wrote = WROTE  # what the valves hold while the next sample is taken
                except TransientDriverError as e:
                    wrote = 0
                    driver.on_error(e)
                    if wd.transient_error(f"write: {_text(e)}", info.start_ns):
                        self._fault_event(t)  # the cycle enters FAULT in the next one
                except DriverError as e:
                    wrote = 0
                    driver.on_error(e)
                    if wd.write_error(_text(e)):
                        self._fault_event(t)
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
                    if not rec.append(row(o.tolist(), s, L, g)):
                        L.rows_dropped += 1
                if (o[TL] != 0.0) != tank_limited:  # the tank starts or stops cutting the torque
                    tank_limited = not tank_limited
                    if tank_limited:
                        self.event(t, "tank limiting", energy_J=cycle.out.tank_energy, lower_J=cycle.tank.T_l)
                    else:
                        self.event(t, "tank limiting ended", energy_J=cycle.out.tank_energy)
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
            self.running = False
            res.cycles = ran
            res.last_k = k
            try:
                self._final(k, s, truth, g)
            finally:
                if self._overruns_pending:
                    self.event(k * Ts, "overruns", missed_cycles=self._overruns_pending, total_missed=res.missed)
                self._diagnostics(k * Ts, force=True)
                self.event(k * Ts, "stop", reason=res.stopped_by, cycles=ran, missed=res.missed,
                           safe_state=self.safe.outcome, valves=self.safe.line(self.caps))
                if rec is not None:
                    rec.flush()  # readable now, even before the recorder is closed
                res.wall_s = time.perf_counter() - t_wall
        return res

    def _judged(self, w: int, trans: int, t: float) -> None:
        """After a step that found a cause or took a transition: the fault's text, the events
        (in the order they happened: the fault cleared, a new fault), the transitions."""
        wd = self.watchdog
        wd.judged(w)
        if trans & 15 == FAULT_RESET:
            self.event(t, "fault cleared")
        if w & NEW:
            self._fault_event(t)
        if trans:
            self.cycle.transitions(t, trans, wd.fault or "fault")

    def _fault_event(self, t: float) -> None:
        """A fault latched: noted once, with its cause."""
        wd = self.watchdog
        wd.new_fault = False
        self.result.faults.append((t, wd.fault))
        self.event(t, "fault", cause=wd.fault, kind=wd.fault_kind)

    def _final(self, k: int, s: SensorSample, truth, g_last) -> None:
        """The exit path: the safe command to the driver, then a last row (state STOPPED) that
        records exactly what the valves were given. The write's failure is noted in `safe`,
        never raised: the exception that ended the run, if any, is the one that matters, and
        the rest of the exit path (the row, the stop event, the flush) must still happen."""
        driver, cycle = self.driver, self.cycle
        cmd = cycle.final_step(k)
        safe = self.safe
        safe.u1, safe.u2 = cmd.u1, cmd.u2
        try:
            safe.written = True
            try:
                driver.write(cmd, CycleInfo(index=k))
            except Exception as e:  # the bus is gone, a full transmit buffer, a device unplugged, a bug
                safe.error = _text(e)
            else:
                safe.sent = True
                try:
                    safe.confirmation = driver.confirm_safe(CONFIRM_TIMEOUT)
                except Exception as e:  # the contract says it must not raise; a driver's bug must not cost the row
                    safe.notes.append(f"confirm_safe raised {type(e).__name__}: {_text(e)}")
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
                rec.append(self.row(cycle.o.tolist(), s, L, g))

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
            port.reply(req, Reply(req.id, ok, k, msg))
            if not req.logged:  # the operator server logs its own requests, off the loop's process
                self.event(t, "command", id=req.id, command=req.text or repr(req.command), source=req.source,
                           accepted=ok, message=msg, cycle=k, **(req.audit or {}))

    def _apply(self, cmd: commands.Command, t: float = 0.0, source: str = "") -> tuple[bool, str]:
        """One command at the boundary of the cycle at time t: (accepted, message); what each
        command does is in pneuctl.runtime.apply."""
        return apply_command(self.commands, cmd, t, source)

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
