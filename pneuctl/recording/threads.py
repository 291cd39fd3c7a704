"""Background threads beside the real-time loop: normal scheduling for them, a short GIL switch interval for the loop.

Scheduling. On Linux a thread inherits its creator's scheduling policy and CPU affinity. A
recorder thread started after the loop thread took SCHED_FIFO would itself run SCHED_FIFO at
the loop's priority and compete with it. `thread_scheduling()`, called first thing in each
background thread, sets that thread's policy (only its own: Linux applies these calls per
thread): SCHED_OTHER by default, or SCHED_FIFO at a priority below the loop's, and, when asked,
its CPUs.

Why a background thread might want SCHED_FIFO after all (priority inversion through the GIL):
a SCHED_OTHER thread that holds the GIL can be preempted by any ordinary process on a busy
machine, for a scheduler time slice (milliseconds); a loop thread that wants the GIL then
waits that long, whatever its own priority and whatever the switch interval. At SCHED_FIFO
priority 1 the recorder threads are still below the loop, but no ordinary process preempts
them while they hold the GIL. They use the CPU for microseconds per wake-up, so they starve
nobody. `scripts/bench_recorder.py` measures both.

The GIL. A background Python thread that wants the GIL while the loop holds it (the loop spins
in Python before each deadline) waits one switch interval, then forces the loop to hand the GIL
over; the loop then waits until that thread blocks (a write, a sleep: both release the GIL) or
uses up its own switch interval. With CPython's default interval of 5 ms (docs/design.md,
"Timing on our machines") one busy stretch of a background thread can stall the loop by up to
5 ms; with a short interval the loop gets the GIL back within about that interval (plus the
longest C call of the other thread that does not release the GIL). `switch_interval()` lowers
it while the loop runs. The recorder threads keep their pure-Python work per wake-up small
anyway (a few attribute reads, one or two slices, one write per contiguous span), so they
rarely need more than one short turn. A shorter interval costs nothing while only one thread is
runnable (the interval is only consulted when another thread waits for the GIL).
"""

from __future__ import annotations

import os
import sys
import threading
from contextlib import contextmanager
from typing import Iterable, Iterator

LOOP_SWITCH_INTERVAL = 1.0e-4  # s, a quarter of the 0.4 ms cycle; CPython's default is 5e-3


@contextmanager
def switch_interval(seconds: float = LOOP_SWITCH_INTERVAL) -> Iterator[float]:
    """Set sys.setswitchinterval(seconds) inside the block and restore the previous value after it.

    Yields the previous value. Process-wide (the interval is the interpreter's, not a thread's).
    """
    old = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    try:
        yield old
    finally:
        sys.setswitchinterval(old)


def thread_scheduling(priority: int = 0, cpus: Iterable[int] | None = None) -> list[str]:
    """Set the calling thread's policy: SCHED_OTHER for priority 0, else SCHED_FIFO at `priority`; pin to `cpus`.

    Returns one line per change made or refused (for the caller to report); never raises.
    A refused SCHED_FIFO leaves the thread SCHED_OTHER (never at an inherited real-time priority).
    """
    notes: list[str] = []
    names = {getattr(os, n, None): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")}
    try:
        before = os.sched_getscheduler(0)
        old_prio = os.sched_getparam(0).sched_priority
        if priority > 0 and (before != os.SCHED_FIFO or old_prio != priority):
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                notes.append(f"{names.get(before, before)} {old_prio} -> SCHED_FIFO {priority}")
            except OSError as e:
                notes.append(f"SCHED_FIFO {priority} refused ({e.strerror or e})")
                if before in (os.SCHED_FIFO, os.SCHED_RR):
                    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
                    notes.append(f"{names.get(before, before)} {old_prio} -> SCHED_OTHER")
        elif priority <= 0 and before in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            notes.append(f"{names.get(before, before)} {old_prio} -> SCHED_OTHER")
    except (AttributeError, OSError) as e:  # not Linux, or refused: report, keep going
        notes.append(f"scheduling policy not checked or not changed ({type(e).__name__}: {e})")
    if cpus is not None:
        want = set(cpus)
        try:
            os.sched_setaffinity(0, want)
            notes.append(f"CPU affinity {sorted(want)}")
        except (AttributeError, OSError, ValueError) as e:
            notes.append(f"CPU affinity {sorted(want)} refused ({type(e).__name__}: {e})")
    return notes


class StopSignal:
    """A one-shot stop flag that one background thread sleeps on between wake-ups.

    A raw lock, held from the start, that `set()` releases: `wait(timeout)` is a single C-level
    lock acquire with a timeout, so a wake-up costs the thread (and the GIL) almost no Python,
    unlike threading.Event.wait, which runs threading.Condition's Python code every time.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lock.acquire()
        self._set = False

    def set(self) -> None:
        if not self._set:
            self._set = True
            try:
                self._lock.release()
            except RuntimeError:  # a concurrent set() released it first
                pass

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float) -> bool:
        """Sleep up to `timeout` s; True (at once) when set."""
        if self._set:
            return True
        if self._lock.acquire(timeout=max(0.0, timeout)):
            self._lock.release()  # stay released: every later wait returns at once
            return True
        return self._set
