"""Driver contract v3 (hal/contract.py) and how the loop keeps it: lifecycle and cleanup, error
classes, capabilities checked at start, the loop's own copy of the sample, transient errors
by policy, faults the hardware holds (clear_fault), diagnostics in the event log, the
registry of DriverSpecs with plug-ins and their own config checks, the one plant-simulation
section every simulated driver reads, and the simulation scenarios act on."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import hal
from hal import registry
from hal.configfile import ConfigError
from hal.contract import (
    Capabilities,
    ConfigCheck,
    CycleInfo,
    Driver,
    DriverError,
    LifecycleError,
    LifecycleState,
    SensorSample,
    TransientDriverError,
    ValveCommand,
)
from pneuctl import commands
from pneuctl.config import config_model, load_config
from pneuctl.control.supervisor import State
from pneuctl.runtime.session import Session

REPO = Path(__file__).resolve().parent.parent
SIL_YAML = REPO / "config" / "sil.yaml"
Ts = 4.0e-4


@pytest.fixture(scope="module")
def cfg():
    return load_config(SIL_YAML)


class Wrapped(Driver):
    """The SIL plant behind a driver whose behaviour a test changes: declared capabilities,
    errors on given cycles, a hardware fault it holds, diagnostics."""

    name = "wrapped"

    def __init__(self, cfg, caps: Capabilities | None = None):
        super().__init__()
        self.inner = hal.create_driver("sil", cfg)
        self.caps = caps
        self.read_errors: dict[int, Exception] = {}
        self.write_errors: dict[int, Exception] = {}
        self.hw_fault: str | None = None
        self.errors_seen: list[str] = []
        self.returned: list[SensorSample] = []
        self.writes: list[tuple[int, float, float]] = []
        self.diag = {"error_frames": 0}

    @classmethod
    def from_config(cls, config):
        return cls(config)

    @property
    def capabilities(self):
        return self.caps or self.inner.capabilities

    def _on_configure(self):
        self.inner.configure(self.safe_command)

    def _on_activate(self):
        self.inner.activate()

    def _on_close(self):
        self.inner.close()

    def _on_error(self, exc):
        self.errors_seen.append(type(exc).__name__)

    def read(self, cycle):
        e = self.read_errors.get(cycle.index)
        s = self.inner.read(cycle)
        if e is not None:
            raise e
        self.returned.append(s)
        return s

    def write(self, cmd, cycle):
        self.writes.append((cycle.index, cmd.u1, cmd.u2))
        e = self.write_errors.get(cycle.index)
        if e is not None:
            raise e
        self.inner.write(cmd, cycle)

    def clear_fault(self):
        if self.hw_fault:
            return False, self.hw_fault
        return True, ""

    def diagnostics(self):
        return dict(self.diag)

    def truth(self):
        return self.inner.truth()


def session_with(cfg, drv: Driver, monkeypatch, **kw) -> Session:
    monkeypatch.setattr(hal, "create_driver", lambda name, config: drv)
    return Session.open(cfg, realtime=False, **kw)


# --- lifecycle ---------------------------------------------------------------------------------


class Leaky(Driver):
    name = "leaky"

    def __init__(self, fail: bool):
        super().__init__()
        self.fail = fail
        self.opened = self.released = 0

    @classmethod
    def from_config(cls, config):
        return cls(False)

    def _on_configure(self):
        self.opened += 1  # e.g. a bus or a DAQmx task
        if self.fail:
            raise DriverError("device did not answer")

    def _on_close(self):
        self.released += 1

    def read(self, cycle):
        return SensorSample()

    def write(self, cmd, cycle):
        pass


def test_a_failed_configure_releases_what_it_opened():
    d = Leaky(fail=True)
    with pytest.raises(DriverError, match="did not answer"):
        d.configure()
    assert d.opened == 1 and d.released == 1
    assert d.lifecycle is LifecycleState.UNCONFIGURED
    d.close()  # nothing left to release: not released twice
    assert d.released == 1 and d.lifecycle is LifecycleState.CLOSED


def test_a_good_configure_is_released_once_on_close():
    d = Leaky(fail=False)
    d.configure()
    d.activate()
    d.close()
    d.close()
    assert (d.opened, d.released) == (1, 1)


def test_lifecycle_error_is_a_programming_error_not_a_driver_error():
    assert issubclass(LifecycleError, RuntimeError) and not issubclass(LifecycleError, DriverError)
    assert issubclass(TransientDriverError, DriverError)
    d = Leaky(fail=False)
    with pytest.raises(LifecycleError):
        d.activate()


def test_a_lifecycle_error_in_the_loop_fails_loudly(cfg, monkeypatch, tmp_path):
    """A programming error inside read() is raised out of the loop, not latched as a sensor fault."""
    drv = Wrapped(cfg)
    drv.read_errors[5] = LifecycleError("read while inactive")
    with session_with(cfg, drv, monkeypatch, record=tmp_path) as s:
        with pytest.raises(LifecycleError):
            s.run(20)
        assert s.loop.result.faults == []
    assert drv.writes[-1][1:] == (5.0, 5.0)  # the exit path still wrote the safe command


# --- the sample belongs to the driver -----------------------------------------------------------


def test_the_loop_never_writes_into_the_drivers_sample(cfg, monkeypatch, tmp_path):
    drv = Wrapped(cfg)
    drv.read_errors[10] = DriverError("bus off")
    with session_with(cfg, drv, monkeypatch, record=tmp_path) as s:
        s.run(15)
        loop = s.loop
    from pneuctl.recording.telemetry import load

    shared = drv.inner._sample
    assert all(x is shared for x in drv.returned)  # the driver hands out its own object ...
    assert loop.sample is not shared
    # ... and the loop's DRIVER_ERROR mark of cycle 10 went on its own copy only: the driver's
    # object was never marked (its next sample would otherwise carry the mark)
    tel = load(tmp_path).cycles()
    assert tel["status"][10] & hal.SensorStatus.DRIVER_ERROR
    assert not np.any(tel["status"][11:] & hal.SensorStatus.DRIVER_ERROR)
    assert shared.status == 0
    assert "DriverError" in drv.errors_seen  # on_error was called


# --- capabilities --------------------------------------------------------------------------------


def test_a_hardware_period_other_than_the_loop_period_refuses_to_start(cfg, monkeypatch, tmp_path):
    drv = Wrapped(cfg, Capabilities(paces_loop=True, period=4.0016e-4, timebase="device"))
    with pytest.raises(ConfigError) as e:
        session_with(cfg, drv, monkeypatch, record=tmp_path / "rec")
    (line,) = e.value.lines
    assert "0.40016 ms" in line and "loop.period is 0.4 ms" in line
    # refused before activate: the driver is closed again and the valves were never commanded
    assert drv.lifecycle is LifecycleState.CLOSED and drv.writes == [] and drv.inner.lifecycle is LifecycleState.CLOSED
    assert not (tmp_path / "rec").exists()


def test_capabilities_decide_the_channels_not_the_driver_name(cfg, monkeypatch, tmp_path):
    drv = Wrapped(cfg, Capabilities(ground_truth=False))
    with session_with(cfg, drv, monkeypatch, record=tmp_path) as s:
        s.run(5)
    from pneuctl.recording.telemetry import load

    tel = load(tmp_path)
    assert "q_true" not in tel and "tau_contact" not in tel and "q" in tel
    assert tel.meta["capabilities"]["ground_truth"] is False


# --- transient errors and faults ------------------------------------------------------------------


def _transient_cfg(tmp_path, **wd):
    f = tmp_path / "t.yaml"
    opts = ", ".join(f"{k}: {v}" for k, v in {"on_fault": "hold", **wd}.items())
    f.write_text(f"extends: {SIL_YAML}\nwatchdog: {{{opts}}}\n")
    return load_config(f)


def test_isolated_transient_errors_hold_the_command_and_do_not_latch(monkeypatch, tmp_path):
    cfg = _transient_cfg(tmp_path, transient_cycles=3, transient_max=5)
    drv = Wrapped(cfg)
    for k in (100, 150, 200, 260):
        drv.read_errors[k] = TransientDriverError("sensor frame late")
    with session_with(cfg, drv, monkeypatch, record=tmp_path / "rec") as s:
        res = s.run(300)
        wd = s.loop.watchdog
    assert res.faults == [] and wd.transient_total == 4
    w = {k: (u1, u2) for k, u1, u2 in drv.writes if k}
    for k in (100, 150, 200, 260):
        assert w[k] == w[k - 1]  # no new sample: the last command is held
    from pneuctl.recording.telemetry import load

    tel = load(tmp_path / "rec").cycles()
    st = tel["status"][[100, 150]]
    assert np.all(st & hal.SensorStatus.DRIVER_ERROR) and np.all(st & hal.SensorStatus.STALE)
    assert tel["sample_index"][100] == tel["sample_index"][99]  # the recorded sample is the old one
    assert drv.errors_seen.count("TransientDriverError") == 4


def test_consecutive_transient_errors_latch_by_policy(monkeypatch, tmp_path):
    cfg = _transient_cfg(tmp_path, transient_cycles=3)
    drv = Wrapped(cfg)
    for k in (50, 51, 52):
        drv.read_errors[k] = TransientDriverError("sensor frame missing")
    with session_with(cfg, drv, monkeypatch) as s:
        res = s.run(80)
    assert [(round(t / Ts), c) for t, c in res.faults] == [
        (52, "3 consecutive transient driver errors (limit 3; last: sensor frame missing)")]


def test_many_transient_errors_in_the_window_latch(monkeypatch, tmp_path):
    cfg = _transient_cfg(tmp_path, transient_cycles=3, transient_max=4, transient_window=0.1)
    drv = Wrapped(cfg)
    for k in (10, 20, 30, 400, 500, 600, 610):  # 3 in 0.1 s, then spread out, then 4 within 0.1 s
        drv.read_errors[k] = TransientDriverError("tx queue full")
    with session_with(cfg, drv, monkeypatch) as s:
        res = s.run(700)
    assert len(res.faults) == 1 and round(res.faults[0][0] / Ts) == 610
    assert res.faults[0][1].startswith("4 transient driver errors within 0.1 s")


def test_a_driver_fault_latches_at_once(monkeypatch, tmp_path):
    cfg = _transient_cfg(tmp_path)
    drv = Wrapped(cfg)
    drv.write_errors[40] = DriverError("bus-off")
    with session_with(cfg, drv, monkeypatch) as s:
        res = s.run(60)
    assert [(round(t / Ts), c) for t, c in res.faults] == [(40, "driver error: write: bus-off")]
    assert all((u1, u2) == (5.0, 5.0) for k, u1, u2 in drv.writes if k > 40)


def test_a_reset_is_refused_while_the_hardware_holds_its_fault(monkeypatch, tmp_path):
    """LinuxCNC's has_bitten: the driver's clear_fault() must agree before a reset is accepted."""
    cfg = _transient_cfg(tmp_path, clear_cycles=5)
    drv = Wrapped(cfg)
    drv.write_errors[20] = DriverError("hardware watchdog expired")
    drv.hw_fault = "hardware watchdog expired; clear it first"
    plan = {60: "reset", 100: "reset"}
    with session_with(cfg, drv, monkeypatch) as s:
        loop = s.loop

        def hook(k, t):
            if k == 80:
                drv.hw_fault = None  # the operator cleared the expiration on the device
            if k in plan:
                loop.submit(commands.Reset(), "reset", source="test")

        loop.before_cycle = hook
        res = s.run(200)
        events = [e for e in loop.events if e["event"] == "command"]
    assert [(round(e["t"] / Ts), e["accepted"]) for e in events] == [(60, False), (100, True)]
    assert "refused by the driver: hardware watchdog expired" in events[0]["message"]
    assert len(res.faults) == 1 and res.transitions[-1][2] in ("REALIGN", "TRACKING")


def test_diagnostics_go_to_the_event_log_when_they_change(monkeypatch, tmp_path):
    cfg = _transient_cfg(tmp_path)
    drv = Wrapped(cfg)
    with session_with(cfg, drv, monkeypatch) as s:
        loop = s.loop

        def hook(k, t):
            if k == 3000:
                drv.diag["error_frames"] = 7

        loop.before_cycle = hook
        s.run(6000)
        diag = [e for e in loop.events if e["event"] == "diagnostics"]
    # the first look (0.1 s), the change (after 1.2 s, at the next 1 s look), and the stop
    assert [d["error_frames"] for d in diag] == [0, 7, 7]
    assert diag[1]["t"] >= 1.2 and diag[-1]["t"] == pytest.approx(6000 * Ts)


# --- the registry ---------------------------------------------------------------------------------


class LabDriver(Wrapped):
    name = "lab"

    @classmethod
    def check_config(cls, section, period):
        out = ConfigCheck(summary=[f"lab         bus {section.bus} at {1 / period:.0f} Hz"])
        if section.bus == "overloaded":
            out.errors.append(("bus", "load 140 % above the budget of 70 % (arithmetic here)"))
        return out


def _lab_plugin(monkeypatch):
    from pydantic import Field

    from hal.model.params import Strict

    class LabConfig(Strict):
        bus: str = Field("can0")

    spec = registry.DriverSpec("lab", f"{__name__}:LabDriver", section="lab", config_model=None)
    monkeypatch.setattr(registry.DriverSpec, "load_model",
                        lambda self: LabConfig if self.name == "lab" else registry._load(self.config_model)
                        if self.config_model else None)

    class EP:
        name = "lab"
        value = "labdrivers:SPEC"

        def load(self):
            return spec

    class Broken:
        name = "broken"
        value = "nowhere:SPEC"

        def load(self):
            raise ImportError("No module named 'nowhere'")

    monkeypatch.setattr(registry.metadata, "entry_points", lambda group: [EP(), Broken()])
    registry.specs.cache_clear()
    config_model.cache_clear()


@pytest.fixture
def lab(monkeypatch):
    _lab_plugin(monkeypatch)
    yield
    registry.specs.cache_clear()
    config_model.cache_clear()


def test_a_plug_in_driver_needs_no_edit_of_pneuctl(lab, tmp_path):
    from click.testing import CliRunner

    from pneuctl.cli import main

    assert "lab" in registry.available() and "sil" in registry.available()
    f = tmp_path / "lab.yaml"
    f.write_text(f"extends: {REPO / 'config' / 'joint.yaml'}\ndriver: lab\nlab: {{bus: vcan0}}\n")
    cfg = load_config(f)
    assert cfg.driver == "lab" and cfg.lab.bus == "vcan0" and cfg.driver_section is cfg.lab
    r = CliRunner().invoke(main, ["check-config", str(f)])
    assert r.exit_code == 0, r.output
    assert "lab         bus vcan0 at 2500 Hz" in r.stdout
    f.write_text(f"extends: {REPO / 'config' / 'joint.yaml'}\ndriver: lab\nlab: {{bus: overloaded}}\n")
    r = CliRunner().invoke(main, ["check-config", str(f)])
    assert r.exit_code == 2
    assert r.stderr.strip() == f"{f.relative_to(Path.cwd()) if f.is_relative_to(Path.cwd()) else f}: lab.bus: " \
                               "load 140 % above the budget of 70 % (arithmetic here)"


def test_a_broken_plug_in_only_breaks_the_configs_that_use_it(lab, tmp_path):
    assert load_config(SIL_YAML).driver == "sil"
    f = tmp_path / "b.yaml"
    f.write_text(f"extends: {REPO / 'config' / 'joint.yaml'}\ndriver: broken\n")
    with pytest.raises(ConfigError) as e:
        registry.spec("broken")
    assert "failed to load (No module named 'nowhere')" in str(e.value)
    with pytest.raises(ConfigError) as e:
        load_config(f)
    assert "driver: must be one of" in str(e.value)


def test_the_simulation_sections_checks_and_summary(cfg):
    chk = registry.check_config("sil", cfg)
    assert chk.errors == [] and chk.summary[0].startswith("sil         RK4 step 10 us (40 per cycle), seed 1")
    assert chk.summary[1].startswith("stability   |lambda h| <= 0.24")
    bad = registry.check_config("sil", cfg.model_copy(update={"sil": cfg.sil.model_copy(update={"step": 3e-5})}))
    assert bad.errors and bad.errors[0][0] == "sil.step"


@pytest.mark.parametrize("name", ["sil", "daqmx-sim", "can-emulated"])
def test_every_simulated_driver_reads_the_one_simulation_section(name):
    """Not its own section: the plant simulation's, because its spec says `simulated`."""
    s = registry.spec(name)
    assert s.simulated and registry.simulation(name) is registry.SIMULATION
    assert s.section != registry.SIMULATION.section
    assert registry.sections_of(name)[0] == "sil"
    assert registry.sections()["sil"] is registry.SIMULATION.load_model()
    assert registry.simulation("can") is None and "sil" not in registry.sections_of("can")


