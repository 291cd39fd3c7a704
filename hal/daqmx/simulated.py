"""SIMULATION ONLY: a simulated NI-DAQmx device behind nidaqmx's interpreter layer, backed by the SIL plant.

`nidaqmx` reaches NI's C library through one interpreter object (`LibraryInterpreter`; NI's
own unit tests replace it with a mock through `nidaqmx.utils._select_interpreter`). This
module replaces only that object: `SimulatedInterpreter` answers the same calls from a
`SimulatedDevice`, so nidaqmx's real `Task`, channel collections, `Timing`, `InStream`,
stream readers and writers, `System`/`Device` and `WatchdogTask` run unchanged, exactly as
they would on the rig. What the device does:

- every physical channel the config names exists (unless a test removes it), on devices that
  have ai0..ai31, ao0..ao3 and ctr0..ctr3, can do hardware-timed single point (HWTSP) and
  have a watchdog timer (both can be switched off to test the errors);
- the ai task's sample clock is the clock: each tick advances the plant by one period with
  the analog outputs as they were during it; the rate is coerced to 100 MHz / N, as an X
  series timebase does;
- pressures become sensor voltages through the inverse of the configured scaling (the plant's
  sensor model adds its noise first), then a 16-bit ADC over the input range quantises them;
  piston positions become counter values (ticks) through the inverse encoder scaling;
- analog outputs drive the plant's valves. In HWTSP a write takes effect at the *next*
  sample clock (`ao_update="next_clock"`, as the hardware does; the `sil` driver's valves
  act from the cycle they are written in: `ao_update="immediate"` reproduces that);
  on-demand writes act at once; a stopped task holds its last value;
- the watchdog timer expires when it has not been reset for its timeout: the outputs go to
  its expiration states by themselves and writes fail with DAQmx -200678 until the
  expiration is cleared (`refuse_clear` keeps it from clearing, to test a refused reset);
- a read that comes after the next sample clock returns the newest sample and reports the
  late-cycle code -209800 (or, with `late_as="warning"`, the warning 209800 with the data);
- `remove()` unplugs it: from then on every call on its tasks fails with DAQmx's
  DeviceRemoved (-200045), as a USB device pulled out mid-run does, reads, writes, stops and
  clears alike; the outputs are then the device's without a host (`outputs` keeps the last).

Time: in lockstep (`pneuctl sim`, tests) the device runs on simulated time: a read "waits"
by advancing the clock one tick, the host's time is the tick's time plus a fixed transport
delay, and `stall(seconds)` makes the host's next read that much later (the plant runs on
meanwhile). In real time (`pneuctl run` with driver daqmx-sim) ticks come from the
monotonic clock and a read sleeps until its tick. Lockstep or real time is taken from the
loop's first `CycleInfo`.

What is verified only against this device, never against NI hardware, is listed in the
README (section "NI-DAQ rig").
"""

from __future__ import annotations

import abc
import contextlib
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

from hal.configfile import ConfigError
from hal.contract import Capabilities, CycleInfo, DoctorCheck, GroundTruth, SensorSample, Simulation
from hal.daqmx.config import DaqmxConfig, device_of
from hal.daqmx.driver import DaqmxDriver, import_nidaqmx
from hal.daqmx.scaling import EncoderScale, PressureScale
from hal.model.params import ModelParams
from hal.sil.plant import Plant
from hal.sil.simulation import section_of

DEVICE_REMOVED = -200045  # nidaqmx.error_codes.DAQmxErrors.DEVICE_REMOVED
TIMEBASE_HZ = 100e6  # sample clock timebase of an X series device: rates are 100 MHz / N
PRODUCT = "Simulated PCIe-6363 (pneuctl)"
AI_RANGES = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)  # bipolar input ranges, V (X series)

# DAQmx attribute ids nidaqmx asks for (from nidaqmx's generated code)
A_TASK_NAME, A_TASK_CHANNELS = 0x1276, 0x1273
A_SAMP_CLK_RATE, A_SAMP_CLK_TERM, A_SAMP_TIMING_TYPE = 0x1344, 0x2F1B, 0x1347
A_SAMPLES_ACQUIRED = 0x192A
A_WD_EXPIRED, A_WD_TIMEOUT = 0x21A8, 0x21A9
A_SYS_DEVICES, A_SYS_MAJOR, A_SYS_MINOR, A_SYS_UPDATE = 0x193B, 0x1272, 0x1923, 0x2F22
A_DEV_PRODUCT, A_DEV_AI, A_DEV_AO, A_DEV_CI = 0x631, 0x231E, 0x231F, 0x2324
A_DEV_AI_MODES, A_DEV_AO_MODES, A_DEV_CI_MODES = 0x2FDC, 0x2FDD, 0x2FDE
A_DEV_AI_MAX_MULTI, A_DEV_AI_MAX_SINGLE, A_DEV_AI_MIN = 0x298D, 0x298C, 0x298E
A_DEV_SIMULATED = 0x22CA

