"""`pneuctl run` failing to start, at each point where it can (pneuctl/runtime/run.py): the
device cannot be opened (no NI-DAQmx runtime; no CAN emulator), the recording directory
cannot be made, the operator socket cannot be bound, a required real-time setting is refused,
the operator server's process cannot start or dies before it serves; and a stop requested
during start-up. Each: exactly one error line on stderr, no traceback (the run's nor a child
process's), exit status 2, the valves at the safe state where a driver was opened, no process
left and no half recording directory. The processes are the real command line (the
subprocess tests) or the command line called in this process with one part of the machine
replaced (CliRunner), whose children still write to this process's file descriptors (capfd)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

import hal
from hal.contract import LifecycleState
from pneuctl.cli import main
from pneuctl.recording.events import read_events

REPO = Path(__file__).resolve().parent.parent
PNEUCTL = str(Path(sys.executable).with_name("pneuctl"))
TIMEOUT = 120  # s: an upper bound on a busy host, never a measurement
# in this process: no SCHED_FIFO, no locked memory, no wake-up latency request for the test runner
NOT_REALTIME = "{priority: 0, lock_memory: false, cpu_dma_latency: null}"


def config(tmp_path: Path, base: str, extra: str = "") -> Path:
    """`base` on an operator socket of this test's own (no other test's loop can hold it)."""
    f = tmp_path / "start.yaml"
    f.write_text(f"extends: {REPO / 'config' / base}\noperator: {{socket: {tmp_path / 'op.sock'}}}\n{extra}")
    return f


def pneuctl(*args: object) -> subprocess.CompletedProcess:
    # the output is read to its end, also what a child process of the run still writes to it
    return subprocess.run([PNEUCTL, *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=TIMEOUT)


def processes_naming(tmp_path: Path) -> list[str]:
    """Processes (other than this one) whose command line names this test's directory: a
    run's operator server is given the recording's path."""
    found = []
    me = os.getpid()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == me:
            continue
        try:
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        if str(tmp_path).encode() in cmd:
            found.append(f"{d.name}: {cmd[:200]!r}")
    return found


def no_process_left(tmp_path: Path) -> None:
    # a child that was stopped is reaped before the run returns; poll only for the kernel's bookkeeping
    end = time.monotonic() + 10
    while processes_naming(tmp_path) and time.monotonic() < end:
        time.sleep(0.05)
    assert processes_naming(tmp_path) == []


def one_line(err: str, *starts: str) -> str:
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(starts), lines[0]
    return lines[0]


# --- the command line as a process -------------------------------------------------------------


def test_no_ni_daqmx_runtime_with_a_recording(tmp_path):
    rec = tmp_path / "rec"
    p = pneuctl("run", "--config", config(tmp_path, "rig.yaml"), "--record", rec)
    assert p.returncode == 2, p.stdout + p.stderr
    one_line(p.stderr, "daqmx: no NI-DAQmx runtime")
    assert p.stdout == ""
    assert not rec.exists()
    no_process_left(tmp_path)


def test_can_without_an_emulator_with_a_recording(tmp_path):
    rec = tmp_path / "rec"
    cfg = config(tmp_path, "can-sil.yaml", f"can: {{channel: {tmp_path / 'can.sock'}}}\n")
    p = pneuctl("run", "--config", cfg, "--record", rec, "--duration", "1")
    assert p.returncode == 2, p.stdout + p.stderr
    line = one_line(p.stderr, "can: cannot open pneuctl-unix:")
    assert "nothing serves" in line and "pneuctl emulate-can" in line
    assert not rec.exists()
    no_process_left(tmp_path)


@pytest.mark.parametrize("where", ["proc", "under a file"])
def test_a_recording_directory_that_cannot_be_made(tmp_path, where):
    if where == "proc":
        rec = Path(f"/proc/{os.getpid()}/{tmp_path.name}/rec")
    else:
        (tmp_path / "file").write_text("x")
        rec = tmp_path / "file" / "rec"
    p = pneuctl("run", "--config", config(tmp_path, "sil.yaml"), "--record", rec, "--duration", "1")
    assert p.returncode == 2, p.stdout + p.stderr
    one_line(p.stderr, str(rec))
    no_process_left(tmp_path)


@pytest.mark.parametrize("socket", ["long", "in a file"])
def test_an_operator_socket_that_cannot_be_bound(tmp_path, socket):
    rec = tmp_path / "rec"
    if socket == "long":
        path = tmp_path / ("s" * 120)
    else:
        (tmp_path / "file").write_text("x")
        path = tmp_path / "file" / "op.sock"
    cfg = tmp_path / "sock.yaml"
    cfg.write_text(f"extends: {REPO / 'config' / 'sil.yaml'}\noperator: {{socket: {path}}}\n")
    p = pneuctl("run", "--config", cfg, "--record", rec, "--duration", "1")
    assert p.returncode == 2, p.stdout + p.stderr
    one_line(p.stderr, "operator.socket:", str(path.parent))
    assert not rec.exists()
    no_process_left(tmp_path)


# --- the command line in this process, one part of the machine replaced -------------------------


@pytest.fixture
def drivers(monkeypatch):
    """Every driver a run creates here, to look at after it returned."""
    made = []
    create = hal.create_driver

    def keep(name, cfg):
        d = create(name, cfg)
        made.append(d)
        return d

    monkeypatch.setattr(hal, "create_driver", keep)
    return made


def invoke(cfg: Path, rec: Path, *extra: str):
    return CliRunner().invoke(main, ["run", "--config", str(cfg), "--duration", "0.2", "--record", str(rec), *extra])


def valves_safe(drivers: list) -> None:
    """The one driver the run opened is closed, its device holding the safe voltages."""
    assert len(drivers) == 1
    d = drivers[0]
    assert d.lifecycle is LifecycleState.CLOSED
    assert d.device.outputs == (5.0, 5.0)  # the simulated DAQ device's analog outputs


def test_a_required_realtime_setting_refused_after_the_device_opened(tmp_path, drivers, monkeypatch, capfd):
    def deny(*a, **kw):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", deny)
    cfg = config(tmp_path, "rig-sim.yaml", "loop: {realtime: {require: [sched_fifo], lock_memory: false, "
                                           "cpu_dma_latency: null}}\n")
    rec = tmp_path / "rec"
    r = invoke(cfg, rec)
    assert r.exit_code == 2, r.output
    one_line(r.stderr, "loop.realtime: SCHED_FIFO priority 80 refused")
    assert r.stdout == ""
    valves_safe(drivers)
    assert not rec.exists()  # made after the device opened, removed again
    no_process_left(tmp_path)  # the operator server had started: it is gone
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err


def test_a_failed_start_with_overwrite_leaves_the_old_recording_as_it_was(tmp_path, drivers, monkeypatch):
    rec = tmp_path / "rec"
    old = CliRunner().invoke(main, ["sim", str(REPO / "config" / "scenarios" / "torque-step.yaml"), "--out", str(rec),
                                    "--duration", "0.05"])
    assert old.exit_code == 0, old.output
    before = {f.name: f.read_bytes() for f in rec.iterdir() if f.is_file() and f.name != ".pneuctl.lock"}
    assert {"telemetry", "events.jsonl", "config.json", "metrics.json"} <= set(before)

    def deny(*a, **kw):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", deny)
    cfg = config(tmp_path, "rig-sim.yaml", "loop: {realtime: {require: [sched_fifo], lock_memory: false, "
                                           "cpu_dma_latency: null}}\n")
    r = invoke(cfg, rec, "--overwrite")
    assert r.exit_code == 2, r.output
    after = {f.name: f.read_bytes() for f in rec.iterdir() if f.is_file() and f.name != ".pneuctl.lock"}
    assert after == before  # every file back, byte for byte; nothing of the refused run
    assert not (rec / ".pneuctl-replaced").exists()


@pytest.mark.parametrize("how", ["no interpreter", "exits at once", "says it cannot serve"])
def test_the_operator_server_fails_to_start(tmp_path, drivers, monkeypatch, capfd, how):
    if how == "no interpreter":
        exe = str(tmp_path / "no-such-python")
    elif how == "exits at once":
        exe = "/bin/false"
    else:  # a child that reports why it cannot serve on the pipe it was given, as main() does
        exe = str(tmp_path / "python")
        Path(exe).write_text(f"#!{sys.executable}\nimport json, os, sys\n"
                             "fd = json.loads(sys.argv[-1])['ready_w']\n"
                             "os.write(fd, b'cannot serve: OSError: no room for it\\n')\nsys.exit(1)\n")
        os.chmod(exe, 0o755)
    monkeypatch.setattr(sys, "executable", exe)
    cfg = config(tmp_path, "rig-sim.yaml", f"loop: {{realtime: {NOT_REALTIME}}}\n")
    rec = tmp_path / "rec"
    r = invoke(cfg, rec)
    assert r.exit_code == 2, r.output
    line = one_line(r.stderr, "operator server: ")
    assert {"no interpreter": "cannot start its process", "exits at once": "exited with status 1 before it served",
            "says it cannot serve": "cannot serve: OSError: no room for it"}[how] in line
    valves_safe(drivers)
    assert not rec.exists()
    assert not (tmp_path / "op.sock").exists()  # the claim was released
    no_process_left(tmp_path)
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err


def test_a_sigterm_during_start_up_ends_the_run_before_its_first_cycle(tmp_path, drivers, monkeypatch):
    import pneuctl.runtime.run as run_module

    apply = run_module.apply_realtime

    def term_then_apply(cfg):
        os.kill(os.getpid(), signal.SIGTERM)  # arrives while the run starts: its handler is in place
        return apply(cfg)

    monkeypatch.setattr(run_module, "apply_realtime", term_then_apply)
    cfg = config(tmp_path, "rig-sim.yaml", f"loop: {{realtime: {NOT_REALTIME}}}\n")
    rec = tmp_path / "rec"
    r = invoke(cfg, rec)
    assert r.exit_code == 0, r.output
    assert "stopped by  SIGTERM" in r.stdout and "cycles      0 run" in r.stdout, r.stdout
    assert "valves      the safe command 5.000/5.000 V was sent" in r.stdout, r.stdout
    ev = read_events(rec)
    assert ev[-1]["event"] == "stop" and ev[-1]["reason"] == "SIGTERM" and ev[-1]["cycles"] == 0
    valves_safe(drivers)
    no_process_left(tmp_path)
