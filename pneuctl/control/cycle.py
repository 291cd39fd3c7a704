"""One control cycle: sample in -> valve voltages out, through every block of the chain.

    estimate (8),(2),(5) -> observer (12) -> shaping rho (25) -> supervisor (Fig. 10)
    -> impedance (9) + PID (10)-(11) through the tank (17)-(23) -> allocation (7)
    -> sliding-mode force control per cylinder -> u1, u2

Pure: the cycle never reads a clock or does I/O; time is k * Ts from the loop.

The record (docs/design.md, "The cycle's record and its one step"). Everything a cycle reads
and leaves is one numpy record, `ControlCycle.mem`, built from declarations: the model's
parameters (by ModelParams' names), each block's state and parameters (`<block>_x`,
`<block>_k`, laid out by the block's own `X` and `K` slot declarations,
pneuctl/control/layout.py), and the outputs (`out`, laid out by `Out` below: what the
telemetry records, the status shows and the events quote, each with its unit). The compiled
`cycle_step` works on that record only; the block objects (`est`, `obs`, ...) are views of
the same arrays, so tests and tools read and set the state the compiled step works on.

One step, several actions. Every cycle is one call of `cycle_step` with a mode: RUN (the
chain), HOLD (no new sample: the valves hold the last command and no tank power flows),
FAULT (only the measurement side runs, for the recording; the valves get the safe command),
FAULT_KEEP (the same without a new estimate: the cycle's own RUN already took the sample),
and the transitions that go with a fault, ENTER (FAULT in the supervisor, the PID off) and
LEAVE (after a cleared reset: every block in a defined state, q_d realigning from the
angle). The loop's step (pneuctl/runtime/step.py) picks the mode from what the watchdog
found; there is no other path through the blocks.

The safe command is the one of the valves' config (`plant.valve.safe_voltage`), the same
object the driver writes on its exit paths: FAULT and exit never disagree on what is safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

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
from pneuctl.control.jit import block, cached, entry_point, model_record
from pneuctl.control.layout import FLAG, Slots, View, length
from pneuctl.control.observer import MomentumObserver
from pneuctl.control.shaping import shaping
from pneuctl.control.supervisor import State, Supervisor
from pneuctl.control.tank import EnergyTank
from pneuctl.control.torque_pid import TorquePID


class Out(Slots):
    """What a cycle leaves: every output the telemetry records (in this order, with this
    dtype), the status shows and the events quote. `g_hat` (no dtype) is not recorded."""

    t = "s", "cycle time k * Ts", 1, "f8"
    state = "", "supervisor state (names in the header)", 1, "i1"
    q = "rad", "joint angle from both encoders (8)", 1, "f8"
    dq = "rad/s", "filtered joint velocity", 1, "f8"
    q_d = "rad", "impedance set point", 1, "f8"
    q_d2 = "rad", "desired trajectory", 1, "f8"
    tau_m = "N m", "motor torque from pressures (2),(5)", 1, "f8"
    tau_ext_hat = "N m", "momentum observer estimate of the external torque (12)", 1, "f8"
    tau_d_f = "N m", "desired contact torque", 1, "f8"
    tau_imp = "N m", "impedance torque (9)", 1, "f8"
    tau_trq = "N m", "PID torque-controller output (10)", 1, "f8"
    Gamma = "N m", "torque-controller torque applied after tank and shaping", 1, "f8"
    tau_d = "N m", "joint torque command after saturation (23)", 1, "f8"
    rho = "", "shaping function (24)-(25)", 1, "f8"
    tank_energy = "J", "tank energy T after this cycle", 1, "f8"
    tank_power_in = "W", "power stored in the tank this cycle", 1, "f8"
    tank_power_out = "W", "power drawn from the tank this cycle", 1, "f8"
    tank_limited = "", "the tank cut the torque controller's torque this cycle (T at T_l)", 1, "i1"
    d_imp = "N m s/rad", "impedance damping used this cycle", 1, "f8"
    k_imp = "N m/rad", "impedance stiffness used this cycle", 1, "f8"
    pid_enabled = "", "torque PID active (the paper's alpha of (10))", 1, "i1"
    F_d1 = "N", "desired tension, cylinder 1", 1, "f8"
    F_d2 = "N", "desired tension, cylinder 2", 1, "f8"
    F_t1 = "N", "tension from pressures, cylinder 1", 1, "f8"
    F_t2 = "N", "tension from pressures, cylinder 2", 1, "f8"
    u1 = "V", "valve voltage 1, as written to the driver", 1, "f8"
    u2 = "V", "valve voltage 2, as written to the driver", 1, "f8"
    g_hat = "N m", "gravity torque of the controller's model at q", 1, ""


class C(Slots):
    """The cycle's own state."""

    STARTED = FLAG, "the first sample has been taken (the filters started from it)"


