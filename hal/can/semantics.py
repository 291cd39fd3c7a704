"""What the DBC's signals mean for the driver, beyond their layout: checked at check-config.

`build_layouts` (hal/can/frames.py) makes sure every signal the driver needs exists and can be
unpacked. This module checks that the signals can carry what the channels need, so that a
config that check-config accepts also runs:

- a scaling factor of 0 (every reading would be the offset; a command cannot be encoded: the
  driver divides by the factor);
- a DBC range [min|max] whose min lies above its max;
- two channels on one signal (both valves would get the last voltage written, two pressures
  would read the same sensor), or a channel on one of the frame's own signals (Counter, Reset,
  CmdCounter, ...), which the driver writes or reads itself;
- the range each channel can carry (the signal's raw bits through its scaling, within the
  DBC's [min|max], then the config's scale and offset), which `CanDriver.io_ranges` declares
  for the one check of every driver (hal/ioranges.py).
"""

from __future__ import annotations

from typing import Any

from hal.can.config import CHANNELS, CanConfig
from hal.can.frames import COMMAND_ROLES, SENSOR_ROLES, Layouts, SignalLayout
from hal.contract import IoRanges


def physical_range(s: SignalLayout) -> tuple[float, float]:
    """The physical values the signal carries: its raw bits through the DBC's scaling, within
    the DBC's [min|max] when it gives one ([0|0]: none)."""
    a, b = s.raw_min * s.factor + s.offset, s.raw_max * s.factor + s.offset
    lo, hi = min(a, b), max(a, b)
    if s.phys_min is not None and s.phys_max is not None and s.phys_min < s.phys_max:
        lo, hi = max(lo, s.phys_min), min(hi, s.phys_max)
    return lo, hi


def channel_range(s: SignalLayout, m: Any) -> tuple[float, float]:
    """The SI values a channel carries: the signal's physical range x scale + offset."""
    lo, hi = physical_range(s)
    a, b = lo * m.scale + m.offset, hi * m.scale + m.offset
    return min(a, b), max(a, b)


def dbc_problems(section: CanConfig, layouts: Layouts) -> list[tuple[str, str]]:
    """(config path, message) for every signal the channels cannot use (module docstring)."""
    out: list[tuple[str, str]] = []
    file = layouts.file
    for group, names, frame, roles in (("sensors", CHANNELS, layouts.sensor, SENSOR_ROLES),
                                       ("valves", ("u1", "u2"), layouts.command, COMMAND_ROLES)):
        seen: dict[str, str] = {}
        for ch in names:
            path = f"{group}.{ch}.signal"
            name = getattr(getattr(section, group), ch).signal
            if name in roles:
                out.append((path, f"{name} is the {frame.name} frame's own {name} signal, which the driver "
                                  f"{'writes' if group == 'valves' else 'reads'} itself; map {ch} to a signal of its "
                                  f"own"))
                continue
            if name in seen:
                out.append((path, f"{name} is also {group}.{seen[name]}'s signal; each channel needs its own (one "
                                  f"signal would carry both {seen[name]} and {ch})"))
                continue
            seen[name] = ch
            s = frame.signals[name]
            if s.factor == 0.0:
                out.append((path, f"{file}: signal {frame.name}.{name} has factor 0: every value would be its "
                                  f"offset {s.offset:g}, and a value cannot be encoded into it"))
            elif s.phys_min is not None and s.phys_max is not None and s.phys_min > s.phys_max:
                out.append((path, f"{file}: signal {frame.name}.{name} has the range [{s.phys_min:g}|{s.phys_max:g}]: "
                                  f"its min lies above its max"))
    return out


def io_ranges(section: CanConfig, layouts: Layouts) -> IoRanges:
    """The ranges the channels' signals carry: the narrowest pressure and position channel,
    and the narrowest valve signal."""
    def narrowest(group: str, names: tuple[str, ...], frame: Any) -> tuple[tuple[float, float], str]:
        lo, hi, how = -float("inf"), float("inf"), []
        for ch in names:
            m = getattr(getattr(section, group), ch)
            a, b = channel_range(frame.signals[m.signal], m)
            how.append(f"{ch} ({m.signal}) {a:g}..{b:g}")
            lo, hi = max(lo, a), min(hi, b)
        return (lo, hi), f"{', '.join(how)} in {layouts.file} through can.{group}"

    def coarsest(group: str, names: tuple[str, ...], frame: Any) -> float:
        return max(abs(frame.signals[getattr(getattr(section, group), ch).signal].factor
                       * getattr(getattr(section, group), ch).scale) for ch in names)

    p, p_how = narrowest("sensors", CHANNELS[:4], layouts.sensor)
    x, x_how = narrowest("sensors", CHANNELS[4:], layouts.sensor)
    u, u_how = narrowest("valves", ("u1", "u2"), layouts.command)
    steps = {"pressure": coarsest("sensors", CHANNELS[:4], layouts.sensor),
             "position": coarsest("sensors", CHANNELS[4:], layouts.sensor),
             "output": coarsest("valves", ("u1", "u2"), layouts.command)}
    return IoRanges(pressure=p, position=x, output=u, step=steps,
                    blame={"pressure": ["can.sensors", "can.dbc"], "position": ["can.sensors", "can.dbc"],
                           "output": ["can.valves", "can.dbc"]},
                    how={"pressure": p_how, "position": x_how, "output": u_how})
