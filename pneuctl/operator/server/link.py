"""The link between the loop and its operator server process: shared memory and two pipes.

    loop process (pneuctl run)                  operator server process (pneuctl.operator.server)
    LoopSide.__call__(k, t), every cycle  <---  commands: pipe, length-prefixed pickles, and a
      (the loop's before_cycle hook)            counter in shared memory that says "there is more"
      status every STATUS_EVERY cycles  --->    shared memory (seqlock), and the loop's own
                                                wake-latency ring, allocated in it
      replies, loop events              --->    pipe, JSON lines (non-blocking: dropped and
                                                counted when the server does not read)

Why a process (docs/design.md, "Operator interface", has the measurements): a server thread in the
loop's process competes with the loop for the GIL on every request, whatever its priority;
`scripts/bench_operator.py` measured the p99 wake latency under a flood far above the idle one
with the server in a thread. In its own process the server parses, judges and formats
everything, writes its audit lines itself, and the loop's share per cycle is one hook call
that compares a counter in shared memory; per command an os.read, a pickle.loads
and a reply line; per STATUS_EVERY cycles one struct.pack_into of a few floats.

The hook runs after the cycle's read and before the loop takes the port's commands, so a
command that arrived is applied in that same cycle (an estop's safe voltages go out then).
Nothing it does can block: the command pipe is read non-blocking, and a full reply pipe drops
the line (counted).

The emergency slots. An estop or a stop must reach the loop even when its command pipe is full
(the loop stalled while clients kept commanding): the server then counts it in shared memory
instead (one int64 per kind, EMERGENCY_AT) and moves the counter, and the hook submits the
command itself when it sees the count change. Requests that arrive while one waits coalesce
into one command; the server answers each of them with the loop's reply.

Memory order. The status block is a seqlock: the loop (its only writer) makes the sequence
odd, writes, makes it even; a reader copies and retries while it was odd or changed. That
relies on stores becoming visible in program order, which x86-64 guarantees and Python
offers no fence for; on a weakly ordered CPU a reader could, rarely, take a block mixed from
two publishes 10 ms apart, which a display can live with (commands do not depend on it).
Commands do not depend on the counter's order either: the pipe is the kernel's, frames of at
most PIPE_BUF bytes arrive whole, and the hook also reads the pipe every STATUS_EVERY cycles
whether the counter moved or not, so a frame whose counter was seen early waits at most 10 ms.
"""

from __future__ import annotations

import json
import mmap
import os
import pickle
import struct
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from pneuctl import commands
from pneuctl.runtime.command_port import Reply, Request

STATUS_EVERY = 25  # cycles between two status writes (10 ms at 2.5 kHz)
EVENTS_EVERY = 250  # cycles between two looks at the loop's recent events (100 ms)
FIELDS = ("k", "t", "state", "q", "q_d", "q_d2", "tau_ext_hat", "tau_d_f", "tau_d", "rho", "tank_energy",
          "tank_lower", "tank_upper", "pid_enabled", "unified", "stiffness", "damping", "u1", "u2", "missed",
          "overruns", "running")
STATUS = struct.Struct(f"<q{len(FIELDS)}d")  # sequence, then the fields
FAULT_AT = 512  # offset of the fault text: int32 length, then UTF-8
FAULT_MAX = 400
COUNTER_AT = 1024  # int64: commands written into the pipe by the server (the server's counter)
EMERGENCY_AT = 1032  # int64 x 2: estops and stops the server could not write into a full pipe
EMERGENCY = (commands.EStop, commands.Stop)  # the kinds that have a slot, in the slots' order
EMERGENCY_TEXT = ("estop", "stop")
RING_AT = 4096  # the loop's wake-latency ring (int64 ns), page-aligned
FRAME = struct.Struct("<I")
MAX_FRAME = 1 << 16
PIPE_ATOMIC = 4096  # PIPE_BUF on Linux: a write this small into a pipe is never split


def shared_size(ring: int) -> int:
    return RING_AT + 8 * max(ring, 1)


