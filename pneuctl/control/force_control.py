"""Per-cylinder sliding-mode force control (Richer & Hurmuzlu, part II;
docs/design.md, "The sliding-mode force controller").

With the shared physical model (own parameter copy), the tension rate of one cylinder is

    dF/dt = g_sigma(P, x) * a + f(P, x, x_dot)

a = effective orifice area c_f A of the opened paths, sigma = +1 (rod side from supply, bore
side to exhaust: tension rises) or -1 (the reverse), f = alpha (A1 P1 dV1/V1 - A2 P2 dV2/V2)
the drift from piston motion, and g_sigma > 0 the tension rate per unit area from (3)-(4).

Surface S = F - F_d. Demand v = dF_d/dt - f - lambda S - K sat(S / Phi). The direction is
sigma = sign(v), the area |v| / g_sigma, mapped through the valve's inverse area curve to a
spool position and a voltage around the centre. Phi is the boundary layer against chattering.

Two additions to the plain law, both from the shared model, both switchable, both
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
acting on the feedforward dF_d/dt and the surface gain, and the amplitude dependence from
the centre leak. In contact the torque PID's derivative closes a second loop around it
through the observer (gain 0.3 at 71 Hz), which sustained a 71 Hz limit cycle
(docs/design.md, "Control chain", force control).

Non-finite inputs (pneuctl/control/finite.py): the rate filter dFd, the integral S_int and
F_d's previous value feed themselves back, and x_spool gates the next cycle's integration,
so one NaN would stay. An update given a NaN or +-inf holds all of them and returns the
valve's centre voltage u_center: the closed valve holds both chambers' gas (but for its
small leak), so the tension stays near where it is, the one command that needs no
measurement to be safe. reset() (leaving a fault) defines every piece of state, S and
x_spool included: during the fault the valves got the safe command, not this controller's,
so a spool position remembered from before it would gate the first integration wrongly.

State and parameters are arrays (pneuctl/control/layout.py): `force_control` is compiled into
the cycle with the model equations it shares with the plant inlined (hal.model.gas,
hal.model.valve: lowered there without the plant's fast math, so the cycle computes what
their Python form computes); the class calls the same function in Python (`.py_func`,
pneuctl/control/jit.py `model_block`). From Python the shared equations run compiled, with
numba's conversion of ModelParams per call: fine for a block tested alone, and no cycle
pays it (the cycle's Python paths call only `reset`).
"""

from __future__ import annotations

import math
from math import isfinite

import numpy as np

from hal.model.gas import psi
from hal.model.params import ModelParams
from hal.model.valve import net_rate, path_opening, spool_for_rate, spool_voltage
from pneuctl.control.finite import all_finite
from pneuctl.control.jit import model_block
from pneuctl.control.layout import FLAG, Slots, state_array, views


class X(Slots):
    """One cylinder's force controller state."""

    FD_PREV = "N", "the previous desired tension"
    HAS_FD = FLAG, "FD_PREV holds a tension"
    DFD = "N/s", "filtered rate of the desired tension"
    S = "N", "sliding surface S = F - F_d"
    X_SPOOL = "", "the spool position asked for, -1 .. 1"
    S_INT = "N s", "integral of S"
    XS = "", "the spool model's position (Smith predictor)"
    VS = "1/s", "the spool model's velocity"
    E_PRED = "N", "the predicted tension error the spool's lag will add"


class K(Slots):
    """One cylinder's force controller parameters."""

    TS = "s", "cycle time"
    LAM = "1/s", "surface gain lambda"
    K = "N/s", "switching gain"
    PHI = "N", "boundary layer"
    A_F = "", "rate filter pole"
    K_FLOW = "", "R T / sqrt(T) of the flow (3), (4)"
    KI = "1/s", "integral gain"
    S_INT_MAX = "N/s", "bound of the integral's demand"
    LEAK_MODEL = FLAG, "the inverse models the closed paths' leak"
    SPOOL_MODEL = FLAG, "the Smith predictor models the spool's lag"
    A0 = "", "spool step matrix: position from position"
    A1 = "s", "spool step matrix: position from velocity"
    A3 = "", "spool step matrix: position from the command"
    B0 = "1/s", "spool step matrix: velocity from position"
    B1 = "", "spool step matrix: velocity from velocity"
    B3 = "1/s", "spool step matrix: velocity from the command"
    LAG = "s", "the spool's equivalent delay 2 zeta / w"
    V_TO_X = "s", "spool velocity to position lead 1 / (2 zeta w)"
    LEAD = "s", "how far ahead the reference is aimed"



def spool_step_matrices(w: float, zeta: float, Ts: float) -> tuple[tuple[float, ...], ...]:
    """Exact zero-order-hold step of x'' = w^2 (x_c - x) - 2 zeta w x'.

    State (x, x'), input x_c held over the step: returns the rows (Phi | Gamma) of
    z_{k+1} = Phi z_k + Gamma x_c, from the matrix exponential of the augmented 3 x 3 system
    (Taylor series after scaling by 2^-8, then squaring: w Ts = 0.25 for the shipped valve,
    so 20 terms are exact to rounding).
    """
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


