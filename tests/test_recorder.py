"""The background recorder (pneuctl.recording.recorder): the loop thread never blocks on file or console I/O.

Slow, full and blocked files and consoles are injected file objects. No test asserts a time:
every wait is for a condition, and a module-wide SIGALRM guard turns a blocking bug (an
append that waits for the writer, a close that never returns) into a failure instead of a hang.
"""

from __future__ import annotations

import errno
import io
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from pneuctl.recording.events import EventFile, EventLog, read_events
from pneuctl.recording.recorder import Recorder
from pneuctl.recording.spsc import BoundedQueue, RowRing
from pneuctl.recording.telemetry import TelemetryWriter, dtype_of, load, read_header
from pneuctl.recording.threads import StopSignal, switch_interval, thread_scheduling
from pneuctl.runtime.channels import channels

CHANNELS = channels(ground_truth=True)
DTYPE = dtype_of(CHANNELS)
SEQ = [c.name for c in CHANNELS].index("sample_index")
GUARD_S = 60  # only a hang reaches this


@pytest.fixture(autouse=True)
def no_hang():
    """Fail (do not hang) a test that blocks: SIGALRM raises in the test's (main) thread, even inside a wait."""
    def on_alarm(signum, frame):
        pytest.fail(f"blocked for {GUARD_S} s (a call that must never wait did)", pytrace=True)

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, GUARD_S)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def make_rows(n: int, seed: int = 1) -> list[tuple]:
    """Random rows of every channel dtype; `seq` is the row's index."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        row = []
        for c in CHANNELS:
            if c.name == "sample_index":
                row.append(i)
            elif c.dtype == "i1":
                row.append(int(rng.integers(-128, 128)))
            elif c.dtype == "u1":
                row.append(int(rng.integers(0, 256)))
            elif c.dtype in ("i4", "i8"):
                row.append(int(rng.integers(-2 ** 31, 2 ** 31)))
            else:
                row.append(float(rng.normal() * 10.0 ** rng.integers(-8, 6)))
        rows.append(tuple(row))
    return rows


def assert_rows_equal(tel, rows: list[tuple]) -> None:
    """Bit-identical, column by column, in order."""
    expected = np.array(rows, dtype=DTYPE)
    assert list(tel) == list(DTYPE.names)
    for name in DTYPE.names:
        assert tel[name].dtype == expected[name].dtype, name
        assert len(tel[name]) == len(expected), name
        assert tel[name].tobytes() == expected[name].tobytes(), name


def writer(path: Path, **kw) -> TelemetryWriter:
    return TelemetryWriter(path, CHANNELS, {"kind": "test"}, **kw)


def wait_for(cond, what: str) -> None:
    """Poll `cond` until true; the module's guard fails the test if it never becomes true."""
    while not cond():
        time.sleep(0.002)


def append_paced(rec: Recorder, rows: list[tuple]) -> None:
    """Append without ever filling the ring (waits for room: a test-side producer, not the loop's way)."""
    for r in rows:
        while rec.rows_pending >= rec.capacity:
            time.sleep(0.0005)
        assert rec.append(r)


class RealFile:
    """A real unbuffered file with hooks: each write's size is kept; subclasses block or fail."""

    def __init__(self, path: Path, mode: str = "wb"):
        self.f = open(path, mode, buffering=0)
        self.sizes: list[int] = []

    def write(self, b) -> int:
        n = self.f.write(b)
        self.sizes.append(n)
        return n

    def flush(self) -> None:
        self.f.flush()

    @property
    def closed(self) -> bool:
        return self.f.closed

    def close(self) -> None:
        self.f.close()


class GatedFile(RealFile):
    """Once `armed`, every write blocks until `gate` is set (a stalled disk, an NFS server gone away)."""

    def __init__(self, path: Path, mode: str = "wb"):
        super().__init__(path, mode)
        self.armed = False
        self.gate = threading.Event()
        self.entered = threading.Event()

    def write(self, b) -> int:
        if self.armed:
            self.entered.set()
            self.gate.wait()
        return super().write(b)


