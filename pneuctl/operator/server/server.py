"""The operator server's event loop: accept, read, dispatch, flush and close, over the loop's
Unix socket, for the loop behind the link.

    request   {"id": 7, "command": "set torque 0.3"}            one line, at most operator.max_message bytes
    reply     {"id": 7, "ok": true, "cycle": 123456, "message": "desired contact torque 0.3 N m"}
              {"id": 7, "ok": false, "cycle": 123456, "error": "torque: must be in [-0.522, 0.522] N m, ..."}
              {"id": 8, "ok": true, "status": {...}}            for {"command": "status"}

Commands are parsed here with the joint's limits (pneuctl.commands), so a bad one never
reaches the loop; a good one goes through the link into the loop's command port, and its
reply carries the cycle the loop took it at, or the loop's reason for refusing it. `status`
is answered here (pneuctl.operator.server.status).

Bounded everything a client can make it do: the line length (longer lines are refused
after reading at most max_message + 1 bytes, and the connection is closed), clients at once
(a commanding peer evicts an observer from a full table: an estop always gets in; see
`_make_room`), requests per second per client process (pneuctl.operator.server.ratelimit),
idle connections, unread replies (a client that does not read is closed), the audit lines of
refused connections (summed per uid), the tables kept for processes that left. A client
error never reaches the loop. Every command handled and every refusal is audited
(pneuctl.operator.server.audit).
"""

from __future__ import annotations

import json
import os
import selectors
import socket
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

from pneuctl import commands
from pneuctl.control.limits import JointLimits
from pneuctl.operator.server import access, audit, ratelimit
from pneuctl.operator.server.access import COMMAND, Peer, access_level, peer_of
from pneuctl.operator.server.link import ServerSide
from pneuctl.operator.server.ratelimit import TokenBucket
from pneuctl.operator.server.status import StatusView

MAX_ID = 64  # characters of a request id echoed back
MAX_INT_ID = 10 ** 18  # an integer id is echoed back (and audited) only below this
REQUEST = 'a request is one JSON object a line, e.g. {"id": 1, "command": "status"}'
_JSON = {str: "string", list: "array", int: "number", float: "number", bool: "true or false", type(None): "null"}
MAX_OUT = 1 << 20  # bytes of replies a client may leave unread before it is closed
COMMAND_RESERVE = 2  # connections beyond max_clients for command-level peers when no slot can be freed
ACCEPT_BATCH = 64  # connections accepted in one wake-up
MAX_LEAVING = 16  # dismissed connections whose last line is still going out
MAX_PEERS = 256  # processes (uids at the door) whose budgets are kept after they disconnect
DOOR_RATE, DOOR_BURST = 1.0, 5  # refused connections audited one by one, per uid; the rest summed


@dataclass
class Client:
    sock: socket.socket
    peer: Peer
    level: str
    bucket: TokenBucket
    buf: bytearray = field(default_factory=bytearray)
    out: bytearray = field(default_factory=bytearray)
    last: float = 0.0  # monotonic time of the last request
    commanded: bool = False  # it has sent a command (not only status): not an observer's slot
    mid_line: bool = False  # the socket took only a part of the line `out` begins with
    leaving: float = 0.0  # monotonic time it was dismissed (its last line still going out), else 0
    closing: bool = False


