"""The `daqmx` driver: NI-DAQmx hardware through NI's `nidaqmx` package.

Tasks (all hardware-timed single point, HWTSP, at the loop rate on one sample clock):

    ai    the four pressure inputs; its sample clock is the one every task uses
    ci1   encoder of piston 1 (a counter task per counter: most devices allow one counter
    ci2   encoder of piston 2  input channel per hardware-timed task)
    ao    the two valve outputs
    wd    the device's watchdog timer (nidaqmx.system.watchdog.WatchdogTask), where it has one

The slave tasks (ao, ci1, ci2) take `ai/SampleClock` as their clock and are started before
it; the ai task starts at the first read, so the loop's first cycle is the clock's first
sample instead of a late read of a clock that started during set-up. The read of the ai
task blocks until the next sample clock: it paces the loop (`Capabilities.paces_loop`), at
the rate the device coerced (`Capabilities.period`; the session refuses to run when it is
not `loop.period`). A sample's index is the ai task's samples acquired, its time that index
times the sample period (the device's timebase), so the loop's `DriverPacedClock` sees the
samples nobody read and how late each one reached the host.

Late cycles: DAQmx reports a read or write that missed its sample clock with the codes
209800-209803, as errors or (when the task converts them) as warnings. Every DaqWarning is
turned into an exception while the driver is configured (a warnings filter), so none passes
silently; a late read raises `TransientDriverError` (the loop holds its command; the
watchdog's transient policy decides when it is a fault), and the samples that went by count
as `lost` at the next good read, where the index jump is also the loop's overrun.

Safe outputs: `activate`, `deactivate` and `close` write the safe voltages (the HWTSP
write of deactivate would wait for a sample clock that is about to stop, so the outputs are
switched to on-demand timing and written at once). Where the device has a watchdog timer,
it is armed with expiration states equal to the safe voltages and reset by every `write`:
if the process hangs or dies, the device puts the valves in the safe state by itself after
`daqmx.watchdog.timeout`. After an expiration the output writes fail (a `DriverError`: the
loop latches a fault), and `clear_fault` clears the expiration; a reset is refused while it
cannot be cleared.

Set-up errors (no NI-DAQmx runtime, a device or channel that does not exist, no HWTSP, a
rate the device cannot reach, any DAQmx error while the tasks are created) raise
`DaqmxSetupError`, one line that says what to check, and nothing is left running.

The per-cycle path uses `nidaqmx.stream_readers` / `stream_writers` on preallocated numpy
buffers with shape verification off (the buffers are made for the tasks here), and plain
float arithmetic for the scaling.

Testing without hardware: `hal.daqmx.simulated` replaces only nidaqmx's interpreter layer
(the object through which every nidaqmx call reaches the C library) with a simulated device
backed by the SIL plant; `_interpreter_scope` is the seam it uses.
"""

from __future__ import annotations

import contextlib
import math
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from hal.configfile import ConfigError
from hal.contract import (
    ALL_VALID,
    Capabilities,
    Channel,
    ConfigCheck,
    CycleInfo,
    DoctorCheck,
    Driver,
    DriverError,
    IoRanges,
    SensorSample,
    SensorStatus,
    TransientDriverError,
    ValveCommand,
)
from hal.daqmx.config import DaqmxConfig, device_of
from hal.daqmx.scaling import EncoderScale, PressureScale
from hal.model.params import ModelParams

# DAQmx's late-cycle family (DAQmxErrors / DAQmxWarnings; the sign says error or warning):
LATE_CODES = {
    209800: "the read did not complete before the next sample clock",
    209801: "the write did not complete before the next sample clock",
    209802: "one or more sample clocks were missed",
    209803: "three or more sample clocks were missed",
}
WARNING_209803 = 209803  # as a *warning* 209803 is OutputDataTransferConditionNotSupported, not late
WATCHDOG_EXPIRED_CODES = {-200678: "write", -201434: "configuration", -200712: "input configuration",
                          -200681: "route"}
TIMEOUT_CODES = {-200284, -200474}  # samples not yet acquired / wait timed out: the sample clock stopped
DEVICE_GONE_CODES = {-200045}  # nidaqmx.error_codes.DAQmxErrors.DEVICE_REMOVED
SAMPLES_ACQUIRED = "total_samp_per_chan_acquired"
SATURATION_MARGIN = 1e-3  # a reading within 0.1 % of the input range's ends counts as saturated

