"""Loop clocks: absolute deadlines, sleep-then-spin, overrun skipping; lockstep; driver-paced.

The real-time clock never sleeps a period; it sleeps until shortly before the absolute
deadline t0 + k Ts (monotonic clock) and spins the rest (DESIGN.md 7: time.sleep wakes up
tens of microseconds late at best). A cycle that cannot start before the *next* deadline
has overrun: the clock skips forward to the first deadline still in the future (no burst
of catch-up cycles) and reports how many cycles were missed.
"""

from __future__ import annotations

import time


class RealtimeClock:
    """Absolute deadlines t0 + k Ts on the monotonic clock, sleep-then-spin, overrun skipping.

    `wait(k)` blocks until the deadline of cycle k, or, when that deadline is already gone
    by more than one period, until the first future deadline j > k; it returns the cycle
    index that starts now and sets `missed` (j - k), `latency_ns` (now - the deadline it
    waited for) and `lateness_ns` (now - the deadline of cycle k: what the watchdog judges).
    """

    realtime = True

    def __init__(self, period: float, spin_time: float = 2.0e-4):
        self.Ts_ns = int(round(period * 1e9))
        self.spin_ns = int(spin_time * 1e9)
        self.t0 = 0
        self.missed = 0
        self.latency_ns = 0
        self.lateness_ns = 0
        self.total_missed = 0

    def start(self) -> None:
        # the first deadline is one period from now: the set-up before it is not a cycle
        self.t0 = time.monotonic_ns() + self.Ts_ns

    def deadline(self, k: int) -> int:
        return self.t0 + k * self.Ts_ns

    def wait(self, k: int) -> int:
        now = time.monotonic_ns
        d = d_k = self.t0 + k * self.Ts_ns
        t = now()
        missed = 0
        if t >= d + self.Ts_ns:  # past the next deadline as well: this cycle's slot is gone
            j = (t - self.t0) // self.Ts_ns + 1
            missed = j - k
            k = j
            d = self.t0 + k * self.Ts_ns
        rest = d - t
        if rest > self.spin_ns:
            time.sleep((rest - self.spin_ns) / 1e9)
        while True:
            t = now()
            if t >= d:
                break
        self.latency_ns = t - d
        self.lateness_ns = t - d_k
        self.missed = missed
        self.total_missed += missed
        return k


class LockstepClock:
    """No waiting: the next cycle starts when the previous one is done (simulated time)."""

    realtime = False
    missed = 0
    latency_ns = 0
    lateness_ns = 0
    total_missed = 0

    def start(self) -> None:
        pass

    def wait(self, k: int) -> int:
        return k


class DriverPacedClock(LockstepClock):
    """The driver's read() blocks on its hardware sample clock: the loop does not sleep."""

    realtime = True
