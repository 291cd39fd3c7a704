#!/usr/bin/env python3
"""Cost of the watchdog's per-cycle calls (check_sample + check_command + commanded), in microseconds.

Inputs are recorded: every call the loop made on its watchdog in a lockstep SIL run of
config/scenarios/contact-loss.yaml (tracking, contact, torque control, contact loss, hold,
realign; every check on, no fault), replayed cycle by cycle: the sample with its lateness and
start time, then the command the cycle wrote.

Reference, measured in the same run: the watchdog as it was before its check was compiled
(commit 574f8dc), kept frozen as the parity reference (tests/reference/watchdog_pre). The two alternate
in windows of WINDOW cycles, each replaying the same stretch of the recording from its own
state, so host noise lands on both alike. The garbage collector is frozen and off, as in the
real-time loop.

    .venv/bin/python scripts/bench_watchdog.py [--cycles 100000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.contract import SensorSample, ValveCommand  # noqa: E402
from pneuctl.runtime.watchdog import Watchdog  # noqa: E402
from pneuctl.system.realtime import GcFreeze  # noqa: E402
from scripts._benchstats import report  # noqa: E402
from tests.reference import watchdog_calls as wc  # noqa: E402
from tests.reference.watchdog_pre.watchdog import Watchdog as ReferenceWatchdog  # noqa: E402

WINDOW = 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=100_000, help="cycles measured for each of the two")
    args = ap.parse_args()

    cfg, calls = wc.record(wc.scenario_file("contact-loss"))
    cycles: list[tuple[SensorSample, int, int, ValveCommand]] = []
    for i, c in enumerate(calls):
        if c[0] != "sample":
            continue
        assert c[1] is not None and c[3] is None and c[4] is None, "a clean run: a sample every cycle"
        assert calls[i + 1][0] == "command" and calls[i + 2][0] == "commanded", calls[i:i + 3]
        s = SensorSample()
        for f, v in zip(wc.FIELDS, c[1]):
            setattr(s, f, v)
        cycles.append((s, c[2], c[5], ValveCommand(calls[i + 1][1], calls[i + 1][2])))
    n_rec = len(cycles)
    print(f"inputs: {n_rec} recorded cycles of contact-loss, {args.cycles} measured per watchdog, "
          f"alternating in windows of {WINDOW}")

    kinds = {"new": Watchdog, "reference": ReferenceWatchdog}
    wds = {name: cls.from_config(cfg) for name, cls in kinds.items()}
    times: dict[str, list[int]] = {name: [] for name in kinds}
    perf = time.perf_counter_ns
    with GcFreeze(True):  # collected, frozen and off, as in the real-time loop
        for w0 in range(0, args.cycles, WINDOW):
            for name, cls in kinds.items():
                wd = wds[name]
                tl = times[name]
                for k in range(w0, min(w0 + WINDOW, args.cycles)):
                    i = k % n_rec
                    if i == 0 and k:
                        wd = wds[name] = cls.from_config(cfg)  # the recording over again from its first state
                    s, late, now, cmd = cycles[i]
                    t0 = perf()
                    if wd.check_sample(s, late, None, None, now) is None and wd.check_command(cmd) is None:
                        wd.commanded(cmd)
                    tl.append(perf() - t0)
                    if wd.fault is not None:
                        raise SystemExit(f"{name}: a fault on the clean recording at cycle {i}: {wd.fault}")
    report(times, kinds, "target: median <= 1.5 us", max_ratio=True)


if __name__ == "__main__":
    main()
