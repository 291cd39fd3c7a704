"""Telemetry: one row per cycle, columns fixed at start, raw binary that survives a crash.

File layout (docs/design.md, "Telemetry file format"):

    b"PNEUTLM1" | uint64 LE header length | header (JSON) | padding to 8 bytes | rows ...

The header holds the channel names, dtypes, units, descriptions and sources (which value of
the runtime each channel records; pneuctl.runtime.channels declares them), the state names, the
resolved config, the package version and the start time. Rows are a numpy structured
array written as raw bytes in batches; a reader ignores a partial last row, so a crash
loses at most the batch in flight. `load(path)` returns {channel: array}.
"""

from __future__ import annotations

import json
import math
import os
import struct
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterable

import numpy as np

from hal.boundedread import UnreadableFile, opened, read_prefix

MAGIC = b"PNEUTLM1"
FILE_NAME = "telemetry"


@dataclass(frozen=True)
class Channel:
    """One column of a recording. `source` says where its value comes from (an attribute path
    of the runtime's objects, see pneuctl.runtime.channels); it is kept in the header."""

    name: str
    unit: str
    description: str
    dtype: str = "f8"
    source: str = ""


def dtype_of(channels: Iterable[Channel]) -> np.dtype:
    return np.dtype([(c.name, "<" + c.dtype) for c in channels])


_STRUCT_CODE = {"f8": "d", "f4": "f", "i1": "b", "i2": "h", "i4": "i", "i8": "q", "u1": "B", "u2": "H", "u4": "I",
                "u8": "Q", "b1": "?"}


class RowPacker:
    """Copies a row tuple into slot i of a structured array of `dtype`, byte for byte what
    `array[i] = row` writes.

    `struct.pack_into` straight into the array's memory is cheaper per row than numpy's tuple
    assignment (docs/design.md, "Telemetry channels"). A value struct refuses (a float in an
    integer channel, an integer out of its channel's range, a numpy scalar without
    __index__) falls back to numpy's assignment, so every row numpy would take is still
    taken, with numpy's conversion.
    """

    def __init__(self, array: np.ndarray):
        dt = array.dtype
        codes = []
        offset = 0
        for name in dt.names or ():
            f, off = dt.fields[name][:2]
            if off != offset or f.str[1:] not in _STRUCT_CODE or f.str[0] not in "<|":
                raise TypeError(f"no struct layout for field {name} ({f.str} at {off})")
            codes.append(_STRUCT_CODE[f.str[1:]])
            offset += f.itemsize
        st = struct.Struct("<" + "".join(codes))
        if st.size != dt.itemsize or array.ndim != 1 or not array.flags.c_contiguous:
            raise TypeError(f"no struct layout for {dt}")
        self._array = array
        self._bytes = array.view(np.uint8)
        self._pack = st.pack_into
        self._size = st.size

    def put(self, i: int, row: tuple) -> None:
        try:
            self._pack(self._bytes, i * self._size, *row)
        except (struct.error, TypeError):
            self._array[i] = row


class TelemetryWriter:
    """Appends rows to a telemetry file in batches.

    `append(row)` only copies a tuple into a preallocated buffer; every `batch` rows the
    filled part goes to the file in one write (`write_rows`). The default file is unbuffered
    (`buffering=0`): one `write_rows` is one write system call straight to the OS, so what a
    write returned is in the file even if the process dies, and a write error surfaces at
    that write, not at a later flush or close. `opener(path)` replaces the default
    `open(path, "wb", buffering=0)` with any binary file-like object (tests use it for slow
    and full file systems); a short write is continued, so a raw file object is fine.

    The background recorder (pneuctl.recording.recorder) uses only `write_rows`, `flush`
    and `close`, from its writer thread; it never calls `append`.
    """

    def __init__(self, path: str | os.PathLike, channels: Iterable[Channel], meta: dict[str, Any],
                 batch: int = 250, opener: Callable[[Path], BinaryIO] | None = None):
        self.channels = tuple(channels)
        self.dtype = dtype_of(self.channels)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        header = dict(meta)
        header.update({
            "format": "pneuctl-telemetry",
            "format_version": 1,
            "channels": [{"name": c.name, "dtype": "<" + c.dtype, "unit": c.unit, "description": c.description,
                          "source": c.source} for c in self.channels],
            "created": header.get("created", time.strftime("%Y-%m-%dT%H:%M:%S%z")),
        })
        blob = json.dumps(header, default=_json_default).encode()
        pad = (-(len(MAGIC) + 8 + len(blob))) % 8
        self._f = opener(self.path) if opener is not None else open(self.path, "wb", buffering=0)
        write_all(self._f, MAGIC + len(blob + b" " * pad).to_bytes(8, "little") + blob + b" " * pad)
        self._f.flush()
        self.buf = np.zeros(batch, dtype=self.dtype)
        self._put = RowPacker(self.buf).put
        self.n = 0
        self.rows = 0  # rows handed to the file by a write that returned

    def append(self, row: tuple) -> bool:
        """Copy one row in; True when this filled the batch and it went to the file."""
        self._put(self.n, row)
        self.n += 1
        if self.n == len(self.buf):
            self.flush()
            return True
        return False

    def write_rows(self, rows: np.ndarray) -> None:
        """Write rows (a contiguous array of this file's dtype) as raw bytes in one write."""
        if rows.dtype != self.dtype:
            raise TypeError(f"{self.path}: rows of dtype {rows.dtype}, the file has {self.dtype}")
        write_all(self._f, memoryview(rows.view(np.uint8)))
        self.rows += len(rows)

    def flush(self) -> None:
        if self.n:
            self.write_rows(self.buf[: self.n])
            self.n = 0
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            try:
                self.flush()
            finally:
                self._f.close()

    def __enter__(self) -> "TelemetryWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def write_all(f: BinaryIO, data: bytes | memoryview) -> None:
    """f.write(data), continued after a short write (a raw file may write less than asked)."""
    view = memoryview(data)
    while True:
        n = f.write(view)
        if n is None:
            raise BlockingIOError(f"{getattr(f, 'name', f)}: non-blocking file is not supported")
        if n >= len(view):
            return
        view = view[n:]