HWTSP, FINITE, CONTINUOUS = 12522, 10178, 10123
ON_DEMAND, SAMPLE_CLOCK = 10390, 10388
WDT_RESET, WDT_CLEAR = 0, 1
TASK_START, TASK_STOP, TASK_VERIFY, TASK_COMMIT = 0, 1, 2, 3
DECODING_TICKS = {10090: 1, 10091: 2, 10092: 4, 10313: 1}


@dataclass
class _Handle:
    """A task handle (nidaqmx only passes it back and hashes it)."""

    value: int


@dataclass
class _SimTask:
    name: str
    kind: str = ""  # "ai", "ci", "ao", "wd"
    channels: list[str] = field(default_factory=list)
    ranges: list[tuple[float, float]] = field(default_factory=list)
    ticks_per_pulse: int = 4
    timing: int = ON_DEMAND
    mode: int = FINITE
    rate: float = 0.0
    source: str = ""
    running: bool = False
    committed: bool = False
    device: str = ""
    # watchdog tasks
    timeout: float = 0.0
    states: dict[str, float] = field(default_factory=dict)
    last_reset_ns: int = 0
    expired: bool = False


class SimulatedDevice:
    """The simulated devices and their shared sample clock (see the module docstring)."""

    def __init__(self, plant: Plant, cfg: DaqmxConfig, period: float, p_atm: float, *,
                 lockstep: bool | None = None, ao_update: Literal["next_clock", "immediate"] = "next_clock",
                 adc_bits: int | None = 16, transport_ns: int = 20_000, hwtsp: bool = True,
                 watchdog: bool = True, max_rate: float = 100e3, min_rate: float = 0.0233,
                 missing: tuple[str, ...] = (), devices: dict[str, dict[str, list[str]]] | None = None,
                 late_as: Literal["error", "warning"] = "error", refuse_clear: bool = False):
        self.nx = import_nidaqmx()
        self.plant = plant
        self.cfg = cfg
        self.period = period
        self.pressure_scale = PressureScale.from_sensor(cfg.pressure.sensor, p_atm)
        self.encoder_scales = {cfg.encoders.x1.counter.lower(): (EncoderScale.from_encoder(cfg.encoders.x1), 0),
                               cfg.encoders.x2.counter.lower(): (EncoderScale.from_encoder(cfg.encoders.x2), 1)}
        self.lockstep = lockstep
        self.ao_update = ao_update
        self.adc_bits = adc_bits
        self.transport_ns = transport_ns
        self.hwtsp = hwtsp
        self.watchdog = watchdog
        self.max_rate = max_rate
        self.min_rate = min_rate
        self.late_as = late_as
        self.refuse_clear = refuse_clear
        self.removed = False
        if devices is None:
            devices = {}
            for ch in cfg.named_channels().values():
                d = device_of(ch)
                devices.setdefault(d, {"ai": [f"{d}/ai{i}" for i in range(32)],
                                       "ao": [f"{d}/ao{i}" for i in range(4)],
                                       "ci": [f"{d}/ctr{i}" for i in range(4)]})
        gone = {m.lower() for m in missing}
        self.devices = {d: {k: [c for c in v if c.lower() not in gone] for k, v in kinds.items()}
                        for d, kinds in devices.items() if d.lower() not in gone}
        self.tasks: dict[int, _SimTask] = {}
        self._next = 1
        self.start_order: list[str] = []  # task names in the order they were started (tests check it)
        self.calls: dict[str, int] = {}  # interpreter calls by name while the master runs (bench, tests)
        # the clock
        self.master: _SimTask | None = None
        self.tick = -1  # the last sample clock tick that happened (-1: none yet)
        self.returned = -1  # the tick of the sample the last ai read returned
        self.origin_ns = 0  # host time of tick 0
        self.host_t = 0  # lockstep: the host's simulated time now
        self._stall_ns = 0
        self.ao_active = [5.0, 5.0]
        self.ao_pending: list[float] | None = None
        self.ao_channels: list[str] = []
        self.volts = [0.0, 0.0, 0.0, 0.0]  # the ai sample latched at the last tick read
        self.counts = [0.0, 0.0]  # the counter values latched with it
        self._sample = SensorSample()
        self.reads = 0

    # --- time -------------------------------------------------------------------------------------
    def host_ns(self) -> int:
        """The host's clock: simulated in lockstep, monotonic in real time."""
        if self.lockstep is False:
            return time.monotonic_ns()
        return self.host_t

    def tick_ns(self, m: int) -> int:
        return self.origin_ns + round(m * self.period * 1e9)

    def remove(self) -> None:
        """Unplug the device: every later call on its tasks fails with DeviceRemoved."""
        self.removed = True

    def stall(self, seconds: float) -> None:
        """Lockstep: the host's next read comes `seconds` late (a hung process, a host stall)."""
        self._stall_ns += round(seconds * 1e9)

    def run_for(self, seconds: float) -> None:
        """Lockstep: the device's clock runs on for `seconds` with nobody reading or writing (the
        loop's process hung or died): the plant moves, the watchdog may expire."""
        self.host_t += round(seconds * 1e9)
        self._catch_up(self._tick_at(self.host_t))

    def _tick_at(self, t_ns: int) -> int:
        if self.master is None or not self.master.running:
            return self.tick
        return (t_ns - self.origin_ns) // round(self.period * 1e9)

    def _catch_up(self, m: int) -> None:
        """Let the sample clock tick up to tick m: the plant advances one period per tick with the
        outputs as they were, then a pending HWTSP write takes effect, then the watchdog."""
        while self.tick < m:
            if self.tick >= 0:
                u1, u2 = self.ao_active
                self.plant.advance(u1, u2, self.period)
            self.tick += 1
            if self.ao_pending is not None:
                self.ao_active = self.ao_pending
                self.ao_pending = None
            self._check_watchdog(self.tick_ns(self.tick))

    def _check_watchdog(self, now: int) -> None:
        for t in self.tasks.values():
            if t.kind == "wd" and t.running and not t.expired and now - t.last_reset_ns > t.timeout * 1e9:
                t.expired = True
                self.ao_active = [t.states.get(ch.lower(), u) for ch, u in zip(self.ao_channels, self.ao_active)]
                self.ao_pending = None

    def _expired(self) -> bool:
        return any(t.kind == "wd" and t.expired for t in self.tasks.values())

    # --- what the sensors give ----------------------------------------------------------------------
    def _latch(self) -> None:
        """Measure the plant now (the sample of the current tick): volts and counts."""
        s = self.plant.measure(self._sample)
        ps = self.pressure_scale
        ai = self.master
        assert ai is not None
        for i, p in enumerate((s.p11, s.p12, s.p21, s.p22)):
            self.volts[i] = self._adc(ps.volts(p), ai.ranges[i])
        for t in self.tasks.values():
            if t.kind == "ci":
                scale, i = self.encoder_scales[t.channels[0].lower()]
                self.counts[i] = float(scale.ticks(s.x1 if i == 0 else s.x2))

    def _adc(self, v: float, rng: tuple[float, float]) -> float:
        """The ADC of the input range that holds [min_val, max_val]: clipped, quantised."""
        span = next((r for r in AI_RANGES if -r <= rng[0] and rng[1] <= r), AI_RANGES[-1])
        v = min(max(v, -span), span)
        if self.adc_bits is None:
            return v
        lsb = 2 * span / 2 ** self.adc_bits
        return min(-span + round((v + span) / lsb) * lsb, span - lsb)

    def coerce(self, rate: float) -> float:
        return TIMEBASE_HZ / max(1, round(TIMEBASE_HZ / rate))

    # --- the truth -----------------------------------------------------------------------------------
    @property
    def outputs(self) -> tuple[float, float]:
        """The voltages the valves get now."""
        return self.ao_active[0], self.ao_active[1]

    @property
    def watchdog_task(self) -> _SimTask | None:
        return next((t for t in self.tasks.values() if t.kind == "wd"), None)

    # --- nidaqmx pointed at this device ---------------------------------------------------------------
    def interpreter(self) -> SimulatedInterpreter:
        return SimulatedInterpreter(self)

    @contextlib.contextmanager
    def installed(self) -> Iterator[SimulatedInterpreter]:
        """nidaqmx objects created inside get the simulated interpreter (and keep it)."""
        from nidaqmx import utils

        interp = self.interpreter()
        real = utils._select_interpreter

        def select(grpc_options: Any = None, interpreter: Any = None) -> Any:
            return interpreter or interp

        utils._select_interpreter = select
        try:
            yield interp
        finally:
            utils._select_interpreter = real


