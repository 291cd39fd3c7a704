"""`pneuctl run`: the control loop in real time against the driver of the config.

Built by the same session builder as `pneuctl sim` (pneuctl.runtime.session), with the
real-time clock, the OS real-time settings, signal handling and a crash-safe recording:

    DIR/telemetry     rows appended every 100 ms (loadable after kill -9)
    DIR/events.jsonl  structlog JSON lines: start, transitions, faults, resets, overruns, stop
    DIR/config.json   the resolved config
    DIR/summary.json  written at the end

Start-up, in this order, each part torn down in reverse when a later one fails (docs/design.md,
"Start-up and exit"):

    1. the operator socket is claimed (pneuctl.operator.endpoint, `operator:` in the config):
       a second loop on it refuses before it touches anything;
    2. the session opens: the driver is created and configured (the device opened), then the
       recording directory and its recorder;
    3. the operator server's process starts (pneuctl.operator.server), handed the open events
       file, before the real-time settings: it must not inherit SCHED_FIFO or locked memory;
    4. the real-time settings (a refused requirement is a start-up failure);
    5. the server says it serves; the driver is activated (its first write: the safe command).

A failure in any of them is a `StartupError`, `ConfigError` or `RealtimeError` of one line:
whatever had started is stopped (the server first, then the driver, which writes the safe
command where it can, then the recorder), the recording it made is removed, the socket is
released, and no child process is left or prints anything. SIGTERM and Ctrl-C are taken from
the first step: during start-up they end the run at its first cycle boundary (no cycle runs);
a second Ctrl-C interrupts the start-up or the loop, never the exit path, which must write the
safe command and close the recording. The server talks to the loop through a per-cycle hook
(pneuctl.operator.server.link) and is stopped after the loop has ended (it answers what still
waits and writes its last audit lines), before the driver and the recording are closed.
"""

from __future__ import annotations

import json
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from hal.configfile import ConfigError
from hal.contract import DriverError
from pneuctl import __version__
from pneuctl.config import Config
from pneuctl.operator.endpoint import Claim, claim, socket_path
from pneuctl.operator.server import process as operator_server
from pneuctl.operator.server.process import ServerStartError
from pneuctl.recording.outputs import write_text
from pneuctl.recording.threads import switch_interval
from pneuctl.runtime.loop import ControlLoop, CycleHook, LoopResult
from pneuctl.runtime.session import Recording, Script, Session, _other_cpus
from pneuctl.system.realtime import GcFreeze, RealtimeError, RealtimeReport, apply_realtime, release_realtime

STATS_CYCLES = 1 << 21  # ~14 min at 2.5 kHz kept for the summary's percentiles


@dataclass
class RunSummary:
    result: LoopResult
    stats: dict
    record: Path | None
    warnings: list[str]
    applied: list[str]
    safe: dict | None = None  # what the exit path's safe command became (pneuctl.runtime.safe_state)
    error: BaseException | None = None  # the exception that ended the loop, after its exit path

    @property
    def valves(self) -> str:
        """The one line on the valves at the end (what the safe command became)."""
        return (self.safe or {}).get("text") or "the exit path did not report on the valves"

    def lines(self) -> list[str]:
        r, s = self.result, self.stats
        out = [f"stopped by  {r.stopped_by}",
               f"cycles      {r.cycles} run, {r.missed} missed in {r.overruns} overruns, {r.wall_s:.2f} s"]
        for name in ("latency", "compute"):
            v = s.get(name)
            if v:
                out.append(f"{name:<11} p50 {v['p50_us']:.1f} us, p99 {v['p99_us']:.1f} us, max {v['max_us']:.1f} us"
                           + ("  (wake-up after the deadline)" if name == "latency" else "  (control cycle)"))
        out.append(f"lateness    worst {r.worst_lateness_ns / 1e6:.3f} ms after a deadline")
        out.append(f"faults      {len(r.faults)}" + "".join(f"\n  {t:9.4f} s  {c}" for t, c in r.faults))
        out.append(f"valves      {self.valves}")
        for note in (self.safe or {}).get("notes", []):
            out.append(f"            {note}")
        if self.record:
            out.append(f"recording   {self.record} (pneuctl plot {self.record}; pneuctl export {self.record} --csv F)")
            rc = s.get("recording") or {}
            lost = {k: v for k, v in rc.items() if k.endswith(("_dropped", "_discarded")) and v}
            if lost or rc.get("error"):
                out.append("            lost: " + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in lost.items())
                           + (f"; error: {rc['error']}" if rc.get("error") else ""))
            if rc.get("summary_error"):
                out.append(f"            summary.json not written: {rc['summary_error']}")
        return out


