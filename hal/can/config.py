"""Config schema of the CAN driver (`can:` section) and of its device emulator (`can.emulator`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from hal.model.params import Strict, plausible

CONFIG_DIR = Path(__file__).resolve().parent.parent.parent / "config"  # relative DBC paths are read from here

# a DBC unit is bar, mbar, mm, um or V: SI per unit spans 1e-6 .. 1e5; 1e9 is a typing error
_SCALE = "a DBC unit (bar, mm, um, V) is at most 1e5 SI units: beyond 1e9 is a typing error"

CHANNELS = ("p11", "p12", "p21", "p22", "x1", "x2")


class FrameSpec(Strict):
    name: str = Field(description="frame name in the DBC")
    id: int = Field(ge=0, le=0x1FFFFFFF, description="arbitration id the node firmware uses (the DBC must agree)")
    length: int = Field(ge=0, le=64, description="data bytes the node firmware uses (the DBC must agree)")


class Frames(Strict):
    command: FrameSpec = FrameSpec(name="ValveCommand", id=0x100, length=6)
    sensor: FrameSpec = FrameSpec(name="SensorData", id=0x110, length=24)
    heartbeat: FrameSpec = FrameSpec(name="ValveHeartbeat", id=0x700, length=4)


class ChannelMap(Strict):
    """Which DBC signal carries a channel, and a linear map after the DBC's own scaling
    (SI value = DBC physical value x scale + offset), e.g. a gauge sensor: offset = p_atm."""

    signal: str
    scale: Annotated[float, plausible(-1.0e9, 1.0e9, _SCALE)] = Field(
        1.0, description="SI units per DBC physical unit (e.g. 1e5 for a signal in bar); not 0")
    offset: Annotated[float, plausible(-1.0e9, 1.0e9, _SCALE)] = Field(
        0.0, description="added after scaling, SI (e.g. 101300 Pa for a gauge sensor)")

    @model_validator(mode="after")
    def _nonzero(self):
        if self.scale == 0.0:
            raise ValueError("scale must not be 0")
        return self


def _ch(name: str) -> ChannelMap:
    return ChannelMap(signal=name)


class SensorMap(Strict):
    p11: ChannelMap = _ch("P11")
    p12: ChannelMap = _ch("P12")
    p21: ChannelMap = _ch("P21")
    p22: ChannelMap = _ch("P22")
    x1: ChannelMap = _ch("X1")
    x2: ChannelMap = _ch("X2")


class ValveMap(Strict):
    u1: ChannelMap = _ch("U1")
    u2: ChannelMap = _ch("U2")


BusFault = Literal["drop", "delay", "duplicate", "out_of_order", "corrupt", "error_frame", "error_passive",
                   "bus_off", "stop_heartbeat", "node_fault", "sensor_fault", "stop_sensor"]


class BusFaultEvent(Strict):
    """A fault the device emulator injects, from `at` (s of the emulator's time) for `duration`
    (omitted: to the end; 0: one frame). See hal.can.emulator for what each does."""

    at: Annotated[float, plausible(None, 1.0e7, "longer than any run (115 days)")] = Field(
        ge=0, description="start, s of the emulator's time")
    kind: BusFault
    duration: Annotated[float | None, plausible(None, 1.0e7, "longer than any run (115 days)")] = Field(
        None, ge=0, description="s; omitted = to the end; 0 = one frame")
    delay: float = Field(1.0e-3, gt=0, le=1.0, description="delay: how late each sensor frame is sent, s")
    code: int = Field(1, ge=1, le=255, description="node_fault: the fault code the heartbeat reports")


class EmulatorConfig(Strict):
    """The device emulator (pneuctl emulate-can; the can-emulated driver): the SIL plant of the
    config's `sil:` section behind the frames, as the sensor and valve nodes would serve it."""

    faults: list[BusFaultEvent] = Field([], max_length=100, description="bus faults to inject")


class ValveNodeConfig(Strict):
    command_timeout: Annotated[float, plausible(1.0e-3, 1.0, "1 ms .. 1 s: a valve node that waits longer "
                                                "is no safety")] = Field(
        0.02, gt=0, description="the valve node drives its valves to the safe state when no command came for "
        "this long, s (its firmware's value: the driver declares it as the hardware safe state)")


class CanConfig(Strict):
    """The CAN driver: a python-can bus, the frame database, timeouts and the bus-load budget."""

    interface: str = Field("virtual", description="python-can interface: socketcan, pneuctl-unix (a Unix-socket "
                           "bridge to pneuctl emulate-can), virtual (in-process), or any python-can interface")
    channel: str = Field("pneuctl", description="python-can channel: can0 / vcan0 (socketcan), a socket path "
                         "(pneuctl-unix), a name (virtual)")
    fd: bool = Field(True, description="CAN FD (the sensor frame is 24 bytes: classic CAN cannot carry it)")
    bitrate: Annotated[int, plausible(10_000, 1_000_000, "CAN arbitration runs at 10 kbit/s .. 1 Mbit/s")] = Field(
        1_000_000, gt=0, description="(arbitration) bit rate, bit/s")
    data_bitrate: Annotated[int, plausible(1_000_000, 12_000_000, "CAN FD data phases run at 1 .. 12 Mbit/s")] = \
        Field(5_000_000, gt=0, description="CAN FD data-phase bit rate, bit/s (with fd: true)")
    options: dict[str, Any] = Field({}, description="more keyword arguments for can.Bus (interface specific)")
    dbc: str = Field("can/pneuctl.dbc", description="the frame database; a relative path is read from the "
                     "repository's config/ directory")
    dbc_version: str | None = Field("pneuctl-joint-1", description="the DBC's VERSION must be this (None: any)")
    frames: Frames = Frames()
    sensors: SensorMap = SensorMap()
    valves: ValveMap = ValveMap()
    rx_timeout: Annotated[float, plausible(0.0, 0.01, "a read may not wait more than 10 ms past its deadline")] = \
        Field(1.0e-4, ge=0, description="a read waits for the cycle's sensor frame until the cycle's deadline plus "
              "this, s; then the frame is missing")
    tx_timeout: float = Field(0.0, ge=0, le=0.01, description="how long a send may wait for room in the TX "
                              "queue, s (0: never wait; a full queue is a transient error)")
    heartbeat_timeout: Annotated[float, plausible(1.0e-3, 5.0, "1 ms .. 5 s")] = Field(
        0.05, gt=0, description="no valve-node heartbeat for this long: the node is dead (a fault), s; at least "
        "two heartbeat periods (checked)")
    budget: float = Field(0.70, gt=0, le=1.0, description="the largest bus load accepted, fraction of the bus "
                          "time (worst-case bit stuffing)")
    valve_node: ValveNodeConfig = ValveNodeConfig()
    emulator: EmulatorConfig = EmulatorConfig()

    def dbc_path(self) -> Path:
        p = Path(self.dbc)
        return p if p.is_absolute() else CONFIG_DIR / p

    def sensor_signals(self) -> tuple[str, ...]:
        return tuple(getattr(self.sensors, c).signal for c in CHANNELS)

    def valve_signals(self) -> tuple[str, ...]:
        return (self.valves.u1.signal, self.valves.u2.signal)
