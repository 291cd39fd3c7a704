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
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterable

import numpy as np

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

    @property
    def state_names(self) -> dict[int, str]:
        return {int(k): v for k, v in self.meta.get("state_names", {}).items()}

    def units(self) -> dict[str, str]:
        return {c["name"]: c["unit"] for c in self.meta["channels"]}

    def cycles(self) -> Telemetry:
        """The rows of control cycles only: without the last row a run records on its exit path
        (state STOPPED: the safe command the driver got), which is not a cycle of the loop."""
        stopped = [int(k) for k, v in self.meta.get("state_names", {}).items() if v == "STOPPED"]
        if not stopped or "state" not in self:
            return self
        keep = self["state"] != stopped[0]
        out = Telemetry({k: v[keep] for k, v in self.items()})
        out.meta = self.meta
        return out


class TelemetryFormatError(ValueError):
    """A file that is not a readable recording (one line, without the path: callers add it)."""


MAX_HEADER = 16 << 20  # bytes: a header holds a config and the channel list, never megabytes


def read_header(path: str | os.PathLike) -> tuple[dict[str, Any], int]:
    """The header of a telemetry file (or recording directory) and the offset of its rows.
    TelemetryFormatError when the file is not a recording; every size is checked against the
    file before anything is read or allocated."""
    p = resolve(path)
    size = p.stat().st_size
    with open(p, "rb") as f:
        head = f.read(16)
        if len(head) < 16 or head[:8] != MAGIC:
            raise TelemetryFormatError("not a pneuctl telemetry file")
        n = int.from_bytes(head[8:16], "little")
        if n > min(size - 16, MAX_HEADER):
            raise TelemetryFormatError(f"telemetry header is truncated or corrupt (it claims {n} bytes, the file "
                                       f"holds {size} bytes)")
        blob = f.read(n)
    try:
        meta = json.loads(blob)
        channels = meta.get("channels") if isinstance(meta, dict) else None
        if not isinstance(channels, list) or not channels:
            raise TelemetryFormatError("telemetry header is corrupt (no channel list)")
        np.dtype([(c["name"], c["dtype"]) for c in channels])
    except TelemetryFormatError:
        raise
    except (ValueError, TypeError, KeyError) as e:
        raise TelemetryFormatError(f"telemetry header is corrupt ({type(e).__name__}: {_cut(str(e))})") from None
    return meta, 16 + n


def _cut(text: str, n: int = 80) -> str:
    return text if len(text) <= n else text[:n] + "..."


def resolve(path: str | os.PathLike) -> Path:
    """A recording directory or the telemetry file itself."""
    p = Path(path)
    return p / FILE_NAME if p.is_dir() else p


def load(path: str | os.PathLike) -> Telemetry:
    """Read a telemetry file (or recording directory); a partial last row is dropped."""
    p = resolve(path)
    meta, offset = read_header(p)
    dtype = np.dtype([(c["name"], c["dtype"]) for c in meta["channels"]])
    size = p.stat().st_size - offset
    count = max(0, size // dtype.itemsize)
    rows = np.fromfile(p, dtype=dtype, count=count, offset=offset)
    out = Telemetry({name: rows[name].copy() for name in dtype.names})
    out.meta = meta
    return out
