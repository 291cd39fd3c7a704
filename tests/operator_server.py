"""The operator server in this process against a loop's end that is not a loop, for the tests
of the server's own behaviour (tests/test_operator_server.py) and scripts/soak_operator.py.

    with ServedLoop(tmp_path, max_clients=8) as s:   # the server's thread and the fake loop's
        c = Client.connect(s.path)
        c.request("estop")                        # the fake loop answers every command it takes
        s.taken                                   # [(command text, the parsed command), ...]
        s.server                                  # the OperatorServer (its tables, read-only)

`events`: the audit trail's file (a run's events.jsonl); the operator section's fields as
keyword arguments.

The fake loop publishes one status block (running) and answers each command from the link's
pipe, as the loop's hook does (pneuctl/operator/server/link.py); no real-time loop, no
compilation, so a test of the socket's bounds costs milliseconds.
"""

from __future__ import annotations

import json
import mmap
import os
import pickle
import select
import socket
import struct
import threading
import time
from pathlib import Path

from pneuctl.config import OperatorConfig
from pneuctl.control.limits import JointLimits
from pneuctl.operator.server.link import (
    EMERGENCY_TEXT,
    FAULT_AT,
    FIELDS,
    FRAME,
    STATUS,
    ServerSide,
    shared_size,
)
from pneuctl.operator.server.server import OperatorServer

RING = 100


def limits() -> JointLimits:
    from pneuctl.config import load_config

    return JointLimits.from_config(load_config(Path(__file__).resolve().parent.parent / "config" / "sil.yaml"))


class ServedLoop:
    """An OperatorServer on `dir/s.sock` in a thread, and a fake loop answering its commands."""

    def __init__(self, dir: Path, events: Path | None = None, **operator):
        self.path = Path(dir) / "s.sock"
        fd = os.memfd_create("test-operator-server")
        os.ftruncate(fd, shared_size(RING))
        self.mm = mmap.mmap(fd, shared_size(RING))
        self.cmd_r, cmd_w = os.pipe()
        reply_r, self.reply_w = os.pipe()
        self.link = ServerSide(fd, RING, cmd_w, reply_r)
        os.close(fd)
        self.publish(k=100)
        self.listen = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.listen.bind(str(self.path))
        self.listen.listen(64)
        self.op = OperatorConfig(**operator)
        self.server = OperatorServer(self.listen, self.link, self.op, limits(), period=4e-4, console=False,
                                     events=str(events) if events else None)
        self.taken: list[tuple[str, object]] = []
        self.cycle = 100
        self._lock = threading.Lock()
        self._held: list[bytes] | None = None
        self._stalled = False  # a loop that does not read its command pipe (it answers its emergency slots)
        self._emergency_seen = [0] * len(EMERGENCY_TEXT)
        self._stop_r, self._stop_w = os.pipe()
        self._loop = threading.Thread(target=self._answer, name="fake-loop", daemon=True)
        self._serve = threading.Thread(target=self.server.serve, name="operator-server", daemon=True)

    def publish(self, k: int, running: bool = True) -> None:
        vals = dict.fromkeys(FIELDS, 0.0) | {"k": k, "t": k * 4e-4, "state": 1, "stiffness": 0.25,
                                             "tank_lower": 1e-3, "tank_upper": 4e-3, "tank_energy": 2e-3,
                                             "running": float(running)}
        STATUS.pack_into(self.mm, 0, 2 * k, *(float(vals[f]) for f in FIELDS))
        struct.pack_into("<i", self.mm, FAULT_AT, -1)  # no fault

    def _answer(self) -> None:
        buf = bytearray()
        while True:
            r, _, _ = select.select([self._stop_r] if self._stalled else [self.cmd_r, self._stop_r], [], [], 0.005)
            if self._stop_r in r:
                return
            if self._stalled:
                continue
            self._answer_emergency()
            if self.cmd_r not in r:
                continue
            data = os.read(self.cmd_r, 1 << 16)
            if not data:
                return
            buf += data
            while len(buf) >= 4:
                (n,) = FRAME.unpack_from(buf)
                if len(buf) < 4 + n:
                    break
                token, cmd, text, _source, _audit = pickle.loads(bytes(buf[4:4 + n]))
                del buf[:4 + n]
                self.cycle += 1
                self.taken.append((text, cmd))
                reply = (json.dumps({"token": token, "ok": True, "cycle": self.cycle, "message": f"{text}: taken"})
                         + "\n").encode()
                with self._lock:
                    if self._held is None:
                        os.write(self.reply_w, reply)
                    else:
                        self._held.append(reply)

    def _answer_emergency(self) -> None:
        """As the loop's hook does: a count that moved in an emergency slot is one command taken."""
        for kind, seen in enumerate(self._emergency_seen):
            n = int(self.link.emergency[kind])
            if n != seen:
                self._emergency_seen[kind] = n
                self.cycle += 1
                text = EMERGENCY_TEXT[kind]
                self.taken.append((text, None))
                os.write(self.reply_w, (json.dumps({"token": [kind, n], "ok": True, "cycle": self.cycle,
                                                    "message": f"{text}: taken"}) + "\n").encode())

    def stall(self) -> None:
        """Stop reading the command pipe and the emergency slots (a stalled loop): the pipe fills."""
        self._stalled = True

    def resume(self) -> None:
        self._stalled = False

    def hold(self) -> None:
        """Take commands but answer none until release(): a loop that does not answer."""
        with self._lock:
            self._held = []

    def release(self) -> None:
        with self._lock:
            for reply in self._held or []:
                os.write(self.reply_w, reply)
            self._held = None

    def wait(self, pred, what: str, timeout: float = 60.0):
        """Polls pred() until it is true (a deadline, not a sleep as synchronisation)."""
        end = time.monotonic() + timeout
        while True:
            v = pred()
            if v:
                return v
            assert time.monotonic() < end, f"timed out waiting for {what}"
            time.sleep(0.005)

    def __enter__(self) -> ServedLoop:
        self._loop.start()
        self._serve.start()
        return self

    def __exit__(self, *exc) -> None:
        os.write(self._stop_w, b"x")
        self._loop.join(10)
        os.close(self.reply_w)  # EOF: the server answers what waits and ends
        self._serve.join(30)
        assert not self._serve.is_alive(), "the server did not end at the link's EOF"
        for fd in (self.cmd_r, self._stop_r, self._stop_w):
            os.close(fd)
        self.listen.close()