def percentiles(ns: np.ndarray) -> dict | None:
    if len(ns) == 0:
        return None
    return {"p50_us": float(np.percentile(ns, 50)) / 1e3, "p99_us": float(np.percentile(ns, 99)) / 1e3,
            "p999_us": float(np.percentile(ns, 99.9)) / 1e3, "max_us": float(ns.max()) / 1e3, "n": int(len(ns))}


class _Signals:
    """SIGTERM and the first Ctrl-C stop the loop at its next cycle boundary (during start-up: at
    its first); a second Ctrl-C raises KeyboardInterrupt at once while the run starts or the loop
    runs (the loop's exit path still writes the safe command), never during the exit path."""

    def __init__(self) -> None:
        self.loop: ControlLoop | None = None
        self.reason: str | None = None
        self.starting = True
        self.old: dict[int, object] = {}
        self.interrupts = 0

    def attach(self, loop: ControlLoop) -> None:
        self.loop = loop
        if self.reason is not None:
            loop.request_stop(self.reason)

    def _handler(self, signum, frame) -> None:
        if signum == signal.SIGINT:
            self.interrupts += 1
            if self.interrupts > 1 and (self.starting or (self.loop is not None and self.loop.running)):
                raise KeyboardInterrupt
            reason = "Ctrl-C"
        else:
            reason = signal.Signals(signum).name
        if self.reason is None:
            self.reason = reason
        if self.loop is not None:
            self.loop.request_stop(reason)

    def __enter__(self) -> "_Signals":
        for s in (signal.SIGINT, signal.SIGTERM):
            self.old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self.old.items():
            signal.signal(s, h)


class StartupError(Exception):
    """The run could not start (one line: what failed and why); nothing it started is left."""


def run(cfg: Config, duration: float | None = None, record: str | Path | None = None,
        config_file: str = "", console: IO[str] | None = sys.stderr,
        before_cycle: CycleHook | None = None, overwrite: bool = False) -> RunSummary:
    """Run the loop in real time. Before the first cycle, a failure raises StartupError,
    ConfigError or RealtimeError (one line) with everything torn down again; an exception that
    ends the loop is returned in the summary (`error`), after the whole exit path.

    `before_cycle(k, t)` runs every cycle (see pneuctl.runtime.loop.CycleHook; give it an
    `attach(session)` method to reach the loop or the driver)."""
    Ts = cfg.loop.period
    rec = Path(record) if record else None
    n = int(round(duration / Ts)) if duration else None
    keep = min(STATS_CYCLES, n or STATS_CYCLES)
    with _Signals() as signals:
        parts = _Parts()
        try:
            report = parts.start(cfg, signals, rec, duration, keep, config_file, console, before_cycle, overwrite)
        except BaseException as e:
            parts.abort()
            if isinstance(e, (ConfigError, RealtimeError, StartupError, KeyboardInterrupt)):
                raise
            if isinstance(e, (DriverError, ServerStartError)):
                raise StartupError(_text(e)) from None
            if isinstance(e, OSError):  # a resource the machine refused (descriptors, memory, a file)
                raise StartupError(f"cannot start: {e.strerror or e}"
                                   + (f" ({e.filename})" if getattr(e, "filename", None) else "")) from None
            raise
        signals.starting = False
        session = parts.session
        assert session is not None and session.loop is not None
        loop = session.loop
        res: LoopResult | None = None
        error: BaseException | None = None
        try:
            # a recorder thread that holds the GIL hands it back within 0.1 ms instead of 5 ms
            with GcFreeze(cfg.loop.realtime.freeze_gc), switch_interval():
                res = loop.run(n)
        except (Exception, KeyboardInterrupt) as e:  # a bug, a second Ctrl-C: the exit path has run
            error = e
        finally:
            parts.stop()
        r = res or loop.result  # after an exception: the loop's own record of the run
        st = loop.stats()
        stats: dict = {"latency": percentiles(st["latency_ns"]), "compute": percentiles(st["compute_ns"])}
        recording = _recording_counters(session)
        safe = loop.safe.as_json(loop.caps)
        try:
            if session.dir is not None:
                try:
                    write_text(session.dir.path / "summary.json", json.dumps({
                        "stopped_by": r.stopped_by, "cycles": r.cycles, "missed": r.missed,
                        "overruns": r.overruns, "worst_lateness_ms": r.worst_lateness_ns / 1e6, "faults": r.faults,
                        "wall_s": r.wall_s, "stats": stats, "recording": recording, "safe_state": safe,
                        "error": f"{type(error).__name__}: {error}" if error is not None else None,
                        "realtime_applied": report.applied, "realtime_warnings": report.warnings}, indent=2))
                except OSError as e:  # a full disk: the summary still goes to the console
                    recording["summary_error"] = f"{session.dir.path / 'summary.json'}: {e.strerror or e}"
        finally:
            session.release()
            parts.release_claim()
        stats["recording"] = recording
        return RunSummary(r, stats, rec if session.dir is not None else None, report.warnings, report.applied,
                          safe=safe, error=error)


