"""The CAN driver and the device emulator as two processes, in real time: `pneuctl emulate-can`
and `pneuctl run` over the pneuctl-unix bridge (a Unix socket: no network), as on the bench.

No wall-clock asserts: a run must end without a fault, and a loop killed with kill -9 must
leave the valve node to time out into the safe state by itself (its command timeout, the
hardware safe state: nothing tells the node that the loop died). SocketCAN (vcan0) runs the
same two commands where a vcan interface exists; elsewhere that test is skipped with the reason.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pneuctl.config import load_config
from pneuctl.operator.endpoint import socket_path

REPO = Path(__file__).resolve().parent.parent
PNEUCTL = [sys.executable, "-m", "pneuctl.cli"]
WAIT = 120.0  # s: an upper bound for a step on a busy machine (beside other test runs), never a measurement


class Proc:
    """A subprocess whose output lines are collected as they come."""

    def __init__(self, args: list[str]):
        self.p = subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  bufsize=1)
        self.lines: list[str] = []
        self.q: queue.Queue[str] = queue.Queue()
        self.t = threading.Thread(target=self._pump, daemon=True)
        self.t.start()

    def _pump(self):
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))
            self.q.put(line)

    def wait_for(self, text: str, timeout: float = WAIT) -> str:
        end = time.monotonic() + timeout
        for line in list(self.lines):
            if text in line:
                return line
        while time.monotonic() < end:
            try:
                line = self.q.get(timeout=0.1)
            except queue.Empty:
                if self.p.poll() is not None and self.q.empty():
                    break
                continue
            if text in line:
                return line
        raise AssertionError(f"no line with {text!r} in:\n" + "\n".join(self.lines))

    def stop(self) -> int:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout=WAIT)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self.t.join(timeout=5)
        return self.p.returncode


def rehearsal_config(tmp_path: Path, interface: str = "pneuctl-unix", channel: str | None = None,
                     can: str = "", extra: str = "") -> Path:
    """can-sil.yaml on this test's socket; `can`: more lines of the can section, `extra`: more sections."""
    sock = channel or str(tmp_path / "can.sock")
    p = tmp_path / "rehearsal.yaml"
    p.write_text(f"extends: {REPO / 'config' / 'can-sil.yaml'}\ncan:\n  interface: {interface}\n"
                 f"  channel: {sock}\n" + can + extra)
    return p


# A host stall of either process (these VMs stall for 100 ms and more) is no fault in these
# tests: lateness never is one, and frames may stay away for 1 s in a row (can-sil.yaml: 100 ms)
# before the missing sensor frames are; a sensor path that stops for good still is one.
STALLS_NO_FAULT = ("watchdog: {late_max: 5.0, late_cycles: 25000, transient_cycles: 2500, transient_max: 10000,\n"
                   "           transient_window: 10.0}\n")


@pytest.fixture
def emulator(tmp_path):
    procs: list[Proc] = []

    def start(cfg: Path, *extra: str) -> Proc:
        e = Proc(PNEUCTL + ["emulate-can", "--config", str(cfg), *extra])
        procs.append(e)
        e.wait_for("waiting for the loop")
        return e

    yield start
    for e in procs:
        e.stop()


def test_two_processes_run_in_real_time_without_a_fault(tmp_path, emulator):
    # the node's timeouts at their longest too, so that a stall does not send the valve node to
    # its safe state (rightly, and a fault of the loop then)
    cfg = rehearsal_config(tmp_path, can="  heartbeat_timeout: 5.0\n  valve_node: {command_timeout: 1.0}\n",
                           extra=STALLS_NO_FAULT)
    emu = emulator(cfg)
    run = subprocess.run(PNEUCTL + ["run", "--config", str(cfg), "--duration", "3", "--record",
                                    str(tmp_path / "rec")], cwd=REPO, capture_output=True, text=True, timeout=120)
    summary = json.loads((tmp_path / "rec" / "summary.json").read_text())
    assert run.returncode == 0 and summary["faults"] == [], run.stdout + run.stderr
    emu.wait_for("OPERATIONAL (reset by the host)")
    emu.wait_for("host disconnected")
    assert emu.stop() == 0
    line = emu.wait_for("emulate-can: stopped")
    n = int(line.split(": ", 2)[2].split(" commands")[0])
    cycles = int(run.stdout.split("cycles      ")[1].split(" run")[0])
    events = [json.loads(x) for x in (tmp_path / "rec" / "events.jsonl").read_text().splitlines()]
    diag = [e for e in events if e["event"] == "diagnostics"][-1]
    # one command per cycle, and four safe ones: the reset at activation, activate's first write,
    # the loop's exit path and the driver's close: every command the loop sent reached the node
    # (a send refused by a full socket buffer is a counted transient error, not a command).
    # Also after a host stall: a node that lagged used to answer the host's last-but-one
    # command, find the host gone and drop the last (tests/test_can_bridge.py)
    tx = diag.get("tx_errors", 0)
    assert n == cycles + 4 - tx, (n, cycles, diag)
    assert diag["node_state"] == "OPERATIONAL" and diag["bus_state"] == "error-active"


