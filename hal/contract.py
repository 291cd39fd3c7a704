"""The driver contract (v3) that every I/O backend (sil, can, daqmx, a lab's own) implements.

Modelled on ros2_control's hardware components (an explicit lifecycle; `read(time, period)`
and `write(time, period)`; an `on_error` transition), python-can's `BusABC` (every blocking
call bounded by a timeout; the bus reports its state) and LinuxCNC/hostmot2's watchdog
(`has_bitten` must be cleared explicitly before outputs come back):

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
    ACTIVE --deactivate()--> INACTIVE --close()--> CLOSED

Per cycle, while ACTIVE: `read(cycle)` -> (the loop computes) -> `write(cmd, cycle)`. The loop
owns time and ordering; a driver only moves data. `cycle` tells the driver which cycle this
is and its deadline, so a driver never blocks past `cycle.deadline_ns` plus its own
configured receive timeout: no driver can hang the loop. `read` and `write` are the hot
path: called directly, no wrapper checks, no allocation. `read` returns the driver's own
`SensorSample`, updated in place and valid until the next `read`; it is read-only to the
caller, who copies what it keeps (`SensorSample.copy_into`).

Errors: `TransientDriverError` (one late frame, a full TX queue) is counted and latches a
fault only by the watchdog's configured policy; any other `DriverError` (bus-off, device
gone, hardware watchdog expired) latches at once. The loop calls `on_error(exc)` after
either. A fault the hardware itself holds (an expired hardware watchdog) is cleared only by
`clear_fault()`, which the loop calls when a reset is accepted; it may refuse. A programming
error (a lifecycle method in the wrong state) is a `LifecycleError`, a RuntimeError: it
fails loudly instead of latching as a sensor fault.

What a driver can do is declared in `capabilities` (valid after `configure`), never guessed
by the runtime: whether its read paces the loop and at what hardware period, the timebase of
its sample times, whether its outputs reach the safe command without the host, and whether
it knows the ground truth (SIL).

What the runtime needs to know about a driver beyond its I/O also comes from the driver,
never from its name (v3): the sensors it reads (`sensor_noise`, which the watchdog's
plausibility limits are derived from), the checks `pneuctl doctor` runs for it (`doctor`),
and, for a driver that simulates the plant, what a scenario does to that plant
(`simulation`). Each has a default that declares nothing, so a v2 driver runs unchanged.

A driver is found by name through `hal.registry` (a `DriverSpec` per driver: its class, its
config section and that section's schema, and whether it simulates the plant); see
docs/drivers.md for how to write one.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Literal, Protocol

CONTRACT_VERSION = 3  # docs/drivers.md and docs/design.md ("Driver contract") say what each version added


class SensorStatus(enum.IntFlag):
    """Validity of a whole sample; OK when no bit is set."""

    OK = 0
    STALE = 1  # the driver had no new data; values repeat the last sample
    PRESSURE_INVALID = 2  # a pressure channel is out of range or failed
    ENCODER_INVALID = 4  # an encoder channel failed
    TIMEOUT = 8  # no sample arrived in time
    DRIVER_ERROR = 16  # the backend reported an error this cycle


class Channel(enum.IntFlag):
    """Per-channel validity bits of `SensorSample.valid` (set = the channel's value is good)."""

    P11 = 1
    P12 = 2
    P21 = 4
    P22 = 8
    X1 = 16
    X2 = 32


ALL_VALID = int(Channel.P11 | Channel.P12 | Channel.P21 | Channel.P22 | Channel.X1 | Channel.X2)
CHANNEL_NAMES = ("p11", "p12", "p21", "p22", "x1", "x2")
CHANNEL_BIT = {name: int(bit) for name, bit in zip(CHANNEL_NAMES, Channel)}


@dataclass(slots=True)
class SensorSample:
    """One reading of all sensors. SI units; pressures absolute; times in integer ns."""

    index: int = 0  # unwrapped hardware sample index: +1 per new sample; a repeat means stale data
    t_ns: int = 0  # acquisition time on the driver's timebase (Capabilities.timebase)
    host_ns: int = 0  # host receive time, time.monotonic_ns() (simulated ns in lockstep SIL)
    lost: int = 0  # samples the driver knows it lost since activate (cumulative)
    p11: float = 0.0  # cylinder 1, bore side, Pa abs
    p12: float = 0.0  # cylinder 1, rod side, Pa abs
    p21: float = 0.0  # cylinder 2, bore side, Pa abs
    p22: float = 0.0  # cylinder 2, rod side, Pa abs
    x1: float = 0.0  # piston 1 position x_p1, m
    x2: float = 0.0  # piston 2 position x_p2, m
    valid: int = ALL_VALID  # Channel bits of the channels whose value is good
    status: int = SensorStatus.OK  # SensorStatus bits of the whole sample

    def copy_into(self, dst: SensorSample) -> SensorSample:
        """Copy every field into `dst` (written out: this runs every cycle)."""
        dst.index = self.index
        dst.t_ns = self.t_ns
        dst.host_ns = self.host_ns
        dst.lost = self.lost
        dst.p11 = self.p11
        dst.p12 = self.p12
        dst.p21 = self.p21
        dst.p22 = self.p22
        dst.x1 = self.x1
        dst.x2 = self.x2
        dst.valid = self.valid
        dst.status = self.status
        return dst

    def copy(self) -> SensorSample:
        return self.copy_into(SensorSample())

    def as_tuple(self) -> tuple[int | float, ...]:
        return tuple(getattr(self, f.name) for f in fields(self))


@dataclass(slots=True)
class ValveCommand:
    """Voltages for the two proportional valves, V."""

    u1: float = 5.0
    u2: float = 5.0


@dataclass(slots=True)
class CycleInfo:
    """Which cycle a `read`/`write` belongs to, filled in by the loop's clock.

    `deadline_ns` is when cycle `index` was due to start and `start_ns` when it did, on the
    loop's clock (monotonic ns in real time; simulated ns, index * period_ns, in lockstep). A
    driver's blocking calls end by `deadline_ns` plus its own receive timeout. `missed`
    cycles were skipped just before this one (an overrun): a simulated plant advances
    through them. `lockstep`: the loop runs on simulated time, where nothing may block; a
    simulated driver that models a hung call advances its own time instead (its sample then
    comes from a later cycle slot, and the loop counts the slots in between as missed).
    """

    index: int = 0
    deadline_ns: int = 0
    start_ns: int = 0
    period_ns: int = 0
    missed: int = 0
    lockstep: bool = False


@dataclass(slots=True)
class GroundTruth:
    """What only a simulation knows, for telemetry and tests (Capabilities.ground_truth)."""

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


Timebase = Literal["host", "simulated", "device"]


@dataclass(frozen=True, slots=True)
class Capabilities:
    """What a driver can do, declared by the driver (valid once it is configured)."""

    paces_loop: bool = False  # read() blocks on a hardware sample clock; the loop does not sleep
    period: float | None = None  # the hardware's actual sample period, s (e.g. as DAQmx coerced it);
                                 # a run refuses to start when it differs from loop.period
    timebase: Timebase = "host"  # what SensorSample.t_ns counts: host monotonic ns, simulated ns,
                                 # or a device clock (only differences are meaningful)
    hardware_safe_state: bool = False  # outputs reach the safe command without the host
    safe_state_timeout: float | None = None  # s after the last write, when hardware_safe_state
    ground_truth: bool = False  # truth() knows the simulated plant's true state


@dataclass(frozen=True, slots=True)
class SensorNoise:
    """What a driver's sensors are, as far as the watchdog's plausibility checks care: the
    resolution and white noise of the pressure and position readings. The checks derive
    their limits from it (how many identical readings are implausible, how far two encoders
    may disagree); `watchdog.sensors` in a config overrides it field by field."""

    pressure_resolution: float  # Pa per ADC step
    pressure_noise: float  # Pa, standard deviation per sample
    encoder_resolution: float  # m per count
    encoder_noise: float  # m, standard deviation before quantisation


@dataclass(frozen=True)
class IoRanges:
    """What a driver's config lets it read and write, so that one check (hal/ioranges.py)
    compares it, before a run, with the joint's supply pressure, the watchdog's limits, the
    stroke and the safe voltages. Each range is (lowest, highest); None: the driver does not
    know (its inputs are not limited, or its config is broken and reported elsewhere). v3.

    `blame` names, per range ("pressure", "position", "start", "output"), the config paths
    (dotted from the root) that set it; `how` says in words how the range arises (for the
    message, e.g. "daqmx.pressure.range 0..5 V through daqmx.pressure.sensor")."""

    pressure: tuple[float, float] | None = None  # Pa abs every pressure input reads without saturating
    position: tuple[float, float] | None = None  # m of piston position every encoder input can report
    start: tuple[float, float] | None = None  # m: where the inputs say the two pistons are at start (x1, x2)
    output: tuple[float, float] | None = None  # V every valve output can write
    step: dict[str, float] = field(default_factory=dict)  # one count of "pressure" (Pa), "position" (m),
                                                          # "output" (V): the coarsest channel's
    blame: dict[str, list[str]] = field(default_factory=dict)
    how: dict[str, str] = field(default_factory=dict)


class Simulation(Protocol):
    """What a scenario does to a simulated plant (`Driver.simulation`): environment events.

    Injected sensor and driver faults are not here: they are part of the simulation's config
    section (`sil.faults`), so they are in the recorded config and in `check-config`'s summary;
    a simulated driver either injects them or refuses them in `from_config`."""

    def set_contact(self, angle: float, stiffness: float | None = None, damping: float | None = None) -> None:
        """Place (or move) the contact at `angle` rad; None keeps the stiffness / damping it had."""

    def remove_contact(self) -> None:
        """Take the contact away (a contact loss)."""


SafeOutcome = Literal["acknowledged", "unacknowledged", "not sent"]


@dataclass(frozen=True)
class SafeConfirmation:
    """What a driver knows of the exit path's safe command (`Driver.confirm_safe`): the device
    said it holds it (`acknowledged`), it did not say so in time (`unacknowledged`), or the
    command never left the host although `write` returned (`not sent`, e.g. a bus-off
    controller that transmits nothing); `detail` says how the driver knows, in a few words."""

    outcome: SafeOutcome
    detail: str = ""


DoctorStatus = Literal["PASS", "WARN", "FAIL"]


@dataclass(frozen=True)
class DoctorCheck:
    """One line of `pneuctl doctor`: a FAIL makes its exit status non-zero; `todo` says what to do."""

    status: DoctorStatus
    name: str
    text: str
    todo: str = ""

    def line(self) -> str:
        return f"{self.status}  {self.name:<11} {self.text}" + (f"; do: {self.todo}" if self.todo else "")


@dataclass
class ConfigCheck:
    """What `Driver.check_config` found: errors as (dotted path in the section, message), and
    summary lines for `pneuctl check-config`."""

    errors: list[tuple[str, str]] = field(default_factory=list)
    summary: list[str] = field(default_factory=list)


class LifecycleState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    CLOSED = "closed"


class DriverError(Exception):
    """A backend failure (device missing, bus off, I/O error): the loop latches a fault."""


class TransientDriverError(DriverError):
    """A failure of one cycle (a late or lost frame, a full TX queue): counted and logged;
    latches a fault only by the watchdog's policy. The loop holds the last command."""


class LifecycleError(RuntimeError):
    """A lifecycle method called in the wrong state: a programming error, never a sensor fault."""


class Driver(ABC):
    """Base of every driver. Subclasses implement `from_config`, the `_on_*` hooks, `read` and
    `write`, and declare `capabilities`."""

    name: ClassVar[str] = ""

    def __init__(self) -> None:
        self.lifecycle = LifecycleState.UNCONFIGURED
        self.safe_command = ValveCommand()

    @classmethod
    @abstractmethod
    def from_config(cls, config: Any) -> Driver:
        """Build the driver from the validated root config (`.loop.period`, `.plant`, the
        driver's own section as an attribute named after `DriverSpec.section`, and for a
        simulated driver the plant simulation's, `hal.registry.SIMULATION.section`)."""

    @classmethod
    def check_config(cls, section: Any, period: float) -> ConfigCheck:
        """Checks of the driver's config section beyond its schema (e.g. a bus-load budget),
        and lines for the summary of `pneuctl check-config`. Must not touch hardware."""
        return ConfigCheck()

    @classmethod
    def sensor_noise(cls, section: Any) -> SensorNoise | None:
        """The sensors this driver reads, from its config section (None: not known here; then
        the simulation's, for a simulated driver, else the shipped sensors). v3."""
        return None

    @classmethod
    def io_ranges(cls, config: Any) -> IoRanges | None:
        """What the validated root `config` lets this driver read and write (the sensors' and
        the outputs' ranges its section gives); None: the driver declares nothing. Checked
        against the joint and the watchdog by `hal.registry.check_start`, so a config whose
        safe voltage the outputs cannot write, or whose supply pressure the inputs cannot
        read, is refused by check-config, not by a run. v3."""
        return None

    @classmethod
    def doctor(cls, config: Any) -> list[DoctorCheck] | None:
        """`pneuctl doctor`'s checks of this machine for the driver (the runtime, the devices and
        channels the validated root `config` names), one DoctorCheck each. May open and close
        the hardware, never write to it. None: the driver declares no checks. v3."""
        return None

    # --- lifecycle -------------------------------------------------------------------
    def _require(self, *states: LifecycleState) -> None:
        if self.lifecycle not in states:
            raise LifecycleError(f"{self.name}: cannot do this while {self.lifecycle.value} "
                                 f"(needs {' or '.join(s.value for s in states)})")

    def configure(self, safe_command: ValveCommand | None = None) -> None:
        """Open the device and check it matches the config; arm the hardware safe state if any.

        A configure that fails releases whatever it had opened (`_on_close`) before the error
        propagates, so a bus or a DAQmx task never leaks; the driver stays UNCONFIGURED.
        """
        self._require(LifecycleState.UNCONFIGURED)
        if safe_command is not None:
            self.safe_command = safe_command
        try:
            self._on_configure()
        except BaseException:
            try:
                self._on_close()
            finally:
                self.lifecycle = LifecycleState.UNCONFIGURED
            raise
        self.lifecycle = LifecycleState.INACTIVE

    def activate(self) -> None:
        """Start I/O. The first write is the safe command, before any read."""
        self._require(LifecycleState.INACTIVE)
        self._on_activate()
        self.lifecycle = LifecycleState.ACTIVE
        self.write(self.safe_command, CycleInfo())

    def deactivate(self) -> None:
        """Command the safe state and stop I/O. Safe to call in any state."""
        if self.lifecycle is LifecycleState.ACTIVE:
            try:
                self.write(self.safe_command, CycleInfo())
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
            # UNCONFIGURED: never configured, or a failed configure that already cleaned up
            if self.lifecycle is not LifecycleState.UNCONFIGURED:
                self._on_close()
            self.lifecycle = LifecycleState.CLOSED

    def __enter__(self) -> Driver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_configure(self) -> None:
        pass

    def _on_activate(self) -> None:
        pass

    def _on_deactivate(self) -> None:
        pass

    def _on_close(self) -> None:
        pass

    def _on_error(self, exc: DriverError) -> None:
        pass

    # --- per cycle (hot path) -------------------------------------------------------------
    @abstractmethod
    def read(self, cycle: CycleInfo) -> SensorSample:
        """The newest sensor sample (the driver's own object, updated in place; read-only to
        the caller). Blocks at most until cycle.deadline_ns plus the driver's receive timeout."""

    @abstractmethod
    def write(self, cmd: ValveCommand, cycle: CycleInfo) -> None:
        """Send valve voltages; they hold until the next write (or the hardware safe state)."""

    # --- faults and state the driver holds ----------------------------------------------------
    @property
    def capabilities(self) -> Capabilities:
        return Capabilities()

    def on_error(self, exc: DriverError) -> None:
        """The loop caught `exc` from read or write; the driver may react (e.g. stop sending)."""
        self._on_error(exc)

    def clear_fault(self) -> tuple[bool, str]:
        """Called when a reset is accepted: (True, "") when the hardware allows outputs again,
        (False, reason) to refuse the reset (e.g. a hardware watchdog still expired)."""
        return True, ""

    def confirm_safe(self, timeout: float) -> SafeConfirmation | None:
        """After the exit path's safe command was written (while ACTIVE): whether the device
        holds it, waiting at most `timeout` s (not the hot path). None: this driver cannot
        tell (the default); the runtime then reports the command as sent. Must not raise."""
        return None

    def diagnostics(self) -> dict[str, int | float | str]:
        """A small mapping of counters and states (error frames, bus state, lost samples),
        recorded in the event log in the loop's slack time when it changes."""
        return {}

    def truth(self) -> GroundTruth | None:
        """Ground truth at the last read when capabilities.ground_truth; None otherwise."""
        return None

    @property
    def simulation(self) -> Simulation | None:
        """The simulated plant a scenario's environment events act on, for a driver whose spec
        is `simulated`; None otherwise. Valid from construction on. v3."""
        return None