def _json_default(o: Any) -> Any:
    if hasattr(o, "model_dump"):
        return o.model_dump(mode="json")
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


class Telemetry(dict):
    """{channel name: numpy array}, all of one length; `.meta` is the file header."""

    meta: dict[str, Any]
    ignored_bytes: int = 0  # of a partial last row, left out

    @property
    def state_names(self) -> dict[int, str]:
        return {int(k): v for k, v in self.meta.get("state_names", {}).items()}

    def units(self) -> dict[str, str]:
        return {c["name"]: c.get("unit", "") for c in self.meta["channels"]}

    def cycles(self) -> Telemetry:
        """The rows of control cycles only: without the last row a run records on its exit path
        (state STOPPED: the safe command the driver got), which is not a cycle of the loop."""
        stopped = [int(k) for k, v in self.meta.get("state_names", {}).items() if v == "STOPPED"]
        if not stopped or "state" not in self:
            return self
        keep = self["state"] != stopped[0]
        out = Telemetry({k: v[keep] for k, v in self.items()})
        out.meta = self.meta
        out.ignored_bytes = self.ignored_bytes
        return out


class TelemetryFormatError(ValueError):
    """A file that is not a readable recording (one line, without the path: callers add it)."""


MAX_HEADER = 16 << 20  # bytes: a header holds a config and the channel list, never megabytes
MAX_CHANNELS = 4096  # a recording has about 60
FORMAT_VERSION = 1
DTYPES = frozenset(order + code for code in _STRUCT_CODE for order in ("<", "|"))  # what RowPacker writes
KIND = "telemetry file"


def read_header(path: str | os.PathLike) -> tuple[dict[str, Any], int]:
    """The header of a telemetry file (or recording directory) and the offset of its rows.
    TelemetryFormatError when the file is not a recording; every size is checked against the
    file before anything is read or allocated."""
    with _opened(path) as (f, size):
        return _header(f, size)


@contextmanager
def _opened(path: str | os.PathLike) -> Iterator[tuple[BinaryIO, int]]:
    p = resolve(path)
    try:
        with opened(p, KIND) as (f, size):
            yield f, size
    except UnreadableFile as e:
        if p != Path(path) and str(e) == "file not found":
            raise TelemetryFormatError(f"a directory without a {FILE_NAME} file: not a recording") from None
        raise TelemetryFormatError(str(e)) from None


def _header(f: BinaryIO, size: int) -> tuple[dict[str, Any], int]:
    try:
        head = read_prefix(f, 16)
    except UnreadableFile as e:
        raise TelemetryFormatError(str(e)) from None
    if head[:7] == MAGIC[:7] and len(head) >= 8 and head[:8] != MAGIC:
        raise TelemetryFormatError(f"a pneuctl telemetry file of another format ({_shown(head[:8])}); this pneuctl "
                                   f"reads {MAGIC.decode()}")
    if len(head) < 16 or head[:8] != MAGIC:
        if len(head) < 16 and head == MAGIC[:len(head)]:
            raise TelemetryFormatError(f"telemetry file is truncated ({len(head)} bytes, not even its header)")
        raise TelemetryFormatError("not a pneuctl telemetry file")
    n = int.from_bytes(head[8:16], "little")
    if n > min(size - 16, MAX_HEADER):
        raise TelemetryFormatError(f"telemetry header is truncated or corrupt (it claims {n} bytes, the file "
                                   f"holds {size} bytes)")
    if (16 + n) % 8:
        raise TelemetryFormatError(f"telemetry header is corrupt (its length {n} does not end on 8 bytes, as the "
                                   f"writer pads it)")
    try:
        blob = read_prefix(f, n)
    except UnreadableFile as e:
        raise TelemetryFormatError(str(e)) from None
    if len(blob) < n:
        raise TelemetryFormatError(f"telemetry header is truncated (the file ended after {16 + len(blob)} bytes)")
    try:
        meta = json.loads(blob.decode("utf-8"))
    except (ValueError, RecursionError) as e:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise TelemetryFormatError(f"telemetry header is corrupt ({type(e).__name__}: {_cut(str(e))})") from None
    problem = header_problem(meta)
    if problem:
        raise TelemetryFormatError(f"telemetry header is corrupt ({problem})")
    return meta, 16 + n


