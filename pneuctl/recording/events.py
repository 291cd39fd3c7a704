"""Run events through structlog: JSON lines into the recording, readable lines on the console.

Events reach here in batches from the loop (never from inside a cycle): start, state
transitions, faults, resets, overrun summaries, stop.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import IO, Any

import structlog


class EventLog:
    def __init__(self, jsonl: str | Path | None = None, console: IO[str] | None = sys.stderr,
                 run_name: str = ""):
        self._file = open(jsonl, "a", buffering=1) if jsonl else None
        self._console = console
        level = structlog.processors.add_log_level
        self._json = structlog.wrap_logger(
            structlog.PrintLogger(self._file) if self._file else structlog.ReturnLogger(),
            processors=[level, structlog.processors.TimeStamper(fmt="iso", utc=True, key="wall_time"),
                        structlog.processors.JSONRenderer(default=str)])
        self._pretty = structlog.wrap_logger(
            structlog.PrintLogger(console) if console else structlog.ReturnLogger(),
            processors=[level, structlog.processors.TimeStamper(fmt="%H:%M:%S", key="timestamp"),
                        structlog.dev.ConsoleRenderer(colors=False, pad_event_to=12)])
        self.run_name = run_name

    def log(self, event: str, level: str = "info", **kw: Any) -> None:
        for logger in (self._json, self._pretty):
            getattr(logger, level)(event, **kw)

    def batch(self, events: list[dict]) -> None:
        """Log a batch from the loop: each dict has t (loop time) and event."""
        for e in events:
            e = dict(e)
            name = e.pop("event")
            level = e.pop("level", None) or ("warning" if name in ("fault", "overruns") else "info")
            self.log(name, level, **e)

    def close(self) -> None:
        if self._file:
            self._file.flush()
            self._file.close()
            self._file = None


def read_events(path: str | Path) -> list[dict]:
    """Events of a recording (a partly written last line is skipped)."""
    out = []
    p = Path(path)
    if p.is_dir():
        p = p / "events.jsonl"
    if not p.exists():
        return out
    for line in p.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
