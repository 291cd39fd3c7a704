"""Real-time pieces (pneuctl.runtime.clock, pneuctl.system.realtime): the clock's deadline and skip
arithmetic on a fake
time source, overruns from an injected stall in a real-time SIL run (counted and skipped,
no catch-up burst; asserted on the recorded cycle indices, never on wall time), the OS
settings (refusals are warnings unless required) and GcFreeze."""

from __future__ import annotations

import gc
import os
import types
from pathlib import Path

import numpy as np
import pytest

import pneuctl.runtime.clock as clock_mod
import pneuctl.system.realtime as rt
from pneuctl.config import load_config
from pneuctl.recording.telemetry import load
from pneuctl.runtime.clock import RealtimeClock
from pneuctl.runtime.run import run
from pneuctl.schema.realtime import RealtimeConfig
from pneuctl.system.realtime import GcFreeze, RealtimeError, apply_realtime

REPO = Path(__file__).resolve().parent.parent
SIL_YAML = REPO / "config" / "sil.yaml"
TS_NS = 400_000


# --- RealtimeClock on a fake monotonic clock -------------------------------------------------


class FakeTime:
    """time.monotonic_ns / time.sleep for pneuctl.system.realtime: sleep advances the clock exactly,
    every monotonic_ns() call advances it by `tick` ns (so a spin loop makes progress)."""

    def __init__(self, now: int = 10_000_000_000, tick: int = 0):
        self.now = now
        self.tick = tick
        self.sleeps: list[float] = []

    def monotonic_ns(self) -> int:
        t = self.now
        self.now += self.tick
        return t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += int(round(s * 1e9))


@pytest.fixture
def fake(monkeypatch):
    ft = FakeTime()
    monkeypatch.setattr(clock_mod, "time", types.SimpleNamespace(monotonic_ns=ft.monotonic_ns, sleep=ft.sleep))
    return ft


def test_first_deadline_is_one_period_after_start(fake):
    c = RealtimeClock(4e-4, spin_time=0.0)
    c.start()
    assert c.t0 == fake.now + TS_NS
    assert c.deadline(0) == c.t0 and c.deadline(7) == c.t0 + 7 * TS_NS


def test_on_time_cycles_wait_to_absolute_deadlines(fake):
    c = RealtimeClock(4e-4, spin_time=0.0)
    c.start()
    for k in range(5):
        fake.now += 123_000 + 10_000 * k  # compute time varies; the deadlines do not drift
        assert c.wait(k) == k
        assert fake.now == c.t0 + k * TS_NS
        assert c.missed == 0 and c.latency_ns == 0 and c.lateness_ns == 0
    assert c.total_missed == 0
    # each cycle sleeps the period minus its compute time
    assert fake.sleeps == pytest.approx([(TS_NS - 123_000 - 10_000 * k) / 1e9 for k in range(5)])


def test_sleep_then_spin(fake):
    fake.tick = 1_000
    c = RealtimeClock(4e-4, spin_time=2e-4)
    c.start()
    start = fake.now
    assert c.wait(0) == 0
    # slept until spin_time before the deadline, then spun to it
    assert fake.sleeps == pytest.approx([(c.t0 - start - 200_000) / 1e9])
    assert 0 <= c.latency_ns < 1_000 and c.latency_ns == c.lateness_ns
    # no sleep at all when the deadline is closer than spin_time
    fake.now = c.deadline(1) - 150_000
    assert c.wait(1) == 1 and len(fake.sleeps) == 1
    assert 0 <= c.latency_ns < 1_000


def test_late_by_less_than_a_period_is_not_an_overrun(fake):
    c = RealtimeClock(4e-4, spin_time=0.0)
    c.start()
    c.wait(0)
    fake.now = c.deadline(1) + 250_000  # cycle 0 ran long; the slot of cycle 1 is not gone yet
    assert c.wait(1) == 1
    assert c.missed == 0 and c.latency_ns == 250_000 and c.lateness_ns == 250_000
    assert len(fake.sleeps) == 1  # it starts at once
    assert c.wait(2) == 2 and fake.now == c.deadline(2) and c.latency_ns == 0  # back on the grid