def test_the_valve_node_goes_safe_when_the_loop_is_killed(tmp_path, emulator):
    # hold: the loop runs until it is killed, whatever a stall made of it before
    cfg = rehearsal_config(tmp_path, extra=STALLS_NO_FAULT.replace("{", "{on_fault: hold, ", 1))
    emu = emulator(cfg)
    loop = Proc(PNEUCTL + ["run", "--config", str(cfg), "--duration", "60"])
    try:
        emu.wait_for("WAITING -> OPERATIONAL (reset by the host)")
        time.sleep(0.5)  # running: commands flow
        os.kill(loop.p.pid, signal.SIGKILL)  # no exit path runs: no safe command is sent
        loop.p.wait(timeout=WAIT)
        assert loop.p.returncode == -signal.SIGKILL
        line = emu.wait_for("-> TIMEOUT")
        assert "OPERATIONAL -> TIMEOUT: command timeout: no command for 150 ms" in line
        assert "valves to the safe state 5.000/5.000 V" in line
    finally:
        if loop.p.poll() is None:
            loop.p.kill()
        loop.stop()
        # its operator server sees the link close and exits; until then it still listens, and
        # the next loop of this config would refuse to start (a listener that holds no lock)
        path, end = str(socket_path(load_config(cfg))), time.monotonic() + WAIT
        while _answers(path):
            assert time.monotonic() < end, "the killed loop's server process outlived it"
            time.sleep(0.05)
    # the node holds it: a new loop must reset it (and does, at its activation)
    emu.stop()
    assert "valve node TIMEOUT, valves 5.000/5.000 V" in emu.wait_for("emulate-can: stopped")


def _answers(path: str) -> bool:
    s = socket.socket(socket.AF_UNIX)
    try:
        s.connect(path)
        return True
    except OSError:
        return False
    finally:
        s.close()


def _has_vcan() -> str | None:
    if not Path("/sys/class/net/vcan0").exists():
        return ("no vcan0 interface on this machine (Linux: ip link add dev vcan0 type vcan && ip link set vcan0 "
                "mtu 72 up); the pneuctl-unix bridge above runs the same two commands")
    return None


