"""State estimation: q from both encoders (8), a filtered q_dot, motor torque from pressures (2),(5).

Non-finite inputs (pneuctl/control/finite.py): a sample with a NaN or +-inf in any channel
is refused as a whole. q_prev and both velocity-filter sections would otherwise hold the NaN
for good, and every block downstream takes q, dq and tau_m from here. The estimator keeps q,
dq, tau_m, F_t1, F_t2 and its filter state of the last accepted sample and says so in
`valid` (False after a refused sample, True after an accepted one): no exception on the hot
path, and it stays readable for the cycle and the recording until the next sample. Whether
to trust a held estimate, and for how long, is the caller's decision (the watchdog's), not
this block's.

Written as functions over a state array `x` and a parameter array `p` (pneuctl/control/layout.py),
compiled into the cycle (pneuctl/control/jit.py); the class is the same functions in Python, for a block on its own.
"""

from __future__ import annotations

import math
from math import isfinite

import numpy as np

from hal.model.params import ModelParams
from pneuctl.control.finite import all_finite
from pneuctl.control.jit import block
from pneuctl.control.layout import FLAG, Slots, state_array


class X(Slots):
    """The estimator's state: the values of the last accepted sample and the velocity filter."""

    Q = "rad", "joint angle (8)"
    DQ = "rad/s", "filtered joint velocity"
    V1 = "rad/s", "first section of the velocity filter"
    Q_PREV = "rad", "angle of the previous accepted sample"
    HAS_PREV = FLAG, "Q_PREV holds an angle"
    TAU_M = "N m", "motor torque from the pressures (2),(5)"
    F_T1 = "N", "tension of tendon 1 from its pressures (2)"
    F_T2 = "N", "tension of tendon 2 from its pressures (2)"


class K(Slots):
    """The estimator's parameters."""

    A = "", "pole of each velocity-filter section, exp(-2 pi f_c Ts)"
    TS = "s", "cycle time"



@block
def estimate(x, p, P, p11, p12, p21, p22, x1, x2):
    """Take one sample; returns whether it was accepted (a NaN or +-inf: state held, False)."""
    q = (x2 - x1) / (2.0 * P.r)
    F_t1 = -p11 * P.A1 + p12 * P.A2 + P.P_atm * P.Ar
    F_t2 = -p21 * P.A1 + p22 * P.A2 + P.P_atm * P.Ar
    # Exact, and three terms instead of six: each input enters q, F_t1 or F_t2 linearly with
    # a nonzero coefficient, so a NaN or +-inf input makes one of them NaN or +-inf (inf - inf
    # is NaN, not 0); a finite sum proves every input finite, all_finite settles the rest (finite.py).
    if not isfinite(q + F_t1 + F_t2) and not all_finite(p11, p12, p21, p22, x1, x2):
        return False
    if x[X.HAS_PREV] == 0.0:
        x[X.Q_PREV] = q
        x[X.HAS_PREV] = 1.0
    raw = (q - x[X.Q_PREV]) / p[K.TS]
    x[X.Q_PREV] = q
    b = 1.0 - p[K.A]
    x[X.V1] += b * (raw - x[X.V1])
    x[X.DQ] += b * (x[X.V1] - x[X.DQ])
    x[X.Q] = q
    x[X.F_T1] = F_t1
    x[X.F_T2] = F_t2
    x[X.TAU_M] = P.r * (F_t1 - F_t2)
    return True


@block
def estimator_reset(x, q):
    """Restart the velocity filter at rest at angle q.

    q not finite: no angle to start from, so the next accepted sample starts the
    difference quotient (as at power-up) and q keeps the last accepted angle.
    """
    if isfinite(q):
        x[X.Q_PREV] = q
        x[X.Q] = q
        x[X.HAS_PREV] = 1.0
    else:
        x[X.HAS_PREV] = 0.0
    x[X.V1] = 0.0
    x[X.DQ] = 0.0


def estimator_params(p: np.ndarray, Ts: float, velocity_cutoff: float) -> None:
    # two cascaded exact first-order sections: y += (1 - a)(u - y), a zero-order-hold pole
    p[K.A] = math.exp(-2.0 * math.pi * velocity_cutoff * Ts)
    p[K.TS] = Ts


class StateEstimator:
    """q = (x_p2 - x_p1) / (2 r) (8); q_dot from the difference quotient through a
    second-order critically damped low-pass (encoder differentiation at 2.5 kHz is noisy:
    one 1 um count is 70 mrad/s); tau_m = r (F_t1 - F_t2) with (2) from the four pressures.

    The filter is discretised exactly (zero-order hold) for the cycle time. q, dq, tau_m,
    F_t1 and F_t2 read the state (the values of the last accepted sample); `valid` says
    whether the last sample given to `update` was accepted.
    """

    def __init__(self, P: ModelParams, Ts: float, velocity_cutoff: float,
                 x: np.ndarray | None = None, p: np.ndarray | None = None):
        self.P = P
        self.Ts = Ts
        self.x = state_array(X, x)
        self.p = state_array(K, p)
        estimator_params(self.p, Ts, velocity_cutoff)
        self.valid = True  # False: the last sample was refused (non-finite), the values are older

    q = property(lambda self: float(self.x[X.Q]), doc=X.Q.doc)
    dq = property(lambda self: float(self.x[X.DQ]), doc=X.DQ.doc)
    tau_m = property(lambda self: float(self.x[X.TAU_M]), doc=X.TAU_M.doc)
    F_t1 = property(lambda self: float(self.x[X.F_T1]), doc=X.F_T1.doc)
    F_t2 = property(lambda self: float(self.x[X.F_T2]), doc=X.F_T2.doc)

    @property
    def a(self) -> float:
        return float(self.p[K.A])

    @property
    def v1(self) -> float:
        return float(self.x[X.V1])

    @property
    def q_prev(self) -> float | None:
        return float(self.x[X.Q_PREV]) if self.x[X.HAS_PREV] else None

    def reset(self, q: float) -> None:
        estimator_reset(self.x, q)

    def update(self, p11: float, p12: float, p21: float, p22: float, x1: float, x2: float) -> None:
        """Take one sample; a sample with a NaN or +-inf is refused: state held, `valid` = False."""
        self.valid = estimate(self.x, self.p, self.P, p11, p12, p21, p22, x1, x2)
