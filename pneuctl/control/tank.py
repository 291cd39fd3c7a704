"""The energy tank (17)-(22) in energy form, with the lower-bound key and power limiting.

Integrating T = x_t^2 / 2 directly (DESIGN.md 4.4), (17)-(22) with the Dirac structure reduce to

    dT/dt = beta (d_imp q_dot^2 - gamma q_dot Gamma) - (1 - gamma) q_dot Gamma

where Gamma is the torque-controller torque actually applied (after the tank and the
shaping function rho), gamma = 1 when q_dot Gamma < 0 (the controller absorbs energy, which
the tank stores), beta = 0 at or above T_u (the tank is full: absorbed energy is dissipated),
and the energy a controller injects comes out of the tank. The stored power is also limited
so that one step never carries T past T_u.

The paper's key tank_alpha (21) switches injection off at T_l. Here one step may never take T
below T_l: the injected power is limited to (T - T_l) / Ts by scaling Gamma down, so the
applied torque is what the tank can pay for. Passivity is then checkable from telemetry:
T(t) - T(0) = sum over cycles of (power_in - power_out) Ts, and T >= T_l always.
"""

from __future__ import annotations


class EnergyTank:
    def __init__(self, initial: float, lower: float, upper: float, Ts: float):
        self.T = initial
        self.T_l = lower
        self.T_u = upper
        self.Ts = Ts
        self.power_in = 0.0  # W, this cycle
        self.power_out = 0.0

    def step(self, dq: float, gamma_wanted: float, d_imp: float) -> float:
        """Apply one cycle; returns the torque Gamma the tank lets the controller apply."""
        Ts = self.Ts
        p = dq * gamma_wanted  # power the torque controller would put into the link
        beta = 1.0 if self.T < self.T_u else 0.0
        applied = gamma_wanted
        if p < 0.0:  # gamma = 1: the controller brakes the link, the tank stores it
            p_in = beta * (d_imp * dq * dq - p)
            p_out = 0.0
        else:  # gamma = 0: the controller injects energy, the tank pays
            p_in = beta * d_imp * dq * dq
            available = (self.T - self.T_l) / Ts + p_in
            if p > available:
                if available <= 0.0:
                    applied = 0.0
                    p = 0.0
                else:
                    applied = gamma_wanted * available / p
                    p = available
            p_out = p
        room = (self.T_u - self.T) / Ts + p_out  # storing stops at T_u (beta), not past it
        if p_in > room:
            p_in = room if room > 0.0 else 0.0
        self.T += (p_in - p_out) * Ts
        if self.T < self.T_l:  # rounding only: p_out was limited to keep T >= T_l
            self.T = self.T_l
        self.power_in = p_in
        self.power_out = p_out
        return applied
