"""Set-point generators: the desired trajectory q_d2(t) and the desired contact torque tau_d_f(t).

Evaluated by the loop once per cycle, at the cycle boundary (after the commands of that
cycle are applied), from the cycle's time k Ts: scenario files, the config's constant set
points and, later, operator commands all feed the same two profiles. A `set position`
command holds q_d2 at a value; a `set torque` command changes the torque's offset.
"""

from __future__ import annotations

import math

from pydantic import Field, model_validator

from hal.model.params import Strict
from pneuctl.control.cycle import Setpoints
from pneuctl.control.supervisor import smooth_step


class Segment(Strict):
    hold: float | None = Field(None, ge=0, description="hold the current angle for this long, s")
    move_to: float | None = Field(None, description="move smoothly to this angle, rad")
    move_to_deg: float | None = Field(None, description="the same in degrees")
    duration: float | None = Field(None, gt=0, description="duration of the move, s")
    repeat: int | None = Field(None, ge=1, description="repeat `segments` this many times")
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
    start: float = Field(0.0, description="q_d2 at t = 0, rad")
    segments: list[Segment] = []


class TorqueStep(Strict):
    at: float = Field(ge=0)
    value: float


class TorqueProfile(Strict):
    """tau_d_f(t) = (offset, or the latest step's value) + amplitude sin(2 pi frequency t)."""

    offset: float = 0.0
    amplitude: float = 0.0
    frequency: float = Field(0.0, ge=0)
    steps: list[TorqueStep] = []



class TrajectoryProfile:
    """q_d2(t) from a Trajectory: pieces (t0, t1, q0, q1), evaluated in O(1) for rising t."""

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

    def __call__(self, t: float) -> float:
        while self._i < len(self.steps) and t >= self.steps[self._i][0] - 1e-12:
            self.offset = self.steps[self._i][1]
            self._i += 1
        return self.offset + self.amplitude * math.sin(self.w * t)


class SetpointGenerator:
    """q_d2 and tau_d_f for each cycle, written into the cycle's Setpoints."""

    def __init__(self, trajectory: Trajectory, torque: TorqueProfile):
        self.trajectory = TrajectoryProfile(trajectory)
        self.torque = TorqueFunction(torque)
        self.held: float | None = None  # a `set position` holds q_d2 here instead of the trajectory

    @classmethod
    def constant(cls, position: float, torque: float) -> SetpointGenerator:
        return cls(Trajectory(start=position), TorqueProfile(offset=torque))

    def update(self, t: float, sp: Setpoints) -> None:
        sp.q_d2 = self.trajectory(t) if self.held is None else self.held
        sp.tau_d_f = self.torque(t)
