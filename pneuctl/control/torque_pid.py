"""PID torque control (10)-(11) on the observed external torque.

Sign (docs/design.md, "Traps in the paper", 1): tau_ext and the desired contact torque
tau_d_f are torques acting *on* the joint. Pressing on a contact below the link makes
tau_ext > 0; to raise it, the motor must push further down. So with e = tau_d_f - tau_ext_hat (11), the commanded torque
is tau_d,trq = -(K_p e + K_d de/dt + K_i integral e): raising tau_d_f raises the contact force.

`enabled` is the paper's alpha of (10); enabling resets the integral (t_1 = t_0). The
integral does not wind up: it stops growing while the command it feeds is saturated in the
direction the error pushes (conditional integration), and is clamped to the torque range.
The derivative acts on the error through a first-order low-pass (an addition to the paper).
Through the observer the D path has a high-frequency loop gain of K_d K_O (1.2 with the
paper's numbers). With the plain sliding-mode force loop, whose closed loop peaked at
70-80 Hz (gain 2-5: pneuctl/control/force_control.py), that sustained an ~80 Hz oscillation without the filter and a
71 Hz limit cycle (10 mN m rms in the contact torque) with it at 10 ms. With the shipped force
loop (leak and spool models, pneuctl/control/force_control.py) the paper's unfiltered
derivative is stable too (residual 1.9 mN m rms, pressure noise through K_d); 20 ms is kept
for what it buys, measured in SIL at 2 and 5 Hz and on the steps: residual 0.9 mN m, 5 Hz
amplitude ratio 1.092 instead of 1.104 (10 ms) and 1.123 (none), step overshoot 11 mN m.

Reference filter (an addition to the paper, `reference_gain`): the observer reports
tau_ext through a first-order lag K_O / (s + K_O), so a PID that makes tau_ext_hat follow
tau_d_f makes the *true* contact torque lead it (17 deg at 2 Hz with K_O = 40). Passing
tau_d_f through the same lag (same exact discretisation, same one-cycle delay) before the
error makes the true torque follow tau_d_f instead. reference_gain = 0 disables it.

Non-finite inputs (pneuctl/control/finite.py): one NaN in the integral, the derivative
filter, the previous error or the reference filter would stay there for good (each feeds
itself back) and make every later command NaN. An update given a NaN or +-inf holds all of
them and commands 0 (`output` = 0): without a defined error there is no defined torque, and
0 asks the tank for nothing. `e` keeps the last defined error. `enable()` never stores a
non-finite value either (a reference start that is not finite becomes 0, the previous error
0). `reset()` is the defined state for leaving a fault: disabled, everything at its initial
value.
"""

from __future__ import annotations

import math
from math import isfinite

import numpy as np

from pneuctl.control.finite import all_finite
from pneuctl.control.jit import block
from pneuctl.control.layout import FLAG, Slots, state_array, views


class X(Slots):
    """The PID's state."""

    ENABLED = FLAG, "the PID acts (the paper's alpha of (10))"
    REF = "N m", "the reference the error is taken against (the filtered tau_d_f)"
    REF_NEXT = "N m", "the reference filter's next value"
    INTEGRAL = "N m s", "integral of the error"
    DE = "N m/s", "filtered derivative of the error"
    E_PREV = "N m", "the previous error"
    E = "N m", "this cycle's error (11)"
    OUTPUT = "N m", "this cycle's torque tau_trq (10)"


class K(Slots):
    """The PID's parameters."""

    KP = "", "proportional gain"
    KD = "s", "derivative gain"
    KI = "1/s", "integral gain"
    TS = "s", "cycle time"
    A_REF = "", "reference filter pole exp(-K_O Ts)"
    FILTER_REF = FLAG, "the reference is filtered"
    FF = "", "feed-forward gain of tau_d_f"
    LIMIT = "N m", "the integral's share is bounded by this torque"
    A_D = "", "derivative filter pole"



@block
def pid_reset(x):
    """Disabled, with reference filter, integral, derivative filter, errors and output at 0.

    The defined state for leaving a fault (and the initial one). Zero is a safe start for
    each: while disabled the output is 0 whatever the filters hold, and pid_enable sets the
    integral, derivative, reference and previous error afresh before they act.
    """
    x[X.ENABLED] = 0.0
    x[X.REF] = 0.0  # the reference the error is taken against (filtered tau_d_f)
    x[X.REF_NEXT] = 0.0
    x[X.INTEGRAL] = 0.0  # integral of e, N m s
    x[X.DE] = 0.0
    x[X.E_PREV] = 0.0
    x[X.E] = 0.0
    x[X.OUTPUT] = 0.0


