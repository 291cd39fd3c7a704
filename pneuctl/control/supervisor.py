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

State and parameters are arrays (pneuctl/control/jit.py). The compiled machine returns a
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
from pneuctl.control.jit import block, slots, state_array


class State(enum.IntEnum):
    TRACKING = 0
    CONTACT = 1
    HOLD = 2
    REALIGN = 3
    FAULT = 9
    STOPPED = 10  # the last row of a recording: what the exit path wrote (the safe command)


STATE_NAMES = {s.value: s.name for s in State}

# state and parameter slots
STATE, Q_D, PUSH, Q_C, T0, Q_D_T0, ABOVE_SINCE, HAS_ABOVE, T_STATE, Q_FROM, PID_ON, PID_CHANGED = range(12)
NX = 12
CONTACT_THRESHOLD, CONTACT_TIME, EPSILON, FADE_RATE, HOLD_TIME, REALIGN_TIME = range(6)
NP = 6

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
    """Advance one cycle (the impedance set point is then x[Q_D]); returns the transition
    taken, 0 for none.

    A NaN or +-inf argument: state held, no PID switch, q_d held (module docstring).
    """
    x[PID_CHANGED] = 0.0
    # exact: a finite sum proves each term finite; all_finite only when it is not (finite.py)
    if not isfinite(t + q + tau_ext_hat + rho + q_d2) and not all_finite(t, q, tau_ext_hat, rho, q_d2):
        return 0
    st = x[STATE]
    if st == _TRACKING:
        x[Q_D] = q_d2
        if unified and abs(tau_ext_hat) > p[CONTACT_THRESHOLD]:
            if x[HAS_ABOVE] == 0.0:
                x[ABOVE_SINCE] = t
                x[HAS_ABOVE] = 1.0
            elif t - x[ABOVE_SINCE] >= p[CONTACT_TIME] - 1e-12:
                x[T0] = t
                x[Q_C] = q
                x[Q_D_T0] = x[Q_D]
                # the environment pushes back against the link: the controller pushes the other way
                x[PUSH] = -1.0 if tau_ext_hat > 0.0 else 1.0
                x[PID_ON] = 1.0
                x[PID_CHANGED] = 1.0
                x[HAS_ABOVE] = 0.0
                x[STATE] = _CONTACT
                x[T_STATE] = t
                return TO_CONTACT
        else:
            x[HAS_ABOVE] = 0.0
    elif st == _CONTACT:
        target = x[Q_C] + x[PUSH] * p[EPSILON]
        # ** 3.0, not ** 3: Python computes both with pow(), numba multiplies out an integer power
        f = (1.0 - math.exp(-p[FADE_RATE] * (t - x[T0]))) ** 3.0
        x[Q_D] = (target - x[Q_D_T0]) * f + x[Q_D_T0]
        if rho <= 0.0 or not unified:
            x[PID_ON] = 0.0
            x[PID_CHANGED] = 1.0
            x[STATE] = _HOLD
            x[T_STATE] = t
            return CONTACT_LOST if unified else MODE_IMPEDANCE
    elif st == _HOLD:
        if t - x[T_STATE] >= p[HOLD_TIME] - 1e-12:
            x[Q_FROM] = x[Q_D]
            x[STATE] = _REALIGN
            x[T_STATE] = t
            return HOLD_OVER
    elif st == _FAULT:
        pass  # q_d holds; the loop commands the safe state
    elif st == _REALIGN:
        s = smooth_step((t - x[T_STATE]) / p[REALIGN_TIME])
        x[Q_D] = x[Q_FROM] + (q_d2 - x[Q_FROM]) * s
        if s >= 1.0:
            x[HAS_ABOVE] = 0.0
            x[STATE] = _TRACKING
            x[T_STATE] = t
            return REALIGNED
    return 0


@block
def supervisor_fault(x, t):
    """Enter FAULT (the loop commands the safe state); the PID goes off."""
    if x[STATE] != _FAULT:
        x[PID_ON] = 0.0
        x[STATE] = _FAULT
        x[T_STATE] = t
        return FAULTED
    return 0


@block
def supervisor_resume(x, t, q):
    """Leave FAULT after a reset: q_d starts where the link is (or where q_d is, if q is
    not finite) and realigns with q_d2."""
    if isfinite(q):
        x[Q_D] = q
    x[Q_FROM] = x[Q_D]
    x[HAS_ABOVE] = 0.0
    x[STATE] = _REALIGN
    x[T_STATE] = t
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


@slots(("_state", "q_d", "push", "q_c", "t0", "q_d_t0", "_above", "_has_above", "_t_state", "_q_from",
        "pid_on", "pid_changed"), flags=("pid_on", "pid_changed", "_has_above"))
class Supervisor:
    def __init__(self, cfg: SupervisorConfig, x: np.ndarray | None = None, p: np.ndarray | None = None):
        self.cfg = cfg
        self.x = state_array(NX, x)
        self.p = state_array(NP, p)
        supervisor_params(self.p, cfg)
        self.x[PUSH] = -1.0  # direction the torque controller pushes (towards the contact)
        self.state = State.TRACKING
        self.transitions: list[tuple[float, str, str, str]] = []
        self.unified = cfg.mode == "unified"  # False: pure impedance, no contact recognition (see above)

    @property
    def _above_since(self) -> float | None:
        return float(self.x[ABOVE_SINCE]) if self.x[HAS_ABOVE] else None

    def record(self, t: float, old: State, code: int, tau_ext_hat: float, q: float, fault: str = "") -> None:
        """Note a transition taken by the compiled machine (code != 0); `state` follows it."""
        self.state = new = State(int(self.x[STATE]))
        self.transitions.append((t, old.name, new.name, cause(code, self.cfg, tau_ext_hat, q, fault)))

    def _call(self, fn, *args) -> int:
        self.x[STATE] = float(self.state)  # `state` may have been set by hand (final_step, tests)
        return int(fn(self.x, *args))

    def start(self, q_d2: float) -> None:
        self.x[Q_D] = q_d2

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
        return float(self.x[Q_D])
