"""The operator's command vocabulary applied by the loop (pneuctl/runtime/apply.py), in lockstep
SIL (the same loop core as `pneuctl run`, so cycle numbers are exact): each command's effect
from the cycle that took it, the checks that need the current state (a refused command
changes nothing), the stiffness ramp, the two modes, and estop (safe voltages in the cycle
that takes it, held whatever on_fault says, cleared by a reset through the watchdog's rules)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pneuctl import commands
from pneuctl.config import load_config
from pneuctl.control.limits import JointLimits
from pneuctl.control.supervisor import State
from pneuctl.recording.telemetry import load
from pneuctl.runtime.session import Session

REPO = Path(__file__).resolve().parent.parent
SIL = REPO / "config" / "sil.yaml"
Ts = 4.0e-4


def config(tmp_path: Path, extra: str = ""):
    f = tmp_path / "op.yaml"
    f.write_text(f"extends: {SIL}\n{extra}")
    return load_config(f)


def run(cfg, script: dict[int, str], n: int, out: Path | None = None):
    """Run n lockstep cycles, submitting script[k] at cycle k's hook (so it takes effect at k);
    returns (telemetry or None, the loop, {k: reply})."""
    limits = JointLimits.from_config(cfg)
    sent: dict[int, int] = {}
    with Session.open(cfg, realtime=False, record=out) as s:
        loop = s.loop

        def hook(k, t):
            if k in script:
                sent[k] = loop.submit(commands.parse(script[k], limits), script[k], source="test").id

        loop.before_cycle = hook
        s.run(n)
    replies = {k: loop.port.wait_reply(i, 0.0) for k, i in sent.items()}
    return (load(out) if out else None), loop, replies


def test_torque_constant_sine_and_step(tmp_path):
    cfg = config(tmp_path, "setpoints: {torque: 0.1}\n")
    script = {100: "set torque 0.2 --sine 0.1,5", 2000: "set torque 0.3 --step", 3000: "set torque 0.25"}
    tel, loop, rep = run(cfg, script, 4000, tmp_path / "r")
    t, tau = tel["t"][:-1], tel["tau_d_f"][:-1]
    k = np.arange(len(t))
    assert np.all(tau[k < 100] == 0.1)
    sine = (k >= 100) & (k < 2000)  # the sine's phase starts at its command: no jump at cycle 100
    assert tau[100] == pytest.approx(0.2)
    assert np.allclose(tau[sine], 0.2 + 0.1 * np.sin(2 * np.pi * 5 * (t[sine] - 100 * Ts)))
    step = (k >= 2000) & (k < 3000)  # the offset steps, the sine goes on
    assert np.allclose(tau[step], 0.3 + 0.1 * np.sin(2 * np.pi * 5 * (t[step] - 100 * Ts)))
    assert np.all(tau[k >= 3000] == 0.25)  # a constant ends the sine
    assert all(r.ok for r in rep.values()) and [rep[k].cycle for k in sorted(rep)] == sorted(rep)


def test_a_step_above_tau_max_under_a_running_sine_is_refused_and_changes_nothing(tmp_path):
    cfg = config(tmp_path)
    tel, loop, rep = run(cfg, {10: "set torque 0.2 --sine 0.2,2", 500: "set torque 0.4 --step"}, 1000,
                         tmp_path / "r")
    assert rep[10].ok and not rep[500].ok
    assert rep[500].message == "torque: |offset| + amplitude must be in [0, 0.522] N m, +-tau_max (got |0.4| + 0.2 " \
                               "= 0.6)"
    t, tau = tel["t"][:-1], tel["tau_d_f"][:-1]
    after = np.arange(len(t)) >= 10
    assert np.allclose(tau[after], 0.2 + 0.2 * np.sin(2 * np.pi * 2 * (t[after] - 10 * Ts)))
    ev = [e for e in loop.events if e["event"] == "command"]
    assert [(e["command"], e["accepted"], e["cycle"]) for e in ev] == [
        ("set torque 0.2 --sine 0.2,2", True, 10), ("set torque 0.4 --step", False, 500)]


def test_trajectory_is_a_quintic_from_the_current_set_point(tmp_path):
    cfg = config(tmp_path, "setpoints: {position: 0.1}\n")
    tel, loop, rep = run(cfg, {200: "set trajectory --to 0.3 --duration 0.4"}, 2000, tmp_path / "r")
    q = tel["q_d2"][:-1]
    assert np.all(q[:200] == 0.1) and q[200] == pytest.approx(0.1)
    s = np.arange(0, 1001) / 1000  # 0.4 s = 1000 cycles
    assert np.allclose(q[200:1201], 0.1 + 0.2 * s ** 3 * (10 - 15 * s + 6 * s ** 2))
    assert np.all(q[1200:] == pytest.approx(0.3))
    assert rep[200].ok and rep[200].message == "q_d2 moves from 0.1 to 0.3 rad in 0.4 s"
    assert np.max(np.abs(tel["q"][1500:-1] - 0.3)) < 0.01  # the link went there


def test_a_move_faster_than_max_speed_is_refused_and_changes_nothing(tmp_path):
    cfg = config(tmp_path)
    tel, loop, rep = run(cfg, {100: "set trajectory --to 1.0 --duration 0.1"}, 300, tmp_path / "r")
    r = rep[100]
    assert not r.ok and r.cycle == 100
    assert r.message.startswith("trajectory: the move from 0 to 1 rad in 0.1 s peaks at 18.8 rad/s") \
        and "limits.max_speed = 8 rad/s (take at least 0.234 s)" in r.message
    assert np.all(tel["q_d2"][:-1] == 0.0)


def test_stiffness_ramp_when_the_config_asks(tmp_path):
    cfg = config(tmp_path, "setpoints: {stiffness_ramp: 0.2}\n")
    tel, loop, rep = run(cfg, {100: "set impedance --stiffness 1.0"}, 1000, tmp_path / "r")
    k_imp = tel["k_imp"][:-1]
    assert np.all(k_imp[:100] == 0.25)
    s = np.arange(0, 501) / 500  # 0.2 s = 500 cycles, from the command's cycle
    assert np.allclose(k_imp[100:601], 0.25 + 0.75 * s ** 3 * (10 - 15 * s + 6 * s ** 2))
    assert np.all(k_imp[600:] == 1.0) and np.all(np.diff(k_imp) >= 0)
    # the damping ratio (0.7 from the config) holds along the ramp
    J = loop.cycle.P.J_c
    assert np.allclose(tel["d_imp"][:-1], 2 * 0.7 * np.sqrt(k_imp * J))
    assert rep[100].message.startswith("stiffness ramps 0.25 -> 1 N m/rad over 0.2 s")


def test_stiffness_without_a_ramp_and_q_d_moves_smoothly(tmp_path):
    cfg = config(tmp_path)
    tel, loop, rep = run(cfg, {100: "set impedance --stiffness 0.5 --damping 0.01 --q-d 0.2"}, 800,
                         tmp_path / "r")
    assert np.all(tel["k_imp"][101:-1] == 0.5) and np.all(tel["d_imp"][100:-1] == 0.01)
    q = tel["q_d2"][:-1]
    n = round(1.875 * 0.2 / 8.0 / Ts)  # as fast as limits.max_speed allows
    assert q[100] == 0.0 and q[100 + n] == pytest.approx(0.2) and np.all(np.diff(q) >= 0)
    assert np.max(np.diff(q)) / Ts <= 8.0 * 1.001
    assert "q_d2 moves to 0.2 rad in 0.0469 s" in rep[100].message


CONTACT = """
sil: {contact: {enabled: true}}
setpoints: {position: -0.8, torque: 0.2}
"""


def test_mode_impedance_recognises_no_contact_and_unified_does(tmp_path):
    cfg = config(tmp_path, CONTACT + "supervisor: {mode: impedance}\n")
    _, loop, rep = run(cfg, {3000: "mode unified"}, 5000)
    trans = [(round(t / Ts), a, b) for t, a, b, _ in loop.result.transitions]
    # 0.2 s (500 cycles) above the threshold after the mode changed at cycle 3000
    assert [x[1:] for x in trans] == [("TRACKING", "CONTACT")] and 3500 <= trans[0][0] < 3600, trans
    assert rep[3000].message == "mode unified: contact recognition on"


def test_mode_impedance_in_contact_leaves_it_through_hold(tmp_path):
    cfg = config(tmp_path, CONTACT)
    tel, loop, rep = run(cfg, {3000: "mode impedance"}, 4000, tmp_path / "r")
    trans = [(round(t / Ts), a, b, c) for t, a, b, c in loop.result.transitions]
    assert [x[1:3] for x in trans] == [("TRACKING", "CONTACT"), ("CONTACT", "HOLD")], trans
    assert trans[1][0] == 3000 and trans[1][3] == "mode impedance: torque control off, q_d held"
    pid = tel["pid_enabled"][:-1]
    assert pid[2999] == 1 and np.all(pid[3000:] == 0)


def test_estop_is_safe_in_its_cycle_holds_and_a_reset_clears_it(tmp_path):
    """on_fault: stop (the default) does not end the run on an estop: it holds until a reset,
    which the watchdog's rules decide (refused in the estop's own cycle's aftermath while the
    cause was just seen; clears after watchdog.clear_cycles clean cycles); then REALIGN."""
    cfg = config(tmp_path, "setpoints: {position: 0.2}\n")
    assert cfg.watchdog.on_fault == "stop" and cfg.watchdog.clear_cycles == 25
    assert cfg.watchdog.stop_delay / Ts == pytest.approx(1250)
    script = {100: "estop", 2000: "reset", 3000: "estop", 3001: "reset", 3010: "reset"}
    tel, loop, rep = run(cfg, script, 4000, tmp_path / "r")
    u1, u2, state = tel["u1"][:-1], tel["u2"][:-1], tel["state"][:-1]
    for a, b in ((100, 2000), (3000, 3025)):
        assert (u1[a - 1], u2[a - 1]) != (5.0, 5.0) and state[a - 1] != State.FAULT
        assert np.all(u1[a:b] == 5.0) and np.all(u2[a:b] == 5.0) and np.all(state[a:b] == State.FAULT)
        assert state[b] == State.REALIGN and u1[b] != 5.0
    assert loop.result.cycles == 4000 and loop.result.stopped_by == "duration"  # held 1900 cycles > stop_delay
    assert rep[100].ok and rep[100].message == "estop: safe voltages from this cycle, latched until a reset"
    assert rep[2000].message == "reset: fault cleared"  # clean for 1900 cycles by then
    assert not rep[3001].ok and rep[3001].message == "reset refused: the cause is still present (estop (test))"
    assert rep[3010].ok and rep[3010].message == "reset: clears after 16 more clean cycles"
    faults = [e for e in loop.events if e["event"] == "fault"]
    assert [(round(e["t"] / Ts), e["cause"]) for e in faults] == [(100, "estop (test)"), (3000, "estop (test)")]


def test_status_is_no_command_for_the_loop_or_a_scenario(tmp_path):
    cfg = config(tmp_path)
    with Session.open(cfg, realtime=False) as s:
        ok, msg = s.loop._apply(commands.Status(), 0.0)
    assert not ok and "query" in msg
    from hal.configfile import ConfigError
    from pneuctl.experiments.scenario import load_scenario

    sc = tmp_path / "sc.yaml"
    sc.write_text(f"name: x\nconfig: {SIL}\nduration: 1.0\ncommands: [{{at: 0.5, command: status}}]\n")
    with pytest.raises(ConfigError, match="commands.0.command: status is a query"):
        load_scenario(sc)


@pytest.mark.parametrize("text,expected", [
    ("set torque 0.2 --sine 0.1,2", commands.SetTorque(0.2, 0.1, 2.0)),
    ("set torque 0.3 --step", commands.SetTorque(0.3, step=True)),
    ("set trajectory --to 0.2 --duration 1", commands.SetTrajectory(0.2, 1.0)),
    ("set trajectory --duration 1 --to -0.2", commands.SetTrajectory(-0.2, 1.0)),
    ("set impedance --stiffness 0.5 --damping-ratio 0.7 --q-d 0.1",
     commands.SetImpedance(stiffness=0.5, damping_ratio=0.7, q_d=0.1)),
    ("mode impedance", commands.SetMode("impedance")),
    ("mode unified", commands.SetMode("unified")),
    ("estop", commands.EStop()),
    ("status", commands.Status()),
])
def test_the_new_commands_parse(text, expected):
    assert commands.parse(text, JointLimits.from_config(load_config(SIL))) == expected


@pytest.mark.parametrize("text,message", [
    ("set torque 0.3 --sine 0.3,2", "torque: |offset| + amplitude must be in [0, 0.522] N m, +-tau_max (got |0.3| + "
                                    "0.3 = 0.6)"),
    ("set torque 0.1 --sine 0.1,200", "torque frequency: must be in (0, 20] Hz, limits.max_torque_frequency (got 200)"),
    ("set torque 0.1 --sine 0.1", "sine: must be AMPLITUDE,FREQUENCY in N m and Hz, e.g. 0.1,2 (got '0.1')"),
    ("set torque 0.1 --sine -0.1,2", "sine amplitude: must be >= 0 (got -0.1)"),
    ("set torque 0.1 --sine 0.1,0", "sine frequency: must be > 0 Hz (got 0)"),
    ("set torque 0.1 --step --sine 0.1,1", "set torque: give one of --sine and --step, not both"),
    ("set torque --step", "set torque: needs a value in N m first (got --step)"),
    ("set trajectory --to 2 --duration 1", "to: must be in [-1.177, 1.177] rad, the soft angle limits (got 2)"),
    ("set trajectory --to 0.2", "set trajectory: needs --duration (e.g. set trajectory --to 0.2 --duration 1)"),
    ("set trajectory --to 0.2 --duration 0", "duration: must be > 0 s (got 0)"),
    ("set trajectory --to 0.2 --duration 1e9", "duration: must be <= 600 (got 1e+09)"),
    ("set trajectory --to 0.2 --to 0.3 --duration 1", "set trajectory: --to given twice"),
    ("set impedance --q-d 3", "q-d: must be in [-1.177, 1.177] rad, the soft angle limits (got 3)"),
    ("mode fast", "mode: must be one of impedance, unified (got fast)"),
    ("mode", "mode: must be one of impedance, unified (got nothing)"),
    ("estop now", "estop: takes no arguments (got now)"),
])
def test_the_new_commands_refuse_bad_values_in_one_line(text, message):
    with pytest.raises(commands.CommandError) as e:
        commands.parse(text, JointLimits.from_config(load_config(SIL)))
    assert str(e.value) == message


def test_every_kind_has_a_port_slot():
    from pneuctl.runtime.command_port import KINDS

    kinds = set(commands.Command.__args__) - {commands.Status}  # type: ignore[attr-defined]
    assert set(KINDS) == kinds
