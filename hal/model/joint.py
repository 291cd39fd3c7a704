"""Joint side of the model: tendon Jacobian (5)-(6), joint dynamics (1), gravity, contact.

Sign note (the paper's (5)-(6) and (1) disagree): the kinematic map x_p = P^T q with
P = r (-1, 1) is right, but with tensions counted positive (2) the torque is
tau = r (F_t1 - F_t2) as in (1), i.e. tau = -P F_t. `torque_jacobian` returns that map,
(r, -r); allocation must use it, not P, or torque commands come out reversed.
"""

import math

from hal.model.jit import jit


@jit
def torque_jacobian(P):
    """(dtau/dF_t1, dtau/dF_t2) = (r, -r): tau_m = r (F_t1 - F_t2)."""
    return P.r, -P.r


@jit
def motor_torque(F_t1, F_t2, P):
    """Torque of the two tendons on the joint, r (F_t1 - F_t2), N m."""
    return P.r * (F_t1 - F_t2)


@jit
def angle_from_pistons(x_p1, x_p2, P):
    """Joint angle (8) from both encoders: q = P^{+T} x_p = (x_p2 - x_p1) / (2 r)."""
    return (x_p2 - x_p1) / (2.0 * P.r)


@jit
def gravity_torque(q, P):
    """Gravity load g(q) = M_j g l_CM cos(q) in (1), N m (q = 0 is the horizontal link)."""
    return P.gml * math.cos(q)


@jit
def contact_torque(q, dq, q_c, k_c, d_c):
    """Torque of a unilateral contact that blocks q below q_c, N m (>= 0).

    Spring-damper on the penetration q_c - q while penetrating; clamped at zero so the
    contact pushes and never pulls (no sticky damping when the link leaves).
    """
    pen = q_c - q
    if pen <= 0.0:
        return 0.0
    t = k_c * pen - d_c * dq
    return t if t > 0.0 else 0.0


@jit
def end_stop_torque(q, dq, P):
    """Torque of the mechanical end stops near both stroke ends (push only), N m."""
    if q > P.q_stop:
        t = P.k_stop * (q - P.q_stop) + P.d_stop * dq
        return -t if t > 0.0 else 0.0
    if q < -P.q_stop:
        t = P.k_stop * (-P.q_stop - q) - P.d_stop * dq
        return t if t > 0.0 else 0.0
    return 0.0


@jit
def joint_accel(tau_m, tau_ext, q, P):
    """Joint dynamics (1): J_c q'' = tau_m - M_j g l_CM cos(q) + tau_ext."""
    return (tau_m - P.gml * math.cos(q) + tau_ext) / P.J_c