def _names(channels: list[str]) -> str:
    return ", ".join(channels)


class SimulatedInterpreter:
    """The calls nidaqmx makes into the C library, answered by a SimulatedDevice.

    Built on nidaqmx's BaseInterpreter (so `isinstance` checks hold); every call this device
    does not simulate raises NotImplementedError naming it, so a test never passes on a call
    that silently did nothing."""

    def __init__(self, device: SimulatedDevice):
        self.dev = device
        self.nx = device.nx

    # --- errors the way LibraryInterpreter.check_for_error reports them -----------------------------
    def _error(self, code: int, text: str, task: _SimTask | None = None, read: int | None = None,
               written: int | None = None) -> BaseException:
        E = self.nx.errors
        msg = f"{text}\n\nTask Name: {task.name if task else ''}\n\nStatus Code: {code}"
        if read is not None:
            return E.DaqReadError(msg, code, read)
        if written is not None:
            return E.DaqWriteError(msg, code, written)
        return E.DaqError(msg, code)

    def _warn(self, code: int, text: str) -> None:
        warnings.warn(self.nx.errors.DaqWarning(text, code), stacklevel=3)

    def _task(self, handle: _Handle) -> _SimTask:
        if self.dev.removed:
            raise self._error(DEVICE_REMOVED, "The device has been removed or is no longer available (simulated: "
                              "SimulatedDevice.remove).")
        t = self.dev.tasks.get(handle.value)
        if t is None:
            raise self._error(-200088, "Task specified is invalid or does not exist.")
        return t

    def _count(self, name: str) -> None:
        c = self.dev.calls
        c[name] = c.get(name, 0) + 1

    @property
    def driver_version(self) -> Any:
        return self.nx.types.DriverVersion(24, 8, 0)

    def hash_task_handle(self, task_handle: _Handle) -> int:
        return hash(task_handle.value)

    # --- system and devices ------------------------------------------------------------------------
    def get_system_info_attribute_string(self, attribute: int) -> str:
        if attribute == A_SYS_DEVICES:
            return ", ".join(self.dev.devices)
        raise NotImplementedError(f"simulated DAQmx: system attribute 0x{attribute:X}")

    def get_system_info_attribute_uint32(self, attribute: int) -> int:
        return {A_SYS_MAJOR: 24, A_SYS_MINOR: 8, A_SYS_UPDATE: 0}[attribute]

    def _device(self, name: str) -> dict[str, list[str]]:
        for d, kinds in self.dev.devices.items():
            if d.lower() == name.lower():
                return kinds
        raise self._error(-200220, f"Device identifier is invalid.\nDevice Specified: {name}")

    def get_device_attribute_string(self, device_name: str, attribute: int) -> str:
        kinds = self._device(device_name)
        if attribute == A_DEV_PRODUCT:
            return PRODUCT
        key = {A_DEV_AI: "ai", A_DEV_AO: "ao", A_DEV_CI: "ci"}.get(attribute)
        if key is None:
            raise NotImplementedError(f"simulated DAQmx: device attribute 0x{attribute:X}")
        return _names(kinds[key])

    def get_device_attribute_int32_array(self, device_name: str, attribute: int) -> list[int]:
        self._device(device_name)
        if attribute in (A_DEV_AI_MODES, A_DEV_AO_MODES, A_DEV_CI_MODES):
            return [FINITE, CONTINUOUS] + ([HWTSP] if self.dev.hwtsp else [])
        raise NotImplementedError(f"simulated DAQmx: device attribute 0x{attribute:X}")

    def get_device_attribute_double(self, device_name: str, attribute: int) -> float:
        self._device(device_name)
        if attribute in (A_DEV_AI_MAX_MULTI, A_DEV_AI_MAX_SINGLE):
            return self.dev.max_rate
        if attribute == A_DEV_AI_MIN:
            return self.dev.min_rate
        raise NotImplementedError(f"simulated DAQmx: device attribute 0x{attribute:X}")

    def get_device_attribute_bool(self, device_name: str, attribute: int) -> bool:
        self._device(device_name)
        if attribute == A_DEV_SIMULATED:
            return True
        raise NotImplementedError(f"simulated DAQmx: device attribute 0x{attribute:X}")

    # --- tasks and channels ------------------------------------------------------------------------
    def create_task(self, session_name: str) -> tuple[_Handle, bool]:
        h = _Handle(self.dev._next)
        self.dev._next += 1
        name = session_name or f"_unnamedTask<{h.value}>"
        if any(t.name == name for t in self.dev.tasks.values()):
            raise self._error(-50103, f"The specified resource is reserved (a task named {name} exists).")
        self.dev.tasks[h.value] = _SimTask(name)
        return h, True

    def get_task_attribute_string(self, task: _Handle, attribute: int) -> str:
        t = self._task(task)
        if attribute == A_TASK_NAME:
            return t.name
        if attribute == A_TASK_CHANNELS:
            return _names(t.channels)
        raise NotImplementedError(f"simulated DAQmx: task attribute 0x{attribute:X}")

    def internal_get_last_created_chan(self) -> str:
        raise NotImplementedError  # nidaqmx falls back to its own naming (as with an older DAQmx)

    def _add(self, task: _Handle, kind: str, channel: str, rng: tuple[float, float] = (0.0, 0.0)) -> _SimTask:
        t = self._task(task)
        dev = self._device(device_of(channel)) if "/" in channel else None
        key = {"ai": "ai", "ao": "ao", "ci": "ci"}[kind]
        if dev is None or channel.lower() not in {c.lower() for c in dev[key]}:
            raise self._error(-200170, f"Physical channel specified does not exist on this device.\n"
                              f"Physical Channel Name: {channel}", t)
        if t.kind and t.kind != kind:
            raise self._error(-200559, "Task cannot contain a channel of the specified type.", t)
        t.kind = kind
        t.device = device_of(channel)
        t.channels.append(channel)
        t.ranges.append(rng)
        return t

    def create_ai_voltage_chan(self, task: _Handle, physical_channel: str, name_to_assign_to_channel: str,
                               terminal_config: int, min_val: float, max_val: float, units: int,
                               custom_scale_name: str) -> None:
        self._add(task, "ai", physical_channel, (min_val, max_val))

    def create_ao_voltage_chan(self, task: _Handle, physical_channel: str, name_to_assign_to_channel: str,
                               min_val: float, max_val: float, units: int, custom_scale_name: str) -> None:
        self._add(task, "ao", physical_channel, (min_val, max_val))
        self.dev.ao_channels = self._task(task).channels

    def create_ci_lin_encoder_chan(self, task: _Handle, counter: str, name_to_assign_to_channel: str,
                                   decoding_type: int, zidx_enable: bool, zidx_val: float, zidx_phase: int,
                                   units: int, dist_per_pulse: float, initial_pos: float,
                                   custom_scale_name: str) -> None:
        t = self._add(task, "ci", counter)
        if len(t.channels) > 1:
            raise self._error(-200147, "Hardware-timed counter tasks hold one counter channel each.", t)
        t.ticks_per_pulse = DECODING_TICKS[decoding_type]

    # --- timing -------------------------------------------------------------------------------------
    def cfg_samp_clk_timing(self, task: _Handle, rate: float, source: str, active_edge: int, sample_mode: int,
                            samps_per_chan: int) -> None:
        t = self._task(task)
        if sample_mode == HWTSP and not self.dev.hwtsp:
            raise self._error(-200077, "Requested value is not a supported value for this property.\n"
                              "Property: DAQmx_SampQuant_SampMode\nRequested Value: DAQmx_Val_HWTimedSinglePoint", t)
        if rate > self.dev.max_rate:
            raise self._error(-200332, f"Sampling rate is too high for the number of channels specified.\n"
                              f"Requested Value: {rate:g}\nMaximum Value: {self.dev.max_rate:g}", t)
        t.timing, t.mode, t.rate, t.source, t.committed = SAMPLE_CLOCK, sample_mode, self.dev.coerce(rate), \
            source, False

    def get_timing_attribute_double(self, task: _Handle, attribute: int) -> float:
        t = self._task(task)
        if attribute == A_SAMP_CLK_RATE:
            return t.rate
        raise NotImplementedError(f"simulated DAQmx: timing attribute 0x{attribute:X}")

    def get_timing_attribute_string(self, task: _Handle, attribute: int) -> str:
        t = self._task(task)
        if attribute == A_SAMP_CLK_TERM:
            return f"/{t.device}/{t.kind}/SampleClock"
        raise NotImplementedError(f"simulated DAQmx: timing attribute 0x{attribute:X}")

    def get_timing_attribute_int32(self, task: _Handle, attribute: int) -> int:
        t = self._task(task)
        if attribute == A_SAMP_TIMING_TYPE:
            return t.timing
        raise NotImplementedError(f"simulated DAQmx: timing attribute 0x{attribute:X}")

    def set_timing_attribute_int32(self, task: _Handle, attribute: int, value: int) -> None:
        t = self._task(task)
        if attribute != A_SAMP_TIMING_TYPE:
            raise NotImplementedError(f"simulated DAQmx: timing attribute 0x{attribute:X}")
        if t.running:
            raise self._error(-200557, "Specified property cannot be set while the task is running.", t)
        t.timing = value
        if value == ON_DEMAND:
            t.mode = FINITE
        t.committed = False

    def _master_clock(self) -> str | None:
        m = next((t for t in self.dev.tasks.values() if t.kind == "ai" and t.timing == SAMPLE_CLOCK), None)
        return f"/{m.device}/ai/SampleClock".lower() if m is not None else None

    def _verify(self, t: _SimTask) -> None:
        if t.timing == SAMPLE_CLOCK and t.kind in ("ci", "ao"):
            if t.kind == "ci" and not t.source:
                raise self._error(-200303, "An external sample clock source must be specified for this "
                                  "application (counters have no sample clock of their own).", t)
            if t.source and t.source.lower() != self._master_clock():
                raise self._error(-89125, f"No registered trigger lines could be found between the devices in "
                                  f"the route.\nSource Terminal: {t.source}", t)
        t.committed = True

    def task_control(self, task: _Handle, action: int) -> None:
        t = self._task(task)
        if action in (TASK_VERIFY, TASK_COMMIT):
            self._verify(t)
        elif action == TASK_START:
            self.start_task(task)
        elif action == TASK_STOP:
            self.stop_task(task)

    def start_task(self, task: _Handle) -> None:
        t = self._task(task)
        dev = self.dev
        if t.running:
            return
        if t.kind == "wd":
            t.running = True
            t.last_reset_ns = dev.host_ns()
            dev.start_order.append(t.name)
            return
        self._verify(t)
        t.running = True
        dev.start_order.append(t.name)
        if t.kind == "ai" and t.timing == SAMPLE_CLOCK:
            dev.master = t
            dev.calls.clear()
            if dev.lockstep is False:
                dev.origin_ns = time.monotonic_ns() + round(dev.period * 1e9)
            else:
                dev.origin_ns = dev.host_t
            dev.tick = dev.returned = -1

    def stop_task(self, task: _Handle) -> None:
        t = self._task(task)
        t.running = False
        if t is self.dev.master:
            self.dev.master = None
        if t.kind == "ao":
            self.dev.ao_pending = None  # a stopped HWTSP output holds what it generated last

    def clear_task(self, task: _Handle) -> None:
        t = self._task(task)
        self.stop_task(task)
        del self.dev.tasks[task.value]
        if t.kind == "wd":
            t.expired = False

    def is_task_done(self, task: _Handle) -> bool:
        return not self._task(task).running

    # --- reading ------------------------------------------------------------------------------------
    def read_analog_f64(self, task: _Handle, num_samps_per_chan: int, timeout: float, fill_mode: int,
                        read_array: Any) -> tuple[Any, int]:
        self._count("read_analog_f64")
        t = self._task(task)
        dev = self.dev
        if not t.running or t is not dev.master:
            raise self._error(-200473, "Read cannot be performed when the task is not started (this simulated "
                              "device reads hardware-timed single point only).", t, read=0)
        want = dev.returned + 1  # HWTSP: the sample of the next clock after the last one read
        late = False
        if dev.lockstep is False:
            now = time.monotonic_ns()
            due = dev.tick_ns(want)
            if now < due:
                rest = due - now
                if rest > 200_000:
                    time.sleep((rest - 200_000) / 1e9)
                while time.monotonic_ns() < due:
                    pass
                m = want
            else:
                m = dev._tick_at(now)
        else:
            arrival = dev.host_t + dev._stall_ns
            dev._stall_ns = 0
            due = dev.tick_ns(want)
            if arrival <= due:
                m = want
                dev.host_t = due + dev.transport_ns
            else:
                m = max(want, dev._tick_at(arrival))
                dev.host_t = arrival + dev.transport_ns
        late = m >= want + 1 and dev.returned >= 0
        dev._catch_up(m)
        dev._latch()
        dev.returned = m
        dev.reads += 1
        read_array[:4] = dev.volts
        if late:
            text = "DAQmx Read did not complete before the arrival of the next sample clock which indicates " \
                   "that your program is not keeping up with the hardware clock."
            if dev.late_as == "warning":
                self._warn(209800, text)
            else:
                raise self._error(-209800, text, t, read=1)
        return read_array, 1

    def read_counter_scalar_f64(self, task: _Handle, timeout: float) -> float:
        self._count("read_counter_scalar_f64")
        t = self._task(task)
        if not t.running:
            raise self._error(-200473, "Read cannot be performed when the task is not started.", t)
        _, i = self.dev.encoder_scales[t.channels[0].lower()]
        return self.dev.counts[i]

    def get_read_attribute_uint64(self, task: _Handle, attribute: int) -> int:
        self._count("get_read_attribute_uint64")
        t = self._task(task)
        if attribute != A_SAMPLES_ACQUIRED:
            raise NotImplementedError(f"simulated DAQmx: read attribute 0x{attribute:X}")
        dev = self.dev
        if t is not dev.master:
            return 0
        if dev.lockstep is False:  # live, as on hardware: a clock may have ticked since the read
            dev._catch_up(dev._tick_at(time.monotonic_ns()))
        return dev.tick + 1

    def get_read_attribute_uint32(self, task: _Handle, attribute: int) -> int:
        t = self._task(task)
        if attribute == 0x217B:  # number of channels (stream readers' shape check)
            return len(t.channels)
        raise NotImplementedError(f"simulated DAQmx: read attribute 0x{attribute:X}")

    # --- writing ------------------------------------------------------------------------------------
    def write_analog_f64(self, task: _Handle, num_samps_per_chan: int, auto_start: bool, timeout: float,
                         data_layout: int, write_array: Any) -> int:
        self._count("write_analog_f64")
        t = self._task(task)
        dev = self.dev
        if dev.lockstep is False:
            dev._catch_up(dev._tick_at(time.monotonic_ns()))
        if dev._expired():
            raise self._error(-200678, "Write failed, because the watchdog timer expired.", t, written=0)
        vals = [float(v) for v in write_array[:len(t.channels)]]
        for v, (lo, hi) in zip(vals, t.ranges):
            if not lo <= v <= hi:
                raise self._error(-200561, f"Attempted writing analog data that is too large or too small.\n"
                                  f"Value: {v:g}, Range: {lo:g} to {hi:g}", t, written=0)
        if t.timing == ON_DEMAND:
            if not t.running and not auto_start:
                raise self._error(-200473, "Write cannot be performed when the task is not started.", t,
                                  written=0)
            dev.ao_active = vals
            dev.ao_pending = None
        elif dev.ao_update == "immediate":
            dev.ao_active = vals
        else:
            dev.ao_pending = vals  # HWTSP: generated at the next sample clock
        return 1

    def get_write_attribute_uint32(self, task: _Handle, attribute: int) -> int:
        t = self._task(task)
        if attribute == 0x217E:  # number of channels
            return len(t.channels)
        raise NotImplementedError(f"simulated DAQmx: write attribute 0x{attribute:X}")

    # --- the watchdog ------------------------------------------------------------------------------
    def create_watchdog_timer_task_ex(self, device_name: str, session_name: str, timeout: float
                                      ) -> tuple[_Handle, bool]:
        self._device(device_name)
        if not self.dev.watchdog:
            raise self._error(-200662, f"Watchdog timer is not supported by this device.\nDevice: {device_name}")
        h, new = self.create_task(session_name)
        t = self.dev.tasks[h.value]
        t.kind, t.timeout, t.device = "wd", timeout, device_name
        return h, new

    def cfg_watchdog_ao_expir_states(self, task: _Handle, channel_names: str, expir_state_array: Any,
                                     output_type_array: Any) -> None:
        from nidaqmx.utils import unflatten_channel_string  # nidaqmx sends "Dev1/ao0:1"

        t = self._task(task)
        for ch, v in zip(unflatten_channel_string(channel_names), list(expir_state_array)):
            if device_of(ch).lower() != t.device.lower():
                raise self._error(-200170, f"Physical channel specified does not exist on this device.\n"
                                  f"Physical Channel Name: {ch}", t)
            t.states[ch.lower()] = float(v)

    def control_watchdog_task(self, task: _Handle, action: int) -> None:
        self._count("control_watchdog_task")
        t = self._task(task)
        dev = self.dev
        now = dev.host_ns()
        if dev.lockstep is False:
            dev._catch_up(dev._tick_at(now))
        if action == WDT_RESET:
            if t.expired:
                raise self._error(-200644, "Watchdog timer cannot be reset while it is expired; clear the "
                                  "expiration first.", t)
            t.last_reset_ns = now
        elif action == WDT_CLEAR:
            if not dev.refuse_clear:
                t.expired = False
                t.last_reset_ns = now

    def get_watchdog_attribute_bool(self, task: _Handle, lines: str, attribute: int) -> bool:
        t = self._task(task)
        if attribute == A_WD_EXPIRED:
            if not t.running:
                raise self._error(-200983, "This property can be read only while the task is running.", t)
            return t.expired
        raise NotImplementedError(f"simulated DAQmx: watchdog attribute 0x{attribute:X}")

    def get_watchdog_attribute_double(self, task: _Handle, lines: str, attribute: int) -> float:
        t = self._task(task)
        if attribute == A_WD_TIMEOUT:
            return t.timeout
        raise NotImplementedError(f"simulated DAQmx: watchdog attribute 0x{attribute:X}")


