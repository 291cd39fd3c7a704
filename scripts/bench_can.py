#!/usr/bin/env python3
"""Per-cycle cost of the CAN driver's read + write against the sil driver's, in one run.

Lockstep, no control chain: each driver reads and writes a fixed, slowly varying command for
--cycles cycles; only the driver's read() and write() are timed (perf_counter_ns around them).

    sil            SilDriver: read = advance the plant 40 RK4 steps + sample; write = store
    can            CanDriver alone: write = pack + python-can send, read = drain + unpack +
                   judge + fill the sample; the device emulator runs between the timed calls
                   (its plant and its frames are the node's work, not the driver's)
    can-emulated   the same driver with the emulator inside read/write, as `pneuctl sim` runs it
                   (so: plant + both ends of the frames), the figure to set beside sil

The bus is python-can's virtual interface (a queue per receiver, a deepcopy per frame sent:
python-can's cost, part of the figure). Nothing is asserted: these VMs are noisy.

    .venv/bin/python scripts/bench_can.py [--cycles 20000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hal  # noqa: E402
from hal.contract import CycleInfo, ValveCommand  # noqa: E402
from pneuctl.config import load_config  # noqa: E402


def bench(driver, n: int, between=None) -> np.ndarray:
    Ts_ns = 400_000
    info = CycleInfo(period_ns=Ts_ns, lockstep=True)
    cmd = ValveCommand(5.0, 5.0)
    out = np.zeros(n, dtype=np.int64)
    perf = time.perf_counter_ns
    driver.activate()
    for k in range(n):
        info.index = k
        info.deadline_ns = info.start_ns = k * Ts_ns
        if between is not None:
            between(info)  # the node's work (untimed)
        t0 = perf()
        driver.read(info)
        cmd.u1 = 5.0 + 0.05 * ((k % 200) - 100) / 100
        cmd.u2 = 10.0 - cmd.u1
        driver.write(cmd, info)
        out[k] = perf() - t0
        if between is not None:
            between(None)
    driver.deactivate()
    return out


def fmt(name: str, ns: np.ndarray) -> str:
    return (f"{name:<14} median {np.median(ns) / 1e3:7.2f} us   p99 {np.percentile(ns, 99) / 1e3:7.2f} us   "
            f"({len(ns)} cycles)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=20000)
    a = ap.parse_args()
    n = a.cycles
    sil_cfg = load_config(ROOT / "config" / "sil.yaml")
    emu_cfg = load_config(ROOT / "config" / "can-emulated.yaml")
    results = {}

    d = hal.create_driver("sil", sil_cfg)
    d.configure(None)
    results["sil"] = bench(d, n)
    d.close()

    # the CAN driver alone: the emulator's work moved out of the timed calls
    from hal.can.driver import CanDriver
    from hal.can.emulated import CanEmulatedDriver

    e = hal.create_driver("can-emulated", emu_cfg)
    assert isinstance(e, CanEmulatedDriver)
    e.configure(None)
    emu = e.emulator

    def node(info):
        if info is not None:
            emu.advance_to(info.start_ns)  # time passes: the plant, heartbeats
        else:
            emu.poll()  # the node takes the command and answers

    # CanDriver's own read/write on the emulated driver's bus (the subclass's hooks bypassed)
    class Plain:
        def activate(self):
            e.activate()

        def deactivate(self):
            e.deactivate()

        def read(self, info):
            return CanDriver.read(e, info)

        def write(self, cmd, info):
            return CanDriver.write(e, cmd, info)

    results["can"] = bench(Plain(), n, between=node)
    e.close()

    e = hal.create_driver("can-emulated", emu_cfg)
    e.configure(None)
    results["can-emulated"] = bench(e, n)
    e.close()

    print(f"per-cycle cost of read + write, lockstep, {n} cycles (python {sys.version.split()[0]})")
    for k, v in results.items():
        print("  " + fmt(k, v))
    s = np.median(results["sil"])
    print(f"  can / sil (median): {np.median(results['can']) / s:.2f}; can-emulated / sil: "
          f"{np.median(results['can-emulated']) / s:.2f}")


if __name__ == "__main__":
    main()
