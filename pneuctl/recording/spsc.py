"""Hand-off from the real-time loop thread to one background thread, without locks or waits.

Both structures are single-producer / single-consumer: the loop thread puts, one writer
thread takes. Neither side ever waits for the other; a full structure drops what is put and
counts it.

`RowRing`: a preallocated numpy structured array of telemetry rows, used as a ring.

    producer (loop)                          consumer (writer thread)
    h = head; if h - tail >= capacity: drop  h = head                 (one read)
    rows[h % capacity] = row   (1) write     write rows[tail:h] to the file (2) read
    head = h + 1               (3) publish   tail = h                 (4) release

Why this is safe under the GIL (CPython with the GIL; see `require_gil`):
- Every counter has exactly one writing thread (head and `dropped`: the producer; tail: the
  consumer), so no `+=` can lose an update, and the other thread only reads it. Reading or
  storing an attribute is one bytecode under the GIL: a reader sees the old or the new int,
  never a torn value.
- (1) happens before (3) in the producer's program order, and handing the GIL from one thread
  to another is a full memory barrier (a mutex release/acquire), so a consumer that sees the
  new head (3) also sees the row bytes (1). The row copy (1) is one numpy C call that does not
  release the GIL; even if it did, the consumer never reads a slot at or above the head it read.
- The consumer reads slots [tail, h) in (2), possibly with the GIL released (the file write
  copies straight from the ring's memory). The producer only writes slots [head, tail +
  capacity), which never overlap [tail, h) because the consumer moves tail (4) only after (2)
  has returned. A stale tail seen by the producer only makes it drop early, never overwrite.
- The producer never takes a lock and never waits; a full ring costs one comparison and one
  counter increment.

Without the GIL (free-threaded CPython, 3.13t) the argument about (1) before (3) does not
hold (no barrier); `require_gil()` refuses to run there.

`BoundedQueue`: a collections.deque with a capacity. deque.append and deque.popleft are
atomic under the GIL (one C call each); only the producer appends and counts drops, only the
consumer pops. `len()` seen by the producer can only be too high (the consumer may pop
concurrently), so the capacity is never exceeded.
"""

from __future__ import annotations

import sys
from collections import deque
from typing import Any

import numpy as np

from pneuctl.recording.telemetry import RowPacker


def require_gil() -> None:
    """Raise on an interpreter without the GIL: the hand-off below depends on it (module docstring)."""
    gil_enabled = getattr(sys, "_is_gil_enabled", None)
    if gil_enabled is not None and not gil_enabled():
        raise RuntimeError("pneuctl.recording.spsc needs CPython with the GIL (the ring's publish order "
                           "relies on it); this interpreter runs without it")


class RowRing:
    """Preallocated ring of `capacity` rows of `dtype`; one producer thread, one consumer thread."""

    def __init__(self, dtype: np.dtype, capacity: int):
        if capacity < 1:
            raise ValueError(f"ring capacity must be >= 1 row, got {capacity}")
        require_gil()
        self.capacity = int(capacity)
        self.rows = np.empty(self.capacity, dtype=dtype)
        self.rows.view(np.uint8)[:] = 0  # touch every page now, so the loop takes no page fault on a first write
        self._put = RowPacker(self.rows).put
        self.head = 0  # rows published (producer only)
        self.tail = 0  # rows released (consumer only)
        self.dropped = 0  # rows refused because the ring was full (producer only)

    # -- producer (the loop thread) --------------------------------------------------------

    def put(self, row: tuple) -> bool:
        """Copy `row` into the next slot and publish it; False (dropped, counted) when full. Never waits."""
        head = self.head
        if head - self.tail >= self.capacity:
            self.dropped += 1
            return False
        self._put(head % self.capacity, row)  # (1) write the slot ...
        self.head = head + 1  # (3) ... then publish it
        return True

    # -- consumer (the writer thread) ------------------------------------------------------

    def pending(self) -> tuple[int, tuple[np.ndarray, ...]]:
        """(head, spans): the published rows not yet released, as one or two contiguous views.

        The views alias the ring: use them, then `release(head)`; not before.
        """
        head = self.head  # one read of the published counter
        tail = self.tail
        n = head - tail
        if n == 0:
            return head, ()
        a = tail % self.capacity
        first = min(n, self.capacity - a)
        if first == n:
            return head, (self.rows[a:a + n],)
        return head, (self.rows[a:], self.rows[:n - first])

    def release(self, head: int) -> None:
        """The slots below `head` (from `pending`) are done with: the producer may reuse them."""
        self.tail = head  # (4)

    @property
    def used(self) -> int:
        return self.head - self.tail


class BoundedQueue:
    """A FIFO of at most `capacity` items; one producer thread puts, one consumer thread takes."""

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"queue capacity must be >= 1, got {capacity}")
        require_gil()
        self.capacity = int(capacity)
        self._q: deque[Any] = deque()
        self.dropped = 0  # items refused because the queue was full (producer only)

    def put(self, item: Any) -> bool:
        """Append `item`; False (dropped, counted) when full. Never waits."""
        if len(self._q) >= self.capacity:
            self.dropped += 1
            return False
        self._q.append(item)
        return True

    def take(self) -> Any:
        """The oldest item; IndexError when empty (consumer only)."""
        return self._q.popleft()

    def __len__(self) -> int:
        return len(self._q)
