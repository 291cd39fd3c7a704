"""Supervisor of Fig. 10: contact recognition, torque control, contact loss, hold, realign.

Unit tests drive `Supervisor` with synthetic inputs; the SIL tests run whole scenarios
(ControlCycle + loop + simulated plant) and judge them from the recorded telemetry.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from pneuctl.control.config import SupervisorConfig, TorquePIDConfig
from pneuctl.control.supervisor import State, Supervisor, smooth_step
from pneuctl.experiments.scenario import load_scenario
from pneuctl.experiments.sim import run_scenario
from pneuctl.recording.telemetry import load

REPO = Path(__file__).resolve().parent.parent
SIL_YAML = REPO / "config" / "sil.yaml"
Ts = 4.0e-4
CFG = SupervisorConfig()


# --- unit tests with synthetic inputs --------------------------------------------------------


def feed(sup: Supervisor, taus, q=-0.01, rho=1.0, q_d2=-0.5, k0=0):
    """Feed one tau_ext_hat per cycle; return the cycle index of each transition."""
    for i, tau in enumerate(taus):
        sup.update((k0 + i) * Ts, q, tau, rho, q_d2)
    return [(round(t / Ts), a, b) for t, a, b, _ in sup.transitions]


def n_cycles(seconds: float) -> int:
    return int(round(seconds / Ts))


def test_threshold_must_hold_for_the_whole_delta_t():
    n = n_cycles(CFG.contact_time)  # 500 cycles = 0.2 s
    above = 1.2 * CFG.contact_threshold
    # above for cycles 100 .. 100 + n - 1: the last sample is only 0.2 s - Ts after the first
    sup = Supervisor(CFG)
    sup.start(-0.5)
    assert feed(sup, [0.0] * 100 + [above] * n + [0.0] * 200) == []
    assert sup.state is State.TRACKING and not sup.pid_on
    # one more cycle above: Delta_t has elapsed since the first sample above
    sup = Supervisor(CFG)
    sup.start(-0.5)
    tr = feed(sup, [0.0] * 100 + [above] * (n + 1) + [0.0] * 10)
    assert tr == [(100 + n, "TRACKING", "CONTACT")]
    assert sup.pid_on


def test_a_dip_resets_the_timer():
    n = n_cycles(CFG.contact_time)
    above = 1.2 * CFG.contact_threshold
    sup = Supervisor(CFG)
    sup.start(-0.5)
    # above for 0.15 s, one cycle at the threshold (not above it), then above again
    taus = [above] * n_cycles(0.15) + [CFG.contact_threshold] + [above] * (n + 1)
    tr = feed(sup, taus)
    start2 = n_cycles(0.15) + 1
    # a one-cycle dip restarts the 0.2 s: recognised Delta_t after the second rise, not the first
    assert tr == [(start2 + n, "TRACKING", "CONTACT")]


def test_negative_torque_counts_and_sets_the_push_direction():
    n = n_cycles(CFG.contact_time)
    for tau, push in ((0.3, -1.0), (-0.3, 1.0)):
        sup = Supervisor(CFG)
        sup.start(0.0)
        feed(sup, [tau] * (n + 1), q=0.02)
        assert sup.state is State.CONTACT
        assert sup.push == push  # pushes against the environment's torque
        assert sup.q_c == 0.02


def test_contact_fade_hold_realign_sequence():
    sup = Supervisor(CFG)
    q_d2 = -0.8
    sup.start(q_d2)
    n = n_cycles(CFG.contact_time)
    q_c = -0.01
    k = 0
    for _ in range(n + 1):
        q_d = sup.update(k * Ts, q_c, 0.3, 1.0, q_d2)
        k += 1
    assert sup.state is State.CONTACT and sup.pid_changed and sup.pid_on
    assert q_d == q_d2  # the transition cycle itself still returns q_d2
    # fade (26)-(27): q_d -> q_c - eps, monotone, with lambda = 2000 1/s done in ~5 ms
    target = q_c - CFG.epsilon
    fades = []
    for _ in range(50):
        fades.append(sup.update(k * Ts, q_c, 0.3, 1.0, q_d2))
        k += 1
        assert not sup.pid_changed
    assert np.all(np.diff(fades) >= 0.0) and fades[0] > q_d2
    t1 = Ts
    assert fades[0] == pytest.approx(q_d2 + (target - q_d2) * (1 - math.exp(-CFG.fade_rate * t1)) ** 3)
    assert fades[-1] == pytest.approx(target, abs=1e-6)
    # rho > 0 keeps the contact state
    sup.update(k * Ts, q_c, 0.0, 0.3, q_d2)
    k += 1
    assert sup.state is State.CONTACT
    # rho reaches 0: PID off, hold q_d
    q_hold = sup.update(k * Ts, -0.1, 0.0, 0.0, q_d2)
    k += 1
    assert sup.state is State.HOLD and sup.pid_changed and not sup.pid_on
    t_hold = (k - 1) * Ts
    while sup.state is State.HOLD:
        assert sup.update(k * Ts, -0.1, 0.0, 1.0, 0.4) == q_hold
        k += 1
    assert (k - 1) * Ts - t_hold == pytest.approx(CFG.hold_time, abs=1.5 * Ts)
    # realign: smoothly (quintic) from the held q_d to the new q_d2 = 0.4 over realign_time
    t_re = (k - 1) * Ts
    path = []
    while sup.state is State.REALIGN:
        path.append(sup.update(k * Ts, 0.0, 0.0, 1.0, 0.4))
        k += 1
    assert (k - 1) * Ts - t_re == pytest.approx(CFG.realign_time, abs=1.5 * Ts)
    assert np.all(np.diff(path) >= 0.0) and np.max(np.abs(np.diff(path))) < 3e-3
    assert path[-1] == 0.4
    assert sup.update(k * Ts, 0.0, 0.0, 1.0, 0.37) == 0.37  # tracking again
    assert [(a, b) for _, a, b, _ in sup.transitions] == [
        ("TRACKING", "CONTACT"), ("CONTACT", "HOLD"), ("HOLD", "REALIGN"), ("REALIGN", "TRACKING")]


def test_smooth_step_is_a_quintic_with_flat_ends():
    x = np.linspace(0, 1, 10001)
    y = np.array([smooth_step(v) for v in x])
    assert smooth_step(-1.0) == 0.0 and smooth_step(2.0) == 1.0
    assert np.all(np.diff(y) >= 0)
    assert y[5000] == pytest.approx(0.5)
    assert (y[1] - y[0]) / (x[1] - x[0]) < 1e-6 and (y[-1] - y[-2]) / (x[1] - x[0]) < 1e-6



# --- non-finite inputs (pneuctl/control/finite.py) -------------------------------------------

NONFINITE = pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
POSITIONS = pytest.mark.parametrize("pos", range(5), ids=["t", "q", "tau_ext_hat", "rho", "q_d2"])
SHORT = SupervisorConfig(contact_time=0.02, hold_time=0.02, realign_time=0.02)  # 50 cycles each


def supervisor_inputs():
    """(t, q, tau_ext_hat, rho, q_d2) through TRACKING -> CONTACT -> HOLD -> REALIGN -> TRACKING
    with SHORT: above the threshold from cycle 20, contact at 70, rho falls to 0 at 130."""
    rows = []
    for k in range(320):
        tau = 0.0 if k < 20 else (0.3 if k < 130 else 0.0)
        rho = 1.0 if k < 110 else max(0.0, 1.0 - (k - 110) / 20.0)
        rows.append((k * Ts, -0.01 - 1e-5 * k, tau, rho, -0.5 + 1e-4 * k))
    return rows


def test_supervisor_inputs_visit_every_state():
    sup = Supervisor(SHORT)
    sup.start(-0.5)
    for x in supervisor_inputs():
        sup.update(*x)
    assert [(round(t / Ts), b) for t, _, b, _ in sup.transitions] == [
        (70, "CONTACT"), (130, "HOLD"), (180, "REALIGN"), (230, "TRACKING")]


@NONFINITE
@POSITIONS
def test_a_refused_cycle_is_a_skipped_cycle(pos, bad, nonfinite):
    """Whatever the state, a non-finite input changes none of it (timers, q_d, q_c, push, PID
    switch) and returns the held q_d; the cycles after it are those of the run without it.
    Cycles: tracking, timer running, the contact cycle, contact, the rho = 0 cycle, hold,
    realign, tracking again."""
    inputs = supervisor_inputs()

    def make():
        sup = Supervisor(SHORT)
        sup.start(-0.5)
        return sup

    def step(sup, x):
        return sup.update(*x), sup.state, sup.pid_changed, sup.pid_on

    for k in (0, 40, 69, 100, 129, 150, 200, 300):
        held = make()
        for x in inputs[:k]:
            held.update(*x)
        nonfinite.refusal_is_a_skip(make, step, inputs, k, pos, bad, (held.q_d, held.state, False, held.pid_on))


def test_a_nan_torque_does_not_restart_the_contact_timer():
    """Today's defect: abs(NaN) > threshold is False, so one NaN sample restarted Delta_t
    (+-inf counted as above the threshold; the refusal test above covers it)."""
    bad = math.nan
    n = n_cycles(CFG.contact_time)
    above = 1.2 * CFG.contact_threshold
    sup = Supervisor(CFG)
    sup.start(-0.5)
    tr = feed(sup, [above] * 100 + [bad] + [above] * n)
    assert tr == [(n, "TRACKING", "CONTACT")]  # Delta_t after the first sample above, as without it
    assert sup.q_c == -0.01 and sup.push == -1.0


@NONFINITE
def test_resume_with_a_non_finite_angle_realigns_from_the_held_set_point(bad):
    sup = Supervisor(SHORT)
    sup.start(-0.5)
    sup.update(0.0, -0.01, 0.0, 1.0, -0.5)
    sup.fault(Ts, "test")
    sup.resume(2 * Ts, bad)
    assert sup.state is State.REALIGN and sup.q_d == -0.5
    path = [sup.update(k * Ts, -0.01, 0.0, 1.0, -0.4) for k in range(3, 60)]
    assert all(math.isfinite(v) for v in path) and path[-1] == -0.4 and sup.state is State.TRACKING

# --- SIL: whole scenarios -------------------------------------------------------------------


def write_scenario(path: Path, doc: dict) -> Path:
    doc = {"config": str(SIL_YAML), "seed": 1, **doc}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def runs_of(state: np.ndarray) -> list[int]:
    """The sequence of states, one entry per run of equal values."""
    idx = np.nonzero(np.diff(state))[0] + 1
    return [int(state[0])] + [int(state[i]) for i in idx]


@pytest.fixture(scope="session")
def contact_loss(tmp_path_factory):
    out = tmp_path_factory.mktemp("contact-loss")
    ls = load_scenario(REPO / "config" / "scenarios" / "contact-loss.yaml")
    run = run_scenario(ls, out)
    return ls, run, load(out).cycles()


@pytest.fixture(scope="session")
def free_tracking(tmp_path_factory):
    d = tmp_path_factory.mktemp("free")
    f = write_scenario(d / "free.yaml", {
        "name": "free-fast", "duration": 4.0,
        "trajectory": {"start": 0.0, "segments": [
            {"hold": 0.3},
            # with the datasheet valve (c_f A_max 1.67 mm^2) a 1.8 rad swing in 0.4 s
            # compresses a rod side past supply + 0.5 bar (the watchdog's bound) faster than the
            # valve can vent it: 0.5 s is still > 5 rad/s
            {"repeat": 3, "segments": [{"move_to": 0.9, "duration": 0.3}, {"move_to": -0.9, "duration": 0.5},
                                       {"move_to": 0.0, "duration": 0.3}, {"hold": 0.1}]},
            {"move_to": 1.15, "duration": 0.3}, {"hold": 0.3}, {"move_to": -1.0, "duration": 0.55}]},
        "torque": {"offset": 0.3}})
    run = run_scenario(load_scenario(f), d / "out")
    return run, load(d / "out").cycles()


@pytest.fixture(scope="session")
def two_contacts(tmp_path_factory):
    """Contact, loss, hold, realign, and a second contact: the second enabling must start
    the PID's integral from zero again."""
    d = tmp_path_factory.mktemp("two")
    f = write_scenario(d / "two.yaml", {
        "name": "two-contacts", "duration": 8.0,
        "overrides": {"controller": {"impedance": {"stiffness": 0.25, "damping_ratio": 0.7}}},
        "trajectory": {"start": 0.0, "segments": [
            {"hold": 0.5}, {"move_to": -0.8, "duration": 1.0}, {"hold": 1.5},
            {"move_to": 0.0, "duration": 1.5}, {"hold": 1.0}, {"move_to": -0.8, "duration": 1.0}]},
        "torque": {"offset": 0.3, "amplitude": 0.1, "frequency": 2.0},
        "environment": [{"at": 0.0, "contact_angle_deg": -0.57}, {"at": 3.0, "remove_contact": True},
                        {"at": 5.3, "contact_angle_deg": -0.57}]})
    run = run_scenario(load_scenario(f), d / "out")
    return run, load(d / "out").cycles()


