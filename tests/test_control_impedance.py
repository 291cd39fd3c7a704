"""Joint impedance (9): tau = k (q_d - q) - d q' + g_hat(q), and d_imp as a damping ratio
(docs/design.md, "Traps in the paper", 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.model import joint
from pneuctl.config import load_config
from pneuctl.control.cycle import ControlCycle
from pneuctl.control.impedance import damping_from_ratio, impedance_torque


@pytest.mark.parametrize("k", [0.25, 0.5, 2.0])
def test_commanded_stiffness_is_minus_dtau_dq(k):
    d, q_d, g = 0.01, 0.3, 0.04
    h = 1e-6
    for q in (-0.5, 0.0, 0.29, 0.7):
        slope = (impedance_torque(k, d, q_d, q + h, 0.0, g) - impedance_torque(k, d, q_d, q - h, 0.0, g)) / (2 * h)
        assert slope == pytest.approx(-k, rel=1e-6)
    # a spring: it pulls towards the set point from both sides and is silent at it
    assert impedance_torque(k, d, q_d, q_d + 0.1, 0.0, 0.0) < 0.0
    assert impedance_torque(k, d, q_d, q_d - 0.1, 0.0, 0.0) > 0.0
    assert impedance_torque(k, d, q_d, q_d, 0.0, 0.0) == 0.0


def test_damping_opposes_velocity():
    k, d, g = 0.25, 0.0123, 0.0
    h = 1e-6
    for dq in (-2.0, 0.0, 1.0):
        slope = (impedance_torque(k, d, 0.1, 0.1, dq + h, g) - impedance_torque(k, d, 0.1, 0.1, dq - h, g)) / (2 * h)
        assert slope == pytest.approx(-d, rel=1e-6)
    # the power of the damping term is never positive
    for dq in np.linspace(-3, 3, 13):
        assert (impedance_torque(k, d, 0.0, 0.0, dq, 0.0)) * dq <= 0.0


def test_gravity_term_is_added_and_matches_the_plant(params):
    """At the set point and at rest the command is exactly the gravity compensation, and
    the cycle's g_hat = M_j g l_CM cos(q) is the torque the plant's gravity exerts."""
    for q in (-1.0, -0.2, 0.0, 0.5, 1.2):
        g_plant = joint.gravity_torque.py_func(q, params)
        g_hat = params.gml * math.cos(q)
        assert g_hat == pytest.approx(g_plant, rel=1e-12)
        assert impedance_torque(0.25, 0.01, q, q, 0.0, g_hat) == g_hat
        # rest on the set point: motor torque balances gravity in (1): J q'' = tau - g = 0
        assert joint.joint_accel.py_func(impedance_torque(0.25, 0.01, q, q, 0.0, g_hat), 0.0, q, params) == \
            pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("zeta", [0.2, 0.7, 1.0, 1.5])
@pytest.mark.parametrize("k,J", [(0.25, 3.0972e-4), (0.5, 3.0972e-4), (1.0, 1e-3)])
def test_damping_from_ratio_gives_that_ratio(zeta, k, J):
    """Characteristic equation of J q'' + d q' + k q = 0: J s^2 + d s + k = 0."""
    d = damping_from_ratio(zeta, k, J)
    roots = np.roots([J, d, k])
    wn = math.sqrt(k / J)
    # product and sum of the roots: wn^2 and -2 zeta wn
    assert np.prod(roots).real == pytest.approx(wn * wn, rel=1e-9)
    assert -np.sum(roots).real == pytest.approx(2.0 * zeta * wn, rel=1e-9)
    if zeta < 1.0:
        s = roots[0]
        assert -s.real / abs(s) == pytest.approx(zeta, rel=1e-9)  # damping ratio from the pole angle
    else:
        assert np.all(np.abs(roots.imag) < 1e-6 * wn)  # (critically) overdamped: real poles


def test_free_response_of_the_impedance_on_the_link_has_that_damping_ratio():
    """Integrate J q'' = k (q_d - q) - d q' and read zeta from the logarithmic decrement."""
    J, k, zeta = 3.0972e-4, 0.25, 0.3
    d = damping_from_ratio(zeta, k, J)
    h = 1e-5
    q, dq = 0.1, 0.0
    qs = []
    for _ in range(int(0.5 / h)):
        acc = impedance_torque(k, d, 0.0, q, dq, 0.0) / J
        dq += h * acc
        q += h * dq
        qs.append(q)
    qs = np.array(qs)
    peaks = [i for i in range(1, len(qs) - 1) if qs[i] > qs[i - 1] and qs[i] >= qs[i + 1] and qs[i] > 0]
    delta = math.log(qs[peaks[0]] / qs[peaks[1]])
    assert delta / math.sqrt(4 * math.pi ** 2 + delta ** 2) == pytest.approx(zeta, rel=0.02)


def test_cycle_resolves_the_ratio_on_the_controller_inertia(repo_root):
    cfg = load_config(repo_root / "config" / "sil.yaml")
    cycle = ControlCycle.from_config(cfg)
    J = cycle.P.J_c
    zeta = cfg.controller.impedance.damping_ratio
    assert zeta == 0.7
    sp = cycle.setpoints
    assert sp.damping / (2.0 * math.sqrt(sp.stiffness * J)) == pytest.approx(0.7, rel=1e-12)
    cycle.set_impedance(0.5, damping_ratio=0.3)
    assert sp.stiffness == 0.5
    assert sp.damping / (2.0 * math.sqrt(0.5 * J)) == pytest.approx(0.3, rel=1e-12)
    cycle.set_impedance(0.5, damping=0.02)
    assert sp.damping == 0.02


# --- non-finite inputs (pneuctl/control/finite.py) -------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("pos", range(6), ids=["k", "d", "q_d", "q", "dq", "g_hat"])
def test_non_finite_input_gives_no_torque(pos, bad):
    args = [0.25, 0.0123, 0.1, 0.05, 0.2, 0.04]
    assert impedance_torque(*args) != 0.0
    args[pos] = bad
    assert impedance_torque(*args) == 0.0
