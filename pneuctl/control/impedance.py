"""Joint impedance control (9) with gravity compensation."""

from __future__ import annotations

import math


def damping_from_ratio(ratio: float, stiffness: float, inertia: float) -> float:
    """Damping (N m s/rad) that gives damping ratio `ratio` for `stiffness` on `inertia`: 2 zeta sqrt(k J)."""
    return 2.0 * ratio * math.sqrt(stiffness * inertia)


def impedance_torque(k: float, d: float, q_d: float, q: float, dq: float, g_hat: float) -> float:
    """(9): tau_d,imp = k_imp (q_d - q) - d_imp q_dot + g_hat(q)."""
    return k * (q_d - q) - d * dq + g_hat