class FullFile(RealFile):
    """Holds at most `limit` bytes: a write past it stores what fits, then raises ENOSPC (as a disk would)."""

    def __init__(self, path: Path, mode: str = "wb", err: int = errno.ENOSPC):
        super().__init__(path, mode)
        self.limit: int | None = None
        self.size = 0
        self.err = err

    def write(self, b) -> int:
        b = memoryview(b)
        if self.limit is not None and self.size + len(b) > self.limit:
            fits = self.limit - self.size
            self.size += super().write(b[:fits]) if fits > 0 else 0
            raise OSError(self.err, os.strerror(self.err))
        n = super().write(b)
        self.size += n
        return n


class BlockingConsole(io.TextIOBase):
    """A console whose write blocks until `gate` is set (a pipe nobody reads); keeps what it was given."""

    name = "<blocked console>"

    def __init__(self):
        self.gate = threading.Event()
        self.entered = threading.Event()
        self.lines: list[str] = []

    def write(self, s: str) -> int:
        self.entered.set()
        self.gate.wait()
        self.lines.append(s)
        return len(s)


# -- the hand-off structures, single-threaded ----------------------------------------------


def test_ring_publishes_in_order_wraps_in_two_spans_and_drops_when_full():
    ring = RowRing(DTYPE, 7)
    rows = make_rows(20)
    assert all(ring.put(r) for r in rows[:7])
    assert not ring.put(rows[7]) and ring.dropped == 1  # full: the new row is refused, nothing overwritten
    head, spans = ring.pending()
    assert head == 7 and len(spans) == 1 and spans[0]["sample_index"].tolist() == list(range(7))
    ring.release(5)  # the consumer is done with 5 rows: 5 slots are free again
    assert all(ring.put(r) for r in rows[8:13])
    assert not ring.put(rows[13]) and ring.dropped == 2
    head, spans = ring.pending()
    # split at the end of the ring
    assert head == 12 and [s["sample_index"].tolist() for s in spans] == [[5, 6], [8, 9, 10, 11, 12]]
    assert np.concatenate(spans).tobytes() == np.array(rows[5:7] + rows[8:13], dtype=DTYPE).tobytes()
    ring.release(head)
    assert ring.used == 0 and ring.pending() == (12, ())


def test_bounded_queue_drops_and_counts_when_full():
    q = BoundedQueue(3)
    assert [q.put(i) for i in range(5)] == [True, True, True, False, False]
    assert q.dropped == 2 and len(q) == 3
    assert [q.take(), q.take()] == [0, 1]
    assert q.put(9) and [q.take(), q.take()] == [2, 9]
    with pytest.raises(IndexError):
        q.take()


def test_telemetry_writer_opener_and_short_writes(tmp_path):
    """An injected raw file that writes at most 5 bytes per call still gives a loadable, exact file."""
    class Trickle(RealFile):
        def write(self, b) -> int:
            return super().write(memoryview(b)[:5])

    opened = []

    def opener(p: Path):
        opened.append(p)
        return Trickle(p)

    rows = make_rows(13)
    w = writer(tmp_path / "telemetry", batch=4, opener=opener)
    for r in rows:
        w.append(r)
    w.close()
    assert opened == [tmp_path / "telemetry"] and w.rows == 13
    assert_rows_equal(load(tmp_path / "telemetry"), rows)


# -- the recorder ---------------------------------------------------------------------------


def test_rows_come_back_bit_identical_and_in_order(tmp_path):
    """Many times around a ring of odd size, so spans split at its end; every write is whole rows."""
    files = []

    def opener(p: Path):
        files.append(RealFile(p))
        return files[-1]

    rows = make_rows(1500)
    rec = Recorder(writer(tmp_path / "telemetry", opener=opener), capacity=37, interval=0.001)
    append_paced(rec, rows)
    assert rec.close()
    assert rec.error is None and rec.rows_dropped == 0 and rec.rows_written == 1500 == rec.rows_appended
    assert_rows_equal(load(tmp_path / "telemetry"), rows)
    _, offset = read_header(tmp_path / "telemetry")
    row_writes = files[0].sizes[1:]  # after the header
    assert sum(files[0].sizes) == offset + 1500 * DTYPE.itemsize
    assert all(n % DTYPE.itemsize == 0 for n in row_writes)
    assert len(row_writes) > 1500 // 37  # it really went round the ring


