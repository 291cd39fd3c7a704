"""Analytic redundancy of the sensors: the watchdog's stuck, jumping and wrong-way checks.

The range, NaN and status checks of the watchdog see a sensor that reads nonsense, not one
that reads a plausible value that is wrong: a frozen encoder, a one-sample glitch, a frozen
pressure. The rig has redundancy that does (as safety-rated drives use theirs): two encoders
on one rigid tendon loop, the joint's bounded acceleration, sensor noise, and the model of
the chambers. Four detectors, each a watchdog cause named by its config key (the cause text
starts with it, so the event log says which one fired), each on by default:

    encoder_consistency  x_p1 = -x_p2 with rigid tendons (docs/design.md, "Conventions"):
                         |x1 + x2| beyond a few counts (plus the tendons' stretch) is an encoder fault. Catches
                         a frozen, jumping or dead encoder on either side once the joint moves.
    encoder_rate         the step of an encoder in one cycle can grow by at most what the
                         largest torque can accelerate the joint in that cycle, r a_max Ts^2;
                         a passive environment (contact, end stop) can stop or reverse the
                         link but not speed it up beyond that. Catches a jump (a glitch, a
                         dead encoder reading 0) in the cycle it happens, naming the channel.
    pressure_stuck       a pressure that stays bit-identical for N readings. With noise that
                         dithers the ADC, identical readings are improbable whatever the
                         valve does (N from the noise and the ADC step, for < 1e-3 expected
                         false alarms per hour); a sensor whose noise does not dither its ADC
                         counts a repeat only while the model's flow moves the chamber by two
                         ADC steps per cycle (its valve is open).
    pressure_direction   over a window of cycles, the measured change of a chamber pressure
                         has the sign opposite to the change the model's dp/dt predicts (the
                         plant's own equations (3)-(4) at the measured pressures and pistons,
                         the spool driven by the commands the valves held), both beyond the
                         noise, for N cycles in a row. Catches a pressure that moves against
                         the flow: crossed or inverted sensors, a valve or tube that does not
                         do what it is told.

How a sample is judged: the watchdog runs its plain checks first; a sample that fails them
is never the reference of a later comparison (`forget`). Only consecutive fresh samples
(sample index + 1) are compared; after a gap (stale, lost or refused samples) the
histories restart. The spool model (the valve's own, stepped exactly) runs every cycle
from the commands the loop reports (`commanded`), through missed cycles too; until the
loop has reported a command the checks that need it (direction, and the flow gate of a
noise-free stuck check) stay off, so a loop that does not report them cannot make them
fire on a wrong valve state.

The detectors are block functions over the state arrays of a `SensorChecks`, written once
and inlined into the watchdog's compiled check (docs/design.md, "The compiled watchdog").

All thresholds are derived from the config (sensor resolution and noise, the controller's
model copy, the loop period) unless set; docs/design.md, "Sensor plausibility", gives the
reasoning and the measured detection times and false-alarm counts (scripts/detector_stats.py).
"""

from __future__ import annotations

import math

from hal.model.dynamics import chamber_pressure_rates
from hal.model.flat import N_FLAT, flatten, unflatten
from hal.model.jit import jit, jit_outer
from hal.model.params import ModelParams
from hal.model.valve import spool_command
from pneuctl.control.force_control import spool_step_matrices
from pneuctl.control.jit import block, model_record
from pneuctl.control.layout import FLAG, Slots, length
from pneuctl.runtime.causes import N_VALUES, Cause

# the detectors' config and the derivation of their limits (pure Python, no numba: the root
# config and check-config use them without the runtime)
from pneuctl.schema.plausibility import DEFAULT_PERIOD, DIRECTION_SIGMAS, Limits


