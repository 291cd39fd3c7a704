"""Energy tank (17)-(22) in energy form (docs/design.md, "Traps in the paper", 4):

    dT/dt = beta (d q'^2 - gamma q' Gamma) - (1 - gamma) q' Gamma,  gamma = 1 iff q' Gamma < 0,

beta = 0 at T_u, and an injection never takes T below T_l (Gamma is scaled down instead).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneuctl.control.tank import EnergyTank

Ts = 4.0e-4
T_L, T_U = 0.001, 0.004
NONFINITE = pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])


def run_sequence(tank: EnergyTank, dq, gw, d):
    out = []
    for a, b, c in zip(dq, gw, d):
        T_before = tank.T
        applied = tank.step(a, b, c)
        out.append((T_before, tank.T, applied, tank.power_in, tank.power_out))
    return np.array(out)


def random_sequences(n_seq: int, n_steps: int, seed: int = 1234):
    rng = np.random.default_rng(seed)
    for i in range(n_seq):
        scale_dq = 10.0 ** rng.uniform(-2, 1.5)  # 0.01 .. 30 rad/s
        scale_g = 10.0 ** rng.uniform(-3, 0)  # 1 mN m .. 1 N m
        dq = rng.normal(0.0, scale_dq, n_steps)
        if i % 3 == 0:  # long stretches of one sign: sustained injection or absorption
            dq = np.abs(dq) * np.sign(np.sin(np.arange(n_steps) / rng.uniform(5, 200)))
        gw = rng.normal(0.0, scale_g, n_steps)
        if i % 4 == 1:
            gw = np.abs(gw) * np.sign(dq)  # the controller injects all the time
        d = rng.choice([0.0, 0.0, 0.0122, 0.1], n_steps)
        T0 = rng.uniform(T_L, T_U)
        if i % 5 == 0:
            T0 = T_U
        elif i % 5 == 1:
            T0 = T_L + 1e-9
        yield T0, dq, gw, d


@pytest.fixture(scope="session")
def fuzz():
    runs = []
    for T0, dq, gw, d in random_sequences(300, 400):
        tank = EnergyTank(T0, T_L, T_U, Ts)
        runs.append((T0, dq, gw, d, run_sequence(tank, dq, gw, d)))
    return runs


def test_energy_never_below_lower_bound(fuzz):
    for _T0, _dq, _gw, _d, r in fuzz:
        assert np.all(r[:, 1] >= T_L)
    # the fuzz does drive the tank down to the bound
    assert sum(np.any(r[:, 1] <= T_L * (1 + 1e-9)) for *_, r in fuzz) > 30


def test_energy_never_above_upper_bound(fuzz):
    for _T0, _dq, _gw, _d, r in fuzz:
        assert np.all(r[:, 1] <= T_U * (1 + 1e-15))
    assert sum(np.any(r[:, 1] >= T_U * (1 - 1e-12)) for *_, r in fuzz) > 30


def test_balance_is_exact(fuzz):
    """T(k) - T(0) = sum((power_in - power_out) Ts): nothing enters or leaves unrecorded."""
    for T0, _dq, _gw, _d, r in fuzz:
        net = np.cumsum((r[:, 3] - r[:, 4]) * Ts)
        np.testing.assert_allclose(r[:, 1] - T0, net, rtol=0, atol=1e-15)


def test_drawn_energy_is_the_applied_work(fuzz):
    """power_out = q' Gamma_applied when injecting, 0 when absorbing; the applied torque is
    the wanted one, or the same torque scaled down (same sign, smaller) when the tank is short."""
    scaled = 0
    for _T0, dq, gw, _d, r in fuzz:
        applied, p_out = r[:, 2], r[:, 4]
        inj = dq * applied >= 0.0
        np.testing.assert_allclose(p_out[inj], (dq * applied)[inj], rtol=1e-12, atol=1e-18)
        assert np.all(p_out[~inj] == 0.0)
        assert np.all(np.abs(applied) <= np.abs(gw))
        assert np.all(applied * gw >= 0.0)
        short = np.abs(applied) < np.abs(gw)
        scaled += int(short.sum())
        # only an injection is ever cut, and only when it would have taken T below T_l
        assert np.all(dq[short] * gw[short] > 0.0)
        np.testing.assert_allclose(r[short, 1], T_L, rtol=1e-9)
        # otherwise the wanted torque passes unchanged
        assert np.all(applied[~short] == gw[~short])
    assert scaled > 100


def test_controller_port_is_passive(fuzz):
    """Work done by Gamma on the link <= T(0) - T(k) + the impedance damping's dissipation."""
    for T0, dq, _gw, d, r in fuzz:
        work = np.cumsum(dq * r[:, 2] * Ts)
        budget = T0 - r[:, 1] + np.cumsum(d * dq * dq * Ts)
        assert np.all(work <= budget + 1e-15)
        assert np.all(work <= T0 - T_L + np.cumsum(d * dq * dq * Ts) + 1e-15)


def test_tank_pays_exactly_what_it_has():
    tank = EnergyTank(T_L + 2e-6, T_L, T_U, Ts)
    dq, want = 2.0, 0.1  # wants 0.2 W = 80 uJ per cycle, has 2 uJ
    applied = tank.step(dq, want, 0.0)
    assert 0.0 < applied < want
    assert applied * dq * Ts == pytest.approx(2e-6, rel=1e-9)
    assert tank.T == pytest.approx(T_L, abs=1e-18)
    # empty: nothing more to inject
    assert tank.step(dq, want, 0.0) == 0.0
    assert tank.T == pytest.approx(T_L, abs=1e-18)
    # the damping refills it within the same cycle, and that much may be spent at once
    d = 0.01
    applied = tank.step(dq, want, d)
    assert applied * dq == pytest.approx(d * dq * dq, rel=1e-9)
    assert tank.T == pytest.approx(T_L, abs=1e-18)