_TERMINALS = {"default": "DEFAULT", "rse": "RSE", "nrse": "NRSE", "differential": "DIFF",
              "pseudo_differential": "PSEUDO_DIFF"}
_DECODING = {"x1": "X_1", "x2": "X_2", "x4": "X_4", "two_pulse": "TWO_PULSE_COUNTING"}


class DaqmxSetupError(ConfigError):
    """The driver cannot start on this machine (one line: what is wrong, what to check)."""


def import_nidaqmx() -> Any:
    """NI's package, or a one-line DaqmxSetupError when it is not installed."""
    try:
        import nidaqmx
        import nidaqmx.constants
        import nidaqmx.errors
        import nidaqmx.stream_readers
        import nidaqmx.stream_writers
        import nidaqmx.system
        import nidaqmx.system.watchdog
        import nidaqmx.types
    except ImportError as e:
        raise DaqmxSetupError(f"daqmx: the nidaqmx package is not installed ({e}); install it with "
                              f"pip install 'pneuctl[daqmx]'") from None
    return nidaqmx


def daq_text(e: BaseException) -> str:
    """`DAQmx -200220: Device identifier is invalid.`: the code and the first line of NI's text."""
    code = getattr(e, "error_code", None)
    first = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
    return f"DAQmx {code}: {first}" if code is not None else first


def no_runtime_message(e: BaseException) -> str:
    return (f"daqmx: no NI-DAQmx runtime on this machine ({type(e).__name__}: {str(e).split('.')[0]}); "
            f"install NI-DAQmx (Linux: NI's driver packages, then check the devices with nilsdev) or run "
            f"the simulated device with driver: daqmx-sim")


@dataclass(frozen=True)
class Finding:
    """One hardware check: status "pass" / "warn" / "fail", the config path it concerns, the text."""

    status: str
    path: str
    text: str


def hardware_findings(nx: Any, system: Any, cfg: DaqmxConfig, period: float) -> list[Finding]:
    """Check the devices and channels `cfg` names against what DAQmx reports (no task is made).

    Used by `configure` (the first failure stops it) and by `pneuctl doctor` (all of them)."""
    HWTSP = nx.constants.AcquisitionType.HW_TIMED_SINGLE_POINT
    out: list[Finding] = []
    names = list(system.devices.device_names)
    lower = {n.lower(): n for n in names}
    rate = 1.0 / period
    kinds = {"pressure": ("ai_physical_chans", "ai_samp_modes", "an analog input"),
             "encoders": ("ci_physical_chans", "ci_samp_modes", "a counter"),
             "valves": ("ao_physical_chans", "ao_samp_modes", "an analog output")}
    seen_devices: dict[tuple[str, str], bool] = {}
    for path, ch in cfg.named_channels().items():
        dev_name = device_of(ch)
        found = lower.get(dev_name.lower())
        if found is None:
            out.append(Finding("fail", path, f"device {dev_name!r} of {ch} not found; devices on this machine: "
                               f"{', '.join(names) or 'none'} (check the name in NI MAX or with nilsdev)"))
            continue
        dev = system.devices[found]
        chans_attr, modes_attr, what = kinds[path.split(".")[0]]
        try:
            product = dev.product_type
            chans = list(getattr(dev, chans_attr).channel_names)
            modes = list(getattr(dev, modes_attr))
        except nx.errors.DaqError as e:
            out.append(Finding("fail", path, f"cannot query {found}: {daq_text(e)}"))
            continue
        if ch.lower() not in {c.lower() for c in chans}:
            have = f"{chans[0]} .. {chans[-1]}" if chans else "none"
            out.append(Finding("fail", path, f"{ch} is not {what} of {found} ({product}); its {what.split()[-1]} "
                               f"channels: {have}"))
            continue
        out.append(Finding("pass", path, f"{ch} on {found} ({product})"))
        key = (found, modes_attr)
        if key not in seen_devices:
            seen_devices[key] = True
            if HWTSP not in modes:
                out.append(Finding("fail", path, f"{found} ({product}) cannot do hardware-timed single point on "
                                   f"{what.split(' ', 1)[1]}s (it supports {', '.join(m.name for m in modes)}); "
                                   f"this driver needs HWTSP"))
    ai_devs = sorted({device_of(c) for c in cfg.pressure_channels})
    for d in ai_devs:
        found = lower.get(d.lower())
        if found is None:
            continue
        dev = system.devices[found]
        try:
            hi = dev.ai_max_multi_chan_rate
            lo = dev.ai_min_rate
        except nx.errors.DaqError as e:
            out.append(Finding("warn", "loop.period", f"cannot query {found}'s sample rates: {daq_text(e)}"))
            continue
        if rate > hi:
            out.append(Finding("fail", "loop.period", f"{rate:g} Hz is above what {found} samples several "
                               f"analog inputs at ({hi:g} Hz); set loop.period to at least {1 / hi:g} s"))
        elif rate < lo:
            out.append(Finding("fail", "loop.period", f"{rate:g} Hz is below {found}'s slowest sample clock "
                               f"({lo:g} Hz); set loop.period to at most {1 / lo:g} s"))
    return out


