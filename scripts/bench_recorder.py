#!/usr/bin/env python3
"""What the background recorder costs the loop thread, against references measured in the same run.

A stand-in loop (pneuctl.runtime.clock.RealtimeClock at 2.5 kHz, ~100 us of pure-Python work
per cycle standing in for the control cycle) appends one telemetry row per cycle and one event
every 100 ms, for --seconds each, in these set-ups, one after the other:

    in-loop        today's way: TelemetryWriter.append in the loop (a batch write every 100 ms)
    recorder 5ms   pneuctl.recording.recorder.Recorder, CPython's default switch interval
    recorder 0.1ms the same inside switch_interval() (LOOP_SWITCH_INTERVAL)
    + blocked      the recorder 0.1ms again with a console whose write blocks for ever
    FIFO 1         the recorder 0.1ms with its threads at SCHED_FIFO priority 1 (priority=1)

For each: wake-up latency after the deadline, the time of the recording calls in the cycle,
overruns, rows dropped. Real-time settings are applied if the system allows (SCHED_FIFO).
These machines are noisy VMs: figures vary run to run; nothing here is asserted.

    .venv/bin/python scripts/bench_recorder.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import threading
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pneuctl.recording.recorder import LOOP_SWITCH_INTERVAL, Recorder, switch_interval  # noqa: E402
from pneuctl.recording.telemetry import (  # noqa: E402
    CONTROL_CHANNELS,
    LOOP_CHANNELS,
    SIL_CHANNELS,
    TelemetryWriter,
    load,
)
from pneuctl.runtime.clock import RealtimeClock  # noqa: E402
from pneuctl.schema.realtime import RealtimeConfig  # noqa: E402
from pneuctl.system.realtime import GcFreeze, apply_realtime, release_realtime  # noqa: E402

CHANNELS = CONTROL_CHANNELS + LOOP_CHANNELS + SIL_CHANNELS
Ts = 4.0e-4


class Blocked(io.TextIOBase):
    def __init__(self):
        self.gate = threading.Event()

    def write(self, s: str) -> int:
        self.gate.wait()
        return len(s)


def work(n: int = 100) -> float:
    """~100 us of plain-float Python, like a control cycle."""
    x = 0.0
    for i in range(n):
        x = x * 0.5 + i * 1e-3
    return x


def run_case(name: str, seconds: float, out: Path, mode: str, rt: RealtimeConfig) -> dict:
    meta = {"kind": "bench"}
    tw = TelemetryWriter(out / "telemetry", CHANNELS, meta, batch=int(round(0.1 / Ts)))
    console = None
    rec = None
    if mode != "in-loop":
        console = Blocked() if mode == "blocked" else io.StringIO()
        rec = Recorder(tw, out / "events.jsonl", console, priority=1 if mode == "fifo" else 0)
    sink = rec if rec is not None else tw
    n = int(seconds / Ts)
    lat = np.zeros(n, dtype=np.int64)
    rcall = np.zeros(n, dtype=np.int64)
    row = tuple(0 if c.dtype.startswith("i") else 0.0 for c in CHANNELS)
    clock = RealtimeClock(Ts)
    ctx = switch_interval(LOOP_SWITCH_INTERVAL) if mode in ("recorder-short", "blocked", "fifo") else nullcontext()
    report = apply_realtime(rt)
    perf = time.perf_counter_ns
    try:
        with ctx, GcFreeze(True):
            clock.start()
            k = 0
            for i in range(n):
                k = clock.wait(k)
                lat[i] = clock.latency_ns
                work()
                c0 = perf()
                sink.append(row)
                if rec is not None and i % 250 == 0:
                    rec.event({"t": k * Ts, "event": "overruns", "missed_cycles": clock.total_missed})
                rcall[i] = perf() - c0
                k += 1
    finally:
        release_realtime()
        if rec is not None:
            rec.close(timeout=1.0)
            if isinstance(console, Blocked):
                console.gate.set()
        else:
            tw.close()
    rows = len(load(out / "telemetry")["t"])
    return {"name": name, "lat": lat, "rec": rcall, "missed": clock.total_missed, "rows": rows, "n": n,
            "dropped": rec.rows_dropped if rec else 0, "rt": ", ".join(report.applied) or "no RT settings"}


def fmt(v: np.ndarray) -> str:
    p = np.percentile(v, [50, 99, 99.9]) / 1e3
    return f"p50 {p[0]:8.2f}  p99 {p[1]:8.2f}  p99.9 {p[2]:8.2f}  max {v.max() / 1e3:9.2f} us"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0, help="per case and round")
    ap.add_argument("--rounds", type=int, default=3, help="the cases run round-robin this many times")
    args = ap.parse_args()
    rt = RealtimeConfig()
    cases = [("in-loop", "in-loop"), ("recorder 5ms", "recorder"), ("recorder 0.1ms", "recorder-short"),
             ("recorder 0.1ms + blocked", "blocked"), ("recorder 0.1ms, FIFO 1", "fifo")]
    runs: dict[str, list[dict]] = {name: [] for name, _ in cases}
    with tempfile.TemporaryDirectory() as d:
        for r in range(args.rounds):  # round-robin, so slow drifts of the host's load hit every case alike
            for i, (name, mode) in enumerate(cases):
                out = Path(d) / f"{r}-{i}"
                out.mkdir()
                runs[name].append(run_case(name, args.seconds, out, mode, rt))
    results = []
    for name, rs in runs.items():
        r = {k: np.concatenate([x[k] for x in rs]) for k in ("lat", "rec")}
        r.update({k: sum(x[k] for x in rs) for k in ("missed", "rows", "n", "dropped")})
        r.update(name=name, rt=rs[0]["rt"])
        results.append(r)
    print(f"{args.rounds} x {args.seconds:g} s per case at {1 / Ts:g} Hz; {results[0]['rt']}")
    for r in results:
        print(f"{r['name']:<26} wake latency  {fmt(r['lat'])}")
        print(f"{'':<26} record calls  {fmt(r['rec'])}")
        print(f"{'':<26} {r['missed']} cycles missed, {r['rows']} of {r['n']} rows in the file, "
              f"{r['dropped']} dropped")
    ref = np.percentile(results[0]["lat"], 99.9)
    print("wake latency p99.9 / in-loop p99.9: "
          + ", ".join(f"{r['name']} {np.percentile(r['lat'], 99.9) / ref:.2f}" for r in results[1:]))


if __name__ == "__main__":
    main()
