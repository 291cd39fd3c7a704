"""Shaping function rho (24)-(25) with its intent (docs/design.md, "Traps in the paper", 2):
1 up to the band past the set point in the push direction, a raised cosine to 0 over the
next `width`, 0 beyond; 1 while resting on a contact (the link is before the set point)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneuctl.control.shaping import shaping

BAND, WIDTH = 0.01, 0.05  # the paper's Delta_q_s1 and d_max
EPS = math.pi / 180.0


def rho(q, q_d, push=-1.0):
    return shaping(q, q_d, push, BAND, WIDTH)


def test_one_in_steady_contact():
    """Contact below the link at q_c: the set point q_d = q_c - eps lies inside the object,
    the link rests at (or slightly inside) q_c, before the set point: rho = 1."""
    q_c = -0.57 * math.pi / 180.0
    q_d = q_c - EPS
    for penetration in (0.0, 1e-4, 5e-3, 0.9 * EPS):
        assert rho(q_c - penetration, q_d) == 1.0
    # the printed (25) gave 0.4-0.6 here; also the opposite configuration (contact above)
    q_c = 0.3
    assert shaping(q_c + 1e-4, q_c + EPS, +1.0, BAND, WIDTH) == 1.0


def test_band_edges():
    q_d = -0.03
    assert rho(q_d, q_d) == 1.0
    assert rho(q_d - BAND, q_d) == 1.0  # up to the band: full torque
    assert rho(q_d - BAND - 1e-9, q_d) < 1.0
    assert rho(q_d - BAND - 0.5 * WIDTH, q_d) == pytest.approx(0.5, abs=1e-12)
    assert rho(q_d - BAND - WIDTH, q_d) == 0.0
    assert rho(q_d - BAND - WIDTH - 0.3, q_d) == 0.0
    assert rho(q_d + 0.5, q_d) == 1.0  # far before the set point (still moving towards the contact)


def test_continuous_and_monotone_on_a_dense_grid():
    q_d = 0.0
    x = np.linspace(-0.1, BAND + WIDTH + 0.1, 400001)  # excursion past the set point
    r = np.array([rho(q_d - xi, q_d) for xi in x])
    steps = np.diff(r)
    dx = x[1] - x[0]
    # the raised cosine's steepest slope is pi / (2 width)
    assert np.max(np.abs(steps)) <= math.pi / (2 * WIDTH) * dx * (1 + 1e-6)
    assert np.all(steps <= 0.0)  # monotone: more excursion, less torque
    assert r[0] == 1.0 and r[-1] == 0.0
    assert np.all((r >= 0.0) & (r <= 1.0))
    # smooth at both ends of the transition (zero slope)
    i0 = np.searchsorted(x, BAND)
    i1 = np.searchsorted(x, BAND + WIDTH)
    assert abs(r[i0 + 10] - 1.0) < 1e-6 and abs(r[i1 - 10]) < 1e-6


@pytest.mark.parametrize("q_d", [-0.4, 0.0, 0.25])
def test_symmetric_in_the_push_direction(q_d):
    for x in np.linspace(-0.05, 0.09, 281):
        down = shaping(q_d - x, q_d, -1.0, BAND, WIDTH)
        up = shaping(q_d + x, q_d, +1.0, BAND, WIDTH)
        assert down == pytest.approx(up, abs=1e-15)
    # and it is not symmetric about the set point itself: only the push side cuts
    assert shaping(q_d + 0.03, q_d, -1.0, BAND, WIDTH) == 1.0
    assert shaping(q_d - 0.03, q_d, +1.0, BAND, WIDTH) == 1.0
    assert shaping(q_d - 0.03, q_d, -1.0, BAND, WIDTH) < 1.0


# --- non-finite inputs (pneuctl/control/finite.py) -------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_non_finite_input_gives_zero(bad):
    """No position, no torque control: rho = 0 for a NaN or +-inf q, q_d, push or band, in
    either push direction (before, NaN gave NaN, and an excursion of -inf gave rho = 1)."""
    for push in (-1.0, 1.0):
        for pos in range(4):
            args = [-0.02, -0.03, push, BAND]
            args[pos] = bad
            assert shaping(*args, WIDTH) == 0.0, (push, pos)


def test_finite_angles_that_overflow_the_excursion_are_not_refused():
    """The test for -inf is exact: finite angles whose difference overflows to -inf (far before
    the set point) still give rho = 1, and to +inf (far past it) rho = 0."""
    big = 1.0e308
    assert shaping(big, -big, -1.0, BAND, WIDTH) == 1.0
    assert shaping(-big, big, -1.0, BAND, WIDTH) == 0.0