def test_kept_rows_are_exactly_those_append_accepted(tmp_path):
    """An unpaced producer against a small ring: drops happen when they happen, and are counted exactly."""
    rows = make_rows(20000)
    rec = Recorder(writer(tmp_path / "telemetry"), capacity=64, interval=0.001)
    kept = [r[SEQ] for r in rows if rec.append(r)]
    assert rec.close()
    tel = load(tmp_path / "telemetry")
    assert tel["sample_index"].tolist() == kept  # in order, nothing duplicated, nothing lost that was accepted
    assert rec.rows_written == len(kept) and rec.rows_dropped == 20000 - len(kept)
    assert rec.rows_appended == 20000 and rec.rows_pending == 0 and rec.rows_discarded == 0
    assert_rows_equal(tel, [rows[i] for i in kept])


def test_blocked_file_never_blocks_append_and_counts_what_did_not_fit(tmp_path):
    files = []

    def opener(p: Path):
        files.append(GatedFile(p, "wb" if p.name == "telemetry" else "ab"))
        return files[-1]

    C = 50
    tel_writer = writer(tmp_path / "telemetry", opener=opener)
    events = EventFile(tmp_path / "events.jsonl", opener=opener)
    for f in files:
        f.armed = True  # the header is written; from now on a write blocks
    rec = Recorder(tel_writer, events, capacity=C, event_capacity=20, interval=0.005)
    rows = make_rows(5 * C)
    try:
        assert all(rec.append(r) for r in rows[:C])
        wait_for(files[0].entered.is_set, "the writer is inside a blocked telemetry write")
        # the writer holds ring slots it has not released: the ring stays full, whatever it took
        assert not any(rec.append(r) for r in rows[C:])
        for i in range(27):
            rec.event({"t": i * 1e-3, "event": "transition", "n": i})
        assert rec.rows_dropped == 4 * C and rec.rows_pending == C and rec.rows_written == 0
        assert rec.events_dropped == 7 and rec.events_pending == 20 and rec.events_appended == 27
    finally:
        for f in files:
            f.gate.set()
    assert rec.close()
    assert rec.error is None
    assert_rows_equal(load(tmp_path / "telemetry"), rows[:C])
    assert rec.rows_written == C and rec.rows_appended == 5 * C
    ev = [e for e in read_events(tmp_path / "events.jsonl") if e["event"] == "transition"]
    assert [e["n"] for e in ev] == list(range(20)) and rec.events_written == 20
    losses = read_events(tmp_path / "events.jsonl")[-1]  # the recording says what it lost
    assert losses["event"] == "recording losses" and losses["rows_dropped"] == 4 * C
    assert losses["events_dropped"] == 7 and losses["rows_written"] == C


def test_full_disk_sets_a_one_line_error_appends_never_block_and_the_file_loads_to_the_failure(tmp_path):
    files = []

    def opener(p: Path):
        files.append(FullFile(p))
        return files[-1]

    tel_writer = writer(tmp_path / "rec" / "telemetry", opener=opener)
    files[0].limit = files[0].size + int(10.5 * DTYPE.itemsize)  # room for 10 rows and half of one
    rec = Recorder(tel_writer, tmp_path / "rec" / "events.jsonl", capacity=40, interval=0.002)
    rows = make_rows(300)
    append_paced(rec, rows[:100])
    wait_for(lambda: rec.error is not None, "the writer saw ENOSPC")
    for r in rows[100:]:  # 5x the ring, unpaced, after the failure: returns, never waits
        rec.append(r)
    rec.event({"t": 0.1, "event": "fault", "cause": "recording failed"})  # the other file still works
    assert rec.close()
    msg = rec.error
    assert "\n" not in msg and str(tmp_path / "rec" / "telemetry") in msg and "No space left on device" in msg
    assert msg.startswith("telemetry ") and rec.errors == [msg]
    tel = load(tmp_path / "rec")
    assert_rows_equal(tel, rows[:10])  # the half row is dropped by the reader
    assert rec.rows_written <= 10
    assert rec.rows_discarded > 0
    assert rec.rows_appended == 300 == rec.rows_written + rec.rows_dropped + rec.rows_discarded
    events = read_events(tmp_path / "rec")
    assert [e["event"] for e in events] == ["fault", "recording losses"]
    assert events[-1]["error"] == msg and events[-1]["rows_discarded"] == rec.rows_discarded


