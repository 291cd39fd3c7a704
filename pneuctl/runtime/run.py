"""`pneuctl run`: the control loop in real time against the driver of the config.

Built by the same session builder as `pneuctl sim` (pneuctl.runtime.session), with the
real-time clock, the OS real-time settings, signal handling and a crash-safe recording:

    DIR/telemetry     rows appended every 100 ms (loadable after kill -9)
    DIR/events.jsonl  structlog JSON lines: start, transitions, faults, resets, overruns, stop
    DIR/config.json   the resolved config
    DIR/summary.json  written at the end

The operator socket (pneuctl.operator.endpoint, `operator:` in the config) is claimed before
anything else starts, so a second loop on the same socket refuses to start with nothing left
behind; the operator server process (pneuctl.operator.server) starts next, before the
real-time settings (it must not inherit SCHED_FIFO or locked memory), and talks to the loop
through a per-cycle hook (pneuctl.operator.server.link). It is stopped after the loop has ended
(it answers what still waits and writes its last audit lines) and before the recording is
closed.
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
from pneuctl import __version__
from pneuctl.config import Config
from pneuctl.operator.endpoint import Claim, claim, socket_path
from pneuctl.operator.server import process as operator_server
from pneuctl.recording.outputs import write_text
from pneuctl.recording.threads import switch_interval
from pneuctl.runtime.loop import ControlLoop, CycleHook, LoopResult
from pneuctl.runtime.session import Recording, Script, Session, _other_cpus
from pneuctl.system.realtime import GcFreeze, RealtimeError, apply_realtime, release_realtime

STATS_CYCLES = 1 << 21  # ~14 min at 2.5 kHz kept for the summary's percentiles


@dataclass
class RunSummary:
    result: LoopResult
    stats: dict
    record: Path | None
    warnings: list[str]
    applied: list[str]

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
    """SIGTERM and the first Ctrl-C stop the loop at the next cycle boundary; a second Ctrl-C
    raises KeyboardInterrupt at once (the loop's finally still writes the safe state)."""

    def __init__(self, loop: ControlLoop):
        self.loop = loop
        self.old: dict[int, object] = {}
        self.interrupts = 0

    def _handler(self, signum, frame) -> None:
        if signum == signal.SIGINT:
            self.interrupts += 1
            if self.interrupts > 1:
                raise KeyboardInterrupt
            self.loop.request_stop("Ctrl-C")
        else:
            self.loop.request_stop(signal.Signals(signum).name)

    def __enter__(self) -> "_Signals":
        for s in (signal.SIGINT, signal.SIGTERM):
            self.old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self.old.items():
            signal.signal(s, h)


def run(cfg: Config, duration: float | None = None, record: str | Path | None = None,
        config_file: str = "", console: IO[str] | None = sys.stderr,
        before_cycle: CycleHook | None = None, overwrite: bool = False) -> RunSummary:
    """Run the loop in real time; RealtimeError / ConfigError before anything starts on bad set-up.

    `before_cycle(k, t)` runs every cycle (see pneuctl.runtime.loop.CycleHook; give it an
    `attach(session)` method to reach the loop or the driver)."""
    Ts = cfg.loop.period
    rt = cfg.loop.realtime
    # the socket first: a second loop on it refuses to start before it touches anything
    op_claim: Claim | None = claim(socket_path(cfg, config_file), cfg.operator.group) if cfg.operator.enabled else None
    server: operator_server.Running | None = None
    rec = Path(record) if record else None
    n = int(round(duration / Ts)) if duration else None
    keep = min(STATS_CYCLES, n or STATS_CYCLES)
    try:
        if op_claim is not None:  # before the real-time settings: the server runs at normal priority
            server = operator_server.start(op_claim, cfg, record=rec, ring=keep, cpus=_other_cpus(cfg),
                                           chain=before_cycle)
            before_cycle = server.link
        # then the OS settings, so that a refused requirement leaves nothing behind (no driver, no recording)
        report = apply_realtime(rt)
    except BaseException:
        if server is not None:
            server.stop()
        elif op_claim is not None:
            op_claim.release()
        raise
    res: LoopResult | None = None
    session: Session | None = None
    try:
        session = Session.open(cfg, realtime=True, keep_stats=keep, script=Script(before_cycle=before_cycle),
                               record=Recording(rec, overwrite=overwrite, meta={"config_file": config_file},
                                                console=console))
        loop = session.loop
        assert loop is not None
        for w in report.warnings:
            loop.event(0.0, "realtime setting refused", level="warning", detail=w)
        loop.event(0.0, "start", driver=cfg.driver, period_ms=Ts * 1e3, duration_s=duration,
                   record=str(rec) if rec else None, realtime=", ".join(report.applied) or "none",
                   version=__version__, operator_socket=str(op_claim.path) if op_claim else None)
        if op_claim is not None and op_claim.replaced_stale:
            loop.event(0.0, "operator socket", detail=f"replaced a stale socket at {op_claim.path} (its loop is gone)")
        # a recorder thread that holds the GIL hands it back within 0.1 ms instead of 5 ms
        with _Signals(loop), GcFreeze(rt.freeze_gc), switch_interval():
            res = session.run(n)
    finally:
        try:
            if server is not None:  # first: it answers what still waits and writes its last audit lines
                server.stop()
            if session is not None:
                session.close()
        finally:
            release_realtime()
        stats = {}
        loop = session.loop if session is not None else None
        if loop is not None:
            r = res or loop.result  # after an exception: the loop's own record of the run
            st = loop.stats()
            stats = {"latency": percentiles(st["latency_ns"]), "compute": percentiles(st["compute_ns"])}
            recording = _recording_counters(session)
            if session.dir is not None:
                try:
                    write_text(rec / "summary.json", json.dumps({
                        "stopped_by": r.stopped_by, "cycles": r.cycles, "missed": r.missed,
                        "overruns": r.overruns, "worst_lateness_ms": r.worst_lateness_ns / 1e6, "faults": r.faults,
                        "wall_s": r.wall_s, "stats": stats, "recording": recording,
                        "realtime_applied": report.applied, "realtime_warnings": report.warnings}, indent=2))
                except OSError as e:  # a full disk: the summary still goes to the console
                    recording["summary_error"] = f"{rec / 'summary.json'}: {e.strerror or e}"
            stats["recording"] = recording
        if session is not None:
            session.release()
    return RunSummary(res, stats, rec if session is not None and session.dir is not None else None,
                      report.warnings, report.applied)


def _recording_counters(session: Session) -> dict:
    rcd = session.recorder
    if rcd is None:
        return {}
    c = rcd.counters() if hasattr(rcd, "counters") else {"rows_dropped": rcd.rows_dropped}
    c["error"] = rcd.error
    return c


__all__ = ["ConfigError", "RealtimeError", "RunSummary", "run"]