def test_no_false_contact_during_fast_free_tracking(free_tracking):
    run, tel = free_tracking
    assert np.max(np.abs(tel["dq"])) > 5.0  # fast: the link really swings
    assert np.ptp(tel["q"]) > 1.8
    assert np.all(tel["state"] == int(State.TRACKING))
    assert np.all(tel["pid_enabled"] == 0)
    assert np.all(tel["Gamma"] == 0.0)
    assert not [e for e in run.events if e["event"] == "transition"]
    # the observer is far from the threshold, not just below it
    assert np.max(np.abs(tel["tau_ext_hat"])) < 0.3 * CFG.contact_threshold
    # impedance tracking: q_d is q_d2 throughout
    assert np.array_equal(tel["q_d"], tel["q_d2"])


def test_contact_loss_state_sequence(contact_loss):
    ls, run, tel = contact_loss
    T, C, H, R = (int(s) for s in (State.TRACKING, State.CONTACT, State.HOLD, State.REALIGN))
    assert runs_of(tel["state"]) == [T, C, H, R, T]
    names = [(e["from"], e["to"]) for e in run.events if e["event"] == "transition"]
    assert names == [("TRACKING", "CONTACT"), ("CONTACT", "HOLD"), ("HOLD", "REALIGN"), ("REALIGN", "TRACKING")]
    # the contact is recognised only after the threshold was exceeded for Delta_t
    t = tel["t"]
    i_c = int(np.argmax(tel["state"] == C))
    w = n_cycles(CFG.contact_time)
    assert np.all(np.abs(tel["tau_ext_hat"][i_c - w:i_c + 1]) > CFG.contact_threshold)
    assert np.all(tel["contact"][i_c - w:i_c + 1] == 1)  # and the link truly touches
    # the loss is the scenario's removal at 6 s, and HOLD lasts hold_time
    i_h = int(np.argmax(tel["state"] == H))
    i_r = int(np.argmax(tel["state"] == R))
    assert 6.0 < t[i_h] < 6.1
    assert t[i_r] - t[i_h] == pytest.approx(CFG.hold_time, abs=1.5 * Ts)


