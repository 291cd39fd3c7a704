"""One control cycle: sample in -> valve voltages out, through every block of the chain.

    estimate (8),(2),(5) -> observer (12) -> shaping rho (25) -> supervisor (Fig. 10)
    -> impedance (9) + PID (10)-(11) through the tank (17)-(23) -> allocation (7)
    -> sliding-mode force control per cylinder -> u1, u2

Pure: the cycle never reads a clock or does I/O; time is k * Ts from the loop. The values
of the last cycle stay on the object as named attributes, which the telemetry channels
(pneuctl.runtime.channels) read by name. Set points that an operator or a scenario changes
(q_d2, tau_d_f, stiffness, damping) are plain attributes of `setpoints`, read once per
cycle, so a change lands at a cycle boundary.

The safe command is the one of the valves' config (`plant.valve.safe_voltage`), the same
object the driver writes on its exit paths: FAULT and exit never disagree on what is safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.contract import SensorSample, ValveCommand
from hal.model.params import ModelParams
from tests.reference.control_pre13.allocation import ForceAllocation
from tests.reference.control_pre13.config import ControllerConfig, SupervisorConfig
from tests.reference.control_pre13.estimation import StateEstimator
from tests.reference.control_pre13.force_control import SlidingModeForceController
from tests.reference.control_pre13.impedance import damping_from_ratio, impedance_torque
from tests.reference.control_pre13.observer import MomentumObserver
from tests.reference.control_pre13.shaping import shaping
from tests.reference.control_pre13.supervisor import State, Supervisor
from tests.reference.control_pre13.tank import EnergyTank
from tests.reference.control_pre13.torque_pid import TorquePID


@dataclass
class Setpoints:
    q_d2: float = 0.0  # desired trajectory, rad
    tau_d_f: float = 0.0  # desired contact torque (acting on the joint), N m
    stiffness: float = 0.25  # k_imp, N m/rad
    damping: float = 0.0  # d_imp, N m s/rad (resolved from a ratio when set that way)


class ControlCycle:
    def __init__(self, P: ModelParams, ctrl: ControllerConfig, sup: SupervisorConfig, Ts: float,
                 safe: ValveCommand | None = None):
        self.P = P
        self.Ts = Ts
        self.cfg = ctrl
        self.est = StateEstimator(P, Ts, ctrl.estimator.velocity_cutoff)
        self.obs = MomentumObserver(P.J_c, ctrl.observer.gain, Ts)
        pretension = ctrl.allocation.pretension or 0.5 * (P.F_min + P.F_max)
        self.alloc = ForceAllocation(P.r, P.F_min, P.F_max, pretension)
        pid = ctrl.torque_pid
        self.pid = TorquePID(pid.kp, pid.kd, pid.ki, Ts, pid.derivative_filter, self.alloc.tau_max,
                             ctrl.observer.gain if pid.reference_filter else 0.0, pid.feedforward)
        tk = ctrl.tank
        self.tank = EnergyTank(tk.initial, tk.lower, tk.upper, Ts)
        fc = ctrl.force
        self.fc1 = SlidingModeForceController.from_config(P, Ts, fc)
        self.fc2 = SlidingModeForceController.from_config(P, Ts, fc)
        self.sup = Supervisor(sup)
        self.band = ctrl.shaping.band
        self.width = ctrl.shaping.width
        imp = ctrl.impedance
        self.setpoints = Setpoints(stiffness=imp.stiffness)
        self.damping_ratio: float | None = None
        self.set_impedance(imp.stiffness, damping_ratio=imp.damping_ratio, damping=imp.damping)
        self.safe = safe if safe is not None else ValveCommand(P.u_center, P.u_center)
        self.cmd = ValveCommand(self.safe.u1, self.safe.u2)  # until the first step: what activate wrote
        self.u_min, self.u_max = P.u_min, P.u_max
        self._started = False
        # outputs of the last cycle (telemetry)
        self.t = 0.0
        self.g_hat = 0.0
        self.tau_ext_hat = 0.0
        self.rho = 1.0
        self.q_d = 0.0
        self.tau_imp = 0.0
        self.tau_trq = 0.0
        self.Gamma = 0.0
        self.tau_d = 0.0
        self.F_d1 = self.F_d2 = 0.0

    @classmethod
    def from_config(cls, cfg) -> ControlCycle:
        """The chain for a validated root Config, with the controller's own model copy and the
        real valves' safe command."""
        return cls(cfg.controller_model, cfg.controller, cfg.supervisor, cfg.loop.period,
                   safe_command_of(cfg.plant))

    def set_impedance(self, stiffness: float, damping_ratio: float | None = None,
                      damping: float | None = None) -> None:
        """Change k_imp and d_imp (as N m s/rad or as a damping ratio on J_c) at the next cycle.

        Damping given as a ratio stays a ratio: a later change of stiffness alone recomputes
        d_imp so the ratio holds; damping given in N m s/rad stays that value.
        """
        sp = self.setpoints
        sp.stiffness = stiffness
        if damping is not None:
            self.damping_ratio = None
            sp.damping = damping
        elif damping_ratio is not None:
            self.damping_ratio = damping_ratio
        if self.damping_ratio is not None:
            sp.damping = damping_from_ratio(self.damping_ratio, stiffness, self.P.J_c)

    @property
    def faulted(self) -> bool:
        return self.sup.state is State.FAULT

    def enter_fault(self, k: int, cause: str) -> None:
        """FAULT: the PID goes off and step() returns the safe command until leave_fault()."""
        self.sup.fault(k * self.Ts, cause)
        self.pid.disable()

    def leave_fault(self, k: int) -> None:
        """After a cleared reset, every block in a defined state: the filters restart from the
        current sample, the PID is off and empty, the tank keeps what it holds (clamped to its
        bounds; never refilled, which would inject energy), q_d realigns from the angle."""
        q = self.est.q
        self.est.reset(q)
        self.obs.reset(0.0)
        self.pid.reset()
        self.tank.recover()
        self.fc1.reset()
        self.fc2.reset()
        self.sup.resume(k * self.Ts, q)

    def step(self, s: SensorSample, k: int) -> ValveCommand:
        P = self.P
        t = k * self.Ts
        self.t = t
        sp = self.setpoints
        est = self.est
        if self.sup.state is State.FAULT:
            return self.fault_step(s, k)
        est.update(s.p11, s.p12, s.p21, s.p22, s.x1, s.x2)
        if not est.valid:
            # a non-finite sample (the loop's watchdog judges samples first, so this is the
            # defence behind it): no block runs on it, the valves hold the last command
            return self.hold_step(k)
        q, dq = est.q, est.dq
        if not self._started:
            self._started = True
            est.reset(q)
            dq = 0.0
            self.obs.reset(0.0)
            self.sup.start(sp.q_d2)
        g_hat = P.gml * math.cos(q)
        tau_ext_hat = self.obs.update(dq, est.tau_m, g_hat)
        sup = self.sup
        rho = shaping(q, sup.q_d, sup.push, self.band, self.width) if self.pid.enabled else 1.0
        q_d = sup.update(t, q, tau_ext_hat, rho, sp.q_d2)
        if sup.pid_changed:
            if sup.pid_on:
                self.pid.enable(tau_ext_hat, sp.tau_d_f)
                rho = 1.0
            else:
                self.pid.disable()
        k_imp, d_imp = sp.stiffness, sp.damping
        tau_imp = impedance_torque(k_imp, d_imp, q_d, q, dq, g_hat)
        tau_trq = self.pid.update(sp.tau_d_f, tau_ext_hat, self.alloc.saturated)
        Gamma = self.tank.step(dq, rho * tau_trq, d_imp)
        tau_d, F_d1, F_d2 = self.alloc.allocate(tau_imp + Gamma)
        rdq = P.r * dq  # piston velocities: x_p1' = -r q', x_p2' = r q'
        u1 = self.fc1.update(F_d1, s.p11, s.p12, s.x1, -rdq)
        u2 = self.fc2.update(F_d2, s.p21, s.p22, s.x2, rdq)
        cmd = self.cmd
        lo, hi = self.u_min, self.u_max  # comparisons, not min(max()): a third of the cost, same values
        cmd.u1 = lo if u1 < lo else hi if u1 > hi else u1
        cmd.u2 = lo if u2 < lo else hi if u2 > hi else u2
        self.g_hat, self.tau_ext_hat, self.rho, self.q_d = g_hat, tau_ext_hat, rho, q_d
        self.tau_imp, self.tau_trq, self.Gamma, self.tau_d = tau_imp, tau_trq, Gamma, tau_d
        self.F_d1, self.F_d2 = F_d1, F_d2
        return cmd

    def hold_step(self, k: int) -> ValveCommand:
        """A cycle without a usable sample (a transient driver error): no block runs, the
        valves hold the last command, and no tank power flows in this cycle."""
        self.t = k * self.Ts
        self.tank.power_in = self.tank.power_out = 0.0
        self.tank.limited = False
        return self.cmd

    def fault_step(self, s: SensorSample, k: int) -> ValveCommand:
        """In FAULT only the measurement side runs (for the recording); the valves get the safe state."""
        self.t = k * self.Ts
        est = self.est
        try:
            est.update(s.p11, s.p12, s.p21, s.p22, s.x1, s.x2)
        except (ValueError, ZeroDivisionError, OverflowError):
            pass  # a broken sample must not end the recording of the fault
        self._outputs_off()
        return self.cmd

    def final_step(self, k: int) -> ValveCommand:
        """The exit path wrote the safe command: record that as the state STOPPED."""
        self.t = k * self.Ts
        self.sup.state = State.STOPPED
        self._outputs_off()
        return self.cmd

    def _outputs_off(self) -> None:
        # the tank does not step here: no power flows (and the recorded powers must say so, or
        # the energy balance read from the telemetry would count the last cycle's again)
        self.tank.power_in = self.tank.power_out = 0.0
        self.tank.limited = False
        self.tau_trq = self.Gamma = self.tau_d = 0.0
        self.F_d1 = self.F_d2 = 0.0
        self.rho = 1.0
        self.cmd.u1, self.cmd.u2 = self.safe.u1, self.safe.u2

    @property
    def state(self) -> State:
        return self.sup.state


def safe_command_of(plant) -> ValveCommand:
    """The one safe command of a PlantConfig: `valve.safe_voltage`, by default the closed centre."""
    u1, u2 = plant.valve.safe_command
    return ValveCommand(u1, u2)
