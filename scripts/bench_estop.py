#!/usr/bin/env python3
"""How long an operator's estop takes to reach the valves, with the operator socket's table full
of slow observers against none, in one real-time SIL run.

The loop runs in a child process of this script (`pneuctl.runtime.run.run`, as `pneuctl run`
does, with its operator server process), with a hook on the SIL driver's `write` that notes
CLOCK_MONOTONIC (the machine's, shared by the processes) when the valves first get the safe
voltages (5 V, 5 V) after a cycle that wrote others. Each trial: `reset`, wait until the valves
move again, note the time, connect and send `estop` as `pneuctl estop` does (a new
connection), and take the driver's time: the latency is from the command to the safe
voltages on the (simulated) valves. Windows of --trials trials alternate between two
conditions, so that host noise lands in both alike:

    none      no other client
    slow      the table full: operator.max_clients - 1 observers beside the bench's own
              commanding connection (which resets and polls status), each asking for status
              10 times a second (with events, as `pneuctl watch` does) and never reading a
              reply; one the server evicts to let an estop in is replaced before the next
              trial, so every estop meets a full table of slow observers

It prints the median, p99 and max of each condition and their ratio (slow / none). These
VMs are noisy; nothing here is asserted.

    .venv/bin/python scripts/bench_estop.py [--windows 6] [--trials 20]
"""

from __future__ import annotations

import argparse
import os
import select
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pneuctl.operator.client import Client, Unreachable  # noqa: E402
from scripts._operatorbench import connect_when_up, loop_config  # noqa: E402

SAFE = 5.0
STATUS = b'{"id": 1, "command": "status"}\n'


class SafeWrites:
    """The loop's before_cycle hook whose attach wraps the driver's write: the monotonic ns of
    each first safe write after an unsafe one goes into `fd` (8 bytes, once per estop)."""

    def __init__(self, fd: int):
        self.fd = fd

    def __call__(self, k: int, t: float) -> None:
        pass

    def attach(self, session) -> None:
        drv = session.driver
        write = drv.write
        was_safe = [True]
        fd = self.fd

        def timed(cmd, cycle):
            write(cmd, cycle)
            safe = cmd.u1 == SAFE and cmd.u2 == SAFE
            if safe and not was_safe[0]:
                os.write(fd, struct.pack("<q", time.monotonic_ns()))
            was_safe[0] = safe

        drv.write = timed


def child(cfg_file: str, fd: int) -> None:
    from pneuctl.config import load_config
    from pneuctl.runtime.run import run

    run(load_config(cfg_file), config_file=cfg_file, before_cycle=SafeWrites(fd), console=None)


class Observers:
    """`n` connections asking for status 10 times a second (a thread), never reading. One the
    server closed (evicted to let an estop in, or its unread replies piled up) is replaced by
    `refill`, between two trials: replaced at once, the newcomer would itself evict another
    observer from the full table, and so on."""

    def __init__(self, path: Path, n: int):
        self.path, self.n = path, n
        self.socks = [self._connect() for _ in range(n)]
        self.replaced = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _connect(self) -> socket.socket:
        s = socket.socket(socket.AF_UNIX)
        s.connect(str(self.path))
        s.setblocking(False)
        return s

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            with self._lock:
                for s in self.socks:
                    if s.fileno() < 0:
                        continue
                    try:
                        s.send(STATUS)
                    except (BlockingIOError, InterruptedError):
                        pass
                    except OSError:  # closed by the server: refill() replaces it
                        s.close()

    def refill(self) -> None:
        with self._lock:
            for i, s in enumerate(self.socks):
                if s.fileno() >= 0:
                    p = select.poll()
                    p.register(s, select.POLLRDHUP)
                    if p.poll(0):  # the server closed it (its last line unread: an observer never reads)
                        s.close()
                if s.fileno() < 0:
                    self.socks[i] = self._connect()
                    self.replaced += 1

    def start(self) -> None:
        self._t.start()

    def stop(self) -> None:
        self._stop.set()
        self._t.join()
        for s in self.socks:
            s.close()


def wait_moving(c: Client, after: int, timeout: float = 30.0) -> None:
    """After the reset taken at cycle `after`: a status published since shows the fault cleared
    and the valves off their safe voltages."""
    end = time.monotonic() + timeout
    while True:
        st = c.status(events=False)
        if st["cycle"] > after + 50 and st["fault"] is None and (st["u1"], st["u2"]) != (SAFE, SAFE):
            return
        if time.monotonic() > end:
            raise RuntimeError(f"the valves did not move after the reset: {st}")
        time.sleep(0.02)