@jit_outer
def certain_rates(p11, p12, p21, p22, delta, xp1, xp2, dxp1, dxp2, xs1, xs2, pv):
    """dp/dt of the four chambers as far as its sign is certain for any pressure within
    +-delta (the noise) of the given ones, Pa/s: dp/dt falls with p (inflow shrinks, outflow
    grows; the piston term alpha p dV/V, which can rise with p, changes by ~0.1 Pa per cycle
    over 2 delta), so it lies between the model's rates at p + delta and p - delta: the one
    nearer zero counts, or 0 when they differ in sign. Why: near a source the noise of a reading straddles
    it (a chamber filled to supply reads above and below it); at the reading itself the model
    predicts inflow below supply and backflow above, with a bias, as the flow function is
    steep there, that summed over a window once made the model's change +7 kPa where the
    saturated chamber did not move (found in 60 s budget scenarios). One compiled call, with
    the parameters as `hal.model.flat.flatten(P)`: a ModelParams argument would be converted
    field by field on every call from Python (hal/model/flat.py)."""
    P = unflatten(pv)
    a0, a1, a2, a3 = chamber_pressure_rates(p11 - delta, p12 - delta, p21 - delta, p22 - delta, xp1, xp2,
                                            dxp1, dxp2, xs1, xs2, P)
    b0, b1, b2, b3 = chamber_pressure_rates(p11 + delta, p12 + delta, p21 + delta, p22 + delta, xp1, xp2,
                                            dxp1, dxp2, xs1, xs2, P)
    return _certain(a0, b0), _certain(a1, b1), _certain(a2, b2), _certain(a3, b3)


@jit
def _certain(hi, lo):
    """The rate nearer zero of the bounds [lo, hi] of a rate, or 0 when they straddle it."""
    if lo > 0.0:
        return lo
    if hi < 0.0:
        return hi
    return 0.0


# --- the detectors -----------------------------------------------------------------------------

_PRESSURES = ("p11", "p12", "p21", "p22")


# --- the detectors' state, and their blocks --------------------------------------------------
# The four detectors are block functions over the arrays of a `SensorChecks` (`x` floats, `n`
# integers and flags, `k` the limits, `rp` / `rm` the direction windows, `cv` the values a
# cause's text quotes), plain Python here and inlined into the watchdog's compiled step
# (pneuctl/runtime/watchdog.py); a cause is a code of pneuctl/runtime/causes.py.

class X(Slots):
    """The detectors' floats."""

    XS1 = "", "spool model of valve 1: position (-1 .. 1)"
    XS2 = "", "spool model of valve 2: position"
    VS1 = "1/s", "spool model of valve 1: velocity"
    VS2 = "1/s", "spool model of valve 2: velocity"
    XSP1 = "", "spool 1 at the previous cycle's start"
    XSP2 = "", "spool 2 at the previous cycle's start"
    X1 = "m", "the last x1 the encoder checks accepted"
    X2 = "m", "the last x2 the encoder checks accepted"
    D1 = "m", "the step into X1"
    D2 = "m", "the step into X2"
    V1 = "m/s", "piston 1 velocity of the last accepted step"
    V2 = "m/s", "piston 2 velocity of the last accepted step"
    XM1 = "m", "piston 1 mid-cycle, for the model"
    XM2 = "m", "piston 2 mid-cycle, for the model"
    P = "Pa", "the last reading of each chamber (p11, p12, p21, p22)", 4
    SM = "Pa", "the model's change of each chamber over the direction window", 4
    PK_CONSISTENCY = "", "largest |x1 + x2| / its tolerance seen"
    PK_RATE = "", "largest step growth / its limit seen"
    PK_STUCK = "", "longest run of identical readings / its limit seen"
    PK_DIRECTION = "", "longest run against the model / its limit seen"
    U1 = "V", "the command valve 1 holds (the last one written)"
    U2 = "V", "the command valve 2 holds"


class N(Slots):
    """The detectors' integers and flags."""

    HAVE_NOW = FLAG, "NOW holds a cycle start"
    NOW = "ns", "the last cycle's start"
    HAVE_INDEX = FLAG, "INDEX holds a sample index"
    INDEX = "", "the last judged sample's index"
    HAVE_X = FLAG, "X1, X2 hold readings"
    HAVE_D = FLAG, "D1, D2 hold steps"
    HAVE_P = FLAG, "P holds readings"
    SAME = "", "bit-identical readings in a row beyond the first, per chamber", 4
    DIR_LIVE = FLAG, "the direction windows hold a consistent history"
    AGAINST = "", "cycles in a row against the model, per chamber", 4
    SLOT = "", "the direction windows' next slot"
    ARMED = FLAG, "a command has been written: the valves' state is known (U1, U2)"


