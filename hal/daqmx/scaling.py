"""Volts to pascals and encoder ticks to metres, and back (the simulated device uses the inverse).

Plain floats: these run in the per-cycle path of the driver (`DaqmxDriver.read` inlines the
forward maps with the coefficients computed here).
"""

from __future__ import annotations

from dataclasses import dataclass

from hal.daqmx.config import Encoder, PressureSensor

TICKS_PER_PULSE = {"x1": 1, "x2": 2, "x4": 4, "two_pulse": 1}


@dataclass(frozen=True)
class PressureScale:
    """p_abs = offset + gain * V for a linear sensor; gauge sensors get the ambient added."""

    gain: float  # Pa per V
    offset: float  # Pa abs at 0 V

    @classmethod
    def from_sensor(cls, sensor: PressureSensor, p_atm: float) -> PressureScale:
        (v0, v1), (p0, p1) = sensor.voltage, sensor.pressure
        gain = (p1 - p0) / (v1 - v0)
        offset = p0 - gain * v0
        if sensor.reference == "gauge":  # the controller works in absolute pressure
            offset += p_atm
        return cls(gain, offset)

    def pascal(self, volts: float) -> float:
        return self.offset + self.gain * volts

    def volts(self, pascal: float) -> float:
        return (pascal - self.offset) / self.gain


@dataclass(frozen=True)
class EncoderScale:
    """x_p = x0 + sign * ticks * metres_per_tick, with ticks counted from the task's start."""

    metres_per_tick: float
    x0: float
    sign: float

    @classmethod
    def from_encoder(cls, enc: Encoder) -> EncoderScale:
        return cls(enc.distance_per_pulse / TICKS_PER_PULSE[enc.decoding], enc.position_at_start,
                   -1.0 if enc.invert else 1.0)

    def metres(self, ticks: float) -> float:
        return self.x0 + self.sign * ticks * self.metres_per_tick

    def ticks(self, metres: float) -> int:
        """The count a counter shows at piston position `metres` (rounded to a whole tick)."""
        return round(self.sign * (metres - self.x0) / self.metres_per_tick)
