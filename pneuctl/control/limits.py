"""The joint's limits: the one place that says what a set point may be before the joint gets it.

Derived once from the config (the controller's model of the joint, the allocation's
pretension, the loop period and the `limits:` section) and used by every path that sets a
value: the config's `setpoints` and `controller.impedance`, scenario trajectories, torque
profiles and commands, and the operator interface. `pneuctl check-config` prints them.

    angle      soft limits [q_min, q_max]: `limits.angle_margin` inside the angle where the
               end stops engage ((L/2 - end_stop.margin) / r), so a set point never drives
               the link into an end stop; the watchdog's soft-limit cause latches a fault
               when the measured angle leaves them
    speed      a trajectory's peak speed (a quintic move: 15/8 of its mean speed) at most
               `limits.max_speed`
    torque     |tau_d_f| (offset plus sine amplitude) at most tau_max = 2 r min(F_max - F_P,
               F_P - F_min), what the allocation can produce around the pretension
    stiffness  at most J_c (2 pi f_max)^2: the impedance's natural frequency stays below
               `limits.max_impedance_frequency`, well under the pneumatic force loop's
               bandwidth (its resonance is at 70-80 Hz); beyond it the link rings (1e6 N m/rad
               gave a +-0.4 rad limit cycle)
    damping    a damping ratio at most `limits.max_damping_ratio`; an absolute damping at most
               d_max = 0.5 J_c / Ts, so the damping's velocity feedback moves the link less
               than half its velocity per cycle (explicit velocity feedback at the cycle time
               goes unstable at d Ts / J_c = 2; the velocity filter's lag halves that)

Comparisons at a limit are exact for the limit as shown. The derived limits are rounded
inward to what is shown (angles to 1 mrad, stiffness and damping to 3 significant digits),
so the number a person reads is the limit; tau_max stays the physical value and a value
within 1e-9 (relative) of it is accepted and clamped, so `set torque 0.522` is accepted
when tau_max is 0.52199999... (r (F_max - F_min) in floating point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import Field

from hal.model.params import ModelParams, Strict

SLACK = 1e-9  # relative: a value this close to a limit is the limit (see the module docstring)


class LimitsConfig(Strict):
    angle_margin: float = Field(0.1, ge=0, le=0.5, description="soft angle limits lie this far inside the "
                                "angle where the end stops engage, rad")
    max_speed: float = Field(8.0, gt=0, le=100.0, description="highest peak speed of a trajectory, rad/s "
                             "(the valves cannot vent a chamber much faster: at 6.75 rad/s peak a 1.8 rad swing "
                             "already reaches the watchdog's pressure limit with the datasheet valve)")
    max_impedance_frequency: float = Field(15.0, gt=0, le=50.0, description="highest natural frequency "
                                           "sqrt(k_imp / J_c) / 2 pi of the impedance, Hz (the force loop's "
                                           "resonance is at 70-80 Hz)")
    max_damping_ratio: float = Field(2.0, gt=0, le=10.0, description="highest damping ratio of the impedance")
    max_torque_frequency: float = Field(20.0, gt=0, le=60.0, description="highest frequency of a desired-torque "
                                        "sine, Hz (the paper tracks up to 8 Hz; the force loop resonates at "
                                        "70-80 Hz)")


class LimitError(ValueError):
    """A value outside the joint's limits: one line naming the field, the value and the range."""