def trial(path: Path, fd: int) -> tuple[float, float]:
    """One estop: (to the safe voltages, to the reply), in us."""
    t0 = time.monotonic_ns()
    with Client.connect(path) as c:
        r = c.command("estop")
        t_reply = time.monotonic_ns()
    if not r["ok"]:
        raise RuntimeError(f"estop refused: {r['error']}")
    if not select.select([fd], [], [], 10.0)[0]:
        raise RuntimeError("the safe voltages never reached the driver")
    (t1,) = struct.unpack("<q", os.read(fd, 8))
    return (t1 - t0) / 1e3, (t_reply - t0) / 1e3


def main() -> None:
    if len(sys.argv) == 4 and sys.argv[1] == "--child":
        child(sys.argv[2], int(sys.argv[3]))
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--windows", type=int, default=6, help="windows of each condition (default 6)")
    ap.add_argument("--trials", type=int, default=20, help="estops per window (default 20)")
    ap.add_argument("--max-clients", type=int, default=8, help="operator.max_clients (default 8)")
    args = ap.parse_args()

    base = Path(tempfile.mkdtemp(prefix="bench-estop-"))
    # this one process plays every client: its connections share one request budget
    cfg, sock = loop_config(base, "estop", f"max_clients: {args.max_clients}, rate: 1000, burst: 1000")
    r, w = os.pipe()
    log = open(base / "run.log", "w")
    proc = subprocess.Popen([sys.executable, __file__, "--child", str(cfg), str(w)], pass_fds=(w,),
                            stdout=log, stderr=subprocess.STDOUT)
    os.close(w)
    res: dict[str, list[tuple[float, float]]] = {"none": [], "slow": []}
    replaced = 0
    try:
        cmd = connect_when_up(sock, proc, base / "run.log", within=120)
        cmd.command("reset")  # a commander: the server evicts observers before it
        time.sleep(2.0)  # warm-up
        for w_i in range(2 * args.windows):
            kind = "none" if w_i % 2 == 0 else "slow"
            # with the bench's own commanding connection, the table is full
            obs = Observers(sock, args.max_clients - 1) if kind == "slow" else None
            if obs:
                obs.start()
            got = []
            for _ in range(args.trials):
                if obs:
                    obs.refill()
                wait_moving(cmd, cmd.command("reset")["cycle"])
                while select.select([r], [], [], 0)[0]:  # a safe write of no estop's (none expected)
                    os.read(r, 8)
                got.append(trial(sock, r))
            if obs:
                obs.stop()
                replaced += obs.replaced
            res[kind] += got
            a = np.array(got)
            print(f"  window {w_i + 1:2d} {kind:4s}  to the valves median {np.median(a[:, 0]):8.1f} us, "
                  f"max {a[:, 0].max():8.1f} us", flush=True)
        cmd.command("stop")
        cmd.close()
        proc.wait(timeout=60)
    except (Unreachable, OSError, RuntimeError) as e:
        log.flush()
        tail = (base / "run.log").read_text().splitlines()[-15:]
        sys.exit(f"bench_estop: {type(e).__name__}: {e}; the end of the loop's log ({base / 'run.log'}):\n"
                 + "\n".join(tail))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
    print(f"\nestop to the safe voltages on the SIL driver, {len(res['none'])} trials each "
          f"({args.windows} windows of {args.trials}, alternating); slow: {args.max_clients - 1} observers and "
          f"the bench's connection (operator.max_clients {args.max_clients}), {replaced} replaced after an "
          f"eviction")
    print(f"{'':6} {'median':>10} {'p99':>10} {'max':>10}   (us; reply to the client: median)")
    stats = {}
    for kind, got in res.items():
        a = np.array(got)
        stats[kind] = (np.median(a[:, 0]), np.percentile(a[:, 0], 99), a[:, 0].max())
        print(f"{kind:6} {stats[kind][0]:10.1f} {stats[kind][1]:10.1f} {stats[kind][2]:10.1f}   "
              f"({np.median(a[:, 1]):.1f})")
    ratio = [s / n for s, n in zip(stats["slow"], stats["none"])]
    print(f"{'ratio':6} {ratio[0]:10.2f} {ratio[1]:10.2f} {ratio[2]:10.2f}   (slow / none)")
    shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
