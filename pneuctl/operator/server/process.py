"""Starting and stopping the operator server's process, and the process itself.

`pneuctl run` starts it (`start`) once the driver is open and the recording exists, and before
it takes its real-time settings, so the server never inherits SCHED_FIFO or locked memory. It
hands the child everything the child uses, already open: the listening socket, the shared
memory, the two pipes of the link (pneuctl.operator.server.link) and the run's events.jsonl
(an open file, not a path: the child never opens anything in the recording directory, so a
run that fails and removes its directory cannot leave the child without its file). The child
runs in a process group of its own: a Ctrl-C on the terminal is the loop's, which stops the
child through the link. It reports on one more pipe that it serves, or the one line why it
cannot (`Running.wait_ready`); it never prints a traceback for a failed start. The loop's side
keeps `Running`: the link's hook for the loop and the process. The process (`main`) serves
until the loop's ends of the pipes close (the loop stopped, or its process died), after
answering what still waits.
"""

from __future__ import annotations

import json
import os
import select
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
# s the run waits for the child to say it serves: its imports, on a busy 2-vCPU host several
# seconds; a child that dies says so at once (EOF), so this bounds only a hung one
READY_TIMEOUT = 60.0
READY = b"ready\n"


class ServerStartError(Exception):
    """The operator server's process could not start (one line: why)."""


@dataclass
class Running:
    """The loop side's handle on the server process: the hook (LoopSide) and the process."""

    link: LoopSide
    proc: subprocess.Popen
    claim: Claim
    ready_r: int | None = None  # the child's report: READY, or one line why it cannot serve

    def wait_ready(self, timeout: float = READY_TIMEOUT) -> None:
        """Until the child serves; ServerStartError (one line) when it exits or says it cannot."""
        fd, self.ready_r = self.ready_r, None
        if fd is None:
            return
        data = b""
        try:
            end = time.monotonic() + timeout
            while not data.endswith(b"\n"):
                left = end - time.monotonic()
                r, _, _ = select.select([fd], [], [], max(left, 0.0))
                if not r:
                    raise ServerStartError(f"operator server: its process (pid {self.proc.pid}) did not start "
                                           f"serving within {timeout:g} s")
                chunk = os.read(fd, 4096)
                if not chunk:
                    break
                data += chunk
        finally:
            os.close(fd)
        if data == READY:
            return
        why = data.decode(errors="replace").strip()[:300]
        if not why:
            try:
                rc = self.proc.wait(START_TIMEOUT)
                why = f"its process (pid {self.proc.pid}) exited with status {rc} before it served"
            except subprocess.TimeoutExpired:
                why = f"its process (pid {self.proc.pid}) closed its report before it served"
        raise ServerStartError(f"operator server: {why}")

    def stop(self, timeout: float = START_TIMEOUT) -> None:
        """After the loop ended (or its start failed): the last status and replies, EOF to the
        server (it answers what still waits and writes its last audit lines), and wait for it.
        The socket stays claimed: the caller releases the claim once everything else is closed,
        so that no second loop can take the socket while this one still holds the driver."""
        if self.ready_r is not None:
            os.close(self.ready_r)
            self.ready_r = None
        self.link.close()
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def start(claim: Claim, cfg, *, record: Path | None, ring: int, cpus: list[int] | None = None,
          chain=None) -> Running:
    """Start the server process for `claim`'s socket (before the real-time settings: the child
    must not inherit SCHED_FIFO or locked memory); returns the loop's hook and the process.
    `record`: the run's recording directory, which exists already. ServerStartError (one line)
    when the process cannot be started; nothing is left open then."""
    opened: list[int] = []  # every descriptor this made; the child's copies are its own

    def keep(fd: int) -> int:
        opened.append(fd)
        return fd

    mine: set[int] = set()  # the loop's ends, kept when the start succeeds
    try:
        try:
            fd_shm = keep(os.memfd_create("pneuctl-operator"))
            os.ftruncate(fd_shm, shared_size(ring))
            cmd_r, cmd_w = map(keep, os.pipe())
            reply_r, reply_w = map(keep, os.pipe())
            ready_r, ready_w = map(keep, os.pipe())
            events = keep(os.open(record / "events.jsonl", os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC,
                                  0o644)) if record else None
        except OSError as e:
            raise ServerStartError(f"operator server: cannot set up its link ({e.strerror or e})") from None
        os.set_blocking(cmd_r, False)
        os.set_blocking(reply_w, False)
        spec = {"listen": claim.sock.fileno(), "shm": fd_shm, "ring": ring, "cmd_w": cmd_w, "reply_r": reply_r,
                "ready_w": ready_w, "operator": cfg.operator.model_dump(mode="json"),
                "limits": vars(JointLimits.from_config(cfg)), "period": cfg.loop.period,
                "record": str(record) if record else None, "events": events, "loop_pid": os.getpid(),
                "cpus": cpus, "started": time.monotonic()}
        passed = (claim.sock.fileno(), fd_shm, cmd_w, reply_r, ready_w) + ((events,) if events is not None else ())
        try:
            proc = subprocess.Popen([sys.executable, "-m", "pneuctl.operator.server.process", json.dumps(spec)],
                                    pass_fds=passed, stdin=subprocess.DEVNULL, process_group=0)
        except OSError as e:  # no interpreter there, no memory or processes left
            raise ServerStartError(f"operator server: cannot start its process ({sys.executable[-80:]}: "
                                   f"{e.strerror or e})") from None
        try:
            link = LoopSide(fd_shm, ring, cmd_r, reply_w, chain)
        except (OSError, ValueError) as e:  # the shared memory cannot be mapped
            proc.kill()
            proc.wait()
            raise ServerStartError(f"operator server: cannot map its shared memory ({e})") from None
        mine = {cmd_r, reply_w, ready_r}

        def gone() -> str:
            # nobody accepts on the socket any more: refuse new clients at once instead of leaving
            # them in the backlog (the lock stays held: no second loop starts on it meanwhile)
            try:
                claim.sock.close()
            except OSError:
                pass
            rc = proc.poll()
            if rc is None:
                return f"pid {proc.pid}, closed its link"
            return f"pid {proc.pid}, " + (f"exit status {rc}" if rc >= 0 else f"killed by signal {-rc}")

        link.on_gone = gone
    finally:
        for fd in opened:
            if fd not in mine:  # the child's ends, the shared memory (mapped now) and the events file
                os.close(fd)
    return Running(link, proc, claim, ready_r)


