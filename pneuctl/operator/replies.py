"""What a client accepts from a loop's operator socket: each reply kind's fields and their types.

The client prints and draws what the server sends, so a reply that does not have the shape
pneuctl.operator.server sends (a field missing, of another type, a number that is not finite,
a string longer than any the server writes, events that are not objects) is a `BadReply`:
one line naming the field, its value (cut) and what was expected, never a traceback from the
code that would have formatted it. Fields the client does not know are let through (a newer
server may add some). Strings a person will see lose their control characters (`printable`):
a terminal must not take a reply's bytes for escape sequences.
"""

from __future__ import annotations

import math
from typing import Any

MAX_TEXT = 2000  # characters of one string field (the server's longest, a fault text, is 400 bytes)
MAX_EVENTS = 100  # events in one status (the server sends 10)


class BadReply(ValueError):
    """A reply that is not what a loop sends: one line."""


NUM, OPT_NUM, INT, BOOL, TEXT, OPT_TEXT = "a finite number", "a finite number or null", "an integer", \
    "true or false", "a string", "a string or null"

STATUS = {
    "cycle": INT, "t": NUM, "state": TEXT, "fault": OPT_TEXT, "mode": TEXT, "q": OPT_NUM, "q_d": OPT_NUM,
    "q_d2": OPT_NUM, "tau_ext_hat": OPT_NUM, "tau_d_f": OPT_NUM, "tau_d": OPT_NUM, "rho": OPT_NUM,
    "tank_energy": OPT_NUM, "tank_lower": NUM, "tank_upper": NUM, "pid_enabled": BOOL, "stiffness": OPT_NUM,
    "damping": OPT_NUM, "u1": OPT_NUM, "u2": OPT_NUM, "missed": INT, "overruns": INT, "running": BOOL,
    "latency_p99_us": OPT_NUM, "uptime_s": NUM, "recording": OPT_TEXT, "pid": INT, "period_ms": NUM,
    "clients": INT,
}
COMMAND = {"ok": BOOL, "cycle": "an integer or null"}


def _cut(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:40] + f"... ({len(r)} characters)"


def _fits(v: Any, kind: str) -> bool:
    if v is None:
        return kind in (OPT_NUM, OPT_TEXT, "an integer or null")
    if isinstance(v, bool):
        return kind == BOOL
    if kind in (NUM, OPT_NUM):
        return isinstance(v, (int, float)) and math.isfinite(v)
    if kind in (INT, "an integer or null"):
        return isinstance(v, int)
    if kind in (TEXT, OPT_TEXT):
        return isinstance(v, str) and len(v) <= MAX_TEXT
    return False


def _check(obj: dict, fields: dict[str, str], where: str) -> None:
    for name, kind in fields.items():
        if name not in obj:
            raise BadReply(f"{where} has no {name!r} ({kind} expected)")
        if not _fits(obj[name], kind):
            raise BadReply(f"{where}.{name} is {_cut(obj[name])}; {kind} expected")


def status(reply: dict) -> dict:
    """The status of a `status` reply that was ok, checked; BadReply otherwise."""
    st = reply.get("status")
    if not isinstance(st, dict):
        raise BadReply(f"a status reply whose status is {_cut(st)}; an object expected")
    _check(st, STATUS, "status")
    events = st.get("events", [])
    if not isinstance(events, list) or len(events) > MAX_EVENTS:
        raise BadReply(f"status.events is {_cut(events)}; a list of at most {MAX_EVENTS} objects expected")
    for i, e in enumerate(events):
        if not isinstance(e, dict):
            raise BadReply(f"status.events[{i}] is {_cut(e)}; an object expected")
        if "t" in e and not _fits(e["t"], OPT_NUM):
            raise BadReply(f"status.events[{i}].t is {_cut(e['t'])}; {OPT_NUM} expected")
        if not _fits(e.get("event"), TEXT):
            raise BadReply(f"status.events[{i}].event is {_cut(e.get('event'))}; {TEXT} expected")
    return st


def command(reply: dict) -> dict:
    """A command's reply, checked: ok, the cycle, and the message (ok) or the error (not)."""
    _check(reply, COMMAND, "the reply")
    text = "message" if reply["ok"] else "error"
    if not _fits(reply.get(text), TEXT):
        raise BadReply(f"the reply's {text} is {_cut(reply.get(text))}; {TEXT} expected")
    return reply


def refusal(reply: dict) -> str:
    """The reason of a refusal (ok false), or BadReply."""
    why = reply.get("error")
    if not _fits(why, TEXT):
        raise BadReply(f"a refusal whose error is {_cut(why)}; {TEXT} expected")
    return printable(why)


def printable(text: Any, limit: int = MAX_TEXT) -> str:
    """A string for a terminal: control characters escaped, at most `limit` characters."""
    s = str(text)
    if any(ord(ch) < 32 or 127 <= ord(ch) < 160 for ch in s):
        s = "".join(repr(ch)[1:-1] if ord(ch) < 32 or 127 <= ord(ch) < 160 else ch for ch in s)
    return s if len(s) <= limit else s[:limit] + "..."
