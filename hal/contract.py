"""The driver contract that every I/O backend (sil, can, daqmx) implements.

Modelled on ros2_control's hardware components: an explicit lifecycle

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
    ACTIVE --deactivate()--> INACTIVE --close()--> CLOSED

and a strict per-cycle `read()` -> (the loop computes) -> `write()` while ACTIVE. The loop
owns time and ordering; a driver only moves data. `read()` and `write()` are the hot path:
they are called directly (no wrapper checks) and must not allocate; `read()` returns the
driver's own SensorSample, updated in place, valid until the next `read()`.

A driver with a hardware sample clock (NI-DAQ hardware-timed single point) sets
`paces_loop = True`: its `read()` blocks until the next sample, and the loop then does not
sleep. Otherwise the loop's own clock paces the cycle.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from typing import Any, ClassVar


class SensorStatus(enum.IntFlag):
    """Validity of a sensor sample; OK when no bit is set."""

    OK = 0
    STALE = 1  # the driver had no new data; values repeat the last sample
    PRESSURE_INVALID = 2  # a pressure channel is out of range or failed
    ENCODER_INVALID = 4  # an encoder channel failed
    TIMEOUT = 8  # no sample arrived in time
    DRIVER_ERROR = 16  # the backend reported an error this cycle


@dataclass(slots=True)
class SensorSample:
    """One reading of all sensors. SI units; pressures absolute."""

    seq: int = 0  # increments by one per new sample; a repeat means stale data
    t: float = 0.0  # driver timestamp, s (simulated time in SIL, sample clock on hardware)
    p11: float = 0.0  # cylinder 1, bore side, Pa abs
    p12: float = 0.0  # cylinder 1, rod side, Pa abs
    p21: float = 0.0  # cylinder 2, bore side, Pa abs
    p22: float = 0.0  # cylinder 2, rod side, Pa abs
    x1: float = 0.0  # piston 1 position x_p1, m
    x2: float = 0.0  # piston 2 position x_p2, m
    status: int = SensorStatus.OK

    def copy(self) -> "SensorSample":
        return SensorSample(*(getattr(self, f.name) for f in fields(self)))

    def as_tuple(self) -> tuple:
        return tuple(getattr(self, f.name) for f in fields(self))


@dataclass(slots=True)
class ValveCommand:
    """Voltages for the two proportional valves, V."""

    u1: float = 5.0
    u2: float = 5.0


@dataclass(slots=True)
class GroundTruth:
    """What only a simulation knows, for telemetry and tests (None on hardware drivers)."""

    t: float = 0.0
    q: float = 0.0
    dq: float = 0.0
    F_t1: float = 0.0  # true tendon tensions, N
    F_t2: float = 0.0
    tau_m: float = 0.0  # true motor torque r (F_t1 - F_t2), N m
    tau_contact: float = 0.0  # torque of the environment contact on the joint, N m
    tau_env: float = 0.0  # contact + end stops + applied torque, N m
    contact: bool = False  # the link is touching the contact
    slack: bool = False  # a tendon tension is below zero: a real tendon would go slack here
                         # (the model, like the paper, keeps tendons rigid and taut)


class LifecycleState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    CLOSED = "closed"


class DriverError(Exception):
    """A backend failure (device missing, bus down, I/O error); the loop treats it as a fault."""


class LifecycleError(DriverError):
    """A lifecycle method called in the wrong state."""


class Driver(ABC):
    """Base of every driver. Subclasses implement the `_on_*` hooks, `read` and `write`."""

    name: ClassVar[str] = ""
    paces_loop: ClassVar[bool] = False

    def __init__(self) -> None:
        self.lifecycle = LifecycleState.UNCONFIGURED
        self.safe_command = ValveCommand()

    # --- lifecycle -------------------------------------------------------------------
    def _require(self, *states: LifecycleState) -> None:
        if self.lifecycle not in states:
            raise LifecycleError(f"{self.name}: cannot do this while {self.lifecycle.value} "
                                 f"(needs {' or '.join(s.value for s in states)})")

    def configure(self, safe_command: ValveCommand | None = None) -> None:
        """Open the device and check it matches the config; arm the hardware safe state if any."""
        self._require(LifecycleState.UNCONFIGURED)
        if safe_command is not None:
            self.safe_command = safe_command
        self._on_configure()
        self.lifecycle = LifecycleState.INACTIVE

    def activate(self) -> None:
        """Start I/O. The first write is the safe command, before any read."""
        self._require(LifecycleState.INACTIVE)
        self._on_activate()
        self.lifecycle = LifecycleState.ACTIVE
        self.write(self.safe_command)

    def deactivate(self) -> None:
        """Command the safe state and stop I/O. Safe to call in any state."""
        if self.lifecycle is LifecycleState.ACTIVE:
            try:
                self.write(self.safe_command)
            finally:
                self.lifecycle = LifecycleState.INACTIVE
                self._on_deactivate()

    def close(self) -> None:
        """Release the device. Deactivates first if needed; idempotent."""
        if self.lifecycle is LifecycleState.CLOSED:
            return
        try:
            self.deactivate()
        finally:
            if self.lifecycle is not LifecycleState.UNCONFIGURED:
                self._on_close()
            self.lifecycle = LifecycleState.CLOSED

    def __enter__(self) -> "Driver":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _on_configure(self) -> None:
        pass

    def _on_activate(self) -> None:
        pass

    def _on_deactivate(self) -> None:
        pass

    def _on_close(self) -> None:
        pass

    # --- per cycle (hot path) -------------------------------------------------------------
    @abstractmethod
    def read(self) -> SensorSample:
        """The newest sensor sample (the driver's own object, updated in place)."""

    @abstractmethod
    def write(self, cmd: ValveCommand) -> None:
        """Send valve voltages; they hold until the next write."""

    def truth(self) -> GroundTruth | None:
        """Ground truth of a simulated plant at the last read; None for hardware."""
        return None

    @property
    def period(self) -> float | None:
        """The hardware sample period for a driver that paces the loop, else None."""
        return None
