"""A scenario is checked whole before it starts, with the checks an operator's commands get,
and `pneuctl sim` exits 3 when the run did not go as the scenario declares: a fault it does
not list in `expect.faults`, a command answered otherwise than its `expect`."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
from click.testing import CliRunner

from pneuctl import commands
from pneuctl.cli import main
from pneuctl.control.limits import JointLimits
from pneuctl.experiments.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SIL = ROOT / "config" / "sil.yaml"


def scenario(tmp_path: Path, body: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(f"name: t\nconfig: {SIL}\n" + textwrap.dedent(body))
    return p


def check(path: Path):
    return CliRunner().invoke(main, ["check-config", str(path)])


def refused(path: Path, *needles: str) -> str:
    r = check(path)
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    line = next((x for x in lines if all(n in x for n in needles)), None)
    assert line is not None, (needles, lines)
    return line


def test_a_torque_sine_faster_than_a_command_may_be_is_refused(tmp_path):
    p = scenario(tmp_path, "duration: 1.0\ntorque: {offset: 0.1, amplitude: 0.1, frequency: 1000}\n")
    line = refused(p, "torque.frequency", "(0, 20] Hz", "limits.max_torque_frequency", "got 1000")
    # the same check, and words, as the command's
    ls = load_scenario(scenario(tmp_path, "duration: 1.0\n", "plain.yaml"))
    with pytest.raises(commands.CommandError) as e:
        commands.parse("set torque 0.1 --sine 0.1,1000", JointLimits.from_config(ls.config))
    assert str(e.value).split(": ", 1)[1] in line


def test_a_negative_sine_amplitude_is_refused(tmp_path):
    p = scenario(tmp_path, "duration: 1.0\ntorque: {offset: 0.1, amplitude: -0.1, frequency: 2}\n")
    refused(p, "torque.amplitude", "must be >= 0")


def test_a_too_fast_trajectory_command_is_refused_before_the_run(tmp_path):
    # its speed depends on where q_d2 is when it lands: 0.3 rad after the scenario's own move
    p = scenario(tmp_path, """
        duration: 2.0
        trajectory: {start: 0.0, segments: [{move_to: 0.3, duration: 0.5}]}
        commands:
          - {at: 1.0, command: "set trajectory --to -0.3 --duration 0.1"}
        """)
    line = refused(p, "commands.0.command", "at 1 s the loop would refuse it", "from 0.3 to -0.3 rad",
                   "limits.max_speed")
    assert "\n" not in line


def test_a_torque_step_beyond_tau_max_under_the_running_sine_is_refused(tmp_path):
    p = scenario(tmp_path, """
        duration: 2.0
        torque: {offset: 0.1, amplitude: 0.3, frequency: 2}
        commands:
          - {at: 1.0, command: "set torque 0.4 --step"}
        """)
    refused(p, "commands.0.command", "|offset| + amplitude", "0.7")


def test_a_command_after_another_sees_the_state_the_first_made(tmp_path):
    # the first command moves q_d2 to 0.5 by t = 1.5; a slow move back from there is fine,
    # a quick one is not
    body = """
        duration: 3.0
        commands:
          - {{at: 0.5, command: "set trajectory --to 0.5 --duration 1.0"}}
          - {{at: 2.0, command: "set trajectory --to 0.0 --duration {d}"}}
        """
    assert check(scenario(tmp_path, body.format(d=1.0))).exit_code == 0
    refused(scenario(tmp_path, body.format(d=0.05), "fast.yaml"), "commands.1.command", "from 0.5 to 0 rad")


def test_a_command_expected_refused_is_not_a_problem_of_the_scenario(tmp_path):
    p = scenario(tmp_path, """
        duration: 2.0
        commands:
          - {at: 1.0, command: "set trajectory --to 0.5 --duration 0.01", expect: refused}
        """)
    assert check(p).exit_code == 0, check(p).output


def test_expect_names_only_known_faults(tmp_path):
    p = scenario(tmp_path, "duration: 1.0\nexpect: {faults: [encoder_stale]}\n")
    line = refused(p, "expect.faults.0")
    assert "encoder_invalid" in line
    from pneuctl.experiments.scenario import FAULT_KINDS

    assert "pressure_range" in FAULT_KINDS and "encoder_invalid" in FAULT_KINDS


def sim(tmp_path: Path, path: Path):
    return CliRunner().invoke(main, ["sim", str(path), "--out", str(tmp_path / ("out-" + path.stem))])


DROP = """
    duration: 0.4
    faults:
      - {at: 0.1, kind: drop, channel: x1, duration: 0.05}
    """


def test_sim_exits_3_when_a_fault_latched_that_the_scenario_does_not_expect(tmp_path):
    r = sim(tmp_path, scenario(tmp_path, DROP))
    assert r.exit_code == 3, r.output
    err = [x for x in r.stderr.splitlines() if x.startswith("pneuctl sim:")]
    assert len(err) == 1 and "a fault the scenario does not expect latched at 0.1 s" in err[0], r.stderr
    assert "expect.faults: [encoder_invalid]" in err[0]


def test_sim_exits_0_when_the_fault_is_declared(tmp_path):
    r = sim(tmp_path, scenario(tmp_path, DROP + "expect: {faults: [encoder_invalid]}\n", "declared.yaml"))
    assert r.exit_code == 0, r.output


def test_sim_exits_3_when_a_command_is_refused_at_run_time(tmp_path):
    # a reset without a fault: only the run can tell
    body = "duration: 0.3\ncommands:\n  - {{at: 0.1, command: reset{extra}}}\n"
    r = sim(tmp_path, scenario(tmp_path, body.format(extra="")))
    assert r.exit_code == 3, r.output
    assert "commands.0: 'reset' at 0.1 s was refused, the scenario expects it accepted: reset: no fault latched" \
        in r.stderr
    r = sim(tmp_path, scenario(tmp_path, body.format(extra=", expect: refused"), "refused.yaml"))
    assert r.exit_code == 0, r.output
    # and the other way: a command declared refused that the loop accepts
    body = "duration: 0.3\ncommands:\n  - {at: 0.1, command: 'set position 0.1', expect: refused}\n"
    r = sim(tmp_path, scenario(tmp_path, body, "accepted.yaml"))
    assert r.exit_code == 3 and "was accepted, the scenario expects it refused" in r.stderr, r.output


def test_a_shorter_duration_judges_only_the_commands_it_reaches(tmp_path):
    body = "duration: 0.5\ncommands:\n  - {at: 0.4, command: reset}\n"
    r = CliRunner().invoke(main, ["sim", str(scenario(tmp_path, body)), "--out", str(tmp_path / "o"),
                                  "--duration", "0.2"])
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize("path", sorted((ROOT / "config" / "scenarios").rglob("*.yaml")), ids=lambda p: p.name)
def test_shipped_scenarios_pass_the_whole_check_and_declare_their_faults(path):
    ls = load_scenario(path)
    sc = ls.scenario
    if sc.faults:
        assert sc.expect.faults, f"{path.name} injects faults but declares none in expect.faults"


def test_two_commands_of_one_kind_in_one_cycle_are_refused(tmp_path):
    # the command port keeps one request per kind: the first would never reach the loop
    p = scenario(tmp_path, """
        duration: 2.0
        commands:
          - {at: 1.0, command: "set torque 0.1"}
          - {at: 1.0001, command: "set torque 0.2"}
          - {at: 1.0, command: "set position 0.1"}
        """)
    line = refused(p, "commands.0.command", "commands.1 of the same kind lands in the same cycle")
    assert "commands.2" not in line


def test_commands_after_a_stop_are_not_judged(tmp_path):
    body = "duration: 0.5\ncommands:\n  - {at: 0.1, command: stop}\n  - {at: 0.3, command: 'set position 0.1'}\n"
    r = sim(tmp_path, scenario(tmp_path, body))
    assert r.exit_code == 0, r.output
