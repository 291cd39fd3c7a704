"""The set-point profiles the loop evaluates every cycle: q_d2(t) and tau_d_f(t)."""

from __future__ import annotations

import math

import pytest

from pneuctl.runtime.setpoints import (
    Segment,
    TorqueFunction,
    TorqueProfile,
    TorqueStep,
    Trajectory,
    TrajectoryProfile,
)

Ts = 4e-4


def _traj() -> TrajectoryProfile:
    return TrajectoryProfile(Trajectory(start=0.1, segments=[
        Segment(hold=0.2), Segment(move_to=-0.5, duration=0.4),
        Segment(repeat=2, segments=[Segment(move_to=0.3, duration=0.1), Segment(hold=0.05)])]))


def test_trajectory_passes_every_target_and_stays_at_the_last():
    q = _traj()
    ts = [k * Ts for k in range(int(1.5 / Ts))]
    v = [q(t) for t in ts]
    assert v[0] == 0.1 and q(0.2) == 0.1  # the hold
    assert q(0.6) == pytest.approx(-0.5) and q(0.7) == pytest.approx(0.3) and q(0.85) == pytest.approx(0.3)
    end = 0.2 + 0.4 + 2 * (0.1 + 0.05)
    assert all(x == 0.3 for t, x in zip(ts, v) if t >= end)  # after the last piece: its target
    # continuous: a quintic move never steps by more than its peak rate times Ts
    peak = 1.875 * 0.8 / 0.1  # 15/8 (q1 - q0) / duration, the largest of the moves
    assert max(abs(b - a) for a, b in zip(v, v[1:])) <= peak * Ts * 1.0001


def test_trajectory_evaluated_again_from_an_earlier_time():
    """Time going back (a profile asked again from the start) gives what a fresh profile gives."""
    q = _traj()
    times = [0.0, 0.3, 0.45, 0.65, 0.72, 1.4]
    fresh = [_traj()(t) for t in times]
    q(1.4)  # past the end first
    assert [q(t) for t in times] == fresh
    assert [q(t) for t in reversed(times)] == fresh[::-1]


def test_a_move_ends_at_its_target_and_holds_it():
    q = TrajectoryProfile.move(2.0, 0.0, 0.4, 0.5)
    assert q(1.0) == 0.0 and q(2.0) == 0.0
    assert 0.0 < q(2.25) < 0.4 and q(2.25) == pytest.approx(0.2)
    assert q(2.5) == 0.4 and q(10.0) == 0.4


def test_torque_steps_switch_at_their_times_and_set_ends_them():
    f = TorqueFunction(TorqueProfile(offset=0.1, steps=[TorqueStep(at=0.5, value=0.3), TorqueStep(at=0.2, value=-0.2)]))
    k_at = {0.2: round(0.2 / Ts), 0.5: round(0.5 / Ts)}
    vals = [f(k * Ts) for k in range(round(1.0 / Ts))]
    assert set(vals[:k_at[0.2]]) == {0.1}
    assert set(vals[k_at[0.2]:k_at[0.5]]) == {-0.2}  # k Ts within 1e-12 of a step's time counts as at it
    assert set(vals[k_at[0.5]:]) == {0.3}
    f.set(1.0, 0.05, amplitude=0.1, frequency=2.0)
    assert f(1.0) == 0.05 and f(1.125) == pytest.approx(0.15) and f(5.0) == pytest.approx(0.05, abs=1e-12)
    g = TorqueFunction(TorqueProfile(offset=0.0, amplitude=0.2, frequency=5.0))
    assert g(0.05) == pytest.approx(0.2 * math.sin(2 * math.pi * 5.0 * 0.05))
