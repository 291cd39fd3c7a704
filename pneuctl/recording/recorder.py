"""The background recorder: the loop hands rows and events over without ever blocking on file or console I/O.

    loop thread (SCHED_FIFO)            writer thread (normal, daemon)     console thread (normal, daemon)
    rec.append(row)  -> RowRing         every `interval`: rows -> telemetry
    rec.event(e)     -> event queue     events -> events.jsonl
                     -> console queue                                      lines -> console stream
    rec.error        (poll in slack)    sets it on a write error

The loop thread only copies a row into the next slot of a preallocated ring (a numpy
structured array of the telemetry dtype) and advances a counter, or appends an event dict to
a bounded deque. Nothing it calls takes a lock or waits; a full ring or queue drops the row
or event and counts it (`rows_dropped`, `events_dropped`, `console_dropped`). Why the ring
is safe without a lock is in pneuctl.recording.spsc.

The writer thread wakes every `interval` (default 50 ms), writes the published rows as raw
bytes to the TelemetryWriter's file, one write per contiguous span of the ring (at most two),
then renders the queued events with the structlog JSON renderer EventLog uses and writes them
to events.jsonl in one write. The file format is unchanged, and crash-safe as before: a
`load()` of a file whose writer died drops a partial last row.

A write error (ENOSPC, EIO, a read-only file system, anything the file raises) is caught and
kept as `error`, one line naming the file and the error (`errors` keeps every file's); the
writer stops writing that file but keeps draining it, counting what it throws away
(`rows_discarded`, `events_discarded`), so the loop never blocks and never fills up. What was
written before the failure stays loadable. The loop polls `error` in its slack time and
stops the run in the safe state.

Console lines have their own thread and queue (pneuctl.recording.console): a console
whose pipe nobody reads blocks only that thread; telemetry and events.jsonl go on. A
console failure is `console_error`, not `error`.

GIL (docs/design.md, "Timing on our machines"): two more Python threads in the loop's process.
Each wake-up of the writer is a few attribute reads, one or two slices and one write per span
and per file (the writes release the GIL while the kernel copies straight from the ring's
memory, no tobytes copy); events, which need rendering in Python, are rare (transitions,
faults, summaries). Run the loop inside `switch_interval()` (pneuctl.recording.threads) so that
when a recorder thread does hold the GIL the loop gets it back within ~0.1 ms instead of
CPython's default 5 ms. Both threads set their own scheduling when they start
(`thread_scheduling`): SCHED_OTHER by default, whatever they inherited; `priority=1` makes them
SCHED_FIFO just above ordinary processes and far below the loop, which keeps a busy machine
from preempting them while they hold the GIL (priority inversion; pneuctl.recording.threads
explains, scripts/bench_recorder.py measures).

Counters are exact; each has one writing thread. After `close()` (all threads done):

    rows_appended   == rows_written + rows_dropped + rows_discarded + rows_pending
    events_appended == events_written + events_dropped + events_discarded + events_pending
    events_appended == console_written + console_dropped + console_discarded + console_pending
    (the pending ones: 0 unless appended after close or close timed out; the console line
    whose write is blocked at that moment counts as none of them)

(with an events file, resp. a console; events_dropped and console_dropped count separately:
a full console queue does not cost events.jsonl anything.)

`rows_written` counts rows whose write (and flush) returned; after a write error the file
may hold a few more whole rows than that (part of the failed write). It is a lower bound of
what `load()` returns.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import IO, Any, Iterable

from pneuctl.recording.console import ConsoleWriter
from pneuctl.recording.events import EventFile, JsonLines
from pneuctl.recording.spsc import BoundedQueue, RowRing
from pneuctl.recording.telemetry import TelemetryWriter
from pneuctl.recording.threads import LOOP_SWITCH_INTERVAL, StopSignal, switch_interval, thread_scheduling

__all__ = ["DEFAULT_CAPACITY", "LOOP_SWITCH_INTERVAL", "Recorder", "switch_interval"]

DEFAULT_CAPACITY = 10_000  # rows: 4 s at 2.5 kHz (~3.5 MB with the SIL channels)


def _one_line(what: str, path: Any, e: BaseException) -> str:
    return f"{what} {path}: {type(e).__name__}: {e}".replace("\n", " ")


class Recorder:
    """Telemetry rows, events.jsonl and console lines written by background threads; see the module docstring.

    telemetry:  a TelemetryWriter (header already written), or None (no telemetry file: rows are dropped)
    events:     an EventFile, a path for one, or None
    console:    a text stream for readable event lines (e.g. sys.stderr), or None
    capacity:   ring size in rows; event_capacity, console_capacity: queue sizes in events
    interval:   writer wake-up period, s; console_interval: how often an idle console thread looks
    priority:   the background threads' scheduling: 0 SCHED_OTHER (whatever they inherit), > 0 SCHED_FIFO
                at that priority (keep it far below the loop's; 1 is enough)
    cpus:       CPU affinity for the background threads (None: inherited)
    """

    def __init__(self, telemetry: TelemetryWriter | None = None, events: EventFile | str | Path | None = None,
                 console: IO[str] | None = None, *, capacity: int = DEFAULT_CAPACITY, event_capacity: int = 4096,
                 console_capacity: int = 256, interval: float = 0.05, console_interval: float = 0.1,
                 priority: int = 0, cpus: Iterable[int] | None = None, name: str = "pneuctl-recorder"):
        self.telemetry = telemetry
        self.events_file = EventFile(events) if isinstance(events, (str, Path)) else events
        self.interval = float(interval)
        self._ring = RowRing(telemetry.dtype, capacity) if telemetry is not None else None
        self._events = BoundedQueue(event_capacity) if self.events_file is not None else None
        self._no_rows_dropped = 0  # rows appended without a telemetry file (loop thread only)
        self._events_in = 0  # events handed to event() (loop thread only)
        # writer-thread counters and state
        self.rows_written = 0
        self.rows_discarded = 0
        self.events_written = 0
        self.events_discarded = 0
        self.errors: list[str] = []  # one line per failed file (or a close timeout), first first
        self.error: str | None = None  # errors[0]; the loop polls this
        self.notes: list[str] = []  # scheduling changes the threads made for themselves
        self._err_lock = threading.Lock()  # error is set by the writer thread, or by close() on a timeout
        self._tel_ok = telemetry is not None
        self._events_ok = self.events_file is not None
        self._priority = int(priority)
        self._cpus = None if cpus is None else tuple(cpus)
        self._stop = StopSignal()
        self._closed = False
        self.console = (ConsoleWriter(console, console_capacity, console_interval, self._priority, self._cpus,
                                      name + "-console")
                        if console is not None else None)
        # the loop thread's entry points, bound once (no extra Python frame per row)
        self.append = self._ring.put if self._ring is not None else self._append_nowhere
        self._thread = threading.Thread(target=self._run, name=name + "-writer", daemon=True)
        self._thread.start()

    # -- loop thread ------------------------------------------------------------------------

    # append(row: tuple) -> bool: copy one telemetry row into the ring; False when the ring was
    # full (dropped, counted). Never waits. It is RowRing.put itself, bound in __init__.

    def _append_nowhere(self, row: tuple) -> bool:
        self._no_rows_dropped += 1
        return False

    def event(self, e: dict) -> None:
        """Queue one event dict ({"t":.., "event":.., ...}; optional "level") for events.jsonl and the console.

        Never waits; a full queue drops it (counted). The dict is the recorder's from now on: do not change it.
        """
        self._events_in += 1
        if self._events is not None:
            self._events.put(e)
        if self.console is not None:
            self.console.put(e)

    def events(self, batch: list[dict]) -> None:
        """`event` for each dict of a batch (fits ControlLoop's on_events)."""
        for e in batch:
            self.event(e)

    def log(self, event: str, level: str = "info", **kw: Any) -> None:
        """EventLog.log's signature: one event from outside the loop (same single producer: one thread at a time)."""
        e = {"event": event, "level": level}
        e.update(kw)
        self.event(e)

    def flush(self) -> None:
        """Nothing to do: the writer thread writes every `interval`, close() drains. (ControlLoop calls it.)"""

    @property
    def records_rows(self) -> bool:
        """Whether rows go anywhere (a telemetry file); the loop skips building rows otherwise."""
        return self.telemetry is not None

    # -- counters ---------------------------------------------------------------------------

    @property
    def capacity(self) -> int:
        """Ring size in rows (0 without a telemetry file)."""
        return self._ring.capacity if self._ring is not None else 0

    @property
    def rows_dropped(self) -> int:
        """Rows the loop could not hand over: the ring was full (or there is no telemetry file)."""
        return (self._ring.dropped if self._ring is not None else 0) + self._no_rows_dropped

    @property
    def rows_appended(self) -> int:
        return (self._ring.head if self._ring is not None else 0) + self.rows_dropped

    @property
    def rows_pending(self) -> int:
        """Rows in the ring, not yet written."""
        return self._ring.used if self._ring is not None else 0

    @property
    def events_dropped(self) -> int:
        return self._events.dropped if self._events is not None else 0

    @property
    def events_pending(self) -> int:
        return len(self._events) if self._events is not None else 0

    @property
    def events_appended(self) -> int:
        """Events handed to event() / events() / log()."""
        return self._events_in

    @property
    def console_dropped(self) -> int:
        return self.console.dropped if self.console is not None else 0

    @property
    def console_written(self) -> int:
        return self.console.written if self.console is not None else 0

    @property
    def console_discarded(self) -> int:
        return self.console.discarded if self.console is not None else 0

    @property
    def console_pending(self) -> int:
        return self.console.pending if self.console is not None else 0

    @property
    def console_error(self) -> str | None:
        return self.console.error if self.console is not None else None

    def counters(self) -> dict[str, Any]:
        """A snapshot of every counter and the errors (e.g. for summary.json)."""
        return {k: getattr(self, k) for k in (
            "rows_appended", "rows_written", "rows_dropped", "rows_discarded", "rows_pending",
            "events_appended", "events_written", "events_dropped", "events_discarded", "events_pending",
            "console_written", "console_dropped", "console_discarded", "console_pending", "error", "console_error")}

    # -- writer thread ----------------------------------------------------------------------

    def _fail(self, msg: str) -> None:
        with self._err_lock:
            self.errors.append(msg)
            if self.error is None:
                self.error = msg

    def _run(self) -> None:
        self.notes = thread_scheduling(self._priority, self._cpus)
        render = JsonLines()
        broken = False
        try:
            while True:
                stopping = self._stop.wait(self.interval)
                if not broken:
                    try:
                        self._drain(render)  # after close(): everything published before it
                        if stopping:
                            self._write_losses(render)
                    except Exception as e:  # a bug here: say so once and stop writing; the loop keeps
                        broken = True  # appending until the ring is full, then drops (counted)
                        self._tel_ok = self._events_ok = False
                        self._fail(_one_line("recorder", "writer thread", e))
                if stopping:
                    break
        finally:
            self._close_files()

    def _drain(self, render: JsonLines) -> None:
        ring = self._ring
        if ring is not None:
            head, spans = ring.pending()
            if spans:
                n = head - ring.tail
                if self._tel_ok:
                    tel = self.telemetry
                    try:
                        for span in spans:  # one write per contiguous span, straight from the ring's memory
                            tel.write_rows(span)
                        tel.flush()
                        self.rows_written += n
                    except Exception as e:
                        self._tel_ok = False
                        self.rows_discarded += n
                        self._fail(_one_line("telemetry", tel.path, e))
                else:
                    self.rows_discarded += n
                ring.release(head)
        q = self._events
        if q is not None and len(q):
            batch = [q.take() for _ in range(len(q))]
            if not self._events_ok:
                self.events_discarded += len(batch)
                return
            lines = []
            for e in batch:
                try:
                    lines.append(render.of(e))
                except Exception as ex:  # a malformed event is a bug in the caller; keep a trace of it
                    lines.append(render.line("unrenderable event", "error", repr=repr(e)[:500],
                                             error=f"{type(ex).__name__}: {ex}"))
            try:
                self.events_file.write_lines(lines)
                self.events_written += len(batch)
            except Exception as e:
                self._events_ok = False
                self.events_discarded += len(batch)
                self._fail(_one_line("events", self.events_file.path, e))

    def _write_losses(self, render: JsonLines) -> None:
        """At close, if anything was lost, say so in events.jsonl (the recording tells how many rows are missing).

        This line is the recorder's own: it is not counted in events_written.
        """
        lost = {k: getattr(self, k) for k in ("rows_dropped", "rows_discarded", "events_dropped", "console_dropped")}
        if not any(lost.values()) or not self._events_ok:
            return
        try:
            self.events_file.write_lines([render.line("recording losses", "warning", rows_written=self.rows_written,
                                                      error=self.error, **lost)])
        except Exception as e:
            self._events_ok = False
            self._fail(_one_line("events", self.events_file.path, e))

    def _close_files(self) -> None:
        for what, f in (("telemetry", self.telemetry), ("events", self.events_file)):
            if f is None:
                continue
            try:
                f.close()
            except Exception as e:
                ok = self._tel_ok if what == "telemetry" else self._events_ok
                if ok:  # a file that already failed has said so
                    self._fail(_one_line(what, f.path, e))

    # -- end --------------------------------------------------------------------------------

    def close(self, timeout: float = 5.0) -> bool:
        """Drain the ring and the queues into the files, close them, end the threads. Idempotent.

        Call it after the loop stopped appending (from the loop's thread or after it). Returns
        True when the writer thread finished: everything appended is written (or counted as
        dropped / discarded) and the files are closed. False when a write was still blocked
        after `timeout` s: `error` says so, and the writer thread finishes and closes the files
        on its own if that write ever returns. A console still blocked after the rest of the
        timeout is left behind (a daemon thread; `console_error` says so) and does not make
        this False. Counters stay readable.
        """
        deadline = time.monotonic() + max(0.0, timeout)
        self._stop.set()
        self._thread.join(max(0.0, deadline - time.monotonic()))
        done = not self._thread.is_alive()
        if self.console is not None:
            self.console.close(max(0.0, deadline - time.monotonic()))
        if not done and not self._closed:
            self._fail(f"recorder: a write was still blocked {timeout:g} s after close "
                       f"(telemetry {self.telemetry.path if self.telemetry else '-'}, "
                       f"events {self.events_file.path if self.events_file else '-'}); "
                       f"{self.rows_pending} rows and {self.events_pending} events not written yet")
        self._closed = True
        return done

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