class DaqmxDriver(Driver):
    name = "daqmx"

    def __init__(self, cfg: DaqmxConfig, period: float, p_atm: float,
                 host_clock: Callable[[], int] = time.monotonic_ns):
        super().__init__()
        self.cfg = cfg
        self.loop_period = period
        self.pressure_scale = PressureScale.from_sensor(cfg.pressure.sensor, p_atm)
        self.encoder_scales = (EncoderScale.from_encoder(cfg.encoders.x1), EncoderScale.from_encoder(cfg.encoders.x2))
        self._host_clock = host_clock  # when a sample reached the host (the simulated device gives its own)
        self._sample = SensorSample()
        self._tasks: dict[str, Any] = {}
        self._wd: Any = None
        self._wd_reset: Callable[[], None] | None = None
        self._wd_status = "off"
        self._caps = Capabilities(paces_loop=True, period=period, timebase="device")
        self._filter: tuple[Any, ...] | None = None
        self._daq_exc: tuple[type[BaseException], ...] = ()
        self._nx: Any = None
        self._ao_on_demand = False
        self._master_running = False
        self._expired = False
        self._last_n = 0
        self._lost = 0
        self._late_reads = 0
        self._late_writes = 0
        self.close_errors: list[str] = []
        # the per-cycle coefficients as plain floats (see read)
        ps = self.pressure_scale
        self._p_gain, self._p_off = ps.gain, ps.offset
        lo, hi = cfg.pressure.range
        margin = SATURATION_MARGIN * (hi - lo)  # an ADC clips one LSB short of its range's end
        self._v_lo, self._v_hi = lo + margin, hi - margin
        (e1, e2) = self.encoder_scales
        self._x1_0, self._x1_m = e1.x0, e1.sign * e1.metres_per_tick
        self._x2_0, self._x2_m = e2.x0, e2.sign * e2.metres_per_tick
        self._u_lo, self._u_hi = cfg.valves.range
        self._timeout = period + cfg.read_timeout
        self._ns_per_sample = period * 1e9
        self._ai_buf = np.zeros(4)
        self._ao_buf = np.zeros(2)
        self._safe_buf = np.zeros(2)

    @classmethod
    def from_config(cls, config: Any) -> DaqmxDriver:
        section = getattr(config, "daqmx", None)
        if section is None:
            raise ConfigError("daqmx: driver daqmx needs a daqmx: section (channels, scaling, outputs; see "
                              "config/rig.yaml)")
        return cls(section, config.loop.period, ModelParams.from_config(config.plant).P_atm)

    @classmethod
    def check_config(cls, section: Any, period: float) -> ConfigCheck:
        out = ConfigCheck()
        if section is None:
            out.errors.append(("", "driver daqmx needs a daqmx: section (channels, scaling, outputs; see "
                                   "config/rig.yaml)"))
            return out
        cfg: DaqmxConfig = section
        wd = cfg.watchdog
        if wd.use != "off" and wd.timeout < 2 * period:
            out.errors.append(("watchdog.timeout", f"must be at least two loop periods, {2 * period:g} s, or "
                               f"the watchdog expires between two writes (got {wd.timeout:g})"))
        # the tendons are rigid, x1 = -x2 (docs/design.md, "Conventions"): a start that says
        # otherwise trips encoder_consistency at the first sample
        e1, e2 = (EncoderScale.from_encoder(e) for e in (cfg.encoders.x1, cfg.encoders.x2))
        count = max(e1.metres_per_tick, e2.metres_per_tick)
        x1, x2 = cfg.encoders.x1.position_at_start, cfg.encoders.x2.position_at_start
        if abs(x1 + x2) > count:
            out.errors.append(("encoders.x2.position_at_start",
                               f"must be -x1's ({-x1:g} m) within one count, {count:g} m: the tendons make x1 = -x2, "
                               f"and a start at x1 + x2 = {x1 + x2:g} m is an encoder fault at the first sample "
                               f"(got {x2:g})"))
        s = cfg.pressure.sensor
        ps = PressureScale.from_sensor(s, 0.0)
        lo, hi = cfg.pressure.range
        unit = "abs" if s.reference == "absolute" else "gauge"
        out.summary.append(
            f"daqmx       HWTSP at {1 / period:g} Hz on {device_of(cfg.pressure.channels.p11)}'s ai sample clock; "
            f"pressure {', '.join(cfg.pressure_channels)} {lo:g}..{hi:g} V -> {ps.pascal(lo) / 1e5:.4g}.."
            f"{ps.pascal(hi) / 1e5:.4g} bar {unit} ({ps.gain:g} Pa/V)")
        scales = [EncoderScale.from_encoder(e) for e in (cfg.encoders.x1, cfg.encoders.x2)]
        out.summary.append(
            f"            encoders {cfg.encoders.x1.counter}, {cfg.encoders.x2.counter} {cfg.encoders.x1.decoding}, "
            f"{scales[0].metres_per_tick * 1e6:g} / {scales[1].metres_per_tick * 1e6:g} um per tick; valves "
            f"{', '.join(cfg.valve_channels)} {cfg.valves.range[0]:g}..{cfg.valves.range[1]:g} V; watchdog "
            f"{wd.use}" + (f" ({wd.timeout * 1e3:g} ms on {cfg.watchdog_device})" if wd.use != "off" else ""))
        return out

    @classmethod
    def io_ranges(cls, config: Any) -> IoRanges | None:
        """The pressures the input range reads through the sensors' scaling, inside the
        saturation margin (`read` marks a reading there invalid); the output limits; where the
        encoders put the pistons at start."""
        cfg: DaqmxConfig | None = getattr(config, "daqmx", None)
        if cfg is None:
            return None
        ps = PressureScale.from_sensor(cfg.pressure.sensor, ModelParams.from_config(config.plant).P_atm)
        lo, hi = cfg.pressure.range
        margin = SATURATION_MARGIN * (hi - lo)
        p = sorted((ps.pascal(lo + margin), ps.pascal(hi - margin)))
        e = cfg.encoders
        return IoRanges(
            pressure=(p[0], p[1]), output=(cfg.valves.range[0], cfg.valves.range[1]),
            start=(e.x1.position_at_start, e.x2.position_at_start),
            step={"position": max(EncoderScale.from_encoder(x).metres_per_tick for x in (e.x1, e.x2))},
            blame={"pressure": ["daqmx.pressure.range", "daqmx.pressure.sensor"], "output": ["daqmx.valves.range"],
                   "start": ["daqmx.encoders.x1.position_at_start", "daqmx.encoders.x2.position_at_start"],
                   "position": ["daqmx.encoders.x1.distance_per_pulse", "daqmx.encoders.x2.distance_per_pulse"]},
            how={"pressure": f"daqmx.pressure.range {lo:g}..{hi:g} V through daqmx.pressure.sensor reads "
                             f"{p[0]:g}..{p[1]:g} Pa abs inside its {100 * SATURATION_MARGIN:g} % saturation margin"})

    @classmethod
    def doctor(cls, config: Any) -> list[DoctorCheck] | None:
        from hal.daqmx.doctor import checks

        return checks(config)

    @property
    def capabilities(self) -> Capabilities:
        return self._caps

    # --- the seam of the simulated device -------------------------------------------------------
    @contextlib.contextmanager
    def _interpreter_scope(self) -> Iterator[None]:
        """Around everything that creates nidaqmx objects (they keep the interpreter they got)."""
        yield

    # --- lifecycle ------------------------------------------------------------------------------
    def _on_configure(self) -> None:
        nx = self._nx = import_nidaqmx()
        self._daq_exc = (nx.errors.DaqError, nx.errors.DaqWarning)
        # every DaqWarning raises while we are configured: a late cycle or a coerced value must
        # never pass silently (nidaqmx reports positive status codes through warnings.warn)
        warnings.filterwarnings("error", category=nx.errors.DaqWarning)
        self._filter = warnings.filters[0]
        with self._interpreter_scope():
            self._open(nx)

    def _open(self, nx: Any) -> None:
        cfg, period = self.cfg, self.loop_period
        C = nx.constants
        try:
            system = nx.system.System.local()
            version = system.driver_version
        except nx.errors.DaqNotFoundError as e:
            raise DaqmxSetupError(no_runtime_message(e)) from None
        fails = [f for f in hardware_findings(nx, system, cfg, period) if f.status == "fail"]
        if fails:
            more = f" (and {len(fails) - 1} more: pneuctl doctor lists them)" if len(fails) > 1 else ""
            raise DaqmxSetupError(f"daqmx.{fails[0].path}: {fails[0].text}{more}"
                                  if not fails[0].path.startswith("loop") else f"{fails[0].path}: {fails[0].text}"
                                  f"{more}")
        rate = 1.0 / period
        HWTSP = C.AcquisitionType.HW_TIMED_SINGLE_POINT
        step = "creating the ai task"
        try:
            ai = self._tasks["ai"] = nx.Task("pneuctl-ai")
            for ch in cfg.pressure_channels:
                ai.ai_channels.add_ai_voltage_chan(
                    ch, terminal_config=getattr(C.TerminalConfiguration, _TERMINALS[cfg.pressure.terminal]),
                    min_val=cfg.pressure.range[0], max_val=cfg.pressure.range[1], units=C.VoltageUnits.VOLTS)
            step = f"the ai task's sample clock at {rate:g} Hz"
            ai.timing.cfg_samp_clk_timing(rate, source=cfg.sample_clock, sample_mode=HWTSP)
            ai.control(C.TaskMode.TASK_COMMIT)  # DAQmx checks rate, routes and resources now, not at start
            clock = ai.timing.samp_clk_term  # e.g. /Dev1/ai/SampleClock: every other task runs on it
            coerced = ai.timing.samp_clk_rate
            for key, enc in (("ci1", cfg.encoders.x1), ("ci2", cfg.encoders.x2)):
                step = f"the encoder task on {enc.counter}"
                t = self._tasks[key] = nx.Task(f"pneuctl-{key}")
                t.ci_channels.add_ci_lin_encoder_chan(
                    enc.counter, decoding_type=getattr(C.EncoderType, _DECODING[enc.decoding]), zidx_enable=False,
                    units=C.LengthUnits.TICKS, dist_per_pulse=enc.distance_per_pulse, initial_pos=0.0)
                t.timing.cfg_samp_clk_timing(rate, source=clock, sample_mode=HWTSP)
                t.control(C.TaskMode.TASK_COMMIT)
            step = f"the valve output task on {', '.join(cfg.valve_channels)}"
            ao = self._tasks["ao"] = nx.Task("pneuctl-ao")
            for ch in cfg.valve_channels:
                ao.ao_channels.add_ao_voltage_chan(ch, min_val=cfg.valves.range[0], max_val=cfg.valves.range[1],
                                                   units=C.VoltageUnits.VOLTS)
            self._set_output_timing(clock)
        except nx.errors.DaqError as e:
            raise DaqmxSetupError(self._setup_line(step, e, rate)) from None
        except nx.errors.DaqWarning as e:  # e.g. a coerced value: refused like an error, as promised
            raise DaqmxSetupError(f"daqmx: {step}: {daq_text(e)} (a DAQmx warning, refused at set-up)") from None
        self._clock_term = clock
        safe = self.safe_command
        for i, u in enumerate((safe.u1, safe.u2)):
            if not self._u_lo <= u <= self._u_hi:
                raise DaqmxSetupError(f"daqmx.valves.range: the safe voltage u{i + 1} = {u:g} V (plant.valve."
                                      f"safe_voltage) lies outside the output limits {self._u_lo:g}..{self._u_hi:g} V")
        self._safe_buf[:] = (safe.u1, safe.u2)
        self._arm_watchdog(nx)
        SR, SW = nx.stream_readers, nx.stream_writers
        r = SR.AnalogMultiChannelReader(ai.in_stream)
        r.verify_array_shape = False  # the buffer is made for this task; the check costs a DAQmx call a cycle
        self._ai_read = r.read_one_sample
        self._ai_stream = ai.in_stream
        self._ci1_read = SR.CounterReader(self._tasks["ci1"].in_stream).read_one_sample_double
        self._ci2_read = SR.CounterReader(self._tasks["ci2"].in_stream).read_one_sample_double
        w = SW.AnalogMultiChannelWriter(ao.out_stream, auto_start=False)
        w.verify_array_shape = False
        self._ao_write = w.write_one_sample
        wd = self.cfg.watchdog
        self._caps = Capabilities(paces_loop=True, period=1.0 / coerced, timebase="device",
                                  hardware_safe_state=self._wd is not None,
                                  safe_state_timeout=wd.timeout if self._wd is not None else None)
        self._version = f"{version.major_version}.{version.minor_version}.{version.update_version}"

    def _setup_line(self, step: str, e: BaseException, rate: float) -> str:
        code = getattr(e, "error_code", 0)
        hint = "check the channel names and wiring in NI MAX"
        if code in (-200332, -200331, -200081, -200080, -200077):
            hint = f"the device cannot run the tasks at {rate:g} Hz: set loop.period to a rate it can"
        elif code in WATCHDOG_EXPIRED_CODES:
            hint = "the device's watchdog expired earlier: reset the device (nidaqmx Device.reset_device)"
        elif code in (-50103, -201105, -200022):
            hint = "another task or program holds the device: stop it (NI MAX, or a pneuctl still running)"
        return f"daqmx: {step}: {daq_text(e)}; {hint}"

    def _set_output_timing(self, clock: str) -> None:
        nx = self._nx
        ao = self._tasks["ao"]
        ao.timing.cfg_samp_clk_timing(1.0 / self.loop_period, source=clock,
                                      sample_mode=nx.constants.AcquisitionType.HW_TIMED_SINGLE_POINT)
        ao.control(nx.constants.TaskMode.TASK_COMMIT)
        self._ao_on_demand = False

    def _arm_watchdog(self, nx: Any) -> None:
        wd_cfg = self.cfg.watchdog
        if wd_cfg.use == "off":
            self._wd_status = "off (daqmx.watchdog.use)"
            return
        dev = self.cfg.watchdog_device
        wd = None
        try:
            wd = nx.system.watchdog.WatchdogTask(dev, "pneuctl-watchdog", wd_cfg.timeout)
            V = nx.constants.WatchdogAOExpirState.VOLTAGE
            safe = self.safe_command
            wd.cfg_watchdog_ao_expir_states([
                nx.types.AOExpirationState(ch, u, V)
                for ch, u in zip(self.cfg.valve_channels, (safe.u1, safe.u2))])
        except nx.errors.DaqError as e:
            if wd is not None:
                with contextlib.suppress(Exception):
                    wd.close()
            if wd_cfg.use == "required":
                raise DaqmxSetupError(f"daqmx.watchdog: {dev} cannot arm a watchdog with the valves' safe "
                                      f"voltages ({daq_text(e)}); this config requires one (watchdog.use: "
                                      f"required)") from None
            self._wd_status = f"not available on {dev} ({daq_text(e)})"
            return
        self._wd = wd
        self._wd_reset = wd.reset_timer
        self._wd_status = f"armed, {wd_cfg.timeout * 1e3:g} ms"

    def _on_activate(self) -> None:
        self._last_n = 0
        self._lost = 0
        self._master_running = False
        with self._interpreter_scope():
            if self._ao_on_demand:  # deactivated before: back to the shared sample clock
                self._set_output_timing(self._clock_term)
            if self._wd is not None and not self._expired:
                self._wd.start()  # first: the safe state is armed before any output changes
            # the slaves wait for the ai sample clock; the ai task itself starts at the first read
            for key in ("ao", "ci1", "ci2"):
                self._tasks[key].start()

    def deactivate(self) -> None:
        """As the base class; a write refused because the watchdog expired is no error here: the
        device holds its expiration states, which are the safe voltages this writes."""
        try:
            super().deactivate()
        except DriverError:
            if not self._expired:
                raise

    def _start_master(self) -> None:
        self._tasks["ai"].start()
        self._master_running = True

    def _on_deactivate(self) -> None:
        # the safe command was just written for the next sample clock; the clock stops now, so
        # it is written again on demand, which takes effect at once
        errors = []
        for key in ("ai", "ci1", "ci2", "ao"):
            try:
                self._tasks[key].stop()
            except Exception as e:  # go on stopping the others: each one is a device resource
                errors.append(f"stop {key}: {daq_text(e)}")
        self._master_running = False
        try:
            self._write_safe_on_demand()
        except Exception as e:
            errors.append(f"safe voltages on demand: {daq_text(e)}")
        if self._wd is not None:
            try:
                self._wd.stop()
            except Exception as e:
                errors.append(f"stop watchdog: {daq_text(e)}")
        if errors:
            self.close_errors += errors
            raise DriverError(f"daqmx: deactivate: {'; '.join(errors)}")

    def _write_safe_on_demand(self) -> None:
        if self._expired:
            return  # the device holds the expiration states, which are the safe voltages
        ao = self._tasks.get("ao")
        if ao is None:
            return
        nx = self._nx
        if not self._ao_on_demand:
            ao.timing.samp_timing_type = nx.constants.SampleTimingType.ON_DEMAND
            self._ao_on_demand = True
        ao.start()
        try:
            self._ao_write(self._safe_buf, self._timeout)
        finally:
            ao.stop()

    def _on_close(self) -> None:
        """Release everything, also after a configure that failed half-way; never raises (it runs
        on the exit path, and after a failed configure it must not hide that error)."""
        if self._nx is not None:
            try:
                with self._interpreter_scope():
                    self._close_tasks()
            finally:
                self._remove_filter()

    def _close_tasks(self) -> None:
        if "ao" in self._tasks and hasattr(self, "_ao_write"):
            try:
                self._write_safe_on_demand()
            except Exception as e:
                self.close_errors.append(f"safe voltages at close: {daq_text(e)}")
        for key in ("ai", "ci1", "ci2", "ao"):
            t = self._tasks.pop(key, None)
            if t is not None:
                try:
                    t.close()
                except Exception as e:
                    self.close_errors.append(f"close {key}: {daq_text(e)}")
        if self._wd is not None:  # last: it guards the outputs until they are released
            try:
                self._wd.close()
            except Exception as e:
                self.close_errors.append(f"close watchdog: {daq_text(e)}")
            self._wd = None
            self._wd_reset = None

    def _remove_filter(self) -> None:
        f = self._filter
        self._filter = None
        if f is not None:
            with contextlib.suppress(ValueError):  # someone reset the filters (pytest does, per test)
                cast(list, warnings.filters).remove(f)  # typeshed says Sequence; it is the list
                warnings._filters_mutated()  # type: ignore[attr-defined]  # the stdlib's own invalidation

    # --- per cycle ------------------------------------------------------------------------------
    def read(self, cycle: CycleInfo) -> SensorSample:
        if not self._master_running:
            self._start_master()
        t = self._timeout
        try:
            self._ai_read(self._ai_buf, t)  # blocks until the next sample clock
            c1 = self._ci1_read(t)  # latched on the same clock: returns at once
            c2 = self._ci2_read(t)
            n = self._ai_stream.total_samp_per_chan_acquired
        except self._daq_exc as e:
            raise self._read_failed(e) from None
        host = self._host_clock()
        v11, v12, v21, v22 = self._ai_buf.tolist()
        s = self._sample
        g, o = self._p_gain, self._p_off
        s.p11 = o + g * v11
        s.p12 = o + g * v12
        s.p21 = o + g * v21
        s.p22 = o + g * v22
        s.x1 = self._x1_0 + self._x1_m * c1
        s.x2 = self._x2_0 + self._x2_m * c2
        lo, hi = self._v_lo, self._v_hi
        if lo < v11 < hi and lo < v12 < hi and lo < v21 < hi and lo < v22 < hi:
            s.valid = ALL_VALID
            s.status = SensorStatus.OK
        else:
            self._saturated(s, (v11, v12, v21, v22))
        last = self._last_n
        if n <= last:
            # every HWTSP read returns a new sample; a count that did not move means the one read
            # before ran ahead (a clock ticked between that read and its samples-acquired query)
            n = last + 1
        elif n > last + 1 and last:
            self._lost += n - last - 1
        self._last_n = n
        s.index = n
        s.t_ns = int((n - 1) * self._ns_per_sample)
        s.host_ns = host
        s.lost = self._lost
        return s

    def _saturated(self, s: SensorSample, volts: tuple[float, float, float, float]) -> None:
        """An input at or beyond its range's ends (a broken wire, a sensor out of range)."""
        lo, hi = self._v_lo, self._v_hi
        valid = ALL_VALID
        for bit, v in zip((Channel.P11, Channel.P12, Channel.P21, Channel.P22), volts):
            if not lo < v < hi:
                valid &= ~int(bit)
        s.valid = valid
        s.status = SensorStatus.PRESSURE_INVALID

    def _read_failed(self, e: BaseException) -> DriverError:
        code = getattr(e, "error_code", 0)
        late = LATE_CODES.get(abs(code)) if not (code == WARNING_209803) else None
        if late is not None:
            self._late_reads += 1
            behind = 0
            with contextlib.suppress(Exception):  # the counters' samples of the late clock go too
                self._ci1_read(0.0)
            with contextlib.suppress(Exception):
                self._ci2_read(0.0)
            with contextlib.suppress(Exception):
                behind = int(getattr(self._ai_stream, SAMPLES_ACQUIRED)) - self._last_n
            return TransientDriverError(f"DAQmx {code}: late read: {late} ({behind} samples since the last one "
                                        f"read; they count as lost)")
        if code in TIMEOUT_CODES:
            return DriverError(f"DAQmx {code}: no sample within {self._timeout * 1e3:.1f} ms: the sample clock "
                               f"stopped (device unplugged or reset?)")
        if code in WATCHDOG_EXPIRED_CODES:
            self._expired = True
            return DriverError(f"hardware watchdog expired ({daq_text(e)})")
        if code in DEVICE_GONE_CODES:
            return DriverError(self._gone_text("read", e))
        return DriverError(daq_text(e))

    def _gone_text(self, op: str, e: BaseException) -> str:
        # its watchdog timer went with it: what the outputs do now is the device's unpowered state
        return (f"daqmx: {op}: the device is gone ({daq_text(e)}); its outputs are no longer the host's, nor its "
                f"watchdog's")

    def write(self, cmd: ValveCommand, cycle: CycleInfo) -> None:
        u1, u2 = cmd.u1, cmd.u2
        lo, hi = self._u_lo, self._u_hi
        if not lo <= u1 <= hi:
            u1 = lo if u1 < lo else hi if u1 > hi else self.safe_command.u1  # the last case: NaN
        if not lo <= u2 <= hi:
            u2 = lo if u2 < lo else hi if u2 > hi else self.safe_command.u2
        b = self._ao_buf
        b[0] = u1
        b[1] = u2
        try:
            self._ao_write(b, self._timeout)
            r = self._wd_reset
            if r is not None:
                r()
        except self._daq_exc as e:
            err = self._write_failed(e, u1, u2)
            if err is not None:
                raise err from None

    def _write_failed(self, e: BaseException, u1: float, u2: float) -> DriverError | None:
        code = getattr(e, "error_code", 0)
        if code in WATCHDOG_EXPIRED_CODES:
            first = not self._expired
            self._expired = True
            safe = self.safe_command
            if not first and u1 == safe.u1 and u2 == safe.u2:
                return None  # the device already holds the expiration states: the safe voltages
            return DriverError(f"hardware watchdog expired: the device holds the valves at the safe voltages "
                               f"{safe.u1:g} / {safe.u2:g} V until a reset clears it ({daq_text(e)})")
        late = LATE_CODES.get(abs(code)) if code != WARNING_209803 else None
        if late is not None:
            self._late_writes += 1
            return TransientDriverError(f"DAQmx {code}: late write: {late}")
        if code in DEVICE_GONE_CODES:
            return DriverError(self._gone_text("write", e))
        return DriverError(daq_text(e))

    # --- faults and state -----------------------------------------------------------------------
    def clear_fault(self) -> tuple[bool, str]:
        wd = self._wd
        if wd is None or not self._expired:
            return True, ""
        try:
            with self._interpreter_scope():
                wd.clear_expiration()
                still = bool(wd.expired)
        except self._daq_exc as e:
            return False, f"the hardware watchdog expired and cannot be cleared yet ({daq_text(e)})"
        if still:
            return False, "the hardware watchdog is still expired after clear_expiration"
        self._expired = False
        try:
            wd.reset_timer()
            self._ao_write(self._safe_buf, self._timeout)
        except self._daq_exc as e:
            return False, f"the outputs do not take a write after the watchdog was cleared ({daq_text(e)})"
        return True, ""

    def diagnostics(self) -> dict[str, int | float | str]:
        return {"lost_samples": self._lost, "late_reads": self._late_reads, "late_writes": self._late_writes,
                "watchdog": "expired" if self._expired else self._wd_status,
                "sample_rate_hz": 1.0 / self._caps.period if self._caps.period else math.nan}

    @property
    def watchdog_task(self) -> Any:
        """The armed nidaqmx WatchdogTask, or None."""
        return self._wd