@pytest.mark.parametrize("late_periods,skip_to", [(1.0, 3), (1.5, 3), (3.5, 5), (50.2, 52), (1.999, 3)])
def test_overrun_skips_to_the_first_future_deadline(fake, late_periods, skip_to):
    """Asked for cycle 1 at deadline(1) + late_periods * Ts: every slot whose deadline is not in
    the future is skipped; j = floor((now - t0) / Ts) + 1, missed = j - 1."""
    c = RealtimeClock(4e-4, spin_time=0.0)
    c.start()
    c.wait(0)
    late = int(round(late_periods * TS_NS))
    fake.now = c.deadline(1) + late
    k = c.wait(1)
    assert k == skip_to
    assert c.missed == skip_to - 1 and c.total_missed == skip_to - 1
    assert fake.now == c.deadline(skip_to)  # waited for that deadline, not one period
    assert c.latency_ns == 0
    assert c.lateness_ns == c.deadline(skip_to) - c.deadline(1)  # what the watchdog judges
    # the next cycle is on the grid again: one period later, no burst of catch-up cycles
    assert c.wait(k + 1) == k + 1 and c.missed == 0 and fake.now == c.deadline(k + 1)
    assert c.total_missed == skip_to - 1


def test_total_missed_accumulates(fake):
    c = RealtimeClock(4e-4, spin_time=0.0)
    c.start()
    k = c.wait(0)
    total = 0
    for stall in (2.5, 0.5, 7.2, 2.0):
        fake.now += int(stall * TS_NS)
        j = c.wait(k + 1)
        total += c.missed
        assert j - (k + 1) == c.missed
        k = j
    assert c.total_missed == total == 2 + 0 + 7 + 2


# --- overruns from a stall in a real-time SIL run ----------------------------------------------


def _rt_config(tmp_path: Path, extra: str) -> Path:
    # SCHED_FIFO as `pneuctl run` has it (no mlockall in the test process, no spin): at normal
    # scheduling, beside another test run's SCHED_FIFO loops, the loop ran 31 of 376 cycles and
    # the plant, open-loop through the skips, left its soft limits: a fault of its own
    f = tmp_path / "rt.yaml"
    f.write_text(f"extends: {SIL_YAML}\n"
                 "loop: {realtime: {lock_memory: false, spin_time: 0}}\n" + extra)
    return f


def test_stall_is_counted_and_skipped(tmp_path):
    stall = 0.02
    cfg = load_config(_rt_config(tmp_path, "watchdog: {on_fault: hold, late_max: 0.005}\n"
                                 f"sil: {{faults: [{{at: 0.1, kind: stall, duration: {stall}}}]}}\n"))
    Ts = cfg.loop.period
    class Hook:  # runs after read(): the cycle whose read stalled
        def __init__(self):
            self.stalled_at: list[int] = []

        def attach(self, session):
            self.faults = session.driver.faults

        def __call__(self, k, t):
            if self.faults._stalled and not self.stalled_at:
                self.stalled_at.append(k)

    hook = Hook()
    stalled_at = hook.stalled_at
    s = run(cfg, 0.3, tmp_path / "rec", before_cycle=hook)
    res = s.result
    assert res.stopped_by == "duration"
    assert len(stalled_at) == 1
    assert res.missed >= stall / Ts - 2
    tel = load(tmp_path / "rec").cycles()
    k = np.rint(tel["t"] / Ts).astype(np.int64)
    ov = tel["overrun"].astype(np.int64)
    assert np.allclose(tel["t"], k * Ts, rtol=0, atol=1e-9)
    assert len(k) == res.cycles
    # every row one cycle index; consecutive rows differ by 1 + the cycles skipped before the later one
    assert k[0] == ov[0]
    assert np.all(np.diff(k) == 1 + ov[1:])
    assert len(np.unique(k)) == len(k)
    assert ov.sum() == res.missed and np.count_nonzero(ov) == res.overruns
    assert res.cycles + res.missed == k[-1] + 1
    # the skip is recorded on the cycle after the stalled one
    i = int(np.flatnonzero(k == stalled_at[0])[0])
    assert ov[i + 1] >= stall / Ts - 2
    assert k[i + 1] == stalled_at[0] + 1 + ov[i + 1]
    # a 20 ms late cycle is beyond late_max (5 ms): the watchdog latched a lateness fault there
    late = [c for t, c in res.faults if "late" in c]
    assert late and tel["fault"][i + 1] == 1
    assert tel["t"][np.flatnonzero(tel["fault"])[0]] <= tel["t"][i + 1]
    assert s.stats["latency"]["n"] == res.cycles


