"""The supervisor state machine of Fig. 10: contact recognition, torque control, contact loss.

    TRACKING --|tau_ext_hat| > threshold for Delta_t--> CONTACT   (PID on, integral reset,
                                                                   q_d faded to q_c - eps (26)-(27))
    CONTACT  --rho reached 0-->                         HOLD      (PID off, q_d held)
    HOLD     --hold_time elapsed-->                     REALIGN   (q_d smoothly back to q_d2)
    REALIGN  --realign_time elapsed-->                  TRACKING

In `impedance` mode (`unified = False`, the operator's `mode impedance`) no contact is
recognised: TRACKING stays TRACKING and the PID stays off; switched in CONTACT, the
supervisor leaves the contact as after a loss (HOLD, PID off, then REALIGN), so the state
machine's own path turns the torque controller off.

Time is the loop's k * Ts, passed in. Every transition is recorded with its time and cause
in `transitions` (the loop drains it into the event log; nothing is logged from here).

Non-finite inputs (pneuctl/control/finite.py): `abs(NaN) > threshold` is False, so a NaN
tau_ext_hat used to restart the contact timer as if the torque had dipped, a NaN q taken at
contact became q_c and the set point, and a NaN q_d2 became q_d. An update given a NaN or
+-inf holds every piece of state (state, timers, q_d, q_c, push), changes no PID switch
(`pid_changed` = False) and returns the q_d it held: a sample that means nothing is no
evidence for or against a contact. Time-based transitions compare k * Ts with stored start
times, so a refused cycle is exactly a skipped one. resume() with a non-finite q realigns
from the q_d it holds instead.
"""

from __future__ import annotations

import enum
import math
from math import isfinite

from tests.reference.control_pre13.config import SupervisorConfig
from tests.reference.control_pre13.finite import all_finite


class State(enum.IntEnum):
    TRACKING = 0
    CONTACT = 1
    HOLD = 2
    REALIGN = 3
    FAULT = 9
    STOPPED = 10  # the last row of a recording: what the exit path wrote (the safe command)


STATE_NAMES = {s.value: s.name for s in State}


def smooth_step(x: float) -> float:
    """0 -> 1 over x in [0, 1] with zero slope at both ends (quintic), clamped outside."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


class Supervisor:
    def __init__(self, cfg: SupervisorConfig):
        self.cfg = cfg
        self.state = State.TRACKING
        self.q_d = 0.0
        self.push = -1.0  # direction the torque controller pushes (towards the contact)
        self.q_c = 0.0
        self.t0 = 0.0
        self.q_d_t0 = 0.0
        self._above_since: float | None = None
        self._t_state = 0.0
        self._q_from = 0.0
        self.transitions: list[tuple[float, str, str, str]] = []
        self.pid_on = False
        self.pid_changed = False  # True in the cycle the PID must be enabled (integral reset) or disabled
        self.unified = cfg.mode == "unified"  # False: pure impedance, no contact recognition (see above)

    def _go(self, t: float, new: State, cause: str) -> None:
        self.transitions.append((t, self.state.name, new.name, cause))
        self.state = new
        self._t_state = t

    def start(self, q_d2: float) -> None:
        self.q_d = q_d2

    def fault(self, t: float, cause: str) -> None:
        """Enter FAULT (the loop commands the safe state); the PID goes off."""
        if self.state is not State.FAULT:
            self.pid_on = False
            self._go(t, State.FAULT, cause)

    def resume(self, t: float, q: float) -> None:
        """Leave FAULT after a reset: q_d starts where the link is (or where q_d is, if q is
        not finite) and realigns with q_d2."""
        if isfinite(q):
            self.q_d = q
        self._q_from = self.q_d
        self._above_since = None
        self._go(t, State.REALIGN, "fault reset: realigning q_d with q_d2 from the current angle")

    def update(self, t: float, q: float, tau_ext_hat: float, rho: float, q_d2: float) -> float:
        """Advance one cycle; returns the impedance set point q_d.

        A NaN or +-inf argument: state held, no PID switch, returns the held q_d (module docstring).
        """
        self.pid_changed = False
        # exact: a finite sum proves each term finite; all_finite only when it is not (finite.py)
        if not isfinite(t + q + tau_ext_hat + rho + q_d2) and not all_finite(t, q, tau_ext_hat, rho, q_d2):
            return self.q_d
        c = self.cfg
        st = self.state
        if st is State.TRACKING:
            self.q_d = q_d2
            if self.unified and abs(tau_ext_hat) > c.contact_threshold:
                if self._above_since is None:
                    self._above_since = t
                elif t - self._above_since >= c.contact_time - 1e-12:
                    self.t0 = t
                    self.q_c = q
                    self.q_d_t0 = self.q_d
                    # the environment pushes back against the link: the controller pushes the other way
                    self.push = -1.0 if tau_ext_hat > 0.0 else 1.0
                    self.pid_on = True
                    self.pid_changed = True
                    self._above_since = None
                    self._go(t, State.CONTACT, f"contact: |tau_ext_hat| {abs(tau_ext_hat):.3f} > "
                             f"{c.contact_threshold:g} N m for {c.contact_time:g} s at q_c {q:.4f} rad")
            else:
                self._above_since = None
        elif st is State.CONTACT:
            target = self.q_c + self.push * c.epsilon
            f = (1.0 - math.exp(-c.fade_rate * (t - self.t0))) ** 3
            self.q_d = (target - self.q_d_t0) * f + self.q_d_t0
            if rho <= 0.0 or not self.unified:
                self.pid_on = False
                self.pid_changed = True
                self._go(t, State.HOLD, f"contact loss: rho reached 0 at q {q:.4f} rad" if self.unified
                         else "mode impedance: torque control off, q_d held")
        elif st is State.HOLD:
            if t - self._t_state >= c.hold_time - 1e-12:
                self._q_from = self.q_d
                self._go(t, State.REALIGN, f"hold of {c.hold_time:g} s over")
        elif st is State.FAULT:
            pass  # q_d holds; the loop commands the safe state
        elif st is State.REALIGN:
            s = smooth_step((t - self._t_state) / c.realign_time)
            self.q_d = self._q_from + (q_d2 - self._q_from) * s
            if s >= 1.0:
                self._above_since = None
                self._go(t, State.TRACKING, "q_d realigned with q_d2")
        return self.q_d
