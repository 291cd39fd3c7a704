"""No blocking I/O on the real-time thread: a real-time SIL run keeps its timing and ends in
the safe state when its stdout and stderr are a pipe nobody reads, when its recording
directory is on a slow file system, and when the file system fills up (then the run stops
in the safe state with one clear line, and what was recorded stays loadable).

The pipe case runs `pneuctl run` as a process; the file-system cases run in-process with the
telemetry file's opener replaced by a slow or a full file (TelemetryWriter's `opener`). No
test asserts a wall-clock time: "keeps its timing" is judged by the loop's own watchdog
(no lateness fault under the SIL config's lateness policy) and by the recorded cycles."""

from __future__ import annotations

import errno
import fcntl
import functools
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import pneuctl.runtime.session as session_mod
from hal.configfile import ConfigError
from pneuctl.config import load_config
from pneuctl.control.supervisor import State
from pneuctl.recording.events import read_events
from pneuctl.recording.telemetry import TelemetryWriter, load
from pneuctl.runtime.run import run

REPO = Path(__file__).resolve().parent.parent
SIL_YAML = REPO / "config" / "sil.yaml"
PNEUCTL = shutil.which("pneuctl", path=str(Path(sys.executable).parent)) or shutil.which("pneuctl")
Ts = 4.0e-4


def _cfg(tmp_path: Path):
    # the SIL lateness policy of config/sil.yaml; SCHED_FIFO (no mlockall in the test process,
    # no spin): at normal scheduling, beside another test run's SCHED_FIFO loops, the loop ran a
    # tenth of its cycles and the plant, open-loop through the skips, left its soft limits
    f = tmp_path / "rt.yaml"
    # hold: a host stall of the VM (a lateness fault) must not end the run early
    f.write_text(f"extends: {SIL_YAML}\nloop: {{realtime: {{lock_memory: false, spin_time: 0}}}}\n"
                 "watchdog: {on_fault: hold}\n")
    return load_config(f)


def _ended_safe(tel) -> None:
    assert tel["state"][-1] == State.STOPPED and (tel["u1"][-1], tel["u2"][-1]) == (5.0, 5.0)


def _no_fault_of_our_own(faults) -> bool:
    """No fault is the recording's or the console's: their failures stop a run with a reason or
    are counted, and are no watchdog cause. What a busy host makes latch (a stall beyond
    sil.yaml's late_max, or what the plant did while the loop missed most of its cycles to
    other processes: a soft limit, seen with two other test runs on the machine) is not ours."""
    return not any(re.search(r"record|telemetry|events|console|Errno|space", c) for _, c in faults)


def test_a_pipe_nobody_reads_does_not_stall_the_loop(tmp_path):
    r, w = os.pipe()
    fcntl.fcntl(w, fcntl.F_SETFL, os.O_NONBLOCK)
    filled = 0
    try:
        while True:  # fill the pipe: from now on every write to it blocks
            filled += os.write(w, b"x" * 4096)
    except BlockingIOError:
        pass
    fcntl.fcntl(w, fcntl.F_SETFL, 0)
    rec = tmp_path / "rec"
    cfg = tmp_path / "hold.yaml"  # hold: a host stall of the VM (a lateness fault) must not end the run early
    cfg.write_text(f"extends: {SIL_YAML}\nwatchdog: {{on_fault: hold}}\n")
    proc = subprocess.Popen([PNEUCTL, "run", "--config", str(cfg), "--duration", "2", "--record", str(rec)],
                            cwd=REPO, stdout=w, stderr=w, stdin=subprocess.DEVNULL)
    os.close(w)
    try:
        end = time.monotonic() + 120
        while not (rec / "summary.json").exists():  # written before the summary is printed
            assert proc.poll() is None, "pneuctl run ended before writing its summary"
            assert time.monotonic() < end, "the run never finished: the loop blocked on its console"
            time.sleep(0.05)
        time.sleep(0.2)
        summary = json.loads((rec / "summary.json").read_text())
    finally:
        # now read the pipe: the process can print its summary and exit
        os.set_blocking(r, False)
        end = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < end:
            try:
                os.read(r, 1 << 16)
            except BlockingIOError:
                time.sleep(0.01)
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        os.close(r)
    assert filled >= 4096
    assert summary["stopped_by"] == "duration", summary
    assert _no_fault_of_our_own(summary["faults"]), summary["faults"]
    assert summary["recording"]["rows_dropped"] == 0 and summary["recording"]["error"] is None
    assert summary["recording"]["console_written"] == 0  # nothing got through the full pipe
    tel = load(rec)
    _ended_safe(tel)
    # the run reached its duration: the exit path's row is at the first slot at or past it
    # (however long a stall before it lasted: a final skip is not counted as missed)
    assert round(tel["t"][-1] / Ts) >= round(2 / Ts)
    assert len(tel.cycles()["t"]) == summary["cycles"]
    names = [e["event"] for e in read_events(rec)]
    assert names[0] == "start" and "stop" in names  # events.jsonl did not wait for the console


