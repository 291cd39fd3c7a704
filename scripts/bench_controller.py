#!/usr/bin/env python3
"""Cost of one control cycle (sample in -> valve voltages out, every block), in microseconds.

Inputs are recorded: a closed-loop SIL run of config/scenarios/contact-loss.yaml (tracking,
contact, torque control, contact loss, hold, realign), replayed sample by sample through a
fresh ControlCycle, with the scenario's set points, for `--cycles` cycles (the recording is
repeated if shorter). The garbage collector is frozen and off, as in the real-time loop.

Reference, measured in the same run: one call of the impedance law (9), a single small
Python function, so the ratio says how many such calls one cycle costs on this machine.

    .venv/bin/python scripts/bench_controller.py [--cycles 100000]
"""

from __future__ import annotations

import argparse
import gc
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.contract import SensorSample  # noqa: E402
from pneuctl.control.cycle import ControlCycle  # noqa: E402
from pneuctl.control.impedance import impedance_torque  # noqa: E402
from pneuctl.experiments.scenario import load_scenario  # noqa: E402
from pneuctl.experiments.sim import run_scenario  # noqa: E402
from pneuctl.recording.telemetry import load  # noqa: E402


def pct(sorted_v: list[int], p: float) -> float:
    return sorted_v[min(len(sorted_v) - 1, int(p / 100.0 * len(sorted_v)))] / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=100_000)
    ap.add_argument("--scenario", default=str(ROOT / "config" / "scenarios" / "contact-loss.yaml"))
    args = ap.parse_args()

    ls = load_scenario(args.scenario)
    with tempfile.TemporaryDirectory() as d:
        run_scenario(ls, d)
        tel = load(d).cycles()
    n_rec = len(tel["t"])
    cols = [tel[c].tolist() for c in ("p11", "p12", "p21", "p22", "xp1", "xp2", "sample_index", "q_d2", "tau_d_f")]
    rows = list(zip(*cols))
    Ts_ns = round(ls.config.loop.period * 1e9)
    samples = [SensorSample(index=int(r[6]), t_ns=i * Ts_ns, p11=r[0], p12=r[1], p21=r[2], p22=r[3],
                            x1=r[4], x2=r[5]) for i, r in enumerate(rows)]
    print(f"inputs: {n_rec} recorded cycles of {ls.scenario.name}, replayed {args.cycles} times in total")

    cycle = ControlCycle.from_config(ls.config)
    sp = cycle.setpoints
    times = [0] * args.cycles
    perf = time.perf_counter_ns
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        for k in range(args.cycles):
            i = k % n_rec
            if i == 0 and k:
                cycle = ControlCycle.from_config(ls.config)  # start the recording over from its first state
                sp = cycle.setpoints
            r = rows[i]
            sp.q_d2 = r[7]
            sp.tau_d_f = r[8]
            t0 = perf()
            cycle.step(samples[i], k)
            times[k] = perf() - t0
        ref = [0] * args.cycles
        for k in range(args.cycles):
            t0 = perf()
            impedance_torque(0.25, 0.01, 0.1, 0.05, 0.2, 0.04)
            ref[k] = perf() - t0
    finally:
        gc.enable()
        gc.unfreeze()
    times.sort()
    ref.sort()
    med = pct(times, 50)
    print(f"control cycle  median {med:6.2f}  p99 {pct(times, 99):6.2f}  p99.9 {pct(times, 99.9):6.2f}  "
          f"max {times[-1] / 1e3:8.2f}  us   (target: median <= 30, p99.9 <= 100)")
    print(f"reference      median {pct(ref, 50):6.2f}  p99 {pct(ref, 99):6.2f}  p99.9 {pct(ref, 99.9):6.2f}  "
          f"max {ref[-1] / 1e3:8.2f}  us   (one call of the impedance law)")
    print(f"ratio cycle / reference (median): {med / pct(ref, 50):.1f}")
    print(f"controller median: {med:.2f} us, p99.9: {pct(times, 99.9):.2f} us")


if __name__ == "__main__":
    main()
