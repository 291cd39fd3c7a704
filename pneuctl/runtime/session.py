"""One session builder for `pneuctl sim` and `pneuctl run`: the same wiring, different clocks.

    with Session.open(cfg, realtime=False, record="runs/x", script=Script(trajectory=...)) as session:
        session.loop.submit(commands.SetTorque(0.3), "set torque 0.3", source="scenario")
        result = session.run(n_cycles)

`open` builds, in this order: the driver (from the registry, by name), the one safe command
(`plant.valve.safe_voltage`, given to the driver and the control cycle alike), the control
cycle, the watchdog, the set-point generator, the command port; it configures the driver,
checks what the driver declares against the config (a hardware period that differs from
`loop.period` refuses to start), picks the clock (lockstep; real time; or the driver's own
sample clock when its read paces the loop), and opens the recording (its directory locked
for the run). Fault policy (`watchdog.on_fault`, `stop_delay`) lives in the loop and behaves
the same in both. `close` closes the driver, which writes the safe command, and the
recorder; `release` then unlocks the directory (after the caller wrote its summary).
Leaving the `with` does both, on every path, also when `open` fails half-way.

Recording directory: `telemetry` (binary rows), `events.jsonl` (structlog JSON lines),
`config.json` (the resolved config); `pneuctl run` adds `summary.json`, `pneuctl sim`
`metrics.json`. A session that never ran (`discard`, or `open` failing half-way) removes its
recording again: a refused start leaves no half directory.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import hal
from hal.configfile import ConfigError
from hal.contract import Driver, DriverError
from pneuctl import __version__
from pneuctl.config import Config
from pneuctl.control.cycle import ControlCycle, safe_command_of
from pneuctl.control.supervisor import STATE_NAMES
from pneuctl.recording.direct import DirectRecorder
from pneuctl.recording.directory import RecordingDir
from pneuctl.recording.events import EventLog
from pneuctl.recording.outputs import write_text
from pneuctl.recording.recorder import Recorder
from pneuctl.recording.telemetry import FILE_NAME, TelemetryWriter
from pneuctl.runtime.clock import DriverPacedClock, LockstepClock, RealtimeClock
from pneuctl.runtime.loop import ControlLoop, CycleHook, LoopHooks, LoopPolicy, LoopResult
from pneuctl.runtime.setpoints import SetpointGenerator, TorqueProfile, Trajectory
from pneuctl.runtime.watchdog import Watchdog
from pneuctl.system import startup

PERIOD_TOLERANCE = 1e-9  # relative: a hardware period this close to loop.period is the same period
RING_SECONDS = 4  # the real-time recorder's ring holds this much telemetry: a disk may stall this long
RECORDER_CLOSE_TIMEOUT = 5.0  # s the exit path waits for the recorder to drain a slow disk


@dataclass(frozen=True)
class Recording:
    """Where a run is recorded, and how."""

    dir: str | Path | None = None  # None: not recorded
    overwrite: bool = False  # a directory that holds a recording is refused unless this
    meta: dict[str, Any] = field(default_factory=dict)  # more fields of the telemetry's header
    console: IO[str] | None = None  # the events as lines here too
    batch: int | None = None  # rows per write in lockstep (default: 0.4 s simulated)


@dataclass(frozen=True)
class Script:
    """What drives the set points (a trajectory, a torque profile; left out: the config's
    constant set points), and who looks in at every cycle."""

    trajectory: Trajectory | None = None
    torque: TorqueProfile | None = None
    before_cycle: CycleHook | None = None  # hook(k, t) after the read (and attach(session) once built)
    progress: Callable[[int], None] | None = None  # progress(k) every progress_every cycles


class Session:
    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.driver: Driver | None = None
        self.cycle: ControlCycle | None = None
        self.loop: ControlLoop | None = None
        self.recorder: Recorder | DirectRecorder | None = None
        self.record: Path | None = None
        self.dir: RecordingDir | None = None
        self.overwrite = False
        self.result: LoopResult | None = None
        self.close_error: str | None = None  # the driver's close failed (the valves' account is loop.safe)

    @classmethod
    def open(cls, cfg: Config, *, realtime: bool, record: Recording | str | Path | None = None,
             script: Script | None = None, keep_stats: int = 0) -> Session:
        """Build and configure everything; on any error, close what was opened and re-raise.

        `record`: where and how the run is recorded (a directory alone: `Recording(dir)`), locked
        for the whole run; `script`: what drives the set points and who looks in each cycle;
        `keep_stats`: how many cycles' wake-up latency and compute time the loop keeps."""
        self = cls(cfg)
        rec = record if isinstance(record, Recording) else Recording(record)
        self.overwrite = rec.overwrite
        try:
            self._open(realtime, rec, script or Script(), keep_stats)
        except BaseException:
            try:
                self.close()
            finally:
                self.discard()
            raise
        startup.started()  # a command's start-up ends here: the garbage collector is back on for the run
        return self

    def _open(self, realtime: bool, rec: Recording, script: Script, keep_stats: int) -> None:
        cfg = self.cfg
        Ts = cfg.loop.period
        safe = safe_command_of(cfg.plant)
        self.driver = driver = hal.create_driver(cfg.driver, cfg)
        self.cycle = cycle = ControlCycle.from_config(cfg)
        if script.trajectory is None and script.torque is None:
            gen = SetpointGenerator.constant(cfg.setpoints.position, cfg.setpoints.torque)
        else:
            gen = SetpointGenerator(script.trajectory or Trajectory(start=cfg.setpoints.position),
                                    script.torque or TorqueProfile(offset=cfg.setpoints.torque))
        wd = Watchdog.from_config(cfg)
        driver.configure(safe)
        caps = driver.capabilities
        if caps.period is not None and abs(caps.period - Ts) > PERIOD_TOLERANCE * Ts:
            raise ConfigError(f"driver {cfg.driver}: the hardware samples every {caps.period * 1e3:.6g} ms, but "
                              f"loop.period is {Ts * 1e3:.6g} ms (the device cannot run at the configured rate; "
                              f"set loop.period to a rate it can)")
        if not realtime:
            clock: Any = LockstepClock(Ts, follow_samples=caps.timebase == "simulated")
        elif caps.paces_loop:
            clock = DriverPacedClock(Ts)
        else:
            clock = RealtimeClock(Ts, cfg.loop.realtime.spin_time)
        hooks = LoopHooks(before_cycle=script.before_cycle, progress=script.progress, keep_events=not realtime,
                          keep_stats=keep_stats)
        self.loop = loop = ControlLoop(driver, cycle, wd, clock, setpoints=gen, hooks=hooks,
                                       policy=LoopPolicy.from_config(cfg))
        try:
            self.recorder = loop.recorder = self._recorder(rec, driver, loop.channels, realtime)
        except OSError as e:  # a directory that cannot hold a recording: a user error, before anything runs
            raise ConfigError(f"{rec.dir}: cannot write a recording there ({e.strerror or e})") from None
        attach = getattr(script.before_cycle, "attach", None)
        if attach is not None:
            attach(self)

    def _recorder(self, rec: Recording, driver: Driver, chans: Any, realtime: bool) -> Recorder | DirectRecorder:
        """Real time: the background Recorder (no file or console write on the loop's thread; a
        full ring drops rows and counts them). Lockstep: the DirectRecorder (writes in the loop's
        thread, never drops: a scenario's metrics are computed from its file)."""
        cfg = self.cfg
        Ts = cfg.loop.period
        d = Path(rec.dir) if rec.dir else None
        self.record = d
        console = rec.console
        writer = None
        if d is not None:
            self.dir = RecordingDir.open(d, self.overwrite)
            cfg_json = cfg.model_dump(mode="json")
            write_text(d / "config.json", json.dumps(cfg_json, indent=2))
            header = {"kind": "run" if realtime else "sim", "config": cfg_json, "pneuctl_version": __version__,
                      "period": Ts, "state_names": STATE_NAMES, "driver": cfg.driver, "pid": os.getpid(),
                      "start_time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                      "capabilities": _caps_json(driver)}
            header.update(rec.meta)
            # lockstep: a batch per 0.4 s simulated; the Recorder writes every 50 ms
            writer = TelemetryWriter(d / FILE_NAME, chans, header, batch=rec.batch or 1000)
        rec_dir = d
        if realtime:
            return Recorder(writer, rec_dir / "events.jsonl" if rec_dir else None, console,
                            capacity=max(RING_SECONDS * round(1 / Ts), 1000), cpus=_other_cpus(cfg))
        log = EventLog(rec_dir / "events.jsonl" if rec_dir else None, console=console, run_name=cfg.name or "")
        return DirectRecorder(writer, log)

    def run(self, n_cycles: int | None) -> LoopResult:
        """Activate the driver (its first write is the safe command) and run the loop."""
        assert self.driver is not None and self.loop is not None
        self.driver.activate()
        self.result = self.loop.run(n_cycles)
        return self.result

    def close(self) -> None:
        """The driver writes the safe command and closes; then the recording is closed (the
        background recorder drains what is queued; its `error` says if a write was still blocked
        after RECORDER_CLOSE_TIMEOUT). Idempotent. The directory stays locked until `release()`,
        so the caller can add its summary first."""
        try:
            if self.driver is not None:
                try:
                    self.driver.close()
                except Exception as e:  # a close that fails must not hide why the run ended, nor skip the recorder
                    self.close_error = f"{type(e).__name__}: {e}" if not isinstance(e, DriverError) else str(e)
                    if self.loop is not None:
                        self.loop.safe.notes.append(f"driver close: {self.close_error}")
        finally:
            if self.recorder is not None:
                if isinstance(self.recorder, Recorder):
                    self.recorder.close(timeout=RECORDER_CLOSE_TIMEOUT)
                else:
                    self.recorder.close()

    def release(self) -> None:
        """Unlock the recording directory (after the last file of the run is written)."""
        if self.dir is not None:
            self.dir.close()

    def discard(self) -> None:
        """After `close`, for a session whose run never started: remove its recording (the
        files it wrote and the directories it made) and unlock. Never raises."""
        if self.dir is not None:
            self.dir.discard()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.close()
        finally:
            self.release()


def _other_cpus(cfg: Config) -> list[int] | None:
    """CPUs for the recorder's threads: not the ones the loop is pinned to (None: no pinning)."""
    pinned = set(cfg.loop.realtime.cpus)
    if not pinned:
        return None
    rest = sorted(set(range(os.cpu_count() or 1)) - pinned)
    return rest or None


def _caps_json(driver: Driver) -> dict[str, Any]:
    c = driver.capabilities
    return {"paces_loop": c.paces_loop, "period": c.period, "timebase": c.timebase,
            "hardware_safe_state": c.hardware_safe_state, "safe_state_timeout": c.safe_state_timeout,
            "ground_truth": c.ground_truth}
