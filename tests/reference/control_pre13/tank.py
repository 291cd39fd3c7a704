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

Non-finite inputs (pneuctl/control/finite.py): a NaN that reaches T turns every limit above
into a comparison with NaN, which is False, so the tank stops limiting for the rest of the
run while the state machine carries on as if nothing happened. A step given a NaN or +-inf therefore holds T,
records both powers as 0 (so the balance above still holds over the refused cycle) and lets
no torque through: 0 is the one torque that needs no energy, whatever the link does.

Leaving a fault, `recover()` clamps a finite T into [T_l, T_u] (where step() always keeps
it, so in operation this changes nothing) and turns a non-finite T into T_l, never into a
full tank: refilling on a reset would hand the controller energy that no dissipation paid
for, and passivity is exactly the promise that this never happens.
"""

from __future__ import annotations

from math import isfinite

from tests.reference.control_pre13.finite import all_finite


class EnergyTank:
    def __init__(self, initial: float, lower: float, upper: float, Ts: float):
        self.T = initial
        self.T_l = lower
        self.T_u = upper
        self.Ts = Ts
        self.power_in = 0.0  # W, this cycle
        self.power_out = 0.0
        self.limited = False  # this cycle the tank let through less torque than the controller asked

    def step(self, dq: float, gamma_wanted: float, d_imp: float) -> float:
        """Apply one cycle; returns the torque Gamma the tank lets the controller apply.

        A NaN or +-inf argument: T held, powers 0, returns 0 (module docstring).
        """
        p = dq * gamma_wanted  # power the torque controller would put into the link
        # exact: p is NaN or +-inf when dq or gamma_wanted is (0 * inf is NaN), so p + d_imp is
        # finite only if all three are; all_finite settles an overflow of finite inputs (finite.py)
        if not isfinite(p + d_imp) and not all_finite(dq, gamma_wanted, d_imp):
            self.power_in = self.power_out = 0.0
            self.limited = False
            return 0.0
        Ts = self.Ts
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
        self.limited = applied != gamma_wanted
        return applied

    def recover(self) -> None:
        """Defined state after a fault: a finite T clamped into [T_l, T_u], powers 0.

        A non-finite T (which step() no longer lets in) becomes T_l: an empty tank, the one
        value that lends the controller nothing (module docstring: never refill).
        """
        T = self.T
        if not isfinite(T):
            T = self.T_l
        elif T < self.T_l:
            T = self.T_l
        elif T > self.T_u:
            T = self.T_u
        self.T = T
        self.power_in = self.power_out = 0.0
        self.limited = False
