"""Metrics computed from telemetry alone (so they work on any recording).

Contact loss: `travel_rad`, `time_to_rest_s`, `rho_zero_before_pid_off`, `tank_min_energy_J`.
Tracking: `amplitude_ratio`, `phase_lag_deg` (least-squares sine fit at the drive frequency
over whole periods after settling), `rms_error_Nm`. Steps: `overshoot_Nm`, `rise_time_s`.
Passivity: `tank_balance_error_J` (T(t) - T(0) against the integrated powers).
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

REST_BAND = 0.01  # rad: "at rest" means within this of the resting angle ...
REST_SPEED = 0.05  # rad/s ... and slower than this,
REST_WINDOW = 0.02  # s: speed measured as the slope over this window, so the +-1 mrad
                    # jitter (10-50 Hz) of the light link under pressure noise is not motion


def tank_balance(tel: Mapping[str, np.ndarray], Ts: float) -> dict[str, float]:
    """Passivity from telemetry: T(k) - T(0) against sum((P_in - P_out) Ts), and the lowest T."""
    T = tel["tank_energy"]
    net = np.cumsum((tel["tank_power_in"] - tel["tank_power_out"]) * Ts)
    T0 = T[0] - net[0]  # energy before the first cycle
    return {"tank_balance_error_J": float(np.max(np.abs(T - T0 - net))),
            "tank_min_energy_J": float(T.min()), "tank_initial_energy_J": float(T0)}


def contact_loss(tel: Mapping[str, np.ndarray], t_loss: float, Ts: float, hold_state: int) -> dict:
    """Behaviour after the environment contact disappears at t_loss (the scenario's event).

    The window runs from the loss to the end of the hold (state leaves HOLD), so the later
    realignment of q_d with q_d2 is not counted as travel.
    """
    t = tel["t"]
    q = tel["q_true"] if "q_true" in tel else tel["q"]
    state, pid, rho = tel["state"], tel["pid_enabled"], tel["rho"]
    i0 = int(np.searchsorted(t, t_loss - 1e-9))
    out: dict = {"t_loss_s": float(t_loss)}
    if i0 >= len(t):
        return out | {"error": "the run ends before the contact loss"}
    i1 = len(t)
    in_hold = np.nonzero(state[i0:] == hold_state)[0]
    if len(in_hold):
        left = np.nonzero(state[i0 + in_hold[0]:] != hold_state)[0]
        if len(left):
            i1 = i0 + int(in_hold[0]) + int(left[0])
    seg_q = q[i0:i1]
    q_loss = float(q[i0])
    out["travel_rad"] = float(np.max(np.abs(seg_q - q_loss)))
    out["travel_deg"] = math.degrees(out["travel_rad"])
    q_rest = float(np.mean(seg_q[-max(1, int(REST_WINDOW / Ts)):]))
    w = max(1, int(round(REST_WINDOW / Ts)))
    speed = np.zeros_like(seg_q)
    if len(seg_q) > w:
        slope = np.abs(seg_q[w:] - seg_q[:-w]) / (w * Ts)
        speed[:len(slope)] = slope  # the slope over [i, i + w] describes sample i
        speed[len(slope):] = slope[-1]
    moving = (np.abs(seg_q - q_rest) > REST_BAND) | (speed > REST_SPEED)
    idx = np.nonzero(moving)[0]
    out["time_to_rest_s"] = float((idx[-1] + 1) * Ts) if len(idx) else 0.0
    out["rest_angle_rad"] = q_rest
    off = np.nonzero((np.arange(len(t)) >= i0) & (pid == 0))[0]
    if len(off) and np.any(pid[:i0 + 1] == 1):
        i_off = int(off[0])
        out["pid_off_after_s"] = float(t[i_off] - t_loss)
        out["rho_zero_before_pid_off"] = bool(np.min(rho[i0:i_off + 1]) == 0.0)
        out["rho_max_step"] = float(np.max(np.abs(np.diff(rho[i0:i_off + 1])))) if i_off > i0 else 0.0
    else:
        out["rho_zero_before_pid_off"] = False
        out["pid_off_after_s"] = None
    out["tank_min_energy_J"] = float(tel["tank_energy"].min())
    return out


def sine_fit(t: np.ndarray, y: np.ndarray, w: float) -> tuple[float, float, float]:
    """Least squares y ~ c + a sin(w t) + b cos(w t): returns (amplitude, phase rad, offset)."""
    A = np.column_stack([np.ones_like(t), np.sin(w * t), np.cos(w * t)])
    c, a, b = np.linalg.lstsq(A, y, rcond=None)[0]
    return float(math.hypot(a, b)), float(math.atan2(b, a)), float(c)


def tracking(tel: Mapping[str, np.ndarray], frequency: float, t_start: float) -> dict:
    """True contact torque against the desired one at the drive frequency, whole periods from t_start."""
    t = tel["t"]
    actual = tel["tau_contact"] if "tau_contact" in tel else tel["tau_ext_hat"]
    desired = tel["tau_d_f"]
    period = 1.0 / frequency
    n_per = int((t[-1] - t_start) / period)
    if n_per < 1:
        return {"error": f"less than one period of {frequency:g} Hz after settling at {t_start:.3f} s"}
    sel = (t >= t_start) & (t < t_start + n_per * period)
    w = 2.0 * math.pi * frequency
    a_d, ph_d, c_d = sine_fit(t[sel], desired[sel], w)
    a_a, ph_a, c_a = sine_fit(t[sel], actual[sel], w)
    lag = math.degrees(ph_d - ph_a)
    lag = (lag + 180.0) % 360.0 - 180.0
    err = actual[sel] - desired[sel]
    return {"frequency_hz": frequency, "periods": n_per, "fit_start_s": float(t_start),
            "amplitude_ratio": a_a / a_d if a_d > 0 else float("nan"), "phase_lag_deg": lag,
            "offset_desired_Nm": c_d, "offset_actual_Nm": c_a, "amplitude_desired_Nm": a_d,
            "amplitude_actual_Nm": a_a, "rms_error_Nm": float(np.sqrt(np.mean(err * err)))}


def steps(tel: Mapping[str, np.ndarray], step_times: list[float], t_end: float) -> dict:
    """Overshoot and 10-90 % rise time of the true contact torque for each desired step."""
    t = tel["t"]
    actual = tel["tau_contact"] if "tau_contact" in tel else tel["tau_ext_hat"]
    desired = tel["tau_d_f"]
    per = []
    bounds = list(step_times) + [t_end]
    for ts, te in zip(bounds[:-1], bounds[1:]):
        i0 = int(np.searchsorted(t, ts - 1e-9))
        i1 = int(np.searchsorted(t, te - 1e-9))
        if i1 - i0 < 10 or i0 == 0:
            continue
        before, target = float(desired[i0 - 1]), float(desired[i0])
        size = target - before
        if abs(size) < 1e-9:
            continue
        y = actual[i0:i1]
        start = float(actual[i0 - 1])
        sgn = 1.0 if size > 0 else -1.0
        overshoot = max(0.0, float(np.max(sgn * (y - target))))
        lo = start + 0.1 * (target - start)
        hi = start + 0.9 * (target - start)
        i10 = np.nonzero(sgn * (y - lo) >= 0)[0]
        i90 = np.nonzero(sgn * (y - hi) >= 0)[0]
        rise = float((i90[0] - i10[0]) * (t[1] - t[0])) if len(i10) and len(i90) else None
        tail = y[len(y) * 3 // 4:]
        per.append({"at_s": ts, "from_Nm": before, "to_Nm": target, "overshoot_Nm": overshoot,
                    "rise_time_s": rise, "final_error_Nm": float(np.mean(tail) - target)})
    if not per:
        return {"error": "no step found"}
    rises = [p["rise_time_s"] for p in per if p["rise_time_s"] is not None]
    return {"overshoot_Nm": max(p["overshoot_Nm"] for p in per),
            "rise_time_s": max(rises) if rises else None, "steps": per}
