"""Config schema of the NI-DAQmx driver (`daqmx:` section).

Everything the driver does on the device comes from here: the physical channel of each of
the four pressure inputs, the two encoder counters and the two valve outputs; how a sensor
voltage becomes a pressure (gauge or absolute: the controller works in absolute pressure);
the encoders' distance per pulse and decoding; the output limits; the hardware watchdog.

This module does not import `nidaqmx`: the registry loads every driver's schema to build
the root config, and `nidaqmx` is an optional extra (`pip install pneuctl[daqmx]`).
"""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal, Self

from pydantic import Field, model_validator

from hal.model.params import Strict, derived, plausible

_AI = plausible(
    -100.0, 100.0, "DAQ inputs read at most +-60 V; beyond +-100 V is a typing error")
_AO = plausible(-24.0, 24.0, "valve inputs are 0..10 V or +-10 V and 24 V is the supply: beyond +-24 V is a "
                "typing error")
_PA = plausible(
    -1.0e6, 1.0e8, "transducers read -10 bar .. 1000 bar; beyond is a typing error")
Volts = Annotated[float, _AI]
OutVolts = Annotated[float, _AO]
Pascals = Annotated[float, _PA]

# "Dev1/ai0", "cDAQ1Mod2/ctr0", "PXI1Slot3/ao1": a device name, a slash, a channel name.
# A range ("Dev1/ai0:3") or a list is not one channel: every input is named on its own so a
# message can blame the one that is wrong.
_CHANNEL = re.compile(r"^[A-Za-z][A-Za-z0-9_]*/[A-Za-z][A-Za-z0-9_]*$")

Channel = Annotated[str, Field(description="physical channel, DEVICE/NAME as NI MAX shows it, e.g. Dev1/ai0")]


def device_of(channel: str) -> str:
    """The device part of a physical channel name ("Dev1/ai0" -> "Dev1")."""
    return channel.split("/", 1)[0]


def _check_channel(name: str, v: str) -> str | None:
    if not _CHANNEL.match(v):
        return f"{name}: {v[:40]!r} is not one physical channel DEVICE/NAME (e.g. Dev1/ai0; no ranges or lists)"
    return None



def _min_below_max(r: tuple[float, float]) -> None:
    """A channel's range (inputs and outputs alike): min < max."""
    if not r[0] < r[1]:
        raise ValueError(f"range: need min < max (got {r[0]:g}, {r[1]:g})")

class PressureChannels(Strict):
    p11: Channel
    p12: Channel
    p21: Channel
    p22: Channel


class PressureSensor(Strict):
    """A linear transducer through two points: `voltage[i]` reads `pressure[i]`."""

    voltage: tuple[Volts, Volts] = Field((0.0, 10.0), description="sensor output at the two points, V")
    pressure: tuple[Pascals, Pascals] = Field((0.0, 1.0e6), description="pressure at those two outputs, Pa "
                                          "(absolute or gauge, as `reference` says)")
    reference: Literal["absolute", "gauge"] = Field(
        "absolute", description="what the sensor reads: absolute pressure, or gauge (relative to the ambient "
        "plant.gas.p_atm, which the driver adds: the controller works in absolute pressure)")

    @model_validator(mode="after")
    def _two_points(self) -> Self:
        if self.voltage[0] == self.voltage[1]:
            raise ValueError(f"voltage: the two points must differ (got {self.voltage[0]:g} twice)")
        if self.pressure[0] == self.pressure[1]:
            raise ValueError(f"pressure: the two points must differ (got {self.pressure[0]:g} twice)")
        return self


class PressureInputs(Strict):
    channels: PressureChannels
    terminal: Literal["default", "rse", "nrse", "differential", "pseudo_differential"] = Field(
        "default", description="input terminal configuration (NI's TerminalConfiguration)")
    range: tuple[Volts, Volts] = Field((0.0, 10.0), description="input range, V (the channel's min_val, "
                                       "max_val); a reading within 0.1 % of its ends counts as saturated (the "
                                       "channel is invalid)")
    sensor: PressureSensor = PressureSensor()

    @model_validator(mode="after")
    def _range(self) -> Self:
        _min_below_max(self.range)
        return self