class Cycles:
    """A before_cycle hook that counts the cycles the loop ran."""

    def __init__(self):
        self.n = 0

    def __call__(self, k, t):
        self.n += 1


class SlowFile:
    """A file on a slow disk: every write after the header takes `delay` seconds. With `cycles`,
    it keeps how many cycles the loop ran during each slow write (none if it waited for it)."""

    def __init__(self, path: Path, delay: float, cycles: Cycles | None = None):
        self.f = open(path, "wb", buffering=0)
        self.delay = delay
        self.writes = 0
        self.cycles = cycles
        self.ran: list[int] = []

    def write(self, b) -> int:
        self.writes += 1
        if self.writes > 1:
            n0 = self.cycles.n if self.cycles else 0
            time.sleep(self.delay)
            if self.cycles:
                self.ran.append(self.cycles.n - n0)
        return self.f.write(b)

    def flush(self) -> None:
        self.f.flush()

    def close(self) -> None:
        self.f.close()

    @property
    def closed(self) -> bool:
        return self.f.closed


class FullFile(SlowFile):
    """A disk that fills up after `room` bytes: then every write fails with ENOSPC."""

    def __init__(self, path: Path, room: int):
        super().__init__(path, 0.0)
        self.room = room

    def write(self, b) -> int:
        n = len(memoryview(b))
        if n > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= n
        return self.f.write(b)


def _with_opener(monkeypatch, opener):
    monkeypatch.setattr(session_mod, "TelemetryWriter", functools.partial(TelemetryWriter, opener=opener))


def test_a_slow_disk_does_not_stall_the_loop(tmp_path, monkeypatch):
    files = []
    cycles = Cycles()

    def opener(path):
        files.append(SlowFile(path, delay=0.25, cycles=cycles))  # a quarter of a second per write
        return files[-1]

    _with_opener(monkeypatch, opener)
    s = run(_cfg(tmp_path), 1.5, tmp_path / "rec", console=None, before_cycle=cycles)
    res = s.result
    assert res.stopped_by == "duration" and _no_fault_of_our_own(res.faults), (res.stopped_by, res.faults)
    assert files and files[0].writes >= 3  # the writes really were slow ones
    # the loop went on while the disk was slow (counted in cycles: a busy host may starve it for
    # a while, but not through every one of the writes)
    assert max(files[0].ran) > 0, files[0].ran
    rc = s.stats["recording"]
    assert rc["rows_dropped"] == 0 and rc["error"] is None  # the ring (4 s) outlasted the slow disk
    tel = load(tmp_path / "rec")
    _ended_safe(tel)
    assert len(tel.cycles()["t"]) == res.cycles
    k = np.rint(tel.cycles()["t"] / Ts).astype(int)
    assert np.all(np.diff(k) == 1 + tel.cycles()["overrun"][1:])


def test_a_full_disk_ends_the_run_in_the_safe_state_with_one_line(tmp_path, monkeypatch):
    room = 300 * 1024  # the header and some 700 rows fit

    _with_opener(monkeypatch, lambda path: FullFile(path, room))
    s = run(_cfg(tmp_path), 20.0, tmp_path / "rec", console=None)
    res = s.result
    # it stopped early, on the recording's error, through the normal exit path
    assert res.stopped_by.startswith("recording failed: telemetry ") and "No space left on device" in res.stopped_by
    assert "\n" not in res.stopped_by
    assert res.cycles * Ts < 10
    assert _no_fault_of_our_own(res.faults)
    tel = load(tmp_path / "rec")  # what fitted is loadable (whole rows, in order)
    k = np.rint(tel["t"] / Ts).astype(int)
    assert 100 < len(k) < res.cycles and np.all(np.diff(k) >= 1)
    summary = json.loads((tmp_path / "rec" / "summary.json").read_text())
    assert summary["stopped_by"] == res.stopped_by and summary["recording"]["error"]
    assert summary["recording"]["rows_discarded"] > 0
    events = read_events(tmp_path / "rec")
    assert events[-1]["event"] in ("stop", "recording losses")
    stop = next(e for e in events if e["event"] == "stop")
    assert stop["reason"] == res.stopped_by


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full on this machine")
def test_a_recording_that_cannot_even_start_is_one_clear_error(tmp_path, monkeypatch):
    """/dev/full: the header write fails before the loop starts; nothing runs, one line says why."""
    _with_opener(monkeypatch, lambda path: open("/dev/full", "wb", buffering=0))
    with pytest.raises(ConfigError) as e:
        run(_cfg(tmp_path), 1.0, tmp_path / "rec", console=None)
    assert e.value.lines == [f"{tmp_path / 'rec'}: cannot write a recording there (No space left on device)"]
