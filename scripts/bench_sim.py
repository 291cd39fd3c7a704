#!/usr/bin/env python3
"""Whole-command speed of `pneuctl sim` on a scenario: wall time from process start to exit.

Each run is a fresh `python -m pneuctl.cli sim SCENARIO --out TMP` (imports, numba's cache
load, config, the lockstep loop, metrics, recording, exit), timed from outside. Prints, over
--runs runs, the median, p99 (= max for a handful) and max wall time, the whole-command
real-time factor (simulated s / wall s) and the in-loop factor `pneuctl sim` reports.

Reference, measured in the same run between the runs: a fixed plain-Python workload
(`reference()`), so a result from a busier machine can be read against its own reference.
`--base DIR` also times another checkout (e.g. `git worktree add ../base13 ab08b21`) with
this interpreter, alternating run by run, and prints the ratio.

    .venv/bin/python scripts/bench_sim.py [--scenario config/scenarios/contact-loss.yaml] [--runs 5]
                                          [--base ../base13]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _benchstats import reference  # scripts/ is sys.path[0] when a script runs

ROOT = Path(__file__).resolve().parents[1]


def one_run(repo: Path, scenario: str, out: Path) -> tuple[float, float, float]:
    """(wall s, simulated s, in-loop real-time factor) of one `pneuctl sim` in checkout `repo`."""
    env = dict(os.environ, PYTHONPATH=str(repo))
    cmd = [sys.executable, "-m", "pneuctl.cli", "sim", str(repo / scenario), "--out", str(out), "--overwrite"]
    t = time.perf_counter()
    p = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    sim_s = float(re.search(r"^scenario \S+: ([0-9.eE+-]+) s", p.stdout, re.M).group(1))  # type: ignore[union-attr]
    rtf = float(re.search(r"real-time factor: ([0-9.]+)", p.stdout).group(1))  # type: ignore[union-attr]
    return wall, sim_s, rtf


def summary(name: str, walls: list[float], sim_s: float, rtfs: list[float]) -> str:
    med = statistics.median(walls)
    return (f"{name:<10} wall median {med:6.3f} s  p99 {max(walls):6.3f}  max {max(walls):6.3f}  "
            f"-> whole command {sim_s / med:5.2f}x real time;  in-loop median {statistics.median(rtfs):5.1f}x "
            f"(min {min(rtfs):.1f}, max {max(rtfs):.1f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="config/scenarios/contact-loss.yaml", help="path inside the checkout")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--base", type=Path, default=None, help="another checkout to time alternately")
    args = ap.parse_args()
    repos = [("this", ROOT)] + ([("base", args.base.resolve())] if args.base else [])
    walls: dict[str, list[float]] = {n: [] for n, _ in repos}
    rtfs: dict[str, list[float]] = {n: [] for n, _ in repos}
    sim_s = 0.0
    refs = []
    with tempfile.TemporaryDirectory(prefix="bench_sim_") as tmp:
        for name, repo in repos:  # warm numba's cache and the file cache, untimed
            one_run(repo, args.scenario, Path(tmp) / name)
        for k in range(args.runs):
            refs.append(reference())
            order = repos if k % 2 == 0 else repos[::-1]
            for name, repo in order:
                w, sim_s, r = one_run(repo, args.scenario, Path(tmp) / name)
                walls[name].append(w)
                rtfs[name].append(r)
                print(f"  run {k + 1} {name}: {w:.3f} s wall, in-loop {r:.1f}x", flush=True)
        refs.append(reference())
    print(f"scenario {args.scenario}: {sim_s:g} s simulated, {args.runs} runs each")
    print(f"reference  plain-Python workload median {statistics.median(refs) * 1e3:.1f} ms "
          f"(min {min(refs) * 1e3:.1f}, max {max(refs) * 1e3:.1f})")
    for name, _ in repos:
        print(summary(name, walls[name], sim_s, rtfs[name]) +
              f"  [{statistics.median(walls[name]) / statistics.median(refs):.1f} references]")
    if args.base:
        ratio = statistics.median(walls["this"]) / statistics.median(walls["base"])
        print(f"this / base wall time (median): {ratio:.3f}")


if __name__ == "__main__":
    main()
