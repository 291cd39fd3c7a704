"""Force allocation (7) with J = (r, -r): tau = r (F_1 - F_2), tensions in [F_min, F_max]."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.model import joint
from pneuctl.control.allocation import ForceAllocation

R, F_MIN, F_MAX = 0.018, 5.0, 34.0


@pytest.fixture(params=[19.5, 12.0, 30.0], ids=["middle", "low-pretension", "high-pretension"])
def alloc(request):
    return ForceAllocation(R, F_MIN, F_MAX, request.param)


def test_reproduces_the_torque_inside_the_range(alloc, params):
    for tau in np.linspace(-alloc.tau_max, alloc.tau_max, 201):
        tau_a, F1, F2 = alloc.allocate(float(tau))
        assert alloc.saturated == 0
        assert tau_a == tau
        assert R * (F1 - F2) == pytest.approx(tau, abs=1e-12)
        # the plant's own torque map gives the same torque (docs/design.md, "Sign of the tendon Jacobian")
        assert joint.motor_torque.py_func(F1, F2, params) == pytest.approx(tau, abs=1e-12)
        assert F1 + F2 == pytest.approx(2.0 * alloc.F_P, abs=1e-12)


def test_positive_torque_pulls_tendon_one(alloc):
    _, F1, F2 = alloc.allocate(0.1)
    assert F1 > alloc.F_P > F2


def test_range_is_limited_by_the_nearer_bound(alloc):
    assert alloc.tau_max == pytest.approx(2 * R * min(F_MAX - alloc.F_P, alloc.F_P - F_MIN))
    _, F1, F2 = alloc.allocate(alloc.tau_max)
    assert max(F1, F2) == pytest.approx(F_MAX) or min(F1, F2) == pytest.approx(F_MIN)


def test_tensions_in_range_for_any_torque(alloc):
    rng = np.random.default_rng(7)
    taus = np.concatenate([rng.normal(0, 1.0, 5000), rng.uniform(-5, 5, 5000), [1e9, -1e9, 0.0]])
    for tau in taus:
        tau_a, F1, F2 = alloc.allocate(float(tau))
        assert F_MIN <= F1 <= F_MAX and F_MIN <= F2 <= F_MAX
        assert abs(tau_a) <= alloc.tau_max
        assert R * (F1 - F2) == pytest.approx(tau_a, abs=1e-12)  # the reported torque is delivered
        assert F1 + F2 == pytest.approx(2.0 * alloc.F_P, abs=1e-12)  # clamping keeps the pretension


def test_saturation_flag(alloc):
    lim = alloc.tau_max
    tau_a, _, _ = alloc.allocate(lim + 0.1)
    assert tau_a == lim and alloc.saturated == 1
    tau_a, _, _ = alloc.allocate(-lim - 0.1)
    assert tau_a == -lim and alloc.saturated == -1
    alloc.allocate(0.5 * lim)
    assert alloc.saturated == 0
    alloc.allocate(lim)  # exactly at the limit is not cut
    assert alloc.saturated == 0


def test_default_pretension_gives_the_full_paper_range():
    a = ForceAllocation(R, F_MIN, F_MAX, 0.5 * (F_MIN + F_MAX))
    # r (F_max - F_min), docs/design.md, "Parameters"
    assert a.tau_max == pytest.approx(0.522, abs=1e-12)


def test_pretension_outside_the_range_is_rejected():
    with pytest.raises(ValueError, match="pretension"):
        ForceAllocation(R, F_MIN, F_MAX, 40.0)
    with pytest.raises(ValueError, match="pretension"):
        ForceAllocation(R, F_MIN, F_MAX, F_MIN)


# --- non-finite torque (pneuctl/control/finite.py) -------------------------------------------

NONFINITE = pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])


@NONFINITE
@pytest.mark.parametrize("flag", [1, 0, -1])
def test_non_finite_torque_allocates_zero_and_keeps_the_saturation_flag(alloc, bad, flag, nonfinite):
    alloc.allocate({1: 2.0 * alloc.tau_max, 0: 0.1, -1: -2.0 * alloc.tau_max}[flag])
    assert alloc.saturated == flag
    before = nonfinite.state_of(alloc)
    tau_a, F1, F2 = alloc.allocate(bad)
    assert (tau_a, F1, F2) == (0.0, alloc.F_P, alloc.F_P)  # zero torque, both tendons at the pretension
    assert nonfinite.state_of(alloc) == before  # the PID's anti-windup reads the flag of the last real torque


@NONFINITE
@pytest.mark.parametrize("k", [0, 1, 100, 198])
def test_a_refused_torque_is_a_skipped_one(alloc, bad, k, nonfinite):
    rng = np.random.default_rng(8)
    taus = [(float(t),) for t in rng.normal(0.0, alloc.tau_max, 200)]  # a third of them saturate

    def make():
        return ForceAllocation(R, F_MIN, F_MAX, alloc.F_P)

    def step(a, x):
        return a.allocate(*x), a.saturated

    held = make()
    for x in taus[:k]:
        held.allocate(*x)
    nonfinite.refusal_is_a_skip(make, step, taus, k, 0, bad, ((0.0, alloc.F_P, alloc.F_P), held.saturated))
