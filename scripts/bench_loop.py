#!/usr/bin/env python3
"""Real-time loop quality: the SIL loop at 2.5 kHz against a reference measured right after it.

1. `pneuctl run` on config/sil.yaml (simulated plant in real time, full control chain,
   watchdog, recording off) for --seconds; wake-up latency after each absolute deadline,
   compute time per cycle, overruns, faults.
2. Reference, same period and priority: `cyclictest` (rt-tests) when installed, otherwise
   the project's own minimal sleep-then-spin loop (pneuctl.runtime.clock.RealtimeClock) with no
   work in it.

Prints the distributions and, as its last line, `loop p99 / reference p99: X`.
These machines are noisy VMs: figures vary run to run; nothing here is asserted.

    .venv/bin/python scripts/bench_loop.py [--seconds 30] [--config config/sil.yaml]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pneuctl.config import load_config  # noqa: E402
from pneuctl.runtime.clock import RealtimeClock  # noqa: E402
from pneuctl.runtime.realtime import GcFreeze, apply_realtime, release_realtime  # noqa: E402
from pneuctl.runtime.run import percentiles, run  # noqa: E402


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
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--config", default=str(ROOT / "config" / "sil.yaml"))
    args = ap.parse_args()
    cfg = load_config(args.config)
    Ts = cfg.loop.period
    print(f"1) real-time SIL loop, {args.seconds:g} s at {1 / Ts:.0f} Hz ({args.config}) ...", flush=True)
    summary = run(cfg, args.seconds, None)
    r = summary.result
    lat, comp = summary.stats["latency"], summary.stats["compute"]
    print(f"   real-time settings: {', '.join(summary.applied) or 'none'}"
          + (f"; refused: {'; '.join(summary.warnings)}" if summary.warnings else ""))
    print("2) reference ...", flush=True)
    ref = cyclictest_reference(Ts, args.seconds, cfg.loop.realtime.priority) or own_reference(Ts, args.seconds, cfg)
    print(fmt("loop wake latency", lat))
    print(fmt("loop compute", comp))
    print(f"{'loop':<28} {r.cycles} cycles, {r.missed} missed in {r.overruns} overruns, {len(r.faults)} faults"
          + "".join(f"\n    fault at {t:.4f} s: {c}" for t, c in r.faults))
    print(fmt("reference wake latency", ref) + (f", {ref.get('missed', 0)} missed" if "missed" in ref else ""))
    print(f"reference: {ref['what']}")
    ratio = lat["p99_us"] / ref["p99_us"] if ref["p99_us"] > 0 else float("inf")
    print(f"loop p99 / reference p99: {ratio:.2f}")


if __name__ == "__main__":
    main()