def test_read_only_events_file_fails_alone(tmp_path):
    """EROFS on events.jsonl: `error` names that file, telemetry goes on, events are counted as discarded."""
    def opener(p: Path):
        f = FullFile(p, "ab", err=errno.EROFS)
        f.limit = 0
        return f

    rec = Recorder(writer(tmp_path / "telemetry"), EventFile(tmp_path / "events.jsonl", opener=opener),
                   capacity=16, interval=0.002)
    rec.event({"t": 0.0, "event": "start"})
    rows = make_rows(100)
    append_paced(rec, rows)
    rec.event({"t": 0.1, "event": "stop"})
    assert rec.close()
    assert rec.error.startswith(f"events {tmp_path / 'events.jsonl'}: OSError: [Errno {errno.EROFS}]")
    assert rec.events_written == 0 and rec.events_discarded == 2 and rec.events_appended == 2
    assert_rows_equal(load(tmp_path / "telemetry"), rows)


def test_a_console_that_blocks_forever_never_stops_the_recording(tmp_path):
    console = BlockingConsole()
    rec = Recorder(writer(tmp_path / "telemetry"), tmp_path / "events.jsonl", console,
                   capacity=64, console_capacity=5, interval=0.002, console_interval=0.002)
    try:
        rec.event({"t": 0.0, "event": "start"})
        wait_for(console.entered.is_set, "the console thread is inside a blocked write")
        for i in range(1, 9):
            rec.event({"t": i * 1e-3, "event": "transition", "n": i})
        assert rec.console_dropped == 3  # 1 in the blocked write, 5 queued, 3 refused
        rows = make_rows(500)
        append_paced(rec, rows)  # telemetry keeps flowing
        wait_for(lambda: rec.events_written == 9, "events.jsonl has every event")
        assert rec.close(timeout=0.5)  # files complete; the console thread is left behind
        assert rec.error is None
        assert "still blocked" in rec.console_error and rec.console_written == 0
        assert_rows_equal(load(tmp_path / "telemetry"), rows)
        ev = read_events(tmp_path / "events.jsonl")
        assert [e.get("n") for e in ev[:9]] == [None, *range(1, 9)]
        assert ev[-1]["event"] == "recording losses" and ev[-1]["console_dropped"] == 3
    finally:
        console.gate.set()
    assert rec.close(timeout=GUARD_S / 2)  # idempotent; now the console drains too
    assert rec.console_written == 6 and not rec.console.alive
    assert rec.events_appended == 9 == rec.console_written + rec.console_dropped + rec.console_discarded


def test_a_real_pipe_nobody_reads(tmp_path):
    """stderr piped into a reader that never reads: the console blocks in the kernel, the recording is complete."""
    r_fd, w_fd = os.pipe()
    console = os.fdopen(w_fd, "w")
    rec = Recorder(writer(tmp_path / "telemetry"), tmp_path / "events.jsonl", console,
                   capacity=64, console_capacity=8, interval=0.002, console_interval=0.002)
    try:
        pad = "x" * 20_000
        for i in range(60):  # the 8 lines the console queue takes are 160 kB, for a 64 kB pipe
            rec.event({"t": i * 1e-3, "event": "overruns", "i": i, "pad": pad})
        rows = make_rows(300)
        append_paced(rec, rows)
        wait_for(lambda: rec.events_written == 60, "events.jsonl has every event")
        assert rec.close(timeout=0.5)
        assert rec.error is None and rec.console_dropped > 0 and rec.console.alive
        assert_rows_equal(load(tmp_path / "telemetry"), rows)
        assert [e["i"] for e in read_events(tmp_path / "events.jsonl")[:60]] == list(range(60))
    finally:
        os.close(r_fd)  # the reader goes away: the blocked write fails (EPIPE) and the console thread ends
    assert rec.close(timeout=GUARD_S / 2) and not rec.console.alive
    assert "BrokenPipeError" in rec.console_error or "still blocked" in rec.console_error
    assert rec.console_written + rec.console_dropped + rec.console_discarded == 60 == rec.events_appended
    assert rec.console_written < 8  # the pipe took fewer lines than were queued
    try:
        console.close()
    except BrokenPipeError:
        pass


