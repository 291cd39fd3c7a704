"""Starting and stopping the operator server's process, and the process itself.

`pneuctl run` starts it (`start`) after the socket is claimed and before it takes its
real-time settings, so the server never inherits SCHED_FIFO or locked memory, and hands it
the listening socket, the shared memory and the two pipes of the link
(pneuctl.operator.server.link). The loop's side keeps `Running`: the link's hook for the loop
and the process. The process (`main`) serves until the loop's ends of the pipes close (the
loop stopped, or its process died), after answering what still waits.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path

from pneuctl.control.limits import JointLimits
from pneuctl.operator.endpoint import Claim
from pneuctl.operator.server.link import LoopSide, ServerSide, shared_size
from pneuctl.operator.server.server import OperatorServer
from pneuctl.recording.threads import thread_scheduling

START_TIMEOUT = 5.0  # s the loop side waits at exit for the server to answer what waits


@dataclass
class Running:
    """The loop side's handle on the server process: the hook (LoopSide) and the process."""

    link: LoopSide
    proc: subprocess.Popen
    claim: Claim

    def stop(self, timeout: float = START_TIMEOUT) -> None:
        """After the loop ended: the last status and replies, EOF to the server (it answers what
        still waits and writes its last audit lines), wait for it, then remove the socket."""
        try:
            self.link.close()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        finally:
            self.claim.release()


def start(claim: Claim, cfg, *, record: Path | None, ring: int, cpus: list[int] | None = None,
          chain=None) -> Running:
    """Start the server process for `claim`'s socket (before the real-time settings: the child
    must not inherit SCHED_FIFO or locked memory); returns the loop's hook and the process."""
    fd_shm = os.memfd_create("pneuctl-operator")
    try:
        os.ftruncate(fd_shm, shared_size(ring))
        cmd_r, cmd_w = os.pipe()
        reply_r, reply_w = os.pipe()
        os.set_blocking(cmd_r, False)
        os.set_blocking(reply_w, False)
        spec = {"listen": claim.sock.fileno(), "shm": fd_shm, "ring": ring, "cmd_w": cmd_w, "reply_r": reply_r,
                "operator": cfg.operator.model_dump(mode="json"), "limits": vars(JointLimits.from_config(cfg)),
                "period": cfg.loop.period, "record": str(record) if record else None,
                "events": str(record / "events.jsonl") if record else None, "loop_pid": os.getpid(), "cpus": cpus,
                "started": time.monotonic()}
        proc = subprocess.Popen([sys.executable, "-m", "pneuctl.operator.server.process", json.dumps(spec)],
                                pass_fds=(claim.sock.fileno(), fd_shm, cmd_w, reply_r), stdin=subprocess.DEVNULL)
        os.close(cmd_w)
        os.close(reply_r)
        link = LoopSide(fd_shm, ring, cmd_r, reply_w, chain)
    finally:
        os.close(fd_shm)  # mapped by both sides now
    return Running(link, proc, claim)


def main(argv: list[str]) -> int:
    """The server process: `python -m pneuctl.operator.server.process SPEC` (SPEC: JSON from `start`)."""
    from pneuctl.config import OperatorConfig

    spec = json.loads(argv[1])
    thread_scheduling(0, spec.get("cpus"))  # normal scheduling whatever it inherited
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the loop's: it stops us through the link
    listen = socket.socket(fileno=spec["listen"])
    link = ServerSide(spec["shm"], spec["ring"], spec["cmd_w"], spec["reply_r"])
    server = OperatorServer(listen, link, OperatorConfig.model_validate(spec["operator"]),
                            JointLimits(**spec["limits"]), period=spec["period"], record=spec["record"],
                            events=spec["events"], loop_pid=spec["loop_pid"], started=spec["started"])
    signal.signal(signal.SIGTERM, server.stop)
    if os.environ.get("PNEUCTL_OPERATOR_MEMORY") == "1":  # scripts/soak_operator.py asks what grew
        signal.signal(signal.SIGUSR1, _memory_top)
    server.serve()
    return 0


def _memory_top(*_: object, last: list = []) -> None:  # noqa: B006 - the previous snapshot, kept between calls
    """SIGUSR1 with PNEUCTL_OPERATOR_MEMORY=1 (scripts/soak_operator.py): the first starts tracing
    allocations (from then on: the imports' are not traced), each next one prints what was
    allocated since the one before and is still held, by line, the ten largest, as one line on
    stderr, with the traced total."""
    if not tracemalloc.is_tracing():
        tracemalloc.start()
        print("pneuctl operator memory: tracing", file=sys.stderr, flush=True)
        return
    snap = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
    diff = snap.compare_to(last[0], "lineno")[:10] if last else snap.statistics("lineno")[:10]
    last[:] = [snap]
    traced, _ = tracemalloc.get_traced_memory()
    print(f"pneuctl operator memory: traced {traced} B"
          + "".join(f" | {s.traceback[0].filename.rsplit('/', 2)[-1]}:{s.traceback[0].lineno} "
                    f"{getattr(s, 'size_diff', s.size):+d} B in {getattr(s, 'count_diff', s.count):+d}" for s in diff),
          file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
