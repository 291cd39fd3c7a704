"""The loop's exit paths and what a run leaves behind: on every way out (end, exception in a
control block, KeyboardInterrupt, request_stop) the last write to the driver is the safe
command, the telemetry file holds every row run so far and a last row (state STOPPED) that
records that safe command; the structlog event lines of a real-time run; export to CSV / MAT
from a recording."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

import hal
from hal.contract import CycleInfo, Driver, DriverError, SensorSample, ValveCommand
from pneuctl import commands
from pneuctl.config import load_config
from pneuctl.control import force_control as fc
from pneuctl.control.cycle import ControlCycle, safe_command_of
from pneuctl.control.supervisor import STATE_NAMES, State
from pneuctl.recording.direct import DirectRecorder
from pneuctl.recording.events import EventLog, read_events
from pneuctl.recording.export import to_csv, to_mat
from pneuctl.recording.telemetry import FILE_NAME, TelemetryWriter, load
from pneuctl.runtime.channels import channels
from pneuctl.runtime.loop import ControlLoop, LoopHooks
from pneuctl.runtime.run import run
from pneuctl.runtime.watchdog import Watchdog

REPO = Path(__file__).resolve().parent.parent
SIL_YAML = REPO / "config" / "sil.yaml"
SAFE = (4.9, 5.1)


class SpyDriver(Driver):
    """The SIL plant behind a driver that records every command written to it."""

    name = "spy"

    def __init__(self, cfg, fail_write_at: int | None = None):
        super().__init__()
        self.inner = hal.create_driver("sil", cfg)
        self.writes: list[tuple[float, float]] = []
        self.reads = 0
        self.fail_write_at = fail_write_at

    def _on_configure(self) -> None:
        self.inner.configure(self.safe_command)

    def _on_activate(self) -> None:
        self.inner.activate()

    def _on_close(self) -> None:
        self.inner.close()

    @classmethod
    def from_config(cls, config):
        return cls(config)

    @property
    def capabilities(self):
        return self.inner.capabilities

    def read(self, cycle: CycleInfo) -> SensorSample:
        self.reads += 1
        return self.inner.read(cycle)

    def write(self, cmd: ValveCommand, cycle: CycleInfo) -> None:
        self.writes.append((cmd.u1, cmd.u2))
        if self.fail_write_at is not None and len(self.writes) - 1 == self.fail_write_at:
            raise DriverError("write failed (injected)")
        self.inner.write(cmd, cycle)

    def truth(self):
        return self.inner.truth()


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    f = tmp_path_factory.mktemp("cfg") / "spy.yaml"
    f.write_text(f"extends: {SIL_YAML}\n"
                 f"plant: {{valve: {{safe_voltage: [{SAFE[0]}, {SAFE[1]}], safe_off_centre: true}}}}\n"
                 "watchdog: {on_fault: hold}\n")
    return load_config(f)


def make_loop(cfg, path: Path, batch: int = 16, **driver_kw):
    drv = SpyDriver(cfg, **driver_kw)
    drv.configure(safe_command_of(cfg.plant))
    drv.activate()
    cycle = ControlCycle.from_config(cfg)
    writer = TelemetryWriter(path, channels(True), {"kind": "test", "period": cfg.loop.period,
                                                    "state_names": STATE_NAMES}, batch=batch)
    wd = Watchdog(cfg.watchdog, cfg.controller_model)
    loop = ControlLoop(drv, cycle, wd, hooks=LoopHooks(recorder=DirectRecorder(writer, None), keep_events=True))
    return drv, cycle, writer, loop, loop.events


def check_exit(drv: SpyDriver, writer: TelemetryWriter, path: Path, cycles: int) -> None:
    assert drv.writes[0] == SAFE  # activate() writes the safe command before any read
    assert drv.writes[-1] == SAFE  # and the loop's exit path wrote it last
    assert drv.writes[-2] != SAFE  # the one before came from the controller
    assert len(drv.writes) == 1 + cycles + 1
    tel = load(path)  # readable while the writer is still open: every row run so far is in it
    assert len(tel["t"]) == cycles + 1 == writer.rows and writer.n == 0
    assert np.array_equal(np.rint(tel["t"] / 4e-4), np.arange(cycles + 1))
    # the recorded command is the written one, the exit path's safe command included
    assert list(zip(tel["u1"], tel["u2"])) == drv.writes[1:]
    assert tel["state"][-1] == State.STOPPED and np.all(tel["state"][:-1] != State.STOPPED)
    assert len(tel.cycles()["t"]) == cycles


def test_normal_end(cfg, tmp_path):
    p = tmp_path / FILE_NAME
    drv, cycle, writer, loop, events = make_loop(cfg, p)
    res = loop.run(101)  # not a multiple of the batch: the tail is flushed at the end
    assert res.stopped_by == "duration" and res.cycles == 101 and res.error is None
    check_exit(drv, writer, p, 101)
    assert events[-1]["event"] == "stop" and events[-1]["reason"] == "duration" and events[-1]["cycles"] == 101
    writer.close()
    drv.close()
    assert drv.writes[-1] == SAFE


def test_exception_inside_a_control_block(cfg, tmp_path, monkeypatch):
    p = tmp_path / FILE_NAME
    drv, cycle, writer, loop, events = make_loop(cfg, p)
    # the blocks run inside the loop's one compiled step, so the exception is injected around it
    orig = loop._step
    calls = [0]

    def step(*a):
        calls[0] += 1
        if calls[0] == 38:  # in cycle 37
            raise ZeroDivisionError("injected in the allocation")
        return orig(*a)

    monkeypatch.setattr(loop, "_step", step)
    with pytest.raises(ZeroDivisionError, match="injected"):
        loop.run(1000)
    res = loop.result
    assert res.cycles == 37 and isinstance(res.error, ZeroDivisionError)
    assert res.stopped_by == "error: ZeroDivisionError: injected in the allocation"
    check_exit(drv, writer, p, 37)
    assert events[-1]["event"] == "stop" and events[-1]["reason"].startswith("error: ZeroDivisionError")


def test_keyboard_interrupt(cfg, tmp_path, monkeypatch):
    p = tmp_path / FILE_NAME
    drv, cycle, writer, loop, events = make_loop(cfg, p)
    orig = loop._step
    calls = [0]

    def step(*a):
        calls[0] += 1
        if calls[0] == 21:
            raise KeyboardInterrupt
        return orig(*a)

    monkeypatch.setattr(loop, "_step", step)
    with pytest.raises(KeyboardInterrupt):
        loop.run(None)
    assert loop.result.cycles == 20 and isinstance(loop.result.error, KeyboardInterrupt)
    check_exit(drv, writer, p, 20)


def test_request_stop(cfg, tmp_path):
    p = tmp_path / FILE_NAME
    drv, cycle, writer, loop, events = make_loop(cfg, p)

    def hook(k, t):
        if k == 40:
            loop.request_stop("test stop")
            loop.request_stop("a second request does not replace the first")

    loop.before_cycle = hook
    res = loop.run(None)
    assert res.stopped_by == "test stop" and res.error is None
    assert res.cycles == 41  # cycle 40 completes; the stop lands at the next boundary
    check_exit(drv, writer, p, 41)


def test_a_nan_command_never_reaches_the_valves(cfg, tmp_path, monkeypatch):
    p = tmp_path / FILE_NAME
    drv, cycle, writer, loop, events = make_loop(cfg, p)
    # the force controller of cylinder 1 computes NaN in cycle 10 (a NaN surface gain): the
    # chain itself gives the non-finite command, inside the loop's one step
    orig = loop._step
    k1 = cycle.mem[0]["fc1_k"]
    lam = float(k1[fc.K.LAM])

    def step(*a):
        k1[fc.K.LAM] = math.nan if round(a[14] / 4e-4) == 10 else lam
        return orig(*a)

    monkeypatch.setattr(loop, "_step", step)
    res = loop.run(30)
    assert drv.writes[1 + 10] == SAFE
    assert all(math.isfinite(u) for w in drv.writes for u in w)
    assert drv.writes[-1] == SAFE
    assert len(res.faults) == 1 and res.faults[0][0] == pytest.approx(10 * 4e-4)
    assert res.faults[0][1].startswith("non-finite valve command u1=nan")


def test_write_error_is_a_fault(cfg, tmp_path):
    p = tmp_path / FILE_NAME
    drv, cycle, writer, loop, events = make_loop(cfg, p, fail_write_at=1 + 30)  # the write of cycle 30
    res = loop.run(60)
    assert res.faults and res.faults[0][0] == pytest.approx(30 * 4e-4)
    assert "write failed" in res.faults[0][1]
    tel = load(p).cycles()
    assert tel["fault"][30] == 1 and np.all(tel["fault"][30:] == 1) and not tel["fault"][:30].any()
    # the failed write is recorded as what was attempted; from the next cycle on the safe
    # command goes out (and is recorded)
    assert (tel["u1"][30], tel["u2"][30]) == drv.writes[1 + 30] != SAFE
    assert all(w == SAFE for w in drv.writes[1 + 31:])
    assert np.all(tel["state"][31:] == State.FAULT)
    assert drv.writes[-1] == SAFE


# --- events of a real-time run (structlog JSON lines) -----------------------------------------


@pytest.fixture(scope="session")
def rt_run(tmp_path_factory):
    """A short real-time SIL run with a fault, a refused and an accepted reset (in-process,
    lateness tolerant so only the injected fault latches; SCHED_FIFO as `pneuctl run` has it,
    without mlockall and spin: at normal scheduling, beside another test run's SCHED_FIFO
    loops, the loop ran a tenth of its cycles and the plant, open-loop through the skips, left
    its soft limits)."""
    d = tmp_path_factory.mktemp("rt")
    f = d / "rt.yaml"
    f.write_text(f"extends: {SIL_YAML}\n"
                 "name: events-test\n"
                 "loop: {realtime: {lock_memory: false, cpu_dma_latency: null, spin_time: 0}}\n"
                 "supervisor: {realign_time: 0.05}\n"
                 "watchdog: {on_fault: hold, late_max: 10.0, late_cycles: 25000}\n"
                 "sil: {faults: [{at: 0.1, kind: timeout, duration: 0.1}]}\n")
    cfg = load_config(f)
    Ts = cfg.loop.period
    class Resets:
        """Two resets: one while the cause is present, one once it is gone. Asked by what the
        watchdog judged the cycle before, not at fixed times: k Ts follows the wall clock here,
        and a host stall skips cycles (by 100 ms and more on these VMs)."""

        def __init__(self):
            self.asked: list[int] = []

        def attach(self, session):
            self.wd = session.loop.watchdog
            self.loop = session.loop

        def __call__(self, k, t):
            wd = self.wd
            if wd.fault is not None and (wd.current is not None) == (len(self.asked) == 0) and len(self.asked) < 2:
                self.asked.append(k)
                self.loop.submit(commands.Reset(), "reset", source="test")

    hook = Resets()
    rec = d / "rec"
    s = run(cfg, 0.6, rec, before_cycle=hook, config_file=str(f))
    return s, rec, hook.asked, Ts


def test_event_lines_parse_and_cover_the_run(rt_run):
    s, rec, asked, Ts = rt_run
    lines = (rec / "events.jsonl").read_text().splitlines()
    events = [json.loads(line) for line in lines]  # every line is one JSON object
    assert events == read_events(rec)
    for e in events:
        assert {"event", "level", "wall_time"} <= set(e)
        assert e["wall_time"].endswith("Z")
    names = [e["event"] for e in events]
    assert names[0] == "start" and names[-1] == "stop"
    for n in ("transition", "fault", "command", "fault cleared"):
        assert n in names, n
    start = events[0]
    assert start["driver"] == "sil" and start["period_ms"] == pytest.approx(0.4) and start["duration_s"] == 0.6
    assert start["record"] == str(rec) and start["level"] == "info"
    fault = next(e for e in events if e["event"] == "fault")
    assert fault["cause"] == "sensor timeout" and fault["level"] == "warning"
    assert 0.09 <= fault["t"] <= 0.2
    resets = [e for e in events if e["event"] == "command"]
    assert [(r["command"], r["source"], r["accepted"]) for r in resets] == [("reset", "test", False),
                                                                          ("reset", "test", True)]
    assert "cause is still present (sensor timeout)" in resets[0]["message"]
    tr = [(e["from"], e["to"]) for e in events if e["event"] == "transition"]
    assert tr[:3] == [("TRACKING", "FAULT"), ("FAULT", "REALIGN"), ("REALIGN", "TRACKING")]
    stop = events[-1]
    assert stop["reason"] == "duration" and stop["cycles"] == s.result.cycles and stop["missed"] == s.result.missed
    # loop times are increasing along the file (start has none)
    ts = [e["t"] for e in events if "t" in e]
    assert ts == sorted(ts)


def test_rt_run_recording_matches_the_events(rt_run):
    s, rec, asked, Ts = rt_run
    tel = load(rec).cycles()
    k = np.rint(tel["t"] / Ts).astype(int)
    fault = tel["fault"] == 1
    assert fault.any()
    i0 = int(np.flatnonzero(fault)[0])
    i1 = int(np.flatnonzero(fault)[-1])
    assert np.all(fault[i0:i1 + 1])
    assert np.all(tel["u1"][i0:i1 + 1] == 5.0) and np.all(tel["u2"][i0:i1 + 1] == 5.0)
    assert np.all(tel["state"][i0:i1 + 1] == State.FAULT)
    assert k[i1 + 1] >= asked[1] and tel["state"][i1 + 1] == State.REALIGN
    assert tel["state"][-1] == State.TRACKING
    summary = json.loads((rec / "summary.json").read_text())
    assert summary["faults"] == [[pytest.approx(tel["t"][i0]), "sensor timeout"]]
    # SCHED_FIFO where this user may have it; neither mlockall nor the wake-up latency request
    assert [a for a in summary["realtime_applied"] if not a.startswith("SCHED_FIFO")] == ["timer slack 1 ns"]
    assert tel.meta["kind"] == "run" and tel.meta["config"]["name"] == "events-test"


def test_event_log_levels_and_partial_last_line(tmp_path):
    p = tmp_path / "events.jsonl"
    log = EventLog(p, console=None)
    log.log("start", driver="sil")
    log.batch([{"t": 0.1, "event": "fault", "cause": "x"}, {"t": 0.2, "event": "overruns", "missed_cycles": 3},
               {"t": 0.3, "event": "reset", "accepted": False}])
    log.close()
    with open(p, "a") as f:
        f.write('{"t": 0.4, "event": "sto')  # a crash in the middle of a line
    ev = read_events(tmp_path)
    assert [(e["event"], e["level"]) for e in ev] == [("start", "info"), ("fault", "warning"),
                                                      ("overruns", "warning"), ("reset", "info")]
    assert ev[3]["accepted"] is False


# --- export ------------------------------------------------------------------------------------


def test_csv_and_mat_hold_the_telemetry(rt_run, tmp_path):
    from scipy.io import loadmat

    s, rec, asked, Ts = rt_run
    tel = load(rec)
    n = len(tel["t"])
    assert to_csv(rec, tmp_path / "r.csv") == n
    with open(tmp_path / "r.csv") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    assert [h.split(" [")[0] for h in header] == list(tel) + ["state_name"]  # the state by name, last
    assert "u1 [V]" in header and "state" in header and "p11 [Pa]" in header
    assert len(rows) == n + 1
    names = tel.state_names
    assert [r[-1] for r in rows[1:]] == [names[int(v)] for v in tel["state"]]
    data = np.array([r[:-1] for r in rows[1:]], dtype=float)
    for j, name in enumerate(tel):
        np.testing.assert_allclose(data[:, j], tel[name].astype(float), rtol=1e-8, atol=0, err_msg=name)
    assert to_mat(rec, tmp_path / "r.mat") == n
    m = loadmat(tmp_path / "r.mat")
    for name in tel:
        assert m[name].shape == (n, 1), name
        assert np.array_equal(m[name][:, 0], tel[name]), name
    assert json.loads(str(m["config_json"][0]))["name"] == "events-test"
