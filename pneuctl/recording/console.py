"""Readable event lines on a console (a text stream, e.g. sys.stderr) from a thread of their own.

A console can block for ever: `pneuctl run ... | less` while nobody scrolls, or a pipe whose
reader stopped reading, makes `write` wait until the pipe has room. So console output gets
its own thread and its own bounded queue: a blocked console stops only itself. The loop's
`put` never waits; when the queue is full the event is dropped and counted (`dropped`).
A console that fails (a closed pipe: BrokenPipeError) sets `error`; later lines are counted
in `discarded` and not written. The console's trouble never becomes the recorder's `error`:
the recording is fine, the run need not stop.

Lines are rendered in this thread with the same structlog console renderer as EventLog's.
One event at a time: take, render, write, flush.
"""

from __future__ import annotations

import threading
from typing import IO, Iterable

from pneuctl.recording.events import ConsoleLines
from pneuctl.recording.spsc import BoundedQueue
from pneuctl.recording.threads import StopSignal, thread_scheduling


class ConsoleWriter:
    """A daemon thread writing event lines to `stream`, fed by `put` (loop thread, never waits)."""

    def __init__(self, stream: IO[str], capacity: int = 256, interval: float = 0.1,
                 priority: int = 0, cpus: Iterable[int] | None = None, name: str = "pneuctl-console"):
        self.stream = stream
        self.interval = float(interval)
        self._q = BoundedQueue(capacity)
        self.put = self._q.put  # the loop thread's entry: put(event dict) -> bool, never waits
        self.written = 0  # lines written and flushed (this thread only)
        self.discarded = 0  # events taken but not written because the console failed (this thread only)
        self.error: str | None = None  # the console's failure, one line (this thread, or close() on a timeout)
        self.notes: list[str] = []
        self._failed = False  # a write raised: later lines are discarded
        self._priority = int(priority)
        self._cpus = None if cpus is None else tuple(cpus)
        self._stop = StopSignal()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        """Events refused because the queue was full (counted by the loop thread)."""
        return self._q.dropped

    @property
    def pending(self) -> int:
        return len(self._q)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _name(self) -> str:
        return str(getattr(self.stream, "name", self.stream))

    def _run(self) -> None:
        self.notes = thread_scheduling(self._priority, self._cpus)
        lines = ConsoleLines()
        q, stop = self._q, self._stop
        while True:
            try:
                e = q.take()
            except IndexError:
                if stop.is_set():
                    return  # stopped and drained
                stop.wait(self.interval)
                continue
            if self._failed:
                self.discarded += 1
                continue
            try:
                text = lines.of(e)
            except Exception as ex:  # a malformed event is the caller's bug: show that, not nothing
                text = lines.line("unrenderable event", "error", repr=repr(e)[:500], error=f"{type(ex).__name__}: {ex}")
            try:
                self.stream.write(text + "\n")
                self.stream.flush()
                self.written += 1
            except Exception as ex:  # BrokenPipeError, a closed stream, ...: stop writing, keep draining
                self._failed = True
                self.discarded += 1
                if self.error is None:
                    self.error = f"console {self._name()}: {type(ex).__name__}: {ex}".replace("\n", " ")

    def close(self, timeout: float = 1.0) -> bool:
        """Write what is queued, then end the thread; False if it is still blocked in a write after `timeout`.

        A blocked thread is left behind (a daemon; it ends when its write returns or fails).
        The stream itself is not closed (it is not ours).
        """
        self._stop.set()
        self._thread.join(max(0.0, timeout))
        if self._thread.is_alive():
            if self.error is None:
                self.error = (f"console {self._name()}: still blocked in a write when the recorder closed; "
                              f"{len(self._q)} lines not shown")
            return False
        return True
