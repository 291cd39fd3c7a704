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

State and parameters are arrays (pneuctl/control/layout.py). The compiled machine returns a
transition code; the cause text is formatted in Python (`cause`), only when a transition
happens. `state`, `unified` and `transitions` are plain attributes of the class: the
telemetry reads `state` every cycle, and the operator's `mode` command sets `unified`.
"""

from __future__ import annotations

import enum
import math
from math import isfinite

import numpy as np

from pneuctl.control.config import SupervisorConfig
from pneuctl.control.finite import all_finite
from pneuctl.control.jit import block
from pneuctl.control.layout import FLAG, Slots, state_array, views


class State(enum.IntEnum):
    TRACKING = 0
    CONTACT = 1
    HOLD = 2
    REALIGN = 3
    FAULT = 9
    STOPPED = 10  # the last row of a recording: what the exit path wrote (the safe command)


STATE_NAMES = {s.value: s.name for s in State}

# state and parameter slots


class X(Slots):
    """The supervisor's state."""

    STATE = "", "the State, as a float"
    Q_D = "rad", "impedance set point q_d"
    PUSH = "", "direction the torque controller pushes: -1 or +1"
    Q_C = "rad", "angle at which the contact was recognised"
    T0 = "s", "time the contact was recognised"
    Q_D_T0 = "rad", "q_d when the contact was recognised (the fade (26)-(27) starts there)"
    ABOVE_SINCE = "s", "since when |tau_ext_hat| is above the threshold"
    HAS_ABOVE = FLAG, "ABOVE_SINCE holds a time"
    T_STATE = "s", "time the current state was entered"
    Q_FROM = "rad", "q_d at the start of a realignment"
    PID_ON = FLAG, "the state wants the PID on"
    PID_CHANGED = FLAG, "this cycle switched the PID"


class K(Slots):
    """The supervisor's parameters."""

    CONTACT_THRESHOLD = "N m", "|tau_ext_hat| above this is a contact"
    CONTACT_TIME = "s", "for this long (Delta_t)"
    EPSILON = "rad", "q_d settles this far past q_c"
    FADE_RATE = "1/s", "rate of the fade of q_d (27)"
    HOLD_TIME = "s", "HOLD lasts this long"
    REALIGN_TIME = "s", "REALIGN lasts this long"


# transitions (the supervisor's return value; 0: none)
TO_CONTACT, CONTACT_LOST, MODE_IMPEDANCE, HOLD_OVER, REALIGNED, FAULTED, FAULT_RESET = range(1, 8)
_TRACKING, _CONTACT, _HOLD, _REALIGN, _FAULT = (float(State.TRACKING), float(State.CONTACT), float(State.HOLD),
                                                float(State.REALIGN), float(State.FAULT))


