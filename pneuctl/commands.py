"""Operator commands: parsed from text, applied to a running cycle at a cycle boundary.

The same commands come from scenario files now and from the operator CLI later:

    set torque 0.3                          desired contact torque tau_d_f, N m
    set impedance --stiffness 0.5 [--damping-ratio 0.7 | --damping 0.01]
    set position 0.2                        desired trajectory q_d2 (holds it), rad
    reset                                   clear a latched fault (only once its cause is gone)
    stop                                    end the run (safe state, recording flushed)

A malformed command raises CommandError with a one-line message naming the field, the value
and what is allowed; it never stops a running loop.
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
    value: float


@dataclass(frozen=True)
class SetImpedance:
    stiffness: float | None = None
    damping_ratio: float | None = None
    damping: float | None = None


@dataclass(frozen=True)
class SetPosition:
    value: float


@dataclass(frozen=True)
class Reset:
    pass


@dataclass(frozen=True)
class Stop:
    pass


Command = SetTorque | SetImpedance | SetPosition | Reset | Stop

MAX_LENGTH = 256  # characters: the longest command is well under 100; anything longer is refused unread
ECHO = 40  # characters of a bad value echoed back in a message


def _echo(text: str) -> str:
    """A value as it goes into an error message: repr, cut to ECHO characters."""
    r = repr(text)
    return r if len(r) <= ECHO else r[:ECHO] + f"... ({len(text)} characters)"


USAGE = ("set torque NM | set impedance [--stiffness K] [--damping-ratio Z | --damping D] | "
         "set position RAD | reset | stop")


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
    if words in (["reset"], ["stop"]):
        return Reset() if words[0] == "reset" else Stop()
    if len(words) < 2 or words[0] != "set":
        raise CommandError(f"command: unknown command {_echo(text)}; use: {USAGE}")
    what, args = words[1], words[2:]
    try:
        if what == "torque":
            if len(args) != 1:
                raise CommandError(f"set torque: needs one value in N m (got {_cut(' '.join(args)) or 'nothing'})")
            v = _number("torque", args[0])
            return SetTorque(limits.torque("torque", v) if limits else v)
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


def _impedance(args: list[str], limits: JointLimits | None) -> SetImpedance:
    opts: dict[str, float] = {}
    names = {"--stiffness": "stiffness", "--damping-ratio": "damping_ratio", "--damping": "damping"}
    i = 0
    while i < len(args):
        key = args[i]
        if key not in names:
            raise CommandError(f"set impedance: unknown option {_echo(key)}; allowed: {', '.join(names)}")
        if i + 1 >= len(args):
            raise CommandError(f"set impedance: {key} needs a value")
        opts[names[key]] = _number(key.lstrip("-"), args[i + 1], 0.0)
        i += 2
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
    return SetImpedance(**opts)
