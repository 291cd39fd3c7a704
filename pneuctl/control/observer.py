"""Generalized momentum observer (12), with the standard sign.

As printed, (12) converges to -tau_ext (docs/design.md, "Traps in the paper", 1). The
standard observer

    r = K_O (p - p0 - integral(tau_m - g(q) + r) dt),   p = J_c q_dot

obeys dr/dt = K_O (tau_ext - r): a first-order filter of the true external torque with
bandwidth K_O, without measuring acceleration.

Exact discretisation: with tau_ext and u = tau_m - g(q) held over a cycle (zero-order hold),
p_{k+1} - p_k = Ts (u_k + tau_ext) and the exact step of dr/dt = K_O (tau_ext - r) is
r_{k+1} = a r_k + (1 - a) ((p_{k+1} - p_k) / Ts - u_k), a = exp(-K_O Ts). With c = (1 - a) / Ts
(= K_O to first order) and xi = c p - r: xi_{k+1} = a xi_k + (1 - a)(u_k + c p_k), r_k = c p_k - xi_k.
(Using K_O for c, i.e. holding p over the cycle, over-reads momentum changes, and so the
inertial torque J_c q'', by K_O Ts / (1 - a) - 1 = 0.8 % at Ts = 0.4 ms.)

Non-finite inputs (pneuctl/control/finite.py): xi feeds itself back, so one NaN would stay
in the estimate for good. An update given a NaN or +-inf holds xi and returns the last
finite estimate, not 0: the estimate is a low-pass of a torque that did not jump because a
sensor hiccuped, and 0 would read to the supervisor as the contact vanishing (it would
restart its contact timer, or see a torque step) and to the PID as an error step. Holding
makes a refused cycle exactly a skipped one. reset() with a non-finite q_dot has no momentum
to start from, so the next accepted update starts the observer (as at power-up).

State and parameters are arrays (pneuctl/control/layout.py); the class calls the same functions.
"""

from __future__ import annotations

import math
from math import isfinite

import numpy as np

from pneuctl.control.finite import all_finite
from pneuctl.control.jit import block
from pneuctl.control.layout import FLAG, Slots, state_array, views


class X(Slots):
    """The observer's state."""

    XI = "N m", "filter state: the low-passed tau_m - g + C J_c q_dot"
    TAU_EXT = "N m", "estimate of the external torque (12)"
    STARTED = FLAG, "XI holds the momentum of a sample"


class K(Slots):
    """The observer's parameters."""

    J_C = "kg m2", "link inertia about the joint"
    A = "", "filter pole exp(-K_O Ts)"
    C = "1/s", "momentum gain (1 - a) / Ts"



@block
def observer_reset(x, p, dq):
    """Start with tau_ext_hat = 0 at the current momentum (q_dot not finite: at the next update's)."""
    x[X.TAU_EXT] = 0.0
    if isfinite(dq):
        x[X.XI] = p[K.C] * p[K.J_C] * dq
        x[X.STARTED] = 1.0
    else:
        x[X.XI] = 0.0
        x[X.STARTED] = 0.0


@block
def observe(x, p, dq, tau_m, g):
    """One cycle: returns tau_ext_hat (N m, the torque acting on the joint).

    A NaN or +-inf argument: state held, returns the last estimate (module docstring).
    """
    Kp = p[K.C] * p[K.J_C] * dq
    u = tau_m - g + Kp
    # exact: u is linear in all three inputs with nonzero coefficients, so it is finite only
    # if they are (NaN and inf never come back through + and *); all_finite settles an
    # overflow of finite inputs (finite.py)
    if not isfinite(u) and not all_finite(dq, tau_m, g):
        return x[X.TAU_EXT]
    if x[X.STARTED] == 0.0:
        observer_reset(x, p, dq)
    a = p[K.A]
    tau_ext = Kp - x[X.XI]
    x[X.TAU_EXT] = tau_ext
    x[X.XI] = a * x[X.XI] + (1.0 - a) * u
    return tau_ext


def observer_params(p: np.ndarray, J_c: float, gain: float, Ts: float) -> None:
    p[K.J_C] = J_c
    p[K.A] = math.exp(-gain * Ts)
    # momentum gain (1 - a) / Ts (= K_O to first order): exact for inputs held over a
    # cycle, where K_O itself would over-read momentum changes by K_O Ts / (1 - a) - 1
    p[K.C] = (1.0 - p[K.A]) / Ts


@views(X, private=("STARTED",))
class MomentumObserver:
    def __init__(self, J_c: float, gain: float, Ts: float,
                 x: np.ndarray | None = None, p: np.ndarray | None = None):
        self.J_c = J_c
        self.K = gain
        self.x = state_array(X, x)
        self.p = state_array(K, p)
        observer_params(self.p, J_c, gain, Ts)

    def reset(self, dq: float) -> None:
        observer_reset(self.x, self.p, dq)

    def update(self, dq: float, tau_m: float, g: float) -> float:
        return float(observe(self.x, self.p, dq, tau_m, g))
