"""Run events through structlog: JSON lines into the recording, readable lines on the console.

Events reach here in batches from the loop (never from inside a cycle): start, state
transitions, faults, resets, overrun summaries, stop.

Two ways to write them, with the same structlog renderers (`JsonLines`, `ConsoleLines`):
`EventLog` writes in the caller's thread; the background recorder
(pneuctl.recording.recorder) renders and writes in its own threads, into an `EventFile`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import IO, Any, BinaryIO, Callable

from hal.boundedread import read_bounded
from hal.imports import without
from pneuctl.recording.telemetry import write_all


def _import_structlog_without_rich() -> Any:
    """structlog, without letting it import rich when nothing has imported rich yet.

    structlog.dev and structlog.tracebacks import rich (installed for `pneuctl watch`) only
    for rich's exception formatting, which these renderers never use (the console renderer
    then formats tracebacks plainly; lines without an exception are the same): a measurable
    share of every command's start-up (docs/design.md, "Start-up and exit"). rich imports
    normally afterwards for those who need it."""
    with without("rich"):
        import structlog
    return structlog


structlog = _import_structlog_without_rich()

WARNING_EVENTS = frozenset({"fault", "overruns"})


def level_of(event: dict) -> str:
    """The log level of a loop event: an explicit `level`, else warning for faults and overruns."""
    return event.get("level") or ("warning" if event.get("event") in WARNING_EVENTS else "info")


def json_processors() -> list:
    """What events.jsonl lines are made of: level, ISO wall time (UTC), JSON."""
    return [structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True, key="wall_time"),
            structlog.processors.JSONRenderer(default=str)]


def console_processors() -> list:
    """What console lines are made of: level, local time of day, structlog's plain console renderer."""
    return [structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="%H:%M:%S", key="timestamp"),
            structlog.dev.ConsoleRenderer(colors=False, pad_event_to=12)]


class _Lines:
    """Renders one event to one line (no newline) through a structlog processor chain."""

    def __init__(self, processors: list):
        self._logger = structlog.wrap_logger(structlog.ReturnLogger(), processors=processors).bind()

    def line(self, event: str, level: str = "info", **kw: Any) -> str:
        return getattr(self._logger, level)(event, **kw)

    def of(self, e: dict) -> str:
        """A loop event dict ({"t": .., "event": .., ...}, optionally "level"); `e` is not changed."""
        kw = dict(e)
        name = kw.pop("event")
        level = kw.pop("level", None) or level_of(e)
        return self.line(name, level, **kw)


class JsonLines(_Lines):
    def __init__(self) -> None:
        super().__init__(json_processors())


class ConsoleLines(_Lines):
    def __init__(self) -> None:
        super().__init__(console_processors())


class EventFile:
    """events.jsonl written in whole lines, one write per `write_lines`, by one thread.

    The default file is `open(path, "ab", buffering=0)` (appended to, like EventLog's);
    `opener(path)` replaces it with any binary file-like object.
    """

    def __init__(self, path: str | Path, opener: Callable[[Path], BinaryIO] | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = opener(self.path) if opener is not None else open(self.path, "ab", buffering=0)

    def write_lines(self, lines: list[str]) -> None:
        if lines:
            write_all(self._f, ("\n".join(lines) + "\n").encode())
            self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


class EventLog:
    def __init__(self, jsonl: str | Path | None = None, console: IO[str] | None = sys.stderr,
                 run_name: str = ""):
        self._file = open(jsonl, "a", buffering=1) if jsonl else None
        self._console = console
        self._json = structlog.wrap_logger(
            structlog.PrintLogger(self._file) if self._file else structlog.ReturnLogger(),
            processors=json_processors())
        self._pretty = structlog.wrap_logger(
            structlog.PrintLogger(console) if console else structlog.ReturnLogger(),
            processors=console_processors())
        self.run_name = run_name

    def log(self, event: str, level: str = "info", **kw: Any) -> None:
        for logger in (self._json, self._pretty):
            getattr(logger, level)(event, **kw)

    def batch(self, events: list[dict]) -> None:
        """Log a batch from the loop: each dict has t (loop time) and event."""
        for e in events:
            e = dict(e)
            name = e.pop("event")
            level = e.pop("level", None) or level_of({"event": name})
            self.log(name, level, **e)

    def close(self) -> None:
        if self._file:
            self._file.flush()
            self._file.close()
            self._file = None


MAX_EVENTS_BYTES = 64 << 20  # events are rate-limited: a day's run writes a few MB


def read_events(path: str | Path) -> list[dict]:
    """Events of a recording: every line that is a JSON object with an `event` name (a partly
    written last line, or a line damaged some other way, is skipped). UnreadableFile for a path
    that is not a readable events file (hal.boundedread)."""
    out: list[dict] = []
    p = Path(path)
    if p.is_dir():
        p = p / "events.jsonl"
    if not p.exists():
        return out
    data = read_bounded(p, "events file", MAX_EVENTS_BYTES)
    for line in data.decode("utf-8", errors="replace").splitlines():
        try:
            e = json.loads(line)
        except (ValueError, RecursionError):
            continue
        if isinstance(e, dict) and isinstance(e.get("event"), str):
            out.append(e)
    return out