class CK(Slots):
    """The cycle's own parameters."""

    BAND = "rad", "shaping: the robustness band Delta_q_s1"
    WIDTH = "rad", "shaping: the raised cosine's width d_max"
    U_MIN = "V", "lowest valve voltage"
    U_MAX = "V", "highest valve voltage"
    U1_SAFE = "V", "the safe command of valve 1"
    U2_SAFE = "V", "the safe command of valve 2"


# the blocks' arrays in the record, by name: each block's state `<name>_x` and parameters `<name>_k`
BLOCKS: dict[str, tuple[type[Slots], type[Slots]]] = {
    "est": (es.X, es.K), "obs": (ob.X, ob.K), "sup": (sv.X, sv.K), "pid": (pd.X, pd.K), "tank": (tk.X, tk.K),
    "alloc": (al.X, al.K), "fc1": (fc.X, fc.K), "fc2": (fc.X, fc.K), "cyc": (C, CK)}
ARRAYS = {**{f"{b}_{part}": length(s) for b, (x, k) in BLOCKS.items() for part, s in (("x", x), ("k", k))},
          "out": length(Out)}

# modes of cycle_step: one action (the low bits), and the transitions before it
RUN, HOLD, FAULT_STEP, FAULT_KEEP = 1, 2, 3, 4
ACTION = 7
ENTER, LEAVE = 8, 16
# the state each transition code leads to (the supervisor's codes, pneuctl/control/supervisor.py)
TARGET = {sv.TO_CONTACT: State.CONTACT, sv.CONTACT_LOST: State.HOLD, sv.MODE_IMPEDANCE: State.HOLD,
          sv.HOLD_OVER: State.REALIGN, sv.REALIGNED: State.TRACKING, sv.FAULTED: State.FAULT,
          sv.FAULT_RESET: State.REALIGN}
FAULT = State.FAULT  # read every cycle: a module constant, not an enum member's lookup on its class
_FAULT = float(State.FAULT)


