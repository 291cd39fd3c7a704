"""Config schema of the control chain (`controller:`) and the supervisor (`supervisor:`).

Defaults are the paper's simulation parameters (section IV-A) where it gives them.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, model_validator

from hal.model.params import Strict, derived, plausible

# the reasons of the bounds that depend on other sections; pneuctl/schema/gains.py checks them
_LIMITS = "the joint's limits (pneuctl/control/limits.py, Config._can_start)"
_NYQUIST = ("K_p + K_d / max(derivative_filter, Ts) < 2 / (K_O Ts): the PID's gain at the loop's Nyquist "
            "frequency times the observer's there stays below 1 (Config._can_start)")
_TANK = "lower < initial <= upper <= the work the cylinders can do over the stroke (Config._can_start)"
_PER_CYCLE = "what the force loop may change per cycle, from Ts and F_max - F_min (Config._can_start)"
_RAD = "a band of a radian is most of the joint's range"
_SUPERVISOR_TIME = "longer than a scenario's phase: a typing error"


class ImpedanceConfig(Strict):
    stiffness: Annotated[float, derived(_LIMITS)] = Field(
        0.25, ge=0, description="k_imp, N m/rad (paper: 0.25 in simulation, 0.5 on the rig)")
    damping_ratio: Annotated[float | None, derived(_LIMITS)] = Field(
        None, ge=0, description="d_imp as a damping ratio: d = 2 zeta sqrt(k J_c)")
    damping: Annotated[float | None, derived(_LIMITS)] = Field(None, ge=0, description="d_imp in N m s/rad")

    @model_validator(mode="after")
    def _one_damping(self):
        if self.damping_ratio is not None and self.damping is not None:
            raise ValueError("give one of damping_ratio and damping (N m s/rad), not both")
        if self.damping_ratio is None and self.damping is None:
            object.__setattr__(self, "damping_ratio", 0.7)  # the paper's d_imp = 0.7, read as a ratio
        return self


class TorquePIDConfig(Strict):
    kp: Annotated[float, derived(_NYQUIST)] = Field(0.56, ge=0, description="K_p (paper 0.56)")
    kd: Annotated[float, derived(_NYQUIST)] = Field(0.03, ge=0, description="K_d, s (paper 0.03)")
    ki: Annotated[float, derived("K_i Ts <= 1: the integral adds at most the whole error per cycle "
                                 "(Config._can_start)")] = Field(180.0, ge=0, description="K_i, 1/s (paper 180)")
    derivative_filter: Annotated[float, plausible(None, 1.0, "a derivative filtered over a second is no "
                                                  "derivative")] = Field(
        0.02, ge=0, description="time constant of the derivative's low-pass, s (0 = the paper's unfiltered "
        "derivative); at most 1 s")
    feedforward: float = Field(0.1, ge=0, le=1, description="fraction of -tau_d_f added to the output "
                               "(the static motor torque a contact torque needs); 0 = the paper's PID; 0.1 "
                               "takes the 5 Hz peak from 1.092 to 1.080 and the phase lag from 13.8 to 12.6 deg")
    reference_filter: bool = Field(True, description="pass tau_d_f through the observer's lag before the error, "
                                   "so the true contact torque (not the estimate) follows it")


class ObserverConfig(Strict):
    gain: Annotated[float, derived("K_O Ts <= 0.5: an observer faster than that follows the sensor noise "
                                   "(Config._can_start)")] = Field(40.0, gt=0, description="K_O, 1/s (paper 40)")


class EstimatorConfig(Strict):
    velocity_cutoff: Annotated[float, derived("below the loop's Nyquist frequency 1 / (2 Ts) "
                                              "(Config._can_start)")] = Field(
        150.0, gt=0, description="cutoff of the q_dot filter (two first-order stages), Hz; below 1 / (2 Ts)")


class TankConfig(Strict):
    """The paper gives no tank energies. Sizing rule used here: the budget T_u - T_l is the
    energy the torque controller may inject beyond what it takes back, and after a contact
    loss the impedance spring has to absorb it: 1/2 k_imp dq^2 = 3 mJ for k_imp = 0.25 N m/rad
    allows dq ~ 0.15 rad. Tracking in contact at 2-8 Hz needs ~1.5 mJ of it (measured in SIL)."""

    initial: Annotated[float, derived(_TANK)] = Field(0.004, gt=0, description="initial tank energy T(0), J")
    lower: Annotated[float, derived(_TANK)] = Field(0.001, ge=0, description="lower bound T_l, J: no injection "
                                                    "below it")
    upper: Annotated[float, derived(_TANK)] = Field(0.004, gt=0, description="upper bound T_u, J: no storage "
                                                    "above it; at most the work the cylinders can do over the stroke")

    @model_validator(mode="after")
    def _order(self):
        if not self.lower < self.initial <= self.upper:
            raise ValueError(f"need lower < initial <= upper (got {self.lower}, {self.initial}, {self.upper})")
        return self


class ShapingConfig(Strict):
    band: Annotated[float, plausible(None, 1.0, _RAD)] = Field(
        0.01, ge=0, description="robustness band Delta_q_s1, rad (paper 0.01); at most 1 rad")
    width: Annotated[float, plausible(None, 1.0, _RAD)] = Field(
        0.05, gt=0, description="transition width d_max, rad (paper 0.05); at most 1 rad")


class AllocationConfig(Strict):
    pretension: Annotated[float | None, derived("inside (F_min, F_max) of the controller's model "
                                                "(Config._can_start)")] = Field(
        None, gt=0, description="F_P, N; default: the middle of [F_min, F_max]")


class ForceControlConfig(Strict):
    surface_gain: Annotated[float, derived(_PER_CYCLE)] = Field(
        150.0, gt=0, description="lambda of the sliding surface, 1/s; lambda Ts <= 1")
    switching_gain: Annotated[float, derived(_PER_CYCLE)] = Field(
        300.0, ge=0, description="K, N/s; K Ts at most F_max - F_min")
    boundary_layer: Annotated[float, derived(_PER_CYCLE)] = Field(
        3.0, gt=0, description="Phi, N: wider than the force noise of the pressure sensors (~0.1 N rms), so the "
        "valves do not chatter on it; at most F_max - F_min")
    rate_filter: Annotated[float, plausible(None, 1.0, "a force rate filtered over a second is no rate")] = Field(
        0.002, ge=0, description="time constant of the dF_d/dt low-pass, s; at most 1 s")
    integral_gain: Annotated[float, derived(_PER_CYCLE)] = Field(
        15625.0, ge=0, description="integral action on S, 1/s^2: (lambda + K / Phi)^2 / 4 "
                                 "makes the PI on the predicted loop critically damped (two poles at 125 1/s); "
                                 "0 = the plain sliding-mode law")
    leak_model: bool = Field(True, description="invert the valve's net area with the closing paths' centre leak "
                             "(no dead zone, no gain kink at the centre); false = opening paths only")
    spool_model: bool = Field(True, description="Smith predictor with the valve's spool model: act on the tension "
                              "the commands already sent will still deliver (false = the spool lag unmodelled)")
    reference_lead: bool = Field(True, description="with spool_model: aim at F_d + (2 zeta / w_spool + Ts / 2) "
                                 "dF_d/dt, the spool's equivalent delay, so the tension does not lag F_d by it")


class ControllerConfig(Strict):
    impedance: ImpedanceConfig = ImpedanceConfig()
    torque_pid: TorquePIDConfig = TorquePIDConfig()
    observer: ObserverConfig = ObserverConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    tank: TankConfig = TankConfig()
    shaping: ShapingConfig = ShapingConfig()
    allocation: AllocationConfig = AllocationConfig()
    force: ForceControlConfig = ForceControlConfig()
    model: dict = Field({}, description="the controller's own copy of the physical parameters: "
                        "keys of `plant:` that differ from the plant (to study model mismatch)")

    @model_validator(mode="before")
    @classmethod
    def _moved(cls, data):
        if isinstance(data, dict) and "safe_voltage" in data:
            raise ValueError("safe_voltage moved to plant.valve.safe_voltage: one safe command, owned by the "
                             "valves' config, for every fault and exit path")
        return data


class SupervisorConfig(Strict):
    mode: Literal["unified", "impedance"] = Field("unified", description="unified: the paper's torque/impedance "
                                                  "control with contact recognition; impedance: pure impedance "
                                                  "(no contact recognition, the PID stays off)")
    contact_threshold: Annotated[float, derived("below tau_max of the controller's model, or no contact is "
                                                "ever recognised (Config._can_start)")] = Field(
        0.15, gt=0, description="|tau_ext_hat| for contact recognition, N m (paper 0.15); below tau_max")
    contact_time: Annotated[float, plausible(None, 10.0, _SUPERVISOR_TIME)] = Field(
        0.2, ge=0, description="Delta_t the threshold must be exceeded, s (paper 0.2); at most 10 s")
    epsilon: Annotated[float, plausible(None, 0.1, "0.1 rad (6 deg) into a contact presses it with k_imp x "
                                        "0.1 rad: a set point, not a depth")] = Field(
        math.pi / 180.0, ge=0, description="set point depth q_c - eps into the contact, rad; at most 0.1 rad")
    fade_rate: Annotated[float, derived("lambda Ts <= 1: the fade moves at most the whole way per cycle "
                                        "(Config._can_start)")] = Field(
        2000.0, gt=0, description="lambda of the fading function (27), 1/s (paper 2000)")
    hold_time: Annotated[float, plausible(None, 60.0, _SUPERVISOR_TIME)] = Field(
        1.0, ge=0, description="time to hold position after a contact loss, s; at most 60 s")
    realign_time: Annotated[float, plausible(None, 60.0, _SUPERVISOR_TIME)] = Field(
        1.0, gt=0, description="time to realign q_d with q_d2 after the hold, s; at most 60 s")