class K(Slots):
    """The detectors' limits (flags and counts as floats)."""

    ON_CONSISTENCY = FLAG, "encoder_consistency on"
    ON_RATE = FLAG, "encoder_rate on"
    ON_STUCK = FLAG, "pressure_stuck on"
    ON_DIRECTION = FLAG, "pressure_direction on"
    TOLERANCE = "m", "largest plausible |x1 + x2|"
    RATE_LIMIT = "m", "largest growth of an encoder's step per cycle"
    DITHER = FLAG, "the noise dithers the pressure ADC"
    STUCK_N = "", "identical readings that are a fault"
    STUCK_MIN = "Pa", "model change per cycle below which a repeat does not count (no dither)"
    WINDOW = "", "cycles of the direction window"
    DIR_CYCLES = "", "cycles in a row against the model that are a fault"
    DIR_THRESHOLD = "Pa", "both changes must exceed it"
    P_DELTA = "Pa", "the model is evaluated this far either side of the reading"
    PERIOD_NS = "ns", "cycle time"
    TS = "s", "cycle time"
    PHI = "", "the spool's exact one-cycle step (a, b, c, d, e, f)", 6


MAX_WINDOW = 1000  # the rings' size: PressureDirectionConfig.window's bound, so one record type fits all

# the record's arrays of a SensorChecks, so its arrays are what the compiled check works on
FLOATS = {"PV": N_FLAT, "CX": length(X), "CK": length(K), "RP": 4 * MAX_WINDOW, "RM": 4 * MAX_WINDOW,
          "CV": N_VALUES}
INTS = {"CN": length(N)}


@block
def forget(x, n):
    """No valid reference any more (a refused sample, a gap): every history restarts."""
    n[N.HAVE_INDEX] = 0
    n[N.HAVE_X] = 0  # X1, X2: the last readings the encoder checks accepted
    x[X.X1] = x[X.X2] = 0.0
    n[N.HAVE_D] = 0  # D1, D2: the steps into them
    x[X.D1] = x[X.D2] = 0.0
    x[X.V1] = x[X.V2] = 0.0  # piston velocities of the last accepted step
    n[N.HAVE_P] = 0
    for j in range(4):
        x[X.P + j] = 0.0
        n[N.SAME + j] = 0  # bit-identical readings in a row, beyond the first
        x[X.SM + j] = 0.0  # the model's change over each window
    n[N.DIR_LIVE] = 0  # the direction windows hold a consistent history


@block
def tick(x, n, k, P, now_ns, u1, u2):
    """Advance the spool model to this cycle's start: the valves held the last command (u1,
    u2) for every cycle slot since the last tick, missed ones included. The slots are counted
    from the start times, so a wake-up later than half a period can shift the model by one
    cycle of spool travel for a few cycles: small against the direction check's threshold
    and persistence (in lockstep the count is exact)."""
    have_last = n[N.HAVE_NOW]
    last = n[N.NOW]
    n[N.NOW] = now_ns
    n[N.HAVE_NOW] = 1
    x[X.XSP1] = x[X.XS1]
    x[X.XSP2] = x[X.XS2]
    if have_last == 0:
        return  # the first cycle: the spool is where it started
    c = int(round((now_ns - last) / k[K.PERIOD_NS]))
    c = 1 if c < 1 else (64 if c > 64 else c)  # after 64 cycles (26 ms) it has settled anyway
    a, b, cc, d, e, f = k[K.PHI], k[K.PHI + 1], k[K.PHI + 2], k[K.PHI + 3], k[K.PHI + 4], k[K.PHI + 5]
    c1 = spool_command(u1, P)
    c2 = spool_command(u2, P)
    x1, v1, x2, v2 = x[X.XS1], x[X.VS1], x[X.XS2], x[X.VS2]
    for _ in range(c):  # written out for both valves: this runs every cycle
        x1, v1 = a * x1 + b * v1 + cc * c1, d * x1 + e * v1 + f * c1
        x2, v2 = a * x2 + b * v2 + cc * c2, d * x2 + e * v2 + f * c2
    x[X.XS1] = x1
    x[X.VS1] = v1
    x[X.XS2] = x2
    x[X.VS2] = v2


