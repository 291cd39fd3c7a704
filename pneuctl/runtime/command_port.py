"""The command port: validated commands from any thread into the loop, at a cycle boundary.

ros2_control's `RealtimeBuffer` pattern: a non-real-time thread (a scenario hook, the
operator server) fills a single slot, latest wins, and the loop takes it at the start of a
cycle without blocking or allocating. There is one slot per kind of command (estop,
stop, reset, mode, impedance, torque, position, trajectory), the way ros2_control keeps one
buffer per command interface, so a torque change does not overwrite a stiffness change submitted in the same
cycle; within a kind the newer request supersedes the older one, which gets a reply saying so.

Each request carries an id; the loop answers every request it takes with a `Reply` (ok, the
cycle at which it took effect, or why it was refused) into a bounded reply queue, and into the
sender's own queue when the request names one (`reply_to`): a sender in the loop's thread (the
operator link) reads its answers there instead of searching the shared queue every cycle.

Why this is safe without a lock on the loop side: each slot is a `collections.deque` with
maxlen 1, whose `append` and `popleft` are atomic under the GIL. A writer supersedes by
`popleft` then `append` under the writers' lock (writers never contend with the loop for
it): if its `popleft` got the old request, the loop can no longer take that one, so the
"superseded" reply is exact. The loop first clears the `pending` flag, then scans the
slots; a request submitted after the clear sets the flag again and is taken next cycle, so
none is ever left behind.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import deque
from dataclasses import dataclass

from pneuctl import commands

# the order the loop applies them in, when several arrive in one cycle: an estop before
# anything else, then the end of the run, then a reset, then the mode, then the set points
KINDS: tuple[type, ...] = (commands.EStop, commands.Stop, commands.Reset, commands.SetMode, commands.SetImpedance,
                           commands.SetTorque, commands.SetPosition, commands.SetTrajectory)


@dataclass(frozen=True, slots=True)
class Request:
    id: int | str
    command: commands.Command
    text: str = ""  # the command as a person wrote it, for the event log
    source: str = ""  # who sent it: "scenario", "config", "uid 1000 pid 4242", ...
    audit: dict | None = None  # more fields for the command's event (the operator's uid, gid, pid)
    logged: bool = False  # True: the sender writes the command's event itself (the operator server, with the reply)
    reply_to: deque[Reply] | None = None  # the sender's own queue: its reply is appended there too


@dataclass(frozen=True, slots=True)
class Reply:
    id: int | str
    ok: bool
    cycle: int | None  # the cycle at which it took effect (or was refused); None if never taken
    message: str = ""


class CommandPort:
    def __init__(self, reply_capacity: int = 256):
        self._slots: dict[type, deque[Request]] = {k: deque(maxlen=1) for k in KINDS}
        self._order = tuple(self._slots[k] for k in KINDS)
        self.pending = False
        self._writers = threading.Lock()
        self._ids = itertools.count(1)
        self.replies: deque[Reply] = deque(maxlen=reply_capacity)
        self.replies_dropped = 0  # replies pushed out of a full reply queue

    def next_id(self) -> int:
        return next(self._ids)

    # --- any thread ------------------------------------------------------------------------
    def submit(self, request: Request) -> None:
        """Put a validated command into its slot (never blocks the loop)."""
        slot = self._slots.get(type(request.command))
        if slot is None:
            raise TypeError(f"no command port slot for {type(request.command).__name__}")
        with self._writers:
            try:
                old = slot.popleft()
            except IndexError:
                old = None
            slot.append(request)
            self.pending = True
        if old is not None:
            self._answer(old, Reply(old.id, False, None, f"superseded by request {request.id} before the loop took it"))

    def wait_reply(self, request_id: int | str, timeout: float, poll: float = 0.001) -> Reply | None:
        """Wait (a non-real-time caller) until the loop answered `request_id`, or timeout.

        Polls: a condition variable would make the loop take a lock to notify, and the loop
        must never wait for a lock a client thread holds."""
        end = time.monotonic() + timeout
        while True:
            r = self._find(request_id)
            if r is not None or time.monotonic() >= end:
                return r
            time.sleep(poll)

    def _find(self, request_id: int | str) -> Reply | None:
        for r in reversed(tuple(self.replies)):  # tuple(): one C call, atomic against the loop's append
            if r.id == request_id:
                return r
        return None

    # --- the loop ------------------------------------------------------------------------------
    def take(self) -> Request | None:
        """The next request, in KINDS order; None when no slot holds one. Call while it returns
        requests, after clearing `pending` (see the module docstring)."""
        for slot in self._order:
            if slot:
                try:
                    return slot.popleft()
                except IndexError:  # a writer superseded it just now; its successor is pending
                    continue
        return None

    def reply(self, request: Request, reply: Reply) -> None:
        """Answer a taken request (the loop; appending to a deque never blocks)."""
        self._answer(request, reply)

    def _answer(self, request: Request, reply: Reply) -> None:
        if len(self.replies) == self.replies.maxlen:
            self.replies_dropped += 1
        self.replies.append(reply)
        if request.reply_to is not None:  # the sender reads its own answers: no scan of all replies
            request.reply_to.append(reply)
