"""Cylinder geometry and tendon tension (2).

Piston i moves x_pi along its cylinder; the bore side (chamber 1) grows with x_p, the rod side
(chamber 2) shrinks. With q r = -x_p1 = x_p2, raising the rod-side pressure of cylinder 1
pulls its tendon and turns the joint positive.
"""

from hal.model.jit import jit


@jit
def piston_positions(q, P):
    """x_p1, x_p2 from the joint angle: q r = -x_p1 = x_p2."""
    return -P.r * q, P.r * q


@jit
def chamber_volumes(x_p, P):
    """Bore-side and rod-side volumes V = V0 + A (L/2 +- x_p), m^3."""
    return P.V0 + P.A1 * (0.5 * P.L + x_p), P.V0 + P.A2 * (0.5 * P.L - x_p)


@jit
def chamber_volume_rates(dx_p, P):
    """dV/dt of bore and rod side for piston velocity dx_p."""
    return P.A1 * dx_p, -P.A2 * dx_p


@jit
def tension(p_bore, p_rod, P):
    """Tendon tension (2): F_t = -P_1 A_1 + P_2 A_2 + P_atm A_r, N."""
    return -p_bore * P.A1 + p_rod * P.A2 + P.P_atm * P.Ar


@jit
def gas_energy(p, V, P):
    """Internal energy of the gas in a chamber, P V / (k - 1), J (for energy checks)."""
    return p * V / (P.kappa - 1.0)
