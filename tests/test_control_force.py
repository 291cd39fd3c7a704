"""Sliding-mode force control per cylinder (docs/design.md, "The sliding-mode force
controller"), in closed loop with the SIL plant.

The joint is locked (a clamped link), so each cylinder's tension can follow its own desired
value; the controller sees only the plant's sensors (noisy, quantised pressures and encoders),
the plant integrates its own physics, and the test compares the *true* tensions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneuctl.control.config import ForceControlConfig
from pneuctl.control.force_control import SlidingModeForceController

Ts = 4.0e-4


def closed_loop(plant, F_d1, F_d2, T: float):
    P = plant.params
    fc = ForceControlConfig()
    args = (fc.surface_gain, fc.switching_gain, fc.boundary_layer, fc.rate_filter, fc.integral_gain)
    c1 = SlidingModeForceController(P, Ts, *args)
    c2 = SlidingModeForceController(P, Ts, *args)
    F0 = plant.tensions()
    rows = []
    for k in range(int(round(T / Ts))):
        t = k * Ts
        s = plant.sensors()
        u1 = c1.update(F_d1(t), s.p11, s.p12, s.x1, 0.0)  # locked: the pistons do not move
        u2 = c2.update(F_d2(t), s.p21, s.p22, s.x2, 0.0)
        plant.advance(u1, u2, Ts)
        F1, F2 = plant.tensions()
        rows.append((t + Ts, F_d1(t + Ts), F_d2(t + Ts), F1, F2, u1, u2, plant.state.q))
    return F0, np.array(rows)


@pytest.fixture(scope="session")
def locked_runs(make_plant):
    runs = {}
    # cylinder 1: a constant well above its start; cylinder 2: a slow sine around 15 N
    plant = make_plant()
    plant.lock()
    runs["rise+sine"] = closed_loop(plant, lambda t: 25.0, lambda t: 15.0 + 5.0 * math.sin(2 * math.pi * 1.0 * t), 3.0)
    # cylinder 1 down towards F_min, cylinder 2 up towards F_max
    plant = make_plant()
    plant.lock()
    runs["fall+rise"] = closed_loop(plant, lambda t: 8.0, lambda t: 30.0, 2.0)
    return runs


def test_constant_tension_is_reached(locked_runs):
    for name, col, target in (("rise+sine", 0, 25.0), ("fall+rise", 0, 8.0), ("fall+rise", 1, 30.0)):
        F0, r = locked_runs[name]
        F = r[:, 3 + col]
        steady = r[:, 0] > 1.0
        assert abs(F[-1] - F0[col]) > 5.0, (name, col)  # the tension really moved
        assert np.max(np.abs(F[steady] - target)) < 1.0, (name, col)
        # the closing paths' centre leak is not in the controller's model; the integral action
        # of the default config removes the steady offset it leaves (-0.3 .. -0.4 N without it)
        assert abs(np.mean(F[steady]) - target) < 0.05, (name, col)


def test_slow_sine_is_followed(locked_runs):
    F0, r = locked_runs["rise+sine"]
    t, Fd, F = r[:, 0], r[:, 2], r[:, 4]
    steady = t > 1.0
    assert np.max(np.abs(F[steady] - Fd[steady])) < 1.0
    assert np.ptp(F[steady]) > 9.0  # the true tension swings the full 2 x 5 N
    w = 2 * math.pi * 1.0
    A = np.column_stack([np.ones(steady.sum()), np.sin(w * t[steady]), np.cos(w * t[steady])])
    c, a, b = np.linalg.lstsq(A, F[steady], rcond=None)[0]
    assert math.hypot(a, b) == pytest.approx(5.0, rel=0.05)
    assert abs(math.degrees(math.atan2(b, a))) < 5.0  # no significant lag at 1 Hz
    assert c == pytest.approx(15.0, abs=0.5)


def test_voltages_in_range_and_joint_locked(locked_runs):
    for _F0, r in locked_runs.values():
        u = r[:, 5:7]
        assert np.all(np.isfinite(u))
        assert np.all((u >= 0.0) & (u <= 10.0))
        assert np.all(r[:, 7] == r[0, 7])  # the clamp held: only the pneumatics moved


# --- non-finite inputs (pneuctl/control/finite.py) and reset() -------------------------------

NONFINITE = pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
POSITIONS = pytest.mark.parametrize("pos", range(5), ids=["F_d", "p_b", "p_r", "x_p", "dx_p"])


def make_controller(P) -> SlidingModeForceController:
    fc = ForceControlConfig()
    return SlidingModeForceController(P, Ts, fc.surface_gain, fc.switching_gain, fc.boundary_layer,
                                      fc.rate_filter, fc.integral_gain)


def force_inputs(n: int = 400, seed: int = 4):
    """(F_d, p_b, p_r, x_p, dx_p) per cycle: a moving desired tension, pressures that lag it
    (large errors open the valve fully, so the anti-windup gate runs too), a moving piston."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    F_d = 19.5 + 12.0 * np.sign(np.sin(2 * math.pi * k / 80.0))
    p_b = 2.0e5 + 2.0e4 * np.sin(2 * math.pi * k / 120.0) + rng.normal(0.0, 1e3, n)
    p_r = 5.1e5 - 1.3e5 * np.sin(2 * math.pi * k / 160.0) + rng.normal(0.0, 1e3, n)  # tension against F_d
    x_p = 0.02 * np.sin(2 * math.pi * k / 100.0)
    dx_p = np.gradient(x_p, Ts)
    return [tuple(map(float, r)) for r in zip(F_d, p_b, p_r, x_p, dx_p)]


@NONFINITE
@POSITIONS
def test_non_finite_input_holds_the_state_and_closes_the_valve(params, pos, bad, nonfinite):
    inputs = force_inputs()
    c = make_controller(params)
    for x in inputs[:200]:
        c.update(*x)
    before = nonfinite.state_of(c)
    u = c.update(*(inputs[200][:pos] + (bad,) + inputs[200][pos + 1:]))
    assert u == params.u_center and math.isfinite(u)
    assert nonfinite.state_of(c) == before


@NONFINITE
@POSITIONS
@pytest.mark.parametrize("k", [0, 1, 170, 398])
def test_a_refused_cycle_is_a_skipped_cycle(params, k, pos, bad, nonfinite):
    nonfinite.refusal_is_a_skip(lambda: make_controller(params), lambda c, x: c.update(*x), force_inputs(), k, pos,
                                bad, params.u_center)


def test_reset_defines_every_piece_of_state(params, nonfinite):
    inputs = force_inputs()
    c = make_controller(params)
    # the inputs run every branch that holds state, the anti-windup gate included (the
    # refusal tests above rely on that too)
    spools, gated = [], 0
    for x in inputs:
        c.update(*x)
        spools.append(c.x_spool)
        gated += (c.s < 0.0 and c.x_spool >= 1.0) or (c.s > 0.0 and c.x_spool <= -1.0)
    assert max(spools) == 1.0 and min(spools) == -1.0 and gated > 10
    c = make_controller(params)
    for x in inputs[:245]:
        c.update(*x)
    assert c.x_spool in (1.0, -1.0) and c.s != 0.0 and c.dfd != 0.0 and c.s_int != 0.0
    c.reset()
    fresh = make_controller(params)
    assert nonfinite.state_of(c) == nonfinite.state_of(fresh)
    # so the first cycles after a reset are those of a controller that never ran
    assert [c.update(*x) for x in inputs[245:]] == [fresh.update(*x) for x in inputs[245:]]