@block
def pid_enable(x, p, tau_ext_hat, tau_d_f):
    """Switch on (alpha = 1) and reset the integral: t_1 = now.

    The filtered reference starts at the current estimate, so it moves from there to
    tau_d_f with the observer's time constant instead of stepping.
    """
    x[X.ENABLED] = 1.0
    x[X.INTEGRAL] = 0.0
    x[X.DE] = 0.0
    ref = tau_ext_hat if p[K.FILTER_REF] != 0.0 else tau_d_f
    e_prev = ref - tau_ext_hat
    if not isfinite(e_prev):  # a NaN here would never leave e_prev (module docstring)
        ref = ref if isfinite(ref) else 0.0
        e_prev = 0.0
    x[X.REF] = ref
    x[X.REF_NEXT] = ref
    x[X.E_PREV] = e_prev


@block
def pid_disable(x):
    x[X.ENABLED] = 0.0
    x[X.OUTPUT] = 0.0


@block
def pid_update(x, p, tau_d_f, tau_ext_hat, saturated):
    """One cycle. `saturated`: +1/-1 if last cycle's joint command hit +/-tau_max, else 0.

    A NaN or +-inf argument: all state held, returns 0 (module docstring).
    """
    # exact: a finite sum proves each term finite; all_finite only when it is not (finite.py)
    if not isfinite(tau_d_f + tau_ext_hat + saturated) and not all_finite(tau_d_f, tau_ext_hat, saturated):
        x[X.OUTPUT] = 0.0
        return 0.0
    if p[K.FILTER_REF] != 0.0:
        x[X.REF] = x[X.REF_NEXT]  # like the observer: this cycle sees last cycle's input
        x[X.REF_NEXT] = p[K.A_REF] * x[X.REF_NEXT] + (1.0 - p[K.A_REF]) * tau_d_f
    else:
        x[X.REF] = tau_d_f
    e = x[X.REF] - tau_ext_hat
    x[X.E] = e
    if x[X.ENABLED] == 0.0:
        x[X.E_PREV] = e
        x[X.OUTPUT] = 0.0
        return 0.0
    Ts = p[K.TS]
    raw = (e - x[X.E_PREV]) / Ts
    x[X.E_PREV] = e
    x[X.DE] = p[K.A_D] * x[X.DE] + (1.0 - p[K.A_D]) * raw
    # output = -(...): a positive e drives the output negative; don't integrate further
    # into a saturation that already holds the command at its limit
    if not ((saturated < 0 and e > 0.0) or (saturated > 0 and e < 0.0)):
        integral = x[X.INTEGRAL] + e * Ts
        ki = p[K.KI]
        lim = p[K.LIMIT] / ki if ki > 0 else 0.0
        if integral > lim:
            integral = lim
        elif integral < -lim:
            integral = -lim
        x[X.INTEGRAL] = integral
    out = -(p[K.KP] * e + p[K.KD] * x[X.DE] + p[K.KI] * x[X.INTEGRAL] + p[K.FF] * tau_d_f)
    x[X.OUTPUT] = out
    return out


@views(X, private=("ENABLED", "REF_NEXT"))
class TorquePID:
    def __init__(self, kp: float, kd: float, ki: float, Ts: float, derivative_filter: float, limit: float,
                 reference_gain: float = 0.0, feedforward: float = 0.0,
                 x: np.ndarray | None = None, p: np.ndarray | None = None):
        self.kp, self.kd, self.ki, self.Ts = kp, kd, ki, Ts
        self.limit = limit
        self.x = state_array(X, x)
        self.p = state_array(K, p)
        p = self.p
        p[K.KP], p[K.KD], p[K.KI], p[K.TS], p[K.LIMIT], p[K.FF] = kp, kd, ki, Ts, limit, feedforward
        p[K.A_REF] = math.exp(-reference_gain * Ts) if reference_gain > 0 else 0.0
        p[K.FILTER_REF] = 1.0 if reference_gain > 0 else 0.0
        p[K.A_D] = math.exp(-Ts / derivative_filter) if derivative_filter > 0 else 0.0
        self.reset()

    def reset(self) -> None:
        pid_reset(self.x)
        self.enabled = False

    def enable(self, tau_ext_hat: float, tau_d_f: float) -> None:
        pid_enable(self.x, self.p, tau_ext_hat, tau_d_f)
        self.enabled = True

    def disable(self) -> None:
        pid_disable(self.x)
        self.enabled = False

    def update(self, tau_d_f: float, tau_ext_hat: float, saturated: float) -> float:
        """One cycle. `saturated`: +1/-1 if last cycle's joint command hit +/-tau_max, else 0.

        A NaN or +-inf argument: all state held, returns 0 (module docstring).
        """
        return float(pid_update(self.x, self.p, tau_d_f, tau_ext_hat, saturated))
