"""`pneuctl doctor`: every check on fake inputs (sysfs trees, limits, a fake clock), and the
command on this machine, which must report (not crash) that there is no NI-DAQmx runtime and,
where it is so, no PREEMPT_RT kernel. The latency test is judged on a fake clock; on the real
one it only prints."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from hal import registry
from hal.can import doctor as can_doctor
from hal.contract import DoctorCheck
from hal.daqmx.simulated import SimulatedDaqmxDriver
from hal.sil.driver import SilDriver
from pneuctl.config import load_config
from pneuctl.diagnostics import doctor
from pneuctl.schema.realtime import RealtimeConfig

REPO = Path(__file__).resolve().parent.parent
LINE = re.compile(r"^(PASS|WARN|FAIL)  \S+ +\S.*$")


def _sys(tmp_path, **files) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel.replace("__", "/")
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


def test_kernel(tmp_path, monkeypatch):
    monkeypatch.setattr(doctor.platform, "version", lambda: "#1 SMP PREEMPT_DYNAMIC")
    c = doctor.kernel(_sys(tmp_path / "a"))
    assert c.status == "WARN" and "not PREEMPT_RT" in c.text and "PREEMPT_DYNAMIC" in c.text and c.todo
    assert doctor.kernel(_sys(tmp_path / "b", kernel__realtime="1\n")).status == "PASS"


def test_governor_and_isolated_cpus(tmp_path):
    root = _sys(tmp_path, devices__system__cpu__cpu0__cpufreq__scaling_governor="performance\n",
                devices__system__cpu__cpu1__cpufreq__scaling_governor="powersave\n",
                devices__system__cpu__isolated="1-2\n")
    g = doctor.governor(root)
    assert g.status == "WARN" and "powersave on cpu1" in g.text and "cpupower" in g.todo
    assert doctor.isolated(RealtimeConfig(cpus=[1]), root).status == "PASS"
    assert doctor.isolated(RealtimeConfig(cpus=[0]), root).status == "WARN"
    assert doctor.isolated(RealtimeConfig(), root).todo == "set loop.realtime.cpus: [1]"
    assert doctor.governor(tmp_path / "none").status == "WARN"
    assert doctor.isolated(RealtimeConfig(), tmp_path / "none").status == "WARN"


@pytest.fixture
def normal_user(monkeypatch):
    monkeypatch.setattr(doctor.os, "geteuid", lambda: 1000)
    monkeypatch.setattr(doctor, "has_capability", lambda bit: False)


def test_limits_of_a_normal_user(monkeypatch, normal_user):
    monkeypatch.setattr(doctor, "rtprio_limits", lambda: (0, 0))
    monkeypatch.setattr(doctor, "memlock_limits", lambda: (8 << 20, 8 << 20))
    r = doctor.rtprio(RealtimeConfig(priority=80))
    assert r.status == "WARN" and "rtprio limit 0" in r.text and "limits.conf" in r.todo
    assert doctor.rtprio(RealtimeConfig(priority=80, require=["sched_fifo"])).status == "FAIL"
    m = doctor.memlock(RealtimeConfig(require=["lock_memory"]))
    assert m.status == "FAIL" and "8192 kB" in m.text and "memlock unlimited" in m.todo
    monkeypatch.setattr(doctor, "rtprio_limits", lambda: (99, 99))
    monkeypatch.setattr(doctor, "memlock_limits", lambda: (doctor.INF, doctor.INF))
    assert doctor.rtprio(RealtimeConfig(priority=80, require=["sched_fifo"])).status == "PASS"
    assert doctor.memlock(RealtimeConfig(require=["lock_memory"])).status == "PASS"


def test_wakeup_latency_request(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    ok = doctor.wakeup_latency(RealtimeConfig(), str(dev))
    assert ok.status == "PASS" and "holds 0 us" in ok.text
    missing = doctor.wakeup_latency(RealtimeConfig(), str(tmp_path / "none"))
    assert missing.status == "WARN" and "does not exist" in missing.text and "udev" in missing.todo
    assert doctor.wakeup_latency(RealtimeConfig(require=["cpu_dma_latency"]), str(tmp_path / "none")).status == "FAIL"
    assert doctor.wakeup_latency(RealtimeConfig(cpu_dma_latency=None), str(tmp_path / "none")).status == "PASS"


class FakeClock:
    """RealtimeClock's interface with scripted latencies (ns) and missed cycles."""

    def __init__(self, lat, missed=0):
        self.lat, self.n, self.total_missed, self.latency_ns = list(lat), 0, missed, 0

    def start(self):
        pass

    def wait(self, k):
        self.latency_ns = self.lat[self.n % len(self.lat)]
        self.n += 1
        return k


@pytest.mark.parametrize("lat,missed,status", [([1_000] * 100, 0, "PASS"), ([1_000] * 95 + [300_000] * 5, 0, "WARN"),
                                               ([1_000] * 99 + [600_000], 2, "WARN"),
                                               ([1_000] * 99 + [6_000_000], 1, "FAIL")])
def test_latency_verdict(monkeypatch, lat, missed, status):
    monkeypatch.setattr(doctor, "apply_realtime", lambda rt: SimpleNamespace(applied=[], warnings=[]))
    c = doctor.latency(4e-4, RealtimeConfig(), 2e-4, 5e-3, seconds=0.04,
                       clock=lambda period, spin: FakeClock(lat, missed))
    assert c.status == status, c.line()
    assert "wake-up p99" in c.text and f"{missed} missed" in c.text