@pytest.mark.skipif(_has_vcan() is not None, reason=_has_vcan() or "")
def test_two_processes_over_socketcan_vcan0(tmp_path, emulator):
    cfg = rehearsal_config(tmp_path, interface="socketcan", channel="vcan0")
    emu = emulator(cfg)
    run = subprocess.run(PNEUCTL + ["run", "--config", str(cfg), "--duration", "2"], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "faults      0" in run.stdout
    emu.wait_for("OPERATIONAL (reset by the host)")


def test_the_loop_refuses_to_start_without_the_node(tmp_path):
    cfg = rehearsal_config(tmp_path)
    run = subprocess.run(PNEUCTL + ["run", "--config", str(cfg), "--duration", "1"], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stdout + run.stderr  # a run that cannot start
    err = run.stderr.strip().splitlines()
    assert len(err) == 1 and "nothing serves" in err[0] and "pneuctl emulate-can" in err[0], run.stderr


# --- the bus lost or stalled mid-run, a second host ---------------------------------------------


def _started(loop: Proc) -> None:
    """The loop runs: its start event is on its console, and commands flow."""
    loop.wait_for("] start ")


def _summary(rec: Path) -> dict:
    return json.loads((rec / "summary.json").read_text())


def test_the_emulator_killed_mid_run_is_a_fault_and_the_safe_command_not_sent(tmp_path, emulator):
    cfg = rehearsal_config(tmp_path, extra=STALLS_NO_FAULT)
    emu = emulator(cfg)
    rec = tmp_path / "rec"
    loop = Proc(PNEUCTL + ["run", "--config", str(cfg), "--duration", "60", "--record", str(rec)])
    try:
        _started(loop)
        emu.wait_for("OPERATIONAL (reset by the host)")
        os.kill(emu.p.pid, signal.SIGKILL)
        rc = loop.p.wait(timeout=WAIT)
    finally:
        loop.stop()
    out = "\n".join(loop.lines)
    assert rc == 3, out  # a fault (the bus gone), not an error
    assert "Traceback" not in out
    s = _summary(rec)
    assert s["error"] is None and s["faults"], s
    assert "can: the bus is gone" in s["faults"][0][1], s["faults"]
    safe = s["safe_state"]
    assert safe["outcome"] == "not sent", safe
    assert "the bus is gone" in safe["error"]
    # what that means, as the driver declares its hardware: the node's command timeout
    line = next(ln for ln in loop.lines if ln.startswith("valves      "))
    assert line == f"valves      {safe['text']}"
    assert "could not be sent" in line and "by itself 150 ms after the last command it received" in line, line
    assert "was sent" not in line


def test_a_stopped_emulator_is_a_fault_with_its_cause_not_an_exception(tmp_path, emulator):
    # can-sil.yaml's watchdog: 250 missing sensor frames in a row (100 ms) are a fault; the loop
    # stops stop_delay later, while the emulator is still stopped and its socket full
    cfg = rehearsal_config(tmp_path)
    emu = emulator(cfg)
    rec = tmp_path / "rec"
    loop = Proc(PNEUCTL + ["run", "--config", str(cfg), "--duration", "60", "--record", str(rec)])
    try:
        _started(loop)
        emu.wait_for("OPERATIONAL (reset by the host)")
        os.kill(emu.p.pid, signal.SIGSTOP)
        try:
            rc = loop.p.wait(timeout=WAIT)
        finally:
            os.kill(emu.p.pid, signal.SIGCONT)
    finally:
        loop.stop()
    out = "\n".join(loop.lines)
    assert rc == 3, out
    assert "Traceback" not in out and "TransientDriverError" not in out, out
    s = _summary(rec)
    assert s["error"] is None and s["faults"], s
    assert s["stopped_by"].startswith("fault: ") and "can: " in s["faults"][0][1], s  # the cause, from the bus
    safe = s["safe_state"]
    assert safe["outcome"] in ("not sent", "unacknowledged"), safe  # the node took nothing while stopped
    assert "by itself 150 ms after the last command it received" in safe["text"]
    if safe["outcome"] == "not sent":
        assert "transmit buffer full" in safe["error"], safe


def test_a_second_host_is_told_the_emulator_is_busy(tmp_path, emulator):
    cfg = rehearsal_config(tmp_path, can="  heartbeat_timeout: 5.0\n  valve_node: {command_timeout: 1.0}\n",
                           extra=STALLS_NO_FAULT)
    second = tmp_path / "second.yaml"  # the same bus, an operator socket of its own
    second.write_text(f"extends: {cfg}\noperator: {{socket: {tmp_path / 'second.sock'}}}\n")
    emu = emulator(cfg)
    first = Proc(PNEUCTL + ["run", "--config", str(cfg), "--duration", "60"])
    try:
        _started(first)
        emu.wait_for("OPERATIONAL (reset by the host)")
        run = subprocess.run(PNEUCTL + ["run", "--config", str(second), "--duration", "1"], cwd=REPO,
                             capture_output=True, text=True, timeout=WAIT)
        assert run.returncode == 2, run.stdout + run.stderr
        err = run.stderr.strip().splitlines()
        assert len(err) == 1 and "busy serving another host" in err[0], run.stderr
        assert "emulate-can running" not in err[0]
        emu.wait_for("another host was turned away")
        assert first.p.poll() is None  # the first host is served on
    finally:
        rc = first.stop()
    assert rc == 0, "\n".join(first.lines)
    assert "faults      0" in "\n".join(first.lines)


def test_emulate_can_refuses_the_virtual_interface(tmp_path):
    cfg = rehearsal_config(tmp_path, interface="virtual", channel="x")
    r = subprocess.run(PNEUCTL + ["emulate-can", "--config", str(cfg), "--duration", "1"], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "virtual lives inside one process" in r.stderr