@block
def run(m, p11, p12, p21, p22, x1, x2, t, q_d2, tau_d_f, k_imp, d_imp, unified):
    """The chain on one sample: the transition code and the valve voltages, every output in
    `out`. A refused sample (non-finite: the watchdog judges samples first, so this is the
    defence behind it) runs no block past the estimator: the hold of `hold`, code -1."""
    xe, pe, xo, po = m.est_x, m.est_k, m.obs_x, m.obs_k
    xs, ps, xp, pp = m.sup_x, m.sup_k, m.pid_x, m.pid_k
    xt, pt, xa, pa = m.tank_x, m.tank_k, m.alloc_x, m.alloc_k
    xc, pc, o = m.cyc_x, m.cyc_k, m.out
    if not es.estimate(xe, pe, m, p11, p12, p21, p22, x1, x2):
        hold(o)
        return -1
    q, dq = xe[es.X.Q], xe[es.X.DQ]
    if xc[C.STARTED] == 0.0:
        xc[C.STARTED] = 1.0
        es.estimator_reset(xe, q)
        dq = 0.0
        ob.observer_reset(xo, po, 0.0)
        xs[sv.X.Q_D] = q_d2
    g_hat = m.gml * math.cos(q)
    tau_ext_hat = ob.observe(xo, po, dq, xe[es.X.TAU_M], g_hat)
    rho = shaping(q, xs[sv.X.Q_D], xs[sv.X.PUSH], pc[CK.BAND], pc[CK.WIDTH]) if xp[pd.X.ENABLED] != 0.0 else 1.0
    code = sv.supervise(xs, ps, t, q, tau_ext_hat, rho, q_d2, unified)
    q_d = xs[sv.X.Q_D]
    if xs[sv.X.PID_CHANGED] != 0.0:
        if xs[sv.X.PID_ON] != 0.0:
            pd.pid_enable(xp, pp, tau_ext_hat, tau_d_f)
            rho = 1.0
        else:
            pd.pid_disable(xp)
    tau_imp = impedance_torque(k_imp, d_imp, q_d, q, dq, g_hat)
    tau_trq = pd.pid_update(xp, pp, tau_d_f, tau_ext_hat, xa[al.X.SATURATED])
    Gamma, p_in, p_out, limited = tk.tank_step(xt, pt, dq, rho * tau_trq, d_imp)
    tau_d, F_d1, F_d2 = al.allocate(xa, pa, tau_imp + Gamma)
    rdq = m.r * dq  # piston velocities: x_p1' = -r q', x_p2' = r q'
    u1 = fc.force_control(m.fc1_x, m.fc1_k, m, F_d1, p11, p12, x1, -rdq)
    u2 = fc.force_control(m.fc2_x, m.fc2_k, m, F_d2, p21, p22, x2, rdq)
    lo, hi = pc[CK.U_MIN], pc[CK.U_MAX]
    u1 = lo if u1 < lo else hi if u1 > hi else u1
    u2 = lo if u2 < lo else hi if u2 > hi else u2
    measured(o, xe)
    o[Out.g_hat], o[Out.tau_ext_hat], o[Out.rho], o[Out.q_d] = g_hat, tau_ext_hat, rho, q_d
    o[Out.tau_imp], o[Out.tau_trq], o[Out.Gamma], o[Out.tau_d] = tau_imp, tau_trq, Gamma, tau_d
    o[Out.F_d1], o[Out.F_d2] = F_d1, F_d2
    o[Out.tank_energy], o[Out.tank_power_in], o[Out.tank_power_out] = xt[tk.X.T], p_in, p_out
    o[Out.tank_limited] = 1.0 if limited else 0.0
    o[Out.u1], o[Out.u2] = u1, u2
    return code


@block
def measured(o, xe):
    """The estimator's values into the outputs."""
    o[Out.q], o[Out.dq], o[Out.tau_m] = xe[es.X.Q], xe[es.X.DQ], xe[es.X.TAU_M]
    o[Out.F_t1], o[Out.F_t2] = xe[es.X.F_T1], xe[es.X.F_T2]


@block
def hold(o):
    """No block runs: the valves hold the last command, and no tank power flows (the recorded
    powers must say so, or the energy balance read from the telemetry would count the last
    cycle's again)."""
    o[Out.tank_power_in] = o[Out.tank_power_out] = 0.0
    o[Out.tank_limited] = 0.0


@block
def outputs_off(o, pc):
    """FAULT and exit: no torque asked for, no tank power, the safe command."""
    hold(o)
    o[Out.tau_trq] = o[Out.Gamma] = o[Out.tau_d] = 0.0
    o[Out.F_d1] = o[Out.F_d2] = 0.0
    o[Out.rho] = 1.0
    o[Out.u1], o[Out.u2] = pc[CK.U1_SAFE], pc[CK.U2_SAFE]


@block
def leave(m, t):
    """After a cleared reset, every block in a defined state: the filters restart from the
    current angle, the PID is off and empty, the tank keeps what it holds (clamped to its
    bounds; never refilled, which would inject energy), q_d realigns from the angle."""
    xe, o = m.est_x, m.out
    q = xe[es.X.Q]
    es.estimator_reset(xe, q)
    ob.observer_reset(m.obs_x, m.obs_k, 0.0)
    pd.pid_reset(m.pid_x)
    tk.tank_recover(m.tank_x, m.tank_k)
    fc.force_control_reset(m.fc1_x)
    fc.force_control_reset(m.fc2_x)
    measured(o, xe)
    o[Out.tank_energy] = m.tank_x[tk.X.T]
    hold(o)
    return sv.supervisor_resume(m.sup_x, t, q)