def _shown(b: bytes) -> str:
    return repr(b)[2:-1]  # escaped as Python escapes bytes: never raw bytes of a file on the terminal


def header_problem(meta: Any) -> str | None:
    """What is wrong with a decoded header (None: nothing): every field a reader uses, by type
    and range, so a corrupt header is one line here and never an exception in a plot or export."""
    if not isinstance(meta, dict):
        return f"not a JSON object but {_kind(meta)}"
    if meta.get("format") != "pneuctl-telemetry":
        return f"format must be 'pneuctl-telemetry' (got {_cut(repr(meta.get('format')), 40)})"
    v = meta.get("format_version")
    if type(v) is not int or v != FORMAT_VERSION:
        return f"format_version {_cut(repr(v), 40)}: this pneuctl reads format_version {FORMAT_VERSION}"
    channels = meta.get("channels")
    if not isinstance(channels, list) or not channels:
        return "no channel list"
    if len(channels) > MAX_CHANNELS:
        return f"{len(channels)} channels, at most {MAX_CHANNELS}"
    seen: set[str] = set()
    for i, c in enumerate(channels):
        if not isinstance(c, dict):
            return f"channel {i} is {_kind(c)}, not an object"
        name = c.get("name")
        if not isinstance(name, str) or not name.isidentifier() or len(name) > 63:
            # an identifier of at most 63 characters: what a MATLAB variable of the export may be named
            return f"channel {i}: name must be an identifier of at most 63 characters (got {_cut(repr(name), 40)})"
        if name in seen:
            return f"channel {i}: name {name!r} given twice"
        seen.add(name)
        if c.get("dtype") not in DTYPES:
            got = _cut(repr(c.get("dtype")), 40)
            return f"channel {name}: dtype must be one of {', '.join(sorted(DTYPES))} (got {got})"
        if name == "state" and c["dtype"][1] not in "iu":  # a state is a whole number, the key of its name
            return f"channel state: dtype must be an integer one (got {c['dtype']!r})"
        for key in ("unit", "description", "source"):
            if key in c and not isinstance(c[key], str):
                return f"channel {name}: {key} must be text (got {_kind(c[key])})"
    states = meta.get("state_names", {})
    if not isinstance(states, dict) or not all(_is_int_text(k) and isinstance(v, str) for k, v in states.items()):
        return "state_names must map whole numbers to names"
    for key in ("config", "scenario"):
        if meta.get(key) is not None and not isinstance(meta[key], dict):
            return f"{key} must be an object (got {_kind(meta[key])})"
    period = meta.get("period")
    if period is not None and not (type(period) in (int, float) and math.isfinite(period) and period > 0):
        return f"period must be a finite number of seconds > 0 (got {_cut(repr(period), 40)})"
    return None


def _is_int_text(k: str) -> bool:
    try:
        int(k)
    except ValueError:
        return False
    return True


def _kind(v: Any) -> str:
    return {dict: "an object", list: "a list", str: "text", type(None): "null", bool: "true or false"}.get(
        type(v), "a number")


def _cut(text: str, n: int = 80) -> str:
    return text if len(text) <= n else text[:n] + "..."


def resolve(path: str | os.PathLike) -> Path:
    """A recording directory or the telemetry file itself."""
    p = Path(path)
    return p / FILE_NAME if p.is_dir() else p


def load(path: str | os.PathLike) -> Telemetry:
    """Read a telemetry file (or recording directory): every complete row. A partial last row (a
    run killed in the middle of a write) is left out; `ignored_bytes` says how many bytes that was."""
    with _opened(path) as (f, size):
        meta, offset = _header(f, size)
        dtype = np.dtype([(c["name"], c["dtype"]) for c in meta["channels"]])
        count, ignored = divmod(size - offset, dtype.itemsize)
        raw = read_prefix(f, count * dtype.itemsize)  # the stat's size: a file still being written may grow
    if len(raw) < count * dtype.itemsize:  # it shrank since the stat (truncated while we read)
        count, rest = divmod(len(raw), dtype.itemsize)
        raw, ignored = raw[:count * dtype.itemsize], ignored + rest
    rows = np.frombuffer(raw, dtype=dtype, count=count)
    out = Telemetry({name: rows[name].copy() for name in dtype.names})
    out.meta = meta
    out.ignored_bytes = ignored
    return out
