#!/usr/bin/env python3
"""Real-time loop quality: the SIL loop at 2.5 kHz against a reference measured right after it.

1. `pneuctl run` on config/sil.yaml (simulated plant in real time, full control chain,
   watchdog), alternately with recording off and on (telemetry and events to a temporary
   directory through the background recorder), --windows windows of --seconds each; wake-up
   latency after each absolute deadline, compute time per cycle, overruns, faults, per
   condition over all its windows, and telemetry's cost in the loop (on - off).
2. Reference, same period and priority: `cyclictest` (rt-tests) when installed, otherwise
   the project's own minimal sleep-then-spin loop (pneuctl.runtime.clock.RealtimeClock) with no
   work in it.

Prints the distributions (over all windows of a condition, and the compute p99 of each
window with their median: one window that caught a burst of host noise does not make the
median) and, as its last line, `loop p99 / reference p99: X`.
These machines are noisy VMs: figures vary run to run; nothing here is asserted.

    .venv/bin/python scripts/bench_loop.py [--seconds 10] [--windows 2] [--config config/sil.yaml]
                                           [--code ../base13] [--cpus 1]

`--code DIR` runs another checkout's code (e.g. a `git worktree` of the commit before a change)
under this script, for a before/after in the same machine state (run both in turn).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CODE = ROOT
if "--code" in sys.argv:  # before the imports below: they must come from that checkout
    CODE = Path(sys.argv[sys.argv.index("--code") + 1]).resolve()
sys.path.insert(0, str(CODE))

from _benchstats import capture_sessions, load_pinned  # noqa: E402  (this checkout's, whatever --code runs)

from pneuctl.config import load_config  # noqa: E402
from pneuctl.runtime.clock import RealtimeClock  # noqa: E402
from pneuctl.runtime.run import percentiles, run  # noqa: E402
from pneuctl.system.realtime import GcFreeze, apply_realtime, release_realtime  # noqa: E402


class _BusyTime:
    """The loop's busy time per cycle: from the clock's return (the cycle starts) to its next
    wait (everything the cycle did: read, plant, watchdog, control step, write, truth and
    telemetry row, housekeeping). The loop's own `compute` spans only watchdog and control
    step, so telemetry's cost shows here. Measured by wrapping RealtimeClock.wait (two
    perf_counter_ns calls per cycle, in every condition alike)."""

    def __init__(self, n: int):
        self.ns = np.zeros(n, dtype=np.int64)
        self.i = 0
        self.t_ret: int | None = None

    def install(self) -> None:
        import time

        from pneuctl.runtime import clock as clock_module

        wait = clock_module.RealtimeClock.wait
        perf = time.perf_counter_ns
        me = self

        def timed_wait(clock, k):
            t = perf()
            if me.t_ret is not None and me.i < len(me.ns):
                me.ns[me.i] = t - me.t_ret
                me.i += 1
            r = wait(clock, k)
            me.t_ret = perf()
            return r

        clock_module.RealtimeClock.wait = timed_wait  # type: ignore[method-assign]

    def take(self) -> np.ndarray:
        out = self.ns[:self.i].copy()
        self.i = 0
        self.t_ret = None
        return out


def fmt(name: str, p: dict | None) -> str:
    if not p:
        return f"{name}: no data"
    return (f"{name:<28} p50 {p['p50_us']:8.2f}  p99 {p['p99_us']:8.2f}  p99.9 {p['p999_us']:8.2f}  "
            f"max {p['max_us']:9.2f}  us  (n={p['n']})")


def own_reference(period: float, seconds: float, cfg) -> dict:
    clock = RealtimeClock(period, cfg.loop.realtime.spin_time)
    n = int(seconds / period)
    lat = np.zeros(n, dtype=np.int64)
    rep = apply_realtime(cfg.loop.realtime)
    missed = 0
    try:
        with GcFreeze(True):
            clock.start()
            k = 0
            i = 0
            while i < n:
                k = clock.wait(k)
                lat[i] = clock.latency_ns
                missed += clock.missed
                i += 1
                k += 1
    finally:
        release_realtime()
    p = percentiles(lat)
    p["missed"] = missed
    p["what"] = "own sleep-then-spin loop, no work (" + (", ".join(rep.applied) or "no RT settings") + ")"
    return p


def cyclictest_reference(period: float, seconds: float, priority: int) -> dict | None:
    exe = shutil.which("cyclictest")
    if not exe:
        return None
    loops = int(seconds / period)
    cmd = [exe, "-m", "-p", str(priority), "-i", str(int(period * 1e6)), "-l", str(loops), "-q", "-h", "20000"]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 3 + 30).stdout
    except (subprocess.SubprocessError, OSError):
        return None
    hist = {}
    for line in out.splitlines():
        m = re.match(r"^(\d+)\s+(\d+)", line)
        if m:
            hist[int(m.group(1))] = int(m.group(2))
    if not hist:
        return None
    us = np.repeat(np.array(list(hist.keys()), dtype=np.int64), np.array(list(hist.values())))
    mx = re.search(r"# Max Latencies:\s+(\d+)", out)
    p = percentiles(us * 1000)
    if mx:
        p["max_us"] = float(mx.group(1))
    p["what"] = " ".join(cmd)
    return p


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds per window")
    ap.add_argument("--windows", type=int, default=2, help="windows per condition (recording off, on), alternating")
    ap.add_argument("--config", default=str(ROOT / "config" / "sil.yaml"))
    ap.add_argument("--code", default=None, help="checkout whose code runs (default: this one)")
    ap.add_argument("--cpus", default=None, help="pin the loop and the reference to these CPUs (e.g. 1 or 2,3): "
                    "loop.realtime.cpus over the config's")
    args = ap.parse_args()
    sessions = capture_sessions()
    cfg = load_pinned(load_config, args.config, [int(c) for c in args.cpus.split(",")] if args.cpus else None)
    Ts = cfg.loop.period
    busy_time = _BusyTime(int(args.seconds / Ts) + 1000)
    busy_time.install()
    busy: dict[str, list[np.ndarray]] = {"off": [], "on": []}
    comp: dict[str, list[np.ndarray]] = {"off": [], "on": []}
    lat: dict[str, list[np.ndarray]] = {"off": [], "on": []}
    res: dict[str, list] = {"off": [], "on": []}
    applied = ""
    print(f"code: {CODE}")
    with tempfile.TemporaryDirectory(prefix="bench_loop_") as tmp:
        for w in range(args.windows):
            for cond in (("off", "on") if w % 2 == 0 else ("on", "off")):
                print(f"1) real-time SIL loop, recording {cond}, window {w + 1}: {args.seconds:g} s at "
                      f"{1 / Ts:.0f} Hz ({args.config}) ...", flush=True)
                rec = str(Path(tmp) / f"rec{w}") if cond == "on" else None
                busy_time.take()
                summary = run(cfg, args.seconds, rec, console=None)
                busy[cond].append(busy_time.take()[50:])  # without the first cycles' start-up
                applied = (", ".join(summary.applied) or "none") + (
                    f"; refused: {'; '.join(summary.warnings)}" if summary.warnings else "")
                res[cond].append(summary.result)
                st = sessions[-1].loop.stats()
                comp[cond].append(st["compute_ns"])
                lat[cond].append(st["latency_ns"])
    print(f"   real-time settings: {applied}")
    print("2) reference ...", flush=True)
    ref = cyclictest_reference(Ts, args.seconds, cfg.loop.realtime.priority) or own_reference(Ts, args.seconds, cfg)
    out = {}
    for cond in ("off", "on"):
        c, la = percentiles(np.concatenate(comp[cond])), percentiles(np.concatenate(lat[cond]))
        b = percentiles(np.concatenate(busy[cond]))
        out[cond] = (c, la, b)
        rs = res[cond]
        print(fmt(f"recording {cond}: wake latency", la))
        print(fmt(f"recording {cond}: compute", c))
        print(fmt(f"recording {cond}: busy", b))
        per = sorted(float(np.percentile(w, 99)) / 1e3 for w in comp[cond])
        print(f"{'':<28} compute p99 per window: {', '.join(f'{v:.2f}' for v in per)} us; median "
              f"{float(np.median(per)):.2f} us")
        print(f"{'':<28} {sum(r.cycles for r in rs)} cycles, {sum(r.missed for r in rs)} missed in "
              f"{sum(r.overruns for r in rs)} overruns, {sum(len(r.faults) for r in rs)} faults"
              + "".join(f"\n    fault at {t:.4f} s: {cause}" for r in rs for t, cause in r.faults))
    on, off = out["on"][2], out["off"][2]
    print(f"telemetry's cost in the loop (busy time, on - off): p50 {on['p50_us'] - off['p50_us']:+.2f}  "
          f"p99 {on['p99_us'] - off['p99_us']:+.2f} us")
    print(fmt("reference wake latency", ref) + (f", {ref.get('missed', 0)} missed" if "missed" in ref else ""))
    print(f"reference: {ref['what']}")
    for cond in ("off", "on"):
        la = out[cond][1]
        ratio = la["p99_us"] / ref["p99_us"] if ref["p99_us"] > 0 else float("inf")
        print(f"loop p99 / reference p99 (recording {cond}): {ratio:.2f}")


if __name__ == "__main__":
    main()
