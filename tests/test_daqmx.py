"""The NI-DAQmx driver (hal/daqmx) on the simulated device (hal/daqmx/simulated.py).

Only nidaqmx's interpreter layer is simulated: the real package's Task, channel collections,
Timing, InStream, stream readers and writers, System/Device and WatchdogTask run, so what is
tested here is what the driver asks of nidaqmx and what it does with the answers. What the
simulated device cannot tell (NI's real timing, the C library's exact error behaviour) is
listed in the README's NI-DAQ section; the one test that needs hardware skips without it.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import nidaqmx  # in the test extras: CI runs these tests
import numpy as np
import pytest

import hal
from hal import registry
from hal.configfile import ConfigError
from hal.contract import ALL_VALID, Channel, CycleInfo, DriverError, ValveCommand
from hal.daqmx.config import DaqmxConfig, Encoder, PressureSensor
from hal.daqmx.driver import DaqmxDriver, DaqmxSetupError
from hal.daqmx.scaling import EncoderScale, PressureScale
from hal.daqmx.simulated import SimulatedDaqmxDriver, SimulatedDevice, SimulatedInterpreter
from pneuctl import commands
from pneuctl.config import load_config
from pneuctl.runtime.session import Session

REPO = Path(__file__).resolve().parent.parent
RIG = REPO / "config" / "rig.yaml"
RIG_SIM = REPO / "config" / "rig-sim.yaml"
Ts = 4.0e-4
P_ATM = 1.013e5


@pytest.fixture(scope="module")
def rig_cfg():
    return load_config(RIG)


@pytest.fixture(scope="module")
def sim_cfg():
    return load_config(RIG_SIM)


@pytest.fixture
def device_options(monkeypatch):
    """Set the SimulatedDevice options of drivers the registry builds (restored after the test)."""
    opts: dict = {}
    monkeypatch.setattr(SimulatedDaqmxDriver, "device_options", opts)
    return opts


def sim_driver(cfg, **opts) -> SimulatedDaqmxDriver:
    return SimulatedDaqmxDriver.from_config(cfg, **opts)


def safe():
    return ValveCommand(5.0, 5.0)


# --- scaling ---------------------------------------------------------------------------------


@pytest.mark.parametrize("v", [0.0, 1.013, 2.5, 7.013, 10.0])
def test_pressure_scaling_round_trips_absolute(v):
    s = PressureScale.from_sensor(PressureSensor(voltage=(0.0, 10.0), pressure=(0.0, 1.0e6)), P_ATM)
    assert s.pascal(v) == pytest.approx(v * 1e5, abs=1e-9)
    assert s.volts(s.pascal(v)) == pytest.approx(v, abs=1e-12)


def test_gauge_sensors_read_absolute_pressure():
    """A 0-10 bar gauge sensor on 1-5 V (a common 4-20 mA loop on 250 ohm): ambient reads 1 V,
    and the controller sees ambient as p_atm absolute."""
    g = PressureScale.from_sensor(PressureSensor(voltage=(1.0, 5.0), pressure=(0.0, 1.0e6), reference="gauge"),
                                  P_ATM)
    assert g.pascal(1.0) == pytest.approx(P_ATM)
    assert g.pascal(5.0) == pytest.approx(1.0e6 + P_ATM)
    for p in (P_ATM, 3.0e5, 7.013e5):
        assert g.pascal(g.volts(p)) == pytest.approx(p, rel=1e-12)
    a = PressureScale.from_sensor(PressureSensor(voltage=(1.0, 5.0), pressure=(0.0, 1.0e6)), P_ATM)
    assert g.pascal(3.0) - a.pascal(3.0) == pytest.approx(P_ATM)


@pytest.mark.parametrize("decoding,per_pulse", [("x1", 1), ("x2", 2), ("x4", 4), ("two_pulse", 1)])
@pytest.mark.parametrize("invert", [False, True])
def test_encoder_ticks_to_metres_and_back(decoding, per_pulse, invert):
    enc = Encoder(counter="Dev1/ctr0", decoding=decoding, distance_per_pulse=4e-6, position_at_start=0.002,
                  invert=invert)
    s = EncoderScale.from_encoder(enc)
    assert s.metres_per_tick == pytest.approx(4e-6 / per_pulse)
    for ticks in (-12345, -1, 0, 1, 6250):
        x = s.metres(ticks)
        assert s.ticks(x) == ticks
        assert x == pytest.approx(0.002 + (-1 if invert else 1) * ticks * 4e-6 / per_pulse)


def test_config_refuses_shared_and_malformed_channels(rig_cfg):
    data = rig_cfg.daqmx.model_dump()
    data["valves"]["channels"]["u2"] = "dev1/AI0"  # the same channel as p11, DAQmx names ignore case
    with pytest.raises(ValueError, match="also pressure.channels.p11"):
        DaqmxConfig.model_validate(data)
    data = rig_cfg.daqmx.model_dump()
    data["pressure"]["channels"]["p11"] = "Dev1/ai0:3"
    with pytest.raises(ValueError, match="not one physical channel"):
        DaqmxConfig.model_validate(data)


def test_rig_config_passes_check_config_and_marks_its_placeholders():
    r = subprocess.run([sys.executable, "-m", "pneuctl.cli", "check-config", str(RIG)], capture_output=True,
                       text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert "daqmx       HWTSP at 2500 Hz" in r.stdout and "0..10 bar abs" in r.stdout
    text = RIG.read_text()
    assert text.count("# PLACEHOLDER") == 8  # every channel of the section
    cfg = load_config(RIG)
    assert cfg.extends if hasattr(cfg, "extends") else "extends: joint.yaml" in text
    assert cfg.watchdog.late_max == 5.0e-3 and cfg.daqmx.watchdog.use == "required"


# --- the real nidaqmx objects on the simulated device ----------------------------------------


def test_nidaqmx_own_objects_run_on_the_simulated_interpreter(sim_cfg):
    from nidaqmx._base_interpreter import BaseInterpreter
    from nidaqmx.stream_readers import AnalogMultiChannelReader, CounterReader  # noqa: F401
    from nidaqmx.system.watchdog import WatchdogTask

    d = sim_driver(sim_cfg)
    d.configure(safe())
    try:
        for t in d._tasks.values():
            assert type(t) is nidaqmx.Task
            assert isinstance(t._interpreter, SimulatedInterpreter)
            assert isinstance(t._interpreter, BaseInterpreter)
        assert type(d.watchdog_task) is WatchdogTask
        assert isinstance(d._ai_read.__self__, AnalogMultiChannelReader)
        assert isinstance(d._ci1_read.__self__, CounterReader)
        dev = d.device
        tasks = {t.name: t for t in dev.tasks.values()}
        clock = "/Dev1/ai/SampleClock"
        assert {n: (t.mode, t.rate) for n, t in tasks.items() if t.kind != "wd"} == {
            n: (12522, 2500.0) for n in ("pneuctl-ai", "pneuctl-ci1", "pneuctl-ci2", "pneuctl-ao")}
        assert [tasks[n].source for n in ("pneuctl-ci1", "pneuctl-ci2", "pneuctl-ao")] == [clock] * 3
        d.activate()
        d.read(CycleInfo(lockstep=True))
        # the watchdog first, then the slaves, and the clock's own task last (at the first read)
        assert dev.start_order == ["pneuctl-watchdog", "pneuctl-ao", "pneuctl-ci1", "pneuctl-ci2", "pneuctl-ai"]
        caps = d.capabilities
        assert caps.paces_loop and caps.period == pytest.approx(Ts) and caps.hardware_safe_state
        assert caps.safe_state_timeout == 0.05
    finally:
        d.close()
    assert dev.tasks == {}, "every task is cleared at close"


def test_the_hardware_driver_declares_the_device_timebase(sim_cfg):
    """The rig's driver says its sample times count on the device clock; the simulated one says
    its device runs on simulated time (so lockstep follows the samples)."""
    d = sim_driver(sim_cfg)
    d.configure(safe())
    try:
        assert DaqmxDriver.capabilities.fget(d).timebase == "device"  # type: ignore[attr-defined]
        assert d.capabilities.timebase == "simulated"
    finally:
        d.close()


def test_one_cycle_costs_six_library_calls(sim_cfg, device_options):
    """Per cycle: one multi-channel ai read on a preallocated buffer (no shape check: it would
    cost one more call), two counter reads, samples acquired, one ao write, one watchdog reset."""
    with Session.open(sim_cfg, realtime=False) as s:
        s.run(500)
        calls = dict(s.driver.device.calls)
    assert calls == {"read_analog_f64": 500, "read_counter_scalar_f64": 1000, "get_read_attribute_uint64": 500,
                     "write_analog_f64": 500 + 1, "control_watchdog_task": 500 + 1}  # +1: the exit write


def test_samples_carry_the_hardware_index_and_time(sim_cfg):
    d = sim_driver(sim_cfg)
    d.configure(safe())
    d.activate()
    try:
        got = []
        for k in range(5):
            s = d.read(CycleInfo(index=k, lockstep=True))
            got.append((s.index, s.t_ns, s.host_ns - s.t_ns, s.lost, s.valid))
            d.write(safe(), CycleInfo(index=k))
    finally:
        d.close()
    assert got == [(k + 1, k * 400_000, 20_000, 0, ALL_VALID) for k in range(5)]


def test_a_saturated_input_is_marked_invalid(sim_cfg):
    d = sim_driver(sim_cfg)
    d.configure(safe())
    d.activate()
    try:
        d.plant.set_state(p21=1.2e6)  # above the sensor's 10 bar: the input sits at the range end
        s = d.read(CycleInfo(lockstep=True))
        assert not s.valid & Channel.P21 and s.valid | Channel.P21 == ALL_VALID
        assert s.status != 0
    finally:
        d.close()


# --- the same experiment through both drivers ------------------------------------------------


def _contact_loss(tmp_path, driver: str):
    from pneuctl.experiments.scenario import load_scenario
    from pneuctl.experiments.sim import run_scenario

    src = REPO / "config" / "scenarios" / "contact-loss.yaml"
    text = src.read_text()
    if driver == "daqmx-sim":
        text = text.replace("config: ../sil.yaml", f"config: {RIG_SIM}")
        assert str(RIG_SIM) in text
    path = tmp_path / f"cl-{driver}.yaml"
    path.write_text(text.replace("config: ../sil.yaml", f"config: {REPO / 'config' / 'sil.yaml'}"))
    run = run_scenario(load_scenario(path), tmp_path / f"run-{driver}")
    return run.metrics


METRICS = ["travel_deg", "time_to_regain_s", "settling_time_s", "overshoot_ratio", "peak_time_s", "held_angle_rad",
           "final_error_rad", "pid_off_after_s", "rho_max_step", "torque_control_start_s", "tank_limited_share"]


@pytest.fixture(scope="session")
def sil_metrics(tmp_path_factory):
    return _contact_loss(tmp_path_factory.mktemp("sil"), "sil")


def test_contact_loss_through_daqmx_matches_sil_with_the_sil_drivers_timing(sil_metrics, tmp_path,
                                                                           device_options):
    """Outputs acting from the cycle they are written in (as the sil driver's valves do) and no
    ADC quantisation: every metric the same to its printed precision. What differs is only the
    volts -> pascals round trip (last-bit float differences)."""
    device_options.update(ao_update="immediate", adc_bits=None)
    m = _contact_loss(tmp_path, "daqmx-sim")
    for k in METRICS:
        assert m[k] == pytest.approx(sil_metrics[k], rel=1e-6, abs=1e-12), k


def test_contact_loss_through_daqmx_as_the_rig_samples_it(sil_metrics, tmp_path, device_options):
    """The simulated device as the hardware behaves: HWTSP outputs generated at the next sample
    clock (one period later than the sil driver's) and a 16-bit ADC on the +-10 V range
    (0.3 mV = 30 Pa). Measured: travel 6.49 vs 6.68 deg, time to regain 0.132 vs 0.134 s, overshoot
    ratio 0.0529 vs 0.0529, final error 1.583 vs 1.576 mrad: the same behaviour, a little less
    travel after the loss (the plant gets each command 0.4 ms later)."""
    m = _contact_loss(tmp_path, "daqmx-sim")
    assert m["torque_control_start_s"] == pytest.approx(sil_metrics["torque_control_start_s"], abs=2 * Ts)
    assert m["travel_deg"] == pytest.approx(sil_metrics["travel_deg"], rel=0.05)
    assert m["time_to_regain_s"] == pytest.approx(sil_metrics["time_to_regain_s"], abs=0.005)
    assert m["overshoot_ratio"] == pytest.approx(sil_metrics["overshoot_ratio"], abs=0.005)
    assert m["final_error_rad"] == pytest.approx(sil_metrics["final_error_rad"], rel=0.05)
    assert m["held_angle_rad"] == pytest.approx(sil_metrics["held_angle_rad"], abs=1e-4)


# --- late cycles -------------------------------------------------------------------------------


def _run_with(cfg, n, hook_at: dict, **kw):
    """A lockstep session on the simulated device; hook_at[k](session) runs before cycle k."""
    s = Session.open(cfg, realtime=False, **kw)
    loop = s.loop

    def hook(k, t):
        f = hook_at.get(k)
        if f is not None:
            f(s)

    loop.before_cycle = hook
    return s


@pytest.mark.parametrize("late_as", ["error", "warning"])
def test_a_late_read_is_lost_samples_and_an_overrun(sim_cfg, device_options, late_as):
    """The host comes 3.5 periods late to one read: DAQmx -209800 (or the warning 209800, which
    the driver's filter turns into an exception) -> one transient error (the loop holds its
    command), the samples in between count as lost, the next sample's index jump is an overrun."""
    device_options.update(late_as=late_as)
    with _run_with(sim_cfg, 200, {100: lambda s: s.driver.device.stall(3.5 * Ts)}) as s:
        res = s.run(200)
        events = s.loop.events
        d = s.driver
        diag = d.diagnostics()
    assert res.faults == []
    # ticks 100 and 101 went by unread, 102 came with the late error; the loop's cycle 100 held,
    # its next cycle is the slot of tick 103: cycles 101 and 102 missed (the plant's time and the
    # loop's stay equal)
    assert diag["late_reads"] == 1 and diag["lost_samples"] == 3
    assert res.missed == 2 and res.overruns == 1
    assert s.loop.watchdog.transient_total == 1
    assert any(e["event"] == "overruns" and e["missed_cycles"] == 2 for e in events)


def test_late_reads_in_a_row_become_the_configured_fault(sim_cfg, device_options):
    """Three late reads in a row (watchdog.transient_cycles = 3): the fault latches, the safe
    command goes out, the run stops by watchdog.on_fault: stop."""
    stall = {k: (lambda s: s.driver.device.stall(2.5 * Ts)) for k in range(100, 140)}
    with _run_with(sim_cfg, 2000, stall) as s:
        res = s.run(2000)
        dev = s.driver.device
        lost = s.driver.diagnostics()["lost_samples"]
    assert len(res.faults) == 1 and "3 consecutive transient driver errors" in res.faults[0][1]
    assert "late read" in res.faults[0][1] and "-209800" in res.faults[0][1]
    assert res.stopped_by.startswith("fault:")
    assert lost > 0 and res.missed > 0
    assert dev.outputs == (5.0, 5.0)


@pytest.fixture
def failing_writes(monkeypatch):
    """A device whose analog output writes fail (from `writes_fail` on), nothing else."""
    write = SimulatedInterpreter.write_analog_f64

    def failing(self, *a, **kw):
        if getattr(self.dev, "writes_fail", False):
            raise self._error(-200018, "DAC conversion attempted before data to be converted was available.")
        return write(self, *a, **kw)

    monkeypatch.setattr(SimulatedInterpreter, "write_analog_f64", failing)


@pytest.mark.parametrize("how", ["device removed", "writes fail"])
def test_a_device_lost_mid_run_is_a_fault_and_the_exit_path_says_the_safe_command_was_not_sent(sim_cfg, how,
                                                                                               failing_writes):
    """The device unplugged (every call fails with DeviceRemoved), or only its writes failing:
    a fault at once, the run stops by on_fault: stop; the exit path's safe command fails too,
    and it is said so (with what the device's watchdog does), not raised out of the run or
    the session's close."""
    act = (lambda s: s.driver.device.remove()) if how == "device removed" else \
        (lambda s: setattr(s.driver.device, "writes_fail", True))
    with _run_with(sim_cfg, 2000, {100: act}) as s:
        res = s.run(2000)
        loop = s.loop
    assert len(res.faults) == 1, res.faults
    cause = res.faults[0][1]
    assert ("the device is gone" in cause and "-200045" in cause) if how == "device removed" else "-200018" in cause
    assert res.stopped_by.startswith("fault:")
    assert loop.safe.outcome == "not sent" and ("-200045" if how == "device removed" else "-200018") in loop.safe.error
    line = loop.safe.line(loop.caps)
    assert "could not be sent" in line and "by itself 50 ms after the last command it received" in line, line
    stop = loop.events[-1]
    assert stop["event"] == "stop" and stop["safe_state"] == "not sent" and stop["valves"] == line


def test_a_clean_stop_on_the_simulated_device_sends_the_safe_command(sim_cfg):
    with _run_with(sim_cfg, 200, {}) as s:
        s.run(200)
        safe = s.loop.safe
        dev = s.driver.device
    assert safe.outcome == "sent"  # nidaqmx's write returning is all the driver knows
    assert dev.outputs == (5.0, 5.0)


# --- the watchdog ----------------------------------------------------------------------------


def _configured(cfg, **opts):
    d = sim_driver(cfg, **opts)
    d.configure(safe())
    d.activate()
    return d


def test_the_watchdog_holds_the_safe_voltages_and_is_reset_every_write(sim_cfg):
    d = _configured(sim_cfg)
    try:
        wd = d.device.watchdog_task
        assert wd is not None and wd.timeout == 0.05 and wd.running
        assert wd.states == {"dev1/ao0": 5.0, "dev1/ao1": 5.0}  # plant.valve.safe_voltage
        for k in range(300):  # 120 ms: more than twice the timeout, reset by every write
            d.read(CycleInfo(index=k, lockstep=True))
            d.write(ValveCommand(6.0, 4.0), CycleInfo(index=k))
        assert d.device.calls["control_watchdog_task"] == 300  # counted from the clock's start
        assert not wd.expired and d.device.outputs == (6.0, 4.0)
    finally:
        d.close()


def test_the_outputs_go_safe_by_themselves_when_the_loop_stops_writing(sim_cfg):
    """The loop keeps reading but stops writing (a hung control step): after the timeout the
    device sets the expiration states itself; writes then fail (a DriverError: the loop latches
    a fault), and the safe command on an expired device is no error (it is what it holds)."""
    d = _configured(sim_cfg)
    try:
        for k in range(10):
            d.read(CycleInfo(index=k, lockstep=True))
            d.write(ValveCommand(8.0, 2.0), CycleInfo(index=k))
        assert d.device.outputs == (8.0, 2.0)
        k = 10
        while d.device.outputs != (5.0, 5.0) and k < 1000:
            d.read(CycleInfo(index=k, lockstep=True))
            k += 1
        assert d.device.watchdog_task.expired
        assert (k - 10) * Ts == pytest.approx(0.05, abs=2 * Ts)  # the timeout, in device time
        with pytest.raises(DriverError, match="hardware watchdog expired"):
            d.write(ValveCommand(8.0, 2.0), CycleInfo(index=k))
        d.write(safe(), CycleInfo(index=k))  # no error: the device holds the safe state already
        assert d.diagnostics()["watchdog"] == "expired"
    finally:
        d.close()


def test_the_outputs_go_safe_when_the_process_is_gone(sim_cfg):
    d = _configured(sim_cfg)
    d.read(CycleInfo(lockstep=True))
    d.write(ValveCommand(9.0, 1.0), CycleInfo())
    d.device.run_for(0.02)
    assert d.device.outputs == (9.0, 1.0)
    d.device.run_for(0.04)  # nobody reads or writes: the device clock runs on
    assert d.device.outputs == (5.0, 5.0)
    d.close()


def test_a_reset_is_refused_until_the_expiration_is_cleared(sim_cfg, device_options):
    """Through the loop: a 60 ms host stall (more than the 50 ms timeout) expires the watchdog;
    the write fails -> fault; a reset while the device will not clear is refused by the driver;
    once it clears, the reset is accepted and the outputs follow the commands again."""
    device_options.update(refuse_clear=True)
    cfg = sim_cfg.model_copy(update={"watchdog": sim_cfg.watchdog.model_copy(update={"on_fault": "hold",
                                                                                        "clear_cycles": 5})})
    plan = {500: lambda s: s.driver.device.stall(0.06),
            700: lambda s: s.loop.submit(commands.Reset(), "reset", source="test"),
            750: lambda s: setattr(s.driver.device, "refuse_clear", False),
            800: lambda s: s.loop.submit(commands.Reset(), "reset", source="test")}
    with _run_with(cfg, 1200, plan) as s:
        res = s.run(1200)
        replies = [e for e in s.loop.events if e["event"] == "command"]
        dev = s.driver.device
        wd = dev.watchdog_task
        assert not wd.expired
        assert dev.outputs != (5.0, 5.0)  # control again after the reset
    assert len(res.faults) == 1 and "hardware watchdog expired" in res.faults[0][1]
    assert [e["accepted"] for e in replies] == [False, True]
    assert "reset refused by the driver: the hardware watchdog is still expired" in replies[0]["message"]


# --- safe outputs on every exit path ---------------------------------------------------------------


def test_deactivate_and_close_write_the_safe_voltages_at_once(sim_cfg):
    """A HWTSP write waits for the next sample clock, which stops with deactivate: the driver
    writes the safe voltages on demand as well, so they reach the valves without a clock."""
    d = _configured(sim_cfg)
    for k in range(5):
        d.read(CycleInfo(index=k, lockstep=True))
        d.write(ValveCommand(7.0, 3.0), CycleInfo(index=k))
    d.read(CycleInfo(index=5, lockstep=True))
    assert d.device.outputs == (7.0, 3.0)
    d.deactivate()
    assert d.device.outputs == (5.0, 5.0)
    d.activate()  # and back on the sample clock
    d.read(CycleInfo(lockstep=True))
    d.write(ValveCommand(6.0, 4.0), CycleInfo())
    d.read(CycleInfo(lockstep=True))
    assert d.device.outputs == (6.0, 4.0)
    d.close()
    assert d.device.outputs == (5.0, 5.0) and d.device.tasks == {}
    assert d.close_errors == []


def test_the_hwtsp_output_acts_one_sample_clock_later(sim_cfg):
    d = _configured(sim_cfg)
    try:
        d.read(CycleInfo(lockstep=True))
        d.write(ValveCommand(7.0, 3.0), CycleInfo())
        assert d.device.outputs == (5.0, 5.0)  # written, not generated yet
        d.read(CycleInfo(lockstep=True))
        assert d.device.outputs == (7.0, 3.0)  # at the next sample clock
    finally:
        d.close()


# --- clear errors ----------------------------------------------------------------------------------


def _setup_error(cfg, **opts) -> tuple[str, SimulatedDevice]:
    d = sim_driver(cfg, **opts)
    with pytest.raises(DaqmxSetupError) as ei:
        d.configure(safe())
    assert len(ei.value.lines) == 1 and "\n" not in str(ei.value)
    assert d.device.tasks == {}, "a failed configure leaves nothing behind"
    return str(ei.value), d.device


def test_no_runtime_is_one_line_and_nothing_starts(rig_cfg):
    from nidaqmx.errors import DaqNotFoundError

    try:
        nidaqmx.system.System.local()
        pytest.skip("NI-DAQmx is installed here: the no-runtime message cannot be seen")
    except DaqNotFoundError:
        pass
    d = DaqmxDriver.from_config(rig_cfg)
    with pytest.raises(DaqmxSetupError, match=r"^daqmx: no NI-DAQmx runtime on this machine .*daqmx-sim$"):
        d.configure(safe())
    assert d._tasks == {} and d._filter is None


def test_pneuctl_run_on_a_machine_without_ni_daqmx_exits_2_with_one_line():
    try:
        nidaqmx.system.System.local()
        pytest.skip("NI-DAQmx is installed here")
    except nidaqmx.errors.DaqNotFoundError:
        pass
    r = subprocess.run([sys.executable, "-m", "pneuctl.cli", "run", "--config", str(RIG), "--duration", "1"],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert r.stdout == ""
    assert r.stderr.splitlines() == [r.stderr.strip()] and "no NI-DAQmx runtime" in r.stderr
    assert "Traceback" not in r.stderr


def test_without_the_nidaqmx_package_the_error_says_what_to_install(rig_cfg, monkeypatch):
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # import nidaqmx now raises ImportError
    d = DaqmxDriver.from_config(rig_cfg)
    with pytest.raises(DaqmxSetupError, match=r"pip install 'pneuctl\[daqmx\]'"):
        d.configure(safe())


def test_a_missing_device(sim_cfg):
    msg, _ = _setup_error(sim_cfg, missing=("Dev1",))
    assert msg.startswith("daqmx.pressure.channels.p11: device 'Dev1' of Dev1/ai0 not found; devices on this "
                          "machine: none")
    assert "more: pneuctl doctor lists them" in msg


def test_a_missing_channel(sim_cfg):
    msg, _ = _setup_error(sim_cfg, missing=("Dev1/ai3", "Dev1/ctr1"))
    assert msg.startswith("daqmx.pressure.channels.p22: Dev1/ai3 is not an analog input of Dev1 (Simulated "
                          "PCIe-6363 (pneuctl)); its input channels: Dev1/ai0 .. Dev1/ai31")
    assert "and 1 more" in msg


def test_a_device_without_hardware_timed_single_point(sim_cfg):
    msg, _ = _setup_error(sim_cfg, hwtsp=False)
    assert "cannot do hardware-timed single point on analog inputs" in msg and "needs HWTSP" in msg


def test_a_rate_above_what_the_device_reaches(sim_cfg):
    msg, _ = _setup_error(sim_cfg, max_rate=2000.0)
    assert msg.startswith("loop.period: 2500 Hz is above what Dev1 samples several analog inputs at (2000 Hz)")


def test_a_rate_the_device_coerces_refuses_to_start(sim_cfg):
    """3 kHz is 33333.3 ticks of the 100 MHz timebase: the device runs at 3000.03 Hz, and the
    session refuses a hardware period that is not loop.period."""
    cfg = sim_cfg.model_copy(update={"loop": sim_cfg.loop.model_copy(update={"period": 1 / 3000})})
    with pytest.raises(ConfigError, match="the hardware samples every 0.3333"):
        Session.open(cfg, realtime=False)


def test_a_required_watchdog_the_device_lacks(sim_cfg):
    msg, _ = _setup_error(sim_cfg, watchdog=False)
    assert msg.startswith("daqmx.watchdog: Dev1 cannot arm a watchdog") and "-200662" in msg


def test_an_optional_watchdog_the_device_lacks_is_declared_absent(sim_cfg):
    cfg = sim_cfg.model_copy(update={"daqmx": sim_cfg.daqmx.model_copy(
        update={"watchdog": sim_cfg.daqmx.watchdog.model_copy(update={"use": "auto"})})})
    d = sim_driver(cfg, watchdog=False)
    d.configure(safe())
    try:
        assert not d.capabilities.hardware_safe_state and d.capabilities.safe_state_timeout is None
        assert d.diagnostics()["watchdog"].startswith("not available on Dev1")
    finally:
        d.close()


def test_a_watchdog_timeout_shorter_than_two_cycles_is_a_config_error(rig_cfg):
    cfg = rig_cfg.daqmx.model_copy(update={"watchdog": rig_cfg.daqmx.watchdog.model_copy(update={"timeout": 5e-4})})
    chk = DaqmxDriver.check_config(cfg, Ts)
    assert chk.errors and chk.errors[0][0] == "watchdog.timeout"


def test_the_registry_knows_both_drivers(sim_cfg):
    assert registry.spec("daqmx").load_model() is DaqmxConfig
    s = registry.spec("daqmx-sim")
    assert s.simulated and s.section == "daqmx" and registry.simulation("daqmx-sim") is registry.SIMULATION
    assert isinstance(hal.create_driver("daqmx-sim", sim_cfg), SimulatedDaqmxDriver)


# --- real hardware ----------------------------------------------------------------------------------


def _ni_devices() -> list[str]:
    try:
        return list(nidaqmx.system.System.local().devices.device_names)
    except Exception:
        return []


@pytest.mark.skipif(not _ni_devices(), reason="needs NI-DAQmx and a device: none on this machine (the "
                    "simulated-device tests above cover the driver; this one checks a real device)")
def test_on_real_hardware(tmp_path):  # pragma: no cover - only with hardware
    """With the rig's device attached and config/rig.yaml's channels set to it: one second of
    the loop with the valves held at the safe voltages (no control step runs a valve here)."""
    cfg = load_config(RIG)
    d = DaqmxDriver.from_config(cfg)
    d.configure(safe())
    try:
        d.activate()
        n0 = None
        for k in range(2500):
            s = d.read(CycleInfo(index=k))
            n0 = n0 or s.index
            d.write(safe(), CycleInfo(index=k))
        assert s.index - n0 == 2499 - s.lost
        assert all(math.isfinite(v) for v in (s.p11, s.p12, s.p21, s.p22, s.x1, s.x2))
    finally:
        d.close()
    assert np.isfinite(d.capabilities.period)
