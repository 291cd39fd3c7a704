"""Gas side of the model: flow function, valve mass flow (4), chamber pressure dynamics (3)."""

import math

import numpy as np

from hal.model.jit import jit

PSI_POLY_DEGREE = 12


@jit
def psi_exact(r, P):
    """Dimensionless flow function Psi(P_d/P_u) of Richer & Hurmuzlu, in the 1/sqrt(T) form.

    Choked (constant C1) up to the critical ratio, subsonic above it. dPsi/dr is infinite at
    r -> 1; above `r_lin` the function is replaced by the straight line from Psi(r_lin) to 0
    at r = 1 so the ODE stays non-stiff where a chamber reaches its source pressure.
    Continuous and non-increasing on [0, 1]; 0 at r >= 1. This is the definition; `psi`
    evaluates it faster.
    """
    if r <= P.r_crit:
        return P.C1
    if r >= 1.0:
        return 0.0
    if r > P.r_lin:
        return P.psi_lin_slope * (1.0 - r)
    k = P.kappa
    return P.C2 * r ** (1.0 / k) * math.sqrt(1.0 - r ** ((k - 1.0) / k))


def psi_poly_coefficients(P) -> tuple[float, ...]:
    """Polynomial in t = (2 s - (s_lin + s_crit)) / (s_crit - s_lin), s = sqrt(1 - r), fitting Psi.

    In s the subsonic branch is analytic (the square-root singularity at r = 1 becomes
    linear), so a degree-12 Chebyshev fit between the linear branch and the critical ratio
    matches psi_exact to ~1e-8 of C1 and stays monotone. It replaces two pow() calls per flow
    path, which dominated the plant's cost (8 paths x 4 RK4 stages per step). Highest power first.
    """
    lo, hi = math.sqrt(1.0 - P.r_lin), math.sqrt(1.0 - P.r_crit)
    s = np.linspace(lo, hi, 4001)
    y = np.array([psi_exact.py_func(1.0 - si * si, P) for si in s])
    t = (2.0 * s - (lo + hi)) / (hi - lo)
    poly = np.polynomial.chebyshev.cheb2poly(np.polynomial.chebyshev.chebfit(t, y, PSI_POLY_DEGREE))
    # a straight-line correction makes both ends exact, so Psi stays continuous where the
    # fit meets the linear branch (t = -1) and the choked constant (t = +1)
    e_lo = y[0] - np.polynomial.polynomial.polyval(-1.0, poly)
    e_hi = y[-1] - np.polynomial.polynomial.polyval(1.0, poly)
    poly[0] += 0.5 * (e_lo + e_hi)
    poly[1] += 0.5 * (e_hi - e_lo)
    return tuple(float(c) for c in poly[::-1])


@jit
def psi(r, P):
    """Psi(r) as defined by psi_exact, with the subsonic branch from its polynomial fit."""
    if r <= P.r_crit:
        return P.C1
    if r >= 1.0:
        return 0.0
    if r > P.r_lin:
        return P.psi_lin_slope * (1.0 - r)
    t = (2.0 * math.sqrt(1.0 - r) - P.psi_s_sum) * P.psi_s_inv_span
    y = 0.0
    for c in P.psi_poly:
        y = y * t + c
    return y if y < P.C1 else P.C1  # Psi peaks at C1; the fit must not poke above it


@jit
def orifice_flow(area_eff, p_a, p_b, P):
    """Mass flow (4) through an orifice of effective area c_f A from node a to node b, kg/s.

    Signed: positive from a to b. Upstream is whichever side has the higher pressure, so a
    path can never carry a chamber past the pressure of its source.
    """
    if area_eff <= 0.0:
        return 0.0
    if p_a >= p_b:
        return area_eff * p_a * P.inv_sqrt_T * psi(p_b / p_a, P)
    return -area_eff * p_b * P.inv_sqrt_T * psi(p_a / p_b, P)


@jit
def chamber_flows(area_sup, area_exh, p, P):
    """Mass flows into a chamber through its supply path and its exhaust path, kg/s.

    Returns (inflow, outflow), both >= 0, as (3) weights them differently.
    """
    f_sup = orifice_flow(area_sup, P.P_sup, p, P)  # > 0: into the chamber
    f_exh = orifice_flow(area_exh, P.P_atm, p, P)  # > 0: into the chamber (reverse venting)
    m_in = 0.0
    m_out = 0.0
    if f_sup > 0.0:
        m_in += f_sup
    else:
        m_out -= f_sup
    if f_exh > 0.0:
        m_in += f_exh
    else:
        m_out -= f_exh
    return m_in, m_out


@jit
def pressure_rate(p, V, dV, m_in, m_out, P):
    """Chamber pressure dynamics (3): R T/V (alpha_in m_in - alpha_out m_out) - alpha P dV/V, Pa/s."""
    return P.R * P.T / V * (P.alpha_in * m_in - P.alpha_out * m_out) - P.alpha * p * dV / V
