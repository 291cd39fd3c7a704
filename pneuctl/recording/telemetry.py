"""Telemetry: one row per cycle, columns fixed at start, raw binary that survives a crash.

File layout (DESIGN.md section 10):

    b"PNEUTLM1" | uint64 LE header length | header (JSON) | padding to 8 bytes | rows ...

The header holds the channel names, dtypes, units and descriptions, the state names, the
resolved config, the package version and the start time. Rows are a numpy structured
array written as raw bytes in batches; a reader ignores a partial last row, so a crash
loses at most the batch in flight. `load(path)` returns {channel: array}.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterable

import numpy as np

MAGIC = b"PNEUTLM1"
FILE_NAME = "telemetry"


@dataclass(frozen=True)
class Channel:
    name: str
    unit: str
    description: str
    dtype: str = "f8"


def _ch(name: str, unit: str, description: str, dtype: str = "f8") -> Channel:
    return Channel(name, unit, description, dtype)


# the order is the order of the values in a cycle's row
CONTROL_CHANNELS: tuple[Channel, ...] = (
    _ch("t", "s", "cycle time k * Ts"),
    _ch("state", "", "supervisor state (names in the header)", "i1"),
    _ch("q", "rad", "joint angle from both encoders (8)"),
    _ch("dq", "rad/s", "filtered joint velocity"),
    _ch("q_d", "rad", "impedance set point"),
    _ch("q_d2", "rad", "desired trajectory"),
    _ch("tau_m", "N m", "motor torque from pressures (2),(5)"),
    _ch("tau_ext_hat", "N m", "momentum observer estimate of the external torque (12)"),
    _ch("tau_d_f", "N m", "desired contact torque"),
    _ch("tau_imp", "N m", "impedance torque (9)"),
    _ch("tau_trq", "N m", "PID torque-controller output (10)"),
    _ch("Gamma", "N m", "torque-controller torque applied after tank and shaping"),
    _ch("tau_d", "N m", "joint torque command after saturation (23)"),
    _ch("rho", "", "shaping function (24)-(25)"),
    _ch("tank_energy", "J", "tank energy T after this cycle"),
    _ch("tank_power_in", "W", "power stored in the tank this cycle"),
    _ch("tank_power_out", "W", "power drawn from the tank this cycle"),
    _ch("d_imp", "N m s/rad", "impedance damping used this cycle"),
    _ch("k_imp", "N m/rad", "impedance stiffness used this cycle"),
    _ch("pid_enabled", "", "torque PID active (the paper's alpha of (10))", "i1"),
    _ch("F_d1", "N", "desired tension, cylinder 1"),
    _ch("F_d2", "N", "desired tension, cylinder 2"),
    _ch("F_t1", "N", "tension from pressures, cylinder 1"),
    _ch("F_t2", "N", "tension from pressures, cylinder 2"),
    _ch("u1", "V", "valve voltage 1"),
    _ch("u2", "V", "valve voltage 2"),
    _ch("p11", "Pa", "pressure, cylinder 1 bore side (measured)"),
    _ch("p12", "Pa", "pressure, cylinder 1 rod side (measured)"),
    _ch("p21", "Pa", "pressure, cylinder 2 bore side (measured)"),
    _ch("p22", "Pa", "pressure, cylinder 2 rod side (measured)"),
    _ch("xp1", "m", "piston 1 position (measured)"),
    _ch("xp2", "m", "piston 2 position (measured)"),
    _ch("seq", "", "sensor sample sequence number", "i8"),
    _ch("compute_ns", "ns", "time spent computing this cycle", "i8"),
)

LOOP_CHANNELS: tuple[Channel, ...] = (
    _ch("wake_latency_ns", "ns", "how late the cycle woke after its deadline", "i8"),
    _ch("overrun", "", "cycles skipped just before this one (an overrun)", "i4"),
    _ch("fault", "", "watchdog fault latched", "i1"),
)

SIL_CHANNELS: tuple[Channel, ...] = (
    _ch("tau_contact", "N m", "true torque of the environment contact on the joint"),
    _ch("contact", "", "true contact flag", "i1"),
    _ch("q_true", "rad", "true joint angle"),
    _ch("dq_true", "rad/s", "true joint velocity"),
    _ch("F_t1_true", "N", "true tension, cylinder 1"),
    _ch("F_t2_true", "N", "true tension, cylinder 2"),
)


def dtype_of(channels: Iterable[Channel]) -> np.dtype:
    return np.dtype([(c.name, "<" + c.dtype) for c in channels])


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
            "channels": [{"name": c.name, "dtype": "<" + c.dtype, "unit": c.unit, "description": c.description}
                         for c in self.channels],
            "created": header.get("created", time.strftime("%Y-%m-%dT%H:%M:%S%z")),
        })
        blob = json.dumps(header, default=_json_default).encode()
        pad = (-(len(MAGIC) + 8 + len(blob))) % 8
        self._f = opener(self.path) if opener is not None else open(self.path, "wb", buffering=0)
        write_all(self._f, MAGIC + len(blob + b" " * pad).to_bytes(8, "little") + blob + b" " * pad)
        self._f.flush()
        self.buf = np.zeros(batch, dtype=self.dtype)
        self.n = 0
        self.rows = 0  # rows handed to the file by a write that returned

    def append(self, row: tuple) -> bool:
        """Copy one row in; True when this filled the batch and it went to the file."""
        self.buf[self.n] = row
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


def read_header(path: str | os.PathLike) -> tuple[dict[str, Any], int]:
    p = resolve(path)
    with open(p, "rb") as f:
        head = f.read(16)
        if len(head) < 16 or head[:8] != MAGIC:
            raise ValueError(f"{p}: not a pneuctl telemetry file")
        n = int.from_bytes(head[8:16], "little")
        blob = f.read(n)
        if len(blob) < n:
            raise ValueError(f"{p}: telemetry header is truncated")
    return json.loads(blob), 16 + n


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