@dataclass(frozen=True)
class JointLimits:
    q_min: float
    q_max: float
    max_speed: float
    tau_max: float
    k_max: float
    d_max: float
    zeta_max: float
    J_c: float
    f_max: float
    Ts: float
    f_torque_max: float = 20.0

    @classmethod
    def from_params(cls, P: ModelParams, cfg: LimitsConfig, period: float,
                    pretension: float | None = None) -> JointLimits:
        F_P = pretension if pretension is not None else 0.5 * (P.F_min + P.F_max)
        q_stop = P.q_stop  # where the end stops engage
        q_soft = max(0.0, math.floor((q_stop - cfg.angle_margin) * 1000.0) / 1000.0)  # 1 mrad, inward
        w = 2.0 * math.pi * cfg.max_impedance_frequency
        return cls(q_min=-q_soft, q_max=q_soft, max_speed=cfg.max_speed,
                   tau_max=2.0 * P.r * min(P.F_max - F_P, F_P - P.F_min),
                   k_max=_floor3(P.J_c * w * w), d_max=_floor3(0.5 * P.J_c / period),
                   zeta_max=cfg.max_damping_ratio, J_c=P.J_c, f_max=cfg.max_impedance_frequency, Ts=period,
                   f_torque_max=cfg.max_torque_frequency)

    @classmethod
    def from_config(cls, cfg) -> JointLimits:
        """From a validated root Config: the controller's model of the joint."""
        return cls.from_params(cfg.controller_model, cfg.limits, cfg.loop.period, cfg.controller.allocation.pretension)

    # --- checks: each returns the value to use (clamped to the limit when within SLACK) ---------
    def angle(self, field: str, q: float) -> float:
        return _within(field, q, self.q_min, self.q_max, "rad", "the soft angle limits")

    def torque(self, field: str, tau: float) -> float:
        return _within(field, tau, -self.tau_max, self.tau_max, "N m", "+-tau_max")

    def torque_sine(self, field: str, offset: float, amplitude: float, frequency: float) -> None:
        """tau_d_f = offset + amplitude sin(2 pi frequency t): amplitude >= 0, frequency in
        (0, max_torque_frequency], and |offset| + amplitude at most tau_max."""
        if amplitude - amplitude != 0.0 or amplitude < 0.0:
            raise LimitError(f"{field} amplitude: must be >= 0 N m (got {_num(amplitude)})")
        if frequency - frequency != 0.0 or frequency <= 0.0 or frequency > self.f_torque_max * (1.0 + SLACK):
            raise LimitError(f"{field} frequency: must be in (0, {self.f_torque_max:g}] Hz, "
                             f"limits.max_torque_frequency (got {_num(frequency)})")
        peak = abs(offset) + amplitude
        if peak > self.tau_max * (1.0 + SLACK):
            raise LimitError(f"{field}: |offset| + amplitude must be in [0, {self.tau_max:.6g}] N m, +-tau_max "
                             f"(got |{_num(offset)}| + {_num(amplitude)} = {_num(peak)})")

    def stiffness(self, field: str, k: float) -> float:
        if k - k != 0.0 or k < 0.0 or k > self.k_max * (1.0 + SLACK):
            raise LimitError(f"{field}: must be in [0, {self.k_max:g}] N m/rad (got {k:g}): above it the "
                             f"impedance's natural frequency sqrt(k / J_c) / 2 pi passes limits.max_impedance_"
                             f"frequency = {self.f_max:g} Hz (J_c = {self.J_c:.3g} kg m2)")
        return min(k, self.k_max)

    def damping(self, field: str, d: float) -> float:
        if d - d != 0.0 or d < 0.0 or d > self.d_max * (1.0 + SLACK):
            raise LimitError(f"{field}: must be in [0, {self.d_max:g}] N m s/rad (got {d:g}): above it the "
                             f"damping moves the link by more than half its velocity per cycle "
                             f"(d Ts / J_c > 0.5, Ts = {self.Ts * 1e3:g} ms, J_c = {self.J_c:.3g} kg m2)")
        return min(d, self.d_max)

    def damping_ratio(self, field: str, zeta: float, k: float) -> float:
        if zeta - zeta != 0.0 or zeta < 0.0 or zeta > self.zeta_max * (1.0 + SLACK):
            raise LimitError(f"{field}: must be in [0, {self.zeta_max:g}] (got {zeta:g}; limits.max_damping_ratio)")
        zeta = min(zeta, self.zeta_max)
        self.damping(field + " (as damping)", 2.0 * zeta * math.sqrt(k * self.J_c))
        return zeta

    def move(self, field: str, q0: float, q1: float, duration: float) -> None:
        """A quintic move from q0 to q1 in `duration`: its end inside the soft limits and its
        peak speed (15/8 of the mean) at most max_speed."""
        self.angle(field, q1)
        peak = 1.875 * abs(q1 - q0) / duration
        if peak > self.max_speed * (1.0 + SLACK):
            raise LimitError(f"{field}: the move from {q0:.4g} to {q1:.4g} rad in {duration:g} s peaks at "
                             f"{peak:.3g} rad/s = 15/8 x {abs(q1 - q0):.4g} rad / {duration:g} s, above "
                             f"limits.max_speed = {self.max_speed:g} rad/s (take at least "
                             f"{1.875 * abs(q1 - q0) / self.max_speed:.3g} s)")

    def lines(self) -> list[str]:
        """For `pneuctl check-config`."""
        return [f"limits      angle [{self.q_min:g}, {self.q_max:g}] rad ({math.degrees(self.q_max):.1f} deg), "
                f"speed <= {self.max_speed:g} rad/s, |tau_d_f| <= {self.tau_max:.6g} N m",
                f"            stiffness <= {self.k_max:g} N m/rad ({self.f_max:g} Hz on J_c), damping <= "
                f"{self.d_max:g} N m s/rad, damping ratio <= {self.zeta_max:g}"]


def _floor3(x: float) -> float:
    """x rounded down to 3 significant digits (a limit shown as it is)."""
    if x <= 0.0 or not math.isfinite(x):
        return x
    e = math.floor(math.log10(x)) - 2
    m = math.floor(x / 10.0 ** e)
    return round(m * 10.0 ** e, -e) if e < 0 else float(m * 10 ** e)


def _within(field: str, v: float, lo: float, hi: float, unit: str, what: str) -> float:
    tol = SLACK * max(abs(lo), abs(hi))
    if v - v != 0.0 or v < lo - tol or v > hi + tol:
        raise LimitError(f"{field}: must be in [{lo:.6g}, {hi:.6g}] {unit}, {what} (got {_num(v)})")
    return min(max(v, lo), hi)


def _num(v: float) -> str:
    return f"{v:g}"