def test_close_drains_everything_and_is_idempotent(tmp_path):
    con = io.StringIO()
    rec = Recorder(writer(tmp_path / "telemetry"), tmp_path / "events.jsonl", con, capacity=500,
                   interval=3600, console_interval=3600)  # nothing is written before close()
    rows = make_rows(321)
    assert all(rec.append(r) for r in rows)
    rec.events([{"t": 0.0, "event": "start"}, {"t": 0.1, "event": "fault", "cause": "x"}])
    rec.log("stop", reason="duration")
    rec.flush()  # ControlLoop calls it; never waits
    assert rec.rows_written == 0 and rec.events_written == 0  # still all pending
    assert rec.close() is True
    counters = rec.counters()
    assert rec.close() is True and rec.close(timeout=0) is True
    assert rec.counters() == counters  # readable and unchanged after close
    assert counters["rows_written"] == 321 and counters["events_written"] == 3 and counters["console_written"] == 3
    assert counters["events_appended"] == 3
    assert all(counters[k] == 0 for k in ("rows_dropped", "rows_discarded", "rows_pending", "events_dropped",
                                         "events_pending", "console_dropped", "console_discarded", "console_pending"))
    assert counters["error"] is None and counters["console_error"] is None
    assert_rows_equal(load(tmp_path / "telemetry"), rows)
    assert [e["event"] for e in read_events(tmp_path / "events.jsonl")] == ["start", "fault", "stop"]
    assert not rec._thread.is_alive() and not rec.console.alive


def test_close_in_finally_with_a_write_blocked_returns_after_the_timeout(tmp_path):
    files = []

    def opener(p: Path):
        files.append(GatedFile(p))
        return files[-1]

    tel_writer = writer(tmp_path / "telemetry", opener=opener)
    files[0].armed = True
    rec = Recorder(tel_writer, capacity=10, interval=0.002)
    rows = make_rows(5)
    try:
        try:
            for r in rows:
                rec.append(r)
            wait_for(files[0].entered.is_set, "the writer is inside a blocked write")
            raise ZeroDivisionError("the loop failed")
        except ZeroDivisionError:
            pass
        finally:
            assert rec.close(timeout=0.05) is False  # returns; the files are not complete
        assert "still blocked" in rec.error and "telemetry" in rec.error
    finally:
        files[0].gate.set()
    assert rec.close(timeout=GUARD_S / 2) is True  # the write returned: the thread drained and closed
    assert rec.errors == [rec.error]  # the timeout is reported once
    assert_rows_equal(load(tmp_path / "telemetry"), rows)


def test_a_bug_in_the_writer_thread_becomes_error_and_appends_still_return(tmp_path):
    rec = Recorder(writer(tmp_path / "telemetry"), tmp_path / "events.jsonl", capacity=8, interval=0.002)

    def broken():
        raise ZeroDivisionError("bug")

    rec._ring.pending = broken
    wait_for(lambda: rec.error is not None, "the writer thread failed")
    assert rec.error == "recorder writer thread: ZeroDivisionError: bug"
    assert sum(rec.append(r) for r in make_rows(100)) == 8  # the ring fills, then drops; never waits
    assert rec.close() and rec.rows_dropped == 92 and rec.rows_pending == 8
    assert rec.errors == [rec.error]  # said once


def test_a_malformed_event_is_shown_not_fatal(tmp_path):
    con = io.StringIO()
    rec = Recorder(None, tmp_path / "events.jsonl", con)
    rec.event({"t": 0.0})  # no "event" key: a caller's bug
    rec.event({"t": 0.1, "event": "stop"})
    assert rec.close() and rec.error is None and rec.console_error is None
    ev = read_events(tmp_path / "events.jsonl")
    assert [e["event"] for e in ev] == ["unrenderable event", "stop"] and ev[0]["level"] == "error"
    assert "unrenderable event" in con.getvalue() and "stop" in con.getvalue() and rec.console_written == 2


