"""The bounds of config values that depend on other values: counts of cycles as times at the
loop rate, and limits derived from the joint and the loop period.

A field's own range (`ge`, `le`, `plausible`) says what a value can be; what a value can be
*here* often depends on the rest: a stroke margin on this cylinder, a contact threshold under
this tau_max, a gain at this loop period. Such fields carry a marker (`hal.model.params.derived`,
`cycle_count`), and the checks below are the ones the markers name; the root config runs them
after its sections have validated, so `check-config` and `run` refuse the same configs. A
limit that switches a safety check off (a margin beyond the stroke, a count that is never
reached) is refused, never passed as ok. tests/test_value_ranges.py holds every numeric field
of the schema to having both bounds.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel

from hal.model.params import Cycles, ModelParams
from pneuctl.schema.plausibility import actuator_torque_max

Problem = tuple[list[tuple], str]

FADE_CYCLES = 5.0  # fade_rate Ts beyond this: the fade is over within one cycle (e^-5 < 1 %), a step


def _marker(model: type[BaseModel], name: str, kind: type) -> Any:
    for m in model.model_fields[name].metadata:
        if isinstance(m, kind):
            return m
    return None


def cycles_problems(section: BaseModel, loc: tuple, period: float) -> list[Problem]:
    """Every field of `section` (nested sections too) marked as a count of cycles, against its
    bound in seconds at this loop period."""
    out: list[Problem] = []
    cls = type(section)
    for name in cls.model_fields:
        v = getattr(section, name)
        if isinstance(v, BaseModel):
            out += cycles_problems(v, loc + (name,), period)
            continue
        m = _marker(cls, name, Cycles)
        if m is None or v is None:
            continue
        most = math.floor(m.seconds / period * (1.0 + 1e-9))
        if v > most:
            out.append(([loc + (name,)], f"must be at most {most} cycles, {m.seconds:g} s at loop.period "
                                         f"{period * 1e3:g} ms (got {v} = {v * period:.4g} s); {m.why}"))
    return out


def watchdog_problems(cfg: Any, C: ModelParams) -> list[Problem]:
    """The watchdog's limits against the joint (the controller's model, as the watchdog's) and
    the loop period."""
    wd, Ts = cfg.watchdog, cfg.loop.period
    out: list[Problem] = cycles_problems(wd, ("watchdog",), Ts)
    if wd.stroke_margin >= C.L / 2.0:
        out.append(([("watchdog", "stroke_margin")],
                    f"must be below half the stroke, {C.L / 2.0:g} m (got {wd.stroke_margin:g}): a margin that "
                    f"large lets a piston twice its stroke out pass, so the stroke check never fires"))
    reachable = math.floor(wd.transient_window / Ts * (1.0 + 1e-9))
    if wd.transient_max > reachable:
        out.append(([("watchdog", "transient_max"), ("watchdog", "transient_window")],
                    f"must be at most the {reachable} cycles of transient_window = {wd.transient_window:g} s "
                    f"(got {wd.transient_max}): more errors than cycles in the window can never happen, so the "
                    f"check would never fire"))
    return out


def controller_problems(cfg: Any, C: ModelParams, tau_max: float) -> list[Problem]:
    """The gains and limits of the control chain and the supervisor against the loop period
    and the controller's model of the joint (`tau_max`: the limits' +-tau_max around the
    pretension)."""
    Ts = cfg.loop.period
    ctl, sup = cfg.controller, cfg.supervisor
    out: list[Problem] = []
    pid, K_O = ctl.torque_pid, ctl.observer.gain
    if K_O * Ts > 0.5:
        out.append(([("controller", "observer", "gain")],
                    f"must be at most 0.5 / Ts = {0.5 / Ts:g} 1/s (got {K_O:g}): an observer that fast follows "
                    f"the sensors' noise, not the external torque"))
    else:
        # the observer's gain at the loop's Nyquist frequency is about K_O Ts / 2; the PID's there
        # is K_p + K_d / max(derivative_filter, Ts); their product must stay below 1, or an error
        # alternating every cycle grows around the loop
        hf = pid.kp + pid.kd / max(pid.derivative_filter, Ts)
        most = 2.0 / (K_O * Ts)
        if hf >= most:
            out.append(([("controller", "torque_pid", "kp"), ("controller", "torque_pid", "kd")],
                        f"K_p + K_d / max(derivative_filter, Ts) = {hf:.4g} must be below 2 / (K_O Ts) = "
                        f"{most:.4g} (K_O = {K_O:g} 1/s, Ts = {Ts * 1e3:g} ms): above it the torque loop through "
                        f"the observer amplifies an error that alternates every cycle"))
    if pid.ki * Ts > 1.0:
        out.append(([("controller", "torque_pid", "ki")],
                    f"must be at most 1 / Ts = {1.0 / Ts:g} 1/s (got {pid.ki:g}): the integral would add more "
                    f"than the whole error per cycle"))
    nyquist = 0.5 / Ts
    if ctl.estimator.velocity_cutoff >= nyquist:
        out.append(([("controller", "estimator", "velocity_cutoff")],
                    f"must be below the loop's Nyquist frequency 1 / (2 Ts) = {nyquist:g} Hz (got "
                    f"{ctl.estimator.velocity_cutoff:g}): above it the filter filters nothing"))
    work = actuator_torque_max(C) * 2.0 * C.q_limit
    if ctl.tank.upper > work:
        out.append(([("controller", "tank", "upper")],
                     f"must be at most {work:.4g} J, the work the cylinders can do over the whole stroke "
                     f"(got {ctl.tank.upper:g}): a tank that large limits no energy"))
    f = ctl.force
    span = C.F_max - C.F_min
    for name, v, most, why in (
            ("surface_gain", f.surface_gain, 1.0 / Ts, "lambda Ts <= 1: the surface would be corrected by more "
             "than itself per cycle"),
            ("switching_gain", f.switching_gain, span / Ts, f"K Ts <= F_max - F_min = {span:g} N: one cycle's "
             f"switching would span the whole tension range"),
            ("boundary_layer", f.boundary_layer, span, f"a layer wider than F_max - F_min = {span:g} N leaves "
             f"no sliding mode"),
            ("integral_gain", f.integral_gain, 0.25 / (Ts * Ts), "its poles sqrt(k_i) must stay below the "
             "loop's Nyquist rate 1 / (2 Ts)")):
        if v > most:
            out.append(([("controller", "force", name)], f"must be at most {most:.6g} (got {v:g}); {why}"))
    if sup.contact_threshold >= tau_max:
        out.append(([("supervisor", "contact_threshold")],
                    f"must be below tau_max = {tau_max:.4g} N m (got {sup.contact_threshold:g}): the controller "
                    f"can never press that hard, so no contact would ever be recognised"))
    if sup.fade_rate * Ts > FADE_CYCLES:
        out.append(([("supervisor", "fade_rate")],
                    f"must be at most {FADE_CYCLES:g} / Ts = {FADE_CYCLES / Ts:g} 1/s (got {sup.fade_rate:g}): "
                    f"faster, the fade is over within one cycle, a step"))
    return out
