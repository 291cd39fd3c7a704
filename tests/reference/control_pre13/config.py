"""Config schema of the control chain (`controller:`) and the supervisor (`supervisor:`).

Defaults are the paper's simulation parameters (section IV-A) where it gives them.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from hal.model.params import Strict


class ImpedanceConfig(Strict):
    stiffness: float = Field(0.25, ge=0, description="k_imp, N m/rad (paper: 0.25 in simulation, 0.5 on the rig)")
    damping_ratio: float | None = Field(None, ge=0, description="d_imp as a damping ratio: d = 2 zeta sqrt(k J_c)")
    damping: float | None = Field(None, ge=0, description="d_imp in N m s/rad")

    @model_validator(mode="after")
    def _one_damping(self):
        if self.damping_ratio is not None and self.damping is not None:
            raise ValueError("give one of damping_ratio and damping (N m s/rad), not both")
        if self.damping_ratio is None and self.damping is None:
            object.__setattr__(self, "damping_ratio", 0.7)  # the paper's d_imp = 0.7, read as a ratio
        return self


class TorquePIDConfig(Strict):
    kp: float = Field(0.56, ge=0, description="K_p (paper 0.56)")
    kd: float = Field(0.03, ge=0, description="K_d, s (paper 0.03)")
    ki: float = Field(180.0, ge=0, description="K_i, 1/s (paper 180)")
    derivative_filter: float = Field(0.02, ge=0, description="time constant of the derivative's low-pass, s "
                                     "(0 = the paper's unfiltered derivative)")
    feedforward: float = Field(0.0, ge=0, le=1, description="fraction of -tau_d_f added to the output "
                               "(the static motor torque a contact torque needs); 0 = the paper's PID")
    reference_filter: bool = Field(True, description="pass tau_d_f through the observer's lag before the error, "
                                   "so the true contact torque (not the estimate) follows it")


class ObserverConfig(Strict):
    gain: float = Field(40.0, gt=0, description="K_O, 1/s (paper 40)")


class EstimatorConfig(Strict):
    velocity_cutoff: float = Field(150.0, gt=0, description="cutoff of the q_dot filter (two first-order stages), Hz")


class TankConfig(Strict):
    """The paper gives no tank energies. Sizing rule used here: the budget T_u - T_l is the
    energy the torque controller may inject beyond what it takes back, and after a contact
    loss the impedance spring has to absorb it: 1/2 k_imp dq^2 = 3 mJ for k_imp = 0.25 N m/rad
    allows dq ~ 0.15 rad. Tracking in contact at 2-8 Hz needs ~1.5 mJ of it (measured in SIL)."""

    initial: float = Field(0.004, gt=0, description="initial tank energy T(0), J")
    lower: float = Field(0.001, ge=0, description="lower bound T_l, J: no injection below it")
    upper: float = Field(0.004, gt=0, description="upper bound T_u, J: no storage above it")

    @model_validator(mode="after")
    def _order(self):
        if not self.lower < self.initial <= self.upper:
            raise ValueError(f"need lower < initial <= upper (got {self.lower}, {self.initial}, {self.upper})")
        return self


class ShapingConfig(Strict):
    band: float = Field(0.01, ge=0, description="robustness band Delta_q_s1, rad (paper 0.01)")
    width: float = Field(0.05, gt=0, description="transition width d_max, rad (paper 0.05)")


class AllocationConfig(Strict):
    pretension: float | None = Field(None, gt=0, description="F_P, N; default: the middle of [F_min, F_max]")


class ForceControlConfig(Strict):
    surface_gain: float = Field(150.0, gt=0, description="lambda of the sliding surface, 1/s")
    switching_gain: float = Field(300.0, ge=0, description="K, N/s")
    boundary_layer: float = Field(3.0, gt=0, description="Phi, N: wider than the force noise of the "
                                  "pressure sensors (~0.1 N rms), so the valves do not chatter on it")
    rate_filter: float = Field(0.002, ge=0, description="time constant of the dF_d/dt low-pass, s")
    integral_gain: float = Field(15625.0, ge=0, description="integral action on S, 1/s^2: (lambda + K / Phi)^2 / 4 "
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
    contact_threshold: float = Field(0.15, gt=0, description="|tau_ext_hat| for contact recognition, N m (paper 0.15)")
    contact_time: float = Field(0.2, ge=0, description="Delta_t the threshold must be exceeded, s (paper 0.2)")
    epsilon: float = Field(math.pi / 180.0, ge=0, description="set point depth q_c - eps into the contact, rad")
    fade_rate: float = Field(2000.0, gt=0, description="lambda of the fading function (27), 1/s (paper 2000)")
    hold_time: float = Field(1.0, ge=0, description="time to hold position after a contact loss, s")
    realign_time: float = Field(1.0, gt=0, description="time to realign q_d with q_d2 after the hold, s")
