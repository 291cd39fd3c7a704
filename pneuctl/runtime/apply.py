"""What each operator command does to a running loop (pneuctl.commands; the loop calls
`apply_command` at a cycle boundary, in its own thread, with the `CommandTarget` it built:
each part a command may act on, named).

Commands change the set-point generator (pneuctl.runtime.setpoints), the cycle's
impedance, the supervisor's mode or the watchdog; none of them touches a block's state
directly, so each change lands at the next cycle the way a scenario's would:

    estop        the watchdog's cause "estop": this cycle's check_sample latches it and the
                 safe voltages go out in this same cycle; held until a reset (or a stop),
                 whatever watchdog.on_fault says
    stop         ends the run at the next cycle boundary (safe state, recording flushed)
    reset        the watchdog's rules (refused while the cause is present, clears after
                 clear_cycles clean cycles) and the driver's clear_fault()
    mode         the supervisor's contact recognition on (unified) or off (impedance; a
                 CONTACT ends through HOLD, the PID off)
    set ...      the set points; checks that need the current state (a move's peak speed from
                 the current q_d2, a torque step's peak under a running sine) are made here,
                 before anything changes
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pneuctl import commands

if TYPE_CHECKING:
    from pneuctl.control.cycle import ControlCycle
    from pneuctl.control.limits import JointLimits
    from pneuctl.runtime.setpoints import SetpointGenerator
    from pneuctl.runtime.watchdog import Watchdog


@dataclass
class CommandTarget:
    """What the commands act on: the loop's parts, given to it explicitly."""

    cycle: ControlCycle  # its set points and impedance, the supervisor's mode
    setpoints: SetpointGenerator | None  # the set-point generator (None: the cycle's set points as they are)
    limits: JointLimits | None  # the joint's limits, for the checks that need the current state
    watchdog: Watchdog  # estop, reset
    driver: Any  # its clear_fault(), for a reset
    request_stop: Callable[[str], None]  # an orderly end at the next cycle boundary
    stiffness_ramp: float  # s: a stiffness change is a quintic ramp this long (0: a step)


MIN_MOVE = 0.01  # s: the shortest move of `set impedance --q-d`


def apply_command(target: CommandTarget, cmd: commands.Command, t: float, source: str = "") -> tuple[bool, str]:
    """One command at the boundary of the cycle at time t: (accepted, message). Every check
    comes before the first change, so a refused command changes nothing; a LimitError raised
    here is the loop's refusal (its message names the field, the value and the range)."""
    cycle, gen, lim = target.cycle, target.setpoints, target.limits
    if isinstance(cmd, commands.EStop):
        target.watchdog.estop(source)  # judged first by this cycle's step: safe now
        return True, "estop: safe voltages from this cycle, latched until a reset"
    if isinstance(cmd, commands.Stop):
        target.request_stop("stop command")
        return True, "stopping at the next cycle boundary"
    if isinstance(cmd, commands.Reset):
        if target.watchdog.fault is None:
            return False, "reset: no fault latched"
        ok, why = target.driver.clear_fault()
        if not ok:
            return False, f"reset refused by the driver: {why}"
        return target.watchdog.request_reset()
    if isinstance(cmd, commands.SetTorque):
        if gen is None:
            if cmd.amplitude or cmd.step:
                return False, "set torque: no set-point generator for a sine or a step"
            cycle.setpoints.tau_d_f = cmd.value
        elif cmd.step:  # the offset only: a running sine goes on, so check its peak
            if lim is not None and gen.torque.amplitude:
                lim.torque_sine("torque", cmd.value, gen.torque.amplitude, gen.torque.w / (2 * math.pi))
            gen.torque.offset = cmd.value
            return True, f"desired contact torque steps to {cmd.value:g} N m"
        else:
            gen.torque.set(t, cmd.value, cmd.amplitude, cmd.frequency)
        if cmd.amplitude:
            return True, f"desired contact torque {cmd.value:g} + {cmd.amplitude:g} sin(2 pi {cmd.frequency:g} t) N m"
        return True, f"desired contact torque {cmd.value:g} N m"
    if isinstance(cmd, commands.SetImpedance):
        return _impedance(target, cmd, t)
    if isinstance(cmd, commands.SetTrajectory):
        if gen is None:
            return False, "set trajectory: no set-point generator"
        q0 = cycle.setpoints.q_d2
        if lim is not None:
            lim.move("trajectory", q0, cmd.to, cmd.duration)
        gen.move(t, q0, cmd.to, cmd.duration)
        return True, f"q_d2 moves from {q0:.4g} to {cmd.to:g} rad in {cmd.duration:g} s"
    if isinstance(cmd, commands.SetMode):
        cycle.sup.unified = cmd.mode == "unified"
        return True, (f"mode {cmd.mode}: " + ("contact recognition on" if cycle.sup.unified else
                                              "pure impedance, torque control off"))
    if isinstance(cmd, commands.SetPosition):
        if gen is not None:
            gen.held = cmd.value
        else:
            cycle.setpoints.q_d2 = cmd.value
        return True, f"q_d2 held at {cmd.value:g} rad"
    if isinstance(cmd, commands.Status):
        return False, "status is a query: the operator server answers it"
    return False, f"unknown command {type(cmd).__name__}"


def _impedance(target: CommandTarget, cmd: commands.SetImpedance, t: float) -> tuple[bool, str]:
    """k_imp and d_imp (the stiffness ramped when the config asks), and q_d2 moved to q_d."""
    cycle, gen, lim = target.cycle, target.setpoints, target.limits
    sp = cycle.setpoints
    move = None
    if cmd.q_d is not None:
        if gen is None:
            return False, "set impedance --q-d: no set-point generator"
        q0 = sp.q_d2
        # the shortest quintic the speed limit allows (15/8 of the mean speed), >= MIN_MOVE
        peak = lim.max_speed if lim is not None else 1.0
        move = (q0, max(MIN_MOVE, 1.875 * abs(cmd.q_d - q0) / peak))
    k0 = sp.stiffness
    k1 = cmd.stiffness if cmd.stiffness is not None else k0
    ramp = target.stiffness_ramp > 0.0 and gen is not None and k1 != k0
    # damping first (a ratio then follows the ramped stiffness; an absolute damping holds)
    cycle.set_impedance(k0 if ramp else k1, damping_ratio=cmd.damping_ratio, damping=cmd.damping)
    if ramp:
        assert gen is not None
        gen.ramp_stiffness(t, k0, k1, target.stiffness_ramp, cycle.set_impedance)
    elif gen is not None:
        gen.ramp = None  # a stiffness given at once ends a ramp still running
    if move is not None:
        assert gen is not None and cmd.q_d is not None
        gen.move(t, move[0], cmd.q_d, move[1])
    msg = (f"stiffness ramps {k0:g} -> {k1:g} N m/rad over {target.stiffness_ramp:g} s" if ramp
           else f"stiffness {sp.stiffness:g} N m/rad") + f", damping {sp.damping:.4g} N m s/rad"
    if move is not None:
        msg += f", q_d2 moves to {cmd.q_d:g} rad in {move[1]:.3g} s"
    return True, msg
