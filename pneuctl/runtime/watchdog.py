"""Watchdog: latched faults, judged once per cycle from what the loop saw (LinuxCNC style).

The loop judges each sample *before* the control step (`check_sample`), so a bad sample
goes straight to the fault step and never reaches a filter or the energy tank; the command
the step produced is judged after it (`check_command`).

Causes: sensor timeout or a repeated (stale) sample index, a pressure outside
[pressure_min, p_supply + pressure_margin], a piston outside its stroke, the measured angle
outside the joint's soft limits (`soft limit`: they lie inside the end stops, so under
control no end stop is ever reached; pneuctl/control/limits.py), NaN or infinity in
the sample or the command, a driver fault, transient driver errors beyond the policy
(`transient_cycles` in a row, or `transient_max` within `transient_window`), lateness
(N consecutive late cycles, or one cycle later than `late_max`), the sensors' analytic
redundancy (pneuctl/runtime/plausibility.py: `encoder_consistency`, `encoder_rate`,
`pressure_stuck`, `pressure_direction`, each a cause text starting with its name), judged
on a sample that passed the checks before them, and an operator's emergency stop
(`estop()`: the cause "estop", latched by the next check_sample, so the safe voltages go out
in the cycle that takes the command). The first cause latches the fault; the loop then
commands the safe voltages in that same cycle and keeps reading and recording.
`request_reset()` clears the latch only when no cause has been present for `clear_cycles`
consecutive cycles; an estop is cleared by the same rule (its cause is gone once it has
latched: a reset clears it after `clear_cycles` clean cycles).

The pressure-direction check needs to know what the valves are doing: the loop reports
every command it wrote with `commanded(cmd)`, right after the write (the previous cycle's
command is what the valves held while the next sample was taken).

A clean cycle's check_sample is one compiled call (`sample_step`: the blocks below and the
detectors' of plausibility.py, inlined, over one numpy record; docs/design.md, "The compiled
watchdog"): a per-cycle cost of ~1 us instead of ~6 us in Python. Python formats a cause found
(from the code and values the step returns, into the text it always had) and latches it.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hal.contract import ALL_VALID, CHANNEL_BIT, SensorSample, SensorStatus, ValveCommand
from hal.model.params import ModelParams
from pneuctl.control.jit import block, cache_dir, cached, entry_point
from pneuctl.control.limits import JointLimits
from pneuctl.runtime import plausibility as pl
from pneuctl.runtime.plausibility import SensorChecks

# the watchdog's config section and the derivation of the detectors' limits (pure Python, no
# numba: the root config and check-config use them without the runtime)
from pneuctl.schema.plausibility import DEFAULT_PERIOD, SensorModel
from pneuctl.schema.watchdog import WatchdogConfig, plausibility_limits, sensor_model_of

if TYPE_CHECKING:
    from pneuctl.config import Config

ESTOP = "estop"  # the cause text of an operator's emergency stop (a prefix: the requester may follow)


# plain ints: constants of the compiled step (and `IntFlag & IntFlag` costs ~0.5 us in Python)
_STALE = int(SensorStatus.STALE)
_TIMEOUT = int(SensorStatus.TIMEOUT)
_DRIVER_ERROR = int(SensorStatus.DRIVER_ERROR)
_PRESSURE_INVALID = int(SensorStatus.PRESSURE_INVALID)
_ENCODER_INVALID = int(SensorStatus.ENCODER_INVALID)

# --- the plain checks and lateness, as blocks over the watchdog's state (the same pattern as
# the detectors', pneuctl/runtime/plausibility.py) -----------------------------------------------
# wn: integers and flags; wk: limits
HAVE_LAST, LAST_INDEX, STALE, LATE, STALE_CYCLES, LATE_NS, LATE_MAX_NS, LATE_CYCLES = range(8)
NWN = 8
P_LO, P_HI, X_MAX, SOFT, Q_LO, Q_HI, INV_2R = range(7)
NWK = 7

# cause codes (the detectors' are pl.RATE_X1 ...); a pressure's and a piston's + channel
TIMEOUT, DRIVER_ERROR, STALE_DATA, PRESSURE_INVALID, ENCODER_INVALID, SOFT_LIMIT, MARKED_INVALID = range(1, 8)
P_NAN, P_RANGE, X_NAN, X_STROKE = 8, 12, 16, 18
LATE_MAX, LATE_RUN = 31, 32
_PRESSURES = ("p11", "p12", "p21", "p22")
# what check_sample asks of the compiled step
JUDGE, FORGET, SKIP = 0, 1, 2  # a sample; no sample judged, no reference kept; only the clock


@block
def plain(wn, wk, status, index, valid, p11, p12, p21, p22, x1, x2):
    """Status, staleness, range and finiteness of the sample: the first cause code (0: none)."""
    if status & _TIMEOUT:
        return TIMEOUT
    if status & _DRIVER_ERROR:
        return DRIVER_ERROR
    if (wn[HAVE_LAST] != 0 and index == wn[LAST_INDEX]) or status & _STALE:
        wn[STALE] += 1
        if wn[STALE] >= wn[STALE_CYCLES]:
            return STALE_DATA
    else:
        wn[STALE] = 0
    wn[LAST_INDEX] = index
    wn[HAVE_LAST] = 1
    lo, hi = wk[P_LO], wk[P_HI]
    # one chained comparison per value in the common case (NaN fails it too); the loop
    # below finds which value failed and why, in the order the causes have always had
    if not (lo <= p11 <= hi and lo <= p12 <= hi and lo <= p21 <= hi and lo <= p22 <= hi):
        p = (p11, p12, p21, p22)
        for j in range(4):
            if not math.isfinite(p[j]):
                return P_NAN + j
            if p[j] < lo or p[j] > hi:
                return P_RANGE + j
    if status & _PRESSURE_INVALID:
        return PRESSURE_INVALID
    xm = wk[X_MAX]
    if not (-xm <= x1 <= xm and -xm <= x2 <= xm):
        xx = (x1, x2)
        for j in range(2):
            if not math.isfinite(xx[j]):
                return X_NAN + j
            if abs(xx[j]) > xm:
                return X_STROKE + j
    if status & _ENCODER_INVALID:
        return ENCODER_INVALID
    if wk[SOFT] != 0.0:
        q = (x2 - x1) * wk[INV_2R]  # (8)
        if q < wk[Q_LO] or q > wk[Q_HI]:
            return SOFT_LIMIT
    if valid != ALL_VALID:
        return MARKED_INVALID
    return 0


@block
def late_update(wn, lateness_ns):
    """Count late cycles: the lateness cause code (0: none)."""
    if lateness_ns > wn[LATE_NS]:
        wn[LATE] += 1
    else:
        wn[LATE] = 0
    if lateness_ns > wn[LATE_MAX_NS]:
        return LATE_MAX
    if wn[LATE] >= wn[LATE_CYCLES]:
        return LATE_RUN
    return 0


def sample(mem, mode, status, index, valid, p11, p12, p21, p22, x1, x2, lateness_ns, now_ns, u1, u2, armed):
    """One check_sample over the record `mem` (SensorChecks.mem): the spool model, the plain
    checks and the detectors (mode JUDGE) or only a restart of the histories (FORGET), the
    lateness; the first cause code (0: a clean cycle)."""
    m = mem[0]
    x, n, k = m["CX"], m["CN"], m["CK"]
    wn = m["WN"]
    pl.tick(x, n, k, m, now_ns, u1, u2)
    code = 0
    if mode == JUDGE:
        code = plain(wn, m["WK"], status, index, valid, p11, p12, p21, p22, x1, x2)
        if code != 0 or status & _STALE:
            pl.forget(x, n)  # a refused or repeated reading is never the reference of a later comparison
        else:
            code = pl.judge(x, n, k, m["RP"], m["RM"], m["OUT"], m["PV"], index, p11, p12, p21, p22, x1, x2, armed)
    elif mode == FORGET:
        pl.forget(x, n)  # a sample that was not judged is no reference either
    late = late_update(wn, lateness_ns)
    return code if code != 0 else late


# the compiled check: cached under a hash of every source it inlines (these two files, the
# control blocks' and the model's)
sample_step = cached(sample, cache_dir("watchdog", Path(__file__).resolve(), Path(pl.__file__).resolve()))


class Watchdog:
    def __init__(self, cfg: WatchdogConfig, P: ModelParams, period: float = DEFAULT_PERIOD,
                 sensors: SensorModel | None = None, soft_limits: tuple[float, float] | None = None):
        """`P`: the controller's model copy; `period`: the loop's cycle time; `sensors`: the
        sensor model the plausibility checks assume (default: `cfg.sensors` over the shipped
        sensors); `soft_limits`: the joint's soft angle limits (q_min, q_max), rad, which the
        measured angle must not leave (None: no soft-limit cause). `from_config` takes them
        all from a root config."""
        self.cfg = cfg
        self.q_soft = soft_limits if cfg.soft_limit else None
        self.inv_2r = 1.0 / (2.0 * P.r)
        self.checks = SensorChecks(plausibility_limits(cfg, P, period, sensors), P, period,
                                   floats={"WK": NWK}, ints={"WN": NWN})
        self.p_lo = cfg.pressure_min
        self.p_hi = P.P_sup + cfg.pressure_margin
        self.x_max = 0.5 * P.L + cfg.stroke_margin
        self.late_ns = int(cfg.late_after * 1e9)
        self.late_max_ns = int(cfg.late_max * 1e9)
        self.window_ns = int(cfg.transient_window * 1e9)
        m = self.checks.mem[0]
        self._wn, wk = m["WN"], m["WK"]
        self._wn[STALE_CYCLES], self._wn[LATE_NS] = cfg.stale_cycles, self.late_ns
        self._wn[LATE_MAX_NS], self._wn[LATE_CYCLES] = self.late_max_ns, cfg.late_cycles
        wk[P_LO], wk[P_HI], wk[X_MAX], wk[INV_2R] = self.p_lo, self.p_hi, self.x_max, self.inv_2r
        if self.q_soft is not None:
            wk[SOFT], (wk[Q_LO], wk[Q_HI]) = 1.0, self.q_soft
        self._clear_cycles = cfg.clear_cycles
        self.fault: str | None = None  # the latched cause, as a one-line text
        self.fault_count = 0
        self.new_fault = False  # True in the cycle a fault latched
        self._clean = 0
        self._transient_run = 0
        self._transient_times: deque[int] = deque()  # cycle start times (ns) of recent transient errors
        self.transient_total = 0
        self.reset_pending = False
        self.current: str | None = None  # the cause seen in the last checked cycle
        self._estop: str | None = None  # an operator's estop, judged by the next check_sample
        # compiled (or loaded from the cache) now, never inside the first cycle; called
        # without numba's dispatcher (pneuctl/control/jit.py, entry_point)
        self._step: Any = entry_point(sample_step, self.checks.mem, JUDGE, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                      0, 0, 0.0, 0.0, False)

    # the plain checks' and the lateness' counters, in the compiled step's state
    @property
    def _stale(self) -> int:
        return int(self._wn[STALE])

    @property
    def _late(self) -> int:
        return int(self._wn[LATE])

    @classmethod
    def from_config(cls, cfg: Config) -> Watchdog:
        """The watchdog of a run: the controller's model copy, the loop period, and the sensor
        model of `watchdog.sensors` over the driver's own (`sil.sensors`) over the shipped one."""
        lim = JointLimits.from_config(cfg)
        return cls(cfg.watchdog, cfg.controller_model, cfg.loop.period, sensor_model_of(cfg), (lim.q_min, lim.q_max))

    def check(self, s: SensorSample | None, cmd: ValveCommand | None, lateness_ns: int,
              driver_error: str | None) -> str | None:
        """One whole cycle as the loop runs it: `check_sample`, then `check_command`, then (for
        a clean command) `commanded`. The cause found this cycle (None when clean)."""
        cause = self.check_sample(s, lateness_ns, driver_error)
        if cause is None and cmd is not None:
            cause = self.check_command(cmd)
            if cause is None:
                self.commanded(cmd)
        return cause

    def commanded(self, cmd: ValveCommand) -> None:
        """The command just written: the valves hold it until the next write. The loop calls
        this after every successful write (the pressure-direction check models the spool from
        these commands and stays off until the first one arrives)."""
        self.checks.commanded(cmd.u1, cmd.u2)

    def check_sample(self, s: SensorSample | None, lateness_ns: int, driver_error: str | None = None,
                     transient: str | None = None, now_ns: int = 0) -> str | None:
        """Judge this cycle's sample, before the control step; returns the cause found now (None
        when clean) and latches the first. `driver_error`: a driver fault this cycle (latches);
        `transient`: a transient driver error this cycle (latches by the policy; the sample is
        then the previous one and is not judged again); `now_ns`: the cycle's time, for the
        transient window and the spool model. A pending estop is this cycle's cause, before
        anything else."""
        if s is None or driver_error is not None or transient is not None or self._estop is not None:
            return self._check_rare(s, lateness_ns, driver_error, transient, now_ns)
        # the common cycle: one compiled call, and Python only to format and latch a cause
        c = self.checks
        code = self._step(c.mem, JUDGE, s.status, s.index, s.valid, s.p11, s.p12, s.p21, s.p22, s.x1, s.x2,
                          lateness_ns, now_ns, c.u1, c.u2, c.armed)
        return self.judged(code, s, lateness_ns)

    @property
    def ready(self) -> bool:
        """No fault latched and no estop pending: a cycle whose read went well is judged by
        the compiled step alone (check_sample's common path, or the loop's JudgedStep)."""
        return self.fault is None and self._estop is None

    def judged(self, code: int, s: SensorSample, lateness_ns: int) -> str | None:
        """After the compiled step judged sample s in mode JUDGE (returning `code`): the cause
        text latched when there is one, else the counters of a clean cycle. check_sample's
        common path and the loop's JudgedStep end here."""
        self._transient_run = 0
        if code:
            return self._judge(self._text(code, s, lateness_ns))
        self.new_fault = False
        self.current = None
        self._clean += 1
        if self.reset_pending and self.fault is not None and self._clean >= self._clear_cycles:
            self.fault = None
            self.reset_pending = False
        return None

    def _check_rare(self, s: SensorSample | None, lateness_ns: int, driver_error: str | None,
                    transient: str | None, now_ns: int) -> str | None:
        """check_sample with an estop, a driver error, a transient error or no sample."""
        if self._estop is not None:
            cause, self._estop = self._estop, None
            self._call(FORGET, None, lateness_ns, now_ns)
            return self._judge(cause)
        cause = driver_error and f"driver error: {driver_error}"
        if cause is None and transient is not None:
            cause = self._transient(transient, now_ns)
            if cause is None:
                self._call(SKIP, None, lateness_ns, now_ns)
                self.new_fault = False
                self.current = None
                self._clean = 0  # not a clean cycle: no new sample was judged
                return None
        else:
            self._transient_run = 0
        if cause is None and s is not None:
            mode = JUDGE
        elif cause is not None:
            mode = FORGET
        else:
            mode = SKIP
        code = self._call(mode, s, lateness_ns, now_ns)
        if cause is None:
            cause = self._text(code, s, lateness_ns)
        return self._judge(cause)

    def _call(self, mode: int, s: SensorSample | None, lateness_ns: int, now_ns: int) -> int:
        c = self.checks
        if s is None:
            return int(self._step(c.mem, mode, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, lateness_ns, now_ns,
                                  c.u1, c.u2, c.armed))
        return int(self._step(c.mem, mode, s.status, s.index, s.valid, s.p11, s.p12, s.p21, s.p22, s.x1, s.x2,
                              lateness_ns, now_ns, c.u1, c.u2, c.armed))

    def _text(self, code: int, s: SensorSample | None, lateness_ns: int) -> str | None:
        """The cause text of a code of the compiled step, from the sample and the state it left."""
        if code == 0:
            return None
        if code == LATE_MAX:
            return f"cycle {lateness_ns / 1e6:.2f} ms late (limit {self.cfg.late_max * 1e3:g} ms)"
        if code == LATE_RUN:
            return f"{self._late} consecutive late cycles (limit {self.cfg.late_cycles})"
        if code >= pl.RATE_X1:
            return self.checks.cause_text(code)
        assert s is not None
        if code == TIMEOUT:
            return "sensor timeout"
        if code == DRIVER_ERROR:
            return "driver reported an error in the sample"
        if code == STALE_DATA:
            return f"stale sensor data: sample index {s.index} repeated {self._stale} times"
        if P_NAN <= code < P_RANGE:
            name = _PRESSURES[code - P_NAN]
            return f"{name} is {getattr(s, name)}"
        if P_RANGE <= code < X_NAN:
            name = _PRESSURES[code - P_RANGE]
            p, lo, hi = getattr(s, name), self.p_lo, self.p_hi
            return f"{name} = {p / 1e5:.3f} bar abs outside [{lo / 1e5:g}, {hi / 1e5:.3f}] bar"
        if code == PRESSURE_INVALID:
            return "pressure channel reported invalid"
        if X_NAN <= code < X_STROKE:
            name = ("x1", "x2")[code - X_NAN]
            return f"{name} is {getattr(s, name)}"
        if X_STROKE <= code < X_STROKE + 2:
            name = ("x1", "x2")[code - X_STROKE]
            return f"piston {name} = {getattr(s, name) * 1e3:.2f} mm outside the stroke +-{self.x_max * 1e3:.1f} mm"
        if code == ENCODER_INVALID:
            return "encoder channel reported invalid"
        if code == SOFT_LIMIT:
            assert self.q_soft is not None
            q = (s.x2 - s.x1) * self.inv_2r  # (8)
            lo, hi = self.q_soft
            return (f"soft limit: q = {q:.4f} rad outside [{lo:g}, {hi:g}] rad (limits.angle_margin inside "
                    f"the end stops)")
        assert code == MARKED_INVALID, code
        bad = [n for n, bit in CHANNEL_BIT.items() if not s.valid & bit]
        return f"driver marked {', '.join(bad)} invalid"

    def check_command(self, cmd: ValveCommand) -> str | None:
        """Judge the command the control step produced (after check_sample in the same cycle)."""
        if cmd.u1 - cmd.u1 == 0.0 and cmd.u2 - cmd.u2 == 0.0:  # False for NaN and +-inf
            return None
        cause = f"non-finite valve command u1={cmd.u1} u2={cmd.u2}"
        self.trip(cause)
        return cause

    def _transient(self, what: str, now_ns: int) -> str | None:
        self.transient_total += 1
        self._transient_run += 1
        times = self._transient_times
        times.append(now_ns)
        while times and now_ns - times[0] >= self.window_ns:
            times.popleft()
        c = self.cfg
        if self._transient_run >= c.transient_cycles:
            return f"{self._transient_run} consecutive transient driver errors (limit {c.transient_cycles}; " \
                   f"last: {what})"
        if len(times) >= c.transient_max:
            return f"{len(times)} transient driver errors within {c.transient_window:g} s (limit " \
                   f"{c.transient_max}; last: {what})"
        return None

    def _judge(self, cause: str | None) -> str | None:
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
            if self.reset_pending and self.fault is not None and self._clean >= self._clear_cycles:
                self.fault = None
                self.reset_pending = False
        return cause

    def trip(self, cause: str) -> bool:
        """Latch a fault found outside check_sample() (a failed write, a non-finite command);
        True if it is a new one."""
        self.current = cause
        self._clean = 0
        self.reset_pending = False
        if self.fault is None:
            self.fault = cause
            self.fault_count += 1
            self.new_fault = True
            return True
        return False

    def transient_error(self, what: str, now_ns: int) -> bool:
        """A transient error outside the read (a failed write): counted by the same policy;
        True if it latched a new fault."""
        cause = self._transient(what, now_ns)
        return cause is not None and self.trip(cause)

    def estop(self, who: str = "") -> None:
        """An operator's emergency stop: the next check_sample latches the cause "estop" (the
        loop calls this at the cycle boundary, before it judges that cycle's sample)."""
        self._estop = ESTOP + (f" ({who})" if who else "")

    @property
    def estopped(self) -> bool:
        """The latched fault is an operator's estop (the loop holds it until a reset or a stop,
        whatever `on_fault` says: the operator who pressed it is there to decide)."""
        return self.fault is not None and self.fault.startswith(ESTOP)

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
