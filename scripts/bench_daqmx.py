#!/usr/bin/env python3
"""Per-cycle cost of read + write: the daqmx driver on the simulated device against the sil driver.

Both drivers run the same plant (config/rig-sim.yaml: the rig's channels and scaling, the SIL
plant of config/sil.yaml) in lockstep for --cycles cycles, holding the valves at the safe
voltages; each read and each write is timed with perf_counter_ns. The daqmx figure includes
nidaqmx's own Python layer (Task, stream readers and writers, the watchdog reset) and the
simulated device; the plant's share inside the device (RK4 and the sensor model, the same
work the sil driver does) is timed too and subtracted in the last column, which is then what
the daqmx path adds on top of the plant, C library time excluded (on the rig that is a few
DAQmx calls into the driver, not measured here). Noisy VM: figures vary run to run; nothing
is asserted.

    .venv/bin/python scripts/bench_daqmx.py [--cycles 20000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.contract import CycleInfo, ValveCommand  # noqa: E402
from hal.daqmx.simulated import SimulatedDaqmxDriver  # noqa: E402
from hal.sil.driver import SilDriver  # noqa: E402
from pneuctl.config import load_config  # noqa: E402


def measure(driver, n: int, plant_ns: list[int] | None = None):
    """read and write times (ns) of n cycles, after 200 warm-up cycles."""
    safe = ValveCommand(5.0, 5.0)
    driver.configure(safe)
    driver.activate()
    info = CycleInfo(period_ns=400_000, lockstep=True)
    rd = np.zeros(n, dtype=np.int64)
    wr = np.zeros(n, dtype=np.int64)
    pc = time.perf_counter_ns
    try:
        for k in range(n + 200):
            info.index = k
            t0 = pc()
            driver.read(info)
            t1 = pc()
            driver.write(safe, info)
            t2 = pc()
            if k >= 200:
                rd[k - 200], wr[k - 200] = t1 - t0, t2 - t1
            elif plant_ns is not None:
                plant_ns.clear()
    finally:
        driver.close()
    return rd, wr


def timed_plant(plant, acc: list[int]):
    """Wrap the plant's advance and measure with a timer (the device's share of the read)."""
    adv, mea = plant.advance, plant.measure
    pc = time.perf_counter_ns

    def advance(*a):
        t = pc()
        adv(*a)
        acc.append(pc() - t)

    def measure_(*a):
        t = pc()
        r = mea(*a)
        acc.append(pc() - t)
        return r

    plant.advance, plant.measure = advance, measure_


def line(name: str, ns: np.ndarray) -> str:
    us = ns / 1e3
    return (f"{name:<34} median {np.median(us):7.2f} us   p99 {np.percentile(us, 99):7.2f} us   "
            f"max {us.max():8.1f} us")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, default=20000)
    a = ap.parse_args()
    cfg = load_config(ROOT / "config" / "rig-sim.yaml")
    sil_cfg = load_config(ROOT / "config" / "sil.yaml")
    n = a.cycles
    sil = SilDriver.from_config(sil_cfg)
    plant_sil: list[int] = []
    timed_plant(sil.plant, plant_sil)
    s_rd, s_wr = measure(sil, n, plant_sil)
    dq = SimulatedDaqmxDriver.from_config(cfg)
    plant_dq: list[int] = []
    timed_plant(dq.plant, plant_dq)
    d_rd, d_wr = measure(dq, n, plant_dq)
    p_sil = np.array(plant_sil[-2 * n:]).reshape(n, 2).sum(axis=1)
    p_dq = np.array(plant_dq[-2 * n:]).reshape(n, 2).sum(axis=1)
    print(f"{n} cycles each, lockstep, valves held at 5 V; per cycle:")
    print(line("sil    read", s_rd))
    print(line("sil    write", s_wr))
    print(line("sil    read + write", s_rd + s_wr))
    print(line("daqmx  read (simulated device)", d_rd))
    print(line("daqmx  write (incl. watchdog reset)", d_wr))
    print(line("daqmx  read + write", d_rd + d_wr))
    print(line("plant share (RK4 + sensors), sil", p_sil))
    print(line("plant share, daqmx device", p_dq))
    extra = (d_rd + d_wr - p_dq) - (s_rd + s_wr - p_sil)
    print(line("daqmx minus sil, plant excluded", extra))
    print(f"daqmx / sil read + write (median): {np.median(d_rd + d_wr) / np.median(s_rd + s_wr):.2f}")


if __name__ == "__main__":
    main()
