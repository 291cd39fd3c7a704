"""Watchdog: latched faults, judged once per cycle from what the loop saw (LinuxCNC style).

Every cycle the loop's one compiled step (pneuctl/runtime/step.py) calls `judge` below first:
the sample is judged *before* the control step, so a bad sample goes straight to the fault
step and never reaches a filter or the energy tank; the command the step produced is judged
after it (a non-finite one latches `COMMAND_NONFINITE`).

Causes (each declared once, with its text and what clears it, in pneuctl/runtime/causes.py):
sensor timeout or a repeated (stale) sample index, a pressure outside [pressure_min,
p_supply + pressure_margin], a piston outside its stroke, the measured angle outside the
joint's soft limits (they lie inside the end stops, so under control no end stop is ever
reached; pneuctl/control/limits.py), NaN or infinity in the sample or the command, a driver
fault, transient driver errors beyond the policy (`transient_cycles` in a row, or
`transient_max` within `transient_window`), lateness (N consecutive late cycles, or one
cycle later than `late_max`), the sensors' analytic redundancy
(pneuctl/runtime/plausibility.py: `encoder_consistency`, `encoder_rate`, `pressure_stuck`,
`pressure_direction`), judged on a sample that passed the checks before them, and an
operator's emergency stop (`estop()`: latched by the next cycle's step, so the safe voltages
go out in the cycle that takes the command).

The first cause latches the fault (`settle`); the loop then commands the safe voltages in
that same cycle and keeps reading and recording. A reset (`request_reset`) is refused while
a cause is present; accepted, it clears the latch once no cause has been seen for
`clear_cycles` consecutive cycles. That rule, the latch and the transient policy are written
once, as blocks over the watchdog's record, compiled into the step and called from Python for
what happens outside it (a failed write, a reset at the cycle boundary).

The pressure-direction check needs to know what the valves are doing: the step learns every
command the loop wrote (the previous cycle's command is what the valves held while the next
sample was taken); until the first one the checks that need it stay off.

Python only turns codes into texts (from the values the step left in the record) and keeps
the latched fault's text for the loop, the status and the events.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hal.contract import ALL_VALID, SensorSample, SensorStatus, ValveCommand
from hal.model.params import ModelParams
from pneuctl.control.jit import block, cache_dir, cached, entry_point
from pneuctl.control.layout import FLAG, Slots, length
from pneuctl.control.limits import JointLimits
from pneuctl.runtime import causes
from pneuctl.runtime import plausibility as pl
from pneuctl.runtime.causes import Cause
from pneuctl.runtime.plausibility import SensorChecks

# the watchdog's config section and the derivation of the detectors' limits (pure Python, no
# numba: the root config and check-config use them without the runtime)
from pneuctl.schema.plausibility import DEFAULT_PERIOD, SensorModel
from pneuctl.schema.watchdog import MAX_TRANSIENT, WatchdogConfig, plausibility_limits, sensor_model_of

if TYPE_CHECKING:
    from pneuctl.config import Config

ESTOP_TEXT = "estop"  # the cause text of an operator's emergency stop (the requester may follow)


# plain ints: constants of the compiled step (and `IntFlag & IntFlag` is slow in Python)
_STALE = int(SensorStatus.STALE)
_TIMEOUT = int(SensorStatus.TIMEOUT)
_DRIVER_ERROR = int(SensorStatus.DRIVER_ERROR)
_PRESSURE_INVALID = int(SensorStatus.PRESSURE_INVALID)
_ENCODER_INVALID = int(SensorStatus.ENCODER_INVALID)

class WN(Slots):
    """The watchdog's integers and flags (its limits among them, as numbers of cycles or ns)."""

    HAVE_LAST = FLAG, "LAST_INDEX holds a sample index"
    LAST_INDEX = "", "the last sample's index"
    STALE = "", "repeated sample indices in a row"
    LATE = "", "late cycles in a row"
    STALE_CYCLES = "", "limit: stale samples in a row that are a fault"
    LATE_NS = "ns", "limit: a cycle this late is late"
    LATE_MAX_NS = "ns", "limit: one cycle this late is a fault"
    LATE_CYCLES = "", "limit: late cycles in a row that are a fault"
    LATCHED = FLAG, "a fault is latched"
    FAULT = "", "the latched cause (pneuctl/runtime/causes.py)"
    CURRENT = "", "the cause seen in the last judged cycle (0: none)"
    CLEAN = "", "cycles in a row without a cause"
    RESET_PENDING = FLAG, "an accepted reset waits for CLEAR_CYCLES clean cycles"
    CLEAR_CYCLES = "", "limit: clean cycles a reset needs"
    FAULT_COUNT = "", "faults latched since the start"
    TRANSIENT_RUN = "", "cycles in a row with a transient driver error"
    TRANSIENT_TOTAL = "", "transient driver errors since the start"
    TRANSIENT_CYCLES = "", "limit: transient errors in a row that are a fault"
    TRANSIENT_MAX = "", "limit: transient errors within the window that are a fault"
    WINDOW_NS = "ns", "the window of TRANSIENT_MAX"
    T_HEAD = "", "the ring of transient error times: its oldest entry"
    T_COUNT = "", "the ring of transient error times: how many it holds"


