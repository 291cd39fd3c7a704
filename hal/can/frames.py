"""The frame database (a DBC file read with cantools) turned into fixed binary layouts.

cantools decodes a frame into a dict of signal names; that costs tens of microseconds and
allocates a dict per frame, too much for a 0.4 ms cycle. So at configure time every frame the
driver uses becomes a `FrameLayout`: one precompiled `struct.Struct` over the whole payload
(signals must be byte-aligned 8/16/32/64-bit integers or 32/64-bit floats, one byte order per
frame), the tuple position of each signal, and its DBC scaling as a pair (factor, offset).
Per cycle, `unpack_from` gives a tuple of raw integers and the driver applies the factors it
precomputed; `pack_into` writes raw integers into a preallocated buffer.

What the driver needs of the DBC, and what `build_layouts` checks against the config (every
mismatch is one line naming the file, the frame and the signal):

    command   (host -> valve node)  Counter, Reset, and the two valve signals (config: valves)
    sensor    (sensor node -> host) Counter, CmdCounter, Status, SampleTime, and the six
                                    channel signals (config: sensors)
    heartbeat (valve node -> host)  Counter, State (value table with WAITING, OPERATIONAL,
                                    TIMEOUT, FAULT), FaultCode, CmdCounter

Frame names, ids and lengths come from the config too (`can.frames`): the config states what
the nodes' firmware uses, the DBC must agree, so an edited DBC cannot silently move a frame.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

COMMAND_ROLES = ("Counter", "Reset")
SENSOR_ROLES = ("Counter", "CmdCounter", "Status", "SampleTime")
HEARTBEAT_ROLES = ("Counter", "State", "FaultCode", "CmdCounter")
NODE_STATES = ("WAITING", "OPERATIONAL", "TIMEOUT", "FAULT")

_INT = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h", (32, False): "I", (32, True): "i",
        (64, False): "Q", (64, True): "q"}
_FLOAT = {32: "f", 64: "d"}


class LayoutError(ValueError):
    """The DBC does not give what the config and the driver need; `problems` are (config path, message)."""

    def __init__(self, problems: list[tuple[str, str]]):
        super().__init__("; ".join(m for _, m in problems))
        self.problems = problems


@dataclass
class SignalLayout:
    name: str
    index: int  # position in the unpacked tuple
    factor: float  # physical = raw * factor + offset (the DBC's scaling)
    offset: float
    raw_min: int  # the raw range the signal's bits hold (what pack_into accepts)
    raw_max: int
    phys_min: float | None  # the DBC's [min|max], None when the DBC gives none
    phys_max: float | None
    unit: str
    bits: int
    choices: dict[str, int] = field(default_factory=dict)  # value table, name -> raw


@dataclass
class FrameLayout:
    """One frame: id, length, the struct over its payload and its signals by name."""

    name: str
    frame_id: int
    length: int
    extended: bool
    fd: bool
    cycle_time: float | None  # s, from the DBC's GenMsgCycleTime (None: not cyclic)
    codec: struct.Struct
    signals: dict[str, SignalLayout]

    def pack(self, values: dict[str, float]) -> bytes:
        """Physical values -> payload (slow path: tests and tools, not the cycle)."""
        raw = [0] * len(self.signals)
        for s in self.signals.values():
            raw[s.index] = encode(s, values.get(s.name, 0.0))
        return self.codec.pack(*raw)

    def unpack(self, data: bytes | bytearray) -> dict[str, float]:
        """Payload -> physical values (slow path: tests and tools, not the cycle)."""
        t = self.codec.unpack_from(data)
        return {s.name: t[s.index] * s.factor + s.offset for s in self.signals.values()}


def encode(s: SignalLayout, value: float) -> int:
    """Physical -> raw, rounded and clamped to what the signal's bits hold (never wraps)."""
    r = round((value - s.offset) / s.factor)
    return s.raw_min if r < s.raw_min else s.raw_max if r > s.raw_max else r


