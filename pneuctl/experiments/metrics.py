"""Metrics computed from telemetry alone (so they work on any recording).

Contact loss (paper section IV-D): `travel_rad` (largest excursion from the angle at the
loss), `time_to_regain_s` (the paper's "130 ms after contact loss the angle q_c - eps is
regained": the first time after the largest excursion that q is back within REGAIN_BAND of
q_d), `settling_time_s` (from the loss until q enters the band around q_d for good, to
the end of the hold), `overshoot_rad` / `overshoot_ratio` (how far the return swings past
q_d, absolute and as a share of the travel), `rho_zero_before_pid_off`, `tank_min_energy_J`.
Tracking: `amplitude_ratio`, `phase_lag_deg` (least-squares sine fit at the drive frequency
over whole periods after settling), `rms_error_Nm`, `residual_rms_Nm` (what is left of the
true contact torque after its fitted sine: ripple, limit cycles, noise). Steps:
`overshoot_Nm`, `rise_time_s`. Passivity: `tank_balance_error_J` (T(t) - T(0) against the
energy form recomputed from the recorded q_dot and Gamma), `tank_limited_share`.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

REGAIN_BAND = 0.01  # rad: "q_c - eps regained" / "settled" means within this of q_d


def tank_balance(tel: Mapping[str, np.ndarray], Ts: float, T0: float | None = None,
                 T_u: float | None = None) -> dict[str, float]:
    """Passivity from telemetry, against what the tank did not record itself.

    The energy form (docs/design.md, "Traps in the paper", 4) is recomputed from the
    recorded q_dot, Gamma (the torque actually applied) and d_imp: power drawn max(q_dot Gamma, 0), power stored
    beta (d_imp q_dot^2 + max(-q_dot Gamma, 0)), storage stopped at T_u. Its integral from
    T(0) must be the recorded T. (Summing the tank's own recorded powers, as an earlier
    version did, cannot fail.) Cycles in which the control chain did not step (FAULT and the
    exit row, samples with a non-finite value) carry no power. T0 and T_u default to the
    recording's config.
    """
    tank = ((getattr(tel, "meta", None) or {}).get("config") or {}).get("controller", {}).get("tank", {})
    T0 = tank.get("initial") if T0 is None else T0
    T_u = tank.get("upper", math.inf) if T_u is None else T_u
    T = tel["tank_energy"]
    if T0 is None:  # no config: start from the first row's own balance
        T0 = float(T[0] - (tel["tank_power_in"][0] - tel["tank_power_out"][0]) * Ts)
    dq, G, d = tel["dq"], tel["Gamma"], tel["d_imp"]
    stepped = np.ones(len(T), dtype=bool)
    if "state" in tel:
        stepped &= tel["state"] < 9  # FAULT = 9, STOPPED = 10 (pneuctl.control.supervisor.State)
    for k in ("p11", "p12", "p21", "p22", "xp1", "xp2"):
        if k in tel:
            stepped &= np.isfinite(tel[k])
    p = np.where(stepped, dq * G, 0.0)
    p_out = np.maximum(p, 0.0)
    T_prev = np.concatenate([[T0], T[:-1]])
    beta = (T_prev < T_u) & stepped
    p_in = np.where(beta, d * dq * dq + np.maximum(-p, 0.0), 0.0)
    p_in = np.minimum(p_in, np.maximum((T_u - T_prev) / Ts + p_out, 0.0))
    # one step at a time from the recorded previous T (the T_u cap needs it), summed from T0
    predicted = T0 + np.cumsum((p_in - p_out) * Ts)
    step_error = np.abs(T - (T_prev + (p_in - p_out) * Ts))
    return {"tank_balance_error_J": float(np.max(np.abs(T - predicted))),
            "tank_step_error_J": float(np.max(step_error)),
            "tank_min_energy_J": float(T.min()), "tank_initial_energy_J": float(T0)}


def tank_limited(tel: Mapping[str, np.ndarray]) -> dict:
    """Share of the torque-control time in which the tank cut the torque (Gamma below rho tau_trq)."""
    on = tel["pid_enabled"] == 1
    cut = tel["tank_limited"] == 1 if "tank_limited" in tel else on & (tel["Gamma"] != tel["rho"] * tel["tau_trq"])
    n_on = int(np.count_nonzero(on))
    starts = np.nonzero(cut[1:] & ~cut[:-1])[0] + 1
    if len(cut) and cut[0]:
        starts = np.concatenate([[0], starts])
    first = float(tel["t"][starts[0]]) if len(starts) else None
    return {"tank_limited_share": float(np.count_nonzero(cut & on) / n_on) if n_on else 0.0,
            "tank_limited_episodes": int(len(starts)), "tank_limited_first_s": first}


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
    out.update(catch(t[i0:i1] - t_loss, seg_q, tel["q_d"][i0:i1], q_loss))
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


def catch(t: np.ndarray, q: np.ndarray, q_d: np.ndarray, q_loss: float) -> dict:
    """How the impedance catches the link after the loss (t from the loss, q_d the held set point).

    The link runs away from the contact, reaches its largest excursion, and swings back
    towards q_d. Regained (the paper's measure) is the first time after that excursion that
    |q - q_d| <= REGAIN_BAND; settled is the time after which it never leaves that band again;
    the overshoot is the largest swing past q_d on the way back, on the other side of q_d from
    the excursion.
    """
    e = q - q_d
    i_peak = int(np.argmax(np.abs(q - q_loss)))
    side = 1.0 if e[i_peak] >= 0.0 else -1.0
    back = np.nonzero(np.abs(e[i_peak:]) <= REGAIN_BAND)[0]
    outside = np.nonzero(np.abs(e) > REGAIN_BAND)[0]
    over = float(max(0.0, np.max(-side * e[i_peak:])))
    travel = float(np.max(np.abs(q - q_loss)))
    return {"time_to_regain_s": float(t[i_peak + back[0]]) if len(back) else None,
            "settling_time_s": (float(t[outside[-1] + 1]) if outside[-1] + 1 < len(t) else None)
            if len(outside) else 0.0,
            "overshoot_rad": over, "overshoot_ratio": over / travel if travel > 0 else 0.0,
            "peak_time_s": float(t[i_peak]), "held_angle_rad": float(q_d[-1]),
            "final_error_rad": float(np.mean(e[-max(1, len(e) // 20):]))}


def sine_fit(t: np.ndarray, y: np.ndarray, w: float) -> tuple[float, float, float]:
    """Least squares y ~ c + a sin(w t) + b cos(w t): returns (amplitude, phase rad, offset)."""
    A = np.column_stack([np.ones_like(t), np.sin(w * t), np.cos(w * t)])
    c, a, b = np.linalg.lstsq(A, y, rcond=None)[0]
    return float(math.hypot(a, b)), float(math.atan2(b, a)), float(c)


def _residual_rms(t: np.ndarray, y: np.ndarray, w: float) -> float:
    """RMS of y after its least-squares offset + sine at w: what is not the tracked signal."""
    A = np.column_stack([np.ones_like(t), np.sin(w * t), np.cos(w * t)])
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    r = y - A @ c
    return float(np.sqrt(np.mean(r * r)))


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
    ripple = {}
    for k in ("F_t1_true", "F_t2_true") if "F_t1_true" in tel else ("F_t1", "F_t2"):
        ripple[k] = _residual_rms(t[sel], tel[k][sel], w)
    return {"frequency_hz": frequency, "periods": n_per, "fit_start_s": float(t_start),
            "residual_rms_Nm": _residual_rms(t[sel], actual[sel], w),
            "tension_ripple_N": max(ripple.values()),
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
