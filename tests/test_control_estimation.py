"""State estimation (8), (2), (5): its refusal of non-finite samples (pneuctl/control/finite.py)
and its reset. A refused sample leaves q, dq, tau_m, F_t1, F_t2 and the filter state as they
were and sets `valid` False."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneuctl.control.estimation import StateEstimator

Ts = 4.0e-4
CUTOFF = 150.0  # Hz, as config/sil.yaml
NONFINITE = pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
POSITIONS = pytest.mark.parametrize("pos", range(6), ids=["p11", "p12", "p21", "p22", "x1", "x2"])


def samples(P, n: int = 300, seed: int = 11):
    """(p11, p12, p21, p22, x1, x2) of a joint swinging at 3 Hz, with sensor-like noise."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    q = 0.3 * np.sin(2 * math.pi * 3.0 * k * Ts) + rng.normal(0.0, 1e-5, n)
    p = 3.0e5 + 1.0e5 * np.sin(2 * math.pi * np.outer(k * Ts, [2.0, 3.0, 5.0, 7.0])) + rng.normal(0.0, 1e3, (n, 4))
    x1, x2 = -P.r * q, P.r * q
    return [(*map(float, p[i]), float(x1[i]), float(x2[i])) for i in range(n)]


def outputs(est: StateEstimator):
    return est.q, est.dq, est.tau_m, est.F_t1, est.F_t2, est.valid


def test_normal_samples_are_valid(params):
    est = StateEstimator(params, Ts, CUTOFF)
    for s in samples(params, 50):
        est.update(*s)
        assert est.valid
    assert est.q == pytest.approx((s[5] - s[4]) / (2 * params.r))


@NONFINITE
@POSITIONS
def test_non_finite_sample_is_refused_and_changes_nothing(params, pos, bad, nonfinite):
    data = samples(params)
    est = StateEstimator(params, Ts, CUTOFF)
    for s in data[:200]:
        est.update(*s)
    before = nonfinite.state_of(est)
    est.update(*(data[200][:pos] + (bad,) + data[200][pos + 1:]))
    assert est.valid is False
    assert nonfinite.state_of(est) == {**before, "valid": False}
    assert all(math.isfinite(v) for v in outputs(est)[:5])
    est.update(*data[201])
    assert est.valid is True


@NONFINITE
@POSITIONS
@pytest.mark.parametrize("k", [0, 1, 150, 298])
def test_a_refused_sample_is_a_skipped_sample(params, k, pos, bad, nonfinite):
    data = samples(params)

    def make():
        return StateEstimator(params, Ts, CUTOFF)

    def step(est, s):
        est.update(*s)
        return outputs(est)

    held = make()
    for s in data[:k]:
        held.update(*s)
    nonfinite.refusal_is_a_skip(make, step, data, k, pos, bad, outputs(held)[:5] + (False,))


@NONFINITE
def test_reset_with_a_non_finite_angle_restarts_from_the_next_sample(params, bad):
    data = samples(params)
    est = StateEstimator(params, Ts, CUTOFF)
    for s in data[:100]:
        est.update(*s)
    q = est.q
    est.reset(bad)
    assert est.q_prev is None and est.v1 == 0.0 and est.dq == 0.0 and est.q == q
    # as at power-up: the first sample after it gives zero velocity, and a fresh estimator agrees
    fresh = StateEstimator(params, Ts, CUTOFF)
    for s in data[100:200]:
        est.update(*s)
        fresh.update(*s)
        assert outputs(est) == outputs(fresh)


def test_reset_defines_the_filter_state(params):
    data = samples(params)
    est = StateEstimator(params, Ts, CUTOFF)
    for s in data[:100]:
        est.update(*s)
    assert est.dq != 0.0 and est.v1 != 0.0
    est.reset(0.25)
    assert (est.q_prev, est.q, est.v1, est.dq) == (0.25, 0.25, 0.0, 0.0)