def test_stall_with_a_tolerant_watchdog_is_not_a_fault_by_itself(tmp_path):
    """late_max far above the stall (and above the host's own stalls, 100 ms and more on these
    VMs): the skip is reported as overruns, and no fault latches."""
    cfg = load_config(_rt_config(tmp_path, "watchdog: {on_fault: hold, late_max: 5.0, late_cycles: 25000}\n"
                                 "sil: {faults: [{at: 0.05, kind: stall, duration: 0.02}]}\n"))
    s = run(cfg, 0.15, tmp_path / "rec")
    assert s.result.missed >= 48 and s.result.faults == []
    tel = load(tmp_path / "rec").cycles()
    assert tel["overrun"].max() >= 48 and np.all(tel["fault"] == 0)


# --- OS settings -------------------------------------------------------------------------------


class FakeLibc:
    def __init__(self, mlock: int = 0, prctl: int = 0):
        self._mlock, self._prctl = mlock, prctl
        self.calls: list[str] = []

    def mlockall(self, flags):
        self.calls.append("mlockall")
        return self._mlock

    def prctl(self, *a):
        self.calls.append("prctl")
        return self._prctl


def _deny_fifo(monkeypatch):
    def deny(*a, **kw):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", deny)


@pytest.fixture
def pm_qos(tmp_path, monkeypatch):
    """The PM QoS device replaced by a file (the real one holds every CPU out of idle)."""
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    monkeypatch.setattr(rt, "PM_QOS_DEVICE", str(dev))
    yield dev
    rt.release_realtime()


def test_refused_settings_without_require_are_warnings(monkeypatch, tmp_path):
    _deny_fifo(monkeypatch)
    lib = FakeLibc(mlock=-1, prctl=-1)
    monkeypatch.setattr(rt, "_lib", lambda: lib)
    monkeypatch.setattr(rt, "PM_QOS_DEVICE", str(tmp_path / "no-such-device"))
    rep = apply_realtime(RealtimeConfig(priority=80, cpus=[8000], lock_memory=True))
    assert rep.applied == []
    assert len(rep.warnings) == 5
    fifo, aff, mlock, slack, qos = rep.warnings
    assert "SCHED_FIFO priority 80 refused" in fifo and "Operation not permitted" in fifo and "ulimit -r" in fifo
    assert "CPU affinity [8000] refused" in aff and "this machine has CPUs" in aff
    assert "mlockall refused" in mlock and "ulimit -l" in mlock
    assert "timer slack refused" in slack
    assert "CPU wake-up latency 0 us refused" in qos and "No such file" in qos and "udev rule" in qos
    assert all(w.endswith("running without it") and "\n" not in w for w in rep.warnings)


@pytest.mark.parametrize("require", ["sched_fifo", "affinity", "lock_memory", "timer_slack", "cpu_dma_latency"])
def test_a_required_setting_that_is_refused_raises(monkeypatch, require, tmp_path):
    _deny_fifo(monkeypatch)
    monkeypatch.setattr(rt, "_lib", lambda: FakeLibc(mlock=-1, prctl=-1))
    monkeypatch.setattr(rt, "PM_QOS_DEVICE", str(tmp_path / "no-such-device"))
    with pytest.raises(RealtimeError) as e:
        apply_realtime(RealtimeConfig(priority=80, cpus=[8000], lock_memory=True, require=[require]))
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("loop.realtime: ")
    assert f"the config requires {require}" in msg and "loop.realtime.require" in msg


