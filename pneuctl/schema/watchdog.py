"""The `watchdog:` section: the watchdog's limits and fault policy, and its sensor plausibility
checks' settings; `plausibility_limits` derives the checks' limits from it (what check-config
prints, and what the runtime's watchdog, pneuctl/runtime/watchdog.py, is built with)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field

from hal.model.params import ModelParams, Strict, cycle_count, derived, plausible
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


_STALE = "a sensor frozen longer than 0.1 s leaves the controller blind while the joint can cross its stroke"
_FAULT_SOON = "a fault condition held longer than this is no glitch but a loop that runs unchecked"
_CLEAR = "a reset that needs more than 10 s of clean samples is one an operator cannot wait for"


class WatchdogConfig(Strict):
    stale_cycles: Annotated[int, cycle_count(0.1, _STALE)] = Field(
        3, ge=1, le=100_000, description="consecutive samples with a repeated sequence number; at most 0.1 s "
        "of cycles")
    pressure_min: Annotated[float, derived("below plant.gas.p_atm (Config._can_start)")] = Field(
        0.5e5, ge=0, description="lowest plausible chamber pressure, Pa abs; below p_atm")
    pressure_margin: Annotated[float, derived("at most p_supply (Config._can_start)")] = Field(
        0.5e5, ge=0, description="highest plausible pressure above supply, Pa; at most p_supply")
    stroke_margin: Annotated[float, derived("below half the stroke (Config._can_start)")] = Field(
        0.0, ge=0, description="allowed piston travel beyond +-L/2, m; below L/2, or a piston twice its stroke "
        "out passes")
    late_after: Annotated[float, plausible(None, 1.0, "a cycle a second late is a stopped loop")] = Field(
        2.0e-4, gt=0, description="a cycle starting this much after its deadline is late, s; at most 1 s")
    late_cycles: Annotated[int, cycle_count(10.0, _FAULT_SOON)] = Field(
        25, ge=1, le=10_000_000, description="fault after this many consecutive late cycles; at most 10 s of "
        "cycles")
    late_max: Annotated[float, plausible(None, 10.0, "a cycle later than that is a stopped loop, not a late "
                                         "one (a rig keeps 5 ms; the SIL configs' 0.1 s allows the host's "
                                         "stalls)")] = Field(
        5.0e-3, gt=0, description="fault on one cycle later than this, s; at most 10 s")
    clear_cycles: Annotated[int, cycle_count(10.0, _CLEAR)] = Field(
        25, ge=1, le=10_000_000, description="a reset clears only after this many clean cycles; at most 10 s "
        "of cycles")
    transient_cycles: Annotated[int, cycle_count(1.0, _FAULT_SOON)] = Field(
        3, ge=1, le=10_000_000, description="fault after this many consecutive cycles with a transient driver "
        "error (a lost or late frame); at most 1 s of cycles")
    transient_max: Annotated[int, derived("at most the cycles in transient_window (Config._can_start)")] = Field(
        25, ge=1, le=MAX_TRANSIENT, description="fault after this many transient driver errors within "
        f"transient_window; at most {MAX_TRANSIENT} and at most the cycles of the window")
    transient_window: Annotated[float, plausible(None, 60.0, "errors a minute apart are no burst")] = Field(
        1.0, gt=0, description="window of transient_max, s; at most 60 s")
    on_fault: Literal["stop", "hold"] = Field("stop", description="stop the run after a fault (once stop_delay "
                                              "of it is recorded), or hold in FAULT until a reset")
    stop_delay: Annotated[float, plausible(None, 10.0, "a run that goes on 10 s after its fault records "
                                           "nothing more about it")] = Field(
        0.5, ge=0, description="s of FAULT recorded before a run stops on a fault; at most 10 s")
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
