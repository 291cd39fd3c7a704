"""Config schema of the simulated plant (`sil:` section)."""

from __future__ import annotations

import math

from pydantic import Field, model_validator

from hal.model.params import Strict
from hal.sil.faults import FaultEvent


class InitialState(Strict):
    q: float = Field(0.0, description="initial joint angle, rad")
    dq: float = Field(0.0, description="initial joint velocity, rad/s")
    pretension: float = Field(15.0, gt=0, description="initial tendon tension, N, split to hold the link")
    bore_pressure: float = Field(2.0e5, gt=0, description="initial bore-side pressures, Pa abs "
                                 "(rod sides are set to give the tensions)")
    pressures: list[float] | None = Field(None, min_length=4, max_length=4,
                                          description="[p11, p12, p21, p22], Pa abs; overrides the two above")
    spool: list[float] = Field([0.0, 0.0], min_length=2, max_length=2,
                               description="initial normalised spool positions of valves 1 and 2")


class SensorConfig(Strict):
    pressure_noise: float = Field(1000.0, ge=0, description="pressure noise std, Pa (0.1 % of 10 bar FS)")
    pressure_min: float = Field(0.0, ge=0, description="lowest pressure the sensor reads, Pa abs")
    pressure_max: float = Field(1.0e6, gt=0, description="highest pressure the sensor reads, Pa abs")
    pressure_bits: int = Field(16, ge=1, le=32, description="ADC resolution over the pressure range")
    encoder_resolution: float = Field(1.0e-6, gt=0, description="encoder count, m")
    encoder_noise: float = Field(0.0, ge=0, description="encoder noise std before quantisation, m")

    @model_validator(mode="after")
    def _range(self):
        if self.pressure_max <= self.pressure_min:
            raise ValueError(f"pressure_max must be above pressure_min "
                             f"(got {self.pressure_max} <= {self.pressure_min})")
        return self


class ContactConfig(Strict):
    enabled: bool = Field(False, description="an environment contact is present at start")
    angle: float | None = Field(None, description="contact angle q_c, rad: the link is blocked below it")
    angle_deg: float | None = Field(None, description="the same in degrees (give one of angle, angle_deg)")
    stiffness: float = Field(50.0, ge=0, description="contact stiffness k_c, N m/rad")
    damping: float = Field(50.0, ge=0, description="contact damping d_c, N m s/rad")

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
    step: float = Field(1.0e-5, gt=0, le=1.0e-3, description="Runge-Kutta step of the plant, s")
    seed: int = Field(1, ge=0, description="seed of the sensor noise")
    initial: InitialState = InitialState()
    sensors: SensorConfig = SensorConfig()
    contact: ContactConfig = ContactConfig()
    faults: list[FaultEvent] = Field([], max_length=100, description="injected sensor / driver faults "
                                     "(hal.sil.faults); at most 100, as every sample is checked against each")