def main(argv: list[str]) -> int:
    """The server process: `python -m pneuctl.operator.server.process SPEC` (SPEC: JSON from `start`)."""
    from pneuctl.config import OperatorConfig

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the loop's: it stops us through the link
    spec = json.loads(argv[1])
    ready = spec["ready_w"]
    try:
        thread_scheduling(0, spec.get("cpus"))  # normal scheduling whatever it inherited
        listen = socket.socket(fileno=spec["listen"])
        link = ServerSide(spec["shm"], spec["ring"], spec["cmd_w"], spec["reply_r"])
        server = OperatorServer(listen, link, OperatorConfig.model_validate(spec["operator"]),
                                JointLimits(**spec["limits"]), period=spec["period"], record=spec["record"],
                                events=spec["events"], loop_pid=spec["loop_pid"], started=spec["started"])
        signal.signal(signal.SIGTERM, server.stop)
        if os.environ.get("PNEUCTL_OPERATOR_MEMORY") == "1":  # scripts/soak_operator.py asks what grew
            signal.signal(signal.SIGUSR1, _memory_top)
    except Exception as e:  # the run reports it, in one line, and does not start
        _report(ready, f"cannot serve: {type(e).__name__}: {e}".replace("\n", " ")[:300].encode() + b"\n")
        return 1
    _report(ready, READY)
    server.serve()
    return 0


def _report(fd: int, line: bytes) -> None:
    try:
        os.write(fd, line)
        os.close(fd)
    except OSError:
        pass  # the loop has gone already: nobody waits for the report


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
