"""Loop clocks: absolute deadlines, sleep-then-spin, overrun skipping; lockstep; driver-paced.

Every clock answers the same questions for the loop: which cycle starts now (`wait`), when
it was due and when it really started (`deadline(k)`, `start_ns`), how many cycles were
skipped before it (`missed`) and how late it is (`latency_ns`, `lateness_ns`, what the
watchdog's lateness rules judge). A driver-paced clock learns the last three only from the
sample (`after_read`), because there the hardware's sample clock, not the host, sets the
pace.

The real-time clock never sleeps a period; it sleeps until shortly before the absolute
deadline t0 + k Ts (monotonic clock) and spins the rest: time.sleep wakes up tens of
microseconds late at best (docs/design.md, "Timing on our machines"). A cycle that cannot
start before the *next* deadline has overrun: the clock skips forward to the first deadline
still in the future (no burst of catch-up cycles) and reports how many cycles were missed.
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
        self.start_ns = 0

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
        self.start_ns = t
        self.latency_ns = t - d
        self.lateness_ns = t - d_k
        self.missed = missed
        self.total_missed += missed
        return k

    def after_read(self, s: object, k: int) -> int:
        return k


class LockstepClock:
    """No waiting: the next cycle starts when the previous one is done, on simulated time
    (cycle k is due and starts at k Ts).

    With a driver on the simulated timebase (`follow_samples`), the sample's own time can
    say that the read returned later: a simulated hang. The cycle then continues in the slot
    the sample belongs to, the slots in between are missed, and the lateness is how far the
    sample is past cycle k's deadline: lateness handling is deterministic and testable in
    lockstep."""

    realtime = False

    def __init__(self, period: float, follow_samples: bool = False):
        self.Ts_ns = int(round(period * 1e9))
        self.follow = follow_samples
        self.start_ns = 0
        self.missed = 0
        self.latency_ns = 0
        self.lateness_ns = 0
        self.total_missed = 0

    def start(self) -> None:
        pass

    def deadline(self, k: int) -> int:
        return k * self.Ts_ns

    def wait(self, k: int) -> int:
        self.start_ns = k * self.Ts_ns
        return k

    def after_read(self, s, k: int) -> int:
        late = s.t_ns - k * self.Ts_ns if self.follow else 0
        if late < self.Ts_ns:
            self.missed = self.lateness_ns = self.latency_ns = 0
            return k
        j = s.t_ns // self.Ts_ns
        self.missed = j - k
        self.total_missed += j - k
        self.lateness_ns = late
        self.latency_ns = s.t_ns - j * self.Ts_ns
        return j


class DriverPacedClock:
    """The driver's read() blocks on its hardware sample clock: the loop does not sleep, and
    cycle index, missed cycles and lateness come from the sample.

    The loop index of a sample is its hardware index minus that of the first sample (so a
    jump of the index is a run of missed cycles). Its lateness is how much later than the
    quickest sample it reached the host, relative to its acquisition time:
    (host_ns - t_ns) - min over samples of (host_ns - t_ns). A sample can never arrive
    before it was acquired, so the smallest offset seen is the best estimate of the fixed
    transport delay plus the offset between the device's clock and the host's; anything
    above it is time the loop lost. The two clocks drift apart (crystals: tens of ppm), so
    the minimum is allowed to creep up by `max_drift` (default 100 ppm, 40 ns per 0.4 ms
    cycle) unless a lower offset renews it: a drift below that bound never shows as lateness.
    """

    realtime = True

    def __init__(self, period: float, max_drift: float = 100e-6):
        self.Ts_ns = int(round(period * 1e9))
        self.creep_ns = int(round(self.Ts_ns * max_drift))
        self.missed = 0
        self.latency_ns = 0
        self.lateness_ns = 0
        self.total_missed = 0
        self.start_ns = 0
        self._index0: int | None = None
        self._min_offset = 0
        self._host0 = 0

    def start(self) -> None:
        self._index0 = None

    def deadline(self, k: int) -> int:
        """When sample k is expected on the host (0 before the first sample: unknown)."""
        return self._host0 + k * self.Ts_ns if self._index0 is not None else 0

    def wait(self, k: int) -> int:
        self.start_ns = time.monotonic_ns()
        return k

    def after_read(self, s, k: int) -> int:
        """The cycle index of sample `s` (k, or more when samples were skipped)."""
        offset = s.host_ns - s.t_ns
        if self._index0 is None:
            self._index0 = s.index - k
            self._min_offset = offset
            self._host0 = s.host_ns - k * self.Ts_ns
        j = s.index - self._index0
        missed = j - k if j > k else 0
        k += missed
        m = self._min_offset + self.creep_ns
        self._min_offset = m = offset if offset < m else m
        self.lateness_ns = self.latency_ns = offset - m
        self.missed = missed
        self.total_missed += missed
        return k
