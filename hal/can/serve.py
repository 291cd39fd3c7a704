"""The rig's CAN nodes as a process of their own: the device emulator with the SIL plant behind
it, in real time, on a bus another process (the loop) reaches (`pneuctl emulate-can`).

    Emulation.from_config   the config's `can:` section (with the command line's interface and
                            channel), its frame layouts and its `sil:` plant, checked before
                            anything is opened
    serve                   opens the bus, runs the emulator until the duration, SIGINT or
                            SIGTERM, closes the bus, and returns why it stopped and the
                            emulator's summary

The nodes run at SCHED_FIFO `priority` (above the loop's 80 by default): they are hardware of
their own that never waits for the host's CPU, and the emulator blocks between frames.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hal.can.config import CanConfig
from hal.can.frames import LayoutError, Layouts, build_layouts
from hal.configfile import ConfigError, ConfigTree, problem_lines
from hal.model.params import ModelParams, PlantConfig
from hal.sil.config import SilConfig, plant_problems
from hal.sil.plant import Plant


class BusUnavailable(Exception):
    """The bus could not be opened: which one, and why, in one line."""


@dataclass(frozen=True)
class Emulation:
    """What the nodes serve: the CAN section, its layouts, and the plant behind them."""

    section: CanConfig
    layouts: Layouts
    plant: PlantConfig
    sil: SilConfig

    @classmethod
    def from_config(cls, config: Any, tree: ConfigTree, source: str, interface: str | None = None,
                    channel: str | None = None) -> Emulation:
        """From a validated config (its `can`, `sil` and `plant` sections) and the tree it was
        read from (`source`: the file as the user named it, for the messages). ConfigError
        (one line each) for what cannot be served."""
        section = getattr(config, "can", None) or CanConfig()
        over = {k: v for k, v in (("interface", interface), ("channel", channel)) if v is not None}
        if over:
            section = CanConfig.model_validate({**section.model_dump(), **over})
        if section.interface == "virtual":
            raise ConfigError(f"{source}: can.interface: virtual lives inside one process; for two processes use "
                              f"pneuctl-unix (a Unix socket) or socketcan (vcan0), or driver: can-emulated for one")
        sil = config.sil or SilConfig()
        problems = plant_problems(config.plant, sil)
        if problems:
            raise ConfigError(problem_lines(tree, problems))
        try:
            layouts = build_layouts(section, section.dbc_path())
        except LayoutError as e:
            raise ConfigError([f"{source}: can.{path}: {msg}" for path, msg in e.problems]) from None
        return cls(section, layouts, config.plant, sil)


@dataclass(frozen=True)
class Served:
    stopped_by: str  # the signal's name, or "duration"
    summary: str  # the emulator's: frames, commands, node state


def serve(em: Emulation, duration: float | None = None, priority: int = 85,
          echo: Callable[[str], None] | None = None,
          ready: Callable[[str], None] | None = None) -> Served:
    """Serve the nodes until `duration` s have passed (None: no end) or SIGINT / SIGTERM.

    `echo` gets the emulator's lines (node states, injected faults); `ready(scheduling)` is
    called once the bus is open and the nodes are about to serve, with the scheduling they got
    (a refused SCHED_FIFO is not an error: it says so). BusUnavailable when the bus cannot be
    opened."""
    import can  # here, not at the top: a config refused by from_config is answered without python-can

    from hal.can.emulator import DeviceEmulator

    section = em.section
    kw: dict[str, Any] = {"fd": section.fd, "bitrate": section.bitrate, **section.options}
    if section.interface == "pneuctl-unix":
        kw["serve"] = True  # the node side listens; the loop connects
    try:
        bus = can.Bus(interface=section.interface, channel=section.channel, **kw)
    except (can.CanError, OSError, ValueError, NotImplementedError) as e:
        raise BusUnavailable(f"cannot open {section.interface}:{section.channel} ({e})") from e
    scheduling = _scheduling(priority)
    stop: list[str] = []

    def on_signal(signum: int, frame: Any) -> None:
        stop.append(signal.Signals(signum).name)

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        emu = DeviceEmulator(section, em.layouts, Plant(ModelParams.from_config(em.plant), em.sil), bus,
                             em.plant.valve.safe_command, echo=echo)
        if ready is not None:
            ready(scheduling)
        emu.run_realtime(duration, should_stop=lambda: bool(stop))
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        bus.shutdown()
    return Served(stop[0] if stop else "duration", emu.summary())


def _scheduling(priority: int) -> str:
    """SCHED_FIFO at `priority` for this process (0: normal scheduling); what it got, in words."""
    if not priority:
        return "normal scheduling"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO priority {priority}"
    except (PermissionError, OSError) as e:
        return f"normal scheduling (SCHED_FIFO {priority} refused: {e.strerror or e})"