def _not_simulated(name: str) -> Any:
    def call(self: Any, *args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError(f"simulated DAQmx device: {name} is not simulated")

    call.__name__ = name
    return call


def _complete_interpreter() -> None:
    """Make SimulatedInterpreter a BaseInterpreter whose every other call says it is not simulated."""
    nx = import_nidaqmx()
    from nidaqmx._base_interpreter import BaseInterpreter

    global SimulatedInterpreter
    ns = {k: v for k, v in vars(SimulatedInterpreter).items() if k not in ("__dict__", "__weakref__")}
    for name in getattr(BaseInterpreter, "__abstractmethods__", ()):
        if name not in ns:
            ns[name] = _not_simulated(name)
    cls = type("SimulatedInterpreter", (BaseInterpreter,), ns)
    abc.update_abstractmethods(cls)
    SimulatedInterpreter = cls  # type: ignore[misc,assignment]
    del nx


with contextlib.suppress(ConfigError):  # without nidaqmx the module still imports (its users fail clearly)
    _complete_interpreter()


class SimulatedDaqmxDriver(DaqmxDriver):
    """The `daqmx` driver on a SimulatedDevice: the whole nidaqmx path, the SIL plant behind it.

    Registered as `driver: daqmx-sim`, a simulated driver: it reads the plant simulation's
    section (`sil:`: the plant's initial state, sensors, contact, seed; so every scenario and
    check of the simulated plant applies), scenarios run on it (their environment events act on
    its plant, `simulation`), and its own section is the rig's `daqmx:` (channels and scaling),
    as for `daqmx`.
    """

    name = "daqmx-sim"
    # SimulatedDevice options for drivers built from a config (tests and benchmarks set them,
    # e.g. ao_update="immediate" to compare with the sil driver)
    device_options: dict[str, Any] = {}

    def __init__(self, cfg: DaqmxConfig, period: float, p_atm: float, device: SimulatedDevice):
        super().__init__(cfg, period, p_atm, host_clock=device.host_ns)
        self.device = device
        self.plant = device.plant
        self._truth = GroundTruth()

    @classmethod
    def from_config(cls, config: Any, **device_options: Any) -> SimulatedDaqmxDriver:
        section = getattr(config, "daqmx", None)
        if section is None:
            raise ConfigError("daqmx: driver daqmx-sim needs a daqmx: section (the rig's channels and scaling, "
                              "e.g. extends: [rig.yaml, sil.yaml])")
        chk = DaqmxDriver.check_config(section, config.loop.period)
        if chk.errors:
            raise ConfigError([f"daqmx.{p}: {m}" for p, m in chk.errors])
        sil = section_of(config)
        if sil.faults:
            raise ConfigError("sil.faults: the daqmx-sim driver does not inject the sil driver's faults (its "
                              "device simulates late reads and the watchdog instead); run them with driver: sil")
        P = ModelParams.from_config(config.plant)
        plant = Plant(P, sil)
        dev = SimulatedDevice(plant, section, config.loop.period, P.P_atm, **{**cls.device_options, **device_options})
        return cls(section, config.loop.period, P.P_atm, dev)

    @classmethod
    def doctor(cls, config: Any) -> list[DoctorCheck] | None:
        from hal.daqmx.doctor import checks

        return checks(config, simulated=True)

    @property
    def capabilities(self) -> Capabilities:
        c = super().capabilities
        # the simulated device's clock is the plant's simulated time; lockstep follows it
        return Capabilities(paces_loop=c.paces_loop, period=c.period, timebase="simulated",
                            hardware_safe_state=c.hardware_safe_state, safe_state_timeout=c.safe_state_timeout,
                            ground_truth=True)

    @contextlib.contextmanager
    def _interpreter_scope(self) -> Iterator[None]:
        with self.device.installed():
            yield

    def read(self, cycle: CycleInfo) -> SensorSample:
        dev = self.device
        if dev.lockstep is None:  # the loop's first cycle says whether it runs on simulated time
            dev.lockstep = cycle.lockstep
            if not cycle.lockstep:
                for t in dev.tasks.values():
                    if t.kind == "wd":
                        t.last_reset_ns = time.monotonic_ns()
        return super().read(cycle)

    def truth(self) -> GroundTruth:
        return self.plant.truth(self._truth)

    @property
    def simulation(self) -> Simulation:
        return self.plant


__all__ = ["SimulatedDaqmxDriver", "SimulatedDevice", "SimulatedInterpreter"]