def test_absorbing_stores_energy_below_upper_bound():
    tank = EnergyTank(0.002, T_L, T_U, Ts)
    dq, want, d = 1.5, -0.05, 0.01  # the controller brakes the link: q' Gamma < 0
    applied = tank.step(dq, want, d)
    assert applied == want  # never cut
    assert tank.power_out == 0.0
    assert tank.power_in == pytest.approx(d * dq * dq - dq * want, rel=1e-12)
    assert tank.T == pytest.approx(0.002 + (d * dq * dq - dq * want) * Ts, rel=1e-12)


def test_full_tank_dissipates_absorbed_energy():
    tank = EnergyTank(T_U, T_L, T_U, Ts)
    applied = tank.step(1.5, -0.05, 0.01)
    assert applied == -0.05
    assert tank.T == T_U and tank.power_in == 0.0
    # nearly full: stores up to T_u and no further
    tank = EnergyTank(T_U - 1e-7, T_L, T_U, Ts)
    tank.step(1.5, -0.05, 0.01)  # offers 3.2e-5 J
    assert tank.T == pytest.approx(T_U, abs=1e-18)
    assert tank.power_in * Ts == pytest.approx(1e-7, rel=1e-6)


def test_injection_with_enough_energy_is_not_cut():
    tank = EnergyTank(0.003, T_L, T_U, Ts)
    applied = tank.step(1.0, 0.1, 0.0)
    assert applied == 0.1
    assert tank.T == pytest.approx(0.003 - 0.1 * Ts, rel=1e-12)


def test_full_tank_stores_nothing_even_while_paying():
    """beta = 0 at T_u: the damping's power is not stored, so an injection from a full tank
    costs its whole work (beta acts on the stored power, not only through the T_u clamp)."""
    tank = EnergyTank(T_U, T_L, T_U, Ts)
    dq, want, d = 1.0, 0.1, 0.01
    assert tank.step(dq, want, d) == want
    assert tank.power_in == 0.0
    assert tank.T == pytest.approx(T_U - dq * want * Ts, rel=1e-12)
    # one cycle later (below T_u) the damping is stored again
    tank.step(dq, want, d)
    assert tank.power_in == pytest.approx(d * dq * dq, rel=1e-12)


# --- non-finite inputs (pneuctl/control/finite.py) and recover() ---------------------------


def tank_inputs(n: int = 300, seed: int = 5):
    """(dq, gamma_wanted, d_imp) per cycle: injection and absorption, the bounds reached."""
    rng = np.random.default_rng(seed)
    dq = rng.normal(0.0, 2.0, n)
    gw = np.abs(rng.normal(0.0, 0.05, n)) * np.sign(np.sin(np.arange(n) / 17.0))
    d = rng.choice([0.0, 0.0122], n)
    return [(float(a), float(b), float(c)) for a, b, c in zip(dq, gw, d)]


def warmed_up_tank(inputs, cycles: int = 100) -> EnergyTank:
    tank = EnergyTank(0.0015, T_L, T_U, Ts)
    for x in inputs[:cycles]:
        tank.step(*x)
    return tank


@NONFINITE
@pytest.mark.parametrize("pos", [0, 1, 2], ids=["dq", "gamma_wanted", "d_imp"])
def test_non_finite_input_holds_T_and_lets_no_torque_through(pos, bad, nonfinite):
    inputs = tank_inputs()
    tank = warmed_up_tank(inputs)
    before = nonfinite.state_of(tank)
    x = inputs[100][:pos] + (bad,) + inputs[100][pos + 1:]
    assert tank.step(*x) == 0.0
    # T bit-identical; the powers say what happened this cycle: nothing went in or out
    assert nonfinite.state_of(tank) == {**before, **nonfinite.bits({"power_in": 0.0, "power_out": 0.0})}
    # and the tank still limits afterwards: an injection it cannot pay for is cut
    tank.T = T_L
    assert tank.step(1.0, 0.1, 0.0) == 0.0 and tank.T == T_L


@NONFINITE
@pytest.mark.parametrize("k", [0, 1, 150, 298])
@pytest.mark.parametrize("pos", [0, 1, 2], ids=["dq", "gamma_wanted", "d_imp"])
def test_a_refused_cycle_is_a_skipped_cycle(k, pos, bad, nonfinite):
    inputs = tank_inputs()

    def make():
        return EnergyTank(0.0015, T_L, T_U, Ts)

    def step(tank, x):
        return tank.step(*x), tank.T, tank.power_in, tank.power_out

    tank = make()
    for x in inputs[:k]:
        tank.step(*x)
    nonfinite.refusal_is_a_skip(make, step, inputs, k, pos, bad, (0.0, tank.T, 0.0, 0.0))


def test_recover_clamps_and_never_refills():
    for T, expected in ((0.002, 0.002), (T_L, T_L), (T_U, T_U), (T_U + 1e-3, T_U), (T_L - 1e-4, T_L),
                        (float("nan"), T_L), (float("inf"), T_L), (float("-inf"), T_L)):
        tank = EnergyTank(0.002, T_L, T_U, Ts)
        tank.step(1.0, 0.05, 0.01)
        tank.T = T
        tank.recover()
        assert tank.T == expected, T
        assert tank.power_in == 0.0 and tank.power_out == 0.0
    # a recovered tank limits again: empty, it lets no injection through
    tank = EnergyTank(0.002, T_L, T_U, Ts)
    tank.T = float("nan")
    tank.recover()
    assert tank.step(1.0, 0.1, 0.0) == 0.0 and tank.T == T_L