@block
def encoders(x, n, k, cv, x1, x2):
    """encoder_rate, then encoder_consistency: the first one's cause code (0: none)."""
    code = 0
    have_d = n[N.HAVE_X]
    d1 = x1 - x[X.X1]
    d2 = x2 - x[X.X2]
    if have_d != 0 and n[N.HAVE_D] != 0:
        lim = k[K.RATE_LIMIT]
        g1 = abs(d1) - abs(x[X.D1])
        g2 = abs(d2) - abs(x[X.D2])
        g = g1 if g1 > g2 else g2
        if g > x[X.PK_RATE] * lim:
            x[X.PK_RATE] = g / lim
        if k[K.ON_RATE] != 0.0 and g > lim:
            if g1 >= g2:
                code, cv[0], cv[1], cv[2] = Cause.ENCODER_RATE.value, 0.0, d1, x[X.D1]
            else:
                code, cv[0], cv[1], cv[2] = Cause.ENCODER_RATE.value, 1.0, d2, x[X.D2]
    e = x1 + x2
    tol = k[K.TOLERANCE]
    if abs(e) > x[X.PK_CONSISTENCY] * tol:
        x[X.PK_CONSISTENCY] = abs(e) / tol
    if code == 0 and k[K.ON_CONSISTENCY] != 0.0 and abs(e) > tol:
        code, cv[0], cv[1], cv[2] = Cause.ENCODER_CONSISTENCY.value, e, x1, x2
    if code != 0:
        # a reading an encoder check refused is no reference, nor is the step out of it:
        # the model keeps the last good pistons, and the next reading starts afresh
        n[N.HAVE_X] = n[N.HAVE_D] = 0
        x[X.XM1] = x[X.X1]
        x[X.XM2] = x[X.X2]
        return code
    if have_d != 0:
        x[X.D1] = d1
        x[X.D2] = d2
        x[X.V1] = d1 / k[K.TS]
        x[X.V2] = d2 / k[K.TS]
        x[X.XM1] = x1 - 0.5 * d1  # the pistons mid-cycle
        x[X.XM2] = x2 - 0.5 * d2
    else:
        x[X.XM1] = x1
        x[X.XM2] = x2
    n[N.HAVE_D] = have_d
    x[X.X1] = x1
    x[X.X2] = x2
    n[N.HAVE_X] = 1
    return 0


