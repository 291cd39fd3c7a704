"""Analytic redundancy of the sensors (issue 8): the watchdog's stuck, jumping and wrong-way checks.

The range, NaN and status checks of the watchdog see a sensor that reads nonsense, not one
that reads a plausible value that is wrong: a frozen encoder, a one-sample glitch, a frozen
pressure. The rig has redundancy that does (as safety-rated drives use theirs): two encoders
on one rigid tendon loop, the joint's bounded acceleration, sensor noise, and the model of
the chambers. Four detectors, each a watchdog cause named by its config key (the cause text
starts with it, so the event log says which one fired), each on by default:

    encoder_consistency  x_p1 = -x_p2 with rigid tendons (DESIGN 2-3): |x1 + x2| beyond a
                         few counts (plus the tendons' stretch) is an encoder fault. Catches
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
model copy, the loop period) unless set; docs/design.md gives the reasoning and the
measured detection times and false-alarm counts (scripts/detector_stats.py).
"""

from __future__ import annotations

import math

from hal.contract import SensorSample
from hal.model.dynamics import chamber_pressure_rates
from hal.model.flat import N_FLAT, flatten, unflatten
from hal.model.jit import jit, jit_outer
from hal.model.params import ModelParams
from hal.model.valve import spool_command
from pneuctl.control.force_control import spool_step_matrices
from pneuctl.control.jit import block, model_record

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
    the parameters as `hal.model.flat.flatten(P)`: a ModelParams argument costs ~3 us of
    conversion per call from Python."""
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
# The four detectors are block functions over the state arrays of a `SensorChecks` (`x` floats,
# `n` integers and flags, `k` the limits, `rp` / `rm` the direction windows, `out` the values a
# cause text quotes), plain Python here and inlined into the watchdog's one compiled check
# (pneuctl/runtime/watchdog.py, `sample_step`); a cause is a code, formatted by `cause_text`.

# x: floats
(XS1, XS2, VS1, VS2, XSP1, XSP2, X1, X2, D1, D2, V1, V2, XM1, XM2, P0, _P1, _P2, _P3, SM0, _SM1, _SM2, _SM3,
 PK_CONSISTENCY, PK_RATE, PK_STUCK, PK_DIRECTION) = range(26)
NX = 26
# n: integers and flags (0 / 1)
HAVE_NOW, NOW, HAVE_INDEX, INDEX, HAVE_X, HAVE_D, HAVE_P, SAME0, _S1, _S2, _S3, DIR_LIVE, AG0, _A1, _A2, _A3, \
    SLOT = range(17)
NN = 17
# k: limits (flags and counts as floats)
(ON_CONSISTENCY, ON_RATE, ON_STUCK, ON_DIRECTION, TOLERANCE, RATE_LIMIT, DITHER, STUCK_N, STUCK_MIN, WINDOW,
 DIR_CYCLES, DIR_THRESHOLD, P_DELTA, PERIOD_NS, TS, PHI) = range(16)
NK = PHI + 6
# out: what the cause text quotes, the encoders' and the pressures' apart (the first cause
# wins, but both run)
NOUT = 7
MAX_WINDOW = 1000  # the rings' size: PressureDirectionConfig.window's bound, so one record type fits all

# cause codes
RATE_X1, RATE_X2, CONSISTENCY, STUCK, DIRECTION = 21, 22, 23, 24, 25

# records per SensorChecks, so its arrays are what the compiled check works on
FLOATS = {"PV": N_FLAT, "CX": NX, "CK": NK, "RP": 4 * MAX_WINDOW, "RM": 4 * MAX_WINDOW, "OUT": NOUT}
INTS = {"CN": NN}


@block
def forget(x, n):
    """No valid reference any more (a refused sample, a gap): every history restarts."""
    n[HAVE_INDEX] = 0
    n[HAVE_X] = 0  # X1, X2: the last readings the encoder checks accepted
    x[X1] = x[X2] = 0.0
    n[HAVE_D] = 0  # D1, D2: the steps into them
    x[D1] = x[D2] = 0.0
    x[V1] = x[V2] = 0.0  # piston velocities of the last accepted step
    n[HAVE_P] = 0
    for j in range(4):
        x[P0 + j] = 0.0
        n[SAME0 + j] = 0  # bit-identical readings in a row, beyond the first
        x[SM0 + j] = 0.0  # the model's change over each window
    n[DIR_LIVE] = 0  # the direction windows hold a consistent history


@block
def tick(x, n, k, P, now_ns, u1, u2):
    """Advance the spool model to this cycle's start: the valves held the last command (u1,
    u2) for every cycle slot since the last tick, missed ones included. The slots are counted
    from the start times, so a wake-up later than half a period can shift the model by one
    cycle of spool travel for a few cycles: small against the direction check's threshold
    and persistence (in lockstep the count is exact)."""
    have_last = n[HAVE_NOW]
    last = n[NOW]
    n[NOW] = now_ns
    n[HAVE_NOW] = 1
    x[XSP1] = x[XS1]
    x[XSP2] = x[XS2]
    if have_last == 0:
        return  # the first cycle: the spool is where it started
    c = int(round((now_ns - last) / k[PERIOD_NS]))
    c = 1 if c < 1 else (64 if c > 64 else c)  # after 64 cycles (26 ms) it has settled anyway
    a, b, cc, d, e, f = k[PHI], k[PHI + 1], k[PHI + 2], k[PHI + 3], k[PHI + 4], k[PHI + 5]
    c1 = spool_command(u1, P)
    c2 = spool_command(u2, P)
    x1, v1, x2, v2 = x[XS1], x[VS1], x[XS2], x[VS2]
    for _ in range(c):  # written out for both valves: this runs every cycle
        x1, v1 = a * x1 + b * v1 + cc * c1, d * x1 + e * v1 + f * c1
        x2, v2 = a * x2 + b * v2 + cc * c2, d * x2 + e * v2 + f * c2
    x[XS1] = x1
    x[VS1] = v1
    x[XS2] = x2
    x[VS2] = v2


@block
def encoders(x, n, k, out, x1, x2):
    """encoder_rate, then encoder_consistency: the first one's cause code (0: none)."""
    code = 0
    have_d = n[HAVE_X]
    d1 = x1 - x[X1]
    d2 = x2 - x[X2]
    if have_d != 0 and n[HAVE_D] != 0:
        lim = k[RATE_LIMIT]
        g1 = abs(d1) - abs(x[D1])
        g2 = abs(d2) - abs(x[D2])
        g = g1 if g1 > g2 else g2
        if g > x[PK_RATE] * lim:
            x[PK_RATE] = g / lim
        if k[ON_RATE] != 0.0 and g > lim:
            if g1 >= g2:
                code, out[0], out[1] = RATE_X1, d1, x[D1]
            else:
                code, out[0], out[1] = RATE_X2, d2, x[D2]
    e = x1 + x2
    tol = k[TOLERANCE]
    if abs(e) > x[PK_CONSISTENCY] * tol:
        x[PK_CONSISTENCY] = abs(e) / tol
    if code == 0 and k[ON_CONSISTENCY] != 0.0 and abs(e) > tol:
        code, out[0], out[1], out[2] = CONSISTENCY, e, x1, x2
    if code != 0:
        # a reading an encoder check refused is no reference, nor is the step out of it:
        # the model keeps the last good pistons, and the next reading starts afresh
        n[HAVE_X] = n[HAVE_D] = 0
        x[XM1] = x[X1]
        x[XM2] = x[X2]
        return code
    if have_d != 0:
        x[D1] = d1
        x[D2] = d2
        x[V1] = d1 / k[TS]
        x[V2] = d2 / k[TS]
        x[XM1] = x1 - 0.5 * d1  # the pistons mid-cycle
        x[XM2] = x2 - 0.5 * d2
    else:
        x[XM1] = x1
        x[XM2] = x2
    n[HAVE_D] = have_d
    x[X1] = x1
    x[X2] = x2
    n[HAVE_X] = 1
    return 0


