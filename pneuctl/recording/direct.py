"""The direct recorder: rows and events written in the calling thread.

For lockstep SIL (`pneuctl sim`, tests), where no deadline is at stake: the loop thread
writes a batch of rows when it fills and hands each event to the event log at once. The
real-time loop uses the background recorder instead, with the same interface:

    append(row) -> bool      copy one telemetry row in; False if it was dropped
    event(e)                 one event dict (with "t" and "event")
    rows_dropped, events_dropped, error
    records_rows             whether rows go anywhere (a telemetry file)
    flush()                  what is buffered to the file now
    close()                  write what is left, close the files; idempotent
"""

from __future__ import annotations

from pneuctl.recording.events import EventLog
from pneuctl.recording.telemetry import TelemetryWriter


class DirectRecorder:
    def __init__(self, writer: TelemetryWriter | None, events: EventLog | None):
        self.writer = writer
        self.events = events
        self.rows_dropped = 0
        self.events_dropped = 0
        self.error: str | None = None
        self.rows = 0

    def append(self, row: tuple) -> bool:
        w = self.writer
        if w is None:
            return True  # nothing is being recorded: nothing is lost
        if self.error is not None:
            self.rows_dropped += 1
            return False
        try:
            w.append(row)
        except OSError as e:
            self.error = f"{w.path}: {e.strerror or e}"
            self.rows_dropped += 1
            return False
        self.rows += 1
        return True

    @property
    def records_rows(self) -> bool:
        return self.writer is not None

    def flush(self) -> None:
        if self.writer is not None and self.error is None:
            try:
                self.writer.flush()
            except OSError as e:
                self.error = f"{self.writer.path}: {e.strerror or e}"

    def event(self, e: dict) -> None:
        if self.events is not None:
            self.events.batch([e])

    def close(self) -> None:
        try:
            if self.writer is not None:
                self.writer.close()
        except OSError as e:
            if self.error is None:
                self.error = f"{self.writer.path}: {e.strerror or e}"
        finally:
            if self.events is not None:
                self.events.close()
