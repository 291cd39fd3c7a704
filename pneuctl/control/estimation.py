"""State estimation: q from both encoders (8), a filtered q_dot, motor torque from pressures (2),(5)."""

from __future__ import annotations

import math

from hal.model.params import ModelParams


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

    def reset(self, q: float) -> None:
        self.q_prev = q
        self.v1 = self.dq = 0.0

    def update(self, p11: float, p12: float, p21: float, p22: float, x1: float, x2: float) -> None:
        P = self.P
        q = (x2 - x1) / (2.0 * P.r)
        if self.q_prev is None:
            self.q_prev = q
        raw = (q - self.q_prev) / self.Ts
        self.q_prev = q
        b = 1.0 - self.a
        self.v1 += b * (raw - self.v1)
        self.dq += b * (self.v1 - self.dq)
        self.q = q
        self.F_t1 = -p11 * P.A1 + p12 * P.A2 + P.P_atm * P.Ar
        self.F_t2 = -p21 * P.A1 + p22 * P.A2 + P.P_atm * P.Ar
        self.tau_m = P.r * (self.F_t1 - self.F_t2)