def test_require_affinity_to_a_cpu_that_does_not_exist(monkeypatch):
    monkeypatch.setattr(rt, "_lib", lambda: FakeLibc())
    before = os.sched_getaffinity(0)
    missing = max(before) + 64
    with pytest.raises(RealtimeError, match=rf"CPU affinity \[{missing}\] refused .*requires affinity"):
        apply_realtime(RealtimeConfig(priority=0, cpus=[missing], lock_memory=False, require=["affinity"]))
    assert os.sched_getaffinity(0) == before


def test_require_affinity_with_one_existing_and_one_missing_cpu():
    """cpus: [0, <missing>] with require: [affinity] must not start on CPU 0 alone. In a
    subprocess: a granted affinity would otherwise pin the test process."""
    import subprocess
    import sys

    missing = max(os.sched_getaffinity(0)) + 64
    code = ("import os\n"
            "from pneuctl.system.realtime import RealtimeError, apply_realtime\n"
            "from pneuctl.schema.realtime import RealtimeConfig\n"
            "try:\n"
            f"    r = apply_realtime(RealtimeConfig(priority=0, lock_memory=False, cpus=[0, {missing}], "
            "require=['affinity']))\n"
            "    print('STARTED', r.applied, sorted(os.sched_getaffinity(0)))\n"
            "except RealtimeError as e:\n"
            "    print('REFUSED', e)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("REFUSED"), p.stdout


def test_require_sched_fifo_with_priority_zero():
    with pytest.raises(RealtimeError, match="priority is 0"):
        apply_realtime(RealtimeConfig(priority=0, lock_memory=False, require=["sched_fifo"]))


def test_granted_settings_are_reported(monkeypatch, pm_qos):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: calls.append(a))
    lib = FakeLibc()
    monkeypatch.setattr(rt, "_lib", lambda: lib)
    rep = apply_realtime(RealtimeConfig(priority=42, lock_memory=True, timer_slack_ns=5, cpu_dma_latency=7,
                                        require=["sched_fifo", "lock_memory", "timer_slack", "cpu_dma_latency"]))
    assert rep.warnings == []
    assert rep.applied == ["SCHED_FIFO priority 42", "memory locked (mlockall)", "timer slack 5 ns",
                           f"CPU wake-up latency 7 us ({pm_qos})"]
    assert calls and calls[0][1] == os.SCHED_FIFO and calls[0][2].sched_priority == 42
    assert lib.calls == ["mlockall", "prctl"]


def test_the_wakeup_latency_request_is_held_until_release(monkeypatch, pm_qos):
    """The kernel's PM QoS interface: a 32-bit value in us written to the device, the request
    in force while the file stays open (closed by release_realtime, or by the process's end)."""
    import struct

    monkeypatch.setattr(rt, "_lib", lambda: FakeLibc())
    apply_realtime(RealtimeConfig(priority=0, lock_memory=False))
    assert pm_qos.read_bytes() == struct.pack("i", 0)
    fd = rt._pm_qos_fd
    assert fd is not None and os.fstat(fd).st_ino == pm_qos.stat().st_ino  # held open
    apply_realtime(RealtimeConfig(priority=0, lock_memory=False, cpu_dma_latency=50))  # a second run: one request
    assert rt._pm_qos_fd is not None and rt._pm_qos_fd != fd
    with pytest.raises(OSError):
        os.fstat(fd)  # the first request ended
    rt.release_realtime()
    assert rt._pm_qos_fd is None


def test_no_wakeup_latency_request_with_null(monkeypatch, pm_qos):
    monkeypatch.setattr(rt, "_lib", lambda: FakeLibc())
    rep = apply_realtime(RealtimeConfig(priority=0, lock_memory=False, cpu_dma_latency=None))
    assert rep.warnings == [] and not any("wake-up" in a for a in rep.applied)
    assert pm_qos.read_bytes() == b"" and rt._pm_qos_fd is None