@block
def pressures(x, n, k, rp, rm, out, pv, p0, p1, p2, p3, armed):
    """pressure_stuck, then pressure_direction, against the last readings (x[P0:P0 + 4]): the
    first one's cause code (0: none)."""
    code = 0
    Ts = k[TS]
    if armed and (k[ON_DIRECTION] != 0.0 or k[DITHER] == 0.0):
        # the model's change over this cycle, as far as its sign is certain (certain_rates)
        r0, r1, r2, r3 = certain_rates(0.5 * (p0 + x[P0]), 0.5 * (p1 + x[P0 + 1]), 0.5 * (p2 + x[P0 + 2]),
                                       0.5 * (p3 + x[P0 + 3]), k[P_DELTA], x[XM1], x[XM2], x[V1], x[V2],
                                       0.5 * (x[XS1] + x[XSP1]), 0.5 * (x[XS2] + x[XSP2]), pv)
        m = (r0 * Ts, r1 * Ts, r2 * Ts, r3 * Ts)
    else:
        m = (0.0, 0.0, 0.0, 0.0)
    p = (p0, p1, p2, p3)
    if k[ON_STUCK] != 0.0 and (p0 == x[P0] or p1 == x[P0 + 1] or p2 == x[P0 + 2] or p3 == x[P0 + 3]):
        n_rep = k[STUCK_N] - 1.0
        dither = k[DITHER] != 0.0
        for j in range(4):
            if p[j] == x[P0 + j]:
                if dither or (armed and abs(m[j]) >= k[STUCK_MIN]):
                    n[SAME0 + j] += 1
                    if n[SAME0 + j] >= n_rep and code == 0:
                        code, out[3], out[4], out[5] = STUCK, j, p[j], n[SAME0 + j] + 1
            else:
                n[SAME0 + j] = 0
        top = max(n[SAME0], n[SAME0 + 1], n[SAME0 + 2], n[SAME0 + 3])
        if top > x[PK_STUCK] * n_rep:
            x[PK_STUCK] = top / n_rep
    elif k[ON_STUCK] != 0.0:
        # no reading repeated (nearly every cycle: the noise dithers the ADC): every run ends,
        # and a top of 0 never raises the peak
        for j in range(4):
            n[SAME0 + j] = 0
    if not (armed and k[ON_DIRECTION] != 0.0):
        return code
    # direction: rp[j W + i] holds the reading W cycles ago (or at the start of the history),
    # rm[j W + i] the model's change of that cycle; M and D span the same cycles
    W = int(k[WINDOW])
    if n[DIR_LIVE] == 0:
        for j in range(4):
            for i in range(W):
                rp[j * W + i] = x[P0 + j]
                rm[j * W + i] = 0.0
            x[SM0 + j] = 0.0
            n[AG0 + j] = 0
        n[SLOT] = 0
        n[DIR_LIVE] = 1
    i = n[SLOT]
    n[SLOT] = i + 1 if i + 1 < W else 0
    thr = k[DIR_THRESHOLD]
    for j in range(4):
        s = j * W + i
        M = x[SM0 + j] + m[j] - rm[s]  # the model's change over the last W cycles
        x[SM0 + j] = M
        D = p[j] - rp[s]  # the measured change over the same cycles
        rm[s] = m[j]
        rp[s] = p[j]
        if (M > thr and D < -thr) or (M < -thr and D > thr):
            n[AG0 + j] += 1
            if n[AG0 + j] >= k[DIR_CYCLES] and code == 0:
                code, out[3], out[4], out[5], out[6] = DIRECTION, j, D, M, n[AG0 + j]
        else:
            n[AG0 + j] = 0
    top = max(n[AG0], n[AG0 + 1], n[AG0 + 2], n[AG0 + 3])
    if top > x[PK_DIRECTION] * k[DIR_CYCLES]:
        x[PK_DIRECTION] = top / k[DIR_CYCLES]
    return code


