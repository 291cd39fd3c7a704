"""The force controller's models of the valve: the closing paths' centre leak and
the spool lag, tested against the plant's own equations and in closed loop with the plant.

The limit cycle these remove: on a locked joint the plain law's closed force loop F_t / F_d
peaked at 70-80 Hz with a gain of 4.7 for a 0.05 N sine and 1.8 for 1 N (the spool lag on
the feedforward and the surface gain; the amplitude dependence from the leak). The tests
below measure that response the same way.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.model import cylinder, valve
from hal.model.dynamics import _cylinder_rates
from pneuctl.control.config import ForceControlConfig
from pneuctl.control.force_control import SlidingModeForceController, spool_step_matrices

Ts = 4.0e-4
PRESSURES = [(1.2e5, 6.5e5), (2.0e5, 5.1e5), (3.0e5, 3.6e5), (6.0e5, 1.5e5), (1.05e5, 6.9e5)]


def controller(P, **kw) -> SlidingModeForceController:
    return SlidingModeForceController.from_config(P, Ts, ForceControlConfig(**kw))


@pytest.mark.parametrize("p_b,p_r", PRESSURES)
def test_net_rate_is_the_plants_tension_rate(params, p_b, p_r):
    """With the piston still, the plant's own pressure rates (3)-(4) through all four paths
    give dF/dt = -A1 dp_b + A2 dp_r: the controller's net_rate must be that, the centre
    leak of the closing paths included, at every spool position."""
    P = params
    c = controller(P)
    V_b, V_r = cylinder.chamber_volumes.py_func(0.0, P)
    g_plus, g_minus = c.gains(p_b, p_r, V_b, V_r)
    for x in np.linspace(-1.0, 1.0, 81):
        dp_b, dp_r, _, _ = _cylinder_rates.py_func(p_b, p_r, 0.0, 0.0, float(x), P)
        plant_rate = -P.A1 * dp_b + P.A2 * dp_r
        assert valve.net_rate.py_func(float(x), g_plus, g_minus, P) == pytest.approx(plant_rate, rel=1e-9, abs=1e-6)


@pytest.mark.parametrize("p_b,p_r", PRESSURES)
def test_spool_for_rate_inverts_the_net_rate_without_dead_zone(params, p_b, p_r):
    P = params
    c = controller(P)
    V_b, V_r = cylinder.chamber_volumes.py_func(0.0, P)
    gp, gm = c.gains(p_b, p_r, V_b, V_r)
    rate = valve.net_rate.py_func
    lo, hi = rate(-1.0, gp, gm, P), rate(1.0, gp, gm, P)
    for r in np.linspace(lo, hi, 201):
        x = valve.spool_for_rate.py_func(float(r), gp, gm, P)
        assert -1.0 <= x <= 1.0
        assert rate(x, gp, gm, P) == pytest.approx(float(r), rel=1e-9, abs=1e-6 * (hi - lo))
    # beyond full opening: full opening
    assert valve.spool_for_rate.py_func(2 * hi, gp, gm, P) == 1.0
    assert valve.spool_for_rate.py_func(2 * lo, gp, gm, P) == -1.0
    # the opening-path-only inverse has a dead zone around the centre: its spool for a small
    # demand gives the centre's drift, not the demand
    small = rate(0.0, gp, gm, P) + 0.5 * P.cfA_max * P.leak * gp
    assert valve.path_opening.py_func(small / gp, P) == 0.0
    x = valve.spool_for_rate.py_func(small, gp, gm, P)
    assert x > 0.0 and rate(x, gp, gm, P) == pytest.approx(small, rel=1e-9)


def test_spool_step_is_the_exact_solution(params):
    """The discretised spool model against the closed-form step response of the second-order lag."""
    P = params
    w, z = P.w_spool, P.z_spool
    (a0, a1, a3), (b0, b1, b3) = spool_step_matrices(w, z, Ts)
    x = v = 0.0
    wd = w * math.sqrt(1 - z * z)
    for k in range(1, 40):
        x, v = a0 * x + a1 * v + a3, b0 * x + b1 * v + b3
        t = k * Ts
        exact = 1 - math.exp(-z * w * t) * (math.cos(wd * t) + z * w / wd * math.sin(wd * t))
        assert x == pytest.approx(exact, abs=1e-12)


def response(make_plant, fc: ForceControlConfig, f: float, A: float) -> tuple[float, float]:
    """Gain and phase of the true differential tension against a differential sine on F_d
    (both cylinders, locked joint, the shipped sensor noise), fitted over whole periods."""
    plant = make_plant()
    plant.lock()
    P = plant.params
    c1 = SlidingModeForceController.from_config(P, Ts, fc)
    c2 = SlidingModeForceController.from_config(P, Ts, fc)
    FP = 19.5
    n_settle, n = int(0.2 / Ts), int(round(10 / f / Ts))
    t, y = [], []
    for k in range(n_settle + n):
        d = A * math.sin(2 * math.pi * f * k * Ts)
        s = plant.sensors()
        u1 = c1.update(FP + d, s.p11, s.p12, s.x1, 0.0)
        u2 = c2.update(FP - d, s.p21, s.p22, s.x2, 0.0)
        plant.advance(u1, u2, Ts)
        if k >= n_settle:
            F1, F2 = plant.tensions()
            t.append((k + 1) * Ts)
            y.append(0.5 * (F1 - F2))
    tt, yy = np.array(t), np.array(y)
    w = 2 * math.pi * f
    M = np.column_stack([np.ones_like(tt), np.sin(w * tt), np.cos(w * tt)])
    _, a, b = np.linalg.lstsq(M, yy, rcond=None)[0]
    return math.hypot(a, b) / A, math.degrees(math.atan2(b, a))


@pytest.fixture(scope="session")
def responses(make_plant):
    out = {}
    for name, fc in (("plain", ForceControlConfig(leak_model=False, spool_model=False)),
                     ("shipped", ForceControlConfig())):
        for A in (0.05, 1.0):
            for f in (5.0, 50.0, 75.0):
                out[name, A, f] = response(make_plant, fc, f, A)
    return out


def test_plain_law_resonates_and_depends_on_amplitude(responses):
    """The mechanism, reproduced: a resonance near 75 Hz whose peak depends on the amplitude."""
    g_small, g_large = responses["plain", 0.05, 75.0][0], responses["plain", 1.0, 75.0][0]
    assert g_small > 3.0 and g_large > 1.4
    assert g_small > 1.8 * g_large


def test_shipped_force_loop_is_damped_and_linear(responses):
    for A in (0.05, 1.0):
        for f in (50.0, 75.0):
            assert responses["shipped", A, f][0] < 1.6, (A, f)
        g, ph = responses["shipped", A, 5.0]
        assert g == pytest.approx(1.0, abs=0.03) and abs(ph) < 3.0, A  # tracks at 5 Hz, no lag to speak of
    for f in (50.0, 75.0):  # the same loop for a 20x larger signal: the centre leak is modelled
        assert responses["shipped", 0.05, f][0] == pytest.approx(responses["shipped", 1.0, f][0], rel=0.1), f


def test_prediction_does_not_drift(make_plant):
    """Held at a constant tension, the prediction is stationary and small: it is the spool
    lag (2.2 ms) times the rate the held opening gives against the centre leak's drift
    (~0.4 N at 24 N), where an integrated version drifted to 2-4 N; the true tension sits on F_d."""
    plant = make_plant()
    plant.lock()
    P = plant.params
    c1, c2 = controller(P), controller(P)
    e = []
    for _ in range(int(1.5 / Ts)):
        s = plant.sensors()
        u1 = c1.update(24.0, s.p11, s.p12, s.x1, 0.0)
        u2 = c2.update(12.0, s.p21, s.p22, s.x2, 0.0)
        plant.advance(u1, u2, Ts)
        e.append(c1.e_pred)
    late, before = np.array(e[-1000:]), np.array(e[-2000:-1000])
    assert np.max(np.abs(late)) < 0.5
    assert abs(late.mean() - before.mean()) < 0.03
    F1, F2 = plant.tensions()
    assert F1 == pytest.approx(24.0, abs=0.3) and F2 == pytest.approx(12.0, abs=0.3)


# --- non-finite inputs and reset(), with the models on --------------------------------------

NONFINITE = pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
POSITIONS = pytest.mark.parametrize("pos", range(5), ids=["F_d", "p_b", "p_r", "x_p", "dx_p"])


def force_inputs(n: int = 300, seed: int = 4):
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    F_d = 19.5 + 12.0 * np.sign(np.sin(2 * math.pi * k / 80.0))
    p_b = 2.0e5 + 2.0e4 * np.sin(2 * math.pi * k / 120.0) + rng.normal(0.0, 1e3, n)
    p_r = 5.1e5 - 1.3e5 * np.sin(2 * math.pi * k / 160.0) + rng.normal(0.0, 1e3, n)
    x_p = 0.02 * np.sin(2 * math.pi * k / 100.0)
    dx_p = np.gradient(x_p, Ts)
    return [tuple(map(float, r)) for r in zip(F_d, p_b, p_r, x_p, dx_p)]


@NONFINITE
@POSITIONS
@pytest.mark.parametrize("k", [0, 170])
def test_a_refused_cycle_is_a_skipped_cycle_with_models(params, k, pos, bad, nonfinite):
    nonfinite.refusal_is_a_skip(lambda: controller(params), lambda c, x: c.update(*x), force_inputs(), k, pos,
                                bad, params.u_center)


def test_reset_defines_the_model_state(params, nonfinite):
    inputs = force_inputs()
    c = controller(params)
    for x in inputs[:245]:
        c.update(*x)
    assert c.xs != 0.0 and c.vs != 0.0 and c.e_pred != 0.0
    c.reset()
    fresh = controller(params)
    assert nonfinite.state_of(c) == nonfinite.state_of(fresh)
    assert [c.update(*x) for x in inputs[245:]] == [fresh.update(*x) for x in inputs[245:]]
