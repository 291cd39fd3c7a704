"""The results table's rows: what the paper states for each measure, where it says so, and
how each cell is made from the metrics of one chain's runs.

The cells come from the metrics the runs computed from their own telemetry
(`sim.compute_metrics`, i.e. metrics.py), never typed in; the paper's values and where in
the paper each one is stated are in `ROWS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pneuctl.experiments.metrics import REGAIN_BAND


def number(x: Any, fmt: str, scale: float = 1.0) -> str:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        return "n/a" if x is None else str(x)
    return format(x * scale, fmt)


def _get(runs: dict[str, dict], scenario: str, *keys: str) -> list[Any] | None:
    m = runs.get(scenario)
    if m is None:
        return None
    if "error" in m:
        return ["error: " + str(m["error"])] * len(keys)
    return [m.get(k) for k in keys]


@dataclass(frozen=True)
class Row:
    scenario: str  # the run the row is measured on; "all" for every run of the chain
    metric: str
    paper: str
    source: str    # where the paper says so (its text: the paper's figures are not in our copy)
    cell: Callable[[dict[str, dict], float], str | None]  # (runs of one chain, T_l) -> text; None: not run


def _loss_travel(runs: dict[str, dict], T_l: float) -> str | None:
    v = _get(runs, "contact-loss", "travel_rad", "travel_deg")
    return None if v is None else f"{number(v[0], '.3f')} rad ({number(v[1], '.1f')} deg)"


def _one(scenario: str, key: str, fmt: str, unit: str, scale: float = 1.0):
    def cell(runs: dict[str, dict], T_l: float) -> str | None:
        v = _get(runs, scenario, key)
        if v is None:
            return None
        return number(v[0], fmt, scale) + (f" {unit}" if unit and isinstance(v[0], (int, float)) else "")
    return cell


def _catch_checks(runs: dict[str, dict], T_l: float) -> str | None:
    v = _get(runs, "contact-loss", "rho_zero_before_pid_off", "tank_min_energy_J")
    if v is None:
        return None
    rho = {True: "yes", False: "no"}.get(v[0], str(v[0]))
    return f"{rho}; tank min {number(v[1], '.3f', 1e3)} mJ (T_l {T_l * 1e3:.3f} mJ)"


def _sine(f: int):
    def cell(runs: dict[str, dict], T_l: float) -> str | None:
        v = _get(runs, f"torque-sine-{f}hz", "amplitude_ratio", "phase_lag_deg")
        return None if v is None else f"{number(v[0], '.3f')} / {number(v[1], '.1f')} deg"
    return cell


def _ripple(f: int):
    def cell(runs: dict[str, dict], T_l: float) -> str | None:
        v = _get(runs, f"torque-sine-{f}hz", "residual_rms_Nm", "tension_ripple_N")
        return None if v is None else f"{number(v[0], '.1f', 1e3)} mN m / {number(v[1], '.2f')} N"
    return cell


def _step(runs: dict[str, dict], T_l: float) -> str | None:
    v = _get(runs, "torque-step", "overshoot_Nm", "rise_time_s")
    return None if v is None else f"{number(v[0], '.3f')} N m / {number(v[1], '.1f', 1e3)} ms"


def _passive(runs: dict[str, dict], T_l: float) -> str | None:
    ms = [m for m in runs.values() if "tank_balance_error_J" in m]
    if not ms:
        return None
    err = max(m["tank_balance_error_J"] for m in ms)
    above = all(m["tank_min_energy_J"] >= T_l for m in ms)
    return f"error {err:.1e} J; T >= T_l {'yes' if above else 'NO'}"


_PAPER_LOSS = "Sec. IV-D, on Fig. 11a (sim)"
_PAPER_FIG9 = "Sec. IV-C, on Fig. 9 (sim and exp.)"
ROWS: tuple[Row, ...] = (
    Row("contact-loss", "`travel_rad`: largest excursion after the loss", "0.17 rad (9.7 deg)", _PAPER_LOSS,
        _loss_travel),
    Row("contact-loss", f"`time_to_regain_s`: q back within {REGAIN_BAND:g} rad of q_d = q_c - eps", "0.13 s",
        _PAPER_LOSS, _one("contact-loss", "time_to_regain_s", ".3f", "s")),
    Row("contact-loss", f"`settling_time_s`: within {REGAIN_BAND:g} rad of q_d for good", "-", "not stated",
        _one("contact-loss", "settling_time_s", ".3f", "s")),
    Row("contact-loss", "`overshoot_ratio`: return swing past q_d / travel", "-", "not stated",
        _one("contact-loss", "overshoot_ratio", ".1f", "%", 100.0)),
    Row("contact-loss", "`rho_zero_before_pid_off`; `tank_min_energy_J`", "yes; -",
        "Sec. IV-D, on Fig. 12 (exp.); no tank energies given", _catch_checks),
    Row("torque-sine-2hz", "`amplitude_ratio` / `phase_lag_deg`", "~1 / ~0 (\"phase-less\")",
        "Sec. IV-C, on Fig. 7 upper row (sim and exp.)", _sine(2)),
    Row("torque-sine-2hz", "`residual_rms_Nm` / `tension_ripple_N`", "-", "not stated", _ripple(2)),
    Row("torque-sine-5hz", "`amplitude_ratio` / `phase_lag_deg`", "1.25 (0.125 N m) / ~0 (\"almost phase-less\")",
        _PAPER_FIG9, _sine(5)),
    Row("torque-sine-5hz", "`residual_rms_Nm` / `tension_ripple_N`", "-", "not stated", _ripple(5)),
    Row("torque-sine-7hz", "`amplitude_ratio` / `phase_lag_deg`", "higher amplitude, phase shift", _PAPER_FIG9,
        _sine(7)),
    Row("torque-sine-7hz", "`residual_rms_Nm` / `tension_ripple_N`", "-", "not stated", _ripple(7)),
    Row("torque-sine-8hz", "`amplitude_ratio` / `phase_lag_deg`", "higher amplitude, phase shift", _PAPER_FIG9,
        _sine(8)),
    Row("torque-sine-8hz", "`residual_rms_Nm` / `tension_ripple_N`", "-", "not stated", _ripple(8)),
    Row("torque-step", "`overshoot_Nm` (largest step) / `rise_time_s` (10-90 %, slowest step)", "~0.05 N m / -",
        "Sec. IV-C, on Fig. 7 lower row (sim and exp.)", _step),
    Row("all", "`tank_balance_error_J`: T(t) - T(0) vs the energy form from q_dot, Gamma, d_imp; T >= T_l",
        "passive", "Sec. III-E, the tank (17)-(22)", _passive),
)

# What the paper's text says, for the "source" column (our copy of the paper has no figure data,
# so every paper value is one the text states).
SOURCES = (
    ("Sec. IV-D, on Fig. 11a", "\"At 11.5 s a contact loss occurs, which leads to a fast position change of "
     "-0.17 rad or -9.7°, respectively. 130 ms after contact loss the angle q_c − ε is regained and the "
     "position is held in (e).\""),
    ("Sec. IV-D, on Fig. 12", "\"It is evident that the shaping function decays smoothly to zero before torque "
     "control is switched off.\" (experiment; there the deflection is 0.062 rad and the link rests after "
     "70 ms, with k_imp 0.5 on the rig)"),
    ("Sec. IV-C, on Fig. 7", "upper row, 2 Hz sines at several offsets: \"Simulations and experiments show "
     "phase-less tracking for all offsets.\" Lower row, steps: \"Both simulation and experimental results "
     "show an overshoot of ≈ 0.05 Nm.\""),
    ("Sec. IV-C, on Fig. 9", "\"Up to 5 Hz the torque is tracked almost phase-less with a slight overshoot in "
     "amplitude of 0.125 Nm. From 7 Hz on the control performance decreases in terms of higher amplitude and "
     "phase-shift.\" (0.125 N m read as the amplitude reached for the commanded 0.1 N m: ratio 1.25)"),
    ("Sec. III-E", "the energy tank keeps the control loops above force level passive; the paper gives no "
     "tank energies or bounds (ours: config/joint.yaml's controller.tank)"),
)
