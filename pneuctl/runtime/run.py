"""`pneuctl run`: the control loop in real time against the driver of the config.

The same loop core as `pneuctl sim` (pneuctl.runtime.loop.ControlLoop), with the real-time clock,
the OS real-time settings, the watchdog, signal handling and a crash-safe recording:

    DIR/telemetry     rows appended every 100 ms (loadable after kill -9)
    DIR/events.jsonl  structlog JSON lines: start, transitions, faults, resets, overruns, stop
    DIR/config.json   the resolved config
    DIR/summary.json  written at the end
"""

from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import hal
from hal.configfile import ConfigError
from pneuctl import __version__
from pneuctl.config import Config
from pneuctl.control.cycle import ControlCycle
from pneuctl.control.supervisor import STATE_NAMES
from pneuctl.recording.events import EventLog
from pneuctl.recording.telemetry import FILE_NAME, TelemetryWriter
from pneuctl.runtime.clock import DriverPacedClock, RealtimeClock
from pneuctl.runtime.loop import ControlLoop, LoopResult, channels_for, safe_command
from pneuctl.runtime.realtime import GcFreeze, RealtimeError, apply_realtime, release_realtime
from pneuctl.runtime.watchdog import Watchdog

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
        out.append(f"faults      {len(r.faults)}" + "".join(f"\n  {t:9.4f} s  {c}" for t, c in r.faults))
        if self.record:
            out.append(f"recording   {self.record} (pneuctl plot {self.record}; pneuctl export {self.record} --csv F)")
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
        config_file: str = "",
        before_cycle: Callable[[ControlLoop, int, float], None] | None = None) -> RunSummary:
    """Run the loop in real time; RealtimeError / ConfigError before anything starts on bad set-up."""
    Ts = cfg.loop.period
    rt = cfg.loop.realtime
    # first, so that a refused requirement leaves nothing behind (no driver, no recording)
    report = apply_realtime(rt)
    res: LoopResult | None = None
    loop: ControlLoop | None = None
    writer = None
    log = None
    rec = Path(record) if record else None
    driver = None
    try:
        options = {"realtime": True} if cfg.driver == "sil" else {}
        driver = hal.create_driver(cfg.driver, cfg, **options)
        cycle = ControlCycle.from_config(cfg)
        cycle.setpoints.q_d2 = cfg.setpoints.position
        cycle.setpoints.tau_d_f = cfg.setpoints.torque
        wd = Watchdog(cfg.watchdog, cfg.controller_model)
        if rec:
            rec.mkdir(parents=True, exist_ok=True)
        log = EventLog(rec / "events.jsonl" if rec else None, run_name=cfg.name or "")
        if rec:
            cfg_json = cfg.model_dump(mode="json")
            (rec / "config.json").write_text(json.dumps(cfg_json, indent=2))
            meta = {"kind": "run", "config_file": config_file, "config": cfg_json, "pneuctl_version": __version__,
                    "period": Ts, "state_names": STATE_NAMES, "start_time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    "driver": cfg.driver, "pid": os.getpid()}
            batch = max(1, int(round(0.1 / Ts)))  # flushed at least every 100 ms
            writer = TelemetryWriter(rec / FILE_NAME, channels_for(driver), meta, batch=batch)
        clock = DriverPacedClock() if driver.paces_loop else RealtimeClock(Ts, rt.spin_time)
        n = int(round(duration / Ts)) if duration else None
        loop = ControlLoop(driver, cycle, writer, clock=clock, watchdog=wd, on_events=log.batch,
                           keep_stats=min(STATS_CYCLES, n or STATS_CYCLES))
        fault_at: list[float | None] = [None]

        def hook(k: int, t: float) -> None:
            if wd.fault is not None and cfg.watchdog.on_fault == "stop":
                if fault_at[0] is None:
                    fault_at[0] = t
                elif t - fault_at[0] >= cfg.watchdog.stop_delay:
                    loop.request_stop(f"fault: {wd.fault}")
            if before_cycle is not None:
                before_cycle(loop, k, t)

        loop.before_cycle = hook
        for w in report.warnings:
            log.log("realtime setting refused", level="warning", detail=w)
        log.log("start", driver=cfg.driver, period_ms=Ts * 1e3, duration_s=duration, record=str(rec) if rec else None,
                realtime=", ".join(report.applied) or "none", version=__version__)
        driver.configure(safe_command(cfg.controller.safe_voltage))
        driver.activate()
        with _Signals(loop), GcFreeze(rt.freeze_gc):
            res = loop.run(n)
    finally:
        try:
            if driver is not None:
                driver.close()
        finally:
            release_realtime()
            if writer is not None:
                writer.close()
            stats = {}
            if loop is not None:
                r = res or loop.result  # after an exception: the loop's own record of the run
                st = loop.stats()
                stats = {"latency": percentiles(st["latency_ns"]), "compute": percentiles(st["compute_ns"])}
                if rec:
                    (rec / "summary.json").write_text(json.dumps({
                        "stopped_by": r.stopped_by, "cycles": r.cycles, "missed": r.missed,
                        "overruns": r.overruns, "faults": r.faults, "wall_s": r.wall_s, "stats": stats,
                        "realtime_applied": report.applied, "realtime_warnings": report.warnings}, indent=2))
            if log is not None:
                log.close()
    return RunSummary(res, stats, rec, report.warnings, report.applied)


__all__ = ["ConfigError", "RealtimeError", "RunSummary", "run"]
