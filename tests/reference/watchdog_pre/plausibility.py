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

All thresholds are derived from the config (sensor resolution and noise, the controller's
model copy, the loop period) unless set; docs/design.md gives the reasoning and the
measured detection times and false-alarm counts (scripts/detector_stats.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import Field

from hal.contract import SensorSample
from hal.model.dynamics import chamber_pressure_rates
from hal.model.flat import flatten, unflatten
from hal.model.jit import jit, jit_outer
from hal.model.params import ModelParams, Strict, plausible
from hal.model.valve import spool_command
from hal.sil.config import SensorConfig
from pneuctl.control.force_control import spool_step_matrices

DEFAULT_PERIOD = 4.0e-4  # s: the shipped loop.period (DESIGN 5), for a watchdog built without a config
STUCK_FALSE_ALARMS_PER_HOUR = 1.0e-3  # target of the derived pressure_stuck.cycles (4 channels)
NOISE_SIGMAS = 6.0  # a noise bound: a Gaussian exceeds 6 sigma with probability 2e-9 per sample
DIRECTION_SIGMAS = 3.0  # threshold of a window's change in sigmas of its noise (see direction_threshold)
_TENTH_OF_STROKE = "a tenth of the stroke: beyond that the check would never fire"


# --- config ------------------------------------------------------------------------------------


class SensorAssumptions(Strict):
    """The sensors the detectors assume. Fields left out come from the driver's own sensor
    model when it has one (`sil.sensors`), otherwise from the shipped sensors (DESIGN 5)."""

    pressure_resolution: Annotated[float | None, plausible(None, 1.0e4, "0.1 bar per ADC step is a 7-bit "
                                   "converter on a 10 bar sensor")] = Field(
        None, gt=0, description="Pa per ADC step of the pressure sensors; at most 0.1 bar")
    pressure_noise: Annotated[float | None, plausible(None, 1.0e5, "1 bar is 10 % of a 10 bar sensor's range")] = (
        Field(None, ge=0, description="pressure noise std, Pa (white, per sample); at most 1 bar"))
    encoder_resolution: Annotated[float | None, plausible(1.0e-9, 1.0e-3, "1 nm .. 1 mm per count")] = Field(
        None, gt=0, description="encoder count, m; 1 nm .. 1 mm")
    encoder_noise: Annotated[float | None, plausible(None, 1.0e-3, "at most 1 mm")] = Field(
        None, ge=0, description="encoder noise std before quantisation, m; at most 1 mm")


class EncoderConsistencyConfig(Strict):
    enabled: bool = True
    tolerance: Annotated[float | None, plausible(None, 5.0e-3, _TENTH_OF_STROKE)] = Field(
        None, gt=0, description="largest plausible |x1 + x2|, m; default 3 encoder counts + 6 sqrt(2) encoder "
        "noise + stretch; at most 5 mm")
    stretch: Annotated[float, plausible(None, 5.0e-3, _TENTH_OF_STROKE)] = Field(
        0.0, ge=0, description="largest difference of the two tendons' elongations, m (0: the rigid tendons of "
        "the model; on a rig, the measured stretch at F_max); at most 5 mm")


class EncoderRateConfig(Strict):
    enabled: bool = True
    max_accel: Annotated[float | None, plausible(None, 1.0e7, "the link would pass its stroke in 0.5 ms")] = (
        Field(None, gt=0, description="largest joint acceleration, rad/s^2; default (largest actuator torque + "
              "gravity + external_torque) / J_c; at most 1e7"))
    external_torque: Annotated[float | None, plausible(None, 1.0e3, "1 kN m on a joint of 0.5 N m")] = Field(
        None, ge=0, description="largest torque the environment can put on the joint, N m; default the largest "
        "actuator torque; at most 1000")


class PressureStuckConfig(Strict):
    enabled: bool = True
    cycles: int | None = Field(None, ge=2, le=100000, description="bit-identical readings in a row that are a "
                               "fault; default from the ADC step and the noise")


class PressureDirectionConfig(Strict):
    enabled: bool = True
    window: int = Field(25, ge=2, le=1000, description="cycles over which the measured and the model's "
                        "pressure change are compared")
    cycles: int = Field(10, ge=1, le=100000, description="consecutive cycles against the model's sign that are "
                        "a fault")
    threshold: Annotated[float | None, plausible(None, 1.0e6, "more than the whole supply pressure")] = Field(
        None, gt=0, description="both changes must exceed it, Pa; default 3 sqrt(2) pressure noise + 2 ADC "
        "steps; at most 10 bar")


@dataclass(frozen=True)
class SensorModel:
    """Resolved sensor assumptions (every field a number)."""

    pressure_resolution: float
    pressure_noise: float
    encoder_resolution: float
    encoder_noise: float

    @classmethod
    def resolve(cls, given: SensorAssumptions | None, driver_sensors: Any = None) -> SensorModel:
        """Fields of `given` win; then the driver's sensor model (a hal.sil SensorConfig), then
        the shipped sensors."""
        base = driver_sensors if isinstance(driver_sensors, SensorConfig) else SensorConfig()
        lsb = (base.pressure_max - base.pressure_min) / (2 ** base.pressure_bits - 1)
        g = given or SensorAssumptions()

        def pick(v: float | None, default: float) -> float:
            return float(default if v is None else v)

        return cls(pick(g.pressure_resolution, lsb), pick(g.pressure_noise, base.pressure_noise),
                   pick(g.encoder_resolution, base.encoder_resolution), pick(g.encoder_noise, base.encoder_noise))


# --- derived limits ----------------------------------------------------------------------------


def consistency_tolerance(cfg: EncoderConsistencyConfig, sm: SensorModel) -> float:
    """|x1 + x2| allowed: each reading is within half a count of the truth, so the sum within
    one count; two more counts for the two channels being latched at slightly different
    instants on a rig; the noise of the sum at 6 sigma; the tendons' stretch."""
    if cfg.tolerance is not None:
        return cfg.tolerance
    return 3.0 * sm.encoder_resolution + NOISE_SIGMAS * math.sqrt(2.0) * sm.encoder_noise + cfg.stretch


def actuator_torque_max(P: ModelParams) -> float:
    """Largest torque the two cylinders can put on the rigid tendon loop, N m: one tendon at
    its largest pull (rod side at supply, bore side at atmosphere), the other at its largest
    push (the reverse), r (P_sup - P_atm) (A1 + A2)."""
    return P.r * (P.P_sup - P.P_atm) * (P.A1 + P.A2)


def max_accel(cfg: EncoderRateConfig, P: ModelParams) -> float:
    if cfg.max_accel is not None:
        return cfg.max_accel
    tau_act = actuator_torque_max(P)
    tau_ext = tau_act if cfg.external_torque is None else cfg.external_torque
    return (tau_act + P.gml + tau_ext) / P.J_c


def rate_limit(cfg: EncoderRateConfig, P: ModelParams, sm: SensorModel, Ts: float) -> float:
    """How much an encoder's step may grow from one cycle to the next, m: the piston's share
    of the largest acceleration over one cycle, r a_max Ts^2; two counts of quantisation
    (each step is off by at most one); 6 sigma of the noise of a second difference (sqrt 6)."""
    return (P.r * max_accel(cfg, P) * Ts * Ts + 2.0 * sm.encoder_resolution
            + NOISE_SIGMAS * math.sqrt(6.0) * sm.encoder_noise)


def dithers(sm: SensorModel) -> bool:
    """Noise of at least two ADC steps: a reading is then spread over many steps, and
    identical readings are improbable whatever the pressure does."""
    return sm.pressure_noise >= 2.0 * sm.pressure_resolution


def repeat_probability(n: int, sm: SensorModel) -> float:
    """Chance that n readings of a healthy, dithered sensor are bit-identical: a sum over the
    ADC steps of the chance that all n land in it, (q / (sqrt(2 pi) sigma))^(n-1) / sqrt(n)
    for Gaussian noise sigma >> step q."""
    c = sm.pressure_resolution / (math.sqrt(2.0 * math.pi) * sm.pressure_noise)
    return c ** (n - 1) / math.sqrt(n)


def stuck_cycles(cfg: PressureStuckConfig, sm: SensorModel, Ts: float) -> int:
    """Bit-identical readings in a row that are a fault. Dithered: the smallest n for which
    four channels at the loop rate give fewer than STUCK_FALSE_ALARMS_PER_HOUR expected false
    alarms. Not dithered: 4 (each repeat is then counted only while the model's flow moves
    the chamber by two ADC steps per cycle, so three such repeats in a row are six steps of
    change a healthy sensor would have shown)."""
    if cfg.cycles is not None:
        return cfg.cycles
    if not dithers(sm):
        return 4
    per_sample = STUCK_FALSE_ALARMS_PER_HOUR / (4.0 * 3600.0 / Ts)
    n = 3
    while repeat_probability(n, sm) > per_sample and n < 1000:
        n += 1
    return n


def direction_threshold(cfg: PressureDirectionConfig, sm: SensorModel) -> float:
    """A window's measured change D is the difference of two readings: noise sqrt(2) sigma.
    The model's change M must exceed the threshold (so its sign means something) and D must
    exceed it the other way, so noise alone must move D by more than |M| + threshold, twice
    the threshold: 6 sqrt(2) sigma at 3 sqrt(2) sigma, 1e-9 per cycle, and for `cycles`
    cycles in a row (each D has its own two readings). Two ADC steps for the quantisation."""
    if cfg.threshold is not None:
        return cfg.threshold
    return DIRECTION_SIGMAS * math.sqrt(2.0) * sm.pressure_noise + 2.0 * sm.pressure_resolution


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


@dataclass(frozen=True)
class Limits:
    """Every derived limit of the four detectors (what check-config shows)."""

    sensors: SensorModel
    on: dict[str, bool]
    tolerance: float  # m, |x1 + x2|
    accel: float  # rad/s^2
    rate_limit: float  # m, growth of an encoder's step per cycle
    dither: bool
    stuck_n: int  # bit-identical readings that are a fault
    stuck_min_change: float  # Pa per cycle the model must predict when the sensor does not dither
    window: int
    dir_cycles: int
    dir_threshold: float  # Pa

    @classmethod
    def derive(cls, consistency: EncoderConsistencyConfig, rate: EncoderRateConfig, stuck: PressureStuckConfig,
               direction: PressureDirectionConfig, P: ModelParams, Ts: float, sm: SensorModel) -> Limits:
        on = {"encoder_consistency": consistency.enabled, "encoder_rate": rate.enabled,
              "pressure_stuck": stuck.enabled, "pressure_direction": direction.enabled}
        return cls(sm, on, consistency_tolerance(consistency, sm), max_accel(rate, P), rate_limit(rate, P, sm, Ts),
                   dithers(sm), stuck_cycles(stuck, sm, Ts), 2.0 * sm.pressure_resolution, direction.window,
                   direction.cycles, direction_threshold(direction, sm))

    def describe(self) -> list[str]:
        """One line per detector, for check-config."""
        sm = self.sensors

        def off(name: str) -> str:
            return "" if self.on[name] else " (off)"

        flow = "" if self.dither else "; the noise does not dither the ADC: repeats count only with flow"
        return [
            f"encoder_consistency  |x1 + x2| <= {self.tolerance * 1e6:.2f} um{off('encoder_consistency')}",
            f"encoder_rate         an encoder's step grows <= {self.rate_limit * 1e6:.2f} um per cycle (a_max "
            f"{self.accel:.4g} rad/s2){off('encoder_rate')}",
            f"pressure_stuck       {self.stuck_n} bit-identical readings (ADC step {sm.pressure_resolution:.4g} Pa, "
            f"noise {sm.pressure_noise:.4g} Pa{flow}){off('pressure_stuck')}",
            f"pressure_direction   against the model by > {self.dir_threshold / 1e3:.3g} kPa over "
            f"{self.window} cycles, {self.dir_cycles} cycles in a row{off('pressure_direction')}",
        ]


class SensorChecks:
    """The four detectors' state and limits; the watchdog calls `tick` every cycle, then
    `judge` for a sample that passed its plain checks or `forget` for one that did not."""

    def __init__(self, limits: Limits, P: ModelParams, Ts: float = DEFAULT_PERIOD):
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
        # the model is evaluated at the mean of two readings +- this (noise sigma / sqrt 2)
        self._p_delta = DIRECTION_SIGMAS * L.sensors.pressure_noise / math.sqrt(2.0)
        self._period_ns = Ts * 1e9
        # the valve's spool over one cycle with the command held: the exact step the force
        # controller's Smith predictor uses, of the same model (hal.model.valve.spool_accel)
        (a, b, c), (d, e, f) = spool_step_matrices(P.w_spool, P.z_spool, Ts)
        self._phi = (a, b, c, d, e, f)
        self._xs = [0.0, 0.0]  # spool positions now (normalised), from the commands the valves held
        self._vs = [0.0, 0.0]
        self._xs_prev = [0.0, 0.0]  # at the previous cycle
        self._cmd = (spool_command.py_func(P.u_center, P), spool_command.py_func(P.u_center, P))
        self.armed = False  # a command has been reported: the valve state is known
        self._now_ns: int | None = None
        # compile (or load from numba's cache) now, never inside the first cycle
        self._pv = flatten(P)
        certain_rates(2e5, 2e5, 2e5, 2e5, 1e3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self._pv)
        # the largest statistic each detector saw, as a fraction of its limit (1 = a fault):
        # how close a run came to a false alarm (scripts/detector_stats.py)
        # (attributes, not a dict: four dict look-ups per cycle cost ~0.3 us)
        self._pk_consistency = self._pk_rate = self._pk_stuck = self._pk_direction = 0.0
        self._xm1 = self._xm2 = 0.0
        self.forget()

    @property
    def peaks(self) -> dict[str, float]:
        """{detector: the largest statistic it saw / its limit} (1 = a fault)."""
        return {"encoder_consistency": self._pk_consistency, "encoder_rate": self._pk_rate,
                "pressure_stuck": self._pk_stuck, "pressure_direction": self._pk_direction}

    def describe(self) -> list[str]:
        return self.limits.describe()

    # --- valve state -------------------------------------------------------------------------
    def commanded(self, u1: float, u2: float) -> None:
        """The command the valves hold from now on (the loop reports each one it wrote)."""
        P = self.P
        if u1 - u1 == 0.0 and u2 - u2 == 0.0:  # a non-finite command is refused (and latched) elsewhere
            self._cmd = (spool_command.py_func(u1, P), spool_command.py_func(u2, P))
            self.armed = True

    def tick(self, now_ns: int) -> None:
        """Advance the spool model to this cycle's start: the valves held the last command for
        every cycle slot since the last tick, missed ones included. The slots are counted from
        the start times, so a wake-up later than half a period can shift the model by one
        cycle of spool travel for a few cycles: small against the direction check's threshold
        and persistence (in lockstep the count is exact)."""
        last = self._now_ns
        self._now_ns = now_ns
        xp, xs = self._xs_prev, self._xs
        xp[0], xp[1] = xs[0], xs[1]
        if last is None:
            return  # the first cycle: the spool is where it started
        n = round((now_ns - last) / self._period_ns)
        n = 1 if n < 1 else (64 if n > 64 else n)  # after 64 cycles (26 ms) it has settled anyway
        a, b, c, d, e, f = self._phi
        xs, vs = self._xs, self._vs
        c1, c2 = self._cmd
        x1, v1, x2, v2 = xs[0], vs[0], xs[1], vs[1]
        for _ in range(n):  # written out for both valves: this runs every cycle
            x1, v1 = a * x1 + b * v1 + c * c1, d * x1 + e * v1 + f * c1
            x2, v2 = a * x2 + b * v2 + c * c2, d * x2 + e * v2 + f * c2
        xs[0], vs[0], xs[1], vs[1] = x1, v1, x2, v2

    # --- samples -----------------------------------------------------------------------------
    def forget(self) -> None:
        """No valid reference any more (a refused sample, a gap): every history restarts."""
        self._index: int | None = None
        self._have_x = False  # _x1, _x2: the last readings the encoder checks accepted
        self._x1 = self._x2 = 0.0
        self._have_d = False  # _d1, _d2: the steps into them
        self._d1 = self._d2 = 0.0
        self._v1 = self._v2 = 0.0  # piston velocities of the last accepted step
        self._have_p = False
        self._p = (0.0, 0.0, 0.0, 0.0)
        self._same = [0, 0, 0, 0]  # bit-identical readings in a row, beyond the first
        self._dir_live = False  # the direction windows hold a consistent history
        self._sum_m = [0.0, 0.0, 0.0, 0.0]  # the model's change over each window

    def judge(self, s: SensorSample) -> str | None:
        """The first cause this sample shows (None when plausible); every detector's state is
        updated whatever an earlier one found."""
        fresh = self._index is not None and s.index == self._index + 1
        if not fresh:
            self.forget()
        self._index = s.index
        cause = self._encoders(s.x1, s.x2)
        p = (s.p11, s.p12, s.p21, s.p22)
        if self._have_p and (self.on_stuck or self.on_direction):  # switched off: no cost either
            c = self._pressures(p)
            if cause is None:
                cause = c
        self._p = p
        self._have_p = True
        return cause

    def _encoders(self, x1: float, x2: float) -> str | None:
        cause = None
        have_d = self._have_x
        d1, d2 = x1 - self._x1, x2 - self._x2
        if have_d and self._have_d:
            lim = self.rate_limit
            g1 = abs(d1) - abs(self._d1)
            g2 = abs(d2) - abs(self._d2)
            g = g1 if g1 > g2 else g2
            if g > self._pk_rate * lim:
                self._pk_rate = g / lim
            if self.on_rate and g > lim:
                name, d, dp = ("x1", d1, self._d1) if g1 >= g2 else ("x2", d2, self._d2)
                cause = (f"encoder_rate: {name} moved {d * 1e6:.1f} um in one cycle after {dp * 1e6:.1f} um "
                         f"(growth limit {lim * 1e6:.1f} um at {self.accel:.4g} rad/s2)")
        e = x1 + x2
        tol = self.tolerance
        if abs(e) > self._pk_consistency * tol:
            self._pk_consistency = abs(e) / tol
        if cause is None and self.on_consistency and abs(e) > tol:
            cause = (f"encoder_consistency: x1 + x2 = {e * 1e6:.1f} um beyond +-{tol * 1e6:.1f} um "
                     f"(x1 = {x1 * 1e3:.4f} mm, x2 = {x2 * 1e3:.4f} mm)")
        if cause is not None:
            # a reading an encoder check refused is no reference, nor is the step out of it:
            # the model keeps the last good pistons, and the next reading starts afresh
            self._have_x = self._have_d = False
            self._xm1, self._xm2 = self._x1, self._x2
            return cause
        if have_d:
            self._d1, self._d2 = d1, d2
            self._v1, self._v2 = d1 / self.Ts, d2 / self.Ts
            self._xm1, self._xm2 = x1 - 0.5 * d1, x2 - 0.5 * d2  # the pistons mid-cycle
        else:
            self._xm1, self._xm2 = x1, x2
        self._have_d = have_d
        self._x1, self._x2 = x1, x2
        self._have_x = True
        return None

    def _pressures(self, p: tuple[float, float, float, float]) -> str | None:
        cause = None
        pp = self._p
        Ts = self.Ts
        armed = self.armed
        if armed and (self.on_direction or not self.dither):
            # the model's change over this cycle, as far as its sign is certain (certain_rates)
            xs, xs0 = self._xs, self._xs_prev
            r = certain_rates(0.5 * (p[0] + pp[0]), 0.5 * (p[1] + pp[1]), 0.5 * (p[2] + pp[2]), 0.5 * (p[3] + pp[3]),
                              self._p_delta, self._xm1, self._xm2, self._v1, self._v2, 0.5 * (xs[0] + xs0[0]),
                              0.5 * (xs[1] + xs0[1]), self._pv)
            m = (r[0] * Ts, r[1] * Ts, r[2] * Ts, r[3] * Ts)
        else:
            m = (0.0, 0.0, 0.0, 0.0)
        if self.on_stuck and (p[0] == pp[0] or p[1] == pp[1] or p[2] == pp[2] or p[3] == pp[3]):
            same = self._same
            n_rep = self.stuck_n - 1
            dither = self.dither
            for j in range(4):
                if p[j] == pp[j]:
                    if dither or (armed and abs(m[j]) >= self.stuck_min_change):
                        same[j] += 1
                        if same[j] >= n_rep and cause is None:
                            cause = (f"pressure_stuck: {_PRESSURES[j]} read {p[j] / 1e5:.5f} bar {same[j] + 1} "
                                     f"times in a row (limit {self.stuck_n}; noise {self.sensors.pressure_noise:.3g} "
                                     f"Pa, ADC step {self.sensors.pressure_resolution:.3g} Pa)")
                else:
                    same[j] = 0
            top = max(same)
            if top > self._pk_stuck * n_rep:
                self._pk_stuck = top / n_rep
        elif self.on_stuck:
            # no reading repeated (nearly every cycle: the noise dithers the ADC): every run ends,
            # and a top of 0 never raises the peak
            same = self._same
            same[0] = same[1] = same[2] = same[3] = 0
        if not (armed and self.on_direction):
            return cause
        # direction: ring_p[i] holds the reading W cycles ago (or at the start of the history),
        # ring_m[i] the model's change of that cycle; M and D span the same cycles
        W = self.window
        if not self._dir_live:
            self._ring_p = [[pp[j]] * W for j in range(4)]
            self._ring_m = [[0.0] * W for _ in range(4)]
            self._sum_m = [0.0, 0.0, 0.0, 0.0]
            self._against = [0, 0, 0, 0]
            self._slot = 0
            self._dir_live = True
        i = self._slot
        self._slot = i + 1 if i + 1 < W else 0
        thr = self.dir_threshold
        against = self._against
        sum_m, rings_m, rings_p = self._sum_m, self._ring_m, self._ring_p
        for j in range(4):
            ring_m, ring_p = rings_m[j], rings_p[j]
            mj, pj = m[j], p[j]
            M = sum_m[j] + mj - ring_m[i]  # the model's change over the last W cycles
            sum_m[j] = M
            D = pj - ring_p[i]  # the measured change over the same cycles
            ring_m[i] = mj
            ring_p[i] = pj
            if (M > thr and D < -thr) or (M < -thr and D > thr):
                against[j] += 1
                if against[j] >= self.dir_cycles and cause is None:
                    cause = (f"pressure_direction: {_PRESSURES[j]} changed {D / 1e3:+.1f} kPa over {W} cycles "
                             f"where the model predicts {M / 1e3:+.1f} kPa, {against[j]} cycles in a row "
                             f"(limits {thr / 1e3:.3g} kPa, {self.dir_cycles} cycles)")
            else:
                against[j] = 0
        top = max(against)
        if top > self._pk_direction * self.dir_cycles:
            self._pk_direction = top / self.dir_cycles
        return cause
