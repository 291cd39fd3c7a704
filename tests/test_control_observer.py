"""Generalized momentum observer (12), standard sign (docs/design.md, "Traps in the paper", 1).

The observer is fed the signals of a rigid joint J_c q'' = tau_m - g(q) + tau_ext that is
integrated here, finely (RK4 at Ts / 20) and independently of the observer, with a known
external torque. The estimate must converge to +tau_ext as a first-order lag of bandwidth
K_O, and must not report the joint's own inertial torque as an external one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneuctl.control.observer import MomentumObserver

Ts = 4.0e-4
K_O = 40.0
J_C = 3.0972e-4  # the default link (J + 2 M_p r^2)
GML = 0.04903325  # M_j g l_CM


def g_of(q: float) -> float:
    return GML * math.cos(q)


def simulate(tau_ext, tau_m_extra, T: float, sub: int = 20):
    """Rigid joint J q'' = tau_m - g(q) + tau_ext(t), tau_m = g(q) + tau_m_extra(t) (gravity
    compensated plus a drive). Returns the observer's estimates, the true tau_ext and J q''
    at the cycle times, the joint velocity samples, and the observer."""
    obs = MomentumObserver(J_C, K_O, Ts)
    n = int(round(T / Ts))
    q, dq = 0.0, 0.0
    h = Ts / sub

    def acc(t, q):
        tau_m = g_of(q) + tau_m_extra(t)
        return (tau_m - g_of(q) + tau_ext(t)) / J_C

    est = np.empty(n)
    true = np.empty(n)
    inertial = np.empty(n)
    vel = np.empty(n)
    for k in range(n):
        t = k * Ts
        tau_m = g_of(q) + tau_m_extra(t)
        est[k] = obs.update(dq, tau_m, g_of(q))
        true[k] = tau_ext(t)
        inertial[k] = J_C * acc(t, q)
        vel[k] = dq
        for i in range(sub):  # RK4 of (q, dq)
            ti = t + i * h
            k1q, k1v = dq, acc(ti, q)
            k2q, k2v = dq + 0.5 * h * k1v, acc(ti + 0.5 * h, q + 0.5 * h * k1q)
            k3q, k3v = dq + 0.5 * h * k2v, acc(ti + 0.5 * h, q + 0.5 * h * k2q)
            k4q, k4v = dq + h * k3v, acc(ti + h, q + h * k3q)
            q += h / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
            dq += h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return est, true, inertial, vel, obs


def drive(t: float) -> float:
    """A motor torque beyond gravity that keeps the joint moving (+-0.3 rad at 2 Hz)."""
    return 0.015 * math.sin(2.0 * math.pi * 2.0 * t)


def fitted_time_constant(t: np.ndarray, err: np.ndarray) -> float:
    slope = np.polyfit(t, np.log(err), 1)[0]
    return -1.0 / slope


@pytest.mark.parametrize("tau_ext", [0.2, -0.12])
def test_constant_external_torque_converges_with_standard_sign(tau_ext):
    est, true, inertial, vel, _ = simulate(lambda t: tau_ext, drive, 0.4)
    assert np.ptp(vel) > 1.0  # the joint really moves (external torque plus drive)
    t = np.arange(len(est)) * Ts
    # +tau_ext (the printed (12) would converge to -tau_ext)
    assert est[-1] == pytest.approx(tau_ext, rel=0.005)
    assert np.sign(est[len(est) // 2]) == np.sign(tau_ext)
    # the error decays as exp(-K_O t): time constant from a log fit while it is > 10 %
    err = tau_ext - est
    sel = (t > 0.0) & (t < math.log(10.0) / K_O)
    tc = fitted_time_constant(t[sel], np.abs(err[sel]))
    assert tc == pytest.approx(1.0 / K_O, rel=0.03)
    # and against the ideal first-order response over the whole run
    ideal = tau_ext * (1.0 - np.exp(-K_O * t))
    assert np.max(np.abs(est - ideal)) < 0.005 * abs(tau_ext)


def test_step_of_external_torque():
    t_step, tau = 0.1, 0.15
    est, true, inertial, vel, _ = simulate(lambda t: tau if t >= t_step else 0.0, drive, 0.35)
    t = np.arange(len(est)) * Ts
    before = t < t_step
    assert np.max(np.abs(est[before])) < 0.02 * tau  # nothing before the step
    after = (t > t_step) & (t < t_step + math.log(10.0) / K_O)
    tc = fitted_time_constant(t[after] - t_step, np.abs(tau - est[after]))
    assert tc == pytest.approx(1.0 / K_O, rel=0.03)
    assert est[-1] == pytest.approx(tau, rel=0.005)


def test_no_false_torque_from_inertia():
    """tau_ext = 0 while the joint swings: the estimate stays near zero although the motor
    torque beyond gravity (= J q'') is large; an estimator ignoring the momentum term
    would report all of it, and one that over-reads momentum changes by K_O Ts / (1 - a)
    (holding p over the cycle) would report 0.8 % of it."""
    est, true, inertial, vel, _ = simulate(lambda t: 0.0, drive, 1.0)
    assert np.ptp(vel) > 3.0  # +-1.9 rad/s
    assert np.max(np.abs(inertial)) > 0.014
    assert np.max(np.abs(est)) < 0.005 * np.max(np.abs(inertial))


def test_discrete_pole_is_exp_minus_KO_Ts_at_rest():
    """Link at rest on a contact: u = tau_m - g = -tau_ext, p = 0. Then the discrete
    observer is exactly r_{k+1} = a r_k + (1 - a) tau_ext with a = exp(-K_O Ts)."""
    obs = MomentumObserver(J_C, K_O, Ts)
    a = math.exp(-K_O * Ts)
    tau = 0.3
    obs.reset(0.0)
    r = [obs.update(0.0, g_of(0.0) - tau, g_of(0.0)) for _ in range(400)]
    err = tau - np.array(r)
    assert err[0] == tau  # the estimate at the first cycle sees no input yet
    ratios = err[1:200] / err[:199]
    np.testing.assert_allclose(ratios, a, rtol=1e-9)
    assert r[-1] == pytest.approx(tau * (1.0 - a ** 399), rel=1e-12)


def test_discrete_pole_while_moving():
    """Constant inputs with the joint accelerating (p ramps by Ts * tau_ext per cycle): the
    successive differences of the estimate shrink by exactly a = exp(-K_O Ts)."""
    obs = MomentumObserver(J_C, K_O, Ts)
    tau = 0.05
    dq = 0.0
    obs.reset(dq)
    r = []
    for _ in range(300):
        r.append(obs.update(dq, g_of(0.0), g_of(0.0)))  # gravity compensated, tau_m - g = 0
        dq += Ts * tau / J_C
    d = np.diff(r)
    np.testing.assert_allclose(d[1:] / d[:-1], math.exp(-K_O * Ts), rtol=1e-7)
    # exact for inputs held over the cycle: converges to tau_ext itself, not K_O Ts / (1 - a) of it
    assert r[-1] == pytest.approx(tau * (1.0 - math.exp(-K_O * Ts) ** 299), rel=1e-9)


def test_reset_starts_from_zero_at_current_momentum():
    obs = MomentumObserver(J_C, K_O, Ts)
    for _ in range(100):
        obs.update(0.0, 0.2, 0.0)
    assert obs.tau_ext != 0.0
    obs.reset(1.5)  # moving link, no external torque from now on
    out = [obs.update(1.5, 0.0, 0.0) for _ in range(50)]  # constant velocity: u = 0
    assert max(abs(x) for x in out) < 1e-12


# --- non-finite inputs (pneuctl/control/finite.py) -------------------------------------------

NONFINITE = pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
POSITIONS = pytest.mark.parametrize("pos", [0, 1, 2], ids=["dq", "tau_m", "g"])


def observer_inputs(n: int = 400, seed: int = 2):
    """(dq, tau_m, g) per cycle of a joint moving under a drive and a contact torque."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    dq = 0.5 * np.sin(2 * math.pi * k / 200.0) + rng.normal(0.0, 0.01, n)
    g = GML * np.cos(0.1 * np.sin(2 * math.pi * k / 300.0))
    tau_m = g + 0.02 * np.sin(2 * math.pi * k / 90.0) - 0.1 * (k > 150)
    return [(float(a), float(b), float(c)) for a, b, c in zip(dq, tau_m, g)]


