"""The energy tank (17)-(22) in energy form, with the lower-bound key and power limiting.

Integrating T = x_t^2 / 2 directly (docs/design.md, "Traps in the paper", 4), (17)-(22) with
the Dirac structure reduce to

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

The state (T) is an array (pneuctl/control/layout.py); `T` reads and writes it. A step's
power_in, power_out and limited are plain attributes of the block on its own (in a cycle they
are the cycle's outputs, pneuctl/control/cycle.py).
"""

from __future__ import annotations

from math import isfinite

import numpy as np

from pneuctl.control.finite import all_finite
from pneuctl.control.jit import block
from pneuctl.control.layout import Slots, state_array


class X(Slots):
    """The tank's state."""

    T = "J", "tank energy"


class K(Slots):
    """The tank's parameters."""

    T_L = "J", "lower bound T_l: no energy is drawn below it"
    T_U = "J", "upper bound T_u: no energy is stored above it"
    TS = "s", "cycle time"



@block
def tank_step(x, p, dq, gamma_wanted, d_imp):
    """Apply one cycle; returns (Gamma the tank lets the controller apply, power in, power
    out, limited: less torque let through than asked).

    A NaN or +-inf argument: T held, powers 0, returns 0 (module docstring).
    """
    pw = dq * gamma_wanted  # power the torque controller would put into the link
    # exact: pw is NaN or +-inf when dq or gamma_wanted is (0 * inf is NaN), so pw + d_imp is
    # finite only if all three are; all_finite settles an overflow of finite inputs (finite.py)
    if not isfinite(pw + d_imp) and not all_finite(dq, gamma_wanted, d_imp):
        return 0.0, 0.0, 0.0, False
    Ts = p[K.TS]
    E = x[X.T]
    beta = 1.0 if E < p[K.T_U] else 0.0
    applied = gamma_wanted
    if pw < 0.0:  # gamma = 1: the controller brakes the link, the tank stores it
        p_in = beta * (d_imp * dq * dq - pw)
        p_out = 0.0
    else:  # gamma = 0: the controller injects energy, the tank pays
        p_in = beta * d_imp * dq * dq
        available = (E - p[K.T_L]) / Ts + p_in
        if pw > available:
            if available <= 0.0:
                applied = 0.0
                pw = 0.0
            else:
                applied = gamma_wanted * available / pw
                pw = available
        p_out = pw
    room = (p[K.T_U] - E) / Ts + p_out  # storing stops at T_u (beta), not past it
    if p_in > room:
        p_in = room if room > 0.0 else 0.0
    E += (p_in - p_out) * Ts
    if E < p[K.T_L]:  # rounding only: p_out was limited to keep T >= T_l
        E = p[K.T_L]
    x[X.T] = E
    return applied, p_in, p_out, applied != gamma_wanted


@block
def tank_recover(x, p):
    """Defined state after a fault: a finite T clamped into [T_l, T_u].

    A non-finite T (which tank_step no longer lets in) becomes T_l: an empty tank, the one
    value that lends the controller nothing (module docstring: never refill).
    """
    E = x[X.T]
    if not isfinite(E):
        E = p[K.T_L]
    elif E < p[K.T_L]:
        E = p[K.T_L]
    elif E > p[K.T_U]:
        E = p[K.T_U]
    x[X.T] = E


class EnergyTank:
    def __init__(self, initial: float, lower: float, upper: float, Ts: float,
                 x: np.ndarray | None = None, p: np.ndarray | None = None):
        self.T_l = lower
        self.T_u = upper
        self.Ts = Ts
        self.x = state_array(X, x)
        self.p = state_array(K, p)
        self.p[:] = (lower, upper, Ts)
        self.x[X.T] = initial
        self.power_in = 0.0  # W, this cycle
        self.power_out = 0.0
        self.limited = False  # this cycle the tank let through less torque than the controller asked

    @property
    def T(self) -> float:
        """The tank energy, J."""
        return float(self.x[X.T])

    @T.setter
    def T(self, value: float) -> None:
        self.x[X.T] = value

    def step(self, dq: float, gamma_wanted: float, d_imp: float) -> float:
        """Apply one cycle; returns the torque Gamma the tank lets the controller apply.

        A NaN or +-inf argument: T held, powers 0, returns 0 (module docstring).
        """
        applied, self.power_in, self.power_out, self.limited = tank_step(
            self.x, self.p, dq, gamma_wanted, d_imp)
        return float(applied)

    def recover(self) -> None:
        """Defined state after a fault: a finite T clamped into [T_l, T_u], powers 0."""
        tank_recover(self.x, self.p)
        self.power_in = self.power_out = 0.0
        self.limited = False
