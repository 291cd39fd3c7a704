#!/usr/bin/env python3
"""What a flood on the operator socket costs the real-time loop, against idle windows of the same run.

One `pneuctl run` of the SIL config in real time (a subprocess, with its operator socket and
a recording); after a warm-up, --windows idle windows and --windows flood windows of
--seconds each, alternated (idle, flood, idle, flood, ...), so that host noise lands in both
alike. In a flood window one client sends --rate valid commands and --rate malformed
requests per second over one connection (valid: `set torque` alternating between two values
inside the limits, and `set impedance --stiffness` alternating; malformed: bad JSON, unknown
commands, values outside the limits, in turn), and a second connection polls `status` with
events at 10 Hz, as `pneuctl watch` does. Window boundaries are taken from the loop's own
cycle counter (one status request at each boundary).

From the recording's per-cycle `wake_latency_ns` and `overrun` (cycles skipped) columns it
prints, per window, the p99 of the wake-up latency and the missed cycles; then the median
over windows of each window's p99, for idle and for flood; the missed cycles in idle and in
flood windows; and last `p99 with commands / p99 idle: X` (the target: X <= 1.2).
These VMs are noisy: figures vary from run to run; nothing here is asserted.

    .venv/bin/python scripts/bench_operator.py [--windows 10] [--seconds 2] [--rate 100]
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pneuctl.operator.client import Client, Unreachable  # noqa: E402
from pneuctl.recording.telemetry import load  # noqa: E402
from scripts._operatorbench import connect_when_up, loop_config  # noqa: E402

Ts = 4.0e-4
MALFORMED = [b"{not json\n", b'{"id": 1, "command": "frobnicate the valves"}\n',
             b'{"id": 2, "command": "set torque 9"}\n', b"[1, 2, 3]\n", b'{"id": 3}\n',
             b'{"id": 4, "command": "set impedance --stiffness 1e9"}\n']
VALID = ["set torque 0.05", "set torque 0.0", "set impedance --stiffness 0.3", "set impedance --stiffness 0.25"]


def flood(sock_path: Path, seconds: float, rate: float, mix: set[str]) -> dict:
    """`rate` valid and `rate` malformed requests per second, plus status at 10 Hz, for `seconds`
    (`mix`: which of the three)."""
    cmd = socket.socket(socket.AF_UNIX)
    cmd.connect(str(sock_path))
    cmd.settimeout(5.0)
    cf = cmd.makefile("rb")
    watch = Client.connect(sock_path)
    n = {"valid": 0, "malformed": 0, "status": 0, "ok": 0, "refused": 0}
    t0 = time.monotonic()
    tick = 1.0 / (2 * rate)  # one request every tick, valid and malformed in turn
    i = 0
    next_status = t0
    while True:
        now = time.monotonic()
        if now - t0 >= seconds:
            break
        if now >= next_status and "status" in mix:
            watch.request("status")
            n["status"] += 1
            next_status += 0.1
        line = None
        if i % 2 == 0 and "valid" in mix:
            line = (json.dumps({"id": i, "command": VALID[(i // 2) % len(VALID)]}) + "\n").encode()
            n["valid"] += 1
        elif i % 2 == 1 and "malformed" in mix:
            line = MALFORMED[(i // 2) % len(MALFORMED)]
            n["malformed"] += 1
        if line is not None:
            cmd.sendall(line)
            r = json.loads(cf.readline())
            n["ok" if r.get("ok") else "refused"] += 1
        i += 1
        target = t0 + i * tick
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    cmd.close()
    watch.close()
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--windows", type=int, default=10, help="idle windows and flood windows, each (default 10)")
    ap.add_argument("--seconds", type=float, default=2.0, help="length of one window, s (default 2)")
    ap.add_argument("--rate", type=float, default=100.0, help="valid (and malformed) requests per second")
    ap.add_argument("--warmup", type=float, default=3.0, help="s before the first window")
    ap.add_argument("--mix", default="valid,malformed,status",
                    help="what a flood sends: any of valid, malformed, status (default all three)")
    args = ap.parse_args()

    base = Path(tempfile.mkdtemp(prefix="bench-operator-"))
    cfg, sock = loop_config(base, "bench", f"rate: {4 * args.rate:g}, burst: {int(4 * args.rate)}")
    pneuctl = str(Path(sys.executable).with_name("pneuctl"))
    log = open(base / "run.log", "w")
    # no --duration: the bench stops it with a `stop` when the windows are done
    proc = subprocess.Popen([pneuctl, "run", "--config", str(cfg), "--record", str(base / "rec")],
                            stdout=log, stderr=subprocess.STDOUT)
    try:
        probe = connect_when_up(sock, proc, base / "run.log", within=60)
        time.sleep(args.warmup)
        windows = []  # (kind, k0, k1, counts)
        for w in range(2 * args.windows):
            kind = "idle" if w % 2 == 0 else "flood"
            k0 = probe.request("status", events=False)["status"]["cycle"]
            if kind == "idle":
                time.sleep(args.seconds)
                counts = {}
            else:
                counts = flood(sock, args.seconds, args.rate, set(args.mix.split(",")))
            k1 = probe.request("status", events=False)["status"]["cycle"]
            windows.append((kind, k0, k1, counts))
            print(f"  window {w + 1:2d} {kind:5s} cycles {k0}..{k1}" +
                  (f"  sent {counts['valid']} valid, {counts['malformed']} malformed, {counts['status']} status"
                   if counts else ""), flush=True)
        probe.request("stop")
        probe.close()
        proc.wait(timeout=60)
    except (Unreachable, OSError) as e:
        log.flush()
        tail = (base / "run.log").read_text().splitlines()[-15:]
        sys.exit(f"bench_operator: the loop went away ({type(e).__name__}: {e}); the end of its log "
                 f"({base / 'run.log'}):\n" + "\n".join(tail))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()

    tel = load(base / "rec")
    k = np.round(tel["t"] / Ts).astype(np.int64)
    lat, missed = tel["wake_latency_ns"], tel["overrun"]
    rows = {"idle": [], "flood": []}
    print(f"\n{'window':>8} {'kind':>6} {'cycles':>7} {'p99 wake latency':>18} {'missed':>7}")
    for i, (kind, k0, k1, _) in enumerate(windows):
        sel = (k >= k0) & (k < k1)
        p99 = float(np.percentile(lat[sel], 99)) / 1e3
        m = int(missed[sel].sum())
        rows[kind].append((p99, m))
        print(f"{i + 1:>8} {kind:>6} {int(sel.sum()):>7} {p99:>15.1f} us {m:>7}")
    idle = float(np.median([p for p, _ in rows["idle"]]))
    fl = float(np.median([p for p, _ in rows["flood"]]))
    mi, mf = sum(m for _, m in rows["idle"]), sum(m for _, m in rows["flood"])
    sent = [c for _, _, _, c in windows if c]
    print(f"\nflood: {args.rate:g} valid + {args.rate:g} malformed requests/s and status at 10 Hz; "
          f"{sum(c['ok'] for c in sent)} accepted, {sum(c['refused'] for c in sent)} refused")
    print(f"wake-up latency p99, median over {args.windows} windows of {args.seconds:g} s: idle {idle:.1f} us, "
          f"flood {fl:.1f} us")
    print(f"missed cycles: idle windows {mi}, flood windows {mf}")
    print(f"p99 with commands / p99 idle: {fl / idle:.2f}")
    shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
