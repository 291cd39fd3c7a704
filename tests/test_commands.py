"""Operator commands (pneuctl/commands.py): valid ones parse, malformed ones give a one-line
CommandError naming the field and the value; every value is checked against the joint's
limits (pneuctl/control/limits.py), a value at a limit as shown being accepted."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from pneuctl.commands import CommandError, SetImpedance, SetPosition, SetTorque, parse
from pneuctl.config import load_config
from pneuctl.control.limits import JointLimits

LIMITS = JointLimits.from_config(load_config(Path(__file__).resolve().parents[1] / "config" / "sil.yaml"))
TAU_MAX = LIMITS  # parse() takes the joint's limits


@pytest.mark.parametrize("text,expected", [
    ("set torque 0.3", SetTorque(0.3)),
    ("set torque -0.1", SetTorque(-0.1)),
    ("set torque 0.522", SetTorque(LIMITS.tau_max)),  # tau_max as shown: accepted, clamped to it
    ("  set   torque   2e-1 ", SetTorque(0.2)),
    ("set position 0.2", SetPosition(0.2)),
    ("set position -1.0", SetPosition(-1.0)),
    ("set impedance --stiffness 0.5", SetImpedance(stiffness=0.5)),
    ("set impedance --stiffness 0.5 --damping-ratio 0.7", SetImpedance(stiffness=0.5, damping_ratio=0.7)),
    ("set impedance --damping 0.01", SetImpedance(damping=0.01)),
    ("set impedance --damping-ratio 0 --stiffness 0", SetImpedance(stiffness=0.0, damping_ratio=0.0)),
    ("set impedance '--stiffness' '0.25'", SetImpedance(stiffness=0.25)),
])
def test_valid_commands(text, expected):
    assert parse(text, TAU_MAX) == expected


def test_torque_unbounded_without_limits():
    assert parse("set torque 5") == SetTorque(5.0)


def test_the_limits_of_the_shipped_joint():
    """Derived from the config: the soft angle limits 0.1 rad inside the end stops, tau_max
    r (F_max - F_min) computed in floating point just below 0.522."""
    # rounded inward to 1 mrad, the number shown
    assert LIMITS.q_max == 1.177 and (0.025 - 0.002) / 0.018 - 0.1 - 1e-3 < LIMITS.q_max and LIMITS.q_min == -1.177
    assert LIMITS.tau_max < 0.522 and LIMITS.tau_max == pytest.approx(0.522, rel=1e-12)
    assert LIMITS.k_max == 2.75 and 0 < LIMITS.J_c * (2 * math.pi * 15) ** 2 - 2.75 < 0.01


@pytest.mark.parametrize("text,field,value", [
    ("set torque lots", "torque", "lots"),
    ("set torque 0.6", "torque", "0.6"),  # beyond tau_max
    ("set torque -0.6", "torque", "-0.6"),
    ("set torque nan", "torque", "nan"),
    ("set torque inf", "torque", "inf"),
    ("set torque", "set torque", "nothing"),
    ("set torque 0.1 0.2", "set torque", "0.1 0.2"),
    ("set position 4", "position", "4"),  # beyond the soft limits
    ("set position 3.0", "position", "3"),  # the stroke would allow 1.389 rad; the soft limit is 1.177
    ("set position 1.18", "position", "1.18"),
    ("set impedance --stiffness 1e6", "stiffness", "1e+06"),
    ("set impedance --stiffness 1e300", "stiffness", "1e+300"),
    ("set impedance --stiffness 1 --damping-ratio 100", "damping-ratio", "100"),
    ("set impedance --damping 5", "damping", "5"),
    ("set position north", "position", "north"),
    ("set position", "set position", "nothing"),
    ("set impedance --stiffness -1", "stiffness", "-1"),
    ("set impedance --stiffness soft", "stiffness", "soft"),
    ("set impedance --damping-ratio -0.5", "damping-ratio", "-0.5"),
    ("set impedance --damping x", "damping", "x"),
    ("set impedance --stiffness", "--stiffness", "needs a value"),
    ("set impedance --springiness 3", "set impedance", "--springiness"),
    ("set impedance", "set impedance", "at least one"),
    ("set impedance --damping 0.1 --damping-ratio 0.7", "set impedance", "not both"),
    ("set speed 3", "command", "speed"),
    ("make coffee", "command", "make coffee"),
    ("set", "command", "set"),
    ("", "command", "''"),
    ("set torque '0.3", "command", "'0.3"),  # unbalanced quote
])
def test_malformed_commands(text, field, value):
    with pytest.raises(CommandError) as ei:
        parse(text, TAU_MAX)
    msg = str(ei.value)
    assert "\n" not in msg
    assert field in msg, msg
    assert value in msg, msg
    assert isinstance(ei.value, ValueError)  # callers may catch ValueError


def test_limit_is_named_in_the_message():
    with pytest.raises(CommandError, match=r"must be in \[-0\.522, 0\.522\] N m"):
        parse("set torque 0.6", TAU_MAX)
    with pytest.raises(CommandError, match=r"must be in \[-1\.177, 1\.177\] rad, the soft angle limits"):
        parse(f"set position {-math.pi - 0.1}", TAU_MAX)
    with pytest.raises(CommandError, match=r">= 0"):
        parse("set impedance --stiffness -1", TAU_MAX)
    with pytest.raises(CommandError, match=r"limits.max_impedance_frequency = 15 Hz"):
        parse("set impedance --stiffness 3", TAU_MAX)


def test_a_huge_command_is_refused_unread_and_values_are_cut():
    with pytest.raises(CommandError) as e:
        parse("x" * 1_000_000, TAU_MAX)
    assert str(e.value) == "command: longer than 256 characters (got 1000000)"
    with pytest.raises(CommandError) as e:
        parse("set torque " + "a" * 200, TAU_MAX)
    assert len(str(e.value)) < 120 and "(200 characters)" in str(e.value)


def test_usage_is_offered_for_unknown_commands():
    with pytest.raises(CommandError, match="set torque NM"):
        parse("frobnicate", TAU_MAX)


def test_stiffness_change_keeps_a_damping_ratio_and_an_absolute_damping():
    """`set impedance --stiffness K` alone: a damping given as a ratio keeps that ratio on the
    new stiffness (d = 2 zeta sqrt(k J_c)); a damping given in N m s/rad keeps its value.
    Applied through the loop's command port, one command per cycle."""
    import math
    from pathlib import Path

    from pneuctl.config import load_config
    from pneuctl.runtime.session import Session

    cfg = load_config(Path(__file__).resolve().parents[1] / "config" / "sil.yaml")
    script = ["set impedance --stiffness 0.25 --damping-ratio 0.7", "set impedance --stiffness 1.0",
              "set impedance --damping 0.02", "set impedance --stiffness 0.5"]
    seen = []
    with Session.open(cfg, realtime=False) as session:
        loop = session.loop
        sp = session.cycle.setpoints

        def hook(k, t):
            seen.append((sp.stiffness, sp.damping))  # what the commands of cycle k-1 left
            if k < len(script):
                loop.submit(parse(script[k]), script[k], source="test")

        loop.before_cycle = hook
        session.run(len(script) + 1)
        J = session.cycle.P.J_c
    (k1, d1), (k2, d2), (k3, d3), (k4, d4) = seen[1:]
    assert k2 == 1.0 and math.isclose(d2 / (2 * math.sqrt(1.0 * J)), 0.7, rel_tol=1e-12)
    assert math.isclose(d1 / (2 * math.sqrt(0.25 * J)), 0.7, rel_tol=1e-12)
    assert (k3, d3) == (1.0, 0.02) and (k4, d4) == (0.5, 0.02)
    replies = list(loop.port.replies)
    assert [r.ok for r in replies] == [True] * 4 and [r.cycle for r in replies] == [0, 1, 2, 3]