def step(mem, mode, p11, p12, p21, p22, x1, x2, t, q_d2, tau_d_f, k_imp, d_imp, unified):
    """One call of the cycle in `mode` (module docstring). Returns the transitions it took
    (supervisor codes, the first in the low 4 bits, the next in the 4 above) and the valve
    voltages."""
    m = mem[0]
    o = m.out
    trans = 0
    if mode & ENTER:
        trans = sv.supervisor_fault(m.sup_x, t)
        pd.pid_disable(m.pid_x)
    if mode & LEAVE:
        trans = leave(m, t)
    action = mode & ACTION
    if action != 0:
        o[Out.t] = t
    if action == RUN:
        code = run(m, p11, p12, p21, p22, x1, x2, t, q_d2, tau_d_f, k_imp, d_imp, unified)
        if code > 0:
            trans = trans | (code << 4) if trans else code
    elif action == HOLD:
        hold(o)
    elif action == FAULT_STEP or action == FAULT_KEEP:
        if action == FAULT_STEP and es.estimate(m.est_x, m.est_k, m, p11, p12, p21, p22, x1, x2):
            measured(o, m.est_x)
        outputs_off(o, m.cyc_k)
    o[Out.state] = m.sup_x[sv.X.STATE]
    o[Out.pid_enabled] = m.pid_x[pd.X.ENABLED]
    o[Out.q_d2], o[Out.tau_d_f], o[Out.k_imp], o[Out.d_imp] = q_d2, tau_d_f, k_imp, d_imp
    return trans, o[Out.u1], o[Out.u2]


# the compiled cycle: every block inlined (pneuctl/control/jit.py)
cycle_step = cached(step)


@dataclass
class Setpoints:
    q_d2: float = 0.0  # desired trajectory, rad
    tau_d_f: float = 0.0  # desired contact torque (acting on the joint), N m
    stiffness: float = 0.25  # k_imp, N m/rad
    damping: float = 0.0  # d_imp, N m s/rad (resolved from a ratio when set that way)


