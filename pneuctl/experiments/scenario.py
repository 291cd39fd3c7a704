"""Scripted SIL experiments: schema, set-point profiles, timed events.

A scenario file names its base config, how long to run, the seed, the desired trajectory
q_d2(t), the desired contact torque tau_d_f(t), environment events (place / move / remove
the contact) and operator commands at given times:

    name: contact-loss
    config: ../sil.yaml              # relative to the scenario file
    overrides: {controller: {tank: {initial: 0.02}}}   # merged over the config
    duration: 10.0
    seed: 1
    trajectory:
      start: 0.0
      segments:
        - {hold: 0.5}
        - {move_to: 0.4, duration: 1.0}            # quintic, zero velocity at both ends
        - {repeat: 2, segments: [{move_to: 0.2, duration: 0.5}, {move_to: 0.0, duration: 0.5}]}
    torque: {offset: 0.3, amplitude: 0.1, frequency: 2.0, steps: [{at: 5.0, value: 0.4}]}
    environment:
      - {at: 0.0, contact_angle_deg: -0.57}
      - {at: 6.0, remove_contact: true}
    commands:
      - {at: 3.0, command: "set impedance --stiffness 0.5"}
    metrics: {kind: contact_loss}
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from hal import registry
from hal.configfile import (
    ConfigError,
    ConfigTree,
    FieldProblems,
    deep_merge,
    display_path,
    load_tree,
    parse_sets,
    problem_lines,
    validate,
    with_sets,
)
from hal.model.params import Strict, derived, plausible
from hal.model.stability import step_problems
from hal.sil.faults import FaultEvent
from pneuctl import commands
from pneuctl.config import Config, config_only_keys, file_kind, has_keys, refuse_scenario_files, validate_config
from pneuctl.control.limits import JointLimits, LimitError
from pneuctl.experiments.rehearsal import rehearse
from pneuctl.runtime.causes import Cause
from pneuctl.runtime.setpoints import Segment, TorqueProfile, Trajectory

MAX_PIECES = 100_000  # expanded trajectory pieces: a tuple of 4 floats each, ~20 MB at the limit


def expanded_pieces(segs: list[Segment]) -> int:
    """Pieces the segments expand to, repeats multiplied out (without expanding them)."""
    return sum(s.repeat * expanded_pieces(s.segments) if s.repeat is not None else 1 for s in segs)


def expanded_duration(segs: list[Segment]) -> float:
    """Duration of the segments, repeats multiplied out (without expanding them), s."""
    out = 0.0
    for s in segs:
        if s.repeat is not None:
            inner = expanded_duration(s.segments)
            out += inner * min(s.repeat, 10 ** 300) if inner else 0.0  # an int beyond 1e308 is no float
        else:
            out += s.hold if s.hold is not None else s.duration
    return out


def _count(n: int) -> str:
    return str(n) if n < 10 ** 15 else f"about 1e{len(str(n)) - 1}"


def _pieces_formula(segs: list[Segment]) -> str:
    """How the piece count of `segs` arises, e.g. `100000 x 100000 x 1` or `2 + 3 x (1 + 2)`."""
    plain = sum(1 for s in segs if s.repeat is None)
    terms = [str(plain)] if plain else []
    for s in segs:
        if s.repeat is not None:
            inner = _pieces_formula(s.segments)
            terms.append(f"{s.repeat} x " + (f"({inner})" if " + " in inner else inner))
    return " + ".join(terms)


def trajectory_problems(tr: Trajectory) -> list[tuple[tuple, str]]:
    """The trajectory's expansion against MAX_PIECES, counted without expanding it."""
    n = expanded_pieces(tr.segments)
    if n <= MAX_PIECES:
        return []
    formula = _pieces_formula(tr.segments)
    formula = f"{formula} = {_count(n)}" if len(formula) <= 120 and formula != str(n) else _count(n)
    return [(("trajectory", "segments"), f"expands to {formula} pieces lasting {expanded_duration(tr.segments):.6g} "
             f"s, more than the {MAX_PIECES} pieces a run may hold (nested repeats multiply)")]