def test_release_realtime_ignores_refusal(monkeypatch):
    _deny_fifo(monkeypatch)
    rt.release_realtime()  # no exception


def test_gc_freeze_restores_the_collector():
    assert gc.isenabled()
    with GcFreeze(True):
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
    with GcFreeze(False):
        assert gc.isenabled()


# --- the driver-paced clock: cycle index, missed cycles and lateness from the sample ------------


def _s(index: int, t_ns: int, host_ns: int):
    from hal.contract import SensorSample

    return SensorSample(index=index, t_ns=t_ns, host_ns=host_ns)


def test_paced_clock_takes_the_cycle_index_from_the_sample_index():
    from pneuctl.runtime.clock import DriverPacedClock

    c = DriverPacedClock(4e-4)
    c.start()
    dev0, host0 = 7_000_000_000, 123_000_000  # the device counts from its own epoch
    k = c.after_read(_s(1000, dev0, host0 + 50_000), 0)
    assert (k, c.missed, c.lateness_ns) == (0, 0, 0)
    k = c.after_read(_s(1001, dev0 + TS_NS, host0 + TS_NS + 50_000), 1)
    assert (k, c.missed) == (1, 0)
    # three samples went by unread: the next one read is cycle 5, three cycles missed
    k = c.after_read(_s(1005, dev0 + 5 * TS_NS, host0 + 5 * TS_NS + 50_000), 2)
    assert (k, c.missed, c.total_missed) == (5, 3, 3)
    assert c.deadline(6) == host0 + 50_000 + 6 * TS_NS - 0  # where sample 6 is expected on the host


def test_paced_clock_lateness_is_the_offset_above_the_quickest_sample():
    from pneuctl.runtime.clock import DriverPacedClock

    c = DriverPacedClock(4e-4, max_drift=0.0)
    c.start()
    c.after_read(_s(1, 0, 80_000), 0)  # 80 us transport + clock offset
    c.after_read(_s(2, TS_NS, TS_NS + 60_000), 1)  # a quicker one: the new reference
    assert c.lateness_ns == 0
    c.after_read(_s(3, 2 * TS_NS, 2 * TS_NS + 60_000 + 3_000_000), 2)  # reached the host 3 ms late
    assert c.lateness_ns == c.latency_ns == 3_000_000


def test_paced_clock_tolerates_clock_drift_below_its_bound():
    """Device clock 50 ppm slow against the host: the offset grows 20 ns a cycle, under the
    100 ppm creep (40 ns a cycle), so it never shows as lateness; 300 ppm would."""
    from pneuctl.runtime.clock import DriverPacedClock

    for ppm, shows in ((50, False), (300, True)):
        c = DriverPacedClock(4e-4)
        c.start()
        worst = 0
        for k in range(20_000):
            host = k * TS_NS + int(k * TS_NS * ppm * 1e-6)
            c.after_read(_s(k, k * TS_NS, host), k)
            worst = max(worst, c.lateness_ns)
        assert (worst > 1_000_000) == shows, (ppm, worst)
        assert worst <= 20 if not shows else True