class WK(Slots):
    """The watchdog's limits in SI units, and the command the loop will report."""

    P_LO = "Pa", "lowest plausible chamber pressure"
    P_HI = "Pa", "highest plausible chamber pressure"
    X_MAX = "m", "largest plausible |piston position|"
    SOFT = FLAG, "the soft angle limits are checked"
    Q_LO = "rad", "lower soft angle limit"
    Q_HI = "rad", "upper soft angle limit"
    INV_2R = "1/m", "1 / (2 r): the angle from the pistons (8)"
    U1_NEXT = "V", "the command of valve 1 the loop writes this cycle"
    U2_NEXT = "V", "the command of valve 2 the loop writes this cycle"


# what the loop tells the step (bits of `events`)
ESTOP = 1  # an operator's emergency stop, this cycle's cause before anything else
READ_ERROR = 2  # the driver's read raised a DriverError: a fault
TRANSIENT = 4  # the read raised a TransientDriverError: the sample is the last one, counted by the policy
NO_SAMPLE = 8  # nothing to judge (a watchdog asked without a sample)
WROTE = 16  # the last cycle's command reached the valves (its write succeeded)
# what the step tells the loop (bits above the cause's code)
NEW = 256  # this cycle latched a fault (its cause is the code)
CLEARED = 512  # this cycle's clean sample cleared a latch a reset was waiting on
CAUSE = 255  # the code's bits
# request_reset's outcomes
RESET_NO_FAULT, RESET_REFUSED, RESET_CLEARED, RESET_WAITS = 1, 2, 3, 4


@block
def plain(wn, wk, cv, status, index, valid, p11, p12, p21, p22, x1, x2):
    """Status, staleness, range and finiteness of the sample: the first cause code (0: none),
    its values in cv."""
    if status & _TIMEOUT:
        return Cause.TIMEOUT.value
    if status & _DRIVER_ERROR:
        return Cause.SAMPLE_ERROR.value
    if (wn[WN.HAVE_LAST] != 0 and index == wn[WN.LAST_INDEX]) or status & _STALE:
        wn[WN.STALE] += 1
        if wn[WN.STALE] >= wn[WN.STALE_CYCLES]:
            cv[0], cv[1] = index, wn[WN.STALE]
            return Cause.STALE.value
    else:
        wn[WN.STALE] = 0
    wn[WN.LAST_INDEX] = index
    wn[WN.HAVE_LAST] = 1
    lo, hi = wk[WK.P_LO], wk[WK.P_HI]
    # one chained comparison per value in the common case (NaN fails it too); the loop
    # below finds which value failed and why, in the order the causes have always had
    if not (lo <= p11 <= hi and lo <= p12 <= hi and lo <= p21 <= hi and lo <= p22 <= hi):
        p = (p11, p12, p21, p22)
        for j in range(4):
            if not math.isfinite(p[j]):
                cv[0], cv[1] = j, p[j]
                return Cause.PRESSURE_NAN.value
            if p[j] < lo or p[j] > hi:
                cv[0], cv[1] = j, p[j]
                return Cause.PRESSURE_RANGE.value
    if status & _PRESSURE_INVALID:
        return Cause.PRESSURE_INVALID.value
    xm = wk[WK.X_MAX]
    if not (-xm <= x1 <= xm and -xm <= x2 <= xm):
        xx = (x1, x2)
        for j in range(2):
            if not math.isfinite(xx[j]):
                cv[0], cv[1] = j, xx[j]
                return Cause.ENCODER_NAN.value
            if abs(xx[j]) > xm:
                cv[0], cv[1] = j, xx[j]
                return Cause.ENCODER_STROKE.value
    if status & _ENCODER_INVALID:
        return Cause.ENCODER_INVALID.value
    if wk[WK.SOFT] != 0.0:
        q = (x2 - x1) * wk[WK.INV_2R]  # (8)
        if q < wk[WK.Q_LO] or q > wk[WK.Q_HI]:
            cv[0] = q
            return Cause.SOFT_LIMIT.value
    if valid != ALL_VALID:
        cv[0] = valid
        return Cause.MARKED_INVALID.value
    return 0


