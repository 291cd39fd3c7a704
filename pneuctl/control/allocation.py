"""Force allocation (7): F_d = J^+ tau_d + F_P, both tensions kept inside [F_min, F_max].

J = (r, -r) is the tension-to-torque map tau = r (F_t1 - F_t2) of (1) (not the paper's
P = r (-1, 1) of (6), whose sign disagrees with (1); docs/design.md, "Sign of the tendon
Jacobian"). Its right pseudo-inverse is J^+ = (1, -1) / (2 r). The torque is first saturated
to what the actuators can produce around the pretension, so clamping never distorts the
torque it delivers.

Non-finite inputs (pneuctl/control/finite.py): a NaN torque fails both saturation tests and
min/max pass a NaN through, so it would reach the force controllers as NaN tensions; +inf
would saturate to +tau_max, full torque from a value that means nothing. A non-finite tau_d
allocates zero torque (both tensions at the pretension: the tendons stay taut and nothing
pulls the link) and leaves `saturated` as it was, since the PID's anti-windup reads that
flag about the last torque actually allocated. The test costs nothing on the unsaturated
path: the saturation comparisons already sort NaN and +-inf into their own branches.

State (`saturated`, a float: the compiled cycle passes it to the PID's finite test, whose
arguments must share one type) and parameters are arrays (pneuctl/control/layout.py).
"""

from __future__ import annotations

import numpy as np

from pneuctl.control.jit import block
from pneuctl.control.layout import Slots, state_array

_INF = float("inf")



class X(Slots):
    """The allocation's state."""

    SATURATED = "", "+1 / -1 when the last joint torque command hit +-tau_max, else 0"


class K(Slots):
    """The allocation's parameters."""

    R = "m", "pulley radius"
    F_MIN = "N", "smallest tendon tension allowed"
    F_MAX = "N", "largest tendon tension allowed"
    F_P = "N", "pretension F_P of (7)"
    TAU_MAX = "N m", "largest joint torque, r (F_max - F_min)"



@block
def allocate(x, p, tau_d):
    """Returns (tau actually allocated, F_d1, F_d2); (0, F_P, F_P) for a NaN or +-inf tau_d."""
    lim = p[K.TAU_MAX]
    if tau_d > lim:
        if tau_d == _INF:
            return 0.0, p[K.F_P], p[K.F_P]
        tau_d = lim
        x[X.SATURATED] = 1.0
    elif tau_d >= -lim:  # inside the range; NaN fails this comparison as it failed the one above
        x[X.SATURATED] = 0.0
    elif tau_d > -_INF:
        tau_d = -lim
        x[X.SATURATED] = -1.0
    else:  # -inf or NaN
        return 0.0, p[K.F_P], p[K.F_P]
    half = tau_d / (2.0 * p[K.R])
    F1 = p[K.F_P] + half
    F2 = p[K.F_P] - half
    # guard against rounding at the limits
    lo, hi = p[K.F_MIN], p[K.F_MAX]  # comparisons, not min(max()): cheaper, same values
    F1 = lo if F1 < lo else hi if F1 > hi else F1
    F2 = lo if F2 < lo else hi if F2 > hi else F2
    return tau_d, F1, F2


class ForceAllocation:
    def __init__(self, r: float, F_min: float, F_max: float, pretension: float,
                 x: np.ndarray | None = None, p: np.ndarray | None = None):
        if not F_min < pretension < F_max:
            raise ValueError(f"pretension must lie inside ({F_min}, {F_max}) N (got {pretension})")
        self.r = r
        self.F_min = F_min
        self.F_max = F_max
        self.F_P = pretension
        # largest |tau| keeping both tendons in range: limited by the nearer bound
        self.tau_max = 2.0 * r * min(F_max - pretension, pretension - F_min)
        self.x = state_array(X, x)
        self.p = state_array(K, p)
        self.p[:] = (r, F_min, F_max, pretension, self.tau_max)

    @property
    def saturated(self) -> int:
        """+1 / -1 when the last tau_d was cut at +/- tau_max, else 0."""
        return int(self.x[X.SATURATED])

    def allocate(self, tau_d: float) -> tuple[float, float, float]:
        """Returns (tau actually allocated, F_d1, F_d2); (0, F_P, F_P) for a NaN or +-inf tau_d."""
        tau, F1, F2 = allocate(self.x, self.p, tau_d)
        return float(tau), float(F1), float(F2)