def test_a_plug_in_may_not_take_the_simulation_section_as_its_own(monkeypatch):
    spec = registry.DriverSpec("thief", f"{__name__}:LabDriver", section="sil")

    class EP:
        name = "thief"
        value = "thief:SPEC"

        def load(self):
            return spec

    monkeypatch.setattr(registry.metadata, "entry_points", lambda group: [EP()])
    registry.specs.cache_clear()
    try:
        assert "thief" not in registry.available()
        with pytest.raises(ConfigError, match="names sil: as its own section, which is the plant simulation's"):
            registry.spec("thief")
    finally:
        registry.specs.cache_clear()


def test_no_driver_name_tests_in_the_runtime():
    """Capabilities, not names: the runtime never asks which driver it runs."""
    import re

    for p in sorted((REPO / "pneuctl").rglob("*.py")):
        text = p.read_text()
        assert not re.search(r"""driver\s*[!=]=\s*["']""", text), p
        assert "truth() is not None" not in text, p
        assert not re.search(r"driver\.plant\b", text), p  # a simulated plant only through Driver.simulation


@pytest.mark.parametrize("name", ["sil", "daqmx-sim", "can-emulated"])
def test_a_simulated_driver_gives_its_plant_to_scenarios(name):
    cfg = load_config(REPO / "config" / {"sil": "sil.yaml", "daqmx-sim": "rig-sim.yaml",
                                         "can-emulated": "can-emulated.yaml"}[name])
    drv = hal.create_driver(name, cfg)
    try:
        sim = drv.simulation
        assert sim is not None and sim is drv.plant
        sim.set_contact(0.1, 20.0)
        assert drv.plant.contact.angle == 0.1 and drv.plant.contact.stiffness == 20.0
        sim.remove_contact()
        assert drv.plant.contact is None
    finally:
        drv.close()