def test_daqmx_checks_on_the_simulated_device_name_each_missing_channel(monkeypatch):
    monkeypatch.setattr(SimulatedDaqmxDriver, "device_options", {"missing": ("Dev1/ai2", "Dev1/ao1")})
    checks = doctor.driver_checks(load_config(REPO / "config" / "rig-sim.yaml"))
    fails = [c.text for c in checks if c.status == "FAIL"]
    assert len(fails) == 2
    assert fails[0].startswith("daqmx.pressure.channels.p21: Dev1/ai2 is not an analog input of Dev1")
    assert fails[1].startswith("daqmx.valves.channels.u2: Dev1/ao1 is not an analog output of Dev1")
    assert sum(c.status == "PASS" and "on Dev1" in c.text for c in checks) == 6


def test_can_checks_on_python_cans_virtual_bus():
    section = SimpleNamespace(interface="virtual", channel="pneuctl-doctor-test", fd=True, bitrate=1_000_000,
                              data_bitrate=5_000_000)
    checks = can_doctor.checks(section)
    assert checks[0].status == "PASS" and "opens: protocol" in checks[0].text and "state ACTIVE" in checks[0].text
    assert all(c.status != "FAIL" for c in checks)
    bad = can_doctor.checks(SimpleNamespace(interface="no-such-interface", channel="x"))
    assert bad[0].status == "FAIL" and "cannot open" in bad[0].text


def test_the_driver_checks_are_what_the_driver_declares(monkeypatch):
    """doctor.py knows no driver: the can driver's checks come from CanDriver.doctor, and a
    driver that declares none gets one line, PASS for a simulated plant."""
    cfg = load_config(REPO / "config" / "can-sil.yaml")
    assert cfg.driver == "can"
    seen = []
    monkeypatch.setattr(can_doctor, "checks", lambda section: seen.append(section) or [
        DoctorCheck("PASS", "can", "declared by the driver")])
    assert [c.line() for c in doctor.driver_checks(cfg)] == ["PASS  can         declared by the driver"]
    assert seen == [cfg.can]
    sil = load_config(REPO / "config" / "sil.yaml")
    assert registry.doctor("sil", sil) is None
    assert [c.line() for c in doctor.driver_checks(sil)] == [
        "PASS  driver      sil: the simulated plant, no hardware to check"]
    emulated = load_config(REPO / "config" / "can-emulated.yaml")
    assert [c.status for c in doctor.driver_checks(emulated)] == ["PASS"]  # no interface: its bus is in-process
    monkeypatch.setattr(SilDriver, "doctor", classmethod(lambda cls, config: [
        DoctorCheck("FAIL", "plant", f"{config.sil.step:g} s step", "a real check would say what to do")]))
    assert [c.line() for c in doctor.driver_checks(sil)] == [
        "FAIL  plant       1e-05 s step; do: a real check would say what to do"]


def test_doctor_on_this_machine_reports_no_ni_runtime_and_the_kernel():
    """Run as a person would; the latency numbers are printed, never judged here."""
    r = subprocess.run([sys.executable, "-m", "pneuctl.cli", "doctor", "--config", "config/rig.yaml",
                        "--seconds", "0.2"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stdout.splitlines()
    assert all(LINE.match(x) for x in lines[:-1]), lines
    names = [x.split()[1] for x in lines[:-1]]
    assert names[:7] == ["kernel", "rtprio", "memlock", "wakeup", "cpufreq", "isolcpus", "latency"]
    try:
        import nidaqmx

        nidaqmx.system.System.local()
        has_ni = True
    except Exception:
        has_ni = False
    if not has_ni:
        assert any(x.startswith("FAIL  daqmx       no NI-DAQmx runtime on this machine") for x in lines)
        assert r.returncode == 1
    rt = Path("/sys/kernel/realtime")
    if not (rt.exists() and rt.read_text().strip() == "1") and "PREEMPT_RT" not in os.uname().version:
        assert lines[0].startswith("WARN  kernel      not PREEMPT_RT")
    assert re.fullmatch(r"\d+ checks: \d+ passed or warned, \d+ failed", lines[-1])


def test_doctor_with_a_bad_config_is_a_usage_error(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("driver: nope\n")
    r = subprocess.run([sys.executable, "-m", "pneuctl.cli", "doctor", "--config", str(f), "--seconds", "0.1"],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert r.returncode == 2 and "driver" in r.stderr and "Traceback" not in r.stderr


def test_doctor_without_the_nidaqmx_package_says_the_fix_once(monkeypatch):
    import hal.daqmx.doctor as daqmx_doctor
    from hal.daqmx.driver import DaqmxSetupError

    def missing():
        raise DaqmxSetupError("daqmx: the nidaqmx package is not installed (No module named 'nidaqmx'); install "
                              "it with pip install 'pneuctl[daqmx]'")

    monkeypatch.setattr(daqmx_doctor, "import_nidaqmx", missing)
    (check,) = daqmx_doctor.checks(object())
    assert check.line() == ("FAIL  nidaqmx     the nidaqmx package is not installed (No module named 'nidaqmx'); "
                            "do: pip install 'pneuctl[daqmx]'")
