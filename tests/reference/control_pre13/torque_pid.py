"""PID torque control (10)-(11) on the observed external torque.

Sign (DESIGN.md 4.1): tau_ext and the desired contact torque tau_d_f are torques acting
*on* the joint. Pressing on a contact below the link makes tau_ext > 0; to raise it, the
motor must push further down. So with e = tau_d_f - tau_ext_hat (11), the commanded torque
is tau_d,trq = -(K_p e + K_d de/dt + K_i integral e): raising tau_d_f raises the contact force.

`enabled` is the paper's alpha of (10); enabling resets the integral (t_1 = t_0). The
integral does not wind up: it stops growing while the command it feeds is saturated in the
direction the error pushes (conditional integration), and is clamped to the torque range.
The derivative acts on the error through a first-order low-pass (an addition to the paper).
Through the observer the D path has a high-frequency loop gain of K_d K_O (1.2 with the
paper's numbers). With the plain sliding-mode force loop, whose closed loop peaked at
70-80 Hz (gain 2-5, issue 9), that sustained an ~80 Hz oscillation without the filter and a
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

from tests.reference.control_pre13.finite import all_finite


class TorquePID:
    def __init__(self, kp: float, kd: float, ki: float, Ts: float, derivative_filter: float, limit: float,
                 reference_gain: float = 0.0, feedforward: float = 0.0):
        self.kp, self.kd, self.ki, self.Ts = kp, kd, ki, Ts
        self.a_ref = math.exp(-reference_gain * Ts) if reference_gain > 0 else 0.0
        self.filter_ref = reference_gain > 0
        self.ff = feedforward
        self.limit = limit
        self.a_d = math.exp(-Ts / derivative_filter) if derivative_filter > 0 else 0.0
        self.reset()

    def reset(self) -> None:
        """Disabled, with reference filter, integral, derivative filter, errors and output at 0.

        The defined state for leaving a fault (and the initial one). Zero is a safe start for
        each: while disabled the output is 0 whatever the filters hold, and enable() sets the
        integral, derivative, reference and previous error afresh before they act.
        """
        self.enabled = False
        self.ref = 0.0  # the reference the error is taken against (filtered tau_d_f)
        self._ref_next = 0.0
        self.integral = 0.0  # integral of e, N m s
        self.de = 0.0
        self.e_prev = 0.0
        self.e = 0.0
        self.output = 0.0

    def enable(self, tau_ext_hat: float, tau_d_f: float) -> None:
        """Switch on (alpha = 1) and reset the integral: t_1 = now.

        The filtered reference starts at the current estimate, so it moves from there to
        tau_d_f with the observer's time constant instead of stepping.
        """
        self.enabled = True
        self.integral = 0.0
        self.de = 0.0
        ref = tau_ext_hat if self.filter_ref else tau_d_f
        e_prev = ref - tau_ext_hat
        if not isfinite(e_prev):  # a NaN here would never leave e_prev (module docstring)
            ref = ref if isfinite(ref) else 0.0
            e_prev = 0.0
        self.ref = self._ref_next = ref
        self.e_prev = e_prev

    def disable(self) -> None:
        self.enabled = False
        self.output = 0.0

    def update(self, tau_d_f: float, tau_ext_hat: float, saturated: int) -> float:
        """One cycle. `saturated`: +1/-1 if last cycle's joint command hit +/-tau_max, else 0.

        A NaN or +-inf argument: all state held, returns 0 (module docstring).
        """
        # exact: a finite sum proves each term finite; all_finite only when it is not (finite.py)
        if not isfinite(tau_d_f + tau_ext_hat + saturated) and not all_finite(tau_d_f, tau_ext_hat, saturated):
            self.output = 0.0
            return 0.0
        if self.filter_ref:
            self.ref = self._ref_next  # like the observer: this cycle sees last cycle's input
            self._ref_next = self.a_ref * self._ref_next + (1.0 - self.a_ref) * tau_d_f
        else:
            self.ref = tau_d_f
        e = self.ref - tau_ext_hat
        self.e = e
        if not self.enabled:
            self.e_prev = e
            self.output = 0.0
            return 0.0
        raw = (e - self.e_prev) / self.Ts
        self.e_prev = e
        self.de = self.a_d * self.de + (1.0 - self.a_d) * raw
        # output = -(...): a positive e drives the output negative; don't integrate further
        # into a saturation that already holds the command at its limit
        if not ((saturated < 0 and e > 0.0) or (saturated > 0 and e < 0.0)):
            self.integral += e * self.Ts
            lim = self.limit / self.ki if self.ki > 0 else 0.0
            if self.integral > lim:
                self.integral = lim
            elif self.integral < -lim:
                self.integral = -lim
        self.output = -(self.kp * e + self.kd * self.de + self.ki * self.integral + self.ff * tau_d_f)
        return self.output
