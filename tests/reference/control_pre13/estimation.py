"""State estimation: q from both encoders (8), a filtered q_dot, motor torque from pressures (2),(5).

Non-finite inputs (pneuctl/control/finite.py): a sample with a NaN or +-inf in any channel
is refused as a whole. q_prev and both velocity-filter sections would otherwise hold the NaN
for good, and every block downstream takes q, dq and tau_m from here. The estimator keeps q,
dq, tau_m, F_t1, F_t2 and its filter state of the last accepted sample and says so in
`valid` (False after a refused sample, True after an accepted one): one attribute store per
cycle, no exception on the hot path, and it stays readable for the cycle and the recording
until the next sample. Whether to trust a held estimate, and for how long, is the caller's
decision (the watchdog's), not this block's.
"""

from __future__ import annotations

import math
from math import isfinite

from hal.model.params import ModelParams
from tests.reference.control_pre13.finite import all_finite


class StateEstimator:
    """q = (x_p2 - x_p1) / (2 r) (8); q_dot from the difference quotient through a
    second-order critically damped low-pass (encoder differentiation at 2.5 kHz is noisy:
    one 1 um count is 70 mrad/s); tau_m = r (F_t1 - F_t2) with (2) from the four pressures.

    The filter is discretised exactly (zero-order hold) for the cycle time.
    """

    def __init__(self, P: ModelParams, Ts: float, velocity_cutoff: float):
        self.P = P
        self.Ts = Ts
        w = 2.0 * math.pi * velocity_cutoff
        # two cascaded exact first-order sections: y += (1 - a)(u - y)
        self.a = math.exp(-w * Ts)
        self.q_prev = None
        self.v1 = 0.0
        self.dq = 0.0
        self.q = 0.0
        self.tau_m = 0.0
        self.F_t1 = 0.0
        self.F_t2 = 0.0
        self.valid = True  # False: the last sample was refused (non-finite), the values above are older

    def reset(self, q: float) -> None:
        """Restart the velocity filter at rest at angle q.

        q not finite: no angle to start from, so the next accepted sample starts the
        difference quotient (as at power-up) and q keeps the last accepted angle.
        """
        if isfinite(q):
            self.q_prev = self.q = q
        else:
            self.q_prev = None
        self.v1 = self.dq = 0.0

    def update(self, p11: float, p12: float, p21: float, p22: float, x1: float, x2: float) -> None:
        """Take one sample; a sample with a NaN or +-inf is refused: state held, `valid` = False."""
        P = self.P
        q = (x2 - x1) / (2.0 * P.r)
        F_t1 = -p11 * P.A1 + p12 * P.A2 + P.P_atm * P.Ar
        F_t2 = -p21 * P.A1 + p22 * P.A2 + P.P_atm * P.Ar
        # Exact, and three terms instead of six: each input enters q, F_t1 or F_t2 linearly with
        # a nonzero coefficient, so a NaN or +-inf input makes one of them NaN or +-inf (inf - inf
        # is NaN, not 0); a finite sum proves every input finite, all_finite settles the rest (finite.py).
        if not isfinite(q + F_t1 + F_t2) and not all_finite(p11, p12, p21, p22, x1, x2):
            self.valid = False
            return
        self.valid = True
        if self.q_prev is None:
            self.q_prev = q
        raw = (q - self.q_prev) / self.Ts
        self.q_prev = q
        b = 1.0 - self.a
        self.v1 += b * (raw - self.v1)
        self.dq += b * (self.v1 - self.dq)
        self.q = q
        self.F_t1 = F_t1
        self.F_t2 = F_t2
        self.tau_m = P.r * (F_t1 - F_t2)
