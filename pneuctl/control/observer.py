"""Generalized momentum observer (12), with the standard sign.

As printed, (12) converges to -tau_ext (DESIGN.md 4.1). The standard observer

    r = K_O (p - p0 - integral(tau_m - g(q) + r) dt),   p = J_c q_dot

obeys dr/dt = K_O (tau_ext - r): a first-order filter of the true external torque with
bandwidth K_O, without measuring acceleration.

Exact discretisation: with xi = K_O p - r, d xi/dt = -K_O xi + K_O (u + K_O p), u = tau_m - g(q).
Holding u + K_O p over one cycle (zero-order hold) gives
xi_{k+1} = a xi_k + (1 - a)(u_k + K_O p_k), a = exp(-K_O Ts), and r_k = K_O p_k - xi_k.
"""

from __future__ import annotations

import math


class MomentumObserver:
    def __init__(self, J_c: float, gain: float, Ts: float):
        self.J_c = J_c
        self.K = gain
        self.a = math.exp(-gain * Ts)
        self.xi = 0.0
        self.tau_ext = 0.0
        self._started = False

    def reset(self, dq: float) -> None:
        """Start with tau_ext_hat = 0 at the current momentum."""
        self.xi = self.K * self.J_c * dq
        self.tau_ext = 0.0
        self._started = True

    def update(self, dq: float, tau_m: float, g: float) -> float:
        """One cycle: returns tau_ext_hat (N m, the torque acting on the joint)."""
        Kp = self.K * self.J_c * dq
        if not self._started:
            self.reset(dq)
        self.tau_ext = Kp - self.xi
        self.xi = self.a * self.xi + (1.0 - self.a) * (tau_m - g + Kp)
        return self.tau_ext
