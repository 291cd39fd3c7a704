#!/usr/bin/env python3
"""Speed of the SIL plant alone: simulated seconds per wall second at the RK4 step of the config.

The input is what a closed loop feeds the plant: both valves near their centre (all eight
flow paths open, the most expensive case), voltages changing every 0.4 ms control period,
the link pressed on a contact. Each control period is one `plant.advance()` call, timed
individually, so the figures include the Python call overhead a loop pays.

Reference, measured in the same run: the same RK4 integrator structure on a linear
14-state ODE (so the ratio is what the gas and joint equations cost on top of the
integrator itself).

    .venv/bin/python scripts/bench_plant.py [--config config/sil.yaml] [--runs 5] [--seconds 1] [--code ../base13]

`--code DIR` runs another checkout's plant (e.g. a `git worktree` of the commit before a
change) under this script: run both in turn for a before/after against the same reference.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numba
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CODE = ROOT
if "--code" in sys.argv:  # before the imports below: they must come from that checkout
    CODE = Path(sys.argv[sys.argv.index("--code") + 1]).resolve()
sys.path.insert(0, str(CODE))

from hal.model.dynamics import N_STATE  # noqa: E402
from hal.sil import Plant  # noqa: E402


@numba.njit(cache=True)
def _rk4_linear(x, a, h, n, scratch):
    k = scratch[0]
    acc = scratch[1]
    tmp = scratch[2]
    for _ in range(n):
        for i in range(N_STATE):
            tmp[i] = x[i]
            acc[i] = 0.0
        for stage in range(4):
            for i in range(N_STATE):
                k[i] = -a * tmp[(i + 1) % N_STATE]
            w = 1.0 if stage == 0 or stage == 3 else 2.0
            c = 0.5 * h if stage < 2 else h
            for i in range(N_STATE):
                acc[i] += w * k[i]
                tmp[i] = x[i] + c * k[i]
        for i in range(N_STATE):
            x[i] += h / 6.0 * acc[i]
    return x[0]


def pct(v: list[float], p: float) -> float:
    s = sorted(v)
    return s[min(len(s) - 1, int(math.ceil(p / 100.0 * len(s))) - 1)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "config" / "sil.yaml"))
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated seconds per run")
    ap.add_argument("--period", type=float, default=4e-4, help="control period between voltage changes, s")
    ap.add_argument("--code", default=None, help="checkout whose plant runs (default: this one)")
    args = ap.parse_args()

    plant = Plant.from_config(args.config)  # compiles or loads the numba cache here, untimed
    h = plant.h
    n_per = int(round(args.period / h))
    cycles = int(round(args.seconds / args.period))
    rtfs, per_cycle_us = [], []
    for run in range(args.runs):
        plant = Plant.from_config(args.config)
        plant.set_contact(math.radians(-0.57))
        t_run = time.perf_counter()
        for k in range(cycles):
            t = k * args.period
            u1 = 5.0 - 0.15 + 0.1 * math.sin(2 * math.pi * 2.0 * t)
            u2 = 5.0 + 0.15 - 0.1 * math.sin(2 * math.pi * 2.0 * t)
            t0 = time.perf_counter()
            plant.advance(u1, u2, args.period)
            per_cycle_us.append((time.perf_counter() - t0) * 1e6)
        wall = time.perf_counter() - t_run
        rtfs.append(args.seconds / wall)
        print(f"run {run + 1}: {args.seconds:g} s simulated in {wall * 1e3:.1f} ms wall -> real-time factor "
              f"{rtfs[-1]:.1f}  (q end {plant.state.q:+.4f} rad, contact torque {plant.truth().tau_contact:.3f} N m)")

    x = np.ones(N_STATE)
    scratch = np.zeros((3, N_STATE))
    _rk4_linear(x, 1.0, h, 1, scratch)
    ref_us = []
    for _ in range(2000):
        t0 = time.perf_counter()
        _rk4_linear(x, 1.0, h, n_per, scratch)
        ref_us.append((time.perf_counter() - t0) * 1e6)

    print(f"per control period ({n_per} RK4 steps of {h:g} s), microseconds:")
    print(f"  plant     median {statistics.median(per_cycle_us):7.2f}  p99 {pct(per_cycle_us, 99):7.2f}  "
          f"max {max(per_cycle_us):8.2f}  ({statistics.median(per_cycle_us) / n_per * 1e3:.0f} ns per RK4 step)")
    print(f"  reference median {statistics.median(ref_us):7.2f}  p99 {pct(ref_us, 99):7.2f}  "
          f"max {max(ref_us):8.2f}  (same RK4 on a linear {N_STATE}-state ODE)")
    print(f"  ratio plant / reference (median): {statistics.median(per_cycle_us) / statistics.median(ref_us):.1f}")
    print(f"runs: {', '.join(f'{r:.1f}' for r in rtfs)}")
    print(f"plant real-time factor: {statistics.median(rtfs):.1f} (median of {args.runs} runs, RK4 step {h:g} s, "
          f"target >= 30; code {CODE})")


if __name__ == "__main__":
    main()