_BEFORE_END = derived("before the scenario's end (load_scenario)")
_IN_STROKE = derived("within the stroke (_environment_problems)", lower=True)


class EnvEvent(Strict):
    at: Annotated[float, _BEFORE_END] = Field(ge=0)
    contact_angle: Annotated[float | None, _IN_STROKE] = None
    contact_angle_deg: Annotated[float | None, _IN_STROKE] = None
    stiffness: Annotated[float, plausible(None, 1.0e6, "at most 1e6, like sil.contact.stiffness")] | None = Field(
        None, ge=0, description="contact stiffness k_c, N m/rad; default: the config's sil.contact.stiffness")
    damping: Annotated[float, plausible(None, 1.0e4, "at most 1e4, like sil.contact.damping")] | None = Field(
        None, ge=0, description="contact damping d_c, N m s/rad; default: the config's sil.contact.damping")
    remove_contact: bool = False

    @model_validator(mode="after")
    def _what(self):
        placing = self.contact_angle is not None or self.contact_angle_deg is not None
        if placing == self.remove_contact:
            raise ValueError("an environment event either places the contact (contact_angle or "
                             "contact_angle_deg) or removes it (remove_contact: true)")
        if self.contact_angle is not None and self.contact_angle_deg is not None:
            raise ValueError("give one of contact_angle and contact_angle_deg")
        return self

    @property
    def angle(self) -> float:
        return self.contact_angle if self.contact_angle is not None else math.radians(self.contact_angle_deg)


class TimedCommand(Strict):
    at: Annotated[float, _BEFORE_END] = Field(ge=0)
    command: str
    expect: Literal["accepted", "refused"] = Field(
        "accepted", description="what the loop must answer: a scenario whose command is answered otherwise "
        "fails (`pneuctl sim` exits 3); refused for a command the scenario gives to show it refused (a reset "
        "while the fault's cause is present)")


# what a latched fault is called in `expect.faults` and in the fault event's `kind`
FAULT_KINDS = tuple(c.name.lower() for c in Cause if c is not Cause.NONE)


class Expectations(Strict):
    faults: list[Literal[FAULT_KINDS]] = Field(  # type: ignore[valid-type]
        [], max_length=len(FAULT_KINDS), description="the faults the scenario means to latch (e.g. what its "
        "injected faults cause); any other fault makes `pneuctl sim` exit 3, as `pneuctl run` does")


class MetricsSpec(Strict):
    kind: Literal["contact_loss", "tracking", "step", "none"] = "none"
    settle: float = Field(1.0, ge=0, le=600.0, description="tracking: time after torque control starts before "
                          "fitting, s; at most 600 s, the longest scenario")


MAX_DURATION = 600.0  # s: 1.5e6 cycles at 0.4 ms, ~0.5 GB of telemetry (43 channels) read back whole
MAX_FAULTS = 100  # every sample is checked against every fault


class Scenario(Strict):
    name: str
    description: str | None = None
    config: str = Field(description="base config file, relative to the scenario file")
    overrides: dict = {}
    duration: float = Field(gt=0, le=MAX_DURATION, description="simulated time, s; at most 10 min (the "
                            "telemetry of a run is read back whole for its metrics: ~0.5 GB at 0.4 ms)")
    seed: int | None = Field(None, ge=0, le=2 ** 63 - 1)
    trajectory: Trajectory = Trajectory()
    torque: TorqueProfile = TorqueProfile()
    environment: list[EnvEvent] = []
    commands: list[TimedCommand] = []
    faults: list[FaultEvent] = Field([], max_length=MAX_FAULTS,
                                     description="sensor / driver faults injected into the SIL driver")
    metrics: MetricsSpec = MetricsSpec()
    expect: Expectations = Expectations()
    notes: str | None = None

    @model_validator(mode="after")
    def _bounded(self):
        problems = trajectory_problems(self.trajectory)
        if problems:
            raise FieldProblems(problems)
        return self


