"""PID torque control (10)-(11) on the observed external torque.

Sign (DESIGN.md 4.1): tau_ext and the desired contact torque tau_d_f are torques acting
*on* the joint. Pressing on a contact below the link makes tau_ext > 0; to raise it, the
motor must push further down. So with e = tau_d_f - tau_ext_hat (11), the commanded torque
is tau_d,trq = -(K_p e + K_d de/dt + K_i integral e): raising tau_d_f raises the contact force.

`enabled` is the paper's alpha of (10); enabling resets the integral (t_1 = t_0). The
integral does not wind up: it stops growing while the command it feeds is saturated in the
direction the error pushes (conditional integration), and is clamped to the torque range.
The derivative acts on the error through a first-order low-pass (tau_ext_hat is noisy).
"""

from __future__ import annotations

import math


class TorquePID:
    def __init__(self, kp: float, kd: float, ki: float, Ts: float, derivative_filter: float, limit: float):
        self.kp, self.kd, self.ki, self.Ts = kp, kd, ki, Ts
        self.limit = limit
        self.a_d = math.exp(-Ts / derivative_filter) if derivative_filter > 0 else 0.0
        self.enabled = False
        self.integral = 0.0  # integral of e, N m s
        self.de = 0.0
        self.e_prev = 0.0
        self.e = 0.0
        self.output = 0.0

    def enable(self, e_now: float = 0.0) -> None:
        """Switch on (alpha = 1) and reset the integral: t_1 = now."""
        self.enabled = True
        self.integral = 0.0
        self.de = 0.0
        self.e_prev = e_now

    def disable(self) -> None:
        self.enabled = False
        self.output = 0.0

    def update(self, tau_d_f: float, tau_ext_hat: float, saturated: int) -> float:
        """One cycle. `saturated`: +1/-1 if last cycle's joint command hit +/-tau_max, else 0."""
        e = tau_d_f - tau_ext_hat
        self.e = e
        if not self.enabled:
            self.e_prev = e
            self.output = 0.0
            return 0.0
        raw = (e - self.e_prev) / self.Ts
        self.e_prev = e
        self.de = self.a_d * self.de + (1.0 - self.a_d) * raw
        # output = -(...): a positive e drives the output negative; don't integrate further
        # into a saturation that already holds the command at its limit
        if not ((saturated < 0 and e > 0.0) or (saturated > 0 and e < 0.0)):
            self.integral += e * self.Ts
            lim = self.limit / self.ki if self.ki > 0 else 0.0
            if self.integral > lim:
                self.integral = lim
            elif self.integral < -lim:
                self.integral = -lim
        self.output = -(self.kp * e + self.kd * self.de + self.ki * self.integral)
        return self.output
