"""The audit trail: the server's own lines in the run's events.jsonl, and accepted commands on
the run's console.

Every command the server handles, accepted or refused (by the server: malformed JSON,
unknown, out of range, observe-only, superseded in its slot; or by the loop), is a `command`
event with the peer's uid, gid and pid, the command, `accepted`, the message and the cycle;
refused connections (the first five of a uid one by one, then summed, at most one event a
second), evictions from a full table, clients closed for not reading their replies, over-long
lines and rate-limit refusals (summed per client, at most one event a second) are `operator
refused` events. The server appends whole lines to the file
the loop's recorder appends to (O_APPEND: each write lands whole at the end), in the
recorder's JSON format. The loop itself writes no event for an operator's command, so the
operator's traffic costs the loop's process no rendering.
"""

from __future__ import annotations

import os
import sys
from typing import Any

from pneuctl.operator.server.access import Peer
from pneuctl.recording.console import ConsoleWriter
from pneuctl.recording.events import JsonLines


def entry(event: str, peer: Peer, t: float | None, **kw: Any) -> dict:
    """An audit event of `peer`'s at the loop's time `t` (None: the loop has not published one)."""
    e: dict = {"t": round(t, 6) if t is not None else None, "event": event, "uid": peer.uid, "gid": peer.gid,
               "pid": peer.pid, "source": f"operator uid {peer.uid} pid {peer.pid}"}
    e.update(kw)
    return e


class AuditTrail:
    """Appends to `events` (a run's events.jsonl: its path, or a descriptor opened O_APPEND that
    this then owns, as the server's process gets it; None: no recording) and, with `console`,
    puts accepted commands on the console."""

    def __init__(self, events: str | int | None, console: bool = True):
        if isinstance(events, int):
            self.fd: int | None = events
        else:
            self.fd = os.open(events, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o644) \
                if events else None
        self.json = JsonLines()
        # accepted commands on the run's console, from a thread of its own with a bounded queue:
        # a console nobody reads (`pneuctl run | less`) must not stop the server (an estop!)
        self.console = ConsoleWriter(sys.stderr, name="pneuctl-operator-console") if console else None

    def write(self, e: dict, console: bool = False) -> None:
        if self.fd is not None:
            try:
                os.write(self.fd, (self.json.of(e) + "\n").encode())
            except OSError as err:  # a full disk: the loop's recorder reports it and stops the run
                print(f"pneuctl operator: events.jsonl: {err.strerror or err}", file=sys.stderr)
                os.close(self.fd)
                self.fd = None
        if console and self.console is not None:
            self.console.put(e)  # never waits: a full queue drops the line

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
        if self.console is not None:
            self.console.close(timeout=0.5)
