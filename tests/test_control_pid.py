"""PID torque control (10)-(11) on the observed external torque."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneuctl.control.observer import MomentumObserver
from pneuctl.control.torque_pid import TorquePID

Ts = 4.0e-4
KP, KD, KI = 0.56, 0.03, 180.0
LIMIT = 0.522


def make(reference_gain: float = 0.0, derivative_filter: float = 0.01) -> TorquePID:
    return TorquePID(KP, KD, KI, Ts, derivative_filter, LIMIT, reference_gain)


def test_disabled_outputs_zero_whatever_the_error():
    pid = make()
    for e in (0.3, -0.2, 5.0):
        assert pid.update(e, 0.0, 0) == 0.0
        assert pid.output == 0.0
    assert pid.integral == 0.0  # nothing accumulates while off
    pid.enable(0.0, 0.3)
    assert pid.update(0.3, 0.0, 0) != 0.0
    pid.disable()
    assert pid.update(0.3, 0.0, 0) == 0.0 and pid.output == 0.0


def test_enable_resets_the_integral():
    pid = make()
    pid.enable(0.0, 0.02)
    for _ in range(200):
        pid.update(0.02, 0.0, 0)
    assert pid.integral == pytest.approx(200 * 0.02 * Ts)
    pid.disable()
    pid.enable(0.1, 0.1)  # t_1 = now
    assert pid.integral == 0.0
    # zero error after enabling: no kick from the old integral or from the derivative
    assert pid.update(0.1, 0.1, 0) == 0.0


def test_sign_positive_error_pushes_down():
    """e = tau_d_f - tau_ext_hat > 0: the contact (below the link) must be pressed harder,
    i.e. a negative joint torque; and the command grows with the error."""
    pid = make(derivative_filter=0.0)
    pid.enable(0.1, 0.1)
    out = pid.update(0.3, 0.1, 0)
    assert out < 0.0
    pid2 = make(derivative_filter=0.0)
    pid2.enable(0.1, 0.1)
    assert pid2.update(0.4, 0.1, 0) < out
    pid3 = make(derivative_filter=0.0)
    pid3.enable(0.1, 0.1)
    assert pid3.update(-0.1, 0.1, 0) > 0.0  # too much contact torque: back off


def test_pid_terms_against_their_definition():
    """Without the derivative filter: out = -(K_p e + K_d de/dt + K_i integral e)."""
    pid = make(derivative_filter=0.0)
    pid.enable(0.0, 0.0)
    e = [0.0, 0.01, 0.03, 0.02, 0.05]
    integral = 0.0
    for k in range(1, len(e)):
        integral += e[k] * Ts
        out = pid.update(e[k], 0.0, 0)
        expected = -(KP * e[k] + KD * (e[k] - e[k - 1]) / Ts + KI * integral)
        assert out == pytest.approx(expected, rel=1e-12)


def test_integral_action_removes_a_constant_error():
    pid = make()
    pid.enable(0.0, 0.0)
    outs = [pid.update(0.005, 0.0, 0) for _ in range(1000)]
    # the proportional part stays, the integral part keeps growing (slope -K_i e)
    slope = (outs[-1] - outs[-501]) / (500 * Ts)
    assert slope == pytest.approx(-KI * 0.005, rel=1e-6)
    assert outs[-1] < -KP * 0.005 - 0.5 * KI * 0.005 * 1000 * Ts


def test_anti_windup_does_not_integrate_into_the_saturation():
    pid = make()
    pid.enable(0.0, 0.0)
    for _ in range(100):
        pid.update(0.01, 0.0, 0)
    held = pid.integral
    assert held == pytest.approx(100 * 0.01 * Ts)
    # the command (negative for e > 0) is cut at -tau_max: the integral must not grow into it
    for _ in range(1000):
        pid.update(0.01, 0.0, -1)
    assert pid.integral == held
    # saturated the other way: integrating e > 0 brings the command back, allowed
    pid.update(0.01, 0.0, +1)
    assert pid.integral > held
    # and the other sign
    pid = make()
    pid.enable(0.0, 0.0)
    for _ in range(100):
        pid.update(-0.01, 0.0, +1)
    assert pid.integral == 0.0
    pid.update(-0.01, 0.0, -1)
    assert pid.integral < 0.0


def test_integral_is_bounded_by_the_torque_range():
    pid = make()
    pid.enable(0.0, 0.0)
    for _ in range(20000):  # 8 s of a large error, never flagged as saturated
        pid.update(0.5, 0.0, 0)
    assert KI * pid.integral == pytest.approx(LIMIT, rel=1e-12)
    # recovers at once when the error changes sign (no wound-up integral to undo)
    for _ in range(10):
        pid.update(-0.5, 0.0, 0)
    assert KI * pid.integral < LIMIT


def test_reference_filter_is_a_first_order_lag():
    K = 40.0
    pid = make(reference_gain=K)
    pid.enable(0.0, 0.0)
    refs = []
    for _ in range(300):
        pid.update(0.3, 0.0, 0)  # step of tau_d_f from 0 to 0.3
        refs.append(pid.ref)
    err = 0.3 - np.array(refs)
    assert err[0] == pytest.approx(0.3)  # one cycle late, like the observer
    np.testing.assert_allclose(err[1:] / err[:-1], math.exp(-K * Ts), rtol=1e-9)
    # the error seen by the PID is the filtered reference minus the estimate
    assert pid.e == pytest.approx(pid.ref - 0.0)


def test_reference_filter_matches_the_observer_lag():
    """On a static contact (link at rest, u = -tau_contact) the observer reports the true
    contact torque through K_O / (s + K_O). If the true torque follows tau_d_f, the filtered
    reference equals the observer's estimate cycle by cycle: the error is zero."""
    K, J = 40.0, 3.0972e-4
    pid = make(reference_gain=K)
    obs = MomentumObserver(J, K, Ts)
    obs.reset(0.0)
    tau0 = 0.2
    hat = obs.update(0.0, -tau0, 0.0)
    for _ in range(2000):  # settle on tau0
        hat = obs.update(0.0, -tau0, 0.0)
    pid.enable(hat, tau0)
    errs, refs = [], []
    for k in range(1500):
        tau_d_f = 0.3 + 0.1 * math.sin(2 * math.pi * 2.0 * k * Ts)
        hat = obs.update(0.0, -tau_d_f, 0.0)  # the true contact torque is tau_d_f now
        pid.update(tau_d_f, hat, 0)
        errs.append(pid.e)
        refs.append(pid.ref)
    assert max(abs(e) for e in errs) < 1e-12
    assert np.ptp(refs) > 0.15  # the reference really moved with tau_d_f (lagged, +-0.1 N m)


