"""Per-cylinder sliding-mode force control (DESIGN.md section 6, Richer & Hurmuzlu part II).

With the shared physical model (own parameter copy), the tension rate of one cylinder is

    dF/dt = g_sigma(P, x) * a + f(P, x, x_dot)

a = effective orifice area c_f A of the opened paths, sigma = +1 (rod side from supply, bore
side to exhaust: tension rises) or -1 (the reverse), f = alpha (A1 P1 dV1/V1 - A2 P2 dV2/V2)
the drift from piston motion, and g_sigma > 0 the tension rate per unit area from (3)-(4).

Surface S = F - F_d. Demand v = dF_d/dt - f - lambda S - K sat(S / Phi). The direction is
sigma = sign(v), the area |v| / g_sigma, mapped through the valve's inverse area curve to a
spool position and a voltage around the centre. Phi is the boundary layer against chattering.

Two additions to the plain law (issue 9), both from the shared model, both switchable, both
on by default:

- `leak_model`: the area curve is inverted for all four paths of the spool (hal.model.valve.
  spool_for_rate), the closing paths' centre leak included. The opening-path-only inverse
  leaves a dead zone of +-leak cfA_max around the centre and, just outside it, a real gain
  1.3 times the modelled one (the closing path's leak shuts over leak_overlap of travel):
  a small-signal gain that depends on the amplitude.
- `spool_model`: a Smith predictor for the spool lag. The controller runs the valve's own
  second-order spool model (same frequency and damping as its parameter copy of the plant,
  exact zero-order-hold step) on the commands it sends, and acts on S_p = S + e_p, where e_p
  is the tension an instantaneous spool would already have delivered and the real one has
  not: for x'' = w^2 (c - x) - 2 zeta w x' from rest, integral (c - x) dt = (2 zeta / w) x +
  x' / w^2 exactly, so e_p = (2 zeta / w) (rate(x + x' / (2 zeta w)) - rate(0)) with the
  valve's net rate at this cycle's pressures (exact where the rate curve is linear). A
  function of the model's state, not an integral of rate differences: an earlier version
  integrated rate(c) - rate(x) and drifted by 2-4 N, because the rates' pressure dependence
  correlates with the commands. The loop seen by S_p has no spool lag, so the tension
  follows it through the spool's own well-damped lag; `reference_lead` aims F_d ahead by
  that lag's equivalent delay. The integral action stays on the measured S.

Measured on a locked joint (both cylinders, differential sine on F_d, the shipped noise):
without them the closed force loop F_t / F_d peaks at 70-80 Hz with a gain of 4.7 at 0.05 N
amplitude, 2.8 at 0.2 N and 1.8 at 1 N. The peak comes from the spool lag (43 deg at 50 Hz)
acting on the feedforward dF_d/dt and the surface gain, and the amplitude dependence from the
centre leak. In contact the torque PID's derivative closes a second loop around it through
the observer (gain 0.3 at 71 Hz), which sustained a 71 Hz limit cycle (docs/design.md).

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
from hal.model.valve import path_area, path_opening, spool_for_rate, spool_voltage
from tests.reference.control_pre13.finite import all_finite

_psi = psi.py_func
_opening = path_opening.py_func
_voltage = spool_voltage.py_func
_path_area = path_area.py_func


def _net_rate(x: float, g_plus: float, g_minus: float, P: ModelParams) -> float:
    """hal.model.valve.net_rate in Python. Not net_rate.py_func: its body calls the *compiled*
    path_area, and every such call from Python pays numba's conversion of ModelParams
    (~3 us); four calls per cycle made the whole control cycle 4x slower. A test pins this
    to net_rate on a grid."""
    return _path_area(x, P) * g_plus - _path_area(-x, P) * g_minus
_spool_for_rate = spool_for_rate.py_func


def spool_step_matrices(w: float, zeta: float, Ts: float) -> tuple[tuple[float, ...], ...]:
    """Exact zero-order-hold step of x'' = w^2 (x_c - x) - 2 zeta w x'.

    State (x, x'), input x_c held over the step: returns the rows (Phi | Gamma) of
    z_{k+1} = Phi z_k + Gamma x_c, from the matrix exponential of the augmented 3 x 3 system
    (Taylor series after scaling by 2^-8, then squaring: w Ts = 0.25 for the shipped valve,
    so 20 terms are exact to rounding).
    """
    import numpy as np

    M = np.zeros((3, 3))
    M[0, 1] = 1.0
    M[1, 0], M[1, 1], M[1, 2] = -w * w, -2.0 * zeta * w, w * w
    A = M * Ts / 256.0
    E = np.eye(3)
    term = np.eye(3)
    for n in range(1, 21):
        term = term @ A / n
        E = E + term
    for _ in range(8):
        E = E @ E
    return tuple(tuple(float(v) for v in row) for row in E[:2])


class SlidingModeForceController:
    def __init__(self, P: ModelParams, Ts: float, surface_gain: float, switching_gain: float,
                 boundary_layer: float, rate_filter: float, integral_gain: float = 0.0,
                 leak_model: bool = False, spool_model: bool = False, reference_lead: bool = False):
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
        self.leak_model = leak_model
        self.spool_model = spool_model
        self._spool_step = spool_step_matrices(P.w_spool, P.z_spool, Ts)
        self._lag = 2.0 * P.z_spool / P.w_spool  # the spool's equivalent delay, s
        self._v_to_x = 1.0 / (2.0 * P.z_spool * P.w_spool)
        self.xs_model = 0.0  # the spool model's position and rate (spool_model)
        self.vs_model = 0.0
        self.e_pred = 0.0  # tension an instantaneous spool would have delivered and the real one has not, N
        # the tension follows the predictor's loop through the spool lag, ~ a delay of 2 zeta / w
        # at low frequency, plus half a cycle of the zero-order hold: aim that far ahead
        self.lead = (2.0 * P.z_spool / P.w_spool + 0.5 * Ts) if (reference_lead and spool_model) else 0.0

    @classmethod
    def from_config(cls, P: ModelParams, Ts: float, fc) -> SlidingModeForceController:
        """From a ForceControlConfig (pneuctl.control.config)."""
        return cls(P, Ts, fc.surface_gain, fc.switching_gain, fc.boundary_layer, fc.rate_filter,
                   fc.integral_gain, fc.leak_model, fc.spool_model, fc.reference_lead)

    def reset(self) -> None:
        """Every piece of state defined: no F_d history, filters and integral 0, spool centred."""
        self.Fd_prev = None
        self.dFd = 0.0
        self.S = 0.0
        self.x_spool = 0.0
        self.S_int = 0.0
        self.xs_model = 0.0
        self.vs_model = 0.0
        self.e_pred = 0.0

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
        kf = self.k_flow
        modelled = self.leak_model or self.spool_model
        if modelled:
            # both directions' gains: the closing paths' leak acts against the opening ones
            g_plus, g_minus = self.gains(p_b, p_r, V_b, V_r)
            if self.spool_model:
                ahead = self.xs_model + self.vs_model * self._v_to_x
                self.e_pred = self._lag * (_net_rate(ahead, g_plus, g_minus, P) - _net_rate(0.0, g_plus, g_minus, P))
                S = S + self.e_pred - self.lead * self.dFd
        sat = S / self.Phi
        if sat > 1.0:
            sat = 1.0
        elif sat < -1.0:
            sat = -1.0
        # integrate only while the valve is not saturated in the direction the error drives it
        # (the valve at full opening cannot do more: integrating then only winds up); on the
        # measured error, never the predicted one, so no steady error can stay
        Sm = self.S
        if self.ki > 0.0 and not ((Sm < 0.0 and self.x_spool >= 1.0) or (Sm > 0.0 and self.x_spool <= -1.0)):
            self.S_int += Sm * self.Ts
            lim = self.S_int_max / self.ki if self.ki > 0 else 0.0
            self.S_int = min(max(self.S_int, -lim), lim)
        v = self.dFd - f - self.lam * S - self.K * sat - self.ki * self.S_int
        if modelled:
            if self.leak_model:
                x = _spool_for_rate(v, g_plus, g_minus, P)
            else:
                x = self._opening_only(v, g_plus, g_minus)
            self.x_spool = x
            if self.spool_model:
                (a0, a1, a3), (b0, b1, b3) = self._spool_step
                xs, vs = self.xs_model, self.vs_model
                self.xs_model = a0 * xs + a1 * vs + a3 * x
                self.vs_model = b0 * xs + b1 * vs + b3 * x
            return _voltage(x, P)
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

    def gains(self, p_b: float, p_r: float, V_b: float, V_r: float) -> tuple[float, float]:
        """(g_plus, g_minus): tension rate per unit effective area, N/(s m^2), of the paths a
        positive spool opens (supply -> rod side, bore side -> exhaust) and of those a
        negative one opens, from (3)-(4) at these pressures and volumes (both > 0)."""
        P = self.P
        kf = self.k_flow
        return (kf * (P.A2 * P.alpha_in * P.P_sup * _psi(min(p_r / P.P_sup, 1.0), P) / V_r
                      + P.A1 * P.alpha_out * p_b * _psi(min(P.P_atm / p_b, 1.0), P) / V_b),
                kf * (P.A1 * P.alpha_in * P.P_sup * _psi(min(p_b / P.P_sup, 1.0), P) / V_b
                      + P.A2 * P.alpha_out * p_r * _psi(min(P.P_atm / p_r, 1.0), P) / V_r))

    def _opening_only(self, v: float, g_plus: float, g_minus: float) -> float:
        """The plain law's inverse (opening paths only), for spool_model without leak_model."""
        if v >= 0.0:
            return 1.0 if g_plus <= 0.0 else _opening(v / g_plus, self.P)
        return -1.0 if g_minus <= 0.0 else -_opening(-v / g_minus, self.P)
