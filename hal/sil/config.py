"""Config schema of the simulated plant (`sil:` section)."""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import Field, model_validator

from hal.contract import SensorNoise
from hal.model.params import ModelParams, PlantConfig, Strict, derived, plausible
from hal.sil.faults import FaultEvent

_IN_STROKE = derived("within the stroke (hal.sil.config.plant_problems)", lower=True)

_STIFF = "the plant's step must resolve it on the link's inertia (checked)"


class InitialState(Strict):
    q: Annotated[float, _IN_STROKE] = Field(
        0.0, description="initial joint angle, rad; within the stroke, |q| <= L / (2 r) (checked)")
    dq: Annotated[float, plausible(-50.0, 50.0, "the cylinders move the link at most ~1 m/s of piston speed")] = Field(
        0.0, description="initial joint velocity, rad/s; |dq| <= 50")
    pretension: Annotated[float, derived("the tensions within [F_min, F_max] (plant_problems)")] = Field(
        15.0, gt=0, description="initial tendon tension, N, split to hold the link; both "
                              "tensions within [F_min, F_max] (checked)")
    bore_pressure: Annotated[float, derived("every chamber within (0, p_supply] (plant_problems)")] = Field(
        2.0e5, gt=0, description="initial bore-side pressures, Pa abs "
                                 "(rod sides are set to give the tensions); every chamber within (0, p_supply] "
                                 "(checked)")
    pressures: list[Annotated[float, derived("within (0, p_supply] (plant_problems)", lower=True)]] | None = Field(
        None, min_length=4, max_length=4,
                                          description="[p11, p12, p21, p22], Pa abs; overrides the two above; each "
                                          "within (0, p_supply] (checked)")
    spool: list[Annotated[float, Field(ge=-1.0, le=1.0)]] = Field(
        [0.0, 0.0], min_length=2, max_length=2, description="initial normalised spool positions of valves 1 and 2, "
        "-1 .. 1")


class SensorConfig(Strict):
    pressure_noise: Annotated[float, plausible(None, 1.0e5, "1 bar is 10 % of a 10 bar sensor's range")] = Field(
        1000.0, ge=0, description="pressure noise std, Pa (0.1 % of 10 bar FS); at most 1 bar")
    pressure_min: Annotated[float, derived("below p_atm (plant_problems)")] = Field(
        0.0, ge=0, description="lowest pressure the sensor reads, Pa abs; below p_atm "
                                "(checked)")
    pressure_max: Annotated[float, plausible(None, 1.0e7,
            "transducers for pneumatics read up to tens of bar, not more")] = Field(
        1.0e6, gt=0, description="highest pressure the sensor reads, Pa abs; at least p_supply (checked), at "
        "most 100 bar")
    pressure_bits: int = Field(16, ge=1, le=32, description="ADC resolution over the pressure range")
    encoder_resolution: Annotated[float, plausible(1.0e-9, 1.0e-3, "1 nm .. 1 mm per count")] = Field(
        1.0e-6, gt=0, description="encoder count, m; 1 nm .. 1 mm")
    encoder_noise: Annotated[float, plausible(None, 1.0e-3, "at most 1 mm")] = Field(
        0.0, ge=0, description="encoder noise std before quantisation, m; at most 1 mm")

    @model_validator(mode="after")
    def _range(self):
        if self.pressure_max <= self.pressure_min:
            raise ValueError(f"pressure_max must be above pressure_min "
                             f"(got {self.pressure_max} <= {self.pressure_min})")
        return self

    def noise(self) -> SensorNoise:
        """These sensors as the watchdog's plausibility checks see them (one ADC step of the
        pressure range, the noise, the encoder count)."""
        lsb = (self.pressure_max - self.pressure_min) / (2 ** self.pressure_bits - 1)
        return SensorNoise(float(lsb), float(self.pressure_noise), float(self.encoder_resolution),
                           float(self.encoder_noise))


class ContactConfig(Strict):
    enabled: bool = Field(False, description="an environment contact is present at start")
    angle: Annotated[float | None, _IN_STROKE] = Field(
        None, description="contact angle q_c, rad: the link is blocked below it; "
                                "within the stroke (checked)")
    angle_deg: Annotated[float | None, _IN_STROKE] = Field(
        None, description="the same in degrees (give one of angle, angle_deg)")
    stiffness: Annotated[float, plausible(None, 1.0e6, "at most 1e6; " + _STIFF)] = Field(
        50.0, ge=0, description="contact stiffness k_c, N m/rad; at most 1e6, " + _STIFF)
    damping: Annotated[float, plausible(None, 1.0e4, "at most 1e4; " + _STIFF)] = Field(
        50.0, ge=0, description="contact damping d_c, N m s/rad; at most 1e4, " + _STIFF)

    @model_validator(mode="after")
    def _one_angle(self):
        if self.angle is not None and self.angle_deg is not None:
            raise ValueError("give one of angle (rad) and angle_deg, not both")
        return self

    @property
    def q_c(self) -> float:
        if self.angle is not None:
            return self.angle
        return math.radians(self.angle_deg if self.angle_deg is not None else -0.57)


class SilConfig(Strict):
    step: Annotated[float, plausible(1.0e-6, None, "below 1 us a simulated second costs minutes of CPU")] = Field(
        1.0e-5, gt=0, le=1.0e-3, description="Runge-Kutta step of the plant, s; 1 us .. 1 ms, short enough for "
        "the plant's fastest dynamics (checked, hal.model.stability)")
    seed: int = Field(1, ge=0, le=2 ** 63 - 1, description="seed of the sensor noise")
    initial: InitialState = InitialState()
    sensors: SensorConfig = SensorConfig()
    contact: ContactConfig = ContactConfig()
    faults: list[FaultEvent] = Field([], max_length=100, description="injected sensor / driver faults "
                                     "(hal.sil.faults); at most 100, as every sample is checked against each")


