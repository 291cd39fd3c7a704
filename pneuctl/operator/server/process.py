"""The operator server: JSON lines over the loop's Unix socket, in a process of its own.

    request   {"id": 7, "command": "set torque 0.3"}            one line, at most operator.max_message bytes
    reply     {"id": 7, "ok": true, "cycle": 123456, "message": "desired contact torque 0.3 N m"}
              {"id": 7, "ok": false, "cycle": 123456, "error": "torque: must be in [-0.522, 0.522] N m, ..."}
              {"id": 8, "ok": true, "status": {...}}            for {"command": "status"}

`pneuctl run` starts it (`start`) before it takes its real-time settings, so it runs at
normal priority, and hands it the listening socket, the shared memory and the two pipes of
pneuctl.operator.server.link (why a process and not a thread: that module's docstring and
docs/design.md, with the measurements). It ends when the loop's end of the pipes closes
(the loop stopped, or its process died), after answering what still waits.

Commands are parsed here with the joint's limits (pneuctl.commands), so a bad one never
reaches the loop; a good one goes through the link into the loop's command port, and its
reply carries the cycle the loop took it at, or the loop's reason for refusing it. `status`
is answered here from the status block the loop publishes every 10 ms and the loop's
wake-latency ring (both in shared memory), and the last events (the loop's, forwarded, and
this server's own).

Bounded everything a client can make it do: the line length (longer lines are refused
after reading at most max_message + 1 bytes, and the connection is closed), clients at once,
requests per second per client (a token bucket; requests above it are answered with a
refusal that costs one send), idle connections, unread replies (a client that does not read
is closed). A client error never reaches the loop.

Audit trail: this server writes every command it handles, accepted or refused (by itself:
malformed JSON, unknown, out of range, observe-only, superseded in its slot; or by the
loop), as a `command` event into the run's events.jsonl, with the peer's uid, gid and pid,
the command, `accepted`, the message and the cycle; refused connections, over-long lines and
rate-limit refusals (summed per client, at most one event a second) are `operator refused`
events. It appends whole lines to the file the loop's recorder appends to (O_APPEND: each
write lands whole at the end), in the recorder's JSON format. The loop itself writes no
event for an operator's command, so the operator's traffic costs the loop's process no
rendering.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pneuctl import commands
from pneuctl.control.limits import JointLimits
from pneuctl.control.supervisor import STATE_NAMES
from pneuctl.operator.endpoint import Claim
from pneuctl.operator.server import access
from pneuctl.operator.server.access import COMMAND, Peer, access_level, peer_of
from pneuctl.operator.server.link import LoopSide, ServerSide, shared_size
from pneuctl.recording.console import ConsoleWriter
from pneuctl.recording.events import JsonLines
from pneuctl.recording.threads import thread_scheduling

MAX_ID = 64  # characters of a request id echoed back
MAX_OUT = 1 << 20  # bytes of replies a client may leave unread before it is closed
RATE_LOG_INTERVAL = 1.0  # s: rate-limit refusals are logged at most this often per client
P99_WINDOW = 2500  # the last cycles (1 s at 2.5 kHz) of the latency p99 in status
RECENT = 32  # events kept for status
START_TIMEOUT = 5.0  # s the loop side waits at exit for the server to answer what waits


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
    limited: int = 0  # rate-limit refusals not yet logged
    limited_logged: float = 0.0
    closing: bool = False


class OperatorServer:
    """Serve the listening socket `listen` for the loop behind `link` until the loop is gone."""

    def __init__(self, listen: socket.socket, link: ServerSide, op, limits: JointLimits, *, period: float,
                 record: str | None = None, events: str | None = None, loop_pid: int = 0, console: bool = True,
                 started: float | None = None):
        self.listen = listen
        self.link = link
        self.op = op
        self.limits = limits
        self.period = period
        self.record = record
        self.loop_pid = loop_pid
        self.clients: dict[int, Client] = {}
        self.waiting: dict[int, tuple[Client, Any, str, float]] = {}  # token -> (client, id, text, deadline)
        self.sel = selectors.DefaultSelector()
        # CLOCK_MONOTONIC is the machine's: the loop process's start, not this process's (its
        # imports take seconds on a busy machine)
        self.started = time.monotonic() if started is None else started
        self.recent: list[dict] = []
        self.events_fd = os.open(events, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o644) \
            if events else None
        self.json = JsonLines()
        # accepted commands on the run's console, from a thread of its own with a bounded queue:
        # a console nobody reads (`pneuctl run | less`) must not stop the server (an estop!)
        self.console = ConsoleWriter(sys.stderr, name="pneuctl-operator-console") if console else None
        self.requests = 0
        self.refused = 0
        self.loop_gone = False
        self._stop = False
        self._p99: tuple[float, float | None] = (-1e9, None)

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
                        if mask & selectors.EVENT_READ:
                            self._read(c)
                        if mask & selectors.EVENT_WRITE and not c.closing:
                            self._flush(c)
                self._housekeeping()
        finally:
            self._answer_all("the loop stopped before it took the command")
            for c in list(self.clients.values()):
                self._flush(c)
                self._close(c)
            sel.close()
            if self.events_fd is not None:
                os.close(self.events_fd)
            if self.console is not None:
                self.console.close(timeout=0.5)

    def _timeout(self) -> float:
        now = time.monotonic()
        t = 1.0
        for c in self.clients.values():
            t = min(t, c.last + self.op.idle_timeout - now)
        for _, _, _, deadline in self.waiting.values():
            t = min(t, deadline - now)
        return max(0.005, t)

    def _from_loop(self) -> None:
        msgs = self.link.messages()
        if msgs is None:  # EOF: the loop ended (or its process died)
            self.loop_gone = True
            return
        for m in msgs:
            if "event" in m:
                self._remember(m["event"])
                continue
            w = self.waiting.pop(m["token"], None)
            if w is None:
                continue
            c, rid, text, _ = w
            self._audit("command", c.peer, command=text, accepted=m["ok"], message=m["message"], request_id=rid,
                        cycle=m["cycle"], console=m["ok"])
            out: dict = {"id": rid, "ok": m["ok"], "cycle": m["cycle"]}
            out["message" if m["ok"] else "error"] = m["message"]
            self._send(c, out)

    def _answer_all(self, why: str) -> None:
        for token in list(self.waiting):
            c, rid, text, _ = self.waiting.pop(token)
            self._audit("command", c.peer, command=text, accepted=False, message=why, request_id=rid, cycle=None)
            self._send(c, {"id": rid, "ok": False, "cycle": None, "error": why})

    def _accept(self) -> None:
        try:
            sock, _ = self.listen.accept()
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
        level = access_level(peer, self.op, owner_uid=os.geteuid())
        if level is None:
            self._refuse_connection(sock, peer, access.refused(peer))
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
            self._refuse(c, rid, access.observe_only(c.peer, text), text)
            return
        st = self.link.status()
        if not st["running"]:
            self._refuse(c, rid, "the loop is not running yet" if st["seq"] == 0 else "the loop has stopped", text)
            return
        p = c.peer
        token = self.link.submit(cmd, text, f"operator uid {p.uid} pid {p.pid}",
                                 {"uid": p.uid, "gid": p.gid, "pid": p.pid, "request_id": rid})
        if token is None:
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
        for c in list(self.clients.values()):
            if c.limited and now - c.limited_logged >= RATE_LOG_INTERVAL:
                self._audit("operator refused", c.peer, why=f"rate limit: {c.limited} requests above "
                                                            f"{self.op.rate:g}/s (operator.rate, burst)")
                c.limited = 0
                c.limited_logged = now
            busy = any(w[0] is c for w in self.waiting.values())
            if not busy and now - c.last > self.op.idle_timeout:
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

    def _audit(self, event: str, peer: Peer, console: bool = False, **kw: Any) -> None:
        """One line into events.jsonl (the loop's time on it), and into the recent events."""
        try:
            t = self.link.status()["t"]
        except RuntimeError:
            t = None
        e: dict = {"t": round(t, 6) if t is not None else None, "event": event, "uid": peer.uid, "gid": peer.gid,
                   "pid": peer.pid, "source": f"operator uid {peer.uid} pid {peer.pid}"}
        e.update(kw)
        self._remember(e)
        if self.events_fd is not None:
            try:
                os.write(self.events_fd, (self.json.of(e) + "\n").encode())
            except OSError as err:  # a full disk: the loop's recorder reports it and stops the run
                print(f"pneuctl operator: events.jsonl: {err.strerror or err}", file=sys.stderr)
                os.close(self.events_fd)
                self.events_fd = None
        if console and self.console is not None:
            self.console.put(e)  # never waits: a full queue drops the line

    def _remember(self, e: dict) -> None:
        # overrun summaries and the driver's changed counters come every second on a busy host
        # and would push the transitions, faults and commands out of view: overruns are
        # counted in the status, and of the diagnostics only the latest is kept
        kind = e.get("event")
        if kind == "overruns":
            return
        if kind == "diagnostics":
            self.recent = [r for r in self.recent if r.get("event") != "diagnostics"]
        self.recent.append(e)
        if len(self.recent) > RECENT:
            del self.recent[:-RECENT]

    # --- status ---------------------------------------------------------------------------------
    def snapshot(self, events: bool = True) -> dict:
        """The loop's state for status and watch: its published status block (module docstring)."""
        st = self.link.status()
        Ts = self.period
        out = {
            "cycle": int(st["k"]), "t": st["t"], "state": STATE_NAMES.get(int(st["state"]), str(st["state"])),
            "fault": st["fault"], "mode": "unified" if st["unified"] else "impedance",
            "q": _f(st["q"]), "q_d": _f(st["q_d"]), "q_d2": _f(st["q_d2"]),
            "tau_ext_hat": _f(st["tau_ext_hat"]), "tau_d_f": _f(st["tau_d_f"]), "tau_d": _f(st["tau_d"]),
            "rho": _f(st["rho"]), "tank_energy": _f(st["tank_energy"]), "tank_lower": st["tank_lower"],
            "tank_upper": st["tank_upper"], "pid_enabled": bool(st["pid_enabled"]), "stiffness": _f(st["stiffness"]),
            "damping": _f(st["damping"]), "u1": _f(st["u1"]), "u2": _f(st["u2"]),
            "missed": int(st["missed"]), "overruns": int(st["overruns"]), "running": bool(st["running"]),
            "latency_p99_us": self._latency_p99(st), "uptime_s": time.monotonic() - self.started,
            "recording": self.record, "pid": self.loop_pid, "period_ms": Ts * 1e3, "clients": len(self.clients),
        }
        if events:
            out["events"] = [{k: v for k, v in e.items() if k != "level"} for e in self.recent[-10:]]
        return out

    def _latency_p99(self, st: dict) -> float | None:
        """Wake-up latency p99 over the last P99_WINDOW cycles, from the loop's ring in shared
        memory (computed here, at most twice a second)."""
        now = time.monotonic()
        t, v = self._p99
        if now - t < 0.5:
            return v
        n = self.link.ring
        ran = int(st["k"]) + 1 - int(st["missed"])  # cycles run so far: the ring's write position
        if n == 0 or ran <= 0:
            v = None
        else:
            m = min(ran, n, P99_WINDOW)
            idx = np.arange(ran - m, ran) % n
            v = round(float(np.percentile(self.link.latency[idx], 99)) / 1e3, 1)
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


# --- the two ends of the process boundary ---------------------------------------------------------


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
    server.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
