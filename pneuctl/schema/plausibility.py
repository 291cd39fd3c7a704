"""The sensor plausibility checks' config, and the limits derived from it (what check-config prints).

The four detectors themselves (encoder_consistency, encoder_rate, pressure_stuck,
pressure_direction) run in the watchdog's compiled check, pneuctl/runtime/plausibility.py,
whose docstring says what each catches and how. This module holds what needs no loop and no
numba: each detector's config section under `watchdog:`, the sensor model they assume
(`watchdog.sensors` over what the driver declares, `hal.contract.SensorNoise`, over the shipped
sensors), and the arithmetic that turns those into limits (`Limits.derive`); docs/design.md,
"Sensor plausibility", gives the reasoning behind every formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

from pydantic import Field

from hal.contract import SensorNoise
from hal.model.params import ModelParams, Strict, cycle_count, plausible

# s: the shipped loop.period (docs/design.md, "Parameters"), for a watchdog built without a config
DEFAULT_PERIOD = 4.0e-4
STUCK_FALSE_ALARMS_PER_HOUR = 1.0e-3  # target of the derived pressure_stuck.cycles (4 channels)
NOISE_SIGMAS = 6.0  # a noise bound: a Gaussian exceeds 6 sigma with probability 2e-9 per sample
DIRECTION_SIGMAS = 3.0  # threshold of a window's change in sigmas of its noise (see direction_threshold)
_TENTH_OF_STROKE = "a tenth of the stroke: beyond that the check would never fire"


# --- config ------------------------------------------------------------------------------------


class SensorAssumptions(Strict):
    """The sensors the detectors assume. Fields left out come from the sensors the driver
    declares when it does (`Driver.sensor_noise`; a simulated driver: `sil.sensors`), otherwise
    from the shipped sensors (docs/design.md, "Parameters")."""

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
    cycles: Annotated[int | None, cycle_count(1.0, "a pressure frozen for a second is long past a sensor "
                                                   "fault")] = Field(
        None, ge=2, le=100000, description="bit-identical readings in a row that are a fault; default from the "
        "ADC step and the noise; at most 1 s of cycles")


class PressureDirectionConfig(Strict):
    enabled: bool = True
    window: Annotated[int, cycle_count(1.0, "the model's change over a second is no longer one valve state's")] = Field(
        25, ge=2, le=1000, description="cycles over which the measured and the model's pressure change are "
        "compared; at most 1 s of cycles")
    cycles: Annotated[int, cycle_count(1.0, "a chamber moving against its valve for a second is long past a fault")] = (
        Field(10, ge=1, le=100000, description="consecutive cycles against the model's sign that are a fault; "
              "at most 1 s of cycles"))
    threshold: Annotated[float | None, plausible(None, 1.0e6, "more than the whole supply pressure")] = Field(
        None, gt=0, description="both changes must exceed it, Pa; default 3 sqrt(2) pressure noise + 2 ADC "
        "steps; at most 10 bar")


# the shipped sensors (docs/design.md, "Parameters"): 16 bits over 0 .. 10 bar abs, 0.1 % of
# that as noise, 1 um encoders; the defaults of the simulated plant's `sil.sensors` (a test keeps the two equal)
SHIPPED_SENSORS = SensorNoise(pressure_resolution=(1.0e6 - 0.0) / (2 ** 16 - 1), pressure_noise=1000.0,
                              encoder_resolution=1.0e-6, encoder_noise=0.0)


@dataclass(frozen=True)
class SensorModel(SensorNoise):
    """Resolved sensor assumptions (every field a number)."""

    @classmethod
    def resolve(cls, given: SensorAssumptions | None, driver_sensors: SensorNoise | None = None) -> SensorModel:
        """Fields of `given` win; then the sensors the driver declares, then the shipped sensors."""
        base = driver_sensors or SHIPPED_SENSORS
        g = given or SensorAssumptions()

        def pick(v: float | None, default: float) -> float:
            return float(default if v is None else v)

        return cls(pick(g.pressure_resolution, base.pressure_resolution), pick(g.pressure_noise, base.pressure_noise),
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