def test_reference_gain_zero_uses_tau_d_f_directly():
    pid = make(reference_gain=0.0)
    pid.enable(0.0, 0.3)
    pid.update(0.3, 0.1, 0)
    assert pid.ref == 0.3 and pid.e == pytest.approx(0.2)


# --- non-finite inputs (pneuctl/control/finite.py), enable() and reset() -------------------

NONFINITE = pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
POSITIONS = pytest.mark.parametrize("pos", [0, 1, 2], ids=["tau_d_f", "tau_ext_hat", "saturated"])


def pid_inputs(n: int = 400, seed: int = 3):
    """(tau_d_f, tau_ext_hat, saturated) per cycle: a moving reference, a noisy estimate,
    stretches of saturation either way (so the anti-windup branches run too)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    ref = 0.2 + 0.1 * np.sin(2 * math.pi * k / 150.0)
    hat = ref * 0.8 + rng.normal(0.0, 0.01, n)
    sat = np.where(k % 97 < 10, 1, np.where(k % 89 < 8, -1, 0))
    return [(float(a), float(b), int(c)) for a, b, c in zip(ref, hat, sat)]


def running_pid(inputs, cycles: int, enabled: bool = True) -> TorquePID:
    pid = make(reference_gain=40.0)
    if enabled:
        pid.enable(0.1, 0.2)
    for x in inputs[:cycles]:
        pid.update(*x)
    return pid


@NONFINITE
@POSITIONS
@pytest.mark.parametrize("enabled", [True, False], ids=["enabled", "disabled"])
def test_non_finite_input_holds_every_filter_and_commands_zero(pos, bad, enabled, nonfinite):
    inputs = pid_inputs()
    pid = running_pid(inputs, 200, enabled)
    assert enabled == (pid.output != 0.0)
    before = nonfinite.state_of(pid)
    x = inputs[200][:pos] + (bad,) + inputs[200][pos + 1:]
    assert pid.update(*x) == 0.0
    # integral, derivative filter, previous error, reference filter, e: bit-identical; the output is 0
    assert nonfinite.state_of(pid) == {**before, "output": nonfinite.bits(0.0)}


@NONFINITE
@POSITIONS
@pytest.mark.parametrize("k", [0, 1, 150, 398])
def test_a_refused_cycle_is_a_skipped_cycle(k, pos, bad, nonfinite):
    inputs = pid_inputs()

    def fresh():
        pid = make(reference_gain=40.0)
        pid.enable(0.1, 0.2)
        return pid

    def step(pid, x):
        return pid.update(*x), pid.integral, pid.de, pid.ref

    before = running_pid(inputs, k)
    nonfinite.refusal_is_a_skip(fresh, step, inputs, k, pos, bad, (0.0, before.integral, before.de, before.ref))


@NONFINITE
@pytest.mark.parametrize("pos,reference_gain", [(0, 0.0), (1, 0.0), (0, 40.0)],
                         ids=["tau_ext_hat-unfiltered", "tau_d_f-unfiltered", "tau_ext_hat-filtered"])
def test_enable_with_a_non_finite_argument_stores_no_non_finite_value(pos, bad, reference_gain):
    # (with the reference filter on, enable() starts the reference at tau_ext_hat and never reads tau_d_f)
    pid = make(reference_gain=reference_gain)
    args = [0.1, 0.2]
    args[pos] = bad
    pid.enable(*args)
    assert pid.enabled
    assert all(math.isfinite(v) for v in (pid.ref, pid._ref_next, pid.e_prev, pid.integral, pid.de))
    # and the first finite cycle gives a finite command
    assert math.isfinite(pid.update(0.2, 0.1, 0))


def test_reset_leaves_it_disabled_with_every_state_defined(nonfinite):
    inputs = pid_inputs()
    pid = running_pid(inputs, 300)
    assert pid.enabled and pid.integral != 0.0 and pid.de != 0.0 and pid.ref != 0.0
    pid.reset()
    assert not pid.enabled
    assert nonfinite.state_of(pid) == nonfinite.state_of(make(reference_gain=40.0))  # as constructed
    assert pid.update(0.3, 0.1, 0) == 0.0  # disabled: no torque
    # enabling after the reset behaves as the first enabling of a fresh controller
    fresh = make(reference_gain=40.0)
    for p in (pid, fresh):
        p.reset()
        p.enable(0.1, 0.2)
    assert [pid.update(*x) for x in inputs[:100]] == [fresh.update(*x) for x in inputs[:100]]
