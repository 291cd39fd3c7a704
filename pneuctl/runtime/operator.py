"""The operator server: JSON lines over the loop's Unix socket, in one thread beside the loop.

    request   {"id": 7, "command": "set torque 0.3"}            one line, at most operator.max_message bytes
    reply     {"id": 7, "ok": true, "cycle": 123456, "message": "desired contact torque 0.3 N m"}
              {"id": 7, "ok": false, "cycle": 123456, "error": "torque: must be in [-0.522, 0.522] N m, ..."}
              {"id": 8, "ok": true, "status": {...}}            for {"command": "status"}

Commands are parsed here with the joint's limits (pneuctl.commands), so a bad one never
reaches the loop; a good one goes in through the command port (`loop.submit`) and its reply
carries the cycle the loop took it at, or the loop's reason for refusing it. `status` is
answered here from the loop's own attributes (`snapshot`), never through the port.

Thread, not process, and how little it costs the loop (DESIGN.md 7, docs/design.md):
the server is one thread at normal priority (it drops the SCHED_FIFO it inherits, as the
recorder's threads do) that sleeps in `select` (which releases the GIL) and does a bounded
amount of Python per request: one recv, one json.loads, one parse, one send. Everything a
client can make it do is bounded: the line length (longer lines are refused after reading
at most max_message + 1 bytes, and the connection is closed), clients at once, requests
per second per client (a token bucket; requests above it are answered with a refusal that
costs one send), idle connections, unread replies (a client that does not read is closed).
`scripts/bench_operator.py` measures what a flood costs the loop's wake-up latency.

Status without locks: `snapshot` reads a few attributes of the loop, the cycle, the
watchdog and the tank. Each attribute read is atomic under the GIL and the floats are
immutable objects, so each value is one the loop really held; two values may come from two
adjacent cycles (the loop writes them one by one), which is fine for a display and stated in
the reply (`cycle` is read first). The loop pays nothing for it: no copy, no lock, no flag.

Audit trail: the loop writes every command it takes as a `command` event (id, command,
source, accepted, message, cycle, and the peer's uid, gid, pid given with the request).
What this server refuses itself (malformed JSON, an unknown command, a value outside the
limits, a peer that may only observe, a peer refused, too many clients, requests above
the rate, a command superseded in its slot before the loop took it) goes into the loop's
inbox (`loop.inbox`, a deque: one atomic append), which the loop moves into events.jsonl in
its slack time, since the recorder takes events from one thread only. Rate-limit refusals
are summed per client and logged at most once a second.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pneuctl import commands
from pneuctl.control.limits import JointLimits
from pneuctl.control.supervisor import STATE_NAMES
from pneuctl.recording.threads import thread_scheduling
from pneuctl.runtime.opsocket import COMMAND, Claim, Peer, access_level, peer_of

MAX_ID = 64  # characters of a request id echoed back
MAX_OUT = 1 << 20  # bytes of replies a client may leave unread before it is closed
POLL = 0.001  # s between looks at the port's replies while a command waits for the loop
RATE_LOG_INTERVAL = 1.0  # s: rate-limit refusals are logged at most this often per client
P99_WINDOW = 2500  # the last cycles (1 s at 2.5 kHz) of the latency p99 in status
P99_EVERY = 0.5  # s: the p99 is recomputed at most this often


@dataclass
class Client:
    sock: socket.socket
    peer: Peer
    level: str
    buf: bytearray = field(default_factory=bytearray)
    out: bytearray = field(default_factory=bytearray)
    last: float = 0.0  # monotonic time of the last request
    tokens: float = 0.0
    t_tokens: float = 0.0
    pending: list = field(default_factory=list)  # (client id, port request id, deadline, text)
    limited: int = 0  # rate-limit refusals not yet logged
    limited_logged: float = 0.0
    closing: bool = False


class OperatorServer:
    """Serve `claim`'s socket for `loop` until stop(); see the module docstring."""

    def __init__(self, claim: Claim, loop: Any, op, limits: JointLimits, *, record: Path | None = None,
                 cpus: list[int] | None = None, name: str = "pneuctl-operator"):
        self.claim = claim
        self.loop = loop
        self.op = op
        self.limits = limits
        self.record = record
        self.cpus = cpus
        self.clients: dict[int, Client] = {}
        self.sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._stop = False
        self.started = time.monotonic()
        self.t0_wall = time.time()
        self.requests = 0  # lines handled (any outcome)
        self.refused = 0
        self.dropped_events = 0
        self.notes: list[str] = []
        self._p99: tuple[float, float | None] = (-1e9, None)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    # --- lifecycle (the main thread) ------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Answer what still waits (the loop's replies, or that it stopped), close every client,
        remove the socket and drop the lock. Idempotent."""
        self._stop = True
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread.is_alive():
            self._thread.join(timeout)
        self.claim.release()
        for s in (self._wake_r, self._wake_w):
            s.close()

    # --- the server thread ----------------------------------------------------------------------
    def _run(self) -> None:
        self.notes = thread_scheduling(0, self.cpus)  # never at the loop's inherited SCHED_FIFO priority
        sel = self.sel
        sel.register(self.claim.sock, selectors.EVENT_READ, None)
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        try:
            while not self._stop:
                waiting = any(c.pending for c in self.clients.values())
                for key, mask in sel.select(POLL if waiting else self._idle_wait()):
                    if key.fileobj is self.claim.sock:
                        self._accept()
                    elif key.fileobj is self._wake_r:
                        try:
                            self._wake_r.recv(64)
                        except OSError:
                            pass
                    else:
                        c = key.data
                        if mask & selectors.EVENT_READ:
                            self._read(c)
                        if mask & selectors.EVENT_WRITE and not c.closing:
                            self._flush(c)
                self._answer_pending()
                self._housekeeping()
        finally:
            self._answer_pending(final=True)
            for c in list(self.clients.values()):
                self._flush(c)
                self._close(c)
            sel.close()

    def _idle_wait(self) -> float:
        """Sleep until the next idle deadline, at most 1 s."""
        now = time.monotonic()
        t = 1.0
        for c in self.clients.values():
            t = min(t, c.last + self.op.idle_timeout - now)
        return max(0.01, t)

    def _accept(self) -> None:
        try:
            sock, _ = self.claim.sock.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # e.g. EMFILE: the client sees its connection refused
        sock.setblocking(False)
        try:
            peer = peer_of(sock)
        except OSError:
            sock.close()
            return
        level = access_level(peer, self.op)
        if level is None:
            self._refuse_connection(sock, peer, f"access refused: uid {peer.uid} (gid {peer.gid}) may not use this "
                                                f"loop (operator.command_uids/gids, observe_uids/gids)")
            return
        if len(self.clients) >= self.op.max_clients:
            self._refuse_connection(sock, peer, f"too many clients: {self.op.max_clients} are connected "
                                                f"(operator.max_clients)")
            return
        now = time.monotonic()
        c = Client(sock, peer, level, last=now, tokens=float(self.op.burst), t_tokens=now)
        self.clients[sock.fileno()] = c
        self.sel.register(sock, selectors.EVENT_READ, c)

    def _refuse_connection(self, sock: socket.socket, peer: Peer, why: str) -> None:
        self.refused += 1
        self._audit("operator refused", peer, why=why)
        try:
            sock.send(_line({"id": None, "ok": False, "error": why}))
        except OSError:
            pass
        sock.close()

    def _read(self, c: Client) -> None:
        limit = self.op.max_message
        try:
            data = c.sock.recv(limit + 1)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._close(c)
            return
        buf = c.buf
        buf += data
        while not c.closing:
            i = buf.find(b"\n")
            if i < 0:
                if len(buf) > limit:  # a line longer than the limit: refused without reading the rest
                    self._too_long(c, len(buf))
                return
            if i > limit:
                self._too_long(c, i)
                return
            line = bytes(buf[:i])
            del buf[:i + 1]
            self._request(c, line)

    def _too_long(self, c: Client, n: int) -> None:
        why = f"request: longer than {self.op.max_message} bytes (got {n}{'+' if n > self.op.max_message else ''}); " \
              f"connection closed"
        self.refused += 1
        self._audit("operator refused", c.peer, why=why)
        self._send(c, {"id": None, "ok": False, "error": why})
        self._flush(c)
        self._close(c)

    def _request(self, c: Client, line: bytes) -> None:
        self.requests += 1
        now = time.monotonic()
        c.last = now
        op = self.op
        # token bucket: `rate` per second, at most `burst` saved up
        c.tokens = min(float(op.burst), c.tokens + (now - c.t_tokens) * op.rate)
        c.t_tokens = now
        if c.tokens < 1.0:
            c.limited += 1
            self.refused += 1
            self._send(c, _RATE_LIMITED)
            return
        c.tokens -= 1.0
        rid: Any = None
        try:
            req = json.loads(line)
            if not isinstance(req, dict):
                raise ValueError("not a JSON object")
            rid = req.get("id")
            if not (rid is None or isinstance(rid, int) and not isinstance(rid, bool) or isinstance(rid, str)):
                rid = None
                raise ValueError("id must be a number or a string")
            if isinstance(rid, str) and len(rid) > MAX_ID:
                rid = rid[:MAX_ID]
                raise ValueError(f"id longer than {MAX_ID} characters")
            text = req.get("command")
            if not isinstance(text, str):
                raise ValueError('needs "command": a string, e.g. {"id": 1, "command": "status"}')
        except (ValueError, RecursionError) as e:  # json.JSONDecodeError is a ValueError
            self._refuse(c, rid, f"request: {str(e)[:120]}", line[:80].decode(errors="replace"))
            return
        try:
            cmd = commands.parse(text, self.limits)
        except commands.CommandError as e:
            self._refuse(c, rid, str(e), text)
            return
        if isinstance(cmd, commands.Status):
            self._send(c, {"id": rid, "ok": True, "status": self.snapshot(events=bool(req.get("events", True)))})
            return
        if c.level != COMMAND:
            self._refuse(c, rid, f"access refused: uid {c.peer.uid} may only observe (status, watch); "
                                 f"{text.split()[0]} needs the command level (operator.command_uids/gids)", text)
            return
        loop = self.loop
        if loop.stop_reason is not None:
            self._refuse(c, rid, f"the loop is stopping ({loop.stop_reason})", text)
            return
        p = c.peer
        r = loop.submit(cmd, text, source=f"operator uid {p.uid} pid {p.pid}",
                        audit={"uid": p.uid, "gid": p.gid, "pid": p.pid, "request_id": rid})
        c.pending.append((rid, r.id, now + op.reply_timeout, text))

    def _refuse(self, c: Client, rid: Any, why: str, text: str) -> None:
        self.refused += 1
        self._audit("command", c.peer, command=text[:commands.ECHO * 2], accepted=False, message=why,
                    request_id=rid, cycle=self.loop.k, source=f"operator uid {c.peer.uid} pid {c.peer.pid}")
        self._send(c, {"id": rid, "ok": False, "cycle": None, "error": why})

    def _answer_pending(self, final: bool = False) -> None:
        port = self.loop.port
        now = time.monotonic()
        for c in list(self.clients.values()):
            if not c.pending:
                continue
            keep = []
            for rid, pid_, deadline, text in c.pending:
                r = port._find(pid_)
                if r is not None:
                    msg: dict = {"id": rid, "ok": r.ok, "cycle": r.cycle}
                    msg["message" if r.ok else "error"] = r.message
                    if r.cycle is None:  # superseded in its slot: the loop never saw it, so it is logged here
                        self._audit("command", c.peer, command=text, accepted=False, message=r.message,
                                    request_id=rid, cycle=None, source=f"operator uid {c.peer.uid} pid {c.peer.pid}")
                    self._send(c, msg)
                elif final or now >= deadline:
                    why = (f"the loop stopped before it took the command ({self.loop.stop_reason or 'ended'})"
                           if final or self.loop.stop_reason else
                           f"the loop did not take the command within {self.op.reply_timeout:g} s")
                    self._audit("command", c.peer, command=text, accepted=False, message=why, request_id=rid,
                                cycle=None, source=f"operator uid {c.peer.uid} pid {c.peer.pid}")
                    self._send(c, {"id": rid, "ok": False, "cycle": None, "error": why})
                else:
                    keep.append((rid, pid_, deadline, text))
            c.pending = keep

    def _housekeeping(self) -> None:
        now = time.monotonic()
        for c in list(self.clients.values()):
            if c.limited and now - c.limited_logged >= RATE_LOG_INTERVAL:
                self._audit("operator refused", c.peer, why=f"rate limit: {c.limited} requests above "
                                                            f"{self.op.rate:g}/s (operator.rate, burst)")
                c.limited = 0
                c.limited_logged = now
            if not c.pending and now - c.last > self.op.idle_timeout:
                self._send(c, {"id": None, "ok": False, "error": f"idle for {self.op.idle_timeout:g} s: closed"})
                self._flush(c)
                self._close(c)

    # --- output ---------------------------------------------------------------------------------
    def _send(self, c: Client, msg: dict | bytes) -> None:
        if c.closing:
            return
        c.out += msg if isinstance(msg, bytes) else _line(msg)
        if len(c.out) > MAX_OUT:  # it does not read its replies
            self._close(c)
            return
        self._flush(c)

    def _flush(self, c: Client) -> None:
        if not c.out or c.closing:
            return
        try:
            n = c.sock.send(c.out)
            del c.out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._close(c)
            return
        try:
            self.sel.modify(c.sock, selectors.EVENT_READ | (selectors.EVENT_WRITE if c.out else 0), c)
        except (KeyError, ValueError, OSError):
            pass

    def _close(self, c: Client) -> None:
        if c.closing:
            return
        c.closing = True
        try:
            self.sel.unregister(c.sock)
        except (KeyError, ValueError, OSError):
            pass
        self.clients.pop(c.sock.fileno(), None)
        c.sock.close()
        if c.limited:
            self._audit("operator refused", c.peer, why=f"rate limit: {c.limited} requests above "
                                                        f"{self.op.rate:g}/s (operator.rate, burst)")

    def _audit(self, event: str, peer: Peer, **kw: Any) -> None:
        """An event into the loop's inbox (the loop writes it to events.jsonl in slack time)."""
        e = {"t": 0.0, "event": event, "uid": peer.uid, "gid": peer.gid, "pid": peer.pid}
        e.update(kw)
        inbox = self.loop.inbox
        if len(inbox) >= (inbox.maxlen or 0):
            self.dropped_events += 1
            return
        inbox.append(e)

    # --- status ---------------------------------------------------------------------------------
    def snapshot(self, events: bool = True) -> dict:
        """The loop's state for status and watch, read without locks (module docstring)."""
        loop = self.loop
        k = loop.k  # first: the values below are from this cycle or a later one
        cyc = loop.cycle
        sp = cyc.setpoints
        wd = loop.watchdog
        tank = cyc.tank
        res = loop.result
        Ts = cyc.Ts
        out = {
            "cycle": k, "t": k * Ts, "state": STATE_NAMES.get(int(cyc.sup.state), str(cyc.sup.state)),
            "fault": wd.fault, "mode": "unified" if cyc.sup.unified else "impedance",
            "q": _f(cyc.est.q), "q_d": _f(cyc.q_d), "q_d2": _f(sp.q_d2),
            "tau_ext_hat": _f(cyc.tau_ext_hat), "tau_d_f": _f(sp.tau_d_f), "tau_d": _f(cyc.tau_d),
            "rho": _f(cyc.rho), "tank_energy": _f(tank.T), "tank_lower": tank.T_l, "tank_upper": tank.T_u,
            "pid_enabled": bool(cyc.pid.enabled), "stiffness": _f(sp.stiffness), "damping": _f(sp.damping),
            "u1": _f(cyc.cmd.u1), "u2": _f(cyc.cmd.u2),
            "missed": res.missed, "overruns": res.overruns, "latency_p99_us": self._latency_p99(),
            "uptime_s": time.monotonic() - self.started, "recording": str(self.record) if self.record else None,
            "pid": os.getpid(), "period_ms": Ts * 1e3, "clients": len(self.clients),
        }
        if events:
            out["events"] = [{k2: v for k2, v in e.items() if k2 != "level"} for e in list(loop.recent)[-10:]]
        return out

    def _latency_p99(self) -> float | None:
        """Wake-up latency p99 over the last P99_WINDOW cycles, from the loop's stats ring; at
        most every P99_EVERY s (a percentile of 2500 numbers, ~30 us, in this thread)."""
        now = time.monotonic()
        t, v = self._p99
        if now - t < P99_EVERY:
            return v
        loop = self.loop
        n = loop.stats_n
        ran = loop.k + 1 - loop.result.missed  # cycles run so far: the ring's write position
        if n == 0 or ran <= 0:
            v = None
        else:
            m = min(ran, n, P99_WINDOW)
            idx = np.arange(ran - m, ran) % n
            v = round(float(np.percentile(loop.stat_latency[idx], 99)) / 1e3, 1)
        self._p99 = (now, v)
        return v


_RATE_LIMITED = (json.dumps({"id": None, "ok": False, "error": "rate limit: request refused (operator.rate)"})
                 + "\n").encode()


def _line(msg: dict) -> bytes:
    return (json.dumps(msg, separators=(",", ":"), default=str) + "\n").encode()


def _f(x: float) -> float | None:
    """A float for JSON (NaN and inf are not JSON)."""
    x = float(x)
    return x if math.isfinite(x) else None
