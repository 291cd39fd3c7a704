"""Shared by the benchmarks: percentiles and the report of a new implementation timed against
its frozen reference in alternating windows (bench_controller.py, bench_watchdog.py), and the
fixed plain-Python workload the whole-command benchmarks read their times against
(bench_sim.py, bench_sil_read.py)."""

from __future__ import annotations

import time


def reference() -> float:
    """Seconds for a fixed plain-Python workload (~0.1 s on the 2-vCPU VMs)."""
    t = time.perf_counter()
    acc = 0
    for i in range(1_500_000):
        acc += i * i % 7
    return time.perf_counter() - t


def pct(sorted_v: list[int], p: float) -> float:
    """The p-th percentile of sorted nanoseconds, in microseconds."""
    return sorted_v[min(len(sorted_v) - 1, int(p / 100.0 * len(sorted_v)))] / 1e3


def report(times: dict[str, list[int]], kinds: tuple[str, ...], targets: str, max_ratio: bool = False
           ) -> dict[str, tuple[float, float, float, float]]:
    """Print median, p99, p99.9, max of each kind and the ratios new / reference; returns them."""
    res = {}
    for name in kinds:
        t = sorted(times[name])
        res[name] = (pct(t, 50), pct(t, 99), pct(t, 99.9), t[-1] / 1e3)
        print(f"{name:10s} median {res[name][0]:6.2f}  p99 {res[name][1]:6.2f}  p99.9 {res[name][2]:6.2f}  "
              f"max {res[name][3]:8.2f}  us")
    new, ref = res["new"], res["reference"]
    print(f"ratio new / reference: median {new[0] / ref[0]:.3f}  p99 {new[1] / ref[1]:.3f}  "
          f"p99.9 {new[2] / ref[2]:.3f}" + (f"  max {new[3] / ref[3]:.3f}" if max_ratio else "")
          + f"   ({targets})")
    return res