@block
def judge(x, n, k, rp, rm, out, pv, index, p0, p1, p2, p3, x1, x2, armed):
    """The first cause code a sample that passed the plain checks shows (0: plausible); every
    detector's state is updated whatever an earlier one found."""
    if not (n[HAVE_INDEX] != 0 and index == n[INDEX] + 1):
        forget(x, n)
    n[HAVE_INDEX] = 1
    n[INDEX] = index
    code = encoders(x, n, k, out, x1, x2)
    if n[HAVE_P] != 0 and (k[ON_STUCK] != 0.0 or k[ON_DIRECTION] != 0.0):  # switched off: no cost either
        c = pressures(x, n, k, rp, rm, out, pv, p0, p1, p2, p3, armed)
        if code == 0:
            code = c
    x[P0] = p0
    x[P0 + 1] = p1
    x[P0 + 2] = p2
    x[P0 + 3] = p3
    n[HAVE_P] = 1
    return code


class SensorChecks:
    """The four detectors' limits and state (views of `mem`, the record the watchdog's compiled
    check works on). The watchdog's compiled check runs the blocks above; these methods run the
    same blocks in Python (`tick` every cycle, then `judge` for a sample that passed its plain
    checks or `forget` for one that did not)."""

    def __init__(self, limits: Limits, P: ModelParams, Ts: float = DEFAULT_PERIOD,
                 floats: dict[str, int] | None = None, ints: dict[str, int] | None = None):
        """`floats`, `ints`: more fields of the record (the watchdog's own state)."""
        L = limits
        self.limits = L
        self.P = P
        self.Ts = Ts
        self.sensors = L.sensors
        self.on_consistency = L.on["encoder_consistency"]
        self.on_rate = L.on["encoder_rate"]
        self.on_stuck = L.on["pressure_stuck"]
        self.on_direction = L.on["pressure_direction"]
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
        self.rp, self.rm, self.out = m["RP"], m["RM"], m["OUT"]
        self.pv = m["PV"]
        self.pv[:] = flatten(P)
        k = self.k
        k[ON_CONSISTENCY], k[ON_RATE] = self.on_consistency, self.on_rate
        k[ON_STUCK], k[ON_DIRECTION] = self.on_stuck, self.on_direction
        k[TOLERANCE], k[RATE_LIMIT], k[DITHER] = L.tolerance, L.rate_limit, L.dither
        k[STUCK_N], k[STUCK_MIN], k[WINDOW] = L.stuck_n, L.stuck_min_change, L.window
        k[DIR_CYCLES], k[DIR_THRESHOLD] = L.dir_cycles, L.dir_threshold
        # the model is evaluated at the mean of two readings +- this (noise sigma / sqrt 2)
        k[P_DELTA] = DIRECTION_SIGMAS * L.sensors.pressure_noise / math.sqrt(2.0)
        k[PERIOD_NS] = Ts * 1e9
        k[TS] = Ts
        # the valve's spool over one cycle with the command held: the exact step the force
        # controller's Smith predictor uses, of the same model (hal.model.valve.spool_accel)
        (a, b, c), (d, e, f) = spool_step_matrices(P.w_spool, P.z_spool, Ts)
        k[PHI:PHI + 6] = a, b, c, d, e, f
        # the command the valves hold (its spool position is computed where the spool is
        # stepped, so a report costs only these three stores)
        self.u1 = self.u2 = P.u_center
        self.armed = False  # a command has been reported: the valve state is known
        # compile (or load from numba's cache) now, never inside the first cycle
        certain_rates(2e5, 2e5, 2e5, 2e5, 1e3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.pv)
        self.forget()

    @property
    def peaks(self) -> dict[str, float]:
        """{detector: the largest statistic it saw / its limit} (1 = a fault): how close a run
        came to a false alarm (scripts/detector_stats.py)."""
        x = self.x
        return {"encoder_consistency": float(x[PK_CONSISTENCY]), "encoder_rate": float(x[PK_RATE]),
                "pressure_stuck": float(x[PK_STUCK]), "pressure_direction": float(x[PK_DIRECTION])}

    # read by tests: the spool model's positions, the direction windows' model change
    @property
    def _xs(self) -> list[float]:
        return [float(self.x[XS1]), float(self.x[XS2])]

    @property
    def _sum_m(self) -> list[float]:
        return [float(v) for v in self.x[SM0:SM0 + 4]]

    @property
    def _dir_live(self) -> bool:
        return bool(self.n[DIR_LIVE])

    def describe(self) -> list[str]:
        return self.limits.describe()

    def commanded(self, u1: float, u2: float) -> None:
        """The command the valves hold from now on (the loop reports each one it wrote)."""
        if u1 - u1 == 0.0 and u2 - u2 == 0.0:  # a non-finite command is refused (and latched) elsewhere
            self.u1 = u1
            self.u2 = u2
            self.armed = True

    def tick(self, now_ns: int) -> None:
        """Advance the spool model to this cycle's start (`tick`)."""
        tick(self.x, self.n, self.k, self.P, now_ns, self.u1, self.u2)

    def forget(self) -> None:
        """No valid reference any more (a refused sample, a gap): every history restarts."""
        forget(self.x, self.n)

    def judge(self, s: SensorSample) -> str | None:
        """The first cause this sample shows (None when plausible); every detector's state is
        updated whatever an earlier one found."""
        return self.cause_text(judge(self.x, self.n, self.k, self.rp, self.rm, self.out, self.pv, s.index, s.p11,
                                     s.p12, s.p21, s.p22, s.x1, s.x2, self.armed))

    def cause_text(self, code: int) -> str | None:
        """The text of a detector's cause code, from the values it left in `out`."""
        if code == 0:
            return None
        o = self.out
        if code == RATE_X1 or code == RATE_X2:
            lim = self.rate_limit
            return (f"encoder_rate: {'x1' if code == RATE_X1 else 'x2'} moved {o[0] * 1e6:.1f} um in one cycle "
                    f"after {o[1] * 1e6:.1f} um (growth limit {lim * 1e6:.1f} um at {self.accel:.4g} rad/s2)")
        if code == CONSISTENCY:
            tol = self.tolerance
            return (f"encoder_consistency: x1 + x2 = {o[0] * 1e6:.1f} um beyond +-{tol * 1e6:.1f} um "
                    f"(x1 = {o[1] * 1e3:.4f} mm, x2 = {o[2] * 1e3:.4f} mm)")
        j = int(o[3])
        if code == STUCK:
            return (f"pressure_stuck: {_PRESSURES[j]} read {o[4] / 1e5:.5f} bar {int(o[5])} "
                    f"times in a row (limit {self.stuck_n}; noise {self.sensors.pressure_noise:.3g} "
                    f"Pa, ADC step {self.sensors.pressure_resolution:.3g} Pa)")
        assert code == DIRECTION, code
        thr = self.dir_threshold
        return (f"pressure_direction: {_PRESSURES[j]} changed {o[4] / 1e3:+.1f} kPa over {self.window} cycles "
                f"where the model predicts {o[5] / 1e3:+.1f} kPa, {int(o[6])} cycles in a row "
                f"(limits {thr / 1e3:.3g} kPa, {self.dir_cycles} cycles)")