class LoopSide:
    """The loop's end: a `before_cycle` hook (see the module docstring). Created before the
    loop, `attach(session)` binds it (the session builder calls it), then the hook runs."""

    def __init__(self, fd_shm: int, ring: int, cmd_r: int, reply_w: int,
                 chain: Callable[[int, float], None] | None = None):
        self.mm = mmap.mmap(fd_shm, shared_size(ring))
        self.ring = ring
        self.cmd_r = cmd_r
        self.reply_w = reply_w
        self.chain = chain
        self.counter = np.frombuffer(self.mm, dtype=np.int64, count=1, offset=COUNTER_AT)
        self.seen = 0
        self.emergency = np.frombuffer(self.mm, dtype=np.int64, count=len(EMERGENCY), offset=EMERGENCY_AT)
        self.emergency_seen = [0] * len(EMERGENCY)
        self.buf = bytearray()
        self.pending: dict[int, Any] = {}  # port request id -> the server's token
        self.answers: deque[Reply] = deque()  # the port's replies to our requests (reply_to)
        self.loop: Any = None
        self.replies_dropped = 0
        # the server's process died (its end of the command pipe closed): said once, the loop goes on
        self.server_gone = False
        self.on_gone: Callable[[], str] | None = None  # closes what only the server served; says how it ended
        self._fault: str | None = None
        self._last_event: Any = None
        self._seq = 0
        struct.pack_into("<i", self.mm, FAULT_AT, -1)  # no fault

    def attach(self, session: Any) -> None:
        loop = session.loop
        self.loop = loop
        if self.ring and loop.stats_n == self.ring:  # the loop's latency ring lives in shared memory
            loop.share_latency(np.frombuffer(self.mm, dtype=np.int64, count=self.ring, offset=RING_AT))
        attach = getattr(self.chain, "attach", None)
        if attach is not None:
            attach(session)

    def __call__(self, k: int, t: float) -> None:
        if self.chain is not None:
            self.chain(k, t)
        if self.counter[0] != self.seen:
            self._take(t)
        if self.answers:
            self._replies()
        if k % STATUS_EVERY == 0:
            self._take(t)  # also without the counter: see the module docstring
            self.publish(k, t)
            if k % EVENTS_EVERY == 0:
                self._events()

    def _take(self, t: float) -> None:
        self.seen = int(self.counter[0])
        try:
            while True:
                data = os.read(self.cmd_r, MAX_FRAME)
                if not data:  # EOF: the server's end is closed, its process has gone
                    if not self.server_gone:
                        self._gone(t)
                    break
                self.buf += data
                if len(data) < MAX_FRAME:
                    break
        except BlockingIOError:
            pass
        buf = self.buf
        loop = self.loop
        while len(buf) >= 4:
            (n,) = FRAME.unpack_from(buf)
            if len(buf) < 4 + n:
                break
            token, cmd, text, source, audit = pickle.loads(bytes(buf[4:4 + n]))  # from our own child process
            del buf[:4 + n]
            req = Request(loop.port.next_id(), cmd, text, source, audit, logged=True, reply_to=self.answers)
            self.pending[req.id] = token
            loop.port.submit(req)
        for kind, seen in enumerate(self.emergency_seen):
            n = int(self.emergency[kind])
            if n != seen:
                self.emergency_seen[kind] = n
                req = Request(loop.port.next_id(), EMERGENCY[kind](), EMERGENCY_TEXT[kind],
                              "operator, emergency slot: the command pipe was full", None, logged=True,
                              reply_to=self.answers)
                self.pending[req.id] = [kind, n]  # the server answers every request counted up to n
                loop.port.submit(req)

    def _gone(self, t: float) -> None:
        self.server_gone = True
        how = self.on_gone() if self.on_gone is not None else "its process exited"
        self.loop.event(t, "operator server gone", level="warning",
                        detail=f"the operator server stopped ({how}): commands, status and watch are unavailable "
                               f"for the rest of this run; the loop goes on (stop it with Ctrl-C or SIGTERM)")

    def _replies(self) -> None:
        answers = self.answers
        while answers:
            r = answers.popleft()
            token = self.pending.pop(r.id, None)
            if token is not None:
                self._send({"token": token, "ok": r.ok, "cycle": r.cycle, "message": r.message})

    def _events(self) -> None:
        recent = self.loop.recent
        if not recent or recent[-1] is self._last_event:
            return
        new = []
        for e in reversed(recent):
            if e is self._last_event:
                break
            new.append(e)
        self._last_event = recent[-1]
        for e in reversed(new[:10]):
            self._send({"event": e})

    def _send(self, msg: dict) -> None:
        try:
            os.write(self.reply_w, (json.dumps(msg, default=str) + "\n").encode())
        except (BlockingIOError, BrokenPipeError, OSError):
            self.replies_dropped += 1  # the server does not read (or is gone): never wait for it

    def publish(self, k: int, t: float, running: bool = True) -> None:
        """Write the status block (seqlock)."""
        loop = self.loop
        c = loop.cycle
        o = c.out
        tank = c.tank
        res = loop.result
        fault = loop.watchdog.fault
        mm = self.mm
        self._seq += 1
        struct.pack_into("<q", mm, 0, 2 * self._seq - 1)  # odd: being written
        if fault is not self._fault:
            self._fault = fault
            b = (fault or "").encode()[:FAULT_MAX]
            struct.pack_into(f"<i{len(b)}s", mm, FAULT_AT, len(b) if fault is not None else -1, b)
        STATUS.pack_into(mm, 0, 2 * self._seq - 1, k, t, int(c.sup.state), o.q, o.q_d, o.q_d2, o.tau_ext_hat,
                         o.tau_d_f, o.tau_d, o.rho, o.tank_energy, tank.T_l, tank.T_u, o.pid_enabled, c.sup.unified,
                         o.k_imp, o.d_imp, o.u1, o.u2, res.missed, res.overruns, running)
        struct.pack_into("<q", mm, 0, 2 * self._seq)  # even: done

    def close(self) -> None:
        """After the run: a last status saying the loop stopped, the replies still owed, then the
        pipe's end is closed (the server sees EOF and answers what still waits)."""
        if self.loop is not None:
            self._replies()
            self.publish(self.loop.result.last_k, self.loop.result.last_k * self.loop.cycle.Ts, running=False)
            self._events()
        for fd in (self.cmd_r, self.reply_w):
            try:
                os.close(fd)
            except OSError:
                pass