def test_events_use_the_same_renderers_as_eventlog(tmp_path):
    batch = [{"t": 0.0, "event": "start", "driver": "sil"},
             {"t": 0.25, "event": "transition", "from": "TRACKING", "to": "CONTACT", "cause": "x"},
             {"t": 0.5, "event": "fault", "cause": "sensor timeout"},
             {"t": 0.75, "event": "overruns", "missed_cycles": 3, "total_missed": 5}]
    con_old, con_new = io.StringIO(), io.StringIO()
    log = EventLog(tmp_path / "old.jsonl", console=con_old)
    log.batch([dict(e) for e in batch])
    log.close()
    rec = Recorder(None, tmp_path / "new.jsonl", con_new)
    rec.events([dict(e) for e in batch])
    assert rec.close()

    def without(d: dict, key: str) -> dict:
        return {k: v for k, v in d.items() if k != key}

    old, new = read_events(tmp_path / "old.jsonl"), read_events(tmp_path / "new.jsonl")
    assert [without(e, "wall_time") for e in new] == [without(e, "wall_time") for e in old]
    assert [e["level"] for e in new] == ["info", "info", "warning", "warning"]
    strip = [line[9:] for line in con_old.getvalue().splitlines()]  # "HH:MM:SS " comes first
    assert [line[9:] for line in con_new.getvalue().splitlines()] == strip


def test_without_a_telemetry_file_rows_are_dropped_and_counted(tmp_path):
    rec = Recorder(None, None, None)
    assert rec.capacity == 0 and not rec.append(make_rows(1)[0])
    assert rec.close() and rec.rows_dropped == 1 == rec.rows_appended


def test_switch_interval_is_lowered_inside_and_restored_after():
    before = sys.getswitchinterval()
    with switch_interval(2e-4) as old:
        assert old == before and sys.getswitchinterval() == pytest.approx(2e-4)
    assert sys.getswitchinterval() == before
    with pytest.raises(RuntimeError):
        with switch_interval(3e-4):
            raise RuntimeError("the loop failed")
    assert sys.getswitchinterval() == before


def test_background_threads_drop_an_inherited_realtime_policy(tmp_path):
    """A recorder made by a SCHED_FIFO thread runs its own threads SCHED_OTHER."""
    out: dict = {}

    def fifo_thread():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except (PermissionError, OSError) as e:
            out["skip"] = f"SCHED_FIFO refused here ({e})"
            return
        rec = Recorder(writer(tmp_path / "telemetry"), console=io.StringIO(), interval=0.002)
        wait_for(lambda: rec.notes and rec.console.notes, "both threads started")
        out["policy"] = os.sched_getscheduler(rec._thread.native_id)
        out["console_policy"] = os.sched_getscheduler(rec.console._thread.native_id)
        out["notes"] = rec.notes
        out["closed"] = rec.close()

    t = threading.Thread(target=fifo_thread)
    t.start()
    t.join()
    if "skip" in out:
        pytest.skip(out["skip"])
    assert out["policy"] == os.SCHED_OTHER and out["console_policy"] == os.SCHED_OTHER
    assert out["notes"] == ["SCHED_FIFO 1 -> SCHED_OTHER"] and out["closed"]


def test_background_threads_can_run_sched_fifo_below_the_loop(tmp_path):
    rec = Recorder(writer(tmp_path / "telemetry"), console=io.StringIO(), priority=1, interval=0.002)
    wait_for(lambda: rec.notes and rec.console.notes, "both threads started")
    if "refused" in rec.notes[0]:
        rec.close()
        pytest.skip(rec.notes[0])
    try:
        for t in (rec._thread, rec.console._thread):
            assert os.sched_getscheduler(t.native_id) == os.SCHED_FIFO
            assert os.sched_getparam(t.native_id).sched_priority == 1
        assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the creating thread is untouched
    finally:
        assert rec.close()


def test_thread_scheduling_reports_refused_affinity():
    notes: list[str] = []
    t = threading.Thread(target=lambda: notes.extend(thread_scheduling(cpus=[10_000])))
    t.start()
    t.join()
    assert notes and "refused" in notes[-1]


def test_stop_signal():
    s = StopSignal()
    assert not s.is_set() and s.wait(0) is False and s.wait(0.001) is False
    s.set()
    s.set()  # twice is fine
    assert s.is_set() and s.wait(GUARD_S) is True and s.wait(GUARD_S) is True  # at once, every time