def plant_problems(plant: PlantConfig, sil: SilConfig, p_floor: tuple[float, str] = (0.0, "0")
                   ) -> list[tuple[list[tuple], str]]:
    """Cross-field problems of a SIL plant, as (candidate fields from the root, message) pairs.

    So that every accepted config can start: the initial angle lies inside the stroke, the
    end stops take the initial kinetic energy, both initial tensions lie inside [F_min, F_max],
    every initial chamber pressure in [p_floor, p_supply] and above 0 (p_floor: the lowest a
    run accepts, with its name), the sensors cover the range the chambers can reach, the
    contact lies inside the stroke, and RK4 is stable at `step`
    (with the contact's stiffness and damping when it is enabled at the start).
    """
    from hal.model.stability import step_problems
    from hal.sil.plant import initial_pressures

    P = ModelParams.from_config(plant)
    out: list[tuple[list[tuple], str]] = []
    ini = sil.initial
    INI = ("sil", "initial")
    if abs(ini.q) > P.q_limit:
        out.append(([INI + ("q",)], f"must lie within the stroke, |q| <= L / (2 r) = {P.q_limit:.4g} rad "
                    f"(got {ini.q:g})"))
        return out  # the rest depends on the angle
    # the end stops must take the link's initial kinetic energy before a piston reaches its
    # stroke end, against the largest torque of cylinders and gravity (PlantConfig checks they
    # hold that torque at all): measured, a 0.44 kg m2 link started at 27 rad/s left the stroke
    travel = P.q_limit - P.q_stop
    tau = P.r * (P.F_pull_max + (P.P_sup - P.P_atm) * P.A1) + P.gml
    absorbed = 0.5 * P.k_stop * travel ** 2 - tau * travel
    kinetic = 0.5 * P.J_c * ini.dq ** 2
    if kinetic > absorbed:
        out.append(([INI + ("dq",), ("plant", "link", "inertia"), ("plant", "end_stop", "stiffness")],
                    f"the link starts with 0.5 J_c dq^2 = {kinetic:.3g} J, more than the end stops take before the "
                    f"stroke end against the cylinders' largest torque: 0.5 k_stop (margin / r)^2 - {tau:.3g} N m "
                    f"x margin / r = {max(absorbed, 0.0):.3g} J (got dq {ini.dq:g} rad/s, J_c {P.J_c:.3g} kg m2)"))
    if ini.pressures is None:
        half = P.gml * math.cos(ini.q) / (2.0 * P.r)
        F = (ini.pretension + half, ini.pretension - half)
        if not all(P.F_min <= f <= P.F_max for f in F):
            out.append(([INI + ("pretension",), ("plant", "tendon", "force_min"), ("plant", "tendon", "force_max")],
                        f"the initial tensions, pretension +- gravity / (2 r) = {F[0]:.4g} and {F[1]:.4g} N, must "
                        f"lie within [F_min, F_max] = [{P.F_min:g}, {P.F_max:g}] N (got pretension "
                        f"{ini.pretension:g})"))
        p = initial_pressures(P, ini.q, ini.pretension, ini.bore_pressure)
    else:
        p = list(ini.pressures)
    lo, lo_name = p_floor
    bad = [(i, n, v) for i, (n, v) in enumerate(zip(("p11", "p12", "p21", "p22"), p))
           if not (v > 0.0 and v >= lo and v <= P.P_sup)]
    if bad:
        where = ", ".join(f"{n} = {v:.4g}" for _, n, v in bad)
        rng = f"[{lo_name} = {lo:g}, p_supply = {P.P_sup:g}] Pa" if lo > 0 else f"(0, p_supply = {P.P_sup:g}] Pa"
        if ini.pressures is not None:
            for i, n, v in bad:
                out.append(([INI + ("pressures", i)], f"{n} = {v:.4g} Pa must lie in {rng}"))
        else:
            out.append(([INI + ("bore_pressure",), INI + ("pretension",), ("plant", "gas", "p_supply")],
                        f"gives the initial chamber pressures {where} Pa; each must lie in {rng} (rod sides "
                        f"are set to make the tensions from bore_pressure {ini.bore_pressure:g} Pa)"))
    sn = sil.sensors
    S = ("sil", "sensors")
    if sn.pressure_max < P.P_sup:
        out.append(([S + ("pressure_max",), ("plant", "gas", "p_supply")],
                    f"the pressure sensors read up to {sn.pressure_max:g} Pa, below the supply p_supply = "
                    f"{P.P_sup:g} Pa: a chamber near supply would be seen wrong"))
    if sn.pressure_min >= P.P_atm:
        out.append(([S + ("pressure_min",), ("plant", "gas", "p_atm")],
                    f"the pressure sensors read from {sn.pressure_min:g} Pa, not below the ambient p_atm = "
                    f"{P.P_atm:g} Pa: a vented chamber would be seen wrong"))
    c = sil.contact
    if abs(c.q_c) > P.q_limit:
        C = ("sil", "contact", "angle" if c.angle is not None else "angle_deg")
        out.append(([C], f"the contact must lie within the stroke, |q_c| <= {P.q_limit:.4g} rad "
                    f"(got {c.q_c:.4g} rad)"))
    # the contact counts only when it is there from the start; a scenario that places it later
    # checks its own (pneuctl.experiments.scenario)
    out += step_problems(P, sil.step, c.stiffness if c.enabled else 0.0, c.damping if c.enabled else 0.0)
    return out
