"""Background threads beside the real-time loop: normal scheduling for them, a short GIL switch interval for the loop.

Scheduling. On Linux a thread inherits its creator's scheduling policy and CPU affinity. A
recorder thread started after the loop thread took SCHED_FIFO would itself run SCHED_FIFO at
the loop's priority and compete with it; `normal_priority()`, called first thing in each
background thread, puts that thread (only it: Linux applies these calls per thread) back to
SCHED_OTHER and, when asked, onto other CPUs.

The GIL. A background Python thread that wants the GIL while the loop holds it (the loop
spins in Python before each deadline) waits one switch interval, then forces the loop to hand
the GIL over; the loop then waits until that thread blocks (a write, a sleep: both release the
GIL) or uses up its own switch interval. With CPython's default interval of 5 ms
(DESIGN.md 7) one busy stretch of a background thread can stall the loop by up to 5 ms; with
a short interval the loop gets the GIL back within about that interval (plus the longest C call
of the other thread that does not release the GIL). `switch_interval()` lowers it while the
loop runs. The recorder threads keep their pure-Python work per wake-up small anyway (a few
attribute reads, one or two slices, one write per contiguous span), so they rarely need more
than one short turn. A shorter interval costs nothing while only one thread is runnable (the
interval is only consulted when another thread waits for the GIL).
"""

from __future__ import annotations

import os
import sys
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


def normal_priority(cpus: Iterable[int] | None = None) -> list[str]:
    """Make the calling thread SCHED_OTHER (if it inherited a real-time policy) and, if given, pin it to `cpus`.

    Returns one line per change made or refused (for the caller to report); never raises.
    """
    notes: list[str] = []
    try:
        policy = os.sched_getscheduler(0)
        if policy in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            notes.append(f"inherited {'SCHED_FIFO' if policy == os.SCHED_FIFO else 'SCHED_RR'}, set to SCHED_OTHER")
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
