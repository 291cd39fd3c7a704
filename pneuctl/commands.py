"""Operator commands: one vocabulary for the operator socket, the CLI and scenario files.

Parsed from text, applied to a running cycle at a cycle boundary (pneuctl.runtime.loop):

    set torque NM                           tau_d_f = NM from the next cycle (any sine stops)
    set torque NM --sine A,F                tau_d_f = NM + A sin(2 pi F (t - t_cmd)), N m, Hz
    set torque NM --step                    the offset steps to NM; a running sine goes on
                                            (a scenario's torque step)
    set impedance [--stiffness K] [--damping-ratio Z | --damping D] [--q-d RAD]
                                            k_imp, d_imp, and q_d2 (a quintic move to it, as
                                            fast as limits.max_speed allows); the stiffness is
                                            ramped over setpoints.stiffness_ramp when the config
                                            asks for it
    set trajectory --to RAD --duration S    a quintic move of q_d2 from where it is, as in scenarios
    set position RAD                        hold q_d2 at RAD from the next cycle
    mode impedance | mode unified           pure impedance (no contact recognition, PID off), or
                                            the paper's unified torque/impedance control
    stop                                    end the run (safe state, recording flushed)
    estop                                   safe voltages from the next cycle, latched until reset
    reset                                   clear a latched fault (only once its cause is gone)
    status                                  a query: answered by the operator server from the
                                            loop's published state, never sent into the loop

A malformed command raises CommandError with a one-line message naming the field, the value
and what is allowed; it never stops a running loop. Values that can be judged from the text
alone are checked here against the joint's limits (pneuctl.control.limits); the few that
depend on where the joint is now (a move's peak speed from the current q_d2, a torque step
under a running sine) are checked by the loop when it applies the command, with the same
kind of message, and a refused command changes nothing.
"""

from __future__ import annotations

import math
import shlex
from dataclasses import dataclass

from pneuctl.control.limits import JointLimits, LimitError


class CommandError(ValueError):
    pass


@dataclass(frozen=True)
class SetTorque:
    value: float  # the constant, the sine's offset, or the step's new offset, N m
    amplitude: float = 0.0  # N m (with frequency: offset + sine)
    frequency: float = 0.0  # Hz
    step: bool = False  # change only the offset; a running sine goes on


@dataclass(frozen=True)
class SetImpedance:
    stiffness: float | None = None
    damping_ratio: float | None = None
    damping: float | None = None
    q_d: float | None = None  # rad: q_d2 moves there (quintic, as fast as the speed limit allows)


@dataclass(frozen=True)
class SetPosition:
    value: float


@dataclass(frozen=True)
class SetTrajectory:
    to: float  # rad
    duration: float  # s


@dataclass(frozen=True)
class SetMode:
    mode: str  # "impedance" or "unified"


@dataclass(frozen=True)
class EStop:
    pass


@dataclass(frozen=True)
class Status:
    """A query, not a command for the loop: the operator server answers it."""


@dataclass(frozen=True)
class Reset:
    pass


@dataclass(frozen=True)
class Stop:
    pass


Command = SetTorque | SetImpedance | SetPosition | SetTrajectory | SetMode | EStop | Reset | Stop | Status

MODES = ("impedance", "unified")
MAX_DURATION = 600.0  # s: a move longer than a scenario may last is a typing error

MAX_LENGTH = 256  # characters: the longest command is well under 100; anything longer is refused unread
ECHO = 40  # characters of a bad value echoed back in a message


def _echo(text: str) -> str:
    """A value as it goes into an error message: repr, cut to ECHO characters."""
    r = repr(text)
    return r if len(r) <= ECHO else r[:ECHO] + f"... ({len(text)} characters)"


USAGE = ("set torque NM [--sine A,F | --step] | set impedance [--stiffness K] [--damping-ratio Z | --damping D] "
         "[--q-d RAD] | set trajectory --to RAD --duration S | set position RAD | mode impedance|unified | "
         "stop | estop | reset | status")
SIMPLE = {"reset": Reset, "stop": Stop, "estop": EStop, "status": Status}


def _cut(text: str) -> str:
    return text if len(text) <= ECHO else text[:ECHO] + "..."


def _number(field: str, text: str, lo: float | None = None, hi: float | None = None) -> float:
    try:
        v = float(text)
    except ValueError:
        raise CommandError(f"{field}: must be a number (got {_echo(text)})") from None
    if not math.isfinite(v):
        raise CommandError(f"{field}: must be finite (got {_echo(text)})")
    if lo is not None and v < lo:
        raise CommandError(f"{field}: must be >= {lo:g} (got {v:g})")
    if hi is not None and v > hi:
        raise CommandError(f"{field}: must be <= {hi:g} (got {v:g})")
    return v