@block
def late_update(wn, cv, lateness_ns, quiet):
    """Count late cycles: the lateness cause code (0: none); its values in cv unless `quiet`
    (an earlier cause of this cycle wins)."""
    if lateness_ns > wn[WN.LATE_NS]:
        wn[WN.LATE] += 1
    else:
        wn[WN.LATE] = 0
    if lateness_ns > wn[WN.LATE_MAX_NS]:
        if not quiet:
            cv[0] = lateness_ns
        return Cause.LATE_MAX.value
    if wn[WN.LATE] >= wn[WN.LATE_CYCLES]:
        if not quiet:
            cv[0] = wn[WN.LATE]
        return Cause.LATE_RUN.value
    return 0


@block
def transient(wn, tt, cv, now_ns):
    """A transient driver error at now_ns, by the policy: the cause code when this one is too
    many (in a row, or within the window), else 0."""
    wn[WN.TRANSIENT_TOTAL] += 1
    wn[WN.TRANSIENT_RUN] += 1
    cap = tt.shape[0]
    head, cnt = wn[WN.T_HEAD], wn[WN.T_COUNT]
    if cnt == cap:  # full: only with transient_max beyond the ring, which the config bounds
        head = (head + 1) % cap
        cnt -= 1
    tt[(head + cnt) % cap] = now_ns
    cnt += 1
    while cnt > 0 and now_ns - tt[head] >= wn[WN.WINDOW_NS]:
        head = (head + 1) % cap
        cnt -= 1
    wn[WN.T_HEAD] = head
    wn[WN.T_COUNT] = cnt
    if wn[WN.TRANSIENT_RUN] >= wn[WN.TRANSIENT_CYCLES]:
        cv[0] = wn[WN.TRANSIENT_RUN]
        return Cause.TRANSIENT_RUN.value
    if cnt >= wn[WN.TRANSIENT_MAX]:
        cv[0] = cnt
        return Cause.TRANSIENT_WINDOW.value
    return 0


@block
def settle(wn, cause):
    """The latch, given this cycle's cause (0: a clean cycle): the first cause latches; a clean
    cycle counts towards a pending reset, which clears the latch after CLEAR_CYCLES of them.
    Returns NEW, CLEARED or 0."""
    wn[WN.CURRENT] = cause
    if cause != 0:
        wn[WN.CLEAN] = 0
        wn[WN.RESET_PENDING] = 0  # a reset is for a cause that is gone: it came back
        if wn[WN.LATCHED] == 0:
            wn[WN.LATCHED] = 1
            wn[WN.FAULT] = cause
            wn[WN.FAULT_COUNT] += 1
            return NEW
        return 0
    wn[WN.CLEAN] += 1
    if wn[WN.RESET_PENDING] != 0 and wn[WN.LATCHED] != 0 and wn[WN.CLEAN] >= wn[WN.CLEAR_CYCLES]:
        wn[WN.LATCHED] = 0
        wn[WN.RESET_PENDING] = 0
        return CLEARED
    return 0