@dataclass
class LoadedScenario:
    scenario: Scenario
    config: Config
    file: str
    config_tree: ConfigTree


def is_scenario(data: dict) -> bool:
    """A scenario has keys only a scenario has (config, duration, trajectory, ...) and none
    that only a config has (driver, plant, ...)."""
    return file_kind(data) == "scenario"


def load_scenario(path: str | os.PathLike, seed: int | None = None, sets: Sequence[str] = ()) -> LoadedScenario:
    """Load a scenario and its config (with its overrides, the seed and the command line's
    `--set KEY=VALUE` items, in that order, applied); ConfigError on bad input."""
    given = parse_sets(sets)  # the command line's mistakes first, before any file is read
    tree = load_tree(path)
    if file_kind(tree.data) == "config":
        raise ConfigError(f"{tree.file}: this is a config file (it has "
                          f"{has_keys(tree.data, config_only_keys(), ('driver', 'plant'))}), but a scenario is "
                          f"expected here (a scenario names its config and a duration, see config/scenarios); "
                          f"run a config with `pneuctl run --config {tree.file}`")
    sc = validate(Scenario, tree)
    base = Path(path).parent / sc.config
    ctree = load_tree(base)
    refuse_scenario_files(ctree, sim_hint=False)
    data = deep_merge(ctree.data, sc.overrides)
    sim = registry.SIMULATION.section  # the faults and the seed are the plant simulation's
    if sc.faults:
        section = dict(data.get(sim) or {})
        section["faults"] = list(section.get("faults") or []) + [f.model_dump() for f in sc.faults]
        data = deep_merge(data, {sim: section})
    if seed is not None or sc.seed is not None:
        data = deep_merge(data, {sim: {"seed": seed if seed is not None else sc.seed}})
    for k in _paths(sc.overrides):
        ctree.origins[k] = (display_path(Path(path)), tree.origin(("overrides",) + k)[1]
                            if tree.origin(("overrides",) + k) else 0)
    ctree = ConfigTree(data=data, origins=ctree.origins, file=ctree.file, files=ctree.files, keys=ctree.keys)
    ctree = with_sets(ctree, given)
    cfg = validate_config(ctree)
    if not registry.spec(cfg.driver).simulated:
        raise ConfigError(f"{tree.file}: config: a scenario runs the simulated plant; {sc.config} has "
                          f"driver {cfg.driver!r}")
    limits = JointLimits.from_config(cfg)
    lines = []
    for i, c in enumerate(sc.commands):
        try:
            if isinstance(commands.parse(c.command, limits), commands.Status):
                lines.append(f"{tree.file}: commands.{i}.command: status is a query of the operator interface, "
                             f"not a command a scenario can give")
        except commands.CommandError as e:
            lines.append(f"{tree.file}: commands.{i}.command: {e}")
    lines += [f"{tree.file}: commands.{i}.command: at {t:g} s the loop would refuse it: {why}"
              for i, t, why in rehearse(sc, cfg, limits) if sc.commands[i].expect == "accepted"]
    lines += _environment_problems(sc, cfg, tree, ctree)
    lines += problem_lines(tree, setpoint_problems(sc, limits))
    timed = ([("environment", i, e.at) for i, e in enumerate(sc.environment)]
             + [("commands", i, c.at) for i, c in enumerate(sc.commands)]
             + [("faults", i, f.at) for i, f in enumerate(sc.faults)]
             + [("torque.steps", i, st.at) for i, st in enumerate(sc.torque.steps)])
    for name, i, t in timed:
        if t >= sc.duration:
            lines.append(f"{tree.file}: {name}.{i}.at: at {t:g} s it would never happen: the run ends at "
                         f"{sc.duration:g} s")
    if lines:
        raise ConfigError(lines)
    return LoadedScenario(sc, cfg, tree.file, ctree)