@block
def pressures(x, n, k, rp, rm, cv, pv, p0, p1, p2, p3, armed, quiet):
    """pressure_stuck, then pressure_direction, against the last readings (x[P0:P0 + 4]): the
    first one's cause code (0: none)."""
    code = 0
    Ts = k[K.TS]
    if armed and (k[K.ON_DIRECTION] != 0.0 or k[K.DITHER] == 0.0):
        # the model's change over this cycle, as far as its sign is certain (certain_rates)
        r0, r1, r2, r3 = certain_rates(0.5 * (p0 + x[X.P]), 0.5 * (p1 + x[X.P + 1]), 0.5 * (p2 + x[X.P + 2]),
                                       0.5 * (p3 + x[X.P + 3]), k[K.P_DELTA], x[X.XM1], x[X.XM2], x[X.V1], x[X.V2],
                                       0.5 * (x[X.XS1] + x[X.XSP1]), 0.5 * (x[X.XS2] + x[X.XSP2]), pv)
        m = (r0 * Ts, r1 * Ts, r2 * Ts, r3 * Ts)
    else:
        m = (0.0, 0.0, 0.0, 0.0)
    p = (p0, p1, p2, p3)
    if k[K.ON_STUCK] != 0.0 and (p0 == x[X.P] or p1 == x[X.P + 1] or p2 == x[X.P + 2] or p3 == x[X.P + 3]):
        n_rep = k[K.STUCK_N] - 1.0
        dither = k[K.DITHER] != 0.0
        for j in range(4):
            if p[j] == x[X.P + j]:
                if dither or (armed and abs(m[j]) >= k[K.STUCK_MIN]):
                    n[N.SAME + j] += 1
                    if n[N.SAME + j] >= n_rep and code == 0:
                        code = Cause.PRESSURE_STUCK.value
                        if not quiet:
                            cv[0], cv[1], cv[2] = j, p[j], n[N.SAME + j] + 1
            else:
                n[N.SAME + j] = 0
        top = max(n[N.SAME], n[N.SAME + 1], n[N.SAME + 2], n[N.SAME + 3])
        if top > x[X.PK_STUCK] * n_rep:
            x[X.PK_STUCK] = top / n_rep
    elif k[K.ON_STUCK] != 0.0:
        # no reading repeated (nearly every cycle: the noise dithers the ADC): every run ends,
        # and a top of 0 never raises the peak
        for j in range(4):
            n[N.SAME + j] = 0
    if not (armed and k[K.ON_DIRECTION] != 0.0):
        return code
    # direction: rp[j W + i] holds the reading W cycles ago (or at the start of the history),
    # rm[j W + i] the model's change of that cycle; M and D span the same cycles
    W = int(k[K.WINDOW])
    if n[N.DIR_LIVE] == 0:
        for j in range(4):
            for i in range(W):
                rp[j * W + i] = x[X.P + j]
                rm[j * W + i] = 0.0
            x[X.SM + j] = 0.0
            n[N.AGAINST + j] = 0
        n[N.SLOT] = 0
        n[N.DIR_LIVE] = 1
    i = n[N.SLOT]
    n[N.SLOT] = i + 1 if i + 1 < W else 0
    thr = k[K.DIR_THRESHOLD]
    for j in range(4):
        s = j * W + i
        M = x[X.SM + j] + m[j] - rm[s]  # the model's change over the last W cycles
        x[X.SM + j] = M
        D = p[j] - rp[s]  # the measured change over the same cycles
        rm[s] = m[j]
        rp[s] = p[j]
        if (M > thr and D < -thr) or (M < -thr and D > thr):
            n[N.AGAINST + j] += 1
            if n[N.AGAINST + j] >= k[K.DIR_CYCLES] and code == 0:
                code = Cause.PRESSURE_DIRECTION.value
                if not quiet:
                    cv[0], cv[1], cv[2], cv[3] = j, D, M, n[N.AGAINST + j]
        else:
            n[N.AGAINST + j] = 0
    top = max(n[N.AGAINST], n[N.AGAINST + 1], n[N.AGAINST + 2], n[N.AGAINST + 3])
    if top > x[X.PK_DIRECTION] * k[K.DIR_CYCLES]:
        x[X.PK_DIRECTION] = top / k[K.DIR_CYCLES]
    return code


@block
def judge(x, n, k, rp, rm, cv, pv, index, p0, p1, p2, p3, x1, x2, armed):
    """The first cause code a sample that passed the plain checks shows (0: plausible); every
    detector's state is updated whatever an earlier one found."""
    if not (n[N.HAVE_INDEX] != 0 and index == n[N.INDEX] + 1):
        forget(x, n)
    n[N.HAVE_INDEX] = 1
    n[N.INDEX] = index
    code = encoders(x, n, k, cv, x1, x2)
    if n[N.HAVE_P] != 0 and (k[K.ON_STUCK] != 0.0 or k[K.ON_DIRECTION] != 0.0):  # switched off: no cost either
        c = pressures(x, n, k, rp, rm, cv, pv, p0, p1, p2, p3, armed, code != 0)
        if code == 0:
            code = c
    x[X.P] = p0
    x[X.P + 1] = p1
    x[X.P + 2] = p2
    x[X.P + 3] = p3
    n[N.HAVE_P] = 1
    return code


