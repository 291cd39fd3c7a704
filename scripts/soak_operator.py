#!/usr/bin/env python3
"""Hours of operator traffic compressed into minutes: does the operator server's process grow?

One `pneuctl run` of the SIL config in real time (a subprocess, its operator server a process of
its own) with PNEUCTL_OPERATOR_MEMORY=1: the server traces its allocations from the first
SIGUSR1 on (after the warm-up) and prints, at each next one, what it allocated since the one
before and still holds. --clients connections
ask for status (with events) as fast as they get answers, and one more connects, asks once and
closes, over and over, until --requests status requests have been served and at least
--seconds have passed (the status p99 reads a window that slides through the loop's latency
ring with the loop's time, not with the requests: a run of only a few seconds would not show
what grows with it). At --checkpoints points it prints, against the requests served, the
server's resident memory from /proc/PID/status (VmRSS; RssAnon, the process's own, and
RssShmem, the shared memory it has touched) and, from the server itself, the largest
changes by allocation site since the checkpoint before; last, the growth per 1000 requests between the second checkpoint
and the last (the first one still holds the warm-up). Nothing here is asserted.

    .venv/bin/python scripts/soak_operator.py [--requests 100000] [--seconds 180] [--clients 4]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pneuctl.operator.client import Client, Unreachable  # noqa: E402
from scripts._operatorbench import connect_when_up, loop_config  # noqa: E402


def memory(pid: int) -> dict[str, int]:
    """VmRSS, RssAnon and RssShmem of `pid`, kB."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, v = line.partition(":")
        if key in ("VmRSS", "RssAnon", "RssShmem"):
            out[key] = int(v.split()[0])
    return out


def server_pid(run_pid: int, timeout: float = 60.0) -> int:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        kids = Path(f"/proc/{run_pid}/task/{run_pid}/children").read_text().split()
        for k in kids:
            if "pneuctl.operator.server.process" in Path(f"/proc/{k}/cmdline").read_text():
                return int(k)
        time.sleep(0.1)
    raise RuntimeError("no operator server process")


class Traffic:
    def __init__(self, path: Path, clients: int):
        self.path = path
        self.served = 0
        self.cycles = 0
        self.errors: list[str] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._status, daemon=True) for _ in range(clients)]
        self._threads.append(threading.Thread(target=self._connects, daemon=True))

    def _count(self, n: int = 1, cycles: int = 0) -> None:
        with self._lock:
            self.served += n
            self.cycles += cycles

    def _status(self) -> None:
        try:
            with Client.connect(self.path, timeout=60) as c:
                while not self._stop.is_set():
                    c.status()
                    self._count()
        except Exception as e:  # noqa: BLE001 - reported at the end
            self.errors.append(f"{type(e).__name__}: {e}")

    def _connects(self) -> None:
        try:
            while not self._stop.is_set():
                with Client.connect(self.path, timeout=60) as c:
                    c.status(events=False)
                self._count(cycles=1)
        except Exception as e:  # noqa: BLE001
            self.errors.append(f"{type(e).__name__}: {e}")

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(30)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--requests", type=int, default=100_000, help="status requests to serve at least")
    ap.add_argument("--seconds", type=float, default=180.0, help="and run at least this long, s")
    ap.add_argument("--clients", type=int, default=4, help="connections asking for status")
    ap.add_argument("--checkpoints", type=int, default=10)
    args = ap.parse_args()

    base = Path(tempfile.mkdtemp(prefix="soak-operator-"))
    cfg, sock = loop_config(base, "soak", "rate: 10000, burst: 10000, max_clients: 16",
                            extra="loop: {realtime: {spin_time: 0}}\n")
    log_path = base / "run.log"
    log = open(log_path, "w")
    env = dict(os.environ, PNEUCTL_OPERATOR_MEMORY="1")
    proc = subprocess.Popen([str(Path(sys.executable).with_name("pneuctl")), "run", "--config", str(cfg)],
                            stdout=log, stderr=subprocess.STDOUT, env=env)
    rows = []
    traffic = None
    try:
        probe = connect_when_up(sock, proc, log_path, within=300, timeout=60,  # a busy host starts a server slowly
                                status=True)
        spid = server_pid(proc.pid)
        traffic = Traffic(sock, args.clients)
        t0 = time.monotonic()
        traffic.start()
        while traffic.served < 1000 and not traffic.errors:  # the warm-up
            time.sleep(0.1)
        os.kill(spid, signal.SIGUSR1)  # tracing starts
        print(f"{'requests':>9} {'connects':>9} {'s':>6} {'VmRSS':>8} {'RssAnon':>8} {'RssShmem':>8}  kB; "
              f"the server's traced memory; the largest changes since the checkpoint before")
        for i in range(1, args.checkpoints + 1):
            want_n, want_t = args.requests * i / args.checkpoints, args.seconds * i / args.checkpoints
            while (traffic.served < want_n or time.monotonic() - t0 < want_t) and not traffic.errors:
                time.sleep(0.2)
            if traffic.errors:
                raise RuntimeError(traffic.errors[0])
            size = log_path.stat().st_size
            os.kill(spid, signal.SIGUSR1)
            top = ""
            wait = time.monotonic() + 10
            while not top and time.monotonic() < wait:
                time.sleep(0.1)
                with open(log_path) as f:
                    f.seek(size)
                    m = re.search(r"pneuctl operator memory: (.*)", f.read())
                    top = m.group(1) if m else ""
            mem = memory(spid)
            rows.append((traffic.served, traffic.cycles, time.monotonic() - t0, mem))
            print(f"{traffic.served:9d} {traffic.cycles:9d} {rows[-1][2]:6.0f} {mem['VmRSS']:8d} "
                  f"{mem['RssAnon']:8d} {mem['RssShmem']:8d}  {' | '.join(top.split(' | ')[:4])}", flush=True)
        traffic.stop()
        probe.command("stop")
        probe.close()
        proc.wait(timeout=60)
    except (Unreachable, OSError, RuntimeError) as e:
        log.flush()
        sys.exit(f"soak_operator: {type(e).__name__}: {e}; see {log_path}")
    finally:
        if traffic is not None:
            traffic.stop()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
    (n1, _, t1, m1), (n2, _, t2, m2) = rows[1], rows[-1]
    per = 1000 / max(1, n2 - n1)
    print(f"\nfrom {n1} to {n2} requests ({t2 - t1:.0f} s): " + ", ".join(
        f"{k} {m2[k] - m1[k]:+d} kB ({(m2[k] - m1[k]) * per:+.2f} kB per 1000 requests)"
        for k in ("VmRSS", "RssAnon", "RssShmem")))
    shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
