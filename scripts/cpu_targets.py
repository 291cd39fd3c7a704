#!/usr/bin/env python3
"""How close two CPU targets come: each scenario compiled for the host CPU and for a generic x86-64.

numba compiles for the host CPU (its instruction set: AVX2, FMA, AVX-512 where present), so
the same scenario and seed give bit-identical telemetry only on machines of one kind.
This runs each scenario twice through the command line, once as it is and once with
`NUMBA_CPU_NAME=generic` (numba then compiles for a baseline x86-64 without those features:
what another machine's arithmetic may look like), and prints, per scenario, every metric of
both runs with its absolute and relative difference, and the channels that differ most
(largest |difference|, relative to the channel's largest value, and the first cycle that
differs). The first generic run compiles the plant, the cycle and the watchdog (~1-3 min;
cached afterwards beside the host's code).

    .venv/bin/python scripts/cpu_targets.py                      # the shipped paper scenarios
    .venv/bin/python scripts/cpu_targets.py config/scenarios/contact-loss.yaml --json out.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pneuctl.experiments.difference import channel_differences, metric_differences  # noqa: E402
from pneuctl.recording.telemetry import load  # noqa: E402

DEFAULT = ["contact-loss", "fault-reset", "torque-step", "torque-sine-5hz"]


def run(scenario: Path, out: Path, generic: bool) -> tuple[dict, dict]:
    env = dict(os.environ)
    env.pop("NUMBA_CPU_NAME", None)
    env.pop("NUMBA_CPU_FEATURES", None)
    if generic:
        env["NUMBA_CPU_NAME"] = "generic"
    r = subprocess.run([sys.executable, "-m", "pneuctl.cli", "sim", str(scenario), "--out", str(out)],
                       cwd=ROOT, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{scenario.name} ({'generic' if generic else 'host'}): pneuctl sim exited "
                         f"{r.returncode}: {r.stderr.strip()[-400:]}")
    return json.loads((out / "metrics.json").read_text()), load(out).cycles()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", help=f"scenario files (default: {', '.join(DEFAULT)})")
    ap.add_argument("--json", help="write every difference to this file")
    args = ap.parse_args()
    files = [Path(s) for s in args.scenarios] or [ROOT / "config" / "scenarios" / f"{n}.yaml" for n in DEFAULT]
    print(f"host CPU: {_cpu()}; generic: NUMBA_CPU_NAME=generic (no CPU features)")
    report = {}
    with tempfile.TemporaryDirectory() as d:
        for f in files:
            m_host, t_host = run(f, Path(d) / f"{f.stem}-host", False)
            m_gen, t_gen = run(f, Path(d) / f"{f.stem}-generic", True)
            metrics = metric_differences(m_host, m_gen)
            chans = channel_differences(t_host, t_gen)
            report[f.stem] = {"metrics": [m.__dict__ for m in metrics], "channels": [c.__dict__ for c in chans]}
            print(f"\n== {f.stem}")
            print(f"   {'metric':28s} {'host':>24s} {'generic':>24s} {'|diff|':>10s} {'rel':>10s}")
            for m in metrics:
                if isinstance(m.a, (int, float)) and not isinstance(m.a, bool):
                    print(f"   {m.name:28s} {m.a!r:>24} {m.b!r:>24} {m.abs:10.3g} {m.rel:10.3g}")
                else:
                    print(f"   {m.name:28s} {str(m.a):>24} {str(m.b):>24} {'equal' if m.abs == 0 else 'DIFFER':>10s}")
            same = [c.name for c in chans if c.first is None]
            differ = sorted((c for c in chans if c.first is not None),
                            key=lambda c: -(c.max_abs / c.scale if c.scale else math.inf))
            print(f"   channels bit-identical: {len(same)} of {len(chans)}")
            for c in differ:
                rel = c.max_abs / c.scale if c.scale else math.inf
                print(f"   {c.name:16s} max |diff| {c.max_abs:10.3g} ({rel:8.2g} of its largest value {c.scale:.3g}), "
                      f"rms {c.rms:9.3g}, first at cycle {c.first}")
            worst = max((m.rel for m in metrics if math.isfinite(m.rel)), default=0.0)
            unequal = [m.name for m in metrics if not math.isfinite(m.rel)]
            print(f"   largest relative metric difference {worst:.3g}" +
                  (f"; unequal: {', '.join(unequal)}" if unequal else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1, default=str))


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


if __name__ == "__main__":
    main()