class ServerSide:
    """The server process's end of the link."""

    def __init__(self, fd_shm: int, ring: int, cmd_w: int, reply_r: int):
        self.mm = mmap.mmap(fd_shm, shared_size(ring))
        self.ring = ring
        self.latency = np.frombuffer(self.mm, dtype=np.int64, count=max(ring, 1), offset=RING_AT)
        self.counter = np.frombuffer(self.mm, dtype=np.int64, count=1, offset=COUNTER_AT)
        self.cmd_w = cmd_w
        os.set_blocking(cmd_w, False)
        self.reply_r = reply_r
        self.buf = bytearray()
        self.tokens = 0
        self.emergency = np.frombuffer(self.mm, dtype=np.int64, count=len(EMERGENCY), offset=EMERGENCY_AT)

    def submit_emergency(self, cmd: Any) -> tuple[int, int] | None:
        """Count an estop or a stop into its emergency slot (for a full pipe); (slot, count) for
        the reply that answers it, or None for a command that has no slot."""
        for kind, cls in enumerate(EMERGENCY):
            if isinstance(cmd, cls):
                self.emergency[kind] += 1
                self.counter[0] += 1  # the hook looks when the counter moves
                return kind, int(self.emergency[kind])
        return None

    def submit(self, cmd: Any, text: str, source: str, audit: dict) -> int | None:
        """Into the loop's pipe; the reply carries the returned token. None when the pipe is
        full (the loop has not read for a while): the command is not sent."""
        data = pickle.dumps((self.tokens + 1, cmd, text, source, audit))
        frame = FRAME.pack(len(data)) + data
        if len(frame) > PIPE_ATOMIC:
            raise ValueError(f"command frame of {len(frame)} bytes")  # texts are <= 256 characters: never
        try:
            os.write(self.cmd_w, frame)  # at most PIPE_BUF bytes: written whole or not at all
        except BlockingIOError:
            return None
        self.tokens += 1
        self.counter[0] += 1  # after the write: the loop reads when it sees the counter move
        return self.tokens

    def latencies(self, first: int, n: int) -> np.ndarray:
        """A copy of n wake latencies of the ring from index `first` on (wrapping), after which the
        server lets go of the ring's pages it does not hold the window's values on: the window
        slides through all of the ring (16 MiB for a long run) in a quarter of an hour, and every
        page it touched would stay in this process's resident memory, which grew steadily
        (RssShmem) although nothing grew. The values stay in the shared memory (MADV_DONTNEED
        on a shared mapping drops only this process's page table entries)."""
        ring = self.ring
        idx = (np.arange(first, first + n) % ring) if ring else np.arange(0)
        out = self.latency[idx]
        if ring and n:
            page = mmap.PAGESIZE
            lo, hi = RING_AT + 8 * (first % ring), RING_AT + 8 * ((first + n - 1) % ring + 1)
            keep_lo, keep_hi = lo // page * page, -(-hi // page) * page  # the pages of the window's ends
            end = -(-shared_size(ring) // page) * page
            if keep_lo < keep_hi:  # not wrapped: drop before and after it
                spans = [(RING_AT, keep_lo), (keep_hi, end)]
            else:  # wrapped: drop between its end and its start
                spans = [(keep_hi, keep_lo)]
            for a, b in spans:
                if b > a:
                    self.mm.madvise(mmap.MADV_DONTNEED, a, min(b, len(self.mm)) - a)
        return out

    def messages(self) -> list[dict] | None:
        """What the loop wrote (replies and events); None at EOF (the loop is gone)."""
        try:
            data = os.read(self.reply_r, 1 << 16)
        except BlockingIOError:
            return []
        if not data:
            return None
        self.buf += data
        out = []
        while True:
            i = self.buf.find(b"\n")
            if i < 0:
                return out
            out.append(json.loads(bytes(self.buf[:i])))
            del self.buf[:i + 1]

    def status(self) -> dict:
        """The loop's last published status (a consistent copy: seqlock)."""
        mm = self.mm
        for _ in range(1000):
            s0 = struct.unpack_from("<q", mm, 0)[0]
            if s0 % 2:
                continue
            vals = STATUS.unpack_from(mm, 0)
            (n,) = struct.unpack_from("<i", mm, FAULT_AT)
            fault = None if n < 0 else bytes(mm[FAULT_AT + 4:FAULT_AT + 4 + n]).decode(errors="replace")
            if struct.unpack_from("<q", mm, 0)[0] == s0:
                out = dict(zip(FIELDS, vals[1:]))
                out["fault"] = fault
                out["seq"] = s0  # 0: the loop has not published yet
                return out
        raise RuntimeError("the loop's status block stayed busy")