class OperatorServer:
    """Serve the listening socket `listen` for the loop behind `link` until the loop is gone."""

    def __init__(self, listen: socket.socket, link: ServerSide, op, limits: JointLimits, *, period: float,
                 record: str | None = None, events: str | int | None = None, loop_pid: int = 0, console: bool = True,
                 started: float | None = None):
        self.listen = listen
        self.link = link
        self.op = op
        self.limits = limits
        self.clients: dict[int, Client] = {}
        self.leaving: dict[int, Client] = {}  # dismissed: no slot, only their last line to send
        # the request budget is a process's: its connections share it, and it outlives them, so
        # reconnecting (or connecting many times) gets no new burst
        self.buckets: OrderedDict[tuple[int, int], TokenBucket] = OrderedDict()
        self.doors: OrderedDict[int, list] = OrderedDict()  # uid -> [bucket, last peer, last why]
        self.waiting: dict[int, tuple[Client, Any, str, float]] = {}  # token -> (client, id, text, deadline)
        # estops and stops counted into the link's emergency slots: per slot, (count, client, id, text, deadline)
        self.emergency: dict[int, list[tuple[int, Client, Any, str, float]]] = {0: [], 1: []}
        self.sel = selectors.DefaultSelector()
        # CLOCK_MONOTONIC is the machine's: the loop process's start, not this process's (its
        # imports take seconds on a busy machine)
        self.status = StatusView(link, period=period, record=record, loop_pid=loop_pid,
                                 started=time.monotonic() if started is None else started)
        self.trail = audit.AuditTrail(events, console)
        self.requests = 0
        self.refused = 0
        self.loop_gone = False
        self._stop = False

    def stop(self, *_: Any) -> None:
        self._stop = True

    # --- the serving loop -----------------------------------------------------------------------
    def serve(self) -> None:
        sel = self.sel
        self.listen.setblocking(False)
        os.set_blocking(self.link.reply_r, False)
        sel.register(self.listen, selectors.EVENT_READ, "listen")
        sel.register(self.link.reply_r, selectors.EVENT_READ, "link")
        try:
            while not self._stop and not self.loop_gone:
                for key, mask in sel.select(self._timeout()):
                    if key.data == "listen":
                        self._accept()
                    elif key.data == "link":
                        self._from_loop()
                    else:
                        c = key.data
                        if mask & selectors.EVENT_READ and not (c.closing or c.leaving):
                            self._read(c)
                        if mask & selectors.EVENT_WRITE and not c.closing:
                            self._flush(c)
                self._housekeeping()
        finally:
            self._answer_all("the loop stopped before it took the command")
            for c in [*self.clients.values(), *self.leaving.values()]:
                self._flush(c)
                self._close(c)
            sel.close()
            self.trail.close()

    def _timeout(self) -> float:
        now = time.monotonic()
        t = 1.0
        for c in self.clients.values():
            t = min(t, c.last + self.op.idle_timeout - now)
        for _, _, _, deadline in self._owed():
            t = min(t, deadline - now)
        return max(0.005, t)

    def _owed(self) -> list[tuple[Client, Any, str, float]]:
        """Every command sent to the loop and not answered yet: (client, id, text, deadline)."""
        return [*self.waiting.values(), *(w[1:] for ws in self.emergency.values() for w in ws)]

    def _from_loop(self) -> None:
        msgs = self.link.messages()
        if msgs is None:  # EOF: the loop ended (or its process died)
            self.loop_gone = True
            return
        for m in msgs:
            if "event" in m:
                self.status.recent.add(m["event"])
                continue
            if isinstance(m["token"], list):  # an emergency slot's reply answers every request counted up to it
                kind, upto = m["token"]
                owed = self.emergency.get(kind, [])
                answered = [w for w in owed if w[0] <= upto]
                owed[:] = [w for w in owed if w[0] > upto]
                for _, c, rid, text, _ in answered:
                    self._answer(c, rid, text, m)
                continue
            w = self.waiting.pop(m["token"], None)
            if w is None:
                continue
            c, rid, text, _ = w
            self._answer(c, rid, text, m)

    def _answer(self, c: Client, rid: Any, text: str, m: dict) -> None:
        self._audit("command", c.peer, command=text, accepted=m["ok"], message=m["message"], request_id=rid,
                    cycle=m["cycle"], console=m["ok"])
        out: dict = {"id": rid, "ok": m["ok"], "cycle": m["cycle"]}
        out["message" if m["ok"] else "error"] = m["message"]
        self._send(c, out)

    def _answer_all(self, why: str) -> None:
        owed = self._owed()
        self.waiting.clear()
        for ws in self.emergency.values():
            ws.clear()
        for c, rid, text, _ in owed:
            self._audit("command", c.peer, command=text, accepted=False, message=why, request_id=rid, cycle=None)
            self._send(c, {"id": rid, "ok": False, "cycle": None, "error": why})

    def _accept(self) -> None:
        """Every connection waiting in the backlog (at most ACCEPT_BATCH): one a wake-up would
        let a flood of connections fill the backlog, and a commanding user's connect wait."""
        for _ in range(ACCEPT_BATCH):
            try:
                sock, _ = self.listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. EMFILE: the client sees its connection refused
            self._admit(sock)

    def _admit(self, sock: socket.socket) -> None:
        sock.setblocking(False)
        try:
            peer = peer_of(sock)
        except OSError:
            sock.close()
            return
        level = access_level(peer, self.op, owner_uid=os.geteuid())
        if level is None:
            self._refuse_connection(sock, peer, access.refused(peer))
            return
        if len(self.clients) >= self.op.max_clients and not self._make_room(level):
            self._refuse_connection(sock, peer, f"too many clients: {len(self.clients)} are connected "
                                                f"(operator.max_clients {self.op.max_clients})")
            return
        now = time.monotonic()
        c = Client(sock, peer, level, _kept(self.buckets, (peer.uid, peer.pid),
                                            lambda: TokenBucket(float(self.op.burst), now)), last=now)
        self.clients[sock.fileno()] = c
        self.sel.register(sock, selectors.EVENT_READ, c)

    def _make_room(self, level: str) -> bool:
        """Whether a peer of `level` may connect although the table is full: observers never
        crowd out a commanding user's estop or stop (docs/design.md, "Operator interface").

        A command-level peer's connection is admitted at the cost of the client that holds its
        slot with the least claim to it: an observe-level peer before a command-level one, one
        that only ever asked for status before one that commanded, the longest idle first; a
        client whose command the loop has not answered yet is never evicted. When every slot
        holds such a client, a command-level peer still gets one of COMMAND_RESERVE slots
        beyond max_clients."""
        if level != COMMAND:
            return False
        waiting = {id(w[0]) for w in self._owed()}
        victims = [c for c in self.clients.values() if id(c) not in waiting]
        if victims:
            c = min(victims, key=lambda c: (c.level == COMMAND, c.commanded, c.last))
            why = (f"closed to make room for a commanding client: {self.op.max_clients} connections at most "
                   f"(operator.max_clients), and this one was the longest idle "
                   f"{'observer' if not c.commanded else 'client'}")
            self.refused += 1
            self._audit("operator refused", c.peer, why=why)
            self._dismiss(c, why, drop=True)
            return True
        return len(self.clients) < self.op.max_clients + COMMAND_RESERVE

    def _refuse_connection(self, sock: socket.socket, peer: Peer, why: str) -> None:
        """One line to the peer, and to the audit trail: the first DOOR_BURST of a uid's one by
        one, then summed at most once a second (a flood of connections is no flood of lines)."""
        self.refused += 1
        now = time.monotonic()
        door = _kept(self.doors, peer.uid, lambda: [TokenBucket(float(DOOR_BURST), now), peer, why])
        door[1:] = [peer, why]
        if door[0].take(now, DOOR_RATE, DOOR_BURST):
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
        self._dismiss(c, why)

    def _request(self, c: Client, line: bytes) -> None:
        self.requests += 1
        now = time.monotonic()
        c.last = now
        op = self.op
        if not c.bucket.take(now, op.rate, op.burst):
            self.refused += 1
            self._send(c, ratelimit.REFUSED)
            return
        rid: Any = None
        try:
            try:
                req = json.loads(line.decode("utf-8-sig"))  # bytes would be guessed UTF-16 or -32 too
            except UnicodeDecodeError as e:
                raise ValueError(f"not UTF-8 (byte {line[e.start]:#04x} at {e.start}); {REQUEST}") from None
            except json.JSONDecodeError as e:
                raise ValueError(f"not JSON ({e.msg} at character {e.pos}); {REQUEST}") from None
            except RecursionError as e:  # nested deeper than Python parses
                raise ValueError(f"not JSON ({str(e)[:60]}); {REQUEST}") from None
            if not isinstance(req, dict):
                raise ValueError(f"a JSON {_JSON.get(type(req), 'value')}, not an object; {REQUEST}")
            rid = req.get("id")
            if not (rid is None or isinstance(rid, int) and not isinstance(rid, bool) or isinstance(rid, str)):
                got = rid
                rid = None
                raise ValueError(f"id must be an integer or a string (got {commands._echo(json.dumps(got))})")
            if isinstance(rid, int) and not -MAX_INT_ID <= rid < MAX_INT_ID:
                rid = None
                raise ValueError("id must be an integer of at most 18 digits")
            if isinstance(rid, str) and len(rid) > MAX_ID:
                rid = rid[:MAX_ID]
                raise ValueError(f"id longer than {MAX_ID} characters")
            text = req.get("command")
            if not isinstance(text, str):
                raise ValueError(f'needs "command": a string (got {commands._echo(json.dumps(text))}); {REQUEST}')
        except ValueError as e:
            self._refuse(c, rid, f"request: {str(e)[:200]}", line[:80].decode(errors="replace"))
            return
        try:
            cmd = commands.parse(text, self.limits)
        except commands.CommandError as e:
            self._refuse(c, rid, str(e), text)
            return
        if isinstance(cmd, commands.Status):
            self._send(c, {"id": rid, "ok": True,
                           "status": self.status.snapshot(len(self.clients), events=bool(req.get("events", True)))})
            return
        if c.level != COMMAND:
            self._refuse(c, rid, access.observe_only(c.peer, text), text)
            return
        c.commanded = True
        st = self.link.status()
        if not st["running"]:
            self._refuse(c, rid, "the loop is not running yet" if st["seq"] == 0 else "the loop has stopped", text)
            return
        p = c.peer
        token = self.link.submit(cmd, text, f"operator uid {p.uid} pid {p.pid}",
                                 {"uid": p.uid, "gid": p.gid, "pid": p.pid, "request_id": rid})
        if token is None:
            slot = self.link.submit_emergency(cmd)  # an estop or a stop goes through all the same
            if slot is not None:
                self.emergency[slot[0]].append((slot[1], c, rid, text, now + op.reply_timeout))
                return
            self._refuse(c, rid, "the loop is not taking commands now (its queue is full); try again", text)
            return
        self.waiting[token] = (c, rid, text, now + op.reply_timeout)

    def _refuse(self, c: Client, rid: Any, why: str, text: str) -> None:
        self.refused += 1
        self._audit("command", c.peer, command=text[:commands.ECHO * 2], accepted=False, message=why,
                    request_id=rid, cycle=None)
        self._send(c, {"id": rid, "ok": False, "cycle": None, "error": why})

    def _housekeeping(self) -> None:
        now = time.monotonic()
        late = [tok for tok, w in self.waiting.items() if now >= w[3]]
        for tok in late:
            c, rid, text, _ = self.waiting.pop(tok)
            why = f"the loop did not take the command within {self.op.reply_timeout:g} s"
            self._audit("command", c.peer, command=text, accepted=False, message=why, request_id=rid, cycle=None)
            self._send(c, {"id": rid, "ok": False, "cycle": None, "error": why})
        for ws in self.emergency.values():
            for _, c, rid, text, _ in [w for w in ws if now >= w[4]]:
                why = f"the loop did not take the command within {self.op.reply_timeout:g} s"
                self._audit("command", c.peer, command=text, accepted=False, message=why, request_id=rid, cycle=None)
                self._send(c, {"id": rid, "ok": False, "cycle": None, "error": why})
            ws[:] = [w for w in ws if now < w[4]]
        owed = {id(w[0]) for w in self._owed()}
        for c in list(self.clients.values()):
            if c.bucket.log_due(now):
                self._audit("operator refused", c.peer, why=c.bucket.why(self.op.rate))
                c.bucket.logged_at(now)
            busy = id(c) in owed
            if not busy and now - c.last > self.op.idle_timeout:
                self._dismiss(c, f"idle for {self.op.idle_timeout:g} s: closed")
        for c in list(self.leaving.values()):
            if now - c.leaving > self.op.idle_timeout:  # its peer does not read the line
                self._close(c)
        for bucket, peer, why in self.doors.values():
            if bucket.log_due(now):
                self._audit("operator refused", peer, why=f"{bucket.limited} more connections refused: {why}")
                bucket.logged_at(now)

    # --- output ---------------------------------------------------------------------------------
    def _send(self, c: Client, msg: dict | bytes) -> None:
        if c.closing or c.leaving:
            return
        c.out += msg if isinstance(msg, bytes) else _line(msg)
        if len(c.out) > MAX_OUT:  # it does not read its replies: a line saying so would never arrive
            self.refused += 1
            self._audit("operator refused", c.peer, why=f"does not read its replies ({len(c.out)} bytes unread, "
                                                         f"at most {MAX_OUT}): closed")
            self._close(c)
            return
        self._flush(c)

    def _flush(self, c: Client) -> None:
        if not c.out or c.closing:
            return
        try:
            n = c.sock.send(c.out)
            if n:
                c.mid_line = c.out[n - 1] != 0x0A
                del c.out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._close(c)
            return
        if c.leaving and not c.out:
            self._close(c)  # its last line is out
            return
        events = (0 if c.leaving else selectors.EVENT_READ) | (selectors.EVENT_WRITE if c.out else 0)
        try:
            self.sel.modify(c.sock, events, c)
        except (KeyError, ValueError, OSError):
            pass

    def _dismiss(self, c: Client, why: str, drop: bool = False) -> None:
        """Close `c` with a last line saying why. Its slot is free at once; its socket stays
        until that line is out (or the peer closes, or idle_timeout), so a client whose socket
        is full still gets it once it reads (`drop`: after the rest of the line it had begun to
        get, without the replies not yet sent, which it has no more use for)."""
        if c.closing or c.leaving:
            return
        if drop:
            c.out = bytearray(c.out[:c.out.find(b"\n") + 1] if c.mid_line else b"")
        c.out += _line({"id": None, "ok": False, "error": why})
        c.leaving = time.monotonic()
        self.clients.pop(c.sock.fileno(), None)
        while len(self.leaving) >= MAX_LEAVING:  # the longest waiting gives up its line
            self._close(next(iter(self.leaving.values())))
        self.leaving[c.sock.fileno()] = c
        self._flush(c)

    def _close(self, c: Client) -> None:
        if c.closing:
            return
        c.closing = True
        try:
            self.sel.unregister(c.sock)
        except (KeyError, ValueError, OSError):
            pass
        self.clients.pop(c.sock.fileno(), None)
        self.leaving.pop(c.sock.fileno(), None)
        c.sock.close()
        if c.bucket.limited:
            self._audit("operator refused", c.peer, why=c.bucket.why(self.op.rate))

    def _audit(self, event: str, peer: Peer, console: bool = False, **kw: Any) -> None:
        """One line into the audit trail (the loop's time on it), and into the recent events."""
        try:
            t = self.link.status()["t"]
        except RuntimeError:
            t = None
        e = audit.entry(event, peer, t, **kw)
        self.status.recent.add(e)
        self.trail.write(e, console)


def _kept(table: OrderedDict, key: Any, new: Any) -> Any:
    """table[key] (made by new() if missing), as the most recent of at most MAX_PEERS."""
    v = table.pop(key, None)
    table[key] = v = new() if v is None else v
    while len(table) > MAX_PEERS:
        table.popitem(last=False)
    return v


def _line(msg: dict) -> bytes:
    return (json.dumps(msg, separators=(",", ":"), default=str) + "\n").encode()