def setpoint_problems(sc: Scenario, limits: JointLimits) -> list:
    """The trajectory and the torque profile against the joint's limits: every move's end
    inside the soft angle limits and its peak speed at most max_speed, and the desired torque
    (offset or step value, plus the sine's amplitude) at most tau_max."""
    out: list = []
    try:
        limits.angle("start", sc.trajectory.start)
    except LimitError as e:
        out.append(([("trajectory", "start")], str(e).split(": ", 1)[1]))
    q = sc.trajectory.start
    for path, seg in _moves(sc.trajectory.segments, ("trajectory", "segments")):
        target = seg.move_to if seg.move_to is not None else math.radians(seg.move_to_deg)
        try:
            limits.move("move", q, target, seg.duration)
        except LimitError as e:
            out.append(([path + ("move_to" if seg.move_to is not None else "move_to_deg",)],
                        str(e).split(": ", 1)[1]))
            break  # the next moves start from a wrong place: one line says enough
        q = target
    tp = sc.torque
    if tp.frequency > 0.0:
        try:
            limits.torque_sine("torque", tp.offset, tp.amplitude, tp.frequency)
        except LimitError as e:  # the same check as `set torque --sine` (its peak: below, per level)
            what, msg = str(e).split(": ", 1)
            if what in ("torque frequency", "torque amplitude"):
                out.append(([("torque", what.split()[1])], msg))
    for loc, level in [(("torque", "offset"), tp.offset)] + [(("torque", "steps", i, "value"), st.value)
                                                             for i, st in enumerate(tp.steps)]:
        peak = abs(level) + abs(tp.amplitude)
        try:
            limits.torque("torque", peak)
        except LimitError:
            out.append(([loc], f"|{level:g}| + amplitude {abs(tp.amplitude):g} = {peak:g} N m is above tau_max = "
                               f"{limits.tau_max:.4g} N m"))
    return out


def _moves(segs: list, prefix: tuple):
    """(path, segment) of every move, in the order they run (a repeat's segments once each:
    a repeat that starts and ends at the same angle repeats the same moves)."""
    for i, seg in enumerate(segs):
        if seg.repeat is not None:
            for _ in range(min(seg.repeat, 2)):  # twice covers the move from the end back to the start
                yield from _moves(seg.segments, prefix + (i, "segments"))
        elif seg.hold is None:
            yield prefix + (i,), seg


def _environment_problems(sc: Scenario, cfg: Config, tree: ConfigTree, ctree: ConfigTree) -> list[str]:
    """Every contact the scenario places lies inside the stroke and is resolved by the plant's step."""
    P = cfg.model
    lines = []
    for i, e in enumerate(sc.environment):
        if e.remove_contact:
            continue
        if abs(e.angle) > P.q_limit:
            key = "contact_angle" if e.contact_angle is not None else "contact_angle_deg"
            lines += problem_lines(tree, [(("environment", i, key), f"the contact must lie within the stroke, "
                                           f"|q_c| <= {P.q_limit:.4g} rad (got {e.angle:.4g} rad)")])
        c = cfg.simulation.contact
        k = e.stiffness if e.stiffness is not None else c.stiffness
        d = e.damping if e.damping is not None else c.damping
        for locs, msg in step_problems(P, cfg.simulation.step, k, d):
            own = [("environment", i, loc[-1]) for loc in locs
                   if loc[:2] == (registry.SIMULATION.section, "contact") and getattr(e, loc[-1]) is not None]
            if own:
                lines += problem_lines(tree, [(own, msg)])
            else:  # the config's contact, or its step, placed by this event
                lines += [f"{line} (for the contact placed by {tree.file}: environment.{i})"
                          for line in problem_lines(ctree, [(locs, msg)])]
    return lines


def _paths(d: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for k, v in d.items():
        out.append(prefix + (k,))
        if isinstance(v, dict):
            out += _paths(v, prefix + (k,))
    return out