def _frame(msg: Any, file: str, where: str) -> tuple[FrameLayout | None, list[tuple[str, str]]]:
    """The struct layout of a cantools Message, or the reasons it has none."""
    problems: list[tuple[str, str]] = []
    sigs = sorted(msg.signals, key=lambda s: _first_byte(s))
    orders = {s.byte_order for s in sigs}
    if len(orders) > 1:
        problems.append((where, f"{file}: frame {msg.name} mixes byte orders; the driver unpacks a frame with one "
                                f"struct format, so all its signals must be little-endian or all big-endian"))
        return None, problems
    fmt = "<" if orders == {"little_endian"} or not orders else ">"
    pos = 0
    index = 0
    out: dict[str, SignalLayout] = {}
    for s in sigs:
        aligned = (s.start % 8 == 0) if s.byte_order == "little_endian" else (s.start % 8 == 7)
        code = _FLOAT.get(s.length) if s.is_float else _INT.get((s.length, bool(s.is_signed)))
        if not aligned or code is None:
            problems.append((where, f"{file}: signal {msg.name}.{s.name} ({s.length} bits from bit {s.start}) is not "
                                    f"a byte-aligned 8/16/32/64-bit field; the driver's fixed layouts need one"))
            continue
        first = _first_byte(s)
        if first < pos:
            problems.append((where, f"{file}: signal {msg.name}.{s.name} overlaps the signal before it"))
            continue
        fmt += "x" * (first - pos) + code
        pos = first + s.length // 8
        if s.is_float:
            lo, hi = -(2 ** 63), 2 ** 63  # only used for clamping integers; floats are packed as they are
        elif s.is_signed:
            lo, hi = -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
        else:
            lo, hi = 0, (1 << s.length) - 1
        choices = {str(v): int(k) for k, v in (s.choices or {}).items()}
        out[s.name] = SignalLayout(s.name, index, float(s.scale), float(s.offset), lo, hi,
                                   None if s.minimum is None else float(s.minimum),
                                   None if s.maximum is None else float(s.maximum), s.unit or "", s.length, choices)
        index += 1
    if pos > msg.length:
        problems.append((where, f"{file}: frame {msg.name}'s signals need {pos} bytes, more than its length "
                                f"{msg.length}"))
    if problems:
        return None, problems
    fmt += "x" * (msg.length - pos)
    cyc = msg.cycle_time / 1000.0 if msg.cycle_time else None
    return FrameLayout(msg.name, int(msg.frame_id), int(msg.length), bool(msg.is_extended_frame),
                       bool(getattr(msg, "is_fd", False)), cyc, struct.Struct(fmt), out), []


