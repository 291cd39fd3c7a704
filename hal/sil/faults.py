"""Fault injection in the SIL driver: what a broken sensor, bus or driver looks like to the loop.

Kinds (each from `at` seconds of simulated time for `duration` seconds; 0 = one sample,
omitted = until the end):
    drop          the channel reads 0 and its status bit says invalid (open wire)
    freeze        the channel holds the value it had when the fault started (stuck sensor)
    spike         `value` is added to the channel (pressure spike, encoder glitch)
    nan           the channel reads NaN and no status bit says so (a broken conversion or
                  division in a driver): only a check of the value itself can catch it
    stale         the driver returns the previous sample again, sample index included
    timeout       the sample arrives flagged as timed out
    driver_error  read() raises DriverError (a fault: it latches)
    transient_error  read() raises TransientDriverError (counted; latches by the watchdog's policy)
    stall         read() hangs for `duration` seconds, once (a hung I/O call): in real time it
                  blocks that long; in lockstep the plant runs on for that long with the held
                  voltages and the loop misses those cycles, in simulated time (deterministic)
"""

from __future__ import annotations

import math
import time
from typing import Annotated, Literal

from pydantic import Field, model_validator

from hal.contract import CHANNEL_BIT, DriverError, SensorSample, SensorStatus, TransientDriverError
from hal.model.params import Strict, plausible, unbounded

_LONGER = "longer than any run (115 days)"
_TO_THE_END = unbounded("a fault lasting past the run's end lasts to its end, as one left out does; a stall's is "
                        "at most MAX_STALL (checked below)")

MAX_STALL = 60.0  # s of wall clock a stall fault may block read()

Channel = Literal["p11", "p12", "p21", "p22", "x1", "x2"]
_BIT = {"p11": SensorStatus.PRESSURE_INVALID, "p12": SensorStatus.PRESSURE_INVALID,
        "p21": SensorStatus.PRESSURE_INVALID, "p22": SensorStatus.PRESSURE_INVALID,
        "x1": SensorStatus.ENCODER_INVALID, "x2": SensorStatus.ENCODER_INVALID}


class FaultEvent(Strict):
    at: Annotated[float, plausible(None, 1.0e7, _LONGER)] = Field(
        ge=0, description="start, s of simulated time")
    kind: Literal["drop", "freeze", "spike", "nan", "stale", "timeout", "driver_error", "transient_error", "stall"]
    channel: Channel | None = Field(None, description="sensor channel for drop, freeze, spike, nan")
    duration: Annotated[float | None, _TO_THE_END] = Field(
        None, ge=0, description="s; 0 = one sample; omitted = to the end "
                                   "(stall: how long read() hangs)")
    value: Annotated[float, plausible(-1.0e7, 1.0e7, "100 bar, beyond what any channel reads")] = Field(
        0.0, description="spike: added to the channel (Pa or m)")

    @model_validator(mode="after")
    def _needs(self):
        if self.kind in ("drop", "freeze", "spike", "nan") and self.channel is None:
            raise ValueError(f"a {self.kind} fault needs a channel (p11, p12, p21, p22, x1, x2)")
        if self.kind == "stall" and not self.duration:
            raise ValueError("a stall fault needs a duration > 0 (seconds the read blocks)")
        if self.kind == "stall" and self.duration > MAX_STALL:
            raise ValueError(f"a stall blocks read() for at most {MAX_STALL:g} s (got {self.duration:g}); "
                             f"a driver that stops answering for good is a driver_error")
        return self


class FaultInjector:
    def __init__(self, events: list[FaultEvent]):
        self.events = sorted(events, key=lambda e: e.at)
        self._frozen: dict[int, float] = {}
        self._stalled: set[int] = set()
        self.simulate_stalls = False  # lockstep: report a stall in pending_stall instead of sleeping
        self.pending_stall = 0.0  # s of a stall the driver must simulate (consumed by the driver)
        self._fired_once: set[int] = set()
        self.prev = SensorSample()
        # When no event can act (before the first starts; after every timed one ended and
        # every one-shot fired) a sample passes untouched without the per-event checks:
        # most of a run's samples. The bounds are the same expressions _active compares with.
        self._start = self.events[0].at - 1e-12 if self.events else math.inf
        self._n_once = sum(1 for e in self.events if e.kind == "stall" or e.duration == 0)
        self._end = max((math.inf if e.duration is None else e.at + e.duration - 1e-12
                         for e in self.events if not (e.kind == "stall" or e.duration == 0)), default=-math.inf)
        self._keep_prev = any(e.kind == "stale" for e in self.events)  # prev is only for `stale`

    def _active(self, i: int, e: FaultEvent, t: float) -> bool:
        if t < e.at - 1e-12:
            return False
        if e.duration is None or e.kind == "stall":
            return True
        if e.duration == 0:
            if i in self._fired_once:
                return False
            self._fired_once.add(i)
            return True
        return t < e.at + e.duration - 1e-12

    def apply(self, s: SensorSample, t: float) -> SensorSample:
        """Change sample `s` (in place) by the faults active at simulated time t."""
        if t < self._start or (t >= self._end and len(self._fired_once) + len(self._stalled) == self._n_once):
            if self._keep_prev:
                s.copy_into(self.prev)
            return s
        for i, e in enumerate(self.events):
            if not self._active(i, e, t):
                continue
            k = e.kind
            ch = e.channel or ""  # the schema requires a channel for the kinds that use one
            if k == "stall":
                if i not in self._stalled:
                    self._stalled.add(i)
                    if self.simulate_stalls:
                        self.pending_stall += e.duration or 0.0
                    else:
                        time.sleep(e.duration or 0.0)
            elif k == "driver_error":
                raise DriverError(f"injected driver error at t = {t:.4f} s")
            elif k == "transient_error":
                raise TransientDriverError(f"injected transient driver error at t = {t:.4f} s")
            elif k == "stale":
                self.prev.copy_into(s)
            elif k == "timeout":
                s.status |= SensorStatus.TIMEOUT
            elif k == "drop":
                setattr(s, ch, 0.0)
                s.status |= _BIT[ch]
                s.valid &= ~CHANNEL_BIT[ch]
            elif k == "freeze":
                if i not in self._frozen:
                    self._frozen[i] = getattr(s, ch)
                setattr(s, ch, self._frozen[i])
            elif k == "spike":
                setattr(s, ch, getattr(s, ch) + e.value)
            elif k == "nan":
                setattr(s, ch, math.nan)  # status untouched: the value is the only evidence
        if self._keep_prev:
            s.copy_into(self.prev)  # no allocation per cycle
        return s
