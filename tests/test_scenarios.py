"""The shipped SIL scenarios (config/scenarios/): passivity from telemetry alone, the sign of
the torque loop, the control chain's targets, and determinism. Every scenario is run once per
module."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pneuctl.control.supervisor import State
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import run_scenario
from pneuctl.recording.telemetry import load

REPO = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((REPO / "config" / "scenarios").glob("*.yaml"))
NAMES = [p.stem for p in SCENARIOS]


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
    out = {}
    for f in SCENARIOS:
        d = tmp_path_factory.mktemp(f.stem)
        ls = load_scenario(f)
        run = run_scenario(ls, d)
        out[f.stem] = (ls, run, load(d).cycles())
    return out


def test_all_shipped_scenarios_are_covered():
    assert {"contact-loss", "torque-sine-2hz", "torque-sine-5hz", "torque-sine-7hz", "torque-sine-8hz",
            "torque-step"} <= set(NAMES)


# --- passivity from telemetry alone (docs/design.md, "Traps in the paper", 4) ----------------


def tank_config(tel):
    tk = tel.meta["config"]["controller"]["tank"]
    return tk["initial"], tk["lower"], tk["upper"], tel.meta["period"]


@pytest.mark.parametrize("name", NAMES)
def test_tank_never_below_lower_bound(runs, name):
    tel = runs[name][2]
    T0, T_l, T_u, Ts = tank_config(tel)
    T = tel["tank_energy"]
    assert np.all(T >= T_l)
    assert np.all(T <= T_u * (1 + 1e-12))
    assert np.all(np.isfinite(T))


@pytest.mark.parametrize("name", NAMES)
def test_tank_balance_is_the_integral_of_recorded_powers(runs, name):
    tel = runs[name][2]
    T0, T_l, T_u, Ts = tank_config(tel)
    net = np.cumsum((tel["tank_power_in"] - tel["tank_power_out"]) * Ts)
    np.testing.assert_allclose(tel["tank_energy"] - T0, net, rtol=0, atol=1e-14)
    if tel["pid_enabled"].any():
        assert np.max(tel["tank_power_out"]) > 0.0  # the torque controller did draw energy
    else:  # no torque control (e.g. fault-reset): Gamma = 0, nothing may be drawn
        assert np.all(tel["Gamma"] == 0.0) and np.all(tel["tank_power_out"] == 0.0)
    assert np.all(tel["tank_power_in"] >= 0.0) and np.all(tel["tank_power_out"] >= 0.0)


@pytest.mark.parametrize("name", NAMES)
def test_recorded_powers_follow_the_energy_form(runs, name):
    """dT/dt = beta (d q'^2 - gamma q' Gamma) - (1 - gamma) q' Gamma, recomputed from the
    recorded dq, Gamma and d_imp, wherever the tank was not limiting."""
    tel = runs[name][2]
    T0, T_l, T_u, Ts = tank_config(tel)
    T = tel["tank_energy"]
    T_prev = np.concatenate([[T0], T[:-1]])
    dq, G, d = tel["dq"], tel["Gamma"], tel["d_imp"]
    p = dq * G
    gamma = p < 0.0
    beta = (T_prev < T_u).astype(float)
    p_in = beta * (d * dq * dq - np.where(gamma, p, 0.0))
    p_out = np.where(gamma, 0.0, p)
    cut = G != tel["rho"] * tel["tau_trq"]  # the tank scaled the torque down
    full = T_prev + (p_in - p_out) * Ts > T_u  # storage stopped at T_u
    ok = ~cut & ~full
    assert ok.mean() > 0.9
    np.testing.assert_allclose(tel["tank_power_in"][ok], p_in[ok], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(tel["tank_power_out"][ok], p_out[ok], rtol=1e-12, atol=1e-18)
    # where it limited: it drew exactly the applied work, and sat on a bound
    np.testing.assert_allclose(tel["tank_power_out"][cut], np.maximum(p[cut], 0.0), rtol=1e-9, atol=1e-18)
    assert np.all(np.isclose(T[cut], T_l, rtol=1e-9))
    assert np.all(np.isclose(T[full & ~cut], T_u, rtol=1e-12))
    # the formula is exercised in both directions, not only on zeros (where the torque
    # controller ran at all)
    if tel["pid_enabled"].any():
        assert np.count_nonzero(ok & gamma & (beta > 0)) > 100
        assert np.count_nonzero(ok & (p > 0)) > 100


def test_contact_loss_exercises_the_lower_bound(runs):
    """After the loss the tank empties to T_l and the applied Gamma is cut: the bound is
    really tested, not just never approached."""
    tel = runs["contact-loss"][2]
    T0, T_l, T_u, Ts = tank_config(tel)
    assert np.min(tel["tank_energy"]) == T_l
    assert np.any(tel["Gamma"] != tel["rho"] * tel["tau_trq"])


# --- the sign of the torque loop (docs/design.md, "Traps in the paper", 1) --------------------


def test_raising_the_desired_contact_torque_raises_the_true_one(runs):
    ls, run, tel = runs["torque-step"]
    t, _des, true = tel["t"], tel["tau_d_f"], tel["tau_contact"]
    steps = [(s.at, s.value) for s in ls.scenario.torque.steps]
    prev = ls.scenario.torque.offset
    n_up = n_down = 0
    for at, value in steps:
        before = (t > at - 0.4) & (t < at)
        after = (t > at + 0.5) & (t < at + 0.95)
        assert np.all(tel["state"][before | after] == int(State.CONTACT))
        d_true = true[after].mean() - true[before].mean()
        d_des = value - prev
        assert np.sign(d_true) == np.sign(d_des), (at, d_true, d_des)
        assert d_true == pytest.approx(d_des, rel=0.1)
        n_up += d_des > 0
        n_down += d_des < 0
        prev = value
    assert n_up >= 2 and n_down >= 2
    # and the contact torque is an upward push of the size asked for (not its negative)
    late = (t > 8.5)
    assert true[late].mean() == pytest.approx(0.4, abs=0.02)


def test_two_runs_at_different_torque(runs):
    """Across runs: the 2 Hz run tracks around 0.3 N m, the step run sits at 0.2 N m before 3 s."""
    tel2 = runs["torque-sine-2hz"][2]
    tels = runs["torque-step"][2]
    a = tel2["tau_contact"][(tel2["t"] > 2.5) & (tel2["t"] < 6.5)].mean()
    b = tels["tau_contact"][(tels["t"] > 2.5) & (tels["t"] < 3.0)].mean()
    assert a > b
    assert a == pytest.approx(0.3, abs=0.02) and b == pytest.approx(0.2, abs=0.02)


def test_observer_reports_the_true_contact_torque_with_its_sign(runs):
    tel = runs["torque-step"][2]
    sel = (tel["t"] > 2.0) & (tel["state"] == int(State.CONTACT))
    err = tel["tau_ext_hat"][sel] - tel["tau_contact"][sel]
    assert abs(err.mean()) < 0.01
    assert np.corrcoef(tel["tau_ext_hat"][sel], tel["tau_contact"][sel])[0, 1] > 0.9


# --- the control chain's targets ----------------------------------------------------------------


def test_contact_loss_targets(runs):
    """Travel no worse than with the plain force loop (0.144 rad), the return's overshoot past q_d
    at most 8 % of the travel (an ideal damping ratio of 0.7 gives 4.6 %; the plain force loop
    gave 16 %), settled within 0.01 rad of q_d for good by 0.20 s after the loss (0.23 s
    before)."""
    tel, m = runs["contact-loss"][2], runs["contact-loss"][1].metrics
    T0, T_l, T_u, Ts = tank_config(tel)
    assert m["travel_rad"] <= 0.144
    assert m["overshoot_ratio"] <= 0.08
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 0.20
    assert m["rho_zero_before_pid_off"] is True
    assert m["tank_min_energy_J"] >= T_l
    assert m["tank_balance_error_J"] < 1e-14
    # the metric's travel agrees with the recording
    t, q = tel["t"], tel["q_true"]
    hold = np.nonzero(tel["state"] == int(State.HOLD))[0]
    i0 = int(np.searchsorted(t, 6.0 - 1e-9))
    assert m["travel_rad"] == pytest.approx(np.max(np.abs(q[i0:hold[-1] + 1] - q[i0])), rel=1e-9)


def test_contact_loss_regain_and_settling_by_their_definitions(runs):
    """The paper's measure ("130 ms after contact loss the angle q_c - eps is regained") and the
    settling time, checked on the recording: at the regain time q is within 0.01 rad of q_d
    for the first time since the largest excursion; after the settling time it never leaves."""
    tel, m = runs["contact-loss"][2], runs["contact-loss"][1].metrics
    t, q, q_d = tel["t"], tel["q_true"], tel["q_d"]
    i0 = int(np.searchsorted(t, 6.0 - 1e-9))
    hold = np.nonzero(tel["state"] == int(State.HOLD))[0]
    e = (q - q_d)[i0:hold[-1] + 1]
    i_peak = int(np.argmax(np.abs(q[i0:hold[-1] + 1] - q[i0])))
    i_regain = int(round(m["time_to_regain_s"] / Ts_of(tel)))
    assert i_regain > i_peak and abs(e[i_regain]) <= 0.01 and np.all(np.abs(e[i_peak:i_regain]) > 0.01)
    i_settle = int(round(m["settling_time_s"] / Ts_of(tel)))
    assert np.all(np.abs(e[i_settle:]) <= 0.01) and abs(e[i_settle - 1]) > 0.01
    assert m["time_to_regain_s"] <= 0.15  # the paper: 0.13 s (its own plant and link)


def Ts_of(tel) -> float:
    return tel.meta["period"]


def test_contact_loss_reports_tank_limiting(runs):
    """After the loss the torque controller asks for more than the tank holds: the tank cuts it,
    the recording flags those cycles, the event log says when it started."""
    ls, run, tel = runs["contact-loss"]
    m = run.metrics
    assert m["tank_limited_share"] > 0.0 and m["tank_limited_episodes"] >= 1
    assert m["tank_limited_first_s"] >= 6.0
    cut = tel["tank_limited"] == 1
    assert np.array_equal(cut, tel["Gamma"] != tel["rho"] * tel["tau_trq"])
    ev = [e for e in run.events if e["event"] == "tank limiting"]
    assert ev and ev[0]["t"] == pytest.approx(m["tank_limited_first_s"])


def test_tank_balance_is_checked_against_independent_channels(runs):
    """metrics.tank_balance recomputes the energy form from q_dot, Gamma and d_imp: it holds
    on the recording and catches a torque that the tank did not pay for."""
    from pneuctl.experiments.metrics import tank_balance

    tel = runs["contact-loss"][2]
    T0, T_l, T_u, Ts = tank_config(tel)
    assert tank_balance(tel, Ts, T0, T_u)["tank_balance_error_J"] < 1e-15
    forged = dict(tel)
    forged["Gamma"] = tel["Gamma"] * np.where(tel["t"] > 3.0, 1.02, 1.0)  # 2 % more torque than paid for
    assert tank_balance(forged, Ts, T0, T_u)["tank_balance_error_J"] > 1e-6


@pytest.mark.parametrize("name,lag,ratio", [("torque-sine-2hz", (-4.5, 4.5), (0.98, 1.02)),
                                            ("torque-sine-5hz", (-14.1, 14.1), (0.9, 1.1))])
def test_sine_tracking_targets(runs, name, lag, ratio):
    """On the true contact torque: the residual after the fitted sine (the 71 Hz limit
    cycle was 10.1 / 7.9 mN m rms at 2 / 5 Hz) at most 2 mN m, the tension ripple at most
    0.15 N (was 0.3-0.4 N); amplitude and phase within the earlier 1.016 / 4.3 deg and
    1.086 / 14.1 deg (5 Hz amplitude: see README, Results)."""
    m = runs[name][1].metrics
    assert "error" not in m
    assert m["periods"] >= 5
    assert m["residual_rms_Nm"] <= 2.0e-3
    assert m["tension_ripple_N"] <= 0.15
    assert lag[0] <= m["phase_lag_deg"] <= lag[1]
    assert ratio[0] <= m["amplitude_ratio"] <= ratio[1]


def test_sine_metric_agrees_with_an_independent_fit(runs):
    """Phase and amplitude of the true contact torque by correlation with the drive."""
    ls, run, tel = runs["torque-sine-2hz"]
    m = run.metrics
    f = ls.scenario.torque.frequency
    t0 = m["fit_start_s"]
    n = int(round(m["periods"] / f / tel.meta["period"]))
    i0 = int(np.searchsorted(tel["t"], t0 - 1e-9))
    t, y = tel["t"][i0:i0 + n], tel["tau_contact"][i0:i0 + n]
    w = 2 * math.pi * f
    a = 2 * np.mean((y - y.mean()) * np.sin(w * t))
    b = 2 * np.mean((y - y.mean()) * np.cos(w * t))
    amp = math.hypot(a, b) / ls.scenario.torque.amplitude
    lag = -math.degrees(math.atan2(b, a))  # the drive is a pure sine (phase 0)
    assert amp == pytest.approx(m["amplitude_ratio"], rel=0.01)
    assert lag == pytest.approx(m["phase_lag_deg"], abs=0.3)


def test_step_target(runs):
    m = runs["torque-step"][1].metrics
    assert "error" not in m
    assert len(m["steps"]) == 6
    assert m["overshoot_Nm"] <= 0.026  # as good as before the force-loop models (0.026), paper ~0.05
    assert m["rise_time_s"] <= 0.022
    for s in m["steps"]:
        assert abs(s["final_error_Nm"]) < 0.02


@pytest.mark.parametrize("name", ["torque-sine-7hz", "torque-sine-8hz"])
def test_high_frequency_runs_produce_finite_metrics(runs, name):
    m = runs[name][1].metrics
    assert "error" not in m
    for k in ("amplitude_ratio", "phase_lag_deg", "rms_error_Nm", "tank_min_energy_J"):
        assert math.isfinite(m[k]), k


@pytest.mark.parametrize("name", NAMES)
def test_every_run_completes(runs, name):
    ls, run, tel = runs[name]
    n = int(round(ls.scenario.duration / ls.config.loop.period))
    assert run.result.cycles == n and run.result.error is None
    assert len(tel["t"]) == n
    assert np.all(np.diff(tel["sample_index"]) == 1) and np.all(tel["lost"] == 0)
    for k, v in tel.items():
        if v.dtype.kind == "f":
            assert np.all(np.isfinite(v)), k
    assert np.all((tel["u1"] >= 0) & (tel["u1"] <= 10) & (tel["u2"] >= 0) & (tel["u2"] <= 10))


@pytest.mark.parametrize("name", NAMES)
def test_no_false_alarm_of_the_sensor_checks(runs, name):
    """The shipped scenarios with the shipped noise raise no fault but the injected ones (the
    plausibility checks: longer runs in scripts/detector_stats.py)."""
    ls, run, tel = runs[name]
    injected = {f.at for f in ls.config.sil.faults}
    for t, cause in run.result.faults:
        assert any(abs(t - at) < 1e-9 for at in injected), (t, cause)
    assert len(run.result.faults) == (1 if injected else 0)


# --- determinism -----------------------------------------------------------------------------


def test_same_seed_is_bit_identical(runs, tmp_path):
    name = "torque-sine-2hz"
    ls0, _, tel0 = runs[name]
    run_scenario(load_scenario(REPO / "config" / "scenarios" / f"{name}.yaml"), tmp_path)
    tel1 = load(tmp_path).cycles()
    assert set(tel1) == set(tel0)
    for k in tel0:
        if k == "compute_ns":
            continue
        assert tel0[k].dtype == tel1[k].dtype
        assert tel0[k].tobytes() == tel1[k].tobytes(), k


def test_different_seed_changes_the_run(runs, tmp_path):
    name = "torque-sine-2hz"
    tel0 = runs[name][2]
    ls = load_scenario(REPO / "config" / "scenarios" / f"{name}.yaml", seed=2)
    assert ls.config.sil.seed == 2
    run_scenario(ls, tmp_path, duration=1.6)
    tel1 = load(tmp_path).cycles()
    n = len(tel1["t"])
    assert tel1.meta["config"]["sil"]["seed"] == 2
    assert np.array_equal(tel1["t"], tel0["t"][:n])
    assert np.array_equal(tel1["q_d2"], tel0["q_d2"][:n])  # same scenario ...
    for k in ("p11", "p22", "tau_ext_hat", "u1", "q"):
        assert not np.array_equal(tel1[k], tel0[k][:n]), k  # ... different noise, different run
    # but the same physics: the run still recognises the contact at about the same time
    c0 = tel0["t"][np.argmax(tel0["state"] == 1)]
    c1 = tel1["t"][np.argmax(tel1["state"] == 1)]
    assert abs(c1 - c0) < 0.05