@block
def reset_request(wn):
    """A reset asked for at a cycle boundary: RESET_NO_FAULT, RESET_REFUSED (a cause is present),
    RESET_CLEARED (enough clean cycles already) or RESET_WAITS (it clears later)."""
    if wn[WN.LATCHED] == 0:
        return RESET_NO_FAULT
    if wn[WN.CURRENT] != 0:
        return RESET_REFUSED
    wn[WN.RESET_PENDING] = 1
    if wn[WN.CLEAN] >= wn[WN.CLEAR_CYCLES]:
        wn[WN.LATCHED] = 0
        wn[WN.RESET_PENDING] = 0
        return RESET_CLEARED
    return RESET_WAITS


@block
def held(x, n, u1, u2):
    """The valves hold (u1, u2) from now on: the spool model's input (a non-finite command
    is refused, and latched, elsewhere)."""
    if u1 - u1 == 0.0 and u2 - u2 == 0.0:
        x[pl.X.U1] = u1
        x[pl.X.U2] = u2
        n[pl.N.ARMED] = 1


def judge_cycle(mem, events, status, index, valid, p11, p12, p21, p22, x1, x2, lateness_ns, now_ns):
    """The watchdog's whole judgement of one cycle over the record `mem`: the command the
    valves held (WROTE), then an estop, a read error, a transient error by the policy, or the
    sample through the plain checks and the detectors; the lateness; the latch. Returns the
    cause found (its code in the CAUSE bits) with NEW or CLEARED."""
    m = mem[0]
    x, n, k, cv = m["CX"], m["CN"], m["CK"], m["CV"]
    wn, wk = m["WN"], m["WK"]
    if events & WROTE:
        held(x, n, wk[WK.U1_NEXT], wk[WK.U2_NEXT])
    pl.tick(x, n, k, m, now_ns, x[pl.X.U1], x[pl.X.U2])
    cause = 0
    if events & ESTOP:
        cause = Cause.ESTOP.value
    elif events & READ_ERROR:
        cause = Cause.DRIVER_ERROR.value
        wn[WN.TRANSIENT_RUN] = 0
    elif events & TRANSIENT:
        cause = transient(wn, m["TT"], cv, now_ns)
        if cause == 0:
            # no new sample: nothing judged, no reference kept, and not a clean cycle
            late_update(wn, cv, lateness_ns, True)
            wn[WN.CURRENT] = 0
            wn[WN.CLEAN] = 0
            return 0
    else:
        wn[WN.TRANSIENT_RUN] = 0
    if cause != 0:
        pl.forget(x, n)  # a sample that was not judged is no reference either
    elif not events & NO_SAMPLE:
        cause = plain(wn, wk, cv, status, index, valid, p11, p12, p21, p22, x1, x2)
        if cause != 0 or status & _STALE:
            pl.forget(x, n)  # a refused or repeated reading is never the reference of a later comparison
        else:
            cause = pl.judge(x, n, k, m["RP"], m["RM"], cv, m["PV"], index, p11, p12, p21, p22, x1, x2,
                             n[pl.N.ARMED] != 0)
    late = late_update(wn, cv, lateness_ns, cause != 0)
    if cause == 0:
        cause = late
    return cause | settle(wn, cause)


# the compiled judgement: cached under a hash of every source it inlines (these files, the
# control blocks' and the model's)
judge = cached(judge_cycle, cache_dir("watchdog", Path(__file__).resolve(), Path(pl.__file__).resolve(),
                                      Path(causes.__file__).resolve()))