def force_control_params(p: np.ndarray, P: ModelParams, Ts: float, surface_gain: float, switching_gain: float,
                         boundary_layer: float, rate_filter: float, integral_gain: float, leak_model: bool,
                         spool_model: bool, reference_lead: bool) -> None:
    p[K.TS], p[K.LAM], p[K.K], p[K.PHI], p[K.KI] = Ts, surface_gain, switching_gain, boundary_layer, integral_gain
    p[K.A_F] = math.exp(-Ts / rate_filter) if rate_filter > 0 else 0.0
    p[K.K_FLOW] = P.R * P.T * P.inv_sqrt_T  # R T / sqrt(T): (3) times (4)
    p[K.S_INT_MAX] = 2.0 * boundary_layer / Ts  # bound: the integral alone never asks more than ~2 Phi per cycle
    p[K.LEAK_MODEL] = 1.0 if leak_model else 0.0
    p[K.SPOOL_MODEL] = 1.0 if spool_model else 0.0
    (p[K.A0], p[K.A1], p[K.A3]), (p[K.B0], p[K.B1], p[K.B3]) = spool_step_matrices(P.w_spool, P.z_spool, Ts)
    p[K.LAG] = 2.0 * P.z_spool / P.w_spool  # the spool's equivalent delay, s
    p[K.V_TO_X] = 1.0 / (2.0 * P.z_spool * P.w_spool)
    # the tension follows the predictor's loop through the spool lag, ~ a delay of 2 zeta / w
    # at low frequency, plus half a cycle of the zero-order hold: aim that far ahead
    p[K.LEAD] = (2.0 * P.z_spool / P.w_spool + 0.5 * Ts) if (reference_lead and spool_model) else 0.0


@model_block
def force_control_reset(x):
    """Every piece of state defined: no F_d history, filters and integral 0, spool centred."""
    x[:] = 0.0


@model_block
def gains(P, kf, p_b, p_r, V_b, V_r):
    """(g_plus, g_minus): tension rate per unit effective area, N/(s m^2), of the paths a
    positive spool opens (supply -> rod side, bore side -> exhaust) and of those a
    negative one opens, from (3)-(4) at these pressures and volumes (both > 0)."""
    return (kf * (P.A2 * P.alpha_in * P.P_sup * psi(min(p_r / P.P_sup, 1.0), P) / V_r
                  + P.A1 * P.alpha_out * p_b * psi(min(P.P_atm / p_b, 1.0), P) / V_b),
            kf * (P.A1 * P.alpha_in * P.P_sup * psi(min(p_b / P.P_sup, 1.0), P) / V_b
                  + P.A2 * P.alpha_out * p_r * psi(min(P.P_atm / p_r, 1.0), P) / V_r))


@model_block
def opening_only(v, g_plus, g_minus, P):
    """The plain law's inverse (opening paths only), for spool_model without leak_model."""
    if v >= 0.0:
        return 1.0 if g_plus <= 0.0 else path_opening(v / g_plus, P)
    return -1.0 if g_minus <= 0.0 else -path_opening(-v / g_minus, P)