def test_pid_enabled_exactly_in_contact(contact_loss):
    _, _, tel = contact_loss
    assert np.array_equal(tel["pid_enabled"] == 1, tel["state"] == int(State.CONTACT))
    outside = tel["state"] != int(State.CONTACT)
    assert np.all(tel["tau_trq"][outside] == 0.0) and np.all(tel["Gamma"][outside] == 0.0)


def test_integral_reset_at_enabling(contact_loss, two_contacts):
    ff = TorquePIDConfig().feedforward
    for tel in (contact_loss[2], two_contacts[1]):
        on = np.nonzero(np.diff(tel["pid_enabled"].astype(int)) == 1)[0] + 1
        assert len(on) >= 1
        for i in on:
            # the enabling cycle: e = 0 (the filtered reference starts at the estimate), de = 0,
            # so the command is -K_i * integral - ff tau_d_f: the feedforward alone only if
            # the integral was reset
            assert tel["tau_d_f"][i] != 0.0 and tel["tau_trq"][i] == -(ff * tel["tau_d_f"][i])
            assert tel["tau_trq"][i + 1] != tel["tau_trq"][i]
    tel = two_contacts[1]
    on = np.nonzero(np.diff(tel["pid_enabled"].astype(int)) == 1)[0] + 1
    off = np.nonzero(np.diff(tel["pid_enabled"].astype(int)) == -1)[0] + 1
    assert len(on) == 2 and len(off) == 1
    # the first contact ended with a large integral action in the command
    assert abs(tel["tau_trq"][off[0] - 100]) > 0.05
    assert runs_of(tel["state"]) == [0, 1, 2, 3, 0, 1]