@block
def smooth_step(x):
    """0 -> 1 over x in [0, 1] with zero slope at both ends (quintic), clamped outside."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


@block
def supervise(x, p, t, q, tau_ext_hat, rho, q_d2, unified):
    """Advance one cycle (the impedance set point is then x[X.Q_D]); returns the transition
    taken, 0 for none.

    A NaN or +-inf argument: state held, no PID switch, q_d held (module docstring).
    """
    x[X.PID_CHANGED] = 0.0
    # exact: a finite sum proves each term finite; all_finite only when it is not (finite.py)
    if not isfinite(t + q + tau_ext_hat + rho + q_d2) and not all_finite(t, q, tau_ext_hat, rho, q_d2):
        return 0
    st = x[X.STATE]
    if st == _TRACKING:
        x[X.Q_D] = q_d2
        if unified and abs(tau_ext_hat) > p[K.CONTACT_THRESHOLD]:
            if x[X.HAS_ABOVE] == 0.0:
                x[X.ABOVE_SINCE] = t
                x[X.HAS_ABOVE] = 1.0
            elif t - x[X.ABOVE_SINCE] >= p[K.CONTACT_TIME] - 1e-12:
                x[X.T0] = t
                x[X.Q_C] = q
                x[X.Q_D_T0] = x[X.Q_D]
                # the environment pushes back against the link: the controller pushes the other way
                x[X.PUSH] = -1.0 if tau_ext_hat > 0.0 else 1.0
                x[X.PID_ON] = 1.0
                x[X.PID_CHANGED] = 1.0
                x[X.HAS_ABOVE] = 0.0
                x[X.STATE] = _CONTACT
                x[X.T_STATE] = t
                return TO_CONTACT
        else:
            x[X.HAS_ABOVE] = 0.0
    elif st == _CONTACT:
        target = x[X.Q_C] + x[X.PUSH] * p[K.EPSILON]
        # ** 3.0, not ** 3: Python computes both with pow(), numba multiplies out an integer power
        f = (1.0 - math.exp(-p[K.FADE_RATE] * (t - x[X.T0]))) ** 3.0
        x[X.Q_D] = (target - x[X.Q_D_T0]) * f + x[X.Q_D_T0]
        if rho <= 0.0 or not unified:
            x[X.PID_ON] = 0.0
            x[X.PID_CHANGED] = 1.0
            x[X.STATE] = _HOLD
            x[X.T_STATE] = t
            return CONTACT_LOST if unified else MODE_IMPEDANCE
    elif st == _HOLD:
        if t - x[X.T_STATE] >= p[K.HOLD_TIME] - 1e-12:
            x[X.Q_FROM] = x[X.Q_D]
            x[X.STATE] = _REALIGN
            x[X.T_STATE] = t
            return HOLD_OVER
    elif st == _FAULT:
        pass  # q_d holds; the loop commands the safe state
    elif st == _REALIGN:
        s = smooth_step((t - x[X.T_STATE]) / p[K.REALIGN_TIME])
        x[X.Q_D] = x[X.Q_FROM] + (q_d2 - x[X.Q_FROM]) * s
        if s >= 1.0:
            x[X.HAS_ABOVE] = 0.0
            x[X.STATE] = _TRACKING
            x[X.T_STATE] = t
            return REALIGNED
    return 0


@block
def supervisor_fault(x, t):
    """Enter FAULT (the loop commands the safe state); the PID goes off."""
    if x[X.STATE] != _FAULT:
        x[X.PID_ON] = 0.0
        x[X.STATE] = _FAULT
        x[X.T_STATE] = t
        return FAULTED
    return 0


@block
def supervisor_resume(x, t, q):
    """Leave FAULT after a reset: q_d starts where the link is (or where q_d is, if q is
    not finite) and realigns with q_d2."""
    if isfinite(q):
        x[X.Q_D] = q
    x[X.Q_FROM] = x[X.Q_D]
    x[X.HAS_ABOVE] = 0.0
    x[X.STATE] = _REALIGN
    x[X.T_STATE] = t
    return FAULT_RESET


def cause(code: int, c: SupervisorConfig, tau_ext_hat: float, q: float, fault: str = "") -> str:
    """The text of a transition, from the values of the cycle that took it."""
    if code == TO_CONTACT:
        return (f"contact: |tau_ext_hat| {abs(tau_ext_hat):.3f} > {c.contact_threshold:g} N m for "
                f"{c.contact_time:g} s at q_c {q:.4f} rad")
    if code == CONTACT_LOST:
        return f"contact loss: rho reached 0 at q {q:.4f} rad"
    if code == MODE_IMPEDANCE:
        return "mode impedance: torque control off, q_d held"
    if code == HOLD_OVER:
        return f"hold of {c.hold_time:g} s over"
    if code == REALIGNED:
        return "q_d realigned with q_d2"
    if code == FAULT_RESET:
        return "fault reset: realigning q_d with q_d2 from the current angle"
    return fault


def supervisor_params(p: np.ndarray, c: SupervisorConfig) -> None:
    p[:] = (c.contact_threshold, c.contact_time, c.epsilon, c.fade_rate, c.hold_time, c.realign_time)


@views(X, private=("STATE", "ABOVE_SINCE", "HAS_ABOVE", "T_STATE", "Q_FROM"))
class Supervisor:
    def __init__(self, cfg: SupervisorConfig, x: np.ndarray | None = None, p: np.ndarray | None = None):
        self.cfg = cfg
        self.x = state_array(X, x)
        self.p = state_array(K, p)
        supervisor_params(self.p, cfg)
        self.x[X.PUSH] = -1.0  # direction the torque controller pushes (towards the contact)
        self.state = State.TRACKING
        self.transitions: list[tuple[float, str, str, str]] = []
        self.unified = cfg.mode == "unified"  # False: pure impedance, no contact recognition (see above)

    @property
    def _above_since(self) -> float | None:
        return float(self.x[X.ABOVE_SINCE]) if self.x[X.HAS_ABOVE] else None

    def record(self, t: float, old: State, code: int, tau_ext_hat: float, q: float, fault: str = "",
               new: State | None = None) -> None:
        """Note a transition taken by the compiled machine (code != 0); `state` follows it (to
        `new`, else the state the machine is in)."""
        self.state = new = new if new is not None else State(int(self.x[X.STATE]))
        self.transitions.append((t, old.name, new.name, cause(code, self.cfg, tau_ext_hat, q, fault)))

    def _call(self, fn, *args) -> int:
        self.x[X.STATE] = float(self.state)  # `state` may have been set by hand (final_step, tests)
        return int(fn(self.x, *args))

    def start(self, q_d2: float) -> None:
        self.x[X.Q_D] = q_d2

    def fault(self, t: float, cause: str) -> None:
        """Enter FAULT (the loop commands the safe state); the PID goes off."""
        old = self.state
        if self._call(supervisor_fault, t):
            self.record(t, old, FAULTED, 0.0, 0.0, cause)

    def resume(self, t: float, q: float) -> None:
        """Leave FAULT after a reset: q_d starts where the link is (or where q_d is, if q is
        not finite) and realigns with q_d2."""
        old = self.state
        self.record(t, old, self._call(supervisor_resume, t, q), 0.0, q)

    def update(self, t: float, q: float, tau_ext_hat: float, rho: float, q_d2: float) -> float:
        """Advance one cycle; returns the impedance set point q_d.

        A NaN or +-inf argument: state held, no PID switch, returns the held q_d (module docstring).
        """
        old = self.state
        code = self._call(supervise, self.p, t, q, tau_ext_hat, rho, q_d2, self.unified)
        if code:
            self.record(t, old, code, tau_ext_hat, q)
        return float(self.x[X.Q_D])
