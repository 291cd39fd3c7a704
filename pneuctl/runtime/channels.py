"""The telemetry channels, each declared once with where its value comes from.

A channel's `source` says which value of the cycle it records:

    o   the cycle's outputs (pneuctl.control.cycle.Out, by name: the control channels are
        exactly the recorded outputs, declared there with their units)
    s   the loop's own copy of this cycle's SensorSample
    L   the loop's per-cycle record (LoopStats: timing, overruns, fault, dropped rows)
    g   the driver's GroundTruth (only when the driver declares capabilities.ground_truth)

`row_function(channels)` compiles the sources into one function `row(o, s, L, g)` that
returns the row tuple, `o` being the outputs as a list (`out.tolist()`, one call); the way
`dataclasses` and `namedtuple` build their methods: a row costs what a hand-written tuple
costs, and a name can never drift from its value by position, because both come from the
same declaration.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pneuctl.control.cycle import Out
from pneuctl.recording.telemetry import Channel


def _ch(name: str, unit: str, description: str, source: str, dtype: str = "f8") -> Channel:
    return Channel(name, unit, description, dtype, source)


# the recorded outputs of the cycle, in their declared order
CONTROL_CHANNELS: tuple[Channel, ...] = tuple(_ch(m.name, m.unit, m.doc, f"o.{m.name}", m.dtype) for m in Out
                                              if m.dtype)

SAMPLE_CHANNELS: tuple[Channel, ...] = (
    _ch("p11", "Pa", "pressure, cylinder 1 bore side (measured)", "s.p11"),
    _ch("p12", "Pa", "pressure, cylinder 1 rod side (measured)", "s.p12"),
    _ch("p21", "Pa", "pressure, cylinder 2 bore side (measured)", "s.p21"),
    _ch("p22", "Pa", "pressure, cylinder 2 rod side (measured)", "s.p22"),
    _ch("xp1", "m", "piston 1 position (measured)", "s.x1"),
    _ch("xp2", "m", "piston 2 position (measured)", "s.x2"),
    _ch("sample_index", "", "unwrapped hardware sample index (a repeat: stale data)", "s.index", "i8"),
    _ch("sample_t_ns", "ns", "acquisition time on the driver's timebase", "s.t_ns", "i8"),
    _ch("host_ns", "ns", "host receive time of the sample", "s.host_ns", "i8"),
    _ch("lost", "", "samples the driver knows it lost (cumulative)", "s.lost", "i8"),
    _ch("valid", "", "per-channel validity bits (hal.contract.Channel)", "s.valid", "u1"),
    _ch("status", "", "sample status bits (hal.contract.SensorStatus)", "s.status", "u1"),
)

LOOP_CHANNELS: tuple[Channel, ...] = (
    _ch("compute_ns", "ns", "time spent computing this cycle (watchdog and control step)", "L.compute_ns", "i8"),
    _ch("wake_latency_ns", "ns", "how late the cycle woke after its deadline", "L.latency_ns", "i8"),
    _ch("overrun", "", "cycles skipped just before this one (an overrun)", "L.missed", "i4"),
    _ch("fault", "", "watchdog fault latched", "L.fault", "i1"),
    _ch("rows_dropped", "", "rows the recorder dropped before this one (cumulative; ring full)",
        "L.rows_dropped", "i8"),
)

TRUTH_CHANNELS: tuple[Channel, ...] = (
    _ch("tau_contact", "N m", "true torque of the environment contact on the joint", "g.tau_contact"),
    _ch("contact", "", "true contact flag", "g.contact", "i1"),
    _ch("q_true", "rad", "true joint angle", "g.q"),
    _ch("dq_true", "rad/s", "true joint velocity", "g.dq"),
    _ch("F_t1_true", "N", "true tension, cylinder 1", "g.F_t1"),
    _ch("F_t2_true", "N", "true tension, cylinder 2", "g.F_t2"),
)


def channels(ground_truth: bool) -> tuple[Channel, ...]:
    """Every channel of a recording; the ground truth only for drivers that declare it."""
    return CONTROL_CHANNELS + SAMPLE_CHANNELS + LOOP_CHANNELS + (TRUTH_CHANNELS if ground_truth else ())


@dataclass(slots=True)
class LoopStats:
    """The loop's own values of the current cycle (the `L` of the channel sources)."""

    compute_ns: int = 0
    latency_ns: int = 0
    missed: int = 0
    fault: int = 0
    rows_dropped: int = 0


_SOURCE = re.compile(r"[sLg](\.[A-Za-z_][A-Za-z0-9_]*)+|o\.[A-Za-z_][A-Za-z0-9_]*")
_INT = {"i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8"}

Row = Callable[..., tuple]


def _code(ch: Channel) -> str:
    if ch.source.startswith("o."):
        name = ch.source[2:]
        if name not in Out.__members__:
            raise ValueError(f"channel {ch.name}: {name!r} is not an output of the cycle (pneuctl.control.cycle.Out)")
        i = int(Out[name])
        return f"int(o[{i}])" if ch.dtype in _INT else f"o[{i}]"
    return ch.source


def row_function(chans: Sequence[Channel]) -> Row:
    """A compiled `row(o, s, L, g) -> tuple` of the channels' sources, in the channels' order."""
    names = set()
    for ch in chans:
        if not _SOURCE.fullmatch(ch.source):
            raise ValueError(f"channel {ch.name}: source must be an output (o.name) or an attribute path on s, L "
                             f"or g (got {ch.source!r})")
        if ch.name in names:
            raise ValueError(f"channel {ch.name}: declared twice")
        names.add(ch.name)
    code = "def row(o, s, L, g):\n    return (" + "".join(f"{_code(ch)}, " for ch in chans) + ")\n"
    namespace: dict = {}
    exec(compile(code, "<pneuctl telemetry row>", "exec"), namespace)
    return namespace["row"]