def _first_byte(s: Any) -> int:
    return int(s.start // 8)


@dataclass
class Layouts:
    version: str
    command: FrameLayout
    sensor: FrameLayout
    heartbeat: FrameLayout
    file: str


# 512 KiB: the shipped DBC is 4 kB. cantools parsed ~170 kB/s on the VMs, so the largest file
# accepted loads in about 3 s (docs/design.md, "Files pneuctl reads and writes")
MAX_DBC_BYTES = 512 << 10


class DbcError(ValueError):
    """A DBC file that cannot be read or parsed: one reason, without the path (callers add it)."""


def load_dbc(path: Path) -> Any:
    """The cantools database of the DBC at `path`, read through the bounded reader (a FIFO or a
    device never blocks or streams, a huge file is refused before it is parsed). DbcError
    otherwise, which never quotes the file: a config may name any file (`dbc: /etc/shadow`), and
    cantools' syntax errors print the line they failed on."""
    import cantools

    from hal.boundedread import UnreadableFile, read_bounded

    try:
        data = read_bounded(path, "DBC file", MAX_DBC_BYTES)
    except UnreadableFile as e:
        raise DbcError(str(e)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        try:
            text = data.decode("cp1252")  # what cantools reads a DBC as by default (Vector's tools write it)
        except UnicodeDecodeError as e:
            raise DbcError(f"not a valid DBC file (byte {e.start} is not text)") from None
    try:
        return cantools.database.load_string(text, database_format="dbc", strict=True)
    except Exception as e:  # cantools raises several parser errors; all of them mean the same here
        raise DbcError(_dbc_problem(e)) from None


def _dbc_problem(e: Exception) -> str:
    """Where the DBC is wrong, never what the file says there: a syntax error gives its line and
    column; cantools' other errors (strict mode's overlapping signals, a frame id out of range)
    name only what the DBC declares, but even those are cut."""
    parse = getattr(e, "e_dbc", None) or e
    line, column = getattr(parse, "line", None), getattr(parse, "column", None)
    if isinstance(line, int):
        at = f"line {line}" + (f", column {column}" if isinstance(column, int) else "")
        return f"{at}: not a valid DBC file (a syntax error)"
    detail = str(parse).strip().strip('"').splitlines()[0] if str(parse).strip() else type(parse).__name__
    return f"not a valid DBC file ({_cut(detail)})"


def _cut(text: str, n: int = 100) -> str:
    return text if len(text) <= n else text[:n - 3] + "..."


def build_layouts(section: Any, dbc_path: Path) -> Layouts:
    """Read the DBC and check it against the config section (hal.can.config.CanConfig):
    version, frame names, ids, lengths, every signal the driver needs. LayoutError lists all
    the problems at once, each with the config path it concerns."""
    from hal.configfile import display_path

    file = display_path(dbc_path)
    try:
        db = load_dbc(dbc_path)
    except DbcError as e:
        hint = " (a relative path is read from the config/ directory)" if str(e) == "file not found" else ""
        raise LayoutError([("dbc", f"{file}: {e}{hint}")]) from None
    problems: list[tuple[str, str]] = []
    want = section.dbc_version
    if want is not None and (db.version or "") != want:
        problems.append(("dbc_version", f"{file}: the DBC is version {db.version!r}, the config expects {want!r} "
                                        f"(the nodes' firmware speaks that version)"))
    frames: dict[str, FrameLayout] = {}
    for role, spec, needed in (("command", section.frames.command, COMMAND_ROLES + section.valve_signals()),
                               ("sensor", section.frames.sensor, SENSOR_ROLES + section.sensor_signals()),
                               ("heartbeat", section.frames.heartbeat, HEARTBEAT_ROLES)):
        where = f"frames.{role}"
        try:
            msg = db.get_message_by_name(spec.name)
        except KeyError:
            names = ", ".join(m.name for m in db.messages)
            problems.append((where + ".name", f"{file}: no frame named {spec.name} (the DBC has {names})"))
            continue
        if msg.frame_id != spec.id:
            problems.append((where + ".id", f"{file}: frame {spec.name} has id 0x{msg.frame_id:X}, the config "
                                            f"says 0x{spec.id:X}"))
        if msg.length != spec.length:
            problems.append((where + ".length", f"{file}: frame {spec.name} is {msg.length} bytes long, the config "
                                                f"says {spec.length}"))
        present = {s.name for s in msg.signals}
        missing = [n for n in needed if n not in present]
        if missing:
            problems.append((where, f"{file}: frame {spec.name} has no signal {', '.join(missing)} (it has "
                                    f"{', '.join(sorted(present))})"))
            continue
        layout, bad = _frame(msg, file, where)
        problems += bad
        if layout is not None:
            frames[role] = layout
    hb = frames.get("heartbeat")
    if hb is not None:
        table = hb.signals["State"].choices
        absent = [n for n in NODE_STATES if n not in table]
        if absent:
            problems.append(("frames.heartbeat", f"{file}: signal {hb.name}.State has no value "
                                                 f"{', '.join(absent)} in its value table (VAL_)"))
        if hb.cycle_time is None:
            problems.append(("frames.heartbeat", f"{file}: frame {hb.name} has no GenMsgCycleTime: the driver "
                                                 f"needs the heartbeat period to tell a dead node"))
    for role, f in frames.items():
        if f.length > 8 and not f.fd:
            problems.append((f"frames.{role}", f"{file}: frame {f.name} is {f.length} bytes but not marked CAN FD "
                                               f"(VFrameFormat)"))
        if f.fd and f.length not in FD_LENGTHS:
            problems.append((f"frames.{role}", f"{file}: frame {f.name} is {f.length} bytes, not a CAN FD length "
                                               f"({', '.join(map(str, FD_LENGTHS[9:]))} above 8)"))
    for role, f in frames.items():
        for n in ("Counter",):
            s = f.signals[n]
            if s.factor != 1.0 or s.offset != 0.0 or s.raw_min != 0:
                problems.append((f"frames.{role}", f"{file}: {f.name}.{n} must be an unsigned raw counter "
                                                   f"(factor 1, offset 0)"))
    if problems:
        raise LayoutError(problems)
    return Layouts(str(db.version or ""), frames["command"], frames["sensor"], frames["heartbeat"], file)
