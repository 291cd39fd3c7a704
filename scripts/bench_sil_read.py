#!/usr/bin/env python3
"""Per-call cost of the `sil` driver's read path in lockstep: `read` (advance one period +
sensors + fault injection) and `truth`, each call timed on its own.

The input is what a closed loop feeds the driver: voltages near the centre changing every
period, the link on a contact. `--faults` gives the plant two fault events that never fire
in the timed window (what fault-reset's run pays in its clean cycles).

Reference, measured in the same run between the runs: a fixed plain-Python workload, so a
result from a busier machine can be read against its own reference. `--base DIR` also times
another checkout (e.g. `git worktree add ../base-sil 574f8dc`) with this interpreter, run by
run alternating (one child process per run and checkout), and prints the ratios.

    .venv/bin/python scripts/bench_sil_read.py [--runs 5] [--cycles 20000] [--faults] [--base ../base-sil]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _benchstats import reference  # scripts/ is sys.path[0] when a script runs

ROOT = Path(__file__).resolve().parents[1]


def child(cycles: int, faults: bool) -> None:
    """Runs in the checkout on PYTHONPATH; prints the per-call times (ns) as JSON."""
    from hal.contract import CycleInfo, ValveCommand
    from hal.model.params import ModelParams
    from hal.sil.driver import SilDriver
    from hal.sil.plant import Plant
    from pneuctl.config import load_config

    cfg = load_config(ROOT / "config" / "sil.yaml")
    sil = cfg.sil
    if faults:
        from hal.sil.faults import FaultEvent
        sil = sil.model_copy(update={"faults": [FaultEvent.model_validate(e) for e in (
            {"at": 1e6, "kind": "spike", "channel": "p12", "value": 1.0, "duration": 0},
            {"at": 1e6, "kind": "drop", "channel": "x1", "duration": 0.5})]})
    d = SilDriver(Plant(ModelParams.from_config(cfg.plant), sil), cfg.loop.period)
    d.plant.set_contact(math.radians(-0.57))
    d.configure()
    d.activate()
    period = cfg.loop.period
    info = CycleInfo(period_ns=int(round(period * 1e9)), lockstep=True)
    cmd = ValveCommand()
    perf = time.perf_counter_ns
    rd, tr = [], []
    for k in range(cycles + 200):  # the first 200 untimed: caches, first calls
        info.index = k
        info.start_ns = info.deadline_ns = k * info.period_ns
        t0 = perf()
        d.read(info)
        t1 = perf()
        d.truth()
        t2 = perf()
        s = k * period
        cmd.u1 = 5.0 - 0.15 + 0.1 * math.sin(2 * math.pi * 2.0 * s)
        cmd.u2 = 5.0 + 0.15 - 0.1 * math.sin(2 * math.pi * 2.0 * s)
        d.write(cmd, info)
        if k >= 200:
            rd.append(t1 - t0)
            tr.append(t2 - t1)
    json.dump({"read": rd, "truth": tr}, sys.stdout)


def pct(v: list[float], p: float) -> float:
    s = sorted(v)
    return s[min(len(s) - 1, int(math.ceil(p / 100.0 * len(s))) - 1)]


def one_run(repo: Path, cycles: int, faults: bool) -> dict[str, list[float]]:
    env = dict(os.environ, PYTHONPATH=str(repo))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--cycles", str(cycles)] + \
        (["--faults"] if faults else [])
    p = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    return {k: [x / 1e3 for x in v] for k, v in json.loads(p.stdout).items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--faults", action="store_true", help="two fault events that never fire")
    ap.add_argument("--base", default=None, help="another checkout to time, alternating")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(a.cycles, a.faults)
        return
    repos = {"this": ROOT} | ({"base": Path(a.base).resolve()} if a.base else {})
    got: dict[str, dict[str, list[float]]] = {n: {"read": [], "truth": []} for n in repos}
    paired: dict[str, list[float]] = {"read": [], "truth": []}  # this/base of each run's medians
    refs = []
    for run in range(a.runs):
        meds = {}
        for name, repo in (repos.items() if run % 2 == 0 else reversed(repos.items())):
            r = one_run(repo, a.cycles, a.faults)
            for k in r:
                got[name][k] += r[k]
            meds[name] = {k: statistics.median(v) for k, v in r.items()}
        if a.base:
            for k in paired:
                paired[k].append(meds["this"][k] / meds["base"][k])
        refs.append(reference())
        print(f"run {run + 1}/{a.runs} done", file=sys.stderr)
    print(f"per call, microseconds ({a.runs} runs x {a.cycles} cycles{', faults configured' if a.faults else ''}):")
    for name in repos:
        for k, v in got[name].items():
            print(f"  {name:<5} {k:<6} median {statistics.median(v):6.2f}  p99 {pct(v, 99):6.2f}  max {max(v):8.1f}")
    if a.base:  # the machine's load changes between runs: the paired ratio is the figure to compare
        for k, v in paired.items():
            print(f"  ratio this/base {k}, median of the runs' paired ratios: {statistics.median(v):.2f} "
                  f"(min {min(v):.2f}, max {max(v):.2f})")
    print(f"reference workload: median {statistics.median(refs) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