@model_block
def force_control(x, p, P, F_d, p_b, p_r, x_p, dx_p):
    """Valve voltage for this cylinder to make its tension follow F_d.

    A NaN or +-inf argument: state held, returns u_center, the closed valve (module docstring).
    """
    # exact: a finite sum proves each term finite; all_finite only when it is not (finite.py)
    if not isfinite(F_d + p_b + p_r + x_p + dx_p) and not all_finite(F_d, p_b, p_r, x_p, dx_p):
        return P.u_center
    Ts = p[K.TS]
    if x[X.HAS_FD] == 0.0:
        x[X.FD_PREV] = F_d
        x[X.HAS_FD] = 1.0
    a_f = p[K.A_F]
    dFd = a_f * x[X.DFD] + (1.0 - a_f) * (F_d - x[X.FD_PREV]) / Ts
    x[X.DFD] = dFd
    x[X.FD_PREV] = F_d
    # a dead sensor reads 0 Pa; keep the arithmetic finite (the watchdog judges the sensor)
    if p_b < 1.0e3:
        p_b = 1.0e3
    if p_r < 1.0e3:
        p_r = 1.0e3
    V_b = P.V0 + P.A1 * (0.5 * P.L + x_p)
    V_r = P.V0 + P.A2 * (0.5 * P.L - x_p)
    F = -p_b * P.A1 + p_r * P.A2 + P.P_atm * P.Ar
    f = P.alpha * (P.A1 * p_b * P.A1 * dx_p / V_b + P.A2 * p_r * P.A2 * dx_p / V_r)
    Sm = F - F_d
    x[X.S] = Sm
    S_ = Sm
    kf = p[K.K_FLOW]
    leak_model = p[K.LEAK_MODEL] != 0.0
    spool_model = p[K.SPOOL_MODEL] != 0.0
    modelled = leak_model or spool_model
    g_plus = g_minus = 0.0
    if modelled:
        # both directions' gains: the closing paths' leak acts against the opening ones
        g_plus, g_minus = gains(P, kf, p_b, p_r, V_b, V_r)
        if spool_model:
            ahead = x[X.XS] + x[X.VS] * p[K.V_TO_X]
            e_pred = p[K.LAG] * (net_rate(ahead, g_plus, g_minus, P) - net_rate(0.0, g_plus, g_minus, P))
            x[X.E_PRED] = e_pred
            S_ = S_ + e_pred - p[K.LEAD] * dFd
    sat = S_ / p[K.PHI]
    if sat > 1.0:
        sat = 1.0
    elif sat < -1.0:
        sat = -1.0
    # integrate only while the valve is not saturated in the direction the error drives it
    # (the valve at full opening cannot do more: integrating then only winds up); on the
    # measured error, never the predicted one, so no steady error can stay
    ki = p[K.KI]
    if ki > 0.0 and not ((Sm < 0.0 and x[X.X_SPOOL] >= 1.0) or (Sm > 0.0 and x[X.X_SPOOL] <= -1.0)):
        S_int = x[X.S_INT] + Sm * Ts
        lim = p[K.S_INT_MAX] / ki if ki > 0 else 0.0
        x[X.S_INT] = min(max(S_int, -lim), lim)
    v = dFd - f - p[K.LAM] * S_ - p[K.K] * sat - ki * x[X.S_INT]
    if modelled:
        if leak_model:
            xs = spool_for_rate(v, g_plus, g_minus, P)
        else:
            xs = opening_only(v, g_plus, g_minus, P)
        x[X.X_SPOOL] = xs
        if spool_model:
            xm, vm = x[X.XS], x[X.VS]
            x[X.XS] = p[K.A0] * xm + p[K.A1] * vm + p[K.A3] * xs
            x[X.VS] = p[K.B0] * xm + p[K.B1] * vm + p[K.B3] * xs
        return spool_voltage(xs, P)
    if v >= 0.0:  # sigma = +1: fill the rod side, vent the bore side
        g = kf * (P.A2 * P.alpha_in * P.P_sup * psi(min(p_r / P.P_sup, 1.0), P) / V_r
                  + P.A1 * P.alpha_out * p_b * psi(min(P.P_atm / p_b, 1.0), P) / V_b)
        sign = 1.0
    else:  # sigma = -1: fill the bore side, vent the rod side
        g = kf * (P.A1 * P.alpha_in * P.P_sup * psi(min(p_b / P.P_sup, 1.0), P) / V_b
                  + P.A2 * P.alpha_out * p_r * psi(min(P.P_atm / p_r, 1.0), P) / V_r)
        sign = -1.0
        v = -v
    s = 1.0 if g <= 0.0 else path_opening(v / g, P)
    x[X.X_SPOOL] = sign * s
    return spool_voltage(sign * s, P)


@views(X, private=("FD_PREV", "HAS_FD"))
class SlidingModeForceController:
    def __init__(self, P: ModelParams, Ts: float, surface_gain: float, switching_gain: float,
                 boundary_layer: float, rate_filter: float, integral_gain: float = 0.0,
                 leak_model: bool = False, spool_model: bool = False, reference_lead: bool = False,
                 x: np.ndarray | None = None, p: np.ndarray | None = None):
        self.P = P
        self.Ts = Ts
        self.leak_model = leak_model
        self.spool_model = spool_model
        self.x = state_array(X, x)
        self.p = state_array(K, p)
        force_control_params(self.p, P, Ts, surface_gain, switching_gain, boundary_layer, rate_filter,
                             integral_gain, leak_model, spool_model, reference_lead)
        self.x[:] = 0.0

    @classmethod
    def from_config(cls, P: ModelParams, Ts: float, fc, x: np.ndarray | None = None,
                    p: np.ndarray | None = None) -> SlidingModeForceController:
        """From a ForceControlConfig (pneuctl.control.config)."""
        return cls(P, Ts, fc.surface_gain, fc.switching_gain, fc.boundary_layer, fc.rate_filter,
                   fc.integral_gain, fc.leak_model, fc.spool_model, fc.reference_lead, x, p)

    @property
    def Fd_prev(self) -> float | None:
        return float(self.x[X.FD_PREV]) if self.x[X.HAS_FD] else None

    def reset(self) -> None:
        """Every piece of state defined: no F_d history, filters and integral 0, spool centred."""
        force_control_reset.py_func(self.x)

    def update(self, F_d: float, p_b: float, p_r: float, x_p: float, dx_p: float) -> float:
        """Valve voltage for this cylinder to make its tension follow F_d.

        A NaN or +-inf argument: state held, returns u_center, the closed valve (module docstring).
        """
        return float(force_control.py_func(self.x, self.p, self.P, F_d, p_b, p_r, x_p, dx_p))

    def gains(self, p_b: float, p_r: float, V_b: float, V_r: float) -> tuple[float, float]:
        """(g_plus, g_minus) of `gains` at these pressures and volumes."""
        gp, gm = gains.py_func(self.P, float(self.p[K.K_FLOW]), p_b, p_r, V_b, V_r)
        return float(gp), float(gm)