def test_a_scenario_refuses_a_simulated_spec_whose_driver_gives_no_simulation(monkeypatch, tmp_path):
    from hal.sil.driver import SilDriver
    from pneuctl.experiments.scenario import load_scenario
    from pneuctl.experiments.sim import run_scenario

    ls = load_scenario(REPO / "config" / "scenarios" / "contact-loss.yaml")
    monkeypatch.setattr(SilDriver, "simulation", property(lambda self: None))
    with pytest.raises(ConfigError) as e:
        run_scenario(ls, tmp_path / "r", duration=0.01)
    assert str(e.value) == ("driver sil: its spec says simulated, but the driver gives no simulation "
                            "(Driver.simulation) for the scenario's environment events")


def test_cycle_info_and_sample_copy_are_complete():
    import dataclasses

    s = SensorSample(*range(1, 13))
    d = s.copy()
    assert d is not s and dataclasses.astuple(d) == dataclasses.astuple(s) == tuple(range(1, 13))
    assert {f.name for f in dataclasses.fields(CycleInfo)} == {"index", "deadline_ns", "start_ns", "period_ns",
                                                               "missed", "lockstep"}
    assert ValveCommand().u1 == 5.0 and math.isfinite(ValveCommand().u2)
    assert State.STOPPED.name == "STOPPED"