class _Parts:
    """What a run has started, in order; `abort` (a failed start) and `stop` (after the loop)
    tear it down in reverse: the server, then the session (the driver writes the safe command,
    the recorder drains), then the real-time settings; the claim goes last, so that no second
    loop can take the socket while this one still holds the driver."""

    def __init__(self) -> None:
        self.claim: Claim | None = None
        self.session: Session | None = None
        self.server: operator_server.Running | None = None
        self.realtime = False

    def start(self, cfg: Config, signals: _Signals, rec: Path | None, duration: float | None, keep: int,
              config_file: str, console: IO[str] | None, before_cycle: CycleHook | None,
              overwrite: bool) -> RealtimeReport:
        if cfg.operator.enabled:
            self.claim = claim(socket_path(cfg, config_file), cfg.operator.group)
        # with an operator server the caller's hook runs behind its link, which attaches it once the server exists
        self.session = session = Session.open(
            cfg, realtime=True, keep_stats=keep, script=Script(before_cycle=None if self.claim else before_cycle),
            record=Recording(rec, overwrite=overwrite, meta={"config_file": config_file}, console=console))
        loop = session.loop
        assert loop is not None
        signals.attach(loop)
        if self.claim is not None:  # before the real-time settings: the server runs at normal priority
            self.server = operator_server.start(self.claim, cfg, record=session.record if session.dir else None,
                                                ring=keep, cpus=_other_cpus(cfg), chain=before_cycle)
            loop.before_cycle = self.server.link
            self.server.link.attach(session)
        self.realtime = True
        report = apply_realtime(cfg.loop.realtime)
        if self.server is not None:
            self.server.wait_ready()
        for w in report.warnings:
            loop.event(0.0, "realtime setting refused", level="warning", detail=w)
        session.driver.activate()  # type: ignore[union-attr]  # its first write: the safe command
        loop.event(0.0, "start", driver=cfg.driver, period_ms=cfg.loop.period * 1e3, duration_s=duration,
                   record=str(rec) if rec else None, realtime=", ".join(report.applied) or "none",
                   version=__version__, operator_socket=str(self.claim.path) if self.claim else None)
        if self.claim is not None and self.claim.replaced_stale:
            loop.event(0.0, "operator socket", detail=f"replaced a stale socket at {self.claim.path} (its loop is "
                                                      f"gone)")
        return report

    def stop(self) -> None:
        """After the loop: the server (it answers what waits), the driver and the recorder, the
        real-time settings. Never raises for what it closes (each failure is noted)."""
        try:
            if self.server is not None:
                try:
                    self.server.stop()
                except Exception as e:  # the loop's account matters more than the server's
                    if self.session is not None and self.session.loop is not None:
                        self.session.loop.safe.notes.append(f"operator server stop: {_text(e)}")
            if self.session is not None:
                self.session.close()
        finally:
            if self.realtime:
                release_realtime()

    def abort(self) -> None:
        """A failed start: everything down in reverse, the recording removed, the claim released."""
        try:
            self.stop()
        except BaseException:  # nothing here may hide why the start failed
            pass
        finally:
            if self.session is not None:
                self.session.discard()
            self.release_claim()

    def release_claim(self) -> None:
        if self.claim is not None:
            c, self.claim = self.claim, None
            c.release()


def _text(e: BaseException) -> str:
    return str(e) or type(e).__name__


def _recording_counters(session: Session) -> dict:
    rcd = session.recorder
    if rcd is None:
        return {}
    c = rcd.counters() if hasattr(rcd, "counters") else {"rows_dropped": rcd.rows_dropped}
    c["error"] = rcd.error
    return c


__all__ = ["ConfigError", "RealtimeError", "RunSummary", "StartupError", "run"]
