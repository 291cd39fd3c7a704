"""State estimation: q from both encoders (8), a filtered q_dot, motor torque from pressures (2),(5).

Non-finite inputs (pneuctl/control/finite.py): a sample with a NaN or +-inf in any channel
is refused as a whole. q_prev and both velocity-filter sections would otherwise hold the NaN
for good, and every block downstream takes q, dq and tau_m from here. The estimator keeps q,
dq, tau_m, F_t1, F_t2 and its filter state of the last accepted sample and says so in
`valid` (False after a refused sample, True after an accepted one): no exception on the hot
path, and it stays readable for the cycle and the recording until the next sample. Whether
to trust a held estimate, and for how long, is the caller's decision (the watchdog's), not
this block's.

Written as functions over a state array `x` and a parameter array `p` (pneuctl/control/jit.py),
compiled into the cycle; the class is the same functions in Python, for a block on its own.
"""

from __future__ import annotations

import math
from math import isfinite

import numpy as np

from hal.model.params import ModelParams
from pneuctl.control.finite import all_finite
from pneuctl.control.jit import block, state_array

Q, DQ, V1, Q_PREV, HAS_PREV, TAU_M, F_T1, F_T2 = range(8)
NX = 8
A, TS = range(2)
NP = 2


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
    if x[HAS_PREV] == 0.0:
        x[Q_PREV] = q
        x[HAS_PREV] = 1.0
    raw = (q - x[Q_PREV]) / p[TS]
    x[Q_PREV] = q
    b = 1.0 - p[A]
    x[V1] += b * (raw - x[V1])
    x[DQ] += b * (x[V1] - x[DQ])
    x[Q] = q
    x[F_T1] = F_t1
    x[F_T2] = F_t2
    x[TAU_M] = P.r * (F_t1 - F_t2)
    return True


@block
def estimator_reset(x, q):
    """Restart the velocity filter at rest at angle q.

    q not finite: no angle to start from, so the next accepted sample starts the
    difference quotient (as at power-up) and q keeps the last accepted angle.
    """
    if isfinite(q):
        x[Q_PREV] = q
        x[Q] = q
        x[HAS_PREV] = 1.0
    else:
        x[HAS_PREV] = 0.0
    x[V1] = 0.0
    x[DQ] = 0.0


def estimator_params(p: np.ndarray, Ts: float, velocity_cutoff: float) -> None:
    # two cascaded exact first-order sections: y += (1 - a)(u - y), a zero-order-hold pole
    p[A] = math.exp(-2.0 * math.pi * velocity_cutoff * Ts)
    p[TS] = Ts


class StateEstimator:
    """q = (x_p2 - x_p1) / (2 r) (8); q_dot from the difference quotient through a
    second-order critically damped low-pass (encoder differentiation at 2.5 kHz is noisy:
    one 1 um count is 70 mrad/s); tau_m = r (F_t1 - F_t2) with (2) from the four pressures.

    The filter is discretised exactly (zero-order hold) for the cycle time. q, dq, tau_m,
    F_t1, F_t2 and valid are plain attributes (the telemetry reads them every cycle), copied
    from the state after every call; in a ControlCycle the cycle copies them after its step.
    """

    def __init__(self, P: ModelParams, Ts: float, velocity_cutoff: float,
                 x: np.ndarray | None = None, p: np.ndarray | None = None):
        self.P = P
        self.Ts = Ts
        self.x = state_array(NX, x)
        self.p = state_array(NP, p)
        estimator_params(self.p, Ts, velocity_cutoff)
        self.q = self.dq = self.tau_m = self.F_t1 = self.F_t2 = 0.0
        self.valid = True  # False: the last sample was refused (non-finite), the values above are older

    @property
    def a(self) -> float:
        return float(self.p[A])

    @property
    def v1(self) -> float:
        return float(self.x[V1])

    @property
    def q_prev(self) -> float | None:
        return float(self.x[Q_PREV]) if self.x[HAS_PREV] else None

    def pull(self) -> None:
        """The plain attributes from the state."""
        x = self.x
        self.q, self.dq, self.tau_m, self.F_t1, self.F_t2 = (
            float(x[Q]), float(x[DQ]), float(x[TAU_M]), float(x[F_T1]), float(x[F_T2]))

    def reset(self, q: float) -> None:
        estimator_reset(self.x, q)
        self.pull()

    def update(self, p11: float, p12: float, p21: float, p22: float, x1: float, x2: float) -> None:
        """Take one sample; a sample with a NaN or +-inf is refused: state held, `valid` = False."""
        self.valid = estimate(self.x, self.p, self.P, p11, p12, p21, p22, x1, x2)
        if self.valid:
            self.pull()