class ControlCycle:
    """The record of one control chain, its block objects (views of it), its set points, and
    the compiled step."""

    def __init__(self, P: ModelParams, ctrl: ControllerConfig, sup: SupervisorConfig, Ts: float,
                 safe: ValveCommand | None = None):
        self.P = P
        self.Ts = Ts
        self.cfg = ctrl
        self.mem = model_record(P, **ARRAYS)
        m = self.mem[0]
        self.est = StateEstimator(P, Ts, ctrl.estimator.velocity_cutoff, m["est_x"], m["est_k"])
        self.obs = MomentumObserver(P.J_c, ctrl.observer.gain, Ts, m["obs_x"], m["obs_k"])
        pretension = ctrl.allocation.pretension or 0.5 * (P.F_min + P.F_max)
        self.alloc = ForceAllocation(P.r, P.F_min, P.F_max, pretension, m["alloc_x"], m["alloc_k"])
        pid = ctrl.torque_pid
        self.pid = TorquePID(pid.kp, pid.kd, pid.ki, Ts, pid.derivative_filter, self.alloc.tau_max,
                             ctrl.observer.gain if pid.reference_filter else 0.0, pid.feedforward,
                             m["pid_x"], m["pid_k"])
        tkc = ctrl.tank
        self.tank = EnergyTank(tkc.initial, tkc.lower, tkc.upper, Ts, m["tank_x"], m["tank_k"])
        fcc = ctrl.force
        self.fc1 = SlidingModeForceController.from_config(P, Ts, fcc, m["fc1_x"], m["fc1_k"])
        self.fc2 = SlidingModeForceController.from_config(P, Ts, fcc, m["fc2_x"], m["fc2_k"])
        self.sup = Supervisor(sup, m["sup_x"], m["sup_k"])
        self.safe = safe if safe is not None else ValveCommand(P.u_center, P.u_center)
        k = m["cyc_k"]
        k[CK.BAND], k[CK.WIDTH] = ctrl.shaping.band, ctrl.shaping.width
        k[CK.U_MIN], k[CK.U_MAX] = P.u_min, P.u_max
        k[CK.U1_SAFE], k[CK.U2_SAFE] = self.safe.u1, self.safe.u2
        imp = ctrl.impedance
        self.setpoints = Setpoints(stiffness=imp.stiffness)
        self.damping_ratio: float | None = None
        self.set_impedance(imp.stiffness, damping_ratio=imp.damping_ratio, damping=imp.damping)
        # the outputs before the first step: what activate wrote, a full tank, no torque
        self.o = m["out"]
        self.out: Any = View(Out, self.o)
        out = self.out
        out.rho = 1.0
        out.tank_energy = tkc.initial
        out.u1, out.u2 = self.safe.u1, self.safe.u2
        sp = self.setpoints
        out.q_d2, out.tau_d_f, out.k_imp, out.d_imp = sp.q_d2, sp.tau_d_f, sp.stiffness, sp.damping
        self.cmd = ValveCommand(self.safe.u1, self.safe.u2)  # the command of the last step
        self._step = entry_point(cycle_step, self.mem, 0, *(0.0,) * 11, True)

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

    @property
    def state(self) -> State:
        return self.sup.state

    def transitions(self, t: float, trans: int, fault: str = "") -> None:
        """Record the transitions a step took (its `trans`), with their causes; `fault`: the
        text of the fault a FAULTED transition is for."""
        out = self.out
        sup = self.sup
        while trans:
            code = trans & 15
            trans >>= 4
            if code:
                sup.record(t, sup.state, code, out.tau_ext_hat, out.q, fault, TARGET[code])

    # --- the block's step from Python, one mode per call (tests, tools, the exit path) -----------
    def call(self, mode: int, s: SensorSample | None, k: int, fault: str = "") -> ValveCommand:
        """One call of the compiled step in `mode` for cycle k; its transitions recorded."""
        t = k * self.Ts
        sp = self.setpoints
        if s is None:
            s = _NO_SAMPLE
        trans, u1, u2 = self._step(self.mem, mode, s.p11, s.p12, s.p21, s.p22, s.x1, s.x2, t, sp.q_d2,
                                   sp.tau_d_f, sp.stiffness, sp.damping, self.sup.unified)
        if trans:
            self.transitions(t, trans, fault)
        cmd = self.cmd
        cmd.u1, cmd.u2 = u1, u2
        return cmd

    def step(self, s: SensorSample, k: int) -> ValveCommand:
        """One cycle on sample s: the chain, or the fault step while in FAULT."""
        return self.call(FAULT_STEP if self.faulted else RUN, s, k)

    def hold_step(self, k: int) -> ValveCommand:
        """A cycle without a usable sample (a transient driver error): no block runs, the
        valves hold the last command, and no tank power flows in this cycle."""
        return self.call(HOLD, None, k)

    def fault_step(self, s: SensorSample, k: int) -> ValveCommand:
        """In FAULT only the measurement side runs (for the recording); the valves get the safe state."""
        return self.call(FAULT_STEP, s, k)

    def enter_fault(self, k: int, cause: str) -> None:
        """FAULT: the PID goes off and the steps give the safe command until leave_fault()."""
        self.call(ENTER, None, k, cause)

    def leave_fault(self, k: int) -> None:
        """After a cleared reset, every block in a defined state (`leave`), q_d realigning."""
        self.call(LEAVE, None, k)

    def final_step(self, k: int) -> ValveCommand:
        """The exit path wrote the safe command: the outputs say so, as the state STOPPED (not a
        cycle: nothing is computed)."""
        o = self.o
        o[Out.t] = k * self.Ts
        self.sup.state = State.STOPPED
        self.sup.x[sv.X.STATE] = o[Out.state] = float(State.STOPPED)
        outputs_off(o, self.mem[0]["cyc_k"])
        self.cmd.u1, self.cmd.u2 = self.safe.u1, self.safe.u2
        return self.cmd


_NO_SAMPLE = SensorSample()


def safe_command_of(plant) -> ValveCommand:
    """The one safe command of a PlantConfig: `valve.safe_voltage`, by default the closed centre."""
    u1, u2 = plant.valve.safe_command
    return ValveCommand(u1, u2)