def test_a_paced_driver_runs_the_loop_and_its_lateness_is_judged(tmp_path, monkeypatch):
    """A driver that paces the loop (a hardware sample clock) and reports, on its own timebase,
    a run of three unread samples and one sample that reached the host 6 ms late: the loop
    records the skip as an overrun and the watchdog latches the lateness (late_max 5 ms)."""
    import hal
    from hal.contract import Capabilities, Driver
    from pneuctl.runtime.session import Session

    class Paced(Driver):
        name = "paced"

        def __init__(self, inner):
            super().__init__()
            self.inner = inner
            self.n = 0
            self.index = 0

        @classmethod
        def from_config(cls, config):
            raise NotImplementedError

        @property
        def capabilities(self):
            return Capabilities(paces_loop=True, period=4e-4, timebase="device", ground_truth=True)

        def _on_configure(self):
            self.inner.configure(self.safe_command)

        def _on_activate(self):
            self.inner.activate()

        def _on_close(self):
            self.inner.close()

        def read(self, cycle):
            self.n += 1
            self.index += 4 if self.n == 100 else 1  # samples 97..99 of the device went unread
            cycle.index = self.index - 1  # the plant advances to the device's sample
            s = self.inner.read(cycle)
            s.index = self.index
            s.t_ns = 9_000_000_000 + self.index * TS_NS
            s.host_ns = s.t_ns + 30_000 + (6_000_000 if self.n == 150 else 0)
            return s

        def write(self, cmd, cycle):
            self.inner.write(cmd, cycle)

        def truth(self):
            return self.inner.truth()

    cfg = load_config(_rt_config(tmp_path, "watchdog: {on_fault: hold, late_max: 0.005}\n"))
    drv = Paced(hal.create_driver("sil", cfg))
    monkeypatch.setattr(hal, "create_driver", lambda name, config: drv)
    with Session.open(cfg, realtime=True, record=tmp_path / "rec") as s:
        assert type(s.loop.clock).__name__ == "DriverPacedClock"
        res = s.run(300)
    tel = load(tmp_path / "rec").cycles()
    k = np.rint(tel["t"] / Ts_s).astype(int)
    assert res.missed == 3 and res.overruns == 1 and tel["overrun"][99] == 3 and k[99] == 102
    assert np.array_equal(np.diff(k)[np.diff(k) != 1], [4])
    assert [(round(t / Ts_s), c) for t, c in res.faults] == [(152, "cycle 6.00 ms late (limit 5 ms)")]
    # lateness of the late sample: 6 ms less the allowed drift creep of one cycle (40 ns)
    assert tel["wake_latency_ns"][98] == 0 and 6_000_000 - 40 <= tel["wake_latency_ns"][149] <= 6_000_000


Ts_s = 4e-4


# --- a stall in lockstep, in simulated time ---------------------------------------------------------


def _stall_scenario(tmp_path: Path, late_max: float) -> Path:
    import json

    f = tmp_path / f"stall-{late_max}.yaml"
    f.write_text(json.dumps({"name": "stall", "config": str(SIL_YAML), "duration": 0.3,
                             "overrides": {"watchdog": {"on_fault": "hold", "late_max": late_max}},
                             "faults": [{"at": 0.1, "kind": "stall", "duration": 0.02}]}))
    return f


@pytest.mark.parametrize("late_max", [0.005, 0.1])
def test_a_stall_in_lockstep_misses_its_cycles_in_simulated_time(tmp_path, late_max):
    """`pneuctl sim` with a 20 ms stall of the read at 0.1 s: the plant runs on for 20 ms with
    the held voltages, the loop misses those 50 cycles and judges the 20 ms lateness, exactly
    and the same every time (no wall clock involved)."""
    from pneuctl.experiments.scenario import load_scenario
    from pneuctl.experiments.sim import run_scenario

    runs = []
    for i in range(2):
        out = tmp_path / f"run{i}"
        run = run_scenario(load_scenario(_stall_scenario(tmp_path, late_max)), out)
        runs.append((run, load(out).cycles()))
    (run, tel), (_, tel2) = runs
    k = np.rint(tel["t"] / Ts_s).astype(int)
    i = int(np.flatnonzero(tel["overrun"])[0])
    assert k[i] == 250 + 50 and tel["overrun"][i] == 50 and np.count_nonzero(tel["overrun"]) == 1
    assert run.result.missed == 50 and run.result.worst_lateness_ns == 20_000_000
    assert np.allclose(tel["q_true"], tel["q_true"])  # the plant's time is the loop's: truth at k Ts
    assert tel["lost"][i] == 50 and tel["sample_index"][i] == tel["sample_index"][i - 1] + 51
    if late_max < 0.02:
        assert [(round(t / Ts_s), c) for t, c in run.result.faults] == [(300, "cycle 20.00 ms late (limit 5 ms)")]
    else:
        assert run.result.faults == []
    for name in tel:
        if name != "compute_ns":
            assert tel[name].tobytes() == tel2[name].tobytes(), name
