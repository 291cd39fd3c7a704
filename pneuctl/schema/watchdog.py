"""The `watchdog:` section: the watchdog's limits and fault policy, and its sensor plausibility
checks' settings; `plausibility_limits` derives the checks' limits from it (what check-config
prints, and what the runtime's watchdog, pneuctl/runtime/watchdog.py, is built with)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from hal.model.params import ModelParams, Strict
from hal.registry import sensor_noise
from pneuctl.schema.plausibility import (
    EncoderConsistencyConfig,
    EncoderRateConfig,
    Limits,
    PressureDirectionConfig,
    PressureStuckConfig,
    SensorAssumptions,
    SensorModel,
)

MAX_TRANSIENT = 10000  # transient_max's bound: the compiled watchdog keeps a ring of that many error times


class WatchdogConfig(Strict):
    stale_cycles: int = Field(3, ge=1, description="consecutive samples with a repeated sequence number")
    pressure_min: float = Field(0.5e5, ge=0, description="lowest plausible chamber pressure, Pa abs")
    pressure_margin: float = Field(0.5e5, ge=0, description="highest plausible pressure above supply, Pa")
    stroke_margin: float = Field(0.0, ge=0, description="allowed piston travel beyond +-L/2, m")
    late_after: float = Field(2.0e-4, gt=0, description="a cycle starting this much after its deadline is late, s")
    late_cycles: int = Field(25, ge=1, description="fault after this many consecutive late cycles")
    late_max: float = Field(5.0e-3, gt=0, description="fault on one cycle later than this, s")
    clear_cycles: int = Field(25, ge=1, description="a reset clears only after this many clean cycles")
    transient_cycles: int = Field(3, ge=1, description="fault after this many consecutive cycles with a "
                                  "transient driver error (a lost or late frame)")
    transient_max: int = Field(25, ge=1, le=MAX_TRANSIENT, description="fault after this many transient driver "
                               f"errors within transient_window; at most {MAX_TRANSIENT}")
    transient_window: float = Field(1.0, gt=0, description="window of transient_max, s")
    on_fault: Literal["stop", "hold"] = Field("stop", description="stop the run after a fault (once stop_delay "
                                              "of it is recorded), or hold in FAULT until a reset")
    stop_delay: float = Field(0.5, ge=0, description="s of FAULT recorded before a run stops on a fault")
    soft_limit: bool = Field(True, description="a fault when the measured angle leaves the joint's soft angle "
                             "limits (pneuctl/control/limits.py), so no end stop is reached under control")
    # analytic redundancy of the sensors (pneuctl/runtime/plausibility.py; docs/design.md, "Sensor plausibility")
    sensors: SensorAssumptions = Field(SensorAssumptions(), description="the sensors the plausibility checks "
                                       "assume; left out: the sensors the driver declares (sil.sensors for a "
                                       "simulated one) or the shipped sensors")
    encoder_consistency: EncoderConsistencyConfig = EncoderConsistencyConfig()
    encoder_rate: EncoderRateConfig = EncoderRateConfig()
    pressure_stuck: PressureStuckConfig = PressureStuckConfig()
    pressure_direction: PressureDirectionConfig = PressureDirectionConfig()


def plausibility_limits(cfg: WatchdogConfig, P: ModelParams, period: float,
                        sensors: SensorModel | None = None) -> Limits:
    """The derived limits of the sensor plausibility checks of this watchdog config."""
    sm = sensors or SensorModel.resolve(cfg.sensors)
    return Limits.derive(cfg.encoder_consistency, cfg.encoder_rate, cfg.pressure_stuck, cfg.pressure_direction,
                         P, period, sm)


def sensor_model_of(cfg: Any) -> SensorModel:
    """The sensors the watchdog of the validated root config `cfg` assumes: `watchdog.sensors`
    over the sensors its driver declares (`sil.sensors` for a simulated one) over the shipped
    ones."""
    return SensorModel.resolve(cfg.watchdog.sensors, sensor_noise(cfg.driver, cfg))
