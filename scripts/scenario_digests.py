#!/usr/bin/env python3
"""Per-channel digests of the telemetry of every shipped scenario, to prove a change changes no result.

Runs `pneuctl sim` on each `config/scenarios/*.yaml` (through the command line, so it works
on any version of the code), reads each recording's raw rows without importing pneuctl,
and prints one SHA-256 per channel. Channels that measure the machine (compute and wall
times) are left out: they differ run to run by nature.

    .venv/bin/python scripts/scenario_digests.py --save digests.json        # before a change
    .venv/bin/python scripts/scenario_digests.py --compare digests.json     # after it

`--compare` prints, per scenario, the channels that differ, the channels only one side has,
and `identical` when every common channel is bit-identical; exit status 1 if any differ.
`--repo DIR` runs the code of another checkout (e.g. a `git worktree` of the commit before).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SKIP = {"compute_ns", "wake_latency_ns"}  # machine timing, not results


def read_rows(path: Path) -> dict[str, np.ndarray]:
    """The rows of control cycles (a recording's last row may be the exit path's, state STOPPED)."""
    with open(path, "rb") as f:
        head = f.read(16)
        n = int.from_bytes(head[8:16], "little")
        meta = json.loads(f.read(n))
    dtype = np.dtype([(c["name"], c["dtype"]) for c in meta["channels"]])
    size = path.stat().st_size - 16 - n
    rows = np.fromfile(path, dtype=dtype, count=size // dtype.itemsize, offset=16 + n)
    stopped = [int(k) for k, v in meta.get("state_names", {}).items() if v == "STOPPED"]
    if stopped:
        rows = rows[rows["state"] != stopped[0]]
    return {name: rows[name] for name in dtype.names}


def digests(repo: Path, scenario: Path, python: str) -> dict[str, str]:
    with tempfile.TemporaryDirectory() as d:
        cmd = [python, "-m", "pneuctl.cli", "sim", str(scenario), "--out", d]
        r = subprocess.run(cmd, cwd=repo, capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"{scenario.name}: pneuctl sim failed ({r.returncode}): {r.stderr.strip()[-500:]}")
        tel = read_rows(Path(d) / "telemetry")
    return {k: hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()[:16]
            for k, v in tel.items() if k not in SKIP}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repo", default=str(ROOT), help="checkout whose code runs (default: this one)")
    ap.add_argument("--save", help="write the digests to this JSON file")
    ap.add_argument("--compare", help="compare with digests saved earlier")
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("scenarios", nargs="*", help="scenario files (default: config/scenarios/*.yaml of --repo)")
    args = ap.parse_args()
    repo = Path(args.repo).resolve()
    files = [Path(s).resolve() for s in args.scenarios] or sorted((repo / "config" / "scenarios").glob("*.yaml"))
    out = {}
    for f in files:
        out[f.stem] = digests(repo, f, args.python)
        print(f"{f.stem}: {len(out[f.stem])} channels", flush=True)
    if args.save:
        Path(args.save).write_text(json.dumps(out, indent=1, sort_keys=True))
        print(f"saved {args.save}")
    if args.compare:
        ref = json.loads(Path(args.compare).read_text())
        bad = False
        for name, d in out.items():
            r = ref.get(name)
            if r is None:
                print(f"{name}: not in {args.compare}")
                continue
            diff = sorted(k for k in d.keys() & r.keys() if d[k] != r[k])
            only_new = sorted(d.keys() - r.keys())
            only_old = sorted(r.keys() - d.keys())
            bad |= bool(diff)
            print(f"{name}: " + ("identical" if not diff else f"DIFFERENT in {', '.join(diff)}")
                  + (f"; new channels: {', '.join(only_new)}" if only_new else "")
                  + (f"; channels gone: {', '.join(only_old)}" if only_old else ""))
        sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
