"""Generalized momentum observer (12), with the standard sign.

As printed, (12) converges to -tau_ext (DESIGN.md 4.1). The standard observer

    r = K_O (p - p0 - integral(tau_m - g(q) + r) dt),   p = J_c q_dot

obeys dr/dt = K_O (tau_ext - r): a first-order filter of the true external torque with
bandwidth K_O, without measuring acceleration.

Exact discretisation: with tau_ext and u = tau_m - g(q) held over a cycle (zero-order hold),
p_{k+1} - p_k = Ts (u_k + tau_ext) and the exact step of dr/dt = K_O (tau_ext - r) is
r_{k+1} = a r_k + (1 - a) ((p_{k+1} - p_k) / Ts - u_k), a = exp(-K_O Ts). With c = (1 - a) / Ts
(= K_O to first order) and xi = c p - r: xi_{k+1} = a xi_k + (1 - a)(u_k + c p_k), r_k = c p_k - xi_k.
(Using K_O for c, i.e. holding p over the cycle, over-reads momentum changes, and so the
inertial torque J_c q'', by K_O Ts / (1 - a) - 1 = 0.8 % at Ts = 0.4 ms.)
"""

from __future__ import annotations

import math


class MomentumObserver:
    def __init__(self, J_c: float, gain: float, Ts: float):
        self.J_c = J_c
        self.K = gain
        self.a = math.exp(-gain * Ts)
        # momentum gain (1 - a) / Ts (= K_O to first order): exact for inputs held over a
        # cycle, where K_O itself would over-read momentum changes by K_O Ts / (1 - a) - 1
        self.c = (1.0 - self.a) / Ts
        self.xi = 0.0
        self.tau_ext = 0.0
        self._started = False

    def reset(self, dq: float) -> None:
        """Start with tau_ext_hat = 0 at the current momentum."""
        self.xi = self.c * self.J_c * dq
        self.tau_ext = 0.0
        self._started = True

    def update(self, dq: float, tau_m: float, g: float) -> float:
        """One cycle: returns tau_ext_hat (N m, the torque acting on the joint)."""
        Kp = self.c * self.J_c * dq
        if not self._started:
            self.reset(dq)
        self.tau_ext = Kp - self.xi
        self.xi = self.a * self.xi + (1.0 - self.a) * (tau_m - g + Kp)
        return self.tau_ext
