"""A scenario's commands rehearsed against its set points before the run starts.

Some checks of a command need the state it lands in: a `set trajectory`'s peak speed from
where q_d2 is then, a `set torque --step` under the sine then running. The loop makes them
when it applies the command (pneuctl/runtime/apply.py); a scenario knows its whole timeline in
advance, so `check-config` and `sim` run the same `apply_command` on the scenario's own
set-point generator, cycle by cycle in the order the loop takes them, and refuse the scenario
when a command would be refused. Only the set points are rehearsed: what estop, reset and stop
do depends on the run (a reset is refused while its cause is present), and a scenario says so
with `expect: refused` on the command; `pneuctl sim` holds the run to that.
"""

from __future__ import annotations

from typing import Any

from pneuctl import commands
from pneuctl.control.impedance import damping_from_ratio
from pneuctl.control.limits import JointLimits, LimitError
from pneuctl.runtime.apply import CommandTarget, apply_command
from pneuctl.runtime.command_port import KINDS
from pneuctl.runtime.setpoints import SetpointGenerator

# commands whose outcome depends on the run, not on the set points
RUN_DEPENDENT = (commands.EStop, commands.Reset, commands.Stop, commands.Status)


class _Setpoints:
    q_d2 = 0.0
    tau_d_f = 0.0
    stiffness = 0.0
    damping = 0.0


class _Supervisor:
    unified = True


class _Cycle:
    """What apply_command changes on a cycle, without the compiled chain."""

    def __init__(self, J_c: float, stiffness: float, damping_ratio: float | None, damping: float | None,
                 unified: bool):
        self.J_c = J_c
        self.setpoints = _Setpoints()
        self.sup = _Supervisor()
        self.sup.unified = unified
        self.damping_ratio = damping_ratio
        self.set_impedance(stiffness, damping_ratio, damping)

    def set_impedance(self, stiffness: float, damping_ratio: float | None = None,
                      damping: float | None = None) -> None:
        sp = self.setpoints
        sp.stiffness = stiffness
        if damping is not None:
            self.damping_ratio, sp.damping = None, damping
        elif damping_ratio is not None:
            self.damping_ratio = damping_ratio
        if self.damping_ratio is not None:
            sp.damping = damping_from_ratio(self.damping_ratio, stiffness, self.J_c)


def rehearse(scenario: Any, cfg: Any, limits: JointLimits) -> list[tuple[int, float, str]]:
    """(command index, time, why) of every command of `scenario` the loop would refuse, given
    the set points the scenario's trajectory, torque profile and earlier commands make."""
    Ts = cfg.loop.period
    imp = cfg.controller.impedance
    cycle = _Cycle(cfg.controller_model.J_c, imp.stiffness, imp.damping_ratio, imp.damping,
                   cfg.supervisor.mode == "unified")
    gen = SetpointGenerator(scenario.trajectory, scenario.torque)
    target = CommandTarget(cycle=cycle, setpoints=gen, limits=limits, watchdog=None, driver=None,  # type: ignore[arg-type]
                           request_stop=lambda why: None, stiffness_ramp=cfg.setpoints.stiffness_ramp)
    parsed: list[tuple[int, int, int, commands.Command]] = []
    for i, c in enumerate(scenario.commands):
        try:
            cmd = commands.parse(c.command, limits)
        except commands.CommandError:
            continue  # the parser's refusal is reported on its own
        if not isinstance(cmd, commands.Status):
            parsed.append((int(round(c.at / Ts)), KINDS.index(type(cmd)), i, cmd))
    out: list[tuple[int, float, str]] = []
    # the port holds one request per kind: of two in one cycle the later replaces the earlier,
    # and the loop takes them in the port's order of kinds, not in the file's
    last = {(k, kind): i for k, kind, i, _ in parsed}
    gen.update(0.0, cycle.setpoints)
    for k, kind, i, cmd in sorted(parsed):
        t = k * Ts
        if last[(k, kind)] != i:
            out.append((i, t, f"commands.{last[(k, kind)]} of the same kind lands in the same cycle and replaces "
                              f"it before the loop takes it"))
            continue
        if isinstance(cmd, RUN_DEPENDENT):
            continue
        if k > 0:
            gen.update((k - 1) * Ts, cycle.setpoints)  # the set points the loop's cycle k starts from
        try:
            ok, msg = apply_command(target, cmd, t, "scenario")
        except LimitError as e:
            ok, msg = False, str(e)
        if not ok:
            out.append((i, t, msg))
    return out
