"""`pneuctl run` from the command line, in real time against the SIL driver: a recorded run
and what it leaves (telemetry, events, config, summary) with export and plot; SIGTERM and
kill -9 in the middle of a run; a fault that stops the run; refusing to start when a
required real-time setting is unavailable. Counts, states and file contents only: these
VMs stall at random, so no wall-clock bound is asserted, and lateness faults made by the
host (not by the test) are tolerated where they can happen."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pneuctl.cli import main
from pneuctl.config import load_config
from pneuctl.control.supervisor import STATE_NAMES, State
from pneuctl.operator.endpoint import socket_path
from pneuctl.recording.events import read_events
from pneuctl.recording.telemetry import FILE_NAME, load, read_header

REPO = Path(__file__).resolve().parent.parent
PNEUCTL = str(Path(sys.executable).with_name("pneuctl"))
SIL_YAML = REPO / "config" / "sil.yaml"
Ts = 4.0e-4
TIMEOUT = 120  # s: an upper bound on a busy host (a 2 s run took 12 beside other test runs), never a measurement


def pneuctl(*args: str, timeout: float = TIMEOUT) -> subprocess.CompletedProcess:
    return subprocess.run([PNEUCTL, *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def host_lateness_only(summary: dict) -> bool:
    """Faults that only a host stall can cause (the test injected none)."""
    return all("late" in cause for _, cause in summary["faults"])


def check_exit(rc: int, summary: dict, out: str = "") -> None:
    """0; or 3 when the host stalled the loop long enough for a lateness fault (documented: exit 3
    after a fault)."""
    assert rc == 0 or (rc == 3 and summary["faults"] and host_lateness_only(summary)), (rc, summary, out)


def check_rows(tel, summary: dict, final: bool = True) -> np.ndarray:
    """Whole rows, one per cycle run, at k Ts; the gaps are exactly the skipped cycles. After an
    orderly end (`final`) the last row records what the exit path wrote: the safe command,
    state STOPPED, at the first cycle slot not run."""
    if final:
        assert tel["state"][-1] == State.STOPPED, tel["state"][-3:]
        assert (tel["u1"][-1], tel["u2"][-1]) == (5.0, 5.0)
        if summary:
            assert round(tel["t"][-1] / Ts) >= summary["cycles"] + summary["missed"]
    else:
        assert not np.any(tel["state"] == State.STOPPED)
    tel = tel.cycles()
    k = np.rint(tel["t"] / Ts).astype(np.int64)
    ov = tel["overrun"].astype(np.int64)
    assert len(k) > 0
    np.testing.assert_allclose(tel["t"], k * Ts, rtol=0, atol=1e-9)
    assert k[0] == ov[0]
    assert np.all(np.diff(k) == 1 + ov[1:])  # no repeated cycle, no burst: each gap is the recorded skip
    # the sample index follows the cycle index, like a sample clock; the missed ones are lost
    assert np.array_equal(tel["sample_index"], k + 1)
    assert np.array_equal(tel["lost"], np.cumsum(ov))
    assert set(np.unique(tel["state"])) <= set(STATE_NAMES)
    assert set(np.unique(tel["fault"])) <= {0, 1}
    assert np.all(np.isfinite(tel["u1"])) and np.all(np.isfinite(tel["u2"]))
    if summary:
        assert len(k) == summary["cycles"]
        assert int(ov.sum()) == summary["missed"] and np.count_nonzero(ov) == summary["overruns"]
        assert summary["cycles"] + summary["missed"] == k[-1] + 1  # rows + missed = slots
    return k


# --- a recorded 2 s run ----------------------------------------------------------------------


@pytest.fixture(scope="session")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("run") / "rec"
    p = pneuctl("run", "--config", "config/sil.yaml", "--duration", "2", "--record", d)
    return p, d


def test_run_exits_and_prints_a_summary(recorded):
    p, d = recorded
    summary = json.loads((d / "summary.json").read_text())
    check_exit(p.returncode, summary, p.stdout + p.stderr)
    out = p.stdout
    m = re.search(r"^cycles +(\d+) run, (\d+) missed in (\d+) overruns, [\d.]+ s$", out, re.M)
    assert m, out
    assert [int(x) for x in m.groups()] == [summary["cycles"], summary["missed"], summary["overruns"]]
    assert re.search(r"^latency +p50 [\d.]+ us, p99 [\d.]+ us, max [\d.]+ us", out, re.M), out
    assert re.search(r"^compute +p50 [\d.]+ us, p99 [\d.]+ us, max [\d.]+ us", out, re.M), out
    assert re.search(rf"^faults +{len(summary['faults'])}$", out, re.M), out
    assert re.search(rf"^recording +{re.escape(str(d))} ", out, re.M), out
    assert re.search(r"^stopped by +(duration|fault: .*)$", out, re.M), out


def test_run_recording_files(recorded):
    p, d = recorded
    summary = json.loads((d / "summary.json").read_text())
    assert {"telemetry", "events.jsonl", "config.json", "summary.json"} <= {f.name for f in d.iterdir()}
    tel = load(d)
    k = check_rows(tel, summary)
    n = int(round(2 / Ts))
    if summary["stopped_by"] == "duration":
        assert k[-1] + 1 <= n
        # the exit path's row is at the first slot the clock reached at or past the duration,
        # however long a stall before it lasted (a final skip is not counted as missed)
        assert round(tel["t"][-1] / Ts) >= n
        assert summary["cycles"] > n // 2
    assert tel.meta["kind"] == "run" and tel.meta["driver"] == "sil" and tel.meta["period"] == Ts
    assert tel.meta["config_file"] == "config/sil.yaml"
    assert tel.state_names[int(State.FAULT)] == "FAULT"
    assert {"wake_latency_ns", "overrun", "fault", "q_true", "u1", "u2", "state"} <= set(tel)
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["driver"] == "sil" and cfg["loop"]["period"] == Ts and cfg == tel.meta["config"]
    for name in ("latency", "compute"):
        st = summary["stats"][name]
        assert st["n"] == summary["cycles"] and 0 <= st["p50_us"] <= st["p99_us"] <= st["p999_us"] <= st["max_us"]
    assert summary["wall_s"] > 0
    ev = read_events(d)
    names = [e["event"] for e in ev]
    assert names[0] == "start" and names[-1] == "stop"
    assert ev[0]["duration_s"] == 2.0 and ev[0]["record"] == str(d)
    assert ev[-1]["cycles"] == summary["cycles"] and ev[-1]["missed"] == summary["missed"]
    assert ev[-1]["reason"] == summary["stopped_by"]
    if summary["missed"]:
        assert sum(e["missed_cycles"] for e in ev if e["event"] == "overruns") == summary["missed"]


def test_export_and_plot(recorded, tmp_path):
    from scipy.io import loadmat

    p, d = recorded
    tel = load(d)
    n = len(tel["t"])
    csv, mat = tmp_path / "run.csv", tmp_path / "run.mat"
    e = pneuctl("export", d, "--csv", csv, "--mat", mat)
    assert e.returncode == 0, e.stderr
    assert f"{csv}: {n} rows" in e.stdout and f"{mat}: {n} rows" in e.stdout
    lines = csv.read_text().splitlines()
    header = lines[0].split(",")
    assert [h.split(" [")[0] for h in header] == list(tel) + ["state_name"]
    assert "t [s]" in header and "u1 [V]" in header and "overrun" in header
    assert len(lines) == n + 1
    assert float(lines[-1].split(",")[0]) == pytest.approx(tel["t"][-1])
    m = loadmat(mat)
    assert m["t"].shape == (n, 1) and m["u1"].shape == (n, 1)
    assert np.array_equal(m["overrun"][:, 0], tel["overrun"])
    pl = pneuctl("plot", d)
    assert pl.returncode == 0, pl.stderr
    figs = [Path(line.split("figure: ", 1)[1]) for line in pl.stdout.splitlines() if line.startswith("figure: ")]
    assert figs and all(f.parent == d for f in figs)
    for f in figs:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_export_usage_errors(recorded, tmp_path):
    p, d = recorded
    r = CliRunner().invoke(main, ["export", str(d)])
    assert r.exit_code == 2 and "give one or more of --csv FILE, --mat FILE" in r.stderr
    bad = tmp_path / "notes.txt"
    bad.write_text("not telemetry")
    r = CliRunner().invoke(main, ["export", str(bad), "--csv", str(tmp_path / "x.csv")])
    assert r.exit_code == 2 and "not a pneuctl telemetry file" in r.stderr


# --- signals -----------------------------------------------------------------------------------


def _start(tmp_path: Path, config: str, rec: Path) -> tuple[subprocess.Popen, Path]:
    log = tmp_path / "out.txt"
    with open(log, "w") as out:
        proc = subprocess.Popen([PNEUCTL, "run", "--config", config, "--record", str(rec)], cwd=REPO,
                                stdout=out, stderr=subprocess.STDOUT, text=True)
    return proc, log


def _wait_for_rows(proc: subprocess.Popen, rec: Path, rows: int, timeout: float = TIMEOUT) -> None:
    """Until the telemetry file holds `rows` rows past its header (the loop is running)."""
    f = rec / FILE_NAME
    end = time.monotonic() + timeout
    need = None
    while time.monotonic() < end:
        if proc.poll() is not None:
            return  # ended by itself (a fault): the caller checks what it left
        if need is None and f.exists() and f.stat().st_size >= 16:
            try:
                meta, offset = read_header(f)
                itemsize = sum(np.dtype(c["dtype"]).itemsize for c in meta["channels"])
                need = offset + rows * itemsize
            except ValueError:
                pass  # header still being written
        if need is not None and f.stat().st_size >= need:
            return
        time.sleep(0.02)
    proc.kill()
    proc.wait()
    pytest.fail(f"no {rows} telemetry rows after {timeout} s")


def test_sigterm_stops_cleanly(tmp_path):
    cfg = tmp_path / "hold.yaml"  # hold: a host-made lateness fault does not end the run before SIGTERM
    cfg.write_text(f"extends: {SIL_YAML}\nwatchdog: {{on_fault: hold}}\n")
    rec = tmp_path / "rec"
    proc, log = _start(tmp_path, str(cfg), rec)
    try:
        _wait_for_rows(proc, rec, 500)
        assert proc.poll() is None, log.read_text()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out = log.read_text()
    summary = json.loads((rec / "summary.json").read_text())
    assert summary["stopped_by"] == "SIGTERM"
    check_exit(rc, summary, out)
    assert re.search(r"^stopped by +SIGTERM$", out, re.M), out
    tel = load(rec)
    check_rows(tel, summary)  # the last row: the safe voltages the exit path wrote after SIGTERM
    assert summary["cycles"] >= 500
    ev = read_events(rec)
    assert ev[0]["event"] == "start" and ev[-1]["event"] == "stop" and ev[-1]["reason"] == "SIGTERM"


def _wait_for_its_server_to_go(cfg: Path) -> None:
    """The operator server process of a loop killed with kill -9 sees its link close and exits;
    until then it still listens, and the next loop on that socket would refuse to start (a
    listener that holds no lock), so a test that kills a loop waits for it."""
    path = str(socket_path(load_config(cfg)))
    end = time.monotonic() + TIMEOUT
    while True:
        s = socket.socket(socket.AF_UNIX)
        try:
            s.connect(path)
        except OSError:
            return
        finally:
            s.close()
        assert time.monotonic() < end, "the killed loop's server process outlived it"
        time.sleep(0.05)


def test_kill_9_leaves_a_loadable_recording(tmp_path):
    rec = tmp_path / "rec"
    proc, log = _start(tmp_path, "config/sil.yaml", rec)
    try:
        _wait_for_rows(proc, rec, 3 * 250)  # three batches on disk
        proc.send_signal(signal.SIGKILL)
        rc = proc.wait(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        _wait_for_its_server_to_go(SIL_YAML)
    summary = {}
    if rc == -signal.SIGKILL:
        assert not (rec / "summary.json").exists()
    else:  # it had already stopped on a host-made lateness fault: an ordinary end
        summary = json.loads((rec / "summary.json").read_text())
        assert rc == 3 and host_lateness_only(summary), log.read_text()
    tel = load(rec)
    k = check_rows(tel, summary, final=rc != -signal.SIGKILL)
    assert len(k) >= 750
    meta, offset = read_header(rec / FILE_NAME)
    itemsize = sum(np.dtype(c["dtype"]).itemsize for c in meta["channels"])
    assert len(tel["t"]) == ((rec / FILE_NAME).stat().st_size - offset) // itemsize  # at most a partial row dropped
    ev = read_events(rec)
    assert ev and ev[0]["event"] == "start"
    assert (rec / "config.json").exists()


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append(int(d.name))
    return out


def _wait_for_event(proc: subprocess.Popen, rec: Path, name: str, timeout: float = TIMEOUT) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        hit = [e for e in read_events(rec) if e["event"] == name]
        if hit:
            return hit[0]
        assert proc.poll() is None, f"the run ended before its {name!r} event"
        time.sleep(0.05)
    pytest.fail(f"no {name!r} event after {timeout} s")


def _rows(rec: Path) -> int:
    return len(load(rec)["t"])


def test_kill_9_of_the_operator_server_is_said_once_and_the_loop_goes_on(tmp_path):
    cfg = tmp_path / "hold.yaml"
    cfg.write_text(f"extends: {SIL_YAML}\nwatchdog: {{on_fault: hold}}\noperator: {{socket: {tmp_path / 'op.sock'}}}\n")
    rec = tmp_path / "rec"
    proc, log = _start(tmp_path, str(cfg), rec)
    try:
        _wait_for_rows(proc, rec, 500)
        kids = _children(proc.pid)
        assert len(kids) == 1, kids  # the operator server's process
        os.kill(kids[0], signal.SIGKILL)
        e = _wait_for_event(proc, rec, "operator server gone")
        assert e["level"] == "warning"
        assert "killed by signal 9" in e["detail"] and "the loop goes on" in e["detail"], e
        _wait_for_rows(proc, rec, _rows(rec) + 500)  # it did
        assert proc.poll() is None
        st = pneuctl("status", "--config", cfg)  # refused at once, not left waiting in a dead listener's backlog
        assert st.returncode == 3, st.stdout + st.stderr
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out = log.read_text()
    summary = json.loads((rec / "summary.json").read_text())
    assert summary["stopped_by"] == "SIGTERM"
    check_exit(rc, summary, out)
    assert "Traceback" not in out
    assert out.count("operator server gone") == 1, out  # one line on the console
    assert summary["safe_state"]["outcome"] == "acknowledged"
    check_rows(load(rec), summary)


def test_ctrl_c_on_the_terminal_stops_the_run_and_reaches_only_the_loop(tmp_path):
    """A terminal sends SIGINT to its foreground process group: the loop's; the operator server
    runs in a group of its own and is stopped by the loop, after the loop's exit path."""
    cfg = tmp_path / "hold.yaml"
    cfg.write_text(f"extends: {SIL_YAML}\nwatchdog: {{on_fault: hold}}\noperator: {{socket: {tmp_path / 'op.sock'}}}\n")
    rec = tmp_path / "rec"
    log = tmp_path / "out.txt"
    with open(log, "w") as out:
        proc = subprocess.Popen([PNEUCTL, "run", "--config", str(cfg), "--record", str(rec)], cwd=REPO, stdout=out,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        _wait_for_rows(proc, rec, 500)
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = log.read_text()
    summary = json.loads((rec / "summary.json").read_text())
    assert summary["stopped_by"] == "Ctrl-C", text
    check_exit(rc, summary, text)
    assert "Traceback" not in text and "KeyboardInterrupt" not in text
    assert re.search(r"^valves +the safe command 5.000/5.000 V was sent and acknowledged", text, re.M), text
    check_rows(load(rec), summary)


def test_an_exception_in_a_hook_ends_the_run_through_the_exit_path(tmp_path):
    from pneuctl.runtime.run import run

    def hook(k, t):
        if k == 200:
            raise RuntimeError("a hook's bug")

    f = tmp_path / "hook.yaml"  # in this process: no real-time settings for the test runner
    f.write_text(f"extends: {SIL_YAML}\noperator: {{socket: {tmp_path / 'op.sock'}}}\n"
                 "loop: {realtime: {priority: 0, lock_memory: false, cpu_dma_latency: null}}\n")
    cfg = load_config(f)
    rec = tmp_path / "rec"
    summary = run(cfg, 5.0, rec, console=None, before_cycle=hook)
    assert isinstance(summary.error, RuntimeError) and summary.result.last_k == 200  # the slot it raised in
    assert summary.safe["outcome"] == "acknowledged"
    saved = json.loads((rec / "summary.json").read_text())
    assert saved["error"] == "RuntimeError: a hook's bug" and saved["safe_state"]["outcome"] == "acknowledged"
    tel = load(rec)
    assert tel["state"][-1] == State.STOPPED and (tel["u1"][-1], tel["u2"][-1]) == (5.0, 5.0)
    ev = read_events(rec)
    assert ev[-1]["event"] == "stop" and ev[-1]["reason"] == "error: RuntimeError: a hook's bug"


# --- a fault that stops the run ------------------------------------------------------------------


def test_fault_stops_the_run_after_stop_delay(tmp_path):
    cfg = tmp_path / "fault.yaml"
    cfg.write_text(f"extends: {SIL_YAML}\n"
                   "watchdog: {on_fault: stop, stop_delay: 0.1}\n"
                   "sil: {faults: [{at: 0.3, kind: spike, channel: p11, value: 8.0e+5}]}\n")
    rec = tmp_path / "rec"
    p = pneuctl("run", "--config", cfg, "--duration", "20", "--record", rec)
    assert p.returncode == 3, p.stdout + p.stderr
    summary = json.loads((rec / "summary.json").read_text())
    assert summary["stopped_by"].startswith("fault: ")
    assert re.search(r"^faults +1$", p.stdout, re.M), p.stdout
    t_f, cause = summary["faults"][0]
    tel = load(rec)
    check_rows(tel, summary)
    tel = tel.cycles()
    i0 = int(np.flatnonzero(tel["fault"])[0])
    assert tel["t"][i0] == pytest.approx(t_f)
    assert np.all(tel["fault"][i0:] == 1) and np.all(tel["state"][i0:] == State.FAULT)
    assert np.all(tel["u1"][i0:] == 5.0) and np.all(tel["u2"][i0:] == 5.0)
    # it stopped once stop_delay of FAULT was recorded, not at the end of the duration
    assert tel["t"][-1] - t_f >= 0.1 - Ts
    assert tel["t"][-1] < 20 - 1
    if "late" not in cause:
        assert cause.startswith("p11 = ") and 0.3 - Ts <= t_f
        assert summary["stopped_by"] == f"fault: {cause}"


# --- refusing to start ---------------------------------------------------------------------------


def _config(tmp_path: Path, realtime: str) -> Path:
    f = tmp_path / "rt.yaml"
    f.write_text(f"extends: {SIL_YAML}\nloop: {{realtime: {realtime}}}\n")
    return f


@pytest.fixture
def no_sched_fifo(monkeypatch):
    def deny(*a, **kw):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", deny)


def test_required_sched_fifo_unavailable_refuses_to_start(tmp_path, no_sched_fifo):
    f = _config(tmp_path, "{require: [sched_fifo], lock_memory: false}")
    rec = tmp_path / "rec"
    r = CliRunner().invoke(main, ["run", "--config", str(f), "--duration", "0.05", "--record", str(rec)])
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("loop.realtime: SCHED_FIFO priority 80 refused (Operation not permitted")
    assert "the config requires sched_fifo" in lines[0]
    assert r.stdout == ""  # no summary: the loop never started
    assert not rec.exists()  # refused before anything was set up: no recording left behind


def test_sched_fifo_refused_without_require_is_a_warning(tmp_path, no_sched_fifo):
    # (no wake-up latency request: where /dev/cpu_dma_latency is not writable it is a warning too)
    f = _config(tmp_path, "{lock_memory: false, cpu_dma_latency: null}")
    rec = tmp_path / "rec"
    r = CliRunner().invoke(main, ["run", "--config", str(f), "--duration", "0.05", "--record", str(rec)])
    summary = json.loads((rec / "summary.json").read_text())
    check_exit(r.exit_code, summary, r.output)
    assert any("SCHED_FIFO priority 80 refused" in w for w in summary["realtime_warnings"])
    assert not any("SCHED_FIFO" in a for a in summary["realtime_applied"])
    warn = [e for e in read_events(rec) if e["event"] == "realtime setting refused"]
    assert len(warn) == 1 and warn[0]["level"] == "warning" and "SCHED_FIFO" in warn[0]["detail"]
    assert summary["cycles"] > 0


def test_required_affinity_to_a_missing_cpu_refuses_to_start(tmp_path):
    missing = max(os.sched_getaffinity(0)) + 64
    before = os.sched_getaffinity(0)
    f = _config(tmp_path, f"{{priority: 0, lock_memory: false, cpus: [{missing}], require: [affinity]}}")
    r = CliRunner().invoke(main, ["run", "--config", str(f), "--duration", "0.05"])
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert f"CPU affinity [{missing}] refused" in lines[0] and "the config requires affinity" in lines[0]
    assert os.sched_getaffinity(0) == before


def test_config_errors_exit_2(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text(f"extends: {SIL_YAML}\nloop: {{realtime: {{require: [warp_drive]}}}}\n")
    r = CliRunner().invoke(main, ["run", "--config", str(f), "--duration", "0.05"])
    assert r.exit_code == 2 and "require" in r.stderr


@pytest.mark.parametrize("args,text", [
    (["--record", "", "--duration", "0.05"], "--record: the path is empty"),
    (["--record", "/tmp/" + "r" * 300, "--duration", "0.05"], "cannot record there (File name too long)"),
    (["--record", "/dev/null", "--duration", "0.05"], "/dev/null: exists and is not a directory"),
    (["--duration", "1e308"], "must be a finite number of seconds in (0, 604800] (got 1e308)"),
])
def test_bad_run_arguments_are_one_line_before_anything_starts(tmp_path, args, text):
    r = CliRunner().invoke(main, ["run", "--config", str(SIL_YAML), *args])
    assert r.exit_code == 2, r.output
    assert text in r.stderr and "Traceback" not in r.output, r.output
    assert len([ln for ln in r.stderr.splitlines() if text in ln]) == 1
    assert r.stdout == ""


def test_ctrl_c_while_the_command_line_starts_is_one_line(monkeypatch, capsys):
    import pneuctl.config
    from pneuctl.cli import _interrupted_line

    def interrupted(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(pneuctl.config, "load_config", interrupted)  # while it imports and reads the config
    r = CliRunner().invoke(main, ["run", "--config", str(SIL_YAML), "--duration", "0.05"])
    assert r.exit_code == 130, r.output
    assert r.stderr.strip().splitlines() == ["pneuctl run: interrupted during start-up; nothing was started"]
    _interrupted_line(KeyboardInterrupt, KeyboardInterrupt(), None)  # before any command: while Python imports
    assert capsys.readouterr().err == "pneuctl: interrupted while starting; nothing was started\n"


def test_a_second_ctrl_c_interrupts_start_up_or_the_loop_never_the_exit_path():
    from pneuctl.runtime.run import _Signals

    class Loop:
        running = False
        reason = None

        def request_stop(self, reason):
            self.reason = self.reason or reason

    sig = _Signals()
    sig._handler(signal.SIGINT, None)  # during start-up: remembered for the loop
    loop = Loop()
    sig.attach(loop)
    assert loop.reason == "Ctrl-C"
    with pytest.raises(KeyboardInterrupt):
        sig._handler(signal.SIGINT, None)  # still starting
    sig.starting = False
    loop.running = True
    with pytest.raises(KeyboardInterrupt):
        sig._handler(signal.SIGINT, None)  # the loop runs (a hung read)
    loop.running = False  # the exit path: the safe command and the recording must be finished
    sig._handler(signal.SIGINT, None)
    sig._handler(signal.SIGTERM, None)
    assert loop.reason == "Ctrl-C"


def test_a_summary_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    import errno

    from pneuctl.runtime import run as run_mod

    target = tmp_path / "summary.json"
    run_mod.write_text(target, '{"cycles": 1}')
    assert json.loads(target.read_text()) == {"cycles": 1}

    def full(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    other = tmp_path / "other.json"
    with pytest.raises(OSError):
        run_mod.write_text(other, '{"cycles": 2}')
    assert not other.exists() and list(tmp_path.iterdir()) == [target]  # no cut-short file, no leftover part


@pytest.mark.parametrize("operator", [True, False])
def test_a_callers_hook_is_attached_once_and_runs_every_cycle(tmp_path, operator):
    from pneuctl.runtime.run import run

    class Hook:
        def __init__(self):
            self.attached = 0
            self.calls = 0

        def attach(self, session):
            self.attached += 1

        def __call__(self, k, t):
            self.calls += 1

    f = tmp_path / "hook.yaml"
    op = f"{{socket: {tmp_path / 'op.sock'}, enabled: {str(operator).lower()}}}"
    f.write_text(f"extends: {SIL_YAML}\noperator: {op}\n"
                 "loop: {realtime: {priority: 0, lock_memory: false, cpu_dma_latency: null}}\n")
    hook = Hook()
    summary = run(load_config(f), 0.1, None, console=None, before_cycle=hook)
    assert hook.attached == 1
    assert hook.calls == summary.result.cycles > 0
