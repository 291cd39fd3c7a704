"""Watchdog: latched faults, judged once per cycle from what the loop saw (LinuxCNC style).

Causes: sensor timeout or a repeated (stale) sequence number, a pressure outside
[pressure_min, p_supply + pressure_margin], a piston outside its stroke, NaN or infinity in
the sample or the command, a driver error, and lateness (N consecutive late cycles, or one
cycle later than `late_max`). The first cause latches the fault; the loop then commands the
safe voltages in that same cycle and keeps reading and recording. `reset()` clears the latch
only when no cause has been present for `clear_cycles` consecutive cycles.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from hal.contract import SensorSample, SensorStatus, ValveCommand
from hal.model.params import ModelParams, Strict


class WatchdogConfig(Strict):
    stale_cycles: int = Field(3, ge=1, description="consecutive samples with a repeated sequence number")
    pressure_min: float = Field(0.5e5, ge=0, description="lowest plausible chamber pressure, Pa abs")
    pressure_margin: float = Field(0.5e5, ge=0, description="highest plausible pressure above supply, Pa")
    stroke_margin: float = Field(0.0, ge=0, description="allowed piston travel beyond +-L/2, m")
    late_after: float = Field(2.0e-4, gt=0, description="a cycle starting this much after its deadline is late, s")
    late_cycles: int = Field(25, ge=1, description="fault after this many consecutive late cycles")
    late_max: float = Field(5.0e-3, gt=0, description="fault on one cycle later than this, s")
    clear_cycles: int = Field(25, ge=1, description="a reset clears only after this many clean cycles")
    on_fault: Literal["stop", "hold"] = Field("stop", description="pneuctl run: stop after a fault (once "
                                              "stop_delay of it is recorded), or hold in FAULT until a reset")
    stop_delay: float = Field(0.5, ge=0, description="s of FAULT recorded before a run stops on a fault")


class Watchdog:
    def __init__(self, cfg: WatchdogConfig, P: ModelParams):
        self.cfg = cfg
        self.p_lo = cfg.pressure_min
        self.p_hi = P.P_sup + cfg.pressure_margin
        self.x_max = 0.5 * P.L + cfg.stroke_margin
        self.late_ns = int(cfg.late_after * 1e9)
        self.late_max_ns = int(cfg.late_max * 1e9)
        self.fault: str | None = None  # the latched cause, as a one-line text
        self.fault_count = 0
        self.new_fault = False  # True in the cycle a fault latched
        self._last_seq: int | None = None
        self._stale = 0
        self._late = 0
        self._clean = 0
        self.reset_pending = False
        self.current: str | None = None  # the cause seen in the last checked cycle

    def check(self, s: SensorSample | None, cmd: ValveCommand | None, lateness_ns: int,
              driver_error: str | None) -> str | None:
        """Judge this cycle; returns the cause found now (None when clean). Latches the first."""
        cause = driver_error and f"driver error: {driver_error}"
        if cause is None and s is not None:
            cause = self._sample(s)
        if cause is None and cmd is not None and not (math.isfinite(cmd.u1) and math.isfinite(cmd.u2)):
            cause = f"non-finite valve command u1={cmd.u1} u2={cmd.u2}"
        if lateness_ns > self.late_ns:
            self._late += 1
        else:
            self._late = 0
        if cause is None:
            if lateness_ns > self.late_max_ns:
                cause = f"cycle {lateness_ns / 1e6:.2f} ms late (limit {self.cfg.late_max * 1e3:g} ms)"
            elif self._late >= self.cfg.late_cycles:
                cause = f"{self._late} consecutive late cycles (limit {self.cfg.late_cycles})"
        self.new_fault = False
        self.current = cause
        if cause is not None:
            self._clean = 0
            self.reset_pending = False  # a reset is for a cause that is gone: it came back
            if self.fault is None:
                self.fault = cause
                self.fault_count += 1
                self.new_fault = True
        else:
            self._clean += 1
            if self.reset_pending and self.fault is not None and self._clean >= self.cfg.clear_cycles:
                self.fault = None
                self.reset_pending = False
        return cause

    def _sample(self, s: SensorSample) -> str | None:
        st = s.status
        if st & SensorStatus.TIMEOUT:
            return "sensor timeout"
        if st & SensorStatus.DRIVER_ERROR:
            return "driver reported an error in the sample"
        if (self._last_seq is not None and s.seq == self._last_seq) or st & SensorStatus.STALE:
            self._stale += 1
            if self._stale >= self.cfg.stale_cycles:
                return f"stale sensor data: sequence number {s.seq} repeated {self._stale} times"
        else:
            self._stale = 0
        self._last_seq = s.seq
        for name in ("p11", "p12", "p21", "p22"):
            p = getattr(s, name)
            if not math.isfinite(p):
                return f"{name} is {p}"
            if p < self.p_lo or p > self.p_hi:
                return (f"{name} = {p / 1e5:.3f} bar abs outside [{self.p_lo / 1e5:g}, {self.p_hi / 1e5:.3f}] bar")
        if st & SensorStatus.PRESSURE_INVALID:
            return "pressure channel reported invalid"
        for name in ("x1", "x2"):
            x = getattr(s, name)
            if not math.isfinite(x):
                return f"{name} is {x}"
            if abs(x) > self.x_max:
                return f"piston {name} = {x * 1e3:.2f} mm outside the stroke +-{self.x_max * 1e3:.1f} mm"
        if st & SensorStatus.ENCODER_INVALID:
            return "encoder channel reported invalid"
        return None

    def trip(self, cause: str) -> bool:
        """Latch a fault found outside check() (a failed write); True if it is a new one."""
        self.current = cause
        self._clean = 0
        self.reset_pending = False
        if self.fault is None:
            self.fault = cause
            self.fault_count += 1
            return True
        return False

    def request_reset(self) -> tuple[bool, str]:
        """Ask to clear the latch: refused while a cause is present; otherwise it clears once
        no cause has been seen for clear_cycles consecutive cycles."""
        if self.fault is None:
            return False, "reset: no fault latched"
        if self.current is not None:
            return False, f"reset refused: the cause is still present ({self.current})"
        self.reset_pending = True
        if self._clean >= self.cfg.clear_cycles:
            self.fault = None
            self.reset_pending = False
            return True, "reset: fault cleared"
        return True, f"reset: clears after {self.cfg.clear_cycles - self._clean} more clean cycles"