@NONFINITE
@POSITIONS
def test_non_finite_input_holds_the_state_and_returns_the_last_estimate(pos, bad, nonfinite):
    inputs = observer_inputs()
    obs = MomentumObserver(J_C, K_O, Ts)
    for x in inputs[:200]:
        last = obs.update(*x)
    assert last != 0.0
    before = nonfinite.state_of(obs)
    assert obs.update(*(inputs[200][:pos] + (bad,) + inputs[200][pos + 1:])) == last
    assert nonfinite.state_of(obs) == before


@NONFINITE
@POSITIONS
def test_non_finite_first_input_does_not_start_the_observer(pos, bad, nonfinite):
    obs = MomentumObserver(J_C, K_O, Ts)
    before = nonfinite.state_of(obs)
    assert obs.update(*((0.1, 0.05, GML)[:pos] + (bad,) + (0.1, 0.05, GML)[pos + 1:])) == 0.0
    assert nonfinite.state_of(obs) == before  # not started: the first finite sample starts it


@NONFINITE
@POSITIONS
@pytest.mark.parametrize("k", [0, 1, 160, 398])
def test_a_refused_cycle_is_a_skipped_cycle(k, pos, bad, nonfinite):
    inputs = observer_inputs()

    def make():
        return MomentumObserver(J_C, K_O, Ts)

    held = make()
    for x in inputs[:k]:
        held.update(*x)
    nonfinite.refusal_is_a_skip(make, lambda obs, x: obs.update(*x), inputs, k, pos, bad, held.tau_ext)


@NONFINITE
def test_reset_with_a_non_finite_velocity_starts_at_the_next_update(bad, nonfinite):
    inputs = observer_inputs()
    obs = MomentumObserver(J_C, K_O, Ts)
    for x in inputs[:100]:
        obs.update(*x)
    obs.reset(bad)
    assert nonfinite.state_of(obs) == nonfinite.state_of(MomentumObserver(J_C, K_O, Ts))
    fresh = MomentumObserver(J_C, K_O, Ts)
    assert [obs.update(*x) for x in inputs[100:]] == [fresh.update(*x) for x in inputs[100:]]