def test_set_point_fades_to_q_c_minus_eps(contact_loss):
    _, _, tel = contact_loss
    C = int(State.CONTACT)
    i = int(np.argmax(tel["state"] == C))
    q_c = tel["q"][i]  # the angle recognised as the contact
    assert tel["contact"][i] == 1 and abs(q_c - math.radians(-0.57)) < 0.01
    target = q_c - CFG.epsilon  # into the object (below the link)
    assert tel["q_d"][i] == tel["q_d2"][i]
    fade = tel["q_d"][i:i + n_cycles(0.02)]
    assert np.all(np.diff(fade) >= 0.0)  # from q_d2 (deep inside) up to the target
    assert tel["q_d"][i + n_cycles(0.01)] == pytest.approx(target, abs=1e-6)
    in_contact = np.nonzero(tel["state"] == C)[0]
    settled = in_contact[in_contact > i + n_cycles(0.01)]
    assert np.max(np.abs(tel["q_d"][settled] - target)) < 1e-6
    # the link rests before the set point, pushed onto the contact: rho = 1 while in contact
    loss = np.searchsorted(tel["t"], 6.0)
    steady = settled[settled < loss]
    assert np.all(tel["q"][steady] > tel["q_d"][steady])
    assert np.all(tel["rho"][steady] == 1.0)


