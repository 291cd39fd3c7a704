"""Every watchdog cause, declared once: its code, the text a person reads, and what clears it.

The watchdog's compiled step (pneuctl/runtime/watchdog.py, pneuctl/runtime/plausibility.py)
returns a cause as its code (`Cause.X.value`: numba reads the member as a constant) and
leaves the values the text quotes in the record's cause values (`CV`: the channel, the
reading, the count ...). Python turns a code into its one-line text, only when there is
one: `text(code, cv, ctx)`. Each text starts with the cause's name for the detectors (so
the event log says which one fired) and reads as it always has for the others.

A latched cause clears by the watchdog's one rule: a `reset`, accepted only while the cause
is absent, clears the latch once no cause has been seen for `watchdog.clear_cycles` cycles
in a row and the driver agrees (`clear_fault`). `clears` says, per cause, what "absent"
means, for a person at the bench.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import Any

from hal.contract import CHANNEL_BIT

PRESSURES = ("p11", "p12", "p21", "p22")
ENCODERS = ("x1", "x2")
N_VALUES = 4  # the values a cause's text quotes (the record's CV)

Text = Callable[[Any, Any, dict[str, str]], str]  # (cause values, the watchdog, the texts only Python knows)


class Cause(enum.IntEnum):
    """The causes, in the order the plain checks look for them (module docstring)."""

    text: Text
    clears: str

    def __new__(cls, code: int, text: Text | None = None, clears: str = "") -> Cause:
        obj = int.__new__(cls, code)
        obj._value_ = code
        obj.text = text or (lambda v, w, s: "")
        obj.clears = clears
        return obj

    NONE = 0, None, ""
    # the sample's status and plain checks, in the order they are made
    TIMEOUT = 1, lambda v, w, s: "sensor timeout", "samples arrive on time"
    SAMPLE_ERROR = 2, lambda v, w, s: "driver reported an error in the sample", "a sample without the error bit"
    STALE = 3, (lambda v, w, s: f"stale sensor data: sample index {int(v[0])} repeated {int(v[1])} times"), \
        "a sample with a new index"
    PRESSURE_NAN = 4, lambda v, w, s: f"{PRESSURES[int(v[0])]} is {v[1]}", "a finite reading"
    PRESSURE_RANGE = 5, (lambda v, w, s: f"{PRESSURES[int(v[0])]} = {v[1] / 1e5:.3f} bar abs outside "
                         f"[{w.p_lo / 1e5:g}, {w.p_hi / 1e5:.3f}] bar"), "the pressure back inside its range"
    PRESSURE_INVALID = 6, lambda v, w, s: "pressure channel reported invalid", "the driver reports it valid"
    ENCODER_NAN = 7, lambda v, w, s: f"{ENCODERS[int(v[0])]} is {v[1]}", "a finite reading"
    ENCODER_STROKE = 8, (lambda v, w, s: f"piston {ENCODERS[int(v[0])]} = {v[1] * 1e3:.2f} mm outside the stroke "
                         f"+-{w.x_max * 1e3:.1f} mm"), "the piston back inside its stroke"
    ENCODER_INVALID = 9, lambda v, w, s: "encoder channel reported invalid", "the driver reports it valid"
    SOFT_LIMIT = 10, (lambda v, w, s: f"soft limit: q = {v[0]:.4f} rad outside [{w.q_soft[0]:g}, "
                      f"{w.q_soft[1]:g}] rad (limits.angle_margin inside the end stops)"), \
        "the angle back inside the soft limits"
    MARKED_INVALID = 11, (lambda v, w, s: "driver marked " + ", ".join(
        n for n, bit in CHANNEL_BIT.items() if not int(v[0]) & bit) + " invalid"), "every channel marked valid"
    # the sensors' analytic redundancy (pneuctl/runtime/plausibility.py)
    ENCODER_RATE = 12, (lambda v, w, s: f"encoder_rate: {ENCODERS[int(v[0])]} moved {v[1] * 1e6:.1f} um in one "
                        f"cycle after {v[2] * 1e6:.1f} um (growth limit {w.checks.rate_limit * 1e6:.1f} um at "
                        f"{w.checks.accel:.4g} rad/s2)"), "steps within the growth limit"
    ENCODER_CONSISTENCY = 13, (lambda v, w, s: f"encoder_consistency: x1 + x2 = {v[0] * 1e6:.1f} um beyond "
                               f"+-{w.checks.tolerance * 1e6:.1f} um (x1 = {v[1] * 1e3:.4f} mm, x2 = "
                               f"{v[2] * 1e3:.4f} mm)"), "the encoders agree again"
    PRESSURE_STUCK = 14, (lambda v, w, s: f"pressure_stuck: {PRESSURES[int(v[0])]} read {v[1] / 1e5:.5f} bar "
                          f"{int(v[2])} times in a row (limit {w.checks.stuck_n}; noise "
                          f"{w.checks.sensors.pressure_noise:.3g} Pa, ADC step "
                          f"{w.checks.sensors.pressure_resolution:.3g} Pa)"), "the reading changes"
    PRESSURE_DIRECTION = 15, (lambda v, w, s: f"pressure_direction: {PRESSURES[int(v[0])]} changed {v[1] / 1e3:+.1f} "
                              f"kPa over {w.checks.window} cycles where the model predicts {v[2] / 1e3:+.1f} kPa, "
                              f"{int(v[3])} cycles in a row (limits {w.checks.dir_threshold / 1e3:.3g} kPa, "
                              f"{w.checks.dir_cycles} cycles)"), "the pressure follows the flow again"
    # timing
    LATE_MAX = 16, (lambda v, w, s: f"cycle {v[0] / 1e6:.2f} ms late (limit {w.cfg.late_max * 1e3:g} ms)"), \
        "a cycle on time"
    LATE_RUN = 17, (lambda v, w, s: f"{int(v[0])} consecutive late cycles (limit {w.cfg.late_cycles})"), \
        "a cycle on time"
    # what the loop and the operator bring (their texts come from Python: s)
    ESTOP = 18, (lambda v, w, s: s["estop"]), "nothing: an estop is gone once it has latched"
    DRIVER_ERROR = 19, (lambda v, w, s: f"driver error: {s['driver']}"), \
        "a read without error, and the driver's clear_fault agrees"
    TRANSIENT_RUN = 20, (lambda v, w, s: f"{int(v[0])} consecutive transient driver errors (limit "
                         f"{w.cfg.transient_cycles}; last: {s['transient']})"), "a cycle without one"
    TRANSIENT_WINDOW = 21, (lambda v, w, s: f"{int(v[0])} transient driver errors within {w.cfg.transient_window:g} s "
                            f"(limit {w.cfg.transient_max}; last: {s['transient']})"), "a cycle without one"
    COMMAND_NONFINITE = 22, (lambda v, w, s: f"non-finite valve command u1={v[0]} u2={v[1]}"), \
        "a finite command (the next clean cycle's)"
    WRITE_ERROR = 23, (lambda v, w, s: f"driver error: write: {s['write']}"), \
        "a write without error, and the driver's clear_fault agrees"


def text(code: int, values: Any, watchdog: Any, texts: dict[str, str]) -> str | None:
    """The one-line text of cause `code` (None for no cause), from its quoted values and the
    texts only Python knows (a read error's, the estop's requester)."""
    if code == 0:
        return None
    return Cause(code).text(values, watchdog, texts)
