"""Joint impedance control (9) with gravity compensation.

Non-finite inputs (pneuctl/control/finite.py): the law has no state, so the only harm a NaN
can do is to pass it on. A torque that comes out NaN or +-inf is replaced by 0: no command
without a defined position and velocity (the tendons then stay at the pretension). The
result is tested, not the six inputs: each enters linearly or through a product, so any NaN
or +-inf input makes the result NaN or +-inf (0 * inf is NaN), and a result that overflowed
from finite inputs is no torque anyone can apply either. One test instead of six.
"""

from __future__ import annotations

import math
from math import isfinite


def damping_from_ratio(ratio: float, stiffness: float, inertia: float) -> float:
    """Damping (N m s/rad) that gives damping ratio `ratio` for `stiffness` on `inertia`: 2 zeta sqrt(k J)."""
    return 2.0 * ratio * math.sqrt(stiffness * inertia)


def impedance_torque(k: float, d: float, q_d: float, q: float, dq: float, g_hat: float) -> float:
    """(9): tau_d,imp = k_imp (q_d - q) - d_imp q_dot + g_hat(q); 0 if that is not finite."""
    tau = k * (q_d - q) - d * dq + g_hat
    if isfinite(tau):
        return tau
    return 0.0