def test_rho_reaches_zero_continuously_before_pid_off(contact_loss):
    ls, run, tel = contact_loss
    loss = int(np.searchsorted(tel["t"], 6.0 - 1e-9))
    off = loss + int(np.argmax(tel["pid_enabled"][loss:] == 0))
    assert tel["state"][off] == int(State.HOLD)
    zero = loss + int(np.argmax(tel["rho"][loss:] == 0.0))
    assert tel["rho"][zero] == 0.0 and zero <= off
    rho = tel["rho"][loss:off + 1]
    assert np.all(np.diff(rho) <= 1e-12)  # falls monotonically while the link runs away
    # continuity: rho changes no faster than the raised cosine allows for the angle change
    width = ls.config.controller.shaping.width
    assert width == 0.05
    dq = np.abs(np.diff(tel["q"][loss:off + 1]))
    assert np.all(np.abs(np.diff(rho)) <= math.pi / (2 * width) * dq * (1 + 1e-9) + 1e-12)
    assert np.max(np.abs(np.diff(rho))) < 0.15
    assert run.metrics["rho_zero_before_pid_off"] is True


def test_hold_then_realign_to_q_d2(contact_loss):
    _, _, tel = contact_loss
    st = tel["state"]
    H, R, T = int(State.HOLD), int(State.REALIGN), int(State.TRACKING)
    hold = np.nonzero(st == H)[0]
    assert np.ptp(tel["q_d"][hold]) == 0.0  # q_d held
    realign = np.nonzero(st == R)[0]
    qd = tel["q_d"][realign]
    assert qd[0] == pytest.approx(tel["q_d"][hold[-1]], abs=1e-6)
    assert np.max(np.abs(np.diff(qd))) < 2e-3  # smooth, no jump
    after = np.arange(realign[-1] + 1, len(st))
    assert np.all(st[after] == T)
    assert np.array_equal(tel["q_d"][after], tel["q_d2"][after])
    # the link follows: at the end it is back at the trajectory's end point 0.0
    assert abs(tel["q_true"][-1] - tel["q_d2"][-1]) < 0.03