class Encoder(Strict):
    counter: Channel
    decoding: Literal["x1", "x2", "x4", "two_pulse"] = Field(
        "x4", description="quadrature decoding (x1, x2, x4) or two-pulse counting; x4 counts 4 ticks per pulse")
    distance_per_pulse: Annotated[float, plausible(1.0e-9, 1.0e-2, "linear encoders resolve 1 nm .. 10 mm "
                                                   "per pulse")] = Field(
        gt=0, description="piston travel per encoder pulse (one period of signal A), m")
    position_at_start: Annotated[float, derived("within the stroke (hal/daqmx/driver.py, check_start)",
                                                lower=True)] = Field(
        0.0, description="piston position x_p when the counter starts, m (0 = mid "
                                     "stroke; the counter counts from there)")
    invert: bool = Field(False, description="the counter counts down when x_p grows (A and B swapped)")


class Encoders(Strict):
    x1: Encoder
    x2: Encoder


class ValveChannels(Strict):
    u1: Channel
    u2: Channel


class Valves(Strict):
    channels: ValveChannels
    range: tuple[OutVolts, OutVolts] = Field((0.0, 10.0), description="output limits, V: the channels' range, and "
                                       "every command is clamped into it")

    @model_validator(mode="after")
    def _range(self) -> Self:
        _min_below_max(self.range)
        return self


class WatchdogSettings(Strict):
    use: Literal["auto", "required", "off"] = Field(
        "auto", description="arm the device's hardware watchdog (nidaqmx WatchdogTask): auto = when the device "
        "has one, required = refuse to start without it, off")
    timeout: Annotated[float, plausible(None, 1.0, "a valve left open for more than a second can drive the "
                                        "joint into its end stops")] = Field(
        0.05, gt=0, description="s without a write after which the device puts the valves to the safe voltages "
        "by itself; at least 2 loop periods (checked), at most 1 s")
    device: str | None = Field(None, description="device whose watchdog to arm (default: the valve outputs' "
                               "device)")


class DaqmxConfig(Strict):
    sample_clock: str = Field("", description="source of the AI sample clock (a terminal, e.g. "
                              "/Dev1/PFI0); empty = the device's own; every task shares the AI task's clock")
    read_timeout: Annotated[float, plausible(None, 1.0, "a loop waits at most this long for a stopped clock")
                            ] = Field(0.01, gt=0, description="s a read may wait past one period for its "
                                      "sample clock before it is an error (the clock stopped)")
    pressure: PressureInputs
    encoders: Encoders
    valves: Valves
    watchdog: WatchdogSettings = WatchdogSettings()

    @model_validator(mode="before")
    @classmethod
    def _given(cls, data: Any) -> Any:
        # no defaults for channels: a config that forgot the section must not drive Dev1/ao0
        if not data:
            raise ValueError("driver daqmx needs a daqmx: section (the device's channels, the sensors' "
                             "scaling, the output limits; see config/rig.yaml)")
        return data

    @model_validator(mode="after")
    def _channels(self) -> Self:
        named = self.named_channels()
        problems = [p for n, c in named.items() if (p := _check_channel(n, c)) is not None]
        seen: dict[str, str] = {}
        for n, c in named.items():
            key = c.lower()  # DAQmx names are case-insensitive
            if key in seen:
                problems.append(f"{n}: {c} is also {seen[key]}; each input and output needs its own channel")
            seen.setdefault(key, n)
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def named_channels(self) -> dict[str, str]:
        """Every physical channel by its dotted path in the section."""
        p, e, v = self.pressure.channels, self.encoders, self.valves.channels
        return {"pressure.channels.p11": p.p11, "pressure.channels.p12": p.p12,
                "pressure.channels.p21": p.p21, "pressure.channels.p22": p.p22,
                "encoders.x1.counter": e.x1.counter, "encoders.x2.counter": e.x2.counter,
                "valves.channels.u1": v.u1, "valves.channels.u2": v.u2}

    @property
    def pressure_channels(self) -> list[str]:
        c = self.pressure.channels
        return [c.p11, c.p12, c.p21, c.p22]

    @property
    def valve_channels(self) -> list[str]:
        return [self.valves.channels.u1, self.valves.channels.u2]

    @property
    def watchdog_device(self) -> str:
        return self.watchdog.device or device_of(self.valves.channels.u1)