def parse(text: str, limits: JointLimits | None = None) -> Command:
    """Parse one command line. With the joint's `limits` (pneuctl.control.limits), every value
    is checked against them (a value at a limit, as the limit is shown, is accepted); without,
    only the syntax and the signs are (for a command that has no joint to go to yet)."""
    if len(text) > MAX_LENGTH:  # before anything looks at it: a huge line costs nothing
        raise CommandError(f"command: longer than {MAX_LENGTH} characters (got {len(text)})")
    try:
        words = shlex.split(text)
    except ValueError as e:
        raise CommandError(f"command: {e} (got {_echo(text)})") from None
    if len(words) == 1 and words[0] in SIMPLE:
        return SIMPLE[words[0]]()
    if words and words[0] == "mode":
        if len(words) != 2 or words[1] not in MODES:
            got = _cut(" ".join(words[1:])) or "nothing"
            raise CommandError(f"mode: must be one of {', '.join(MODES)} (got {got})")
        return SetMode(words[1])
    if words and words[0] in SIMPLE:
        raise CommandError(f"{words[0]}: takes no arguments (got {_cut(' '.join(words[1:]))})")
    if len(words) < 2 or words[0] != "set":
        raise CommandError(f"command: unknown command {_echo(text)}; use: {USAGE}")
    what, args = words[1], words[2:]
    try:
        if what == "torque":
            return _torque(args, limits)
        if what == "trajectory":
            return _trajectory(args, limits)
        if what == "position":
            if len(args) != 1:
                raise CommandError(f"set position: needs one value in rad (got {_cut(' '.join(args)) or 'nothing'})")
            v = _number("position", args[0])
            return SetPosition(limits.angle("position", v) if limits else v)
        if what == "impedance":
            return _impedance(args, limits)
    except LimitError as e:
        raise CommandError(str(e)) from None
    raise CommandError(f"command: unknown setting {_echo(what)}; use: {USAGE}")


def _options(what: str, args: list[str], names: dict[str, str], flags: tuple[str, ...] = ()) -> dict[str, str]:
    """--key value pairs (and bare flags) into {name: text}; each key at most once."""
    opts: dict[str, str] = {}
    i = 0
    while i < len(args):
        key = args[i]
        if key in flags:
            opts[key.lstrip("-")] = ""
            i += 1
            continue
        if key not in names:
            raise CommandError(f"{what}: unknown option {_echo(key)}; allowed: {', '.join(list(names) + list(flags))}")
        if names[key] in opts:
            raise CommandError(f"{what}: {key} given twice")
        if i + 1 >= len(args):
            raise CommandError(f"{what}: {key} needs a value")
        opts[names[key]] = args[i + 1]
        i += 2
    return opts


def _torque(args: list[str], limits: JointLimits | None) -> SetTorque:
    if not args or args[0].startswith("--"):
        raise CommandError(f"set torque: needs a value in N m first (got {_cut(' '.join(args)) or 'nothing'})")
    if len(args) > 1 and not args[1].startswith("--"):
        raise CommandError(f"set torque: needs one value in N m (got {_cut(' '.join(args))})")
    value = _number("torque", args[0])
    opts = _options("set torque", args[1:], {"--sine": "sine"}, flags=("--step",))
    if "sine" in opts and "step" in opts:
        raise CommandError("set torque: give one of --sine and --step, not both")
    if "sine" in opts:
        parts = opts["sine"].split(",")
        if len(parts) != 2:
            raise CommandError(f"sine: must be AMPLITUDE,FREQUENCY in N m and Hz, e.g. 0.1,2 "
                               f"(got {_echo(opts['sine'])})")
        amplitude = _number("sine amplitude", parts[0].strip(), 0.0)
        frequency = _number("sine frequency", parts[1].strip())
        if frequency <= 0.0:
            raise CommandError(f"sine frequency: must be > 0 Hz (got {frequency:g})")
        if limits is not None:
            limits.torque_sine("torque", value, amplitude, frequency)
            value = limits.torque("torque", value)
        return SetTorque(value, amplitude, frequency)
    # a step's peak with a running sine is the loop's to check (it knows the sine)
    return SetTorque(limits.torque("torque", value) if limits else value, step="step" in opts)


def _trajectory(args: list[str], limits: JointLimits | None) -> SetTrajectory:
    opts = _options("set trajectory", args, {"--to": "to", "--duration": "duration"})
    missing = [f"--{k}" for k in ("to", "duration") if k not in opts]
    if missing:
        raise CommandError(f"set trajectory: needs {' and '.join(missing)} (e.g. set trajectory --to 0.2 --duration 1)")
    to = _number("to", opts["to"])
    duration = _number("duration", opts["duration"], hi=MAX_DURATION)
    if duration <= 0.0:
        raise CommandError(f"duration: must be > 0 s (got {duration:g})")
    if limits is not None:
        to = limits.angle("to", to)  # the peak speed from where q_d2 is: checked by the loop
    return SetTrajectory(to, duration)


def _impedance(args: list[str], limits: JointLimits | None) -> SetImpedance:
    names = {"--stiffness": "stiffness", "--damping-ratio": "damping_ratio", "--damping": "damping", "--q-d": "q_d"}
    texts = _options("set impedance", args, names)
    opts: dict[str, float] = {}
    for key, text in texts.items():
        opts[key] = _number(key.replace("_", "-"), text, None if key == "q_d" else 0.0)
    if not opts:
        raise CommandError(f"set impedance: give at least one of {', '.join(names)}")
    if "damping_ratio" in opts and "damping" in opts:
        raise CommandError("set impedance: give one of --damping-ratio and --damping, not both")
    if limits is not None:
        if "stiffness" in opts:
            opts["stiffness"] = limits.stiffness("stiffness", opts["stiffness"])
        if "damping" in opts:
            opts["damping"] = limits.damping("damping", opts["damping"])
        if "damping_ratio" in opts:
            # with the stiffness given, or the stiffest allowed one (the ratio then holds on any)
            opts["damping_ratio"] = limits.damping_ratio("damping-ratio", opts["damping_ratio"],
                                                         opts.get("stiffness", limits.k_max))
        if "q_d" in opts:
            opts["q_d"] = limits.angle("q-d", opts["q_d"])
    return SetImpedance(**opts)
