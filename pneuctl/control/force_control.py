"""Per-cylinder sliding-mode force control (DESIGN.md section 6, Richer & Hurmuzlu part II).

With the shared physical model (own parameter copy), the tension rate of one cylinder is

    dF/dt = g_sigma(P, x) * a + f(P, x, x_dot)

a = effective orifice area c_f A of the opened paths, sigma = +1 (rod side from supply, bore
side to exhaust: tension rises) or -1 (the reverse), f = alpha (A1 P1 dV1/V1 - A2 P2 dV2/V2)
the drift from piston motion, and g_sigma > 0 the tension rate per unit area from (3)-(4).

Surface S = F - F_d. Demand v = dF_d/dt - f - lambda S - K sat(S / Phi). The direction is
sigma = sign(v), the area |v| / g_sigma, mapped through the valve's inverse area curve to a
spool position and a voltage around the centre. lambda must stay well below the spool
bandwidth (the spool lag is not in the model); Phi is the boundary layer against chattering.

Non-finite inputs (pneuctl/control/finite.py): the rate filter dFd, the integral S_int and
F_d's previous value feed themselves back, and x_spool gates the next cycle's integration,
so one NaN would stay. An update given a NaN or +-inf holds all of them and returns the
valve's centre voltage u_center: the closed valve holds both chambers' gas (but for its
small leak), so the tension stays near where it is, the one command that needs no
measurement to be safe. reset() (leaving a fault) defines every piece of state, S and
x_spool included: during the fault the valves got the safe command, not this controller's,
so a spool position remembered from before it would gate the first integration wrongly.
"""

from __future__ import annotations

import math
from math import isfinite

from hal.model.gas import psi
from hal.model.params import ModelParams
from hal.model.valve import path_opening, spool_voltage
from pneuctl.control.finite import all_finite

_psi = psi.py_func
_opening = path_opening.py_func
_voltage = spool_voltage.py_func


class SlidingModeForceController:
    def __init__(self, P: ModelParams, Ts: float, surface_gain: float, switching_gain: float,
                 boundary_layer: float, rate_filter: float, integral_gain: float = 0.0):
        self.P = P
        self.Ts = Ts
        self.lam = surface_gain
        self.K = switching_gain
        self.Phi = boundary_layer
        self.a_f = math.exp(-Ts / rate_filter) if rate_filter > 0 else 0.0
        self.k_flow = P.R * P.T * P.inv_sqrt_T  # R T / sqrt(T): (3) times (4)
        self.Fd_prev = None
        self.dFd = 0.0
        self.S = 0.0
        self.x_spool = 0.0
        self.ki = integral_gain
        self.S_int = 0.0
        self.S_int_max = 2.0 * boundary_layer / Ts  # bound: the integral alone never asks more than ~2 Phi per cycle

    def reset(self) -> None:
        """Every piece of state defined: no F_d history, filters and integral 0, spool centred."""
        self.Fd_prev = None
        self.dFd = 0.0
        self.S = 0.0
        self.x_spool = 0.0
        self.S_int = 0.0

    def update(self, F_d: float, p_b: float, p_r: float, x_p: float, dx_p: float) -> float:
        """Valve voltage for this cylinder to make its tension follow F_d.

        A NaN or +-inf argument: state held, returns u_center, the closed valve (module docstring).
        """
        P = self.P
        # exact: a finite sum proves each term finite; all_finite only when it is not (finite.py)
        if not isfinite(F_d + p_b + p_r + x_p + dx_p) and not all_finite(F_d, p_b, p_r, x_p, dx_p):
            return P.u_center
        if self.Fd_prev is None:
            self.Fd_prev = F_d
        self.dFd = self.a_f * self.dFd + (1.0 - self.a_f) * (F_d - self.Fd_prev) / self.Ts
        self.Fd_prev = F_d
        # a dead sensor reads 0 Pa; keep the arithmetic finite (the watchdog judges the sensor)
        if p_b < 1.0e3:
            p_b = 1.0e3
        if p_r < 1.0e3:
            p_r = 1.0e3
        V_b = P.V0 + P.A1 * (0.5 * P.L + x_p)
        V_r = P.V0 + P.A2 * (0.5 * P.L - x_p)
        F = -p_b * P.A1 + p_r * P.A2 + P.P_atm * P.Ar
        f = P.alpha * (P.A1 * p_b * P.A1 * dx_p / V_b + P.A2 * p_r * P.A2 * dx_p / V_r)
        S = F - F_d
        self.S = S
        sat = S / self.Phi
        if sat > 1.0:
            sat = 1.0
        elif sat < -1.0:
            sat = -1.0
        # integrate only while the valve is not saturated in the direction the error drives it
        # (the valve at full opening cannot do more: integrating then only winds up)
        if self.ki > 0.0 and not ((S < 0.0 and self.x_spool >= 1.0) or (S > 0.0 and self.x_spool <= -1.0)):
            self.S_int += S * self.Ts
            lim = self.S_int_max / self.ki if self.ki > 0 else 0.0
            self.S_int = min(max(self.S_int, -lim), lim)
        v = self.dFd - f - self.lam * S - self.K * sat - self.ki * self.S_int
        kf = self.k_flow
        if v >= 0.0:  # sigma = +1: fill the rod side, vent the bore side
            g = kf * (P.A2 * P.alpha_in * P.P_sup * _psi(min(p_r / P.P_sup, 1.0), P) / V_r
                      + P.A1 * P.alpha_out * p_b * _psi(min(P.P_atm / p_b, 1.0), P) / V_b)
            sign = 1.0
        else:  # sigma = -1: fill the bore side, vent the rod side
            g = kf * (P.A1 * P.alpha_in * P.P_sup * _psi(min(p_b / P.P_sup, 1.0), P) / V_b
                      + P.A2 * P.alpha_out * p_r * _psi(min(P.P_atm / p_r, 1.0), P) / V_r)
            sign = -1.0
            v = -v
        s = 1.0 if g <= 0.0 else _opening(v / g, P)
        self.x_spool = sign * s
        return _voltage(self.x_spool, P)
