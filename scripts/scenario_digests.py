#!/usr/bin/env python3
"""Per-channel digests of the telemetry of every shipped scenario, to prove a change changes no result.

Runs `pneuctl sim` on each `config/scenarios/*.yaml` (through the command line, so it works
on any version of the code), reads each recording's raw rows without importing pneuctl,
and prints one SHA-256 per channel and one of the event log (every event in order, without
its wall-clock time stamp). Channels that measure the machine (compute and wall times) are
left out: they differ run to run by nature. Besides the shipped scenarios, two randomised
fault-injection runs (every fault kind of the SIL injector three times at random times,
channels and durations, 40 resets; seeds 11 and 12) cover the watchdog's and the cycle's
unusual paths.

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
EVENT_SKIP = {"wall_time"}  # when an event was logged, on the wall clock
KINDS = ["drop", "freeze", "spike", "nan", "stale", "timeout", "driver_error", "transient_error", "stall"]
CHANNELS = ["p11", "p12", "p21", "p22", "x1", "x2"]
SPIKE = {"p11": 9e5, "p12": -3e5, "p21": 4e5, "p22": 8e5, "x1": 0.004, "x2": -0.03}
RANDOM_SEEDS = (11, 12)


def random_faults(repo: Path, d: Path, seed: int) -> Path:
    """Torque control in contact with every fault kind three times and 40 resets, at random."""
    import random

    rng = random.Random(seed)
    duration = 2.4
    faults = []
    for kind in KINDS * 3:
        ev: dict = {"at": round(rng.uniform(0.3, duration - 0.1), 4), "kind": kind}
        ev["duration"] = 0.001 if kind == "stall" else rng.choice([0.0, 0.0, round(rng.uniform(0.001, 0.05), 4)])
        if kind in ("drop", "freeze", "spike", "nan"):
            ev["channel"] = rng.choice(CHANNELS)
        if kind == "spike":
            ev["value"] = SPIKE[ev["channel"]]
        faults.append(ev)
    resets = sorted(round(rng.uniform(0.3, duration - 0.01), 4) for _ in range(40))
    sc = {"name": f"random-faults-{seed}", "config": str(repo / "config" / "sil.yaml"), "duration": duration,
          "seed": 3, "overrides": {"watchdog": {"on_fault": "hold", "clear_cycles": 10},
                                   "supervisor": {"realign_time": 0.05, "hold_time": 0.05},
                                   "sil": {"contact": {"enabled": True}}},
          "trajectory": {"start": 0.0, "segments": [{"move_to": -0.8, "duration": 0.2}]},
          "torque": {"offset": 0.3, "amplitude": 0.1, "frequency": 5.0},
          "faults": faults, "commands": [{"at": t, "command": "reset"} for t in resets]}
    path = d / f"random-faults-{seed}.yaml"
    path.write_text(json.dumps(sc))
    return path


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


def digests(repo: Path, scenario: Path, python: str, codes: tuple[int, ...] = (0,)) -> dict[str, str]:
    """`codes`: the exit statuses that still give digests (3: a fault or a command the scenario did
    not declare, which a randomised run cannot declare beforehand)."""
    with tempfile.TemporaryDirectory() as d:
        cmd = [python, "-m", "pneuctl.cli", "sim", str(scenario), "--out", d]
        r = subprocess.run(cmd, cwd=repo, capture_output=True, text=True)
        if r.returncode not in codes:
            raise SystemExit(f"{scenario.name}: pneuctl sim failed ({r.returncode}): {r.stderr.strip()[-500:]}")
        tel = read_rows(Path(d) / "telemetry")
        events = [json.loads(line) for line in (Path(d) / "events.jsonl").read_text().splitlines() if line.strip()]
    out = {k: hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()[:16]
           for k, v in tel.items() if k not in SKIP}
    text = "\n".join(json.dumps({k: v for k, v in e.items() if k not in EVENT_SKIP}, sort_keys=True) for e in events)
    out["events"] = hashlib.sha256(text.encode()).hexdigest()[:16]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repo", default=str(ROOT), help="checkout whose code runs (default: this one)")
    ap.add_argument("--save", help="write the digests to this JSON file")
    ap.add_argument("--compare", help="compare with digests saved earlier")
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("--without-event-fields", default="", metavar="A,B",
                    help="digest the events without these fields (to compare with digests saved before they "
                         "were added: the rest of each event must still be identical)")
    ap.add_argument("scenarios", nargs="*", help="scenario files (default: config/scenarios/*.yaml of --repo and "
                    "the randomised fault-injection runs)")
    args = ap.parse_args()
    repo = Path(args.repo).resolve()
    EVENT_SKIP.update(f for f in args.without_event_fields.split(",") if f)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        randomised = [random_faults(repo, Path(tmp), seed) for seed in RANDOM_SEEDS]
        files = [Path(s).resolve() for s in args.scenarios] or (
            sorted((repo / "config" / "scenarios").glob("*.yaml")) + randomised)
        for f in files:
            out[f.stem] = digests(repo, f, args.python, (0, 3) if f in randomised else (0,))
            print(f"{f.stem}: {len(out[f.stem]) - 1} channels and the events", flush=True)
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
