"""Shared by the benchmarks: percentiles and the report of a new implementation timed against
its frozen reference in alternating windows (bench_controller.py, bench_watchdog.py,
bench_compute.py), the fixed plain-Python workload the whole-command benchmarks read their
times against (bench_sim.py, bench_sil_read.py), and for the real-time ones (bench_loop.py,
bench_compute.py) the sessions `pneuctl run` opens and a config pinned to CPUs.

pneuctl is imported inside the functions that need it: bench_loop.py chooses, before its
imports, which checkout's pneuctl runs (--code)."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def reference() -> float:
    """Seconds for a fixed plain-Python workload (its spread on our VMs: docs/design.md, "Timing
    on our machines")."""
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


def capture_sessions() -> list:
    """A list that gets every session `pneuctl.runtime.run.run` opens from now on, to read its
    loop's per-cycle timing afterwards (a run's summary holds only percentiles)."""
    import pneuctl.runtime.run as run_module

    sessions: list = []
    opened = run_module.Session.open

    def open_and_keep(*a: Any, **kw: Any) -> Any:
        s = opened(*a, **kw)
        sessions.append(s)
        return s

    run_module.Session.open = open_and_keep  # type: ignore[method-assign]
    return sessions


def load_pinned(load_config: Callable[[str], Any], config: str | Path, cpus: list[int] | None) -> Any:
    """`config` loaded with loop.realtime.cpus set to `cpus` (None: as it is), through a file
    beside it that extends it: works with any checkout's config loader."""
    config = Path(config)
    if not cpus:
        return load_config(str(config))
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", prefix="bench_", dir=config.parent) as f:
        f.write(f"extends: {config.name}\nloop:\n  realtime:\n    cpus: {list(cpus)}\n")
        f.flush()
        return load_config(f.name)