class Watchdog:
    """The watchdog of one run: its record (limits and state, what the compiled judgement
    works on), the texts of its causes, and the latched fault's text.

    The loop judges through its one compiled step; `check_sample` makes the same judgement
    alone (one compiled call of `judge`), for a watchdog used on its own (tests, tools)."""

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
                                   floats={"WK": length(WK)}, ints={"WN": length(WN), "TT": MAX_TRANSIENT})
        self.p_lo = cfg.pressure_min
        self.p_hi = P.P_sup + cfg.pressure_margin
        self.x_max = 0.5 * P.L + cfg.stroke_margin
        self.mem = self.checks.mem
        m = self.mem[0]
        wn, wk = m["WN"], m["WK"]
        self.wn, self.wk, self.cv = wn, wk, m["CV"]
        wn[WN.STALE_CYCLES], wn[WN.LATE_NS] = cfg.stale_cycles, int(cfg.late_after * 1e9)
        wn[WN.LATE_MAX_NS], wn[WN.LATE_CYCLES] = int(cfg.late_max * 1e9), cfg.late_cycles
        wn[WN.CLEAR_CYCLES] = cfg.clear_cycles
        wn[WN.TRANSIENT_CYCLES], wn[WN.TRANSIENT_MAX] = cfg.transient_cycles, cfg.transient_max
        wn[WN.WINDOW_NS] = int(cfg.transient_window * 1e9)
        wk[WK.P_LO], wk[WK.P_HI], wk[WK.X_MAX], wk[WK.INV_2R] = self.p_lo, self.p_hi, self.x_max, self.inv_2r
        if self.q_soft is not None:
            wk[WK.SOFT], (wk[WK.Q_LO], wk[WK.Q_HI]) = 1.0, self.q_soft
        self.fault: str | None = None  # the latched cause, as a one-line text
        self.new_fault = False  # True after the call that latched it
        self.texts = {"estop": ESTOP_TEXT, "driver": "", "transient": "", "write": ""}  # what Python knows
        self._texts_then = dict(self.texts)  # ... as it was when the current cause was found
        self._estop = False  # an operator's estop, judged by the next cycle
        # compiled (or loaded from the cache) now, never inside the first cycle; called
        # without numba's dispatcher (pneuctl/control/jit.py, entry_point)
        self._judge: Any = entry_point(judge, self.mem, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0)

    @classmethod
    def from_config(cls, cfg: Config) -> Watchdog:
        """The watchdog of a run: the controller's model copy, the loop period, and the sensor
        model of `watchdog.sensors` over the driver's own (`sil.sensors`) over the shipped one."""
        lim = JointLimits.from_config(cfg)
        return cls(cfg.watchdog, cfg.controller_model, cfg.loop.period, sensor_model_of(cfg), (lim.q_min, lim.q_max))

    # --- what the loop and the commands read ------------------------------------------------------
    @property
    def current(self) -> str | None:
        """The text of the cause seen in the last judged cycle (None: none), with the texts
        Python knew then (a later read's error has its own)."""
        return self.text(int(self.wn[WN.CURRENT]), self._texts_then)

    @property
    def estopped(self) -> bool:
        """The latched fault is an operator's estop (the loop holds it until a reset or a stop,
        whatever `on_fault` says: the operator who pressed it is there to decide)."""
        return self.fault is not None and int(self.wn[WN.FAULT]) == Cause.ESTOP

    @property
    def fault_kind(self) -> str | None:
        """The latched fault's cause by name (`Cause.X.name.lower()`, what a scenario's
        `expect.faults` lists); None without a fault."""
        return Cause(int(self.wn[WN.FAULT])).name.lower() if self.fault is not None else None

    @property
    def fault_count(self) -> int:
        return int(self.wn[WN.FAULT_COUNT])

    @property
    def transient_total(self) -> int:
        return int(self.wn[WN.TRANSIENT_TOTAL])

    @property
    def reset_pending(self) -> bool:
        return bool(self.wn[WN.RESET_PENDING])

    @property
    def _clean(self) -> int:
        return int(self.wn[WN.CLEAN])

    @property
    def _stale(self) -> int:
        return int(self.wn[WN.STALE])

    @property
    def _late(self) -> int:
        return int(self.wn[WN.LATE])

    def text(self, code: int, texts: dict[str, str] | None = None) -> str | None:
        """The text of a cause code, from the values the step left in the record (and the
        texts only Python knows: `texts`, by default the latest)."""
        return causes.text(code & CAUSE, self.cv.tolist(), self, self.texts if texts is None else texts)

    # --- the loop's inputs, from Python ---------------------------------------------------------
    def read_failed(self, text: str, transient: bool) -> int:
        """The read raised (a DriverError, or a TransientDriverError): the bit of `events`."""
        if transient:
            self.texts["transient"] = text
            return TRANSIENT
        self.texts["driver"] = text
        return READ_ERROR

    @property
    def estop_pending(self) -> bool:
        return self._estop

    def take_estop(self) -> int:
        """The ESTOP bit of `events` when an estop was asked for (taken now), else 0."""
        if not self._estop:
            return 0
        self._estop = False
        return ESTOP

    def judged(self, result: int) -> str | None:
        """After a judgement that returned `result`: the latched fault's text kept (or dropped
        when the latch cleared); returns the text of the cause found (None: clean)."""
        self.new_fault = bool(result & NEW)
        if result & CAUSE:
            self._texts_then = dict(self.texts)
        if result & NEW:
            self.fault = self.text(result)
        elif result & CLEARED:
            self.fault = None
        return self.text(result) if result & CAUSE else None

    # --- a watchdog on its own ------------------------------------------------------------------
    def check_sample(self, s: SensorSample | None, lateness_ns: int, driver_error: str | None = None,
                     transient: str | None = None, now_ns: int = 0) -> str | None:
        """Judge one cycle's sample (its read's `driver_error` or `transient` error, if any):
        the cause found now (None when clean), the first one latched. An estop asked for is
        this cycle's cause, before anything else."""
        ev = self.take_estop()
        if driver_error is not None:
            ev |= self.read_failed(driver_error, False)
        elif transient is not None:
            ev |= self.read_failed(transient, True)
        if s is None:
            return self.judged(self._judge(self.mem, ev | NO_SAMPLE, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                           lateness_ns, now_ns))
        return self.judged(self._judge(self.mem, ev, s.status, s.index, s.valid, s.p11, s.p12, s.p21, s.p22, s.x1,
                                       s.x2, lateness_ns, now_ns))

    def check_command(self, cmd: ValveCommand) -> str | None:
        """Judge a command (the loop's step judges its own): a non-finite one latches."""
        if cmd.u1 - cmd.u1 == 0.0 and cmd.u2 - cmd.u2 == 0.0:  # False for NaN and +-inf
            return None
        self.cv[0], self.cv[1] = cmd.u1, cmd.u2
        return self._trip(Cause.COMMAND_NONFINITE)

    def commanded(self, cmd: ValveCommand) -> None:
        """The command just written: the valves hold it until the next write (the loop's step
        learns it from WROTE)."""
        held(self.checks.x, self.checks.n, cmd.u1, cmd.u2)

    # --- what happens outside the step: at a cycle boundary, after a write ----------------------
    def _trip(self, cause: Cause) -> str:
        self.judged(int(cause) | settle(self.wn, int(cause)))
        text = self.text(cause)
        assert text is not None
        return text

    def write_error(self, what: str) -> bool:
        """A driver error on the write: a fault; True if it latched a new one."""
        self.texts["write"] = what
        self._trip(Cause.WRITE_ERROR)
        return self.new_fault

    def transient_error(self, what: str, now_ns: int) -> bool:
        """A transient error outside the read (a failed write): counted by the same policy;
        True if it latched a new fault."""
        self.texts["transient"] = what
        cause = transient(self.wn, self.mem[0]["TT"], self.cv, now_ns)
        if cause == 0:
            return False
        self._trip(Cause(cause))
        return self.new_fault

    def estop(self, who: str = "") -> None:
        """An operator's emergency stop: the next cycle's judgement latches it (the loop calls
        this at the cycle boundary, before it judges that cycle's sample)."""
        self._estop = True
        self.texts["estop"] = ESTOP_TEXT + (f" ({who})" if who else "")

    def request_reset(self) -> tuple[bool, str]:
        """Ask to clear the latch: refused while a cause is present; otherwise it clears once
        no cause has been seen for clear_cycles consecutive cycles."""
        r = reset_request(self.wn)
        if r == RESET_NO_FAULT:
            return False, "reset: no fault latched"
        if r == RESET_REFUSED:
            return False, f"reset refused: the cause is still present ({self.current})"
        if r == RESET_CLEARED:
            self.fault = None
            return True, "reset: fault cleared"
        return True, f"reset: clears after {self.cfg.clear_cycles - self._clean} more clean cycles"
