"""One control cycle: sample in -> valve voltages out, through every block of the chain.

    estimate (8),(2),(5) -> observer (12) -> shaping rho (25) -> supervisor (Fig. 10)
    -> impedance (9) + PID (10)-(11) through the tank (17)-(23) -> allocation (7)
    -> sliding-mode force control per cylinder -> u1, u2

Pure: the cycle never reads a clock or does I/O; time is k * Ts from the loop. The values
of the last cycle stay on the object as named attributes, which the telemetry channels
(pneuctl.runtime.channels) read by name. Set points that an operator or a scenario changes
(q_d2, tau_d_f, stiffness, damping) are plain attributes of `setpoints`, read once per
cycle, so a change lands at a cycle boundary.

Composition (docs/design.md, "The compiled cycle"): each block keeps its state in a slice of
one state array and its parameters in a slice of one parameter array; `cycle_step` below
calls the blocks' functions on their slices, compiled as one function with every block
inlined, so a cycle is one call from Python. The blocks' objects (`est`, `obs`, ...) hold
views of the same slices, so their Python methods (the fault, reset and exit paths, tests)
act on the state the compiled step works on: one implementation of every block. After the
step, `step` copies the values the telemetry reads into plain attributes.

The safe command is the one of the valves' config (`plant.valve.safe_voltage`), the same
object the driver writes on its exit paths: FAULT and exit never disagree on what is safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.contract import SensorSample, ValveCommand
from hal.model.params import ModelParams
from pneuctl.control import allocation as al
from pneuctl.control import estimation as es
from pneuctl.control import force_control as fc
from pneuctl.control import observer as ob
from pneuctl.control import supervisor as sv
from pneuctl.control import tank as tk
from pneuctl.control import torque_pid as pd
from pneuctl.control.allocation import ForceAllocation
from pneuctl.control.config import ControllerConfig, SupervisorConfig
from pneuctl.control.estimation import StateEstimator
from pneuctl.control.force_control import SlidingModeForceController
from pneuctl.control.impedance import damping_from_ratio, impedance_torque
from pneuctl.control.jit import cached, entry_point, model_record
from pneuctl.control.observer import MomentumObserver
from pneuctl.control.shaping import shaping
from pneuctl.control.supervisor import State, Supervisor
from pneuctl.control.tank import EnergyTank
from pneuctl.control.torque_pid import TorquePID

# The state array: each block's slice, then the cycle's own slots.
_XE = 0
_XO = _XE + es.NX
_XS = _XO + ob.NX
_XP = _XS + sv.NX
_XT = _XP + pd.NX
_XA = _XT + tk.NX
_XF1 = _XA + al.NX
_XF2 = _XF1 + fc.NX
STARTED = _XF2 + fc.NX
NX = STARTED + 1
# The parameter array, likewise.
_PE = 0
_PO = _PE + es.NP
_PS = _PO + ob.NP
_PP = _PS + sv.NP
_PT = _PP + pd.NP
_PA = _PT + tk.NP
_PF1 = _PA + al.NP
_PF2 = _PF1 + fc.NP
BAND = _PF2 + fc.NP
WIDTH, U_MIN, U_MAX = BAND + 1, BAND + 2, BAND + 3
NP = BAND + 4

HOLD = -1  # cycle_step's code for a refused sample (no block ran past the estimator)
FAULT = State.FAULT  # read every cycle: an enum member's lookup on its class costs ~70 ns

# The output array: what a step leaves for the telemetry, in the order `publish` copies it
# into the attributes the channels read (pneuctl.runtime.channels).
(O_Q, O_DQ, O_TAU_M, O_F_T1, O_F_T2, O_G_HAT, O_TAU_EXT_HAT, O_RHO, O_Q_D, O_TAU_IMP, O_TAU_TRQ, O_GAMMA, O_TAU_D,
 O_F_D1, O_F_D2, O_T, O_P_IN, O_P_OUT, O_LIMITED) = range(19)
NOUT = 19


@cached
def cycle_step(mem, p11, p12, p21, p22, x1, x2, t, q_d2, tau_d_f, k_imp, d_imp, unified):
    """One cycle of the whole chain (module docstring). Returns the transition code (HOLD for a
    refused sample) and the valve voltages; the values the telemetry reads go into the
    output array O (only the voltages are needed before the write; `publish` copies the rest
    after it)."""
    P = mem[0]  # the model's parameters, and the state and parameter arrays X and PP
    X, PP = P.X, P.PP
    xe, xo, xs, xp = X[_XE:_XO], X[_XO:_XS], X[_XS:_XP], X[_XP:_XT]
    xt, xa, xf1, xf2 = X[_XT:_XA], X[_XA:_XF1], X[_XF1:_XF2], X[_XF2:STARTED]
    pe, po, ps, pp = PP[_PE:_PO], PP[_PO:_PS], PP[_PS:_PP], PP[_PP:_PT]
    pt, pa, pf1, pf2 = PP[_PT:_PA], PP[_PA:_PF1], PP[_PF1:_PF2], PP[_PF2:BAND]
    if not es.estimate(xe, pe, P, p11, p12, p21, p22, x1, x2):
        # a non-finite sample (the loop's watchdog judges samples first, so this is the
        # defence behind it): no block runs on it, the valves hold the last command
        return HOLD, 0.0, 0.0
    q, dq = xe[es.Q], xe[es.DQ]
    if X[STARTED] == 0.0:
        X[STARTED] = 1.0
        es.estimator_reset(xe, q)
        dq = 0.0
        ob.observer_reset(xo, po, 0.0)
        xs[sv.Q_D] = q_d2
    g_hat = P.gml * math.cos(q)
    tau_ext_hat = ob.observe(xo, po, dq, xe[es.TAU_M], g_hat)
    rho = shaping(q, xs[sv.Q_D], xs[sv.PUSH], PP[BAND], PP[WIDTH]) if xp[pd.ENABLED] != 0.0 else 1.0
    code = sv.supervise(xs, ps, t, q, tau_ext_hat, rho, q_d2, unified)
    q_d = xs[sv.Q_D]
    if xs[sv.PID_CHANGED] != 0.0:
        if xs[sv.PID_ON] != 0.0:
            pd.pid_enable(xp, pp, tau_ext_hat, tau_d_f)
            rho = 1.0
        else:
            pd.pid_disable(xp)
    tau_imp = impedance_torque(k_imp, d_imp, q_d, q, dq, g_hat)
    tau_trq = pd.pid_update(xp, pp, tau_d_f, tau_ext_hat, xa[al.SATURATED])
    Gamma, p_in, p_out, limited = tk.tank_step(xt, pt, dq, rho * tau_trq, d_imp)
    tau_d, F_d1, F_d2 = al.allocate(xa, pa, tau_imp + Gamma)
    rdq = P.r * dq  # piston velocities: x_p1' = -r q', x_p2' = r q'
    u1 = fc.force_control(xf1, pf1, P, F_d1, p11, p12, x1, -rdq)
    u2 = fc.force_control(xf2, pf2, P, F_d2, p21, p22, x2, rdq)
    lo, hi = PP[U_MIN], PP[U_MAX]
    u1 = lo if u1 < lo else hi if u1 > hi else u1
    u2 = lo if u2 < lo else hi if u2 > hi else u2
    o = P.O
    o[O_Q], o[O_DQ], o[O_TAU_M], o[O_F_T1], o[O_F_T2] = xe[es.Q], xe[es.DQ], xe[es.TAU_M], xe[es.F_T1], xe[es.F_T2]
    o[O_G_HAT], o[O_TAU_EXT_HAT], o[O_RHO], o[O_Q_D] = g_hat, tau_ext_hat, rho, q_d
    o[O_TAU_IMP], o[O_TAU_TRQ], o[O_GAMMA], o[O_TAU_D] = tau_imp, tau_trq, Gamma, tau_d
    o[O_F_D1], o[O_F_D2] = F_d1, F_d2
    o[O_T], o[O_P_IN], o[O_P_OUT], o[O_LIMITED] = xt[tk.T], p_in, p_out, 1.0 if limited else 0.0
    return code, u1, u2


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
        self.mem = model_record(P, X=NX, PP=NP, O=NOUT)
        self.X = X = self.mem["X"][0]
        self.PP = PP = self.mem["PP"][0]
        self.out = self.mem["O"][0]
        self._fresh = False  # the output array holds a step that `publish` has not copied yet
        self.est = StateEstimator(P, Ts, ctrl.estimator.velocity_cutoff, X[_XE:_XO], PP[_PE:_PO])
        self.obs = MomentumObserver(P.J_c, ctrl.observer.gain, Ts, X[_XO:_XS], PP[_PO:_PS])
        pretension = ctrl.allocation.pretension or 0.5 * (P.F_min + P.F_max)
        self.alloc = ForceAllocation(P.r, P.F_min, P.F_max, pretension, X[_XA:_XF1], PP[_PA:_PF1])
        pid = ctrl.torque_pid
        self.pid = TorquePID(pid.kp, pid.kd, pid.ki, Ts, pid.derivative_filter, self.alloc.tau_max,
                             ctrl.observer.gain if pid.reference_filter else 0.0, pid.feedforward,
                             X[_XP:_XT], PP[_PP:_PT])
        tkc = ctrl.tank
        self.tank = EnergyTank(tkc.initial, tkc.lower, tkc.upper, Ts, X[_XT:_XA], PP[_PT:_PA])
        fcc = ctrl.force
        self.fc1 = SlidingModeForceController.from_config(P, Ts, fcc, X[_XF1:_XF2], PP[_PF1:_PF2])
        self.fc2 = SlidingModeForceController.from_config(P, Ts, fcc, X[_XF2:STARTED], PP[_PF2:BAND])
        self.sup = Supervisor(sup, X[_XS:_XP], PP[_PS:_PP])
        self.band = PP[BAND] = ctrl.shaping.band
        self.width = PP[WIDTH] = ctrl.shaping.width
        imp = ctrl.impedance
        self.setpoints = Setpoints(stiffness=imp.stiffness)
        self.damping_ratio: float | None = None
        self.set_impedance(imp.stiffness, damping_ratio=imp.damping_ratio, damping=imp.damping)
        self.safe = safe if safe is not None else ValveCommand(P.u_center, P.u_center)
        self.cmd = ValveCommand(self.safe.u1, self.safe.u2)  # until the first step: what activate wrote
        self.u_min, self.u_max = PP[U_MIN], PP[U_MAX] = P.u_min, P.u_max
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
        self._step = entry_point(cycle_step, self.mem, *(0.0,) * 11, True)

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
        return self.sup.state is FAULT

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
        """One cycle: `compute`, then `publish` (every output on its attribute)."""
        cmd = self.compute(s, k)
        self.publish()
        return cmd

    def compute(self, s: SensorSample, k: int) -> ValveCommand:
        """The cycle's valve command from sample s: every block steps. Only the command, the
        state and a transition are Python objects after it; the values the telemetry reads
        are in the output array until `publish`. The loop writes the command between the two,
        so the valves get it without waiting for ~20 attribute copies."""
        t = k * self.Ts
        self.t = t
        sup = self.sup
        if sup.state is FAULT:
            return self.fault_step(s, k)
        sp = self.setpoints
        code, u1, u2 = self._step(self.mem, s.p11, s.p12, s.p21, s.p22, s.x1, s.x2, t,
                                  sp.q_d2, sp.tau_d_f, sp.stiffness, sp.damping, sup.unified)
        return self.took(k, code, u1, u2)

    def took(self, k: int, code: int, u1: float, u2: float) -> ValveCommand:
        """After `cycle_step` ran for cycle k (here, or inside the loop's one compiled call,
        pneuctl.runtime.judged_step): its code and voltages into the state and the command."""
        if code:
            if code == HOLD:
                self.est.valid = False
                return self.hold_step(k)
            # the PID is switched only with a transition
            out = self.out
            self.sup.record(self.t, self.sup.state, code, float(out[O_TAU_EXT_HAT]), float(out[O_Q]))
            self.pid.enabled = bool(self.X[_XP + pd.ENABLED])
        self.est.valid = True
        self._fresh = True
        cmd = self.cmd
        cmd.u1 = u1
        cmd.u2 = u2
        return cmd

    def publish(self) -> None:
        """The last compute's outputs onto the attributes the telemetry and the status read
        (nothing when there is no new compute since the last publish)."""
        if not self._fresh:
            return
        self._fresh = False
        (q, dq, tau_m, F_t1, F_t2, self.g_hat, self.tau_ext_hat, self.rho, self.q_d, self.tau_imp, self.tau_trq,
         self.Gamma, self.tau_d, self.F_d1, self.F_d2, T, p_in, p_out, limited) = self.out.tolist()
        est = self.est
        est.q, est.dq, est.tau_m, est.F_t1, est.F_t2 = q, dq, tau_m, F_t1, F_t2
        tank = self.tank
        tank.T, tank.power_in, tank.power_out, tank.limited = T, p_in, p_out, limited != 0.0

    def hold_step(self, k: int) -> ValveCommand:
        """A cycle without a usable sample (a transient driver error): no block runs, the
        valves hold the last command, and no tank power flows in this cycle."""
        self.publish()
        self.t = k * self.Ts
        self.tank.power_in = self.tank.power_out = 0.0
        self.tank.limited = False
        return self.cmd

    def fault_step(self, s: SensorSample, k: int) -> ValveCommand:
        """In FAULT only the measurement side runs (for the recording); the valves get the safe state."""
        self.publish()  # a compute of this cycle whose command was refused: its values stay recorded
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
        self.publish()
        self.t = k * self.Ts
        self.sup.state = State.STOPPED
        self.X[_XS + sv.STATE] = float(State.STOPPED)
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
