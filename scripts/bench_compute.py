#!/usr/bin/env python3
"""The loop's compute of one clean cycle (watchdog judges the sample, control step, command
checked), in microseconds: one compiled call (pneuctl.runtime.judged_step) against the
watchdog's and the cycle's own calls one after the other (what the loop did before it).

Inputs: the recorded samples and set points of config/scenarios/contact-loss.yaml (the
parity test's recording, tests/data/parity_pre13.npz), replayed in order; each kind has its
own watchdog and cycle and reports its command to its watchdog after each cycle (untimed),
as the loop does. The two alternate in windows of WINDOW cycles, so host noise lands on
both alike; the garbage collector is frozen and off, as in the real-time loop. The timed
span is the loop's `compute_ns`.

With `--realtime W`: then the real-time SIL loop (`pneuctl run` on config/sil.yaml, recording
off, `--seconds` per window, `--cpus` pinned as bench_loop.py pins it) in 2W windows, the two
kinds alternating; its compute per cycle (the loop's compute_ns) per kind over its windows.
In real time every cycle starts with cold caches after the sleep, where the Python between
the two calls costs several times what it costs warm.

    .venv/bin/python scripts/bench_compute.py [--cycles 100000] [--realtime 3 [--seconds 5] [--cpus 1]]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.contract import SensorSample  # noqa: E402
from pneuctl.config import Config  # noqa: E402
from pneuctl.control.cycle import ControlCycle  # noqa: E402
from pneuctl.runtime.judged_step import NOT_READY, JudgedStep  # noqa: E402
from pneuctl.runtime.realtime import GcFreeze  # noqa: E402
from pneuctl.runtime.watchdog import Watchdog  # noqa: E402
from scripts._benchstats import capture_sessions, load_pinned, report  # noqa: E402
from tests.reference import parity  # noqa: E402

WINDOW = 1000
PERIOD_NS = 400_000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=100_000, help="cycles measured for each of the two")
    ap.add_argument("--realtime", type=int, default=0, help="windows per kind of the real-time loop (0: none)")
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds per real-time window")
    ap.add_argument("--cpus", default=None, help="pin the real-time loop to these CPUs (e.g. 1)")
    args = ap.parse_args()

    rec, configs = parity.load()
    cfg = Config.model_validate(configs["contact-loss"])
    seq = [c for c in parity.calls(rec, "contact-loss") if c[0] == "step"]
    n_rec = len(seq)
    print(f"inputs: {n_rec} recorded cycles of contact-loss, {args.cycles} measured per kind, alternating in "
          f"windows of {WINDOW}")

    def make():
        wd, cycle = Watchdog.from_config(cfg), ControlCycle.from_config(cfg)
        return wd, cycle, JudgedStep(wd, cycle), SensorSample()

    kinds = ("new", "reference")  # new: JudgedStep; reference: check_sample + compute
    state = {name: make() for name in kinds}
    times: dict[str, list[int]] = {name: [] for name in kinds}
    perf = time.perf_counter_ns
    with GcFreeze(True):  # collected, frozen and off, as in the real-time loop
        for w0 in range(0, args.cycles, WINDOW):
            for name in kinds:
                wd, cycle, judged, s = state[name]
                sp = cycle.setpoints
                tl = times[name]
                for k in range(w0, min(w0 + WINDOW, args.cycles)):
                    i = k % n_rec
                    if i == 0 and k:  # the recording over again from a fresh state
                        wd, cycle, judged, s = state[name] = make()
                        sp = cycle.setpoints
                    _op, _k, sv, spv, _u, _c = seq[i]
                    s.p11, s.p12, s.p21, s.p22, s.x1, s.x2 = sv
                    s.index = i + 1
                    sp.q_d2, sp.tau_d_f, sp.stiffness, sp.damping = spv
                    now = i * PERIOD_NS
                    if name == "new":
                        t0 = perf()
                        cmd = judged.step(s, i, 0, now)  # the command checked too
                        ok = cmd is not None and cmd is not NOT_READY
                        t1 = perf()
                    else:
                        t0 = perf()
                        wd.check_sample(s, 0, None, None, now)
                        ok = wd.fault is None
                        if ok:
                            cmd = cycle.compute(s, i)
                            ok = wd.check_command(cmd) is None
                        t1 = perf()
                    if not ok:
                        raise SystemExit(f"{name}: the watchdog refused recorded cycle {i}: {wd.fault}")
                    tl.append(t1 - t0)
                    wd.commanded(cmd)
                    cycle.publish()
    print("new: one compiled call (JudgedStep); reference: check_sample + ControlCycle.compute")
    res = report(times, kinds, "the loop's compute of a clean cycle")
    print(f"compute median: {res['new'][0]:.2f} us (two calls: {res['reference'][0]:.2f} us)")
    if args.realtime:
        realtime(args.realtime, args.seconds, args.cpus)


def realtime(windows: int, seconds: float, cpus: str | None) -> None:
    from pneuctl.config import load_config
    from pneuctl.runtime import run as run_module

    opened = capture_sessions()
    cfg = load_pinned(load_config, ROOT / "config" / "sil.yaml", [int(c) for c in cpus.split(",")] if cpus else None)
    step = JudgedStep.step
    times: dict[str, list[int]] = {"new": [], "reference": []}
    print(f"real-time SIL loop, recording off, {windows} windows of {seconds:g} s per kind, alternating"
          + (f", pinned to CPU {cpus}" if cpus else ""), flush=True)
    try:
        for w in range(2 * windows):
            name = ("new", "reference")[(w + w // 2) % 2]  # new, ref, ref, new, new, ref, ...
            JudgedStep.step = step if name == "new" else lambda self, *a: NOT_READY  # type: ignore[method-assign]
            opened.clear()
            summary = run_module.run(cfg, seconds, None, console=None)
            c = opened[-1].loop.stats()["compute_ns"]
            times[name].extend(int(v) for v in c)
            print(f"  window {w + 1} {name:9s}: compute median {np.median(c) / 1e3:.2f} us, p99 "
                  f"{np.percentile(c, 99) / 1e3:.2f} us ({summary.result.cycles} cycles, {summary.result.missed} "
                  f"missed, {len(summary.result.faults)} faults)", flush=True)
    finally:
        JudgedStep.step = step  # type: ignore[method-assign]
    print("real time: new: one compiled call; reference: check_sample + ControlCycle.compute")
    report(times, ("new", "reference"), "the real-time loop's compute per cycle")


if __name__ == "__main__":
    main()