class SensorChecks:
    """The four detectors' limits, and views of their state in `mem` (the record the
    watchdog's compiled step works on; pneuctl/runtime/watchdog.py runs the blocks above)."""

    def __init__(self, limits: Limits, P: ModelParams, Ts: float = DEFAULT_PERIOD,
                 floats: dict[str, int] | None = None, ints: dict[str, int] | None = None):
        """`floats`, `ints`: more fields of the record (the watchdog's own state)."""
        L = limits
        self.limits = L
        self.P = P
        self.Ts = Ts
        self.sensors = L.sensors
        self.tolerance = L.tolerance
        self.accel = L.accel
        self.rate_limit = L.rate_limit
        self.dither = L.dither
        self.stuck_n = L.stuck_n
        self.stuck_min_change = L.stuck_min_change
        self.window = L.window
        self.dir_cycles = L.dir_cycles
        self.dir_threshold = L.dir_threshold
        self.mem = model_record(P, ints={**INTS, **(ints or {})}, **FLOATS, **(floats or {}))
        m = self.mem[0]
        self.x, self.n, self.k = m["CX"], m["CN"], m["CK"]
        self.rp, self.rm, self.cv = m["RP"], m["RM"], m["CV"]
        self.pv = m["PV"]
        self.pv[:] = flatten(P)
        k = self.k
        k[K.ON_CONSISTENCY], k[K.ON_RATE] = L.on["encoder_consistency"], L.on["encoder_rate"]
        k[K.ON_STUCK], k[K.ON_DIRECTION] = L.on["pressure_stuck"], L.on["pressure_direction"]
        k[K.TOLERANCE], k[K.RATE_LIMIT], k[K.DITHER] = L.tolerance, L.rate_limit, L.dither
        k[K.STUCK_N], k[K.STUCK_MIN], k[K.WINDOW] = L.stuck_n, L.stuck_min_change, L.window
        k[K.DIR_CYCLES], k[K.DIR_THRESHOLD] = L.dir_cycles, L.dir_threshold
        # the model is evaluated at the mean of two readings +- this (noise sigma / sqrt 2)
        k[K.P_DELTA] = DIRECTION_SIGMAS * L.sensors.pressure_noise / math.sqrt(2.0)
        k[K.PERIOD_NS] = Ts * 1e9
        k[K.TS] = Ts
        # the valve's spool over one cycle with the command held: the exact step the force
        # controller's Smith predictor uses, of the same model (hal.model.valve.spool_accel)
        (a, b, c), (d, e, f) = spool_step_matrices(P.w_spool, P.z_spool, Ts)
        k[K.PHI:K.PHI + 6] = a, b, c, d, e, f
        # the valves hold their centre until the loop reports a command (ARMED)
        self.x[X.U1] = self.x[X.U2] = P.u_center
        # compile (or load from numba's cache) now, never inside the first cycle
        certain_rates(2e5, 2e5, 2e5, 2e5, 1e3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.pv)
        forget(self.x, self.n)

    @property
    def peaks(self) -> dict[str, float]:
        """{detector: the largest statistic it saw / its limit} (1 = a fault): how close a run
        came to a false alarm (scripts/detector_stats.py)."""
        x = self.x
        return {"encoder_consistency": float(x[X.PK_CONSISTENCY]), "encoder_rate": float(x[X.PK_RATE]),
                "pressure_stuck": float(x[X.PK_STUCK]), "pressure_direction": float(x[X.PK_DIRECTION])}

    @property
    def armed(self) -> bool:
        """A command has been reported: the direction check knows what the valves do."""
        return bool(self.n[N.ARMED])

    # read by tests: the spool model's positions, the direction windows' model change
    @property
    def _xs(self) -> list[float]:
        return [float(self.x[X.XS1]), float(self.x[X.XS2])]

    @property
    def _sum_m(self) -> list[float]:
        return [float(v) for v in self.x[X.SM:X.SM + 4]]

    @property
    def _dir_live(self) -> bool:
        return bool(self.n[N.DIR_LIVE])

    def describe(self) -> list[str]:
        return self.limits.describe()
