"""Set-point generators: the desired trajectory q_d2(t) and the desired contact torque tau_d_f(t).

Evaluated by the loop once per cycle, at the cycle boundary (after the commands of that
cycle are applied), from the cycle's time k Ts: scenario files, the config's constant set
points and operator commands all feed the same two profiles. What the commands do
(pneuctl.commands; the loop checks them against the joint's limits first):

    set position          holds q_d2 at a value
    set trajectory        replaces the trajectory by one quintic move from the current q_d2
    set torque            a constant (the sine and any steps still to come end), or offset + a
                          sine whose phase starts at the command (so tau_d_f starts at the
                          offset, without a jump), or `--step`: the offset only (the sine goes on)
    set impedance         with `setpoints.stiffness_ramp` > 0, the stiffness follows a quintic
                          ramp from its current value over that time instead of a step
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Annotated

from pydantic import Field, model_validator

from hal.model.params import Strict, derived
from pneuctl.control.cycle import Setpoints
from pneuctl.control.supervisor import smooth_step

MAX_SEGMENT = 600.0  # s: a hold or move longer than the longest scenario is a typing error
_LIMITS = derived("the joint's limits (pneuctl.experiments.scenario.setpoint_problems)", lower=True)
_BEFORE_END = derived("before the scenario's end (pneuctl.experiments.scenario.load_scenario)")

class Segment(Strict):
    hold: float | None = Field(None, ge=0, le=MAX_SEGMENT, description="hold the current angle for this long, s; "
                               "at most 600 s, the longest scenario")
    move_to: Annotated[float | None, _LIMITS] = Field(None, description="move smoothly to this angle, rad")
    move_to_deg: Annotated[float | None, _LIMITS] = Field(None, description="the same in degrees")
    duration: float | None = Field(None, gt=0, le=MAX_SEGMENT, description="duration of the move, s; at most 600 s")
    repeat: Annotated[int | None, derived("the expanded pieces at most MAX_PIECES "
                                          "(pneuctl.experiments.scenario.trajectory_problems)")] = Field(
        None, ge=1, description="repeat `segments` this many times")
    segments: list["Segment"] | None = None

    @model_validator(mode="after")
    def _one_kind(self):
        kinds = [k for k in ("hold", "move_to", "move_to_deg", "repeat") if getattr(self, k) is not None]
        if len(kinds) != 1:
            raise ValueError(f"a segment is one of hold, move_to, move_to_deg, repeat "
                             f"(got {', '.join(kinds) or 'none'})")
        if kinds[0] in ("move_to", "move_to_deg") and self.duration is None:
            raise ValueError(f"{kinds[0]} needs a duration")
        if kinds[0] == "repeat" and not self.segments:
            raise ValueError("repeat needs segments")
        return self


class Trajectory(Strict):
    start: Annotated[float, _LIMITS] = Field(0.0, description="q_d2 at t = 0, rad")
    segments: list[Segment] = []


class TorqueStep(Strict):
    at: Annotated[float, _BEFORE_END] = Field(ge=0)
    value: Annotated[float, _LIMITS]


class TorqueProfile(Strict):
    """tau_d_f(t) = (offset, or the latest step's value) + amplitude sin(2 pi frequency t)."""

    offset: Annotated[float, _LIMITS] = 0.0
    amplitude: Annotated[float, _LIMITS] = 0.0
    frequency: Annotated[float, _LIMITS] = Field(0.0, ge=0)
    steps: list[TorqueStep] = []



class TrajectoryProfile:
    """q_d2(t) from a Trajectory: pieces (t0, t1, q0, q1), evaluated in O(1) for rising t."""

    @classmethod
    def move(cls, t0: float, q0: float, q1: float, duration: float) -> TrajectoryProfile:
        """One quintic move from q0 at t0 to q1 at t0 + duration (an operator's `set trajectory`;
        built without the schema, in the loop's thread)."""
        self = cls.__new__(cls)
        self.pieces = [(t0, t0 + duration, q0, q1)]
        self._t, self._q, self.end_q, self._i = t0 + duration, q1, q1, 0
        return self

    def __init__(self, tr: Trajectory):
        self.pieces: list[tuple[float, float, float, float]] = []
        self._t = 0.0
        self._q = tr.start
        self._add(tr.segments)
        self.end_q = self._q
        self._i = 0

    def _add(self, segs: list[Segment]) -> None:
        for s in segs:
            if s.hold is not None:
                self.pieces.append((self._t, self._t + s.hold, self._q, self._q))
                self._t += s.hold
            elif s.repeat is not None:
                for _ in range(s.repeat):
                    self._add(s.segments)
            else:
                target = s.move_to if s.move_to is not None else math.radians(s.move_to_deg)
                self.pieces.append((self._t, self._t + s.duration, self._q, target))
                self._t += s.duration
                self._q = target

    def __call__(self, t: float) -> float:
        if t >= self._t:  # past the last piece (the common case once a trajectory has ended)
            return self.end_q
        p = self.pieces
        if self._i >= len(p) or t < p[self._i][0]:
            self._i = 0
        while self._i < len(p) and t >= p[self._i][1]:
            self._i += 1
        if self._i >= len(p):
            return self.end_q
        t0, t1, q0, q1 = p[self._i]
        if t < t0:
            return q0
        return q0 + (q1 - q0) * smooth_step((t - t0) / (t1 - t0))


class TorqueFunction:
    def __init__(self, tp: TorqueProfile):
        self.offset = tp.offset
        self.amplitude = tp.amplitude
        self.w = 2.0 * math.pi * tp.frequency
        self.steps = sorted((s.at, s.value) for s in tp.steps)
        self._i = 0
        self._next = self._next_step_time()
        self.t0 = 0.0  # the sine's phase origin (an operator's sine starts at its command)

    def _next_step_time(self) -> float:
        return self.steps[self._i][0] - 1e-12 if self._i < len(self.steps) else math.inf

    def __call__(self, t: float) -> float:
        if t >= self._next:
            while self._i < len(self.steps) and t >= self.steps[self._i][0] - 1e-12:
                self.offset = self.steps[self._i][1]
                self._i += 1
            self._next = self._next_step_time()
        return self.offset + self.amplitude * math.sin(self.w * (t - self.t0))

    def set(self, t: float, offset: float, amplitude: float = 0.0, frequency: float = 0.0) -> None:
        """From now on offset + amplitude sin(2 pi frequency (t' - t)); the steps still to come end."""
        self.offset, self.amplitude, self.w, self.t0 = offset, amplitude, 2.0 * math.pi * frequency, t
        self.steps, self._i, self._next = [], 0, math.inf


class SetpointGenerator:
    """q_d2 and tau_d_f for each cycle, written into the cycle's Setpoints."""

    def __init__(self, trajectory: Trajectory, torque: TorqueProfile):
        self.trajectory = TrajectoryProfile(trajectory)
        self.torque = TorqueFunction(torque)
        self.held: float | None = None  # a `set position` holds q_d2 here instead of the trajectory
        # a stiffness ramp in progress: (t0, duration, k0, k1, apply); apply(k) sets the cycle's k_imp
        self.ramp: tuple[float, float, float, float, Callable[[float], None]] | None = None

    @classmethod
    def constant(cls, position: float, torque: float) -> SetpointGenerator:
        return cls(Trajectory(start=position), TorqueProfile(offset=torque))

    def update(self, t: float, sp: Setpoints) -> None:
        sp.q_d2 = self.trajectory(t) if self.held is None else self.held
        sp.tau_d_f = self.torque(t)
        if self.ramp is not None:
            self._ramp(t)

    def move(self, t: float, q0: float, q1: float, duration: float) -> None:
        """q_d2 from q0 (where it is) to q1 over `duration`, quintic, from cycle time t."""
        self.trajectory = TrajectoryProfile.move(t, q0, q1, duration)
        self.held = None

    def ramp_stiffness(self, t: float, k0: float, k1: float, duration: float,
                       apply: Callable[[float], None]) -> None:
        """k_imp from k0 to k1 along a quintic over `duration` from cycle time t, through
        apply(k) once per cycle (a newer ramp replaces this one, from where it got to)."""
        self.ramp = (t, duration, k0, k1, apply)

    def _ramp(self, t: float) -> None:
        t0, duration, k0, k1, apply = self.ramp  # type: ignore[misc]
        s = smooth_step((t - t0) / duration)
        apply(k1 if s >= 1.0 else k0 + (k1 - k0) * s)
        if s >= 1.0:
            self.ramp = None
